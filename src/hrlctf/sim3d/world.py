"""The MuJoCo CTF world built from a 2D map: field, obstacles, flags, robots, sensors and cameras.

:func:`build_world` turns a game config and one map (obstacles, territory, flags) into an MJCF model
(:func:`world_xml`) and wraps it in a :class:`World`, which places the robots on their grid cells,
reads their sensors (GPS with noise, IMU, wheel odometry) and applies their actuator commands.

Robots, in the unit order of :class:`~hrlctf.game.state.UnitLayout` (blue ground, blue air, red
ground, red air), are named ``blue_g0``, ``blue_a0``, ``red_g0``, ...:

* ground robots: rovers 0.44 m long and 0.40 m wide on a free joint, with wheel velocity actuators:
  differential drive (two driven wheels, a front and a rear ball caster; the default) or four-wheeled skid
  steer (``sim.ground_drive = "skid"``, like the thesis's field robots);
* UAVs: quadrotors (four rotors, each a thrust actuator with its reaction torque) that collide only
  with the ground, so they fly over obstacles and robots; each carries a downward camera ``<name>_cam``.

The field has a fixed ``overhead`` camera (north up, the 2D map's orientation) and an ``oblique`` one.
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass

import numpy as np

from ..game.config import ConfigError, GameConfig
from ..game.maps import MapError
from ..game.state import UnitLayout
from .config import SimConfig
from .messages import GpsFix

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

#: Robot colours of blue and red.
TEAM_RGBA = ((0.15, 0.35, 0.95, 1.0), (0.92, 0.18, 0.15, 1.0))
_TERRITORY_RGBA = ((0.42, 0.56, 0.92, 1.0), (0.92, 0.50, 0.44, 1.0), (0.62, 0.62, 0.62, 1.0))
_DEAD_RGBA = (0.35, 0.35, 0.35, 0.35)

# ground robot geometry (metres, kilograms)
_CHASSIS = (0.22, 0.13, 0.045)  # half sizes
_WHEEL_R = 0.07
_WHEEL_HW = 0.02
_WHEEL_Y = 0.18  # wheel centre offset from the centre line
_WHEEL_Z = -0.03  # wheel centre below the chassis centre
_CASTER_R = 0.03
_SKID_X = 0.13  # skid steer: front and rear wheel offset along the chassis
_SKID_TRACK_GAIN = 1.6  # a skid-steer rover turns like a differential drive with a wider track (its wheels slip)
_GROUND_Z = _WHEEL_R - _WHEEL_Z  # chassis centre height at rest
# quadrotor geometry
_ARM = 0.15  # rotor offset along x and y
_KM = 0.016  # yaw reaction torque (N m) per newton of thrust
_ROTOR_MAX = 7.0  # newtons per rotor
_SKID_Z = -0.07
_UAV_REST_Z = 0.08  # body centre height when standing on its skids (skid radius 0.01)

# collision bits: 1 field/obstacles/rovers, 2 UAV skids vs ground, 4 dead robots vs ground
_FLOOR_AFF = 7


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


def robot_names(layout: UnitLayout) -> list[str]:
    """Names of the units of ``layout`` in its order: ``blue_g0, .., blue_a0, .., red_g0, .., red_a0, ..``."""
    names = []
    count: dict[tuple[int, bool], int] = {}
    for t, air in zip(layout.team.tolist(), layout.is_air.tolist(), strict=True):
        k = count.get((t, air), 0)
        count[(t, air)] = k + 1
        names.append(f"{('blue', 'red')[t]}_{'a' if air else 'g'}{k}")
    return names


def _f(v: float) -> str:
    return f"{v:.6g}"


def _vec(*vs: float) -> str:
    return " ".join(_f(v) for v in vs)


def _check_map(obstacles: np.ndarray, territory: np.ndarray, flags: np.ndarray) -> tuple[np.ndarray, ...]:
    obst = np.asarray(obstacles)
    terr = np.asarray(territory)
    fl = np.asarray(flags)
    if obst.ndim != 2:
        raise MapError(f"obstacles has shape {obst.shape}; expected (H, W) for one map")
    h, w = obst.shape
    if terr.shape != (h, w):
        raise MapError(f"territory has shape {terr.shape}; expected {(h, w)} like obstacles")
    if fl.shape != (2, 2):
        raise MapError(f"flags has shape {fl.shape}; expected (2, 2): (row, col) of the blue and the red flag")
    if not np.isin(obst, (0, 1)).all():
        raise MapError("obstacles must hold 0 (free) or 1 (obstacle) only")
    if not np.isin(terr, (0, 1, 2)).all():
        raise MapError("territory must hold 0 (blue), 1 (red) or 2 (neutral) only")
    for t in range(2):
        r, c = int(fl[t, 0]), int(fl[t, 1])
        name = ("blue", "red")[t]
        if not (0 <= r < h and 0 <= c < w):
            raise MapError(f"the {name} flag at (row {r}, col {c}) is off the {h}x{w} map")
        if obst[r, c]:
            raise MapError(f"the {name} flag at (row {r}, col {c}) stands on an obstacle; the world cannot be built")
    return obst.astype(np.uint8), terr.astype(np.int8), fl.astype(np.int64)


def _cell_xy(sim: SimConfig, h: int, r: float, c: float) -> tuple[float, float]:
    cs = sim.cell_size
    return sim.origin_x + (c + 0.5) * cs, sim.origin_y + (h - r - 0.5) * cs


def _ground_robot_xml(name: str, x: float, y: float, yaw: float, rgba: tuple[float, ...],
                      drive: str = "differential") -> str:
    cx, cy, cz = _CHASSIS
    col = _vec(*rgba)
    q = _vec(math.cos(yaw / 2), 0, 0, math.sin(yaw / 2))
    # differential: one driven wheel per side and two casters; skid: two driven wheels per side (front "", rear "2")
    spots = [("", 0.0)] if drive == "differential" else [("", _SKID_X), ("2", -_SKID_X)]
    wheels = []
    for side, sy in (("l", _WHEEL_Y), ("r", -_WHEEL_Y)):
        for suffix, sx in spots:
            w = f"{name}_w{side}{suffix}"
            wheels.append(
                f'<body name="{w}" pos="{_vec(sx, sy, _WHEEL_Z)}">'
                f'<joint name="{w}" type="hinge" axis="0 1 0" damping="0.01"/>'
                f'<geom name="{w}" type="sphere" size="{_f(_WHEEL_R)}" group="3" '
                f'mass="0.3" friction="1.2 0.02 0.001" rgba="0.1 0.1 0.1 1" contype="1" conaffinity="1"/>'
                f'<geom name="{w}_tyre" type="cylinder" size="{_vec(_WHEEL_R, _WHEEL_HW)}" euler="90 0 0" '
                f'density="0" rgba="0.1 0.1 0.1 1" contype="0" conaffinity="0"/></body>'
            )
    casters = "" if drive != "differential" else "".join(
        f'<geom name="{name}_caster{i}" type="sphere" size="{_f(_CASTER_R)}" '
        f'pos="{_vec(sx, 0, _CASTER_R + 0.002 - _GROUND_Z)}" '
        f'mass="0.05" condim="1" friction="0 0 0" rgba="0.3 0.3 0.3 1" contype="1" conaffinity="1"/>'
        for i, sx in enumerate((cx - 0.03, -(cx - 0.03)))
    )
    return (
        f'<body name="{name}" pos="{_vec(x, y, _GROUND_Z)}" quat="{q}">'
        f'<freejoint name="{name}_root"/>'
        f'<geom name="{name}_chassis" type="box" size="{_vec(cx, cy, cz)}" mass="3.0" rgba="{col}" '
        f'contype="1" conaffinity="1"/>'
        f'<geom name="{name}_mast" type="cylinder" size="0.025 0.09" pos="{_vec(-0.08, 0, cz + 0.09)}" '
        f'rgba="{col}" contype="0" conaffinity="0" density="0"/>'
        f'<geom name="{name}_nose" type="box" size="0.03 0.08 0.02" pos="{_vec(cx - 0.03, 0, cz + 0.02)}" '
        f'rgba="1 1 1 1" contype="0" conaffinity="0" density="0"/>'
        f'<site name="{name}_imu" pos="0 0 0" size="0.01"/>'
        f'{casters}{"".join(wheels)}</body>'
    )


def _uav_xml(name: str, x: float, y: float, rgba: tuple[float, ...]) -> str:
    col = _vec(*rgba)
    rotors = []
    for i, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
        px, py = sx * _ARM, sy * _ARM
        rotors.append(
            f'<geom name="{name}_arm{i}" type="capsule" fromto="{_vec(0, 0, 0, px, py, 0)}" size="0.012" '
            f'mass="0.03" rgba="0.2 0.2 0.2 1" contype="0" conaffinity="0"/>'
            f'<geom name="{name}_prop{i}" type="cylinder" size="0.06 0.004" pos="{_vec(px, py, 0.02)}" '
            f'mass="0.01" rgba="{col}" contype="0" conaffinity="0"/>'
            f'<site name="{name}_r{i}" pos="{_vec(px, py, 0.02)}" size="0.01"/>'
        )
    skids = "".join(
        f'<geom name="{name}_skid{i}" type="capsule" fromto="{_vec(-0.08, sy, _SKID_Z, 0.08, sy, _SKID_Z)}" '
        f'size="0.01" mass="0.02" rgba="0.2 0.2 0.2 1" contype="2" conaffinity="0" friction="1 0.01 0.001"/>'
        for i, sy in enumerate((0.07, -0.07))
    )
    legs = "".join(
        f'<geom name="{name}_leg{i}" type="capsule" fromto="{_vec(0, sy, -0.02, 0, sy, _SKID_Z)}" size="0.006" '
        f'mass="0.01" rgba="0.2 0.2 0.2 1" contype="0" conaffinity="0"/>'
        for i, sy in enumerate((0.07, -0.07))
    )
    return (
        f'<body name="{name}" pos="{_vec(x, y, _UAV_REST_Z)}">'
        f'<freejoint name="{name}_root"/>'
        f'<geom name="{name}_body" type="box" size="0.07 0.07 0.025" mass="0.8" rgba="{col}" '
        f'contype="0" conaffinity="0"/>'
        f'<site name="{name}_imu" pos="0 0 0" size="0.01"/>'
        f'<camera name="{name}_cam" pos="0 0 -0.03" fovy="75"/>'
        f'{"".join(rotors)}{skids}{legs}</body>'
    )


def territory_rectangles(territory: np.ndarray) -> list[tuple[int, tuple[int, int, int, int]]]:
    """The territory map as a few axis-aligned rectangles ``(team, (row0, row1, col0, col1))`` (end-exclusive)
    that cover every cell exactly once: runs of equal cells along each row, merged down the rows."""
    terr = np.asarray(territory)
    h, w = terr.shape
    done: list[tuple[int, tuple[int, int, int, int]]] = []
    open_: dict[tuple[int, int, int], int] = {}  # (c0, c1, team) -> first row
    for r in range(h + 1):
        runs: set[tuple[int, int, int]] = set()
        if r < h:
            start = 0
            for c in range(1, w + 1):
                if c == w or terr[r, c] != terr[r, start]:
                    runs.add((start, c, int(terr[r, start])))
                    start = c
        for key in list(open_):
            if key not in runs:
                c0, c1, t = key
                done.append((t, (open_.pop(key), r, c0, c1)))
        for key in runs:
            open_.setdefault(key, r)
    return sorted(done, key=lambda d: (d[1][0], d[1][2]))


def world_xml(cfg: GameConfig, sim: SimConfig, obstacles: np.ndarray, territory: np.ndarray, flags: np.ndarray,
              cells: np.ndarray, offscreen: tuple[int, int] = (1280, 1280)) -> str:
    """The MJCF text of the world for one map; ``cells`` (U, 2) are the robots' starting (row, col).

    Raises :class:`~hrlctf.game.maps.MapError` if the map cannot be built (shapes, values, a flag on an
    obstacle or off the map, a ground robot on an obstacle or two on one cell) and
    :class:`~hrlctf.game.config.ConfigError` if the map's size disagrees with ``cfg``.
    """
    obst, terr, fl = _check_map(obstacles, territory, flags)
    h, w = obst.shape
    if (h, w) != (cfg.map.height, cfg.map.width):
        raise ConfigError(f"the map is {h}x{w} but map.height x map.width = {cfg.map.height}x{cfg.map.width}")
    layout = UnitLayout.from_config(cfg)
    cells = np.asarray(cells)
    if cells.shape != (layout.n_units, 2):
        raise MapError(f"robot cells have shape {cells.shape}; expected ({layout.n_units}, 2) for the config's units")
    names = robot_names(layout)
    seen: dict[tuple[int, int], str] = {}
    for k, (r, c) in enumerate(cells.tolist()):
        if not (0 <= r < h and 0 <= c < w):
            raise MapError(f"robot {names[k]} starts at (row {r}, col {c}), off the {h}x{w} map")
        if not layout.is_air[k]:
            if obst[r, c]:
                raise MapError(f"ground robot {names[k]} starts on an obstacle at (row {r}, col {c})")
            if (r, c) in seen:
                raise MapError(f"ground robots {seen[(r, c)]} and {names[k]} both start at (row {r}, col {c})")
            seen[(r, c)] = names[k]
    cs = sim.cell_size
    fw, fh = w * cs, h * cs
    cx, cy = sim.origin_x + fw / 2, sim.origin_y + fh / 2
    parts: list[str] = []
    # the ground: a collision plane plus visual territory tiles (one per run of cells, shaded checker)
    parts.append(
        f'<geom name="floor" type="plane" pos="{_vec(cx, cy, 0)}" size="{_vec(fw + 10 * cs, fh + 10 * cs, 5 * cs)}" '
        f'rgba="0.45 0.55 0.4 1" contype="1" conaffinity="{_FLOOR_AFF}" friction="1 0.005 0.0001"/>'
    )
    for t, (r0, r1, c0, c1) in territory_rectangles(terr):
        x0, y1 = _cell_xy(sim, h, r0, c0)
        x1, y0 = _cell_xy(sim, h, r1 - 1, c1 - 1)
        parts.append(
            f'<geom name="territory_{t}_{r0}_{c0}" type="plane" material="territory{t}" '
            f'pos="{_vec((x0 + x1) / 2, (y0 + y1) / 2, 0.001)}" '
            f'size="{_vec((c1 - c0) * cs / 2, (r1 - r0) * cs / 2, 4 * cs)}" contype="0" conaffinity="0"/>'
        )
    oh = sim.obstacle_height
    for r, c in zip(*np.nonzero(obst), strict=True):
        x, y = _cell_xy(sim, h, r, c)
        parts.append(
            f'<geom name="obstacle_{r}_{c}" type="box" pos="{_vec(x, y, oh / 2)}" '
            f'size="{_vec(cs / 2, cs / 2, oh / 2)}" '
            f'rgba="0.32 0.3 0.28 1" contype="1" conaffinity="1"/>'
        )
    pole = max(0.8, oh + 0.3)
    for t in range(2):
        r, c = int(fl[t, 0]), int(fl[t, 1])
        x, y = _cell_xy(sim, h, r, c)
        rgba = _vec(*TEAM_RGBA[t])
        parts.append(
            f'<geom name="flag_{("blue", "red")[t]}" type="cylinder" pos="{_vec(x, y, pole / 2)}" '
            f'size="{_vec(0.02, pole / 2)}" rgba="0.95 0.95 0.95 1" contype="0" conaffinity="0"/>'
            f'<geom name="flag_{("blue", "red")[t]}_cloth" type="box" pos="{_vec(x + 0.12, y, pole - 0.08)}" '
            f'size="0.12 0.005 0.07" rgba="{rgba}" contype="0" conaffinity="0"/>'
            f'<geom name="flag_{("blue", "red")[t]}_base" type="cylinder" pos="{_vec(x, y, 0.002)}" '
            f'size="{_vec(0.35 * cs, 0.002)}" rgba="{rgba}" contype="0" conaffinity="0"/>'
        )
    for k, (r, c) in enumerate(cells.tolist()):
        x, y = _cell_xy(sim, h, r, c)
        t = int(layout.team[k])
        if layout.is_air[k]:
            parts.append(_uav_xml(names[k], x, y, TEAM_RGBA[t]))
        else:
            yaw = 0.0 if t == 0 else math.pi  # face the enemy half
            parts.append(_ground_robot_xml(names[k], x, y, yaw, TEAM_RGBA[t], sim.ground_drive))
    # cameras: overhead (north up, fits the field in a square image) and oblique from the south
    fovy = 45.0
    half = max(fw, fh) / 2 + 0.5 * cs
    z_top = half / math.tan(math.radians(fovy / 2))
    parts.append(f'<camera name="overhead" pos="{_vec(cx, cy, z_top)}" xyaxes="1 0 0 0 1 0" fovy="{_f(fovy)}"/>')
    dist = 0.95 * z_top
    el = math.radians(55)
    oy, oz = cy - 0.08 * fh - dist * math.cos(el), dist * math.sin(el)
    parts.append(
        f'<camera name="oblique" pos="{_vec(cx, oy, oz)}" '
        f'xyaxes="1 0 0 0 {_f(math.sin(el))} {_f(math.cos(el))}" fovy="{_f(fovy)}"/>'
    )
    parts.append(f'<light name="sun" pos="{_vec(cx, cy, z_top + 5)}" dir="0.2 0.3 -1" directional="true" '
                 f'diffuse="0.45 0.45 0.45" specular="0.05 0.05 0.05" castshadow="false"/>')
    # actuators and sensors
    acts: list[str] = []
    sens: list[str] = []
    wheel_ctrl = 2.0 * sim.ground_max_speed / _WHEEL_R
    for k, name in enumerate(names):
        sens.append(
            f'<framepos name="{name}_gps" objtype="site" objname="{name}_imu"/>'
            f'<framelinvel name="{name}_vel" objtype="site" objname="{name}_imu"/>'
            f'<framequat name="{name}_quat" objtype="site" objname="{name}_imu"/>'
            f'<gyro name="{name}_gyro" site="{name}_imu"/>'
            f'<accelerometer name="{name}_acc" site="{name}_imu"/>'
        )
        if layout.is_air[k]:
            for i in range(4):
                km = _KM if i % 2 == 0 else -_KM
                acts.append(
                    f'<motor name="{name}_m{i}" site="{name}_r{i}" gear="{_vec(0, 0, 1, 0, 0, km)}" '
                    f'ctrllimited="true" ctrlrange="0 {_f(_ROTOR_MAX)}"/>'
                )
        else:
            for side in ("l", "r"):
                for suffix in ("",) if sim.ground_drive == "differential" else ("", "2"):
                    w = f"{name}_w{side}{suffix}"
                    acts.append(
                        f'<velocity name="{w}" joint="{w}" kv="1.5" ctrllimited="true" '
                        f'ctrlrange="{_f(-wheel_ctrl)} {_f(wheel_ctrl)}" forcelimited="true" forcerange="-4 4"/>'
                    )
                sens.append(f'<jointvel name="{name}_w{side}_vel" joint="{name}_w{side}"/>')
    ow, oh_px = offscreen
    rep = _f(1.0 / cs)  # one checker square per cell
    assets = "".join(
        f'<texture name="territory{t}" type="2d" builtin="checker" width="64" height="64" '
        f'rgb1="{_vec(*rgba[:3])}" rgb2="{_vec(*(0.9 * v for v in rgba[:3]))}"/>'
        f'<material name="territory{t}" texture="territory{t}" texuniform="true" texrepeat="{rep} {rep}" '
        f'specular="0" shininess="0" reflectance="0"/>'
        for t, rgba in enumerate(_TERRITORY_RGBA)
    )
    return (
        f'<mujoco model="hrlctf">'
        f'<option timestep="{_f(sim.physics_dt)}" integrator="implicitfast"/>'
        f'<visual><global offwidth="{ow}" offheight="{oh_px}"/><quality shadowsize="0" offsamples="0"/>'
        f'<map znear="0.01" zfar="200"/>'
        f'<headlight ambient="0.3 0.3 0.3" diffuse="0.25 0.25 0.25" specular="0 0 0"/></visual>'
        f'<asset>{assets}</asset>'
        f'<worldbody>{"".join(parts)}</worldbody>'
        f'<actuator>{"".join(acts)}</actuator>'
        f'<sensor>{"".join(sens)}</sensor>'
        f'</mujoco>'
    )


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
        t = float(self.data.time)
        return [GpsFix(n, t, float(lat[k]), float(lon[k]), float(p[k, 2])) for k, n in enumerate(self.names)]

    # ---------------------------------------------------------------- actuators
    def set_wheels(self, omega: np.ndarray) -> None:
        """Wheel speed targets (G, 2) rad/s of the ground robots (disabled robots get 0)."""
        om = np.asarray(omega, np.float64).reshape(-1, 2).copy()
        om[~self.enabled[self.ground]] = 0.0
        self.data.ctrl[self.wheel_act] = om
        if self.rear_wheel_act.size:
            self.data.ctrl[self.rear_wheel_act] = om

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

    @property
    def time(self) -> float:
        """Simulated seconds since the world was built."""
        return float(self.data.time)


def build_world(cfg: GameConfig, sim: SimConfig | None, obstacles: np.ndarray, territory: np.ndarray,
                flags: np.ndarray, cells: np.ndarray, seed: int = 0,
                offscreen: tuple[int, int] = (1280, 1280)) -> World:
    """A :class:`World` for one map with the robots on ``cells`` (U, 2) (see :func:`world_xml`)."""
    return World(cfg, sim if sim is not None else SimConfig(), obstacles, territory, flags, cells, seed, offscreen)
