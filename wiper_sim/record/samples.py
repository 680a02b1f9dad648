"""What a run log holds, in memory: one sample type per kind of recorded call, RunData (all of them, by kind),
and LogMessage (one message as stored).

The samples are shared by the MCAP reader and the ROS bag import. `seq` is the call order within the log, `t_s`
seconds since the run start, `error` the backend's exception text where the recorded call raised.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.robot.interfaces import Frame


@dataclass(frozen=True, kw_only=True)
class Sample:
    """What every recorded call has: its call order, its time and the error it raised, if any."""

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
    """A set_control_mode() call; `error` holds the refusal where the backend refused, `served_as` how a backend
    with a fixed mode served it (None where it was served as asked, or not said)."""

    mode: str
    stiffness: dict | None
    served_as: str | None = None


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


@dataclass(frozen=True, kw_only=True, init=False)
class FrameSample(Sample):
    """One camera frame: from a frame() call (source "frame") or from the stop_stream() call number
    `call_index` (source "stream"). `frame` is None where the recorded call raised (`has_frame` False).

    A frame read from a run log is not held in memory: each read of `frame` decodes it from the file again (keep
    the result in a variable rather than reading `frame` twice) and gives a new Frame that the caller owns. A
    frame imported from a bag, or built by hand with `frame=`, is held as given."""

    source: str
    call_index: int
    frame_index: int

    def __init__(self, *, seq: int, t_s: float, error: str | None = None, source: str, call_index: int,
                 frame_index: int, frame: Frame | None = None, loader: Callable[[], Frame] | None = None):
        if frame is not None and loader is not None:
            raise ValueError("a FrameSample holds a frame or a loader, not both")
        for name, value in (("seq", seq), ("t_s", t_s), ("error", error), ("source", source),
                            ("call_index", call_index), ("frame_index", frame_index), ("_frame", frame),
                            ("_loader", loader)):
            object.__setattr__(self, name, value)

    @property
    def has_frame(self) -> bool:
        """Whether the recorded call gave a frame (False where it raised); reading it decodes nothing."""
        return self._frame is not None or self._loader is not None

    @property
    def frame(self) -> Frame | None:
        """The frame (decoded from the log now, for a logged frame), or None where the recorded call raised."""
        return self._loader() if self._loader is not None else self._frame


@dataclass(frozen=True, kw_only=True)
class EventSample(Sample):
    """A free-form event, e.g. name "phase_start" with data {"phase": "spray"}."""

    name: str
    data: dict


@dataclass
class RunData:
    """Everything a log (or an imported bag) holds, by kind, each list in call order. The samples are in memory,
    but for a run log's frame images, which FrameSample.frame decodes from the file when asked."""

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


@dataclass(frozen=True)
class LogMessage:
    """One message as stored: its topic, MCAP log time (ns), file offset (bytes: of the message record, or of the
    chunk that holds it) and decoded JSON."""

    topic: str
    log_time_ns: int
    offset: int
    data: dict
