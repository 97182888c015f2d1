"""Uniform-grid spatial hash: neighbour search in O(N) for the compiled kernels.

The aircraft of one episode are binned into square cells of side ``c`` (m) over the
bounding box of their positions: cell ``(floor((x - x0) / c), floor((y - y0) / c))``,
``(x0, y0)`` the box's lower corner. A counting sort stores the aircraft of each cell
contiguously, in increasing index order (:func:`build_grid`). Every aircraft within
distance ``r`` of a point ``q`` lies in the cells that the box ``q +- (r + MARGIN_M)``
overlaps (:func:`cell_span`): ``x -> floor((x - x0) / c)`` is monotone in floating
point, and ``MARGIN_M`` (1 m) absorbs the rounding of the distances, so the cells hold
every aircraft that the exact test ``|p_j - q| <= r`` accepts, whatever the rounding.
The kernels apply that exact test, the same arithmetic as an all-pairs loop, to the
aircraft of those cells, so their results are the all-pairs results bit for bit
(:mod:`layered_atm.kernels`, :func:`layered_atm.perception.sensed_pairs`).

**Ring search.** The aircraft not yet visited after the rings ``0 .. k`` of cells around
the cell of ``q`` (Chebyshev distance ``<= k``) are farther from ``q`` than the distance
from ``q`` to the nearest side of the rings' square with cells beyond it
(:func:`ring_reach`, at least ``k c`` when ``q`` lies in its cell): the nearest
neighbours, whatever their distance, are found by growing ``k`` until that distance
exceeds the worst one kept by ``MARGIN_M`` (:func:`ring_cell`).

The grid has at most ``MAX_CELLS_PER_AIRCRAFT n + MIN_CELLS`` cells for ``n`` aircraft
(the side grows where the box is large and sparse), so building it is O(n) in time and
memory whatever the spread of the traffic.

Episodes with fewer than :data:`GRID_MIN_AIRCRAFT` aircraft in the search use the
all-pairs loops (faster there, and the same numbers); set it to 0 to use the grid
always, or to a huge value for the all-pairs loops everywhere (the tests compare both).
Call sites read it at call time (``spatial_hash.GRID_MIN_AIRCRAFT``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from layered_atm import kernel_cache

kernel_cache.configure()

GRID_MIN_AIRCRAFT = 96
MARGIN_M = 1.0
NEIGHBOR_CELL = 0.25  # the nearest-neighbour grids' cell side, as a share of the radius
MAX_CELLS_PER_AIRCRAFT = 4
MIN_CELLS = 64


@njit(cache=True)
def build_grid(x, y, use, cell_m):  # pragma: no cover - compiled
    """Grid of the points ``(x[j], y[j])`` (m) with ``use[j]``, cells at least ``cell_m``
    wide: ``(x0, y0, cell, nx, ny, start, items)``, the aircraft of cell ``(cx, cy)``
    being ``items[start[b]:start[b + 1]]``, ``b = cx * ny + cy``, in increasing index order."""
    n = 0
    x0 = y0 = np.inf
    x1 = y1 = -np.inf
    for j in range(x.shape[0]):
        if use[j]:
            n += 1
            x0 = min(x0, x[j])
            x1 = max(x1, x[j])
            y0 = min(y0, y[j])
            y1 = max(y1, y[j])
    if n == 0:
        return 0.0, 0.0, cell_m, 1, 1, np.zeros(2, dtype=np.int64), np.zeros(0, dtype=np.int64)
    cell = cell_m
    limit = MAX_CELLS_PER_AIRCRAFT * n + MIN_CELLS
    while (math.floor((x1 - x0) / cell) + 1.0) * (math.floor((y1 - y0) / cell) + 1.0) > limit:
        cell *= 1.5
    nx = int(math.floor((x1 - x0) / cell)) + 1
    ny = int(math.floor((y1 - y0) / cell)) + 1
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    home = np.full(x.shape[0], -1, dtype=np.int64)
    for j in range(x.shape[0]):
        if use[j]:
            cx = min(max(int(math.floor((x[j] - x0) / cell)), 0), nx - 1)
            cy = min(max(int(math.floor((y[j] - y0) / cell)), 0), ny - 1)
            home[j] = cx * ny + cy
            start[home[j] + 1] += 1
    for b in range(nx * ny):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    items = np.empty(n, dtype=np.int64)
    for j in range(x.shape[0]):  # in index order: each cell's aircraft stay sorted
        if home[j] >= 0:
            items[fill[home[j]]] = j
            fill[home[j]] += 1
    return x0, y0, cell, nx, ny, start, items


@njit(cache=True)
def cell_of(q, origin, cell, n):  # pragma: no cover - compiled
    """The grid coordinate (clipped to ``0 .. n - 1``) of the coordinate ``q`` (m)."""
    return min(max(int(math.floor((q - origin) / cell)), 0), n - 1)


@njit(cache=True)
def cell_span(q, r, origin, cell, n):  # pragma: no cover - compiled
    """Grid coordinates ``lo, hi`` of the cells that ``[q - r - MARGIN_M, q + r +
    MARGIN_M]`` (m) overlaps along one axis (``lo > hi``: none)."""
    lo = math.floor((q - r - MARGIN_M - origin) / cell)
    hi = math.floor((q + r + MARGIN_M - origin) / cell)
    if hi < 0.0 or lo > n - 1.0:
        return 1, 0
    return int(max(lo, 0.0)), int(min(hi, n - 1.0))


@njit(cache=True, inline="always")
def ring_size(k):  # pragma: no cover - compiled
    """The number of cells at Chebyshev distance exactly ``k`` from a cell (ignoring the
    grid's edges): 1 for ``k = 0``, else ``8 k``."""
    return 1 if k == 0 else 8 * k


@njit(cache=True, inline="always")
def ring_cell(m, k, hx, hy, nx, ny):  # pragma: no cover - compiled
    """Cell ``m`` (``0 <= m < ring_size(k)``) of the ring at Chebyshev distance ``k``
    from ``(hx, hy)``, as the index ``cx ny + cy`` into the grid, or -1 where it lies
    outside the ``nx x ny`` grid: the bottom row, the top row, then the left and the
    right column without the corners. Scalars only (no array per ring)."""
    w = 2 * k + 1
    if m < w:
        cx, cy = hx - k + m, hy - k
    elif m < 2 * w:
        cx, cy = hx - k + m - w, hy + k
    elif m < 2 * w + w - 2:
        cx, cy = hx - k, hy - k + 1 + m - 2 * w
    else:
        cx, cy = hx + k, hy - k + 1 + m - 3 * w + 2
    if cx < 0 or cx >= nx or cy < 0 or cy >= ny:
        return -1
    return cx * ny + cy


@njit(cache=True)
def ring_reach(qx, qy, k, hx, hy, x0, y0, cell, nx, ny):  # pragma: no cover - compiled
    """The distance (m) from ``(qx, qy)`` within which every point of the grid lies in the
    rings ``0 .. k`` around the cell ``(hx, hy)``: the distance to the nearest side of
    their square that has cells beyond it (inf when they cover the grid; negative when
    the point lies outside the square)."""
    r = np.inf
    if hx - k > 0:
        r = min(r, qx - (x0 + (hx - k) * cell))
    if hx + k < nx - 1:
        r = min(r, x0 + (hx + k + 1) * cell - qx)
    if hy - k > 0:
        r = min(r, qy - (y0 + (hy - k) * cell))
    if hy + k < ny - 1:
        r = min(r, y0 + (hy + k + 1) * cell - qy)
    return r
