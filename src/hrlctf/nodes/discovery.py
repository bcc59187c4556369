"""What is on a DDS domain: every topic with a writer, by its ROS 2 name and type (``hrlctf topics``)."""

from __future__ import annotations

import re
import time

from .dds import DdsBus

__all__ = ["discover", "ros_type_name"]

_DDS_TYPE = re.compile(r"^(\w+)::msg::dds_::(\w+)_$")


def ros_type_name(dds_name: str) -> str:
    """``pkg::msg::dds_::Type_`` -> ``pkg/msg/Type`` (other names unchanged)."""
    m = _DDS_TYPE.match(dds_name)
    return f"{m[1]}/msg/{m[2]}" if m else dds_name


def discover(domain: int = 0, seconds: float = 2.0) -> list[tuple[str, str]]:
    """(topic, ROS 2 type) of every ROS 2 topic (``rt/...``) with a writer on ``domain``, seen within ``seconds``."""
    from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication

    bus = DdsBus(domain)
    reader = BuiltinDataReader(bus.participant, BuiltinTopicDcpsPublication)
    found: dict[str, str] = {}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for s in reader.take(N=256):
            name = getattr(s, "topic_name", None)
            if isinstance(name, str) and name.startswith("rt/"):
                found["/" + name[3:]] = ros_type_name(s.type_name)
        time.sleep(0.05)
    bus.close()
    return sorted(found.items())
