"""RunLog: writes a run log (an MCAP file of JSON messages with JSON schemas; the format is in topics.py)."""

from __future__ import annotations

import base64
import json
import math
import time
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.record.codec import encode_image, to_json
from wiper_sim.record.errors import LogError, LogExistsError
from wiper_sim.record.topics import LOG_FORMAT, LOG_VERSION, TOPIC_SCHEMAS
from wiper_sim.robot.interfaces import Frame


def _stamp(t_s: float) -> dict:
    """A foxglove {sec, nsec} time from seconds (clamped at 0)."""
    ns = max(0, int(round(t_s * 1e9))) if math.isfinite(t_s) else 0
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


class RunLog:
    """An MCAP run log being written. `clock` stamps every message (use the backend's own clock, not a
    RecordingClock). Refuses to replace an existing file unless `overwrite=True` (LogExistsError).

    Images are PNG by default, so that a replay gives bit-exact images; `image_format="jpeg"` with
    `jpeg_quality` (1..100) trades exactness for size. `png_level` (0..9) is the zlib level: 1 (the default) is
    the fast one, about 60 ms per noisy 1280x720 frame here, against 140 ms at level 3 for 3 % less data; 0 stores
    the pixels uncompressed (the fastest, for images that do not compress anyway).

    Messages go into zstd-compressed chunks of about `chunk_size` bytes (a chunk holds at least one message), with
    CRCs over every chunk and over the data section. A chunk is built in memory and reaches the file when it is
    closed, so what a crash (a SIGKILL, an out-of-memory kill) loses is the chunk in progress; it is closed and
    flushed to the file
    - when it holds `chunk_size` bytes,
    - at the first write `flush_every_s` seconds (wall clock) or more after the oldest message not yet flushed
      (None: never),
    - after a frame whose encoded image has `flush_frame_bytes` bytes or more (None: never), so that frames are on
      disk before the computing on them starts (a chunk boundary costs about 0.5 kB of indexes and compression
      context: under 2 % of such a frame; smaller frames share chunks),
    - after every event and the result.
    So a crash loses at most the messages of the last `flush_every_s` seconds of writing (and those written
    before a pause in writing, until the next write), and never a large frame already written:
    RunLogReader(path, allow_truncated=True) reads the rest. Use as a context manager, or call close().
    """

    def __init__(self, path: str | Path, clock, *, overwrite: bool = False, image_format: str = "png",
                 jpeg_quality: int = 95, png_level: int = 1, chunk_size: int = 1 << 20,
                 flush_every_s: float | None = 1.0, flush_frame_bytes: int | None = 1 << 15):
        if image_format not in ("png", "jpeg"):
            raise ValueError(f"image_format must be 'png' or 'jpeg', not {image_format!r}")
        if not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, not {jpeg_quality}")
        if not 0 <= int(png_level) <= 9:
            raise ValueError(f"png_level must be in 0..9, not {png_level}")
        if flush_every_s is not None and not flush_every_s >= 0:
            raise ValueError(f"flush_every_s must be >= 0 or None, not {flush_every_s}")
        self.path = Path(path)
        self.clock = clock
        self.flush_every_s, self.flush_frame_bytes = flush_every_s, flush_frame_bytes
        self._unflushed_since: float | None = None  # monotonic time of the first message not flushed yet
        self.image_format, self.jpeg_quality, self.png_level = image_format, int(jpeg_quality), int(png_level)
        try:
            self._file = open(self.path, "wb" if overwrite else "xb")
        except FileExistsError:
            raise LogExistsError(f"{self.path}: a log exists there; pass overwrite=True to replace it") from None
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD,
                              enable_data_crcs=True)
        self._writer.start(profile="", library=f"{LOG_FORMAT} {LOG_VERSION}")
        self._writer.add_metadata("wiper_sim", {"format": LOG_FORMAT, "version": LOG_VERSION,
                                                "image_format": image_format})
        self._channels: dict[str, int] = {}
        self._seq = 0
        self.last_seq: int | None = None  # the seq of the latest message written
        self._frame_index = 0
        self.closed = False

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is not None and not self.closed:
            self.event("run_aborted", error=f"{type(exc).__name__}: {exc}")
        self.close()

    def _channel(self, topic: str) -> int:
        if topic not in self._channels:
            name, schema = TOPIC_SCHEMAS[topic]
            schema_id = self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic, "json", schema_id)
        return self._channels[topic]

    def now(self) -> float:
        """The run clock, seconds since the run start."""
        return float(self.clock.now())

    def write(self, topic: str, payload: dict, t_s: float | None = None) -> int:
        """Log one message on `topic` (one of TOPICS) at `t_s` (default: now); returns its seq."""
        if self.closed:
            raise LogError(f"{self.path}: the log is closed; cannot write {topic}")
        if topic not in TOPIC_SCHEMAS:
            raise ValueError(f"unknown topic {topic!r}; a run log has {list(TOPIC_SCHEMAS)}")
        t_s = self.now() if t_s is None else float(t_s)
        seq = self._seq
        self._seq += 1
        self.last_seq = seq
        message = to_json({"seq": seq, "t_s": t_s, **payload}, topic)
        data = json.dumps(message, allow_nan=False, separators=(",", ":")).encode()
        log_time = max(0, int(round(t_s * 1e9))) if math.isfinite(t_s) else 0
        self._writer.add_message(self._channel(topic), log_time=log_time, data=data, publish_time=log_time,
                                 sequence=seq % (1 << 32))
        if self.flush_every_s is not None:
            now = time.monotonic()
            if self._unflushed_since is None:
                self._unflushed_since = now
            if now - self._unflushed_since >= self.flush_every_s:
                self.flush()
        return seq

    def scenario(self, scenario) -> None:
        """Log the scenario: a dict, or an object with to_dict() (wiper_sim.config.Scenario)."""
        data = scenario.to_dict() if hasattr(scenario, "to_dict") else scenario
        if not isinstance(data, dict):
            raise TypeError(f"scenario must be a dict or have to_dict(), not {type(scenario).__name__}")
        self.write("/run/scenario", {"scenario": data})

    def event(self, name: str, **data) -> None:
        """Log a free-form event (e.g. event("phase_start", phase="spray")) and flush to disk."""
        self.write("/run/event", {"name": str(name), "data": data})
        self.flush()

    def result(self, result) -> None:
        """Log the trial's result record (a dict, or an object with to_dict())."""
        data = result.to_dict() if hasattr(result, "to_dict") else result
        self.write("/run/result", {"result": data})
        self.flush()

    def frame(self, frame: Frame | None, source: str, call_index: int, t_s: float | None = None,
              error: str | None = None) -> None:
        """Log a camera frame as /camera/frame (metadata) and /camera/image (compressed image)."""
        index = self._frame_index
        self._frame_index += 1
        if frame is None:
            self.write("/camera/frame", {"source": source, "call_index": call_index, "frame_index": index,
                                         "stamp_s": None, "world_T_cam": None, "intrinsics": None,
                                         "exposure_s": None, "meta": None, "image": None, "error": error}, t_s)
            return
        image = np.asarray(frame.image)
        data = encode_image(image, self.image_format, self.jpeg_quality, self.png_level)
        t_s = self.now() if t_s is None else t_s
        self.write("/camera/frame", {
            "source": source, "call_index": call_index, "frame_index": index, "stamp_s": frame.stamp_s,
            "world_T_cam": np.asarray(frame.world_T_cam, float).reshape(16), "intrinsics": frame.intrinsics.to_dict(),
            "exposure_s": frame.exposure_s, "meta": frame.meta,
            "image": {"shape": list(image.shape), "dtype": str(image.dtype), "format": self.image_format},
            "error": error}, t_s)
        self.write("/camera/image", {"timestamp": _stamp(frame.stamp_s), "frame_id": "camera",
                                     "format": self.image_format, "frame_index": index,
                                     "data": base64.b64encode(data).decode("ascii")}, t_s)
        if self.flush_frame_bytes is not None and len(data) >= self.flush_frame_bytes:
            self.flush()

    def camera_info(self, intrinsics: CameraIntrinsics, fps: float) -> None:
        """Log the camera's intrinsics (pixels) and rate (Hz)."""
        k = intrinsics
        t_s = self.now()
        self.write("/camera/info", {
            "timestamp": _stamp(t_s), "frame_id": "camera", "width": k.width, "height": k.height,
            "distortion_model": "", "D": [], "K": k.matrix.reshape(9), "R": np.eye(3).reshape(9),
            "P": np.column_stack([k.matrix, np.zeros(3)]).reshape(12), "intrinsics": k.to_dict(),
            "fps": float(fps)}, t_s)

    def flush(self) -> None:
        """Write the chunk in progress to the file (and the file's buffer to the OS: what a killed process has
        flushed is in the file; a power cut needs an fsync besides)."""
        if not self.closed:
            self._writer.flush()
            self._unflushed_since = None

    def close(self) -> None:
        """Finish the MCAP file (summary and footer) and close it; safe to call twice."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()
