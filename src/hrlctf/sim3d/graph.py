"""The 3D match's components as nodes on a bus (thesis Figure 3.9): world, controllers, emulator, planner.

Each node wraps one component of :mod:`hrlctf.sim3d` and talks only in the wire messages of
:mod:`hrlctf.nodes.interfaces` on the topics of :mod:`hrlctf.nodes.topics`:

=================  ==========================================  ==============================================
node               subscribes                                  publishes
=================  ==========================================  ==============================================
world              ``/<robot>/disable``                        ``/clock``, ``/<robot>/gps/fix``
controllers        ``/<robot>/waypoint``, ``/<robot>/disable``  ``/<robot>/waypoint_ack``, ``/<robot>/status``
emulator           ``/<robot>/gps/fix``, ``/<robot>/status``,  ``/ctf/map``, ``/ctf/state``, ``/ctf/events``,
                   ``/ctf/decision/close``                     ``/<robot>/disable``, ``/ctf/decision/result``,
                                                               ``/ctf/outcome``
planner            ``/ctf/map``, ``/ctf/state``, ``/<robot>/status``,  ``/<robot>/waypoint``, ``/ctf/faults``,
                   ``/<robot>/waypoint_ack``, ``/ctf/decision/result``  ``/ctf/decision/close``
=================  ==========================================  ==============================================

The planner plays on a mirror of the game state, rebuilt from the map and the snapshots the emulator publishes
after every change; a decision closes by a handshake (``DecisionClose`` -> ``DecisionResult``). The controllers
drive the physics through the in-process :class:`~hrlctf.sim3d.world.World` (vectorised over their robots).

The phases of one tick (:data:`PHASES`) run in the order of the single-process loop: sensing (GPS fixes,
localisation, combat), the planner's release of held waypoints, its check whether the decision is due, then the
control loops.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from ..nodes.bus import Bus
from ..nodes.node import BadMessage, Clock, Node
from ..nodes.topics import CLOCK, GAME, robot_topic
from . import wire
from .bodies import RemoteBodies, sensor_msgs
from .controllers import GRAVITY, GroundController, QuadController, _Base
from .emulator_node import EmulatorNode
from .messages import Ack, RobotStatus, Waypoint
from .planner import Planner
from .world import World

__all__ = ["CLOSE_RETRY", "PHASES", "WorldNode", "ControllerNode", "EmulatorNode", "PlannerNode"]

#: How often (Hz) a controller reports every robot's status, changed or not (the planner's liveness check).
STATUS_RATE_HZ = 4.0

#: Seconds after which the world drops a controller's last command (it stopped sending: it died or restarts).
COMMAND_TIMEOUT = 0.5

#: Seconds the planner waits for a decision's result before it asks again to close it (the emulator may have died
#: and been restarted, and the new one never heard the first request).
CLOSE_RETRY = 1.0

#: The order of the phases within one tick.
PHASES = {"sense": 0, "release": 1, "check": 2, "ground_sense": 3, "ground": 4, "uav_sense": 5, "uav_position": 6,
          "uav_attitude": 7, "frame": 8}


class WorldNode(Node):
    """The physics: publishes the clock and each robot's GPS fix at ``sim.gps_rate_hz``; ghosts robots that are
    disabled. With ``serve`` the controllers run apart from it (:mod:`hrlctf.sim3d.bodies`): it publishes each
    robot's sensors at its control rate, applies the wheel commands it gets, and runs the UAVs' attitude loop on
    the thrust setpoints it gets."""

    on_radio = False  # the simulator's side: what it hears is never impaired

    def __init__(self, bus: Bus, clock: Clock, world: World, name: str = "world", serve: bool = False):
        super().__init__(name, bus, clock)
        self.world = world
        self._clock = self.publisher(CLOCK)
        self._fix = [self.publisher(robot_topic(n, "gps/fix")) for n in world.names]
        self._Clock = self._clock._cls
        for k, n in enumerate(world.names):
            self.subscribe(robot_topic(n, "disable"), lambda m, k=k: self._disable(k))
        sim = world.sim
        self.timer(sim.period_steps(sim.gps_rate_hz), PHASES["sense"], self.sense)
        self.start_hooks.append((0, self.sense))
        if not serve:
            return
        self._sensors = {n: self.publisher(robot_topic(n, "sensors")) for n in world.names}
        self._wheels = np.zeros((len(world.ground), 2))
        self._wheels_t = np.zeros(len(world.ground))  # when each command came (a stale one is dropped)
        self._thrust_t = np.zeros(len(world.air))
        for i, k in enumerate(world.ground):
            self.subscribe(robot_topic(world.names[k], "cmd_wheels"), lambda m, i=i: self._on_wheels(i, m))
        if len(world.ground):
            self.timer(sim.period_steps(sim.ground_rate_hz), PHASES["ground_sense"], self._serve_ground,
                       "ground_sensors")
        self.inner = QuadController(world)  # the UAVs' attitude loops, on the setpoints their position loops send
        for i, k in enumerate(world.air):
            self.subscribe(robot_topic(world.names[k], "cmd_thrust"), lambda m, i=i: self._on_thrust(i, m))
        if len(world.air):
            self.timer(sim.period_steps(sim.uav_position_rate_hz), PHASES["uav_sense"], self._serve_air,
                       "uav_sensors")
            self.timer(sim.period_steps(sim.uav_rate_hz), PHASES["uav_attitude"], self.inner.update_attitude)

    def _serve(self, units: np.ndarray) -> None:
        header = self.header()
        for m in sensor_msgs(self.world, units, self.world.gps_xy(), header):
            self._sensors[m.robot].publish(m)

    def _serve_ground(self) -> None:
        """The rovers' sensors; a wheel command older than :data:`COMMAND_TIMEOUT` (its controller died) is
        dropped: the wheels stop."""
        stale = (self.clock.time - self._wheels_t > COMMAND_TIMEOUT) & self._wheels.any(1)
        if stale.any():
            self._wheels[stale] = 0.0
            self.world.set_wheels(self._wheels)
        self._serve(self.world.ground)

    def _serve_air(self) -> None:
        """The UAVs' sensors; a thrust setpoint older than :data:`COMMAND_TIMEOUT` is replaced by level hover
        thrust (a flight controller's failsafe)."""
        f = self.inner.f_des
        stale = (self.clock.time - self._thrust_t > COMMAND_TIMEOUT) & f.any(1)
        if stale.any():
            f[stale] = 0.0
            f[stale, 2] = self.inner.mass[stale] * GRAVITY
        self._serve(self.world.air)

    def _on_wheels(self, i: int, m: Any) -> None:
        v = np.asarray(m.velocity, np.float64)
        if v.shape != (2,) or not np.isfinite(v).all():
            raise BadMessage(f"a wheel command for {m.robot} of {list(m.velocity)}; expected 2 finite rad/s")
        self._wheels[i] = v
        self._wheels_t[i] = self.clock.time
        self.world.set_wheels(self._wheels)

    def _on_thrust(self, i: int, m: Any) -> None:
        f = np.asarray(m.force, np.float64)
        if f.shape != (3,) or not np.isfinite(f).all() or not math.isfinite(m.yaw):
            raise BadMessage(f"a thrust setpoint for {m.robot} of {list(m.force)}, yaw {m.yaw}; expected finite "
                             "numbers")
        self.inner.f_des[i] = f
        self.inner.yaw_des[i] = m.yaw
        self._thrust_t[i] = self.clock.time

    def _disable(self, k: int) -> None:
        if self.world.enabled[k]:
            self.world.disable(k)

    def step(self, k: int) -> None:
        """Advance the physics ``k`` ticks."""
        self.world.step(k)

    def sense(self) -> None:
        """Publish the clock and one GPS fix per robot."""
        self._clock.publish(self._Clock(clock=self.clock.stamp()))
        for pub, m in zip(self._fix, wire.fix_msgs(self.world.gps(), self.world.sim.gps_noise), strict=True):
            pub.publish(m)


class ControllerNode(Node):
    """The waypoint followers of one controller's robots (a :class:`GroundController` or a
    :class:`QuadController`): acknowledges waypoints, obeys Disable, runs the control loop on its timer(s), and
    publishes each robot's status when it changes (and every ``status_period`` ticks; by default at
    :data:`STATUS_RATE_HZ`).

    A waypoint is executed once: within a planner's epoch, one whose number was answered already gets the same
    answer again without being executed, and an older one is ignored as stale; a new epoch (a restarted
    planner) starts afresh.

    A robot that hears nothing from the base (no heartbeat, waypoint or Disable) for ``sim.link_timeout`` s holds
    its position (:meth:`~hrlctf.sim3d.controllers._Base.hold`) and raises a ``"link"`` fault; it goes on at the
    next waypoint (a repeat of the one it held at resumes it, without executing it again).

    A bad radio is the bus's link model (:mod:`hrlctf.nodes.links`)."""

    def __init__(self, bus: Bus, clock: Clock, controller: _Base, name: str, status_period: int | None = None):
        super().__init__(name, bus, clock)
        self.controller = controller
        self._ack = [self.publisher(robot_topic(n, "waypoint_ack")) for n in controller.names]
        self._robot_status = [self.publisher(robot_topic(n, "status")) for n in controller.names]
        n = len(controller.names)
        self._last = (np.full(n, -2, np.int64), np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool))
        self._answered: list[tuple[int, int, Ack] | None] = [None] * n
        #: (robot, epoch, seq) of every waypoint executed, in order; repeats answered again, stale ones ignored
        self.executed: list[tuple[str, int, int]] = []
        self.repeats = 0
        self.stale = 0
        self._heard = np.full(n, clock.time)  # when each robot last heard the base
        self._lost = np.zeros(n, bool)  # the link of each robot is lost (nothing heard for sim.link_timeout)
        #: (robot, time) of every hold after the link was lost, and of every resume
        self.holds: list[tuple[str, float]] = []
        self.resumes: list[tuple[str, float]] = []
        for i, n in enumerate(controller.names):
            self.subscribe(robot_topic(n, "waypoint"), lambda m, i=i: self._waypoint(i, m))
            self.subscribe(robot_topic(n, "disable"), lambda m, i=i: self._disable(i, m))
            self.subscribe(robot_topic(n, "heartbeat"), lambda m, i=i: self._heartbeat(i, m))
        sim = controller.sim
        bodies = controller.world
        #: whether the controller runs apart from the physics (over :class:`RemoteBodies`)
        self.remote = isinstance(bodies, RemoteBodies)
        if self.remote:
            for n in controller.names:
                self.subscribe(robot_topic(n, "sensors"), self._on_sensors)
            if isinstance(controller, GroundController):
                if bodies.send_wheels is not None:
                    raise ValueError("each controller node needs RemoteBodies of its own")
                slots = np.searchsorted(bodies.ground, controller.units)
                wheels = {int(i): self.publisher(robot_topic(bodies.names[bodies.ground[i]], "cmd_wheels"))
                          for i in slots}
                bodies.send_wheels = lambda i, om: wheels[i].publish(wheels[i]._cls(
                    header=self.header(), robot=bodies.names[bodies.ground[i]], velocity=om.tolist()))
            else:
                self._thrust = [self.publisher(robot_topic(n, "cmd_thrust")) for n in controller.names]
        if isinstance(controller, GroundController):
            self.timer(sim.period_steps(sim.ground_rate_hz), PHASES["ground"], self._ground)
        elif isinstance(controller, QuadController):
            self.timer(sim.period_steps(sim.uav_position_rate_hz), PHASES["uav_position"], self._quad_position)
            if not self.remote:
                self.timer(sim.period_steps(sim.uav_rate_hz), PHASES["uav_attitude"], controller.update_attitude)
        every = status_period if status_period is not None else sim.period_steps(STATUS_RATE_HZ)
        self.timer(every, PHASES["frame"], lambda: self.publish_status(every=True), "status")
        # the first status when the graph starts (a restarted controller: once it has the clock, not stamped 0)
        self.start_hooks.append((0, lambda: self.publish_status(every=True)))

    def _on_sensors(self, m: Any) -> None:
        try:
            self.controller.world.on_sensors(m)
        except ValueError as e:
            raise BadMessage(str(e)) from None

    def _hear(self, i: int) -> None:
        """Robot ``i`` heard the base (a heartbeat, a waypoint or a Disable)."""
        self._heard[i] = self.clock.time
        self._lost[i] = False

    def _heartbeat(self, i: int, m: Any) -> None:
        if m.robot != self.controller.names[i]:
            raise BadMessage(f"a heartbeat for {m.robot!r} on /{self.controller.names[i]}/heartbeat")
        self._hear(i)

    def _watch_link(self) -> None:
        """Hold each robot that heard nothing from the base for ``sim.link_timeout`` s (once per loss)."""
        t = self.clock.time
        c = self.controller
        lost = ~self._lost & c.enabled & (t - self._heard > c.sim.link_timeout + 1e-9)
        for i in np.flatnonzero(lost):
            self._lost[i] = True
            name = c.names[i]
            held = c.hold(int(i))
            if held:
                self.holds.append((name, t))
            what = "holding position" if held else "nothing to hold"
            self._faults.publish(self._faults._cls(
                header=self.header(), robot=name, kind="link",
                detail=f"{name} heard nothing from the base for {t - self._heard[i]:.1f} s: {what}"))

    def _waypoint(self, i: int, m: Any) -> None:
        wp = wire.waypoint_of(m)
        c = self.controller
        if wp.robot != c.names[i]:
            raise BadMessage(f"a waypoint for {wp.robot!r} on /{c.names[i]}/waypoint")
        self._hear(i)
        last = self._answered[i]  # (epoch, seq, ack) of the newest waypoint answered
        if last is not None and m.epoch == last[0] and wp.seq <= last[1]:
            if wp.seq == last[1]:  # sent again (its answer was lost, or the link repeated it): the same answer
                self.repeats += 1
                if last[2].accepted and c.resume(i):  # it held at this waypoint: go on (not executed again)
                    self.resumes.append((wp.robot, self.clock.time))
                self._ack[i].publish(wire.ack_msg(last[2], self.clock.time, m.epoch))
            else:  # an older one, late: never executed over a newer one
                self.stale += 1
                self.warnings.append(f"{self.name}: stale waypoint #{wp.seq} for {wp.robot} (#{last[1]} is newer)")
            return
        grid = c.world.grid
        why = c._validate(wp) or ("" if grid.on_map(m.row, m.col) else
                                  f"cell ({m.row}, {m.col}) is off the {grid.height}x{grid.width} map")
        if why:  # refused in the acknowledgement, and reported as a bad message
            ack = c._reject(wp, why)
            self._answered[i] = (m.epoch, wp.seq, ack)
            self._ack[i].publish(wire.ack_msg(ack, self.clock.time, m.epoch))
            raise BadMessage(why)
        was_holding = bool(c.holding[i])
        ack = c.command(wp)
        if was_holding and not c.holding[i]:
            self.resumes.append((wp.robot, self.clock.time))
        self._answered[i] = (m.epoch, wp.seq, ack)
        if ack.accepted:
            self.executed.append((wp.robot, int(m.epoch), wp.seq))
        self._ack[i].publish(wire.ack_msg(ack, self.clock.time, m.epoch))
        self.publish_status()

    def _disable(self, i: int, m: Any) -> None:
        self._hear(i)
        self.controller.disable(wire.disable_of(m))
        self.publish_status()

    def _ground(self) -> None:
        self._watch_link()
        self.controller.update()
        self.publish_status()

    def _quad_position(self) -> None:
        self._watch_link()
        c = self.controller
        c.update_position()
        if self.remote:
            header = self.header()
            for i, pub in enumerate(self._thrust):
                if c.enabled[i]:
                    pub.publish(pub._cls(header=header, robot=c.names[i], force=c.f_des[i].tolist(),
                                         yaw=float(c.yaw_des[i])))
        self.publish_status()

    def publish_status(self, every: bool = False) -> None:
        """Publish the status of each robot whose waypoint number or flags changed (of every robot: ``every``)."""
        c = self.controller
        last = self._last
        now = (c.seq, c.reached, c.stalled, c.enabled)
        changed = np.ones(len(c.names), bool) if every else \
            (now[0] != last[0]) | (now[1] != last[1]) | (now[2] != last[2]) | (now[3] != last[3])
        if not changed.any():
            return
        for a, b in zip(last, now, strict=True):
            a[:] = b
        for i, st in enumerate(c.statuses()):
            if changed[i]:
                self._robot_status[i].publish(wire.status_msg(st))


def _unheard(robot: str) -> RobotStatus:
    """The status of a robot the planner has heard nothing from yet: silent since ever."""
    return RobotStatus(robot, -math.inf, math.nan, math.nan, math.nan, math.nan, -1, False, False, True, 0.0)


class PlannerNode(Node):
    """The planner (:class:`Planner`) on a mirror of the game state: decides, sends waypoints (and resends corrupt
    ones), watches the robots' status, and closes each decision when it is due. With ``autonomous`` it takes the
    next decision as soon as the last one closed; otherwise :meth:`decide` is called from outside. It is the
    base's voice: it sends every robot a heartbeat at ``sim.heartbeat_rate_hz``."""

    def __init__(self, bus: Bus, clock: Clock, planner: Planner, seeds: tuple[int, int], name: str = "planner",
                 rejoin: bool = False):
        super().__init__(name, bus, clock)
        self.planner = planner
        #: a restarted planner: a new epoch, and it takes up the decision the emulator has open
        self.rejoin = rejoin
        if rejoin:
            planner.epoch = int.from_bytes(os.urandom(4), "little") | 1
        self.seeds = seeds
        self.autonomous = False
        self._mounted = False
        self.state = None
        self.decision = 0
        self.closed = 0
        self._asked = 0  # the decisions whose close was asked for
        self._asked_at = -math.inf  # when it was last asked
        self.done = False
        names = planner.names
        self._wp = {n: self.publisher(robot_topic(n, "waypoint")) for n in names}
        self._beat = {n: self.publisher(robot_topic(n, "heartbeat")) for n in names}
        self._close_pub = self.publisher(GAME["/ctf/decision/close"])
        self._statuses: dict[str, RobotStatus] = {}
        self._ack_t: dict[str, tuple[int, float]] = {}  # robot -> (number, when) of its last accepted waypoint
        #: waypoints sent again because a controller lost them (it restarted after acknowledging)
        self.lost = 0
        self._order: list[str] = []
        self.subscribe(GAME["/ctf/map"], self._on_map)
        self.subscribe(GAME["/ctf/state"], self._on_state)
        self.subscribe(GAME["/ctf/decision/result"], self._on_result)
        for n in names:
            self.subscribe(robot_topic(n, "status"), self._on_status)
            self.subscribe(robot_topic(n, "waypoint_ack"), self._on_ack)
        period = planner.sim.period_steps(planner.sim.planner_rate_hz)
        self.timer(period, PHASES["release"], self.release)
        self.timer(period, PHASES["check"], self.check)
        self.timer(planner.sim.period_steps(planner.sim.heartbeat_rate_hz), PHASES["release"], self.heartbeat)
        self.start_hooks.append((1, self.first_decision))
        #: whether the first decision (the start hook) has been taken; before it a rejoining planner only follows
        #: the game (the kept history of states and results reaches a new reader at once, oldest first)
        self._started = False
        self._nfaults = 0
        self._snap_decision = -1
        self._pending: Any = None
        self._early: Any = None  # the newest snapshot that came before the map

    def _on_map(self, m: Any) -> None:
        if list(m.robots) != self.planner.names:
            raise BadMessage(f"the map's robots {list(m.robots)} are not the planner's {self.planner.names}")
        self.state = wire.mirror_state(m)
        air = np.asarray(m.is_air, bool)
        self._order = [n for n, a in zip(m.robots, air, strict=True) if not a] + \
                      [n for n, a in zip(m.robots, air, strict=True) if a]
        if self._early is not None:
            early, self._early = self._early, None
            self._on_state(early)

    def _on_state(self, m: Any) -> None:
        if self.state is None:  # DDS keeps no order across topics: a joining node may get the state first
            self._early = m
            return
        wire.apply_snapshot(self.state, m)
        self.done = bool(m.done)
        self._snap_decision = int(m.decision)
        if not self._mounted:  # the policies start on the first state they see
            self._mounted = True
            self.planner.mount(self.state, self.seeds)
        if self.rejoin and not self._started:  # the decisions before this one were closed before the restart: the
            self.decision = self.closed = self._asked = self._snap_decision  # newest snapshot heard says how many
        if self._pending is not None and self._snap_decision > self._pending.decision:
            pending, self._pending = self._pending, None
            self._on_result(pending)

    def _on_status(self, m: Any) -> None:
        if m.robot not in self._wp:
            raise BadMessage(f"a status of unknown robot {m.robot!r}; known: {', '.join(self._wp)}")
        st = self._statuses[m.robot] = wire.status_of(m)
        sent, (seq, acked) = self.planner.sent.get(m.robot), self._ack_t.get(m.robot, (-1, math.inf))
        if sent is not None and seq == sent.seq and st.t > acked and st.seq < sent.seq and st.enabled:
            # a status after the answer, of an older waypoint: the controller lost the one it acknowledged (it was
            # restarted). Sent again under its number; the new controller executes it.
            del self._ack_t[m.robot]
            self.lost += 1
            self.warnings.append(f"{self.name}: {m.robot} follows #{st.seq} after acknowledging #{sent.seq}: "
                                 "sent again")
            self._send([sent])

    def _on_ack(self, m: Any) -> None:
        if m.robot not in self.planner.sent or m.epoch != self.planner.epoch:  # not an answer to a waypoint of ours
            return
        if m.seq == self.planner.sent[m.robot].seq and m.accepted:
            self._ack_t[m.robot] = (m.seq, wire.seconds(m.header.stamp))
        self._send(self.planner.on_ack(wire.ack_of(m), self.clock.time))
        self._flush_faults()

    def ready(self) -> bool:
        """Whether the planner has the map and a state to decide on."""
        return self._mounted

    def _on_result(self, m: Any) -> None:
        if self._snap_decision <= m.decision:  # over DDS the result may overtake the state after it: wait for it
            self._pending = m
            return
        if m.decision < self.closed:  # closed already (a restarted planner hears the last result, kept)
            return
        self.closed = m.decision + 1
        if self.rejoin and not self._started:  # a result of the kept history: followed, not acted on
            self.decision = self._asked = max(self.decision, self.closed)
            return
        if self.autonomous and not self.done:
            self.decide()

    def first_decision(self, actions: np.ndarray | None = None) -> None:
        """The start hook: the match's first decision (:meth:`decide`); after it a rejoined planner acts on results."""
        self._started = True
        self.decide(actions)

    def heartbeat(self) -> None:
        """Tell every robot the base is there."""
        header, epoch = self.header(), self.planner.epoch
        for n, pub in self._beat.items():
            pub.publish(pub._cls(header=header, robot=n, epoch=epoch))

    def _send(self, waypoints: list[Waypoint]) -> None:
        for wp in waypoints:
            self._wp[wp.robot].publish(wire.waypoint_msg(wp, self.planner.epoch))

    def _flush_faults(self) -> None:
        faults = self.planner.faults
        while self._nfaults < len(faults):
            self._faults.publish(wire.fault_msg(faults[self._nfaults]))
            self._nfaults += 1

    def decide(self, actions: np.ndarray | None = None) -> None:
        """Take the next decision on the mirror state (the policies' actions, or ``actions``, (1, U) world
        frame) and send its waypoints."""
        self._send(self.planner.decide(self.state, self.clock.time, actions))
        self.decision += 1
        self._flush_faults()

    def release(self) -> None:
        """Send the held waypoints whose target cell is free now, and again those not acknowledged in time."""
        if self.decision > self.closed and not self.done:
            t = self.clock.time
            self._send(self.planner.release(self.state, t) + self.planner.resend(t))
            self._flush_faults()

    def check(self) -> None:
        """Close the decision when it is due (every robot arrived, stalled or late)."""
        if self.decision <= self.closed or self.done:
            return
        due = self.planner.due([self._statuses.get(n) or _unheard(n) for n in self._order], self.state,
                               self.clock.time)
        self._flush_faults()
        # asked once, and again every CLOSE_RETRY s: a restarted emulator never heard the first request
        if due and (self._asked < self.decision or self.clock.time - self._asked_at >= CLOSE_RETRY - 1e-9):
            self._asked, self._asked_at = self.decision, self.clock.time
            self._close_pub.publish(self._close_pub._cls(header=self.header(), decision=self.decision - 1))
