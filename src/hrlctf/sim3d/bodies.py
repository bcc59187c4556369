"""The robots as a controller apart from the physics sees them: its sensors and actuators over topics.

With the controllers in the world's process they read the :class:`~hrlctf.sim3d.world.World` and set its
actuators directly. Apart from it (another process, another machine, a robot), a controller drives
:class:`RemoteBodies` instead: the same interface, filled from the ``/<robot>/sensors`` messages
(``hrlctf_msgs/RobotSensors``: GPS position, velocity, IMU, wheel encoders) the world publishes at each control
period, and turning wheel commands into ``/<robot>/cmd_wheels`` messages. A UAV's attitude loop stays with the
physics (it runs at ``sim.uav_rate_hz``, like a flight controller's); its position loop sends the loop a thrust
vector and heading on ``/<robot>/cmd_thrust``. The world's side is :func:`sensor_msgs` and the serving part of
:class:`~hrlctf.sim3d.graph.WorldNode`.

The map, the robots' spawn poses and their constants (wheel size, UAV mass and inertia) come from a copy of the
world that is never stepped, so both sides agree on them to the last bit. Sensor values travel as float64, so a
controller apart from the physics computes exactly what it computes beside it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..nodes.interfaces import msg_type
from .world import World, _yaw

__all__ = ["RemoteBodies", "sensor_msgs"]

_Sensors = msg_type("hrlctf_msgs/msg/RobotSensors")


def sensor_msgs(world: World, units: np.ndarray, gps: np.ndarray, header: Any) -> list[Any]:
    """One ``RobotSensors`` message per robot of ``units`` (world indices), with the GPS positions ``gps`` (U, 3)
    drawn once for every robot (as a controller beside the world draws them)."""
    vel, quat, gyro = world.velocities(), world.quaternions(), world.gyros()
    wheels = world.wheel_speeds()
    slot = {int(k): i for i, k in enumerate(world.ground)}
    out = []
    for k in units:
        k = int(k)
        wv = wheels[slot[k]].tolist() if k in slot else []
        out.append(_Sensors(header=header, robot=world.names[k], position=gps[k].tolist(), velocity=vel[k].tolist(),
                            orientation=quat[k].tolist(), angular_velocity=gyro[k].tolist(), wheel_velocity=wv))
    return out


class RemoteBodies:
    """What the controllers read and drive (see the module docstring), for a controller apart from the physics.

    ``spawn`` is a world built like the real one and never stepped; ``time`` gives the node clock's seconds;
    :attr:`send_wheels` ``(slot, (2,) rad/s)`` publishes one ground robot's wheel command (``slot``: its index
    among the ground robots; set by the controller's node). :meth:`on_sensors` takes each sensor message."""

    def __init__(self, spawn: World, time: Callable[[], float]):
        self.sim = spawn.sim
        self.names = list(spawn.names)
        self.is_air = spawn.is_air.copy()
        self.ground, self.air = spawn.ground.copy(), spawn.air.copy()
        self.grid = spawn.grid
        self.obstacles = spawn.obstacles
        self.wheel_radius, self.wheel_track = spawn.wheel_radius, spawn.wheel_track
        self.rotor_arm, self.rotor_km, self.rotor_max = spawn.rotor_arm, spawn.rotor_km, spawn.rotor_max
        self.uav_mass, self.uav_inertia = spawn.uav_mass.copy(), spawn.uav_inertia.copy()
        self._time = time
        self.send_wheels: Callable[[int, np.ndarray], None] | None = None
        self._index = {n: k for k, n in enumerate(self.names)}
        self._slot = {int(k): i for i, k in enumerate(self.ground)}
        self._pos = spawn.positions()
        self._vel = spawn.velocities()
        self._quat = spawn.quaternions()
        self._gyro = spawn.gyros()
        self._wheels = spawn.wheel_speeds()
        self.enabled = np.ones(len(self.names), np.bool_)
        #: sensor messages taken
        self.heard = 0

    def to_cell(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        return self.grid.to_cell(x, y)

    def on_map(self, row: Any, col: Any) -> np.ndarray:
        return self.grid.on_map(row, col)

    def on_sensors(self, msg: Any) -> None:
        """Take one ``RobotSensors`` message (``ValueError`` naming the field that is wrong)."""
        k = self._index.get(msg.robot)
        if k is None:
            raise ValueError(f"sensors of unknown robot {msg.robot!r}; known: {', '.join(self.names)}")
        want = 2 if k in self._slot else 0
        if len(msg.wheel_velocity) != want:
            raise ValueError(f"sensors of {msg.robot}: wheel_velocity has {len(msg.wheel_velocity)} values; "
                             f"expected {want}")
        rows = (msg.position, msg.velocity, msg.orientation, msg.angular_velocity)
        if not all(np.isfinite(v).all() for v in rows):
            raise ValueError(f"sensors of {msg.robot}: a value is not a finite number")
        self._pos[k], self._vel[k], self._quat[k], self._gyro[k] = rows
        if want:
            self._wheels[self._slot[k]] = msg.wheel_velocity
        self.heard += 1

    @property
    def time(self) -> float:
        return self._time()

    def positions(self) -> np.ndarray:
        return self._pos.copy()

    def gps_xy(self) -> np.ndarray:
        return self._pos.copy()

    def velocities(self) -> np.ndarray:
        return self._vel.copy()

    def quaternions(self) -> np.ndarray:
        return self._quat.copy()

    def yaws(self) -> np.ndarray:
        return _yaw(self._quat)

    def gyros(self) -> np.ndarray:
        return self._gyro.copy()

    def wheel_speeds(self) -> np.ndarray:
        return self._wheels.copy()

    def set_wheels(self, omega: np.ndarray, slots: np.ndarray | None = None) -> None:
        """Send each enabled ground robot (of ``slots``, indices into :attr:`ground`) its wheel speeds (rad/s)."""
        om = np.asarray(omega, np.float64).reshape(-1, 2)
        rows = range(len(self.ground)) if slots is None else [int(x) for x in slots]
        for j, i in enumerate(rows):
            if self.enabled[self.ground[i]]:
                self.send_wheels(i, om[j])

    def set_rotors(self, thrust: np.ndarray) -> None:
        raise RuntimeError("a UAV's attitude loop runs with the physics; its position loop sends cmd_thrust")

    def disable(self, k: int) -> None:
        """The world disables the robot itself (it hears the Disable too); here it is only no longer driven."""
        self.enabled[k] = False
