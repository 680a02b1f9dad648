"""What makes a rendered image look like a webcam's: motion blur along the image-space motion during the
exposure, and sensor noise. Cheap on purpose (one line kernel and one noise draw per frame)."""

from __future__ import annotations

import cv2
import numpy as np

from wiper_sim.geometry import CameraIntrinsics, invert


def image_motion_px(world_T_cam_start: np.ndarray, world_T_cam_end: np.ndarray, intrinsics: CameraIntrinsics,
                    depth_m: float) -> np.ndarray:
    """Pixel displacement (du, dv) of the scene point on the optical axis at `depth_m`, between two poses."""
    point_world = world_T_cam_start @ np.array([0.0, 0.0, depth_m, 1.0])
    point_end = invert(world_T_cam_end) @ point_world
    if point_end[2] <= 1e-6:
        return np.zeros(2)
    uv_end = intrinsics.project(point_end[None, :3])[0]
    return uv_end - np.array([intrinsics.cx, intrinsics.cy])


def motion_blur(image: np.ndarray, displacement_px: np.ndarray, min_length_px: float = 1.0) -> np.ndarray:
    """Average the image along a straight streak of the given displacement (a box kernel on a line)."""
    length = float(np.hypot(*displacement_px))
    if length < min_length_px:
        return image
    size = int(np.ceil(length)) | 1
    kernel = np.zeros((size, size), dtype=np.float32)
    centre = size // 2
    direction = np.asarray(displacement_px, dtype=float) / length
    for s in np.linspace(-length / 2.0, length / 2.0, max(2, int(np.ceil(length)) * 2)):
        x, y = centre + s * direction
        kernel[int(round(y)), int(round(x))] = 1.0
    kernel /= kernel.sum()
    return cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REPLICATE)


def add_sensor_noise(image: np.ndarray, std_dn: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian read noise in 8-bit digital numbers, saturated to the sensor's range.

    OpenCV draws the noise (several times faster than numpy at 720p); its generator is seeded from `rng`
    for every frame, so the trial's seed still decides every pixel."""
    if std_dn <= 0.0:
        return image
    cv2.setRNGSeed(int(rng.integers(2**31 - 1)))
    noise = np.empty(image.shape, np.float32)
    channels = image.shape[2] if image.ndim == 3 else 1
    # One mean and one std per channel: a scalar fills the first channel only, leaving G and B noiseless.
    cv2.randn(noise, (0.0,) * channels, (float(std_dn),) * channels)
    return cv2.add(image, noise, dtype=cv2.CV_8U)
