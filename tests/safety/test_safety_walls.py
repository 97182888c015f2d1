"""Corridor-wall barrier (``CBFConfig(corridor_walls=True)``): stays inside, off changes
nothing, is second to separation (lexicographic: separation is never traded for a wall,
walls are kept where separation allows), never NaN; the compiled QP kernel against its
numpy transcription, soft and hard rows."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from qp_oracle import solve_batch_numpy

from layered_atm.config import DynamicsConfig
from layered_atm.dynamics import step_dynamics
from layered_atm.validation import ConfigError
from safety import (
    STATUS_EVADE,
    STATUS_SOLVED,
    CBFConfig,
    CBFFilter,
    QPBatch,
    input_box,
    solve_batch,
)

# the wall-priority mechanism is shown where the QP resolves a head-on by turning
EQUAL_WEIGHTS = {"weight_omega": 1.0, "horizon_s": 30.0, "gamma": 0.3}

HYP = settings(
    max_examples=25, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow]
)
PROFILES = ("paper", "authors_code")
WIDTH_M = 200.0


def corridor(n: int, width: float = WIDTH_M, length: float = 40000.0) -> dict:
    """One corridor along +x from (-100, 0), for n aircraft of one environment."""
    return dict(
        entry=np.tile([-100.0, 0.0], (1, n, 1)),
        axis=np.tile([1.0, 0.0], (1, n, 1)),
        length=np.full((1, n), length),
        width=np.full((1, n), width),
    )


def fly(
    state: np.ndarray,
    nominal: np.ndarray,
    dyn: DynamicsConfig,
    steps: int,
    filt: CBFFilter | None,
    cor: dict | None,
) -> tuple[float, int]:
    """Max |lateral deviation| over the samples (each step is a straight segment, so the
    samples bound the between-step deviation too) and the slack events."""
    n = state.shape[0]
    vmax = np.full(n, dyn.v_max_mps)
    act = np.ones((1, n), dtype=bool)
    d_max, slack = float(np.abs(state[:, 1]).max()), 0
    for _ in range(steps):
        u = nominal
        if filt is not None:
            u_w, info = filt.filter_world(state[None], act, nominal[None], vmax[None], corridor=cor)
            assert np.isfinite(u_w).all()
            u = u_w[0]
            slack += int((info["infeasible"] | (info["airspace_slack"] > 0)).sum())
        state = step_dynamics(state, u, dyn, vmax)
        d_max = max(d_max, float(np.abs(state[:, 1]).max()))
    return d_max, slack


@pytest.mark.parametrize("profile", PROFILES)
def test_walls_keep_an_aircraft_steering_out_inside(profile):
    """Random recoverable starts (predicted deviation inside the walls, h >= 0) and a nominal
    turn towards a wall: without the wall rows it leaves through the wall, with them it
    never does, without slack."""
    dyn = DynamicsConfig.from_profile(profile)
    cfg = CBFConfig(dynamics=dyn, corridor_walls=True)
    filt = CBFFilter(cfg)
    rng = np.random.default_rng(11)
    half = 0.5 * WIDTH_M - cfg.wall_margin_m
    for _ in range(6):
        v = rng.uniform(dyn.v_min_mps, dyn.v_max_mps)
        d0 = rng.uniform(-40.0, 40.0)
        side = rng.choice([-1.0, 1.0])
        phi = np.clip(rng.uniform(-0.03, 0.03), -1, 1)
        if abs(d0 + cfg.wall_horizon_s * v * np.sin(phi)) > half:
            phi = 0.0
        state = np.array([[0.0, d0, phi, v]])
        nominal = np.array(
            [
                [
                    side * rng.uniform(0.2, 1.0) * dyn.omega_max_radps,
                    rng.uniform(dyn.a_min_mps2, dyn.a_max_mps2),
                ]
            ]
        )
        d_plain, _ = fly(state, nominal, dyn, 120, None, None)
        assert d_plain > 0.5 * WIDTH_M, "the nominal must leave through a wall"
        d_safe, slack = fly(state, nominal, dyn, 120, filt, corridor(1))
        # inside the wall; the margin itself holds up to the linearisation error (< 1 cm)
        assert d_safe <= 0.5 * WIDTH_M and d_safe <= half + 0.01 and slack == 0


def test_walls_off_or_no_corridor_change_nothing():
    dyn = DynamicsConfig.from_profile("paper")
    rng = np.random.default_rng(3)
    n = 6
    state = np.column_stack(
        (
            rng.uniform(0, 3000, n),
            rng.uniform(-90, 90, n),
            rng.uniform(-0.2, 0.2, n),
            rng.uniform(40, 85, n),
        )
    )[None]
    nominal = np.column_stack((rng.uniform(-0.07, 0.07, n), rng.uniform(-1, 1, n)))[None]
    act = np.ones((1, n), dtype=bool)
    vmax = np.full((1, n), dyn.v_max_mps)
    off = CBFFilter(CBFConfig(dynamics=dyn))
    on = CBFFilter(CBFConfig(dynamics=dyn, corridor_walls=True))
    base, info = off.filter_world(state, act, nominal, vmax)
    for filt, cor in ((off, corridor(n)), (on, None)):
        safe, inf2 = filt.filter_world(state, act, nominal, vmax, corridor=cor)
        assert np.array_equal(safe, base)
        assert np.isinf(inf2["wall_h_min"]).all()
    safe_on, info_on = on.filter_world(state, act, nominal, vmax, corridor=corridor(n))
    assert np.isfinite(info_on["wall_h_min"]).all()  # all inside: the rows were there


@pytest.mark.parametrize("solver", ("fast", "cvxpy"))
def test_separation_wins_where_it_conflicts_with_a_wall(solver):
    """Head-on traffic 800 m ahead of an aircraft 15 m inside the left wall's margin (equal
    weights, 30 s look-ahead: the QP turns to dodge): without walls it dodges towards the
    wall with no slack. With the wall rows the separation is still met without slack (no
    evasion, the same separation slack), and the wall gives way: airspace slack, and a
    command that keeps the separation rows (the exact separation condition holds up to the
    filter's linearisation tolerance ``fallback_tol``)."""
    dyn = DynamicsConfig.from_profile("paper")
    own = np.array([[0.0, 85.0, 0.0, 60.0]])
    traffic = np.array([[[800.0, 20.0, np.pi, 60.0]]])
    cor = {k: v[0] for k, v in corridor(1).items()}
    out = {}
    for walls in (False, True):
        cfg = CBFConfig(
            dynamics=dyn,
            barrier="closest_approach",  # the pair inputs below
            corridor_walls=walls,
            solver=solver,
            **EQUAL_WEIGHTS,
        )
        filt = CBFFilter(cfg)
        out[walls] = filt.filter(own, np.zeros((1, 2)), traffic, corridor=cor)
    free, info_free = out[False]
    walled, info_walled = out[True]
    assert info_free["slack"][0] < 1e-9 and free[0, 0] > 0.05  # dodges left, to the wall
    assert info_walled["slack"][0] < 1e-9 and not info_walled["infeasible"][0]
    assert info_walled["status"][0] != STATUS_EVADE
    assert info_walled["airspace_slack"][0] > 0.0
    z = np.concatenate((own, traffic[0], walled), axis=1)
    h, c0, delta = filt.model.evaluate_pairs(z, filt.params)[0, :3]
    assert delta + cfg.responsibility * c0 >= -cfg.fallback_tol


@pytest.mark.parametrize("solver", ("fast", "cvxpy"))
def test_walls_are_kept_where_separation_allows(solver):
    """A nominal turn towards the left wall and a slower aircraft 700 m ahead in trail:
    braking keeps the separation and turning back keeps the wall, so both hold without any
    slack while it flies 60 s (and without the walls it leaves the corridor)."""
    dyn = DynamicsConfig.from_profile("paper")
    state = np.array([[0.0, 40.0, 0.02, 65.0], [700.0, 40.0, 0.0, 50.0]])
    nominal = np.array([[0.3 * dyn.omega_max_radps, 0.5], [0.0, 0.0]])
    cor = corridor(2)
    for walls in (False, True):
        cfg = CBFConfig(dynamics=dyn, corridor_walls=walls, solver=solver)
        filt = CBFFilter(cfg)
        s = state.copy()
        vmax = np.full(2, dyn.v_max_mps)
        d_max, sep_min, slack = 0.0, np.inf, 0.0
        for _ in range(60):
            u, info = filt.filter_world(s[None], np.ones((1, 2), bool), nominal[None],
                                        vmax[None], corridor=cor)  # fmt: skip
            slack = max(slack, info["slack"].max(), info["airspace_slack"].max())
            s = step_dynamics(s, u[0], dyn, vmax)
            d_max = max(d_max, abs(s[0, 1]))
            sep_min = min(sep_min, np.hypot(*(s[0, :2] - s[1, :2])))
        assert sep_min >= cfg.separation_m
        if walls:
            assert d_max <= 0.5 * WIDTH_M - cfg.wall_margin_m + 0.01 and slack < 1e-9
        else:
            assert d_max > 0.5 * WIDTH_M


@HYP
@given(st.integers(0, 2**31 - 1))
def test_separation_is_never_traded_for_walls(seed):
    """Random dense scenes in a corridor, one SQP pass, every pair's row in the QP: the
    separation slack with walls is the one without (stage 1 is the same QP), and the
    command with walls meets every separation row relaxed by it (stage 2 keeps them)."""
    rng = np.random.default_rng(seed)
    dyn = DynamicsConfig.from_profile("paper")
    n = 6
    own = np.column_stack(
        (
            rng.uniform(0, 2000, n),
            rng.uniform(-95, 95, n),
            rng.uniform(-0.6, 0.6, n) + np.pi * (rng.random(n) < 0.3),
            rng.uniform(dyn.v_min_mps, dyn.v_max_mps, n),
        )
    )
    nominal = np.column_stack((rng.uniform(-0.1, 0.1, n), rng.uniform(-3, 3, n)))
    nb = np.broadcast_to(own, (n, n, 4)).copy()
    mask = ~np.eye(n, dtype=bool)
    cor = {k: v[0] for k, v in corridor(n).items()}
    kw = dict(
        dynamics=dyn, barrier="closest_approach", sqp_iterations=1, max_rows=16, fallback_tol=1e9
    )
    plain = CBFFilter(CBFConfig(**kw))
    walled = CBFFilter(CBFConfig(corridor_walls=True, **kw))
    _, info0 = plain.filter(own, nominal, nb, mask, corridor=cor)
    u1, info1 = walled.filter(own, nominal, nb, mask, corridor=cor)
    assert np.array_equal(info0["slack"], info1["slack"])
    lo, hi = input_box(own, dyn, np.full(n, dyn.v_max_mps))
    u_bar = np.clip(nominal, lo, hi)
    bi, bk = np.nonzero(mask)
    z = np.concatenate((own[bi], nb[bi, bk], u_bar[bi]), axis=1)
    t = walled.model.evaluate_pairs(z, walled.params)
    lb = (t[:, 3:5] * u_bar[bi]).sum(1) - t[:, 2] - walled.config.responsibility * t[:, 1]
    lhs = (t[:, 3:5] * u1[bi]).sum(1) + info1["slack"][bi]
    assert np.all(lhs >= lb - 1e-7 * (1.0 + np.abs(lb)))


@pytest.mark.parametrize("solver", ("fast", "cvxpy"))
def test_unrecoverable_wall_uses_slack_never_nan(solver):
    """At the wall, heading straight at it at v_max: no command keeps it inside."""
    dyn = DynamicsConfig.from_profile("paper")
    filt = CBFFilter(CBFConfig(dynamics=dyn, corridor_walls=True, solver=solver))
    own = np.array([[0.0, 95.0, 1.2, dyn.v_max_mps]])
    cor = {k: v[0] for k, v in corridor(1).items()}
    safe, info = filt.filter(own, np.zeros((1, 2)), np.zeros((1, 0, 4)), corridor=cor)
    assert np.isfinite(safe).all()
    assert info["status"][0] == STATUS_SOLVED and info["airspace_slack"][0] > 0
    assert info["slack"][0] < 1e-9 and not info["infeasible"][0]
    assert safe[0, 0] == pytest.approx(-dyn.omega_max_radps)  # turns away at the limit


@HYP
@given(st.integers(0, 2**31 - 1))
def test_wall_rows_finite_and_fast_matches_cvxpy(seed):
    rng = np.random.default_rng(seed)
    dyn = DynamicsConfig.from_profile("paper")
    n = 5
    own = np.column_stack(
        (
            rng.uniform(-200, 3000, n),
            rng.uniform(-120, 120, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(dyn.v_min_mps, dyn.v_max_mps, n),
        )
    )
    nominal = np.column_stack((rng.uniform(-0.2, 0.2, n), rng.uniform(-3, 3, n)))
    nb = np.broadcast_to(own, (n, n, 4)).copy()
    mask = ~np.eye(n, dtype=bool)
    cor = {k: v[0] for k, v in corridor(n, width=rng.uniform(100, 400)).items()}
    out = []
    for solver in ("fast", "cvxpy"):
        filt = CBFFilter(CBFConfig(dynamics=dyn, corridor_walls=True, solver=solver))
        safe, info = filt.filter(own, nominal, nb, mask, corridor=cor)
        assert np.isfinite(safe).all() and np.isfinite(info["slack"]).all()
        assert np.all(np.abs(safe[:, 0]) <= dyn.omega_max_radps + 1e-12)
        out.append(safe)
    assert np.allclose(out[0], out[1], atol=1e-5)


def test_corridor_argument_errors():
    filt = CBFFilter(CBFConfig(corridor_walls=True))
    s = np.zeros((1, 2, 4))
    s[0, 1, 0] = 5000.0
    args = (s, np.ones((1, 2), bool), np.zeros((1, 2, 2)), np.full((1, 2), 90.0))
    with pytest.raises(ConfigError, match="keys"):
        filt.filter_world(*args, corridor={"entry": np.zeros((1, 2, 2))})
    bad = corridor(2)
    bad["width"] = np.ones(2)
    with pytest.raises(ConfigError, match="width"):
        filt.filter_world(*args, corridor=bad)
    with pytest.raises(ConfigError, match="wall_horizon_s"):
        CBFFilter(CBFConfig(corridor_walls=True, wall_horizon_s=0.5))


# ------------------------------------------------------------------ compiled QP kernel
@st.composite
def qp_batches(draw):
    seed = draw(st.integers(0, 2**31 - 1))
    K = draw(st.integers(0, 8))
    B = 8
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(B, K, 2)) * [30.0, 1.0]
    lb = rng.normal(size=(B, K)) * draw(st.sampled_from([0.7, 5.0, 50.0]))
    mask = rng.random((B, K)) < 0.8
    lo = np.column_stack((np.full(B, -0.075), rng.uniform(-1.0, 0.0, B)))
    hi = np.column_stack((np.full(B, 0.075), rng.uniform(0.0, 2.0, B)))
    if draw(st.booleans()):
        hi[:, 1] = lo[:, 1]  # speed at a limit: degenerate acceleration box
    nom = rng.uniform(lo * 1.3, hi * 1.3)
    soft = None
    if draw(st.booleans()):  # hard rows too: met or not at the clipped nominal
        soft = rng.random((B, K)) < 0.6
        c = np.clip(nom, lo, hi)
        met = rng.random((B, K)) < 0.8
        gc = np.einsum("bkj,bj->bk", G, c)
        lb = np.where(~soft & met, np.minimum(lb, gc - 1e-3), lb)
    w = np.array([1 / 0.075**2, 1 / 9.0])
    return QPBatch(G, lb, mask, lo, hi, nom, w, 1e3, 1e2, soft)


@settings(max_examples=60, deadline=None, database=None)
@given(qp_batches())
def test_compiled_solver_matches_numpy_enumeration(p):
    a, b = solve_batch(p), solve_batch_numpy(p)
    assert np.allclose(a.u, b.u, atol=1e-8) and np.allclose(a.s, b.s, atol=1e-8)
    assert np.array_equal(a.status, b.status) and np.array_equal(a.active, b.active)
