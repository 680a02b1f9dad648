"""The reality profile: the real cell's error sources that the twin draws for each trial (docs/reality.md).

`reality.profile` names a set of values: `ideal` turns every source off (perception gets the very camera pose,
intrinsics and time stamps the simulator renders with, as before the profile existed); `realistic` sets each source
to its sourced value. Every source has its own key. A key left unset (None, the default) takes the profile's value;
a key set explicitly, in any file of an `extends` chain or with --set, wins over the profile, whichever layer set
the profile. `load_scenario` writes the resolved values back into the scenario, so a logged scenario holds them
all and replays with the same values.

Magnitudes are the 1-sigma spreads of zero-mean normal draws, fixed per trial and drawn from the trial's seed
(sim/reality.py), except `timestamp_jitter_ms` (the full width of a zero-mean uniform, drawn for every frame),
`rolling_shutter_ms` (the sensor's readout time) and `webcam` (the image pipeline's stages on or off). The mist's
appearance keys (`mist_grain`, `mist_grain_amplitude`, `mist_forward_scattering_g`) describe the mist rather than an
error: `is_ideal` reads their modes (static grain, isotropic scattering), not the grain's amplitude.

The profile is `realistic` by default (since 2026-12-15): `--set reality.profile=ideal` gives the exactly calibrated
cell the twin was before the profile existed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from wiper_sim.config.fields import param

PROFILES = ("ideal", "realistic")
WEBCAM_PROFILES = ("ideal", "realistic")
MIST_GRAINS = ("static", "physical")
# The physical mist's realistic values (docs/reality.md, "The mist's appearance"): the deposit's eddy grain, relative
# std of the film thickness (turbulent concentration fluctuations averaged over the nozzle's dwell), and the
# Henyey-Greenstein asymmetry of water droplets of a few µm in visible light (Mie theory).
MIST_GRAIN_AMPLITUDE = 0.03
MIST_FORWARD_SCATTERING_G = 0.8
# Keys that describe the mist's appearance, not an error of the cell: `is_ideal` reads them by their modes.
MIST_KEYS = ("mist_grain", "mist_grain_amplitude", "mist_forward_scattering_g")
# The realistic principal-point spread is given for the paper's 1280-px-wide image and scales with camera.width.
REFERENCE_WIDTH_PX = 1280
# The realistic readout fills this share of the frame period (25 ms at 30 fps; docs/reality.md).
READOUT_FRACTION = 0.75


@dataclass
class RealityConfig:
    """The real cell's error sources (unset: the profile's value). See docs/reality.md for each one's source."""

    profile: str = param("realistic", choices=PROFILES,
                         doc="ideal: every error source off; realistic: each at its sourced value (a key set "
                             "explicitly wins over the profile)")
    hand_eye_translation_mm: float | None = param(
        None, unit="mm", lo=0.0, hi=20.0,
        doc="hand-eye calibration error of the gripper camera's position: 1-sigma per axis (camera frame), fixed per "
            "trial; unset: the profile's (realistic 0.6)")
    hand_eye_rotation_deg: float | None = param(
        None, unit="deg", lo=0.0, hi=10.0,
        doc="hand-eye calibration error of the camera's orientation: 1-sigma per axis of the rotation vector; "
            "unset: the profile's (realistic 0.2)")
    focal_error_pct: float | None = param(
        None, unit="%", lo=0.0, hi=10.0,
        doc="intrinsic calibration error of the focal length (fx and fy together): 1-sigma, relative; unset: the "
            "profile's (realistic 0.5)")
    principal_point_error_px: float | None = param(
        None, unit="px", lo=0.0, hi=50.0,
        doc="intrinsic calibration error of the principal point: 1-sigma per axis; unset: the profile's (realistic "
            "3 px at 1280 px wide, scaled with camera.width)")
    distortion_k1: float | None = param(
        None, lo=0.0, hi=0.5,
        doc="residual radial distortion the nominal (distortion-free) model leaves: 1-sigma of k1 (normalised "
            "coordinates); unset: the profile's (realistic 0.005)")
    arm_accuracy_mm: float | None = param(
        None, unit="mm", lo=0.0, hi=20.0,
        doc="the iiwa's absolute (kinematic) error, reported vs true tool poses: 1-sigma per axis (world frame), fixed "
            "per trial; unset: the profile's (realistic 1.0)")
    arm_accuracy_deg: float | None = param(
        None, unit="deg", lo=0.0, hi=5.0,
        doc="the same error's rotation: 1-sigma per axis of the rotation vector, about the stage origin; unset: the "
            "profile's (realistic 0.1)")
    path_repeatability_mm: float | None = param(
        None, unit="mm", lo=0.0, hi=2.0,
        doc="the arm's repeatability: a further offset, 1-sigma per axis, drawn anew for every pass (each camera "
            "stream: the dry reference scan, the wet scan); unset: the profile's (realistic 0.03, ISO 9283 ±0.1)")
    timestamp_jitter_ms: float | None = param(
        None, unit="ms", lo=0.0, hi=200.0,
        doc="host time-stamp jitter of the webcam's frames: full width of a zero-mean uniform, per frame; the frame "
            "is paired with the pose at its stamp; unset: the profile's (realistic one frame period, 1000/fps)")
    rolling_shutter_ms: float | None = param(
        None, unit="ms", lo=0.0, hi=1000.0,
        doc="rolling-shutter readout time, first row to last (0 = global shutter); at most a frame period; unset: "
            "the profile's (realistic 0.75 of the frame period: 25 ms at 30 fps)")
    webcam: str | None = param(
        None, choices=WEBCAM_PROFILES,
        doc="the webcam's image pipeline (sim/webcam.py: vignetting, auto exposure, shot/read noise, auto white "
            "balance, MJPEG); ideal keeps camera.noise_std's Gaussian noise; unset: the profile's")
    mist_grain: str | None = param(
        None, choices=MIST_GRAINS,
        doc="the mist's grain and brightness: static = a fixed speckle on the film grid's cells and a fixed colour "
            "shade (the twin as it was); physical = the deposit's eddy-scale thickness variation, a continuous "
            "field in plate mm, and a brightness that follows the film's local opacity as it dries (sim/mist_grain.py); "
            "unset: the profile's (ideal static, realistic physical)")
    mist_grain_amplitude: float | None = param(
        None, lo=0.0, hi=0.5,
        doc="relative std of the physical grain's film thickness (the plume's eddies averaged over the nozzle's "
            "dwell; 0 = no grain); used with mist_grain = physical only; unset: 0.03 under both profiles")
    mist_forward_scattering_g: float | None = param(
        None, lo=0.0, hi=0.95,
        doc="Henyey-Greenstein asymmetry g of the mist's droplets: the decal's brightness follows the phase function "
            "of the angle between each light and the rendering camera (0 = isotropic: no view dependence); unset: "
            "the profile's (ideal 0, realistic 0.8)")


SOURCE_KEYS = tuple(f.name for f in dataclasses.fields(RealityConfig) if f.name != "profile")


def profile_values(profile: str, camera: Any) -> dict:
    """Every source's value under `profile`, for a camera config with `width` and `fps`."""
    if profile == "ideal":
        return {**{k: 0.0 for k in SOURCE_KEYS}, "webcam": "ideal", "mist_grain": "static",
                "mist_grain_amplitude": MIST_GRAIN_AMPLITUDE}
    if profile == "realistic":
        frame_ms = 1000.0 / float(camera.fps)
        return {
            "hand_eye_translation_mm": 0.6,
            "hand_eye_rotation_deg": 0.2,
            "focal_error_pct": 0.5,
            "principal_point_error_px": 3.0 * float(camera.width) / REFERENCE_WIDTH_PX,
            "distortion_k1": 0.005,
            "arm_accuracy_mm": 1.0,
            "arm_accuracy_deg": 0.1,
            "path_repeatability_mm": 0.03,
            "timestamp_jitter_ms": frame_ms,
            "rolling_shutter_ms": READOUT_FRACTION * frame_ms,
            "webcam": "realistic",
            "mist_grain": "physical",
            "mist_grain_amplitude": MIST_GRAIN_AMPLITUDE,
            "mist_forward_scattering_g": MIST_FORWARD_SCATTERING_G,
        }
    raise ValueError(f"reality.profile = {profile!r}: allowed: {', '.join(PROFILES)}")


def resolve_reality(reality: RealityConfig, camera: Any) -> RealityConfig:
    """A copy of `reality` with every unset source set to its profile's value (explicit values kept)."""
    values = profile_values(reality.profile, camera)
    return dataclasses.replace(reality, **{k: values[k] for k in SOURCE_KEYS if getattr(reality, k) is None})


def is_ideal(reality: RealityConfig) -> bool:
    """Every source off (a resolved config): the twin behaves as it did before the profile existed. The mist's
    grain amplitude is a property of the physical grain, not an error: a static grain is ideal whatever it is."""
    errors = (k for k in SOURCE_KEYS if k != "webcam" and k not in MIST_KEYS)
    return (all(getattr(reality, k) == 0.0 for k in errors) and reality.webcam == "ideal"
            and reality.mist_grain == "static" and reality.mist_forward_scattering_g == 0.0)


def reality_errors(scenario: Any) -> list[tuple[str, Any, str]]:
    """The reality section's cross-field rules, as (key, value, allowed)."""
    reality = resolve_reality(scenario.reality, scenario.camera)
    frame_ms = 1000.0 / scenario.camera.fps
    if reality.rolling_shutter_ms > frame_ms + 1e-9:
        return [("reality.rolling_shutter_ms", reality.rolling_shutter_ms,
                 f"the readout must fit in one frame period: at most 1000 / camera.fps = {frame_ms:g} ms")]
    return []
