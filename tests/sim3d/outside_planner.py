"""An outside planner, as a robotics team would write one: plain cyclonedds, the ROS 2 type names and the
``.msg`` field order, nothing from hrlctf. It plays both teams of a match of ground robots: each decision it
sends every living blue robot one cell toward the red flag (red robots hold their cell), closes the decision once
every robot it moved has reached or stalled, and waits for the result. Like hrlctf's planner it sends each robot
a heartbeat twice a second (a robot that hears nothing from the base for 2 s holds its position). It prints one
JSON line per decision and one for the outcome. Run: ``python outside_planner.py DOMAIN SECONDS`` with
``CYCLONEDDS_URI`` set."""

import json
import sys
import time
from dataclasses import dataclass

from cyclonedds.core import Policy
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import (
    array,
    float32,
    float64,
    int8,
    int16,
    int32,
    int64,
    sequence,
    uint8,
    uint16,
    uint32,
    uint64,
)
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


def _t(name: str) -> str:
    return f"hrlctf_msgs::msg::dds_::{name}_"


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class FieldMap(IdlStruct, typename=_t("FieldMap")):
    header: Header
    height: uint16
    width: uint16
    cell_size: float64
    origin_x: float64
    origin_y: float64
    lat0: float64
    lon0: float64
    map_id: int32
    obstacles: sequence[uint8]
    territory: sequence[int8]
    flags: array[int16, 4]
    robots: sequence[str]
    team: sequence[int8]
    is_air: sequence[bool]
    speed: sequence[int8]
    period: sequence[int8]
    strength: sequence[float32]
    strength_bias: sequence[float32]
    vision: sequence[float32]
    attack_range: sequence[float32]


@dataclass
class GameSnapshot(IdlStruct, typename=_t("GameSnapshot")):
    header: Header
    decision: uint32
    t: int32
    pos: sequence[int16]
    alive: sequence[bool]
    done: bool
    winner: int8
    reason: int8
    rng: uint64
    episode: int64


@dataclass
class Waypoint(IdlStruct, typename=_t("Waypoint")):
    header: Header
    robot: str
    epoch: uint32
    seq: uint32
    x: float64
    y: float64
    z: float64
    row: int16
    col: int16


@dataclass
class Heartbeat(IdlStruct, typename=_t("Heartbeat")):
    header: Header
    robot: str
    epoch: uint32


@dataclass
class RobotStatus(IdlStruct, typename=_t("RobotStatus")):
    header: Header
    robot: str
    x: float64
    y: float64
    z: float64
    yaw: float64
    epoch: uint32
    seq: int64
    reached: bool
    stalled: bool
    enabled: bool
    odometry: float64


@dataclass
class DecisionClose(IdlStruct, typename=_t("DecisionClose")):
    header: Header
    decision: uint32


@dataclass
class DecisionResult(IdlStruct, typename=_t("DecisionResult")):
    header: Header
    decision: uint32
    team_reward: array[float32, 2]
    agent_reward: sequence[float32]
    died: sequence[bool]
    killers: sequence[uint64]
    captured_by: array[int16, 2]
    terminated: bool
    truncated: bool
    t: int32


@dataclass
class Outcome(IdlStruct, typename=_t("Outcome")):
    header: Header
    winner: int8
    reason: str
    decisions: uint32
    sim_time: float64
    wall_time: float64
    kills: array[int32, 2]
    ground_left: array[int32, 2]
    faults: uint32
    events: uint32


def far(a: tuple[int, int], b: tuple[int, int]) -> int:
    """Cells from ``a`` to ``b`` (Manhattan)."""
    return abs(a[0] - b[0]) + abs(a[1] - b[1])


def qos(latched: bool) -> Qos:
    """ROS 2's QoS on DDS: reliable, keep-last, XCDR1; transient-local for the latched topics."""
    return Qos(Policy.Reliability.Reliable(duration(seconds=1)),
               Policy.Durability.TransientLocal if latched else Policy.Durability.Volatile,
               Policy.History.KeepLast(1 if latched else 100), Policy.DataRepresentation(use_cdrv0_representation=True))


def main(domain: int, seconds: float) -> int:
    dp = DomainParticipant(domain)

    def reader(topic: str, cls: type, latched: bool) -> DataReader:
        return DataReader(dp, Topic(dp, "rt" + topic, cls), qos=qos(latched))

    def writer(topic: str, cls: type) -> DataWriter:
        return DataWriter(dp, Topic(dp, "rt" + topic, cls), qos=qos(False))

    end = time.monotonic() + seconds
    maps, snaps = reader("/ctf/map", FieldMap, True), reader("/ctf/state", GameSnapshot, True)
    results, outcomes = reader("/ctf/decision/result", DecisionResult, True), reader("/ctf/outcome", Outcome, True)
    close = writer("/ctf/decision/close", DecisionClose)
    fm = None
    while fm is None:
        fm = next(iter(maps.take(N=1)), None)
        if time.monotonic() > end:
            return 3
        time.sleep(0.01)
    h, w = int(fm.height), int(fm.width)
    names, team = list(fm.robots), list(fm.team)
    blocked = {(r, c) for r in range(h) for c in range(w) if fm.obstacles[r * w + c]}
    red_flag = (fm.flags[2], fm.flags[3])
    print(json.dumps({"robots": names}), flush=True)
    status = {n: reader(f"/{n}/status", RobotStatus, True) for n in names}
    waypoint = {n: writer(f"/{n}/waypoint", Waypoint) for n in names}
    heartbeat = {n: writer(f"/{n}/heartbeat", Heartbeat) for n in names}
    beat = 0.0
    for wr in [close, *waypoint.values()]:  # a volatile sample written before its reader matched is lost
        while wr.get_publication_matched_status().current_count == 0:
            if time.monotonic() > end:
                return 3
            time.sleep(0.01)
    seq = dict.fromkeys(names, 0)
    last_status: dict[str, RobotStatus] = {}
    snap, decision, moved, closed, result = None, 0, None, False, None
    while time.monotonic() < end:
        if time.monotonic() >= beat:
            beat = time.monotonic() + 0.5
            for n, wr in heartbeat.items():
                wr.write(Heartbeat(Header(fm.header.stamp if snap is None else snap.header.stamp, "base"), n, 0))
        for s in snaps.take(N=16):
            snap = s
        for n, r in status.items():
            for s in r.take(N=16):
                last_status[n] = s
        for r in results.take(N=16):
            if r.decision == decision:
                result = r
        outcome = next(iter(outcomes.take(N=1)), None)
        if closed and result is not None and (snap.decision > decision or outcome is not None):
            print(json.dumps({"decision": decision, "moved": {n: list(c) for n, c in moved.items()},
                              "t": result.t, "terminated": result.terminated, "truncated": result.truncated}),
                  flush=True)
            decision, moved, closed, result = decision + 1, None, False, None
        if outcome is not None:
            print(json.dumps({"outcome": True, "winner": outcome.winner, "reason": outcome.reason,
                              "decisions": outcome.decisions}), flush=True)
            return 0
        if snap is None or snap.done:
            time.sleep(0.005)
            continue
        if moved is None and snap.decision == decision:  # decide: blue one cell toward the red flag
            cells = [(int(snap.pos[2 * k]), int(snap.pos[2 * k + 1])) for k in range(len(names))]
            taken = set(cells)
            moved = {}
            for k, n in enumerate(names):
                if not snap.alive[k]:
                    continue
                r, c = cells[k]
                target = (r, c)
                if team[k] == 0:
                    options = [(r + dr, c + dc) for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1))]
                    options = [x for x in options if 0 <= x[0] < h and 0 <= x[1] < w and x not in blocked
                               and x not in taken]
                    best = min(options, default=target, key=lambda x: far(x, red_flag))
                    if far(best, red_flag) < far(target, red_flag):
                        target = best
                taken.add(target)
                seq[n] += 1
                x = fm.origin_x + (target[1] + 0.5) * fm.cell_size
                y = fm.origin_y + (h - target[0] - 0.5) * fm.cell_size
                waypoint[n].write(Waypoint(Header(snap.header.stamp, "field"), n, 0, seq[n], x, y, 0.0, *target))
                moved[n] = target
        elif moved is not None and not closed:  # close once every robot it moved has reached or stalled
            alive = {n for k, n in enumerate(names) if snap.alive[k]}
            if all(n in last_status and last_status[n].seq == seq[n] and (last_status[n].reached
                   or last_status[n].stalled) for n in moved if n in alive):
                close.write(DecisionClose(Header(last_status[names[0]].header.stamp, ""), decision))
                closed = True
        time.sleep(0.002)
    return 4


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]), float(sys.argv[2])))
