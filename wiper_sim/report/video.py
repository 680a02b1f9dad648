"""Offscreen videos of a trial: the overview camera and the gripper camera side by side, with overlays.

While the trial runs, a world hook renders both views (quality profile) at 30 frames per simulated second into
JPEG files of a temporary folder, with what each instant needs for its overlays (phase, viewpoint, F_n). When the
trial is done the frames are composed with the overlays — the misted-area outline and the cross axes from the scan's
analysis, the current viewpoint, F_n against the band — and written as an mp4 (H.264) at 30 fps.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from wiper_sim.geometry import angles_from_normal
from wiper_sim.sim.scene import RENDER_PROFILES

VIEW_SIZE = (640, 360)  # each of the two views, px
FPS = 30.0


@dataclass
class Tick:
    t_s: float
    phase: str
    viewpoint_deg: tuple[float, float]
    force_n: float
    path: Path


def _quality_renderer(world, width: int, height: int):
    """A renderer made with the quality profile (multisampling and shadows are fixed at context creation)."""
    from wiper_sim.sim.camera import SimRenderer

    quality = world.model.vis.quality
    saved = (quality.offsamples, quality.shadowsize)
    quality.offsamples = RENDER_PROFILES["quality"]["offsamples"]
    quality.shadowsize = RENDER_PROFILES["quality"]["shadowsize"]
    try:
        return SimRenderer(world, width, height)
    finally:
        quality.offsamples, quality.shadowsize = saved


class TrialFilm:
    def __init__(self, backend, path: str | Path):
        self.backend = backend
        self.path = Path(path)
        if self.path.suffix.lower() != ".mp4":
            raise ValueError(f"--video {self.path}: the video is written as mp4; give a path ending in .mp4")
        self.world = backend.world
        self.overview = _quality_renderer(self.world, *VIEW_SIZE)
        self.gripper = _quality_renderer(self.world, *VIEW_SIZE)
        self.folder = Path(tempfile.mkdtemp(prefix="wiper_sim_video_"))
        self.ticks: list[Tick] = []
        self.phase = "start"
        self._next_t = self.world.time
        self.world.add_hook("video", self._tick)

    def wrap_progress(self, progress):
        def report(phase: str, fraction: float) -> None:
            self.phase = phase
            progress(phase, fraction)
        return report

    def _viewpoint_deg(self) -> tuple[float, float]:
        world_T_cam = self.backend.arm.tool_pose("camera")
        stage_R = self.world.cell.world_T_stage[:3, :3]
        az, el = angles_from_normal(stage_R.T @ -world_T_cam[:3, 2])
        return float(np.rad2deg(az)), float(np.rad2deg(el))

    def _tick(self, world, dt: float) -> None:
        while world.time + 1e-9 >= self._next_t:
            self._next_t += 1.0 / FPS
            overview = self.overview.render("overview_camera")
            gripper = self.gripper.render("gripper_camera")
            path = self.folder / f"{len(self.ticks):06d}.jpg"
            cv2.imwrite(str(path), cv2.cvtColor(np.hstack([overview, gripper]), cv2.COLOR_RGB2BGR),
                        [cv2.IMWRITE_JPEG_QUALITY, 92])
            force = -float(self.backend.arm.wrench("wiper")[2])
            self.ticks.append(Tick(world.time, self.phase, self._viewpoint_deg(), force, path))

    # ------------------------------------------------------------------ composing
    def _scan_overlay(self, image: np.ndarray, analysis) -> None:
        """The misted-area outline and the cross axes, scaled from the analysed 1280x720 frame."""
        scale = VIEW_SIZE[0] / analysis.frame.intrinsics.width
        offset = np.array([VIEW_SIZE[0], 0])
        mask = cv2.resize(analysis.mask.astype(np.uint8), VIEW_SIZE, interpolation=cv2.INTER_NEAREST)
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
        """Compose the overlays and write the mp4; returns its path."""
        import imageio.v2 as imageio

        self.world.remove_hook("video")
        scenario = self.backend.scenario
        band = (scenario.wipe.band_min_n, scenario.wipe.band_max_n)
        analyses = outcome.vapor.analyses if outcome.vapor is not None else []
        stamps = np.array([a.frame.stamp_s for a in analyses]) if analyses else np.zeros(0)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        writer = imageio.get_writer(str(self.path), fps=FPS, codec="libx264", quality=7, macro_block_size=8)
        try:
            for tick in self.ticks:
                image = cv2.cvtColor(cv2.imread(str(tick.path)), cv2.COLOR_BGR2RGB)
                if tick.phase == "scan" and len(stamps):
                    k = int(np.argmin(np.abs(stamps - tick.t_s)))
                    if abs(stamps[k] - tick.t_s) < 1.0 / FPS:
                        self._scan_overlay(image, analyses[k])
                if tick.phase.startswith("wip"):
                    self._force_overlay(image, tick.force_n, band, scenario.wipe.force_limit_n)
                text = (f"{tick.phase}  t = {tick.t_s:5.1f} s  viewpoint az {tick.viewpoint_deg[0]:+5.1f} deg, "
                        f"el {tick.viewpoint_deg[1]:+5.1f} deg")
                cv2.putText(image, text, (12, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
                writer.append_data(image)
        finally:
            writer.close()
            self.overview.close()
            self.gripper.close()
            shutil.rmtree(self.folder, ignore_errors=True)
        return self.path
