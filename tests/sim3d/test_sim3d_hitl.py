"""``hrlctf hitl``: base, robots and world in network namespaces of their own, the radio between base and robots
lossy (0, 1 and 10 % each way, the tiny and the thesis game), delayed (40 ms round trip) and cut. The match
completes, every robot holds within link_timeout + 0.5 s of the cut and is reported, and nothing of the graph
reaches the host's network. Needs root, iproute2, nftables and iptables (skips otherwise)."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco", reason="the sim3d extra is not installed (pip install -e '.[sim3d]')")
pytest.importorskip("cyclonedds", reason="the nodes extra is not installed (pip install -e '.[nodes]')")

from hrlctf.game.config import ConfigError  # noqa: E402
from hrlctf.nodes.testbed import missing  # noqa: E402
from hrlctf.sim3d.config import SimConfig  # noqa: E402
from hrlctf.sim3d.hitl import hosts_of  # noqa: E402
from hrlctf.sim3d.launch_config import load_launch  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "configs" / "hitl-thesis.toml"
DOMAIN = 118  # this file's own (test_dds 100-101, distributed 110-111, launch 120-199)


def _messages(path: Path, topics: list[str]) -> list[tuple[str, float, object]]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(ch.topic, m.header.stamp.sec + m.header.stamp.nanosec / 1e9, m)
                for _, ch, _, m in r.iter_decoded_messages(topics=topics)]


def _robots(path: Path) -> list[str]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        channels = make_reader(f).get_summary().channels.values()
    return sorted(m.group(1) for c in channels if (m := re.fullmatch(r"/(\w+)/status", c.topic)))


# the matrix: both games at 0, 1 and 10 % loss each way, 20 +- 5 ms each way (40 ms round trip), one 3 s cut
# (the tiny game's seed 1 ends in its first decision, before the cut; its seed 2 plays 5, to 13 s)
SEEDS = {"tiny": 2, "thesis": 1}
MATRIX = [("tiny", 0.0), ("tiny", 0.01), ("tiny", 0.1), ("thesis", 0.0), ("thesis", 0.01), ("thesis", 0.1)]


@pytest.mark.skipif(missing(delay=True) is not None, reason=f"no network namespaces here: {missing(delay=True)}")
@pytest.mark.parametrize(("game", "loss"), MATRIX, ids=[f"{g}-{loss:.0%}" for g, loss in MATRIX])
def test_a_match_over_a_lossy_cut_radio_completes_and_the_robots_hold_while_cut(tmp_path, game, loss):
    from hrlctf.nodes.discovery import discover

    record = tmp_path / "hitl.mcap"
    start, length = 4.0, 3.0
    heard: list = []
    listen = threading.Thread(target=lambda: heard.extend(discover(DOMAIN, 12.0)))  # the host's own network
    listen.start()
    prefix = f"hrlh{MATRIX.index((game, loss))}"  # each case its own namespaces (the cases may run side by side)
    launch_file = tmp_path / "hitl.toml"  # the example, with the game asked
    launch_file.write_text(EXAMPLE.read_text().replace('preset = "thesis"', f'preset = "{game}"'))
    proc = subprocess.run(
        [sys.executable, "-m", "hrlctf.cli", "hitl", str(launch_file), "--set", "game.max_steps=6",
         "--set", f"match.seed={SEEDS[game]}", "--set", "match.rtf=1", "--set", f"hitl.loss={loss}",
         "--set", "hitl.delay=0.02", "--set", "hitl.jitter=0.005", "--set", f"hitl.cuts=[[{start}, {length}]]",
         "--set", f"hitl.prefix={prefix}", "--set", "hitl.subnet=10.79.0", "--set", f"transport.domain={DOMAIN}",
         "--set", f"record.path={record}"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    listen.join()
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "cut the link between base and robots at 4 s simulated" in proc.stderr
    assert f"between base and robots, each way: loss {loss:.0%}, delay 20 ± 5 ms" in proc.stderr
    assert "simulated" in proc.stdout and "real-time factor" in proc.stdout
    assert heard == []  # nothing of the graph on the host's loopback
    names = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert f"{prefix}_" not in names  # the namespaces are gone

    sim = SimConfig()
    robots = _robots(record)
    assert len(robots) == (2 if game == "tiny" else 8), robots
    kinds = ("gps/fix", "waypoint_ack", "waypoint", "status", "disable")
    msgs = _messages(record, ["/ctf/faults", "/ctf/decision/result", *[f"/{r}/{k}" for r in robots for k in kinds]])
    # every waypoint the base sent was answered by its robot, followed (a status names it), or reported unacked
    sent = {(m.robot, m.epoch, m.seq) for topic, _, m in msgs if topic.endswith("/waypoint")}
    answered = {(m.robot, m.epoch, m.seq) for topic, _, m in msgs if topic.endswith("/waypoint_ack")}
    followed: dict[tuple[str, int], int] = {}
    for topic, _, m in msgs:
        if topic.endswith("/status"):
            followed[(m.robot, m.epoch)] = max(followed.get((m.robot, m.epoch), -1), m.seq)
    unacked = {(m.robot, int(re.search(r"#(\d+)", m.detail).group(1))) for topic, _, m in msgs
               if topic == "/ctf/faults" and m.kind == "unacked"}
    lost = [w for w in sent if w not in answered and followed.get(w[:2], -1) < w[2] and (w[0], w[2]) not in unacked]
    assert sent and not lost, lost
    # every robot told it is dead confirmed it (a status with enabled false after its first Disable)
    disabled: dict[str, float] = {}
    for topic, t, m in msgs:
        if topic.endswith("/disable"):
            disabled.setdefault(m.robot, t)
    for robot, first in disabled.items():
        assert any(not m.enabled for topic, t, m in msgs if topic == f"/{robot}/status" and t >= first), robot
    links: dict[str, float] = {}  # each robot's first hold after the cut began (a loaded machine may starve the
    for topic, t, m in msgs:       # base of CPU for 2 s later on: a hold then is right, and not this test's)
        if topic == "/ctf/faults" and m.kind == "link" and t >= start:
            links.setdefault(m.robot, t)
    dead = {m.robot for topic, _, m in msgs if topic == "/ctf/faults" and m.kind == "bad_message"}
    alive = {r for r in robots if disabled.get(r, math.inf) > start}  # a robot killed before the cut has nothing
    assert set(links) == alive and not dead, (links, alive)            # to lose
    # the cut came when the world's clock reached it; each hold from the cut, within link_timeout + 0.5 s of it
    cut = float(re.search(r"cut the link between base and robots at 4 s simulated \(the world's clock at ([\d.]+) s",
                          proc.stderr).group(1))
    assert start <= cut <= start + 0.5
    for robot, t in links.items():
        assert start <= t <= cut + sim.link_timeout + 0.5, (robot, t, cut)
    for robot, t in links.items():  # held: a rover stands until it hears a waypoint again (its next answer)
        back = min([s for topic, s, _ in msgs if topic == f"/{robot}/waypoint_ack" and s > t], default=math.inf)
        track = [(m.latitude, m.longitude) for topic, s, m in msgs
                 if topic == f"/{robot}/gps/fix" and t + 0.5 <= s <= min(back, start + length)]
        assert len(track) >= 3, (robot, t, back)
        c = math.cos(math.radians(sim.lat0))
        moved = max(math.hypot((a - track[0][0]) * 111_320, (b - track[0][1]) * 111_320 * c) for a, b in track)
        assert moved < 0.05, (robot, moved)
    results = [t for topic, t, _ in msgs if topic == "/ctf/decision/result"]
    assert results[-1] > start + length  # the match went on after the cut
    assert len(results) == 6 or "capture" in proc.stdout or "elimination" in proc.stdout, proc.stdout


def test_hitl_needs_the_controllers_and_the_base_apart(tmp_path):
    with pytest.raises(ConfigError, match="needs the controllers in a \\[\\[process\\]\\] of their own"):
        hosts_of(load_launch())
    data = {"match": {"clock": "realtime"}, "process": [
        {"name": "sim", "nodes": ["world", "emulator"]}, {"name": "robots", "nodes": ["controllers"]},
        {"name": "planner", "nodes": ["planner"]}]}
    with pytest.raises(ConfigError, match="node 'emulator' is in process 'sim' with the world"):
        hosts_of(load_launch(data=data))
    assert hosts_of(load_launch(EXAMPLE)) == {"sim": "sim", "robots": "robots", "emulator": "base", "planner": "base"}
    data = {"match": {"clock": "realtime"}, "process": [
        {"name": "sim", "nodes": ["world"]}, {"name": "rest", "nodes": ["controllers"]},
        {"name": "g0", "nodes": ["controller:blue_g0"]}, {"name": "base", "nodes": ["emulator", "planner"]}]}
    assert hosts_of(load_launch(data=data)) == {"sim": "sim", "rest": "robot0", "g0": "robot1", "base": "base"}
    with pytest.raises(ConfigError, match=r"hitl.cuts\[1\]"):
        load_launch(EXAMPLE, ["hitl.cuts=[[10, 3], [11, 2]]"])
    with pytest.raises(ConfigError, match="hitl.loss"):
        load_launch(EXAMPLE, ["hitl.loss=2"])
    with pytest.raises(ConfigError, match="hitl.loss = 0.015 is not allowed.*in whole per cent"):
        load_launch(EXAMPLE, ["hitl.loss=0.015"])
    with pytest.raises(ConfigError, match=r"hitl.delay = -0.01 is not allowed; expected a number of seconds in 0..10"):
        load_launch(EXAMPLE, ["hitl.delay=-0.01"])
    with pytest.raises(ConfigError, match=r"hitl.jitter = 0.03 is not allowed; expected .* in 0..delay \(0.02\)"):
        load_launch(EXAMPLE, ["hitl.delay=0.02", "hitl.jitter=0.03"])
    with pytest.raises(ConfigError, match=r"hitl.rate_kbit = 4 is not allowed; expected 0 \(unlimited\) or"):
        load_launch(EXAMPLE, ["hitl.rate_kbit=4"])
