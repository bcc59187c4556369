"""A :class:`~hrlctf.sim3d.vehicle.Copter` on a MAVLink 2 link: what a ground station sees of an ArduCopter.

:class:`MavlinkVehicle` answers on a :class:`~hrlctf.nodes.mavlink_link.MavlinkLink` (signed when the link has
a key; it binds 127.0.0.1 by default): a HEARTBEAT at 1 Hz as a quadrotor (``MAV_TYPE_QUADROTOR``) with the
ArduPilot autopilot type and the copter's custom mode; telemetry at ArduPilot's usual stream rates
(``GLOBAL_POSITION_INT``, ``ATTITUDE``, ``VFR_HUD`` at 10 Hz, ``GPS_RAW_INT`` at 5 Hz, ``SYS_STATUS``,
``EXTENDED_SYS_STATE`` and ``HOME_POSITION`` at 1 Hz; ``SET_MESSAGE_INTERVAL`` changes a rate); a ``COMMAND_ACK``
for every ``COMMAND_LONG``, ``COMMAND_INT`` and ``SET_MODE``, with a ``STATUSTEXT`` saying why when refused.
The three guided go-to conventions: ``SET_POSITION_TARGET_GLOBAL_INT`` (echoed as
``POSITION_TARGET_GLOBAL_INT``), ``COMMAND_INT`` ``DO_REPOSITION`` (MAVSDK's ``goto_location``) and
``MISSION_ITEM_INT`` with ``current = 2`` (MAVProxy's ``guided``, answered with ``MISSION_ACK``). Parameters:
``WPNAV_SPEED`` (cm/s), ``RTL_ALT`` (cm) and ``SYSID_THISMAV`` (read only). Mission upload is not supported
(``MISSION_ACK`` ``MAV_MISSION_UNSUPPORTED``), so AUTO is refused.

Coordinates: local x east, y north (m) <-> latitude/longitude by the world's geodesy; altitudes relative to the
ground (``MAV_FRAME_GLOBAL_RELATIVE_ALT_INT``; ``GLOBAL_INT`` too, the ground being at 0 m AMSL here).
Everything runs on the simulation's clock: call :meth:`MavlinkVehicle.update` at the position loop's rate.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..game.config import GameConfig
from ..nodes.mavlink_link import MavlinkLink
from .controllers import QuadController
from .vehicle import ACCEPTED, DENIED, FAILED, FORCE_DISARM, MODES, UNSUPPORTED, Copter, Result

__all__ = ["MavlinkVehicle", "RATES", "run_realtime", "vehicle_on_field"]

#: default telemetry rates (Hz) by message name
RATES = {"HEARTBEAT": 1.0, "GLOBAL_POSITION_INT": 10.0, "ATTITUDE": 10.0, "VFR_HUD": 10.0, "GPS_RAW_INT": 5.0,
         "SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 1.0, "HOME_POSITION": 1.0}
_GLOBAL_FRAMES = (0, 3, 5, 6)  # MAV_FRAME_GLOBAL(_INT), GLOBAL_RELATIVE_ALT(_INT): altitude above our 0 m ground
_POSITION_IGNORED = 0b111  # type_mask bits 0-2: x, y, z ignored


class MavlinkVehicle:
    """``copter`` on ``link`` as MAVLink system ``system`` (module docstring). :attr:`commands`: every command
    answered, as (command id, MAV_RESULT), in order."""

    def __init__(self, copter: Copter, link: MavlinkLink, system: int = 1, component: int = 1):
        self.copter, self.link = copter, link
        self.system, self.component = system, component
        self.m = link._m
        self.enc = link.encoder()
        self.period = {name: 1.0 / hz for name, hz in RATES.items()}
        self._next = dict.fromkeys(RATES, 0.0)
        self.commands: list[tuple[int, int]] = []
        self.statustexts: list[str] = []
        self.ignored = 0  # messages for another system, or of no concern to a vehicle
        self._target_echo: Any = None

    # ------------------------------------------------------------------ the loop
    def update(self) -> None:
        """Take what came on the link, move the copter's mode machine on, send what telemetry is due (after a
        position loop)."""
        self.poll()
        self.copter.update()
        self._telemetry()

    def poll(self) -> None:
        """Take and answer what came on the link (between position loops too, for quicker answers)."""
        for msg, _ in self.link.receive():
            self._handle(msg)

    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        return ts in (0, self.system)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if not self._for_us(msg):
            self.ignored += 1
            return
        if kind == "COMMAND_LONG":
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
            self._ack(msg.command, self._command(msg.command, p, None))
        elif kind == "COMMAND_INT":
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z]
            self._ack(msg.command, self._command(msg.command, p, msg.frame))
        elif kind == "SET_MODE":
            self._ack(self.m.MAVLINK_MSG_ID_SET_MODE, self._set_mode(msg.custom_mode))
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            if msg.type_mask & _POSITION_IGNORED:
                self._say(f"Position target type_mask {msg.type_mask:#x}: only position targets are flown")
                return
            r = self._goto(msg.lat_int, msg.lon_int, msg.alt, msg.coordinate_frame)
            if r.code == ACCEPTED:
                self._target_echo = (msg.coordinate_frame, msg.type_mask, msg.lat_int, msg.lon_int, msg.alt)
                self._send_position_target()
            else:
                self._say(r.why)
        elif kind == "MISSION_ITEM_INT":
            self._mission_item(msg)
        elif kind in ("MISSION_COUNT", "MISSION_ITEM"):
            self.link.send(self.enc.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                       self.m.MAV_MISSION_UNSUPPORTED))
        elif kind == "PARAM_REQUEST_LIST":
            for k, name in enumerate(self._params()):
                self._param_value(name, k)
        elif kind == "PARAM_REQUEST_READ":
            names = list(self._params())
            name = msg.param_id if msg.param_index < 0 else (names[msg.param_index]
                                                            if msg.param_index < len(names) else "")
            if name in self._params():
                self._param_value(name, names.index(name))
        elif kind == "PARAM_SET":
            self._param_set(msg.param_id, msg.param_value)
        else:
            self.ignored += 1  # HEARTBEAT of a ground station, RC, and what a vehicle need not answer

    # ------------------------------------------------------------------ commands
    def _command(self, cmd: int, p: list[float], frame: int | None) -> Result:
        m, c = self.m, self.copter
        if cmd == m.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return Result(DENIED, f"Arm: param1 = {p[0]} is not allowed; expected 1 (arm) or 0 (disarm)")
            return c.arm(p[0] == 1.0, force=p[1] == FORCE_DISARM)
        if cmd == m.MAV_CMD_NAV_TAKEOFF:
            return c.takeoff(float(p[6]))
        if cmd == m.MAV_CMD_NAV_LAND:
            return c.land()
        if cmd == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return c.rtl()
        if cmd == m.MAV_CMD_DO_SET_MODE:
            if not math.isfinite(p[0]) or not int(p[0]) & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return Result(DENIED, "Mode: param1 must have MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1)")
            return self._set_mode(p[1])
        if cmd == m.MAV_CMD_DO_REPOSITION:
            if frame is None:
                return Result(UNSUPPORTED, "DO_REPOSITION: send it as COMMAND_INT (latitude and longitude in degE7)")
            return self._goto(p[4], p[5], p[6], frame)
        if cmd == m.MAV_CMD_DO_CHANGE_SPEED:
            return Result(ACCEPTED) if p[1] == -1 else c.set_speed(float(p[1]))
        if cmd == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._interval(p[0], p[1])
        if cmd == m.MAV_CMD_REQUEST_MESSAGE:
            return self._request(p[0])
        if cmd == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request(m.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        return Result(UNSUPPORTED, f"Command {cmd} not supported")

    def _set_mode(self, mode: float) -> Result:
        if not math.isfinite(mode) or mode != int(mode):
            return Result(DENIED, f"Mode {mode} is not a mode number")
        if int(mode) == MODES["AUTO"]:
            return Result(FAILED, "Mode AUTO: no mission loaded (mission upload is not supported)")
        return self.copter.set_mode(int(mode))

    def _goto(self, lat_e7: float, lon_e7: float, alt: float, frame: int) -> Result:
        if frame not in _GLOBAL_FRAMES:
            return Result(DENIED, f"Goto: frame {frame} is not supported; expected one of {_GLOBAL_FRAMES} "
                          "(global, altitude relative to the ground)", "frame")
        lat, lon = lat_e7 / 1e7, lon_e7 / 1e7
        if not (math.isfinite(lat) and -90.0 <= lat <= 90.0 and math.isfinite(lon) and -180.0 <= lon <= 180.0):
            return Result(DENIED, f"Goto: latitude {lat} / longitude {lon} is not a point on Earth", "latitude")
        if not math.isfinite(alt):
            return Result(DENIED, f"Goto: altitude {alt} is not a number", "altitude")
        x, y = self.copter.w.geodesy.to_xy(lat, lon)
        return self.copter.goto(float(x), float(y), float(alt))

    def _mission_item(self, msg: Any) -> None:
        m = self.m
        if msg.current != 2:  # a mission upload's item
            code = m.MAV_MISSION_UNSUPPORTED
        elif msg.command != m.MAV_CMD_NAV_WAYPOINT:
            code = m.MAV_MISSION_UNSUPPORTED
        else:
            r = self._goto(msg.x, msg.y, msg.z, msg.frame)
            if r.code != ACCEPTED:
                self._say(r.why)
            fault = {"latitude": m.MAV_MISSION_INVALID_PARAM5_X, "altitude": m.MAV_MISSION_INVALID_PARAM7,
                     "frame": m.MAV_MISSION_UNSUPPORTED_FRAME}
            code = m.MAV_MISSION_ACCEPTED if r.code == ACCEPTED else fault.get(r.field, m.MAV_MISSION_DENIED)
        self.link.send(self.enc.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), code,
                                                   msg.mission_type))

    def _interval(self, msg_id: float, interval_us: float) -> Result:
        names = {getattr(self.m, f"MAVLINK_MSG_ID_{n}"): n for n in RATES}
        if not math.isfinite(msg_id) or int(msg_id) not in names or not math.isfinite(interval_us):
            return Result(DENIED, f"Interval: message {msg_id} is not one this vehicle streams ({', '.join(RATES)})")
        name = names[int(msg_id)]
        if interval_us == 0:
            self.period[name] = 1.0 / RATES[name]
        elif interval_us < 0:
            self.period[name] = math.inf
        elif interval_us < 10_000:
            return Result(DENIED, f"Interval: {interval_us:g} µs is faster than 100 Hz")
        else:
            self.period[name] = interval_us / 1e6
        return Result(ACCEPTED)

    def _request(self, msg_id: float) -> Result:
        m = self.m
        if msg_id == m.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.link.send(self.enc.autopilot_version_encode(
                m.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | m.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT,
                0x04060000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.system))
            return Result(ACCEPTED)
        names = {getattr(m, f"MAVLINK_MSG_ID_{n}"): n for n in RATES}
        if math.isfinite(msg_id) and int(msg_id) in names:
            self._emit(names[int(msg_id)])
            return Result(ACCEPTED)
        return Result(DENIED, f"Request: message {msg_id} is not one this vehicle sends")

    def _ack(self, cmd: int, r: Result) -> None:
        self.commands.append((int(cmd), r.code))
        self.link.send(self.enc.command_ack_encode(int(cmd), r.code))
        if r.why:
            self._say(r.why)

    def _say(self, text: str) -> None:
        self.statustexts.append(text)
        sev = self.m.MAV_SEVERITY_WARNING
        self.link.send(self.enc.statustext_encode(sev, text.encode()[:50]))

    # ------------------------------------------------------------------ parameters
    def _params(self) -> dict[str, float]:
        c = self.copter
        return {"SYSID_THISMAV": float(self.system), "WPNAV_SPEED": float(c.c.max_speed[c.i] * 100),
                "RTL_ALT": float(c.rtl_alt * 100)}

    def _param_value(self, name: str, index: int) -> None:
        self.link.send(self.enc.param_value_encode(name.encode(), self._params()[name],
                                                   self.m.MAV_PARAM_TYPE_REAL32, len(self._params()), index))

    def _param_set(self, name: str, value: float) -> None:
        c = self.copter
        if not math.isfinite(value):
            taken = False
        elif name == "WPNAV_SPEED":
            taken = c.set_speed(value / 100).code == ACCEPTED
        elif name == "RTL_ALT" and 50 <= value <= 6000:
            c.rtl_alt, taken = value / 100, True
        else:
            taken = False
        if not taken:
            self._say(f"Param {name} = {value} refused (WPNAV_SPEED 10..2000 cm/s, RTL_ALT 50..6000 cm)")
        if name in self._params():  # the value it has now, as ArduPilot answers a PARAM_SET
            self._param_value(name, list(self._params()).index(name))

    # ------------------------------------------------------------------ telemetry
    def _telemetry(self) -> None:
        t = self.copter.w.time
        for name, nxt in self._next.items():
            if t + 1e-9 >= nxt and math.isfinite(self.period[name]):
                self._emit(name)
                self._next[name] = max(nxt + self.period[name], t)

    def _latlon(self, x: float, y: float) -> tuple[int, int]:
        lat, lon = self.copter.w.geodesy.to_latlon(x, y)
        return int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7))

    def _emit(self, name: str) -> None:
        m, e, c = self.m, self.enc, self.copter
        t = c.w.time
        ms = int(t * 1000)
        p, v = c.position(), c.velocity()
        lat, lon = self._latlon(p[0], p[1])
        north, east, down = v[1], v[0], -v[2]
        q = c.w.quaternions()[c.c.units[c.i]]
        roll, pitch, yaw_enu = _euler(q)
        hdg = (90.0 - math.degrees(yaw_enu)) % 360.0
        speed = math.hypot(north, east)
        if name == "HEARTBEAT":
            base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if c.armed else 0)
            base |= m.MAV_MODE_FLAG_GUIDED_ENABLED | m.MAV_MODE_FLAG_STABILIZE_ENABLED
            state = m.MAV_STATE_ACTIVE if c.armed else m.MAV_STATE_STANDBY
            msg = e.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_ARDUPILOTMEGA, base, c.mode, state)
        elif name == "GLOBAL_POSITION_INT":
            msg = e.global_position_int_encode(ms, lat, lon, int(p[2] * 1000), int(p[2] * 1000), int(north * 100),
                                               int(east * 100), int(down * 100), int(hdg * 100))
        elif name == "ATTITUDE":
            om = c.w.gyros()[c.c.units[c.i]]
            msg = e.attitude_encode(ms, roll, -pitch, math.pi / 2 - yaw_enu, float(om[0]), float(-om[1]),
                                    float(-om[2]))
        elif name == "VFR_HUD":
            msg = e.vfr_hud_encode(speed, speed, int(hdg), 50 if c.armed else 0, float(p[2]), float(-down))
        elif name == "GPS_RAW_INT":
            msg = e.gps_raw_int_encode(int(t * 1e6), 3 if c.fix else 1, lat, lon, int(p[2] * 1000), 100, 100,
                                       int(speed * 100), int(hdg * 100), 12)
        elif name == "SYS_STATUS":
            sensors = m.MAV_SYS_STATUS_SENSOR_GPS | m.MAV_SYS_STATUS_SENSOR_3D_GYRO | m.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            msg = e.sys_status_encode(sensors, sensors, sensors, 100, 12600, -1, -1, 0, 0, 0, 0, 0, 0)
        elif name == "EXTENDED_SYS_STATE":
            msg = e.extended_sys_state_encode(m.MAV_VTOL_STATE_UNDEFINED, c.landed_state)
        elif name == "HOME_POSITION":
            hl = self._latlon(c.home[0], c.home[1])
            msg = e.home_position_encode(hl[0], hl[1], 0, float(c.home[0]), float(c.home[1]), 0.0, [1, 0, 0, 0],
                                         0.0, 0.0, 0.0)
        else:  # pragma: no cover - RATES names only
            raise KeyError(name)
        self.link.send(msg)

    def _send_position_target(self) -> None:
        frame, mask, lat, lon, alt = self._target_echo
        self.link.send(self.enc.position_target_global_int_encode(
            int(self.copter.w.time * 1000), frame, mask, lat, lon, alt, 0, 0, 0, 0, 0, 0, 0, 0))


def vehicle_on_field(game: GameConfig, seed: int, link: MavlinkLink, system: int = 1) -> MavlinkVehicle:
    """Blue's first UAV of ``game``'s map ``seed`` (a world of its own, the other robots standing) as a vehicle on
    ``link``; a ``ValueError`` when blue has no UAV."""
    from ..game.engine import Engine
    from .config import SimConfig
    from .world import World

    if game.blue.n_air == 0:
        raise ValueError("this game has no blue UAV; pick one with blue.n_air >= 1 (e.g. the scouts preset)")
    state = Engine(game, parallel=False).new_state(1, seeds=seed)
    world = World(game, SimConfig(), state.obstacles[0], state.territory[0], state.flags[0], state.pos[0], seed=seed)
    quad = QuadController(world)
    name = next(n for n in quad.names if n.startswith("blue_"))
    return MavlinkVehicle(Copter(quad, name), link, system=system)


def run_realtime(vehicle: MavlinkVehicle, rtf: float = 1.0, seconds: float | None = None,
                 stop: Callable[[], bool] | None = None) -> None:
    """Fly ``vehicle``'s world at ``rtf`` x wall-clock time (its UAV's loops at their rates; the vehicle updated at
    the position loop's and its link read at the attitude loop's, paced to the wall clock there) for ``seconds``
    simulated seconds, or until ``stop()`` (checked at each attitude loop)."""
    quad = vehicle.copter.c
    world, sim = quad.world, quad.sim
    pp, pa = sim.period_steps(sim.uav_position_rate_hz), sim.period_steps(sim.uav_rate_hz)
    t0, start, n = time.monotonic(), world.time, 0
    while seconds is None or world.time - start < seconds:
        if n % pa == 0:
            if stop is not None and stop():
                return
            if (left := t0 + (world.time - start) / rtf - time.monotonic()) > 0:
                time.sleep(left)
            if n % pp == 0:
                quad.update_position()
                vehicle.update()
            else:
                vehicle.poll()
            quad.update_attitude()
        elif n % pp == 0:  # (rates that do not nest)
            quad.update_position()
            vehicle.update()
        world.step(1)
        n += 1


def _euler(q: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad, ENU body x forward) of a (w, x, y, z) quaternion."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw
