"""The plate normal from a viewpoint scan of the misted cross.

Frames: poses are 4x4 `world_T_cam` (CV camera: z = optical axis) and `world_T_stage` (x = the initial plate normal,
toward the robot; z up). A viewpoint's direction is the reversed optical axis (from the cross toward the camera) in
the stage frame, as (psi_az, psi_el) = geometry.angles_from_normal. Angles in rad inside, `_deg` at the edges;
commanded lengths in mm (2l = `arm_length_mm`, r = `r_mm`).

- `estimate_paper`: the paper's estimator, kept as the baseline: L is the cross's arm length in the image, in
  pixels (`CrossMeasurement.L_h_px` / `L_v_px`: the distance between the two points where the arm's major axis
  leaves the mask's contour); the viewpoint with the largest L_h gives the azimuth, the largest L_v the elevation
  (only if the scan covers elevation; else elevation 0 with the flag "elevation_not_scanned"). Frames marked
  `hold` (taken while the camera holds the arc's end pose, from the commanded motion) are not viewpoints.
  On the twin it misses by 9-21 deg (paper protocol, seed 0, GrabCut masks: RMSE 15.7 deg mirror, 14.3 deg
  glass; the paper reports 4.2 / 5.8): the drying arms lose 20-27 % of L in px over the scan against a viewpoint
  effect of at most 1 - cos 20 deg = 6 %, so the maximum falls in the scan's first 0.4 s whatever the plate.
- `estimate_model`: a projective model fit to the parallax of the mist's grain: the plane (normal and a small
  offset along it) whose plate-plane homographies, from the known camera poses, carry each frame's band-passed
  mist texture onto a frame a few degrees later (see its docstring; the fit itself, its frame pairs and its
  settings, `ModelFitSettings`, are in parallax.py). It needs no peak of L in the scan, and the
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

import numpy as np
from scipy.optimize import least_squares

from wiper_sim.geometry import CameraIntrinsics, angles_from_normal, normal_from_angles
from wiper_sim.perception.cross import CrossMeasurement
from wiper_sim.perception.endpoints import HALF_ORDER, EndpointResiduals, endpoint_frames, initial_guess
from wiper_sim.perception.error_budget import (CalibrationReport, calibration_budget, fit_covariance,
                                               normal_sigma_deg)
from wiper_sim.perception.parallax import ModelFitSettings, PairResiduals, coarse_search, refine, select_pairs
from wiper_sim.perception.pose_track import PoseTrack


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
    first frame (s; NaN when unknown). `hold`: the frame was taken while the commanded motion held the arc's end
    pose (the robot knows its own commands), so it is no new viewpoint of the scan; `estimate_paper` skips it."""

    measurement: CrossMeasurement
    world_T_cam: np.ndarray
    t_s: float = float("nan")
    texture: object | None = None  # segment.MistTexture of the frame, or None
    hold: bool = False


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
    rejection: str = ""

    @property
    def azimuth_deg(self) -> float:
        return float(np.rad2deg(self.azimuth_rad))

    @property
    def elevation_deg(self) -> float:
        return float(np.rad2deg(self.elevation_rad))


def _invalid(method: str, reason: str, n_valid: int = 0, **kw) -> Estimate:
    return Estimate(float("nan"), float("nan"), np.full(3, np.nan), float("nan"), n_valid, method, False, reason,
                    rejection="no_fit", **kw)


def viewpoint_angles(world_T_cam: np.ndarray, world_T_stage: np.ndarray) -> tuple[float, float]:
    """(psi_az, psi_el) rad of the direction toward the camera (the reversed optical axis) in the stage frame."""
    toward_cam = -(world_T_stage[:3, :3].T @ world_T_cam[:3, 2])
    return angles_from_normal(toward_cam)


def _argmax_angle(psis: np.ndarray, lengths: np.ndarray):
    """(psi of the largest length, whether that viewpoint is the first or last in psi order, median psi step, span).
    Ties go to the first in psi order (a stable sort: the frames' order decides nothing else)."""
    order = np.argsort(psis, kind="stable")
    psis, lengths = psis[order], lengths[order]
    i = int(np.argmax(lengths))
    steps = np.diff(psis)
    step = float(np.median(steps)) if len(steps) else float("nan")
    return psis[i], i in (0, len(psis) - 1), step, float(np.ptp(psis)), int(order[i])


def estimate_paper(observations: list[ViewObservation], world_T_stage: np.ndarray, arm_length_mm: float = 50.0,
                   r_mm: float = 100.0, min_frames: int = 3, min_elevation_span_deg: float = 10.0,
                   world_T_cam_initial: np.ndarray | None = None) -> Estimate:
    """The paper's estimator (section II-A), as the paper describes it: L_azimuth is the horizontal arm's length
    in the image, in pixels (`CrossMeasurement.L_h_px`: the distance between the intersections of the cross's
    major axis with the misted area's contour); theta = the turn, from the initial viewing direction
    (`world_T_cam_initial`, the start pose's camera; None: the stage's x axis, i.e. absolute viewpoint angles), to
    the viewpoint with the largest L_h; phi likewise from L_v, only when the views span at least
    `min_elevation_span_deg` in elevation (an elevation scan; the arm's small path deviations do not count).
    Nothing else: no model of the drying mist, no interpolation between viewpoints (`arm_length_mm` and `r_mm`
    are the commanded 2l and r, kept for the signature; the argmax needs neither).

    Frames marked `hold` (the camera holding the arc's end pose) are not viewpoints of the scan: they count
    neither for the maximum nor for the scan's edges. As in the paper the angle is measured from the initial
    direction, so a camera toed in (looking up at the spray axis from below the nozzle) reports 0 at the start
    pose. Invalid when the maximum sits at the first or last viewpoint in angle (the true angle may lie outside
    the scan) or too few viewpoints have a measurable arm. details: the frame of the maximum (index into
    `observations`, its time and L in px) and the number of hold frames left out.
    """
    method = "paper"
    if not observations:
        return _invalid(method, "no frames: the scan recorded nothing")
    n_hold = sum(bool(o.hold) for o in observations)
    views = [(k, o) for k, o in enumerate(observations) if not o.hold]
    if not views:
        return _invalid(method, f"no viewpoints: all {len(observations)} frames were taken during the end hold",
                        details={"frames_hold": n_hold})
    az0, el0 = (0.0, 0.0) if world_T_cam_initial is None else viewpoint_angles(world_T_cam_initial, world_T_stage)
    angs = {k: viewpoint_angles(o.world_T_cam, world_T_stage) for k, o in views}
    angs = {k: (a - az0, e - el0) for k, (a, e) in angs.items()}
    hs = [(k, angs[k], o.measurement.L_h_px) for k, o in views if o.measurement.h_valid]
    vs = [(k, angs[k], o.measurement.L_v_px) for k, o in views if o.measurement.v_valid]
    n_valid = len(hs)
    details = {"length_unit": "px", "frames_hold": n_hold, "viewpoints": len(views)}
    if n_valid == 0:
        reasons = _frame_reason_summary([o for _, o in views])
        why = ", ".join(f"{v} x {k}" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1]))
        return _invalid(method, f"all {len(views)} viewpoints invalid (no measurable horizontal arm"
                        + (f": {why})" if why else ")"), details=details)
    if n_valid < min_frames:
        return _invalid(method, f"too few valid frames: {n_valid} < {min_frames}", n_valid, details=details)
    theta, at_edge, step, _, j = _argmax_angle(np.array([a[0] for _, a, _ in hs]), np.array([L for *_, L in hs]))
    k_max = hs[j][0]
    details.update({"argmax_frame": k_max, "argmax_t_s": float(observations[k_max].t_s),
                    "L_h_max_px": float(hs[j][2]),
                    "L_h_range_px": [float(min(L for *_, L in hs)), float(max(L for *_, L in hs))]})
    if at_edge:
        return _invalid(method, f"maximum of L_h at the scan's edge (psi_az = {np.rad2deg(theta):.1f} deg): "
                        "the true azimuth may lie outside the scan", n_valid, details=details)
    flags, phi, el_step = [], 0.0, float("nan")
    el = np.array([a[1] for _, a, _ in vs]) if vs else np.zeros(0)
    if len(vs) >= min_frames and np.rad2deg(np.ptp(el)) >= min_elevation_span_deg:
        phi, el_edge, el_step, _, jv = _argmax_angle(el, np.array([L for *_, L in vs]))
        details.update({"argmax_frame_v": vs[jv][0], "L_v_max_px": float(vs[jv][2])})
        if el_edge:
            return _invalid(method, f"maximum of L_v at the scan's edge (psi_el = {np.rad2deg(phi):.1f} deg): "
                            "the true elevation may lie outside the scan", n_valid, details=details)
    else:
        flags.append("elevation_not_scanned")
    half = 0.5 * np.rad2deg(np.nanmax([step, el_step]))
    return Estimate(float(theta), float(phi), normal_from_angles(theta, phi), float(half), n_valid, method, True,
                    "", tuple(flags), 0.5 * np.rad2deg(step),
                    0.5 * np.rad2deg(el_step) if np.isfinite(el_step) else 0.0, details)


def estimate_endpoints(observations: list[ViewObservation], world_T_stage: np.ndarray, intrinsics: CameraIntrinsics,
                       arm_length_mm: float = 50.0, r_mm: float = 100.0, min_frames: int = 3,
                       max_extrapolation_deg: float = 5.0, max_uncertainty_deg: float = 3.0, drying_order: int = 2,
                       calibration: CalibrationReport = CalibrationReport(), max_rms_px: float = 4.0) -> Estimate:
    """The mask-only model (endpoints.py): the projective fit of every valid frame's centre and half-arm tips, with
    each half-arm drying in time (a polynomial of `drying_order`; 0 when the frames carry no times); its 1-sigma
    is the frame-clustered sandwich plus the calibration's budget, as the grain fit's. Used by `estimate_model`
    when the observations carry no mist texture or the grain does not register; flagged "evidence:mask_ends"."""
    method = "model_endpoints"
    frames = endpoint_frames(observations, world_T_stage, viewpoint_angles)
    n_valid = len(frames)
    if not observations or n_valid == 0:
        return _invalid(method, f"all {len(observations)} frames invalid (no measured cross)")
    if n_valid < min_frames:
        return _invalid(method, f"too few valid frames: {n_valid} < {min_frames}", n_valid)
    timed = [f for f in frames if np.isfinite(f["t_s"])]
    order = drying_order if len(timed) == len(frames) and len(frames) > 3 * (drying_order + 1) else 0
    track = None
    if len(timed) >= 2:
        track = PoseTrack([f["t_s"] for f in timed], [f["world_T_cam"] for f in timed])
    residuals = EndpointResiduals(frames, world_T_stage, intrinsics, order, track)
    x0 = initial_guess(frames, world_T_stage, intrinsics, arm_length_mm, order)
    n_coeff = 4 * (order + 1)
    lim = np.deg2rad(75.0)
    lo = np.concatenate([[-lim, -lim], x0[2:5] - 0.05, np.tile([1e-4] + [-0.2] * order, 4)])
    hi = np.concatenate([[lim, lim], x0[2:5] + 0.05, np.tile([0.2] + [0.2] * order, 4)])
    sol = least_squares(residuals, np.clip(x0, lo + 1e-9, hi - 1e-9), bounds=(lo, hi), loss="soft_l1",
                        f_scale=3.0, x_scale=np.concatenate([[0.1, 0.1], [0.005] * 3, [0.005] * n_coeff]))
    if not sol.success:
        return _invalid(method, f"model fit did not converge: {sol.message}", n_valid)
    theta, phi = float(sol.x[0]), float(sol.x[1])
    r = sol.fun
    fit = fit_covariance(residuals, sol.x, 3.0)
    budget = calibration_budget(residuals, fit, calibration, world_T_stage[:3, 3])
    legs = _endpoint_legs(frames, observations, world_T_stage, intrinsics, order, track, sol.x, lo, hi)
    if len(legs) >= 2:
        budget["scan_consistency"] = _spread_covariance(legs, sol.x)
    sd_az, sd_el, unc = normal_sigma_deg(fit.covariance + sum(budget.values(), np.zeros_like(fit.covariance)), phi)
    half_now = residuals.half_lengths_m(sol.x, 0.0)
    details = {"rms_px": float(np.sqrt(np.mean(r**2))), "centre_stage_m": sol.x[2:5].tolist(),
               "half_lengths_mm": dict(zip(HALF_ORDER, (1000 * half_now).tolist())), "drying_order": order,
               "uncertainty_budget_deg": {"statistical": normal_sigma_deg(fit.covariance, phi)[2],
                                          **{k: normal_sigma_deg(v, phi)[2] for k, v in budget.items()}}}
    est = Estimate(theta, phi, normal_from_angles(theta, phi), unc, n_valid, method, True, "",
                   ("evidence:mask_ends",), sd_az, sd_el, details)
    psis = np.array([f["psi"] for f in frames])
    span = np.rad2deg([psis[:, 0].min(), psis[:, 0].max()])
    if not (span[0] - max_extrapolation_deg <= np.rad2deg(theta) <= span[1] + max_extrapolation_deg):
        est.valid, est.rejection = False, "out_of_range"
        est.reason = (f"estimated azimuth {np.rad2deg(theta):.1f} deg lies outside the scanned range "
                      f"[{span[0]:.1f}, {span[1]:.1f}] deg by more than {max_extrapolation_deg} deg")
    elif details["rms_px"] > max_rms_px:
        # The masks' edges scatter by 1-2 px; far more means the arms' ends do not follow the model (a blob, a
        # reflection in the mask), and its 1-sigma, read off the same misfit, cannot be trusted either.
        est.valid, est.rejection = False, "misfit"
        est.reason = (f"the arms' ends do not follow the model: rms {details['rms_px']:.1f} px > {max_rms_px} px")
    elif not np.isfinite(unc) or unc > max_uncertainty_deg:
        est.valid, est.rejection = False, "uncertain"
        est.reason = f"fit too uncertain: {unc:.1f} deg > {max_uncertainty_deg} deg (rms {details['rms_px']:.1f} px)"
    if np.rad2deg(np.ptp(psis[:, 1])) < 2.0:
        est.flags = est.flags + ("elevation_from_azimuth_scan_parallax",)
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


@dataclass
class _Screened:
    """What screening a scan found: the frames with a cross and with mist texture (indices), the frames' reasons
    (counts), the textured views' directions (N, 2) rad and their span (deg)."""

    crosses: list
    textured: list
    reasons: dict
    psis: np.ndarray
    span_deg: float


def estimate_model(observations: list[ViewObservation], world_T_stage: np.ndarray, intrinsics: CameraIntrinsics,
                   settings: ModelFitSettings = ModelFitSettings(), *, arm_length_mm: float = 50.0,
                   r_mm: float = 100.0, calibration: CalibrationReport = CalibrationReport()) -> Estimate:
    """The plate normal from the parallax of the mist's grain across the scan (a projective model fit).

    The mist lies on the plate; the plate passes through the cross centre, which the robot sprayed at the stage
    origin (the plate's hinges pass through it, so this holds for any tilt). For a plate normal n (stage frame,
    from (theta, phi)), two views i, j of the plate are related by the plane homography
    H_ij(n) = K (R_ij + t_ij n_i^T / d_i) K^-1 from the known camera poses. The fit finds the (theta, phi) whose
    homographies best carry each frame's band-passed mist grain (`segment.MistTexture`) onto a frame a few degrees
    later along the scan (per-pair gain for the drying mist; robust loss; see parallax.py). Only texture inside
    each frame's mist mask counts, so a faded or cut half-arm only removes its own pixels; the grain does not move
    as the mist dries, unlike the mask's edges. The plane's offset along its normal is fitted too
    (`settings.fit_offset`; the mist sits a fraction of a millimetre in front of the calibrated face, and 0.4 mm of
    offset would bias the tilt by ~1 deg); it is reported in details["plane_offset_mm"]. With
    `settings.fit_pose_latency` the time by which each frame's pose is older than its image is fitted too (within
    ±`max_latency_ms`; the frames' poses re-read at t + latency from the scan's recorded track,
    `pose_track.PoseTrack`), for a camera not synchronised with the arm; it is reported in
    details["pose_latency_ms"]. Observations without textures (masks only) fall back to `estimate_endpoints`
    with the commanded `arm_length_mm` (2l) and `r_mm` (`max_extrapolation_deg` applies there only: the texture
    fit needs no peak in the scan).

    Frames whose mist blob is not cross-shaped (a steep plate's near half-arms merged, the far ones faded) add their
    grain too, but only in a scan where at least `min_cross_frames` frames show the cross: a blob alone is not
    known to be the sprayed cross.

    The steps: screen the frames, choose the pairs (at most `max_pairs`), fit them; a fit whose 1-sigma exceeds half
    of `max_uncertainty_deg` is redone with up to `max_pairs_uncertain` pairs (steep plates, thin blobs: the
    1-sigma roughly halves for ~1 s more); then judge the fit. The settings are `ModelFitSettings`' (units there).

    Invalid (with the reason) when: no frame shows a cross (with counts of the frames' reasons), fewer than
    `min_cross_frames` do, fewer than `min_pairs` usable pairs, the usable views span under `min_span_deg` (a scan
    too short or too fast), the fit fails or lands beyond `max_abs_deg`, or its 1-sigma uncertainty exceeds
    `max_uncertainty_deg`.
    """
    screened = _screen_frames(observations, world_T_stage, intrinsics, settings, arm_length_mm, r_mm, calibration)
    if isinstance(screened, Estimate):
        return screened
    pairs = _choose_pairs(observations, screened, settings, settings.max_pairs)
    if isinstance(pairs, Estimate):
        return pairs
    needs_track = (settings.fit_pose_latency or calibration.rolling_shutter_ms > 0.0
                   or calibration.timestamp_jitter_ms > 0.0)
    track = _pose_track(observations, screened) if needs_track else None
    if isinstance(track, Estimate):
        return track
    est = _fit_pairs(observations, world_T_stage, intrinsics, screened, pairs, track, settings, calibration)
    if est.valid and _needs_more_pairs(est, len(pairs), settings):
        est = _refit_with_more_pairs(observations, world_T_stage, intrinsics, screened, track, settings, calibration)
    est = _judge_fit(est, settings) if est.valid else est
    if est.valid:
        est.flags = est.flags + ("evidence:grain",)
    elif est.details.get("grain_explained", 1.0) < settings.min_grain_explained:
        # No grain to register (a film without texture, or one too faint or fine for the camera): the arms' ends.
        fallback = estimate_endpoints(observations, world_T_stage, intrinsics, arm_length_mm, r_mm,
                                      settings.min_frames, settings.max_extrapolation_deg, calibration=calibration)
        fallback.details["grain_fit"] = est.reason
        return fallback
    return est


def _screen_frames(observations, world_T_stage, intrinsics, settings: ModelFitSettings, arm_length_mm: float,
                   r_mm: float, calibration: CalibrationReport) -> _Screened | Estimate:
    """The scan's frames checked in order (frames, crosses, textures, cross frames, textured frames, span): an
    invalid Estimate naming the first check that fails, `estimate_endpoints`' result for a scan without textures,
    else what the fit needs of the frames."""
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
        return estimate_endpoints(observations, world_T_stage, intrinsics, arm_length_mm, r_mm, settings.min_frames,
                                  settings.max_extrapolation_deg, calibration=calibration)
    if len(crosses) < settings.min_cross_frames:
        return _invalid(method, f"only {len(crosses)} of {len(observations)} frames show a cross "
                        f"(< {settings.min_cross_frames}; others: {why})", len(crosses),
                        details={"frame_reasons": reasons})
    textured = [i for i, o in enumerate(observations) if o.texture is not None]
    if len(textured) < settings.min_frames:
        return _invalid(method, f"too few frames with mist texture: {len(textured)} < {settings.min_frames}"
                        + (f" (others: {why})" if why else ""), len(textured), details={"frame_reasons": reasons})
    psis = np.array([viewpoint_angles(observations[i].world_T_cam, world_T_stage) for i in textured])
    span = float(np.rad2deg(np.hypot(np.ptp(psis[:, 0]), np.ptp(psis[:, 1]))))
    if span < settings.min_span_deg:
        return _invalid(method, f"the views with mist span only {span:.1f} deg < {settings.min_span_deg} deg: no "
                        "parallax (scan too short, too fast for the camera, or the mist gone early)", len(textured),
                        details={"frame_reasons": reasons})
    return _Screened(crosses, textured, reasons, psis, span)


def _choose_pairs(observations, screened: _Screened, settings: ModelFitSettings,
                  max_pairs: int) -> list[tuple[int, int]] | Estimate:
    """At most `max_pairs` frame pairs (`parallax.select_pairs`), or an invalid Estimate when under min_pairs."""
    pairs = select_pairs(observations, max_pairs=max_pairs)
    if len(pairs) < settings.min_pairs:
        return _invalid("model", f"too few frame pairs with a baseline and mist texture: {len(pairs)} < "
                        f"{settings.min_pairs} (a scan too fast gives too few frames, one too slow loses the mist)",
                        len(screened.textured), details={"frame_reasons": screened.reasons})
    return pairs


def _pose_track(observations, screened: _Screened) -> PoseTrack | Estimate:
    """The scan's recorded camera track (for the pose-latency fit, the rolling shutter's image velocity and the
    time stamps' error budget), or an invalid Estimate when the frames carry no times."""
    timed = [(o.t_s, o.world_T_cam) for o in observations if np.isfinite(o.t_s)]
    if len(timed) < 2:
        return _invalid("model", "the pose-latency fit, the rolling-shutter correction and the time-stamp budget "
                        "need frame times (t_s): the observations carry none",
                        len(screened.textured), details={"frame_reasons": screened.reasons})
    return PoseTrack([t for t, _ in timed], [pose for _, pose in timed])


def _fit_pairs(observations, world_T_stage, intrinsics, screened: _Screened, pairs, track,
               settings: ModelFitSettings, calibration: CalibrationReport) -> Estimate:
    """The texture fit of `pairs`: coarse search, then the robust refinement, then its 1-sigma (the fit's own
    clustered covariance plus the calibration's budget, error_budget.py); a valid Estimate not yet judged
    (`_judge_fit`), or an invalid one when the refinement fails."""
    weights = balanced_leg_weights(observations, world_T_stage, pairs)
    drying = fits_drying(observations, pairs, settings)
    residuals = PairResiduals(observations, pairs, intrinsics, world_T_stage, settings.fit_offset,
                              settings.fit_pose_latency, track, readout_s=calibration.rolling_shutter_ms / 1000.0,
                              pair_weights=weights, fit_drying=drying, drying_terms=settings.drying_terms,
                              drying_per_arm=settings.drying_per_arm)
    a0, e0, latency0 = coarse_search(residuals, screened.psis, settings)
    a0, e0 = np.deg2rad([a0, e0])
    scale_px = residuals.scale_px()
    try:
        sol = refine(residuals, a0, e0, latency0, scale_px, settings)
    except (ValueError, np.linalg.LinAlgError) as exc:
        return _invalid("model", f"texture fit failed: {exc}", len(screened.textured))
    theta, phi = float(sol.x[0]), float(sol.x[1])
    r = sol.fun
    fit = fit_covariance(residuals, sol.x, scale_px)
    budget = calibration_budget(residuals, fit, calibration, world_T_stage[:3, 3])
    legs = _leg_estimates(observations, world_T_stage, intrinsics, pairs, track, settings, calibration, residuals,
                          sol.x, scale_px)
    if len(legs) >= 2:
        budget["scan_consistency"] = _spread_covariance(legs, sol.x)
    sd_az, sd_el, unc = normal_sigma_deg(fit.covariance + sum(budget.values(), np.zeros_like(fit.covariance)), phi)
    textured, crosses = screened.textured, screened.crosses
    grain_power = residuals.grain_power()
    details = {"grain_explained": 1.0 - float(r @ r) / grain_power if grain_power > 0 else 0.0,
               "pairs": len(pairs), "frames_with_cross": len(crosses), "frames_textured": len(textured),
               "frames_blob_only": len(set(textured) - set(crosses)),
               "view_span_deg": screened.span_deg, "coarse_deg": [float(np.rad2deg(a0)), float(np.rad2deg(e0))],
               "rms": float(np.sqrt(np.mean(r ** 2))), "frame_reasons": screened.reasons, "nfev": int(sol.nfev),
               "plane_offset_mm": float(residuals.unpack(sol.x)[2]),
               "pose_latency_ms": float(residuals.unpack(sol.x)[3]),
               "uncertainty_budget_deg": {"statistical": normal_sigma_deg(fit.covariance, phi)[2],
                                          **{k: normal_sigma_deg(v, phi)[2] for k, v in budget.items()}},
               "rolling_shutter_corrected_ms": calibration.rolling_shutter_ms,
               "legs_deg": {name: [float(np.rad2deg(x[0])), float(np.rad2deg(x[1]))] for name, x in legs.items()},
               "legs_balanced": weights is not None,
               "drying_shrink": list(residuals.drying(sol.x)) if drying else None}
    return Estimate(theta, phi, normal_from_angles(theta, phi), unc, len(textured), "model", True, "", (),
                    sd_az, sd_el, details)


MIN_LEG_PAIRS = 6  # frame pairs a leg of the scan needs to be fitted on its own


def fits_drying(observations, pairs, settings: ModelFitSettings) -> bool:
    """Whether the fit models the arms' drying shrink: asked for, and every paired frame has a time."""
    return settings.fit_drying and all(np.isfinite(observations[k].t_s) for pair in pairs for k in pair)


def balanced_leg_weights(observations, world_T_stage, pairs) -> list[float] | None:
    """Pair weights that give the two legs of an axis (the pairs whose view turns one way, and the other way) equal
    shares of that axis's pairs in the joint fit, or None when no axis was scanned both ways.

    The mist changes while it dries, and a change in time reads as a tilt whose sign follows the way the view
    turns (see `_leg_estimates`); a scan that goes out and back cancels that bias to first order only when both
    ways count alike, and the paper's arc spends about three times as long on its way back as on its way out."""
    legs = [_leg_of(observations, world_T_stage, i, j) for i, j in pairs]
    counts = {name: legs.count(name) for name in set(legs)}
    weights, balanced = [], False
    for name in legs:
        axis = name[:-1]
        n_this, n_other = counts[name], counts.get(axis + ("-" if name.endswith("+") else "+"), 0)
        if n_other >= MIN_LEG_PAIRS and n_this >= MIN_LEG_PAIRS:
            weights.append((n_this + n_other) / (2.0 * n_this))
            balanced = True
        else:
            weights.append(1.0)
    return weights if balanced else None


MIN_LEG_FRAMES = 10  # frames a leg needs for the mask-only model's own fit


def _endpoint_legs(frames, observations, world_T_stage, intrinsics, order, track, x_all, lo, hi) -> dict:
    """The mask-only fit redone on each leg of the scan (frames whose view turns the same way as to the next
    frame), from the joint solution; see `_leg_estimates`."""
    groups: dict[str, list] = {}
    for a, b in zip(frames, frames[1:]):
        groups.setdefault(_leg_of(observations, world_T_stage, a["index"], b["index"]), []).append(a)
    out = {}
    for name, leg_frames in sorted(groups.items()):
        if len(leg_frames) < MIN_LEG_FRAMES:
            continue
        leg = EndpointResiduals(leg_frames, world_T_stage, intrinsics, order, track)
        sol = least_squares(leg, np.clip(x_all, lo + 1e-9, hi - 1e-9), bounds=(lo, hi), loss="soft_l1", f_scale=3.0,
                            x_scale=np.concatenate([[0.1, 0.1], [0.005] * 3, [0.005] * (len(x_all) - 5)]))
        if sol.success:
            out[name] = np.asarray(sol.x, float)
    return out


def _leg_of(observations, world_T_stage, i: int, j: int) -> str:
    """Which way the view turns from frame i to frame j: "azimuth+", "azimuth-", "elevation+" or "elevation-"."""
    a_i, e_i = viewpoint_angles(observations[i].world_T_cam, world_T_stage)
    a_j, e_j = viewpoint_angles(observations[j].world_T_cam, world_T_stage)
    if abs(a_j - a_i) >= abs(e_j - e_i):
        return "azimuth+" if a_j > a_i else "azimuth-"
    return "elevation+" if e_j > e_i else "elevation-"


def _leg_estimates(observations, world_T_stage, intrinsics, pairs, track, settings: ModelFitSettings,
                   calibration: CalibrationReport, joint: PairResiduals, x_all: np.ndarray, scale_px: float) -> dict:
    """The fit redone on each leg of the scan alone (the pairs whose view turns the same way), from the joint
    solution: {leg: parameters}. The mist changes while it dries, and a change in time reads as a tilt whose sign
    follows the direction the view turns; legs turning opposite ways disagree by about twice that bias, which the
    pairs' own scatter never shows. The joint fit models the arms' drying shrink (parallax.PairResiduals); a leg
    alone cannot tell that shrink from a tilt along its own turn, so each leg keeps the joint's shrink fixed, and
    the legs' spread measures what the drying model leaves unexplained."""
    groups: dict[str, list] = {}
    for i, j in pairs:
        groups.setdefault(_leg_of(observations, world_T_stage, i, j), []).append((i, j))
    out = {}
    for name, leg_pairs in sorted(groups.items()):
        if len(leg_pairs) < MIN_LEG_PAIRS:
            continue
        leg = PairResiduals(observations, leg_pairs, intrinsics, world_T_stage, settings.fit_offset,
                            settings.fit_pose_latency, track, readout_s=calibration.rolling_shutter_ms / 1000.0,
                            drying_per_arm=joint.drying_per_arm, fixed_drying=joint.drying(x_all),
                            drying_t_mid_s=joint.t_mid_s)
        latency0 = joint.unpack(x_all)[3]
        try:
            sol = refine(leg, float(x_all[0]), float(x_all[1]), latency0, scale_px, settings)
        except (ValueError, np.linalg.LinAlgError):
            continue
        out[name] = np.asarray(sol.x, float)
    return out


def _spread_covariance(legs: dict, x_all: np.ndarray) -> np.ndarray:
    """The legs' spread about the joint fit, mean of (x_leg - x)(x_leg - x)^T over the legs: two legs biased
    +b and -b about a joint fit between them give b^2 (angles only; the offset and latency are left out)."""
    cov = np.zeros((len(x_all), len(x_all)))
    for x in legs.values():
        d = np.zeros(len(x_all))
        d[:2] = x[:2] - x_all[:2]
        cov += np.outer(d, d)
    return cov / len(legs)


def _needs_more_pairs(est: Estimate, n_pairs: int, settings: ModelFitSettings) -> bool:
    """An uncertain fit (1-sigma over half of max_uncertainty_deg: a steep plate, much of the mist a thin blob) that
    was cut at max_pairs gets every pair the scan offers, up to max_pairs_uncertain: ~1 s more, and the 1-sigma
    roughly halves; easy scans keep the faster fit."""
    unc = est.details.get("uncertainty_budget_deg", {}).get("statistical", est.uncertainty_deg)  # more pairs help it
    return bool((not np.isfinite(unc) or unc > 0.5 * settings.max_uncertainty_deg)
                and settings.max_pairs < settings.max_pairs_uncertain and n_pairs == settings.max_pairs)


def _refit_with_more_pairs(observations, world_T_stage, intrinsics, screened: _Screened, track,
                           settings: ModelFitSettings, calibration: CalibrationReport) -> Estimate:
    """The fit redone on up to max_pairs_uncertain pairs (not yet judged), or an invalid Estimate."""
    pairs = _choose_pairs(observations, screened, settings, settings.max_pairs_uncertain)
    if isinstance(pairs, Estimate):
        return pairs
    return _fit_pairs(observations, world_T_stage, intrinsics, screened, pairs, track, settings, calibration)


def _judge_fit(est: Estimate, settings: ModelFitSettings) -> Estimate:
    """`est` made invalid, with the reason, when it ran beyond max_abs_deg or is too uncertain."""
    theta, phi, unc = est.azimuth_rad, est.elevation_rad, est.uncertainty_deg
    if abs(np.rad2deg(theta)) > settings.max_abs_deg or abs(np.rad2deg(phi)) > settings.max_abs_deg:
        est.valid, est.rejection = False, "bounds"
        est.reason = (f"texture fit ran to the bounds (azimuth {np.rad2deg(theta):.1f}, elevation "
                      f"{np.rad2deg(phi):.1f} deg): no consistent plane")
    elif est.details["grain_explained"] < settings.min_grain_explained:
        est.valid, est.rejection = False, "no_grain"
        est.reason = (f"the mist's grain does not register between views: the fitted plane "
                      f"explains {100 * est.details['grain_explained']:.0f} % of its variance "
                      f"(< {100 * settings.min_grain_explained:.0f} %)")
    elif not np.isfinite(unc) or unc > settings.max_uncertainty_deg:
        est.valid, est.rejection = False, "uncertain"
        est.reason = (f"fit too uncertain: {unc:.1f} deg > {settings.max_uncertainty_deg} deg "
                      f"({est.details['pairs']} pairs)")
    return est
