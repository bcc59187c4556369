"""A packet delayer in user space, on the kernel's NFQUEUE: what a ``netem`` delay would do, where the kernel has
no ``netem``.

An ``iptables ... -j NFQUEUE --queue-num N --queue-bypass`` rule hands each matching packet to the program bound
to queue ``N``; :class:`Delayer` binds it over a ``NETLINK_NETFILTER`` socket (nfnetlink_queue's protocol, spoken
here in plain Python: the ``NetfilterQueue`` binding is source-only and needs ``libnetfilter-queue-dev`` to build)
and gives each packet its ``NF_ACCEPT`` verdict ``delay ± jitter`` seconds after it came (uniform, seeded, as the
in-process link model draws its delays), so packets may overtake each other when the jitter exceeds their spacing.
Only the verdict is sent back: the kernel keeps the packet, and the queue copies only its metadata to user space.
The kernel numbers a queue's packets one by one; when the socket's buffer overflowed and some notices were lost
(a starved process), the numbers skipped are given their verdicts too (counted in ``recovered``), so no packet
is left held in the kernel for ever and the link never dies of it.

It works in the network namespace it was started in. Run it as a script (``python nfqueue.py --queue N --delay S
--jitter S --seed K``): it imports nothing but the standard library, prints ``ready`` once bound, and on SIGTERM
releases every held packet at once (never losing one) and prints its counts as one JSON line. When it is gone,
``--queue-bypass`` lets packets through undelayed. Needs root (``CAP_NET_ADMIN``).
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import random
import select
import signal
import socket
import struct
import sys
import time

__all__ = ["Delayer", "NfqueueError", "main"]

NETLINK_NETFILTER = 12
_SUBSYS_QUEUE = 3
_MSG_PACKET, _MSG_VERDICT, _MSG_CONFIG = 0, 1, 2
_CFG_CMD, _CFG_PARAMS, _CFG_QUEUE_MAXLEN = 1, 2, 3
_CMD_BIND, _CMD_UNBIND = 1, 2
_COPY_META = 1
_PACKET_HDR, _VERDICT_HDR = 1, 2
_NF_ACCEPT = 1
_NLM_F_REQUEST, _NLM_F_ACK = 1, 4
_NLMSG_ERROR = 2
_NLMSG = struct.Struct("=IHHII")  # length, type, flags, seq, port id
_NFGEN = struct.Struct("!BBH")  # family, version, queue number (big-endian)
_ATTR = struct.Struct("=HH")


class NfqueueError(OSError):
    """The queue could not be bound or answered (the text says why)."""


def _attr(kind: int, payload: bytes) -> bytes:
    n = _ATTR.size + len(payload)
    return _ATTR.pack(n, kind) + payload + b"\0" * (-n % 4)


def _attrs(data: bytes) -> dict[int, bytes]:
    out, i = {}, 0
    while i + _ATTR.size <= len(data):
        n, kind = _ATTR.unpack_from(data, i)
        if n < _ATTR.size:
            break
        out[kind & 0x3FFF] = data[i + _ATTR.size:i + n]
        i += (n + 3) & ~3
    return out


class Delayer:
    """Holds each packet of NFQUEUE ``queue`` for ``delay + uniform(-jitter, jitter)`` seconds (``jitter`` at most
    ``delay``), with its own seeded generator; :meth:`run` until :meth:`stop`."""

    def __init__(self, queue: int, delay: float, jitter: float = 0.0, seed: int = 0, maxlen: int = 4096):
        if not (isinstance(queue, int) and 0 <= queue <= 65535):
            raise ValueError(f"queue = {queue!r} is not allowed; expected an integer in 0..65535")
        if not (0.0 <= delay <= 10.0):
            raise ValueError(f"delay = {delay!r} is not allowed; expected seconds in 0..10")
        if not (0.0 <= jitter <= delay):
            raise ValueError(f"jitter = {jitter!r} is not allowed; expected seconds in 0..delay ({delay:g})")
        self.queue, self.delay, self.jitter = queue, float(delay), float(jitter)
        self.rng = random.Random(seed)
        self.counts = {"packets": 0, "released": 0, "most_held": 0, "longest_s": 0.0, "recovered": 0, "overflows": 0}
        self._last_id: int | None = None
        self._held: list[tuple[float, int, int]] = []  # (due, order, packet id)
        self._seq = 0
        self._stop_r, self._stop_w = os.pipe()
        self.sock = socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, NETLINK_NETFILTER)
        try:
            self.sock.bind((0, 0))
            try:  # root may exceed net.core.rmem_max
                self.sock.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), 1 << 23)
            except OSError:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)
            self._config(_attr(_CFG_CMD, struct.pack("!BxH", _CMD_BIND, socket.AF_INET)))
            self._config(_attr(_CFG_PARAMS, struct.pack("!IB", 0, _COPY_META)),
                         _attr(_CFG_QUEUE_MAXLEN, struct.pack("!I", maxlen)))
        except BaseException:
            self.close()
            raise

    def _send(self, msg: int, flags: int, *attrs: bytes) -> int:
        self._seq += 1
        body = _NFGEN.pack(socket.AF_UNSPEC, 0, self.queue) + b"".join(attrs)
        head = _NLMSG.pack(_NLMSG.size + len(body), (_SUBSYS_QUEUE << 8) | msg, _NLM_F_REQUEST | flags, self._seq, 0)
        self.sock.send(head + body)
        return self._seq

    def _config(self, *attrs: bytes) -> None:
        seq = self._send(_MSG_CONFIG, _NLM_F_ACK, *attrs)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            if not select.select([self.sock], [], [], 0.5)[0]:
                continue
            data = self.sock.recv(1 << 16)
            for kind, s, body in self._messages(data):
                if kind == _NLMSG_ERROR and s == seq:
                    err = struct.unpack_from("=i", body)[0]
                    if err:
                        raise NfqueueError(-err, f"binding NFQUEUE {self.queue}: {os.strerror(-err)}")
                    return
        raise NfqueueError(f"binding NFQUEUE {self.queue}: the kernel did not answer in 5 s")

    @staticmethod
    def _messages(data: bytes):
        i = 0
        while i + _NLMSG.size <= len(data):
            n, kind, _, seq, _ = _NLMSG.unpack_from(data, i)
            if n < _NLMSG.size:
                break
            yield kind, seq, data[i + _NLMSG.size:i + n]
            i += (n + 3) & ~3

    def _take(self, data: bytes, now: float) -> None:
        for kind, _, body in self._messages(data):
            if kind != (_SUBSYS_QUEUE << 8) | _MSG_PACKET:
                continue
            hdr = _attrs(body[_NFGEN.size:]).get(_PACKET_HDR)
            if hdr is None or len(hdr) < 4:
                continue
            pid = struct.unpack_from("!I", hdr)[0]
            ids = [pid]
            if self._last_id is not None and 0 < pid - self._last_id <= 1 << 16:  # notices lost in an overflow
                skipped = list(range(self._last_id + 1, pid))
                self.counts["recovered"] += len(skipped)
                ids = skipped + ids
            self._last_id = pid if self._last_id is None or pid > self._last_id else self._last_id
            for i in ids:
                d = self.delay + (self.rng.uniform(-self.jitter, self.jitter) if self.jitter else 0.0)
                heapq.heappush(self._held, (now + d, self.counts["packets"], i))
                self.counts["packets"] += 1
                self.counts["longest_s"] = max(self.counts["longest_s"], d)
        self.counts["most_held"] = max(self.counts["most_held"], len(self._held))

    def _release(self, until: float) -> None:
        while self._held and self._held[0][0] <= until:
            _, _, pid = heapq.heappop(self._held)
            self._send(_MSG_VERDICT, 0, _attr(_VERDICT_HDR, struct.pack("!II", _NF_ACCEPT, pid)))
            self.counts["released"] += 1

    def run(self) -> None:
        """Hold and release packets until :meth:`stop`; then release the held ones at once."""
        while True:
            now = time.monotonic()
            self._release(now)
            wait = max(0.0, self._held[0][0] - now) if self._held else None
            ready = select.select([self.sock, self._stop_r], [], [], wait)[0]
            if self._stop_r in ready:
                break
            if self.sock in ready:
                try:
                    data = self.sock.recv(1 << 20)
                except OSError:  # ENOBUFS: the socket's buffer overflowed, notices were lost (recovered above)
                    self.counts["overflows"] += 1
                    continue
                self._take(data, time.monotonic())
        self._release(float("inf"))

    def stop(self) -> None:
        """Make :meth:`run` return (safe from a signal handler)."""
        os.write(self._stop_w, b"x")

    def close(self) -> None:
        """Unbind and close the socket."""
        try:
            self._send(_MSG_CONFIG, 0, _attr(_CFG_CMD, struct.pack("!BxH", _CMD_UNBIND, socket.AF_INET)))
        except OSError:
            pass
        self.sock.close()
        for fd in (self._stop_r, self._stop_w):
            os.close(fd)


def main(argv: list[str] | None = None) -> int:
    """The script: bind ``--queue``, print ``ready``, delay until SIGTERM/SIGINT, print the counts as JSON."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--queue", type=int, required=True)
    ap.add_argument("--delay", type=float, required=True, help="mean delay, seconds")
    ap.add_argument("--jitter", type=float, default=0.0, help="half-width of the uniform spread, seconds")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    try:
        d = Delayer(a.queue, a.delay, a.jitter, a.seed)
    except (ValueError, OSError) as e:
        print(f"nfqueue: {e}", file=sys.stderr)
        return 2
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: d.stop())
    try:  # ahead of the processes whose packets it holds, so a busy machine does not stretch the delays
        os.nice(-10)
    except OSError:
        pass
    print("ready", flush=True)
    try:
        d.run()
    finally:
        d.close()
    print(json.dumps(d.counts), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
