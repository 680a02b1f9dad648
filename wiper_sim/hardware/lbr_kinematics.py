"""Kinematics of the LBR iiwa 14 as lbr_fri_ros2_stack describes it (numpy only): forward kinematics, the geometric
Jacobian and a damped least-squares inverse kinematics for the host-side Cartesian servo of `LbrFriRos2Arm`.

The chain is lbr_description's `urdf/iiwa14/iiwa14_description.urdf.xacro` (lbr-stack/lbr_fri_ros2_stack): link_0 ->
A1 ... A7 -> link_7 -> fixed joint_ee -> link_ee. Every joint origin has rpy 0; offsets in metres:

    A1 (0, 0, 0.1475) axis +z     A2 (0, -0.01, 0.2125) axis +y    A3 (0, 0.01, 0.228) axis +z
    A4 (0, 0.0105, 0.192) axis -y A5 (0, -0.0105, 0.2075) axis +z  A6 (0, -0.0707, 0.1925) axis +y
    A7 (0, 0.0707, 0.091) axis +z joint_ee (0, 0, 0.035)

so link_ee is the media flange, 1.306 m above link_0 when straight (0.36 + 0.42 + 0.4 + 0.126, the KUKA data sheet's
link lengths). Position limits ±170, ±120, ±170, ±120, ±170, ±120, ±175 deg; velocity limits 85, 85, 100, 75, 130,
135, 135 deg/s (the same file).
"""

from __future__ import annotations

import numpy as np

from wiper_sim.robot.joint_limits import POSITION_LIMITS_DEG

JOINT_NAMES = ("A1", "A2", "A3", "A4", "A5", "A6", "A7")
_ORIGINS_M = np.array([
    [0.0, 0.0, 0.1475], [0.0, -0.01, 0.2125], [0.0, 0.01, 0.228], [0.0, 0.0105, 0.192],
    [0.0, -0.0105, 0.2075], [0.0, -0.0707, 0.1925], [0.0, 0.0707, 0.091],
])
_AXES = np.array([[0, 0, 1], [0, 1, 0], [0, 0, 1], [0, -1, 0], [0, 0, 1], [0, 1, 0], [0, 0, 1]], dtype=float)
LINK7_T_EE_M = np.array([0.0, 0.0, 0.035])
POSITION_LIMITS_RAD = np.deg2rad(POSITION_LIMITS_DEG)
VELOCITY_LIMITS_RAD_PER_S = np.deg2rad([85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0])


class IKError(ValueError):
    """No joint solution reaches the target pose within the tolerance (out of reach or beyond the joint limits)."""


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * k @ k


def _joint_frames(q_rad) -> tuple[list[np.ndarray], np.ndarray]:
    """Each joint's frame in link_0 (before its own rotation) and link_0_T_link_ee."""
    q = np.asarray(q_rad, dtype=float)
    if q.shape != (7,) or not np.all(np.isfinite(q)):
        raise ValueError(f"need 7 finite joint angles (rad), got {q!r}")
    pose = np.eye(4)
    frames = []
    for origin, axis, angle in zip(_ORIGINS_M, _AXES, q):
        step = np.eye(4)
        step[:3, 3] = origin
        pose = pose @ step
        frames.append(pose.copy())
        turn = np.eye(4)
        turn[:3, :3] = _axis_rotation(axis, angle)
        pose = pose @ turn
    ee = np.eye(4)
    ee[:3, 3] = LINK7_T_EE_M
    return frames, pose @ ee


def forward_kinematics(q_rad) -> np.ndarray:
    """link_0_T_link_ee (the flange) of the joint angles A1..A7 (rad), metres."""
    return _joint_frames(q_rad)[1]


def jacobian(q_rad) -> np.ndarray:
    """6x7 geometric Jacobian of link_ee's origin in link_0 axes: rows (v, w)."""
    frames, ee = _joint_frames(q_rad)
    jac = np.zeros((6, 7))
    for i, (frame, axis) in enumerate(zip(frames, _AXES)):
        w = frame[:3, :3] @ axis
        jac[:3, i] = np.cross(w, ee[:3, 3] - frame[:3, 3])
        jac[3:, i] = w
    return jac


def rotation_error(r_target: np.ndarray, r_current: np.ndarray) -> np.ndarray:
    """Rotation vector (rad, base axes) that turns r_current into r_target."""
    r = r_target @ r_current.T
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    vee = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if angle < 1e-9:
        return vee / 2.0
    if np.pi - angle < 1e-6:
        w, v = np.linalg.eigh((r + r.T) / 2.0)
        return v[:, int(np.argmax(w))] * angle
    return vee / (2.0 * np.sin(angle)) * angle


def pose_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """(position error m, rotation error rad) of two 4x4 poses in the same frame."""
    return np.concatenate([target[:3, 3] - current[:3, 3], rotation_error(target[:3, :3], current[:3, :3])])


def inverse_kinematics(base_T_ee: np.ndarray, seed_rad, tolerance_m: float = 1e-6, tolerance_rad: float = 1e-5,
                       damping: float = 0.05, max_iterations: int = 200, limit_margin_rad: float = np.deg2rad(2.0),
                       ) -> np.ndarray:
    """Joint angles (rad) that put link_ee at `base_T_ee`, near `seed_rad` (damped least squares with a weak pull
    toward the seed in the null space, kept `limit_margin_rad` inside the position limits). Raises IKError."""
    target = np.asarray(base_T_ee, dtype=float)
    seed = np.asarray(seed_rad, dtype=float)
    q = seed.copy()
    lower, upper = -POSITION_LIMITS_RAD + limit_margin_rad, POSITION_LIMITS_RAD - limit_margin_rad
    error = pose_error(target, forward_kinematics(q))
    for _ in range(max_iterations):
        if np.linalg.norm(error[:3]) <= tolerance_m and np.linalg.norm(error[3:]) <= tolerance_rad:
            return q
        jac = jacobian(q)
        jjt = jac @ jac.T + damping**2 * np.eye(6)
        dq = jac.T @ np.linalg.solve(jjt, error)
        null = np.eye(7) - np.linalg.pinv(jac) @ jac
        dq += null @ (0.1 * (seed - q))
        step = float(np.max(np.abs(dq)))
        if step > 0.2:  # keep each iteration in the linear range
            dq *= 0.2 / step
        q = np.clip(q + dq, lower, upper)
        error = pose_error(target, forward_kinematics(q))
    raise IKError(f"no joint solution within {max_iterations} iterations: position error "
                  f"{np.linalg.norm(error[:3]) * 1000:.3f} mm, rotation error {np.rad2deg(np.linalg.norm(error[3:])):.3f}"
                  f" deg for link_0_T_link_ee position {np.round(target[:3, 3], 4).tolist()} m")
