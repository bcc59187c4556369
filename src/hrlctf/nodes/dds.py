"""The DDS bus: the same :class:`~hrlctf.nodes.bus.Bus` over Cyclone DDS, on the wire as ROS 2 puts it.

Topic ``/a/b`` is the DDS topic ``rt/a/b`` with the type ``pkg::msg::dds_::Type_`` (:mod:`hrlctf.nodes.dds_types`)
in XCDR1, so ROS 2 nodes on the same domain (``rmw_cyclonedds_cpp``, or any RMW that speaks DDS) see our topics
and we see theirs. QoS maps one to one (reliability, durability, keep-last depth).

The network: :func:`cyclone_config` writes Cyclone's XML for one network interface (``lo`` by default), no
multicast, and unicast discovery of the listed peers (``127.0.0.1`` by default) — every sample goes to those
addresses only. Cyclone still *listens* on all addresses for discovery (it has no bind-address setting);
``hrlctf launch --isolate`` runs the graph in a network namespace that holds only ``lo`` where that matters.
Needs ``cyclonedds`` (``pip install 'hrlctf[nodes]'``).
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Sequence
from typing import Any
from xml.sax.saxutils import escape

from .bus import Bus, BusError, Publisher, QoS
from .dds_types import dds_type, from_dds, import_cyclonedds, to_dds

__all__ = ["DdsBus", "cyclone_config", "dds_qos", "MAX_DOMAIN", "LOCKSTEP_DEPTH"]

MAX_DOMAIN = 232  #: the largest DDS domain id whose ports stay below 65536 (RTPS port mapping)
_DOMAINS: dict[int, tuple[Any, str]] = {}  # a process opens each domain once (Cyclone's rule); buses share it
_IFACE = re.compile(r"^[A-Za-z0-9_.:-]{1,15}$")
_HOST = re.compile(r"^[A-Za-z0-9_.:\[\]-]{1,253}$")
LOCKSTEP_DEPTH = 1000  #: the least history a reader keeps under the lockstep clock
#: A wave holds back samples stamped from its own stamp to this much later (ns): an hour of simulated time, far
#: beyond the next wave; an outside program's samples carry wall-clock time (decades since 1970) and pass.
HOLD_SPAN_NS = 3600 * 10**9


def cyclone_config(interface: str = "lo", peers: Sequence[str] = ("127.0.0.1",), max_participants: int = 64,
                   fast_acks: bool = True) -> str:
    """Cyclone DDS's XML configuration: one interface, no multicast, unicast discovery of ``peers``. ``fast_acks``
    (the lockstep clock's, which waits for every sample's acknowledgement each wave): writers ask for
    acknowledgements every 100 µs and readers answer at once. Without it (a realtime graph, over a radio link)
    writers ask every 20 ms: the fast setting sends thousands of packets a second, Cyclone's default 100 ms leaves a
    lost sample unrepaired for longer (docs/performance.md, "Links")."""
    if not _IFACE.match(interface):
        raise BusError(f"transport.interface = {interface!r} is not allowed; expected a network interface name "
                       "such as lo or eth0")
    for p in peers:
        if not _HOST.match(p):
            raise BusError(f"transport.peers entry {p!r} is not allowed; expected a host name or an IP address")
    if not 1 <= max_participants <= 120:
        raise BusError(f"max_participants = {max_participants} is not allowed; expected 1..120")
    peer_xml = "".join(f'<Peer address="{escape(p)}"/>' for p in peers)
    return (
        '<CycloneDDS><Domain id="any"><General>'
        f'<Interfaces><NetworkInterface name="{escape(interface)}"/></Interfaces>'
        "<AllowMulticast>false</AllowMulticast></General>"
        f"<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>{max_participants}"
        f"</MaxAutoParticipantIndex><Peers>{peer_xml}</Peers></Discovery>"
        + ('<Internal><HeartbeatInterval min="100us" minsched="100us" max="50ms">100us</HeartbeatInterval>'
           "<AckDelay>0ms</AckDelay></Internal>" if fast_acks else
           '<Internal><HeartbeatInterval min="5ms" minsched="10ms" max="200ms">20ms</HeartbeatInterval></Internal>')
        + "</Domain></CycloneDDS>"
    )


def dds_qos(q: QoS, depth: int | None = None) -> Any:
    """The Cyclone ``Qos`` of ``q`` (XCDR1 data representation, as ROS 2 uses); ``depth`` replaces its history
    depth (a reader's own)."""
    import_cyclonedds()
    from cyclonedds.core import Policy
    from cyclonedds.qos import Qos
    from cyclonedds.util import duration

    return Qos(
        Policy.Reliability.Reliable(duration(seconds=1)) if q.reliable else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal if q.transient_local else Policy.Durability.Volatile,
        Policy.History.KeepLast(q.depth if depth is None else depth),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


class DdsBus(Bus):
    """A bus on DDS ``domain`` (0..232) over ``interface`` with unicast ``peers``.

    :meth:`spin` takes every sample that has arrived (waiting up to ``timeout`` seconds for the first) and calls
    the subscribers; a sample that does not fit its type (:func:`~hrlctf.nodes.interfaces.check`) is counted in
    :attr:`rejected` and not delivered. Samples are delivered reader by reader in subscription order, each in
    the order it received them.

    The lockstep clock (:mod:`hrlctf.nodes.distributed`) runs the graph in waves: :meth:`begin_wave` stamps what
    this process sends from then on with the wave's stamp (the DDS source timestamp: the simulated time of the
    tick plus the wave's number within it, in ns) and holds back every sample of this wave or a later one, so a
    wave delivers exactly what the graph sent before it, in the order above, however fast each sample
    travelled. Samples of other stamps (an outside program's) are delivered as they come. With
    ``reliable_only`` (the lockstep clock) best-effort topics are sent reliably too (a best-effort ROS 2
    subscriber still matches a reliable writer), and readers and writers keep at least ``LOCKSTEP_DEPTH``
    samples, so nothing sent in one wave is lost before the next takes it, nor replaced in a writer's history
    before a lost packet is resent. ``fast_acks``: :func:`cyclone_config`'s (the lockstep clock's; a realtime
    graph runs without it).
    """

    def __init__(self, domain: int = 0, interface: str = "lo", peers: Sequence[str] = ("127.0.0.1",),
                 check_messages: bool = True, reliable_only: bool = False, fast_acks: bool = True):
        super().__init__(check_messages)
        self.check_published = False
        self.reliable_only = reliable_only
        if isinstance(domain, bool) or not isinstance(domain, int) or not 0 <= domain <= MAX_DOMAIN:
            raise BusError(f"transport.domain = {domain!r} is not allowed; expected an integer in 0..{MAX_DOMAIN}")
        import_cyclonedds()
        from cyclonedds.core import WaitSet
        from cyclonedds.domain import Domain, DomainParticipant

        self.domain_id = domain
        self.config = cyclone_config(interface, peers, fast_acks=fast_acks)
        known = _DOMAINS.get(domain)
        if known is None:
            known = _DOMAINS[domain] = (Domain(domain, self.config), self.config)
        elif known[1] != self.config:
            raise BusError(f"DDS domain {domain} is already open in this process with another configuration "
                           "(interface, peers); use the same, or another domain")
        self._domain = known[0]
        self.participant = DomainParticipant(domain)
        self._waitset = WaitSet(self.participant)
        self._topics: dict[str, Any] = {}
        self._writers: dict[int, Any] = {}
        self._unacked: dict[int, Any] = {}  # writers that wrote since the last wait_for_acks
        #: topics whose samples wait_for_acks does not wait for and waves never hold (the lockstep protocol's own)
        self.protocol_topics: set[str] = set()
        self._readers: list[tuple[Any, str, Callable[[Any], None]]] = []
        self._conds: list[Any] = []  # each reader's "unread samples" condition
        self._inbox: list[list[tuple[int, Any]]] = []  # each reader's samples taken, not delivered: (stamp, sample)
        self._reader_topics: list[str] = []
        #: the wave's stamp (ns) while the lockstep clock runs waves (:meth:`begin_wave`); else None
        self.stamp: int | None = None
        #: topics this process has published on since the last :meth:`begin_wave`
        self.sent_topics: set[str] = set()
        self.rejected = 0
        #: called with each message before its subscribers (the lockstep follower reads the sender's clock here)
        self.on_receive: Callable[[Any], None] | None = None
        self.published = 0
        self.delivered = 0

    def _topic(self, topic: str, msgtype: str) -> Any:
        from cyclonedds.topic import Topic

        t = self._topics.get(topic)
        if t is None:
            t = self._topics[topic] = Topic(self.participant, "rt" + topic, dds_type(msgtype))
        return t

    def _add_publisher(self, pub: Publisher) -> None:
        from cyclonedds.pub import DataWriter

        topic = self._topic(pub.topic, pub.type)
        q = self._qos(pub.qos)  # lockstep: a deep history, so a sample to resend is never replaced by a newer one
        depth = max(q.depth, LOCKSTEP_DEPTH) if self.reliable_only else None
        self._writers[id(pub)] = DataWriter(self.participant, topic, qos=dds_qos(q, depth))

    def _add_subscription(self, topic: str, msgtype: str, qos: QoS, callback: Callable[[Any], None],
                          radio: bool = True) -> None:  # the network is the link: ``radio`` changes nothing
        from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState
        from cyclonedds.sub import DataReader

        q = self._qos(qos)
        depth = max(q.depth, LOCKSTEP_DEPTH) if self.reliable_only else None
        reader = DataReader(self.participant, self._topic(topic, msgtype), qos=dds_qos(q, depth))
        cond = ReadCondition(reader, SampleState.NotRead | ViewState.Any | InstanceState.Any)
        self._waitset.attach(cond)
        self._readers.append((reader, msgtype, callback))
        self._conds.append(cond)
        self._inbox.append([])
        self._reader_topics.append(topic)

    def _qos(self, q: QoS) -> QoS:
        return QoS(True, q.transient_local, q.depth) if self.reliable_only and not q.reliable else q

    def _send(self, pub: Publisher, msg: Any) -> None:
        w = self._writers[id(pub)]
        if pub.topic in self.protocol_topics or self.stamp is None:
            w.write(to_dds(msg))
        else:
            w.write(to_dds(msg), timestamp=self.stamp)
            self.sent_topics.add(pub.topic)
        if pub.topic not in self.protocol_topics:
            self._unacked[id(pub)] = w
        self.published += 1

    def write_uncounted(self, pub: Publisher, msg: Any) -> None:
        """Send ``msg`` on ``pub`` now, without a stamp and outside every count (safe from another thread)."""
        self._writers[id(pub)].write(to_dds(msg))

    def begin_wave(self, stamp: int) -> int:
        """Start the lockstep wave ``stamp`` (ns of simulated time): send with it from now on, and deliver
        everything sent before it. Returns how many samples were delivered."""
        if self.stamp is not None and stamp <= self.stamp:
            raise BusError(f"wave stamp {stamp} is not after the last one ({self.stamp})")
        self.stamp = int(stamp)
        self.sent_topics = set()
        return self.spin()

    def end_waves(self) -> None:
        """Leave the lockstep waves: deliver every sample as it comes, and send without a stamp."""
        self.stamp = None
        self.spin()

    def spin(self, timeout: float = 0.0) -> int:
        from cyclonedds.util import duration

        self._take()
        n = self._deliver()
        if n == 0 and timeout > 0:
            self._waitset.wait(duration(seconds=timeout))
            self._take()
            n = self._deliver()
        return n

    def spin_until(self, done: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``done()`` or ``timeout`` seconds have passed; returns ``done()``."""
        end = time.monotonic() + timeout
        while not done():
            left = end - time.monotonic()
            if left <= 0:
                return done()
            self.spin(min(left, 0.05))
        return True

    def wait_for_acks(self, timeout: float) -> bool:
        """Wait until every matched reader has acknowledged every sample written here; False after ``timeout`` s."""
        from cyclonedds.util import duration

        end = time.monotonic() + timeout
        while self._unacked:
            key, w = next(iter(self._unacked.items()))
            left = max(0.0, end - time.monotonic())
            try:
                acked = w.wait_for_acks(duration(seconds=left))
            except AttributeError:  # cyclonedds 0.10-11 raises this instead of returning False on a timeout
                acked = False
            if not acked:
                return False
            del self._unacked[key]
        return True

    def reader_counts(self, exclude: Sequence[str] = ()) -> dict[str, int]:
        """Readers on this bus per topic (a subscription is one reader)."""
        out: dict[str, int] = {}
        for name in self._reader_topics:
            if name not in exclude:
                out[name] = out.get(name, 0) + 1
        return out

    def wait_matched(self, expect: dict[str, int], timeout: float) -> None:
        """Wait until each writer here has matched the ``expect`` ed number of readers of its topic."""
        end = time.monotonic() + timeout
        for w in self._writers.values():
            topic = w.topic.name[2:]
            want = expect.get(topic, 0)
            while w.get_publication_matched_status().current_count < want:
                if time.monotonic() > end:
                    have = w.get_publication_matched_status().current_count
                    raise BusError(f"{topic}: {have} of its {want} readers matched within {timeout:g} s")
                time.sleep(0.005)

    def matched_readers(self) -> dict[str, int]:
        """Per topic written here: how many readers its writer has matched."""
        return {w.topic.name[2:]: w.get_publication_matched_status().current_count for w in self._writers.values()}

    def writers_of(self, topic: str) -> int:
        """How many writers the readers of ``topic`` here have matched (the most of any one reader)."""
        return max((r.get_subscription_matched_status().current_count
                    for (r, _, _), name in zip(self._readers, self._reader_topics, strict=True) if name == topic),
                   default=0)

    def _take(self) -> None:
        for k, ((reader, _, _), cond) in enumerate(zip(self._readers, self._conds, strict=True)):
            if not cond.triggered:
                continue
            box = self._inbox[k]
            for sample in reader.take(N=256):
                if hasattr(sample, "__idl_typename__"):  # not an invalid sample (e.g. a disposed instance)
                    box.append((sample.sample_info.source_timestamp, sample))

    def _deliver(self) -> int:
        from .interfaces import check

        n = 0
        stamp, span = self.stamp, HOLD_SPAN_NS
        for k, (_, msgtype, callback) in enumerate(self._readers):
            box = self._inbox[k]
            if not box:
                continue
            ready, held = box, []
            if stamp is not None and self._reader_topics[k] not in self.protocol_topics:
                ready = []  # hold back this wave's samples and later ones
                for x in box:
                    (held if stamp <= x[0] < stamp + span else ready).append(x)
            self._inbox[k] = held
            for _, sample in ready:
                msg = from_dds(sample, msgtype)
                if self.check_messages and check(msg):
                    self.rejected += 1
                    continue
                if self.on_receive is not None:
                    self.on_receive(msg)
                callback(msg)
                n += 1
        self.delivered += n
        return n

    def close(self) -> None:
        """Leave the domain (readers, writers and the participant are deleted)."""
        self._readers.clear()
        self._inbox.clear()
        self._reader_topics.clear()
        self._writers.clear()
        self._topics.clear()
        self.participant = None
        self._waitset = None
        self._domain = None
