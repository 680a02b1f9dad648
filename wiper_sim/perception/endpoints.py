"""The mask-only model: the plate normal from the arms' ends across viewpoints, with the arms drying in time.

It needs no grain (a film with no texture, a camera too coarse to resolve it): only each frame's measured cross
centre and half-arm tips (`CrossMeasurement`), the recorded camera poses and the frames' times. Each half-arm tip
is the point C + h_k(t) a_k on the plate, with a_h = e_y - (n_y/n_x) e_x and a_v = e_z - (n_z/n_x) e_x (the spray
frame's arm projected along x onto the plate of normal n, stage frame; |a_h| = 1/cos(theta) for phi = 0, the paper's
L = 2l / cos(theta)); C is the cross centre (m, stage frame). The arms' ends recede as the film dries from its thin
ends, so each half-arm's length h_k(t) (m) is a polynomial in time (`drying_order`, quadratic by default; 0 for a
scan without times): a constant h cannot follow the drying (rms ~22 px on rendered scans), and the tips' image
directions, which carry the tilt, are then read against the wrong lengths.

Parameters x = (theta, phi rad, C (3) m, then per half-arm right, left, down, up its polynomial's coefficients in
m, lowest order first, over tau = (t - t_mid) / (half the scan's duration)). Residuals in px, per frame (the
clusters of the 1-sigma's sandwich, error_budget.py).
"""

from __future__ import annotations

import copy

import numpy as np

from wiper_sim.geometry import CameraIntrinsics, invert, normal_from_angles
from wiper_sim.perception.cross import HALVES

HALF_ORDER = ("right", "left", "down", "up")  # the order of the half-arms' coefficients in x


def triangulate(origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Least-squares point closest to all rays (origins, unit dirs)."""
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for o, d in zip(origins, dirs):
        p = np.eye(3) - np.outer(d, d)
        a += p
        b += p @ o
    return np.linalg.lstsq(a, b, rcond=None)[0]


class EndpointResiduals:
    """The tips' and centre's reprojection residuals (px) of the frames with a measured cross, one cluster per frame.

    Implements what error_budget needs of a residual model: `pair_residuals(x, subset)` (per cluster),
    `with_changes(...)`, `pairs_with_frame(k)`, `frames`, `track`, `intrinsics`, `readout_s` (a rolling shutter is
    not modelled here: the tips lie near the image centre, where its shear is smallest) and `jacobian_steps`."""

    def __init__(self, frames: list[dict], world_T_stage: np.ndarray, intrinsics: CameraIntrinsics,
                 drying_order: int, track=None):
        self.frame_data = frames
        self.world_T_stage = world_T_stage
        self.intrinsics = intrinsics
        self.drying_order = int(drying_order)
        self.track = track
        self.readout_s = 0.0
        self.pose_map = None
        self.time_offsets_s: dict[int, float] = {}
        self.frames = [f["index"] for f in frames]
        self._cluster_of = {f["index"]: c for c, f in enumerate(frames)}
        n_coeff = 4 * (self.drying_order + 1)
        self.jacobian_steps = np.array([1e-3, 1e-3, 1e-4, 1e-4, 1e-4] + [1e-4] * n_coeff)

    def with_changes(self, pose_map=None, time_offsets_s=None, intrinsics=None, readout_s=None):
        other = copy.copy(self)
        other.pose_map = pose_map if pose_map is not None else self.pose_map
        other.time_offsets_s = dict(time_offsets_s) if time_offsets_s is not None else self.time_offsets_s
        if intrinsics is not None:
            other.intrinsics = intrinsics
        return other

    def pairs_with_frame(self, k: int) -> list[int]:
        return [self._cluster_of[k]] if k in self._cluster_of else []

    def _cam_T_stage(self, f: dict) -> np.ndarray:
        pose = f["world_T_cam"]
        dt = self.time_offsets_s.get(f["index"], 0.0)
        if dt != 0.0:
            pose = self.track.at(f["t_s"] + dt)
        if self.pose_map is not None:
            pose = self.pose_map(pose)
        return invert(pose) @ self.world_T_stage

    def half_lengths_m(self, x: np.ndarray, tau: float) -> np.ndarray:
        """(right, left, down, up) half-arm lengths (m) at scaled time tau."""
        coeffs = np.asarray(x[5:], float).reshape(4, self.drying_order + 1)
        powers = tau ** np.arange(self.drying_order + 1)
        return coeffs @ powers

    def pair_residuals(self, x, subset=None) -> list[np.ndarray]:
        n = normal_from_angles(x[0], x[1])
        c = np.asarray(x[2:5], float)
        a_h = np.array([-n[1] / n[0], 1.0, 0.0])
        a_v = np.array([-n[2] / n[0], 0.0, 1.0])
        k = self.intrinsics
        out = []
        for cluster in (range(len(self.frame_data)) if subset is None else subset):
            f = self.frame_data[cluster]
            cam_T_stage = self._cam_T_stage(f)
            hl = self.half_lengths_m(x, f["tau"])
            sh = 1.0 if f["right_is_py"] else -1.0
            sv = -1.0 if f["down_is_mz"] else 1.0
            tips = {"c": c, "right": c + sh * hl[0] * a_h, "left": c - sh * hl[1] * a_h,
                    "down": c + sv * hl[2] * a_v, "up": c - sv * hl[3] * a_v}
            res = []
            for name, uv in f["points"]:
                p = cam_T_stage[:3, :3] @ tips[name] + cam_T_stage[:3, 3]
                z = max(p[2], 1e-6)
                res.append(k.fx * p[0] / z + k.cx - uv[0])
                res.append(k.fy * p[1] / z + k.cy - uv[1])
            out.append(np.array(res))
        return out

    def __call__(self, x) -> np.ndarray:
        return np.concatenate(self.pair_residuals(x))


def endpoint_frames(observations: list, world_T_stage: np.ndarray, viewpoint_angles) -> list[dict]:
    """The frames with a measured cross centre and at least two uncut half-arm tips, as EndpointResiduals wants
    them (index, pose, time, the image halves' stage directions, the measured points, the view's angles)."""
    timed = [o.t_s for o in observations if np.isfinite(o.t_s)]
    t_mid = 0.5 * (min(timed) + max(timed)) if timed else 0.0
    half_span = max(0.5 * (max(timed) - min(timed)), 1e-6) if timed else 1.0
    frames = []
    for index, o in enumerate(observations):
        m = o.measurement
        if m.centre_px is None:
            continue
        points = [("c", np.asarray(m.centre_px, float))]
        points += [(s, np.asarray(m.endpoints_px[s], float)) for s in HALVES
                   if s in m.endpoints_px and not m.cut.get(s, True)]
        if len(points) < 3:
            continue
        stage_R_cam = (invert(o.world_T_cam) @ world_T_stage)[:3, :3].T
        frames.append({"index": index, "world_T_cam": o.world_T_cam, "t_s": o.t_s,
                       "tau": (o.t_s - t_mid) / half_span if np.isfinite(o.t_s) else 0.0,
                       "right_is_py": bool(stage_R_cam[1, 0] >= 0.0),  # camera x vs stage y
                       "down_is_mz": bool(stage_R_cam[2, 1] <= 0.0),  # camera y vs stage z
                       "points": points, "psi": viewpoint_angles(o.world_T_cam, world_T_stage)})
    return frames


def initial_guess(frames: list[dict], world_T_stage: np.ndarray, intrinsics: CameraIntrinsics,
                  arm_length_mm: float, drying_order: int) -> np.ndarray:
    """Centre from the centre rays, half-lengths the commanded l and not drying, azimuth the views' median."""
    origins, dirs = [], []
    for f in frames:
        stage_T_cam = invert(invert(f["world_T_cam"]) @ world_T_stage)
        u, v = f["points"][0][1]
        ray = np.array([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, 1.0])
        origins.append(stage_T_cam[:3, 3])
        dirs.append(stage_T_cam[:3, :3] @ ray / np.linalg.norm(ray))
    c0 = triangulate(np.array(origins), np.array(dirs))
    coeffs = np.zeros((4, drying_order + 1))
    coeffs[:, 0] = arm_length_mm / 2000.0
    psis = np.array([f["psi"] for f in frames])
    return np.concatenate([[float(np.median(psis[:, 0])), 0.0], c0, coeffs.ravel()])
