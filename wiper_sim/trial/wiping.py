"""The wiping phase (paper, sections III-B and IV-B): align with the estimated plane, make contact, wipe, score.

Only the interfaces are used (arm, camera, clock); the simulator's ground truth (`truth`) flows only into scoring
and the force statistics' "true" columns. The robot knows:
- the stage's calibrated frame `world_T_stage` (x toward the robot, z up; docs/CONTRACTS.md),
- the plane's estimated normal `normal_stage` (stage frame, pointing toward the robot), the plane passing through
  the stage origin (both stage hinges pass through the plate's front-face centre),
- where it painted the stain on the plate (InkConfig: centre, length, width, in plate mm) and its own tool
  (WipeConfig.pad_length_mm x pad_width_mm).

The estimated plane frame `world_T_plane` (see `EstimatedPlane`): origin at the stage origin, z = the estimated
normal, x = horizontal in the plane (the plate's right as seen from the robot), y = z × x (up in the plane).
Plane coordinates (x_mm, y_mm) are the robot's guess of plate coordinates. A "depth" (m) is how far a wiper
set-point lies behind the estimated plane along -z: 0 on the plane, > 0 pressed into it.

Control: the arm wipes in its Cartesian impedance mode (WipeConfig.cartesian_stiffness_n_per_m, isotropic,
≤ 5000 N/m), so that arm + sponge (2000 N/m) give about 860 N/m along the normal: soft enough that a fixed depth
on a plane 5.8° off loses contact at one end and presses hard but below the 15 N limit at the other (the paper's
robot without regulation), and stiff enough to track the line. Modes:
- "unregulated": approach until contact, press `press_depth_mm` further, then follow the estimated plane at that
  fixed depth (the tool's compliance alone);
- "regulated": the depth along the tool axis is changed every control tick by `robot.force.BandRegulator` to keep
  F_n = -f_z (the joint-torque estimate) within [band_min_n, band_max_n];
- "closed_loop": first re-estimate the plane from contact (`_measure_plane`: touch probes at three points
  around the stain, the plane through the arm's measured wiper positions, twice), then regulated round trips on
  that plane, then look (the scoring view), find the remaining ink (segmentation back-projected onto the plane),
  wipe round trips over what is left, until the camera's α reaches `target_alpha_pct` or `stroke_budget` extra
  strokes (one-way passes) are used.
Reach (trial/poses.py): before the phase moves, the paper's line (ends and centre, at the standoff and on the
plane) and a scoring view are checked with the arm's planner where it has one; the scoring view is aimed at the
nominal stain on the estimated plane, square where the arm reaches that, else closer or turned off square; a
phase with no reachable line or view is refused (`WipingRefused`, a TrialRefused: the trial's status says why).
The arm travels to a view on a straight line; where that stops short of every candidate (the wrist singularity, A6
through 0, on the way from the scan's end at az -40), it makes a point-to-point move to the first one's joints, on
an arm that plans and takes joint set-points (the twin's; `_Wiper.reach_by_joints`). The record's
`scoring_view.travel` says which, and `scoring_views_refused` why the candidates before it were passed over.
Wrist (trial/wrist.py): the symmetric pad's roll about its axis (0, or π where roll 0 nears an axis limit over the
line) is chosen per phase at the scoring view; its half turns are made in joint impedance: there, before contact,
and in the closed loop around each look.
Safety: an estimated F_n above `force_limit_n` stops the motion and retracts along the normal.
Force statistics (WipingResult.force_stats): the estimate per tick, the truth raw at every physics step.
"""

from __future__ import annotations

import time
from contextlib import contextmanager

import numpy as np

from wiper_sim.config import Scenario
from wiper_sim.geometry import angle_between_deg
from wiper_sim.perception.ink import MIN_BLUENESS_DN, coverage_blueness, ink_scores, segment_ink
from wiper_sim.robot.force import BandRegulator
from wiper_sim.robot.interfaces import CartesianStiffness, ControlMode, Frame
from wiper_sim.robot.joint_limits import joint_at_axis_limit
from wiper_sim.robot.motion import JointLine, Line, follow_joints, trapezoid_duration, trapezoid_progress
from wiper_sim.robot.devices import Devices
from wiper_sim.trial.active_vapor import TrialRefused
from wiper_sim.trial.force_calibration import CalibratedArm, calibrated_arm
from wiper_sim.trial.poses import (EstimatedPlane, plan_lines, plane_normal_through, probe_points_mm,  # noqa: F401
                                  reach_error, scoring_views, stain_corners_mm, stain_line)
from wiper_sim.trial.poses import VIEW_WRIST_MARGIN_RAD
from wiper_sim.trial.wiping_result import ForceTrace, Look, WipingResult
from wiper_sim.trial.wrist import (A3, A6, WIPER_ROLLS_RAD, WristTurn, choose_wiper_roll, half_turn_seed, line_poses,
                                  rolled, wrist_flip_seed)

TRAVEL_SPEED_M_S = 0.10   # free-space moves between views and strokes
RETRACT_SPEED_M_S = 0.05  # leaving the plate along the normal
SETTLE_S = 0.3            # hold before a scoring photo
STROKE_ACCEL_M_S2 = 0.5   # stroke speed ramps (as motion.DEFAULT_ACCEL_M_S2)
VIEW_REACHED_MM = 10.0    # the camera settled farther than this from the scoring view did not reach it
TRAVEL_ELBOW_MAX_DEG = 20.0  # a point-to-point move's goal keeps the elbow A3 this near 0 (the servo's E1)
PROBE_ROUNDS = 2          # touch probes: at least this many rounds of three contacts re-estimate the plane
PROBE_MAX_ROUNDS = 4      # and at most this many, while a round still turns it
PROBE_CONVERGED_DEG = 1.0  # a round that turns the plane by no more is the last
# The tilt (deg) a probe's clearance allows for where the estimate is the model's (the closed loop) and after a first
# round through three contacts (measured: within 0.5 deg, tests/test_wiping_poses.py).
PROBE_SETTLED_TILT_DEG = 5.0


class WipingError(RuntimeError):
    """The wiping phase could not go on (no contact within the travel, an unreachable pose)."""


class WipingRefused(WipingError, TrialRefused):
    """A planned pose of the wiping phase (scoring view, stroke) is out of the arm's reach: refused before moving."""


class SafetyStop(RuntimeError):
    """F_n passed the force limit; carries the reason."""


# --------------------------------------------------------------------------------------------- the phase


class _Wiper:
    """The state of one wiping phase: devices, plane, depth, trace; small steps the modes are built from."""

    def __init__(self, devices: Devices, scenario: Scenario, plane: EstimatedPlane, truth):
        self.d = devices
        self.arm = calibrated_arm(devices.arm, scenario)  # the estimate through a stated or fitted map, or refused
        self.s = scenario
        self.w = scenario.wipe
        self.plane = plane
        self.truth = truth
        self.dt = 1.0 / scenario.physics.control_rate_hz
        self.trace = ForceTrace()
        self.depth_m = -self.w.standoff_mm / 1000.0
        self.contact_depth_m: float | None = None
        self.strokes_done = 0
        self.min_blueness: float | None = None  # the ink threshold (DN), fixed by the first look
        self.view_pose: np.ndarray | None = None  # the scoring view (world_T_camera), planned at the first look
        self.view: dict = {}
        self.views = None  # poses.scoring_views, started at the first plan
        self.roi: tuple | None = None
        self.contacts_q: list = []  # the arm's joint positions at the last contacts
        self.wrist = WristTurn()  # the phase's wiper roll (trial/wrist.py)
        self.view_refused: list[str] = []
        self.contact_stiffness: CartesianStiffness | None = None  # set while in Cartesian impedance (contact_mode)
        self.regulator = BandRegulator(self.w.band_min_n, self.w.band_max_n, self.w.regulator_gain_mm_s_per_n,
                                       self.w.regulator_max_speed_mm_s, self.w.regulator_hold_fraction)

    # -------------------------------------------------- sensing
    def normal_force(self, phase: str, steady: int = -1) -> float:
        """Estimated F_n = -f_z at the wiper (N); records it with the true one; raises SafetyStop above the limit."""
        est = self.record_force(phase, steady)
        if est > self.w.force_limit_n:
            raise SafetyStop(f"F_n = {est:.2f} N (joint-torque estimate) exceeded wipe.force_limit_n = "
                             f"{self.w.force_limit_n:g} N during {phase} at t = {self.d.clock.now():.2f} s")
        if (past := joint_at_axis_limit(self.arm.joint_positions())) is not None:
            # An iiwa stops at its axis limits; on the stop the estimate would read the stop's torque as force.
            raise SafetyStop(f"{past} during {phase} at t = {self.d.clock.now():.2f} s: the arm stops, as an iiwa "
                             f"does there (the force estimate would carry the stop's torque)")
        return est

    def wiper_pose(self, x_mm: float, y_mm: float, depth_m: float) -> np.ndarray:
        """world_T_wiper on the estimated plane (EstimatedPlane.wiper_pose) turned by the phase's roll."""
        return rolled(self.plane.wiper_pose(x_mm, y_mm, depth_m), self.wrist.roll_rad)

    def plan_roll(self, line: tuple[float, float, float]) -> dict:
        """Choose the phase's wiper roll over a line (trial/wrist.py) from the joints now; the record's entries."""
        roll_rad, margins = choose_wiper_roll(self.arm, line_poses(self.plane, line, self.w.standoff_mm / 1000.0),
                                              self.arm.joint_positions())
        self.wrist = WristTurn(roll_rad)
        return {"wiper_roll_deg": round(float(np.degrees(roll_rad)), 1)} | margins

    def turn_wrist(self, x_mm: float, y_mm: float, turned: bool) -> None:
        """To (`turned`: for contact) or from (for a look) the half turn, above a plane point (wrist.WristTurn),
        always in joint impedance: in Cartesian impedance nothing holds the wrist's null space, and a half turn
        could carry A5 or A7 onto its stop (the closed loop turns back for each look while in contact mode)."""
        moves = self.wrist.moves(self.arm, self.plane.wiper_pose(x_mm, y_mm, -self.w.standoff_mm / 1e3), turned)
        if moves:
            with self.joint_impedance():
                for pose in moves:
                    self.move_to(pose, "wiper")

    @contextmanager
    def joint_impedance(self):
        """Joint impedance for a free move inside the block; contact mode, if on, comes back after it."""
        in_contact_mode = self.contact_stiffness is not None
        if in_contact_mode:
            self.d.arm.set_control_mode(ControlMode.JOINT_IMPEDANCE)
        yield
        if in_contact_mode:
            self.d.arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, self.contact_stiffness)

    def contact_mode(self, on: bool) -> None:
        """Cartesian impedance at WipeConfig's stiffness for contact (`on`), else joint impedance."""
        self.contact_stiffness = (CartesianStiffness((self.w.cartesian_stiffness_n_per_m,) * 3,
                                                     (self.w.rotational_stiffness_nm_per_rad,) * 3, 0.7)
                                  if on else None)
        self.d.arm.set_control_mode(*((ControlMode.CARTESIAN_IMPEDANCE, self.contact_stiffness) if on else
                                      (ControlMode.JOINT_IMPEDANCE,)))

    def tick(self, x_mm: float, y_mm: float, phase: str, steady: int = -1) -> float:
        self.arm.servo(self.wiper_pose(x_mm, y_mm, self.depth_m), self.dt, "wiper")
        return self.normal_force(phase, steady)

    # -------------------------------------------------- free-space moves
    def move_to(self, world_T_tcp: np.ndarray, tcp: str, speed_m_s: float = TRAVEL_SPEED_M_S,
                record_phase: str | None = None) -> None:
        """A straight line of `tcp` to a pose; with `record_phase`, the forces go into the trace (no limit)."""
        line = Line(self.arm.tool_pose(tcp), world_T_tcp, speed_m_s, tcp)
        n = max(1, int(np.ceil(line.duration_s / self.dt)))
        for k in range(1, n + 1):
            self.arm.servo(line.pose_at(min(k * self.dt, line.duration_s)), self.dt, tcp)
            if record_phase is not None:
                self.record_force(record_phase)

    def off_mm(self, world_T_tcp: np.ndarray, tcp: str) -> float:
        """How far (mm) the arm's measured `tcp` is from `world_T_tcp`."""
        return float(np.linalg.norm(self.arm.tool_pose(tcp)[:3, 3] - world_T_tcp[:3, 3])) * 1000.0

    def reach_by_joints(self, world_T_camera: np.ndarray, view: dict, q_start: np.ndarray) -> bool:
        """The last resort where no straight line reached a view: a point-to-point move to the first candidate's
        joints (travel_goal, sought from where its line began); whether the camera got there. A straight line
        stalls at the wrist singularity: at az -40 from the scan's end the square view's joints flip A6 from -42
        to +63 deg. Only the last resort: wiping from a view reached this way when a later candidate's line
        would have reached it crossed the singularity mid-stroke at az -20, el +10 (true force up to 15 N)."""
        if (q_goal := self.travel_goal(world_T_camera, "camera", q_start)) is None:
            return False
        self.view_pose, self.view = world_T_camera, dict(view, travel="joint space (no straight line reached a view)")
        self.travel_to_joints(q_goal)
        self.arm.servo(world_T_camera, SETTLE_S, "camera")
        if (off_mm := self.off_mm(world_T_camera, "camera")) <= VIEW_REACHED_MM:
            return True
        self.view_refused.append(f"{self.view}: the arm stopped {off_mm:.1f} mm short")
        self.view_pose = None
        return False

    def can_travel(self) -> bool:
        """Whether the arm plans (`solve_ik`) and takes joint set-points (`servo_joints`): the twin's does."""
        return getattr(self.arm, "solve_ik", None) is not None and getattr(self.arm, "servo_joints", None) is not None

    def travel_goal(self, world_T_tcp: np.ndarray, tcp: str, q_start: np.ndarray) -> np.ndarray | None:
        """The joints of a point-to-point move to `tcp` at a pose, or None: the planner's solutions sought from
        `q_start`, from it with the wrist in its other branch (wrist.wrist_flip_seed) and from the joints now, kept
        where the elbow A3 is within TRAVEL_ELBOW_MAX_DEG of 0 and A6 is off the wrist singularity
        (poses.VIEW_WRIST_MARGIN_RAD); the one with the elbow nearest 0. None where the arm cannot travel."""
        if not self.can_travel():
            return None
        solutions = []
        for seed in (q_start, wrist_flip_seed(q_start), self.arm.joint_positions()):
            try:
                solutions.append(np.asarray(self.arm.solve_ik(world_T_tcp, tcp, seed)))
            except (RuntimeError, ValueError):
                continue
        # The Cartesian moves after it hold the elbow (A3, KUKA's E1) at 0: a solution with the elbow swung far
        # out would have them swivel it back, and the tool would leave the view (309 mm at az -40, el +10).
        solutions = [q for q in solutions if q.size == 7 and abs(np.degrees(q[A3])) <= TRAVEL_ELBOW_MAX_DEG
                     and abs(q[A6]) >= VIEW_WRIST_MARGIN_RAD]
        return min(solutions, key=lambda q: abs(q[A3])) if solutions else None

    def travel_to_joints(self, q_goal: np.ndarray) -> None:
        """A point-to-point move (robot.motion.JointLine) to `q_goal` (rad), in joint impedance (contact mode, if
        on, comes back after it)."""
        with self.joint_impedance():
            follow_joints(self.arm, JointLine(self.arm.joint_positions(), q_goal), 1.0 / self.dt)

    def record_force(self, phase: str, steady: int = -1) -> float:
        """Record the estimated and true F_n (N) without the safety check; returns the estimate. Where the truth
        gives the physics steps' true pad force, the steps since the last record go into the trace with `phase`."""
        est = float(-self.arm.wrench("wiper")[2])
        true = float(-self.truth.contact_wrench("wiper")[2]) if self.truth is not None else float("nan")
        self.trace.add(self.d.clock.now(), phase, est, true, steady)
        if (steps := getattr(self.truth, "contact_force_steps", None)) is not None:
            self.trace.add_steps(steps(), phase, steady)
        return est

    def look(self) -> Look:
        """The scoring view (poses.plan_scoring_view, planned once on the estimated plane: aimed at the nominal
        stain, square to the plane where the arm reaches that); the ink pixels in the stain's ROI.

        The first look fixes the ink threshold (`coverage_blueness` of the stain as painted); every later
        look counts with the same threshold.
        """
        self.turn_wrist(*self.plane.to_plane_mm(self.arm.tool_pose("wiper")[:3, 3])[0], turned=False)
        first = None  # the first candidate the straight line stopped short of: (pose, view, joints it began at)
        while True:  # the arm's own controller may stop short of a view the planner reaches: the next one
            try:
                pose = self.plan_view()
            except WipingRefused:
                if first is None or not self.reach_by_joints(*first):
                    raise
                break
            q_start = self.arm.joint_positions()
            self.move_to(pose, "camera")
            self.arm.servo(pose, SETTLE_S, "camera")
            off_mm = self.off_mm(pose, "camera")
            if off_mm <= VIEW_REACHED_MM:
                self.view.setdefault("travel", "straight line")
                break
            first = first or (pose, dict(self.view), q_start)
            self.view_refused.append(f"{self.view}: the arm stopped {off_mm:.1f} mm short")
            self.view_pose = None
        frame = self.d.camera.frame()
        roi = self.roi = self.roi or self.stain_roi(frame)  # every look counts the first look's pixels
        if self.min_blueness is None:
            found = segment_ink(frame.image, "color", roi)
            if not found.any():
                raise WipingError(f"the scoring view finds no ink in the stain's ROI {roi} (px) before wiping "
                                  f"(view {self.view})")
            self.min_blueness = max(MIN_BLUENESS_DN, coverage_blueness(frame.image, found))
        mask = segment_ink(frame.image, "color", roi, min_blueness=self.min_blueness)
        return Look(frame, mask, roi, int(np.count_nonzero(mask)))

    def plan_view(self) -> np.ndarray:
        """The scoring view's pose (the next of poses.scoring_views); refuses the phase where none is left."""
        if self.view_pose is None:
            if self.views is None:
                self.views = scoring_views(self.plane, self.s, self.arm, self.d.camera.intrinsics, self.view_refused)
            self.view_pose, self.view = next(self.views, (None, {}))
            if self.view_pose is None:
                raise WipingRefused("no scoring view of the stain on the estimated plane is reachable: "
                                    + "; ".join(self.view_refused or ["the stain fits the image from no candidate"]))
        return self.view_pose

    def reach_lines(self, lines, rolls_rad=None) -> tuple[list, list[str]]:
        """The lines whose ends and centre the wiper reaches at the standoff and on the estimated plane (checked
        before moving, poses.reach_error) with any of `rolls_rad` (default: the phase's roll), and the reasons for
        the others (the first roll's)."""
        ok, refused = [], []
        for line in lines:
            whys = [self._line_unreached(line, roll) for roll in
                    ((self.wrist.roll_rad,) if rolls_rad is None else rolls_rad)]
            (ok.append(line) if not all(whys) else
             refused.append(f"line ({line[0]:.0f}, {line[1]:.0f}, {line[2]:.0f}) mm: {whys[0]}"))
        return ok, refused

    def _line_unreached(self, line: tuple[float, float, float], roll_rad: float) -> str | None:
        """Why the wiper turned by `roll_rad` misses a line's ends or centre (the first reason), or None; the half
        turn is also sought from the joints now with A7 turned by π (wrist.half_turn_seed)."""
        xa, xb, y = line
        seeds = list(self.contacts_q)
        if roll_rad != 0.0 and (q_now := self.arm.joint_positions()) is not None:
            seeds.append(half_turn_seed(q_now))
        for x in (xa, 0.5 * (xa + xb), xb):
            for depth in (-self.w.standoff_mm / 1000.0, 0.0):
                pose = rolled(self.plane.wiper_pose(x, y, depth), roll_rad)
                if (why := reach_error(self.arm, pose, "wiper", seeds)):
                    return why
        return None

    def stain_roi(self, frame: Frame) -> tuple[int, int, int, int]:
        """Bounding box (x0, y0, x1, y1) px of the nominal stain grown by roi_margin_mm, on the estimated plane."""
        corners = stain_corners_mm(self.s, self.w.roi_margin_mm)
        px = self.plane.project_to_image(corners, frame)
        w, h = frame.intrinsics.width, frame.intrinsics.height
        if len(px) < 4:
            raise WipingError("the scoring view does not see the stain region: it lies behind the camera")
        x0, y0 = np.clip(np.floor(px.min(0)), 0, [w - 1, h - 1]).astype(int)
        x1, y1 = np.clip(np.ceil(px.max(0)) + 1, 1, [w, h]).astype(int)
        if x1 <= x0 or y1 <= y0:
            raise WipingError(f"the stain region projects outside the {w}x{h} image: {px.round(1).tolist()}")
        return int(x0), int(y0), int(x1), int(y1)

    # -------------------------------------------------- contact
    def approach(self, x_mm: float, y_mm: float, clearance_m: float = 0.0) -> None:
        """From the standoff (plus `clearance_m`, m), move along the estimated normal until F_n passes the contact
        threshold; the travel allowed past the estimated plane grows by the same clearance."""
        self.depth_m = -(self.w.standoff_mm / 1000.0 + clearance_m)
        self.turn_wrist(x_mm, y_mm, turned=True)
        self.move_to(self.wiper_pose(x_mm, y_mm, self.depth_m), "wiper")
        self.arm.servo(self.wiper_pose(x_mm, y_mm, self.depth_m), SETTLE_S, "wiper")
        step = self.w.approach_speed_mm_s / 1000.0 * self.dt
        travel_mm = self.w.standoff_mm + self.w.max_travel_mm + 2000.0 * clearance_m
        limit = self.depth_m + travel_mm / 1000.0
        while self.tick(x_mm, y_mm, "approach") < self.w.contact_threshold_n:
            if self.depth_m >= limit:
                raise WipingError(f"no contact: the wiper travelled {travel_mm:g} mm along the estimated normal "
                                  f"(wipe.max_travel_mm = {self.w.max_travel_mm:g} mm past the estimated plane, and "
                                  f"{1000.0 * clearance_m:.0f} mm of probe clearance) without F_n reaching "
                                  f"wipe.contact_threshold_n = {self.w.contact_threshold_n:g} N")
            self.depth_m += step
        self.contact_depth_m = self.depth_m
        self.contacts_q = [self.arm.joint_positions(), *self.contacts_q[:2]]  # IK seeds for the reach checks

    def press(self, x_mm: float, y_mm: float, regulated: bool) -> None:
        """Unregulated: go `press_depth_mm` deeper and hold; regulated: let the regulator bring F_n into the band."""
        if not regulated:
            goal = self.contact_depth_m + self.w.press_depth_mm / 1000.0
            step = self.w.approach_speed_mm_s / 1000.0 * self.dt
            while self.depth_m < goal:
                self.depth_m = min(goal, self.depth_m + step)
                self.tick(x_mm, y_mm, "press")
            for _ in range(int(SETTLE_S / self.dt)):
                self.tick(x_mm, y_mm, "press")
            return
        settled = 0
        for _ in range(int(3.0 / self.dt)):
            f = self.tick(x_mm, y_mm, "press")
            self.regulate(f)
            settled = settled + 1 if abs(f - self.regulator.middle_n) < 1.0 else 0
            if settled * self.dt >= SETTLE_S:
                break

    def regulate(self, fn: float) -> None:
        """One BandRegulator step on the depth, kept within max_travel_mm of the first contact."""
        self.depth_m += self.regulator.depth_step_mm(fn, self.dt) / 1000.0
        span = self.w.max_travel_mm / 1000.0
        self.depth_m = float(np.clip(self.depth_m, self.contact_depth_m - span, self.contact_depth_m + span))

    def stroke(self, x0: float, x1: float, y_mm: float, regulated: bool) -> None:
        """One pass in contact from plane x0 to x1 (mm) at plane y, at WipeConfig.speed_mm_s."""
        length = abs(x1 - x0) / 1000.0
        speed = self.w.speed_mm_s / 1000.0
        duration = trapezoid_duration(length, speed, STROKE_ACCEL_M_S2)
        sign = 1.0 if x1 >= x0 else -1.0
        n = max(1, int(np.ceil(duration / self.dt)))
        ramp_s = speed / STROKE_ACCEL_M_S2  # the constant-speed part lies between the ramps
        self.strokes_done += 1
        for k in range(1, n + 1):
            t = min(k * self.dt, duration)
            s = trapezoid_progress(t, length, speed, STROKE_ACCEL_M_S2) * 1000.0
            steady = self.strokes_done if ramp_s < t - self.dt and t <= duration - ramp_s else -1
            f = self.tick(x0 + sign * s, y_mm, "stroke", steady)
            if regulated:
                self.regulate(f)

    def round_trip(self, line: tuple[float, float, float], regulated: bool) -> int:
        """centre -> one end -> the other end -> centre along a line (x_a, x_b, y) mm: two passes of the line."""
        xa, xb, y = line
        xc = 0.5 * (xa + xb)
        self.stroke(xc, xa, y, regulated)
        self.stroke(xa, xb, y, regulated)
        self.stroke(xb, xc, y, regulated)
        return 2

    def touch(self, x_mm: float, y_mm: float, clearance_m: float) -> np.ndarray:
        """Approach a plane point from `clearance_m` (m) beyond the standoff until contact; the arm's measured
        wiper position there (world, m); retract as far."""
        self.approach(x_mm, y_mm, clearance_m)
        point = self.arm.tool_pose("wiper")[:3, 3].copy()
        self.retract(x_mm, y_mm, clearance_m)
        return point

    def retract(self, x_mm: float, y_mm: float, clearance_m: float = 0.0) -> None:
        """Back along the estimated normal to the standoff, plus `clearance_m` (m) (no safety check: this is the
        way out)."""
        goal = -(self.w.standoff_mm / 1000.0 + clearance_m)
        step = RETRACT_SPEED_M_S * self.dt
        while self.depth_m > goal:
            self.depth_m = max(goal, self.depth_m - step)
            self.arm.servo(self.wiper_pose(x_mm, y_mm, self.depth_m), self.dt, "wiper")
            self.record_force("retract")

    def safety_retract(self) -> None:
        """Stop where the arm is and leave along the estimated normal by the standoff plus the press."""
        self.arm.stop()
        pose = self.arm.tool_pose("wiper")
        back = pose.copy()
        back[:3, 3] = pose[:3, 3] + self.plane.normal * (self.w.standoff_mm / 1000.0 + max(self.depth_m, 0.0))
        self.move_to(back, "wiper", RETRACT_SPEED_M_S, record_phase="retract")
        local = self.plane.to_plane_mm(back[:3, 3])[0]
        self.depth_m = -self.w.standoff_mm / 1000.0
        self.arm.servo(self.wiper_pose(local[0], local[1], self.depth_m), SETTLE_S, "wiper")


def run_wiping(devices: Devices, scenario: Scenario, world_T_stage: np.ndarray, normal_stage,
               truth=None, probe_plane: bool = False) -> WipingResult:
    """Score the stain, wipe it in `wipe.mode` along `normal_stage`'s plane (`probe_plane`: touched first), rescore.

    Args:
        devices: the arm, camera and clock (the humidifier is not used).
        scenario: the trial's scenario (WipeConfig, InkConfig, physics.control_rate_hz).
        world_T_stage: the stage's calibrated frame (4x4, m).
        normal_stage: the plane normal to wipe along, stage frame, toward the robot (stage-x component > 0.1).
        truth: the simulator's ground truth (GroundTruth) or None; used only for alpha_true_pct and the true forces.

    Raises:
        ValueError: a normal that does not point toward the robot (named `normal`, with its value).
        WipingError: no contact within the travel.
    """
    plane = EstimatedPlane.from_normal(world_T_stage, normal_stage)
    w = scenario.wipe
    t0, w0 = devices.clock.now(), time.perf_counter()
    wiper = _Wiper(devices, scenario, plane, truth)
    line = stain_line(scenario)
    # before anything moves: the paper's line (with either wiper roll: trial/wrist.py), then the view
    if (refused := wiper.reach_lines([line], WIPER_ROLLS_RAD)[1]):
        raise WipingRefused(f"the stroke along the stain is out of reach on the estimated plane: {refused[0]}")
    wiper.plan_view()
    devices.report("wipe: look", 0.0)
    initial = wiper.look()
    result = WipingResult(mode=w.mode, band_n=(w.band_min_n, w.band_max_n), force_limit_n=w.force_limit_n,
                          a_initial_mm2=scenario.ink.area_initial_mm2, initial=initial, trace=wiper.trace)
    if initial.n_px == 0:
        raise WipingError(f"the scoring view finds no ink pixels in the stain's ROI {initial.roi} (px) before "
                          "wiping: nothing to score")
    result.wiper_roll = wiper.plan_roll(line)  # from the scoring view, where the strokes' moves start
    wiper.turn_wrist(0.5 * (line[0] + line[1]), line[2], turned=True)  # a half turn here, in joint mode
    wiper.contact_mode(True)
    regulated = w.mode in ("regulated", "closed_loop")
    final = None
    try:
        if w.mode == "closed_loop" or probe_plane:
            first_tilt_deg = w.probe_clearance_tilt_deg if probe_plane else PROBE_SETTLED_TILT_DEG
            _measure_plane(wiper, result, scenario, world_T_stage, first_tilt_deg)
        _wipe_lines(wiper, result, [line], w.round_trips, regulated)
        if w.mode == "closed_loop":
            final = _closed_loop(wiper, result, scenario)
    except SafetyStop as stop:
        result.safety_stop, result.safety_reason = True, str(stop)
        wiper.safety_retract()
    finally:
        wiper.contact_mode(False)
    result.min_blueness, result.scoring_view = wiper.min_blueness, dict(wiper.view)
    result.scoring_views_refused = wiper.view_refused  # the same list: a refusal at the final look shows too
    if isinstance(wiper.arm, CalibratedArm):
        result.force_calibration = wiper.arm.record()
    result.contact_depth_mm = None if wiper.contact_depth_m is None else wiper.contact_depth_m * 1000.0
    devices.report("wipe: look", 1.0)
    w1 = time.perf_counter()
    if final is None:  # the closed loop's last look is the final one when nothing was wiped after it
        final = wiper.look()
        result.looks.append(final)
    result.final = final
    result.sim_time_s = devices.clock.now() - t0
    if truth is not None:
        result.alpha_true_pct = truth.ink_alpha_pct()
    result.wall_s = {"wipe": w1 - w0, "score": time.perf_counter() - w1}
    return result


def _wipe_lines(wiper: _Wiper, result: WipingResult, lines, round_trips: int, regulated: bool) -> int:
    """Approach at each line's centre, press, wipe round trips, retract. Returns the passes done."""
    done = 0
    for line in lines:
        xc, y = 0.5 * (line[0] + line[1]), line[2]
        wiper.approach(xc, y)
        wiper.press(xc, y, regulated)
        for i in range(round_trips):
            wiper.d.report("wipe", i / round_trips)
            done += wiper.round_trip(line, regulated)
            result.strokes += 2
        wiper.retract(xc, y)
        result.stroke_lines_mm.append(tuple(round(v, 2) for v in line))
    return done


def _measure_plane(wiper: _Wiper, result: WipingResult, scenario: Scenario, world_T_stage: np.ndarray,
                   first_tilt_deg: float) -> None:
    """Re-estimate the plane from contact, before the strokes: touch the plate at the three points of
    poses.probe_points_mm (approach along the current normal to the contact threshold) and take the plane through
    the arm's measured wiper positions there (poses.plane_normal_through); each round on the last one's plane (the
    pad then lands flatter, so the first-touching tuft is nearly the same at all three). At least PROBE_ROUNDS
    rounds, until a round turns the plane by at most PROBE_CONVERGED_DEG, at most PROBE_MAX_ROUNDS.
    Only what the robot measures goes in: its reported tool pose and its joint-torque force estimate.

    Each approach starts far enough out (probe_clearance_m) to clear a plate tilted `first_tilt_deg` from the
    estimated plane in the first round; in a later one, as far as the last round turned the plane (at least
    PROBE_SETTLED_TILT_DEG): a plate 30 deg off lies 60 mm in front of the estimated plane at a probe point 100 mm
    from the hinges, and a move to the bare standoff would drive the pad into it. Measured at 33 deg off (glass
    over coffee, az -40, el +10, the wide sweep): the rounds came within 15.7, 0.18 and 0.23 deg of the plate."""
    w = scenario.wipe
    tilt_deg = first_tilt_deg
    for k in range(PROBE_MAX_ROUNDS):
        points = [wiper.touch(x, y, probe_clearance_m(x, y, w.pad_length_mm, w.pad_width_mm, tilt_deg))
                  for x, y in probe_points_mm(scenario)]
        normal_stage = plane_normal_through(np.array(points), world_T_stage)
        turned_deg = angle_between_deg(wiper.plane.normal, world_T_stage[:3, :3] @ normal_stage)
        wiper.plane = EstimatedPlane.from_normal(world_T_stage, normal_stage)
        result.normal_reestimates_stage.append([round(float(v), 6) for v in normal_stage])
        if k + 1 >= PROBE_ROUNDS and turned_deg <= PROBE_CONVERGED_DEG:
            return
        tilt_deg = max(PROBE_SETTLED_TILT_DEG, turned_deg)


def _closed_loop(wiper: _Wiper, result: WipingResult, scenario: Scenario) -> Look | None:
    """Look, find what is left, wipe it; until the camera's α reaches the target or the stroke budget is spent.

    Each round trip over a planned line is two strokes (one-way passes) of the budget. Returns the last look when
    nothing was wiped after it (it is then the final score), else None.
    """
    w = scenario.wipe
    while True:
        look = wiper.look()
        result.looks.append(look)
        alpha = ink_scores(result.initial.n_px, look.n_px, result.a_initial_mm2).alpha_pct
        budget_lines = (w.stroke_budget - result.extra_strokes) // 2
        vs, us = np.nonzero(look.mask)
        if alpha >= w.target_alpha_pct or budget_lines <= 0 or len(us) == 0:
            return look
        pick = np.linspace(0, len(us) - 1, min(len(us), 4000)).astype(int)
        points = wiper.plane.back_project(np.column_stack([us[pick], vs[pick]]), look.frame)
        lines = plan_lines(points, w.pad_length_mm, w.pad_width_mm, scenario.plate.size_mm / 2.0)
        lines, refused = wiper.reach_lines(lines)
        result.lines_refused += refused
        if not lines:
            return look
        before = result.strokes
        _wipe_lines(wiper, result, lines[:budget_lines], 1, regulated=True)
        result.extra_strokes += result.strokes - before


def probe_clearance_m(x_mm: float, y_mm: float, pad_length_mm: float, pad_width_mm: float, tilt_deg: float) -> float:
    """How far (m) beyond the standoff a touch probe at plane point (x, y) mm starts so that the pad clears a plate
    through the same hinge point (the stage origin) tilted up to `tilt_deg` from the estimated plane: a point r from
    the origin lies at most r·tan(tilt) in front of it along the estimated normal, and the pad's far corner is half
    its diagonal farther out."""
    r_mm = float(np.hypot(x_mm, y_mm)) + 0.5 * float(np.hypot(pad_length_mm, pad_width_mm))
    return r_mm * float(np.tan(np.radians(tilt_deg))) / 1000.0
