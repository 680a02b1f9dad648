"""Differential inverse kinematics of the arm: damped least squares on a site, with joint and speed limits.

Each control tick moves the joint set-point a bounded step toward the Cartesian set-point (the way an iiwa's
Cartesian servo maps poses to joints), with a weak pull toward a rest posture in the Jacobian's null space so
the redundant seventh joint does not wander. Works on its own MjData so it never disturbs the physics.
"""

from __future__ import annotations

import mujoco
import numpy as np

from wiper_sim.geometry import identity4, pose_error
from wiper_sim.sim import native_steps
from wiper_sim.sim.indexing import as_slice
from wiper_sim.sim.step_kernels import ik_iteration, limited_step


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
        if not isinstance(as_slice(self.dof_adr), slice):
            raise ValueError(f"DifferentialIK: the arm's dofs {self.dof_adr.tolist()} are not consecutive in the model "
                             "(the compiled step reads them as one block)")
        self._dof0 = int(self.dof_adr[0])
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        # Keep a safety margin from the hard limits, as the iiwa's software limits do.
        self.margin = np.deg2rad(2.0)
        # The bounds a set-point keeps (the margin inside the hard limits), for the servo step and the full solve.
        self._q_min = self.lower + self.margin
        self._q_max = self.upper - self.margin
        # The weight of the elbow-angle task row (joint A3): rad of A3 per metre of tool error, roughly.
        self.e1_weight = 0.3
        # The servo step's MuJoCo calls and arithmetic in one compiled call where MuJoCo can be called from there.
        self._native = native_steps.library_loaded() and isinstance(self._qpos_rows, slice)

    def _move_to(self, qpos_arm: np.ndarray) -> None:
        """This IK's own MjData to the arm's joint angles `qpos_arm` (rad): its kinematics (site poses) computed."""
        self.data.qpos[self._qpos_rows] = qpos_arm
        mujoco.mj_kinematics(self.model, self.data)

    def _jacobian_rows(self, site_id: int) -> None:
        """MuJoCo's (3, nv) translational and rotational Jacobian rows of the site into _jacp, _jacr, at the
        configuration of the last `_move_to`."""
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, site_id)

    def site_pose(self, qpos_arm: np.ndarray, site_id: int) -> np.ndarray:
        self._move_to(qpos_arm)
        pose = identity4()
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
        self._jacobian_rows(site_id)
        out[:3] = self._jacp[:, self.dof_adr]
        out[3:6] = self._jacr[:, self.dof_adr]

    def step(self, qpos_arm: np.ndarray, world_T_target: np.ndarray, site_id: int, dt: float,
             iterations: int = 2) -> np.ndarray:
        """The joint set-point after one control tick of length dt toward the target site pose.

        The redundancy is held as KUKA's controller holds it on Cartesian motions: the elbow angle E1 (the
        position of joint A3) is a seventh task, kept at `rest[2]`, so a long arc does not swivel the elbow.
        MuJoCo's kinematics and Jacobian here, each iteration's damped least squares compiled (sim/step_kernels.py)."""
        start = np.array(qpos_arm, dtype=float)
        q = start
        data = self.data
        target = np.ascontiguousarray(world_T_target, dtype=float)
        if self._native:  # the same calls in the same order (sim/native_steps.py), without the Python between
            return native_steps.ik_servo_step(*self._native_arguments(), start, site_id, target, iterations, dt)
        for _ in range(iterations):
            self._move_to(q)
            self._jacobian_rows(site_id)
            q = ik_iteration(q, data.site_xpos[site_id], data.site_xmat[site_id], target, self._jacp, self._jacr,
                             self._dof0, self.e1_weight, self.rest[2], self.damping**2)
        # The whole step scaled (keeping its direction) so that no joint exceeds its speed limit, then held inside
        # the software limits.
        return limited_step(start, q, self.velocity_limits, dt, self._q_min, self._q_max)

    def _native_arguments(self) -> tuple:
        """ik_servo_step's arguments that stay while the settings do (made again when one of them changes)."""
        key = (self.e1_weight, self.rest[2], self.damping)
        cached = getattr(self, "_native_args", None)
        if cached is None or cached[0] != key:
            data = self.data
            cached = self._native_args = (key, (
                self.model._address, data._address, data.qpos, self._qpos_rows.start, data.site_xpos, data.site_xmat,
                self._jacp, self._jacr, self._dof0, self.e1_weight, self.rest[2], self.damping**2,
                self.velocity_limits, self._q_min, self._q_max))
        return cached[1]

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
