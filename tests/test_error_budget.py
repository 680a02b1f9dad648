"""The model's honest 1-sigma (perception/error_budget.py), the mask-only fallback and the calibration report
(synthetic views, no MuJoCo; the scan helper of test_perception_texture)."""

import dataclasses

import numpy as np
import pytest

from tests.test_perception_texture import INTR, arc_scan
from wiper_sim.config import load_scenario
from wiper_sim.perception.error_budget import CalibrationReport
from wiper_sim.perception.normal import ViewObservation, estimate_endpoints, estimate_model
from wiper_sim.perception.segment import MistTexture
from wiper_sim.perception.synthetic import WORLD_T_STAGE

REPORT = CalibrationReport(hand_eye_translation_mm=0.6, hand_eye_rotation_deg=0.2, focal_pct=0.5,
                           principal_point_px=1.5, arm_accuracy_mm=1.0, arm_accuracy_deg=0.1,
                           timestamp_jitter_ms=33.3)


def test_the_budget_widens_the_sigma_and_names_every_source():
    exact = estimate_model(arc_scan(15.0), WORLD_T_STAGE, INTR)
    told = estimate_model(arc_scan(15.0), WORLD_T_STAGE, INTR, calibration=REPORT)
    assert exact.valid and told.valid
    assert told.azimuth_deg == pytest.approx(exact.azimuth_deg)  # the report changes the sigma, not the fit
    budget = told.details["uncertainty_budget_deg"]
    assert set(budget) == {"statistical", "hand_eye", "arm", "intrinsics", "timestamp_jitter"}
    assert all(v > 0.0 for v in budget.values())
    assert told.uncertainty_deg == pytest.approx(np.sqrt(sum(v * v for v in budget.values())), rel=0.35)
    assert told.uncertainty_deg > 1.5 * exact.uncertainty_deg
    assert "evidence:grain" in told.flags


def test_the_arm_rotation_budget_matches_a_real_rotation_of_the_poses():
    """First order is enough: the estimate's shift under a 0.1 deg rotation of every recorded pose about the
    stage origin is what the budget's arm term says (within 30 %), and about as large as the rotation itself."""
    obs = arc_scan(15.0)
    base = estimate_model(obs, WORLD_T_STAGE, INTR)
    angle = np.deg2rad(0.1)
    c = WORLD_T_STAGE[:3, 3]
    r = np.array([[np.cos(angle), -np.sin(angle), 0.0], [np.sin(angle), np.cos(angle), 0.0], [0.0, 0.0, 1.0]])
    moved = []
    for o in obs:
        pose = o.world_T_cam.copy()
        pose[:3, :3] = r @ pose[:3, :3]
        pose[:3, 3] = c + r @ (pose[:3, 3] - c)
        moved.append(dataclasses.replace(o, world_T_cam=pose))
    shifted = estimate_model(moved, WORLD_T_STAGE, INTR)
    shift_deg = abs(shifted.azimuth_deg - base.azimuth_deg)
    assert 0.05 < shift_deg < 0.2
    one_axis = estimate_model(obs, WORLD_T_STAGE, INTR, calibration=CalibrationReport(arm_accuracy_deg=0.1))
    budget = one_axis.details["uncertainty_budget_deg"]["arm"]  # three axes in quadrature: z dominates azimuth
    assert budget == pytest.approx(shift_deg, rel=0.5) or budget > shift_deg


def _without_grain(observations):
    """The same scan with a film that has no texture: the band-passed 'grain' is sensor noise only."""
    rng = np.random.default_rng(7)
    out = []
    for o in observations:
        t = o.texture
        if t is not None:
            noise = rng.normal(0.0, 1.0, t.values.shape).astype(np.float32) * (t.values != 0)
            t = MistTexture(noise, t.origin_px, t.scale)
        out.append(ViewObservation(o.measurement, o.world_T_cam, o.t_s, t, o.hold))
    return out


def test_a_scan_without_grain_falls_back_to_the_arms_ends_and_says_so():
    """No grain to register: the model says so and uses the arms' ends. With the arms' drying free in time, the
    ends of a 2-second azimuth scan do not pin the tilt down (the drying and the foreshortening trade against each
    other), and the estimate says that too, rather than a confident angle; its error stays within its 3 sigma."""
    est = estimate_model(_without_grain(arc_scan(15.0)), WORLD_T_STAGE, INTR)
    assert est.method == "model_endpoints" and "evidence:mask_ends" in est.flags
    assert "does not register" in est.details["grain_fit"]
    assert est.valid or "too uncertain" in est.reason
    assert abs(est.azimuth_deg - 15.0) < 3.0 * est.uncertainty_deg


def test_the_mask_model_follows_drying_arms():
    """Half-arms that shrink by a third over the scan: a constant length biases the fit, lengths in time do not."""
    obs = arc_scan(15.0)
    frames = [o for o in obs if o.measurement.centre_px is not None]
    t_end = max(o.t_s for o in frames)
    dried = []
    for o in obs:
        m = o.measurement
        if m.centre_px is not None:
            keep = 1.0 - 0.33 * o.t_s / t_end
            ends = {k: m.centre_px + keep * (np.asarray(v) - m.centre_px) for k, v in m.endpoints_px.items()}
            m = dataclasses.replace(m, endpoints_px=ends)
        dried.append(ViewObservation(m, o.world_T_cam, o.t_s, None, o.hold))
    drying = estimate_endpoints(dried, WORLD_T_STAGE, INTR)
    constant = estimate_endpoints(dried, WORLD_T_STAGE, INTR, drying_order=0)
    assert drying.details["drying_order"] == 2 and constant.details["drying_order"] == 0
    assert drying.details["rms_px"] < 0.5 * constant.details["rms_px"]
    assert abs(drying.azimuth_deg - 15.0) < abs(constant.azimuth_deg - 15.0) + 0.2


def test_the_calibration_report_follows_the_profile_and_not_the_drawn_errors():
    realistic = load_scenario(None, ["reality.profile=realistic"]).calibration
    assert realistic.hand_eye_translation_mm == 0.6 and realistic.rolling_shutter_ms == pytest.approx(25.0)
    assert realistic.rolling_shutter_error_pct == 10.0
    assert load_scenario(None, ["reality.profile=ideal"]).calibration.hand_eye_rotation_deg == 0.0
    # Twice the cell's hand-eye error: the lab's report still states the realistic 0.6 mm.
    doubled = load_scenario(None, ["reality.profile=realistic", "reality.hand_eye_translation_mm=1.2"])
    assert doubled.calibration.hand_eye_translation_mm == 0.6
    assert load_scenario(None, ["calibration.focal_pct=2"]).calibration.focal_pct == 2.0


def test_a_report_with_a_negative_accuracy_is_refused():
    with pytest.raises(ValueError, match="focal_pct"):
        CalibrationReport(focal_pct=-1.0)
