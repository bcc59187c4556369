"""The map bank: :class:`MapBank` (stacked map arrays), :class:`MapError`, the symmetry helpers and the
default territory and spawn rules (see the package docstring, :mod:`hrlctf.game.maps`)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from hrlctf.game.config import ConfigError
from hrlctf.game.paths import bfs_distances

__all__ = ["SYMMETRIES", "MapError", "MapBank", "default_territory", "default_spawn"]

#: The allowed values of :attr:`MapBank.symmetry`.
SYMMETRIES = ("rotate", "mirror", "none")

_TEAMS = ("blue", "red")
_TERR_NAMES = ("blue", "red", "neutral")


class MapError(ConfigError):
    """A map or map request is invalid: the message names the map (file, line, column) and the problem."""


def _exact(label: str, value: object, dtype: type[np.integer]) -> np.ndarray:
    """``value`` as a contiguous ``dtype`` array, or a :class:`MapError` naming ``MapBank.<label>`` (and the map, for
    a stack) if a value is not an integer that ``dtype`` holds exactly (NaN, 2.5, a value that would wrap)."""
    try:
        a = np.asarray(value)
    except (ValueError, TypeError) as e:
        raise MapError(f"MapBank.{label} is not an array of integers: {e}") from None
    if a.dtype.kind not in "biuf":
        raise MapError(f"MapBank.{label} has dtype {a.dtype}; expected integers")
    info = np.iinfo(dtype)
    if a.size and a.dtype.kind in "iuf":
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(a) | (a != np.round(a)) if a.dtype.kind == "f" else np.zeros(a.shape, bool)
            bad |= (a < info.min) | (a > info.max)
        if bad.any():
            where = np.argwhere(bad)[0]
            at = f" (map {int(where[0])})" if a.ndim >= 3 else ""
            raise MapError(f"MapBank.{label}{at} holds {a[tuple(where)].item()!r}; expected integers in "
                           f"{info.min}..{info.max}")
    return np.ascontiguousarray(a, dtype=dtype)


@dataclass(frozen=True, eq=False)
class MapBank:
    """``M`` maps of one size ``H x W``, as stacked arrays.

    ``obstacles``: ``(M, H, W)`` uint8 in {0, 1}; ``territory``: ``(M, H, W)`` int8 in {0, 1, 2}
    (blue, red, neutral); ``flags``: ``(M, 2, 2)`` int16 ``[map, team, (row, col)]``;
    ``spawn``: ``(M, 2, H, W)`` uint8, the cells where team ``t``'s units may be placed at reset;
    ``names``: one per map; ``symmetry``: ``"rotate"``, ``"mirror"`` or ``"none"`` (all maps).
    Arrays are converted to these dtypes on construction and their shapes are checked; the map
    rules are checked by :func:`check_map`. Two banks compare equal when every field is equal.
    """

    obstacles: np.ndarray
    territory: np.ndarray
    flags: np.ndarray
    spawn: np.ndarray
    names: tuple[str, ...]
    symmetry: str

    def __post_init__(self) -> None:
        obs = _exact("obstacles", self.obstacles, np.uint8)
        if obs.ndim != 3:
            raise MapError(f"MapBank.obstacles must have shape (M, H, W), got {obs.shape}")
        m, h, w = obs.shape
        terr = _exact("territory", self.territory, np.int8)
        flags = _exact("flags", self.flags, np.int16)
        spawn = _exact("spawn", self.spawn, np.uint8)
        names = tuple(str(n) for n in self.names)
        for label, arr, shape in (
            ("territory", terr, (m, h, w)),
            ("flags", flags, (m, 2, 2)),
            ("spawn", spawn, (m, 2, h, w)),
        ):
            if arr.shape != shape:
                raise MapError(f"MapBank.{label} must have shape {shape}, got {arr.shape}")
        if len(names) != m:
            raise MapError(f"MapBank.names has {len(names)} entries for {m} maps")
        if self.symmetry not in SYMMETRIES:
            raise MapError(
                f"MapBank.symmetry = {self.symmetry!r} is not allowed; expected one of {SYMMETRIES}"
            )
        object.__setattr__(self, "obstacles", obs)
        object.__setattr__(self, "territory", terr)
        object.__setattr__(self, "flags", flags)
        object.__setattr__(self, "spawn", spawn)
        object.__setattr__(self, "names", names)

    @property
    def height(self) -> int:
        """Number of rows ``H`` of every map."""
        return int(self.obstacles.shape[1])

    @property
    def width(self) -> int:
        """Number of columns ``W`` of every map."""
        return int(self.obstacles.shape[2])

    def __len__(self) -> int:
        """Number of maps ``M``."""
        return int(self.obstacles.shape[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MapBank):
            return NotImplemented
        return (
            self.names == other.names
            and self.symmetry == other.symmetry
            and all(
                np.array_equal(getattr(self, f), getattr(other, f))
                for f in ("obstacles", "territory", "flags", "spawn")
            )
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        shown = ", ".join(self.names[:3]) + (", ..." if len(self) > 3 else "")
        return f"MapBank({len(self)} maps {self.height}x{self.width}, symmetry={self.symmetry!r}: {shown})"

    def subset(self, idx: int | slice | Sequence[int] | np.ndarray) -> MapBank:
        """The maps at ``idx`` (an index, a slice, a sequence of indices or a boolean mask), as a new bank."""
        if isinstance(idx, slice):
            sel = np.arange(len(self))[idx]
        else:
            sel = np.asarray(idx)
            if sel.dtype == np.bool_:
                if sel.shape != (len(self),):
                    raise MapError(f"boolean subset mask must have shape ({len(self)},), got {sel.shape}")
                sel = np.flatnonzero(sel)
            sel = np.atleast_1d(sel)
            if sel.size and not np.issubdtype(sel.dtype, np.integer):
                raise MapError(f"subset indices must be integers, got dtype {sel.dtype}")
            sel = sel.astype(np.int64)
            bad = (sel < -len(self)) | (sel >= len(self))
            if bad.any():
                raise MapError(
                    f"subset index {int(sel[bad][0])} is out of range for a bank of {len(self)} maps"
                )
        return MapBank(
            obstacles=self.obstacles[sel],
            territory=self.territory[sel],
            flags=self.flags[sel],
            spawn=self.spawn[sel],
            names=tuple(self.names[int(i)] for i in sel),
            symmetry=self.symmetry,
        )

    @staticmethod
    def concat(banks: Iterable[MapBank]) -> MapBank:
        """All maps of ``banks`` in order. Sizes must agree; mixed symmetries give ``"none"``."""
        banks = list(banks)
        if not banks:
            raise MapError("MapBank.concat needs at least one bank")
        h, w = banks[0].height, banks[0].width
        for b in banks[1:]:
            if (b.height, b.width) != (h, w):
                raise MapError(
                    f"cannot concatenate maps of different sizes: {h}x{w} ({banks[0].names[0]}) and "
                    f"{b.height}x{b.width} ({b.names[0]})"
                )
        syms = {b.symmetry for b in banks}
        return MapBank(
            obstacles=np.concatenate([b.obstacles for b in banks]),
            territory=np.concatenate([b.territory for b in banks]),
            flags=np.concatenate([b.flags for b in banks]),
            spawn=np.concatenate([b.spawn for b in banks]),
            names=tuple(n for b in banks for n in b.names),
            symmetry=syms.pop() if len(syms) == 1 else "none",
        )


# --------------------------------------------------------------------------------------------
# Symmetry helpers


def _image(a: np.ndarray, symmetry: str) -> np.ndarray:
    """``a`` through the symmetry on its last two axes: ``_image(a)[..., r, c] = a[..., image(r, c)]``."""
    if symmetry == "rotate":
        return a[..., ::-1, ::-1]
    if symmetry == "mirror":
        return a[..., :, ::-1]
    return a


def _image_rc(r: int, c: int, h: int, w: int, symmetry: str) -> tuple[int, int]:
    if symmetry == "rotate":
        return h - 1 - r, w - 1 - c
    if symmetry == "mirror":
        return r, w - 1 - c
    return r, c


def _swap_territory(terr: np.ndarray) -> np.ndarray:
    out = terr.copy()
    out[terr == 0] = 1
    out[terr == 1] = 0
    return out


def default_territory(height: int, width: int, symmetry: str) -> np.ndarray:
    """The ``(H, W)`` int8 halves rule: blue left, red right, self-image cells neutral (package docstring)."""
    if symmetry not in SYMMETRIES:
        raise MapError(f"symmetry = {symmetry!r} is not allowed; expected one of {SYMMETRIES}")
    terr = np.full((height, width), 2, dtype=np.int8)
    half = width // 2
    terr[:, :half] = 0
    terr[:, width - half :] = 1
    if width % 2 == 1 and symmetry == "rotate":
        m = width // 2
        terr[: height // 2, m] = 0
        terr[(height + 1) // 2 :, m] = 1
    return terr


def default_spawn(obstacles: np.ndarray, territory: np.ndarray, flags: np.ndarray) -> np.ndarray:
    """The default ``(2, H, W)`` uint8 spawn zone of one map.

    Team ``t`` may spawn on every free cell of its own territory that is connected to the enemy
    flag, except its own flag.
    """
    obs = np.asarray(obstacles)
    free = np.ascontiguousarray(obs == 0, dtype=np.uint8)
    h, w = free.shape
    dist = np.empty((h, w), dtype=np.int32)
    queue = np.empty(h * w, dtype=np.int32)
    spawn = np.zeros((2, h, w), dtype=np.uint8)
    for t in (0, 1):
        er, ec = (int(x) for x in flags[1 - t])
        bfs_distances(free, er, ec, dist, queue)
        spawn[t] = (dist >= 0) & (free == 1) & (territory == t)
        r, c = (int(x) for x in flags[t])
        if 0 <= r < h and 0 <= c < w:
            spawn[t, r, c] = 0
        if 0 <= er < h and 0 <= ec < w:
            spawn[t, er, ec] = 0
    return spawn
