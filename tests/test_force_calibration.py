"""The force calibration's map where the robot cannot fit it (trial/force_calibration.py): a map stated in
force.estimate_gain / force.estimate_offset_n (a kitchen scale, docs/hardware.md 1b) is used without a calibration
press, and force.calibrate_gain on an arm whose Cartesian spring is emulated from its own estimate is refused."""

import numpy as np
import pytest

from fakes.spring_arm import EmulatedSpringArm, SpringArm, tool_pose
from wiper_sim.config import ScenarioError, load_scenario
from wiper_sim.robot.interfaces import CartesianSpring, cartesian_spring
from wiper_sim.trial.active_vapor import TrialRefused
from wiper_sim.trial.force_calibration import (CalibratedArm, CalibrationRefused, EstimateCalibration,
                                               calibrated_arm)
from wiper_sim.trial.wiping_result import Look, WipingResult

LBR = "force.profile=lbr_fri_ros2"
STATED = ["force.estimate_gain=0.6", "force.estimate_offset_n=-2"]


def _approach(arm, threshold_n: float) -> float:
    """Step the set-point into the plate, as the trial's approach does, until the estimate reaches the threshold."""
    x = -0.002
    while -arm.wrench("wiper")[2] < threshold_n:
        x += 0.0001
        arm.servo(tool_pose(x), 0.01, "wiper")
    return x


# ------------------------------------------------------------------------------------------- the keys

def test_stated_keys_are_unset_by_default_and_load_together():
    force = load_scenario(None, [LBR]).force
    assert (force.estimate_gain, force.estimate_offset_n) == (None, None)
    force = load_scenario(None, [LBR, *STATED]).force
    assert (force.estimate_gain, force.estimate_offset_n) == (0.6, -2.0)


@pytest.mark.parametrize("given, named", [("force.estimate_gain=0.6", "force.estimate_offset_n"),
                                          ("force.estimate_offset_n=-2", "force.estimate_gain")])
def test_one_stated_key_without_the_other_names_both(given, named):
    with pytest.raises(ScenarioError) as info:
        load_scenario(None, [LBR, given])
    message = str(info.value)
    assert given.split("=")[0] in message and f"set {named} too, or neither" in message


@pytest.mark.parametrize("override, allowed", [("force.estimate_gain=0.1", r"allowed: \[0.2, 2\]"),
                                               ("force.estimate_gain=2.5", r"allowed: \[0.2, 2\]"),
                                               ("force.estimate_offset_n=-7", r"allowed: \[-5, 5\] N"),
                                               ("force.estimate_offset_n=6", r"allowed: \[-5, 5\] N")])
def test_stated_keys_out_of_range_name_the_key_value_and_range(override, allowed):
    key, value = override.split("=")
    others = [o for o in STATED if not o.startswith(key)]
    with pytest.raises(ScenarioError, match=rf"--set: {key} = {float(value)}: {allowed}"):
        load_scenario(None, [LBR, *others, override])


# ------------------------------------------------------------------------------------------- the stated map

@pytest.mark.parametrize("inner_cls", [SpringArm, EmulatedSpringArm])
@pytest.mark.parametrize("profile", ["lbr_fri_ros2", "twin"])
def test_a_stated_map_is_used_from_the_start_and_nothing_is_pressed(inner_cls, profile):
    """Whatever the spring and whether or not calibrate_gain is on (lbr_fri_ros2 on, twin off), the stated map
    inverts the estimate from the first contact, and the arm only ever sees the approach's set-points."""
    scenario = load_scenario(None, [f"force.profile={profile}", *STATED])
    inner = inner_cls(gain=0.6, threshold=2.0)
    arm = calibrated_arm(inner, scenario)
    assert isinstance(arm, CalibratedArm) and arm.calibration.source == "stated"
    x = _approach(arm, scenario.wipe.contact_threshold_n)
    assert inner.servos == round((x + 0.002) / 0.0001)  # the approach's steps, no calibration press after them
    assert inner.set_point[0, 3] == pytest.approx(x)
    assert inner.force() > 2.0 and -arm.wrench("wiper")[2] == pytest.approx(inner.force())  # the true force
    assert arm.record() == {"force_estimate_gain": 0.6, "force_estimate_offset_n": -2.0,
                            "force_calibration_spring_n": None, "force_calibration_estimate_n": None,
                            "force_calibration_source": "stated"}


def test_a_fitted_map_records_its_source_and_holds():
    scenario = load_scenario(None, [LBR])
    arm = calibrated_arm(SpringArm(), scenario)
    assert arm.record()["force_calibration_source"] is None  # no contact yet: nothing fitted
    _approach(arm, scenario.wipe.contact_threshold_n)
    record = arm.record()
    assert record["force_calibration_source"] == "fitted" and len(record["force_calibration_spring_n"]) == 2
    assert record["force_estimate_gain"] == pytest.approx(0.6) and record["force_estimate_offset_n"] == \
        pytest.approx(-2.0)


def test_the_wiping_record_carries_the_map_only_where_one_was_used():
    look = Look(frame=None, mask=None, roi=(0, 0, 1, 1), n_px=0)
    plain = WipingResult("regulated", (3.0, 8.0), 15.0, 100.0, look).record()
    assert not any(k.startswith(("force_estimate", "force_calibration")) for k in plain)  # the twin as it was
    stated = EstimateCalibration(gain=0.6, offset_n=-2.0, source="stated").record()
    calibrated = WipingResult("regulated", (3.0, 8.0), 15.0, 100.0, look, force_calibration=stated).record()
    assert calibrated["force_calibration_source"] == "stated" and calibrated["force_estimate_gain"] == 0.6


# ------------------------------------------------------------------------------------------- the emulated spring

def test_a_fit_against_an_emulated_spring_sees_no_bias():
    """Why it is refused: on the host admittance K (x_set − x) is the estimate itself, so the fit of an estimate
    that reads 0.6 F − 2 N comes out gain 1, offset 0, and the 'calibrated' force is the estimate again."""
    scenario = load_scenario(None, [LBR])
    inner = EmulatedSpringArm(gain=0.6, threshold=2.0)
    arm = CalibratedArm(inner, scenario)  # bypassing calibrated_arm's refusal
    _approach(arm, scenario.wipe.contact_threshold_n)
    assert arm.calibration.gain == pytest.approx(1.0, abs=1e-6) and arm.calibration.offset_n == pytest.approx(
        0.0, abs=1e-6)
    assert -arm.wrench("wiper")[2] == pytest.approx(0.6 * inner.force() - 2.0)  # not the true force


def test_calibrate_gain_on_an_emulated_spring_is_refused_before_any_motion():
    inner = EmulatedSpringArm()
    assert cartesian_spring(inner) is CartesianSpring.WRENCH_ESTIMATE
    with pytest.raises(CalibrationRefused) as info:
        calibrated_arm(inner, load_scenario(None, [LBR]))
    message = str(info.value)
    for named in ("force.calibrate_gain", "force.estimate_gain", "force.estimate_offset_n", "docs/hardware.md",
                  "gain 1, offset 0"):
        assert named in message
    assert isinstance(info.value, TrialRefused) and inner.servos == 0
    # calibrate_gain off: the raw estimate, as asked
    assert calibrated_arm(inner, load_scenario(None, [LBR, "force.calibrate_gain=false"])) is inner


def test_the_twin_keeps_its_own_spring_and_behaviour():
    from wiper_sim.sim.arm import SimArm

    assert SimArm.cartesian_spring is CartesianSpring.CONTROLLER
    assert cartesian_spring(SpringArm()) is CartesianSpring.CONTROLLER  # an arm that does not say
    inner = SpringArm()
    assert calibrated_arm(inner, load_scenario()) is inner  # the twin profile: no wrapper, no record keys
    assert isinstance(calibrated_arm(inner, load_scenario(None, [LBR])), CalibratedArm)  # fitted, as before
    np.testing.assert_array_equal(inner.wrench(), np.zeros(6))


def test_a_trial_on_an_emulated_spring_is_refused_before_it_sprays_or_moves():
    """The refusal comes at the trial's start (trial/run.run_on_devices), not at the wiping phase: on the robot the
    spray and the scans would otherwise run for nothing."""
    from types import SimpleNamespace

    from wiper_sim.robot.devices import Devices
    from wiper_sim.trial.run import run_on_devices

    arm = EmulatedSpringArm()
    untouchable = SimpleNamespace()  # any use of the humidifier or the camera would raise AttributeError
    devices = Devices(arm=arm, humidifier=untouchable, camera=untouchable, clock=SimpleNamespace(now=lambda: 0.0))
    outcome = run_on_devices(devices, load_scenario(None, [LBR]), np.eye(4))
    status = outcome.record["status"]
    assert status.startswith("refused: force.calibrate_gain is on") and "refused before the arm moved" in status
    assert arm.servos == 0 and "traceback" not in outcome.record
