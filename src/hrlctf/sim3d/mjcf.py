"""The MJCF (MuJoCo XML) model of the CTF world for one 2D map: field, obstacles, flags, robots, sensors, cameras.

:func:`world_xml` writes the model that :class:`~hrlctf.sim3d.world.World` loads. Robots, in the unit order of
:class:`~hrlctf.game.state.UnitLayout` (blue ground, blue air, red ground, red air), are named ``blue_g0``,
``blue_a0``, ``red_g0``, ... (:func:`robot_names`):

* ground robots: rovers 0.44 m long and 0.40 m wide on a free joint, with wheel velocity actuators:
  differential drive (two driven wheels, a front and a rear ball caster; the default) or four-wheeled skid
  steer (``sim.ground_drive = "skid"``, like the thesis's field robots);
* UAVs: quadrotors (four rotors, each a thrust actuator with its reaction torque) that collide only
  with the ground, so they fly over obstacles and robots; each carries a downward camera ``<name>_cam``.

The field has a fixed ``overhead`` camera (north up, the 2D map's orientation) and an ``oblique`` one.
"""

from __future__ import annotations

import math

import numpy as np

from ..game.config import ConfigError, GameConfig
from ..game.maps import MapError
from ..game.state import UnitLayout
from .config import SimConfig

__all__ = ["TEAM_RGBA", "robot_names", "territory_rectangles", "world_xml"]

#: Robot colours of blue and red.
TEAM_RGBA = ((0.15, 0.35, 0.95, 1.0), (0.92, 0.18, 0.15, 1.0))
_TERRITORY_RGBA = ((0.42, 0.56, 0.92, 1.0), (0.92, 0.50, 0.44, 1.0), (0.62, 0.62, 0.62, 1.0))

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
