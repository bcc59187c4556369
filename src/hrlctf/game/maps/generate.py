"""Random maps, fair (symmetric) or asymmetric: :func:`generate_map` and :func:`generate_bank`, deterministic from
seeds.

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
sampling. An asymmetric map (``map.asymmetric``, the share of a bank's maps drawn so) places its rectangles
anywhere, without an image, keeps the largest free component holding both a blue and a red cell, and draws each
flag among the free cells of its own territory's back columns (blue: the leftmost, red: the rightmost); the
territory is the halves rule of symmetry ``"none"``. Map ``i`` of a bank uses ``SeedSequence([bank_seed, i])``
(retry ``k``: ``[bank_seed, i, k]``), so a bank of ``n`` maps is a prefix of a bank of ``n + k``; no global
random state is used.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import njit

from hrlctf.game.config import MapConfig
from hrlctf.game.paths import label_components

from .bank import MapBank, MapError, _image, _image_rc, default_territory

__all__ = ["MAX_TRIES", "asymmetric_maps", "generate_map", "generate_bank"]

#: How many layouts a random map may sample before :class:`MapError` is raised.
MAX_TRIES = 50
_SYM_CODE = {"rotate": 0, "mirror": 1, "none": 2}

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
    """Sample one obstacle layout and the flags from the uniform numbers ``u``: symmetric (``sym`` 0 rotate,
    1 mirror; the red flag is then the image of the blue one) or, with ``sym == 2``, asymmetric (rectangles
    anywhere, the kept component one holding both a blue and a red cell, each flag drawn at its own back).

    Writes ``obs`` (H, W) and ``flag`` (blue row, col, red row, col; the red pair only when asymmetric); returns
    a status code (``_OK``, ``_NEED_MORE`` when ``u`` ran out, ``_LOW_COVER``, ``_NO_FLAG``).
    """
    h, w = obs.shape
    nu = u.shape[0]
    k = 0
    asym = sym == 2
    lw = w if asym else (w + 1) // 2
    copies = 1 if asym else 2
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
        while copies * rh * rw > room and (rh > 1 or rw > 1):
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
                if tmp[r, c] == 0:
                    changed = True
                tmp[r, c] = 1
                if not asym:
                    ir = h - 1 - r if sym == 0 else r
                    ic = w - 1 - c
                    if tmp[ir, ic] == 0:
                        changed = True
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
                    if asym:
                        mark[j] |= 1
                    else:
                        ir = h - 1 - r if sym == 0 else r
                        ic = w - 1 - c
                        if labels[ir, ic] == j:
                            mark[j] = 3
                elif j >= 0 and terr[r, c] == 1 and asym:
                    mark[j] |= 2
        best = -1
        best_size = 0
        for j in range(n):
            if mark[j] == 3 and sizes[j] > best_size:
                best = j
                best_size = sizes[j]
        if best < 0:
            continue
        new_count = 0
        blue = 0
        red = 0
        for r in range(h):
            for c in range(w):
                if labels[r, c] != best:
                    new_count += 1
                elif terr[r, c] == 0:
                    blue += 1
                elif terr[r, c] == 1:
                    red += 1
        if new_count > hi or blue < need_blue or (asym and red < need_blue):
            continue
        for r in range(h):
            for c in range(w):
                obs[r, c] = 1 if labels[r, c] != best else 0
        count = new_count
    if count < lo:
        return _LOW_COVER
    for team in range(2 if asym else 1):
        status = _draw_flag(terr, obs, team, u, k, flag)
        if status != _OK:
            return status
        k += 1
    return _OK


@njit(cache=True)
def _draw_flag(terr: np.ndarray, obs: np.ndarray, team: int, u: np.ndarray, k: int, flag: np.ndarray) -> int:
    """Draw ``team``'s flag with ``u[k]`` among the free cells of its territory in the back band (the columns
    nearest its own edge: left for blue, right for red) into ``flag[2 * team : 2 * team + 2]``."""
    h, w = obs.shape
    edge = w
    for r in range(h):
        for c in range(w):
            if terr[r, c] == team and obs[r, c] == 0:
                d = c if team == 0 else w - 1 - c
                if d < edge:
                    edge = d
    if edge == w:
        return _NO_FLAG
    band = max(1, (w // 2) // 3)
    cnt = 0
    for r in range(h):
        for c in range(w):
            d = c if team == 0 else w - 1 - c
            if terr[r, c] == team and obs[r, c] == 0 and d < edge + band:
                cnt += 1
    if k + 1 > u.shape[0]:
        return _NEED_MORE
    pick = min(int(u[k] * cnt), cnt - 1)
    for r in range(h):
        for c in range(w):
            d = c if team == 0 else w - 1 - c
            if terr[r, c] == team and obs[r, c] == 0 and d < edge + band:
                if pick == 0:
                    flag[2 * team] = r
                    flag[2 * team + 1] = c
                    return _OK
                pick -= 1
    return _NO_FLAG  # pragma: no cover - unreachable


class _Plan:
    """Everything derived from (cfg, min_spawn, asymmetric) that is shared by the maps of one request."""

    def __init__(self, cfg: MapConfig, min_spawn: int, asymmetric: bool = False) -> None:
        cfg.validate("map")
        if isinstance(min_spawn, bool) or not isinstance(min_spawn, (int, np.integer)) or min_spawn < 0:
            raise MapError(f"min_spawn = {min_spawn!r} is not allowed; expected an integer >= 0")
        self.cfg = cfg
        self.min_spawn = int(min_spawn)
        h, w = cfg.height, cfg.width
        n = h * w
        self.symmetry = "none" if asymmetric else cfg.symmetry
        self.terr = default_territory(h, w, self.symmetry)
        self.sym_code = _SYM_CODE[self.symmetry]
        self.target = int(round(cfg.obstacle_density * n))
        self.tol = max(1, int(round(0.02 * n)))
        self.hi = min(n, self.target + self.tol)
        self.lo = max(0, self.target - self.tol)
        self.need_blue = self.min_spawn + 1
        self.max_attempts = 64 + 2 * n
        blue_cells = int((self.terr == 0).sum())
        where = f"on a {h}x{w} {'asymmetric' if asymmetric else cfg.symmetry} map"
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
        self.flag = np.zeros(4, dtype=np.int64)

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
            f"connected layout on a {cfg.height}x{cfg.width} {self.symmetry} map after {MAX_TRIES} tries: "
            f"{why}"
        )

    def _finish(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        h, w = self.cfg.height, self.cfg.width
        obs = self.obs.copy()
        br, bc = int(self.flag[0]), int(self.flag[1])
        spawn = np.zeros((2, h, w), dtype=np.uint8)
        spawn[0] = (obs == 0) & (self.terr == 0)
        spawn[0, br, bc] = 0
        if self.symmetry == "none":
            rr, rc = int(self.flag[2]), int(self.flag[3])
            spawn[1] = (obs == 0) & (self.terr == 1)
            spawn[1, rr, rc] = 0
        else:
            rr, rc = _image_rc(br, bc, h, w, self.symmetry)
            spawn[1] = _image(spawn[0], self.symmetry)
        return obs, np.array([[br, bc], [rr, rc]], dtype=np.int16), spawn


def _check_seed(seed: Any, name: str) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise MapError(f"{name} = {seed!r} is not allowed; expected an integer >= 0")
    return int(seed)


def asymmetric_maps(cfg: MapConfig) -> np.ndarray:
    """Which maps of the bank of ``cfg`` are asymmetric: a boolean ``(bank_size,)`` array, map ``i`` when
    ``floor((i + 1) * a) > floor(i * a)`` for ``a = cfg.asymmetric``, so the share is spread evenly through the bank
    (and through each of its prefixes) rather than put at one end."""
    a = float(cfg.asymmetric)
    i = np.arange(cfg.bank_size, dtype=np.float64)
    return np.floor((i + 1) * a + 1e-9) > np.floor(i * a + 1e-9)


def generate_map(cfg: MapConfig, seed: int, min_spawn: int = 1, *, asymmetric: bool = False) -> MapBank:
    """One random map (a bank of 1, named ``random-<seed>``), deterministic from ``(cfg, seed, asymmetric)``.

    Uses ``cfg.height``, ``cfg.width``, ``cfg.symmetry`` and ``cfg.obstacle_density``; each team
    gets at least ``min_spawn`` spawn cells. ``asymmetric`` draws a map with no symmetry (bank symmetry
    ``"none"``) that still passes every other rule of :func:`~hrlctf.game.maps.check_map`: one connected free
    area holding both flags and every spawn cell. Raises :class:`MapError` when no layout is found (after
    :data:`MAX_TRIES` samples) or at once when the request is impossible.
    """
    seed = _check_seed(seed, "seed")
    plan = _Plan(cfg, min_spawn, asymmetric=bool(asymmetric))
    obs, flags, spawn = plan.sample([seed])
    return MapBank(
        obstacles=obs[None],
        territory=plan.terr[None],
        flags=flags[None],
        spawn=spawn[None],
        names=(f"random-{seed}",),
        symmetry=plan.symmetry,
    )


def generate_bank(cfg: MapConfig, min_spawn: int = 1) -> MapBank:
    """``cfg.bank_size`` random maps; map ``i``, ``random-<bank_seed>-<i>``, from ``(bank_seed, i)``.

    The maps :func:`asymmetric_maps` picks (a share ``cfg.asymmetric`` of them) are asymmetric (see
    :func:`generate_map`), the others fair (symmetric); a bank with any asymmetric map has symmetry ``"none"``.
    A bank of ``n`` maps is a prefix of a bank of ``n + k`` with the same config.
    """
    asym = asymmetric_maps(cfg)
    plans = {False: _Plan(cfg, min_spawn)}
    if asym.any():
        plans[True] = _Plan(cfg, min_spawn, asymmetric=True)
    m, h, w = cfg.bank_size, cfg.height, cfg.width
    seed = _check_seed(cfg.bank_seed, "map.bank_seed")
    obstacles = np.empty((m, h, w), dtype=np.uint8)
    territory = np.empty((m, h, w), dtype=np.int8)
    flags = np.empty((m, 2, 2), dtype=np.int16)
    spawn = np.empty((m, 2, h, w), dtype=np.uint8)
    for i in range(m):
        plan = plans[bool(asym[i])]
        obstacles[i], flags[i], spawn[i] = plan.sample([seed, i])
        territory[i] = plan.terr
    return MapBank(
        obstacles=obstacles,
        territory=territory,
        flags=flags,
        spawn=spawn,
        names=tuple(f"random-{seed}-{i}" for i in range(m)),
        symmetry="none" if asym.any() else cfg.symmetry,
    )
