"""Synthetic misted-cross views: perception's test images, written independently of the simulator.

It projects a cross of mist lying on a tilted plate through the pinhole camera of `wiper_sim.geometry` and
composites it over a background, with grain, sensor noise and motion blur, so perception can be tested and
benchmarked without MuJoCo (tests/test_perception_*.py, benchmarks/perception.py). Its truth masks and tips are
ground truth: they go to scoring and tests only, never into perception's estimates.

Frames: the stage frame is the project's (x = initial plate normal toward the robot, z up, origin at the plate
centre); the robot sprays along stage -x from stage x = r, so the cross in the spray frame is the set of points
(y, z) within `arm_width/2` of the segments [-l, l] x {0} and {0} x [-l, l], projected along x onto the plate.

Numpy, OpenCV and wiper_sim.geometry only: a background photo comes in as an image (e.g. from `skimage.data`,
loaded by the caller).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from wiper_sim.geometry import CameraIntrinsics, look_at_rotation, make_pose, normal_from_angles

# World_T_stage as in docs/CONTRACTS.md: stage x = world -x, z = world z, y = world -y; plate centre 0.75 m ahead.
WORLD_T_STAGE = make_pose(np.column_stack([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]), (0.75, 0.0, 0.55))
INTRINSICS = CameraIntrinsics.from_fovy(1280, 720, 43.3)


def smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def stage_R_plate(azimuth: float, elevation: float) -> np.ndarray:
    """Plate axes in the stage frame: columns x (horizontal edge), y (up), z (normal)."""
    n = normal_from_angles(azimuth, elevation)
    x = np.array([-np.sin(azimuth), np.cos(azimuth), 0.0])
    return np.column_stack([x, np.cross(n, x), n])


def camera_pose(psi_az: float, psi_el: float = 0.0, r_m: float = 0.100, world_T_stage=WORLD_T_STAGE,
                centre_stage=(0.0, 0.0, 0.0)) -> np.ndarray:
    """world_T_cam of a viewpoint on the arc of radius r about the cross centre, looking at it, image up = stage z."""
    direction = normal_from_angles(psi_az, psi_el)
    position = np.asarray(centre_stage, dtype=float) + r_m * direction
    stage_T_cam = make_pose(look_at_rotation(-direction, (0.0, 0.0, 1.0)), position)
    return world_T_stage @ stage_T_cam


def _photo_rgb(photo: np.ndarray) -> np.ndarray:
    """A grey, RGB or RGBA photo as float32 RGB."""
    img = np.asarray(photo)
    if img.ndim == 2:
        img = np.stack([img] * 3, axis=-1)
    return np.ascontiguousarray(img[..., :3]).astype(np.float32)


@dataclass
class SyntheticScene:
    """A plate at (azimuth, elevation) with a cross sprayed from stage x = r_spray_mm; all lengths in mm."""

    azimuth_deg: float = 0.0
    elevation_deg: float = 0.0
    arm_length_mm: float = 50.0        # 2l
    arm_width_mm: float = 15.0         # 2 * spray spot radius
    edge_mm: float = 4.0               # width of the soft edge
    r_spray_mm: float = 100.0
    range_mm: float | None = None      # no mist where the nozzle distance exceeds this (soft over 3 mm)
    photo: np.ndarray | None = None    # the background photo (grey, RGB or RGBA); None: a plain shaded wall
    material: str = "glass"            # "glass": photo on a wall behind; "mirror": photo reflected from the cell
    wall_behind_mm: float = 250.0
    cell_in_front_mm: float = 350.0
    photo_width_mm: float = 400.0
    opacity: float = 0.6
    mist_rgb: tuple = (226.0, 229.0, 233.0)
    grain: float = 0.2
    noise_std: float = 2.0
    blur_px: int = 5
    seed: int = 0
    narrowing_per_s: float = 0.0  # 1/s: the arms dry from their flanks in, their width falling by this share a second

    def __post_init__(self):
        rng = np.random.default_rng(self.seed)
        g = rng.standard_normal((240, 240)).astype(np.float32)  # 0.5 mm cells over [-60, 60] mm
        g = cv2.GaussianBlur(g, (0, 0), 1.5)
        self._grain = g / (g.std() + 1e-9)
        self._rng = rng
        self._tex = None if self.photo is None else _photo_rgb(self.photo)

    @property
    def normal_stage(self) -> np.ndarray:
        return normal_from_angles(np.deg2rad(self.azimuth_deg), np.deg2rad(self.elevation_deg))

    def plate_point(self, y_mm: float, z_mm: float) -> np.ndarray:
        """The plate point (stage frame, m) hit by the spray ray through spray-frame (y, z) in mm."""
        n = self.normal_stage
        y, z = y_mm / 1000.0, z_mm / 1000.0
        x = -(n[1] * y + n[2] * z) / n[0]
        return np.array([x, y, z])

    def tips_stage(self) -> dict:
        """The 3D tips of the four half-arms (D = 0.5 contour on the arm axes), stage frame, m."""
        h = self.arm_length_mm / 2.0 + self.arm_width_mm / 2.0
        return {"right": self.plate_point(h, 0), "left": self.plate_point(-h, 0),
                "up": self.plate_point(0, h), "down": self.plate_point(0, -h)}

    def project_stage(self, points_stage, world_T_cam, intr=INTRINSICS, world_T_stage=WORLD_T_STAGE):
        cam_T_stage = np.linalg.inv(world_T_cam) @ world_T_stage
        p = np.atleast_2d(points_stage) @ cam_T_stage[:3, :3].T + cam_T_stage[:3, 3]
        return intr.project(p), p

    def _density(self, y, z, x, t_s: float = 0.0):
        l, rho = self.arm_length_mm / 2000.0, self.arm_width_mm / 2000.0 * max(1.0 - self.narrowing_per_s * t_s, 0.0)
        e = self.edge_mm / 1000.0
        ay, az = np.abs(y), np.abs(z)
        d_h = np.sqrt(np.maximum(ay - l, 0.0) ** 2 + az**2)
        d_v = np.sqrt(np.maximum(az - l, 0.0) ** 2 + ay**2)
        dens = smoothstep(0.5 + (rho - np.minimum(d_h, d_v)) / e)
        if self.range_mm is not None:
            dist = self.r_spray_mm / 1000.0 - x
            dens = dens * smoothstep(0.5 + (self.range_mm / 1000.0 - dist) / 0.003)
        return dens

    def render(self, world_T_cam, mist: bool = True, intr=INTRINSICS, world_T_stage=WORLD_T_STAGE,
               noise_seed: int | None = None, t_s: float = 0.0):
        """(image HxWx3 uint8 RGB, truth mask HxW bool) of one view, `t_s` seconds after spraying."""
        stage_T_cam = np.linalg.inv(world_T_stage) @ world_T_cam
        rays = intr.pixel_rays().astype(np.float32) @ stage_T_cam[:3, :3].T.astype(np.float32)
        o = stage_T_cam[:3, 3].astype(np.float32)
        n = self.normal_stage.astype(np.float32)
        t = -(o @ n) / (rays @ n)
        p = o + t[..., None] * rays
        # Background colour.
        h, w = t.shape
        if self._tex is None:
            yy = p[..., 1]
            bg = np.empty((h, w, 3), np.float32)
            shade = 96.0 + 60.0 * yy
            bg[..., 0], bg[..., 1], bg[..., 2] = shade, shade + 4.0, shade + 10.0
        else:
            if self.material == "mirror":
                d = rays - 2.0 * (rays @ n)[..., None] * n
                plane_x, start = self.cell_in_front_mm / 1000.0, p
            else:
                d, plane_x, start = rays, -self.wall_behind_mm / 1000.0, o
            tw = (plane_x - start[..., 0]) / d[..., 0]
            q = start + tw[..., None] * d
            th, tw_px = self._tex.shape[:2]
            scale = tw_px / (self.photo_width_mm / 1000.0)
            mx = (tw_px / 2.0 + q[..., 1] * scale).astype(np.float32)
            my = (th / 2.0 - q[..., 2] * scale).astype(np.float32)
            bg = cv2.remap(self._tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            bg = 0.9 * bg + 6.0
        truth = np.zeros((h, w), bool)
        img = bg
        if mist:
            dens = self._density(p[..., 1], p[..., 2], p[..., 0], t_s)
            truth = dens > 0.5
            gi = np.clip((p[..., 1] * 2000.0 + 120.0), 0, 239).astype(np.float32)
            gj = np.clip((120.0 - p[..., 2] * 2000.0), 0, 239).astype(np.float32)
            grain = cv2.remap(self._grain, gi, gj, cv2.INTER_LINEAR)
            alpha = np.clip(self.opacity * dens * (1.0 + self.grain * grain), 0.0, 1.0)[..., None]
            img = (1.0 - alpha) * bg + alpha * np.asarray(self.mist_rgb, np.float32)
        if self.blur_px > 1:
            k = np.full((1, self.blur_px), 1.0 / self.blur_px, np.float32)
            img = cv2.filter2D(img, -1, k)
        rng = np.random.default_rng(noise_seed) if noise_seed is not None else self._rng
        img = img + rng.normal(0.0, self.noise_std, img.shape).astype(np.float32)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8), truth

    def truth_mask(self, world_T_cam, intr=INTRINSICS, world_T_stage=WORLD_T_STAGE, step: int = 1):
        """Only the truth mask (faster than `render`)."""
        stage_T_cam = np.linalg.inv(world_T_stage) @ world_T_cam
        rays = intr.pixel_rays(step).astype(np.float32) @ stage_T_cam[:3, :3].T.astype(np.float32)
        o = stage_T_cam[:3, 3].astype(np.float32)
        n = self.normal_stage.astype(np.float32)
        t = -(o @ n) / (rays @ n)
        p = o + t[..., None] * rays
        return self._density(p[..., 1], p[..., 2], p[..., 0]) > 0.5
