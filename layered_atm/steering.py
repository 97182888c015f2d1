"""Pure-pursuit steering along a route's corridors (the rule-based controller's lateral
law, also flown by non-cooperative aircraft in ``route`` mode).

With ``s`` the aircraft's progress along its corridor's axis ``u`` (from the entry gate
``e``, length ``L``) and lookahead ``L_a = max(lookahead_m, lookahead_radius_frac v /
omega_max)`` (growing with the turn radius so that the approach does not overshoot), the
pursuit point is ``e + max(s + L_a, 0) u`` while ``s + L_a <= L``; beyond, it continues from
the exit gate toward the goal ``g`` by the excess; once past the exit (``s > L``) it is the
goal itself. The command turns toward it:
``omega = clip(k_heading wrap(psi_target - theta), -omega_max, omega_max)``, with ``theta``
the direction of motion the aircraft knows (its heading, or its ground track in wind:
pursuing on the track corrects for the drift).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PursuitParams:
    """Gains of the pursuit law (SI): ``lookahead_m`` (m), ``lookahead_radius_frac`` (of
    the turn radius ``v / omega_max``), ``k_heading`` (1/s)."""

    lookahead_m: float = 250.0
    lookahead_radius_frac: float = 0.6
    k_heading: float = 1.5


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles (rad) wrapped to [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def pursuit_turn_rate(
    state: np.ndarray,
    entry: np.ndarray,
    axis: np.ndarray,
    length: np.ndarray,
    goal: np.ndarray,
    omega_max: np.ndarray | float,
    params: PursuitParams = PursuitParams(),  # noqa: B008 - frozen
) -> np.ndarray:
    """Turn-rate command (rad/s) of the pursuit law (module docstring) for ``state (...,
    4)`` (x, y m; heading or track rad; speed m/s) on its corridor ``entry (..., 2)`` m,
    ``axis (..., 2)`` unit vector, ``length (...)`` m, with goal ``goal (..., 2)`` m."""
    x, y, th, v = state[..., 0], state[..., 1], state[..., 2], state[..., 3]
    e, u, L = entry, axis, length
    rx, ry = x - e[..., 0], y - e[..., 1]
    s = rx * u[..., 0] + ry * u[..., 1]
    exit_x, exit_y = e[..., 0] + L * u[..., 0], e[..., 1] + L * u[..., 1]
    gx, gy = goal[..., 0], goal[..., 1]
    to_goal = np.hypot(gx - exit_x, gy - exit_y)
    gdir_x = (gx - exit_x) / np.maximum(to_goal, 1e-6)
    gdir_y = (gy - exit_y) / np.maximum(to_goal, 1e-6)
    lookahead = np.maximum(params.lookahead_m, params.lookahead_radius_frac * v / omega_max)
    sa = s + lookahead
    on_axis = sa <= L
    beyond = np.maximum(sa - L, 0.0)
    tx = np.where(on_axis, e[..., 0] + np.maximum(sa, 0.0) * u[..., 0], exit_x + beyond * gdir_x)
    ty = np.where(on_axis, e[..., 1] + np.maximum(sa, 0.0) * u[..., 1], exit_y + beyond * gdir_y)
    past_exit = s > L
    tx = np.where(past_exit, gx, tx)
    ty = np.where(past_exit, gy, ty)
    psi = np.arctan2(ty - y, tx - x)
    return np.clip(params.k_heading * wrap(psi - th), -omega_max, omega_max)
