"""Perception: what each aircraft knows of itself and of the others.

Every layer above the simulator (the policy's observation, the safety filter's neighbour
set, the rule-based controller's leaders) reads the world through this model; metrics
and the separation record always use the truth. With every field at zero (the default)
the sensed world is the true one, bit for bit.

**Others** (``SensedWorld.others``, one sensed state per aircraft, as every other aircraft
receives it, e.g. a surveillance broadcast): aircraft ``j``'s ground state ``d =
sensing_delay_s / dt`` steps ago, ``x_j(t - d)`` (position m, ground track rad, ground
speed m/s), with

    position  p~_j = p_j(t - d) + b_j + n_j(t),   n_j(t) ~ N(0, position_noise_m^2 I)
    velocity  v~_j = v_j(t - d) + m_j(t),         m_j(t) ~ N(0, velocity_noise_mps^2 I)

(track and ground speed recomputed from ``v~_j``), ``b_j ~ N(0, position_bias_m^2 I)``
drawn once per aircraft and episode, ``n, m`` independently per aircraft and step. An
aircraft is sensed only if it was in the air ``d`` steps ago and still is (an aircraft
that has just entered is unseen for ``d`` steps).

**Tracking** (``track_window_s``, 5 s by default; only with position noise): each
aircraft's track is the mean of its last ``m = track_window_s / dt`` receptions, each
moved ahead to the latest one along the ground velocities measured in between,

    p^_j = (1/m) sum_{k=0}^{m-1} ( p~_j(t - k) + dt sum_{l=1}^{k} v~_j(t - l) ),

with the velocity ``v~_j(t)`` of the latest reception (a finite-memory tracker, as a
surveillance service runs on every broadcast; per-pair dropout only decides whether a
receiver gets the track in a step). Under the simulator's Euler steps the moved-ahead
receptions differ from the latest position only by their noise, so the position noise's
variance falls by ``m`` (velocity noise adds ``dt^2 sigma_v^2`` per step moved) while the
bias stays; an aircraft in the air for fewer than ``m`` steps gets the mean of the
receptions it has. The 5 s default cuts 30 m of noise to 13.4 m; ``track_window_s = 0``
(or one step) passes the receptions on as they are. Without position noise there is
nothing to track and the receptions pass as they are whatever the window.

**Time stamps** (``extrapolate``, on by default): the sensed states carry the time they
were measured, so each aircraft moves them ahead to the present at their sensed ground
velocity, ``p~_j + d dt v~_j`` (straight flight; a neighbour's turn or speed change within
the delay is not seen). Off, the ``d`` steps old positions are used as they are.

**Dropout.** In each step each aircraft misses each other aircraft independently with
probability ``dropout`` (lost messages): the pair ``(i, j)`` is unseen by ``i`` when
``uniform(key, CH_DROPOUT, t, i, j) < dropout`` (:mod:`layered_atm.random_streams`).
A missed neighbour is absent from ``i``'s observation this step.

**Coasting** (``coast_s``, 5 s by default; only with dropout): the safety filter keeps a
neighbour it missed. Where ``i`` misses ``j`` at step t but received it at step ``t - k``,
``1 <= k <= K = coast_s / dt`` (its latest reception, ``j`` still in the air), ``i``'s
filter gets ``j``'s state as sensed then (``SensedWorld.recent``), moved ahead by ``k dt``
along the ground velocity measured then, with its age ``k``:

    p^_j(t) = p~_j(t - k) + k dt v~_j(t - k)        (straight flight)

A neighbour's turn or speed change since its last reception is not seen; the filter
widens the separation it keeps toward a coasted neighbour by how far such a change can
take it in ``k dt`` (:mod:`safety.cbf_filter`, "Coasted neighbours"). The policy's
observation shows this step's receptions only (it is trained on them).

**Own state** (navigation): position ``p_i(t) + e_i(t)``, ``e_i(t) ~ N(0,
nav_position_noise_m^2 I)`` per step; heading and speed are the ground track and ground
speed, as a navigation system reports them (they equal heading and airspeed without
wind). Each aircraft's corridor frame and goal vectors in its observation are computed
from this position.

Random numbers are counter-based (:mod:`layered_atm.random_streams`), keyed by the
episode, so they do not depend on batching and need no saved generator state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from layered_atm import kernel_cache, spatial_hash
from layered_atm.random_streams import (
    CH_BIAS,
    CH_DROPOUT,
    CH_NAV,
    CH_NOISE,
    normal,
    pair_uniform,
    uniform,
)
from layered_atm.spatial_hash import MARGIN_M, build_grid, cell_span
from layered_atm.validation import (
    ConfigError,
    require_positive,
    require_range,
    require_whole_steps,
)

kernel_cache.configure()


@dataclass(frozen=True)
class PerceptionConfig:
    """Sensing errors (module docstring); all off (0) by default. ``position_noise_m``,
    ``position_bias_m``, ``nav_position_noise_m``: standard deviations per axis (m);
    ``velocity_noise_mps`` per axis (m/s); ``dropout`` a probability in [0, 1);
    ``sensing_delay_s`` a whole number of time steps (s); ``extrapolate``: the delayed
    states are moved ahead to the present (time stamps); ``track_window_s``: the
    tracker's window (s, a whole number of time steps; 0 or one step: the receptions as
    they are; it acts only with ``position_noise_m``); ``coast_s``: how long the safety
    filter keeps a neighbour it missed (s, a whole number of time steps; 0: this step's
    receptions only; it acts only with ``dropout``)."""

    position_noise_m: float = 0.0
    velocity_noise_mps: float = 0.0
    position_bias_m: float = 0.0
    dropout: float = 0.0
    sensing_delay_s: float = 0.0
    nav_position_noise_m: float = 0.0
    extrapolate: bool = True
    track_window_s: float = 5.0
    coast_s: float = 5.0

    @property
    def enabled(self) -> bool:
        return any(
            v > 0
            for v in (
                self.position_noise_m,
                self.velocity_noise_mps,
                self.position_bias_m,
                self.dropout,
                self.sensing_delay_s,
                self.nav_position_noise_m,
            )
        )

    def delay_steps(self, dt_s: float) -> int:
        return int(round(self.sensing_delay_s / dt_s))

    def track_steps(self, dt_s: float) -> int:
        """Receptions in the tracker's window (1: no tracking, always without position
        noise)."""
        if self.position_noise_m == 0:
            return 1
        return max(1, int(round(self.track_window_s / dt_s)))

    def coast_steps(self, dt_s: float) -> int:
        """Steps a missed neighbour is coasted for (0: none, always without dropout)."""
        if self.dropout == 0:
            return 0
        return int(round(self.coast_s / dt_s))

    def validate(self, dt_s: float = 1.0) -> None:
        p = "perception."
        for name in (
            "position_noise_m",
            "velocity_noise_mps",
            "position_bias_m",
            "sensing_delay_s",
            "nav_position_noise_m",
            "track_window_s",
            "coast_s",
        ):
            require_positive(p + name, getattr(self, name), allow_zero=True)
        if not isinstance(self.extrapolate, bool):
            raise ConfigError(f"{p}extrapolate must be true or false")
        require_range(p + "dropout", self.dropout, 0.0, 1.0)
        if self.dropout >= 1.0:
            raise ConfigError(f"{p}dropout={self.dropout!r} must be < 1 (a probability)")
        for name in ("sensing_delay_s", "track_window_s", "coast_s"):
            require_whole_steps(p + name, getattr(self, name), dt_s)


@dataclass(frozen=True)
class SensedWorld:
    """The perceived world of ``E`` episodes x ``N`` aircraft at one step.

    ``others (E, N, 4)``: each aircraft's state as the others sense it (x, y m; ground
    track rad; ground speed m/s); ``visible (E, N)``: which can be sensed at all;
    ``key (E,)`` and ``step (E,)``: the dropout stream (``dropout`` probability);
    ``limits (E, N, 3)`` or None: the actuator limits each aircraft declares (omega_max
    rad/s, a_min, a_max m/s^2) for filters that use them; ``flagged (E, N)`` or None: the
    aircraft flagged as non-cooperative (:mod:`layered_atm.noncooperative`, ``declared``);
    ``recent (E, K, N, 4)`` and ``recent_visible (E, K, N)`` or None: ``others`` and
    ``visible`` of the ``K`` steps before, the latest first (``recent[:, k - 1]`` is
    ``k`` steps old), for coasting (module docstring; ``dt_s`` the time step, s)."""

    others: np.ndarray
    visible: np.ndarray
    key: np.ndarray
    step: np.ndarray
    dropout: float
    limits: np.ndarray | None = None
    flagged: np.ndarray | None = None
    recent: np.ndarray | None = None
    recent_visible: np.ndarray | None = None
    dt_s: float = 1.0

    def select(self, envs: np.ndarray) -> SensedWorld:
        """The sensed world of the episodes ``envs`` only."""
        return SensedWorld(
            self.others[envs],
            self.visible[envs],
            self.key[envs],
            self.step[envs],
            self.dropout,
            None if self.limits is None else self.limits[envs],
            None if self.flagged is None else self.flagged[envs],
            None if self.recent is None else self.recent[envs],
            None if self.recent_visible is None else self.recent_visible[envs],
            self.dt_s,
        )

    def flat_limits(self, flat: np.ndarray) -> np.ndarray | None:
        """The declared limits ``(B, 3)`` of the aircraft ``flat`` (indices into the
        flattened ``(E, N)`` batch), or None when none are declared."""
        if self.limits is None:
            return None
        return np.asarray(self.limits, dtype=np.float64).reshape(-1, 3)[flat]

    def dropped(self, e: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Whether aircraft ``i`` misses ``j`` this step in episode ``e`` (arrays of
        indices, broadcast)."""
        if self.dropout <= 0.0:
            return np.zeros(np.broadcast(e, i, j).shape, dtype=bool)
        return dropped(self.key[e], self.step[e], i, j, self.dropout)


def dropped(
    key: np.ndarray, step: np.ndarray, i: np.ndarray, j: np.ndarray, p: float
) -> np.ndarray:
    """The dropout draw of the pair (module docstring), vectorized; the kernels use the
    compiled :func:`~layered_atm.random_streams.pair_uniform`."""
    return uniform(key, CH_DROPOUT, step, i, j) < p


def ground_state(state: np.ndarray, wind_mps: np.ndarray | None) -> np.ndarray:
    """``state (E, N, 4)`` (heading, airspeed) as ground track and ground speed under
    the wind ``wind_mps (E, 2)`` (None: no wind, ``state`` itself)."""
    if wind_mps is None:
        return state
    v, th = state[..., 3], state[..., 2]
    vx = v * np.cos(th) + wind_mps[:, None, 0]
    vy = v * np.sin(th) + wind_mps[:, None, 1]
    out = state.copy()
    out[..., 2] = np.arctan2(vy, vx)
    out[..., 3] = np.hypot(vx, vy)
    return out


def sense_others(
    delayed: np.ndarray,
    cfg: PerceptionConfig,
    key: np.ndarray,
    step: np.ndarray,
    window: np.ndarray | None = None,
    window_visible: np.ndarray | None = None,
) -> np.ndarray:
    """The others' sensed states (module docstring) from their ground states ``delayed
    (E, N, 4)`` of ``d`` steps ago, at step ``step (E,)`` of episodes keyed ``key (E,)``,
    moved ahead by the delay with ``extrapolate``. With tracking, ``window (E, m, N, 4)``
    and ``window_visible (E, m, N)`` hold the ground states the last ``m`` receptions
    measured, oldest first (the last one is ``delayed``)."""
    if window is None or window.shape[1] == 1:
        out = _noisy(delayed, cfg, key, step)
    else:
        out = _tracked(window, window_visible, cfg, key, step)
    lead = cfg.sensing_delay_s if cfg.extrapolate else 0.0
    if lead:
        out = out.copy() if out is delayed else out
        out[..., 0] += lead * out[..., 3] * np.cos(out[..., 2])
        out[..., 1] += lead * out[..., 3] * np.sin(out[..., 2])
    return out


def _tracked(
    window: np.ndarray,
    visible: np.ndarray,
    cfg: PerceptionConfig,
    key: np.ndarray,
    step: np.ndarray,
) -> np.ndarray:
    """The tracks (module docstring, "Tracking") of the receptions ``window (E, m, N,
    4)`` (oldest first, the last one at step ``step``), each with its own noise."""
    m = window.shape[1]
    received = [_noisy(window[:, k], cfg, key, step - (m - 1 - k)) for k in range(m)]
    out = received[-1].copy()
    total = out[..., :2].copy()
    count = np.ones(out.shape[:2])
    ahead = np.zeros_like(total)  # dt * sum of the velocities measured since reception k
    alive = visible[:, -1].copy()  # an unbroken run of receptions up to the latest
    dt = cfg.track_window_s / m  # the window is m whole time steps (validated)
    for k in range(m - 2, -1, -1):
        r = received[k]
        ahead += dt * r[..., 3:4] * np.stack((np.cos(r[..., 2]), np.sin(r[..., 2])), -1)
        alive &= visible[:, k]
        total += np.where(alive[..., None], r[..., :2] + ahead, 0.0)
        count += alive
    out[..., :2] = total / count[..., None]
    return out


def _noisy(
    delayed: np.ndarray, cfg: PerceptionConfig, key: np.ndarray, step: np.ndarray
) -> np.ndarray:
    """``delayed`` with the sensing bias and noise (module docstring)."""
    if cfg.position_noise_m == 0 and cfg.velocity_noise_mps == 0 and cfg.position_bias_m == 0:
        return delayed
    E, N = delayed.shape[:2]
    k = key[:, None, None]
    t = step[:, None, None]
    i = np.arange(N)[None, :, None]
    ax = np.arange(2)[None, None, :]
    out = delayed.copy()
    pos = out[..., :2]
    if cfg.position_bias_m:
        pos += cfg.position_bias_m * normal(k, CH_BIAS, i, ax)
    if cfg.position_noise_m:
        pos += cfg.position_noise_m * normal(k, CH_NOISE, t, i, ax)
    if cfg.velocity_noise_mps:
        v, th = delayed[..., 3], delayed[..., 2]
        n = cfg.velocity_noise_mps * normal(k, CH_NOISE, t, i, ax + 2)
        vx = v * np.cos(th) + n[..., 0]
        vy = v * np.sin(th) + n[..., 1]
        out[..., 2] = np.arctan2(vy, vx)
        out[..., 3] = np.hypot(vx, vy)
    return out


def navigate(
    ground: np.ndarray, cfg: PerceptionConfig, key: np.ndarray, step: np.ndarray
) -> np.ndarray:
    """Each aircraft's own navigation state (module docstring) from its ground state
    ``ground (E, N, 4)``."""
    if cfg.nav_position_noise_m == 0:
        return ground
    N = ground.shape[1]
    out = ground.copy()
    out[..., :2] += cfg.nav_position_noise_m * normal(
        key[:, None, None], CH_NAV, step[:, None, None], np.arange(N)[None, :, None], np.arange(2)
    )
    return out


def sensed_pairs(
    own: np.ndarray,
    others: np.ndarray,
    active: np.ndarray,
    visible: np.ndarray,
    r2: float,
    key: np.ndarray,
    step: np.ndarray,
    p: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directed pairs ``(i, j)``, ``i != j``, of one episode, ``i`` active and ``j``
    visible, not dropped, its sensed position within ``sqrt(r2)`` (m) of ``i``'s own, in
    ``(e, i, j)`` order: ``own_idx (P,)`` (``i`` among the active aircraft in flat order),
    ``z (P, 10)`` = (own state of ``i``, sensed state of ``j``, 0, 0) and ``nb (P,)``
    (``j``'s flat index ``e N + j``), as
    :func:`perceived_pairs` gives for the true world. Found with the
    spatial hash (:mod:`layered_atm.spatial_hash`) in episodes of at least
    ``GRID_MIN_AIRCRAFT`` visible aircraft, the same pairs as the all-pairs loop."""
    return pairs_within(
        own, others, active, visible, r2, key, step, p, spatial_hash.GRID_MIN_AIRCRAFT
    )


def perceived_pairs(
    state: np.ndarray, active: np.ndarray, r2: float, sensed: SensedWorld | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The safety filters' neighbour pairs (:func:`sensed_pairs`): of the others as
    ``sensed`` delivers them, or of their true ``state`` without it."""
    if sensed is None:
        E = active.shape[0]
        zero_key, zero_step = np.zeros(E, dtype=np.uint64), np.zeros(E, dtype=np.int64)
        return sensed_pairs(state, state, active, active, r2, zero_key, zero_step, 0.0)
    others = np.asarray(sensed.others, dtype=np.float64)
    return sensed_pairs(
        state, others, active, sensed.visible, r2, sensed.key, sensed.step, float(sensed.dropout)
    )


def coasted_pairs(
    own: np.ndarray, active: np.ndarray, r2: float, sensed: SensedWorld
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The neighbours each active aircraft missed this step and keeps by coasting (module
    docstring, "Coasting"): the directed pairs ``(i, j)`` that :func:`sensed_pairs` drops
    for dropout, of a ``j`` received at most ``K`` steps before (``sensed.recent``) and
    in the air now, whose coasted position is within ``sqrt(r2)`` (m) of ``i``'s own
    ``own (E, N, 4)``, in ``(e, i, j)`` order: ``own_idx (Q,)``, ``z (Q, 10)`` (own
    state, coasted state, 0, 0), ``nb (Q,)`` as :func:`sensed_pairs` gives them, and
    ``age (Q,)``, the steps since the reception. Candidates come from the spatial hash
    around this step's receptions, the range padded by what ``K`` steps of flight at the
    fastest sensed speed can change."""
    recent = sensed.recent
    empty = np.zeros(0, dtype=np.int64)
    if recent is None or recent.shape[1] == 0 or sensed.dropout <= 0.0:
        return empty, np.zeros((0, 10)), empty, empty
    E, K, N = recent.shape[:3]
    others = np.asarray(sensed.others, dtype=np.float64)
    v_top = max(float(others[..., 3].max(initial=0.0)), float(recent[..., 3].max(initial=0.0)))
    pad = 2.0 * K * sensed.dt_s * v_top
    zero_key, zero_step = np.zeros(E, dtype=np.uint64), np.zeros(E, dtype=np.int64)
    own_idx, z, nb = sensed_pairs(
        own, others, active, sensed.visible, (math.sqrt(r2) + pad) ** 2, zero_key, zero_step, 0.0
    )
    flat_i = np.flatnonzero(active.ravel())[own_idx]
    e, i, j = flat_i // N, flat_i % N, nb % N
    p = float(sensed.dropout)
    key, step = sensed.key[e], sensed.step[e]
    miss = dropped(key, step, i, j, p)
    own_idx, z, nb, e, i, j, key, step = (a[miss] for a in (own_idx, z, nb, e, i, j, key, step))
    age = np.zeros(own_idx.size, dtype=np.int64)
    for k in range(1, K + 1):  # the latest reception first
        got = (age == 0) & sensed.recent_visible[e, k - 1, j]
        got &= ~dropped(key, np.maximum(step - k, 0), i, j, p)
        age[got] = k
    kept = age > 0
    own_idx, z, nb, e, j, age = own_idx[kept], z[kept], nb[kept], e[kept], j[kept], age[kept]
    state = recent[e, age - 1, j].copy()
    lead = age * sensed.dt_s * state[:, 3]
    state[:, 0] += lead * np.cos(state[:, 2])
    state[:, 1] += lead * np.sin(state[:, 2])
    rel = z[:, 0:2] - state[:, 0:2]
    near = rel[:, 0] * rel[:, 0] + rel[:, 1] * rel[:, 1] <= r2
    z = z[near]
    z[:, 4:8] = state[near]
    return own_idx[near], z, nb[near], age[near]


def pairs_within(
    own: np.ndarray,
    others: np.ndarray,
    active: np.ndarray,
    visible: np.ndarray,
    r2: float,
    key: np.ndarray,
    step: np.ndarray,
    p: float,
    grid_min: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`sensed_pairs` with the spatial hash in episodes of at least ``grid_min``
    visible aircraft; a batch with no such episode runs a kernel without the grid code,
    so small runs never compile it."""
    if visible.shape[1] < grid_min or visible.sum(-1).max(initial=0) < grid_min:
        return _sensed_pairs_all(own, others, active, visible, r2, key, step, p)
    return _sensed_pairs(own, others, active, visible, r2, key, step, p, grid_min)


@njit(cache=True, inline="always")
def pair_sensed(dx, dy, r2, visible_j, key_e, step_e, p, i, j):  # pragma: no cover
    """Whether ``i`` senses ``j`` this step (:func:`sensed_pairs`): ``j != i`` visible,
    at offset ``(dx, dy)`` (m) within ``sqrt(r2)``, not dropped. Scalars only: array
    arguments would cost a reference count per candidate pair."""
    if j == i or not visible_j or dx * dx + dy * dy > r2:
        return False
    return not (p > 0.0 and pair_uniform(key_e, step_e, i, j) < p)


@njit(cache=True)
def _sensed_pairs_all(own, others, active, visible, r2, key, step, p):  # pragma: no cover
    E, N = active.shape
    pair_i = np.empty(16 * N + 16, dtype=np.int64)  # flat (e, i) of each pair, grown below
    pair_j = np.empty(16 * N + 16, dtype=np.int64)
    own_c = np.empty(16 * N + 16, dtype=np.int64)
    q = 0
    c = 0
    for e in range(E):
        ke, se = key[e], step[e]
        for i in range(N):
            if not active[e, i]:
                continue
            xi, yi = own[e, i, 0], own[e, i, 1]
            for j in range(N):
                if pair_sensed(
                    xi - others[e, j, 0], yi - others[e, j, 1], r2, visible[e, j], ke, se, p, i, j
                ):
                    if q == pair_i.shape[0]:
                        pair_i = _grown(pair_i, 2 * q)
                        pair_j = _grown(pair_j, 2 * q)
                        own_c = _grown(own_c, 2 * q)
                    pair_i[q] = e * N + i
                    pair_j[q] = e * N + j
                    own_c[q] = c
                    q += 1
            c += 1
    return own_c[:q].copy(), pair_states(own, others, pair_i, pair_j, q, N), pair_j[:q].copy()


@njit(cache=True)
def pair_states(own, others, pair_i, pair_j, q, N):  # pragma: no cover - compiled
    """``z (q, 10)``: (own state of ``i``, sensed state of ``j``, 0, 0) per pair."""
    z = np.zeros((q, 10))
    for a in range(q):
        ei, ej = pair_i[a], pair_j[a]
        for k in range(4):
            z[a, k] = own[ei // N, ei % N, k]
            z[a, 4 + k] = others[ej // N, ej % N, k]
    return z


@njit(cache=True)
def _sensed_pairs(own, others, active, visible, r2, key, step, p, grid_min):  # pragma: no cover
    E, N = active.shape
    r = math.sqrt(r2)
    pair_i = np.empty(16 * N + 16, dtype=np.int64)  # flat (e, i) of each pair, grown below
    pair_j = np.empty(16 * N + 16, dtype=np.int64)
    own_c = np.empty(16 * N + 16, dtype=np.int64)
    q = 0
    c = 0
    found = np.empty(N, dtype=np.int64)
    for e in range(E):
        grid = visible[e].sum() >= grid_min
        x0, y0, cell, nx, ny, start, items = build_grid(
            others[e, :, 0], others[e, :, 1], visible[e] & grid, 0.5 * (r + MARGIN_M)
        )
        ke, se = key[e], step[e]
        for i in range(N):
            if not active[e, i]:
                continue
            xi, yi = own[e, i, 0], own[e, i, 1]
            n = 0
            if grid:  # the cells within range, then the aircraft in index order
                xl, xh = cell_span(xi, r, x0, cell, nx)
                yl, yh = cell_span(yi, r, y0, cell, ny)
                for cx in range(xl, xh + 1):
                    for cy in range(yl, yh + 1):
                        b = cx * ny + cy
                        for s in range(start[b], start[b + 1]):
                            j = items[s]
                            if pair_sensed(
                                xi - others[e, j, 0],
                                yi - others[e, j, 1],
                                r2,
                                visible[e, j],
                                ke,
                                se,
                                p,
                                i,
                                j,
                            ):
                                found[n] = j
                                n += 1
                found[:n].sort()
            else:
                for j in range(N):
                    if pair_sensed(
                        xi - others[e, j, 0],
                        yi - others[e, j, 1],
                        r2,
                        visible[e, j],
                        ke,
                        se,
                        p,
                        i,
                        j,
                    ):
                        found[n] = j
                        n += 1
            pair_i, pair_j, own_c, q = append_pairs(pair_i, pair_j, own_c, q, e, N, i, c, found, n)
            c += 1
    return own_c[:q].copy(), pair_states(own, others, pair_i, pair_j, q, N), pair_j[:q].copy()


@njit(cache=True)
def append_pairs(pair_i, pair_j, own_c, q, e, N, i, c, found, n):  # pragma: no cover
    """Append aircraft ``i``'s pairs with ``found[:n]`` (episode ``e``; ``c`` among the
    active aircraft) at position ``q`` of the pair arrays (flat ``(e, i)``, flat
    ``(e, j)``, own index), growing them as needed; the arrays and the new length."""
    if q + n > pair_i.shape[0]:
        size = 2 * (q + n)
        pair_i = _grown(pair_i, size)
        pair_j = _grown(pair_j, size)
        own_c = _grown(own_c, size)
    for a in range(n):
        pair_i[q] = e * N + i
        pair_j[q] = e * N + found[a]
        own_c[q] = c
        q += 1
    return pair_i, pair_j, own_c, q


@njit(cache=True)
def _grown(a, size):  # pragma: no cover - compiled
    out = np.empty(size, dtype=a.dtype)
    out[: a.shape[0]] = a
    return out
