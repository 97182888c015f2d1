"""Composition of the layers: the flow-shaping policy proposes, the safety filter corrects.

``Stack(policy, safety_filter)`` is what users and the experiment harness run. Any
object with ``act(obs) -> (E, N, 2)`` works as the policy (the learned MARL policy
or the rule-based controller); any object with ``filter_world(...)`` works as the
filter (:class:`safety.CBFFilter`).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from layered_atm.observations import Observation


class Policy(Protocol):
    def act(self, obs: Observation) -> np.ndarray:
        """Commands ``(E, N, 2)``: turn rate (rad/s), acceleration (m/s^2)."""


class SafetyFilter(Protocol):
    def filter_world(
        self,
        state: np.ndarray,
        active: np.ndarray,
        nominal: np.ndarray,
        v_max_mps: np.ndarray,
        corridor: dict[str, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Certified commands ``(E, N, 2)`` and a per-aircraft info record; ``corridor`` is
        each aircraft's current corridor (entry, axis, length, width)."""


class Stack:
    """Policy proposes, filter (if given) minimally corrects."""

    def __init__(self, policy: Policy, safety_filter: SafetyFilter | None = None) -> None:
        self.policy = policy
        self.safety_filter = safety_filter
        self.last_nominal: np.ndarray | None = None
        self.last_filter_info: dict[str, Any] | None = None

    def act(self, obs: Observation) -> np.ndarray:
        nominal = np.asarray(self.policy.act(obs), dtype=np.float64)
        self.last_nominal = nominal
        if self.safety_filter is None:
            self.last_filter_info = None
            return nominal
        corridor = dict(
            entry=obs.corridor_entry,
            axis=obs.corridor_axis,
            length=obs.corridor_length,
            width=obs.corridor_width,
        )
        safe, info = self.safety_filter.filter_world(
            obs.state, obs.active, nominal, obs.v_max_mps, corridor=corridor
        )
        self.last_filter_info = info
        return safe
