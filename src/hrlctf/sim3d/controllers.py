"""Robot controllers: a waypoint follower for the rovers and a cascaded position/attitude controller for the UAVs.

Each controller drives all robots of its kind in one :class:`~hrlctf.sim3d.world.World` (vectorised over
the robots) and talks only in messages: it takes :class:`~hrlctf.sim3d.messages.Waypoint` (answered with
an :class:`~hrlctf.sim3d.messages.Ack`) and :class:`~hrlctf.sim3d.messages.Disable`, and reports a
:class:`~hrlctf.sim3d.messages.RobotStatus` per robot. It reads only the robots' sensors: GPS position
(with the configured noise) and velocity, the IMU (orientation, gyro) and the wheel encoders. With a noisy GPS
the position is estimated by a complementary filter: dead reckoning (encoders and IMU heading for the rovers,
the velocity for the UAVs) corrected towards each fix with weight ``sim.gps_filter``.

* :class:`GroundController` (``sim.ground_rate_hz``): heading and distance P-control of a differential
  drive; it turns on the spot when the heading error is large and backs up onto a waypoint just behind it.
* :class:`QuadController`: a position loop (``sim.uav_position_rate_hz``) giving a desired acceleration
  from position and velocity errors (speed and tilt limited), and a geometric attitude loop on SO(3)
  (``sim.uav_rate_hz``) giving body torques; thrust and torques are mixed into the four rotor thrusts.

A waypoint is *reached* within ``sim.waypoint_tolerance`` cells (UAVs also within 0.15 m of the height and
slower than 0.5 m/s); a robot is *stalled* when it has made no progress towards an unreached waypoint for
``sim.stall_time`` seconds. A robot told to :meth:`~_Base.hold` (it lost the base) keeps its waypoint but stays
where it is (a rover stops, a UAV hovers) until the next waypoint or :meth:`~_Base.resume`; holding, it makes no
progress, so it is reported stalled after ``sim.stall_time``. A holding rover brakes (its wheels stop); a holding
UAV flies back to where it was told to hold and hovers there.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .messages import Ack, Disable, RobotStatus, Waypoint
from .world import World

__all__ = ["GroundController", "QuadController", "GRAVITY"]

GRAVITY = 9.81


def _subset(of: np.ndarray, units: np.ndarray, kind: str) -> np.ndarray:
    units = np.asarray(units, np.int64).reshape(-1)
    if not np.isin(units, of).all():
        raise ValueError(f"units {units.tolist()} are not all {kind}s; the world's {kind}s are {of.tolist()}")
    return units


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


class _Base:
    """Waypoint bookkeeping shared by both controllers (``units``: world unit indices it drives)."""

    kind = "robot"

    def __init__(self, world: World, units: np.ndarray):
        self.world = world
        self.sim = world.sim
        self.units = np.asarray(units, np.int64)
        self.names = [world.names[k] for k in self.units]
        self._index = {n: i for i, n in enumerate(self.names)}
        n = self.units.size
        self.target = np.full((n, 3), np.nan)
        self.seq = np.full(n, -1, np.int64)
        self.reached = np.zeros(n, np.bool_)
        self.stalled = np.zeros(n, np.bool_)
        self.enabled = np.ones(n, np.bool_)
        self.odometry = np.zeros(n)
        self._best = np.full(n, np.inf)
        self._progress_t = np.zeros(n)
        self.holding = np.zeros(n, np.bool_)
        self._hold_at = np.full((n, 3), np.nan)
        self._last_t = 0.0
        self._est: np.ndarray | None = None
        #: (n, 3) where the controller believes its robots are (its last position estimate; the spawn point
        #: before its first control period)
        self.estimate = world.positions()[self.units].reshape(n, 3)
        #: (n,) the IMU's heading at the last control period (at the start before it)
        self.yaw = world.yaws()[self.units].reshape(n)
        self.rejected = 0

    def __len__(self) -> int:
        return int(self.units.size)

    def _reject(self, wp: Waypoint, reason: str) -> Ack:
        self.rejected += 1
        return Ack(wp.robot, wp.seq, False, reason, wp.x, wp.y, wp.z)

    def _validate(self, wp: Waypoint) -> str:
        """Why ``wp`` cannot be followed ('' if it can)."""
        w = self.world
        if not all(math.isfinite(v) for v in (wp.x, wp.y, wp.z)):
            return f"waypoint ({wp.x}, {wp.y}, {wp.z}) is not a finite point"
        x0, x1, y0, y1 = w.grid.bounds()  # far off (a bit error in the exponent) is off before any cell sum
        if not (x0 - 1 <= wp.x <= x1 + 1 and y0 - 1 <= wp.y <= y1 + 1) or not bool(w.on_map(*w.to_cell(wp.x, wp.y))):
            return f"waypoint ({wp.x:.2f}, {wp.y:.2f}) lies off the field (x in {x0:g}..{x1:g}, y in {y0:g}..{y1:g} m)"
        return ""

    def command(self, wp: Waypoint) -> Ack:
        """Follow ``wp`` from now on; the :class:`Ack` says whether it was accepted and, if not, why
        (unknown robot, disabled robot, a point off the field or unreachable)."""
        i = self._index.get(wp.robot)
        if i is None:
            return self._reject(wp, f"no {self.kind} named {wp.robot!r}; known: {', '.join(self.names) or 'none'}")
        if not self.enabled[i]:
            return self._reject(wp, f"{wp.robot} is disabled")
        why = self._validate(wp)
        if why:
            return self._reject(wp, why)
        self.target[i] = (wp.x, wp.y, wp.z)
        self.seq[i] = wp.seq
        self.reached[i] = False
        self.stalled[i] = False
        self.holding[i] = False
        self._best[i] = np.inf
        self._progress_t[i] = self.world.time
        return Ack(wp.robot, wp.seq, True, "", wp.x, wp.y, wp.z)

    def hold(self, i: int) -> bool:
        """Keep robot ``i`` where it is now (its position estimate) until the next waypoint or :meth:`resume`;
        False (nothing to hold) when it is disabled, has no waypoint or holds already."""
        if not self.enabled[i] or np.isnan(self.target[i, 0]) or self.holding[i]:
            return False
        self.holding[i] = True
        self._hold_at[i] = self.estimate[i]
        self.reached[i] = False
        return True

    def resume(self, i: int) -> bool:
        """Go on towards the waypoint robot ``i`` held at; False when it was not holding."""
        if not self.holding[i]:
            return False
        self.holding[i] = False
        self.stalled[i] = False
        self._best[i] = np.inf
        self._progress_t[i] = self.world.time
        return True

    def _goal(self) -> np.ndarray:
        """(n, 3) where each robot drives to now: its waypoint, or where it holds."""
        return np.where(self.holding[:, None], self._hold_at, self.target)

    def disable(self, msg: Disable) -> None:
        """Stop the robot named in ``msg`` for good (actuators off); unknown names are ignored."""
        i = self._index.get(msg.robot)
        if i is not None:
            self.enabled[i] = False
            self.reached[i] = False
            self.world.disable(int(self.units[i]))

    def _estimate(self, gps: np.ndarray, vel: np.ndarray, dt: float) -> np.ndarray:
        """The position estimate: the GPS fix itself when the GPS is noise-free, otherwise a complementary filter
        (predict with ``vel``, correct towards the fix with weight ``sim.gps_filter``)."""
        if self.sim.gps_noise == 0.0:
            return gps
        if self._est is None:
            self._est = gps.copy()
        else:
            self._est += vel * max(dt, 0.0)
            self._est += self.sim.gps_filter * (gps - self._est)
        return self._est

    def _tick(self) -> tuple[float, float]:
        """Start a control period: the simulated time now and the seconds since the previous period."""
        t = self.world.time
        dt = t - self._last_t
        self._last_t = t
        return t, dt

    def _track_progress(self, measure: np.ndarray, t: float) -> None:
        active = self.enabled & ~self.reached & ~np.isnan(self.target[:, 0])
        better = active & ~self.holding & (measure < self._best - 0.03)
        self._best[better] = measure[better]
        self._progress_t[better] = t
        self.stalled = active & (t - self._progress_t > self.sim.stall_time)

    def statuses(self) -> list[RobotStatus]:
        """The :class:`RobotStatus` of every robot of this controller: its estimate of where the robot is (not
        the ground truth), the IMU's heading (both as of the last control period), and how its waypoint goes."""
        w = self.world
        p = self.estimate
        yaw = self.yaw
        t = w.time
        return [
            RobotStatus(n, t, float(p[i, 0]), float(p[i, 1]), float(p[i, 2]), float(yaw[i]), int(self.seq[i]),
                        bool(self.reached[i]), bool(self.stalled[i]), bool(self.enabled[i]), float(self.odometry[i]))
            for i, n in enumerate(self.names)
        ]


class GroundController(_Base):
    """Waypoint followers of the ground robots of ``world`` (all of them, or the world indices ``units``; run
    :meth:`update` at ``sim.ground_rate_hz``)."""

    kind = "ground robot"

    def __init__(self, world: World, units: np.ndarray | None = None):
        super().__init__(world, world.ground if units is None else _subset(world.ground, units, self.kind))
        self._slot = None if units is None else np.searchsorted(world.ground, self.units)  # rows of the wheels
        self.k_heading = 4.0
        self.k_speed = 1.5
        self.turn_in_place = 0.6  # rad

    def _validate(self, wp: Waypoint) -> str:
        why = super()._validate(wp)
        if why:
            return why
        r, c = self.world.to_cell(wp.x, wp.y)
        if self.world.obstacles[int(r), int(c)]:
            return f"waypoint ({wp.x:.2f}, {wp.y:.2f}) is inside the obstacle at (row {int(r)}, col {int(c)})"
        return ""

    def update(self) -> None:
        """One control period: read GPS, IMU and encoders, set the wheel speeds."""
        w = self.world
        if not len(self):
            return
        t, dt = self._tick()
        wheels = w.wheel_speeds() if self._slot is None else w.wheel_speeds()[self._slot]
        speed = 0.5 * wheels.sum(1) * w.wheel_radius  # forward speed from the encoders
        self.odometry += np.abs(speed) * max(dt, 0.0)
        yaw = self.yaw = w.yaws()[self.units]
        vel = np.stack([speed * np.cos(yaw), speed * np.sin(yaw), np.zeros_like(speed)], 1)  # dead reckoning
        p = self._estimate(w.gps_xy()[self.units], vel, dt)
        self.estimate = p.copy()
        has = ~np.isnan(self.target[:, 0])
        goal = self._goal()
        dx = np.where(has, goal[:, 0] - p[:, 0], 0.0)
        dy = np.where(has, goal[:, 1] - p[:, 1], 0.0)
        dist = np.hypot(dx, dy)
        tol = self.sim.waypoint_tolerance * self.sim.cell_size
        # latch "reached" with hysteresis so GPS noise does not toggle it
        self.reached = has & self.enabled & ~self.holding & np.where(self.reached, dist < 2 * tol, dist < tol)
        err = _wrap(np.arctan2(dy, dx) - yaw)
        backwards = (dist < 0.35 * self.sim.cell_size) & (np.abs(err) > np.pi / 2)
        err = np.where(backwards, _wrap(err + np.pi), err)
        vmax = self.sim.ground_max_speed
        v = np.minimum(vmax, self.k_speed * dist) * np.cos(err)
        v = np.where(np.abs(err) > self.turn_in_place, 0.0, v)
        v = np.where(backwards, -np.abs(v), v)
        om = np.clip(self.k_heading * err, -self.sim.ground_max_turn, self.sim.ground_max_turn)
        stop = (dist < 0.4 * tol) | ~has | ~self.enabled | self.holding  # near the centre or holding: brake
        v[stop] = 0.0
        om[stop] = 0.0
        half = 0.5 * w.wheel_track
        cmd = np.stack([(v - om * half), (v + om * half)], 1) / w.wheel_radius
        w.set_wheels(cmd, self._slot)
        self._track_progress(dist + 0.2 * np.abs(err), t)


class QuadController(_Base):
    """Cascaded controllers of all UAVs of ``world``: :meth:`update_position` at ``sim.uav_position_rate_hz``,
    :meth:`update_attitude` at ``sim.uav_rate_hz``. A UAV without a waypoint keeps its motors off."""

    kind = "UAV"

    def __init__(self, world: World, units: np.ndarray | None = None):
        super().__init__(world, world.air if units is None else _subset(world.air, units, self.kind))
        n = len(self)
        slot = np.searchsorted(world.air, self.units)  # the UAVs' rows in the world's per-UAV arrays
        self.mass = world.uav_mass[slot]
        self.inertia = world.uav_inertia[slot]
        a, km = world.rotor_arm, world.rotor_km
        mix = np.array([[1, 1, 1, 1], [a, a, -a, -a], [-a, a, a, -a], [km, -km, km, -km]], np.float64)
        self._unmix = np.linalg.inv(mix)
        self.f_des = np.zeros((n, 3))
        #: which UAVs may spin their rotors: all, unless something arms them (a MAVLink vehicle disarms its UAV
        #: and arms it on command); a disarmed UAV gets no thrust, whatever its waypoint
        self.armed = np.ones(n, np.bool_)
        self.max_speed = np.full(n, self.sim.uav_max_speed)  #: horizontal m/s of each UAV (DO_CHANGE_SPEED)
        self.yaw_des = np.zeros(n)  # facing east: the downward camera then has north up
        self.k_pos, self.k_vel = 1.4, 3.0
        self.k_alt, self.k_vz = 2.0, 4.0
        self.k_att, self.k_rate = 60.0, 14.0
        self.max_acc = 5.0
        self.max_tilt = math.radians(30)

    def _validate(self, wp: Waypoint) -> str:
        why = super()._validate(wp)
        if why:
            return why
        if not 0.3 <= wp.z <= 60.0:
            return f"waypoint height {wp.z:.2f} m is not allowed; expected 0.3..60 m"
        return ""

    def update_position(self) -> None:
        """Position loop: desired thrust vector from the GPS position and velocity errors."""
        w = self.world
        if not len(self):
            return
        t, dt = self._tick()
        vel = w.velocities()[self.units]
        self.yaw = w.yaws()[self.units]
        p = self._estimate(w.gps_xy()[self.units], vel, dt)
        self.estimate = p.copy()
        self.odometry += np.linalg.norm(vel, axis=1) * max(dt, 0.0)
        has = ~np.isnan(self.target[:, 0]) & self.enabled & self.armed
        e = np.where(has[:, None], self._goal() - p, 0.0)
        exy = e[:, :2]
        dxy = np.linalg.norm(exy, axis=1)
        vmax = self.max_speed
        scale = np.minimum(1.0, vmax / np.maximum(self.k_pos * dxy, 1e-9))
        v_sp = self.k_pos * exy * scale[:, None]
        a_xy = self.k_vel * (v_sp - vel[:, :2])
        na = np.linalg.norm(a_xy, axis=1)
        a_xy *= np.minimum(1.0, self.max_acc / np.maximum(na, 1e-9))[:, None]
        vz_sp = np.clip(self.k_alt * e[:, 2], -1.5, 2.0)
        a_z = np.clip(self.k_vz * (vz_sp - vel[:, 2]), -4.0, 4.0)
        f = self.mass[:, None] * np.concatenate([a_xy, (a_z + GRAVITY)[:, None]], 1)
        f[:, 2] = np.maximum(f[:, 2], 0.2 * self.mass * GRAVITY)
        lim = math.tan(self.max_tilt) * f[:, 2]
        fxy = np.linalg.norm(f[:, :2], axis=1)
        f[:, :2] *= np.minimum(1.0, lim / np.maximum(fxy, 1e-9))[:, None]
        f[~has] = 0.0
        self.f_des = f
        tol = self.sim.waypoint_tolerance * self.sim.cell_size
        speed = np.linalg.norm(vel, axis=1)
        near = (dxy < np.where(self.reached, 2 * tol, tol)) & (np.abs(e[:, 2]) < 0.15) & (speed < 0.5)
        self.reached = has & near & ~self.holding
        self._track_progress(dxy + np.abs(e[:, 2]), t)

    def update_attitude(self) -> None:
        """Attitude loop: torques from the IMU orientation and rates, mixed into rotor thrusts."""
        w = self.world
        if not len(self):
            return
        rotors = np.zeros((len(self), 4))
        _attitude(w.quaternions()[self.units], w.gyros()[self.units], self.f_des, self.yaw_des, self.inertia,
                  self.k_att, self.k_rate, self._unmix, w.rotor_max, rotors)
        w.set_rotors(rotors)


@njit(cache=True)
def _attitude(q, om, f, yaw_des, inertia, k_att, k_rate, unmix, fmax, out):  # pragma: no cover - numba
    """Geometric attitude control on SO(3) (Lee et al. 2010) for every UAV: desired thrust vector ``f`` (world)
    and yaw -> collective thrust and body torques -> rotor thrusts ``out`` (clipped to 0..fmax)."""
    R = np.empty((3, 3))
    Rd = np.empty((3, 3))
    u = np.empty(4)
    for i in range(q.shape[0]):
        fn = math.sqrt(f[i, 0] ** 2 + f[i, 1] ** 2 + f[i, 2] ** 2)
        if fn < 1e-6:
            for j in range(4):
                out[i, j] = 0.0
            continue
        w, x, y, z = q[i, 0], q[i, 1], q[i, 2], q[i, 3]
        R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        R[1, 0], R[1, 1], R[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        R[2, 0], R[2, 1], R[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        thrust = f[i, 0] * R[0, 2] + f[i, 1] * R[1, 2] + f[i, 2] * R[2, 2]
        b3 = (f[i, 0] / fn, f[i, 1] / fn, f[i, 2] / fn)
        b1c = (math.cos(yaw_des[i]), math.sin(yaw_des[i]), 0.0)
        b2 = (b3[1] * b1c[2] - b3[2] * b1c[1], b3[2] * b1c[0] - b3[0] * b1c[2], b3[0] * b1c[1] - b3[1] * b1c[0])
        n2 = max(math.sqrt(b2[0] ** 2 + b2[1] ** 2 + b2[2] ** 2), 1e-9)
        b2 = (b2[0] / n2, b2[1] / n2, b2[2] / n2)
        b1 = (b2[1] * b3[2] - b2[2] * b3[1], b2[2] * b3[0] - b2[0] * b3[2], b2[0] * b3[1] - b2[1] * b3[0])
        for r in range(3):
            Rd[r, 0], Rd[r, 1], Rd[r, 2] = b1[r], b2[r], b3[r]
        # E = Rd^T R - R^T Rd; eR = vee(E) / 2
        e = np.zeros((3, 3))
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for c in range(3):
                    acc += Rd[c, a] * R[c, b] - R[c, a] * Rd[c, b]
                e[a, b] = acc
        er = (0.5 * e[2, 1], 0.5 * e[0, 2], 0.5 * e[1, 0])
        u[0] = max(thrust, 0.0)
        for a in range(3):
            u[1 + a] = inertia[i, a] * (-k_att * er[a] - k_rate * om[i, a])
        for j in range(4):
            v = 0.0
            for k in range(4):
                v += unmix[j, k] * u[k]
            out[i, j] = min(max(v, 0.0), fmax)
