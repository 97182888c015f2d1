"""Symbolic aircraft dynamics and separation barriers (casadi), evaluated batched.

Everything here is written once as a casadi formula; derivatives come from casadi.

Dynamics (SI: m, m, rad, m/s; inputs omega rad/s, a m/s^2)
----------------------------------------------------------
Continuous time, control-affine ``x' = f(x) + g(x) u``::

    p_x' = v cos(theta),  p_y' = v sin(theta),  theta' = omega,  v' = a

Discrete time, the simulator's forward Euler step (``layered_atm.dynamics``)::

    F(x, u) = [p_x + dt v cos(theta), p_y + dt v sin(theta), theta + dt omega, v + dt a]

Positions at k+1 do not depend on u_k (so each step is a straight segment); actuator
and speed limits are *not* in F: they are constraint rows of the QP (:mod:`safety.qp`).
:func:`check_control_affine` verifies symbolically that ``d x'/d u`` does not depend on u.

Barriers (pair state X = (x_i, x_j), normalised by the barrier separation s^2)
-----------------------------------------------------------------------------
* ``hocbf_distance``:   h = |p_i - p_j|^2 / s^2 - 1. Relative degree 2 (discrete and
  continuous); its turn-rate column vanishes in trail and head-on geometry.
* ``closest_approach``: with r = p_i - p_j, w = V_i - V_j (velocity vectors),
  t* = clip(-r.w / (|w|^2 + eps), 0, T) and miss vector m = r + t* w,
  h = |m|^2 / s^2 - 1 (squared predicted miss distance over the look-ahead horizon T,
  straight flight). Relative degree 1 in both inputs. Because each Euler step *is*
  straight flight with the step-k velocities, h(X_k) >= 0 with T >= dt certifies the
  separation over the whole segment k -> k+1, not only at the sample.
* ``route``: the least distance over [0, T] of the two aircraft each predicted along its
  route (:data:`ROUTE_DIM`, :func:`route_legs`: along its corridor at its lateral offset,
  turning onto the next corridor's axis through the gate it heads to; straight flight
  where it has none), together with the straight-flight miss distance over the next
  T_s = 4 dt (:func:`route_prediction`), h = d_min^2 / s^2 - 1. The route paths depend on
  the speeds, not the headings: two streams on parallel or diverging corridors are not a
  conflict because their headings wander, and a turn that the walls would not allow is
  not how the route part resolves a conflict; the straight part keeps the next seconds
  (and the whole segment of the step, T_s >= dt) certified as for ``closest_approach``.
  Relative degree 1 (in a, and in omega through the straight part).
* ``turn_aware``: the least distance over [0, T] of the two aircraft, each predicted in
  straight flight along its heading up to its route's next turn (the corner of
  ``route``, where it heads towards it) and along the next leg's direction after it,
  together with the straight-flight miss distance over the next T_s' = 6 dt
  (:func:`turn_aware`). Up to the turns it is ``closest_approach`` (heading and speed
  act on it); beyond them two streams heading for one junction are predicted onto the
  merge corridor instead of through each other. The straight part covers an aircraft
  that turns later than its corner: under ``paper`` dynamics a turn of 75-90 deg is an
  arc that bulges outside the corner, between the corner model and straight flight.
  Relative degree 1 in both inputs.

Discrete-time (high-order) CBF condition, relative degree r, gains gamma_m in (0, 1]::

    psi_0(X) = h(X)
    psi_m(X) = psi_{m-1}(F(X, 0)) - (1 - gamma_m) psi_{m-1}(X),     m = 1 .. r-1
    c(X, u)  = psi_{r-1}(F(X, u)) - (1 - gamma_r) psi_{r-1}(X)   >= 0

(psi_{m-1}(F(X, u)) does not depend on u for m < r, which is what relative degree r
means in discrete time; :class:`BarrierModel` checks it with ``casadi.depends_on``.)
``c`` is not affine in u (cos(theta + dt omega)); the filter linearises it.

Decentralised, reciprocal split. Aircraft i does not know u_j. With
c_0 = c(X, 0, 0) (symmetric in i, j) and own effect Delta_i(u_i) = c(X, u_i, 0) - c_0,
aircraft i enforces ``Delta_i(u_i) + c_0 / 2 >= 0``; if j does the same, the pair
condition holds to first order (the mixed term is covered by the separation margin).
Linearised at u_bar (the clipped nominal, then the previous SQP iterate)::

    g_i . u  >=  g_i . u_bar - Delta_i(u_bar) - c_0 / 2,      g_i = d c / d u_i (X_tb, u_bar, 0)

Tie-break. In an exactly symmetric encounter (head-on, exact trail) g_i vanishes. The
gradient (only the gradient) is therefore evaluated at a tie-break geometry X_tb in which
the relative position is shifted by ``delta * R(w_hat)``, R(w) = (w_y, -w_x) the right
perpendicular of the relative velocity. Seen from j, w_ji = -w_ij, so both aircraft
evaluate the *same* shifted geometry: the rule is deterministic and antisymmetric, and in
a head-on both turn right; in trail the overtaker passes on its right.

Batched evaluation. The directed pair function (inputs z = (x_i, x_j, u_bar_i), for
``route`` also the routes r_i, r_j, and the parameter vector) is compiled once to C with
casadi's code generator and called over all pairs in one loop (the C equivalent of
``casadi.Function.map``); without a C compiler the casadi ``Function.map`` virtual
machine is used (same numbers, slower). Both evaluate the function after casadi's
common-subexpression elimination (:data:`CSE`).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

from layered_atm.validation import ConfigError

STATE_DIM = 4
INPUT_DIM = 2
PAIR_IN = 2 * STATE_DIM + INPUT_DIM
"""Directed pair input z = (x_i [4], x_j [4], u_bar_i [2]); a route barrier's pair input
appends the two routes, z = (x_i, x_j, u_bar_i, r_i [ROUTE_DIM], r_j [ROUTE_DIM])."""
ROUTE_DIM = 10
"""An aircraft's route as the filter knows it, r = (flag, e [2], a [2], L, g [2], a' [2]):
flag 1 if it follows its route (0: straight flight), its current corridor's entry gate
centre e (m), unit axis a and length L (m), the next entry gate centre g (m) and the next
axis a' (the goal and its heading on the route's last corridor)."""
PARAM_NAMES = ("sep_m", "horizon_s", "dt_s", "gamma1", "gamma2", "tie_m")
"""Parameter vector of every barrier function (SI units)."""
PAIR_OUT = ("h", "c0", "delta", "g_omega", "g_a")
"""Directed pair outputs: h(X), c(X,0,0), Delta_i(u_bar), dc/domega_i, dc/da_i."""
EPS_W2 = 1e-6
"""Regulariser of |w|^2 in t* (m^2/s^2)."""

Formula = Callable[[ca.SX, ca.SX, dict[str, ca.SX], ca.SX, ca.SX], ca.SX]
"""``formula(x_i, x_j, prm, r_i, r_j)``: a pair barrier; r_i, r_j the routes (empty for a
barrier that does not use them)."""
BIG = 1e12
"""Squared distance (m^2) standing for a time window that is empty."""
STRAIGHT_STEPS = 4
"""Steps of straight flight the ``route`` barrier checks besides the routes (T_s / dt)."""
CORNER_M = 1000.0
"""Furthest a route's predicted turn onto the next axis lies beyond the exit gate line (m)."""
TURN_MIN_RAD = np.radians(10.0)
"""Least change of direction at a route's corner that ``turn_aware`` counts as a turn
(rad)."""
TURN_ALIGN_RAD = np.radians(45.0)
"""Largest angle between an aircraft's heading and the way to its corner for
``turn_aware`` to predict the turn there (rad)."""
TURN_AHEAD_S = 0.5
"""Least time to a corner for ``turn_aware`` to predict the turn there (s)."""
CSE = {"cse": True}
"""Options of the batched functions: casadi's common-subexpression elimination, which
evaluates each subexpression shared by h, c_0, Delta_i and the gradient once (the same
operations on the same operands, so the same numbers, bit for bit; 38-54 % fewer
instructions)."""
TURN_STRAIGHT_STEPS = 6
"""Steps of straight flight ``turn_aware`` checks besides the turns (T_s' / dt)."""


# ----------------------------------------------------------------------------- dynamics
def unicycle_continuous(x: ca.SX, u: ca.SX) -> ca.SX:
    """x' for x = (p_x, p_y, theta, v) [m, m, rad, m/s], u = (omega, a) [rad/s, m/s^2]."""
    return ca.vertcat(x[3] * ca.cos(x[2]), x[3] * ca.sin(x[2]), u[0], u[1])


def unicycle_step(x: ca.SX, u: ca.SX, dt: ca.SX) -> ca.SX:
    """Forward-Euler step of length dt [s] (positions use the old heading and speed)."""
    return x + dt * unicycle_continuous(x, u)


def velocity(x: ca.SX) -> ca.SX:
    """Velocity vector (m/s) of state x."""
    return ca.vertcat(x[3] * ca.cos(x[2]), x[3] * ca.sin(x[2]))


def check_control_affine(dynamics: Callable[[ca.SX, ca.SX], ca.SX] = unicycle_continuous) -> None:
    """Raise ConfigError unless ``dynamics(x, u)`` is affine in u (d x'/d u free of u)."""
    x = ca.SX.sym("x", STATE_DIM)
    u = ca.SX.sym("u", INPUT_DIM)
    jac = ca.jacobian(dynamics(x, u), u)
    if ca.depends_on(jac, u):
        raise ConfigError("dynamics are not control-affine: d x'/d u depends on u")


# ----------------------------------------------------------------------------- barriers
def squared_distance(xi: ca.SX, xj: ca.SX, prm: dict[str, ca.SX], ri=None, rj=None) -> ca.SX:
    """h = |p_i - p_j|^2 / s^2 - 1 (dimensionless)."""
    r = xi[0:2] - xj[0:2]
    return ca.dot(r, r) / prm["sep_m"] ** 2 - 1.0


def straight_miss_squared(xi: ca.SX, xj: ca.SX, t_max: ca.SX) -> ca.SX:
    """Squared miss distance (m^2) of two aircraft in straight flight over [0, t_max]: with
    r = p_i - p_j, w = V_i - V_j, t* = clip(-r.w / (|w|^2 + eps), 0, t_max), |r + t* w|^2."""
    r = xi[0:2] - xj[0:2]
    w = velocity(xi) - velocity(xj)
    t_star = ca.fmin(ca.fmax(-ca.dot(r, w) / (ca.dot(w, w) + EPS_W2), 0.0), t_max)
    m = r + t_star * w
    return ca.dot(m, m)


def closest_approach(xi: ca.SX, xj: ca.SX, prm: dict[str, ca.SX], ri=None, rj=None) -> ca.SX:
    """h = (squared miss distance over [0, T] in straight flight) / s^2 - 1."""
    return straight_miss_squared(xi, xj, prm["horizon_s"]) / prm["sep_m"] ** 2 - 1.0


def route_legs(x: ca.SX, r: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """The predicted path of an aircraft (state x, route r, :data:`ROUTE_DIM`): two legs
    flown at the current speed v, from p to the corner C, then along d_2 for ever.

    Following its route (flag 1), before its corridor's entry gate line (s = (p - e) . a
    < 0): to the entry gate centre, then along the axis, C = e, d_2 = a. From the entry
    gate line on: along the axis at its lateral offset, then along the next axis through
    the next gate g, turning where the two lines meet,

        C = p + lambda a,  lambda = clip(((g - p) x a') / (a x a'), L - s, L - s + D),

    (x the 2-D cross product; the turn no earlier than the exit gate line, s = L, and at
    most D = :data:`CORNER_M` beyond it; on the route's last corridor, a' = a, the turn
    is the exit gate line itself), d_2 = a'. Straight flight (flag 0): C = p, d_2 = the
    heading. Returns (C, leg-1 velocity v u_1, its duration t_1 = |C - p| / v, the leg-2
    velocity v d_2)."""
    p = x[0:2]
    v = ca.fmax(x[3], 1.0)
    heading = ca.vertcat(ca.cos(x[2]), ca.sin(x[2]))
    flag, e, a, length, g, a2 = r[0], r[1:3], r[3:5], r[5], r[6:8], r[8:10]
    s = ca.dot(p - e, a)
    cross = a[0] * a2[1] - a[1] * a2[0]
    gp = g - p
    num = gp[0] * a2[1] - gp[1] * a2[0]
    exit_at = ca.fmax(length - s, 0.0)
    lam = ca.if_else(
        ca.fabs(cross) > 1e-6,
        ca.fmin(ca.fmax(num / (cross + 1e-300), exit_at), exit_at + CORNER_M),
        exit_at,
    )
    pre = s < 0.0
    corner = ca.if_else(pre, e, p + lam * a)
    d2 = ca.if_else(pre, a, a2)
    corner = p + flag * (corner - p)
    d2 = heading + flag * (d2 - heading)
    seg = corner - p
    ell = ca.sqrt(ca.dot(seg, seg) + 1e-12)
    return corner, v * seg / ell, ell / v, v * d2


def _least_squared_distance(legs_i: list, legs_j: list, horizon: ca.SX) -> ca.SX:
    """Least squared distance over [0, T] between two paths of straight legs, each leg
    ``(t_start, t_end, position at t_start, velocity)``: for every pair of legs that
    overlap in time, [lo, hi] = [max of the starts, min(ends, T)], the relative position
    r(t) = r(lo) + (t - lo) w is least at t - lo = clip(-r(lo) . w / (|w|^2 + eps), 0,
    hi - lo); a window that is empty (hi < lo) counts as :data:`BIG`."""
    best = ca.SX(BIG)
    for t0a, t1a, pa, va in legs_i:
        for t0b, t1b, pb, vb in legs_j:
            lo = ca.fmax(t0a, t0b)
            hi = ca.fmin(ca.fmin(t1a, t1b), horizon)
            r0 = (pa + (lo - t0a) * va) - (pb + (lo - t0b) * vb)
            w = va - vb
            tau = ca.fmin(ca.fmax(-ca.dot(r0, w) / (ca.dot(w, w) + EPS_W2), 0.0), hi - lo)
            m = r0 + tau * w
            best = ca.fmin(best, ca.if_else(hi >= lo, ca.dot(m, m), BIG))
    return best


def route_prediction(xi: ca.SX, xj: ca.SX, prm: dict[str, ca.SX], ri: ca.SX, rj: ca.SX) -> ca.SX:
    """h = min(squared least distance over [0, T] of the two predicted paths, each along its
    route (:func:`route_legs`), squared miss distance in straight flight over the first
    T_s = :data:`STRAIGHT_STEPS` dt) / s^2 - 1.

    The route paths do not depend on the headings (only on the speeds): the straight part
    sees what a heading does in the next seconds (a lateral closure inside a corridor,
    with a turn-rate gradient), the route part what the routes do over the look-ahead.

    Leg 1 on [0, t_1], leg 2 on [t_1, T]; h takes the least over the 4 windows in which
    a leg of i and a leg of j overlap (:func:`_least_squared_distance`). With both flags
    0 this is ``closest_approach``'s miss distance."""
    T = prm["horizon_s"]
    legs = []
    for x, r in ((xi, ri), (xj, rj)):
        corner, v1, t1, v2 = route_legs(x, r)
        legs.append([(ca.SX(0.0), t1, x[0:2], v1), (t1, T, corner, v2)])
    best = _least_squared_distance(legs[0], legs[1], T)
    straight = straight_miss_squared(xi, xj, STRAIGHT_STEPS * prm["dt_s"])
    return ca.fmin(best, straight) / prm["sep_m"] ** 2 - 1.0


def _next_turn(x: ca.SX, r: ca.SX, horizon: ca.SX) -> tuple[ca.SX, ca.SX]:
    """(tau, V_2): the seconds tau until an aircraft following its route (flag 1) turns at
    the corner of :func:`route_legs`, and its velocity on the next leg (its speed along
    the next leg's direction). tau is its time t_1 to the corner where the corner lies
    at least :data:`TURN_AHEAD_S` ahead, the aircraft heads towards it (within
    :data:`TURN_ALIGN_RAD` of the first leg) and the next leg's direction differs from
    the first leg's by more than :data:`TURN_MIN_RAD`; ``horizon`` otherwise (straight
    flight: no route, a route that goes on straight, or an aircraft that has passed its
    corner or flies away from it, such as one past its route's last gate)."""
    _, v1, t1, v2 = route_legs(x, r)
    u1 = v1 / (ca.sqrt(ca.dot(v1, v1)) + 1e-12)
    u2 = v2 / (ca.sqrt(ca.dot(v2, v2)) + 1e-12)
    heading = ca.vertcat(ca.cos(x[2]), ca.sin(x[2]))
    turns = ca.logic_and(
        ca.logic_and(r[0] > 0.5, t1 > TURN_AHEAD_S),
        ca.logic_and(
            ca.dot(heading, u1) > np.cos(TURN_ALIGN_RAD), ca.dot(u1, u2) < np.cos(TURN_MIN_RAD)
        ),
    )
    return ca.if_else(turns, t1, horizon), v2


def turn_aware(xi: ca.SX, xj: ca.SX, prm: dict[str, ca.SX], ri: ca.SX, rj: ca.SX) -> ca.SX:
    """h = min(least squared distance over [0, T] of the two aircraft, each predicted in
    straight flight along its heading up to its route's next turn and along the next
    leg's direction after it, squared miss distance in straight flight over the first
    T_s' = :data:`TURN_STRAIGHT_STEPS` dt) / s^2 - 1.

    Aircraft k flies its velocity V_k for tau_k seconds (:func:`_next_turn`: to the
    corner of :func:`route_legs`, or the whole look-ahead where no turn comes), then the
    direction d_2 of its next leg at its speed from where the straight flight left it,
    p_k + tau_k V_k; the turn part takes the least of the four leg windows
    (:func:`_least_squared_distance`). Up to the turns this is ``closest_approach``
    (heading and speed both act on it); beyond them, two streams heading for one
    junction from opposite sides are not predicted through each other and out of the far
    side but onto the merge corridor, where they are held to the spacing they will fly
    there, and a faster aircraft that turns in behind a slower one is seen closing on it
    before both reach the junction.

    The corner model turns an aircraft sharply at its corner. A turn that begins late (a
    75-90 deg turn at 55-80 m/s needs 10-13 s at the ``paper`` turn rate) flies an arc
    outside the corner, towards straight flight, where two aircraft due at one junction
    together meet while their corner paths keep apart; the straight part holds such a
    pair over the seconds before the turn. With no turn ahead within T (straight flight,
    or a route that goes on straight) it is ``closest_approach`` but for the regulariser
    eps of t*: the leg-2 windows shrink to the instant T, and where |V_i - V_j|^2 is not
    large against eps (aircraft in exact trail) the distance at T can be less than the
    regularised miss over [0, T] (the least over [0, T_s'] never is)."""
    horizon = prm["horizon_s"]
    legs = []
    for x, r in ((xi, ri), (xj, rj)):
        tau, v2 = _next_turn(x, r, horizon)
        tau = ca.fmin(tau, horizon)
        v = velocity(x)
        legs.append([(ca.SX(0.0), tau, x[0:2], v), (tau, horizon, x[0:2] + tau * v, v2)])
    turn = _least_squared_distance(legs[0], legs[1], horizon)
    straight = straight_miss_squared(xi, xj, TURN_STRAIGHT_STEPS * prm["dt_s"])
    return ca.fmin(turn, straight) / prm["sep_m"] ** 2 - 1.0


BARRIERS: dict[str, Formula] = {
    "closest_approach": closest_approach,
    "hocbf_distance": squared_distance,
    "route": route_prediction,
    "turn_aware": turn_aware,
}
FIRST_ORDER = frozenset({"closest_approach", "route", "turn_aware"})
"""Barriers of discrete relative degree 1: c(X, u) = h(F(X, u)) - (1 - gamma) h(X)
(:attr:`BarrierModel.relative_degree`; ``hocbf_distance`` has 2)."""
ROUTED = frozenset({"route", "turn_aware"})
"""Barriers that read the routes (their pair input carries r_i, r_j)."""


def tie_break_geometry(xi: ca.SX, xj: ca.SX, tie_m: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Shift p_i by +tie/2 R(w_hat) and p_j by -tie/2 R(w_hat) (same for either order)."""
    w = velocity(xi) - velocity(xj)
    w_hat = w / ca.sqrt(ca.dot(w, w) + 1e-6)
    right = ca.vertcat(w_hat[1], -w_hat[0])
    shift = 0.5 * tie_m * right
    xi_tb = ca.vertcat(xi[0:2] + shift, xi[2:4])
    xj_tb = ca.vertcat(xj[0:2] - shift, xj[2:4])
    return xi_tb, xj_tb


class BarrierModel:
    """One barrier formula turned into the filter's next-step terms.

    ``formula(x_i, x_j, prm)`` is all a user writes (prm: dict of the PARAM_NAMES
    symbols). The relative degree (1 or 2), the discrete CBF condition, the own-input
    gradient and the continuous Lie derivatives are derived here with casadi.
    """

    def __init__(
        self,
        name: str,
        formula: Formula | None = None,
        backend: str = "auto",
        routed: bool | None = None,
    ) -> None:
        if routed is None:
            routed = name in ROUTED
        if formula is None:
            if name not in BARRIERS:
                raise ConfigError(f"barrier={name!r} is not known; choose one of {list(BARRIERS)}")
            formula = BARRIERS[name]
        if backend not in ("auto", "compiled", "casadi"):
            raise ConfigError(f"backend={backend!r}; choose 'auto', 'compiled' or 'casadi'")
        check_control_affine()
        self.name = name
        self.formula = formula
        self.p = ca.SX.sym("p", len(PARAM_NAMES))
        self.prm = {n: self.p[k] for k, n in enumerate(PARAM_NAMES)}
        xi, xj = ca.SX.sym("xi", STATE_DIM), ca.SX.sym("xj", STATE_DIM)
        ui, uj = ca.SX.sym("ui", INPUT_DIM), ca.SX.sym("uj", INPUT_DIM)
        self.route_dim = ROUTE_DIM if routed else 0
        ri, rj = ca.SX.sym("ri", self.route_dim), ca.SX.sym("rj", self.route_dim)
        self.pair_in = PAIR_IN + 2 * self.route_dim
        self._sym = (xi, xj, ui, uj)
        self._routes = (ri, rj)
        routes = [ri, rj] if routed else []
        dt = self.prm["dt_s"]
        h = self._f(xi, xj)
        self.relative_degree = self._discrete_relative_degree(h)
        self.continuous_relative_degree = self._continuous_relative_degree(h)

        def cond(a: ca.SX, b: ca.SX, ua: ca.SX, ub: ca.SX) -> ca.SX:
            return self._condition(a, b, ua, ub)

        zero = ca.DM.zeros(INPUT_DIM)
        c0 = cond(xi, xj, zero, zero)
        delta = cond(xi, xj, ui, zero) - c0
        xi_tb, xj_tb = tie_break_geometry(xi, xj, self.prm["tie_m"])
        grad = ca.jacobian(cond(xi_tb, xj_tb, ui, zero), ui)
        z = ca.vertcat(xi, xj, ui, *routes)
        out = ca.vertcat(h, c0, delta, grad.T)
        self.pair_function = ca.Function(f"pair_{name}", [z, self.p], [out], CSE)
        self.condition_function = ca.Function(
            f"cond_{name}", [xi, xj, ui, uj, *routes, self.p], [cond(xi, xj, ui, uj)]
        )
        self.h_function = ca.Function(f"h_{name}", [xi, xj, *routes, self.p], [h])
        self.step_function = ca.Function("step", [xi, ui, self.p], [unicycle_step(xi, ui, dt)])
        self._evaluator = _make_evaluator(self.pair_function, backend)

    # -- derivation helpers ---------------------------------------------------------
    def _f(self, a: ca.SX, b: ca.SX) -> ca.SX:
        """The formula at pair state (a, b) with this model's route symbols."""
        return self.formula(a, b, self.prm, *self._routes)

    def _pair_step(self, xi: ca.SX, xj: ca.SX, ui: ca.SX, uj: ca.SX) -> tuple[ca.SX, ca.SX]:
        dt = self.prm["dt_s"]
        return unicycle_step(xi, ui, dt), unicycle_step(xj, uj, dt)

    def _discrete_relative_degree(self, h: ca.SX) -> int:
        xi, xj, ui, uj = self._sym
        a, b = self._pair_step(xi, xj, ui, uj)
        if ca.depends_on(self._f(a, b), ca.vertcat(ui, uj)):
            return 1
        z = ca.DM.zeros(INPUT_DIM)
        a2, b2 = self._pair_step(a, b, z, z)
        if ca.depends_on(self._f(a2, b2), ca.vertcat(ui, uj)):
            return 2
        raise ConfigError(f"barrier {self.name!r} has discrete relative degree > 2 (unsupported)")

    def _continuous_relative_degree(self, h: ca.SX) -> int:
        _, lg = self.lie_derivatives(h)
        return 2 if _structurally_zero(ca.simplify(lg)) else 1

    def lie_derivatives(self, h: ca.SX) -> tuple[ca.SX, ca.SX]:
        """(L_f h, L_g h) of a pair barrier h for the continuous dynamics (u = (u_i, u_j))."""
        xi, xj, ui, uj = self._sym
        x = ca.vertcat(xi, xj)
        u = ca.vertcat(ui, uj)
        xdot = ca.vertcat(unicycle_continuous(xi, ui), unicycle_continuous(xj, uj))
        hdot = ca.jacobian(h, x) @ xdot
        lg = ca.jacobian(hdot, u)
        if ca.depends_on(lg, u):
            raise ConfigError("h' is not affine in u: dynamics are not control-affine")
        lf = ca.substitute(hdot, u, ca.DM.zeros(u.shape[0]))
        return lf, lg

    def _condition(self, xi: ca.SX, xj: ca.SX, ui: ca.SX, uj: ca.SX) -> ca.SX:
        """c(X, u) of the module docstring for this barrier's relative degree."""
        z = ca.DM.zeros(INPUT_DIM)
        g1, g2 = self.prm["gamma1"], self.prm["gamma2"]
        f = self._f
        if self.relative_degree == 1:
            a, b = self._pair_step(xi, xj, ui, uj)
            return f(a, b) - (1.0 - g1) * f(xi, xj)

        def psi1(a: ca.SX, b: ca.SX) -> ca.SX:
            a1, b1 = self._pair_step(a, b, z, z)
            return f(a1, b1) - (1.0 - g1) * f(a, b)

        a, b = self._pair_step(xi, xj, ui, uj)
        return psi1(a, b) - (1.0 - g2) * psi1(xi, xj)

    # -- numerics ----------------------------------------------------------------------
    @property
    def backend(self) -> str:
        return self._evaluator.backend

    def evaluate_pairs(self, z: np.ndarray, params: np.ndarray) -> np.ndarray:
        """Directed pair terms ``(P, 5)`` (PAIR_OUT) for inputs ``z (P, pair_in)``."""
        z = np.ascontiguousarray(z, dtype=np.float64)
        params = np.ascontiguousarray(params, dtype=np.float64)
        if z.ndim != 2 or z.shape[1] != self.pair_in:
            raise ConfigError(f"pair inputs have shape {z.shape}; expected (P, {self.pair_in})")
        if params.shape != (len(PARAM_NAMES),):
            raise ConfigError(f"params have shape {params.shape}; expected ({len(PARAM_NAMES)},)")
        if z.shape[0] == 0:
            return np.zeros((0, len(PAIR_OUT)))
        return self._evaluator(z, params)


def _structurally_zero(expr: ca.SX) -> bool:
    return all(expr[k].is_zero() for k in range(expr.numel()))


# ----------------------------------------------------------------------------- evaluators
class _CasadiMapEvaluator:
    """Fallback: ``casadi.Function.map`` on the virtual machine (buckets of powers of 2)."""

    backend = "casadi"

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn
        self._maps: dict[int, ca.Function] = {}

    def __call__(self, z: np.ndarray, params: np.ndarray) -> np.ndarray:
        n = z.shape[0]
        size = 1 << max(4, int(np.ceil(np.log2(n))))
        if size not in self._maps:
            self._maps[size] = self.fn.map(size, "serial")
        zp = np.zeros((size, z.shape[1]))
        zp[:n] = z
        out = self._maps[size](ca.DM(zp.T), ca.DM(params))
        return np.asarray(out).T[:n].copy()


class _CompiledEvaluator:
    """casadi-generated C for the pair function plus a loop over pairs (ctypes, zero-copy)."""

    backend = "compiled"

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn
        self.n_out = fn.size1_out(0)
        self._lib = _compile(fn)
        self._call = self._lib.batch_eval
        self._call.restype = ctypes.c_int
        self._call.argtypes = [
            ctypes.c_longlong,
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_void_p,
        ]

    def __call__(self, z: np.ndarray, params: np.ndarray) -> np.ndarray:
        out = np.empty((z.shape[0], self.n_out))
        rc = self._call(z.shape[0], z.ctypes.data, params.ctypes.data, out.ctypes.data)
        if rc != 0:
            raise RuntimeError(f"compiled barrier evaluation failed (code {rc})")
        return out


_WRAPPER = """
int batch_eval(long long n, const casadi_real* Z, const casadi_real* P, casadi_real* O) {
  const casadi_real* arg[%(sz_arg)d + 1];
  casadi_real* res[%(sz_res)d + 1];
  casadi_int iw[%(sz_iw)d + 1];
  casadi_real w[%(sz_w)d + 1];
  long long k;
  for (k = 0; k < n; ++k) {
    arg[0] = Z + %(n_in)d * k;
    arg[1] = P;
    res[0] = O + %(n_out)d * k;
    if (%(name)s(arg, res, iw, w, 0)) return 1;
  }
  return 0;
}
"""


def _cache_dir() -> Path:
    base = os.environ.get("LAYERED_ATM_CACHE") or os.path.join(
        os.path.expanduser("~"), ".cache", "layered_atm"
    )
    path = Path(base) / "safety"
    path.mkdir(parents=True, exist_ok=True)
    return path


def _compile(fn: ca.Function) -> ctypes.CDLL:
    compiler = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if compiler is None:
        raise RuntimeError("no C compiler found")
    with tempfile.TemporaryDirectory() as tmp:
        cname = "pairfun.c"
        cg = ca.CodeGenerator(cname, {"with_header": False})
        cg.add(fn)
        cg.generate(tmp + os.sep)
        src = Path(tmp, cname).read_text()
    src += _WRAPPER % {
        "sz_arg": fn.sz_arg(),
        "sz_res": fn.sz_res(),
        "sz_iw": fn.sz_iw(),
        "sz_w": fn.sz_w(),
        "n_in": fn.size1_in(0),
        "n_out": fn.size1_out(0),
        "name": fn.name(),
    }
    key = hashlib.sha256((src + ca.__version__).encode()).hexdigest()[:16]
    lib_path = _cache_dir() / f"{fn.name()}_{key}.so"
    if not lib_path.exists():
        with tempfile.TemporaryDirectory(dir=lib_path.parent) as tmp:
            c_file = Path(tmp, "src.c")
            c_file.write_text(src)
            tmp_lib = Path(tmp, "lib.so")
            subprocess.run(
                [compiler, "-O2", "-shared", "-fPIC", "-o", str(tmp_lib), str(c_file), "-lm"],
                check=True,
                capture_output=True,
            )
            os.replace(tmp_lib, lib_path)
    return ctypes.CDLL(str(lib_path))


def _make_evaluator(fn: ca.Function, backend: str) -> _CompiledEvaluator | _CasadiMapEvaluator:
    if backend == "casadi":
        return _CasadiMapEvaluator(fn)
    try:
        return _CompiledEvaluator(fn)
    except (RuntimeError, OSError, subprocess.CalledProcessError) as exc:
        if backend == "compiled":
            raise ConfigError(f"could not compile the barrier function: {exc}") from exc
        return _CasadiMapEvaluator(fn)


_MODEL_CACHE: dict[tuple[str, str], BarrierModel] = {}


def get_barrier_model(name: str, backend: str = "auto") -> BarrierModel:
    """Shared, cached :class:`BarrierModel` for a built-in barrier name."""
    key = (name, backend)
    if key not in _MODEL_CACHE:
        _MODEL_CACHE[key] = BarrierModel(name, backend=backend)
    return _MODEL_CACHE[key]


# ----------------------------------------------------------------------------- corridor walls
WALL_IN = STATE_DIM + 6 + INPUT_DIM
"""Wall input z = (x_i [4], entry [2], axis [2], length, width, u_bar_i [2])."""
WALL_PARAM_NAMES = ("margin_m", "horizon_s", "dt_s", "gamma")
WALL_OUT = (
    "h_left",
    "c0_left",
    "delta_left",
    "g_omega_left",
    "g_a_left",
    "h_right",
    "c0_right",
    "delta_right",
    "g_omega_right",
    "g_a_right",
)
EPS_V = 1e-3
"""Regulariser of the along-axis speed in the time to the exit gate (m/s)."""


def corridor_wall_barriers(x: ca.SX, geo: ca.SX, prm: dict[str, ca.SX]) -> tuple[ca.SX, ca.SX]:
    """Left / right wall barriers (dimensionless) of an aircraft in its corridor.

    With r = p - entry, s = r . a (along the axis a), d = r . n (n = [-a_y, a_x], left
    positive), velocity components v_s = V . a, v_d = V . n, the predicted lateral
    deviation at the look-ahead t_w = clip((L - s) / v_s, 0, T) (straight flight up to the
    horizon T or the exit gate line, whichever comes first) is d_p = d + t_w v_d and::

        h_left  = (w/2 - margin - d_p) / (w/2),    h_right = (w/2 - margin + d_p) / (w/2)

    The lateral position has relative degree 2 in omega; the predicted deviation has
    relative degree 1 (the same look-ahead construction as ``closest_approach``). Each
    Euler step is straight, so with t_w >= dt the deviation at k+1 lies between d_k and
    d_p: h >= 0 now and at k+1 keeps the sampled and the between-step deviation inside.
    """
    a = geo[2:4]
    n = ca.vertcat(-a[1], a[0])
    r = x[0:2] - geo[0:2]
    s = ca.dot(r, a)
    d = ca.dot(r, n)
    vel = velocity(x)
    v_s = ca.dot(vel, a)
    v_d = ca.dot(vel, n)
    t_exit = (geo[4] - s) / ca.fmax(v_s, EPS_V)
    t_w = ca.fmin(ca.fmax(t_exit, 0.0), prm["horizon_s"])
    d_p = d + t_w * v_d
    half = 0.5 * geo[5]
    return (half - prm["margin_m"] - d_p) / half, (half - prm["margin_m"] + d_p) / half


class WallModel:
    """Corridor-wall rows: for each wall the discrete condition (relative degree 1)
    c(x, u) = h(F(x, u)) - (1 - gamma) h(x) >= 0, its value at u = 0 (c0), the own effect
    Delta(u_bar) = c(x, u_bar) - c0 and the gradient dc/du at u_bar. A wall is not shared
    with anyone: the aircraft takes full responsibility (row g . u >= g . u_bar - c(u_bar)).
    """

    def __init__(self, backend: str = "auto") -> None:
        x = ca.SX.sym("x", STATE_DIM)
        geo = ca.SX.sym("geo", 6)
        u = ca.SX.sym("u", INPUT_DIM)
        p = ca.SX.sym("p", len(WALL_PARAM_NAMES))
        prm = {n: p[k] for k, n in enumerate(WALL_PARAM_NAMES)}
        x1 = unicycle_step(x, u, prm["dt_s"])
        h_next = corridor_wall_barriers(x1, geo, prm)
        if not ca.depends_on(ca.vertcat(*h_next), u):  # relative degree 1 (discrete)
            raise ConfigError("corridor wall barrier does not depend on u at the next step")
        h_now = corridor_wall_barriers(x, geo, prm)
        zero = ca.DM.zeros(INPUT_DIM)
        outs = []
        for k in range(2):
            c = h_next[k] - (1.0 - prm["gamma"]) * h_now[k]
            c0 = ca.substitute(c, u, zero)
            outs += [h_now[k], c0, c - c0, ca.jacobian(c, u).T]
        z = ca.vertcat(x, geo, u)
        self.function = ca.Function("corridor_walls", [z, p], [ca.vertcat(*outs)], CSE)
        self.condition_function = ca.Function(
            "corridor_wall_cond",
            [x, geo, u, p],
            [ca.vertcat(*[h_next[k] - (1.0 - prm["gamma"]) * h_now[k] for k in range(2)])],
        )
        self._evaluator = _make_evaluator(self.function, backend)

    @property
    def backend(self) -> str:
        return self._evaluator.backend

    def evaluate(self, z: np.ndarray, params: np.ndarray) -> np.ndarray:
        """Wall terms ``(Q, 10)`` (WALL_OUT) for inputs ``z (Q, 12)``."""
        z = np.ascontiguousarray(z, dtype=np.float64)
        params = np.ascontiguousarray(params, dtype=np.float64)
        if z.ndim != 2 or z.shape[1] != WALL_IN:
            raise ConfigError(f"wall inputs have shape {z.shape}; expected (Q, {WALL_IN})")
        if z.shape[0] == 0:
            return np.zeros((0, len(WALL_OUT)))
        return self._evaluator(z, params)


_WALL_CACHE: dict[str, WallModel] = {}


def get_wall_model(backend: str = "auto") -> WallModel:
    """Shared, cached :class:`WallModel`."""
    if backend not in _WALL_CACHE:
        _WALL_CACHE[backend] = WallModel(backend)
    return _WALL_CACHE[backend]
