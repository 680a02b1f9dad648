"""The cell's nominal layout as a scenario describes it, shared by every backend.

The twin builds its stage here; a hardware run uses it where the cell file gives no calibrated stage; a dry run
plans against it.
"""

from __future__ import annotations

import numpy as np

from wiper_sim.geometry import make_pose, rot_z


def world_T_stage_for(scenario) -> np.ndarray:
    """The stage frame: at the plate centre (`plate.distance_mm` ahead of the robot base, `plate.height_mm` up),
    x toward the robot (world -x), z up."""
    p = scenario.plate
    return make_pose(rot_z(np.pi), (p.distance_mm / 1000.0, 0.0, p.height_mm / 1000.0))
