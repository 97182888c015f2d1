"""Pairwise separation: sampled at steps and exact between steps (batched).

Between two steps every aircraft moves on a straight segment (forward Euler), so the
relative position is ``r(tau) = r0 + tau * (r1 - r0)``, ``tau in [0, 1]``, and the
minimum distance within the step is ``|r(tau*)|`` with

    tau* = clip(-(r0 . dr) / |dr|^2, 0, 1),   dr = r1 - r0.
"""

from __future__ import annotations

import numpy as np


def pairwise_delta(pos: np.ndarray) -> np.ndarray:
    """``pos (E, N, 2)`` -> relative positions ``(E, N, N, 2)``: entry [e, i, j] = p_j - p_i."""
    return pos[:, None, :, :] - pos[:, :, None, :]


def pairwise_distance(pos: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Distances ``(E, N, N)`` between valid aircraft; ``inf`` on the diagonal and for
    pairs with an invalid member."""
    delta = pairwise_delta(pos)
    dist = np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)
    pair_ok = valid[:, :, None] & valid[:, None, :]
    n = pos.shape[1]
    pair_ok &= ~np.eye(n, dtype=bool)[None]
    return np.where(pair_ok, dist, np.inf)


def segment_min_distance(pos0: np.ndarray, pos1: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Exact minimum pairwise distance ``(E, N, N)`` during a step in which each aircraft
    moves on the straight segment ``pos0 -> pos1``; ``inf`` for invalid pairs."""
    r0 = pairwise_delta(pos0)
    dr = pairwise_delta(pos1) - r0
    dd = dr[..., 0] ** 2 + dr[..., 1] ** 2
    dot = r0[..., 0] * dr[..., 0] + r0[..., 1] * dr[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(dd > 0.0, np.clip(-dot / dd, 0.0, 1.0), 0.0)
    rx = r0[..., 0] + tau * dr[..., 0]
    ry = r0[..., 1] + tau * dr[..., 1]
    dist = np.sqrt(rx**2 + ry**2)
    pair_ok = valid[:, :, None] & valid[:, None, :]
    pair_ok &= ~np.eye(pos0.shape[1], dtype=bool)[None]
    return np.where(pair_ok, dist, np.inf)
