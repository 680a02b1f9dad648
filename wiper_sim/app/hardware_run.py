"""A trial on the physical cell, optionally recorded (the log of a hardware run has no ground truth)."""

from __future__ import annotations

from wiper_sim.app.recording import open_run_log
from wiper_sim.hardware.backend import HardwareBackend
from wiper_sim.trial.run import TrialOutcome, run_on_devices


def run_hardware_trial(scenario, config_path, *, enable: bool, record_path=None, progress=None) -> TrialOutcome:
    """One trial on the real cell (refused unless `enable is True`), recorded to `record_path` when given
    (Recording* wrappers over the safe devices). Returns the TrialOutcome."""
    backend = HardwareBackend.from_config(config_path, enable=enable)
    log = None
    try:
        devices = backend.devices()
        if progress is not None:
            devices.progress = progress
        world_T_stage = backend.config.stage_for(scenario)
        if record_path is not None:
            log, devices = open_run_log(record_path, devices, scenario, world_T_stage)
        outcome = run_on_devices(devices, scenario, world_T_stage, None)
        if log is not None:
            log.result(outcome.record)
        return outcome
    finally:
        if log is not None:
            log.close()
        backend.close()
