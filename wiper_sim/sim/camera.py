"""Offscreen rendering of the cell and the simulated gripper camera behind the Camera interface.

Each `SimRenderer` owns one EGL context. The plate's decals (mist, ink) change during a trial: their textures
live in `model.tex_data`, and every renderer uploads a decal again, with its own context current, when the
decal's version has moved since its last upload (an upload with another context current lands elsewhere,
silently — FACTS.md).
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import cv2
import mujoco
import numpy as np

from wiper_sim.geometry import MUJOCO_CAM_T_CV_CAM, CameraIntrinsics, axis_angle, identity4, invert
from wiper_sim.robot.interfaces import Frame
from wiper_sim.sim.decal_culling import DecalCuller, DecalQuad, Footprint, texel_footprint
from wiper_sim.sim.optics import add_sensor_noise, image_motion_px, motion_blur
from wiper_sim.sim.reality import TrialReality, reality_of
from wiper_sim.sim.segmentation_pass import SegmentationPass
from wiper_sim.sim.webcam import WebcamParams, WebcamPipeline, apply_rolling_shutter, rolling_shutter_matrix
from wiper_sim.sim.world import SimWorld

# The image velocity for the rolling shutter is taken over this window when the exposure is 0 (no blur).
VELOCITY_WINDOW_S = 0.002


def advance_pose(world_T_x: np.ndarray, velocity: np.ndarray, dt_s: float) -> np.ndarray:
    """The pose `dt_s` seconds later (earlier for dt_s < 0) under a constant world-frame velocity
    (angular rad/s, then linear m/s, at the frame's origin: mj_objectVelocity's layout)."""
    out = world_T_x.copy()
    omega = velocity[:3]
    angle = float(np.linalg.norm(omega)) * dt_s  # signed: a negative dt turns back
    if abs(angle) > 1e-12:
        out[:3, :3] = axis_angle(omega, angle) @ world_T_x[:3, :3]
    out[:3, 3] = world_T_x[:3, 3] + velocity[3:] * dt_s
    return out


class DecalBoard:
    """The decal textures of a world: who draws each one and how often it has changed.

    A view-dependent decal (`register(..., view_dependent=True)`: the mist's forward scattering) is drawn for the
    camera being rendered: its source takes that camera's world position (m), and a renderer uploads it again
    whenever its version or the camera's position has moved since its last upload, unless its `view_matters`
    says that no view can change it now (a dry mist film: every texel transparent). Each write also finds the texels
    that can show (`footprints`, sim/decal_culling.py), so that a renderer can leave out a decal its view misses."""

    def __init__(self, world: SimWorld):
        self.world = world
        self.versions: dict[str, int] = {}
        self.sources: dict[str, Callable[..., np.ndarray]] = {}
        self.view_dependent: dict[str, bool] = {}
        self._view_matters: dict[str, Callable[[], bool]] = {}
        self.footprints: dict[str, Footprint] = {}  # of the texture last written into the model
        # The stamp (version, and the view where it matters) of the texture each decal last wrote into the model:
        # a second renderer asking for the same one (the video's gripper view beside the scan's camera, the video's
        # two views sharing one shading) uploads what is there instead of drawing it again.
        self._in_model: dict[str, object] = {}
        self.quads = {name: DecalQuad(world.model, mesh, world.cell.decal_textures[name])
                      for name, mesh in world.cell.decal_meshes.items()}
        self.quad_geoms = {world.cell.ids[f"geom:{name}"]: name for name in self.quads}  # geom id -> decal

    def register(self, geom_name: str, rgba_source: Callable[..., np.ndarray], view_dependent: bool = False,
                 view_matters: Callable[[], bool] | None = None) -> None:
        """`rgba_source()` (or `rgba_source(camera_world_m)` if `view_dependent`) gives the texture; for a
        view-dependent one, `view_matters()` (default: always) says whether two views would get different textures
        now, so that a texture no view can change is not drawn and uploaded again for every camera position."""
        self.sources[geom_name] = rgba_source
        self.view_dependent[geom_name] = bool(view_dependent)
        self._view_matters[geom_name] = view_matters or (lambda: True)
        self.versions[geom_name] = self.versions.get(geom_name, 0) + 1

    def camera_position(self, camera: str | int) -> np.ndarray:
        """World position (m) of an MJCF camera now (its true pose: the reality profile moves it)."""
        cam = self.world.model.camera(camera).id if isinstance(camera, str) else int(camera)
        return np.array(self.world.data.cam_xpos[cam], float)

    def written(self, have: dict[str, object], camera: str | int):
        """Each decal whose texture as seen from `camera` differs from the one stamped in `have` (name -> stamp: its
        version, and the camera's position where the view matters), drawn into the model now: yields (name, stamp,
        texture id). The caller uploads the texture and records the stamp."""
        view = None
        for name, version in self.versions.items():
            stamp = version
            if self.view_dependent.get(name):
                view = self.camera_position(camera) if view is None else view
                if self.view_matters(name):
                    stamp = (version, tuple(view))
            if have.get(name) != stamp:
                yield name, stamp, self.write(name, view, stamp)

    def view_matters(self, geom_name: str) -> bool:
        """Whether the decal's texture now differs from one camera position to another."""
        return self.view_dependent.get(geom_name, False) and self._view_matters[geom_name]()

    def touch(self, geom_name: str) -> None:
        self.versions[geom_name] += 1

    def write(self, geom_name: str, camera_world_m: np.ndarray | None = None, stamp: object = None) -> int:
        """Copy the current texture (a view-dependent one: as seen from `camera_world_m`) into model.tex_data;
        returns the texture id. With `stamp` (what identifies the texture: its version, and the view where the view
        matters) a texture that is in the model already under that stamp is not drawn again."""
        model = self.world.model
        tex = self.world.cell.decal_textures[geom_name]
        if stamp is not None and self._in_model.get(geom_name) == stamp:
            return tex
        self._in_model.pop(geom_name, None)  # until the new texture is in
        if self.view_dependent.get(geom_name):
            if camera_world_m is None:
                raise ValueError(f"decal {geom_name}: a view-dependent decal needs the rendering camera's position")
            rgba = self.sources[geom_name](camera_world_m)
        else:
            rgba = self.sources[geom_name]()
        adr = model.tex_adr[tex]
        expected = model.tex_height[tex] * model.tex_width[tex] * model.tex_nchannel[tex]
        if rgba.size != expected:
            raise ValueError(f"decal {geom_name}: texture has {rgba.size} values, the model expects {expected}")
        model.tex_data[adr:adr + expected] = rgba.reshape(-1)
        self.footprints[geom_name] = texel_footprint(
            np.reshape(rgba, (model.tex_height[tex], model.tex_width[tex], model.tex_nchannel[tex])))
        if stamp is not None:
            self._in_model[geom_name] = stamp
        return tex


def decal_board(world: SimWorld) -> DecalBoard:
    if not hasattr(world, "decals"):
        world.decals = DecalBoard(world)
    return world.decals


class SimRenderer:
    """One offscreen renderer with its own GL context, keeping the decals current.

    With `cull_decals` (the default) a frame leaves out each decal whose texture shows nothing inside the view
    (sim/decal_culling.py): the same pixels, bit for bit, at about half a 1280x720 frame's cost on a CPU rasteriser
    while the mist is dry or the ink out of view. A renderer with shadows draws them all."""

    def __init__(self, world: SimWorld, width: int, height: int):
        self.world = world
        self.renderer = mujoco.Renderer(world.model, height, width)
        self.cull_decals = True
        # The camera whose position shades a view-dependent decal (the mist's forward scattering) in this renderer's
        # frames; None: the camera being rendered. A video's overview may borrow the gripper camera's shading.
        self.decal_view_camera: str | int | None = None
        self._uploaded: dict[str, int] = {}
        self._footprints: dict[str, Footprint] = {}  # of each decal texture as uploaded into this context
        self.board = decal_board(world)
        self.culled: list[str] = []  # the decals the last frame left out
        self._culler = DecalCuller(self.board.quads, self.board.quad_geoms)

    def _upload_decals(self, camera: str | int) -> None:
        shading = camera if self.decal_view_camera is None else self.decal_view_camera
        for name, stamp, tex in self.board.written(self._uploaded, shading):
            self.renderer._gl_context.make_current()
            mujoco.mjr_uploadTexture(self.world.model, self.renderer._mjr_context, tex)
            self._uploaded[name] = stamp
            self._footprints[name] = self.board.footprints[name]

    def _cull_decals(self) -> None:
        """Leave out of the updated scene every decal whose showing texels lie outside the view (drawn as nothing,
        so that the other transparent geoms keep their order)."""
        if not self.cull_decals:
            self.culled = []
            return
        self.culled = self._culler.cull(self.renderer.scene, self._footprints, self.renderer.width,
                                        self.renderer.height, self.renderer._mjr_context.shadowSize)

    @property
    def reflection(self) -> bool:
        """Whether frames draw the mirror's reflection (MuJoCo's reflection pass; on by default)."""
        return bool(self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION])

    @reflection.setter
    def reflection(self, on: bool) -> None:
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = bool(on)

    def render(self, camera: str | int) -> np.ndarray:
        self._upload_decals(camera)
        self.renderer.update_scene(self.world.data, camera=camera)
        self._cull_decals()
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()


class SimCamera:
    """The gripper camera: renders, blurs with the camera's own motion, adds sensor noise (or the webcam's
    pipeline), through the reality profile's true camera (sim/reality.py).

    What a frame carries is what the robot knows: `world_T_cam` is the arm's reported pose of the nominal camera
    (the `camera_site`: the hand-eye calibration), at the frame's stamp (the webcam's host stamp, with its jitter)
    less `pose_latency_ms`; `intrinsics` are the nominal ones. The image is rendered from the true camera (the site
    composed with the hand-eye error; the true focal length, principal point and lens distortion) and the true mist
    mask of every frame, cast through that same true camera, is kept aside for scoring only in `truth_masks`
    (keyed by the frame's `meta["index"]`). With the ideal profile true and nominal coincide.

    Each frame's `meta` also carries what it cost this computer, in wall milliseconds: `render_ms`, the MuJoCo
    render (decal uploads, scene update, render and readback), and `capture_ms`, the whole capture (the render, the
    lens, the motion blur, the sensor or webcam pipeline and the true mist mask). A trial takes their medians; a
    hardware camera has none.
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
        self._occlusion_pass: SegmentationPass | None = None  # drawn in self.renderer's GL context
        self.truth_masks: dict[int, np.ndarray] = {}
        self._index = 0
        self._stream: list[Frame] | None = None
        self._next_stream_t = 0.0
        # A stream's frames are developed (lens, blur, sensor) on a thread of their own while the physics goes on;
        # the result is the same as developing each in turn (every generator is the camera's, seeded per frame).
        self.develop_in_thread = True
        self._develop_pool: ThreadPoolExecutor | None = None
        self._pending: list = []
        self._on_stream_frame: Callable[[Frame], None] | None = None  # stream_frames_to's listener
        self.rng = np.random.default_rng(world.rng.integers(2**63))
        self.reality: TrialReality = reality_of(world)
        self._configure_true_camera()
        self.webcam: WebcamPipeline | None = None
        if self.reality.config.webcam == "realistic":
            params = WebcamParams.realistic(readout_s=self.reality.readout_s,
                                            nominal_exposure_s=max(cfg.exposure_ms, 0.01) / 1000.0,
                                            max_exposure_s=max(1.0 / cfg.fps, 1e-4))
            self.webcam = WebcamPipeline(params, self.reality.webcam_rng())

    def _configure_true_camera(self) -> None:
        """Put the rendering camera at the true pose (site @ hand-eye error) with the true focal length and principal
        point (MuJoCo's sensorsize/intrinsic). Nothing changes where those errors are 0."""
        model, errors = self.world.model, self.reality.camera
        cam = self.camera_id
        if not errors.hand_eye_identity:
            body = model.cam_bodyid[cam]
            if model.site_bodyid[self.site_id] != body:
                raise ValueError("the gripper camera and its site must sit on one body")
            rotation = np.zeros(9)
            mujoco.mju_quat2Mat(rotation, model.site_quat[self.site_id])
            body_T_site = np.eye(4)
            body_T_site[:3, :3] = rotation.reshape(3, 3)
            body_T_site[:3, 3] = model.site_pos[self.site_id]
            body_T_cam = body_T_site @ errors.cam_nominal_T_cam_true @ invert(MUJOCO_CAM_T_CV_CAM)
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, np.ascontiguousarray(body_T_cam[:3, :3]).reshape(9))
            model.cam_pos[cam] = body_T_cam[:3, 3]
            model.cam_quat[cam] = quat
        k = errors.intrinsics
        if k is not errors.nominal:
            # Lengths in units of one pixel pitch; MuJoCo's principal offset moves the image the other way.
            model.cam_sensorsize[cam] = [k.width, k.height]
            model.cam_intrinsic[cam] = [k.fx, k.fy, (k.width - 1) / 2.0 - k.cx, (k.height - 1) / 2.0 - k.cy]

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    @property
    def fps(self) -> float:
        return self.config.fps

    # ------------------------------------------------------------------ capture
    def _site_pose(self) -> np.ndarray:
        data = self.world.data
        pose = identity4()
        pose[:3, :3] = data.site_xmat[self.site_id].reshape(3, 3)
        pose[:3, 3] = data.site_xpos[self.site_id]
        return pose

    def _pose_offset(self, pose: np.ndarray, velocity: np.ndarray, dt: float) -> np.ndarray:
        return advance_pose(pose, velocity, dt)

    def _site_velocity(self) -> np.ndarray:
        velocity = np.zeros(6)  # world frame: angular then linear, at the site
        mujoco.mj_objectVelocity(self.world.model, self.world.data, mujoco.mjtObj.mjOBJ_SITE, self.site_id,
                                 velocity, 0)
        return velocity

    def _stamp_and_pose(self, site_pose: np.ndarray) -> tuple[float, np.ndarray]:
        """The frame's stamp and the pose it is paired with: the webcam's host stamp (the exposure's middle plus the
        jitter), and the arm's reported pose of the nominal camera at that stamp, or with `pose_latency_ms` that long
        before (constant-velocity extrapolation: tens of ms on a smooth arc)."""
        jitter = self.reality.frame_jitter_s()
        offset = jitter - self.config.pose_latency_ms / 1000.0
        pose = site_pose if offset == 0.0 else self._pose_offset(site_pose, self._site_velocity(), offset)
        return self.world.time + jitter, self.reality.arm.reported(pose)

    def _image_motion(self, world_T_cam: np.ndarray,
                      intrinsics: CameraIntrinsics) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The blur's image displacement over the exposure (px; None: no blur) and the image velocity of the content
        (px/s; None when it was not needed), from the camera's motion now."""
        exposure = self.config.exposure_ms / 1000.0
        want_velocity = self.reality.readout_s > 0.0
        if not self.config.motion_blur or exposure <= 0.0:
            return None, self._image_velocity(world_T_cam, intrinsics, VELOCITY_WINDOW_S) if want_velocity else None
        velocity = self._site_velocity()
        start = self._pose_offset(world_T_cam, velocity, -exposure / 2.0)
        end = self._pose_offset(world_T_cam, velocity, exposure / 2.0)
        depth = self._depth_to_plate(world_T_cam)
        motion = image_motion_px(start, end, intrinsics, depth)
        return motion, motion / exposure

    def _image_velocity(self, world_T_cam: np.ndarray, intrinsics: CameraIntrinsics, window_s: float) -> np.ndarray:
        velocity = self._site_velocity()
        start = self._pose_offset(world_T_cam, velocity, -window_s / 2.0)
        end = self._pose_offset(world_T_cam, velocity, window_s / 2.0)
        return image_motion_px(start, end, intrinsics, self._depth_to_plate(world_T_cam)) / window_s

    def _rolling_mask(self, mask: np.ndarray, velocity_px_s: np.ndarray | None) -> np.ndarray:
        """The true mask through the rolling shutter's warp, as the image went (nearest pixel)."""
        readout = self.reality.readout_s
        if velocity_px_s is None or readout <= 0.0 or np.abs(velocity_px_s).max() * readout < 0.05:
            return mask  # as apply_rolling_shutter: under 1/20 px over the frame, no warp
        height, width = mask.shape
        out = cv2.warpAffine(mask.astype(np.uint8), rolling_shutter_matrix(height, velocity_px_s, readout),
                             (width, height), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_REPLICATE)
        return out.astype(bool)

    def _sensor(self, image: np.ndarray, velocity_px_s: np.ndarray | None, stamp_s: float | None = None) -> np.ndarray:
        """What the sensor and the webcam make of the image on the sensor: the rolling shutter, then the webcam's
        pipeline (realistic) or the Gaussian read noise of `camera.noise_std` (ideal). `stamp_s`: the simulated
        time of the exposure (default: now)."""
        if self.webcam is not None:
            stamp = self.world.time if stamp_s is None else stamp_s
            return self.webcam.process(image, stamp_s=stamp, image_velocity_px_s=velocity_px_s)
        if velocity_px_s is not None:
            image = apply_rolling_shutter(image, velocity_px_s, self.reality.readout_s)
        return add_sensor_noise(image, self.config.noise_std, self.rng)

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
        if self._occlusion_pass is None:
            # A quarter of the image each way, rounded up (at least 16 x 12), scaled back to the image's size.
            self._occlusion_pass = SegmentationPass(self.renderer.renderer, self.world.model,
                                                    max(-(-cfg.width // 4), 16), max(-(-cfg.height // 4), 12))
        seg = self._occlusion_pass.render(self.world.data, self.camera_id)
        ids = seg[..., 0]
        types = seg[..., 1]
        cell = self.world.cell
        plate_geoms = [cell.ids["geom:plate_face"], cell.ids["geom:mist_decal"], cell.ids["geom:ink_decal"]]
        on_plate = np.isin(ids, plate_geoms) & (types == int(mujoco.mjtObj.mjOBJ_GEOM))
        background = ids < 0
        occluded_small = ~(on_plate | background)
        # Nearest-pixel scaling (at an exact quarter, each small pixel becomes a 4 x 4 block).
        return cv2.resize(occluded_small.astype(np.uint8), (cfg.width, cfg.height),
                          interpolation=cv2.INTER_NEAREST).astype(bool)

    def _develop(self, image: np.ndarray, motion_px: np.ndarray | None, velocity_px_s: np.ndarray | None,
                 stamp_s: float) -> tuple[np.ndarray, float]:
        """The rendered image through the true lens, the motion blur and the sensor (or webcam); no world state is
        read, so a stream's frames develop on the camera's own thread, in order. Returns (image, wall ms)."""
        t0 = time.perf_counter()
        image = self.reality.camera.distort_image(image)
        if motion_px is not None:
            image = motion_blur(image, motion_px)
        return self._sensor(image, velocity_px_s, stamp_s), (time.perf_counter() - t0) * 1000.0

    def _capture(self, defer: bool = False, streamed: bool = False) -> Frame:
        """One frame. The world is read now (render, motion, stamps, the true mask); with `defer` (a stream's frame)
        the image is developed on the camera's thread, which puts it in and hands the frame to the stream's
        listener; a `streamed` frame developed here is handed to the listener here."""
        t0 = time.perf_counter()
        site_pose = self._site_pose()  # the nominal camera, where the arm truly has it
        errors = self.reality.camera
        world_T_cam = errors.true_camera(site_pose)  # the true camera: what renders, blurs and is scored
        t_render = time.perf_counter()
        image = self.renderer.render(self.camera_id)
        render_ms = (time.perf_counter() - t_render) * 1000.0
        motion, velocity = self._image_motion(world_T_cam, errors.intrinsics)
        exposure_stamp = self.world.time
        rendered, develop_ms = image, 0.0
        if not defer:
            image, develop_ms = self._develop(image, motion, velocity, exposure_stamp)
        stamp, paired = self._stamp_and_pose(site_pose)
        frame = Frame(image=None if defer else image, stamp_s=stamp, world_T_cam=paired, intrinsics=self._intrinsics,
                      exposure_s=self.config.exposure_ms / 1000.0, meta={"index": self._index})
        pending = None
        if defer:
            pending = self._developer().submit(self._develop_and_deliver, frame, rendered, motion, velocity,
                                               exposure_stamp)
        elif streamed and self._on_stream_frame is not None:
            self._on_stream_frame(frame)
        if self.truth_mask_fn is not None:
            if self.truth_needed():
                plate_T_cam = self.world.plate_T(world_T_cam)
                mask = self.truth_mask_fn(plate_T_cam, errors.intrinsics, self._occlusion())
                self.truth_masks[self._index] = self._rolling_mask(errors.distort_mask(mask), velocity)
            else:  # no visible mist anywhere: the true mask is empty, no need to cast rays
                self.truth_masks[self._index] = np.zeros((self.config.height, self.config.width), bool)
        frame.meta["render_ms"] = round(render_ms, 3)
        frame.meta["capture_ms"] = round((time.perf_counter() - t0) * 1000.0 + develop_ms, 3)
        if pending is not None:
            self._pending.append((frame, pending))
        self._index += 1
        return frame

    def _develop_and_deliver(self, frame: Frame, image: np.ndarray, motion_px, velocity_px_s,
                             stamp_s: float) -> tuple[np.ndarray, float]:
        """A stream frame developed on the camera's thread, its image put in, and handed to the stream's listener
        (`stream_frames_to`) before the stream can stop."""
        frame.image, develop_ms = self._develop(image, motion_px, velocity_px_s, stamp_s)
        if self._on_stream_frame is not None:
            self._on_stream_frame(frame)
        return frame.image, develop_ms

    def _developer(self) -> ThreadPoolExecutor:
        """The camera's one developing thread (one, so that the webcam's state and generators go in frame order)."""
        if self._develop_pool is None:
            self._develop_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="camera-develop")
        return self._develop_pool

    def _collect(self) -> None:
        """Wait for the stream's developing frames and put their images in."""
        pending, self._pending = self._pending, []
        for frame, future in pending:
            frame.image, develop_ms = future.result()
            frame.meta["capture_ms"] = round(frame.meta["capture_ms"] + develop_ms, 3)

    # ------------------------------------------------------------------ Camera interface
    def frame(self) -> Frame:
        return self._capture()

    def stream_frames_to(self, listener: Callable[[Frame], None] | None) -> None:
        """For the next stream (until it stops): call `listener(frame)` with each frame as soon as its image is
        ready, in time order, from the camera's thread (the trial analyses a scan while the arm still moves). An
        optional capability of a Camera: a trial works without it, with the frames `stop_stream` returns."""
        self._on_stream_frame = listener

    def start_stream(self) -> None:
        if self.reality.arm.repeatability_mm > 0.0:
            self.reality.arm.next_pass()  # each scan is a new pass of the arm along its path
        self._stream = []
        self._next_stream_t = self.world.time
        self.world.add_hook("camera_stream", self._stream_tick)

    def _stream_tick(self, world: SimWorld, dt: float) -> None:
        # Frames fall on the camera's own clock; a control tick may hold zero or one frame at 30 fps.
        while world.time + 1e-9 >= self._next_stream_t:
            self._stream.append(self._capture(defer=self.develop_in_thread, streamed=True))
            self._next_stream_t += 1.0 / self.config.fps

    def stop_stream(self) -> list[Frame]:
        self.world.remove_hook("camera_stream")
        try:
            self._collect()
        finally:
            frames, self._stream, self._on_stream_frame = self._stream or [], None, None
        return frames

    def close(self) -> None:
        if self._develop_pool is not None:
            self._develop_pool.shutdown(wait=True, cancel_futures=True)
            self._develop_pool = None
        self._occlusion_pass = None  # it borrows the renderer's contexts
        self.renderer.close()
