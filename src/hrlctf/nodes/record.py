"""Recording a graph's traffic to MCAP, as ROS 2 bags record it: ``ros2msg`` schemas and CDR payloads.

:class:`McapRecorder` writes every message it is given on its topic's channel, with the message's own stamp as
the log time (the simulation clock; the recorder's last time for messages without a header). It can take the
traffic of an in-process bus (:meth:`McapRecorder.attach`: every publication, the retained ones first) or
subscribe to a list of topics on any bus. The file is written beside its final name and renamed when the
recorder closes, so a file at the path is always complete. ROS 2 tools (``ros2 bag info``, Foxglove), rosbags'
reader and ``mcap_ros2`` read it. Needs ``mcap`` and ``cyclonedds`` (``pip install 'hrlctf[nodes]'``).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from ..atomic_file import atomic_file
from .bus import Bus, InprocBus
from .dds_types import serialize
from .interfaces import definition_text, spec, type_name
from .node import ns_of
from .topics import Topic

__all__ = ["McapRecorder", "ros2msg_schema"]

_SEPARATOR = "=" * 80
#: the least history depth of the recorder's readers
READER_DEPTH = 100


def ros2msg_schema(name: str) -> str:
    """The ``ros2msg`` schema of type ``name``: its ``.msg`` text, then each type it uses (``MSG: pkg/Type``)."""
    root = type_name(name)
    parts = [definition_text(root).rstrip("\n")]
    seen = {root}
    todo = [root]
    while todo:
        for f in spec(todo.pop(0)).fields:
            if f.primitive or f.base in seen:
                continue
            seen.add(f.base)
            todo.append(f.base)
            pkg, _, t = f.base.split("/")
            parts.append(f"{_SEPARATOR}\nMSG: {pkg}/{t}\n{definition_text(f.base).rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


class McapRecorder:
    """Writes messages to the MCAP file ``path`` (see the module docstring); use as a context manager or
    :meth:`close` it."""

    def __init__(self, path: str | Path):
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self._cm = atomic_file(self.path, "wb", suffix=".mcap.part")
        self._file = self._cm.__enter__()
        self._writer = Writer(self._file, compression=CompressionType.NONE)
        self._writer.start(profile="ros2", library="hrlctf")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._t = 0
        self.messages = 0
        self.closed = False

    def _channel(self, topic: str, msgtype: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self._schemas.get(msgtype)
            if sid is None:
                sid = self._schemas[msgtype] = self._writer.register_schema(
                    name=msgtype, encoding="ros2msg", data=ros2msg_schema(msgtype).encode())
            ch = self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=sid)
        return ch

    def write(self, topic: str, msg: Any) -> None:
        """Record ``msg`` on ``topic``."""
        h = getattr(msg, "header", None)
        if h is not None:
            self._t = max(self._t, ns_of(h.stamp))
        elif hasattr(msg, "clock"):
            self._t = max(self._t, ns_of(msg.clock))
        ch = self._channel(topic, type(msg).__msgtype__)
        self._writer.add_message(ch, log_time=self._t, data=serialize(msg), publish_time=self._t,
                                 sequence=self.messages)
        self.messages += 1

    def attach(self, bus: InprocBus) -> None:
        """Record everything published on the in-process ``bus`` from now on, and what it retains already."""
        for topic, msgs in bus._retained.items():
            for m in msgs:
                self.write(topic, m)
        bus.tap(self.write)

    def subscribe(self, bus: Bus, topics: list[Topic]) -> None:
        """Record ``topics`` of ``bus`` (e.g. a DDS bus of the lockstep graph). Its readers keep at least
        :data:`READER_DEPTH` samples, so a recorder that reads a little late loses none of a latched topic's
        (depth 1) quick successive samples: a snapshot published just before the next one is recorded too."""
        for t in topics:
            qos = t.qos if t.qos.depth >= READER_DEPTH else replace(t.qos, depth=READER_DEPTH)
            bus.subscribe(t.name, t.type, qos, lambda m, name=t.name: self.write(name, m))

    def close(self) -> None:
        """Finish the file and move it to its path."""
        if not self.closed:
            self.closed = True
            self._writer.finish()
            self._cm.__exit__(None, None, None)

    def abort(self) -> None:
        """Drop the partial file (the path keeps what it had)."""
        if not self.closed:
            self.closed = True
            try:
                raise RuntimeError("recording aborted")
            except RuntimeError as e:
                self._cm.__exit__(type(e), e, e.__traceback__)

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, et: Any, ev: Any, tb: Any) -> None:
        if et is None:
            self.close()
        else:
            self.abort()
