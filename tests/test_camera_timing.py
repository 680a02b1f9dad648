"""The camera's frame-to-pose pairing: synchronised by default; with `camera.pose_latency_ms` the pose paired
with a frame is that much older than its image, as on an unsynchronised webcam."""

import numpy as np
import pytest

from wiper_sim.config import load_scenario
from wiper_sim.robot.motion import Arc, follow
from wiper_sim.sim.backend import SimBackend
from wiper_sim.trial.poses import spray_start_pose


def _frames_on_an_arc(latency_ms: float):
    """(paired pose, true pose, camera speed m/s) of frames taken while the camera orbits the plate centre."""
    # the exact cell: the pairing of a frame with its pose, without hand-eye, arm or stamp errors on top
    scenario = load_scenario(None, ["reality.profile=ideal", "camera.width=160", "camera.height=90",
                                    f"camera.pose_latency_ms={latency_ms}"])
    backend = SimBackend(scenario, with_ink=False)
    try:
        arm, camera = backend.arm, backend.camera
        stage = backend.world.cell.world_T_stage
        arm.reset_to(arm.solve_ik(spray_start_pose(stage, 0.1), "nozzle"))
        arc = Arc(arm.tool_pose("camera"), stage[:3, 3], stage[:3, 2], np.deg2rad(20.0), 0.1, "camera")
        taken = []

        def grab(t, _):
            if 0.3 * arc.duration_s < t < 0.7 * arc.duration_s and len(taken) < 3:
                frame = camera.frame()
                speed = float(np.linalg.norm(camera._site_velocity()[3:]))
                taken.append((frame.world_T_cam, camera._site_pose(), speed))

        follow(arm, arc, scenario.physics.control_rate_hz, on_tick=grab)
        return taken
    finally:
        backend.close()


def test_frames_are_paired_with_their_own_pose_by_default():
    for paired, true, speed in _frames_on_an_arc(0.0):
        assert speed > 0.05
        np.testing.assert_allclose(paired, true, atol=1e-12)


def test_pose_latency_pairs_an_older_pose():
    latency_s = 0.033
    for paired, true, speed in _frames_on_an_arc(1000 * latency_s):
        lag_m = float(np.linalg.norm(paired[:3, 3] - true[:3, 3]))
        assert lag_m == pytest.approx(speed * latency_s, rel=0.05)


def test_advance_pose_turns_back_for_negative_times():
    """A pose moved back in time turns back too (a pose extrapolated dt earlier once kept its orientation, so the
    motion blur and the rolling shutter saw an orbit about the cross as a ~200 px/s sweep of the image)."""
    from wiper_sim.geometry import axis_angle, make_pose
    from wiper_sim.sim.camera import advance_pose
    from wiper_sim.sim.optics import image_motion_px
    from wiper_sim.geometry import CameraIntrinsics

    centre = np.array([0.9, 0.0, 0.45])
    omega = np.array([0.0, 0.0, -0.45])  # rad/s about the vertical through the centre: an azimuth orbit
    # A camera 0.114 m from the centre, looking at it (CV camera: z forward).
    forward = np.array([1.0, 0.0, 0.0])
    down = np.array([0.0, 0.0, -1.0])
    rotation = np.column_stack([np.cross(down, forward), down, forward])
    position = centre - 0.114 * forward
    world_T_cam = make_pose(rotation, position)
    velocity = np.concatenate([omega, np.cross(omega, position - centre)])
    back, ahead = advance_pose(world_T_cam, velocity, -0.006), advance_pose(world_T_cam, velocity, 0.006)
    np.testing.assert_allclose(back[:3, :3], axis_angle(omega, -0.45 * 0.006) @ rotation, atol=1e-12)
    np.testing.assert_allclose(advance_pose(ahead, velocity, -0.006), world_T_cam, atol=1e-9)
    k = CameraIntrinsics.from_fovy(1280, 720, 43.3)
    # The orbit's centre stays put in the image: under 1 px/s, where the one-sided rotation gave ~200 px/s.
    velocity_px_s = image_motion_px(back, ahead, k, 0.114) / 0.012
    assert np.abs(velocity_px_s).max() < 1.0
