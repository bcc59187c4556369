"""The defend-then-attack teams: ``defend-astar``, ``defend-raid``, ``guard-raid`` and ``watch-raid``."""

from __future__ import annotations

from typing import Any

import numpy as np

from ...game.config import GameConfig
from ...game.rng import OPPONENT_STREAM
from ...game.state import GameState
from .astar import AStarOpponent
from .base import Opponent
from .defend import DefendOpponent
from .raid import RaidOpponent


class DefendThenAttackOpponent(Opponent):
    """Holds, then attacks: ``defend`` while an enemy ground unit stands in the own territory or for the first
    :attr:`hold_steps` steps of an episode, ``astar`` otherwise (every unit switches together, per game).
    :class:`DefendThenRaidOpponent` raids instead of A*. With ``sit`` the defence puts one defender on the own
    flag (the living ground unit nearest it, :meth:`DefendOpponent.sitter`; the guard cells then go to the
    nearest defenders); once it attacks, every unit attacks.

    A* rushes the flag within 20 steps, so a team that attacks at once loses to it, while one that only defends
    never wins: hence the hold. Reads enemy positions only where the team sees them (``cfg.obs.full`` False), like
    its members. The members draw from their own streams (``OPPONENT_STREAM + 11`` and ``+ 12``). ``hold_steps``
    (default 20): the steps at the start of an episode during which the team defends whatever it sees. The win
    rates of this team and the ones built on it: ``docs/performance.md``, "Heuristic opponents".
    """

    random_only_on_ties = True
    name = "defend-astar"
    #: how the defend member assigns guard cells (:class:`DefendOpponent`)
    assign = "index"
    #: whether the defence puts one defender on the own flag (:class:`DefendOpponent` ``sit``)
    sit = False

    def __init__(self, cfg: GameConfig, team: int, parallel: bool | None = None, hold_steps: int = 20,
                 sit: bool | None = None) -> None:
        super().__init__(cfg, team, parallel)
        if not isinstance(hold_steps, int) or isinstance(hold_steps, bool) or hold_steps < 0:
            raise ValueError(f"hold_steps = {hold_steps!r} is not allowed; expected an integer >= 0")
        if sit is not None and not isinstance(sit, bool):
            raise ValueError(f"sit = {sit!r} is not allowed; expected true or false")
        self.hold_steps = hold_steps
        if sit is not None:
            self.sit = sit
        self.defend = DefendOpponent(cfg, team, parallel=parallel, assign="nearest" if self.sit else self.assign,
                                     sit=self.sit)
        self.attack = self._attacker(cfg, team, parallel)
        self.defend._stream = OPPONENT_STREAM + 11
        self.attack._stream = OPPONENT_STREAM + 12

    def _attacker(self, cfg: GameConfig, team: int, parallel: bool | None) -> Opponent:
        return AStarOpponent(cfg, team, parallel=parallel)

    def break_ties(self, ties: str) -> Opponent:
        """Set :attr:`ties` for this team and both members (:meth:`Opponent.break_ties`)."""
        super().break_ties(ties)
        self.defend.break_ties(ties)
        self.attack.break_ties(ties)
        return self

    def seed(self, seeds: np.ndarray) -> None:
        """Seed both members' streams from the per-game ``seeds``."""
        super().seed(seeds)
        self.defend.seed(seeds)
        self.attack.seed(seeds)

    def get_state(self) -> dict[str, Any]:
        """Its own state and both members' states."""
        out = super().get_state()
        out["members"] = [self.defend.get_state(), self.attack.get_state()]
        return out

    def _check_state(self, state: Any, where: str = "opponent") -> None:
        super()._check_state(state, where)
        members = state.get("members")
        if not isinstance(members, list) or len(members) != 2:
            raise ValueError(f"{where} mismatch: the state holds no member states for {self.name}")
        self.defend._check_state(members[0], f"{where} member defend")
        self.attack._check_state(members[1], f"{where} member {self.attack.name}")

    def _apply_state(self, state: dict[str, Any]) -> None:
        super()._apply_state(state)
        self.defend._apply_state(state["members"][0])
        self.attack._apply_state(state["members"][1])

    def _prepare(self, state: GameState, force: np.ndarray | None) -> None:
        super()._prepare(state, force)
        self.defend._prepare(state, force)
        self.attack._prepare(state, force)

    def seen_enemies(self, state: GameState) -> tuple[np.ndarray, np.ndarray]:
        """The enemy ground units: (N, E, 2) positions and (N, E) whether each is alive and seen by the team."""
        lay = state.layout
        enemies = lay.team_units(1 - self.team)
        enemies = enemies[~lay.is_air[enemies]]
        pos = state.pos[:, enemies].astype(np.intp)
        ok = state.alive[:, enemies].copy()
        if enemies.size and not self.full:
            games = np.arange(state.n_games)[:, None]
            ok &= self.defend._visibility(state)[games, pos[..., 0], pos[..., 1]] > 0
        return pos, ok

    def intruded(self, state: GameState, seen: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """(N,) whether a living enemy ground unit the team sees stands in its territory (``seen``: what
        :meth:`seen_enemies` gives for ``state``, to reuse it)."""
        pos, ok = self.seen_enemies(state) if seen is None else seen
        games = np.arange(state.n_games)[:, None]
        return ((state.territory[games, pos[..., 0], pos[..., 1]] == self.team) & ok).any(axis=1)

    def holding(self, state: GameState) -> np.ndarray:
        """(N,) whether each game's team defends this step: in its first :attr:`hold_steps` steps, or while a
        living enemy ground unit it sees stands in its territory."""
        return (np.asarray(state.t) < self.hold_steps) | self.intruded(state)

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        hold = self.holding(state)
        self.defend._act(state, active & hold, out)
        self.attack._act(state, active & ~hold, out)


class DefendThenRaidOpponent(DefendThenAttackOpponent):
    """``defend-astar``'s hold rule, with guard cells assigned to the nearest defenders every step (``defend``
    with ``assign = "nearest"``) and a :class:`RaidOpponent` (around the enemy's defenders, ``margin`` 2)
    instead of A* once it attacks: a teacher (:mod:`hrlctf.rl.teacher`) whose every decision but the hold rule's
    step count follows from the board (which ``game.obs.clock`` shows too).
    """

    name = "defend-raid"
    assign = "nearest"

    def _attacker(self, cfg: GameConfig, team: int, parallel: bool | None) -> Opponent:
        return RaidOpponent(cfg, team, parallel=parallel)


class GuardThenRaidOpponent(DefendThenRaidOpponent):
    """``defend-raid`` whose defence puts a sitter on the own flag (``sit``): while it holds, the defender
    nearest the flag stands on it, so no enemy can capture while it lives, and the others guard and chase;
    once it attacks, all four raid. It holds off A*'s rush better than ``defend-raid`` (``docs/performance.md``,
    "Heuristic opponents")."""

    name = "guard-raid"
    sit = True
    has_sitter = True

    def sitting(self, state: GameState) -> np.ndarray:
        """(N,) whether each game's team has a defender sitting on (or walking to) its own flag this step:
        while it holds."""
        return self.holding(state)

    def sitters(self, state: GameState) -> np.ndarray:
        """(N, team units) the defender that sits on the own flag this step (:meth:`DefendOpponent.sitter`, in
        the games that are :meth:`sitting`): True for at most one unit per game. Call after :meth:`act` in the
        same step."""
        out = np.zeros((state.n_games, len(self.units)), np.bool_)
        s = self.defend.sitter(state)
        games = np.flatnonzero(self.sitting(state) & (s >= 0))
        out[games, s[games]] = True
        return out


class WatchThenRaidOpponent(GuardThenRaidOpponent):
    """``guard-raid`` that holds only when an attack comes: the defender nearest the own flag sits on it for the
    first :attr:`sit_steps` steps (default 30), and the team defends during its first :attr:`hold_steps` steps
    (default 20) only while it sees an enemy ground unit within :attr:`watch_radius` (default 16, Manhattan) of
    the own flag that is not walking the border, and at any time while one stands in the own territory; every
    other unit raids. From step :attr:`band_after` (default 6) on, an enemy standing in its own territory within
    :attr:`band` (default 2, Chebyshev) of the own territory is taken for a border guard, not an attacker
    (``patrol`` walks that band; an attacker crossing it stands in the own territory a step later). Through its
    first :attr:`guard_steps` steps (default 30) the defenders do not chase intruders: each holds its guard cell
    next to the flag (``defend``'s ``chase_after``), so a rush meets the sitter with its guards beside it.

    Every defend-first team above pays for its hold against enemies that never come: A* rushes the flag within
    20 steps, patrol and random stay home; this one holds only when an attack comes. Its rule reads one board
    and the step count, so a policy that sees ``game.obs.clock`` can follow it (:mod:`hrlctf.rl.teacher`). Its
    win rates, and what its sitter's guards and the band rule changed: ``docs/performance.md``, "Heuristic opponents".
    """

    name = "watch-raid"

    def __init__(self, cfg: GameConfig, team: int, parallel: bool | None = None, hold_steps: int = 20,
                 sit_steps: int = 30, watch_radius: int = 16, band: int = 2, band_after: int = 6,
                 guard_steps: int = 30) -> None:
        super().__init__(cfg, team, parallel, hold_steps=hold_steps)
        for key, v in (("sit_steps", sit_steps), ("watch_radius", watch_radius), ("band", band),
                       ("band_after", band_after), ("guard_steps", guard_steps)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"{key} = {v!r} is not allowed; expected an integer >= 0")
        self.guard_steps = guard_steps
        self.defend.chase_after = guard_steps
        self.sit_steps = sit_steps
        self.watch_radius = watch_radius
        self.band = band
        self.band_after = band_after

    def guarding_border(self, state: GameState, pos: np.ndarray) -> np.ndarray:
        """(N, E) whether each enemy at ``pos`` (N, E, 2) stands in its own territory within :attr:`band`
        (Chebyshev) of a cell of the own territory, from step :attr:`band_after` on."""
        terr = state.territory
        n, h, w = terr.shape
        games = np.arange(n)[:, None]
        near = np.zeros(pos.shape[:2], np.bool_)
        for dr in range(-self.band, self.band + 1):
            rr = pos[..., 0] + dr
            for dc in range(-self.band, self.band + 1):
                cc = pos[..., 1] + dc
                ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
                near |= ok & (terr[games, np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1)] == self.team)
        away = terr[games, pos[..., 0], pos[..., 1]] == 1 - self.team
        return near & away & (np.asarray(state.t)[:, None] >= self.band_after)

    def watched(self, state: GameState, seen: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """(N,) whether an enemy ground unit the team sees stands within :attr:`watch_radius` of the own flag
        and is not :meth:`guarding_border` (``seen`` as for :meth:`intruded`)."""
        pos, ok = self.seen_enemies(state) if seen is None else seen
        flag = state.flags[:, self.team].astype(np.intp)
        d = np.abs(pos - flag[:, None, :]).sum(axis=-1)
        return ((d <= self.watch_radius) & ok & ~self.guarding_border(state, pos)).any(axis=1)

    def holding(self, state: GameState) -> np.ndarray:
        """(N,) whether each game's whole team defends this step: in its first :attr:`hold_steps` steps while an
        enemy is :meth:`watched`, or while one stands in the own territory."""
        early = np.asarray(state.t) < self.hold_steps
        seen = self.seen_enemies(state)  # the team's visibility, computed once for both tests
        return (early & self.watched(state, seen)) | self.intruded(state, seen)

    def sitting(self, state: GameState) -> np.ndarray:
        """(N,) whether each game's team has a sitter this step: in its first :attr:`sit_steps` steps, and
        while it holds."""
        return self.holding(state) | (np.asarray(state.t) < self.sit_steps)

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        hold = self.holding(state)
        # games where only the sitter defends: both members act, the sitter takes the defence's action
        mixed = active & ~hold & (np.asarray(state.t) < self.sit_steps)
        self.defend._act(state, active & (hold | mixed), out)
        sitter_moves = out.copy()
        self.attack._act(state, active & ~hold, out)
        games = np.flatnonzero(mixed)
        if games.size:
            s = self.defend.sitter(state)[games]
            keep = s >= 0
            out[games[keep], s[keep]] = sitter_moves[games[keep], s[keep]]
