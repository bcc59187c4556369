"""PPO pieces as pure functions: generalised advantage estimation and the clipped-surrogate loss.

Shapes are explicit: rollouts are ``(T, B)`` (time, sample streams — one stream per game × agent with
parameter sharing). ``dones[t]`` says the stream's episode (or the agent's life) ended *after* step
``t``; a truncated end is handled by the caller adding ``gamma * V(final observation)`` to that
step's reward before calling :func:`gae` (bootstrap on truncation, not on termination).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from .config import PPOConfig

__all__ = ["gae", "segmented_gae", "PPOLoss", "ppo_loss", "explained_variance", "action_log_probs", "ppo_epochs",
           "schedule_lr", "mean_stats"]


def gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, last_values: torch.Tensor,
        gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation (Schulman et al. 2016).

    ``rewards``, ``values``, ``dones``: (T, B); ``last_values``: (B,) the value of the observation
    after the last step. Returns ``(advantages, returns)``, both (T, B), with
    ``returns = advantages + values``.
    """
    t_len = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(last_values)
    not_done = 1.0 - dones.to(rewards.dtype)
    for t in reversed(range(t_len)):
        next_v = last_values if t == t_len - 1 else values[t + 1]
        delta = rewards[t] + gamma * next_v * not_done[t] - values[t]
        last = delta + gamma * lam * not_done[t] * last
        adv[t] = last
    return adv, adv + values


@dataclass
class PPOLoss:
    """The total loss and its parts (detached floats for logging, except ``total``)."""

    total: torch.Tensor
    policy: float
    value: float
    entropy: float
    approx_kl: float
    clip_fraction: float


def ppo_loss(new_logp: torch.Tensor, old_logp: torch.Tensor, advantages: torch.Tensor, new_values: torch.Tensor,
             returns: torch.Tensor, entropy: torch.Tensor, clip: float, vf_coef: float, ent_coef: float,
             mask: torch.Tensor | None = None, normalize_advantages: bool = True) -> PPOLoss:
    """PPO's clipped surrogate + value loss − entropy bonus, over the samples where ``mask`` is true.

    ``total = -min(r A, clip(r, 1-ε, 1+ε) A) + vf_coef * 0.5 (V - R)^2 - ent_coef * H`` averaged over
    the masked samples, with ``r = exp(new_logp - old_logp)``. Advantages are normalised over the
    masked minibatch when ``normalize_advantages``. ``approx_kl`` is the ``(r - 1) - log r`` estimator.
    """
    if mask is None:
        mask = torch.ones_like(new_logp, dtype=torch.bool)
    m = mask.to(new_logp.dtype)
    n = m.sum().clamp_min(1.0)

    def mean(x: torch.Tensor) -> torch.Tensor:
        return (x * m).sum() / n

    adv = advantages
    if normalize_advantages:
        mu = mean(adv)
        std = torch.sqrt(mean((adv - mu) ** 2) + 1e-8)
        adv = (adv - mu) / std
    log_ratio = new_logp - old_logp
    ratio = log_ratio.exp()
    surr = torch.min(ratio * adv, ratio.clamp(1.0 - clip, 1.0 + clip) * adv)
    policy_loss = -mean(surr)
    value_loss = 0.5 * mean((new_values - returns) ** 2)
    ent = mean(entropy)
    total = policy_loss + vf_coef * value_loss - ent_coef * ent
    with torch.no_grad():
        approx_kl = mean((ratio - 1.0) - log_ratio).item()
        clip_frac = mean(((ratio - 1.0).abs() > clip).to(m.dtype)).item()
    return PPOLoss(total, policy_loss.item(), value_loss.item(), ent.item(), approx_kl, clip_frac)


def explained_variance(pred: torch.Tensor, target: torch.Tensor) -> float:
    """1 − Var(target − pred) / Var(target) (NaN when the target is constant)."""
    var = target.var()
    if var.item() == 0:
        return float("nan")
    return (1.0 - (target - pred).var() / var).item()


def segmented_gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, starts: torch.Tensor,
                  last_values: torch.Tensor, gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE over decision segments, for a controller that acts only where ``starts`` is true (an SMDP).

    ``rewards``, ``values``, ``dones``, ``starts``: (T, B) per primitive step; ``values[t]`` is the
    controller's value at step ``t`` (only read where ``starts``); ``last_values`` (B,) its value after the
    last step. A segment runs from a start to the step before the next start, or to the end of the episode
    (``dones``) or of the rollout. Its reward is ``R = sum_j gamma^j r_{t+j}`` over its ``L`` steps and its
    TD error ``R + gamma^L V(next start) - V(start)`` (no bootstrap after a done; after the rollout's last
    step, ``last_values`` stands in for the next start). Advantages chain over decisions with factor
    ``lam * gamma^L``. Returns ``(advantages, returns)`` (T, B), defined where ``starts`` (0 elsewhere).
    A segment whose start lies before the rollout (a segment carried over) is not a sample here: only the
    steps from the rollout's first start onwards count. A truncation is bootstrapped by the caller adding
    ``gamma * V(final)`` to that step's reward, as for :func:`gae`.
    """
    t_len = rewards.shape[0]
    starts = starts.to(torch.bool)
    not_done = 1.0 - dones.to(rewards.dtype)
    adv = torch.zeros_like(rewards)
    ret = torch.zeros_like(rewards)
    seg_r = torch.zeros_like(last_values)  # discounted reward from t to the segment's end
    seg_disc = torch.ones_like(last_values)  # gamma^L of the segment tail from t
    bound_v = last_values.clone()  # value after the segment's end (0 after a done)
    bound_adv = torch.zeros_like(last_values)  # advantage of the next segment (0 after a done / rollout end)
    for t in reversed(range(t_len)):
        ends_here = (dones[t] > 0) | (starts[t + 1] if t + 1 < t_len else torch.ones_like(starts[t]))
        if t + 1 < t_len:
            nxt = starts[t + 1]
            bound_v = torch.where(nxt, values[t + 1], bound_v)
            bound_adv = torch.where(nxt, adv[t + 1], bound_adv)
        bound_v = bound_v * not_done[t]
        bound_adv = bound_adv * not_done[t]
        seg_r = torch.where(ends_here, rewards[t], rewards[t] + gamma * seg_r)
        seg_disc = torch.where(ends_here, torch.full_like(seg_disc, gamma), gamma * seg_disc)
        a = seg_r + seg_disc * bound_v - values[t] + lam * seg_disc * bound_adv
        adv[t] = torch.where(starts[t], a, torch.zeros_like(a))
        ret[t] = torch.where(starts[t], a + values[t], torch.zeros_like(a))
    return adv, ret


def action_log_probs(logits: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(log_softmax(logits), log-prob of actions, entropy)`` of a categorical policy's ``(M, n)`` logits."""
    logp_all = torch.log_softmax(logits, dim=-1)
    new_logp = logp_all.gather(1, actions[:, None]).squeeze(1)
    entropy = -(logp_all.exp() * logp_all).sum(-1)
    return logp_all, new_logp, entropy


def ppo_epochs(valid: np.ndarray, loss_of: Callable[[torch.Tensor], PPOLoss], opt: torch.optim.Optimizer,
               clip: Callable[[], None], ppo: PPOConfig, rng: np.random.Generator,
               times: dict[str, float] | None = None) -> dict[str, list[float]]:
    """``ppo.epochs`` passes over the sample indices ``valid`` in minibatches shuffled by ``rng``: ``loss_of(mb)``,
    backward, ``clip()``, an optimiser step; stops early past ``ppo.target_kl``. Returns the loss statistics
    (``policy``, ``value``, ``entropy``, ``approx_kl``, ``clip_fraction``: one entry per minibatch). ``times``, when
    given, gets the seconds spent in the loss (``forward``), in ``backward`` and in clipping and the optimiser step
    (``optimizer``) added to its entries."""
    stats: dict[str, list[float]] = {k: [] for k in ("policy", "value", "entropy", "approx_kl", "clip_fraction")}
    clock = time.perf_counter
    spent = times if times is not None else {}
    for k in ("forward", "backward", "optimizer"):
        spent.setdefault(k, 0.0)
    for _ in range(ppo.epochs):
        order = rng.permutation(valid)
        for start in range(0, len(order), ppo.minibatch):
            t0 = clock()
            loss = loss_of(torch.from_numpy(order[start:start + ppo.minibatch]))
            t1 = clock()
            opt.zero_grad(set_to_none=True)
            loss.total.backward()
            t2 = clock()
            clip()
            opt.step()
            spent["forward"] += t1 - t0
            spent["backward"] += t2 - t1
            spent["optimizer"] += clock() - t2
            for k in stats:
                stats[k].append(getattr(loss, k))
            if ppo.target_kl and loss.approx_kl > ppo.target_kl:
                return stats
    return stats


def schedule_lr(opt: torch.optim.Optimizer, base_lr: float, schedule: str, global_step: int,
                total_steps: int) -> None:
    """The ``"linear"`` schedule (``ppo.lr_schedule``) sets ``opt``'s rate to ``base_lr`` times the share of the
    budget left; ``"constant"`` leaves it."""
    if schedule == "linear":
        frac = 1.0 - global_step / total_steps
        for g in opt.param_groups:
            g["lr"] = base_lr * max(frac, 0.0)


def mean_stats(stats: dict[str, list[float]]) -> dict[str, float]:
    """The mean of each list (NaN for an empty one)."""
    return {k: float(np.mean(v)) if v else float("nan") for k, v in stats.items()}
