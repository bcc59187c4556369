"""Rendering: frame layout, orientation, observation panel, map sheets and animations."""

from __future__ import annotations

import imageio.v3 as iio
import numpy as np
import pytest
from PIL import Image

from hrlctf.game import render
from hrlctf.game.config import GameConfig, MapConfig, ObsConfig, TeamConfig, UnitStats
from hrlctf.game.engine import Engine
from hrlctf.game.maps import generate_bank, parse_map
from hrlctf.game.render import STATUS_H, TEAM_COLORS, map_sheet, render_frame, save_animation
from hrlctf.game.state import StepResult

OPEN_9x9 = """
symmetry: rotate
.........
.........
.........
.........
B.......R
.........
.........
.........
.........
"""
CELL = 12


def _game(full: bool = True, vision: float = 5.0, n_blue: int = 1, n_red: int = 1):
    bank = parse_map(OPEN_9x9, "open")
    cfg = GameConfig(
        map=MapConfig(height=9, width=9, bank_size=1),
        blue=TeamConfig(n_ground=n_blue, ground=UnitStats(vision=vision)),
        red=TeamConfig(n_ground=n_red, ground=UnitStats(vision=vision)),
        obs=ObsConfig(full=full),
    )
    eng = Engine(cfg, bank)
    state = eng.new_state(1, seeds=0)
    return cfg, eng, state


def _place(state, positions):
    state.pos[:] = np.array(positions, np.int16)[None]
    state.alive[:] = True


def _cell_px(img: np.ndarray, r: int, c: int, x0: int = 0, cell: int = CELL) -> np.ndarray:
    """The centre pixel of grid cell (r, c) of the panel starting at column ``x0``."""
    return img[STATUS_H + r * cell + cell // 2, x0 + c * cell + cell // 2].astype(int)


def test_shape_dtype_and_side_by_side_width():
    cfg, _, state = _game()
    alone = render_frame(state, 0, team=None, cfg=cfg, cell=CELL)
    assert alone.dtype == np.uint8
    assert alone.shape == (STATUS_H + 9 * CELL, 9 * CELL, 3)
    for team in (0, 1):
        both = render_frame(state, 0, team=team, cfg=cfg, cell=CELL)
        assert both.dtype == np.uint8
        assert both.shape[0] == alone.shape[0]
        assert both.shape[1] == 2 * alone.shape[1] + render.GAP
        # the map panel is the same picture with or without the observation beside it
        np.testing.assert_array_equal(both[STATUS_H:, : alone.shape[1]], alone[STATUS_H:])
    big = render_frame(state, 0, team=None, cell=24)
    assert big.shape == (STATUS_H + 9 * 24, 9 * 24, 3)


def test_bad_arguments():
    cfg, _, state = _game()
    with pytest.raises(ValueError, match="game"):
        render_frame(state, 1)
    with pytest.raises(ValueError, match="team"):
        render_frame(state, 0, team=2)
    with pytest.raises(ValueError, match="cell"):
        render_frame(state, 0, cell=2)


def test_up_moves_the_sprite_up_in_the_picture():
    cfg, eng, state = _game()
    _place(state, [(4, 4), (8, 8)])
    before = render_frame(state, 0, team=None, cfg=cfg, cell=CELL)
    blue = TEAM_COLORS[0]
    np.testing.assert_array_equal(_cell_px(before, 4, 4), blue)
    eng.step(state, np.array([[1, 0]], np.int8))  # blue: up, red: stay
    assert tuple(state.pos[0, 0]) == (3, 4)
    after = render_frame(state, 0, team=None, cfg=cfg, cell=CELL)
    np.testing.assert_array_equal(_cell_px(after, 3, 4), blue)
    assert not np.array_equal(_cell_px(after, 4, 4), blue)
    # sprite pixels that appeared lie one cell above those that vanished
    is_blue_b = (before == blue).all(axis=2)
    is_blue_a = (after == blue).all(axis=2)
    new_y = np.nonzero(is_blue_a & ~is_blue_b)[0].mean()
    old_y = np.nonzero(is_blue_b & ~is_blue_a)[0].mean()
    assert new_y < old_y
    assert abs((old_y - new_y) - CELL) < 1.0


def test_observation_panel_orientation_for_red():
    """Red's panel is its canonical frame: rotated 180 degrees, own (red) territory on the left."""
    cfg, _, state = _game()
    _place(state, [(1, 1), (7, 6)])
    img = render_frame(state, 0, team=1, cfg=cfg, cell=CELL)
    x0 = img.shape[1] - 9 * CELL
    # red unit at world (7, 6) appears at (1, 2); blue unit at world (1, 1) at (7, 7)
    np.testing.assert_array_equal(_cell_px(img, 1, 2, x0), TEAM_COLORS[1])
    np.testing.assert_array_equal(_cell_px(img, 7, 7, x0), TEAM_COLORS[0])
    np.testing.assert_array_equal(_cell_px(img, 0, 0, x0), render.TERRITORY_COLORS[1])


def test_partial_observability_darkens_hidden_cells():
    cfg_p, _, state = _game(full=False, vision=2.0)
    _place(state, [(4, 1), (8, 8)])
    cfg_f = cfg_p.replace(obs=ObsConfig(full=True))
    part = render_frame(state, 0, team=0, cfg=cfg_p, cell=CELL)
    full = render_frame(state, 0, team=0, cfg=cfg_f, cell=CELL)
    x0 = part.shape[1] - 9 * CELL
    # a visible empty cell next to the unit looks the same; a far cell is darker when hidden
    np.testing.assert_array_equal(_cell_px(part, 4, 2, x0), _cell_px(full, 4, 2, x0))
    for r, c in [(0, 4), (0, 8), (8, 5), (2, 7)]:
        assert _cell_px(part, r, c, x0).sum() < 0.7 * _cell_px(full, r, c, x0).sum()
    # the hidden red unit is not drawn in the partial view but is in the full one
    assert not np.array_equal(_cell_px(part, 8, 8, x0), TEAM_COLORS[1])
    np.testing.assert_array_equal(_cell_px(full, 8, 8, x0), TEAM_COLORS[1])
    # the world panel is unaffected by observability
    np.testing.assert_array_equal(part[:, : 9 * CELL], full[:, : 9 * CELL])


def test_dead_units_hidden_and_marked_with_events():
    cfg, _, state = _game()
    _place(state, [(4, 4), (8, 8)])
    state.alive[0, 1] = False
    plain = render_frame(state, 0, team=None, cfg=cfg, cell=CELL)
    assert not np.array_equal(_cell_px(plain, 8, 8), TEAM_COLORS[1])
    ev = StepResult.empty(1, 2)
    ev.died[0, 1] = True
    marked = render_frame(state, 0, team=None, cfg=cfg, cell=CELL, events=ev)
    ys, xs = STATUS_H + 8 * CELL, 8 * CELL
    assert not np.array_equal(marked[ys : ys + CELL, xs : xs + CELL], plain[ys : ys + CELL, xs : xs + CELL])
    ranged = render_frame(state, 0, team=None, cfg=cfg, cell=CELL, show_range=True)
    assert not np.array_equal(_cell_px(ranged, 4, 5), _cell_px(plain, 4, 5))  # in range of the blue unit


def test_render_is_pure_and_repeatable_on_20x20_with_uavs():
    """Rendering a partially observed 20x20 game with UAVs leaves the state untouched and gives the same frame
    twice (its speed is measured by ``benchmarks/maps_and_render.py``, not here)."""
    cfg = GameConfig(
        map=MapConfig(height=20, width=20, bank_size=2),
        blue=TeamConfig(n_ground=4, n_air=2),
        red=TeamConfig(n_ground=4, n_air=2),
        obs=ObsConfig(full=False),
    )
    state = Engine(cfg).new_state(1, seeds=0)
    before = {k: np.copy(getattr(state, k)) for k in ("pos", "alive", "obstacles", "territory", "flags")}
    first = render_frame(state, 0, team=0, cfg=cfg, cell=24)
    assert first.shape == (STATUS_H + 20 * 24, 2 * 20 * 24 + render.GAP, 3) and first.dtype == np.uint8  # truth | view
    np.testing.assert_array_equal(render_frame(state, 0, team=0, cfg=cfg, cell=24), first)
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(state, k), v, err_msg=k)


def test_map_sheet_shape():
    bank = generate_bank(MapConfig(height=9, width=11, bank_size=5, obstacle_density=0.1))
    sheet = map_sheet(bank, 4, cols=2, cell=8)
    assert sheet.dtype == np.uint8
    assert sheet.shape == (2 * (9 * 8 + 2) + 2, 2 * (11 * 8 + 2) + 2, 3)
    auto = map_sheet(bank, 5, cell=4)  # ceil(sqrt(5)) = 3 columns, 2 rows
    assert auto.shape == (2 * (9 * 4 + 2) + 2, 3 * (11 * 4 + 2) + 2, 3)
    clipped = map_sheet(bank, 50, cols=5, cell=2)
    assert clipped.shape == (9 * 2 + 4, 5 * (11 * 2 + 2) + 2, 3)
    with pytest.raises(ValueError):
        map_sheet(bank, 0)


def _frames(k: int = 5) -> list[np.ndarray]:
    out = []
    for i in range(k):
        f = np.zeros((30, 40, 3), np.uint8)
        f[:, :, 0] = 40 * i
        f[5 + i : 10 + i, 5:15] = 255
        out.append(f)
    return out


def test_save_animation_gif(tmp_path, monkeypatch):
    monkeypatch.setattr(render, "ffmpeg_exe", lambda: None)
    files = save_animation(_frames(5), tmp_path / "sub" / "a.gif", fps=5)
    assert files == [tmp_path / "sub" / "a.gif"]
    back = iio.imread(files[0], index=None)
    assert back.shape[0] == 5
    assert back.shape[1:3] == (30, 40)
    with Image.open(files[0]) as im:
        assert im.info.get("loop") == 0  # loops forever


def test_save_animation_mp4_without_ffmpeg_falls_back_to_gif(tmp_path, monkeypatch):
    monkeypatch.setattr(render, "ffmpeg_exe", lambda: None)
    with pytest.warns(RuntimeWarning, match="ffmpeg"):
        files = save_animation(_frames(3), tmp_path / "b.mp4")
    assert files == [tmp_path / "b.gif"]
    assert iio.imread(files[0], index=None).shape[0] == 3
    with pytest.raises(ValueError, match=".gif or .mp4"):
        save_animation(_frames(2), tmp_path / "c.png")
    with pytest.raises(ValueError, match="shape"):
        save_animation([np.zeros((4, 4, 3), np.uint8), np.zeros((5, 4, 3), np.uint8)], tmp_path / "d.gif")


@pytest.mark.skipif(render.ffmpeg_exe() is None, reason="ffmpeg is not available")
def test_save_animation_mp4_with_ffmpeg(tmp_path):
    files = save_animation(_frames(4), tmp_path / "e.gif")
    assert files == [tmp_path / "e.gif", tmp_path / "e.mp4"]
    assert files[1].stat().st_size > 0


def _ring_px(img: np.ndarray, r: int, c: int, cell: int) -> np.ndarray:
    """A pixel on the option ring of cell (r, c): the middle of its left edge, just inside the cell."""
    return img[STATUS_H + r * cell + cell // 2, c * cell + 1].astype(int)


def test_options_draw_a_coloured_ring_and_letter_per_unit():
    from hrlctf.game.render import OPTION_COLORS

    cfg, _, state = _game(n_blue=2)
    _place(state, [(1, 1), (4, 4), (7, 7)])
    cell = 24
    plain = render_frame(state, 0, team=None, cfg=cfg, cell=cell)
    img = render_frame(state, 0, team=None, cfg=cfg, cell=cell, options={0: (0, "attack"), 1: (2, "defend")})
    for (r, c), k in (((1, 1), 0), ((4, 4), 2)):
        assert np.abs(_ring_px(img, r, c, cell) - OPTION_COLORS[k]).max() <= 40
        block = img[STATUS_H + r * cell : STATUS_H + (r + 1) * cell, c * cell : (c + 1) * cell]
        centre = block[cell // 4 : 3 * cell // 4, cell // 4 : 3 * cell // 4].min(axis=2)
        assert (centre > 180).sum() >= 5  # the white letter on the (blue) unit
    # a unit without an option (red's) and the rest of the map are drawn as before
    red = np.s_[STATUS_H + 7 * cell : STATUS_H + 8 * cell, 7 * cell : 8 * cell]
    assert np.array_equal(img[red], plain[red])
    assert np.array_equal(img[:STATUS_H], plain[:STATUS_H])
    # dead units get no ring; small cells get the ring without a letter
    state.alive[0, 1] = False
    img = render_frame(state, 0, team=None, cfg=cfg, cell=cell, options={1: (2, "defend")})
    assert np.array_equal(img, render_frame(state, 0, team=None, cfg=cfg, cell=cell))
    small = render_frame(state, 0, team=None, cfg=cfg, cell=8, options={0: (1, "x")})
    assert not np.array_equal(small, render_frame(state, 0, team=None, cfg=cfg, cell=8))


def test_options_refuse_an_unknown_unit():
    cfg, _, state = _game()
    with pytest.raises(ValueError, match="options: unit 5"):
        render_frame(state, 0, team=None, cfg=cfg, options={5: (0, "attack")})
