"""Compiled transcription of the ``turn_aware`` barrier's row, for the pair cull.

:mod:`safety.pair_cull` drops the rows that no command of the input box can violate
before casadi computes their terms. For ``turn_aware`` (:func:`safety.barriers.turn_aware`)
it needs the same four quantities the casadi pair function gives, from a transcription
of the formula written here with forward-mode dual numbers: each quantity is a triple
(value, d/d theta_i, d/d v_i), the derivatives with respect to the own aircraft's heading
and speed after the step (the only state the own input moves: positions at k+1 do not
depend on u_k).

Terms (H(X) = d_min(X)^2 - s^2, in m^2: ``turn_aware`` times s^2; the pair cull's row
arithmetic works in these units)::

    h      = H(x_i, x_j)
    h_0    = H(F(x_i, 0), F(x_j, 0))                c_0   = h_0 - (1 - gamma) h
    h_u    = H(F(x_i, u_bar), F(x_j, 0))            Delta = h_u - h_0
    g      = dt (dH/dtheta_i, dH/dv_i) at (F(x_i^tb, u_bar), F(x_j^tb, 0))

with x^tb the tie-break geometry (:func:`safety.barriers.tie_break_geometry`) and the
routes r_i, r_j those of the step. d_min is the least of the four leg windows of the two
turn paths (:func:`safety.barriers._next_turn`, :func:`safety.barriers._least_squared_distance`)
and of the straight-flight miss over T_s' (:func:`safety.barriers.straight_miss_squared`).

Kinks. The formula has branches: clips and minima (continuous, with one-sided gradients
that differ at a tie) and tests on the route geometry and the turn conditions
(discontinuous). Where an operand of a test lies within :data:`KINK_TOL` (relative) of
its threshold, casadi's rounding may take the other branch, so the row is reported as a
kink and the cull keeps it; for the gradient, so is a tie of a clip or minimum whose two
sides' derivatives differ. Tests that only matter for an aircraft following its route
(flag 1) are checked only for one. ``tests/safety/test_turn_row.py`` checks the terms
against casadi's.

Straight form. Where neither aircraft can turn within T at any geometry of the row
(:func:`no_turn_in_row`, a sufficient condition that holds within a slack of the
positions, so that no branch of casadi's can turn either), tau = T on both paths: the
leg-2 windows shrink to the instant T and d_min^2 is the least of the miss over [0, T],
|r + T w|^2 and the miss over [0, T_s'] (with the regulariser eps the first is not
always the least of the three). :func:`straight_terms` computes the row from these in
floats, without the paths.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from layered_atm import kernel_cache
from safety.barriers import (
    BIG,
    CORNER_M,
    EPS_W2,
    TURN_AHEAD_S,
    TURN_ALIGN_RAD,
    TURN_MIN_RAD,
    TURN_STRAIGHT_STEPS,
)

kernel_cache.configure()

KINK_TOL = 1e-8
"""Relative distance of an operand from a branch's threshold within which the row counts
as a kink (module docstring)."""
COS_ALIGN = math.cos(TURN_ALIGN_RAD)
COS_TURN = math.cos(TURN_MIN_RAD)
TIE_EPS = 1e-6
"""Regulariser of |w|^2 in the tie-break direction (m^2/s^2), as in
:func:`safety.barriers.tie_break_geometry`."""
ZERO = (0.0, 0.0, 0.0)
FASTMATH = {"contract", "reassoc", "nsz", "arcp"}
"""Floating-point freedoms of the row arithmetic, here and in :mod:`safety.pair_cull`
(fused multiply-adds, reassociation, reciprocals; infinities and NaN keep their
meaning): they change its rounding, which the cull's tolerance covers many times over,
not the rows that are culled. The pair search's range and dropout tests keep the exact
arithmetic of :func:`layered_atm.perception.sensed_pairs`."""


@njit(cache=True, inline="always")
def _near(a, b):  # pragma: no cover - compiled
    return abs(a - b) <= KINK_TOL * (abs(a) + abs(b) + 1.0)


@njit(cache=True, inline="always")
def _split(a, b):  # pragma: no cover - compiled
    """A tie of duals ``a`` and ``b`` whose derivatives differ (a kink of min / max)."""
    return _near(a[0], b[0]) and not (_near(a[1], b[1]) and _near(a[2], b[2]))


@njit(cache=True, inline="always")
def _add(a, b):  # pragma: no cover - compiled
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(cache=True, inline="always")
def _sub(a, b):  # pragma: no cover - compiled
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit(cache=True, inline="always")
def _mul(a, b):  # pragma: no cover - compiled
    return (a[0] * b[0], a[1] * b[0] + a[0] * b[1], a[2] * b[0] + a[0] * b[2])


@njit(cache=True, inline="always")
def _div(a, b):  # pragma: no cover - compiled
    q = a[0] / b[0]
    return (q, (a[1] - q * b[1]) / b[0], (a[2] - q * b[2]) / b[0])


@njit(cache=True, inline="always")
def _min(a, b, grad):  # pragma: no cover - compiled
    """(min(a, b), kink)."""
    return (a if a[0] <= b[0] else b), grad and _split(a, b)


@njit(cache=True, inline="always")
def _max(a, b, grad):  # pragma: no cover - compiled
    return (a if a[0] >= b[0] else b), grad and _split(a, b)


@njit(cache=True, inline="always")
def _dot(ax, ay, bx, by):  # pragma: no cover - compiled
    return _add(_mul(ax, bx), _mul(ay, by))


@njit(cache=True, fastmath=FASTMATH)
def turn_path(px, py, hx, hy, v, r, T, grad):  # pragma: no cover - compiled
    """The turn path of one aircraft at (px, py) m with heading vector (hx, hy) and speed
    ``v`` m/s (duals; a neighbour's with zero derivatives) on route ``r``
    (:data:`safety.barriers.ROUTE_DIM`), look-ahead ``T`` s: ``(P, kink)`` with P = (tau,
    Vx, Vy, v2x, v2y), its time to the turn (T without one) and its velocity before and
    after it. Compiled once, not inlined at each use (half the compile time, the same
    cost per pair: the paths are computed per aircraft)."""
    vr, kink = _max(v, (1.0, 0.0, 0.0), grad)
    flag = r[0]
    ex, ey, ax, ay, length, gx, gy, a2x, a2y = r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9]
    s = (px - ex) * ax + (py - ey) * ay
    cross = ax * a2y - ay * a2x
    num = (gx - px) * a2y - (gy - py) * a2x
    exit_at = max(length - s, 0.0)
    if abs(cross) > 1e-6:
        lam = min(max(num / (cross + 1e-300), exit_at), exit_at + CORNER_M)
    else:
        lam = exit_at
    if s < 0.0:
        cx, cy, dx, dy = ex, ey, ax, ay
    else:
        cx, cy, dx, dy = px + lam * ax, py + lam * ay, a2x, a2y
    cx = px + flag * (cx - px)
    cy = py + flag * (cy - py)
    d2x = _add(hx, _mul((flag, 0.0, 0.0), _sub((dx, 0.0, 0.0), hx)))
    d2y = _add(hy, _mul((flag, 0.0, 0.0), _sub((dy, 0.0, 0.0), hy)))
    segx, segy = cx - px, cy - py
    ell = math.sqrt(segx * segx + segy * segy + 1e-12)
    t1 = _div((ell, 0.0, 0.0), vr)
    v1x, v1y = vr[0] * segx / ell, vr[0] * segy / ell
    v2x, v2y = _mul(vr, d2x), _mul(vr, d2y)
    n1 = math.sqrt(v1x * v1x + v1y * v1y) + 1e-12
    n2 = math.sqrt(v2x[0] * v2x[0] + v2y[0] * v2y[0]) + 1e-12
    u1x, u1y = v1x / n1, v1y / n1
    align = hx[0] * u1x + hy[0] * u1y
    bend = u1x * v2x[0] / n2 + u1y * v2y[0] / n2
    turns = flag > 0.5 and t1[0] > TURN_AHEAD_S and align > COS_ALIGN and bend < COS_TURN
    if flag > 0.5:
        kink = kink or _near(s, 0.0) or _near(abs(cross), 1e-6)
        kink = kink or _near(t1[0], TURN_AHEAD_S) or _near(align, COS_ALIGN)
        kink = kink or _near(bend, COS_TURN)
    tau = (T, 0.0, 0.0)
    if turns:
        tau, k = _min(t1, tau, grad)
        kink = kink or k
    return (tau, _mul(v, hx), _mul(v, hy), v2x, v2y), kink


@njit(cache=True)
def no_turn_within(px, py, speed, r, T, slack):  # pragma: no cover - compiled
    """True where :func:`turn_path` has no turn within T (tau = T, the path straight over
    [0, T]) at every position within ``slack`` m of (px, py) m and every speed up to
    ``speed`` m/s, in either branch of each of its tests: a sufficient condition, for the
    pair cull (:mod:`safety.pair_cull`). With tau = T the leg-2 windows shrink to the
    instant T and the row takes its straight form (:func:`straight_terms`).

    An aircraft in straight flight (flag 0) never turns. Following its route, its time to
    the corner is t_1 = |C - p| / max(v, 1), with |C - p| >= lambda >= max(L - s, 0)
    beyond the entry gate line (s >= 0) and |C - p| = |e - p| before it; s and |e - p|
    move by at most ``slack``. Beyond the gate line the path bends by the angle between
    a and a' (cos = a . a'), or not at all where lambda is too small to pass
    :data:`~safety.barriers.TURN_AHEAD_S`; before it, by the angle between a and the
    direction to e, whose cosine is at least A / sqrt(A^2 + B^2) within the slack, A = -s
    - slack (> 0) and B = |(p - e) x a| + slack. A bend within
    :data:`~safety.barriers.TURN_MIN_RAD` (margin 1e-6 on the cosine) is no turn."""
    if not r[0] > 0.5:
        return True
    ex, ey, ax, ay, length, a2x, a2y = r[1], r[2], r[3], r[4], r[5], r[8], r[9]
    s = (px - ex) * ax + (py - ey) * ay
    vr = max(speed, 1.0)
    least = np.inf
    if s + slack >= 0.0 and ax * a2x + ay * a2y < COS_TURN + 1e-6:
        least = max(length - s - slack, 0.0) / vr
    if s - slack < 0.0:
        ahead = -s - slack
        side = abs((px - ex) * ay - (py - ey) * ax) + slack
        c2 = (COS_TURN + 1e-6) ** 2
        if not (ahead > 0.0 and ahead * ahead * (1.0 - c2) >= c2 * side * side):
            gap = math.sqrt((ex - px) ** 2 + (ey - py) ** 2)
            least = min(least, max(gap - slack, 0.0) / vr)
    return least > T * (1.0 + 1e-6) + 1e-6


@njit(cache=True, inline="always")
def no_turn_in_row(x, c, s, speed, r, T, dt, tie):  # pragma: no cover - compiled
    """Whether the aircraft at state ``x`` (heading cosine and sine ``c``, ``s``) cannot
    turn within T (:func:`no_turn_within`) at its position now or after
    the step, each within half the tie-break shift ``tie`` (m) plus 1 m, at speeds up to
    ``speed`` m/s: then each of its turn paths in the row is straight over [0, T]."""
    slack = 0.5 * tie + 1.0
    return no_turn_within(x[0], x[1], speed, r, T, slack) and no_turn_within(
        x[0] + dt * (x[3] * c), x[1] + dt * (x[3] * s), speed, r, T, slack
    )


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _window(
    t0a, t1a, pax, pay, vax, vay, t0b, t1b, pbx, pby, vbx, vby, T, grad
):  # pragma: no cover - compiled  # fmt: skip
    """(squared least distance over one leg window, kink) of
    :func:`safety.barriers._least_squared_distance` (duals; :data:`BIG` if empty)."""
    lo, k1 = _max(t0a, t0b, grad)
    hi, k2 = _min(t1a, t1b, grad)
    hi, k3 = _min(hi, (T, 0.0, 0.0), grad)
    kink = k1 or k2 or k3 or _near(hi[0], lo[0]) and not (hi[0] == lo[0])
    if not hi[0] >= lo[0]:
        return (BIG, 0.0, 0.0), kink
    rx = _sub(_add(pax, _mul(_sub(lo, t0a), vax)), _add(pbx, _mul(_sub(lo, t0b), vbx)))
    ry = _sub(_add(pay, _mul(_sub(lo, t0a), vay)), _add(pby, _mul(_sub(lo, t0b), vby)))
    wx, wy = _sub(vax, vbx), _sub(vay, vby)
    tt = _div(_sub(ZERO, _dot(rx, ry, wx, wy)), _add(_dot(wx, wy, wx, wy), (EPS_W2, 0.0, 0.0)))
    tt, k4 = _max(tt, ZERO, grad)
    tt, k5 = _min(tt, _sub(hi, lo), grad)
    mx, my = _add(rx, _mul(tt, wx)), _add(ry, _mul(tt, wy))
    return _dot(mx, my, mx, my), kink or k4 or k5


@njit(cache=True, inline="always", fastmath=FASTMATH)
def path_distance(pix, piy, Pi, pjx, pjy, Pj, T, Ts, grad):  # pragma: no cover - compiled
    """(d_min^2 in m^2 as a dual in (theta_i, v_i), kink) of two aircraft at (pix, piy)
    and (pjx, pjy) m on their turn paths ``Pi``, ``Pj`` = (tau, Vx, Vy, v2x, v2y) of
    :func:`turn_path` (duals): the least of the four leg windows over [0, T] and of the
    straight-flight miss over [0, Ts]; ``grad``: also report the kinks of the gradient
    (module docstring)."""
    ti, vix, viy, wix, wiy = Pi
    tj, vjx, vjy, wjx, wjy = Pj
    kink = False
    pix, piy = (pix, 0.0, 0.0), (piy, 0.0, 0.0)
    pjx, pjy = (pjx, 0.0, 0.0), (pjy, 0.0, 0.0)
    qix, qiy = _add(pix, _mul(ti, vix)), _add(piy, _mul(ti, viy))
    qjx, qjy = _add(pjx, _mul(tj, vjx)), _add(pjy, _mul(tj, vjy))
    Td = (T, 0.0, 0.0)
    best = (BIG, 0.0, 0.0)
    for a in range(2):
        if a == 0:
            t0a, t1a, pax, pay, vax, vay = ZERO, ti, pix, piy, vix, viy
        else:
            t0a, t1a, pax, pay, vax, vay = ti, Td, qix, qiy, wix, wiy
        for b in range(2):
            if b == 0:
                t0b, t1b, pbx, pby, vbx, vby = ZERO, tj, pjx, pjy, vjx, vjy
            else:
                t0b, t1b, pbx, pby, vbx, vby = tj, Td, qjx, qjy, wjx, wjy
            d, k = _window(
                t0a, t1a, pax, pay, vax, vay, t0b, t1b, pbx, pby, vbx, vby, T, grad
            )  # fmt: skip
            best, k2 = _min(best, d, grad)
            kink = kink or k or k2
    # straight flight over T_s'
    rx, ry = _sub(pix, pjx), _sub(piy, pjy)
    wx, wy = _sub(vix, vjx), _sub(viy, vjy)
    tt = _div(_sub(ZERO, _dot(rx, ry, wx, wy)), _add(_dot(wx, wy, wx, wy), (EPS_W2, 0.0, 0.0)))
    tt, k1 = _max(tt, ZERO, grad)
    tt, k2 = _min(tt, (Ts, 0.0, 0.0), grad)
    mx, my = _add(rx, _mul(tt, wx)), _add(ry, _mul(tt, wy))
    best, k3 = _min(best, _dot(mx, my, mx, my), grad)
    return best, kink or k1 or k2 or k3


@njit(cache=True, inline="always", fastmath=FASTMATH)
def own_paths(x, c, s, c1, s1, ub1, r, T, dt):  # pragma: no cover - compiled
    """The own aircraft's turn paths (duals in its theta, v) at X, F(X, 0) and F(X, u_bar)
    and whether any has a kink, for state ``x`` (4-tuple) with (c, s) the cosine and sine
    of its heading, (c1, s1) those of theta + dt u_bar_omega, ``ub1`` = u_bar_a."""
    hx, hy, sp = (c, -s, 0.0), (s, c, 0.0), (x[3], 0.0, 1.0)
    px, py = x[0] + dt * (x[3] * c), x[1] + dt * (x[3] * s)
    P, k0 = turn_path(x[0], x[1], hx, hy, sp, r, T, False)
    P0, k1 = turn_path(px, py, hx, hy, sp, r, T, False)
    Pu, k2 = turn_path(
        px, py, (c1, -s1, 0.0), (s1, c1, 0.0), (x[3] + dt * ub1, 0.0, 1.0), r, T, False
    )
    return P, P0, Pu, k0 or k1 or k2


@njit(cache=True, inline="always", fastmath=FASTMATH)
def neighbour_paths(x, c, s, r, T, dt):  # pragma: no cover - compiled
    """A neighbour's turn paths at X and F(X, 0) (zero derivatives) and whether either
    has a kink."""
    hx, hy, sp = (c, 0.0, 0.0), (s, 0.0, 0.0), (x[3], 0.0, 0.0)
    P, k0 = turn_path(x[0], x[1], hx, hy, sp, r, T, False)
    px, py = x[0] + dt * (x[3] * c), x[1] + dt * (x[3] * s)
    P0, k1 = turn_path(px, py, hx, hy, sp, r, T, False)
    return P, P0, k0 or k1


@njit(cache=True, fastmath=FASTMATH)
def row_terms(xi, cs_i, own, xj, cs_j, nb, ub0, ub1, ri, rj, s2, T, dt, tie):  # pragma: no cover
    """(h, h_0, h_u, g_omega, g_a, kink) of the module docstring, all times s^2 (m^2;
    g per unit input), for states ``xi``, ``xj`` (4-tuples), ``cs_i`` = (cos, sin) of
    theta_i and of theta_i + dt ub0, ``cs_j`` = (cos, sin) of theta_j, the paths ``own``
    (:func:`own_paths`) and ``nb`` (:func:`neighbour_paths`), the own linearisation
    point ``u_bar`` = (ub0, ub1), routes ``ri``, ``rj``, s^2, T, dt and the tie-break
    distance ``tie`` (m)."""
    ci, si, ci1, si1 = cs_i
    cj, sj = cs_j
    vi, vj = xi[3], xj[3]
    P, P0, Pu, ko = own
    Q, Q0, kn = nb
    Ts = TURN_STRAIGHT_STEPS * dt
    # positions after the step (Euler: the old heading and speed)
    dix, diy = dt * (vi * ci), dt * (vi * si)
    djx, djy = dt * (vj * cj), dt * (vj * sj)
    pix, piy = xi[0] + dix, xi[1] + diy
    pjx, pjy = xj[0] + djx, xj[1] + djy
    h, k0 = path_distance(xi[0], xi[1], P, xj[0], xj[1], Q, T, Ts, False)
    h0, k1 = path_distance(pix, piy, P0, pjx, pjy, Q0, T, Ts, False)
    hu, k2 = path_distance(pix, piy, Pu, pjx, pjy, Q0, T, Ts, False)
    # tie-break geometry: p_i + tie/2 R(w_hat), p_j - tie/2 R(w_hat), w at X
    wx, wy = vi * ci - vj * cj, vi * si - vj * sj
    n = math.sqrt(wx * wx + wy * wy + TIE_EPS)
    sx, sy = 0.5 * tie * (wy / n), 0.5 * tie * (-wx / n)
    tix, tiy = xi[0] + sx + dix, xi[1] + sy + diy
    tjx, tjy = xj[0] - sx + djx, xj[1] - sy + djy
    hv = (vi + dt * ub1, 0.0, 1.0)
    Pt, k3 = turn_path(tix, tiy, (ci1, -si1, 0.0), (si1, ci1, 0.0), hv, ri, T, True)
    Qt, k4 = turn_path(tjx, tjy, (cj, 0.0, 0.0), (sj, 0.0, 0.0), (vj, 0.0, 0.0), rj, T, True)
    gd, k5 = path_distance(tix, tiy, Pt, tjx, tjy, Qt, T, Ts, True)
    kink = ko or kn or k0 or k1 or k2 or k3 or k4 or k5
    return h[0] - s2, h0[0] - s2, hu[0] - s2, dt * gd[1], dt * gd[2], kink


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _straight_value(rx, ry, wx, wy, inv, T, Ts):  # pragma: no cover - compiled
    """(d_min^2 in m^2, unclipped t) of :func:`path_distance` where both turn paths are
    straight over [0, T] (tau = T), for relative position ``r`` (m) and velocity ``w``
    (m/s), ``inv`` = 1 / (|w|^2 + eps): the least of the leg-1 window (the miss over [0,
    T]), the three leg-2 windows (each shrinks to the instant T: |r + T w|^2) and the
    straight miss over [0, Ts] (the leg-1 window's own where t <= Ts)."""
    raw = -(rx * wx + ry * wy) * inv
    t = min(max(raw, 0.0), T)
    mx, my = rx + t * wx, ry + t * wy
    best = mx * mx + my * my
    if raw < T:
        mx, my = rx + T * wx, ry + T * wy
        best = min(best, mx * mx + my * my)
    if raw > Ts:
        mx, my = rx + Ts * wx, ry + Ts * wy
        best = min(best, mx * mx + my * my)
    return best, raw


@njit(cache=True, fastmath=FASTMATH)
def straight_terms(xi, cs_i, xj, cs_j, ub1, s2, T, dt, tie):  # pragma: no cover - compiled
    """:func:`row_terms` of a pair in which each turn path of the row is straight over
    [0, T] (:func:`no_turn_in_row`): the same (h, h_0, h_u, g_omega, g_a, kink), from
    :func:`_straight_value` and its gradient at the tie-break geometry (r_t, w_1 =
    V_i'(u_bar) - V_j, dw_k = dt dV_i'/du_k) per candidate:

        leg-1 window, t_1 = clip(t_raw, 0, T):  2 (t_1 m . dw_k - (m . w_1) / (|w_1|^2 +
                                                 eps) (r_t + 2 t_1 w_1) . dw_k), the second
                                                 term only inside (0, T)
        instant T, straight miss at T_s:        2 t m . dw_k  (t = T, T_s)

    Kinks (the row is kept): t_raw within 1e-8 (relative) of 0, T_s or T, or the least
    candidate within :data:`KINK_TOL` of another one that differs from it (the instant T
    where t_raw >= T and the miss at T_s where t_raw <= T_s are the leg-1 window itself).
    The clip of t to [0, 0] in the shrunk windows needs no test: its one-sided
    derivatives differ by 2 (m . w') dt/du = -2 t_raw (|w'|^2 + eps) dt/du, nil at the
    tie t_raw = 0."""
    ci, si, ci1, si1 = cs_i
    cj, sj = cs_j
    vi, vj = xi[3], xj[3]
    Ts = TURN_STRAIGHT_STEPS * dt
    wx, wy = vi * ci - vj * cj, vi * si - vj * sj
    rx, ry = xi[0] - xj[0], xi[1] - xj[1]
    r1x, r1y = rx + dt * wx, ry + dt * wy
    vu = vi + dt * ub1
    w1x, w1y = vu * ci1 - vj * cj, vu * si1 - vj * sj
    inv_w = 1.0 / (wx * wx + wy * wy + EPS_W2)
    inv_d = 1.0 / (w1x * w1x + w1y * w1y + EPS_W2)
    h = _straight_value(rx, ry, wx, wy, inv_w, T, Ts)[0]
    h0 = _straight_value(r1x, r1y, wx, wy, inv_w, T, Ts)[0]
    hu = _straight_value(r1x, r1y, w1x, w1y, inv_d, T, Ts)[0]
    n = math.sqrt(wx * wx + wy * wy + TIE_EPS)
    tx, ty = r1x + tie * (wy / n), r1y + tie * (-wx / n)
    dox, doy, dax, day = -vu * si1, vu * ci1, ci1, si1  # dV_i'/d(theta', v')
    raw = -(tx * w1x + ty * w1y) * inv_d
    tol = 1e-8 * (1.0 + T)
    kink = abs(raw) <= tol or abs(raw - T) <= tol or abs(raw - Ts) <= tol
    t1 = min(max(raw, 0.0), T)
    mx, my = tx + t1 * w1x, ty + t1 * w1y
    best = mx * mx + my * my
    mw = (mx * w1x + my * w1y) * inv_d if 0.0 < raw < T else 0.0
    ax, ay = tx + 2.0 * t1 * w1x, ty + 2.0 * t1 * w1y
    g0 = 2.0 * (t1 * (mx * dox + my * doy) - mw * (ax * dox + ay * doy))
    g1 = 2.0 * (t1 * (mx * dax + my * day) - mw * (ax * dax + ay * day))
    for t, other in ((T, raw < T), (Ts, raw > Ts)):
        if other:
            mx, my = tx + t * w1x, ty + t * w1y
            d = mx * mx + my * my
            kink = kink or _near(d, best)
            if d < best:
                best = d
                g0 = 2.0 * t * (mx * dox + my * doy)
                g1 = 2.0 * t * (mx * dax + my * day)
    return h - s2, h0 - s2, hu - s2, dt * g0, dt * g1, kink


def turn_terms_batch(z: np.ndarray, params: np.ndarray) -> np.ndarray:
    """The casadi pair function's outputs (:data:`safety.barriers.PAIR_OUT`: h, c_0,
    Delta, g_omega, g_a, dimensionless as ``turn_aware``'s), a kink flag and a straight
    flag, ``(P, 7)``, for pair inputs ``z (P, 30)`` (x_i, x_j, u_bar_i, r_i, r_j): the
    transcription as the pair cull evaluates it (:func:`straight_terms` where the
    straight flag, :func:`no_turn_in_row` of both aircraft, is set; :func:`row_terms`
    elsewhere), for tests against :meth:`safety.barriers.BarrierModel.evaluate_pairs`."""
    return _batch(
        np.ascontiguousarray(z, dtype=np.float64), np.asarray(params, dtype=np.float64), True
    )


def turn_terms_batch_paths(z: np.ndarray, params: np.ndarray) -> np.ndarray:
    """:func:`turn_terms_batch` with :func:`row_terms` (the turn paths) for every pair,
    the straight flag still reported."""
    return _batch(
        np.ascontiguousarray(z, dtype=np.float64), np.asarray(params, dtype=np.float64), False
    )


@njit(cache=True, inline="always")
def route_tuple(row, a):  # pragma: no cover - compiled
    """``row[a : a + ROUTE_DIM]`` (a route, :data:`safety.barriers.ROUTE_DIM`) as a tuple."""
    return (
        row[a], row[a + 1], row[a + 2], row[a + 3], row[a + 4], row[a + 5], row[a + 6],
        row[a + 7], row[a + 8], row[a + 9],
    )  # fmt: skip


@njit(cache=True)
def _batch(z, prm, shortcut):  # pragma: no cover - compiled
    s2, T, dt, keep, tie = prm[0] * prm[0], prm[1], prm[2], 1.0 - prm[3], prm[5]
    out = np.empty((z.shape[0], 7))
    for k in range(z.shape[0]):
        row = z[k]
        xi = (row[0], row[1], row[2], row[3])
        xj = (row[4], row[5], row[6], row[7])
        th1 = row[2] + dt * row[8]
        cs_i = (math.cos(row[2]), math.sin(row[2]), math.cos(th1), math.sin(th1))
        cs_j = (math.cos(row[6]), math.sin(row[6]))
        ri, rj = route_tuple(row, 10), route_tuple(row, 20)
        straight = no_turn_in_row(
            xi, cs_i[0], cs_i[1], max(row[3], row[3] + dt * row[9]), ri, T, dt, tie
        ) and no_turn_in_row(xj, cs_j[0], cs_j[1], row[7], rj, T, dt, tie)
        if shortcut and straight:
            h, h0, hu, g0, g1, kink = straight_terms(xi, cs_i, xj, cs_j, row[9], s2, T, dt, tie)
        else:
            own = own_paths(xi, cs_i[0], cs_i[1], cs_i[2], cs_i[3], row[9], ri, T, dt)
            nb = neighbour_paths(xj, cs_j[0], cs_j[1], rj, T, dt)
            h, h0, hu, g0, g1, kink = row_terms(
                xi, cs_i, own, xj, cs_j, nb, row[8], row[9], ri, rj, s2, T, dt, tie
            )
        out[k, 0] = h / s2
        out[k, 1] = (h0 - keep * h) / s2
        out[k, 2] = (hu - h0) / s2
        out[k, 3] = g0 / s2
        out[k, 4] = g1 / s2
        out[k, 5] = 1.0 if kink else 0.0
        out[k, 6] = 1.0 if straight else 0.0
    return out
