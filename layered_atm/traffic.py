"""Traffic plans: geometry, routes, speed classes and spawn schedule of each episode.

A plan holds, for ``M`` episodes of ``N`` aircraft (SI units, world frame):
corridor geometry per episode, each aircraft's route (corridor indices), the goal it
observes on each leg (the next corridor's entry gate, or the final goal on the last
leg) with the goal's heading (the next corridor's axis, or on the last leg the
direction from the exit gate to the final goal), its speed ceiling, and where and when
it enters.

Spawn modes (:class:`~layered_atm.config.EnvConfig.spawn`):

* ``metered``: the k-th aircraft of an entry point enters at ``k * metering_interval_s``
  (entry points staggered within one interval) at the approach point ``approach_km``
  behind the entry gate, on the corridor axis, at ``spawn_speed_kt``; it waits while
  the approach point is not clear (see :mod:`layered_atm.sim`).
* ``queue``: all aircraft at t = 0 at ``spawn_speed_kt`` in queues ``queue_gap_km``
  apart behind their entry corridors (the authors' published runs).

Traffic modes (:class:`~layered_atm.config.TrafficConfig`, ``EnvConfig.traffic``):
``deterministic`` places every aircraft exactly there; ``stochastic`` then shuffles the
round-robin route order and the entry points' release order and jitters release times,
spawn points, headings and speeds, drawing after the route assignment and the slow
aircraft (which both modes draw alike from the same generator).

Random numbers come from one generator per call, in a fixed order, so a plan is a
function of the generator's state: :func:`plan_network` of one episode with
``numpy.random.default_rng(s)`` gives the same episode whatever other episodes are
planned beside it (:func:`plan_episodes` stacks such plans into one batch).

The randomized ``single`` network draws its corridor and queue from
:class:`~layered_atm.config.SingleCorridorRandomization` (paper Table I) instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from layered_atm.config import EnvConfig, TrafficConfig
from layered_atm.network import Network
from layered_atm.units import KM_TO_M, KT_TO_MPS
from layered_atm.validation import ConfigError


@dataclass
class EpisodePlan:
    """Arrays with a leading episode axis ``M``; ``C`` corridors, ``R`` max route length."""

    entry: np.ndarray  # (M, C, 2) m
    axis: np.ndarray  # (M, C, 2) unit vectors
    length: np.ndarray  # (M, C) m
    width: np.ndarray  # (M, C) m
    route: np.ndarray  # (M, N, R) corridor indices (padded with the last)
    route_len: np.ndarray  # (M, N) number of legs
    route_id: np.ndarray  # (M, N) index into network.routes
    leg_goal: np.ndarray  # (M, N, R, 2) m, goal observed on each leg
    leg_goal_heading: np.ndarray  # (M, N, R, 2) unit vectors, heading wanted at that goal
    goal_cos_tolerance: np.ndarray  # (M,) final goal reached only if cos(heading error) >= it
    goal_gate: np.ndarray  # (M,) bool, final goal is a gate line (else a circle)
    spawn_state: np.ndarray  # (M, N, 4)
    spawn_time: np.ndarray  # (M, N) s
    entry_id: np.ndarray  # (M, N) entry point index (for spawn clearance)
    v_max: np.ndarray  # (M, N) m/s
    world_key: np.ndarray | None = None  # (M,) uint64, the off-nominal world's random key


def plan_episodes(
    network: Network,
    n: int,
    configs: Sequence[EnvConfig],
    seeds: Sequence[int],
    route_ids: np.ndarray | None = None,
) -> EpisodePlan:
    """One episode per seed, each drawn by :func:`plan_network` from its own generator
    ``numpy.random.default_rng(seed)`` under its config (as a one-episode simulator
    reset with that seed and config draws it), stacked along the episode axis."""
    plans = [
        plan_network(network, 1, n, cfg, np.random.default_rng(s), route_ids)
        for cfg, s in zip(configs, seeds, strict=True)
    ]
    return EpisodePlan(
        **{f.name: np.concatenate([getattr(p, f.name) for p in plans]) for f in fields(EpisodePlan)}
    )


def _corridor_arrays(network: Network) -> tuple[np.ndarray, ...]:
    entry = np.array([c.entry_km for c in network.corridors]) * KM_TO_M
    exit_ = np.array([c.exit_km for c in network.corridors]) * KM_TO_M
    vec = exit_ - entry
    length = np.hypot(vec[:, 0], vec[:, 1])
    axis = vec / length[:, None]
    width = np.array([c.width_km for c in network.corridors]) * KM_TO_M
    return entry, axis, length, width


def _slow_mask(m: int, n: int, num_slow: int, rng: np.random.Generator) -> np.ndarray:
    if num_slow > n:
        raise ConfigError(f"num_slow={num_slow} exceeds the number of aircraft ({n})")
    mask = np.zeros((m, n), dtype=bool)
    if num_slow:
        order = np.argsort(rng.random((m, n)), axis=1)[:, :num_slow]
        np.put_along_axis(mask, order, True, axis=1)
    return mask


def _jittered_releases(
    t_spawn: np.ndarray,
    eid: np.ndarray,
    k_at_entry: np.ndarray,
    n_entries: int,
    traffic: TrafficConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """Release times ``(M, N)`` s: the slots ``t_spawn`` plus a uniform jitter of up to
    ``metering_jitter_s``, clipped at 0, each then delayed to at least
    ``metering_min_gap_s`` after the previous release (k - 1) at its entry point ``eid``.

    The delay is ``t'_k = max(t_k, t'_{k-1} + g)``, in closed form ``t'_k = k g +
    max_{i <= k} (t_i - i g)``: a running maximum over each entry point's releases."""
    j = traffic.metering_jitter_s
    t = np.maximum(t_spawn + rng.uniform(-j, j, t_spawn.shape), 0.0)
    g = traffic.metering_min_gap_s
    m, n = t.shape
    table = np.full((m, n_entries, n), -np.inf)
    e = np.arange(m)[:, None]
    table[e, eid, k_at_entry] = t - k_at_entry * g
    table = np.maximum.accumulate(table, axis=2)
    return table[e, eid, k_at_entry] + k_at_entry * g


def _jittered_spawn(
    pos: np.ndarray,
    axis: np.ndarray,
    heading: np.ndarray,
    v_max: np.ndarray,
    cfg: EnvConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Spawn points ``(M, N, 2)`` m, headings ``(M, N)`` rad and speeds ``(M, N)`` m/s of
    :class:`~layered_atm.config.TrafficConfig`'s stochastic mode, from the nominal points
    ``pos`` on the first corridors' axes ``axis (M, N, 2)`` and headings ``heading``."""
    tr = cfg.traffic
    shape = heading.shape
    along = rng.uniform(-tr.spawn_along_jitter_km, tr.spawn_along_jitter_km, shape) * KM_TO_M
    lateral = rng.uniform(-tr.spawn_lateral_jitter_km, tr.spawn_lateral_jitter_km, shape)
    normal = np.stack([-axis[..., 1], axis[..., 0]], -1)
    pos = pos - along[..., None] * axis + (lateral * KM_TO_M)[..., None] * normal
    dh = np.deg2rad(rng.uniform(-tr.heading_jitter_deg, tr.heading_jitter_deg, shape))
    heading = np.angle(np.exp(1j * (heading + dh)))
    lo = np.maximum((cfg.spawn_speed_kt - tr.speed_jitter_kt) * KT_TO_MPS, cfg.dynamics.v_min_mps)
    hi = np.minimum((cfg.spawn_speed_kt + tr.speed_jitter_kt) * KT_TO_MPS, v_max)
    speed = lo + rng.random(shape) * np.maximum(hi - lo, 0.0)
    return pos, heading, speed


def plan_single(
    network: Network, m: int, n: int, cfg: EnvConfig, rng: np.random.Generator
) -> EpisodePlan:
    """Randomized single-corridor episodes, vectorized over ``m`` episodes; the corridor
    width is the network file's, everything else is drawn from ``cfg.single``."""
    r = cfg.single
    length = rng.uniform(r.length_km_min, r.length_km_max, m) * KM_TO_M
    ori = np.deg2rad(rng.uniform(-r.orientation_deg_max, r.orientation_deg_max, m))
    axis = np.stack([np.cos(ori), np.sin(ori)], -1)
    normal = np.stack([-axis[:, 1], axis[:, 0]], -1)
    entry = np.zeros((m, 2))
    exit_ = entry + length[:, None] * axis
    gaps = rng.uniform(r.spawn_gap_km_min, r.spawn_gap_km_max, (m, n)) * KM_TO_M
    back = r.first_gap_km * KM_TO_M + np.cumsum(gaps, axis=1) - gaps[:, :1]
    lat = rng.uniform(-r.lateral_offset_km_max, r.lateral_offset_km_max, (m, n)) * KM_TO_M
    pos = entry[:, None] - back[..., None] * axis[:, None] + lat[..., None] * normal[:, None]
    heading = ori[:, None] + np.deg2rad(
        rng.uniform(-r.heading_offset_deg_max, r.heading_offset_deg_max, (m, n))
    )
    speed = rng.uniform(r.initial_speed_kt_min, r.initial_speed_kt_max, (m, n)) * KT_TO_MPS
    v_max_kt = np.where(rng.random((m, n)) < r.slow_share, r.slow_v_max_kt, cfg.dynamics.v_max_kt)
    v_max_kt = np.where(_slow_mask(m, n, cfg.num_slow, rng), cfg.slow_v_max_kt, v_max_kt)
    v_max = v_max_kt * KT_TO_MPS
    speed = np.clip(speed, cfg.dynamics.v_min_mps, v_max)
    goal_off = np.deg2rad(rng.uniform(-r.goal_angle_deg_max, r.goal_angle_deg_max, m))
    goal_ang = ori + goal_off
    goal_dist = rng.uniform(r.goal_offset_km_min, r.goal_offset_km, m) * KM_TO_M
    goal = exit_ + goal_dist[:, None] * np.stack([np.cos(goal_ang), np.sin(goal_ang)], -1)
    jitter = np.deg2rad(rng.uniform(-r.goal_heading_jitter_deg, r.goal_heading_jitter_deg, m))
    goal_hdg = ori + r.goal_heading_turn_ratio * goal_off + jitter
    goal_dir = np.stack([np.cos(goal_hdg), np.sin(goal_hdg)], -1)
    state = np.stack([pos[..., 0], pos[..., 1], np.angle(np.exp(1j * heading)), speed], -1)
    return EpisodePlan(
        entry=entry[:, None],
        axis=axis[:, None],
        length=length[:, None],
        width=np.full((m, 1), network.corridors[0].width_km * KM_TO_M),
        route=np.zeros((m, n, 1), dtype=np.int64),
        route_len=np.ones((m, n), dtype=np.int64),
        route_id=np.zeros((m, n), dtype=np.int64),
        leg_goal=np.broadcast_to(goal[:, None, None, :], (m, n, 1, 2)).copy(),
        leg_goal_heading=np.broadcast_to(goal_dir[:, None, None, :], (m, n, 1, 2)).copy(),
        goal_cos_tolerance=np.full(
            m,
            -np.inf
            if r.goal_heading_tolerance_deg >= 180.0
            else np.cos(np.deg2rad(r.goal_heading_tolerance_deg)),
        ),
        goal_gate=np.full(m, r.goal_gate),
        spawn_state=state,
        spawn_time=np.zeros((m, n)),
        entry_id=np.zeros((m, n), dtype=np.int64),
        v_max=v_max,
    )


def plan_network(
    network: Network,
    m: int,
    n: int,
    cfg: EnvConfig,
    rng: np.random.Generator,
    route_ids: np.ndarray | None = None,
) -> EpisodePlan:
    """Episodes on ``network`` (the randomized ``single`` corridor: :func:`plan_single`).
    ``route_ids (n,)`` or ``(m, n)`` overrides the route assignment. With an off-nominal
    world (:attr:`EnvConfig.off_nominal`) each episode then draws its world's random key
    (:mod:`layered_atm.random_streams`), last, so the traffic is the nominal one; else the
    key is 0 and nothing more is drawn."""
    if network.randomized:
        plan = plan_single(network, m, n, cfg, rng)
    else:
        plan = _plan_fixed(network, m, n, cfg, rng, route_ids)
    plan.world_key = np.zeros(m, dtype=np.uint64)
    if cfg.off_nominal:
        plan.world_key = rng.integers(0, 2**63, size=m, dtype=np.int64).astype(np.uint64)
    return plan


def _plan_fixed(
    network: Network,
    m: int,
    n: int,
    cfg: EnvConfig,
    rng: np.random.Generator,
    route_ids: np.ndarray | None,
) -> EpisodePlan:
    entry, axis, length, width = _corridor_arrays(network)
    n_routes = len(network.routes)
    if route_ids is not None:
        rid = np.broadcast_to(np.asarray(route_ids, dtype=np.int64), (m, n)).copy()
        if rid.min() < 0 or rid.max() >= n_routes:
            raise ConfigError(
                f"route ids must lie in [0, {n_routes - 1}] for network {network.name!r}"
            )
    elif cfg.route_assignment == "round_robin":
        rid = np.broadcast_to(np.arange(n) % n_routes, (m, n)).copy()
    else:
        rid = rng.integers(0, n_routes, (m, n))
    rmax = max(len(r) for r in network.routes)
    route_tab = np.array(
        [
            [network.corridor_index(c) for c in r]
            + [network.corridor_index(r[-1])] * (rmax - len(r))
            for r in network.routes
        ]
    )
    rlen_tab = np.array([len(r) for r in network.routes])
    goal_tab = np.zeros((n_routes, rmax, 2))
    heading_tab = np.zeros((n_routes, rmax, 2))
    for k, r in enumerate(network.routes):
        idx = route_tab[k]
        goal_tab[k, : len(r) - 1] = entry[idx[1 : len(r)]]
        heading_tab[k, : len(r) - 1] = axis[idx[1 : len(r)]]
        goal_tab[k, len(r) - 1 :] = np.array(network.final_goal_km(k)) * KM_TO_M
        heading_tab[k, len(r) - 1 :] = axis[idx[-1]]  # the final goal lies on the last axis
    entries = network.entry_corridors
    entry_of_route = np.array([entries.index(r[0]) for r in network.routes])
    slow = _slow_mask(m, n, cfg.num_slow, rng)
    traffic = cfg.traffic
    if traffic.stochastic and route_ids is None and cfg.route_assignment == "round_robin":
        rid = np.take_along_axis(rid, np.argsort(rng.random((m, n)), axis=1), axis=1)
    first_corr = route_tab[rid, 0]
    eid = entry_of_route[rid]
    k_at_entry = _rank_in_group(eid)  # k-th aircraft at each entry point (by index)
    ax = axis[first_corr]
    v_max = np.where(slow, cfg.slow_v_max_kt, cfg.dynamics.v_max_kt) * KT_TO_MPS
    speed = np.minimum(cfg.spawn_speed_kt * KT_TO_MPS, v_max)
    if cfg.spawn == "queue":
        back = cfg.approach_km * KM_TO_M + k_at_entry * cfg.queue_gap_km * KM_TO_M
        t_spawn = np.zeros((m, n))
    else:
        back = np.full((m, n), cfg.approach_km * KM_TO_M)
        order = eid
        if traffic.stochastic:
            order = np.take_along_axis(
                np.argsort(rng.random((m, len(entries))), axis=1), eid, axis=1
            )
        t_spawn = (k_at_entry + order / max(len(entries), 1)) * cfg.metering_interval_s
        if traffic.stochastic:
            t_spawn = _jittered_releases(t_spawn, eid, k_at_entry, len(entries), traffic, rng)
    pos = entry[first_corr] - back[..., None] * ax
    heading = np.arctan2(ax[..., 1], ax[..., 0])
    if traffic.stochastic:
        pos, heading, speed = _jittered_spawn(pos, ax, heading, v_max, cfg, rng)
    state = np.stack([pos[..., 0], pos[..., 1], heading, speed], -1)
    return EpisodePlan(
        entry=np.broadcast_to(entry, (m, *entry.shape)).copy(),
        axis=np.broadcast_to(axis, (m, *axis.shape)).copy(),
        length=np.broadcast_to(length, (m, *length.shape)).copy(),
        width=np.broadcast_to(width, (m, *width.shape)).copy(),
        route=route_tab[rid],
        route_len=rlen_tab[rid],
        route_id=rid,
        leg_goal=goal_tab[rid],
        leg_goal_heading=heading_tab[rid],
        goal_cos_tolerance=np.full(m, -np.inf),  # a network's final goal: any heading
        goal_gate=np.zeros(m, dtype=bool),  # and the paper's goal circle
        spawn_state=state,
        spawn_time=t_spawn,
        entry_id=eid,
        v_max=v_max,
    )


def _rank_in_group(group: np.ndarray) -> np.ndarray:
    """Per row of ``group (M, N)`` (integer labels), each entry's rank among the entries of
    its label, by index: ``#{j < i : group[j] == group[i]}``, in O(N log N)."""
    n = group.shape[1]
    order = np.argsort(group, axis=1, kind="stable")
    labels = np.take_along_axis(group, order, axis=1)
    pos = np.broadcast_to(np.arange(n), group.shape)
    first = np.ones(group.shape, dtype=bool)
    first[:, 1:] = labels[:, 1:] != labels[:, :-1]
    start = np.maximum.accumulate(np.where(first, pos, 0), axis=1)
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, pos - start, axis=1)
    return rank
