"""The simulated iiwa holds, tracks lines and arcs, as the issue's targets ask."""

import numpy as np
import pytest

from wiper_sim.config import load_scenario
from wiper_sim.geometry import invert
from wiper_sim.robot.motion import Arc, JointLine, Line, follow, follow_joints
from wiper_sim.robot.interfaces import CartesianStiffness, ControlMode
from wiper_sim.sim.arm import SimArm, SimArmError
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


def test_a_view_across_the_wrist_singularity_stalls_a_straight_line_and_a_joint_line_reaches_it():
    """The wide sweep's refusal (glass over a photo at az -40, issue #13): from the scan's end (A6 -42 deg) the
    scoring view's joints have A6 +63 deg. The Cartesian servo cannot take the wrist through A6 = 0 on a line
    and runs A5 and A7 toward their stops; the point-to-point move to the planner's joints gets there."""
    world = SimWorld(load_scenario(None, ["reality.profile=ideal", "plate.azimuth_deg=-40"]))
    arm = SimArm(world)
    q_scan_end = np.deg2rad([-14.0, 29.0, 0.0, -68.0, -120.0, -42.0, 19.0])
    arm.reset_to(np.deg2rad([51.0, 35.0, -26.0, -75.0, -62.0, 63.0, 9.0]))
    world_T_view = arm.tool_pose("camera")
    arm.reset_to(q_scan_end)
    follow(arm, Line(arm.tool_pose("camera"), world_T_view, 0.1, "camera"), 1.0 / world.control_dt)
    arm.servo(world_T_view, 0.3, "camera")
    assert np.linalg.norm(arm.tool_pose("camera")[:3, 3] - world_T_view[:3, 3]) > 0.1  # stalled, far off

    arm.reset_to(q_scan_end)
    q_goal = arm.solve_ik(world_T_view, "camera", q_scan_end)
    assert np.sign(q_goal[5]) != np.sign(q_scan_end[5])  # the wrist flips
    follow_joints(arm, JointLine(q_scan_end, q_goal), 1.0 / world.control_dt)
    arm.servo(world_T_view, 0.3, "camera")
    assert np.linalg.norm(arm.tool_pose("camera")[:3, 3] - world_T_view[:3, 3]) < 3e-3
    arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, CartesianStiffness())
    with pytest.raises(SimArmError, match="servo_joints needs joint impedance"):
        arm.servo_joints(q_goal, 0.1)


def test_leaving_cartesian_impedance_restarts_the_joint_set_point_at_rest():
    """A joint move, then Cartesian impedance, then joint impedance again: the first joint tick's feed-forward
    differentiates from the arm at rest where it is, not from the set-point velocity the move ended with (that
    read as an acceleration of qd/dt, a kick through the mass matrix)."""
    world = SimWorld(load_scenario(None, ["reality.profile=ideal"]))
    arm = SimArm(world)
    start = start_at(arm, world)
    goal = start.copy()
    goal[:3, 3] += world.cell.world_T_stage[:3, 1] * 0.05
    path = Line(start, goal, 0.05, "nozzle")
    dt = world.control_dt
    for k in range(1, 30):  # mid-line, at speed: the set-point moves every tick
        arm.servo(path.pose_at(k * dt), dt, "nozzle")
    assert np.abs(arm._qd_set).max() > 0.05  # rad/s: the stream's velocity the switch must forget
    arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, CartesianStiffness())
    arm.servo(arm.tool_pose("flange"), 0.2, "flange")
    arm.set_control_mode(ControlMode.JOINT_IMPEDANCE)
    q_here = arm.joint_positions()
    np.testing.assert_array_equal(arm.q_set, q_here)
    arm.servo_joints(q_here, dt)  # hold where it is: no velocity, no acceleration, no feed-forward
    np.testing.assert_allclose(world.data.ctrl[arm.act_ids], q_here, atol=1e-12)
