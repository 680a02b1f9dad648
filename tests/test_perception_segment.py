"""Misted-area segmentation on synthetic views (wiper_sim.perception.synthetic renders them independently of MuJoCo)."""

import numpy as np
import pytest
from skimage import data as skdata

from wiper_sim.perception.metrics import fscore
from wiper_sim.perception.segment import (
    SegmentContext, expected_cross_rect, plane_homography, segment, segment_grabcut)
from wiper_sim.perception.synthetic import INTRINSICS, WORLD_T_STAGE, SyntheticScene, camera_pose


def _case(background, azimuth_deg, psi_deg, material="glass", seed=3):
    """background: "plain" or the name of a scikit-image photo."""
    photo = None if background == "plain" else getattr(skdata, background)()
    scene = SyntheticScene(azimuth_deg=azimuth_deg, photo=photo, material=material, seed=seed)
    t_ref = camera_pose(0.0)
    reference, _ = scene.render(t_ref, mist=False)
    t_cam = camera_pose(np.deg2rad(psi_deg))
    image, truth = scene.render(t_cam)
    rect = expected_cross_rect(INTRINSICS, t_cam, WORLD_T_STAGE, 50.0)
    ctx = SegmentContext(reference=reference, rect=rect, intrinsics=INTRINSICS, world_T_cam=t_cam, world_T_ref=t_ref)
    return image, truth, ctx


@pytest.fixture(scope="module")
def plain_start():
    return _case("plain", 0.0, 0.0)


@pytest.mark.parametrize("method", ["diff", "diff_grabcut"])
def test_plain_start_view(plain_start, method):
    image, truth, ctx = plain_start
    assert fscore(segment(method, image, ctx), truth) >= 0.9


def test_plain_off_start_view_tilted_plate():
    image, truth, ctx = _case("plain", 20.0, 12.0)
    assert fscore(segment("diff", image, ctx), truth) >= 0.9


@pytest.mark.parametrize("background,psi", [("coffee", 0.0), ("coffee", 12.0), ("chelsea", 12.0)])
def test_photo_background(background, psi):
    image, truth, ctx = _case(background, 20.0, psi)
    assert fscore(segment("diff", image, ctx), truth) >= 0.85


def test_photo_mirror_reflection_off_start():
    image, truth, ctx = _case("rocket", 0.0, 12.0, material="mirror")
    assert fscore(segment("diff", image, ctx), truth) >= 0.85


def test_grabcut_rect_runs_and_is_the_weaker_baseline(plain_start):
    image, truth, ctx = plain_start
    f_gc = fscore(segment_grabcut(image, ctx.rect, iterations=2, scale=0.25), truth)
    f_diff = fscore(segment("diff", image, ctx), truth)
    assert 0.1 < f_gc < f_diff


def test_no_mist_gives_an_almost_empty_mask():
    scene = SyntheticScene(seed=5)
    t_ref = camera_pose(0.0)
    reference, _ = scene.render(t_ref, mist=False)
    image, _ = scene.render(t_ref, mist=False, noise_seed=99)
    ctx = SegmentContext(reference=reference, rect=expected_cross_rect(INTRINSICS, t_ref, WORLD_T_STAGE, 50.0))
    assert np.count_nonzero(segment("diff", image, ctx)) < 2000


def test_plane_homography_identity_and_known_point():
    t0 = camera_pose(0.0)
    h = plane_homography(INTRINSICS, t0, t0, WORLD_T_STAGE[:3, 3], WORLD_T_STAGE[:3, 0])
    assert np.allclose(h, np.eye(3), atol=1e-9)
    t1 = camera_pose(np.deg2rad(10.0))
    h = plane_homography(INTRINSICS, t0, t1, WORLD_T_STAGE[:3, 3], WORLD_T_STAGE[:3, 0])
    # The cross centre (on the plane) is at both images' principal point.
    p = h @ np.array([INTRINSICS.cx, INTRINSICS.cy, 1.0])
    assert np.allclose(p[:2] / p[2], [INTRINSICS.cx, INTRINSICS.cy], atol=1e-6)


def test_errors(plain_start):
    image, _, ctx = plain_start
    with pytest.raises(ValueError, match="unknown segmentation method"):
        segment("otsu", image, ctx)
    with pytest.raises(ValueError, match="differs"):
        segment("diff", image, SegmentContext(reference=image[:100]))
    with pytest.raises(ValueError, match="needs context.reference"):
        segment("diff", image, SegmentContext())
    with pytest.raises(ValueError, match="HxWx3 uint8"):
        segment("diff", image[..., 0], ctx)


def test_grabcut_masks_do_not_depend_on_opencvs_random_state():
    """GrabCut's k-means draws from OpenCV's global generator: the mask must not change with what used it before
    (a replay runs perception after other draws than the live run did)."""
    import cv2

    image = _case("plain", 10.0, 0.0)[0]
    rect = expected_cross_rect(INTRINSICS, camera_pose(0.0), WORLD_T_STAGE, 50.0)
    masks = []
    for seed in (1, 2, 3):
        cv2.setRNGSeed(seed)
        cv2.randn(np.empty((64, 64), np.float32), 0.0, 1.0)
        masks.append(segment_grabcut(image, rect, iterations=2, scale=0.25))
    assert masks[0].any() and all(np.array_equal(masks[0], m) for m in masks[1:])
