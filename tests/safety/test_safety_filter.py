"""Unit and property tests: symbolic terms, QP solvers, minimal modification, bad input."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from safety_encounters import missed_now_received_before

from layered_atm.config import DynamicsConfig
from layered_atm.dynamics import step_dynamics
from layered_atm.validation import ConfigError
from safety import (
    STATUS_EVADE,
    STATUS_INACTIVE,
    STATUS_NOMINAL,
    STATUS_SLACK,
    BarrierModel,
    CBFConfig,
    CBFFilter,
    QPBatch,
    check_control_affine,
    get_barrier_model,
    input_box,
    solve_batch,
)
from safety.constraint_rows import build_rows
from safety.qp_reference import ReferenceSolver

HYP = settings(
    max_examples=25, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow]
)
BARRIER_NAMES = ("closest_approach", "hocbf_distance")


def _random_pairs(rng: np.random.Generator, n: int) -> np.ndarray:
    xi = np.column_stack(
        (rng.uniform(-3000, 3000, (n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(31, 90, n))
    )
    xj = np.column_stack(
        (rng.uniform(-3000, 3000, (n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(31, 90, n))
    )
    u = np.column_stack((rng.uniform(-0.07, 0.07, n), rng.uniform(-1, 2, n)))
    return np.concatenate((xi, xj, u), axis=1)


# ------------------------------------------------------------------ symbolic model
def test_relative_degrees_and_control_affinity():
    ca_model = get_barrier_model("closest_approach")
    d_model = get_barrier_model("hocbf_distance")
    assert ca_model.relative_degree == 1 and ca_model.continuous_relative_degree == 1
    assert d_model.relative_degree == 2 and d_model.continuous_relative_degree == 2
    check_control_affine()
    with pytest.raises(ConfigError, match="control-affine"):
        check_control_affine(lambda x, u: ca.vertcat(x[3], x[3], u[0] ** 2, u[1]))


def test_casadi_step_matches_simulator():
    model = get_barrier_model("closest_approach")
    cfg = CBFConfig()
    rng = np.random.default_rng(1)
    z = _random_pairs(rng, 20)
    for row in z:
        x, u = row[:4], row[8:10]
        sym = np.asarray(model.step_function(x, u, cfg.barrier_params())).ravel()
        ref = step_dynamics(x, u, cfg.dynamics, cfg.dynamics.v_max_mps)
        assert np.allclose(sym[[0, 1, 3]], ref[[0, 1, 3]], atol=1e-9)
        assert math.isclose(math.cos(sym[2]), math.cos(ref[2]), abs_tol=1e-12)


@pytest.mark.parametrize("name", BARRIER_NAMES)
def test_next_step_terms_against_finite_differences(name):
    """Pair outputs (compiled C) = casadi VM, and d c / d u_i = finite differences."""
    model = get_barrier_model(name)
    vm = BarrierModel(name, backend="casadi")
    cfg = CBFConfig(barrier=name, tie_break_m=0.0)
    p = cfg.barrier_params()
    z = _random_pairs(np.random.default_rng(2), 64)
    out = model.evaluate_pairs(z, p)
    assert np.allclose(out, vm.evaluate_pairs(z, p), rtol=1e-12, atol=1e-12)
    eps = 1e-6
    for k in range(16):
        xi, xj, ui = z[k, :4], z[k, 4:8], z[k, 8:10]
        zero = np.zeros(2)

        def c(u, xi=xi, xj=xj, zero=zero):
            return float(model.condition_function(xi, xj, u, zero, p))

        fd = [(c(ui + eps * e) - c(ui - eps * e)) / (2 * eps) for e in np.eye(2)]
        assert np.allclose(out[k, 3:5], fd, rtol=1e-5, atol=1e-6)
        assert math.isclose(out[k, 1], c(zero), rel_tol=1e-12, abs_tol=1e-12)
        assert math.isclose(out[k, 2], c(ui) - c(zero), rel_tol=1e-9, abs_tol=1e-9)


def test_closest_approach_value_and_lie_derivative():
    model = get_barrier_model("closest_approach")
    p = CBFConfig(margin_m=0.0).barrier_params()  # s = 150 m
    # parallel tracks 300 m apart, head-on: miss distance 300 m
    xi, xj = [0, 0, 0, 50], [2000, 300, math.pi, 50]  # t* = 20 s < horizon
    h = float(model.h_function(xi, xj, p))
    assert math.isclose(h, (300 / 150) ** 2 - 1, rel_tol=1e-9)
    d_model = get_barrier_model("hocbf_distance")
    xi_s, xj_s = d_model._sym[0], d_model._sym[1]
    _, lg = d_model.lie_derivatives(d_model.formula(xi_s, xj_s, d_model.prm))
    assert all(lg[k].is_zero() for k in range(lg.numel()))


# ------------------------------------------------------------------ QP solvers
@st.composite
def qp_batches(draw):
    seed = draw(st.integers(0, 2**31 - 1))
    K = draw(st.integers(0, 5))
    B = 6
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(B, K, 2)) * [30.0, 1.0]
    lb = rng.normal(size=(B, K)) * 0.7
    mask = rng.random((B, K)) < 0.8
    lo = np.column_stack((np.full(B, -0.075), rng.uniform(-1.0, 0.0, B)))
    hi = np.column_stack((np.full(B, 0.075), rng.uniform(0.0, 2.0, B)))
    nom = rng.uniform(lo * 1.3, hi * 1.3)
    w = np.array([1 / 0.075**2, 1 / 9.0])
    return QPBatch(G, lb, mask, lo, hi, nom, w, 1e3, 1e2)


@HYP
@given(qp_batches())
def test_fast_solver_matches_cvxpy_reference(p):
    p.validate()
    fast = solve_batch(p)
    ref = ReferenceSolver(p.weights, p.slack_linear, p.slack_quadratic).solve(p)
    assert np.allclose(fast.u, ref.u, atol=1e-5)
    assert np.allclose(fast.s, ref.s, atol=1e-5)


@HYP
@given(qp_batches())
def test_feasible_commands_satisfy_all_rows(p):
    sol = solve_batch(p)
    assert np.isfinite(sol.u).all() and np.isfinite(sol.s).all()
    assert np.all(sol.u >= p.lo - 1e-12) and np.all(sol.u <= p.hi + 1e-12)
    lhs = np.einsum("bkj,bj->bk", p.G, sol.u) + sol.s[:, None]
    assert np.all((lhs >= p.lb - 1e-7 * (1 + np.abs(p.lb))) | ~p.mask)
    ok = sol.s <= 1e-9
    lhs0 = np.einsum("bkj,bj->bk", p.G, sol.u)
    assert np.all((lhs0 >= p.lb - 1e-7 * (1 + np.abs(p.lb))) | ~p.mask | ~ok[:, None])


@HYP
@given(st.integers(0, 2**31 - 1), st.sampled_from(BARRIER_NAMES))
def test_filter_rows_hold_and_speed_stays_in_bounds(seed, barrier):
    """Random dense scenes: returned commands meet actuator and speed rows, never NaN,
    the QP's commands (status != evade) meet the relaxed linearised barrier rows of the
    last pass, and without slack the rows themselves."""
    rng = np.random.default_rng(seed)
    cfg = CBFConfig(barrier=barrier, sqp_iterations=1)
    filt = CBFFilter(cfg)
    dyn = cfg.dynamics
    n = 8
    own = np.column_stack(
        (
            rng.uniform(-1500, 1500, (n, 2)),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(dyn.v_min_mps, dyn.v_max_mps, n),
        )
    )
    nominal = np.column_stack((rng.uniform(-0.2, 0.2, n), rng.uniform(-3, 3, n)))
    nb = np.broadcast_to(own, (n, n, 4)).copy()
    mask = ~np.eye(n, dtype=bool)
    safe, info = filt.filter(own, nominal, nb, mask)
    assert np.isfinite(safe).all()
    assert np.all(np.abs(safe[:, 0]) <= dyn.omega_max_radps + 1e-12)
    v_next = own[:, 3] + dyn.dt_s * safe[:, 1]
    assert np.all(v_next >= dyn.v_min_mps - 1e-9) and np.all(v_next <= dyn.v_max_mps + 1e-9)
    # rows of the (single) pass, linearised at the clipped nominal, none left out
    lo, hi = input_box(own, dyn, np.full(n, dyn.v_max_mps))
    u_bar = np.clip(nominal, lo, hi)
    bi, bk = np.nonzero(mask)
    terms = filt.model.evaluate_pairs(
        np.concatenate((own[bi], nb[bi, bk], u_bar[bi]), axis=1), filt.params
    )
    ptr = np.searchsorted(bi, np.arange(n + 1))
    share = np.full(bi.size, cfg.responsibility)
    level = np.zeros(bi.size, dtype=np.int64)
    G, lb, _, rows, _ = build_rows(np.arange(n), ptr, terms, share, level, u_bar, lo, hi, n)
    qp = rows & (info["status"] != STATUS_EVADE)[:, None]
    lhs = np.einsum("bkj,bj->bk", G, safe)
    tol = 1e-6 * (1 + np.abs(lb))
    assert np.all((lhs + info["slack"][:, None] >= lb - tol) | ~qp)
    feasible = qp & (info["status"] != STATUS_SLACK)[:, None]
    assert np.all((lhs >= lb - tol) | ~feasible)


def test_filter_fast_and_cvxpy_paths_agree():
    rng = np.random.default_rng(5)
    n = 10
    own = np.column_stack(
        (rng.uniform(-1500, 1500, (n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(35, 85, n))
    )
    nominal = np.column_stack((rng.uniform(-0.07, 0.07, n), rng.uniform(-1, 2, n)))
    nb = np.broadcast_to(own, (n, n, 4)).copy()
    mask = ~np.eye(n, dtype=bool)
    fast, _ = CBFFilter(CBFConfig()).filter(own, nominal, nb, mask)
    ref, _ = CBFFilter(CBFConfig(solver="cvxpy")).filter(own, nominal, nb, mask)
    assert np.allclose(fast, ref, atol=1e-5)


# ------------------------------------------------------------------ filter behaviour
@pytest.mark.parametrize("profile", ("paper", "authors_code"))
def test_minimal_modification_when_nominal_is_safe(profile):
    dyn = DynamicsConfig.from_profile(profile)
    filt = CBFFilter(CBFConfig(dynamics=dyn))
    rng = np.random.default_rng(3)
    E, N = 2, 5
    state = np.zeros((E, N, 4))
    state[..., 0] = np.arange(N) * 8000.0  # far apart (beyond the barrier's reach)
    state[..., 1] = rng.uniform(-100, 100, (E, N))
    state[..., 2] = rng.uniform(-np.pi, np.pi, (E, N))
    state[..., 3] = rng.uniform(40, 80, (E, N))
    nominal = np.stack(
        (
            rng.uniform(-dyn.omega_max_radps, dyn.omega_max_radps, (E, N)),
            rng.uniform(dyn.a_min_mps2, dyn.a_max_mps2, (E, N)) * 0.5,
        ),
        axis=-1,
    )
    active = np.ones((E, N), dtype=bool)
    safe, info = filt.filter_world(state, active, nominal, np.full((E, N), dyn.v_max_mps))
    assert np.array_equal(safe, nominal)
    assert not info["intervened"].any() and (info["status"] == STATUS_NOMINAL).all()
    # a pair on diverging parallel tracks 1 km apart: in range, but nothing to do
    own = np.array([[0, 0, 0, 60.0], [0, 1000, 0, 60.0]])
    nom = np.array([[0.01, 0.5], [-0.01, 0.2]])
    safe, info = filt.filter(own, nom, own[::-1, None, :])
    assert np.array_equal(safe, nom) and not info["intervened"].any()


def test_inactive_aircraft_ignored_and_unchanged():
    filt = CBFFilter()
    state = np.array([[[0, 0, 0, 60.0], [600, 0, np.pi, 60.0], [300, 0, 0.5, 60.0]]])
    nominal = np.array([[[0.0, 0.0], [0.0, 0.0], [5.0, 9.0]]])
    active = np.array([[True, True, False]])
    state[0, 2] = np.nan  # inactive slot may hold anything
    safe, info = filt.filter_world(state, active, nominal, np.full((1, 3), 90.0))
    assert np.array_equal(safe[0, 2], nominal[0, 2])
    assert info["status"][0, 2] == STATUS_INACTIVE
    assert info["intervened"][0, :2].all()
    for key in (
        "intervened",
        "delta_omega",
        "delta_a",
        "active_constraints",
        "slack",
        "infeasible",
        "status",
    ):
        assert info[key].shape == (1, 3)
    assert info["nominal"].shape == info["certified"].shape == (1, 3, 2)


def test_infeasible_uses_slack_and_never_nan():
    """Already overlapping head-on at 175 kt: no command can recover; the QP needs slack,
    no NaN, and the command is the brake-and-turn-away one (test_safety_fallback)."""
    filt = CBFFilter()
    own = np.array([[0, 0, 0, 90.0], [100, 0, np.pi, 90.0]])
    safe, info = filt.filter(own, np.zeros((2, 2)), own[::-1, None, :])
    assert np.isfinite(safe).all()
    assert info["infeasible"].all() and (info["slack"] > 0).all()
    assert (info["status"] == STATUS_EVADE).all()


# ------------------------------------------------------------------ bad input
def test_bad_input_errors():
    filt = CBFFilter()
    own = np.array([[0, 0, 0, 60.0], [500, 0, np.pi, 60.0]])
    nb = own[::-1, None, :]
    with pytest.raises(ConfigError, match="own contains NaN"):
        filt.filter(np.array([[np.nan, 0, 0, 60.0], [1, 0, 0, 60]]), np.zeros((2, 2)), nb)
    with pytest.raises(ConfigError, match="nominal has shape"):
        filt.filter(own, np.zeros((2, 3)), nb)
    with pytest.raises(ConfigError, match="neighbors has shape"):
        filt.filter(own, np.zeros((2, 2)), np.zeros((2, 4)))
    with pytest.raises(ConfigError, match="neighbors contains NaN"):
        filt.filter(own, np.zeros((2, 2)), np.full((2, 1, 4), np.nan))
    with pytest.raises(ConfigError, match="state has shape"):
        filt.filter_world(np.zeros((2, 4)), np.ones((2,), bool), np.zeros((2, 2)), 90.0)
    with pytest.raises(ConfigError, match="NaN"):
        s = np.zeros((1, 2, 4))
        s[0, 0, 0] = np.nan
        filt.filter_world(s, np.ones((1, 2), bool), np.zeros((1, 2, 2)), np.full((1, 2), 90.0))
    with pytest.raises(ConfigError, match="active must be a bool"):
        filt.filter_world(np.zeros((1, 2, 4)), np.ones((1, 2)), np.zeros((1, 2, 2)), 90.0)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"gamma": -0.1}, "gamma"),
        ({"gamma": 0.0}, "gamma"),
        ({"gamma2": 1.5}, "gamma2"),
        ({"horizon_s": -1.0}, "horizon_s"),
        ({"horizon_s": 0.5}, "horizon_s"),
        ({"sensing_range_km": 2.0}, "sensing_range_km"),
        ({"barrier": "nope"}, "barrier"),
        ({"solver": "gurobi"}, "solver"),
        ({"weight_omega": -1.0}, "weight_omega"),
        ({"slack_linear": 0.0}, "slack_linear"),
        ({"max_rows": 0}, "max_rows"),
        ({"margin_m": float("nan")}, "margin_m"),
        ({"fallback_tol": -0.1}, "fallback_tol"),
        ({"evasion": "random"}, "evasion"),
        ({"evade_turn_rad": 0.0}, "evade_turn_rad"),
        ({"evade_tie_m": -1.0}, "evade_tie_m"),
        ({"intervention_tol": 0.0}, "intervention_tol"),
    ],
)
def test_bad_config_errors(kw, match):
    with pytest.raises(ConfigError, match=match):
        CBFFilter(CBFConfig(**kw))


def test_the_default_barrier_is_the_profiles():
    """``turn_aware`` under ``paper``, ``closest_approach`` under ``authors_code``; a
    barrier named is kept, and the defaults that depend on it follow it."""
    from safety.cbf_filter import default_barrier

    paper, authors = (DynamicsConfig.from_profile(p) for p in ("paper", "authors_code"))
    assert CBFConfig(dynamics=paper).barrier == default_barrier("paper") == "turn_aware"
    assert CBFConfig(dynamics=authors).barrier == default_barrier("authors_code")
    assert default_barrier("authors_code") == "closest_approach"
    assert CBFConfig(dynamics=paper, barrier="closest_approach").barrier == "closest_approach"
    hocbf = CBFConfig(dynamics=paper, barrier="hocbf_distance")
    assert (hocbf.evade_trigger, hocbf.gamma) == ("condition", 0.6)
    assert CBFConfig(dynamics=paper).evade_trigger == "safe_set"
    with pytest.raises(ConfigError, match="dynamics profile must be one of"):
        default_barrier("fast")


@pytest.mark.parametrize("solver", ["fast", "cvxpy"])
def test_full_responsibility_toward_a_flagged_neighbour(solver):
    """Closing in trail on a neighbour flagged as non-cooperative, an aircraft takes the
    whole condition (responsibility 1), not its half: its command is the one the filter
    gives with ``responsibility=1``, and it brakes harder than toward an unflagged one;
    the flagged aircraft's own command is unchanged."""
    from layered_atm.perception import SensedWorld

    dyn = DynamicsConfig.from_profile("paper")
    state = np.array([[[0.0, 0.0, 0.0, 90.0], [780.0, 0.0, 0.0, 60.0]]])
    active = np.ones((1, 2), dtype=bool)
    nominal = np.zeros((1, 2, 2))
    vmax = np.full((1, 2), dyn.v_max_mps)

    def sensed(flagged):
        zero_key, zero_step = np.zeros(1, dtype=np.uint64), np.zeros(1, dtype=np.int64)
        return SensedWorld(state, active, zero_key, zero_step, 0.0, flagged=flagged)

    filt = CBFFilter(CBFConfig(dynamics=dyn, solver=solver))
    half, _ = filt.filter_world(state, active, nominal, vmax, sensed=sensed(None))
    full, _ = filt.filter_world(
        state, active, nominal, vmax, sensed=sensed(np.array([[False, True]]))
    )
    whole = CBFFilter(CBFConfig(dynamics=dyn, solver=solver, responsibility=1.0))
    want, _ = whole.filter_world(state, active, nominal, vmax, sensed=sensed(None))
    assert half[0, 0, 1] < 0.0  # the follower brakes at all
    assert full[0, 0, 1] < half[0, 0, 1]
    np.testing.assert_allclose(full[0, 0], want[0, 0], atol=1e-9)
    np.testing.assert_array_equal(full[0, 1], half[0, 1])


@pytest.mark.parametrize("age", [1, 3])
@pytest.mark.parametrize(("solver", "cull"), [("fast", True), ("fast", False), ("cvxpy", False)])
def test_a_coasted_neighbour_is_kept_at_the_widened_separation(age, solver, cull):
    """A neighbour missed this step but received ``age`` steps before is kept: aircraft
    0's command is the one the filter gives toward that neighbour received at its coasted
    state with e_k more sensing error (module docstring, "Coasted neighbours"); without
    the receptions of the last steps it is absent and the nominal command passes."""
    from layered_atm.perception import SensedWorld
    from safety.cbf_filter import manoeuvre_error_m

    dyn = DynamicsConfig.from_profile("paper")
    state, sensed, coasted = missed_now_received_before(age)
    active = np.ones((1, 2), dtype=bool)
    nominal = np.zeros((1, 2, 2))
    vmax = np.full((1, 2), dyn.v_max_mps)
    filt = CBFFilter(CBFConfig(dynamics=dyn, solver=solver, pair_cull=cull))
    got, info = filt.filter_world(state, active, nominal, vmax, sensed=sensed)
    assert info["intervened"][0, 0]
    e_k = manoeuvre_error_m(dyn, age * dyn.dt_s)
    assert e_k == pytest.approx(3.52 * age**2, rel=1e-3)  # paper: 90 m/s x 0.075 rad/s, 2 m/s^2
    wide = CBFFilter(CBFConfig(dynamics=dyn, solver=solver, pair_cull=cull, sensing_error_m=e_k))
    seen = state.copy()
    seen[0, 1] = coasted
    zero = (np.zeros(1, dtype=np.uint64), np.zeros(1, dtype=np.int64))
    received = SensedWorld(seen, active, *zero, 0.0)
    want, _ = wide.filter_world(seen, active, nominal, vmax, sensed=received)
    np.testing.assert_allclose(got[0, 0], want[0, 0], atol=1e-9)
    blind = SensedWorld(state, active, sensed.key, sensed.step, 0.5)
    alone, blind_info = filt.filter_world(state, active, nominal, vmax, sensed=blind)
    assert not blind_info["intervened"][0, 0]
    np.testing.assert_array_equal(alone[0, 0], nominal[0, 0])
