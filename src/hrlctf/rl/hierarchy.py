"""Hierarchical control (thesis chapter 4): a library of frozen sub-policies and the controller acting over them.

**Sub-policy library.** One file holding ``K`` trained sub-policies (attack, scout, defend, or a user's own),
each with its network and metadata: the partial game it was trained in, its sub-reward, the network preset,
its training steps and frame stack. Written atomically, read with ``torch.load(weights_only=True)``.
:meth:`SubPolicyLibrary.from_runs` builds it from training run folders (``hrlctf train`` with
``sub_reward = "attack"`` and a partial-game config). Every sub-policy must see the same observations (shape
and frame stack) as the controller; a mismatch is refused with a message naming it.

**Shared encoder** (thesis §4.1): sub-policies trained by :mod:`hrlctf.rl.shared_encoder` hold one encoder
(:func:`~hrlctf.rl.networks.tie_encoders`) and their own heads; the library keeps them tied (its file says
``shared_encoder`` and each policy's model holds the same encoder weights), and :meth:`SubPolicyLibrary.act`
encodes a step's observations once for all heads.

**Hierarchical actor.** Per agent the controller (HC) picks an option ``k`` (which sub-policy acts) whenever
its switching rule (:mod:`hrlctf.rl.switching`) says so; in between, the running sub-policy keeps acting.
The chosen sub-policy maps the agent's observation to a primitive action. The actor keeps the current
option and the rule's state per agent, resets both per episode (a new episode starts with option 0 and a
decision on its first step), and reports where decisions were made (the HC's samples for PPO).

**Fine-tuning** (``hc.finetune``, off by default): the library's networks can be unfrozen
(:meth:`SubPolicyLibrary.unfreeze`) and trained by the trainer on the steps where each acted;
:meth:`SubPolicyLibrary.act_with_stats` records the log-prob and value they need, with the same random draws
as :meth:`SubPolicyLibrary.act`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from .. import __version__
from ..game.config import ConfigError, from_dict, to_dict
from ..registration import ENV_VERSION
from .checkpoint import CheckpointError, Run, load_checkpoint, open_run, save_checkpoint
from .networks import ActorCritic, NetConfig, build_network, encoders_equal, encoders_tied, tie_encoders
from .switching import SwitchRule, uncertainty

__all__ = ["SubPolicyLibrary", "HierarchicalActor", "LIBRARY_FORMAT"]

LIBRARY_FORMAT = "hrlctf-subpolicies"


class SubPolicyLibrary:
    """Frozen sub-policies by name, all for observations of ``obs_shape`` with ``frame_stack`` frames."""

    def __init__(self, names: list[str], nets: list[ActorCritic], meta: list[dict[str, Any]],
                 obs_shape: tuple[int, int, int], frame_stack: int) -> None:
        if not names or len(names) != len(nets) or len(names) != len(meta):
            raise ValueError("a sub-policy library needs at least one sub-policy, with a network and metadata each")
        if len(set(names)) != len(names):
            raise ValueError(f"sub-policy names must be unique; got {names}")
        for name, net in zip(names, nets, strict=True):
            if tuple(net.obs_shape) != tuple(obs_shape) or net.n_actions != 5:
                raise ValueError(f"sub-policy {name!r} takes {net.obs_shape} observations and gives {net.n_actions} "
                                 f"actions; the library needs {tuple(obs_shape)} and 5")
        self.names = list(names)
        self.nets = [n.eval().requires_grad_(False) for n in nets]
        #: Whether the sub-policies share one encoder (:func:`~hrlctf.rl.networks.tie_encoders`): then
        #: :meth:`act` runs it once per step for all of them, and the file says so.
        self.shared_encoder = len(self.nets) > 1 and encoders_tied(self.nets)
        self.meta = meta
        self.obs_shape = tuple(int(x) for x in obs_shape)
        self.frame_stack = int(frame_stack)

    def __len__(self) -> int:
        return len(self.names)

    def to(self, device: torch.device | str) -> SubPolicyLibrary:
        """Move every network to ``device``."""
        self.nets = [n.to(device) for n in self.nets]
        return self

    # ------------------------------------------------------------------ building and files
    @classmethod
    def from_runs(cls, runs: dict[str, str | Path], shared_encoder: bool = False) -> SubPolicyLibrary:
        """Build from training run folders (or checkpoint files), e.g. ``{"attack": "runs/attack", ...}``.
        ``shared_encoder``: the runs were trained with one encoder (:mod:`hrlctf.rl.shared_encoder`); their
        encoder weights must be equal, and the library's networks hold them once (tied)."""
        names, nets, meta, shapes, stacks = [], [], [], set(), set()
        for name, path in runs.items():
            run = open_run(path)
            cfg = run.config
            if cfg.hc.enabled:
                raise CheckpointError(f"run {str(path)!r} trained a hierarchical controller, not a sub-policy")
            names.append(name)
            nets.append(run.network())
            shapes.add(run.obs_shape)
            stacks.add(cfg.frame_stack)
            meta.append({"run": str(path), "game": to_dict(cfg.game), "sub_reward": cfg.sub_reward,
                         "sub_reward_weight": cfg.sub_reward_weight, "net": to_dict(cfg.net),
                         "opponents": list(cfg.opponents), "steps": int(run.data["global_step"]),
                         "frame_stack": cfg.frame_stack})
        if len(shapes) != 1 or len(stacks) != 1:
            raise CheckpointError(f"the sub-policies see different observations (shapes {sorted(shapes)}, frame "
                                  f"stacks {sorted(stacks)}); train them all on one map size and frame stack")
        if shared_encoder:
            if not encoders_equal(nets):
                raise CheckpointError(f"the runs {', '.join(str(p) for p in runs.values())} have different encoder "
                                      "weights: they were not trained with one shared encoder")
            tie_encoders(nets)
        return cls(names, nets, meta, shapes.pop(), stacks.pop())

    @classmethod
    def from_run(cls, run: Run, required: bool = True) -> SubPolicyLibrary | None:
        """The sub-policy library embedded in the HC run ``run`` (see :func:`~hrlctf.rl.checkpoint.open_run`);
        None for a flat-PPO run, and for an HC run without one unless ``required`` (then :class:`CheckpointError`)."""
        if not run.config.hc.enabled:
            return None
        state = run.library_state
        if state is None:
            if required:
                raise CheckpointError(f"checkpoint {str(run.file)!r} trains an HC but holds no sub-policy library")
            return None
        return cls.from_state_dict(state, f"the sub-policy library in {str(run.file)!r}")

    def state_dict(self) -> dict[str, Any]:
        """The library as plain data (for :meth:`save` and for embedding in an HC checkpoint)."""
        return {
            "format": LIBRARY_FORMAT, "format_version": 1, "hrlctf": __version__, "env_version": ENV_VERSION,
            "names": list(self.names), "obs_shape": list(self.obs_shape), "frame_stack": self.frame_stack,
            "shared_encoder": self.shared_encoder,
            "policies": [{"net": to_dict(n.cfg), "model": n.state_dict(), "meta": m}
                         for n, m in zip(self.nets, self.meta, strict=True)],
        }

    def save(self, path: str | Path) -> Path:
        """Write the library atomically."""
        return save_checkpoint(self.state_dict(), path)

    @classmethod
    def from_state_dict(cls, data: dict[str, Any], where: str = "sub-policy library") -> SubPolicyLibrary:
        """Rebuild from :meth:`state_dict` output, refusing other formats, game versions or broken networks."""
        if not isinstance(data, dict) or data.get("format") != LIBRARY_FORMAT:
            raise CheckpointError(f"{where} is not a sub-policy library (format {data.get('format')!r})"
                                  if isinstance(data, dict) else f"{where} is not a sub-policy library")
        if data.get("format_version") != 1:
            raise CheckpointError(f"{where} has format_version {data.get('format_version')!r}; this hrlctf reads 1")
        if data.get("env_version") != ENV_VERSION:
            raise CheckpointError(f"{where} was trained on game version {data.get('env_version')!r}; this hrlctf "
                                  f"plays version {ENV_VERSION}: retrain the sub-policies")
        missing = [k for k in ("names", "obs_shape", "frame_stack", "policies") if k not in data]
        if missing:
            raise CheckpointError(f"{where} lacks {', '.join(missing)}")
        shape = tuple(int(x) for x in data["obs_shape"])
        nets = []
        for name, p in zip(data["names"], data["policies"], strict=True):
            try:
                net = build_network(from_dict(NetConfig, p["net"]), shape, 5)
                net.load_state_dict(p["model"])
            except (ConfigError, RuntimeError, KeyError) as e:
                raise CheckpointError(f"{where}: sub-policy {name!r} does not load: {e}") from None
            nets.append(net)
        if data.get("shared_encoder", False):  # each policy's model holds the encoder; tie them back into one
            if not encoders_equal(nets):
                raise CheckpointError(f"{where} says its sub-policies share an encoder but their encoder weights "
                                      "differ")
            tie_encoders(nets)
        return cls(list(data["names"]), nets, [p["meta"] for p in data["policies"]], shape, int(data["frame_stack"]))

    @classmethod
    def load(cls, path: str | Path) -> SubPolicyLibrary:
        """Read a library file written by :meth:`save`."""
        return cls.from_state_dict(load_checkpoint(path, kind=LIBRARY_FORMAT), f"sub-policy library {str(path)!r}")

    def check_compatible(self, obs_shape: tuple[int, ...], frame_stack: int) -> None:
        """Raise :class:`ConfigError` unless the controller's observations match the sub-policies'."""
        if tuple(obs_shape) != self.obs_shape or frame_stack != self.frame_stack:
            raise ConfigError(f"the sub-policies were trained on {self.obs_shape} observations with frame_stack = "
                              f"{self.frame_stack}; this game gives {tuple(obs_shape)} with frame_stack = "
                              f"{frame_stack}: use the same map size, observation settings and frame stack")

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def act(self, obs: torch.Tensor, options: torch.Tensor, gen: torch.Generator,
            deterministic: bool = False) -> torch.Tensor:
        """Primitive actions ``(B,)`` for observations ``(B, C, H, W)``, sub-policy ``options[b]`` acting."""
        return self._act(obs, options, gen, deterministic, stats=False)[0]

    @torch.no_grad()
    def act_with_stats(self, obs: torch.Tensor, options: torch.Tensor,
                       gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`act` (sampled, the same draws from ``gen``) plus what fine-tuning records per step:
        ``(actions (B,), log-prob of each action under its acting sub-policy (B,), that sub-policy's value (B,))``."""
        out, logp, value = self._act(obs, options, gen, False, stats=True)
        assert logp is not None and value is not None
        return out, logp, value

    def _act(self, obs: torch.Tensor, options: torch.Tensor, gen: torch.Generator, deterministic: bool,
             stats: bool) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        out = torch.zeros(obs.shape[0], dtype=torch.int64)
        logp = torch.zeros(obs.shape[0]) if stats else None
        values = torch.zeros(obs.shape[0]) if stats else None
        for _, idx, logits, value in self._heads(obs, options):
            logits = logits.float().cpu()
            if deterministic:
                out[idx] = logits.argmax(-1)
            else:
                out[idx] = torch.multinomial(torch.softmax(logits, -1), 1, generator=gen).squeeze(1)
            if logp is not None and values is not None:
                logp[idx] = torch.log_softmax(logits, -1).gather(1, out[idx][:, None]).squeeze(1)
                values[idx] = value.float().cpu()
        return out, logp, values

    @torch.no_grad()
    def values(self, obs: torch.Tensor, options: torch.Tensor) -> torch.Tensor:
        """The critic value ``(B,)`` of sub-policy ``options[b]`` for each observation ``obs[b]``."""
        out = torch.zeros(obs.shape[0])
        for _, idx, _, value in self._heads(obs, options):
            out[idx] = value.float().cpu()
        return out

    def _heads(self, obs: torch.Tensor, options: torch.Tensor
               ) -> list[tuple[int, torch.Tensor, torch.Tensor, torch.Tensor]]:
        """``(k, idx, logits, value)`` for each sub-policy ``k`` acting on the samples ``idx`` (those with
        ``options == k``). With a shared encoder, it encodes all of ``obs`` once and each head reads its rows."""
        groups = [(k, torch.nonzero(options == k).squeeze(1)) for k in range(len(self.nets))]
        groups = [(k, idx) for k, idx in groups if idx.numel()]
        if not groups:
            return []
        device = next(self.nets[0].parameters()).device
        if not self.shared_encoder:
            return [(k, idx, *self.nets[k](obs[idx].to(device))) for k, idx in groups]
        feat = self.nets[0].encode(obs.to(device))
        res = []
        for k, idx in groups:
            f = feat[idx.to(device)]
            res.append((k, idx, self.nets[k].actor(f).float(), self.nets[k].critic(f).float().reshape(-1)))
        return res

    def unfreeze(self) -> list[torch.nn.Parameter]:
        """Make every sub-policy's parameters trainable (for fine-tuning); returns them, sub-policy by sub-policy.
        The networks stay in eval mode (they have no dropout or batch norm) and :meth:`act` stays gradient-free."""
        params: list[torch.nn.Parameter] = []
        seen: set[int] = set()
        for net in self.nets:  # a shared encoder's parameters once
            net.requires_grad_(True)
            params += [p for p in net.parameters() if id(p) not in seen]
            seen.update(id(p) for p in net.parameters())
        return params


class HierarchicalActor:
    """The HC's per-agent option state over ``n_games`` x ``n_agents`` (flattened game-major, as the trainer)."""

    def __init__(self, library: SubPolicyLibrary, rule: SwitchRule, n_games: int, n_agents: int) -> None:
        self.library = library
        self.rule = rule
        self.n_games, self.n_agents = int(n_games), int(n_agents)
        rule.allocate(self.n_games, self.n_agents)
        self.options = torch.zeros(self.n_games * self.n_agents, dtype=torch.int64)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """New episodes in the games of ``mask`` (all when None): option 0 and the rule's episode start."""
        self.rule.reset(mask)
        if mask is None:
            self.options.zero_()
        else:
            per_agent = torch.from_numpy(np.repeat(np.asarray(mask, bool), self.n_agents))
            self.options[per_agent] = 0

    def decide(self, hc_logits: torch.Tensor, gen: torch.Generator,
               deterministic: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step of the controller: ``(options (B,), log-prob of each option under the HC (B,), starts (B,))``.

        Where the rule says switch, a new option is sampled from the HC's distribution (it may equal the old one;
        ``deterministic``: the most likely option). The rule always sees the HC's real distribution.
        """
        logp_all = torch.log_softmax(hc_logits.float(), dim=-1)
        probs = logp_all.exp()
        start = torch.from_numpy(self.rule.step(probs.view(self.n_games, self.n_agents, -1).numpy()).reshape(-1))
        if start.any():
            if deterministic:
                new = probs[start].argmax(-1)
            else:
                new = torch.multinomial(probs[start], 1, generator=gen).squeeze(1)
            self.options[start] = new
        self.last_uncertainty = uncertainty(probs.numpy())
        return self.options.clone(), logp_all.gather(1, self.options[:, None]).squeeze(1), start

    def current(self, game: int = 0) -> list[tuple[int, str]]:
        """The option each agent of game ``game`` runs now: ``(index, sub-policy name)`` per agent."""
        if not 0 <= game < self.n_games:
            raise ValueError(f"game = {game!r} is not allowed; expected 0..{self.n_games - 1}")
        ks = self.options[game * self.n_agents : (game + 1) * self.n_agents].tolist()
        return [(int(k), self.library.names[k]) for k in ks]

    def get_state(self) -> dict[str, Any]:
        """The options and the rule's state, as tensors (for checkpoints)."""
        return {"options": self.options.clone(),
                "rule": {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in self.rule.get_state().items()}}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`get_state` output."""
        self.options = state["options"].clone()
        self.rule.set_state({k: v.numpy() for k, v in state["rule"].items()})
