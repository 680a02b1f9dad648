"""The grain-parallax fit behind `normal.estimate_model`: its settings, the frame pairs, the pairs' residuals, the
coarse search and the robust refinement.

For a plate normal n (stage frame, from (theta, phi) rad), two views i, j of the plate are related by the plane
homography H_ij(n) = K (R_ij + t_ij n_i^T / d_i) K^-1 from the known camera poses (world_T_cam, metres, CV
camera); a pair's residual is frame j's band-passed mist grain minus frame i's warped by H_ij, with a per-pair
gain for the drying mist. Angles in rad inside, `_deg` at the edges; the plane offset in mm, the pose latency in
ms (fitted in units of `LATENCY_UNIT_MS`). The observations are `normal.ViewObservation`s (their `texture` a
`segment.MistTexture`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from wiper_sim.geometry import CameraIntrinsics, invert, normal_from_angles
from wiper_sim.perception.plane_transfer import transfer_with_shrink

LATENCY_UNIT_MS = 10.0  # the latency is fitted in units of 10 ms: finite-difference steps that move the poses
DRYING_STEP_PER_S = 0.01  # central-difference step of the drying shrink's rate (1/s) and its change (1/s^2)
_RS_VELOCITY_HALF_STEP_S = 0.005  # s: the image velocity for the rolling shutter is a central difference over 10 ms


@dataclass(frozen=True)
class ModelFitSettings:
    """How `normal.estimate_model` fits a scan, and when it calls the result invalid (defaults: the trial's)."""

    min_frames: int = 3  # frames with mist texture needed (frames with a cross, for the masks-only fallback)
    min_pairs: int = 4  # frame pairs with a baseline and mist texture needed
    min_cross_frames: int = 3  # frames that must show the cross before blob-only frames add their grain
    min_span_deg: float = 10.0  # deg: the least span of the textured views' directions (no parallax below)
    max_uncertainty_deg: float = 2.0  # deg: the largest 1-sigma of the normal of a valid fit
    max_abs_deg: float = 70.0  # deg: a fitted azimuth or elevation beyond this ran to the bounds: invalid
    fit_offset: bool = True  # fit the plane's offset along its normal (the mist sits in front of the face)
    max_offset_mm: float = 10.0  # mm: bound of that offset
    max_extrapolation_deg: float = 5.0  # deg: masks-only fallback (`estimate_endpoints`) only
    fit_pose_latency: bool = False  # fit the time by which each frame's pose is older than its image
    max_latency_ms: float = 100.0  # ms: bound of that latency (and the span of its coarse search)
    max_pairs: int = 32  # frame pairs fitted at first
    max_pairs_uncertain: int = 96  # frame pairs of the refit of a fit whose 1-sigma exceeds max_uncertainty_deg / 2
    min_grain_explained: float = 0.15  # the least share of the grain's variance the fitted plane must explain
    fit_drying: bool = True  # fit the arms' pattern shrinking toward their centrelines as the film dries
    drying_terms: int = 2  # that shrink's rate as a polynomial in time: its number of coefficients (1/s, 1/s^2, ...)
    drying_per_arm: bool = True  # each arm its own rate (they were sprayed one after the other, and dry apart)
    max_drying_rate_per_s: float = 2.0  # bound of each coefficient (1/s, 1/s^2, ...)


def scaled_intrinsics(k: CameraIntrinsics, s: float) -> CameraIntrinsics:
    """Intrinsics of the image resized by `s` (pixel centres: u_s = (u + 0.5) s - 0.5)."""
    return CameraIntrinsics(int(round(k.width * s)), int(round(k.height * s)), k.fx * s, k.fy * s,
                            (k.cx + 0.5) * s - 0.5, (k.cy + 0.5) * s - 0.5)


def plane_homography(k: np.ndarray, world_T_src: np.ndarray, world_T_dst: np.ndarray, point_w: np.ndarray,
                     normal_w: np.ndarray) -> np.ndarray:
    """Pixels of src -> pixels of dst for the plane through `point_w` with normal `normal_w` (world, m)."""
    src_T_world = invert(world_T_src)
    n = src_T_world[:3, :3] @ normal_w
    d = float(n @ (src_T_world[:3, :3] @ point_w + src_T_world[:3, 3]))
    dst_T_src = invert(world_T_dst) @ world_T_src
    return k @ (dst_T_src[:3, :3] + np.outer(dst_T_src[:3, 3], n) / d) @ np.linalg.inv(k)


def select_pairs(observations: list, min_baseline_deg: float = 8.0, max_gap_s: float = 1.5,
                 min_support_px: int = 150, max_pairs: int = 96) -> list[tuple[int, int]]:
    """Frame pairs (i, j), i earlier, for the texture fit: the first later frame whose optical axis has turned by at
    least `min_baseline_deg` from frame i's, within `max_gap_s` (so the mist has changed little; 8 deg take 0.3 s
    at 50 mm/s, 1.3 s at 12 mm/s), both with at least `min_support_px` textured pixels (cross-shaped or not).
    At most `max_pairs`, spread evenly over the scan (a 50 mm/s scan of ~100 frames has ~80, one with the
    elevation arcs ~180)."""
    usable = [i for i, o in enumerate(observations)
              if o.texture is not None and o.texture.support_px >= min_support_px]
    axes = {i: observations[i].world_T_cam[:3, 2] for i in usable}
    times = {i: observations[i].t_s if np.isfinite(observations[i].t_s) else float(i) for i in usable}
    pairs = []
    for a, i in enumerate(usable):
        for j in usable[a + 1:]:
            if times[j] - times[i] > max_gap_s:
                break
            turn = np.rad2deg(np.arccos(np.clip(axes[i] @ axes[j], -1.0, 1.0)))
            if turn >= min_baseline_deg:
                pairs.append((i, j))
                break
    if len(pairs) > max_pairs:
        pairs = [pairs[k] for k in np.linspace(0, len(pairs) - 1, max_pairs).round().astype(int)]
    return pairs


_SAMPLE_ROW = 4096  # points per row of the maps handed to cv2.remap, whose maps must stay under 32767 rows and columns


def sample_bilinear(values: np.ndarray, x_px: np.ndarray, y_px: np.ndarray) -> np.ndarray:
    """`values` (H, W) sampled bilinearly at the points (x_px, y_px) (n,), 0 outside; any n (cv2.remap's maps are
    laid out in rows of _SAMPLE_ROW points, since it refuses maps of 32767 rows or more)."""
    n = int(np.size(x_px))
    rows = max(-(-n // _SAMPLE_ROW), 1)
    maps = np.full((2, rows * _SAMPLE_ROW), -1.0e4, np.float32)  # the padding falls outside: border value 0
    maps[0, :n], maps[1, :n] = np.ravel(x_px), np.ravel(y_px)
    out = cv2.remap(values, maps[0].reshape(rows, _SAMPLE_ROW), maps[1].reshape(rows, _SAMPLE_ROW),
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return out.ravel()[:n]


def _shift(x, y):
    return np.array([[1.0, 0.0, x], [0.0, 1.0, y], [0.0, 0.0, 1.0]])


@dataclass
class _FrameData:
    """One textured frame of the fit: its recorded pose (world_T_cam, m) and time (s; NaN if unknown), the band-
    passed grain (crop, its mask of textured pixels and shape), the crop's shifts into and out of the scaled image."""

    world_T_cam: np.ndarray
    t_s: float
    values: np.ndarray
    mask: np.ndarray
    values_masked: np.ndarray
    to_image: np.ndarray
    from_image: np.ndarray
    pixels: np.ndarray  # (3, n) homogeneous crop coordinates of the textured pixels, in `values_masked`'s order
    image_pixels: np.ndarray  # (3, n) the same in the scaled image: to_image @ pixels (every evaluation needs it)


_PLANES_KEPT = 4  # planes whose pair maps PairResiduals keeps (a finite-difference Jacobian steps away and back)


@dataclass
class _PairMaps:
    """A pair's maps for one plane and latency (what `pair_sources` needs besides the drying coefficients): the
    camera matrix and the two frames' poses and frame j's rolling-shutter map (for the plain homography), the plane
    (world, m), and for the compiled transfer: frame i's global-shutter pixels -> its crop, frame j's pixels ->
    world rays, frame j's centre, world -> frame i's pixels (K R_iᵀ and K (−R_iᵀ t_i))."""

    k: np.ndarray
    world_T_i: np.ndarray
    world_T_j: np.ndarray
    shear_j: np.ndarray
    point_w: np.ndarray
    n_w: np.ndarray
    to_crop: np.ndarray
    ray_map: np.ndarray
    origin_j: np.ndarray
    project: np.ndarray
    project_offset: np.ndarray

    def without_shrink(self, image_pixels: np.ndarray) -> np.ndarray:
        """(2, n) px in frame i's crop of frame j's pixels (3, n) through the plane alone (no drying shrink)."""
        q = self.shear_j @ image_pixels  # frame j's pixels as a global shutter shows them
        src = plane_homography(self.k, self.world_T_j, self.world_T_i, self.point_w, self.n_w) @ q
        return (self.to_crop @ (src / src[2]))[:2]


class PairResiduals:
    """The residuals of the frame pairs for a parameter vector x: (theta, phi) rad, then the plane offset (mm) if
    `fit_offset`, then the latency (units of LATENCY_UNIT_MS) if `fit_pose_latency` (then `track`, a
    `pose_track.PoseTrack` of the scan, re-reads the frames' poses at t + latency), then the drying shrink's rate
    coefficients (1/s, 1/s^2, ...) if `fit_drying`. A shorter x leaves the rest at 0.

    The drying (`fit_drying`, frames with times): an arm of the cross dries from its thin flanks inwards, so its
    pattern (the grain, the band-passed flanks) contracts toward the arm's centreline over time; between views
    0.3 s apart that reads as a tilt whose sign follows the way the view turns. A point of the plate at (y, z) on
    the stage's axes (the arms lie along them) in frame j sat at y (1 + c dt) (vertical arm, |y| < |z|) or
    z (1 + c dt) (horizontal arm) in the earlier frame i, dt = t_j - t_i, with the rate c = c0 + c1 tau + ...
    (`drying_terms` coefficients) at the pair's middle time, tau = t - t_mid (t_mid: the mean time of the pairs'
    frames); with `drying_per_arm` each arm has its own coefficients (the vertical arm's first in x), since the
    nozzle sprays one arm after the other and they dry apart. The pair's map is then no longer a
    homography: each textured pixel of frame j is carried to frame i through the plane. `fixed_drying` applies
    given coefficients without fitting them (the legs' check in normal.py), about `drying_t_mid_s` (default:
    these pairs' own t_mid).

    `readout_s`: the camera's rolling-shutter readout time (the nominal one, from its data sheet; 0: a global
    shutter). Row y of a frame is then read (y - y_c) * readout / H after its middle row, while the image moves; the
    residuals undo that shear with each frame's image velocity at the cross (from `track`, for the plane under
    test), so a rolling shutter does not look like a tilt of the plate.

    `pair_weights` (one per pair, > 0; None: all 1) make a pair count that many times in the fit (normal.py
    balances the scan's legs with them).

    `with_changes` gives the same pairs seen through a perturbed calibration (poses, intrinsics, readout), for the
    error budget (error_budget.py)."""

    def __init__(self, observations: list, pairs: list[tuple[int, int]], intrinsics: CameraIntrinsics,
                 world_T_stage: np.ndarray, fit_offset: bool, fit_pose_latency: bool, track=None,
                 readout_s: float = 0.0, pair_weights=None, fit_drying: bool = False, drying_terms: int = 2,
                 drying_per_arm: bool = True, fixed_drying: tuple = (), drying_t_mid_s: float | None = None):
        scale = observations[pairs[0][0]].texture.scale
        self.intrinsics, self.scale = intrinsics, scale
        self.k = scaled_intrinsics(intrinsics, scale).matrix
        self.k_full = intrinsics.matrix
        self.centre_w = world_T_stage[:3, 3]
        self.stage_r = world_T_stage[:3, :3]
        self.fit_offset, self.fit_pose_latency, self.track = fit_offset, fit_pose_latency, track
        if readout_s > 0.0 and track is None:
            raise ValueError("rolling-shutter compensation needs the scan's pose track (frames with times)")
        self.readout_s = float(readout_s)
        self.pairs = list(pairs)
        if pair_weights is not None and (len(pair_weights) != len(self.pairs) or min(pair_weights) <= 0.0):
            raise ValueError(f"pair_weights: {len(pair_weights)} weights for {len(self.pairs)} pairs; allowed: "
                             "one weight > 0 per pair")
        # Each pair's residuals are scaled by sqrt(weight), so a pair counts `weight` times in the fit.
        self.root_weights = None if pair_weights is None else [float(np.sqrt(w)) for w in pair_weights]
        self.frames: dict[int, _FrameData] = {}
        for k in sorted({f for pair in pairs for f in pair}):
            t = observations[k].texture
            mask = t.values != 0.0
            ys, xs = np.nonzero(mask)
            pixels = np.stack([xs, ys, np.ones_like(xs)]).astype(float)
            to_image = _shift(*t.origin_px)
            self.frames[k] = _FrameData(observations[k].world_T_cam, observations[k].t_s, t.values, mask,
                                        t.values[mask], to_image, _shift(-t.origin_px[0], -t.origin_px[1]),
                                        pixels, to_image @ pixels)
        times = [f.t_s for f in self.frames.values()]
        if (fit_drying or any(fixed_drying)) and not np.all(np.isfinite(times)):
            raise ValueError("the drying fit needs the frames' times (t_s): some frames carry none")
        self.fit_drying = bool(fit_drying)
        if fit_drying and drying_terms < 1:
            raise ValueError(f"drying_terms = {drying_terms}: allowed: an integer >= 1")
        self.drying_per_arm = bool(drying_per_arm)
        # the number of drying coefficients in x: per arm (vertical, then horizontal) or one set for both
        self.drying_terms = int(drying_terms) * (2 if drying_per_arm else 1) if fit_drying else 0
        if not fit_drying and fixed_drying and self.drying_per_arm and len(fixed_drying) % 2:
            raise ValueError(f"fixed_drying: {len(fixed_drying)} coefficients; allowed: an even number with "
                             "drying_per_arm (the vertical arm's, then the horizontal arm's)")
        self.fixed_drying = () if fit_drying else tuple(float(c) for c in fixed_drying)
        self.t_mid_s = (float(drying_t_mid_s) if drying_t_mid_s is not None
                        else float(np.mean(times)) if (fit_drying or any(self.fixed_drying)) else 0.0)
        self._slot = {}
        for name, used in (("offset", fit_offset), ("latency", fit_pose_latency), ("drying", fit_drying)):
            if used:
                self._slot[name] = 2 + len(self._slot)
        self.n_free = 2 + int(fit_offset) + int(fit_pose_latency) + self.drying_terms
        self.jacobian_steps = np.array([1e-3, 1e-3] + [0.05] * int(fit_offset) + [0.05] * int(fit_pose_latency)
                                       + [DRYING_STEP_PER_S] * self.drying_terms)
        self.time_offsets_s: dict[int, float] = {}  # frame -> s: its pose read this much later (error budget)
        self.pose_map = None  # world_T_cam -> world_T_cam applied to every frame's pose (error budget)
        to_scaled = np.array([[scale, 0.0, 0.5 * scale - 0.5], [0.0, scale, 0.5 * scale - 0.5], [0.0, 0.0, 1.0]])
        self._scaling = (to_scaled, np.linalg.inv(to_scaled))  # full-size pixels <-> the scaled image's
        self._cams_cache: dict = {}  # (frame, latency s) -> the two cam_T_world of its rolling-shutter velocity
        self._maps_cache: dict = {}  # (theta, phi, offset mm, latency ms) -> {pair index: _PairMaps}
        self._k_inv = np.linalg.inv(self.k)
        self._stage_axes = tuple(np.ascontiguousarray(self.stage_r[:, c]) for c in (1, 2, 0))  # y, z, x

    def with_changes(self, pose_map=None, time_offsets_s: dict | None = None,
                     intrinsics: CameraIntrinsics | None = None, readout_s: float | None = None) -> "PairResiduals":
        """A copy sharing the frames' grain, with every pose passed through `pose_map` (world_T_cam -> world_T_cam),
        some frames' poses read later on the track (`time_offsets_s`: frame index -> s), other intrinsics or
        another readout time (s)."""
        if time_offsets_s and self.track is None:
            raise ValueError("time offsets need the scan's pose track (frames with times)")
        other = copy.copy(self)
        other._cams_cache, other._maps_cache = {}, {}  # the poses may move
        other.pose_map = pose_map if pose_map is not None else self.pose_map
        other.time_offsets_s = dict(time_offsets_s) if time_offsets_s is not None else self.time_offsets_s
        if intrinsics is not None:
            other.intrinsics = intrinsics
            other.k, other.k_full = scaled_intrinsics(intrinsics, self.scale).matrix, intrinsics.matrix
            other._k_inv = np.linalg.inv(other.k)
        if readout_s is not None:
            other.readout_s = float(readout_s)
        return other

    def _value(self, x, name: str, width: int = 1):
        k = self._slot.get(name)
        return None if k is None or len(x) < k + width else x[k:k + width]

    def unpack(self, x):
        """(theta rad, phi rad, plane offset mm, pose latency ms) of a parameter vector (0 for what is not fitted)."""
        offset, latency = self._value(x, "offset"), self._value(x, "latency")
        offset_mm = float(offset[0]) if offset is not None else 0.0
        latency_ms = float(latency[0]) * LATENCY_UNIT_MS if latency is not None else 0.0
        return x[0], x[1], offset_mm, latency_ms

    def drying(self, x) -> tuple[float, ...]:
        """The arms' drying shrink's rate coefficients in x: 1/s at t_mid, then 1/s^2, ... (zeros when x has none;
        `fixed_drying` when not fitted)."""
        if not self.fit_drying:
            return self.fixed_drying
        d = self._value(x, "drying", self.drying_terms)
        return tuple(float(v) for v in d) if d is not None else (0.0,) * self.drying_terms

    def _pose(self, k: int, latency_s: float, dt_s: float = 0.0) -> np.ndarray:
        """Frame k's pose: the recorded one, or the track's at its time + latency + dt + its budget offset."""
        frame = self.frames[k]
        later_s = latency_s + dt_s + self.time_offsets_s.get(k, 0.0)
        pose = self.track.at(frame.t_s + later_s) if later_s != 0.0 else frame.world_T_cam
        return self.pose_map(pose) if self.pose_map is not None else pose

    def _readout_shear(self, k: int, latency_s: float, world_T_cam: np.ndarray, point_w, n_w) -> np.ndarray:
        """The 3x3 map, in the scaled image, from frame k's observed (rolling-shutter) pixels to where a global
        shutter at the middle row's time would show them: the image velocity of the point where the optical axis
        meets the plane under test, from the track around the frame's time."""
        cam_axis, origin = world_T_cam[:3, 2], world_T_cam[:3, 3]
        denom = float(n_w @ cam_axis)
        if abs(denom) < 1e-9:
            return np.eye(3)
        point = origin + (float(n_w @ (point_w - origin)) / denom) * cam_axis
        h = _RS_VELOCITY_HALF_STEP_S
        uv = []
        for cam_T_world in self._cams_around(k, latency_s):
            p = cam_T_world[:3, :3] @ point + cam_T_world[:3, 3]
            q = self.k_full @ (p / p[2])
            uv.append(q[:2])
        vx, vy = (uv[1] - uv[0]) / (2.0 * h)
        height = self.intrinsics.height
        line_s, yc = self.readout_s / height, (height - 1) / 2.0
        observed_to_global = np.array([[1.0, -vx * line_s, vx * line_s * yc],
                                       [0.0, 1.0 - vy * line_s, vy * line_s * yc], [0.0, 0.0, 1.0]])
        to_scaled, from_scaled = self._scaling
        return to_scaled @ observed_to_global @ from_scaled

    def _cams_around(self, k: int, latency_s: float) -> tuple[np.ndarray, np.ndarray]:
        """cam_T_world of frame k half a rolling-shutter velocity step before and after its time (+ latency): the
        same for every plane the fit tries, so kept per (frame, latency) until `with_changes` moves the poses."""
        cams = self._cams_cache.get((k, latency_s))
        if cams is None:
            h = _RS_VELOCITY_HALF_STEP_S
            cams = self._cams_cache[(k, latency_s)] = tuple(invert(self._pose(k, latency_s, dt)) for dt in (-h, h))
        return cams

    def _plane(self, x):
        theta_x, phi_x, offset_mm, latency_ms = self.unpack(x)
        n_w = self.stage_r @ normal_from_angles(theta_x, phi_x)
        return n_w, self.centre_w + (offset_mm / 1000.0) * n_w, latency_ms / 1000.0

    def _views(self, x, index):
        """Each frame's pose and rolling-shutter map for the plane of x, for the pairs of `index`."""
        n_w, point_w, latency_s = self._plane(x)
        poses, shears = {}, {}
        for p in index:
            for k in self.pairs[p]:
                if k not in poses:
                    poses[k] = self._pose(k, latency_s)
                    shears[k] = (self._readout_shear(k, latency_s, poses[k], point_w, n_w) if self.readout_s > 0.0
                                 else np.eye(3))
        return n_w, point_w, poses, shears

    def pair_sources(self, x, subset=None) -> list[np.ndarray]:
        """For each pair (or each of `subset`), where frame j's textured pixels were in frame i's crop: (2, n) px,
        through the plane of x and, with `fit_drying`, the arms' shrink between the two frames' times."""
        index = list(range(len(self.pairs)) if subset is None else subset)
        plane_maps = self._plane_maps(x, index)
        rate_terms = self.drying(x)
        out = []
        for p in index:
            i, j = self.pairs[p]
            fi, fj = self.frames[i], self.frames[j]
            maps = plane_maps[p]
            if not any(rate_terms):
                out.append(maps.without_shrink(fj.image_pixels))
                continue
            dt = fj.t_s - fi.t_s
            tau = 0.5 * (fi.t_s + fj.t_s) - self.t_mid_s
            half = len(rate_terms) // 2 if self.drying_per_arm else len(rate_terms)
            v_terms, h_terms = rate_terms[:half], (rate_terms[half:] if self.drying_per_arm else rate_terms)
            grow_v = 1.0 + sum(c * tau ** n for n, c in enumerate(v_terms)) * dt
            grow_h = 1.0 + sum(c * tau ** n for n, c in enumerate(h_terms)) * dt
            # Each pixel: its ray onto the plane, the arms' shrink on the plane (a point at (a, b) on the stage's
            # y and z sat at a·grow_v on the vertical arm, |a| < |b|, else at b·grow_h; back onto the plane along
            # the stage's x), then into frame i: compiled, one pass over the pixels (perception/plane_transfer.py).
            out.append(transfer_with_shrink(fj.image_pixels, maps.ray_map, maps.origin_j, maps.point_w, maps.n_w,
                                            self._stage_axes[0], self._stage_axes[1], self._stage_axes[2],
                                            grow_v, grow_h, maps.project, maps.project_offset, maps.to_crop))
        return out

    def _plane_maps(self, x, index) -> dict:
        """Each pair's maps (`_PairMaps`) for the plane and latency of x, by pair index. They do not depend on the
        drying coefficients, so the fit's finite-difference steps in those reuse the maps of the step's plane: kept
        for the last few planes (`with_changes` starts afresh)."""
        key = tuple(float(v) for v in self.unpack(x))
        cached = self._maps_cache.get(key)
        if cached is None:
            cached = self._maps_cache[key] = {}
            while len(self._maps_cache) > _PLANES_KEPT:
                self._maps_cache.pop(next(iter(self._maps_cache)))
        missing = [p for p in index if p not in cached]
        if missing:
            n_w, point_w, poses, shears = self._views(x, missing)
            for p in missing:
                i, j = self.pairs[p]
                cam_T_world = invert(poses[i])
                cached[p] = _PairMaps(
                    self.k, poses[i], poses[j], shears[j], point_w, n_w,
                    to_crop=self.frames[i].from_image @ np.linalg.inv(shears[i]),  # i's global-shutter px -> crop
                    ray_map=poses[j][:3, :3] @ self._k_inv @ shears[j],
                    origin_j=np.ascontiguousarray(poses[j][:3, 3]),
                    project=self.k @ cam_T_world[:3, :3], project_offset=self.k @ cam_T_world[:3, 3])
        return cached

    def pair_residuals(self, x, subset=None) -> list[np.ndarray]:
        """Each pair's residual vector (over frame j's textured pixels): frame i's grain sampled where those pixels
        were (`pair_sources`), times the pair's least-squares gain, minus frame j's."""
        index = list(range(len(self.pairs)) if subset is None else subset)
        out = []
        for p, src in zip(index, self.pair_sources(x, index)):
            i, j = self.pairs[p]
            fi, fj = self.frames[i], self.frames[j]
            warped = sample_bilinear(fi.values, src[0], src[1])
            den = float(warped @ warped)
            g = float(warped @ fj.values_masked) / den if den > 0 else 0.0
            r = g * warped - fj.values_masked  # where frame i has no texture, warped = 0: the residual is -vj
            out.append(r if self.root_weights is None else self.root_weights[p] * r)
        return out

    def __call__(self, x, subset=None):
        """The residuals of every pair (or of `subset`, indices into `self.pairs`), concatenated."""
        return np.concatenate(self.pair_residuals(x, subset))

    def pair_sizes(self) -> list[int]:
        """The number of residuals of each pair (frame j's textured pixels)."""
        return [int(self.frames[j].values_masked.size) for _, j in self.pairs]

    def pairs_with_frame(self, k: int) -> list[int]:
        """Indices of the pairs frame k belongs to."""
        return [p for p, pair in enumerate(self.pairs) if k in pair]

    def grain_power(self) -> float:
        """The pairs' later frames' grain power, weighted as their residuals are (what a fit can explain)."""
        w = self.root_weights or [1.0] * len(self.pairs)
        return sum(wp * wp * float(self.frames[j].values_masked @ self.frames[j].values_masked)
                   for wp, (_, j) in zip(w, self.pairs))

    def scale_px(self) -> float:
        """The robust loss's scale: the median absolute grain of the pairs' later frames (+1e-6)."""
        return float(np.median(np.abs(np.concatenate([self.frames[j].values_masked for _, j in self.pairs])))) + 1e-6


def coarse_search(residuals: PairResiduals, psis: np.ndarray, settings: ModelFitSettings):
    """(azimuth deg, elevation deg, latency ms) of the best grid point, on a third of the pairs.

    The grain is band-passed at ~2 px, and 10 deg of tilt moves it by ~1.5 px over a pair's baseline: a 10-deg
    grid finds the basin; a 5-deg grid around its best point narrows it. `psis` (N, 2) rad: the textured views'
    directions (the latency search scans elevation only where they span over 2 deg)."""
    few = list(range(0, len(residuals.pairs), 3))
    grid = [(a, e) for a in np.arange(-60.0, 60.1, 10.0) for e in (-20.0, 0.0, 20.0)]
    _, a0, e0 = min((float(np.sum(residuals(np.deg2rad([a, e]), few) ** 2)), a, e) for a, e in grid)
    grid = [(a0 + da, e0 + de) for da in (-5.0, 0.0, 5.0) for de in (-10.0, -5.0, 0.0, 5.0, 10.0)]
    _, a0, e0 = min((float(np.sum(residuals(np.deg2rad([a, e]), few) ** 2)), a, e) for a, e in grid)
    latency0 = 0.0
    if settings.fit_pose_latency:
        # The latency trades against the angles (a late pose turns every viewpoint along the arc): a joint coarse
        # search over latencies, each with its own 5-deg angle grid about the latency-free basin.
        max_latency_ms = settings.max_latency_ms
        best = None
        for lat_ms in np.arange(-max_latency_ms, max_latency_ms + 1e-9, max_latency_ms / 4.0):
            for da in (-10.0, -5.0, 0.0, 5.0, 10.0):
                for de in ((-5.0, 0.0, 5.0) if np.ptp(psis[:, 1]) > np.deg2rad(2.0) else (0.0,)):
                    x = [*np.deg2rad([a0 + da, e0 + de]), *([0.0] if settings.fit_offset else []),
                         lat_ms / LATENCY_UNIT_MS]
                    cost = float(np.sum(residuals(np.array(x), few) ** 2))
                    if best is None or cost < best[0]:
                        best = (cost, a0 + da, e0 + de, lat_ms)
        _, a0, e0, latency0 = best
    return a0, e0, latency0


def refine(residuals: PairResiduals, a0, e0, latency0: float, scale_px: float, settings: ModelFitSettings,
           drying0: tuple = ()):
    """The robust least-squares fit (soft L1 at `scale_px`) from the coarse point (a0, e0 rad, latency0 ms, the
    drying shrink's drying0 where fitted), within ±80 deg, ±max_offset_mm, ±max_latency_ms and
    ±max_drying_rate_per_s; scipy's OptimizeResult. Raises what least_squares raises."""
    lim = np.deg2rad(80.0)
    x0, x_scale, lo, hi = [a0, e0], [0.05, 0.05], [-lim, -lim], [lim, lim]
    if settings.fit_offset:
        x0, x_scale = x0 + [0.0], x_scale + [1.0]
        lo, hi = lo + [-settings.max_offset_mm], hi + [settings.max_offset_mm]
    if settings.fit_pose_latency:
        bound = settings.max_latency_ms / LATENCY_UNIT_MS
        x0, x_scale, lo, hi = x0 + [latency0 / LATENCY_UNIT_MS], x_scale + [1.0], lo + [-bound], hi + [bound]
    if residuals.fit_drying:
        bound = settings.max_drying_rate_per_s
        start = list(drying0)[:residuals.drying_terms] + [0.0] * max(residuals.drying_terms - len(drying0), 0)
        x0, x_scale = x0 + [float(np.clip(d, -bound, bound)) for d in start], x_scale + [0.05] * len(start)
        lo, hi = lo + [-bound] * len(start), hi + [bound] * len(start)
    return least_squares(residuals, x0, diff_step=2e-3, x_scale=x_scale, loss="soft_l1", f_scale=scale_px,
                         bounds=(lo, hi), max_nfev=40 + 20 * (residuals.n_free - 2))
