"""The compiled transcription of the ``turn_aware`` row gives casadi's pair terms."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from controllers.rule_based import RuleBasedController
from layered_atm.config import DynamicsConfig, EnvConfig
from layered_atm.network import load_network
from layered_atm.rollout import run_episode
from layered_atm.stack import Stack
from safety import CBFConfig, CBFFilter
from safety.barriers import ROUTE_DIM, _next_turn
from safety.turn_row import no_turn_within, turn_terms_batch, turn_terms_batch_paths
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
    straight = CBFFilter(CBFConfig(dynamics=DYN, barrier="closest_approach")).model.evaluate_pairs(
        z[:, :10], filt.params
    )
    assert (np.abs(straight[:, 0] - ref[:, 0]) > 1e-3).mean() > 0.05  # the routes matter
    assert 0.01 < out[:, 6].mean() < 0.99  # both forms in use


@pytest.mark.parametrize("source", [("combined", 1), ("scene", 3)], ids=str)
def test_the_straight_form_is_the_turn_paths(source):
    """Where neither aircraft can turn within T, the straight form gives the terms of
    the turn paths to rounding (1e-10: it works in relative coordinates, the paths in
    positions of several km; about 1e-12 measured on the gradient), and no other
    kinks."""
    z = flown_pair_inputs(*source) if source[0] != "scene" else scene_pair_inputs(source[1])
    filt = CBFFilter(CBFConfig(dynamics=DYN, barrier="turn_aware"))
    fast = turn_terms_batch(z, filt.params)
    paths = turn_terms_batch_paths(z, filt.params)
    np.testing.assert_array_equal(fast[:, 6], paths[:, 6])
    straight = fast[:, 6] == 1.0
    assert straight.sum() > 100
    smooth = straight & (paths[:, 5] == 0.0)
    assert (fast[smooth, 5] == 0.0).all()
    err = np.abs(fast[smooth, :5] - paths[smooth, :5]) / (1.0 + np.abs(paths[smooth, :5]))
    assert err.max() < 1e-10
    np.testing.assert_array_equal(fast[~straight], paths[~straight])


def test_no_turn_within_holds_near_the_point():
    """Where ``no_turn_within`` holds at a point, casadi's turn model has no turn within
    T anywhere within the slack of it, at any lower speed (random routes that bend,
    aircraft before and beyond their entry gates); it holds for a fair share of them."""
    x, r = ca.SX.sym("x", 4), ca.SX.sym("r", ROUTE_DIM)
    T, slack = 20.0, 6.0
    tau = ca.Function("tau", [x, r], [_next_turn(x, r, T)[0]])
    rng = np.random.default_rng(7)
    held = 0
    for seed in range(6):
        state = scene(seed, 40)[0]
        routes = routes_of(state[None], seed)
        state[:, 0:2] += rng.uniform(-1500.0, 300.0, (40, 1)) * routes[:, 3:5]  # some before e
        for k in range(40):
            speed = state[k, 3]
            if not no_turn_within(state[k, 0], state[k, 1], speed, tuple(routes[k]), T, slack):
                continue
            held += 1
            for _ in range(20):
                d = rng.normal(size=2)
                d *= rng.uniform(0.0, slack) / np.linalg.norm(d)
                y = np.array([*(state[k, 0:2] + d), state[k, 2] + rng.normal(0.0, 0.5), 0.0])
                y[3] = rng.uniform(0.5, speed)
                assert float(tau(y, routes[k])) >= T  # turn_aware takes min(tau, T)
    assert 40 < held < 240  # of 240
