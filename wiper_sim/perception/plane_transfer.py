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
    # Every map entry in a local: the compiler then keeps them in registers (it cannot tell that writes to `out`
    # leave the maps unchanged). The arithmetic is written out in the order the loop form summed it.
    m00, m01, m02 = ray_map[0, 0], ray_map[0, 1], ray_map[0, 2]
    m10, m11, m12 = ray_map[1, 0], ray_map[1, 1], ray_map[1, 2]
    m20, m21, m22 = ray_map[2, 0], ray_map[2, 1], ray_map[2, 2]
    o0, o1, o2 = origin[0], origin[1], origin[2]
    c0, c1, c2 = point[0], point[1], point[2]
    n0, n1, n2 = normal[0], normal[1], normal[2]
    y0, y1, y2 = y_axis[0], y_axis[1], y_axis[2]
    z0, z1, z2 = z_axis[0], z_axis[1], z_axis[2]
    x0, x1, x2 = x_axis[0], x_axis[1], x_axis[2]
    p00, p01, p02 = project[0, 0], project[0, 1], project[0, 2]
    p10, p11, p12 = project[1, 0], project[1, 1], project[1, 2]
    p20, p21, p22 = project[2, 0], project[2, 1], project[2, 2]
    q0, q1, q2 = project_offset[0], project_offset[1], project_offset[2]
    t00, t01, t02 = to_crop[0, 0], to_crop[0, 1], to_crop[0, 2]
    t10, t11, t12 = to_crop[1, 0], to_crop[1, 1], to_crop[1, 2]
    plane_d = 0.0 + (c0 - o0) * n0
    plane_d += (c1 - o1) * n1
    plane_d += (c2 - o2) * n2
    n_y = 0.0 + n0 * y0 + n1 * y1 + n2 * y2
    n_z = 0.0 + n0 * z0 + n1 * z1 + n2 * z2
    n_x = 0.0 + n0 * x0 + n1 * x1 + n2 * x2
    for p in range(n):
        u0, u1, u2 = pixels[0, p], pixels[1, p], pixels[2, p]
        r0 = m00 * u0 + m01 * u1 + m02 * u2
        r1 = m10 * u0 + m11 * u1 + m12 * u2
        r2 = m20 * u0 + m21 * u1 + m22 * u2
        along = plane_d / (n0 * r0 + n1 * r1 + n2 * r2)
        rel0 = o0 + r0 * along - c0
        rel1 = o1 + r1 * along - c1
        rel2 = o2 + r2 * along - c2
        a = 0.0 + y0 * rel0 + y1 * rel1 + y2 * rel2
        b = 0.0 + z0 * rel0 + z1 * rel1 + z2 * rel2
        if abs(a) < abs(b):
            a *= grow_vertical
        else:
            b *= grow_horizontal
        w = -(a * n_y + b * n_z) / n_x
        e0 = c0 + y0 * a + z0 * b + x0 * w
        e1 = c1 + y1 * a + z1 * b + x1 * w
        e2 = c2 + y2 * a + z2 * b + x2 * w
        h0 = q0 + p00 * e0 + p01 * e1 + p02 * e2
        h1 = q1 + p10 * e0 + p11 * e1 + p12 * e2
        h2 = q2 + p20 * e0 + p21 * e1 + p22 * e2
        u, v = h0 / h2, h1 / h2
        out[0, p] = t00 * u + t01 * v + t02
        out[1, p] = t10 * u + t11 * v + t12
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
