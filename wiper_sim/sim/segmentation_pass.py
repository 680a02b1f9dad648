"""A segmentation render (each pixel's object id and type) drawn in another renderer's GL context.

The true mist mask's occlusion pass renders the camera's view at a quarter of its size in MuJoCo's segmentation
mode. A `mujoco.Renderer` of its own would make a second EGL context and upload the whole model into it (about
0.3-0.5 s of a trial's CPU on llvmpipe); this pass keeps only a scene of its own and draws into a corner of the
host renderer's offscreen framebuffer, which holds the camera's full-size frame between renders. Every render
draws the whole viewport afresh, so the host's frames and this pass's pixels are the same as from two contexts
(tests/test_segmentation_pass.py compares both, pixel for pixel).
"""

from __future__ import annotations

import mujoco
import numpy as np

_SEGMENT_FLAGS = (mujoco.mjtRndFlag.mjRND_SEGMENT, mujoco.mjtRndFlag.mjRND_IDCOLOR)


class SegmentationPass:
    """`render(camera_id)` -> (height, width, 2) int32: per pixel the object id and `mjtObj` type in front, (-1, -1)
    for the background, as `mujoco.Renderer`'s segmentation rendering gives them (rows top to bottom).

    `host`: a `mujoco.Renderer` whose GL and MuJoCo render contexts this pass borrows; it must outlive the pass.
    The pass's size is bounded by the model's offscreen framebuffer (`visual/global` offwidth, offheight)."""

    def __init__(self, host: mujoco.Renderer, model: mujoco.MjModel, width: int, height: int,
                 max_geom: int = 10000):
        buffer_w, buffer_h = int(model.vis.global_.offwidth), int(model.vis.global_.offheight)
        if not (0 < width <= buffer_w and 0 < height <= buffer_h):
            raise ValueError(f"segmentation pass: size {width}x{height} px is outside the model's offscreen "
                             f"framebuffer (visual/global offwidth x offheight = {buffer_w}x{buffer_h})")
        self.host = host
        self.model = model
        self.width, self.height = int(width), int(height)
        self.scene = mujoco.MjvScene(model=model, maxgeom=max_geom)
        self.option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._rgb = np.empty((self.height, self.width, 3), np.uint8)

    def render(self, data: mujoco.MjData, camera_id: int) -> np.ndarray:
        if self.host._mjr_context is None:
            raise RuntimeError("segmentation pass: its host renderer is closed")
        self._camera.fixedcamid = int(camera_id)
        # The scene is updated with the segmentation flags off and drawn with them on, as mujoco.Renderer does.
        mujoco.mjv_updateScene(self.model, data, self.option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL.value,
                               self.scene)
        saved = self.scene.flags.copy()
        try:
            for flag in _SEGMENT_FLAGS:
                self.scene.flags[flag] = True
            if self.host._gl_context:
                self.host._gl_context.make_current()
            mujoco.mjr_render(self._rect, self.scene, self.host._mjr_context)
            mujoco.mjr_readPixels(self._rgb, None, self._rect, self.host._mjr_context)
        finally:
            np.copyto(self.scene.flags, saved)
        return np.flipud(self._decode(self._rgb))  # GL's rows run bottom to top

    def _decode(self, rgb: np.ndarray) -> np.ndarray:
        """The id colour (segid + 1, 0 for the background) of each pixel -> (object id, object type)."""
        wide = rgb.astype(np.uint32)
        segid = wide[..., 0] + wide[..., 1] * (1 << 8) + wide[..., 2] * (1 << 16)
        ngeom = self.scene.ngeom
        table = np.full((ngeom + 1, 2), -1, np.int32)
        geoms = [g for g in self.scene.geoms[:ngeom] if g.segid != -1]
        rows = np.array([g.segid + 1 for g in geoms], np.int32)
        table[rows, 0] = np.array([g.objid for g in geoms], np.int32)
        table[rows, 1] = np.array([g.objtype for g in geoms], np.int32)
        return table[segid]
