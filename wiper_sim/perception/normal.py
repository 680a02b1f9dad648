"""The plate normal from a viewpoint scan of the misted cross.

Frames: poses are 4x4 `world_T_cam` (CV camera: z = optical axis) and `world_T_stage` (x = the initial plate normal,
toward the robot; z up). A viewpoint's direction is the reversed optical axis (from the cross toward the camera) in
the stage frame, as (psi_az, psi_el) = geometry.angles_from_normal. Angles in rad inside, `_deg` at the edges;
commanded lengths in mm (2l = `arm_length_mm`, r = `r_mm`).

- `estimate_paper`: the paper's estimator: the viewpoint with the largest L_h gives the azimuth, the largest L_v
  the elevation (only if the scan covers elevation; else elevation 0 with the flag "elevation_not_scanned").
- `estimate_model`: a projective model fit. The robot sprayed along stage -x, so each half-arm tip is the point
  C + h * a on the plate, with a_h = e_y - (n_y/n_x) e_x and a_v = e_z - (n_z/n_x) e_x (the spray-frame arm
  projected onto the plate of normal n; |a_h| = 1/cos(theta) for phi = 0, the paper's L = 2l / cos(theta)).
  The normal (theta, phi), the centre C and the four half-lengths h are fitted so the projections of C and the
  tips match the measured centre and endpoints in every frame (robust loss, px). A faded or cut half-arm only
  shortens or drops its own h, so the near half and the centre carry the fit. Uncertainty from the Jacobian.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from wiper_sim.geometry import CameraIntrinsics, angles_from_normal, invert, normal_from_angles
from wiper_sim.perception.cross import HALVES, CrossMeasurement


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
    """One frame of the scan: its cross measurement and the camera pose world_T_cam (m)."""

    measurement: CrossMeasurement
    world_T_cam: np.ndarray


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
                   r_mm: float = 100.0, min_frames: int = 3, min_elevation_span_deg: float = 2.0) -> Estimate:
    """The paper's estimator: theta = psi_az of the frame with the largest L_h (phi likewise from L_v)."""
    method = "paper"
    angs = [viewpoint_angles(o.world_T_cam, world_T_stage) for o in observations]
    hs = [(a, _lengths(o.measurement, "h")) for a, o in zip(angs, observations) if o.measurement.h_valid]
    vs = [(a, _lengths(o.measurement, "v")) for a, o in zip(angs, observations) if o.measurement.v_valid]
    n_valid = len(hs)
    if not observations or n_valid == 0:
        return _invalid(method, f"all {len(observations)} frames invalid (no measurable horizontal arm)")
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
                    "", tuple(flags), 0.5 * np.rad2deg(step), 0.5 * np.rad2deg(el_step) if np.isfinite(el_step) else 0.0)


def _triangulate(origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Least-squares point closest to all rays (origins, unit dirs)."""
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for o, d in zip(origins, dirs):
        p = np.eye(3) - np.outer(d, d)
        a += p
        b += p @ o
    return np.linalg.lstsq(a, b, rcond=None)[0]


def estimate_model(observations: list[ViewObservation], world_T_stage: np.ndarray, intrinsics: CameraIntrinsics,
                   arm_length_mm: float = 50.0, r_mm: float = 100.0, min_frames: int = 3,
                   max_extrapolation_deg: float = 5.0, max_uncertainty_deg: float = 3.0) -> Estimate:
    """Projective fit of the plate normal to the centre and endpoints of every valid frame (see module docstring)."""
    method = "model"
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
