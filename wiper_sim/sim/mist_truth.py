"""The true mist mask: which pixels of a camera see visible mist, the ground truth perception is scored against.

Pure numpy (no MuJoCo). `TrueMask(field)` casts each pixel centre's ray of a pinhole camera onto the plane of a
`mist.MistField`'s plate and samples the field's visible mask (`MistField.visible_thickness_um`) at the nearest
cell. Poses are 4x4 `plate_T_cam` in metres, camera in the CV convention (x right, y down, z forward); the plate
frame and the grid as in mist.py (docs/CONTRACTS.md), lengths on the plate in mm.
"""

from __future__ import annotations

import numpy as np

from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.sim.mist_checks import MistError, check_pose


class TrueMask:
    """The true-mask projection of one MistField (it keeps a bordered copy of the visible mask between calls)."""

    def __init__(self, field):
        self.field = field
        self._padded = np.zeros((field.n + 2, field.n + 2), bool)

    def _padded_visible(self) -> np.ndarray:
        """The visible mask with a one-cell False border (n + 2, n + 2): indices off the plate land on it."""
        field = self.field
        np.greater_equal(field.film_um, field.visible_thickness_um, out=self._padded[1:-1, 1:-1])
        return self._padded

    def project(self, plate_T_cam: np.ndarray, intrinsics: CameraIntrinsics, occluded: np.ndarray | None = None,
                step: int = 1) -> np.ndarray:
        """Which pixels see visible mist: bool (H/step, W/step), row-major like the image.

        `plate_T_cam`: the camera pose in the plate frame (metres, CV convention: x right, y down, z forward).
        Each pixel centre's ray is cut with the plate's plane z = 0 (the decal's fraction of a mm is ignored) and
        the visible mask is sampled at the nearest cell. Pixels whose ray misses the plate, reaches it from
        behind, or is `occluded` (bool, the image's shape or the output's) are False.
        """
        field = self.field
        pose = check_pose("plate_T_cam", plate_T_cam)
        if not isinstance(step, int) or step < 1:
            raise MistError(f"step = {step!r}: allowed: an integer >= 1")
        xn = ((np.arange(0, intrinsics.width, step) - intrinsics.cx) / intrinsics.fx).astype(np.float32)
        yn = ((np.arange(0, intrinsics.height, step) - intrinsics.cy) / intrinsics.fy).astype(np.float32)
        shape = (yn.size, xn.size)
        origin = pose[:3, 3] * 1e3  # mm
        if origin[2] <= 0.0:
            return np.zeros(shape, bool)  # the camera is behind the plate's plane: it sees the back face
        f32 = np.float32
        r = pose[:3, :3]
        # Unnormalised ray directions d = R (xn, yn, 1): each component is a row term plus a column term.
        dz = (f32(r[2, 1]) * yn + f32(r[2, 2]))[:, None] + (f32(r[2, 0]) * xn)[None, :]
        front = dz < 0.0
        t = np.zeros(shape, f32)
        np.divide(f32(-origin[2]), dz, out=t, where=front)  # ray length to z = 0, in units of d
        padded = self._padded_visible()
        index = None
        # Column and row in cells, +1 for the False border of the padded mask: x -> j + 1, y -> i + 1.
        for k, sign, offset in ((0, 1.0, origin[0] + field.size_mm / 2), (1, -1.0, field.size_mm / 2 - origin[1])):
            scale = sign / field.cell_mm
            c = (f32(scale * r[k, 1]) * yn + f32(scale * r[k, 2]))[:, None] + (f32(scale * r[k, 0]) * xn)[None, :]
            c *= t
            c += f32(offset / field.cell_mm + 1.0)
            np.clip(c, 0.0, field.n + 1.0, out=c)
            cell = c.astype(np.int32)
            np.minimum(cell, field.n + 1, out=cell)
            if index is None:
                index = cell
            else:
                cell *= field.n + 2
                index += cell
        mask = np.take(padded.ravel(), index)
        mask &= front
        if occluded is not None:
            occluded = np.asarray(occluded, bool)
            if occluded.shape == (intrinsics.height, intrinsics.width) and step > 1:
                occluded = occluded[::step, ::step]
            if occluded.shape != shape:
                raise MistError(f"occluded: a bool array of shape {(intrinsics.height, intrinsics.width)} or "
                                f"{shape} is required, got {occluded.shape}")
            mask &= ~occluded
        return mask
