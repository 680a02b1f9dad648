"""Offscreen videos of a trial: the overview camera and the gripper camera side by side, with overlays.

While the trial runs, a world hook renders both views at 30 frames per simulated second, at the video's own size
and with the video profile's render settings — the overview in a process of its own (sim/remote_view.py) at the
same time as the gripper view here — and hands them to an encoder thread. That thread composes each frame with its
overlays — the phase and viewpoint, F_n against the band while wiping, and on the scan's frames the misted-area
outline and the cross axes from the scan's analysis — and writes it to the mp4 (H.264, 30 fps; imageio's ffmpeg,
itself a separate process). The scan's frames wait (JPEG-compressed in memory) until the scan's analysis is known
(`scan_analysed`, called by the app after the estimate; else at `finish`); the frames behind them wait with them.

VIDEO_PROFILES: `quality` has multisampling and shadows, each view's own mist shading and the mirror's reflection
in both views. `fast`, the default, has no multisampling or shadows, an overview without the mirror's reflection (a
render pass of its own) that shows the mist as shaded for the gripper camera (one shading a frame pair), and x264's
`veryfast` preset; its gripper view keeps the reflection, which on a mirror is what that camera sees. A video never
feeds the trial: the record is the same with either profile.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from wiper_sim.geometry import angles_from_normal
from wiper_sim.sim.remote_view import RemoteView, RemoteViewError
from wiper_sim.sim.scene import RENDER_PROFILES

FPS = 30.0


@dataclass(frozen=True)
class VideoProfile:
    """How a video is made.

    view_size: each view's size (px). render: the RENDER_PROFILES entry its views use (multisampling, shadows).
    overview_reflection: whether the overview draws the mirror's reflection (on llvmpipe ~12 of a 640x360 overview
    frame's ~32 ms here). overview_mist_from_gripper: the overview shows the mist as shaded for the gripper camera's
    position instead of its own (the forward scattering's brightness is drawn once a frame pair, not twice).
    x264_preset: the encoder's speed against the file's size."""

    view_size: tuple[int, int]
    render: str
    overview_reflection: bool
    overview_mist_from_gripper: bool
    x264_preset: str


VIDEO_PROFILES = {
    "fast": VideoProfile(view_size=(640, 360), render="fast", overview_reflection=False,
                         overview_mist_from_gripper=True, x264_preset="veryfast"),
    "quality": VideoProfile(view_size=(640, 360), render="quality", overview_reflection=True,
                            overview_mist_from_gripper=False, x264_preset="medium"),
}
VIEW_SIZE = VIDEO_PROFILES["fast"].view_size  # each of the two views, px (the default profile's)
QUEUE_FRAMES = 32  # rendered frames the encoder thread may lag behind the trial before the trial waits


@dataclass
class Tick:
    t_s: float
    phase: str
    viewpoint_deg: tuple[float, float]
    force_n: float


def video_profile(name: str) -> VideoProfile:
    if name not in VIDEO_PROFILES:
        raise ValueError(f"video profile {name!r}: allowed: {', '.join(VIDEO_PROFILES)}")
    return VIDEO_PROFILES[name]


def _profile_renderer(world, width: int, height: int, render: str):
    """A renderer made with the render profile `render` (multisampling and shadows are fixed at context creation)."""
    from wiper_sim.sim.camera import SimRenderer

    quality = world.model.vis.quality
    saved = (quality.offsamples, quality.shadowsize)
    quality.offsamples = RENDER_PROFILES[render]["offsamples"]
    quality.shadowsize = RENDER_PROFILES[render]["shadowsize"]
    try:
        return SimRenderer(world, width, height)
    finally:
        quality.offsamples, quality.shadowsize = saved


class TrialFilm:
    def __init__(self, backend, path: str | Path, profile: str = "fast"):
        import imageio.v2 as imageio

        self.backend = backend
        self.path = Path(path)
        if self.path.suffix.lower() != ".mp4":
            raise ValueError(f"--video {self.path}: the video is written as mp4; give a path ending in .mp4")
        self.profile = video_profile(profile)
        self.view_size = self.profile.view_size
        self.world = backend.world
        render = RENDER_PROFILES[self.profile.render]
        # The overview renders in a process of its own while this one renders the gripper view (remote_view.py).
        self.overview = RemoteView(self.world, *self.view_size, offsamples=render["offsamples"],
                                   shadowsize=render["shadowsize"], reflection=self.profile.overview_reflection,
                                   decal_view_camera="gripper_camera" if self.profile.overview_mist_from_gripper
                                   else None)
        self.gripper = _profile_renderer(self.world, *self.view_size, self.profile.render)
        scenario = backend.scenario
        self.band = (scenario.wipe.band_min_n, scenario.wipe.band_max_n)
        self.force_limit_n = scenario.wipe.force_limit_n
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.writer = imageio.get_writer(str(self.path), fps=FPS, codec="libx264", quality=7, macro_block_size=8,
                                         ffmpeg_params=["-preset", self.profile.x264_preset])
        self.ticks: list[Tick] = []
        self.frames_written = 0
        self.phase = "start"
        self._next_t = self.world.time
        self._analyses = None  # the scan's FrameAnalysis list, once known
        self._analysed = threading.Event()
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_FRAMES)
        self._error: BaseException | None = None
        self._encoder = threading.Thread(target=self._encode_loop, name="video-encoder", daemon=True)
        self._encoder.start()
        self.world.add_hook("video", self._tick)

    def wrap_progress(self, progress):
        def report(phase: str, fraction: float) -> None:
            self.phase = phase
            if progress is not None:
                progress(phase, fraction)
        return report

    def scan_analysed(self, analyses) -> None:
        """The scan's analysis (FrameAnalysis list): the waiting scan frames get their overlays and go out."""
        self._analyses = list(analyses)
        self._analysed.set()

    def _viewpoint_deg(self) -> tuple[float, float]:
        world_T_cam = self.backend.arm.tool_pose("camera")
        stage_R = self.world.cell.world_T_stage[:3, :3]
        az, el = angles_from_normal(stage_R.T @ -world_T_cam[:3, 2])
        return float(np.rad2deg(az)), float(np.rad2deg(el))

    def _tick(self, world, dt: float) -> None:
        while world.time + 1e-9 >= self._next_t:
            self._next_t += 1.0 / FPS
            if self._error is not None:
                raise RuntimeError(f"video {self.path}: the encoder failed: {self._error}") from self._error
            try:
                self.overview.request("overview_camera")  # drawn over there while the gripper view is drawn here
                gripper = self.gripper.render("gripper_camera")
                overview = self.overview.result()
            except RemoteViewError as exc:
                raise RuntimeError(f"video {self.path}: the overview: {exc}") from exc
            force = -float(self.backend.arm.wrench("wiper")[2])
            tick = Tick(world.time, self.phase, self._viewpoint_deg(), force)
            self.ticks.append(tick)
            self._queue.put((tick, overview, gripper))

    # ------------------------------------------------------------------ encoding (the encoder thread)
    def _encode_loop(self) -> None:
        waiting: list[tuple[Tick, bytes]] = []  # frames held until the scan's analysis is known, JPEG
        try:
            while True:
                item = self._queue.get()
                if item is None:
                    break
                tick, overview, gripper = item
                image = np.hstack([overview, gripper])
                if (tick.phase == "scan" or waiting) and not self._analysed.is_set():
                    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                                            [cv2.IMWRITE_JPEG_QUALITY, 95])
                    waiting.append((tick, jpeg.tobytes()))
                    continue
                self._flush(waiting)
                self._write(tick, image)
            self._analysed.wait()
            self._flush(waiting)
        except BaseException as exc:  # reported by the next tick and by finish
            self._error = exc
            while self._queue.get() is not None:  # drain, so that the trial never waits on a dead thread
                pass

    def _flush(self, waiting: list) -> None:
        for tick, jpeg in waiting:
            image = cv2.cvtColor(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            self._write(tick, image)
        waiting.clear()

    def _write(self, tick: Tick, image: np.ndarray) -> None:
        analyses = self._analyses or []
        if tick.phase == "scan" and analyses:
            stamps = np.array([a.frame.stamp_s for a in analyses])
            k = int(np.argmin(np.abs(stamps - tick.t_s)))
            if abs(stamps[k] - tick.t_s) < 1.0 / FPS:
                self._scan_overlay(image, analyses[k])
        if tick.phase.startswith("wip"):
            self._force_overlay(image, tick.force_n, self.band, self.force_limit_n)
        text = (f"{tick.phase}  t = {tick.t_s:5.1f} s  viewpoint az {tick.viewpoint_deg[0]:+5.1f} deg, "
                f"el {tick.viewpoint_deg[1]:+5.1f} deg")
        cv2.putText(image, text, (12, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
        self.writer.append_data(image)
        self.frames_written += 1

    # ------------------------------------------------------------------ composing
    def _scan_overlay(self, image: np.ndarray, analysis) -> None:
        """The misted-area outline and the cross axes, scaled from the analysed 1280x720 frame."""
        width = self.view_size[0]
        scale = width / analysis.frame.intrinsics.width
        offset = np.array([width, 0])
        mask = cv2.resize(analysis.mask.astype(np.uint8), self.view_size, interpolation=cv2.INTER_NEAREST)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(image, [c + offset for c in contours], -1, (0, 255, 255), 2)
        m = analysis.measurement
        if m.valid:
            for a, b, colour in (("left", "right", (255, 0, 255)), ("up", "down", (0, 200, 0))):
                if a in m.endpoints_px and b in m.endpoints_px:
                    p = (np.asarray(m.endpoints_px[a]) * scale + offset).astype(int)
                    q = (np.asarray(m.endpoints_px[b]) * scale + offset).astype(int)
                    cv2.line(image, tuple(p), tuple(q), colour, 2)

    def _force_overlay(self, image: np.ndarray, force_n: float, band: tuple[float, float], limit: float) -> None:
        x0, y0, w, h = 20, 60, 26, 240
        cv2.rectangle(image, (x0, y0), (x0 + w, y0 + h), (40, 40, 40), -1)
        to_y = lambda f: int(y0 + h - h * min(max(f, 0.0), limit) / limit)
        cv2.rectangle(image, (x0, to_y(band[1])), (x0 + w, to_y(band[0])), (60, 160, 60), -1)
        cv2.line(image, (x0 - 4, to_y(force_n)), (x0 + w + 4, to_y(force_n)), (255, 255, 255), 3)
        cv2.putText(image, f"F_n {force_n:4.1f} N", (x0, y0 + h + 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55,
                    (255, 255, 255), 1, cv2.LINE_AA)

    def finish(self, outcome) -> Path:
        """Let the encoder write what is left (the scan's frames with the analysis of `outcome`) and close the mp4;
        returns its path."""
        self.world.remove_hook("video")
        if not self._analysed.is_set():
            self.scan_analysed(outcome.vapor.analyses if outcome is not None and outcome.vapor is not None else [])
        self._queue.put(None)
        self._encoder.join()
        self.close()
        if self._error is not None:
            raise RuntimeError(f"video {self.path}: the encoder failed: {self._error}") from self._error
        return self.path

    def close(self) -> None:
        """Stop filming and free the renderers and the writer (finish does it; a trial that breaks, here)."""
        self.world.remove_hook("video")
        if self._encoder.is_alive():
            self._analysed.set()
            self._queue.put(None)
            self._encoder.join()
        for thing in (self.writer, self.overview, self.gripper):
            try:
                thing.close()
            except Exception:  # closed already
                pass
