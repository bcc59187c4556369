"""Checkpoint files and the one way to open a run: written atomically, read with ``torch.load(weights_only=True)``.

A checkpoint is a dict of tensors, numbers, strings, lists and dicts only (no pickled objects), so
loading an untrusted file cannot run code. Writing goes to a temporary file in the same folder,
flushed and fsynced, then renamed over the target: a crash leaves the old checkpoint intact (and the
temporary ``<name>.*.tmp`` files an interrupted save leaves are removed by the next save).

Every file :func:`save_checkpoint` writes carries the SHA-256 digest of its bytes (:mod:`hrlctf.rl.integrity`, in
the zip archive's comment, which ``torch.load`` ignores), and :func:`load_checkpoint`, the one door every
checkpoint, history copy, exported policy and sub-policy library is read through, verifies it: a file changed
by even one byte is refused naming it. Files written before the digest existed are checked with the archive's
CRCs. A path that is not a regular file (a FIFO, a folder) is refused without being opened.

:func:`open_run` opens what training or ``hrlctf export`` wrote, a run folder (its :data:`CHECKPOINT_FILE`), a
checkpoint file or an exported policy file, as a :class:`Run`: the validated checkpoint, its training config and
the network it holds. Playing, evaluation, sub-policy libraries, adaptation and 3D fine-tuning all open runs
through it, so they accept the same paths and fail with the same messages.

A run also keeps a history: :func:`keep_history` puts a copy of each periodic checkpoint at
``<run>/checkpoints/step-<global step, 12 digits>.pt`` (:func:`history_file`) and deletes all but the newest
``keep``, so a run can be evaluated at several points of its training; each is a checkpoint file that
:func:`open_run` (and every command taking a player name) opens. :func:`history` lists them, oldest first.

Torch is imported where a checkpoint is read or written, so finding run folders (:func:`checkpoint_file`,
:func:`has_checkpoint`) works without the ``rl`` extra.
"""

from __future__ import annotations

import glob
import io
import os
import pickle
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..atomic_file import atomic_file
from .integrity import IntegrityError, read_regular, seal, verify

if TYPE_CHECKING:  # pragma: no cover
    import torch

    from .config import TrainConfig
    from .networks import ActorCritic

__all__ = ["CheckpointError", "save_checkpoint", "load_checkpoint", "REQUIRED_KEYS", "CHECKPOINT_FILE",
           "checkpoint_file", "has_checkpoint", "remove_leftovers", "Run", "open_run", "HISTORY_DIR", "history_file",
           "history", "keep_history"]

REQUIRED_KEYS = ("format", "format_version", "config", "net", "model")

#: The checkpoint file of a run folder.
CHECKPOINT_FILE = "checkpoint.pt"

#: The folder of a run's checkpoint history (:func:`keep_history`).
HISTORY_DIR = "checkpoints"


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, truncated, or from another network or format. The message is one line
    (whitespace runs, newlines included, become one space; at most 1,000 characters)."""

    def __init__(self, message: object = "", *args: object) -> None:
        text = " ".join(str(message).split())
        super().__init__(text if len(text) <= 1000 else text[:997] + "...", *args)


def _short(v: object) -> str:
    """A value for a message: a tensor's dtype and shape, anything else's repr cut to 60 characters."""
    if type(v).__name__ == "Tensor":
        return f"a {getattr(v, 'dtype', '')} tensor of shape {tuple(getattr(v, 'shape', ()))}"
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def checkpoint_file(path: str | Path) -> Path:
    """``runs/x`` (a run folder) or a checkpoint / policy file → the file to read."""
    p = Path(path)
    return p / CHECKPOINT_FILE if p.is_dir() else p


def has_checkpoint(folder: str | Path) -> bool:
    """Whether the run folder ``folder`` holds a checkpoint (training can resume from it), or anything else at its
    checkpoint path (a FIFO, a folder: resuming refuses it by name instead of starting the run afresh over it)."""
    f = Path(folder) / CHECKPOINT_FILE
    return f.exists() or f.is_symlink()


def remove_leftovers(path: str | Path) -> list[Path]:
    """Delete the temporary files (``<name>.*.tmp``) that interrupted saves of checkpoint ``path`` left beside it;
    returns them."""
    path = Path(path)
    gone = sorted(path.parent.glob(f"{glob.escape(path.name)}.*.tmp")) if path.parent.is_dir() else []
    for f in gone:
        f.unlink(missing_ok=True)
    return gone


def save_checkpoint(data: dict[str, Any], path: str | Path) -> Path:
    """Atomically write ``data`` to ``path`` (temporary file + fsync + rename) with the digest of its bytes
    (:func:`hrlctf.rl.integrity.seal`); first removes what interrupted saves left (:func:`remove_leftovers`)."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_leftovers(path)
    buf = io.BytesIO()
    torch.save(data, buf)
    with atomic_file(path, "wb") as f:  # checkpoint.pt.<random>.tmp, renamed into place when complete
        f.write(seal(buf.getvalue()))
    return path


def history_file(folder: str | Path, step: int) -> Path:
    """The history checkpoint of run folder ``folder`` at global step ``step``."""
    return Path(folder) / HISTORY_DIR / f"step-{int(step):012d}.pt"


def history(folder: str | Path) -> list[Path]:
    """The history checkpoints of run folder ``folder``, oldest first (empty when it keeps none)."""
    return sorted((Path(folder) / HISTORY_DIR).glob("step-*.pt"))


def keep_history(folder: str | Path, step: int, keep: int) -> Path | None:
    """Copy the run's current checkpoint to :func:`history_file` at ``step`` (atomically: a hard link, or a copy,
    renamed into place) and delete all but the newest ``keep``; ``keep = 0`` keeps none. Returns the new file."""
    if keep < 0:
        raise ValueError(f"keep {keep} is not allowed; expected an integer >= 0 (0: keep no history)")
    folder = Path(folder)
    new = None
    if keep > 0:
        new = history_file(folder, step)
        new.parent.mkdir(parents=True, exist_ok=True)
        tmp = new.with_name(new.name + ".tmp")
        tmp.unlink(missing_ok=True)
        try:
            os.link(folder / CHECKPOINT_FILE, tmp)  # checkpoint.pt is replaced, never rewritten, so a link is a copy
        except OSError:
            import shutil

            shutil.copyfile(folder / CHECKPOINT_FILE, tmp)
        os.replace(tmp, new)
    old = history(folder)
    for f in old[:max(len(old) - keep, 0)]:
        f.unlink(missing_ok=True)
    return new


def _load_error(e: Exception) -> str:
    """What went wrong reading a checkpoint, without torch's advice to load it unsafely (``weights_only=False``)."""
    text = str(e).splitlines()[0] if str(e) else ""
    if isinstance(e, pickle.UnpicklingError) or "weights_only" in text:
        return ("it holds bytes or pickled objects that are not a checkpoint of tensors and numbers "
                "(hrlctf checkpoints hold no pickled objects)")
    return f"{type(e).__name__}: {text}"


def load_checkpoint(path: str | Path, kind: str = "hrlctf-ppo") -> dict[str, Any]:
    """Read and check a checkpoint written by :func:`save_checkpoint` (never unpickles objects): a regular file
    whose bytes match their digest (or, for a file written before digests, the archive's CRCs), holding a dict
    with :data:`REQUIRED_KEYS` (for ``kind = "hrlctf-ppo"``) of format ``kind``, version 1."""
    import torch

    path = Path(path)
    try:
        raw = read_regular(path)
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist") from None
    except IntegrityError as e:
        raise CheckpointError(f"checkpoint {str(path)!r}: {e}; expected a checkpoint file") from None
    except OSError as e:
        raise CheckpointError(f"checkpoint {str(path)!r} cannot be read: {e.strerror or e}") from None
    try:
        verify(raw)
    except IntegrityError as e:
        raise CheckpointError(f"checkpoint {str(path)!r} is corrupt or truncated, or not an hrlctf checkpoint: "
                              f"{e}") from None
    try:
        with warnings.catch_warnings():  # torch's notes on pickle protocols are not the user's business
            warnings.simplefilter("ignore")
            data = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, garbage bytes, disallowed pickle globals, ...
        raise CheckpointError(f"checkpoint {str(path)!r} is corrupt or truncated, or not an hrlctf checkpoint: "
                              f"{_load_error(e)}") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"checkpoint {str(path)!r} holds a {type(data).__name__}, not a checkpoint dict")
    required = REQUIRED_KEYS if kind == "hrlctf-ppo" else REQUIRED_KEYS[:2]  # other kinds check their own keys
    missing = [k for k in required if k not in data]
    if missing:
        raise CheckpointError(f"checkpoint {str(path)!r} lacks {', '.join(missing)}; not an hrlctf checkpoint")
    if not isinstance(data["format"], str) or data["format"] != kind:
        raise CheckpointError(f"checkpoint {str(path)!r} has format {_short(data['format'])}; expected {kind!r}")
    if type(data["format_version"]) is not int or data["format_version"] != 1:
        raise CheckpointError(f"checkpoint {str(path)!r} has format_version {_short(data['format_version'])}; "
                              "this hrlctf reads version 1")
    return data


@dataclass(frozen=True)
class Run:
    """An opened run: what :func:`open_run` read from ``path`` (the checkpoint ``file``)."""

    path: Path
    file: Path
    data: dict[str, Any]
    config: TrainConfig

    @property
    def obs_shape(self) -> tuple[int, int, int]:
        """The (frame-stacked) observation shape ``(C, H, W)`` the network takes."""
        c, h, w = (int(x) for x in self.data["net"]["obs_shape"])
        return c, h, w

    @property
    def n_actions(self) -> int:
        """The network's number of outputs (actions, or an HC's options)."""
        return int(self.data["net"]["n_actions"])

    @property
    def library_state(self) -> dict[str, Any] | None:
        """The sub-policy library embedded in an HC run's checkpoint (None for flat PPO or when absent)."""
        return self.data.get("library") if self.config.hc.enabled else None

    def load_model(self, net: ActorCritic) -> ActorCritic:
        """Load the run's weights into ``net`` (a network of the run's config); returns ``net``."""
        try:
            net.load_state_dict(self.data["model"])
        except RuntimeError as e:
            raise CheckpointError(f"checkpoint {str(self.file)!r} does not fit net.{self.config.net.preset}: "
                                  f"{e}") from None
        return net

    def network(self, device: str | torch.device = "cpu") -> ActorCritic:
        """The run's network with its trained weights, on ``device``."""
        from .networks import build_network

        return self.load_model(build_network(self.config.net, self.obs_shape, self.n_actions)).to(device)


def open_run(path: str | Path, what: str = "run") -> Run:
    """Open a run folder (its :data:`CHECKPOINT_FILE`), a checkpoint file or an exported policy file.

    Raises :class:`CheckpointError` naming the path and what was expected when it does not exist or is not an
    hrlctf checkpoint (garbage, truncated, another format or version, an invalid training config). ``what``
    names the path in the messages (e.g. ``"the 2D run"``).
    """
    p = Path(path)
    file = checkpoint_file(p)
    if not file.exists():
        where = f" ({file} does not exist)" if p.is_dir() else ": it does not exist"
        raise CheckpointError(f"{what} {str(path)!r} has no checkpoint{where}; expected a run folder of hrlctf "
                              f"train (holding {CHECKPOINT_FILE}), a checkpoint file or a policy file of hrlctf "
                              "export")
    from ..game.config import ConfigError, from_dict
    from .config import TrainConfig

    data = load_checkpoint(file)
    try:
        cfg = from_dict(TrainConfig, data["config"])
    except (ConfigError, TypeError, ValueError) as e:  # a config of the wrong types fails like a bad one
        raise CheckpointError(f"checkpoint {str(file)!r} has an invalid config: {e}") from None
    _check_network(data, file)
    return Run(p, file, data, cfg)


def _check_network(data: dict[str, Any], file: Path) -> None:
    """The ``net`` entry (``obs_shape``: 3 integers > 0, ``n_actions``: an integer > 0) and the ``model`` weights
    (named tensors, floating ones finite) of a checkpoint that :func:`open_run` opens."""
    import torch

    net = data["net"]
    shape = net.get("obs_shape") if isinstance(net, dict) else None
    n = net.get("n_actions") if isinstance(net, dict) else None
    if not (isinstance(shape, (list, tuple)) and len(shape) == 3 and all(type(x) is int and x > 0 for x in shape)
            and type(n) is int and n > 0):
        raise CheckpointError(f"checkpoint {str(file)!r}: net is {_short(net)}; expected a table of obs_shape "
                              "(3 integers > 0) and n_actions (an integer > 0)")
    model = data["model"]
    if not isinstance(model, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                              for k, v in model.items()):
        raise CheckpointError(f"checkpoint {str(file)!r}: model is {_short(model)}; expected named weight tensors")
    for k, v in model.items():
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            raise CheckpointError(f"checkpoint {str(file)!r}: model.{k} holds NaN or infinite weights")
