"""The radio between base and robots: command latency, delivery, retries and faults, in process and on a network.

Measured in one run:

* ``inproc``: scouts matches (``--decisions`` decisions, seeds 0..``--seeds``-1) over the in-process link model at
  20 ms one-way delay +- 5 ms (40 ms round trip) and 0, 1 and 10 % loss each way: the latency from a waypoint's
  first send to the planner's first acknowledgement of it (p50, p95, p99, simulated seconds; the graph delivers at
  its timer ticks, every 10 ms with UAVs), the share of waypoints acknowledged or reported (target 100 %), and
  the waypoints sent again, faults and holds per match;
* ``network`` (root, iproute2, nftables, iptables): Waypoint -> WaypointAck round trips over Cyclone DDS between
  two network namespaces (``hrlctf.nodes.testbed``), each packet held 20 +- 5 ms each way (40 ms round trip), at
  0, 1 and 10 % loss each way (p50, p95, p99 wall-clock ms), with Cyclone's default acknowledgements (what a
  realtime graph runs) and with the lockstep clock's fast ones;
* ``hitl`` (root): a realtime ``hrlctf hitl`` thesis match at rtf 1, 1 % loss and 40 ms round trip, the controllers
  under a CPU quota (``--robot-cpu``, default 0.25 of one CPU): the real-time factor against its target (+- 5 %),
  the control ticks that ran late (target < 1 %), and the controllers' timer periods missed;
* ``restart``: a realtime thesis match whose planner, emulator and controllers are killed with SIGKILL at 3, 9 and
  15 s: each one's time from taking over (its standby told to) to rejoining the match (target 3 s).

Prints the figures and the ratios to the links issue's targets (p99 <= 0.5 s at 10 % loss; p50 <= RTT + 5 ms),
writes JSON (default ``benchmarks/results/links.json``). Run: ``python benchmarks/links.py``.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import textwrap
import time
from dataclasses import replace

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from _common import machine_info, write_report  # noqa: E402
from hrlctf.game.config import preset  # noqa: E402
from hrlctf.nodes.links import LinkConfig  # noqa: E402
from hrlctf.nodes.testbed import Testbed, missing  # noqa: E402
from hrlctf.sim3d.config import SimConfig  # noqa: E402
from hrlctf.sim3d.match import Sim3DMatch  # noqa: E402

LOSSES = (0.0, 0.01, 0.1)


def _inproc(loss: float, decisions: int, seeds: int) -> dict:
    lat, sent_all, covered, resent, faults, holds = [], 0, 0, 0, 0, 0
    c = preset("scouts")
    c = c.replace(max_steps=decisions, map=replace(c.map, bank_size=16))
    for s in range(seeds):
        links = LinkConfig(loss=loss, delay=0.02, jitter=0.005, seed=s)
        m = Sim3DMatch(c, "astar", "patrol", seed=s, sim=SimConfig(links=links))
        first: dict[tuple[str, int], float] = {}
        sends = [0]

        def tap(topic: str, msg, m=m, first=first, sends=sends) -> None:
            if topic.endswith("/waypoint"):
                first.setdefault((msg.robot, msg.seq), m.clock.time)
                sends[0] += 1

        m.bus.tap(tap)
        acked: dict[tuple[str, int], float] = {}
        out = _run_with_ack_hook(m, acked)
        p = m.planner
        sent_all += len(first)
        covered += sum(1 for k in first if k in p.answered or k in p.reported)
        lat += [acked[k] - t for k, t in first.items() if k in acked]
        resent += sends[0] - len(first)
        faults += out.faults
        holds += sum(len(n.holds) for n in m.nodes if hasattr(n, "holds"))
    a = np.array(lat)
    return {"loss": loss, "waypoints": sent_all, "answered_or_reported": covered / max(sent_all, 1),
            "latency_p50_s": float(np.percentile(a, 50)), "latency_p95_s": float(np.percentile(a, 95)),
            "latency_p99_s": float(np.percentile(a, 99)), "sent_again_per_match": resent / seeds,
            "faults_per_match": faults / seeds, "holds_per_match": holds / seeds}


def _run_with_ack_hook(m: Sim3DMatch, acked: dict) -> object:
    """Run ``m`` recording when the planner first hears each (robot, seq) answer."""
    inner = m.planner.on_ack

    def on_ack(ack, t):
        acked.setdefault((ack.robot, ack.seq), t)
        return inner(ack, t)

    m.planner.on_ack = on_ack
    return m.run()


ECHO = textwrap.dedent('''
    import sys
    from hrlctf.nodes.dds import DdsBus
    from hrlctf.nodes.interfaces import msg_type
    from hrlctf.nodes.topics import robot_topic
    bus = DdsBus(int(sys.argv[1]), sys.argv[2], sys.argv[3].split(","), fast_acks=sys.argv[4] == "fast")
    wt, at = robot_topic("blue_g0", "waypoint"), robot_topic("blue_g0", "waypoint_ack")
    ack = bus.publisher(at.name, at.type, at.qos)
    Ack = msg_type(at.type)
    done = []
    def on_wp(m):
        if m.seq == 0:
            done.append(1)
        ack.publish(Ack(header=m.header, robot=m.robot, epoch=m.epoch, seq=m.seq, accepted=True, x=m.x, y=m.y))
    bus.subscribe(wt.name, wt.type, wt.qos, on_wp)
    while not done:
        bus.spin(0.01)
    bus.wait_for_acks(5)
''')

SENDER = textwrap.dedent('''
    import json, sys, time
    from hrlctf.nodes.dds import DdsBus
    from hrlctf.nodes.interfaces import msg_type
    from hrlctf.nodes.topics import robot_topic
    bus = DdsBus(int(sys.argv[1]), sys.argv[2], sys.argv[3].split(","), fast_acks=sys.argv[5] == "fast")
    rounds = int(sys.argv[4])
    wt, at = robot_topic("blue_g0", "waypoint"), robot_topic("blue_g0", "waypoint_ack")
    pub = bus.publisher(wt.name, wt.type, wt.qos)
    acks = []
    bus.subscribe(at.name, at.type, at.qos, acks.append)
    bus.wait_matched({wt.name: 1}, 60)
    wp = msg_type(wt.type)
    rtt = []
    for i in range(rounds + 20):
        n = len(acks)
        t0 = time.perf_counter()
        pub.publish(wp(robot="blue_g0", seq=i + 1, x=1.0, y=2.0))
        if not bus.spin_until(lambda n=n: len(acks) > n, 10):
            raise SystemExit("no acknowledgement in 10 s")
        if i >= 20:
            rtt.append(time.perf_counter() - t0)
    pub.publish(wp(robot="blue_g0", seq=0))
    bus.wait_for_acks(5)
    print(json.dumps(rtt))
''')


DELAY, JITTER = 0.02, 0.005  # one way on the network: a 40 ms round trip


def _network(loss: float, rounds: int, domain: int, acks: str) -> dict:
    import json

    from hrlctf.nodes.testbed import IFACE

    with Testbed(["base", "robot"], prefix="hrlb", subnet="10.80.0") as bed:
        if loss:
            bed.impair("robot", "base", loss)
        bed.delay("robot", "base", DELAY, JITTER, seed=int(loss * 100))
        peers = ",".join(bed.address.values())
        echo = subprocess.Popen([sys.executable, "-c", ECHO, str(domain), IFACE, peers, acks],
                                preexec_fn=bed.enter("robot"))
        try:
            out = subprocess.run([sys.executable, "-c", SENDER, str(domain), IFACE, peers, str(rounds), acks],
                                 preexec_fn=bed.enter("base"), capture_output=True, text=True, timeout=600)
            if out.returncode != 0:
                raise SystemExit(f"the sender failed ({out.returncode}) at {loss:.0%} loss, {acks} acks: "
                                 f"{out.stderr.strip()[-1500:]}")
            echo.wait(timeout=30)
        finally:
            if echo.poll() is None:
                echo.kill()
    r = np.array(json.loads(out.stdout.strip().splitlines()[-1])) * 1e3
    return {"loss": loss, "acks": acks, "delay_s": DELAY, "jitter_s": JITTER, "rounds": int(r.size),
            "p50_ms": float(np.percentile(r, 50)), "p95_ms": float(np.percentile(r, 95)),
            "p99_ms": float(np.percentile(r, 99)), "max_ms": float(r.max())}


def _hitl(decisions: int, domain: int, robot_cpu: float) -> dict:
    from hrlctf.sim3d.hitl import hitl
    from hrlctf.sim3d.launch_config import load_launch

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cfg = load_launch(os.path.join(root, "configs", "hitl-thesis.toml"),
                      [f"game.max_steps={decisions}", "hitl.cuts=[]", "hitl.loss=0.01", "record.path=",
                       f"transport.domain={domain}", "hitl.prefix=hrlb", "hitl.subnet=10.80.0",
                       f"hitl.robot_cpu={robot_cpu}"])
    lines: list[str] = []
    out = hitl(cfg, timeout=120, log=lines.append)
    late = [x for x in lines if x.startswith("late control ticks:")]
    n_late = int(late[-1].rsplit(":", 1)[1]) if late else None
    ticks = out.sim_time * cfg.sim.ground_rate_hz  # the coordinator's control ticks (ground sensors at 20 Hz)
    robots = [x for x in lines if x.startswith("robots: timer periods:")]
    ran, missed = (int(v) for v in re.findall(r"(\d+) run, (\d+) missed", robots[-1])[0]) if robots else (0, 0)
    throttled = [x for x in lines if x.startswith("robots: throttled in")]
    return {"robot_cpu": robot_cpu, "controller_periods_run": ran, "controller_periods_missed": missed,
            "controller_missed_share": missed / max(ran, 1), "throttle": throttled[-1] if throttled else None,
            "decisions": out.decisions, "sim_s": out.sim_time, "wall_s": out.wall_time, "rtf": out.real_time_factor,
            "rtf_target": cfg.match.rtf, "rtf_error": out.real_time_factor / cfg.match.rtf - 1,
            "late_ticks": n_late, "late_share": None if n_late is None else n_late / ticks, "faults": out.faults}


def _restart(domain: int) -> dict:
    """The restart test's match alone: the planner, the emulator and the controllers killed at 3, 9 and 15 s of
    wall clock after the clock started; each one's time from its death to rejoining the match."""
    from hrlctf.sim3d.hitl import KillPlan
    from hrlctf.sim3d.launch import launch
    from hrlctf.sim3d.launch_config import load_launch

    procs = [{"name": "sim", "nodes": ["world"]}, {"name": "robots", "nodes": ["controllers"], "restart": True},
             {"name": "emulator", "nodes": ["emulator"], "restart": True},
             {"name": "planner", "nodes": ["planner"], "restart": True}]
    cfg = load_launch(data={"game": {"preset": "thesis", "max_steps": 8}, "process": procs,
                            "match": {"seed": 1, "clock": "realtime", "rtf": 1.0}, "transport": {"domain": domain}})
    kills = KillPlan([(3.0, "planner"), (9.0, "emulator"), (15.0, "robots")])
    lines: list[str] = []
    launch(cfg, timeout=60, log=lines.append, watch=kills)
    out = {}
    for name in kills.killed:
        said = [x for x in lines if x.startswith(f"{name}: rejoined ")]
        restarted = [x for x in lines if x.startswith(f"restarted {name} ")]
        out[name] = {"rejoined_s": float(said[-1].split()[2]) if said else None, "line": said[-1] if said else None,
                     "from_standby": bool(restarted) and "from its standby" in restarted[-1]}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--decisions", type=int, default=12)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=500)
    ap.add_argument("--hitl-decisions", type=int, default=15)
    ap.add_argument("--robot-cpu", type=float, default=0.25, help="the controllers' CPU quota in the hitl match")
    ap.add_argument("--domain", type=int, default=93)
    ap.add_argument("--out", default="benchmarks/results/links.json")
    args = ap.parse_args()
    report: dict = {"machine": machine_info(), "inproc": [], "network": [], "hitl": None, "restart": None}
    for loss in LOSSES:
        r = _inproc(loss, args.decisions, args.seeds)
        report["inproc"].append(r)
        print(f"in process, 40 ms RTT, {loss:.0%} loss: waypoint -> ack p50 {r['latency_p50_s'] * 1e3:.0f} ms, "
              f"p95 {r['latency_p95_s'] * 1e3:.0f} ms, p99 {r['latency_p99_s'] * 1e3:.0f} ms; answered or reported "
              f"{r['answered_or_reported']:.1%} of {r['waypoints']}; per match: {r['sent_again_per_match']:.1f} sent "
              f"again, {r['faults_per_match']:.1f} faults, {r['holds_per_match']:.1f} holds", flush=True)
    top = report["inproc"][-1]
    print(f"  ratios: p99 at 10 % loss {top['latency_p99_s']:.3f} s / 0.5 s target = {top['latency_p99_s'] / 0.5:.2f}; "
          f"p50 at 0 % {report['inproc'][0]['latency_p50_s'] * 1e3:.0f} ms / (40 + 5) ms = "
          f"{report['inproc'][0]['latency_p50_s'] / 0.045:.2f}")
    why = missing(delay=True)
    if why is not None:
        print(f"network and hitl: skipped ({why})")
        report["skipped"] = why
    else:
        for acks in ("realtime", "fast"):  # Cyclone's default acknowledgements (a realtime graph's), the lockstep's
            for loss in LOSSES:
                r = _network(loss, args.rounds, args.domain, acks)
                report["network"].append(r)
                print(f"network namespaces, {acks} acks, 40 ms RTT, {loss:.0%} loss: waypoint -> ack p50 "
                      f"{r['p50_ms']:.2f} ms, p95 {r['p95_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms, max "
                      f"{r['max_ms']:.1f} ms ({r['rounds']} rounds)", flush=True)
            net = report["network"][-len(LOSSES):]
            print(f"  ratios ({acks}): p50 at 0 % {net[0]['p50_ms']:.1f} ms / (40 + 5) ms = "
                  f"{net[0]['p50_ms'] / 45:.2f}; p99 at 10 % {net[-1]['p99_ms'] / 1e3:.3f} s / 0.5 s = "
                  f"{net[-1]['p99_ms'] / 500:.2f}")
        h = _hitl(args.hitl_decisions, args.domain, args.robot_cpu)
        report["hitl"] = h
        print(f"hitl thesis match at rtf {h['rtf_target']:g}, 1 % loss, 40 ms RTT: rtf {h['rtf']:.3f} "
              f"({h['rtf_error']:+.1%}; target within 5 %), late control ticks {h['late_ticks']} "
              f"({h['late_share']:.2%}; target < 1 %), {h['faults']} faults; controllers at {h['robot_cpu']:g} CPU: "
              f"{h['controller_periods_missed']} of {h['controller_periods_run']} timer periods missed, "
              f"{h['throttle']}")
    r = report["restart"] = _restart(args.domain)
    print("restart (killed with SIGKILL, back in the match; target 3 s): " + ", ".join(
        f"{n} {v['rejoined_s']:.2f} s{' (standby)' if v['from_standby'] else ''}" for n, v in r.items()))
    report["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    write_report(report, args.out)


if __name__ == "__main__":
    main()
