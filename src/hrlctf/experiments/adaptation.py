"""The adaptation protocol (thesis §4.3.4): target environments, win-rate curves, convergence, online adaptation.

**Targets.** The enemy (red) changes: strength {weaker, same, stronger} x speed {slower, same, faster} minus
(same, same), eight targets named as the rows of Table 4.2: ``weak-fast``, ``fast``, ``strong-fast``, ``weak``,
``strong``, ``weak-slow``, ``slow``, ``strong-slow``. Built with the engine's knobs on any source game:
"faster" = red ground units take 2 independent decisions per step (``ground.decisions``: after its first move the
red policy decides again on the new state, so a unit can turn or stop; gym-cap's ``RED_STEP = 2``), or with
``fast_mode="straight"`` move 2 cells in one straight line per action (``ground.speed``), "slower" = they act
every 2nd step, "weaker" = +1 strength
bias to blue, "stronger" = +1 strength bias to red (the thesis's definitions).

**Curves.** A run's ``progress.csv`` gives, per iteration, the episodes that ended and the win rate among
them; :func:`win_curve` turns that into a moving-average win rate over the last ``window`` episodes, sampled
every ``every`` episodes (the published code: 256 and 1024).

**Convergence** is :mod:`hrlctf.experiments.steady` (the slope of the last block means, with a stated false-stop
rate); source runs train until it holds or their budget ends, which ``done.json`` states.

**Adaptation.** :func:`adapt_run` continues a trained run (flat PPO or HC; for an HC only the controller
learns, its sub-policies stay frozen, unless ``finetune``: then they learn too, ``hc.finetune``) in a target game,
starting from the source's network and optimiser.
"""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..game.config import ConfigError, GameConfig
from ..rl.checkpoint import has_checkpoint, open_run
from ..rl.config import TrainConfig
from ..rl.hierarchy import SubPolicyLibrary
from ..rl.trainer import Trainer

__all__ = ["TARGETS", "FAST_MODES", "target_game", "win_curve", "episode_outcomes", "adapt_config", "adapt_run"]

#: Target name -> (strength change, speed change) of the enemy.
TARGETS: dict[str, tuple[str, str]] = {
    "weak-fast": ("weaker", "faster"),
    "fast": ("same", "faster"),
    "strong-fast": ("stronger", "faster"),
    "weak": ("weaker", "same"),
    "strong": ("stronger", "same"),
    "weak-slow": ("weaker", "slower"),
    "slow": ("same", "slower"),
    "strong-slow": ("stronger", "slower"),
}


#: How "faster" is made: ``decisions`` (two independent actions per step, the thesis's) or ``straight`` (two cells
#: in one straight line per action).
FAST_MODES = ("decisions", "straight")


def target_game(source: GameConfig, target: str, enemy: str = "red", fast_mode: str = "decisions") -> GameConfig:
    """The game ``source`` with the enemy changed as ``target`` names (module docstring); ``fast_mode`` (one of
    :data:`FAST_MODES`) says how a "faster" enemy is made."""
    if target not in TARGETS:
        raise ConfigError(f"target = {target!r} is not allowed; expected one of {', '.join(TARGETS)}")
    if enemy not in ("red", "blue"):
        raise ConfigError(f"enemy = {enemy!r} is not allowed; expected 'red' or 'blue'")
    if fast_mode not in FAST_MODES:
        raise ConfigError(f"fast_mode = {fast_mode!r} is not allowed; expected one of {', '.join(FAST_MODES)}")
    strength, speed = TARGETS[target]
    own = "blue" if enemy == "red" else "red"
    foe, mine = getattr(source, enemy), getattr(source, own)
    if speed == "faster" and fast_mode == "decisions":
        foe = replace(foe, ground=replace(foe.ground, decisions=foe.ground.decisions * 2))
    elif speed == "faster":
        foe = replace(foe, ground=replace(foe.ground, speed=foe.ground.speed * 2))
    elif speed == "slower":
        foe = replace(foe, ground=replace(foe.ground, period=foe.ground.period * 2))
    if strength == "stronger":
        foe = replace(foe, strength_bias=foe.strength_bias + 1.0)
    elif strength == "weaker":
        mine = replace(mine, strength_bias=mine.strength_bias + 1.0)
    return source.replace(**{enemy: foe, own: mine})


def win_curve(progress_csv: str | Path, window: int = 256, every: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """``(episodes, win rate)``: the win rate over the last ``window`` episodes, every ``every`` episodes.

    Episodes are counted from the run's start; an iteration's wins are spread evenly over its episodes.
    """
    if window < 1 or every < 1:
        raise ValueError("window and every must be >= 1")
    with open(progress_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{progress_csv} has no rows")
    ep = np.array([int(r["episodes"]) for r in rows], np.int64)
    wr = np.array([float(r["win_rate"]) for r in rows])
    counts = np.diff(np.concatenate([[0], ep]))  # the column is cumulative from the run's start
    wins = np.where(counts > 0, np.nan_to_num(wr) * counts, 0.0)
    # per-episode outcomes (fractional within an iteration), then a running window
    outcome = np.repeat(np.divide(wins, counts, out=np.zeros_like(wins), where=counts > 0), counts)
    if outcome.size < window:
        raise ValueError(f"{progress_csv} logs {outcome.size} episodes; the curve needs at least window = {window}")
    csum = np.concatenate([[0.0], np.cumsum(outcome)])
    points = np.arange(window, outcome.size + 1, every)
    return points.astype(np.float64), (csum[points] - csum[points - window]) / window


def episode_outcomes(progress_csv: str | Path) -> np.ndarray:
    """Per-episode win outcomes of a run (an iteration's wins spread evenly over its episodes)."""
    return win_curve(progress_csv, 1, 1)[1]


def adapt_config(source_cfg: TrainConfig, target: str) -> TrainConfig:
    """The source run's :class:`~hrlctf.rl.config.TrainConfig` with its game changed to ``target``."""
    return replace(source_cfg, game=target_game(source_cfg.game, target))


def adapt_run(source: str | Path, target: str, out: str | Path, episodes: int, seed: int = 0,
              progress: bool = False, finetune: bool = False) -> Path:
    """Continue the run ``source`` (a run folder, its checkpoint or an exported policy file) online in ``target``
    for at least ``episodes`` episodes.

    The new run folder ``out`` starts from the source's network and optimiser state (the env, counters and
    RNG streams are new, seeded by ``seed``); its ``progress.csv`` is the adaptation curve. An HC's
    sub-policies come from the library embedded in the source checkpoint (copied to ``out/library.pt``), so
    the run does not depend on where the source's library file was. ``finetune`` (an HC source only) sets
    ``hc.finetune``: the sub-policies learn during the adaptation too, with a fresh Adam optimiser; ``library.pt``
    then holds the sub-policies as they started, the checkpoint the fine-tuned ones. Finished runs are
    skipped (``out/done.json`` exists), so an interrupted sweep resumes; a run interrupted mid-way resumes
    from its own checkpoint.
    """
    out = Path(out)
    if (out / "done.json").exists():
        return out
    if has_checkpoint(out):
        tr = Trainer.resume(out)
    else:
        run = open_run(source, what="the source run")
        cfg = replace(adapt_config(run.config, target), seed=seed, total_steps=10**13)
        if finetune:
            if not cfg.hc.enabled:
                raise ConfigError(f"finetune = true needs a hierarchical controller's source run; {str(source)!r} "
                                  "trained flat PPO")
            cfg = replace(cfg, hc=replace(cfg.hc, finetune=True))
        lib = SubPolicyLibrary.from_run(run, required=False)  # an HC's sub-policies, from the source checkpoint
        if lib is not None:
            out.mkdir(parents=True, exist_ok=True)
            cfg = replace(cfg, hc=replace(cfg.hc, library=str(lib.save(out / "library.pt"))))
        tr = Trainer(cfg, out)
        run.load_model(tr.net)
        if "optimizer" in run.data:  # an exported policy file has none: Adam starts afresh
            tr.opt.load_state_dict(run.data["optimizer"])
    while tr.episodes < episodes:  # one iteration at a time: stop as soon as the episodes are there
        tr.train(progress=progress, max_iterations=1)
    tr.save()
    (out / "done.json").write_text(json.dumps({"source": str(source), "target": target, "episodes": tr.episodes,
                                               "global_step": tr.global_step}, indent=2))
    return out
