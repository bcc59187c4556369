"""A seeded model of the radio between the base and the robots, on the in-process bus (thesis §3.4.5, §3.5.4).

The base (planner, emulator) talks to each robot's controller over a link that loses, delays, duplicates,
reorders and corrupts messages. :class:`LinkModel` decides the fate of each message on a radio topic
(``/<robot>/{waypoint, waypoint_ack, status, disable, heartbeat}``), for each receiving subscription on its own:
lost, or delivered once or twice, each copy after the mean delay plus a uniform jitter (so copies and later
messages may overtake each other), and each copy with probability ``corrupt`` with one random bit of one of its
floating-point fields flipped; during an outage (``outages``) every message is lost. The fates come from one
seeded generator, so a match with the same seed and settings is the same match. The world's sensors
(``/<robot>/gps/fix``) and the game's topics are not on the radio.
"""

from __future__ import annotations

import dataclasses
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..game.config import check_types, require

__all__ = ["LinkConfig", "LinkModel", "RADIO_TOPICS", "check_spans", "on_radio"]

#: The per-robot topics the radio carries.
RADIO_TOPICS = ("waypoint", "waypoint_ack", "status", "disable", "heartbeat")


def check_spans(spans: tuple[tuple[float, ...], ...], name: str) -> None:
    """Check ``spans`` is a list of ``[start, seconds]`` pairs, each after the one before (``ConfigError`` naming
    ``name[i]``)."""
    end = 0.0
    for i, o in enumerate(spans):
        require(len(o) == 2 and o[0] >= end and o[1] > 0, f"{name}[{i}]",
                f"a pair [start, seconds] with start >= {end:g} (after the one before) and seconds > 0", list(o))
        end = o[0] + o[1]


@dataclass(frozen=True)
class LinkConfig:
    """The radio between base and robots (``[sim.links]``; all zero: a perfect link). Probabilities are per
    message and per receiver; ``delay`` and ``jitter`` are one-way seconds of simulated time (``jitter`` spreads
    each copy uniformly over ``delay +- jitter``)."""

    loss: float = 0.0  #: probability a message is lost
    delay: float = 0.0  #: mean one-way delay (s)
    jitter: float = 0.0  #: half-width (s) of the uniform spread around ``delay``; at most ``delay``
    duplicate: float = 0.0  #: probability a message arrives twice
    corrupt: float = 0.0  #: probability a copy arrives with one bit of one of its float fields flipped
    seed: int = 0  #: the generator of the fates
    #: (start, seconds) of each total cut, in simulated time (e.g. ``[[10, 3]]``: nothing passes from 10 s to 13 s)
    outages: tuple[tuple[float, ...], ...] = ()

    def __post_init__(self) -> None:
        check_types(self, "sim.links")
        for name in ("loss", "duplicate", "corrupt"):
            v = getattr(self, name)
            require(0.0 <= v <= 1.0, f"sim.links.{name}", "a probability in 0..1 (0.01 is 1 %)", v)
        require(0.0 <= self.delay <= 10.0, "sim.links.delay", "a number of seconds in 0..10", self.delay)
        require(0.0 <= self.jitter <= self.delay, "sim.links.jitter",
                f"a number of seconds in 0..delay ({self.delay:g})", self.jitter)
        require(0 <= self.seed < 2**63, "sim.links.seed", "an integer in 0..2**63-1", self.seed)
        check_spans(self.outages, "sim.links.outages")

    @property
    def perfect(self) -> bool:
        """Whether nothing is lost, delayed, duplicated or corrupted."""
        return self.loss == self.delay == self.duplicate == self.corrupt == 0.0 and not self.outages

    def down(self, t: float) -> bool:
        """Whether the link is cut at simulated time ``t`` (inside one of the :attr:`outages`)."""
        return any(s <= t < s + d for s, d in self.outages)


def on_radio(topic: str) -> bool:
    """Whether ``topic`` is one of a robot's radio topics (:data:`RADIO_TOPICS`)."""
    parts = topic.split("/")
    return len(parts) == 3 and parts[0] == "" and parts[2] in RADIO_TOPICS


def _flip(msg: Any, rng: np.random.Generator) -> Any:
    """``msg`` with one random bit of one of its top-level float fields flipped (unchanged if it has none)."""
    names = [f.name for f in dataclasses.fields(msg) if isinstance(getattr(msg, f.name), float)]
    if not names:
        return msg
    name = names[int(rng.integers(len(names)))]
    (bits,) = struct.unpack("<Q", struct.pack("<d", getattr(msg, name)))
    (value,) = struct.unpack("<d", struct.pack("<Q", bits ^ (1 << int(rng.integers(64)))))
    return dataclasses.replace(msg, **{name: value})


class LinkModel:
    """The fate of each radio message (see the module docstring), in ticks of ``dt`` seconds. :attr:`counts`
    holds how many messages were sent, lost (``cut``: of them, during an outage), duplicated, corrupted and
    delayed."""

    def __init__(self, cfg: LinkConfig, dt: float):
        self.cfg = cfg
        self.dt = float(dt)
        self.rng = np.random.default_rng(cfg.seed)
        self.counts = dict.fromkeys(("sent", "lost", "cut", "duplicated", "corrupted", "delayed"), 0)

    def fates(self, msg: Any, t: float = 0.0) -> list[tuple[int, Any]]:
        """(delay in ticks, message) of each copy of ``msg`` one receiver gets when it is sent at simulated time
        ``t``: none if it is lost, two if it is duplicated."""
        c, rng, n = self.cfg, self.rng, self.counts
        n["sent"] += 1
        if c.outages and c.down(t):
            n["lost"] += 1
            n["cut"] += 1
            return []
        if rng.random() < c.loss:
            n["lost"] += 1
            return []
        copies = 2 if rng.random() < c.duplicate else 1
        n["duplicated"] += copies - 1
        out = []
        for _ in range(copies):
            m = msg
            if c.corrupt and rng.random() < c.corrupt:
                m = _flip(msg, rng)
                n["corrupted"] += m is not msg
            d = c.delay + (rng.uniform(-c.jitter, c.jitter) if c.jitter else 0.0)
            ticks = max(0, int(round(d / self.dt)))
            n["delayed"] += ticks > 0
            out.append((ticks, m))
        return out
