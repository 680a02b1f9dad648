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
    scenario = load_scenario(None, ["camera.width=160", "camera.height=90", f"camera.pose_latency_ms={latency_ms}"])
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
