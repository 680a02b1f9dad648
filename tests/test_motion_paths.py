"""Path geometry and timing, without physics."""

import numpy as np
import pytest

from wiper_sim.geometry import axis_angle, look_at_rotation, make_pose, turn_fraction
from wiper_sim.robot.motion import (Arc, Chain, JointLine, Line, MotionError, cross_spray_path, follow_joints,
                                   trapezoid_duration)


def tool_pose(x=0.5, y=0.0, z=0.5):
    return make_pose(look_at_rotation([1.0, 0.0, 0.0]), (x, y, z))


def test_line_reaches_goal_at_speed():
    start = tool_pose()
    goal = tool_pose(y=0.1)
    line = Line(start, goal, speed_m_s=0.05, accel_m_s2=0.5)
    assert line.duration_s == pytest.approx(0.1 / 0.05 + 0.05 / 0.5, rel=1e-6)
    np.testing.assert_allclose(line.pose_at(line.duration_s), goal, atol=1e-12)
    mid_speed = np.linalg.norm(line.pose_at(1.01)[:3, 3] - line.pose_at(0.99)[:3, 3]) / 0.02
    assert mid_speed == pytest.approx(0.05, rel=1e-3)


def test_arc_keeps_distance_and_pointing():
    centre = np.array([0.6, 0.0, 0.5])
    start = tool_pose(x=0.5)
    arc = Arc(start, centre, axis=[0, 0, 1], angle_rad=np.deg2rad(50), speed_m_s=0.05)
    assert arc.radius_m == pytest.approx(0.1)
    for t in np.linspace(0, arc.duration_s, 11):
        pose = arc.pose_at(t)
        to_centre = centre - pose[:3, 3]
        assert np.linalg.norm(to_centre) == pytest.approx(0.1)
        assert np.dot(pose[:3, 2], to_centre / 0.1) == pytest.approx(1.0)
    assert np.rad2deg(arc.angle_at(arc.duration_s)) == pytest.approx(50.0)


def test_lines_and_arcs_give_the_geodesic_poses_bit_for_bit():
    """The paths work their per-tick constants out once; the poses must stay the plain formulas' (a trial's record
    depends on the last bit of every set-point)."""
    rng = np.random.default_rng(7)
    for k in range(60):
        r0 = axis_angle(rng.normal(size=3), rng.uniform(0.0, 3.0))
        r1 = r0 if k % 3 == 0 else axis_angle(rng.normal(size=3), rng.uniform(0.0, 2.0)) @ r0
        start, goal = make_pose(r0, rng.normal(size=3)), make_pose(r1, rng.normal(size=3))
        line = Line(start, goal, rng.uniform(0.01, 0.2))
        arc = Arc(start, rng.normal(size=3), rng.normal(size=3), rng.uniform(-2.0, 2.0), rng.uniform(0.01, 0.2))
        for t in np.linspace(-0.1, max(line.duration_s, arc.duration_s) + 0.1, 23):
            s = line.fraction_at(t)
            expected = make_pose(turn_fraction(r0, line._turn, s), (1.0 - s) * start[:3, 3] + s * goal[:3, 3])
            assert np.array_equal(line.pose_at(t), expected)
            rotation = axis_angle(arc.axis, arc.angle_at(t))
            expected = make_pose(rotation @ r0, arc.centre + rotation @ (start[:3, 3] - arc.centre))
            assert np.array_equal(arc.pose_at(t), expected)


def test_cross_spray_is_three_and_three_reciprocations_of_length_2l():
    start = tool_pose()
    path = cross_spray_path(start, arm_length_m=0.05, one_way_time_s=2.5, reciprocations=3)
    assert isinstance(path, Chain) and len(path.segments) == 18
    positions = np.array([path.pose_at(t)[:3, 3] for t in np.linspace(0, path.duration_s, 3000)])
    span = positions.max(axis=0) - positions.min(axis=0)
    # Horizontal arm along the tool's x (world -y here... any horizontal), vertical arm along world z.
    assert span[2] == pytest.approx(0.05, abs=1e-6)
    assert max(span[0], span[1]) == pytest.approx(0.05, abs=1e-6)
    one_way = trapezoid_duration(0.05, 0.02, path.segments[1].accel_m_s2)
    assert path.segments[1].duration_s == pytest.approx(one_way)
    assert 2.4 < one_way < 2.7
    # The last reciprocation is the horizontal arm (the azimuth scan follows it).
    last = np.array([s.goal[:3, 3] - s.start[:3, 3] for s in path.segments[-3:]])
    assert np.all(np.abs(last[:, 2]) < 1e-12)


def test_a_joint_line_is_timed_by_the_joint_that_travels_farthest_and_ends_on_its_goal():
    start, goal = np.zeros(7), np.array([0.2, -1.2, 0.0, 0.4, 0.0, 1.0, -0.1])
    path = JointLine(start, goal, speed_rad_s=0.3, accel_rad_s2=0.6)
    assert path.duration_s == pytest.approx(trapezoid_duration(1.2, 0.3, 0.6))  # A2's 1.2 rad sets the time
    np.testing.assert_allclose(path.q_at(0.0), start)
    np.testing.assert_allclose(path.q_at(path.duration_s), goal, atol=1e-12)
    half = path.q_at(path.duration_s / 2)
    np.testing.assert_allclose(half, goal / 2, atol=1e-9)  # every joint on the same line: half way at half time

    class JointArm:
        def __init__(self):
            self.set_points = []

        def servo_joints(self, q_rad, duration_s):
            self.set_points.append((q_rad, duration_s))

    arm = JointArm()
    follow_joints(arm, path, 100.0)
    speeds = np.abs(np.diff([q for q, _ in arm.set_points], axis=0)).max(axis=1) * 100.0
    assert len(arm.set_points) == int(np.ceil(path.duration_s * 100.0 - 1e-9))
    np.testing.assert_allclose(arm.set_points[-1][0], goal, atol=1e-12)
    assert speeds.max() <= 0.3 + 1e-6


def test_bad_paths_are_refused():
    with pytest.raises(MotionError, match="start has 7 joints and goal 6"):
        JointLine(np.zeros(7), np.zeros(6))
    with pytest.raises(MotionError, match="not finite"):
        JointLine(np.zeros(7), np.full(7, np.nan))
    with pytest.raises(MotionError, match="speed_rad_s"):
        JointLine(np.zeros(7), np.ones(7), speed_rad_s=0.0)
    with pytest.raises(MotionError, match="speed"):
        Line(tool_pose(), tool_pose(y=0.1), speed_m_s=0.0)
    with pytest.raises(MotionError, match="rotation axis"):
        Arc(tool_pose(), tool_pose()[:3, 3], [0, 0, 1], 0.5, 0.05)
    with pytest.raises(MotionError, match="reciprocations"):
        cross_spray_path(tool_pose(), 0.05, 2.0, reciprocations=0)
