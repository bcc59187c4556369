"""Launch files: a 3D match as a node graph in several processes (``hrlctf launch match.toml``).

A launch file is TOML in the style of the other configs::

    [game]                  # a game config: preset = "...", then any of its keys (configs/*.toml)
    preset = "thesis"
    max_steps = 60

    [sim]                   # SimConfig keys (docs/sim3d.md)
    gps_noise = 0.0

    [match]
    seed = 0
    blue = "astar"          # any player the CLI knows (a heuristic, hrl, a run folder)
    red = "patrol"
    clock = "lockstep"      # "lockstep": event for event the in-process match; "realtime": paced, /clock
    rtf = 1.0               # realtime: simulated seconds per wall-clock second

    [transport]
    kind = "dds"            # "dds" (Cyclone DDS, one process per [[process]]) or "inproc" (one process)
    domain = 0
    interface = "lo"
    peers = ["127.0.0.1"]

    [[process]]             # the grouping (default: world + controllers, emulator, planner)
    name = "sim"
    nodes = ["world", "controllers"]   # or a robot's own: nodes = ["controller:blue_g0"] (docs/nodes.md)
    # outside = true        # a program of your own runs these nodes (realtime clock): not started here

    [record]
    path = "match.mcap"     # every message, recorded by the world's process (MCAP, ROS 2 schemas, CDR)

    [hitl]                  # hrlctf hitl only: the processes in network namespaces, the radio lossy
    loss = 0.01             # share of packets lost between base and robots, each way
    delay = 0.02            # seconds each packet between base and robots is held, each way (40 ms round trip)
    jitter = 0.005          # +- seconds around the delay (uniform)
    rate_kbit = 0           # the bandwidth between base and each robots' host, each way (0: unlimited)
    robot_cpu = 0.0         # the share of one CPU each process of controllers may use (0: unlimited; a Pi-like 0.25)
    cuts = [[10, 3]]        # nothing passes from 10 s to 13 s of simulated time

:func:`load_launch` reads and validates it (a :class:`~hrlctf.game.config.ConfigError` names the key and the
allowed values); :func:`launch_overrides` applies ``key=value`` overrides (``match.seed=3``).
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from ..game.config import (
    ConfigError,
    GameConfig,
    apply_overrides,
    check_types,
    from_dict,
    merge_tables,
    preset,
    read_toml,
    require,
    to_dict,
)
from ..game.state import UnitLayout
from ..nodes.links import check_spans
from ..nodes.testbed import RATE_KBIT, whole_percent
from .config import SimConfig

__all__ = ["NODES", "MatchSettings", "TransportSettings", "ProcessSettings", "RecordSettings", "HitlSettings",
           "LaunchConfig",
           "load_launch",
           "launch_overrides", "DEFAULT_PROCESSES"]

#: The nodes a process may run. ``controllers`` are the robots' controllers (those not placed one by one as
#: ``controller:<robot>``, e.g. ``controller:blue_g0``): in the world's process they drive the physics directly; in
#: another they read the sensors and send commands over topics (:mod:`hrlctf.sim3d.bodies`).
NODES = ("world", "controllers", "emulator", "planner")
ROBOT_NODE = "controller:"
#: Times the launcher starts a process with ``restart = true`` again before the match fails.
MAX_RESTARTS = 5
_NAME = re.compile(r"^[a-z][a-z0-9_]{0,30}$")


@dataclass(frozen=True)
class MatchSettings:
    """The match: seed, the two players, the clock. ``lockstep``: phase by phase, the in-process order (event for
    event the in-process match); ``realtime``: the world paces the physics at ``rtf`` x wall-clock time and the
    other processes follow ``/clock`` (ROS 2's ``use_sim_time``), as robots would."""

    seed: int = 0
    blue: str = "astar"
    red: str = "patrol"
    clock: Literal["lockstep", "realtime"] = "lockstep"
    rtf: float = 1.0

    def __post_init__(self) -> None:
        check_types(self, "match")
        require(0 <= self.seed < 2**62, "match.seed", "an integer in 0..2**62-1", self.seed)
        require(0.01 <= self.rtf <= 100.0, "match.rtf", "a real-time factor in 0.01..100", self.rtf)
        for side in ("blue", "red"):
            require(bool(getattr(self, side).strip()), f"match.{side}", "a player name or a run folder",
                    getattr(self, side))


@dataclass(frozen=True)
class TransportSettings:
    """How the processes talk: ``dds`` (Cyclone DDS on ``domain`` over ``interface``, unicast ``peers``) or
    ``inproc`` (everything in one process on the in-process bus). ``isolate``: the processes share a network
    namespace of their own that holds only ``lo`` (:mod:`hrlctf.nodes.netns`; Linux, root or CAP_SYS_ADMIN), so
    nothing outside the graph reaches its sockets."""

    kind: Literal["dds", "inproc"] = "dds"
    domain: int = 0
    interface: str = "lo"
    peers: tuple[str, ...] = ("127.0.0.1",)
    isolate: bool = False

    def __post_init__(self) -> None:
        check_types(self, "transport")
        require(0 <= self.domain <= 232, "transport.domain", "an integer in 0..232", self.domain)
        require(bool(self.peers), "transport.peers", "a non-empty list of addresses", list(self.peers))
        if self.isolate:
            require(self.kind == "dds", "transport.isolate", "false with transport.kind = 'inproc' (one process "
                    "opens no socket)", self.isolate)
            require(self.interface == "lo", "transport.interface", "'lo' with transport.isolate = true (the "
                    "namespace holds nothing else)", self.interface)
            require(all(p in ("127.0.0.1", "localhost") for p in self.peers), "transport.peers",
                    "loopback addresses (127.0.0.1) with transport.isolate = true", list(self.peers))


@dataclass(frozen=True)
class ProcessSettings:
    """One process of the graph: its ``name`` and the ``nodes`` it runs. ``outside``: a program of your own
    stands in for these nodes (the thesis's node swap): the launcher does not start the process and the clock
    does not wait for it; the program only needs the nodes' topics (docs/nodes.md). Realtime clock only: the
    lockstep clock's protocol is hrlctf's own. ``restart``: the launcher starts the process again when it dies
    (at most :data:`MAX_RESTARTS` times; a standby process, its imports done, takes over); it rejoins the running
    match (realtime clock; not the world's process: it runs the clock; an emulator resumes from the referee state
    it saved)."""

    name: str
    nodes: tuple[str, ...]
    outside: bool = False
    restart: bool = False

    def __post_init__(self) -> None:
        check_types(self, "process")
        require(bool(_NAME.match(self.name)), "process.name",
                "a lower-case name of letters, digits and _ (at most 31)", self.name)
        for n in self.nodes:
            require(n in NODES or (n.startswith(ROBOT_NODE) and len(n) > len(ROBOT_NODE)),
                    f"process {self.name!r} nodes", f"a list of {', '.join(NODES)} or controller:<robot>", n)
        require(bool(self.nodes), f"process {self.name!r} nodes", f"a non-empty list of {', '.join(NODES)}", [])
        if self.restart:
            require("world" not in self.nodes, f"process {self.name!r} restart", "false for a process with the "
                    "world (it runs the clock)", True)
            require(not self.outside, f"process {self.name!r} restart", "false for an outside process (your "
                    "program is not started here)", True)


@dataclass(frozen=True)
class RecordSettings:
    """``path``: an MCAP file the world's process records every message of the graph to ("" for none)."""

    path: str = ""

    def __post_init__(self) -> None:
        check_types(self, "record")
        require(self.path == "" or self.path.endswith(".mcap"), "record.path", "a file name ending in .mcap, or \"\"",
                self.path)


@dataclass(frozen=True)
class HitlSettings:
    """``hrlctf hitl``: the processes in network namespaces (:mod:`hrlctf.sim3d.hitl`). ``loss``: the share of the
    packets lost between the base (emulator, planner) and the robots' controllers, each way; ``delay`` and
    ``jitter``: the seconds (of wall clock) each of those packets is held, each way, ``delay ± jitter`` uniform;
    ``rate_kbit``: their bandwidth each way (0: unlimited); ``robot_cpu``: the share of one CPU each process of
    the robots' controllers may use (a cgroup CPU quota; 0: unlimited); ``cuts``: (start, seconds) of simulated
    time during which nothing passes between them; ``prefix`` and ``subnet`` name the namespaces
    (``<prefix>_base``, ``_sim``, ``_robots``, ``_net``) and number their addresses."""

    loss: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    rate_kbit: int = 0
    robot_cpu: float = 0.0
    cuts: tuple[tuple[float, ...], ...] = ()
    prefix: str = "hrl"
    subnet: str = "10.77.0"

    def __post_init__(self) -> None:
        check_types(self, "hitl")
        require(0.0 <= self.loss <= 1.0 and whole_percent(self.loss), "hitl.loss",
                "a share in 0..1 in whole per cent (0.01 is 1 %; nftables drops by whole per cent)", self.loss)
        require(0.0 <= self.delay <= 10.0, "hitl.delay", "a number of seconds in 0..10", self.delay)
        require(0.0 <= self.jitter <= self.delay, "hitl.jitter", f"a number of seconds in 0..delay ({self.delay:g})",
                self.jitter)
        lo, hi = RATE_KBIT
        require(self.rate_kbit == 0 or lo <= self.rate_kbit <= hi, "hitl.rate_kbit",
                f"0 (unlimited) or an integer in {lo}..{hi}", self.rate_kbit)
        require(0.0 <= self.robot_cpu <= 64.0, "hitl.robot_cpu", "0 (unlimited) or a share of one CPU in (0, 64]",
                self.robot_cpu)
        check_spans(self.cuts, "hitl.cuts")
        require(bool(re.match(r"^[a-z][a-z0-9]{0,4}$", self.prefix)), "hitl.prefix",
                "at most 5 lower-case letters and digits", self.prefix)
        require(bool(re.match(r"^(\d{1,3})\.(\d{1,3})\.(\d{1,3})$", self.subnet))
                and all(int(x) < 256 for x in self.subnet.split(".")), "hitl.subnet",
                "three octets such as 10.77.0", self.subnet)


DEFAULT_PROCESSES = (ProcessSettings("sim", ("world", "controllers")), ProcessSettings("emulator", ("emulator",)),
                     ProcessSettings("planner", ("planner",)))


@dataclass(frozen=True)
class LaunchConfig:
    """A whole launch file (see the module docstring)."""

    game: GameConfig = field(default_factory=lambda: preset("thesis"))
    sim: SimConfig = field(default_factory=SimConfig)
    match: MatchSettings = field(default_factory=MatchSettings)
    transport: TransportSettings = field(default_factory=TransportSettings)
    process: tuple[ProcessSettings, ...] = DEFAULT_PROCESSES
    record: RecordSettings = field(default_factory=RecordSettings)
    hitl: HitlSettings = field(default_factory=HitlSettings)

    def __post_init__(self) -> None:
        names = [p.name for p in self.process]
        require(bool(names), "process", "at least one [[process]] table", [])
        dup = sorted({n for n in names if names.count(n) > 1})
        require(not dup, "process.name", "a different name for each process", dup[:1] or names)
        placed = [n for p in self.process for n in p.nodes]
        one = [n.removeprefix(ROBOT_NODE) for n in placed if n.startswith(ROBOT_NODE)]
        for n in NODES:
            if n == "controllers" and one and n not in placed:
                continue  # every robot may have a process of its own
            require(placed.count(n) == 1, f"node {n!r}", "placed in exactly one [[process]]",
                    f"{placed.count(n)} processes")
        if one:
            from .mjcf import robot_names  # the robots of the game

            names = robot_names(UnitLayout.from_config(self.game))
            for r in one:
                require(r in names, f"node 'controller:{r}'", f"a robot of the game: {', '.join(names)}", r)
                require(one.count(r) == 1, f"node 'controller:{r}'", "placed in exactly one [[process]]",
                        f"{one.count(r)} processes")
            rest = [r for r in names if r not in one]
            require("controllers" in placed or not rest, "node 'controllers'",
                    f"placed in a [[process]] for the robots without a process of their own ({', '.join(rest)})",
                    "none")
            world = self.process_of("world").name
            require(not ("controllers" in placed and self.process_of("controllers").name == world), "node "
                    "'controllers'", "apart from the world's process when a robot's controller runs apart (the "
                    "world then serves every robot's sensors over topics)", world)
        home = {n: p.name for p in self.process for n in p.nodes}
        require(self.transport.kind == "inproc" or self.sim.links.perfect, "sim.links",
                "a perfect link (all zero) with transport.kind = 'dds': the link model impairs the in-process bus; "
                "over DDS the network is the link", to_dict(self.sim.links))
        again = [p.name for p in self.process if p.restart]
        require(not again or self.match.clock == "realtime", "match.clock", f"'realtime' with a process that "
                f"restarts ({again[0] if again else ''!r}): a lockstep graph cannot take a process back mid-tick",
                self.match.clock)
        outside = [p.name for p in self.process if p.outside]
        if outside:
            require(home["world"] not in outside, f"process {home['world']!r} outside",
                    "false: the world's process runs the clock", True)
            require(self.match.clock == "realtime", "match.clock",
                    f"'realtime' with an outside process ({outside[0]!r}): an outside program does not follow "
                    "the lockstep clock's protocol", self.match.clock)

    def process_of(self, node: str) -> ProcessSettings:
        """The process that runs ``node``."""
        return next(p for p in self.process if node in p.nodes)

    def controllers_apart(self) -> bool:
        """Whether the robots' controllers run apart from the world's process (over topics)."""
        world = self.process_of("world")
        return any(n == "controllers" or n.startswith(ROBOT_NODE) for p in self.process if p is not world
                   for n in p.nodes)

    def to_dict(self) -> dict[str, Any]:
        """The resolved launch file as plain tables (for saving with the run)."""
        return to_dict(self)


def _game(data: Any) -> GameConfig:
    if not isinstance(data, dict):
        raise ConfigError(f"game = {data!r} is not allowed; expected a table of game config keys")
    data = dict(data)
    base = preset(data.pop("preset")) if "preset" in data else GameConfig()
    return from_dict(GameConfig, merge_tables(to_dict(base), data), prefix="game")


def load_launch(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = (),
                data: dict[str, Any] | None = None) -> LaunchConfig:
    """The validated :class:`LaunchConfig` of the TOML file ``path`` (or of the tables ``data``), with
    ``overrides``."""
    if data is None:
        data = read_toml(path) if path is not None else {}
    data = dict(data)
    known = {f.name for f in dataclasses.fields(LaunchConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"unknown key {unknown[0]!r} in the launch file; allowed tables: {', '.join(sorted(known))}")
    kw: dict[str, Any] = {}
    if "game" in data:
        kw["game"] = _game(data["game"])
    if "sim" in data:
        kw["sim"] = from_dict(SimConfig, data["sim"], prefix="sim")
    for key, cls in (("match", MatchSettings), ("transport", TransportSettings), ("record", RecordSettings),
                     ("hitl", HitlSettings)):
        if key in data:
            kw[key] = from_dict(cls, data[key], prefix=key)
    if "process" in data:
        procs = data["process"]
        if not isinstance(procs, list) or not all(isinstance(p, dict) for p in procs):
            raise ConfigError("process must be an array of tables ([[process]] with name and nodes)")
        kw["process"] = tuple(from_dict(ProcessSettings, p, prefix=f"process[{i}]") for i, p in enumerate(procs))
    cfg = LaunchConfig(**kw)
    return launch_overrides(cfg, overrides) if overrides else cfg


def launch_overrides(cfg: LaunchConfig, overrides: list[str] | tuple[str, ...]) -> LaunchConfig:
    """``cfg`` with ``table.key=value`` overrides (``game.max_steps=40``, ``match.seed=2``, ``sim.gps_noise=0.1``)."""
    out = cfg
    for item in overrides:
        head = item.split("=", 1)[0].split(".", 1)
        if len(head) != 2 or head[0] not in ("game", "sim", "match", "transport", "record", "hitl"):
            raise ConfigError(f"override {item!r} is not allowed; expected game.KEY=VALUE, sim.KEY=VALUE, "
                              "match.KEY=VALUE, transport.KEY=VALUE, hitl.KEY=VALUE or record.path=FILE.mcap")
        table = getattr(out, head[0])
        try:
            new = apply_overrides(table, [item.split(".", 1)[1]])
        except ConfigError as e:
            msg = str(e)
            if msg.startswith("unknown key '"):
                msg = f"unknown key '{head[0]}." + msg[len("unknown key '"):]
            elif not msg.startswith(head[0] + ".") and not msg.startswith("override"):
                msg = f"{head[0]}.{msg}"
            raise ConfigError(msg) from None
        out = dataclasses.replace(out, **{head[0]: new})
    return out
