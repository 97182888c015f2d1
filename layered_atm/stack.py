"""Composition of the layers: the flow-shaping policy proposes, the safety filter corrects.

``Stack(policy, safety_filter)`` is what users and the experiment harness run. Any
object with ``act(obs) -> (E, N, 2)`` works as the policy (the learned MARL policy
or the rule-based controller); any object with ``filter_world(...)`` works as the
filter (:class:`safety.CBFFilter`).

Per-aircraft layers: ``aircraft_policies={i: policy}`` flies aircraft ``i`` (its index in
the episode) with another policy, ``aircraft_filters={i: filter_or_None}`` filters it with
another filter or none, e.g. a mixed fleet, or one aircraft without the filter in a
study. Each such policy or filter is called on the whole observation (it sees the same
world) and only its aircraft's rows are kept.

In an off-nominal world (:attr:`layered_atm.config.EnvConfig.off_nominal`) the
observation carries ``sensed`` (:class:`~layered_atm.perception.SensedWorld`), which the
stack hands to each filter as ``filter_world(..., sensed=obs.sensed)``: the filter's
neighbour set then comes from the same perception as the policy's.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from layered_atm.observations import Observation
from layered_atm.validation import ConfigError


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
        each aircraft's current corridor (entry, axis, length, width). Filters that use the
        off-nominal perception also take ``sensed=`` (a
        :class:`~layered_atm.perception.SensedWorld`)."""


def apply_filter(
    filt: SafetyFilter, obs: Observation, nominal: np.ndarray
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``filt``'s certified commands and info for ``nominal``, from each aircraft's own
    state, current corridor and the next gate it has been shown (``goal``, with its
    heading) in ``obs`` (and the sensed others, if any)."""
    corridor = dict(
        entry=obs.corridor_entry,
        axis=obs.corridor_axis,
        length=obs.corridor_length,
        width=obs.corridor_width,
        next_entry=obs.goal,
        next_axis=obs.goal_heading,
    )
    kw: dict[str, Any] = {"corridor": corridor}
    if obs.sensed is not None:
        kw["sensed"] = obs.sensed
    return filt.filter_world(obs.state, obs.active, nominal, obs.v_max_mps, **kw)


def _columns(mapping: Mapping[int, Any] | None, name: str) -> dict[int, Any]:
    out = dict(mapping or {})
    for i in out:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or i < 0:
            raise ConfigError(f"{name}: keys must be aircraft indices >= 0, got {i!r}")
    return out


def _groups(mapping: dict[int, Any]) -> list[tuple[Any, np.ndarray]]:
    """``(layer, its aircraft indices)`` per distinct layer object of ``mapping``."""
    groups: dict[int, tuple[Any, list[int]]] = {}
    for i, layer in sorted(mapping.items()):
        groups.setdefault(id(layer), (layer, []))[1].append(int(i))
    return [(layer, np.array(idx)) for layer, idx in groups.values()]


class Stack:
    """Policy proposes, filter (if given) minimally corrects; optionally other policies
    or filters for some aircraft (module docstring)."""

    def __init__(
        self,
        policy: Policy,
        safety_filter: SafetyFilter | None = None,
        *,
        aircraft_policies: Mapping[int, Policy] | None = None,
        aircraft_filters: Mapping[int, SafetyFilter | None] | None = None,
    ) -> None:
        self.policy = policy
        self.safety_filter = safety_filter
        self.aircraft_policies = _columns(aircraft_policies, "aircraft_policies")
        self.aircraft_filters = _columns(aircraft_filters, "aircraft_filters")
        self.last_nominal: np.ndarray | None = None
        self.last_filter_info: dict[str, Any] | None = None

    @property
    def filtered(self) -> bool:
        """Whether any aircraft's commands pass a filter."""
        return self.safety_filter is not None or any(
            f is not None for f in self.aircraft_filters.values()
        )

    def proposal_key(self) -> tuple:
        """Identity of what :meth:`propose` computes (stacks with equal keys propose alike)."""
        return (
            id(self.policy),
            tuple(sorted((i, id(p)) for i, p in self.aircraft_policies.items())),
        )

    def certify_key(self) -> tuple:
        """Identity of what :meth:`certify` computes."""
        return (
            id(self.safety_filter),
            tuple(sorted((i, id(f)) for i, f in self.aircraft_filters.items())),
        )

    def propose(self, obs: Observation) -> np.ndarray:
        """The nominal commands ``(E, N, 2)`` (rad/s, m/s^2)."""
        nominal = np.asarray(self.policy.act(obs), dtype=np.float64)
        N = nominal.shape[1]
        for pol, idx in _groups(self.aircraft_policies):
            idx = idx[idx < N]
            if idx.size:
                nominal = nominal.copy()
                nominal[:, idx] = np.asarray(pol.act(obs), dtype=np.float64)[:, idx]
        return nominal

    def certify(
        self, obs: Observation, nominal: np.ndarray
    ) -> tuple[np.ndarray, dict[str, np.ndarray] | None]:
        """The certified commands and the filters' per-aircraft info (None without any
        filter); aircraft without a filter keep their nominal command and have no
        intervention in the info."""
        if not self.filtered:
            return nominal, None
        N = nominal.shape[1]
        cmd, info = nominal, None
        if self.safety_filter is not None:
            cmd, info = apply_filter(self.safety_filter, obs, nominal)
        for filt, idx in _groups(self.aircraft_filters):
            idx = idx[idx < N]
            if not idx.size:
                continue
            if filt is None:
                safe, finfo = nominal, None
            else:
                safe, finfo = apply_filter(filt, obs, nominal)
            cmd = np.array(cmd, copy=True)
            cmd[:, idx] = safe[:, idx]
            info = _merge_info(info, finfo, idx, nominal)
        return cmd, info

    def act(self, obs: Observation) -> np.ndarray:
        nominal = self.propose(obs)
        self.last_nominal = nominal
        safe, self.last_filter_info = self.certify(obs, nominal)
        return safe


def _merge_info(
    info: dict[str, np.ndarray] | None,
    other: dict[str, np.ndarray] | None,
    idx: np.ndarray,
    nominal: np.ndarray,
) -> dict[str, np.ndarray]:
    """``info`` (None: no filter) with the columns ``idx`` taken from ``other`` (None: no
    filter on those aircraft, read as unmodified); the keys both have."""
    base = info if info is not None else _unfiltered_info(nominal)
    src = other if other is not None else _unfiltered_info(nominal)
    out = {k: np.array(v, copy=True) for k, v in base.items() if k in src}
    for k, v in out.items():
        v[:, idx] = np.asarray(src[k])[:, idx]
    return out


def _unfiltered_info(nominal: np.ndarray) -> dict[str, np.ndarray]:
    E, N = nominal.shape[:2]
    zeros = np.zeros((E, N))
    flags = np.zeros((E, N), dtype=bool)
    return {
        "intervened": flags,
        "intervened_any": flags,
        "infeasible": flags,
        "delta_omega": zeros,
        "delta_a": zeros,
        "nominal": nominal.copy(),
        "certified": nominal.copy(),
    }
