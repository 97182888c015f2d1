"""The brake-and-turn-away command where the CBF filter cannot certify separation, and the
two intervention counts (``intervened``: > 1% of an actuator range; ``intervened_any``)."""

from __future__ import annotations

import numpy as np
import pytest

from layered_atm.config import DynamicsConfig
from layered_atm.dynamics import step_dynamics
from layered_atm.validation import ConfigError
from safety import (
    STATUS_EVADE,
    STATUS_NOMINAL,
    STATUS_SLACK,
    STATUS_SOLVED,
    CBFConfig,
    CBFFilter,
    input_box,
)
from safety.barriers import BARRIERS, FIRST_ORDER, get_barrier_model
from safety.cbf_filter import EVADE_TRIGGERS

PROFILES = ("paper", "authors_code")
SOLVERS = ("fast", "cvxpy")


def _pair_call(filt: CBFFilter, own: np.ndarray, nominal: np.ndarray):
    """Filter two aircraft that see each other."""
    return filt.filter(own, nominal, own[::-1, None, :])


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("evasion", ("bearing", "predictive"))
def test_infeasible_head_on_brakes_and_turns_away(profile, solver, evasion):
    """100 m apart head-on at 175 kt, both commanded to full acceleration: no command
    recovers the separation; both brake as hard as allowed and turn right at full rate
    (either evasion rule)."""
    dyn = DynamicsConfig.from_profile(profile)
    filt = CBFFilter(CBFConfig(dynamics=dyn, solver=solver, evasion=evasion))
    own = np.array([[0.0, 0.0, 0.0, 90.0], [100.0, 0.0, np.pi, 90.0]])
    nominal = np.array([[0.0, dyn.a_max_mps2], [0.0, dyn.a_max_mps2]])
    safe, info = _pair_call(filt, own, nominal)
    lo, _ = input_box(own, dyn, np.full(2, dyn.v_max_mps))
    assert (info["status"] == STATUS_EVADE).all() and info["infeasible"].all()
    assert np.array_equal(safe[:, 1], lo[:, 1]) and (safe[:, 1] < 0).all()
    assert np.array_equal(safe[:, 0], np.full(2, -dyn.omega_max_radps))  # right turns
    assert (info["slack"] > 0).all()


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize(("evasion", "turn"), [("bearing", 1.0), ("predictive", -1.0)])
def test_evasion_against_a_crossing_neighbour(solver, evasion, turn):
    """Aircraft 0 already has neighbour 1 inside its separation, close on its right and
    crossing to its left, and 2 far ahead on its left, and is commanded the other turn:
    ``bearing`` turns left, away from 1's bearing; ``predictive`` sees that this chases
    1 and turns right, behind it. Near v_min the braking keeps v >= v_min."""
    dyn = DynamicsConfig()
    filt = CBFFilter(CBFConfig(dynamics=dyn, solver=solver, evasion=evasion))
    own = np.array(
        [
            [0.0, 0.0, 0.0, dyn.v_min_mps + 0.3],
            [60.0, -60.0, np.pi / 2, 90.0],
            [0.0, 2500.0, -np.pi / 2, 60.0],
        ]
    )
    nb = np.broadcast_to(own, (3, 3, 4)).copy()
    mask = ~np.eye(3, dtype=bool)
    nominal = np.array([[-turn * dyn.omega_max_radps, dyn.a_max_mps2], [0.0, 0.0], [0.0, 0.0]])
    safe, info = filt.filter(own, nominal, nb, mask)
    assert info["status"][0] == STATUS_EVADE
    assert safe[0, 0] == turn * dyn.omega_max_radps
    assert safe[0, 1] == pytest.approx(-0.3 / dyn.dt_s)
    assert own[0, 3] + dyn.dt_s * safe[0, 1] >= dyn.v_min_mps - 1e-12


def _evasion_scores(own, i, neighbours, omega_max, a, dyn, sep_m, steps):
    """The module docstring's score of aircraft ``i``'s held manoeuvres (right, straight,
    left at acceleration ``a``), one aircraft and one step at a time."""
    scores = []
    for omega in (-omega_max, 0.0, omega_max):
        x, least, intrusion = own[i].copy(), np.inf, 0.0
        for k in range(1, steps + 1):
            x = step_dynamics(x, np.array([omega, a]), dyn, np.inf)
            for j in neighbours:
                v = own[j, 3] * np.array([np.cos(own[j, 2]), np.sin(own[j, 2])])
                d = float(np.hypot(*(x[:2] - own[j, :2] - k * dyn.dt_s * v)))
                least = min(least, d)
                intrusion += max(0.0, sep_m - d) ** 2
        scores.append(least if intrusion == 0 else -np.sqrt(intrusion))
    return np.array(scores)


@pytest.mark.parametrize("profile", PROFILES)
def test_predictive_evasion_is_the_best_scored_manoeuvre(profile):
    """``evasion="predictive"``, dense random scenes: every evading aircraft flies the
    manoeuvre of best score over the evasion look-ahead (computed here one aircraft at a
    time): the hardest braking with the best turn, the right turn within ``evade_tie_m``
    of the best, unless holding speed scores more than ``evade_tie_m`` better; both
    choices occur."""
    dyn = DynamicsConfig.from_profile(profile)
    cfg = CBFConfig(dynamics=dyn, evasion="predictive")
    filt = CBFFilter(cfg)
    steps = round(cfg.evade_turn_rad / (dyn.omega_max_radps * dyn.dt_s))
    assert filt.evade_steps == steps == (13 if profile == "paper" else 3)
    rng = np.random.default_rng(5)
    checked = held = 0
    for _ in range(6):
        n = 10
        own = np.column_stack(
            (
                rng.uniform(-500, 500, (n, 2)),
                rng.uniform(-np.pi, np.pi, n),
                rng.uniform(dyn.v_min_mps, dyn.v_max_mps, n),
            )
        )
        nominal = np.column_stack(
            (rng.uniform(-1, 1, n) * dyn.omega_max_radps, np.full(n, dyn.a_max_mps2))
        )
        nb = np.broadcast_to(own, (n, n, 4)).copy()
        safe, info = filt.filter(own, nominal, nb, ~np.eye(n, dtype=bool))
        lo, hi = input_box(own, dyn, np.full(n, dyn.v_max_mps))
        for i in np.flatnonzero(info["status"] == STATUS_EVADE):
            near = [
                j
                for j in range(n)
                if j != i and np.hypot(*(own[j, :2] - own[i, :2])) <= cfg.sensing_range_m
            ]
            args = (near, dyn.omega_max_radps)
            sep = (dyn, cfg.barrier_separation_m, steps)
            braking = _evasion_scores(own, i, *args, lo[i, 1], *sep)
            hold = float(np.clip(0.0, lo[i, 1], hi[i, 1]))
            holding = _evasion_scores(own, i, *args, hold, *sep)
            best, a = int(np.argmax(braking)), lo[i, 1]
            if braking[0] >= braking.max() - cfg.evade_tie_m:
                best = 0
            if holding.max() > braking.max() + cfg.evade_tie_m:
                best, a = int(np.argmax(holding)), hold
                held += 1
            turns = (-dyn.omega_max_radps, 0.0, dyn.omega_max_radps)
            assert safe[i, 0] == pytest.approx(turns[best])
            assert safe[i, 1] == a
            checked += 1
    assert checked >= 5 and 0 < held < checked


def test_auto_evasion_is_predictive_without_a_lead_time_and_bearing_with_one():
    """``evasion="auto"``: dense random scenes give exactly the ``predictive`` commands
    where no lead time is declared and exactly the ``bearing`` ones where one is."""
    dyn = DynamicsConfig()
    rng = np.random.default_rng(11)
    n = 10
    own = np.column_stack(
        (
            rng.uniform(-500, 500, (n, 2)),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(dyn.v_min_mps, dyn.v_max_mps, n),
        )
    )
    nominal = np.column_stack((rng.uniform(-1, 1, n) * dyn.omega_max_radps, np.ones(n)))
    nb, mask = np.broadcast_to(own, (n, n, 4)).copy(), ~np.eye(n, dtype=bool)

    def flown(evasion: str, lead_s: float) -> np.ndarray:
        cfg = CBFConfig(dynamics=dyn, evasion=evasion, lead_time_s=lead_s)
        safe, info = CBFFilter(cfg).filter(own, nominal, nb, mask)
        assert (info["status"] == STATUS_EVADE).sum() >= 3
        return safe

    assert not np.array_equal(flown("predictive", 0.0), flown("bearing", 0.0))
    assert np.array_equal(flown("auto", 0.0), flown("predictive", 0.0))
    assert np.array_equal(flown("auto", 3.0), flown("bearing", 3.0))
    with pytest.raises(ConfigError, match="lead_time_s"):
        CBFFilter(CBFConfig(lead_time_s=-1.0))


@pytest.mark.parametrize("profile", PROFILES)
def test_feasible_scene_is_unchanged_by_the_fallback(profile, monkeypatch):
    """A head-on from 3.34 km (160 m/s closing: predicted to pass 140 m apart at the
    20 s horizon) is resolved without slack: the commands are the QP's, exactly as
    without the fallback."""
    dyn = DynamicsConfig.from_profile(profile)
    filt = CBFFilter(CBFConfig(dynamics=dyn))
    own = np.array([[0.0, 0.0, 0.0, 80.0], [3340.0, 0.0, np.pi, 80.0]])
    nominal = np.zeros((2, 2))
    safe, info = _pair_call(filt, own, nominal)
    assert info["intervened"].all() and not info["infeasible"].any()
    assert not (info["status"] == STATUS_EVADE).any()
    monkeypatch.setattr(CBFFilter, "_evade", lambda *args: None)
    plain, plain_info = _pair_call(filt, own, nominal)
    assert np.array_equal(safe, plain)
    assert np.array_equal(info["status"], plain_info["status"])


def test_fast_and_cvxpy_paths_apply_the_fallback_alike():
    """A dense scene with overlapping pairs: both solver paths give the same commands and
    the same statuses, evasions included."""
    rng = np.random.default_rng(11)
    n = 12
    own = np.column_stack(
        (rng.uniform(-400, 400, (n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(35, 85, n))
    )
    nominal = np.column_stack((rng.uniform(-0.07, 0.07, n), rng.uniform(-1, 2, n)))
    nb = np.broadcast_to(own, (n, n, 4)).copy()
    mask = ~np.eye(n, dtype=bool)
    fast, fi = CBFFilter(CBFConfig()).filter(own, nominal, nb, mask)
    ref, ri = CBFFilter(CBFConfig(solver="cvxpy")).filter(own, nominal, nb, mask)
    assert (fi["status"] == STATUS_EVADE).any()
    assert np.array_equal(fi["status"], ri["status"])
    assert np.allclose(fast, ref, atol=1e-5)


def test_a_wall_that_cannot_be_met_alone_is_no_reason_to_evade():
    """An aircraft about to cross its corridor wall steeply needs the airspace slack for the
    wall row; its neighbour is far and harmless, so separation is met, not infeasible, and
    the command stays the QP's (no evasion): the turn away from the wall at the limit."""
    filt = CBFFilter(CBFConfig(corridor_walls=True))
    own = np.array([[0.0, 95.0, 1.2, 90.0], [-3000.0, -50.0, 0.0, 60.0]])
    cor = dict(
        entry=np.tile([-5000.0, 0.0], (2, 1)),
        axis=np.tile([1.0, 0.0], (2, 1)),
        length=np.full(2, 40000.0),
        width=np.full(2, 200.0),
    )
    safe, info = filt.filter(own, np.zeros((2, 2)), own[::-1, None, :], corridor=cor)
    assert info["status"][0] == STATUS_SOLVED and not info["infeasible"][0]
    assert info["airspace_slack"][0] > 0 and info["slack"][0] == 0.0
    assert safe[0, 0] == -filt.config.dynamics.omega_max_radps
    assert info["h_min"][0] > 0


def test_intervention_counts_above_one_percent_and_any_change():
    """A nominal turn rate 1e-5 rad/s beyond the limit is clipped: a change (any), but
    below 1% of the turn-rate range."""
    cfg = CBFConfig()
    assert cfg.intervention_tol == 0.01
    dyn = cfg.dynamics
    filt = CBFFilter(cfg)
    own = np.array([[0.0, 0.0, 0.0, 60.0], [0.0, 20000.0, 0.0, 60.0]])
    nominal = np.array([[dyn.omega_max_radps + 1e-5, 0.0], [0.0, 0.0]])
    safe, info = filt.filter(own, nominal, own[::-1, None, :])
    assert (info["status"] == STATUS_NOMINAL).all()
    assert info["intervened_any"].tolist() == [True, False]
    assert not info["intervened"].any()
    nominal[0, 0] = dyn.omega_max_radps * 1.5
    _, info = filt.filter(own, nominal, own[::-1, None, :])
    assert info["intervened"].tolist() == [True, False]


def _closest_approach_h(xi: np.ndarray, xj: np.ndarray, sep_m: float, horizon_s: float) -> float:
    """The ``closest_approach`` barrier of one pair (numpy, as in its docstring)."""
    r = xi[:2] - xj[:2]
    w = xi[3] * np.array([np.cos(xi[2]), np.sin(xi[2])]) - xj[3] * np.array(
        [np.cos(xj[2]), np.sin(xj[2])]
    )
    t = np.clip(-(r @ w) / (w @ w + 1e-6), 0.0, horizon_s)
    m = r + t * w
    return float(m @ m / sep_m**2 - 1.0)


def _next_h_at_share(cfg: CBFConfig, xi, u, xj, share: float) -> float:
    """Aircraft i's part of the pair barrier at the next step when the neighbour takes the
    rest: h(F(x_i, u), F(x_j, 0)) - (1 - share) h(F(x_i, 0), F(x_j, 0))."""
    dyn, s, T = cfg.dynamics, cfg.barrier_separation_m, cfg.horizon_s
    zero = np.zeros(2)
    xj1 = step_dynamics(xj, zero, dyn, np.inf)  # commands in the input box: F(x, u)
    moved = _closest_approach_h(step_dynamics(xi, u, dyn, np.inf), xj1, s, T)
    held = _closest_approach_h(step_dynamics(xi, zero, dyn, np.inf), xj1, s, T)
    return moved - (1.0 - share) * held


def _condition_at_share(cfg: CBFConfig, xi, u, xj, share: float) -> float:
    """Aircraft i's part of the separation condition, Delta_i(u) + share c0: its part of
    the next step's barrier less share (1 - gamma) h(X)."""
    now = _closest_approach_h(xi, xj, cfg.barrier_separation_m, cfg.horizon_s)
    return _next_h_at_share(cfg, xi, u, xj, share) - share * (1.0 - cfg.gamma) * now


def test_evade_trigger_defaults_and_validation():
    """By default ``safe_set`` and the ``auto`` evasion under ``paper``, ``condition`` and
    ``bearing`` under ``authors_code``, ``condition`` for a barrier of relative degree 2;
    ``safe_set`` only for the relative-degree-1 barriers; bad values name the field."""
    cfg = CBFConfig()
    assert (cfg.evade_trigger, cfg.evasion) == ("safe_set", "auto")
    cfg = CBFConfig(dynamics=DynamicsConfig.from_profile("authors_code"))
    assert (cfg.evade_trigger, cfg.evasion) == ("condition", "bearing")
    assert CBFConfig(barrier="hocbf_distance").evade_trigger == "condition"
    CBFConfig(barrier="hocbf_distance").validate()
    CBFConfig(barrier="route", evade_trigger="safe_set").validate()
    with pytest.raises(ConfigError, match="evade_trigger='safe_set' needs a barrier"):
        CBFConfig(barrier="hocbf_distance", evade_trigger="safe_set").validate()
    with pytest.raises(ConfigError, match="evade_trigger"):
        CBFConfig(evade_trigger="always").validate()
    for name in BARRIERS:  # the safe-set test reads c = h(F(X, u)) - (1 - gamma) h(X)
        assert (get_barrier_model(name).relative_degree == 1) == (name in FIRST_ORDER)


# Two streams converging on a merge, 2.3 km apart (a scene of a held-out merge): the
# straight-line prediction closes fast at the horizon, so the gamma decay rate cannot be
# met, but the pair stays predicted clear.
CONVERGING = np.array(
    [
        [-1390.86771, 83.043073, 0.149446, 67.019211],
        [209.022084, 1733.252779, -1.69625, 64.236496],
    ]
)
CONVERGING_NOMINAL = np.array([[0.00726, -1.0], [-0.018978, 2.0]])


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_pair_that_stays_clear_keeps_the_qp_command(solver):
    """The QP needs slack for aircraft 1 (the decay rate cannot be met): ``condition``
    replaces its command by the evasion, ``safe_set`` keeps the QP's command, whose next
    step keeps the pair in the safe set at its share (checked with the numpy barrier)."""
    cfgs = {t: CBFConfig(gamma=0.6, solver=solver, evade_trigger=t) for t in EVADE_TRIGGERS}
    nb = CONVERGING[::-1, None]
    out = {t: CBFFilter(c).filter(CONVERGING, CONVERGING_NOMINAL, nb) for t, c in cfgs.items()}
    assert out["condition"][1]["status"][1] == STATUS_EVADE
    safe, info = out["safe_set"]
    assert info["status"][1] == STATUS_SLACK and info["infeasible"][1]
    assert info["h_min"][1] > 0
    cfg = cfgs["safe_set"]
    kept = _next_h_at_share(cfg, CONVERGING[1], safe[1], CONVERGING[0], cfg.responsibility)
    assert kept >= -cfg.fallback_tol
    assert out["condition"][0][1, 1] == safe[1, 1] == -1.0  # both brake at the limit


def test_safe_set_trigger_evades_exactly_where_the_pair_would_leave_the_safe_set(monkeypatch):
    """Dense random scenes: an aircraft whose QP needed slack flies the evasion under
    ``safe_set`` exactly where the QP's command fails, toward some neighbour, both its
    part of the separation condition and its part of the next step's barrier (by more
    than fallback_tol; numpy barrier), and keeps the QP's command otherwise; ``condition``
    replaces every command ``safe_set`` replaces, and more (gamma 0.3, where the decay
    rate binds far from the safe set's boundary)."""
    rng = np.random.default_rng(7)
    gamma = 0.3
    cfg = CBFConfig(gamma=gamma, evade_trigger="safe_set")
    kept = evaded = 0
    for _ in range(20):
        n = 16
        own = np.column_stack(
            (
                rng.uniform(-1500, 1500, (n, 2)),
                rng.uniform(-np.pi, np.pi, n),
                rng.uniform(60, 90, n),
            )
        )
        nominal = np.column_stack((rng.uniform(-0.07, 0.07, n), rng.uniform(-1, 2, n)))
        nb = np.broadcast_to(own, (n, n, 4)).copy()
        mask = ~np.eye(n, dtype=bool)
        runs = {
            t: CBFFilter(CBFConfig(gamma=gamma, evade_trigger=t)).filter(own, nominal, nb, mask)
            for t in EVADE_TRIGGERS
        }
        with monkeypatch.context() as m:
            m.setattr(CBFFilter, "_evade", lambda *args: None)
            qp_cmd, qp_info = CBFFilter(cfg).filter(own, nominal, nb, mask)
        status = runs["safe_set"][1]["status"]
        for i in np.flatnonzero(qp_info["status"] == STATUS_SLACK):
            r, tol = cfg.responsibility, cfg.fallback_tol
            leaves = any(
                _next_h_at_share(cfg, own[i], qp_cmd[i], own[j], r) < -tol
                and _condition_at_share(cfg, own[i], qp_cmd[i], own[j], r) < -tol
                for j in range(n)
                if j != i
            )
            assert (status[i] == STATUS_EVADE) == leaves
            if leaves:
                assert runs["condition"][1]["status"][i] == STATUS_EVADE
                evaded += 1
            else:
                assert np.array_equal(runs["safe_set"][0][i], qp_cmd[i])
                kept += runs["condition"][1]["status"][i] == STATUS_EVADE
    assert kept >= 1 and evaded >= 3
