"""The 3D match as a node graph on the in-process bus: what travels on the topics is the match, the planner's
mirror of the game equals the emulator's game, and bad wire messages are dropped without stopping the match."""

from __future__ import annotations

import math
import os
from collections import defaultdict
from dataclasses import fields, replace

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco", reason="the sim3d extra is not installed (pip install -e '.[sim3d]')")

from hrlctf.game.config import preset  # noqa: E402
from hrlctf.nodes.interfaces import check, msg_type  # noqa: E402
from hrlctf.nodes.topics import GAME, robot_topic  # noqa: E402
from hrlctf.sim3d import wire  # noqa: E402
from hrlctf.sim3d.config import SimConfig  # noqa: E402
from hrlctf.sim3d.match import Sim3DMatch  # noqa: E402


def _cfg(name: str, steps: int):
    c = preset(name)
    return c.replace(max_steps=steps, map=replace(c.map, bank_size=4))


def _publish(m, topic, msg) -> None:
    m.bus.publisher(topic.name, topic.type, topic.qos).publish(msg)


def _state_equal(a, b) -> bool:
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in fields(a) if f.name != "layout")


@pytest.mark.parametrize(("name", "seed", "noise"), [("thesis", 1, 0.0), ("scouts", 0, 0.1)])
def test_the_traffic_is_the_match(name, seed, noise):
    m = Sim3DMatch(_cfg(name, 12), "astar", "patrol", seed=seed, sim=SimConfig(gps_noise=noise))
    seen = defaultdict(list)
    m.bus.tap(lambda topic, msg: seen[topic].append(msg))
    out = m.run()
    bad = [(t, check(x)) for t, msgs in seen.items() for x in msgs if check(x)]
    assert bad == []  # every message fits its type
    assert [wire.event_of(e) for e in seen["/ctf/events"]] == list(out.events)
    assert [wire.fault_of(f) for f in seen["/ctf/faults"]] == m.faults
    results = seen["/ctf/decision/result"]
    assert [r.decision for r in results] == list(range(out.decisions)) and len(m.results) == out.decisions
    for r, res in zip(results, m.results, strict=True):
        back = wire.result_of(r)
        assert all(np.array_equal(getattr(back, f.name), getattr(res, f.name)) for f in fields(res))
    closes = [c.decision for c in seen["/ctf/decision/close"]]
    assert closes == list(range(len(closes))) and len(closes) in (out.decisions, out.decisions - 1)
    (o,) = seen["/ctf/outcome"]
    assert (o.winner, o.reason, o.decisions, o.kills, o.events) == (out.winner, out.reason, out.decisions,
                                                                   list(out.kills), len(out.events))
    for robot in m.world.names:
        sent, acks = seen[f"/{robot}/waypoint"], seen[f"/{robot}/waypoint_ack"]
        assert [a.seq for a in acks] == [w.seq for w in sent] and all(a.accepted for a in acks)
        fixes = seen[f"/{robot}/gps/fix"]
        assert all(f.header.frame_id == robot for f in fixes)
        assert len(fixes) == 1 + round(m.world.time * m.sim.gps_rate_hz)  # one per GPS tick and one at the start
    stamps = [wire.seconds(c.clock) for c in seen["/clock"]]
    assert stamps == sorted(stamps) and math.isclose(stamps[-1], m.world.time, abs_tol=0.1)
    late = []  # the map was published before the tap: a late subscriber still gets it (transient local)
    t = GAME["/ctf/map"]
    m.bus.subscribe(t.name, t.type, t.qos, late.append)
    m.bus.spin()
    (fm,) = late
    assert list(fm.robots) == m.world.names and (fm.height, fm.width) == m.emulator.state.shape
    assert _state_equal(m.planner_node.state, m.emulator.state)


@pytest.mark.parametrize(("name", "seed", "noise"), [("thesis", 1, 0.0), ("scouts", 0, 0.1)])
def test_controllers_over_topics_play_the_match_they_play_beside_the_physics(name, seed, noise):
    """Sensors, wheel commands and thrust setpoints as messages (as from a process of their own): the same
    statuses, answers, events and faults, bit for bit, as the controllers that read the world directly."""
    traffic = []
    for remote in (False, True):
        m = Sim3DMatch(_cfg(name, 8), "astar", "patrol", seed=seed, sim=SimConfig(gps_noise=noise), remote=remote)
        seen = defaultdict(list)
        m.bus.tap(lambda topic, msg, seen=seen: seen[topic].append(msg))
        out = m.run()
        traffic.append((out, seen, m))
    (a, seen_a, ma), (b, seen_b, mb) = traffic
    assert (a.winner, a.reason, a.decisions, a.sim_time, a.events) == (b.winner, b.reason, b.decisions, b.sim_time,
                                                                       b.events)
    assert ma.faults == mb.faults
    for robot in ma.world.names:
        for suffix in ("status", "waypoint_ack", "waypoint", "gps/fix"):
            assert seen_a[f"/{robot}/{suffix}"] == seen_b[f"/{robot}/{suffix}"], (robot, suffix)
        assert not seen_a[f"/{robot}/sensors"]  # beside the physics nothing goes over topics
    sim, w = mb.sim, mb.world
    for k, robot in enumerate(w.names):  # one sensor message per control period (and one command back)
        rate = sim.uav_position_rate_hz if w.is_air[k] else sim.ground_rate_hz
        assert abs(len(seen_b[f"/{robot}/sensors"]) - b.sim_time * rate) <= 1
        cmds = seen_b[f"/{robot}/{'cmd_thrust' if w.is_air[k] else 'cmd_wheels'}"]
        assert 0 < len(cmds) <= len(seen_b[f"/{robot}/sensors"])
    bad = [(t, check(x)) for t, msgs in seen_b.items() for x in msgs if check(x)]
    assert bad == []


def test_bad_sensor_and_command_messages_are_dropped_by_whoever_gets_them():
    m = Sim3DMatch(_cfg("scouts", 3), "astar", "patrol", seed=0, remote=True)
    sensors = msg_type("hrlctf_msgs/RobotSensors")
    _publish(m, robot_topic("blue_g0", "sensors"), sensors(robot="blue_g0", wheel_velocity=[1.0, 2.0, 3.0]))
    _publish(m, robot_topic("blue_a0", "sensors"), sensors(robot="blue_a0", position=[0.0, float("nan"), 0.0]))
    _publish(m, robot_topic("blue_g0", "cmd_wheels"), msg_type("hrlctf_msgs/WheelCommand")(robot="blue_g0",
                                                                                          velocity=[1.0]))
    _publish(m, robot_topic("blue_a0", "cmd_thrust"), msg_type("hrlctf_msgs/ThrustSetpoint")(robot="blue_a0",
                                                                                            yaw=float("inf")))
    m.bus.spin()
    by = {n.name: n for n in m.nodes}
    assert "wheel_velocity has 3 values; expected 2" in by["ground_controllers"].warnings[0]
    assert "sensors of blue_a0: a value is not a finite number" in by["uav_controllers"].warnings[0]
    assert by["world"].dropped == 2 and "expected 2 finite rad/s" in by["world"].warnings[0]
    assert "a thrust setpoint for blue_a0" in by["world"].warnings[1]
    out = m.run()
    assert out.decisions == 3 or out.winner in (0, 1)


def test_the_planners_mirror_equals_the_game_at_every_decision():
    m = Sim3DMatch(_cfg("thesis", 10), "random", "astar", seed=4)
    m.start()
    n = 0
    while not m.advance(until_decision=True):
        assert _state_equal(m.planner_node.state, m.emulator.state)
        m.decide()
        n += 1
    assert _state_equal(m.planner_node.state, m.emulator.state) and n >= 5
    assert m.planner_node.state is not m.emulator.state


def test_status_reports_the_estimate_not_the_truth():
    m = Sim3DMatch(_cfg("thesis", 3), "astar", "patrol", seed=2, sim=SimConfig(gps_noise=0.2))
    seen = []

    def tap(topic, msg):
        if topic.endswith("/status") and msg.robot in m.ground.names:
            i = m.ground.names.index(msg.robot)
            seen.append(((msg.x, msg.y), tuple(m.ground.estimate[i, :2]), tuple(m.world.positions()[i, :2])))

    m.bus.tap(tap)
    m.run()
    assert len(seen) > 20
    assert all(reported == estimate for reported, estimate, _ in seen)
    assert sum(reported != truth for reported, _, truth in seen) > 0.9 * len(seen)


def test_bad_wire_messages_are_dropped_and_the_match_goes_on():
    cfg = _cfg("thesis", 6)
    ref = Sim3DMatch(cfg, "astar", "patrol", seed=3).run()
    m = Sim3DMatch(cfg, "astar", "patrol", seed=3)
    fix = msg_type("sensor_msgs/NavSatFix")
    _publish(m, robot_topic("blue_g0", "gps/fix"), fix(header=wire.header(0.0, "nobody")))
    _publish(m, GAME["/ctf/decision/close"], msg_type("hrlctf_msgs/DecisionClose")(decision=7))
    _publish(m, GAME["/ctf/state"], msg_type("hrlctf_msgs/GameSnapshot")(pos=[1, 2, 3], alive=[True]))
    m.bus.spin()
    assert m.emulator_node.dropped == 2 and m.planner_node.dropped == 1
    assert "unknown robot 'nobody'" in m.emulator_node.warnings[0]
    assert "DecisionClose for decision 7; decision 0 is open" in m.emulator_node.warnings[1]
    assert "GameSnapshot has 3 positions and 1 alive flags; expected 16 and 8" in m.planner_node.warnings[0]
    out = m.run()
    assert (out.winner, out.reason, out.decisions, out.events) == (ref.winner, ref.reason, ref.decisions, ref.events)


WP = "hrlctf_msgs/Waypoint"


@pytest.mark.parametrize(("topic", "build", "node", "words"), [
    (("blue_g1", "waypoint"), lambda: msg_type(WP)(robot="blue_g1", seq=99, x=float("nan"), y=1.0),
     "ground_controllers", "is not a finite point"),
    (("blue_g1", "waypoint"), lambda: msg_type(WP)(robot="blue_g1", seq=99, x=float("inf"), y=1.0),
     "ground_controllers", "is not a finite point"),
    (("blue_g1", "waypoint"), lambda: msg_type(WP)(robot="blue_g1", seq=99, x=-40.0, y=1.0),
     "ground_controllers", "lies off the field"),
    (("blue_g1", "waypoint"), lambda: msg_type(WP)(robot="blue_g1", seq=99, x=1.5, y=1.5, row=30, col=2),
     "ground_controllers", "cell (30, 2) is off the 20x20 map"),
    (("blue_g1", "waypoint"), lambda: msg_type(WP)(robot="red_g2", seq=99, x=1.5, y=1.5),
     "ground_controllers", "a waypoint for 'red_g2' on /blue_g1/waypoint"),
    (("blue_g1", "gps/fix"), lambda: msg_type("sensor_msgs/NavSatFix")(header=wire.header(0.0, "blue_g1"),
                                                                       latitude=float("nan")),
     "emulator", "is not a finite point"),
    (("blue_g1", "status"), lambda: msg_type("hrlctf_msgs/RobotStatus")(robot="green_g0"),
     "planner", "a status of unknown robot 'green_g0'"),
])
def test_bad_wire_messages_warn_and_fault_and_no_node_crashes(topic, build, node, words):
    cfg = _cfg("thesis", 4)
    m = Sim3DMatch(cfg, "astar", "patrol", seed=0)
    faults, warnings, acks = [], [], []
    for name, got in (("/ctf/faults", faults), ("/ctf/nodes", warnings)):
        t = GAME[name]
        m.bus.subscribe(t.name, t.type, t.qos, got.append)
    t = robot_topic(topic[0], "waypoint_ack")
    m.bus.subscribe(t.name, t.type, t.qos, acks.append)
    _publish(m, robot_topic(*topic), build())
    m.bus.spin()
    target = next(n for n in m.nodes if n.name == node)
    assert target.dropped == 1 and words in target.warnings[0], target.warnings
    assert [f.kind for f in faults] == ["bad_message"] and words in faults[0].detail
    assert [w.node for w in warnings] == [node] and words in warnings[0].warning
    if node == "ground_controllers" and "waypoint for" not in words:  # the sender hears why, in the ack
        assert len(acks) == 1 and not acks[0].accepted and words in acks[0].reason
    elif node == "ground_controllers":  # a waypoint addressed to another robot is not answered
        assert acks == []
    out = m.run()
    assert out.decisions == 4 or out.winner in (0, 1)


def test_a_waypoint_that_is_not_a_point_is_refused_by_the_controller():
    m = Sim3DMatch(_cfg("thesis", 4), "astar", "patrol", seed=0)
    acks = []
    t = robot_topic("blue_g1", "waypoint_ack")
    m.bus.subscribe(t.name, t.type, t.qos, acks.append)
    _publish(m, robot_topic("blue_g1", "waypoint"),
             msg_type("hrlctf_msgs/Waypoint")(robot="blue_g1", seq=99, x=float("nan"), y=1.0))
    m.bus.spin()
    assert len(acks) == 1 and not acks[0].accepted and "not a finite point" in acks[0].reason


def test_a_planner_that_hears_the_state_before_the_map_plays_on_it():
    """DDS keeps no order across topics, so a joining planner may get the latched snapshot before the latched map:
    it keeps the newest snapshot until the map comes, then mirrors the game and mounts its policies."""
    from hrlctf.nodes.bus import InprocBus
    from hrlctf.nodes.node import Clock
    from hrlctf.sim3d.graph import PlannerNode
    from hrlctf.sim3d.match import policy_seeds

    m = Sim3DMatch(_cfg("thesis", 3), "astar", "patrol", seed=1)
    m.start()
    em = m.emulator
    bus = InprocBus()
    node = PlannerNode(bus, Clock(m.sim.physics_dt), m.planner, policy_seeds(1))
    faults = []
    bus.subscribe(GAME["/ctf/faults"].name, GAME["/ctf/faults"].type, GAME["/ctf/faults"].qos, faults.append)
    pub = {k: bus.publisher(GAME[k].name, GAME[k].type, GAME[k].qos) for k in ("/ctf/map", "/ctf/state")}
    pub["/ctf/state"].publish(wire.snapshot(em.state, 0, 0.0))
    bus.spin()
    assert node.state is None and not faults
    pub["/ctf/map"].publish(wire.field_map(em.state, em.grid, em.names, 0.0))
    bus.spin()
    assert _state_equal(node.state, em.state) and node._mounted and not faults


def test_the_world_drops_a_dead_controllers_last_command():
    """Controllers apart from the physics that stop sending (they died): after COMMAND_TIMEOUT the rovers' wheels
    stop and each UAV in the air is held level on hover thrust."""
    from hrlctf.sim3d.graph import COMMAND_TIMEOUT, PHASES

    m = Sim3DMatch(_cfg("scouts", 6), "astar", "patrol", seed=0, remote=True)
    w, node = m.world, m.world_node
    m.start()
    m.lockstep.run(lambda: m.clock.time >= 1.0, 10**6)  # rovers driving, UAVs taking off
    assert np.abs(node._wheels).max() > 0.1 and np.abs(node.inner.f_des[:, :2]).max() > 0.01
    m.ground.world.send_wheels = lambda i, om: None  # the controllers fall silent
    for c in m.nodes:
        if c.name == "uav_controllers":
            c._thrust = []
    t0 = m.clock.time
    m.lockstep.run(lambda: m.clock.time >= t0 + COMMAND_TIMEOUT - 0.1, 10**6)
    assert np.abs(node._wheels).max() > 0.1  # not yet stale
    m.lockstep.run(lambda: m.clock.time >= t0 + COMMAND_TIMEOUT + 0.1, 10**6)
    assert not node._wheels.any() and not w.data.ctrl[w.wheel_act].any()
    f = node.inner.f_des
    flying = f.any(1)
    assert flying.any() and np.allclose(f[flying, :2], 0.0)
    assert np.allclose(f[flying, 2], node.inner.mass[flying] * 9.81)
    assert PHASES["ground_sense"] < PHASES["ground"] and PHASES["uav_sense"] < PHASES["uav_position"]
