"""Corridor-frame quantities of aircraft positions (batched, pure functions).

For a corridor with entry gate centre ``e``, unit axis ``u`` (entry to exit), length
``L`` and width ``w``, and an aircraft at ``p``:

    s        = (p - e) . u                  progress along the axis (m)
    d_center = (p - e) . n,  n = [-u_y, u_x] signed lateral deviation (m, left positive)
    inside   = 0 <= s <= L  and  |d_center| <= w / 2
    phase    = 1 (pre-corridor, s < 0), 2 (in-corridor, 0 <= s <= L), 3 (post-corridor, s > L)

The geometric phase only depends on the axis coordinate: an aircraft between the
gate lines but outside the walls is in phase 2 and *not* conforming (paper Sec. V-A).

:class:`LegGeometry` is what each aircraft flies on its current leg of the route: the
corridor and the goal after it (the next corridor's entry gate, or the final goal).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PRE, IN, POST = 1, 2, 3


@dataclass(frozen=True)
class LegGeometry:
    """Each aircraft's current leg, world frame (SI), per aircraft of a batch ``(E, N)``:

    ``entry (E, N, 2)`` m, the corridor's entry gate centre; ``axis (E, N, 2)`` its unit
    axis (entry to exit); ``length (E, N)`` m and ``width (E, N)`` m; ``goal (E, N, 2)``
    m, the point the leg leads to (the next corridor's entry gate, or the final goal);
    ``last_leg (E, N)`` bool, whether it is the route's last corridor;
    ``goal_heading (E, N, 2)`` the unit heading wanted at the goal.
    """

    entry: np.ndarray
    axis: np.ndarray
    length: np.ndarray
    width: np.ndarray
    goal: np.ndarray
    last_leg: np.ndarray
    goal_heading: np.ndarray


@dataclass
class CorridorFrame:
    """Corridor-frame quantities, all arrays of the positions' batch shape (SI units)."""

    s: np.ndarray
    d_center: np.ndarray
    d_entrance: np.ndarray
    d_exit: np.ndarray
    phase: np.ndarray
    inside: np.ndarray


def corridor_frame(
    pos: np.ndarray, entry: np.ndarray, axis: np.ndarray, length: np.ndarray, width: np.ndarray
) -> CorridorFrame:
    """Frame of positions ``pos (..., 2)`` w.r.t. corridors given per position (m)."""
    rel = pos - entry
    s = rel[..., 0] * axis[..., 0] + rel[..., 1] * axis[..., 1]
    d = rel[..., 1] * axis[..., 0] - rel[..., 0] * axis[..., 1]
    phase = np.where(s < 0.0, PRE, np.where(s > length, POST, IN)).astype(np.int8)
    inside = (phase == IN) & (np.abs(d) <= 0.5 * width)
    d_entrance = np.hypot(rel[..., 0], rel[..., 1])
    ex = rel - length[..., None] * axis
    d_exit = np.hypot(ex[..., 0], ex[..., 1])
    return CorridorFrame(s, d, d_entrance, d_exit, phase, inside)


@dataclass
class PhaseEvents:
    """Phase transitions of one step, boolean arrays.

    ``entered``: 1 -> 2 through the entry gate (|d| <= w/2 at the crossing);
    ``gate_missed``: 1 -> 2 outside the entry gate (flew in through a wall);
    ``exited``: 2 -> 3 (left through the exit gate line);
    ``exit_missed``: 2 -> 3 outside the exit gate (left through a wall's end);
    ``skipped``: 1 -> 3 in one step (never in the corridor);
    ``reversed``: any transition to a lower phase (2 -> 1, 3 -> 2, 3 -> 1).
    """

    entered: np.ndarray
    gate_missed: np.ndarray
    exited: np.ndarray
    exit_missed: np.ndarray
    skipped: np.ndarray
    reversed: np.ndarray


def phase_events(
    prev_phase: np.ndarray, new_phase: np.ndarray, d_center: np.ndarray, width: np.ndarray
) -> PhaseEvents:
    """Classify the transition ``prev_phase -> new_phase`` of one step."""
    up12 = (prev_phase == PRE) & (new_phase == IN)
    up23 = (prev_phase == IN) & (new_phase == POST)
    through_gate = np.abs(d_center) <= 0.5 * width
    return PhaseEvents(
        entered=up12 & through_gate,
        gate_missed=up12 & ~through_gate,
        exited=up23,
        exit_missed=up23 & ~through_gate,
        skipped=(prev_phase == PRE) & (new_phase == POST),
        reversed=new_phase < prev_phase,
    )
