"""Rigid transforms, rotations and the pinhole camera model, in plain numpy.

Conventions used throughout the project:
- A pose is a 4x4 homogeneous matrix named `a_T_b`: it maps points in frame b to frame a
  (`p_a = a_T_b @ p_b`). Composition reads left to right: `world_T_cam = world_T_tool @ tool_T_cam`.
- Lengths in metres inside the code unless a name says `_mm`; angles in radians unless a name says `_deg`.
- Camera frames follow the computer-vision convention: x right, y down, z forward (optical axis).
  MuJoCo cameras look along their local -z with y up; `MUJOCO_CAM_T_CV_CAM` converts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


_IDENTITY4 = np.eye(4)
_IDENTITY4.setflags(write=False)


def identity4() -> np.ndarray:
    """A new 4x4 float64 identity: np.eye(4)'s array at a sixth of its cost (np.eye is Python; poses are made
    tens of times a control tick)."""
    return _IDENTITY4.copy()


def make_pose(rotation: np.ndarray | None = None, translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    """A 4x4 pose from a 3x3 rotation and a translation (metres)."""
    pose = identity4()
    if rotation is not None:
        pose[:3, :3] = rotation
    pose[:3, 3] = translation
    return pose


def invert(a_T_b: np.ndarray) -> np.ndarray:
    """b_T_a from a_T_b, exploiting the rigid structure (no general matrix inverse)."""
    rotation = a_T_b[:3, :3]
    b_T_a = identity4()
    b_T_a[:3, :3] = rotation.T
    b_T_a[:3, 3] = -rotation.T @ a_T_b[:3, 3]
    return b_T_a


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def axis_angle(axis, angle: float) -> np.ndarray:
    """Rotation matrix for a rotation of `angle` rad about the unit vector `axis` (Rodrigues)."""
    return rotation_about(axis_skew(axis), angle)


def axis_skew(axis) -> np.ndarray:
    """The cross-product matrix [a]x of `axis` made unit: what a rotation about it needs, for `rotation_about`."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    return np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])


def rotation_about(skew: np.ndarray, angle: float) -> np.ndarray:
    """The rotation of `angle` rad about the axis whose `axis_skew` is `skew` (Rodrigues' formula)."""
    return np.eye(3) + np.sin(angle) * skew + (1.0 - np.cos(angle)) * skew @ skew


def rotation_log(rotation: np.ndarray) -> np.ndarray:
    """The rotation vector (axis * angle, rad) of a rotation matrix; robust near 0 and pi."""
    # Scalar arithmetic (np.clip and np.trace cost microseconds each; this runs every physics step).
    cos_angle = min(max((rotation[0, 0] + rotation[1, 1] + rotation[2, 2] - 1.0) / 2.0, -1.0), 1.0)
    angle = math.acos(cos_angle)
    if angle < 1e-9:
        return np.zeros(3)
    if np.pi - angle < 1e-6:
        # Near pi the antisymmetric part vanishes; take the axis from the symmetric part.
        sym = (rotation + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(sym), 0.0, None))
        k = int(np.argmax(axis))
        axis = sym[k] / np.sqrt(sym[k, k])
        return axis / np.linalg.norm(axis) * angle
    vee = np.array([rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0], rotation[1, 0] - rotation[0, 1]])
    return vee / (2.0 * np.sin(angle)) * angle


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for two 3-vectors, as np.cross computes it (np.cross costs ~30 µs a call, this ~2 µs)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def pose_error(current_T: np.ndarray, target_T: np.ndarray) -> np.ndarray:
    """6-vector (position error m, rotation error rad) from current to target, both in the world frame."""
    dp = target_T[:3, 3] - current_T[:3, 3]
    dr = rotation_log(target_T[:3, :3] @ current_T[:3, :3].T)
    return np.concatenate([dp, dr])


def slerp_rotation(r0: np.ndarray, r1: np.ndarray, s: float) -> np.ndarray:
    """Rotation a fraction s of the way from r0 to r1 along the geodesic."""
    return turn_fraction(r0, rotation_log(r1 @ r0.T), s)


def turn_fraction(r0: np.ndarray, turn: np.ndarray, s: float) -> np.ndarray:
    """r0 turned by the fraction s of `turn`, a rotation vector (rad) in the frame r0 is expressed in: the geodesic
    from r0 to exp(turn) r0 (slerp_rotation with the turn worked out once, for a path that asks every tick)."""
    angle = np.linalg.norm(turn)
    if angle < 1e-12:
        return r0.copy()
    return axis_angle(turn / angle, s * angle) @ r0


def look_at_rotation(forward, up_hint=(0.0, 0.0, 1.0)) -> np.ndarray:
    """A rotation whose z axis is `forward` and whose -y axis leans toward `up_hint`.

    This is the camera convention (z forward, y down), and also the tool convention of this project:
    the tool's z axis is its approach direction and its y axis points down in the camera image.
    """
    z = np.asarray(forward, dtype=float)
    z = z / np.linalg.norm(z)
    up = np.asarray(up_hint, dtype=float)
    x = np.cross(-up, z)  # right = down x forward
    if np.linalg.norm(x) < 1e-9:
        raise ValueError(f"look_at_rotation: forward {forward} is parallel to up_hint {up_hint}")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


# MuJoCo's camera frame (x right, y up, looking along -z) expressed in the CV camera frame.
MUJOCO_CAM_T_CV_CAM = make_pose(np.diag([1.0, -1.0, -1.0]))


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels, as a calibration would give them (no distortion)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fovy(cls, width: int, height: int, fovy_deg: float) -> CameraIntrinsics:
        """Square pixels, principal point at the image centre, vertical field of view in degrees."""
        f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
        return cls(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of points (N, 3) in the CV camera frame (metres, z > 0)."""
        points_cam = np.atleast_2d(points_cam)
        z = points_cam[:, 2]
        u = self.fx * points_cam[:, 0] / z + self.cx
        v = self.fy * points_cam[:, 1] / z + self.cy
        return np.column_stack([u, v])

    def pixel_rays(self, step: int = 1) -> np.ndarray:
        """Unit ray directions (H/step, W/step, 3) through pixel centres, in the CV camera frame."""
        us = np.arange(0, self.width, step, dtype=float)
        vs = np.arange(0, self.height, step, dtype=float)
        uu, vv = np.meshgrid(us, vs)
        rays = np.stack([(uu - self.cx) / self.fx, (vv - self.cy) / self.fy, np.ones_like(uu)], axis=-1)
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True)


def normal_from_angles(azimuth: float, elevation: float) -> np.ndarray:
    """The paper's plate normal N = (cos(el) cos(az), cos(el) sin(az), sin(el)) in the stage frame."""
    return np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])


def angles_from_normal(normal) -> tuple[float, float]:
    """(azimuth, elevation) in rad of a normal in the stage frame; the inverse of `normal_from_angles`."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    return float(np.arctan2(n[1], n[0])), float(np.arcsin(np.clip(n[2], -1.0, 1.0)))


def angle_between_deg(a, b) -> float:
    """Angle between two vectors in degrees."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    cos = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.rad2deg(np.arccos(np.clip(cos, -1.0, 1.0))))
