"""LbrFriRos2Arm (roslibpy, ROS 2 types) against a local rosbridge server playing lbr_fri_ros2_stack; the iiwa14
kinematics it servos with; the cell file's robot.stack."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

pytest.importorskip("roslibpy")
pytest.importorskip("websockets")

from fakes.fake_lbr_rosbridge import FakeLbrRosbridge  # noqa: E402
from wiper_sim.geometry import make_pose, rot_x, rot_y, rot_z  # noqa: E402
from wiper_sim.hardware.backend import robot_arm  # noqa: E402
from wiper_sim.hardware.cell import CellConfig, CellConfigError  # noqa: E402
from wiper_sim.hardware.lbr_fri_ros2 import FriSessionError, LbrFriRos2Arm  # noqa: E402
from wiper_sim.hardware.lbr_kinematics import (  # noqa: E402
    IKError,
    forward_kinematics,
    inverse_kinematics,
    jacobian,
    rotation_error,
)
from wiper_sim.hardware.rosbridge import ControlModeError, RosConnectionError  # noqa: E402
from wiper_sim.robot.interfaces import Arm, CartesianStiffness, ControlMode  # noqa: E402

TOOLS = {"wiper": make_pose(rot_y(np.pi / 2), (0.03, 0.0, 0.20)), "camera": make_pose(rot_z(0.3), (0.0, 0.06, 0.09))}
Q0 = np.array([0.0, 0.5, 0.0, -1.2, 0.0, 1.0, 0.0])


@pytest.fixture
def bridge():
    with FakeLbrRosbridge(rate_hz=100.0) as fake:
        yield fake


@pytest.fixture
def arm(bridge):
    arm = LbrFriRos2Arm("127.0.0.1", bridge.port, timeout_s=2.0, flange_T_tcp=TOOLS, reconnect_timeout_s=1.0)
    yield arm
    arm.close()


def _wait_for(condition, what: str, timeout_s: float = 2.0):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, what
        time.sleep(0.01)


# -- kinematics ----------------------------------------------------------------------------------------------
def test_forward_kinematics_of_lbr_description_iiwa14():
    np.testing.assert_allclose(forward_kinematics(np.zeros(7))[:3, 3], [0, 0, 1.306], atol=1e-12)  # 0.36+0.42+0.4+0.126
    # A2 at +90 deg (axis +y) lays the arm along +x from the shoulder at z = 0.36 (y offsets cancel)
    pose = forward_kinematics([0, np.pi / 2, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(pose[:3, 3], [0.946, 0.0, 0.36], atol=1e-12)
    np.testing.assert_allclose(pose[:3, 2], [1, 0, 0], atol=1e-12)


def test_jacobian_matches_finite_differences_and_ik_round_trips():
    q, eps = Q0 + 0.1, 1e-7
    base = forward_kinematics(q)
    jac = jacobian(q)
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = eps
        moved = forward_kinematics(q + dq)
        np.testing.assert_allclose((moved[:3, 3] - base[:3, 3]) / eps, jac[:3, i], atol=1e-5)
        np.testing.assert_allclose(rotation_error(moved[:3, :3], base[:3, :3]) / eps, jac[3:, i], atol=1e-5)
    target = base.copy()
    target[:3, 3] += (0.04, -0.05, 0.03)
    target[:3, :3] = rot_x(0.2) @ target[:3, :3]
    q_ik = inverse_kinematics(target, q)
    np.testing.assert_allclose(forward_kinematics(q_ik), target, atol=1e-6)
    with pytest.raises(IKError, match="no joint solution"):
        inverse_kinematics(make_pose(np.eye(3), (2.0, 0.0, 0.5)), q)


# -- state ---------------------------------------------------------------------------------------------------
def test_state_joint_states_and_tool_pose(bridge, arm):
    assert isinstance(arm, Arm)
    np.testing.assert_allclose(arm.joint_positions(), Q0, atol=1e-12)
    np.testing.assert_allclose(arm.joint_velocities(), np.zeros(7), atol=1e-12)
    assert arm.external_joint_torques().shape == (7,)
    np.testing.assert_allclose(arm.tool_pose("flange"), forward_kinematics(Q0), atol=1e-12)
    np.testing.assert_allclose(arm.tool_pose("wiper"), forward_kinematics(Q0) @ TOOLS["wiper"], atol=1e-12)
    subscribed = {m["topic"]: m["type"] for m in bridge.received if m["op"] == "subscribe"}
    assert subscribed == {"/lbr/state": "lbr_fri_idl/msg/LBRState", "/lbr/joint_states": "sensor_msgs/msg/JointState",
                          "/lbr/force_torque_broadcaster/wrench": "geometry_msgs/msg/WrenchStamped"}
    with pytest.raises(KeyError, match="unknown tcp 'brush'"):
        arm.tool_pose("brush")


def test_wrench_estimate_in_the_tcp_frame(bridge, arm):
    bridge.set_wrench(force_ee_n=(0.0, 0.0, -6.0), torque_ee_nm=(0.1, 0.0, 0.0))
    _wait_for(lambda: abs(arm.wrench("flange")[2] + 6.0) < 1e-9, "the wrench never arrived")
    np.testing.assert_allclose(arm.wrench("flange"), [0, 0, -6.0, 0.1, 0, 0], atol=1e-9)
    wiper = arm.wrench("wiper")  # flange z -> wiper -x; torque about the wiper origin
    np.testing.assert_allclose(wiper[:3], [6.0, 0.0, 0.0], atol=1e-9)
    torque_flange_axes = np.array([0.1, 0.0, 0.0]) - np.cross([0.03, 0.0, 0.2], [0.0, 0.0, -6.0])
    np.testing.assert_allclose(wiper[3:], rot_y(np.pi / 2).T @ torque_flange_axes, atol=1e-9)


# -- commands ------------------------------------------------------------------------------------------------
def test_servo_streams_joint_position_commands_and_switches_the_controller(bridge, arm):
    start = arm.tool_pose("wiper")
    target = start.copy()
    target[:3, 3] += (0.03, -0.02, 0.02)
    target[:3, :3] = rot_z(0.1) @ start[:3, :3]
    arm.servo(target, 1.0, tcp="wiper")
    _wait_for(lambda: np.allclose(arm.tool_pose("wiper"), target, atol=1e-5), "the arm never reached the target")
    assert bridge.errors == []  # every set-point within the command guard's jump, on an active controller
    advertised = {m["topic"]: m["type"] for m in bridge.received if m["op"] == "advertise"}
    assert advertised == {"/lbr/command/joint_position": "lbr_fri_idl/msg/LBRJointPositionCommand"}
    published = [m for m in bridge.received if m["op"] == "publish"]
    assert len(published) >= 50 and set(published[-1]["msg"]) == {"joint_position"}
    assert len(published[-1]["msg"]["joint_position"]) == 7
    steps = np.diff([np.array(q) for _, q in [(None, Q0)] + bridge.commands], axis=0)
    assert np.max(np.abs(steps)) <= 0.5 / 100.0 + 1e-9  # max_joint_speed_rad_per_s / publish_rate_hz
    switch = [m for m in bridge.service_requests if m["service"].endswith("switch_controller")]
    assert switch[0]["service"] == "/lbr/controller_manager/switch_controller"
    args = switch[0]["args"]
    assert (args["activate_controllers"], args["deactivate_controllers"], args["strictness"]) == (
        ["lbr_joint_position_command_controller"], ["joint_trajectory_controller"], 2)
    assert bridge.controllers["lbr_joint_position_command_controller"] == "active"


def test_forward_position_controller_variant(bridge):
    arm = LbrFriRos2Arm("127.0.0.1", bridge.port, command_controller="forward_position_controller")
    try:
        target = arm.tool_pose()
        target[2, 3] -= 0.01
        arm.servo(target, 0.3)
        assert bridge.errors == []
        assert bridge.commands[-1][0] == "/lbr/forward_position_controller/commands"
        published = [m for m in bridge.received if m["op"] == "publish"][-1]
        assert set(published["msg"]) == {"layout", "data"} and len(published["msg"]["data"]) == 7
    finally:
        arm.close()


def test_stop_holds_the_measured_joints(bridge, arm):
    far = arm.tool_pose()
    far[0, 3] += 0.05
    arm.servo(far, 0.2)
    arm.stop()
    _wait_for(lambda: np.allclose(bridge.commands[-1][1], bridge.joints(), atol=0.02), "stop sent no hold")
    assert bridge.errors == []


# -- refusals ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("session", "match"), [
    (dict(session_state=2), r"MONITORING_READY \(2\), not COMMANDING_ACTIVE"),
    (dict(control_mode=2), r"JOINT_IMPEDANCE_CONTROL \(2\), this arm expects POSITION_CONTROL"),
    (dict(client_command_mode=3), r"client command mode .* TORQUE \(3\)"),
])
def test_refuses_to_move_outside_commanding_active_in_the_expected_modes(bridge, arm, session, match):
    bridge.set_session(**session)
    time.sleep(0.05)
    with pytest.raises(FriSessionError, match=match):
        arm.servo(arm.tool_pose(), 0.2)
    assert [m for m in bridge.received if m["op"] == "publish"] == []


def test_control_mode_is_the_sessions_and_cannot_be_switched(bridge, arm):
    with pytest.raises(ControlModeError, match=r"CARTESIAN_IMPEDANCE_CONTROL \(1\).*runs POSITION_CONTROL .*LBRServer"):
        arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, CartesianStiffness())
    assert arm.mode is ControlMode.POSITION
    bridge.set_session(control_mode=1)
    time.sleep(0.05)
    arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, CartesianStiffness())
    assert arm.mode is ControlMode.CARTESIAN_IMPEDANCE
    arm.servo(arm.tool_pose(), 0.1)  # now the expected mode


def test_session_leaving_commanding_active_mid_motion_stops_the_stream(bridge, arm):
    target = arm.tool_pose()
    target[0, 3] += 0.05
    threading.Timer(0.3, bridge.set_session, kwargs={"session_state": 3}).start()
    with pytest.raises(FriSessionError, match="refusing to go on moving: .*COMMANDING_WAIT"):
        arm.servo(target, 3.0)


def test_controller_not_loaded_names_the_launch_argument(bridge, arm):
    del bridge.controllers["lbr_joint_position_command_controller"]
    with pytest.raises(ControlModeError, match="ctrl:=lbr_joint_position_command_controller"):
        arm.servo(arm.tool_pose(), 0.1)


# -- timeouts and connections --------------------------------------------------------------------------------
def test_stale_state_and_slow_services_time_out_naming_them(bridge):
    arm = LbrFriRos2Arm("127.0.0.1", bridge.port, timeout_s=0.5, max_state_age_s=0.3)
    try:
        bridge.service_delay_s = 2.0
        with pytest.raises(TimeoutError, match="list_controllers"):
            arm.set_control_mode(ControlMode.POSITION)
        bridge.service_delay_s = 0.0
        bridge.publishing = False
        time.sleep(0.35)  # the last state is now older than max_state_age_s
        started = time.monotonic()
        with pytest.raises(TimeoutError, match=r"/lbr/state .*within 0.5 s"):
            arm.joint_positions()
        assert time.monotonic() - started < 1.5
        with pytest.raises(TimeoutError, match="/lbr/force_torque_broadcaster/wrench"):
            arm.wrench()
    finally:
        bridge.publishing = True
        bridge.service_delay_s = 0.0
        arm.close()


def test_lost_connection_mid_motion_raises_clearly(bridge, arm):
    target = arm.tool_pose()
    target[0, 3] += 0.05
    arm.servo(target, 0.05)  # the controller is switched, the stream runs
    threading.Timer(0.3, bridge.drop_connections, kwargs={"refuse_for_s": math.inf}).start()
    started = time.monotonic()
    with pytest.raises(RosConnectionError, match=rf"ws://127\.0\.0\.1:{bridge.port} lost while waiting"):
        arm.servo(target, 5.0)
    assert time.monotonic() - started < 3.0


# -- the cell file -------------------------------------------------------------------------------------------
def _cell(tmp_path, robot: str):
    path = tmp_path / "cell.yaml"
    path.write_text(f"robot: {robot}\n")
    return path


def test_cell_robot_stack_selects_the_arm(tmp_path, bridge):
    config = CellConfig.load(_cell(tmp_path, f"{{stack: lbr_fri_ros2, host: 127.0.0.1, port: {bridge.port}, "
                                             "control_mode: position}"))
    arm = robot_arm(config)
    try:
        assert isinstance(arm, LbrFriRos2Arm) and arm.ns == "/lbr" and arm.mode is ControlMode.POSITION
        np.testing.assert_allclose(arm.joint_positions(), Q0)
    finally:
        arm.close()
    assert CellConfig.load(_cell(tmp_path, "{host: 127.0.0.1}")).robot["stack"] == "iiwa_stack"


@pytest.mark.parametrize(("robot", "key", "allowed"), [
    ("{stack: ros3}", "robot.stack", "allowed: iiwa_stack, lbr_fri_ros2"),
    ("{stack: iiwa_stack, control_mode: position}", "robot.control_mode", "only with robot.stack: lbr_fri_ros2"),
    ("{stack: lbr_fri_ros2, control_mode: torque}", "robot.control_mode", "allowed: position, joint_impedance"),
    ("{stack: lbr_fri_ros2, command_controller: jtc}", "robot.command_controller", "forward_position_controller"),
])
def test_bad_robot_stack_names_the_file_field_value_and_choices(tmp_path, robot, key, allowed):
    path = _cell(tmp_path, robot)
    with pytest.raises(CellConfigError) as info:
        CellConfig.load(path)
    message = str(info.value)
    assert str(path) in message and key in message and allowed in message
    assert info.value.key == key
