"""The ``hrlctf`` command line, run in-process through ``main`` (plus one real subprocess)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from hrlctf import __version__
from hrlctf.cli import (
    POLICY_SOURCES,
    PolicyResolver,
    main,
    register_policy_source,
    resolve_policy,
)
from hrlctf.envs.opponents import OPPONENTS
from hrlctf.game import render
from hrlctf.game.config import load_toml, preset

RESULT = re.compile(
    r"^(?:(blue) \(astar\) won|(red) \(patrol\) won|(draw) \(astar vs patrol\)) by "
    r"(capture|elimination|time limit) at step (\d+) — (\d+) blue and (\d+) red ground units left; "
    r"kills: blue (\d+), red (\d+)$",
    re.M,
)


@pytest.fixture
def cache(tmp_path: Path) -> str:
    return f"map.cache_dir={tmp_path / 'cache'}"


@pytest.fixture(autouse=True)
def _no_ffmpeg(monkeypatch):
    monkeypatch.setattr(render, "ffmpeg_exe", lambda: None)  # GIF only: fast and the same everywhere


def test_play_writes_gif_and_names_the_winner(tmp_path, cache, capsys):
    out = tmp_path / "tmp" / "match.gif"
    rc = main(
        [
            "play",
            "--blue",
            "astar",
            "--red",
            "patrol",
            "--seed",
            "0",
            "--out",
            str(out),
            "--preset",
            "tiny",
            "--set",
            cache,
            "--cell",
            "8",
        ]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    m = RESULT.search(captured.out)
    assert m, captured.out
    steps = int(m.group(5))
    assert 1 <= steps <= preset("tiny").max_steps
    frames = iio.imread(out, index=None)
    assert frames.shape[0] > 1
    assert frames.shape[0] == steps + 1  # the initial state and one frame per step
    assert f"wrote {out}" in captured.out
    assert (tmp_path / "cache").is_dir()  # the map bank was cached where we said


def test_play_thesis_defaults_max_steps_and_no_obs(tmp_path, cache, capsys):
    out = tmp_path / "m.gif"
    rc = main(
        [
            "play",
            "--blue",
            "random",
            "--red",
            "stay",
            "--out",
            str(out),
            "--max-steps",
            "3",
            "--no-obs",
            "--set",
            cache,
            "--set",
            "map.bank_size=4",
            "--cell",
            "6",
        ]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert re.search(r"at step [1-3] ", captured.out)
    frames = iio.imread(out, index=None)
    h, w = preset("thesis").map.height, preset("thesis").map.width
    assert frames.shape[1:3] == (render.STATUS_H + h * 6, w * 6)  # no observation panel


def test_play_mp4_without_ffmpeg_writes_the_gif(tmp_path, cache, capsys):
    out = tmp_path / "v.mp4"
    rc = main(["play", "--preset", "tiny", "--set", cache, "--out", str(out), "--cell", "6"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert (tmp_path / "v.gif").exists()
    assert "ffmpeg" in captured.err
    assert "Traceback" not in captured.err


def test_maps_writes_png_and_stats(tmp_path, cache, capsys):
    out = tmp_path / "tmp" / "maps.png"
    rc = main(
        ["maps", "--n", "4", "--out", str(out), "--set", cache, "--set", "map.bank_size=8", "--seed", "3"]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    img = iio.imread(out)
    assert img.ndim == 3 and img.shape[0] > 40 and img.shape[1] > 40
    assert "4 of 8 maps" in captured.out
    assert "obstacle cover: mean" in captured.out
    assert "free-cell difference" in captured.out


def test_config_round_trips(tmp_path, capsys):
    assert main(["config", "--preset", "thesis"]) == 0
    text = capsys.readouterr().out
    f = tmp_path / "c.toml"
    f.write_text(text)
    assert load_toml(f) == preset("thesis")
    assert main(["config", "--config", str(f), "--set", "max_steps=77"]) == 0
    f.write_text(capsys.readouterr().out)
    assert load_toml(f) == preset("thesis").replace(max_steps=77)


def test_bad_set_exits_2_naming_the_key(capsys):
    assert main(["config", "--set", "foo=1"]) == 2
    err = capsys.readouterr().err
    assert "foo" in err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_bad_values_exit_2(tmp_path, cache, capsys):
    assert main(["config", "--set", "max_steps=0"]) == 2
    assert "max_steps" in capsys.readouterr().err
    assert main(["config", "--config", str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml" in capsys.readouterr().err
    assert main(["play", "--preset", "tiny", "--set", cache, "--out", str(tmp_path / "x.png")]) == 2
    assert ".gif or .mp4" in capsys.readouterr().err
    assert main(["play", "--preset", "tiny", "--set", cache, "--max-steps", "0"]) == 2
    assert "max_steps" in capsys.readouterr().err


def test_unknown_policy_lists_known_names(tmp_path, cache, capsys):
    rc = main(
        ["play", "--blue", "nosuch", "--preset", "tiny", "--set", cache, "--out", str(tmp_path / "a.gif")]
    )
    err = capsys.readouterr().err
    assert rc == 2
    assert "nosuch" in err and "--blue" in err
    for name in OPPONENTS:
        assert name in err
    assert "Traceback" not in err
    assert not (tmp_path / "a.gif").exists()


def test_policy_sources_are_extensible(monkeypatch):
    cfg = preset("tiny")

    class Fixed:
        def seed(self, seeds):
            pass

        def reset(self, state, mask):
            pass

        def act(self, state):
            return np.zeros((state.n_games, 1), np.int8)

    resolver = PolicyResolver(
        "test", lambda n, c, t: Fixed() if n.startswith("runs/") else None, lambda: ["runs/<run>"]
    )
    monkeypatch.setattr("hrlctf.cli.POLICY_SOURCES", list(POLICY_SOURCES))
    register_policy_source(resolver)
    assert isinstance(resolve_policy("runs/ppo-1", cfg, 0), Fixed)
    assert resolve_policy("patrol", cfg, 1) is not None
    with pytest.raises(ValueError, match=r"runs/<run>"):
        resolve_policy("nosuch", cfg, 1)


def test_version_and_usage(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"hrlctf {__version__}"
    assert main([]) == 2
    assert main(["play", "--bogus-flag"]) == 2


def test_console_entry_point_version():
    proc = subprocess.run(
        [sys.executable, "-m", "hrlctf.cli", "--version"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"hrlctf {__version__}"
    script = Path(sys.executable).with_name("hrlctf")
    if script.exists():  # the installed console script (pyproject [project.scripts])
        proc = subprocess.run(
            [str(script), "--version"], capture_output=True, text=True, timeout=60, check=False
        )
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip() == f"hrlctf {__version__}"
