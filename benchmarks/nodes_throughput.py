"""The node graph's speed: the 3D match in process and as processes over DDS, and the DDS link itself.

Measured in one run (astar vs patrol, ``--decisions`` decisions, seeds 0..``--seeds``-1):

* ``inproc``: :class:`~hrlctf.sim3d.match.Sim3DMatch` on the in-process bus (with ``--baseline-src DIR``, also the
  same matches from another source tree, e.g. a checkout from before the node graph, in a child process);
* ``lockstep_3proc``: ``hrlctf launch`` with the default grouping (world + controllers, emulator, planner), the
  lockstep clock over Cyclone DDS on loopback: the real-time factor, the phases and waves the coordinator ran,
  and the time from the launch to the first decision's waypoints;
  (with ``--lockstep-baseline-src DIR``, also the lockstep matches of another source tree, in a child process);
* ``waypoint_ack``: Waypoint -> WaypointAck round trips to a controller-like process (p50, p99);
* ``realtime``: ``--realtime-games`` thesis games on the realtime clock at rtf 4 (3 x ``--decisions``
  decisions), each beside the in-process match of its seed: the real-time factor, late control ticks, and in how
  many the winner is the in-process winner (reported, not a target: a paced match is not the lockstep match);
* ``reliable_100B``: reliable ~100-byte messages from one process to another, per second.

Prints the figures and the ratios to the issue's targets, writes JSON (default
``benchmarks/results/nodes_throughput.json``). Run: ``python benchmarks/nodes_throughput.py [--decisions 20]``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from _common import machine_info, write_report  # noqa: E402
from hrlctf.nodes.bus import QoS  # noqa: E402
from hrlctf.nodes.dds import DdsBus  # noqa: E402
from hrlctf.nodes.interfaces import msg_type  # noqa: E402
from hrlctf.nodes.topics import robot_topic  # noqa: E402
from hrlctf.sim3d.launch import launch  # noqa: E402
from hrlctf.sim3d.launch_config import load_launch  # noqa: E402

TARGETS = {"lockstep_3proc_thesis": 15.0, "lockstep_3proc_scouts": 8.0, "waypoint_ack_p50_ms": 1.0,
           "waypoint_ack_p99_ms": 5.0, "reliable_100B_per_s": 20_000.0, "launch_to_first_decision_s": 10.0}

INPROC = textwrap.dedent('''
    import json, sys, time
    from dataclasses import replace
    from hrlctf.game.config import preset
    from hrlctf.sim3d.match import Sim3DMatch
    game, decisions, seeds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    c = preset(game)
    c = c.replace(max_steps=decisions, map=replace(c.map, bank_size=16))
    Sim3DMatch(c, "astar", "patrol", seed=0).run()  # warm-up
    sim = wall = 0.0
    for s in range(seeds):
        t0 = time.perf_counter()
        o = Sim3DMatch(c, "astar", "patrol", seed=s).run()
        wall += time.perf_counter() - t0
        sim += o.sim_time
    print(json.dumps({"sim_s": sim, "wall_s": wall, "rtf": sim / wall}))
''')


def _inproc(game: str, decisions: int, seeds: int, src: str | None) -> dict:
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(Path(src) / "src")
    out = subprocess.run([sys.executable, "-c", INPROC, game, str(decisions), str(seeds)], capture_output=True,
                         text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _lockstep(game: str, decisions: int, seeds: int, domain: int) -> dict:
    sim = wall = 0.0
    phases = waves = alone = 0
    firsts = []
    for s in range(seeds):
        cfg = load_launch(data={"game": {"preset": game, "max_steps": decisions, "map": {"bank_size": 16}},
                                "match": {"seed": s}, "transport": {"domain": domain}})
        bus = DdsBus(domain)
        first: list[float] = []
        t = robot_topic("blue_g0", "waypoint")

        def seen(m, first=first) -> None:
            if not first:
                first.append(time.perf_counter())

        bus.subscribe(t.name, t.type, t.qos, seen)
        stop = threading.Event()

        def observe(bus=bus, stop=stop) -> None:
            while not stop.is_set():
                bus.spin(0.01)

        th = threading.Thread(target=observe, daemon=True)
        th.start()
        t0 = time.perf_counter()
        lines: list[str] = []
        out = launch(cfg, timeout=120, log=lines.append)
        stop.set()
        for x in lines:  # "lockstep: P phases, W waves with the followers, L waves alone"
            if x.startswith("lockstep: "):
                w = [int(v) for v in re.findall(r"\d+", x)]
                phases, waves, alone = phases + w[0], waves + w[1], alone + w[2]
        th.join()
        bus.close()
        sim += out.sim_time
        wall += out.wall_time
        if first:
            firsts.append(first[0] - t0)
    return {"sim_s": sim, "wall_s": wall, "rtf": sim / wall, "launch_to_first_decision_s": firsts,
            "phases": phases, "waves_with_followers": waves, "waves_alone": alone,
            "waves_per_sim_s": waves / sim if sim else 0.0}


def _lockstep_of(src: str, game: str, decisions: int, seeds: int, domain: int) -> dict:
    """:func:`_lockstep` of the source tree ``src``, in a child process (waves: 0 where that tree does not print
    them)."""
    here = Path(__file__).resolve()
    code = (f"import json, runpy, sys; sys.path.insert(0, {str(here.parent)!r}); m = runpy.run_path({str(here)!r}); "
            f"print(json.dumps(m['_lockstep']({game!r}, {decisions}, {seeds}, {domain})))")
    env = {**os.environ, "PYTHONPATH": str(Path(src) / "src")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _realtime(games: int, rtf: float, decisions: int, domain: int) -> dict:
    """``games`` thesis games on the realtime clock, each beside the in-process match of its seed."""
    from hrlctf.sim3d.match import Sim3DMatch

    rows = []
    for s in range(games):
        cfg = load_launch(data={"game": {"preset": "thesis", "max_steps": decisions, "map": {"bank_size": 16}},
                                "match": {"seed": s, "clock": "realtime", "rtf": rtf}, "transport": {"domain": domain}})
        lines: list[str] = []
        out = launch(cfg, timeout=120, log=lines.append)
        late = [x for x in lines if x.startswith("late control ticks:")]
        ref = Sim3DMatch(cfg.game, "astar", "patrol", seed=s, sim=cfg.sim).run()
        rows.append({"seed": s, "winner": out.winner, "reason": out.reason, "decisions": out.decisions,
                     "rtf": out.real_time_factor, "late_ticks": int(late[-1].rsplit(":", 1)[1]) if late else None,
                     "inproc_winner": ref.winner, "inproc_reason": ref.reason, "inproc_decisions": ref.decisions})
    same = sum(r["winner"] == r["inproc_winner"] for r in rows)
    return {"rtf_target": rtf, "games": rows, "winner_agreement": same / len(rows)}


ECHO = textwrap.dedent('''
    import sys
    from hrlctf.nodes.bus import QoS
    from hrlctf.nodes.dds import DdsBus
    from hrlctf.nodes.interfaces import msg_type
    from hrlctf.nodes.topics import robot_topic
    bus = DdsBus(int(sys.argv[1]))
    wt, at = robot_topic("blue_g0", "waypoint"), robot_topic("blue_g0", "waypoint_ack")
    ack = bus.publisher(at.name, at.type, at.qos)
    Ack = msg_type(at.type)
    done = []
    def on_wp(m):
        if m.seq == 0:
            done.append(1)
        ack.publish(Ack(header=m.header, robot=m.robot, epoch=m.epoch, seq=m.seq, accepted=True, x=m.x, y=m.y, z=m.z))
    bus.subscribe(wt.name, wt.type, wt.qos, on_wp)
    n = []
    bus.subscribe("/bench/flood", "hrlctf_msgs/msg/Fault", QoS(depth=100_000), lambda m: n.append(1))
    cnt = bus.publisher("/bench/count", "hrlctf_msgs/msg/Fault", wt.qos)
    Fault = msg_type("hrlctf_msgs/msg/Fault")
    while not done or len(n) < int(sys.argv[2]):
        bus.spin(0.01)
        if done and n:
            cnt.publish(Fault(detail=str(len(n))))
    cnt.publish(Fault(detail=str(len(n))))
    bus.wait_for_acks(5)
''')


def _link(domain: int, rounds: int, flood: int) -> dict:
    proc = subprocess.Popen([sys.executable, "-c", ECHO, str(domain), str(flood)])
    bus = DdsBus(domain)
    wt, at = robot_topic("blue_g0", "waypoint"), robot_topic("blue_g0", "waypoint_ack")
    pub = bus.publisher(wt.name, wt.type, wt.qos)
    acks: list = []
    bus.subscribe(at.name, at.type, at.qos, acks.append)
    counts: list = []
    bus.subscribe("/bench/count", "hrlctf_msgs/msg/Fault", wt.qos, lambda m: counts.append(int(m.detail)))
    flood_pub = bus.publisher("/bench/flood", "hrlctf_msgs/msg/Fault", QoS(depth=100_000))  # nothing overwritten
    bus.wait_matched({wt.name: 1, "/bench/flood": 1}, 30)
    wp = msg_type(wt.type)
    rtt = []
    for i in range(rounds + 20):
        n = len(acks)
        t0 = time.perf_counter()
        pub.publish(wp(robot="blue_g0", seq=i + 1, x=1.0, y=2.0))
        if not bus.spin_until(lambda n=n: len(acks) > n, 5):
            raise RuntimeError("no acknowledgement in 5 s")
        if i >= 20:  # the first rounds warm up
            rtt.append(time.perf_counter() - t0)
    pub.publish(wp(robot="blue_g0", seq=0))
    Fault = msg_type("hrlctf_msgs/msg/Fault")
    text = "x" * 72  # ~100 bytes on the wire with the header
    t0 = time.perf_counter()
    for _ in range(flood):
        flood_pub.publish(Fault(robot="blue_g0", kind="bench", detail=text))
    bus.spin_until(lambda: bool(counts) and counts[-1] >= flood, 60)
    dt = time.perf_counter() - t0
    try:
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        bus.close()
    r = np.array(rtt) * 1e3
    return {"waypoint_ack_p50_ms": float(np.percentile(r, 50)), "waypoint_ack_p99_ms": float(np.percentile(r, 99)),
            "rounds": rounds, "reliable_100B_per_s": flood / dt, "flood": flood,
            "bytes_per_message": len(__import__("hrlctf.nodes.dds_types", fromlist=["x"]).serialize(
                Fault(robot="blue_g0", kind="bench", detail=text)))}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and write its JSON report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--decisions", type=int, default=20, help="decision cap of each match")
    ap.add_argument("--seeds", type=int, default=2, help="matches per scenario")
    ap.add_argument("--domain", type=int, default=90, help="DDS domain to use (loopback only)")
    ap.add_argument("--realtime-games", type=int, default=5, help="thesis games on the realtime clock (rtf 4)")
    ap.add_argument("--baseline-src", default=None, help="a source tree to measure the in-process match of too")
    ap.add_argument("--lockstep-baseline-src", default=None,
                    help="a source tree to measure the lockstep match of too (in a child process, right after)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "nodes_throughput.json"))
    args = ap.parse_args(argv)
    report: dict = {"benchmark": "nodes_throughput", "decisions": args.decisions, "seeds": args.seeds,
                    "targets": TARGETS}
    for game in ("thesis", "scouts"):
        r = report[f"inproc_{game}"] = _inproc(game, args.decisions, args.seeds, None)
        line = f"{game:7s} in process (InprocBus): real-time factor {r['rtf']:6.1f}x"
        if args.baseline_src:
            b = report[f"inproc_{game}_baseline"] = _inproc(game, args.decisions, args.seeds, args.baseline_src)
            line += f"; baseline tree {b['rtf']:6.1f}x (ratio {r['rtf'] / b['rtf']:.2f})"
        print(line, flush=True)
        r = report[f"lockstep_3proc_{game}"] = _lockstep(game, args.decisions, args.seeds, args.domain)
        print(f"{game:7s} lockstep, 3 processes over DDS: real-time factor {r['rtf']:6.1f}x "
              f"(target {TARGETS['lockstep_3proc_' + game]:g}x: {r['rtf'] / TARGETS['lockstep_3proc_' + game]:.2f} "
              f"of it); launch to first decision {max(r['launch_to_first_decision_s'] or [float('nan')]):.1f} s; "
              f"{r['phases']} phases, {r['waves_with_followers']} waves with the followers "
              f"({r['waves_per_sim_s']:.0f} per simulated second), {r['waves_alone']} alone", flush=True)
        if args.lockstep_baseline_src:
            b = report[f"lockstep_3proc_{game}_baseline"] = _lockstep_of(args.lockstep_baseline_src, game,
                                                                         args.decisions, args.seeds, args.domain)
            print(f"{game:7s} lockstep, baseline tree: real-time factor {b['rtf']:6.1f}x (ratio "
                  f"{r['rtf'] / b['rtf']:.2f}); {b['waves_with_followers']} waves with the followers", flush=True)
    rt = report["realtime"] = _realtime(args.realtime_games, 4.0, args.decisions * 3, args.domain)
    print(f"realtime clock at rtf 4: {len(rt['games'])} thesis games, real-time factor "
          f"{min(g['rtf'] for g in rt['games']):.2f}-{max(g['rtf'] for g in rt['games']):.2f}, late control ticks "
          f"{[g['late_ticks'] for g in rt['games']]}, winner as in process in {rt['winner_agreement']:.0%}", flush=True)
    link = report["link"] = _link(args.domain, 500, 20_000)
    print(f"Waypoint -> Ack over loopback DDS: p50 {link['waypoint_ack_p50_ms']:.2f} ms, p99 "
          f"{link['waypoint_ack_p99_ms']:.2f} ms (targets 1 and 5 ms)")
    print(f"reliable {link['bytes_per_message']}-byte messages between two processes: "
          f"{link['reliable_100B_per_s']:,.0f}/s (target 20,000/s: {link['reliable_100B_per_s'] / 20_000:.2f} of it)")
    report["machine"] = machine_info(load_average=os.getloadavg())
    write_report(report, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
