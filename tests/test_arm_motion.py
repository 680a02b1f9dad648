"""The simulated iiwa holds, tracks lines and arcs, as the issue's targets ask."""

import numpy as np
import pytest

from wiper_sim.config import load_scenario
from wiper_sim.geometry import invert
from wiper_sim.robot.motion import Arc, Line, follow
from wiper_sim.sim.arm import SimArm
from wiper_sim.sim.world import SimWorld
from wiper_sim.trial.poses import look_pose, spray_start_pose


@pytest.fixture(scope="module")
def world_and_arm():
    # the controller's tracking on the exact kinematics: the realistic arm reports poses off by its accuracy
    world = SimWorld(load_scenario(None, ["reality.profile=ideal"]))
    return world, SimArm(world)


def start_at(arm, world, tcp="nozzle", distance=0.1):
    pose = spray_start_pose(world.cell.world_T_stage, distance) if tcp == "nozzle" else \
        look_pose(world.cell.world_T_stage, (0, 0, 0), distance)
    arm.reset_to(arm.solve_ik(pose, tcp))
    return pose


def test_held_pose_drifts_less_than_1mm_in_5s(world_and_arm):
    world, arm = world_and_arm
    pose = start_at(arm, world)
    start = arm.tool_pose("nozzle")[:3, 3].copy()
    arm.servo(pose, 5.0, tcp="nozzle")
    assert np.linalg.norm(arm.tool_pose("nozzle")[:3, 3] - start) < 1e-3


def test_line_of_100mm_at_50mm_s_is_tracked_within_2mm(world_and_arm):
    world, arm = world_and_arm
    start = start_at(arm, world)
    goal = start.copy()
    goal[:3, 3] += world.cell.world_T_stage[:3, 1] * 0.1  # 100 mm sideways, parallel to the plate
    line = Line(start, goal, 0.05, "nozzle")
    errors = []
    follow(arm, line, 100.0, on_tick=lambda t, sp: errors.append(np.linalg.norm(arm.tool_pose("nozzle")[:3, 3]
                                                                                - sp[:3, 3])))
    arm.servo(goal, 0.3, tcp="nozzle")
    assert max(errors) < 2e-3, f"max tracking error {max(errors) * 1000:.2f} mm"
    assert np.linalg.norm(arm.tool_pose("nozzle")[:3, 3] - goal[:3, 3]) < 5e-4


def test_arc_about_a_point_keeps_it_at_the_image_centre(world_and_arm):
    world, arm = world_and_arm
    from wiper_sim.geometry import CameraIntrinsics

    cam = world.scenario.camera
    intrinsics = CameraIntrinsics.from_fovy(cam.width, cam.height, cam.fovy_deg)
    # The scan's start: the nozzle square to the plate; the point is 100 mm along the camera's optical axis.
    start_at(arm, world)
    start = arm.tool_pose("camera")
    point = start[:3, 3] + 0.1 * start[:3, 2]
    offsets = []

    def check(t, sp):
        p_cam = invert(arm.tool_pose("camera")) @ np.append(point, 1.0)
        uv = intrinsics.project(p_cam[None, :3])[0]
        offsets.append(np.hypot(uv[0] - intrinsics.cx, uv[1] - intrinsics.cy))

    follow(arm, Arc(start, point, [0, 0, 1], np.deg2rad(25), 0.05, "camera"), 100.0, on_tick=check)
    swing = Arc(arm.tool_pose("camera"), point, [0, 0, 1], np.deg2rad(-50), 0.05, "camera")
    follow(arm, swing, 100.0, on_tick=check)
    assert max(offsets) < 20.0, f"the point strays {max(offsets):.1f} px from the image centre"
    distance = np.linalg.norm(arm.tool_pose("camera")[:3, 3] - point)
    assert distance == pytest.approx(0.1, abs=2e-3)
