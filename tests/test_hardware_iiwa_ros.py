"""IiwaRosArm (roslibpy) against a local rosbridge v2 WebSocket server playing iiwa_stack."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

pytest.importorskip("roslibpy")
pytest.importorskip("websockets")

from fakes.fake_rosbridge import FakeIiwaRosbridge  # noqa: E402
from wiper_sim.geometry import make_pose, rot_x, rot_y, rot_z  # noqa: E402
from wiper_sim.hardware.iiwa_ros import (  # noqa: E402
    ControlModeError,
    IiwaRosArm,
    RosConnectionError,
    cartesian_impedance_request,
    matrix_to_quaternion,
    quaternion_to_matrix,
    transform_wrench,
)
from wiper_sim.robot.interfaces import Arm, CartesianStiffness, ControlMode  # noqa: E402

TOOLS = {
    "nozzle": make_pose(rot_x(0.4), (0.0, -0.05, 0.12)),
    "camera": make_pose(rot_z(np.pi / 2), (0.0, 0.06, 0.09)),
    "wiper": make_pose(rot_y(np.pi / 2), (0.03, 0.0, 0.20)),
}
# How long to wait for what the fake bridge does asynchronously. It ends as soon as the condition holds; the default
# test run keeps both cores busy (two workers), which can hold the bridge's thread off for seconds.
EVENTUALLY_S = 10.0


@pytest.fixture
def bridge():
    with FakeIiwaRosbridge(rate_hz=100.0, max_speed_m_per_s=0.5) as fake:
        yield fake


@pytest.fixture
def arm(bridge):
    arm = IiwaRosArm("127.0.0.1", bridge.port, timeout_s=2.0, flange_T_tcp=TOOLS, reconnect_timeout_s=1.0)
    yield arm
    arm.close()


def test_quaternion_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        axis = rng.normal(size=3)
        r = make_pose(rot_z(rng.uniform(-3, 3)) @ rot_x(rng.uniform(-3, 3)) @ rot_y(rng.uniform(-3, 3)))[:3, :3]
        np.testing.assert_allclose(quaternion_to_matrix(matrix_to_quaternion(r)), r, atol=1e-9)
        del axis
    np.testing.assert_allclose(matrix_to_quaternion(np.diag([1.0, -1.0, -1.0])), [1, 0, 0, 0], atol=1e-12)


def test_state_arrives_and_pose_command_is_followed(bridge, arm):
    assert isinstance(arm, Arm)
    start = arm.tool_pose("flange")
    np.testing.assert_allclose(start, bridge.pose(), atol=1e-6)
    np.testing.assert_allclose(arm.joint_positions(), [0.0, 0.5, 0.0, -1.2, 0.0, 1.0, 0.0], atol=1e-6)
    assert arm.external_joint_torques().shape == (7,)
    target = start.copy()
    target[:3, 3] += (0.05, -0.03, 0.02)
    target[:3, :3] = rot_z(0.2) @ start[:3, :3]
    arm.servo(target, 0.5)
    np.testing.assert_allclose(arm.tool_pose("flange"), target, atol=1e-4)
    topic, commanded = bridge.commands[-1]
    assert topic == "/iiwa/command/CartesianPose"
    np.testing.assert_allclose(commanded, target, atol=1e-9)  # metres in, metres on the wire
    assert bridge.errors == []
    published = [m for m in bridge.received if m["op"] == "publish"]
    assert len(published) >= 10  # re-published at the rate while holding for 0.5 s
    assert {m["type"] for m in bridge.received if m["op"] == "subscribe"} == {
        "iiwa_msgs/CartesianPose", "iiwa_msgs/CartesianWrench", "iiwa_msgs/JointPosition", "iiwa_msgs/JointTorque",
        "std_msgs/Time"}


def test_state_follows_at_the_robot_speed_and_destination_reached(bridge, arm):
    start = arm.tool_pose()
    target = start.copy()
    target[0, 3] += 0.1  # 0.2 s at 0.5 m/s
    arm.servo(target, 0.05)
    partway = arm.tool_pose()
    assert start[0, 3] < partway[0, 3] < target[0, 3]  # still moving after 0.05 s
    arm.wait_destination_reached(timeout_s=2.0)
    np.testing.assert_allclose(arm.tool_pose()[:3, 3], target[:3, 3], atol=1e-6)


def test_tool_frames_compose_with_flange_T_tcp(bridge, arm):
    flange = arm.tool_pose("flange")
    for name, flange_T_tcp in TOOLS.items():
        np.testing.assert_allclose(arm.tool_pose(name), flange @ flange_T_tcp, atol=1e-9)
    # servo on the wiper: the flange goes where the wiper target implies
    wiper_target = arm.tool_pose("wiper")
    wiper_target[:3, 3] += (0.0, 0.04, -0.02)
    arm.servo(wiper_target, 0.4, tcp="wiper")
    np.testing.assert_allclose(arm.tool_pose("wiper"), wiper_target, atol=1e-4)
    np.testing.assert_allclose(bridge.commands[-1][1], wiper_target @ np.linalg.inv(TOOLS["wiper"]), atol=1e-9)
    with pytest.raises(KeyError, match="unknown tcp 'brush'"):
        arm.tool_pose("brush")


def test_straight_line_uses_the_lin_topic(bridge, arm):
    target = arm.tool_pose()
    target[1, 3] += 0.02
    arm.servo_lin(target, 0.2)
    assert bridge.commands[-1][0] == "/iiwa/command/CartesianPoseLin"


def test_wrench_in_the_requested_tcp_frame(bridge, arm):
    bridge.set_wrench(force_flange_n=(0.0, 0.0, -6.0), torque_flange_nm=(0.1, 0.0, 0.0))
    deadline = time.monotonic() + EVENTUALLY_S
    while abs(arm.wrench("flange")[2] + 6.0) > 1e-9:
        assert time.monotonic() < deadline, "wrench never arrived"
        time.sleep(0.01)
    np.testing.assert_allclose(arm.wrench("flange"), [0, 0, -6.0, 0.1, 0, 0], atol=1e-9)
    # wiper: rotated +90 deg about flange y and offset (0.03, 0, 0.20): flange z -> wiper -x
    wiper = arm.wrench("wiper")
    np.testing.assert_allclose(wiper[:3], [6.0, 0.0, 0.0], atol=1e-9)
    # torque about the wiper origin: t - p x f with p = (0.03, 0, 0.2), f = (0, 0, -6): p x f = (0, 0.18, 0)
    t_flange_axes = np.array([0.1, 0.0, 0.0]) - np.cross([0.03, 0.0, 0.2], [0.0, 0.0, -6.0])
    np.testing.assert_allclose(wiper[3:], rot_y(np.pi / 2).T @ t_flange_axes, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(wiper[:3]), 6.0)  # N stay N


def test_transform_wrench_preserves_power():
    rng = np.random.default_rng(0)
    a_T_b = make_pose(rot_x(0.3) @ rot_z(-1.1), (0.1, -0.2, 0.05))
    wrench_a = rng.normal(size=6)
    twist_b = rng.normal(size=6)  # (v, w) of the body, at b in b's axes
    r, p = a_T_b[:3, :3], a_T_b[:3, 3]
    w_a = r @ twist_b[3:]
    v_a = r @ twist_b[:3] - np.cross(w_a, p)  # velocity of a's origin
    wrench_b = transform_wrench(wrench_a, a_T_b)
    assert np.dot(wrench_b[:3], twist_b[:3]) + np.dot(wrench_b[3:], twist_b[3:]) == pytest.approx(
        np.dot(wrench_a[:3], v_a) + np.dot(wrench_a[3:], w_a))


def test_cartesian_impedance_request_goes_out_in_robot_units(bridge, arm):
    arm_mm = IiwaRosArm("127.0.0.1", bridge.port, timeout_s=2.0, max_path_deviation_m=(0.02, 0.02, 0.01),
                        max_cartesian_velocity_m_per_s=(0.25, 0.25, 0.1))
    try:
        arm_mm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE,
                                CartesianStiffness((1500.0, 1500.0, 400.0), (150.0, 150.0, 150.0), 0.7))
    finally:
        arm_mm.close()
    args = bridge.service_requests[-1]["args"]
    assert bridge.service_requests[-1]["service"] == "/iiwa/configuration/ConfigureControlMode"
    assert args["control_mode"] == 2 and bridge.state.control_mode == 2
    ci = args["cartesian_impedance"]
    assert (ci["cartesian_stiffness"]["z"], ci["cartesian_stiffness"]["a"]) == (400.0, 150.0)
    assert ci["cartesian_damping"]["x"] == 0.7
    assert (ci["max_path_deviation"]["x"], ci["max_path_deviation"]["z"]) == pytest.approx((20.0, 10.0))  # mm
    assert ci["max_cartesian_velocity"]["x"] == pytest.approx(250.0)  # mm/s
    assert ci["max_path_deviation"]["a"] == 0.5  # rad stay rad
    arm.set_control_mode(ControlMode.POSITION)
    assert bridge.service_requests[-1]["args"]["control_mode"] == 0 and arm.mode is ControlMode.POSITION


@pytest.mark.parametrize(("stiffness", "field"), [
    (CartesianStiffness((6000.0, 100.0, 100.0)), "cartesian_stiffness.x = 6000.0"),
    (CartesianStiffness(rotational_nm_per_rad=(100.0, 350.0, 100.0)), "cartesian_stiffness.b = 350.0"),
    (CartesianStiffness(damping_ratio=0.05), "cartesian_damping = 0.05"),
])
def test_impedance_limits_checked_before_sending(stiffness, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        cartesian_impedance_request(stiffness)


def test_refused_mode_switch_raises_with_the_robot_error_text(bridge, arm):
    bridge.mode_error = "Cannot switch control mode while the robot is moving (E-4711)"
    with pytest.raises(ControlModeError, match=r"E-4711") as info:
        arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, CartesianStiffness())
    assert info.value.robot_error == bridge.mode_error
    assert arm.mode is ControlMode.POSITION


def test_service_timeout_names_the_service(bridge):
    bridge.service_delay_s = 3.0
    arm = IiwaRosArm("127.0.0.1", bridge.port, timeout_s=0.5)
    try:
        started = time.monotonic()
        with pytest.raises(TimeoutError, match="ConfigureControlMode"):
            arm.set_control_mode(ControlMode.POSITION)
        assert time.monotonic() - started < 2.0
    finally:
        bridge.service_delay_s = 0.0
        arm.close()


def test_stale_state_times_out_naming_the_topic(bridge):
    arm = IiwaRosArm("127.0.0.1", bridge.port, timeout_s=0.6, max_state_age_s=0.3)
    try:
        arm.tool_pose()
        bridge.publishing = False
        started = time.monotonic()
        with pytest.raises(TimeoutError, match=r"/iiwa/state/CartesianPose .*within 0.6 s"):
            arm.servo(bridge.pose(), 5.0)
        assert time.monotonic() - started < 1.5
        with pytest.raises(TimeoutError, match=r"/iiwa/state/CartesianWrench"):
            arm.wrench()
        bridge.publishing = True
        arm.tool_pose()
    finally:
        bridge.publishing = True
        arm.close()


def test_dropped_connection_raises_clearly_instead_of_hanging(bridge, arm):
    arm.tool_pose()
    bridge.drop_connections(refuse_for_s=math.inf)
    started = time.monotonic()
    with pytest.raises(RosConnectionError, match=rf"ws://127\.0\.0\.1:{bridge.port} lost while waiting"):
        while time.monotonic() - started < 8.0:
            arm.tool_pose()
            time.sleep(0.02)
    assert time.monotonic() - started < 4.0


def test_dropped_connection_recovers_through_roslibpy_reconnect(bridge):
    arm = IiwaRosArm("127.0.0.1", bridge.port, timeout_s=4.0, reconnect_timeout_s=6.0)
    try:
        arm.tool_pose()
        bridge.drop_connections()
        time.sleep(0.1)
        pose = arm.tool_pose()  # waits for the reconnect and the re-sent subscription
        np.testing.assert_allclose(pose, bridge.pose(), atol=1e-6)
        assert bridge.connections >= 2
    finally:
        arm.close()


def test_unreachable_rosbridge_fails_fast():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens here after the with block
    started = time.monotonic()
    with pytest.raises(RosConnectionError, match=rf"ws://127\.0\.0\.1:{port} not reachable"):
        IiwaRosArm("127.0.0.1", port, timeout_s=0.7)
    assert time.monotonic() - started < 3.0


def test_everything_binds_to_localhost(bridge, arm):
    assert bridge.host == "127.0.0.1"
    assert IiwaRosArm.__init__.__defaults__[0] == "localhost"


def test_stop_recommands_the_measured_pose_and_close_unsubscribes(bridge):
    arm = IiwaRosArm("127.0.0.1", bridge.port, timeout_s=2.0)
    far = arm.tool_pose()
    far[0, 3] += 0.2
    arm.servo(far, 0.0)
    time.sleep(0.1)
    sent = len(bridge.commands)
    arm.stop()
    deadline = time.monotonic() + EVENTUALLY_S
    while len(bridge.commands) == sent:  # publishing is asynchronous
        assert time.monotonic() < deadline, "stop() published nothing"
        time.sleep(0.01)
    held = bridge.commands[-1][1]
    assert held[0, 3] < far[0, 3] - 0.05  # the hold is where the robot was, not the old target
    arm.close()
    deadline = time.monotonic() + EVENTUALLY_S
    while True:  # the last messages travel asynchronously
        ops = [m["op"] for m in bridge.received]
        if (ops.count("unsubscribe"), ops.count("unadvertise")) == (5, 2) or time.monotonic() > deadline:
            break
        time.sleep(0.01)
    assert ops.count("unsubscribe") == 5 and ops.count("unadvertise") == 2, ops[-10:]
    with pytest.raises(RosConnectionError, match="closed"):
        arm.tool_pose()
