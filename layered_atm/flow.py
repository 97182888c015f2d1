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
    Each entry point ``e`` judges only the traffic it can sense on its routes: its own
    departures, and the traffic on the way to and just past its first ``lookahead_merges``
    merge corridors (a corridor that two or more corridors lead into) along each of its
    routes. Distances are route distances along the gate-centre polyline; ``d`` (m) is
    the route distance from ``e``'s spawn point to merge ``m``'s entry gate. ``e`` holds
    its next aircraft while any of four tests holds:

    *In trail.* An aircraft released at ``e`` has flown less than ``trail_gap_km`` from
    its spawn point (on the same route this spaces consecutive releases in trail; the
    simulator's spawn clearance alone is twice the separation).

    *Spawn guard.* An aircraft of another entry point's routes is within
    ``spawn_guard_km`` of ``e``'s nominal spawn point (``approach_km`` before its first
    entry gate, on the axis): traffic passing close to the spawn point, which the
    simulator's clearance would let an aircraft be released in front of.

    *Flux.* For a merge ``m``: the aircraft that have ``m`` ahead and are at most ``d``
    from its entry gate (``n`` of them, mean speed ``v_a``) make up the flux into ``m``,
    estimated as Edie's ``q = sum_j v_j / l_j`` with ``l_j = min(d, L_j)`` the length of
    aircraft ``j``'s own approach within that window (``L_j``: its spawn point to the
    gate), so a branch shorter than ``d`` is not diluted. What ``m`` carries is read from
    the aircraft past its entry gate and at most ``downstream_km`` beyond it along their
    routes: their mean speed ``v_m`` (``v_a`` while there are none). ``e`` holds while
    ``n > 0`` and ``(q + v_a / d) merge_spacing_km > v_m - v_floor``: one more release
    would feed ``m`` faster than one aircraft per ``merge_spacing_km`` of the speed
    reserve of the traffic in and after it, ``v_floor = speed_floor_kt`` (the paper
    dynamics' minimum speed). Traffic that flows freely past the merge lets the approach
    carry more; traffic that slows towards the speed floor (where it can no longer open
    gaps by slowing down) shuts it, whatever the controller that flies it. The spacing is
    each merge's own (:func:`merge_spacing_m`): ``merge_spacing_km``, widened at a merge
    whose feeder corridors converge at an angle ``phi`` (the widest between two of them,
    :func:`merge_convergence_rad`) above ``phi_0 = merge_angle_free_deg`` by the factor
    ``(cos(phi_0 / 2) / cos(phi / 2))^3``. Streams that converge at more than a right
    angle meet partly head-on, where along-track spacing alone cannot keep them apart;
    the default ``phi_0`` of 180 deg never widens.

    *Merge gap.* An aircraft that has ``m`` ahead (before its entry gate) is within
    ``merge_gap_km`` of ``d`` from that gate: projected onto the merge, it is abreast of
    the aircraft about to be released.

    Ties within a step: entry points feeding one merge rank in a rotating order (by the
    number of aircraft in the air), and all but the first count one more release in the
    flux test and widen the merge gap behind them by half a gap per rank, so two entry
    points whose tests clear in the same step do not release abreast. Per step the rule
    costs a few array operations per entry point and merge, vectorized over episodes and
    aircraft.

    Defaults: ``merge_spacing_km`` 0.2, ``merge_gap_km`` 0.3, ``trail_gap_km`` 0.45,
    ``spawn_guard_km`` 0.6, ``downstream_km`` 1.5, ``speed_floor_kt`` 60,
    ``merge_angle_free_deg`` 180, two merges ahead, the same on every network. They were
    chosen on the ``merge`` and ``combined`` networks and the held-out merges of
    ``experiments.ablations.flow_held_out`` under ``paper`` dynamics with the CBF filter
    and both controllers (README, capacity curves).
    The learned policy, which spaces merging streams along track itself, carries more:
    :data:`ADMISSION_DEFAULTS` gives it ``merge_gap_km`` 0.05, ``merge_spacing_km`` 0.1
    and ``merge_angle_free_deg`` 90 (the experiment harness applies them to
    ``--controller marl`` under ``--flow adaptive`` unless the run sets them). With those
    the learned policy and the CBF filter keep the separation at up to 32 aircraft per
    minute on the paper networks (whose merges all converge at 90 deg or less, so the
    spacing is 0.1 km at each) and at 24 on held-out merges (the widening was chosen on
    those of seeds 2026-2028 and checked on fresh ones); the rule-based controller loses
    conformance with a closer admission under overload (README).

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

# The adaptive rule's parameters per flow-shaping controller (module docstring, "Defaults";
# ``rule``: the FlowConfig defaults), by the harness's controller names.
ADMISSION_DEFAULTS: dict[str, dict[str, float]] = {
    "rule": {},
    "marl": {"merge_gap_km": 0.05, "merge_spacing_km": 0.1, "merge_angle_free_deg": 90.0},
}


@dataclass(frozen=True)
class FlowConfig:
    """The flow layer of a run (module docstring): ``mode`` and its parameters.

    ``lookahead_merges``, ``merge_spacing_km``, ``merge_gap_km``, ``downstream_km``,
    ``speed_floor_kt`` and ``trail_gap_km`` are the adaptive rule's (merges sensed per
    route; the spacing, km, per unit of speed reserve at which aircraft may enter a merge;
    the merge gap, km; how far past a merge gate its traffic is sensed, km; the speed
    floor of the reserve, kt; the distance, km, a release must have flown before the next
    one at its entry point), ``spawn_guard_km`` (the radius, km, around a spawn point
    that other entry points' traffic must be clear of) and ``merge_angle_free_deg`` (the
    angle, deg, at which a merge's feeder corridors may converge before its spacing
    widens; 180: never);
    ``planned_speed_kt`` and ``slot_spacing_km`` the scheduler's (the planned speed of an
    aircraft, capped by its own ceiling; the distance one slot covers at that speed,
    None: the run's separation)."""

    mode: str = "fixed"
    lookahead_merges: int = 2
    merge_spacing_km: float = 0.2
    merge_gap_km: float = 0.3
    downstream_km: float = 1.5
    speed_floor_kt: float = 60.0
    trail_gap_km: float = 0.45
    spawn_guard_km: float = 0.6
    planned_speed_kt: float = 110.0
    slot_spacing_km: float | None = None
    merge_angle_free_deg: float = 180.0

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
        require_positive(p + "downstream_km", self.downstream_km)
        require_positive(p + "speed_floor_kt", self.speed_floor_kt, allow_zero=True)
        require_positive(p + "trail_gap_km", self.trail_gap_km, allow_zero=True)
        require_positive(p + "spawn_guard_km", self.spawn_guard_km, allow_zero=True)
        require_positive(p + "planned_speed_kt", self.planned_speed_kt)
        if self.slot_spacing_km is not None:
            require_positive(p + "slot_spacing_km", self.slot_spacing_km)
        a = self.merge_angle_free_deg
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not 0.0 < a <= 180.0:
            raise ConfigError(f"{p}merge_angle_free_deg={a!r} must be a number in (0, 180]")

    @classmethod
    def adaptive_for(cls, controller: str, **parameters: float) -> FlowConfig:
        """The ``adaptive`` flow layer with ``controller``'s admission parameters
        (:data:`ADMISSION_DEFAULTS`: ``"rule"`` or ``"marl"``), any of ``parameters``
        (FlowConfig fields) overriding them."""
        require_choice("controller", controller, tuple(ADMISSION_DEFAULTS))
        cfg = cls(mode="adaptive", **{**ADMISSION_DEFAULTS[controller], **parameters})
        cfg.validate()
        return cfg


# ---------------------------------------------------------------------------- geometry
def _feeders(network: Network) -> dict[int, set[int]]:
    """Per corridor index, the indices of the corridors that lead into it (over all
    routes)."""
    pred: dict[int, set[int]] = {}
    for r in network.routes:
        idx = [network.corridor_index(c) for c in r]
        for a, b in zip(idx, idx[1:]):
            pred.setdefault(b, set()).add(a)
    return pred


def merge_corridors(network: Network) -> tuple[int, ...]:
    """Indices of the corridors that two or more distinct corridors lead into (over all
    routes), in corridor order."""
    return tuple(sorted(c for c, p in _feeders(network).items() if len(p) >= 2))


def merge_convergence_rad(network: Network) -> dict[int, float]:
    """Per merge corridor (:func:`merge_corridors`): the widest angle (rad, in [0, pi])
    between the axes of two corridors that lead into it, the angle at which its streams
    converge."""
    unit = {}
    for c, cor in enumerate(network.corridors):
        dx, dy = cor.exit_km[0] - cor.entry_km[0], cor.exit_km[1] - cor.entry_km[1]
        unit[c] = np.array([dx, dy]) / math.hypot(dx, dy)
    return {
        m: max(math.acos(float(np.clip(unit[a] @ unit[b], -1.0, 1.0))) for a in fed for b in fed)
        for m, fed in sorted(_feeders(network).items())
        if len(fed) >= 2
    }


def merge_spacing_m(network: Network, flow: FlowConfig) -> np.ndarray:
    """``(C,)`` m: the adaptive rule's merge spacing at each corridor (module docstring,
    *Flux*): ``merge_spacing_km``, widened at a merge whose streams converge at an angle
    ``phi`` wider than ``phi_0 = merge_angle_free_deg`` by the factor ``(cos(phi_0 / 2) /
    cos(phi / 2))^3`` (``phi`` capped at 170 deg)."""
    out = np.full(len(network.corridors), flow.merge_spacing_km * KM_TO_M)
    free = math.cos(math.radians(flow.merge_angle_free_deg) / 2.0)
    for m, phi in merge_convergence_rad(network).items():
        out[m] *= max(1.0, free / math.cos(min(phi, math.radians(170.0)) / 2.0)) ** 3
    return out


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
    corridor's entry gate centre and axis, ``spacing_m (C,)`` each merge's spacing,
    ``gap_m`` the merge gap, ``downstream_m`` the downstream range, ``trail_m`` the trail gap,
    ``guard_m`` the spawn guard (m), ``spawn_m (entries, 2)`` the nominal spawn points,
    ``floor_mps`` the speed floor, ``entry_of_route`` each route's entry point and
    ``users[m]`` the ``(entry point, d_m)`` pairs of the entry points that sense ``m``."""

    merges: tuple[tuple[tuple[int, float], ...], ...]
    position: dict[int, np.ndarray]
    gate_m: np.ndarray
    entry_m: np.ndarray
    axis: np.ndarray
    spacing_m: np.ndarray
    gap_m: float
    downstream_m: float
    floor_mps: float
    trail_m: float
    guard_m: float
    spawn_m: np.ndarray
    entry_of_route: np.ndarray
    users: dict[int, tuple[tuple[int, float], ...]]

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
        first = [network.corridor_index(e) for e in entries]
        users: dict[int, list[tuple[int, float]]] = {}
        for e, pairs in enumerate(merges):
            for m, d_m in pairs:
                users.setdefault(m, []).append((e, d_m))
        return cls(
            tuple(merges),
            position,
            gate,
            entry,
            axis,
            merge_spacing_m(network, flow),
            flow.merge_gap_km * KM_TO_M,
            flow.downstream_km * KM_TO_M,
            flow.speed_floor_kt * KT_TO_MPS,
            flow.trail_gap_km * KM_TO_M,
            flow.spawn_guard_km * KM_TO_M,
            np.array([entry[i] - approach_km * KM_TO_M * axis[i] for i in first]),
            np.array([entries.index(r[0]) for r in network.routes], dtype=np.int64),
            {m: tuple(u) for m, u in sorted(users.items())},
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
    # in trail: an aircraft of the entry point still within the trail gap of its spawn;
    # passing traffic: one of another entry point within the spawn guard of the spawn point
    for e in range(len(zones.merges)):
        mine = active & (zones.entry_of_route[route_id] == e)
        hold[:, e] |= (mine & (along < zones.trail_m)).any(-1)
        r = pos_m - zones.spawn_m[e]
        close = np.hypot(r[..., 0], r[..., 1]) < zones.guard_m
        hold[:, e] |= (active & ~mine & close).any(-1)
    per_merge = {}
    for m, k_of_route in zones.position.items():
        k = k_of_route[route_id]
        on = active & (k >= 0)
        to_gate = zones.gate_m[route_id, np.maximum(k, 0)] - along
        past = on & ((leg > k) | ((leg == k) & (to_gate <= 0.0)))
        before = on & ~past
        below = past & (to_gate >= -zones.downstream_m)
        n_down = below.sum(-1)
        v_down = np.where(below, speed_mps, 0.0).sum(-1) / np.maximum(n_down, 1)
        path_m = zones.gate_m[route_id, np.maximum(k, 0)]  # its spawn point to the gate
        per_merge[m] = (before, to_gate, n_down, v_down, path_m)
    n_air = active.sum(-1)
    for m, users in zones.users.items():
        before, to_gate, n_down, v_down, path_m = per_merge[m]
        for i, (e, d_m) in enumerate(users):
            # rotating rank among the entry points feeding m (ties of the same step)
            rank = (i - n_air) % len(users)
            near = before & (to_gate <= d_m)
            n = near.sum(-1)
            v_a = np.where(near, speed_mps, 0.0).sum(-1) / np.maximum(n, 1)
            v_m = np.where(n_down > 0, v_down, v_a)
            reserve = np.maximum(v_m - zones.floor_mps, 0.0)
            # flux into m (Edie: each aircraft's speed over the length of its own
            # approach within the window), with the release (and one before it)
            flux = np.where(near, speed_mps / np.minimum(path_m, d_m), 0.0).sum(-1)
            flux = flux + (1 + np.minimum(rank, 1)) * v_a / d_m
            full = flux * zones.spacing_m[m] > reserve
            lo = d_m - zones.gap_m * (1.0 + 0.5 * rank)
            abreast = before & (to_gate > lo[:, None]) & (to_gate < d_m + zones.gap_m)
            hold[:, e] |= (full & (n > 0)) | abreast.any(-1)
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
