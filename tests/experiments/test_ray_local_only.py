"""``--backend ray`` without ``--address``: a local Ray instance whose every listening socket is on loopback.

The live test starts a real Ray (one CPU) through :func:`run_jobs` (what ``hrlctf reproduce/sweep --backend ray``
call) and, while its one job runs, lists every listening TCP socket and every bound UDP socket of this process
(the driver) and of all its descendant processes (GCS, raylet, agents, workers). The other tests pin what
:func:`start_ray` passes to ``ray.init``, with ``ray.init`` replaced.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from hrlctf.experiments import ray_local
from hrlctf.experiments.jobs import run_jobs
from hrlctf.experiments.ray_local import LOCAL_ONLY_ENV, is_loopback, start_ray
from hrlctf.progress import ProgressOptions

QUIET = ProgressOptions(mode="plain", poll_s=0.05, every_s=0)


def wait_for_check(job: dict[str, Any]) -> int:
    """A run that says it started, then waits (60 s at most) for the test to have looked at the sockets."""
    out = Path(job["out"])
    out.mkdir(parents=True, exist_ok=True)
    (out / "started").write_text(str(os.getpid()))
    deadline = time.time() + 60
    while not (out / "checked").exists() and time.time() < deadline:
        time.sleep(0.05)
    return 7


def listening(psutil: Any, pids: set[int]) -> list[tuple[int, str, str, str, int]]:
    """``(pid, name, tcp|udp, ip, port)`` of each listening TCP and bound, unconnected UDP socket of ``pids``."""
    found = []
    for pid in sorted(pids):
        try:
            proc = psutil.Process(pid)
            name, conns = proc.name(), proc.net_connections(kind="inet")
        except (psutil.NoSuchProcess, psutil.ZombieProcess):
            continue
        for c in conns:
            tcp = c.type == socket.SOCK_STREAM
            if (tcp and c.status == psutil.CONN_LISTEN) or (not tcp and c.laddr and not c.raddr):
                found.append((pid, name, "tcp" if tcp else "udp", c.laddr.ip, c.laddr.port))
    return found


def test_loopback_addresses() -> None:
    for ip in ("127.0.0.1", "127.3.0.9", "::1", "::ffff:127.0.0.1"):
        assert is_loopback(ip), ip
    for ip in ("0.0.0.0", "::", "192.0.2.2", "::ffff:10.0.0.1", "fe80::1%eth0", "", "localhost"):
        assert not is_loopback(ip), ip


def test_local_ray_listens_on_loopback_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ray = pytest.importorskip("ray")
    import psutil  # ray brings it (vendored under ray/thirdparty_files when not installed on its own)

    if ray.is_initialized():
        ray.shutdown()
    monkeypatch.setenv("RAY_OVERRIDE_RESOURCES", '{"CPU": 1}')
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    me = psutil.Process()
    before = {(ip, port) for _, _, _, ip, port in listening(psutil, {me.pid})}  # not Ray's: left out
    older = {p.pid for p in me.children(recursive=True)}  # children of earlier tests: left out

    def ray_sockets() -> list[tuple[int, str, str, str, int]]:
        pids = {me.pid} | {p.pid for p in me.children(recursive=True)} - older
        return [s for s in listening(psutil, pids) if s[0] != me.pid or (s[3], s[4]) not in before]

    job = {"root": str(tmp_path), "out": str(tmp_path / "run0"), "total": 1, "unit": "steps"}
    seen: list[tuple[int, str, str, str, int]] = []

    def look() -> None:
        started = tmp_path / "run0" / "started"
        deadline = time.time() + 60
        while not started.exists() and time.time() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)  # the agents and the idle workers Ray starts beside the busy one
        for _ in range(3):
            seen.extend(ray_sockets())
            time.sleep(0.3)
        (tmp_path / "run0" / "checked").write_text("")

    looker = threading.Thread(target=look, daemon=True)
    looker.start()
    try:
        assert run_jobs(wait_for_check, [job], backend="ray", log=lambda _: None, options=QUIET) == [7]
        looker.join(timeout=30)
        assert ray.cluster_resources().get("CPU") == 1
        node_ip = ray.util.get_node_ip_address()
        seen.extend(ray_sockets())
    finally:
        ray.shutdown()
    names = {name for _, name, _, _, _ in seen}
    assert {"gcs_server", "raylet"} <= names, sorted(set(seen))  # the scan saw Ray's servers, and the driver's:
    assert any(pid == me.pid for pid, *_ in seen), sorted(set(seen))
    open_ = sorted({s for s in seen if not is_loopback(s[3])})
    assert not open_, f"Ray sockets listening beyond loopback: {open_}"
    assert node_ip == "127.0.0.1"
    assert os.environ.get(LOCAL_ONLY_ENV) is None  # the setting does not outlive the start


class FakeRay:
    """``ray.init`` and friends, recorded: what :func:`start_ray` asks of Ray."""

    def __init__(self, node_ip: str = "127.0.0.1") -> None:
        self.calls: list[dict[str, Any]] = []
        self.node_ip, self.up, self.shut = node_ip, False, False

    def init(self, **kw: Any) -> None:
        import ray._private.ray_constants as constants

        self.calls.append(kw | {"env": os.environ.get(LOCAL_ONLY_ENV), "cluster": constants.ENABLE_RAY_CLUSTER})
        self.up = True

    def install(self, monkeypatch: pytest.MonkeyPatch, ray: Any) -> None:
        monkeypatch.setattr(ray, "init", self.init)
        monkeypatch.setattr(ray, "is_initialized", lambda: self.up)
        monkeypatch.setattr(ray, "shutdown", lambda: setattr(self, "shut", True))
        monkeypatch.setattr(ray.util, "get_node_ip_address", lambda: self.node_ip)


def test_start_ray_without_address_starts_a_new_local_instance_in_local_only_mode(monkeypatch) -> None:
    ray = pytest.importorskip("ray")
    import ray._private.ray_constants as constants

    monkeypatch.delenv(LOCAL_ONLY_ENV, raising=False)
    was = constants.ENABLE_RAY_CLUSTER
    fake = FakeRay()
    fake.install(monkeypatch, ray)
    assert start_ray("") is True
    (call,) = fake.calls
    assert call["address"] == "local" and call["include_dashboard"] is False
    assert call["env"] == "0" and call["cluster"] is False  # during ray.init only
    assert os.environ.get(LOCAL_ONLY_ENV) is None and constants.ENABLE_RAY_CLUSTER == was
    assert start_ray("") is False and len(fake.calls) == 1  # Ray up already: used as it is


def test_start_ray_with_an_address_uses_that_cluster_as_given(monkeypatch) -> None:
    ray = pytest.importorskip("ray")
    import ray._private.ray_constants as constants

    monkeypatch.setenv(LOCAL_ONLY_ENV, "1")
    fake = FakeRay(node_ip="10.0.0.5")
    fake.install(monkeypatch, ray)
    assert start_ray("10.0.0.1:6379") is True
    (call,) = fake.calls
    assert call["address"] == "10.0.0.1:6379" and call["env"] == "1" and call["cluster"] == constants.ENABLE_RAY_CLUSTER
    assert not fake.shut


def test_start_ray_refuses_a_local_instance_that_came_up_on_another_address(monkeypatch) -> None:
    ray = pytest.importorskip("ray")
    fake = FakeRay(node_ip="192.0.2.2")
    fake.install(monkeypatch, ray)
    with pytest.raises(ValueError, match=r"backend = 'ray' without an address: .* came up on 192\.0\.2\.2, not 127"):
        start_ray("")
    assert fake.shut
    assert ray_local.LOCAL_ONLY_ENV == "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
