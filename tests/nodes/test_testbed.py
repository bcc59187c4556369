"""The hardware-in-the-loop network (hrlctf.nodes.testbed): namespaces on a switch, packets lost at the rate asked,
a cut that drops everything, and nothing left behind. Needs root, iproute2 and nftables (skips otherwise)."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from hrlctf.nodes.testbed import Testbed, TestbedError, missing

pytestmark = pytest.mark.skipif(missing() is not None, reason=f"no testbed here: {missing()}")

PREFIX = "hrlu"  # this file's own namespaces (the hitl tests use another prefix)

RECEIVER = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("0.0.0.0", 7777))
s.settimeout(1.5)
print("ready", flush=True)
n = 0
try:
    while True:
        s.recv(64)
        n += 1
except socket.timeout:
    print(n, flush=True)
"""

SENDER = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
for i in range(int(sys.argv[2])):
    s.sendto(b"x", (sys.argv[1], 7777))
    time.sleep(0.0005)
"""


def _count(bed: Testbed, n: int) -> int:
    """Datagrams of ``n`` sent from host a that host b receives."""
    rx = subprocess.Popen([sys.executable, "-c", RECEIVER], preexec_fn=bed.enter("b"), stdout=subprocess.PIPE,
                          text=True)
    assert rx.stdout.readline().strip() == "ready"
    subprocess.run([sys.executable, "-c", SENDER, bed.address["b"], str(n)], preexec_fn=bed.enter("a"), check=True,
                   timeout=60)
    out, _ = rx.communicate(timeout=30)
    return int(out.strip())


def _namespaces() -> list[str]:
    return subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split()


def test_hosts_talk_lose_at_the_rate_asked_and_a_cut_drops_everything():
    subprocess.run(["ip", "netns", "add", f"{PREFIX}_stale"], check=True)  # left by a killed run
    with Testbed(["a", "b"], prefix=PREFIX, subnet="10.78.0") as bed:
        assert f"{PREFIX}_stale" not in _namespaces()  # stale ones of the prefix are removed at the start
        assert {f"{PREFIX}_a", f"{PREFIX}_b", f"{PREFIX}_net"} <= set(_namespaces())
        assert _count(bed, 400) == 400  # a perfect link
        n, p = 2000, 0.2
        bed.impair("b", "a", p)
        assert "numgen random mod 100 < 20 drop" in bed.counters("b")
        got = _count(bed, n)
        sd = math.sqrt(n * p * (1 - p))
        assert abs(got - n * (1 - p)) < 4 * sd, (got, n * (1 - p), sd)  # binomial, 4 standard deviations
        bed.cut("b", "a")
        assert _count(bed, 200) == 0
        bed.restore("b", "a")  # back to the 20 % before the cut
        assert "< 20 drop" in bed.counters("b")
        bed.impair("b", "a", 0.0)
        assert _count(bed, 200) == 200
    assert not [x for x in _namespaces() if x.startswith(PREFIX + "_")]  # nothing left behind


def test_bad_testbed_settings_name_what_is_allowed():
    with pytest.raises(TestbedError, match="hosts .* not allowed"):
        Testbed(["a", "A"], prefix=PREFIX)
    with pytest.raises(TestbedError, match="prefix"):
        Testbed(["a"], prefix="toolongprefix")
    with Testbed(["a", "b"], prefix=PREFIX, subnet="10.78.0") as bed:
        with pytest.raises(TestbedError, match=r"loss = 1.5 is not allowed; expected a share in 0..1"):
            bed.impair("a", "b", 1.5)
        with pytest.raises(TestbedError, match=r"loss = 0.015 is not allowed; .* in whole per cent"):
            bed.impair("a", "b", 0.015)  # never rounded silently
        with pytest.raises(TestbedError, match="no host 'c'; hosts: a, b"):
            bed.impair("c", "b", 0.1)
    assert not [x for x in _namespaces() if x.startswith(PREFIX + "_")]
