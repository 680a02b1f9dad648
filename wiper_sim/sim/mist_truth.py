"""The true mist mask: which pixels of a camera see visible mist, the ground truth perception is scored against.

numpy and OpenCV (no MuJoCo). `TrueMask(field)` casts each pixel centre's ray of a pinhole camera onto the plane of
a `mist.MistField`'s plate and samples the field's visible mask (`MistField.visible_mask`) at the cell the
point falls in (the ray-plane map is a homography: one `cv2.warpPerspective`). Poses are 4x4 `plate_T_cam` in
metres, camera in the CV convention (x right, y down, z forward); the plate frame and the grid as in mist.py
(docs/CONTRACTS.md), lengths on the plate in mm.
"""

from __future__ import annotations

import cv2
import numpy as np

from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.sim.mist_checks import MistError, check_pose


class TrueMask:
    """The true-mask projection of one MistField."""

    def __init__(self, field):
        self.field = field

    def project(self, plate_T_cam: np.ndarray, intrinsics: CameraIntrinsics, occluded: np.ndarray | None = None,
                step: int = 1) -> np.ndarray:
        """Which pixels see visible mist: bool (H/step, W/step), row-major like the image.

        `plate_T_cam`: the camera pose in the plate frame (metres, CV convention: x right, y down, z forward).
        Each pixel centre's ray is cut with the plate's plane z = 0 (the decal's fraction of a mm is ignored) and
        the visible mask is sampled at the cell the point falls in. Pixels whose ray misses the plate, reaches it
        from behind, or is `occluded` (bool, the image's shape or the output's) are False.
        """
        pose = check_pose("plate_T_cam", plate_T_cam)
        if not isinstance(step, int) or step < 1:
            raise MistError(f"step = {step!r}: allowed: an integer >= 1")
        shape = (len(range(0, intrinsics.height, step)), len(range(0, intrinsics.width, step)))
        if occluded is not None:
            occluded = np.asarray(occluded, bool)
            if occluded.shape == (intrinsics.height, intrinsics.width) and step > 1:
                occluded = occluded[::step, ::step]
            if occluded.shape != shape:
                raise MistError(f"occluded: a bool array of shape {(intrinsics.height, intrinsics.width)} or "
                                f"{shape} is required, got {occluded.shape}")
        origin_mm = pose[:3, 3] * 1e3
        if origin_mm[2] <= 0.0:
            return np.zeros(shape, bool)  # the camera is behind the plate's plane: it sees the back face
        # The ray of output pixel (j, i) is d = plate_R_cam K^-1 (j step, i step, 1); it meets z = 0 at
        # origin - (origin_z / d_z) d. In the grid's cells (x -> column, y -> row, from the plate's corner) that
        # is a homography of the pixel, with d_z as its last row. OpenCV's nearest rounds: the -0.5 makes it the
        # cell the point falls in. Points off the grid read 0 (False).
        k = intrinsics
        pixel_to_ray = pose[:3, :3] @ np.array([[step / k.fx, 0.0, -k.cx / k.fx],
                                                [0.0, step / k.fy, -k.cy / k.fy], [0.0, 0.0, 1.0]])
        field = self.field
        cell, centre = field.cell_mm, field.size_mm / (2.0 * field.cell_mm) - 0.5
        ray_to_cell = np.array([[-origin_mm[2] / cell, 0.0, origin_mm[0] / cell + centre],
                                [0.0, origin_mm[2] / cell, centre - origin_mm[1] / cell], [0.0, 0.0, 1.0]])
        mask = cv2.warpPerspective(field.visible_mask().view(np.uint8), ray_to_cell @ pixel_to_ray, shape[::-1],
                                   flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                                   borderValue=0).view(bool)
        # Rays at or above the plane's horizon (d_z >= 0) never reach it. d_z is affine in the pixel: if the
        # image's corners are below the horizon, every pixel is.
        dz = pixel_to_ray[2]
        rows, cols = np.arange(shape[0]), np.arange(shape[1])
        if max(dz[0] * x + dz[1] * y + dz[2] for x in (0, cols[-1]) for y in (0, rows[-1])) >= 0.0:
            mask &= (dz[1] * rows + dz[2])[:, None] + (dz[0] * cols)[None, :] < 0.0
        if occluded is not None:
            mask &= ~occluded
        return mask
