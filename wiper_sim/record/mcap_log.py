"""Run logs over MCAP: the in-memory samples, the writer, the recording wrappers and the reader.

A run log is an MCAP file whose channels carry JSON messages (message encoding "json") described by JSON schemas
(schema encoding "jsonschema"), so Foxglove and the `mcap` CLI can open it. Every message carries `seq` (one
counter per log: the order in which the trial made its calls) and `t_s` (the run's Clock, seconds since the run
start); the MCAP log time is `t_s` in nanoseconds. Poses are 4x4 `world_T_<tcp>` matrices in metres, stored
row-major as 16 numbers; wrenches are force (N) and torque (N·m) in the tcp frame; joint angles are rad.
Non-finite floats are stored as {"$float": "nan" | "inf" | "-inf"} so that the files stay standard JSON.

Topics (see TOPIC_SCHEMAS for the schemas):
  /run/scenario  the scenario (a dict)            /run/event   free-form events (phase start/end, errors)
  /run/result    the result record (a dict)       /clock       Clock.now() results and Clock.wait() calls
  /arm/tool_pose tool_pose() results              /arm/joint_state  joint_positions() results
  /arm/wrench    wrench() results                 /arm/command      servo() set-points and stop()
  /arm/control_mode  set_control_mode() calls     /humidifier/state on(), off() and is_on reads
  /camera/info   intrinsics and rate (foxglove.CameraCalibration-compatible)
  /camera/frame  per frame: stamp, world_T_cam, intrinsics, exposure, meta, image shape
  /camera/image  per frame: the image (foxglove.CompressedImage-compatible, base64 PNG or JPEG `data`)
  /camera/stream start_stream() and stop_stream() calls
  /arm/state     not a trial call: joint angles and wrench sampled by RecordingArm at the start and after every
                 servo()/stop() (the joint trajectory for `wiper-sim replay --twin`)
  /truth/angles, /truth/normal, /truth/mist_mask, /truth/ink_alpha, /truth/contact_force
                 a twin run's scoring ground truth, written after the trial (wiper_sim/record/truth.py)
"""

from __future__ import annotations

import base64
import dataclasses
import enum
import json
import math
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import cv2
import numpy as np

from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.robot.interfaces import CartesianStiffness, ControlMode, Frame

LOG_FORMAT = "wiper_sim.run_log"
LOG_VERSION = "1"
MCAP_MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 1 << 30  # refuse to inflate a chunk that claims more than 1 GiB


class LogError(Exception):
    """A log that cannot be read or written as asked; the message names the file, the byte offset or topic,
    and what was read."""


class LogExistsError(LogError, FileExistsError):
    """The log file exists and `overwrite` was not asked for."""


# --------------------------------------------------------------------------------------------------------------
# JSON helpers


def to_json(value: Any, where: str = "value") -> Any:
    """A JSON-ready copy of `value`: numpy arrays become lists, enums their value, dataclasses dicts, tuples
    lists, non-finite floats {"$float": "nan"|"inf"|"-inf"}. Raises TypeError naming the offending key."""
    if isinstance(value, float) or isinstance(value, np.floating):
        value = float(value)
        if math.isfinite(value):
            return value
        return {"$float": "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")}
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, enum.Enum):
        return to_json(value.value, where)
    if isinstance(value, (np.bool_, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return to_json(value.tolist(), where)
    if isinstance(value, Path):
        return str(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_json(dataclasses.asdict(value), where)
    if isinstance(value, dict):
        return {str(k): to_json(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json(v, f"{where}[{i}]") for i, v in enumerate(value)]
    raise TypeError(f"{where}: a {type(value).__name__} cannot be logged as JSON")


_FLOAT_TAGS = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


def from_json(value: Any) -> Any:
    """The inverse of `to_json` for what JSON can hold: restores the {"$float": ...} tags."""
    if isinstance(value, dict):
        if len(value) == 1 and "$float" in value and value["$float"] in _FLOAT_TAGS:
            return _FLOAT_TAGS[value["$float"]]
        return {k: from_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [from_json(v) for v in value]
    return value


def _floats(value: Any, n: int, what: str) -> np.ndarray:
    """`n` floats from a JSON list (after from_json), or ValueError naming `what`."""
    if not isinstance(value, list) or len(value) != n:
        raise ValueError(f"{what}: expected a list of {n} numbers, got {str(value)[:80]}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ValueError(f"{what}: expected numbers, got {str(value)[:80]}")
    return np.array(value, dtype=float)


def _pose(value: Any, what: str) -> np.ndarray:
    """A 4x4 pose (metres) from its 16 row-major numbers."""
    return _floats(value, 16, what).reshape(4, 4)


# --------------------------------------------------------------------------------------------------------------
# In-memory samples, shared by the MCAP reader and the ROS bag import. `seq` is the call order within the log,
# `t_s` seconds since the run start, `error` the backend's exception text where the recorded call raised.


@dataclass(frozen=True, kw_only=True)
class Sample:
    seq: int
    t_s: float
    error: str | None = None


@dataclass(frozen=True, kw_only=True)
class PoseSample(Sample):
    """A measured `world_T_tcp` (4x4, metres) as tool_pose(tcp) returned it."""

    tcp: str
    world_T_tcp: np.ndarray | None


@dataclass(frozen=True, kw_only=True)
class WrenchSample(Sample):
    """An estimated external wrench (fx, fy, fz N, tx, ty, tz N·m) in the tcp frame, as wrench(tcp) returned it."""

    tcp: str
    wrench: np.ndarray | None


@dataclass(frozen=True, kw_only=True)
class JointSample(Sample):
    """Measured joint angles a1..a7 in rad."""

    positions_rad: np.ndarray | None


@dataclass(frozen=True, kw_only=True)
class CommandSample(Sample):
    """A commanded motion: kind "servo" (set-point `world_T_tcp`, 4x4 m, held `duration_s` s) or "stop"."""

    kind: str
    tcp: str | None = None
    world_T_tcp: np.ndarray | None = None
    duration_s: float | None = None


@dataclass(frozen=True, kw_only=True)
class ControlModeSample(Sample):
    """A set_control_mode() call; `error` holds the refusal where the backend refused."""

    mode: str
    stiffness: dict | None


@dataclass(frozen=True, kw_only=True)
class HumidifierSample(Sample):
    """A humidifier call: command "on" (with intensity in (0, 1]), "off", or "query" (a read of is_on);
    `is_on` is the state after the call."""

    command: str
    intensity: float | None
    is_on: bool | None


@dataclass(frozen=True, kw_only=True)
class ClockSample(Sample):
    """A Clock call: "now" (returned `t_s`) or "wait" (`duration_s`, starting at `t_s`)."""

    call: str
    duration_s: float | None = None


@dataclass(frozen=True, kw_only=True)
class CameraInfoSample(Sample):
    """The camera's intrinsics (pixels) and frame rate (Hz), logged at the start and whenever they change."""

    intrinsics: CameraIntrinsics
    fps: float


@dataclass(frozen=True, kw_only=True)
class StreamSample(Sample):
    """A start_stream() or stop_stream() call; `call_index` numbers the stop calls, `n_frames` what one returned."""

    command: str
    call_index: int
    n_frames: int | None = None


@dataclass(frozen=True, kw_only=True)
class FrameSample(Sample):
    """One camera frame: from a frame() call (source "frame") or from the stop_stream() call number
    `call_index` (source "stream"). `frame` is None where the recorded call raised."""

    source: str
    call_index: int
    frame_index: int
    frame: Frame | None


@dataclass(frozen=True, kw_only=True)
class EventSample(Sample):
    """A free-form event, e.g. name "phase_start" with data {"phase": "spray"}."""

    name: str
    data: dict


@dataclass
class RunData:
    """Everything a log (or an imported bag) holds, by kind, each list in call order."""

    source: str
    scenario: dict | None = None
    result: dict | None = None
    tool_poses: list[PoseSample] = field(default_factory=list)
    wrenches: list[WrenchSample] = field(default_factory=list)
    joint_states: list[JointSample] = field(default_factory=list)
    commands: list[CommandSample] = field(default_factory=list)
    control_modes: list[ControlModeSample] = field(default_factory=list)
    humidifier: list[HumidifierSample] = field(default_factory=list)
    clock: list[ClockSample] = field(default_factory=list)
    camera_info: list[CameraInfoSample] = field(default_factory=list)
    streams: list[StreamSample] = field(default_factory=list)
    frames: list[FrameSample] = field(default_factory=list)
    events: list[EventSample] = field(default_factory=list)
    meta: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------------------------
# Images


def encode_image(image: np.ndarray, image_format: str = "png", jpeg_quality: int = 95,
                 png_level: int = 1) -> bytes:
    """PNG (lossless, uint8 or uint16) or JPEG (lossy, uint8) bytes of an RGB, RGBA or grey image."""
    image = np.ascontiguousarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_RGBA2BGRA)
    elif not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1)):
        raise ValueError(f"cannot log an image of shape {image.shape}: expected HxW, HxWx1, HxWx3 or HxWx4")
    if image_format == "png":
        if image.dtype not in (np.uint8, np.uint16):
            raise ValueError(f"PNG holds uint8 or uint16 images, not {image.dtype}")
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, int(png_level)])
    elif image_format == "jpeg":
        if image.dtype != np.uint8 or (image.ndim == 3 and image.shape[2] == 4):
            raise ValueError(f"JPEG holds uint8 grey or RGB images, not {image.dtype} {image.shape}")
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    else:
        raise ValueError(f"image_format must be 'png' or 'jpeg', not {image_format!r}")
    if not ok:
        raise ValueError(f"OpenCV could not encode a {image.dtype} {image.shape} image as {image_format}")
    return buf.tobytes()


def decode_image(data: bytes, shape: tuple[int, ...] | None = None, dtype: str | None = None) -> np.ndarray:
    """The RGB(A) or grey image in PNG/JPEG `data`; checks `shape` and `dtype` where given (ValueError)."""
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"{len(data)} bytes of image data that OpenCV cannot decode")
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA)
    if shape is not None:
        if image.ndim == 2 and len(shape) == 3 and shape[2] == 1:
            image = image[:, :, None]
        if tuple(image.shape) != tuple(shape):
            raise ValueError(f"decoded image has shape {image.shape}, the log says {tuple(shape)}")
    if dtype is not None and str(image.dtype) != dtype:
        raise ValueError(f"decoded image has dtype {image.dtype}, the log says {dtype}")
    return image


# --------------------------------------------------------------------------------------------------------------
# Schemas (JSON Schema, draft 2020-12)

_NUM = {"oneOf": [{"type": "number"},
                  {"type": "object", "properties": {"$float": {"enum": ["nan", "inf", "-inf"]}},
                   "required": ["$float"]}]}
_OPT_NUM = {"oneOf": [_NUM, {"type": "null"}]}
_POSE = {"type": ["array", "null"], "items": _NUM, "minItems": 16, "maxItems": 16,
         "description": "4x4 world_T_x in metres, row-major"}
_STR = {"type": "string"}
_OPT_STR = {"type": ["string", "null"]}
_INT = {"type": "integer"}
_INTRINSICS = {"type": "object", "description": "pinhole intrinsics in pixels",
               "properties": {k: (_INT if k in ("width", "height") else _NUM)
                              for k in ("width", "height", "fx", "fy", "cx", "cy")},
               "required": ["width", "height", "fx", "fy", "cx", "cy"]}
_TIME = {"type": "object", "properties": {"sec": _INT, "nsec": _INT}, "required": ["sec", "nsec"]}


def _schema(title: str, props: dict, required: list[str] | None = None) -> dict:
    base = {"seq": {**_INT, "description": "call order within the log"},
            "t_s": {**_NUM, "description": "run clock, seconds since the run start"},
            "error": {**_OPT_STR, "description": "the backend's exception where the call raised"}}
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": {**base, **props}, "required": ["seq", "t_s", *(required or list(props))]}


def _vec(n: int, unit: str) -> dict:
    return {"type": ["array", "null"], "items": _NUM, "minItems": n, "maxItems": n, "description": unit}


TOPIC_SCHEMAS: dict[str, tuple[str, dict]] = {
    "/run/scenario": ("wiper_sim.Scenario", _schema("scenario", {"scenario": {"type": "object"}})),
    "/run/event": ("wiper_sim.Event", _schema("event", {"name": _STR, "data": {"type": "object"}})),
    "/run/result": ("wiper_sim.Result", _schema("result", {"result": {"type": "object"}})),
    "/clock": ("wiper_sim.ClockCall", _schema("clock call", {"call": {"enum": ["now", "wait"]},
                                                              "duration_s": _OPT_NUM}, ["call"])),
    "/arm/tool_pose": ("wiper_sim.ToolPose", _schema("tool pose", {"tcp": _STR, "world_T_tcp": _POSE})),
    "/arm/joint_state": ("wiper_sim.JointState", _schema("joint state", {
        "names": {"type": "array", "items": _STR}, "positions_rad": {"type": ["array", "null"], "items": _NUM}})),
    "/arm/wrench": ("wiper_sim.Wrench", _schema("wrench in the tcp frame", {
        "tcp": _STR, "force_n": _vec(3, "N"), "torque_nm": _vec(3, "N·m")})),
    "/arm/command": ("wiper_sim.ArmCommand", _schema("arm command", {
        "kind": {"enum": ["servo", "stop"]}, "tcp": _OPT_STR, "world_T_tcp": _POSE, "duration_s": _OPT_NUM},
        ["kind"])),
    "/arm/control_mode": ("wiper_sim.ControlMode", _schema("control mode", {
        "mode": {"enum": [m.value for m in ControlMode]}, "ros_id": _INT,
        "stiffness": {"type": ["object", "null"]}})),
    "/humidifier/state": ("wiper_sim.HumidifierState", _schema("humidifier", {
        "command": {"enum": ["on", "off", "query"]}, "intensity": _OPT_NUM, "is_on": {"type": ["boolean", "null"]}})),
    "/camera/info": ("foxglove.CameraCalibration", _schema("camera calibration", {
        "timestamp": _TIME, "frame_id": _STR, "width": _INT, "height": _INT, "distortion_model": _STR,
        "D": {"type": "array", "items": _NUM}, "K": _vec(9, "px"), "R": _vec(9, ""), "P": _vec(12, "px"),
        "intrinsics": _INTRINSICS, "fps": _NUM})),
    "/camera/frame": ("wiper_sim.CameraFrame", _schema("camera frame metadata", {
        "source": {"enum": ["frame", "stream"]}, "call_index": _INT, "frame_index": _INT, "stamp_s": _OPT_NUM,
        "world_T_cam": _POSE, "intrinsics": {"oneOf": [_INTRINSICS, {"type": "null"}]}, "exposure_s": _OPT_NUM,
        "meta": {"type": ["object", "null"]},
        "image": {"type": ["object", "null"], "properties": {
            "shape": {"type": "array", "items": _INT}, "dtype": _STR, "format": _STR}}})),
    "/camera/image": ("foxglove.CompressedImage", _schema("compressed image", {
        "timestamp": _TIME, "frame_id": _STR, "format": _STR, "frame_index": _INT,
        "data": {"type": "string", "contentEncoding": "base64"}})),
    "/camera/stream": ("wiper_sim.CameraStream", _schema("camera stream call", {
        "command": {"enum": ["start", "stop"]}, "call_index": _INT, "n_frames": {"type": ["integer", "null"]}},
        ["command", "call_index"])),
    # Not trial calls: the arm's measured state, sampled by RecordingArm when it starts and after every
    # servo()/stop(), so that a log holds the joint trajectory and the wrench even where the trial never asked.
    "/arm/state": ("wiper_sim.ArmState", _schema("arm state after a command", {
        "after": {"enum": ["start", "servo", "stop"]}, "command_seq": {"type": ["integer", "null"]},
        "positions_rad": {"type": ["array", "null"], "items": _NUM}, "tcp": _STR,
        "force_n": _vec(3, "N"), "torque_nm": _vec(3, "N·m")}, ["after", "positions_rad", "tcp"])),
    # Ground truth of a twin run (scoring only; see wiper_sim/record/truth.py). Hardware logs have none.
    "/truth/angles": ("wiper_sim.TruthAngles", _schema("true plate angles", {
        "azimuth_deg": _NUM, "elevation_deg": _NUM})),
    "/truth/normal": ("wiper_sim.TruthNormal", _schema("true plate normal, stage frame", {
        "normal_stage": _vec(3, "unit vector")})),
    "/truth/mist_mask": ("wiper_sim.TruthMistMask", _schema("true mist mask of one frame", {
        "frame_index": {**_INT, "description": "the frame's meta['index'] (the simulated camera's counter)"},
        "shape": {"type": "array", "items": _INT}, "format": _STR,
        "data": {"type": "string", "contentEncoding": "base64", "description": "PNG, 0 or 255 per pixel"}})),
    "/truth/ink_alpha": ("wiper_sim.TruthInkAlpha", _schema("true wiped fraction, per ink_alpha_pct() call", {
        "calls": {"type": "array", "items": _OPT_NUM, "description": "%"}, "final": _OPT_NUM})),
    "/truth/contact_force": ("wiper_sim.TruthContactWrench", _schema("true contact wrench, per call", {
        "tcp": {"type": "array", "items": _STR},
        "wrench": {"type": "array", "items": _vec(6, "N, N·m"), "description": "fx fy fz tx ty tz per call"}})),
}
TOPICS = tuple(TOPIC_SCHEMAS)
JOINT_NAMES = ("a1", "a2", "a3", "a4", "a5", "a6", "a7")


def _stamp(t_s: float) -> dict:
    """A foxglove {sec, nsec} time from seconds (clamped at 0)."""
    ns = max(0, int(round(t_s * 1e9))) if math.isfinite(t_s) else 0
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


# --------------------------------------------------------------------------------------------------------------
# Writing


class RunLog:
    """An MCAP run log being written. `clock` stamps every message (use the backend's own clock, not a
    RecordingClock). Refuses to replace an existing file unless `overwrite=True` (LogExistsError).

    Images are PNG by default, so that a replay gives bit-exact images; `image_format="jpeg"` with
    `jpeg_quality` (1..100) trades exactness for size. `png_level` 1 (the default) is the fast zlib level:
    about 60 ms per noisy 1280x720 frame here, against 140 ms at level 3 for 3 % less data. Events flush the chunk in progress, so a crash loses
    at most what came after the last event. Use as a context manager, or call close().
    """

    def __init__(self, path: str | Path, clock, *, overwrite: bool = False, image_format: str = "png",
                 jpeg_quality: int = 95, png_level: int = 1, chunk_size: int = 1 << 20):
        from mcap.writer import CompressionType, Writer

        if image_format not in ("png", "jpeg"):
            raise ValueError(f"image_format must be 'png' or 'jpeg', not {image_format!r}")
        if not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, not {jpeg_quality}")
        self.path = Path(path)
        self.clock = clock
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
        """Write the chunk in progress to disk."""
        if not self.closed:
            self._writer.flush()

    def close(self) -> None:
        """Finish the MCAP file (summary and footer) and close it; safe to call twice."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _logged(log: RunLog, topic: str, request: dict, call: Callable[[], Any], respond: Callable[[Any], dict]):
    """Run `call`; log `request` plus `respond(result)` on `topic`, stamped with the time the call was made,
    or `request` with the error, and re-raise."""
    t_s = log.now()
    try:
        value = call()
    except Exception as exc:
        log.write(topic, {**request, "error": _error_text(exc)}, t_s)
        raise
    log.write(topic, {**request, **respond(value)}, t_s)
    return value


class RecordingClock:
    """A Clock that logs each now() result and each wait() call; give the trial this one, and the RunLog the
    backend's clock."""

    def __init__(self, clock, log: RunLog):
        self._clock, self._log = clock, log

    def now(self) -> float:
        t_s = float(self._clock.now())
        self._log.write("/clock", {"call": "now", "duration_s": None}, t_s=t_s)
        return t_s

    def wait(self, duration_s: float) -> None:
        _logged(self._log, "/clock", {"call": "wait", "duration_s": float(duration_s)},
                lambda: self._clock.wait(duration_s), lambda _: {})


class RecordingArm:
    """An Arm that forwards every call to `arm` and logs its result or command (poses 4x4 world_T_tcp, m).

    With `sample_state` (the default) it also logs the arm's measured state on /arm/state when it starts and
    after every servo() and stop(): the joint angles (rad) and the estimated wrench at `state_tcp`. These are
    reads the trial did not make (replay devices ignore them); they give `wiper-sim replay --twin` the joint
    trajectory and the forces to compare. A read that fails is logged with its error and not raised.
    """

    def __init__(self, arm, log: RunLog, *, sample_state: bool = True, state_tcp: str = "wiper"):
        self._arm, self._log = arm, log
        self._sample_state, self._state_tcp = sample_state, state_tcp
        self._sample("start", None)

    def _sample(self, after: str, command_seq: int | None) -> None:
        """Log the measured joint angles and wrench on /arm/state (errors logged, never raised)."""
        if not self._sample_state:
            return
        payload = {"after": after, "command_seq": command_seq, "positions_rad": None, "tcp": self._state_tcp,
                   "force_n": None, "torque_nm": None}
        try:
            payload["positions_rad"] = np.asarray(self._arm.joint_positions(), float).reshape(-1)
            w = np.asarray(self._arm.wrench(self._state_tcp), float).reshape(6)
            payload["force_n"], payload["torque_nm"] = w[:3], w[3:]
        except Exception as exc:  # a state read must never change what the trial sees
            payload["error"] = _error_text(exc)
        self._log.write("/arm/state", payload)

    def tool_pose(self, tcp: str = "flange") -> np.ndarray:
        return _logged(self._log, "/arm/tool_pose", {"tcp": tcp, "world_T_tcp": None},
                       lambda: self._arm.tool_pose(tcp),
                       lambda pose: {"world_T_tcp": np.asarray(pose, float).reshape(16)})

    def servo(self, world_T_tcp: np.ndarray, duration_s: float, tcp: str = "flange") -> None:
        request = {"kind": "servo", "tcp": tcp, "world_T_tcp": np.asarray(world_T_tcp, float).reshape(16),
                   "duration_s": float(duration_s)}
        try:
            _logged(self._log, "/arm/command", request, lambda: self._arm.servo(world_T_tcp, duration_s, tcp),
                    lambda _: {})
        finally:
            self._sample("servo", self._log.last_seq)

    def wrench(self, tcp: str = "wiper") -> np.ndarray:
        def respond(w):
            w = np.asarray(w, float).reshape(6)
            return {"force_n": w[:3], "torque_nm": w[3:]}

        return _logged(self._log, "/arm/wrench", {"tcp": tcp, "force_n": None, "torque_nm": None},
                       lambda: self._arm.wrench(tcp), respond)

    def joint_positions(self) -> np.ndarray:
        return _logged(self._log, "/arm/joint_state", {"names": list(JOINT_NAMES), "positions_rad": None},
                       self._arm.joint_positions,
                       lambda q: {"positions_rad": np.asarray(q, float).reshape(-1)})

    def set_control_mode(self, mode: ControlMode, stiffness: CartesianStiffness | None = None) -> None:
        mode = ControlMode(mode)
        request = {"mode": mode.value, "ros_id": mode.ros_id,
                   "stiffness": None if stiffness is None else dataclasses.asdict(stiffness)}
        _logged(self._log, "/arm/control_mode", request, lambda: self._arm.set_control_mode(mode, stiffness),
                lambda _: {})

    def stop(self) -> None:
        try:
            _logged(self._log, "/arm/command", {"kind": "stop", "tcp": None, "world_T_tcp": None,
                                                "duration_s": None}, self._arm.stop, lambda _: {})
        finally:
            self._sample("stop", self._log.last_seq)


class RecordingHumidifier:
    """A Humidifier that forwards to `humidifier` and logs each on(), off() and is_on read with the state after."""

    def __init__(self, humidifier, log: RunLog):
        self._h, self._log = humidifier, log

    def _state(self) -> dict:
        return {"is_on": bool(self._h.is_on)}

    def on(self, intensity: float = 1.0) -> None:
        _logged(self._log, "/humidifier/state", {"command": "on", "intensity": float(intensity), "is_on": None},
                lambda: self._h.on(intensity), lambda _: self._state())

    def off(self) -> None:
        _logged(self._log, "/humidifier/state", {"command": "off", "intensity": None, "is_on": None},
                self._h.off, lambda _: self._state())

    @property
    def is_on(self) -> bool:
        return _logged(self._log, "/humidifier/state", {"command": "query", "intensity": None, "is_on": None},
                       lambda: bool(self._h.is_on), lambda on: {"is_on": on})


class RecordingCamera:
    """A Camera that forwards to `camera` and logs every frame (image, stamp, world_T_cam, intrinsics), the
    stream calls, and the intrinsics and rate at the start and whenever they change."""

    def __init__(self, camera, log: RunLog):
        self._cam, self._log = camera, log
        self._info = (camera.intrinsics, float(camera.fps))
        log.camera_info(*self._info)
        self._frame_calls = 0
        self._stop_calls = 0

    def _check_info(self) -> tuple[CameraIntrinsics, float]:
        info = (self._cam.intrinsics, float(self._cam.fps))
        if info != self._info:
            self._info = info
            self._log.camera_info(*info)
        return info

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._check_info()[0]

    @property
    def fps(self) -> float:
        return self._check_info()[1]

    def frame(self) -> Frame:
        index = self._frame_calls
        self._frame_calls += 1
        t_s = self._log.now()
        try:
            frame = self._cam.frame()
        except Exception as exc:
            self._log.frame(None, "frame", index, t_s, error=_error_text(exc))
            raise
        self._log.frame(frame, "frame", index, t_s)
        return frame

    def start_stream(self) -> None:
        _logged(self._log, "/camera/stream", {"command": "start", "call_index": self._stop_calls, "n_frames": None},
                self._cam.start_stream, lambda _: {})

    def stop_stream(self) -> list[Frame]:
        index = self._stop_calls
        self._stop_calls += 1
        frames = _logged(self._log, "/camera/stream", {"command": "stop", "call_index": index, "n_frames": None},
                         lambda: list(self._cam.stop_stream()), lambda fs: {"n_frames": len(fs)})
        t_s = self._log.now()
        for frame in frames:
            self._log.frame(frame, "stream", index, t_s=t_s)
        return frames


# --------------------------------------------------------------------------------------------------------------
# Reading: a small MCAP parser that knows where it is, so every failure names a byte offset.


class _Cut(Exception):
    """Internal: a record ends before its fields do."""


class _Cursor:
    def __init__(self, buf: bytes | memoryview, start: int = 0, end: int | None = None):
        self.buf, self.pos, self.end = buf, start, len(buf) if end is None else end

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > self.end:
            raise _Cut(f"needs {n} bytes at offset {self.pos}, {self.end - self.pos} left")
        out = bytes(self.buf[self.pos:self.pos + n])
        self.pos += n
        return out

    def u16(self) -> int:
        return struct.unpack("<H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack("<Q", self.take(8))[0]

    def text(self) -> str:
        return self.take(self.u32()).decode("utf-8")

    def string_map(self) -> dict[str, str]:
        stop = self.u32() + self.pos
        out = {}
        while self.pos < stop:
            key = self.text()
            out[key] = self.text()
        return out


@dataclass(frozen=True)
class LogMessage:
    """One message as stored: its topic, MCAP log time (ns), file offset (bytes) and decoded JSON."""

    topic: str
    log_time_ns: int
    offset: int
    data: dict


def _sniff(buf: bytes) -> str:
    """A guess at what a non-MCAP file is, for the error message."""
    signatures = [(b"\x89PNG\r\n\x1a\n", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"),
                  (b"#ROSBAG V2.0", "a ROS 1 bag (use read_ros_bag)"), (b"SQLite format 3\0", "an SQLite database"),
                  (b"PK\x03\x04", "a zip archive"), (b"\x1f\x8b", "a gzip file")]
    if not buf:
        return "the file is empty"
    for magic, name in signatures:
        if buf.startswith(magic):
            return f"it looks like {name}"
    try:
        head = buf[:256].decode("utf-8")
        if head.isprintable() or all(c.isprintable() or c in "\r\n\t" for c in head):
            return f"it looks like text: {head[:40]!r}"
    except UnicodeDecodeError:
        pass
    return f"it starts with {buf[:8].hex(' ')}"


class _McapScan:
    """Walks an MCAP file's records (data section only; the summary is not needed) and collects schemas,
    channels, metadata and messages. Raises LogError naming the byte offset of any damage."""

    def __init__(self, path: Path, buf: bytes, allow_truncated: bool):
        self.path, self.buf, self.allow_truncated = path, buf, allow_truncated
        self.schemas: dict[int, tuple[str, str]] = {}
        self.channels: dict[int, tuple[str, str]] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.raw: list[tuple[str, str, int, int, bytes]] = []  # topic, encoding, log time, file offset, data
        self.truncated_at: int | None = None
        self.data_ended = False  # past the DataEnd record: the summary repeats what was read, and is skipped
        self.finished = False

    def fail(self, offset: int, what: str) -> LogError:
        return LogError(f"{self.path}: {what} (at byte {offset} of {len(self.buf)}; read so far: "
                        f"{len(self.raw)} messages on {len(self.channels)} channels)")

    def run(self) -> None:
        if not self.buf.startswith(MCAP_MAGIC):
            raise LogError(f"{self.path}: not an MCAP file: {_sniff(self.buf)} (the MCAP magic is "
                           f"{MCAP_MAGIC.hex(' ')})")
        offset = len(MCAP_MAGIC)
        while not self.finished:
            if offset + 9 > len(self.buf):
                self.cut(offset, "the file ends before the footer (truncated log?)")
                return
            opcode, length = self.buf[offset], struct.unpack_from("<Q", self.buf, offset + 1)[0]
            end = offset + 9 + length
            if end > len(self.buf):
                self.cut(offset, f"record 0x{opcode:02x} claims {length} bytes, only {len(self.buf) - offset - 9} "
                                 f"remain (truncated log?)")
                return
            try:
                self.record(opcode, _Cursor(self.buf, offset + 9, end), offset)
            except _Cut as exc:
                raise self.fail(offset, f"record 0x{opcode:02x} is malformed: {exc}") from None
            except (UnicodeDecodeError, ValueError) as exc:
                raise self.fail(offset, f"record 0x{opcode:02x} is malformed: {exc}") from None
            offset = end
        if self.buf[offset:] != MCAP_MAGIC:
            if len(self.buf) - offset < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(self.buf[offset:]):
                self.cut(offset, "the closing magic is cut short (truncated log?)")
            else:
                raise self.fail(offset, f"expected the closing MCAP magic after the footer, found "
                                        f"{self.buf[offset:offset + 8].hex(' ')} and {len(self.buf) - offset} bytes")

    def cut(self, offset: int, what: str) -> None:
        if not self.allow_truncated:
            raise self.fail(offset, what + "; RunLogReader(..., allow_truncated=True) reads what is complete")
        self.truncated_at = offset

    def record(self, opcode: int, cur: _Cursor, offset: int) -> None:
        if offset == len(MCAP_MAGIC) and opcode != 0x01:
            raise self.fail(offset, f"the first record is 0x{opcode:02x}, not an MCAP header")
        if opcode == 0x02:
            self.footer(cur, offset)
        elif self.data_ended:
            return
        elif opcode == 0x03:
            self.schema(cur)
        elif opcode == 0x04:
            self.channel(cur, offset)
        elif opcode == 0x05:
            self.message(cur, offset)
        elif opcode == 0x06:
            self.chunk(cur, offset)
        elif opcode == 0x0C:
            name = cur.text()
            self.metadata[name] = cur.string_map()
        elif opcode == 0x0F:
            self.data_end(cur, offset)

    def schema(self, cur: _Cursor) -> None:
        schema_id, name, encoding = cur.u16(), cur.text(), cur.text()
        cur.take(cur.u32())
        self.schemas[schema_id] = (name, encoding)

    def channel(self, cur: _Cursor, offset: int) -> None:
        channel_id, schema_id, topic, encoding = cur.u16(), cur.u16(), cur.text(), cur.text()
        cur.string_map()
        if schema_id and schema_id not in self.schemas:
            raise self.fail(offset, f"channel {topic!r} refers to unknown schema id {schema_id}")
        self.channels[channel_id] = (topic, encoding)

    def message(self, cur: _Cursor, offset: int) -> None:
        channel_id, _sequence, log_time, _publish = cur.u16(), cur.u32(), cur.u64(), cur.u64()
        if channel_id not in self.channels:
            raise self.fail(offset, f"a message refers to unknown channel id {channel_id}")
        self.raw.append((*self.channels[channel_id], log_time, offset, cur.take(cur.end - cur.pos)))

    def chunk(self, cur: _Cursor, offset: int) -> None:
        cur.u64(), cur.u64()
        size, crc, compression = cur.u64(), cur.u32(), cur.text()
        data = cur.take(cur.u64())
        records = self.inflate(data, size, compression, offset)
        if crc and zlib.crc32(records) != crc:
            raise self.fail(offset, f"chunk CRC mismatch (stored {crc:#010x}, computed {zlib.crc32(records):#010x}):"
                                    f" the log is corrupted")
        inner = _Cursor(records)
        while inner.pos < inner.end:
            opcode, length = inner.take(1)[0], inner.u64()
            body = _Cursor(records, inner.pos, inner.pos + length)
            if body.end > inner.end:
                raise self.fail(offset, f"a record inside the chunk overruns it by {body.end - inner.end} bytes")
            if opcode in (0x03, 0x04, 0x05):
                self.record(opcode, body, offset)
            inner.pos = body.end

    def inflate(self, data: bytes, size: int, compression: str, offset: int) -> bytes:
        if size > MAX_CHUNK_BYTES:
            raise self.fail(offset, f"a chunk claims {size} bytes uncompressed (more than {MAX_CHUNK_BYTES})")
        try:
            if compression == "":
                out = data
            elif compression == "zstd":
                import zstandard

                if zstandard.frame_content_size(data) not in (size, -1):
                    raise ValueError("the zstd frame size disagrees with the chunk header")
                out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
            elif compression == "lz4":
                import lz4.frame

                out = lz4.frame.decompress(data)
            else:
                raise ValueError(f"unknown compression {compression!r}")
        except Exception as exc:  # the codecs raise their own types on damaged input
            raise self.fail(offset, f"cannot decompress a {compression or 'plain'} chunk: {exc}") from None
        if len(out) != size:
            raise self.fail(offset, f"a chunk inflates to {len(out)} bytes, its header says {size}")
        return out

    def data_end(self, cur: _Cursor, offset: int) -> None:
        stored = cur.u32()
        computed = zlib.crc32(self.buf[:offset])
        if stored and stored != computed:
            raise self.fail(offset, f"data section CRC mismatch over bytes 0..{offset} (stored {stored:#010x}, "
                                    f"computed {computed:#010x}): the log is corrupted")
        self.data_ended = True

    def footer(self, cur: _Cursor, offset: int) -> None:
        if not self.data_ended:
            raise self.fail(offset, "a footer before the DataEnd record: the log is corrupted")
        summary_start, _summary_offsets, stored = cur.u64(), cur.u64(), cur.u32()
        if stored and summary_start:
            computed = zlib.crc32(self.buf[summary_start:offset + 9 + 16])
            if summary_start > offset or computed != stored:
                raise self.fail(offset, f"summary CRC mismatch (stored {stored:#010x}, computed {computed:#010x}):"
                                        f" the log is corrupted")
        self.finished = True


_SAMPLE_DECODERS: dict[str, Callable[[dict, dict], Sample | None]] = {}


def _decoder(topic: str):
    def register(fn):
        _SAMPLE_DECODERS[topic] = fn
        return fn

    return register


def _base(d: dict) -> dict:
    seq, t_s, error = d["seq"], d["t_s"], d.get("error")
    if not isinstance(seq, int) or not isinstance(t_s, (int, float)) or not isinstance(error, (str, type(None))):
        raise ValueError(f"seq/t_s/error have the wrong types: {seq!r}, {t_s!r}, {error!r}")
    return {"seq": seq, "t_s": float(t_s), "error": error}


def _opt(value, fn):
    return None if value is None else fn(value)


def _text(value) -> str:
    if not isinstance(value, str):
        raise ValueError(f"expected a string, got {value!r}")
    return value


def _number(value) -> float:
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise ValueError(f"expected a number, got {value!r}")
    return float(value)


def _int(value) -> int:
    if not isinstance(value, int) or isinstance(value, bool):
        raise ValueError(f"expected an integer, got {value!r}")
    return value


def _intrinsics(d) -> CameraIntrinsics:
    if not isinstance(d, dict):
        raise ValueError(f"expected intrinsics, got {d!r}")
    return CameraIntrinsics(_int(d["width"]), _int(d["height"]), _number(d["fx"]), _number(d["fy"]),
                            _number(d["cx"]), _number(d["cy"]))


@_decoder("/arm/tool_pose")
def _tool_pose(d, _):
    return PoseSample(**_base(d), tcp=_text(d["tcp"]), world_T_tcp=_opt(d["world_T_tcp"], lambda v: _pose(v, "pose")))


@_decoder("/arm/wrench")
def _wrench(d, _):
    force, torque = d["force_n"], d["torque_nm"]
    wrench = None if force is None else np.concatenate([_floats(force, 3, "force_n"), _floats(torque, 3, "torque_nm")])
    return WrenchSample(**_base(d), tcp=_text(d["tcp"]), wrench=wrench)


@_decoder("/arm/joint_state")
def _joints(d, _):
    q = d["positions_rad"]
    if q is not None and not isinstance(q, list):
        raise ValueError(f"positions_rad must be a list, got {q!r}")
    return JointSample(**_base(d), positions_rad=_opt(q, lambda v: _floats(v, len(v), "positions_rad")))


@_decoder("/arm/command")
def _command(d, _):
    kind = d["kind"]
    if kind not in ("servo", "stop"):
        raise ValueError(f"unknown command kind {kind!r}")
    return CommandSample(**_base(d), kind=kind, tcp=_opt(d.get("tcp"), _text),
                         world_T_tcp=_opt(d.get("world_T_tcp"), lambda v: _pose(v, "world_T_tcp")),
                         duration_s=_opt(d.get("duration_s"), _number))


@_decoder("/arm/control_mode")
def _control_mode(d, _):
    mode = ControlMode(d["mode"]).value
    stiffness = d["stiffness"]
    if stiffness is not None and not isinstance(stiffness, dict):
        raise ValueError(f"stiffness must be an object, got {stiffness!r}")
    return ControlModeSample(**_base(d), mode=mode, stiffness=stiffness)


@_decoder("/humidifier/state")
def _humidifier(d, _):
    command, is_on = d["command"], d["is_on"]
    if command not in ("on", "off", "query") or not isinstance(is_on, (bool, type(None))):
        raise ValueError(f"bad humidifier state {command!r}, is_on={is_on!r}")
    return HumidifierSample(**_base(d), command=command, intensity=_opt(d["intensity"], _number), is_on=is_on)


@_decoder("/clock")
def _clock(d, _):
    if d["call"] not in ("now", "wait"):
        raise ValueError(f"unknown clock call {d['call']!r}")
    return ClockSample(**_base(d), call=d["call"], duration_s=_opt(d.get("duration_s"), _number))


@_decoder("/camera/info")
def _camera_info(d, _):
    return CameraInfoSample(**_base(d), intrinsics=_intrinsics(d["intrinsics"]), fps=_number(d["fps"]))


@_decoder("/camera/stream")
def _stream(d, _):
    if d["command"] not in ("start", "stop"):
        raise ValueError(f"unknown stream command {d['command']!r}")
    return StreamSample(**_base(d), command=d["command"], call_index=_int(d["call_index"]),
                        n_frames=_opt(d.get("n_frames"), _int))


@_decoder("/camera/frame")
def _frame(d, images: dict):
    if d["source"] not in ("frame", "stream"):
        raise ValueError(f"unknown frame source {d['source']!r}")
    index = _int(d["frame_index"])
    frame = None
    if d["image"] is not None:
        if index not in images:
            raise ValueError(f"frame {index} has no image on /camera/image")
        spec = d["image"]
        image = decode_image(images[index], tuple(_int(s) for s in spec["shape"]), _text(spec["dtype"]))
        meta = d["meta"]
        if not isinstance(meta, dict):
            raise ValueError(f"meta must be an object, got {meta!r}")
        frame = Frame(image=image, stamp_s=_number(d["stamp_s"]), world_T_cam=_pose(d["world_T_cam"], "world_T_cam"),
                      intrinsics=_intrinsics(d["intrinsics"]), exposure_s=_number(d["exposure_s"]), meta=meta)
    return FrameSample(**_base(d), source=d["source"], call_index=_int(d["call_index"]), frame_index=index,
                       frame=frame)


@_decoder("/run/event")
def _event(d, _):
    if not isinstance(d["data"], dict):
        raise ValueError(f"event data must be an object, got {d['data']!r}")
    return EventSample(**_base(d), name=_text(d["name"]), data=d["data"])


_LISTS = {"/arm/tool_pose": "tool_poses", "/arm/wrench": "wrenches", "/arm/joint_state": "joint_states",
          "/arm/command": "commands", "/arm/control_mode": "control_modes", "/humidifier/state": "humidifier",
          "/clock": "clock", "/camera/info": "camera_info", "/camera/stream": "streams", "/camera/frame": "frames",
          "/run/event": "events"}


class RunLogReader:
    """Reads a run log written by RunLog. Everything is checked on opening: a file that is not MCAP, not a
    wiper_sim run log, truncated (unless `allow_truncated`), corrupted (CRC) or holding malformed messages
    raises LogError naming the file and the byte offset or topic.

    messages(topic) iterates in log-time order; data() gives every kind of sample in call order (RunData);
    scenario(), result(), frames(), wrenches(), tool_poses(), ... are shortcuts into it.
    """

    def __init__(self, path: str | Path, *, allow_truncated: bool = False):
        self.path = Path(path)
        try:
            buf = self.path.read_bytes()
        except OSError as exc:
            raise LogError(f"{self.path}: cannot read the log: {exc}") from None
        scan = _McapScan(self.path, buf, allow_truncated)
        scan.run()
        self.truncated_at: int | None = scan.truncated_at
        self.metadata = scan.metadata
        info = scan.metadata.get("wiper_sim", {})
        if info.get("format") != LOG_FORMAT:
            topics = sorted({t for t, _ in scan.channels.values()})
            raise LogError(f"{self.path}: an MCAP file but not a wiper_sim run log (no 'wiper_sim' metadata with "
                           f"format {LOG_FORMAT!r}; its topics: {topics})")
        self._messages = [self._decode(*raw) for raw in scan.raw]
        self._data: RunData | None = None

    def _decode(self, topic: str, encoding: str, log_time: int, offset: int, raw: bytes) -> LogMessage:
        where = f"{self.path}: message on {topic} at byte {offset}"
        if encoding != "json":
            raise LogError(f"{where}: message encoding {encoding!r}, expected 'json'")
        try:
            data = from_json(json.loads(raw))
        except (UnicodeDecodeError, ValueError, RecursionError) as exc:
            raise LogError(f"{where}: not valid JSON ({exc}): {raw[:60]!r}") from None
        if not isinstance(data, dict):
            raise LogError(f"{where}: expected a JSON object, got {raw[:60]!r}")
        try:
            _base(data)
        except (KeyError, ValueError) as exc:
            raise LogError(f"{where}: no valid seq and t_s ({type(exc).__name__}: {exc})") from None
        return LogMessage(topic, log_time, offset, data)

    @property
    def topics(self) -> dict[str, int]:
        """Message count per topic."""
        counts: dict[str, int] = {}
        for m in self._messages:
            counts[m.topic] = counts.get(m.topic, 0) + 1
        return counts

    def messages(self, topic: str | None = None) -> Iterator[LogMessage]:
        """Messages on `topic` (all topics if None) in log-time order (ties in call order)."""
        chosen = [m for m in self._messages if topic is None or m.topic == topic]
        yield from sorted(chosen, key=lambda m: (m.log_time_ns, m.data["seq"]))

    def require(self, *topics: str) -> None:
        """LogError naming the first of `topics` that has no message."""
        present = self.topics
        for topic in topics:
            if topic not in present:
                raise LogError(f"{self.path}: topic {topic} is missing (the log has {sorted(present)})")

    def data(self) -> RunData:
        """Every sample in the log, decoded and in call order."""
        if self._data is None:
            self._data = self._build()
        return self._data

    def _build(self) -> RunData:
        data = RunData(source=str(self.path), meta={"metadata": self.metadata, "truncated_at": self.truncated_at})
        images = self._images()
        for m in sorted(self._messages, key=lambda m: m.data["seq"]):
            try:
                self._add(data, m, images)
            except (KeyError, TypeError, ValueError, IndexError) as exc:
                raise LogError(f"{self.path}: malformed message on {m.topic} at byte {m.offset}: "
                               f"{type(exc).__name__}: {exc}") from None
        self._check_streams(data)
        return data

    def _images(self) -> dict[int, bytes]:
        images = {}
        for m in self._messages:
            if m.topic == "/camera/image":
                try:
                    images[_int(m.data["frame_index"])] = base64.b64decode(_text(m.data["data"]), validate=True)
                except (KeyError, ValueError) as exc:
                    raise LogError(f"{self.path}: malformed image on /camera/image at byte {m.offset}: {exc}") from None
        return images

    @staticmethod
    def _add(data: RunData, m: LogMessage, images: dict) -> None:
        d = m.data
        if m.topic in ("/run/scenario", "/run/result"):
            key = m.topic.rsplit("/", 1)[1]
            if not isinstance(d[key], dict):
                raise ValueError(f"{key} must be an object, got {str(d[key])[:60]}")
            setattr(data, key, d[key])
        elif m.topic in _SAMPLE_DECODERS:
            getattr(data, _LISTS[m.topic]).append(_SAMPLE_DECODERS[m.topic](d, images))

    def _check_streams(self, data: RunData) -> None:
        for s in data.streams:
            if s.command == "stop" and s.n_frames is not None:
                got = sum(1 for f in data.frames if f.source == "stream" and f.call_index == s.call_index)
                if got != s.n_frames and self.truncated_at is None:
                    raise LogError(f"{self.path}: /camera/stream stop call {s.call_index} returned {s.n_frames} "
                                   f"frames but /camera/frame holds {got}")

    # Shortcuts -------------------------------------------------------------------------------------------------

    def scenario(self) -> dict:
        """The logged scenario; LogError if /run/scenario is missing."""
        self.require("/run/scenario")
        return self.data().scenario

    def result(self) -> dict:
        """The logged result record; LogError if /run/result is missing."""
        self.require("/run/result")
        return self.data().result

    def frames(self, source: str | None = None) -> list[Frame]:
        """The recorded frames (bit-exact images where the log is PNG), in call order; `source` "frame" or
        "stream" to pick one kind."""
        return [f.frame for f in self.data().frames if f.frame is not None and source in (None, f.source)]

    def wrenches(self) -> list[WrenchSample]:
        return self.data().wrenches

    def tool_poses(self) -> list[PoseSample]:
        return self.data().tool_poses

    def joint_states(self) -> list[JointSample]:
        return self.data().joint_states

    def commands(self) -> list[CommandSample]:
        return self.data().commands

    def humidifier_states(self) -> list[HumidifierSample]:
        return self.data().humidifier

    def events(self) -> list[EventSample]:
        return self.data().events


def read_run_log(path: str | Path, *, allow_truncated: bool = False) -> RunData:
    """Every sample of the run log at `path` (see RunLogReader)."""
    return RunLogReader(path, allow_truncated=allow_truncated).data()
