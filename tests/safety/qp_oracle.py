"""Vectorised numpy transcription of the fast-path QP solver (:mod:`safety.qp`, steps 1-3,
soft and hard rows),
the cross-check of the compiled kernel: all candidates of step 3 are enumerated, in the
same order and with the same tolerances as :func:`safety.qp.qp_one`, first least-cost
feasible candidate winning (``np.argmin``)."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from safety.qp import (
    FEAS_TOL,
    SLACK_TOL,
    STATUS_FALLBACK,
    STATUS_NOMINAL,
    STATUS_SLACK,
    STATUS_SOLVED,
    QPBatch,
    QPSolution,
)


def _scaled_rows(
    p: QPBatch, sw: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All rows as A y + c s >= b in scaled coordinates: (A, c (B, R), b, valid), K barrier
    (c = 1 where soft) + 4 box (c = 0)."""
    B, K = p.lb.shape
    A = np.zeros((B, K + 4, 2))
    A[:, :K] = p.G / sw
    A[:, K, 0], A[:, K + 1, 0], A[:, K + 2, 1], A[:, K + 3, 1] = 1.0, -1.0, 1.0, -1.0
    b = np.empty((B, K + 4))
    b[:, :K] = p.lb
    b[:, K], b[:, K + 1] = p.lo[:, 0] * sw[0], -p.hi[:, 0] * sw[0]
    b[:, K + 2], b[:, K + 3] = p.lo[:, 1] * sw[1], -p.hi[:, 1] * sw[1]
    c = np.zeros((B, K + 4))
    c[:, :K] = p.soft_rows()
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


def solve_batch_numpy(p: QPBatch) -> QPSolution:
    """All QPs of ``p`` solved by steps 1-3, vectorised over the batch."""
    B, K = p.lb.shape
    p = dataclasses.replace(p, soft=p.soft_rows())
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
    p = QPBatch(
        p.G[:, cols],
        p.lb[:, cols],
        p.mask[:, cols],
        p.lo,
        p.hi,
        p.nominal,
        p.weights,
        p.slack_linear,
        p.slack_quadratic,
        p.soft_rows()[:, cols],
    )
    sub = QPBatch(
        p.G[todo],
        p.lb[todo],
        p.mask[todo],
        p.lo[todo],
        p.hi[todo],
        p.nominal[todo],
        p.weights,
        p.slack_linear,
        p.slack_quadratic,
        p.soft[todo],
    )
    u2, ok2 = _solve_no_slack(sub, sw)
    u[todo[ok2]] = u2[ok2]
    status[todo[ok2]] = STATUS_SOLVED
    rest = todo[~ok2]
    if rest.size:
        sub3 = QPBatch(
            p.G[rest],
            p.lb[rest],
            p.mask[rest],
            p.lo[rest],
            p.hi[rest],
            p.nominal[rest],
            p.weights,
            p.slack_linear,
            p.slack_quadratic,
            p.soft[rest],
        )
        u3, s3, ok3 = _solve_with_slack(sub3, sw)
        u[rest] = u3
        s[rest] = s3
        status[rest] = np.where(
            ok3, np.where(s3 > SLACK_TOL, STATUS_SLACK, STATUS_SOLVED), STATUS_FALLBACK
        )
    g_u = np.einsum("bkj,bj->bk", p.G, u) + np.where(p.soft, s[:, None], 0.0)
    scale = 1.0 + np.abs(p.lb)
    active[:] = ((np.abs(g_u - p.lb) <= 1e-7 * scale) & p.mask).sum(axis=1)
    return QPSolution(u, s, status, active)


def _solve_no_slack(p: QPBatch, sw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step 2: s = 0. Returns u (B,2) and ok (B,) = feasible and rho_1 test passed."""
    A, c, b, valid = _scaled_rows(p, sw)
    B, R = b.shape
    soft = c > 0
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
    y2 = np.stack(
        (
            (b_p * a_q[..., 1] - b_q * a_p[..., 1]) / det_s,
            (a_p[..., 0] * b_q - a_q[..., 0] * b_p) / det_s,
        ),
        axis=-1,
    )
    cand = np.concatenate((y1, y2), axis=1)  # (B, C, 2)
    cvalid = np.concatenate((valid, ok_det & valid[:, pr[:, 0]] & valid[:, pr[:, 1]]), axis=1)
    lhs = np.einsum("brj,bcj->bcr", An, cand)
    feas = (
        (lhs >= bn[:, None, :] - FEAS_TOL * (1.0 + np.abs(bn[:, None, :]))) | ~valid[:, None, :]
    ).all(axis=2) & cvalid
    cost = np.where(feas, ((cand - yn[:, None, :]) ** 2).sum(axis=2), np.inf)
    best = np.argmin(cost, axis=1)
    found = np.isfinite(cost[np.arange(B), best])
    y = cand[np.arange(B), best]
    # multipliers of the barrier rows of the chosen candidate: grad J = sum lambda a_n
    gradj = 2.0 * (y - yn)
    lam_sum = np.zeros(B)
    single = best < R
    idx = np.flatnonzero(single)
    if idx.size:
        r = best[idx]
        lam = np.einsum("bj,bj->b", gradj[idx], An[idx, r])
        lam_sum[idx] = np.where(soft[idx, r], lam / nz[idx, r], 0.0)
    idx = np.flatnonzero(~single)
    if idx.size:
        k = best[idx] - R
        rp, rq = pr[k, 0], pr[k, 1]
        ap, aq = An[idx, rp], An[idx, rq]
        d = det_s[idx, k]
        gx, gy = gradj[idx, 0], gradj[idx, 1]
        lp = (gx * aq[:, 1] - gy * aq[:, 0]) / d
        lq = (ap[:, 0] * gy - ap[:, 1] * gx) / d
        lam_sum[idx] = np.where(soft[idx, rp], lp / nz[idx, rp], 0.0) + np.where(
            soft[idx, rq], lq / nz[idx, rq], 0.0
        )
    ok = found & (lam_sum <= p.slack_linear * (1.0 + 1e-9)) & ~dead.any(axis=1)
    return y / sw, ok


def _solve_with_slack(p: QPBatch, sw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step 3: s > 0 free. Enumerate 1..3 active rows of the 3-variable problem."""
    A2, c, b, valid = _scaled_rows(p, sw)
    B, R = b.shape
    A = np.concatenate((A2, c[..., None]), axis=2)  # (B,R,3)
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
    feas = (
        (
            (lhs >= bn[:, None, :] - FEAS_TOL * (1.0 + np.abs(bn[:, None, :]))) | ~valid[:, None, :]
        ).all(axis=2)
        & cval
        & (cand[..., 2] >= -FEAS_TOL)
    )
    y_n = p.nominal * sw
    cost = (
        ((cand[..., :2] - y_n[:, None, :]) ** 2).sum(axis=2)
        + p.slack_linear * cand[..., 2]
        + p.slack_quadratic * cand[..., 2] ** 2
    )
    cost = np.where(feas, cost, np.inf)
    best = np.argmin(cost, axis=1)
    ok = np.isfinite(cost[np.arange(B), best])
    z = cand[np.arange(B), best]
    u = z[:, :2] / sw
    s = np.maximum(z[:, 2], 0.0)
    # fallback (no feasible candidate): box-clipped nominal, slack = largest soft violation
    if not ok.all():
        bad = ~ok
        u_fb = np.clip(p.nominal[bad], p.lo[bad], p.hi[bad])
        gap = np.where(
            p.mask[bad] & p.soft[bad], p.lb[bad] - np.einsum("bkj,bj->bk", p.G[bad], u_fb), 0.0
        )
        u[bad] = u_fb
        s[bad] = np.maximum(gap.max(axis=1), 0.0)
    u = np.clip(u, p.lo, p.hi)
    return u, s, ok
