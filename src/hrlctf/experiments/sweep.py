"""``hrlctf sweep``: a full-factorial hyperparameter sweep and its heat maps (thesis Figure 4.3).

The thesis chose PPO's batch size and learning rate from a full factorial, judged by training time and win rate,
then the HC's c_max and c_delta from a smaller one around the best region. :func:`sweep` trains one run per
combination of the ``grid`` values (any ``TrainConfig`` keys, e.g. ``ppo.minibatch`` and ``ppo.lr``, or
``hc.c_max`` and ``hc.c_delta``, the thesis's c_max and c_delta of the ``confidence`` switching rule, see
:mod:`hrlctf.rl.switching`) for the same step budget and seed, and records per run:

- ``win_rate``: the mean win rate over the run's last 20 % of episodes (the thesis's steady-state rule);
- ``minutes``: wall-clock training time, and ``steps_per_s``;
- ``episodes_to_target``: episodes until the moving win rate (``window`` episodes) first reached ``target``
  (empty when it never did): the "training time" that matters for choosing settings.

Written to ``<out>/sweep.csv`` and ``sweep.json``, and with two grid keys, ``fig4_3_sweep.png``: heat maps of win
rate and episodes to target over the grid (lighter is better, as in the thesis). Finished runs are skipped, so
an interrupted sweep resumes; runs go through :func:`~hrlctf.experiments.jobs.run_jobs` (local, workers, Ray).
"""

from __future__ import annotations

import csv
import itertools
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..game.config import ConfigError, apply_overrides, dump_toml
from ..progress import ProgressOptions
from ..rl.checkpoint import has_checkpoint
from ..rl.config import TrainConfig
from ..rl.trainer import Trainer
from .adaptation import win_curve
from .jobs import run_jobs

__all__ = ["DEFAULT_GRIDS", "parse_grid", "sweep"]

#: The thesis's two factorials (Figure 4.3): PPO's minibatch x learning rate, and the confidence HC's c_max (the
#: confidence it must reach to switch) x c_delta (the threshold's drop per step of a hold; 0: constant, as in the
#: thesis's runs).
DEFAULT_GRIDS: dict[str, dict[str, list[str]]] = {
    "ppo": {"ppo.minibatch": ["128", "256", "512"], "ppo.lr": ["1e-4", "3e-4", "1e-3"]},
    "hc": {"hc.c_max": ["0.2", "0.4", "0.6"], "hc.c_delta": ["0.0", "0.01"]},
}


def parse_grid(items: Sequence[str]) -> dict[str, list[str]]:
    """``["ppo.lr=1e-4,3e-4", "ppo.minibatch=128,256"]`` -> ``{"ppo.lr": ["1e-4", "3e-4"], ...}``."""
    grid: dict[str, list[str]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not sep or not key.strip() or not vals:
            raise ConfigError(f"grid {item!r} is not allowed; expected key=v1,v2,... e.g. ppo.lr=1e-4,3e-4")
        if key.strip() in grid:
            raise ConfigError(f"grid key {key.strip()!r} is given twice")
        grid[key.strip()] = vals
    return grid


def _name(combo: dict[str, str]) -> str:
    return "_".join(f"{k.split('.')[-1]}={v}" for k, v in combo.items())


def _job(job: dict[str, Any]) -> dict[str, Any]:
    """Train (or resume, or skip) one combination; returns its figures."""
    out = Path(job["out"])
    done = out / "done.json"
    if done.exists():
        return json.loads(done.read_text())
    cfg: TrainConfig = job["train"]
    t0 = time.time()
    tr = Trainer.resume(out) if has_checkpoint(out) else Trainer(cfg, out)
    tr.train(progress=False)
    tr.save()
    minutes = (time.time() - t0) / 60
    res = {"combo": job["combo"], "run": out.name, "global_step": tr.global_step, "episodes": tr.episodes,
           "minutes": minutes, "steps_per_s": tr.global_step / max(minutes * 60, 1e-9),
           **_curve_figures(out / "progress.csv", job["window"], job["target"])}
    done.write_text(json.dumps(res, indent=2))
    return res


def _curve_figures(progress: Path, window: int, target: float) -> dict[str, Any]:
    x, y = win_curve(progress, 1, 1)  # per-episode outcomes
    k = max(1, int(np.ceil(0.2 * y.size)))
    res: dict[str, Any] = {"win_rate": float(y[-k:].mean()), "episodes_to_target": None}
    if y.size >= window:
        xm, ym = win_curve(progress, window, 1)
        hit = np.flatnonzero(ym >= target)
        if hit.size:
            res["episodes_to_target"] = int(xm[hit[0]])
    return res


def sweep(base: TrainConfig, grid: dict[str, list[str]], out: str | Path, *, window: int = 64,
          target: float = 0.5, backend: str = "local", workers: int = 1, address: str = "",
          log: Callable[[str], None] = print, options: ProgressOptions | None = None) -> list[dict[str, Any]]:
    """Train ``base`` once per combination of ``grid`` into ``out/<combo>``; write the table and heat map.

    Every combination is validated before anything trains (a bad key or value is a :class:`ConfigError`
    naming it). Returns one dict per combination (``combo``, ``win_rate``, ``minutes``, ``episodes_to_target``,
    ...), in grid order. The runs show their progress (:func:`~hrlctf.experiments.jobs.run_jobs`; ``options``
    chooses the display).
    """
    if not grid:
        raise ConfigError("grid is empty; give at least one key=v1,v2,... (e.g. ppo.lr=1e-4,3e-4)")
    if window < 1 or not 0.0 < target <= 1.0:
        raise ConfigError(f"window = {window}, target = {target} are not allowed; expected window >= 1 and "
                          "target in (0, 1]")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    keys = list(grid)
    jobs = []
    for values in itertools.product(*(grid[k] for k in keys)):
        combo = dict(zip(keys, values, strict=True))
        cfg = apply_overrides(replace(base, tensorboard=False), [f"{k}={v}" for k, v in combo.items()])
        jobs.append({"train": cfg, "combo": combo, "out": str(out / _name(combo)), "root": str(out),
                     "total": cfg.total_steps, "unit": "steps", "window": window, "target": target})
    (out / "sweep.toml").write_text(dump_toml(base))
    results = run_jobs(_job, jobs, backend=backend, workers=workers, address=address, log=log, title="sweep",
                       options=options)
    with open(out / "sweep.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([*keys, "win_rate", "episodes_to_target", "minutes", "steps_per_s", "global_step", "episodes"])
        for r in results:
            w.writerow([*(r["combo"][k] for k in keys), f"{r['win_rate']:.4f}",
                        "" if r["episodes_to_target"] is None else r["episodes_to_target"], f"{r['minutes']:.3f}",
                        f"{r['steps_per_s']:.1f}", r["global_step"], r["episodes"]])
    (out / "sweep.json").write_text(json.dumps({"grid": grid, "window": window, "target": target,
                                                "results": results}, indent=2))
    if len(keys) == 2:
        from .figures import plot_sweep

        plot_sweep(results, keys, grid, out / "fig4_3_sweep.png", target)
    return results
