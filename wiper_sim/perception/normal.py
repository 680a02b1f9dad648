"""The plate normal from a viewpoint scan of the misted cross.

Frames: poses are 4x4 `world_T_cam` (CV camera: z = optical axis) and `world_T_stage` (x = the initial plate normal,
toward the robot; z up). A viewpoint's direction is the reversed optical axis (from the cross toward the camera) in
the stage frame, as (psi_az, psi_el) = geometry.angles_from_normal. Angles in rad inside, `_deg` at the edges;
commanded lengths in mm (2l = `arm_length_mm`, r = `r_mm`).

- `estimate_paper`: the paper's estimator: the viewpoint with the largest L_h gives the azimuth, the largest L_v
  the elevation (only if the scan covers elevation; else elevation 0 with the flag "elevation_not_scanned").
- `estimate_model`: a projective model fit to the parallax of the mist's grain: the plane (normal and a small
  offset along it) whose plate-plane homographies, from the known camera poses, carry each frame's band-passed
  mist texture onto a frame a few degrees later (see its docstring). It needs no peak of L in the scan, and the
  fading of the arms' ends (which moves the mask's edges, not the grain) does not bias it. Frames whose mist is a
  blob rather than a cross (a steep plate: far half-arms faded, near ones merged) add their grain once enough
  frames of the scan show the cross.
- `estimate_endpoints`: the earlier projective fit on masks only (no images): each half-arm tip is the point
  C + h * a on the plate, with a_h = e_y - (n_y/n_x) e_x and a_v = e_z - (n_z/n_x) e_x (the spray-frame arm
  projected onto the plate of normal n; |a_h| = 1/cos(theta) for phi = 0, the paper's L = 2l / cos(theta)),
  fitted to the measured centre and endpoints (robust loss, px). On rendered scans its constant h cannot follow
  the drying arms (rms ~22 px), so `estimate_model` uses it only when no textures are given.
- bad frames (no mist, a cut arm, a mask with no cross shape) and bad scans (too few frames or pairs, too little
  span, no mist at all) give an invalid Estimate whose `reason` says which, with the frames' reasons counted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares

from wiper_sim.geometry import CameraIntrinsics, angles_from_normal, invert, normal_from_angles
from wiper_sim.perception.cross import HALVES, CrossMeasurement
from wiper_sim.perception.pose_track import PoseTrack


LATENCY_UNIT_MS = 10.0  # the latency is fitted in units of 10 ms: finite-difference steps that move the poses


class ScanTimingError(ValueError):
    """The arc scan cannot finish before the mist fades: r * beta / v >= T_completion."""


def check_scan_timing(r_mm: float, beta_rad: float, v_mm_s: float, t_completion_s: float) -> float:
    """The paper's constraint r*beta/v < T_completion. Returns the minimum speed r*beta/T (mm/s); raises if violated."""
    if r_mm <= 0 or beta_rad <= 0 or t_completion_s <= 0 or v_mm_s <= 0:
        raise ScanTimingError(f"scan timing needs positive values: r={r_mm} mm, beta={beta_rad} rad, "
                              f"v={v_mm_s} mm/s, T={t_completion_s} s")
    v_min = r_mm * beta_rad / t_completion_s
    duration = r_mm * beta_rad / v_mm_s
    if duration >= t_completion_s:
        raise ScanTimingError(f"arc scan takes r*beta/v = {r_mm:g}*{beta_rad:.3f}/{v_mm_s:g} = {duration:.2f} s, "
                              f"not under T_completion = {t_completion_s:g} s; minimum speed {v_min:.1f} mm/s")
    return float(v_min)


def tilt_from_length(two_l_mm: float, length_mm: float) -> float:
    """|theta| = acos(2l / L) (rad), the paper's relation between the sprayed and the on-plate arm length."""
    return float(np.arccos(np.clip(two_l_mm / length_mm, -1.0, 1.0)))


@dataclass
class ViewObservation:
    """One frame of the scan: its cross measurement, the camera pose world_T_cam (m) and the time since the scan's
    first frame (s; NaN when unknown)."""

    measurement: CrossMeasurement
    world_T_cam: np.ndarray
    t_s: float = float("nan")
    texture: object | None = None  # segment.MistTexture of the frame, or None


@dataclass
class Estimate:
    """A normal estimate in the stage frame. `uncertainty_deg`: 1-sigma angle of the normal (model) or half the
    viewpoint step (paper). `valid` False means: do not use; `reason` says why. `flags` are caveats."""

    azimuth_rad: float
    elevation_rad: float
    normal: np.ndarray
    uncertainty_deg: float
    n_valid_frames: int
    method: str
    valid: bool
    reason: str = ""
    flags: tuple = ()
    azimuth_std_deg: float = float("nan")
    elevation_std_deg: float = float("nan")
    details: dict = field(default_factory=dict)

    @property
    def azimuth_deg(self) -> float:
        return float(np.rad2deg(self.azimuth_rad))

    @property
    def elevation_deg(self) -> float:
        return float(np.rad2deg(self.elevation_rad))


def _invalid(method: str, reason: str, n_valid: int = 0, **kw) -> Estimate:
    return Estimate(float("nan"), float("nan"), np.full(3, np.nan), float("nan"), n_valid, method, False, reason, **kw)


def viewpoint_angles(world_T_cam: np.ndarray, world_T_stage: np.ndarray) -> tuple[float, float]:
    """(psi_az, psi_el) rad of the direction toward the camera (the reversed optical axis) in the stage frame."""
    toward_cam = -(world_T_stage[:3, :3].T @ world_T_cam[:3, 2])
    return angles_from_normal(toward_cam)


def _lengths(m: CrossMeasurement, arm: str) -> float:
    mm = m.L_h_mm if arm == "h" else m.L_v_mm
    return mm if np.isfinite(mm) else (m.L_h_px if arm == "h" else m.L_v_px)


def _argmax_angle(psis: np.ndarray, lengths: np.ndarray):
    order = np.argsort(psis)
    psis, lengths = psis[order], lengths[order]
    i = int(np.argmax(lengths))
    steps = np.diff(psis)
    step = float(np.median(steps)) if len(steps) else float("nan")
    return psis[i], i in (0, len(psis) - 1), step, float(np.ptp(psis))


def estimate_paper(observations: list[ViewObservation], world_T_stage: np.ndarray, arm_length_mm: float = 50.0,
                   r_mm: float = 100.0, min_frames: int = 3, min_elevation_span_deg: float = 10.0,
                   world_T_cam_initial: np.ndarray | None = None) -> Estimate:
    """The paper's estimator: theta = the turn, from the initial viewing direction (`world_T_cam_initial`, the
    start pose's camera; None: the stage's x axis, i.e. absolute viewpoint angles), to the
    viewpoint with the largest L_h; phi likewise from L_v, only when the views span at least
    `min_elevation_span_deg` in elevation (an elevation scan; the arm's small path deviations do not count).

    As in the paper the angle is measured from the initial direction, so a camera toed in (looking up at the spray
    axis from below the nozzle) reports 0 at the start pose. Invalid when the maximum sits at the scan's edge (the
    true angle may lie outside the scan) or too few frames have a measurable arm.
    """
    method = "paper"
    if not observations:
        return _invalid(method, "no frames: the scan recorded nothing")
    angs = [viewpoint_angles(o.world_T_cam, world_T_stage) for o in observations]
    az0, el0 = (0.0, 0.0) if world_T_cam_initial is None else viewpoint_angles(world_T_cam_initial, world_T_stage)
    angs = [(a - az0, e - el0) for a, e in angs]
    hs = [(a, _lengths(o.measurement, "h")) for a, o in zip(angs, observations) if o.measurement.h_valid]
    vs = [(a, _lengths(o.measurement, "v")) for a, o in zip(angs, observations) if o.measurement.v_valid]
    n_valid = len(hs)
    if n_valid == 0:
        reasons = _frame_reason_summary(observations)
        why = ", ".join(f"{v} x {k}" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1]))
        return _invalid(method, f"all {len(observations)} frames invalid (no measurable horizontal arm"
                        + (f": {why})" if why else ")"))
    if n_valid < min_frames:
        return _invalid(method, f"too few valid frames: {n_valid} < {min_frames}", n_valid)
    theta, at_edge, step, _ = _argmax_angle(np.array([a[0] for a, _ in hs]), np.array([L for _, L in hs]))
    if at_edge:
        return _invalid(method, f"maximum of L_h at the scan's edge (psi_az = {np.rad2deg(theta):.1f} deg): "
                        "the true azimuth may lie outside the scan", n_valid)
    flags, phi, el_step = [], 0.0, float("nan")
    el = np.array([a[1] for a, _ in vs]) if vs else np.zeros(0)
    if len(vs) >= min_frames and np.rad2deg(np.ptp(el)) >= min_elevation_span_deg:
        phi, el_edge, el_step, _ = _argmax_angle(el, np.array([L for _, L in vs]))
        if el_edge:
            return _invalid(method, f"maximum of L_v at the scan's edge (psi_el = {np.rad2deg(phi):.1f} deg): "
                            "the true elevation may lie outside the scan", n_valid)
    else:
        flags.append("elevation_not_scanned")
    half = 0.5 * np.rad2deg(np.nanmax([step, el_step]))
    return Estimate(float(theta), float(phi), normal_from_angles(theta, phi), float(half), n_valid, method, True,
                    "", tuple(flags), 0.5 * np.rad2deg(step),
                    0.5 * np.rad2deg(el_step) if np.isfinite(el_step) else 0.0)


def _triangulate(origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Least-squares point closest to all rays (origins, unit dirs)."""
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for o, d in zip(origins, dirs):
        p = np.eye(3) - np.outer(d, d)
        a += p
        b += p @ o
    return np.linalg.lstsq(a, b, rcond=None)[0]


def estimate_endpoints(observations: list[ViewObservation], world_T_stage: np.ndarray, intrinsics: CameraIntrinsics,
                       arm_length_mm: float = 50.0, r_mm: float = 100.0, min_frames: int = 3,
                       max_extrapolation_deg: float = 5.0, max_uncertainty_deg: float = 3.0) -> Estimate:
    """Projective fit of the plate normal to the centre and endpoints of every valid frame (see module docstring).

    Used by `estimate_model` when the observations carry no mist texture (e.g. masks without images)."""
    method = "model_endpoints"
    frames = []
    for o in observations:
        m = o.measurement
        if m.centre_px is None or not (m.h_valid or m.v_valid or any(not c for c in m.cut.values())):
            continue
        cam_T_stage = invert(o.world_T_cam) @ world_T_stage
        # Which stage direction each image half points to (the camera's roll is known from its pose).
        stage_R_cam = cam_T_stage[:3, :3].T
        right_is_py = stage_R_cam[1, 0] >= 0.0  # camera x vs stage y
        down_is_mz = stage_R_cam[2, 1] <= 0.0   # camera y vs stage z
        obs = [("c", m.centre_px)]
        for s in HALVES:
            if s in m.endpoints_px and not m.cut.get(s, True):
                obs.append((s, m.endpoints_px[s]))
        if len(obs) >= 3:
            frames.append((cam_T_stage, obs, right_is_py, down_is_mz, viewpoint_angles(o.world_T_cam, world_T_stage)))
    n_valid = len(frames)
    if not observations or n_valid == 0:
        return _invalid(method, f"all {len(observations)} frames invalid (no measured cross)")
    if n_valid < min_frames:
        return _invalid(method, f"too few valid frames: {n_valid} < {min_frames}", n_valid)

    # Initial guess: centre from the centre rays; half-lengths from the commanded 2l; normal 0 (or the paper's).
    origins, dirs = [], []
    for cam_T_stage, obs, *_ in frames:
        stage_T_cam = invert(cam_T_stage)
        u, v = obs[0][1]
        ray = np.array([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, 1.0])
        origins.append(stage_T_cam[:3, 3])
        dirs.append(stage_T_cam[:3, :3] @ ray / np.linalg.norm(ray))
    c0 = _triangulate(np.array(origins), np.array(dirs))
    h0 = arm_length_mm / 2000.0
    psis = np.array([f[4] for f in frames])
    x0 = np.concatenate([[float(np.median(psis[:, 0])), 0.0], c0, [h0] * 4])
    k = intrinsics

    def points(x):
        th, ph = x[0], x[1]
        n = normal_from_angles(th, ph)
        c = x[2:5]
        a_h = np.array([-n[1] / n[0], 1.0, 0.0])
        a_v = np.array([-n[2] / n[0], 0.0, 1.0])
        return c, a_h, a_v, x[5:9]

    def residuals(x):
        c, a_h, a_v, hl = points(x)
        res = []
        for cam_T_stage, obs, right_is_py, down_is_mz, _ in frames:
            sh = 1.0 if right_is_py else -1.0
            sv = -1.0 if down_is_mz else 1.0
            tips = {"c": c, "right": c + sh * hl[0] * a_h, "left": c - sh * hl[1] * a_h,
                    "down": c + sv * hl[2] * a_v, "up": c - sv * hl[3] * a_v}
            for name, uv in obs:
                p = cam_T_stage[:3, :3] @ tips[name] + cam_T_stage[:3, 3]
                z = max(p[2], 1e-6)
                res.append(k.fx * p[0] / z + k.cx - uv[0])
                res.append(k.fy * p[1] / z + k.cy - uv[1])
        return np.array(res)

    lim = np.deg2rad(75.0)
    lo = np.concatenate([[-lim, -lim], c0 - 0.05, [1e-4] * 4])
    hi = np.concatenate([[lim, lim], c0 + 0.05, [0.2] * 4])
    sol = least_squares(residuals, np.clip(x0, lo + 1e-9, hi - 1e-9), bounds=(lo, hi), loss="soft_l1",
                        f_scale=3.0, x_scale=np.concatenate([[0.1, 0.1], [0.005] * 3, [0.005] * 4]))
    if not sol.success:
        return _invalid(method, f"model fit did not converge: {sol.message}", n_valid)
    theta, phi = float(sol.x[0]), float(sol.x[1])
    r = sol.fun
    dof = max(len(r) - len(sol.x), 1)
    s2 = float(r @ r) / dof
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * s2
        sd = np.sqrt(np.clip(np.diag(cov)[:2], 0.0, None))
    except np.linalg.LinAlgError:
        sd = np.array([np.inf, np.inf])
    sd_deg = np.rad2deg(sd)
    unc = float(np.hypot(sd_deg[0] * np.cos(phi), sd_deg[1]))
    details = {"rms_px": float(np.sqrt(np.mean(r**2))), "centre_stage_m": sol.x[2:5].tolist(),
               "half_lengths_mm": dict(zip(("right", "left", "down", "up"), (1000 * sol.x[5:9]).tolist()))}
    est = Estimate(theta, phi, normal_from_angles(theta, phi), unc, n_valid, method, True, "", (),
                   float(sd_deg[0]), float(sd_deg[1]), details)
    span = np.rad2deg([psis[:, 0].min(), psis[:, 0].max()])
    if not (span[0] - max_extrapolation_deg <= np.rad2deg(theta) <= span[1] + max_extrapolation_deg):
        est.valid = False
        est.reason = (f"estimated azimuth {np.rad2deg(theta):.1f} deg lies outside the scanned range "
                      f"[{span[0]:.1f}, {span[1]:.1f}] deg by more than {max_extrapolation_deg} deg")
    elif not np.isfinite(unc) or unc > max_uncertainty_deg:
        est.valid = False
        est.reason = f"fit too uncertain: {unc:.1f} deg > {max_uncertainty_deg} deg (rms {details['rms_px']:.1f} px)"
    if np.rad2deg(np.ptp(psis[:, 1])) < 2.0:
        est.flags = ("elevation_from_azimuth_scan_parallax",)
    return est


# ------------------------------------------------------------------------------------------------ texture parallax


def _frame_reason_summary(observations: list[ViewObservation]) -> dict:
    """How many frames were rejected for which reason (the reason's text up to its first parenthesis or colon)."""
    counts: dict[str, int] = {}
    for o in observations:
        m = o.measurement
        if m.centre_px is not None:
            continue
        key = (m.reason or "no cross").split(" (")[0].split(":")[0]
        counts[key] = counts.get(key, 0) + 1
    return counts


def _scaled_intrinsics(k: CameraIntrinsics, s: float) -> CameraIntrinsics:
    """Intrinsics of the image resized by `s` (pixel centres: u_s = (u + 0.5) s - 0.5)."""
    return CameraIntrinsics(int(round(k.width * s)), int(round(k.height * s)), k.fx * s, k.fy * s,
                            (k.cx + 0.5) * s - 0.5, (k.cy + 0.5) * s - 0.5)


def _plane_homography(k: np.ndarray, world_T_src: np.ndarray, world_T_dst: np.ndarray, point_w: np.ndarray,
                      normal_w: np.ndarray) -> np.ndarray:
    """Pixels of src -> pixels of dst for the plane through `point_w` with normal `normal_w` (world, m)."""
    src_T_world = invert(world_T_src)
    n = src_T_world[:3, :3] @ normal_w
    d = float(n @ (src_T_world[:3, :3] @ point_w + src_T_world[:3, 3]))
    dst_T_src = invert(world_T_dst) @ world_T_src
    return k @ (dst_T_src[:3, :3] + np.outer(dst_T_src[:3, 3], n) / d) @ np.linalg.inv(k)


def select_pairs(observations: list[ViewObservation], min_baseline_deg: float = 8.0, max_gap_s: float = 1.5,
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


def estimate_model(observations: list[ViewObservation], world_T_stage: np.ndarray, intrinsics: CameraIntrinsics,
                   arm_length_mm: float = 50.0, r_mm: float = 100.0, min_frames: int = 3, min_pairs: int = 4,
                   min_cross_frames: int = 3,
                   min_span_deg: float = 10.0, max_uncertainty_deg: float = 2.0, max_abs_deg: float = 70.0,
                   fit_offset: bool = True, max_offset_mm: float = 10.0,
                   max_extrapolation_deg: float = 5.0, fit_pose_latency: bool = False,
                   max_latency_ms: float = 100.0, max_pairs: int = 32, max_pairs_uncertain: int = 96) -> Estimate:
    """The plate normal from the parallax of the mist's grain across the scan (a projective model fit).

    The mist lies on the plate; the plate passes through the cross centre, which the robot sprayed at the stage
    origin (the plate's hinges pass through it, so this holds for any tilt). For a plate normal n (stage frame,
    from (theta, phi)), two views i, j of the plate are related by the plane homography
    H_ij(n) = K (R_ij + t_ij n_i^T / d_i) K^-1 from the known camera poses. The fit finds the (theta, phi) whose
    homographies best carry each frame's band-passed mist grain (`segment.MistTexture`) onto a frame a few degrees
    later along the scan (per-pair gain for the drying mist; robust loss). Only texture inside each frame's mist
    mask counts, so a faded or cut half-arm only removes its own pixels; the grain does not move as the mist dries,
    unlike the mask's edges. The plane's offset along its normal is fitted too (`fit_offset`; the mist sits a
    fraction of a millimetre in front of the calibrated face, and 0.4 mm of offset would bias the tilt by ~1 deg);
    it is reported in details["plane_offset_mm"]. With `fit_pose_latency` the time by which each frame's pose is
    older than its image is fitted too (within ±`max_latency_ms`; the frames' poses re-read at t + latency from
    the scan's recorded track, `pose_track.PoseTrack`), for a camera not synchronised with the arm; it is reported
    in details["pose_latency_ms"]. Observations without textures (masks only) fall back to
    `estimate_endpoints` (`max_extrapolation_deg` applies there only: the texture fit needs no peak in the scan).

    Frames whose mist blob is not cross-shaped (a steep plate's near half-arms merged, the far ones faded) add their
    grain too, but only in a scan where at least `min_cross_frames` frames show the cross: a blob alone is not
    known to be the sprayed cross.

    At most `max_pairs` frame pairs are fitted; a fit whose 1-sigma exceeds half of `max_uncertainty_deg` is
    redone with up to `max_pairs_uncertain` (steep plates, thin blobs: the 1-sigma roughly halves for ~1 s more).

    Invalid (with the reason) when: no frame shows a cross (with counts of the frames' reasons), fewer than
    `min_cross_frames` do, fewer than
    `min_pairs` usable pairs, the usable views span under `min_span_deg` (a scan too short or too fast), the fit
    fails or lands beyond `max_abs_deg`, or its 1-sigma uncertainty exceeds `max_uncertainty_deg`.
    """
    method = "model"
    if not observations:
        return _invalid(method, "no frames: the scan recorded nothing")
    crosses = [i for i, o in enumerate(observations) if o.measurement.centre_px is not None]
    reasons = _frame_reason_summary(observations)
    why = ", ".join(f"{v} x {k}" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1]))
    if not crosses:
        return _invalid(method, f"no cross in any of the {len(observations)} frames ({why})",
                        details={"frame_reasons": reasons})
    if not any(o.texture is not None for o in observations):
        return estimate_endpoints(observations, world_T_stage, intrinsics, arm_length_mm, r_mm, min_frames,
                                  max_extrapolation_deg)
    if len(crosses) < min_cross_frames:
        return _invalid(method, f"only {len(crosses)} of {len(observations)} frames show a cross "
                        f"(< {min_cross_frames}; others: {why})", len(crosses), details={"frame_reasons": reasons})
    textured = [i for i, o in enumerate(observations) if o.texture is not None]
    if len(textured) < min_frames:
        return _invalid(method, f"too few frames with mist texture: {len(textured)} < {min_frames}"
                        + (f" (others: {why})" if why else ""), len(textured), details={"frame_reasons": reasons})
    psis = np.array([viewpoint_angles(observations[i].world_T_cam, world_T_stage) for i in textured])
    span = float(np.rad2deg(np.hypot(np.ptp(psis[:, 0]), np.ptp(psis[:, 1]))))
    if span < min_span_deg:
        return _invalid(method, f"the views with mist span only {span:.1f} deg < {min_span_deg} deg: no parallax "
                        "(scan too short, too fast for the camera, or the mist gone early)", len(textured),
                        details={"frame_reasons": reasons})
    pairs = select_pairs(observations, max_pairs=max_pairs)
    if len(pairs) < min_pairs:
        return _invalid(method, f"too few frame pairs with a baseline and mist texture: {len(pairs)} < {min_pairs} "
                        f"(a scan too fast gives too few frames, one too slow loses the mist)", len(textured),
                        details={"frame_reasons": reasons})
    scale = observations[pairs[0][0]].texture.scale
    k = _scaled_intrinsics(intrinsics, scale).matrix
    centre_w = world_T_stage[:3, 3]
    stage_r = world_T_stage[:3, :3]

    def shift(x, y):
        return np.array([[1.0, 0.0, x], [0.0, 1.0, y], [0.0, 0.0, 1.0]])

    track = None
    if fit_pose_latency:
        timed = [(o.t_s, o.world_T_cam) for o in observations if np.isfinite(o.t_s)]
        if len(timed) < 2:
            return _invalid(method, "pose latency fit needs frame times (t_s): the observations carry none",
                            len(textured), details={"frame_reasons": reasons})
        track = PoseTrack([t for t, _ in timed], [pose for _, pose in timed])

    data = []
    for i, j in pairs:
        ti, tj = observations[i].texture, observations[j].texture
        mj = tj.values != 0.0
        data.append((observations[i].world_T_cam, observations[j].world_T_cam, ti.values, tj.values[mj],
                     shift(*ti.origin_px), shift(-tj.origin_px[0], -tj.origin_px[1]), mj, tj.values.shape,
                     observations[i].t_s, observations[j].t_s))

    # The fitted vector: (theta, phi) rad, then the plane offset (mm) if fit_offset, then the latency (ms) if asked.
    n_free = 2 + int(fit_offset) + int(fit_pose_latency)

    def unpack(x):
        offset_mm = x[2] if fit_offset and len(x) > 2 else 0.0
        latency_ms = x[n_free - 1] * LATENCY_UNIT_MS if fit_pose_latency and len(x) == n_free else 0.0
        return x[0], x[1], offset_mm, latency_ms

    def residuals(x, subset=None):
        theta_x, phi_x, offset_mm, latency_ms = unpack(x)
        n_w = stage_r @ normal_from_angles(theta_x, phi_x)
        point_w = centre_w + (offset_mm / 1000.0) * n_w
        out = []
        for w_T_i, w_T_j, vi, vj, to_i, from_j, mj, shape, t_i, t_j in (data if subset is None else subset):
            if latency_ms != 0.0:
                w_T_i, w_T_j = track.at(t_i + latency_ms / 1000.0), track.at(t_j + latency_ms / 1000.0)
            h = from_j @ _plane_homography(k, w_T_i, w_T_j, point_w, n_w) @ to_i
            warped = cv2.warpPerspective(vi, h, (shape[1], shape[0]), flags=cv2.INTER_LINEAR)[mj]
            den = float(warped @ warped)
            g = float(warped @ vj) / den if den > 0 else 0.0
            out.append(g * warped - vj)  # where frame i has no texture, warped = 0: the residual is -vj
        return np.concatenate(out)

    # Coarse search (azimuth, and elevation when the scan has elevation parallax), then a robust refinement.
    # The grain is band-passed at ~2 px, and 10 deg of tilt moves it by ~1.5 px over a pair's baseline: a 10-deg
    # grid on a third of the pairs finds the basin; a 5-deg grid around its best point narrows it.
    few = data[::3]
    grid = [(a, e) for a in np.arange(-60.0, 60.1, 10.0) for e in (-20.0, 0.0, 20.0)]
    _, a0, e0 = min((float(np.sum(residuals(np.deg2rad([a, e]), few) ** 2)), a, e) for a, e in grid)
    grid = [(a0 + da, e0 + de) for da in (-5.0, 0.0, 5.0) for de in (-10.0, -5.0, 0.0, 5.0, 10.0)]
    _, a0, e0 = min((float(np.sum(residuals(np.deg2rad([a, e]), few) ** 2)), a, e) for a, e in grid)
    latency0 = 0.0
    if fit_pose_latency:
        # The latency trades against the angles (a late pose turns every viewpoint along the arc): a joint coarse
        # search over latencies, each with its own 5-deg angle grid about the latency-free basin.
        best = None
        for lat_ms in np.arange(-max_latency_ms, max_latency_ms + 1e-9, max_latency_ms / 4.0):
            for da in (-10.0, -5.0, 0.0, 5.0, 10.0):
                for de in ((-5.0, 0.0, 5.0) if np.ptp(psis[:, 1]) > np.deg2rad(2.0) else (0.0,)):
                    x = [*np.deg2rad([a0 + da, e0 + de]), *([0.0] if fit_offset else []), lat_ms / LATENCY_UNIT_MS]
                    cost = float(np.sum(residuals(np.array(x), few) ** 2))
                    if best is None or cost < best[0]:
                        best = (cost, a0 + da, e0 + de, lat_ms)
        _, a0, e0, latency0 = best
    a0, e0 = np.deg2rad([a0, e0])
    scale_px = float(np.median(np.abs(np.concatenate([d[3] for d in data])))) + 1e-6
    try:
        lim = np.deg2rad(80.0)
        x0, x_scale, lo, hi = [a0, e0], [0.05, 0.05], [-lim, -lim], [lim, lim]
        if fit_offset:
            x0, x_scale, lo, hi = x0 + [0.0], x_scale + [1.0], lo + [-max_offset_mm], hi + [max_offset_mm]
        if fit_pose_latency:
            bound = max_latency_ms / LATENCY_UNIT_MS
            x0, x_scale, lo, hi = x0 + [latency0 / LATENCY_UNIT_MS], x_scale + [1.0], lo + [-bound], hi + [bound]
        sol = least_squares(residuals, x0, diff_step=2e-3, x_scale=x_scale, loss="soft_l1", f_scale=scale_px,
                            bounds=(lo, hi), max_nfev=40 + 20 * (n_free - 2))
    except (ValueError, np.linalg.LinAlgError) as exc:
        return _invalid(method, f"texture fit failed: {exc}", len(textured))
    theta, phi = float(sol.x[0]), float(sol.x[1])
    r = sol.fun
    dof = max(len(r) - len(sol.x), 1)
    s2 = float(r @ r) / dof
    # Pixels of the band-passed grain are correlated over about (2 sigma)^2 px: inflate the naive covariance.
    corr_px = 4.0 * 2.0**2
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * s2 * corr_px
        sd_deg = np.rad2deg(np.sqrt(np.clip(np.diag(cov)[:2], 0.0, None)))
    except np.linalg.LinAlgError:
        sd_deg = np.array([np.inf, np.inf])
    unc = float(np.hypot(sd_deg[0] * np.cos(phi), sd_deg[1]))
    details = {"pairs": len(pairs), "frames_with_cross": len(crosses), "frames_textured": len(textured),
               "frames_blob_only": len(set(textured) - set(crosses)),
               "view_span_deg": span, "coarse_deg": [float(np.rad2deg(a0)), float(np.rad2deg(e0))],
               "rms": float(np.sqrt(np.mean(r ** 2))), "frame_reasons": reasons, "nfev": int(sol.nfev),
               "plane_offset_mm": float(unpack(sol.x)[2]), "pose_latency_ms": float(unpack(sol.x)[3])}
    if (not np.isfinite(unc) or unc > 0.5 * max_uncertainty_deg) and max_pairs < max_pairs_uncertain \
            and len(pairs) == max_pairs:
        # An uncertain fit (a steep plate, much of the mist a thin blob) gets every pair the scan offers, up to
        # max_pairs_uncertain: ~1 s more, and the 1-sigma roughly halves; easy scans keep the faster fit.
        return estimate_model(
            observations, world_T_stage, intrinsics, arm_length_mm=arm_length_mm, r_mm=r_mm, min_frames=min_frames,
            min_pairs=min_pairs, min_cross_frames=min_cross_frames, min_span_deg=min_span_deg,
            max_uncertainty_deg=max_uncertainty_deg, max_abs_deg=max_abs_deg, fit_offset=fit_offset,
            max_offset_mm=max_offset_mm, max_extrapolation_deg=max_extrapolation_deg,
            fit_pose_latency=fit_pose_latency, max_latency_ms=max_latency_ms, max_pairs=max_pairs_uncertain,
            max_pairs_uncertain=max_pairs_uncertain)
    est = Estimate(theta, phi, normal_from_angles(theta, phi), unc, len(textured), method, True, "", (),
                   float(sd_deg[0]), float(sd_deg[1]), details)
    if abs(np.rad2deg(theta)) > max_abs_deg or abs(np.rad2deg(phi)) > max_abs_deg:
        est.valid, est.reason = False, (f"texture fit ran to the bounds (azimuth {np.rad2deg(theta):.1f}, elevation "
                                        f"{np.rad2deg(phi):.1f} deg): no consistent plane")
    elif not np.isfinite(unc) or unc > max_uncertainty_deg:
        est.valid, est.reason = False, (f"fit too uncertain: {unc:.1f} deg > {max_uncertainty_deg} deg "
                                        f"({len(pairs)} pairs)")
    return est
