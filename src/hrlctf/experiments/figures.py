"""The report's figures, after the thesis's: 4.4 (delta, tau, sigma on a real curve), 4.5 (delta differences
between methods over the targets), 4.6 (transient win rate of the confidence and fixed-step HCs) and 4.7 (the
HC's sub-policy usage before and after the change, beside flat PPO's estimated usage), and 4.3 (a sweep's heat
maps). Figure 4.7 also shows the HC's mean segment length per training iteration. All are written as PNG with
matplotlib's Agg backend."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .metrics import AdaptationMetrics

__all__ = ["plot_metrics", "metrics_figure", "plot_delta_heatmaps", "delta_heatmaps_figure", "text_color",
           "plot_transient", "plot_usage", "usage_figure", "plot_sweep"]

_STRENGTH = ("weaker", "same", "stronger")
_SPEED = ("slower", "same", "faster")
_TITLE = {"confidence": "confidence HC", "fixed": "fixed HC", "ppo": "PPO",
          "confidence-ft": "confidence HC + fine-tuned subs"}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _recent(x_src: np.ndarray, span: float) -> np.ndarray:
    """Mask of the source points in the last ``span`` episodes before the change (at least two points)."""
    keep = x_src >= x_src[-1] - span
    if keep.sum() < 2:
        keep[-min(2, x_src.size):] = True
    return keep


def metrics_figure(x_src: np.ndarray, y_src: np.ndarray, x: np.ndarray, y: np.ndarray, m: AdaptationMetrics,
                   title: str = "") -> Any:
    """Figure 4.4 as a matplotlib ``Figure``: the end of the source curve (as many episodes as the target
    has, so the adaptation fills half the width), the change, the target curve, and delta, tau, sigma marked on
    them; the legend sits below the axes, the delta label left of the change line."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    shift = float(x_src[-1])
    span = float(x[-1]) if x.size else 1.0
    keep = _recent(np.asarray(x_src, np.float64), span)
    ax.plot(x_src[keep] - shift, y_src[keep], color="0.5", label=f"source (last {span:.0f} episodes)")
    ax.plot(x, y, color="C0", label="target (online)")
    ax.axvline(0, color="k", lw=0.8)
    ax.axhline(m.source, color="0.5", ls=":", lw=0.8)
    ax.axhline(m.sigma, color="C2", ls="--", lw=1, label=f"σ = {m.sigma:.3f}")
    ax.annotate("", xy=(0, m.after_change), xytext=(0, m.source), arrowprops={"arrowstyle": "<->", "color": "C3"})
    mid = min(max((m.source + m.after_change) / 2, 0.06), 0.94)
    ax.annotate(f"δ = {m.delta:.3f}", xy=(0, mid), xytext=(-5, 0), textcoords="offset points", ha="right",
                va="center", color="C3", fontsize=9)
    if m.tau is not None:
        ax.axvline(m.tau, color="C1", ls="--", lw=1, label=f"τ = {m.tau:.0f} episodes")
    ax.set_xlim(-span, span)
    ax.set_xlabel("episodes since the change")
    ax.set_ylabel("win rate")
    ax.set_ylim(0, 1)
    ax.set_title(title)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return fig


def plot_metrics(x_src: np.ndarray, y_src: np.ndarray, x: np.ndarray, y: np.ndarray, m: AdaptationMetrics,
                 path: str | Path, title: str = "") -> Path:
    """Figure 4.4 (:func:`metrics_figure`) written as a PNG to ``path``."""
    return _save(metrics_figure(x_src, y_src, x, y, m, title), path)


def _save(fig: Any, path: str | Path) -> Path:
    fig.savefig(path, dpi=120)
    _plt().close(fig)
    return Path(path)


def text_color(rgba: Sequence[float]) -> str:
    """``"black"`` or ``"white"``, whichever contrasts more with the colour ``rgba`` (WCAG relative luminance)."""
    lin = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in rgba[:3]]
    lum = 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]
    return "black" if (lum + 0.05) / 0.05 >= 1.05 / (lum + 0.05) else "white"


def delta_heatmaps_figure(rows: Sequence[dict[str, Any]], methods: Sequence[str]) -> Any | None:
    """Figure 4.5 as a ``Figure``: ``delta(other) - delta(confidence)`` over strength x speed (positive:
    confidence dropped less), each number in black or white by contrast with its cell; ``None`` without a
    confidence method and another."""
    if "confidence" not in methods or len(methods) < 2:
        return None
    others = [m for m in methods if m != "confidence"]
    plt = _plt()
    fig, axes = plt.subplots(1, len(others), figsize=(4.2 * len(others), 3.8), squeeze=False)
    for ax, other in zip(axes[0], others, strict=True):
        grid = np.full((3, 3), np.nan)
        for r in rows:
            i, j = _SPEED.index(r["speed"]), _STRENGTH.index(r["strength"])
            grid[i, j] = r[other]["delta"] - r["confidence"]["delta"]
        lim = max(0.05, float(np.nanmax(np.abs(grid)))) if np.isfinite(grid).any() else 0.05
        im = ax.imshow(grid, cmap="RdBu", vmin=-lim, vmax=lim, origin="lower")
        for i in range(3):
            for j in range(3):
                if np.isfinite(grid[i, j]):
                    ax.text(j, i, f"{grid[i, j]:+.3f}", ha="center", va="center", fontsize=8,
                            color=text_color(im.cmap(im.norm(grid[i, j]))))
        ax.set_xticks(range(3), [s.capitalize() for s in _STRENGTH])
        ax.set_yticks(range(3), [s.capitalize() for s in _SPEED])
        ax.set_xlabel("enemy strength")
        ax.set_ylabel("enemy speed")
        ax.set_title(f"δ({_TITLE[other]}) − δ(confidence HC)", fontsize=9)
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.tight_layout()
    return fig


def plot_delta_heatmaps(rows: Sequence[dict[str, Any]], methods: Sequence[str], path: str | Path) -> Path | None:
    """Figure 4.5 (:func:`delta_heatmaps_figure`) written as a PNG to ``path``, or ``None`` (nothing written)."""
    fig = delta_heatmaps_figure(rows, methods)
    return None if fig is None else _save(fig, path)


def plot_transient(curves: dict[str, dict[str, list[tuple[np.ndarray, np.ndarray]]]], path: str | Path) -> Path:
    """Figure 4.6: every replicate's win-rate curve in the target, per method (``curves[target][method]``)."""
    plt = _plt()
    targets = list(curves)
    fig, axes = plt.subplots(1, len(targets), figsize=(5 * len(targets), 3.8), squeeze=False)
    for ax, target in zip(axes[0], targets, strict=True):
        for c, (method, reps) in enumerate(curves[target].items()):
            for k, (x, y) in enumerate(reps):
                ax.plot(x, y, color=f"C{c}", alpha=0.8, lw=1, label=_TITLE[method] if k == 0 else None)
        ax.set_title(f"target {target}")
        ax.set_xlabel("episodes since the change")
        ax.set_ylabel("win rate")
        ax.set_ylim(0, 1)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def _usage(progress: Path, prefix: str = "use_") -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A progress log's episodes and its columns starting with ``prefix`` (named without it); a column that
    equals ``prefix`` is named by it."""
    with open(progress, newline="") as f:
        rows = list(csv.DictReader(f))
    x = np.array([float(r["episodes"]) for r in rows])
    cols = [c for c in (rows[0] if rows else {}) if c.startswith(prefix)]
    return x, {(c[len(prefix):] or c): np.array([float(r[c]) for r in rows]) for c in cols}


#: The HC's mean segment length column of a progress log (living agent-steps per decision, per iteration).
SEGMENT_COLUMN = "hc_segment_length"


def plot_usage(source_progress: Path, target_progress: Path, path: str | Path, title: str = "",
               ppo: tuple[Path, Path] | None = None, hc_runs: dict[str, tuple[Path, Path]] | None = None
               ) -> Path | None:
    """Figure 4.7 (:func:`usage_figure`) written as a PNG to ``path``, or ``None`` (nothing written)."""
    fig = usage_figure(source_progress, target_progress, title, ppo, hc_runs)
    return None if fig is None else _save(fig, path)


_Line = tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # label, x and y before, x and y after


def _panel_lines(src: Path, tgt: Path, prefix: str) -> list[_Line]:
    xs, us = _usage(src, prefix)
    xt, ut = _usage(tgt, prefix)
    if not us or not ut:
        return []
    return [(name, xs, us[name], xt, ut.get(name, np.full(xt.size, np.nan))) for name in us]


def usage_figure(source_progress: Path, target_progress: Path, title: str = "",
                 ppo: tuple[Path, Path] | None = None, hc_runs: dict[str, tuple[Path, Path]] | None = None
                 ) -> Any | None:
    """Figure 4.7 as a ``Figure`` (``None`` without the HC's ``use_`` columns): the share of agent-steps
    each sub-policy acted for an HC, before and after the change (top); when the HC's log has the
    ``hc_segment_length`` column, its mean segment length per training iteration (steps between decisions, log
    scale), with that of every further HC run in ``hc_runs`` (label -> (source progress, target progress));
    and, when ``ppo = (source progress, target progress)`` of a flat run is given, flat PPO's estimated usage,
    the share of each sub-reward its play earned (bottom; the trainer's ``est_`` columns). The source is cut
    to its last episodes, as many as the target has, so the post-change part fills half the width."""
    use = _panel_lines(source_progress, target_progress, "use_")
    if not use:
        return None
    panels = [(use, title or "HC sub-policy usage", "share of agent-steps", False)]
    runs = {"this HC": (source_progress, target_progress), **(hc_runs or {})}
    seg = [(label, *line[1:]) for label, (src, tgt) in runs.items()
           for line in _panel_lines(src, tgt, SEGMENT_COLUMN)]
    if seg:
        panels.append((seg, "HC mean segment length per training iteration", "steps between decisions", True))
    if ppo is not None:
        est = _panel_lines(ppo[0], ppo[1], "est_")
        if est:
            panels.append((est, "Flat PPO: estimated usage (share of sub-rewards earned)", "share of sub-rewards",
                           False))
    plt = _plt()
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 3.6 * len(panels)), squeeze=False, sharex=True)
    span = max((float(line[3][-1]) for lines, *_ in panels for line in lines if line[3].size), default=1.0)
    for ax, (lines, ptitle, ylabel, log) in zip(axes[:, 0], panels, strict=True):
        for c, (name, xs, ys, xt, yt) in enumerate(lines):
            shift = xs[-1] if xs.size else 0.0
            keep = _recent(xs, span) if xs.size else np.zeros(0, np.bool_)
            ax.plot(np.r_[xs[keep] - shift, xt], np.r_[ys[keep], yt], color=f"C{c}", label=name)
        ax.axvline(0, color="k", lw=0.8)
        ax.set_xlim(-span, span)
        ax.set_ylabel(ylabel)
        if log:
            ax.set_yscale("log")
        else:
            ax.set_ylim(0, 1)
        ax.set_title(ptitle, fontsize=10)
        ax.legend(fontsize=8)
    axes[-1, 0].set_xlabel(f"episodes since the change (the source's last {span:.0f} shown)")
    fig.tight_layout()
    return fig


def plot_sweep(results: Sequence[dict[str, Any]], keys: Sequence[str], grid: dict[str, list[str]],
               path: str | Path, target: float) -> Path:
    """Figure 4.3: heat maps over a two-key grid of the final win rate and of the episodes until the win rate
    first reached ``target`` (lighter is better in both, as in the thesis; pink: never reached)."""
    plt = _plt()
    ky, kx = keys
    ys, xs = grid[ky], grid[kx]
    win = np.full((len(ys), len(xs)), np.nan)
    eps = np.full((len(ys), len(xs)), np.nan)
    for r in results:
        i, j = ys.index(r["combo"][ky]), xs.index(r["combo"][kx])
        win[i, j] = r["win_rate"]
        if r["episodes_to_target"] is not None:
            eps[i, j] = r["episodes_to_target"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    panels = ((win, "final win rate", "gray", "{:.2f}"),
              (eps, f"episodes to win rate {target:g}", "gray_r", "{:.0f}"))
    for ax, (data, title, cmap, fmt) in zip(axes, panels, strict=True):
        finite = data[np.isfinite(data)]
        cm = plt.get_cmap(cmap).with_extremes(bad="mistyrose")  # never reached: not to be read as the best shade
        im = ax.imshow(np.ma.masked_invalid(data), cmap=cm, origin="lower", aspect="auto",
                       vmin=finite.min() if finite.size else 0, vmax=finite.max() if finite.size else 1)
        for i in range(len(ys)):
            for j in range(len(xs)):
                v = data[i, j]
                ax.text(j, i, "never" if np.isnan(v) else fmt.format(v), ha="center", va="center", fontsize=9,
                        color="C3", fontweight="bold")
        ax.set_xticks(range(len(xs)), xs)
        ax.set_yticks(range(len(ys)), ys)
        ax.set_xlabel(kx)
        ax.set_ylabel(ky)
        ax.set_title(title)
        fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)
