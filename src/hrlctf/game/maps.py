"""The map bank: random fair maps, the checks every map passes, and the plain-text map format.

Conventions
-----------
Arrays are row-major ``(row, col)`` with row 0 at the top. Blue (team 0) owns the LEFT half,
red (team 1) the RIGHT half. A map's *symmetry* maps the blue half onto the red half:

* ``"rotate"``: ``(r, c) -> (H-1-r, W-1-c)`` (180 degrees);
* ``"mirror"``: ``(r, c) -> (r, W-1-c)`` (left-right);
* ``"none"``: no symmetry is claimed (only user maps that say so).

Territory values are 0 = blue, 1 = red, 2 = neutral. The default territory (used by random maps
and by text maps without a ``territory:`` block, see :func:`default_territory`) gives columns
``c < W // 2`` to blue and ``c >= W - W // 2`` to red. With an odd width the middle column
``m = W // 2`` is:

* ``"mirror"`` / ``"none"``: neutral (the mirror maps it onto itself);
* ``"rotate"``: split, rows ``r < H // 2`` blue and rows ``r >= (H + 1) // 2`` red, so that the
  image of a blue cell is red; with an odd height too, the centre cell ``(H // 2, m)`` is neutral.

Every accepted map (see :func:`check_map`) has each flag on a free cell of its own territory, the
two flags connected (4-neighbour moves over free cells), every spawn cell free, in its team's
territory, off the flags and connected to the enemy flag, at least ``min_spawn`` spawn cells per
team, and, unless ``symmetry == "none"``, ``obstacles[image] == obstacles``,
``territory[image] == swap(territory)``, red flag = image of blue flag and red spawn = image of
blue spawn.

Random maps
-----------
:func:`generate_map` places random axis-aligned rectangles of varied sizes (clipped to the map and
to the blue half, never dropped at an edge) and copies each onto the red half with the symmetry.
After each rectangle the free cells outside the largest symmetric component (one holding a blue cell
together with its red image) are filled with obstacles, so no walled-off pocket remains; a rectangle
that would push the cover above the target (by more than ``max(1, 2 %)`` of the cells) or leave too
few free cells is rejected. Rectangles (shrunk to the remaining need) are added until the cover
(obstacle cells / all cells) is within one cell of ``obstacle_density``; a layout that ends more
than ``max(1, 2 %)`` of the cells short of it is resampled. Blue's flag is drawn among the free blue
cells of the leftmost columns (the back), red's is its image, and the spawn zone of a team is every
free cell of its territory except its flag (all of them reach both flags). A layout that fails is
resampled with a derived seed, at most :data:`MAX_TRIES` times, then :class:`MapError` says why;
requests that can never succeed (``min_spawn`` larger than a territory can hold) fail before any
sampling. Map ``i`` of a bank uses ``SeedSequence([bank_seed, i])`` (retry ``k``:
``[bank_seed, i, k]``), so a bank of ``n`` maps is a prefix of a bank of ``n + k``; no global random
state is used.

Text format
-----------
A map file is plain UTF-8 text, for example::

    ; tiny: 7x7, rotate-symmetric    <- ';' starts a comment, to the end of the line
    symmetry: rotate
    size: 7x7
    .......
    B.#....
    ..#.#..
    .......
    ..#.#..
    ....#.R
    .......

* Optional header lines ``key: value`` before the grid: ``symmetry: rotate|mirror|none``
  (without it the map must be rotate- or mirror-symmetric, and the first that fits is taken;
  ``none`` allows an asymmetric map), ``name: <text>`` (the map's name; default: the file stem),
  ``size: HxW`` (checked against the grid).
* The grid: one line per row, one character per cell, all rows the same length, no blank lines
  inside. ``#`` obstacle, ``.`` free, ``B`` blue flag, ``R`` red flag (exactly one of each, on free
  cells), ``b`` / ``r`` free cells where blue / red units may spawn. If the grid has no ``b`` and no
  ``r``, the spawn zone of a team is every free cell of its territory connected to the enemy flag,
  except its flag (the random-map rule); otherwise both teams' spawn cells must be drawn.
  Indentation and trailing spaces are ignored.
* Optional, after the grid: a line ``territory:`` followed by one row per grid row of ``b`` (blue),
  ``r`` (red) or ``n`` (neutral) to replace the default halves.

Errors name the file, line and column and what is allowed, e.g.
``maps/x.txt line 4 col 7: unknown character 'x'; allowed: # . B R b r``.
:func:`format_map` writes this format (with ``b``/``r`` only when the spawn zone differs from the
default rule, and a ``territory:`` block only when the territory differs from the default).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from hrlctf.game.config import ConfigError, MapConfig
from hrlctf.game.paths import bfs_distances, label_components

__all__ = [
    "GENERATOR_VERSION",
    "MAX_TRIES",
    "SYMMETRIES",
    "SHIPPED_MAPS_DIR",
    "MapError",
    "MapBank",
    "default_territory",
    "default_spawn",
    "generate_map",
    "generate_bank",
    "load_bank",
    "cache_path",
    "parse_map",
    "read_map_file",
    "format_map",
    "check_map",
    "map_stats",
    "shipped_maps",
    "resolve_map_path",
]

#: Bump when generation changes in any way that alters the maps (invalidates the disk cache).
GENERATOR_VERSION = 1
#: How many layouts a random map may sample before :class:`MapError` is raised.
MAX_TRIES = 50
#: The allowed values of :attr:`MapBank.symmetry`.
SYMMETRIES = ("rotate", "mirror", "none")
#: Folder of the example maps shipped with the package.
SHIPPED_MAPS_DIR = Path(__file__).resolve().parent.parent / "maps"

_TEAMS = ("blue", "red")
_TERR_NAMES = ("blue", "red", "neutral")
_SYM_CODE = {"rotate": 0, "mirror": 1, "none": 2}
_GRID_CHARS = "#.BRbr"
_TERR_CHARS = {"b": 0, "r": 1, "n": 2}
_HEADER_KEYS = ("name", "symmetry", "size")


class MapError(ConfigError):
    """A map or map request is invalid: the message names the map (file, line, column) and the problem."""


# --------------------------------------------------------------------------------------------
# The bank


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
        obs = np.ascontiguousarray(self.obstacles, dtype=np.uint8)
        if obs.ndim != 3:
            raise MapError(f"MapBank.obstacles must have shape (M, H, W), got {obs.shape}")
        m, h, w = obs.shape
        terr = np.ascontiguousarray(self.territory, dtype=np.int8)
        flags = np.ascontiguousarray(self.flags, dtype=np.int16)
        spawn = np.ascontiguousarray(self.spawn, dtype=np.uint8)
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
    """The ``(H, W)`` int8 halves rule: blue left, red right, self-image cells neutral (module docstring)."""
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


# --------------------------------------------------------------------------------------------
# Checks

Where = Callable[[int, int], str]


def _rowcol(r: int, c: int) -> str:
    return f"row {r} col {c}"


def _first_asymmetry(
    obs: np.ndarray, terr: np.ndarray, flags: np.ndarray, spawn: np.ndarray, symmetry: str, where: Where
) -> str | None:
    """A sentence describing the first violation of ``symmetry``, or ``None`` if the map is symmetric."""
    h, w = obs.shape
    bad = np.argwhere(obs != _image(obs, symmetry))
    if len(bad):
        r, c = (int(x) for x in bad[0])
        ir, ic = _image_rc(r, c, h, w, symmetry)

        def kind(v: int) -> str:
            return "an obstacle" if v else "free"

        return (
            f"{where(r, c)} is {kind(obs[r, c])} but its {symmetry} image {where(ir, ic)} "
            f"is {kind(obs[ir, ic])}"
        )
    bad = np.argwhere(_image(terr, symmetry) != _swap_territory(terr))
    if len(bad):
        r, c = (int(x) for x in bad[0])
        ir, ic = _image_rc(r, c, h, w, symmetry)
        want = _TERR_NAMES[int(_swap_territory(terr[r : r + 1, c : c + 1])[0, 0])]
        return (
            f"territory at {where(r, c)} is {_TERR_NAMES[terr[r, c]]} but at its {symmetry} image "
            f"{where(ir, ic)} it is {_TERR_NAMES[terr[ir, ic]]} (expected {want})"
        )
    br, bc = (int(x) for x in flags[0])
    rr, rc = (int(x) for x in flags[1])
    er, ec = _image_rc(br, bc, h, w, symmetry)
    if (rr, rc) != (er, ec):
        return (
            f"the red flag at {where(rr, rc)} is not the {symmetry} image of the blue flag at "
            f"{where(br, bc)} (expected {where(er, ec)})"
        )
    bad = np.argwhere(_image(spawn[0], symmetry) != spawn[1])
    if len(bad):
        r, c = (int(x) for x in bad[0])
        ir, ic = _image_rc(r, c, h, w, symmetry)
        if spawn[1, r, c]:
            return (
                f"red spawn cell at {where(r, c)} has no blue spawn cell at its {symmetry} image "
                f"{where(ir, ic)}"
            )
        return (
            f"blue spawn cell at {where(ir, ic)} has no red spawn cell at its {symmetry} image {where(r, c)}"
        )
    return None


def _validate(
    obs: np.ndarray,
    terr: np.ndarray,
    flags: np.ndarray,
    spawn: np.ndarray,
    symmetry: str,
    min_spawn: int,
    where: Where,
    label: str,
) -> None:
    """Raise :class:`MapError` (prefixed by ``label``) for the first broken map rule."""

    def fail(msg: str) -> MapError:
        return MapError(f"{label}: {msg}")

    h, w = obs.shape
    if obs.size and obs.max() > 1:
        raise fail("obstacles must be 0 or 1")
    if terr.size and (terr.min() < 0 or terr.max() > 2):
        raise fail("territory must be 0 (blue), 1 (red) or 2 (neutral)")
    if spawn.size and spawn.max() > 1:
        raise fail("spawn must be 0 or 1")
    for t in (0, 1):
        r, c = (int(x) for x in flags[t])
        if not (0 <= r < h and 0 <= c < w):
            raise fail(f"the {_TEAMS[t]} flag at row {r} col {c} is outside the {h}x{w} map")
    if symmetry != "none":
        msg = _first_asymmetry(obs, terr, flags, spawn, symmetry, where)
        if msg is not None:
            raise fail(f"not {symmetry}-symmetric: {msg}")
    for t in (0, 1):
        r, c = (int(x) for x in flags[t])
        if obs[r, c]:
            raise fail(f"the {_TEAMS[t]} flag at {where(r, c)} is on an obstacle")
        if terr[r, c] != t:
            raise fail(
                f"the {_TEAMS[t]} flag at {where(r, c)} is in {_TERR_NAMES[terr[r, c]]} territory; "
                f"it must be in {_TEAMS[t]} territory"
            )
    free = np.ascontiguousarray(obs == 0, dtype=np.uint8)
    queue = np.empty(h * w, dtype=np.int32)
    dists = np.empty((2, h, w), dtype=np.int32)
    for t in (0, 1):
        bfs_distances(free, int(flags[t, 0]), int(flags[t, 1]), dists[t], queue)
    br, bc = int(flags[0, 0]), int(flags[0, 1])
    rr, rc = int(flags[1, 0]), int(flags[1, 1])
    if dists[0, rr, rc] < 0:
        raise fail(
            f"the flags are not connected: the red flag at {where(rr, rc)} cannot be reached from the "
            f"blue flag at {where(br, bc)}"
        )
    for t in (0, 1):
        s = spawn[t] == 1
        team = _TEAMS[t]
        for mask, what in (
            (s & (obs == 1), "is on an obstacle"),
            (s & (terr != t), f"is not in {team} territory"),
        ):
            bad = np.argwhere(mask)
            if len(bad):
                r, c = (int(x) for x in bad[0])
                raise fail(f"{team} spawn cell at {where(r, c)} {what}")
        for u in (0, 1):
            fr_, fc_ = (int(x) for x in flags[u])
            if s[fr_, fc_]:
                raise fail(f"{team} spawn cell at {where(fr_, fc_)} is on the {_TEAMS[u]} flag")
        bad = np.argwhere(s & (dists[1 - t] < 0))
        if len(bad):
            r, c = (int(x) for x in bad[0])
            er, ec = (int(x) for x in flags[1 - t])
            raise fail(
                f"{team} spawn cell at {where(r, c)} cannot reach the {_TEAMS[1 - t]} flag at {where(er, ec)}"
            )
        n = int(s.sum())
        if n < min_spawn:
            raise fail(f"{team} has {n} spawn cells, fewer than min_spawn={min_spawn}")


def check_map(bank: MapBank, i: int, min_spawn: int = 1) -> None:
    """Check map ``i`` of ``bank`` against every map rule; raise :class:`MapError` naming the map and problem.

    Rules: flags on free cells of their own territory and connected to each other; every spawn cell
    free, in its team's territory, off the flags and connected to the enemy flag; at least
    ``min_spawn`` spawn cells per team; the bank's symmetry (unless ``"none"``).
    """
    if not -len(bank) <= i < len(bank):
        raise MapError(f"map index {i} is out of range for a bank of {len(bank)} maps")
    _validate(
        bank.obstacles[i],
        bank.territory[i],
        bank.flags[i],
        bank.spawn[i],
        bank.symmetry,
        min_spawn,
        _rowcol,
        f"map {bank.names[i]!r}",
    )


# --------------------------------------------------------------------------------------------
# Random generation

_OK, _NEED_MORE, _LOW_COVER, _NO_FLAG = 0, 1, 2, 3
_FAIL_REASONS = {
    _LOW_COVER: "the obstacle cover could not reach the target without walling off the flags or spawn cells",
    _NO_FLAG: "no free blue cell was left for the flag",
}


@njit(cache=True)
def _sample_layout(
    terr: np.ndarray,
    sym: int,
    target: int,
    lo: int,
    hi: int,
    need_blue: int,
    max_attempts: int,
    u: np.ndarray,
    obs: np.ndarray,
    tmp: np.ndarray,
    fr: np.ndarray,
    labels: np.ndarray,
    queue: np.ndarray,
    sizes: np.ndarray,
    mark: np.ndarray,
    flag: np.ndarray,
) -> int:
    """Sample one symmetric obstacle layout and the blue flag from the uniform numbers ``u``.

    Writes ``obs`` (H, W) and ``flag`` (row, col); returns a status code (``_OK``, ``_NEED_MORE``
    when ``u`` ran out, ``_LOW_COVER``, ``_NO_FLAG``).
    """
    h, w = obs.shape
    nu = u.shape[0]
    k = 0
    lw = (w + 1) // 2
    hmax = max(1, h // 3)
    wmax = max(1, w // 4)
    for r in range(h):
        for c in range(w):
            obs[r, c] = 0
    count = 0
    attempts = 0
    while target - count > 1 and attempts < max_attempts:
        attempts += 1
        if k + 4 > nu:
            return _NEED_MORE
        rh = 1 + min(int(u[k] * hmax), hmax - 1)
        rw = 1 + min(int(u[k + 1] * wmax), wmax - 1)
        rc = min(int(u[k + 2] * h), h - 1)
        cc = min(int(u[k + 3] * lw), lw - 1)
        k += 4
        room = target - count + 1  # size the rectangle to the remaining need; pocket filling may add more
        while 2 * rh * rw > room and (rh > 1 or rw > 1):
            if rh >= rw:
                rh = (rh + 1) // 2
            else:
                rw = (rw + 1) // 2
        r0 = max(0, rc - (rh - 1) // 2)
        r1 = min(h, rc - (rh - 1) // 2 + rh)
        c0 = max(0, cc - (rw - 1) // 2)
        c1 = min(lw, cc - (rw - 1) // 2 + rw)
        for r in range(h):
            for c in range(w):
                tmp[r, c] = obs[r, c]
        changed = False
        for r in range(r0, r1):
            for c in range(c0, c1):
                ir = h - 1 - r if sym == 0 else r
                ic = w - 1 - c
                if tmp[r, c] == 0 or tmp[ir, ic] == 0:
                    changed = True
                tmp[r, c] = 1
                tmp[ir, ic] = 1
        if not changed:
            continue
        for r in range(h):
            for c in range(w):
                fr[r, c] = 1 - tmp[r, c]
        n = label_components(fr, labels, queue, sizes)
        for j in range(n):
            mark[j] = 0
        for r in range(h):
            for c in range(w):
                j = labels[r, c]
                if j >= 0 and terr[r, c] == 0:
                    ir = h - 1 - r if sym == 0 else r
                    ic = w - 1 - c
                    if labels[ir, ic] == j:
                        mark[j] = 1
        best = -1
        best_size = 0
        for j in range(n):
            if mark[j] == 1 and sizes[j] > best_size:
                best = j
                best_size = sizes[j]
        if best < 0:
            continue
        new_count = 0
        blue = 0
        for r in range(h):
            for c in range(w):
                if labels[r, c] != best:
                    new_count += 1
                elif terr[r, c] == 0:
                    blue += 1
        if new_count > hi or blue < need_blue:
            continue
        for r in range(h):
            for c in range(w):
                obs[r, c] = 1 if labels[r, c] != best else 0
        count = new_count
    if count < lo:
        return _LOW_COVER
    cmin = w
    for r in range(h):
        for c in range(w):
            if terr[r, c] == 0 and obs[r, c] == 0 and c < cmin:
                cmin = c
    if cmin == w:
        return _NO_FLAG
    band = max(1, (w // 2) // 3)
    cnt = 0
    for r in range(h):
        for c in range(w):
            if terr[r, c] == 0 and obs[r, c] == 0 and c < cmin + band:
                cnt += 1
    if k + 1 > nu:
        return _NEED_MORE
    pick = min(int(u[k] * cnt), cnt - 1)
    for r in range(h):
        for c in range(w):
            if terr[r, c] == 0 and obs[r, c] == 0 and c < cmin + band:
                if pick == 0:
                    flag[0] = r
                    flag[1] = c
                    return _OK
                pick -= 1
    return _NO_FLAG  # pragma: no cover - unreachable


class _Plan:
    """Everything derived from (cfg, min_spawn) that is shared by the maps of one request."""

    def __init__(self, cfg: MapConfig, min_spawn: int) -> None:
        cfg.validate("map")
        if isinstance(min_spawn, bool) or not isinstance(min_spawn, (int, np.integer)) or min_spawn < 0:
            raise MapError(f"min_spawn = {min_spawn!r} is not allowed; expected an integer >= 0")
        self.cfg = cfg
        self.min_spawn = int(min_spawn)
        h, w = cfg.height, cfg.width
        n = h * w
        self.terr = default_territory(h, w, cfg.symmetry)
        self.sym_code = _SYM_CODE[cfg.symmetry]
        self.target = int(round(cfg.obstacle_density * n))
        self.tol = max(1, int(round(0.02 * n)))
        self.hi = min(n, self.target + self.tol)
        self.lo = max(0, self.target - self.tol)
        self.need_blue = self.min_spawn + 1
        self.max_attempts = 64 + 2 * n
        blue_cells = int((self.terr == 0).sum())
        where = f"on a {h}x{w} {cfg.symmetry} map"
        if self.need_blue > blue_cells:
            raise MapError(
                f"min_spawn={min_spawn} is impossible {where}: blue territory has {blue_cells} cells, one of "
                f"them the flag, so at most {blue_cells - 1} spawn cells per team"
            )
        most_free = min(blue_cells, (n - self.lo) // 2)
        if self.need_blue > most_free:
            raise MapError(
                f"min_spawn={min_spawn} is impossible with map.obstacle_density={cfg.obstacle_density} "
                f"{where}: at least {self.lo} of {n} cells are obstacles, leaving at most {most_free} "
                "free cells per territory, one of them the flag"
            )
        self.obs = np.zeros((h, w), dtype=np.uint8)
        self.tmp = np.zeros((h, w), dtype=np.uint8)
        self.fr = np.zeros((h, w), dtype=np.uint8)
        self.labels = np.zeros((h, w), dtype=np.int32)
        self.queue = np.zeros(n, dtype=np.int32)
        self.sizes = np.zeros(n, dtype=np.int32)
        self.mark = np.zeros(n, dtype=np.int8)
        self.flag = np.zeros(2, dtype=np.int64)

    def sample(self, entropy: Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One map from ``entropy``: ``(obstacles (H, W), flags (2, 2), spawn (2, H, W))``.

        Resamples with derived seeds at most :data:`MAX_TRIES` times, then raises :class:`MapError`.
        """
        cfg = self.cfg
        reasons: dict[int, int] = {}
        for attempt in range(MAX_TRIES):
            ent = [int(e) for e in entropy] + ([attempt] if attempt else [])
            rng = np.random.default_rng(np.random.SeedSequence(ent))
            u = rng.random(256)
            while True:
                status = _sample_layout(
                    self.terr, self.sym_code, self.target, self.lo, self.hi, self.need_blue,
                    self.max_attempts, u, self.obs, self.tmp, self.fr, self.labels, self.queue,
                    self.sizes, self.mark, self.flag,
                )  # fmt: skip
                if status != _NEED_MORE:
                    break
                u = np.concatenate([u, rng.random(3 * len(u))])
            if status == _OK:
                return self._finish()
            reasons[status] = reasons.get(status, 0) + 1
        why = "; ".join(f"{_FAIL_REASONS[s]} ({k} of {MAX_TRIES} tries)" for s, k in sorted(reasons.items()))
        raise MapError(
            f"map.obstacle_density={cfg.obstacle_density} with min_spawn={self.min_spawn} leaves no "
            f"connected layout on a {cfg.height}x{cfg.width} {cfg.symmetry} map after {MAX_TRIES} tries: "
            f"{why}"
        )

    def _finish(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        h, w = self.cfg.height, self.cfg.width
        obs = self.obs.copy()
        br, bc = int(self.flag[0]), int(self.flag[1])
        flags = np.array([[br, bc], _image_rc(br, bc, h, w, self.cfg.symmetry)], dtype=np.int16)
        spawn = np.zeros((2, h, w), dtype=np.uint8)
        spawn[0] = (obs == 0) & (self.terr == 0)
        spawn[0, br, bc] = 0
        spawn[1] = _image(spawn[0], self.cfg.symmetry)
        return obs, flags, spawn


def _check_seed(seed: Any, name: str) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise MapError(f"{name} = {seed!r} is not allowed; expected an integer >= 0")
    return int(seed)


def generate_map(cfg: MapConfig, seed: int, min_spawn: int = 1) -> MapBank:
    """One random fair map (a bank of 1, named ``random-<seed>``), deterministic from ``(cfg, seed)``.

    Uses ``cfg.height``, ``cfg.width``, ``cfg.symmetry`` and ``cfg.obstacle_density``; each team
    gets at least ``min_spawn`` spawn cells. Raises :class:`MapError` when no layout is found (after
    :data:`MAX_TRIES` samples) or at once when the request is impossible.
    """
    seed = _check_seed(seed, "seed")
    plan = _Plan(cfg, min_spawn)
    obs, flags, spawn = plan.sample([seed])
    return MapBank(
        obstacles=obs[None],
        territory=plan.terr[None],
        flags=flags[None],
        spawn=spawn[None],
        names=(f"random-{seed}",),
        symmetry=cfg.symmetry,
    )


def generate_bank(cfg: MapConfig, min_spawn: int = 1) -> MapBank:
    """``cfg.bank_size`` random fair maps; map ``i``, ``random-<bank_seed>-<i>``, from ``(bank_seed, i)``.

    A bank of ``n`` maps is therefore a prefix of a bank of ``n + k`` with the same config.
    """
    plan = _Plan(cfg, min_spawn)
    m, h, w = cfg.bank_size, cfg.height, cfg.width
    seed = _check_seed(cfg.bank_seed, "map.bank_seed")
    obstacles = np.empty((m, h, w), dtype=np.uint8)
    flags = np.empty((m, 2, 2), dtype=np.int16)
    spawn = np.empty((m, 2, h, w), dtype=np.uint8)
    for i in range(m):
        obstacles[i], flags[i], spawn[i] = plan.sample([seed, i])
    return MapBank(
        obstacles=obstacles,
        territory=np.broadcast_to(plan.terr, (m, h, w)),
        flags=flags,
        spawn=spawn,
        names=tuple(f"random-{seed}-{i}" for i in range(m)),
        symmetry=cfg.symmetry,
    )


# --------------------------------------------------------------------------------------------
# Disk cache and loading


def _cache_key(cfg: MapConfig, min_spawn: int) -> str:
    return json.dumps(
        {
            "generator_version": GENERATOR_VERSION,
            "height": cfg.height,
            "width": cfg.width,
            "symmetry": cfg.symmetry,
            "obstacle_density": float(cfg.obstacle_density).hex(),
            "bank_size": cfg.bank_size,
            "bank_seed": cfg.bank_seed,
            "min_spawn": int(min_spawn),
        },
        sort_keys=True,
    )


def _cache_dir(cfg: MapConfig) -> Path:
    if cfg.cache_dir:
        return Path(cfg.cache_dir).expanduser()
    env = os.environ.get("HRLCTF_CACHE")
    if env:
        return Path(env).expanduser()
    return Path.home() / ".cache" / "hrlctf" / "maps"


def cache_path(cfg: MapConfig, min_spawn: int = 1) -> Path:
    """Where :func:`load_bank` caches the generated bank of ``(cfg, min_spawn)``.

    The folder is ``cfg.cache_dir``, or ``$HRLCTF_CACHE`` when that is empty, or
    ``~/.cache/hrlctf/maps``; the file name holds a hash of the generation fields of ``cfg``,
    ``min_spawn`` and :data:`GENERATOR_VERSION`.
    """
    digest = hashlib.sha256(_cache_key(cfg, min_spawn).encode()).hexdigest()[:24]
    return _cache_dir(cfg) / f"bank-{cfg.height}x{cfg.width}-{cfg.symmetry}-{digest}.npz"


def _bank_digest(bank: MapBank) -> str:
    h = hashlib.sha256()
    for a in (bank.obstacles, bank.territory, bank.flags, bank.spawn):
        h.update(str(a.shape).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    h.update("\n".join(bank.names).encode())
    h.update(bank.symmetry.encode())
    return h.hexdigest()


def _save_cache(bank: MapBank, path: Path, key: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(
                f,
                obstacles=bank.obstacles,
                territory=bank.territory,
                flags=bank.flags,
                spawn=bank.spawn,
                names=np.array(bank.names, dtype=str),
                symmetry=np.array(bank.symmetry),
                key=np.array(key),
                digest=np.array(_bank_digest(bank)),
            )
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _load_cache(path: Path, key: str, cfg: MapConfig) -> MapBank:
    with np.load(path, allow_pickle=False) as z:
        if str(z["key"]) != key:
            raise ValueError("cache key mismatch")
        bank = MapBank(
            obstacles=z["obstacles"],
            territory=z["territory"],
            flags=z["flags"],
            spawn=z["spawn"],
            names=tuple(str(n) for n in z["names"]),
            symmetry=str(z["symmetry"]),
        )
        digest = str(z["digest"])
    if digest != _bank_digest(bank):
        raise ValueError("content digest mismatch")
    if (len(bank), bank.height, bank.width, bank.symmetry) != (
        cfg.bank_size,
        cfg.height,
        cfg.width,
        cfg.symmetry,
    ):
        raise ValueError("bank shape mismatch")
    return bank


def shipped_maps() -> dict[str, Path]:
    """The example maps shipped with the package, by name (file stem)."""
    return {p.stem: p for p in sorted(SHIPPED_MAPS_DIR.glob("*.txt"))}


def resolve_map_path(name: str | os.PathLike[str]) -> Path:
    """The file of a ``map.files`` entry: an existing path, else a shipped map (``arena``, ``arena.txt``)."""
    p = Path(name).expanduser()
    if p.is_file():
        return p
    shipped = shipped_maps()
    stem = p.stem if p.suffix == ".txt" else p.name
    if p.parent == Path(".") and stem in shipped:
        return shipped[stem]
    raise MapError(
        f"map file {str(name)!r} does not exist; give a path or a shipped map: "
        f"{', '.join(shipped) or '(none)'}"
    )


def load_bank(cfg: MapConfig, min_spawn: int = 1, *, use_cache: bool = True) -> MapBank:
    """The maps of a game.

    With ``cfg.files`` non-empty, read those text files (paths, or names of shipped maps), check
    that each is ``cfg.height x cfg.width`` and passes :func:`check_map` with ``min_spawn``, and
    concatenate them (mixed symmetries give ``"none"``). Otherwise return :func:`generate_bank`,
    cached as ``.npz`` at :func:`cache_path` (written atomically; an unreadable, corrupt or
    mismatching cache file is regenerated with a warning; an unwritable cache folder only warns).
    """
    cfg.validate("map")
    if cfg.files:
        banks = []
        for f in cfg.files:
            path = resolve_map_path(f)
            bank = read_map_file(path)
            if (bank.height, bank.width) != (cfg.height, cfg.width):
                raise MapError(
                    f"{path}: the map is {bank.height}x{bank.width} but map.height x map.width is "
                    f"{cfg.height}x{cfg.width}"
                )
            try:
                check_map(bank, 0, min_spawn)
            except MapError as e:
                raise MapError(f"{path}: {e}") from None
            banks.append(bank)
        return MapBank.concat(banks)
    plan_check = _Plan(cfg, min_spawn)  # fail fast on impossible requests, before touching the cache
    del plan_check
    if not use_cache:
        return generate_bank(cfg, min_spawn)
    key = _cache_key(cfg, min_spawn)
    path = cache_path(cfg, min_spawn)
    if path.exists():
        try:
            return _load_cache(path, key, cfg)
        except Exception as e:  # any damage: regenerate rather than trust the file
            warnings.warn(
                f"map cache {path} is unreadable ({type(e).__name__}: {e}); regenerating it", stacklevel=2
            )
    bank = generate_bank(cfg, min_spawn)
    try:
        _save_cache(bank, path, key)
    except OSError as e:
        warnings.warn(f"could not write the map cache {path}: {e}", stacklevel=2)
    return bank


# --------------------------------------------------------------------------------------------
# Text format

_SIZE_RE = re.compile(r"^(\d+)\s*[xX]\s*(\d+)$")


def parse_map(text: str, name: str = "<string>", *, source: str | None = None) -> MapBank:
    """Parse one map in the text format (module docstring) into a bank of 1.

    ``name`` is the map's name unless the text has a ``name:`` header; ``source`` (default
    ``name``) labels error messages, which give the line and column. The map must pass
    :func:`check_map` with ``min_spawn=1``.
    """
    src = source if source is not None else name

    def fail(msg: str, line: int | None = None, col: int | None = None) -> MapError:
        loc = src
        if line is not None:
            loc += f" line {line}"
        if col is not None:
            loc += f" col {col}"
        return MapError(f"{loc}: {msg}")

    headers: dict[str, tuple[str, int]] = {}
    grid: list[tuple[int, int, str]] = []  # (line number, indentation, cells)
    terr_rows: list[tuple[int, int, str]] = []
    terr_line = 0
    section = "header"  # header -> grid -> after_grid -> territory -> after_territory
    for ln, raw in enumerate(text.splitlines(), 1):
        line = raw.split(";", 1)[0].rstrip()
        body = line.lstrip()
        indent = len(line) - len(body)
        if not body:
            if section == "grid":
                section = "after_grid"
            elif section == "territory" and terr_rows:
                section = "after_territory"
            continue
        if ":" in body:
            key, _, value = body.partition(":")
            key, value = key.strip().lower(), value.strip()
            if key == "territory":
                if section == "header":
                    raise fail("the 'territory:' block must come after the grid", ln)
                if section in ("territory", "after_territory"):
                    raise fail("a second 'territory:' block; a map has at most one", ln)
                if value:
                    raise fail("'territory:' takes no value; put its rows (b r n) on the lines below it", ln)
                section, terr_line = "territory", ln
                continue
            if section != "header":
                raise fail(f"header line '{key}:' must come before the grid", ln)
            if key not in _HEADER_KEYS:
                raise fail(
                    f"unknown header {key!r}; allowed: {', '.join(_HEADER_KEYS)} "
                    "(and 'territory:' after the grid)",
                    ln,
                )
            if key in headers:
                raise fail(f"header {key!r} given twice (first on line {headers[key][1]})", ln)
            if not value:
                raise fail(f"header {key!r} needs a value", ln)
            headers[key] = (value, ln)
            continue
        if section in ("header", "grid"):
            section = "grid"
            grid.append((ln, indent, body))
        elif section == "territory":
            terr_rows.append((ln, indent, body))
        elif section == "after_grid":
            raise fail(
                "grid rows after a blank line; the grid must be one block of rows without blank lines", ln
            )
        else:
            raise fail("unexpected text after the territory block", ln)

    if not grid:
        raise fail("no map grid found; draw one line per row with the characters # . B R b r")
    for ln, indent, row in grid:
        for j, ch in enumerate(row):
            if ch not in _GRID_CHARS:
                raise fail(f"unknown character {ch!r}; allowed: {' '.join(_GRID_CHARS)}", ln, indent + j + 1)
    h, w = len(grid), len(grid[0][2])
    for ln, _, row in grid[1:]:
        if len(row) != w:
            raise fail(
                f"row has {len(row)} cells but the first row (line {grid[0][0]}) has {w}; all rows must "
                "have the same length",
                ln,
            )

    def where(r: int, c: int) -> str:
        ln, indent, _ = grid[r]
        return f"line {ln} col {indent + c + 1}"

    if "size" in headers:
        value, ln = headers["size"]
        m = _SIZE_RE.match(value)
        if not m:
            raise fail(f"size: {value!r} is not allowed; expected HEIGHTxWIDTH, e.g. 20x20", ln)
        if (int(m.group(1)), int(m.group(2))) != (h, w):
            raise fail(f"size: {value} declared but the grid is {h}x{w} (rows x columns)", ln)
    declared = None
    if "symmetry" in headers:
        value, ln = headers["symmetry"]
        if value not in SYMMETRIES:
            raise fail(f"symmetry: {value!r} is not allowed; expected rotate, mirror or none", ln)
        declared = value
    map_name = headers["name"][0] if "name" in headers else name

    cells = np.array([list(row) for _, _, row in grid], dtype="<U1").reshape(h, w)
    obs = (cells == "#").astype(np.uint8)
    flags = np.zeros((2, 2), dtype=np.int16)
    for t, ch in enumerate("BR"):
        pos = np.argwhere(cells == ch)
        if len(pos) == 0:
            raise fail(f"no {_TEAMS[t]} flag {ch!r}; a map needs exactly one B and one R")
        if len(pos) > 1:
            r, c = (int(x) for x in pos[1])
            ln, indent, _ = grid[r]
            raise fail(
                f"a second {_TEAMS[t]} flag {ch!r} (the first is at {where(*(int(x) for x in pos[0]))}); "
                "a map has exactly one",
                ln,
                indent + c + 1,
            )
        flags[t] = pos[0]
    has = [bool((cells == ch).any()) for ch in "br"]
    explicit_spawn = None
    if has[0] != has[1]:
        given, missing = ("b", "r") if has[0] else ("r", "b")
        raise fail(
            f"the grid has {given!r} spawn cells but no {missing!r} ones; draw both teams' spawn cells or "
            "neither (then each team spawns on the free cells of its territory that reach the enemy flag)"
        )
    if has[0]:
        explicit_spawn = np.stack([cells == "b", cells == "r"]).astype(np.uint8)

    explicit_terr = None
    if terr_line:
        if len(terr_rows) != h:
            raise fail(f"the territory block has {len(terr_rows)} rows but the grid has {h}", terr_line)
        explicit_terr = np.empty((h, w), dtype=np.int8)
        for r, (ln, indent, row) in enumerate(terr_rows):
            for j, ch in enumerate(row):
                if ch not in _TERR_CHARS:
                    raise fail(f"unknown territory character {ch!r}; allowed: b r n", ln, indent + j + 1)
            if len(row) != w:
                raise fail(f"territory row has {len(row)} cells but the grid has {w} columns", ln)
            explicit_terr[r] = [_TERR_CHARS[ch] for ch in row]

    def layout(sym: str) -> tuple[np.ndarray, np.ndarray]:
        terr = explicit_terr if explicit_terr is not None else default_territory(h, w, sym)
        spawn = explicit_spawn if explicit_spawn is not None else default_spawn(obs, terr, flags)
        return terr, spawn

    if declared is not None:
        symmetry = declared
        terr, spawn = layout(symmetry)
    else:
        problems = []
        for symmetry in ("rotate", "mirror"):
            terr, spawn = layout(symmetry)
            msg = _first_asymmetry(obs, terr, flags, spawn, symmetry, where)
            if msg is None:
                break
            problems.append(f"{symmetry}: {msg}")
        else:
            raise fail(
                f"the map is neither rotate- nor mirror-symmetric ({'; '.join(problems)}); add a line "
                "'symmetry: none' before the grid to allow an asymmetric map"
            )
    _validate(obs, terr, flags, spawn, symmetry, 1, where, src)
    return MapBank(
        obstacles=obs[None],
        territory=terr[None],
        flags=flags[None],
        spawn=spawn[None],
        names=(map_name,),
        symmetry=symmetry,
    )


def read_map_file(path: str | os.PathLike[str]) -> MapBank:
    """Read one text map file (a bank of 1 named after the file stem unless it has a ``name:`` header)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapError(f"map file {str(p)!r} does not exist") from None
    except UnicodeDecodeError as e:
        raise MapError(f"map file {str(p)!r} is not UTF-8 text: {e}") from None
    except OSError as e:
        raise MapError(f"map file {str(p)!r} cannot be read: {e}") from None
    return parse_map(text, name=p.stem, source=str(p))


def format_map(bank: MapBank, i: int = 0) -> str:
    """Map ``i`` of ``bank`` in the text format; ``parse_map(format_map(bank, i)) == bank.subset([i])``.

    Spawn cells are drawn as ``b``/``r`` only when they differ from the default rule, and a
    ``territory:`` block is written only when the territory differs from the default halves.
    """
    if not -len(bank) <= i < len(bank):
        raise MapError(f"map index {i} is out of range for a bank of {len(bank)} maps")
    name = bank.names[i]
    if not name or name != name.strip() or any(ch in name for ch in ";\n\r"):
        raise MapError(
            f"map name {name!r} cannot be written: it must be non-empty, without ';', line breaks or "
            "edge spaces"
        )
    obs, terr, flags, spawn = bank.obstacles[i], bank.territory[i], bank.flags[i], bank.spawn[i]
    h, w = obs.shape
    cells = np.where(obs == 1, "#", ".").astype("<U1")
    if not np.array_equal(spawn, default_spawn(obs, terr, flags)):
        if (spawn[0] & spawn[1]).any():
            raise MapError(f"map {name!r} cannot be written: a cell is a spawn cell of both teams")
        cells[spawn[0] == 1] = "b"
        cells[spawn[1] == 1] = "r"
    for t, ch in enumerate("BR"):
        r, c = (int(x) for x in flags[t])
        if not (0 <= r < h and 0 <= c < w):
            raise MapError(f"map {name!r} cannot be written: the {_TEAMS[t]} flag is outside the map")
        cells[r, c] = ch
    lines = [
        "; hrlctf map: # obstacle, . free, B/R flags, b/r spawn cells (format: hrlctf.game.maps)",
        f"name: {name}",
        f"symmetry: {bank.symmetry}",
        f"size: {h}x{w}",
    ]
    lines += ["".join(row) for row in cells]
    if not np.array_equal(terr, default_territory(h, w, bank.symmetry)):
        lines.append("territory:")
        lines += ["".join("brn"[v] for v in row) for row in terr]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# Statistics


def map_stats(bank: MapBank) -> dict[str, Any]:
    """Fairness and difficulty figures of a bank, as a dict of plain numbers.

    Keys: ``n_maps``, ``height``, ``width``, ``symmetry``; ``cover_mean/min/max/std`` (obstacle
    fraction of all cells); ``free_diff_mean/max`` (``|free blue - free red|`` territory cells as a
    fraction of all free territory cells); ``spawn_min/mean`` (spawn cells per team);
    ``flag_distance_mean/min/max`` (path length between the flags, over connected maps);
    ``flags_disconnected`` (maps whose flags cannot reach each other);
    ``spawn_distance_diff_mean/max`` (difference between the teams' mean path length from spawn
    cells to the enemy flag).
    """
    m, h, w = bank.obstacles.shape
    obs = bank.obstacles.reshape(m, -1)
    cover = obs.mean(axis=1)
    free = bank.obstacles == 0
    fb = (free & (bank.territory == 0)).sum(axis=(1, 2))
    fr_ = (free & (bank.territory == 1)).sum(axis=(1, 2))
    free_diff = np.abs(fb - fr_) / np.maximum(1, fb + fr_)
    spawn_n = bank.spawn.sum(axis=(2, 3))
    dist = np.empty((h, w), dtype=np.int32)
    queue = np.empty(h * w, dtype=np.int32)
    flag_d = np.full(m, -1, dtype=np.int64)
    sdiff = np.zeros(m)
    means = np.zeros(2)
    for i in range(m):
        grid = np.ascontiguousarray(free[i], dtype=np.uint8)
        for t in (0, 1):
            er, ec = (int(x) for x in bank.flags[i, 1 - t])
            bfs_distances(grid, er, ec, dist, queue)
            if t == 1:
                br, bc = (int(x) for x in bank.flags[i, 1])
                flag_d[i] = dist[br, bc]
            d = dist[(bank.spawn[i, t] == 1) & (dist >= 0)]
            means[t] = d.mean() if d.size else 0.0
        sdiff[i] = abs(means[0] - means[1])
    conn = flag_d >= 0
    fd = flag_d[conn]
    return {
        "n_maps": int(m),
        "height": int(h),
        "width": int(w),
        "symmetry": bank.symmetry,
        "cover_mean": float(cover.mean()),
        "cover_min": float(cover.min()),
        "cover_max": float(cover.max()),
        "cover_std": float(cover.std()),
        "free_diff_mean": float(free_diff.mean()),
        "free_diff_max": float(free_diff.max()),
        "spawn_min": int(spawn_n.min()),
        "spawn_mean": float(spawn_n.mean()),
        "flag_distance_mean": float(fd.mean()) if fd.size else float("nan"),
        "flag_distance_min": int(fd.min()) if fd.size else -1,
        "flag_distance_max": int(fd.max()) if fd.size else -1,
        "flags_disconnected": int((~conn).sum()),
        "spawn_distance_diff_mean": float(sdiff.mean()),
        "spawn_distance_diff_max": float(sdiff.max()),
    }
