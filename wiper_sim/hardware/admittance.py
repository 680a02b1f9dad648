"""A Cartesian spring emulated on the host for an arm that only takes joint positions (numpy only).

When FRI runs POSITION_CONTROL (or JOINT_IMPEDANCE_CONTROL) and a trial asks for Cartesian impedance, `LbrFriRos2Arm`
keeps the trial's set-point `world_T_set` and streams, instead, the joint positions of

    world_T_cmd = world_T_set · set_T_cmd(offset),   offset = K⁻¹ · F_ext   (6-vector: m, rad; K diagonal)

where F_ext is the stack's estimated external wrench on the tool (force_torque_broadcaster, moved to the TCP and
turned into the set-point's axes) and K the asked CartesianStiffness. At rest the tool then sits where a spring
would hold it: F_ext = K (x − x_set), i.e. the tool pushes on the environment with F = K (x_set − x).

Dynamics, and why these numbers:
- The wrench goes through a first-order low-pass at `cutoff_hz` (default 1 Hz) before the spring. The stack's
  estimate arrives at ~100 Hz and is already low-passed at 10 Hz, so 1 Hz keeps a decade below it (its lag adds
  5.7° at 1 Hz). With the low-pass the emulated tool is a spring K with a damper D = K / (2π cutoff_hz) in parallel
  and no mass (CartesianStiffness.damping_ratio is not emulated).
- In contact the spring closes a loop through the environment: a contact of stiffness k_c in series gives the loop
  gain g = k_c / K. With the loop's dead time T (the 10 Hz estimate's ~16 ms, the 10 ms FRI period, rosbridge both
  ways, the joint position tracking: about 50 ms, LOOP_DELAY_S) the linearised loop g·ω_c/(s + ω_c)·e^(−sT) keeps
  its phase margin `phase_margin_rad(...)` above 45° at 1 Hz for g up to about 3.5 and goes unstable above about
  5.7. A contact stiffer than ~3 K wants a lower cutoff (roughly cutoff_hz < 1 / (8 g T) for large g).
- The offset's change is rate-limited (`max_speed_m_per_s`, `max_angular_speed_rad_per_s` per tick of the stream)
  and its size clamped (`max_offset_m`, `max_offset_rad`), so a wrong or spiking estimate moves the tool slowly and
  never far: an unstable contact ends in a bounded chatter that SafeArm's force limit stops, not in a runaway.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiper_sim.robot.interfaces import CartesianStiffness

LOOP_DELAY_S = 0.05  # the dead time budget of the host admittance loop on lbr_fri_ros2 over rosbridge (see above)


@dataclass(frozen=True)
class AdmittanceLimits:
    """The emulated spring's filter and limits (Hz, m/s, rad/s, m, rad)."""

    cutoff_hz: float = 1.0
    max_speed_m_per_s: float = 0.05
    max_angular_speed_rad_per_s: float = 0.5
    max_offset_m: float = 0.05
    max_offset_rad: float = 0.25

    def __post_init__(self):
        for name in ("cutoff_hz", "max_speed_m_per_s", "max_angular_speed_rad_per_s", "max_offset_m",
                     "max_offset_rad"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"AdmittanceLimits.{name} must be a positive number, got {value!r}")


def stiffness_diagonal(stiffness: CartesianStiffness) -> np.ndarray:
    """(kx, ky, kz N/m, krx, kry, krz N·m/rad) of a CartesianStiffness; ValueError unless all positive and finite."""
    k = np.array([*stiffness.translational_n_per_m, *stiffness.rotational_nm_per_rad], dtype=float)
    if k.shape != (6,) or not np.all(np.isfinite(k)) or not np.all(k > 0):
        raise ValueError(f"a spring needs 3 translational (N/m) and 3 rotational (N·m/rad) stiffnesses, all positive "
                         f"and finite, got {stiffness.translational_n_per_m} and {stiffness.rotational_nm_per_rad}")
    return k


def smoothing_factor(cutoff_hz: float, period_s: float) -> float:
    """The per-sample factor of a first-order low-pass at cutoff_hz sampled every period_s (exact for a step)."""
    return float(1.0 - np.exp(-2.0 * np.pi * cutoff_hz * period_s))


def low_pass(previous: np.ndarray, sample: np.ndarray, factor: float) -> np.ndarray:
    """One step of the first-order low-pass: previous + factor · (sample − previous)."""
    return previous + factor * (np.asarray(sample, dtype=float) - previous)


def spring_offset(wrench_set: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    """K⁻¹ · F: the offset (m, rad, set-point axes) at which the spring balances the external wrench (N, N·m)."""
    return np.asarray(wrench_set, dtype=float) / stiffness


def _clamp_norm(v: np.ndarray, limit: float) -> np.ndarray:
    norm = float(np.linalg.norm(v))
    return v * (limit / norm) if norm > limit else v


def clamp_offset(offset: np.ndarray, max_offset_m: float, max_offset_rad: float) -> np.ndarray:
    """The offset with its translation at most max_offset_m and its rotation vector at most max_offset_rad long."""
    return np.concatenate([_clamp_norm(offset[:3], max_offset_m), _clamp_norm(offset[3:], max_offset_rad)])


def step_limited(previous: np.ndarray, target: np.ndarray, max_step_m: float, max_step_rad: float) -> np.ndarray:
    """previous moved toward target by at most max_step_m in translation and max_step_rad in rotation."""
    return previous + clamp_offset(np.asarray(target, dtype=float) - previous, max_step_m, max_step_rad)


def offset_pose(offset: np.ndarray) -> np.ndarray:
    """set_T_cmd: the 4x4 pose of the offset (translation m, rotation vector rad) in the set-point's frame."""
    pose = np.eye(4)
    pose[:3, 3] = offset[:3]
    angle = float(np.linalg.norm(offset[3:]))
    if angle > 0.0:
        axis = offset[3:] / angle
        k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
        pose[:3, :3] = np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * k @ k
    return pose


def phase_margin_rad(cutoff_hz: float, stiffness_ratio: float, delay_s: float = LOOP_DELAY_S) -> float:
    """Phase margin of the linearised contact loop g·ω_c/(s + ω_c)·e^(−s·delay_s), g = k_contact / K (rad);
    π where the loop gain never reaches 1 (g ≤ 1), negative where the loop is unstable."""
    if stiffness_ratio <= 1.0:
        return float(np.pi)
    omega_c = 2.0 * np.pi * cutoff_hz
    crossover = omega_c * np.sqrt(stiffness_ratio**2 - 1.0)
    return float(np.pi - np.arctan(crossover / omega_c) - crossover * delay_s)


class Admittance:
    """The emulated spring's state between set-points: the filtered wrench and the offset, both in the set-point's
    axes. `update` once per streamed set-point; `reset` when the spring is switched off or the session drops."""

    def __init__(self, stiffness: CartesianStiffness, limits: AdmittanceLimits | None = None):
        self.stiffness = stiffness
        self.k = stiffness_diagonal(stiffness)
        self.limits = limits or AdmittanceLimits()
        self.wrench_filtered_set = np.zeros(6)
        self.offset_set = np.zeros(6)

    def reset(self) -> None:
        self.wrench_filtered_set = np.zeros(6)
        self.offset_set = np.zeros(6)

    def update(self, wrench_set: np.ndarray, period_s: float) -> np.ndarray:
        """The offset (m, rad, set-point axes) after one period with the external wrench `wrench_set`."""
        lim = self.limits
        self.wrench_filtered_set = low_pass(self.wrench_filtered_set, wrench_set,
                                            smoothing_factor(lim.cutoff_hz, period_s))
        target = clamp_offset(spring_offset(self.wrench_filtered_set, self.k), lim.max_offset_m, lim.max_offset_rad)
        self.offset_set = step_limited(self.offset_set, target, lim.max_speed_m_per_s * period_s,
                                       lim.max_angular_speed_rad_per_s * period_s)
        return self.offset_set.copy()
