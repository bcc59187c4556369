"""Which optional extras each command needs, checked before the command runs (and creates anything).

:data:`COMMAND_EXTRAS` maps a command to the extras it needs (a function of its arguments where that depends on
them, e.g. ``--backend ray``); :func:`missing_extra` names the first one whose module cannot be found, as the
one-line message :func:`~hrlctf.cli.main.main` prints (exit 2). Modules are looked up with
:func:`importlib.util.find_spec`, so checking costs no import.
"""

from __future__ import annotations

import argparse
import importlib.util
from collections.abc import Callable, Sequence

__all__ = ["EXTRA_MODULES", "COMMAND_EXTRAS", "install_hint", "has_module", "required_extras", "missing_extra"]

#: Extra (``pyproject.toml``'s optional dependencies) -> the modules it installs that hrlctf imports.
EXTRA_MODULES: dict[str, tuple[str, ...]] = {
    "rl": ("torch",),
    "sim3d": ("mujoco",),
    "cluster": ("ray",),
    "video": ("imageio_ffmpeg",),
    "nodes": ("cyclonedds",),
    "mavlink": ("pymavlink",),
}

#: What each extra is for, in the messages.
_PURPOSE = {"rl": "PyTorch", "sim3d": "MuJoCo", "cluster": "Ray", "video": "ffmpeg", "nodes": "Cyclone DDS",
            "mavlink": "pymavlink"}


def _ray_too(args: argparse.Namespace) -> tuple[str, ...]:
    return ("rl", "cluster") if getattr(args, "backend", "local") == "ray" else ("rl",)


#: Command -> the extras it needs: a tuple, or a function of the parsed arguments returning one.
COMMAND_EXTRAS: dict[str, Sequence[str] | Callable[[argparse.Namespace], Sequence[str]]] = {
    "train": ("rl",),
    "eval": ("rl",),
    "export": ("rl",),
    "library": ("rl",),
    "sweep": _ray_too,
    "reproduce": _ray_too,
    "sim3d-finetune": ("rl",),
    "node": ("nodes",),
    "topics": ("nodes",),
    "echo": ("nodes",),
    "vehicle": ("sim3d", "mavlink"),
}
# MuJoCo (the sim3d extra) is checked by the 3D commands themselves, first thing (hrlctf.cli.sim3d: one line naming
# the extra, exit 1), since they also report a MuJoCo that fails to load and a missing GL backend.


def install_hint(extra: str) -> str:
    """The command that installs ``extra``: ``pip install -e ".[rl]"``."""
    return f'pip install -e ".[{extra}]"'


def has_module(name: str) -> bool:
    """Whether ``name`` can be imported (found on the path and not blocked), without importing it."""
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):  # a blocked or broken module
        return False


def required_extras(command: str, args: argparse.Namespace) -> tuple[str, ...]:
    """The extras ``command`` needs with the arguments ``args``."""
    need = COMMAND_EXTRAS.get(command, ())
    return tuple(need(args) if callable(need) else need)


def missing_extra(command: str, args: argparse.Namespace) -> str | None:
    """The one-line message naming the first extra ``command`` needs that is not installed, or None."""
    for extra in required_extras(command, args):
        absent = [m for m in EXTRA_MODULES[extra] if not has_module(m)]
        if absent:
            return (f"this command needs the {extra} extra ({_PURPOSE[extra]}; {absent[0]} is not installed): "
                    f"{install_hint(extra)}")
    return None
