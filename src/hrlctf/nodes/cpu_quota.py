"""A CPU budget for a group of processes (Linux cgroups): a controller held to what a robot's own computer gives it.

:class:`CpuQuota` makes a control group ``hrlctf_<name>`` whose processes together get at most ``share`` of one
CPU every period (the kernel's CFS bandwidth control: ``cpu.max`` under cgroup v2, ``cpu.cfs_quota_us`` under
v1, whichever this machine mounts), so the thesis's question, whether a Raspberry Pi 3B+ keeps up with a
controller's loop (§3.4.6), can be asked on one machine. :meth:`CpuQuota.enter` is a child's ``preexec_fn``;
:meth:`CpuQuota.stats` says how often the group was throttled; :meth:`CpuQuota.close` removes the group.
Needs root.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable
from pathlib import Path

__all__ = ["CpuQuota", "CpuQuotaError", "cpu_root"]

_V2 = Path("/sys/fs/cgroup")
_V1 = Path("/sys/fs/cgroup/cpu")


class CpuQuotaError(OSError):
    """No CPU budget can be set here (the text says why)."""


def cpu_root() -> tuple[Path, int] | str:
    """The cgroup directory that bounds CPU time and its version (2 or 1); else why there is none."""
    if os.geteuid() != 0:
        return "a CPU quota needs root (cgroups)"
    controllers = _V2 / "cgroup.controllers"
    if controllers.exists() and "cpu" in controllers.read_text().split():
        return _V2, 2
    if (_V1 / "cpu.cfs_quota_us").exists():
        return _V1, 1
    return "this machine mounts no cgroup CPU controller (/sys/fs/cgroup/cpu.max or /sys/fs/cgroup/cpu)"


class CpuQuota:
    """At most ``share`` (0 < share <= 64) of one CPU for the processes that :meth:`enter` it, per ``period_us``."""

    def __init__(self, name: str, share: float, period_us: int = 100_000):
        if not re.match(r"^[a-z][a-z0-9_]{0,30}$", name):
            raise CpuQuotaError(f"name {name!r} is not allowed; expected lower-case letters, digits and _")
        if not (0.0 < share <= 64.0):
            raise CpuQuotaError(f"share = {share!r} is not allowed; expected a share of one CPU in (0, 64]")
        root = cpu_root()
        if isinstance(root, str):
            raise CpuQuotaError(root)
        base, self.version = root
        self.share, self.period_us = float(share), int(period_us)
        quota = max(1000, int(round(self.share * self.period_us)))
        self.path = base / f"hrlctf_{name}"
        self.close()  # one left by a run that was killed
        try:
            if self.version == 2:
                sub = base / "cgroup.subtree_control"
                if "cpu" not in sub.read_text().split():
                    sub.write_text("+cpu")
                self.path.mkdir()
                (self.path / "cpu.max").write_text(f"{quota} {self.period_us}")
            else:
                self.path.mkdir()
                (self.path / "cpu.cfs_period_us").write_text(str(self.period_us))
                (self.path / "cpu.cfs_quota_us").write_text(str(quota))
        except OSError as e:
            self.close()
            raise CpuQuotaError(f"could not make the control group {self.path}: {e}") from None

    def enter(self, then: Callable[[], None] | None = None) -> Callable[[], None]:
        """A ``preexec_fn``: move the child into the group, then run ``then``."""
        procs = str(self.path / "cgroup.procs")

        def preexec() -> None:  # pragma: no cover - runs in the child before exec
            with open(procs, "w") as f:
                f.write(str(os.getpid()))
            if then is not None:
                then()
        return preexec

    def stats(self) -> dict[str, int]:
        """The group's ``cpu.stat`` counters (``nr_periods``, ``nr_throttled``, ...)."""
        out = {}
        for line in (self.path / "cpu.stat").read_text().splitlines():
            k, _, v = line.partition(" ")
            if v.strip().isdigit():
                out[k] = int(v)
        return out

    def close(self) -> None:
        """Remove the group (its processes, if any are left, go back to the root group first)."""
        if not self.path.exists():
            return
        root = self.path.parent / "cgroup.procs"
        for _ in range(50):
            pids = (self.path / "cgroup.procs").read_text().split()
            for pid in pids:
                try:
                    root.write_text(pid)
                except OSError:  # gone meanwhile
                    pass
            try:
                self.path.rmdir()
                return
            except OSError:
                time.sleep(0.02)
        raise CpuQuotaError(f"could not remove the control group {self.path}")
