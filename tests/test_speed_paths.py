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


def test_a_scan_analysed_while_it_streams_gives_the_analyses_and_estimates_of_the_scan_analysed_after_it():
    intr = CameraIntrinsics.from_fovy(640, 360, 43.3)
    frames, reference = _frames(10.0, np.arange(-20.0, 20.0 + 1e-9, 5.0), 2, intr)
    scenario = load_scenario(None, [])
    # 9 frames along the arc, then 2 held at its end (30 fps): the hold starts 0.3 s after the first frame.
    after = active_vapor.estimate_scan(frames, [], reference, scenario, WORLD_T_STAGE, hold_after_s=0.29)
    with active_vapor.StreamedScanPerception([], reference, scenario, WORLD_T_STAGE, 0.29, workers=2) as streamed:
        for frame in frames[:-1]:  # the camera hands all but the last over; that one is analysed when asked for
            streamed.take(frame)
        analyses = streamed.analyses(frames)
    paper, model = active_vapor.estimate_from_analyses(analyses, reference, scenario, WORLD_T_STAGE)
    for a, b in zip(after[0], analyses, strict=True):
        assert a.frame is b.frame and a.hold == b.hold and np.array_equal(a.mask, b.mask)
        assert pickle.dumps(a.measurement) == pickle.dumps(b.measurement)
        assert pickle.dumps(a.paper_measurement) == pickle.dumps(b.paper_measurement)
    assert any(a.hold for a in analyses) and not all(a.hold for a in analyses)
    for k, est in ((1, paper), (2, model)):
        assert (after[k].valid, after[k].azimuth_rad, after[k].elevation_rad) == \
            (est.valid, est.azimuth_rad, est.elevation_rad)


def _stream(develop_in_thread: bool, overrides=(), listened: list | None = None):
    backend = SimBackend(load_scenario(None, ["camera.width=160", "camera.height=90", *overrides]), with_ink=False)
    try:
        arm = backend.arm
        arm.reset_to(arm.solve_ik(spray_start_pose(backend.world.cell.world_T_stage, 0.1), "nozzle"))
        backend.camera.develop_in_thread = develop_in_thread
        if listened is not None:
            # What the listener sees: the frame, and whether its image was in when it was handed over.
            backend.camera.stream_frames_to(lambda f: listened.append((f, f.image is not None)))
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


def test_a_stream_hands_each_frame_to_its_listener_once_its_image_is_in_in_time_order():
    for develop_in_thread in (True, False):
        listened = []
        frames = _stream(develop_in_thread, listened=listened)[:-1]  # the last is a single frame(), not streamed
        assert [f for f, _ in listened] == frames and all(ready for _, ready in listened)
        assert [id(f) for f, _ in listened] == [id(f) for f in frames]
        plain = _stream(develop_in_thread)[:-1]
        assert all(np.array_equal(a.image, b.image) for a, b in zip(plain, frames, strict=True))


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


def test_one_frame_context_shares_the_registration_and_the_diff_mask_and_gives_what_fresh_contexts_give(monkeypatch):
    """The model's "diff", the paper's "diff_grabcut" and the grain in one SegmentContext: the feature homography
    is matched once (not once a step), and every output equals that of a fresh context per step."""
    import dataclasses
    import importlib

    from skimage import data as skdata
    from wiper_sim.perception.segment import SegmentContext, expected_cross_rect, mist_texture, segment
    from wiper_sim.perception.synthetic import INTRINSICS, SyntheticScene, camera_pose
    from wiper_sim.perception.synthetic import WORLD_T_STAGE as STAGE

    scene = SyntheticScene(azimuth_deg=10.0, photo=skdata.astronaut(), material="glass", seed=3)
    t_ref, t_cam = camera_pose(0.0), camera_pose(np.deg2rad(8.0))
    reference, _ = scene.render(t_ref, mist=False)
    image, _ = scene.render(t_cam)
    shared = SegmentContext(reference=reference, rect=expected_cross_rect(INTRINSICS, t_cam, STAGE, 50.0),
                            intrinsics=INTRINSICS, world_T_cam=t_cam, world_T_ref=t_ref)
    segment_module = importlib.import_module("wiper_sim.perception.segment")  # the package names a function so
    matched = []
    plain_feature_homography = segment_module._feature_homography
    monkeypatch.setattr(segment_module, "_feature_homography",
                        lambda *a: matched.append(1) or plain_feature_homography(*a))

    def fresh():
        return dataclasses.replace(shared, memo={})

    diff, paper = segment("diff", image, shared), segment("diff_grabcut", image, shared)
    grain = mist_texture(image, reference, diff, shared)
    assert len(matched) == 1  # the views differ by 8 deg: registered by features, once for the three steps
    assert np.array_equal(diff, segment("diff", image, fresh()))
    assert np.array_equal(paper, segment("diff_grabcut", image, fresh()))
    assert np.array_equal(grain.values, mist_texture(image, reference, diff, fresh()).values)
    # Another image in the same context is not given the first one's results.
    other, _ = scene.render(camera_pose(np.deg2rad(-8.0)))
    assert np.array_equal(segment("diff", other, shared), segment("diff", other, fresh()))


def test_a_pose_track_gives_the_same_pose_for_the_same_time_and_a_fresh_array_each_call():
    from wiper_sim.perception.pose_track import PoseTrack

    poses = [np.eye(4), np.eye(4)]
    poses[1][:3, 3] = [0.1, 0.0, 0.0]
    c, s = np.cos(0.3), np.sin(0.3)
    poses[1][:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    track, plain = PoseTrack([0.0, 1.0], poses), PoseTrack([0.0, 1.0], poses)
    first = track.at(0.37)
    first[:] = 0.0  # a caller's change does not reach the remembered pose
    for t in (0.37, 0.37, -0.2, 1.4):
        assert np.array_equal(track.at(t), plain._interpolate(t))


def _plain_rotation_log(rotation):
    """rotation_log as written with numpy's calls (np.clip, np.trace, np.arccos) before its scalar form."""
    angle = np.arccos(np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0))
    if angle < 1e-9:
        return np.zeros(3)
    if np.pi - angle < 1e-6:
        sym = (rotation + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(sym), 0.0, None))
        k = int(np.argmax(axis))
        axis = sym[k] / np.sqrt(sym[k, k])
        return axis / np.linalg.norm(axis) * angle
    vee = np.array([rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0], rotation[1, 0] - rotation[0, 1]])
    return vee / (2.0 * np.sin(angle)) * angle


def test_cross3_and_the_scalar_rotation_log_give_numpys_bits():
    """The physics step's cheap forms give what the numpy calls they replace give, bit for bit."""
    from wiper_sim.geometry import axis_angle, cross3, rotation_log

    rng = np.random.default_rng(7)
    for _ in range(2000):
        a, b = rng.normal(size=3), rng.normal(size=3)
        assert np.array_equal(cross3(a, b), np.cross(a, b))
    for angle in (0.0, 1e-10, 1e-4, 0.3, 2.0, np.pi - 1e-3, np.pi - 1e-8, np.pi, *rng.uniform(0.0, np.pi, 500)):
        axis = rng.normal(size=3)
        rotation = axis_angle(axis / np.linalg.norm(axis), angle)
        assert np.array_equal(rotation_log(rotation), _plain_rotation_log(rotation)), angle
