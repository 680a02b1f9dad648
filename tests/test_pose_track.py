"""PoseTrack: the recorded camera poses as a function of time (interpolated and continued at the ends)."""

import numpy as np
import pytest

from wiper_sim.geometry import axis_angle
from wiper_sim.perception.pose_track import PoseTrack

OMEGA = np.array([0.0, 0.0, 0.5])  # rad/s about z
VELOCITY = np.array([0.05, -0.02, 0.01])  # m/s


def pose_at(t):
    pose = np.eye(4)
    pose[:3, :3] = axis_angle(OMEGA, np.linalg.norm(OMEGA) * t) @ axis_angle([1.0, 0.0, 0.0], 0.3)
    pose[:3, 3] = np.array([0.4, 0.1, 0.5]) + VELOCITY * t
    return pose


def test_constant_rate_motion_is_reproduced_inside_and_beyond_the_samples():
    times = np.arange(0.0, 1.0, 1.0 / 30.0)
    track = PoseTrack(times[::-1], [pose_at(t) for t in times[::-1]])  # any order
    for t in (0.0, 0.017, 0.5, 0.9667, -0.05, 1.1):
        np.testing.assert_allclose(track.at(t), pose_at(t), atol=1e-9)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="two or more distinct times"):
        PoseTrack([0.0, 0.0], [np.eye(4), np.eye(4)])
    with pytest.raises(ValueError, match=r"\(N, 4, 4\)"):
        PoseTrack([0.0, 1.0], [np.eye(4)])
