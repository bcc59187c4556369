"""Self-play against frozen past checkpoints of the learner (``TrainConfig.self_play``).

A run with ``self_play.weight > 0`` keeps a pool of frozen snapshots of its own network: the initial network
first, then one after every ``snapshot_every`` iterations, the ``pool_size`` most recent kept. Its env plays a
:class:`~hrlctf.envs.opponents.SamplerOpponent` whose members are the heuristics of ``TrainConfig.opponents``
(their weights scaled by ``1 - weight``) and one :class:`SnapshotOpponent` (weight ``weight``, named ``self``):
per game per episode the sampler picks a member, and the snapshot opponent picks a snapshot uniformly from the
pool (from the game's own random stream). A game keeps its snapshot to the end of the episode, even when newer
snapshots push it out of the pool meanwhile.

The snapshot opponent is a heuristic opponent to the env (same ``seed / reset / act`` interface, state in
``get_state``), so the env and the per-opponent log (``win_self``) need nothing new. It plays through a
:class:`~hrlctf.rl.policy.PolicyPlayer` (the other team's canonical view, frame stacking, an HC over the run's
own sub-policy library) whose network is a dispatcher: per step one batched forward per snapshot in use, over
the rows of the games that snapshot plays; the other games are not computed.

Checkpoints hold the pool (:meth:`SelfPlay.state_dict`: tags and CPU state dicts, tensors only) next to the env
state (which holds each game's snapshot, the snapshot draws' random streams and the player's frames and
sampling generator), so a resumed run continues exactly.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch
from numba import njit

from ..envs.opponents import Opponent, SamplerOpponent, make_opponent
from ..game.rng import randint
from ..game.state import GameState
from .checkpoint import CheckpointError
from .config import TrainConfig
from .hierarchy import SubPolicyLibrary
from .networks import ActorCritic
from .policy import PolicyPlayer

__all__ = ["SELF_NAME", "SnapshotPool", "SnapshotOpponent", "SelfPlay"]

#: The name under which snapshot games are reported (``info["final_opponent"]``, the ``win_self`` log column).
SELF_NAME = "self"


@njit(cache=True)
def _draw_snapshots(mask, rng, k, out):
    """Draw a pool index in ``0..k-1`` per game in ``mask`` from the game's stream."""
    for i in range(mask.shape[0]):
        if mask[i]:
            out[i] = randint(rng, i, k)


class SnapshotPool:
    """The ``size`` most recent frozen snapshots of a network, by tag (the iteration each was taken after).

    A snapshot is a deep copy of the network's state dict on the CPU (what checkpoints hold) and a frozen copy of
    the network built from it on the network's device (what plays). :attr:`tags` lists the pooled snapshots,
    oldest first. A snapshot pushed out of the pool stays playable (:meth:`net`) until :meth:`prune` learns that
    no game plays it any more.
    """

    def __init__(self, size: int) -> None:
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise ValueError(f"size = {size!r} is not allowed; expected an integer >= 1")
        self.size = size
        #: Tags of the pooled snapshots, oldest first (at most :attr:`size`).
        self.tags: list[int] = []
        self._weights: dict[int, dict[str, torch.Tensor]] = {}
        self._nets: dict[int, ActorCritic] = {}
        self._template: ActorCritic | None = None

    def __len__(self) -> int:
        return len(self.tags)

    @property
    def kept(self) -> list[int]:
        """Tags of every playable snapshot: the pool and those still played since they left it."""
        return sorted(self._nets)

    def add(self, net: ActorCritic, tag: int) -> None:
        """Snapshot ``net`` now under ``tag`` (newest); the oldest leaves the pool when it is full."""
        tag = int(tag)
        if tag in self._nets:
            raise ValueError(f"the snapshot pool already holds a snapshot tagged {tag}")
        if self._template is None:
            self._template = _frozen_copy(net)
        weights = {k: v.detach().to("cpu", copy=True) for k, v in net.state_dict().items()}
        self._store(tag, weights)
        self.tags.append(tag)
        del self.tags[:-self.size]

    def net(self, tag: int) -> ActorCritic:
        """The frozen network of snapshot ``tag``."""
        try:
            return self._nets[int(tag)]
        except KeyError:
            raise ValueError(f"no snapshot tagged {tag}; the pool keeps {self.kept}") from None

    def prune(self, in_use: set[int]) -> None:
        """Drop the snapshots that left the pool and are not in ``in_use``."""
        for tag in [t for t in self._nets if t not in self.tags and t not in in_use]:
            del self._nets[tag], self._weights[tag]

    @property
    def obs_shape(self) -> tuple[int, int, int]:
        """Observation shape ``(C, H, W)`` the snapshots take."""
        return self._need_template().obs_shape

    @property
    def n_actions(self) -> int:
        """Number of outputs of the snapshots' actor (5 moves, or the options of an HC)."""
        return int(self._need_template().n_actions)

    def state_dict(self) -> dict[str, Any]:
        """The pool as plain data for a checkpoint: ``size``, ``tags`` and every kept snapshot's CPU state dict."""
        return {"size": self.size, "tags": list(self.tags),
                "snapshots": {str(t): dict(w) for t, w in sorted(self._weights.items())}}

    def load_state_dict(self, data: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output (needs one snapshot added first, for the architecture);
        :class:`CheckpointError` naming the problem if it does not fit, leaving the pool unchanged."""
        template = self._need_template()
        if not isinstance(data, dict) or not {"size", "tags", "snapshots"} <= set(data):
            raise CheckpointError("the checkpoint's self-play pool lacks size / tags / snapshots")
        if int(data["size"]) != self.size:
            raise CheckpointError(f"the checkpoint's self-play pool keeps {data['size']} snapshots; this config "
                                  f"keeps self_play.pool_size = {self.size}")
        snaps = {int(t): w for t, w in data["snapshots"].items()}
        tags = [int(t) for t in data["tags"]]
        missing = [t for t in tags if t not in snaps]
        if missing or len(tags) > self.size:
            raise CheckpointError(f"the checkpoint's self-play pool lists snapshots {tags} but holds {sorted(snaps)}")
        nets = {}
        for t, w in snaps.items():
            net = copy.deepcopy(template)
            try:
                net.load_state_dict(w)
            except RuntimeError as e:
                raise CheckpointError(f"self-play snapshot {t} of the checkpoint does not fit this network: "
                                      f"{str(e).splitlines()[0]}") from None
            nets[t] = net
        self.tags = tags
        self._weights = {t: {k: v.detach().cpu().clone() for k, v in w.items()} for t, w in snaps.items()}
        self._nets = nets

    def _store(self, tag: int, weights: dict[str, torch.Tensor]) -> None:
        net = copy.deepcopy(self._need_template())
        net.load_state_dict(weights)
        self._weights[tag] = weights
        self._nets[tag] = net

    def _need_template(self) -> ActorCritic:
        if self._template is None:
            raise RuntimeError("the snapshot pool is empty: add the initial network first")
        return self._template


def _frozen_copy(net: ActorCritic) -> ActorCritic:
    """A copy of ``net`` on its device in eval mode, without gradients (draws nothing from torch's RNG)."""
    out = copy.deepcopy(net)
    for p in out.parameters():
        p.grad = None
    return out.eval().requires_grad_(False)


class _SnapshotDispatch(torch.nn.Module):
    """The network a :class:`SnapshotOpponent`'s player runs: each game's rows go through that game's snapshot.

    :attr:`games` (N,) holds the tag of the snapshot playing each game this step, -1 where none does; those rows
    get zero logits and are never computed. Input rows are game-major (``game * agents + agent``), as the player
    builds them.
    """

    def __init__(self, pool: SnapshotPool) -> None:
        super().__init__()
        self.pool = pool
        self.games = np.zeros(0, np.int64)

    @property
    def obs_shape(self) -> tuple[int, int, int]:
        """Observation shape ``(C, H, W)`` of one agent (the snapshots')."""
        return self.pool.obs_shape

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits ``(B, n_actions)`` and zero values ``(B,)`` for the stacked observations ``x`` of all games."""
        n = self.games.shape[0]
        if n == 0 or x.shape[0] % n:
            raise RuntimeError(f"{x.shape[0]} observation rows do not split over {n} games")
        rows = np.repeat(self.games, x.shape[0] // n)
        logits = torch.zeros((x.shape[0], self.pool.n_actions), device=x.device)
        for tag in np.unique(rows[rows >= 0]).tolist():
            idx = torch.from_numpy(np.flatnonzero(rows == tag)).to(x.device)
            out, _ = self.pool.net(tag)(x.index_select(0, idx))
            logits[idx] = out.float()
        return logits, torch.zeros(x.shape[0], device=x.device)


class SnapshotOpponent(Opponent):
    """Plays ``team`` with frozen snapshots of a network from ``pool``, one drawn per game per episode.

    ``train_cfg`` is the training config the network learns under (observation settings, frame stack, HC
    switching rule); ``library``: the sub-policy library when the network is a hierarchical controller (set it,
    and add a first snapshot to ``pool``, before the first ``seed`` / ``reset``). :attr:`current` (N,) holds the
    tag of each game's snapshot in its current episode (-1 before the first). Meant as a member of a
    :class:`~hrlctf.envs.opponents.SamplerOpponent`, which asks it to act only in the games it plays.
    """

    name = SELF_NAME

    def __init__(self, train_cfg: TrainConfig, team: int, pool: SnapshotPool,
                 library: SubPolicyLibrary | None = None, deterministic: bool = False,
                 parallel: bool | None = None) -> None:
        super().__init__(train_cfg.game, team, parallel)
        self.train_cfg = train_cfg
        self.pool = pool
        self.library = library
        self.deterministic = bool(deterministic)
        self.current = np.full(0, -1, np.int64)
        self._dispatch = _SnapshotDispatch(pool)
        self._player: PolicyPlayer | None = None
        self._saved_player: dict[str, Any] | None = None  # restored at the next call that brings a GameState

    def __repr__(self) -> str:
        return f"SnapshotOpponent(team={self.team}, pool={self.pool.tags})"

    @property
    def player(self) -> PolicyPlayer:
        """The :class:`PolicyPlayer` building the observations (created on first use)."""
        if self._player is None:
            if not len(self.pool):
                raise RuntimeError("the snapshot pool is empty: add the initial network before the first reset")
            p = PolicyPlayer(self.pool.net(self.pool.tags[-1]), self.train_cfg, self.train_cfg.game, self.team,
                             self.deterministic, name=SELF_NAME, library=self.library)
            p.net = self._dispatch  # every game through its own snapshot
            self._player = p
        return self._player

    def seed(self, seeds: np.ndarray) -> None:
        """Seed the per-game snapshot draws and the player's action sampling from the games' seeds."""
        super().seed(seeds)
        self.player.seed(np.asarray(seeds))

    # ------------------------------------------------------------------ machinery
    def _alloc(self, n: int, h: int, w: int) -> None:
        self.current = np.full(n, -1, np.int64)

    def _prepare(self, state: GameState, force: np.ndarray | None) -> None:
        if self._saved_player is not None:
            self._restore_player(state)
        super()._prepare(state, force)

    def _on_episode(self, state: GameState, new: np.ndarray) -> None:
        tags = np.asarray(self.pool.tags, np.int64)
        idx = np.zeros(state.n_games, np.int64)
        _draw_snapshots(new, self.rng, len(tags), idx)
        self.current[new] = tags[idx[new]]
        self.player.reset(state, new)
        self.pool.prune(set(self.current.tolist()))

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        self._dispatch.games = np.where(active, self.current, -1)
        acts = self.player.act(state)
        out[active] = acts[active]

    # ------------------------------------------------------------------ checkpointing
    def get_state(self) -> dict[str, Any]:
        """The base opponent state (draw streams, :attr:`current`) plus the player's frames and generator."""
        out = super().get_state()
        out["player"] = self._player_state()
        return out

    def _player_state(self) -> dict[str, Any]:
        if self._saved_player is not None:
            return copy.deepcopy(self._saved_player)
        return self._player.get_state() if self._player is not None else {"n": -1}

    def _check_state(self, state: Any, where: str = "opponent") -> None:
        super()._check_state(state, where)
        pl = state.get("player")
        if not isinstance(pl, dict) or "n" not in pl:
            raise ValueError(f"{where} mismatch: the state holds no snapshot player state")
        if int(pl["n"]) >= 0 and not {"gen", "head", "ring", "episode", "observer"} <= set(pl):
            raise ValueError(f"{where} mismatch: the snapshot player state is incomplete")
        hc = self.library is not None
        if int(pl["n"]) >= 0 and ("hier" in pl) != hc:
            raise ValueError(f"{where} mismatch: the state's snapshots {'are' if 'hier' in pl else 'are not'} "
                             f"hierarchical controllers, this opponent's {'are' if hc else 'are not'}")
        cur = state["arrays"].get("current")
        if cur is not None:
            lost = sorted({int(t) for t in cur.tolist() if t >= 0} - set(self.pool.kept))
            if lost:
                raise ValueError(f"{where} mismatch: the state's games play snapshots {lost}, which the pool "
                                 f"does not keep ({self.pool.kept}); restore the pool first")

    def _apply_state(self, state: dict[str, Any]) -> None:
        super()._apply_state(state)
        self._saved_player = copy.deepcopy(state["player"])

    def _restore_player(self, state: GameState) -> None:
        saved, self._saved_player = self._saved_player, None
        assert saved is not None
        self.player.set_state(saved, state)


class SelfPlay:
    """Self-play for one training run (``cfg.self_play`` enabled): the pool, its opponent and the schedule.

    :attr:`env_opponent` is the opponent the run's env plays (the heuristics of ``cfg.opponents`` and the
    snapshot opponent, sampled per game per episode with weights ``(1 - weight) * heuristic weight`` and
    ``weight``; only the snapshots at ``weight = 1``). Call :meth:`start` with the initial network (and the HC's
    library) before the env's first reset, and :meth:`after_iteration` after every training iteration.
    """

    def __init__(self, cfg: TrainConfig, team: int) -> None:
        sp = cfg.self_play
        if not sp.enabled:
            raise ValueError("self_play.weight = 0: self-play is off")
        self.cfg = sp
        self.pool = SnapshotPool(sp.pool_size)
        self.opponent = SnapshotOpponent(cfg, team, self.pool, deterministic=sp.deterministic)
        members: list[Opponent] = [self.opponent]
        weights = [1.0]
        if sp.weight < 1.0:
            heuristics = make_opponent(list(cfg.opponents), cfg.game, team)
            assert isinstance(heuristics, SamplerOpponent)
            members = [*heuristics.members, self.opponent]
            weights = [*(heuristics.weights * (1.0 - sp.weight)).tolist(), sp.weight]
        self.env_opponent = SamplerOpponent(cfg.game, team, members, weights=weights)

    def start(self, net: ActorCritic, library: SubPolicyLibrary | None = None) -> None:
        """The initial network becomes snapshot 0; ``library``: the HC's sub-policies (None: flat PPO)."""
        self.opponent.library = library
        self.pool.add(net, 0)

    def after_iteration(self, net: ActorCritic, iteration: int) -> bool:
        """Snapshot ``net`` when ``iteration`` is a multiple of ``snapshot_every``; whether it did."""
        if iteration % self.cfg.snapshot_every:
            return False
        self.pool.add(net, iteration)
        return True

    def state_dict(self) -> dict[str, Any]:
        """The snapshot pool for a checkpoint (tensors, numbers, strings, lists and dicts only)."""
        return self.pool.state_dict()

    def load_state_dict(self, data: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output (before the env state, which refers to its snapshots)."""
        self.pool.load_state_dict(data)
