"""The DDS bus over loopback: delivery and retention between participants, and an outside program written with plain
``cyclonedds`` and only the ROS 2 type names reading our topics and publishing onto them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time

import pytest

pytest.importorskip("cyclonedds", reason="the nodes extra is not installed")

from hrlctf.nodes.bus import LATCHED, RELIABLE, BusError  # noqa: E402
from hrlctf.nodes.dds import DdsBus, cyclone_config  # noqa: E402
from hrlctf.nodes.interfaces import msg_type  # noqa: E402
from hrlctf.nodes.topics import robot_topic  # noqa: E402

Fault = msg_type("hrlctf_msgs/Fault")


@pytest.fixture
def domain(worker_id: str) -> int:
    """A DDS domain of this test worker's own (xdist workers must not hear each other)."""
    return 100 + (0 if worker_id == "master" else int(worker_id.removeprefix("gw")))


def test_reliable_messages_arrive_in_order_and_latched_ones_reach_late_joiners(domain):
    a, b = DdsBus(domain), DdsBus(domain)
    latched = a.publisher("/ctf/map_test", "hrlctf_msgs/Fault", LATCHED)
    latched.publish(Fault(detail="before anyone listened"))
    got, late = [], []
    b.subscribe("/ctf/faults_test", "hrlctf_msgs/Fault", RELIABLE, got.append)
    b.subscribe("/ctf/map_test", "hrlctf_msgs/Fault", LATCHED, late.append)
    pub = a.publisher("/ctf/faults_test", "hrlctf_msgs/Fault", RELIABLE)
    assert b.spin_until(lambda: len(late) == 1, 10)
    assert late[0].detail == "before anyone listened"
    time.sleep(0.3)  # reader and writer have matched (the latched sample came through the same discovery)
    for i in range(50):
        pub.publish(Fault(detail=str(i), robot="é中"))
    assert b.spin_until(lambda: len(got) == 50, 10)
    assert [g.detail for g in got] == [str(i) for i in range(50)] and got[0].robot == "é中"
    a.close()
    b.close()


def test_a_lockstep_wave_delivers_what_was_sent_before_it_and_holds_the_rest(domain):
    a, b = DdsBus(domain, reliable_only=True), DdsBus(domain, reliable_only=True)
    got = []
    b.subscribe("/ctf/wave_test", "hrlctf_msgs/Fault", RELIABLE, lambda m: got.append(m.detail))
    b.subscribe("/ctf/wave_other", "hrlctf_msgs/Fault", RELIABLE, lambda m: got.append("other " + m.detail))
    pub = a.publisher("/ctf/wave_test", "hrlctf_msgs/Fault", RELIABLE)
    other = a.publisher("/ctf/wave_other", "hrlctf_msgs/Fault", RELIABLE)
    a.wait_matched({"/ctf/wave_test": 1, "/ctf/wave_other": 1}, 10)
    dt = 2_000_000  # a 2 ms tick
    a.begin_wave(5 * dt + 1)
    b.begin_wave(5 * dt + 1)
    other.publish(Fault(detail="1"))  # wave 1 of tick 5
    pub.publish(Fault(detail="1"))
    assert a.wait_for_acks(10)
    b.spin(0.2)
    assert got == []  # the same wave: held
    a.begin_wave(5 * dt + 2)
    pub.publish(Fault(detail="2"))  # a runs ahead into wave 2; b is still in wave 1
    a.begin_wave(9 * dt + 1)
    pub.publish(Fault(detail="3"))  # and into tick 9
    assert a.wait_for_acks(10)
    b.spin(0.2)
    assert got == []
    b.begin_wave(5 * dt + 2)  # subscription by subscription, not in the order the samples came
    assert got == ["1", "other 1"]
    b.begin_wave(9 * dt + 1)
    assert got == ["1", "other 1", "2"]
    a.end_waves()  # an unstamped sample (an outside program's) is delivered as it comes
    pub.publish(Fault(detail="outside"))
    assert b.spin_until(lambda: got[-1] == "outside", 10) and got[-1] == "outside"
    b.end_waves()
    assert got == ["1", "other 1", "2", "outside", "3"]
    with pytest.raises(BusError, match="is not after the last one"):
        a.begin_wave(3)
        a.begin_wave(2)
    a.close()
    b.close()


def test_configuration_errors_name_the_setting():
    with pytest.raises(BusError, match=r"transport.domain = 300 is not allowed; expected an integer in 0..232"):
        DdsBus(300)
    with pytest.raises(BusError, match="transport.interface = 'eth0; rm' is not allowed"):
        cyclone_config("eth0; rm")
    with pytest.raises(BusError, match="transport.peers entry '<x>' is not allowed"):
        cyclone_config("lo", ["<x>"])
    xml = cyclone_config()
    assert '<NetworkInterface name="lo"/>' in xml and "<AllowMulticast>false</AllowMulticast>" in xml
    assert '<Peer address="127.0.0.1"/>' in xml


def test_a_second_configuration_of_an_open_domain_is_refused(domain):
    bus = DdsBus(domain)
    with pytest.raises(BusError, match=f"DDS domain {domain} is already open in this process with another"):
        DdsBus(domain, peers=("127.0.0.2",))
    bus.close()


OUTSIDE = textwrap.dedent('''
    """An outside ROS 2-style program: plain cyclonedds, the ROS 2 type names, nothing from hrlctf."""
    import json, sys, time
    from dataclasses import dataclass
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.topic import Topic
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.core import Policy
    from cyclonedds.qos import Qos
    from cyclonedds.util import duration
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl.types import int32, uint32, int64, int16, float64

    @dataclass
    class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
        sec: int32
        nanosec: uint32

    @dataclass
    class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
        stamp: Time
        frame_id: str

    @dataclass
    class RobotStatus(IdlStruct, typename="hrlctf_msgs::msg::dds_::RobotStatus_"):
        header: Header
        robot: str
        x: float64
        y: float64
        z: float64
        yaw: float64
        epoch: uint32
        seq: int64
        reached: bool
        stalled: bool
        enabled: bool
        odometry: float64

    @dataclass
    class Waypoint(IdlStruct, typename="hrlctf_msgs::msg::dds_::Waypoint_"):
        header: Header
        robot: str
        epoch: uint32
        seq: uint32
        x: float64
        y: float64
        z: float64
        row: int16
        col: int16

    dp = DomainParticipant(int(sys.argv[1]))
    qos = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(100))
    reader = DataReader(dp, Topic(dp, "rt/blue_g0/status", RobotStatus), qos=qos)
    writer = DataWriter(dp, Topic(dp, "rt/blue_g0/waypoint", Waypoint), qos=qos)
    end = time.monotonic() + 20
    while time.monotonic() < end:
        for s in reader.take(N=10):
            if s.robot == "blue_g0":
                print(json.dumps({"robot": s.robot, "x": s.x, "seq": s.seq, "sec": s.header.stamp.sec,
                                  "reached": s.reached}), flush=True)
                for _ in range(20):
                    writer.write(Waypoint(Header(Time(3, 5), "field"), "blue_g0", 1, 42, 1.5, 2.5, 0.0, 7, 8))
                    time.sleep(0.05)
                sys.exit(0)
        time.sleep(0.02)
    sys.exit(3)
''')


def test_an_outside_program_reads_our_status_and_drives_our_waypoint_topic(domain, tmp_path):
    script = tmp_path / "outside.py"
    script.write_text(OUTSIDE)
    bus = DdsBus(domain)
    env = {**os.environ, "CYCLONEDDS_URI": bus.config}
    proc = subprocess.Popen([sys.executable, str(script), str(domain)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        st = robot_topic("blue_g0", "status")
        pub = bus.publisher(st.name, st.type, st.qos)
        wps = []
        wt = robot_topic("blue_g0", "waypoint")
        bus.subscribe(wt.name, wt.type, wt.qos, wps.append)
        Status = msg_type(st.type)
        header = msg_type("std_msgs/Header")(stamp=msg_type("builtin_interfaces/Time")(sec=12, nanosec=0))
        end = time.monotonic() + 30
        while not wps and time.monotonic() < end and proc.poll() is None:
            pub.publish(Status(header=header, robot="blue_g0", x=3.25, seq=7, reached=True))
            bus.spin(0.1)
        bus.spin_until(lambda: bool(wps), 5)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        bus.close()
    assert proc.returncode == 0, err[-2000:]
    seen = json.loads(out.splitlines()[0])
    assert seen == {"robot": "blue_g0", "x": 3.25, "seq": 7, "sec": 12, "reached": True}
    wp = wps[0]
    assert (wp.robot, wp.epoch, wp.seq, wp.x, wp.y, wp.row, wp.col) == ("blue_g0", 1, 42, 1.5, 2.5, 7, 8)
    assert (wp.header.stamp.sec, wp.header.stamp.nanosec, wp.header.frame_id) == (3, 5, "field")
