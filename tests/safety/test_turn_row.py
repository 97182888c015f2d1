"""The compiled transcription of the ``turn_aware`` row gives casadi's pair terms."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.rule_based import RuleBasedController
from layered_atm.config import DynamicsConfig, EnvConfig
from layered_atm.network import load_network
from layered_atm.rollout import run_episode
from layered_atm.stack import Stack
from safety import CBFConfig, CBFFilter
from safety.turn_row import turn_terms_batch
from tests.safety.test_pair_cull import routes_of, scene

DYN = DynamicsConfig.from_profile("paper")


def flown_pair_inputs(name: str, seed: int) -> np.ndarray:
    """Every pair input (states, u_bar, routes) the uncut ``turn_aware`` filter evaluated
    in an episode of ``name`` (rule-based controller, 30 aircraft, 200 s)."""
    filt = CBFFilter(CBFConfig(dynamics=DYN, barrier="turn_aware", pair_cull=False))
    seen: list[np.ndarray] = []
    evaluate = filt.model.evaluate_pairs

    def record(z: np.ndarray, params: np.ndarray) -> np.ndarray:
        seen.append(z.copy())
        return evaluate(z, params)

    filt.model.evaluate_pairs = record
    cfg = EnvConfig(dynamics=DYN, episode_s=200.0)
    run_episode(
        load_network(name), Stack(RuleBasedController(DYN), filt), 30, config=cfg, seed=seed
    )
    return np.concatenate(seen)


def scene_pair_inputs(seed: int) -> np.ndarray:
    """All pairs of an 80-aircraft scene on routes that turn within the look-ahead, with
    u_bar anywhere in the actuator box."""
    state = scene(seed, 80)[0]
    routes = routes_of(state[None], seed)
    i, j = np.nonzero(~np.eye(80, dtype=bool))
    rng = np.random.default_rng(seed)
    u = np.column_stack(
        (
            rng.uniform(-1, 1, i.size) * DYN.omega_max_radps,
            rng.uniform(-1, 1, i.size) * DYN.a_max_mps2,
        )
    )
    return np.concatenate((state[i], state[j], u, routes[i], routes[j]), axis=1)


@pytest.mark.parametrize(
    "source", [("combined", 1), ("double_merge", 2), ("scene", 3), ("scene", 4)], ids=str
)
def test_the_terms_are_casadis(source):
    """h, c_0, Delta and the gradient to 1e-9 (relative to 1 + |term|) wherever the
    transcription reports no kink; kinks (mostly aircraft in exact trail, equal
    velocities: the closest point at t = 0) are few, and the pairs do turn."""
    z = flown_pair_inputs(*source) if source[0] != "scene" else scene_pair_inputs(source[1])
    filt = CBFFilter(CBFConfig(dynamics=DYN, barrier="turn_aware"))
    ref = filt.model.evaluate_pairs(z, filt.params)
    out = turn_terms_batch(z, filt.params)
    smooth = out[:, 5] == 0.0
    assert smooth.mean() > 0.95
    err = np.abs(out[smooth, :5] - ref[smooth]) / (1.0 + np.abs(ref[smooth]))
    assert err.max() < 1e-9
    straight = CBFFilter(CBFConfig(dynamics=DYN)).model.evaluate_pairs(z[:, :10], filt.params)
    assert (np.abs(straight[:, 0] - ref[:, 0]) > 1e-3).mean() > 0.05  # the routes matter
