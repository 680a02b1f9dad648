"""force.profile: each stack's estimate (config/force_profiles.py, sim/force_estimate.py) and the calibration that
lets the regulator hold the band on a biased one (trial/force_calibration.py)."""

from pathlib import Path

import numpy as np
import pytest

from fakes.spring_arm import SpringArm, tool_pose
from wiper_sim.config import ForceConfig, ScenarioError, force_profile_values, load_scenario, resolve_force
from wiper_sim.sim.arm import SimArm
from wiper_sim.sim.force_estimate import deadband, move_wrench
from wiper_sim.sim.world import SimWorld
from wiper_sim.trial.force_calibration import CalibratedArm, EstimateCalibration, calibrated_arm
from wiper_sim.trial.poses import look_pose

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


# ------------------------------------------------------------------------------------------- the profiles' values

def test_default_profile_is_the_twin_as_it_was():
    force = load_scenario().force
    assert force.profile == "twin"
    assert (force.lowpass_hz, force.deadband_n, force.deadband_nm, force.deadband_form, force.pinv_damping,
            force.estimate_point, force.calibrate_gain) == (10.0, 0.0, 0.0, "hard", 0.01, "tcp", False)
    assert force_profile_values("iiwa_stack") == force_profile_values("twin")


def test_lbr_fri_ros2_profile_has_the_stacks_values():
    force = load_scenario(None, ["force.profile=lbr_fri_ros2"]).force
    assert (force.lowpass_hz, force.deadband_n, force.deadband_nm, force.deadband_form, force.pinv_damping,
            force.estimate_point, force.calibrate_gain) == (10.0, 2.0, 0.5, "soft", 0.2, "flange", True)


def test_explicit_keys_win_over_the_profile_from_any_layer(tmp_path):
    base = tmp_path / "base.yaml"
    base.write_text("force:\n  pinv_damping: 0.05\n")
    child = tmp_path / "child.yaml"
    child.write_text("extends: base.yaml\nforce:\n  profile: lbr_fri_ros2\n")
    force = load_scenario(child, ["force.deadband_n=1.0"]).force
    assert force.pinv_damping == 0.05 and force.deadband_n == 1.0  # set in the base file and with --set
    assert force.deadband_nm == 0.5 and force.deadband_form == "soft"  # the rest from the profile


def test_a_bad_profile_names_the_allowed_ones():
    with pytest.raises(ScenarioError, match=r"force\.profile.*allowed: twin, iiwa_stack, lbr_fri_ros2"):
        load_scenario(None, ["force.profile=sunrise"])
    with pytest.raises(ScenarioError, match=r"force\.deadband_form.*allowed: hard, soft"):
        load_scenario(None, ["force.deadband_form=smooth"])


def test_a_scenario_built_without_the_loader_resolves_the_same():
    assert resolve_force(ForceConfig()) == load_scenario().force
    assert resolve_force(resolve_force(ForceConfig(profile="lbr_fri_ros2"))) == resolve_force(
        ForceConfig(profile="lbr_fri_ros2"))


# ------------------------------------------------------------------------------------------- the estimate

def test_soft_deadband_subtracts_the_threshold_hard_passes():
    v = np.array([-3.0, -1.0, 0.0, 1.99, 2.0, 5.0])
    assert np.allclose(deadband(v, 2.0, soft=True), [-1.0, 0.0, 0.0, 0.0, 0.0, 3.0])
    assert np.allclose(deadband(v, 2.0, soft=False), [-3.0, 0.0, 0.0, 0.0, 2.0, 5.0])
    assert np.allclose(deadband(v, 0.0, soft=True), v)


def test_move_wrench_is_the_rigid_body_transform():
    # 1 N along x at frame a, b 0.1 m along a's z and turned 90 deg about z: the torque about b is -p x f.
    a_T_b = np.eye(4)
    a_T_b[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    a_T_b[:3, 3] = [0, 0, 0.1]
    out = move_wrench(np.array([1.0, 0, 0, 0, 0, 0]), a_T_b)
    assert np.allclose(out[:3], [0, -1, 0]) and np.allclose(out[3:], a_T_b[:3, :3].T @ [0, -0.1, 0])


def _press(profile: str, depth_m: float = 0.0028, seconds: float = 0.5, overrides=()):
    world = SimWorld(load_scenario(None, ["force.torque_noise_nm=0", f"force.profile={profile}", *overrides]))
    arm = SimArm(world)
    stage = world.cell.world_T_stage
    arm.reset_to(arm.solve_ik(look_pose(stage, (0, 0, 0), 0.01), "wiper"))
    press = look_pose(stage, (0, 0, 0), -depth_m)
    arm.servo(press, 1.0, "wiper")
    est, wrist = [], []
    for _ in range(int(seconds / world.control_dt)):
        arm.servo(press, world.control_dt, "wiper")
        est.append(-arm.wrench("wiper")[2])
        wrist.append(-arm.wrist_sensor_wrench("wiper")[2])
    return float(np.mean(est)), float(np.mean(wrist)), arm


def test_profiles_on_one_press():
    twin, wrist, _ = _press("twin")
    assert 4.0 < wrist < 6.0 and abs(twin - wrist) < 0.5
    lbr, wrist_lbr, arm = _press("lbr_fri_ros2")
    assert abs(wrist_lbr - wrist) < 0.2  # the same press
    # Damping 0.2 at the flange keeps about 60 % of F_n, and the soft 2 N deadband takes 2 N off (0.59 F - 2.06 N
    # measured at the first contact of the default wiping trial): the stack reads well below the true force.
    assert 0.45 * wrist - 2.5 < lbr < 0.75 * wrist - 1.5


def test_lbr_deadband_makes_a_light_touch_read_zero():
    est, wrist, arm = _press("lbr_fri_ros2", depth_m=0.0005)
    assert 0.2 < wrist < 2.0 and est == 0.0
    assert np.all(arm.wrench("flange")[:3] == 0.0)


def test_flange_point_without_damping_or_deadband_agrees_with_the_tcp_point():
    tcp, wrist, _ = _press("twin", overrides=["force.pinv_damping=0"])
    flange, _, _ = _press("twin", overrides=["force.pinv_damping=0", "force.estimate_point=flange"])
    assert abs(tcp - flange) < 0.05 and abs(tcp - wrist) < 0.5


# ------------------------------------------------------------------------------------------- the calibration

def test_calibration_recovers_gain_and_offset_from_the_spring():
    scenario = load_scenario(None, ["force.profile=lbr_fri_ros2"])
    inner = SpringArm()
    arm = calibrated_arm(inner, scenario)
    assert isinstance(arm, CalibratedArm)
    x = -0.002
    while -arm.wrench("wiper")[2] < scenario.wipe.contact_threshold_n:  # the approach, as the trial's
        x += 0.0001
        arm.servo(tool_pose(x), 0.01, "wiper")
    cal = arm.calibration
    assert cal is not None and abs(cal.gain - 0.6) < 1e-6 and abs(cal.offset_n + 2.0) < 1e-6
    assert inner.set_point[0, 3] == pytest.approx(x)  # back at the contact set-point
    assert -arm.wrench("wiper")[2] == pytest.approx(inner.force())  # the true force from here on


def test_calibration_is_off_for_the_twin_and_inverts_a_deadband_reading_to_zero():
    assert calibrated_arm(SpringArm(), load_scenario()).__class__ is SpringArm
    cal = EstimateCalibration(gain=0.5, offset_n=-2.0)
    assert cal.normal_force_n(0.0) == 0.0 and cal.normal_force_n(3.0) == pytest.approx(10.0)


@pytest.mark.slow
def test_regulator_holds_the_band_on_each_profile():
    """The wiping phase (benchmarks/force_profiles.py, seed 0): the true force in the 3-8 N band on every profile
    (measured: 1.0, 1.0, 1.0; without the calibration lbr_fri_ros2 held 12.9 N and 0.0 in band)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from force_profiles import wipe_profile

    for profile in ("twin", "lbr_fri_ros2"):
        r = wipe_profile(profile, 0)
        assert r["force_in_band_frac_true"] > 0.95 and abs(r["force_mean_true_n"] - 5.5) < 0.6, (profile, r)
