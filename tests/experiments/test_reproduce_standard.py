"""The ``standard`` scale (the thesis game itself), the steady-state settings of a reproduction, and a reproduction
that resumes after it was cut off mid-run to the report an uninterrupted one writes."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("scipy")

from hrlctf.experiments import reproduce as rp  # noqa: E402
from hrlctf.game.config import ConfigError  # noqa: E402
from hrlctf.rl.trainer import Trainer  # noqa: E402

QUICK_TOML = (Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "reproduce-quick-2026-12-14"
              / "reproduce.toml")


def test_the_standard_scale_is_the_thesis_game_with_four_replicates_of_everything():
    cfg = rp.scale_config("standard")
    g = rp.source_game(cfg)
    assert cfg.game == "thesis" and cfg.game_overrides == ()
    assert (g.map.height, g.map.width, g.max_steps, g.territory_bias) == (20, 20, 200, 2.0)
    assert (g.blue.n_ground, g.red.n_ground) == (4, 4)
    assert cfg.source_replicates == 4 and cfg.replicates == 4
    assert cfg.source_steps >= 5_000_000 and 0 < cfg.source_min_steps < cfg.source_steps
    # sources stop on the slope test at 0.01 per 1024-episode block over 8 blocks
    assert (cfg.steady_window, cfg.steady_blocks, cfg.steady_tol, cfg.steady_level) == (1024, 8, 0.01, 0.95)
    # the adaptation curve's window is smooth enough for tau's 0.02 band (binomial sd at p = 0.5: 0.031) and the
    # run long enough that sigma (its last 20 %) spans two windows
    assert cfg.curve_window >= 256 and 0.2 * cfg.adapt_episodes >= 2 * cfg.curve_window
    assert list(rp.SCALES) == ["tiny", "quick", "standard", "paper"]


@pytest.mark.parametrize(("field", "value"), [
    ("steady_blocks", 2), ("steady_blocks", 8.0), ("steady_tol", 0.0), ("steady_tol", float("inf")),
    ("steady_level", 1.0), ("steady_level", 0.5), ("steady_window", -1),
])
def test_bad_steady_settings_are_refused_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=f"^{field} = "):
        rp.scale_config("tiny", **{field: value})


def test_unknown_settings_are_refused_and_an_old_reproduce_toml_still_loads():
    with pytest.raises(ConfigError, match="^steady_z is not a reproduce setting; expected one of .*steady_blocks"):
        rp.scale_config("tiny", steady_z=2.0)
    old = tomllib.loads(QUICK_TOML.read_text())  # written before the slope test: steady_tol = 0.02, no steady_blocks
    cfg = rp.scale_config("quick", **{k: tuple(v) if isinstance(v, list) else v for k, v in old.items()})
    assert cfg.steady_tol == 0.02 and cfg.steady_blocks == 8  # the old tolerance, now per block of the slope


def test_a_reproduction_cut_off_mid_run_resumes_to_the_uninterrupted_report(tmp_path, monkeypatch):
    torch.set_num_threads(1)
    # 12 iterations of 512 steps per source: a checkpoint at iteration 10, then the cut
    cfg = rp.scale_config("tiny", targets=("strong",), methods=("confidence", "ppo"), source_steps=6144)
    whole = rp.reproduce(cfg, tmp_path / "whole", log=lambda _: None)

    out = tmp_path / "cut"
    real_train, real_resume = Trainer.train, Trainer.resume
    calls: dict[str, int] = {}
    resumed: list[str] = []

    def train(self, *a, **k):
        name = str(Path(self.out).relative_to(out))
        calls[name] = calls.get(name, 0) + 1
        if name == "source/confidence-r0" and calls[name] == 2:  # its second chunk: killed after checkpoint 10
            raise KeyboardInterrupt
        return real_train(self, *a, **k)

    def resume(cls, run, *a, **k):
        resumed.append(str(Path(run).relative_to(out)))
        return real_resume.__func__(cls, run, *a, **k)

    monkeypatch.setattr(Trainer, "train", train)
    with pytest.raises(KeyboardInterrupt):
        rp.reproduce(cfg, out, log=lambda _: None)
    finished = {p: p.stat().st_mtime_ns for p in out.rglob("done.json")}
    assert {str(p.parent.relative_to(out)) for p in finished} == {"sub/attack", "sub/scout", "sub/defend",
                                                                   "source/ppo-r0"}
    assert not (out / "source" / "confidence-r0" / "done.json").exists()
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("checkpoint*.pt")}

    monkeypatch.setattr(Trainer, "resume", classmethod(resume))
    log: list[str] = []
    again = rp.reproduce(cfg, out, log=log.append)
    assert resumed == ["source/confidence-r0"]  # the cut run went on from its checkpoint, the others did not rerun
    # finished and skipped: the one shared-encoder sub-policy job and the PPO source
    assert sum("skipped (finished)" in line for line in log) == 2
    assert {p: p.stat().st_mtime_ns for p in finished} == finished
    assert all(p.stat().st_mtime_ns == t for p, t in stamps.items() if "confidence-r0" not in str(p))
    assert calls["source/confidence-r0"] == 3  # the cut chunk, then the rest after the resume
    for k in ("ppo-r0", "confidence-r0"):
        a, b = (json.loads((d / "source" / k / "done.json").read_text()) for d in (tmp_path / "whole", out))
        assert a == b
    assert again["rows"] == whole["rows"]
    assert (out / "report" / "table.md").read_text() == (tmp_path / "whole" / "report" / "table.md").read_text()
