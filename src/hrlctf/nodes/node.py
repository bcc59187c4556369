"""Nodes, their clock and timers, and the lockstep executor that runs a graph of them in one process.

A :class:`Node` declares what it publishes and subscribes to (:class:`~hrlctf.nodes.topics.Topic` s), its
parameters, and its timers on the node clock. The clock counts integer physics ticks (:class:`Clock`); a timer
fires every ``period`` ticks, in its ``phase``: the phases of one tick run in a fixed order, each followed by
delivering every message it produced (in the bus's generations, :class:`~hrlctf.nodes.bus.InprocBus`), so a
graph run by :class:`Lockstep` is event for event the same on every run. A message a handler cannot use (it
raises :class:`BadMessage`) is dropped and reported: the node's ``dropped`` count, a warning on ``/ctf/nodes``
and a ``bad_message`` fault on ``/ctf/faults``; the node keeps running.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from .bus import Bus, Publisher
from .interfaces import msg_type
from .topics import GAME, Topic

__all__ = ["BadMessage", "Clock", "Timer", "Node", "Lockstep", "time_msg", "ns_of", "ticks_to_next"]

_NodeStatus = msg_type("hrlctf_msgs/msg/NodeStatus")
_Fault = msg_type("hrlctf_msgs/msg/Fault")
_Time = msg_type("builtin_interfaces/msg/Time")
_Header = msg_type("std_msgs/msg/Header")


def time_msg(ns: int) -> Any:
    """The ROS 2 ``builtin_interfaces/Time`` of ``ns`` nanoseconds."""
    return _Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def ns_of(stamp: Any) -> int:
    """The nanoseconds of a ``builtin_interfaces/Time``."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class BadMessage(ValueError):
    """A message its receiver cannot use (the text says why); the node drops it and reports it."""


class Clock:
    """Simulated time as integer ticks of ``dt_ns`` nanoseconds; :attr:`time` is ``ticks * dt_ns / 1e9``."""

    def __init__(self, dt: float):
        self.dt_ns = round(dt * 1e9)
        if self.dt_ns <= 0:
            raise ValueError(f"clock step {dt!r} s is not allowed; expected a positive number of seconds")
        self.ticks = 0

    @property
    def ns(self) -> int:
        return self.ticks * self.dt_ns

    @property
    def time(self) -> float:
        """Seconds since the start (the same float in every process for the same tick)."""
        return self.ticks * self.dt_ns / 1e9

    def stamp(self) -> Any:
        """The ROS 2 ``builtin_interfaces/Time`` of now."""
        return time_msg(self.ns)


@dataclass
class Timer:
    """``callback()`` every ``period`` ticks (at ticks that are multiples of it) in phase ``phase``."""

    node: Node
    period: int
    phase: int
    callback: Callable[[], None]
    name: str = ""


class Node:
    """A node named ``name`` on ``bus`` with ``parameters``."""

    #: whether the node hears its robot topics over the base-robot radio (a link model impairs them); the world,
    #: the simulator itself, is not
    on_radio = True

    def __init__(self, name: str, bus: Bus, clock: Clock, parameters: dict[str, Any] | None = None):
        self.name = name
        self.bus = bus
        self.clock = clock
        self.parameters = dict(parameters or {})
        self.publishers: dict[str, Publisher] = {}
        self.subscriptions: list[str] = []
        self.timers: list[Timer] = []
        #: (order, callback): run once when the graph starts, by order across all nodes; the messages of one
        #: order are delivered before the next order runs
        self.start_hooks: list[tuple[int, Callable[[], None]]] = []
        self.received = 0
        self.dropped = 0
        self.warnings: list[str] = []
        self._node_status = self.publisher(GAME["/ctf/nodes"])
        self._faults = self.publisher(GAME["/ctf/faults"])

    def publisher(self, topic: Topic) -> Publisher:
        """Publish on ``topic`` (one publisher per topic and node)."""
        pub = self.publishers.get(topic.name)
        if pub is None:
            pub = self.publishers[topic.name] = self.bus.publisher(topic.name, topic.type, topic.qos)
        return pub

    def subscribe(self, topic: Topic, handler: Callable[[Any], None]) -> None:
        """Call ``handler(msg)`` for each message on ``topic``; a message it cannot use is dropped (see the module
        docstring)."""
        def deliver(msg: Any) -> None:
            self.received += 1
            try:
                handler(msg)
            except BadMessage as e:
                self.drop(topic.name, str(e), getattr(msg, "robot", ""))

        self.subscriptions.append(topic.name)
        self.bus.subscribe(topic.name, topic.type, topic.qos, deliver, radio=self.on_radio)

    def timer(self, period: int, phase: int, callback: Callable[[], None], name: str = "") -> Timer:
        """Run ``callback`` every ``period`` ticks in ``phase`` (lower phases first within a tick)."""
        if period < 1:
            raise ValueError(f"timer period {period!r} is not allowed; expected at least 1 tick")
        t = Timer(self, int(period), int(phase), callback, name or getattr(callback, "__name__", ""))
        self.timers.append(t)
        return t

    def header(self, frame: str = "field") -> Any:
        """A header stamped now."""
        return _Header(stamp=self.clock.stamp(), frame_id=frame)

    def drop(self, topic: str, why: str, robot: str = "") -> None:
        """Drop a message from ``topic`` that cannot be used: count it, warn on ``/ctf/nodes``, fault on
        ``/ctf/faults``."""
        self.dropped += 1
        text = f"{self.name} dropped a message on {topic}: {why}"
        self.warnings.append(text)
        self.status("running", text)
        self._faults.publish(_Fault(header=self.header(), robot=robot, kind="bad_message", detail=text))

    def status(self, state: str, warning: str = "") -> None:
        """Publish this node's :class:`NodeStatus` (a heartbeat, or a warning)."""
        self._node_status.publish(_NodeStatus(header=self.header(), node=self.name, state=state, received=self.received,
                                         dropped=self.dropped, warning=warning))


def ticks_to_next(n: int, periods: Iterable[int]) -> int:
    """Ticks from tick ``n`` to the next tick at which a timer of one of ``periods`` is due."""
    return min(p - n % p for p in periods)


class Lockstep:
    """Runs the timers of ``nodes`` on one clock in one process.

    ``physics(k)`` advances the world ``k`` ticks (the clock is advanced here); then the timers due at the new
    tick run phase by phase: every timer of a phase (in the order they were made), then the bus delivers
    everything (:meth:`Bus.spin`). :meth:`run` stops when ``stop()`` is true after a phase, or raises after
    ``max_ticks``.
    """

    def __init__(self, bus: Bus, clock: Clock, nodes: list[Node], physics: Callable[[int], None]):
        self.bus = bus
        self.clock = clock
        self.physics = physics
        self.timers: list[Timer] = sorted((t for n in nodes for t in n.timers), key=lambda t: t.phase)
        self._rest: list[Timer] | None = None

    def add(self, timer: Timer) -> None:
        """Also run ``timer`` (kept in phase order)."""
        self.timers = sorted([*self.timers, timer], key=lambda t: t.phase)

    def run(self, stop: Callable[[], bool], max_ticks: int, extra: list[Timer] = ()) -> None:
        """Advance until ``stop()`` (see the class docstring), with the ``extra`` timers for this run. A run that
        stopped inside a tick goes on, in the next run, with the rest of that tick's phases before the physics
        moves: where the run stops changes nothing in what happens."""
        clock, bus = self.clock, self.bus
        timers = sorted([*self.timers, *extra], key=lambda t: t.phase) if extra else self.timers
        periods = sorted({t.period for t in timers})
        if not periods:
            raise ValueError("nothing to run: no node has a timer")
        rest, self._rest = self._rest, None
        while True:
            if rest is None:
                if stop():
                    return
                n = clock.ticks
                if n > max_ticks:
                    raise RuntimeError(f"the graph ran {n} ticks ({clock.time:.0f} simulated seconds) without "
                                       "stopping; this is a bug")
                k = ticks_to_next(n, periods)
                self.physics(k)
                n = clock.ticks = n + k
                rest = [t for t in timers if n % t.period == 0]
            else:  # the phases of this tick after the one a run stopped in, and this run's extra timers due at it
                n = clock.ticks
                rest = sorted(rest + [t for t in extra if n % t.period == 0], key=lambda t: t.phase)
            while rest:
                phase = rest[0].phase
                while rest and rest[0].phase == phase:
                    rest.pop(0).callback()
                bus.spin()
                if stop():
                    self._rest = [r for r in rest if r not in extra] or None
                    return
            rest = None
