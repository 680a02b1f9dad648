"""The force profile: which robot stack's estimated wrench the twin gives perception and the regulator.

`force.profile` names the estimate of one of the two ROS stacks the cell runs (docs/hardware.md):

- `twin` (the default, the twin as it was): the wrench at the requested TCP through pinv_damped(Jᵀ) with λ = 0.01,
  no deadband, in the TCP's axes.
- `iiwa_stack`: KUKA's own Sunrise estimate (`getExternalForceTorque`, published by iiwa_stack's ROSSmartServo on
  `state/CartesianWrench`). Sunrise's estimator is not documented beyond "estimated from the joint torques", with
  no published deadband or damping: the profile assumes the twin's values (λ = 0.01, no deadband, at the TCP).
- `lbr_fri_ros2`: lbr_fri_ros2_stack's `estimated_ft_sensor` (lbr_ros2_control's system interface; values from its
  lbr_system_config.yaml and the formula from lbr_fri_ros2's ft_estimator.cpp): f = pinv_damped(Jᵀ)·τ_ext with
  J at the flange (`lbr_link_ee`) in the base's axes, damping λ = 0.2, then per component a soft deadband of
  2 N on the forces and 0.5 N·m on the torques (|f| > t gives sign(f)(|f| − t), else 0), in the base's axes,
  then rotated into the flange's axes; the external torques low-passed at 10 Hz before. The hardware adapter moves
  that flange wrench to the TCP (hardware/arm_frames.py `transform_wrench`), and so does the twin.

`calibrate_gain` (on for lbr_fri_ros2, whose estimate is biased) makes a regulated wiping phase calibrate the
estimate against the Cartesian impedance's spring at its first contact (trial/force_calibration.py).

A calibration measured elsewhere (the estimate against a kitchen scale, docs/hardware.md section 1b) is stated in
`estimate_gain` and `estimate_offset_n` (both or neither; no profile sets them): the wiping phase then uses that map
and fits nothing. It is the only valid calibration where the Cartesian spring is emulated from the estimate itself
(lbr_fri_ros2 on a POSITION_CONTROL session), where a fit against the spring cannot see the estimate's bias.

Each of the force section's estimate keys left unset (None) takes the profile's value; a key set explicitly, in any
file of an `extends` chain or with --set, wins. `load_scenario` writes the resolved values back into the scenario.
"""

from __future__ import annotations

import dataclasses
from typing import Any

FORCE_PROFILES = ("twin", "iiwa_stack", "lbr_fri_ros2")
DEADBAND_FORMS = ("hard", "soft")
ESTIMATE_POINTS = ("tcp", "flange")

_TWIN = {"lowpass_hz": 10.0, "deadband_n": 0.0, "deadband_nm": 0.0, "deadband_form": "hard",
         "pinv_damping": 0.01, "estimate_point": "tcp", "calibrate_gain": False}
_VALUES = {
    "twin": _TWIN,
    "iiwa_stack": dict(_TWIN),  # assumed: Sunrise publishes no deadband or damping (see the module's doc)
    # lbr_fri_ros2_stack, lbr_ros2_control/config/lbr_system_config.yaml (estimated_ft_sensor: damping 0.2,
    # force_x/y/z_th 2.0, torque_x/y/z_th 0.5) and lbr_fri_ros2/src/ft_estimator.cpp (the soft deadband).
    "lbr_fri_ros2": {"lowpass_hz": 10.0, "deadband_n": 2.0, "deadband_nm": 0.5, "deadband_form": "soft",
                     "pinv_damping": 0.2, "estimate_point": "flange", "calibrate_gain": True},
}
PROFILE_KEYS = tuple(_TWIN)
# F_est = gain · F_n + offset_n: a gain outside ESTIMATE_GAIN_RANGE means a failed fit or a wrong stated value; the
# offset range spans lbr_fri_ros2's soft 2 N deadband (offset ≈ −2 N) with room, well short of the 3-8 N band.
ESTIMATE_GAIN_RANGE = (0.2, 2.0)
ESTIMATE_OFFSET_RANGE_N = (-5.0, 5.0)


def force_profile_values(profile: str) -> dict:
    """The estimate keys' values under `profile`."""
    if profile not in _VALUES:
        raise ValueError(f"force.profile = {profile!r}: allowed: {', '.join(FORCE_PROFILES)}")
    return dict(_VALUES[profile])


def resolve_force(force: Any) -> Any:
    """A copy of the force section with every unset estimate key set to its profile's value (explicit kept)."""
    values = force_profile_values(force.profile)
    return dataclasses.replace(force, **{k: values[k] for k in PROFILE_KEYS if getattr(force, k) is None})
