"""Arm lengths of the misted cross from a mask, as in the paper: the cross's two major axes are intersected with
the mask's contour, and the distance between the two intersections on an axis is that arm's length.

Image conventions: pixel (u, v), u right, v down. The "horizontal" arm is the one within 40 degrees of the image
u axis, the "vertical" arm the one within 40 degrees of the v axis. Half-arms are named by image side: "left"
(-u), "right" (+u), "up" (-v), "down" (+v). Millimetres come from back-projecting the endpoints onto a plane:
by default the plane perpendicular to the optical axis at `depth_m` (the paper's L at distance r), or any plane
given in the camera frame (CV convention, metres).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.perception.offset_histogram import offset_concentrations

HALVES = ("left", "right", "up", "down")
NAN = float("nan")


@dataclass
class CrossMeasurement:
    """One frame's cross. Lengths in px (image) and mm (on the back-projection plane); NaN where not measured.

    valid: both arms measured, neither cut by the image border, the blob is a cross. h_valid / v_valid say the same
    per arm. `reason` explains any invalid part ("" when valid). `cut[half]` is True when that half-arm's endpoint
    touches the image border (its length is then a lower bound only). Axis directions are unit (du, dv) vectors:
    axis_h points to +u (right), axis_v to +v (down).
    """

    valid: bool
    reason: str = ""
    centre_px: np.ndarray | None = None
    axis_h: np.ndarray | None = None
    axis_v: np.ndarray | None = None
    endpoints_px: dict = field(default_factory=dict)
    half_lengths_px: dict = field(default_factory=dict)
    half_lengths_mm: dict = field(default_factory=dict)
    cut: dict = field(default_factory=dict)
    L_h_px: float = NAN
    L_v_px: float = NAN
    L_h_mm: float = NAN
    L_v_mm: float = NAN
    width_h_px: float = NAN
    width_v_px: float = NAN
    h_valid: bool = False
    v_valid: bool = False

    @property
    def mist_visible(self) -> bool:
        """The mask holds a mist blob large enough to measure, whether or not it is cross-shaped."""
        return not self.reason.startswith(NO_MIST)


NO_MIST = "no mist visible"


def _invalid(reason: str) -> CrossMeasurement:
    return CrossMeasurement(valid=False, reason=reason)


def _band(points: np.ndarray, angle: float, bin_px: float = 2.0):
    """Histogram of the points' offsets normal to direction `angle`: (energy, centre offset, band width px)."""
    d = np.array([np.cos(angle), np.sin(angle)])
    w = points @ np.array([-d[1], d[0]])
    lo = w.min()
    hist = np.bincount(((w - lo) / bin_px).astype(np.int64)).astype(np.float64)
    return hist, lo


def _best_angle(points: np.ndarray, centre_deg: float, half_range_deg: float = 40.0) -> float:
    """Direction (rad) along which the points' normal-offset histogram (`_band`'s, 3-bin smoothed) is most
    concentrated (sum of squares): every direction of a grid in one compiled call (perception/offset_histogram.py)."""
    def best(angles):
        normals = np.array([[-np.sin(a), np.cos(a)] for a in angles])
        return angles[int(np.argmax(offset_concentrations(points, normals, 2.0)))]

    a0 = best(np.deg2rad(np.arange(centre_deg - half_range_deg, centre_deg + half_range_deg + 0.1, 2.0)))
    return float(best(a0 + np.deg2rad(np.arange(-2.0, 2.01, 0.25))))


def _arm_line(points: np.ndarray, angle: float):
    """(point on the arm's centre line, unit direction, band width px) of the arm along `angle`."""
    hist, lo = _band(points, angle)
    hist = np.convolve(hist, np.ones(5) / 5.0, mode="same")
    k = int(np.argmax(hist))
    half = 0.5 * hist[k]
    a, b = k, k
    while a > 0 and hist[a - 1] >= half:
        a -= 1
    while b < len(hist) - 1 and hist[b + 1] >= half:
        b += 1
    d = np.array([np.cos(angle), np.sin(angle)])
    nrm = np.array([-d[1], d[0]])
    w = points @ nrm
    w_lo, w_hi = lo + a * 2.0, lo + (b + 1) * 2.0
    sel = (w >= w_lo) & (w <= w_hi)
    w0 = float(np.mean(w[sel])) if np.any(sel) else 0.5 * (w_lo + w_hi)
    return w0 * nrm, d, float(w_hi - w_lo), sel


def _refit(points: np.ndarray, sel: np.ndarray, other_p, other_d, other_w, d0):
    """Total-least-squares line through the arm's band, leaving out the crossing with the other arm."""
    other_n = np.array([-other_d[1], other_d[0]])
    off = np.abs((points - other_p) @ other_n)
    use = sel & (off > 0.6 * other_w)
    if np.count_nonzero(use) < 50:
        use = sel
    pts = points[use]
    mean = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - mean, full_matrices=False)
    d = vt[0]
    if d @ d0 < 0:
        d = -d
    return mean, d


def _intersect(p1, d1, p2, d2):
    a = np.column_stack([d1, -d2])
    if abs(np.linalg.det(a)) < 1e-6:
        return None
    t = np.linalg.solve(a, p2 - p1)
    return p1 + t[0] * d1


def _march(mask: np.ndarray, start, direction, gap_px: int = 6) -> np.ndarray:
    """Last mask pixel along the ray from `start` (u, v), tolerating gaps up to `gap_px`."""
    h, w = mask.shape
    n = int(np.hypot(h, w))
    s = np.arange(n, dtype=np.float64)
    u = start[0] + s * direction[0]
    v = start[1] + s * direction[1]
    inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    m = np.zeros(n, bool)
    ui, vi = np.rint(u[inside]).astype(int), np.rint(v[inside]).astype(int)
    m[inside] = mask[vi, ui]
    last = 0
    miss = 0
    for i in range(n):  # short loop: stops a few px after the contour
        if m[i]:
            last, miss = i, 0
        else:
            miss += 1
            if miss > gap_px or not inside[i]:
                break
    # Sub-pixel: where the bilinearly interpolated mask crosses 0.5 just past the last mask sample.
    s_fine = last + np.arange(-1.0, 2.01, 0.1)
    uf = np.clip(start[0] + s_fine * direction[0], 0, w - 1)
    vf = np.clip(start[1] + s_fine * direction[1], 0, h - 1)
    u0, v0 = np.minimum(np.floor(uf).astype(int), w - 2), np.minimum(np.floor(vf).astype(int), h - 2)
    fu, fv = uf - u0, vf - v0

    def mf(v, u):  # the mask as 0/1 float32 at the samples only (a whole-frame conversion costs more than the march)
        return mask[v, u].astype(np.float32)

    val = ((1 - fu) * (1 - fv) * mf(v0, u0) + fu * (1 - fv) * mf(v0, u0 + 1) + (1 - fu) * fv * mf(v0 + 1, u0)
           + fu * fv * mf(v0 + 1, u0 + 1))
    below = np.flatnonzero((val < 0.5) & (s_fine > last - 0.5))
    s_end = s_fine[below[0]] - 0.05 if len(below) else float(last)
    return np.array([start[0] + s_end * direction[0], start[1] + s_end * direction[1]])


def backproject(pixels, intrinsics: CameraIntrinsics, depth_m: float | None = None,
                plane_point_cam=None, plane_normal_cam=None) -> np.ndarray:
    """3D points (N, 3) in the camera frame (m) where the pixels' rays meet a plane.

    The plane is n.(X - p) = 0 given in the camera frame, or if not given z = depth_m (fronto-parallel).
    """
    uv = np.atleast_2d(np.asarray(pixels, float))
    rays = np.column_stack([(uv[:, 0] - intrinsics.cx) / intrinsics.fx, (uv[:, 1] - intrinsics.cy) / intrinsics.fy,
                            np.ones(len(uv))])
    if plane_point_cam is None or plane_normal_cam is None:
        if depth_m is None:
            raise ValueError("backproject needs depth_m or a plane (point and normal in the camera frame)")
        plane_point_cam, plane_normal_cam = np.array([0.0, 0.0, depth_m]), np.array([0.0, 0.0, 1.0])
    n = np.asarray(plane_normal_cam, float)
    t = (np.asarray(plane_point_cam, float) @ n) / (rays @ n)
    return rays * t[:, None]


def measure_cross(mask: np.ndarray, intrinsics: CameraIntrinsics | None = None, depth_m: float | None = None,
                  plane_point_cam=None, plane_normal_cam=None, min_area_px: int = 400, border_px: int = 2,
                  max_outside_frac: float = 0.2, min_aspect: float = 1.6) -> CrossMeasurement:
    """The cross's centre, axes, endpoints and arm lengths from a boolean mask HxW.

    mm values need `intrinsics` and either `depth_m` or a plane in the camera frame; otherwise they stay NaN.
    A mask with no blob of at least `min_area_px`, or whose blob is not cross-shaped (more than
    `max_outside_frac` of it outside the two arm bands, or an arm less than `min_aspect` times longer than wide)
    gives valid=False and a reason; a half-arm ending within `border_px` of the border is marked cut.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"measure_cross: mask must be 2-D, got shape {mask.shape}")
    m8 = mask.astype(np.uint8)
    if int(np.count_nonzero(m8)) < min_area_px:
        return _invalid(f"{NO_MIST} (mask area {int(np.count_nonzero(m8))} px < {min_area_px})")
    # The components inside the mask's bounding box only (the same components, numbered in the same raster order).
    x0, y0, box_w, box_h = cv2.boundingRect(m8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m8[y0:y0 + box_h, x0:x0 + box_w], connectivity=8)
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[k, cv2.CC_STAT_AREA] < min_area_px:
        return _invalid(f"{NO_MIST} (largest blob {stats[k, cv2.CC_STAT_AREA]} px < {min_area_px})")
    blob_in_box = labels == k
    blob = np.zeros(m8.shape, bool)
    blob[y0:y0 + box_h, x0:x0 + box_w] = blob_in_box
    vs, us = np.nonzero(blob_in_box)
    vs, us = vs + y0, us + x0
    pts = np.column_stack([us, vs]).astype(np.float64)
    if len(pts) > 12000:  # a random (seeded) subset: a strided one aliases with the pixel grid
        pts = pts[np.random.default_rng(0).choice(len(pts), 12000, replace=False)]
    pts += np.random.default_rng(1).uniform(-0.5, 0.5, pts.shape)  # dither: pixels are areas, not points

    # The dominant arm first (any direction), then the other arm among the points off the first one's band.
    a1 = _best_angle(pts, 90.0, 90.0)
    p1, d1, w1, sel1 = _arm_line(pts, a1)
    off1 = np.abs((pts - p1) @ np.array([-d1[1], d1[0]])) > 0.5 * w1 + 4.0
    if np.count_nonzero(off1) < 30:
        return _invalid("not a cross: a single bar (no second arm found)")
    first_is_h = abs(d1[0]) >= abs(d1[1])
    a2 = _best_angle(pts[off1], 90.0 if first_is_h else 0.0, 40.0)
    p2, d2, w2, _ = _arm_line(pts[off1], a2)
    sel2 = np.abs((pts - p2) @ np.array([-d2[1], d2[0]])) <= 0.5 * w2
    (p_h, d_h, w_h, sel_h), (p_v, d_v, w_v, sel_v) = (
        ((p1, d1, w1, sel1), (p2, d2, w2, sel2)) if first_is_h else ((p2, d2, w2, sel2), (p1, d1, w1, sel1)))
    p_h, d_h = _refit(pts, sel_h, p_v, d_v, w_v, np.array([1.0, 0.0]))
    p_v, d_v = _refit(pts, sel_v, p_h, d_h, w_h, np.array([0.0, 1.0]))
    outside = ~(sel_h | sel_v)
    frac = float(np.mean(outside))
    if frac > max_outside_frac:
        return _invalid(f"not a cross: {frac:.0%} of the blob lies outside the two arm bands")
    centre = _intersect(p_h, d_h, p_v, d_v)
    if centre is None:
        return _invalid("not a cross: the two axes are parallel")
    h, w = blob.shape
    if not (0 <= centre[0] <= w - 1 and 0 <= centre[1] <= h - 1) or not blob[int(round(centre[1])), int(round(centre[0]))]:
        return _invalid("not a cross: the axes' intersection is not on the mist")

    dirs = {"left": -d_h, "right": d_h, "up": -d_v, "down": d_v}
    ends = {s: _march(blob, centre, dirs[s]) for s in HALVES}
    half = {s: float(np.linalg.norm(ends[s] - centre)) for s in HALVES}
    cut = {s: bool(ends[s][0] <= border_px or ends[s][0] >= w - 1 - border_px or ends[s][1] <= border_px
                   or ends[s][1] >= h - 1 - border_px) for s in HALVES}
    L_h = float(np.linalg.norm(ends["right"] - ends["left"]))
    L_v = float(np.linalg.norm(ends["down"] - ends["up"]))
    if L_h < min_aspect * w_v or L_v < min_aspect * w_h:
        return _invalid(f"not a cross: arms {L_h:.0f} x {L_v:.0f} px are not {min_aspect} times longer than their "
                        f"widths {w_h:.0f}, {w_v:.0f} px")

    reasons = []
    h_ok = not (cut["left"] or cut["right"])
    v_ok = not (cut["up"] or cut["down"])
    for s in HALVES:
        if cut[s]:
            reasons.append(f"{s} half-arm cut off at the image border")
    meas = CrossMeasurement(valid=h_ok and v_ok, reason="; ".join(reasons), centre_px=centre, axis_h=d_h,
                            axis_v=d_v, endpoints_px=ends, half_lengths_px=half, cut=cut, L_h_px=L_h, L_v_px=L_v,
                            width_h_px=w_h, width_v_px=w_v, h_valid=h_ok, v_valid=v_ok)
    if intrinsics is not None and (depth_m is not None or plane_normal_cam is not None):
        pts3 = backproject(np.array([centre] + [ends[s] for s in HALVES]), intrinsics, depth_m,
                           plane_point_cam, plane_normal_cam)
        c3 = pts3[0]
        e3 = dict(zip(HALVES, pts3[1:]))
        meas.half_lengths_mm = {s: float(1000.0 * np.linalg.norm(e3[s] - c3)) for s in HALVES}
        meas.L_h_mm = float(1000.0 * np.linalg.norm(e3["right"] - e3["left"]))
        meas.L_v_mm = float(1000.0 * np.linalg.norm(e3["down"] - e3["up"]))
    return meas
