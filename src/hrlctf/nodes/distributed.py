"""The lockstep clock across processes: a :class:`Coordinator` (in the process that owns the physics) and a
:class:`Follower` in each other process, over a :class:`~hrlctf.nodes.dds.DdsBus`.

It runs the phases of each tick in the order :class:`~hrlctf.nodes.node.Lockstep` runs them in one process, and
delivers in the in-process bus's generations (:class:`~hrlctf.nodes.bus.InprocBus`), by waves. A wave has a
stamp (the tick's simulated time plus the wave's number within the tick, in ns); in a wave every process delivers
what the graph sent before it (:meth:`~hrlctf.nodes.dds.DdsBus.begin_wave`: reader by reader in subscription
order), sends what that makes it send with the wave's stamp, waits until every sample is acknowledged by every
reader, and reports. The first wave of a phase runs its timers; a phase ends with the first wave in which nobody
sent anything. So a wave is one generation of the in-process bus, and however fast each sample travels, a
lockstep match over DDS is event for event the in-process match. A wave that only the coordinator's own readers
need (nobody else sent, and nobody else reads what it sent) runs in the coordinator alone.

Start-up: each follower announces its readers and timers ("ready"), the coordinator sends the number of readers
of every topic in the graph ("expect"), and each process waits until each of its writers has matched them all
and what it sent while starting is acknowledged ("matched"), so no reliable sample is published before its
readers exist and every process has what the others sent before the first wave.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from .bus import QoS
from .dds import DdsBus
from .interfaces import msg_type
from .node import Clock, Node, ns_of, ticks_to_next, time_msg
from .topics import CLOCK, Topic

__all__ = ["ALIVE", "CONTROL", "REPORT", "Coordinator", "Follower", "Heartbeat", "LockstepError", "START_PHASE"]

CONTROL = Topic("/ctf/lockstep/control", "hrlctf_msgs/msg/Lockstep", QoS(transient_local=True, depth=1000))
REPORT = Topic("/ctf/lockstep/report", "hrlctf_msgs/msg/Lockstep", QoS(transient_local=True, depth=1000))
#: Each process's heartbeat (:class:`Heartbeat`): it is alive, if busy.
ALIVE = Topic("/ctf/lockstep/alive", "hrlctf_msgs/msg/Lockstep", QoS(reliable=False, depth=1))
#: Phases at and above this run the nodes' start hooks (phase - START_PHASE is the hook's order).
START_PHASE = 1000
#: Seconds a rejoining process waits with no new reader matched before it takes part (discovery has settled).
SETTLE_S = 0.25
_Lockstep = msg_type(CONTROL.type)


class LockstepError(RuntimeError):
    """A process did not answer in time, or left."""


class Heartbeat:
    """Says "alive" on :data:`ALIVE` every ``period`` seconds from a thread of its own, so the others wait for this
    process while it is busy (a first call that compiles, a long decision) and give up only once it is silent for
    their timeout. ``coordinator`` marks the coordinator's heartbeat."""

    def __init__(self, bus: DdsBus, process: str, coordinator: bool = False, period: float = 1.0):
        bus.protocol_topics.add(ALIVE.name)
        self._bus = bus
        self._pub = bus.publisher(ALIVE.name, ALIVE.type, ALIVE.qos)
        self._msg = _Lockstep(kind="alive", process=process, detail="coordinator" if coordinator else "")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(float(period),), name="hrlctf-heartbeat",
                                        daemon=True)
        self._bus.write_uncounted(self._pub, self._msg)
        self._thread.start()

    def _run(self, period: float) -> None:
        while not self._stop.wait(period):
            self._bus.write_uncounted(self._pub, self._msg)

    def close(self) -> None:
        """Stop beating."""
        self._stop.set()
        self._thread.join()


class _Member:
    """What the coordinator and the followers share: the process's nodes on a DDS bus, and the counts."""

    def __init__(self, process: str, bus: DdsBus, clock: Clock, nodes: list[Node], timeout: float):
        self.process = process
        self.bus = bus
        self.clock = clock
        self.nodes = nodes
        self.timeout = float(timeout)
        self.timers = sorted((t for n in nodes for t in n.timers), key=lambda t: t.phase)
        self.hooks = sorted((h for n in nodes for h in getattr(n, "start_hooks", ())), key=lambda h: h[0])
        bus.protocol_topics |= {CONTROL.name, REPORT.name, ALIVE.name}  # never held, never waited for
        self._own = 0  # protocol messages published / handled here (not counted)
        self._own_handled = 0

    def _send(self, pub: Any, kind: str, stamp: int | None = None, **kw: Any) -> None:
        self._own += 1
        header = _Lockstep().header
        if stamp is None:
            header.stamp = self.clock.stamp()
        else:
            header.stamp = time_msg(stamp)
        pub.publish(_Lockstep(header=header, kind=kind, process=self.process, **kw))

    def nodes_ready(self) -> bool:
        """Whether each node here is ready (``ready()``, where a node has one: a planner has its map and state)."""
        return all(getattr(n, "ready", lambda: True)() for n in self.nodes)

    def counts(self) -> tuple[int, int]:
        """(published, handled) messages of the graph's own topics so far."""
        return self.bus.published - self._own, self.bus.delivered - self._own_handled

    def settle(self) -> None:
        """Wait until every sample this process sent is acknowledged by every reader."""
        if not self.bus.wait_for_acks(self.timeout):
            raise LockstepError(f"{self.process}: samples not acknowledged within {self.timeout:g} s")

    def wave(self, tick: int, stamp: int, phase: int | None = None) -> None:
        """Wave ``stamp``: deliver what was sent before it, run the timers of ``phase`` due at ``tick`` (or its
        start hooks) if one is given, and wait until what that sent is acknowledged."""
        self.clock.ticks = max(self.clock.ticks, tick)
        self.bus.begin_wave(stamp)
        if phase is not None:
            self.run_phase(tick, phase)
        self.settle()

    def run_phase(self, tick: int, phase: int) -> None:
        """Run this process's timers of ``phase`` due at ``tick`` (or the start hooks)."""
        if phase >= START_PHASE:
            for order, hook in self.hooks:
                if order == phase - START_PHASE:
                    hook()
            return
        for t in self.timers:
            if t.phase == phase and tick % t.period == 0:
                t.callback()

    def readers(self) -> dict[str, int]:
        return self.bus.reader_counts(exclude=(CONTROL.name, REPORT.name, ALIVE.name))


class Follower(_Member):
    """A process that runs its nodes' timers when the coordinator says so (see the module docstring)."""

    def __init__(self, process: str, bus: DdsBus, clock: Clock, nodes: list[Node], timeout: float = 30.0,
                 realtime: bool = False, rejoin: bool = False):
        super().__init__(process, bus, clock, nodes, timeout)
        self.nodes = list(nodes)
        self.rejoin = rejoin  # a restarted process joining a running realtime match
        self._control: deque = deque()
        self._pub = bus.publisher(REPORT.name, REPORT.type, REPORT.qos)
        bus.subscribe(CONTROL.name, CONTROL.type, CONTROL.qos, self._on_control)
        bus.subscribe(ALIVE.name, ALIVE.type, ALIVE.qos, self._on_alive)
        self._heard = time.monotonic()  # the coordinator's last word
        bus.on_receive = self._advance
        self.realtime = False  # switched on by the coordinator after the start
        self._due: list[int] = []
        #: realtime: timer periods run, and those missed (the process was late: a timer ran once for several)
        self.ran = self.missed = 0
        #: called once a rejoining process has joined the running match (its start hooks ran)
        self.on_joined: Callable[[], None] | None = None
        if realtime:  # the realtime clock: this process's timers follow /clock
            bus.subscribe(CLOCK.name, CLOCK.type, CLOCK.qos, lambda m: None)

    def _advance(self, m: Any) -> None:
        """Keep this process's clock at the newest stamp it has seen (a message of tick n is handled at tick n)."""
        h = getattr(m, "header", None)
        st = h.stamp if h is not None else getattr(m, "clock", None)
        if st is not None:
            ticks = ns_of(st) // self.clock.dt_ns
            if ticks > self.clock.ticks:
                self.clock.ticks = ticks

    def _run_due(self) -> None:
        """Realtime: run each timer whose tick the clock has passed (once, however many periods it missed: they are
        counted in :attr:`missed`, the runs in :attr:`ran`)."""
        n = self.clock.ticks
        for i, t in enumerate(self.timers):
            if self._due[i] <= n:
                self.missed += (n - self._due[i]) // t.period
                self.ran += 1
                t.callback()
                self._due[i] = (n // t.period + 1) * t.period

    def _on_control(self, m: Any) -> None:
        self._own_handled += 1
        self._heard = time.monotonic()
        self._control.append(m)

    def _on_alive(self, m: Any) -> None:
        self._own_handled += 1
        if m.detail == "coordinator":
            self._heard = time.monotonic()

    def _join_running(self) -> str | None:
        """Join a running realtime match (a restarted process): the coordinator's word that the clock runs (its
        last control message, kept for late readers), the clock heard, each node ready (``ready()``, where a node
        has one), and its writers' matches settled (no new reader for :data:`SETTLE_S`); then the start hooks run
        here alone. Returns the stop reason if the graph stopped meanwhile."""
        running = False
        end = time.monotonic() + self.timeout
        while not running or self.clock.ticks == 0 or not self.nodes_ready():
            self.bus.spin(0.02)
            while self._control:
                m = self._control.popleft()
                running = running or m.kind == "realtime"
                if m.kind == "stop":
                    return m.detail
            if time.monotonic() > end:
                raise LockstepError(f"{self.process}: could not rejoin the running match in {self.timeout:g} s "
                                    f"(the realtime clock {'runs' if running else 'not heard of'}, clock at tick "
                                    f"{self.clock.ticks})")
        seen, since = self.bus.matched_readers(), time.monotonic()
        while time.monotonic() - since < SETTLE_S:  # discovery: until no writer matches a new reader for a while
            self.bus.spin(0.02)
            now = self.bus.matched_readers()
            if now != seen:
                seen, since = now, time.monotonic()
            if time.monotonic() > end:
                raise LockstepError(f"{self.process}: its writers kept matching new readers for {self.timeout:g} s")
        for _, hook in self.hooks:
            hook()
            self.bus.spin(0.0)
        self.bus.end_waves()
        self.realtime = True
        self._due = [(self.clock.ticks // t.period + 1) * t.period for t in self.timers]
        if self.on_joined is not None:
            self.on_joined()
        return None

    def run(self) -> str:
        """Follow the coordinator until it stops the graph; returns its reason."""
        if self.rejoin and (why := self._join_running()) is not None:
            return why
        ready = json.dumps({"readers": self.readers(), "timers": sorted({(t.period, t.phase) for t in self.timers}),
                            "hooks": [h[0] for h in self.hooks]})
        expect: dict[str, int] | None = {} if self.rejoin else None  # a rejoining process has matched already
        last = 0.0
        began = time.monotonic()
        while True:
            if expect is None and not self.nodes_ready() and time.monotonic() - began > self.timeout:
                raise LockstepError(f"{self.process}: its nodes were not ready within {self.timeout:g} s (a planner "
                                    "needs the map and the state from the emulator)")
            if expect is None and time.monotonic() - last > 0.2 and self.nodes_ready():
                # again and again until the coordinator hears it; only once the nodes are ready: a planner whose
                # map came late (transient-local history reaches a new reader on its own) would decide on nothing
                self._send(self._pub, "ready", detail=ready)
                last = time.monotonic()
            self.bus.spin(0.002 if self.realtime else 0.02 if not self._control else 0.0)
            if time.monotonic() - self._heard > self.timeout:  # it left or hangs: do not wait for ever
                raise LockstepError(f"{self.process}: no word from the coordinator in {self.timeout:g} s")
            while self._control:
                m = self._control.popleft()
                if m.kind == "expect" and expect is None:
                    expect = json.loads(m.detail)
                    self.bus.wait_matched(expect, self.timeout)
                    self.settle()
                    self._send(self._pub, "matched")
                elif m.kind in ("phase", "wave") and not self.rejoin:
                    self.wave(int(m.tick), ns_of(m.header.stamp), int(m.phase) if m.kind == "phase" else None)
                    p, h = self.counts()
                    self._send(self._pub, "report", round=m.round, published=p, handled=h)
                elif m.kind == "realtime":
                    self.bus.end_waves()
                    self.realtime = True
                    self._due = [(self.clock.ticks // t.period + 1) * t.period for t in self.timers]
                elif m.kind == "stop":
                    self.bus.end_waves()
                    self.settle()
                    return m.detail
            if self.realtime:
                self._run_due()


class Coordinator(_Member):
    """Runs the clock for the whole graph: the physics and its own nodes here, the others' timers by message."""

    def __init__(self, process: str, bus: DdsBus, clock: Clock, nodes: list[Node], followers: list[str],
                 physics: Callable[[int], None], timeout: float = 30.0):
        super().__init__(process, bus, clock, nodes, timeout)
        self.followers = list(followers)
        self.physics = physics
        self._reports: dict[str, Any] = {}
        self._ready: dict[str, dict] = {}
        self._matched: set[str] = set()
        self._round = 0
        self.waves = 0  #: waves the followers took part in
        self.local_waves = 0  #: waves in this process alone
        self.phases = 0
        self._pub = bus.publisher(CONTROL.name, CONTROL.type, CONTROL.qos)
        bus.subscribe(REPORT.name, REPORT.type, REPORT.qos, self._on_report)
        bus.subscribe(ALIVE.name, ALIVE.type, ALIVE.qos, self._on_alive)
        self._heard: dict[str, float] = {}  # each follower's last word
        #: (period, phase) of the followers' timers, and the orders of their start hooks
        self.remote_timers: set[tuple[int, int]] = set()
        self.remote_hooks: set[int] = set()
        self._remote_readers: set[str] = set()  # topics some other process reads
        self._sent: dict[str, int] = {f: 0 for f in self.followers}  # each follower's published count
        self._tick = -1
        self._wave_no = 0

    def _on_alive(self, m: Any) -> None:
        self._own_handled += 1
        self._heard[m.process] = time.monotonic()

    def _on_report(self, m: Any) -> None:
        self._own_handled += 1
        self._heard[m.process] = time.monotonic()
        if m.kind == "ready" and m.process in self.followers:
            self._ready[m.process] = json.loads(m.detail)
        elif m.kind == "matched":
            self._matched.add(m.process)
        elif m.kind == "report":
            self._reports[m.process] = m

    def _wait(self, done: Callable[[], bool], what: str, waiting_for: Callable[[], list[str]]) -> None:
        """Spin until ``done()``; fail once a process still ``waiting_for`` has been silent for the timeout."""
        start = time.monotonic()
        while not done():
            self.bus.spin(0.05)
            now = time.monotonic()
            silent = [f for f in waiting_for() if now - max(start, self._heard.get(f, 0.0)) > self.timeout]
            if silent:
                raise LockstepError(f"{what} from {silent}: silent for {self.timeout:g} s")

    def start(self) -> None:
        """Wait until this process's nodes and every follower are ready and every writer has matched every reader."""
        if not self.bus.spin_until(self.nodes_ready, self.timeout):
            raise LockstepError(f"{self.process}: its nodes were not ready within {self.timeout:g} s")
        self._wait(lambda: set(self._ready) == set(self.followers), "no ready",
                   lambda: sorted(set(self.followers) - set(self._ready)))
        expect = self.readers()
        for info in self._ready.values():
            for topic, n in info["readers"].items():
                expect[topic] = expect.get(topic, 0) + n
                self._remote_readers.add(topic)
            self.remote_timers |= {(int(period), int(phase)) for period, phase in info["timers"]}
            self.remote_hooks |= {int(h) for h in info["hooks"]}
        self._send(self._pub, "expect", detail=json.dumps(expect))
        self.bus.wait_matched(expect, self.timeout)
        self.settle()
        self._wait(lambda: self._matched >= set(self.followers), "no match confirmed",
                   lambda: sorted(set(self.followers) - self._matched))

    def _stamp(self, tick: int) -> int:
        """The next wave's stamp: the tick's time plus the wave's number within the tick."""
        if tick != self._tick:
            self._tick, self._wave_no = tick, 0
        self._wave_no += 1
        if self._wave_no >= self.clock.dt_ns:
            raise LockstepError(f"tick {tick} needed {self._wave_no} waves; nodes are answering each other in a loop")
        return tick * self.clock.dt_ns + self._wave_no

    def _run_wave(self, tick: int, phase: int | None, remote: bool) -> tuple[bool, bool]:
        """One wave, with the followers if ``remote``; returns whether anybody sent anything in it, and whether a
        follower did."""
        stamp = self._stamp(tick)
        if not remote:
            self.local_waves += 1
            self.wave(tick, stamp, phase)
            return bool(self.bus.sent_topics), False
        self._round += 1
        rnd = self._round
        if phase is None:
            self._send(self._pub, "wave", stamp, round=rnd, tick=tick)
        else:
            self._send(self._pub, "phase", stamp, round=rnd, tick=tick, phase=phase)
        self.wave(tick, stamp, phase)

        def missing() -> list[str]:
            return [f for f in self.followers if f not in self._reports or self._reports[f].round != rnd]

        self._wait(lambda: not missing(), f"no report for round {rnd}", missing)
        self.waves += 1
        followers_sent = False
        for f in self.followers:
            p = int(self._reports[f].published)
            if p != self._sent[f]:
                followers_sent, self._sent[f] = True, p
        return followers_sent or bool(self.bus.sent_topics), followers_sent

    def phase(self, tick: int, phase: int) -> None:
        """Run ``phase`` of ``tick`` everywhere, wave after wave, until a wave in which nobody sent anything."""
        self.phases += 1
        if phase >= START_PHASE:
            remote = phase - START_PHASE in self.remote_hooks
        else:
            remote = any(tick % p == 0 and ph == phase for (p, ph) in self.remote_timers)
        sent, followers_sent = self._run_wave(tick, phase, remote)
        while sent:
            # the next wave needs the followers if one of them sent, or reads what this process sent
            remote = followers_sent or bool(self.bus.sent_topics & self._remote_readers)
            sent, followers_sent = self._run_wave(tick, None, remote)

    def run_realtime(self, stop: Callable[[], bool], rtf: float, max_ticks: int,
                     report: Callable[[], None] | None = None, report_period: int = 0) -> int:
        """Pace the physics at ``rtf`` x wall-clock time, running this process's timers on their ticks (the others
        run theirs from ``/clock``), until ``stop()``; returns the control ticks that ran late (more than one
        period behind the wall clock). ``report()`` is called whenever the clock passes a multiple of
        ``report_period`` ticks (when given)."""
        self._send(self._pub, "realtime")
        self.bus.end_waves()
        clock, bus, timers = self.clock, self.bus, self.timers
        periods = sorted({t.period for t in timers})
        dt = clock.dt_ns / 1e9
        t0, tick0, late = time.monotonic(), clock.ticks, 0
        while not stop():
            n = clock.ticks
            if n > max_ticks:
                raise LockstepError(f"the graph ran {n} ticks without stopping; this is a bug")
            k = ticks_to_next(n, periods)
            due = t0 + (n + k - tick0) * dt / rtf
            while (left := due - time.monotonic()) > 0:
                bus.spin(min(left, 0.01))
            if -left > k * dt / rtf:
                late += 1
            self.physics(k)
            clock.ticks = n = n + k
            for t in timers:
                if n % t.period == 0:
                    t.callback()
            if report is not None and (n - k) // report_period != n // report_period:
                report()
            bus.spin()
        return late

    def stop(self, why: str) -> None:
        """Tell every follower the graph is done."""
        self.bus.end_waves()
        self._send(self._pub, "stop", detail=why)
        self.bus.wait_for_acks(self.timeout)
