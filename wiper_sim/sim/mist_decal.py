"""The mist's decal: the RGBA texture the renderer uploads to the thin box in front of the plate.

Pure numpy (no MuJoCo). `MistDecal(field)` reads a `mist.MistField`: its grain (fixed at construction) gives the
mist colour's shading, its film thickness (µm) the alpha through a lookup table of the opacity
1 - exp(-(h - h0)/h1) above the onset h0 (`MistConfig.opacity_onset_um`, `opacity_scale_um`). Texture row 0 is the
plate's top edge, column 0 its left edge, as the field's grid (docs/CONTRACTS.md). Only the field's wet window
(`MistField.wet_window`) is rewritten between calls.
"""

from __future__ import annotations

import numpy as np

from wiper_sim.sim.mist_checks import MistError

MIST_RGB = (235, 240, 245)  # diffuse mist, slightly bluish white
MIST_SHADE = 0.06  # relative brightness variation of the mist with the speckle
ALPHA_LUT_SIZE = 4096


class MistDecal:
    """The RGBA decal of one MistField: the colour from its grain, once; the alpha from its film, per call."""

    def __init__(self, field):
        self.field = field
        m = field.mist
        shade = np.clip(1.0 + MIST_SHADE * (field.grain - 1.0) / max(m.grain_std, 1e-6), 0.0, None)
        self._rgba = np.zeros((field.n, field.n, 4), np.uint8)
        for k, value in enumerate(MIST_RGB):
            self._rgba[..., k] = np.clip(value * shade, 0, 255).astype(np.uint8)
        self._lut_step = (m.opacity_onset_um + 8.0 * m.opacity_scale_um) / (ALPHA_LUT_SIZE - 1)  # µm per entry
        h = np.arange(ALPHA_LUT_SIZE) * self._lut_step
        a = 1.0 - np.exp(-np.maximum(h - m.opacity_onset_um, 0.0) / m.opacity_scale_um)
        self._alpha_lut = {False: np.round(255 * a).astype(np.uint8),
                           True: np.round(255 * (1.0 - np.sqrt(1.0 - a))).astype(np.uint8)}
        self._alpha_window = None  # the window whose alpha the internal buffer holds

    def rgba(self, out: np.ndarray | None = None, double_draw_correction: bool = False) -> np.ndarray:
        """The decal texture (n, n, 4) uint8, row 0 = the plate's top edge: mist colour with the grain, alpha =
        opacity. `double_draw_correction`: MuJoCo draws transparent geoms twice (a shows as 1 - (1 - a)²), so
        write a' = 1 - sqrt(1 - a). Without `out` the internal buffer is returned (reused between calls)."""
        field = self.field
        n = field.n
        lut = self._alpha_lut[bool(double_draw_correction)]
        if out is None:
            buf, full = self._rgba, False
        else:
            if out.shape != (n, n, 4) or out.dtype != np.uint8:
                raise MistError(f"out: a ({n}, {n}, 4) uint8 array is required, got {out.shape} {out.dtype}")
            out[..., :3] = self._rgba[..., :3]
            buf, full = out, True
        window = field.wet_window
        if full or window is None:
            buf[..., 3] = 0
        elif self._alpha_window is not None and self._alpha_window != window:
            a = self._alpha_window
            buf[a[0]:a[1], a[2]:a[3], 3] = 0
        if window is not None:
            i0, i1, j0, j1 = window
            index = np.minimum(field.film_um[i0:i1, j0:j1] * (1.0 / self._lut_step), ALPHA_LUT_SIZE - 1)
            buf[i0:i1, j0:j1, 3] = lut[index.astype(np.intp)]
        if out is None:
            self._alpha_window = window
        return buf
