"""Poses of the procedure: the nominal ones, from what the robot knows before it looks (the stage's calibrated
frame), and the wiping's, planned on the estimated plane (`EstimatedPlane`, the stroke lines, the scoring view).

The robot knows where the stage stands (`world_T_stage`, x toward the robot) but not how the plate on it is
turned; it approaches along the stage's x axis, as the paper's robot starts square to the stage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiper_sim.config import Scenario
from wiper_sim.geometry import CameraIntrinsics, axis_angle, invert, look_at_rotation, make_pose
from wiper_sim.robot.interfaces import Frame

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


MIN_NORMAL_X = 0.1        # a normal whose stage-x component is at most this does not face the robot


@dataclass(frozen=True)
class EstimatedPlane:
    """The plate plane as the robot believes it: `world_T_plane` (z = estimated normal toward the robot,
    x horizontal, y up in the plane; origin at the stage origin, metres)."""

    world_T_plane: np.ndarray

    @classmethod
    def from_normal(cls, world_T_stage: np.ndarray, normal_stage) -> "EstimatedPlane":
        """The frame from a normal in the stage frame; refuses one that does not point toward the robot."""
        n = np.asarray(normal_stage, dtype=float).reshape(-1)
        if n.shape != (3,) or not np.isfinite(n).all() or np.linalg.norm(n) < 1e-9:
            raise ValueError(f"normal = {normal_stage!r}: must be a finite, non-zero 3-vector in the stage frame")
        n = n / np.linalg.norm(n)
        if n[0] <= MIN_NORMAL_X:
            raise ValueError(f"normal = {np.round(n, 4).tolist()} (stage frame): its x component {n[0]:.3f} must "
                             f"exceed {MIN_NORMAL_X}: the plane's normal must point toward the robot (stage +x)")
        up = np.array([0.0, 0.0, 1.0])
        x = np.cross(up, n)
        x /= np.linalg.norm(x)
        y = np.cross(n, x)
        stage_T_plane = make_pose(np.column_stack([x, y, n]))
        return cls(world_T_stage @ stage_T_plane)

    @property
    def normal(self) -> np.ndarray:
        """The estimated normal in the world frame (unit, toward the robot)."""
        return self.world_T_plane[:3, 2]

    def point(self, x_mm: float, y_mm: float, height_m: float = 0.0) -> np.ndarray:
        """World point (m) at plane coordinates (mm), `height_m` out of the plane along the normal."""
        local = np.array([x_mm / 1000.0, y_mm / 1000.0, height_m, 1.0])
        return (self.world_T_plane @ local)[:3]

    def facing_pose(self, x_mm: float, y_mm: float, height_m: float) -> np.ndarray:
        """A tcp pose `height_m` in front of a plane point, z into the plane, x along the plane's x, y down."""
        r = self.world_T_plane[:3, :3]
        rotation = np.column_stack([r[:, 0], -r[:, 1], -r[:, 2]])
        return make_pose(rotation, self.point(x_mm, y_mm, height_m))

    def wiper_pose(self, x_mm: float, y_mm: float, depth_m: float) -> np.ndarray:
        """world_T_wiper with the pad face `depth_m` behind the plane (depth > 0 presses into it)."""
        return self.facing_pose(x_mm, y_mm, -depth_m)

    def to_plane_mm(self, points_world: np.ndarray) -> np.ndarray:
        """Plane coordinates (N, 2) in mm of world points (N, 3) in m."""
        pts = np.atleast_2d(points_world)
        local = (invert(self.world_T_plane) @ np.column_stack([pts, np.ones(len(pts))]).T).T
        return local[:, :2] * 1000.0

    def back_project(self, pixels: np.ndarray, frame: Frame) -> np.ndarray:
        """Plane coordinates (N, 2) mm where the rays of pixels (N, 2) (u, v) of `frame` meet the plane."""
        k = frame.intrinsics
        px = np.atleast_2d(np.asarray(pixels, dtype=float))
        rays_cam = np.column_stack([(px[:, 0] - k.cx) / k.fx, (px[:, 1] - k.cy) / k.fy, np.ones(len(px))])
        rays = rays_cam @ frame.world_T_cam[:3, :3].T
        origin = frame.world_T_cam[:3, 3]
        n = self.normal
        t = ((self.world_T_plane[:3, 3] - origin) @ n) / (rays @ n)
        return self.to_plane_mm(origin + rays * t[:, None])

    def project_to_image(self, plane_mm: np.ndarray, frame: Frame) -> np.ndarray:
        """Pixels (N, 2) of plane points (N, 2) mm in `frame` (points behind the camera are dropped)."""
        pts = np.array([self.point(x, y) for x, y in np.atleast_2d(plane_mm)])
        cam = (invert(frame.world_T_cam) @ np.column_stack([pts, np.ones(len(pts))]).T).T[:, :3]
        cam = cam[cam[:, 2] > 1e-6]
        return frame.intrinsics.project(cam) if len(cam) else np.zeros((0, 2))


def stain_line(scenario: Scenario) -> tuple[float, float, float]:
    """The paper's stroke: the stain's centre line along the estimated x, stain length + pad length long."""
    ink, w = scenario.ink, scenario.wipe
    half = (ink.length_mm + w.pad_length_mm) / 2.0
    return ink.centre_x_mm - half, ink.centre_x_mm + half, ink.centre_y_mm


def plan_lines(points_mm: np.ndarray, pad_length_mm: float, pad_width_mm: float,
               plate_half_mm: float) -> list[tuple[float, float, float]]:
    """Stroke lines (x_a, x_b, y) in plane mm over remaining ink points (N, 2) plane mm.

    Points are split into lanes across the stroke (a lane is 0.8 pad widths tall, so neighbouring lanes overlap)
    and, within a lane, into runs wherever two points are more than a pad length apart along x. Each run gets a
    line through its points' median y that carries the pad's centre half a pad length past both ends of the run,
    clipped so that the pad stays on the plate.
    """
    if len(points_mm) == 0:
        return []
    lines = []
    lane_h = 0.8 * pad_width_mm
    y = points_mm[:, 1]
    n_lanes = max(1, int(np.ceil((y.max() - y.min()) / lane_h)))
    edges = np.linspace(y.min(), y.max() + 1e-6, n_lanes + 1)
    limit = plate_half_mm - pad_length_mm / 2.0
    for lo, hi in zip(edges[:-1], edges[1:]):
        lane = points_mm[(y >= lo) & (y < hi)] if hi < edges[-1] else points_mm[(y >= lo) & (y <= hi)]
        if len(lane) == 0:
            continue
        xs = np.sort(lane[:, 0])
        breaks = np.flatnonzero(np.diff(xs) > pad_length_mm)
        starts = np.concatenate([[0], breaks + 1])
        ends = np.concatenate([breaks, [len(xs) - 1]])
        y_line = float(np.median(lane[:, 1]))
        for i0, i1 in zip(starts, ends):
            xa = float(np.clip(xs[i0] - pad_length_mm / 2.0, -limit, limit))
            xb = float(np.clip(xs[i1] + pad_length_mm / 2.0, -limit, limit))
            if xb - xa < pad_length_mm / 2.0:
                xa, xb = xa - pad_length_mm / 4.0, xb + pad_length_mm / 4.0
            lines.append((xa, xb, y_line))
    return lines


# --------------------------------------------------------------------------------------------- reach and views

VIEW_TILTS_DEG = (0.0, 10.0, -10.0, 20.0, -20.0, 30.0, -30.0, 40.0, -40.0)  # the scoring view's turns off square
VIEW_DISTANCE_FACTORS = (1.0, 0.9, 0.8, 1.15)  # the scoring view's distances, times WipeConfig.scoring_distance_mm
VIEW_WRIST_MARGIN_RAD = 0.2  # a view whose IK has |A6| below this is refused: A5 and A7 align, the wrist spins
VIEW_IMAGE_MARGIN_PX = 4.0           # the stain (grown by half the ROI margin) must project this far inside


def reach_error(arm, world_T_tcp: np.ndarray, tcp: str, seeds_q=(), wrist_margin_rad: float = 0.0) -> str | None:
    """Why the arm cannot put `tcp` at `world_T_tcp`, or None where it can (or cannot tell).

    An arm that plans (the twin's `solve_ik`, a full IK that refuses a pose outside the iiwa's reach or joint
    limits) is asked from its current joints and then from each of `seeds_q` (joint positions it has been at, e.g.
    its contacts: a local IK can miss a reachable pose from far away); with `wrist_margin_rad`, a solution with
    |A6| below it (the wrist singularity of the iiwa, where a Cartesian move spins A5 and A7) counts as refused. An
    arm without a planner (the physical cell: its controller refuses an unreachable set-point itself) is taken to
    reach the pose."""
    solve = getattr(arm, "solve_ik", None)
    if solve is None:
        return None
    why = None
    for q_init in (None, *seeds_q):
        try:
            q = np.asarray(solve(world_T_tcp, tcp) if q_init is None else solve(world_T_tcp, tcp, q_init))
        except (RuntimeError, ValueError) as exc:
            why = why or str(exc)
            continue
        if q.size < 7 or abs(q[5]) >= wrist_margin_rad:
            return None
        why = why or f"the IK solution has A6 = {np.degrees(q[5]):.1f} deg, within the wrist singularity margin"
    return why


def stain_corners_mm(scenario: Scenario, margin_mm: float) -> np.ndarray:
    """The nominal stain's rectangle grown by margin_mm, as 4 plane points (mm)."""
    ink = scenario.ink
    hx, hy = ink.length_mm / 2 + margin_mm, ink.width_mm / 2 + margin_mm
    return np.array([[ink.centre_x_mm + sx * hx, ink.centre_y_mm + sy * hy] for sx in (-1, 1) for sy in (-1, 1)])


def view_pose(plane: "EstimatedPlane", x_mm: float, y_mm: float, distance_m: float, up_deg: float,
              side_deg: float) -> np.ndarray:
    """world_T_camera looking at a plane point from `distance_m`, the view turned off the estimated normal by
    `up_deg` about the plane's x axis (> 0 lowers the camera) and `side_deg` about its y axis; the camera's x stays
    along the plane's x as far as the turn allows (y down)."""
    r = plane.world_T_plane[:3, :3]
    turn = axis_angle(r[:, 1], np.deg2rad(side_deg)) @ axis_angle(r[:, 0], np.deg2rad(up_deg))
    square = plane.facing_pose(x_mm, y_mm, 0.0)
    rotation = turn @ square[:3, :3]
    return make_pose(rotation, square[:3, 3] - rotation[:, 2] * distance_m)


def _in_image(plane: "EstimatedPlane", world_T_cam: np.ndarray, intrinsics: CameraIntrinsics,
              points_mm: np.ndarray) -> bool:
    pts = np.array([plane.point(x, y) for x, y in points_mm])
    cam = (invert(world_T_cam) @ np.column_stack([pts, np.ones(len(pts))]).T).T[:, :3]
    if np.any(cam[:, 2] <= 1e-6):
        return False
    px = intrinsics.project(cam)
    m = VIEW_IMAGE_MARGIN_PX
    return bool(np.all((px >= m) & (px <= [intrinsics.width - 1 - m, intrinsics.height - 1 - m])))


def scoring_views(plane: "EstimatedPlane", scenario: Scenario, arm, intrinsics: CameraIntrinsics,
                  refused: list[str]):
    """The scoring view's candidates, planned on the estimated plane, best first: the camera aimed at the nominal
    stain's centre, square to the plane at the distances of VIEW_DISTANCE_FACTORS in turn (scoring_distance_mm
    first, then closer, where the stain still fits the image), then turned off square (VIEW_TILTS_DEG, the
    smallest turn first) at each distance. A view near the wrist singularity counts as out of reach. Yields
    (world_T_camera, {"up_deg", "side_deg", "distance_mm"}) for those where the stain (grown by half the ROI margin)
    fits the image and `reach_error` finds none; the reasons of the first few the arm cannot reach go into
    `refused`."""
    ink, w = scenario.ink, scenario.wipe
    corners = stain_corners_mm(scenario, w.roi_margin_mm / 2.0)
    turns = sorted(((u, s) for u in VIEW_TILTS_DEG for s in VIEW_TILTS_DEG), key=lambda t: (np.hypot(*t), abs(t[1])))
    for up, side in turns:
        for factor in VIEW_DISTANCE_FACTORS:
            distance_m = w.scoring_distance_mm / 1000.0 * factor
            pose = view_pose(plane, ink.centre_x_mm, ink.centre_y_mm, distance_m, up, side)
            if not _in_image(plane, pose, intrinsics, corners):
                continue
            why = reach_error(arm, pose, "camera", wrist_margin_rad=VIEW_WRIST_MARGIN_RAD)
            if why is None:
                yield pose, {"up_deg": up, "side_deg": side, "distance_mm": round(distance_m * 1000.0, 1)}
            elif len(refused) < 3:
                refused.append(f"up {up:g} deg, side {side:g} deg, {distance_m * 1000:.0f} mm: {why}")


# --------------------------------------------------------------------------------------------- plane from contacts


def plane_normal_through(points_world: np.ndarray, world_T_stage: np.ndarray) -> np.ndarray:
    """The normal (stage frame, unit, toward the robot: stage +x) of the least-squares plane through >= 3
    non-collinear world points (N, 3) m: the smallest singular vector of the centred points."""
    pts = np.asarray(points_world, dtype=float).reshape(-1, 3)
    if len(pts) < 3:
        raise ValueError(f"points_world: {len(pts)} points; a plane needs at least 3")
    centred = pts - pts.mean(axis=0)
    _, sing, vt = np.linalg.svd(centred)
    if sing[1] < 1e-4 * max(sing[0], 1e-12):
        raise ValueError(f"points_world are collinear (singular values {np.round(sing, 6).tolist()}): no plane")
    normal_stage = world_T_stage[:3, :3].T @ vt[2]
    return normal_stage if normal_stage[0] > 0 else -normal_stage


def probe_points_mm(scenario: Scenario) -> list[tuple[float, float]]:
    """Where the closed loop touches the plate to measure it (plane mm): a triangle around the stain, 0.8 of its
    length apart along x and PROBE_SPAN_Y_MM across it, kept so that the pad stays on the plate."""
    ink, w = scenario.ink, scenario.wipe
    limit_x = scenario.plate.size_mm / 2.0 - w.pad_length_mm / 2.0
    limit_y = scenario.plate.size_mm / 2.0 - w.pad_width_mm / 2.0
    dx, dy = 0.4 * ink.length_mm, PROBE_SPAN_Y_MM / 2.0
    pts = [(ink.centre_x_mm - dx, ink.centre_y_mm - dy), (ink.centre_x_mm + dx, ink.centre_y_mm - dy),
           (ink.centre_x_mm, ink.centre_y_mm + dy)]
    return [(float(np.clip(x, -limit_x, limit_x)), float(np.clip(y, -limit_y, limit_y))) for x, y in pts]


PROBE_SPAN_Y_MM = 60.0  # the probe triangle's height across the stroke
