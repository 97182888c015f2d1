"""The compiled evasion scores are the numpy expression's, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from safety import evasion
from safety.evasion import evasion_scores


def numpy_scores(own_xy, po, pn, vel, sep, dt):  # noqa: ANN001, ANN201
    """The scores as the filter computed them in numpy (the reference)."""
    K, B, C = own_xy.shape[:3]
    least = np.full((po.size, C), np.inf)
    deficit = np.zeros((po.size, C))
    for k in range(1, K + 1):
        ahead = pn[:, None, :2] + k * dt * vel[:, None]
        gap = own_xy[k - 1][po] - ahead
        d = np.hypot(gap[..., 0], gap[..., 1])
        np.minimum(least, d, out=least)
        deficit += np.maximum(sep[:, None] - d, 0.0) ** 2
    m = np.full((B, C), np.inf)
    np.minimum.at(m, po, least)
    intrusion = np.zeros((B, C))
    np.add.at(intrusion, po, deficit)
    return m, intrusion


@pytest.mark.parametrize("parallel", [False, True])
@pytest.mark.parametrize("seed", range(4))
def test_the_scores_are_the_numpy_expressions(monkeypatch, seed, parallel):
    """On one core and on all, pairs in any order (odd seeds: not grouped by aircraft)."""
    if parallel:
        monkeypatch.setattr(evasion, "PARALLEL_MIN_PAIRS", 0)
    rng = np.random.default_rng(seed)
    K, B, C, P = 13, 7, 6, 60
    start = rng.uniform(0.0, 3000.0, (1, B, 1, 2))  # some pairs far enough to be skipped
    own_xy = start + np.cumsum(rng.normal(0.0, 40.0, (K, B, C, 2)), axis=0)
    po = rng.integers(0, B - 1, P)  # the last aircraft has no pairs
    if seed % 2 == 0:
        po = np.sort(po)
    pn = np.column_stack((rng.uniform(0.0, 3000.0, (P, 2)), rng.uniform(-3, 3, P), np.ones(P)))
    vel = rng.normal(0.0, 50.0, (P, 2))
    sep = rng.uniform(150.0, 900.0, P)  # wide enough for some intrusions
    m, intrusion = evasion_scores(own_xy, start[0, :, 0], po, pn, vel, sep, 1.0)
    m_ref, i_ref = numpy_scores(own_xy, po, pn, vel, sep, 1.0)
    np.testing.assert_array_equal(m, m_ref)
    np.testing.assert_array_equal(intrusion, i_ref)
    assert (intrusion > 0).any() and (intrusion[:-1] == 0).any()
    assert np.isinf(m[-1]).all() and (intrusion[-1] == 0).all()
