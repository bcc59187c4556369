"""The node graph's topics: names, message types and QoS, in one place (thesis Figures 3.9-3.16).

Per robot ``/<robot>/...``; the game's ``/ctf/...``; the simulation clock ``/clock``. :func:`robot_topic` and
:data:`GAME` give the (name, type, QoS) of each; the nodes and the tools (``hrlctf topics``, the recorder)
take them from here.
"""

from __future__ import annotations

from typing import NamedTuple

from .bus import EVENTS, LATCHED, RELIABLE, SENSOR, QoS

__all__ = ["Topic", "ROBOT", "GAME", "CLOCK", "robot_topic", "graph_topics"]


class Topic(NamedTuple):
    """A topic's name, message type (``pkg/msg/Type``) and QoS."""

    name: str
    type: str
    qos: QoS


#: Per-robot topics: suffix -> (type, QoS). ``sensors`` and the commands flow between the physics and a controller
#: that runs apart from it; ``cmd_wheels`` only for ground robots, ``cmd_thrust`` only for UAVs.
ROBOT: dict[str, tuple[str, QoS]] = {
    "gps/fix": ("sensor_msgs/msg/NavSatFix", SENSOR),
    "sensors": ("hrlctf_msgs/msg/RobotSensors", SENSOR),
    "cmd_wheels": ("hrlctf_msgs/msg/WheelCommand", SENSOR),
    "cmd_thrust": ("hrlctf_msgs/msg/ThrustSetpoint", SENSOR),
    "waypoint": ("hrlctf_msgs/msg/Waypoint", RELIABLE),
    "waypoint_ack": ("hrlctf_msgs/msg/WaypointAck", RELIABLE),
    "status": ("hrlctf_msgs/msg/RobotStatus", LATCHED),
    "disable": ("hrlctf_msgs/msg/Disable", LATCHED),
    "heartbeat": ("hrlctf_msgs/msg/Heartbeat", SENSOR),
}

#: The game's topics.
GAME: dict[str, Topic] = {t.name: t for t in (
    Topic("/ctf/map", "hrlctf_msgs/msg/FieldMap", LATCHED),
    Topic("/ctf/state", "hrlctf_msgs/msg/GameSnapshot", LATCHED),
    Topic("/ctf/events", "hrlctf_msgs/msg/GameEvent", EVENTS),
    Topic("/ctf/faults", "hrlctf_msgs/msg/Fault", EVENTS),
    Topic("/ctf/decision/close", "hrlctf_msgs/msg/DecisionClose", RELIABLE),
    Topic("/ctf/decision/result", "hrlctf_msgs/msg/DecisionResult", LATCHED),
    Topic("/ctf/outcome", "hrlctf_msgs/msg/Outcome", LATCHED),
    Topic("/ctf/nodes", "hrlctf_msgs/msg/NodeStatus", RELIABLE),
)}

#: The simulation clock (ROS 2 ``use_sim_time``).
CLOCK = Topic("/clock", "rosgraph_msgs/msg/Clock", QoS(reliable=False, depth=1))


def robot_topic(robot: str, suffix: str) -> Topic:
    """The topic ``/<robot>/<suffix>`` with its type and QoS."""
    if suffix not in ROBOT:
        raise KeyError(f"no robot topic {suffix!r}; known: {', '.join(ROBOT)}")
    t, q = ROBOT[suffix]
    return Topic(f"/{robot}/{suffix}", t, q)


def graph_topics(robots: list[str], air: list[bool]) -> list[Topic]:
    """Every topic of a match with these robots (``air``: which are UAVs)."""
    out = [CLOCK, *GAME.values()]
    for name, is_air in zip(robots, air, strict=True):
        for suffix in ROBOT:
            if suffix == ("cmd_wheels" if is_air else "cmd_thrust"):
                continue
            out.append(robot_topic(name, suffix))
    return out
