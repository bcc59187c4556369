"""Checkpoint files: written atomically, read with ``torch.load(weights_only=True)`` and validated.

A checkpoint is a dict of tensors, numbers, strings, lists and dicts only (no pickled objects), so
loading an untrusted file cannot run code. Writing goes to a temporary file in the same folder,
flushed and fsynced, then renamed over the target: a crash leaves the old checkpoint intact.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch

__all__ = ["CheckpointError", "save_checkpoint", "load_checkpoint", "REQUIRED_KEYS"]

REQUIRED_KEYS = ("format", "format_version", "config", "net", "model")


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, truncated, or from another network or format."""


def save_checkpoint(data: dict[str, Any], path: str | Path) -> Path:
    """Atomically write ``data`` to ``path`` (temporary file + fsync + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(data, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_checkpoint(path: str | Path, kind: str = "hrlctf-ppo") -> dict[str, Any]:
    """Read and check a checkpoint written by :func:`save_checkpoint` (never unpickles objects)."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, garbage bytes, disallowed pickle globals, ...
        raise CheckpointError(f"checkpoint {str(path)!r} is corrupt or truncated, or not an hrlctf checkpoint: "
                              f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"checkpoint {str(path)!r} holds a {type(data).__name__}, not a checkpoint dict")
    required = REQUIRED_KEYS if kind == "hrlctf-ppo" else REQUIRED_KEYS[:2]  # other kinds check their own keys
    missing = [k for k in required if k not in data]
    if missing:
        raise CheckpointError(f"checkpoint {str(path)!r} lacks {', '.join(missing)}; not an hrlctf checkpoint")
    if data["format"] != kind:
        raise CheckpointError(f"checkpoint {str(path)!r} has format {data['format']!r}; expected {kind!r}")
    if data["format_version"] != 1:
        raise CheckpointError(f"checkpoint {str(path)!r} has format_version {data['format_version']!r}; "
                              "this hrlctf reads version 1")
    return data
