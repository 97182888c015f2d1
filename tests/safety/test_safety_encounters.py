"""Scripted encounters: the nominal command loses separation, the filtered one never does.

Separation is measured exactly between steps (segment closest approach within each step).

Recoverable starts. Head-on at the turn limit: both aircraft turning right by phi gain a
lateral separation 2 R (1 - cos phi), R = v / omega_max, while closing by 2 R sin(phi);
0.15 km needs D >= D_geo = 2 R sin(acos(1 - 0.15 km / 2R)) (0.84 km at 175 kt, paper
dynamics; :func:`head_on_min_start_m`). The filter is minimally invasive, so it turns
later than "full turn from the first step" and needs a reserve on top of D_geo. Starts are
drawn with D >= max(2 D_geo, 3 km) (20 s to go at 175 kt each) and within the sensing
range; crossing / converging encounters meet in 22-30 s. All with
small lateral / heading perturbations (the exactly symmetric case is included), so that
the straight-flight nominal loses separation every time.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from safety_encounters import (
    SEP_M,
    aircraft,
    head_on_min_start_m,
    simulate,
)

from layered_atm.config import DynamicsConfig
from layered_atm.dynamics import step_dynamics, wrap_angle
from layered_atm.units import KT_TO_MPS
from safety import CBFConfig, CBFFilter

PROFILES = ("paper", "authors_code")
N_SEEDS = int(os.environ.get("SAFETY_TEST_SEEDS", "12"))


def make_filter(profile: str, barrier: str = "closest_approach") -> CBFFilter:
    return CBFFilter(CBFConfig(dynamics=DynamicsConfig.from_profile(profile), barrier=barrier))


def recoverable_head_on_distance(v1: float, v2: float, cfg: CBFConfig, rng) -> float:
    dyn = cfg.dynamics
    d_geo = head_on_min_start_m(max(v1, v2), dyn)
    lo = max(2.0 * d_geo, 3000.0)
    hi = cfg.sensing_range_m - 200.0
    return float(rng.uniform(lo, hi))


def check(filt: CBFFilter, s0: np.ndarray, steps: int, nominal=None, v_max=None) -> dict:
    kw = {} if nominal is None else {"nominal": nominal}
    dyn = filt.config.dynamics
    base = simulate(s0, steps, dyn, v_max_mps=v_max, **kw)
    assert base["d_min"] < SEP_M, "scenario must lose separation without the filter"
    res = simulate(s0, steps, dyn, filt=filt, v_max_mps=v_max, **kw)
    assert res["d_min"] >= SEP_M, res
    return res


EQUAL_WEIGHTS = {"weight_omega": 1.0, "horizon_s": 30.0, "gamma": 0.3}


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("speed_kt", [60.0, 120.0, 175.0])
@pytest.mark.parametrize("settings", ["default", "equal_weights"])
def test_exact_head_on(profile, speed_kt, settings):
    """Perfectly symmetric head-on (zero miss distance): resolved by the tie-break, the
    separation kept. With equal weights and the 30 s look-ahead the QP never needs slack;
    the paper profile's speed-first default (20 s, gamma 0.6) sees a 60 kt head-on (62 m/s
    closing) late and keeps the separation through the brake-and-turn-away fallback."""
    dyn = DynamicsConfig.from_profile(profile)
    cfg = CBFConfig(dynamics=dyn, **(EQUAL_WEIGHTS if settings == "equal_weights" else {}))
    filt = CBFFilter(cfg)
    v = speed_kt * KT_TO_MPS
    D = recoverable_head_on_distance(v, v, filt.config, np.random.default_rng(0))
    s0 = np.array([aircraft(0, 0, 0, speed_kt), aircraft(D, 0, math.pi, speed_kt)])
    res = check(filt, s0, int(D / (2 * v)) + 40)
    if settings == "equal_weights" or profile == "authors_code" or speed_kt > 60.0:
        assert res["slack"] == 0


def test_speed_first_resolves_a_trail_conflict_along_track():
    """Paper profile default: a faster follower closing on its leader in one corridor is
    slowed, never turned (the QP's turn-rate change stays zero), and keeps the separation;
    with equal weights the same encounter is resolved partly by turning."""
    dyn = DynamicsConfig.from_profile("paper")
    s0 = np.array([aircraft(0, 0, 0, 150.0), aircraft(900.0, 3.0, 0, 80.0)])
    turned = {}
    for name, kw in (("default", {}), ("equal", EQUAL_WEIGHTS)):
        filt = CBFFilter(CBFConfig(dynamics=dyn, **kw))
        state, worst_turn, closest = s0.copy(), 0.0, np.inf
        vmax = np.full(2, dyn.v_max_mps)
        for _ in range(60):
            safe, info = filt.filter_world(
                state[None], np.ones((1, 2), bool), np.zeros((1, 2, 2)), vmax[None]
            )
            worst_turn = max(worst_turn, float(np.abs(info["delta_omega"]).max()))
            state = step_dynamics(state, safe[0], dyn, vmax)
            closest = min(closest, float(np.hypot(*(state[1, :2] - state[0, :2]))))
        turned[name] = worst_turn
        assert closest >= SEP_M
    assert turned["default"] < 1e-3 * dyn.omega_max_radps
    assert turned["equal"] > 0.1 * dyn.omega_max_radps


def test_exact_head_on_float32_observations():
    """Tie-break is antisymmetric: a float32-rounded perfect head-on is resolved too."""
    filt = make_filter("paper")
    s0 = np.array([aircraft(12345.678, -9876.54, 0.3, 140), aircraft(0, 0, 0, 140)])
    d = 4800.0
    s0[1, :2] = s0[0, :2] + d * np.array([math.cos(0.3), math.sin(0.3)])
    s0[1, 2] = 0.3 + math.pi
    s0 = s0.astype(np.float32).astype(np.float64)
    check(filt, s0, 80)


@pytest.mark.parametrize("profile", PROFILES)
def test_head_on_random_seeds(profile):
    filt = make_filter(profile)
    for seed in range(N_SEEDS):
        rng = np.random.default_rng(seed)
        k1, k2 = rng.uniform(60, 175, 2)
        v1, v2 = k1 * KT_TO_MPS, k2 * KT_TO_MPS
        D = recoverable_head_on_distance(v1, v2, filt.config, rng)
        off = rng.uniform(-40, 40) if seed % 3 else 0.0
        dth = rng.uniform(-2e-3, 2e-3)
        s0 = np.array([aircraft(0, 0, 0, k1), aircraft(D, off, math.pi + dth, k2)])
        check(filt, s0, int(D / (v1 + v2)) + 40)


def test_head_on_hocbf_distance_paper():
    """The high-order distance barrier also keeps separation (with slack events)."""
    filt = make_filter("paper", "hocbf_distance")
    for kt in (60.0, 175.0):
        v = kt * KT_TO_MPS
        s0 = np.array([aircraft(0, 0, 0, kt), aircraft(5000, 0, math.pi, kt)])
        check(filt, s0, int(5000 / (2 * v)) + 40)


@pytest.mark.parametrize("profile", PROFILES)
def test_crossing_90_degrees(profile):
    filt = make_filter(profile)
    for seed in range(N_SEEDS):
        rng = np.random.default_rng(100 + seed)
        k1, k2 = rng.uniform(60, 175, 2)
        v1, v2 = k1 * KT_TO_MPS, k2 * KT_TO_MPS
        t_meet = rng.uniform(25, 30)  # both reach the crossing point together
        jitter = rng.uniform(-0.5, 0.5)
        s0 = np.array(
            [
                aircraft(-v1 * t_meet, 0, 0, k1),
                aircraft(0, -v2 * (t_meet + jitter), math.pi / 2, k2),
            ]
        )
        check(filt, s0, int(t_meet) + 40)


@pytest.mark.parametrize("profile", PROFILES)
def test_overtaking_175_behind_140(profile):
    filt = make_filter(profile)
    dyn = filt.config.dynamics
    v_max = np.array([dyn.v_max_mps, 140 * KT_TO_MPS])
    for seed in range(N_SEEDS):
        rng = np.random.default_rng(200 + seed)
        gap = rng.uniform(600, 3000)
        off = rng.uniform(-30, 30) if seed % 2 else 0.0
        s0 = np.array([aircraft(-gap, off, 0, 175), aircraft(0, 0, 0, 140)])
        closing = (175 - 140) * KT_TO_MPS
        check(filt, s0, int(gap / closing) + 40, v_max=v_max)


def _track_nominal(waypoint: np.ndarray, out_heading: float, dyn: DynamicsConfig):
    """Fly to ``waypoint`` then along ``out_heading`` (heading P-controller)."""

    def nominal(state: np.ndarray) -> np.ndarray:
        rel = waypoint[None, :] - state[:, :2]
        along = rel @ np.array([math.cos(out_heading), math.sin(out_heading)])
        desired = np.where(along > 50.0, np.arctan2(rel[:, 1], rel[:, 0]), out_heading)
        err = wrap_angle(desired - state[:, 2])
        omega = np.clip(0.5 * err, -dyn.omega_max_radps, dyn.omega_max_radps)
        return np.stack((omega, np.zeros(len(state))), axis=1)

    return nominal


@pytest.mark.parametrize("profile", PROFILES)
def test_merge_of_two_streams(profile):
    """Two streams of three aircraft converge at a junction and continue on one leg."""
    filt = make_filter(profile)
    dyn = filt.config.dynamics
    for seed in range(4):
        rng = np.random.default_rng(300 + seed)
        kt = rng.uniform(80, 175)
        v = kt * KT_TO_MPS
        states = []
        for side in (-1, 1):
            ang = math.pi + side * math.radians(30)  # streams come from the west, +-30 deg
            for k in range(3):
                dist = v * (22 + 15 * k) + rng.uniform(-0.3, 0.3) * v
                p = dist * np.array([math.cos(ang), math.sin(ang)])
                states.append([p[0], p[1], ang + math.pi, v])
        s0 = np.array(states)
        nominal = _track_nominal(np.zeros(2), 0.0, dyn)
        check(filt, s0, 120, nominal=nominal)


@pytest.mark.parametrize("profile", PROFILES)
def test_three_converging(profile):
    filt = make_filter(profile)
    for seed in range(N_SEEDS):
        rng = np.random.default_rng(400 + seed)
        kts = rng.uniform(60, 175, 3)
        t_meet = rng.uniform(22, 28)
        base = rng.uniform(0, 2 * math.pi)
        states = []
        for k, kt in enumerate(kts):
            ang = base + 2 * math.pi * k / 3 + rng.uniform(-0.05, 0.05)
            v = kt * KT_TO_MPS
            p = v * t_meet * np.array([math.cos(ang), math.sin(ang)])
            states.append([p[0], p[1], ang + math.pi, v])
        check(filt, np.array(states), int(t_meet) + 40)
