"""The mist as the gripper camera sees it: rendered where the true mask says, and nowhere else."""

import numpy as np
import pytest
from scipy import ndimage

from wiper_sim.config import load_scenario
from wiper_sim.robot.motion import cross_spray_path
from wiper_sim.sim.backend import SimBackend
from wiper_sim.sim.mist import spray_path
from wiper_sim.trial.poses import spray_start_pose

INSIDE_MIN_DN = 10.0  # a visible film (opacity >= 0.2 of a whitish layer) changes a pixel by at least this
OUTSIDE_MAX_DN = 3.0  # away from the mist the image must not change (noise is off)


@pytest.fixture(scope="module", params=["mirror", "glass"])
def before_after(request):
    # the ideal cell: the realistic webcam's auto exposure moves every pixel when the bright mist appears
    scenario = load_scenario(None, ["reality.profile=ideal", f"plate.material={request.param}", "camera.noise_std=0",
                                    "camera.motion_blur=false"])
    backend = SimBackend(scenario, with_ink=False)
    arm, camera = backend.arm, backend.camera
    stage = backend.world.cell.world_T_stage
    start = spray_start_pose(stage, 0.1)
    arm.reset_to(arm.solve_ik(start, "nozzle"))
    before = camera.frame()
    # Spray the paper's cross kinematically onto the field (the arm stays at the start pose for the views).
    path = cross_spray_path(start, 0.05, scenario.spray.one_way_time_s, scenario.spray.reciprocations)
    spray_path(backend.mist, path, backend.world.world_T_plate(), dt_s=0.01)
    backend.mist_layer._wet = True
    backend.world.decals.touch("mist_decal")
    after = camera.frame()
    truth = backend.truth.mist_mask(after)
    backend.close()
    return before.image.astype(float), after.image.astype(float), truth


def test_pixels_inside_the_true_mask_change(before_after):
    before, after, truth = before_after
    assert truth.sum() > 5000, "the sprayed cross should cover thousands of pixels"
    diff = np.abs(after - before).max(axis=2)
    assert np.mean(diff[truth] >= INSIDE_MIN_DN) > 0.9


def test_pixels_away_from_the_mask_do_not(before_after):
    before, after, truth = before_after
    diff = np.abs(after - before).max(axis=2)
    # Sub-threshold film just outside the visible edge is still faintly drawn: leave an 8 px margin.
    far = ~ndimage.binary_dilation(truth, iterations=8)
    assert np.mean(diff[far] <= OUTSIDE_MAX_DN) > 0.99


def test_a_true_mask_has_the_image_size_when_a_quarter_of_it_is_not_whole_pixels():
    # The occlusion pass renders a quarter of the image each way: 90 rows and 162 columns are 22.5 x 40.5 of them.
    scenario = load_scenario(None, ["reality.profile=ideal", "camera.width=162", "camera.height=90"])
    backend = SimBackend(scenario, with_ink=False)
    try:
        start = spray_start_pose(backend.world.cell.world_T_stage, 0.1)
        backend.arm.reset_to(backend.arm.solve_ik(start, "nozzle"))
        path = cross_spray_path(start, 0.05, scenario.spray.one_way_time_s, scenario.spray.reciprocations)
        spray_path(backend.mist, path, backend.world.world_T_plate(), dt_s=0.01)
        backend.mist_layer._wet = True
        truth = backend.truth.mist_mask(backend.camera.frame())
    finally:
        backend.close()
    assert truth.shape == (90, 162) and truth.sum() > 200
