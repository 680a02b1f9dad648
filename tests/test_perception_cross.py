"""Cross arm lengths from masks: against the projected truth, in mm, and the bad-mask cases."""

import cv2
import numpy as np
import pytest
from skimage import data as skdata

from wiper_sim.geometry import invert
from wiper_sim.perception.cross import measure_cross
from wiper_sim.perception.segment import SegmentContext, expected_cross_rect, segment
from wiper_sim.perception.synthetic import INTRINSICS, WORLD_T_STAGE, SyntheticScene, camera_pose


def _truth_lengths(scene, t_cam):
    tips = scene.tips_stage()
    uv, p_cam = scene.project_stage(np.array([tips[k] for k in ("left", "right", "up", "down")]), t_cam)
    return np.linalg.norm(uv[1] - uv[0]), np.linalg.norm(uv[3] - uv[2]), p_cam


@pytest.mark.parametrize("az,el,psi", [(0, 0, 0), (20, 0, 0), (20, 0, 20), (-20, 10, -8)])
def test_lengths_within_2_percent_of_projected_truth(az, el, psi):
    scene = SyntheticScene(azimuth_deg=az, elevation_deg=el)
    t_cam = camera_pose(np.deg2rad(psi))
    m = measure_cross(scene.truth_mask(t_cam), INTRINSICS, depth_m=0.1)
    lh, lv, _ = _truth_lengths(scene, t_cam)
    assert m.valid, m.reason
    assert m.L_h_px == pytest.approx(lh, rel=0.02)
    assert m.L_v_px == pytest.approx(lv, rel=0.02)
    assert np.linalg.norm(m.centre_px - [INTRINSICS.cx, INTRINSICS.cy]) < 3.0


def test_mm_on_the_true_plate_plane():
    scene = SyntheticScene(azimuth_deg=20.0)
    t_cam = camera_pose(0.0)
    cam_T_stage = invert(t_cam) @ WORLD_T_STAGE
    n_cam = cam_T_stage[:3, :3] @ scene.normal_stage
    m = measure_cross(scene.truth_mask(t_cam), INTRINSICS, plane_point_cam=cam_T_stage[:3, 3], plane_normal_cam=n_cam)
    true_h = (50.0 + 15.0) / np.cos(np.deg2rad(20.0))  # tip to tip on the plate: (2l + width) / cos(theta)
    assert m.L_h_mm == pytest.approx(true_h, rel=0.02)
    assert m.L_v_mm == pytest.approx(65.0, rel=0.02)
    # Fronto-parallel at r: the start view sees the sprayed (2l + width) for both arms.
    m2 = measure_cross(scene.truth_mask(t_cam), INTRINSICS, depth_m=0.1)
    assert m2.L_h_mm == pytest.approx(65.0, rel=0.02)


def test_lengths_from_a_segmented_image():
    scene = SyntheticScene(azimuth_deg=20.0, photo=skdata.chelsea(), seed=2)
    t_ref, t_cam = camera_pose(0.0), camera_pose(np.deg2rad(8.0))
    ref, _ = scene.render(t_ref, mist=False)
    img, _ = scene.render(t_cam)
    ctx = SegmentContext(reference=ref, rect=expected_cross_rect(INTRINSICS, t_cam, WORLD_T_STAGE, 50.0),
                         intrinsics=INTRINSICS, world_T_cam=t_cam, world_T_ref=t_ref)
    m = measure_cross(segment("diff", img, ctx))
    lh, lv, _ = _truth_lengths(scene, t_cam)
    assert m.valid, m.reason
    assert m.L_h_px == pytest.approx(lh, rel=0.03)
    assert m.L_v_px == pytest.approx(lv, rel=0.03)


def test_faded_far_half_is_short_but_valid():
    scene = SyntheticScene(azimuth_deg=30.0, range_mm=103.0)
    m = measure_cross(scene.truth_mask(camera_pose(0.0)))
    assert m.valid, m.reason
    assert m.half_lengths_px["right"] < 0.4 * m.half_lengths_px["left"]


def test_empty_mask_invalid():
    m = measure_cross(np.zeros((720, 1280), bool))
    assert not m.valid and "no mist" in m.reason and np.isnan(m.L_h_px)


def test_cut_at_border():
    scene = SyntheticScene()
    mask = scene.truth_mask(camera_pose(0.0))
    shifted = np.zeros_like(mask)
    shifted[:, :-450] = mask[:, 450:]  # the left half-arm now runs off the left edge
    m = measure_cross(shifted)
    assert not m.valid and not m.h_valid and m.v_valid
    assert m.cut["left"] and "left half-arm cut off" in m.reason


def test_disc_and_bar_are_not_crosses():
    disc = np.zeros((720, 1280), np.uint8)
    cv2.circle(disc, (640, 360), 200, 1, -1)
    m = measure_cross(disc.astype(bool))
    assert not m.valid and "not a cross" in m.reason
    bar = np.zeros((720, 1280), bool)
    bar[330:390, 300:1000] = True
    m = measure_cross(bar)
    assert not m.valid and "not a cross" in m.reason


def _numpy_concentration(points, normal, bin_px):
    """The angle search's concentration as numpy writes it: the offsets' histogram, its 3-bin moving average
    ("same" size), its sum of squares."""
    w = points @ normal
    hist = np.bincount(((w - w.min()) / bin_px).astype(np.int64)).astype(np.float64)
    smooth = np.convolve(hist, np.ones(3) / 3.0, mode="same")
    return float(smooth @ smooth)


@pytest.mark.parametrize("bin_px", [2.0, 3.0])
def test_compiled_concentrations_are_nine_times_numpys(bin_px):
    from wiper_sim.perception.offset_histogram import offset_concentrations

    rng = np.random.default_rng(4)
    arm_h = np.column_stack([rng.uniform(-150, 150, 3000), rng.normal(0, 8, 3000)])
    arm_v = np.column_stack([rng.normal(0, 8, 3000), rng.uniform(-150, 150, 3000)])
    points = np.vstack([arm_h, arm_v]) + [640.0, 360.0]
    angles = np.deg2rad(np.arange(-40.0, 40.1, 2.0))
    normals = np.array([[-np.sin(a), np.cos(a)] for a in angles])
    compiled = offset_concentrations(points, normals, bin_px)
    expected = np.array([_numpy_concentration(points, n, bin_px) for n in normals])
    np.testing.assert_allclose(compiled, 9.0 * expected, rtol=1e-12)
    assert np.all(compiled == np.round(compiled))  # integer counts: exact
    assert int(np.argmax(compiled)) == int(np.argmax(expected)) == 20  # the horizontal arm's band, at 0 deg


def test_compiled_concentrations_take_normals_of_any_length():
    """The histogram is sized from the longest normal: a normal twice unit length spreads the offsets over twice the
    bins (as numpy's bincount does), within bounds."""
    from wiper_sim.perception.offset_histogram import offset_concentrations

    points = np.random.default_rng(5).uniform(0.0, 400.0, (2000, 2))
    normals = np.array([[0.0, 2.0], [1.2, 1.6]])
    expected = np.array([_numpy_concentration(points, n, 2.0) for n in normals])
    np.testing.assert_allclose(offset_concentrations(points, normals, 2.0), 9.0 * expected, rtol=1e-12)
