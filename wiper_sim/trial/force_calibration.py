"""Calibrating the joint-torque force estimate against the Cartesian impedance's spring (force.calibrate_gain).

A stack whose estimate is biased (lbr_fri_ros2_stack: pinv damping 0.2 loses a share of f_z that depends on the
posture, and its soft 2 N deadband subtracts 2 N from what passes) would make the band regulator hold the wrong
force: it brings the *estimate* into the band. The robot can measure the contact force another way at rest: in its
Cartesian impedance mode the tool sits where the spring K (x_set − x) balances the contact, so along the estimated
normal n the plate pushes with F_spring = K · (x_set − x) · (−n), from the set-point the trial commanded and the
pose the arm reports, K the stiffness the trial set (on lbr_fri_ros2 the LBRServer's: it must match
wipe.cartesian_stiffness_n_per_m).

`CalibratedArm` wraps the wiping phase's arm (trial/wiping.py's _Wiper) where `force.calibrate_gain` is on. The
first time a wiper set-point gives an estimated F_n at or above `wipe.contact_threshold_n` (the approach's contact),
it holds that set-point, presses `press_depth_mm` deeper along the tool axis at the approach speed, holds, and comes
back; the mean estimate and spring force over the second half of each hold give the estimate's affine map
F_est = gain · F_n + offset_n, and `wrench("wiper")` reports f_z through its inverse from then on (the other
components as the stack gives them). Only what the robot measures goes in: its reported pose, the set-points it
was commanded, its wrench estimate.

A stated calibration (`force.estimate_gain`, `force.estimate_offset_n`, measured against a kitchen scale as in
docs/hardware.md section 1b) is used from the start instead, and nothing is fitted (no calibration press), whether
or not `force.calibrate_gain` is on. Where the arm's Cartesian spring is emulated from its own wrench estimate
(`cartesian_spring(arm)` is WRENCH_ESTIMATE: lbr_fri_ros2's host admittance), K (x_set − x) is that estimate again
and a fit would come out gain 1, offset 0 whatever the bias: with `force.calibrate_gain` on and no stated map the
trial is refused (`CalibrationRefused`, from `refuse_blind_calibration` at the trial's start) before it moves.
`record()` gives the map and its source ("stated" or "fitted") for the result record.
"""

from __future__ import annotations

from dataclasses import dataclass

import logging

import numpy as np

from wiper_sim.config.force_profiles import ESTIMATE_GAIN_RANGE, resolve_force
from wiper_sim.robot.interfaces import CartesianSpring, cartesian_spring
from wiper_sim.trial.active_vapor import TrialRefused

LOGGER = logging.getLogger(__name__)

CALIBRATION_HOLD_S = 0.6   # each hold; the mean is over its second half
MIN_SPRING_SPAN_N = 1.0    # the two holds' spring forces must differ by at least this
GAIN_RANGE = ESTIMATE_GAIN_RANGE  # a fitted gain outside it means the calibration failed
FITTED, STATED = "fitted", "stated"  # EstimateCalibration.source


class CalibrationError(RuntimeError):
    pass


class CalibrationRefused(CalibrationError, TrialRefused):
    """force.calibrate_gain on an arm whose Cartesian spring is made from the estimate, with no stated map."""


@dataclass(frozen=True)
class EstimateCalibration:
    """F_est = gain · F_n + offset_n for a positive estimate (identity: gain 1, offset 0)."""

    gain: float = 1.0
    offset_n: float = 0.0
    spring_n: tuple[float, float] | None = None    # the holds' spring forces (N)
    estimate_n: tuple[float, float] | None = None  # the holds' mean estimates (N)
    source: str = FITTED  # FITTED at the first contact, or STATED by force.estimate_gain / force.estimate_offset_n

    def normal_force_n(self, estimate_n: float) -> float:
        """The calibrated F_n (N) from the stack's estimate; an estimate of 0 (inside a deadband) stays 0."""
        if estimate_n > 0.0:
            return max(0.0, (estimate_n - self.offset_n) / self.gain)
        return estimate_n / self.gain

    def record(self) -> dict:
        return {"force_estimate_gain": self.gain, "force_estimate_offset_n": self.offset_n,
                "force_calibration_spring_n": list(self.spring_n) if self.spring_n else None,
                "force_calibration_estimate_n": list(self.estimate_n) if self.estimate_n else None,
                "force_calibration_source": self.source}


def stated_calibration(force) -> EstimateCalibration | None:
    """The calibration stated by force.estimate_gain and force.estimate_offset_n (the loader checks both or
    neither), or None where they are unset."""
    if force.estimate_gain is None or force.estimate_offset_n is None:
        return None
    return EstimateCalibration(gain=float(force.estimate_gain), offset_n=float(force.estimate_offset_n),
                               source=STATED)


def spring_force_n(arm, set_point: np.ndarray, stiffness_n_per_m: float) -> float:
    """K (x_set − x) along the set-point's tool axis: the impedance spring's push into the plate (N), from the
    commanded wiper pose and the one the arm reports."""
    reported = arm.tool_pose("wiper")[:3, 3]
    return float(stiffness_n_per_m * np.dot(set_point[:3, 3] - reported, set_point[:3, 2]))


class CalibratedArm:
    """An Arm whose wiper F_n goes through a stated calibration, or the one fitted at the first contact (see the
    module's doc)."""

    def __init__(self, arm, scenario, calibration: EstimateCalibration | None = None):
        self._arm = arm
        w = scenario.wipe
        self.stiffness_n_per_m = float(w.cartesian_stiffness_n_per_m)
        self.threshold_n = float(w.contact_threshold_n)
        self.press_m = w.press_depth_mm / 1000.0
        self.speed_m_s = w.approach_speed_mm_s / 1000.0
        self.dt = 1.0 / scenario.physics.control_rate_hz
        self.calibration = calibration  # None until fitted; a stated one from the start (nothing is fitted then)

    def __getattr__(self, name):
        return getattr(self._arm, name)

    def _raw_fn(self) -> float:
        return float(-self._arm.wrench("wiper")[2])

    def _hold(self, set_point: np.ndarray) -> tuple[float, float]:
        """Hold `set_point` CALIBRATION_HOLD_S; the mean (estimate, spring force) over the hold's second half."""
        n = max(2, int(round(CALIBRATION_HOLD_S / self.dt)))
        est, spring = [], []
        for k in range(n):
            self._arm.servo(set_point, self.dt, "wiper")
            if k >= n // 2:
                est.append(self._raw_fn())
                spring.append(spring_force_n(self._arm, set_point, self.stiffness_n_per_m))
        return float(np.mean(est)), float(np.mean(spring))

    def _ramp(self, start: np.ndarray, depth_m: float) -> np.ndarray:
        """Move the set-point from `start` to `depth_m` along start's tool axis at the approach speed."""
        n = max(1, int(np.ceil(abs(depth_m) / (self.speed_m_s * self.dt))))
        pose = start.copy()
        for k in range(1, n + 1):
            pose = start.copy()
            pose[:3, 3] = start[:3, 3] + start[:3, 2] * depth_m * k / n
            self._arm.servo(pose, self.dt, "wiper")
        return pose

    def calibrate(self, set_point: np.ndarray) -> EstimateCalibration:
        """Hold, press deeper, hold, come back to `set_point` (and hold there as long as one hold); fit the map."""
        e1, s1 = self._hold(set_point)
        deeper = self._ramp(set_point, self.press_m)
        e2, s2 = self._hold(deeper)
        self._ramp(deeper, -self.press_m)
        self._hold(set_point)
        if s2 - s1 < MIN_SPRING_SPAN_N:
            raise CalibrationError(f"force calibration: the spring force rose only {s2 - s1:.2f} N over the "
                                   f"{self.press_m * 1000:g} mm press ({s1:.2f} -> {s2:.2f} N); need "
                                   f">= {MIN_SPRING_SPAN_N:g} N (is the tool on the plate?)")
        gain = (e2 - e1) / (s2 - s1)
        if not GAIN_RANGE[0] <= gain <= GAIN_RANGE[1]:
            raise CalibrationError(f"force calibration: estimate gain {gain:.3f} outside {GAIN_RANGE} (estimates "
                                   f"{e1:.2f}, {e2:.2f} N at spring forces {s1:.2f}, {s2:.2f} N)")
        cal = EstimateCalibration(gain=float(gain), offset_n=float(e1 - gain * s1), spring_n=(s1, s2),
                                  estimate_n=(e1, e2))
        LOGGER.info("force calibration: F_est = %.3f F_n %+.2f N (spring %.2f, %.2f N; estimate %.2f, %.2f N)",
                    cal.gain, cal.offset_n, s1, s2, e1, e2)
        return cal

    def record(self) -> dict:
        """The map in use for the result record (its keys, None where no contact came to fit one)."""
        if self.calibration is not None:
            return self.calibration.record()
        return dict.fromkeys(EstimateCalibration().record())

    def servo(self, world_T_tcp: np.ndarray, duration_s: float, tcp: str = "flange") -> None:
        self._arm.servo(world_T_tcp, duration_s, tcp)
        if self.calibration is None and tcp == "wiper" and self._raw_fn() >= self.threshold_n:
            self.calibration = self.calibrate(np.array(world_T_tcp, dtype=float))

    def wrench(self, tcp: str = "wiper") -> np.ndarray:
        wrench = np.array(self._arm.wrench(tcp), dtype=float)
        if tcp == "wiper" and self.calibration is not None:
            wrench[2] = -self.calibration.normal_force_n(-wrench[2])
        return wrench


def refuse_blind_calibration(arm, scenario) -> None:
    """Raise CalibrationRefused where the wiping phase would fit its calibration against a spring emulated from the
    estimate itself (see the module's doc). The trial calls it before anything moves, so a real run is refused
    before it sprays and scans, not at the wiping phase."""
    force = resolve_force(scenario.force)
    if stated_calibration(force) is not None or not force.calibrate_gain:
        return
    if cartesian_spring(arm) is CartesianSpring.WRENCH_ESTIMATE:
        raise CalibrationRefused(
            "force.calibrate_gain is on, but this arm emulates its Cartesian impedance spring from its own wrench "
            "estimate (lbr_fri_ros2's host admittance on a POSITION_CONTROL or JOINT_IMPEDANCE_CONTROL FRI session): "
            "a fit against K (x_set - x) would come out gain 1, offset 0 whatever the estimate's bias, and the "
            "regulator would hold the estimate, not the force, in the band. Measure the estimate against a kitchen "
            "scale (docs/hardware.md, section 1b) and set force.estimate_gain and force.estimate_offset_n, run the "
            "session in CARTESIAN_IMPEDANCE_CONTROL, or set force.calibrate_gain=false to regulate on the raw "
            "estimate; refused before the arm moved")


def calibrated_arm(arm, scenario):
    """`arm` wrapped in a CalibratedArm with the stated calibration where force.estimate_gain/offset_n are set, or
    fitting one where scenario.force.calibrate_gain is on (resolved), else `arm` itself. Raises CalibrationRefused,
    before anything moves, where a fit would be against a spring emulated from the estimate (see the module's doc)."""
    refuse_blind_calibration(arm, scenario)
    force = resolve_force(scenario.force)
    stated = stated_calibration(force)
    if stated is not None:
        return CalibratedArm(arm, scenario, stated)
    if not force.calibrate_gain:
        return arm
    return CalibratedArm(arm, scenario)
