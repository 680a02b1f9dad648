"""Where a trial's wall time goes: `phase_wall_s` per phase (adding up to `wall_time_s`), the camera's render and
capture times carried by its frames' `meta`, the line `wiper-sim run` prints, and records compared between runs
ignoring all of them. No assertion here depends on how fast this computer is."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from wiper_sim.app.replay import TIMING_KEYS as REPLAY_TIMING_KEYS, compare_records
from wiper_sim.cli.common import time_breakdown
from wiper_sim.config import load_scenario
from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.hardware.dry_run import dry_run_devices
from wiper_sim.robot.interfaces import Frame
from wiper_sim.robot.layout import world_T_stage_for
from wiper_sim.sweep.records import TIMING_KEYS as SWEEP_TIMING_KEYS, comparable
from wiper_sim.trial.run import PHASES, TrialOutcome, _camera_timings, run_on_devices

NEW_TIMINGS = ("phase_wall_s", "render_ms_per_frame", "capture_ms_per_frame", "render_frames")
K = CameraIntrinsics.from_fovy(64, 36, 60.0)


def _frame(**meta) -> Frame:
    return Frame(np.zeros((36, 64, 3), np.uint8), 0.0, np.eye(4), K, meta=meta)


def test_phase_wall_times_add_up_to_the_trial_on_stand_in_devices():
    """A trial on the dry run's devices (they move nothing, the scan streams no frames): refused for want of an
    estimate, timed up to there; its grey frames carry no render time, like a hardware camera's."""
    scenario = load_scenario(None, ["camera.width=160", "camera.height=90"])
    devices, _ = dry_run_devices(None, scenario)
    record = run_on_devices(devices, scenario, world_T_stage_for(scenario)).record
    assert record["status"].startswith("refused: no valid normal estimate")
    phases = record["phase_wall_s"]
    assert list(phases) == ["approach", "reference_scan", "spray", "scan", "estimate", "score"]
    assert all(v >= 0.0 for v in phases.values())
    assert sum(phases.values()) == pytest.approx(record["wall_time_s"], rel=0.05)
    assert record["render_ms_per_frame"] is None and record["capture_ms_per_frame"] is None
    assert record["render_frames"] == 0


def test_a_trial_that_stops_before_any_phase_has_no_phase_times():
    scenario = load_scenario(None, ["camera.width=160", "camera.height=90"])
    devices, _ = dry_run_devices(None, scenario)
    devices.arm = None  # the approach fails at once
    record = run_on_devices(devices, scenario, world_T_stage_for(scenario)).record
    assert record["status"].startswith("error:")
    assert record["phase_wall_s"] is None and record["render_ms_per_frame"] is None
    assert time_breakdown(record) is None


def test_camera_timings_are_the_medians_of_what_the_frames_carry():
    shared = _frame(render_ms=30.0, capture_ms=40.0)  # the final look is also the last look: counted once
    vapor = SimpleNamespace(reference=_frame(render_ms=10.0, capture_ms=12.0),
                            references=[_frame(render_ms=20.0, capture_ms=25.0)],
                            analyses=[SimpleNamespace(frame=_frame(render_ms=50.0, capture_ms=70.0)),
                                      SimpleNamespace(frame=_frame(index=3))])  # no time: left out
    wiping = SimpleNamespace(initial=SimpleNamespace(frame=_frame(render_ms=40.0, capture_ms=50.0)),
                             looks=[SimpleNamespace(frame=shared)], final=SimpleNamespace(frame=shared))
    out = _camera_timings(TrialOutcome({}, vapor=vapor, wiping=wiping))
    assert out == {"render_ms_per_frame": 30.0, "capture_ms_per_frame": 40.0, "render_frames": 5}
    assert _camera_timings(TrialOutcome({})) == {"render_ms_per_frame": None, "capture_ms_per_frame": None,
                                                 "render_frames": 0}


def test_the_twin_camera_puts_its_render_time_into_each_frame():
    from wiper_sim.sim.backend import SimBackend

    scenario = load_scenario(None, ["camera.width=160", "camera.height=90"])
    backend = SimBackend(scenario, with_ink=False)
    try:
        frames = [backend.camera.frame() for _ in range(3)]
    finally:
        backend.close()
    for i, frame in enumerate(frames):
        assert frame.meta["index"] == i
        assert 0.0 < frame.meta["render_ms"] <= frame.meta["capture_ms"]


def test_the_breakdown_line():
    record = {"phase_wall_s": {"approach": 1.23, "reference_scan": 6.31, "spray": 2.1, "scan": 7.0, "estimate": 5.94,
                               "wipe": 9.8, "score": 1.1},
              "render_ms_per_frame": 52.6, "capture_ms_per_frame": 61.2, "render_frames": 216}
    assert time_breakdown(record) == ("time: approach 1.2 s, reference scan 6.3 s, spray 2.1 s, scan 7.0 s, "
                                      "estimate 5.9 s, wipe 9.8 s, score 1.1 s; render 53 ms/frame, "
                                      "capture 61 ms/frame (216 frames)")
    hardware = {"phase_wall_s": {"approach": 1.0, "spray": 2.0}, "render_ms_per_frame": None, "render_frames": 0}
    assert time_breakdown(hardware) == "time: approach 1.0 s, spray 2.0 s"
    assert time_breakdown({"status": "ok"}) is None
    assert set(record["phase_wall_s"]) == set(PHASES)


def test_records_compared_between_runs_ignore_the_new_timings():
    a = {"status": "ok", "alpha_pct": 30.0, "wall_time_s": 18.0, "phase_wall_s": {"scan": 5.0},
         "render_ms_per_frame": 31.0, "capture_ms_per_frame": 38.0, "render_frames": 219}
    b = {"status": "ok", "alpha_pct": 30.0, "wall_time_s": 9.0, "phase_wall_s": {"scan": 2.0, "wipe": 1.0},
         "render_ms_per_frame": 12.0, "capture_ms_per_frame": 15.0, "render_frames": 0}
    old = {"status": "ok", "alpha_pct": 30.0, "wall_time_s": 20.0}  # a record from before these fields
    for key in NEW_TIMINGS:
        assert key in REPLAY_TIMING_KEYS and key in SWEEP_TIMING_KEYS
    assert compare_records(a, b) == [] and compare_records(old, a) == []
    assert comparable(a) == comparable(b) == comparable(old)
    assert compare_records(a, dict(b, alpha_pct=31.0)) != []
