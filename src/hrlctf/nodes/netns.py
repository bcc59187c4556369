"""A network namespace of the graph's own (Linux): the processes of a launch share one that holds only ``lo``.

Cyclone DDS listens on every address of the host (it has no bind-address setting). In a fresh network
namespace the only address is the namespace's own loopback, so nothing outside the graph can reach its
sockets, and the graph reaches nothing outside. The namespace has no name: it lives as long as a process in
it, so nothing is left behind to clean up. :func:`first` is the ``preexec_fn`` of the first child (it makes the
namespace and brings ``lo`` up), :func:`join` that of the others. Needs root or ``CAP_SYS_ADMIN``.
"""

from __future__ import annotations

import ctypes
import fcntl
import os
import socket
import struct
import subprocess
import sys
from collections.abc import Callable

__all__ = ["CLONE_NEWNET", "NamespaceError", "available", "enter", "first", "join", "namespace_of"]

CLONE_NEWNET = 0x40000000
_SIOCGIFFLAGS, _SIOCSIFFLAGS, _IFF_UP = 0x8913, 0x8914, 0x1


class NamespaceError(OSError):
    """A network namespace could not be made or joined (the text says why and what is needed)."""


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL("libc.so.6", use_errno=True)


def _lo_up() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        ifr = fcntl.ioctl(s, _SIOCGIFFLAGS, struct.pack("16sH14x", b"lo", 0))
        flags = struct.unpack("16sH14x", ifr)[1]
        fcntl.ioctl(s, _SIOCSIFFLAGS, struct.pack("16sH14x", b"lo", flags | _IFF_UP))


def first(then: Callable[[], None] | None = None) -> Callable[[], None]:
    """A ``preexec_fn``: move the child into a new network namespace, bring its ``lo`` up, then run ``then``."""
    def preexec() -> None:  # pragma: no cover - runs in the child before exec
        if _libc().unshare(CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), "unshare(CLONE_NEWNET)")
        _lo_up()
        if then is not None:
            then()
    return preexec


def join(pid: int, then: Callable[[], None] | None = None) -> Callable[[], None]:
    """A ``preexec_fn``: move the child into the network namespace of process ``pid``, then run ``then``."""
    return enter(f"/proc/{int(pid)}/ns/net", then)


def enter(path: str, then: Callable[[], None] | None = None) -> Callable[[], None]:
    """A ``preexec_fn``: move the child into the network namespace at ``path`` (``/proc/PID/ns/net``, or
    ``/run/netns/NAME`` for a named one), then run ``then``."""

    def preexec() -> None:  # pragma: no cover - runs in the child before exec
        fd = os.open(path, os.O_RDONLY)
        try:
            if _libc().setns(fd, CLONE_NEWNET) != 0:
                raise OSError(ctypes.get_errno(), f"setns({path})")
        finally:
            os.close(fd)
        if then is not None:
            then()
    return preexec


def namespace_of(pid: int | str = "self") -> str:
    """The network namespace of process ``pid`` (as ``net:[inode]``)."""
    return os.readlink(f"/proc/{pid}/ns/net")


def available() -> str | None:
    """None when this process may make network namespaces; else why not."""
    if not sys.platform.startswith("linux"):
        return f"network namespaces are Linux's; this is {sys.platform}"
    try:
        subprocess.run([sys.executable, "-c", "pass"], preexec_fn=first(), check=True, timeout=60,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except (subprocess.SubprocessError, OSError) as e:
        return f"a network namespace could not be made ({e}); it needs root or CAP_SYS_ADMIN"
    return None
