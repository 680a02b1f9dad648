"""Fake arms for the force calibration's tests (trial/force_calibration.py): a tool on a plate along world +x (the
tool axis) through a Cartesian spring K and a pad k in series, and a stack whose estimate reads
F_est = soft_deadband(gain F, t) on f_z (F_n = -f_z)."""

from __future__ import annotations

import numpy as np

from wiper_sim.robot.interfaces import CartesianSpring


def soft_deadband(value: float, threshold: float) -> float:
    return float(np.sign(value) * max(0.0, abs(value) - threshold))


def tool_pose(x: float) -> np.ndarray:
    """A wiper pose at world x (m) whose tool z points along world +x, into the plate."""
    pose = np.eye(4)
    pose[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]
    pose[0, 3] = x
    return pose


class SpringArm:
    """The controller's own spring K: at rest the tool sits where K (x_set − x) = k_pad · (x − plate). It says
    nothing about its spring (the default: the controller's)."""

    def __init__(self, k_arm=1500.0, k_pad=2000.0, plate_x=0.0, gain=0.6, threshold=2.0):
        self.k_arm, self.k_pad, self.plate_x, self.gain, self.threshold = k_arm, k_pad, plate_x, gain, threshold
        self.set_point = tool_pose(plate_x - 0.01)
        self.servos = 0

    def force(self) -> float:
        """The true contact force (N): K k / (K + k) times how far the set-point lies past the plate."""
        return max(0.0, self.set_point[0, 3] - self.plate_x) * self.k_arm * self.k_pad / (self.k_arm + self.k_pad)

    def _x(self) -> float:
        f = self.force()
        return self.plate_x + f / self.k_pad if f > 0 else self.set_point[0, 3]

    def servo(self, world_T_tcp, duration_s, tcp="flange"):
        self.set_point = np.array(world_T_tcp, float)
        self.servos += 1

    def tool_pose(self, tcp="flange"):
        pose = self.set_point.copy()
        pose[0, 3] = self._x()
        return pose

    def estimate_n(self) -> float:
        return soft_deadband(self.gain * self.force(), self.threshold)

    def wrench(self, tcp="wiper"):
        return np.array([0.0, 0.0, -self.estimate_n(), 0.0, 0.0, 0.0])


class EmulatedSpringArm(SpringArm):
    """A stiff position-controlled arm with a host admittance (lbr_fri_ros2 on a POSITION_CONTROL session): it
    streams x_cmd = x_set − F_est / K, so at rest K (x_set − x) is the estimate itself, whatever the true force."""

    cartesian_spring = CartesianSpring.WRENCH_ESTIMATE

    def _penetration_m(self) -> float:
        """p = x − plate ≥ 0 solving x = x_set − F_est(k p) / K (closed form for the soft deadband)."""
        d = self.set_point[0, 3] - self.plate_x
        if d <= 0.0:
            return 0.0
        if self.gain * self.k_pad * d <= self.threshold:  # inside the deadband: the spring does not yield
            return d
        return (d + self.threshold / self.k_arm) / (1.0 + self.gain * self.k_pad / self.k_arm)

    def force(self) -> float:
        return self.k_pad * self._penetration_m()

    def _x(self) -> float:
        d = self.set_point[0, 3] - self.plate_x
        return self.plate_x + self._penetration_m() if d > 0 else self.set_point[0, 3]
