"""The mist model's input checks, shared by the physics (mist.py), the decal (mist_decal.py) and the true mask
(mist_truth.py): every bad input raises `MistError`, naming the field, the value and what is allowed."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

MAX_CELLS = 16_000_000  # film + speckle + texture buffers: ~20 bytes a cell, so ~0.3 GB at most


class MistError(ValueError):
    """A mist model that cannot be built or driven as asked: names the field, the value and what is allowed."""


def check_section(cfg, section: str) -> None:
    """Check every number of a config section against the range its schema declares (when built directly)."""
    for f in dataclasses.fields(cfg):
        meta, value = f.metadata, getattr(cfg, f.name)
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            continue
        lo, hi, unit = meta.get("lo"), meta.get("hi"), meta.get("unit", "")
        bounds = f"{'(' if meta.get('lo_open') else '['}{lo:g}, {hi:g}] {unit}".rstrip()
        bad = not math.isfinite(value)
        bad = bad or (lo is not None and (value <= lo if meta.get("lo_open") else value < lo))
        bad = bad or (hi is not None and value > hi)
        if bad:
            raise MistError(f"{section}.{f.name} = {value!r}: allowed: {bounds}")


def check_grid(plate_size_mm: float, grid_mm: float) -> int:
    """Cells along an edge; raise MistError naming mist.grid_mm if the grid would not fit in memory."""
    if not isinstance(plate_size_mm, (int, float)) or not math.isfinite(plate_size_mm) or plate_size_mm <= 0:
        raise MistError(f"plate.size_mm = {plate_size_mm!r}: allowed: a positive number of mm")
    if not isinstance(grid_mm, (int, float)) or not math.isfinite(grid_mm) or grid_mm <= 0:
        raise MistError(f"mist.grid_mm = {grid_mm!r}: allowed: a positive number of mm")
    n = int(round(plate_size_mm / grid_mm))
    if n * n > MAX_CELLS:
        raise MistError(f"mist.grid_mm = {grid_mm!r}: a {plate_size_mm:g} mm plate gives {n}x{n} = {n * n:.3g} "
                        f"cells; at most {MAX_CELLS:.3g} fit in memory: allowed: grid_mm >= "
                        f"{plate_size_mm / math.isqrt(MAX_CELLS):g} mm")
    return max(n, 1)


def check_pose(name: str, pose) -> np.ndarray:
    """`pose` as a finite 4x4 float array (metres), or MistError naming `name`."""
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise MistError(f"{name}: a finite 4x4 pose in metres is required, got shape {pose.shape}")
    return pose
