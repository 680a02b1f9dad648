"""Force sensing and the contact-force band, as on the iiwa.

The iiwa measures joint torques on all seven joints. Its controller subtracts the torques its dynamic model
expects and reports the rest as the external joint torques; the Cartesian wrench follows through the Jacobian:
f = pinv_damped(Jᵀ) · τ_ext. This module holds that chain as plain numpy:

- `MomentumObserver`: external joint torques from measured torques and a rigid-body model (M, bias forces),
  without joint accelerations (De Luca's generalised-momentum observer). Its gain is a first-order low-pass.
  The twin's arm runs it, with the low-pass below, compiled into one call a physics step
  (sim/step_kernels.observe_step); this is the readable form that one is tested against.
- `wrench_from_joint_torques`: the damped pseudo-inverse of Jᵀ.
- `WrenchFilter`: the deadband and low-pass the robot applies before publishing.
- `BandRegulator`: the paper's regulation of F_n = −f_z into [3, 8] N by moving the tool along its axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wiper_sim.linalg import solve


class MomentumObserver:
    """τ_ext from p = M q̇:  r = K_O (p − p₀ − ∫(τ_m + τ_passive − bias + Ṁ q̇ + r) dt).

    `bias` is the Coriolis, centrifugal and gravity torque (MuJoCo's qfrc_bias); `tau_passive` is joint
    damping and friction (−D q̇). The residual r tracks τ_ext with the time constant 1 / gain_per_s.
    """

    def __init__(self, n_joints: int, gain_per_s: float = 60.0):
        self.gain = float(gain_per_s)
        self.residual = np.zeros(n_joints)
        self._integral = np.zeros(n_joints)
        self._p0: np.ndarray | None = None
        self._mass_prev: np.ndarray | None = None

    def reset(self) -> None:
        self.residual[:] = 0.0
        self._integral[:] = 0.0
        self._p0 = None
        self._mass_prev = None

    def update(self, mass: np.ndarray, qvel: np.ndarray, tau_measured: np.ndarray,
               bias: np.ndarray, tau_passive: np.ndarray, dt: float) -> np.ndarray:
        # ndarray.dot rather than @ (the same BLAS product, the same bits, less dispatch: this runs every step).
        momentum = mass.dot(qvel)
        if self._p0 is None:
            self._p0 = momentum
            self._mass_prev = mass.copy()
            return self.residual
        mass_dot = (mass - self._mass_prev) / dt
        self._mass_prev = mass.copy()
        self._integral += (tau_measured + tau_passive - bias + mass_dot.dot(qvel) + self.residual) * dt
        self.residual = self.gain * (momentum - self._p0 - self._integral)
        return self.residual


_IDENTITY6 = np.eye(6)  # made once: the estimated wrench is solved every control tick of the wipe
_IDENTITY6.setflags(write=False)


def wrench_from_joint_torques(jacobian: np.ndarray, tau_ext: np.ndarray, damping: float = 0.2) -> np.ndarray:
    """The wrench (fx, fy, fz, tx, ty, tz) at the Jacobian's point that explains τ_ext = Jᵀ w, least squares.

    `jacobian` is 6×n (linear rows first) in the frame the wrench is wanted in; `damping` regularises
    near singularities as lbr_fri_ros2_stack does (0.2)."""
    jt = jacobian.T
    # pinv_damped(Jᵀ) = (J Jᵀ + λ² I)⁻¹ J
    return solve(jacobian @ jt + damping**2 * _IDENTITY6, jacobian @ tau_ext)


@dataclass
class WrenchFilter:
    """First-order low-pass (cut-off in Hz) then a deadband (components below it read 0, others pass)."""

    cutoff_hz: float = 10.0
    deadband_n: float = 0.0
    deadband_nm: float = 0.0
    state: np.ndarray | None = field(default=None, repr=False)

    def reset(self) -> None:
        self.state = None

    def update(self, wrench: np.ndarray, dt: float) -> np.ndarray:
        if self.state is None:
            self.state = np.array(wrench, dtype=float)
        else:
            self.state = self.state + self._alpha(dt) * (wrench - self.state)
        if self.deadband_n <= 0.0 and self.deadband_nm <= 0.0:
            return self.state.copy()  # |x| < 0 holds for no x: without a deadband nothing to zero
        out = self.state.copy()
        if self.deadband_n > 0.0:
            out[:3][np.abs(out[:3]) < self.deadband_n] = 0.0
        if self.deadband_nm > 0.0:
            out[3:][np.abs(out[3:]) < self.deadband_nm] = 0.0
        return out

    def _alpha(self, dt: float) -> float:
        """The low-pass's step gain for a step of `dt` s (kept for the last dt and cut-off: every physics step asks)."""
        key = self.__dict__.get("_alpha_key")
        if key is None or key[0] != dt or key[1] != self.cutoff_hz:
            key = self._alpha_key = (dt, self.cutoff_hz, 1.0 - np.exp(-2.0 * np.pi * self.cutoff_hz * dt))
        return key[2]


@dataclass
class BandRegulator:
    """Keep F_n in [min_n, max_n] by moving the tool along its approach axis.

    The paper regulates within thresholds rather than tracking a set-point: inside the inner part of the band
    the tool holds its depth; near or outside an edge it moves toward the band's middle at a speed that grows
    with the error (mm/s per N), limited to `max_speed_mm_s`. Returns the depth change (mm, + presses in).
    """

    min_n: float = 3.0
    max_n: float = 8.0
    gain_mm_s_per_n: float = 3.0
    max_speed_mm_s: float = 15.0
    hold_fraction: float = 0.3  # the inner part of the band (as a fraction of its half width) where depth holds

    def __post_init__(self):
        if not self.min_n < self.max_n:
            raise ValueError(f"band: min_n = {self.min_n} N must be below max_n = {self.max_n} N")

    @property
    def middle_n(self) -> float:
        return 0.5 * (self.min_n + self.max_n)

    def depth_step_mm(self, normal_force_n: float, dt: float) -> float:
        error = self.middle_n - normal_force_n
        hold = self.hold_fraction * 0.5 * (self.max_n - self.min_n)
        if abs(error) <= hold:
            return 0.0
        speed = np.clip(self.gain_mm_s_per_n * (error - np.sign(error) * hold), -self.max_speed_mm_s,
                        self.max_speed_mm_s)
        return float(speed * dt)

    def in_band(self, normal_force_n: float) -> bool:
        return self.min_n <= normal_force_n <= self.max_n
