"""A network of Linux namespaces for hardware in the loop: hosts on one switch, links that lose packets.

:class:`Testbed` makes one network namespace per host (``<prefix>_<host>``) and one for the switch
(``<prefix>_net``, a bridge), and joins each host to the switch by a veth pair. Inside every host the interface
is called :data:`IFACE` with the address ``<subnet>.<n>``, so one DDS configuration (that interface, unicast
peers, no multicast) serves every process. Between two hosts, both ways:

- :meth:`Testbed.impair` drops a share of the packets, with nftables' ``numgen random`` in the first host's
  namespace; :meth:`Testbed.cut` drops them all until :meth:`Testbed.restore`;
- :meth:`Testbed.delay` holds each packet ``delay ± jitter`` seconds: an iptables ``NFQUEUE`` rule in the first
  host's namespace hands them to a :mod:`~hrlctf.nodes.nfqueue` delayer running there (the kernel here has no
  ``netem``, nor nft's ``queue`` statement; the xt ``NFQUEUE`` target works);
- :meth:`Testbed.limit` caps the bandwidth with a ``tc`` token bucket (``tbf``) on each host's egress towards the
  other (an ``htb`` qdisc sorts the packets by destination; the rest of the host's traffic passes untouched).

:meth:`Testbed.enter` is a child's ``preexec_fn`` that moves it into a host.

Nothing leaves the namespaces: the switch has no uplink, and the rules and devices go with the namespaces when
:meth:`Testbed.close` deletes them (stale ones of the same prefix are deleted at the start). Needs root, ``ip``
(Debian package ``iproute2``, which also has ``tc``) and ``nft`` (``nftables``); :meth:`Testbed.delay` also
``iptables`` (``iptables``).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from . import netns, nfqueue

__all__ = ["IFACE", "Testbed", "TestbedError", "missing", "whole_percent"]

#: The interface name inside every host.
IFACE = "hrl0"
_NAME = re.compile(r"^[a-z][a-z0-9]{0,7}$")
_TOOLS = {"ip": "iproute2", "nft": "nftables"}
#: The bandwidths :meth:`Testbed.limit` accepts (kbit/s).
RATE_KBIT = (8, 1_000_000)


class TestbedError(RuntimeError):
    """The testbed could not be built or changed (the text says why and what is needed)."""

    __test__ = False  # not a pytest class


def whole_percent(share: float) -> bool:
    """Whether ``share`` (0..1) is a whole number of per cent (what nftables' ``numgen`` can drop)."""
    return abs(share * 100 - round(share * 100)) < 1e-9


def missing(delay: bool = False) -> str | None:
    """None when a testbed can be built here (with :meth:`Testbed.delay` when ``delay``); else why not (the user,
    or the tool and its Debian package)."""
    if os.geteuid() != 0:
        return "network namespaces and nftables need root"
    for tool, pkg in {**_TOOLS, **({"iptables": "iptables"} if delay else {})}.items():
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
        self._delayers: dict[tuple[str, str], subprocess.Popen] = {}
        #: (host, peer) -> the counts its delayer printed when it stopped (:meth:`delay`, :meth:`close`)
        self.delayed: dict[tuple[str, str], dict[str, float]] = {}
        self._shaped: set[str] = set()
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
        self._peer(host, peer)
        ns = self.namespace(host)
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

    def _peer(self, host: str, peer: str) -> str:
        self.namespace(host)
        if peer not in self.address or peer == host:
            raise TestbedError(f"no other host {peer!r}; hosts: {', '.join(self.hosts)}")
        return self.address[peer]

    def delay(self, host: str, peer: str, seconds: float, jitter: float = 0.0, seed: int = 0) -> None:
        """Hold each packet between ``host`` and ``peer``, both ways, ``seconds ± jitter`` (uniform, seeded by
        ``seed``; ``jitter`` at most ``seconds``), so the round trip grows by twice ``seconds``; 0 removes it."""
        if not (0.0 <= seconds <= 10.0):
            raise TestbedError(f"delay = {seconds!r} is not allowed; expected seconds in 0..10")
        if not (0.0 <= jitter <= seconds):
            raise TestbedError(f"jitter = {jitter!r} is not allowed; expected seconds in 0..delay ({seconds:g})")
        ip, ns = self._peer(host, peer), self.namespace(host)
        why = missing(delay=True)
        if why is not None:
            raise TestbedError(f"no delay: {why}")
        queue = self.hosts.index(peer) + 1
        rules = [("OUTPUT", "-d"), ("INPUT", "-s")]
        if (host, peer) in self._delayers:
            for chain, side in rules:
                _run("iptables", "-D", chain, side, ip, "-j", "NFQUEUE", "--queue-num", str(queue), "--queue-bypass",
                     ns=ns, check=False)
            self._stop_delayer(host, peer)
        if seconds == 0.0:
            return
        child = subprocess.Popen(
            [sys.executable, "-I", str(Path(nfqueue.__file__)), "--queue", str(queue), "--delay", repr(seconds),
             "--jitter", repr(jitter), "--seed", str(int(seed))],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=self.enter(host),
            start_new_session=True)
        first = child.stdout.readline().strip() if child.stdout else ""
        if first != "ready":
            child.kill()
            err = child.communicate(timeout=10)[1].strip()
            raise TestbedError(f"the packet delayer in {ns} did not start: {err or first or 'no answer'}")
        self._delayers[(host, peer)] = child
        for chain, side in rules:
            _run("iptables", "-A", chain, side, ip, "-j", "NFQUEUE", "--queue-num", str(queue), "--queue-bypass", ns=ns)

    def _stop_delayer(self, host: str, peer: str) -> None:
        child = self._delayers.pop((host, peer))
        child.terminate()
        try:
            out = child.communicate(timeout=10)[0]
        except subprocess.TimeoutExpired:
            child.kill()
            out = child.communicate()[0]
        lines = [x for x in (out or "").splitlines() if x.startswith("{")]
        if lines:
            self.delayed[(host, peer)] = json.loads(lines[-1])

    def limit(self, host: str, peer: str, kbit: int) -> None:
        """Cap the traffic between ``host`` and ``peer`` at ``kbit`` kbit/s each way: a token bucket on each one's
        egress towards the other, with a burst of one 1,500-byte packet and up to 0.5 s of queue (then tail drop,
        as a radio's buffer); the rest of their traffic passes untouched. Once per pair of hosts."""
        lo, hi = RATE_KBIT
        if not (isinstance(kbit, int) and not isinstance(kbit, bool) and lo <= kbit <= hi):
            raise TestbedError(f"rate = {kbit!r} kbit/s is not allowed; expected an integer in {lo}..{hi}")
        self._peer(host, peer)
        for a, b in ((host, peer), (peer, host)):
            ns = self.namespace(a)
            if a not in self._shaped:  # htb sorts the packets: class 1:2 (untouched) unless a filter says a peer's
                _run("tc", "qdisc", "add", "dev", IFACE, "root", "handle", "1:", "htb", "default", "2", ns=ns)
                _run("tc", "class", "add", "dev", IFACE, "parent", "1:", "classid", "1:2", "htb", "rate", "10gbit",
                     "quantum", "60000", ns=ns)
                self._shaped.add(a)
            cls = f"1:{3 + self.hosts.index(b):x}"
            _run("tc", "class", "replace", "dev", IFACE, "parent", "1:", "classid", cls, "htb", "rate", "10gbit",
                 "quantum", "60000", ns=ns)
            _run("tc", "qdisc", "replace", "dev", IFACE, "parent", cls, "tbf", "rate", f"{kbit}kbit", "burst", "1600",
                 "latency", "500ms", ns=ns)
            _run("tc", "filter", "replace", "dev", IFACE, "parent", "1:", "protocol", "ip", "prio", "1", "handle",
                 f"800::{0x800 + self.hosts.index(b):x}", "u32", "match", "ip", "dst", f"{self.address[b]}/32",
                 "flowid", cls, ns=ns)

    def counters(self, host: str) -> str:
        """The nftables ruleset of ``host`` (what it drops)."""
        return _run("nft", "list", "ruleset", ns=self.namespace(host)).stdout

    def enter(self, host: str, then: Callable[[], None] | None = None) -> Callable[[], None]:
        """A ``preexec_fn``: move the child into ``host``'s namespace, then run ``then``."""
        return netns.enter(f"/run/netns/{self.namespace(host)}", then)

    def close(self) -> None:
        """Stop the delayers (their counts go to :attr:`delayed`) and delete the namespaces (their devices and
        rules go with them)."""
        for key in list(getattr(self, "_delayers", {})):
            self._stop_delayer(*key)
        for ns in reversed(getattr(self, "_made", [])):
            _run("ip", "netns", "delete", ns, check=False)
        self._made = []

    def __enter__(self) -> Testbed:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
