"""``hrlctf sweep``: a full factorial over training settings, its table, heat map and resume."""

from __future__ import annotations

import csv
import json

import pytest

pytest.importorskip("torch")

from hrlctf.cli import main  # noqa: E402
from hrlctf.experiments.sweep import parse_grid  # noqa: E402
from hrlctf.game.config import ConfigError  # noqa: E402

TINY = ["--preset", "tiny", "--steps", "4096", "--set", "game.map.bank_size=8", "--set", "ppo.num_envs=16"]


def test_sweep_trains_every_combination_and_resumes(tmp_path, capsys):
    out = tmp_path / "sw"
    args = ["sweep", *TINY, "--grid", "ppo.lr=1e-4,3e-3", "--grid", "ppo.epochs=1,4", "--window", "8",
            "--target", "0.3", "--out", str(out)]
    assert main(args) == 0
    with open(out / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    combos = [(r["ppo.lr"], r["ppo.epochs"]) for r in rows]
    assert combos == [("1e-4", "1"), ("1e-4", "4"), ("3e-3", "1"), ("3e-3", "4")]
    assert all(0.0 <= float(r["win_rate"]) <= 1.0 and int(r["global_step"]) == 4096 for r in rows)
    # each run really used its combination
    cfg = (out / "lr=3e-3_epochs=4" / "config.toml").read_text()
    assert "lr = 0.003" in cfg and "epochs = 4" in cfg
    assert (out / "fig4_3_sweep.png").stat().st_size > 0
    printed = capsys.readouterr().out
    assert "best win rate" in printed
    # not a terminal: a line per event, each with the count of runs and an ETA
    done = [line for line in printed.splitlines() if ": finished in " in line]
    assert [line.split()[0] for line in done] == ["[1/4", "[2/4", "[3/4", "[4/4"]
    assert done[0].startswith("[1/4 runs] lr=1e-4_epochs=1: finished in ") and done[-1].endswith(" | ETA 0s")
    # the largest step and the most epochs learn the 1 v 1 fastest: a sweep that can tell settings apart
    res = {tuple(r["combo"].values()): r for r in json.loads((out / "sweep.json").read_text())["results"]}
    assert res[("3e-3", "4")]["win_rate"] > res[("1e-4", "1")]["win_rate"]
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("checkpoint.pt")}
    assert main(args) == 0  # finished runs are skipped
    assert {p: p.stat().st_mtime_ns for p in out.rglob("checkpoint.pt")} == stamps
    printed = capsys.readouterr().out
    assert [line for line in printed.splitlines() if line.startswith("[")] == [
        f"[{k + 1}/4 runs] {name}: skipped (finished) | ETA {'0s' if k == 3 else '?'}" for k, name in
        enumerate(["lr=1e-4_epochs=1", "lr=1e-4_epochs=4", "lr=3e-3_epochs=1", "lr=3e-3_epochs=4"])]


def test_sweep_errors(tmp_path, capsys):
    with pytest.raises(ConfigError, match="key=v1,v2"):
        parse_grid(["ppo.lr"])
    with pytest.raises(ConfigError, match="twice"):
        parse_grid(["ppo.lr=1", "ppo.lr=2"])
    assert main(["sweep", *TINY, "--grid", "ppo.nonsense=1,2", "--out", str(tmp_path / "x")]) == 2
    assert "nonsense" in capsys.readouterr().err
    assert main(["sweep", *TINY, "--grid", "ppo.lr=5", "--out", str(tmp_path / "x")]) == 2
    assert "ppo.lr" in capsys.readouterr().err
    assert main(["sweep", "--method", "hc", *TINY, "--out", str(tmp_path / "x")]) == 2
    assert "hc.library" in capsys.readouterr().err


def test_hc_sweep_over_the_switching_constants(tmp_path, capsys):
    tiny = ["--preset", "tiny", "--steps", "2048", "--no-progress", "--set", "game.map.bank_size=8"]
    for name in ("attack", "scout"):
        assert main(["train", *tiny, "--set", f'sub_reward="{name}"', "--out", str(tmp_path / name)]) == 0
    lib = tmp_path / "lib.pt"
    assert main(["library", f"attack={tmp_path / 'attack'}", f"scout={tmp_path / 'scout'}", "--out", str(lib)]) == 0
    out = tmp_path / "sw"
    assert main(["sweep", "--method", "hc", "--preset", "tiny", "--steps", "2048", "--set", f'hc.library="{lib}"',
                 "--set", "game.map.bank_size=8", "--grid", "hc.c_max=0.2", "--grid", "hc.c_delta=0.0,0.05",
                 "--window", "8", "--out", str(out)]) == 0
    with open(out / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["hc.c_delta"] for r in rows] == ["0.0", "0.05"]
    # the setting really reached the controller: a threshold that drops faster means more frequent switching
    rates = []
    for run in ("c_max=0.2_c_delta=0.0", "c_max=0.2_c_delta=0.05"):
        with open(out / run / "progress.csv", newline="") as f:
            rates.append(sum(float(r["hc_switch_rate"]) for r in csv.DictReader(f)))
    assert rates[1] > rates[0]
