"""Exact cull of the redundant ``closest_approach`` and ``turn_aware`` pairs, before the
barrier terms.

The filter drops every row that no command of the input box can violate
(:mod:`safety.constraint_rows`, "Redundant rows"). In corridor traffic nearly all pairs
within the sensing range are such rows: streams in trail close slowly, so only the
nearest neighbours ever bind (at 10,000 city aircraft about 1 pair in 100). This module
finds the pairs within range as :func:`layered_atm.perception.sensed_pairs` does (same
test, same order) and, in the same compiled loop, evaluates each pair's row of the
``closest_approach`` barrier (:mod:`safety.barriers`) at the linearisation point u_bar;
it returns only the pairs whose row may remain, so the casadi terms
(:meth:`safety.barriers.BarrierModel.evaluate_pairs`) are computed for those alone.

Row of a pair (transcribed from :mod:`safety.barriers`; r = p_i - p_j, w = V_i - V_j,
V = v (cos theta, sin theta), dt, horizon T, barrier separation s, gain gamma, tie-break
delta, eps = :data:`~safety.barriers.EPS_W2`)::

    H(r, w)  = |r + t w|^2 / s^2 - 1,   t = clip(-r.w / (|w|^2 + eps), 0, T)
    h        = H(r, w)
    H_1(u)   = H(r + dt w, V_i'(u) - V_j),   V_i'(u) = (v_i + dt a)(cos, sin)(theta_i + dt omega)
    c0       = H_1(0) - (1 - gamma) h,        Delta = [H_1(u_bar) - (1 - gamma) h] - c0
    g        = d H_1 / d u at u_bar, with r shifted to r + delta R(w_hat) (tie-break geometry;
               w_hat = w / sqrt(|w|^2 + 1e-6), R(w) = (w_y, -w_x)):
               dH_1/du_k = 2 m_1 . (t_1 dw_k + w_1 dt_1/du_k) / s^2,
               dw_omega = dt v_i' (-sin, cos)(theta_i'), dw_a = dt (cos, sin)(theta_i'),
               dt_1/du_k = -(r_1 + 2 t_1 w_1) . dw_k / (|w_1|^2 + eps) inside (0, T), else 0
    lb       = g . u_bar - Delta - share c0
    redundant:  sum_k min(g_k lo_k, g_k hi_k) >= lb

A pair is culled only where that holds with a margin of ``CULL_TOL`` times the size of
the terms (floating-point rounding of this transcription against casadi's C is many
orders smaller), and never where t_1 lies within ``CULL_TOL`` (relative) of a kink of the
clip, where the two one-sided gradients differ. Every pair that is kept gets its terms
from casadi as before, so the filter's rows, and so its commands, are those of the
uncut pair list, bit for bit (``tests/safety/test_pair_cull.py`` compares whole episodes).
``h_min`` (the least barrier value per aircraft, a diagnostic) is computed here over all
pairs, to rounding.

``turn_aware`` (:class:`CulledPairs` given the routes). Each pair is judged by the
transcription of :mod:`safety.turn_row` (h, c_0, Delta and the gradient; its kinks keep
the row), with the same test and the same ``CULL_TOL``. Where neither aircraft can turn
within T at any geometry of the row (:func:`safety.turn_row.no_turn_in_row`: in
straight flight, on a route that goes on straight, or too far from its next turn; each
aircraft's flag once per call as a neighbour, once per scan as the own aircraft) the
turn paths are straight over [0, T], and the row's straight form
(:func:`safety.turn_row.straight_terms`: the miss over [0, T], at T and over [0, T_s'],
close to the cost of the ``closest_approach`` row) gives its terms. Every other pair takes
the dual-number transcription (:func:`safety.turn_row.row_terms`): each aircraft's turn
paths at X and F(X, 0) as a neighbour are computed once per call
(:func:`neighbour_table`), its own at X, F(X, 0) and F(X, u_bar) once per scan, so that
such a pair costs the four leg-window evaluations and the two tie-break paths.

An episode with at least :data:`PARALLEL_MIN_AIRCRAFT` selected aircraft (city scale) is
scanned on all cores (:func:`_scan_parallel`); each aircraft's scan depends on nothing
but the inputs, so the pairs are those of the one-core loop, in the same order.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from layered_atm import kernel_cache, spatial_hash
from layered_atm.perception import SensedWorld, append_pairs, pair_sensed, pair_states
from layered_atm.spatial_hash import MARGIN_M, build_grid, cell_span
from safety.barriers import EPS_W2
from safety.turn_row import (
    FASTMATH,
    TIE_EPS,
    neighbour_paths,
    no_turn_in_row,
    own_paths,
    route_tuple,
    row_terms,
    straight_terms,
)

kernel_cache.configure()

CULL_TOL = 1e-8
"""Relative margin by which a row must be redundant to be culled (module docstring)."""
PARALLEL_MIN_AIRCRAFT = 500
"""Selected aircraft of one episode from which the scan runs on all cores
(:func:`_scan_parallel`); below it one core (the trial pool already uses the others)."""
PARALLEL_KEEP = 32
"""Kept pairs per aircraft that the parallel scan buffers; an aircraft with more is
scanned again on one core."""
PARALLEL_CHUNKS = 64
"""Chunks of consecutive aircraft the parallel scan hands to the cores (more chunks than
cores, so that dense and sparse parts of the traffic even out)."""


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _miss2(rx, ry, wx, wy, inv, T):  # pragma: no cover - compiled
    """The squared miss distance |r + t w|^2 (m^2), ``inv`` = 1 / (|w|^2 + eps), and the
    unclipped t."""
    tau = -(rx * wx + ry * wy) * inv
    t = min(max(tau, 0.0), T)
    mx = rx + t * wx
    my = ry + t * wy
    return mx * mx + my * my, tau


@njit(cache=True, inline="always", fastmath=FASTMATH)
def row_redundancy(
    h, h0, hu, c0, delta, g0, g1, ub0, ub1, lo0, lo1, hi0, hi1, share, s2
):  # pragma: no cover - compiled  # fmt: skip
    """(min over the box of g . u - lb, tolerance) of a row with terms h, h_0 = H_1(0),
    h_u = H_1(u_bar), c_0, Delta and gradient g (all times s^2; module docstring), at
    u_bar in the box [lo, hi] with the pair's share: the row is redundant where the
    first exceeds the second."""
    lb = g0 * ub0 + g1 * ub1 - delta - share * c0
    low = min(g0 * lo0, g0 * hi0) + min(g1 * lo1, g1 * hi1)
    size = (
        s2
        + abs(h)
        + abs(h0)
        + abs(hu)
        + abs(g0) * (abs(lo0) + abs(hi0) + abs(ub0))
        + abs(g1) * (abs(lo1) + abs(hi1) + abs(ub1))
    )
    return low - lb, CULL_TOL * size


@njit(cache=True, fastmath=FASTMATH)
def row_margin(
    rx, ry, wx, wy, w1x, w1y, dox, doy, dax, day, ub0, ub1, lo0, lo1, hi0, hi1, share,
    s2, T, dt, keep, tie,
):  # pragma: no cover - compiled  # fmt: skip
    """(min over the box of g . u - lb, tolerance, |m|^2) of the row toward a neighbour
    at relative position ``r`` (m) and velocity ``w`` (m/s), with ``w_1 = V_i'(u_bar) -
    V_j``, ``dw_omega = (dox, doy)``, ``dw_a = (dax, day)``, box and u_bar, the pair's
    share, s^2, T, dt, 1 - gamma and the tie-break shift (module docstring); the margin
    and the tolerance in units of 1 / s^2 (both times s^2: h = |m|^2 / s^2 - 1). The
    tolerance is infinite where t_1 lies at a kink (the row is then kept). Scalars only:
    array arguments would cost a reference count per candidate pair."""
    inv_w = 1.0 / (wx * wx + wy * wy + EPS_W2)
    inv_d = 1.0 / (w1x * w1x + w1y * w1y + EPS_W2)
    m2, _ = _miss2(rx, ry, wx, wy, inv_w, T)
    h = m2 - s2  # all of h, c0, Delta, g, lb below are times s^2
    r1x = rx + dt * wx
    r1y = ry + dt * wy
    h0 = _miss2(r1x, r1y, wx, wy, inv_w, T)[0] - s2
    hu = _miss2(r1x, r1y, w1x, w1y, inv_d, T)[0] - s2
    c0 = h0 - keep * h
    delta = (hu - keep * h) - c0
    # the gradient at the tie-break geometry
    inv_n = 1.0 / math.sqrt(wx * wx + wy * wy + TIE_EPS)
    tx = r1x + tie * (wy * inv_n)
    ty = r1y + tie * (-wx * inv_n)
    tau = -(tx * w1x + ty * w1y) * inv_d
    t1 = min(max(tau, 0.0), T)
    mx = tx + t1 * w1x
    my = ty + t1 * w1y
    # dm_1/du_k = t_1 dw_k + w_1 dt_1/du_k, the second term only inside (0, T)
    mw = (mx * w1x + my * w1y) * inv_d if 0.0 < tau < T else 0.0
    ax = tx + 2.0 * t1 * w1x
    ay = ty + 2.0 * t1 * w1y
    g0 = 2.0 * (t1 * (mx * dox + my * doy) - mw * (ax * dox + ay * doy))
    g1 = 2.0 * (t1 * (mx * dax + my * day) - mw * (ax * dax + ay * day))
    margin, tol = row_redundancy(
        h, h0, hu, c0, delta, g0, g1, ub0, ub1, lo0, lo1, hi0, hi1, share, s2
    )  # fmt: skip
    if abs(tau) <= CULL_TOL * (1.0 + T) or abs(tau - T) <= CULL_TOL * (1.0 + T):
        tol = np.inf
    return margin, tol, m2


@njit(cache=True, inline="always")
def _path(npath, k, a):  # pragma: no cover - compiled
    """Neighbour ``k``'s turn path ``a`` (0: at X, 1: at F(X, 0)) as duals."""
    q = npath[k, a]
    return (
        (q[0], 0.0, 0.0),
        (q[1], 0.0, 0.0),
        (q[2], 0.0, 0.0),
        (q[3], 0.0, 0.0),
        (q[4], 0.0, 0.0),
    )


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _terms_margin(terms, ub0, ub1, lo0, lo1, hi0, hi1, share, s2, keep):  # pragma: no cover
    """(margin, tolerance, |m|^2) of :func:`row_margin` from the ``turn_aware`` terms
    (h, h_0, h_u, g_omega, g_a, kink) of :mod:`safety.turn_row`; the tolerance is infinite
    at a kink."""
    h, h0, hu, g0, g1, kink = terms
    margin, tol = row_redundancy(
        h, h0, hu, h0 - keep * h, hu - h0, g0, g1, ub0, ub1, lo0, lo1, hi0, hi1, share, s2
    )  # fmt: skip
    if kink:
        tol = np.inf
    return margin, tol, h + s2


@njit(cache=True, fastmath=FASTMATH)
def _turn_margin(
    xi4, ci, si, cth, sth, paths_i, ri, xj, k, routed, ub0, ub1, lo0, lo1, hi0, hi1, share,
    s2, T, dt, keep, tie,
):  # pragma: no cover - compiled  # fmt: skip
    """(margin, tolerance, |m|^2) of :func:`row_margin` for the ``turn_aware`` row toward
    neighbour ``k`` (flat index) at sensed state ``xj``, from the transcription of
    :mod:`safety.turn_row` (own paths ``paths_i``, the neighbour's from ``routed``)."""
    routes, headings, npath, nkink, _ = routed
    xj4 = (xj[0], xj[1], xj[2], xj[3])
    nb = (_path(npath, k, 0), _path(npath, k, 1), nkink[k])
    terms = row_terms(
        xi4, (ci, si, cth, sth), paths_i, xj4, (headings[k, 0], headings[k, 1]), nb, ub0, ub1,
        ri, route_tuple(routes[k], 0), s2, T, dt, tie,
    )  # fmt: skip
    return _terms_margin(terms, ub0, ub1, lo0, lo1, hi0, hi1, share, s2, keep)


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _straight_margin(
    xi4, ci, si, cth, sth, xj0, xj1, xj2, xj3, cj, sj, ub0, ub1, lo0, lo1, hi0, hi1, share,
    s2, T, dt, keep, tie,
):  # pragma: no cover - compiled  # fmt: skip
    """:func:`_turn_margin` of a pair in which neither aircraft can turn within T, from
    :func:`safety.turn_row.straight_terms` (scalars: no array view per pair)."""
    terms = straight_terms(
        xi4, (ci, si, cth, sth), (xj0, xj1, xj2, xj3), (cj, sj), ub1, s2, T, dt, tie
    )  # fmt: skip
    return _terms_margin(terms, ub0, ub1, lo0, lo1, hi0, hi1, share, s2, keep)


@njit(cache=True)
def neighbour_table(others, routes, T, dt, tie):  # pragma: no cover - compiled
    """``routed`` of :func:`_scan`, ``(routes, headings (E N, 2), paths (E N, 2, 5), kinks
    (E N,), straight (E N,))``: what the ``turn_aware`` rows need of every aircraft as a
    neighbour, its route, cos and sin of its heading, its turn paths at X and F(X, 0)
    (:func:`safety.turn_row.neighbour_paths`), whether they have a kink, and whether it
    cannot turn within T at X, F(X, 0) or the tie-break geometry
    (:func:`safety.turn_row.no_turn_in_row`)."""
    E, N = others.shape[0], others.shape[1]
    headings = np.empty((E * N, 2))
    paths = np.empty((E * N, 2, 5))
    kinks = np.zeros(E * N, dtype=np.bool_)
    straight = np.zeros(E * N, dtype=np.bool_)
    for e in range(E):
        for j in range(N):
            k = e * N + j
            x = (others[e, j, 0], others[e, j, 1], others[e, j, 2], others[e, j, 3])
            if not (
                math.isfinite(x[0]) and math.isfinite(x[1]) and math.isfinite(x[2])
                and math.isfinite(x[3])
            ):  # fmt: skip
                headings[k] = 0.0
                paths[k] = 0.0
                continue
            c, s = math.cos(x[2]), math.sin(x[2])
            headings[k, 0], headings[k, 1] = c, s
            r = route_tuple(routes[k], 0)
            P, P0, kink = neighbour_paths(x, c, s, r, T, dt)
            for a in range(5):
                paths[k, 0, a] = P[a][0]
                paths[k, 1, a] = P0[a][0]
            kinks[k] = kink
            straight[k] = no_turn_in_row(x, c, s, x[3], r, T, dt, tie)
    return routes, headings, paths, kinks, straight


@njit(cache=True)
def _scan(
    e, i, c, own, others, vel, visible, r2, key_e, step_e, p, grid, x0, y0, cell, nx, ny,
    start, items, u_bar, lo, hi, share, flagged, prm, routed, keep_all, found,
):  # pragma: no cover - compiled  # fmt: skip
    """Aircraft ``i`` of episode ``e`` (``c`` among the active aircraft): its pairs whose
    rows may remain, in neighbour order in ``found (N,)``, as ``(count, h_min,
    n_sensed)``; ``routed`` (:func:`neighbour_table`) for ``turn_aware``, None for
    ``closest_approach``."""
    N = others.shape[1]
    s2, T, dt, keep, tie = prm[0] * prm[0], prm[1], prm[2], 1.0 - prm[3], prm[5]
    r = math.sqrt(r2)
    xi, yi = own[e, i, 0], own[e, i, 1]
    vix = own[e, i, 3] * math.cos(own[e, i, 2])
    viy = own[e, i, 3] * math.sin(own[e, i, 2])
    ub0, ub1 = u_bar[c, 0], u_bar[c, 1]
    lo0, lo1, hi0, hi1 = lo[c, 0], lo[c, 1], hi[c, 0], hi[c, 1]
    th = own[e, i, 2] + dt * ub0
    sp = own[e, i, 3] + dt * ub1
    cth, sth = math.cos(th), math.sin(th)
    vx1, vy1 = sp * cth, sp * sth
    dox, doy, dax, day = -dt * sp * sth, dt * sp * cth, dt * cth, dt * sth
    if routed is not None:
        xi4 = (xi, yi, own[e, i, 2], own[e, i, 3])
        ci, si = math.cos(own[e, i, 2]), math.sin(own[e, i, 2])
        ri = route_tuple(routed[0][e * N + i], 0)
        paths_i = own_paths(xi4, ci, si, cth, sth, ub1, ri, T, dt)
        straight_i = no_turn_in_row(xi4, ci, si, max(xi4[3], sp), ri, T, dt, tie)
    m2_min = np.inf
    n = 0
    n_sensed = 0
    xl = xh = yl = yh = 0
    jobs = 1
    if grid:
        xl, xh = cell_span(xi, r, x0, cell, nx)
        yl, yh = cell_span(yi, r, y0, cell, ny)
        jobs = max(xh - xl + 1, 0) * max(yh - yl + 1, 0)
    for job in range(jobs):
        if grid:
            b = (xl + job // (yh - yl + 1)) * ny + yl + job % (yh - yl + 1)
            first, last = start[b], start[b + 1]
        else:
            first, last = 0, N
        for t in range(first, last):
            j = items[t] if grid else t
            dx = xi - others[e, j, 0]
            dy = yi - others[e, j, 1]
            if not pair_sensed(dx, dy, r2, visible[e, j], key_e, step_e, p, i, j):
                continue
            n_sensed += 1
            if keep_all:  # every pair: no row to judge (and no h_min)
                found[n] = j
                n += 1
                continue
            vjx, vjy = vel[e, j, 0], vel[e, j, 1]
            sh = 1.0 if flagged[e * N + j] else share
            if routed is not None:
                k = e * N + j
                if straight_i and routed[4][k]:
                    margin, tol, m2 = _straight_margin(
                        xi4, ci, si, cth, sth, others[e, j, 0], others[e, j, 1],
                        others[e, j, 2], others[e, j, 3], routed[1][k, 0], routed[1][k, 1],
                        ub0, ub1, lo0, lo1, hi0, hi1, sh, s2, T, dt, keep, tie,
                    )  # fmt: skip
                else:
                    margin, tol, m2 = _turn_margin(
                        xi4, ci, si, cth, sth, paths_i, ri, others[e, j], k, routed, ub0, ub1,
                        lo0, lo1, hi0, hi1, sh, s2, T, dt, keep, tie,
                    )  # fmt: skip
            else:
                margin, tol, m2 = row_margin(
                    dx, dy, vix - vjx, viy - vjy, vx1 - vjx, vy1 - vjy, dox, doy, dax, day,
                    ub0, ub1, lo0, lo1, hi0, hi1, sh, s2, T, dt, keep, tie,
                )  # fmt: skip
            m2_min = min(m2_min, m2)
            if not margin > tol:
                found[n] = j
                n += 1
    found[:n].sort()
    return n, m2_min / s2 - 1.0, n_sensed


@njit(cache=True, parallel=True)
def _scan_parallel(
    e, rows_i, rows_c, own, others, vel, visible, r2, key_e, step_e, p, grid, x0, y0, cell,
    nx, ny, start, items, u_bar, lo, hi, share, flagged, prm, routed, keep_all,
):  # pragma: no cover - compiled  # fmt: skip
    """:func:`_scan` of the aircraft ``rows_i`` (``rows_c`` among the active ones) of
    episode ``e``, in :data:`PARALLEL_CHUNKS` chunks spread over the cores: per aircraft
    ``(count, h_min, n_sensed)`` and its first :data:`PARALLEL_KEEP` kept neighbours
    (each aircraft's scan is independent of the others', so the results are those of the
    one-core loop)."""
    M = rows_i.size
    count = np.empty(M, dtype=np.int64)
    h_min = np.empty(M)
    n_sensed = np.empty(M, dtype=np.int64)
    kept = np.empty((M, PARALLEL_KEEP), dtype=np.int64)
    for k in prange(PARALLEL_CHUNKS):
        found = np.empty(others.shape[1], dtype=np.int64)
        for m in range(k * M // PARALLEL_CHUNKS, (k + 1) * M // PARALLEL_CHUNKS):
            n, h_min[m], n_sensed[m] = _scan(
                e, rows_i[m], rows_c[m], own, others, vel, visible, r2, key_e, step_e, p,
                grid, x0, y0, cell, nx, ny, start, items, u_bar, lo, hi, share, flagged, prm,
                routed, keep_all, found,
            )  # fmt: skip
            count[m] = n
            for a in range(min(n, PARALLEL_KEEP)):
                kept[m, a] = found[a]
    return count, h_min, n_sensed, kept


@njit(cache=True)
def _velocities(others):  # pragma: no cover - compiled
    E, N = others.shape[0], others.shape[1]
    vel = np.empty((E, N, 2))
    for e in range(E):
        for j in range(N):
            vel[e, j, 0] = others[e, j, 3] * math.cos(others[e, j, 2])
            vel[e, j, 1] = others[e, j, 3] * math.sin(others[e, j, 2])
    return vel


@njit(cache=True)
def culled_pairs(
    own, others, active, visible, select, r2, key, step, p, grid_min, u_bar, lo, hi,
    share, flagged, prm, routed, keep_all,
):  # pragma: no cover - compiled  # fmt: skip
    """The pairs of :func:`layered_atm.perception.sensed_pairs` whose own aircraft is
    selected (``select (B,)`` over the active aircraft in flat order) and whose row may
    remain at ``u_bar, lo, hi (B, 2)`` (all of them with ``keep_all``, which judges no
    row): ``(own_idx, z, nb, h_min, n_sensed)``, ``h_min (B,)`` over every pair of the
    selected aircraft (inf without any, and with ``keep_all``), ``n_sensed`` the number
    of those pairs. ``share``: the
    responsibility toward a neighbour, 1 toward one ``flagged (E N,)``; ``prm``: the
    barrier parameters (:data:`safety.barriers.PARAM_NAMES`); ``routed``: None for the
    ``closest_approach`` rows, :func:`neighbour_table` for the ``turn_aware`` ones."""
    E, N = active.shape
    B = u_bar.shape[0]
    r = math.sqrt(r2)
    vel = _velocities(others)
    cap = 4 * B + 16
    pair_i = np.empty(cap, dtype=np.int64)
    pair_j = np.empty(cap, dtype=np.int64)
    own_c = np.empty(cap, dtype=np.int64)
    h_min = np.full(B, np.inf)
    found = np.empty(N, dtype=np.int64)
    q = 0
    c = -1
    n_sensed = 0
    for e in range(E):
        grid = visible[e].sum() >= grid_min
        x0, y0, cell, nx, ny, start, items = build_grid(
            others[e, :, 0], others[e, :, 1], visible[e] & grid, 0.5 * (r + MARGIN_M)
        )
        rows_i = np.empty(N, dtype=np.int64)
        rows_c = np.empty(N, dtype=np.int64)
        M = 0
        for i in range(N):
            if not active[e, i]:
                continue
            c += 1
            if select[c]:
                rows_i[M], rows_c[M] = i, c
                M += 1
        if M >= PARALLEL_MIN_AIRCRAFT:
            count, hm, ns_m, kept = _scan_parallel(
                e, rows_i[:M], rows_c[:M], own, others, vel, visible, r2, key[e], step[e], p,
                grid, x0, y0, cell, nx, ny, start, items, u_bar, lo, hi, share, flagged, prm,
                routed, keep_all,
            )  # fmt: skip
        for m in range(M):
            i, ci = rows_i[m], rows_c[m]
            if M >= PARALLEL_MIN_AIRCRAFT and count[m] <= PARALLEL_KEEP:
                n, h_min[ci], ns = count[m], hm[m], ns_m[m]
                found[:n] = kept[m, :n]
            else:
                n, h_min[ci], ns = _scan(
                    e, i, ci, own, others, vel, visible, r2, key[e], step[e], p, grid, x0, y0,
                    cell, nx, ny, start, items, u_bar, lo, hi, share, flagged, prm, routed,
                    keep_all, found,
                )  # fmt: skip
            n_sensed += ns
            pair_i, pair_j, own_c, q = append_pairs(pair_i, pair_j, own_c, q, e, N, i, ci, found, n)
    z = pair_states(own, others, pair_i, pair_j, q, N)
    return own_c[:q].copy(), z, pair_j[:q].copy(), h_min, n_sensed


class CulledPairs:
    """The neighbour pairs of :meth:`safety.cbf_filter.CBFFilter.filter_world`'s aircraft
    ``(E, N)``, of the true world or as ``sensed``, found and culled afresh at each
    linearisation point (:func:`culled_pairs`). With ``routes (E N, ROUTE_DIM)`` (every
    aircraft's route, :func:`safety.cbf_filter.aircraft_routes`) the rows are those of
    ``turn_aware`` and the pair inputs carry the two routes; without, those of
    ``closest_approach``."""

    def __init__(
        self,
        state: np.ndarray,
        active: np.ndarray,
        r2: float,
        sensed: SensedWorld | None,
        share: float,
        params: np.ndarray,
        routes: np.ndarray | None = None,
    ) -> None:
        E, N = active.shape
        self.state, self.active, self.r2 = state, active, r2
        self.share, self.params = share, params
        if sensed is None:
            self.others, self.visible = state, active
            self.key, self.step = np.zeros(E, dtype=np.uint64), np.zeros(E, dtype=np.int64)
            self.p = 0.0
            self.flagged = np.zeros(E * N, dtype=bool)
        else:
            self.others = np.asarray(sensed.others, dtype=np.float64)
            self.visible, self.key, self.step = sensed.visible, sensed.key, sensed.step
            self.p = float(sensed.dropout)
            flagged = sensed.flagged
            self.flagged = (
                np.zeros(E * N, dtype=bool)
                if flagged is None
                else np.ascontiguousarray(flagged, dtype=bool).ravel()
            )
        self.routed = None
        if routes is not None:
            self.flat = np.flatnonzero(active.ravel())
            self.routed = neighbour_table(
                self.others,
                np.ascontiguousarray(routes, dtype=np.float64),
                params[1],
                params[2],
                params[5],
            )

    def at(
        self, u_bar: np.ndarray, lo: np.ndarray, hi: np.ndarray, select: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, None]:
        """The pairs of the ``select``-ed aircraft whose rows may remain at ``u_bar``:
        ``(own_idx, z, share, h_min, n_sensed, None)`` (:func:`culled_pairs`; None: no
        coasted pairs, all received this step)."""
        return (*self._pairs(u_bar, lo, hi, select, False), None)

    def all_of(self, select: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, None]:
        """Every pair of the ``select``-ed aircraft: ``(own_idx, z, share, None)``."""
        zero = np.zeros((select.size, 2))
        own_idx, z, share, _, _ = self._pairs(zero, zero, zero, select, True)
        return own_idx, z, share, None

    def _pairs(self, u_bar, lo, hi, select, keep_all):  # noqa: ANN001, ANN202
        own_idx, z, nb, h_min, n = culled_pairs(
            self.state, self.others, self.active, self.visible, select, self.r2, self.key,
            self.step, self.p, spatial_hash.GRID_MIN_AIRCRAFT, u_bar, lo, hi, self.share,
            self.flagged, self.params, self.routed, keep_all,
        )  # fmt: skip
        if self.routed is not None:
            routes = self.routed[0]
            z = np.concatenate((z, routes[self.flat[own_idx]], routes[nb]), axis=1)
        share = np.where(self.flagged[nb], 1.0, self.share)
        return own_idx, z, share, h_min, int(n)
