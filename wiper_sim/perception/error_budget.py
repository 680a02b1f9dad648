"""The grain-parallax estimate's 1-sigma: its own noise, and what the robot knows it does not know exactly.

A fit's scatter is only part of its error on a real cell: the hand-eye transform, the intrinsics, the arm's
absolute accuracy, the webcam's time stamps and its rolling-shutter readout are all known only to their stated
accuracy, and each moves the estimate by an amount the scatter never shows. This module gives both:

- `fit_covariance`: the statistical covariance of the fitted parameters, a sandwich clustered by frame pair,
  A^-1 B A^-1 with A = sum_p J_p^T W_p J_p and B = sum_p s_p s_p^T, s_p = J_p^T W_p r_p (W: the robust loss's
  weights 1 / sqrt(1 + (r/f)^2) at the solution; J by central differences). Pixels of one pair are correlated
  (the band-passed grain, a pose error common to the pair), pairs are nearly independent, so the clustered form
  needs no guess of the grain's correlation length.
- `calibration_budget`: the first-order change of the estimate for each calibrated quantity moved by its stated
  1-sigma (`CalibrationReport`, from the cell's calibration reports and data sheets, never from the trial's draws):
  dx = -A^-1 sum_p J_p^T W_p (r'_p - r_p), r' the residuals under the moved calibration. Per-axis moves are
  independent; each frame's time stamp is moved on its own (the jitter is per frame).

Angles: the parameters are (theta, phi) rad first (see parallax.PairResiduals); sigmas out are in deg.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from wiper_sim.geometry import axis_angle, make_pose

# Central-difference steps of the parameters: theta, phi (rad), plane offset (mm), latency (units of 10 ms).
JACOBIAN_STEPS = (1e-3, 1e-3, 0.05, 0.05)


@dataclass(frozen=True)
class CalibrationReport:
    """The stated accuracy of the cell's calibration (1-sigma per axis unless said), as its reports give it, and
    the camera's nominal rolling-shutter readout. All 0: an exactly calibrated, global-shutter cell."""

    hand_eye_translation_mm: float = 0.0  # hand-eye calibration, translation, per axis
    hand_eye_rotation_deg: float = 0.0  # hand-eye calibration, rotation, per axis
    focal_pct: float = 0.0  # intrinsic calibration: focal length (one scale for fx and fy)
    principal_point_px: float = 0.0  # intrinsic calibration: principal point, per axis, full-resolution px
    arm_accuracy_mm: float = 0.0  # the arm's absolute accuracy at the workspace, translation, per axis
    arm_accuracy_deg: float = 0.0  # the arm's absolute accuracy, rotation, per axis
    timestamp_jitter_ms: float = 0.0  # full width of the webcam's per-frame time-stamp error (uniform)
    rolling_shutter_ms: float = 0.0  # nominal readout time of the sensor (data sheet); 0: global shutter
    rolling_shutter_error_pct: float = 0.0  # 1-sigma of that readout time

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0.0):
                raise ValueError(f"CalibrationReport.{f.name} = {value!r}: allowed: a finite number >= 0")

    @property
    def exact(self) -> bool:
        """Nothing to propagate: every stated error 0 (the readout's error 0 too)."""
        return all(getattr(self, f.name) == 0.0 for f in dataclasses.fields(self)
                   if f.name != "rolling_shutter_ms")


@dataclass
class FitCovariance:
    """The fit's linearisation at its solution: per-pair Jacobians (n_p, n_free) and weighted residuals, the
    information matrix A (n_free, n_free) and the clustered statistical covariance (parameters' units)."""

    x: np.ndarray
    jacobians: list
    weights: list
    residuals: list
    information: np.ndarray
    covariance: np.ndarray


def _weights(r: np.ndarray, scale: float) -> np.ndarray:
    """The soft-L1 loss's IRLS weights at residuals r (scale f): 1 / sqrt(1 + (r/f)^2)."""
    return 1.0 / np.sqrt(1.0 + (r / scale) ** 2)


def fit_covariance(residuals, x: np.ndarray, loss_scale: float, n_blocks: int = 8) -> FitCovariance:
    """The clustered sandwich covariance of the fit at `x` (see the module docstring). `residuals`: a
    parallax.PairResiduals (clusters: frame pairs) or an endpoints.EndpointResiduals (clusters: frames)."""
    x = np.asarray(x, float)
    base = residuals.pair_residuals(x)
    steps = getattr(residuals, "jacobian_steps", JACOBIAN_STEPS)
    columns = []
    for m in range(len(x)):
        step = np.zeros_like(x)
        step[m] = steps[min(m, len(steps) - 1)]
        plus, minus = residuals.pair_residuals(x + step), residuals.pair_residuals(x - step)
        columns.append([(a - b) / (2.0 * step[m]) for a, b in zip(plus, minus)])
    jacobians = [np.column_stack([col[p] for col in columns]) for p in range(len(base))]
    weights = [_weights(r, loss_scale) for r in base]
    information = sum(j.T @ (w[:, None] * j) for j, w in zip(jacobians, weights))
    scores = [j.T @ (w * r) for j, w, r in zip(jacobians, weights, base)]
    # Neighbouring clusters share slow errors (the mist drying, a segmentation edge's drift, a pose error that
    # varies smoothly along the arc): sum the scores over blocks of consecutive clusters before squaring.
    blocks = np.array_split(np.arange(len(scores)), min(n_blocks, len(scores)))
    block_scores = [sum(scores[k] for k in block) for block in blocks if len(block)]
    meat = sum(np.outer(s, s) for s in block_scores)
    n_blocks_used, n_free = len(block_scores), len(x)
    try:
        inverse = np.linalg.inv(information)
        cov = inverse @ meat @ inverse * (n_blocks_used / max(n_blocks_used - 1, 1))
    except np.linalg.LinAlgError:
        cov = np.full((n_free, n_free), np.inf)
    return FitCovariance(x, jacobians, weights, base, information, cov)


def _shift_of(fit: FitCovariance, moved: list, pairs=None) -> np.ndarray:
    """-A^-1 sum_p J_p^T W_p (r'_p - r_p) over `pairs` (indices; None: all), `moved` the r'_p in that order."""
    index = range(len(fit.residuals)) if pairs is None else pairs
    g = sum(fit.jacobians[p].T @ (fit.weights[p] * (r - fit.residuals[p])) for p, r in zip(index, moved))
    return -np.linalg.solve(fit.information, g)


def _rigid(rotation_vector_rad=(0.0, 0.0, 0.0), translation_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    rv = np.asarray(rotation_vector_rad, float)
    angle = float(np.linalg.norm(rv))
    return make_pose(axis_angle(rv, angle) if angle > 0.0 else np.eye(3), np.asarray(translation_m, float))


def calibration_budget(residuals, fit: FitCovariance, report: CalibrationReport,
                       pivot_world_m: np.ndarray) -> dict[str, np.ndarray]:
    """For each source of `report`, the covariance (n_free, n_free) its stated 1-sigma adds to the fit's
    parameters, to first order. `pivot_world_m`: the point the arm's rotation error turns about (the middle of the
    trial's workspace: the stage's origin). Sources stated as 0 are left out."""
    x, out = fit.x, {}

    def add(name: str, shifts: list[np.ndarray]) -> None:
        if shifts:
            out[name] = out.get(name, 0.0) + sum(np.outer(d, d) for d in shifts)

    def moved(**changes) -> np.ndarray:
        return _shift_of(fit, residuals.with_changes(**changes).pair_residuals(x))

    axes = np.eye(3)
    if report.hand_eye_translation_mm > 0.0:
        s = report.hand_eye_translation_mm / 1000.0
        add("hand_eye", [moved(pose_map=lambda p, e=_rigid(translation_m=s * a): p @ e) for a in axes])
    if report.hand_eye_rotation_deg > 0.0:
        s = np.deg2rad(report.hand_eye_rotation_deg)
        add("hand_eye", [moved(pose_map=lambda p, e=_rigid(s * a): p @ e) for a in axes])
    if report.arm_accuracy_mm > 0.0:
        s = report.arm_accuracy_mm / 1000.0
        add("arm", [moved(pose_map=lambda p, e=_rigid(translation_m=s * a): e @ p) for a in axes])
    if report.arm_accuracy_deg > 0.0:
        s, c = np.deg2rad(report.arm_accuracy_deg), np.asarray(pivot_world_m, float)
        about = [make_pose(None, c) @ _rigid(s * a) @ make_pose(None, -c) for a in axes]
        add("arm", [moved(pose_map=lambda p, e=e: e @ p) for e in about])
    k = residuals.intrinsics
    if report.focal_pct > 0.0:
        f = 1.0 + report.focal_pct / 100.0
        add("intrinsics", [moved(intrinsics=dataclasses.replace(k, fx=k.fx * f, fy=k.fy * f))])
    if report.principal_point_px > 0.0:
        s = report.principal_point_px
        add("intrinsics", [moved(intrinsics=dataclasses.replace(k, cx=k.cx + s)),
                           moved(intrinsics=dataclasses.replace(k, cy=k.cy + s))])
    if report.rolling_shutter_ms > 0.0 and report.rolling_shutter_error_pct > 0.0:
        readout_s = residuals.readout_s * (1.0 + report.rolling_shutter_error_pct / 100.0)
        add("rolling_shutter", [moved(readout_s=readout_s)])
    if report.timestamp_jitter_ms > 0.0 and residuals.track is not None:
        sigma_s = report.timestamp_jitter_ms / 1000.0 / np.sqrt(12.0)  # a uniform's 1-sigma
        shifts = []
        for frame in residuals.frames:
            pairs = residuals.pairs_with_frame(frame)
            shifted = residuals.with_changes(time_offsets_s={frame: sigma_s})
            shifts.append(_shift_of(fit, shifted.pair_residuals(x, pairs), pairs))
        add("timestamp_jitter", shifts)
    return out


def normal_sigma_deg(cov: np.ndarray, phi_rad: float) -> tuple[float, float, float]:
    """(1-sigma of theta, of phi, of the normal's direction) in deg from a parameter covariance."""
    sd = np.rad2deg(np.sqrt(np.clip(np.diag(cov)[:2], 0.0, None)))
    return float(sd[0]), float(sd[1]), float(np.hypot(sd[0] * np.cos(phi_rad), sd[1]))
