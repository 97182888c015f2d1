"""Planar fixed-wing kinematics, batched, forward Euler (paper Sec. IV-A.1).

State ``x = [p_x, p_y, theta, v]`` (m, m, rad, m/s), input ``u = [omega, a]``
(rad/s, m/s^2):

    p_x' = v cos(theta),  p_y' = v sin(theta),  theta' = omega,  v' = a

One step of length ``dt``:

    omega_c = clip(omega, -omega_max, omega_max)
    a_c     = clip(a, a_min, a_max)
    p_{k+1}     = p_k + dt * v_k [cos theta_k, sin theta_k]
    theta_{k+1} = wrap(theta_k + dt * omega_c)
    v_{k+1}     = clip(v_k + dt * a_c, v_min, v_max_i)

so between steps each aircraft moves on the straight segment p_k -> p_{k+1}; the
exact between-step separation check in :mod:`layered_atm.separation` relies on it.
``v_max_i`` may differ per aircraft (heterogeneous fleets).

Off-nominal (:mod:`layered_atm.wind`, :mod:`layered_atm.actuation`): the actuator limits
``omega_max, a_min, a_max`` may differ per aircraft (degraded aircraft), and a wind ``w_k``
(held over the step) adds to the air velocity, ``p_{k+1} = p_k + dt (v_k [cos theta_k,
sin theta_k] + w_k)``: theta is the heading and v the airspeed; the motion is still a
straight segment.
"""

from __future__ import annotations

import numpy as np

from layered_atm.config import DynamicsConfig
from layered_atm.validation import ConfigError

STATE_DIM = 4
ACTION_DIM = 2


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to [-pi, pi)."""
    return (theta + np.pi) % (2.0 * np.pi) - np.pi


def clip_action(action: np.ndarray, dyn: DynamicsConfig) -> np.ndarray:
    """Clip commands ``(..., 2)`` = (omega rad/s, a m/s^2) to the actuator limits."""
    out = np.empty_like(action, dtype=np.float64)
    np.clip(action[..., 0], -dyn.omega_max_radps, dyn.omega_max_radps, out=out[..., 0])
    np.clip(action[..., 1], dyn.a_min_mps2, dyn.a_max_mps2, out=out[..., 1])
    return out


def check_action(action: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Reject commands of the wrong shape or with NaN/inf entries, with a clear error."""
    action = np.asarray(action, dtype=np.float64)
    if action.shape != shape:
        raise ConfigError(f"action has shape {action.shape}; expected {shape} (omega, a)")
    if not np.isfinite(action).all():
        bad = np.argwhere(~np.isfinite(action))[0]
        raise ConfigError(
            f"action contains NaN or infinite values (first at index {tuple(int(i) for i in bad)})"
        )
    return action


def step_dynamics(
    state: np.ndarray,
    action: np.ndarray,
    dyn: DynamicsConfig,
    v_max_mps: np.ndarray,
    cos_sin: tuple[np.ndarray, np.ndarray] | None = None,
    limits: np.ndarray | None = None,
    wind_mps: np.ndarray | None = None,
) -> np.ndarray:
    """Advance ``state (..., 4)`` one Euler step under ``action (..., 2)``; pure function.

    ``v_max_mps`` broadcasts against ``state[..., 0]`` (per-aircraft speed ceiling).
    Actions are clipped to the actuator limits (``limits (..., 3)`` = omega_max rad/s,
    a_min, a_max m/s^2 per aircraft, if given; else the profile's); speed is kept in
    [v_min, v_max_i]. ``cos_sin`` optionally passes precomputed cos/sin of the headings;
    ``wind_mps (E, 2)`` (m/s) is the wind over each episode, for ``(E, N, 4)`` states.
    """
    if limits is None:
        u = clip_action(action, dyn)
    else:
        u = np.empty_like(action, dtype=np.float64)
        np.clip(action[..., 0], -limits[..., 0], limits[..., 0], out=u[..., 0])
        np.clip(action[..., 1], limits[..., 1], limits[..., 2], out=u[..., 1])
    dt = dyn.dt_s
    theta = state[..., 2]
    v = state[..., 3]
    c, s = cos_sin if cos_sin is not None else (np.cos(theta), np.sin(theta))
    new = np.empty_like(state)
    if wind_mps is None:
        new[..., 0] = state[..., 0] + dt * v * c
        new[..., 1] = state[..., 1] + dt * v * s
    else:
        new[..., 0] = state[..., 0] + dt * (v * c + wind_mps[:, None, 0])
        new[..., 1] = state[..., 1] + dt * (v * s + wind_mps[:, None, 1])
    new[..., 2] = wrap_angle(theta + dt * u[..., 0])
    new[..., 3] = np.minimum(np.maximum(v + dt * u[..., 1], dyn.v_min_mps), v_max_mps)
    return new
