"""The radio between base and robots, in process: the seeded link model (loss, delay, jitter, duplicates, bit
errors), the waypoint protocol over it (the same number sent again until acknowledged, executed once), and whole
matches over lossy links."""

from __future__ import annotations

import math
import os
import struct
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco", reason="the sim3d extra is not installed (pip install -e '.[sim3d]')")

from hrlctf.game.config import ConfigError, preset  # noqa: E402
from hrlctf.nodes.bus import InprocBus  # noqa: E402
from hrlctf.nodes.interfaces import msg_type  # noqa: E402
from hrlctf.nodes.links import LinkConfig, LinkModel, _flip, on_radio  # noqa: E402
from hrlctf.nodes.node import Clock  # noqa: E402
from hrlctf.nodes.topics import robot_topic  # noqa: E402
from hrlctf.sim3d import wire  # noqa: E402
from hrlctf.sim3d.config import SimConfig, sim_config  # noqa: E402
from hrlctf.sim3d.match import Sim3DMatch  # noqa: E402
from hrlctf.sim3d.messages import Waypoint  # noqa: E402


@pytest.mark.parametrize(("over", "words"), [
    (["links.loss=1.5"], ["sim.links.loss = 1.5 is not allowed", "a probability in 0..1"]),
    (["links.delay=-0.1"], ["sim.links.delay = -0.1", "0..10"]),
    (["links.delay=0.02", "links.jitter=0.05"], ["sim.links.jitter = 0.05", "0..delay (0.02)"]),
    (["links.duplicate=2"], ["sim.links.duplicate"]),
    (["links.lose=0.1"], ["unknown key 'sim.links.lose'", "corrupt, delay, duplicate, jitter, loss, outages, seed"]),
    (["ack_timeout=0"], ["sim.ack_timeout", "0.01..decision_timeout"]),
    (["max_retries=-1"], ["sim.max_retries", "0..100"]),
])
def test_bad_link_settings_name_the_field(over, words):
    with pytest.raises(ConfigError) as e:
        sim_config(over)
    assert all(w in str(e.value) for w in words), str(e.value)


def test_the_radio_carries_the_robots_commands_not_their_sensors():
    assert on_radio("/blue_g0/waypoint") and on_radio("/red_a1/status") and on_radio("/blue_g0/disable")
    assert not on_radio("/blue_g0/gps/fix") and not on_radio("/ctf/state") and not on_radio("/clock")


def test_the_link_model_loses_duplicates_and_delays_at_its_rates():
    n, dt = 20_000, 0.005
    cfg = LinkConfig(loss=0.1, delay=0.02, jitter=0.005, duplicate=0.05, seed=7)
    model = LinkModel(cfg, dt)
    fates = [model.fates(object()) for _ in range(n)]
    lost = sum(not f for f in fates)
    twice = sum(len(f) == 2 for f in fates)
    for count, p, m in ((lost, 0.1, n), (twice, 0.05, n - lost)):  # binomial: within 4 standard deviations
        assert abs(count - p * m) < 4 * math.sqrt(m * p * (1 - p)), (count, p, m)
    ticks = [d for f in fates for d, _ in f]
    assert min(ticks) == round(0.015 / dt) and max(ticks) == round(0.025 / dt)  # delay +- jitter, in ticks
    assert model.counts["lost"] == lost and model.counts["duplicated"] == twice
    again = LinkModel(cfg, dt)  # the same seed: the same fates
    assert [[d for d, _ in again.fates(object())] for _ in range(n)] == [[d for d, _ in f] for f in fates]


def test_a_bit_error_flips_one_bit_of_one_float_field():
    msg = wire.waypoint_msg(Waypoint("blue_g0", 3, 1.5, 2.5, 0.0, (4, 5), 1.0))
    rng = np.random.default_rng(0)
    for _ in range(200):
        bad = _flip(msg, rng)
        diffs = [f for f in ("x", "y", "z") if struct.pack("<d", getattr(bad, f)) != struct.pack("<d", getattr(msg, f))]
        assert len(diffs) == 1
        a, b = (int.from_bytes(struct.pack("<d", getattr(m, diffs[0])), "little") for m in (msg, bad))
        assert bin(a ^ b).count("1") == 1
        assert (bad.robot, bad.seq, bad.row, bad.col) == (msg.robot, msg.seq, msg.row, msg.col)


def test_the_bus_delivers_delayed_copies_at_their_tick_in_the_order_they_are_due():
    clock = Clock(0.01)
    model = LinkModel(LinkConfig(delay=0.05, jitter=0.05, seed=1), 0.01)
    bus = InprocBus(link=model, clock=clock)
    t = robot_topic("blue_g0", "waypoint")
    Wp = msg_type(t.type)
    got, other = [], []
    bus.subscribe(t.name, t.type, t.qos, lambda m: got.append((m.seq, clock.ticks)))
    bus.subscribe("/ctf/test", t.type, t.qos, other.append)
    pub, side = bus.publisher(t.name, t.type, t.qos), bus.publisher("/ctf/test", t.type, t.qos)
    for seq in range(40):
        pub.publish(Wp(robot="blue_g0", seq=seq))
    side.publish(Wp(robot="blue_g0", seq=99))
    bus.spin()
    assert len(other) == 1  # not a radio topic: delivered at once
    for _ in range(12):
        clock.ticks += 1
        bus.spin()
    assert sorted(s for s, _ in got) == list(range(40)) and bus.pending() == 0
    assert all(0 <= tick <= 10 for _, tick in got)
    assert [tick for _, tick in got] == sorted(tick for _, tick in got)  # due order
    assert [s for s, _ in got] != sorted(s for s, _ in got)  # the jitter reordered them
    with pytest.raises(ValueError, match="needs the graph's clock"):
        InprocBus(link=model)


def _match(game: str, steps: int, seed: int, links: LinkConfig) -> Sim3DMatch:
    c = preset(game)
    return Sim3DMatch(c.replace(max_steps=steps, map=replace(c.map, bank_size=8)), "astar", "patrol", seed=seed,
                      sim=SimConfig(links=links))


def test_a_controller_executes_a_waypoint_once_and_ignores_older_ones():
    m = _match("tiny", 3, 0, LinkConfig())
    node = next(n for n in m.nodes if hasattr(n, "executed"))
    name = m.world.names[0]
    t = robot_topic(name, "waypoint")
    pub = m.bus.publisher(t.name, t.type, t.qos)
    acks = []
    a = robot_topic(name, "waypoint_ack")
    m.bus.subscribe(a.name, a.type, a.qos, acks.append)
    x, y = m.world.cell_center(*m.initial_state.pos[0, 0])

    def send(epoch, seq):
        pub.publish(wire.waypoint_msg(Waypoint(name, seq, float(x), float(y), 0.0, tuple(m.initial_state.pos[0, 0]),
                                               0.0), epoch))
        m.bus.spin()

    send(5, 10)
    send(5, 10)  # again: answered again, not executed again
    send(5, 9)  # older: stale
    send(6, 1)  # a new epoch (a restarted planner): executed
    assert [e for e in node.executed if e[0] == name] == [(name, 5, 10), (name, 6, 1)]
    assert [(k.epoch, k.seq, k.accepted) for k in acks] == [(5, 10, True), (5, 10, True), (6, 1, True)]
    assert node.repeats == 1 and node.stale == 1 and "stale waypoint #9" in node.warnings[-1]


def test_a_waypoint_never_answered_is_sent_again_under_its_number_then_reported():
    sim = SimConfig(ack_timeout=0.3, max_retries=2)
    m = _match("tiny", 3, 0, LinkConfig())
    p = m.planner
    p.sim = sim
    wps = p.decide(m.emulator.state, 0.0)
    name, seq = wps[0].robot, wps[0].seq
    for other in wps[1:]:
        p.answered.add((other.robot, other.seq))
    assert p.resend(0.2) == []  # not yet due
    assert [(w.robot, w.seq) for w in p.resend(0.3)] == [(name, seq)]  # the same number
    assert p.resend(0.5) == [] and [(w.robot, w.seq) for w in p.resend(0.6)] == [(name, seq)]
    assert p.resend(0.9) == [] and name in p.unacked  # 1 + 2 sends, then given up
    f = p.faults[-1]
    assert (f.robot, f.kind) == (name, "unacked") and f"#{seq}" in f.detail and "sent 3 times" in f.detail
    assert (name, seq) in p.reported


@pytest.mark.parametrize(("game", "steps", "seed"), [("tiny", 12, 2), ("thesis", 8, 1), ("thesis", 8, 2),
                                                     ("scouts", 6, 0)])
@pytest.mark.parametrize("loss", [0.01, 0.1])
def test_matches_over_a_lossy_link_answer_or_report_every_waypoint_and_execute_each_once(game, steps, seed, loss):
    """Also: every Disable is confirmed by the robot's status (sent again until it is) within 1 s, and the
    world, the simulator's side of the radio, ghosts the dead robot whatever the link does."""
    links = LinkConfig(loss=loss, delay=0.02, jitter=0.005, duplicate=0.01, seed=seed)
    m = _match(game, steps, seed, links)
    sent = []
    m.bus.tap(lambda topic, msg: sent.append((msg.robot, msg.seq)) if topic.endswith("/waypoint") else None)
    out = m.run()
    assert out.decisions == steps or out.reason != "time limit"  # the match completes
    p = m.planner
    assert set(sent) <= p.answered | p.reported  # 100 % of waypoints acknowledged or reported
    executed = [e for n in m.nodes if hasattr(n, "executed") for e in n.executed]
    assert len(executed) == len(set(executed))  # none executed twice
    by_robot: dict[str, list[int]] = {}
    for robot, _, seq in executed:
        by_robot.setdefault(robot, []).append(seq)
    assert all(s == sorted(s) for s in by_robot.values())  # a stale one never overrides a newer one
    for robot, (first, confirmed) in m.emulator_node.disabled.items():  # every Disable obeyed within 1 s
        assert (confirmed if confirmed is not None else out.sim_time) - first <= 1.0, (robot, first, confirmed)
    counts = m.link_model.counts
    assert counts["delayed"] == counts["sent"] - counts["lost"] + counts["duplicated"]  # every copy 15-25 ms late
    if loss == 0.1 and game != "tiny":  # the protocol was exercised: messages lost, waypoints sent again
        assert counts["lost"] > 0 and len(sent) > len(set(sent)), (counts, Counter(sent).most_common(3))


def test_a_lost_disable_is_sent_again_until_the_status_confirms_it_and_the_world_never_misses_it():
    m = _match("thesis", 12, 4, LinkConfig(loss=0.4, delay=0.02, jitter=0.005, seed=4))  # a very bad link (seed 4:
    # five Disables, sent up to 8 times; with seed 3 both Disables got through at once since the first status moved)
    sent = Counter()
    m.bus.tap(lambda topic, msg: sent.update([msg.robot]) if topic.endswith("/disable") else None)
    m.run()
    d = m.emulator_node.disabled
    assert d and not m.emulator_node.unconfirmed and all(c is not None for _, c in d.values())
    assert any(n > 1 for n in sent.values())  # at least one was sent again
    assert all(not m.world.enabled[m.world.names.index(robot)] for robot in d)  # the world ghosted every one


def test_a_robot_silent_for_the_status_timeout_is_reported_and_not_waited_for():
    from hrlctf.sim3d.messages import RobotStatus

    m = _match("tiny", 3, 0, LinkConfig())
    p = m.planner
    p.sim = SimConfig(status_timeout=1.0)
    wps = {w.robot: w for w in p.decide(m.emulator.state, 0.0)}
    assert len(wps) == 2
    quiet, other = list(wps)

    def status(name, t, reached):
        return RobotStatus(name, t, 0.0, 0.0, 0.0, 0.0, wps[name].seq, reached, False, True, 0.0)

    assert not p.due([status(quiet, 0.0, False), status(other, 0.5, True)], m.emulator.state, 0.5)  # moving
    assert p.due([status(quiet, 0.0, False), status(other, 1.1, True)], m.emulator.state, 1.1)  # silent 1.1 s
    f = p.faults[-1]
    assert (f.robot, f.kind) == (quiet, "silent") and "no status for 1.1 s" in f.detail
    assert not p.due([status(quiet, 1.2, False), status(other, 1.2, True)], m.emulator.state, 1.2)  # back: waited for
    with pytest.raises(ConfigError, match="sim.status_timeout"):
        SimConfig(status_timeout=0.2)


def test_bad_outages_name_the_field():
    with pytest.raises(ConfigError, match=r"sim.links.outages\[0\].*a pair"):
        sim_config(["links.outages=[[1, 2, 3]]"])
    with pytest.raises(ConfigError, match=r"sim.links.outages\[1\].*start >= 13"):
        sim_config(["links.outages=[[10, 3], [12, 1]]"])
    with pytest.raises(ConfigError, match=r"sim.link_timeout.*1..60"):
        SimConfig(link_timeout=0.5)
    with pytest.raises(ConfigError, match=r"sim.heartbeat_rate_hz.*0.5..planner_rate_hz"):
        SimConfig(heartbeat_rate_hz=20.0)
    cut = sim_config(["links.outages=[[10, 3]]"]).links
    assert not cut.perfect and cut.down(10.0) and cut.down(12.99) and not cut.down(13.0) and not cut.down(9.9)
    model = LinkModel(cut, 0.005)
    assert model.fates(Waypoint("a", 1, 0, 0, 0, (0, 0), 0), 11.0) == [] and model.counts["cut"] == 1


@pytest.mark.parametrize(("game", "seed"), [("thesis", 1), ("scouts", 0)])
def test_a_robot_that_loses_the_base_holds_then_goes_on_when_the_link_returns(game, seed):
    """A 3 s cut of every radio link: each moving robot stops (a rover) or hovers (a UAV) within link_timeout +
    0.5 s of the cut, a "link" fault names it, and the match goes on when the link comes back."""
    start, length = 6.0, 3.0
    m = _match(game, 14, seed, LinkConfig(outages=((start, length),)))
    fixes: dict[str, list[tuple[float, float, float]]] = {}
    faults = []

    def tap(topic, msg):
        if topic.endswith("/gps/fix"):
            fixes.setdefault(msg.header.frame_id, []).append((m.clock.time, msg.latitude, msg.longitude))
        elif topic == "/ctf/faults" and msg.kind == "link":
            faults.append((m.clock.time, msg.robot))

    m.bus.tap(tap)
    out = m.run()
    assert out.decisions == 14 or out.reason != "time limit"  # the match completes
    ctrl = [n for n in m.nodes if hasattr(n, "holds")]
    holds = {r: t for n in ctrl for r, t in n.holds}
    resumes = [(r, t) for n in ctrl for r, t in n.resumes]
    sim = m.sim
    assert holds, "no robot held"
    for robot, t in holds.items():  # every hold came from the cut, within link_timeout + 0.5 s of it
        assert start + sim.link_timeout - 1.0 / sim.heartbeat_rate_hz <= t <= start + sim.link_timeout + 0.5, \
            (robot, t)
    alive = {n for n in m.world.names if m.emulator_node.disabled.get(n, (math.inf,))[0] > start + length}
    assert set(holds) <= alive and {r for _, r in faults} >= set(holds)  # each hold is reported
    for robot, t in holds.items():  # held: it stays where it is until the link returns
        track = [(lat, lon) for s, lat, lon in fixes[robot] if t + 0.5 <= s <= start + length]
        lat0 = np.radians(sim.lat0)
        moved = max(math.hypot((a - track[0][0]) * 111_320.0, (b - track[0][1]) * 111_320.0 * math.cos(lat0))
                    for a, b in track)
        air = m.world.is_air[m.world.names.index(robot)]
        assert moved < (0.3 if air else 0.05), (robot, moved)  # a rover stands; a UAV hovers (no flying on)
    assert resumes and all(t >= start + length for _, t in resumes)  # going on only once the link is back
    assert {r for r, _ in resumes} == set(holds) or out.reason != "time limit"


def test_a_delayed_lossless_link_sends_nothing_twice_and_a_controller_that_lost_its_waypoint_gets_it_again():
    m = _match("thesis", 8, 1, LinkConfig(delay=0.02, jitter=0.005, seed=1))
    sent = []
    m.bus.tap(lambda topic, msg: sent.append((msg.robot, msg.seq)) if topic.endswith("/waypoint") else None)
    m.run()
    assert sent and len(sent) == len(set(sent)) and m.planner_node.lost == 0  # statuses late by the link: no resend
    # a status after the answer that follows an older waypoint: the controller was restarted and lost it
    m = _match("tiny", 3, 0, LinkConfig())
    m.start()
    node, name = m.planner_node, m.world.names[0]
    wp = m.planner.sent[name]
    again = []
    m.bus.tap(lambda topic, msg: again.append(msg.seq) if topic == f"/{name}/waypoint" else None)
    st = msg_type("hrlctf_msgs/msg/RobotStatus")
    node._on_status(st(header=wire.header(m.clock.time + 1.0), robot=name, seq=-1, enabled=True))
    assert again == [wp.seq] and node.lost == 1
