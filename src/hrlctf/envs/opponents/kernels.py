"""What the opponents' numba kernels are called with: the :class:`Board` bundle and the per-family :func:`drivers`.

A family's per-game kernel ``game(i, board, buf, rng, out)`` reads the batch through a :class:`Board` and its own
settings and buffers through ``buf`` (a ``NamedTuple`` of its module); :func:`drivers` compiles the loop over
the games that calls it, once serial and once on numba ``prange`` threads.

numba's cache checks only the file a cached function is defined in: after editing :mod:`.grid` (or
:mod:`hrlctf.game.paths`), clear the cache (``NUMBA_CACHE_DIR``, or the ``__pycache__`` folders), or the families'
kernels keep the helpers they were compiled with.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numba import prange

from ...game.jit import SerialParallel, serial_and_parallel


class Board(NamedTuple):
    """What the kernels of a map opponent read of a batch of ``N`` games with ``U`` units: the state (enemy units
    only where ``vis`` shows them unless ``full``) and the opponent's shared per-game data."""

    obstacles: np.ndarray  #: (N, H, W) uint8
    territory: np.ndarray  #: (N, H, W) int8, the team owning each cell
    flags: np.ndarray  #: (N, 2, 2) flag cells of blue and red
    pos: np.ndarray  #: (N, U, 2) unit cells
    alive: np.ndarray  #: (N, U)
    speed: np.ndarray  #: (N, U) cells per action
    unit_team: np.ndarray  #: (U,) the team of each unit
    is_air: np.ndarray  #: (U,) whether each unit is a UAV
    units: np.ndarray  #: int64 indices of the opponent's units, in layout order
    team: int  #: the opponent's team
    vis: np.ndarray  #: (N, H, W) the cells the team sees (unused with ``full``)
    full: bool  #: whether the team sees every enemy unit
    occ: np.ndarray  #: (N, H, W) uint8 occupancy scratch grid (:func:`hrlctf.envs.opponents.grid._build_occ`)
    fields: np.ndarray  #: (N, 2, H, W) int32 static BFS fields from both flags
    free: np.ndarray  #: (N, H, W) uint8 scratch grid of passable cells
    dist: np.ndarray  #: (N, H, W) int32 scratch distance field
    queue: np.ndarray  #: (N, H * W) int32 BFS work buffer


_game: Any = None  # the per-game kernel, bound in each compiled copy of _drive by drivers()


def _drive(active, board, buf, rng, out):
    for i in prange(active.shape[0]):
        if active[i]:
            _game(i, board, buf, rng, out)


def drivers(game: Any) -> SerialParallel:
    """The serial and the parallel driver of a family's per-game kernel ``game(i, board, buf, rng, out)``
    (``@njit``): each runs it for the games ``i`` where ``active[i]``, called as ``(active, board, buf, rng, out)``.

    Both are compiled from :func:`_drive` with ``game`` bound, named after it and filed under its source file, so
    numba caches each family's drivers apart and recompiles them when that file changes.
    """
    py = game.py_func
    scope = {"prange": prange, "_game": game, "__name__": py.__module__}
    return serial_and_parallel(_drive, name=py.__name__, module=py.__module__, filename=py.__code__.co_filename,
                               scope=scope)
