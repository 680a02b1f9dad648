"""SafetyLimits, SafeArm, DryRunArm and the hardware flag."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wiper_sim.geometry import make_pose, rot_x, rot_z
from wiper_sim.hardware.safety import (
    DryRunArm,
    HardwareNotEnabledError,
    SafeArm,
    SafetyError,
    SafetyLimits,
    require_hardware_flag,
)
from wiper_sim.robot.interfaces import Arm, CartesianStiffness, ControlMode

LIMITS = SafetyLimits(workspace_min_m=(0.3, -0.5, 0.1), workspace_max_m=(0.9, 0.5, 1.0),
                      max_speed_m_per_s=0.2, force_limit_n=20.0)
START = make_pose(rot_x(np.pi), (0.6, 0.0, 0.5))


class PushedArm(DryRunArm):
    """A dry-run arm whose estimated external force can be set, to stand for a contact."""

    push_n: float = 0.0
    stops: int = 0

    def wrench(self, tcp="wiper"):
        return np.array([0.0, 0.0, self.push_n, 0.0, 0.0, 0.0])

    def stop(self):
        self.stops += 1
        super().stop()


def test_require_hardware_flag():
    require_hardware_flag(True)
    for value in (False, None, 1, "yes"):
        with pytest.raises(HardwareNotEnabledError, match="--hardware"):
            require_hardware_flag(value)


def test_safe_arm_passes_a_legal_move_and_is_an_arm():
    inner = DryRunArm(START)
    arm = SafeArm(inner, LIMITS)
    assert isinstance(arm, Arm) and isinstance(inner, Arm)
    target = START.copy()
    target[:3, 3] += (0.1, 0.0, 0.0)
    arm.servo(target, 1.0)  # 0.1 m/s
    np.testing.assert_allclose(arm.tool_pose()[:3, 3], target[:3, 3])
    assert len(inner.setpoints) == 1


@pytest.mark.parametrize(("axis", "value", "name"), [(0, 0.95, "x"), (1, -0.6, "y"), (2, 0.05, "z")])
def test_safe_arm_refuses_targets_outside_the_box(axis, value, name):
    inner = DryRunArm(START)
    target = START.copy()
    target[axis, 3] = value
    with pytest.raises(SafetyError, match=rf"{name} = {value:.4f} m outside"):
        SafeArm(inner, LIMITS).servo(target, 100.0)
    assert inner.setpoints == []


def test_safe_arm_checks_the_tcp_that_is_commanded():
    tool = {"wiper": make_pose(translation=(0.0, 0.0, 0.45))}
    inner = DryRunArm(START, flange_T_tcp=tool)  # the wiper points down 0.45 m below the flange: z = 0.05
    arm = SafeArm(inner, LIMITS)
    with pytest.raises(SafetyError, match="tcp 'wiper'"):
        arm.servo(inner.tool_pose("wiper"), 1.0, tcp="wiper")
    arm.servo(inner.tool_pose("flange"), 1.0, tcp="flange")


def test_safe_arm_refuses_too_fast_moves():
    inner = DryRunArm(START)
    arm = SafeArm(inner, LIMITS)
    target = START.copy()
    target[:3, 3] += (0.0, 0.3, 0.0)
    with pytest.raises(SafetyError, match=r"0\.3000 m in 1\.0000 s is 0\.3000 m/s, above the limit 0\.2000"):
        arm.servo(target, 1.0)
    arm.servo(target, 1.6)
    with pytest.raises(SafetyError, match="duration 0"):
        arm.servo(START, 0.0)  # back 0.3 m in no time
    arm.servo(make_pose(rot_z(0.3) @ START[:3, :3], target[:3, 3]), 0.0)  # a pure rotation in place is no speed


def test_safe_arm_refuses_bad_matrices():
    arm = SafeArm(DryRunArm(START), LIMITS)
    bad = START.copy()
    bad[:3, :3] *= 2.0
    with pytest.raises(SafetyError, match="orthonormal"):
        arm.servo(bad, 1.0)
    with pytest.raises(SafetyError, match="4x4"):
        arm.servo(np.eye(3), 1.0)
    nan = START.copy()
    nan[0, 3] = np.nan
    with pytest.raises(SafetyError):
        arm.servo(nan, 1.0)


def test_safe_arm_stops_and_raises_on_excess_force():
    inner = PushedArm(START)
    arm = SafeArm(inner, LIMITS)
    inner.push_n = 19.0
    arm.servo(START, 0.5)
    assert inner.stops == 0
    inner.push_n = 21.5
    with pytest.raises(SafetyError, match=r"21\.50 N at tcp 'wiper' exceeds the limit 20\.00 N"):
        arm.servo(START, 0.5)
    assert inner.stops == 1 and len(inner.setpoints) == 1  # the second set-point never went out
    with pytest.raises(SafetyError):
        arm.wrench()
    assert inner.stops == 2


def test_safety_limits_validate():
    with pytest.raises(ValueError, match="below"):
        SafetyLimits(workspace_min_m=(1, 0, 0), workspace_max_m=(0, 1, 1))
    with pytest.raises(ValueError, match="positive"):
        SafetyLimits(max_speed_m_per_s=0.0)


def test_dry_run_records_json_and_png(tmp_path):
    camera = make_pose(translation=(0.0, 0.05, 0.1))
    arm = DryRunArm(START, flange_T_tcp={"camera": camera})
    arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, CartesianStiffness())
    for k in range(5):
        target = START.copy()
        target[:3, 3] += (0.02 * k, 0.0, 0.0)
        arm.servo(target, 0.1)
    arm.servo(arm.tool_pose("camera"), 0.2, tcp="camera")
    np.testing.assert_allclose(arm.tool_pose("flange")[:3, 3], START[:3, 3] + (0.08, 0, 0), atol=1e-12)
    arm.stop()
    data = json.loads(arm.write_json(tmp_path / "plan.json").read_text())
    assert [sp["tcp"] for sp in data["setpoints"]] == ["flange"] * 5 + ["camera"]
    np.testing.assert_allclose([sp["t_s"] for sp in data["setpoints"]], [0.1, 0.2, 0.3, 0.4, 0.5, 0.7])
    np.testing.assert_allclose(np.array(data["setpoints"][4]["world_T_tcp"])[:3, 3], [0.68, 0.0, 0.5])
    assert [e["event"] for e in data["events"]] == ["control_mode", "stop"]
    png = arm.plot_png(tmp_path / "plan.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    with pytest.raises(KeyError, match="unknown tcp 'gripper'"):
        arm.tool_pose("gripper")
    assert DryRunArm().joint_positions().shape == (7,)
