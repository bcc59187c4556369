"""The trainer's sub-policy fine-tuning component (``hc.finetune``): while an HC learns, the sub-policies of its
library learn too, by PPO on the per-step stream of the steps where each acted.

:class:`SubPolicyTuner` owns the library's Adam optimiser, the per-step buffers of the acting sub-policies
(primitive action, log-probability, value, truncation bootstrap), their PPO update, its log columns
(:data:`FT_FIELDS`) and the optimiser's checkpoint state (the fine-tuned weights travel in the checkpoint's
``library`` entry, which every HC run writes).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .after_death import dead_take_team_values
from .checkpoint import CheckpointError
from .config import PPOConfig
from .hierarchy import SubPolicyLibrary
from .ppo import action_log_probs, explained_variance, gae, mean_stats, ppo_epochs, ppo_loss, schedule_lr
from .rollout import RolloutBuffers
from .shaping import dead_take_team_mean

__all__ = ["SubPolicyTuner", "FT_FIELDS"]

#: Extra log columns of a hierarchical run that fine-tunes its sub-policies (``hc.finetune``): their PPO update's
#: losses, entropy, KL and clip fraction, and how well their critics explain the composite policy's returns.
FT_FIELDS = ("sub_policy_loss", "sub_value_loss", "sub_entropy", "sub_approx_kl", "sub_clip_fraction",
             "sub_explained_variance")


class SubPolicyTuner:
    """Fine-tunes ``library`` (on ``device``) at rate ``lr`` over ``steps``-step rollouts of ``n_games`` games of
    ``n_agents`` agents; ``team_after_death`` as ``ppo.after_death = "team"``.

    In the rollout, per step: :meth:`act` (the sub-policies act and their statistics are recorded), then after the
    env step :meth:`bootstrap` for the games the step limit truncated, then :meth:`end_step`. After the HC's own
    update: :meth:`update`.
    """

    #: The log columns.
    fields = FT_FIELDS

    def __init__(self, library: SubPolicyLibrary, lr: float, n_games: int, n_agents: int, steps: int,
                 team_after_death: bool, device: torch.device) -> None:
        self.library = library
        self.lr = float(lr)
        self.n_games, self.n_agents = int(n_games), int(n_agents)
        self.team_after_death = team_after_death
        self.device = device
        #: The sub-policies' optimiser.
        self.opt = torch.optim.Adam(library.unfreeze(), lr=self.lr, eps=1e-5)
        t, b = steps, n_games * n_agents
        # per step: the acting sub-policy's primitive action, its log-prob and value
        self.act_buf = torch.zeros((t, b), dtype=torch.int64)
        self.logp = torch.zeros((t, b))
        self.val = torch.zeros((t, b))
        #: At a truncation: gamma * (sub-policy value - HC value) of the final observation, so the sub-policies'
        #: returns bootstrap from their own critic where the HC's bootstrap from the HC's (added to the rewards).
        self.boot = torch.zeros((t, b))
        self._boot = np.zeros((n_games, n_agents), np.float32)

    def act(self, t: int, obs: torch.Tensor, options: torch.Tensor, gen: torch.Generator,
            alive: np.ndarray) -> torch.Tensor:
        """The sub-policies holding ``options`` act on ``obs`` at step ``t`` (the draws of
        :meth:`SubPolicyLibrary.act`); their statistics are recorded. Returns the primitive actions."""
        env_act, sub_logp, sub_val = self.library.act_with_stats(obs, options, gen)
        self.act_buf[t] = env_act
        self.logp[t] = sub_logp
        self.val[t] = sub_val
        if self.team_after_death:
            self.val[t] = dead_take_team_values(self.val[t], alive, self.n_agents)
        self._boot = np.zeros((self.n_games, self.n_agents), np.float32)
        return env_act

    def bootstrap(self, final: torch.Tensor, options: torch.Tensor, trunc_idx: np.ndarray, v_hc: np.ndarray,
                  survivors: np.ndarray, gamma: float) -> None:
        """The games ``trunc_idx`` were truncated with final observations ``final``: record the difference between
        the acting sub-policies' value (``options`` there) and the HC's ``v_hc`` for the agents ``survivors``."""
        v_sub = self.library.values(final, options).view(-1, self.n_agents).numpy()
        if self.team_after_death:
            v_sub = dead_take_team_mean(v_sub, survivors)
        self._boot[trunc_idx] = gamma * (v_sub - v_hc) * survivors

    def end_step(self, t: int) -> None:
        """Store step ``t``'s truncation bootstrap."""
        self.boot[t] = torch.from_numpy(self._boot.reshape(-1))

    def update(self, buf: RolloutBuffers, obs_last: torch.Tensor, options: torch.Tensor, alive: np.ndarray,
               ppo: PPOConfig, rng: np.random.Generator, lr_at: tuple[int, int]) -> dict[str, float]:
        """PPO on the per-step stream of the sub-policies; returns the :data:`FT_FIELDS` stats.

        ``obs_last``, ``options`` and ``alive``: the observation after the rollout, the options then held and who
        lives; ``rng`` shuffles the minibatches; ``lr_at``: ``(global_step, total_steps)`` for the schedule.

        Every living agent-step is a sample of the sub-policy that acted there (its option in ``buf.act``).
        Advantages are ordinary GAE over every step on the reward the HC sees (``buf.rew``, with truncations
        bootstrapped from the acting sub-policy's value instead of the HC's), the value at each step being the
        acting sub-policy's critic, and after the rollout the value of the next observation under the sub-policy
        holding each agent's option. So each critic learns the value of the *composite* policy (HC + all
        sub-policies) from the states where its sub-policy acts, no longer its sub-reward's value. Each minibatch
        is split by option (one forward per sub-policy) into one clipped-surrogate + value + entropy loss over the
        minibatch; each sub-policy's gradient is clipped to ``ppo.max_grad_norm`` on its own, then one step of
        :attr:`opt`. Epochs, minibatch size, clip range, coefficients and ``target_kl`` are the run's. The
        networks run in fp32, as when they act.
        """
        p = ppo
        lib = self.library
        last_v = lib.values(obs_last, options)
        if self.team_after_death:
            last_v = dead_take_team_values(last_v, alive, self.n_agents)
        adv, ret = gae(buf.rew + self.boot, self.val, buf.done, last_v, p.gamma, p.gae_lambda)
        b_opt, b_act = buf.act.reshape(-1), self.act_buf.reshape(-1)
        b_logp, b_val = self.logp.reshape(-1), self.val.reshape(-1)
        b_adv, b_ret = adv.reshape(-1), ret.reshape(-1)
        m = buf.mask.reshape(-1)
        valid = torch.nonzero(m).squeeze(1).numpy()
        schedule_lr(self.opt, self.lr, p.lr_schedule, *lr_at)

        def loss_of(mb: torch.Tensor) -> Any:
            opts = b_opt[mb]
            rows, new_logp, new_val, entropy = [], [], [], []
            for k, net in enumerate(lib.nets):  # group the minibatch by the sub-policy that acted
                sel = mb[opts == k]
                if sel.numel() == 0:
                    continue
                logits, value = net(buf.obs.gather(sel).to(self.device, non_blocking=True))
                _, logp, ent = action_log_probs(logits.float(), b_act[sel].to(self.device))
                new_logp.append(logp)
                new_val.append(value.float())
                entropy.append(ent)
                rows.append(sel)
            idx = torch.cat(rows)
            return ppo_loss(torch.cat(new_logp), b_logp[idx].to(self.device), b_adv[idx].to(self.device),
                            torch.cat(new_val), b_ret[idx].to(self.device), torch.cat(entropy), p.clip,
                            p.vf_coef, p.ent_coef, normalize_advantages=p.normalize_advantages)

        def clip() -> None:
            for net in lib.nets:
                if any(q.grad is not None for q in net.parameters()):
                    torch.nn.utils.clip_grad_norm_(net.parameters(), p.max_grad_norm)

        stats = ppo_epochs(valid, loss_of, self.opt, clip, p, rng)
        names = {"policy": "sub_policy_loss", "value": "sub_value_loss", "entropy": "sub_entropy",
                 "approx_kl": "sub_approx_kl", "clip_fraction": "sub_clip_fraction"}
        out = {names[k]: v for k, v in mean_stats(stats).items()}
        out["sub_explained_variance"] = explained_variance(b_val[m], b_ret[m]) if m.any() else float("nan")
        return out

    def state_dict(self) -> dict[str, Any]:
        """The checkpoint entries: ``sub_optimizer``."""
        return {"sub_optimizer": self.opt.state_dict()}

    def load_state_dict(self, ck: dict[str, Any]) -> None:
        """Restore the fine-tuned sub-policies from a checkpoint: the embedded library's weights and the optimiser;
        :class:`CheckpointError` if it holds none or another library's."""
        if "sub_optimizer" not in ck or "library" not in ck:
            raise CheckpointError("the checkpoint holds no fine-tuned sub-policies (library and optimiser state) "
                                  "but this config fine-tunes them (hc.finetune = true)")
        lib = self.library
        if list(ck["library"]["names"]) != lib.names:
            raise CheckpointError(f"the checkpoint's sub-policies {list(ck['library']['names'])} are not this "
                                  f"run's {lib.names}")
        for net, saved in zip(lib.nets, ck["library"]["policies"], strict=True):
            net.load_state_dict(saved["model"])
        self.opt.load_state_dict(ck["sub_optimizer"])
