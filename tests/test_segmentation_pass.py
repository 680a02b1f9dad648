"""The occlusion pass drawn in the camera's GL context gives the pixels of a segmentation renderer of its own, and the
camera's frames stay what they are without it."""

import mujoco
import numpy as np
import pytest

from wiper_sim.config import load_scenario
from wiper_sim.sim.backend import SimBackend
from wiper_sim.sim.camera import SimRenderer
from wiper_sim.sim.segmentation_pass import SegmentationPass
from wiper_sim.trial.poses import spray_start_pose


@pytest.fixture(scope="module")
def backend():
    backend = SimBackend(load_scenario(None, ["camera.noise_std=0", "camera.motion_blur=false"]))
    yield backend
    backend.close()


def _poses(backend):
    """Three views of the plate: head-on at the spray distance, tilted, and close with the gripper's edge in view."""
    stage = backend.world.cell.world_T_stage
    for distance_m, tilt_rad in ((0.1, 0.0), (0.14, 0.35), (0.07, -0.5)):
        pose = spray_start_pose(stage, distance_m)
        c, s = np.cos(tilt_rad), np.sin(tilt_rad)
        tilted = pose.copy()
        tilted[:3, :3] = pose[:3, :3] @ np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
        yield backend.arm.solve_ik(tilted, "nozzle")


def test_the_pass_gives_the_pixels_of_a_segmentation_renderer_of_its_own(backend):
    world, camera = backend.world, backend.camera
    width, height = 320, 180
    own = mujoco.Renderer(world.model, height, width)
    own.enable_segmentation_rendering()
    shared = SegmentationPass(camera.renderer.renderer, world.model, width, height)
    plain = SimRenderer(world, camera.config.width, camera.config.height)  # the camera's frames with no pass beside
    try:
        seen_types = set()
        for q in _poses(backend):
            backend.arm.reset_to(q)
            own.update_scene(world.data, camera=camera.camera_id)
            expected = own.render()
            frame_before = camera.renderer.render(camera.camera_id)
            got = shared.render(world.data, camera.camera_id)
            frame_after = camera.renderer.render(camera.camera_id)
            assert got.shape == (height, width, 2) and got.dtype == np.int32
            np.testing.assert_array_equal(got, expected)
            np.testing.assert_array_equal(frame_before, frame_after)
            np.testing.assert_array_equal(frame_after, plain.render(camera.camera_id))
            seen_types |= set(np.unique(got[..., 1]).tolist())
        # The views hold the background and geoms, so the comparison is not between two blank images.
        assert {-1, int(mujoco.mjtObj.mjOBJ_GEOM)} <= seen_types
    finally:
        own.close()
        plain.close()


def test_a_pass_larger_than_the_offscreen_framebuffer_is_refused(backend):
    model = backend.world.model
    too_wide = int(model.vis.global_.offwidth) + 1
    with pytest.raises(ValueError, match=r"offwidth x offheight"):
        SegmentationPass(backend.camera.renderer.renderer, model, too_wide, 10)
