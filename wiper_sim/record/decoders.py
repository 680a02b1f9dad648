"""From a run log's JSON messages (after from_json) to samples: one decoder per topic, each checking the types and
sizes it reads and raising KeyError, TypeError or ValueError on a malformed message (the reader turns those into
a LogError naming the file, the topic and the byte offset).

/camera/frame and /camera/image are split: `frame_spec` checks a frame's metadata (everything but the pixels)
and `image_payload` an image message; `decode_frame` puts the two together when a frame is asked for.
"""

from __future__ import annotations

import base64
import copy
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.record.codec import decode_image
from wiper_sim.record.samples import (
    CameraInfoSample,
    ClockSample,
    CommandSample,
    ControlModeSample,
    EventSample,
    HumidifierSample,
    JointSample,
    PoseSample,
    Sample,
    StreamSample,
    WrenchSample,
)
from wiper_sim.robot.interfaces import ControlMode, Frame

# Where each topic's samples go in RunData.
RUN_DATA_LISTS = {"/arm/tool_pose": "tool_poses", "/arm/wrench": "wrenches", "/arm/joint_state": "joint_states",
                  "/arm/command": "commands", "/arm/control_mode": "control_modes",
                  "/humidifier/state": "humidifier", "/clock": "clock", "/camera/info": "camera_info",
                  "/camera/stream": "streams", "/camera/frame": "frames", "/run/event": "events"}


# --------------------------------------------------------------------------------------------------------------
# Field checks


def floats(value: Any, n: int, what: str) -> np.ndarray:
    """`n` floats from a JSON list (after from_json), or ValueError naming `what`."""
    if not isinstance(value, list) or len(value) != n:
        raise ValueError(f"{what}: expected a list of {n} numbers, got {str(value)[:80]}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ValueError(f"{what}: expected numbers, got {str(value)[:80]}")
    return np.array(value, dtype=float)


def pose(value: Any, what: str) -> np.ndarray:
    """A 4x4 pose (metres) from its 16 row-major numbers."""
    return floats(value, 16, what).reshape(4, 4)


def base(d: dict) -> dict:
    """The fields every message has (seq, t_s, error), checked; ValueError or KeyError otherwise."""
    seq, t_s, error = d["seq"], d["t_s"], d.get("error")
    if not isinstance(seq, int) or not isinstance(t_s, (int, float)) or not isinstance(error, (str, type(None))):
        raise ValueError(f"seq/t_s/error have the wrong types: {seq!r}, {t_s!r}, {error!r}")
    if not -(1 << 63) <= seq < (1 << 63):
        raise ValueError(f"seq {seq} is out of the 64-bit range")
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


# --------------------------------------------------------------------------------------------------------------
# One decoder per topic (all but /camera/frame, see below)

SAMPLE_DECODERS: dict[str, Callable[[dict], Sample]] = {}


def _decoder(topic: str):
    def register(fn):
        SAMPLE_DECODERS[topic] = fn
        return fn

    return register


@_decoder("/arm/tool_pose")
def _tool_pose(d):
    return PoseSample(**base(d), tcp=_text(d["tcp"]), world_T_tcp=_opt(d["world_T_tcp"], lambda v: pose(v, "pose")))


@_decoder("/arm/wrench")
def _wrench(d):
    force, torque = d["force_n"], d["torque_nm"]
    wrench = None if force is None else np.concatenate([floats(force, 3, "force_n"), floats(torque, 3, "torque_nm")])
    return WrenchSample(**base(d), tcp=_text(d["tcp"]), wrench=wrench)


@_decoder("/arm/joint_state")
def _joints(d):
    q = d["positions_rad"]
    if q is not None and not isinstance(q, list):
        raise ValueError(f"positions_rad must be a list, got {q!r}")
    return JointSample(**base(d), positions_rad=_opt(q, lambda v: floats(v, len(v), "positions_rad")))


@_decoder("/arm/command")
def _command(d):
    kind = d["kind"]
    if kind not in ("servo", "stop"):
        raise ValueError(f"unknown command kind {kind!r}")
    return CommandSample(**base(d), kind=kind, tcp=_opt(d.get("tcp"), _text),
                         world_T_tcp=_opt(d.get("world_T_tcp"), lambda v: pose(v, "world_T_tcp")),
                         duration_s=_opt(d.get("duration_s"), _number))


@_decoder("/arm/control_mode")
def _control_mode(d):
    mode = ControlMode(d["mode"]).value
    stiffness = d["stiffness"]
    if stiffness is not None and not isinstance(stiffness, dict):
        raise ValueError(f"stiffness must be an object, got {stiffness!r}")
    return ControlModeSample(**base(d), mode=mode, stiffness=stiffness,
                             served_as=_opt(d.get("served_as"), _text))


@_decoder("/humidifier/state")
def _humidifier(d):
    command, is_on = d["command"], d["is_on"]
    if command not in ("on", "off", "query") or not isinstance(is_on, (bool, type(None))):
        raise ValueError(f"bad humidifier state {command!r}, is_on={is_on!r}")
    return HumidifierSample(**base(d), command=command, intensity=_opt(d["intensity"], _number), is_on=is_on)


@_decoder("/clock")
def _clock(d):
    if d["call"] not in ("now", "wait"):
        raise ValueError(f"unknown clock call {d['call']!r}")
    return ClockSample(**base(d), call=d["call"], duration_s=_opt(d.get("duration_s"), _number))


@_decoder("/camera/info")
def _camera_info(d):
    return CameraInfoSample(**base(d), intrinsics=_intrinsics(d["intrinsics"]), fps=_number(d["fps"]))


@_decoder("/camera/stream")
def _stream(d):
    if d["command"] not in ("start", "stop"):
        raise ValueError(f"unknown stream command {d['command']!r}")
    return StreamSample(**base(d), command=d["command"], call_index=_int(d["call_index"]),
                        n_frames=_opt(d.get("n_frames"), _int))


@_decoder("/run/event")
def _event(d):
    if not isinstance(d["data"], dict):
        raise ValueError(f"event data must be an object, got {d['data']!r}")
    return EventSample(**base(d), name=_text(d["name"]), data=d["data"])


def run_record(d: dict, key: str) -> dict:
    """The scenario or result dict of a /run/scenario or /run/result message (`key` "scenario" or "result")."""
    if not isinstance(d[key], dict):
        raise ValueError(f"{key} must be an object, got {str(d[key])[:60]}")
    return d[key]


# --------------------------------------------------------------------------------------------------------------
# Frames: metadata on /camera/frame, pixels on /camera/image


@dataclass(frozen=True)
class FrameSpec:
    """A /camera/frame message, checked: the sample's fields, and for a frame with an image (`has_image`) all
    that its Frame holds but the pixels, with the image's recorded shape and dtype."""

    sample: dict  # seq, t_s, error, source, call_index, frame_index
    has_image: bool
    shape: tuple[int, ...] = ()
    dtype: str = ""
    stamp_s: float = 0.0
    world_T_cam: np.ndarray | None = None
    intrinsics: CameraIntrinsics | None = None
    exposure_s: float = 0.0
    meta: dict | None = None

    @property
    def frame_index(self) -> int:
        return self.sample["frame_index"]


def frame_spec(d: dict) -> FrameSpec:
    """The checked metadata of a /camera/frame message."""
    if d["source"] not in ("frame", "stream"):
        raise ValueError(f"unknown frame source {d['source']!r}")
    sample = {**base(d), "source": d["source"], "call_index": _int(d["call_index"]),
              "frame_index": _int(d["frame_index"])}
    spec = d["image"]
    if spec is None:
        return FrameSpec(sample, has_image=False)
    if not isinstance(spec, dict) or not isinstance(spec["shape"], list):
        raise ValueError(f"image must be an object with a shape list, got {str(spec)[:80]}")
    meta = d["meta"]
    if not isinstance(meta, dict):
        raise ValueError(f"meta must be an object, got {meta!r}")
    return FrameSpec(sample, has_image=True, shape=tuple(_int(s) for s in spec["shape"]), dtype=_text(spec["dtype"]),
                     stamp_s=_number(d["stamp_s"]), world_T_cam=pose(d["world_T_cam"], "world_T_cam"),
                     intrinsics=_intrinsics(d["intrinsics"]), exposure_s=_number(d["exposure_s"]), meta=meta)


def image_payload(d: dict) -> tuple[int, str]:
    """The frame index and the base64 image data of a /camera/image message."""
    return _int(d["frame_index"]), _text(d["data"])


def decode_frame(spec: FrameSpec, data_b64: str) -> Frame:
    """The Frame of `spec` with the pixels of its /camera/image data (ValueError if they do not decode to the
    recorded shape and dtype). Each call gives new arrays and a new meta dict."""
    image = decode_image(base64.b64decode(data_b64, validate=True), spec.shape, spec.dtype)
    return Frame(image=image, stamp_s=spec.stamp_s, world_T_cam=spec.world_T_cam.copy(), intrinsics=spec.intrinsics,
                 exposure_s=spec.exposure_s, meta=copy.deepcopy(spec.meta))
