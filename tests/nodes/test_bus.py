"""The in-process bus and the nodes: delivery order, retention, type and topic errors, timers by phase, bad
messages dropped and reported."""

from __future__ import annotations

import pytest

from hrlctf.nodes.bus import LATCHED, RELIABLE, BusError, InprocBus, QoS
from hrlctf.nodes.interfaces import msg_type
from hrlctf.nodes.node import BadMessage, Clock, Lockstep, Node
from hrlctf.nodes.topics import GAME, Topic, graph_topics, robot_topic

Fault = msg_type("hrlctf_msgs/msg/Fault")
Disable = msg_type("hrlctf_msgs/msg/Disable")


def test_delivery_is_by_generation_then_subscription_then_publication_order():
    bus = InprocBus()
    a = bus.publisher("/a", "hrlctf_msgs/Fault", RELIABLE)
    b = bus.publisher("/b", "hrlctf_msgs/Fault", RELIABLE)
    seen = []

    def on_a(m):
        seen.append(("a", m.detail))
        b.publish(Fault(detail="answer to " + m.detail))

    bus.subscribe("/b", "hrlctf_msgs/Fault", RELIABLE, lambda m: seen.append(("b", m.detail)))
    bus.subscribe("/a", "hrlctf_msgs/Fault", RELIABLE, on_a)
    bus.subscribe("/b", "hrlctf_msgs/Fault", RELIABLE, lambda m: seen.append(("b2", m.detail)))
    a.publish(Fault(detail="1"))
    b.publish(Fault(detail="x"))
    a.publish(Fault(detail="2"))
    assert seen == [] and bus.pending() == 3  # nothing is delivered before spin
    assert bus.spin() == 8  # deliveries: x twice, 1 and 2 once, each answer twice
    # generation 1 (what was queued), subscription by subscription; then generation 2 (the answers)
    assert seen == [("b", "x"), ("a", "1"), ("a", "2"), ("b2", "x"),
                    ("b", "answer to 1"), ("b", "answer to 2"), ("b2", "answer to 1"), ("b2", "answer to 2")]


def test_transient_local_topics_replay_their_last_messages_to_late_subscribers():
    bus = InprocBus()
    pub = bus.publisher("/ctf/x", "hrlctf_msgs/Disable", QoS(transient_local=True, depth=2))
    for r in ("a", "b", "c"):
        pub.publish(Disable(robot=r))
    bus.spin()
    late, volatile = [], []
    bus.subscribe("/ctf/x", "hrlctf_msgs/Disable", QoS(transient_local=True, depth=2), lambda m: late.append(m.robot))
    bus.subscribe("/ctf/x", "hrlctf_msgs/Disable", RELIABLE, lambda m: volatile.append(m.robot))
    bus.spin()
    assert late == ["b", "c"] and volatile == []
    pub.publish(Disable(robot="d"))
    bus.spin()
    assert late == ["b", "c", "d"] and volatile == ["d"]


def test_topic_and_type_errors_name_what_is_wrong():
    bus = InprocBus()
    bus.publisher("/ctf/faults", "hrlctf_msgs/Fault", RELIABLE)
    with pytest.raises(BusError, match="/ctf/faults carries hrlctf_msgs/msg/Fault; it cannot also carry"):
        bus.subscribe("/ctf/faults", "hrlctf_msgs/Disable", RELIABLE, print)
    with pytest.raises(BusError, match="expected an absolute ROS 2 name"):
        bus.publisher("ctf/faults", "hrlctf_msgs/Fault", RELIABLE)
    pub = bus.publisher("/ctf/faults", "hrlctf_msgs/Fault", RELIABLE)
    with pytest.raises(BusError, match="/ctf/faults carries hrlctf_msgs/msg/Fault; got a Disable"):
        pub.publish(Disable())
    with pytest.raises(BusError, match="qos.depth = 0 is not allowed"):
        QoS(depth=0)
    checked = InprocBus(check_messages=True)
    pub = checked.publisher("/w", "hrlctf_msgs/Waypoint", RELIABLE)
    with pytest.raises(BusError, match="/w: Waypoint.seq = -3 is out of range"):
        pub.publish(msg_type("hrlctf_msgs/Waypoint")(seq=-3))


def test_nodes_answering_each_other_forever_fail_instead_of_hanging():
    bus = InprocBus(max_deliveries=1000)
    pub = bus.publisher("/ping", "hrlctf_msgs/Fault", RELIABLE)
    bus.subscribe("/ping", "hrlctf_msgs/Fault", RELIABLE, lambda m: pub.publish(m))
    pub.publish(Fault())
    with pytest.raises(RuntimeError, match="answering each other in a loop"):
        bus.spin()


def test_timers_run_by_phase_and_each_phase_is_delivered_before_the_next():
    bus, clock = InprocBus(), Clock(0.005)
    log = []
    n1, n2 = Node("one", bus, clock), Node("two", bus, clock)
    pub = n1.publisher(Topic("/x", "hrlctf_msgs/msg/Fault", RELIABLE))
    n2.subscribe(Topic("/x", "hrlctf_msgs/msg/Fault", RELIABLE), lambda m: log.append(("got", clock.ticks)))
    n1.timer(4, 0, lambda: (log.append(("send", clock.ticks)), pub.publish(Fault())))
    n2.timer(2, 1, lambda: log.append(("two", clock.ticks)))
    steps = []
    Lockstep(bus, clock, [n2, n1], steps.append).run(lambda: clock.ticks >= 8, 100)
    assert steps == [2, 2, 2, 2] and clock.ticks == 8 and clock.time == 0.04
    assert log == [("two", 2), ("send", 4), ("got", 4), ("two", 4), ("two", 6), ("send", 8), ("got", 8)]
    with pytest.raises(RuntimeError, match="without stopping"):
        Lockstep(bus, clock, [n1], lambda k: None).run(lambda: False, 20)
    with pytest.raises(ValueError, match="period 0 is not allowed"):
        n1.timer(0, 0, print)


def test_every_timer_of_a_phase_runs_before_its_messages_are_delivered():
    bus, clock = InprocBus(), Clock(0.005)
    log = []
    n1, n2 = Node("one", bus, clock), Node("two", bus, clock)
    pub = n1.publisher(Topic("/x", "hrlctf_msgs/msg/Fault", RELIABLE))
    n2.subscribe(Topic("/x", "hrlctf_msgs/msg/Fault", RELIABLE), lambda m: log.append("got"))
    n1.timer(1, 0, lambda: (log.append("send"), pub.publish(Fault())))
    n2.timer(1, 0, lambda: log.append("other"))
    n2.timer(1, 1, lambda: log.append("next phase"))
    Lockstep(bus, clock, [n1, n2], lambda k: None).run(lambda: len(log) >= 4, 10)
    assert log == ["send", "other", "got", "next phase"]


def test_a_bad_message_is_dropped_with_a_warning_and_a_fault():
    bus, clock = InprocBus(), Clock(0.01)
    node = Node("picky", bus, clock)
    faults, warnings, ok = [], [], []

    def handler(m):
        if m.robot != "blue_g0":
            raise BadMessage(f"unknown robot {m.robot!r}")
        ok.append(m)

    node.subscribe(robot_topic("blue_g0", "disable"), handler)
    bus.subscribe("/ctf/faults", "hrlctf_msgs/Fault", RELIABLE, faults.append)
    bus.subscribe("/ctf/nodes", "hrlctf_msgs/NodeStatus", RELIABLE, lambda m: warnings.append(m.warning))
    pub = bus.publisher("/blue_g0/disable", "hrlctf_msgs/Disable", LATCHED)
    pub.publish(Disable(robot="red_g9"))
    pub.publish(Disable(robot="blue_g0"))
    bus.spin()
    assert len(ok) == 1 and node.received == 2 and node.dropped == 1
    assert [f.kind for f in faults] == ["bad_message"] and "unknown robot 'red_g9'" in faults[0].detail
    assert warnings == ["picky dropped a message on /blue_g0/disable: unknown robot 'red_g9'"]


def test_other_errors_in_a_handler_are_not_swallowed():
    bus, clock = InprocBus(), Clock(0.01)
    node = Node("buggy", bus, clock)
    node.subscribe(GAME["/ctf/faults"], lambda m: 1 / 0)
    bus.publisher("/ctf/faults", "hrlctf_msgs/Fault", GAME["/ctf/faults"].qos).publish(Fault())
    with pytest.raises(ZeroDivisionError):
        bus.spin()


def test_clock_stamps_are_exact_nanoseconds():
    clock = Clock(0.005)
    clock.ticks = 240_001
    st = clock.stamp()
    assert (st.sec, st.nanosec) == (1200, 5_000_000) and clock.time == 1200.005
    with pytest.raises(ValueError, match="clock step"):
        Clock(0.0)


def test_graph_topics_follow_the_naming_scheme():
    names = {t.name: t for t in graph_topics(["blue_g0", "blue_a0"], [False, True])}
    assert {"/clock", "/ctf/map", "/ctf/state", "/ctf/events", "/ctf/decision/close", "/ctf/decision/result",
            "/ctf/outcome", "/blue_g0/gps/fix", "/blue_g0/cmd_wheels", "/blue_a0/cmd_thrust",
            "/blue_a0/waypoint_ack"} <= set(names)
    assert "/blue_g0/cmd_thrust" not in names and "/blue_a0/cmd_wheels" not in names
    assert names["/blue_g0/gps/fix"].type == "sensor_msgs/msg/NavSatFix" and not names["/blue_g0/gps/fix"].qos.reliable
    assert names["/ctf/map"].qos.transient_local and names["/blue_a0/disable"].qos.transient_local
    with pytest.raises(KeyError, match="known: gps/fix"):
        robot_topic("blue_g0", "lidar")
