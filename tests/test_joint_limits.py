"""The iiwa's software limits as a trial sees them (robot/joint_limits.py), and the wiping phase stopping there."""

import numpy as np

from wiper_sim.hardware.lbr_kinematics import POSITION_LIMITS_RAD
from wiper_sim.robot.joint_limits import POSITION_LIMITS_DEG, joint_at_axis_limit


def test_a_joint_is_at_its_axis_limit_only_within_the_tolerance():
    q = np.zeros(7)
    assert joint_at_axis_limit(q) is None
    q[4] = np.deg2rad(168.0)  # A5 where the IK saturates it, 2 deg inside
    assert joint_at_axis_limit(q) is None
    q[6] = np.deg2rad(-174.0)  # A7 (±175) a degree inside: not yet
    assert joint_at_axis_limit(q) is None
    q[4] = np.deg2rad(-170.1)  # pushed onto the stop by the Cartesian law
    message = joint_at_axis_limit(q)
    assert message == "joint A5 at -170.1 deg, at its axis limit of ±170 deg"
    q[4], q[6] = 0.0, np.deg2rad(174.6)
    assert joint_at_axis_limit(q).startswith("joint A7 at 174.6 deg")


def test_the_host_kinematics_use_the_same_limits():
    np.testing.assert_array_equal(POSITION_LIMITS_RAD, np.deg2rad(POSITION_LIMITS_DEG))


def test_the_twin_hard_limits_are_the_data_sheet_ones():
    from wiper_sim.config import load_scenario
    from wiper_sim.sim.scene import build_cell

    model = build_cell(load_scenario(None, ["reality.profile=ideal"])).model
    hard = [model.jnt_range[model.joint(f"iiwa_joint_{i}").id, 1] for i in range(1, 8)]
    np.testing.assert_allclose(np.rad2deg(hard), POSITION_LIMITS_DEG, atol=1e-6)
