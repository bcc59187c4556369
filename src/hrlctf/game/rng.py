"""Per-game counter-based random numbers for numba kernels.

Every game in a batch owns one 64-bit SplitMix64 state, so a game's random draws depend only on its
own seed and history, never on the batch size, its slot, or global random state.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV53 = 1.0 / 9007199254740992.0  # 2**-53

#: Stream offsets so that engine and opponents draw from independent streams of one game seed.
ENGINE_STREAM = 0x0
OPPONENT_STREAM = 0x5EED0FF5E7


@njit(cache=True, inline="always")
def _mix(z: np.uint64) -> np.uint64:
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit(cache=True, inline="always")
def next_u64(rng: np.ndarray, i: int) -> np.uint64:
    """Advance game ``i``'s state in ``rng`` and return 64 random bits."""
    s = rng[i] + _GOLDEN
    rng[i] = s
    return _mix(s)


@njit(cache=True, inline="always")
def uniform(rng: np.ndarray, i: int) -> float:
    """A float uniform on [0, 1) from game ``i``'s stream."""
    return float(next_u64(rng, i) >> _S11) * _INV53


@njit(cache=True, inline="always")
def randint(rng: np.ndarray, i: int, n: int) -> int:
    """An integer uniform on [0, n) (n >= 1) from game ``i``'s stream (multiply-shift, unbiased enough)."""
    return int(uniform(rng, i) * n)


def seed_states(seeds: np.ndarray, stream: int = ENGINE_STREAM) -> np.ndarray:
    """Initial SplitMix64 states for games with the given integer seeds (one state per seed)."""
    seeds = np.asarray(seeds, dtype=np.uint64)
    with np.errstate(over="ignore"):
        s = seeds * np.uint64(0xD1B54A32D192ED03) + np.uint64(stream) * np.uint64(0x9E3779B97F4A7C15)
        s = s ^ (s >> np.uint64(29))
        s = s * _M1
        s = s ^ (s >> np.uint64(32))
    return s.astype(np.uint64)
