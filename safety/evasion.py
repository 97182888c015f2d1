"""Scores of the predictive evasion's manoeuvres, compiled.

:class:`safety.cbf_filter.CBFFilter` replaces the command of an aircraft whose QP could
not keep the separation by the best of its candidate manoeuvres (module docstring of
:mod:`safety.cbf_filter`, "Infeasible separation", ``predictive``). For each evading
aircraft b, manoeuvre c and neighbour pair q of b, with the own positions p_bc(k) of the
manoeuvre flown k = 1..K steps and the neighbour in straight flight from p_q at v_q::

    d_qck = |p_bc(k) - (p_q + (k dt) v_q)|              (np.hypot)
    m_bc  = min over the pairs q of b and k of d_qck     (least distance, m)
    I_bc  = sum over the pairs q of b, in pair order, of
            sum over k = 1..K of max(s_q - d_qck, 0)^2   (intrusion, m^2)

:func:`evasion_scores` computes (m, I) with the arithmetic and the order of the numpy
expression it replaces (``tests/safety/test_evasion.py`` compares them bit for bit), over
each aircraft's pairs (over the aircraft on all cores from :data:`PARALLEL_MIN_PAIRS`
pairs on). It skips the pairs that can change neither: with R_b the farthest any
manoeuvre takes b from its start p_b (over k = 1..K), d_qck >= L_q = |p_q - p_b| - R_b - K
dt |v_q| (less a relative margin :data:`SKIP_MARGIN`). A pair with L_q > s_q adds 0 to I
exactly (so the sum of the others keeps its order and its bits), and none to m once L_q
>= max_c m_bc: the pairs with L_q <= s_q are taken first, the others after them, each
only where its bound is below the largest m_bc so far. The choice among the manoeuvres
stays in :meth:`safety.cbf_filter.CBFFilter._choose_evasion`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from layered_atm import kernel_cache

kernel_cache.configure()


SKIP_MARGIN = 1e-9
"""Relative margin of the lower bound by which a pair is skipped (module docstring)."""
PARALLEL_MIN_PAIRS = 2_000
"""Pairs of the evading aircraft from which the scores are computed on all cores (city
scale; below it one core, as the trial pool uses the others)."""


@njit(cache=True, inline="always")
def _score_pair(own_xy, b, q, pn, vel, sep, dt, least, intrusion):  # pragma: no cover - compiled
    """Add pair ``q`` (own aircraft ``b``) to the scores."""
    K, C = own_xy.shape[0], own_xy.shape[2]
    for c in range(C):
        m = np.inf
        deficit = 0.0
        for k in range(1, K + 1):
            kt = k * dt
            gx = own_xy[k - 1, b, c, 0] - (pn[q, 0] + kt * vel[q, 0])
            gy = own_xy[k - 1, b, c, 1] - (pn[q, 1] + kt * vel[q, 1])
            d = math.hypot(gx, gy)
            m = min(m, d)
            deficit += max(sep[q] - d, 0.0) ** 2
        least[b, c] = min(least[b, c], m)
        intrusion[b, c] += deficit


@njit(cache=True, inline="always")
def _score_aircraft(
    own_xy, own0, b, first, last, order, pn, vel, sep, dt, least, intrusion
):  # pragma: no cover - compiled
    """Aircraft ``b``'s scores from its pairs ``order[first:last]`` (in pair order),
    skipping the pairs that can change neither score (module docstring)."""
    K, C = own_xy.shape[0], own_xy.shape[2]
    reach = 0.0
    for k in range(K):
        for c in range(C):
            reach = max(
                reach, math.hypot(own_xy[k, b, c, 0] - own0[b, 0], own_xy[k, b, c, 1] - own0[b, 1])
            )
    far = np.zeros(last - first, dtype=np.bool_)
    bound = np.empty(last - first)
    for t in range(first, last):
        q = order[t]
        gap = math.hypot(pn[q, 0] - own0[b, 0], pn[q, 1] - own0[b, 1])
        run = K * dt * math.hypot(vel[q, 0], vel[q, 1])
        bound[t - first] = gap - reach - run - SKIP_MARGIN * (1.0 + gap + reach + run)
        far[t - first] = bound[t - first] > sep[q]
        if not far[t - first]:
            _score_pair(own_xy, b, q, pn, vel, sep, dt, least, intrusion)
    for t in range(first, last):
        if far[t - first]:
            worst = 0.0
            for c in range(C):
                worst = max(worst, least[b, c])
            if not bound[t - first] > worst:
                _score_pair(own_xy, b, order[t], pn, vel, sep, dt, least, intrusion)


@njit(cache=True)
def _scores(own_xy, own0, start, order, pn, vel, sep, dt):  # pragma: no cover - compiled
    B, C = own_xy.shape[1], own_xy.shape[2]
    least = np.full((B, C), np.inf)
    intrusion = np.zeros((B, C))
    for b in range(B):
        _score_aircraft(
            own_xy, own0, b, start[b], start[b + 1], order, pn, vel, sep, dt, least, intrusion
        )
    return least, intrusion


@njit(cache=True, parallel=True)
def _scores_parallel(own_xy, own0, start, order, pn, vel, sep, dt):  # pragma: no cover - compiled
    B, C = own_xy.shape[1], own_xy.shape[2]
    least = np.full((B, C), np.inf)
    intrusion = np.zeros((B, C))
    for b in prange(B):
        _score_aircraft(
            own_xy, own0, b, start[b], start[b + 1], order, pn, vel, sep, dt, least, intrusion
        )
    return least, intrusion


def evasion_scores(
    own_xy: np.ndarray,
    own0: np.ndarray,
    po: np.ndarray,
    pn: np.ndarray,
    vel: np.ndarray,
    sep: np.ndarray,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(m, I), each ``(B, C)``, of the module docstring: the least distance (m) and the
    intrusion (m^2) of B evading aircraft's C manoeuvres, from their positions ``own_xy
    (K, B, C, 2)`` (m) after steps 1..K and ``own0 (B, >= 2)`` before them (m), the
    pairs' own aircraft ``po (P,)`` (0..B-1),
    neighbour states ``pn (P, >= 2)`` (m), velocities ``vel (P, 2)`` (m/s) and barrier
    separations ``sep (P,)`` (m), step ``dt_s`` (s). An aircraft without pairs scores
    (inf, 0)."""
    po = np.asarray(po, dtype=np.int64)
    order = np.argsort(po, kind="stable")
    start = np.searchsorted(po[order], np.arange(own_xy.shape[1] + 1))
    scores = _scores_parallel if po.size >= PARALLEL_MIN_PAIRS else _scores
    return scores(
        np.ascontiguousarray(own_xy, dtype=np.float64),
        np.ascontiguousarray(own0[:, :2], dtype=np.float64),
        start,
        order,
        np.ascontiguousarray(pn, dtype=np.float64),
        np.ascontiguousarray(vel, dtype=np.float64),
        np.ascontiguousarray(sep, dtype=np.float64),
        float(dt_s),
    )
