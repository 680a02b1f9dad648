"""Differential inverse kinematics of the arm: damped least squares on a site, with joint and speed limits.

Each control tick moves the joint set-point a bounded step toward the Cartesian set-point (the way an iiwa's
Cartesian servo maps poses to joints), with a weak pull toward a rest posture in the Jacobian's null space so
the redundant seventh joint does not wander. Works on its own MjData so it never disturbs the physics.
"""

from __future__ import annotations

import mujoco
import numpy as np

from wiper_sim.geometry import pose_error
from wiper_sim.linalg import solve
from wiper_sim.sim.indexing import as_slice


class DifferentialIK:
    def __init__(self, model: mujoco.MjModel, joint_ids: np.ndarray, velocity_limits_rad_s: np.ndarray,
                 damping: float = 0.02, posture_gain: float = 20.0, rest_qpos: np.ndarray | None = None):
        self.model = model
        self.data = mujoco.MjData(model)
        self.qpos_adr = model.jnt_qposadr[joint_ids]
        self.dof_adr = model.jnt_dofadr[joint_ids]
        self.lower = model.jnt_range[joint_ids, 0]
        self.upper = model.jnt_range[joint_ids, 1]
        self.velocity_limits = np.asarray(velocity_limits_rad_s, dtype=float)
        self.damping = damping
        self.posture_gain = posture_gain
        self.rest = np.zeros(len(joint_ids)) if rest_qpos is None else np.asarray(rest_qpos, dtype=float)
        # The arm's qpos rows as a slice where they are contiguous (they are in the cell): no fancy-index copy.
        self._qpos_rows = as_slice(self.qpos_adr)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        # Keep a safety margin from the hard limits, as the iiwa's software limits do.
        self.margin = np.deg2rad(2.0)
        # The bounds a set-point keeps (the margin inside the hard limits), for the servo step and the full solve.
        self._q_min = self.lower + self.margin
        self._q_max = self.upper - self.margin
        # The elbow-angle task row (joint A3) and its weight (rad of A3 per metre of tool error, roughly).
        self.e1_weight = 0.3
        self._e1_row = np.zeros((1, len(joint_ids)))
        self._e1_row[0, 2] = self.e1_weight
        self._damping7 = self.damping**2 * np.eye(7)  # the augmented solve's damping, made once

    def site_pose(self, qpos_arm: np.ndarray, site_id: int) -> np.ndarray:
        self.data.qpos[self._qpos_rows] = qpos_arm
        mujoco.mj_kinematics(self.model, self.data)
        pose = np.eye(4)
        pose[:3, :3] = self.data.site_xmat[site_id].reshape(3, 3)
        pose[:3, 3] = self.data.site_xpos[site_id]
        return pose

    def site_jacobian(self, site_id: int) -> np.ndarray:
        """6×7 world-frame Jacobian of the site at the configuration of the last `site_pose` call."""
        # Column-major on purpose (as np.vstack of the index-array reads laid it out): BLAS sums the products of a
        # column-major and a row-major Jacobian in different orders (the last bits of a trial).
        jac = np.empty((6, 7), order="F")
        self._fill_site_jacobian(site_id, jac)
        return jac

    def _fill_site_jacobian(self, site_id: int, out: np.ndarray) -> None:
        """The site's Jacobian (linear rows, then angular) into the first six rows of `out`."""
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, site_id)
        out[:3] = self._jacp[:, self.dof_adr]
        out[3:6] = self._jacr[:, self.dof_adr]

    def step(self, qpos_arm: np.ndarray, world_T_target: np.ndarray, site_id: int, dt: float,
             iterations: int = 2) -> np.ndarray:
        """The joint set-point after one control tick of length dt toward the target site pose.

        The redundancy is held as KUKA's controller holds it on Cartesian motions: the elbow angle E1 (the
        position of joint A3) is a seventh task, kept at `rest[2]`, so a long arc does not swivel the elbow."""
        q = np.array(qpos_arm, dtype=float)
        start = q.copy()
        # The augmented Jacobian (the site's 6 rows, then the elbow row), column-major as np.vstack of the
        # column-major Jacobian laid it out (BLAS's sums follow the layout: the same layout, the same bits).
        jac_aug = np.empty((7, 7), order="F")
        jac_aug[6] = self._e1_row[0]
        err_aug = np.empty(7)
        for _ in range(iterations):
            err_aug[:6] = pose_error(self.site_pose(q, site_id), world_T_target)
            err_aug[6] = self.e1_weight * (self.rest[2] - q[2])
            self._fill_site_jacobian(site_id, jac_aug)
            # ndarray.dot rather than @ and the linalg gufunc: the same BLAS and LAPACK calls, less Python.
            jac_aug_t = jac_aug.T
            dq = jac_aug_t.dot(solve(jac_aug.dot(jac_aug_t) + self._damping7, err_aug))
            q = q + dq
        # Scale the whole step (keeping its direction) so that no joint exceeds its speed limit.
        step = q - start
        ratio = (np.abs(step) / (self.velocity_limits * dt)).max()
        if ratio > 1.0:
            step /= ratio
        # np.clip's values, without its wrapper's cost (this runs every control tick)
        return np.minimum(np.maximum(start + step, self._q_min), self._q_max)

    def solve(self, qpos_init: np.ndarray, world_T_target: np.ndarray, site_id: int,
              tolerance_m: float = 1e-5, max_iterations: int = 300) -> tuple[np.ndarray, float]:
        """A full IK solve (no speed limit) for planning start poses; returns (q, final position error m)."""
        q = np.array(qpos_init, dtype=float)
        err_norm = np.inf
        for _ in range(max_iterations):
            error = pose_error(self.site_pose(q, site_id), world_T_target)
            err_norm = float(np.linalg.norm(error[:3]) + 0.1 * np.linalg.norm(error[3:]))
            if err_norm < tolerance_m:
                break
            jac = self.site_jacobian(site_id)
            jjt = jac @ jac.T + self.damping**2 * np.eye(6)
            dq = jac.T @ np.linalg.solve(jjt, error)
            null = np.eye(len(q)) - jac.T @ np.linalg.solve(jjt, jac)
            # The posture pull fades near the solution so that the damped projection cannot hold it off.
            dq += null @ (0.2 * min(1.0, err_norm / 0.01) * (self.rest - q))
            q = np.clip(q + np.clip(dq, -0.2, 0.2), self._q_min, self._q_max)
        return q, err_norm
