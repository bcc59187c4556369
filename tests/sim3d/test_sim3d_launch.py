"""``hrlctf launch``: launch files, the match in three processes over DDS equal to the in-process match, failures
named, no child left behind, and the topics a running graph shows."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco", reason="the sim3d extra is not installed (pip install -e '.[sim3d]')")
pytest.importorskip("cyclonedds", reason="the nodes extra is not installed (pip install -e '.[nodes]')")

from hrlctf.cli import main  # noqa: E402
from hrlctf.game.config import ConfigError  # noqa: E402
from hrlctf.nodes.dds import DdsBus  # noqa: E402
from hrlctf.nodes.topics import GAME  # noqa: E402
from hrlctf.sim3d import wire  # noqa: E402
from hrlctf.sim3d.launch import LaunchError, launch  # noqa: E402
from hrlctf.sim3d.launch_config import load_launch  # noqa: E402
from hrlctf.sim3d.match import Sim3DMatch  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def recorded_events(path):
    """(stamp ns, kind, robot, row, col, detail) of every /ctf/events message in an MCAP file (mcap_ros2)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.kind, m.robot, m.row, m.col, m.detail)
                for _, _, _, m in r.iter_decoded_messages(topics=["/ctf/events"])]
EXAMPLE = ROOT / "configs" / "launch-thesis.toml"


_COUNT = iter(range(40))  # this worker's domains so far (one test's leftovers never reach the next test)


@pytest.fixture
def domains(worker_id: str):
    """DDS domains of this test worker's own: a fresh one per call."""
    base = 120 + 40 * (0 if worker_id == "master" else int(worker_id.removeprefix("gw")) % 2)
    return lambda: base + next(_COUNT)


@pytest.mark.parametrize(("data", "words"), [
    ({"gamez": {}}, ["unknown key 'gamez'", "allowed tables: game, hitl, match, process, record, sim, transport"]),
    ({"record": {"path": "x.bag"}}, ["record.path = 'x.bag' is not allowed", "ending in .mcap"]),
    ({"match": {"clock": "wallclock"}}, ["match.clock = 'wallclock' is not allowed", "'lockstep' or 'realtime'"]),
    ({"match": {"rtf": 0.0}}, ["match.rtf", "0.01..100"]),
    ({"match": {"seeds": 3}}, ["unknown key 'match.seeds'", "allowed keys here: blue, clock, red, rtf, seed"]),
    ({"transport": {"kind": "zmq"}}, ["transport.kind = 'zmq'", "'dds' or 'inproc'"]),
    ({"transport": {"domain": 999}}, ["transport.domain", "0..232"]),
    ({"transport": {"isolate": True, "interface": "eth0"}}, ["transport.interface = 'eth0'", "'lo' with"]),
    ({"transport": {"isolate": True, "kind": "inproc"}}, ["transport.isolate", "transport.kind = 'inproc'"]),
    ({"transport": {"isolate": True, "peers": ["10.0.0.2"]}}, ["transport.peers", "loopback addresses"]),
    ({"process": [{"name": "all", "nodes": ["world", "controllers", "emulator", "planner", "radio"]}]},
     ["process 'all' nodes", "world, controllers, emulator, planner", "radio"]),
    ({"process": [{"name": "a", "nodes": ["world", "controllers", "emulator"]}]}, ["node 'planner'", "exactly one"]),
    ({"process": [{"name": "a", "nodes": ["world", "emulator", "planner", "controllers"]},
                  {"name": "b", "nodes": ["controller:blue_g9"]}]},
     ["node 'controller:blue_g9'", "a robot of the game: blue_g0, blue_g1"]),
    ({"process": [{"name": "a", "nodes": ["world", "emulator", "planner"]},
                  {"name": "b", "nodes": ["controller:blue_g0"]}]},
     ["node 'controllers'", "robots without a process of their own (blue_g1, blue_g2"]),
    ({"process": [{"name": "a", "nodes": ["world", "emulator", "planner", "controllers"]},
                  {"name": "b", "nodes": ["controller:blue_g0"]}]},
     ["node 'controllers'", "apart from the world's process when a robot's controller runs apart"]),
    ({"process": [{"name": "a", "nodes": ["world", "emulator", "planner", "controllers"]},
                  {"name": "b", "nodes": ["controller:"]}]},
     ["process 'b' nodes", "or controller:<robot>"]),
    ({"process": [{"name": "a", "nodes": ["world", "controllers", "emulator"]}, {"name": "b", "nodes": ["planner"],
                                                                              "outside": True}]},
     ["match.clock = 'lockstep' is not allowed", "'realtime' with an outside process ('b')"]),
    ({"match": {"clock": "realtime"}, "process": [{"name": "a", "nodes": ["world", "controllers"], "outside": True},
                                                  {"name": "b", "nodes": ["emulator", "planner"]}]},
     ["process 'a' outside", "the world's process runs the clock"]),
    ({"process": [{"name": "a", "nodes": ["world", "controllers", "emulator", "planner"], "outside": "yes"}]},
     ["outside"]),
    ({"sim": {"links": {"loss": 0.1}}}, ["sim.links", "a perfect link (all zero) with transport.kind = 'dds'"]),
    ({"game": {"preset": "thesis", "max_step": 4}}, ["unknown key 'game.max_step'"]),
    ({"sim": {"gps_noise": -1.0}}, ["sim.gps_noise"]),
])
def test_launch_files_are_checked_key_by_key(data, words):
    with pytest.raises(ConfigError) as e:
        load_launch(data=data)
    assert all(w in str(e.value) for w in words), str(e.value)


def test_the_example_launch_file_and_overrides():
    cfg = load_launch(EXAMPLE, ["match.seed=4", "game.max_steps=30", "sim.gps_noise=0.1"])
    assert (cfg.match.seed, cfg.game.max_steps, cfg.sim.gps_noise) == (4, 30, 0.1)
    assert [p.name for p in cfg.process] == ["sim", "emulator", "planner"] and cfg.transport.interface == "lo"
    with pytest.raises(ConfigError, match="override 'seed=4' is not allowed; expected game.KEY=VALUE"):
        load_launch(EXAMPLE, ["seed=4"])
    with pytest.raises(ConfigError, match="match.seed"):
        load_launch(EXAMPLE, ["match.seed=-1"])


def _observe(domain: int, run):
    """Run ``run()`` while a DDS observer in this process collects the game's events, faults and last state."""
    bus = DdsBus(domain)
    seen: dict[str, list] = {k: [] for k in ("/ctf/events", "/ctf/faults", "/ctf/state", "/ctf/outcome")}
    for name, got in seen.items():
        t = GAME[name]
        bus.subscribe(t.name, t.type, t.qos, got.append)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            bus.spin(0.02)

    th = threading.Thread(target=spin, daemon=True)
    th.start()
    try:
        out = run()
        time.sleep(0.3)
    finally:
        stop.set()
        th.join()
        bus.close()
    return out, seen


def _same_match(out, seen, cfg, seed):
    """Assert the launched match ``out`` (``seen``: what an observer heard) is the in-process match of ``cfg``;
    returns that match and its outcome."""
    m = Sim3DMatch(cfg.game, cfg.match.blue, cfg.match.red, seed=seed, sim=cfg.sim)
    ref = m.run()
    assert (out.winner, out.reason, out.decisions, out.kills, out.ground_left, out.sim_time) == \
        (ref.winner, ref.reason, ref.decisions, ref.kills, ref.ground_left, ref.sim_time)
    assert [wire.event_of(e) for e in seen["/ctf/events"]] == list(ref.events)
    assert np.array_equal(np.asarray(seen["/ctf/state"][-1].pos).reshape(-1, 2), m.emulator.state.pos[0])
    return m, ref


CASES = [("tiny", s, 0.0, 6) for s in range(3)] + [("thesis", s, 0.0, 4) for s in range(3)] + \
        [("scouts", s, 0.0, 3) for s in range(2)] + [("thesis", 7, 0.15, 4)]


@pytest.mark.parametrize(("game", "seed", "noise", "steps"), CASES)
def test_lockstep_in_three_processes_is_the_in_process_match(game, seed, noise, steps, domains, tmp_path):
    d = domains()
    record = {"path": str(tmp_path / "match.mcap")} if seed == 2 else {}  # one game of each kind also records
    cfg = load_launch(data={"game": {"preset": game, "max_steps": steps}, "sim": {"gps_noise": noise},
                            "match": {"seed": seed}, "transport": {"domain": d}, "record": record})
    out, seen = _observe(d, lambda: launch(cfg, timeout=60))
    m, ref = _same_match(out, seen, cfg, seed)
    assert [wire.fault_of(f) for f in seen["/ctf/faults"]] == m.faults
    last = seen["/ctf/state"][-1]
    st = m.emulator.state
    assert np.array_equal(np.asarray(last.pos).reshape(-1, 2), st.pos[0])
    assert np.array_equal(last.alive, st.alive[0]) and (last.t, last.winner, last.reason, last.rng) == \
        (int(st.t[0]), int(st.winner[0]), int(st.reason[0]), int(st.rng[0]))
    if record:  # the world's process recorded the match from DDS: the same events
        assert recorded_events(record["path"]) == [(round(e.t * 1e9), e.kind, e.robot, e.cell[0], e.cell[1],
                                                    e.detail) for e in ref.events]


@pytest.mark.parametrize(("game", "seed", "noise", "steps", "own"), [("thesis", 7, 0.15, 4, ["blue_g0", "red_g2"]),
                                                                     ("scouts", 0, 0.0, 2, ["blue_a0", "red_g1"])])
def test_controllers_in_processes_of_their_own_play_the_in_process_match(game, seed, noise, steps, own, domains):
    """The controllers apart from the physics (sensors, wheel commands and thrust setpoints over DDS): two robots
    with a process each, the others together in one, six processes in all."""
    d = domains()
    procs = [{"name": "sim", "nodes": ["world"]}, {"name": "robots", "nodes": ["controllers"]},
             {"name": "emulator", "nodes": ["emulator"]}, {"name": "planner", "nodes": ["planner"]},
             *({"name": f"r{i}", "nodes": [f"controller:{r}"]} for i, r in enumerate(own))]
    cfg = load_launch(data={"game": {"preset": game, "max_steps": steps}, "sim": {"gps_noise": noise},
                            "match": {"seed": seed}, "transport": {"domain": d}, "process": procs})
    out, seen = _observe(d, lambda: launch(cfg, timeout=60))
    _same_match(out, seen, cfg, seed)


def test_the_realtime_clock_paces_the_match(domains):
    """``clock = "realtime"``: the world paces the physics, the others follow /clock; the match completes and never
    runs ahead of rtf x wall time (whether it ends as the lockstep match does is reported by the benchmark)."""
    cfg = load_launch(data={"game": {"preset": "thesis", "max_steps": 4}, "match": {"clock": "realtime", "rtf": 6.0},
                            "transport": {"domain": domains()}})
    lines = []
    out = launch(cfg, timeout=60, log=lines.append)
    assert out.decisions >= 1 and out.winner in (0, 1, 2)
    assert out.sim_time / out.wall_time <= 6.0 * 1.05
    assert any(x.startswith("late control ticks: ") for x in lines)


def test_an_isolated_graph_plays_the_same_match_and_nothing_outside_hears_it(domains):
    from hrlctf.nodes import netns

    why = netns.available()
    if why is not None:
        pytest.skip(why)
    d = domains()
    cfg = load_launch(data={"game": {"preset": "tiny", "max_steps": 6}, "match": {"seed": 1},
                            "transport": {"domain": d, "isolate": True}})
    spaces = []

    def log(line):
        if line.startswith("started "):
            spaces.append(netns.namespace_of(int(line.rsplit("pid", 1)[1])))

    out, seen = _observe(d, lambda: launch(cfg, timeout=60, log=log))  # an observer outside, on the same domain
    ref = Sim3DMatch(cfg.game, cfg.match.blue, cfg.match.red, seed=1, sim=cfg.sim).run()
    assert (out.winner, out.reason, out.decisions, out.kills, out.sim_time) == \
        (ref.winner, ref.reason, ref.decisions, ref.kills, ref.sim_time)
    assert len(spaces) == 3 and len(set(spaces)) == 1 and spaces[0] != netns.namespace_of()
    assert out.decisions > 0 and seen["/ctf/events"] == [] and seen["/ctf/state"] == []


def test_a_process_that_fails_at_start_is_named_with_its_stderr(domains):
    cfg = load_launch(data={"game": {"preset": "tiny"}, "match": {"red": "no_such_player"},
                            "transport": {"domain": domains()}})
    t0 = time.monotonic()
    with pytest.raises(LaunchError) as e:
        launch(cfg, timeout=30)
    msg = str(e.value)
    assert "process 'planner' failed" in msg and "no_such_player" in msg, msg
    assert time.monotonic() - t0 < 25  # the launcher did not wait for the others' timeout


def test_a_domain_that_already_holds_a_graph_is_refused_with_the_reason(domains):
    from hrlctf.nodes.interfaces import msg_type

    d = domains()
    other = DdsBus(d)  # another graph's emulator, as far as the map goes
    t = GAME["/ctf/map"]
    other.publisher(t.name, t.type, t.qos).publish(msg_type(t.type)())
    cfg = load_launch(data={"game": {"preset": "tiny", "max_steps": 3}, "transport": {"domain": d}})
    try:
        with pytest.raises(LaunchError) as e:
            launch(cfg, timeout=30)
    finally:
        other.close()
    assert "2 writers of /ctf/map" in str(e.value) and "another graph runs there" in str(e.value), str(e.value)


def test_inproc_transport_and_the_cli(capsys):
    code = main(["launch", str(EXAMPLE), "--set", "transport.kind=inproc", "--set", "game.max_steps=3"])
    out = capsys.readouterr().out
    assert code == 0 and "(astar vs patrol)" in out and "real-time factor" in out
    assert main(["launch", str(EXAMPLE), "--set", "match.clock=fast"]) == 2
    assert "match.clock = 'fast' is not allowed" in capsys.readouterr().err
    assert main(["launch", str(EXAMPLE), "--isolate", "--set", "transport.kind=inproc"]) == 2  # --isolate is the key
    assert "transport.isolate = True is not allowed" in capsys.readouterr().err


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return "State:\tZ" not in f.read()
    except FileNotFoundError:
        return False


def test_killing_the_launcher_leaves_no_child_and_topics_lists_the_graph(domains, tmp_path):
    d = domains()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # at real time the match lasts a minute: it runs for as long as the test looks (in lockstep, on a fast
    # machine, it can end before `echo` starts)
    proc = subprocess.Popen([sys.executable, "-m", "hrlctf.cli", "launch", str(EXAMPLE), "--set",
                             f"transport.domain={d}", "--set", "game.max_steps=400", "--set", "match.clock=realtime",
                             "--set", "match.rtf=1"],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env)
    pids = []
    try:
        while len(pids) < 3:
            line = proc.stderr.readline()
            assert line, "the launcher stopped before starting its processes"
            if line.startswith("started "):
                pids.append(int(line.rsplit("pid", 1)[1]))
        want = {"/ctf/map": "hrlctf_msgs/msg/FieldMap", "/blue_g0/gps/fix": "sensor_msgs/msg/NavSatFix",
                "/red_g3/status": "hrlctf_msgs/msg/RobotStatus", "/clock": "rosgraph_msgs/msg/Clock"}
        listed: dict[str, str] = {}
        end = time.monotonic() + 90  # the processes were started, not built: the world's can take a while
        while not want.items() <= listed.items() and time.monotonic() < end:
            topics = subprocess.run([sys.executable, "-m", "hrlctf.cli", "topics", "--domain", str(d), "--seconds",
                                     "3"], capture_output=True, text=True, timeout=60, env=env)
            listed = dict(line.split("  ") for line in topics.stdout.splitlines())
        assert {k: listed.get(k) for k in want} == want, listed
        # the samples flow once the match runs (after every process is built: on a cold cache, a minute)
        echo = subprocess.run([sys.executable, "-m", "hrlctf.cli", "echo", "/blue_g0/status", "--domain", str(d),
                               "--count", "2", "--seconds", "90"], capture_output=True, text=True, timeout=150, env=env)
        assert echo.stdout, echo.stderr[-1500:]
        first = json.loads(echo.stdout.splitlines()[0])
        assert first["robot"] == "blue_g0" and set(first) >= {"header", "x", "y", "seq", "reached", "enabled"}
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    end = time.monotonic() + 10
    while any(_alive(p) for p in pids) and time.monotonic() < end:
        time.sleep(0.1)
    assert not [p for p in pids if _alive(p)]


def test_the_node_command_names_what_is_wrong(capsys):
    assert main(["node", "radio", "--launch", str(EXAMPLE)]) == 2
    err = capsys.readouterr().err
    assert "process 'radio' is not in the launch file; expected one of sim, emulator, planner" in err
    assert main(["node", "planner", "--launch", str(EXAMPLE), "--set", "transport.kind=inproc"]) == 2
    assert "runs in one process: use hrlctf launch" in capsys.readouterr().err
    from hrlctf.sim3d.launch import run_process

    cfg = load_launch(data={"match": {"clock": "realtime"}, "process": [
        {"name": "sim", "nodes": ["world", "controllers", "emulator"]},
        {"name": "planner", "nodes": ["planner"], "outside": True}]})
    with pytest.raises(ConfigError, match="process 'planner' has outside = true in the launch file: a program of "
                                          "your own runs its nodes \\(planner\\)"):
        run_process(cfg, "planner")


def test_an_outside_planner_replaces_ours_and_the_match_completes(domains):
    """The thesis's node swap: a planner written with plain cyclonedds and the ROS 2 type names (tests/sim3d/
    outside_planner.py) plays the match in place of ours; the robots go where it sends them."""
    from hrlctf.nodes.dds import cyclone_config

    d = domains()
    cfg = load_launch(data={"game": {"preset": "tiny", "max_steps": 4}, "match": {"seed": 2, "clock": "realtime",
                                                                                  "rtf": 2.0},
                            "transport": {"domain": d},
                            "process": [{"name": "sim", "nodes": ["world", "controllers"]},
                                        {"name": "emulator", "nodes": ["emulator"]},
                                        {"name": "planner", "nodes": ["planner"], "outside": True}]})
    proc = subprocess.Popen([sys.executable, str(Path(__file__).with_name("outside_planner.py")), str(d), "240"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "CYCLONEDDS_URI": cyclone_config()})
    try:
        lines: list[str] = []
        out, seen = _observe(d, lambda: launch(cfg, timeout=60, log=lines.append))
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr[-2000:]
    assert "process planner (planner) is outside: start your program for it" in lines
    rows = [json.loads(x) for x in stdout.splitlines()]
    names = rows[0]["robots"]
    assert rows[-1] == {"outcome": True, "winner": out.winner, "reason": out.reason, "decisions": out.decisions}
    played = rows[1:-1]
    assert out.decisions >= 1 and [r["decision"] for r in played] == list(range(out.decisions))
    assert [r["t"] for r in played] == list(range(1, out.decisions + 1))
    last = seen["/ctf/state"][-1]  # every living robot stands where the outside planner sent it last
    cells = np.asarray(last.pos).reshape(-1, 2)
    for k, n in enumerate(names):
        if last.alive[k] and n in played[-1]["moved"]:
            assert list(cells[k]) == played[-1]["moved"][n], (n, played)
