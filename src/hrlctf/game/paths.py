"""Grid shortest paths and connected components (numba, allocation-free kernels).

All kernels work on a ``free`` grid of shape ``(H, W)`` (``uint8``, 1 = passable, 0 = obstacle),
row-major with row 0 at the top, and move between the 4 neighbours (up, right, down, left). The
``@njit`` kernels allocate nothing: the caller passes the output and work buffers, so they can be
called in tight loops (map generation, the A* opponent). :func:`distance_field` is a plain wrapper
that allocates.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["bfs_distances", "bfs_run_distances", "distance_field", "label_components", "label_maps"]

# the row / column steps of the actions 0..4 (stay, up, right, down, left)
_DR = np.array([0, -1, 0, 1, 0], dtype=np.int64)
_DC = np.array([0, 0, 1, 0, -1], dtype=np.int64)


@njit(cache=True, inline="always")
def _visit_neighbours(free, mark, cell, value, queue, tail):
    """Give the free 4-neighbours of ``cell`` (row-major index) not marked yet (``mark < 0``) the mark ``value``
    and append them to ``queue`` at ``tail``, in the order up, right, down, left; return the new tail."""
    h, w = free.shape
    r = cell // w
    c = cell - r * w
    if r > 0 and free[r - 1, c] == 1 and mark[r - 1, c] < 0:
        mark[r - 1, c] = value
        queue[tail] = cell - w
        tail += 1
    if c + 1 < w and free[r, c + 1] == 1 and mark[r, c + 1] < 0:
        mark[r, c + 1] = value
        queue[tail] = cell + 1
        tail += 1
    if r + 1 < h and free[r + 1, c] == 1 and mark[r + 1, c] < 0:
        mark[r + 1, c] = value
        queue[tail] = cell + w
        tail += 1
    if c > 0 and free[r, c - 1] == 1 and mark[r, c - 1] < 0:
        mark[r, c - 1] = value
        queue[tail] = cell - 1
        tail += 1
    return tail


@njit(cache=True)
def _flood(free, mark, start, step, queue):
    """Breadth-first from the row-major cell ``start`` (marked already): every free, unmarked 4-neighbour of a
    reached cell gets that cell's mark plus ``step``. Returns how many cells it reached, the start included."""
    w = free.shape[1]
    queue[0] = start
    head = 0
    tail = 1
    while head < tail:
        cell = queue[head]
        head += 1
        tail = _visit_neighbours(free, mark, cell, mark[cell // w, cell % w] + step, queue, tail)
    return tail


@njit(cache=True)
def bfs_distances(free: np.ndarray, sr: int, sc: int, dist: np.ndarray, queue: np.ndarray) -> None:
    """Fill ``dist`` with 4-neighbour shortest-path lengths from ``(sr, sc)`` over cells with ``free == 1``.

    ``free``: ``(H, W)`` uint8 grid; ``dist``: ``(H, W)`` int32 output (unreachable cells get -1);
    ``queue``: int32 work buffer with at least ``H * W`` entries. The start cell gets distance 0
    even when it is not free (a unit standing on it can still leave it); a start outside the grid
    leaves every cell at -1. Nothing is allocated.
    """
    h, w = free.shape
    for r in range(h):
        for c in range(w):
            dist[r, c] = -1
    if sr < 0 or sr >= h or sc < 0 or sc >= w:
        return
    dist[sr, sc] = 0
    _flood(free, dist, sr * w + sc, 1, queue)


@njit(cache=True)
def bfs_run_distances(free: np.ndarray, tr: int, tc: int, sp: int, dist: np.ndarray, queue: np.ndarray) -> None:
    """Fill ``dist`` with the fewest actions to land on ``(tr, tc)`` for a unit that moves ``sp`` cells straight
    per action and stops before the edge and cells with ``free != 1``, and on entering the target (the enemy
    flag, as the engine's rule says) (-1: unreachable); nothing is allocated.

    The graph of such runs differs from the 4-neighbour grid when ``sp > 1`` (a run cannot stop
    on a cell with free space behind it), so this is not :func:`bfs_distances`, which serves
    ``sp == 1``. BFS backwards from the target: ``Y`` lands on ``X`` in direction ``a`` when the
    ``k`` cells up to ``X`` are free and ``k == sp`` or the cell past ``X`` is blocked. ``dist``:
    ``(H, W)`` int32 output; ``queue``: int32 work buffer of at least ``H * W`` entries.
    """
    h, w = free.shape
    for r in range(h):
        for c in range(w):
            dist[r, c] = -1
    if not (tr >= 0 and tr < h and tc >= 0 and tc < w):
        return
    dist[tr, tc] = 0
    if free[tr, tc] != 1:
        return
    queue[0] = tr * w + tc
    head = 0
    tail = 1
    while head < tail:
        cell = queue[head]
        head += 1
        xr = cell // w
        xc = cell - xr * w
        d = dist[xr, xc] + 1
        for a in range(1, 5):
            br = xr + _DR[a]
            bc = xc + _DC[a]
            # a run ends on the target (the enemy flag: engine rule) or before a blocked cell
            stop = (xr == tr and xc == tc) or not (br >= 0 and br < h and bc >= 0 and bc < w and free[br, bc] == 1)
            for k in range(1, sp + 1):
                yr = xr - k * _DR[a]
                yc = xc - k * _DC[a]
                if not (yr >= 0 and yr < h and yc >= 0 and yc < w) or free[yr, yc] != 1:
                    break
                if (k == sp or stop) and dist[yr, yc] < 0:
                    dist[yr, yc] = d
                    queue[tail] = yr * w + yc
                    tail += 1


@njit(cache=True)
def label_components(free: np.ndarray, labels: np.ndarray, queue: np.ndarray, sizes: np.ndarray) -> int:
    """Label the 4-connected components of the free cells; return how many there are.

    ``labels``: ``(H, W)`` int32 output, ``-1`` on obstacles, else the component index ``0..n-1``
    (numbered in row-major order of their first cell). ``queue``: int32 buffer of ``H * W``;
    ``sizes``: int32 buffer of ``H * W`` whose first ``n`` entries receive the component sizes.
    Nothing is allocated.
    """
    h, w = free.shape
    for r in range(h):
        for c in range(w):
            labels[r, c] = -1
    n = 0
    for r0 in range(h):
        for c0 in range(w):
            if free[r0, c0] != 1 or labels[r0, c0] >= 0:
                continue
            labels[r0, c0] = n
            sizes[n] = _flood(free, labels, r0 * w + c0, 0, queue)
            n += 1
    return n


@njit(cache=True)
def label_maps(free: np.ndarray, labels: np.ndarray, queue: np.ndarray, sizes: np.ndarray) -> None:
    """:func:`label_components` of each map of an ``(M, H, W)`` stack into ``labels`` ``(M, H, W)`` int32 (each map
    numbered on its own); ``queue`` and ``sizes`` as there, of ``H * W``."""
    for m in range(free.shape[0]):
        label_components(free[m], labels[m], queue, sizes)


def distance_field(free: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """The ``(H, W)`` int32 array of 4-neighbour path lengths from ``start = (row, col)`` (-1 unreachable).

    ``free`` is any array-like of shape ``(H, W)`` whose non-zero cells are passable. Allocates the
    result and the work buffer; see :func:`bfs_distances` for the allocation-free kernel.
    """
    grid = np.ascontiguousarray(np.asarray(free) != 0, dtype=np.uint8)
    if grid.ndim != 2:
        raise ValueError(f"free must be a 2-D grid, got shape {grid.shape}")
    dist = np.empty(grid.shape, dtype=np.int32)
    queue = np.empty(grid.size, dtype=np.int32)
    bfs_distances(grid, int(start[0]), int(start[1]), dist, queue)
    return dist
