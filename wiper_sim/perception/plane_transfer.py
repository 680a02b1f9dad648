"""The grain fit's inner loop, compiled (numba, cached beside this file): frame j's textured pixels carried through
the plate's plane, the drying arms' shrink applied on it, and projected into frame i.

`parallax.PairResiduals.pair_sources` runs this for every pair at every evaluation of the fit (tens of thousands of
pixels, a few hundred evaluations a scan). As numpy it was a dozen passes over (3, n) arrays; here it is one pass,
each pixel's arithmetic in registers. The maps are composed once per pair by the caller, so the numbers are numpy's
to rounding (tests/test_perception_texture.py holds them to 1e-9 px).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, error_model="numpy")
def transfer_with_shrink(pixels, ray_map, origin, point, normal, y_axis, z_axis, x_axis, grow_vertical,
                         grow_horizontal, project, project_offset, to_crop):
    """(2, n) px: where frame j's pixels were in frame i's crop, through the plane and the arms' shrink.

    pixels (3, n): frame j's textured pixels, homogeneous, in its scaled image. ray_map (3, 3): pixel -> viewing ray
    in the world (R_j K⁻¹ times frame j's rolling-shutter map); origin (3,): frame j's camera centre (world m).
    point, normal (3,): the plane. y_axis, z_axis, x_axis (3,): the stage's axes (the arms lie along y and z); a
    point at (a, b) on the arms' axes sits at (a·grow_vertical, b) on the vertical arm (|a| < |b|), else at
    (a, b·grow_horizontal), moved back onto the plane along x. project (3, 3) and project_offset (3,): world ->
    frame i's pixels (K R_iᵀ, K (−R_iᵀ t_i)); to_crop (3, 3): frame i's scaled image -> its crop (affine)."""
    n = pixels.shape[1]
    out = np.empty((2, n))
    plane_d = 0.0
    n_y, n_z, n_x = 0.0, 0.0, 0.0
    for c in range(3):
        plane_d += (point[c] - origin[c]) * normal[c]
        n_y += normal[c] * y_axis[c]
        n_z += normal[c] * z_axis[c]
        n_x += normal[c] * x_axis[c]
    ray = np.empty(3)
    earlier = np.empty(3)
    for p in range(n):
        for r in range(3):
            ray[r] = ray_map[r, 0] * pixels[0, p] + ray_map[r, 1] * pixels[1, p] + ray_map[r, 2] * pixels[2, p]
        along = plane_d / (normal[0] * ray[0] + normal[1] * ray[1] + normal[2] * ray[2])
        a = 0.0
        b = 0.0
        for c in range(3):
            rel = origin[c] + ray[c] * along - point[c]
            a += y_axis[c] * rel
            b += z_axis[c] * rel
        if abs(a) < abs(b):
            a *= grow_vertical
        else:
            b *= grow_horizontal
        w = -(a * n_y + b * n_z) / n_x
        for c in range(3):
            earlier[c] = point[c] + y_axis[c] * a + z_axis[c] * b + x_axis[c] * w
        h0 = project_offset[0]
        h1 = project_offset[1]
        h2 = project_offset[2]
        for c in range(3):
            h0 += project[0, c] * earlier[c]
            h1 += project[1, c] * earlier[c]
            h2 += project[2, c] * earlier[c]
        u, v = h0 / h2, h1 / h2
        out[0, p] = to_crop[0, 0] * u + to_crop[0, 1] * v + to_crop[0, 2]
        out[1, p] = to_crop[1, 0] * u + to_crop[1, 1] * v + to_crop[1, 2]
    return out


def warm_up() -> float:
    """Load the transfer for the argument types pair_sources passes (compiling it on a machine's first run, a few
    seconds; from numba's cache after that). Returns wall s."""
    import time

    start = time.perf_counter()
    axis = np.array([1.0, 0.0, 0.0])
    transfer_with_shrink(np.ones((3, 2)), np.eye(3), np.zeros(3), axis, axis, np.array([0.0, 1.0, 0.0]),
                         np.array([0.0, 0.0, 1.0]), axis, 1.0, 1.0, np.eye(3), np.ones(3), np.eye(3))
    return time.perf_counter() - start
