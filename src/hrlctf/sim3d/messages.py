"""The plain messages the 3D components exchange (thesis Figures 3.9-3.16).

Every component of the simulation talks to the others only through these frozen dataclasses, so the
next step can put each component in its own process behind ROS 2-compatible messaging: each message
converts to and from a plain dict of numbers and strings (:func:`to_dict` / :func:`from_dict`).

Flow::

    world (sensors) --GpsFix--> emulator --GameEvent / Disable--> controllers, planner
    planner --Waypoint--> controller --Ack--> planner
    controller --RobotStatus--> planner
    emulator --Outcome--> whoever runs the match
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

__all__ = [
    "GpsFix",
    "Waypoint",
    "Ack",
    "RobotStatus",
    "Disable",
    "GameEvent",
    "Fault",
    "Outcome",
    "MESSAGE_TYPES",
    "to_dict",
    "from_dict",
]


@dataclass(frozen=True, slots=True)
class GpsFix:
    """A GPS fix of one robot: WGS-84 latitude/longitude (degrees) and height (m) above the field."""

    robot: str
    t: float  #: simulation time (s)
    lat: float
    lon: float
    alt: float


@dataclass(frozen=True, slots=True)
class Waypoint:
    """Drive / fly to world ``(x, y)`` (m) at height ``z`` (m; 0 for ground robots).

    ``seq`` numbers the waypoints of one robot; ``cell`` is the grid cell the planner means.
    """

    robot: str
    seq: int
    x: float
    y: float
    z: float
    cell: tuple[int, int]
    t: float  #: simulation time (s) it was sent


@dataclass(frozen=True, slots=True)
class Ack:
    """A controller's answer to a :class:`Waypoint`: accepted, or rejected with the reason.

    ``x, y, z`` echo the target as the controller received it, so the planner can tell a corrupted message
    (e.g. a bit error on the radio link) from a good one.
    """

    robot: str
    seq: int
    accepted: bool
    reason: str = ""
    x: float = float("nan")
    y: float = float("nan")
    z: float = float("nan")


@dataclass(frozen=True, slots=True)
class RobotStatus:
    """What a robot controller reports: where it is, and how its current waypoint goes."""

    robot: str
    t: float
    x: float
    y: float
    z: float
    yaw: float  #: radians, counter-clockwise from east
    seq: int  #: the waypoint being followed (-1: none yet)
    reached: bool
    stalled: bool
    enabled: bool
    odometry: float  #: distance driven (m) from the wheel encoders; flown distance for UAVs


@dataclass(frozen=True, slots=True)
class Disable:
    """The emulator tells a controller to stop its robot for good (the unit died in the game)."""

    robot: str
    t: float
    reason: str


@dataclass(frozen=True, slots=True)
class GameEvent:
    """Something that happened in the game.

    ``kind``: ``"cell"`` (a robot was localised onto a new cell), ``"kill"`` (a robot died; ``detail``
    names the enemies in range), ``"capture"`` (a robot took a flag), ``"end"`` (the game ended;
    ``detail`` gives the winner and the reason).
    """

    t: float
    kind: Literal["cell", "kill", "capture", "end"]
    robot: str = ""
    cell: tuple[int, int] = (-1, -1)
    detail: str = ""


@dataclass(frozen=True, slots=True)
class Fault:
    """A problem the planner noticed while monitoring the robots.

    ``kind``: ``"rejected"`` (a controller refused a waypoint), ``"corrupt"`` (the acknowledged target differs
    from the one sent: the waypoint is sent again), ``"timeout"`` (a waypoint was not reached within the
    decision timeout), ``"stalled"`` (no progress for ``stall_time``), ``"unacked"`` (a waypoint sent
    ``max_retries`` times was never answered), ``"silent"`` (no status for ``status_timeout``), ``"link"`` (a
    robot heard nothing from the base for ``link_timeout`` and holds; raised by its controller).
    """

    t: float
    robot: str
    kind: Literal["rejected", "corrupt", "timeout", "stalled", "unacked", "silent", "link"]
    detail: str = ""


@dataclass(frozen=True, slots=True)
class Outcome:
    """How a 3D match ended: ``winner`` 0 blue, 1 red, 2 draw; ``reason`` as in the 2D game."""

    winner: int
    reason: str  #: "capture", "elimination" or "time limit"
    decisions: int  #: decisions taken (steps of the 2D game)
    sim_time: float  #: simulated seconds
    wall_time: float  #: seconds it took
    kills: tuple[int, int]  #: enemy units killed by blue and by red
    ground_left: tuple[int, int]  #: alive ground units of blue and red at the end
    faults: int = 0
    events: tuple[GameEvent, ...] = field(default=(), repr=False)

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_time / self.wall_time if self.wall_time > 0 else float("inf")


#: Message classes by name, for :func:`from_dict`.
MESSAGE_TYPES: dict[str, type] = {
    c.__name__: c for c in (GpsFix, Waypoint, Ack, RobotStatus, Disable, GameEvent, Fault, Outcome)
}


def to_dict(msg: Any) -> dict[str, Any]:
    """A message as a plain dict with its type under ``"type"`` (tuples become lists)."""
    if type(msg).__name__ not in MESSAGE_TYPES or not dataclasses.is_dataclass(msg):
        raise TypeError(f"{msg!r} is not a message; expected one of {', '.join(MESSAGE_TYPES)}")

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return to_dict(v)
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v

    out = {f.name: conv(getattr(msg, f.name)) for f in dataclasses.fields(msg)}
    out["type"] = type(msg).__name__
    return out


def from_dict(data: dict[str, Any]) -> Any:
    """The message :func:`to_dict` made (``ValueError`` naming the type or field that is wrong)."""
    name = data.get("type") if isinstance(data, dict) else None
    if name not in MESSAGE_TYPES:
        raise ValueError(f"message type {name!r} is not allowed; expected one of {', '.join(MESSAGE_TYPES)}")
    cls = MESSAGE_TYPES[name]
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names - {"type"}
    if unknown:
        raise ValueError(f"{name} has no field {sorted(unknown)[0]!r}; fields: {', '.join(sorted(names))}")
    kw: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        v = data[f.name]
        if f.name == "events":
            v = tuple(from_dict(e) for e in v)
        elif isinstance(v, list):
            v = tuple(v)
        kw[f.name] = v
    try:
        return cls(**kw)
    except TypeError as e:
        raise ValueError(f"{name}: {e}") from None
