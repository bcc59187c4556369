"""The map rules every accepted map passes (:func:`check_map`, :func:`check_pool` for a whole bank at once) and a
bank's fairness figures (:func:`map_stats`)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hrlctf.game.paths import bfs_distances, label_maps

from .bank import _TEAMS, _TERR_NAMES, MapBank, MapError, _image, _image_rc, _swap_territory

__all__ = ["check_map", "check_pool", "map_stats"]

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


#: Maps checked at once by :func:`check_pool` (bounds its temporary arrays).
_CHUNK = 4096


def _bad_maps(bank: MapBank, sel: slice, min_spawn: int) -> np.ndarray:
    """A boolean per map of ``bank[sel]``: True where some rule of :func:`check_map` is broken (vectorised)."""
    obs, terr, flags, spawn = bank.obstacles[sel], bank.territory[sel], bank.flags[sel], bank.spawn[sel]
    m, h, w = obs.shape
    ax = (1, 2)
    bad = (obs > 1).any(axis=ax) | (terr < 0).any(axis=ax) | (terr > 2).any(axis=ax) | (spawn > 1).any(axis=(1, 2, 3))
    fr, fc = flags[..., 0].astype(np.int64), flags[..., 1].astype(np.int64)  # (M, 2)
    off = ((fr < 0) | (fr >= h) | (fc < 0) | (fc >= w)).any(axis=1)
    bad |= off
    fr, fc = np.clip(fr, 0, h - 1), np.clip(fc, 0, w - 1)
    rows = np.arange(m)[:, None]
    if bank.symmetry != "none":
        bad |= (obs != _image(obs, bank.symmetry)).any(axis=ax)
        bad |= (_image(terr, bank.symmetry) != _swap_territory(terr)).any(axis=ax)
        er, ec = (h - 1 - fr[:, 0]) if bank.symmetry == "rotate" else fr[:, 0], w - 1 - fc[:, 0]
        bad |= (fr[:, 1] != er) | (fc[:, 1] != ec)
        bad |= (_image(spawn[:, 0], bank.symmetry) != spawn[:, 1]).any(axis=ax)
    bad |= obs[rows, fr, fc].any(axis=1)
    bad |= (terr[rows, fr, fc] != np.array([0, 1])).any(axis=1)
    labels = np.empty(obs.shape, np.int32)  # 4-neighbour components of each map's free cells (-1: obstacle)
    work = np.empty(h * w, np.int32)
    label_maps(np.ascontiguousarray(obs == 0, dtype=np.uint8), labels, work, np.empty(h * w, np.int32))
    flag_label = labels[rows, fr, fc]  # (M, 2)
    bad |= flag_label[:, 0] != flag_label[:, 1]
    for t in (0, 1):
        s = spawn[:, t] == 1
        bad |= (s & (obs == 1)).any(axis=ax) | (s & (terr != t)).any(axis=ax)
        bad |= s[rows, fr, fc].any(axis=1)
        bad |= (s & (labels != flag_label[:, 1 - t, None, None])).any(axis=ax)
        bad |= s.sum(axis=ax) < min_spawn
    return bad


def check_pool(bank: MapBank, min_spawn: int = 1, label: str = "map pool") -> None:
    """Check every map of ``bank`` against the rules of :func:`check_map` at once (vectorised: a bank of
    thousands of maps takes milliseconds); raise :class:`MapError` naming ``label``, the first bad map's index and
    name and the rule it breaks."""
    for start in range(0, len(bank), _CHUNK):
        bad = np.flatnonzero(_bad_maps(bank, slice(start, start + _CHUNK), int(min_spawn)))
        if bad.size:
            break
    else:
        return
    i = start + int(bad[0])
    try:
        check_map(bank, i, min_spawn)
    except MapError as e:
        raise MapError(f"{label}: map {i} of {len(bank)} ({e})") from None
    raise MapError(f"{label}: map {i} of {len(bank)} ({bank.names[i]!r}) breaks a map rule")  # pragma: no cover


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
