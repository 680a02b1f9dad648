"""The compiled per-step arithmetic (sim/step_kernels.py) against numpy and geometry.py on random and edge inputs."""

from __future__ import annotations

import numpy as np
import pytest

from wiper_sim.geometry import axis_angle, pose_error, rotation_log
from wiper_sim.sim import step_kernels


def _spd_solve(a, b):
    x, factor = b.copy(), a.copy()
    step_kernels._spd_solve_inplace(factor, x)
    return x, factor


def test_the_cholesky_solve_gives_numpy_solve_for_damped_jacobian_systems():
    rng = np.random.default_rng(11)
    for n, k in ((6, 7), (7, 7)):
        for damping in (1e-6, 4e-4, 0.04):
            jac = rng.standard_normal((n, k))
            a = jac @ jac.T + damping * np.eye(n)
            b = rng.standard_normal(n)
            x, factor = _spd_solve(a, b)
            np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-9, atol=1e-12)
            lower = np.tril(factor)  # the factor overwrites the lower triangle: L Lᵀ = a
            np.testing.assert_allclose(lower @ lower.T, a, rtol=1e-12, atol=1e-12)
            many = rng.standard_normal((n, 3))
            np.testing.assert_allclose(_spd_solve(a, many)[0], np.linalg.solve(a, many), rtol=1e-9, atol=1e-12)
    # the damped Gram matrix the law and the IK solve
    jac = rng.standard_normal((6, 7))
    np.testing.assert_allclose(step_kernels._damped_gram(jac, 0.01), jac @ jac.T + 0.01 * np.eye(6), rtol=1e-13)


@pytest.mark.parametrize("angle", [0.0, 1e-10, 1e-4, 0.3, 2.0, np.pi - 1e-3, np.pi - 1e-7, np.pi])
def test_rotation_log_gives_geometrys_rotation_vector_from_zero_to_pi(angle):
    rng = np.random.default_rng(int(angle * 1e6) % 1000)
    for _ in range(20):
        axis = rng.standard_normal(3)
        rotation = axis_angle(axis, angle)
        expected = rotation_log(rotation)
        got = step_kernels.rotation_log(rotation)
        # near pi the vector's sign is the axis' (either is the same rotation): compare the rotations then (the
        # branch takes the axis from the symmetric part alone, good to ~1e-6 within 1e-6 of pi)
        if np.pi - angle < 1e-6:
            np.testing.assert_allclose(axis_angle(got, np.linalg.norm(got)), rotation, atol=1e-6)
            np.testing.assert_allclose(np.abs(got), np.abs(expected), atol=1e-9)
        else:
            np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15)


def test_pose_error_into_reads_mujocos_site_arrays_as_geometrys_pose_error():
    rng = np.random.default_rng(5)
    for _ in range(50):
        current = np.eye(4)
        current[:3, :3] = axis_angle(rng.standard_normal(3), rng.uniform(0, 3))
        current[:3, 3] = rng.standard_normal(3)
        target = np.eye(4)
        target[:3, :3] = axis_angle(rng.standard_normal(3), rng.uniform(0, 0.5)) @ current[:3, :3]
        target[:3, 3] = current[:3, 3] + 0.01 * rng.standard_normal(3)
        out = np.empty(6)
        # site_xmat is the 3x3 rotation row-major, as MjData holds it
        step_kernels.pose_error_into(out, current[:3, 3].copy(), current[:3, :3].ravel().copy(), target)
        np.testing.assert_allclose(out, pose_error(current, target), rtol=1e-12, atol=1e-15)


def test_limited_step_scales_the_whole_step_to_the_fastest_joints_limit_and_clips_to_the_bounds():
    start = np.zeros(7)
    limits = np.full(7, 1.0)
    dt = 0.01
    q = np.array([0.02, 0.01, 0.0, -0.005, 0.0, 0.0, 0.001])  # joint 0 wants twice its limit
    out = step_kernels.limited_step(start, q, limits, dt, np.full(7, -1.0), np.full(7, 1.0))
    np.testing.assert_allclose(out, q / 2.0, rtol=1e-15)
    small = q / 10.0  # inside the limit: unchanged
    assert np.array_equal(step_kernels.limited_step(start, small, limits, dt, np.full(7, -1.0), np.full(7, 1.0)),
                          small)
    clipped = step_kernels.limited_step(start, small, limits, dt, np.full(7, -1.0), np.full(7, 0.001))
    assert clipped.max() == 0.001 and clipped[3] == small[3]
