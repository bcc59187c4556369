"""Numbers and lists at the edges of every ``hrlctf`` option (issue 25, item 5): a bad value is one line
``error: argument --opt: ...`` naming the allowed values, exit 2, before anything is created; an edge value that
is allowed works."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path

import pytest

from hrlctf.cli import build_parser, main
from hrlctf.cli import options as opt
from hrlctf.envs.opponents import OPPONENTS, make_opponent, opponent_name
from hrlctf.game import render
from hrlctf.game.config import ConfigError, preset

TOP_SEED = str(2**64 - 1)

#: command -> the arguments it needs besides the option under test
FIXED = {"play": [], "maps": [], "train": [], "eval": ["ppo"], "sweep": [], "reproduce": [], "sim3d": [],
         "sim3d-eval": [], "sim3d-finetune": ["runs/x", "--out", "o", "--steps", "10"], "library": ["a=b"],
         "export": ["runs/x", "--out", "p.pt"], "config": []}


def parse(argv: list[str]):
    """``(namespace, "")`` when the parser takes ``argv``, else ``(None, stderr)`` (exit 2 checked)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            return build_parser().parse_args(argv), ""
        except SystemExit as e:
            assert e.code == 2, (argv, e.code)
    return None, err.getvalue()


def refused(argv: list[str], option: str) -> str:
    ns, err = parse(argv)
    assert ns is None, f"{argv} was accepted"
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1 and f"argument {option}:" in lines[0], err
    return lines[0]


@pytest.fixture(autouse=True)
def _no_ffmpeg(monkeypatch):
    monkeypatch.setattr(render, "ffmpeg_exe", lambda: None)  # GIF only: fast


@pytest.mark.parametrize("cmd", ["play", "maps", "train", "eval", "sim3d", "sim3d-eval", "sim3d-finetune"])
def test_every_seed_takes_the_whole_seed_range_and_nothing_else(cmd):
    for bad in ["-1", str(2**64), str(2**70), "1.5", "1e3", "abc", "", "0x10", "nan", "٣", "True"]:
        line = refused([cmd, *FIXED[cmd], f"--seed={bad}"], "--seed")
        assert "an integer from 0 to 2**64 - 1" in line
    for good in ["0", str(2**63), TOP_SEED, " 7 "]:
        ns, err = parse([cmd, *FIXED[cmd], f"--seed={good}"])
        assert ns is not None and ns.seed == int(good), err


def test_play_runs_at_the_top_seed(tmp_path, capsys):
    out = tmp_path / "m.gif"
    assert main(["play", "--preset", "tiny", "--seed", TOP_SEED, "--out", str(out)]) == 0, capsys.readouterr().err
    assert out.exists()


@pytest.mark.parametrize("cmd", ["train", "sweep", "sim3d-finetune"])
def test_steps_are_a_finite_number_from_1(cmd):
    fixed = [a for a in FIXED[cmd] if a not in ("--steps", "10")]
    for bad in ["inf", "-inf", "nan", "-5", "0", "0.5", "1e400", "1e14", "abc", "", "5e6x", "٣"]:
        line = refused([cmd, *fixed, f"--steps={bad}"], "--steps")
        assert "a finite number of steps from 1 to 1e13" in line
    for text, want in [("1", 1), ("5e6", 5_000_000), ("2.5", 3), ("1e13", 10**13), ("2000", 2000)]:
        ns, err = parse([cmd, *fixed, f"--steps={text}"])
        assert ns is not None and ns.steps == want, err


def test_train_refuses_bad_steps_before_creating_the_run(tmp_path, capsys):
    for bad in ["inf", "nan", "-5", "0", "1e400", "abc"]:
        out = tmp_path / f"run-{bad}"
        assert main(["train", "--preset", "tiny", f"--steps={bad}", "--out", str(out)]) == 2
        assert "--steps" in capsys.readouterr().err
        assert not out.exists()


def test_parse_steps_names_the_option():
    from hrlctf.cli.configs import parse_steps

    assert parse_steps("5e6", "5e6") == 5_000_000 and parse_steps(40, "5e6") == 40
    for bad in ["inf", "nan", "0", "-1", "1e400", "x"]:
        with pytest.raises(ValueError, match=r"^--steps .* is not allowed; expected a finite number"):
            parse_steps(bad, "5e6")


@pytest.mark.parametrize("cmd", ["play", "sim3d"])
def test_fps_is_a_finite_number_a_gif_can_show(cmd):
    for bad in ["inf", "nan", "0", "-4", "0.001", "101", "1e400", "four"]:
        line = refused([cmd, f"--fps={bad}"], "--fps")
        assert "a number >= 0.01 and <= 100" in line
    for good in ["0.01", "100", "4", "12.5"]:
        ns, err = parse([cmd, f"--fps={good}"])
        assert ns is not None and ns.fps == float(good), err


def test_play_writes_at_the_fps_bounds(tmp_path, capsys):
    for fps in ("100", "0.01"):
        out = tmp_path / f"fps{fps}.gif"
        assert main(["play", "--preset", "tiny", "--fps", fps, "--out", str(out), "--max-steps", "3"]) == 0
        assert out.exists()
    capsys.readouterr()


def test_cell_has_a_range_and_a_memory_bound(tmp_path, capsys):
    for bad in ["0", "3", "-1", "257", "5000", "8.0", "inf"]:
        refused(["play", f"--cell={bad}"], "--cell")
    for bad in ["1", "257", "5000"]:
        refused(["maps", f"--cell={bad}"], "--cell")
    # the thesis game's 201 frames at 200 px per cell would need about 18 GiB: refused up front, nothing written
    out = tmp_path / "big.gif"
    assert main(["play", "--cell", "200", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--cell 200 with a step limit of 200 (--max-steps) is not allowed" in err and "GiB" in err
    assert "expected --cell 66 or less or --max-steps 21 or less" in err
    assert not out.exists()
    # the same cell is fine for a short match
    assert main(["play", "--preset", "tiny", "--cell", "200", "--max-steps", "2", "--out", str(out)]) == 0
    assert out.exists()
    sheet = tmp_path / "maps.png"
    assert main(["maps", "--cell", "256", "--n", "1000000", "--out", str(sheet)]) == 2
    assert "--cell 256 is not allowed with --n 2000" in capsys.readouterr().err
    assert not sheet.exists()


def test_frame_estimate_is_what_play_draws():
    from hrlctf.cli.game import check_match_frames

    cfg = preset("thesis")
    check_match_frames(cfg, 66, True)  # the largest cell that fits
    with pytest.raises(ValueError, match="--cell 67 "):
        check_match_frames(cfg, 67, True)
    frame = render.STATUS_H + cfg.map.height * 66, 2 * cfg.map.width * 66 + render.GAP
    assert opt.frame_bytes(*frame, cfg.max_steps + 1) <= opt.FRAME_MEMORY_LIMIT


def test_maps_seed_beyond_the_bank_seeds_names_the_option(capsys):
    assert main(["maps", "--preset", "tiny", "--seed", str(2**63)]) == 2
    assert "--seed 9223372036854775808 is not allowed for the map bank" in capsys.readouterr().err


@pytest.mark.parametrize(("cmd", "option", "bad", "good"), [
    ("play", "--max-steps", ["0", "-1", "1000001", "1.5", "inf"], ["1", "1000000"]),
    ("maps", "--n", ["0", "-3", "1000001", "2.0"], ["1", "1000000"]),
    ("maps", "--cols", ["0", "-1", "x"], ["1", "40"]),
    ("eval", "--games", ["0", "-1", "1000001", "1e3", "nan"], ["1", "1000000"]),
    ("sweep", "--window", ["0", "-1", "1.5"], ["1", "64"]),
    ("sweep", "--target", ["0", "-0.1", "1.01", "nan", "inf"], ["1", "0.5", "1e-9"]),
    ("sweep", "--workers", ["0", "-2", "1025", "1.0"], ["1", "1024"]),
    ("sweep", "--backend", ["", "dask", "Ray"], ["local", "ray"]),
    ("reproduce", "--scale", ["", "huge"], ["tiny", "quick", "paper"]),
    ("reproduce", "--replicates", ["0", "-1", "two"], ["1", "5"]),
    ("reproduce", "--workers", ["0", "1025"], ["1", "4"]),
    ("reproduce", "--backend", ["", "slurm"], ["local", "ray"]),
    ("reproduce", "--targets", ["", ",", "weak,weak", "nowhere", "Weak"], ["weak", "weak,strong-slow", "weak,"]),
    ("reproduce", "--methods", ["", "ppo,ppo", "dqn"], ["ppo", "confidence,confidence-ft"]),
    ("sim3d", "--width", ["0", "15", "4097", "480.0"], ["16", "4096"]),
    ("sim3d", "--height", ["0", "-480"], ["16", "4096"]),
    ("sim3d", "--speed", ["0", "-1", "inf", "nan", "1001"], ["0.5", "1000"]),
    ("sim3d", "--max-steps", ["0", "1000001"], ["1", "1000000"]),
    ("sim3d-eval", "--games", ["0", "100001", "1.5"], ["1", "100000"]),
    ("sim3d-finetune", "--num-envs", ["0", "65537"], ["1", "65536"]),
    ("sim3d-finetune", "--rollout-steps", ["0", "100001"], ["1", "100000"]),
    ("sim3d-finetune", "--opponents", ["", "random:nan", "random,random", "nobody"], ["random:2,patrol", "stay"]),
    ("eval", "--opponents", ["", " , ", "nobody", "random,random", "defense,defend", "random:2"],
     ["random", "stay,defense"]),
])
def test_numeric_and_list_options_at_the_edges(cmd, option, bad, good):
    for value in bad:
        refused([cmd, *FIXED[cmd], f"{option}={value}"], option)
    for value in good:
        ns, err = parse([cmd, *FIXED[cmd], f"{option}={value}"])
        assert ns is not None, err


def test_reproduce_names_match_the_experiment():
    pytest.importorskip("torch")
    from hrlctf.cli.training import REPRODUCE_METHODS, REPRODUCE_SCALES
    from hrlctf.experiments.reproduce import METHODS, SCALES

    assert REPRODUCE_SCALES == tuple(SCALES) and REPRODUCE_METHODS == tuple(METHODS)


def test_eval_opponents_are_canonical_and_once():
    ns, _ = parse(["eval", "ppo", "--opponents", "Random, defense ,a*"])
    assert ns.opponents == ("random", "defend", "astar")


def test_eval_never_overwrites_a_result_with_an_empty_or_failed_one(tmp_path, capsys, monkeypatch):
    pytest.importorskip("torch")
    out = tmp_path / "ev"
    out.mkdir()
    old = '[{"opponent": "kept"}]'
    (out / "eval.json").write_text(old)
    for bad in ["", ",", "nobody", "random,random"]:
        assert main(["eval", "ppo", "--opponents", bad, "--games", "1", "--out", str(out)]) == 2
        assert "--opponents" in capsys.readouterr().err
    assert (out / "eval.json").read_text() == old

    import hrlctf.rl.evaluate as ev

    def broken(rows, folder, title, stem):  # writes part of the result, then fails
        (Path(folder) / f"{stem}.json").write_text("[]")
        raise ValueError("the report failed half way")

    monkeypatch.setattr(ev, "write_report", broken)
    assert main(["eval", "ppo", "--opponents", "stay", "--games", "1", "--out", str(out)]) == 2
    assert (out / "eval.json").read_text() == old
    monkeypatch.undo()
    assert main(["eval", "ppo", "--opponents", "stay", "--games", "1", "--out", str(out)]) == 0
    rows = json.loads((out / "eval.json").read_text())
    assert [r["opponent"] for r in rows] == ["stay"]
    assert sorted(p.name for p in out.iterdir()) == ["eval.json", "eval.md"]  # no temporary files left
    capsys.readouterr()


@pytest.mark.parametrize("spec", ["random:nan", "random:inf", "random:-inf", "random:0", "random:-1", "random:",
                                  "random:1:2", "random: ", "random:x", "random:1e400"])
def test_opponent_weights_are_finite_and_positive(spec):
    cfg = preset("tiny")
    for form in (spec, f"{spec},patrol", f"patrol,{spec}", [spec, "patrol"]):
        with pytest.raises(ValueError, match=r"opponent weight .* is not allowed; expected NAME:WEIGHT with a finite"):
            make_opponent(form, cfg, 1)
    with pytest.raises(ValueError, match="is not allowed"):
        opponent_name(spec)


@pytest.mark.parametrize("spec", [":2", ":", "", " "])
def test_opponent_specs_without_a_name_are_refused(spec):
    with pytest.raises(ValueError, match=f"unknown opponent ''.*allowed: {', '.join(OPPONENTS)}"):
        opponent_name(spec)


def test_good_opponent_weights_still_work():
    cfg = preset("tiny")
    opp = make_opponent("random:1,patrol:3", cfg, 1)
    assert list(opp.weights) == [0.25, 0.75]
    assert make_opponent("random:0.5", cfg, 1).name == "random"
    assert opponent_name(" Defense : 2 ") == "defend"


def test_config_opponent_pools_use_the_same_parser():
    pytest.importorskip("torch")
    from hrlctf.rl.config import load_train_config

    for bad in ["random:nan", "random:0", ":2", "random:1:2"]:
        with pytest.raises(ConfigError, match="opponents"):
            load_train_config("tiny", None, [f'opponents=["{bad}", "patrol"]'])
    cfg = load_train_config("tiny", None, ['opponents=["random:2", "patrol"]'])
    assert cfg.opponents == ("random:2", "patrol")


def test_play_refuses_bad_weights_in_a_mixture(tmp_path, capsys):
    for bad in ["random:nan", "random:nan,patrol", "random:,patrol", "random:1:2,patrol", ":2,patrol"]:
        out = tmp_path / "m.gif"
        assert main(["play", "--preset", "tiny", "--blue", bad, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert len([line for line in err.splitlines() if "error:" in line]) == 1 and "Traceback" not in err
        assert not out.exists()


def test_sim3d_eval_json_is_written_atomically(tmp_path):
    from hrlctf.cli.output import write_files_atomically, write_text_atomically

    path = write_text_atomically(tmp_path / "a" / "rows.json", "[1]")
    assert path.read_text() == "[1]" and [p.name for p in path.parent.iterdir()] == ["rows.json"]

    def fails(folder: Path) -> list[Path]:
        (folder / "eval.json").write_text("[]")
        raise ValueError("stop")

    (tmp_path / "eval.json").write_text("old")
    with pytest.raises(ValueError):
        write_files_atomically(tmp_path, fails)
    assert (tmp_path / "eval.json").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "eval.json"]


def test_option_helpers():
    assert opt.steps("2.5") == 3 and opt.steps(7) == 7
    assert math.isclose(opt.number_range(0, 1, lo_open=True)("1e-9"), 1e-9)
    assert opt.int_range(1, 3)("+2") == 2
    assert opt.format_bytes(3 * 1024**3) == "3.0 GiB" and opt.format_bytes(5 * 1024**2) == "5 MiB"


def test_eval_runs_at_the_top_seed(tmp_path, capsys):
    pytest.importorskip("torch")
    assert main(["eval", "ppo", "--opponents", "stay", "--games", "2", "--seed", TOP_SEED,
                 "--out", str(tmp_path)]) == 0
    capsys.readouterr()


def test_sweep_refuses_a_bad_grid_value_before_creating_its_folder(tmp_path, capsys):
    pytest.importorskip("torch")
    out = tmp_path / "sweep"
    for grid in ["ppo.lr=nan", "ppo.lr=1e-4,inf", "ppo.minibatch=0"]:
        assert main(["sweep", "--preset", "tiny", "--steps", "10", "--grid", grid, "--out", str(out)]) == 2
        assert "ppo." in _one_line(capsys.readouterr().err)
        assert not out.exists()


def _one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]
