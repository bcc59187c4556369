"""The plain-text map format (described in the package docstring, :mod:`hrlctf.game.maps`):
:func:`parse_map`, :func:`read_map_file` and :func:`format_map`."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from .bank import _TEAMS, SYMMETRIES, MapBank, MapError, default_spawn, default_territory
from .checks import _first_asymmetry, _validate

__all__ = ["parse_map", "read_map_file", "format_map"]

_GRID_CHARS = "#.BRbr"
_TERR_CHARS = {"b": 0, "r": 1, "n": 2}
_HEADER_KEYS = ("name", "symmetry", "size")

_SIZE_RE = re.compile(r"^(\d+)\s*[xX]\s*(\d+)$")


def parse_map(text: str, name: str = "<string>", *, source: str | None = None) -> MapBank:
    """Parse one map in the text format (package docstring) into a bank of 1.

    ``name`` is the map's name unless the text has a ``name:`` header; ``source`` (default
    ``name``) labels error messages, which give the line and column. The map must pass
    :func:`check_map` with ``min_spawn=1``.
    """
    src = source if source is not None else name
    text = text.removeprefix("\ufeff")  # a UTF-8 byte order mark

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
        text = p.read_text(encoding="utf-8-sig")  # a leading UTF-8 byte order mark is dropped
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
