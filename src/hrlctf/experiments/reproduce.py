"""``hrlctf reproduce``: the thesis's adaptation experiment from nothing to a report (Table 4.2).

Stages, each a set of independent runs under ``<out>/``:

1. ``sub/<name>``: the sub-policies (attack, scout, defend), each trained in its partial game on its sub-reward
   (Table 4.1), by default with one shared encoder (``shared_encoder``, thesis §4.1: round-robin multi-task PPO,
   :mod:`hrlctf.rl.shared_encoder`), then ``library.pt``, the sub-policy library;
2. ``source/<method>-r<k>``: the source policies, for the methods ``confidence`` (HC, confidence switching),
   ``fixed`` (HC, fixed-step switching) and ``ppo`` (flat PPO), trained until their win-rate curve is steady
   (:func:`~hrlctf.experiments.steady.steady_test`: the slope of the last ``steady_blocks`` block means of
   ``steady_window`` episodes each lies within ``steady_tol`` per block at confidence ``steady_level``, tested
   from ``source_min_steps`` on) or their step budget ends;
3. ``adapt/<method>/<target>/r<k>``: every method x target x replicate, trained online in the target from
   source replicate ``k mod source_replicates`` (HRL: the controller only; PPO: the whole network);
   the optional method ``confidence-ft`` (not in the default ``methods``) adapts from the confidence HC's source
   runs with its sub-policies fine-tuned too (``hc.finetune``), the thesis's guess at closing its steady-state gap
   to flat PPO;
4. ``report/``: Table 4.2 (Markdown, CSV, JSON) with delta, tau, sigma (mean and 95 % interval over
   replicates) and the figures.

Every run is skipped when it has finished (its ``done.json``) and resumed from its checkpoint when it was cut
off, so an interrupted reproduction continues where it stopped. ``backend = "ray"`` runs the independent runs
of a stage as Ray tasks (``ray.init(address=...)``), ``local`` one after another.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..game.config import ConfigError, GameConfig, apply_overrides, dump_toml, require
from ..game.config import preset as game_preset
from ..progress import ProgressOptions
from ..rl.checkpoint import has_checkpoint
from ..rl.config import FAST_PPO, SUB_POLICY_GAMES, TrainConfig, train_preset
from ..rl.hierarchy import SubPolicyLibrary
from ..rl.networks import NetConfig
from ..rl.switching import HCConfig
from ..rl.trainer import Trainer
from .adaptation import TARGETS, adapt_run, episode_outcomes, win_curve
from .jobs import run_jobs
from .metrics import AdaptationMetrics, adaptation_metrics, summarise
from .steady import steady_test

__all__ = ["ReproduceConfig", "SCALES", "scale_config", "source_game", "reproduce", "METHODS", "DEFAULT_METHODS",
           "source_method"]

#: The methods a reproduction can compare: confidence HC, fixed-step HC, flat PPO (the thesis's three), and the
#: confidence HC adapted with its sub-policies fine-tuned (``confidence-ft``, beyond the thesis).
METHODS = ("confidence", "fixed", "ppo", "confidence-ft")
#: The methods compared by default: the thesis's.
DEFAULT_METHODS = ("confidence", "fixed", "ppo")
#: Methods that adapt from another method's source runs, and with the sub-policies fine-tuned.
_SOURCE_OF = {"confidence-ft": "confidence"}
_FINETUNED = frozenset({"confidence-ft"})


def source_method(method: str) -> str:
    """The method whose source runs (``source/<method>-r<k>``) ``method`` adapts from (itself, or
    ``confidence`` for ``confidence-ft``)."""
    return _SOURCE_OF.get(method, method)


@dataclass(frozen=True)
class ReproduceConfig:
    """Budgets and settings of one reproduction (:data:`SCALES` holds the named ones)."""

    game: str = "thesis"
    game_overrides: tuple[str, ...] = ()
    net: str = "compact"
    frame_stack: int = 4
    shared_encoder: bool = True
    sub_steps: int = 100_000
    source_steps: int = 250_000
    adapt_episodes: int = 160
    replicates: int = 4
    source_replicates: int = 1
    targets: tuple[str, ...] = tuple(TARGETS)
    methods: tuple[str, ...] = DEFAULT_METHODS
    fixed_steps: int = 4
    curve_window: int = 32
    curve_every: int = 8
    steady_tol: float = 0.01
    steady_window: int = 0
    steady_blocks: int = 8
    steady_level: float = 0.95
    source_min_steps: int = 0
    num_envs: int = 16
    rollout_steps: int = 64
    seed: int = 0
    backend: str = "local"
    workers: int = 1
    ray_address: str = ""

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first bad field."""
        require(self.net in ("compact", "thesis"), "net", "compact or thesis", self.net)
        require(isinstance(self.shared_encoder, bool), "shared_encoder", "true or false", self.shared_encoder)
        for name in ("sub_steps", "source_steps", "adapt_episodes", "replicates", "source_replicates",
                     "curve_window", "curve_every", "num_envs", "rollout_steps", "frame_stack",
                     "fixed_steps", "workers"):
            v = getattr(self, name)
            require(isinstance(v, int) and not isinstance(v, bool) and v >= 1, name, "an integer >= 1", v)
        require(isinstance(self.steady_window, int) and self.steady_window >= 0, "steady_window",
               "an integer >= 0 (0 = 8 x curve_window)", self.steady_window)
        require(isinstance(self.steady_blocks, int) and not isinstance(self.steady_blocks, bool)
                and self.steady_blocks >= 3, "steady_blocks", "an integer >= 3 (block means in the slope fit)",
                self.steady_blocks)
        require(isinstance(self.steady_tol, int | float) and not isinstance(self.steady_tol, bool)
                and math.isfinite(self.steady_tol) and self.steady_tol > 0, "steady_tol",
                "a number > 0 (win rate per block of steady_window episodes)", self.steady_tol)
        require(isinstance(self.steady_level, int | float) and not isinstance(self.steady_level, bool)
                and 0.5 < self.steady_level < 1, "steady_level", "a number in (0.5, 1)", self.steady_level)
        require(isinstance(self.source_min_steps, int) and 0 <= self.source_min_steps <= self.source_steps,
               "source_min_steps", f"an integer in 0..source_steps = {self.source_steps}", self.source_min_steps)
        require(self.source_replicates <= self.replicates, "source_replicates", f"at most replicates = "
               f"{self.replicates}", self.source_replicates)
        bad = [t for t in self.targets if t not in TARGETS]
        if bad or not self.targets:
            raise ConfigError(f"targets = {list(self.targets)} is not allowed; expected a non-empty subset of "
                              f"{', '.join(TARGETS)}")
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise ConfigError(f"methods = {list(self.methods)} is not allowed; expected a non-empty subset of "
                              f"{', '.join(METHODS)}")
        require(self.backend in ("local", "ray"), "backend", "local or ray", self.backend)
        source_game(self)  # the game preset and its overrides must make a valid game


#: Named scales. ``tiny`` is the test scale (7x7, 1 v 1, seconds per run); ``quick`` the 2-core CPU scale (the thesis
#: game's rules, 4 v 4 and its heuristic pool, on a 12x12 field with 100-step games, two worker processes: about
#: 3.5x cheaper per step than 20x20, see docs/hierarchy.md); ``standard`` the thesis game itself (the ``thesis``
#: preset: 20x20, 200 steps, bias 2, 4 v 4) with 4 source and 4 adaptation replicates, sources trained to steady
#: state, adaptation curves long and smooth enough to measure tau and sigma (a CPU job of days on 2 cores, resumable;
#: docs/hierarchy.md gives the estimate);
#: ``paper`` the thesis's budgets and network (a GPU or cluster job).
SCALES: dict[str, ReproduceConfig] = {
    "tiny": ReproduceConfig(game="tiny", frame_stack=1, sub_steps=1024, source_steps=2048, adapt_episodes=24,
                            replicates=2, curve_window=8, curve_every=4, steady_window=16, num_envs=8),
    "quick": ReproduceConfig(game_overrides=("map.height=12", "map.width=12", "max_steps=100"), sub_steps=150_000,
                             source_steps=500_000, source_min_steps=250_000, steady_window=512, adapt_episodes=384,
                             rollout_steps=32, workers=2),
    "standard": ReproduceConfig(sub_steps=500_000, source_steps=5_000_000, source_min_steps=1_000_000,
                                steady_window=1024, adapt_episodes=2560, replicates=4, source_replicates=4,
                                curve_window=256, curve_every=64, workers=2),
    "paper": ReproduceConfig(net="thesis", sub_steps=5_000_000, source_steps=30_000_000, adapt_episodes=50_000,
                             replicates=4, source_replicates=4, curve_window=256, curve_every=1024,
                             steady_window=8192, num_envs=64),
}


def scale_config(scale: str, **overrides: Any) -> ReproduceConfig:
    """The named scale with field overrides, validated."""
    if scale not in SCALES:
        raise ConfigError(f"scale = {scale!r} is not allowed; expected one of {', '.join(SCALES)}")
    unknown = sorted(set(overrides) - {f.name for f in fields(ReproduceConfig)})
    if unknown:
        raise ConfigError(f"{unknown[0]} is not a reproduce setting; expected one of "
                          f"{', '.join(f.name for f in fields(ReproduceConfig))}")
    cfg = replace(SCALES[scale], **overrides)
    cfg.validate()
    return cfg


# ---------------------------------------------------------------------------------------------- configs
def source_game(cfg: ReproduceConfig) -> GameConfig:
    """The source game: the ``game`` preset with ``game_overrides`` applied, per-agent observations."""
    g = apply_overrides(game_preset(cfg.game), cfg.game_overrides)
    return g.replace(obs=replace(g.obs, mode="agent"))


def _base_train(cfg: ReproduceConfig, seed: int) -> TrainConfig:
    g = source_game(cfg)
    ppo = replace(FAST_PPO, num_envs=cfg.num_envs, rollout_steps=cfg.rollout_steps)
    return TrainConfig(game=g, net=NetConfig(preset=cfg.net), ppo=ppo, frame_stack=cfg.frame_stack, seed=seed,
                       total_steps=cfg.source_steps, tensorboard=False, opponents=("random", "patrol", "astar"))


def sub_policy_config(cfg: ReproduceConfig, name: str) -> TrainConfig:
    """Training config of sub-policy ``name`` at this scale (Table 4.1's partial game, clipped to the game), on the
    source game's maps with the preset's share of asymmetric ones (``map.asymmetric``, thesis §4.3.2)."""
    n_blue, n_red, red, _ = SUB_POLICY_GAMES[name]
    sub = train_preset(f"sub-{name}")
    base = _base_train(cfg, cfg.seed + 101 * (1 + list(SUB_POLICY_GAMES).index(name)))
    g = base.game
    g = g.replace(blue=replace(g.blue, n_ground=min(n_blue, g.blue.n_ground)),
                  red=replace(g.red, n_ground=min(n_red, g.red.n_ground)),
                  map=replace(g.map, asymmetric=sub.game.map.asymmetric))
    return replace(base, game=g, opponents=red, sub_reward=sub.sub_reward, shaping=sub.shaping,
                   total_steps=cfg.sub_steps)


def source_config(cfg: ReproduceConfig, method: str, library: Path, replicate: int) -> TrainConfig:
    """Training config of the source run of ``method`` (an HC over ``library``, or flat PPO; not ``confidence-ft``,
    which adapts from the ``confidence`` source runs)."""
    if method in _SOURCE_OF:
        raise ConfigError(f"method {method!r} has no source runs of its own; it adapts from {_SOURCE_OF[method]!r}'s")
    base = _base_train(cfg, cfg.seed + 1000 * (1 + METHODS.index(method)) + replicate)
    if method == "ppo":
        return base
    return replace(base, hc=HCConfig(library=str(library), switching=method, fixed_steps=cfg.fixed_steps))


# ---------------------------------------------------------------------------------------------- runs
def _train_until(tcfg: TrainConfig, out: Path, cfg: ReproduceConfig, steady: bool) -> Path:
    """Train (or resume) the run in ``out`` to its budget, stopping early at steady state when ``steady``."""
    if (out / "done.json").exists():
        return out
    tr = Trainer.resume(out) if has_checkpoint(out) else Trainer(tcfg, out)
    reason, test, block = "budget", None, cfg.steady_window or 8 * cfg.curve_window
    while True:  # whole iterations, at least the budget (as Trainer.train); a resumed run first tests where it is
        if steady and tr.iteration and _steady_due(out / "progress.csv", cfg, block, tcfg.checkpoint_every):
            test = steady_test(episode_outcomes(out / "progress.csv"), block, cfg.steady_blocks, cfg.steady_tol,
                               cfg.steady_level)
            if test is not None and test.steady:
                reason = "steady state"
                break
        if tr.global_step >= tcfg.total_steps:
            break
        tr.train(progress=False, max_iterations=tcfg.checkpoint_every)
    tr.save()
    done: dict[str, Any] = {"global_step": tr.global_step, "episodes": tr.episodes, "stopped": reason}
    if steady and reason == "budget" and tr.episodes >= cfg.steady_blocks * block:  # the final curve's test, a
        # function of the log alone: the same after a resume
        test = steady_test(episode_outcomes(out / "progress.csv"), block, cfg.steady_blocks, cfg.steady_tol,
                           cfg.steady_level)
    if test is not None:  # the final curve's slope (win rate per block) and its confidence bounds
        done["steady"] = {"block": block, "blocks": cfg.steady_blocks, "tol": cfg.steady_tol,
                          "slope": test.slope, "lower": test.lower, "upper": test.upper, "mean": test.mean}
    (out / "done.json").write_text(json.dumps(done, indent=2))
    return out


def _steady_due(progress_csv: Path, cfg: ReproduceConfig, block: int, every: int) -> bool:
    """Whether the steady-state test is due at the run's last logged iteration: the run has ``source_min_steps``
    steps and ``steady_blocks`` blocks of episodes, and ``every`` iterations before it had not, or had fewer whole
    blocks of episodes (one test per new block, not per checkpoint: fewer tests of a still-rising curve, fewer
    chances to stop it by chance). A function of the log alone, so a resumed run tests where the first run did."""
    with open(progress_csv, newline="") as f:
        rows = [(int(r["global_step"]), int(r["episodes"])) for r in csv.DictReader(f)]

    def ready(row: tuple[int, int]) -> bool:
        return row[0] >= cfg.source_min_steps and row[1] >= cfg.steady_blocks * block

    if not rows or not ready(rows[-1]):
        return False
    if len(rows) <= every or not ready(rows[-1 - every]):
        return True
    return rows[-1 - every][1] // block < rows[-1][1] // block


def _train_shared(cfg: ReproduceConfig, root: Path) -> None:
    """Train (or resume) the sub-policies with one shared encoder (:mod:`hrlctf.rl.shared_encoder`) in
    ``root/<name>``, unless every ``root/<name>/done.json`` says they are finished."""
    from ..rl.shared_encoder import SharedEncoderTraining

    if all((root / n / "done.json").exists() for n in SUB_POLICY_GAMES):
        return
    group = SharedEncoderTraining({n: sub_policy_config(cfg, n) for n in SUB_POLICY_GAMES}, root)
    group.train()
    for n, tr in reversed(list(group.trainers.items())):  # the first's last: the job is finished once it is there
        (root / n / "done.json").write_text(json.dumps({"global_step": tr.global_step, "episodes": tr.episodes,
                                                        "stopped": "budget", "shared_encoder": True,
                                                        "rounds": group.round}, indent=2))


def _run_job(job: dict[str, Any]) -> str:
    """One independent run (a picklable job description), for either backend."""
    cfg: ReproduceConfig = job["cfg"]
    out = Path(job["out"])
    if job["kind"] == "shared":  # the sub-policies with one encoder, in out/<name> (shown: the first's progress)
        _train_shared(cfg, Path(job["sub_root"]))
    elif job["kind"] == "train":
        _train_until(job["train"], out, cfg, job["steady"])
    else:
        adapt_run(job["source"], job["target"], out, cfg.adapt_episodes, seed=job["seed"],
                  finetune=job.get("finetune", False))
    return str(out)


def _map(cfg: ReproduceConfig, jobs: list[dict[str, Any]], log: Callable[[str], None], title: str,
         options: ProgressOptions | None) -> list[str]:
    for j in jobs:  # how far each run goes, for its progress
        j["total"], j["unit"] = (j["train"].total_steps, "steps") if j["kind"] in ("train", "shared") else \
            (cfg.adapt_episodes, "episodes")
    return run_jobs(_run_job, jobs, backend=cfg.backend, workers=cfg.workers, address=cfg.ray_address, log=log,
                    title=title, options=options)


# ---------------------------------------------------------------------------------------------- pipeline
def reproduce(cfg: ReproduceConfig, out: str | Path, log: Callable[[str], None] = print,
              options: ProgressOptions | None = None) -> dict[str, Any]:
    """Run (or resume) the whole experiment into ``out``; returns the report's data (also written). Each stage's
    runs show their progress (:func:`~hrlctf.experiments.jobs.run_jobs`; ``options`` chooses the display)."""
    cfg.validate()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "reproduce.toml").write_text(dump_toml(cfg))
    t0 = time.time()
    marks: dict[str, float] = {}

    def stage(name: str) -> str:
        marks[name] = time.time()
        return f"stage {len(marks)}: {name} (at {(marks[name] - t0) / 60:.1f} min)"

    common = {"cfg": cfg, "root": str(out)}
    library = out / "library.pt"
    if any(m != "ppo" for m in cfg.methods):  # flat PPO alone needs no sub-policies
        log(stage("sub-policies"))
        names = list(SUB_POLICY_GAMES)
        if cfg.shared_encoder:  # one job: the three train in turn on one encoder
            jobs = [{**common, "kind": "shared", "train": sub_policy_config(cfg, names[0]),
                     "out": str(out / "sub" / names[0]), "sub_root": str(out / "sub")}]
        else:
            jobs = [{**common, "kind": "train", "train": sub_policy_config(cfg, n), "out": str(out / "sub" / n),
                     "steady": False} for n in names]
        _map(cfg, jobs, log, "sub-policies", options)
        if not library.exists():
            SubPolicyLibrary.from_runs({n: out / "sub" / n for n in names},
                                       shared_encoder=cfg.shared_encoder).save(library)
    log(stage("source policies"))
    jobs = []
    sources = {source_method(m) for m in cfg.methods}
    for m in sorted(sources, key=("ppo", "confidence", "fixed").index):  # the slowest first, for workers
        for k in range(cfg.source_replicates):
            jobs.append({**common, "kind": "train", "train": source_config(cfg, m, library, k),
                         "out": str(out / "source" / f"{m}-r{k}"), "steady": True})
    _map(cfg, jobs, log, "source policies", options)
    log(stage("adaptation"))
    jobs = []
    for m in cfg.methods:
        for target in cfg.targets:
            for r in range(cfg.replicates):
                src = out / "source" / f"{source_method(m)}-r{r % cfg.source_replicates}"
                jobs.append({**common, "kind": "adapt", "source": str(src), "target": target,
                             "seed": cfg.seed + 7919 * (r + 1), "out": str(out / "adapt" / m / target / f"r{r}"),
                             "finetune": m in _FINETUNED})
    _map(cfg, jobs, log, "adaptation", options)
    log(stage("report"))
    report = build_report(cfg, out)
    end = time.time()
    report["minutes"] = (end - t0) / 60  # of this call: a resumed reproduction counts only what it ran
    names, times = list(marks), [*marks.values(), end]
    report["stage_minutes"] = {k: (times[i + 1] - times[i]) / 60 for i, k in enumerate(names)}
    (out / "report" / "report.json").write_text(json.dumps(report, indent=2, default=_json_default))
    return report


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)


def _tail_mean(y: np.ndarray, tail: float = 0.2) -> float:
    k = max(1, int(np.ceil(tail * y.size)))
    return float(y[-k:].mean())


def run_metrics(cfg: ReproduceConfig, out: Path, method: str, target: str) -> list[AdaptationMetrics]:
    """delta, tau, sigma of each replicate of ``method`` in ``target``."""
    res = []
    for r in range(cfg.replicates):
        src = out / "source" / f"{source_method(method)}-r{r % cfg.source_replicates}" / "progress.csv"
        _, ys = win_curve(src, cfg.curve_window, cfg.curve_every)
        x, y = win_curve(out / "adapt" / method / target / f"r{r}" / "progress.csv", cfg.curve_window,
                         cfg.curve_every)
        res.append(adaptation_metrics(x, y, source=_tail_mean(ys)))
    return res


def build_report(cfg: ReproduceConfig, out: str | Path) -> dict[str, Any]:
    """Table 4.2 from the finished runs in ``out``: ``report/table.md``, ``table.csv`` and the data."""
    out = Path(out)
    rep = out / "report"
    rep.mkdir(exist_ok=True)
    rows = []
    for target in cfg.targets:
        row: dict[str, Any] = {"target": target, "strength": TARGETS[target][0], "speed": TARGETS[target][1]}
        for m in cfg.methods:
            row[m] = summarise(run_metrics(cfg, out, m, target))
        rows.append(row)
    (rep / "table.md").write_text(format_table(rows, cfg.methods))
    figures = _figures(cfg, out, rows)
    with open(rep / "table.csv", "w") as f:
        cols = ["target", "strength", "speed"] + [f"{m}_{k}" for m in cfg.methods
                                                  for k in ("delta", "delta_lo", "delta_hi", "tau", "tau_lo",
                                                            "tau_hi", "tau_defined", "sigma", "sigma_lo", "sigma_hi")]
        f.write(",".join(cols) + "\n")
        for row in rows:
            vals = [row["target"], row["strength"], row["speed"]]
            for c in cols[3:]:
                m, k = c.split("_", 1)
                vals.append(f"{row[m][k]:.6g}")
            f.write(",".join(str(v) for v in vals) + "\n")
    return {"config": asdict(cfg), "rows": rows, "figures": [str(f.relative_to(out)) for f in figures]}


def _figures(cfg: ReproduceConfig, out: Path, rows: list[dict[str, Any]]) -> list[Path]:
    """Figures 4.4-4.7 of this reproduction into ``out/report``."""
    from . import figures as fg

    rep = out / "report"
    made: list[Path | None] = []
    m0, t0 = cfg.methods[0], cfg.targets[0]
    xs, ys = win_curve(out / "source" / f"{source_method(m0)}-r0" / "progress.csv", cfg.curve_window,
                       cfg.curve_every)
    x, y = win_curve(out / "adapt" / m0 / t0 / "r0" / "progress.csv", cfg.curve_window, cfg.curve_every)
    met = run_metrics(cfg, out, m0, t0)[0]
    made.append(fg.plot_metrics(xs, ys, x, y, met, rep / "fig4_4_metrics.png", f"{m0}, target {t0}, replicate 0"))
    made.append(fg.plot_delta_heatmaps(rows, cfg.methods, rep / "fig4_5_delta_heatmaps.png"))
    hcs = [m for m in ("confidence", "fixed") if m in cfg.methods]
    if hcs:
        wanted = [t for t in ("weak-slow", "slow") if t in cfg.targets] or list(cfg.targets[:2])
        curves = {t: {m: [win_curve(out / "adapt" / m / t / f"r{r}" / "progress.csv", cfg.curve_window,
                                    cfg.curve_every) for r in range(cfg.replicates)] for m in hcs} for t in wanted}
        made.append(fg.plot_transient(curves, rep / "fig4_6_transient.png"))
        ppo = ((out / "source" / "ppo-r0" / "progress.csv", out / "adapt" / "ppo" / t0 / "r0" / "progress.csv")
               if "ppo" in cfg.methods else None)
        made.append(fg.plot_usage(out / "source" / f"{hcs[0]}-r0" / "progress.csv",
                                  out / "adapt" / hcs[0] / t0 / "r0" / "progress.csv", rep / "fig4_7_usage.png",
                                  f"{_TITLE[hcs[0]]}: sub-policy usage, target {t0}", ppo=ppo,
                                  hc_runs={_TITLE[m]: (out / "source" / f"{m}-r0" / "progress.csv",
                                                       out / "adapt" / m / t0 / "r0" / "progress.csv")
                                           for m in hcs[1:]}))
    return [f for f in made if f is not None]


_LABEL = {"weaker": "Weak", "stronger": "Strong", "faster": "Fast", "slower": "Slow", "same": "-"}
_TITLE = {"confidence": "Confidence HC", "fixed": "Fixed HC", "ppo": "Baseline PPO",
          "confidence-ft": "Confidence HC + fine-tuned subs"}


#: A tau is bold (best of its target) only when at least this many replicates recovered.
TAU_BOLD_MIN = 3


def _interval(s: dict[str, Any], key: str) -> str:
    lo, hi = s[f"{key}_lo"], s[f"{key}_hi"]
    return "" if not (math.isfinite(lo) and math.isfinite(hi)) else f" [{lo:.2f}, {hi:.2f}]"


def format_table(rows: Sequence[dict[str, Any]], methods: Sequence[str]) -> str:
    """Table 4.2's layout in Markdown: per target, delta / tau / sigma per method. delta and sigma show their 95 %
    intervals over replicates; tau shows how many replicates it rests on (``tau (k/n)``: the mean over the k that
    recovered; N/A when none did). The best mean of a target is bold (lowest delta and tau, highest sigma), a tau
    only among methods where at least :data:`TAU_BOLD_MIN` replicates recovered."""
    head = "| Strength | Speed | " + " | ".join(f"{_TITLE[m]} δ | τ | σ" for m in methods) + " |"
    sep = "|---|---|" + "---|---|---|" * len(methods)
    lines = [head, sep]
    for row in rows:
        cells = [_LABEL[row["strength"]], _LABEL[row["speed"]]]
        best = {
            "delta": min(row[m]["delta"] for m in methods),
            "tau": min((row[m]["tau"] for m in methods if row[m]["tau_defined"] >= TAU_BOLD_MIN), default=None),
            "sigma": max(row[m]["sigma"] for m in methods),
        }
        for m in methods:
            s = row[m]
            d = f"{s['delta']:.3f}"
            t = "N/A" if not s["tau_defined"] else f"{s['tau']:.0f}"
            g = f"{s['sigma']:.3f}"
            if len(methods) > 1:
                d = f"**{d}**" if s["delta"] == best["delta"] else d
                t = f"**{t}**" if s["tau_defined"] >= TAU_BOLD_MIN and s["tau"] == best["tau"] else t
                g = f"**{g}**" if s["sigma"] == best["sigma"] else g
            cells += [d + _interval(s, "delta"), f"{t} ({int(s['tau_defined'])}/{int(s['replicates'])})",
                      g + _interval(s, "sigma")]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("δ: source steady-state win rate minus the win rate right after the change; τ: episodes until the "
                 "win rate stays within 0.02 of σ, the mean over the k of n replicates that recovered (N/A: none "
                 f"rose above the drop; bold only where k ≥ {TAU_BOLD_MIN}); σ: steady-state win rate. Means over "
                 "replicates, [95 % intervals] (Student t); all figures in table.csv / report.json.")
    return "\n".join(lines) + "\n"
