"""The host admittance (hardware/admittance.py) and the fixed-FRI-mode mapping (hardware/fri_modes.py), without ROS."""

from __future__ import annotations

import numpy as np
import pytest

from wiper_sim.hardware.admittance import (
    Admittance,
    AdmittanceLimits,
    clamp_offset,
    offset_pose,
    phase_margin_rad,
    smoothing_factor,
    spring_offset,
    step_limited,
    stiffness_diagonal,
)
from wiper_sim.hardware.fri_modes import (
    ADMITTANCE,
    CARTESIAN_IMPEDANCE_CONTROL,
    JOINT_IMPEDANCE_CONTROL,
    NATIVE,
    NO_CONTROL,
    POSITION_CONTROL,
    POSITION_STREAMING,
    cartesian_spring_of,
    serve,
)
from wiper_sim.hardware.rosbridge import ControlModeError
from wiper_sim.robot.interfaces import CartesianSpring, CartesianStiffness, ControlMode

PERIOD_S = 0.01
K500 = CartesianStiffness((500.0, 500.0, 500.0), (50.0, 50.0, 50.0))


def _settle(law: Admittance, wrench, seconds: float = 3.0) -> np.ndarray:
    offset = None
    for _ in range(int(seconds / PERIOD_S)):
        offset = law.update(np.asarray(wrench, float), PERIOD_S)
    return offset


def test_zero_wrench_gives_the_set_point():
    law = Admittance(K500)
    np.testing.assert_array_equal(_settle(law, np.zeros(6)), np.zeros(6))
    np.testing.assert_array_equal(offset_pose(np.zeros(6)), np.eye(4))


def test_equilibrium_is_the_spring():
    """At rest F_ext = K (x − x_set): the tool pushes back with F = K (x_set − x) on every axis."""
    wrench = np.array([5.0, -2.0, 3.0, 0.5, 0.0, -1.0])  # N, N·m, set-point axes
    offset = _settle(Admittance(K500), wrench)
    np.testing.assert_allclose(offset[:3], [0.010, -0.004, 0.006], atol=1e-6)
    np.testing.assert_allclose(offset[3:], [0.01, 0.0, -0.02], atol=1e-6)
    np.testing.assert_allclose(np.array([500.0] * 3 + [50.0] * 3) * offset, wrench, rtol=1e-4)
    anisotropic = CartesianStiffness((1000.0, 250.0, 2000.0), (100.0, 100.0, 100.0))
    np.testing.assert_allclose(spring_offset([4.0, 4.0, 4.0, 0, 0, 0], stiffness_diagonal(anisotropic))[:3],
                               [0.004, 0.016, 0.002])


def test_the_low_pass_has_the_stated_time_constant():
    law = Admittance(K500, AdmittanceLimits(cutoff_hz=1.0, max_speed_m_per_s=10.0))
    tau_s = 1.0 / (2.0 * np.pi)
    offset = _settle(law, [5.0, 0, 0, 0, 0, 0], seconds=round(tau_s / PERIOD_S) * PERIOD_S)
    assert offset[0] == pytest.approx(0.010 * (1.0 - np.exp(-1.0)), rel=0.03)  # 63 % after one time constant
    assert smoothing_factor(1.0, PERIOD_S) == pytest.approx(0.0609, abs=1e-4)


def test_step_limited_and_clamped():
    limits = AdmittanceLimits(cutoff_hz=1000.0, max_speed_m_per_s=0.05, max_angular_speed_rad_per_s=0.5,
                              max_offset_m=0.02, max_offset_rad=0.1)
    law = Admittance(K500, limits)
    first = law.update(np.array([50.0, 0, 0, 0, 0, 0]), PERIOD_S)  # asks for 0.1 m at once
    assert first[0] == pytest.approx(0.0005)  # 0.05 m/s × 10 ms
    offset = _settle(law, [50.0, 0, 0, 0, 0, 50.0], seconds=2.0)
    assert np.linalg.norm(offset[:3]) == pytest.approx(0.02) and np.linalg.norm(offset[3:]) == pytest.approx(0.1)
    np.testing.assert_allclose(step_limited(np.zeros(6), [0.003, 0.004, 0, 0, 0, 0], 0.001, 0.01)[:2],
                               [0.0006, 0.0008])
    np.testing.assert_allclose(clamp_offset(np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0]), 0.05, 0.1)[2], 0.05)


def test_offset_pose_turns_about_the_rotation_vector():
    pose = offset_pose(np.array([0.01, 0.0, 0.0, 0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(pose[:3, 3], [0.01, 0.0, 0.0])
    np.testing.assert_allclose(pose[:3, :3] @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("stiffness", [CartesianStiffness((0.0, 500.0, 500.0)),
                                       CartesianStiffness((500.0,) * 3, (np.inf, 1.0, 1.0))])
def test_a_spring_needs_positive_finite_stiffness(stiffness):
    with pytest.raises(ValueError, match="positive"):
        Admittance(stiffness)


def _contact_loop(stiffness_ratio: float, cutoff_hz: float, delay_ticks: int, ticks: int = 1500) -> np.ndarray:
    """The tool commanded 10 mm into a contact of k_contact = ratio · K, the position seen `delay_ticks` late."""
    k = 500.0
    law = Admittance(CartesianStiffness((k,) * 3, (50.0,) * 3),
                     AdmittanceLimits(cutoff_hz=cutoff_hz, max_speed_m_per_s=100.0, max_offset_m=1.0))
    commanded = [0.0] * (delay_ticks + 1)  # along the push; the contact surface at 0, the set-point 10 mm beyond
    depth = []
    for _ in range(ticks):
        x = 0.010 + commanded[-delay_ticks - 1]  # depth into the contact along the push (m), > 0 inside
        force = -stiffness_ratio * k * max(x, 0.0)
        commanded.append(law.update(np.array([0.0, 0.0, force, 0.0, 0.0, 0.0]), PERIOD_S)[2])
        depth.append(x)
    return np.array(depth)


def test_stated_stability_limit_at_1_hz_and_50_ms():
    """The documented limit: at 1 Hz with 50 ms dead time a contact 3 × stiffer than K settles at the series
    spring's depth; 8 × stiffer (beyond the ~5.7 of phase_margin_rad) does not."""
    assert phase_margin_rad(1.0, 3.0, 0.05) > np.deg2rad(45.0) > phase_margin_rad(1.0, 4.0, 0.05)
    assert phase_margin_rad(1.0, 5.0, 0.05) > 0.0 > phase_margin_rad(1.0, 6.0, 0.05)
    settled = _contact_loop(3.0, 1.0, delay_ticks=5)
    # series springs: x_set 10 mm deep, K and 3K in series: the tool stops at 10 mm / (1 + 3) = 2.5 mm deep
    assert settled[-200:].max() - settled[-200:].min() < 1e-6
    assert settled[-1] == pytest.approx(0.0025, rel=1e-3)
    unstable = _contact_loop(8.0, 1.0, delay_ticks=5)
    assert unstable[-200:].max() - unstable[-200:].min() > 1e-3  # oscillates by more than 1 mm
    assert _contact_loop(8.0, 0.3, delay_ticks=5)[-1] == pytest.approx(0.010 / 9.0, rel=1e-2)  # a lower cutoff holds


# -- serving a fixed FRI mode ------------------------------------------------------------------------------------
@pytest.mark.parametrize(("asked", "session", "how"), [
    (ControlMode.POSITION, POSITION_CONTROL, NATIVE),
    (ControlMode.JOINT_IMPEDANCE, POSITION_CONTROL, POSITION_STREAMING),
    (ControlMode.CARTESIAN_IMPEDANCE, POSITION_CONTROL, ADMITTANCE),
    (ControlMode.POSITION, JOINT_IMPEDANCE_CONTROL, POSITION_STREAMING),
    (ControlMode.JOINT_IMPEDANCE, JOINT_IMPEDANCE_CONTROL, NATIVE),
    (ControlMode.CARTESIAN_IMPEDANCE, JOINT_IMPEDANCE_CONTROL, ADMITTANCE),
    (ControlMode.POSITION, CARTESIAN_IMPEDANCE_CONTROL, POSITION_STREAMING),
    (ControlMode.JOINT_IMPEDANCE, CARTESIAN_IMPEDANCE_CONTROL, POSITION_STREAMING),
    (ControlMode.CARTESIAN_IMPEDANCE, CARTESIAN_IMPEDANCE_CONTROL, NATIVE),
])
def test_every_request_is_served_on_every_commandable_session(asked, session, how):
    served = serve(asked, K500, session, K500, "cell.yaml: robot.cartesian_stiffness")
    assert served.how == how
    assert served.line().startswith(asked.value)
    if how == ADMITTANCE:
        assert served.stiffness == K500 and "500/500/500 N/m" in served.line()


@pytest.mark.parametrize(("session", "spring"), [(POSITION_CONTROL, CartesianSpring.WRENCH_ESTIMATE),
                                                 (JOINT_IMPEDANCE_CONTROL, CartesianSpring.WRENCH_ESTIMATE),
                                                 (CARTESIAN_IMPEDANCE_CONTROL, CartesianSpring.CONTROLLER)])
def test_the_cartesian_spring_is_made_from_the_estimate_where_it_is_emulated(session, spring):
    """What the force calibration learns (trial/force_calibration.py): the host admittance's spring is the
    estimate's; it agrees with how `serve` serves Cartesian impedance there."""
    assert cartesian_spring_of(session) is spring
    assert serve(ControlMode.CARTESIAN_IMPEDANCE, K500, session, K500, "x").admittance == (
        spring is CartesianSpring.WRENCH_ESTIMATE)


def test_unservable_requests_are_refused():
    with pytest.raises(ControlModeError, match=r"NO_CONTROL \(3\), which takes no commands"):
        serve(ControlMode.POSITION, None, NO_CONTROL, None, "x")
    with pytest.raises(ControlModeError, match="c.yaml: robot.cartesian_stiffness is not set"):
        serve(ControlMode.CARTESIAN_IMPEDANCE, K500, CARTESIAN_IMPEDANCE_CONTROL, None,
              "c.yaml: robot.cartesian_stiffness")
    with pytest.raises(ControlModeError, match=r"positive"):
        serve(ControlMode.CARTESIAN_IMPEDANCE, CartesianStiffness((-1.0, 1.0, 1.0)), POSITION_CONTROL, None, "x")
    session = CartesianStiffness((503.0, 500.0, 500.0), (50.0, 50.0, 50.0))  # within 1 %
    assert serve(ControlMode.CARTESIAN_IMPEDANCE, K500, CARTESIAN_IMPEDANCE_CONTROL, session, "x").how == NATIVE
    session = CartesianStiffness((520.0, 500.0, 500.0), (50.0, 50.0, 50.0))
    with pytest.raises(ControlModeError, match=r"c.yaml: robot.cartesian_stiffness = 520/500/500 N/m") as info:
        serve(ControlMode.CARTESIAN_IMPEDANCE, K500, CARTESIAN_IMPEDANCE_CONTROL, session,
              "c.yaml: robot.cartesian_stiffness")
    assert info.value.robot_error == "stiffness mismatch"
