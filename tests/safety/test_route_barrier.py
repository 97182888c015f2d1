"""The ``route`` separation barrier: each aircraft predicted along its route (corridor,
junction, next corridor), straight flight where it has none; scripted scenes against the
straight-line ``closest_approach``."""

from __future__ import annotations

import numpy as np
import pytest

from layered_atm.config import DynamicsConfig
from layered_atm.dynamics import step_dynamics
from safety import STATUS_EVADE, STATUS_NOMINAL, CBFConfig, CBFFilter
from safety.barriers import get_barrier_model

DYN = DynamicsConfig.from_profile("paper")


def corridors(entries, axes, length=3000.0, width=200.0, next_entry=None, next_axis=None):
    """One episode, one corridor per aircraft (entry, axis), as ``filter_world`` takes it."""
    n = len(entries)
    out = dict(
        entry=np.array(entries, float)[None],
        axis=np.array(axes, float)[None],
        length=np.full((1, n), length),
        width=np.full((1, n), width),
    )
    if next_entry is not None:
        out["next_entry"] = np.array(next_entry, float)[None]
        out["next_axis"] = np.array(next_axis, float)[None]
    return out


def filt(barrier: str) -> CBFFilter:
    return CBFFilter(CBFConfig(dynamics=DYN, barrier=barrier))


def one_step(f, state, nominal, cor):
    n = state.shape[0]
    return f.filter_world(
        state[None], np.ones((1, n), bool), nominal[None], np.full((1, n), DYN.v_max_mps), cor
    )


def random_pair_inputs(seed: int, P: int = 200):
    """Random own and neighbour states ``(P, 4)`` in a 3 km square and own commands
    ``(P, 2)``: the pair inputs of a barrier without routes."""
    rng = np.random.default_rng(seed)
    x = np.column_stack(
        (rng.uniform(0, 3000, (P, 2)), rng.uniform(-3, 3, P), rng.uniform(31, 90, P))
    )
    y = np.column_stack(
        (rng.uniform(0, 3000, (P, 2)), rng.uniform(-3, 3, P), rng.uniform(31, 90, P))
    )
    return x, y, rng.uniform(-0.05, 0.05, (P, 2))


@pytest.mark.parametrize(("name", "tol"), [("route", 1e-6), ("turn_aware", 1e-12)])
def test_without_routes_it_is_closest_approach(name, tol):
    """Flag 0 for both aircraft: the same pair terms as ``closest_approach`` (``route``
    up to the regularisers, 1e-6: its straight part only shortens the look-ahead of a
    straight path, which the route part already covers in full; ``turn_aware`` to
    rounding)."""
    x, y, u = random_pair_inputs(4)
    zero = np.zeros((x.shape[0], 10))
    prm = CBFConfig(dynamics=DYN).barrier_params()
    a = get_barrier_model(name).evaluate_pairs(np.concatenate((x, y, u, zero, zero), 1), prm)
    b = get_barrier_model("closest_approach").evaluate_pairs(np.concatenate((x, y, u), 1), prm)
    assert np.allclose(a, b, atol=tol, rtol=tol)


def test_parallel_corridors_trigger_no_correction():
    """Two corridors side by side (centre lines 260 m apart), an aircraft in each, both
    heading 0.1 rad towards the other corridor: in straight flight they would meet within
    the look-ahead, so ``closest_approach`` corrects both; along their corridors they stay
    260 m apart (and close by 48 m in the next seconds), so ``route`` leaves the nominal
    alone."""
    state = np.array([[500.0, 0.0, 0.1, 60.0], [500.0, 260.0, -0.1, 60.0]])
    nominal = np.zeros((2, 2))
    cor = corridors([[0.0, 0.0], [0.0, 260.0]], [[1.0, 0.0], [1.0, 0.0]])
    _, info_ca = one_step(filt("closest_approach"), state, nominal, cor)
    safe, info_r = one_step(filt("route"), state, nominal, cor)
    assert info_ca["intervened"].all()
    assert (info_r["status"] == STATUS_NOMINAL).all() and np.array_equal(safe, nominal[None])


def test_diverging_corridors_trigger_no_correction():
    """A split: two aircraft side by side 230 m apart near the end of one corridor, one
    heading on to the left branch and one to the right (their next gates and axes), the
    left one pointing 0.1 rad to the right: in straight flight it would close on the other
    within the look-ahead (``closest_approach`` corrects); along their routes they
    diverge, and in the next seconds it closes by 24 m only (``route`` does not)."""
    L = 1000.0
    state = np.array([[900.0, 115.0, -0.1, 60.0], [900.0, -115.0, 0.0, 60.0]])
    nominal = np.zeros((2, 2))
    c, s = np.cos(0.5), np.sin(0.5)
    cor = corridors(
        [[0.0, 0.0], [0.0, 0.0]],
        [[1.0, 0.0], [1.0, 0.0]],
        length=L,
        width=400.0,
        next_entry=[[L + 100.0, 80.0], [L + 100.0, -80.0]],
        next_axis=[[c, s], [c, -s]],
    )
    _, info_ca = one_step(filt("closest_approach"), state, nominal, cor)
    safe, info_r = one_step(filt("route"), state, nominal, cor)
    assert info_ca["intervened"].any()
    assert (info_r["status"] == STATUS_NOMINAL).all() and np.array_equal(safe, nominal[None])


def test_route_resolves_a_merge_along_track():
    """Two aircraft on converging corridors of a merge, due at the junction 3.5 s apart:
    along their routes (both onto the trunk) they would fly on nose to tail, too close;
    the route barrier spaces them by speed (no evasion), and they keep the separation
    through the junction and down the trunk."""
    f = filt("route")
    L = 1500.0
    c = np.cos(np.pi / 4)
    entries = [[-L * c, L * c], [L * c, L * c]]
    axes = [[c, -c], [-c, -c]]
    nxt = dict(next_entry=[[0, -60.0]] * 2, next_axis=[[0.0, -1.0]] * 2)
    cor = corridors(entries, axes, length=L - 60.0, **nxt)
    state = np.array(
        [[-L * c + 250 * c, L * c - 250 * c, -np.pi / 4, 60.0],
         [L * c - 40 * c, L * c - 40 * c, -3 * np.pi / 4, 60.0]]
    )  # fmt: skip
    nominal = np.zeros((2, 2))
    vmax = np.full(2, DYN.v_max_mps)
    d_min, changed = np.inf, False
    for _ in range(60):
        safe, info = one_step(f, state, nominal, cor)
        assert not (info["status"] == STATUS_EVADE).any()
        changed |= bool(info["intervened"].any())
        state = step_dynamics(state, safe[0], DYN, vmax)
        d_min = min(d_min, np.hypot(*(state[0, :2] - state[1, :2])))
    assert changed and d_min >= f.config.separation_m
    assert abs(state[0, 3] - state[1, 3]) > 2.0  # spaced by speed


@pytest.mark.parametrize("solver", ("fast", "cvxpy"))
def test_route_paths_agree(solver):
    """Fast path and cvxpy reference on a route scene (merge, four aircraft)."""
    rng = np.random.default_rng(7)
    c = np.cos(np.pi / 4)
    n = 4
    state = np.column_stack(
        (rng.uniform(-600, 600, n), rng.uniform(200, 900, n), np.full(n, -np.pi / 2) +
         rng.uniform(-0.8, 0.8, n), rng.uniform(40, 80, n))
    )  # fmt: skip
    cor = corridors([[-1000 * c, 1000 * c]] * n, [[c, -c]] * n, length=1300.0, width=2000.0,
                    next_entry=[[0, -60.0]] * n, next_axis=[[0.0, -1.0]] * n)  # fmt: skip
    nominal = rng.uniform(-0.05, 0.05, (n, 2))
    fast = CBFFilter(CBFConfig(dynamics=DYN, barrier="route"))
    ref = CBFFilter(CBFConfig(dynamics=DYN, barrier="route", solver=solver))
    a, _ = one_step(fast, state, nominal, cor)
    b, _ = one_step(ref, state, nominal, cor)
    assert np.allclose(a, b, atol=1e-5)
