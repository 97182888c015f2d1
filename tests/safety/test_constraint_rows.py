"""The QP rows (:mod:`safety.constraint_rows`): the compiled builder against a numpy
transcription of its module docstring, bit for bit, on random terms of both levels with
tied violations."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from safety.constraint_rows import build_rows


def rows_from_docstring(work, ptr, terms, share, level, u_bar, lo, hi, max_rows):
    """lb_t = g_t . u_bar - Delta_t - r_t c0_t; drop min over the box of g_t . u >= lb_t;
    keep the max_rows largest v_t = lb_t - g_t . u_bar of level 0, ties in term order,
    then every level-1 row in term order."""
    kept, n_rows = [], np.zeros(work.size, dtype=np.int64)
    for w, b in enumerate(work):
        t = np.arange(ptr[b], ptr[b + 1])
        g, delta, c0, r = terms[t, 3:5], terms[t, 2], terms[t, 1], share[t]
        g_ubar = g[:, 0] * u_bar[b, 0] + g[:, 1] * u_bar[b, 1]
        lb = g_ubar - delta - r * c0
        g_min = np.minimum(g[:, 0] * lo[b, 0], g[:, 0] * hi[b, 0]) + np.minimum(
            g[:, 1] * lo[b, 1], g[:, 1] * hi[b, 1]
        )
        sep = (g_min < lb) & (level[t] == 0)
        air = (g_min < lb) & (level[t] == 1)
        n_rows[w] = sep.sum()
        v = lb[sep] - g_ubar[sep]
        order = np.argsort(-v, kind="stable")[:max_rows]
        kept.append(
            (
                np.concatenate((g[sep][order], g[air])),
                np.concatenate((lb[sep][order], lb[air])),
                np.concatenate((np.zeros(order.size, np.int64), np.ones(air.sum(), np.int64))),
            )
        )
    K = max((len(lb) for _, lb, _ in kept), default=0)
    G = np.zeros((work.size, K, 2))
    LB = np.zeros((work.size, K))
    LEV = np.zeros((work.size, K), dtype=np.int64)
    mask = np.zeros((work.size, K), dtype=bool)
    for w, (g, lb, lev) in enumerate(kept):
        n = len(lb)
        G[w, :n], LB[w, :n], LEV[w, :n], mask[w, :n] = g, lb, lev, True
    return G, LB, LEV, mask, n_rows


@settings(max_examples=80, deadline=None, database=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 6), st.integers(1, 5))
def test_rows_are_the_docstring_rows(seed, B, max_rows):
    rng = np.random.default_rng(seed)
    counts = rng.integers(0, 8, B)
    ptr = np.concatenate(([0], np.cumsum(counts))).astype(np.int64)
    P = int(ptr[-1])
    terms = np.column_stack(
        (
            rng.normal(size=P),
            rng.normal(size=P) * 2.0,
            rng.normal(size=P) * 2.0,
            rng.normal(size=P) * 30.0,
            rng.normal(size=P),
        )
    )
    share = rng.choice([0.5, 1.0], P)
    level = (rng.random(P) < 0.3).astype(np.int64)
    # v_t = -Delta_t - r_t c0_t: the previous term's (c0, Delta, r) with another g ties it
    for t in np.flatnonzero(rng.random(P) < 0.3):
        if t > 0:
            terms[t, 1:3], share[t] = terms[t - 1, 1:3], share[t - 1]
    lo = np.column_stack((np.full(B, -0.075), rng.uniform(-1.0, 0.0, B)))
    hi = np.column_stack((np.full(B, 0.075), rng.uniform(0.0, 2.0, B)))
    u_bar = rng.uniform(lo, hi) * (rng.random((B, 1)) < 0.5)  # u_bar = 0: exact ties
    work = np.flatnonzero(rng.random(B) < 0.8).astype(np.int64)
    got = build_rows(work, ptr, terms, share, level, u_bar, lo, hi, max_rows)
    want = rows_from_docstring(work, ptr, terms, share, level, u_bar, lo, hi, max_rows)
    for a, b in zip(got, want):
        assert a.shape == b.shape and a.dtype == b.dtype
        assert np.array_equal(a, b)
