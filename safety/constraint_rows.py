"""Constraint rows of each aircraft's safety QP, built from the barrier terms.

Terms. Aircraft i has one term t per neighbour j in range (:mod:`safety.barriers`) and, with
corridor walls, one per wall (:func:`safety.barriers.corridor_wall_barriers`), each
evaluated at the linearisation point u_bar (the box-clipped nominal, then the previous
SQP iterate), u = (omega rad/s, a m/s^2)::

    h_t       barrier value at the current state (dimensionless; not part of the row)
    c0_t      c_t(X, 0, 0), the discrete condition with no command of either aircraft
    Delta_t   Delta_t(u_bar) = c_t(X, u_bar, 0) - c0_t, the effect of the own command
    g_t       d c_t / d u_i at u_bar, per (rad/s) and per (m/s^2)

together with the share r_t in (0, 1] of c0_t that aircraft i takes on (the reciprocal
share, ``CBFConfig.responsibility`` = 1/2, for a neighbour; 1 for a wall) and its level
l_t: 0 for separation, 1 for the airspace (a wall), the lower priority
(:mod:`safety.qp`, "Priority").

Condition and row. Aircraft i enforces, for every term t,

    c_t(u) = Delta_t(u) + r_t c0_t >= 0,

linearised at u_bar, Delta_t(u) ~ Delta_t + g_t . (u - u_bar):

    g_t . u  >=  lb_t,        lb_t = g_t . u_bar - Delta_t - r_t c0_t.

At u = u_bar the row is the exact condition: its violation there is
v_t = lb_t - g_t . u_bar = -c_t(u_bar).

Redundant rows. A row that no command of the input box lo <= u <= hi
(:func:`safety.cbf_filter.input_box`) can violate,

    min_{lo <= u <= hi} g_t . u = sum_k min(g_tk lo_k, g_tk hi_k)  >=  lb_t,

is dropped; n_i counts the rows that remain.

Selection. Of the separation rows that remain, the min(n_i, max_rows) most violated at
u_bar (largest v_t first, ties in term order) are the first rows of aircraft i's QP, then
come all its airspace rows that remain (in term order; a wall model gives a few per
aircraft): row k has G_ik = g_t, lb_ik = lb_t and level l_ik = l_t (:mod:`safety.qp`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from layered_atm import kernel_cache

kernel_cache.configure()


@njit(cache=True)
def build_rows(
    work: np.ndarray,
    ptr: np.ndarray,
    terms: np.ndarray,
    share: np.ndarray,
    level: np.ndarray,
    u_bar: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    max_rows: int,
) -> tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray
]:  # pragma: no cover - compiled
    """The QP rows (module docstring) of the aircraft ``work (W,)``.

    ``terms (P, 5)`` (h, c0, Delta, g_omega, g_a; :data:`safety.barriers.PAIR_OUT`),
    ``share (P,)`` (r_t) and ``level (P,)`` (l_t, 0 or 1) are grouped by aircraft:
    aircraft ``b`` owns the terms ``ptr[b]:ptr[b+1]``; ``u_bar, lo, hi (B, 2)`` [rad/s,
    m/s^2] are indexed by aircraft; ``max_rows`` >= 1. Returns ``G (W, K, 2)`` [per rad/s,
    per m/s^2], ``lb (W, K)`` (dimensionless), ``row_level (W, K)``, ``mask (W, K)`` (True
    for the rows kept; padding rows are zero) and ``n_rows (W,)`` (the separation rows that
    remain, n_w), with K = max_w (rows kept of aircraft w).
    """
    W = work.size
    n_air = 0
    for w in range(W):
        b = work[w]
        c = 0
        for t in range(ptr[b], ptr[b + 1]):
            c += level[t] != 0
        n_air = max(n_air, c)
    G = np.zeros((W, max_rows + n_air, 2))
    lb = np.zeros((W, max_rows + n_air))
    row_level = np.zeros((W, max_rows + n_air), dtype=np.int64)
    mask = np.zeros((W, max_rows + n_air), dtype=np.bool_)
    n_rows = np.zeros(W, dtype=np.int64)
    viol = np.empty(max_rows)
    K = 0
    for w in range(W):
        b = work[w]
        ub0, ub1 = u_bar[b, 0], u_bar[b, 1]
        lo0, lo1, hi0, hi1 = lo[b, 0], lo[b, 1], hi[b, 0], hi[b, 1]
        nk = 0
        for t in range(ptr[b], ptr[b + 1]):
            if level[t] != 0:
                continue
            g0, g1 = terms[t, 3], terms[t, 4]
            lbt = (g0 * ub0 + g1 * ub1) - terms[t, 2] - share[t] * terms[t, 1]
            if not min(g0 * lo0, g0 * hi0) + min(g1 * lo1, g1 * hi1) < lbt:
                continue  # redundant
            n_rows[w] += 1
            vt = lbt - (g0 * ub0 + g1 * ub1)
            # insertion into the rows kept so far, most violated first (ties: term order)
            if nk < max_rows:
                pos = nk
                nk += 1
            elif vt > viol[max_rows - 1]:
                pos = max_rows - 1
            else:
                continue
            while pos > 0 and viol[pos - 1] < vt:
                G[w, pos, 0], G[w, pos, 1] = G[w, pos - 1, 0], G[w, pos - 1, 1]
                lb[w, pos], viol[pos] = lb[w, pos - 1], viol[pos - 1]
                pos -= 1
            G[w, pos, 0], G[w, pos, 1], lb[w, pos], viol[pos] = g0, g1, lbt, vt
        for t in range(ptr[b], ptr[b + 1]):
            if level[t] == 0:
                continue
            g0, g1 = terms[t, 3], terms[t, 4]
            lbt = (g0 * ub0 + g1 * ub1) - terms[t, 2] - share[t] * terms[t, 1]
            if not min(g0 * lo0, g0 * hi0) + min(g1 * lo1, g1 * hi1) < lbt:
                continue  # redundant
            G[w, nk, 0], G[w, nk, 1], lb[w, nk], row_level[w, nk] = g0, g1, lbt, 1
            nk += 1
        mask[w, :nk] = True
        K = max(K, nk)
    return G[:, :K].copy(), lb[:, :K].copy(), row_level[:, :K].copy(), mask[:, :K].copy(), n_rows
