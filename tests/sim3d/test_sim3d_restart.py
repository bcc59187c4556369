"""Crash and restart: a planner, the emulator and the robots' controllers killed with SIGKILL mid-match
(realtime clock) are replaced by their standbys and rejoin the match: the planner under a new epoch, on the
decision the emulator has open; the emulator from the referee state it saved, the same game as before the kill;
the controllers with what they are told again. The match completes."""

from __future__ import annotations

import os
import re
import sys

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco", reason="the sim3d extra is not installed (pip install -e '.[sim3d]')")
pytest.importorskip("cyclonedds", reason="the nodes extra is not installed (pip install -e '.[nodes]')")

from hrlctf.game.config import ConfigError  # noqa: E402
from hrlctf.sim3d.hitl import KillPlan  # noqa: E402
from hrlctf.sim3d.launch import LaunchError, launch  # noqa: E402
from hrlctf.sim3d.launch_config import load_launch  # noqa: E402
from hrlctf.sim3d.wire import snapshot_digest  # noqa: E402

DOMAIN = 117  # this file's own, and 116 for the world test (test_dds 100-101, distributed 110-111, hitl 118,
# launch 120-199): tests of one file may run at once in two workers
PROCS = [{"name": "sim", "nodes": ["world"]}, {"name": "robots", "nodes": ["controllers"], "restart": True},
         {"name": "emulator", "nodes": ["emulator"], "restart": True},
         {"name": "planner", "nodes": ["planner"], "restart": True}]


def _messages(path, topics):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(ch.topic, m.header.stamp.sec + m.header.stamp.nanosec / 1e9, m)
                for _, ch, _, m in r.iter_decoded_messages(topics=topics)]


def test_a_killed_planner_emulator_and_controllers_come_back_and_the_match_completes(tmp_path):
    record = tmp_path / "match.mcap"
    cfg = load_launch(data={"game": {"preset": "thesis", "max_steps": 8}, "process": PROCS,
                            "match": {"seed": 1, "clock": "realtime", "rtf": 1.0}, "transport": {"domain": DOMAIN},
                            "record": {"path": str(record)}})
    kills = KillPlan([(3.0, "planner"), (9.0, "emulator"), (15.0, "robots")])  # wall seconds after the clock started
    lines: list[str] = []
    out = launch(cfg, timeout=60, log=lines.append, watch=kills)
    killed = {n: t - kills.start for n, t in kills.killed.items()}
    assert out.decisions == 8 or out.reason != "time limit", (out, lines)  # the match completes
    assert set(killed) == {"planner", "emulator", "robots"}
    for name in ("planner", "emulator", "robots"):
        assert any(x.startswith(f"process '{name}' failed (signal 9)") and "restarting (1 of 5)" in x
                   for x in lines), lines
        assert any(x.startswith(f"restarted {name} ({name if name != 'robots' else 'controllers'}) from its standby")
                   for x in lines), lines
        # it rejoined and said where its time went (how long it takes is benchmarks/links.py's: target 3 s)
        assert any(re.match(rf"{name}: rejoined [\d.]+ s after", x) for x in lines), lines
    msgs = _messages(record, ["/ctf/decision/result", "/blue_g0/waypoint", "/blue_g0/status", "/ctf/faults",
                              "/ctf/state"])
    # the emulator: the game it took up is the one it left (its last snapshot before the kill: the restarted one
    # says which state it resumed; its own first snapshot may be overtaken by the next before the recorder, in
    # another process, has found the new writer), and every decision closed once, in order (a result sent again
    # on restart is the same decision's)
    kill = kills.killed_sim["emulator"]  # (the world's clock: under load it lags the wall clock by seconds)
    before = [m for topic, t, m in msgs if topic == "/ctf/state" and t < kill][-1]
    resumed = [x for x in lines if x.startswith("emulator: resumed the referee state")]
    assert resumed == [f"emulator: resumed the referee state of decision {before.decision} (state "
                       f"{snapshot_digest(before)})"], (resumed, kill, before)
    decided = [m.decision for topic, _, m in msgs if topic == "/ctf/decision/result"]
    assert sorted(set(decided)) == list(range(out.decisions)) and decided == sorted(decided), decided
    epochs = {}
    for topic, t, m in msgs:
        if topic == "/blue_g0/waypoint":
            epochs.setdefault(m.epoch, t)
    assert len(epochs) == 2 and 0 in epochs, epochs  # the restarted planner took a new epoch
    new = min(t for e, t in epochs.items() if e != 0)  # the first restart's first waypoint
    results = [t for topic, t, _ in msgs if topic == "/ctf/decision/result"]
    assert any(t > new for t in results)  # decisions closed after the planner came back
    # (a standby takes over within about a second, under link_timeout: the robots need not hold meanwhile)
    statuses = [t for topic, t, m in msgs if topic == "/blue_g0/status"]
    later = statuses[next(i for i, t in enumerate(statuses) if t > 1.0):]
    assert 0.0 not in later  # a restarted controller reports once it has the clock, not stamped 0
    gap = max(b - a for a, b in zip(statuses, statuses[1:], strict=False))
    print(f"planner back (first waypoint of the new epoch) at {new:.1f} s; longest status gap {gap:.1f} s",
          *[x for x in lines if "rejoined" in x], sep="\n", file=sys.stderr)


@pytest.mark.parametrize(("procs", "clock", "words"), [
    (PROCS, "lockstep", "'realtime' with a process that restarts ('robots')"),
    ([{"name": "sim", "nodes": ["world", "controllers"], "restart": True},
      {"name": "rest", "nodes": ["emulator", "planner"]}], "realtime", "process 'sim' restart"),
])
def test_restart_is_refused_where_it_cannot_work(procs, clock, words):
    with pytest.raises(ConfigError, match=re.escape(words)):
        load_launch(data={"process": procs, "match": {"clock": clock}})


def test_a_world_that_dies_ends_the_match_saying_so_and_stops_the_rest(tmp_path):
    cfg = load_launch(data={"game": {"preset": "thesis", "max_steps": 8}, "process": PROCS[:1] + PROCS[2:] + [
        {"name": "robots", "nodes": ["controllers"]}], "match": {"seed": 0, "clock": "realtime", "rtf": 2.0},
        "transport": {"domain": DOMAIN - 1}})
    pids: dict[str, int] = {}
    kills = KillPlan([(4.0, "sim")])

    def watch(errs, children):
        pids.update({n: c.pid for n, c in children.items()})
        kills(errs, children)

    with pytest.raises(LaunchError) as e:
        launch(cfg, timeout=60, watch=watch)
    text = str(e.value)
    assert text.startswith("the match ended without an outcome: the world's process 'sim' died (signal 9); the "
                           "referee had closed "), text
    assert re.search(r"closed \d+ decisions \(kills blue \d+, red \d+\) at [\d.]+ s simulated; the other processes "
                     r"were stopped", text), text
    for pid in pids.values():  # none left running
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
