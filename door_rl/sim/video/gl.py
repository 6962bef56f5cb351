"""The OpenGL context video frames are drawn in (see `door_rl.sim.video`): `Offscreen`, a context
of MUJOCO_GL's backend (EGL where MUJOCO_GL is unset and there is no display) with MuJoCo's
offscreen buffer; `RenderUnavailable` where none can be made, and `gl_unavailable_reason` to ask
without raising. The failure is remembered in this module, once for the process, and never
retried (after one failed context MuJoCo aborts the process on the next attempt).

Layer: sim (plain MuJoCo on the CPU). May import door_rl.robot, door_rl.expert, door_rl.deploy,
door_rl.validation, mujoco, numpy and PIL; no jax of its own, nothing of the MJX tasks.
"""

from __future__ import annotations

import os
import sys

import mujoco
import numpy as np


class RenderUnavailable(RuntimeError):
    """No OpenGL context could be made here (a headless machine without EGL or OSMesa); the message says why."""


# ----------------------------------------------------------------------------- OpenGL
_GL_FAILURE: str | None = None  # why the process could not make a context (never retried)


def _backend() -> str:
    """The OpenGL backend a context will be made with, in words."""
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    headless = not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if not chosen and headless and sys.platform.startswith("linux"):
        return "egl (MUJOCO_GL unset, no display)"
    return f"MUJOCO_GL={chosen or '(unset)'}"


def _context_class():
    """The GLContext class to use: MUJOCO_GL's (MuJoCo's choice when it was imported), or EGL where
    MUJOCO_GL is unset and there is no display (MuJoCo would try GLFW, which needs one)."""
    if _backend().startswith("egl (MUJOCO_GL unset"):
        from mujoco.egl import GLContext

        return GLContext
    if not hasattr(mujoco, "GLContext"):  # MUJOCO_GL=disable (or a backend that failed to import)
        raise RuntimeError("MuJoCo was imported with rendering disabled (MUJOCO_GL)")
    return mujoco.GLContext


class Offscreen:
    """An OpenGL context with MuJoCo's offscreen buffer, for one model at a time."""

    def __init__(self, width: int, height: int):
        global _GL_FAILURE
        if _GL_FAILURE is not None:
            raise RenderUnavailable(_GL_FAILURE)
        self.width, self.height = width, height
        self._gl = self._con = None
        backend = _backend()
        try:
            self._gl = _context_class()(width, height)
            self._gl.make_current()
            probe = mujoco.MjModel.from_xml_string(
                f'<mujoco><visual><global offwidth="{width}" offheight="{height}"/></visual></mujoco>')
            self._con = mujoco.MjrContext(probe, mujoco.mjtFontScale.mjFONTSCALE_100)
        except Exception as err:  # noqa: BLE001 (which error depends on the backend)
            reason = str(err).splitlines()[0].rstrip(". ") if str(err) else ""
            _GL_FAILURE = (f"no OpenGL context could be made for rendering ({backend}): {type(err).__name__}: "
                           f"{reason}. On a headless Linux machine set "
                           f"MUJOCO_GL=egl (or osmesa) before MuJoCo is imported, with libEGL (or OSMesa) installed.")
            raise RenderUnavailable(_GL_FAILURE) from err
        self._model = None
        self._scn = self._opt = self._pert = None

    def use(self, model: mujoco.MjModel) -> None:
        if model is self._model:
            return
        self._gl.make_current()
        self._con.free()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scn = mujoco.MjvScene(model, maxgeom=2000)
        self._opt, self._pert = mujoco.MjvOption(), mujoco.MjvPerturb()
        self._model = model

    def render(self, model, data, camera, width: int, height: int, shadows: bool = True) -> np.ndarray:
        """[height, width, 3] uint8 of the scene (at most the context's size)."""
        self.use(model)
        self._gl.make_current()
        mujoco.mjv_updateScene(model, data, self._opt, self._pert, camera, mujoco.mjtCatBit.mjCAT_ALL, self._scn)
        self._scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(shadows)
        self._scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        rect = mujoco.MjrRect(0, 0, width, height)
        rgb = np.empty((height, width, 3), np.uint8)
        mujoco.mjr_render(rect, self._scn, self._con)
        mujoco.mjr_readPixels(rgb, None, rect, self._con)
        return np.flipud(rgb).copy()

    def close(self) -> None:
        if self._gl is not None:
            try:
                self._gl.make_current()
                if self._con is not None:
                    self._con.free()
                self._gl.free()
            except Exception:  # noqa: BLE001 (closing at exit)
                pass
            self._gl = self._con = None


def gl_unavailable_reason(width: int = 64, height: int = 48) -> str | None:
    """None where an OpenGL context can be made here, else why not (tried once per process)."""
    try:
        Offscreen(width, height).close()
    except RenderUnavailable as err:
        return str(err)
    return None

__all__ = ["Offscreen", "RenderUnavailable", "gl_unavailable_reason"]
