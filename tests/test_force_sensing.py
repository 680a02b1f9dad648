"""Pressing the wiping tool on the plate at about 5 N: the joint-torque estimate against the wrist sensor."""

import numpy as np
import pytest

from wiper_sim.config import load_scenario
from wiper_sim.sim.arm import SimArm
from wiper_sim.sim.world import SimWorld
from wiper_sim.trial.poses import look_pose


def press_and_sample(noise_nm: float, seconds: float = 0.5):
    world = SimWorld(load_scenario(None, [f"force.torque_noise_nm={noise_nm}"]))
    arm = SimArm(world)
    stage = world.cell.world_T_stage
    arm.reset_to(arm.solve_ik(look_pose(stage, (0, 0, 0), 0.01), "wiper"))
    # Joint impedance pushes the pad past the plate face; about 2.8 mm gives 5 N with this pad.
    press = look_pose(stage, (0, 0, 0), -0.0028)
    arm.servo(press, 1.0, "wiper")
    estimate, wrist = [], []
    for _ in range(int(seconds / world.control_dt)):
        arm.servo(press, world.control_dt, "wiper")
        estimate.append(-arm.wrench("wiper")[2])  # F_n = -f_z
        wrist.append(-arm.wrist_sensor_wrench("wiper")[2])
    return np.array(estimate), np.array(wrist)


def test_noise_free_estimate_agrees_with_wrist_sensor_within_half_a_newton():
    estimate, wrist = press_and_sample(0.0)
    assert 4.0 < wrist.mean() < 6.0, f"the press gave {wrist.mean():.2f} N, not about 5 N"
    assert np.max(np.abs(estimate - wrist)) < 0.5


def test_noisy_filtered_estimate_agrees_within_one_newton():
    estimate, wrist = press_and_sample(load_scenario().force.torque_noise_nm, seconds=2.0)
    assert np.max(np.abs(estimate - wrist)) < 1.0
    assert np.std(estimate) > 0.01  # the noise is really there


def test_free_arm_reads_no_force():
    world = SimWorld(load_scenario(None, ["force.torque_noise_nm=0"]))
    arm = SimArm(world)
    arm.servo(arm.tool_pose("wiper"), 0.5, "wiper")
    assert np.linalg.norm(arm.wrench("wiper")[:3]) < 0.05
    assert np.linalg.norm(arm.true_contact_wrench("wiper")) == pytest.approx(0.0)
