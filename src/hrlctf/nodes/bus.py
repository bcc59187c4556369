"""Topics, quality of service and the bus the nodes talk over; :class:`InprocBus`, the in-process one.

A :class:`Bus` carries messages (dataclasses of :mod:`hrlctf.nodes.interfaces`) on named topics. Each topic has
one type and a :class:`QoS` (ROS 2's three settings that matter here: reliability, durability, history depth).
Publishing never calls a subscriber directly: it queues, and :meth:`Bus.spin` delivers. The in-process bus
delivers in generations (:meth:`InprocBus.spin`): what was published before a spin, then what its callbacks
published, and so on until nothing is left; within a generation, subscription by subscription in the order they
were made, each in publication order. That order depends on nothing but the graph, so a graph of nodes on it runs
the same, event for event, on every run, and the lockstep clock over DDS (:mod:`hrlctf.nodes.distributed`)
delivers in the same order across processes. :mod:`hrlctf.nodes.dds` is the DDS bus with the same interface.

Messages are passed by reference in process: a subscriber must not change a message it receives.
"""

from __future__ import annotations

import heapq
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .interfaces import check, msg_type, type_name
from .links import on_radio

__all__ = ["QoS", "SENSOR", "RELIABLE", "LATCHED", "EVENTS", "Bus", "Publisher", "InprocBus", "BusError"]


class BusError(ValueError):
    """A topic used with the wrong type or QoS, or a message that does not fit its topic."""


@dataclass(frozen=True)
class QoS:
    """ROS 2 quality of service: ``reliable`` (else best effort), ``transient_local`` (late subscribers get the
    last ``depth`` messages; else volatile), ``depth`` (keep-last history)."""

    reliable: bool = True
    transient_local: bool = False
    depth: int = 10

    def __post_init__(self) -> None:
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or not 1 <= self.depth <= 100_000:
            raise BusError(f"qos.depth = {self.depth!r} is not allowed; expected an integer in 1..100000")

    def __str__(self) -> str:
        return (f"{'reliable' if self.reliable else 'best effort'}, "
                f"{'transient local' if self.transient_local else 'volatile'}, keep last {self.depth}")


#: Sensor data: best effort, keep the last sample (ROS 2's sensor-data profile).
SENSOR = QoS(reliable=False, depth=5)
#: Commands, acknowledgements, status: reliable, volatile.
RELIABLE = QoS(reliable=True, depth=100)
#: State a late or restarted node must see (the map, the game state, Disable, the outcome).
LATCHED = QoS(reliable=True, transient_local=True, depth=1)
#: The game's events and faults: reliable with a long history.
EVENTS = QoS(reliable=True, transient_local=True, depth=10_000)


class Publisher:
    """Publishes on one topic of a bus (:meth:`Bus.publisher`)."""

    __slots__ = ("bus", "topic", "type", "qos", "_cls")

    def __init__(self, bus: Bus, topic: str, msgtype: str, qos: QoS):
        self.bus, self.topic, self.type, self.qos = bus, topic, msgtype, qos
        self._cls = msg_type(msgtype)

    def publish(self, msg: Any) -> None:
        """Send ``msg`` (an instance of this topic's type)."""
        if type(msg) is not self._cls:
            raise BusError(f"{self.topic} carries {self.type}; got a {type(msg).__name__}")
        self.bus._publish(self, msg)


class Bus(ABC):
    """Where nodes publish and subscribe. One type per topic; publications queue until :meth:`spin`."""

    def __init__(self, check_messages: bool = False):
        #: topic -> (type, QoS of its first declaration)
        self.topics: dict[str, tuple[str, QoS]] = {}
        self.check_messages = check_messages
        #: whether :attr:`check_messages` covers what this process publishes too (the DDS bus checks what it
        #: receives: a sample that passed our own check on the way out needs no second one)
        self.check_published = True

    def _declare(self, topic: str, msgtype: str) -> str:
        if not isinstance(topic, str) or not topic.startswith("/") or "//" in topic or topic.endswith("/"):
            raise BusError(f"topic {topic!r} is not allowed; expected an absolute ROS 2 name such as /ctf/state")
        full = type_name(msgtype)
        msg_type(full)
        known = self.topics.get(topic)
        if known is not None and known[0] != full:
            raise BusError(f"{topic} carries {known[0]}; it cannot also carry {full}")
        return full

    def publisher(self, topic: str, msgtype: str, qos: QoS) -> Publisher:
        """A publisher of ``msgtype`` messages on ``topic``."""
        full = self._declare(topic, msgtype)
        self.topics.setdefault(topic, (full, qos))
        pub = Publisher(self, topic, full, qos)
        self._add_publisher(pub)
        return pub

    def subscribe(self, topic: str, msgtype: str, qos: QoS, callback: Callable[[Any], None],
                  radio: bool = True) -> None:
        """Call ``callback(msg)`` for every message on ``topic`` from now on (and for the retained ones when both
        sides are transient local). ``radio=False``: the subscriber is on the simulator's side (the world), which
        a link model never impairs."""
        full = self._declare(topic, msgtype)
        self.topics.setdefault(topic, (full, qos))
        self._add_subscription(topic, full, qos, callback, radio)

    def _publish(self, pub: Publisher, msg: Any) -> None:
        if self.check_messages and self.check_published:
            why = check(msg)
            if why:
                raise BusError(f"{pub.topic}: {why}")
        self._send(pub, msg)

    @abstractmethod
    def _add_publisher(self, pub: Publisher) -> None: ...

    @abstractmethod
    def _add_subscription(self, topic: str, msgtype: str, qos: QoS, callback: Callable[[Any], None],
                          radio: bool = True) -> None: ...

    @abstractmethod
    def _send(self, pub: Publisher, msg: Any) -> None: ...

    @abstractmethod
    def spin(self, timeout: float = 0.0) -> int:
        """Deliver what has arrived (waiting up to ``timeout`` seconds for something); returns how many
        messages were delivered."""

    def close(self) -> None:  # noqa: B027 - a bus that holds nothing has nothing to release
        """Release what the bus holds."""


class InprocBus(Bus):
    """The in-process bus: synchronous, deterministic, zero-copy.

    :meth:`spin` delivers in generations until nothing is left: first every message queued before it, then every
    message those callbacks published, and so on. Within a generation it goes subscription by subscription, in
    the order the subscriptions were made, each getting its messages in publication order (the order a lockstep
    graph over DDS keeps too: within one generation, how fast a message travels changes nothing). Nothing is
    lost: best-effort topics deliver everything too. ``max_deliveries`` bounds one :meth:`spin`, so a pair of
    nodes answering each other forever fails with an error instead of hanging.

    With ``link`` (a :class:`~hrlctf.nodes.links.LinkModel`) and the graph's ``clock``, each message on a radio
    topic reaches each of its subscribers as the model decides: lost, once or twice, corrupted, and delayed by
    whole ticks (a delayed copy joins the first :meth:`spin` at or after its tick).
    """

    def __init__(self, check_messages: bool = False, max_deliveries: int = 1_000_000, link: Any = None,
                 clock: Any = None):
        super().__init__(check_messages)
        if link is not None and clock is None:
            raise ValueError("a bus with a link model needs the graph's clock (its delays are in ticks)")
        self.link = link
        self.clock = clock
        self._later: list[tuple[int, int, str, Any, int]] = []  # delayed copies: (tick, order, topic, msg, sub)
        self._order = 0
        self._wired: set[int] = set()  # subscriptions the link never impairs (the simulator's side)
        self._subs: dict[str, list[int]] = {}  # topic -> subscription indices
        self._callbacks: list[Callable[[Any], None]] = []
        self._sub_topics: list[str] = []  # each subscription's topic
        self._retained: dict[str, deque] = {}
        self._queue: list[tuple[str, Any, int | None]] = []  # the next generation
        self._taps: list[Callable[[str, Any], None]] = []
        self.max_deliveries = int(max_deliveries)
        self.published = 0
        self.delivered = 0

    def _add_publisher(self, pub: Publisher) -> None:
        if pub.qos.transient_local and pub.topic not in self._retained:
            self._retained[pub.topic] = deque(maxlen=pub.qos.depth)

    def _add_subscription(self, topic: str, msgtype: str, qos: QoS, callback: Callable[[Any], None],
                          radio: bool = True) -> None:
        k = len(self._callbacks)
        if not radio:
            self._wired.add(k)
        self._callbacks.append(callback)
        self._sub_topics.append(topic)
        self._subs.setdefault(topic, []).append(k)
        if qos.transient_local:
            for msg in self._retained.get(topic, ()):
                self._queue.append((topic, msg, k))

    def _send(self, pub: Publisher, msg: Any) -> None:
        self.published += 1
        retained = self._retained.get(pub.topic)
        if retained is not None:
            retained.append(msg)
        for t in self._taps:
            t(pub.topic, msg)
        if self.link is not None and on_radio(pub.topic):
            now = self.clock.ticks
            for k in self._subs.get(pub.topic, ()):
                if k in self._wired:
                    self._queue.append((pub.topic, msg, k))
                    continue
                for delay, m in self.link.fates(msg, self.clock.time):
                    if delay == 0:
                        self._queue.append((pub.topic, m, k))
                    else:
                        heapq.heappush(self._later, (now + delay, self._order, pub.topic, m, k))
                        self._order += 1
            return
        self._queue.append((pub.topic, msg, None))

    def tap(self, callback: Callable[[str, Any], None]) -> None:
        """Call ``callback(topic, msg)`` for every message published on this bus (a recorder's view; on DDS a
        recorder subscribes to the topics instead)."""
        self._taps.append(callback)

    def pending(self) -> int:
        """Messages published and not delivered yet (delayed copies included)."""
        return len(self._queue) + len(self._later)

    def spin(self, timeout: float = 0.0) -> int:
        n = 0
        subs, callbacks = self._subs, self._callbacks
        later = self._later
        while later and later[0][0] <= self.clock.ticks:  # delayed copies now due, in the order they are due
            _, _, topic, msg, k = heapq.heappop(later)
            self._queue.append((topic, msg, k))
        while self._queue:
            generation, self._queue = self._queue, []
            inbox: dict[int, list[Any]] = {}
            for topic, msg, only in generation:
                for k in (only,) if only is not None else subs.get(topic, ()):
                    inbox.setdefault(k, []).append(msg)
            for k in sorted(inbox):
                cb = callbacks[k]
                for msg in inbox[k]:
                    cb(msg)
                n += len(inbox[k])
                if n > self.max_deliveries:
                    raise RuntimeError(f"the bus delivered {self.max_deliveries} messages in one spin without "
                                       f"running dry (last on {self._sub_topics[k]}); nodes are answering each "
                                       "other in a loop")
        self.delivered += n
        return n
