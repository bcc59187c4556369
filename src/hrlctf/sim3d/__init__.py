"""The 3D physics simulation of the CTF game (MuJoCo): world, robot controllers, CTF emulator and planner.

See ``docs/sim3d.md``. Importing this package sets ``MUJOCO_GL=egl`` (headless rendering) when the variable
is unset and MuJoCo has not been imported yet; set ``MUJOCO_GL=osmesa`` to use OSMesa instead. MuJoCo is an
optional dependency (``pip install 'hrlctf[sim3d]'``) needed by the world and the renderer only: the
messages, the emulator and the planner import without it. PPO fine-tuning of a 2D run in 3D is
:func:`hrlctf.sim3d.finetune.finetune` (import it from there: it needs torch).
"""

from __future__ import annotations

import os
import sys

if "mujoco" not in sys.modules:
    os.environ.setdefault("MUJOCO_GL", "egl")

from .config import SimConfig  # noqa: E402
from .match import MatchVideo, Sim3DMatch, run_match  # noqa: E402
from .messages import Ack, Disable, Fault, GameEvent, GpsFix, Outcome, RobotStatus, Waypoint  # noqa: E402
from .vector_env import Sim3DVectorEnv  # noqa: E402
from .world import FieldGrid, World, build_world  # noqa: E402

__all__ = [
    "SimConfig", "World", "FieldGrid", "build_world", "Sim3DMatch", "MatchVideo", "run_match",
    "GpsFix", "Waypoint", "Ack", "RobotStatus", "Disable", "GameEvent", "Fault", "Outcome", "Sim3DVectorEnv",
]
