"""The scenario schema: every parameter of a trial, typed, with its unit, its allowed range and the paper's default.

A scenario is a YAML file of nested sections (`plate: {material: glass}`); any value can be overridden with a
dotted key (`--set plate.azimuth_deg=20`). A file may `extends:` another (a path relative to itself). Unknown keys,
wrong types and out-of-range values raise `ScenarioError`, which names the file, the key, the value and what is
allowed, in one line; so do files that are not UTF-8 text or not YAML, and documents past the loader's bounds (file
size, nesting, nodes once aliases are expanded: MAX_* below). Every constant of the paper lives here, once, as a
default.

The package: `schema` (the sections and their fields), `loading` (extends, overrides, coercion, validation),
`yaml_input` (reading YAML within bounds), `bounds`, `errors`.
"""

from wiper_sim.config.errors import (
    ScenarioError,
)
from wiper_sim.config.bounds import (
    MAX_DEPTH, MAX_EXTENDS, MAX_FILE_BYTES, MAX_INT_CHARS, MAX_NAME_CHARS, MAX_NODES, MAX_SWEEP_TRIALS,
)
from wiper_sim.config.schema import (
    BACKGROUNDS, BACKGROUND_PHOTOS, CameraConfig, ForceConfig, HumidifierConfig, INDOOR_PHOTOS, InkConfig,
    MistConfig, OUTDOOR_PHOTOS, PhysicsConfig, PlateConfig, RenderConfig, RoomConfig, ScanConfig, Scenario,
    SprayConfig, WipeConfig, param,
)
from wiper_sim.config.force_profiles import FORCE_PROFILES, force_profile_values, resolve_force
from wiper_sim.config.calibration import CalibrationConfig, calibration_values, resolve_calibration
from wiper_sim.config.reality import (
    PROFILES, RealityConfig, is_ideal, profile_values, resolve_reality,
)
from wiper_sim.config.loading import (
    flatten, load_scenario, nest, parse_override, schema_keys, validate,
)

__all__ = [
    "BACKGROUNDS", "FORCE_PROFILES", "force_profile_values", "resolve_force", "BACKGROUND_PHOTOS", "CalibrationConfig", "CameraConfig", "calibration_values", "resolve_calibration", "ForceConfig", "HumidifierConfig", "INDOOR_PHOTOS",
    "InkConfig", "MAX_DEPTH", "MAX_EXTENDS", "MAX_FILE_BYTES", "MAX_INT_CHARS", "MAX_NAME_CHARS", "MAX_NODES",
    "MAX_SWEEP_TRIALS", "MistConfig", "OUTDOOR_PHOTOS", "PROFILES", "PhysicsConfig", "PlateConfig", "RealityConfig",
    "RenderConfig",
    "RoomConfig", "ScanConfig", "Scenario", "ScenarioError", "SprayConfig", "WipeConfig", "flatten",
    "is_ideal", "load_scenario", "nest", "param", "parse_override", "profile_values", "resolve_reality",
    "schema_keys", "validate",
]
