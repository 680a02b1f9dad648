"""The twin's arm driven through a recorded run's arm commands in the run's control modes (the twin replay).

In joint impedance (position) control the arm follows the recorded joint angles; in the phases where the run used
its Cartesian impedance mode (a recorded set_control_mode with its stiffness), the recorded Cartesian set-points
go through the twin's own Cartesian impedance law (SimArm.servo), so the contact is re-enacted as it was made."""

from __future__ import annotations

import numpy as np

from wiper_sim.robot.interfaces import CartesianStiffness, ControlMode


class JointReplayer:
    """Drives a SimArm through recorded joint angles with the arm's own joint command (`SimArm.servo_joints`: the
    set-point through the position actuators with its velocity and acceleration feed-forward), one control tick at a
    time.

    `set_control_mode` switches to the recorded mode: in Cartesian impedance, `servo` hands the recorded set-point
    to SimArm.servo (the arm's impedance law, every physics step) and `hold` lets the law hold its target; back in
    joint impedance, the joint set-point restarts from where the arm is (`SimArm.restart_joint_set_point`)."""

    def __init__(self, arm, q_start: np.ndarray):
        self.arm = arm
        self.world = arm.world
        arm.set_control_mode(ControlMode.JOINT_IMPEDANCE)
        arm.reset_to(np.asarray(q_start, float))
        self.q = np.asarray(q_start, float).copy()
        self.mode = ControlMode.JOINT_IMPEDANCE

    def go(self, q_target: np.ndarray, duration_s: float) -> None:
        """From the last set-point to `q_target` (rad), linearly over `duration_s` (at least one tick)."""
        dt = self.world.control_dt
        ticks = max(1, int(round(duration_s / dt)))
        start = self.q
        for k in range(1, ticks + 1):
            self.arm.servo_joints(start + (q_target - start) * (k / ticks), dt)
        self.q = np.asarray(q_target, float).copy()

    def hold(self, duration_s: float) -> None:
        """Hold the last set-point for `duration_s` (in Cartesian impedance: the impedance law's target)."""
        ticks = max(0, int(round(duration_s / self.world.control_dt)))
        for _ in range(ticks):
            if self.impedance:
                self.world.tick()
            else:
                self.arm.servo_joints(self.q, self.world.control_dt)

    @property
    def impedance(self) -> bool:
        return self.mode == ControlMode.CARTESIAN_IMPEDANCE

    def set_control_mode(self, mode: str | ControlMode, stiffness: dict | None = None) -> None:
        """The recorded set_control_mode (`stiffness` as recorded: CartesianStiffness's fields, or None)."""
        mode = ControlMode(mode)
        self.arm.set_control_mode(mode, None if stiffness is None else CartesianStiffness(
            **{k: tuple(v) if isinstance(v, (list, tuple, np.ndarray)) else v for k, v in stiffness.items()}))
        if mode != ControlMode.CARTESIAN_IMPEDANCE:  # the joint set-point restarts where the arm is
            self.arm.restart_joint_set_point()
            self.q = self.arm.q_set.copy()
        self.mode = mode

    def servo(self, world_T_tcp: np.ndarray, duration_s: float, tcp: str) -> None:
        """A recorded Cartesian set-point (the arm's frame) through the Cartesian impedance law."""
        self.arm.servo(np.asarray(world_T_tcp, float).reshape(4, 4), duration_s, tcp)

    def stop(self) -> None:
        """A recorded stop: the impedance law holds where the arm is (joint control holds its set-point)."""
        if self.impedance:
            self.arm.stop()
