"""An ArduCopter-like MAVLink 2 vehicle on one simulated quadrotor (thesis §3.4.3, Fig 3.14: ArduCopter SITL and
MAVLink in the loop).

:class:`Copter` is the flight logic: the modes (ArduCopter's custom mode numbers: STABILIZE 0 as the manual mode,
AUTO 3, GUIDED 4, LOITER 5, RTL 6, LAND 9), arming (refused unless landed with a GPS fix), take-off in GUIDED,
guided go-to, landing with auto-disarm, return to launch (over the spawn point at ``rtl_alt``, then land), a
horizontal speed. It flies its UAV through the :class:`~hrlctf.sim3d.controllers.QuadController` (a disarmed
UAV gets no thrust), on the simulation's clock.

:class:`~hrlctf.sim3d.mavlink_vehicle.MavlinkVehicle` speaks MAVLink for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .controllers import QuadController
from .messages import Waypoint

__all__ = ["MODES", "Copter", "Result"]

#: ArduCopter's custom mode numbers of the modes a :class:`Copter` flies
MODES = {"STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}
_NAMES = {v: k for k, v in MODES.items()}
#: MAV_RESULT values
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
FORCE_DISARM = 21196  #: param2 of COMPONENT_ARM_DISARM that disarms in the air (ArduPilot's magic number)


@dataclass
class Result:
    """What a command did: a MAV_RESULT and, when refused, why (sent as STATUSTEXT) and which value was at fault
    (``"frame"``, ``"latitude"``, ``"altitude"``; '' for none in particular)."""

    code: int
    why: str = ""
    field: str = ""


class Copter:
    """The flight logic of UAV ``name`` of ``controller`` (module docstring). Starts disarmed on the ground in
    STABILIZE; :meth:`update` (at the position loop's rate) moves its mode machine on."""

    LANDED_Z = 0.15  #: m: at most this high, and slower than 0.2 m/s for 0.5 s, it has landed
    DISARM_DELAY = 1.0  #: s on the ground before a landing disarms

    def __init__(self, controller: QuadController, name: str, rtl_alt: float = 3.0, takeoff_timeout: float = 20.0):
        if name not in controller.names:
            raise ValueError(f"no UAV named {name!r}; known: {', '.join(controller.names) or 'none'}")
        self.c, self.name = controller, name
        self.i = controller.names.index(name)
        self.w = controller.world
        self.mode = MODES["STABILIZE"]
        self.rtl_alt = rtl_alt
        self.fix = False  # a GPS fix: after the first position loop
        self.home = self.position().copy()  # the spawn point: where RTL lands
        self.landed = True
        self._low_since: float | None = 0.0
        self._landing = False
        self._rtl_leg = ""  # "climb", "home", then land
        self.goal: np.ndarray | None = None  # where GUIDED flies (x, y, z)
        self._seq = 0
        self.c.armed[self.i] = False
        self.c.target[self.i] = np.nan
        self.last_ok = controller.world.time

    # ------------------------------------------------------------------ state
    @property
    def armed(self) -> bool:
        return bool(self.c.armed[self.i])

    def position(self) -> np.ndarray:
        """(x, y, z) m of the UAV (its position estimate once the position loop runs)."""
        return (self.c.estimate[self.i] if self.fix else self.w.positions()[self.c.units[self.i]]).astype(float)

    def velocity(self) -> np.ndarray:
        return self.w.velocities()[self.c.units[self.i]].astype(float)

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE: 1 on the ground, 2 in the air, 3 taking off, 4 landing."""
        if self.landed and not self.armed:
            return 1
        if self._landing:
            return 4
        if self.landed:
            return 3 if self.goal is not None else 1
        return 2

    # ------------------------------------------------------------------ commands
    def arm(self, on: bool, force: bool = False) -> Result:
        if on:
            if self.armed:
                return Result(ACCEPTED)
            if not self.fix:
                return Result(FAILED, "PreArm: no GPS fix yet")
            if not self.landed:
                return Result(FAILED, "Arm: not landed")
            if not self.c.enabled[self.i]:
                return Result(FAILED, "Arm: the vehicle is disabled")
            self.c.armed[self.i] = True
            self.goal = None
            return Result(ACCEPTED)
        if self.armed and not self.landed and not force:
            return Result(FAILED, "Disarm: in the air (force with param2 = 21196)")
        self._disarm()
        return Result(ACCEPTED)

    def _disarm(self) -> None:
        self.c.armed[self.i] = False
        self.c.target[self.i] = np.nan
        self.goal, self._landing, self._rtl_leg = None, False, ""

    def set_mode(self, mode: int) -> Result:
        if mode not in _NAMES:
            return Result(UNSUPPORTED, f"Mode {mode} not supported; known: "
                          + ", ".join(f"{n} {m}" for n, m in MODES.items()))
        self.mode = mode
        self._landing, self._rtl_leg = mode == MODES["LAND"] and self.armed, ""
        if mode == MODES["LAND"] and self.armed:
            self._descend()
        elif mode == MODES["RTL"] and self.armed:
            self._rtl_leg = "climb"
            p = self.position()
            self._fly(p[0], p[1], max(p[2], self.rtl_alt))
        elif mode in (MODES["LOITER"], MODES["STABILIZE"]) and self.armed and not self.landed:
            p = self.position()  # hold here (the manual mode's sticks are centred)
            self._fly(p[0], p[1], p[2])
        return Result(ACCEPTED)

    def takeoff(self, alt: float) -> Result:
        if not math.isfinite(alt) or not 0.3 <= alt <= 60.0:
            return Result(DENIED, f"Takeoff: altitude {alt} m is not allowed; expected 0.3..60 m")
        if self.mode != MODES["GUIDED"]:
            return Result(FAILED, f"Takeoff: needs GUIDED, not {_NAMES[self.mode]}")
        if not self.armed:
            return Result(FAILED, "Takeoff: not armed")
        if not self.landed:
            return Result(FAILED, "Takeoff: already flying")
        p = self.position()
        return self._fly(p[0], p[1], alt)

    def goto(self, x: float, y: float, z: float) -> Result:
        """Fly to local (x, y) m at height z m (GUIDED, armed, in the air)."""
        if self.mode != MODES["GUIDED"]:
            return Result(FAILED, f"Goto: needs GUIDED, not {_NAMES[self.mode]}")
        if not self.armed or self.landed:
            return Result(FAILED, "Goto: not flying (arm and take off first)")
        return self._fly(x, y, z)

    def land(self) -> Result:
        return self.set_mode(MODES["LAND"])

    def rtl(self) -> Result:
        return self.set_mode(MODES["RTL"])

    def set_speed(self, speed: float) -> Result:
        if not math.isfinite(speed) or not 0.1 <= speed <= 20.0:
            return Result(DENIED, f"Speed {speed} m/s is not allowed; expected 0.1..20 m/s")
        self.c.max_speed[self.i] = speed
        return Result(ACCEPTED)

    def _fly(self, x: float, y: float, z: float) -> Result:
        self._seq += 1
        cell = self.w.to_cell(x, y) if all(map(math.isfinite, (x, y))) else (0, 0)
        ack = self.c.command(Waypoint(self.name, self._seq, float(x), float(y), float(z),
                                      (int(np.asarray(cell[0])), int(np.asarray(cell[1]))), self.w.time))
        if not ack.accepted:
            return Result(DENIED, f"Goto: {ack.reason}")
        self.goal = np.array([x, y, z], float)
        return Result(ACCEPTED)

    def _descend(self) -> None:
        p = self.position()
        self.c.target[self.i] = (p[0], p[1], -0.3)  # below the ground: a steady descent, slowing near it
        self.c.holding[self.i] = False
        self.goal = None

    # ------------------------------------------------------------------ the mode machine
    def update(self) -> None:
        """One step of the flight logic (after a position loop)."""
        t = self.w.time
        self.fix = self.fix or self.c._last_t > 0.0
        p, v = self.position(), self.velocity()
        low = p[2] < self.LANDED_Z and float(np.linalg.norm(v)) < 0.2
        if not low:
            self._low_since = None
            if p[2] > 0.5:
                self.landed = False
        elif self._low_since is None:
            self._low_since = t
        settled = low and self._low_since is not None and t - self._low_since >= 0.5
        if settled and self.armed and (self._landing or not self.landed) and self.goal is None:
            self.landed = True
        if self.landed and self.armed and self._landing and settled and t - self._low_since >= self.DISARM_DELAY:
            self._disarm()  # a landing ends disarmed (ArduCopter's LAND)
        if self._rtl_leg == "climb" and self.c.reached[self.i]:
            self._rtl_leg = "home"
            self._fly(self.home[0], self.home[1], max(p[2], self.rtl_alt))
        elif self._rtl_leg == "home" and self.c.reached[self.i]:
            self._rtl_leg = ""
            self._landing = True
            self._descend()
        if not self.c.enabled[self.i] and self.armed:  # killed in the game: motors cut
            self._disarm()
