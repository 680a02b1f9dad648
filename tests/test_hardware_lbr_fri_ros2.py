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
from wiper_sim.robot.interfaces import (  # noqa: E402
    Arm,
    CartesianSpring,
    CartesianStiffness,
    ControlMode,
    cartesian_spring,
)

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


# How long to wait for what the fake bridge does asynchronously. It ends as soon as the condition holds; the default
# test run keeps both cores busy (two workers), which can hold the bridge's thread off for seconds.
EVENTUALLY_S = 10.0


def _wait_for(condition, what: str, timeout_s: float = EVENTUALLY_S):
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
    expected = {"/lbr/state": "lbr_fri_idl/msg/LBRState", "/lbr/joint_states": "sensor_msgs/msg/JointState",
                "/lbr/force_torque_broadcaster/wrench": "geometry_msgs/msg/WrenchStamped"}

    def subscribed():
        return {m["topic"]: m["type"] for m in list(bridge.received) if m["op"] == "subscribe"}

    # The state topics' data has come, but the bridge's thread may not have read the last subscribe op yet.
    _wait_for(lambda: subscribed() == expected, f"the bridge got subscriptions {subscribed()}, not {expected}")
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


def test_servo_joints_streams_bounded_steps_to_a_joint_goal_and_refuses_a_bad_one(bridge, arm):
    goal = Q0 + np.array([0.1, -0.05, 0.0, 0.08, 0.0, -0.1, 0.2])
    arm.servo_joints(goal, 1.0)
    _wait_for(lambda: np.allclose(bridge.joints(), goal, atol=1e-6), "the arm never reached the joint goal")
    assert bridge.errors == []
    steps = np.diff([np.array(q) for _, q in [(None, Q0)] + bridge.commands], axis=0)
    assert np.max(np.abs(steps)) <= 0.5 / 100.0 + 1e-9  # max_joint_speed_rad_per_s / publish_rate_hz
    n_published = len(_published(bridge))
    with pytest.raises(ValueError, match="not 7 finite joint angles"):
        arm.servo_joints(np.zeros(6), 0.1)
    assert len(_published(bridge)) == n_published  # refused before anything is sent


def test_a_stalled_host_skips_periods_instead_of_bursting(bridge, arm, monkeypatch):
    """A host that stalls for 15 periods mid-motion must not catch up with 15 set-points at once: that is a jump
    of 0.075 rad, which the stack's command guard (0.05 rad here) ends the session on."""
    publish, times = arm._publish, []

    def stalling_publish(q_rad):
        publish(q_rad)
        times.append(time.monotonic())
        if len(times) == 5:
            time.sleep(0.15)

    monkeypatch.setattr(arm, "_publish", stalling_publish)
    goal = Q0 + np.array([0.0, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    arm.servo_joints(goal, 1.0)
    assert times[5] - times[4] >= 0.15  # the stall
    after = np.array(times[5:]) - times[5]
    assert np.count_nonzero(after < 0.03) <= 4  # then a set-point per period begun, not a burst of the missed ones
    assert len(times) < 100 - 10  # the stalled periods were skipped
    _wait_for(lambda: np.allclose(bridge.joints(), goal, atol=1e-6), "the arm never reached the joint goal")
    assert bridge.errors == []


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


def _published(bridge) -> list:
    return [m for m in bridge.received if m["op"] == "publish"]


def _commanded_world_T_wiper(bridge) -> np.ndarray:
    return forward_kinematics(bridge.commands[-1][1]) @ TOOLS["wiper"]


def _push_along_wiper_z(bridge, force_n: float) -> None:
    """A force on the wiper's origin along its z, as force_torque_broadcaster reports it at link_ee."""
    flange_T_wiper = TOOLS["wiper"]
    force_ee = flange_T_wiper[:3, 2] * force_n
    bridge.set_wrench(force_ee, np.cross(flange_T_wiper[:3, 3], force_ee))


def test_cartesian_impedance_on_a_position_session_is_a_host_spring(bridge, arm, caplog):
    """POSITION_CONTROL session, Cartesian impedance asked at K = 500 N/m: the commanded tool position moves with
    the reported wrench as the spring says, 5 N along the tool z -> 10 mm, -2.5 N -> -5 mm, and back with none."""
    world_T_set = arm.tool_pose("wiper")
    with caplog.at_level("WARNING", logger="wiper_sim.hardware.lbr_fri_ros2"):
        served = arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE,
                                      CartesianStiffness((500.0,) * 3, (200.0,) * 3))
        arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, CartesianStiffness((500.0,) * 3, (200.0,) * 3))
    assert "host admittance" in served and "500/500/500 N/m" in served and "POSITION_CONTROL (0)" in served
    assert len([r for r in caplog.records if "host admittance" in r.getMessage()]) == 1  # once per mapping
    for force_n, expected_m in ((5.0, 0.010), (-2.5, -0.005), (0.0, 0.0)):
        _push_along_wiper_z(bridge, force_n)
        time.sleep(0.05)  # the fake's next wrench message
        arm.servo(world_T_set, 1.2, tcp="wiper")
        world_T_cmd = _commanded_world_T_wiper(bridge)
        offset_set_m = world_T_set[:3, :3].T @ (world_T_cmd[:3, 3] - world_T_set[:3, 3])
        np.testing.assert_allclose(offset_set_m, [0.0, 0.0, expected_m], atol=2e-4)
        assert np.linalg.norm(rotation_error(world_T_cmd[:3, :3], world_T_set[:3, :3])) < 1e-3
    assert bridge.errors == []
    steps = np.diff([q for _, q in bridge.commands], axis=0)
    assert np.max(np.abs(steps)) <= 0.5 / 100.0 + 1e-9  # still max_joint_speed_rad_per_s / publish_rate_hz


def test_the_wiping_trials_mode_sequence_runs_whole_on_a_position_session(bridge, arm):
    """As trial/wiping.py asks, behind SafeArm: Cartesian impedance (the scenario's default spring) for a stroke
    pressed by 6 N, then joint impedance for the retreat; nothing refused, the spring drops with the switch."""
    from wiper_sim.hardware.safety import SafeArm, SafetyLimits

    safe = SafeArm(arm, SafetyLimits(workspace_min_m=(-1.5, -1.5, -0.5), workspace_max_m=(1.5, 1.5, 1.6)))
    assert cartesian_spring(safe) is CartesianSpring.WRENCH_ESTIMATE  # through SafeArm: the force calibration's cue
    from wiper_sim.config import load_scenario
    from wiper_sim.trial.force_calibration import CalibrationRefused, calibrated_arm

    with pytest.raises(CalibrationRefused, match="set force.estimate_gain and force.estimate_offset_n"):
        calibrated_arm(safe, load_scenario(None, ["force.profile=lbr_fri_ros2"]))
    assert bridge.commands == []  # refused before anything moved
    start = safe.tool_pose("wiper")
    assert "host admittance" in safe.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, CartesianStiffness(
        (1500.0,) * 3, (200.0,) * 3, 0.7))
    _push_along_wiper_z(bridge, -6.0)  # the plate pushes the pad back along -z
    time.sleep(0.05)
    for step in range(1, 6):  # a 10 mm stroke along the wiper's x, in 2 mm set-points of 0.2 s
        world_T_set = start.copy()
        world_T_set[:3, 3] += start[:3, 0] * 0.002 * step
        safe.servo(world_T_set, 0.2, "wiper")
    offset_set_m = world_T_set[:3, :3].T @ (_commanded_world_T_wiper(bridge)[:3, 3] - world_T_set[:3, 3])
    np.testing.assert_allclose(offset_set_m, [0.0, 0.0, -0.004], atol=3e-4)  # 6 N / 1500 N/m
    assert safe.set_control_mode(ControlMode.JOINT_IMPEDANCE).endswith("stiff, no compliance")
    safe.servo(start, 0.6, "wiper")
    np.testing.assert_allclose(_commanded_world_T_wiper(bridge), start, atol=1e-5)  # no spring any more
    assert bridge.errors == []


def test_cartesian_session_with_another_stiffness_is_refused_before_any_publish(tmp_path, bridge):
    path = _cell(tmp_path, f"{{stack: lbr_fri_ros2, host: 127.0.0.1, port: {bridge.port}, control_mode: "
                           "cartesian_impedance, cartesian_stiffness: {translational_n_per_m: 2000, "
                           "rotational_nm_per_rad: [200, 200, 150]}}")
    bridge.set_session(control_mode=1)
    arm = robot_arm(CellConfig.load(path))
    try:
        with pytest.raises(ControlModeError) as info:
            arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, CartesianStiffness((1500.0,) * 3, (200.0,) * 3))
        message = str(info.value)
        assert f"{path}: robot.cartesian_stiffness = 2000/2000/2000 N/m, 200/200/150 N·m/rad" in message
        assert "1500/1500/1500 N/m" in message
        assert _published(bridge) == []
        assert [r for r in bridge.service_requests if r["service"].endswith("switch_controller")] == []
    finally:
        arm.close()


def test_cartesian_session_with_the_stated_stiffness_leaves_the_spring_to_the_controller(bridge):
    stiffness = CartesianStiffness((1500.0,) * 3, (200.0,) * 3)
    arm = LbrFriRos2Arm("127.0.0.1", bridge.port, flange_T_tcp=TOOLS, control_mode=ControlMode.CARTESIAN_IMPEDANCE,
                        session_stiffness=stiffness)
    try:
        bridge.set_session(control_mode=1)
        time.sleep(0.05)
        assert "the session's own mode" in arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, stiffness)
        assert cartesian_spring(arm) is CartesianSpring.CONTROLLER
        _push_along_wiper_z(bridge, 5.0)
        world_T_set = arm.tool_pose("wiper")
        world_T_set[:3, 3] += world_T_set[:3, 2] * 0.004
        arm.servo(world_T_set, 0.5, tcp="wiper")
        np.testing.assert_allclose(_commanded_world_T_wiper(bridge), world_T_set, atol=1e-5)  # no host spring
        with pytest.raises(ControlModeError, match="robot.cartesian_stiffness is not set"):
            LbrFriRos2Arm("127.0.0.1", bridge.port, control_mode=ControlMode.CARTESIAN_IMPEDANCE).set_control_mode(
                ControlMode.CARTESIAN_IMPEDANCE, stiffness)
    finally:
        arm.close()


def test_joint_impedance_on_a_position_session_is_mapped_and_recorded(tmp_path, bridge, arm, caplog):
    from wiper_sim.hardware.backend import WallClock
    from wiper_sim.record import RecordingArm, RunLog, read_run_log

    with caplog.at_level("WARNING", logger="wiper_sim.hardware.lbr_fri_ros2"):
        with RunLog(tmp_path / "run.mcap", WallClock()) as log:
            recording = RecordingArm(arm, log)
            assert cartesian_spring(recording) is CartesianSpring.WRENCH_ESTIMATE  # forwarded, as SafeArm does
            served = recording.set_control_mode(ControlMode.JOINT_IMPEDANCE)
            recording.set_control_mode(ControlMode.POSITION)
            recording.set_control_mode(ControlMode.JOINT_IMPEDANCE)
    assert served == "joint_impedance on FRI POSITION_CONTROL (0): joint positions streamed, stiff, no compliance"
    assert arm.mode is ControlMode.JOINT_IMPEDANCE and arm.session_mode is ControlMode.POSITION
    assert [r.getMessage().split(": ", 1)[1] for r in caplog.records] == [served]  # one warning, once
    modes = read_run_log(tmp_path / "run.mcap").control_modes
    assert [(m.mode, m.served_as) for m in modes] == [
        ("joint_impedance", served), ("position", "position on FRI POSITION_CONTROL (0): the session's own mode"),
        ("joint_impedance", served)]
    target = arm.tool_pose()
    target[2, 3] -= 0.01
    arm.servo(target, 0.5)  # streamed, no host spring
    np.testing.assert_allclose(forward_kinematics(bridge.commands[-1][1]), target, atol=1e-5)
    assert bridge.errors == []


def test_a_session_other_than_the_cells_mode_is_refused_before_motion(bridge, arm):
    bridge.set_session(control_mode=1)
    time.sleep(0.05)
    with pytest.raises(ControlModeError, match=r"runs CARTESIAN_IMPEDANCE_CONTROL \(1\), the cell's "
                                               r"robot.control_mode position says POSITION_CONTROL \(0\)"):
        arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, CartesianStiffness())
    bridge.set_session(control_mode=0, client_command_mode=3)
    time.sleep(0.05)
    with pytest.raises(ControlModeError, match=r"client command mode .* TORQUE \(3\)"):
        arm.set_control_mode(ControlMode.JOINT_IMPEDANCE)
    assert arm.mode is ControlMode.POSITION and _published(bridge) == []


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
                                             "control_mode: position, admittance_cutoff_hz: 0.5}"))
    arm = robot_arm(config)
    try:
        assert isinstance(arm, LbrFriRos2Arm) and arm.ns == "/lbr" and arm.mode is ControlMode.POSITION
        assert arm.admittance_limits.cutoff_hz == 0.5 and arm.session_stiffness is None
        np.testing.assert_allclose(arm.joint_positions(), Q0)
    finally:
        arm.close()
    assert CellConfig.load(_cell(tmp_path, "{host: 127.0.0.1}")).robot["stack"] == "iiwa_stack"


@pytest.mark.parametrize(("robot", "key", "allowed"), [
    ("{stack: ros3}", "robot.stack", "allowed: iiwa_stack, lbr_fri_ros2"),
    ("{stack: iiwa_stack, control_mode: position}", "robot.control_mode", "only with robot.stack: lbr_fri_ros2"),
    ("{stack: lbr_fri_ros2, control_mode: torque}", "robot.control_mode", "allowed: position, joint_impedance"),
    ("{stack: lbr_fri_ros2, command_controller: jtc}", "robot.command_controller", "forward_position_controller"),
    ("{stack: lbr_fri_ros2, control_mode: position, cartesian_stiffness: {translational_n_per_m: 500, "
     "rotational_nm_per_rad: 200}}", "robot.cartesian_stiffness", "only with robot.control_mode: cartesian_impedance"),
    ("{stack: lbr_fri_ros2, control_mode: cartesian_impedance, cartesian_stiffness: {translational_n_per_m: [500, "
     "500], rotational_nm_per_rad: 200}}", "robot.cartesian_stiffness.translational_n_per_m", "a list of three"),
    ("{stack: lbr_fri_ros2, control_mode: cartesian_impedance, cartesian_stiffness: {translational_n_per_m: 500}}",
     "robot.cartesian_stiffness", "rotational_nm_per_rad"),
    ("{stack: iiwa_stack, admittance_cutoff_hz: 1.0}", "robot.admittance_cutoff_hz", "only with robot.stack"),
    ("{stack: lbr_fri_ros2, admittance_cutoff_hz: -1}", "robot.admittance_cutoff_hz", "above 0"),
])
def test_bad_robot_stack_names_the_file_field_value_and_choices(tmp_path, robot, key, allowed):
    path = _cell(tmp_path, robot)
    with pytest.raises(CellConfigError) as info:
        CellConfig.load(path)
    message = str(info.value)
    assert str(path) in message and key in message and allowed in message
    assert info.value.key == key
