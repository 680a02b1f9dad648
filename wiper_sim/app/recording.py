"""Recording any backend's devices to one MCAP run log (the wiring a twin run and a hardware run share)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wiper_sim.record import RecordingArm, RecordingCamera, RecordingClock, RecordingHumidifier, RunLog
from wiper_sim.robot.devices import Devices


def open_run_log(path: str | Path, devices: Devices, scenario, world_T_stage: np.ndarray) -> tuple[RunLog, Devices]:
    """A new RunLog at `path` with the scenario and the stage frame written first, and `devices` wrapped so that
    every call the trial makes is logged (the trial sees the same interfaces). Close the log when done."""
    log = RunLog(path, devices.clock)
    log.scenario(scenario.to_dict())
    log.event("world_T_stage", world_T_stage=world_T_stage)
    recorded = Devices(RecordingArm(devices.arm, log), RecordingHumidifier(devices.humidifier, log),
                       RecordingCamera(devices.camera, log), RecordingClock(devices.clock, log),
                       progress=devices.progress)
    return log, recorded
