"""The twin's arm driven through recorded joint angles (the twin replay of a recorded run)."""

from __future__ import annotations

import mujoco
import numpy as np

from wiper_sim.robot.interfaces import ControlMode


class JointReplayer:
    """Drives a SimArm through recorded joint angles, through its public joint set-point (`q_set`, the position
    actuators `act_ids`) with a velocity feed-forward, one control tick (`world.tick()`) at a time.

    The twin's arm stays in joint position control all along (the recorded run's Cartesian impedance is not
    re-enacted: its effect is in the recorded joint angles)."""

    def __init__(self, arm, q_start: np.ndarray):
        self.arm = arm
        self.world = arm.world
        arm.set_control_mode(ControlMode.JOINT_IMPEDANCE)
        arm.reset_to(np.asarray(q_start, float))
        self.q = np.asarray(q_start, float).copy()
        self.qd = np.zeros_like(self.q)
        self._mass = np.zeros((self.world.model.nv, self.world.model.nv))

    def _arm_mass(self) -> np.ndarray:
        mujoco.mj_fullM(self.world.model, self.world.data, self._mass)
        dof = self.arm.dof_adr
        return self._mass[np.ix_(dof, dof)]

    def _command(self, q_set: np.ndarray, dt: float) -> None:
        """One tick toward `q_set`: τ = kp (q_d − q) + kv (q̇_d − q̇) + M q̈_d through the position actuators."""
        qd = (q_set - self.arm.q_set) / dt
        qdd = (qd - self.qd) / dt
        self.qd = qd
        feed_forward = self.arm.joint_kv * qd + self._arm_mass() @ qdd
        self.arm.q_set = q_set
        self.world.data.ctrl[self.arm.act_ids] = q_set + feed_forward / self.arm.joint_kp
        self.world.tick()

    def go(self, q_target: np.ndarray, duration_s: float) -> None:
        """From the last set-point to `q_target` (rad), linearly over `duration_s` (at least one tick)."""
        dt = self.world.control_dt
        ticks = max(1, int(round(duration_s / dt)))
        start = self.q
        for k in range(1, ticks + 1):
            self._command(start + (q_target - start) * (k / ticks), dt)
        self.q = np.asarray(q_target, float).copy()

    def hold(self, duration_s: float) -> None:
        """Hold the last set-point for `duration_s`."""
        for _ in range(max(0, int(round(duration_s / self.world.control_dt)))):
            self._command(self.q.copy(), self.world.control_dt)
