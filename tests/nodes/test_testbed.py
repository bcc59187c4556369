"""The hardware-in-the-loop network (hrlctf.nodes.testbed): namespaces on a switch, packets lost at the rate asked,
a cut that drops everything, packets delayed as asked, a bandwidth cap, and nothing left behind. Needs root,
iproute2 and nftables (skips otherwise); the delay also iptables."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from hrlctf.nodes.testbed import Testbed, TestbedError, missing

pytestmark = pytest.mark.skipif(missing() is not None, reason=f"no testbed here: {missing()}")

# this file's own namespaces (the hitl tests use another prefix): one prefix per test, so tests in parallel
# workers never delete each other's (a Testbed deletes the stale namespaces of its prefix when it starts)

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


ECHO = """
import socket
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("0.0.0.0", 7778))
print("ready", flush=True)
while True:
    d, a = s.recvfrom(2048)
    s.sendto(d, a)
"""

PINGER = """
import json, socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.settimeout(2.0)
rtt = []
for i in range(int(sys.argv[2])):
    t = time.monotonic()
    s.sendto(b"p" * 64, (sys.argv[1], 7778))
    s.recv(2048)
    rtt.append(time.monotonic() - t)
print(json.dumps(rtt))
"""

BLASTER = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
t0 = time.monotonic()
for i in range(int(sys.argv[2])):  # 472-byte datagrams (500 on the wire) at 400 kbit/s for 2 s
    s.sendto(b"z" * 472, (sys.argv[1], 7777))
    time.sleep(max(0.0, t0 + (i + 1) * 0.01 - time.monotonic()))
"""


def _rtts(bed: Testbed, n: int) -> list[float]:
    echo = subprocess.Popen([sys.executable, "-c", ECHO], preexec_fn=bed.enter("b"), stdout=subprocess.PIPE, text=True)
    try:
        assert echo.stdout.readline().strip() == "ready"
        out = subprocess.run([sys.executable, "-c", PINGER, bed.address["b"], str(n)], preexec_fn=bed.enter("a"),
                             capture_output=True, text=True, check=True, timeout=60).stdout
    finally:
        echo.kill()
        echo.wait()
    return json.loads(out)


def _received(bed: Testbed, to: str, n: int) -> int:
    """Datagrams of :data:`BLASTER`'s ``n`` from host a that host ``to`` receives."""
    rx = subprocess.Popen([sys.executable, "-c", RECEIVER.replace("s.recv(64)", "s.recv(2048)")],
                          preexec_fn=bed.enter(to), stdout=subprocess.PIPE, text=True)
    assert rx.stdout.readline().strip() == "ready"
    subprocess.run([sys.executable, "-c", BLASTER, bed.address[to], str(n)], preexec_fn=bed.enter("a"), check=True,
                   timeout=60)
    return int(rx.communicate(timeout=30)[0].strip())


def _namespaces() -> list[str]:
    return subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split()


def test_hosts_talk_lose_at_the_rate_asked_and_a_cut_drops_everything():
    subprocess.run(["ip", "netns", "add", "hrlua_stale"], check=True)  # left by a killed run
    with Testbed(["a", "b"], prefix="hrlua", subnet="10.78.0") as bed:
        assert "hrlua_stale" not in _namespaces()  # stale ones of the prefix are removed at the start
        assert {"hrlua_a", "hrlua_b", "hrlua_net"} <= set(_namespaces())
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
    assert not [x for x in _namespaces() if x.startswith("hrlua_")]  # nothing left behind


@pytest.mark.skipif(missing(delay=True) is not None, reason=f"no delay here: {missing(delay=True)}")
def test_a_delay_holds_every_packet_both_ways_as_asked_and_goes_when_removed():
    with Testbed(["a", "b"], prefix="hrlub", subnet="10.78.0") as bed:
        assert max(_rtts(bed, 20)) < 0.01  # no delay
        delay, jitter, n = 0.02, 0.005, 100
        bed.delay("b", "a", delay, jitter, seed=3)  # in b's namespace: a's datagram in, b's answer out
        rtt = _rtts(bed, n)
        # each way uniform in delay +- jitter: the sum lies in 2 (delay +- jitter), its mean is 2 delay with the
        # standard deviation jitter * sqrt(2/3); the scheduler only adds to it (a few ms, more on a loaded machine)
        assert min(rtt) >= 2 * (delay - jitter), min(rtt)
        assert sorted(rtt)[int(0.9 * n)] <= 2 * (delay + jitter) + 0.01, sorted(rtt)
        mean, sd = sum(rtt) / n, jitter * math.sqrt(2 / 3)
        assert 2 * delay - 4 * sd / math.sqrt(n) < mean < 2 * delay + 0.01, mean
        assert _count(bed, 400) == 400  # held, never lost
        bed.delay("b", "a", 0.0)  # removed: the delayer stops and reports what it held
        got = bed.delayed[("b", "a")]
        assert got["packets"] == got["released"] >= 2 * n + 400
        assert got["longest_s"] <= delay + jitter
        assert max(_rtts(bed, 20)) < 0.01
        with pytest.raises(TestbedError, match=r"jitter = 0.03 is not allowed; expected seconds in 0..delay"):
            bed.delay("b", "a", 0.02, 0.03)
        with pytest.raises(TestbedError, match=r"delay = -1 is not allowed"):
            bed.delay("b", "a", -1)
    assert not [x for x in _namespaces() if x.startswith("hrlub_")]


def test_a_bandwidth_cap_holds_the_rate_between_two_hosts_only():
    with Testbed(["a", "b", "c"], prefix="hrluc", subnet="10.78.0") as bed:
        bed.limit("a", "b", 64)
        n = 200  # 2 s at 400 kbit/s, 500 bytes a datagram on the wire
        got = _received(bed, "b", n)
        # 64 kbit/s = 16 datagrams a second: 2 s of them, the 0.5 s the bucket queues, and one burst of 1,600 bytes
        assert 16 * 2 <= got <= 16 * 2.5 + 4, got
        assert _received(bed, "c", n) == n  # a's traffic to another host passes untouched
        with pytest.raises(TestbedError, match=r"rate = 4 kbit/s is not allowed; expected an integer in 8.."):
            bed.limit("a", "b", 4)
    assert not [x for x in _namespaces() if x.startswith("hrluc_")]


def test_bad_testbed_settings_name_what_is_allowed():
    with pytest.raises(TestbedError, match="hosts .* not allowed"):
        Testbed(["a", "A"], prefix="hrlud")
    with pytest.raises(TestbedError, match="prefix"):
        Testbed(["a"], prefix="toolongprefix")
    with Testbed(["a", "b"], prefix="hrlud", subnet="10.78.0") as bed:
        with pytest.raises(TestbedError, match=r"loss = 1.5 is not allowed; expected a share in 0..1"):
            bed.impair("a", "b", 1.5)
        with pytest.raises(TestbedError, match=r"loss = 0.015 is not allowed; .* in whole per cent"):
            bed.impair("a", "b", 0.015)  # never rounded silently
        with pytest.raises(TestbedError, match="no host 'c'; hosts: a, b"):
            bed.impair("c", "b", 0.1)
    assert not [x for x in _namespaces() if x.startswith("hrlud_")]
