"""Files written whole or not at all: the one way hrlctf replaces a file (checkpoints, map caches, result files)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_file"]


@contextmanager
def atomic_file(path: str | Path, mode: str = "wb", prefix: str | None = None, suffix: str = ".tmp"
                ) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path`` (named ``prefix…suffix``, by default ``<name>.…tmp``; parents
    created) for writing in ``mode``. On a clean exit it is flushed, fsynced and renamed over ``path``; on an
    error it is removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f"{path.name}." if prefix is None else prefix, suffix=suffix, dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
