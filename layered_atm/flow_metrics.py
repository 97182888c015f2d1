"""Flow-oriented extras on top of the paper metrics (:mod:`layered_atm.metrics`).

All functions take an :class:`~layered_atm.metrics.EpisodeRecord` (or plain arrays) and
follow the record's timing convention: record index ``k`` is the step from ``t = k dt``
to ``(k + 1) dt``, ``pos[k]`` the position at its end; an aircraft with ``spawn_step = s``
enters at ``s dt`` at ``spawn_pos`` and is active for ``k >= s``; ``finish_step = f``
means it reached its final goal during step ``f - 1``, at time ``f dt``.

The free-flow time, travel time, throughput (actual, the paper's reference and our
bound) and route statistics are defined, beside the paper's words, in
:mod:`layered_atm.metrics`; the other extras here:

* **NMAC count** - number of near mid-air collisions: encounters in which a pair of
  aircraft comes closer than ``nmac_km`` (default 0.1 km, two thirds of the 0.15 km
  separation minimum), measured exactly between steps (straight segments). A pair that
  stays closer than ``nmac_km`` over consecutive steps counts once; it counts again only
  after it has separated beyond ``nmac_km``.
* **Separation by cooperation** - with non-cooperative aircraft in the episode
  (:mod:`layered_atm.noncooperative`), separation split by the kind of pair:
  ``intervention_exact_coop_pct`` / ``min_separation_coop_km`` among cooperative aircraft
  only (I% exact of the cooperative aircraft counting only cooperative neighbours; the
  least exact distance of a cooperative pair), ``intervention_exact_noncoop_pct`` /
  ``min_separation_noncoop_km`` against the non-cooperative ones (the cooperative
  aircraft's traversal steps within the separation of a non-cooperative aircraft; the
  least exact distance of a pair with one). Without non-cooperative aircraft the first
  two equal the overall figures and the last two are undefined (NaN).
* **Entry delay** - an aircraft's release less its demand time (the entry time of the
  plan), on the step grid (:func:`layered_atm.flow.entry_delay_s`): the time it waits
  before its entry point, for a clear spawn point or the flow layer
  (:mod:`layered_atm.flow`); ``entry_delay_mean_s`` and ``entry_delay_max_s`` over the
  aircraft due within the episode, one still waiting at the end counted up to then (a
  lower bound). Needs the record's ``demand_time_s``; NaN without it.
* **Steady-state throughput** ``throughput_steady_per_min`` - exits per minute over the
  middle half of an episode's exits: ``(k_hi - k_lo) / (t_hi - t_lo)`` between the exits
  ranked ``k_lo = floor(N / 4)`` and ``k_hi = ceil(3 N / 4) - 1`` (0-based) of the ``N``
  aircraft, which leaves out the network filling and draining; NaN with fewer than two
  exits in that range. Aircraft that never exit count in ``N``, so a run that does not
  finish its traffic has a shorter middle half, not a higher rate.
* **Conformance by corridor** - where C% is lost: per corridor, the aircraft-time spent
  in it (phase 2, between its entry gate and its exit) and the share of that time
  outside its walls.
"""

from __future__ import annotations

import numpy as np

from layered_atm.config import SEPARATION_KM
from layered_atm.corridor_frame import IN, POST
from layered_atm.flow import entry_delay_s
from layered_atm.metrics import EpisodeRecord, throughput_per_min
from layered_atm.network import Network, shortest_path_km
from layered_atm.units import KM_TO_M, KT_TO_MPS, MPS_TO_KT

DEFAULT_NMAC_KM = 0.1
ROUNDING_ALLOWANCE_M = 1e-6  # taken off the bound's distances (floating-point rounding)


def _segment_min_dist(p0: np.ndarray, p1: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Exact minimum distance within each step between aircraft i and j (linear motion).

    ``p0, p1 (T, N, 2)`` positions at the start and end of each step; returns ``(T, P)``.
    """
    d0 = p0[:, i] - p0[:, j]
    dd = (p1[:, i] - p1[:, j]) - d0
    a = np.einsum("tpk,tpk->tp", dd, dd)
    b = np.einsum("tpk,tpk->tp", d0, dd)
    tau = np.clip(np.where(a > 1e-12, -b / np.maximum(a, 1e-12), 0.0), 0.0, 1.0)
    closest = d0 + tau[..., None] * dd
    return np.hypot(closest[..., 0], closest[..., 1])


def step_start_positions(rec: EpisodeRecord) -> np.ndarray:
    """Position (m) of each aircraft at the start of each step ``(T, N, 2)``."""
    return rec.step_start_positions()


def pair_min_distance_m(rec: EpisodeRecord) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact in-step minimum distance per pair ``(T, P)`` (inf where either is inactive),
    with the pair indices ``i, j (P,)``, ``i < j``."""
    n = rec.pos.shape[1]
    i, j = np.triu_indices(n, k=1)
    d = _segment_min_dist(step_start_positions(rec), rec.pos, i, j)
    both = rec.active[:, i] & rec.active[:, j]
    return np.where(both, d, np.inf), i, j


def separation_by_cooperation(rec: EpisodeRecord, separation_km: float) -> dict[str, float]:
    """The separation split of the module docstring (km, %)."""
    n = rec.pos.shape[1]
    nan = float("nan")
    coop = rec.cooperative
    d = np.full((rec.num_steps, n, n), np.inf)
    dist, i, j = pair_min_distance_m(rec)
    d[:, i, j] = dist
    d[:, j, i] = dist
    sep = separation_km * KM_TO_M
    win = rec.traversal_window()[:, coop]
    d_cc = d[:, coop][:, :, coop]
    d_cn = d[:, coop][:, :, ~coop]

    def pct(close: np.ndarray) -> float:
        steps = win.sum(0)
        hit = (win & close).sum(0)
        ok = steps > 0
        return float(np.mean(100.0 * hit[ok] / steps[ok])) if ok.any() else nan

    def least(x: np.ndarray) -> float:
        return float(x.min() / KM_TO_M) if x.size and np.isfinite(x).any() else nan

    out = {
        "intervention_exact_coop_pct": pct((d_cc < sep).any(-1)),
        "min_separation_coop_km": least(d_cc),
        "intervention_exact_noncoop_pct": nan,
        "min_separation_noncoop_km": nan,
    }
    if (~coop).any():
        out["intervention_exact_noncoop_pct"] = pct((d_cn < sep).any(-1))
        out["min_separation_noncoop_km"] = least(d[:, ~coop])
    return out


def nmac_count(rec: EpisodeRecord, nmac_km: float = DEFAULT_NMAC_KM) -> int:
    """Number of NMAC encounters (pairs closer than ``nmac_km``; see module docstring)."""
    if rec.pos.shape[1] < 2 or rec.num_steps == 0:
        return 0
    d, _, _ = pair_min_distance_m(rec)
    close = d < nmac_km * KM_TO_M
    prev = np.concatenate([np.zeros((1, close.shape[1]), dtype=bool), close[:-1]], axis=0)
    return int((close & ~prev).sum())


def _time_to_cover(
    dist_m: np.ndarray, v0: np.ndarray, v_max: np.ndarray, a_max: float | None
) -> np.ndarray:
    """Fastest time to fly ``dist_m`` starting at ``v0`` with acceleration ``a_max`` up to
    ``v_max`` (constant ``v_max`` when ``a_max`` is None)."""
    dist_m = np.maximum(np.asarray(dist_m, dtype=float), 0.0)
    v_max = np.asarray(v_max, dtype=float)
    if a_max is None or a_max <= 0:
        return dist_m / v_max
    v0 = np.minimum(np.asarray(v0, dtype=float), v_max)
    d_acc = (v_max**2 - v0**2) / (2.0 * a_max)
    t_acc = (v_max - v0) / a_max
    # distance shorter than the acceleration run: v0 t + a t^2 / 2 = d
    t_short = (-v0 + np.sqrt(v0**2 + 2.0 * a_max * dist_m)) / a_max
    return np.where(dist_m >= d_acc, t_acc + (dist_m - d_acc) / v_max, t_short)


def free_flow_path_m(
    network: Network, route_id: np.ndarray, spawn_pos_m: np.ndarray, goal_threshold_km: float
) -> np.ndarray:
    """Free-flow path (m) per aircraft (module docstring): spawn point, every gate of its
    route in order, to within ``goal_threshold_km`` of its final goal. NaN for the
    randomized ``single`` network."""
    route_id = np.asarray(route_id)
    if network.randomized:
        return np.full(route_id.shape, np.nan)
    out = np.empty(route_id.shape, dtype=float)
    for n, (r, p) in enumerate(zip(route_id, np.asarray(spawn_pos_m, dtype=float) / KM_TO_M)):
        spawn = (float(p[0]), float(p[1]))
        goal = network.final_goal_km(int(r))
        s = shortest_path_km(((spawn, spawn), *network.route_gates_km(int(r)), (goal, goal)))
        out[n] = max(s - goal_threshold_km, 0.0) * KM_TO_M
    return out


def free_flow_time_s(
    network: Network,
    rec: EpisodeRecord,
    goal_threshold_km: float = 0.35,
    v_max_mps: np.ndarray | float | None = None,
    spawn_speed_mps: np.ndarray | float | None = None,
    a_max_mps2: float | None = None,
) -> np.ndarray:
    """Free-flow time per aircraft (s) at ``v_max_mps`` (default: each aircraft's own)."""
    path = free_flow_path_m(network, rec.route_id, rec.spawn_pos, goal_threshold_km)
    vmax = rec.v_max_mps if v_max_mps is None else np.broadcast_to(v_max_mps, path.shape)
    v0 = vmax if spawn_speed_mps is None else np.broadcast_to(spawn_speed_mps, path.shape)
    return _time_to_cover(path, v0, vmax, a_max_mps2)


def travel_time_s(rec: EpisodeRecord) -> np.ndarray:
    """Demand time (the record's ``demand_time_s``; the spawn where it has none) to final
    goal (s) per aircraft, so the entry delay counts in it; NaN where it did not finish."""
    ok = (rec.finish_step >= 0) & (rec.spawn_step >= 0)
    start = rec.spawn_step * rec.dt_s if rec.demand_time_s is None else rec.demand_time_s
    return np.where(ok, rec.finish_step * rec.dt_s - start, np.nan)


def entry_delays_s(rec: EpisodeRecord) -> np.ndarray:
    """Entry delay (s) per aircraft (module docstring); NaN for aircraft not due within
    the episode, and everywhere without the record's ``demand_time_s``."""
    if rec.demand_time_s is None:
        return np.full(rec.spawn_step.shape, np.nan)
    return entry_delay_s(rec.spawn_step, rec.demand_time_s, rec.dt_s, rec.num_steps)


def steady_throughput_per_min(rec: EpisodeRecord) -> float:
    """Exits per minute over the middle half of the exits (module docstring)."""
    n = rec.finish_step.shape[0]
    ex = np.sort(exit_times_s(rec))
    lo, hi = n // 4, min(-(-3 * n // 4) - 1, ex.size - 1)
    if hi <= lo or ex[hi] <= ex[lo]:
        return float("nan")
    return float((hi - lo) / (ex[hi] - ex[lo]) * 60.0)


def exit_times_s(rec: EpisodeRecord) -> np.ndarray:
    """Times (s) at which aircraft reached their final goal (finished aircraft only)."""
    f = rec.finish_step[rec.finish_step >= 0]
    return f * rec.dt_s


def reference_exit_times_s(rec: EpisodeRecord, free_flow_s: np.ndarray) -> np.ndarray:
    """Exit times (s) of the throughput reference: every spawned aircraft exiting at its
    spawn time plus ``free_flow_s``."""
    ok = (rec.spawn_step >= 0) & np.isfinite(free_flow_s)
    return rec.spawn_step[ok] * rec.dt_s + free_flow_s[ok]


def _time_grid(
    rec: EpisodeRecord, times: list[np.ndarray], window_s: float, t_end_s: float | None
) -> np.ndarray:
    """Times (s) ``0, dt, ...`` to ``t_end_s``, or to the episode's end and on until the
    window has drained after the last of ``times``."""
    end = rec.num_steps * rec.dt_s if t_end_s is None else t_end_s
    if t_end_s is None:
        last = max([float(x.max()) for x in times if x.size] or [0.0])
        end = max(end, float(np.ceil(last + window_s)))
    return np.arange(0.0, end + rec.dt_s, rec.dt_s)


def throughput_curves(
    rec: EpisodeRecord,
    free_flow_at_vmax_s: np.ndarray,
    window_s: float = 60.0,
    t_end_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``t (s)``, actual and reference exits per minute (``window_s`` sliding window); the
    reference (module docstring) exits each aircraft at spawn + ``free_flow_at_vmax_s``.
    The reference is not a bound; :func:`throughput_bound_curves` is."""
    ref = reference_exit_times_s(rec, free_flow_at_vmax_s)
    ex = exit_times_s(rec)
    t = _time_grid(rec, [ref, ex], window_s, t_end_s)
    return t, throughput_per_min(ex, t, window_s), throughput_per_min(ref, t, window_s)


def passes_gates(network: Network, rec: EpisodeRecord) -> np.ndarray:
    """``(N,)``: whether each aircraft's flown polyline (its spawn point, then its position
    after each step in the air) passes through every gate of its route in order: for each
    gate, after the previous one, a point of the polyline on the gate line within half the
    corridor width of the gate centre (ends included). False for aircraft that never flew
    and on the randomized ``single`` network."""
    N = rec.pos.shape[1]
    out = np.zeros(N, dtype=bool)
    if network.randomized:
        return out
    start = rec.step_start_positions()
    for n in range(N):
        act = rec.active[:, n]
        if not act.any():
            continue
        p0, p1 = start[act, n], rec.pos[act, n]
        k = np.arange(len(p0))
        k_prev, f_prev, ok = 0, 0.0, True
        for c in (network.corridor(i) for i in network.routes[int(rec.route_id[n])]):
            u = np.array([np.cos(c.heading_rad), np.sin(c.heading_rad)])
            nrm = np.array([-u[1], u[0]])
            for centre in (c.entry_km, c.exit_km):
                g = np.array(centre) * KM_TO_M
                s0, s1 = (p0 - g) @ u, (p1 - g) @ u
                den = s0 - s1
                f = np.clip(
                    np.where(den != 0.0, s0 / np.where(den != 0.0, den, 1.0), 0.0), 0.0, 1.0
                )
                lateral = (p0 + f[:, None] * (p1 - p0) - g) @ nrm
                hit = (
                    (np.minimum(s0, s1) <= 0.0)
                    & (np.maximum(s0, s1) >= 0.0)
                    & (np.abs(lateral) <= 0.5 * c.width_km * KM_TO_M)
                    & ((k > k_prev) | ((k == k_prev) & (f >= f_prev)))
                )
                idx = np.flatnonzero(hit)
                if not idx.size:
                    ok = False
                    break
                k_prev, f_prev = int(idx[0]), float(f[idx[0]])
            if not ok:
                break
        out[n] = ok
    return out


def earliest_exit_times_s(
    network: Network,
    rec: EpisodeRecord,
    goal_threshold_km: float = 0.35,
    a_max_mps2: float | None = None,
) -> np.ndarray:
    """``e_i`` (s) per aircraft, the earliest time it could have reached its goal (module
    docstring, throughput bound); NaN where it never spawned and on the randomized
    ``single`` network."""
    N = rec.pos.shape[1]
    if network.randomized:
        return np.full(N, np.nan)
    spawned = rec.spawn_step >= 0
    free = free_flow_path_m(network, rec.route_id, rec.spawn_pos, goal_threshold_km)
    goal = np.array([network.final_goal_km(int(r)) for r in rec.route_id]) * KM_TO_M
    straight = np.maximum(np.hypot(*(rec.spawn_pos - goal).T) - goal_threshold_km * KM_TO_M, 0.0)
    dist = np.maximum(
        np.where(passes_gates(network, rec), free, straight) - ROUNDING_ALLOWANCE_M, 0.0
    )
    first = np.clip(rec.spawn_step, 0, max(rec.num_steps - 1, 0))
    flew = spawned & (rec.spawn_step < rec.num_steps)
    if rec.num_steps:
        step0 = rec.pos[first, np.arange(N)] - rec.spawn_pos
        v0 = np.where(flew, np.hypot(step0[:, 0], step0[:, 1]) / rec.dt_s, rec.v_max_mps)
    else:
        v0 = rec.v_max_mps
    t = _time_to_cover(dist, v0, rec.v_max_mps, a_max_mps2)
    return np.where(spawned, rec.spawn_step * rec.dt_s + t, np.nan)


def throughput_bound_curves(
    rec: EpisodeRecord,
    earliest_exit_s: np.ndarray,
    window_s: float = 60.0,
    t_end_s: float | None = None,
) -> dict[str, np.ndarray]:
    """The throughput bound (module docstring) on a time grid: ``t_s``; cumulative exits
    ``exits`` ``A(t)`` and their bound ``exits_bound`` ``B(t)``; exits per minute in the
    ``window_s`` sliding window, ``per_min`` and its bound ``per_min_bound``
    ``(B(t) - A(t - window_s)) 60 / window_s``."""
    ex = np.sort(exit_times_s(rec))
    e = np.sort(earliest_exit_s[np.isfinite(earliest_exit_s)])
    t = _time_grid(rec, [e, ex], window_s, t_end_s)
    a = np.searchsorted(ex, t, side="right")
    b = np.searchsorted(e, t, side="right")
    before = np.searchsorted(ex, t - window_s, side="right")
    return {
        "t_s": t,
        "exits": a.astype(float),
        "exits_bound": b.astype(float),
        "per_min": throughput_per_min(ex, t, window_s),
        "per_min_bound": (b - before) * (60.0 / window_s),
    }


def _gate_crossing(
    pos0: np.ndarray, pos1: np.ndarray, origin: np.ndarray, axis: np.ndarray, offset: float
) -> np.ndarray:
    """Fraction in [0, 1] of the step at which the along-axis coordinate reaches ``offset``."""
    s0 = (pos0 - origin) @ axis - offset
    s1 = (pos1 - origin) @ axis - offset
    den = s1 - s0
    return np.clip(
        np.where(np.abs(den) > 1e-9, -s0 / np.where(np.abs(den) > 1e-9, den, 1.0), 0.0), 0.0, 1.0
    )


def route_stretch(network: Network, rec: EpisodeRecord) -> dict[str, np.ndarray]:
    """Per aircraft: distance (m) and time (s) flown between the first corridor's entry
    gate and the last corridor's exit gate (NaN if it did not fly the whole stretch)."""
    N = rec.pos.shape[1]
    dist = np.full(N, np.nan)
    time = np.full(N, np.nan)
    if network.randomized or rec.num_steps == 0:
        return {"distance_m": dist, "time_s": time}
    start = step_start_positions(rec)
    seg = np.hypot(*(rec.pos - start).transpose(2, 0, 1))
    for n in range(N):
        act = rec.active[:, n]
        if not act.any():
            continue
        route = network.routes[int(rec.route_id[n])]
        last_leg = len(route) - 1
        ph, leg = rec.phase[:, n], rec.leg[:, n]
        k_in = np.flatnonzero(act & (leg == 0) & (ph == IN))
        k_out = np.flatnonzero(act & (leg == last_leg) & (ph == POST))
        if not k_in.size or not k_out.size:
            continue
        k0, k1 = int(k_in[0]), int(k_out[0])
        if k1 < k0:
            continue
        c0, c1 = network.corridor(route[0]), network.corridor(route[-1])
        e0 = np.array(c0.entry_km) * KM_TO_M
        u0 = np.array([np.cos(c0.heading_rad), np.sin(c0.heading_rad)])
        e1 = np.array(c1.entry_km) * KM_TO_M
        u1 = np.array([np.cos(c1.heading_rad), np.sin(c1.heading_rad)])
        f0 = _gate_crossing(start[k0, n], rec.pos[k0, n], e0, u0, 0.0)
        f1 = _gate_crossing(start[k1, n], rec.pos[k1, n], e1, u1, c1.length_km * KM_TO_M)
        if k0 == k1:
            d = (f1 - f0) * seg[k0, n]
            t = (f1 - f0) * rec.dt_s
        else:
            d = (1 - f0) * seg[k0, n] + seg[k0 + 1 : k1, n].sum() + f1 * seg[k1, n]
            t = ((1 - f0) + (k1 - k0 - 1) + f1) * rec.dt_s
        dist[n], time[n] = d, t
    return {"distance_m": dist, "time_s": time}


def route_statistics(network: Network, rec: EpisodeRecord) -> list[dict[str, float]]:
    """Table VII rows for one episode: one dict per route of the network (module
    docstring), with the counts of its ``aircraft``, of those ``finished`` and of those
    finished ``through_gates`` (:func:`passes_gates`: held to ``shortest_km``)."""
    rows: list[dict[str, float]] = []
    if network.randomized:
        return rows
    st = route_stretch(network, rec)
    fin = rec.finish_step >= 0
    through = fin & passes_gates(network, rec)
    for k, name in enumerate(network.route_names):
        on = rec.route_id == k
        ok = on & fin & np.isfinite(st["distance_m"]) & (st["time_s"] > 0)
        d = st["distance_m"][ok]
        t = st["time_s"][ok]
        rows.append(
            {
                "route": name,
                "route_index": k,
                "aircraft": int(on.sum()),
                "finished": int((on & fin).sum()),
                "through_gates": int((on & through).sum()),
                "shortest_km": network.shortest_route_km(k),
                "centerline_km": network.route_length_km(k),
                "actual_km": float(d.mean() / KM_TO_M) if d.size else float("nan"),
                "speed_kt": float(np.mean(d / t) * MPS_TO_KT) if d.size else float("nan"),
            }
        )
    return rows


def corridor_conformance(network: Network, rec: EpisodeRecord) -> list[dict[str, float]]:
    """One row per corridor of the network, in file order: ``aircraft`` that flew in it,
    ``in_corridor_s`` (aircraft-seconds in phase 2 on it) and ``outside_pct`` (the share
    of those outside the walls; NaN where nobody flew it). Empty for a randomized
    network."""
    if network.randomized:
        return []
    ids = [c.id for c in network.corridors]
    longest = max(len(r) for r in network.routes)
    table = np.array(
        [[ids.index(r[min(k, len(r) - 1)]) for k in range(longest)] for r in network.routes]
    )  # (routes, legs) -> corridor index
    leg = np.clip(rec.leg, 0, longest - 1)
    corridor = table[rec.route_id[None, :], leg]  # (T, N)
    in_phase = rec.active & (rec.phase == IN)
    steps = np.bincount(corridor[in_phase], minlength=len(ids))
    outside = np.bincount(corridor[in_phase & ~rec.inside], minlength=len(ids))
    flew = np.zeros((len(ids), rec.pos.shape[1]), dtype=bool)
    flew[corridor[in_phase], np.nonzero(in_phase)[1]] = True
    return [
        {
            "corridor": cid,
            "aircraft": int(flew[i].sum()),
            "in_corridor_s": float(steps[i] * rec.dt_s),
            "outside_pct": float(100.0 * outside[i] / steps[i]) if steps[i] else float("nan"),
        }
        for i, cid in enumerate(ids)
    ]


def flow_metrics(
    network: Network,
    rec: EpisodeRecord,
    *,
    goal_threshold_km: float = 0.35,
    spawn_speed_kt: float = 60.0,
    a_max_mps2: float | None = None,
    reference_v_max_kt: float = 175.0,
    nmac_km: float = DEFAULT_NMAC_KM,
    window_s: float = 60.0,
    separation_km: float = SEPARATION_KM,
) -> dict[str, float]:
    """Per-episode flow extras (see module docstring); NaN where undefined."""
    v0 = spawn_speed_kt * KT_TO_MPS
    ff = free_flow_time_s(network, rec, goal_threshold_km, None, v0, a_max_mps2)
    ff_ref = free_flow_time_s(
        network, rec, goal_threshold_km, reference_v_max_kt * KT_TO_MPS, v0, a_max_mps2
    )
    tt = travel_time_s(rec)
    fin = np.isfinite(tt) & np.isfinite(ff)
    delay = entry_delays_s(rec)
    due = np.isfinite(delay)
    out = {
        "nmac_count": float(nmac_count(rec, nmac_km)),
        **separation_by_cooperation(rec, separation_km),
        "travel_time_s": float(np.nanmean(tt)) if np.isfinite(tt).any() else float("nan"),
        "free_flow_time_s": float(ff[fin].mean()) if fin.any() else float("nan"),
        "travel_time_ratio": float(np.mean(tt[fin] / ff[fin])) if fin.any() else float("nan"),
        "entry_delay_mean_s": float(delay[due].mean()) if due.any() else float("nan"),
        "entry_delay_max_s": float(delay[due].max()) if due.any() else float("nan"),
        "throughput_steady_per_min": steady_throughput_per_min(rec),
    }
    nan = float("nan")
    peaks = {
        "throughput_peak_per_min": nan,
        "throughput_bound_peak_per_min": nan,
        "throughput_reference_peak_per_min": nan,
    }
    if np.isfinite(ff_ref).any():
        _, _, ref = throughput_curves(rec, ff_ref, window_s)
        bound = throughput_bound_curves(
            rec, earliest_exit_times_s(network, rec, goal_threshold_km, a_max_mps2), window_s
        )
        peaks = {
            "throughput_peak_per_min": float(bound["per_min"].max()),
            "throughput_bound_peak_per_min": float(bound["per_min_bound"].max()),
            "throughput_reference_peak_per_min": float(ref.max()),
        }
    return {**out, **peaks}
