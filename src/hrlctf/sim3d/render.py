"""Headless rendering of the 3D world and video files.

MuJoCo renders offscreen through EGL or OSMesa, chosen by the ``MUJOCO_GL`` environment variable before
``mujoco`` is imported (:mod:`hrlctf.sim3d` sets ``egl`` when it is unset). :func:`check_rendering` tries
the backend in a subprocess with a timeout, so a missing or broken GL stack gives a :class:`RenderError`
that says which Debian packages to install, never a hang. :class:`Camera` renders one camera of a
:class:`~hrlctf.sim3d.world.World`; :class:`VideoWriter` streams frames to an ``.mp4`` (imageio-ffmpeg) or
``.gif`` (Pillow) file.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from .world import World, import_mujoco

__all__ = ["RenderError", "check_rendering", "Camera", "VideoWriter", "GL_HELP"]

#: What to do when no GL backend works.
GL_HELP = ("install a headless OpenGL backend, e.g. `apt-get install -y libegl1 libgl1-mesa-dri` for EGL "
           "(MUJOCO_GL=egl) or `apt-get install -y libosmesa6` for OSMesa (MUJOCO_GL=osmesa)")

_PROBE = """
import mujoco
m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom type="box" size="1 1 1"/></worldbody></mujoco>')
d = mujoco.MjData(m)
r = mujoco.Renderer(m, 16, 16)
r.update_scene(d)
img = r.render()
assert img.shape == (16, 16, 3)
r.close()
print("ok")
"""

_checked: dict[str, bool] = {}


class RenderError(RuntimeError):
    """Offscreen rendering or video writing is not possible here; the message says what to install."""


def check_rendering(timeout: float = 60.0) -> str:
    """Check (once per backend and process) that MuJoCo can render offscreen with ``MUJOCO_GL``; returns
    the backend's name or raises :class:`RenderError` saying what to install. Runs in a subprocess with a
    ``timeout`` so a broken driver cannot hang the caller."""
    if "MUJOCO_GL" not in os.environ and "mujoco" in sys.modules:
        raise RenderError("MUJOCO_GL is not set and mujoco was imported before hrlctf.sim3d, so MuJoCo would use a "
                          "window (GLFW); set MUJOCO_GL=egl (or osmesa) in the environment, or import hrlctf.sim3d "
                          "first")
    backend = os.environ.get("MUJOCO_GL", "egl")
    if backend not in ("egl", "osmesa", "glfw"):
        raise RenderError(f"MUJOCO_GL = {backend!r} is not allowed; expected egl or osmesa (headless) or glfw")
    if _checked.get(backend):
        return backend
    env = dict(os.environ, MUJOCO_GL=backend)
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
                              timeout=timeout, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise RenderError(f"MuJoCo's {backend} rendering did not answer within {timeout:g} s; {GL_HELP}") from None
    if proc.returncode != 0 or "ok" not in proc.stdout:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
        raise RenderError(f"MuJoCo cannot render offscreen with MUJOCO_GL={backend} ({tail[0]}); {GL_HELP}")
    _checked[backend] = True
    return backend


class Camera:
    """Renders camera ``name`` of ``world`` (``overhead``, ``oblique`` or ``<uav>_cam``) at ``width x height``."""

    def __init__(self, world: World, name: str = "overhead", width: int = 480, height: int = 480):
        mujoco = import_mujoco()

        for label, v in (("width", width), ("height", height)):
            if not isinstance(v, int) or not 16 <= v <= 2048:
                raise ValueError(f"{label} = {v!r} is not allowed; expected an integer number of pixels in 16..2048")
        cams = [mujoco.mj_id2name(world.model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(world.model.ncam)]
        if name not in cams:
            raise ValueError(f"camera {name!r} is not in the world; expected one of {', '.join(cams)}")
        ow, oh = int(world.model.vis.global_.offwidth), int(world.model.vis.global_.offheight)
        if width > ow or height > oh:
            raise ValueError(f"{width}x{height} is larger than the world's offscreen buffer {ow}x{oh}; build the "
                             "world with a larger offscreen size")
        self.world = world
        self.name = name
        try:
            self.renderer = mujoco.Renderer(world.model, height, width)
        except Exception as e:  # the GL context could not be made
            raise RenderError(f"MuJoCo cannot render offscreen with MUJOCO_GL={os.environ.get('MUJOCO_GL')} "
                              f"({type(e).__name__}: {e}); {GL_HELP}") from None
        self._opt = mujoco.MjvOption()

    def render(self) -> np.ndarray:
        """The camera's current view, (height, width, 3) uint8."""
        self.renderer.update_scene(self.world.data, camera=self.name, scene_option=self._opt)
        return self.renderer.render()

    def close(self) -> None:
        """Free the GL context (may be called more than once)."""
        r = getattr(self, "renderer", None)
        if r is not None:
            r.close()
            self.renderer = None


class VideoWriter:
    """Streams RGB frames to ``path`` (``.mp4`` with imageio-ffmpeg, or ``.gif``) at ``fps`` frames per second."""

    def __init__(self, path: str | Path, fps: float = 20.0):
        import imageio.v2 as imageio

        self.path = Path(path)
        suffix = self.path.suffix.lower()
        if suffix not in (".mp4", ".gif"):
            raise ValueError(f"video path {str(self.path)!r} is not allowed; expected a .mp4 or .gif file name")
        if not isinstance(fps, (int, float)) or not 0 < fps <= 120:
            raise ValueError(f"fps = {fps!r} is not allowed; expected a number in (0, 120]")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.frames = 0
        if suffix == ".mp4":
            try:
                import imageio_ffmpeg  # noqa: F401
            except ImportError:
                raise RenderError("writing .mp4 needs imageio-ffmpeg: pip install 'hrlctf[sim3d]' (or imageio-ffmpeg), "
                                  "or write a .gif") from None
            self._w = imageio.get_writer(self.path, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                         quality=6, macro_block_size=1, ffmpeg_log_level="error")
        else:
            self._w = imageio.get_writer(self.path, format="GIF", mode="I", duration=1000.0 / fps, loop=0)

    def append(self, frame: np.ndarray) -> None:
        """Add one (H, W, 3) uint8 frame."""
        self._w.append_data(np.asarray(frame, np.uint8))
        self.frames += 1

    def close(self) -> Path:
        """Finish the file; returns its path."""
        if self._w is not None:
            self._w.close()
            self._w = None
        return self.path
