"""Shared test fixtures: a private map cache for the whole session and small map helpers."""

from __future__ import annotations

import os

import numpy as np
import pytest

from hrlctf.game.config import GameConfig, MapConfig, TeamConfig
from hrlctf.game.engine import Engine
from hrlctf.game.maps import parse_map


@pytest.fixture(autouse=True, scope="session")
def _map_cache(tmp_path_factory: pytest.TempPathFactory):
    """Never write map banks into the user's home folder during tests."""
    old = os.environ.get("HRLCTF_CACHE")
    os.environ["HRLCTF_CACHE"] = str(tmp_path_factory.mktemp("hrlctf-cache"))
    yield
    if old is None:
        os.environ.pop("HRLCTF_CACHE", None)
    else:
        os.environ["HRLCTF_CACHE"] = old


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


def scenario(n_blue: int = 1, n_red: int = 1, n_games: int = 1, text: str = OPEN_9x9, seed: int = 0,
             **cfg_kw) -> tuple[Engine, object]:
    """An engine on one hand-drawn map and a reset state of ``n_games`` games (positions to be set)."""
    bank = parse_map(text, "test")
    h, w = bank.obstacles.shape[1:]
    blue = cfg_kw.pop("blue", TeamConfig(n_ground=n_blue))
    red = cfg_kw.pop("red", TeamConfig(n_ground=n_red))
    cfg = GameConfig(map=MapConfig(height=h, width=w, bank_size=1), blue=blue, red=red, **cfg_kw)
    eng = Engine(cfg, bank)
    state = eng.new_state(n_games, seeds=seed)
    return eng, state


def place(state, positions: list[tuple[int, int]]) -> None:
    """Put unit k of every game at ``positions[k]`` (all alive)."""
    state.pos[:] = np.array(positions, np.int16)[None]
    state.alive[:] = True
