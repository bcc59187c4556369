"""The lockstep clock across participants (:mod:`hrlctf.nodes.distributed`), a coordinator and a follower in threads
of this process over loopback DDS: a wave runs the follower's timer; a follower busy for longer than the timeout is
waited for while its heartbeat beats, and named once it is silent."""

from __future__ import annotations

import threading
import time

import pytest

pytest.importorskip("cyclonedds", reason="the nodes extra is not installed (pip install -e '.[nodes]')")

from hrlctf.nodes.dds import DdsBus  # noqa: E402
from hrlctf.nodes.distributed import Coordinator, Follower, Heartbeat, LockstepError  # noqa: E402
from hrlctf.nodes.node import Clock, Node  # noqa: E402

TIMEOUT = 1.0  # seconds of silence the coordinator accepts
BUSY = 2.5  # seconds the follower's timer works: longer than the timeout


@pytest.fixture
def domain(worker_id: str) -> int:
    """A DDS domain of this test worker's own."""
    return 110 + (0 if worker_id == "master" else int(worker_id.removeprefix("gw")))


class Busy(Node):
    """A node whose timer (every tick, phase 0) works ``seconds`` without a word."""

    def __init__(self, bus: DdsBus, clock: Clock, seconds: float):
        super().__init__("busy", bus, clock)
        self.seconds = seconds
        self.ran: list[int] = []
        self.timer(1, 0, self._work)

    def _work(self) -> None:
        time.sleep(self.seconds)
        self.ran.append(self.clock.ticks)


def _graph(domain: int, beat: bool):
    """Start a follower (with a heartbeat every 0.2 s if ``beat``) in a thread and a coordinator here."""
    fbus, cbus = DdsBus(domain, reliable_only=True), DdsBus(domain, reliable_only=True)
    fclock = Clock(0.01)
    node = Busy(fbus, fclock, BUSY)
    heart = Heartbeat(fbus, "worker", period=0.2) if beat else None
    follower = Follower("worker", fbus, fclock, [node], timeout=30.0)
    ended: list[str] = []
    th = threading.Thread(target=lambda: ended.append(follower.run()), daemon=True)
    th.start()
    co = Coordinator("world", cbus, Clock(0.01), [], ["worker"], physics=lambda k: None, timeout=TIMEOUT)
    co.start()

    def close() -> None:
        co.stop("test over")
        th.join(10)
        if heart is not None:
            heart.close()
        fbus.close()
        cbus.close()

    return co, node, ended, close


def test_a_busy_follower_is_waited_for_while_its_heartbeat_beats(domain):
    co, node, ended, close = _graph(domain, beat=True)
    try:
        t0 = time.monotonic()
        co.phase(1, 0)  # the follower's timer runs in this phase: BUSY s without a report
        assert node.ran == [1] and time.monotonic() - t0 >= BUSY
        assert co.waves == 1 and co.phases == 1
    finally:
        close()
    assert ended == ["test over"]


def test_a_follower_silent_for_the_timeout_is_named(domain):
    co, node, ended, close = _graph(domain, beat=False)
    try:
        t0 = time.monotonic()
        with pytest.raises(LockstepError, match=r"no report for round 1 from \['worker'\]: silent for 1 s"):
            co.phase(1, 0)
        assert TIMEOUT <= time.monotonic() - t0 < BUSY
    finally:
        time.sleep(BUSY)  # let the follower's wave end before the coordinator stops it
        close()
