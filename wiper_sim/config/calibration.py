"""What the cell's calibration reports state: the accuracy of each calibrated quantity, and the webcam's nominal
rolling-shutter readout (docs/reality.md, "What perception is told").

Perception never sees the trial's drawn errors (`reality.*`, truth only). It does know what a real lab knows: the
hand-eye and camera calibrations' stated accuracy, the arm's data-sheet accuracy, that the webcam's stamps are
unsynchronised, and the sensor's readout time from its data sheet. The grain-parallax estimator undoes the rolling
shutter with the nominal readout and adds each stated accuracy to its 1-sigma (perception/error_budget.py).

A key left unset (None) takes the value of the cell that `reality.profile` names: `ideal`, an exactly calibrated
global-shutter cell (all 0); `realistic`, the reports of the realistic cell, whose stated 1-sigmas are the spreads
its errors are drawn from (config/reality.py) and whose readout is the sensor's. Setting a `reality.*` key alone
(say, twice the hand-eye error) leaves the report as it was: the lab's calibration then understates its error, and
the estimate's stated 1-sigma says so by being too small.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from wiper_sim.config.fields import param
from wiper_sim.config.reality import profile_values

# The readout time's 1-sigma as a data sheet states it (rows x line time; the line time is given to a few per cent,
# the frame's vertical blanking adds some): 10 %.
READOUT_ERROR_PCT = 10.0


@dataclass
class CalibrationConfig:
    """The stated accuracy of the cell's calibration, as perception is told it (unset: the profile's cell)."""

    hand_eye_translation_mm: float | None = param(
        None, unit="mm", lo=0.0, hi=20.0, doc="hand-eye calibration's stated 1-sigma, translation, per axis")
    hand_eye_rotation_deg: float | None = param(
        None, unit="deg", lo=0.0, hi=10.0, doc="hand-eye calibration's stated 1-sigma, rotation, per axis")
    focal_pct: float | None = param(
        None, unit="%", lo=0.0, hi=10.0, doc="camera calibration's stated 1-sigma of the focal length")
    principal_point_px: float | None = param(
        None, unit="px", lo=0.0, hi=50.0, doc="camera calibration's stated 1-sigma of the principal point, per axis")
    arm_accuracy_mm: float | None = param(
        None, unit="mm", lo=0.0, hi=20.0, doc="the arm's stated absolute accuracy at the workspace, per axis")
    arm_accuracy_deg: float | None = param(
        None, unit="deg", lo=0.0, hi=5.0, doc="the arm's stated absolute rotation accuracy, per axis")
    timestamp_jitter_ms: float | None = param(
        None, unit="ms", lo=0.0, hi=200.0, doc="full width of the webcam's per-frame time-stamp error")
    rolling_shutter_ms: float | None = param(
        None, unit="ms", lo=0.0, hi=1000.0, doc="the sensor's nominal readout time (data sheet); 0: global shutter")
    rolling_shutter_error_pct: float | None = param(
        None, unit="%", lo=0.0, hi=100.0, doc="the stated 1-sigma of that readout time")


KEYS = tuple(f.name for f in dataclasses.fields(CalibrationConfig))
# Which reality source each stated accuracy describes (the report states the spread the cell's errors come from).
REALITY_SOURCE = {"hand_eye_translation_mm": "hand_eye_translation_mm", "hand_eye_rotation_deg": "hand_eye_rotation_deg",
                  "focal_pct": "focal_error_pct", "principal_point_px": "principal_point_error_px",
                  "arm_accuracy_mm": "arm_accuracy_mm", "arm_accuracy_deg": "arm_accuracy_deg",
                  "timestamp_jitter_ms": "timestamp_jitter_ms", "rolling_shutter_ms": "rolling_shutter_ms"}


def calibration_values(profile: str, camera: Any) -> dict:
    """The report of the cell `profile` names, for a camera config with `width` and `fps`."""
    cell = profile_values(profile, camera)
    values = {key: float(cell[source]) for key, source in REALITY_SOURCE.items()}
    values["rolling_shutter_error_pct"] = READOUT_ERROR_PCT if values["rolling_shutter_ms"] > 0.0 else 0.0
    return values


def resolve_calibration(calibration: CalibrationConfig, profile: str, camera: Any) -> CalibrationConfig:
    """A copy of `calibration` with every unset key set to the profile's cell's value (explicit values kept)."""
    values = calibration_values(profile, camera)
    return dataclasses.replace(calibration, **{k: values[k] for k in KEYS if getattr(calibration, k) is None})
