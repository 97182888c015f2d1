"""Compiled (numba) kernels for the hot per-step work of the simulator.

Pairwise loops over ``N x N`` aircraft of every episode are the simulator's hot path;
written as array expressions they cost dozens of temporaries of shape (E, N, N). These
kernels fuse them into one pass each. :mod:`layered_atm.separation` holds the plain
numpy definitions the kernels are tested against.

``pair_kernel`` - for aircraft active during the step, per aircraft ``i``:
    min_sampled[i] = min_j |p_j(t+1) - p_i(t+1)|
    min_exact[i]   = min_j min_{tau in [0,1]} |r0 + tau (r1 - r0)|   (straight segments)
    n_collide[i]   = #{j : exact in-step distance < separation}
    sep_penalty[i] = sum_{j : d_ij < d_r} (1 - d_ij / d_r) (1 + closing_gain [closing_ij > 0])

``neighbor_kernel`` - for active aircraft ``i`` (own kinematics ``kin``: position and
velocity), the ``K`` nearest aircraft ``j`` that are ``visible`` within the sensing radius
and not dropped this step (``pair_uniform(key, step, i, j) >= p``,
:mod:`layered_atm.perception`), from their sensed kinematics ``others`` (the true ones,
``visible = act`` and ``p = 0`` in the nominal world), nearest first, as ego-frame
features (relative x, y in m; relative velocity x, y in m/s; distance in m), each
multiplied by ``scale`` and stored as
float32; empty slots hold ``fill * scale``. It also writes the neighbour entries of the
observation vector ``vec (E, N, D)`` in place, at the six indices ``entries`` (x, y of
the nearest, x, y of the second nearest, nearest distance, closing rate, in the scaled
units; :data:`layered_atm.observations.OBS` names them), and zeroes the rows and
features of inactive aircraft.

**Neighbour search in O(N).** In episodes of at least ``grid_min``
(:data:`layered_atm.spatial_hash.GRID_MIN_AIRCRAFT`) aircraft the two pair kernels
visit only the aircraft of nearby cells of a uniform grid (:mod:`layered_atm.spatial_hash`)
and give the all-pairs results bit for bit:

* ``pair_kernel`` bins the positions at the step's end in cells of side at least
  ``R = max(d_r, separation + 2 m) + MARGIN_M``, ``m`` the largest distance an aircraft
  moved within the step, and visits rings of cells around each aircraft until they hold
  every aircraft closer than ``max(R, min_exact + 2 m + MARGIN_M)``. That is enough: the
  relative position moves by at most ``|dr| <= 2 m`` within the step, so a pair farther
  than ``d`` apart at the step's end is at least ``d - 2 m`` apart throughout it; a pair
  beyond ``R`` adds nothing to the penalty (``d_r``) or the collision count
  (separation), and a pair beyond ``min_exact + 2 m`` can lower neither minimum (the
  sampled minimum is at most ``min_exact + 2 m``). The minima are those over all other
  aircraft (inf when alone), as the all-pairs loop gives; each pair is computed in the
  order ``i < j`` and each aircraft's penalty summed in increasing partner index, as
  there.
* ``neighbor_kernel`` bins the sensed positions in cells of ``NEIGHBOR_CELL`` times the
  radius and visits rings of cells until they hold the ``K`` nearest for certain (or the
  whole radius); the list is kept sorted by ``(distance, index)``, so the order in which
  the cells are visited does not matter and ties keep index order.

``turn_envelope_kernel`` - per aircraft, the turn-envelope speed of the ``turn_speed``
reward term, fused into one pass; :func:`layered_atm.rewards.flyable_speed` is its
numpy definition (the math is in :mod:`layered_atm.rewards`).

The kernels run on one thread: numba's OpenMP pool spins between calls and, next to
torch on a 2-core machine, slowed policy inference 80x (117 ms vs 1.4 ms per step).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from layered_atm import kernel_cache
from layered_atm.random_streams import pair_uniform
from layered_atm.spatial_hash import (
    MARGIN_M,
    NEIGHBOR_CELL,
    build_grid,
    cell_of,
    ring_cell,
    ring_reach,
    ring_size,
)

kernel_cache.configure()


@njit(cache=True, inline="always")
def _pair_terms(r0x, r0y, r1x, r1y, vx, vy, d_r, closing_gain):  # pragma: no cover
    """Sampled distance ``d1``, exact in-step distance ``de`` (m) and separation-penalty
    term (0 beyond ``d_r``) of a pair from ``r_j - r_i`` at the step's start and end and
    ``v_j - v_i`` at its end. Scalars only: array arguments would cost a reference count
    per candidate pair."""
    d1 = math.sqrt(r1x * r1x + r1y * r1y)
    drx = r1x - r0x
    dry = r1y - r0y
    dd = drx * drx + dry * dry
    tau = 0.0
    if dd > 0.0:
        tau = -(r0x * drx + r0y * dry) / dd
        tau = min(max(tau, 0.0), 1.0)
    mx = r0x + tau * drx
    my = r0y + tau * dry
    de = min(math.sqrt(mx * mx + my * my), d1)
    p = 0.0
    if d1 < d_r:
        closing = -(r1x * vx + r1y * vy) > 0.0
        p = (1.0 - d1 / d_r) * (1.0 + (closing_gain if closing else 0.0))
    return d1, de, p


@njit(cache=True)
def _pairs_all(
    pos0, pos1, vel1, act, sep_m, d_r, closing_gain, e, min_s, min_e, n_col, pen
):  # pragma: no cover
    """:func:`pair_kernel` for episode ``e``, over all pairs."""
    N = act.shape[1]
    for i in range(N):
        if not act[e, i]:
            continue
        for j in range(i + 1, N):
            if not act[e, j]:
                continue
            d1, de, p = _pair_terms(
                pos0[e, j, 0] - pos0[e, i, 0], pos0[e, j, 1] - pos0[e, i, 1],
                pos1[e, j, 0] - pos1[e, i, 0], pos1[e, j, 1] - pos1[e, i, 1],
                vel1[e, j, 0] - vel1[e, i, 0], vel1[e, j, 1] - vel1[e, i, 1],
                d_r, closing_gain,
            )  # fmt: skip
            if d1 < min_s[e, i]:
                min_s[e, i] = d1
            if d1 < min_s[e, j]:
                min_s[e, j] = d1
            if de < min_e[e, i]:
                min_e[e, i] = de
            if de < min_e[e, j]:
                min_e[e, j] = de
            if de < sep_m:
                n_col[e, i] += 1.0
                n_col[e, j] += 1.0
            if d1 < d_r:
                pen[e, i] += p
                pen[e, j] += p


@njit(cache=True)
def _pairs_grid(
    pos0, pos1, vel1, act, sep_m, d_r, closing_gain, e, min_s, min_e, n_col, pen
):  # pragma: no cover
    """:func:`pair_kernel` for episode ``e``, with the spatial hash (module docstring)."""
    N = act.shape[1]
    move = 0.0  # the largest displacement within the step (m)
    for i in range(N):
        if act[e, i]:
            dx = pos1[e, i, 0] - pos0[e, i, 0]
            dy = pos1[e, i, 1] - pos0[e, i, 1]
            move = max(move, math.sqrt(dx * dx + dy * dy))
    reach = max(d_r, sep_m + 2.0 * move) + MARGIN_M
    x0, y0, cell, nx, ny, start, items = build_grid(pos1[e, :, 0], pos1[e, :, 1], act[e], reach)
    buf_j = np.empty(N, dtype=np.int64)
    buf_p = np.empty(N)
    for i in range(N):
        if not act[e, i]:
            continue
        hx = cell_of(pos1[e, i, 0], x0, cell, nx)
        hy = cell_of(pos1[e, i, 1], y0, cell, ny)
        best_s = np.inf
        best_e = np.inf
        count = 0.0
        nb = 0
        k = 0
        while True:
            for m in range(ring_size(k)):
                b = ring_cell(m, k, hx, hy, nx, ny)
                if b < 0:
                    continue
                for q in range(start[b], start[b + 1]):
                    j = items[q]
                    if j == i:
                        continue
                    lo, hi = min(i, j), max(i, j)
                    d1, de, p = _pair_terms(
                        pos0[e, hi, 0] - pos0[e, lo, 0], pos0[e, hi, 1] - pos0[e, lo, 1],
                        pos1[e, hi, 0] - pos1[e, lo, 0], pos1[e, hi, 1] - pos1[e, lo, 1],
                        vel1[e, hi, 0] - vel1[e, lo, 0], vel1[e, hi, 1] - vel1[e, lo, 1],
                        d_r, closing_gain,
                    )  # fmt: skip
                    best_s = min(best_s, d1)
                    best_e = min(best_e, de)
                    if de < sep_m:
                        count += 1.0
                    if d1 < d_r:
                        buf_j[nb] = j
                        buf_p[nb] = p
                        nb += 1
            need = max(reach, best_e + 2.0 * move + MARGIN_M)
            if ring_reach(pos1[e, i, 0], pos1[e, i, 1], k, hx, hy, x0, y0, cell, nx, ny) >= need:
                break
            k += 1
        # the penalty summed in increasing partner index, as the all-pairs loop sums it
        for a in range(1, nb):
            jj, pp, b = buf_j[a], buf_p[a], a
            while b > 0 and buf_j[b - 1] > jj:
                buf_j[b] = buf_j[b - 1]
                buf_p[b] = buf_p[b - 1]
                b -= 1
            buf_j[b] = jj
            buf_p[b] = pp
        total = 0.0
        for a in range(nb):
            total += buf_p[a]
        min_s[e, i] = best_s
        min_e[e, i] = best_e
        n_col[e, i] = count
        pen[e, i] = total


def pair_kernel(
    pos0: np.ndarray,
    pos1: np.ndarray,
    vel1: np.ndarray,
    act: np.ndarray,
    sep_m: float,
    d_r: float,
    closing_gain: float,
    grid_min: int,
) -> tuple[np.ndarray, ...]:
    """The pair record (module docstring); the spatial hash in episodes of at least
    ``grid_min`` active aircraft. A batch with no such episode runs a kernel without the
    grid code, so small runs never compile it."""
    if act.shape[1] < grid_min or act.sum(-1).max(initial=0) < grid_min:
        return _pair_kernel_all(pos0, pos1, vel1, act, sep_m, d_r, closing_gain)
    return _pair_kernel_mixed(pos0, pos1, vel1, act, sep_m, d_r, closing_gain, grid_min)


@njit(cache=True)
def _pair_kernel_all(pos0, pos1, vel1, act, sep_m, d_r, closing_gain):  # pragma: no cover
    E, N = act.shape
    min_s = np.full((E, N), np.inf)
    min_e = np.full((E, N), np.inf)
    n_col = np.zeros((E, N))
    pen = np.zeros((E, N))
    for e in range(E):
        _pairs_all(pos0, pos1, vel1, act, sep_m, d_r, closing_gain, e, min_s, min_e, n_col, pen)
    return min_s, min_e, n_col, pen


@njit(cache=True)
def _pair_kernel_mixed(
    pos0, pos1, vel1, act, sep_m, d_r, closing_gain, grid_min
):  # pragma: no cover - compiled
    E, N = act.shape
    min_s = np.full((E, N), np.inf)
    min_e = np.full((E, N), np.inf)
    n_col = np.zeros((E, N))
    pen = np.zeros((E, N))
    for e in range(E):
        if act[e].sum() < grid_min:
            _pairs_all(pos0, pos1, vel1, act, sep_m, d_r, closing_gain, e, min_s, min_e, n_col, pen)
        else:
            _pairs_grid(
                pos0, pos1, vel1, act, sep_m, d_r, closing_gain, e, min_s, min_e, n_col, pen
            )
    return min_s, min_e, n_col, pen


@njit(cache=True)
def _insert(best_d, best_j, n, K, d, j):  # pragma: no cover - compiled
    """Insert neighbour ``j`` at distance ``d`` into the list of the ``n`` nearest so far,
    kept sorted by ``(distance, index)`` and at most ``K`` long; the new length."""
    if n < K:
        pos = n
        n += 1
    elif d < best_d[K - 1] or (d == best_d[K - 1] and j < best_j[K - 1]):
        pos = K - 1
    else:
        return n
    while pos > 0 and (best_d[pos - 1] > d or (best_d[pos - 1] == d and best_j[pos - 1] > j)):
        best_d[pos] = best_d[pos - 1]
        best_j[pos] = best_j[pos - 1]
        pos -= 1
    best_d[pos] = d
    best_j[pos] = j
    return n


@njit(cache=True, inline="always")
def _candidate(dx, dy, visible_j, radius, key_e, step_e, p, i, j):  # pragma: no cover
    """The distance (m) of ``j``, at offset ``(dx, dy)`` (m) from ``i``, if ``i`` senses it
    this step, else -1. Scalars only: array arguments would cost a reference count per
    candidate."""
    if j == i or not visible_j:
        return -1.0
    d = math.sqrt(dx * dx + dy * dy)
    if d > radius:
        return -1.0
    if p > 0.0 and pair_uniform(key_e, step_e, i, j) < p:
        return -1.0
    return d


@njit(cache=True)
def _write_features(  # pragma: no cover - compiled
    kin, others, heading, e, i, n, best_d, best_j, feat, mask, index, vec, entries, scale
):
    """Write aircraft ``i``'s ``n`` nearest (``best_d``, ``best_j``) as ego-frame features
    and its observation-vector entries (module docstring)."""
    c = math.cos(heading[e, i])
    s = math.sin(heading[e, i])
    for k in range(n):
        j = best_j[k]
        rx = others[e, j, 0] - kin[e, i, 0]
        ry = others[e, j, 1] - kin[e, i, 1]
        vx = others[e, j, 2] - kin[e, i, 2]
        vy = others[e, j, 3] - kin[e, i, 3]
        feat[e, i, k, 0] = (rx * c + ry * s) * scale[0]
        feat[e, i, k, 1] = (ry * c - rx * s) * scale[1]
        feat[e, i, k, 2] = (vx * c + vy * s) * scale[2]
        feat[e, i, k, 3] = (vy * c - vx * s) * scale[3]
        feat[e, i, k, 4] = best_d[k] * scale[4]
        mask[e, i, k] = True
        index[e, i, k] = j
    # observation-vector entries: two nearest positions, distance, closing rate
    vec[e, i, entries[0]] = feat[e, i, 0, 0]
    vec[e, i, entries[1]] = feat[e, i, 0, 1]
    vec[e, i, entries[2]] = feat[e, i, 1, 0]
    vec[e, i, entries[3]] = feat[e, i, 1, 1]
    vec[e, i, entries[4]] = feat[e, i, 0, 4]
    r = max(feat[e, i, 0, 4], 1e-9)
    vec[e, i, entries[5]] = (
        -(feat[e, i, 0, 0] * feat[e, i, 0, 2] + feat[e, i, 0, 1] * feat[e, i, 0, 3]) / r
    )


def neighbor_kernel(
    kin: np.ndarray,
    others: np.ndarray,
    heading: np.ndarray,
    act: np.ndarray,
    visible: np.ndarray,
    K: int,
    radius: float,
    fill: np.ndarray,
    scale: np.ndarray,
    vec: np.ndarray,
    entries: np.ndarray,
    key: np.ndarray,
    step: np.ndarray,
    p: float,
    grid_min: int,
) -> tuple[np.ndarray, ...]:
    """The neighbour sets (module docstring); the spatial hash in episodes of at least
    ``grid_min`` visible aircraft. A batch with no such episode runs a kernel without the
    grid code, so small runs never compile it."""
    if visible.shape[1] < grid_min or visible.sum(-1).max(initial=0) < grid_min:
        return _neighbor_kernel_all(
            kin, others, heading, act, visible, K, radius, fill, scale, vec, entries, key, step, p
        )
    return _neighbor_kernel_mixed(
        kin,
        others,
        heading,
        act,
        visible,
        K,
        radius,
        fill,
        scale,
        vec,
        entries,
        key,
        step,
        p,
        grid_min,
    )


@njit(cache=True)
def _neighbor_kernel_all(  # pragma: no cover - compiled
    kin, others, heading, act, visible, K, radius, fill, scale, vec, entries, key, step, p
):
    E, N = act.shape
    feat = np.zeros((E, N, K, 5), dtype=np.float32)
    mask = np.zeros((E, N, K), dtype=np.bool_)
    index = np.zeros((E, N, K), dtype=np.int64)
    best_d = np.empty(K)
    best_j = np.empty(K, dtype=np.int64)
    for e in range(E):
        for i in range(N):
            if not act[e, i]:
                for f in range(vec.shape[2]):
                    vec[e, i, f] = 0.0
                continue
            for k in range(K):
                for f in range(5):
                    feat[e, i, k, f] = fill[f] * scale[f]
            xi, yi, ke, se = kin[e, i, 0], kin[e, i, 1], key[e], step[e]
            n = 0
            for j in range(N):
                d = _candidate(
                    others[e, j, 0] - xi,
                    others[e, j, 1] - yi,
                    visible[e, j],
                    radius,
                    ke,
                    se,
                    p,
                    i,
                    j,
                )
                if d >= 0.0:
                    n = _insert(best_d, best_j, n, K, d, j)
            _write_features(
                kin,
                others,
                heading,
                e,
                i,
                n,
                best_d,
                best_j,
                feat,
                mask,
                index,
                vec,
                entries,
                scale,
            )
    return feat, mask, index


@njit(cache=True)
def _neighbor_kernel_mixed(  # pragma: no cover - compiled
    kin, others, heading, act, visible, K, radius, fill, scale, vec, entries, key, step, p, grid_min
):
    E, N = act.shape
    feat = np.zeros((E, N, K, 5), dtype=np.float32)
    mask = np.zeros((E, N, K), dtype=np.bool_)
    index = np.zeros((E, N, K), dtype=np.int64)
    best_d = np.empty(K)
    best_j = np.empty(K, dtype=np.int64)
    for e in range(E):
        grid = visible[e].sum() >= grid_min
        x0, y0, cell, nx, ny, start, items = build_grid(
            others[e, :, 0], others[e, :, 1], visible[e] & grid, NEIGHBOR_CELL * radius
        )
        for i in range(N):
            if not act[e, i]:
                for f in range(vec.shape[2]):
                    vec[e, i, f] = 0.0
                continue
            for k in range(K):
                for f in range(5):
                    feat[e, i, k, f] = fill[f] * scale[f]
            xi, yi, ke, se = kin[e, i, 0], kin[e, i, 1], key[e], step[e]
            n = 0
            if grid:  # rings of cells around the aircraft until the K nearest are certain
                hx = cell_of(kin[e, i, 0], x0, cell, nx)
                hy = cell_of(kin[e, i, 1], y0, cell, ny)
                g = 0
                while True:
                    for m in range(ring_size(g)):
                        b = ring_cell(m, g, hx, hy, nx, ny)
                        if b < 0:
                            continue
                        for q in range(start[b], start[b + 1]):
                            j = items[q]
                            d = _candidate(
                                others[e, j, 0] - xi,
                                others[e, j, 1] - yi,
                                visible[e, j],
                                radius,
                                ke,
                                se,
                                p,
                                i,
                                j,
                            )
                            if d >= 0.0:
                                n = _insert(best_d, best_j, n, K, d, j)
                    reach = ring_reach(kin[e, i, 0], kin[e, i, 1], g, hx, hy, x0, y0, cell, nx, ny)
                    if reach >= radius + MARGIN_M:
                        break
                    if n == K and reach >= best_d[K - 1] + MARGIN_M:
                        break
                    g += 1
            else:
                for j in range(N):
                    d = _candidate(
                        others[e, j, 0] - xi,
                        others[e, j, 1] - yi,
                        visible[e, j],
                        radius,
                        ke,
                        se,
                        p,
                        i,
                        j,
                    )
                    if d >= 0.0:
                        n = _insert(best_d, best_j, n, K, d, j)
            _write_features(
                kin,
                others,
                heading,
                e,
                i,
                n,
                best_d,
                best_j,
                feat,
                mask,
                index,
                vec,
                entries,
                scale,
            )
    return feat, mask, index


@njit(cache=True)
def turn_envelope_kernel(
    pos,
    cos_h,
    sin_h,
    phase,
    entry,
    axis,
    length,
    goal,
    goal_heading,
    d_exit,
    omega_max,
    brake,
    v_min,
):  # pragma: no cover - compiled
    E, N = phase.shape
    out = np.empty((E, N))
    for e in range(E):
        for i in range(N):
            ax = axis[e, i, 0]
            ay = axis[e, i, 1]
            if phase[e, i] == 1:  # before the entry gate: onto the axis at the gate
                qx, qy, hx, hy = entry[e, i, 0], entry[e, i, 1], ax, ay
            else:
                qx, qy = goal[e, i, 0], goal[e, i, 1]
                hx, hy = goal_heading[e, i, 0], goal_heading[e, i, 1]
            straight = 0.0
            if phase[e, i] == 2:  # inside: the turn starts at the exit, on the axis
                p0x = entry[e, i, 0] + length[e, i] * ax
                p0y = entry[e, i, 1] + length[e, i] * ay
                h0x, h0y = ax, ay
                straight = d_exit[e, i]
            else:
                p0x, p0y = pos[e, i, 0], pos[e, i, 1]
                h0x, h0y = cos_h[e, i], sin_h[e, i]
            chord = math.hypot(qx - p0x, qy - p0y)
            cos_phi = min(max(h0x * hx + h0y * hy, -1.0), 1.0)
            half_sin = math.sqrt(0.5 * (1.0 - cos_phi))
            radius = chord / max(2.0 * half_sin, 1e-9)
            v = math.sqrt((omega_max * radius) ** 2 + 2.0 * brake * straight)
            out[e, i] = max(v, v_min)
    return out


def warm_up() -> None:
    """Compile (or load from cache) the kernels on tiny inputs."""
    p = np.zeros((1, 2, 2))
    a = np.ones((1, 2), dtype=np.bool_)
    pair_kernel(p, p + 1.0, p, a, 150.0, 300.0, 1.0, 0)
    pair_kernel(p, p + 1.0, p, a, 150.0, 300.0, 1.0, 3)
    z = np.zeros((1, 2))
    turn_envelope_kernel(
        p, z, z, np.ones((1, 2), dtype=np.int8), p, p, z, p, p, z, 0.075, 1.0, 30.0
    )
    vec = np.zeros((1, 2, 20), dtype=np.float32)
    kin = np.zeros((1, 2, 4))
    neighbor_kernel(
        kin,
        kin,
        np.zeros((1, 2)),
        a,
        a,
        2,
        1000.0,
        np.zeros(5),
        np.ones(5),
        vec,
        np.arange(6, dtype=np.int64),
        np.zeros(1, dtype=np.uint64),
        np.zeros(1, dtype=np.int64),
        0.0,
        0,
    )
