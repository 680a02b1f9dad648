"""The estimated wrench as a robot stack publishes it (config/force_profiles.py), from the external joint torques.

`StackWrench.at_tcp` turns τ_ext (already low-passed, sim/arm.py) into the wrench on the tool at a TCP, in the
TCP's axes, the way `force.profile` says the stack does:

- estimate_point = tcp (twin, iiwa_stack): f = pinv_damped(Jᵀ)·τ_ext with J the TCP's Jacobian, rotated into the
  TCP's axes, then the deadband per component;
- estimate_point = flange (lbr_fri_ros2, ft_estimator.cpp): J the flange's Jacobian in the robot base's axes
  (`iiwa_link_0`, KDL's chain root), the deadband per component in those axes, the result rotated into the flange's
  axes, then moved to the TCP as a rigid-body wrench (what the hardware adapter does, hardware/arm_frames.py).

The deadband: `hard` zeroes the components below it and passes the rest; `soft` also subtracts it from those above
(|f| > t gives sign(f)(|f| − t)), as lbr_fri_ros2's estimator does.
"""

from __future__ import annotations

import numpy as np

from wiper_sim.geometry import cross3
from wiper_sim.robot.force import wrench_from_joint_torques

BASE_BODY = "iiwa_link_0"
FLANGE_SITE = "flange"


def deadband(values: np.ndarray, threshold: float, soft: bool) -> np.ndarray:
    """Per component: 0 where |v| < threshold; else v (hard) or sign(v)(|v| − threshold) (soft)."""
    values = np.asarray(values, dtype=float)
    if threshold <= 0.0:
        return values.copy()
    inside = np.abs(values) < threshold
    out = values - np.sign(values) * threshold if soft else values.copy()
    out[inside] = 0.0
    return out


def move_wrench(wrench_a: np.ndarray, a_T_b: np.ndarray) -> np.ndarray:
    """A wrench at frame a's origin in a's axes, expressed at frame b's origin in b's axes (rigid body)."""
    r, p = a_T_b[:3, :3], a_T_b[:3, 3]
    force_a, torque_a = wrench_a[:3], wrench_a[3:]
    return np.concatenate([r.T @ force_a, r.T @ (torque_a - cross3(p, force_a))])


class StackWrench:
    """The profile's estimate for a SimArm (its model, data, Jacobians and site poses)."""

    def __init__(self, arm, force):
        self.arm = arm
        self.damping = float(force.pinv_damping)
        self.deadband_n = float(force.deadband_n)
        self.deadband_nm = float(force.deadband_nm)
        self.soft = force.deadband_form == "soft"
        self.at_flange = force.estimate_point == "flange"
        model = arm.world.model
        self.base_body = model.body(BASE_BODY).id
        self.flange_site = model.site(FLANGE_SITE).id

    def _deadband(self, wrench: np.ndarray) -> np.ndarray:
        return np.concatenate([deadband(wrench[:3], self.deadband_n, self.soft),
                               deadband(wrench[3:], self.deadband_nm, self.soft)])

    def at_tcp(self, site: int, tau_ext: np.ndarray) -> np.ndarray:
        """(f N, torque N·m about the tcp) on the tool, in the tcp site's axes."""
        arm, data = self.arm, self.arm.world.data
        if not self.at_flange:
            world = wrench_from_joint_torques(arm._site_jacobian(site), tau_ext, self.damping)
            rotation = data.site_xmat[site].reshape(3, 3)
            return self._deadband(np.concatenate([rotation.T @ world[:3], rotation.T @ world[3:]]))
        world = wrench_from_joint_torques(arm._site_jacobian(self.flange_site), tau_ext, self.damping)
        base_r = data.xmat[self.base_body].reshape(3, 3)
        in_base = self._deadband(np.concatenate([base_r.T @ world[:3], base_r.T @ world[3:]]))
        flange = arm.tool_pose_site(self.flange_site)
        base_r_flange = base_r.T @ flange[:3, :3]
        in_flange = np.concatenate([base_r_flange.T @ in_base[:3], base_r_flange.T @ in_base[3:]])
        if site == self.flange_site:
            return in_flange
        flange_T_tcp = np.linalg.solve(flange, arm.tool_pose_site(site))
        return move_wrench(in_flange, flange_T_tcp)
