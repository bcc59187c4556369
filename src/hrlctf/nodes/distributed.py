"""The lockstep clock across processes: a :class:`Coordinator` (in the process that owns the physics) and a
:class:`Follower` in each other process, over a :class:`~hrlctf.nodes.dds.DdsBus`.

It runs the phases of each tick in the order :class:`~hrlctf.nodes.node.Lockstep` runs them in one process, and
a phase ends only when the whole graph is quiet: every message sent has been received and handled. Quiet is
decided by waves (Mattern's counting method): the coordinator asks every process to drain (take and handle
everything that arrived, then wait until its writers' samples are acknowledged by every matched reader) and to
report how many messages it has published and handled; two waves in a row with the same counts mean nothing was
in flight (a sample acknowledged before a process reported is in its reader's cache before the next wave, whose
drain would have changed a count). So a lockstep match over DDS is event for event the in-process match.

Start-up: each follower announces its readers and timers ("ready"), the coordinator sends the number of readers
of every topic in the graph ("expect"), and each process waits until each of its writers has matched them all
("matched"), so no reliable sample is published before its readers exist.
"""

from __future__ import annotations

import json
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from .bus import QoS
from .dds import DdsBus
from .interfaces import msg_type
from .node import Clock, Node
from .topics import CLOCK, Topic

__all__ = ["CONTROL", "REPORT", "Coordinator", "Follower", "LockstepError", "START_PHASE"]

CONTROL = Topic("/ctf/lockstep/control", "hrlctf_msgs/msg/Lockstep", QoS(transient_local=True, depth=1000))
REPORT = Topic("/ctf/lockstep/report", "hrlctf_msgs/msg/Lockstep", QoS(transient_local=True, depth=1000))
#: Phases at and above this run the nodes' start hooks (phase - START_PHASE is the hook's order).
START_PHASE = 1000
_Lockstep = msg_type(CONTROL.type)


class LockstepError(RuntimeError):
    """A process did not answer in time, or left."""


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
        bus.unacked_exempt |= {CONTROL.name, REPORT.name}  # only the graph's own messages must be in before a report
        self._own = 0  # protocol messages published / handled here (not counted)
        self._own_handled = 0

    def _send(self, pub: Any, kind: str, **kw: Any) -> None:
        self._own += 1
        header = _Lockstep().header
        header.stamp = self.clock.stamp()
        pub.publish(_Lockstep(header=header, kind=kind, process=self.process, **kw))

    def counts(self) -> tuple[int, int]:
        """(published, handled) messages of the graph's own topics so far."""
        return self.bus.published - self._own, self.bus.delivered - self._own_handled

    def drain(self) -> None:
        """Handle everything that has arrived and wait until every sample sent is acknowledged."""
        end = time.monotonic() + self.timeout
        while True:
            n = self.bus.spin()
            if not self.bus.wait_for_acks(max(0.0, end - time.monotonic())):
                raise LockstepError(f"{self.process}: samples not acknowledged within {self.timeout:g} s")
            if n == 0 and self.bus.spin() == 0:
                return
            if time.monotonic() > end:
                raise LockstepError(f"{self.process}: still busy after {self.timeout:g} s")

    def run_phase(self, tick: int, phase: int) -> None:
        """Run this process's timers of ``phase`` due at ``tick`` (or the start hooks)."""
        self.clock.ticks = max(self.clock.ticks, tick)
        if phase >= START_PHASE:
            for order, hook in self.hooks:
                if order == phase - START_PHASE:
                    hook()
            return
        for t in self.timers:
            if t.phase == phase and tick % t.period == 0:
                t.callback()

    def readers(self) -> dict[str, int]:
        return self.bus.reader_counts(exclude=(CONTROL.name, REPORT.name))


class Follower(_Member):
    """A process that runs its nodes' timers when the coordinator says so (see the module docstring)."""

    def __init__(self, process: str, bus: DdsBus, clock: Clock, nodes: list[Node], timeout: float = 30.0,
                 realtime: bool = False):
        super().__init__(process, bus, clock, nodes, timeout)
        self._control: deque = deque()
        self._pub = bus.publisher(REPORT.name, REPORT.type, REPORT.qos)
        bus.subscribe(CONTROL.name, CONTROL.type, CONTROL.qos, self._on_control)
        bus.on_receive = self._advance
        self.realtime = False  # switched on by the coordinator after the start
        self._due: list[int] = []
        if realtime:  # the realtime clock: this process's timers follow /clock
            bus.subscribe(CLOCK.name, CLOCK.type, CLOCK.qos, lambda m: None)

    def _advance(self, m: Any) -> None:
        """Keep this process's clock at the newest stamp it has seen (a message of tick n is handled at tick n)."""
        h = getattr(m, "header", None)
        st = h.stamp if h is not None else getattr(m, "clock", None)
        if st is not None:
            ticks = (st.sec * 1_000_000_000 + st.nanosec) // self.clock.dt_ns
            if ticks > self.clock.ticks:
                self.clock.ticks = ticks

    def _run_due(self) -> None:
        """Realtime: run each timer whose tick the clock has passed (once, however many periods it missed)."""
        n = self.clock.ticks
        for i, t in enumerate(self.timers):
            if self._due[i] <= n:
                t.callback()
                self._due[i] = (n // t.period + 1) * t.period

    def _on_control(self, m: Any) -> None:
        self._own_handled += 1
        self._control.append(m)

    def run(self) -> str:
        """Follow the coordinator until it stops the graph; returns its reason."""
        ready = json.dumps({"readers": self.readers(), "timers": sorted({(t.period, t.phase) for t in self.timers}),
                            "hooks": [h[0] for h in self.hooks]})
        expect: dict[str, int] | None = None
        last = 0.0
        heard = time.monotonic()  # the coordinator's last word
        while True:
            if expect is None and time.monotonic() - last > 0.2:
                self._send(self._pub, "ready", detail=ready)  # again and again until the coordinator hears it
                last = time.monotonic()
            self.bus.spin(0.002 if self.realtime else 0.02 if not self._control else 0.0)
            if self._control:
                heard = time.monotonic()
            while self._control:
                m = self._control.popleft()
                if m.kind == "expect" and expect is None:
                    expect = json.loads(m.detail)
                    self.bus.wait_matched(expect, self.timeout)
                    self._send(self._pub, "matched")
                elif m.kind == "phase":
                    self.run_phase(int(m.tick), int(m.phase))
                    self._report(m.round)
                elif m.kind == "query":
                    self._report(m.round)
                elif m.kind == "realtime":
                    self.realtime = True
                    self._due = [(self.clock.ticks // t.period + 1) * t.period for t in self.timers]
                elif m.kind == "stop":
                    self.drain()
                    return m.detail
            if self.realtime:
                self._run_due()
            if time.monotonic() - heard > self.timeout:  # it left or hangs: do not wait for ever
                raise LockstepError(f"{self.process}: no word from the coordinator in {self.timeout:g} s")

    def _report(self, rnd: int) -> None:
        self.drain()
        p, h = self.counts()
        self._send(self._pub, "report", round=rnd, published=p, handled=h)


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
        self.waves = 0
        self.phases = 0
        self._pub = bus.publisher(CONTROL.name, CONTROL.type, CONTROL.qos)
        bus.subscribe(REPORT.name, REPORT.type, REPORT.qos, self._on_report)
        self._remote: dict[tuple[int, int], list[str]] = {}
        self._remote_hooks: dict[int, list[str]] = {}
        self._quiet: tuple | None = None

    def _on_report(self, m: Any) -> None:
        self._own_handled += 1
        if m.kind == "ready" and m.process in self.followers:
            self._ready[m.process] = json.loads(m.detail)
        elif m.kind == "matched":
            self._matched.add(m.process)
        elif m.kind == "report":
            self._reports[m.process] = m

    def _wait(self, done: Callable[[], bool], what: Callable[[], str]) -> None:
        if not self.bus.spin_until(done, self.timeout):
            raise LockstepError(f"{what()} within {self.timeout:g} s")

    def start(self) -> None:
        """Wait until every follower is ready and every writer has matched every reader."""
        self._wait(lambda: set(self._ready) == set(self.followers),
                   lambda: f"no ready from {sorted(set(self.followers) - set(self._ready))}")
        expect = dict(self.readers())
        for info in self._ready.values():
            for topic, n in info["readers"].items():
                expect[topic] = expect.get(topic, 0) + n
            for period, phase in info["timers"]:
                self._remote.setdefault((period, phase), [])
            for h in info["hooks"]:
                self._remote_hooks.setdefault(h, [])
        for name, info in self._ready.items():
            for period, phase in info["timers"]:
                self._remote[(period, phase)].append(name)
            for h in info["hooks"]:
                self._remote_hooks[h].append(name)
        self._send(self._pub, "expect", detail=json.dumps(expect))
        self.bus.wait_matched(expect, self.timeout)
        self._wait(lambda: self._matched >= set(self.followers),
                   lambda: f"no match confirmed by {sorted(set(self.followers) - self._matched)}")
        self._quiet = self._vector()

    def _vector(self) -> tuple:
        return tuple([self.counts()] + [(r.published, r.handled) for r in (self._reports.get(f) for f in
                                                                           self.followers) if r is not None])

    def _wave(self, kind: str, **kw: Any) -> tuple:
        self._round += 1
        rnd = self._round
        self._send(self._pub, kind, round=rnd, **kw)
        def missing() -> list[str]:
            return [f for f in self.followers if f not in self._reports or self._reports[f].round != rnd]

        self._wait(lambda: not missing(), lambda: f"no report for round {rnd} from {missing()}")
        self.drain()
        self.waves += 1
        return self._vector()

    def phase(self, tick: int, phase: int) -> None:
        """Run ``phase`` of ``tick`` everywhere and wait until the graph is quiet."""
        self.phases += 1
        if phase >= START_PHASE:
            remote = bool(self._remote_hooks.get(phase - START_PHASE))
        else:
            remote = any(tick % p == 0 and ph == phase and names for (p, ph), names in self._remote.items())
        before = self._quiet
        if remote:
            self.run_phase(tick, phase)  # (no phase has timers in two processes; these run first if one did)
            self.drain()
            vec = self._wave("phase", tick=tick, phase=phase)  # the followers run it, then report
        else:
            self.run_phase(tick, phase)
            self.drain()
            vec = self._vector()
            if vec[0][0] == before[0][0]:  # nothing was published: nothing can be in flight
                self._quiet = vec
                return
        while True:
            if [c[0] for c in vec] == [c[0] for c in before]:  # nobody published since the graph was last quiet
                self._quiet = vec
                return
            nxt = self._wave("query", tick=tick)
            if nxt == vec:
                self._quiet = nxt
                return
            vec = nxt

    def run_realtime(self, stop: Callable[[], bool], rtf: float, max_ticks: int) -> int:
        """Pace the physics at ``rtf`` x wall-clock time, running this process's timers on their ticks (the others
        run theirs from ``/clock``), until ``stop()``; returns the control ticks that ran late (more than one
        period behind the wall clock)."""
        self._send(self._pub, "realtime")
        clock, bus, timers = self.clock, self.bus, self.timers
        periods = sorted({t.period for t in timers})
        dt = clock.dt_ns / 1e9
        t0, tick0, late = time.monotonic(), clock.ticks, 0
        while not stop():
            n = clock.ticks
            if n > max_ticks:
                raise LockstepError(f"the graph ran {n} ticks without stopping; this is a bug")
            k = min(p - n % p for p in periods)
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
            bus.spin()
        return late

    def stop(self, why: str) -> None:
        """Tell every follower the graph is done."""
        self._send(self._pub, "stop", detail=why)
        self.bus.wait_for_acks(self.timeout)
