"""A network of Linux namespaces for hardware in the loop: hosts on one switch, links that lose packets.

:class:`Testbed` makes one network namespace per host (``<prefix>_<host>``) and one for the switch
(``<prefix>_net``, a bridge), and joins each host to the switch by a veth pair. Inside every host the interface
is called :data:`IFACE` with the address ``<subnet>.<n>``, so one DDS configuration (that interface, unicast
peers, no multicast) serves every process. :meth:`Testbed.impair` drops a share of the packets between two
hosts, both ways, with nftables' ``numgen random`` in the first host's namespace; :meth:`Testbed.cut` drops them
all until :meth:`Testbed.restore`. :meth:`Testbed.enter` is a child's ``preexec_fn`` that moves it into a host.

Nothing leaves the namespaces: the switch has no uplink, and the rules and devices go with the namespaces when
:meth:`Testbed.close` deletes them (stale ones of the same prefix are deleted at the start). Needs root, ``ip``
(Debian package ``iproute2``) and ``nft`` (``nftables``). The kernel here has no ``netem``, so delay is not
modelled on the network (the in-process link model has it).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from collections.abc import Callable

from . import netns

__all__ = ["IFACE", "Testbed", "TestbedError", "missing", "whole_percent"]

#: The interface name inside every host.
IFACE = "hrl0"
_NAME = re.compile(r"^[a-z][a-z0-9]{0,7}$")
_TOOLS = {"ip": "iproute2", "nft": "nftables"}


class TestbedError(RuntimeError):
    """The testbed could not be built or changed (the text says why and what is needed)."""

    __test__ = False  # not a pytest class


def whole_percent(share: float) -> bool:
    """Whether ``share`` (0..1) is a whole number of per cent (what nftables' ``numgen`` can drop)."""
    return abs(share * 100 - round(share * 100)) < 1e-9


def missing() -> str | None:
    """None when a testbed can be built here; else why not (the user, or the tool and its Debian package)."""
    if os.geteuid() != 0:
        return "network namespaces and nftables need root"
    for tool, pkg in _TOOLS.items():
        if shutil.which(tool) is None:
            return f"the command {tool!r} is missing; install the Debian package {pkg} (apt-get install {pkg})"
    return None


def _run(*cmd: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    full = (["ip", "netns", "exec", ns] if ns else []) + list(cmd)
    out = subprocess.run(full, capture_output=True, text=True, timeout=30)
    if check and out.returncode != 0:
        raise TestbedError(f"{' '.join(full)} failed: {out.stderr.strip() or out.stdout.strip()}")
    return out


class Testbed:
    """Hosts ``hosts`` (short lower-case names, at most 8 characters) on one switch, as ``<prefix>_<host>``
    namespaces with addresses ``<subnet>.1``, ``.2``, ... in the order given. Use as a context manager."""

    __test__ = False

    def __init__(self, hosts: list[str], prefix: str = "hrl", subnet: str = "10.77.0"):
        why = missing()
        if why is not None:
            raise TestbedError(f"no testbed: {why}")
        if not _NAME.match(prefix) or len(prefix) > 5:
            raise TestbedError(f"prefix {prefix!r} is not allowed; expected at most 5 lower-case letters and digits")
        bad = [h for h in hosts if not _NAME.match(h)]
        if bad or len(set(hosts)) != len(hosts) or not hosts or "net" in hosts:
            raise TestbedError(f"hosts {hosts!r} are not allowed; expected different names of at most 8 lower-case "
                               "letters and digits (not 'net')")
        if not re.match(r"^\d{1,3}\.\d{1,3}\.\d{1,3}$", subnet) or len(hosts) > 250:
            raise TestbedError(f"subnet {subnet!r} is not allowed; expected three octets such as 10.77.0")
        self.prefix, self.subnet = prefix, subnet
        self.hosts = list(hosts)
        #: host -> its address
        self.address = {h: f"{subnet}.{i + 1}" for i, h in enumerate(hosts)}
        self._loss: dict[tuple[str, str], int] = {}
        self._saved: dict[tuple[str, str], int] = {}  # the loss before each cut
        self.clean(prefix)
        self._made: list[str] = []
        try:
            self._build()
        except BaseException:
            self.close()
            raise

    def namespace(self, host: str) -> str:
        """The namespace of ``host``."""
        if host not in self.address:
            raise TestbedError(f"no host {host!r}; hosts: {', '.join(self.hosts)}")
        return f"{self.prefix}_{host}"

    @staticmethod
    def clean(prefix: str = "hrl") -> list[str]:
        """Delete every namespace named ``<prefix>_*`` (left by a run that was killed); their names."""
        out = _run("ip", "netns", "list", check=False).stdout.split()
        stale = [n for n in out if n.startswith(prefix + "_")]
        for n in stale:
            _run("ip", "netns", "delete", n, check=False)
        return stale

    def _build(self) -> None:
        sw = f"{self.prefix}_net"
        _run("ip", "netns", "add", sw)
        self._made.append(sw)
        _run("ip", "link", "set", "lo", "up", ns=sw)
        _run("ip", "link", "add", "br0", "type", "bridge", ns=sw)
        _run("ip", "link", "set", "br0", "up", ns=sw)
        for i, h in enumerate(self.hosts):
            ns = self.namespace(h)
            _run("ip", "netns", "add", ns)
            self._made.append(ns)
            _run("ip", "link", "set", "lo", "up", ns=ns)
            port = f"p{i}"
            _run("ip", "link", "add", IFACE, "type", "veth", "peer", "name", port, "netns", sw, ns=ns)
            _run("ip", "addr", "add", f"{self.address[h]}/24", "dev", IFACE, ns=ns)
            _run("ip", "link", "set", IFACE, "up", ns=ns)
            _run("ip", "link", "set", port, "master", "br0", ns=sw)
            _run("ip", "link", "set", port, "up", ns=sw)
            _run("nft", "add", "table", "inet", "hrl", ns=ns)
            for chain, hook in (("in", "input"), ("out", "output")):
                _run("nft", f"add chain inet hrl {chain} {{ type filter hook {hook} priority 0 ; }}", ns=ns)

    def impair(self, host: str, peer: str, loss: float) -> None:
        """Drop the share ``loss`` (0..1, whole per cent) of the packets between ``host`` and ``peer``, both ways."""
        if not (0.0 <= loss <= 1.0 and whole_percent(loss)):
            raise TestbedError(f"loss = {loss!r} is not allowed; expected a share in 0..1 in whole per cent "
                               "(0.01 is 1 %)")
        ns, ip = self.namespace(host), self.address[peer] if peer in self.address else None
        if ip is None or peer == host:
            raise TestbedError(f"no other host {peer!r}; hosts: {', '.join(self.hosts)}")
        pct = int(round(loss * 100))
        for chain in ("in", "out"):
            _run("nft", "flush", "chain", "inet", "hrl", chain, ns=ns)
        self._loss[(host, peer)] = pct
        for (h, p), n in self._loss.items():
            if h != host or n == 0:
                continue
            for chain, field in (("in", "saddr"), ("out", "daddr")):
                rule = f"ip {field} {self.address[p]} " + ("drop" if n >= 100 else f"numgen random mod 100 < {n} drop")
                _run("nft", f"add rule inet hrl {chain} {rule}", ns=ns)

    def cut(self, host: str, peer: str) -> None:
        """Drop every packet between ``host`` and ``peer`` (until :meth:`restore`)."""
        self._saved[(host, peer)] = self._loss.get((host, peer), 0)
        self.impair(host, peer, 1.0)

    def restore(self, host: str, peer: str) -> None:
        """Undo :meth:`cut`: the loss set before it."""
        self.impair(host, peer, self._saved.pop((host, peer), 0) / 100)

    def counters(self, host: str) -> str:
        """The nftables ruleset of ``host`` (what it drops)."""
        return _run("nft", "list", "ruleset", ns=self.namespace(host)).stdout

    def enter(self, host: str, then: Callable[[], None] | None = None) -> Callable[[], None]:
        """A ``preexec_fn``: move the child into ``host``'s namespace, then run ``then``."""
        return netns.enter(f"/run/netns/{self.namespace(host)}", then)

    def close(self) -> None:
        """Delete the namespaces (their devices and rules go with them)."""
        for ns in reversed(getattr(self, "_made", [])):
            _run("ip", "netns", "delete", ns, check=False)
        self._made = []

    def __enter__(self) -> Testbed:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
