"""The PPO trainer: rollouts over the batched env, GAE, clipped-surrogate updates, logging, checkpoints.

Reads top to bottom like CleanRL's ``ppo.py``: build the env stack and the network, then per iteration
collect ``rollout_steps`` batched steps, compute advantages, update for ``epochs`` passes, log, and
checkpoint. Every agent of the controlled team is one sample stream with shared parameters
(decentralised execution from its own view). An agent's stream ends when its game ends; a game truncated by
the step limit bootstraps with the value of the final observation. What a dead agent's stream does is
``ppo.after_death`` (:mod:`hrlctf.rl.after_death`). Dead agents' samples are masked out of the loss.

The optional features are components that own their config, buffers, loss term, log columns and checkpoint
entries; the trainer calls their hooks: :class:`~hrlctf.rl.rollout_stats.RolloutStats` (what is logged about the
play), :class:`~hrlctf.rl.kickstart.Kickstart` (``cfg.teacher``: a scripted teacher's advice and the distillation
term), :class:`~hrlctf.rl.subpolicy_tuning.SubPolicyTuner` (``hc.finetune``: the sub-policies' own PPO update) and
:class:`~hrlctf.rl.selfplay.SelfPlay` (``cfg.self_play``: the snapshot pool). Reward shaping
(:mod:`hrlctf.rl.shaping`) and the sub-reward mix (:mod:`hrlctf.rl.subrewards`) are steps of :meth:`Trainer._reward`.

Run folder layout: ``config.toml`` (resolved config), ``meta.json`` (package and torch versions), ``run_id.txt``
(the run's id, also in its checkpoints; :mod:`hrlctf.rl.run_folder`), ``progress.csv``, ``tb/`` (TensorBoard),
``checkpoint.pt`` (atomic; everything needed to resume exactly), ``checkpoints/step-<N>.pt`` (the newest
``keep_checkpoints`` periodic checkpoints, to evaluate the run at several points). ``total_steps`` is rounded up
to whole iterations (:attr:`Trainer.planned_steps`).

The rollout buffer stores each frame once (:class:`~hrlctf.rl.rollout.FrameRollout`) and rebuilds the stacks, bit
for bit what the policy saw; on the CPU both the policy's step input and the minibatches come from it as float32
in reused buffers. Rollouts start fresh every iteration, so the buffer is not part of the checkpoint.
"""

from __future__ import annotations

import json
import math
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .. import __version__
from ..envs.opponents import opponent_name
from ..envs.vector import CTFVectorEnv, state_from_tensors, state_to_tensors, team_index
from ..envs.wrappers import FrameStack
from ..game.config import ConfigError, to_dict
from .after_death import dead_take_team_values, stream_ends
from .checkpoint import CHECKPOINT_FILE, CheckpointError, keep_history, open_run, remove_leftovers, save_checkpoint
from .checkpoint_state import check_trainer_state, restoring
from .config import KEEP_CHECKPOINTS, TrainConfig
from .device import keep_freed_memory, resolve_device, use_bf16
from .hierarchy import HierarchicalActor, SubPolicyLibrary
from .kickstart import Kickstart
from .networks import ActorCritic, build_network
from .ppo import (
    PPOLoss,
    action_log_probs,
    explained_variance,
    gae,
    mean_stats,
    ppo_epochs,
    ppo_loss,
    schedule_lr,
    segmented_gae,
)
from .progress_log import ProgressBar, ProgressLog
from .rollout import RolloutBuffers
from .rollout_stats import EST_FIELDS, HC_FIELDS, RolloutStats
from .run_folder import RUN_ID_FILE, init_run_folder, new_run_id, resume_config
from .selfplay import SELF_NAME, SelfPlay
from .shaping import FlagDistances, ShapingConfig, dead_take_team_mean, potential
from .subpolicy_tuning import FT_FIELDS, SubPolicyTuner
from .subrewards import StepInfo, resolve_sub_reward
from .teacher import Teacher

__all__ = ["Trainer", "KEEP_CHECKPOINTS", "resolve_device", "use_bf16", "CSV_FIELDS", "HC_FIELDS", "FT_FIELDS",
           "EST_FIELDS"]

CSV_FIELDS = (
    "iteration", "global_step", "episodes", "win_rate", "draw_rate", "loss_rate", "episode_length",
    "episode_return", "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction",
    "explained_variance", "lr", "steps_per_s", "agent_samples_per_s", "time_env_s", "time_policy_s",
    "time_update_s",
)


class Trainer:
    """PPO on a :class:`TrainConfig`. ``out`` is the run folder (None: no files written).

    ``Trainer(cfg, out)`` starts a run; ``Trainer.resume(out)`` continues one from its checkpoint,
    bit for bit as if it had never stopped (same machine, same thread count).

    ``env``: a pre-built batched env to train on instead of the :class:`CTFVectorEnv` the trainer builds from
    ``cfg`` (e.g. :class:`hrlctf.sim3d.vector_env.Sim3DVectorEnv`). It must have ``CTFVectorEnv``'s interface as
    the trainer uses it (``reset`` / ``step`` with same-step autoreset and its ``info`` keys, ``state``,
    ``agents``, ``enemy_units``, ``layout``, ``get_state`` / ``set_state``), ``cfg.ppo.num_envs`` games and
    ``cfg.team``; the trainer wraps it in ``FrameStack`` and resets it with ``cfg.seed`` as usual. Self-play
    (``cfg.self_play``) needs the trainer's own env (it builds the opponent pool) and refuses ``env=``.

    The rollout's buffers are :attr:`rollout` (:class:`~hrlctf.rl.rollout.RolloutBuffers`; also as ``buf_obs``,
    ``buf_act``, ...). The components, each None when its feature is off: :attr:`self_play`
    (:class:`~hrlctf.rl.selfplay.SelfPlay`: the frozen snapshots of :attr:`net` that play some of the episodes,
    logged as opponent ``self``), :attr:`kickstart` (:class:`~hrlctf.rl.kickstart.Kickstart`, ``cfg.teacher``) and
    :attr:`tuner` (:class:`~hrlctf.rl.subpolicy_tuning.SubPolicyTuner`, ``hc.finetune``: the sub-policies of the
    library learn too, with their own Adam optimiser :attr:`sub_opt`; the checkpoint embeds the fine-tuned library
    and that optimiser's state). :attr:`stats` (:class:`~hrlctf.rl.rollout_stats.RolloutStats`) is always there.
    """

    def __init__(self, cfg: TrainConfig, out: str | Path | None = None, *, env: Any | None = None,
                 _resuming: bool = False, _library: SubPolicyLibrary | None = None):
        self.cfg = cfg
        self.out = Path(out) if out is not None else None
        torch.manual_seed(cfg.seed)
        self.device = resolve_device(cfg.device)
        if self.device.type == "cpu":
            keep_freed_memory()
        self.bf16 = use_bf16(cfg.precision, self.device)
        p = cfg.ppo
        #: Whether the sub-policies are fine-tuned (``hc.finetune``; implies an HC run).
        self.finetune = cfg.hc.enabled and cfg.hc.finetune
        self.team_after_death = cfg.ppo.after_death == "team"
        self.self_play = self._build_self_play(env)
        self.base = self._build_env(env)
        self.env = FrameStack(self.base, cfg.frame_stack)
        shape = self.env.single_observation_space.shape  # (A, C, H, W)
        self.n_agents = int(shape[0])
        self.obs_shape = tuple(int(x) for x in shape[1:])
        self.hier: HierarchicalActor | None = None
        if cfg.hc.enabled:
            library = _library if _library is not None else SubPolicyLibrary.load(cfg.hc.library)
            library.check_compatible(self.obs_shape, cfg.frame_stack)
            self.hier = HierarchicalActor(library.to(self.device), cfg.hc.rule(), p.num_envs, self.n_agents)
        self.n_outputs = len(self.hier.library) if self.hier is not None else 5
        self.net: ActorCritic = build_network(cfg.net, self.obs_shape, self.n_outputs).to(self.device)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=p.lr, eps=1e-5)
        self.tuner: SubPolicyTuner | None = None
        if self.finetune:
            assert self.hier is not None
            self.tuner = SubPolicyTuner(self.hier.library, float(cfg.hc.finetune_lr or p.lr), p.num_envs,
                                        self.n_agents, p.rollout_steps, self.team_after_death, self.device)
        self.forward = torch.compile(self.net) if cfg.compile else self.net
        if self.self_play is not None:  # the initial network is the first snapshot
            self.self_play.start(self.net, self.hier.library if self.hier is not None else None)
        self.gen = torch.Generator().manual_seed(cfg.seed + 1)
        self.np_rng = np.random.default_rng(cfg.seed + 2)
        self.iteration = 0
        self.global_step = 0
        self.episodes = 0
        #: The run's id (:mod:`hrlctf.rl.run_folder`), stored in its checkpoints and its folder's ``run_id.txt``.
        self.run_id = new_run_id()
        self.rollout = RolloutBuffers.allocate(p.rollout_steps, p.num_envs * self.n_agents, cfg.frame_stack,
                                               self.obs_shape)
        self._build_components()
        #: The run's ``progress.csv`` and TensorBoard log.
        self.progress = ProgressLog(self.out, self.fields, cfg.tensorboard)
        self._flag_dist = FlagDistances()
        self._sub_reward = resolve_sub_reward(cfg.sub_reward)
        if not _resuming:
            self.obs, _ = self.env.reset(seed=cfg.seed)
            if self.out is not None:
                self._init_run_folder()
        else:  # the checkpoint's observation replaces it
            self.obs = np.zeros((p.num_envs, *shape), self.env.single_observation_space.dtype)

    def _build_self_play(self, env: Any | None) -> SelfPlay | None:
        cfg = self.cfg
        if self.finetune and cfg.self_play.enabled:
            raise ConfigError(f"hc.finetune = true with self_play.weight = {cfg.self_play.weight} is not supported: "
                              "the snapshots would play with the learner's changing sub-policies; set one of them off")
        if not cfg.self_play.enabled:
            return None
        if env is not None:
            raise ConfigError(f"self_play.weight = {cfg.self_play.weight} needs the trainer's own CTFVectorEnv "
                              "(it builds the opponent pool), but an env= was given; set self_play.weight = 0")
        return SelfPlay(cfg, 1 - team_index(cfg.team))

    def _build_env(self, env: Any | None) -> Any:
        cfg, p = self.cfg, self.cfg.ppo
        if env is None:
            opponent = self.self_play.env_opponent if self.self_play is not None else list(cfg.opponents)
            return CTFVectorEnv(cfg.game, num_envs=p.num_envs, team=cfg.team, opponent=opponent, seed=cfg.seed)
        if env.num_envs != p.num_envs or env.team != team_index(cfg.team):
            raise ValueError(f"env= plays {env.num_envs} games as team {env.team}; this config trains "
                             f"ppo.num_envs = {p.num_envs} games as {cfg.team}")
        return env

    def _build_components(self) -> None:
        """The rollout statistics and the kickstarting component, and the log columns of all components."""
        cfg, p = self.cfg, self.cfg.ppo
        #: Opponent names with a ``win_<name>`` column in the log (win rate against each in the rollout).
        self.opponent_names: tuple[str, ...] = tuple(dict.fromkeys(opponent_name(o) for o in cfg.opponents))
        if self.self_play is not None:
            self.opponent_names += (SELF_NAME,)
        #: The scripted teacher's component of a kickstarted run (``cfg.teacher``), else None.
        self.kickstart: Kickstart | None = None
        if cfg.teacher.enabled:
            self.kickstart = Kickstart(cfg.teacher, cfg.game, self.base.team, p.num_envs, self.n_agents,
                                       p.rollout_steps, cfg.seed, self.device)
        self.stats = RolloutStats(self.base.team, p.num_envs, self.opponent_names,
                                  self.hier.library.names if self.hier is not None else None)
        self.fields: tuple[str, ...] = CSV_FIELDS + self.stats.fields
        for c in (self.tuner, self.kickstart):
            if c is not None:
                self.fields += c.fields

    @property
    def teacher(self) -> Teacher | None:
        """The scripted teacher of a kickstarted run, else None."""
        return self.kickstart.teacher if self.kickstart is not None else None

    @property
    def sub_opt(self) -> torch.optim.Adam | None:
        """The sub-policies' optimiser of an ``hc.finetune`` run, else None."""
        return self.tuner.opt if self.tuner is not None else None

    @property
    def buf_sub_val(self) -> torch.Tensor:
        """The acting sub-policies' values per step (``hc.finetune``)."""
        assert self.tuner is not None
        return self.tuner.val

    @property
    def buf_sub_boot(self) -> torch.Tensor:
        """The sub-policies' own truncation bootstrap per step (``hc.finetune``)."""
        assert self.tuner is not None
        return self.tuner.boot

    # ------------------------------------------------------------------ run folder
    def _init_run_folder(self) -> None:
        assert self.out is not None
        meta = {"hrlctf": __version__, "torch": torch.__version__, "python": platform.python_version(),
                "device": str(self.device), "bf16": self.bf16, "started": time.strftime("%Y-%m-%dT%H:%M:%S")}
        init_run_folder(self.out, self.cfg, meta, self.run_id)
        self.progress.start()

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def _policy(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            logits, value = self.forward(obs.to(self.device, non_blocking=True))
        return logits.float().cpu(), value.float().cpu()

    @torch.no_grad()
    def _sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        logits, value = self._policy(obs)
        logp_all = torch.log_softmax(logits, dim=-1)
        a = torch.multinomial(logp_all.exp(), 1, generator=self.gen).squeeze(1)
        return a, logp_all.gather(1, a[:, None]).squeeze(1), value

    def collect(self) -> dict[str, float]:
        """One rollout of ``rollout_steps`` batched steps into the buffers; returns episode statistics."""
        p = self.cfg.ppo
        n, a_n = p.num_envs, self.n_agents
        buf = self.rollout
        self.stats.begin()
        reset = None  # the streams whose game the previous step reset (their stack restarts)
        step_in = torch.empty(n * a_n * math.prod(self.obs_shape)) if self.device.type == "cpu" else None
        for t in range(p.rollout_steps):
            alive = self._alive_now()
            phi0 = self._potential(self.base.state, self.cfg.shaping) if self.cfg.shaping.enabled else None
            obs_t = torch.from_numpy(self.obs).reshape(n * a_n, *self.obs_shape)
            buf.obs.store(t, obs_t, reset)
            if step_in is not None:  # the stacks as float32 from the stored frames, in one reused buffer
                obs_t = buf.obs.gather_float(torch.arange(t * n * a_n, (t + 1) * n * a_n), step_in)
            t0 = time.perf_counter()
            act, logp, val, env_act = self._act(t, obs_t, alive)
            if self.kickstart is not None:  # its advice in the state the policy acts in
                self.kickstart.advise(t, self.base.state)
            t1 = time.perf_counter()
            self.obs, rew, term, trunc, info = self.env.step(env_act.view(n, a_n).numpy())
            self.stats.add_time(t1 - t0, time.perf_counter() - t1)
            buf.rew[t] = torch.from_numpy(self._reward(rew, term, trunc, info, alive, act, phi0).reshape(-1))
            buf.act[t] = act
            buf.logp[t] = logp
            buf.val[t] = val
            ends = stream_ends(term | trunc, info["died"][:, self.base.agents], self.team_after_death)
            buf.done[t] = torch.from_numpy(ends.reshape(-1).astype(np.float32))
            buf.mask[t] = torch.from_numpy(alive)
            if self.tuner is not None:
                self.tuner.end_step(t)
            self.stats.end_step(info)
            reset = self._new_episodes(info["final_idx"], term | trunc)
        self.global_step += n * p.rollout_steps
        out = self.stats.result()
        self.episodes += out["episodes_in_rollout"]
        return out

    def _act(self, t: int, obs: torch.Tensor, alive: np.ndarray) -> tuple[torch.Tensor, ...]:
        """Step ``t``'s ``(action, log-prob, value, env action)`` per stream: flat PPO samples its action; an HC
        picks options where its rule says so and the chosen sub-policies act."""
        hier = self.hier
        if hier is None:
            act, logp, val = self._sample(obs)
            env_act = act
        else:
            logits, val = self._policy(obs)
            act, logp, start = hier.decide(logits, self.gen)
            if self.tuner is not None:  # the same draws as act(), plus what the sub-policies' update needs
                env_act = self.tuner.act(t, obs, act, self.gen, alive)
            else:
                env_act = hier.library.act(obs, act, self.gen, self.cfg.hc.deterministic_subpolicies)
            self.rollout.start[t] = start
            self.stats.record_decisions(act, start, alive, hier.last_uncertainty)
        if self.team_after_death:
            val = dead_take_team_values(val, alive, self.n_agents)
        return act, logp, val, env_act

    def _reward(self, rew: np.ndarray, term: np.ndarray, trunc: np.ndarray, info: dict[str, Any],
                alive: np.ndarray, act: torch.Tensor, phi0: np.ndarray | None) -> np.ndarray:
        """The ``(games, agents)`` reward trained on: the env's (mixed with ``cfg.sub_reward``), plus the truncation
        bootstrap, plus the shaping terms (``phi0``: the potential before the step, None without shaping). Also
        feeds a flat run's sub-reward estimates."""
        base = self.base
        rew = rew.astype(np.float32)
        enemies = base.enemy_units
        step = StepInfo(base.team, base.agents, enemies, base.layout.is_air[enemies], rew, term, trunc, info)
        if self.hier is None:
            self.stats.record_sub_rewards(step)
        if self._sub_reward is not None:
            w = self.cfg.sub_reward_weight
            rew = (w * np.asarray(self._sub_reward(step), np.float32) + (1.0 - w) * rew).astype(np.float32)
        idx = info["final_idx"]
        if idx[trunc[idx]].size:
            self._bootstrap_truncated(rew, trunc, info, alive, act)
        if phi0 is not None:  # r + gamma * Phi(s') - Phi(s); Phi = 0 at a termination
            rew += self.cfg.ppo.gamma * self._potential_after(trunc, info) - phi0
        return rew

    def _bootstrap_truncated(self, rew: np.ndarray, trunc: np.ndarray, info: dict[str, Any], alive: np.ndarray,
                             act: torch.Tensor) -> None:
        """Add ``gamma * V(final observation)`` to the reward of the agents of the games the step limit truncated
        (with ``after_death = "team"`` every agent's, the living ones' mean for the dead)."""
        gamma, a_n = self.cfg.ppo.gamma, self.n_agents
        idx = info["final_idx"]
        trunc_idx = idx[trunc[idx]]
        final = torch.from_numpy(info["final_obs"][trunc[idx]]).reshape(-1, *self.obs_shape)
        _, v_final = self._policy(final)
        survivors = alive.reshape(-1, a_n)[trunc_idx] & ~info["died"][:, self.base.agents][trunc_idx]
        v_fin = v_final.view(-1, a_n).numpy()
        if self.team_after_death:  # the dead share the team's future: the survivors' mean value
            v_fin = dead_take_team_mean(v_fin, survivors)
            survivors = np.ones_like(survivors)
        rew[trunc_idx] += gamma * v_fin * survivors
        if self.tuner is not None:  # the acting sub-policy's own value of the final observation (with after_death
            # "team" survivors is all True by now, so a dead agent's sub-policy value stays its own, as it always was)
            options = act.view(-1, a_n)[torch.from_numpy(trunc_idx)].reshape(-1)
            self.tuner.bootstrap(final, options, trunc_idx, v_fin, survivors, gamma)

    def _potential_after(self, trunc: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """The potential after the step: 0 for a game that terminated, the final state's for one truncated."""
        shaping = self.cfg.shaping
        phi1 = self._potential(self.base.state, shaping)
        idx = info["final_idx"]
        if idx.size:
            phi1[idx] = 0.0
            if idx[trunc[idx]].size:
                phi1[idx[trunc[idx]]] = self._potential(info["final_state"].take(np.flatnonzero(trunc[idx])),
                                                        shaping)
        return phi1

    def _new_episodes(self, idx: np.ndarray, game_over: np.ndarray) -> np.ndarray | None:
        """After a step that ended the games ``idx``: the HC's new episodes start (option 0, a decision on their
        first step); returns the mask of the streams whose frame stack restarts (None if none)."""
        if not idx.size:
            return None
        if self.hier is not None:
            self.hier.reset(game_over)
        reset = np.zeros((self.cfg.ppo.num_envs, self.n_agents), bool)
        reset[idx] = True  # FrameStack restarts these games' stacks from their new first frame
        return reset.reshape(-1)

    def _alive_now(self) -> np.ndarray:
        return self.base.state.alive[:, self.base.agents].reshape(-1)

    def _potential(self, state: Any, shaping: ShapingConfig) -> np.ndarray:
        team_dead = shaping.dead_take_team(self.team_after_death)
        return potential(state, self.base.team, self._flag_dist.fields(state), shaping, team_dead)

    # ------------------------------------------------------------------ learning
    def update(self) -> dict[str, float]:
        """Advantages and ``epochs`` passes of minibatch PPO updates over the last rollout (then the components'
        updates: the teacher's statistics, the sub-policies' own PPO update)."""
        p, buf = self.cfg.ppo, self.rollout
        with torch.no_grad():
            obs_last = torch.from_numpy(self.obs).reshape(-1, *self.obs_shape)
            _, last_v = self._policy(obs_last)
            if self.team_after_death:
                last_v = dead_take_team_values(last_v, self._alive_now(), self.n_agents)
        if self.hier is None:
            adv, ret = gae(buf.rew, buf.val, buf.done, last_v, p.gamma, p.gae_lambda)
        else:  # one HC sample per decision, rewarded by what its segment gathered
            adv, ret = segmented_gae(buf.rew, buf.val, buf.done, buf.start, last_v, p.gamma, p.gae_lambda)
        b_ret, b_val = ret.reshape(-1), buf.val.reshape(-1)
        m = (buf.mask & buf.start).reshape(-1)
        valid = torch.nonzero(m).squeeze(1).numpy()
        schedule_lr(self.opt, p.lr, p.lr_schedule, self.global_step, self.cfg.total_steps)
        t0 = time.perf_counter()
        if self.kickstart is not None:
            self.kickstart.begin_update(self.global_step)
        times: dict[str, float] = {}  # the update's split: loss forward, backward, clipping and optimiser
        stats = ppo_epochs(valid, self._loss_fn(adv.reshape(-1), b_ret), self.opt, self._clip_grads, p, self.np_rng,
                           times)
        out = mean_stats(stats) | {f"time_update_{k}_s": v for k, v in times.items()}
        out["explained_variance"] = explained_variance(b_val[m], b_ret[m]) if m.any() else float("nan")
        out["lr"] = self.opt.param_groups[0]["lr"]
        if self.kickstart is not None:
            out.update(self.kickstart.update_stats())
        if self.tuner is not None:  # after the HC's own update: the sub-policies' PPO update on every step they acted
            assert self.hier is not None
            out.update(self.tuner.update(buf, obs_last, self.hier.options, self._alive_now(), p, self.np_rng,
                                         (self.global_step, self.cfg.total_steps)))
        out["time_update_s"] = time.perf_counter() - t0
        return out

    def _loss_fn(self, b_adv: torch.Tensor, b_ret: torch.Tensor) -> Any:
        """The minibatch loss of :attr:`net` (``mb``: flat sample indices) given the flat advantages and returns:
        PPO's, plus the teacher's distillation term of a kickstarted run."""
        p, buf, dev = self.cfg.ppo, self.rollout, self.device
        b_act, b_logp = buf.act.reshape(-1), buf.logp.reshape(-1)

        cpu = dev.type == "cpu"  # then every minibatch's stacks go straight into one reused float buffer
        mb_obs = torch.empty(min(p.minibatch, buf.act.numel()) * math.prod(self.obs_shape)) if cpu else None

        def loss_of(mb: torch.Tensor) -> PPOLoss:
            x = buf.obs.gather(mb).to(dev, non_blocking=True) if mb_obs is None else buf.obs.gather_float(mb, mb_obs)
            with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=self.bf16):
                logits, value = self.forward(x)
            logits, value = logits.float(), value.float()
            logp_all, new_logp, entropy = action_log_probs(logits, b_act[mb].to(dev))
            loss = ppo_loss(new_logp, b_logp[mb].to(dev), b_adv[mb].to(dev), value, b_ret[mb].to(dev), entropy,
                            p.clip, p.vf_coef, p.ent_coef, normalize_advantages=p.normalize_advantages)
            if self.kickstart is not None:  # kickstarting: cross-entropy from the teacher's actions
                term = self.kickstart.loss(mb, logits, logp_all)
                if term is not None:
                    loss.total = loss.total + term
            return loss

        return loss_of

    def _clip_grads(self) -> None:
        torch.nn.utils.clip_grad_norm_(self.net.parameters(), self.cfg.ppo.max_grad_norm)

    # ------------------------------------------------------------------ loop
    def iterate(self) -> dict[str, float]:
        """One iteration: collect, update, log; returns the logged row."""
        t0 = time.perf_counter()
        roll = self.collect()
        upd = self.update()
        self.iteration += 1
        if self.self_play is not None:
            self.self_play.after_iteration(self.net, self.iteration)
        dt = time.perf_counter() - t0
        steps = self.cfg.ppo.num_envs * self.cfg.ppo.rollout_steps
        values = {**roll, **upd, "iteration": self.iteration, "global_step": self.global_step,
                  "episodes": self.episodes, "policy_loss": upd["policy"], "value_loss": upd["value"],
                  "steps_per_s": steps / dt, "agent_samples_per_s": steps * self.n_agents / dt}
        row = {k: values[k] for k in self.fields}  # the run kind's own columns come from collect and update
        self.progress.write(row)
        return row

    @property
    def planned_steps(self) -> int:
        """The step :meth:`train` ends at: ``total_steps`` rounded up to whole iterations (at least the steps
        asked; an iteration is ``num_envs x rollout_steps`` steps), or the current step when already past it."""
        per_iter = self.cfg.ppo.num_envs * self.cfg.ppo.rollout_steps
        return max(self.global_step, -(-self.cfg.total_steps // per_iter) * per_iter)

    def train(self, progress: bool = True, max_iterations: int | None = None) -> list[dict[str, float]]:
        """Iterate until ``total_steps`` is reached (:attr:`planned_steps`; or ``max_iterations`` more iterations),
        checkpointing every ``checkpoint_every`` iterations (keeping the newest ``keep_checkpoints`` of those in the
        run's history, :func:`~hrlctf.rl.checkpoint.keep_history`) and at the end.
        A rich progress bar when ``progress``."""
        rows = []
        bar = ProgressBar(self.planned_steps, self.global_step) if progress else None
        try:
            done = 0
            while self.global_step < self.cfg.total_steps:
                if max_iterations is not None and done >= max_iterations:
                    break
                row = self.iterate()
                rows.append(row)
                done += 1
                if self.out is not None and self.iteration % self.cfg.checkpoint_every == 0:
                    self.save()
                    keep_history(self.out, self.global_step, self.cfg.keep_checkpoints)
                if bar is not None:
                    bar.update(row)
        finally:
            if bar is not None:
                bar.stop()
        if self.out is not None:
            self.save()
            self.progress.flush()
        return rows

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: model, optimiser, RNG streams, env stack, counters, and the
        components' entries (the running episodes' returns; an HC's state and library; the fine-tuned
        sub-policies' optimiser; the snapshot pool of a self-play run; the teacher's state)."""
        ck = {
            "format": "hrlctf-ppo",
            "format_version": 1,
            "hrlctf": __version__,
            "run_id": self.run_id,
            "config": to_dict(self.cfg),
            "net": {"obs_shape": list(self.obs_shape), "n_actions": self.n_outputs, "n_agents": self.n_agents},
            "model": self.net.state_dict(),
            "optimizer": self.opt.state_dict(),
            "iteration": self.iteration,
            "global_step": self.global_step,
            "episodes": self.episodes,
            "torch_rng": torch.get_rng_state(),
            "sample_rng": self.gen.get_state(),
            "numpy_rng": json.dumps(self.np_rng.bit_generator.state),
            "env": state_to_tensors(self.env.get_state()),
            "obs": torch.from_numpy(np.ascontiguousarray(self.obs)),
            **self.stats.state_dict(),
        }
        if self.hier is not None:
            ck.update(hc=self.hier.get_state(), library=self.hier.library.state_dict())
        if self.tuner is not None:
            ck.update(self.tuner.state_dict())
        if self.self_play is not None:
            ck["self_play"] = self.self_play.state_dict()
        if self.kickstart is not None:
            ck.update(self.kickstart.state_dict())
        return ck

    def save(self, path: str | Path | None = None) -> Path:
        """Write the checkpoint atomically (default ``<out>/checkpoint.pt``, :data:`CHECKPOINT_FILE`)."""
        if path is None:
            if self.out is None:
                raise ValueError("this trainer has no run folder; pass a path")
            path = self.out / CHECKPOINT_FILE
        return save_checkpoint(self.state_dict(), path)

    def load_state_dict(self, ck: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict` output (validated by :func:`load_checkpoint`)."""
        want = {"obs_shape": list(self.obs_shape), "n_actions": self.n_outputs, "n_agents": self.n_agents}
        if ck["net"] != want:
            raise CheckpointError(f"checkpoint network {ck['net']} does not match this config's {want}")
        try:
            self.net.load_state_dict(ck["model"])
        except RuntimeError as e:
            raise CheckpointError(f"checkpoint model does not fit net.{self.cfg.net.preset}: {e}") from None
        self.opt.load_state_dict(ck["optimizer"])
        self.iteration = int(ck["iteration"])
        self.global_step = int(ck["global_step"])
        self.episodes = int(ck["episodes"])
        torch.set_rng_state(ck["torch_rng"])
        self.gen.set_state(ck["sample_rng"])
        self.np_rng.bit_generator.state = json.loads(ck["numpy_rng"])
        if self.self_play is not None:  # the snapshots first: the env state names the ones its games play
            if "self_play" not in ck:
                raise CheckpointError("the checkpoint holds no self-play snapshots but this config plays against them")
            self.self_play.load_state_dict(ck["self_play"])
        self.env.set_state(state_from_tensors(ck["env"]))
        if self.kickstart is not None:
            self.kickstart.load_state_dict(ck)
        self.obs = ck["obs"].numpy().copy()
        self.stats.load_state_dict(ck)
        if self.hier is not None:
            if "hc" not in ck:
                raise CheckpointError("the checkpoint holds no controller state but this config trains an HC")
            self.hier.set_state(ck["hc"])
        if self.tuner is not None:  # the fine-tuned sub-policies: the embedded library's weights and their Adam
            self.tuner.load_state_dict(ck)

    @classmethod
    def resume(cls, out: str | Path, env: Any | None = None) -> Trainer:
        """Continue the run in folder ``out`` from its checkpoint (its saved config, with ``config.toml``'s budget).
        ``env``: the pre-built env the run trained on (see the class docstring), rebuilt with the same settings.
        Refuses (:class:`CheckpointError`, one line) a checkpoint of another run (:mod:`~hrlctf.rl.run_folder`),
        contents that do not fit (:mod:`~hrlctf.rl.checkpoint_state`), a ``progress.csv`` of other columns.
        Removes what interrupted saves left; never rewrites ``config.toml``, only truncates ``progress.csv``."""
        out = Path(out)
        if not out.is_dir():
            raise CheckpointError(f"cannot resume {str(out)!r}: expected the run folder of hrlctf train (holding "
                                  f"{CHECKPOINT_FILE})")
        remove_leftovers(out / CHECKPOINT_FILE)
        run = open_run(out)
        cfg, run_id = resume_config(out, run)
        with restoring(run.file, "the run it holds (its config, its sub-policy library)"):  # an HC run resumes with
            lib = SubPolicyLibrary.from_run(run, required=False)  # the sub-policies in its checkpoint
            tr = cls(cfg, out, env=env, _resuming=True, _library=lib)
        check_trainer_state(tr, run.data, run.file)
        with restoring(run.file):
            tr.load_state_dict(run.data)
        tr.progress.truncate(tr.iteration)  # drop log rows written after the checkpoint (died between them)
        if run_id is None:  # a run from before run ids gets one now
            (out / RUN_ID_FILE).write_text(tr.run_id + "\n")
        else:
            tr.run_id = run_id
        return tr


for _name in ("obs", "act", "logp", "val", "rew", "done", "mask", "start"):  # buf_obs, ...: RolloutBuffers.<name>
    setattr(Trainer, f"buf_{_name}", property(lambda self, n=_name: getattr(self.rollout, n),
                                              doc=f"The rollout's ``{_name}`` buffer."))
