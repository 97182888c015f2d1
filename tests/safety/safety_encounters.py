"""Scripted encounters and an exact between-step separation check for the safety tests.

Each Euler step moves every aircraft on a straight segment, so the relative motion of a
pair within a step is linear: r(t) = r_k + t (r_{k+1} - r_k), t in [0, 1]. The minimum
of |r(t)| on that segment is the exact between-step distance used below.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from layered_atm.config import DynamicsConfig
from layered_atm.dynamics import step_dynamics
from layered_atm.units import KT_TO_MPS

SEP_M = 150.0


def segment_min_distance(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Exact min over each step of all pair distances; p0, p1 (N,2) -> (N,N) matrix."""
    r0 = p0[:, None, :] - p0[None, :, :]
    d = (p1[:, None, :] - p1[None, :, :]) - r0
    dd = np.einsum("ijk,ijk->ij", d, d)
    t = np.clip(-np.einsum("ijk,ijk->ij", r0, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    m = r0 + t[..., None] * d
    out = np.sqrt(np.einsum("ijk,ijk->ij", m, m))
    np.fill_diagonal(out, np.inf)
    return out


Nominal = Callable[[np.ndarray], np.ndarray]


def straight(state: np.ndarray) -> np.ndarray:
    """Nominal command: fly straight at constant speed."""
    return np.zeros((state.shape[0], 2))


def simulate(
    state0: np.ndarray,
    steps: int,
    dyn: DynamicsConfig,
    nominal: Nominal = straight,
    filt=None,
    v_max_mps: np.ndarray | None = None,
) -> dict[str, float]:
    """Run one encounter (N aircraft, one environment); exact between-step min distance."""
    state = np.array(state0, dtype=np.float64)
    n = state.shape[0]
    vmax = np.full(n, dyn.v_max_mps) if v_max_mps is None else np.asarray(v_max_mps, float)
    active = np.ones((1, n), dtype=bool)
    d_min = np.inf
    slack = 0
    intervened = 0
    for _ in range(steps):
        u = nominal(state)
        if filt is not None:
            u_w, info = filt.filter_world(state[None], active, u[None], vmax[None])
            u = u_w[0]
            assert np.isfinite(u).all()
            slack += int(info["infeasible"].sum())
            intervened += int(info["intervened"].sum())
        new = step_dynamics(state, u, dyn, vmax)
        d_min = min(d_min, float(segment_min_distance(state[:, :2], new[:, :2]).min()))
        state = new
    return {"d_min": d_min, "slack": slack, "intervened": intervened}


def aircraft(x: float, y: float, heading: float, speed_kt: float) -> list[float]:
    return [x, y, heading, speed_kt * KT_TO_MPS]


def turn_radius_m(speed_mps: float, dyn: DynamicsConfig) -> float:
    return speed_mps / dyn.omega_max_radps


def head_on_min_start_m(speed_mps: float, dyn: DynamicsConfig, sep_m: float = SEP_M) -> float:
    """Smallest head-on start distance from which both aircraft turning right at the limit
    pass with ``sep_m``: they must turn by phi with 2 R (1 - cos phi) = sep while covering
    at most half the gap each, R sin phi: D_min = 2 R sin(phi)."""
    r = turn_radius_m(speed_mps, dyn)
    phi = math.acos(max(-1.0, 1.0 - sep_m / (2.0 * r)))
    return 2.0 * r * math.sin(phi)


def missed_now_received_before(age: int):
    """Aircraft 0 misses aircraft 1 this step (50% dropout) and last received it ``age``
    steps ago, closing head-on: the world as sensed, and aircraft 1's coasted state."""
    from layered_atm.perception import SensedWorld, dropped

    state = np.array([[[0.0, 0.0, 0.0, 80.0], [900.0, 60.0, np.pi, 70.0]]])
    K, t = 4, 10
    for key in range(1, 100_000):
        k = np.array([key], dtype=np.uint64)
        miss = [bool(dropped(k, np.array([t - a]), 0, 1, 0.5)[0]) for a in range(age + 1)]
        if miss == [True] * age + [False]:
            break
    recent = np.repeat(state[:, None], K, axis=1)
    back = recent[0, age - 1, 1]
    back[0] += 70.0 * age  # ``age`` steps ago, 70 m/s toward aircraft 0
    coasted = back.copy()
    coasted[0] += age * back[3] * np.cos(back[2])
    coasted[1] += age * back[3] * np.sin(back[2])
    sensed = SensedWorld(
        state, np.ones((1, 2), dtype=bool), k, np.array([t]), 0.5,
        recent=recent, recent_visible=np.ones((1, K, 2), dtype=bool), dt_s=1.0,
    )  # fmt: skip
    return state, sensed, coasted
