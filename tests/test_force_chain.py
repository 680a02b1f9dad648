"""The force chain in isolation: pseudo-inverse, filter, band regulator."""

import numpy as np
import pytest

from wiper_sim.robot.force import BandRegulator, WrenchFilter, wrench_from_joint_torques


def test_pinv_recovers_wrench_from_joint_torques():
    rng = np.random.default_rng(1)
    u, _, vt = np.linalg.svd(rng.normal(size=(6, 7)))
    jac = u @ np.hstack([np.diag([2.0, 1.5, 1.2, 1.0, 0.8, 0.6]), np.zeros((6, 1))]) @ vt  # a reaching arm's range
    wrench = np.array([1.0, -2.0, 5.0, 0.1, 0.2, -0.3])
    tau = jac.T @ wrench
    np.testing.assert_allclose(wrench_from_joint_torques(jac, tau, damping=0.0), wrench, atol=1e-9)
    damped = wrench_from_joint_torques(jac, tau, damping=0.2)
    assert np.linalg.norm(damped - wrench) < 0.15 * np.linalg.norm(wrench)


def test_filter_lowpasses_and_deadbands():
    f = WrenchFilter(cutoff_hz=10.0, deadband_n=2.0)
    out = [f.update(np.array([5.0, 1.0, 0, 0, 0, 0]), 0.01) for _ in range(100)]
    assert out[-1][0] == pytest.approx(5.0, abs=1e-3)
    assert out[-1][1] == 0.0  # below the 2 N deadband


def test_band_regulator_moves_toward_band():
    reg = BandRegulator(3.0, 8.0)
    assert reg.depth_step_mm(1.0, 0.01) > 0  # too light: press in
    assert reg.depth_step_mm(10.0, 0.01) < 0  # too hard: back off
    assert reg.depth_step_mm(5.5, 0.01) == 0.0  # in the band's middle: hold
    with pytest.raises(ValueError, match="below max_n"):
        BandRegulator(8.0, 3.0)
