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


def force_profile_values(profile: str) -> dict:
    """The estimate keys' values under `profile`."""
    if profile not in _VALUES:
        raise ValueError(f"force.profile = {profile!r}: allowed: {', '.join(FORCE_PROFILES)}")
    return dict(_VALUES[profile])


def resolve_force(force: Any) -> Any:
    """A copy of the force section with every unset estimate key set to its profile's value (explicit kept)."""
    values = force_profile_values(force.profile)
    return dataclasses.replace(force, **{k: values[k] for k in PROFILE_KEYS if getattr(force, k) is None})
