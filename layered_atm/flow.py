"""The flow layer: when an aircraft waiting at its entry point is released into the network.

Demand is the plan's entry time of each aircraft (``EpisodePlan.spawn_time``, the
metered schedule of :mod:`layered_atm.traffic`). The flow layer decides the release; an
aircraft not yet released waits before its entry point (a ground or holding delay, not
flown), and its **entry delay** is its release time less its demand time (both on the
step grid: the demand time rounded up to the next step, :func:`entry_delay_s`).
Whatever the mode, the simulator releases at most one aircraft per entry point and step
(the earliest due) and only while its spawn point is clear: no aircraft in the air, nor
one released at another entry point in the same step, within twice the separation
(:mod:`layered_atm.sim`). :class:`FlowConfig` ``mode`` chooses the rule on top of that:

``fixed`` (the default; the paper's fixed metering rate)
    Release at the demand time. Nothing else.

``adaptive`` (decentralized admission; :func:`adaptive_hold`)
    Each entry point ``e`` judges only the traffic it can sense on the way to its first
    ``lookahead_merges`` merge corridors (a corridor that two or more corridors lead into)
    along each of its routes. For each such merge ``m``, with ``d`` (m) the route distance
    from ``e``'s spawn point to ``m``'s entry gate (gate-centre polyline), it counts the
    ``n`` aircraft in the air that have ``m`` still ahead or are in it and are at most
    ``d`` from its entry gate along their route: the aircraft that reach ``m`` before, or
    with, one released now. Their mean speed is ``v_a`` (m/s); the mean speed of those
    inside ``m`` (past its entry gate) is ``v_m`` (``v_a`` when ``m`` is empty). An
    aircraft whose speed drops from ``v_a`` to ``v_m`` at the merge closes the gap to the
    one ahead by that ratio, so the approach needs a spacing of
    ``merge_spacing_km * max(v_a / v_m, 1)`` for the aircraft to pass ``m`` at least
    ``merge_spacing_km`` apart. ``e`` holds its next aircraft while, for any of its
    merges, ``n + 1 > d / (1000 merge_spacing_km max(v_a / v_m, 1))``: the released
    aircraft would make the approach to ``m`` denser than that. By Little's law this caps
    the inflow into ``m`` at ``v_m / merge_spacing_km`` whatever the demand, and it
    tightens by itself when the traffic ahead slows down. Second, the merge gap: ``e``
    also holds while an aircraft that has ``m`` still ahead (before its entry gate) is
    within ``merge_gap_km`` of ``d`` from that gate along its route, i.e. abreast of the
    aircraft about to be released once both are projected onto the merge: flying alike,
    they would reach ``m`` together (on the same route this spaces consecutive releases
    in trail). A route without a merge is only held by its spawn clearance. Per step the
    rule costs a few array operations per entry point and merge, vectorized over
    episodes and aircraft.

    The defaults (``merge_spacing_km`` 0.4, ``merge_gap_km`` 0.6, two merges ahead) were
    chosen on the ``combined`` network under ``paper`` dynamics with the CBF filter
    (README, capacity curves): the smallest gap of those tried (0.5, 0.6, 0.7, 0.8 km) at
    which the rule-based controller kept the separation in every trial flown up to
    12 aircraft per minute.

``scheduled`` (a central time-based flow manager; :func:`scheduled_releases`)
    At plan time, aircraft are taken in order of their demand times (first come, first
    served) and each is given the earliest release ``t >= demand`` at which, flying its
    route at the planned speed ``v_p = min(planned_speed_kt, v_max)``, it passes the entry
    gate of every merge corridor on its route at least one slot width
    ``w = slot_spacing_km / v_p`` (s; the separation by default) from every aircraft
    already scheduled through that merge, and leaves its spawn point at least ``2
    separation / spawn_speed`` after the previous release at its entry point (the
    simulator's spawn clearance). The slot times follow the gate-centre polyline of the
    route from the spawn point. The release is then held to that time.

Distances are in m, times in s, speeds in m/s inside; config fields carry their unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from layered_atm.units import KM_TO_M, KT_TO_MPS
from layered_atm.validation import ConfigError, require_choice, require_positive

if TYPE_CHECKING:  # the network module imports the config, which imports this one
    from layered_atm.network import Network

FLOW_MODES = ("fixed", "adaptive", "scheduled")


@dataclass(frozen=True)
class FlowConfig:
    """The flow layer of a run (module docstring): ``mode`` and its parameters.

    ``lookahead_merges`` and ``merge_spacing_km`` are the adaptive rule's (merges sensed
    per route; the spacing, km, at which aircraft may pass a merge);
    ``planned_speed_kt`` and ``slot_spacing_km`` the scheduler's (the planned speed of an
    aircraft, capped by its own ceiling; the distance one slot covers at that speed,
    None: the run's separation)."""

    mode: str = "fixed"
    lookahead_merges: int = 2
    merge_spacing_km: float = 0.4
    merge_gap_km: float = 0.6
    planned_speed_kt: float = 110.0
    slot_spacing_km: float | None = None

    def validate(self) -> None:
        p = "flow."
        require_choice(p + "mode", self.mode, FLOW_MODES)
        if (
            not isinstance(self.lookahead_merges, int)
            or isinstance(self.lookahead_merges, bool)
            or self.lookahead_merges < 1
        ):
            raise ConfigError(
                f"{p}lookahead_merges={self.lookahead_merges!r} must be an integer >= 1"
            )
        require_positive(p + "merge_spacing_km", self.merge_spacing_km)
        require_positive(p + "merge_gap_km", self.merge_gap_km, allow_zero=True)
        require_positive(p + "planned_speed_kt", self.planned_speed_kt)
        if self.slot_spacing_km is not None:
            require_positive(p + "slot_spacing_km", self.slot_spacing_km)


# ---------------------------------------------------------------------------- geometry
def merge_corridors(network: Network) -> tuple[int, ...]:
    """Indices of the corridors that two or more distinct corridors lead into (over all
    routes), in corridor order."""
    pred: dict[int, set[int]] = {}
    for r in network.routes:
        idx = [network.corridor_index(c) for c in r]
        for a, b in zip(idx, idx[1:]):
            pred.setdefault(b, set()).add(a)
    return tuple(sorted(c for c, p in pred.items() if len(p) >= 2))


def route_gate_distances_m(network: Network, approach_km: float) -> np.ndarray:
    """``(routes, R)`` m: distance from a route's nominal spawn point (``approach_km``
    before its first entry gate, on the axis) to the entry gate of its k-th corridor
    along the gate-centre polyline; padded with the last."""
    rmax = max(len(r) for r in network.routes)
    out = np.zeros((len(network.routes), rmax))
    for i, r in enumerate(network.routes):
        cs = [network.corridor(c) for c in r]
        d = approach_km
        for k, c in enumerate(cs):
            if k:
                d += cs[k - 1].length_km + math.dist(cs[k - 1].exit_km, c.entry_km)
            out[i, k] = d
        out[i, len(cs) :] = d
    return out * KM_TO_M


def merge_positions(network: Network) -> dict[int, np.ndarray]:
    """Per merge corridor, ``(routes,)``: its position in each route (-1 where the route
    does not pass it)."""
    out = {}
    for m in merge_corridors(network):
        k = np.full(len(network.routes), -1, dtype=np.int64)
        for i, r in enumerate(network.routes):
            idx = [network.corridor_index(c) for c in r]
            if m in idx:
                k[i] = idx.index(m)
        out[m] = k
    return out


@dataclass(frozen=True)
class AdmissionZones:
    """What each entry point senses under the adaptive rule (module docstring):
    ``merges[e]`` the ``(merge, d_m)`` pairs of entry point ``e`` (corridor index, route
    distance in m from its spawn point to the merge's entry gate), ``position[m]`` the
    merge's position in each route (-1: not on it), ``gate_m (routes, R)`` the route
    distances to each corridor's entry gate, ``entry_m (C, 2)`` / ``axis (C, 2)`` each
    corridor's entry gate centre and axis, ``spacing_m`` the merge spacing and ``gap_m``
    the merge gap (m)."""

    merges: tuple[tuple[tuple[int, float], ...], ...]
    position: dict[int, np.ndarray]
    gate_m: np.ndarray
    entry_m: np.ndarray
    axis: np.ndarray
    spacing_m: float
    gap_m: float

    @classmethod
    def of(cls, network: Network, flow: FlowConfig, approach_km: float) -> AdmissionZones:
        position = merge_positions(network)
        gate = route_gate_distances_m(network, approach_km)
        entries = network.entry_corridors
        merges: list[tuple[tuple[int, float], ...]] = []
        for e in entries:
            dist: dict[int, float] = {}
            for i, r in enumerate(network.routes):
                if r[0] != e:
                    continue
                ahead = [m for m in position if position[m][i] >= 0]
                ahead.sort(key=lambda m, i=i: position[m][i])
                for m in ahead[: flow.lookahead_merges]:
                    dist[m] = max(dist.get(m, 0.0), float(gate[i, position[m][i]]))
            merges.append(tuple(sorted(dist.items())))
        entry = np.array([c.entry_km for c in network.corridors]) * KM_TO_M
        exit_ = np.array([c.exit_km for c in network.corridors]) * KM_TO_M
        vec = exit_ - entry
        axis = vec / np.hypot(vec[:, 0], vec[:, 1])[:, None]
        return cls(
            tuple(merges),
            position,
            gate,
            entry,
            axis,
            flow.merge_spacing_km * KM_TO_M,
            flow.merge_gap_km * KM_TO_M,
        )


def adaptive_hold(
    zones: AdmissionZones,
    pos_m: np.ndarray,
    speed_mps: np.ndarray,
    active: np.ndarray,
    route_id: np.ndarray,
    route: np.ndarray,
    leg: np.ndarray,
) -> np.ndarray:
    """``(E, entries)``: the entry points that hold their next aircraft now under the
    adaptive rule (module docstring), from the aircraft's positions ``pos_m (E, N, 2)``,
    speeds ``(E, N)``, which are in the air ``active (E, N)``, their routes (``route_id``,
    corridor indices ``route (E, N, R)``) and current legs ``leg (E, N)``."""
    E = pos_m.shape[0]
    hold = np.zeros((E, len(zones.merges)), dtype=bool)
    if not active.any():
        return hold
    cur = np.take_along_axis(route, leg[..., None], -1)[..., 0]
    d = pos_m - zones.entry_m[cur]
    along = zones.gate_m[route_id, leg] + (d * zones.axis[cur]).sum(-1)
    per_merge = {}
    for m, k_of_route in zones.position.items():
        k = k_of_route[route_id]
        ahead = active & (k >= 0) & (leg <= k)
        to_gate = zones.gate_m[route_id, np.maximum(k, 0)] - along
        inside = ahead & (leg == k) & (to_gate <= 0.0)
        n_in = inside.sum(-1)
        v_in = np.where(inside, speed_mps, 0.0).sum(-1) / np.maximum(n_in, 1)
        per_merge[m] = (ahead, to_gate, n_in, v_in)
    for e, merges in enumerate(zones.merges):
        for m, d_m in merges:
            ahead, to_gate, n_in, v_in = per_merge[m]
            near = ahead & (to_gate <= d_m)
            n = near.sum(-1)
            v_a = np.where(near, speed_mps, 0.0).sum(-1) / np.maximum(n, 1)
            ratio = np.where(n_in > 0, v_a / np.maximum(v_in, 1e-9), 1.0)
            allowed = d_m / (zones.spacing_m * np.maximum(ratio, 1.0))
            abreast = ahead & (to_gate > 0.0) & (np.abs(to_gate - d_m) < zones.gap_m)
            hold[:, e] |= (n + 1 > allowed) | abreast.any(-1)
    return hold


# ---------------------------------------------------------------------------- scheduled
def _earliest_free(t0: float, forbidden: list[tuple[float, float]]) -> float:
    """The least ``t >= t0`` outside every open interval of ``forbidden``."""
    t = t0
    for lo, hi in sorted(forbidden):
        if hi <= t:
            continue
        if lo >= t:
            break
        t = hi
    return t


def scheduled_releases(
    network: Network,
    demand_s: np.ndarray,
    route_id: np.ndarray,
    entry_id: np.ndarray,
    v_max_mps: np.ndarray,
    flow: FlowConfig,
    separation_km: float,
    spawn_speed_kt: float,
    approach_km: float,
) -> np.ndarray:
    """Release times ``(M, N)`` s of the scheduled mode (module docstring) for ``M``
    episodes of demand times ``demand_s (M, N)`` s, routes, entry points and speed
    ceilings ``v_max_mps``. Runs once per planned episode (a loop over its aircraft)."""
    gate = route_gate_distances_m(network, approach_km)
    position = merge_positions(network)
    slot_m = (flow.slot_spacing_km or separation_km) * KM_TO_M
    entry_gap_s = 2.0 * separation_km * KM_TO_M / (spawn_speed_kt * KT_TO_MPS)
    v_plan = np.minimum(flow.planned_speed_kt * KT_TO_MPS, v_max_mps)
    out = np.array(demand_s, dtype=float, copy=True)
    for e in range(out.shape[0]):
        taken: dict[int, list[tuple[float, float]]] = {m: [] for m in position}
        released: dict[int, list[float]] = {}
        for i in np.lexsort((np.arange(out.shape[1]), demand_s[e])):
            r, v = int(route_id[e, i]), float(v_plan[e, i])
            w = slot_m / v
            forbidden = [
                (t - entry_gap_s, t + entry_gap_s) for t in released.get(int(entry_id[e, i]), [])
            ]
            mine = [(m, gate[r, k[r]] / v) for m, k in position.items() if k[r] >= 0]
            for m, tau in mine:
                forbidden += [(t - tau - max(w, ow), t - tau + max(w, ow)) for t, ow in taken[m]]
            t = _earliest_free(float(demand_s[e, i]), forbidden)
            out[e, i] = t
            released.setdefault(int(entry_id[e, i]), []).append(t)
            for m, tau in mine:
                taken[m].append((t + tau, w))
    return out


def entry_delay_s(
    spawn_step: np.ndarray, demand_s: np.ndarray, dt_s: float, end_step: int
) -> np.ndarray:
    """Entry delay (s) per aircraft: its release step less its demand time rounded up to
    the step grid, times ``dt_s``; an aircraft due but not released by the episode's end
    (step ``end_step``) counts as released then (a lower bound on its delay); NaN for one
    whose demand time lies beyond the episode."""
    due = np.ceil(np.asarray(demand_s, dtype=float) / dt_s - 1e-9)
    release = np.where(spawn_step >= 0, spawn_step, end_step)
    return np.where(due <= end_step, (release - due) * dt_s, np.nan)
