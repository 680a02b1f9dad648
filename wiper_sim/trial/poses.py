"""Nominal poses of the procedure, from what the robot knows before it looks: the stage's calibrated frame.

The robot knows where the stage stands (`world_T_stage`, x toward the robot) but not how the plate on it is
turned; it approaches along the stage's x axis, as the paper's robot starts square to the stage.
"""

from __future__ import annotations

import numpy as np

from wiper_sim.geometry import look_at_rotation, make_pose

WORLD_UP = np.array([0.0, 0.0, 1.0])


def facing_stage_pose(world_T_stage: np.ndarray, point_stage, distance_m: float) -> np.ndarray:
    """A tcp pose `distance_m` in front of a point given in the stage frame, pointing back at it along the
    stage's -x (the initial plate normal reversed), with the tool's y axis pointing down."""
    point_world = (world_T_stage @ np.append(np.asarray(point_stage, dtype=float), 1.0))[:3]
    normal_world = world_T_stage[:3, 0]
    rotation = look_at_rotation(-normal_world, WORLD_UP)
    return make_pose(rotation, point_world + normal_world * distance_m)


def spray_start_pose(world_T_stage: np.ndarray, distance_m: float) -> np.ndarray:
    """world_T_nozzle for spraying the cross at the plate centre from distance r."""
    return facing_stage_pose(world_T_stage, (0.0, 0.0, 0.0), distance_m)


def look_pose(world_T_stage: np.ndarray, point_stage, distance_m: float) -> np.ndarray:
    """world_T_camera looking square at a point of the (nominal) plate from a distance."""
    return facing_stage_pose(world_T_stage, point_stage, distance_m)
