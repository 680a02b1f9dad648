"""A sweep's records as data: JSON-safe values, flattened columns, the lead columns, the timing fields."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from wiper_sim.config import flatten as flatten_keys

# Fields that depend on when and where a trial ran, not on its scenario: left out when comparing records.
TIMING_KEYS = ("wall_time_s", "perception_ms_per_frame", "phase_wall_s", "render_ms_per_frame", "capture_ms_per_frame",
               "render_frames", "started_at", "finished_at", "worker")
LEAD_COLUMNS = ("trial_id", "trial_name", "status", "scenario", "seed", "material", "background",
                "azimuth_true_deg", "azimuth_est_deg", "elevation_true_deg", "elevation_est_deg", "normal_error_deg",
                "mist_fscore", "alpha_pct", "alpha_true_pct", "force_in_band_frac", "force_max_n", "sim_time_s",
                "wall_time_s")


def flatten(data: dict, prefix: str = "") -> dict:
    """Nested dicts to dotted keys; lists and tuples JSON-encoded; scalars as they are (a table's columns)."""
    return flatten_keys(data, prefix, lists_as_json=True)


def json_safe(value: Any) -> Any:
    """A JSON-ready copy: NumPy scalars and arrays to Python, non-finite floats to None, tuples to lists."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):  # numpy arrays and scalars
        return json_safe(value.tolist())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, Path):
        return str(value)
    return repr(value)


def comparable(record: dict) -> dict:
    """The record without the fields that depend on timing or on the worker (for determinism checks)."""
    return {k: v for k, v in record.items() if k not in TIMING_KEYS}
