"""The integrity record of a checkpoint file: a SHA-256 digest of its bytes in the zip archive's comment.

``torch.save`` writes a zip archive whose readers (torch's included) do not check the members' CRCs, so a
flipped bit loads silently. :func:`seal` puts ``hrlctf-sha256:<64 hex digits>`` in the archive's
end-of-central-directory comment: the digest of every byte before the comment (the archive with the comment's
length already set). Zip readers ignore the comment, so ``torch.load(path, weights_only=True)`` still reads a
sealed file. :func:`verify` checks it: any changed byte (data, headers, padding, the comment's length, the digest
itself) is refused. Files written before the record existed (no comment) are checked with the archive's CRCs
(:func:`zipfile.ZipFile.testzip`), which covers the members' data but not their headers' padding.

:func:`read_regular` reads a file only after making sure it is a regular file (a FIFO would block a reader).
"""

from __future__ import annotations

import hashlib
import io
import os
import stat
import struct
import zipfile
from pathlib import Path

__all__ = ["IntegrityError", "PREFIX", "seal", "verify", "read_regular", "is_sealed"]

#: What the archive comment of a sealed file starts with (then 64 lowercase hex digits).
PREFIX = b"hrlctf-sha256:"
_EOCD = b"PK\x05\x06"  # the end-of-central-directory record's signature; the record is 22 bytes + its comment
_RECORD = 22
_COMMENT = len(PREFIX) + 64


class IntegrityError(ValueError):
    """A file's bytes do not prove their integrity (the message says why, without the file's name)."""


def _digest(head: bytes) -> bytes:
    return PREFIX + hashlib.sha256(head).hexdigest().encode("ascii")


def seal(data: bytes) -> bytes:
    """The zip archive ``data`` (as ``torch.save`` writes it, without a comment) with its integrity record."""
    if len(data) < _RECORD or data[-_RECORD:-_RECORD + 4] != _EOCD or data[-2:] != b"\0\0":
        raise IntegrityError("not a zip archive without comment (as torch.save writes)")
    head = data[:-2] + struct.pack("<H", _COMMENT)
    return head + _digest(head)


def is_sealed(data: bytes) -> bool:
    """Whether ``data`` ends with an integrity record (valid or not)."""
    return (len(data) >= _RECORD + _COMMENT and data[-_COMMENT - _RECORD:-_COMMENT - _RECORD + 4] == _EOCD
            and data[-_COMMENT - 2:-_COMMENT] == struct.pack("<H", _COMMENT) and data[-_COMMENT:].startswith(PREFIX))


def verify(data: bytes) -> bool:
    """Check ``data``: True for a sealed file whose digest matches, False for an unsealed zip archive whose CRCs
    match (a file written before the record existed); :class:`IntegrityError` otherwise."""
    if is_sealed(data):
        if _digest(data[:-_COMMENT]) != data[-_COMMENT:]:
            raise IntegrityError("its bytes do not match the SHA-256 digest recorded in it (the file was changed "
                                 "or damaged after it was written)")
        return True
    if len(data) < _RECORD or data[-_RECORD:-_RECORD + 4] != _EOCD or data[-2:] != b"\0\0":
        raise IntegrityError("it does not end with a zip archive's directory (truncated, damaged, or not a "
                             "checkpoint)")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            bad = z.testzip()
    except Exception as e:  # any failure to read the archive is damage
        why = str(e).splitlines()[0] if str(e) else ""
        raise IntegrityError(f"its zip archive is damaged ({type(e).__name__}: {why})") from None
    if bad is not None:
        raise IntegrityError(f"its member {bad!r} fails its CRC check (the file was changed or damaged)")
    return False


def read_regular(path: str | Path) -> bytes:
    """The bytes of ``path``, or :class:`IntegrityError` if it is not a regular file (a FIFO, a folder, a device:
    never opened for reading) or cannot be read. :class:`FileNotFoundError` if it does not exist."""
    path = Path(path)
    mode = os.stat(path).st_mode
    if not stat.S_ISREG(mode):
        raise IntegrityError(f"it is not a regular file (a {_kind(mode)})")
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as e:
        raise IntegrityError(f"it cannot be read ({e.strerror})") from None
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):  # replaced between the stat and the open
            raise IntegrityError("it is not a regular file")
        return f.read()


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "folder"), (stat.S_ISFIFO, "FIFO"), (stat.S_ISSOCK, "socket"),
                       (stat.S_ISCHR, "character device"), (stat.S_ISBLK, "block device")):
        if test(mode):
            return name
    return "special file"
