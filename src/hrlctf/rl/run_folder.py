"""A training run's folder and its identity: the files written at the run's start, and the checks that a
checkpoint found in the folder belongs to the run.

At its start a run writes ``config.toml`` (the resolved config), ``meta.json`` (versions, device, start time) and
:data:`RUN_ID_FILE` (a random run id, also stored in every checkpoint of the run as ``run_id``). Resuming
(:func:`resume_config`) checks the folder's checkpoint against them: the run id must be the folder's (a
checkpoint without one, written before run ids existed, is checked by its config alone) and the checkpoint's
config must be ``config.toml``'s, except the budget keys :data:`BUDGET_KEYS` the user may extend on resume, whose
``config.toml`` values win. A mismatch is refused naming the differing keys, so a checkpoint copied from another
run never continues silently in this folder.
"""

from __future__ import annotations

import json
import uuid
from dataclasses import replace
from pathlib import Path
from typing import Any

from ..game.config import ConfigError, dump_toml, from_dict, read_toml, to_dict
from .checkpoint import CHECKPOINT_FILE, CheckpointError, Run
from .config import TrainConfig

__all__ = ["RUN_ID_FILE", "BUDGET_KEYS", "new_run_id", "read_run_id", "init_run_folder", "config_differences",
           "resume_config"]

#: The file of a run folder holding the run's id.
RUN_ID_FILE = "run_id.txt"

#: The config keys a resume may change (``hrlctf train --resume --steps / --keep``): the folder's values win.
BUDGET_KEYS = ("total_steps", "keep_checkpoints")

_SHOWN = 6  # differing keys named in a message


def new_run_id() -> str:
    """A fresh run id (a random UUID, 32 hex digits)."""
    return uuid.uuid4().hex


def read_run_id(folder: Path) -> str | None:
    """The run id of run folder ``folder`` (None when it has none: a run started before run ids existed)."""
    f = folder / RUN_ID_FILE
    if not f.is_file():
        return None
    try:
        text = f.read_text().strip()
    except (OSError, UnicodeDecodeError) as e:
        raise CheckpointError(f"run id file {str(f)!r} cannot be read: {e}") from None
    if len(text) != 32 or any(c not in "0123456789abcdef" for c in text):
        raise CheckpointError(f"run id file {str(f)!r} holds {text[:40]!r}; expected 32 lowercase hex digits")
    return text


def init_run_folder(out: Path, cfg: TrainConfig, meta: dict[str, Any], run_id: str) -> None:
    """Write the files of a new run: ``config.toml``, ``meta.json`` (``meta`` plus the run id) and
    :data:`RUN_ID_FILE`."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.toml").write_text(dump_toml(cfg))
    (out / "meta.json").write_text(json.dumps({**meta, "run_id": run_id}, indent=2))
    (out / RUN_ID_FILE).write_text(run_id + "\n")


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(d, dict):
        return {prefix: d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def config_differences(a: TrainConfig, b: TrainConfig, ignore: tuple[str, ...] = ()) -> list[tuple[str, Any, Any]]:
    """The dotted keys (e.g. ``game.map.height``) whose values differ between ``a`` and ``b``, with both values;
    keys in ``ignore`` are left out."""
    fa, fb = _flat(to_dict(a)), _flat(to_dict(b))
    missing = object()
    return [(k, fa.get(k, missing), fb.get(k, missing)) for k in sorted(set(fa) | set(fb))
            if k not in ignore and fa.get(k, missing) != fb.get(k, missing)]


def _folder_config(out: Path) -> TrainConfig:
    f = out / "config.toml"
    if not f.is_file():
        raise CheckpointError(f"cannot resume {str(out)!r}: it has no config.toml (the config saved at the run's "
                              "start, which its checkpoint must match); not a complete hrlctf train run folder")
    try:
        return from_dict(TrainConfig, read_toml(f))
    except ConfigError as e:
        raise CheckpointError(f"cannot resume {str(out)!r}: {str(f)!r} is not a valid training config: "
                              f"{str(e).splitlines()[0]}") from None


def resume_config(out: Path, run: Run) -> tuple[TrainConfig, str | None]:
    """The config to resume run folder ``out`` with, and the run's id (the checkpoint's, else the folder's; None
    when neither has one: a run started before run ids existed), after checking that the checkpoint ``run`` belongs
    to the folder's run (see the module docstring); :class:`CheckpointError` naming the differing keys otherwise."""
    saved = _folder_config(out)
    folder_id = read_run_id(out)
    ck_id = run.data.get("run_id")
    if ck_id is not None and not (isinstance(ck_id, str) and len(ck_id) == 32):
        raise CheckpointError(f"checkpoint {str(run.file)!r} has run_id {str(ck_id)[:40]!r}; expected 32 hex digits")
    if ck_id is not None and ck_id != folder_id:
        where = f"the folder's {RUN_ID_FILE} says {folder_id}" if folder_id else f"the folder has no {RUN_ID_FILE}"
        raise CheckpointError(f"cannot resume {str(out)!r}: its {CHECKPOINT_FILE} belongs to run {ck_id}, but "
                              f"{where}; the checkpoint was copied from another run")
    diff = config_differences(saved, run.config, ignore=BUDGET_KEYS)
    if diff:
        shown = "; ".join(f"{k}: {a!r} in config.toml, {b!r} in {CHECKPOINT_FILE}" for k, a, b in diff[:_SHOWN])
        more = f"; and {len(diff) - _SHOWN} more" if len(diff) > _SHOWN else ""
        raise CheckpointError(f"cannot resume {str(out)!r}: its {CHECKPOINT_FILE} is not this run's (its config "
                              f"differs from config.toml in {len(diff)} keys): {shown}{more}")
    cfg = replace(run.config, total_steps=max(saved.total_steps, run.config.total_steps),
                  keep_checkpoints=saved.keep_checkpoints)
    return cfg, ck_id or folder_id
