"""Frames both ROS arm adapters share: the tool frames on the flange, a target check, the wrench transform."""

from __future__ import annotations

import numpy as np

from wiper_sim.robot.interfaces import TCP_NAMES


def tool_frames(flange_T_tcp: dict | None) -> dict[str, np.ndarray]:
    """name -> 4x4 flange_T_tcp, with "flange" the identity; each pose checked to be 4x4."""
    frames = {"flange": np.eye(4)}
    for name, pose in (flange_T_tcp or {}).items():
        pose = np.asarray(pose, dtype=float)
        if pose.shape != (4, 4):
            raise ValueError(f"flange_T_tcp[{name!r}] must be 4x4, got {pose.shape}")
        frames[name] = pose
    return frames


def flange_T(frames: dict[str, np.ndarray], tcp: str) -> np.ndarray:
    """flange_T_tcp of `tcp`, or a KeyError naming the frames this arm knows."""
    try:
        return frames[tcp]
    except KeyError:
        raise KeyError(f"unknown tcp {tcp!r}: this arm knows {sorted(frames)} "
                       f"(pass flange_T_tcp for {[n for n in TCP_NAMES if n not in frames]})") from None


def check_target(world_T_tcp, duration_s: float) -> np.ndarray:
    """A servo target as a finite 4x4 float array; duration_s must be >= 0."""
    world_T_tcp = np.asarray(world_T_tcp, dtype=float)
    if world_T_tcp.shape != (4, 4) or not np.all(np.isfinite(world_T_tcp)):
        raise ValueError(f"world_T_tcp must be a finite 4x4 matrix, got shape {world_T_tcp.shape}")
    if duration_s < 0:
        raise ValueError(f"duration_s {duration_s} must be >= 0")
    return world_T_tcp


def transform_wrench(wrench_a: np.ndarray, a_T_b: np.ndarray) -> np.ndarray:
    """A wrench at frame a's origin in a's axes, expressed at frame b's origin in b's axes (rigid body)."""
    r, p = a_T_b[:3, :3], a_T_b[:3, 3]
    force_a, torque_a = np.asarray(wrench_a[:3], float), np.asarray(wrench_a[3:], float)
    torque_about_b = torque_a - np.cross(p, force_a)
    return np.concatenate([r.T @ force_a, r.T @ torque_about_b])
