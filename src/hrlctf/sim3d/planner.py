"""The planner (thesis §3.4.5, Figure 3.16): mounts 2D policies and drives the robots with waypoints.

At each decision the planner asks both teams' policies (players with the heuristics' ``seed / reset /
act(state)`` interface, mounted by :func:`mount_policy` from a name of :mod:`hrlctf.players` or given as
objects) for grid actions on the emulator's game state. The actions are resolved into target cells by the 2D
engine itself (:meth:`hrlctf.game.engine.Engine.step` on a copy of the state: move conflicts, blocked cells,
multi-cell runs and slower units exactly as in the 2D game), and
each alive robot is sent a :class:`~hrlctf.sim3d.messages.Waypoint` to the centre of its target cell
(UAVs at ``sim.uav_altitude``). A waypoint into a cell still held by another unit of the same layer is held
back until the emulator has localised that unit out of it, so robots do not drive into each other.

Every controller answers with an :class:`~hrlctf.sim3d.messages.Ack` echoing the target it received; a
rejected waypoint is a fault, and a corrupted one (the echo differs from what was sent) is flagged and sent again
under a new number. A waypoint whose acknowledgement does not come within ``sim.ack_timeout`` s is sent again under
the same number (the controller executes a number once and answers a repeat with the same answer), at most
``sim.max_retries`` times; then it is an ``"unacked"`` fault and the decision no longer waits for that robot.
Answers to older numbers (late, or repeated by the link) are ignored. A robot whose last status is older than
``sim.status_timeout`` s is a ``"silent"`` fault and is not waited for until its status comes back (but while every
robot is silent, the base has lost them all and the decision waits, up to ``sim.decision_timeout``).
The planner then monitors the robots' :class:`~hrlctf.sim3d.messages.RobotStatus`: the next decision is due
when every alive robot has reached its waypoint or is stalled, or after ``sim.decision_timeout`` seconds;
stalled robots and robots that time out are flagged as :class:`~hrlctf.sim3d.messages.Fault`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..game.config import ConfigError
from ..game.engine import Engine
from ..game.state import GameState
from ..players import as_player as mount_policy
from .config import SimConfig
from .messages import Ack, Fault, RobotStatus, Waypoint
from .world import FieldGrid

__all__ = ["Planner", "mount_policy", "resolve_moves"]


def resolve_moves(engine: Engine, state: GameState, actions: np.ndarray) -> np.ndarray:
    """(U, 2) the cells the units of game 0 land on when ``actions`` (1, U world frame) are played, resolved
    by the 2D engine's own move rules on a copy of ``state`` (which is not changed)."""
    s = state.copy()
    s.done[:] = False
    engine.step(s, actions)
    return s.pos[0].copy()


class Planner:
    """Mounts ``policies`` (blue, red) and turns their decisions into waypoints for the robots ``names``."""

    def __init__(self, engine: Engine, policies: Sequence[Any], grid: FieldGrid, names: list[str],
                 sim: SimConfig | None = None):
        if len(policies) != 2:
            raise ValueError(f"the planner needs 2 policies (blue, red); got {len(policies)}")
        self.engine = engine
        self.cfg = engine.cfg
        self.policies = list(policies)
        self.grid = grid
        self.names = list(names)
        self.sim = sim if sim is not None else grid.sim
        self.faults: list[Fault] = []
        self.decisions = 0
        self.decision_t = 0.0
        self._seq = 0
        self.sent: dict[str, Waypoint] = {}
        self.held: dict[str, Waypoint] = {}
        self.acks: dict[str, Ack] = {}
        self._flagged: set[tuple[str, int, str]] = set()
        self.last_actions = np.zeros((1, len(names)), np.int8)
        self.max_resends = 3
        self._resends: dict[str, int] = {}
        self.epoch = 0  #: this planner's run (on every waypoint; a restarted planner takes a new one)
        self.sent_t: dict[str, float] = {}  # when each outstanding waypoint was last sent
        self._retries: dict[str, int] = {}  # sends again of each outstanding waypoint's number
        self.unacked: set[str] = set()  # robots whose waypoint was given up this decision
        #: (robot, seq) of every waypoint whose receipt was confirmed: an answer echoing it, or a status
        #: following it
        self.answered: set[tuple[str, int]] = set()
        #: (robot, seq) of every waypoint a fault was reported for
        self.reported: set[tuple[str, int]] = set()

    def mount(self, state: GameState, seeds: Sequence[int]) -> None:
        """Seed and reset both policies on the game ``state``; a policy whose observations do not fit this game
        fails here with its :class:`~hrlctf.game.config.ConfigError`."""
        mask = np.ones(1, np.bool_)
        for t, p in enumerate(self.policies):
            p.seed(np.array([int(seeds[t])], np.int64))
            try:
                p.reset(state, mask)
            except ConfigError as e:
                raise ConfigError(f"the {('blue', 'red')[t]} policy cannot play this game: {e}") from None

    def actions(self, state: GameState) -> np.ndarray:
        """(1, U) world-frame actions of both policies for ``state``."""
        lay = state.layout
        acts = np.zeros((1, lay.n_units), np.int8)
        for t, p in enumerate(self.policies):
            sl = lay.team_slice(t)
            try:
                a = np.asarray(p.act(state))
            except ConfigError as e:
                raise ConfigError(f"the {('blue', 'red')[t]} policy cannot play this game: {e}") from None
            n = sl.stop - sl.start
            if a.shape != (1, n):
                raise ValueError(f"the {('blue', 'red')[t]} policy returned actions of shape {a.shape}; "
                                 f"expected (1, {n})")
            acts[:, sl] = a
        return acts

    def decide(self, state: GameState, t: float, actions: np.ndarray | None = None) -> list[Waypoint]:
        """Take a decision on ``state`` at time ``t``: the policies' actions (or ``actions``, (1, U) world frame)
        resolved into waypoints. Returns the waypoints to send now (others are held, see :meth:`release`)."""
        acts = self.actions(state) if actions is None else np.asarray(actions, np.int8).reshape(1, -1)
        self.last_actions = acts
        targets = resolve_moves(self.engine, state, acts)
        self.decisions += 1
        self.decision_t = t
        self.sent.clear()
        self.held.clear()
        self.acks.clear()
        self._resends.clear()
        self.sent_t.clear()
        self._retries.clear()
        self.unacked.clear()
        lay = state.layout
        alt = self.sim.uav_altitude
        for k in np.flatnonzero(state.alive[0]):
            k = int(k)
            r, c = int(targets[k, 0]), int(targets[k, 1])
            x, y = self.grid.cell_center(r, c)
            self._seq += 1
            wp = Waypoint(self.names[k], self._seq, float(x), float(y), alt if lay.is_air[k] else 0.0, (r, c), t)
            self.held[wp.robot] = wp
        return self.release(state, t)

    def release(self, state: GameState, t: float | None = None) -> list[Waypoint]:
        """Held waypoints whose target cell no other alive unit of the robot's layer holds any more (sent at
        ``t``, by default the decision's time)."""
        if not self.held:
            return []
        pos, alive, air = state.pos[0], state.alive[0], state.layout.is_air
        out = []
        for name, wp in list(self.held.items()):
            k = self.names.index(name)
            if not alive[k]:
                del self.held[name]
                continue
            others = alive & (air == air[k])
            others[k] = False
            if (others & (pos[:, 0] == wp.cell[0]) & (pos[:, 1] == wp.cell[1])).any():
                continue
            del self.held[name]
            self.sent[name] = wp
            self.sent_t[name] = self.decision_t if t is None else t
            out.append(wp)
        return out

    def resend(self, t: float) -> list[Waypoint]:
        """The waypoints to send again at ``t`` under the same number: sent at least ``sim.ack_timeout`` s ago
        and not acknowledged. One already sent again ``sim.max_retries`` times is given up instead: an
        ``"unacked"`` fault, and :meth:`due` no longer waits for that robot."""
        out = []
        for name, wp in self.sent.items():
            if name in self.unacked or self._acked(name) or t - self.sent_t[name] < self.sim.ack_timeout - 1e-9:
                continue
            tries = self._retries.get(name, 0)
            if tries >= self.sim.max_retries:
                self.unacked.add(name)
                self._fault(Fault(t, name, "unacked", f"waypoint #{wp.seq} to cell {wp.cell} sent {tries + 1} "
                                  f"times, never acknowledged"), wp.seq)
                continue
            self._retries[name] = tries + 1
            self.sent_t[name] = t
            out.append(wp)
        return out

    def _acked(self, name: str) -> bool:
        return (name, self.sent[name].seq) in self.answered

    def on_ack(self, ack: Ack, t: float) -> list[Waypoint]:
        """Record a controller's answer and return the waypoints to send again.

        A rejection is a fault. An acknowledgement whose echoed target or number differs from the waypoint sent
        means the message was corrupted on the way: a ``"corrupt"`` fault, and the waypoint is sent again under
        a new number (at most :attr:`max_resends` times per decision; then it counts as rejected).
        """
        sent = self.sent.get(ack.robot)
        done = self.acks.get(ack.robot)
        if sent is None or ack.seq < sent.seq or (done is not None and done.seq == sent.seq == ack.seq):
            return []  # nothing outstanding, an answer to an older number, or a repeated answer
        if (ack.seq != sent.seq or not all(
                abs(a - b) <= 1e-6 for a, b in ((ack.x, sent.x), (ack.y, sent.y), (ack.z, sent.z)))):
            tries = self._resends.get(ack.robot, 0)
            what = (f"sent #{sent.seq} to ({sent.x:.2f}, {sent.y:.2f}, {sent.z:.2f}), acknowledged #{ack.seq} "
                    f"({ack.x:.2f}, {ack.y:.2f}, {ack.z:.2f})")
            self._fault(Fault(t, ack.robot, "corrupt", what), ack.seq)
            if tries >= self.max_resends:
                self.acks[ack.robot] = Ack(ack.robot, sent.seq, False, f"corrupted {tries + 1} times: {what}")
                self.answered.add((ack.robot, sent.seq))
                self._fault(Fault(t, ack.robot, "rejected", self.acks[ack.robot].reason), sent.seq)
                return []
            self._resends[ack.robot] = tries + 1
            self._seq += 1
            again = Waypoint(sent.robot, self._seq, sent.x, sent.y, sent.z, sent.cell, t)
            self.sent[ack.robot] = again
            self.sent_t[ack.robot] = t
            self._retries.pop(ack.robot, None)
            return [again]
        self.acks[ack.robot] = ack
        self.answered.add((ack.robot, ack.seq))
        if not ack.accepted:
            self._fault(Fault(t, ack.robot, "rejected", ack.reason), ack.seq)
        return []

    def _fault(self, f: Fault, seq: int) -> None:
        key = (f.robot, seq, f.kind)
        self.reported.add((f.robot, seq))
        if key not in self._flagged:
            self._flagged.add(key)
            self.faults.append(f)

    def due(self, statuses: list[RobotStatus], state: GameState, t: float) -> bool:
        """Whether the next decision is due (see the module docstring); flags stalled and late robots."""
        alive = state.alive[0]
        waiting = False
        silent = heard = 0
        late = t - self.decision_t > self.sim.decision_timeout
        for st in statuses:
            k = self.names.index(st.robot)
            if not alive[k] or not st.enabled:
                continue
            wp = self.sent.get(st.robot) or self.held.get(st.robot)
            if wp is None:
                continue
            if st.robot in self.sent and st.seq == wp.seq:
                self.answered.add((st.robot, wp.seq))  # the robot follows it: received, whatever its answer
            if t - st.t > self.sim.status_timeout:  # nothing heard for a while: not waited for until it speaks
                self._fault(Fault(t, st.robot, "silent", f"no status for {t - st.t:.1f} s" if math.isfinite(st.t)
                                  else "no status yet"), wp.seq)
                silent += 1
                continue
            heard += 1
            ack = self.acks.get(st.robot)
            if (ack is not None and not ack.accepted) or st.robot in self.unacked:
                continue
            if st.robot in self.held or st.seq != wp.seq or not st.reached:
                if st.stalled and st.seq == wp.seq:
                    self._fault(Fault(t, st.robot, "stalled", f"no progress towards cell {wp.cell} for "
                                      f"{self.sim.stall_time:g} s"), wp.seq)
                    continue
                if late:
                    self._fault(Fault(t, st.robot, "timeout", f"cell {wp.cell} not reached in "
                                      f"{self.sim.decision_timeout:g} s"), wp.seq)
                    continue
                waiting = True
        return not waiting and (heard > 0 or silent == 0 or late)

