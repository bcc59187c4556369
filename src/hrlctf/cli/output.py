"""Result files the commands write whole or not at all: a new file replaces an old one only once it is complete."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

from ..atomic_file import atomic_file

__all__ = ["write_text_atomically", "write_files_atomically"]


def write_text_atomically(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file beside it and :func:`os.replace` (parents created)."""
    path = Path(path)
    with atomic_file(path, "w", prefix=f".{path.name}.") as f:
        f.write(text)
    return path


def write_files_atomically(out_dir: str | Path, write: Callable[[Path], list[Path]]) -> list[Path]:
    """Run ``write(folder)`` on a temporary folder inside ``out_dir``, then move each file it wrote into
    ``out_dir`` with :func:`os.replace`; returns the final paths. Nothing in ``out_dir`` changes if ``write``
    fails."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out, prefix=".writing-"))
    try:
        written = write(tmp)
        final = []
        for f in written:
            dest = out / Path(f).name
            os.replace(f, dest)
            final.append(dest)
        return final
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
