"""Recording devices: an Arm, Camera, Humidifier and Clock that forward every call to a backend's device and
log the call and its result (or its error) on one RunLog; the trial sees the same interfaces."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import numpy as np

from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.record.topics import JOINT_NAMES
from wiper_sim.record.writer import RunLog
from wiper_sim.robot.interfaces import CartesianSpring, CartesianStiffness, ControlMode, Frame, cartesian_spring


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

    def set_control_mode(self, mode: ControlMode, stiffness: CartesianStiffness | None = None) -> str | None:
        mode = ControlMode(mode)
        request = {"mode": mode.value, "ros_id": mode.ros_id,
                   "stiffness": None if stiffness is None else dataclasses.asdict(stiffness)}
        return _logged(self._log, "/arm/control_mode", request,
                       lambda: self._arm.set_control_mode(mode, stiffness),
                       lambda served: {"served_as": served} if isinstance(served, str) else {})

    @property
    def cartesian_spring(self) -> CartesianSpring:
        return cartesian_spring(self._arm)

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
