"""The gripper camera over OpenCV (`cv2.VideoCapture`): a device index, a device path, a video file or an image
sequence pattern (`frames/img_%04d.png`).

`OpenCvCamera` implements `wiper_sim.robot.interfaces.Camera`:
- images are converted from OpenCV's BGR to RGB (HxWx3 uint8);
- `stamp_s` is `time.monotonic()` taken right after the grab (or the given clock's `now()`);
- `world_T_cam` comes from the arm at capture time: `arm.tool_pose(tool) @ tool_T_cam` (tool defaults to
  "camera", whose TCP already is the optical centre, so `tool_T_cam` defaults to identity); without an arm, the
  fixed `world_T_cam` given to the constructor;
- `start_stream()` starts a thread that grabs at the camera's rate; `stop_stream()` joins it and returns the frames.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.robot.interfaces import Frame

LOGGER = logging.getLogger(__name__)


class CameraError(RuntimeError):
    """The camera could not be opened or gave no image; the message names the device."""


class _MonotonicClock:
    def now(self) -> float:
        return time.monotonic()


class OpenCvCamera:
    """Camera over cv2.VideoCapture.

    Args:
        device: index (0) or path/pattern of the source.
        width, height, fps: requested mode (devices honour it where they can; files keep their own); the first
            image's size must match the intrinsics.
        intrinsics: the calibration; None uses a nominal 60 degree vertical field of view (marked in `meta`).
        arm: an Arm whose `tool_pose(tool)` gives the camera pose at capture time.
        tool_T_cam: fixed transform from that tool frame to the CV camera frame (identity for tool "camera").
        world_T_cam: the pose used when no arm is given.
        max_stream_frames: bound on the frames a stream keeps (older ones are dropped, counted in `dropped`).
    """

    def __init__(
        self,
        device: int | str = 0,
        width: int = 1280,
        height: int = 720,
        fps: float = 30.0,
        intrinsics: CameraIntrinsics | None = None,
        arm=None,
        tool_T_cam: np.ndarray | None = None,
        tool: str = "camera",
        world_T_cam: np.ndarray | None = None,
        clock=None,
        max_stream_frames: int = 3000,
        open_timeout_s: float = 5.0,
    ):
        import cv2

        self._cv2 = cv2
        self.device = device
        self._arm = arm
        self._tool = tool
        self._tool_T_cam = np.eye(4) if tool_T_cam is None else np.asarray(tool_T_cam, dtype=float)
        self._fixed_world_T_cam = np.eye(4) if world_T_cam is None else np.asarray(world_T_cam, dtype=float)
        if self._tool_T_cam.shape != (4, 4) or self._fixed_world_T_cam.shape != (4, 4):
            raise ValueError("tool_T_cam and world_T_cam must be 4x4")
        self._clock = clock or _MonotonicClock()
        self._max_stream_frames = int(max_stream_frames)
        self._lock = threading.Lock()
        self._capture = cv2.VideoCapture(device)
        started = time.monotonic()
        patience_s = open_timeout_s if isinstance(device, int) else 0.0  # a missing file will not appear
        while not self._capture.isOpened():
            if time.monotonic() - started >= patience_s:
                raise CameraError(f"camera {device!r} cannot be opened with cv2.VideoCapture")
            time.sleep(0.05)
            self._capture.open(device)
        if isinstance(device, int):
            self._capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
            self._capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
            self._capture.set(cv2.CAP_PROP_FPS, fps)
        source_fps = float(self._capture.get(cv2.CAP_PROP_FPS) or 0.0)
        self._fps = source_fps if isinstance(device, str) and source_fps > 0 else float(fps)
        if self._fps <= 0:
            raise ValueError(f"camera {device!r}: fps {self._fps} must be positive")
        self._nominal_intrinsics = intrinsics is None
        self._intrinsics = intrinsics or CameraIntrinsics.from_fovy(width, height, 60.0)
        self._stream_thread: threading.Thread | None = None
        self._stream_stop = threading.Event()
        self._stream_frames: list[Frame] = []
        self._stream_error: Exception | None = None
        self.dropped = 0
        self._count = 0

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    @property
    def fps(self) -> float:
        return self._fps

    def _grab(self) -> Frame:
        with self._lock:
            if self._capture is None:
                raise CameraError(f"camera {self.device!r} is closed")
            ok, bgr = self._capture.read()
            stamp = self._clock.now()
            world_T_cam = self._pose_now()
        if not ok or bgr is None:
            raise CameraError(f"camera {self.device!r} gave no image (end of file or device lost)")
        if bgr.ndim == 2:
            rgb = self._cv2.cvtColor(bgr, self._cv2.COLOR_GRAY2RGB)
        else:
            rgb = self._cv2.cvtColor(bgr, self._cv2.COLOR_BGR2RGB)
        height, width = rgb.shape[:2]
        if (width, height) != (self._intrinsics.width, self._intrinsics.height):
            raise CameraError(
                f"camera {self.device!r} delivers {width}x{height} images but the intrinsics are for "
                f"{self._intrinsics.width}x{self._intrinsics.height}"
            )
        self._count += 1
        meta = {"device": str(self.device), "index": self._count - 1,
                "pose_source": "arm" if self._arm is not None else "fixed"}
        if self._nominal_intrinsics:
            meta["intrinsics_uncalibrated"] = True
        return Frame(image=np.ascontiguousarray(rgb, dtype=np.uint8), stamp_s=float(stamp),
                     world_T_cam=world_T_cam, intrinsics=self._intrinsics, meta=meta)

    def _pose_now(self) -> np.ndarray:
        if self._arm is None:
            return self._fixed_world_T_cam.copy()
        return np.asarray(self._arm.tool_pose(self._tool), dtype=float) @ self._tool_T_cam

    def frame(self) -> Frame:
        """Capture one frame now."""
        return self._grab()

    def start_stream(self) -> None:
        if self._stream_thread is not None:
            raise CameraError(f"camera {self.device!r}: a stream is already running")
        self._stream_stop.clear()
        self._stream_frames = []
        self._stream_error = None
        self.dropped = 0
        self._stream_thread = threading.Thread(target=self._stream_loop, name=f"camera-{self.device}", daemon=True)
        self._stream_thread.start()

    def _stream_loop(self) -> None:
        period = 1.0 / self._fps
        next_t = time.monotonic()
        while not self._stream_stop.is_set():
            try:
                frame = self._grab()
            except Exception as exc:  # noqa: BLE001 - reported by stop_stream
                self._stream_error = exc
                return
            self._stream_frames.append(frame)
            if len(self._stream_frames) > self._max_stream_frames:
                self._stream_frames.pop(0)
                self.dropped += 1
            next_t += period
            self._stream_stop.wait(max(0.0, next_t - time.monotonic()))

    def stop_stream(self) -> list[Frame]:
        """Stop the stream and return its frames in time order.

        Raises CameraError if the stream ended with an error before it gave any frame; an error after some frames
        (e.g. the end of a video file) is logged and kept in `stream_error`.
        """
        if self._stream_thread is None:
            raise CameraError(f"camera {self.device!r}: stop_stream without start_stream")
        self._stream_stop.set()
        self._stream_thread.join(timeout=5.0 + 2.0 / self._fps)
        if self._stream_thread.is_alive():
            raise CameraError(f"camera {self.device!r}: the stream thread did not stop within 5 s")
        self._stream_thread = None
        frames = sorted(self._stream_frames, key=lambda f: f.stamp_s)
        if self._stream_error is not None:
            if not frames:
                raise CameraError(f"camera {self.device!r}: stream failed: {self._stream_error}") from self._stream_error
            LOGGER.warning("camera %r stream ended early: %s", self.device, self._stream_error)
        return frames

    @property
    def stream_error(self) -> Exception | None:
        return self._stream_error

    def close(self) -> None:
        if self._stream_thread is not None:
            self._stream_stop.set()
            self._stream_thread.join(timeout=5.0)
            self._stream_thread = None
        with self._lock:
            if self._capture is not None:
                self._capture.release()
                self._capture = None

    def __enter__(self) -> OpenCvCamera:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
