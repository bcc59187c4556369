"""The node-graph commands: ``launch`` (a 3D match as processes over DDS), ``node`` (one process of a launch file,
e.g. on another host), ``topics`` (what is published on a DDS domain) and ``echo`` (print a topic's messages)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from . import options as opt
from .extras import has_module, install_hint

__all__ = ["add_launch", "add_hitl", "add_node", "add_topics", "add_echo"]

Subparsers = Any


def _launch_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override the launch file, e.g. --set match.seed=3 --set game.max_steps=40 (repeatable)")
    p.add_argument("--timeout", type=opt.number_range(1.0, 3600.0), default=60.0,
                   help="seconds a process may wait for the others at start and for each phase (default: 60)")


def _load(args: argparse.Namespace) -> Any:
    from ..sim3d.launch_config import load_launch

    cfg = load_launch(args.file, args.set)
    for mod, extra in (("mujoco", "sim3d"), *((("cyclonedds", "nodes"),) if cfg.transport.kind == "dds" else ())):
        if not has_module(mod):
            raise _Missing(f"this launch file needs the {extra} extra: {install_hint(extra)}")
    return cfg


class _Missing(Exception):
    """An extra the command needs is not installed."""


def _summary(out: Any, cfg: Any) -> None:
    from ..envs.match import match_summary

    print(match_summary(out.winner, out.reason, out.decisions, out.ground_left, out.kills, cfg.match.blue,
                        cfg.match.red))
    print(f"simulated {out.sim_time:.1f} s in {out.wall_time:.1f} s: real-time factor {out.real_time_factor:.1f}x; "
          f"planner faults: {out.faults}")


def add_launch(sub: Subparsers) -> None:
    """``hrlctf launch``."""
    p = sub.add_parser(
        "launch", help="play a 3D match as a node graph: world, controllers, emulator, planner in processes over DDS",
        description="Start the processes of a launch file (TOML: [game], [sim], [match], [transport], [[process]]; "
                    "see docs/nodes.md), run the match on the lockstep clock (event for event the in-process match) "
                    "and print the outcome. A process that fails is named with the tail of its stderr; Ctrl-C stops "
                    "every process.",
        epilog="example: hrlctf launch configs/launch-thesis.toml --set match.seed=2",
    )
    p.add_argument("file", metavar="FILE.toml", help="the launch file")
    _launch_args(p)
    p.add_argument("--isolate", action="store_true",
                   help="run the processes in a network namespace of their own that holds only lo (Linux, root "
                        "or CAP_SYS_ADMIN; the same as --set transport.isolate=true)")
    p.set_defaults(func=_cmd_launch)


def _cmd_launch(args: argparse.Namespace) -> int:
    from ..sim3d.launch import launch

    if args.isolate:
        args.set = [*args.set, "transport.isolate=true"]
    return _play("launch", launch, args)


def _play(command: str, run: Any, args: argparse.Namespace) -> int:
    """Load the launch file, play it with ``run(cfg, timeout, log)`` and print the outcome (errors: exit 2 for a
    missing extra, 1 for a failed process)."""
    from ..sim3d.launch import LaunchError

    try:
        cfg = _load(args)
        out = run(cfg, timeout=args.timeout, log=lambda s: print(s, file=sys.stderr))
    except _Missing as e:
        print(f"hrlctf {command}: error: {e}", file=sys.stderr)
        return 2
    except LaunchError as e:
        print(f"hrlctf {command}: error: {e}", file=sys.stderr)
        return 1
    _summary(out, cfg)
    return 0


def add_hitl(sub: Subparsers) -> None:
    """``hrlctf hitl``."""
    p = sub.add_parser(
        "hitl", help="play a launch file's match with base, robots and simulator in network namespaces, the radio "
                     "lossy (Linux, root)",
        description="Hardware in the loop on one machine: the base's processes (emulator, planner), the robots' "
                    "controllers and the world each in a network namespace of their own, joined by a switch; the "
                    "link between base and robots loses hitl.loss of the packets each way, holds each hitl.delay "
                    "+- hitl.jitter seconds each way, carries hitl.rate_kbit kbit/s at most, and nothing passes "
                    "during hitl.cuts (simulated seconds). Needs root, iproute2, nftables (and iptables for a "
                    "delay); the namespaces are "
                    "removed at the end (and stale ones at the start). See docs/nodes.md.",
        epilog="example: sudo hrlctf hitl configs/hitl-thesis.toml --set hitl.loss=0.1",
    )
    p.add_argument("file", metavar="FILE.toml", help="the launch file (controllers in a [[process]] of their own)")
    _launch_args(p)
    p.set_defaults(func=_cmd_hitl)


def _cmd_hitl(args: argparse.Namespace) -> int:
    from ..sim3d.hitl import hitl

    return _play("hitl", hitl, args)


def add_node(sub: Subparsers) -> None:
    """``hrlctf node``."""
    p = sub.add_parser(
        "node", help="run one process of a launch file (its nodes) and join the others over DDS",
        description="Run the nodes of one [[process]] of a launch file, e.g. on another host. The process with "
                    "the world coordinates the clock and prints the outcome. To run a program of your own in place "
                    "of a process, mark it outside = true (realtime clock; docs/nodes.md).",
        epilog="example: hrlctf node planner --launch configs/launch-thesis.toml",
    )
    p.add_argument("process", help="the [[process]] name (default grouping: sim, emulator, planner)")
    p.add_argument("--launch", dest="file", required=True, metavar="FILE.toml", help="the launch file")
    _launch_args(p)
    p.set_defaults(func=_cmd_node)


def _cmd_node(args: argparse.Namespace) -> int:
    from ..sim3d.launch import run_process

    try:
        cfg = _load(args)
    except _Missing as e:
        print(f"hrlctf node: error: {e}", file=sys.stderr)
        return 2
    if cfg.transport.kind != "dds":
        raise ValueError("transport.kind = 'inproc' runs in one process: use hrlctf launch")
    out = run_process(cfg, args.process, args.timeout)
    if out is not None:
        _summary(out, cfg)
    return 0


def _domain_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--domain", type=opt.int_range(0, 232), default=0, help="DDS domain, 0 to 232 (default: 0)")
    p.add_argument("--seconds", type=opt.number_range(0.1, 3600.0), default=2.0,
                   help="how long to listen (default: 2)")


def add_topics(sub: Subparsers) -> None:
    """``hrlctf topics``."""
    p = sub.add_parser("topics", help="list the topics published on a DDS domain, with their ROS 2 types",
                       description="Listen on a DDS domain (loopback, as hrlctf launch) and list every topic that "
                                   "has a writer, with its ROS 2 type, sorted.")
    _domain_args(p)
    p.set_defaults(func=_cmd_topics)


def _cmd_topics(args: argparse.Namespace) -> int:
    from ..nodes.discovery import discover

    for topic, typ in discover(args.domain, args.seconds):
        print(f"{topic}  {typ}")
    return 0


def add_echo(sub: Subparsers) -> None:
    """``hrlctf echo``."""
    p = sub.add_parser("echo", help="print the messages of a topic on a DDS domain, one JSON object a line",
                       description="Subscribe to TOPIC (its type found on the domain) and print each message as "
                                   "JSON, until --count messages or --seconds have passed.")
    p.add_argument("topic", help="the topic, e.g. /ctf/events or /blue_g0/status")
    p.add_argument("--count", type=opt.int_range(1, 10**9), default=None, help="stop after this many messages")
    _domain_args(p)
    p.set_defaults(func=_cmd_echo)


def _cmd_echo(args: argparse.Namespace) -> int:
    from ..nodes.bus import QoS
    from ..nodes.dds import DdsBus
    from ..nodes.discovery import discover
    from ..nodes.interfaces import as_dict

    types = dict(discover(args.domain, min(args.seconds, 2.0)))
    if args.topic not in types:
        known = ", ".join(sorted(types)) or "none"
        raise ValueError(f"no writer of {args.topic} on domain {args.domain}; topics seen: {known}")
    bus = DdsBus(args.domain)
    got: list[Any] = []
    bus.subscribe(args.topic, types[args.topic], QoS(reliable=False, transient_local=False, depth=100),
                  lambda m: (got.append(m), print(json.dumps(as_dict(m)), flush=True)))
    end = time.monotonic() + args.seconds
    while time.monotonic() < end and (args.count is None or len(got) < args.count):
        bus.spin(0.05)
    bus.close()
    return 0
