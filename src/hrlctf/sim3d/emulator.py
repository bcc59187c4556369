"""The CTF emulator (thesis §3.4.4, Figure 3.15): GPS fixes in, the 2D game's own rules out.

The emulator keeps the game's :class:`~hrlctf.game.state.GameState` (one game) and updates it from the
robots' GPS fixes: each fix is converted from latitude/longitude to field metres and *localised* onto the
grid. A robot keeps its cell until its fix lies at least ``sim.localisation_margin`` of a cell inside
another cell that it may hold under the 2D rules (on the map, not an obstacle for a ground robot, not the
cell of another alive unit of its layer), so GPS noise at a cell edge does not make it flicker and no two
units ever share a cell of one layer.

The interaction (combat, eq. 3.1, then capture) is :func:`hrlctf.game.engine.interact`, run on the
localised state; the end of the game (capture, elimination, step limit) and the rewards are
:func:`hrlctf.game.engine.finish_step`, the engine's own end-of-step phase, never a copy of the rules.
Robots that die are sent a :class:`~hrlctf.sim3d.messages.Disable`. Observations of a team are the 2D
game's (:class:`hrlctf.game.observe.Observer`).

One decision of the planner is one step of the 2D game: :meth:`CTFEmulator.end_decision` closes it (its
rewards sum what happened during the decision, the step counter advances, the step limit is checked)
and returns the step's :class:`~hrlctf.game.state.StepResult`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..game.engine import Engine, finish_step, interact
from ..game.observe import Observer
from ..game.state import REASONS, GameState, StepResult
from .config import SimConfig
from .messages import Disable, GameEvent, GpsFix, Outcome
from .world import FieldGrid

__all__ = ["CTFEmulator"]


class CTFEmulator:
    """The game of one 3D match.

    ``engine``: the 2D engine of the game's config (its rules and reward weights); ``state``: the game's
    initial state (one game, e.g. ``engine.new_state(1, seeds=seed)``; copied); ``names``: the robot of each
    unit; ``grid``: the field geometry.
    """

    def __init__(self, engine: Engine, state: GameState, grid: FieldGrid, names: list[str],
                 sim: SimConfig | None = None):
        if state.n_games != 1:
            raise ValueError(f"the emulator plays one game; the state holds {state.n_games}")
        if (grid.height, grid.width) != state.shape:
            raise ValueError(f"the field grid is {grid.height}x{grid.width} but the map is "
                             f"{state.shape[0]}x{state.shape[1]}")
        if len(names) != state.layout.n_units:
            raise ValueError(f"{len(names)} robot names for {state.layout.n_units} units")
        self.engine = engine
        self.cfg = engine.cfg
        self.sim = sim if sim is not None else grid.sim
        self.grid = grid
        self.names = list(names)
        self._index = {n: k for k, n in enumerate(self.names)}
        self.state = state.copy()
        self.state.done[:] = False
        lay = self.state.layout
        self._team = lay.team
        self._air = lay.is_air
        self.events: list[GameEvent] = []
        self.kills = [0, 0]
        self.interactions = 0
        self._xy = np.full((lay.n_units, 2), np.nan)
        self._hist: dict[int, list[tuple[float, float]]] = {}
        u = lay.n_units
        self._acc = StepResult.empty(1, u)  # what happened during the current decision
        self._changed_since_interaction = False
        self._interacted_this_decision = False
        self.time = 0.0

    # ---------------------------------------------------------------- queries
    @property
    def done(self) -> bool:
        """Whether the game is over."""
        return bool(self.state.done[0])

    @property
    def cells(self) -> np.ndarray:
        """(U, 2) the grid cell of every unit (dead ones where they died)."""
        return self.state.pos[0].copy()

    @property
    def alive(self) -> np.ndarray:
        """(U,) which units are alive."""
        return self.state.alive[0].copy()

    def observer(self, team: int, **kw) -> Observer:
        """A 2D :class:`~hrlctf.game.observe.Observer` of ``team`` over this game (``cfg.obs`` settings unless
        overridden in ``kw``)."""
        return Observer.for_game(self.state, team, self.cfg, **kw)

    # ---------------------------------------------------------------- localisation
    def localise(self, fixes: list[GpsFix]) -> list[GameEvent]:
        """Move units onto the cells their fixes show (see the module docstring); returns "cell" events."""
        s = self.state
        out: list[GameEvent] = []
        if not fixes:
            return out
        ks, lat, lon = [], [], []
        for f in fixes:
            k = self._index.get(f.robot)
            if k is None:
                raise ValueError(f"GPS fix of unknown robot {f.robot!r}; known: {', '.join(self.names)}")
            ks.append(k)
            lat.append(f.lat)
            lon.append(f.lon)
            self.time = max(self.time, f.t)
        x, y = self.grid.geodesy.to_xy(np.array(lat), np.array(lon))
        if self.sim.gps_noise > 0:  # a noisy GPS: localise the median of each robot's last three fixes
            for j, k in enumerate(ks):
                hist = self._hist.setdefault(k, [])
                hist.append((x[j], y[j]))
                del hist[:-3]
                x[j], y[j] = np.median(np.array(hist), axis=0)
        rows, cols = self.grid.to_cell(x, y)
        depth = self.grid.cell_depth(x, y, rows, cols)
        on = self.grid.on_map(rows, cols)
        margin = self.sim.localisation_margin
        pos, alive = s.pos[0], s.alive[0]
        pending = list(range(len(ks)))
        while pending:  # several passes, so a unit may enter a cell another unit left in the same update
            moved = []
            for j in pending:
                k = ks[j]
                self._xy[k] = (x[j], y[j])
                if not alive[k]:
                    continue
                r, c = int(rows[j]), int(cols[j])
                if (r, c) == (int(pos[k, 0]), int(pos[k, 1])) or not on[j] or depth[j] < margin:
                    continue
                air = bool(self._air[k])
                if not air and s.obstacles[0, r, c]:
                    continue
                same = alive & (self._air == air)
                same[k] = False
                if (same & (pos[:, 0] == r) & (pos[:, 1] == c)).any():
                    continue  # held by another unit of the layer until it has been localised out
                pos[k] = (r, c)
                moved.append(j)
                out.append(GameEvent(self.time, "cell", self.names[k], (r, c)))
            if not moved:
                break
            pending = [j for j in pending if j not in moved]
        if out:
            self._changed_since_interaction = True
        return out

    def update(self, fixes: list[GpsFix]) -> list[GameEvent | Disable]:
        """Localise ``fixes`` and, in ``interaction = "change"`` mode, interact when a cell changed.

        Returns the events (cell changes, kills, captures, the end) and a :class:`Disable` per robot that died.
        """
        if self.done:
            return []
        out: list[GameEvent | Disable] = list(self.localise(fixes))
        if out and self.sim.interaction == "change":
            out += self.interact()
        self.events += [m for m in out if isinstance(m, GameEvent)]
        return out

    # ---------------------------------------------------------------- the game's rules
    def interact(self) -> list[GameEvent | Disable]:
        """Run the 2D game's interaction (combat, capture) and end check on the current cells."""
        if self.done:
            return []
        s = self.state
        new, res = interact(s, float(self.cfg.territory_bias), self.cfg.own_bias)
        s.alive[:] = new.alive
        s.rng[:] = new.rng
        self.interactions += 1
        self._changed_since_interaction = False
        self._interacted_this_decision = True
        acc = self._acc
        acc.died |= res.died
        acc.killers |= res.killers
        for t in range(2):
            if acc.captured_by[0, t] < 0:
                acc.captured_by[0, t] = res.captured_by[0, t]
        out: list[GameEvent | Disable] = []
        for k in np.flatnonzero(res.died[0]):
            k = int(k)
            killers = [self.names[q] for q in range(len(self.names)) if (int(res.killers[0, k]) >> q) & 1]
            self.kills[1 - int(self._team[k])] += 1
            cell = (int(s.pos[0, k, 0]), int(s.pos[0, k, 1]))
            out.append(GameEvent(self.time, "kill", self.names[k], cell, "by " + ", ".join(killers)))
            out.append(Disable(self.names[k], self.time, "killed in combat"))
        for t in range(2):
            k = int(res.captured_by[0, t])
            if k >= 0:
                cell = (int(s.flags[0, t, 0]), int(s.flags[0, t, 1]))
                out.append(GameEvent(self.time, "capture", self.names[k], cell, f"{('blue', 'red')[t]} flag"))
        # the end check on this interaction's events; the step counter advances once per decision (end_decision)
        self._end(res, advance_clock=False)
        if self.done:
            out.append(self._end_event())
        return out

    def _end(self, events: StepResult, advance_clock: bool) -> StepResult:
        """:func:`finish_step` on the current state; keeps its clock and end fields, returns its result."""
        s = self.state
        new, res = finish_step(s, events, self.cfg, advance_clock=advance_clock)
        s.t[:] = new.t
        s.done[:] = new.done
        s.winner[:] = new.winner
        s.reason[:] = new.reason
        return res

    def _end_event(self) -> GameEvent:
        s = self.state
        w = int(s.winner[0])
        how = REASONS[int(s.reason[0])]
        text = f"draw by {how}" if w == 2 else f"{('blue', 'red')[w]} wins by {how}"
        return GameEvent(self.time, "end", "", (-1, -1), text)

    def end_decision(self) -> tuple[StepResult, list[GameEvent | Disable]]:
        """Close the current decision (one 2D step): interact once if the mode is ``"decision"`` or nothing
        changed since the last interaction, then :func:`~hrlctf.game.engine.finish_step` on the decision's
        events (their rewards, the step counter advanced, the step limit checked). Returns the step's result
        and the new events.

        A game that ended in an earlier decision is left untouched: zero rewards, no events (as
        :meth:`~hrlctf.game.engine.Engine.step` treats a finished game)."""
        out: list[GameEvent | Disable] = []
        if self.done and not self._interacted_this_decision:
            return StepResult.empty(1, self.state.layout.n_units), out
        if not self.done and (self.sim.interaction == "decision" or not self._interacted_this_decision):
            out += self.interact()
        was_done = self.done
        res = self._end(self._acc, advance_clock=True)  # the decision's events: step limit, rewards, t + 1
        if self.done and not was_done:
            out.append(self._end_event())
        s = self.state
        self._acc = StepResult.empty(1, s.layout.n_units)
        self._interacted_this_decision = False
        self.events += [m for m in out if isinstance(m, GameEvent)]
        return res, out

    # ---------------------------------------------------------------- saved state
    def state_dict(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Everything that changes during a match, as (arrays, plain JSON data): the game state's arrays, the
        decision's accumulated events, the robots' last positions and GPS histories, the events, kill counts and
        the clock; :meth:`load_state_dict` puts them back into an emulator made from the same config and seed."""
        arrays = {f"state.{f.name}": getattr(self.state, f.name) for f in dataclasses.fields(self.state)
                  if f.name != "layout"}
        arrays |= {f"acc.{f.name}": getattr(self._acc, f.name) for f in dataclasses.fields(self._acc)}
        arrays["xy"] = self._xy
        meta = {"kills": list(self.kills), "interactions": self.interactions, "time": self.time,
                "changed": self._changed_since_interaction, "interacted": self._interacted_this_decision,
                "hist": {str(k): [list(map(float, p)) for p in v] for k, v in self._hist.items()},
                "events": [dataclasses.asdict(e) for e in self.events]}
        return {k: np.array(v, copy=True) for k, v in arrays.items()}, meta

    def load_state_dict(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output; a ``ValueError`` naming the first array or field that does not fit
        this emulator's game (another config or map, or a damaged file), leaving the emulator as it was."""
        own, _ = self.state_dict()
        if set(arrays) != set(own):
            raise ValueError(f"saved emulator state has arrays {sorted(arrays)}; expected {sorted(own)}")
        for k, v in own.items():
            if arrays[k].shape != v.shape or arrays[k].dtype != v.dtype:
                raise ValueError(f"saved emulator state: {k} is {arrays[k].dtype}{list(arrays[k].shape)}; expected "
                                 f"{v.dtype}{list(v.shape)}")
        try:
            events = [GameEvent(float(e["t"]), e["kind"], e["robot"], tuple(e["cell"]), e["detail"])
                      for e in meta["events"]]
            hist = {int(k): [tuple(p) for p in v] for k, v in meta["hist"].items()}
            kills, interactions, t = [int(x) for x in meta["kills"]], int(meta["interactions"]), float(meta["time"])
            changed, interacted = bool(meta["changed"]), bool(meta["interacted"])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"saved emulator state: its fields are damaged ({e!r})") from None
        for k, v in arrays.items():
            kind, name = k.split(".", 1) if "." in k else (k, "")
            if kind == "state":
                getattr(self.state, name)[...] = v
            elif kind == "acc":
                getattr(self._acc, name)[...] = v
            else:
                self._xy[...] = v
        self.events, self._hist, self.kills, self.interactions, self.time = events, hist, kills, interactions, t
        self._changed_since_interaction, self._interacted_this_decision = changed, interacted

    def outcome(self, sim_time: float, wall_time: float, faults: int = 0) -> Outcome:
        """The :class:`Outcome` so far (``winner`` -1 while the game runs)."""
        s = self.state
        lay = s.layout
        ground = s.alive[0] & ~lay.is_air
        return Outcome(
            winner=int(s.winner[0]) if self.done else -1,
            reason=REASONS[int(s.reason[0])],
            decisions=int(s.t[0]),
            sim_time=float(sim_time),
            wall_time=float(wall_time),
            kills=(self.kills[0], self.kills[1]),
            ground_left=(int(ground[lay.team == 0].sum()), int(ground[lay.team == 1].sum())),
            faults=faults,
            events=tuple(self.events),
        )
