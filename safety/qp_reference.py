"""Reference solver of the safety QP (:mod:`safety.qp`, soft and hard rows): the same
problem as a parameterised cvxpy problem (compiled once per row count, DPP) solved by OSQP at tight
tolerances, Clarabel where OSQP does not finish. Used by the tests and the benchmark
to check the fast path, and by ``CBFConfig(solver="cvxpy")``; importing cvxpy takes
about 1 s, so the fast path never imports this module.
"""

from __future__ import annotations

import warnings

import cvxpy as cp
import numpy as np

from safety.qp import (
    FEAS_TOL,
    STATUS_FALLBACK,
    STATUS_NOMINAL,
    STATUS_SLACK,
    STATUS_SOLVED,
    QPBatch,
    QPSolution,
)


class ReferenceSolver:
    """Parameterised cvxpy problem (OSQP backend), compiled once per row count K."""

    def __init__(
        self, weights: np.ndarray, slack_linear: float, slack_quadratic: float, eps: float = 1e-9
    ) -> None:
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
        # scaled coordinates y = sqrt(w) u (objective |y - y_nom|^2): same problem, better
        # conditioned for OSQP; the parameters carry the scaling.
        y = cp.Variable(2)
        s = cp.Variable(nonneg=True)
        G = cp.Parameter((max(K, 1), 2))
        lb = cp.Parameter(max(K, 1))
        soft = cp.Parameter(max(K, 1), nonneg=True)
        lo = cp.Parameter(2)
        hi = cp.Parameter(2)
        nom = cp.Parameter(2)
        obj = cp.sum_squares(y - nom) + self.slack_linear * s + self.slack_quadratic * cp.square(s)
        cons = [G @ y + cp.multiply(soft, s) >= lb, y >= lo, y <= hi]
        prob = cp.Problem(cp.Minimize(obj), cons)
        u = y
        self._problems[K] = (prob, u, s, G, lb, soft, lo, hi, nom)
        return self._problems[K]

    def _solve_one(self, prob, u) -> bool:
        """OSQP at tight tolerances with polishing; if OSQP does not report an optimal
        (polished) solution, the same compiled problem is re-solved with Clarabel."""
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "solution may be inaccurate": handled below
                prob.solve(
                    solver="OSQP",
                    warm_start=False,
                    eps_abs=self.eps,
                    eps_rel=self.eps,
                    max_iter=20000,
                    polishing=True,
                )
            info = prob.solver_stats.extra_stats.info
            if prob.status == "optimal" and info.status_polish == 1:
                self.n_osqp += 1
                return True
        except Exception:  # noqa: BLE001 - fall through to the second solver
            pass
        self.n_fallback += 1
        try:
            prob.solve(solver="CLARABEL", tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
        except Exception:  # noqa: BLE001 - a failed reference solve is reported, not raised
            return False
        return u.value is not None and bool(np.all(np.isfinite(u.value)))

    def solve(self, p: QPBatch) -> QPSolution:
        """Solve the B problems one after another (same rows as the fast path)."""
        B, K = p.lb.shape
        prob, u, s, G, lb, soft, lo, hi, nom = self._problem(K)
        soft_rows = p.soft_rows()
        sw = np.sqrt(self.weights)
        out_u = np.zeros((B, 2))
        out_s = np.zeros(B)
        status = np.zeros(B, dtype=np.int64)
        u0 = np.clip(p.nominal, p.lo, p.hi)
        nominal_ok = ((np.einsum("bkj,bj->bk", p.G, u0) >= p.lb - FEAS_TOL) | ~p.mask).all(axis=1)
        for b in range(B):
            Gb = np.where(p.mask[b][:, None], p.G[b], 0.0)
            lbb = np.where(p.mask[b], p.lb[b], -1.0)
            cb = np.where(p.mask[b] & soft_rows[b], 1.0, 0.0)
            if K == 0:
                Gb, lbb, cb = np.zeros((1, 2)), -np.ones(1), np.ones(1)
            G.value, lb.value, soft.value = Gb / sw, lbb, cb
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
        g_u = np.einsum("bkj,bj->bk", p.G, out_u) + np.where(soft_rows, out_s[:, None], 0.0)
        active = ((np.abs(g_u - p.lb) <= 1e-6 * (1.0 + np.abs(p.lb))) & p.mask).sum(axis=1)
        return QPSolution(out_u, out_s, status, active)
