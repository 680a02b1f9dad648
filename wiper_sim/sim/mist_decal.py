"""The mist's decal: the RGBA texture the renderer uploads to the thin box in front of the plate.

Pure numpy (no MuJoCo). `MistDecal(field)` reads a `mist.MistField`: its film thickness (µm) gives the alpha
through a lookup table of the opacity 1 - exp(-(h - h0)/h1) above the onset h0 (`MistConfig.opacity_onset_um`,
`opacity_scale_um`). The colour depends on the field's appearance (mist_grain.MistAppearance):
- static grain: a fixed shade of ±`MIST_SHADE` per texel that follows the grain, made once (the twin as it was);
- physical grain: no shade. The grain shows only through the opacity, which follows the local thickness, so as the
  film dries its thin parts clear first and the pattern changes (the texture decorrelates over a scan).
With a forward-scattering asymmetry g > 0 the colour in the wet window is multiplied, per call, by the brightness
factor of the camera being rendered (`shade`, from mist_light.ViewShading). Texture row 0 is the plate's top edge,
column 0 its left edge, as the field's grid (docs/CONTRACTS.md). Only the field's wet window
(`MistField.wet_window`) is rewritten between calls.
"""

from __future__ import annotations

import numpy as np

from wiper_sim.sim.mist_checks import MistError

MIST_RGB = (235, 240, 245)  # diffuse mist, slightly bluish white
MIST_SHADE = 0.06  # relative brightness variation of the mist with the speckle
ALPHA_LUT_SIZE = 4096


class MistDecal:
    """The RGBA decal of one MistField: the colour (from its grain under the static model), the alpha from its
    film per call, and per call the view's brightness factor where the mist scatters forward."""

    def __init__(self, field):
        self.field = field
        m = field.mist
        appearance = getattr(field, "appearance", None)
        self.static = appearance is None or appearance.grain == "static"
        self.view_dependent = appearance is not None and appearance.view_dependent
        self._rgba = np.zeros((field.n, field.n, 4), np.uint8)
        if self.static:
            shade = np.clip(1.0 + MIST_SHADE * (field.grain - 1.0) / max(m.grain_std, 1e-6), 0.0, None)
            for k, value in enumerate(MIST_RGB):
                self._rgba[..., k] = np.clip(value * shade, 0, 255).astype(np.uint8)
        else:
            self._rgba[..., :3] = np.asarray(MIST_RGB, np.uint8)
        # The unshaded colour, for the brightness factor of a view (float32, so shading does not accumulate).
        self._base = self._rgba[..., :3].astype(np.float32) if self.view_dependent else None
        self._lut_step = (m.opacity_onset_um + 8.0 * m.opacity_scale_um) / (ALPHA_LUT_SIZE - 1)  # µm per entry
        h = np.arange(ALPHA_LUT_SIZE) * self._lut_step
        a = 1.0 - np.exp(-np.maximum(h - m.opacity_onset_um, 0.0) / m.opacity_scale_um)
        self._alpha_lut = {False: np.round(255 * a).astype(np.uint8),
                           True: np.round(255 * (1.0 - np.sqrt(1.0 - a))).astype(np.uint8)}
        self._alpha_window = None  # the window whose alpha the internal buffer holds

    def rgba(self, out: np.ndarray | None = None, double_draw_correction: bool = False,
             shade: np.ndarray | None = None) -> np.ndarray:
        """The decal texture (n, n, 4) uint8, row 0 = the plate's top edge: mist colour (with the static grain's
        shade), alpha = opacity. `double_draw_correction`: MuJoCo draws transparent geoms twice (a shows as
        1 - (1 - a)²), so write a' = 1 - sqrt(1 - a). `shade`: the view's brightness factor (h, w) over the wet
        window (mist_light.ViewShading.factor; a view-dependent decal only), the colour there is the unshaded one
        times it. Without `out` the internal buffer is returned (reused between calls)."""
        field = self.field
        if shade is not None:
            self._shade(shade)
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

    def _shade(self, shade: np.ndarray) -> None:
        """The colour over the wet window: the unshaded colour times the view's factor (clipped to 255)."""
        window = self.field.wet_window
        if window is None:
            return
        if self._base is None:
            raise MistError("shade: this decal's mist has no forward scattering (appearance.forward_scattering_g 0)")
        i0, i1, j0, j1 = window
        shade = np.asarray(shade, np.float32)
        if shade.shape != (i1 - i0, j1 - j0):
            raise MistError(f"shade: a ({i1 - i0}, {j1 - j0}) array over the wet window is required, got {shade.shape}")
        rgb = self._base[i0:i1, j0:j1] * shade[..., None]
        np.clip(rgb, 0.0, 255.0, out=rgb)
        self._rgba[i0:i1, j0:j1, :3] = (rgb + 0.5).astype(np.uint8)
