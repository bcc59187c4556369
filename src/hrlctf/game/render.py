"""RGB rendering of games, map banks and animations (pure numpy + Pillow; no display needed).

Pictures use the world orientation of the engine: row 0 is at the top and the action "up"
(``ACTIONS[1]``, row - 1) moves a unit up in the picture. Drawing is vectorised: the map is a
per-cell colour array scaled up with contiguous row copies, and units, flags and markers are
pre-rendered anti-aliased sprites (cached per cell size) blended into their cell with slicing.

* :func:`render_frame` -- one game of a :class:`GameState`: map, flags, units, optional attack-range
  hint and death markers, optionally a team's observation beside it, and a status bar.
* :func:`map_sheet` -- a grid of the first maps of a :class:`~hrlctf.game.maps.MapBank`.
* :func:`save_animation` -- frames to a looping GIF (and an MP4 when ffmpeg is available).
"""

from __future__ import annotations

import functools
import math
import shutil
import subprocess
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .config import GameConfig
from .observe import EN_A, EN_F, EN_G, N_CHANNELS, OBST, OWN_A, OWN_F, OWN_G, TERR, VIS, team_frames
from .state import REASONS, GameState, StepResult

if TYPE_CHECKING:  # pragma: no cover
    from .maps import MapBank

__all__ = [
    "render_frame",
    "render_observation",
    "map_sheet",
    "save_animation",
    "ffmpeg_exe",
    "TEAM_COLORS",
    "TERRITORY_COLORS",
    "STATUS_H",
    "GAP",
    "OPTION_COLORS",
]

#: Territory tints: blue, red, neutral.
TERRITORY_COLORS = np.array([[197, 214, 255], [255, 207, 207], [212, 212, 212]], np.uint8)
#: Unit / flag colours of blue and red.
TEAM_COLORS = np.array([[30, 84, 214], [212, 38, 38]], np.uint8)
OBSTACLE_COLOR = np.array([52, 55, 64], np.uint8)
#: Cells of the observation panel outside the observing team's territory (enemy or neutral: the
#: observation does not tell them apart).
OTHER_COLOR = np.array([226, 226, 226], np.uint8)
BACKGROUND = np.array([24, 24, 30], np.uint8)
TEXT_COLOR = (232, 232, 232)
OUTLINE = np.array([15, 15, 20], np.uint8)
FLAG_RING = np.array([242, 188, 24], np.uint8)
HIDDEN_FACTOR = 0.42  # brightness of cells a team does not see
GAP = 4  # pixels between the map and the observation panel
#: Ring colours of a hierarchical controller's options (sub-policy k: ``OPTION_COLORS[k % 6]``).
OPTION_COLORS = np.array([[0, 170, 90], [255, 140, 0], [150, 60, 200], [0, 180, 200], [230, 50, 160],
                          [150, 110, 40]], np.uint8)
_TEAM_NAMES = ("blue", "red")


# --------------------------------------------------------------------------------------------
# Sprites: anti-aliased coverage masks (float32 in [0, 1]) of one cell, cached per size.


def _coverage(cell: int, inside, ss: int = 4) -> np.ndarray:
    """Mean of ``inside(x, y)`` over ss x ss sub-samples per pixel; x, y in cell units centred on 0."""
    g = (np.arange(cell * ss) + 0.5) / (cell * ss) - 0.5
    y, x = np.meshgrid(g, g, indexing="ij")
    m = inside(x, y).astype(np.float32)
    return m.reshape(cell, ss, cell, ss).mean(axis=(1, 3))


@functools.lru_cache(maxsize=16)
def _sprites(cell: int) -> dict[str, np.ndarray]:
    line = max(1.5 / cell, 0.07)  # outline / stroke width in cell units
    r = 0.33
    disc = _coverage(cell, lambda x, y: x * x + y * y <= r * r)
    disc_outline = _coverage(cell, lambda x, y: x * x + y * y <= (r + line) ** 2)
    big = 0.47
    thick = max(2.0 / cell, 0.12)
    d_out = _coverage(
        cell, lambda x, y: (np.abs(x) + np.abs(y) <= big) & (np.abs(x) + np.abs(y) >= big - thick)
    )
    d_dark = _coverage(
        cell,
        lambda x, y: (
            (np.abs(x) + np.abs(y) <= big + line * 0.7) & (np.abs(x) + np.abs(y) >= big - thick - line * 0.7)
        ),
    )
    ring_w = max(2.0 / cell, 0.09)
    o_w = max(2.5 / cell, 0.1)
    option = _coverage(cell, lambda x, y: (x * x + y * y <= 0.5**2) & (x * x + y * y >= (0.5 - o_w) ** 2))
    ring = _coverage(cell, lambda x, y: np.maximum(np.abs(x), np.abs(y)) >= 0.5 - ring_w)
    pole = _coverage(
        cell, lambda x, y: (np.abs(x + 0.2) <= max(0.9 / cell, 0.04)) & (y >= -0.36) & (y <= 0.36)
    )
    # a triangle hanging right from the top of the pole, tip at x = 0.3
    pennant = _coverage(cell, lambda x, y: (x >= -0.2) & (np.abs(y + 0.17) <= 0.19 * (1 - (x + 0.2) / 0.5)))
    cw = max(1.2 / cell, 0.06)
    cross = _coverage(
        cell,
        lambda x, y: (
            ((np.abs(x - y) <= cw * 1.414) | (np.abs(x + y) <= cw * 1.414))
            & (np.maximum(abs(x), abs(y)) <= 0.3)
        ),
    )
    return {
        "disc": disc,
        "disc_outline": disc_outline,
        "diamond": d_out,
        "diamond_outline": d_dark,
        "ring": ring,
        "pole": pole,
        "pennant": pennant,
        "cross": cross,
        "option": option,
    }


_LAYERS = {
    "ground": (("disc_outline", None), ("disc", "color")),
    "air": (("diamond_outline", None), ("diamond", "color")),
    "flag": (("ring", "ring"), ("pole", None), ("pennant", "color")),
    "cross": (("cross", "color"),),
    "option": (("option", "color"),),
}


@functools.lru_cache(maxsize=64)
def _sprite(
    cell: int, kind: str, color: tuple[int, int, int], strength: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """A composed sprite as (premultiplied colour + 0.5, 1 - alpha), both (cell, cell, .) float32."""
    masks = _sprites(cell)
    rgb = np.zeros((cell, cell, 3), np.float32)
    keep = np.ones((cell, cell, 1), np.float32)  # how much of the background survives
    for name, which in _LAYERS[kind]:
        a = masks[name][..., None] * strength
        col = {None: OUTLINE, "ring": FLAG_RING, "color": np.array(color)}[which].astype(np.float32)
        rgb = rgb * (1.0 - a) + col * a
        keep = keep * (1.0 - a)
    return rgb + 0.5, keep


def _paste(
    img: np.ndarray, r: int, c: int, cell: int, kind: str, color: np.ndarray, strength: float = 1.0
) -> None:
    """Blend sprite ``kind`` in ``color`` into grid cell (r, c) of ``img`` (in place)."""
    rgb, keep = _sprite(cell, kind, (int(color[0]), int(color[1]), int(color[2])), strength)
    view = img[r * cell : (r + 1) * cell, c * cell : (c + 1) * cell]
    view[:] = (view * keep + rgb).astype(np.uint8)


def _upscale_into(dst: np.ndarray, cells: np.ndarray, cell: int, grid: bool) -> np.ndarray:
    """Write (H, W, 3) colours scaled up to (H*cell, W*cell, 3) into ``dst``, with faint grid lines.

    One row of pixels per map row is built and then copied ``cell`` times with contiguous inner
    blocks (a broadcast with a 3-byte inner axis is ~25x slower). ``dst`` may be a strided view.
    """
    h, w, _ = cells.shape
    rows = np.repeat(cells, cell, axis=1)  # (h, w*cell, 3)
    if grid:
        g = rows[:, ::cell]
        g -= g // 9
    for r in range(h):
        dst[r * cell : (r + 1) * cell] = rows[r]
    if grid:
        g = dst[::cell]
        g -= g // 9
    return dst


def _shade(cells: np.ndarray, mask: np.ndarray, factor: float) -> None:
    cells[mask] = (cells[mask] * factor).astype(np.uint8)


# --------------------------------------------------------------------------------------------
# Text: glyphs rendered once with Pillow's default font, then pasted with numpy (fast).


@functools.lru_cache(maxsize=1)
def _font():
    from PIL import ImageFont

    return ImageFont.load_default()


_TEXT_H = 12


@functools.lru_cache(maxsize=256)
def _glyph(ch: str) -> tuple[np.ndarray, float]:
    """Coverage mask (_TEXT_H, w) of one character and its (fractional) advance in pixels."""
    from PIL import Image, ImageDraw

    font = _font()
    adv = float(font.getlength(ch))
    if ch == " ":
        adv = max(adv * 1.4, 3.5)
    im = Image.new("L", (int(math.ceil(adv)) + 3, _TEXT_H), 0)
    ImageDraw.Draw(im).text((0, -1), ch, fill=255, font=font)
    return np.asarray(im, np.float32) / 255.0, adv


def _draw_text(img: np.ndarray, x: int, y: int, text: str, color=TEXT_COLOR) -> int:
    """Draw ``text`` with its top-left at (x, y), clipped to ``img``; returns the end x."""
    col = np.asarray(color, np.float32)
    h_img, w_img = img.shape[:2]
    xf = float(x)
    for ch in text:
        mask, adv = _glyph(ch)
        xi = int(round(xf))
        gh, gw = mask.shape
        w = min(gw, w_img - xi)
        h = min(gh, h_img - y)
        if w <= 0:
            break
        if ch != " " and h > 0:
            view = img[y : y + h, xi : xi + w]
            a = mask[:h, :w, None]
            view[:] = (view * (1.0 - a) + col * a + 0.5).astype(np.uint8)
        xf += adv
    return int(round(xf))


STATUS_H = _TEXT_H + 4


# --------------------------------------------------------------------------------------------
# Panels


def _map_cells(obstacles: np.ndarray, territory: np.ndarray) -> np.ndarray:
    """(H, W, 3) colours of a map: territory tints with dark obstacles."""
    cells = TERRITORY_COLORS[np.clip(territory, 0, 2)]
    cells[obstacles > 0] = OBSTACLE_COLOR
    return cells


def _world_panel(
    dst: np.ndarray, state: GameState, g: int, cell: int, events: StepResult | None, show_range: bool,
    options: Mapping[int, tuple[int, str]] | None = None,
) -> None:
    h, w = state.shape
    cells = _map_cells(state.obstacles[g], state.territory[g])
    layout = state.layout
    alive = state.alive[g]
    pos = state.pos[g].astype(np.int64)
    if show_range:
        rr, cc = np.mgrid[0:h, 0:w]
        for t in (0, 1):
            units = np.flatnonzero(alive & (layout.team == t) & ~layout.is_air & (state.attack_range[g] > 0))
            if units.size == 0:
                continue
            d2 = (rr[None] - pos[units, 0, None, None]) ** 2 + (cc[None] - pos[units, 1, None, None]) ** 2
            inr = (d2 < (state.attack_range[g, units, None, None].astype(np.float64) ** 2)).any(axis=0)
            inr &= state.obstacles[g] == 0
            cells[inr] = (cells[inr] * 0.78 + TEAM_COLORS[t] * 0.22).astype(np.uint8)
    _upscale_into(dst, cells, cell, grid=cell >= 8)
    for t in (0, 1):
        _paste(dst, int(state.flags[g, t, 0]), int(state.flags[g, t, 1]), cell, "flag", TEAM_COLORS[t])
    if events is not None:
        for u in np.flatnonzero(events.died[g]):
            _paste(dst, pos[u, 0], pos[u, 1], cell, "cross", TEAM_COLORS[layout.team[u]], 0.6)
    for kind, air in (("ground", False), ("air", True)):
        for u in np.flatnonzero(alive & (layout.is_air == air)):
            _paste(dst, pos[u, 0], pos[u, 1], cell, kind, TEAM_COLORS[layout.team[u]])
    if options:
        _draw_options(dst, pos, alive, cell, options)


def _draw_options(dst: np.ndarray, pos: np.ndarray, alive: np.ndarray, cell: int,
                  options: Mapping[int, tuple[int, str]]) -> None:
    """A ring in the option's colour around each alive unit of ``options`` (unit -> (option index, name)) and,
    where the cell fits a letter, the name's first letter (white) on the unit."""
    n = alive.shape[0]
    for u, (k, name) in options.items():
        if not 0 <= u < n:
            raise ValueError(f"options: unit {u!r} is not allowed; expected a unit index in 0..{n - 1}")
        if not alive[u]:
            continue
        r, c = int(pos[u, 0]), int(pos[u, 1])
        _paste(dst, r, c, cell, "option", OPTION_COLORS[int(k) % len(OPTION_COLORS)])
        if cell >= 14 and name:
            ch = name[0].upper()
            x = c * cell + (cell - int(round(_glyph(ch)[1]))) // 2
            _draw_text(dst, x, r * cell + (cell - _TEXT_H) // 2, ch, (255, 255, 255))


def _observation_into(dst: np.ndarray, frame: np.ndarray, team: int, cell: int) -> None:
    own, enemy = TEAM_COLORS[team], TEAM_COLORS[1 - team]
    _, h, w = frame.shape
    cells = np.empty((h, w, 3), np.uint8)
    cells[:] = OTHER_COLOR
    cells[frame[TERR] > 0] = TERRITORY_COLORS[team]
    cells[frame[OBST] > 0] = OBSTACLE_COLOR
    hidden = frame[VIS] == 0
    if hidden.any():
        _shade(cells, hidden, HIDDEN_FACTOR)
    _upscale_into(dst, cells, cell, grid=cell >= 8)
    for ch, kind, color in (
        (OWN_F, "flag", own),
        (EN_F, "flag", enemy),
        (OWN_G, "ground", own),
        (EN_G, "ground", enemy),
        (OWN_A, "air", own),
        (EN_A, "air", enemy),
    ):
        for r, c in zip(*np.nonzero(frame[ch]), strict=True):
            _paste(dst, int(r), int(c), cell, kind, color)


def render_observation(frame: np.ndarray, team: int, cell: int = 24) -> np.ndarray:
    """Draw one team frame (C, H, W) from :func:`~hrlctf.game.observe.team_frames` as RGB (H*cell, W*cell, 3).

    The frame is drawn as the team sees it (its canonical orientation: red's view is rotated 180
    degrees). The observing team's territory gets its tint, other cells are pale grey (the frame
    does not separate enemy from neutral ground), cells with ``visible = 0`` are darkened.
    """
    if frame.ndim != 3 or frame.shape[0] < N_CHANNELS:
        raise ValueError(f"frame has shape {frame.shape}; expected (C >= {N_CHANNELS}, H, W)")
    if team not in (0, 1):
        raise ValueError(f"team = {team!r} is not allowed; expected 0 (blue) or 1 (red)")
    _, h, w = frame.shape
    out = np.empty((h * cell, w * cell, 3), np.uint8)
    _observation_into(out, frame, team, int(cell))
    return out


def _team_count(state: GameState, g: int, t: int) -> str:
    lay = state.layout
    units = lay.team == t
    ng = int((state.alive[g] & units & ~lay.is_air).sum())
    na = int((state.alive[g] & units & lay.is_air).sum())
    s = f"{_TEAM_NAMES[t]} {ng}/{lay.n_ground[t]}"
    if lay.n_air[t]:
        s += f" +{na}/{lay.n_air[t]} air"
    return s


def _status_text(state: GameState, g: int, cfg: GameConfig | None) -> str:
    t = int(state.t[g])
    parts = [f"step {t}/{cfg.max_steps}" if cfg is not None else f"step {t}"]
    parts.append(_team_count(state, g, 0))
    parts.append(_team_count(state, g, 1))
    win = int(state.winner[g])
    if win >= 0:
        reason = REASONS[int(state.reason[g])]
        parts.append(f"draw ({reason})" if win == 2 else f"{_TEAM_NAMES[win]} won by {reason}")
    return "  ".join(parts)


def render_frame(
    state: GameState,
    game: int = 0,
    team: int | None = 0,
    cfg: GameConfig | None = None,
    cell: int = 24,
    events: StepResult | None = None,
    show_range: bool = False,
    options: Mapping[int, tuple[int, str]] | None = None,
) -> np.ndarray:
    """An RGB picture (H_px, W_px, 3) uint8 of game ``game`` of ``state``.

    The map shows territories (light blue / light red, neutral grey), obstacles (dark), both flags
    (a pennant in a gold cell ring), alive ground units (filled circles) and UAVs (diamond
    outlines) in team colours. Row 0 is at the top, so "up" moves a unit up in the picture.

    Parameters: ``team`` (0 blue, 1 red, None): draw that team's observation (built with
    :func:`~hrlctf.game.observe.team_frames` under ``cfg.obs.full``; hidden cells darkened, no
    fog memory) to the right of the map, in the team's canonical orientation. ``cfg``: used for the
    observability and the step limit shown in the status bar (full observability if None).
    ``cell``: pixels per grid cell. ``events``: the :class:`StepResult` of the step that led to
    ``state``; units that died in it are marked with a faint cross. ``show_range``: tint the
    cells within attack range of each alive ground unit. ``options``: a hierarchical controller's
    current sub-policy per unit, ``{unit index: (option index, name)}``: each such alive unit gets a
    ring in :data:`OPTION_COLORS` ``[option index]`` and the name's first letter.

    A status bar on top shows the step, alive units per team and the result once decided.
    """
    n = state.n_games
    if not 0 <= game < n:
        raise ValueError(f"game = {game} is not allowed; expected 0..{n - 1}")
    if team not in (None, 0, 1):
        raise ValueError(f"team = {team!r} is not allowed; expected 0 (blue), 1 (red) or None")
    if not isinstance(cell, (int, np.integer)) or cell < 4:
        raise ValueError(f"cell = {cell!r} is not allowed; expected an integer >= 4 (pixels per cell)")
    cell = int(cell)
    h, w = state.shape
    mh, mw = h * cell, w * cell
    width = mw if team is None else 2 * mw + GAP
    out = np.empty((STATUS_H + mh, width, 3), np.uint8)
    out[:STATUS_H] = BACKGROUND
    _world_panel(out[STATUS_H:, :mw], state, game, cell, events, show_range, options)
    _draw_text(out, 4, 2, _status_text(state, game, cfg))
    if team is not None:
        full = cfg.obs.full if cfg is not None else True
        sub = state.take([game])
        frame = np.zeros((1, N_CHANNELS, h, w), np.uint8)
        team_frames(sub, team, full, frame)
        out[STATUS_H:, mw : mw + GAP] = BACKGROUND
        _observation_into(out[STATUS_H:, mw + GAP :], frame[0], team, cell)
        label = f"{_TEAM_NAMES[team]}'s view ({'full' if full else 'partial'})"
        x = mw + GAP + 4
        if x + 6 * len(label) < width:
            _draw_text(out, x, 2, label, (200, 200, 210))
    return out


# --------------------------------------------------------------------------------------------
# Map sheets


def map_sheet(bank: MapBank, n: int, cols: int | None = None, cell: int = 8) -> np.ndarray:
    """An RGB grid of the first ``n`` maps of ``bank`` (at most ``len(bank)``).

    Each tile shows territories, obstacles and flags; spawn cells are tinted in their team's colour.
    ``cols`` defaults to ``ceil(sqrt(n))``; tiles are separated by a 2-pixel dark border.
    """
    m = len(bank.obstacles)
    if n < 1:
        raise ValueError(f"n = {n} is not allowed; expected at least 1 map")
    if cell < 2:
        raise ValueError(f"cell = {cell} is not allowed; expected an integer >= 2")
    n = min(int(n), m)
    cols = int(cols) if cols else math.ceil(math.sqrt(n))
    if cols < 1:
        raise ValueError(f"cols = {cols} is not allowed; expected at least 1")
    rows = math.ceil(n / cols)
    h, w = bank.obstacles.shape[1:]
    pad = 2
    th, tw = h * cell, w * cell
    sheet = np.empty((rows * (th + pad) + pad, cols * (tw + pad) + pad, 3), np.uint8)
    sheet[:] = BACKGROUND
    for i in range(n):
        cells = _map_cells(bank.obstacles[i], bank.territory[i])
        for t in (0, 1):
            sp = np.asarray(bank.spawn[i, t]) > 0
            cells[sp] = (cells[sp] * 0.8 + TEAM_COLORS[t] * 0.2).astype(np.uint8)
        r, c = divmod(i, cols)
        y0, x0 = pad + r * (th + pad), pad + c * (tw + pad)
        tile = sheet[y0 : y0 + th, x0 : x0 + tw]
        _upscale_into(tile, cells, cell, grid=cell >= 12)
        for t in (0, 1):
            fr, fc = int(bank.flags[i, t, 0]), int(bank.flags[i, t, 1])
            if cell >= 4:
                _paste(tile, fr, fc, cell, "flag", TEAM_COLORS[t])
            else:
                tile[fr * cell : (fr + 1) * cell, fc * cell : (fc + 1) * cell] = FLAG_RING
    return sheet


# --------------------------------------------------------------------------------------------
# Animations


def ffmpeg_exe() -> str | None:
    """The ffmpeg executable to write MP4s with: imageio-ffmpeg's, else ``ffmpeg`` on PATH, else None."""
    try:
        import imageio_ffmpeg

        exe = imageio_ffmpeg.get_ffmpeg_exe()
        if exe:
            return exe
    except Exception:  # not installed, or its binary is missing
        pass
    return shutil.which("ffmpeg")


def _write_mp4(frames: Sequence[np.ndarray], path: Path, fps: int, exe: str) -> None:
    h, w = frames[0].shape[:2]
    ph, pw = h + (h % 2), w + (w % 2)  # yuv420p needs even sizes
    for codec in ("libx264", "mpeg4"):
        cmd = [
            exe,
            "-y",
            "-loglevel",
            "error",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-s",
            f"{pw}x{ph}",
            "-r",
            str(fps),
            "-i",
            "-",
            "-an",
            "-c:v",
            codec,
            "-pix_fmt",
            "yuv420p",
            str(path),
        ]
        if codec == "mpeg4":
            cmd[-1:-1] = ["-q:v", "3"]
        buf = bytearray()
        for f in frames:
            if (ph, pw) != (h, w):
                f = np.pad(f, ((0, ph - h), (0, pw - w), (0, 0)), mode="edge")
            buf += np.ascontiguousarray(f).tobytes()
        proc = subprocess.run(cmd, input=bytes(buf), capture_output=True, check=False)
        if proc.returncode == 0 and path.exists() and path.stat().st_size > 0:
            return
    raise RuntimeError(
        f"ffmpeg could not write {path}: {proc.stderr.decode(errors='replace').strip()[-300:]}"
    )


def _gif_palette(frames: Sequence[np.ndarray]):
    """One 256-colour palette image for all frames, from up to 8 evenly spaced frames."""
    from PIL import Image

    idx = np.unique(np.linspace(0, len(frames) - 1, min(len(frames), 8)).round().astype(int))
    sample = np.concatenate([frames[i] for i in idx], axis=0)
    return Image.fromarray(sample).quantize(
        colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE
    )


def _write_gif(frames: Sequence[np.ndarray], path: Path, fps: float) -> None:
    """A looping GIF through Pillow with one shared palette.

    Mapping every frame onto one palette is ~6x faster than Pillow's per-frame adaptive
    quantisation (what ``imageio.imwrite`` does for RGB frames) and gives smaller files; our frames
    have a few hundred colours, so little is lost.
    """
    from PIL import Image

    pal = _gif_palette(frames)
    ims = (Image.fromarray(f).quantize(palette=pal, dither=Image.Dither.NONE) for f in frames)
    first = next(ims)
    first.save(
        path, format="GIF", save_all=True, append_images=ims, duration=1000.0 / fps, loop=0, optimize=True
    )


def save_animation(frames: Sequence[np.ndarray], path: str | Path, fps: int = 4) -> list[Path]:
    """Write ``frames`` (equal-shape RGB uint8 arrays) as a GIF that loops forever, plus an MP4.

    The GIF uses one 256-colour palette for all frames (Pillow, the writer behind imageio's GIFs).

    ``path`` ending in ``.gif``: the GIF is written there, and an MP4 beside it (same name,
    ``.mp4``) when ffmpeg is available (``imageio-ffmpeg`` installed or ``ffmpeg`` on PATH).
    ``path`` ending in ``.mp4``: the MP4 is written there and the GIF beside it; without ffmpeg only
    the GIF is written (with a warning). A missing ffmpeg never makes this fail. Parent folders are
    created. Returns the files written, GIF first.

    Note: GIF writers merge identical consecutive frames into one longer frame.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"animation path {str(path)!r} is not allowed; expected a .gif or .mp4 file name")
    if len(frames) == 0:
        raise ValueError("no frames to save")
    if not isinstance(fps, (int, float)) or fps <= 0:
        raise ValueError(f"fps = {fps!r} is not allowed; expected a number > 0")
    frames = [np.asarray(f) for f in frames]
    shape = frames[0].shape
    if len(shape) != 3 or shape[2] != 3:
        raise ValueError(f"frames have shape {shape}; expected (H, W, 3) RGB arrays")
    for i, f in enumerate(frames):
        if f.shape != shape:
            raise ValueError(f"frame {i} has shape {f.shape}; expected {shape} like frame 0")
    frames = [f if f.dtype == np.uint8 else np.clip(f, 0, 255).astype(np.uint8) for f in frames]
    path.parent.mkdir(parents=True, exist_ok=True)
    gif = path.with_suffix(".gif")
    mp4 = path.with_suffix(".mp4")

    _write_gif(frames, gif, fps)
    written = [gif]
    exe = ffmpeg_exe()
    if exe is None:
        if suffix == ".mp4":
            warnings.warn(
                f"ffmpeg is not available (pip install imageio-ffmpeg); wrote {gif} instead of {mp4}",
                RuntimeWarning,
                stacklevel=2,
            )
        return written
    try:
        _write_mp4(frames, mp4, int(round(fps)) or 1, exe)
        written.append(mp4)
    except (OSError, RuntimeError) as e:
        warnings.warn(f"could not write {mp4}: {e}", RuntimeWarning, stacklevel=2)
    return written
