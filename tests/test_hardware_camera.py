"""OpenCvCamera against real video sources written with OpenCV: an image sequence and an MJPG video file."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from wiper_sim.geometry import CameraIntrinsics, make_pose, rot_x  # noqa: E402
from wiper_sim.hardware.camera import CameraError, OpenCvCamera  # noqa: E402
from wiper_sim.hardware.safety import DryRunArm  # noqa: E402
from wiper_sim.robot.interfaces import Camera  # noqa: E402

W, H = 64, 48
INTR = CameraIntrinsics.from_fovy(W, H, 50.0)


def _bgr(index: int) -> np.ndarray:
    image = np.zeros((H, W, 3), np.uint8)
    image[:, :] = (200, 30, 5 * index)  # B, G, R: blue-ish, red channel counts the frame
    image[0:8, 0:8] = (0, 0, 255)  # a pure red corner in BGR
    return image


@pytest.fixture
def sequence(tmp_path):
    for k in range(12):
        assert cv2.imwrite(str(tmp_path / f"img_{k:04d}.png"), _bgr(k))
    return str(tmp_path / "img_%04d.png")


@pytest.fixture
def video(tmp_path):
    path = str(tmp_path / "clip.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 40.0, (W, H))
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG")
    for k in range(20):
        writer.write(_bgr(k))
    writer.release()
    return path


def test_frame_is_rgb_with_monotonic_stamps_and_intrinsics(sequence):
    with OpenCvCamera(sequence, intrinsics=INTR) as cam:
        assert isinstance(cam, Camera)
        before = time.monotonic()
        first = cam.frame()
        second = cam.frame()
        assert before <= first.stamp_s < second.stamp_s <= time.monotonic()
        assert first.image.shape == (H, W, 3) and first.image.dtype == np.uint8
        np.testing.assert_array_equal(first.image[20, 20], [0, 30, 200])  # RGB order
        np.testing.assert_array_equal(first.image[2, 2], [255, 0, 0])  # the BGR red corner is red in RGB
        assert second.image[20, 20, 0] == 5  # frame 1's red channel
        assert first.intrinsics == INTR and first.meta["pose_source"] == "fixed"
        np.testing.assert_array_equal(first.world_T_cam, np.eye(4))


def test_world_T_cam_comes_from_the_arm_at_capture_time(sequence):
    flange_T_camera = make_pose(translation=(0.0, 0.06, 0.09))
    start = make_pose(rot_x(np.pi), (0.5, 0.0, 0.6))
    arm = DryRunArm(start, flange_T_tcp={"camera": flange_T_camera})
    tool_T_cam = make_pose(translation=(0.001, 0.0, 0.0))  # a small hand-eye correction
    with OpenCvCamera(sequence, intrinsics=INTR, arm=arm, tool_T_cam=tool_T_cam) as cam:
        first = cam.frame()
        moved = start.copy()
        moved[:3, 3] += (0.1, 0.0, 0.0)
        arm.servo(moved, 0.5)
        second = cam.frame()
    np.testing.assert_allclose(first.world_T_cam, start @ flange_T_camera @ tool_T_cam)
    np.testing.assert_allclose(second.world_T_cam, moved @ flange_T_camera @ tool_T_cam)
    assert first.meta["pose_source"] == "arm"


def test_stream_at_the_file_rate_while_the_arm_moves(video):
    arm = DryRunArm(np.eye(4), flange_T_tcp={"camera": np.eye(4)})
    with OpenCvCamera(video, intrinsics=INTR, arm=arm) as cam:
        assert cam.fps == pytest.approx(40.0)
        cam.start_stream()
        for k in range(5):
            target = np.eye(4)
            target[0, 3] = 0.01 * (k + 1)
            arm.servo(target, 0.05)
            time.sleep(0.05)
        frames = cam.stop_stream()
    assert 5 <= len(frames) <= 20
    stamps = [f.stamp_s for f in frames]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    rate = (len(frames) - 1) / (stamps[-1] - stamps[0])
    assert rate < 40.0 * 1.5  # paced to the camera rate, not as fast as the file decodes
    xs = [f.world_T_cam[0, 3] for f in frames]
    assert xs == sorted(xs) and xs[-1] > xs[0]  # poses follow the arm
    red = [int(f.image[30, 30, 0]) for f in frames]  # MJPG is lossy: the frame counter is approximate
    assert all(b >= a - 6 for a, b in zip(red, red[1:]))


def test_stream_ends_at_end_of_file_and_keeps_its_frames(sequence):
    with OpenCvCamera(sequence, intrinsics=INTR, fps=200.0) as cam:
        cam.start_stream()
        deadline = time.monotonic() + 5.0
        while cam.stream_error is None and time.monotonic() < deadline:
            time.sleep(0.01)
        frames = cam.stop_stream()
        assert len(frames) == 12 and "no image" in str(cam.stream_error)
        with pytest.raises(CameraError, match="gave no image"):
            cam.frame()


def test_errors_name_the_device(tmp_path, sequence):
    with pytest.raises(CameraError, match="missing.avi"):
        OpenCvCamera(str(tmp_path / "missing.avi"), intrinsics=INTR)
    with OpenCvCamera(sequence, intrinsics=CameraIntrinsics.from_fovy(1280, 720, 50.0)) as cam:
        with pytest.raises(CameraError, match="64x48 images but the intrinsics are for 1280x720"):
            cam.frame()
        with pytest.raises(CameraError, match="without start_stream"):
            cam.stop_stream()
    cam.close()
    with pytest.raises(CameraError, match="closed"):
        cam.frame()


def test_frames_from_two_threads_do_not_interleave(sequence):
    with OpenCvCamera(sequence, intrinsics=INTR) as cam:
        got = []
        threads = [threading.Thread(target=lambda: got.extend(cam.frame() for _ in range(5))) for _ in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=5)
    assert sorted(int(f.image[20, 20, 0]) // 5 for f in got) == list(range(10))
