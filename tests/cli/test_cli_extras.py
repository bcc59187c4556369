"""A missing optional extra: the CLI, with the extra's module blocked, names the extra in one line (exit 2) before it
creates anything, and never shows a traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hrlctf.cli.extras import COMMAND_EXTRAS, EXTRA_MODULES, has_module, install_hint

# Runs each command line through the real entry point (``python -m hrlctf.cli``) in one process in which the
# modules named on argv[1] cannot be imported; prints {"argv": ..., "code": ..., "err": ...} per command.
RUNNER = r"""
import contextlib, io, json, runpy, sys
for name in sys.argv[1].split(","):
    sys.modules[name] = None  # `import name` now raises ImportError, as without the extra
for line in sys.argv[2:]:
    argv = json.loads(line)
    err = io.StringIO()
    sys.argv = ["hrlctf", *argv]
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            runpy.run_module("hrlctf.cli", run_name="__main__", alter_sys=True)
            code = 0
        except SystemExit as e:
            code = e.code
    print(json.dumps({"argv": argv, "code": code, "err": err.getvalue()}))
"""


def run_blocked(tmp_path: Path, blocked: str, *commands: list[str]) -> list[dict]:
    work = tmp_path / "work"
    work.mkdir()
    proc = subprocess.run([sys.executable, "-c", RUNNER, blocked, *(json.dumps(c) for c in commands)],
                          cwd=work, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    rows = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(rows) == len(commands)
    assert sorted(p.name for p in work.iterdir()) == [], "a command created files before failing"
    return rows


TORCH_COMMANDS = [
    ["train", "--preset", "tiny", "--steps", "100", "--out", "runs/t"],
    ["eval", "hrl", "--games", "1", "--out", "ev"],
    ["export", "hrl", "--out", "x.pt"],
    ["library", "attack=runs/a", "--out", "lib.pt"],
    ["sweep", "--steps", "100", "--out", "sw"],
    ["reproduce", "--scale", "tiny", "--out", "rep"],
    ["sim3d-finetune", "hrl", "--steps", "10", "--out", "ft"],
]


def test_without_torch_every_training_command_names_the_rl_extra(tmp_path):
    rows = run_blocked(tmp_path, "torch", *TORCH_COMMANDS,
                       ["play", "--blue", "hrl", "--red", "patrol", "--out", "m.gif"],
                       ["sim3d", "--blue", "ppo", "--out", "m.mp4"])
    for row in rows:
        assert row["code"] == 2, row
        lines = row["err"].strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in row["err"], row
        assert lines[0].startswith(f"hrlctf {row['argv'][0]}: error: "), row
        if row["argv"][0] != "sim3d" or has_module("mujoco"):  # sim3d checks MuJoCo first
            assert 'pip install -e ".[rl]"' in lines[0] and "rl extra" in lines[0], row


def test_without_torch_the_game_commands_still_work(tmp_path):
    rows = run_blocked(tmp_path, "torch", ["config", "--preset", "tiny"], ["play", "--help"], ["train", "--help"])
    assert [r["code"] for r in rows] == [0, 0, 0] and all(r["err"] == "" for r in rows)


def test_ray_backend_without_the_cluster_extra_fails_before_creating_its_folder(tmp_path):
    rows = run_blocked(tmp_path, "ray", ["reproduce", "--scale", "tiny", "--backend", "ray", "--out", "rep"],
                       ["sweep", "--backend", "ray", "--steps", "100", "--out", "sw"])
    for row in rows:
        assert row["code"] == 2 and 'pip install -e ".[cluster]"' in row["err"], row
        assert len(row["err"].strip().splitlines()) == 1


def test_3d_commands_without_mujoco_name_the_sim3d_extra(tmp_path):
    rows = run_blocked(tmp_path, "mujoco", ["sim3d", "--out", "m.mp4"], ["sim3d-eval", "--games", "1"],
                       ["sim3d-finetune", "hrl", "--steps", "10", "--out", "ft"])
    for row in rows:  # the 3D commands' own check (exit 1, see hrlctf.cli.sim3d)
        assert row["code"] == 1 and "hrlctf[sim3d]" in row["err"], row
        assert len(row["err"].strip().splitlines()) == 1


def test_the_extras_table_names_real_extras():
    import tomllib

    pyproject = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())
    extras = pyproject["project"]["optional-dependencies"]
    assert set(EXTRA_MODULES) <= set(extras)
    for command, need in COMMAND_EXTRAS.items():
        assert callable(need) or set(need) <= set(EXTRA_MODULES), command
    assert install_hint("rl") == 'pip install -e ".[rl]"'


@pytest.mark.parametrize("name", ["json", "numpy"])
def test_has_module_finds_installed_modules(name):
    assert has_module(name) and not has_module("no_such_module_hrlctf")
