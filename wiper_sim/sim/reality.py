"""The reality profile's errors of one trial, drawn from its seed: what the real cell gets wrong and the robot
does not know (the keys in config/reality.py; each value's source in docs/reality.md).

Ground truth only. The twin renders, moves and casts the true mist mask with the true values; the trial (and its
perception) gets the nominal calibration, the arm's reported poses and the webcam's stamps, through the device
interfaces; result.json lists the drawn errors in its `reality` section (sim.backend.GroundTruth.reality()).

The draws come from their own random streams, `np.random.default_rng([seed, REALITY_STREAM, k])`, so that the
twin's other streams (mist, ink, noise, torque sensors: the world's generator) are untouched whatever the profile,
and an `ideal` trial is the trial it was before the profile existed. Every draw is a unit deviate scaled by its
spread, drawn in a fixed order: changing one key's spread leaves every other error as it was.

The errors and their frames:
- hand-eye: `cam_nominal_T_cam_true`, a rigid error in the nominal camera frame (CV convention). The nominal camera
  is the MJCF's `camera_site` (what the hand-eye calibration says); the rendering camera sits at site @ error.
- intrinsics: the true focal lengths are the nominal ones times (1 + e) (one e for fx and fy: a calibration's focal
  error is a scale), the true principal point the nominal plus (dx, dy) px; the true lens has a radial k1
  (normalised coordinates) that the nominal, distortion-free model leaves out.
- arm: the arm reports `world_T_tcp_reported = D @ world_T_tcp_true` for every tool frame, D a rigid world-frame
  error: a rotation R about the pivot c (the stage's origin, the middle of the trial's workspace) and a translation
  t, D = T(c + t) R T(-c); so at the workspace its translation error is t and its rotation R. Repeatability adds a
  translation p_k drawn anew for pass k (a pass begins with each camera stream; pass 0 is before the first):
  D_k = T(p_k) D. Commands are in the arm's frame: a set-point X takes the tool truly to D_k^-1 X.
- timing: each frame's stamp is the exposure's middle plus a uniform deviate of `timestamp_jitter_ms` full width.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import cv2
import numpy as np

from wiper_sim.config import RealityConfig, Scenario, is_ideal, resolve_reality
from wiper_sim.geometry import CameraIntrinsics, axis_angle, invert, make_pose

REALITY_STREAM = 0x7EA1
# Sub-streams of the reality generator: the per-trial draws, the passes' repeatability offsets, the frames' jitter,
# the webcam's noise.
STREAM_TRIAL, STREAM_PASSES, STREAM_JITTER, STREAM_WEBCAM = 0, 1, 2, 3
UNDISTORT_ITERATIONS = 8


def reality_rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), REALITY_STREAM, stream])


def rigid_error(rotation_vector_rad: np.ndarray, translation_m: np.ndarray) -> np.ndarray:
    """A 4x4 pose from a rotation vector (rad) and a translation (m)."""
    angle = float(np.linalg.norm(rotation_vector_rad))
    rotation = axis_angle(rotation_vector_rad, angle) if angle > 0.0 else np.eye(3)
    return make_pose(rotation, translation_m)


# --------------------------------------------------------------------------------------------- the arm's frame


class ArmPoseError:
    """Where the arm says its tools are against where they are: reported = D_k @ true (see the module docstring).

    `identity` (every spread 0): `reported` and `to_true` return their argument itself, so an ideal trial runs
    the same arithmetic as before the profile existed."""

    def __init__(self, cfg: RealityConfig, seed: int, pivot_world_m: np.ndarray, unit_translation: np.ndarray,
                 unit_rotation: np.ndarray):
        self.translation_mm = np.asarray(unit_translation, float) * cfg.arm_accuracy_mm
        self.rotation_deg = np.asarray(unit_rotation, float) * cfg.arm_accuracy_deg
        self.pivot_m = np.asarray(pivot_world_m, float).copy()
        rotation = rigid_error(np.deg2rad(self.rotation_deg), np.zeros(3))
        self.fixed = make_pose(None, self.pivot_m + self.translation_mm / 1000.0) @ rotation \
            @ make_pose(None, -self.pivot_m)
        self.repeatability_mm = float(cfg.path_repeatability_mm)
        self._pass_rng = reality_rng(seed, STREAM_PASSES)
        self.pass_offsets_mm: list[np.ndarray] = []
        self.identity = cfg.arm_accuracy_mm == 0.0 and cfg.arm_accuracy_deg == 0.0 and self.repeatability_mm == 0.0
        self.next_pass()

    def next_pass(self) -> None:
        """A new pass (the arm approaches the path again): a new repeatability offset."""
        offset = self._pass_rng.standard_normal(3) * self.repeatability_mm
        self.pass_offsets_mm.append(offset)
        self.current = make_pose(None, offset / 1000.0) @ self.fixed
        self._current_inv = invert(self.current)

    def reported(self, world_T_true: np.ndarray) -> np.ndarray:
        """The pose the arm reports for a tool truly at `world_T_true`."""
        return world_T_true if self.identity else self.current @ world_T_true

    def to_true(self, world_T_commanded: np.ndarray) -> np.ndarray:
        """Where a set-point in the arm's frame truly takes the tool."""
        return world_T_commanded if self.identity else self._current_inv @ world_T_commanded


# --------------------------------------------------------------------------------------------- the camera


class CameraErrors:
    """The gripper camera's true hand-eye transform, intrinsics and lens distortion against the nominal ones."""

    def __init__(self, cfg: RealityConfig, nominal: CameraIntrinsics, unit_translation: np.ndarray,
                 unit_rotation: np.ndarray, unit_lens: np.ndarray):
        self.hand_eye_translation_mm = np.asarray(unit_translation, float) * cfg.hand_eye_translation_mm
        self.hand_eye_rotation_deg = np.asarray(unit_rotation, float) * cfg.hand_eye_rotation_deg
        self.hand_eye_identity = cfg.hand_eye_translation_mm == 0.0 and cfg.hand_eye_rotation_deg == 0.0
        self.cam_nominal_T_cam_true = rigid_error(np.deg2rad(self.hand_eye_rotation_deg),
                                                  self.hand_eye_translation_mm / 1000.0)
        lens = np.asarray(unit_lens, float)
        self.focal_error = float(lens[0] * cfg.focal_error_pct / 100.0)
        self.principal_point_px = lens[1:3] * cfg.principal_point_error_px
        self.k1 = float(lens[3] * cfg.distortion_k1)
        self.nominal = nominal
        if cfg.focal_error_pct == 0.0 and cfg.principal_point_error_px == 0.0:
            self.intrinsics = nominal  # the very object: the ideal path is untouched
        else:
            s = 1.0 + self.focal_error
            self.intrinsics = dataclasses.replace(nominal, fx=nominal.fx * s, fy=nominal.fy * s,
                                                  cx=nominal.cx + float(self.principal_point_px[0]),
                                                  cy=nominal.cy + float(self.principal_point_px[1]))
        self._maps: tuple[np.ndarray, np.ndarray] | None = None
        self._mask_maps: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ pose
    def true_camera(self, world_T_cam_nominal: np.ndarray) -> np.ndarray:
        """The true camera pose of a nominal (site) pose."""
        return world_T_cam_nominal if self.hand_eye_identity else world_T_cam_nominal @ self.cam_nominal_T_cam_true

    # ------------------------------------------------------------------ lens
    @property
    def distorted(self) -> bool:
        return self.k1 != 0.0

    def distort_point(self, uv_pinhole: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of the true pinhole camera to where the true (distorted) lens puts them."""
        k = self.intrinsics
        uv = np.atleast_2d(np.asarray(uv_pinhole, float))
        x, y = (uv[:, 0] - k.cx) / k.fx, (uv[:, 1] - k.cy) / k.fy
        scale = 1.0 + self.k1 * (x * x + y * y)
        return np.column_stack([k.fx * x * scale + k.cx, k.fy * y * scale + k.cy])

    def _source_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """For every pixel of the distorted image, the pixel of the true pinhole image it shows (float32 maps)."""
        k = self.intrinsics
        u, v = np.meshgrid(np.arange(k.width, dtype=np.float64), np.arange(k.height, dtype=np.float64))
        xd, yd = (u - k.cx) / k.fx, (v - k.cy) / k.fy
        x, y = xd.copy(), yd.copy()
        for _ in range(UNDISTORT_ITERATIONS):  # invert x_d = x (1 + k1 r^2) by fixed-point iteration
            scale = 1.0 + self.k1 * (x * x + y * y)
            x, y = xd / scale, yd / scale
        return (k.fx * x + k.cx).astype(np.float32), (k.fy * y + k.cy).astype(np.float32)

    def distort_image(self, image: np.ndarray) -> np.ndarray:
        """The true lens's image of a render through the true pinhole camera (bilinear; edges replicated where a
        pincushion lens would look past the render, at most a few px at the corners)."""
        if not self.distorted:
            return image
        if self._maps is None:
            self._mask_maps = self._source_maps()
            self._maps = cv2.convertMaps(*self._mask_maps, cv2.CV_16SC2)
        return cv2.remap(image, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def distort_mask(self, mask: np.ndarray) -> np.ndarray:
        """The same resampling of a bool mask cast through the true pinhole camera (nearest pixel)."""
        if not self.distorted:
            return mask
        if self._mask_maps is None:
            self._mask_maps = self._source_maps()
        out = cv2.remap(mask.astype(np.uint8), self._mask_maps[0], self._mask_maps[1], cv2.INTER_NEAREST,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out.astype(bool)


# --------------------------------------------------------------------------------------------- the trial


@dataclass
class TrialReality:
    """Every drawn error of one trial, and the per-frame draws as they happen."""

    config: RealityConfig
    seed: int
    camera: CameraErrors
    arm: ArmPoseError
    _jitter_rng: np.random.Generator
    frame_jitter_ms: list[float] = field(default_factory=list)
    mist: dict = field(default_factory=dict)  # the mist's appearance settings (mist_record), for the record

    @classmethod
    def draw(cls, scenario: Scenario, pivot_world_m: np.ndarray) -> TrialReality:
        cfg = resolve_reality(scenario.reality, scenario.camera)
        c = scenario.camera
        nominal = CameraIntrinsics.from_fovy(c.width, c.height, c.fovy_deg)
        # Unit deviates in a fixed order, whatever the spreads: hand-eye t, r; arm t, r; focal, principal x, y, k1.
        unit = reality_rng(scenario.seed, STREAM_TRIAL).standard_normal(16)
        camera = CameraErrors(cfg, nominal, unit[0:3], unit[3:6], unit[12:16])
        arm = ArmPoseError(cfg, scenario.seed, pivot_world_m, unit[6:9], unit[9:12])
        return cls(cfg, scenario.seed, camera, arm, reality_rng(scenario.seed, STREAM_JITTER),
                   mist=mist_record(cfg, scenario))

    @property
    def ideal(self) -> bool:
        return is_ideal(self.config)

    @property
    def readout_s(self) -> float:
        return self.config.rolling_shutter_ms / 1000.0

    def frame_jitter_s(self) -> float:
        """The next frame's stamp error (s): 0 without jitter (and no draw)."""
        width = self.config.timestamp_jitter_ms
        if width <= 0.0:
            return 0.0
        jitter_ms = float(self._jitter_rng.uniform(-0.5, 0.5)) * width
        self.frame_jitter_ms.append(jitter_ms)
        return jitter_ms / 1000.0

    def webcam_rng(self) -> np.random.Generator:
        return reality_rng(self.seed, STREAM_WEBCAM)

    def record(self) -> dict:
        """The drawn errors, JSON-ready (result.json's `reality` section: truth, never shown to perception)."""
        cfg, cam, arm = self.config, self.camera, self.arm  # "spreads": the resolved keys (1-sigma, widths, modes)
        jitter = np.asarray(self.frame_jitter_ms, float)

        def num(x) -> float:
            return float(x) + 0.0  # no -0.0 in the record

        def vec(v):
            return [num(x) for x in v]

        return {
            "profile": cfg.profile,
            "spreads": {k: getattr(cfg, k) for k in (f.name for f in dataclasses.fields(cfg)) if k != "profile"},
            "hand_eye_translation_mm": vec(cam.hand_eye_translation_mm),
            "hand_eye_rotation_deg": vec(cam.hand_eye_rotation_deg),
            "focal_error_pct": num(100.0 * cam.focal_error),
            "principal_point_error_px": vec(cam.principal_point_px),
            "distortion_k1": num(cam.k1),
            "arm_translation_mm": vec(arm.translation_mm),
            "arm_rotation_deg": vec(arm.rotation_deg),
            "arm_pivot_m": vec(arm.pivot_m),
            "path_offsets_mm": [vec(p) for p in arm.pass_offsets_mm],
            "frame_jitter_n": int(jitter.size),
            "frame_jitter_std_ms": float(jitter.std()) if jitter.size else 0.0,
            "frame_jitter_max_abs_ms": float(np.abs(jitter).max()) if jitter.size else 0.0,
            "mist": dict(self.mist),
        }


def mist_record(cfg: RealityConfig, scenario: Scenario) -> dict:
    """The mist's appearance as the twin draws it (docs/reality.md, "The mist's appearance"): the grain model, and
    for the physical grain its amplitude (relative std of the film thickness), correlation length and cut-off (mm);
    the forward-scattering asymmetry g and the plate reflectance its mirrored paths use."""
    from wiper_sim.sim.mist_grain import GLASS_REFLECTANCE, eddy_scale_mm

    plate = scenario.plate
    record = {"grain": cfg.mist_grain, "forward_scattering_g": float(cfg.mist_forward_scattering_g),
              "plate_reflectance": float(plate.mirror_reflectance if plate.material == "mirror"
                                         else GLASS_REFLECTANCE)}
    if cfg.mist_grain == "physical":
        record.update(grain_amplitude=float(cfg.mist_grain_amplitude),
                      eddy_scale_mm=round(eddy_scale_mm(scenario.mist, scenario.humidifier,
                                                        scenario.spray.distance_mm), 4),
                      grain_cutoff_mm=float(scenario.mist.grain_cutoff_mm),
                      unevenness_std=float(scenario.mist.unevenness_std))
    else:
        record.update(grain_std=float(scenario.mist.grain_std), grain_size_mm=float(scenario.mist.grain_size_mm),
                      unevenness_std=float(scenario.mist.unevenness_std))
    return record


def reality_of(world) -> TrialReality:
    """The world's drawn errors (drawn once, shared by its arm and camera)."""
    if getattr(world, "reality", None) is None:
        world.reality = TrialReality.draw(world.scenario, world.cell.world_T_stage[:3, 3])
    return world.reality
