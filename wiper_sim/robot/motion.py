"""Cartesian paths for the trial: lines, holds, arcs about a point, reciprocations and the paper's spray cross.

A path is a function of time: `pose_at(t)` gives the `world_T_tcp` set-point at t seconds after its start, for
t in [0, duration_s]. Paths are pure geometry and timing; any Arm follows one through `follow()`, which streams
the set-points with `Arm.servo` at a control rate. Speeds are in m/s inside (mm/s only at the edges), and every
moving path uses a trapezoidal speed profile so that the commanded acceleration stays bounded. One path is in
joint space: `JointLine` (a point-to-point move, `q_at(t)`), which `follow_joints()` streams to an arm that takes
joint set-points (`servo_joints`, an optional capability of an Arm).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol, Sequence

import numpy as np

from wiper_sim.geometry import axis_skew, identity4, make_pose, rotation_about, rotation_log

DEFAULT_ACCEL_M_S2 = 0.5  # tool acceleration limit for path timing; the iiwa does far more, the mist prefers less
# A free joint-space move's speed and acceleration (rad/s, rad/s²): about a fifth of the iiwa 14's slowest axis
# (A1/A2 at 85 deg/s), the override a cell runs PTP moves at near a fixture.
DEFAULT_JOINT_SPEED_RAD_S = 0.3
DEFAULT_JOINT_ACCEL_RAD_S2 = 0.6


class MotionError(ValueError):
    """A path that cannot be built or followed as asked (names the parameter and the value)."""


class CartesianPath(Protocol):
    tcp: str
    duration_s: float

    def pose_at(self, t: float) -> np.ndarray: ...


def trapezoid_progress(t: float, distance: float, speed: float, accel: float) -> float:
    """Distance travelled at time t along a trapezoidal (or triangular) speed profile from rest to rest."""
    if distance <= 0.0:
        return 0.0
    t_acc = speed / accel
    d_acc = 0.5 * accel * t_acc**2
    if 2.0 * d_acc > distance:  # triangular: never reaches `speed`
        t_acc = np.sqrt(distance / accel)
        speed = accel * t_acc
        d_acc = distance / 2.0
    t_cruise = (distance - 2.0 * d_acc) / speed
    total = 2.0 * t_acc + t_cruise
    t = min(max(t, 0.0), total)
    if t < t_acc:
        return 0.5 * accel * t**2
    if t < t_acc + t_cruise:
        return d_acc + speed * (t - t_acc)
    remaining = total - t
    return distance - 0.5 * accel * remaining**2


def trapezoid_duration(distance: float, speed: float, accel: float) -> float:
    """Time to travel `distance` with the profile of `trapezoid_progress`."""
    if distance <= 0.0:
        return 0.0
    t_acc = speed / accel
    if accel * t_acc**2 > distance:
        return 2.0 * np.sqrt(distance / accel)
    return 2.0 * t_acc + (distance - accel * t_acc**2) / speed


def _check_speed(speed_m_s: float, name: str = "speed") -> None:
    if not np.isfinite(speed_m_s) or speed_m_s <= 0.0:
        raise MotionError(f"{name} = {speed_m_s!r} m/s: must be a positive number")


@dataclass
class Hold:
    """Stay at one set-point for a while."""

    pose: np.ndarray
    duration_s: float
    tcp: str = "flange"

    def pose_at(self, t: float) -> np.ndarray:
        return self.pose


@dataclass
class Line:
    """A straight line of the tcp from `start` to `goal` at `speed_m_s`; the orientation turns along with it.

    When the line is (almost) a pure rotation, `angular_speed_rad_s` times it instead.
    """

    start: np.ndarray
    goal: np.ndarray
    speed_m_s: float
    tcp: str = "flange"
    accel_m_s2: float = DEFAULT_ACCEL_M_S2
    angular_speed_rad_s: float = 0.5
    duration_s: float = field(init=False)

    def __post_init__(self):
        _check_speed(self.speed_m_s)
        self._distance = float(np.linalg.norm(self.goal[:3, 3] - self.start[:3, 3]))
        self._turn = rotation_log(self.goal[:3, :3] @ self.start[:3, :3].T)  # rad, world frame
        self._angle = float(np.linalg.norm(self._turn))
        # Time the motion by whichever of translation and rotation takes longer, on a common unit profile.
        t_lin = trapezoid_duration(self._distance, self.speed_m_s, self.accel_m_s2)
        t_rot = self._angle / self.angular_speed_rad_s * 1.2
        if t_lin >= t_rot:
            self._scale = (self._distance, self.speed_m_s, self.accel_m_s2)
        else:
            self._scale = (self._angle, self.angular_speed_rad_s, self.angular_speed_rad_s * 2.0)
        self.duration_s = max(t_lin, t_rot)
        # pose_at's constants, worked out once: a path is asked for a pose every control tick (turn_fraction's
        # arithmetic, in its order, so the poses are its own bit for bit).
        self._p0 = tuple(float(v) for v in self.start[:3, 3])
        self._p1 = tuple(float(v) for v in self.goal[:3, 3])
        turn_angle = np.linalg.norm(self._turn)
        self._turn_about = (axis_skew(self._turn / turn_angle), turn_angle) if turn_angle >= 1e-12 else None
        self._unturned = make_pose(self.start[:3, :3])  # start's orientation, for a line that does not turn

    def fraction_at(self, t: float) -> float:
        total, speed, accel = self._scale
        if total <= 0.0:
            return 1.0
        return trapezoid_progress(t, total, speed, accel) / total

    def pose_at(self, t: float) -> np.ndarray:
        s = self.fraction_at(t)
        if self._turn_about is None:
            pose = self._unturned.copy()
        else:
            skew, angle = self._turn_about
            pose = identity4()
            pose[:3, :3] = rotation_about(skew, s * angle) @ self.start[:3, :3]
        r = 1.0 - s
        (x0, y0, z0), (x1, y1, z1) = self._p0, self._p1
        pose[0, 3], pose[1, 3], pose[2, 3] = r * x0 + s * x1, r * y0 + s * y1, r * z0 + s * z1
        return pose


@dataclass
class Arc:
    """Rotate the tcp pose rigidly about the line through `centre` along `axis` by `angle_rad`.

    With the tool pointing at the centre at the start, it keeps pointing at it: the arc scan of the paper.
    `speed_m_s` is the tcp's circumferential speed (v_wrist); the radius is the tcp's distance from the axis.
    """

    start: np.ndarray
    centre: np.ndarray
    axis: np.ndarray
    angle_rad: float
    speed_m_s: float
    tcp: str = "flange"
    accel_m_s2: float = DEFAULT_ACCEL_M_S2
    duration_s: float = field(init=False)

    def __post_init__(self):
        _check_speed(self.speed_m_s)
        self.axis = np.asarray(self.axis, dtype=float) / np.linalg.norm(self.axis)
        self.centre = np.asarray(self.centre, dtype=float)
        offset = self.start[:3, 3] - self.centre
        self.radius_m = float(np.linalg.norm(offset - np.dot(offset, self.axis) * self.axis))
        if self.radius_m < 1e-4:
            raise MotionError(f"arc radius = {self.radius_m:.2e} m: the tcp must not sit on the rotation axis")
        self.arc_length_m = abs(self.angle_rad) * self.radius_m
        self.duration_s = trapezoid_duration(self.arc_length_m, self.speed_m_s, self.accel_m_s2)
        # pose_at's constants, worked out once (axis_angle's arithmetic, in its order): the axis as a skew matrix
        # and the start position relative to the centre.
        self._axis_skew = axis_skew(self.axis)
        self._offset = self.start[:3, 3] - self.centre

    def angle_at(self, t: float) -> float:
        if self.arc_length_m <= 0.0:
            return 0.0
        s = trapezoid_progress(t, self.arc_length_m, self.speed_m_s, self.accel_m_s2) / self.arc_length_m
        return s * self.angle_rad

    def pose_at(self, t: float) -> np.ndarray:
        rotation = rotation_about(self._axis_skew, self.angle_at(t))
        pose = identity4()
        pose[:3, :3] = rotation @ self.start[:3, :3]
        pose[:3, 3] = self.centre + rotation @ self._offset
        return pose


@dataclass
class Chain:
    """Paths one after another (all for the same tcp)."""

    segments: Sequence[CartesianPath]
    tcp: str = field(init=False)
    duration_s: float = field(init=False)

    def __post_init__(self):
        if not self.segments:
            raise MotionError("a chain of paths needs at least one segment")
        tcps = {s.tcp for s in self.segments}
        if len(tcps) != 1:
            raise MotionError(f"a chain mixes tool frames {sorted(tcps)}: follow them as separate motions")
        self.tcp = tcps.pop()
        self._starts = np.cumsum([0.0] + [s.duration_s for s in self.segments])
        self.duration_s = float(self._starts[-1])

    def segment_at(self, t: float) -> tuple[int, float]:
        i = int(np.searchsorted(self._starts, t, side="right") - 1)
        i = min(max(i, 0), len(self.segments) - 1)
        return i, t - self._starts[i]

    def pose_at(self, t: float) -> np.ndarray:
        i, local = self.segment_at(t)
        return self.segments[i].pose_at(local)


@dataclass
class JointLine:
    """A point-to-point move: the joints (rad) on a straight line in joint space from `start_rad` to `goal_rad`,
    timed by the joint that travels farthest, on a trapezoid of `speed_rad_s` and `accel_rad_s2`. The tool's path
    is not a line; what it buys is a move that no Cartesian singularity or straight-line reach stops."""

    start_rad: np.ndarray
    goal_rad: np.ndarray
    speed_rad_s: float = DEFAULT_JOINT_SPEED_RAD_S
    accel_rad_s2: float = DEFAULT_JOINT_ACCEL_RAD_S2
    duration_s: float = field(init=False)

    def __post_init__(self):
        self.start_rad = np.asarray(self.start_rad, dtype=float).copy()
        self.goal_rad = np.asarray(self.goal_rad, dtype=float).copy()
        if self.start_rad.shape != self.goal_rad.shape:
            raise MotionError(f"JointLine: start has {self.start_rad.size} joints and goal {self.goal_rad.size}")
        if not np.all(np.isfinite(self.goal_rad)):
            raise MotionError(f"JointLine: goal {self.goal_rad.tolist()} rad is not finite")
        _check_speed(self.speed_rad_s, "speed_rad_s")
        _check_speed(self.accel_rad_s2, "accel_rad_s2")
        self._span = float(np.max(np.abs(self.goal_rad - self.start_rad), initial=0.0))
        self.duration_s = trapezoid_duration(self._span, self.speed_rad_s, self.accel_rad_s2)

    def q_at(self, t: float) -> np.ndarray:
        if self._span <= 0.0:
            return self.goal_rad.copy()
        s = trapezoid_progress(t, self._span, self.speed_rad_s, self.accel_rad_s2) / self._span
        return self.start_rad + s * (self.goal_rad - self.start_rad)


def translated(pose: np.ndarray, offset_m) -> np.ndarray:
    """The same orientation, moved by a world-frame offset (metres)."""
    out = pose.copy()
    out[:3, 3] = pose[:3, 3] + np.asarray(offset_m, dtype=float)
    return out


def reciprocation(centre_pose: np.ndarray, direction, length_m: float, one_way_time_s: float,
                  tcp: str = "nozzle") -> Chain:
    """One reciprocation along `direction` (world, unit) over a segment of `length_m` centred on the pose:
    centre -> one end -> the other end -> centre. The one-way pass (end to end) takes `one_way_time_s`."""
    if one_way_time_s <= 0.0:
        raise MotionError(f"one_way_time_s = {one_way_time_s!r}: must be positive")
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    speed = length_m / one_way_time_s
    # A short ramp keeps the spray speed nearly constant along the arm, as a sprayer's sweep would be.
    accel = max(DEFAULT_ACCEL_M_S2, 4.0 * speed**2 / max(length_m, 1e-6))
    end_a = translated(centre_pose, d * length_m / 2.0)
    end_b = translated(centre_pose, -d * length_m / 2.0)
    return Chain([
        Line(centre_pose, end_a, speed, tcp, accel_m_s2=accel),
        Line(end_a, end_b, speed, tcp, accel_m_s2=accel),
        Line(end_b, centre_pose, speed, tcp, accel_m_s2=accel),
    ])


def cross_spray_path(world_T_nozzle: np.ndarray, arm_length_m: float, one_way_time_s: float,
                     reciprocations: int = 3, last_arm: str = "horizontal") -> Chain:
    """The paper's spray motion: three vertical and three horizontal reciprocations of arm length 2l.

    The nozzle stays at its distance r from the plate (the pose given, pointing at the cross centre) and moves
    in its own image plane: "vertical" along the tool's -y (up in the camera image), "horizontal" along the
    tool's x. The arms alternate so that both are fresh when the scan starts; `last_arm` is sprayed last
    (the one the first scan needs: horizontal for azimuth).
    """
    if reciprocations < 1:
        raise MotionError(f"reciprocations = {reciprocations!r}: must be at least 1")
    if last_arm not in ("horizontal", "vertical"):
        raise MotionError(f"last_arm = {last_arm!r}: allowed: horizontal, vertical")
    horizontal = world_T_nozzle[:3, 0]
    vertical = -world_T_nozzle[:3, 1]
    order = [vertical, horizontal] if last_arm == "horizontal" else [horizontal, vertical]
    segments: list = []
    for _ in range(reciprocations):
        for direction in order:
            segments.extend(reciprocation(world_T_nozzle, direction, arm_length_m, one_way_time_s).segments)
    return Chain(segments)


def follow_joints(arm, path: JointLine, rate_hz: float) -> None:
    """Stream a JointLine's set-points to `arm.servo_joints` at `rate_hz` (the arm in joint impedance)."""
    if rate_hz <= 0:
        raise MotionError(f"rate_hz = {rate_hz!r}: must be positive")
    dt = 1.0 / rate_hz
    n = max(1, int(np.ceil(path.duration_s / dt - 1e-9)))
    for k in range(1, n + 1):
        arm.servo_joints(path.q_at(min(k * dt, path.duration_s)), dt)


def follow(arm, path: CartesianPath, rate_hz: float = 100.0,
           on_tick: Callable[[float, np.ndarray], None] | None = None) -> None:
    """Stream a path's set-points to `arm.servo` at `rate_hz`; `on_tick(t, set_point)` runs after each one."""
    if rate_hz <= 0:
        raise MotionError(f"rate_hz = {rate_hz!r}: must be positive")
    dt = 1.0 / rate_hz
    n = max(1, int(np.ceil(path.duration_s / dt - 1e-9)))
    for k in range(1, n + 1):
        t = min(k * dt, path.duration_s)
        set_point = path.pose_at(t)
        arm.servo(set_point, dt, tcp=path.tcp)
        if on_tick is not None:
            on_tick(t, set_point)
