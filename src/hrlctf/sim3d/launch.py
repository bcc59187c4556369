"""``hrlctf launch``: a 3D match as a node graph in several processes over DDS (or in one, in process).

:func:`run_process` builds the nodes of one ``[[process]]`` of a :class:`~hrlctf.sim3d.launch_config.LaunchConfig`
on a :class:`~hrlctf.nodes.dds.DdsBus` and runs them: the process holding the world coordinates the lockstep
clock (:class:`~hrlctf.nodes.distributed.Coordinator`), the others follow. The emulator builds the game from the
game config and the seed (the 2D game's own reset, as :class:`~hrlctf.sim3d.match.Sim3DMatch` does); the world
and the planner build theirs from the map and the state it publishes.

:func:`launch` starts one child process per ``[[process]]``, each in its own process group and killed with its
parent, waits for them, and returns the outcome; a child that fails is named with the tail of its stderr, and
the others are stopped. Ctrl-C or SIGTERM stops every child. A process marked ``outside`` is left to a program of
the user's (realtime clock): it is not started and the clock does not wait for it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..game.config import ConfigError, from_dict, to_dict
from ..game.engine import Engine
from .config import SimConfig
from .launch_config import (
    MAX_RESTARTS,
    LaunchConfig,
    MatchSettings,
    ProcessSettings,
    RecordSettings,
    TransportSettings,
)
from .messages import Outcome

__all__ = ["run_process", "launch", "LaunchError", "save_launch", "read_saved_launch"]


class LaunchError(RuntimeError):
    """A process of the graph failed (the message names it and gives the tail of its stderr)."""


def save_launch(cfg: LaunchConfig, path: str | Path) -> None:
    """Write the resolved launch config as JSON (what each child process reads)."""
    Path(path).write_text(json.dumps(cfg.to_dict()))


def read_saved_launch(path: str | Path) -> LaunchConfig:
    """The launch config :func:`save_launch` wrote."""
    d = json.loads(Path(path).read_text())
    return LaunchConfig(game=from_dict(type(LaunchConfig().game), d["game"], "game"),
                        sim=from_dict(SimConfig, d["sim"], "sim"), match=from_dict(MatchSettings, d["match"], "match"),
                        transport=from_dict(TransportSettings, d["transport"], "transport"),
                        process=tuple(from_dict(ProcessSettings, p, "process") for p in d["process"]),
                        record=from_dict(RecordSettings, d["record"], "record"))


def _latched(bus: Any, topic: Any, timeout: float, what: str) -> Any:
    got: list[Any] = []
    bus.subscribe(topic.name, topic.type, topic.qos, got.append)
    if not bus.spin_until(lambda: bool(got), timeout):
        raise LaunchError(f"{what}: nothing on {topic.name} within {timeout:g} s (is the emulator running?)")
    return got[-1]


def _alone(bus: Any, what: str) -> None:
    """Refuse a domain where another graph runs: its map or state would be taken for ours."""
    for topic in ("/ctf/map", "/ctf/state"):
        n = bus.writers_of(topic)
        if n > 1:
            raise LaunchError(f"{what}: {n} writers of {topic} on DDS domain {bus.domain_id}; another graph runs "
                              "there: give this one another transport.domain")


def run_process(cfg: LaunchConfig, name: str, timeout: float = 60.0, on_ready: Callable[[], None] | None = None,
                rejoin: bool = False, state_dir: str | Path | None = None) -> Outcome | None:
    """Build and run the nodes of process ``name``; the coordinator's process returns the match's outcome.
    ``rejoin``: the process was restarted and joins the running match (realtime clock). ``state_dir``: where the
    emulator saves its referee state (``<process>.emulator.npz``) and, rejoining, resumes from it."""
    from ..nodes.dds import DdsBus
    from ..nodes.distributed import Heartbeat

    procs = {p.name: p for p in cfg.process}
    if name not in procs:
        raise ConfigError(f"process {name!r} is not in the launch file; expected one of {', '.join(procs)}")
    proc = procs[name]
    if proc.outside:
        raise ConfigError(f"process {name!r} has outside = true in the launch file: a program of your own runs its "
                          f"nodes ({', '.join(proc.nodes)}); set outside = false to run hrlctf's")
    marks = {"start" if _TOOK_OVER is not None else "start and imports": _process_age()}
    t = cfg.transport
    # lockstep: no sample may be lost, and every wave waits for acknowledgements (fast ones); realtime: Cyclone's
    # own pace of acknowledgements, which a lossy, delayed radio link (hrlctf hitl) can carry
    bus = DdsBus(t.domain, t.interface, t.peers, reliable_only=True, fast_acks=cfg.match.clock == "lockstep")
    beat = Heartbeat(bus, name, coordinator="world" in proc.nodes)  # the others wait while this one builds
    marks["DDS"] = _process_age()
    try:
        return _run_nodes(cfg, proc, bus, on_ready, timeout, rejoin, state_dir, marks)
    finally:
        beat.close()
        bus.close()


def _process_age() -> float:
    """Seconds since this process started (Linux: from /proc; elsewhere since this module was imported), or since a
    standby was told to take over."""
    if _TOOK_OVER is not None:
        return time.monotonic() - _TOOK_OVER
    try:
        start = int(open("/proc/self/stat").read().rsplit(")", 1)[1].split()[19]) / os.sysconf("SC_CLK_TCK")
        return time.clock_gettime(time.CLOCK_BOOTTIME) - start
    except (OSError, ValueError, IndexError, AttributeError):
        return time.monotonic() - _IMPORTED


_IMPORTED = time.monotonic()
#: a realtime world prints where its clock is (``realtime clock: <s> s at monotonic <s>``) every this many
#: simulated seconds, for tools that act at simulated times (:class:`~hrlctf.sim3d.hitl.WorldClock`)
CLOCK_REPORT_S = 0.1
CLOCK_LINE = "realtime clock: "
_TOOK_OVER: float | None = None  # when a standby was told to take over (its age counts from then)


def _run_nodes(cfg: LaunchConfig, proc: ProcessSettings, bus: Any, on_ready: Callable[[], None] | None,
               timeout: float, rejoin: bool = False, state_dir: str | Path | None = None,
               marks: dict[str, float] | None = None) -> Outcome | None:
    from ..nodes.distributed import START_PHASE, Coordinator, Follower
    from ..nodes.node import Clock, ticks_to_next
    from ..nodes.topics import GAME
    from . import wire
    from .bodies import RemoteBodies
    from .controllers import GroundController, QuadController
    from .emulator import CTFEmulator
    from .graph import ControllerNode, EmulatorNode, PlannerNode, WorldNode
    from .launch_config import ROBOT_NODE
    from .match import policy_seeds
    from .planner import Planner, mount_policy
    from .world import FieldGrid, World, robot_names

    name = proc.name
    game, sim, seed = cfg.game, cfg.sim, cfg.match.seed
    clock = Clock(sim.physics_dt)
    nodes: list[Any] = []
    engine = Engine(game, parallel=False) if {"emulator", "planner"} & set(proc.nodes) else None  # the game's rules
    if "emulator" in proc.nodes:
        state = engine.new_state(1, seeds=seed)
        grid = FieldGrid(sim, *state.shape)
        save = Path(state_dir) / f"{name}.emulator.npz" if state_dir is not None else None
        node = EmulatorNode(bus, clock, CTFEmulator(engine, state, grid, robot_names(state.layout), sim),
                            save_to=save, resume=rejoin and save is not None)
        nodes.append(node)
        if node.save_to is not None and rejoin:
            print(f"resumed the referee state of decision {node.decision} (state {node.resumed})", file=sys.stderr,
                  flush=True)
    world = None
    if {"world", "controllers", "planner"} & set(proc.nodes) or any(n.startswith(ROBOT_NODE) for n in proc.nodes):
        fm = _latched(bus, GAME["/ctf/map"], timeout, name)
        snap = _latched(bus, GAME["/ctf/state"], timeout, name)
        _alone(bus, name)
        mirror = wire.mirror_state(fm)
        wire.apply_snapshot(mirror, snap)
    beside = "world" in proc.nodes and not cfg.controllers_apart()  # the controllers drive the physics directly
    if "world" in proc.nodes:
        world = World(game, sim, mirror.obstacles[0], mirror.territory[0], mirror.flags[0], mirror.pos[0], seed=seed)
        if world.names != list(fm.robots):
            raise LaunchError(f"{name}: the world's robots {world.names} are not the map's {list(fm.robots)}")
        nodes.append(WorldNode(bus, clock, world, serve=cfg.controllers_apart()))
    mine = [n.removeprefix(ROBOT_NODE) for n in proc.nodes if n.startswith(ROBOT_NODE)]
    if "controllers" in proc.nodes or mine:
        names = robot_names(mirror.layout)
        spawn = world
        if not beside:  # apart from the physics: sensors and commands over topics, constants from a world never run
            spawn = World(game, sim, mirror.obstacles[0], mirror.territory[0], mirror.flags[0], mirror.pos[0],
                          seed=seed, offscreen=(64, 64))

        def bodies() -> Any:
            return spawn if beside else RemoteBodies(spawn, lambda: clock.time)

        if "controllers" in proc.nodes:  # the robots without a process of their own, by kind
            alone = {n.removeprefix(ROBOT_NODE) for p in cfg.process for n in p.nodes if n.startswith(ROBOT_NODE)}
            rest = np.array([k for k, n in enumerate(names) if n not in alone], np.int64)
            for kind, label in ((GroundController, "ground_controllers"), (QuadController, "uav_controllers")):
                b = bodies()
                units = rest[np.isin(rest, b.air if kind is QuadController else b.ground)]
                if units.size:
                    nodes.append(ControllerNode(bus, clock, kind(b, units), label))
        for robot in mine:  # a robot's own controller
            k = names.index(robot)
            b = bodies()
            kind = QuadController if b.is_air[k] else GroundController
            nodes.append(ControllerNode(bus, clock, kind(b, np.array([k])), f"controller_{robot}"))
    if "planner" in proc.nodes:
        grid = FieldGrid(sim, int(fm.height), int(fm.width))
        policies = [mount_policy(spec, game, team) for team, spec in enumerate((cfg.match.blue, cfg.match.red))]
        planner = PlannerNode(bus, clock, Planner(engine, policies, grid, list(fm.robots), sim), policy_seeds(seed),
                              rejoin=rejoin)
        planner.autonomous = True
        nodes.append(planner)
    if world is None:
        member = Follower(name, bus, clock, nodes, timeout, realtime=cfg.match.clock == "realtime", rejoin=rejoin)
        if rejoin and marks is not None:  # where a restart's time goes
            marks["nodes"] = _process_age()

            def joined() -> None:
                marks["joining"] = _process_age()
                steps = list(marks.items())
                parts = [f"{k} {b - a:.2f} s" for (k, b), (_, a) in zip(steps, [("", 0.0), *steps], strict=False)]
                began = "it was told to take over" if _TOOK_OVER is not None else "the process started"
                print(f"rejoined {marks['joining']:.2f} s after {began}: {', '.join(parts)}",
                      file=sys.stderr, flush=True)
            member.on_joined = joined
        if on_ready is not None:
            on_ready()
        member.run()
        if member.ran:
            print(f"timer periods: {member.ran} run, {member.missed} missed", file=sys.stderr, flush=True)
        return None
    recorder = None
    if cfg.record.path:
        from ..nodes.record import McapRecorder
        from ..nodes.topics import graph_topics

        recorder = McapRecorder(cfg.record.path)
        recorder.subscribe(bus, graph_topics(world.names, world.is_air.tolist()))
    outcome: list[Any] = []
    o = GAME["/ctf/outcome"]
    bus.subscribe(o.name, o.type, o.qos, outcome.append)
    followers = [p.name for p in cfg.process if p.name != name and not p.outside]
    co = Coordinator(name, bus, clock, nodes, followers, world.step, timeout)
    co.start()
    if on_ready is not None:
        on_ready()
    t0 = time.perf_counter()
    for order in sorted({h[0] for h in co.hooks} | co.remote_hooks):  # the start: first fixes, first decision
        co.phase(0, START_PHASE + order)
    periods = sorted({tm.period for tm in co.timers} | {p for (p, _) in co.remote_timers})
    phases = sorted({(tm.phase, tm.period) for tm in co.timers} | {(ph, p) for (p, ph) in co.remote_timers})
    max_ticks = int(sim.max_sim_time(game.max_steps) * 1e9) // clock.dt_ns
    late = 0
    if cfg.match.clock == "realtime":  # where simulated time is, for a tool that acts at simulated times (hitl)
        def report() -> None:
            print(f"{CLOCK_LINE}{clock.time:.6f} s at monotonic {time.monotonic():.6f}", file=sys.stderr, flush=True)

        report()
        late = co.run_realtime(lambda: bool(outcome), cfg.match.rtf, max_ticks, report,
                               max(1, round(CLOCK_REPORT_S * 1e9 / clock.dt_ns)))
    while not outcome:
        n = clock.ticks
        if n > max_ticks:
            raise LaunchError(f"the match ran {clock.time:.0f} simulated seconds without ending; this is a bug")
        k = ticks_to_next(n, periods)
        world.step(k)
        n += k
        for ph in sorted({ph for ph, p in phases if n % p == 0}):
            co.phase(n, ph)
            if outcome:
                break
    wall = time.perf_counter() - t0
    co.stop("outcome")
    if recorder is not None:
        recorder.close()
    m = outcome[-1]
    if cfg.match.clock == "realtime":
        print(f"late control ticks: {late}", file=sys.stderr, flush=True)
    print(f"lockstep: {co.phases} phases, {co.waves} waves with the followers, {co.local_waves} waves alone",
          file=sys.stderr, flush=True)
    return Outcome(int(m.winner), m.reason, int(m.decisions), float(m.sim_time), wall, tuple(m.kills),
                   tuple(m.ground_left), int(m.faults))


def _preexec(cfg: LaunchConfig, children: dict[str, subprocess.Popen],
             place: Callable[[str, Callable[[], None]], Callable[[], None]] | None = None, name: str = ""
             ) -> Callable[[], None]:
    """The child's ``preexec_fn``: die with the parent, and (``transport.isolate``) the graph's network namespace:
    the first child makes it, the others join it; with ``place``, ``place(process name, then)`` moves it."""
    if place is not None:
        return place(name, _pdeathsig)
    if not cfg.transport.isolate:
        return _pdeathsig
    from ..nodes import netns

    return netns.join(next(iter(children.values())).pid, _pdeathsig) if children else netns.first(_pdeathsig)


def _pdeathsig() -> None:  # pragma: no cover - runs in the child before exec
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG: die with the parent
    except OSError:
        pass


def launch(cfg: LaunchConfig, timeout: float = 120.0, log: Callable[[str], None] | None = None,
           place: Callable[[str, Callable[[], None]], Callable[[], None]] | None = None,
           watch: Callable[[dict[str, Any], dict[str, subprocess.Popen]], None] | None = None) -> Outcome:
    """Run the match of ``cfg``: in this process (``transport.kind = "inproc"``) or one child per
    ``[[process]]`` over DDS. Returns the :class:`Outcome` (raises :class:`LaunchError` naming a failed process).
    ``place(process name, then)`` gives a child's ``preexec_fn`` (e.g. a network namespace of its own; it must run
    ``then``); ``watch(stderr files, child processes)`` (both by process name) is called while the match runs. A
    process with ``restart = true`` that dies is replaced by its standby (or started again), to rejoin the match."""
    if cfg.transport.kind == "inproc":
        from .match import Sim3DMatch

        m = Sim3DMatch(cfg.game, cfg.match.blue, cfg.match.red, seed=cfg.match.seed, sim=cfg.sim)
        return m.run()
    if cfg.transport.isolate:
        from ..nodes import netns

        why = netns.available()
        if why is not None:
            raise LaunchError(f"transport.isolate = true: {why}")
    with tempfile.TemporaryDirectory(prefix="hrlctf-launch-") as tmp:
        path = Path(tmp) / "launch.json"
        save_launch(cfg, path)
        children: dict[str, subprocess.Popen] = {}
        errs: dict[str, Any] = {}
        outs: dict[str, Any] = {}
        old = {s: signal.getsignal(s) for s in (signal.SIGTERM,)}

        def stop_all(*_: Any) -> None:
            for p in children.values():
                _signal_group(p, signal.SIGTERM)
            raise KeyboardInterrupt

        signal.signal(signal.SIGTERM, stop_all)

        spares: dict[str, subprocess.Popen] = {}

        def standby(p: ProcessSettings) -> None:  # a process ready to take over when p's dies (its imports done)
            spares[p.name] = subprocess.Popen(
                [sys.executable, "-m", "hrlctf.sim3d.launch", str(path), p.name, str(timeout), "standby"],
                stdin=subprocess.PIPE, stdout=outs[p.name], stderr=errs[p.name], text=True, start_new_session=True,
                preexec_fn=_preexec(cfg, children, place, p.name))

        def take_over(p: ProcessSettings) -> bool:
            sp = spares.pop(p.name, None)
            if sp is None or sp.poll() is not None:
                return False
            try:
                sp.stdin.write("go\n")
                sp.stdin.flush()
            except OSError:
                return False
            children[p.name] = sp
            if log is not None:
                log(f"restarted {p.name} ({', '.join(p.nodes)}) from its standby, pid {sp.pid}")
            return True

        def start(p: ProcessSettings, rejoin: bool = False) -> None:
            children[p.name] = subprocess.Popen(
                [sys.executable, "-m", "hrlctf.sim3d.launch", str(path), p.name, str(timeout),
                 *(["rejoin"] if rejoin else [])],
                stdout=outs[p.name], stderr=errs[p.name], text=True, start_new_session=True,
                preexec_fn=_preexec(cfg, children, place, p.name))
            if log is not None:
                log(f"{'restarted' if rejoin else 'started'} {p.name} ({', '.join(p.nodes)}), "
                    f"pid {children[p.name].pid}")

        try:
            for p in cfg.process:  # stdout and stderr to files: a pipe nobody reads could fill and block a child
                if p.outside:
                    if log is not None:
                        log(f"process {p.name} ({', '.join(p.nodes)}) is outside: start your program for it")
                    continue
                errs[p.name] = open(Path(tmp) / f"{p.name}.err", "w+")  # noqa: SIM115 - closed below
                outs[p.name] = open(Path(tmp) / f"{p.name}.out", "w+")  # noqa: SIM115 - closed below
                start(p)
            coord = cfg.process_of("world").name
            restarts = dict.fromkeys(children, 0)
            for p in cfg.process:
                if p.restart:
                    standby(p)
            # a guard against a process that hangs while its heartbeat goes on: the start (compiling, on a cold
            # cache) and the longest game, at 1/4 of real time (lockstep) or at its rtf (realtime)
            longest = cfg.sim.max_sim_time(cfg.game.max_steps)
            limit = 5 * timeout + longest * (1 / cfg.match.rtf if cfg.match.clock == "realtime" else 4)
            end = time.monotonic() + limit
            while True:
                failed = [n for n, c in children.items() if c.poll() not in (None, 0)]
                for n in failed:  # a process that may restart rejoins the match, if the match still runs
                    p = next(q for q in cfg.process if q.name == n)
                    if p.restart and restarts[n] < MAX_RESTARTS and children[coord].poll() is None:
                        restarts[n] += 1
                        if log is not None:
                            log(f"{_failure(n, children[n].returncode, errs[n], 600)}; restarting ({restarts[n]} "
                                f"of {MAX_RESTARTS})")
                        if not take_over(p):
                            start(p, rejoin=True)
                        standby(p)  # the next one
                failed = [n for n, c in children.items() if c.poll() not in (None, 0)]
                if coord in failed:  # the physics and the clock are gone: the match is over, without a winner
                    raise LaunchError(_world_died(cfg, coord, children[coord].returncode, errs[coord], Path(tmp)))
                if failed:
                    raise LaunchError(_failure(failed[0], children[failed[0]].returncode, errs[failed[0]]))
                if all(c.poll() == 0 for c in children.values()):
                    break
                if time.monotonic() > end:
                    raise LaunchError(f"the match did not finish within {limit:.0f} s")
                if watch is not None:
                    watch(errs, children)
                time.sleep(0.05)
            outs[coord].seek(0)
            data = json.loads(outs[coord].read().strip().splitlines()[-1])
            errs[coord].seek(0)
            if log is not None:
                for x in errs[coord].read().splitlines():
                    if x.startswith(("late control ticks:", "lockstep: ")):
                        log(x)
                for n, f in errs.items():  # each follower's realtime timers: run, and missed for being late
                    f.flush()
                    f.seek(0)
                    for x in f.read().splitlines():
                        if x.startswith(("timer periods:", "rejoined ", "resumed ")):
                            log(f"{n}: {x}")
            return Outcome(**{**data, "kills": tuple(data["kills"]), "ground_left": tuple(data["ground_left"])})
        finally:
            for c in [*children.values(), *spares.values()]:
                _signal_group(c, signal.SIGKILL)
                c.wait()
            for f in [*errs.values(), *outs.values()]:
                f.close()
            for s, h in old.items():
                signal.signal(s, h)


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    """Send ``sig`` to the process group of child ``p`` if it still runs."""
    if p.poll() is None:
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            pass


def _exit(code: int) -> str:
    return f"signal {-code}" if code < 0 else f"exit {code}"


def _failure(name: str, code: int, err: Any, keep: int = 1500) -> str:
    err.flush()
    err.seek(0)
    tail = "\n".join(x for x in err.read().splitlines() if not x.startswith(CLOCK_LINE))[-keep:].strip()
    err.seek(0, os.SEEK_END)
    return f"process {name!r} failed ({_exit(code)}): {tail or 'no output on stderr'}"


def _world_died(cfg: LaunchConfig, name: str, code: int, err: Any, tmp: Path) -> str:
    """The end of a match whose world died: what the emulator's saved referee state says of it, and why."""
    from .emulator_node import EmulatorNode

    said = EmulatorNode.saved_summary(tmp / f"{cfg.process_of('emulator').name}.emulator.npz")
    where = (f"the referee had closed {said['decisions']} decisions (kills blue {said['kills'][0]}, red "
             f"{said['kills'][1]}) at {said['time']:.1f} s simulated; " if said else "")
    return (f"the match ended without an outcome: the world's process {name!r} died ({_exit(code)}); {where}the "
            f"other processes were stopped. {_failure(name, code, err)}")


def _warm() -> None:
    """What a standby prepares: the imports and numba's start-up that a restarted process would pay."""
    from ..game.paths import label_maps
    from ..nodes import distributed  # noqa: F401
    from ..nodes.dds import import_cyclonedds
    from . import bodies, controllers, emulator_node, graph, planner, world  # noqa: F401

    import_cyclonedds()
    label_maps(np.ones((1, 1, 1), np.uint8), np.empty((1, 1, 1), np.int32), np.empty(1, np.int32),
               np.empty(1, np.int32))


def _main(argv: list[str]) -> int:  # pragma: no cover - run as a child process by launch()
    global _TOOK_OVER
    mode = argv[3] if len(argv) > 3 else ""
    cfg = read_saved_launch(argv[0])
    if mode == "standby":  # wait, prepared, until the launcher says to take over (or goes: end of input)
        _warm()
        if sys.stdin.readline().strip() != "go":
            return 0
        _TOOK_OVER, mode = time.monotonic(), "rejoin"
    out = run_process(cfg, argv[1], float(argv[2]) if len(argv) > 2 else 60.0, rejoin=mode == "rejoin",
                      state_dir=Path(argv[0]).parent)
    if out is not None:
        d = to_dict(out)
        d.pop("events", None)
        print(json.dumps(d), flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_main(sys.argv[1:]))
