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

kernel_cache.configure()


@njit(cache=True)
def pair_kernel(pos0, pos1, vel1, act, sep_m, d_r, closing_gain):  # pragma: no cover - compiled
    E, N = act.shape
    min_s = np.full((E, N), np.inf)
    min_e = np.full((E, N), np.inf)
    n_col = np.zeros((E, N))
    pen = np.zeros((E, N))
    for e in range(E):
        for i in range(N):
            if not act[e, i]:
                continue
            for j in range(i + 1, N):
                if not act[e, j]:
                    continue
                r0x = pos0[e, j, 0] - pos0[e, i, 0]
                r0y = pos0[e, j, 1] - pos0[e, i, 1]
                r1x = pos1[e, j, 0] - pos1[e, i, 0]
                r1y = pos1[e, j, 1] - pos1[e, i, 1]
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
                    vx = vel1[e, j, 0] - vel1[e, i, 0]
                    vy = vel1[e, j, 1] - vel1[e, i, 1]
                    closing = -(r1x * vx + r1y * vy) > 0.0
                    p = (1.0 - d1 / d_r) * (1.0 + (closing_gain if closing else 0.0))
                    pen[e, i] += p
                    pen[e, j] += p
    return min_s, min_e, n_col, pen


@njit(cache=True)
def neighbor_kernel(  # pragma: no cover - compiled
    kin, others, heading, act, visible, K, radius, fill, scale, vec, entries, key, step, p
):
    E, N = act.shape
    feat = np.zeros((E, N, K, 5), dtype=np.float32)
    mask = np.zeros((E, N, K), dtype=np.bool_)
    index = np.zeros((E, N, K), dtype=np.int64)
    for e in range(E):
        best_d = np.empty(K)
        best_j = np.empty(K, dtype=np.int64)
        for i in range(N):
            if not act[e, i]:
                for f in range(vec.shape[2]):
                    vec[e, i, f] = 0.0
                continue
            for k in range(K):
                for f in range(5):
                    feat[e, i, k, f] = fill[f] * scale[f]
            n = 0
            for j in range(N):
                if j == i or not visible[e, j]:
                    continue
                dx = others[e, j, 0] - kin[e, i, 0]
                dy = others[e, j, 1] - kin[e, i, 1]
                d = math.sqrt(dx * dx + dy * dy)
                if d > radius:
                    continue
                if p > 0.0 and pair_uniform(key[e], step[e], i, j) < p:
                    continue
                # insertion into the sorted list of the K nearest (stable: ties keep index order)
                if n < K:
                    pos = n
                    n += 1
                elif d < best_d[K - 1]:
                    pos = K - 1
                else:
                    continue
                while pos > 0 and best_d[pos - 1] > d:
                    best_d[pos] = best_d[pos - 1]
                    best_j[pos] = best_j[pos - 1]
                    pos -= 1
                best_d[pos] = d
                best_j[pos] = j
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
    pair_kernel(p, p + 1.0, p, a, 150.0, 300.0, 1.0)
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
    )
