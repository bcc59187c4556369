"""A trained network as a player: the same ``seed / reset / act(state)`` interface as a heuristic opponent.

The player builds its own observations from the game state exactly as in training (the training
config's observation settings, canonical orientation of its team, ``frame_stack`` frames with the
first frame of an episode repeated), runs the network on every agent of its team, and returns
world-frame actions. So ``hrlctf play --blue runs/ppo-1`` and evaluation against heuristics use the
same code path as any heuristic.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..game.config import ConfigError, GameConfig
from ..game.observe import Observer, to_world_actions
from ..game.state import GameState
from .checkpoint import Run, open_run
from .checkpoint import checkpoint_file as run_checkpoint_path
from .config import TrainConfig
from .hierarchy import HierarchicalActor, SubPolicyLibrary
from .networks import ActorCritic

__all__ = ["PolicyPlayer", "TrainedPolicy", "load_policy", "load_player", "run_checkpoint_path"]


class PolicyPlayer:
    """``net`` (trained with ``train_cfg``) playing ``team`` of a batch of games of ``game_cfg``."""

    def __init__(self, net: ActorCritic, train_cfg: TrainConfig, game_cfg: GameConfig, team: int,
                 deterministic: bool = False, name: str = "policy", library: SubPolicyLibrary | None = None):
        self.net = net.eval()
        #: With a library the network is a hierarchical controller choosing among its sub-policies.
        self.library = library
        self.hier: HierarchicalActor | None = None
        self.train_cfg = train_cfg
        self.game_cfg = game_cfg
        self.team = team
        self.deterministic = deterministic
        self.name = name
        self.device = next(net.parameters()).device
        self._n = -1
        self._gen = torch.Generator().manual_seed(0)

    def seed(self, seeds: np.ndarray) -> None:
        """Seed the action sampling from the games' seeds."""
        seeds = np.asarray(seeds).astype(np.uint64).view(np.int64)  # seeds in [0, 2**64) as 64 bits
        self._gen.manual_seed(int(np.bitwise_xor.reduce(seeds * 0x9E3779B1 + 7)) & (2**62 - 1))

    def _alloc(self, state: GameState) -> None:
        self.observer = Observer.for_game(state, self.team, self.train_cfg.game)
        shape = self.observer.shape  # (A, C, H, W)
        k = self.train_cfg.frame_stack
        want = tuple(self.net.obs_shape)
        got = (shape[1] * k, *shape[2:])
        if got != want:
            raise ConfigError(f"this game gives the policy {got} observations but it was trained on {want}: "
                              "play it on a map of the size and unit types it was trained for")
        self._n = state.n_games
        self._ring = np.zeros((k, *self.observer.out.shape), np.uint8)
        self._head = 0
        self._episode = np.full(state.n_games, -1, np.int64)
        if self.library is not None:
            self.hier = HierarchicalActor(self.library, self.train_cfg.hc.rule(), state.n_games, shape[0])

    def reset(self, state: GameState, mask: np.ndarray | None = None) -> None:
        """Games in ``mask`` start a new episode (detected from ``state.episode`` too)."""
        if self._n != state.n_games:
            self._alloc(state)
        if mask is not None:
            self._episode[np.asarray(mask, np.bool_)] = -1

    def current_options(self, game: int = 0) -> list[tuple[int, str]] | None:
        """An HC's current sub-policy per unit of its team in game ``game`` (team unit order), as
        ``(option index, name)``; None for a flat policy or before the player's first :meth:`act`."""
        return None if self.hier is None else self.hier.current(game)

    def get_state(self) -> dict[str, Any]:
        """What the player carries from step to step, as numpy arrays and ints (checkpointable with
        ``weights_only``): the sampling generator, and once it has played, the frame ring and its head, the
        episode ids, the observer's buffers and an HC's options and switching-rule state. ``{"n": -1, ...}``
        before its first use."""
        st: dict[str, Any] = {"n": int(self._n), "gen": self._gen.get_state().numpy().copy()}
        if self._n < 0:
            return st
        ob = self.observer
        buffers = {k: getattr(ob, k).copy() for k in ("frames", "seen", "prev_pos", "prev_alive")}
        if ob.out is not ob.frames:
            buffers["out"] = ob.out.copy()
        st.update(head=int(self._head), ring=self._ring.copy(), episode=self._episode.copy(), observer=buffers)
        if self.hier is not None:
            h = self.hier.get_state()
            st["hier"] = {"options": h["options"].numpy().copy(),
                          "rule": {k: v.numpy().copy() for k, v in h["rule"].items()}}
        return st

    def set_state(self, saved: dict[str, Any], state: GameState) -> None:
        """Restore :meth:`get_state` output for the batch of games ``state``."""
        if "gen" in saved:
            self._gen.set_state(torch.from_numpy(np.array(saved["gen"], np.uint8)))
        if int(saved["n"]) < 0:
            self._n = -1  # allocates afresh at its next use
            return
        if int(saved["n"]) != state.n_games:
            raise ValueError(f"the player state is for {saved['n']} games, this batch has {state.n_games}")
        self._alloc(state)
        self._ring[...] = saved["ring"]
        self._head = int(saved["head"])
        self._episode[...] = saved["episode"]
        for k, v in saved["observer"].items():
            getattr(self.observer, k)[...] = v
        if self.hier is not None:
            h = saved["hier"]
            self.hier.set_state({"options": torch.from_numpy(np.array(h["options"], np.int64)),
                                 "rule": {k: torch.from_numpy(np.array(v)) for k, v in h["rule"].items()}})

    @torch.no_grad()
    def act(self, state: GameState) -> np.ndarray:
        """World-frame actions (N, team units) int8 for the current state."""
        if self._n != state.n_games:
            self._alloc(state)
        new = self._episode != state.episode
        frames = self.observer.observe(state, new if (~new).any() else None)
        k = self.train_cfg.frame_stack
        self._head = (self._head + 1) % k
        self._ring[self._head] = frames
        if new.any():
            self._ring[:, new] = frames[new][None]
            self._episode[new] = state.episode[new]
            if self.hier is not None:
                self.hier.reset(new)
        order = [(self._head + 1 + j) % k for j in range(k)]
        stacked = np.concatenate([self._ring[j] for j in order], axis=2)  # (N, A, k*C, H, W)
        n, a = stacked.shape[:2]
        x = torch.from_numpy(stacked.reshape(n * a, *stacked.shape[2:])).to(self.device)
        logits, _ = self.net(x)
        logits = logits.float().cpu()
        if self.hier is not None:  # options where the switching rule says so, then the sub-policies act
            options, _, _ = self.hier.decide(logits, self._gen, self.deterministic)
            act = self.hier.library.act(x.cpu(), options, self._gen, self.train_cfg.hc.deterministic_subpolicies)
        elif self.deterministic:
            act = logits.argmax(-1)
        else:
            act = torch.multinomial(torch.softmax(logits, -1), 1, generator=self._gen).squeeze(1)
        canon = act.view(n, a).numpy().astype(np.int8)
        return np.ascontiguousarray(to_world_actions(canon, self.team), dtype=np.int8)


class TrainedPolicy:
    """An opened run's network (and an HC's sub-policy library) on ``device``, ready to make players: every
    :meth:`player` shares them, so a run is read once however many games, sides or opponents it plays."""

    def __init__(self, run: Run, device: str = "cpu") -> None:
        self.run = run
        self.net = run.network(device)
        self.library = SubPolicyLibrary.from_run(run)
        if self.library is not None:
            self.library.to(device)

    @property
    def train_cfg(self) -> TrainConfig:
        """The training config of the run."""
        return self.run.config

    def player(self, game_cfg: GameConfig | None, team: int, deterministic: bool = False) -> PolicyPlayer:
        """A fresh :class:`PolicyPlayer` for ``team`` of ``game_cfg`` (None: the training game)."""
        cfg = self.run.config
        return PolicyPlayer(self.net, cfg, game_cfg if game_cfg is not None else cfg.game, team, deterministic,
                            name=str(self.run.path), library=self.library)


def load_policy(path: str | Path, device: str = "cpu") -> TrainedPolicy:
    """The trained policy of a run folder, checkpoint file or exported policy file (see
    :func:`~hrlctf.rl.checkpoint.open_run`)."""
    return TrainedPolicy(open_run(path), device)


def load_player(path: str | Path, game_cfg: GameConfig | None, team: int, deterministic: bool = False,
                device: str = "cpu") -> PolicyPlayer:
    """A :class:`PolicyPlayer` from a run folder or checkpoint file (``game_cfg`` None: the training game)."""
    return load_policy(path, device).player(game_cfg, team, deterministic)
