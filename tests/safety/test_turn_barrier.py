"""The ``turn_aware`` separation barrier: straight flight up to each aircraft's
next route turn; scripted scenes against ``closest_approach``."""

from __future__ import annotations

import numpy as np
import pytest

from layered_atm.config import DynamicsConfig
from safety import STATUS_NOMINAL, CBFConfig, CBFFilter
from safety.barriers import BarrierModel, get_barrier_model
from tests.safety.test_route_barrier import random_pair_inputs

DYN = DynamicsConfig.from_profile("paper")
NAME = "turn_aware"


def _unit(deg: float) -> np.ndarray:
    return np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg))])


# Two streams converging almost head-on (150 deg) onto one trunk heading south: A from
# the west, B from the east, each corridor 2.3 km long, ending 150 m either side of the
# trunk's axis; the trunk's entry gate 150 m south of the junction.
L = 2300.0
A_AXIS, B_AXIS = _unit(-15.0), _unit(195.0)
A_EXIT, B_EXIT = np.array([-150.0, 100.0]), np.array([150.0, 100.0])
TRUNK_ENTRY, TRUNK_AXIS = np.array([0.0, -150.0]), np.array([0.0, -1.0])


def _route(exit_: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """r = (flag, e, a, L, g, a') of an aircraft in that corridor, bound for the trunk."""
    return np.concatenate(([1.0], exit_ - L * axis, axis, [L], TRUNK_ENTRY, TRUNK_AXIS))


def _state(exit_: np.ndarray, axis: np.ndarray, to_exit_m: float, speed: float = 70.0):
    p = exit_ - to_exit_m * axis
    return np.array([p[0], p[1], np.arctan2(axis[1], axis[0]), speed])


def _h(name: str, xi, xj, ri=None, rj=None) -> float:
    model = get_barrier_model(name)
    p = CBFConfig(dynamics=DYN, barrier=name).barrier_params()
    parts = [xi, xj, np.zeros(2)] + ([ri, rj] if model.route_dim else [])
    return float(model.evaluate_pairs(np.concatenate(parts)[None], p)[0, 0])


def _world(states, routes):
    """``filter_world``'s corridor geometry of one episode from the route vectors."""
    r = np.asarray(routes)
    return dict(
        entry=r[None, :, 1:3],
        axis=r[None, :, 3:5],
        length=r[None, :, 5],
        width=np.full((1, len(r)), 400.0),
        next_entry=r[None, :, 6:8],
        next_axis=r[None, :, 8:10],
    )


def _one_step(name: str, states, routes):
    f = CBFFilter(CBFConfig(dynamics=DYN, barrier=name))
    n = len(states)
    nominal = np.zeros((1, n, 2))
    return f.filter_world(
        np.asarray(states)[None],
        np.ones((1, n), bool),
        nominal,
        np.full((1, n), DYN.v_max_mps),
        _world(states, routes),
    )


def test_on_a_route_that_goes_on_straight_it_is_closest_approach():
    """Flag 1 on the route's last corridor (heading along its axis, the next axis the
    same): no turn ahead, the same pair terms as ``closest_approach``, to rounding
    (flag 0: ``test_route_barrier.test_without_routes_it_is_closest_approach``)."""
    x, y, u = random_pair_inputs(5)
    P = x.shape[0]
    prm = CBFConfig(dynamics=DYN).barrier_params()
    ref = get_barrier_model("closest_approach").evaluate_pairs(np.concatenate((x, y, u), 1), prm)
    axis = np.column_stack((np.cos(x[:, 2]), np.sin(x[:, 2])))
    axis_j = np.column_stack((np.cos(y[:, 2]), np.sin(y[:, 2])))
    r_i = np.column_stack((np.ones(P), x[:, :2], axis, np.full(P, 500.0), x[:, :2], axis))
    r_j = np.column_stack((np.ones(P), y[:, :2], axis_j, np.full(P, 500.0), y[:, :2], axis_j))
    got = get_barrier_model(NAME).evaluate_pairs(np.concatenate((x, y, u, r_i, r_j), 1), prm)
    assert np.allclose(got, ref, rtol=1e-9, atol=1e-9)


def test_an_aircraft_not_heading_for_its_turn_is_predicted_in_straight_flight():
    """Flag 1 but heading 90 deg off the way to its corner (an aircraft an evasion turned
    away, or one looping back past its route's last gate), or past its corner: the
    turn is not predicted, and the pair terms are ``closest_approach``'s."""
    turn = get_barrier_model(NAME)
    plain = get_barrier_model("closest_approach")
    prm = CBFConfig(dynamics=DYN).barrier_params()
    ra = _route(A_EXIT, A_AXIS)
    a = _state(A_EXIT, A_AXIS, 700.0)
    b = _state(B_EXIT, B_AXIS, 1100.0)
    u = np.array([0.01, 0.3])
    for xa in (a + np.array([0.0, 0.0, np.pi / 2, 0.0]), _state(A_EXIT, A_AXIS, -165.0)):
        got = turn.evaluate_pairs(np.concatenate((xa, b, u, ra, np.zeros(10)))[None], prm)
        ref = plain.evaluate_pairs(np.concatenate((xa, b, u))[None], prm)
        assert np.allclose(got, ref, rtol=1e-9, atol=1e-9)


def test_streams_onto_one_trunk_are_not_predicted_through_the_junction():
    """A 0.7 km and B 1.1 km before their exits, 70 m/s each: in straight flight they
    would pass 104 m apart 15 s on, beyond the junction where both have turned onto the
    trunk, so ``closest_approach`` corrects both; A turns onto the trunk 5.7 s before B
    reaches the junction, and on their predicted paths (A down the trunk from 12.2 s on, B
    straight until 17.9 s) they come no closer than 317 m, so the filter leaves both
    commands."""
    a = _state(A_EXIT, A_AXIS, 700.0)
    b = _state(B_EXIT, B_AXIS, 1100.0)
    ra, rb = _route(A_EXIT, A_AXIS), _route(B_EXIT, B_AXIS)
    assert _h("closest_approach", a, b) < 0.0
    h = _h(NAME, a, b, ra, rb)
    assert np.sqrt(h + 1.0) * CBFConfig(dynamics=DYN).barrier_params()[0] == pytest.approx(
        317.3, abs=0.5
    )
    _, info_ca = _one_step("closest_approach", [a, b], [ra, rb])
    safe, info_t = _one_step(NAME, [a, b], [ra, rb])
    assert info_ca["intervened"].all()
    assert (info_t["status"] == STATUS_NOMINAL).all() and not safe.any()


def test_a_pair_due_at_the_junction_together_is_held():
    """The same streams, both 0.7 km before their exits: they reach the junction at the
    same time, and the barrier sees the conflict as ``closest_approach`` does."""
    a = _state(A_EXIT, A_AXIS, 700.0)
    b = _state(B_EXIT, B_AXIS, 700.0)
    ra, rb = _route(A_EXIT, A_AXIS), _route(B_EXIT, B_AXIS)
    assert _h(NAME, a, b, ra, rb) < -0.9
    _, info = _one_step(NAME, [a, b], [ra, rb])
    assert info["intervened"].all()


def test_the_look_ahead_never_falls_below_the_straight_steps():
    """An aircraft at its turn (A 10 m before its exit) closing head-on on one 300 m away:
    the straight part looks T_s' = 6 s ahead, within which they would meet, so h < 0."""
    a = _state(A_EXIT, A_AXIS, 10.0)
    b = a.copy()
    b[:2] = a[:2] + 300.0 * A_AXIS
    b[2] = a[2] + np.pi
    ra = _route(A_EXIT, A_AXIS)
    assert _h(NAME, a, b, ra, np.zeros(10)) < -0.9


def test_a_turn_begun_late_is_held_by_the_straight_steps():
    """A flies east 100 m before a 90 deg left turn at (0, 0); B comes the other way 60 m
    north of A's line, 500 m ahead, 70 m/s each. On the corner path A turns north at the
    corner and the two pass 0.17 km apart, clear of the barrier's 0.16 km; but a turn
    begun there is an arc of 0.93 km radius at the ``paper`` turn rate that carries A
    east of the corner, toward B: the straight part sees the 60 m miss 3.6 s on, and h
    is its value."""
    ra = np.array([1.0, -2000.0, 0.0, 1.0, 0.0, 2000.0, 0.0, 150.0, 0.0, 1.0])
    a = np.array([-100.0, 0.0, 0.0, 70.0])
    b = np.array([400.0, 60.0, np.pi, 70.0])
    model = get_barrier_model(NAME)
    prm = CBFConfig(dynamics=DYN).barrier_params()
    z = np.concatenate((a, b, np.zeros(2), ra, np.zeros(10)))[None]
    corner_only = prm.copy()
    corner_only[2] = 0.0  # dt 0: the straight part is the current distance, 0.40 km
    s = prm[0]
    assert np.sqrt(model.evaluate_pairs(z, corner_only)[0, 0] + 1.0) * s == pytest.approx(
        169.7, abs=0.1
    )
    h = model.evaluate_pairs(z, prm)[0, 0]
    assert np.sqrt(h + 1.0) * s == pytest.approx(60.0, abs=1e-6)
    six_s = prm.copy()
    six_s[1] = 6.0
    ref = get_barrier_model("closest_approach").evaluate_pairs(z[:, :10], six_s)[0, 0]
    assert h == pytest.approx(ref, abs=1e-12)


def test_compiled_terms_match_the_casadi_virtual_machine():
    rng = np.random.default_rng(9)
    P = 64
    states = [
        _state(A_EXIT, A_AXIS, d, v)
        for d, v in zip(rng.uniform(0, 2000, P), rng.uniform(31, 90, P), strict=True)
    ]
    others = [
        _state(B_EXIT, B_AXIS, d, v)
        for d, v in zip(rng.uniform(0, 2000, P), rng.uniform(31, 90, P), strict=True)
    ]
    x, y = np.array(states), np.array(others)
    x[:, 2] += rng.uniform(-0.3, 0.3, P)
    u = rng.uniform(-0.05, 0.05, (P, 2))
    ra = np.tile(_route(A_EXIT, A_AXIS), (P, 1))
    rb = np.tile(_route(B_EXIT, B_AXIS), (P, 1))
    z = np.concatenate((x, y, u, ra, rb), 1)
    prm = CBFConfig(dynamics=DYN).barrier_params()
    compiled = get_barrier_model(NAME).evaluate_pairs(z, prm)
    vm = BarrierModel(NAME, backend="casadi").evaluate_pairs(z, prm)
    assert np.allclose(compiled, vm, rtol=1e-12, atol=1e-12)
