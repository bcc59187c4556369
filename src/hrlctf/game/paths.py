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

__all__ = ["bfs_distances", "distance_field", "label_components"]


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
    queue[0] = sr * w + sc
    head = 0
    tail = 1
    while head < tail:
        cell = queue[head]
        head += 1
        r = cell // w
        c = cell - r * w
        d = dist[r, c] + 1
        if r > 0 and free[r - 1, c] == 1 and dist[r - 1, c] < 0:
            dist[r - 1, c] = d
            queue[tail] = cell - w
            tail += 1
        if c + 1 < w and free[r, c + 1] == 1 and dist[r, c + 1] < 0:
            dist[r, c + 1] = d
            queue[tail] = cell + 1
            tail += 1
        if r + 1 < h and free[r + 1, c] == 1 and dist[r + 1, c] < 0:
            dist[r + 1, c] = d
            queue[tail] = cell + w
            tail += 1
        if c > 0 and free[r, c - 1] == 1 and dist[r, c - 1] < 0:
            dist[r, c - 1] = d
            queue[tail] = cell - 1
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
            queue[0] = r0 * w + c0
            head = 0
            tail = 1
            while head < tail:
                cell = queue[head]
                head += 1
                r = cell // w
                c = cell - r * w
                if r > 0 and free[r - 1, c] == 1 and labels[r - 1, c] < 0:
                    labels[r - 1, c] = n
                    queue[tail] = cell - w
                    tail += 1
                if c + 1 < w and free[r, c + 1] == 1 and labels[r, c + 1] < 0:
                    labels[r, c + 1] = n
                    queue[tail] = cell + 1
                    tail += 1
                if r + 1 < h and free[r + 1, c] == 1 and labels[r + 1, c] < 0:
                    labels[r + 1, c] = n
                    queue[tail] = cell + w
                    tail += 1
                if c > 0 and free[r, c - 1] == 1 and labels[r, c - 1] < 0:
                    labels[r, c - 1] = n
                    queue[tail] = cell - 1
                    tail += 1
            sizes[n] = tail
            n += 1
    return n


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
