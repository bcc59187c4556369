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

Random maps are described in :mod:`hrlctf.game.maps.generate`; ``map.asymmetric`` mixes asymmetric ones
(symmetry ``"none"``, still connected) into a bank.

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
import warnings
from pathlib import Path

import numpy as np

from hrlctf.game.config import MapConfig
from hrlctf.game.state import check_memory

from ...atomic_file import atomic_file
from .bank import SYMMETRIES, MapBank, MapError, default_spawn, default_territory
from .checks import check_map, check_pool, map_stats
from .generate import _LOW_COVER as _LOW_COVER  # re-exported: tests read it here
from .generate import MAX_TRIES, _Plan, asymmetric_maps, generate_bank, generate_map
from .text import format_map, parse_map, read_map_file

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
    "asymmetric_maps",
    "load_bank",
    "bank_bytes",
    "cache_path",
    "parse_map",
    "read_map_file",
    "format_map",
    "check_map",
    "check_pool",
    "map_stats",
    "shipped_maps",
    "resolve_map_path",
]

#: Bump when generation changes in any way that alters the maps (invalidates the disk cache).
GENERATOR_VERSION = 1
#: Folder of the example maps shipped with the package.
SHIPPED_MAPS_DIR = Path(__file__).resolve().parent.parent.parent / "maps"

# --------------------------------------------------------------------------------------------
# Disk cache and loading


def _cache_key(cfg: MapConfig, min_spawn: int) -> str:
    extra = {"asymmetric": float(cfg.asymmetric).hex()} if cfg.asymmetric else {}  # old keys stay valid
    return json.dumps(
        {
            **extra,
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
    with atomic_file(path, "wb", prefix=".tmp-", suffix=".npz") as f:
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
        "none" if asymmetric_maps(cfg).any() else cfg.symmetry,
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


def bank_bytes(cfg: MapConfig) -> int:
    """An estimate of the memory generating the bank of ``cfg`` takes: its arrays (obstacles, territory, two spawn
    masks, flags) twice over (the maps as made and the stacked bank), plus the labels of the pool check."""
    per_map = 4 * cfg.height * cfg.width + 8
    return cfg.bank_size * (2 * per_map + 4 * cfg.height * cfg.width)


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
    check_memory(bank_bytes(cfg), "map.bank_size", cfg.bank_size,
                 f"a bank of {cfg.bank_size} maps of {cfg.height}x{cfg.width} (generated, checked and cached)")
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
