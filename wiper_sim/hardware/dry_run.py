"""Stand-ins for the cell's devices that move nothing: a dry run plans a trial's motion against them.

A DryRunArm (hardware/safety.py, checked by SafeArm against the cell's limits), a humidifier that records on/off,
a camera that gives grey frames with the planned camera pose, and a virtual clock that nothing sleeps on.
"""

from __future__ import annotations

import numpy as np

from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.hardware.cell import CellConfig, nominal_flange_T_tcp
from wiper_sim.hardware.safety import DryRunArm, SafeArm
from wiper_sim.robot.devices import Devices
from wiper_sim.robot.interfaces import Frame


class DryRunHumidifier:
    """A humidifier that mists nothing: records each on/off with the dry run's time."""

    def __init__(self, clock):
        self.clock = clock
        self.events: list[dict] = []
        self._on = False

    def on(self, intensity: float = 1.0) -> None:
        self._on = True
        self.events.append({"t_s": self.clock.now(), "event": "humidifier_on", "intensity": float(intensity)})

    def off(self) -> None:
        self._on = False
        self.events.append({"t_s": self.clock.now(), "event": "humidifier_off"})

    @property
    def is_on(self) -> bool:
        return self._on


class DryRunClock:
    """The dry run's virtual time: the last planned set-point's time plus any waits (nothing sleeps)."""

    def __init__(self, arm: DryRunArm):
        self.arm = arm
        self.waited_s = 0.0

    def now(self) -> float:
        return (self.arm.setpoints[-1].t_s if self.arm.setpoints else 0.0) + self.waited_s

    def wait(self, duration_s: float) -> None:
        self.waited_s += max(0.0, float(duration_s))


class DryRunCamera:
    """A camera that sees nothing: frames are mid-grey with the planned camera pose; streams return none
    (the trial then reaches perception with no frames, where the dry run stops)."""

    def __init__(self, arm, clock, intrinsics: CameraIntrinsics, fps: float = 30.0):
        self.arm, self.clock, self._intrinsics, self._fps = arm, clock, intrinsics, float(fps)
        self.events: list[dict] = []

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    @property
    def fps(self) -> float:
        return self._fps

    def frame(self) -> Frame:
        k = self._intrinsics
        pose = self.arm.tool_pose("camera")
        self.events.append({"t_s": self.clock.now(), "event": "frame", "world_T_cam": pose.tolist()})
        return Frame(np.full((k.height, k.width, 3), 128, np.uint8), self.clock.now(), pose, k,
                     meta={"dry_run": True})

    def start_stream(self) -> None:
        self.events.append({"t_s": self.clock.now(), "event": "start_stream"})

    def stop_stream(self) -> list[Frame]:
        self.events.append({"t_s": self.clock.now(), "event": "stop_stream"})
        return []


def dry_run_devices(config: CellConfig | None = None, scenario=None) -> tuple[Devices, DryRunArm]:
    """Stand-ins that move nothing: a DryRunArm (checked by SafeArm against the cell's limits), a humidifier that
    records on/off, a camera that gives grey frames, a virtual clock. Returns the Devices and the DryRunArm."""
    config = config or CellConfig("<defaults>", tools=nominal_flange_T_tcp())
    raw = DryRunArm(start_world_T_flange=config.dry_start.copy(), flange_T_tcp=dict(config.tools))
    clock = DryRunClock(raw)
    intrinsics = config.intrinsics()
    if intrinsics is None:
        width, height = int(config.camera.get("width", 1280)), int(config.camera.get("height", 720))
        if scenario is not None and not config.camera:
            width, height = scenario.camera.width, scenario.camera.height
        intrinsics = CameraIntrinsics.from_fovy(width, height, 60.0)
    camera = DryRunCamera(raw, clock, intrinsics, float(config.camera.get("fps", 30.0)))
    devices = Devices(SafeArm(raw, config.limits), DryRunHumidifier(clock), camera, clock)
    return devices, raw
