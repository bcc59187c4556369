"""The PPO trainer: rollouts over the batched env, GAE, clipped-surrogate updates, logging, checkpoints.

Reads top to bottom like CleanRL's ``ppo.py``: build the env stack and the network, then per iteration
collect ``rollout_steps`` batched steps, compute advantages, update for ``epochs`` passes, log, and
checkpoint. Every agent of the controlled team is one sample stream with shared parameters
(decentralised execution from its own view). An agent's stream ends when its game ends; a game truncated by
the step limit bootstraps with the value of the final observation. When an agent dies, ``ppo.after_death``
either ends its stream there (``"end"``: a termination, no bootstrap) or lets it go on collecting the team's
rewards until the game ends (``"team"``), its value on the dead steps being the mean value of its living
teammates. Dead agents' samples are masked out of the loss. With ``cfg.teacher`` set (kickstarting,
:mod:`hrlctf.rl.teacher`), a scripted teacher's advice is recorded at every step and the loss gains its
decaying cross-entropy term.

Run folder layout: ``config.toml`` (resolved config), ``meta.json`` (package and torch versions),
``progress.csv``, ``tb/`` (TensorBoard), ``checkpoint.pt`` (atomic; everything needed to resume exactly).

The rollout buffer stores each observation frame once (:class:`~hrlctf.rl.rollout.FrameRollout`: ``k - 1 + T``
frames per stream and per step the slots of its ``k`` stacked frames) and rebuilds the stacked observations for
the PPO minibatches, bit for bit what the policy saw. Rollouts start fresh every iteration (the first step's
stack comes whole from the current observation), so the buffer is not part of the checkpoint.
"""

from __future__ import annotations

import csv
import json
import math
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .. import __version__
from ..envs.opponents import opponent_name
from ..envs.vector import CTFVectorEnv, state_from_tensors, state_to_tensors, team_index
from ..envs.wrappers import FrameStack
from ..game.config import ConfigError, dump_toml, to_dict
from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .config import TrainConfig
from .hierarchy import HierarchicalActor, SubPolicyLibrary
from .networks import ActorCritic, build_network
from .ppo import explained_variance, gae, ppo_loss, segmented_gae
from .rollout import FrameRollout
from .selfplay import SELF_NAME, SelfPlay
from .shaping import FlagDistances, dead_take_team_mean, potential
from .subrewards import SUB_REWARDS, StepInfo, resolve_sub_reward
from .teacher import TEACHER_FIELDS, Teacher

__all__ = ["Trainer", "resolve_device", "use_bf16", "CSV_FIELDS", "HC_FIELDS", "FT_FIELDS", "EST_FIELDS"]

#: Extra log columns of a hierarchical run (plus ``use_<sub-policy>``: the share of agent-steps it acted).
HC_FIELDS = ("hc_switch_rate", "hc_segment_length", "hc_uncertainty")
#: Extra log columns of a hierarchical run that fine-tunes its sub-policies (``hc.finetune``): their PPO update's
#: losses, entropy, KL and clip fraction, and how well their critics explain the composite policy's returns.
FT_FIELDS = ("sub_policy_loss", "sub_value_loss", "sub_entropy", "sub_approx_kl", "sub_clip_fraction",
             "sub_explained_variance")
#: Extra log columns of a flat run: ``est_<sub-reward>``, the share of the built-in sub-rewards (attack, scout,
#: defend; positive parts, per game) that the flat policy's play would have earned in the iteration: the thesis's
#: estimate of a flat policy's "sub-policy usage" (Figure 4.7, bottom).
EST_FIELDS = tuple(f"est_{k}" for k in SUB_REWARDS)

CSV_FIELDS = (
    "iteration", "global_step", "episodes", "win_rate", "draw_rate", "loss_rate", "episode_length",
    "episode_return", "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction",
    "explained_variance", "lr", "steps_per_s", "agent_samples_per_s", "time_env_s", "time_policy_s",
    "time_update_s",
)


def resolve_device(name: str) -> torch.device:
    """``auto`` → CUDA when available, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device = 'cuda' but no CUDA device is available; use device = 'cpu' or 'auto'")
    return torch.device(name)


def use_bf16(precision: str, device: torch.device) -> bool:
    """Whether to run under bf16 autocast for this precision setting on this device."""
    if precision == "bf16":
        return True
    if precision == "fp32":
        return False
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    flags = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    return "amx_bf16" in flags or "avx512_bf16" in flags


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

    With ``cfg.self_play`` on, :attr:`self_play` (:class:`~hrlctf.rl.selfplay.SelfPlay`) holds the frozen snapshots
    of :attr:`net` that play some of the episodes (logged as opponent ``self``); else it is None.

    With ``cfg.hc.finetune`` on (an HC run), the sub-policies of the library learn too (:meth:`update`), with their
    own Adam optimiser :attr:`sub_opt`; the checkpoint embeds the fine-tuned library and that optimiser's state.
    """

    def __init__(self, cfg: TrainConfig, out: str | Path | None = None, *, env: Any | None = None,
                 _resuming: bool = False, _library: SubPolicyLibrary | None = None):
        self.cfg = cfg
        self.out = Path(out) if out is not None else None
        torch.manual_seed(cfg.seed)
        self.device = resolve_device(cfg.device)
        self.bf16 = use_bf16(cfg.precision, self.device)
        p = cfg.ppo
        #: Whether the sub-policies are fine-tuned (``hc.finetune``; implies an HC run).
        self.finetune = cfg.hc.enabled and cfg.hc.finetune
        self.team_after_death = cfg.ppo.after_death == "team"
        if self.finetune and cfg.self_play.enabled:
            raise ConfigError(f"hc.finetune = true with self_play.weight = {cfg.self_play.weight} is not supported: "
                              "the snapshots would play with the learner's changing sub-policies; set one of them off")
        self.self_play: SelfPlay | None = None
        if cfg.self_play.enabled:
            if env is not None:
                raise ConfigError(f"self_play.weight = {cfg.self_play.weight} needs the trainer's own CTFVectorEnv "
                                  "(it builds the opponent pool), but an env= was given; set self_play.weight = 0")
            self.self_play = SelfPlay(cfg, 1 - team_index(cfg.team))
        if env is None:
            opponent = self.self_play.env_opponent if self.self_play is not None else list(cfg.opponents)
            base = CTFVectorEnv(cfg.game, num_envs=p.num_envs, team=cfg.team, opponent=opponent, seed=cfg.seed)
        elif env.num_envs != p.num_envs or env.team != team_index(cfg.team):
            raise ValueError(f"env= plays {env.num_envs} games as team {env.team}; this config trains "
                             f"ppo.num_envs = {p.num_envs} games as {cfg.team}")
        else:
            base = env
        self.env = FrameStack(base, cfg.frame_stack)
        self.base = base
        shape = self.env.single_observation_space.shape  # (A, C, H, W)
        self.n_agents = int(shape[0])
        self.obs_shape = tuple(int(x) for x in shape[1:])
        self.hier: HierarchicalActor | None = None
        n_out = 5
        if cfg.hc.enabled:
            library = _library if _library is not None else SubPolicyLibrary.load(cfg.hc.library)
            library.check_compatible(self.obs_shape, cfg.frame_stack)
            self.hier = HierarchicalActor(library.to(self.device), cfg.hc.rule(), p.num_envs, self.n_agents)
            n_out = len(library)
        self.n_outputs = n_out
        self.net: ActorCritic = build_network(cfg.net, self.obs_shape, n_out).to(self.device)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=p.lr, eps=1e-5)
        self.sub_opt: torch.optim.Adam | None = None
        if self.finetune:
            assert self.hier is not None
            self.sub_lr = float(cfg.hc.finetune_lr or p.lr)
            self.sub_opt = torch.optim.Adam(self.hier.library.unfreeze(), lr=self.sub_lr, eps=1e-5)
        self.forward = torch.compile(self.net) if cfg.compile else self.net
        if self.self_play is not None:  # the initial network is the first snapshot
            self.self_play.start(self.net, self.hier.library if self.hier is not None else None)
        self.gen = torch.Generator().manual_seed(cfg.seed + 1)
        self.np_rng = np.random.default_rng(cfg.seed + 2)
        self.iteration = 0
        self.global_step = 0
        self.episodes = 0
        t, b = p.rollout_steps, p.num_envs * self.n_agents
        #: The rollout's observations, each frame stored once (``k - 1 + T`` frames per stream, not ``k * T``).
        self.buf_obs = FrameRollout(t, b, cfg.frame_stack, self.obs_shape)
        self.buf_act = torch.zeros((t, b), dtype=torch.int64)
        self.buf_logp = torch.zeros((t, b))
        self.buf_val = torch.zeros((t, b))
        self.buf_rew = torch.zeros((t, b))
        self.buf_done = torch.zeros((t, b))
        self.buf_mask = torch.zeros((t, b), dtype=torch.bool)
        self.buf_start = torch.ones((t, b), dtype=torch.bool)  # HC decision points (all steps for flat PPO)
        if self.finetune:  # per step: the acting sub-policy's primitive action, its log-prob and value
            self.buf_sub_act = torch.zeros((t, b), dtype=torch.int64)
            self.buf_sub_logp = torch.zeros((t, b))
            self.buf_sub_val = torch.zeros((t, b))
            # at a truncation: gamma * (sub-policy value - HC value) of the final observation, so the sub-policies'
            # returns bootstrap from their own critic where the HC's bootstrap from the HC's (added to buf_rew)
            self.buf_sub_boot = torch.zeros((t, b))
        #: The scripted teacher of a kickstarted run (``cfg.teacher``), else None; its advice per step.
        self.teacher: Teacher | None = None
        if cfg.teacher.enabled:
            self.teacher = Teacher(cfg.teacher, cfg.game, base.team, p.num_envs, cfg.seed)
            self.buf_teacher = torch.zeros((t, b), dtype=torch.int64)
            self.buf_early = torch.zeros((t, b), dtype=torch.bool)  # taken in a game's first teacher.early_steps
            self.buf_sitter = torch.zeros((t, b), dtype=torch.bool)  # the teacher's flag sitter's samples
        self._ep_return = np.zeros(p.num_envs)
        #: Opponent names with a ``win_<name>`` column in the log (win rate against each in the rollout).
        self.opponent_names: tuple[str, ...] = tuple(dict.fromkeys(opponent_name(o) for o in cfg.opponents))
        if self.self_play is not None:
            self.opponent_names += (SELF_NAME,)
        self.fields: tuple[str, ...] = CSV_FIELDS + tuple(f"win_{o}" for o in self.opponent_names)
        if self.hier is not None:
            self.fields += HC_FIELDS + tuple(f"use_{k}" for k in self.hier.library.names)
            if self.finetune:
                self.fields += FT_FIELDS
        else:
            self.fields += EST_FIELDS
        if self.teacher is not None:
            self.fields += TEACHER_FIELDS
        self._writer = None
        self._flag_dist = FlagDistances()
        self._sub_reward = resolve_sub_reward(cfg.sub_reward)
        if not _resuming:
            self.obs, _ = self.env.reset(seed=cfg.seed)
            if self.out is not None:
                self._init_run_folder()

    # ------------------------------------------------------------------ run folder
    def _init_run_folder(self) -> None:
        assert self.out is not None
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.toml").write_text(dump_toml(self.cfg))
        meta = {"hrlctf": __version__, "torch": torch.__version__, "python": platform.python_version(),
                "device": str(self.device), "bf16": self.bf16, "started": time.strftime("%Y-%m-%dT%H:%M:%S")}
        (self.out / "meta.json").write_text(json.dumps(meta, indent=2))
        with open(self.out / "progress.csv", "w", newline="") as f:
            csv.writer(f).writerow(self.fields)

    def _tb(self) -> Any:
        if self._writer is None and self.out is not None and self.cfg.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(str(self.out / "tb"), purge_step=self.global_step or None)
        return self._writer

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
        agents = self.base.agents
        wins = draws = losses = 0
        per_opp = {o: [0, 0] for o in self.opponent_names}  # wins, games
        lengths: list[int] = []
        returns: list[float] = []
        t_env = t_pol = 0.0
        shaping = self.cfg.shaping if self.cfg.shaping.enabled else None
        team = self.base.team
        hier = self.hier
        if hier is not None:
            uses = np.zeros(len(hier.library))
            switches = alive_steps = 0
            unc: list[float] = []
        else:
            earned = np.zeros(len(SUB_REWARDS))
        enemies = self.base.enemy_units
        enemy_is_air = self.base.layout.is_air[enemies]
        reset = None  # the streams whose game the previous step reset (their stack restarts)
        for t in range(p.rollout_steps):
            alive = self.base.state.alive[:, agents].reshape(-1)
            if shaping is not None:
                phi0 = self._potential(self.base.state, shaping)
            obs_t = torch.from_numpy(self.obs).reshape(n * a_n, *self.obs_shape)
            self.buf_obs.store(t, obs_t, reset)
            t0 = time.perf_counter()
            if hier is None:
                act, logp, val = self._sample(obs_t)
                env_act = act
            else:  # the HC picks options where its rule says so; the chosen sub-policies act
                logits, val = self._policy(obs_t)
                act, logp, start = hier.decide(logits, self.gen)
                if self.finetune:  # the same draws as act(), plus what the sub-policies' update needs
                    env_act, sub_logp, sub_val = hier.library.act_with_stats(obs_t, act, self.gen)
                    self.buf_sub_act[t] = env_act
                    self.buf_sub_logp[t] = sub_logp
                    self.buf_sub_val[t] = sub_val
                    sub_boot = np.zeros((n, a_n), np.float32)
                else:
                    env_act = hier.library.act(obs_t, act, self.gen,
                                               self.cfg.hc.deterministic_subpolicies)
                self.buf_start[t] = start
                al = torch.from_numpy(alive)
                uses += np.bincount(act[al].numpy(), minlength=len(hier.library))
                switches += int((start & al).sum())
                alive_steps += int(al.sum())
                unc.append(float(hier.last_uncertainty[alive].mean()) if alive.any() else float("nan"))
            if self.team_after_death:
                val = self._dead_take_team_value(val, alive)
                if self.finetune:
                    self.buf_sub_val[t] = self._dead_take_team_value(self.buf_sub_val[t], alive)
            if self.teacher is not None:  # its advice in the state the policy acts in
                self.buf_teacher[t] = torch.from_numpy(self.teacher.actions(self.base.state).reshape(-1))
                self.buf_early[t] = torch.from_numpy(np.repeat(self.cfg.teacher.early(self.base.state.t), a_n))
                if self.cfg.teacher.sitter_coef > 0:
                    self.buf_sitter[t] = torch.from_numpy(self.teacher.sitters(self.base.state).reshape(-1))
            t1 = time.perf_counter()
            self.obs, rew, term, trunc, info = self.env.step(env_act.view(n, a_n).numpy())
            t2 = time.perf_counter()
            t_pol += t1 - t0
            t_env += t2 - t1
            died = info["died"][:, agents]
            done_game = term | trunc
            rew = rew.astype(np.float32)
            step = StepInfo(team, agents, enemies, enemy_is_air, rew, term, trunc, info)
            if hier is None:
                for k, fn in enumerate(SUB_REWARDS.values()):
                    earned[k] += np.clip(fn(step)[:, 0], 0.0, None).sum()
            if self._sub_reward is not None:
                w = self.cfg.sub_reward_weight
                rew = (w * np.asarray(self._sub_reward(step), np.float32) + (1.0 - w) * rew).astype(np.float32)
            idx = info["final_idx"]
            reset = None
            if idx.size:  # FrameStack restarts these games' stacks from their new first frame
                reset = np.zeros((n, a_n), bool)
                reset[idx] = True
                reset = reset.reshape(-1)
            trunc_idx = idx[trunc[idx]]
            if trunc_idx.size:  # bootstrap truncated games from the value of their final observation
                final = torch.from_numpy(info["final_obs"][trunc[idx]]).reshape(-1, *self.obs_shape)
                _, v_final = self._policy(final)
                survivors = alive.reshape(n, a_n)[trunc_idx] & ~died[trunc_idx]
                v_fin = v_final.view(-1, a_n).numpy()
                if self.team_after_death:  # the dead share the team's future: the survivors' mean value
                    v_fin = dead_take_team_mean(v_fin, survivors)
                    survivors = np.ones_like(survivors)
                rew[trunc_idx] += p.gamma * v_fin * survivors
                if self.finetune:  # the acting sub-policy's own value of the final observation
                    assert hier is not None
                    v_sub = hier.library.values(final, act.view(n, a_n)[torch.from_numpy(trunc_idx)].reshape(-1))
                    v_sub = v_sub.view(-1, a_n).numpy()
                    if self.team_after_death:
                        v_sub = dead_take_team_mean(v_sub, survivors)
                    sub_boot[trunc_idx] = p.gamma * (v_sub - v_fin) * survivors
            if shaping is not None:  # r + gamma * Phi(s') - Phi(s); Phi = 0 at a termination
                phi1 = self._potential(self.base.state, shaping)
                if idx.size:
                    phi1[idx] = 0.0
                    if trunc_idx.size:
                        phi1[trunc_idx] = self._potential(info["final_state"].take(np.flatnonzero(trunc[idx])),
                                                          shaping)
                rew += p.gamma * phi1 - phi0
            self.buf_act[t] = act
            self.buf_logp[t] = logp
            self.buf_val[t] = val
            self.buf_rew[t] = torch.from_numpy(rew.reshape(-1))
            ends = np.repeat(done_game[:, None], a_n, 1) if self.team_after_death else done_game[:, None] | died
            self.buf_done[t] = torch.from_numpy(ends.reshape(-1).astype(np.float32))
            self.buf_mask[t] = torch.from_numpy(alive)
            if self.finetune:
                self.buf_sub_boot[t] = torch.from_numpy(sub_boot.reshape(-1))
            self._ep_return += info["team_reward"]
            if hier is not None and idx.size:
                hier.reset(done_game)  # new episodes: option 0, a decision on their first step
            if idx.size:
                win = info["winner"][idx]
                wins += int((win == team).sum())
                losses += int((win == 1 - team).sum())
                draws += int((win == 2).sum())
                for o, w in zip(info.get("final_opponent", ()), win, strict=False):
                    if o in per_opp:
                        per_opp[o][0] += int(w == team)
                        per_opp[o][1] += 1
                lengths += info["episode_length"][idx].tolist()
                returns += self._ep_return[idx].tolist()
                self._ep_return[idx] = 0.0
        self.global_step += n * p.rollout_steps
        eps = wins + draws + losses
        self.episodes += eps
        nan = float("nan")
        return {
            "episodes_in_rollout": eps,
            "win_rate": wins / eps if eps else nan,
            "draw_rate": draws / eps if eps else nan,
            "loss_rate": losses / eps if eps else nan,
            "episode_length": float(np.mean(lengths)) if lengths else nan,
            "episode_return": float(np.mean(returns)) if returns else nan,
            "time_env_s": t_env,
            "time_policy_s": t_pol,
            **{f"win_{o}": (w / g if g else nan) for o, (w, g) in per_opp.items()},
            **(self._hc_stats(uses, switches, alive_steps, unc) if hier is not None else {}),
            **({f: (e / earned.sum() if earned.sum() else nan) for f, e in zip(EST_FIELDS, earned, strict=True)}
               if hier is None else {}),
        }

    def _hc_stats(self, uses: np.ndarray, switches: int, alive_steps: int, unc: list[float]) -> dict[str, float]:
        assert self.hier is not None
        nan = float("nan")
        rate = switches / alive_steps if alive_steps else nan
        out = {"hc_switch_rate": rate, "hc_segment_length": 1.0 / rate if rate else nan,
               "hc_uncertainty": float(np.nanmean(unc)) if unc else nan}
        total = uses.sum()
        for k, name in enumerate(self.hier.library.names):
            out[f"use_{name}"] = float(uses[k] / total) if total else nan
        return out

    def _alive_now(self) -> np.ndarray:
        return self.base.state.alive[:, self.base.agents].reshape(-1)

    def _dead_take_team_value(self, values: torch.Tensor, alive: np.ndarray) -> torch.Tensor:
        """``values`` (games x agents, flattened) with each dead agent's entry replaced by the mean value of its
        game's living agents (``ppo.after_death = "team"``); games with nobody alive keep theirs."""
        v = values.reshape(-1, self.n_agents).numpy()
        return torch.from_numpy(dead_take_team_mean(v, alive.reshape(-1, self.n_agents)).reshape(-1))

    def _potential(self, state: Any, shaping: Any) -> np.ndarray:
        team_dead = shaping.dead == "team" or (shaping.dead == "auto" and self.team_after_death)
        return potential(state, self.base.team, self._flag_dist.fields(state), shaping, team_dead)

    # ------------------------------------------------------------------ learning
    def update(self) -> dict[str, float]:
        """Advantages and ``epochs`` passes of minibatch PPO updates over the last rollout."""
        p = self.cfg.ppo
        with torch.no_grad():
            obs_last = torch.from_numpy(self.obs).reshape(-1, *self.obs_shape)
            _, last_v = self._policy(obs_last)
            if self.team_after_death:
                last_v = self._dead_take_team_value(last_v, self._alive_now())
        if self.hier is None:
            adv, ret = gae(self.buf_rew, self.buf_val, self.buf_done, last_v, p.gamma, p.gae_lambda)
        else:  # one HC sample per decision, rewarded by what its segment gathered
            adv, ret = segmented_gae(self.buf_rew, self.buf_val, self.buf_done, self.buf_start, last_v, p.gamma,
                                     p.gae_lambda)
        b_act, b_logp = self.buf_act.reshape(-1), self.buf_logp.reshape(-1)
        b_adv, b_ret, b_val = adv.reshape(-1), ret.reshape(-1), self.buf_val.reshape(-1)
        valid = torch.nonzero((self.buf_mask & self.buf_start).reshape(-1)).squeeze(1).numpy()
        self._schedule_lr(self.opt, p.lr)
        t0 = time.perf_counter()
        teacher_coef = self.cfg.teacher.coef_at(self.global_step)
        early_coef = float(self.cfg.teacher.early_coef)
        sitter_coef = float(self.cfg.teacher.sitter_coef)
        t_stats: dict[str, list[float]] = {"teacher_ce": [], "teacher_agreement": []}
        agree_phase = np.zeros((3, 2))  # [late, early, sitter] x [agreeing samples, samples]

        def loss_of(mb: torch.Tensor) -> Any:
            with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
                logits, value = self.forward(self.buf_obs.gather(mb).to(self.device, non_blocking=True))
            logits, value = logits.float(), value.float()
            logp_all = torch.log_softmax(logits, dim=-1)
            act = b_act[mb].to(self.device)
            new_logp = logp_all.gather(1, act[:, None]).squeeze(1)
            entropy = -(logp_all.exp() * logp_all).sum(-1)
            loss = ppo_loss(new_logp, b_logp[mb].to(self.device), b_adv[mb].to(self.device), value,
                            b_ret[mb].to(self.device), entropy, p.clip, p.vf_coef, p.ent_coef,
                            normalize_advantages=p.normalize_advantages)
            if self.teacher is not None:  # kickstarting: cross-entropy from the teacher's actions
                advice = self.buf_teacher.reshape(-1)[mb].to(self.device)
                early = self.buf_early.reshape(-1)[mb].to(self.device)
                ce_i = -logp_all.gather(1, advice[:, None]).squeeze(1)
                weight = torch.where(early, early_coef, teacher_coef)
                sitter = self.buf_sitter.reshape(-1)[mb].to(self.device)
                if sitter_coef > 0.0:
                    weight = torch.where(sitter, sitter_coef, weight)
                if teacher_coef > 0.0 or early_coef > 0.0 or sitter_coef > 0.0:  # (a zero weight adds exact zeros)
                    loss.total = loss.total + (weight * ce_i).mean()
                agree = logits.argmax(-1) == advice
                t_stats["teacher_ce"].append(ce_i.mean().item())
                t_stats["teacher_agreement"].append(agree.float().mean().item())
                for k, sel in enumerate((~early, early, sitter)):
                    agree_phase[k] += (int((agree & sel).sum()), int(sel.sum()))
            return loss

        def clip() -> None:
            torch.nn.utils.clip_grad_norm_(self.net.parameters(), p.max_grad_norm)

        stats = self._ppo_epochs(valid, loss_of, self.opt, clip)
        m = (self.buf_mask & self.buf_start).reshape(-1)
        out = {k: float(np.mean(v)) if v else float("nan") for k, v in stats.items()}
        out["explained_variance"] = explained_variance(b_val[m], b_ret[m]) if m.any() else float("nan")
        out["lr"] = self.opt.param_groups[0]["lr"]
        if self.teacher is not None:
            out["teacher_coef"] = teacher_coef
            out.update({k: float(np.mean(v)) if v else float("nan") for k, v in t_stats.items()})
            for k, name in enumerate(("teacher_agreement_late", "teacher_agreement_early",
                                      "teacher_agreement_sitter")):
                out[name] = float(agree_phase[k, 0] / agree_phase[k, 1]) if agree_phase[k, 1] else float("nan")
        if self.finetune:  # after the HC's own update: the sub-policies' PPO update on every step they acted
            out.update(self._update_subpolicies(obs_last))
        out["time_update_s"] = time.perf_counter() - t0
        return out

    def _schedule_lr(self, opt: torch.optim.Optimizer, base_lr: float) -> None:
        """The linear schedule (``ppo.lr_schedule``): ``base_lr`` times the share of the budget left."""
        if self.cfg.ppo.lr_schedule == "linear":
            frac = 1.0 - self.global_step / self.cfg.total_steps
            for g in opt.param_groups:
                g["lr"] = base_lr * max(frac, 0.0)

    def _ppo_epochs(self, valid: np.ndarray, loss_of: Callable[[torch.Tensor], Any], opt: torch.optim.Optimizer,
                    clip: Callable[[], None]) -> dict[str, list[float]]:
        """``ppo.epochs`` passes over the sample indices ``valid`` in shuffled minibatches: ``loss_of(mb)``,
        backward, ``clip()``, an optimiser step; stops early past ``ppo.target_kl``. Returns the loss statistics."""
        p = self.cfg.ppo
        stats: dict[str, list[float]] = {k: [] for k in ("policy", "value", "entropy", "approx_kl", "clip_fraction")}
        for _ in range(p.epochs):
            order = self.np_rng.permutation(valid)
            for start in range(0, len(order), p.minibatch):
                loss = loss_of(torch.from_numpy(order[start:start + p.minibatch]))
                opt.zero_grad(set_to_none=True)
                loss.total.backward()
                clip()
                opt.step()
                for k in stats:
                    stats[k].append(getattr(loss, k))
                if p.target_kl and loss.approx_kl > p.target_kl:
                    return stats
        return stats

    def _update_subpolicies(self, obs_last: torch.Tensor) -> dict[str, float]:
        """PPO on the per-step stream of the sub-policies (``hc.finetune``); returns the ``FT_FIELDS`` stats.

        Every living agent-step is a sample of the sub-policy that acted there (its option in ``buf_act``).
        Advantages are ordinary GAE over every step on the reward the HC sees (``buf_rew``, with truncations
        bootstrapped from the acting sub-policy's value instead of the HC's), the value at each step being the
        acting sub-policy's critic, and after the rollout the value of the next observation under the sub-policy
        holding each agent's option. So each critic learns the value of the *composite* policy (HC + all
        sub-policies) from the states where its sub-policy acts, no longer its sub-reward's value. Each minibatch
        is split by option (one forward per sub-policy) into one clipped-surrogate + value + entropy loss over the
        minibatch; each sub-policy's gradient is clipped to ``ppo.max_grad_norm`` on its own, then one step of
        :attr:`sub_opt`. Epochs, minibatch size, clip range, coefficients and ``target_kl`` are the run's. The
        networks run in fp32, as when they act.
        """
        assert self.hier is not None and self.sub_opt is not None
        p = self.cfg.ppo
        lib = self.hier.library
        last_v = lib.values(obs_last, self.hier.options)
        if self.team_after_death:
            last_v = self._dead_take_team_value(last_v, self._alive_now())
        adv, ret = gae(self.buf_rew + self.buf_sub_boot, self.buf_sub_val, self.buf_done, last_v, p.gamma,
                       p.gae_lambda)
        b_opt, b_act = self.buf_act.reshape(-1), self.buf_sub_act.reshape(-1)
        b_logp, b_val = self.buf_sub_logp.reshape(-1), self.buf_sub_val.reshape(-1)
        b_adv, b_ret = adv.reshape(-1), ret.reshape(-1)
        m = self.buf_mask.reshape(-1)
        valid = torch.nonzero(m).squeeze(1).numpy()
        self._schedule_lr(self.sub_opt, self.sub_lr)

        def loss_of(mb: torch.Tensor) -> Any:
            opts = b_opt[mb]
            rows, new_logp, new_val, entropy = [], [], [], []
            for k, net in enumerate(lib.nets):  # group the minibatch by the sub-policy that acted
                sel = mb[opts == k]
                if sel.numel() == 0:
                    continue
                logits, value = net(self.buf_obs.gather(sel).to(self.device, non_blocking=True))
                logp_all = torch.log_softmax(logits.float(), dim=-1)
                new_logp.append(logp_all.gather(1, b_act[sel].to(self.device)[:, None]).squeeze(1))
                new_val.append(value.float())
                entropy.append(-(logp_all.exp() * logp_all).sum(-1))
                rows.append(sel)
            idx = torch.cat(rows)
            return ppo_loss(torch.cat(new_logp), b_logp[idx].to(self.device), b_adv[idx].to(self.device),
                            torch.cat(new_val), b_ret[idx].to(self.device), torch.cat(entropy), p.clip,
                            p.vf_coef, p.ent_coef, normalize_advantages=p.normalize_advantages)

        def clip() -> None:
            for net in lib.nets:
                if any(q.grad is not None for q in net.parameters()):
                    torch.nn.utils.clip_grad_norm_(net.parameters(), p.max_grad_norm)

        stats = self._ppo_epochs(valid, loss_of, self.sub_opt, clip)
        nan = float("nan")
        names = {"policy": "sub_policy_loss", "value": "sub_value_loss", "entropy": "sub_entropy",
                 "approx_kl": "sub_approx_kl", "clip_fraction": "sub_clip_fraction"}
        out = {names[k]: float(np.mean(v)) if v else nan for k, v in stats.items()}
        out["sub_explained_variance"] = explained_variance(b_val[m], b_ret[m]) if m.any() else nan
        return out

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
        extra = {**roll, **upd}  # the run kind's own columns (HC, fine-tuning, flat PPO's estimates)
        row = {
            "iteration": self.iteration, "global_step": self.global_step, "episodes": self.episodes,
            "win_rate": roll["win_rate"], "draw_rate": roll["draw_rate"], "loss_rate": roll["loss_rate"],
            "episode_length": roll["episode_length"], "episode_return": roll["episode_return"],
            "policy_loss": upd["policy"], "value_loss": upd["value"], "entropy": upd["entropy"],
            "approx_kl": upd["approx_kl"], "clip_fraction": upd["clip_fraction"],
            "explained_variance": upd["explained_variance"], "lr": upd["lr"], "steps_per_s": steps / dt,
            "agent_samples_per_s": steps * self.n_agents / dt, "time_env_s": roll["time_env_s"],
            "time_policy_s": roll["time_policy_s"], "time_update_s": upd["time_update_s"],
            **{f"win_{o}": roll[f"win_{o}"] for o in self.opponent_names},
            **{k: extra[k] for k in self.fields[len(CSV_FIELDS) + len(self.opponent_names):]},
        }
        self._log(row)
        return row

    def _log(self, row: dict[str, float]) -> None:
        if self.out is None:
            return
        with open(self.out / "progress.csv", "a", newline="") as f:
            csv.writer(f).writerow([row[k] for k in self.fields])
        w = self._tb()
        if w is not None:
            for k in self.fields[3:]:
                v = row[k]
                if not (isinstance(v, float) and math.isnan(v)):
                    w.add_scalar(k, v, row["global_step"])

    def train(self, progress: bool = True, max_iterations: int | None = None) -> list[dict[str, float]]:
        """Iterate until ``total_steps`` (or ``max_iterations`` more iterations), checkpointing every
        ``checkpoint_every`` iterations and at the end. Shows a rich progress bar when ``progress``."""
        per_iter = self.cfg.ppo.num_envs * self.cfg.ppo.rollout_steps
        rows = []
        bar = None
        if progress:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            bar = Progress(TextColumn("[bold]train"), BarColumn(),
                           TextColumn("{task.completed:,}/{task.total:,} steps"), TextColumn("{task.fields[info]}"),
                           TimeRemainingColumn())
            task = bar.add_task("train", total=self.cfg.total_steps, completed=self.global_step, info="")
            bar.start()
        try:
            done = 0
            while self.global_step + per_iter <= self.cfg.total_steps or self.global_step == 0:
                if max_iterations is not None and done >= max_iterations:
                    break
                row = self.iterate()
                rows.append(row)
                done += 1
                if self.out is not None and self.iteration % self.cfg.checkpoint_every == 0:
                    self.save()
                if bar is not None:
                    wr = row["win_rate"]
                    bar.update(task, completed=self.global_step,
                               info=f"{row['steps_per_s']:,.0f} steps/s  win {wr:.2f}" if wr == wr else "")
        finally:
            if bar is not None:
                bar.stop()
        if self.out is not None:
            self.save()
            if self._writer is not None:
                self._writer.flush()
        return rows

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: model, optimiser, RNG streams, env stack, counters (and the
        snapshot pool of a self-play run)."""
        return {
            "format": "hrlctf-ppo",
            "format_version": 1,
            "hrlctf": __version__,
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
            "ep_return": torch.from_numpy(self._ep_return.copy()),
            **({"hc": self.hier.get_state(), "library": self.hier.library.state_dict()} if self.hier else {}),
            **({"sub_optimizer": self.sub_opt.state_dict()} if self.sub_opt is not None else {}),
            **({"self_play": self.self_play.state_dict()} if self.self_play is not None else {}),
            **({"teacher": state_to_tensors(self.teacher.get_state())} if self.teacher is not None else {}),
        }

    def save(self, path: str | Path | None = None) -> Path:
        """Write the checkpoint atomically (default ``<out>/checkpoint.pt``)."""
        if path is None:
            if self.out is None:
                raise ValueError("this trainer has no run folder; pass a path")
            path = self.out / "checkpoint.pt"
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
        if self.teacher is not None:
            if "teacher" not in ck:
                raise CheckpointError(f"the checkpoint holds no teacher state but this config is kickstarted by "
                                      f"teacher.policy = {self.cfg.teacher.policy!r}")
            try:
                self.teacher.set_state(state_from_tensors(ck["teacher"]))
            except ValueError as e:
                raise CheckpointError(f"the checkpoint's teacher does not fit teacher.policy = "
                                      f"{self.cfg.teacher.policy!r}: {e}") from None
        self.obs = ck["obs"].numpy().copy()
        self._ep_return = ck["ep_return"].numpy().copy()
        if self.hier is not None:
            if "hc" not in ck:
                raise CheckpointError("the checkpoint holds no controller state but this config trains an HC")
            self.hier.set_state(ck["hc"])
        if self.sub_opt is not None:  # the fine-tuned sub-policies: the embedded library's weights and their Adam
            if "sub_optimizer" not in ck or "library" not in ck:
                raise CheckpointError("the checkpoint holds no fine-tuned sub-policies (library and optimiser state) "
                                      "but this config fine-tunes them (hc.finetune = true)")
            assert self.hier is not None
            lib = self.hier.library
            if list(ck["library"]["names"]) != lib.names:
                raise CheckpointError(f"the checkpoint's sub-policies {list(ck['library']['names'])} are not this "
                                      f"run's {lib.names}")
            for net, saved in zip(lib.nets, ck["library"]["policies"], strict=True):
                net.load_state_dict(saved["model"])
            self.sub_opt.load_state_dict(ck["sub_optimizer"])

    @classmethod
    def resume(cls, out: str | Path, env: Any | None = None) -> Trainer:
        """Continue the run in folder ``out`` from its checkpoint (its saved config is used). ``env``: the
        pre-built env the run trained on (see the class docstring), rebuilt with the same settings."""
        from ..game.config import from_dict

        out = Path(out)
        ck = load_checkpoint(out / "checkpoint.pt")
        cfg = from_dict(TrainConfig, ck["config"])
        # an HC run resumes with the sub-policies embedded in its checkpoint, wherever the library file went
        lib = SubPolicyLibrary.from_state_dict(ck["library"], f"the sub-policy library in {out}") \
            if cfg.hc.enabled and "library" in ck else None
        tr = cls(cfg, out, env=env, _resuming=True, _library=lib)
        tr.load_state_dict(ck)
        tr._truncate_csv()
        return tr

    def _truncate_csv(self) -> None:
        """Drop log rows written after the checkpoint (the run died between checkpoints)."""
        if self.out is None:
            return
        p = self.out / "progress.csv"
        if not p.exists():
            with open(p, "w", newline="") as f:
                csv.writer(f).writerow(self.fields)
            return
        with open(p, newline="") as f:
            rows = list(csv.reader(f))
        keep = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) <= self.iteration]
        with open(p, "w", newline="") as f:
            csv.writer(f).writerows(keep)
