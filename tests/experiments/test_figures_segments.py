"""Figure 4.7's panel of the HC's mean segment length per training iteration (``hc_segment_length``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hrlctf.experiments import figures as fg

from .test_figures import image, write_progress

pytest.importorskip("PIL.Image")
pytest.importorskip("matplotlib")


def _hc_run(tmp_path: Path, tag: str, seg_src: np.ndarray, seg_tgt: np.ndarray) -> tuple[Path, Path]:
    rng = np.random.default_rng(len(tag))
    paths = []
    for part, seg in (("source", seg_src), ("target", seg_tgt)):
        ep = np.arange(1, seg.size + 1) * 40.0
        share = rng.dirichlet(np.ones(2), size=ep.size)
        cols = {"hc_switch_rate": 1 / seg, fg.SEGMENT_COLUMN: seg, "hc_uncertainty": np.full(ep.size, 0.3),
                "use_attack": share[:, 0], "use_scout": share[:, 1]}
        paths.append(write_progress(tmp_path / f"{tag}-{part}.csv", ep, cols))
    return paths[0], paths[1]


def test_usage_figure_shows_each_hc_runs_mean_segment_length(tmp_path: Path) -> None:
    seg_src = np.geomspace(80.0, 3.0, 12)  # long segments early, shorter as the HC grows confident
    seg_tgt = np.r_[np.geomspace(40.0, 5.0, 11), np.nan]  # an iteration without a decision: a gap, not a zero
    src, tgt = _hc_run(tmp_path, "conf", seg_src, seg_tgt)
    fixed = _hc_run(tmp_path, "fixed", np.full(12, 4.0), np.full(12, 4.0))
    fig = fg.usage_figure(src, tgt, "confidence HC", hc_runs={"fixed HC": fixed})
    try:
        assert len(fig.axes) == 2
        ax = fig.axes[1]
        assert "segment length" in ax.get_title() and ax.get_yscale() == "log"
        lines = {ln.get_label(): ln for ln in ax.get_lines() if not ln.get_label().startswith("_")}
        assert set(lines) == {"this HC", "fixed HC"}
        np.testing.assert_array_equal(lines["this HC"].get_ydata(), np.r_[seg_src, seg_tgt])
        np.testing.assert_array_equal(lines["fixed HC"].get_ydata(), np.full(24, 4.0))
    finally:
        fig.clf()
    # the written figure: a usage panel, the segment panel and flat PPO's estimates below
    one = image(fg.plot_usage(src, tgt, tmp_path / "one.png", "confidence HC"))
    ppo_src = write_progress(tmp_path / "p-s.csv", np.arange(1, 13) * 40.0, {"est_attack": np.full(12, 0.5),
                                                                          "est_scout": np.full(12, 0.5)})
    three = image(fg.plot_usage(src, tgt, tmp_path / "three.png", ppo=(ppo_src, ppo_src)))
    assert three.shape[0] == 3 * one.shape[0] // 2 and three.shape[1] == one.shape[1]


def test_usage_figure_without_the_segment_column_keeps_its_panels(tmp_path: Path) -> None:
    ep = np.arange(1, 9) * 40.0
    cols = {"use_attack": np.full(8, 0.4), "use_scout": np.full(8, 0.6)}  # a log from before the column
    src = write_progress(tmp_path / "s.csv", ep, cols)
    fig = fg.usage_figure(src, src)
    try:
        assert len(fig.axes) == 1
    finally:
        fig.clf()
