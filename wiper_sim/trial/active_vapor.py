"""The Active Vapor procedure (paper, section II): approach, spray the cross, scan along an arc, estimate the normal.

Only the interfaces are used: the arm's commanded motions and measured tool poses, the humidifier, the camera's
frames with their poses and intrinsics. The robot knows the stage's calibrated frame (`world_T_stage`) and its
own commanded geometry (r, 2l); it never learns the plate's true pose here.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from wiper_sim.config import Scenario
from wiper_sim.geometry import invert
from wiper_sim.perception.cross import CrossMeasurement, measure_cross
from wiper_sim.perception.error_budget import CalibrationReport
from wiper_sim.perception.normal import (Estimate, ModelFitSettings, ScanTimingError, ViewObservation,
                                         check_scan_timing, estimate_model, estimate_paper)
from wiper_sim.perception.segment import MistTexture, SegmentContext, expected_cross_rect, mist_texture, segment
from wiper_sim.robot.interfaces import Frame
from wiper_sim.robot.motion import Arc, Chain, Line, cross_spray_path, follow
from wiper_sim.robot.devices import Devices
from wiper_sim.trial.poses import spray_start_pose

APPROACH_SPEED_M_S = 0.10
SETTLE_S = 0.3
# Threads that analyse a scan's frames: one per core this process may use, at most this many.
MAX_PERCEPTION_WORKERS = 4


def perception_workers() -> int:
    """Threads for a scan's perception: the cores this process may run on (its affinity) and no more than OpenCV's
    own thread count (a sweep's workers set it to their share of the cores), 1 to MAX_PERCEPTION_WORKERS."""
    import cv2

    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity on this platform
        cores = os.cpu_count() or 1
    return max(1, min(MAX_PERCEPTION_WORKERS, cores, cv2.getNumThreads()))


class TrialRefused(ValueError):
    """The procedure cannot run as configured (says why, with the numbers)."""


@dataclass
class ScanPlan:
    """The arc scan: segments of arcs about the cross centre, and the numbers of the paper's timing check."""

    path: Chain
    radius_mm: float
    total_angle_rad: float
    min_speed_mm_s: float


@dataclass
class FrameAnalysis:
    """One scan frame through perception. `mask`, `measurement`, `texture`: the model estimator's
    (`scan.segmentation`); `paper_mask`, `paper_measurement`: the paper's estimator's (`scan.paper_segmentation`;
    the same objects when both name one method), `paper_ms` their extra cost. `hold`: taken during the end hold."""

    frame: Frame
    mask: np.ndarray
    measurement: CrossMeasurement
    perception_ms: float
    texture: MistTexture | None = None
    paper_mask: np.ndarray | None = None
    paper_measurement: CrossMeasurement | None = None
    paper_ms: float = 0.0
    hold: bool = False


@dataclass
class ActiveVaporResult:
    reference: Frame
    analyses: list[FrameAnalysis]
    estimate_paper: Estimate
    estimate_model: Estimate
    scan: ScanPlan
    timings_s: dict = field(default_factory=dict)
    references: list[Frame] = field(default_factory=list)
    # Wall seconds of the same phases, timed at the same boundaries as `timings_s`, plus "estimate" (perception).
    wall_s: dict = field(default_factory=dict)


def plan_scan(scenario: Scenario, world_T_cam_start: np.ndarray, world_T_stage: np.ndarray) -> ScanPlan:
    """Arcs of the camera about the cross centre: to -β/2, then through +β/2 in azimuth (about the stage's
    vertical axis), then, when asked, -β/2 .. +β/2 in elevation (about the camera's horizontal axis).

    Refuses, with the numbers and the minimum speed, a scan that cannot finish within T_completion.
    """
    scan = scenario.scan
    centre = world_T_stage[:3, 3]
    beta = np.deg2rad(scan.arc_deg)
    speed = scan.speed_mm_s / 1000.0
    vertical = world_T_stage[:3, 2]
    accel = scan.accel_m_s2
    segments = [Arc(world_T_cam_start, centre, vertical, -beta / 2.0, speed, "camera", accel)]
    segments.append(Arc(segments[-1].pose_at(segments[-1].duration_s), centre, vertical, beta, speed, "camera",
                        accel))
    if scan.elevation:
        last = segments[-1].pose_at(segments[-1].duration_s)
        horizontal = last[:3, 0]
        # A positive turn about the camera's x axis raises the camera (its y axis points down).
        segments.append(Arc(last, centre, horizontal, beta / 2.0, speed, "camera", accel))
        last = segments[-1].pose_at(segments[-1].duration_s)
        segments.append(Arc(last, centre, horizontal, -beta, speed, "camera", accel))
    radius_mm = segments[0].radius_m * 1000.0
    total = sum(abs(s.angle_rad) for s in segments)
    try:
        min_speed = check_scan_timing(radius_mm, total, scan.speed_mm_s, scan.t_completion_s)
    except ScanTimingError as exc:
        raise TrialRefused(f"scan refused: {exc}") from None
    return ScanPlan(Chain(segments), radius_mm, total, min_speed)


def _hold_end(arm, scan: ScanPlan, scenario: Scenario) -> None:
    """Hold the arc's final camera pose for `scan.hold_s` (the arm lags the commanded arc at scan speed)."""
    if scenario.scan.hold_s > 0.0:
        arm.servo(scan.path.pose_at(scan.path.duration_s), scenario.scan.hold_s, "camera")


def analyse_frame(frame: Frame, reference: Frame, scenario: Scenario, world_T_stage: np.ndarray) -> FrameAnalysis:
    """Segment the misted area and measure the cross in one frame (perception only: images and poses)."""
    t0 = time.perf_counter()
    rect = expected_cross_rect(frame.intrinsics, frame.world_T_cam, world_T_stage, scenario.spray.arm_length_mm)
    context = SegmentContext(reference=reference.image, rect=rect, intrinsics=frame.intrinsics,
                             world_T_cam=frame.world_T_cam, world_T_ref=reference.world_T_cam,
                             plane_point_world=world_T_stage[:3, 3], plane_normal_world=world_T_stage[:3, 0])
    mask = segment(scenario.scan.segmentation, frame.image, context)
    # Arm lengths in px, and in mm on the nominal plate plane expressed in the camera frame.
    cam_T_stage = invert(frame.world_T_cam) @ world_T_stage

    def measure(m):
        return measure_cross(m, frame.intrinsics, plane_point_cam=cam_T_stage[:3, 3],
                             plane_normal_cam=cam_T_stage[:3, 0])

    measurement = measure(mask)
    # The mist's grain for the model estimator wherever a mist blob was segmented, cross-shaped or not: on a
    # steep plate the far half-arms fade and the near ones merge into a blob whose grain still carries the
    # plane's parallax. The estimator trusts a scan's blobs only if some of its frames show the cross.
    texture = None
    if measurement.mist_visible:
        texture = mist_texture(frame.image, reference.image, mask, context)
    perception_ms = (time.perf_counter() - t0) * 1000.0
    # The paper's estimator measures L on its own segmentation (GrabCut by default), the model keeps the above.
    t1 = time.perf_counter()
    paper_mask, paper_measurement = mask, measurement
    if scenario.scan.paper_segmentation != scenario.scan.segmentation:
        paper_mask = segment(scenario.scan.paper_segmentation, frame.image, context)
        paper_measurement = measure(paper_mask)
    return FrameAnalysis(frame, mask, measurement, perception_ms, texture, paper_mask, paper_measurement,
                         (time.perf_counter() - t1) * 1000.0)


def run_active_vapor(devices: Devices, scenario: Scenario, world_T_stage: np.ndarray) -> ActiveVaporResult:
    arm, camera, humidifier, clock = devices.arm, devices.camera, devices.humidifier, devices.clock
    rate = scenario.physics.control_rate_hz
    timings: dict[str, float] = {}  # simulated (clock) seconds per phase
    wall: dict[str, float] = {}     # wall seconds per phase, between the same boundaries

    # Approach: the nozzle at r from the plate centre, pointing along the stage's -x.
    devices.report("approach", 0.0)
    t, w = clock.now(), time.perf_counter()
    world_T_nozzle = spray_start_pose(world_T_stage, scenario.spray.distance_mm / 1000.0)
    follow(arm, Line(arm.tool_pose("nozzle"), world_T_nozzle, APPROACH_SPEED_M_S, "nozzle"), rate)
    arm.servo(world_T_nozzle, SETTLE_S, "nozzle")
    reference = camera.frame()
    timings["approach"] = clock.now() - t
    wall["approach"] = time.perf_counter() - w

    # The scan's plan is checked before any mist is made: a scan that cannot finish is refused up front.
    scan = plan_scan(scenario, arm.tool_pose("camera"), world_T_stage)
    references: list[Frame] = []
    if scenario.scan.reference == "scan":
        # A dry run of the same arcs records a mist-free view from every viewpoint the scan will take
        # (the arm repeats a path to a fraction of a millimetre): per-viewpoint backgrounds, reflections included.
        devices.report("reference scan", 0.0)
        t, w = clock.now(), time.perf_counter()
        camera.start_stream()
        try:
            follow(arm, scan.path, rate)
            _hold_end(arm, scan, scenario)
        finally:
            references = camera.stop_stream()
        follow(arm, Line(arm.tool_pose("nozzle"), world_T_nozzle, APPROACH_SPEED_M_S, "nozzle"), rate)
        arm.servo(world_T_nozzle, SETTLE_S, "nozzle")
        timings["reference_scan"] = clock.now() - t
        wall["reference_scan"] = time.perf_counter() - w

    devices.report("spray", 0.0)
    t, w = clock.now(), time.perf_counter()
    spray = cross_spray_path(world_T_nozzle, scenario.spray.arm_length_mm / 1000.0, scenario.spray.one_way_time_s,
                             scenario.spray.reciprocations, last_arm="horizontal")
    humidifier.on()
    try:
        follow(arm, spray, rate, on_tick=lambda tt, sp: devices.report("spray", tt / spray.duration_s))
    finally:
        humidifier.off()
    timings["spray"] = clock.now() - t
    wall["spray"] = time.perf_counter() - w

    devices.report("scan", 0.0)
    t, w = clock.now(), time.perf_counter()
    # The frames after the commanded arcs' duration (from the stream's first frame) were taken during the end hold.
    hold_after = scan.path.duration_s if scenario.scan.hold_s > 0.0 else None
    with _streamed_perception(camera, references, reference, scenario, world_T_stage, hold_after) as streamed:
        camera.start_stream()
        try:
            follow(arm, scan.path, rate, on_tick=lambda tt, sp: devices.report("scan", tt / scan.path.duration_s))
            _hold_end(arm, scan, scenario)
        finally:
            frames = camera.stop_stream()
        timings["scan"] = clock.now() - t
        wall["scan"] = time.perf_counter() - w

        # Perception of the scan's frames (segmentation, cross measurement, grain; begun during the scan where the
        # camera hands its frames over as they come) and both estimators: no motion, so no simulated time.
        devices.report("estimate", 0.0)
        w = time.perf_counter()
        report = lambda f: devices.report("estimate", f)  # noqa: E731
        if streamed is not None:
            analyses = streamed.analyses(frames, progress=report)
            paper, model = estimate_from_analyses(analyses, reference, scenario, world_T_stage)
        else:
            analyses, paper, model = estimate_scan(frames, references, reference, scenario, world_T_stage,
                                                   progress=report, hold_after_s=hold_after)
    wall["estimate"] = time.perf_counter() - w
    return ActiveVaporResult(reference, analyses, paper, model, scan, timings, references, wall)


def matching_reference(frame: Frame, frames_start_s: float, references: list[Frame], fallback: Frame) -> Frame:
    """The dry-scan frame taken at the same time along the (repeated) path as `frame`, else `fallback`."""
    if not references:
        return fallback
    ref_start = references[0].stamp_s
    k = int(np.argmin([abs((r.stamp_s - ref_start) - (frame.stamp_s - frames_start_s)) for r in references]))
    return references[k]


def analyse_scan_frame(frame: Frame, scan_start_s: float, references: list[Frame], reference: Frame,
                       scenario: Scenario, world_T_stage: np.ndarray, hold_after_s: float | None) -> FrameAnalysis:
    """One scan frame's perception against its background (`matching_reference`; the scan's first frame was taken at
    `scan_start_s`), flagged `hold` when taken `hold_after_s` or more after that first frame."""
    background = matching_reference(frame, scan_start_s, references, reference)
    analysis = analyse_frame(frame, background, scenario, world_T_stage)
    analysis.hold = hold_after_s is not None and frame.stamp_s - scan_start_s >= hold_after_s - 1e-9
    return analysis


def estimate_scan(frames: list[Frame], references: list[Frame], reference: Frame, scenario: Scenario,
                  world_T_stage: np.ndarray, progress=None,
                  hold_after_s: float | None = None) -> tuple[list[FrameAnalysis], Estimate, Estimate]:
    """Perception over a recorded scan: every frame segmented and measured, then both estimators (the paper's, on
    the masks of `scan.paper_segmentation`, and the grain-parallax model, on those of `scan.segmentation`; the
    length-based fit, `estimate_endpoints`, is a benchmark comparison only).

    `frames` are the scan's frames, `references` the dry scan's (may be empty: then `reference`, the start-pose
    frame, is the background for all). `hold_after_s`: the commanded arcs' duration; frames this long or longer
    after the first frame were taken while the camera held the arc's end pose (None: no hold), and the paper's
    estimator does not count them as viewpoints. Pure perception on images, poses and commanded geometry and
    timing, so a recorded scan (tools/dump_scan.py) goes through exactly the code a trial runs.
    """
    scan_start = frames[0].stamp_s if frames else 0.0

    def analyse(frame: Frame) -> FrameAnalysis:
        return analyse_scan_frame(frame, scan_start, references, reference, scenario, world_T_stage, hold_after_s)

    analyses = []
    workers = perception_workers() if len(frames) > 1 else 1
    if workers == 1:
        for i, frame in enumerate(frames):
            analyses.append(analyse(frame))
            if progress is not None:
                progress((i + 1) / max(len(frames), 1))
    else:
        # Each frame's perception is a pure function of its images and poses (GrabCut seeds OpenCV's per-thread
        # generator before each call), so threads give the serial result, in frame order; OpenCV and most of
        # numpy release the GIL.
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="perception") as pool:
            for i, analysis in enumerate(pool.map(analyse, frames)):
                analyses.append(analysis)
                if progress is not None:
                    progress((i + 1) / len(frames))
    paper, model = estimate_from_analyses(analyses, reference, scenario, world_T_stage)
    return analyses, paper, model


def estimate_from_analyses(analyses: list[FrameAnalysis], reference: Frame, scenario: Scenario,
                           world_T_stage: np.ndarray) -> tuple[Estimate, Estimate]:
    """Both estimators (the paper's and the grain-parallax model) over a scan's frame analyses, in time order."""
    scan_start = analyses[0].frame.stamp_s if analyses else 0.0
    observations = [ViewObservation(a.measurement, a.frame.world_T_cam, a.frame.stamp_s - scan_start, a.texture,
                                    a.hold) for a in analyses]
    paper_observations = [ViewObservation(a.paper_measurement, a.frame.world_T_cam, a.frame.stamp_s - scan_start,
                                          None, a.hold) for a in analyses]
    two_l, r = scenario.spray.arm_length_mm, scenario.spray.distance_mm
    # Viewpoint angles from the stage's x axis (the nominal normal): the camera is toed in 15 deg in elevation at the
    # start pose, so "the turn from the initial direction" would offset the paper's elevation by that toe-in.
    paper = estimate_paper(paper_observations, world_T_stage, arm_length_mm=two_l, r_mm=r)
    fit = ModelFitSettings(fit_pose_latency=scenario.scan.fit_pose_latency)
    calibration = CalibrationReport(**dataclasses.asdict(scenario.calibration))
    model = estimate_model(observations, world_T_stage, reference.intrinsics, fit, arm_length_mm=two_l, r_mm=r,
                           calibration=calibration)
    return paper, model


class StreamedScanPerception:
    """A scan's frames analysed while the arm still moves: the camera hands each frame over as its image is ready
    (`stream_frames_to`, an optional Camera capability: the twin's camera has it), and `workers` threads analyse it
    beside the scan's physics and rendering instead of after them (two cores or more). Each frame goes through
    `analyse_scan_frame` as `estimate_scan` would take it, so the analyses are the same; a frame that was not handed
    over is analysed when `analyses` is asked for."""

    def __init__(self, references: list[Frame], reference: Frame, scenario: Scenario, world_T_stage: np.ndarray,
                 hold_after_s: float | None, workers: int):
        self._args = (references, reference, scenario, world_T_stage, hold_after_s)
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="perception")
        self._scan_start_s: float | None = None
        self._pending: dict[int, tuple[Frame, Future]] = {}  # id(frame) -> the frame and its analysis

    def take(self, frame: Frame) -> None:
        """The camera's listener: the first frame handed over fixes the scan's start."""
        if self._scan_start_s is None:
            self._scan_start_s = frame.stamp_s
        self._pending[id(frame)] = (frame, self._pool.submit(analyse_scan_frame, frame, self._scan_start_s,
                                                            *self._args))

    def analyses(self, frames: list[Frame], progress=None) -> list[FrameAnalysis]:
        """The analyses of the stream's `frames`, in their order."""
        try:
            start = frames[0].stamp_s if frames else 0.0
            out = []
            for i, frame in enumerate(frames):
                taken = self._pending.get(id(frame))
                if taken is not None and taken[0] is frame and self._scan_start_s == start:
                    out.append(taken[1].result())
                else:
                    out.append(analyse_scan_frame(frame, start, *self._args))
                if progress is not None:
                    progress((i + 1) / len(frames))
            return out
        finally:
            self.close()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._pending.clear()

    def __enter__(self) -> "StreamedScanPerception":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _streamed_perception(camera, references, reference, scenario, world_T_stage, hold_after_s):
    """The scan's perception during the scan, where it can gain (two cores or more) and the camera hands frames
    over (`stream_frames_to`); else a context of None: the frames are analysed after the scan."""
    workers = perception_workers()
    if workers <= 1 or not hasattr(camera, "stream_frames_to"):
        return contextlib.nullcontext(None)
    streamed = StreamedScanPerception(references, reference, scenario, world_T_stage, hold_after_s, workers)
    camera.stream_frames_to(streamed.take)
    return streamed
