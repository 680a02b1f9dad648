"""A camera's recorded poses as a function of time, for re-pairing frames with poses a little earlier or later.

An unsynchronised webcam stamps each image with an arm pose sampled some milliseconds away from its exposure; on a
fast scan that offset moves the viewpoint by a degree or more. `PoseTrack(times_s, world_T_cams).at(t)` gives the
pose at any time from the recorded ones: linear in position, spherical-linear in rotation between the two
neighbouring samples, continued at the end segments' rates beyond the first and last sample.

A fit asks for the same few times over and over (each frame's time, and a few ms either side for the rolling
shutter's image velocity, at every evaluation of its residuals), so `at` keeps what it computed: the same time
gives the same pose, bit for bit, without scipy's interpolation again.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


# Times whose poses `at` keeps (a scan fit asks for a few hundred; an error budget's perturbed reads add more).
MAX_REMEMBERED_TIMES = 100_000


class PoseTrack:
    """Poses world_T_cam (N, 4, 4, metres) sampled at `times_s` (N,), any order; N >= 2 distinct times."""

    def __init__(self, times_s, world_T_cams):
        times = np.asarray(times_s, dtype=float)
        poses = np.asarray(world_T_cams, dtype=float)
        if times.ndim != 1 or poses.shape != (len(times), 4, 4):
            raise ValueError(f"PoseTrack: {len(times)} times need (N, 4, 4) poses, got {poses.shape}")
        order = np.argsort(times, kind="stable")
        times, poses = times[order], poses[order]
        keep = np.concatenate([[True], np.diff(times) > 1e-9])  # one pose per time
        self.times_s, self._poses = times[keep], poses[keep]
        if len(self.times_s) < 2:
            raise ValueError("PoseTrack: needs poses at two or more distinct times")
        self._rotations = Rotation.from_matrix(self._poses[:, :3, :3])
        self._slerp = Slerp(self.times_s, self._rotations)
        self._computed: dict[float, np.ndarray] = {}

    def at(self, t_s: float) -> np.ndarray:
        """world_T_cam at `t_s` (s): interpolated inside the samples, extrapolated at the end rates outside (a new
        array each call: callers may change it)."""
        t_s = float(t_s)
        pose = self._computed.get(t_s)
        if pose is None:
            if len(self._computed) >= MAX_REMEMBERED_TIMES:
                self._computed.clear()
            pose = self._computed[t_s] = self._interpolate(t_s)
        return pose.copy()

    def _interpolate(self, t_s: float) -> np.ndarray:
        t0, t1 = self.times_s[0], self.times_s[-1]
        if t0 <= t_s <= t1:
            rotation = self._slerp([t_s])[0]
            k = int(np.clip(np.searchsorted(self.times_s, t_s) - 1, 0, len(self.times_s) - 2))
        else:
            k = 0 if t_s < t0 else len(self.times_s) - 2
            ta, tb = self.times_s[k], self.times_s[k + 1]
            rate = (self._rotations[k + 1] * self._rotations[k].inv()).as_rotvec() / (tb - ta)
            anchor = k if t_s < t0 else k + 1
            rotation = Rotation.from_rotvec(rate * (t_s - self.times_s[anchor])) * self._rotations[anchor]
        ta, tb = self.times_s[k], self.times_s[k + 1]
        w = (t_s - ta) / (tb - ta)
        pose = np.eye(4)
        pose[:3, :3] = rotation.as_matrix()
        pose[:3, 3] = (1.0 - w) * self._poses[k, :3, 3] + w * self._poses[k + 1, :3, 3]
        return pose
