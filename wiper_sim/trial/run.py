"""One trial end to end — approach, spray, scan, estimate, align, wipe, score — and its result record.

`run_on_devices(devices, scenario, world_T_stage, truth)` is the procedure over any devices (the twin, the
physical cell, a recorded log; app/ wires each); `truth` is the twin's ground truth (robot.devices.Truth) or None,
and it flows only into scoring (and into the experimental condition `wipe.normal_error_deg`, which turns the
true normal by a set error as the paper did).

Where the wall time goes (`record["phase_wall_s"]`, PHASES): approach, reference_scan, spray and scan are timed
between the boundaries of `phase_sim_s` (the frames of a scan are rendered, with their true masks, inside it);
estimate is the perception of the scan's frames and both estimators; wipe runs from the wiping's first look
(`wipe: look`) through its strokes and retracts; score is the final look (the last `wipe: look`), the true α and
the building of this record against the truth (mist F-scores, normal errors, force statistics). They add up to
`wall_time_s` but for the scan's planning and the record's first lines. `render_ms_per_frame` and
`capture_ms_per_frame` are the medians of what the trial's frames carry in `meta` (`render_ms`, `capture_ms`:
the twin's camera sets them; a hardware camera does not: None).
"""

from __future__ import annotations

import math
import time
import traceback
from dataclasses import dataclass, field

import numpy as np

from wiper_sim.config import Scenario
from wiper_sim.geometry import angle_between_deg, axis_angle
from wiper_sim.perception.metrics import mask_scores
from wiper_sim.trial.active_vapor import ActiveVaporResult, TrialRefused, run_active_vapor
from wiper_sim.trial.force_calibration import refuse_blind_calibration
from wiper_sim.robot.devices import Devices, Truth

RESULT_KEYS = ("scenario", "seed", "status", "material", "background", "azimuth_true_deg", "elevation_true_deg",
               "azimuth_est_deg", "elevation_est_deg", "normal_error_deg", "mist_fscore", "alpha_pct",
               "alpha_true_pct", "force_in_band_frac", "force_max_n", "sim_time_s", "wall_time_s")
# The phases of `record["phase_wall_s"]`, in the order a trial runs them (reference_scan only with
# scan.reference = "scan"; a trial that stops early has only the phases it reached).
PHASES = ("approach", "reference_scan", "spray", "scan", "estimate", "wipe", "score")


@dataclass
class TrialOutcome:
    """The result record (JSON-ready) and the live objects behind it, for pictures and videos."""

    record: dict
    world_T_stage: np.ndarray | None = None
    vapor: ActiveVaporResult | None = None
    wiping: object | None = None
    extras: dict = field(default_factory=dict)


def _deg(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(np.rad2deg(x))


def turned_normal(normal: np.ndarray, error_deg: float, rng: np.random.Generator) -> np.ndarray:
    """`normal` turned by exactly `error_deg` about a random axis perpendicular to it."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(normal[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    angle = rng.uniform(0.0, 2.0 * np.pi)
    axis = np.cos(angle) * u + np.sin(angle) * v
    return axis_angle(axis, np.deg2rad(error_deg)) @ normal


def _mist_scores(vapor: ActiveVaporResult, truth) -> dict:
    if truth is None:
        return {}
    scores = [mask_scores(a.mask, truth.mist_mask(a.frame)) for a in vapor.analyses if
              truth.mist_mask(a.frame) is not None and truth.mist_mask(a.frame).any()]
    if not scores:
        return {"mist_fscore": None, "mist_iou": None, "frame_fscores": [], "frame_ious": []}
    return {"mist_fscore": float(np.mean([s.fscore for s in scores])),
            "mist_iou": float(np.mean([s.iou for s in scores])),
            "frame_fscores": [round(s.fscore, 4) for s in scores],
            "frame_ious": [round(s.iou, 4) for s in scores]}


def _estimate_record(vapor: ActiveVaporResult) -> dict:
    out = {}
    for name, est in (("paper", vapor.estimate_paper), ("model", vapor.estimate_model)):
        out[name] = {"valid": bool(est.valid), "reason": est.reason, "azimuth_deg": _deg(est.azimuth_rad),
                     "elevation_deg": _deg(est.elevation_rad), "uncertainty_deg": est.uncertainty_deg
                     if est.uncertainty_deg is None or math.isfinite(est.uncertainty_deg) else None,
                     "n_valid_frames": int(est.n_valid_frames), "flags": list(est.flags)}
    return out


@dataclass(frozen=True)
class WipeNormal:
    """The normal a trial wipes along (stage frame, toward the robot) and where it came from.

    `choice` is one of WIPE_NORMAL_CHOICES (the record's `wipe_normal_choice`, what code decides on); `source` is
    the sentence the record's `wipe_normal_source` carries for people."""

    normal_stage: np.ndarray
    choice: str
    source: str

    def __post_init__(self) -> None:
        if self.choice not in WIPE_NORMAL_CHOICES:
            raise ValueError(f"WipeNormal.choice = {self.choice!r}: one of {', '.join(WIPE_NORMAL_CHOICES)}")

    @property
    def felt_for_first(self) -> bool:
        """A normal the model did not give (the paper's estimate: ~15 deg off on the twin) is touched for first
        where `wipe.probe_unsure_estimate` is on."""
        return self.choice == "paper"


# model: valid; model_beyond_claim: its fit, failing only its stated 1-sigma; paper: the paper's method's;
# turned_truth: wipe.normal_error_deg's true normal turned by a set angle (the twin's robustness studies)
WIPE_NORMAL_CHOICES = ("model", "model_beyond_claim", "paper", "turned_truth")


def _wipe_normal(vapor: ActiveVaporResult, max_uncertainty_deg: float) -> WipeNormal:
    """The normal to wipe along, and where it came from: the model's estimate when valid; else the model's fit when
    only its stated 1-sigma failed the estimator's bound and stays within `max_uncertainty_deg` (its angle is still
    the best answer the scan gives: on the realistic cell those fits are 1-5 deg off, the paper's method ~15 deg);
    else the paper's estimate when valid; else the trial is refused."""
    model, paper = vapor.estimate_model, vapor.estimate_paper
    if model.valid:
        return WipeNormal(model.normal, "model", "estimate (model)")
    if model.rejection == "uncertain" and model.uncertainty_deg <= max_uncertainty_deg:
        return WipeNormal(model.normal, "model_beyond_claim",
                          f"estimate (model beyond its claim: {model.uncertainty_deg:.1f} deg 1-sigma "
                          f"<= wipe.max_estimate_uncertainty_deg {max_uncertainty_deg:g})")
    if paper.valid:
        return WipeNormal(paper.normal, "paper", f"estimate (paper; model: {model.reason})")
    raise TrialRefused(f"no valid normal estimate to wipe along: {model.reason}; {paper.reason}")


def _scan_frames_record(vapor: ActiveVaporResult, world_T_stage: np.ndarray) -> dict:
    """Per-frame viewpoint and arm lengths, as lists (for plots of L against the viewpoint)."""
    from wiper_sim.perception.normal import viewpoint_angles

    out = {"viewpoint_azimuth_deg": [], "viewpoint_elevation_deg": [], "L_h_px": [], "L_v_px": [], "valid": []}
    for a in vapor.analyses:
        az, el = viewpoint_angles(a.frame.world_T_cam, world_T_stage)
        m = a.measurement
        out["viewpoint_azimuth_deg"].append(round(float(np.rad2deg(az)), 3))
        out["viewpoint_elevation_deg"].append(round(float(np.rad2deg(el)), 3))
        out["L_h_px"].append(None if not math.isfinite(m.L_h_px) else round(float(m.L_h_px), 2))
        out["L_v_px"].append(None if not math.isfinite(m.L_v_px) else round(float(m.L_v_px), 2))
        out["valid"].append(bool(m.valid))
    return out


def _force_trace_record(wiping, rate_hz: float = 20.0) -> dict | None:
    """The estimated and true F_n of the wiping phase, downsampled to `rate_hz`."""
    trace = getattr(wiping, "trace", None)
    if trace is None or not trace.t_s:
        return None
    t = np.asarray(trace.t_s, dtype=float)
    keep = np.unique(np.searchsorted(t, np.arange(t[0], t[-1] + 1e-9, 1.0 / rate_hz)).clip(0, len(t) - 1))
    return {"t_s": [round(float(x), 3) for x in t[keep]],
            "fn_n": [round(float(trace.fn_est_n[i]), 3) for i in keep],
            "fn_true_n": [round(float(trace.fn_true_n[i]), 3) for i in keep]}


def _reality_record(truth) -> dict | None:
    """The errors the twin's reality profile drew (truth, copied into the record after the trial; nothing in the
    trial reads them), None without truth or where the truth does not know them."""
    method = None if truth is None else getattr(truth, "reality", None)
    return None if method is None else method()


def _trial_frames(outcome: TrialOutcome) -> list:
    """Every frame the trial took and kept: the start-pose reference, the dry scan's, the scan's, the looks."""
    frames = []
    if outcome.vapor is not None:
        frames += [outcome.vapor.reference, *outcome.vapor.references, *(a.frame for a in outcome.vapor.analyses)]
    if outcome.wiping is not None:
        w = outcome.wiping
        frames += [look.frame for look in (w.initial, *w.looks, w.final) if look is not None]
    seen, out = set(), []
    for f in frames:
        if id(f) not in seen:
            seen.add(id(f))
            out.append(f)
    return out


def _camera_timings(outcome: TrialOutcome) -> dict:
    """Median wall ms per frame of the camera's render and of its whole capture, from the frames' `meta`."""
    out = {}
    frames = _trial_frames(outcome)
    for key, name in (("render_ms", "render_ms_per_frame"), ("capture_ms", "capture_ms_per_frame")):
        values = [float(v) for v in ((f.meta or {}).get(key) for f in frames)
                  if isinstance(v, (int, float)) and math.isfinite(v)]
        out[name] = float(np.median(values)) if values else None
        if key == "render_ms":
            out["render_frames"] = len(values)
    return out


def run_on_devices(devices: Devices, scenario: Scenario, world_T_stage: np.ndarray,
                   truth: Truth | None = None, on_vapor=None) -> TrialOutcome:
    """The trial on `devices`. `on_vapor(result)`, when given, is called with the ActiveVaporResult as soon as the
    normal is estimated, before the wiping (a video writes the scan's frames with their analysis then)."""
    from wiper_sim.trial.wiping import run_wiping

    wall0 = time.perf_counter()
    sim0 = devices.clock.now()
    record: dict = {"scenario": scenario.name, "seed": scenario.seed, "status": "ok",
                    "material": scenario.plate.material, "background": scenario.background}
    if truth is not None:
        az_true, el_true = truth.angles_deg()
        record.update(azimuth_true_deg=az_true, elevation_true_deg=el_true)
    outcome = TrialOutcome(record, world_T_stage=world_T_stage)
    phase_wall: dict[str, float] = {}
    try:
        refuse_blind_calibration(devices.arm, scenario)  # what the wiping phase would refuse, before anything moves
        vapor = run_active_vapor(devices, scenario, world_T_stage)
        outcome.vapor = vapor
        phase_wall.update(vapor.wall_s)
        if on_vapor is not None:
            on_vapor(vapor)
        score_w = time.perf_counter()
        estimate = vapor.estimate_model if vapor.estimate_model.valid else vapor.estimate_paper
        record["estimator"] = "model" if vapor.estimate_model.valid else "paper"
        record["estimates"] = _estimate_record(vapor)
        record["azimuth_est_deg"] = _deg(estimate.azimuth_rad) if estimate.valid else None
        record["elevation_est_deg"] = _deg(estimate.elevation_rad) if estimate.valid else None
        record["perception_ms_per_frame"] = float(np.median([a.perception_ms for a in vapor.analyses])) \
            if vapor.analyses else None
        record["n_frames"] = len(vapor.analyses)
        record["n_valid_frames"] = int(sum(a.measurement.valid for a in vapor.analyses))
        record["phase_sim_s"] = dict(vapor.timings_s)
        record["scan_frames"] = _scan_frames_record(vapor, world_T_stage)
        record.update(_mist_scores(vapor, truth))
        if truth is not None:
            true_normal = truth.normal_stage()
            for name in ("paper", "model"):
                est = getattr(vapor, f"estimate_{name}")
                record["estimates"][name]["normal_error_deg"] = angle_between_deg(est.normal, true_normal) \
                    if est.valid else None
            record["normal_error_deg"] = angle_between_deg(estimate.normal, true_normal) if estimate.valid else None
        phase_wall["score"] = time.perf_counter() - score_w

        if scenario.wipe.normal_error_deg is not None:
            if truth is None:
                raise TrialRefused("wipe.normal_error_deg needs the true normal, which only the twin knows")
            chosen = WipeNormal(turned_normal(truth.normal_stage(), scenario.wipe.normal_error_deg,
                                              np.random.default_rng(scenario.seed + 7919)), "turned_truth",
                                f"true normal turned by {scenario.wipe.normal_error_deg} deg")
        else:
            chosen = _wipe_normal(vapor, scenario.wipe.max_estimate_uncertainty_deg)
        record["wipe_normal_choice"], record["wipe_normal_source"] = chosen.choice, chosen.source
        if truth is not None:
            record["wipe_normal_error_deg"] = angle_between_deg(chosen.normal_stage, truth.normal_stage())
        probe = scenario.wipe.probe_unsure_estimate and chosen.felt_for_first
        wiping = run_wiping(devices, scenario, world_T_stage, chosen.normal_stage, truth, probe_plane=probe)
        outcome.wiping = wiping
        score_w = time.perf_counter()
        record.update(wiping.record())
        record["force_trace"] = _force_trace_record(wiping)
        phase_wall["wipe"] = wiping.wall_s["wipe"]
        phase_wall["score"] += wiping.wall_s["score"] + time.perf_counter() - score_w
    except TrialRefused as exc:
        record["status"] = f"refused: {exc}"
    except Exception as exc:  # a trial that breaks is recorded, never lost; the sweep goes on
        record["status"] = f"error: {type(exc).__name__}: {exc}"
        record["traceback"] = traceback.format_exc(limit=8)
    drawn = _reality_record(truth)
    if drawn is not None:
        record["reality"] = drawn
    record["sim_time_s"] = devices.clock.now() - sim0
    record["wall_time_s"] = time.perf_counter() - wall0
    record["phase_wall_s"] = {k: round(phase_wall[k], 4) for k in PHASES if k in phase_wall} or None
    record.update(_camera_timings(outcome))
    for key in RESULT_KEYS:
        record.setdefault(key, None)
    return outcome
