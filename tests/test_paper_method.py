"""The paper's estimator as the paper describes it, on synthetic projections of a sprayed cross.

A cross of 2l = 50 mm (arms 15 mm wide) is sprayed along the stage's -x onto a plate of azimuth theta and viewed by
a pinhole camera (1280x720) orbiting the cross centre at r = 100 mm over a +-25 deg arc. Each view's mask is the
projected cross drawn with cv2.fillPoly (its two arm rectangles, which a pinhole maps to quadrilaterals), so the
full measurement path runs: mask -> `measure_cross` (L_h in px: where the arm's major axis leaves the contour) ->
`estimate_paper`. The image length of the arm, f * 2a cos(a) r / (r^2 - a^2 sin^2(a)) for a half-arm a seen at
a = psi - theta off its normal, peaks at psi = theta for any a < r / sqrt(2), so the argmax of L in px gives theta.
"""

import cv2
import numpy as np
import pytest

from wiper_sim.geometry import CameraIntrinsics, invert, look_at_rotation, make_pose, normal_from_angles
from wiper_sim.perception.cross import CrossMeasurement, measure_cross
from wiper_sim.perception.normal import ViewObservation, estimate_paper, viewpoint_angles

# The stage as in docs/CONTRACTS.md: stage x = world -x (the initial plate normal, toward the robot), z up.
WORLD_T_STAGE = make_pose(np.column_stack([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]), (0.75, 0.0, 0.55))
INTR = CameraIntrinsics.from_fovy(1280, 720, 43.3)
TWO_L_MM, WIDTH_MM, R_M = 50.0, 15.0, 0.100
STEP = 5.0
ARC = np.arange(-25.0, 25.0 + 1e-9, STEP)  # viewpoints psi (deg)
SHIFT = 4  # fillPoly fractional bits: the polygon is drawn at 1/16 px


def _on_plate(theta_deg: float, y_mm: float, z_mm: float) -> np.ndarray:
    """The point (stage frame, m) where the spray ray through spray-frame (y, z) meets the plate."""
    n = normal_from_angles(np.deg2rad(theta_deg), 0.0)
    y, z = y_mm / 1000.0, z_mm / 1000.0
    return np.array([-(n[1] * y + n[2] * z) / n[0], y, z])


def _project(points_stage, world_T_cam, intr=INTR) -> np.ndarray:
    cam_T_stage = invert(world_T_cam) @ WORLD_T_STAGE
    p = np.atleast_2d(points_stage) @ cam_T_stage[:3, :3].T + cam_T_stage[:3, 3]
    return intr.project(p)


def _arm_rects(theta_deg: float, half_mm: float, width_mm: float):
    """The corners (stage, m) of the horizontal and the vertical arm's rectangle on the plate."""
    w = width_mm / 2.0
    h = [_on_plate(theta_deg, y, z) for y, z in ((-half_mm, -w), (half_mm, -w), (half_mm, w), (-half_mm, w))]
    v = [_on_plate(theta_deg, y, z) for y, z in ((-w, -half_mm), (w, -half_mm), (w, half_mm), (-w, half_mm))]
    return np.array(h), np.array(v)


def cross_mask(theta_deg: float, world_T_cam, half_mm: float = TWO_L_MM / 2.0, width_mm: float = WIDTH_MM,
               intr=INTR):
    """The projected cross as a bool mask (both arm rectangles filled at sub-pixel precision)."""
    mask = np.zeros((intr.height, intr.width), np.uint8)
    polys = [np.round(_project(r, world_T_cam, intr) * (1 << SHIFT)).astype(np.int32) for r in _arm_rects(
        theta_deg, half_mm, width_mm)]
    for poly in polys:  # one call each: fillPoly of several polygons fills their overlap even-odd (a hole)
        cv2.fillPoly(mask, [poly], 1, lineType=cv2.LINE_8, shift=SHIFT)
    return mask.astype(bool)


def projected_L_h_px(theta_deg: float, world_T_cam, half_mm: float = TWO_L_MM / 2.0) -> float:
    """The horizontal arm's image length: its two ends (the rectangle's end edges' midpoints) projected."""
    uv = _project(np.array([_on_plate(theta_deg, -half_mm, 0.0), _on_plate(theta_deg, half_mm, 0.0)]), world_T_cam)
    return float(np.linalg.norm(uv[1] - uv[0]))


def pose(psi_deg: float) -> np.ndarray:
    """world_T_cam (CV camera) on the arc of radius r about the cross centre at azimuth psi, looking at the
    centre, image up = stage z."""
    direction = normal_from_angles(np.deg2rad(psi_deg), 0.0)
    return WORLD_T_STAGE @ make_pose(look_at_rotation(-direction, (0.0, 0.0, 1.0)), R_M * direction)


_cache = {}


def scan(theta_deg: float, arc=ARC):
    """Observations of one scan (one per viewpoint, in scan order), measured from the fillPoly masks."""
    key = (theta_deg, tuple(arc))
    if key not in _cache:
        _cache[key] = [ViewObservation(measure_cross(cross_mask(theta_deg, pose(p))), pose(p), float(k) / 30.0)
                       for k, p in enumerate(arc)]
    return _cache[key]


def hold_frames(theta_deg: float, psi_deg: float, n: int, t0_s: float, half_mm: float = TWO_L_MM / 2.0):
    """`n` frames of the camera holding the pose at `psi_deg` (marked hold)."""
    m = measure_cross(cross_mask(theta_deg, pose(psi_deg), half_mm))
    return [ViewObservation(m, pose(psi_deg), t0_s + k / 30.0, hold=True) for k in range(n)]


# ------------------------------------------------------------------------------------------------ the geometry


@pytest.mark.parametrize("theta", [-20.0, 0.0, 20.0])
def test_projected_arm_length_peaks_at_the_plate_normal(theta):
    fine = np.arange(-25.0, 25.0 + 1e-9, 0.25)
    lengths = np.array([projected_L_h_px(theta, pose(p)) for p in fine])
    assert fine[int(np.argmax(lengths))] == pytest.approx(theta)
    # The viewpoint effect is small: 1 - cos(5 deg) ~ 0.4 % of L one step away from the peak.
    k = int(np.argmax(lengths))
    assert 0.002 < 1.0 - lengths[k + 20] / lengths[k] < 0.006


@pytest.mark.parametrize("theta,psi", [(-20.0, -25.0), (-20.0, 0.0), (0.0, 0.0), (20.0, 15.0), (20.0, -25.0)])
def test_measured_L_px_is_the_projected_arm(theta, psi):
    """measure_cross's L_h_px on the drawn mask is the distance between the arm's projected ends, to 2 px (fillPoly
    sets the pixels on both ends of a span, so a drawn mask is about 1 px longer than its polygon)."""
    m = measure_cross(cross_mask(theta, pose(psi)))
    assert m.valid, m.reason
    assert m.L_h_px == pytest.approx(projected_L_h_px(theta, pose(psi)), abs=2.0)


@pytest.mark.parametrize("theta", [-20.0, 0.0, 20.0])
def test_measured_L_px_peaks_at_theta(theta):
    obs = scan(theta)
    lengths = [o.measurement.L_h_px for o in obs]
    assert all(o.measurement.h_valid for o in obs)
    assert ARC[int(np.argmax(lengths))] == pytest.approx(theta)


# ------------------------------------------------------------------------------------------------ the estimator


@pytest.mark.parametrize("theta", [-20.0, 0.0, 20.0])
def test_estimate_paper_returns_theta(theta):
    est = estimate_paper(scan(theta), WORLD_T_STAGE)
    assert est.valid, est.reason
    assert abs(est.azimuth_deg - theta) < STEP / 2.0  # the viewpoint at theta itself, within the sampling step
    assert est.elevation_deg == 0.0 and "elevation_not_scanned" in est.flags
    assert est.uncertainty_deg == pytest.approx(STEP / 2.0)
    assert est.details["length_unit"] == "px" and est.details["frames_hold"] == 0


def test_uses_pixels_not_millimetres():
    """Only L in px decides: an L_h_mm that peaks elsewhere (as the nominal-plate back-projection did) is ignored."""
    obs = []
    for k, psi in enumerate(ARC):
        m = CrossMeasurement(valid=True, centre_px=np.array([640.0, 360.0]), h_valid=True, v_valid=True,
                             L_h_px=400.0 * np.cos(np.deg2rad(psi - 10.0)), L_v_px=300.0,
                             L_h_mm=60.0 + psi)  # monotone in psi: its maximum would be the scan's edge
        obs.append(ViewObservation(m, pose(psi), k / 30.0))
    est = estimate_paper(obs, WORLD_T_STAGE)
    assert est.valid, est.reason
    assert est.azimuth_deg == pytest.approx(10.0, abs=1e-6)


def test_relative_to_the_initial_viewing_direction():
    est = estimate_paper(scan(0.0), WORLD_T_STAGE, world_T_cam_initial=pose(-5.0))
    assert est.valid and est.azimuth_deg == pytest.approx(5.0, abs=1e-6)


# ------------------------------------------------------------------------------------------------ hold frames


def test_hold_frames_at_the_arc_end_change_nothing():
    obs = scan(20.0)
    held = obs + hold_frames(20.0, ARC[-1], 15, obs[-1].t_s + 1 / 30.0)
    a, b = estimate_paper(obs, WORLD_T_STAGE), estimate_paper(held, WORLD_T_STAGE)
    assert a.valid and b.valid
    assert b.azimuth_deg == a.azimuth_deg and b.uncertainty_deg == a.uncertainty_deg
    assert b.details["frames_hold"] == 15 and b.details["viewpoints"] == len(obs)


def test_hold_frames_do_not_move_the_argmax():
    """Hold frames with the largest L of all (a longer cross seen from the arc's end) are not viewpoints."""
    obs = scan(0.0)
    held = obs + hold_frames(0.0, ARC[-2], 10, obs[-1].t_s + 1 / 30.0, half_mm=35.0)
    assert max(o.measurement.L_h_px for o in held if o.hold) > max(o.measurement.L_h_px for o in obs)
    est = estimate_paper(held, WORLD_T_STAGE)
    assert est.valid, est.reason
    assert est.azimuth_deg == pytest.approx(0.0, abs=1e-6)
    assert not held[est.details["argmax_frame"]].hold


def test_hold_frames_do_not_defeat_the_edge_check():
    """A plate beyond the arc (theta = +30 deg, arc +-25): L grows to the arc's end, so the maximum is the last
    viewpoint and the estimate is invalid. Many end-pose frames not marked as hold tie with it and push it off the
    end of the sorted viewpoints (the failure on the twin); marked as hold they count for nothing."""
    obs = scan(30.0)
    held = obs + hold_frames(30.0, ARC[-1], 15, obs[-1].t_s + 1 / 30.0)
    est = estimate_paper(held, WORLD_T_STAGE)
    assert not est.valid and "edge" in est.reason and "psi_az = 25.0" in est.reason
    unmarked = [ViewObservation(o.measurement, o.world_T_cam, o.t_s) for o in held]
    assert estimate_paper(unmarked, WORLD_T_STAGE).valid  # what the hold flag prevents: 25 deg at the edge
    assert not estimate_paper(obs, WORLD_T_STAGE).valid


def test_edge_check_on_the_first_viewpoint():
    obs = scan(-20.0, np.arange(-15.0, 25.0 + 1e-9, STEP))  # theta beyond the arc's first end
    est = estimate_paper(obs, WORLD_T_STAGE)
    assert not est.valid and "edge" in est.reason and "psi_az = -15.0" in est.reason


def test_all_hold_or_too_few_viewpoints():
    held = hold_frames(0.0, 0.0, 20, 0.0)
    est = estimate_paper(held, WORLD_T_STAGE)
    assert not est.valid and "no viewpoints" in est.reason
    est = estimate_paper(scan(0.0)[:2] + held, WORLD_T_STAGE)
    assert not est.valid and "too few valid frames: 2" in est.reason


def test_viewpoint_angle_of_the_scan():
    for psi in (-25.0, 0.0, 20.0):
        assert np.rad2deg(viewpoint_angles(pose(psi), WORLD_T_STAGE)[0]) == pytest.approx(psi)


# ------------------------------------------------------------------------------------------------ in the trial


def _frames(theta_deg: float, arc, n_hold: int, intr):
    """Robot frames of a scan over `arc` then `n_hold` frames at its end pose (30 fps): a grey wall behind glass,
    the cross drawn as a grainy white mist at 60 % opacity; and the mist-free start-pose frame."""
    from wiper_sim.robot.interfaces import Frame

    rng = np.random.default_rng(0)
    grain = cv2.GaussianBlur(rng.standard_normal((intr.height, intr.width)).astype(np.float32), (0, 0), 1.5)
    wall = np.linspace(90.0, 140.0, intr.height, dtype=np.float32)[:, None, None] * np.ones((1, intr.width, 3))

    def image(t_cam, mist):
        img = wall.copy()
        if mist:
            a = cv2.GaussianBlur(cross_mask(theta_deg, t_cam, intr=intr).astype(np.float32), (0, 0), 1.0)
            a = np.clip(0.6 * a * (1.0 + 0.3 * grain), 0.0, 1.0)[..., None]
            img = (1.0 - a) * img + a * np.array([226.0, 229.0, 233.0])
        img = img + rng.normal(0.0, 2.0, img.shape)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    psis = list(arc) + [arc[-1]] * n_hold
    frames = [Frame(image(pose(p), True), 10.0 + k / 30.0, pose(p), intr) for k, p in enumerate(psis)]
    return frames, Frame(image(pose(0.0), False), 9.0, pose(0.0), intr)


def test_trial_marks_hold_frames_and_runs_the_paper_segmentation():
    """`estimate_scan` flags the frames from the commanded arcs' duration on as hold frames, measures the paper's
    L on `scan.paper_segmentation`'s masks (GrabCut seeded by the difference, by default) and the model's on
    `scan.segmentation`'s, so the model's estimate does not depend on the paper's segmentation."""
    from wiper_sim.config import load_scenario
    from wiper_sim.trial.active_vapor import estimate_scan

    intr = CameraIntrinsics.from_fovy(640, 360, 43.3)
    arc = np.arange(-25.0, 25.0 + 1e-9, 2.5)
    frames, reference = _frames(0.0, arc, 8, intr)
    motion_s = len(arc) / 30.0 - 0.5 / 30.0  # the commanded arcs end between the last arc frame and the first hold
    scenario = load_scenario(None, [])
    assert (scenario.scan.segmentation, scenario.scan.paper_segmentation) == ("diff", "diff_grabcut")
    analyses, paper, model = estimate_scan(frames, [], reference, scenario, WORLD_T_STAGE, hold_after_s=motion_s)
    assert [a.hold for a in analyses] == [False] * len(arc) + [True] * 8
    assert all(a.paper_measurement is not a.measurement for a in analyses)
    assert sum(a.paper_measurement.h_valid for a in analyses) == len(analyses)
    assert paper.details["frames_hold"] == 8 and paper.details["viewpoints"] == len(arc)
    assert paper.valid and abs(paper.azimuth_deg) <= 5.0, (paper.reason, paper.azimuth_deg)

    same = load_scenario(None, ["scan.paper_segmentation=diff"])
    analyses2, paper2, model2 = estimate_scan(frames, [], reference, same, WORLD_T_STAGE, hold_after_s=motion_s)
    assert all(a.paper_measurement is a.measurement for a in analyses2)
    assert (model2.valid, model2.azimuth_rad, model2.elevation_rad) == (model.valid, model.azimuth_rad,
                                                                         model.elevation_rad)
