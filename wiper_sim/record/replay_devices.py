"""Replay devices: an Arm, Camera, Humidifier and Clock that serve back what a run log recorded, in call order.

A trial run over them (the same code path as live) gets the same measurements, frames (bit-exact from PNG
logs) and times as the recorded run, so it reproduces the recorded result. What the trial commands is checked
against what was recorded: a different servo set-point, a different call, or a call in a different order raises
ReplayDivergence naming the topic, the call index and both values. A call that raised on the recorded run raises
ReplayedDeviceError with the recorded message.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.record.codec import to_json
from wiper_sim.record.reader import RunLogReader
from wiper_sim.record.samples import RunData, Sample
from wiper_sim.robot.interfaces import CartesianStiffness, ControlMode, Frame


class ReplayDivergence(RuntimeError):
    """The trial asked something of a replay device that the recorded run did not ask at this point."""

    def __init__(self, topic: str, index: int, asked: str, recorded: str, detail: str = ""):
        self.topic, self.index, self.asked, self.recorded = topic, index, asked, recorded
        message = f"replay diverged at {topic} call #{index}: the trial asked {asked}; the log has {recorded}"
        super().__init__(message + (f" ({detail})" if detail else ""))


class ReplayedDeviceError(RuntimeError):
    """The recorded call raised on the recorded run; replay raises again with the recorded message.

    What is raised is a subclass named like the recorded exception (e.g. `SimArmError`), with the recorded
    message as its text, so that a trial's record (`status: "error: SimArmError: ..."`) comes out the same as
    live; `topic` and `index` say which recorded call it was."""

    topic: str = ""
    index: int = -1


_REPLAYED_TYPES: dict[str, type] = {}


def replayed_error(recorded: str, topic: str, index: int) -> ReplayedDeviceError:
    """The exception to raise for a recorded error text "TypeName: message" (see ReplayedDeviceError)."""
    name, sep, message = recorded.partition(": ")
    if not sep or not name.isidentifier():
        name, message = "ReplayedDeviceError", recorded
    cls = _REPLAYED_TYPES.get(name)
    if cls is None:
        cls = ReplayedDeviceError if name == "ReplayedDeviceError" else type(name, (ReplayedDeviceError,), {
            "__doc__": f"A {name} that the recorded run raised, raised again by replay.",
            "__module__": __name__})
        _REPLAYED_TYPES[name] = cls
    error = cls(message)
    error.topic, error.index = topic, index
    return error


def _as_data(source) -> RunData:
    if isinstance(source, RunData):
        return source
    if isinstance(source, RunLogReader):
        return source.data()
    if isinstance(source, (str, Path)):
        return RunLogReader(source).data()
    raise TypeError(f"replay needs a RunData, a RunLogReader or a log path, not {type(source).__name__}")


def _queues(data: RunData) -> dict[str, list[Sample]]:
    """The recorded calls of each device topic, in call order."""
    return {"/arm/tool_pose": data.tool_poses, "/arm/wrench": data.wrenches, "/arm/joint_state": data.joint_states,
            "/arm/command": data.commands, "/arm/control_mode": data.control_modes,
            "/humidifier/state": data.humidifier, "/clock": data.clock, "/camera/stream": data.streams,
            "/camera/frame": [f for f in data.frames if f.source == "frame"]}


class ReplayScript:
    """The recorded calls, consumed in order. With `strict_order` the interleaving across topics (and devices
    sharing this script) must match the recording too, not only the order within each topic."""

    def __init__(self, data: RunData, strict_order: bool = True):
        self.data, self.strict_order = data, strict_order
        self.queues = _queues(data)
        self.cursor = dict.fromkeys(self.queues, 0)
        self.order = sorted((s.seq, topic) for topic, samples in self.queues.items() for s in samples)
        self.position = 0

    def next(self, topic: str, asked: str) -> Sample:
        """The next recorded call on `topic`; ReplayDivergence if there is none or another call comes first."""
        index, samples = self.cursor[topic], self.queues[topic]
        if index >= len(samples):
            raise ReplayDivergence(topic, index, asked, f"only {len(samples)} such calls", "the trial asks more")
        sample = samples[index]
        if self.strict_order:
            seq, expected = self.order[self.position]
            if seq != sample.seq:
                raise ReplayDivergence(topic, index, asked, f"a call on {expected} first (seq {seq})",
                                       "calls in a different order")
            self.position += 1
        self.cursor[topic] = index + 1
        if sample.error is not None:
            raise replayed_error(sample.error, topic, index)
        return sample

    def next_seq(self, *topics: str) -> int | None:
        """The seq of the next unconsumed recorded call on any of `topics`."""
        pending = [self.queues[t][self.cursor[t]].seq for t in topics if self.cursor[t] < len(self.queues[t])]
        return min(pending) if pending else None

    def remaining(self) -> dict[str, int]:
        """Recorded calls not yet asked for, per topic (only topics with some left)."""
        return {t: len(q) - self.cursor[t] for t, q in self.queues.items() if len(q) > self.cursor[t]}


def _copy_frame(frame: Frame) -> Frame:
    return dataclasses.replace(frame, image=frame.image.copy(), world_T_cam=frame.world_T_cam.copy(),
                               meta=copy.deepcopy(frame.meta))


def _pose_text(pose) -> str:
    pose = np.asarray(pose, float)
    return f"translation {np.array2string(pose[:3, 3], precision=6)} m, rotation {pose[:3, :3].round(6).tolist()}"


class ReplayArm:
    """An Arm over a log: tool_pose(), wrench() and joint_positions() return the recorded values in call order;
    servo(), stop() and set_control_mode() check the command against the recording (set-point translation
    within `pos_tol_m` metres, rotation matrix entries within `rot_tol`, duration within `time_tol_s`)."""

    def __init__(self, source, *, script: ReplayScript | None = None, pos_tol_m: float = 1e-6,
                 rot_tol: float = 1e-6, time_tol_s: float = 1e-9):
        self.script = script or ReplayScript(_as_data(source), strict_order=False)
        self.pos_tol_m, self.rot_tol, self.time_tol_s = pos_tol_m, rot_tol, time_tol_s

    def _check_tcp(self, topic: str, sample, tcp: str) -> None:
        if sample.tcp != tcp:
            raise ReplayDivergence(topic, self.script.cursor[topic] - 1, f"tcp={tcp!r}", f"tcp={sample.tcp!r}")

    def tool_pose(self, tcp: str = "flange") -> np.ndarray:
        sample = self.script.next("/arm/tool_pose", f"tool_pose(tcp={tcp!r})")
        self._check_tcp("/arm/tool_pose", sample, tcp)
        return sample.world_T_tcp.copy()

    def wrench(self, tcp: str = "wiper") -> np.ndarray:
        sample = self.script.next("/arm/wrench", f"wrench(tcp={tcp!r})")
        self._check_tcp("/arm/wrench", sample, tcp)
        return sample.wrench.copy()

    def joint_positions(self) -> np.ndarray:
        return self.script.next("/arm/joint_state", "joint_positions()").positions_rad.copy()

    def servo(self, world_T_tcp: np.ndarray, duration_s: float, tcp: str = "flange") -> None:
        asked = f"servo(tcp={tcp!r}, duration_s={duration_s}, {_pose_text(world_T_tcp)})"
        sample = self.script.next("/arm/command", asked)
        index = self.script.cursor["/arm/command"] - 1
        if sample.kind != "servo":
            raise ReplayDivergence("/arm/command", index, asked, f"a {sample.kind}() command")
        recorded = (f"servo(tcp={sample.tcp!r}, duration_s={sample.duration_s}, "
                    f"{_pose_text(sample.world_T_tcp)})")
        problem = self._servo_mismatch(np.asarray(world_T_tcp, float), float(duration_s), tcp, sample)
        if problem:
            raise ReplayDivergence("/arm/command", index, asked, recorded, problem)

    def _servo_mismatch(self, pose: np.ndarray, duration_s: float, tcp: str, sample) -> str:
        if tcp != sample.tcp:
            return "tcp differs"
        if not abs(duration_s - sample.duration_s) <= self.time_tol_s:
            return f"duration differs by {duration_s - sample.duration_s:.3g} s > {self.time_tol_s:g} s"
        if pose.shape != (4, 4):
            return f"set-point of shape {pose.shape}"
        recorded = sample.world_T_tcp
        if not np.all(np.isfinite(pose)) or not np.all(np.isfinite(recorded)):
            return "" if np.array_equal(pose, recorded, equal_nan=True) else "non-finite set-point differs"
        dp = float(np.linalg.norm(pose[:3, 3] - recorded[:3, 3]))
        dr = float(np.max(np.abs(pose[:3, :3] - recorded[:3, :3])))
        if dp > self.pos_tol_m:
            return f"position differs by {dp * 1e3:.4g} mm > {self.pos_tol_m * 1e3:g} mm"
        if dr > self.rot_tol:
            return f"rotation entries differ by up to {dr:.3g} > {self.rot_tol:g}"
        return ""

    def set_control_mode(self, mode: ControlMode, stiffness: CartesianStiffness | None = None) -> None:
        mode = ControlMode(mode)
        stiff = None if stiffness is None else to_json(dataclasses.asdict(stiffness))
        asked = f"set_control_mode({mode.value}, stiffness={stiff})"
        sample = self.script.next("/arm/control_mode", asked)
        if sample.mode != mode.value or sample.stiffness != stiff:
            raise ReplayDivergence("/arm/control_mode", self.script.cursor["/arm/control_mode"] - 1, asked,
                                   f"set_control_mode({sample.mode}, stiffness={sample.stiffness})")

    def stop(self) -> None:
        sample = self.script.next("/arm/command", "stop()")
        if sample.kind != "stop":
            raise ReplayDivergence("/arm/command", self.script.cursor["/arm/command"] - 1, "stop()",
                                   f"servo(tcp={sample.tcp!r}, duration_s={sample.duration_s}, "
                                   f"{_pose_text(sample.world_T_tcp)})")


class ReplayHumidifier:
    """A Humidifier over a log: on(intensity) and off() are checked against the recording; is_on returns the
    recorded reads in order."""

    def __init__(self, source, *, script: ReplayScript | None = None, intensity_tol: float = 1e-9):
        self.script = script or ReplayScript(_as_data(source), strict_order=False)
        self.intensity_tol = intensity_tol

    def _expect(self, command: str, asked: str, intensity: float | None = None):
        sample = self.script.next("/humidifier/state", asked)
        same = sample.command == command
        if same and command == "on":
            same = abs(float(intensity) - sample.intensity) <= self.intensity_tol
        if not same:
            recorded = {"on": f"on(intensity={sample.intensity})", "off": "off()", "query": "a read of is_on"}
            raise ReplayDivergence("/humidifier/state", self.script.cursor["/humidifier/state"] - 1, asked,
                                   recorded[sample.command])
        return sample

    def on(self, intensity: float = 1.0) -> None:
        self._expect("on", f"on(intensity={intensity})", intensity)

    def off(self) -> None:
        self._expect("off", "off()")

    @property
    def is_on(self) -> bool:
        return bool(self._expect("query", "a read of is_on").is_on)


class ReplayClock:
    """A Clock over a log: now() returns the recorded times in order (s since the run start); wait(d) checks d."""

    def __init__(self, source, *, script: ReplayScript | None = None, time_tol_s: float = 1e-9):
        self.script = script or ReplayScript(_as_data(source), strict_order=False)
        self.time_tol_s = time_tol_s

    def now(self) -> float:
        sample = self.script.next("/clock", "now()")
        if sample.call != "now":
            raise ReplayDivergence("/clock", self.script.cursor["/clock"] - 1, "now()", f"wait({sample.duration_s})")
        return sample.t_s

    def wait(self, duration_s: float) -> None:
        sample = self.script.next("/clock", f"wait({duration_s})")
        if sample.call != "wait" or not abs(float(duration_s) - sample.duration_s) <= self.time_tol_s:
            recorded = "now()" if sample.call == "now" else f"wait({sample.duration_s})"
            raise ReplayDivergence("/clock", self.script.cursor["/clock"] - 1, f"wait({duration_s})", recorded)


class ReplayCamera:
    """A Camera over a log: frame() and stop_stream() return the recorded frames (fresh copies, bit-exact from
    PNG logs); intrinsics and fps are the ones logged before the next recorded camera call."""

    def __init__(self, source, *, script: ReplayScript | None = None):
        self.script = script or ReplayScript(_as_data(source), strict_order=False)
        self._infos = self.script.data.camera_info
        if not self._infos and not any(f.has_frame for f in self.script.data.frames):
            raise ValueError(f"{self.script.data.source}: no /camera/info and no frames to replay a camera from")

    def _info(self):
        upto = self.script.next_seq("/camera/frame", "/camera/stream")
        chosen = [i for i in self._infos if upto is None or i.seq < upto] or self._infos[:1]
        if chosen:
            return chosen[-1].intrinsics, chosen[-1].fps
        first = next(f.frame for f in self.script.data.frames if f.has_frame)
        return first.intrinsics, float("nan")

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._info()[0]

    @property
    def fps(self) -> float:
        return self._info()[1]

    def frame(self) -> Frame:
        return _copy_frame(self.script.next("/camera/frame", "frame()").frame)

    def _expect_stream(self, command: str):
        sample = self.script.next("/camera/stream", f"{command}_stream()")
        if sample.command != command:
            raise ReplayDivergence("/camera/stream", self.script.cursor["/camera/stream"] - 1,
                                   f"{command}_stream()", f"{sample.command}_stream()")
        return sample

    def start_stream(self) -> None:
        self._expect_stream("start")

    def stop_stream(self) -> list[Frame]:
        sample = self._expect_stream("stop")
        return [_copy_frame(f.frame) for f in self.script.data.frames
                if f.source == "stream" and f.call_index == sample.call_index and f.has_frame]


@dataclass
class ReplaySession:
    """The four replay devices over one log, sharing one script (so the cross-device call order is checked
    where `strict_order`). `camera` is None for a log without camera info or frames."""

    arm: ReplayArm
    camera: ReplayCamera | None
    humidifier: ReplayHumidifier
    clock: ReplayClock
    script: ReplayScript

    @property
    def data(self) -> RunData:
        return self.script.data

    def remaining(self) -> dict[str, int]:
        """Recorded calls the trial has not made yet, per topic."""
        return self.script.remaining()

    def assert_finished(self) -> None:
        """ReplayDivergence if the trial made fewer calls than the recorded run."""
        left = self.remaining()
        if left:
            topic = next(iter(left))
            raise ReplayDivergence(topic, self.script.cursor[topic], "no more calls",
                                   f"{sum(left.values())} more recorded calls: {left}", "the trial stopped early")


def open_replay(source, *, strict_order: bool = True, pos_tol_m: float = 1e-6, rot_tol: float = 1e-6,
                time_tol_s: float = 1e-9) -> ReplaySession:
    """Replay devices over a log path, RunLogReader or RunData; pass session.arm/.camera/.humidifier/.clock to
    the trial in place of the live backend."""
    script = ReplayScript(_as_data(source), strict_order=strict_order)
    has_camera = bool(script.data.camera_info or any(f.has_frame for f in script.data.frames))
    return ReplaySession(
        arm=ReplayArm(None, script=script, pos_tol_m=pos_tol_m, rot_tol=rot_tol, time_tol_s=time_tol_s),
        camera=ReplayCamera(None, script=script) if has_camera else None,
        humidifier=ReplayHumidifier(None, script=script),
        clock=ReplayClock(None, script=script, time_tol_s=time_tol_s),
        script=script)
