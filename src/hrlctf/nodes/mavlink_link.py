"""A MAVLink 2 link over UDP with signing: frames in and out, signatures checked, replays refused, all counted.

The MAVLink 2 signing scheme (https://mavlink.io/en/guide/message_signing.html): a frame carries a link id, a
48-bit timestamp (10 µs units since 2015-01-01) and the first 6 bytes of SHA-256(key + frame without those 6
bytes). The key is SHA-256 of a passphrase, as MAVProxy's ``signing setup <passphrase>`` makes it, read from a
key file that only its owner may read (mode 0600). A signed link accepts a frame only when its signature is right
and its timestamp is newer than the last accepted one of its stream (link id, system, component; a new stream's
first frame at most a minute old): unsigned, badly signed and replayed frames are dropped and counted
(:attr:`MavlinkLink.counts`). pymavlink's own check remembers a
stream's first timestamp only, so it would take a replay of any later frame; this link checks the frames itself
and uses pymavlink to encode and decode them. The key is never logged or shown.

The link binds ``127.0.0.1`` unless told otherwise (a namespace's address, or a port of the caller's) and answers
the address its last good frame came from, as ArduPilot SITL's UDP port does.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import socket
import stat
import time
from pathlib import Path
from typing import Any

__all__ = ["MavlinkLink", "MavlinkError", "key_from_passphrase", "load_key", "make_key_file", "mavlink"]

#: seconds from the Unix epoch to MAVLink signing's epoch, 2015-01-01 00:00 UTC
SIGNING_EPOCH = 1_420_070_400
_SIGNED = 0x01  # MAVLink 2 incompatibility flag: the frame is signed
#: s: a new stream's first frame may be at most this old (as pymavlink and ArduPilot allow), so frames recorded
#: before this link started cannot be replayed to it
NEW_STREAM_AGE = 60.0


class MavlinkError(ValueError):
    """A key file or link setting that cannot be used (the message names it)."""


def mavlink() -> Any:
    """pymavlink's MAVLink 2 ``ardupilotmega`` dialect module (a one-line hint when the extra is missing)."""
    try:
        from pymavlink.dialects.v20 import ardupilotmega
    except ImportError:
        raise MavlinkError("MAVLink needs pymavlink: pip install -e '.[mavlink]'") from None
    return ardupilotmega


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing key of a passphrase: SHA-256 of its UTF-8 bytes (MAVProxy's ``signing setup``)."""
    if not passphrase:
        raise MavlinkError("a signing passphrase must not be empty")
    return hashlib.sha256(passphrase.encode()).digest()


def load_key(path: str | Path) -> bytes:
    """The signing key of a key file: one line, the passphrase. Refused (naming the file) when others may read it
    (its mode must be 0600 or stricter), when it is empty, or when it cannot be read."""
    p = Path(path)
    try:
        mode = stat.S_IMODE(p.stat().st_mode)
        text = p.read_text().strip()
    except OSError as e:
        raise MavlinkError(f"signing key file {p}: cannot be read ({e.strerror})") from None
    if mode & 0o077:
        raise MavlinkError(f"signing key file {p} has mode {mode:04o}; it must be readable by its owner only: "
                           f"chmod 600 {p}")
    if not text:
        raise MavlinkError(f"signing key file {p} is empty; expected one line, the passphrase")
    return key_from_passphrase(text)


def make_key_file(path: str | Path) -> None:
    """Write a new key file: a random passphrase (128 bits), readable by its owner only; refused when the file
    exists (a key in use is never overwritten)."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise MavlinkError(f"signing key file {p} exists already; it is not overwritten") from None
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_urlsafe(16) + "\n")


def signing_timestamp(now: float | None = None) -> int:
    """Now in MAVLink signing's units: 10 µs since 2015-01-01."""
    return int(((time.time() if now is None else now) - SIGNING_EPOCH) * 100_000)


class MavlinkLink:
    """One MAVLink 2 endpoint on a UDP socket: :meth:`receive` returns the good messages that came (with their
    sender), :meth:`send` encodes, signs (with a key) and sends to the peer. ``key``: the signing key (None:
    unsigned, every well-formed frame taken); ``system``/``component``: this end's ids; ``link_id``: the link id of
    the frames it signs; ``peer``: where to send before anything came (else the last good sender)."""

    def __init__(self, bind: tuple[str, int] = ("127.0.0.1", 0), key: bytes | None = None, system: int = 1,
                 component: int = 1, link_id: int = 0, peer: tuple[str, int] | None = None):
        for name, v, hi in (("system", system, 255), ("component", component, 255), ("link_id", link_id, 255)):
            if isinstance(v, bool) or not isinstance(v, int) or not (1 if name == "system" else 0) <= v <= hi:
                raise MavlinkError(f"{name} = {v!r} is not allowed; expected an integer in "
                                   f"{1 if name == 'system' else 0}..{hi}")
        if key is not None and len(key) != 32:
            raise MavlinkError(f"a signing key has 32 bytes; this one has {len(key)}")
        self._m = mavlink()
        self.key = key
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            self.sock.bind(bind)
        except OSError as e:
            self.sock.close()
            raise MavlinkError(f"cannot bind MAVLink UDP port {bind[0]}:{bind[1]} ({e.strerror})") from None
        self.address: tuple[str, int] = self.sock.getsockname()
        self.peer = peer
        self._out = self._m.MAVLink(None, srcSystem=system, srcComponent=component)
        if key is not None:
            self._out.signing.secret_key = key
            self._out.signing.sign_outgoing = True
            self._out.signing.link_id = link_id
        self._streams: dict[tuple[int, int, int], int] = {}  # (link id, system, component) -> last timestamp
        #: frames by what became of them: accepted, unsigned, bad_signature, replayed, bad_frame
        self.counts = {"accepted": 0, "unsigned": 0, "bad_signature": 0, "replayed": 0, "bad_frame": 0}

    # ------------------------------------------------------------------ in
    def receive(self) -> list[tuple[Any, tuple[str, int]]]:
        """The good messages received since the last call, each with its sender's address."""
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65_535)
            except OSError:  # nothing more waiting (BlockingIOError), or the socket failed
                return out
            for m in self._decode(data):
                if self._accept(m):
                    self.counts["accepted"] += 1
                    self.peer = addr
                    out.append((m, addr))

    def _decode(self, data: bytes) -> list[Any]:
        parser = self._m.MAVLink(None)  # a fresh parser for each datagram: junk in one never spoils the next
        msgs = []
        i = 0
        while i < len(data):
            try:
                m = parser.parse_char(data[i:i + 1])
            except self._m.MAVError:
                self.counts["bad_frame"] += 1
                m = None
            i += 1
            if m is not None:
                if m.get_type() == "BAD_DATA" or isinstance(m, self._m.MAVLink_unknown):
                    self.counts["bad_frame"] += 1
                else:
                    msgs.append(m)
        return msgs

    def _accept(self, m: Any) -> bool:
        if self.key is None:
            return True
        buf = bytes(m.get_msgbuf())
        if buf[0] != 0xFD or not buf[2] & _SIGNED or len(buf) < 13 + 12:
            self.counts["unsigned"] += 1
            return False
        link, stamp = buf[-13], int.from_bytes(buf[-12:-6], "little")
        if hashlib.sha256(self.key + buf[:-6]).digest()[:6] != buf[-6:]:
            self.counts["bad_signature"] += 1
            return False
        stream = (link, m.get_srcSystem(), m.get_srcComponent())
        last = self._streams.get(stream)
        if stamp <= (signing_timestamp() - NEW_STREAM_AGE * 100_000 if last is None else last):
            self.counts["replayed"] += 1  # not newer than the stream's last, or a new stream's first over a minute old
            return False
        self._streams[stream] = stamp
        return True

    # ------------------------------------------------------------------ out
    def encoder(self) -> Any:
        """The pymavlink ``MAVLink`` object whose ``*_encode`` methods make this end's messages."""
        return self._out

    def send(self, msg: Any, to: tuple[str, int] | None = None) -> bytes:
        """Send ``msg`` (made with :meth:`encoder`) to ``to`` or the peer; the frame sent (b"" when there is no
        peer yet: nothing is sent)."""
        addr = to or self.peer
        if addr is None:
            return b""
        if self.key is not None:  # never behind the wall clock, never behind what it sent
            self._out.signing.timestamp = max(self._out.signing.timestamp + 1, signing_timestamp())
        frame = bytes(msg.pack(self._out))
        try:
            self.sock.sendto(frame, addr)
        except OSError:
            pass  # a full buffer or an unreachable peer: UDP loses it, as a radio would
        return frame

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def __repr__(self) -> str:  # never the key
        return (f"MavlinkLink({self.address[0]}:{self.address[1]}, {'signed' if self.key else 'unsigned'}, "
                f"peer {self.peer})")
