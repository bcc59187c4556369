"""``hrlctf hitl``: a launch file's processes in network namespaces of their own, the radio between base and
robots lossy and cut (thesis §3.4.6, §3.5.4: controllers on other machines over WiFi).

Hosts on one switch (:class:`~hrlctf.nodes.testbed.Testbed`): ``base`` runs the emulator and the planner
(the thesis's base station), ``robots`` the robots' controllers (or ``robot0``, ``robot1``, ... one per process
of controllers, e.g. one per robot with ``controller:<robot>``), ``sim`` the world (the physics, and the UAVs'
attitude loops, which on a real UAV run on its flight controller). Only the links between base and robots are
impaired (each robot host's own): ``hitl.loss`` of the packets each way, each packet held ``hitl.delay ±
hitl.jitter`` seconds each way, ``hitl.rate_kbit`` of bandwidth each way, and nothing at all during each of
``hitl.cuts`` (at simulated seconds, as the world's clock reaches them: :class:`WorldClock`). With
``hitl.robot_cpu`` each process of controllers runs under a CPU quota (:class:`~hrlctf.nodes.cpu_quota.CpuQuota`,
a Pi-like computer); every follower reports its realtime timer periods run and missed.
Cyclone DDS in every process binds the namespace's one interface and finds the others by unicast, without
multicast: the project's answer to the thesis's overlay subnet. Loss lands on DDS's reliable retransmission first
and on the waypoint protocol after it (waypoints sent again under their number, the heartbeat and hold,
docs/nodes.md).
"""

from __future__ import annotations

import dataclasses
import os
import re
import signal
import time
from collections.abc import Callable
from typing import Any

from ..game.config import ConfigError
from ..nodes.cpu_quota import CpuQuota, CpuQuotaError
from ..nodes.testbed import IFACE, Testbed, TestbedError, missing
from .launch import CLOCK_LINE, CLOCK_REPORT_S, LaunchError, launch
from .launch_config import ROBOT_NODE, LaunchConfig
from .messages import Outcome

__all__ = ["KillPlan", "WorldClock", "hosts_of", "hitl"]

_CLOCK = re.compile(CLOCK_LINE + r"([\d.]+) s at monotonic ([\d.]+)\n")


class WorldClock:
    """Where a realtime match's simulated clock is, from the lines its world's process ``world`` prints to its
    stderr file (``realtime clock: <s> s at monotonic <s>``, every :data:`~hrlctf.sim3d.launch.CLOCK_REPORT_S`
    simulated seconds). A world that cannot keep its real-time factor falls behind the wall clock; this follows
    the world, so a tool acting at simulated times (:class:`_Cuts`) acts when the world gets there."""

    def __init__(self, world: str, rtf: float = 1.0):
        self.world, self.rtf = world, rtf
        self.start: float | None = None  #: the monotonic time of simulated second 0 (None before it)
        self.last: tuple[float, float] | None = None  #: the newest report: (simulated s, monotonic s)
        self._offset = 0

    def read(self, errs: dict[str, Any]) -> None:
        """Take the reports written since the last call (``errs``: stderr files by process name, as
        :func:`~hrlctf.sim3d.launch.launch` gives them)."""
        f = errs.get(self.world)
        if f is None:
            return
        f.flush()
        with open(f.name, "rb") as r:
            r.seek(self._offset)
            data = r.read()
        end = data.rfind(b"\n") + 1  # a line being written is read next time
        self._offset += end
        for m in _CLOCK.finditer(data[:end].decode(errors="replace")):
            self.last = float(m.group(1)), float(m.group(2))
            if self.start is None:
                self.start = self.last[1] - self.last[0] / self.rtf

    def now(self) -> float | None:
        """The simulated time now: the newest report, plus the wall time since it at ``rtf`` (at most one report
        period: a world that stopped reporting is not assumed to have gone on); None before the clock started."""
        if self.last is None:
            return None
        sim, mono = self.last
        return sim + min((time.monotonic() - mono) * self.rtf, CLOCK_REPORT_S)


class KillPlan:
    """A ``watch`` for :func:`~hrlctf.sim3d.launch.launch` that kills processes with SIGKILL at wall-clock seconds
    after the realtime clock started (``plan``: ``[(seconds, process), ...]``), to try restarts. :attr:`killed`:
    process -> the monotonic time of its first kill; :attr:`killed_sim`: the world's simulated time then (a loaded
    machine's world may lag the wall clock by seconds)."""

    def __init__(self, plan: list[tuple[float, str]], world: str = "sim"):
        self.plan, self.clock = sorted(plan), WorldClock(world)
        self.killed: dict[str, float] = {}
        self.killed_sim: dict[str, float] = {}

    @property
    def start(self) -> float | None:
        """The monotonic time the realtime clock started (None before)."""
        return self.clock.start

    def __call__(self, errs: dict[str, Any], children: dict[str, Any]) -> None:
        self.clock.read(errs)
        if self.start is None:
            return
        while self.plan and time.monotonic() - self.start >= self.plan[0][0]:
            name = self.plan.pop(0)[1]
            if name not in self.killed:
                self.killed[name] = time.monotonic()
                self.killed_sim[name] = self.clock.now() or 0.0
            os.kill(children[name].pid, signal.SIGKILL)


def hosts_of(cfg: LaunchConfig) -> dict[str, str]:
    """Process name -> host: the world's process on ``sim``, each process of robots' controllers on a host of its
    own (``robots``, or ``robot0``, ``robot1``, ... when there are several), the rest on ``base``; a
    :class:`ConfigError` when the grouping cannot be split so."""
    world = cfg.process_of("world").name
    if not cfg.controllers_apart():
        raise ConfigError(f"process {world!r} runs the world and the controllers; hrlctf hitl needs the controllers "
                          "in a [[process]] of their own (the robots' host)")
    ctrl = [p.name for p in cfg.process if p.name != world and any(
        n == "controllers" or n.startswith(ROBOT_NODE) for n in p.nodes)]
    for node in ("emulator", "planner"):
        p = cfg.process_of(node).name
        if p == world or p in ctrl:
            raise ConfigError(f"node {node!r} is in process {p!r} with the {'world' if p == world else 'controllers'}"
                              "; hrlctf hitl needs it in a process of the base (not the world's or the controllers')")
    outside = [p.name for p in cfg.process if p.outside]
    if outside:
        raise ConfigError(f"process {outside[0]!r} is outside; hrlctf hitl starts every process in its namespace")
    robots = {c: "robots" if len(ctrl) == 1 else f"robot{i}" for i, c in enumerate(ctrl)}
    return {p.name: "sim" if p.name == world else robots.get(p.name, "base") for p in cfg.process}


def hitl(cfg: LaunchConfig, timeout: float = 120.0, log: Callable[[str], None] | None = None,
         on_testbed: Callable[[Testbed], None] | None = None) -> Outcome:
    """Play the match of ``cfg`` with its processes in network namespaces (see the module docstring); the
    namespaces are removed when it returns. ``on_testbed(testbed)`` is called once they are up."""
    why = missing(delay=cfg.hitl.delay > 0)
    if why is not None:
        raise LaunchError(f"hrlctf hitl: {why}")
    if cfg.transport.kind != "dds" or cfg.transport.isolate:
        raise ConfigError("hrlctf hitl needs transport.kind = 'dds' and transport.isolate = false (it makes the "
                          "namespaces itself)")
    home = hosts_of(cfg)
    hosts = ["base", "sim", *sorted({x for x in home.values() if x.startswith("robot")})]
    robots = hosts[2:]
    h = cfg.hitl
    try:
        bed = Testbed(hosts, prefix=h.prefix, subnet=h.subnet)
    except TestbedError as e:
        raise LaunchError(str(e)) from None
    with _DelayerReport(bed, log):
        run = dataclasses.replace(cfg, transport=dataclasses.replace(
            cfg.transport, interface=IFACE, peers=tuple(bed.address[x] for x in hosts)))
        try:
            for i, r in enumerate(robots):
                if h.loss:
                    bed.impair(r, "base", h.loss)
                if h.delay:
                    bed.delay(r, "base", h.delay, h.jitter, seed=cfg.match.seed * 1000 + i)
                if h.rate_kbit:
                    bed.limit(r, "base", h.rate_kbit)
        except TestbedError as e:
            raise LaunchError(str(e)) from None
        if log is not None:
            log(f"namespaces {', '.join(bed.namespace(x) + ' ' + bed.address[x] for x in hosts)}; between base and "
                f"robots, each way: loss {h.loss:.0%}, delay {h.delay * 1e3:g} ± {h.jitter * 1e3:g} ms, "
                f"bandwidth {f'{h.rate_kbit} kbit/s' if h.rate_kbit else 'unlimited'}")
        if on_testbed is not None:
            on_testbed(bed)
        cuts = _Cuts(bed, robots, h.cuts, cfg.match.rtf, cfg.process_of("world").name, log) if h.cuts else None
        quotas: dict[str, CpuQuota] = {}
        try:
            if h.robot_cpu:
                for name, host in home.items():
                    if host.startswith("robot"):
                        quotas[name] = CpuQuota(f"{h.prefix}_{host}", h.robot_cpu)
                if log is not None:
                    log(f"CPU quota {h.robot_cpu:g} of one CPU for {', '.join(quotas)}")

            def place(name: str, then: Callable[[], None]) -> Callable[[], None]:
                return bed.enter(home[name], quotas[name].enter(then) if name in quotas else then)

            out = launch(run, timeout, log, place=place, watch=cuts.watch if cuts is not None else None)
            kept = out.real_time_factor  # (the start, about half a second, weighs on a short match: not judged)
            if log is not None and out.sim_time >= 10.0 and kept < 0.9 * cfg.match.rtf:
                log(f"the world kept a real-time factor of {kept:.2f} of the {cfg.match.rtf:g} asked: this machine "
                    "is too slow or too loaded for this match in real time (the cuts followed the world's clock; "
                    "the links' delays and the timeouts of DDS are in wall time)")
            if log is not None:
                for name, q in quotas.items():
                    st = q.stats()
                    log(f"{name}: throttled in {st.get('nr_throttled', 0)} of {st.get('nr_periods', 0)} quota periods")
            return out
        except CpuQuotaError as e:
            raise LaunchError(f"hitl.robot_cpu: {e}") from None
        finally:
            for q in quotas.values():
                q.close()


class _DelayerReport:
    """The testbed as a context: closed at the end, then what each delayer did, logged."""

    def __init__(self, bed: Testbed, log: Callable[[str], None] | None):
        self.bed, self.log = bed, log

    def __enter__(self) -> Testbed:
        return self.bed

    def __exit__(self, *exc: object) -> None:
        self.bed.close()
        if self.log is not None:
            for (host, peer), c in sorted(self.bed.delayed.items()):
                self.log(f"delayed {c['packets']} packets between {host} and {peer} (at most {c['most_held']} held "
                         f"at once; {c['recovered']} whose notices were lost, {c['overflows']} overflows)")


class _Cuts:
    """Cuts the base-robots link at its simulated times, as the world's clock (:class:`WorldClock`) reaches them."""

    def __init__(self, bed: Testbed, robots: list[str], cuts: tuple[tuple[float, ...], ...], rtf: float, world: str,
                 log: Callable[[str], None] | None):
        self.bed, self.robots, self.log = bed, robots, log
        self.todo = [(s, "cut") for s, _ in cuts] + [(s + d, "restore") for s, d in cuts]
        self.todo.sort()
        self.clock = WorldClock(world, rtf)

    def watch(self, errs: dict[str, Any], children: dict[str, Any]) -> None:
        self.clock.read(errs)
        while self.todo and (now := self.clock.now()) is not None and self.todo[0][0] <= now:
            t, what = self.todo.pop(0)
            for r in self.robots:
                (self.bed.cut if what == "cut" else self.bed.restore)(r, "base")
            if self.log is not None:
                self.log(f"{what} the link between base and robots at {t:g} s simulated (the world's clock at "
                         f"{self.clock.now():.2f} s)")
