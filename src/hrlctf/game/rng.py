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

#: Seeds are integers in ``[0, SEED_LIMIT)``: a seed is hashed as 64 bits (:func:`seed_states`).
SEED_LIMIT = 2**64

#: Stream offsets so that engine and opponents draw from independent streams of one game seed.
ENGINE_STREAM = 0x0
OPPONENT_STREAM = 0x5EED0FF5E7


def check_seed(value: object, name: str = "seed") -> int:
    """``value`` as a seed (a Python or NumPy integer, not a bool, in ``[0, 2**64)``); a ``ValueError`` naming
    ``name`` and the allowed values otherwise."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or not (
            0 <= int(value) < SEED_LIMIT):
        raise ValueError(f"{name} = {value!r} is not allowed; expected an integer from 0 to 2**64 - 1")
    return int(value)


def game_seeds(seed: int, n: int) -> np.ndarray:
    """The seeds of ``n`` games started from ``seed``: ``seed, seed + 1, ...`` modulo 2**64, as ``uint64``."""
    seed = check_seed(seed)
    return ((seed + np.arange(n, dtype=object)) % SEED_LIMIT).astype(np.uint64)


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
