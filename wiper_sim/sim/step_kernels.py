"""The arithmetic that runs at every physics step or control tick, compiled (numba, cached beside this file).

A 2 ms physics step of the cell costs ~25 µs in mj_step; the Python around it (the momentum observer, the
Cartesian impedance law, the IK servo's step) cost ~80 µs more, nearly all of it the dispatch of ~60 small numpy
calls on 6- and 7-vectors. Here each of those is one compiled call on the MuJoCo arrays as they lie in MjData;
MuJoCo's own functions (mj_jacSite, mj_kinematics, mj_fullM) are still called from Python, between them.

The numbers are the plain numpy forms' (robot/force.py's MomentumObserver and WrenchFilter, geometry.pose_error,
the damped least-squares solves) to rounding: the products are summed in loop order and the damped systems are
solved by Cholesky, not by BLAS and LAPACK's gesv, so the last bits differ (tests/test_step_kernels.py and
tests/test_physics_fast_paths.py hold them to 1e-12-1e-9 of the plain forms). Every function takes and fills
float64 arrays; shapes are in the docstrings. A trial amplifies such differences as it amplifies any rounding
(docs/speed.md, 2026-12-24, afternoon): validate a change here on a seed sweep, not on one record.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _spd_solve_inplace(a, b):
    """Solve a x = b for a symmetric positive definite (n, n) `a` by Cholesky; `a` is overwritten by its factor and
    `b` ((n,) or (n, k)) by x."""
    n = a.shape[0]
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        d = math.sqrt(s)
        a[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= a[i, k] * a[j, k]
            a[i, j] = s / d
    # L y = b, then Lᵀ x = y
    for i in range(n):
        for k in range(i):
            b[i] -= a[i, k] * b[k]
        b[i] /= a[i, i]
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, n):
            b[i] -= a[k, i] * b[k]
        b[i] /= a[i, i]


@_jit
def _damped_gram(jac, damping):
    """J Jᵀ + damping · I for an (m, n) J: the damped least-squares systems' matrix, (m, m), new."""
    m, n = jac.shape
    gram = np.empty((m, m))
    for i in range(m):
        for r in range(m):
            s = 0.0
            for c in range(n):
                s += jac[i, c] * jac[r, c]
            gram[i, r] = s
        gram[i, i] += damping
    return gram


@_jit
def rotation_log(r):
    """The rotation vector (axis * angle, rad) of a 3x3 rotation; geometry.rotation_log's branches."""
    cos_angle = min(max((r[0, 0] + r[1, 1] + r[2, 2] - 1.0) / 2.0, -1.0), 1.0)
    angle = math.acos(cos_angle)
    out = np.zeros(3)
    if angle < 1e-9:
        return out
    if math.pi - angle < 1e-6:
        # Near pi the antisymmetric part vanishes: the axis from the symmetric part's largest diagonal entry.
        k = 0
        best = -1.0
        for i in range(3):
            v = math.sqrt(max((r[i, i] + 1.0) / 2.0, 0.0))
            if v > best:
                best, k = v, i
        norm = 0.0
        for i in range(3):
            out[i] = ((r[k, i] + (1.0 if i == k else 0.0)) / 2.0) / math.sqrt((r[k, k] + 1.0) / 2.0)
            norm += out[i] * out[i]
        norm = math.sqrt(norm)
        for i in range(3):
            out[i] = out[i] / norm * angle
        return out
    scale = angle / (2.0 * math.sin(angle))
    out[0] = (r[2, 1] - r[1, 2]) * scale
    out[1] = (r[0, 2] - r[2, 0]) * scale
    out[2] = (r[1, 0] - r[0, 1]) * scale
    return out


@_jit
def pose_error_into(out, site_xpos, site_xmat, target):
    """out[:6] = (target position - site position m, rotation vector of target_R @ site_Rᵀ rad).

    `site_xpos` (3,) and `site_xmat` (9,) as MjData holds them (world frame), `target` a 4x4 world pose."""
    rel = np.empty((3, 3))
    for i in range(3):
        out[i] = target[i, 3] - site_xpos[i]
        for j in range(3):
            s = 0.0
            for k in range(3):
                s += target[i, k] * site_xmat[3 * j + k]
            rel[i, j] = s
    dr = rotation_log(rel)
    for i in range(3):
        out[3 + i] = dr[i]


@_jit
def jacobian_into(out, jacp, jacr, dof0):
    """out[:6, :7] = the arm's columns (dof0 .. dof0 + 6) of MuJoCo's (3, nv) translational and rotational rows."""
    for j in range(7):
        for i in range(3):
            out[i, j] = jacp[i, dof0 + j]
            out[3 + i, j] = jacr[i, dof0 + j]


@_jit
def observe_step(state, mass_prev, mass_full, dof0, qvel_full, sensordata, torque0, qacc_full, kv_dt, noise,
                 bias_full, neg_damping, dt, gain, alpha):
    """One physics step of the arm's torque sensing: the sensors, the momentum observer, then the low-pass.

    The measured torque is sensordata[torque0 .. +7] less kv_dt · q̈ (the implicit integrator's velocity term,
    sim/arm.py; kv_dt is zeros where it does not apply) plus `noise` (7,). `state` (5, 7): rows residual,
    integral, p0, filtered τ_ext, and [started, filter started, ...]; `mass_prev` (7, 7). Returns τ_ext (7,), new.
    The observer is robot/force.py's MomentumObserver, the low-pass its WrenchFilter without a deadband."""
    mass = np.empty((7, 7))
    for i in range(7):
        for j in range(7):
            mass[i, j] = mass_full[dof0 + i, dof0 + j]
    residual = state[0]
    if state[4, 0] == 0.0:
        for i in range(7):
            s = 0.0
            for j in range(7):
                s += mass[i, j] * qvel_full[dof0 + j]
            state[2, i] = s
        mass_prev[:, :] = mass
        state[4, 0] = 1.0
    else:
        inv_dt = 1.0 / dt
        increment = np.empty(7)
        momentum = np.empty(7)
        for i in range(7):
            p = 0.0
            mdot_q = 0.0
            for j in range(7):
                qd = qvel_full[dof0 + j]
                p += mass[i, j] * qd
                mdot_q += (mass[i, j] - mass_prev[i, j]) * inv_dt * qd
            momentum[i] = p
            qd_i = qvel_full[dof0 + i]
            tau_measured = sensordata[torque0 + i] - kv_dt[i] * qacc_full[dof0 + i] + noise[i]
            increment[i] = (tau_measured + neg_damping[i] * qd_i - bias_full[dof0 + i] + mdot_q + residual[i]) * dt
        mass_prev[:, :] = mass
        for i in range(7):
            state[1, i] += increment[i]
            residual[i] = gain * (momentum[i] - state[2, i] - state[1, i])
    if state[4, 1] == 0.0:
        state[3, :] = residual
        state[4, 1] = 1.0
    else:
        for i in range(7):
            state[3, i] = state[3, i] + alpha * (residual[i] - state[3, i])
    return state[3].copy()


@_jit
def impedance_torque_into(ctrl, act0, site_xpos, site_xmat, target, jacp, jacr, dof0, qvel_full, qpos_full, qpos0,
                          k, d, lower, upper, rest_qpos, solve_damping):
    """ctrl[act0 .. +7] = clip(Jᵀ (k e − d J q̇) + (I − Jᵀ (J Jᵀ + λ I)⁻¹ J)(20 (q_rest − q) − 2 q̇), lower, upper).

    e is the pose error from the site to `target` (4x4, world), J the site's 6x7 Jacobian from MuJoCo's rows
    (`jacp`, `jacr`: (3, nv)), k and d (6,) the Cartesian stiffness and damping, λ = `solve_damping`."""
    jac = np.empty((6, 7))
    jacobian_into(jac, jacp, jacr, dof0)
    error = np.empty(6)
    pose_error_into(error, site_xpos, site_xmat, target)
    force = np.empty(6)
    for i in range(6):
        twist = 0.0
        for j in range(7):
            twist += jac[i, j] * qvel_full[dof0 + j]
        force[i] = k[i] * error[i] - d[i] * twist
    posture = np.empty(7)
    for j in range(7):
        posture[j] = 20.0 * (rest_qpos[j] - qpos_full[qpos0 + j]) - 2.0 * qvel_full[dof0 + j]
    # The null-space term as posture − Jᵀ (J Jᵀ + λ I)⁻¹ J posture: the projector's product without forming it.
    j_posture = np.empty(6)
    for i in range(6):
        s = 0.0
        for c in range(7):
            s += jac[i, c] * posture[c]
        j_posture[i] = s
    _spd_solve_inplace(_damped_gram(jac, solve_damping), j_posture)
    for j in range(7):
        tau = posture[j]
        for i in range(6):
            tau += jac[i, j] * (force[i] - j_posture[i])
        ctrl[act0 + j] = min(max(tau, lower[j]), upper[j])


@_jit
def ik_iteration(q, site_xpos, site_xmat, target, jacp, jacr, dof0, e1_weight, e1_rest, damping_sq):
    """One damped least-squares step of the IK servo on the augmented task (the site's pose, then the elbow row
    e1_weight · (e1_rest − q[2])): returns q + Jₐᵀ (Jₐ Jₐᵀ + λ² I)⁻¹ eₐ, a new (7,) array."""
    jac = np.zeros((7, 7))
    jacobian_into(jac, jacp, jacr, dof0)
    jac[6, 2] = e1_weight
    err = np.empty(7)
    pose_error_into(err, site_xpos, site_xmat, target)
    err[6] = e1_weight * (e1_rest - q[2])
    _spd_solve_inplace(_damped_gram(jac, damping_sq), err)
    out = q.copy()
    for j in range(7):
        s = 0.0
        for i in range(7):
            s += jac[i, j] * err[i]
        out[j] += s
    return out


@_jit
def limited_step(start, q, velocity_limits, dt, q_min, q_max):
    """start + (q − start), scaled as a whole so that no joint passes its speed limit (rad/s) in dt s, then held
    inside [q_min, q_max]: a new (7,) array."""
    ratio = 0.0
    for j in range(7):
        ratio = max(ratio, abs(q[j] - start[j]) / (velocity_limits[j] * dt))
    divisor = ratio if ratio > 1.0 else 1.0
    out = np.empty(7)
    for j in range(7):
        out[j] = min(max(start[j] + (q[j] - start[j]) / divisor, q_min[j]), q_max[j])
    return out


@_jit
def joint_command_into(ctrl, act0, q_set, q_prev, qd_prev, dt, kv, kp, mass_full, dof0):
    """ctrl[act0 .. +7] = q_set + (kv q̇_d + M q̈_d) / kp, the joint impedance's position input with the feed-forward
    of the set-point's velocity and acceleration (finite differences over dt s from q_prev and qd_prev; M the arm's
    block of MuJoCo's full (nv, nv) mass matrix): τ = kp (q_d − q) + kv (q̇_d − q̇) + M q̈_d. Returns q̇_d, new."""
    qd_set = np.empty(7)
    qdd_set = np.empty(7)
    for j in range(7):
        qd_set[j] = (q_set[j] - q_prev[j]) / dt
        qdd_set[j] = (qd_set[j] - qd_prev[j]) / dt
    for i in range(7):
        inertial = 0.0
        for j in range(7):
            inertial += mass_full[dof0 + i, dof0 + j] * qdd_set[j]
        ctrl[act0 + i] = q_set[i] + (kv[i] * qd_set[i] + inertial) / kp[i]
    return qd_set


def warm_up() -> float:
    """Load every kernel for the argument types the arm and the IK pass (compiling them on a machine's first run, a
    few seconds; after that ~1 s a process, from the cache), so that a timed loop does not pay it. Returns wall s."""
    import time

    start = time.perf_counter()
    zeros7, nv_square = np.zeros(7), np.eye(9)
    pose, jac_rows = np.eye(4), np.zeros((3, 9))
    xpos, xmat = np.zeros(3), np.eye(3).ravel()
    observe_step(np.zeros((5, 7)), np.zeros((7, 7)), nv_square, 0, np.zeros(9), np.zeros(9), 0, np.zeros(9), zeros7,
                 zeros7, np.zeros(9), zeros7, 0.002, 60.0, 0.1)
    impedance_torque_into(np.zeros(9), 0, xpos, xmat, pose, jac_rows, jac_rows, 0, np.zeros(9), np.zeros(9), 0,
                          np.ones(6), np.ones(6), -np.ones(7), np.ones(7), zeros7, 1e-6)
    ik_iteration(zeros7, xpos, xmat, pose, jac_rows, jac_rows, 0, 0.3, 0.0, 4e-4)
    limited_step(zeros7, zeros7, np.ones(7), 0.01, -np.ones(7), np.ones(7))
    joint_command_into(np.zeros(9), 0, zeros7, zeros7, zeros7, 0.01, np.ones(7), np.ones(7), nv_square, 0)
    return time.perf_counter() - start
