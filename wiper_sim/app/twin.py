"""A trial on the twin: the simulator's devices, optionally recorded to an MCAP log and filmed to an mp4."""

from __future__ import annotations

from wiper_sim.app.recording import open_run_log
from wiper_sim.robot.devices import Devices
from wiper_sim.sim.backend import SimBackend
from wiper_sim.trial.run import TrialOutcome, run_on_devices


def run_trial(scenario, progress=None, record_path=None, video_path=None, video_profile="fast") -> TrialOutcome:
    """One full trial on the twin. `progress(phase, fraction)` is called as it advances; with `record_path` every
    device call and the scoring truth go to an MCAP log; with `video_path` an mp4 of the trial is written, made
    with `video_profile` (report.video.VIDEO_PROFILES: "fast" or "quality")."""
    backend = SimBackend(scenario)
    devices = Devices(backend.arm, backend.humidifier, backend.camera, backend.clock)
    if progress is not None:
        devices.progress = progress
    log = None
    video = None
    truth = backend.truth
    try:
        if record_path is not None:
            from wiper_sim.record import RecordingTruth

            log, devices = open_run_log(record_path, devices, scenario, backend.world.cell.world_T_stage)
            truth = RecordingTruth(backend.truth)  # remembers the per-call truth for a replay's scoring
        if video_path is not None:
            from wiper_sim.report.video import TrialFilm

            video = TrialFilm(backend, video_path, video_profile)
            devices.progress = video.wrap_progress(devices.progress)
        outcome = run_on_devices(devices, scenario, backend.world.cell.world_T_stage, truth,
                                 on_vapor=None if video is None else (lambda v: video.scan_analysed(v.analyses)))
        if log is not None:
            from wiper_sim.record import write_truth

            write_truth(log, truth, backend.camera.truth_masks)
            log.result(outcome.record)
        if video is not None:
            outcome.extras["video"] = video.finish(outcome)
        return outcome
    finally:
        if video is not None:
            video.close()
        if log is not None:
            log.close()
        backend.close()
