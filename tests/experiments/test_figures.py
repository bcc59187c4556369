"""Tests of ``hrlctf.experiments.figures``: each figure is a non-empty PNG from small synthetic data, and bad
input is refused (an exception, or ``None`` where the figure has nothing to show) without writing a file."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hrlctf.experiments import figures as fg
from hrlctf.experiments.metrics import adaptation_metrics

PIL = pytest.importorskip("PIL.Image")
pytest.importorskip("matplotlib")

SPEEDS = ("slower", "same", "faster")
STRENGTHS = ("weaker", "same", "stronger")


def image(path: Path) -> np.ndarray:
    """The PNG at ``path`` as an (H, W, C) array, after checking it is a real, non-blank picture."""
    assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with PIL.open(path) as im:
        px = np.asarray(im.convert("RGB"))
    assert px.shape[0] > 100 and px.shape[1] > 100
    assert len(np.unique(px.reshape(-1, 3), axis=0)) > 10  # drawn on, not one flat colour
    return px


def curve(rng: np.random.Generator, n: int, start: float, end: float) -> tuple[np.ndarray, np.ndarray]:
    x = np.arange(1, n + 1, dtype=np.float64) * 50
    y = np.clip(end + (start - end) * np.exp(-np.arange(n) / 5) + rng.normal(0, 0.01, n), 0, 1)
    return x, y


def write_progress(path: Path, episodes: np.ndarray, columns: dict[str, np.ndarray]) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "episodes", "win_rate", *columns])
        for i, e in enumerate(episodes):
            w.writerow([i, e, 0.5, *(float(v[i]) for v in columns.values())])
    return path


def test_plot_metrics(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    xs, ys = curve(rng, 30, 0.2, 0.8)
    x, y = curve(rng, 30, 0.4, 0.75)
    m = adaptation_metrics(x, y, source=float(ys[-5:].mean()))
    assert m.tau is not None
    out = fg.plot_metrics(xs, ys, x, y, m, tmp_path / "m.png", "confidence, target stronger")
    assert out == tmp_path / "m.png"
    assert image(out).shape[:2] == (480, 840)  # 7 x 4 inches at 120 dpi
    flat = adaptation_metrics(x, np.full_like(x, 0.3), source=0.5)  # no recovery: tau is N/A
    assert flat.tau is None
    image(fg.plot_metrics(xs, ys, x, np.full_like(x, 0.3), flat, tmp_path / "flat.png"))


def test_plots_are_deterministic(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    xs, ys = curve(rng, 20, 0.3, 0.7)
    m = adaptation_metrics(xs, ys, source=0.9)
    a = fg.plot_metrics(xs, ys, xs, ys, m, tmp_path / "a.png")
    b = fg.plot_metrics(xs, ys, xs, ys, m, tmp_path / "b.png")
    assert np.array_equal(image(a), image(b))


def delta_rows(rng: np.random.Generator, methods: tuple[str, ...]) -> list[dict[str, Any]]:
    return [{"speed": sp, "strength": st, **{m: {"delta": float(rng.uniform(0, 0.4))} for m in methods}}
            for sp in SPEEDS for st in STRENGTHS]


def test_plot_delta_heatmaps(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    methods = ("confidence", "fixed", "ppo")
    rows = delta_rows(rng, methods)
    out = fg.plot_delta_heatmaps(rows, methods, tmp_path / "d.png")
    assert out == tmp_path / "d.png"
    two = image(out)
    one = image(fg.plot_delta_heatmaps(rows[:4], methods[:2], tmp_path / "d1.png"))  # missing cells are blank
    assert two.shape[1] > one.shape[1]  # one panel per method compared with the confidence HC


def test_plot_delta_heatmaps_refuses_bad_input(tmp_path: Path) -> None:
    rows = delta_rows(np.random.default_rng(3), ("confidence", "fixed"))
    assert fg.plot_delta_heatmaps(rows, ["fixed", "ppo"], tmp_path / "x.png") is None  # nothing to compare with
    assert fg.plot_delta_heatmaps(rows, ["confidence"], tmp_path / "x.png") is None
    assert not (tmp_path / "x.png").exists()
    rows[0]["speed"] = "sideways"
    with pytest.raises(ValueError):  # an unknown speed has no row in the grid
        fg.plot_delta_heatmaps(rows, ["confidence", "fixed"], tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_plot_transient(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    curves = {t: {m: [curve(rng, 15, 0.3, 0.8) for _ in range(3)] for m in ("confidence", "fixed")}
              for t in ("stronger-same", "same-faster")}
    out = fg.plot_transient(curves, tmp_path / "t.png")
    assert out == tmp_path / "t.png"
    assert image(out).shape[:2] == (456, 1200)  # two 5 x 3.8 inch panels at 120 dpi


def test_plot_transient_refuses_an_unknown_method(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    with pytest.raises(KeyError, match="telepathy"):
        fg.plot_transient({"same-same": {"telepathy": [curve(rng, 5, 0.1, 0.2)]}}, tmp_path / "t.png")
    assert not (tmp_path / "t.png").exists()


def usage_csvs(tmp_path: Path, prefix: str, tag: str) -> tuple[Path, Path]:
    rng = np.random.default_rng(6)
    names = ("attack", "defend", "scout")
    paths = []
    for part in ("source", "target"):
        ep = np.arange(1, 13) * 40.0
        share = rng.dirichlet(np.ones(len(names)), size=ep.size)
        cols = {f"{prefix}{n}": share[:, k] for k, n in enumerate(names)}
        paths.append(write_progress(tmp_path / f"{tag}-{part}.csv", ep, cols))
    return paths[0], paths[1]


def test_plot_usage(tmp_path: Path) -> None:
    src, tgt = usage_csvs(tmp_path, "use_", "hc")
    out = fg.plot_usage(src, tgt, tmp_path / "u.png", "confidence HC")
    assert out == tmp_path / "u.png"
    top = image(out)
    ppo = usage_csvs(tmp_path, "est_", "ppo")
    both = image(fg.plot_usage(src, tgt, tmp_path / "u2.png", ppo=ppo))
    assert both.shape[0] == 2 * top.shape[0] and both.shape[1] == top.shape[1]  # a second panel below
    no_est = usage_csvs(tmp_path, "use_", "flat")  # a flat run without est_ columns: its panel is left out
    assert image(fg.plot_usage(src, tgt, tmp_path / "u3.png", ppo=no_est)).shape == top.shape


def test_plot_usage_refuses_progress_without_usage(tmp_path: Path) -> None:
    src, tgt = usage_csvs(tmp_path, "est_", "flat")  # no use_ columns: not a hierarchical run
    assert fg.plot_usage(src, tgt, tmp_path / "u.png") is None
    assert not (tmp_path / "u.png").exists()
    with pytest.raises(FileNotFoundError):
        fg.plot_usage(tmp_path / "missing.csv", tgt, tmp_path / "u.png")


def sweep_results(grid: dict[str, list[str]]) -> list[dict[str, Any]]:
    out = []
    for i, lr in enumerate(grid["lr"]):
        for j, ent in enumerate(grid["ent"]):
            reached = (i + j) % 3 != 0
            out.append({"combo": {"lr": lr, "ent": ent}, "win_rate": 0.2 + 0.1 * i + 0.05 * j,
                        "episodes_to_target": 1000.0 * (1 + i + j) if reached else None})
    return out


def test_plot_sweep(tmp_path: Path) -> None:
    grid = {"lr": ["1e-4", "3e-4", "1e-3"], "ent": ["0.0", "0.01"]}
    out = fg.plot_sweep(sweep_results(grid), ("lr", "ent"), grid, tmp_path / "s.png", 0.6)
    assert out == tmp_path / "s.png"
    assert image(out).shape[:2] == (480, 1200)  # 10 x 4 inches at 120 dpi
    never = [dict(r, episodes_to_target=None) for r in sweep_results(grid)]  # no run reached the target
    image(fg.plot_sweep(never, ("lr", "ent"), grid, tmp_path / "never.png", 0.6))


def test_plot_sweep_refuses_bad_input(tmp_path: Path) -> None:
    grid = {"lr": ["1e-4", "3e-4"], "ent": ["0.0", "0.01"]}
    results = sweep_results(grid)
    results[1]["combo"]["ent"] = "0.5"  # a run outside the grid
    with pytest.raises(ValueError, match="0.5"):
        fg.plot_sweep(results, ("lr", "ent"), grid, tmp_path / "s.png", 0.6)
    with pytest.raises(ValueError):  # heat maps need exactly two keys
        fg.plot_sweep(sweep_results(grid), ("lr",), grid, tmp_path / "s.png", 0.6)
    with pytest.raises(KeyError, match="gamma"):
        fg.plot_sweep(sweep_results(grid), ("lr", "gamma"), grid, tmp_path / "s.png", 0.6)
    assert not (tmp_path / "s.png").exists()


def _quick_scale(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """A quick-scale shape: ~7,000 source episodes, 384 adaptation episodes."""
    xs = np.arange(1, 141) * 50.0
    ys = np.clip(0.85 + rng.normal(0, 0.02, xs.size), 0, 1)
    x = np.arange(1, 25) * 16.0
    y = np.clip(0.8 - 0.45 * np.exp(-np.arange(x.size) / 5), 0, 1)
    return xs, ys, x, y


def _post_change_share(ax: Any) -> float:
    lo, hi = ax.get_xlim()
    return (hi - max(lo, 0.0)) / (hi - lo)


def test_metrics_figure_is_readable_at_quick_scale() -> None:
    xs, ys, x, y = _quick_scale(np.random.default_rng(2))
    m = adaptation_metrics(x, y, source=float(ys[-5:].mean()))
    fig = fg.metrics_figure(xs, ys, x, y, m)
    try:
        fig.canvas.draw()
        ax = fig.axes[0]
        assert _post_change_share(ax) >= 0.45  # the adaptation is not a thin strip beside the source
        box = ax.get_window_extent()
        (legend,) = fig.legends
        assert not legend.get_window_extent().overlaps(box)  # the legend covers no curve
        delta = next(t for t in ax.texts if t.get_text().startswith("δ"))
        tb = delta.get_window_extent()
        assert box.x0 <= tb.x0 and tb.x1 <= box.x1 and box.y0 <= tb.y0 and tb.y1 <= box.y1
    finally:
        fig.clf()


def test_text_color_contrasts_with_the_cell() -> None:
    assert fg.text_color((0.4, 0.0, 0.05, 1.0)) == "white"  # dark red
    assert fg.text_color((0.02, 0.19, 0.38, 1.0)) == "white"  # dark blue
    assert fg.text_color((0.97, 0.97, 0.97, 1.0)) == "black"
    assert fg.text_color((0.96, 0.65, 0.51, 1.0)) == "black"  # light red


def test_heatmap_numbers_are_white_on_dark_cells() -> None:
    rows = [{"speed": sp, "strength": st, "confidence": {"delta": 0.1}, "fixed": {"delta": 0.1 + d}}
            for (sp, st), d in zip([(a, b) for a in SPEEDS for b in STRENGTHS], np.linspace(-0.3, 0.3, 9),
                                   strict=True)]
    fig = fg.delta_heatmaps_figure(rows, ["confidence", "fixed"])
    try:
        ax = fig.axes[0]
        im = ax.images[0]
        colors = {t.get_text(): t.get_color() for t in ax.texts}
        assert colors["-0.300"] == "white" and colors["+0.300"] == "white" and colors["+0.000"] == "black"
        for t in ax.texts:
            cell = im.cmap(im.norm(float(t.get_text())))
            assert t.get_color() == fg.text_color(cell)
    finally:
        fig.clf()


def test_usage_figure_gives_the_post_change_part_half_the_width(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    xs, _, x, _ = _quick_scale(rng)
    share = rng.dirichlet(np.ones(2), size=xs.size)
    src = write_progress(tmp_path / "s.csv", xs, {"use_a": share[:, 0], "use_b": share[:, 1]})
    tgt = write_progress(tmp_path / "t.csv", x, {"use_a": share[: x.size, 0], "use_b": share[: x.size, 1]})
    fig = fg.usage_figure(src, tgt)
    try:
        assert _post_change_share(fig.axes[0]) >= 0.45
    finally:
        fig.clf()
