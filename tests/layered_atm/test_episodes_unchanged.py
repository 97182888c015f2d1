"""Whole episodes match arrays saved before a refactor.

``data/episodes_before.npz`` holds, for the rule-based controller on ``merge`` and
``combined`` with seeds 0 and 1:

* ``<network>/<seed>/record/<field>``: every array of the
  :class:`~layered_atm.metrics.EpisodeRecord` that :func:`layered_atm.rollout.run_episode`
  returns (no safety filter);
* ``<network>/<seed>/sim/<name>``: a batched, auto-resetting simulator (2 episodes)
  flown by the same controller: per step the total reward, each reward term, the
  observation vector, the neighbour features and mask and the turn envelope.

Refactors that must not change behaviour keep these equal: integer and boolean arrays
exactly, floating-point ones to 1e-9 (relative and absolute), not bit for bit, because
the file is read on other machines, where numpy's vectorised float64 math (sin, cos,
arctan2) can round the last bit differently (differences of order 1e-13 relative over
these episodes); a change of behaviour moves them by far more. Regenerate (only after a
deliberate change of behaviour) with ``python tests/layered_atm/test_episodes_unchanged.py``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from controllers.rule_based import RuleBasedController
from layered_atm.actuation import ActuationConfig
from layered_atm.config import EnvConfig
from layered_atm.network import load_network
from layered_atm.rollout import run_episode
from layered_atm.sim import BatchedCorridorSim
from layered_atm.stack import Stack

FIXTURE = Path(__file__).parent / "data" / "episodes_before.npz"
CASES = [(name, seed) for name in ("merge", "combined") for seed in (0, 1)]
NUM_AGENTS = 6
EPISODE_S = 200.0  # 200 steps of 1 s
SIM_STEPS = 120
# the reward terms of the simulator when the fixture was saved
SAVED_TERMS = (
    "approach",
    "progress",
    "alignment",
    "boundary",
    "phase_bonus",
    "phase_penalty",
    "goal",
    "goal_alignment",
    "turn_speed",
    "separation",
    "collision",
)


# record fields added since the fixture was saved, with their value in the nominal world
NEW_RECORD_FIELDS = {"noncooperative": lambda v: v.dtype == bool and not v.any()}


def record_arrays(name: str, seed: int, cfg: EnvConfig) -> dict[str, np.ndarray]:
    """The record arrays of one case flown under ``cfg``, keyed as in the module docstring."""
    net = load_network(name)
    ctl = RuleBasedController(cfg.dynamics)
    rec, _ = run_episode(net, Stack(ctl), NUM_AGENTS, config=cfg, seed=seed)
    return {
        f"{name}/{seed}/record/{f.name}": np.asarray(getattr(rec, f.name))
        for f in dataclasses.fields(rec)
        if getattr(rec, f.name) is not None
    }


def episode_arrays(name: str, seed: int) -> dict[str, np.ndarray]:
    """The arrays of one case, keyed as in the module docstring."""
    cfg = EnvConfig(episode_s=EPISODE_S)
    net = load_network(name)
    ctl = RuleBasedController(cfg.dynamics)
    out = record_arrays(name, seed, cfg)
    sim = BatchedCorridorSim(net, NUM_AGENTS, 2, config=cfg, seed=seed)
    obs = sim.reset(seed)
    steps: dict[str, list[np.ndarray]] = {}
    for _ in range(SIM_STEPS):
        res = sim.step(ctl.act(obs))
        obs = res.obs
        row = {
            "reward": res.reward,
            "vector": obs.vector,
            "neighbors": obs.neighbors,
            "neighbor_mask": obs.neighbor_mask,
            "turn_envelope_mps": obs.turn_envelope_mps,
        }
        row.update({f"term_{k}": res.reward_terms[k] for k in SAVED_TERMS})
        for k, v in row.items():
            steps.setdefault(k, []).append(np.array(v))
    out.update({f"{name}/{seed}/sim/{k}": np.stack(v) for k, v in steps.items()})
    return out


def _check_against_saved(got: dict[str, np.ndarray], prefix: str) -> None:
    with np.load(FIXTURE) as saved:
        want = {k: saved[k] for k in saved.files if k.startswith(prefix)}
    for k in set(got) - set(want):
        field = k.rsplit("/", 1)[-1]
        assert field in NEW_RECORD_FIELDS and NEW_RECORD_FIELDS[field](got[k]), k
    assert set(want) <= set(got)
    for k, v in want.items():
        assert got[k].dtype == v.dtype and got[k].shape == v.shape, k
        if np.issubdtype(v.dtype, np.floating):
            np.testing.assert_allclose(got[k], v, rtol=1e-9, atol=1e-9, err_msg=k)
        else:
            np.testing.assert_array_equal(got[k], v, err_msg=k, strict=True)


@pytest.mark.parametrize(("name", "seed"), CASES)
def test_episode_matches_saved(name, seed):
    _check_against_saved(episode_arrays(name, seed), f"{name}/{seed}/")


@pytest.mark.parametrize(("name", "seed"), CASES[:2])
def test_off_nominal_world_at_nominal_levels_matches_saved(name, seed):
    """The off-nominal code path switched on with levels that change nothing (a faulty
    aircraft whose degraded limits are the nominal ones) flies the nominal episode bit
    for bit, and so the saved one: perception, wind, the actuator pipeline and the roles
    leave a nominal world as it was."""
    cfg = EnvConfig(
        episode_s=EPISODE_S,
        actuation=ActuationConfig(
            faults=1,
            fault_turn_rate_fraction=1.0,
            fault_accel_fraction=1.0,
            fault_brake_fraction=1.0,
            fault_v_max_kt=175.0,
        ),
    )
    assert cfg.off_nominal
    got = record_arrays(name, seed, cfg)
    nominal = record_arrays(name, seed, EnvConfig(episode_s=EPISODE_S))
    assert got.keys() == nominal.keys()
    for k, v in nominal.items():
        np.testing.assert_array_equal(got[k], v, err_msg=k, strict=True)
    _check_against_saved(got, f"{name}/{seed}/record/")


if __name__ == "__main__":
    FIXTURE.parent.mkdir(exist_ok=True)
    arrays: dict[str, np.ndarray] = {}
    for case in CASES:
        arrays.update(episode_arrays(*case))
    np.savez_compressed(FIXTURE, **arrays)
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size} bytes, {len(arrays)} arrays)")
