"""The faster paths give what the plain ones give: the scan's perception on threads is the serial result, a stream's
frames developed on the camera's thread are the frames developed in turn, and pinned processes get as many render
threads as cores. (Speed itself is measured by benchmarks/trial_speed.py, never asserted here.)"""

import os
import pickle
import subprocess
import sys

import numpy as np

import wiper_sim.trial.active_vapor as active_vapor
from wiper_sim.config import load_scenario
from wiper_sim.sim.backend import SimBackend
from wiper_sim.trial.poses import spray_start_pose

from test_paper_method import WORLD_T_STAGE, _frames  # the synthetic scan of the paper method's tests
from wiper_sim.geometry import CameraIntrinsics


def test_threaded_perception_gives_the_serial_result(monkeypatch):
    intr = CameraIntrinsics.from_fovy(640, 360, 43.3)
    frames, reference = _frames(10.0, np.arange(-20.0, 20.0 + 1e-9, 5.0), 2, intr)
    scenario = load_scenario(None, [])
    out = {}
    for workers in (1, 2):
        monkeypatch.setattr(active_vapor, "perception_workers", lambda w=workers: w)
        out[workers] = active_vapor.estimate_scan(frames, [], reference, scenario, WORLD_T_STAGE, hold_after_s=None)
    serial, threaded = out[1], out[2]
    for a, b in zip(serial[0], threaded[0]):
        assert a.frame is b.frame and np.array_equal(a.mask, b.mask) and np.array_equal(a.paper_mask, b.paper_mask)
        # Bit for bit (pickles of equal floats, NaN and arrays in dicts included, are equal bytes).
        assert pickle.dumps(a.measurement) == pickle.dumps(b.measurement)
        assert pickle.dumps(a.paper_measurement) == pickle.dumps(b.paper_measurement)
    for k in (1, 2):
        assert (serial[k].valid, serial[k].azimuth_rad, serial[k].elevation_rad) == \
            (threaded[k].valid, threaded[k].azimuth_rad, threaded[k].elevation_rad)


def _stream(develop_in_thread: bool, overrides=()):
    backend = SimBackend(load_scenario(None, ["camera.width=160", "camera.height=90", *overrides]), with_ink=False)
    try:
        arm = backend.arm
        arm.reset_to(arm.solve_ik(spray_start_pose(backend.world.cell.world_T_stage, 0.1), "nozzle"))
        backend.camera.develop_in_thread = develop_in_thread
        backend.camera.start_stream()
        backend.world.run_for(0.2)
        frames = backend.camera.stop_stream()
        single = backend.camera.frame()
    finally:
        backend.close()
    return frames + [single]


def test_a_stream_developed_on_the_camera_thread_is_the_stream_developed_in_turn():
    for overrides in ((), ("reality.profile=realistic",)):
        inline, threaded = _stream(False, overrides), _stream(True, overrides)
        assert len(inline) == len(threaded) >= 6
        for a, b in zip(inline, threaded):
            assert b.image is not None and np.array_equal(a.image, b.image)
            assert a.stamp_s == b.stamp_s and np.array_equal(a.world_T_cam, b.world_T_cam)
            assert a.meta["index"] == b.meta["index"] and b.meta["capture_ms"] >= b.meta["render_ms"]


def test_a_pinned_process_gets_one_render_thread_per_core():
    code = "import os, wiper_sim.sim; print(os.environ.get('LP_NUM_THREADS'))"
    env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    core = min(os.sched_getaffinity(0))
    pinned = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True,
                            preexec_fn=lambda: os.sched_setaffinity(0, {core})).stdout.strip()
    expected = "1" if (os.cpu_count() or 1) > 1 else "None"
    assert pinned == expected
    env["LP_NUM_THREADS"] = "3"  # the user's choice stands
    assert subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.strip() == "3"
