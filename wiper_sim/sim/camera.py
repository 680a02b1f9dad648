"""Offscreen rendering of the cell and the simulated gripper camera behind the Camera interface.

Each `SimRenderer` owns one EGL context. The plate's decals (mist, ink) change during a trial: their textures
live in `model.tex_data`, and every renderer uploads a decal again, with its own context current, when the
decal's version has moved since its last upload (an upload with another context current lands elsewhere,
silently — FACTS.md).
"""

from __future__ import annotations

import time
from typing import Callable

import mujoco
import numpy as np

from wiper_sim.geometry import CameraIntrinsics, axis_angle
from wiper_sim.robot.interfaces import Frame
from wiper_sim.sim.optics import add_sensor_noise, image_motion_px, motion_blur
from wiper_sim.sim.world import SimWorld


class DecalBoard:
    """The decal textures of a world: who draws each one and how often it has changed."""

    def __init__(self, world: SimWorld):
        self.world = world
        self.versions: dict[str, int] = {}
        self.sources: dict[str, Callable[[], np.ndarray]] = {}

    def register(self, geom_name: str, rgba_source: Callable[[], np.ndarray]) -> None:
        self.sources[geom_name] = rgba_source
        self.versions[geom_name] = self.versions.get(geom_name, 0) + 1

    def touch(self, geom_name: str) -> None:
        self.versions[geom_name] += 1

    def write(self, geom_name: str) -> int:
        """Copy the current texture into model.tex_data; returns the texture id."""
        model = self.world.model
        tex = self.world.cell.decal_textures[geom_name]
        rgba = self.sources[geom_name]()
        adr = model.tex_adr[tex]
        expected = model.tex_height[tex] * model.tex_width[tex] * model.tex_nchannel[tex]
        if rgba.size != expected:
            raise ValueError(f"decal {geom_name}: texture has {rgba.size} values, the model expects {expected}")
        model.tex_data[adr:adr + expected] = rgba.reshape(-1)
        return tex


def decal_board(world: SimWorld) -> DecalBoard:
    if not hasattr(world, "decals"):
        world.decals = DecalBoard(world)
    return world.decals


class SimRenderer:
    """One offscreen renderer with its own GL context, keeping the decals current."""

    def __init__(self, world: SimWorld, width: int, height: int, segmentation: bool = False):
        self.world = world
        self.renderer = mujoco.Renderer(world.model, height, width)
        self.segmentation = segmentation
        if segmentation:
            self.renderer.enable_segmentation_rendering()
        self._uploaded: dict[str, int] = {}
        self.board = decal_board(world)

    def _upload_decals(self) -> None:
        if self.segmentation:
            return
        for name, version in self.board.versions.items():
            if self._uploaded.get(name) == version:
                continue
            tex = self.board.write(name)
            self.renderer._gl_context.make_current()
            mujoco.mjr_uploadTexture(self.world.model, self.renderer._mjr_context, tex)
            self._uploaded[name] = version

    def render(self, camera: str | int) -> np.ndarray:
        self._upload_decals()
        self.renderer.update_scene(self.world.data, camera=camera)
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()


class SimCamera:
    """The gripper camera: renders, blurs with the camera's own motion, adds sensor noise.

    `world_T_cam` of each frame comes from the arm's measured kinematics (the camera site, CV convention), as a
    hand-eye calibration would give it on the robot. The true mist mask of every frame is kept aside, for
    scoring only, in `truth_masks` (keyed by the frame's `meta["index"]`).

    Each frame's `meta` also carries what it cost this computer, in wall milliseconds: `render_ms`, the MuJoCo
    render (decal uploads, scene update, render and readback), and `capture_ms`, the whole capture (the render, the
    motion blur, the sensor noise and the true mist mask). A trial takes their medians; a hardware camera has none.
    """

    def __init__(self, world: SimWorld, truth_mask_fn: Callable[[np.ndarray, CameraIntrinsics, np.ndarray], np.ndarray]
                 | None = None, camera_name: str = "gripper_camera", site_name: str = "camera_site",
                 truth_needed: Callable[[], bool] | None = None):
        cfg = world.scenario.camera
        self.world = world
        self.config = cfg
        self._intrinsics = CameraIntrinsics.from_fovy(cfg.width, cfg.height, cfg.fovy_deg)
        self.renderer = SimRenderer(world, cfg.width, cfg.height)
        self.camera_id = world.model.camera(camera_name).id
        self.site_id = world.model.site(site_name).id
        self.truth_mask_fn = truth_mask_fn
        self.truth_needed = truth_needed or (lambda: True)
        self._occlusion_renderer: SimRenderer | None = None
        self.truth_masks: dict[int, np.ndarray] = {}
        self._index = 0
        self._stream: list[Frame] | None = None
        self._next_stream_t = 0.0
        self.rng = np.random.default_rng(world.rng.integers(2**63))

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    @property
    def fps(self) -> float:
        return self.config.fps

    # ------------------------------------------------------------------ capture
    def _site_pose(self) -> np.ndarray:
        data = self.world.data
        pose = np.eye(4)
        pose[:3, :3] = data.site_xmat[self.site_id].reshape(3, 3)
        pose[:3, 3] = data.site_xpos[self.site_id]
        return pose

    def _pose_offset(self, pose: np.ndarray, velocity: np.ndarray, dt: float) -> np.ndarray:
        out = pose.copy()
        omega = velocity[:3]
        angle = np.linalg.norm(omega) * dt
        if angle > 1e-12:
            out[:3, :3] = axis_angle(omega, angle) @ pose[:3, :3]
        out[:3, 3] = pose[:3, 3] + velocity[3:] * dt
        return out

    def _site_velocity(self) -> np.ndarray:
        velocity = np.zeros(6)  # world frame: angular then linear, at the site
        mujoco.mj_objectVelocity(self.world.model, self.world.data, mujoco.mjtObj.mjOBJ_SITE, self.site_id,
                                 velocity, 0)
        return velocity

    def _paired_pose(self, world_T_cam: np.ndarray) -> np.ndarray:
        """The pose the frame is stamped with: the exposure's pose, or with `pose_latency_ms` the pose that long
        before (constant-velocity backward extrapolation: tens of ms on a smooth arc)."""
        latency = self.config.pose_latency_ms / 1000.0
        if latency <= 0.0:
            return world_T_cam
        return self._pose_offset(world_T_cam, self._site_velocity(), -latency)

    def _blur(self, image: np.ndarray, world_T_cam: np.ndarray) -> np.ndarray:
        exposure = self.config.exposure_ms / 1000.0
        if not self.config.motion_blur or exposure <= 0.0:
            return image
        velocity = self._site_velocity()
        start = self._pose_offset(world_T_cam, velocity, -exposure / 2.0)
        end = self._pose_offset(world_T_cam, velocity, exposure / 2.0)
        depth = self._depth_to_plate(world_T_cam)
        return motion_blur(image, image_motion_px(start, end, self._intrinsics, depth))

    def _depth_to_plate(self, world_T_cam: np.ndarray) -> float:
        """Distance along the optical axis to the plate plane (physics of the blur, not perception)."""
        world_T_plate = self.world.world_T_plate()
        normal = world_T_plate[:3, 2]
        axis = world_T_cam[:3, 2]
        denom = float(np.dot(axis, normal))
        if abs(denom) < 1e-6:
            return 0.2
        depth = float(np.dot(world_T_plate[:3, 3] - world_T_cam[:3, 3], normal) / denom)
        return depth if depth > 0 else 0.2

    def _occlusion(self) -> np.ndarray:
        """Pixels where something other than the plate and its decals is in front (1/4-resolution pass)."""
        cfg = self.config
        if self._occlusion_renderer is None:
            self._occlusion_renderer = SimRenderer(self.world, max(cfg.width // 4, 16), max(cfg.height // 4, 12),
                                                   segmentation=True)
        seg = self._occlusion_renderer.render(self.camera_id)
        ids = seg[..., 0]
        types = seg[..., 1]
        cell = self.world.cell
        plate_geoms = [cell.ids["geom:plate_face"], cell.ids["geom:mist_decal"], cell.ids["geom:ink_decal"]]
        on_plate = np.isin(ids, plate_geoms) & (types == int(mujoco.mjtObj.mjOBJ_GEOM))
        background = ids < 0
        occluded_small = ~(on_plate | background)
        return np.repeat(np.repeat(occluded_small, 4, axis=0), 4, axis=1)[: cfg.height, : cfg.width]

    def _capture(self) -> Frame:
        t0 = time.perf_counter()
        world_T_cam = self._site_pose()
        t_render = time.perf_counter()
        image = self.renderer.render(self.camera_id)
        render_ms = (time.perf_counter() - t_render) * 1000.0
        image = self._blur(image, world_T_cam)
        image = add_sensor_noise(image, self.config.noise_std, self.rng)
        frame = Frame(image=image, stamp_s=self.world.time, world_T_cam=self._paired_pose(world_T_cam),
                      intrinsics=self._intrinsics,
                      exposure_s=self.config.exposure_ms / 1000.0, meta={"index": self._index})
        if self.truth_mask_fn is not None:
            if self.truth_needed():
                plate_T_cam = self.world.plate_T(world_T_cam)
                self.truth_masks[self._index] = self.truth_mask_fn(plate_T_cam, self._intrinsics, self._occlusion())
            else:  # no visible mist anywhere: the true mask is empty, no need to cast rays
                self.truth_masks[self._index] = np.zeros((self.config.height, self.config.width), bool)
        frame.meta["render_ms"] = round(render_ms, 3)
        frame.meta["capture_ms"] = round((time.perf_counter() - t0) * 1000.0, 3)
        self._index += 1
        return frame

    # ------------------------------------------------------------------ Camera interface
    def frame(self) -> Frame:
        return self._capture()

    def start_stream(self) -> None:
        self._stream = []
        self._next_stream_t = self.world.time
        self.world.add_hook("camera_stream", self._stream_tick)

    def _stream_tick(self, world: SimWorld, dt: float) -> None:
        # Frames fall on the camera's own clock; a control tick may hold zero or one frame at 30 fps.
        while world.time + 1e-9 >= self._next_stream_t:
            self._stream.append(self._capture())
            self._next_stream_t += 1.0 / self.config.fps

    def stop_stream(self) -> list[Frame]:
        self.world.remove_hook("camera_stream")
        frames, self._stream = self._stream or [], None
        return frames

    def close(self) -> None:
        self.renderer.close()
        if self._occlusion_renderer is not None:
            self._occlusion_renderer.close()
