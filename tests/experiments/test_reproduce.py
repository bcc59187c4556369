"""A tiny end-to-end reproduction: sub-policies, both HCs and PPO, adaptation runs and Table 4.2."""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import replace

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("scipy")

from hrlctf.experiments.reproduce import reproduce, scale_config  # noqa: E402
from hrlctf.game.config import ConfigError  # noqa: E402


def test_tiny_reproduction_writes_the_table_and_resumes(tmp_path):
    torch.set_num_threads(2)
    # two worker processes (the quick scale's local backend); the resuming call below runs them in-process
    cfg = scale_config("tiny", targets=("strong", "slow"), game="tiny", workers=2)
    logs: list[str] = []
    rep = reproduce(cfg, tmp_path / "r", log=logs.append)
    out = tmp_path / "r"
    assert (out / "library.pt").exists()
    for m in ("confidence", "fixed", "ppo"):
        assert json.loads((out / "source" / f"{m}-r0" / "done.json").read_text())["stopped"] in ("budget",
                                                                                                  "steady state")
        for t in ("strong", "slow"):
            for r in range(2):
                assert (out / "adapt" / m / t / f"r{r}" / "done.json").exists()
    adapted = out / "adapt" / "confidence" / "strong" / "r0"
    assert (adapted / "library.pt").exists()  # the HC's sub-policies travel with the run
    assert str(adapted / "library.pt") in (adapted / "config.toml").read_text()
    table = (out / "report" / "table.md").read_text()
    assert "Confidence HC δ" in table and "| Strong | - |" in table and "| - | Slow |" in table
    rows = rep["rows"]
    assert [r["target"] for r in rows] == ["strong", "slow"]
    for r in rows:
        for m in ("confidence", "fixed", "ppo"):
            s = r[m]
            assert s["replicates"] == 2 and 0.0 <= s["sigma"] <= 1.0 and -1.0 <= s["delta"] <= 1.0
    assert (out / "report" / "table.csv").read_text().count("\n") == 3
    figs = sorted(p.name for p in (out / "report").glob("fig*.png"))
    assert figs == ["fig4_4_metrics.png", "fig4_5_delta_heatmaps.png", "fig4_6_transient.png", "fig4_7_usage.png"]
    assert rep["figures"] == [f"report/{f}" for f in figs]
    assert set(rep["stage_minutes"]) == {"sub-policies", "source policies", "adaptation", "report"}
    # flat PPO logs its estimated sub-policy usage (shares of the sub-rewards its play earned) for Figure 4.7
    with open(out / "adapt" / "ppo" / "strong" / "r0" / "progress.csv") as f:
        rows_csv = list(csv.DictReader(f))
    shares = [[float(r[f"est_{k}"]) for k in ("attack", "scout", "defend")] for r in rows_csv]
    assert all(abs(sum(x) - 1.0) < 1e-9 for x in shares if not any(map(math.isnan, x)))
    # a second call finds every run finished: nothing is retrained, the report is rebuilt identically
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("checkpoint.pt")}
    assert len(stamps) == 3 + 3 + 12
    again_log: list[str] = []
    again = reproduce(replace(cfg, workers=1), out, log=again_log.append)
    assert again["rows"] == rows
    # the plain log: every run finished once, with the stage's count and an ETA; a rerun skips each, saying so
    done = [line for line in logs if ": finished in " in line]  # the sub-policies: one shared-encoder job
    assert len(done) == 1 + 3 + 12 and all(re.search(r" \| ETA (\d+s|\d+m\d\ds|\?)$", line) for line in done)
    assert sum(line.startswith("[3/3 runs] ") for line in done) == 1 and done[-1].startswith("[12/12 runs] adapt/")
    assert any(line.startswith("stage 3: adaptation") for line in logs)
    skipped = [line for line in again_log if line.endswith("skipped (finished)", 0, line.rfind(" | ETA"))]
    assert len(skipped) == 16 and not any(": started" in line or ": finished" in line for line in again_log)
    assert "[12/12 runs] adapt/ppo/slow/r1: skipped (finished) | ETA 0s" in again_log
    assert {p: p.stat().st_mtime_ns for p in out.rglob("checkpoint.pt")} == stamps


def test_bad_reproduction_settings_are_refused():
    with pytest.raises(ConfigError, match="targets"):
        scale_config("tiny", targets=("sideways",))
    with pytest.raises(ConfigError, match="scale"):
        scale_config("huge")
    with pytest.raises(ConfigError, match="source_replicates"):
        scale_config("tiny", replicates=1, source_replicates=2)
    with pytest.raises(ConfigError, match="workers"):
        scale_config("tiny", workers=0)
    with pytest.raises(ConfigError, match="map.height"):
        scale_config("tiny", game_overrides=("map.height=2",))


def test_quick_scale_plays_the_thesis_rules_on_a_smaller_field():
    from hrlctf.experiments.reproduce import source_game
    from hrlctf.game.config import preset

    g, thesis = source_game(scale_config("quick")), preset("thesis")
    assert (g.map.height, g.map.width, g.max_steps) == (12, 12, 100)
    assert g.blue == thesis.blue and g.red == thesis.red and g.territory_bias == thesis.territory_bias
    assert g.obs.full and g.obs.mode == "agent"


def test_ray_backend_runs_the_stages_as_tasks(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        cfg = scale_config("tiny", targets=("weak",), methods=("ppo",), replicates=2, backend="ray")
        rep = reproduce(cfg, tmp_path / "r", log=lambda _: None)
    finally:
        ray.shutdown()
    assert not (tmp_path / "r" / "library.pt").exists()  # flat PPO alone trains no sub-policies
    assert rep["rows"][0]["ppo"]["replicates"] == 2
    for r in range(2):
        assert (tmp_path / "r" / "adapt" / "ppo" / "weak" / f"r{r}" / "done.json").exists()
