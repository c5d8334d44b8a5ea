"""Offscreen multi-camera rendering, headless through EGL by default.

Render quality is a named setting (:data:`RENDER_QUALITY`): on CPU machines (Mesa llvmpipe) the
shadow pass dominates: at 384x320, 4096 shadow maps give ~10 renders/s and no shadows ~200/s.
``fast`` (the default) turns shadows and reflections off; ``quality`` keeps them; ``draft`` is
``fast`` without multisample anti-aliasing (MuJoCo's 4x ``offsamples``), which halves the cost of
a CPU render again (a 384x320 scene view 14 -> 7 ms on a 2-core AMD EPYC VM) at the price of
aliased edges. Segmentation ids are the same with or without multisampling (checked on Mesa
llvmpipe for every camera of a map-nav scene, ``tests/test_render.py``).
The GL backend is chosen by ``MUJOCO_GL`` (``uniwam_sim`` sets ``egl`` unless it is already set).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import mujoco
import numpy as np

from .errors import check_name

__all__ = ["RENDER_QUALITY", "RENDER_QUALITY_HELP", "RenderQuality", "Renderer"]


@dataclass(frozen=True)
class RenderQuality:
    shadows: bool
    reflections: bool
    skybox: bool = False
    multisample: bool = True  # False: render with 0 offscreen samples instead of the model's


RENDER_QUALITY = {
    "fast": RenderQuality(shadows=False, reflections=False),
    "quality": RenderQuality(shadows=True, reflections=True),
    "draft": RenderQuality(shadows=False, reflections=False, multisample=False),
}
RENDER_QUALITY_HELP = "fast: no shadows; quality: shadows, reflections; draft: fast without anti-aliasing"


def _ensure_headless_backend() -> None:
    """Use EGL when mujoco was imported before uniwam_sim without MUJOCO_GL on a headless box.

    MuJoCo picks its GL backend once, when ``mujoco.rendering.classic.gl_context`` is imported; with
    MUJOCO_GL unset it picks GLFW, which cannot open a context without a display.
    """
    import sys

    from mujoco.rendering.classic import gl_context

    if sys.platform.startswith("linux") and gl_context._MUJOCO_GL in ("", "glfw") and not os.environ.get("DISPLAY"):
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
        from mujoco.egl import GLContext

        gl_context.GLContext = GLContext


class Renderer:
    """Renders named cameras of one model into uint8 (H, W, 3) arrays.

    One ``mujoco.Renderer`` per image size; scene flags follow ``quality``. ``segmentation``
    renders (H, W) int32 body ids (-1 for background) of the given cameras.
    """

    def __init__(self, model: mujoco.MjModel, width: int = 384, height: int = 320, quality: str = "fast"):
        self.quality = RENDER_QUALITY[check_name("render quality", quality, RENDER_QUALITY)]
        if width <= 0 or height <= 0 or width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(
                f"image size {width}x{height} must be positive and within the offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}"
            )
        self.model = model
        self.width, self.height = width, height
        _ensure_headless_backend()
        self._rgb = self._new_renderer()
        self._seg: mujoco.Renderer | None = None
        self._apply_flags(self._rgb)
        self._cam_ids: dict[str, int] = {}

    def _new_renderer(self) -> mujoco.Renderer:
        """A mujoco.Renderer at this size; without multisampling the model's ``offsamples`` is
        set to 0 while its GL context is made (the context reads it once) and then restored."""
        q = self.model.vis.quality
        samples = q.offsamples
        if not self.quality.multisample:
            q.offsamples = 0
        try:
            return mujoco.Renderer(self.model, height=self.height, width=self.width)
        finally:
            q.offsamples = samples

    def _apply_flags(self, r: mujoco.Renderer) -> None:
        flags = r.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.quality.shadows
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = self.quality.reflections
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = self.quality.skybox

    def camera_id(self, name: str) -> int:
        if name not in self._cam_ids:
            cid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            if cid < 0:
                valid = [self.model.camera(i).name for i in range(self.model.ncam)]
                check_name("camera", name, valid)
            self._cam_ids[name] = cid
        return self._cam_ids[name]

    def render(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        """RGB image (H, W, 3) uint8 of ``camera`` for the current ``data`` (after mj_forward)."""
        self._rgb.update_scene(data, camera=self.camera_id(camera))
        self._apply_flags(self._rgb)
        return self._rgb.render()

    def render_many(self, data: mujoco.MjData, cameras: dict[str, str]) -> dict[str, np.ndarray]:
        """{key: image} for a mapping key -> camera name (e.g. role -> camera)."""
        return {key: self.render(data, cam) for key, cam in cameras.items()}

    def segmentation(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        """(H, W) int32 geom ids (-1 background)."""
        if self._seg is None:
            self._seg = self._new_renderer()
            self._seg.enable_segmentation_rendering()
        self._seg.update_scene(data, camera=self.camera_id(camera))
        seg = self._seg.render()  # (H, W, 2): object id, object type
        ids = seg[..., 0].astype(np.int32)
        ids[seg[..., 1] != int(mujoco.mjtObj.mjOBJ_GEOM)] = -1
        return ids

    def close(self) -> None:
        for r in (self._rgb, self._seg):
            if r is not None:
                r.close()
        self._seg = None

    def __del__(self):  # renderers hold GL contexts; free them promptly
        try:
            self.close()
        except Exception:
            pass
