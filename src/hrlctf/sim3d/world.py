"""The MuJoCo CTF world built from a 2D map, and the geometry of the field.

:func:`build_world` turns a game config and one map (obstacles, territory, flags) into an MJCF model
(:func:`~hrlctf.sim3d.mjcf.world_xml`, which describes the robots, the field and the cameras) and wraps it in a
:class:`World`, which places the robots on their grid cells, reads their sensors (GPS with noise, IMU, wheel
odometry) and applies their actuator commands. :class:`FieldGrid` and :class:`Geodesy` convert between grid
cells, world metres and latitude/longitude without MuJoCo.
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass

import numpy as np

from ..game.config import GameConfig
from ..game.maps import MapError
from ..game.state import UnitLayout
from .config import SimConfig
from .messages import GpsFix
from .mjcf import (
    _ARM,
    _KM,
    _ROTOR_MAX,
    _SKID_TRACK_GAIN,
    _WHEEL_R,
    _WHEEL_Y,
    TEAM_RGBA,
    _check_map,
    robot_names,
    territory_rectangles,
    world_xml,
)

__all__ = [
    "EARTH_RADIUS",
    "Geodesy",
    "FieldGrid",
    "robot_names",
    "world_xml",
    "build_world",
    "World",
    "TEAM_RGBA",
    "territory_rectangles",
    "import_mujoco",
]

EARTH_RADIUS = 6_371_000.0  #: metres (mean radius, as in the equirectangular projection)

_DEAD_RGBA = (0.35, 0.35, 0.35, 0.35)


@dataclass(frozen=True)
class Geodesy:
    """Local east/north metres <-> latitude/longitude around ``(lat0, lon0)`` (equirectangular)."""

    lat0: float
    lon0: float

    def to_latlon(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """World ``(x, y)`` metres (east, north) as (latitude, longitude) degrees."""
        lat = self.lat0 + np.degrees(np.asarray(y, np.float64) / EARTH_RADIUS)
        lon = self.lon0 + np.degrees(np.asarray(x, np.float64) / (EARTH_RADIUS * math.cos(math.radians(self.lat0))))
        return lat, lon

    def to_xy(self, lat: np.ndarray | float, lon: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(latitude, longitude) degrees as world ``(x, y)`` metres (east, north)."""
        y = np.radians(np.asarray(lat, np.float64) - self.lat0) * EARTH_RADIUS
        x = np.radians(np.asarray(lon, np.float64) - self.lon0) * EARTH_RADIUS * math.cos(math.radians(self.lat0))
        return x, y


class FieldGrid:
    """The grid of a ``height x width`` map laid on the ground: cell <-> world metres <-> latitude/longitude.

    Pure geometry (no MuJoCo), shared by the world, the controllers, the emulator and the planner.
    """

    def __init__(self, sim: SimConfig, height: int, width: int):
        self.sim = sim
        self.height = int(height)
        self.width = int(width)
        self.cell_size = sim.cell_size
        self.geodesy = Geodesy(sim.lat0, sim.lon0)

    def cell_center(self, row: np.ndarray | int, col: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """World ``(x, y)`` metres of the centres of cells ``(row, col)``."""
        s = self.sim
        x = s.origin_x + (np.asarray(col, np.float64) + 0.5) * s.cell_size
        y = s.origin_y + (self.height - np.asarray(row, np.float64) - 0.5) * s.cell_size
        return x, y

    def to_cell(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """The (row, col) of the cells holding world points ``(x, y)`` (may lie off the map)."""
        s = self.sim
        col = np.floor((np.asarray(x, np.float64) - s.origin_x) / s.cell_size).astype(np.int64)
        row = self.height - 1 - np.floor((np.asarray(y, np.float64) - s.origin_y) / s.cell_size).astype(np.int64)
        return row, col

    def cell_depth(self, x: np.ndarray, y: np.ndarray, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        """How deep points lie inside cells ``(row, col)``: the distance to the nearest cell edge as a fraction
        of a cell (0.5 at the centre, negative outside)."""
        cx, cy = self.cell_center(row, col)
        return 0.5 - np.maximum(np.abs(np.asarray(x) - cx), np.abs(np.asarray(y) - cy)) / self.cell_size

    def on_map(self, row: np.ndarray | int, col: np.ndarray | int) -> np.ndarray:
        """Which cells lie on the map."""
        row, col = np.asarray(row), np.asarray(col)
        return (row >= 0) & (row < self.height) & (col >= 0) & (col < self.width)

    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) metres of the field."""
        s = self.sim
        return (s.origin_x, s.origin_x + self.width * s.cell_size, s.origin_y, s.origin_y + self.height * s.cell_size)



def import_mujoco() -> types.ModuleType:
    """The ``mujoco`` module, or an ``ImportError`` saying how to install it."""
    try:
        import mujoco
    except ImportError as e:
        raise ImportError("the 3D simulation needs MuJoCo: pip install 'hrlctf[sim3d]' (mujoco>=3.1 and "
                          f"imageio-ffmpeg) ({e})") from None
    return mujoco


def _yaw(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class World:
    """A built MuJoCo world for one map, with per-robot handles.

    Attributes: ``model`` / ``data`` (MuJoCo), ``names`` (unit order), ``is_air`` and ``team`` (U,),
    ``obstacles`` / ``territory`` / ``flags`` (the map), ``geodesy``. The ``ground`` and ``air``
    index arrays select the units of each kind.
    """

    def __init__(self, cfg: GameConfig, sim: SimConfig, obstacles: np.ndarray, territory: np.ndarray,
                 flags: np.ndarray, cells: np.ndarray, seed: int = 0, offscreen: tuple[int, int] = (1280, 1280)):
        mujoco = import_mujoco()

        self._mj = mujoco
        self.cfg = cfg
        self.sim = sim
        self.obstacles, self.territory, self.flags = _check_map(obstacles, territory, flags)
        self.height, self.width = self.obstacles.shape
        self.layout = UnitLayout.from_config(cfg)
        self.names = robot_names(self.layout)
        self.is_air = self.layout.is_air.copy()
        self.team = self.layout.team.copy()
        self.xml = world_xml(cfg, sim, obstacles, territory, flags, cells, offscreen)
        try:
            self.model = mujoco.MjModel.from_xml_string(self.xml)
        except ValueError as e:  # pragma: no cover - the XML is generated; this is a programming error
            raise MapError(f"MuJoCo could not build the world: {e}") from None
        self.data = mujoco.MjData(self.model)
        self.grid = FieldGrid(sim, self.height, self.width)
        self.geodesy = self.grid.geodesy
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x3D]))
        #: physics steps taken; :attr:`time` is ``ticks * dt_ns / 1e9`` (the node graph's clock, exact in every
        #: process), not MuJoCo's accumulated ``data.time``
        self.ticks = 0
        self.dt_ns = round(sim.physics_dt * 1e9)
        m = self.model
        self.ground = np.flatnonzero(~self.is_air)
        self.air = np.flatnonzero(self.is_air)
        self.body_ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in self.names], np.int64)

        def sens(suffix: str, names: list[str]) -> np.ndarray:
            if not names:
                return np.zeros((0, 1), np.int64)
            rows = []
            for n in names:
                i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, f"{n}{suffix}")
                rows.append(np.arange(m.sensor_adr[i], m.sensor_adr[i] + m.sensor_dim[i]))
            return np.array(rows, np.int64).reshape(len(names), -1)

        self._s_pos = sens("_gps", self.names)
        self._s_vel = sens("_vel", self.names)
        self._s_quat = sens("_quat", self.names)
        self._s_gyro = sens("_gyro", self.names)
        self._s_acc = sens("_acc", self.names)
        gnames = [self.names[k] for k in self.ground]
        self._s_wheels = np.concatenate([sens("_wl_vel", gnames), sens("_wr_vel", gnames)], axis=1)

        def act(name: str) -> int:
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)

        self.wheel_act = np.array([[act(f"{n}_wl"), act(f"{n}_wr")] for n in gnames], np.int64).reshape(-1, 2)
        #: the rear wheels of skid-steer rovers (driven like the front ones); empty for a differential drive
        self.rear_wheel_act = (np.array([[act(f"{n}_wl2"), act(f"{n}_wr2")] for n in gnames], np.int64).reshape(-1, 2)
                               if sim.ground_drive == "skid" else np.zeros((0, 2), np.int64))
        anames = [self.names[k] for k in self.air]
        self.rotor_act = np.array([[act(f"{n}_m{i}") for i in range(4)] for n in anames], np.int64).reshape(-1, 4)
        self.enabled = np.ones(len(self.names), np.bool_)
        self._geoms = [np.flatnonzero(np.isin(m.geom_bodyid, self._subtree(b))) for b in self.body_ids]
        self.wheel_radius = _WHEEL_R
        self.wheel_track = 2 * _WHEEL_Y * (_SKID_TRACK_GAIN if sim.ground_drive == "skid" else 1.0)
        self.rotor_arm = _ARM
        self.rotor_km = _KM
        self.rotor_max = _ROTOR_MAX
        self.uav_mass = np.array([m.body_subtreemass[b] for b in self.body_ids[self.air]], np.float64)
        inertia = np.array([np.sort(m.body_inertia[b]) for b in self.body_ids[self.air]], np.float64).reshape(-1, 3)
        self.uav_inertia = np.stack([inertia[:, :2].mean(1), inertia[:, :2].mean(1), inertia[:, 2]], axis=1)
        mujoco.mj_forward(m, self.data)

    def _subtree(self, body: int) -> np.ndarray:
        m = self.model
        ids = [body]
        for b in range(m.nbody):
            p = b
            while p > 0 and p not in ids:
                p = int(m.body_parentid[p])
            if p in ids and b not in ids:
                ids.append(b)
        return np.array(ids, np.int64)

    # ---------------------------------------------------------------- geometry
    def cell_center(self, row: np.ndarray | int, col: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """World ``(x, y)`` metres of the centres of cells ``(row, col)`` (see :class:`FieldGrid`)."""
        return self.grid.cell_center(row, col)

    def to_cell(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """The (row, col) of the cells holding world points ``(x, y)`` (may lie off the map)."""
        return self.grid.to_cell(x, y)

    def on_map(self, row: np.ndarray | int, col: np.ndarray | int) -> np.ndarray:
        """Which cells lie on the map."""
        return self.grid.on_map(row, col)

    # ---------------------------------------------------------------- sensors
    def positions(self) -> np.ndarray:
        """(U, 3) true positions (m) of every robot."""
        return self.data.sensordata[self._s_pos].copy()

    def velocities(self) -> np.ndarray:
        """(U, 3) world-frame linear velocities (m/s)."""
        return self.data.sensordata[self._s_vel].copy()

    def quaternions(self) -> np.ndarray:
        """(U, 4) orientations (w, x, y, z) from the IMU."""
        return self.data.sensordata[self._s_quat].copy()

    def yaws(self) -> np.ndarray:
        """(U,) headings (rad, counter-clockwise from east)."""
        return _yaw(self.data.sensordata[self._s_quat])

    def gyros(self) -> np.ndarray:
        """(U, 3) body angular rates (rad/s) from the IMU."""
        return self.data.sensordata[self._s_gyro].copy()

    def accelerometers(self) -> np.ndarray:
        """(U, 3) specific forces (m/s^2) in the IMU frame."""
        return self.data.sensordata[self._s_acc].copy()

    def wheel_speeds(self) -> np.ndarray:
        """(G, 2) left/right wheel angular velocities (rad/s) of the ground robots (the encoders)."""
        return self.data.sensordata[self._s_wheels].copy()

    def gps_xy(self) -> np.ndarray:
        """(U, 3) GPS positions (m): the true position plus ``sim.gps_noise`` horizontal noise."""
        p = self.positions()
        if self.sim.gps_noise > 0:
            p[:, :2] += self.rng.normal(0.0, self.sim.gps_noise, size=(p.shape[0], 2))
        return p

    def gps(self) -> list[GpsFix]:
        """One :class:`~hrlctf.sim3d.messages.GpsFix` per robot (latitude/longitude around the origin)."""
        p = self.gps_xy()
        lat, lon = self.geodesy.to_latlon(p[:, 0], p[:, 1])
        t = self.time
        return [GpsFix(n, t, float(lat[k]), float(lon[k]), float(p[k, 2])) for k, n in enumerate(self.names)]

    # ---------------------------------------------------------------- actuators
    def set_wheels(self, omega: np.ndarray, slots: np.ndarray | None = None) -> None:
        """Wheel speed targets (G, 2) rad/s of the ground robots, or of the ground robots ``slots`` (indices into
        :attr:`ground`) only (disabled robots get 0)."""
        om = np.asarray(omega, np.float64).reshape(-1, 2).copy()
        rows = slice(None) if slots is None else np.asarray(slots, np.int64)
        om[~self.enabled[self.ground[rows]]] = 0.0
        self.data.ctrl[self.wheel_act[rows]] = om
        if self.rear_wheel_act.size:
            self.data.ctrl[self.rear_wheel_act[rows]] = om

    def set_rotors(self, thrust: np.ndarray) -> None:
        """Rotor thrusts (A, 4) newtons of the UAVs (disabled UAVs get 0)."""
        th = np.asarray(thrust, np.float64).reshape(-1, 4).copy()
        th[~self.enabled[self.air]] = 0.0
        self.data.ctrl[self.rotor_act] = th

    def disable(self, k: int) -> None:
        """Stop robot ``k`` for good: zero its actuators; with ``sim.dead = "ghost"`` it also stops colliding
        with other robots and obstacles (it still rests on the ground) and turns grey."""
        self.enabled[k] = False
        d, m = self.data, self.model
        if self.is_air[k]:
            i = int(np.flatnonzero(self.air == k)[0])
            d.ctrl[self.rotor_act[i]] = 0.0
        else:
            i = int(np.flatnonzero(self.ground == k)[0])
            d.ctrl[self.wheel_act[i]] = 0.0
            if self.rear_wheel_act.size:
                d.ctrl[self.rear_wheel_act[i]] = 0.0
        if self.sim.dead == "ghost":
            g = self._geoms[k]
            solid = (m.geom_contype[g] != 0) | (m.geom_conaffinity[g] != 0)
            m.geom_contype[g[solid]] = 4
            m.geom_conaffinity[g[solid]] = 0
            m.geom_rgba[g] = _DEAD_RGBA

    def step(self, n: int = 1) -> None:
        """Advance the physics ``n`` steps."""
        self._mj.mj_step(self.model, self.data, nstep=int(n))
        self.ticks += int(n)

    @property
    def time(self) -> float:
        """Simulated seconds since the world was built: ``ticks * dt_ns / 1e9``."""
        return self.ticks * self.dt_ns / 1e9


def build_world(cfg: GameConfig, sim: SimConfig | None, obstacles: np.ndarray, territory: np.ndarray,
                flags: np.ndarray, cells: np.ndarray, seed: int = 0,
                offscreen: tuple[int, int] = (1280, 1280)) -> World:
    """A :class:`World` for one map with the robots on ``cells`` (U, 2) (see :func:`world_xml`)."""
    return World(cfg, sim if sim is not None else SimConfig(), obstacles, territory, flags, cells, seed, offscreen)
