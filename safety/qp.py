"""The per-aircraft safety QP and its exact batched fast-path solver.

Problem (one per aircraft, all aircraft solved at once), u = (omega, a), slack s::

    minimise    w_omega (omega - omega_nom)^2 + w_a (a - a_nom)^2 + rho_1 s + rho_2 s^2
    subject to  G_k . u + c_k s >= lb_k        k = 1..K  (barrier rows; c_k = 1: soft
                                                through s, c_k = 0: hard)
                lo <= u <= hi                   (actuator and speed rows, hard)
                s >= 0

``lo``/``hi`` already combine |omega| <= omega_max, a_min <= a <= a_max and the speed
rows v_min <= v + dt a <= v_max (see :func:`safety.cbf_filter.input_box`). The linear
slack weight rho_1 makes the penalty exact: s = 0 whenever the soft rows can be met
with multipliers summing to at most rho_1.

Priority (:func:`solve_pass`, the filter's QP). Each aircraft's rows are of two levels,
separation (level 0) and airspace (level 1, :mod:`safety.constraint_rows`), solved
lexicographically in two stages of the problem above:

1. separation rows only, all soft: (u_1, s_1);
2. only where u_1 violates an airspace row: the separation rows hard at the level stage 1
   reached, G_k . u >= lb_k - s_1 (u_1 meets them), the airspace rows soft with their own
   slack s_a (same weights), started from u_1: (u_2, s_a).

Stage 2 cannot give up any separation that stage 1 kept, and keeps the airspace as well
as the separation allows (strict priority, no weight ratio); the airspace rows cost a
second QP only where they bind.

The rows G_k, lb_k come from the filter (:mod:`safety.constraint_rows`); here they are
data. Fast path (:func:`solve_batch`, and :func:`solve_pass` for the filter's SQP passes):
exact, one aircraft at a time in compiled (numba) scalar code, :func:`qp_one`. In scaled
coordinates y = sqrt(w) u the objective is a squared Euclidean distance.

1. y0 = clip(y_nom, lo, hi); if every row holds at y0 the answer is (u0, s = 0).
2. Otherwise, with s = 0: the optimum of a strictly convex QP in 2 variables is the
   projection of y_nom onto one constraint line or a vertex of two; enumerate all of them,
   keep the feasible one of least cost. It is optimal for the full problem iff the KKT
   multiplier of s >= 0, rho_1 - sum_k lambda_k, is >= 0.
3. Otherwise s > 0 at the optimum: the 3-variable problem (y, s), strictly convex
   (rho_2 > 0), is solved by a primal active-set method (working sets of <= 3 independent
   rows, each an equality-constrained QP solved through its KKT system) from a start that
   meets the hard rows (the clipped nominal, or u_1 in stage 2); it stops at the
   KKT point, i.e. the unique optimum. On an iteration cap or a singular working set
   (not met in the tests) it falls back to enumerating the active sets of 1..3 rows
   (least-cost feasible candidate, with exact subset-cost pruning), as it does where the
   start violates a hard row.

Every candidate of steps 2/3 is the exact optimum of an equality-constrained sub-problem;
the optimum of the QP is one of them, and no feasible point costs less, so the least-cost
feasible candidate is the optimum (no iteration, no tolerance other than the feasibility
check). The tests check the compiled path against a vectorised numpy transcription of
steps 1-3 (all candidates of step 3 enumerated).

Reference path: :class:`safety.qp_reference.ReferenceSolver`, the same problem as a
parameterised cvxpy problem.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from layered_atm import kernel_cache
from layered_atm.validation import ConfigError

kernel_cache.configure()

STATUS_NOMINAL = 0
"""No row binds: command is the (box-clipped) nominal."""
STATUS_SOLVED = 1
"""Barrier rows bind, met without slack."""
STATUS_SLACK = 2
"""Barrier rows relaxed (s > 0): infeasible without slack."""
STATUS_FALLBACK = 3
"""Numerical failure; box-feasible fallback returned (never NaN)."""
STATUS_EVADE = 4
"""Separation infeasible (filter): the brake-and-turn-away command of
:mod:`safety.cbf_filter` replaces the QP's."""
STATUS_INACTIVE = -1
"""Aircraft not active (filter_world): command returned unchanged."""

FEAS_TOL = 1e-9
SLACK_TOL = 1e-8


@dataclass
class QPBatch:
    """B independent QPs with up to K barrier rows (units: rad/s, m/s^2, rows dimensionless).

    ``G (B,K,2)``, ``lb (B,K)``, ``mask (B,K)`` (False = padding row), ``lo, hi (B,2)``,
    ``nominal (B,2)``, ``weights (2,)`` (w_omega, w_a > 0), slack weights rho_1, rho_2 > 0.
    """

    G: np.ndarray
    lb: np.ndarray
    mask: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    nominal: np.ndarray
    weights: np.ndarray
    slack_linear: float
    slack_quadratic: float
    soft: np.ndarray | None = None

    def soft_rows(self) -> np.ndarray:
        """``soft (B, K)``: rows that carry the slack (all of them where ``soft`` is None)."""
        return np.ones(self.lb.shape, dtype=bool) if self.soft is None else self.soft

    def validate(self) -> None:
        B = self.nominal.shape[0]
        K = self.G.shape[1] if self.G.ndim == 3 else -1
        shapes = {
            "G": (B, K, 2),
            "lb": (B, K),
            "mask": (B, K),
            "lo": (B, 2),
            "hi": (B, 2),
            "nominal": (B, 2),
            "soft": (B, K),
        }
        for name, shape in shapes.items():
            arr = getattr(self, name)
            if arr is None:
                continue
            if arr.shape != shape:
                raise ConfigError(f"QPBatch.{name} has shape {arr.shape}; expected {shape}")
            if name not in ("mask", "soft") and not np.all(np.isfinite(arr)):
                raise ConfigError(f"QPBatch.{name} contains NaN or infinite values")
        if np.any(self.lo > self.hi):
            raise ConfigError("QPBatch.lo must be <= QPBatch.hi")
        if self.weights.shape != (2,) or np.any(~(self.weights > 0)):
            raise ConfigError("QPBatch.weights must be two positive numbers")
        if not (self.slack_linear > 0 and self.slack_quadratic > 0):
            raise ConfigError("QPBatch slack weights must be > 0")


@dataclass
class QPSolution:
    """u (B,2) [rad/s, m/s^2], slack s (B,), status (B,) int, active rows (B,) int."""

    u: np.ndarray
    s: np.ndarray
    status: np.ndarray
    active: np.ndarray


# ----------------------------------------------------------------------------- compiled path
# One aircraft's QP (steps 1-3 of the module docstring) in scalar code: the same candidates
# in the same order as the numpy transcription of the tests, the same tolerances, first
# least-cost feasible candidate wins (np.argmin semantics). A candidate whose cost is not below the
# best so far is not checked for feasibility (it could not win anyway).


@njit(cache=True)
def _feasible2(An, bn, valid, R, y0, y1):  # pragma: no cover - compiled
    for r in range(R):
        if valid[r] and An[r, 0] * y0 + An[r, 1] * y1 < bn[r] - FEAS_TOL * (1.0 + abs(bn[r])):
            return False
    return True


@njit(cache=True)
def _feasible3(An, bn, R, z0, z1, z2):  # pragma: no cover - compiled
    if z2 < -FEAS_TOL:
        return False
    for r in range(R):
        if An[r, 0] * z0 + An[r, 1] * z1 + An[r, 2] * z2 < bn[r] - FEAS_TOL * (1.0 + abs(bn[r])):
            return False
    return True


@njit(cache=True)
def _solve_small(S, rhs, m, lam, M):  # pragma: no cover - compiled
    """Solve S lam = rhs (m <= 3) by Gaussian elimination with partial pivoting (as LAPACK
    getrf/getrs; M (3, 4) is scratch); returns det(S), lam only set if det != 0."""
    for i in range(m):
        for j in range(m):
            M[i, j] = S[i, j]
        M[i, 3] = rhs[i]
    det = 1.0
    for c in range(m):
        piv = c
        for r in range(c + 1, m):
            if abs(M[r, c]) > abs(M[piv, c]):
                piv = r
        if piv != c:
            det = -det
            for j in range(c, m):
                M[c, j], M[piv, j] = M[piv, j], M[c, j]
            M[c, 3], M[piv, 3] = M[piv, 3], M[c, 3]
        det *= M[c, c]
        if M[c, c] == 0.0:
            return 0.0
        for r in range(c + 1, m):
            f = M[r, c] / M[c, c]
            for j in range(c + 1, m):
                M[r, j] -= f * M[c, j]
            M[r, 3] -= f * M[c, 3]
    for i in range(m - 1, -1, -1):
        acc = M[i, 3]
        for j in range(i + 1, m):
            acc -= M[i, j] * lam[j]
        lam[i] = acc / M[i, i]
    return det


@njit(cache=True)
def _eq_candidate(
    An, bn, idx, m, zf, hv, yn0, yn1, rho1, rho2, S, rhs, lam, M, zc
):  # pragma: no cover - compiled
    """Optimum of the step-3 objective with rows ``idx[:m]`` active (KKT system
    S lam = b - A z_free, S = A H^-1 A^T); writes it to ``zc`` and returns its cost
    (inf if |det S| <= 1e-12)."""
    for i in range(m):
        ri = idx[i]
        for j in range(m):
            rj = idx[j]
            S[i, j] = (
                An[ri, 0] * hv[0] * An[rj, 0]
                + An[ri, 1] * hv[1] * An[rj, 1]
                + An[ri, 2] * hv[2] * An[rj, 2]
            )
        rhs[i] = bn[ri] - (An[ri, 0] * zf[0] + An[ri, 1] * zf[1] + An[ri, 2] * zf[2])
    det = _solve_small(S, rhs, m, lam, M)
    if not abs(det) > 1e-12:
        return np.inf
    for c in range(3):
        acc = 0.0
        for i in range(m):
            acc += An[idx[i], c] * lam[i]
        zc[c] = zf[c] + hv[c] * acc
    return (zc[0] - yn0) ** 2 + (zc[1] - yn1) ** 2 + rho1 * zc[2] + rho2 * zc[2] ** 2


@njit(cache=True)
def _step3_enumerate(An3, bn3, R, zf, hv, yn0, yn1, rho1, rho2):  # pragma: no cover - compiled
    """Step 3 by enumeration of the active sets of 1..3 rows (singles, pairs, triples in
    itertools.combinations order, first least-cost feasible candidate). Exact pruning: the
    optimum on an active set costs at least as much as on any of its subsets, so a set
    whose subsets already reach the best feasible cost is not solved."""
    idx = np.empty(3, dtype=np.int64)
    S = np.empty((3, 3))
    rhs = np.empty(3)
    lam = np.empty(3)
    M = np.empty((3, 4))
    zc = np.empty(3)
    c1 = np.empty(R)
    c2 = np.empty((R, R))
    best = np.inf
    bz0 = 0.0
    bz1 = 0.0
    bz2 = 0.0
    found = False
    for p in range(R):
        idx[0] = p
        c1[p] = _eq_candidate(An3, bn3, idx, 1, zf, hv, yn0, yn1, rho1, rho2, S, rhs, lam, M, zc)
        if c1[p] < best and _feasible3(An3, bn3, R, zc[0], zc[1], zc[2]):
            best, bz0, bz1, bz2, found = c1[p], zc[0], zc[1], zc[2], True
    for p in range(R):
        for q in range(p + 1, R):
            bound = max(c1[p], c1[q])
            c2[p, q] = bound
            if not bound < best:
                continue
            idx[0], idx[1] = p, q
            cost = _eq_candidate(An3, bn3, idx, 2, zf, hv, yn0, yn1, rho1, rho2, S, rhs, lam, M, zc)
            if cost < np.inf:
                c2[p, q] = cost
            if cost < best and _feasible3(An3, bn3, R, zc[0], zc[1], zc[2]):
                best, bz0, bz1, bz2, found = cost, zc[0], zc[1], zc[2], True
    for p in range(R):
        for q in range(p + 1, R):
            for t in range(q + 1, R):
                if not max(c2[p, q], c2[p, t], c2[q, t]) < best:
                    continue
                idx[0], idx[1], idx[2] = p, q, t
                cost = _eq_candidate(
                    An3, bn3, idx, 3, zf, hv, yn0, yn1, rho1, rho2, S, rhs, lam, M, zc
                )
                if cost < best and _feasible3(An3, bn3, R, zc[0], zc[1], zc[2]):
                    best, bz0, bz1, bz2, found = cost, zc[0], zc[1], zc[2], True
    return found, bz0, bz1, bz2


@njit(cache=True)
def _step3_active_set(
    An3, bn3, R, A, b, zf, hv, yn0, yn1, rho1, rho2, ys0, ys1
):  # pragma: no cover - compiled
    """Step 3 by a primal active-set method (exact: it ends at a KKT point of the strictly
    convex problem, i.e. its unique optimum). Start: y = (ys0, ys1) (inside the box), s =
    largest soft-row violation there; found = False at once if a hard row is violated
    there (no feasible start). Each iteration solves the equality-constrained
    problem on the working set W (|W| <= 3, independent rows), steps towards it until a
    row blocks (added to W) or, at the sub-problem optimum, drops the row with the most
    negative multiplier; all multipliers >= 0 is optimal. Returns found = False (caller
    enumerates) on an iteration cap, a singular working set or a final infeasibility."""
    RR = R + 1  # rows 0..R-1 and s >= 0
    z = np.empty(3)
    z[0] = ys0
    z[1] = ys1
    sv = 0.0
    for r in range(R):
        gap = b[r] - (A[r, 0] * z[0] + A[r, 1] * z[1])
        if A[r, 2] != 0.0:
            sv = max(sv, gap)
        elif gap > FEAS_TOL * (1.0 + abs(b[r])):
            return False, 0.0, 0.0, 0.0
    z[2] = sv
    W = np.empty(3, dtype=np.int64)
    inW = np.zeros(RR, dtype=np.bool_)
    m = 0
    S = np.empty((3, 3))
    rhs = np.empty(3)
    lam = np.zeros(3)
    M = np.empty((3, 4))
    zc = np.empty(3)
    for _ in range(60):
        if m == 0:
            zc[0], zc[1], zc[2] = zf[0], zf[1], zf[2]
        else:
            cost = _eq_candidate(An3, bn3, W, m, zf, hv, yn0, yn1, rho1, rho2, S, rhs, lam, M, zc)
            if cost == np.inf:
                return False, 0.0, 0.0, 0.0
        p0, p1, p2 = zc[0] - z[0], zc[1] - z[1], zc[2] - z[2]
        scale = 1.0 + abs(z[0]) + abs(z[1]) + abs(z[2])
        if abs(p0) + abs(p1) + abs(p2) <= 1e-13 * scale:
            # at the optimum of the working set: check the multipliers
            worst = -1
            lmin = -1e-10
            for i in range(m):
                if lam[i] < lmin:
                    lmin, worst = lam[i], i
            if worst < 0:
                z[0], z[1], z[2] = zc[0], zc[1], zc[2]
                if _feasible3(An3, bn3, R, z[0], z[1], z[2]):
                    return True, z[0], z[1], z[2]
                return False, 0.0, 0.0, 0.0
            inW[W[worst]] = False
            for i in range(worst, m - 1):
                W[i] = W[i + 1]
            m -= 1
            continue
        alpha = 1.0
        block = -1
        for r in range(RR):
            if inW[r]:
                continue
            ap = An3[r, 0] * p0 + An3[r, 1] * p1 + An3[r, 2] * p2
            if ap < 0.0:
                dist = (bn3[r] - (An3[r, 0] * z[0] + An3[r, 1] * z[1] + An3[r, 2] * z[2])) / ap
                if dist < alpha:
                    alpha, block = max(dist, 0.0), r
        if block < 0:
            z[0], z[1], z[2] = zc[0], zc[1], zc[2]
        else:
            z[0] += alpha * p0
            z[1] += alpha * p1
            z[2] += alpha * p2
            if m == 3:
                return False, 0.0, 0.0, 0.0
            W[m] = block
            inW[block] = True
            m += 1
    return False, 0.0, 0.0, 0.0


@njit(cache=True)
def qp_one(
    G, lb, soft, k, lo0, lo1, hi0, hi1, nom0, nom1, st0, st1, sw0, sw1, rho1, rho2
):  # pragma: no cover - compiled
    """One QP with barrier rows ``G[:k], lb[:k]``, row r soft (it carries the slack) where
    ``soft[r]``, hard otherwise; ``(st0, st1)`` the start of the step-3 active-set method
    (it needs a point that meets the hard rows; without one, step 3 enumerates). Returns
    (u0, u1, s, status, active)."""
    # step 1: clipped nominal
    u0 = min(max(nom0, lo0), hi0)
    u1 = min(max(nom1, lo1), hi1)
    need = False
    for r in range(k):
        if G[r, 0] * u0 + G[r, 1] * u1 < lb[r] - FEAS_TOL:
            need = True
            break
    s = 0.0
    status = STATUS_NOMINAL
    if need:
        R = k + 4
        A = np.zeros((R, 3))
        b = np.empty(R)
        for r in range(k):
            A[r, 0] = G[r, 0] / sw0
            A[r, 1] = G[r, 1] / sw1
            A[r, 2] = 1.0 if soft[r] else 0.0
            b[r] = lb[r]
        A[k, 0] = 1.0
        A[k + 1, 0] = -1.0
        A[k + 2, 1] = 1.0
        A[k + 3, 1] = -1.0
        b[k], b[k + 1] = lo0 * sw0, -hi0 * sw0
        b[k + 2], b[k + 3] = lo1 * sw1, -hi1 * sw1
        yn0 = nom0 * sw0
        yn1 = nom1 * sw1
        # ---- step 2: s = 0, singles and vertices in 2-D
        An = np.empty((R, 2))
        bn = np.empty(R)
        nz = np.empty(R)
        valid = np.empty(R, dtype=np.bool_)
        dead = False
        for r in range(R):
            nrm = math.sqrt(A[r, 0] * A[r, 0] + A[r, 1] * A[r, 1])
            valid[r] = nrm > 1e-12
            if not valid[r] and b[r] > FEAS_TOL:
                dead = True
            nz[r] = nrm if valid[r] else 1.0
            An[r, 0] = A[r, 0] / nz[r]
            An[r, 1] = A[r, 1] / nz[r]
            bn[r] = b[r] / nz[r]
        best = np.inf
        by0 = 0.0
        by1 = 0.0
        bp = -1
        bq = -1
        bdet = 1.0
        for r in range(R):
            if not valid[r]:
                continue
            res = bn[r] - (An[r, 0] * yn0 + An[r, 1] * yn1)
            y0 = yn0 + An[r, 0] * res
            y1 = yn1 + An[r, 1] * res
            cost = (y0 - yn0) ** 2 + (y1 - yn1) ** 2
            if cost < best and _feasible2(An, bn, valid, R, y0, y1):
                best, by0, by1, bp, bq = cost, y0, y1, r, -1
        for p in range(R):
            if not valid[p]:
                continue
            for q in range(p + 1, R):
                if not valid[q]:
                    continue
                det = An[p, 0] * An[q, 1] - An[p, 1] * An[q, 0]
                if not abs(det) > 1e-10:
                    continue
                y0 = (bn[p] * An[q, 1] - bn[q] * An[p, 1]) / det
                y1 = (An[p, 0] * bn[q] - An[q, 0] * bn[p]) / det
                cost = (y0 - yn0) ** 2 + (y1 - yn1) ** 2
                if cost < best and _feasible2(An, bn, valid, R, y0, y1):
                    best, by0, by1, bp, bq, bdet = cost, y0, y1, p, q, det
        ok2 = False
        if bp >= 0 and not dead:
            gx = 2.0 * (by0 - yn0)
            gy = 2.0 * (by1 - yn1)
            lam_sum = 0.0
            if bq < 0:
                if bp < k and soft[bp]:
                    lam_sum = (gx * An[bp, 0] + gy * An[bp, 1]) / nz[bp]
            else:
                if bp < k and soft[bp]:
                    lam_sum += (gx * An[bq, 1] - gy * An[bq, 0]) / bdet / nz[bp]
                if bq < k and soft[bq]:
                    lam_sum += (An[bp, 0] * gy - An[bp, 1] * gx) / bdet / nz[bq]
            ok2 = lam_sum <= rho1 * (1.0 + 1e-9)
        if ok2:
            u0 = by0 / sw0
            u1 = by1 / sw1
            status = STATUS_SOLVED
        else:
            # ---- step 3: s free (3-D problem); rows normalised, plus s >= 0 as row R
            h2 = 0.5 / rho2
            zf = np.array((yn0, yn1, -h2 * rho1))
            hv = np.array((0.5, 0.5, h2))
            An3 = np.zeros((R + 1, 3))
            bn3 = np.zeros(R + 1)
            for r in range(R):
                nrm = math.sqrt(A[r, 0] ** 2 + A[r, 1] ** 2 + A[r, 2] ** 2)
                if not nrm > 1e-12:  # a hard row free of u: no constraint on (y, s)
                    continue
                An3[r, 0] = A[r, 0] / nrm
                An3[r, 1] = A[r, 1] / nrm
                An3[r, 2] = A[r, 2] / nrm
                bn3[r] = b[r] / nrm
            An3[R, 2] = 1.0
            found, bz0, bz1, bz2 = _step3_active_set(
                An3,
                bn3,
                R,
                A,
                b,
                zf,
                hv,
                yn0,
                yn1,
                rho1,
                rho2,
                st0 * sw0,
                st1 * sw1,
            )
            if not found:
                found, bz0, bz1, bz2 = _step3_enumerate(An3, bn3, R, zf, hv, yn0, yn1, rho1, rho2)
            if found:
                u0 = bz0 / sw0
                u1 = bz1 / sw1
                s = max(bz2, 0.0)
                status = STATUS_SLACK if s > SLACK_TOL else STATUS_SOLVED
            else:  # numerical failure only: the start, slack = largest soft-row violation
                u0, u1 = st0, st1
                for r in range(k):
                    if soft[r]:
                        s = max(s, lb[r] - (G[r, 0] * u0 + G[r, 1] * u1))
                status = STATUS_FALLBACK
            u0 = min(max(u0, lo0), hi0)
            u1 = min(max(u1, lo1), hi1)
    active = 0
    for r in range(k):
        sr = s if soft[r] else 0.0
        if abs(G[r, 0] * u0 + G[r, 1] * u1 + sr - lb[r]) <= 1e-7 * (1.0 + abs(lb[r])):
            active += 1
    return u0, u1, s, status, active


@njit(cache=True)
def solve_pass(
    work, G, lb, level, mask, lo, hi, nominal, sw, rho1, rho2, first, u, s, s_air, status, active
):  # pragma: no cover - compiled
    """Solve W lexicographic QPs (module docstring, "Priority") into an iterate (units as
    :class:`QPBatch`; ``sw = sqrt(weights)``).

    QP ``w`` has the rows ``G[w, k], lb[w, k]`` where ``mask[w, k]`` (``G (W, K, 2)``),
    separation rows where ``level[w, k] == 0``, airspace rows where it is 1, and the box and
    nominal of entry ``b = work[w]`` (``lo[b], hi[b], nominal[b]``). Stage 1 (separation
    rows, :func:`qp_one`) gives (u_1, s_1); where u_1 violates an airspace row, stage 2
    keeps the separation rows hard at the level stage 1 reached (lb - s_1) and softens the
    airspace rows by their own slack s_a, from the start u_1. The solution is written into
    ``u[b], s[b]`` (s_1), ``s_air[b]`` (s_a), ``status[b]`` (stage 1's; solved where only
    stage 2 moved the command) and ``active[b]`` (rows of either level that bind) when
    ``first``, and otherwise only where its status is not :data:`STATUS_NOMINAL` (a QP
    whose nominal already meets every row leaves the entry as it was). Returns ``moved
    (W,)``: status != nominal.
    """
    W, K = lb.shape
    moved = np.zeros(W, dtype=np.bool_)
    Gw = np.empty((max(K, 1), 2))
    lbw = np.empty(max(K, 1))
    lev = np.empty(max(K, 1), dtype=np.int64)
    soft = np.ones(max(K, 1), dtype=np.bool_)
    soft2 = np.empty(max(K, 1), dtype=np.bool_)
    lb2 = np.empty(max(K, 1))
    for w in range(W):
        b = work[w]
        k0 = 0
        for r in range(K):  # separation rows first, then the airspace rows
            if mask[w, r] and level[w, r] == 0:
                Gw[k0, 0], Gw[k0, 1], lbw[k0], lev[k0] = G[w, r, 0], G[w, r, 1], lb[w, r], 0
                k0 += 1
        k = k0
        for r in range(K):
            if mask[w, r] and level[w, r] != 0:
                Gw[k, 0], Gw[k, 1], lbw[k], lev[k] = G[w, r, 0], G[w, r, 1], lb[w, r], 1
                k += 1
        c0 = min(max(nominal[b, 0], lo[b, 0]), hi[b, 0])
        c1 = min(max(nominal[b, 1], lo[b, 1]), hi[b, 1])
        r0, r1, rs, rst, _ = qp_one(
            Gw, lbw, soft, k0, lo[b, 0], lo[b, 1], hi[b, 0], hi[b, 1],
            nominal[b, 0], nominal[b, 1], c0, c1, sw[0], sw[1], rho1, rho2,
        )  # fmt: skip
        sa = 0.0
        need = False
        for r in range(k0, k):
            if Gw[r, 0] * r0 + Gw[r, 1] * r1 < lbw[r] - FEAS_TOL:
                need = True
        if need:
            for r in range(k):
                soft2[r] = lev[r] != 0
                lb2[r] = lbw[r] if soft2[r] else lbw[r] - rs
            q0, q1, qs, qst, _ = qp_one(
                Gw, lb2, soft2, k, lo[b, 0], lo[b, 1], hi[b, 0], hi[b, 1],
                nominal[b, 0], nominal[b, 1], r0, r1, sw[0], sw[1], rho1, rho2,
            )  # fmt: skip
            if qst != STATUS_FALLBACK:
                r0, r1, sa = q0, q1, qs
                if rst == STATUS_NOMINAL and qst != STATUS_NOMINAL:
                    rst = STATUS_SOLVED
            else:  # numerical failure only: stage 1's command
                for r in range(k0, k):
                    sa = max(sa, lbw[r] - (Gw[r, 0] * r0 + Gw[r, 1] * r1))
        ra = 0
        for r in range(k):
            sr = rs if r < k0 else sa
            if abs(Gw[r, 0] * r0 + Gw[r, 1] * r1 + sr - lbw[r]) <= 1e-7 * (1.0 + abs(lbw[r])):
                ra += 1
        if first or rst != STATUS_NOMINAL:
            u[b, 0], u[b, 1], s[b], s_air[b], status[b], active[b] = r0, r1, rs, sa, rst, ra
        moved[w] = rst != STATUS_NOMINAL
    return moved


@njit(cache=True)
def _solve_each(
    G, lb, soft, mask, lo, hi, nominal, sw, rho1, rho2, u, s, status, active
):  # pragma: no cover - compiled
    """:func:`qp_one` for every QP of a :class:`QPBatch` (start: the clipped nominal)."""
    B, K = lb.shape
    Gw = np.empty((max(K, 1), 2))
    lbw = np.empty(max(K, 1))
    sf = np.empty(max(K, 1), dtype=np.bool_)
    for b in range(B):
        k = 0
        for r in range(K):
            if mask[b, r]:
                Gw[k, 0], Gw[k, 1], lbw[k], sf[k] = G[b, r, 0], G[b, r, 1], lb[b, r], soft[b, r]
                k += 1
        c0 = min(max(nominal[b, 0], lo[b, 0]), hi[b, 0])
        c1 = min(max(nominal[b, 1], lo[b, 1]), hi[b, 1])
        u[b, 0], u[b, 1], s[b], status[b], active[b] = qp_one(
            Gw, lbw, sf, k, lo[b, 0], lo[b, 1], hi[b, 0], hi[b, 1],
            nominal[b, 0], nominal[b, 1], c0, c1, sw[0], sw[1], rho1, rho2,
        )  # fmt: skip


def solve_batch(p: QPBatch) -> QPSolution:
    """Exact solve of all QPs (module docstring, steps 1-3), compiled, one aircraft at a time."""
    B, K = p.lb.shape
    u = np.empty((B, 2))
    s = np.empty(B)
    status = np.empty(B, dtype=np.int64)
    active = np.empty(B, dtype=np.int64)
    _solve_each(
        np.ascontiguousarray(p.G, dtype=np.float64).reshape((B, K, 2)),
        np.ascontiguousarray(p.lb, dtype=np.float64),
        np.ascontiguousarray(p.soft_rows(), dtype=bool),
        np.ascontiguousarray(p.mask, dtype=bool),
        np.ascontiguousarray(p.lo, dtype=np.float64),
        np.ascontiguousarray(p.hi, dtype=np.float64),
        np.ascontiguousarray(p.nominal, dtype=np.float64),
        np.sqrt(np.asarray(p.weights, dtype=np.float64)),
        float(p.slack_linear),
        float(p.slack_quadratic),
        u,
        s,
        status,
        active,
    )
    return QPSolution(u, s, status, active)
