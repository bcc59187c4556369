"""Between the simulation's own objects and the wire messages: time stamps, GPS fixes, waypoints and their
acknowledgements, status, Disable, events, faults, the outcome, and the game state as a static
:class:`FieldMap` plus dynamic :class:`GameSnapshot` s (which rebuild it exactly, random stream included).

Time on the wire is the ROS 2 stamp of an integer number of nanoseconds; :func:`seconds` of a stamp is that
integer divided by 1e9, so every node, in any process, gets the same float for the same instant.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from ..game.state import GameState, StepResult, UnitLayout
from ..nodes.interfaces import msg_type
from ..nodes.node import BadMessage, ns_of, time_msg
from .messages import Ack, Disable, Fault, GameEvent, GpsFix, Outcome, RobotStatus, Waypoint
from .world import FieldGrid

__all__ = [
    "stamp", "seconds", "header", "fix_msg", "fix_msgs", "fix_of", "waypoint_msg", "waypoint_of", "ack_msg", "ack_of",
    "status_msg", "status_of", "disable_msg", "disable_of", "event_msg", "event_of", "fault_msg", "fault_of",
    "outcome_msg", "field_map", "snapshot", "apply_snapshot", "mirror_state", "result_msg", "result_of",
]

_Header = msg_type("std_msgs/msg/Header")
_NavSatFix = msg_type("sensor_msgs/msg/NavSatFix")
_NavSatStatus = msg_type("sensor_msgs/msg/NavSatStatus")
_Waypoint = msg_type("hrlctf_msgs/msg/Waypoint")
_WaypointAck = msg_type("hrlctf_msgs/msg/WaypointAck")
_RobotStatus = msg_type("hrlctf_msgs/msg/RobotStatus")
_Disable = msg_type("hrlctf_msgs/msg/Disable")
_GameEvent = msg_type("hrlctf_msgs/msg/GameEvent")
_Fault = msg_type("hrlctf_msgs/msg/Fault")
_Outcome = msg_type("hrlctf_msgs/msg/Outcome")
_FieldMap = msg_type("hrlctf_msgs/msg/FieldMap")
_GameSnapshot = msg_type("hrlctf_msgs/msg/GameSnapshot")
_DecisionResult = msg_type("hrlctf_msgs/msg/DecisionResult")


def stamp(t: float) -> Any:
    """The ROS 2 ``builtin_interfaces/Time`` of ``t`` seconds (rounded to the nanosecond)."""
    return time_msg(round(t * 1e9))


def seconds(st: Any) -> float:
    """The seconds of stamp ``st`` (exactly ``ns / 1e9``)."""
    return ns_of(st) / 1e9


def header(t: float, frame: str = "field") -> Any:
    """A ``std_msgs/Header`` stamped ``t`` in frame ``frame``."""
    return _Header(stamp=stamp(t), frame_id=frame)


# ---------------------------------------------------------------------------------------------- robots
def fix_msg(f: GpsFix, noise: float = 0.0) -> Any:
    """A ``sensor_msgs/NavSatFix`` of ``f`` (``header.frame_id``: the robot; ``altitude``: height above the
    field; the covariance: ``noise`` squared on the horizontal axes)."""
    var = float(noise) ** 2
    return _NavSatFix(header=header(f.t, f.robot), status=_NavSatStatus(status=0, service=1),
                      latitude=f.lat, longitude=f.lon, altitude=f.alt,
                      position_covariance=[var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, 0.0],
                      position_covariance_type=1 if noise > 0 else 0)


def fix_msgs(fixes: list[GpsFix], noise: float = 0.0) -> list[Any]:
    """:func:`fix_msg` of each of ``fixes`` (one tick's): their stamp, status and covariance are shared objects
    (messages are never changed once sent)."""
    if not fixes:
        return []
    first = fix_msg(fixes[0], noise)
    st, status, cov, ctype = first.header.stamp, first.status, first.position_covariance, first.position_covariance_type
    out = [first]
    for f in fixes[1:]:
        ts = st if f.t == fixes[0].t else stamp(f.t)
        out.append(_NavSatFix(header=_Header(stamp=ts, frame_id=f.robot), status=status, latitude=f.lat,
                              longitude=f.lon, altitude=f.alt, position_covariance=cov,
                              position_covariance_type=ctype))
    return out


def fix_of(m: Any) -> GpsFix:
    return GpsFix(m.header.frame_id, seconds(m.header.stamp), m.latitude, m.longitude, m.altitude)


def waypoint_msg(wp: Waypoint, epoch: int = 0) -> Any:
    return _Waypoint(header=header(wp.t), robot=wp.robot, epoch=epoch, seq=wp.seq, x=wp.x, y=wp.y, z=wp.z,
                     row=wp.cell[0], col=wp.cell[1])


def waypoint_of(m: Any) -> Waypoint:
    return Waypoint(m.robot, m.seq, m.x, m.y, m.z, (m.row, m.col), seconds(m.header.stamp))


def ack_msg(a: Ack, t: float, epoch: int = 0) -> Any:
    return _WaypointAck(header=header(t), robot=a.robot, epoch=epoch, seq=a.seq, accepted=a.accepted,
                        reason=a.reason, x=a.x, y=a.y, z=a.z)


def ack_of(m: Any) -> Ack:
    return Ack(m.robot, m.seq, m.accepted, m.reason, m.x, m.y, m.z)


def status_msg(s: RobotStatus, epoch: int = 0) -> Any:
    return _RobotStatus(header=header(s.t), robot=s.robot, x=s.x, y=s.y, z=s.z, yaw=s.yaw, epoch=epoch, seq=s.seq,
                        reached=s.reached, stalled=s.stalled, enabled=s.enabled, odometry=s.odometry)


def status_of(m: Any) -> RobotStatus:
    return RobotStatus(m.robot, seconds(m.header.stamp), m.x, m.y, m.z, m.yaw, m.seq, m.reached, m.stalled,
                       m.enabled, m.odometry)


def disable_msg(d: Disable) -> Any:
    return _Disable(header=header(d.t), robot=d.robot, reason=d.reason)


def disable_of(m: Any) -> Disable:
    return Disable(m.robot, seconds(m.header.stamp), m.reason)


# ---------------------------------------------------------------------------------------------- the game
def event_msg(e: GameEvent) -> Any:
    return _GameEvent(header=header(e.t), kind=e.kind, robot=e.robot, row=e.cell[0], col=e.cell[1], detail=e.detail)


def event_of(m: Any) -> GameEvent:
    return GameEvent(seconds(m.header.stamp), m.kind, m.robot, (m.row, m.col), m.detail)


def fault_msg(f: Fault) -> Any:
    return _Fault(header=header(f.t), robot=f.robot, kind=f.kind, detail=f.detail)


def fault_of(m: Any) -> Fault:
    return Fault(seconds(m.header.stamp), m.robot, m.kind, m.detail)


def outcome_msg(o: Outcome) -> Any:
    return _Outcome(header=header(o.sim_time), winner=o.winner, reason=o.reason, decisions=o.decisions,
                    sim_time=o.sim_time, wall_time=o.wall_time, kills=list(o.kills), ground_left=list(o.ground_left),
                    faults=o.faults, events=len(o.events))


def field_map(state: GameState, grid: FieldGrid, names: list[str], t: float = 0.0) -> Any:
    """The static part of game 0 of ``state``: the map, the field geometry and the units."""
    s = grid.sim
    lay = state.layout
    return _FieldMap(
        header=header(t), height=grid.height, width=grid.width, cell_size=s.cell_size, origin_x=s.origin_x,
        origin_y=s.origin_y, lat0=s.lat0, lon0=s.lon0, map_id=int(state.map_id[0]),
        obstacles=state.obstacles[0].reshape(-1).copy(), territory=state.territory[0].reshape(-1).copy(),
        flags=state.flags[0].reshape(-1).copy(), robots=list(names), team=lay.team.copy(), is_air=lay.is_air.copy(),
        speed=state.speed[0].copy(), period=state.period[0].copy(), strength=state.strength[0].copy(),
        strength_bias=state.strength_bias[0].copy(), vision=state.vision[0].copy(),
        attack_range=state.attack_range[0].copy())


def snapshot(state: GameState, decision: int, t: float) -> Any:
    """The dynamic part of game 0 of ``state`` (copies: a retained snapshot keeps its values)."""
    return _GameSnapshot(header=header(t), decision=decision, t=int(state.t[0]), pos=state.pos[0].reshape(-1).copy(),
                         alive=state.alive[0].copy(), done=bool(state.done[0]), winner=int(state.winner[0]),
                         reason=int(state.reason[0]), rng=int(state.rng[0]), episode=int(state.episode[0]))


#: the fields of a ``GameSnapshot`` that hold the referee's state (all but its stamp)
SNAPSHOT_STATE = ("decision", "t", "pos", "alive", "done", "winner", "reason", "rng", "episode")


def snapshot_digest(m: Any) -> str:
    """A short digest of a ``GameSnapshot``'s state (:data:`SNAPSHOT_STATE`): snapshots of one state have one
    digest, whatever their stamps and whether built here or read back from a recording."""
    return hashlib.sha256(repr([np.asarray(getattr(m, f)).tolist() for f in SNAPSHOT_STATE]).encode()).hexdigest()[:16]


def mirror_state(fm: Any) -> GameState:
    """A one-game :class:`GameState` from a :class:`FieldMap` (dynamic fields zero until a snapshot)."""
    h, w = int(fm.height), int(fm.width)
    team = np.asarray(fm.team, np.int8)
    air = np.asarray(fm.is_air, np.bool_)
    u = team.size
    for name in ("robots", "is_air", "speed", "period", "strength", "strength_bias", "vision", "attack_range"):
        if len(getattr(fm, name)) != u:
            raise BadMessage(f"FieldMap.{name} has {len(getattr(fm, name))} entries; expected {u} (one per unit)")
    for name in ("obstacles", "territory"):
        if len(getattr(fm, name)) != h * w:
            raise BadMessage(f"FieldMap.{name} has {len(getattr(fm, name))} cells; expected {h} x {w} = {h * w}")
    lay = UnitLayout(team=team, is_air=air, n_ground=tuple(int(((team == t) & ~air).sum()) for t in (0, 1)),
                     n_air=tuple(int(((team == t) & air).sum()) for t in (0, 1)))

    def per_unit(name: str, dtype: Any) -> np.ndarray:
        return np.asarray(getattr(fm, name), dtype).reshape(1, u).copy()

    return GameState(
        layout=lay, obstacles=np.asarray(fm.obstacles, np.uint8).reshape(1, h, w).copy(),
        territory=np.asarray(fm.territory, np.int8).reshape(1, h, w).copy(),
        flags=np.asarray(fm.flags, np.int16).reshape(1, 2, 2).copy(), map_id=np.array([fm.map_id], np.int32),
        pos=np.zeros((1, u, 2), np.int16), alive=np.zeros((1, u), np.bool_), speed=per_unit("speed", np.int8),
        period=per_unit("period", np.int8), strength=per_unit("strength", np.float32),
        strength_bias=per_unit("strength_bias", np.float32), vision=per_unit("vision", np.float32),
        attack_range=per_unit("attack_range", np.float32), t=np.zeros(1, np.int32), done=np.zeros(1, np.bool_),
        winner=np.full(1, -1, np.int8), reason=np.zeros(1, np.int8), rng=np.zeros(1, np.uint64),
        episode=np.zeros(1, np.int64))


def apply_snapshot(state: GameState, m: Any) -> None:
    """Write snapshot ``m`` into the one-game ``state`` in place (``ValueError`` if it does not fit)."""
    u = state.layout.n_units
    if len(m.pos) != 2 * u or len(m.alive) != u:
        raise BadMessage(f"GameSnapshot has {len(m.pos)} positions and {len(m.alive)} alive flags; expected "
                         f"{2 * u} and {u} for {u} units")
    state.pos[0] = np.asarray(m.pos, np.int16).reshape(u, 2)
    state.alive[0] = np.asarray(m.alive, np.bool_)
    state.t[0], state.done[0], state.winner[0], state.reason[0] = m.t, m.done, m.winner, m.reason
    state.rng[0], state.episode[0] = np.uint64(m.rng), m.episode


def result_msg(r: StepResult, decision: int, t_steps: int, t: float) -> Any:
    """The :class:`DecisionResult` of game 0 of ``r`` (``t_steps``: steps played after it)."""
    return _DecisionResult(header=header(t), decision=decision, team_reward=r.team_reward[0].copy(),
                           agent_reward=r.agent_reward[0].copy(), died=r.died[0].copy(), killers=r.killers[0].copy(),
                           captured_by=r.captured_by[0].copy(), terminated=bool(r.terminated[0]),
                           truncated=bool(r.truncated[0]), t=t_steps)


def result_of(m: Any) -> StepResult:
    """The one-game :class:`StepResult` of a :class:`DecisionResult`."""
    return StepResult(team_reward=np.asarray(m.team_reward, np.float32).reshape(1, 2),
                      agent_reward=np.asarray(m.agent_reward, np.float32).reshape(1, -1),
                      died=np.asarray(m.died, np.bool_).reshape(1, -1),
                      killers=np.asarray(m.killers, np.uint64).reshape(1, -1),
                      captured_by=np.asarray(m.captured_by, np.int16).reshape(1, 2),
                      terminated=np.array([m.terminated], np.bool_), truncated=np.array([m.truncated], np.bool_))
