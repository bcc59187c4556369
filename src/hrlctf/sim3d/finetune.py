"""Fine-tune a policy trained in the 2D game on the simulated robots, with the package's own PPO trainer.

:func:`finetune` takes a 2D run folder (``hrlctf train``: ``checkpoint.pt`` with its config), builds a
:class:`~hrlctf.rl.trainer.Trainer` with the same :class:`~hrlctf.rl.config.TrainConfig` on a
:class:`~hrlctf.sim3d.vector_env.Sim3DVectorEnv` (``num_envs`` 3D games of the run's game), loads the run's
network and optimiser state and continues PPO for ``steps`` decisions. The result is a normal run folder
(``config.toml``, ``progress.csv``, ``checkpoint.pt``, ...) that ``hrlctf play`` / ``hrlctf sim3d-eval`` take
like any other, plus ``sim.toml`` (the 3D world it trained in), ``finetune.json`` (where it came from) and,
when finished, ``done.json``.

Calling :func:`finetune` again on the same ``out`` resumes an interrupted run from its checkpoint (the env is
rebuilt from ``config.toml`` and ``sim.toml`` and its games are replayed to where they were, see
:mod:`hrlctf.sim3d.vector_env`) and returns a finished one (``done.json``) at once. Hierarchical (HC) runs are
fine-tuned too: the controller trains, the sub-policies of the library embedded in the source checkpoint stay
frozen (copied to ``out/library.pt``), unless the source trained them as well (``hc.finetune``).
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from ..game.config import ConfigError, dump_toml, load_toml, to_dict
from ..rl.checkpoint import CheckpointError, Run, has_checkpoint, open_run
from ..rl.config import TrainConfig
from ..rl.hierarchy import SubPolicyLibrary
from ..rl.trainer import Trainer
from .config import SimConfig, sim_config
from .vector_env import Sim3DVectorEnv

__all__ = ["finetune", "finetune_trainer", "finetune_config", "SIM_FILE"]

#: The file of a fine-tuning run folder that holds its :class:`SimConfig` (TOML).
SIM_FILE = "sim.toml"


def _positive_int(name: str, value: object, low: int = 1, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low or (high is not None and value > high):
        allowed = f"an integer >= {low}" if high is None else f"an integer in {low}..{high}"
        raise ValueError(f"{name} = {value!r} is not allowed; expected {allowed}")
    return value


def finetune_config(source: TrainConfig, steps: int, num_envs: int = 4, seed: int = 0,
                    opponents: str | Sequence[str] | None = None, rollout_steps: int | None = None,
                    checkpoint_every: int = 1) -> TrainConfig:
    """The fine-tuning run's config: ``source`` with ``total_steps = steps``, ``ppo.num_envs``, ``seed``,
    ``checkpoint_every`` and, when given, ``opponents`` (names or a comma-separated string) and
    ``ppo.rollout_steps`` replaced; everything else (game, network, PPO, shaping, HC) as the source trained,
    except self-play: the 3D games are played against the heuristic ``opponents`` only (``self_play.weight = 0``)."""
    _positive_int("steps", steps, 1, 10**13)
    _positive_int("num_envs", num_envs, 1, 1 << 16)
    _positive_int("checkpoint_every", checkpoint_every)
    ppo = replace(source.ppo, num_envs=num_envs)
    if rollout_steps is not None:
        ppo = replace(ppo, rollout_steps=_positive_int("rollout_steps", rollout_steps, 1, 100_000))
    cfg = replace(source, total_steps=steps, seed=seed, ppo=ppo, checkpoint_every=checkpoint_every,
                  self_play=replace(source.self_play, weight=0.0))
    if opponents is not None:
        names = [s.strip() for s in opponents.split(",")] if isinstance(opponents, str) else list(opponents)
        cfg = replace(cfg, opponents=tuple(n for n in names if n))
    return cfg


def _env(cfg: TrainConfig, sim: SimConfig) -> Sim3DVectorEnv:
    return Sim3DVectorEnv(cfg.game, num_envs=cfg.ppo.num_envs, team=cfg.team, opponent=list(cfg.opponents),
                          seed=cfg.seed, sim=sim)


def _check_observations(env: Sim3DVectorEnv, cfg: TrainConfig, run: Run, where: str) -> None:
    """``ConfigError`` unless the run's network takes the 3D env's (frame-stacked) observations."""
    a, c, h, w = env.single_observation_space.shape
    net = run.data["net"]
    want = {"obs_shape": [c * cfg.frame_stack, h, w], "n_agents": a}
    got = {"obs_shape": [int(x) for x in net.get("obs_shape", [])], "n_agents": net.get("n_agents")}
    if got != want:
        raise ConfigError(f"the network of {where} takes observations {tuple(got['obs_shape'])} of "
                          f"{got['n_agents']} agents, but the 3D env of its game gives {tuple(want['obs_shape'])} "
                          f"(frame stack {cfg.frame_stack}) of {a} agents: it cannot be fine-tuned in this game")


def finetune_trainer(run: str | Path, out: str | Path, steps: int, num_envs: int = 4,
                     sim_overrides: Sequence[str] = (), seed: int = 0, opponents: str | Sequence[str] | None = None,
                     *, rollout_steps: int | None = None, checkpoint_every: int = 1,
                     sim: SimConfig | None = None) -> Trainer:
    """The :class:`Trainer` of the fine-tuning run in ``out``, ready to :meth:`~Trainer.train` (arguments as
    :func:`finetune`).

    When ``out`` holds a checkpoint the run is resumed from it with its saved settings (a warning names any
    argument that differs; it is ignored). Otherwise a new run starts from the 2D run ``run``: its network
    and optimiser state are loaded into a trainer of :func:`finetune_config` on a fresh
    :class:`Sim3DVectorEnv`, and ``out`` gets ``config.toml``, ``sim.toml``, ``finetune.json`` and an empty
    ``progress.csv``. Errors: ``ValueError`` for bad ``steps`` / ``num_envs`` / ``rollout_steps``,
    :class:`CheckpointError` for a missing or broken checkpoint, :class:`ConfigError` for bad sim settings,
    opponents, or a network whose observations do not fit the 3D env.
    """
    out = Path(out)
    new_sim = sim_config(list(sim_overrides), sim)
    if has_checkpoint(out):
        cfg = open_run(out).config
        if not (out / SIM_FILE).exists():
            raise CheckpointError(f"{out} has a checkpoint but no {SIM_FILE}: it is not a 3D fine-tuning run")
        saved_sim = load_toml(out / SIM_FILE, base=SimConfig())
        asked = {"steps": (steps, cfg.total_steps), "num_envs": (num_envs, cfg.ppo.num_envs),
                 "seed": (seed, cfg.seed), "sim": (new_sim, saved_sim)}
        differ = [k for k, (a, b) in asked.items() if a != b]
        if differ:
            warnings.warn(f"{out} resumes with its saved settings; ignoring the differing {', '.join(differ)}",
                          UserWarning, stacklevel=2)
        return Trainer.resume(out, env=_env(cfg, saved_sim))
    source = open_run(run, what="the 2D run")
    src, ck = source.file, source.data
    cfg = finetune_config(source.config, steps, num_envs, seed, opponents, rollout_steps, checkpoint_every)
    lib = SubPolicyLibrary.from_run(source)  # an HC's sub-policies, from the source checkpoint itself
    env = _env(cfg, new_sim)
    _check_observations(env, cfg, source, f"run {str(run)!r}")
    out.mkdir(parents=True, exist_ok=True)
    if lib is not None:
        cfg = replace(cfg, hc=replace(cfg.hc, library=str(lib.save(out / "library.pt"))))
    (out / SIM_FILE).write_text(dump_toml(new_sim))
    meta = {"source": str(run), "source_checkpoint": str(src), "source_global_step": int(ck.get("global_step", 0)),
            "source_iteration": int(ck.get("iteration", 0)), "sim_overrides": list(sim_overrides),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S")}
    (out / "finetune.json").write_text(json.dumps(meta, indent=2))
    tr = Trainer(cfg, out, env=env)
    source.load_model(tr.net)
    if "optimizer" in ck:  # Adam's moments carry over; the learning rate is the config's (schedule from 0)
        tr.opt.load_state_dict(ck["optimizer"])
        for g in tr.opt.param_groups:
            g["lr"] = cfg.ppo.lr
    return tr


def finetune(run: str | Path, out: str | Path, steps: int, num_envs: int = 4, sim_overrides: Sequence[str] = (),
             seed: int = 0, opponents: str | Sequence[str] | None = None, progress: bool = False, *,
             rollout_steps: int | None = None, checkpoint_every: int = 1, sim: SimConfig | None = None) -> Path:
    """Continue PPO training of the 2D run ``run`` in the 3D simulation for ``steps`` decisions; returns ``out``.

    ``run``: a 2D run folder or its ``checkpoint.pt``; ``out``: the new run folder; ``steps``: game decisions
    summed over the games (the run's ``total_steps``; whole iterations of ``num_envs x rollout_steps`` are
    played, at least one); ``num_envs``: 3D games stepped per batched step; ``sim_overrides`` (``key=value``)
    on ``sim`` (default :class:`SimConfig`): the 3D world; ``seed``: the run's seed (env, sampling, minibatch
    order); ``opponents``: heuristic names (list or comma-separated) instead of the run's own;
    ``rollout_steps``: instead of the run's ``ppo.rollout_steps``; ``checkpoint_every``: iterations between
    checkpoints (default 1: a 3D iteration is slow); ``progress``: show a progress bar.

    An ``out`` with ``done.json`` is returned at once; one with a checkpoint is resumed (see
    :func:`finetune_trainer`). The run keeps the source's config otherwise (game, network, PPO settings); its
    step counter starts at 0 and the learning-rate schedule restarts. Errors: see :func:`finetune_trainer`.
    """
    out = Path(out)
    if (out / "done.json").exists():
        return out
    tr = finetune_trainer(run, out, steps, num_envs, sim_overrides, seed, opponents, rollout_steps=rollout_steps,
                          checkpoint_every=checkpoint_every, sim=sim)
    tr.train(progress=progress)
    meta_path = out / "finetune.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    done = {"source": meta.get("source", str(run)), "global_step": tr.global_step, "episodes": tr.episodes,
            "iterations": tr.iteration, "sim": to_dict(load_toml(out / SIM_FILE, base=SimConfig())),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}
    (out / "done.json").write_text(json.dumps(done, indent=2))
    return out
