"""The shipped checkpoints act as they did on a fixed batch of observations.

``data/shipped_actions.npz`` holds observations of the combined and merge networks
(rule-based traffic, 40 and 12 aircraft, several steps) and the commands the shipped
``default``, ``default_nominal`` and ``authors_code`` policies gave for them when the file
was made. Any change to the model code, the checkpoint loader or the observation record
that moves a command by more than float32 rounding fails here: 1e-6 rad/s in turn rate,
1e-5 m/s^2 in acceleration (a target speed of 30-90 m/s carries a float32 rounding of
4-8e-6 m/s; :mod:`controllers.fast_actor`). Not bit identity, because the file is read on
other machines, whose vector code for float32 math (exp, log1p, tanh) can round the last
bit otherwise than the one that wrote it. Regenerate (only for an intended change of the policies)
with ``python tests/controllers/test_shipped_actions.py``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from layered_atm import BatchedCorridorSim, DynamicsConfig, EnvConfig, load_network
from layered_atm.observations import Observation

DATA = Path(__file__).resolve().parent / "data" / "shipped_actions.npz"
POLICIES = ("default", "default_nominal", "authors_code")
SCENES = (("combined", 40, "paper", (60, 200, 330)), ("merge", 12, "authors_code", (40, 120)))


def _load_policy(name: str):  # noqa: ANN202 - MARLPolicy
    from controllers.policy import load_policy

    return load_policy(name)


def observation_batches() -> list[Observation]:
    """Observations of rule-based traffic at the steps of :data:`SCENES`."""
    from controllers.rule_based import RuleBasedController

    out = []
    for net, n, profile, steps in SCENES:
        dyn = DynamicsConfig.from_profile(profile)
        sim = BatchedCorridorSim(
            load_network(net),
            n,
            2,
            config=EnvConfig(dynamics=dyn, episode_s=400),
            seed=7,
            autoreset=False,
        )
        ctrl = RuleBasedController(dyn)
        obs = sim.reset(7)
        for t in range(max(steps) + 1):
            if t in steps:
                out.append(obs)
            obs = sim.step(ctrl.act(obs)).obs
    return out


def _flat(obs_list: list[Observation]) -> dict[str, np.ndarray]:
    arrays = {}
    for i, obs in enumerate(obs_list):
        for f in dataclasses.fields(obs):
            if getattr(obs, f.name) is not None:  # sensed: None in the nominal world
                arrays[f"obs{i}.{f.name}"] = np.asarray(getattr(obs, f.name))
    return arrays


def _unflat(z: np.lib.npyio.NpzFile) -> list[Observation]:
    names = [f.name for f in dataclasses.fields(Observation)]
    count = len({k.split(".")[0] for k in z.files if k.startswith("obs")})
    return [
        Observation(**{n: z[f"obs{i}.{n}"] for n in names if f"obs{i}.{n}" in z.files})
        for i in range(count)
    ]


def make_fixture() -> None:
    obs_list = observation_batches()
    arrays = _flat(obs_list)
    for name in POLICIES:
        pol = _load_policy(name)
        for i, obs in enumerate(obs_list):
            arrays[f"{name}.{i}"] = pol.act(obs)
    DATA.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(DATA, **arrays)


@pytest.mark.parametrize("name", POLICIES)
def test_shipped_policy_actions_are_unchanged(name):
    with np.load(DATA, allow_pickle=False) as z:
        obs_list = _unflat(z)
        want = [z[f"{name}.{i}"] for i in range(len(obs_list))]
    pol = _load_policy(name)
    for obs, w in zip(obs_list, want, strict=True):
        got = pol.act(obs)
        assert got.dtype == w.dtype and got.shape == w.shape
        np.testing.assert_allclose(got[..., 0], w[..., 0], rtol=0, atol=1e-6)  # rad/s
        np.testing.assert_allclose(got[..., 1], w[..., 1], rtol=0, atol=1e-5)  # m/s^2


def test_the_batch_exercises_the_policies():
    with np.load(DATA, allow_pickle=False) as z:
        obs_list = _unflat(z)
        acts = [z[f"default.{i}"] for i in range(len(obs_list))]
    active = sum(int(o.active.sum()) for o in obs_list)
    assert active > 100
    assert all(np.abs(a).sum() > 0 for a in acts)


if __name__ == "__main__":
    make_fixture()
    print(f"wrote {DATA}")
