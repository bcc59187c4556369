"""An ArduCopter-like MAVLink 2 vehicle on a simulated quadrotor, flown by a pymavlink ground station over signed
UDP on loopback: arming, take-off, the three go-to conventions, landing with auto-disarm, telemetry rates,
signing (unsigned, wrong key, replayed), and bad input."""

from __future__ import annotations

import math
import os
import random
import time

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ["MAVLINK20"] = "1"  # before pymavlink's mavutil is imported: it picks the wire protocol then
pytest.importorskip("mujoco", reason="the sim3d extra is not installed (pip install -e '.[sim3d]')")
pytest.importorskip("pymavlink", reason="the mavlink extra is not installed (pip install -e '.[mavlink]')")

from hrlctf.game.config import GameConfig, MapConfig, TeamConfig  # noqa: E402
from hrlctf.game.maps import parse_map  # noqa: E402
from hrlctf.nodes.mavlink_link import (  # noqa: E402
    MavlinkError,
    MavlinkLink,
    key_from_passphrase,
    load_key,
    make_key_file,
    signing_timestamp,
)
from hrlctf.sim3d.config import SimConfig  # noqa: E402
from hrlctf.sim3d.controllers import QuadController  # noqa: E402
from hrlctf.sim3d.mavlink_vehicle import MavlinkVehicle  # noqa: E402
from hrlctf.sim3d.vehicle import ACCEPTED, DENIED, FAILED, MODES, UNSUPPORTED, Copter  # noqa: E402
from hrlctf.sim3d.world import build_world  # noqa: E402

from .test_sim3d import MAP_9  # noqa: E402  (the 9 x 9 test field)

KEY = key_from_passphrase("capture the flag")


class Rig:
    """A world with one UAV a side; blue's is a MAVLink vehicle, and ``gcs`` a ground station aimed at it."""

    def __init__(self, gcs_key: bytes | None = KEY, vehicle_key: bytes | None = KEY):
        bank = parse_map(MAP_9, "mavlink-test")
        cfg = GameConfig(map=MapConfig(height=9, width=9, bank_size=1), blue=TeamConfig(n_ground=0, n_air=1),
                         red=TeamConfig(n_ground=0, n_air=1))
        self.w = build_world(cfg, SimConfig(cell_size=2.0), bank.obstacles[0], bank.territory[0], bank.flags[0],
                             np.array([(4, 0), (4, 8)]))
        self.q = QuadController(self.w)
        self.copter = Copter(self.q, "blue_a0")
        self.vlink = MavlinkLink(key=vehicle_key)
        self.v = MavlinkVehicle(self.copter, self.vlink)
        self.gcs = MavlinkLink(key=gcs_key, system=255, component=190, link_id=1, peer=self.vlink.address)
        self.got: list = []
        self._n = 0

    def close(self) -> None:
        self.vlink.close()
        self.gcs.close()

    def run(self, seconds: float, until=None) -> bool:
        w, sim = self.w, self.w.sim
        pp, pa = sim.period_steps(sim.uav_position_rate_hz), sim.period_steps(sim.uav_rate_hz)
        end = w.time + seconds
        while w.time < end:
            if self._n % pp == 0:
                self.q.update_position()
                self.v.update()
                self.got += [m for m, _ in self.gcs.receive()]
                if until is not None and until():
                    return True
            if self._n % pa == 0:
                self.q.update_attitude()
            w.step(1)
            self._n += 1
        return until is None

    def send(self, msg) -> None:
        self.gcs.send(msg)

    def command(self, cmd: int, *params: float, long: bool = True, frame: int = 6) -> int:
        """Send a command; the MAV_RESULT of its COMMAND_ACK (within 1 s)."""
        e = self.gcs.encoder()
        p = [*params, *[0.0] * (7 - len(params))]
        if long:
            self.send(e.command_long_encode(1, 1, cmd, 0, *p))
        else:
            self.send(e.command_int_encode(1, 1, frame, cmd, 0, 0, *p[:4], int(p[4]), int(p[5]), p[6]))
        start = len(self.got)
        acks: list = []

        def acked() -> bool:
            acks[:] = [m for m in self.got[start:] if m.get_type() == "COMMAND_ACK" and m.command == cmd]
            return bool(acks)

        assert self.run(1.0, acked), f"no COMMAND_ACK for command {cmd}"
        return acks[0].result

    def latlon(self, x: float, y: float) -> tuple[int, int]:
        lat, lon = self.w.geodesy.to_latlon(x, y)
        return int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7))

    def where(self) -> np.ndarray:
        return self.w.positions()[self.q.units[0]]


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_a_ground_station_arms_takes_off_flies_three_ways_lands_and_disarms(rig):
    from pymavlink.dialects.v20 import ardupilotmega as m

    e = rig.gcs.encoder()
    assert rig.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == FAILED  # no GPS fix before the first position loop
    assert "PreArm: no GPS fix yet" in rig.v.statustexts
    rig.run(1.5)
    beats = [x for x in rig.got if x.get_type() == "HEARTBEAT"]
    assert beats and beats[-1].type == m.MAV_TYPE_QUADROTOR and beats[-1].autopilot == m.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert beats[-1].custom_mode == MODES["STABILIZE"] and not beats[-1].base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED
    assert rig.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert rig.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == FAILED  # not in GUIDED
    rig.send(e.set_mode_encode(1, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODES["GUIDED"]))
    rig.run(0.2)
    assert rig.copter.mode == MODES["GUIDED"] and (m.MAVLINK_MSG_ID_SET_MODE, ACCEPTED) in rig.v.commands
    assert rig.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == ACCEPTED
    assert rig.run(10.0, lambda: abs(rig.where()[2] - 5.0) < 0.15 and bool(rig.q.reached[0])), "no take-off to 5 m"
    # one second of telemetry: position at 10 Hz (at least 5), the GPS at 5 Hz, the heartbeat at 1 Hz
    rig.got.clear()
    rig.run(1.0)
    count = {k: sum(x.get_type() == k for x in rig.got) for k in ("GLOBAL_POSITION_INT", "GPS_RAW_INT", "HEARTBEAT")}
    assert count["GLOBAL_POSITION_INT"] >= 9 and 4 <= count["GPS_RAW_INT"] <= 6 and count["HEARTBEAT"] >= 1, count
    pos = [x for x in rig.got if x.get_type() == "GLOBAL_POSITION_INT"][-1]
    assert abs(pos.relative_alt - 5000) < 200 and (pos.lat, pos.lon) == pytest.approx(rig.latlon(*rig.where()[:2]),
                                                                                      abs=20)
    # the three go-to conventions, each to a point up to 10 m away
    x0, y0 = rig.where()[:2]
    goals = [(x0 + 8.0, y0 + 2.0, 4.0), (x0 + 8.0, y0 - 4.0, 6.0), (x0 + 2.0, y0 - 4.0, 3.0)]
    for way, (x, y, z) in zip(("position_target", "reposition", "mission_item"), goals, strict=True):
        lat, lon = rig.latlon(x, y)
        rig.got.clear()
        if way == "position_target":
            rig.send(e.set_position_target_global_int_encode(0, 1, 1, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                             0b110111111000, lat, lon, z, 0, 0, 0, 0, 0, 0, 0, 0))
            assert rig.run(0.5, lambda: any(x.get_type() == "POSITION_TARGET_GLOBAL_INT" for x in rig.got))
            echo = next(x for x in rig.got if x.get_type() == "POSITION_TARGET_GLOBAL_INT")
            assert (echo.lat_int, echo.lon_int, echo.alt) == (lat, lon, pytest.approx(z))
        elif way == "reposition":
            assert rig.command(m.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat, lon, z, long=False) == ACCEPTED
        else:
            rig.send(e.mission_item_int_encode(1, 1, 0, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m.MAV_CMD_NAV_WAYPOINT,
                                               2, 1, 0, 0, 0, 0, lat, lon, z))
            assert rig.run(0.5, lambda: any(x.get_type() == "MISSION_ACK" for x in rig.got))
            assert next(x for x in rig.got if x.get_type() == "MISSION_ACK").type == m.MAV_MISSION_ACCEPTED
        arrived = rig.run(15.0, lambda x=x, y=y, z=z: float(np.linalg.norm(rig.where() - (x, y, z))) < 0.3)
        assert arrived, (way, rig.where(), (x, y, z))
    # land: down, on the ground, disarmed (ArduCopter's LAND ends disarmed)
    assert rig.command(m.MAV_CMD_NAV_LAND) == ACCEPTED
    assert rig.run(15.0, lambda: not rig.copter.armed), rig.where()
    assert rig.where()[2] < 0.15
    rig.got.clear()
    rig.run(1.2)
    assert not [x for x in rig.got if x.get_type() == "HEARTBEAT"][-1].base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED
    assert [x for x in rig.got if x.get_type() == "EXTENDED_SYS_STATE"][-1].landed_state == m.MAV_LANDED_STATE_ON_GROUND


def test_disarm_in_the_air_needs_force_and_rtl_lands_at_home(rig):
    from pymavlink.dialects.v20 import ardupilotmega as m

    rig.run(0.5)
    home = rig.where().copy()
    assert rig.command(m.MAV_CMD_DO_SET_MODE, 1, MODES["GUIDED"]) == ACCEPTED
    assert rig.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert rig.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.5) == ACCEPTED
    assert rig.run(8.0, lambda: bool(rig.q.reached[0]))
    lat, lon = rig.latlon(home[0] + 6.0, home[1] + 3.0)
    assert rig.command(m.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, lat, lon, 2.5, long=False) == ACCEPTED
    assert rig.run(10.0, lambda: bool(rig.q.reached[0]))
    assert rig.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0) == FAILED  # in the air
    assert rig.command(m.MAV_CMD_DO_CHANGE_SPEED, 0, 2.0, -1) == ACCEPTED and rig.q.max_speed[0] == 2.0
    assert rig.command(m.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED
    assert rig.run(25.0, lambda: not rig.copter.armed), rig.where()
    assert float(np.linalg.norm(rig.where()[:2] - home[:2])) < 0.5 and rig.where()[2] < 0.15


@pytest.mark.parametrize("gcs", ["unsigned", "wrong key", "replayed", "right key"])
def test_a_signed_vehicle_executes_only_rightly_signed_fresh_commands(gcs):
    from pymavlink.dialects.v20 import ardupilotmega as m

    r = Rig(gcs_key={"unsigned": None, "wrong key": key_from_passphrase("not it")}.get(gcs, KEY))
    try:
        r.run(0.2)
        e = r.gcs.encoder()
        frames = []
        for k in range(100):  # 100 DO_CHANGE_SPEED commands, each answered when executed
            msg = e.command_long_encode(1, 1, m.MAV_CMD_DO_CHANGE_SPEED, 0, 0, 1.0 + k / 100, -1, 0, 0, 0, 0)
            frames.append(r.gcs.send(msg))
            r.run(0.02)
        if gcs == "replayed":  # each frame recorded off the air and sent again, by someone without the key
            assert len(r.v.commands) == 100
            for f in frames:
                r.gcs.sock.sendto(f, r.vlink.address)
                r.run(0.02)
            assert len(r.v.commands) == 100 and r.vlink.counts["replayed"] == 100, r.vlink.counts
            # a frame recorded two minutes ago, on a stream the vehicle has not heard: too old to start one
            old = MavlinkLink(key=KEY, system=254, component=1, link_id=9, peer=r.vlink.address)
            old._out.signing.timestamp = signing_timestamp(time.time() - 120)
            r.gcs.sock.sendto(msg.pack(old._out), r.vlink.address)
            old.close()
            r.run(0.05)
            assert len(r.v.commands) == 100 and r.vlink.counts["replayed"] == 101, r.vlink.counts
            return
        executed = sum(c == m.MAV_CMD_DO_CHANGE_SPEED for c, _ in r.v.commands)
        want = {"unsigned": ("unsigned", 0), "wrong key": ("bad_signature", 0), "right key": ("accepted", 100)}[gcs]
        assert executed == want[1], r.vlink.counts
        assert r.vlink.counts[want[0]] == 100, r.vlink.counts
        acks = [x for x in r.got if x.get_type() == "COMMAND_ACK"]
        assert len(acks) == want[1]
    finally:
        r.close()


def test_bad_frames_and_bad_values_are_refused_and_the_vehicle_goes_on(rig):
    from pymavlink.dialects.v20 import ardupilotmega as m

    rig.run(0.5)
    e = rig.gcs.encoder()
    rng = random.Random(7)
    good = e.command_long_encode(1, 1, m.MAV_CMD_DO_CHANGE_SPEED, 0, 0, 2.0, -1, 0, 0, 0, 0).pack(rig.gcs._out)
    junk = [bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))) for _ in range(200)]
    bad_crc = bytearray(good)
    bad_crc[-15] ^= 0xFF  # the checksum (before the 13 signature bytes)
    unknown = bytearray(e.heartbeat_encode(0, 0, 0, 0, 0).pack(rig.gcs._out))
    for f in [*junk, bytes(bad_crc), good[:20], good[:-1], bytes(unknown[:7]) + b"\xff\xff" + bytes(unknown[9:])]:
        rig.gcs.sock.sendto(f, rig.vlink.address)
    rig.run(0.2)
    assert rig.vlink.counts["bad_frame"] > 0 and rig.v.commands == []  # nothing executed, nothing broken
    assert rig.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, -5.0) == DENIED  # a negative take-off height
    assert rig.command(m.MAV_CMD_DO_SET_MODE, 1, MODES["GUIDED"]) == ACCEPTED
    assert rig.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert rig.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan) == DENIED
    assert rig.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == ACCEPTED
    assert rig.run(8.0, lambda: bool(rig.q.reached[0]))
    target = rig.q.target[0].copy()
    lat, lon = rig.latlon(*rig.where()[:2])
    assert rig.command(m.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, 91 * 10**7, lon, 3.0, long=False) == DENIED
    assert rig.command(m.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, lat, lon, math.nan, long=False) == DENIED
    far = rig.latlon(rig.where()[0] + 500.0, rig.where()[1])
    assert rig.command(m.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, *far, 3.0, long=False) == DENIED  # off the field
    assert rig.command(m.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, lat, lon, 3.0) == UNSUPPORTED  # as COMMAND_LONG
    assert rig.command(31_337) == UNSUPPORTED
    assert rig.command(m.MAV_CMD_DO_SET_MODE, 1, 77) == UNSUPPORTED
    assert rig.command(m.MAV_CMD_DO_SET_MODE, 1, MODES["AUTO"]) == FAILED  # no mission
    rig.got.clear()
    rig.send(e.mission_item_int_encode(1, 1, 0, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m.MAV_CMD_NAV_WAYPOINT, 2, 1,
                                       0, 0, 0, 0, 91 * 10**7, lon, 3.0))
    assert rig.run(0.5, lambda: any(x.get_type() == "MISSION_ACK" for x in rig.got))
    assert next(x for x in rig.got if x.get_type() == "MISSION_ACK").type == m.MAV_MISSION_INVALID_PARAM5_X
    assert np.array_equal(rig.q.target[0], target)  # none of it reached the controller
    assert rig.copter.armed and rig.where()[2] > 1.5  # and it still flies where it was
    assert rig.command(m.MAV_CMD_DO_CHANGE_SPEED, 0, 2.0, -1) == ACCEPTED


def test_key_files_must_be_private_and_keys_are_never_shown(tmp_path):
    f = tmp_path / "blue_a0.key"
    f.write_text("capture the flag\n")
    f.chmod(0o644)
    with pytest.raises(MavlinkError, match=r"mode 0644; it must be readable by its owner only: chmod 600"):
        load_key(f)
    f.chmod(0o600)
    assert load_key(f) == KEY == bytes.fromhex(
        __import__("hashlib").sha256(b"capture the flag").hexdigest())  # SHA-256 of the passphrase, as MAVProxy
    (tmp_path / "empty.key").write_text("\n")
    (tmp_path / "empty.key").chmod(0o600)
    with pytest.raises(MavlinkError, match="is empty"):
        load_key(tmp_path / "empty.key")
    with pytest.raises(MavlinkError, match="cannot be read"):
        load_key(tmp_path / "missing.key")
    made = tmp_path / "new.key"
    make_key_file(made)
    assert (made.stat().st_mode & 0o777) == 0o600 and len(load_key(made)) == 32
    before = made.read_text()
    with pytest.raises(MavlinkError, match="exists already; it is not overwritten"):
        make_key_file(made)
    assert made.read_text() == before
    link = MavlinkLink(key=KEY)
    try:
        assert KEY.hex() not in repr(link) and "signed" in repr(link) and link.address[0] == "127.0.0.1"
    finally:
        link.close()
    with pytest.raises(MavlinkError, match="system = 0 is not allowed"):
        MavlinkLink(system=0)
    with pytest.raises(MavlinkError, match="a signing key has 32 bytes"):
        MavlinkLink(key=b"short")


def test_pymavlinks_own_ground_station_connection_flies_it_signed():
    """mavutil's UDP connection, as MAVProxy uses it, with its own signing (setup_signing) and its own signature
    check of what the vehicle sends: heartbeat, mode by name, arm, take off, land."""
    from pymavlink import mavutil

    r = Rig()
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{r.vlink.address[1]}", source_system=255,
                                     source_component=190)
    try:
        gcs.setup_signing(KEY, sign_outgoing=True)
        seen: list = []

        def pump(seconds: float, until=None) -> bool:
            def step() -> bool:
                while (msg := gcs.recv_match(blocking=False)) is not None:
                    if msg.get_type() != "BAD_DATA":
                        seen.append(msg)
                return until is not None and until()
            return r.run(seconds, step) if until is not None else (r.run(seconds, step) or True)

        def ack(cmd: int) -> int:
            start = len(seen)
            assert pump(1.0, lambda: any(m.get_type() == "COMMAND_ACK" and m.command == cmd for m in seen[start:]))
            return next(m.result for m in seen[start:] if m.get_type() == "COMMAND_ACK" and m.command == cmd)

        gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert pump(2.0, lambda: any(m.get_type() == "HEARTBEAT" for m in seen))
        assert all(m._signed for m in seen)  # pymavlink checked each frame's signature with the key
        gcs.target_system, gcs.target_component = 1, 1
        assert gcs.mode_mapping()["GUIDED"] == MODES["GUIDED"]  # it knows the vehicle for an ArduCopter
        gcs.set_mode("GUIDED")
        assert ack(mavutil.mavlink.MAV_CMD_DO_SET_MODE) == ACCEPTED
        assert pump(2.0, lambda: any(m.get_type() == "GPS_RAW_INT" and m.fix_type >= 3 for m in seen))  # a 3D fix
        gcs.arducopter_arm()
        assert ack(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == ACCEPTED, r.v.statustexts
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 3.0)
        assert ack(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF) == ACCEPTED
        assert pump(8.0, lambda: any(m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt > 2850 for m in seen))
        gcs.set_mode("LAND")
        assert ack(mavutil.mavlink.MAV_CMD_DO_SET_MODE) == ACCEPTED
        assert pump(15.0, lambda: not r.copter.armed)
        assert r.vlink.counts["accepted"] >= 5 and r.vlink.counts["bad_signature"] == 0
    finally:
        gcs.close()
        r.close()


def test_the_vehicle_command_flies_in_real_time_for_a_ground_station(tmp_path):
    """``hrlctf vehicle``: a signed vehicle on a UDP port; pymavlink's ground-station connection arms it."""
    import socket
    import subprocess
    import sys

    from pymavlink import mavutil

    key = tmp_path / "blue.key"
    key.write_text("capture the flag\n")
    key.chmod(0o600)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a free port
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "hrlctf.cli", "vehicle", "--key", str(key), "--port", str(port),
                             "--seconds", "30", "--rtf", "2"], stderr=subprocess.PIPE, text=True)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        gcs.setup_signing(KEY, sign_outgoing=True)
        got: list = []
        deadline = time.monotonic() + 60
        armed = False
        while time.monotonic() < deadline and not armed:
            gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            msg = gcs.recv_match(type=["HEARTBEAT", "GPS_RAW_INT", "COMMAND_ACK"], blocking=True, timeout=0.5)
            if msg is None:
                continue
            got.append(msg)
            if msg.get_type() == "GPS_RAW_INT" and msg.fix_type >= 3:
                gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            armed = msg.get_type() == "HEARTBEAT" and bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        assert armed, [m.get_type() for m in got][-20:]
        assert any(m.get_type() == "COMMAND_ACK" and m.result == ACCEPTED for m in got)
    finally:
        gcs.close()
        proc.terminate()
        err = proc.communicate(timeout=30)[1]
    assert f"MAVLink vehicle blue_a0 (system 1, ArduCopter-like) on udp 127.0.0.1:{port}, signed" in err, err


def test_parameters_message_rates_and_requests(rig):
    from pymavlink.dialects.v20 import ardupilotmega as m

    e = rig.gcs.encoder()
    rig.run(0.5)
    rig.got.clear()
    rig.send(e.param_request_list_encode(1, 1))
    assert rig.run(0.5, lambda: sum(x.get_type() == "PARAM_VALUE" for x in rig.got) == 3)
    values = {x.param_id: x.param_value for x in rig.got if x.get_type() == "PARAM_VALUE"}
    assert values == {"SYSID_THISMAV": 1.0, "WPNAV_SPEED": 300.0, "RTL_ALT": 300.0}
    rig.got.clear()
    rig.send(e.param_set_encode(1, 1, b"WPNAV_SPEED", 250.0, m.MAV_PARAM_TYPE_REAL32))
    rig.send(e.param_set_encode(1, 1, b"RTL_ALT", 1.0, m.MAV_PARAM_TYPE_REAL32))  # 1 cm: refused, value kept
    assert rig.run(0.5, lambda: sum(x.get_type() == "PARAM_VALUE" for x in rig.got) == 2)
    echo = {x.param_id: x.param_value for x in rig.got if x.get_type() == "PARAM_VALUE"}
    assert echo == {"WPNAV_SPEED": 250.0, "RTL_ALT": 300.0} and rig.q.max_speed[0] == 2.5
    assert any("Param RTL_ALT = 1.0 refused" in t for t in rig.v.statustexts)
    # GLOBAL_POSITION_INT at 2 Hz, ATTITUDE stopped, then one AUTOPILOT_VERSION on request
    gpi, att = m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, m.MAVLINK_MSG_ID_ATTITUDE
    assert rig.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 500_000) == ACCEPTED
    assert rig.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1) == ACCEPTED
    assert rig.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 1_000) == DENIED  # faster than 100 Hz
    rig.run(0.5)
    rig.got.clear()
    rig.run(2.0)
    kinds = [x.get_type() for x in rig.got]
    assert 3 <= kinds.count("GLOBAL_POSITION_INT") <= 5 and "ATTITUDE" not in kinds, kinds
    assert rig.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == ACCEPTED
    version = [x for x in rig.got if x.get_type() == "AUTOPILOT_VERSION"]
    assert len(version) == 1 and version[0].capabilities & m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert rig.command(m.MAV_CMD_REQUEST_MESSAGE, 99_999) == DENIED
