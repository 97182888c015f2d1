"""The per-aircraft safety QP and its two solvers (exact batched fast path, cvxpy reference).

Problem (one per aircraft, all aircraft solved at once), u = (omega, a), slack s::

    minimise    w_omega (omega - omega_nom)^2 + w_a (a - a_nom)^2 + rho_1 s + rho_2 s^2
    subject to  G_k . u + s >= lb_k            k = 1..K  (barrier rows, soft through s)
                lo <= u <= hi                   (actuator and speed rows, hard)
                s >= 0

``lo``/``hi`` already combine |omega| <= omega_max, a_min <= a <= a_max and the speed
rows v_min <= v + dt a <= v_max (see :func:`safety.cbf_filter.input_box`). The linear
slack weight rho_1 makes the penalty exact: s = 0 whenever the barrier rows can be met
with multipliers summing to at most rho_1.

Fast path (:func:`solve_batch`): exact active-set enumeration, vectorised over aircraft.
In scaled coordinates y = sqrt(w) u the objective is a squared Euclidean distance.

1. y0 = clip(y_nom, lo, hi); if every row holds at y0 the answer is (u0, s = 0).
2. Otherwise, with s = 0: the optimum of a strictly convex QP in 2 variables is the
   projection of y_nom onto one constraint line or a vertex of two; enumerate all of them,
   keep the feasible one of least cost. It is optimal for the full problem iff the KKT
   multiplier of s >= 0, rho_1 - sum_k lambda_k, is >= 0.
3. Otherwise s > 0 at the optimum: enumerate active sets of 1..3 rows of the
   3-variable problem (equality-constrained QP by its KKT system), keep the feasible
   candidate (s >= 0 included) of least cost.

Every candidate is the exact optimum of an equality-constrained sub-problem; the optimum
of the QP is one of them, and no feasible point costs less, so the least-cost feasible
candidate is the optimum (no iteration, no tolerance other than the feasibility check).

Reference path (:class:`ReferenceSolver`): the same problem as a parameterised cvxpy
problem (compiled once per row count, DPP) solved by OSQP at tight tolerances.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass

import numpy as np

from layered_atm.validation import ConfigError

STATUS_NOMINAL = 0
"""No row binds: command is the (box-clipped) nominal."""
STATUS_SOLVED = 1
"""Barrier rows bind, met without slack."""
STATUS_SLACK = 2
"""Barrier rows relaxed (s > 0): infeasible without slack."""
STATUS_FALLBACK = 3
"""Numerical failure; box-feasible fallback returned (never NaN)."""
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

    def validate(self) -> None:
        B = self.nominal.shape[0]
        K = self.G.shape[1] if self.G.ndim == 3 else -1
        shapes = {"G": (B, K, 2), "lb": (B, K), "mask": (B, K), "lo": (B, 2), "hi": (B, 2),
                  "nominal": (B, 2)}
        for name, shape in shapes.items():
            arr = getattr(self, name)
            if arr.shape != shape:
                raise ConfigError(f"QPBatch.{name} has shape {arr.shape}; expected {shape}")
            if name != "mask" and not np.all(np.isfinite(arr)):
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


def _rows(p: QPBatch, sw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All rows as A y + c s >= b in scaled coordinates: (A, c, b, valid), K barrier + 4 box."""
    B, K = p.lb.shape
    A = np.zeros((B, K + 4, 2))
    A[:, :K] = p.G / sw
    A[:, K, 0], A[:, K + 1, 0], A[:, K + 2, 1], A[:, K + 3, 1] = 1.0, -1.0, 1.0, -1.0
    b = np.empty((B, K + 4))
    b[:, :K] = p.lb
    b[:, K], b[:, K + 1] = p.lo[:, 0] * sw[0], -p.hi[:, 0] * sw[0]
    b[:, K + 2], b[:, K + 3] = p.lo[:, 1] * sw[1], -p.hi[:, 1] * sw[1]
    c = np.zeros(K + 4)
    c[:K] = 1.0
    valid = np.ones((B, K + 4), dtype=bool)
    valid[:, :K] = p.mask
    return A, c, b, valid


_PAIRS: dict[int, np.ndarray] = {}
_TRIPLES: dict[int, np.ndarray] = {}


def _combos(n: int, k: int) -> np.ndarray:
    cache = _PAIRS if k == 2 else _TRIPLES
    if n not in cache:
        cache[n] = np.array(list(itertools.combinations(range(n), k)), dtype=np.intp).reshape(-1, k)
    return cache[n]


def solve_batch(p: QPBatch) -> QPSolution:
    """Exact batched solve of all QPs (module docstring, steps 1-3)."""
    B, K = p.lb.shape
    sw = np.sqrt(p.weights)
    u = np.clip(p.nominal, p.lo, p.hi)
    s = np.zeros(B)
    status = np.full(B, STATUS_NOMINAL, dtype=np.int64)
    active = np.zeros(B, dtype=np.int64)
    if B == 0:
        return QPSolution(u, s, status, active)
    viol = (np.einsum("bkj,bj->bk", p.G, u) < p.lb - FEAS_TOL) & p.mask
    todo = np.flatnonzero(viol.any(axis=1))
    if todo.size == 0:
        return QPSolution(u, s, status, active)
    # drop row columns that are padding for every aircraft left (smaller enumeration)
    cols = np.flatnonzero(p.mask[todo].any(axis=0))
    p = QPBatch(p.G[:, cols], p.lb[:, cols], p.mask[:, cols], p.lo, p.hi, p.nominal,
                p.weights, p.slack_linear, p.slack_quadratic)
    sub = QPBatch(p.G[todo], p.lb[todo], p.mask[todo], p.lo[todo], p.hi[todo],
                  p.nominal[todo], p.weights, p.slack_linear, p.slack_quadratic)
    u2, ok2 = _solve_no_slack(sub, sw)
    u[todo[ok2]] = u2[ok2]
    status[todo[ok2]] = STATUS_SOLVED
    rest = todo[~ok2]
    if rest.size:
        sub3 = QPBatch(p.G[rest], p.lb[rest], p.mask[rest], p.lo[rest], p.hi[rest],
                       p.nominal[rest], p.weights, p.slack_linear, p.slack_quadratic)
        u3, s3, ok3 = _solve_with_slack(sub3, sw)
        u[rest] = u3
        s[rest] = s3
        status[rest] = np.where(ok3, np.where(s3 > SLACK_TOL, STATUS_SLACK, STATUS_SOLVED),
                                STATUS_FALLBACK)
    g_u = np.einsum("bkj,bj->bk", p.G, u) + s[:, None]
    scale = 1.0 + np.abs(p.lb)
    active[:] = ((np.abs(g_u - p.lb) <= 1e-7 * scale) & p.mask).sum(axis=1)
    return QPSolution(u, s, status, active)


def _solve_no_slack(p: QPBatch, sw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step 2: s = 0. Returns u (B,2) and ok (B,) = feasible and rho_1 test passed."""
    A, _, b, valid = _rows(p, sw)
    B, R = b.shape
    yn = p.nominal * sw
    norm = np.linalg.norm(A, axis=2)
    # a row with no u-dependence is either always met or (b > 0) needs slack
    dead = valid & (norm <= 1e-12) & (b > FEAS_TOL)
    valid = valid & (norm > 1e-12)
    nz = np.where(norm > 1e-12, norm, 1.0)
    An = A / nz[..., None]
    bn = b / nz
    # singles: projection of y_nom onto each line
    res = bn - np.einsum("brj,bj->br", An, yn)
    y1 = yn[:, None, :] + An * res[..., None]  # (B,R,2)
    # pairs: vertices
    pr = _combos(R, 2)
    a_p, a_q = An[:, pr[:, 0]], An[:, pr[:, 1]]
    b_p, b_q = bn[:, pr[:, 0]], bn[:, pr[:, 1]]
    det = a_p[..., 0] * a_q[..., 1] - a_p[..., 1] * a_q[..., 0]
    ok_det = np.abs(det) > 1e-10
    det_s = np.where(ok_det, det, 1.0)
    y2 = np.stack(((b_p * a_q[..., 1] - b_q * a_p[..., 1]) / det_s,
                   (a_p[..., 0] * b_q - a_q[..., 0] * b_p) / det_s), axis=-1)
    cand = np.concatenate((y1, y2), axis=1)  # (B, C, 2)
    cvalid = np.concatenate((valid, ok_det & valid[:, pr[:, 0]] & valid[:, pr[:, 1]]), axis=1)
    lhs = np.einsum("brj,bcj->bcr", An, cand)
    feas = ((lhs >= bn[:, None, :] - FEAS_TOL * (1.0 + np.abs(bn[:, None, :])))
            | ~valid[:, None, :]).all(axis=2) & cvalid
    cost = np.where(feas, ((cand - yn[:, None, :]) ** 2).sum(axis=2), np.inf)
    best = np.argmin(cost, axis=1)
    found = np.isfinite(cost[np.arange(B), best])
    y = cand[np.arange(B), best]
    # multipliers of the barrier rows of the chosen candidate: grad J = sum lambda a_n
    gradj = 2.0 * (y - yn)
    K = p.lb.shape[1]
    lam_sum = np.zeros(B)
    single = best < R
    idx = np.flatnonzero(single)
    if idx.size:
        r = best[idx]
        lam = np.einsum("bj,bj->b", gradj[idx], An[idx, r])
        lam_sum[idx] = np.where(r < K, lam / nz[idx, r], 0.0)
    idx = np.flatnonzero(~single)
    if idx.size:
        k = best[idx] - R
        rp, rq = pr[k, 0], pr[k, 1]
        ap, aq = An[idx, rp], An[idx, rq]
        d = det_s[idx, k]
        gx, gy = gradj[idx, 0], gradj[idx, 1]
        lp = (gx * aq[:, 1] - gy * aq[:, 0]) / d
        lq = (ap[:, 0] * gy - ap[:, 1] * gx) / d
        lam_sum[idx] = (np.where(rp < K, lp / nz[idx, rp], 0.0)
                        + np.where(rq < K, lq / nz[idx, rq], 0.0))
    ok = found & (lam_sum <= p.slack_linear * (1.0 + 1e-9)) & ~dead.any(axis=1)
    return y / sw, ok


def _solve_with_slack(p: QPBatch, sw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step 3: s > 0 free. Enumerate 1..3 active rows of the 3-variable problem."""
    A2, c, b, valid = _rows(p, sw)
    B, R = b.shape
    A = np.concatenate((A2, np.broadcast_to(c, (B, R))[..., None]), axis=2)  # (B,R,3)
    hinv = np.array([0.5, 0.5, 0.5 / p.slack_quadratic])
    q = np.concatenate((-2.0 * p.nominal * sw, np.full((B, 1), p.slack_linear)), axis=1)
    z_free = -hinv * q  # unconstrained minimiser
    rn = np.linalg.norm(A, axis=2)
    valid = valid & (rn > 1e-12)
    rn = np.where(rn > 1e-12, rn, 1.0)
    An, bn = A / rn[..., None], b / rn
    cands, cvalid = [], []
    for m in (1, 2, 3):
        idx = np.arange(R)[:, None] if m == 1 else _combos(R, m)
        Aa = An[:, idx]  # (B, C, m, 3)
        ba = bn[:, idx]
        S = np.einsum("bcij,j,bckj->bcik", Aa, hinv, Aa)
        rhs = ba - np.einsum("bcij,bj->bci", Aa, z_free)
        detS = np.linalg.det(S)
        ok = (np.abs(detS) > 1e-12) & valid[:, idx].all(axis=2)
        S_safe = np.where(ok[..., None, None], S, np.eye(m))
        lam = np.linalg.solve(S_safe, rhs[..., None])[..., 0]
        z = z_free[:, None, :] + hinv * np.einsum("bcij,bci->bcj", Aa, lam)
        cands.append(z)
        cvalid.append(ok)
    cand = np.concatenate(cands, axis=1)
    cval = np.concatenate(cvalid, axis=1)
    lhs = np.einsum("brj,bcj->bcr", An, cand)
    feas = ((lhs >= bn[:, None, :] - FEAS_TOL * (1.0 + np.abs(bn[:, None, :])))
            | ~valid[:, None, :]).all(axis=2) & cval & (cand[..., 2] >= -FEAS_TOL)
    y_n = p.nominal * sw
    cost = ((cand[..., :2] - y_n[:, None, :]) ** 2).sum(axis=2) + p.slack_linear * cand[..., 2] \
        + p.slack_quadratic * cand[..., 2] ** 2
    cost = np.where(feas, cost, np.inf)
    best = np.argmin(cost, axis=1)
    ok = np.isfinite(cost[np.arange(B), best])
    z = cand[np.arange(B), best]
    u = z[:, :2] / sw
    s = np.maximum(z[:, 2], 0.0)
    # fallback (numerical failure only): box-clipped nominal, slack = largest violation
    if not ok.all():
        bad = ~ok
        u_fb = np.clip(p.nominal[bad], p.lo[bad], p.hi[bad])
        gap = np.where(p.mask[bad], p.lb[bad] - np.einsum("bkj,bj->bk", p.G[bad], u_fb), 0.0)
        u[bad] = u_fb
        s[bad] = np.maximum(gap.max(axis=1), 0.0)
    u = np.clip(u, p.lo, p.hi)
    return u, s, ok


class ReferenceSolver:
    """Parameterised cvxpy problem (OSQP backend), compiled once per row count K."""

    def __init__(self, weights: np.ndarray, slack_linear: float, slack_quadratic: float,
                 eps: float = 1e-9) -> None:
        self.weights = np.asarray(weights, dtype=np.float64)
        self.slack_linear = float(slack_linear)
        self.slack_quadratic = float(slack_quadratic)
        self.eps = eps
        self._problems: dict[int, tuple] = {}
        self.n_osqp = 0
        """Solves answered by OSQP (polished)."""
        self.n_fallback = 0
        """Solves OSQP did not finish (max iterations / unpolished), re-solved by Clarabel."""

    def _problem(self, K: int) -> tuple:
        if K in self._problems:
            return self._problems[K]
        import cvxpy as cp

        # scaled coordinates y = sqrt(w) u (objective |y - y_nom|^2): same problem, better
        # conditioned for OSQP; the parameters carry the scaling.
        y = cp.Variable(2)
        s = cp.Variable(nonneg=True)
        G = cp.Parameter((max(K, 1), 2))
        lb = cp.Parameter(max(K, 1))
        lo = cp.Parameter(2)
        hi = cp.Parameter(2)
        nom = cp.Parameter(2)
        obj = (cp.sum_squares(y - nom) + self.slack_linear * s
               + self.slack_quadratic * cp.square(s))
        cons = [G @ y + s >= lb, y >= lo, y <= hi]
        prob = cp.Problem(cp.Minimize(obj), cons)
        u = y
        self._problems[K] = (prob, u, s, G, lb, lo, hi, nom)
        return self._problems[K]

    def _solve_one(self, prob, u) -> bool:
        """OSQP at tight tolerances with polishing; if OSQP does not report an optimal
        (polished) solution, the same compiled problem is re-solved with Clarabel."""
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "solution may be inaccurate": handled below
                prob.solve(solver="OSQP", warm_start=False, eps_abs=self.eps,
                           eps_rel=self.eps, max_iter=20000, polishing=True)
            info = prob.solver_stats.extra_stats.info
            if prob.status == "optimal" and info.status_polish == 1:
                self.n_osqp += 1
                return True
        except Exception:  # noqa: BLE001 - fall through to the second solver
            pass
        self.n_fallback += 1
        try:
            prob.solve(solver="CLARABEL", tol_gap_abs=1e-11, tol_gap_rel=1e-11,
                       tol_feas=1e-11)
        except Exception:  # noqa: BLE001 - a failed reference solve is reported, not raised
            return False
        return u.value is not None and bool(np.all(np.isfinite(u.value)))

    def solve(self, p: QPBatch) -> QPSolution:
        """Solve the B problems one after another (same rows as the fast path)."""
        B, K = p.lb.shape
        prob, u, s, G, lb, lo, hi, nom = self._problem(K)
        sw = np.sqrt(self.weights)
        out_u = np.zeros((B, 2))
        out_s = np.zeros(B)
        status = np.zeros(B, dtype=np.int64)
        u0 = np.clip(p.nominal, p.lo, p.hi)
        nominal_ok = ((np.einsum("bkj,bj->bk", p.G, u0) >= p.lb - FEAS_TOL) | ~p.mask).all(axis=1)
        for b in range(B):
            Gb = np.where(p.mask[b][:, None], p.G[b], 0.0)
            lbb = np.where(p.mask[b], p.lb[b], -1.0)
            if K == 0:
                Gb, lbb = np.zeros((1, 2)), -np.ones(1)
            G.value, lb.value = Gb / sw, lbb
            lo.value, hi.value, nom.value = p.lo[b] * sw, p.hi[b] * sw, p.nominal[b] * sw
            ok = self._solve_one(prob, u)
            if ok:
                out_u[b] = np.clip(u.value / sw, p.lo[b], p.hi[b])
                out_s[b] = max(float(s.value), 0.0)
                status[b] = STATUS_SLACK if out_s[b] > 1e-6 else STATUS_SOLVED
                if nominal_ok[b]:
                    status[b] = STATUS_NOMINAL
            else:
                out_u[b] = np.clip(p.nominal[b], p.lo[b], p.hi[b])
                status[b] = STATUS_FALLBACK
        g_u = np.einsum("bkj,bj->bk", p.G, out_u) + out_s[:, None]
        active = ((np.abs(g_u - p.lb) <= 1e-6 * (1.0 + np.abs(p.lb))) & p.mask).sum(axis=1)
        return QPSolution(out_u, out_s, status, active)
