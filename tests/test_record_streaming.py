"""Reading a big run log streams: opening it, reading every frame back and iterating its messages keeps memory
flat (one message, one chunk and one frame at a time), however big the log is.

The log is written with RunLog from noise images stored as uncompressed PNG (png_level=0): noise does not
compress, so the file is as big as its pixels (base64 in JSON, then zstd, comes back to about one byte per
pixel byte). Memory is measured two ways while reading, and both must stay under READ_BUDGET_MB:
- tracemalloc's peak: every Python object and numpy array the read allocates (the bytes of each chunk, of each
  decompressed chunk, of each JSON string and each image), exact and independent of the allocator;
- the peak resident set (VmHWM in /proc/self/status, reset through /proc/self/clear_refs where the kernel
  allows it, else VmRSS sampled after every frame) over the resident set before reading: what the process
  really holds, C allocations of zstd and OpenCV included. malloc_trim first returns what writing freed, so
  that the reading cannot hide in memory the writer left behind.
"""

from __future__ import annotations

import ctypes
import gc
import time
import tracemalloc

import numpy as np
import pytest

pytest.importorskip("mcap")

from wiper_sim.geometry import CameraIntrinsics, make_pose  # noqa: E402
from wiper_sim.record import RunLog, RunLogReader  # noqa: E402
from wiper_sim.robot.interfaces import Frame  # noqa: E402
from log_clocks import TickingClock  # noqa: E402

N_FRAMES, HEIGHT, WIDTH = 240, 480, 640  # 0.92 MB of noise a frame, about 225 MB of log
MIN_LOG_MB = 200
READ_BUDGET_MB = 100
MB = 1 << 20



def _image(k: int) -> np.ndarray:
    return np.random.default_rng(k).integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)


def _status_kb(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise KeyError(field)


def _reset_peak_rss() -> bool:
    """Reset VmHWM to the current RSS (Linux >= 4.0); False where the kernel does not allow it."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _trim() -> None:
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


@pytest.fixture(scope="module")
def big_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("streaming") / "big.mcap"
    intrinsics = CameraIntrinsics.from_fovy(WIDTH, HEIGHT, 60.0)
    t0 = time.perf_counter()
    with RunLog(path, TickingClock(), png_level=0) as log:
        log.scenario({"name": "streaming", "frames": N_FRAMES})
        log.camera_info(intrinsics, 30.0)
        for k in range(N_FRAMES):
            log.frame(Frame(_image(k), 0.01 * k, make_pose(translation=(0.001 * k, 0, 0.5)), intrinsics,
                            meta={"index": k}), "frame", k)
            log.write("/arm/wrench", {"tcp": "wiper", "force_n": [0.0, 0.0, -5.0], "torque_nm": [0.0, 0.0, 0.0]})
            if k % 50 == 49:
                log.event("progress", frames=k + 1)
    print(f"\nwrote {path.stat().st_size / MB:.0f} MiB in {time.perf_counter() - t0:.1f} s")
    return path


def test_reading_every_frame_of_a_big_log_keeps_memory_flat(big_log):
    size_mb = big_log.stat().st_size / MB
    assert size_mb >= MIN_LOG_MB
    _trim()
    rss_before_kb = _status_kb("VmRSS")
    hwm = _reset_peak_rss()
    rss_peak_kb = rss_before_kb
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        reader = RunLogReader(big_log)
        frames = reader.frames()
        assert len(frames) == N_FRAMES
        n = 0
        for k, frame in enumerate(frames):
            assert frame.meta == {"index": k} and frame.image.shape == (HEIGHT, WIDTH, 3)
            assert np.array_equal(frame.image, _image(k))  # bit-exact
            n += 1
            if not hwm:
                rss_peak_kb = max(rss_peak_kb, _status_kb("VmRSS"))
            del frame
        assert n == N_FRAMES
        t_frames = time.perf_counter() - t0
        counts = {}
        for m in reader.messages():
            counts[m.topic] = counts.get(m.topic, 0) + 1
        assert counts["/camera/image"] == counts["/camera/frame"] == N_FRAMES
        read_s = time.perf_counter() - t0
        _, traced_peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    if hwm:
        rss_peak_kb = _status_kb("VmHWM")
    rss_growth_mb = (rss_peak_kb - rss_before_kb) / 1024
    print(f"read {size_mb:.0f} MiB: frames in {t_frames:.1f} s, then every message, {read_s:.1f} s in all; "
          f"tracemalloc peak {traced_peak / MB:.1f} MiB, peak RSS growth {rss_growth_mb:.1f} MiB "
          f"({'VmHWM' if hwm else 'VmRSS per frame'})")
    assert traced_peak < READ_BUDGET_MB * MB
    assert rss_growth_mb < READ_BUDGET_MB


def test_frames_of_a_big_log_load_on_demand(big_log):
    reader = RunLogReader(big_log)
    samples = reader.data().frames
    assert len(samples) == N_FRAMES and all(s.has_frame for s in samples)
    assert np.array_equal(samples[123].frame.image, _image(123))  # random access by position
    assert np.array_equal(reader.frames()[-1].image, _image(N_FRAMES - 1))
