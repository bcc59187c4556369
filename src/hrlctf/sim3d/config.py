"""Settings of the 3D simulation (:class:`SimConfig`), validated like the game config.

Every field has a unit in its name or its docstring; :meth:`SimConfig.validate` (run on construction)
raises :class:`~hrlctf.game.config.ConfigError` naming the first bad field and the allowed values, and
``key=value`` overrides work through :func:`hrlctf.game.config.apply_overrides`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from ..game.config import ConfigError, apply_overrides, check_types, require
from ..nodes.links import LinkConfig

__all__ = ["SimConfig", "sim_config", "GROUND_ROBOT_WIDTH", "MIN_CELL_SIZE"]

#: Width (m) of a ground robot across its wheels; a cell must be wider than this with some room to spare.
GROUND_ROBOT_WIDTH = 0.40
#: The smallest cell (m) a ground robot can turn in and pass a neighbour in.
MIN_CELL_SIZE = 0.6


def _check(cond: bool, name: str, allowed: str, value: Any) -> None:
    require(cond, f"sim.{name}", allowed, value)


@dataclass(frozen=True)
class SimConfig:
    """Physics, robots, sensors and timing of the 3D CTF world.

    Geometry: grid cell ``(row, col)`` has its centre at world ``x = origin_x + (col + 0.5) * cell_size``
    (east) and ``y = origin_y + (H - row - 0.5) * cell_size`` (north), so row 0 (the top of the 2D map)
    is the northern edge. World ``(0, 0)`` is the geodetic point ``(lat0, lon0)``; GPS fixes are
    latitude/longitude around it (equirectangular projection, fine over a field).

    Timing: physics runs at ``physics_dt``; the ground waypoint followers at ``ground_rate_hz``, the UAV
    attitude loop at ``uav_rate_hz`` (its position loop at ``uav_position_rate_hz``), GPS at
    ``gps_rate_hz`` (the emulator localises every fix), the planner's checks at ``planner_rate_hz``.

    Links: the planner sends a waypoint again (the same number) when no acknowledgement came within
    ``ack_timeout`` s, at most ``max_retries`` times, then reports it unacknowledged. The base sends each robot a
    heartbeat at ``heartbeat_rate_hz``; a robot that hears nothing from the base for ``link_timeout`` s holds its
    position until the next waypoint. ``links`` models the radio (:class:`~hrlctf.nodes.links.LinkConfig`: loss,
    delay, jitter, duplicates, bit errors).

    Noise: with ``gps_noise > 0`` the controllers filter the GPS (``gps_filter``) and the emulator localises the
    median of each robot's last three fixes, so a fix far off does not move a robot to another cell.

    Game mapping: one decision of the planner is one step of the 2D game. The next decision is due when
    every alive robot has reached its waypoint, or after ``decision_timeout`` s (robots that did not
    arrive are flagged). ``interaction = "change"`` runs the game's combat and capture every time a
    robot's cell changes (the thesis's emulator) and once at the end of a decision in which no cell
    changed (so robots standing next to each other still fight); ``"decision"`` runs it once per
    decision, after all moves, as the 2D engine does.
    """

    cell_size: float = 1.0  #: metres per grid cell
    origin_x: float = 0.0  #: world x (m, east) of the field's west edge
    origin_y: float = 0.0  #: world y (m, north) of the field's south edge
    lat0: float = 40.0632  #: latitude (degrees) of world (0, 0)
    lon0: float = -88.2000  #: longitude (degrees) of world (0, 0)
    obstacle_height: float = 0.6  #: metres
    physics_dt: float = 0.005  #: seconds per physics step
    ground_drive: Literal["differential", "skid"] = "differential"  #: two wheels + casters, or four-wheeled skid steer
    ground_max_speed: float = 1.0  #: m/s
    ground_max_turn: float = 2.5  #: rad/s
    ground_rate_hz: float = 20.0
    uav_altitude: float = 2.0  #: cruise height (m) above the ground
    uav_max_speed: float = 3.0  #: horizontal m/s
    uav_rate_hz: float = 100.0  #: attitude loop
    uav_position_rate_hz: float = 50.0  #: position loop
    gps_rate_hz: float = 10.0
    gps_noise: float = 0.0  #: standard deviation (m) of the horizontal GPS error
    gps_filter: float = 0.2  #: with a noisy GPS: weight of a new fix in the controllers' position estimate
    planner_rate_hz: float = 10.0
    waypoint_tolerance: float = 0.12  #: fraction of a cell: a waypoint is reached within this distance
    localisation_margin: float = 0.1  #: fraction of a cell a fix must lie inside a new cell to enter it
    decision_timeout: float = 12.0  #: seconds the planner waits for all robots before the next decision
    stall_time: float = 2.0  #: seconds without progress before a robot is reported stalled
    interaction: Literal["change", "decision"] = "change"
    dead: Literal["ghost", "stop"] = "ghost"  #: ghost: a dead robot stops and no longer collides; stop: it stays solid
    ack_timeout: float = 0.25  #: seconds the planner waits for a waypoint's acknowledgement before sending it again
    max_retries: int = 5  #: times a waypoint is sent again before it is reported unacknowledged
    status_timeout: float = 1.0  #: seconds without a robot's status before it is reported silent (not waited for)
    heartbeat_rate_hz: float = 2.0  #: how often the base tells each robot it is there
    link_timeout: float = 2.0  #: seconds a robot hears nothing from the base before it holds its position
    links: LinkConfig = field(default_factory=LinkConfig)  #: the radio between base and robots (perfect by default)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check every field; raise :class:`ConfigError` naming the first bad one (as ``sim.<field>``)."""
        check_types(self, "sim")
        _check(MIN_CELL_SIZE <= self.cell_size <= 50.0, "cell_size",
               f"a number of metres in {MIN_CELL_SIZE}..50 (a ground robot is {GROUND_ROBOT_WIDTH} m wide)",
               self.cell_size)
        for name in ("origin_x", "origin_y"):
            _check(abs(getattr(self, name)) <= 1e5, name, "a number of metres with |x| <= 100000", getattr(self, name))
        _check(-80.0 <= self.lat0 <= 80.0, "lat0", "a latitude in -80..80 degrees", self.lat0)
        _check(-180.0 <= self.lon0 <= 180.0, "lon0", "a longitude in -180..180 degrees", self.lon0)
        _check(0.05 <= self.obstacle_height <= 10.0, "obstacle_height", "a number of metres in 0.05..10",
               self.obstacle_height)
        _check(0.0005 <= self.physics_dt <= 0.01, "physics_dt", "a number of seconds in 0.0005..0.01",
               self.physics_dt)
        _check(0.1 <= self.ground_max_speed <= 5.0, "ground_max_speed", "a speed in 0.1..5 m/s", self.ground_max_speed)
        _check(0.3 <= self.ground_max_turn <= 10.0, "ground_max_turn", "a turn rate in 0.3..10 rad/s",
               self.ground_max_turn)
        _check(self.obstacle_height + 0.5 <= self.uav_altitude <= 50.0, "uav_altitude",
               f"a height in {self.obstacle_height + 0.5:g}..50 m (at least 0.5 m above the obstacles)",
               self.uav_altitude)
        _check(0.2 <= self.uav_max_speed <= 10.0, "uav_max_speed", "a speed in 0.2..10 m/s", self.uav_max_speed)
        rate = 1.0 / self.physics_dt
        for name in ("ground_rate_hz", "uav_rate_hz", "uav_position_rate_hz", "gps_rate_hz", "planner_rate_hz"):
            v = getattr(self, name)
            _check(0.5 <= v <= rate, name, f"a rate in 0.5..{rate:g} Hz (at most the physics rate 1/physics_dt)", v)
        _check(self.uav_rate_hz >= 50.0, "uav_rate_hz", "at least 50 Hz (the attitude loop needs it)",
               self.uav_rate_hz)
        _check(0.0 <= self.gps_noise <= 0.3 * self.cell_size, "gps_noise",
               f"a standard deviation in 0..{0.3 * self.cell_size:g} m (0.3 cells)", self.gps_noise)
        _check(0.01 <= self.gps_filter <= 1.0, "gps_filter", "a weight in 0.01..1 (1: use the raw fixes)",
               self.gps_filter)
        _check(0.02 <= self.waypoint_tolerance <= 0.3, "waypoint_tolerance", "a fraction of a cell in 0.02..0.3",
               self.waypoint_tolerance)
        _check(0.0 <= self.localisation_margin <= 0.3, "localisation_margin", "a fraction of a cell in 0..0.3",
               self.localisation_margin)
        _check(1.0 <= self.decision_timeout <= 600.0, "decision_timeout", "a number of seconds in 1..600",
               self.decision_timeout)
        _check(0.2 <= self.stall_time <= self.decision_timeout, "stall_time",
               f"a number of seconds in 0.2..decision_timeout ({self.decision_timeout:g})", self.stall_time)
        _check(0.01 <= self.ack_timeout <= self.decision_timeout, "ack_timeout",
               f"a number of seconds in 0.01..decision_timeout ({self.decision_timeout:g})", self.ack_timeout)
        _check(0 <= self.max_retries <= 100, "max_retries", "an integer in 0..100", self.max_retries)
        _check(0.5 <= self.status_timeout <= self.decision_timeout, "status_timeout",
               f"a number of seconds in 0.5..decision_timeout ({self.decision_timeout:g}); a controller reports "
               "every 0.25 s", self.status_timeout)
        _check(0.5 <= self.heartbeat_rate_hz <= self.planner_rate_hz, "heartbeat_rate_hz",
               f"a rate in 0.5..planner_rate_hz ({self.planner_rate_hz:g} Hz)", self.heartbeat_rate_hz)
        _check(2.0 / self.heartbeat_rate_hz <= self.link_timeout <= 60.0, "link_timeout",
               f"a number of seconds in {2.0 / self.heartbeat_rate_hz:g}..60 (at least two heartbeat periods)",
               self.link_timeout)

    def replace(self, **changes: Any) -> SimConfig:
        """A validated copy with fields replaced."""
        return dataclasses.replace(self, **changes)

    def period_steps(self, rate_hz: float) -> int:
        """Physics steps between two runs of a component at ``rate_hz`` (at least 1)."""
        return max(1, int(round(1.0 / (rate_hz * self.physics_dt))))

    def max_sim_time(self, max_steps: int) -> float:
        """The simulated seconds past which a match of ``max_steps`` decisions is a bug: every decision timing
        out, and a minute more."""
        return max_steps * self.decision_timeout + 60.0


def sim_config(overrides: list[str] | tuple[str, ...] = (), base: SimConfig | None = None) -> SimConfig:
    """``base`` (default :class:`SimConfig`) with ``key=value`` overrides (e.g. ``cell_size=2``); errors name the
    field as ``sim.<field>``."""
    base = base if base is not None else SimConfig()
    try:
        return apply_overrides(base, list(overrides))
    except ConfigError as e:
        msg = str(e)
        if msg.startswith("sim.") or msg.startswith("override"):
            raise
        if msg.startswith("unknown key '"):
            msg = "unknown key 'sim." + msg[len("unknown key '"):]
        else:
            msg = "sim." + msg
        raise ConfigError(msg) from None
