"""The reality profile (config/reality.py, sim/reality.py, docs/reality.md): the keys and how a profile and explicit
keys combine; the draws (reproducible from the seed, on their own streams); the ideal profile is the twin as it was;
the realistic one renders from the true camera while frames carry the nominal calibration and the arm's reported
pose; a recorded realistic trial lists its errors in the record and replays to the same record; nothing in the
trial or perception reads the drawn errors."""

from __future__ import annotations

import ast
import copy
import json
from pathlib import Path

import numpy as np
import pytest

from wiper_sim.config import ScenarioError, flatten, is_ideal, load_scenario
from wiper_sim.geometry import MUJOCO_CAM_T_CV_CAM, CameraIntrinsics, invert, make_pose

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "scenarios"
PACKAGE = REPO / "wiper_sim"
SMALL = ["camera.width=640", "camera.height=360"]
# Errors large enough that the nominal and the true camera disagree by several pixels (the realistic values are
# smaller); a still camera, no noise and no webcam, so that a blob's centroid can be measured to a fraction of a px.
LARGE = ["reality.profile=realistic", "reality.webcam=ideal", "camera.noise_std=0", "reality.hand_eye_rotation_deg=1",
         "reality.hand_eye_translation_mm=0.5", "reality.focal_error_pct=1", "reality.principal_point_error_px=4",
         "reality.distortion_k1=0.05",
         # the static mist: a blob's centroid to a fraction of a px (the physical grain moves its thresholded edge)
         "reality.mist_grain=static", "reality.mist_forward_scattering_g=0"]


# --------------------------------------------------------------------------------------------- keys


def test_default_is_the_realistic_profile_and_ideal_turns_every_source_off():
    s = load_scenario(SCENARIOS / "paper_mirror.yaml")
    assert s.reality.profile == "realistic" and not is_ideal(s.reality)
    assert s.reality.webcam == "realistic" and s.reality.hand_eye_rotation_deg > 0.0
    ideal = load_scenario(SCENARIOS / "paper_mirror.yaml", ["reality.profile=ideal"])
    assert is_ideal(ideal.reality)
    assert ideal.reality.webcam == "ideal" and ideal.reality.hand_eye_rotation_deg == 0.0


def test_realistic_profile_sets_the_sourced_values_scaled_to_the_camera():
    r = load_scenario(None, ["reality.profile=realistic"]).reality
    assert (r.hand_eye_translation_mm, r.hand_eye_rotation_deg, r.focal_error_pct, r.principal_point_error_px,
            r.distortion_k1, r.arm_accuracy_mm, r.arm_accuracy_deg, r.path_repeatability_mm, r.webcam) == \
        (0.6, 0.2, 0.5, 3.0, 0.005, 1.0, 0.1, 0.03, "realistic")
    assert r.timestamp_jitter_ms == pytest.approx(1000.0 / 30.0) and r.rolling_shutter_ms == pytest.approx(25.0)
    r = load_scenario(None, ["reality.profile=realistic", "camera.width=640", "camera.height=360",
                             "camera.fps=60"]).reality
    assert r.principal_point_error_px == 1.5 and r.timestamp_jitter_ms == pytest.approx(1000.0 / 60.0)
    assert r.rolling_shutter_ms == pytest.approx(12.5)


def test_an_explicit_key_wins_over_the_profile_from_any_layer(tmp_path):
    (tmp_path / "base.yaml").write_text("reality:\n  focal_error_pct: 2.0\n")
    (tmp_path / "child.yaml").write_text("extends: base.yaml\nreality:\n  profile: realistic\n")
    r = load_scenario(tmp_path / "child.yaml").reality
    assert r.focal_error_pct == 2.0 and r.hand_eye_rotation_deg == 0.2
    r = load_scenario(tmp_path / "child.yaml", ["reality.profile=ideal"]).reality
    assert r.focal_error_pct == 2.0 and r.hand_eye_rotation_deg == 0.0 and r.webcam == "ideal"
    r = load_scenario(tmp_path / "child.yaml", ["reality.focal_error_pct=null"]).reality  # unset: the profile's
    assert r.focal_error_pct == 0.5
    r = load_scenario(None, ["reality.profile=realistic", "reality.webcam=ideal", "reality.arm_accuracy_mm=0"]).reality
    assert r.webcam == "ideal" and r.arm_accuracy_mm == 0.0 and r.arm_accuracy_deg == 0.1


def test_a_resolved_scenario_replays_with_the_same_values():
    s = load_scenario(None, ["reality.profile=realistic", "reality.arm_accuracy_mm=0"])
    again = load_scenario(None, flatten(s.to_dict()))  # as app/replay.py rebuilds a logged scenario
    assert again.reality == s.reality


@pytest.mark.parametrize("setting, key", [
    ("reality.profile=real", "reality.profile"),
    ("reality.profile=null", "reality.profile"),
    ("reality.focal_error_pct=-1", "reality.focal_error_pct"),
    ("reality.hand_eye_rotation_deg=90", "reality.hand_eye_rotation_deg"),
    ("reality.timestamp_jitter_ms=fast", "reality.timestamp_jitter_ms"),
    ("reality.webcam=gopro", "reality.webcam"),
    ("reality.rolling_shutter_ms=40", "reality.rolling_shutter_ms"),  # longer than a frame at 30 fps
    ("reality.distortion=0.1", "reality.distortion"),
])
def test_bad_reality_values_are_refused(setting, key):
    with pytest.raises(ScenarioError) as info:
        load_scenario(None, [setting])
    assert info.value.key == key


# --------------------------------------------------------------------------------------------- draws


def _draw(*sets, seed=0):
    from wiper_sim.sim.reality import TrialReality

    scenario = load_scenario(None, [*SMALL, "reality.profile=realistic", f"seed={seed}", *sets])
    return TrialReality.draw(scenario, np.array([0.9, 0.0, 0.45]))


def test_draws_are_reproducible_from_the_seed_and_differ_between_seeds():
    a, b, c = _draw().record(), _draw().record(), _draw(seed=1).record()
    assert a == b
    for key in ("hand_eye_translation_mm", "hand_eye_rotation_deg", "arm_translation_mm", "principal_point_error_px"):
        assert a[key] != c[key]
    # one spread changed: that error scales, every other draw stays
    d = _draw("reality.arm_accuracy_mm=2.0").record()
    assert np.allclose(d["arm_translation_mm"], 2.0 * np.array(a["arm_translation_mm"]))
    assert d["hand_eye_rotation_deg"] == a["hand_eye_rotation_deg"] and d["focal_error_pct"] == a["focal_error_pct"]


def test_the_profile_leaves_the_worlds_random_stream_alone():
    """Mist, ink, sensor noise and torque noise come from the world's generator: the profile must not draw from it."""
    from wiper_sim.sim.backend import SimBackend

    states = []
    # The mist's grain model is part of the profile (realistic: physical); with the static grain held, nothing differs.
    for profile, grain in (("ideal", "static"), ("realistic", "static"), ("realistic", "physical")):
        backend = SimBackend(load_scenario(None, [*SMALL, f"reality.profile={profile}", f"reality.mist_grain={grain}"]))
        states.append((backend.world.rng.bit_generator.state, backend.camera.rng.bit_generator.state,
                       float(backend.mist.grain.sum()), float(backend.ink.loose_um.sum())))
        backend.close()
    expected = np.random.default_rng(0)
    for _ in range(3):  # the mist's, the ink's and the camera's generators
        expected.integers(2**63)
    assert states[0][0] == states[1][0] == states[2][0] == expected.bit_generator.state
    assert states[0][1:] == states[1][1:]
    # the physical grain draws from the mist's own generator only: the camera's and the ink's streams are as they were
    assert states[2][1] == states[0][1] and states[2][3] == states[0][3] and states[2][2] != states[0][2]


# --------------------------------------------------------------------------------------------- the twin


def _truth_in_meta(meta: dict) -> list[str]:
    """Keys of a frame's meta that could carry the drawn errors or the true camera (none may)."""
    return [k for k in meta if any(w in k.lower() for w in ("real", "true", "error", "hand_eye", "k1", "jitter"))]


def _at_spray_pose(sets):
    from wiper_sim.sim.backend import SimBackend
    from wiper_sim.trial.poses import spray_start_pose

    backend = SimBackend(load_scenario(SCENARIOS / "paper_glass.yaml", [*SMALL, *sets]))
    arm = backend.arm
    target = spray_start_pose(backend.world.cell.world_T_stage, 0.1)
    arm.reset_to(arm.solve_ik(target, "nozzle"))  # solve_ik and reset_to work on the true poses
    backend.clock.wait(0.05)
    return backend


@pytest.fixture(scope="module")
def realistic_twin():
    backend = _at_spray_pose(LARGE)
    yield backend
    backend.close()


def test_a_frame_carries_the_nominal_calibration_and_the_reported_pose(realistic_twin):
    backend = realistic_twin
    camera, reality = backend.camera, backend.reality
    frame = camera.frame()
    c = backend.scenario.camera
    assert frame.intrinsics == CameraIntrinsics.from_fovy(c.width, c.height, c.fovy_deg)
    assert frame.intrinsics != reality.camera.intrinsics
    assert not _truth_in_meta(frame.meta)
    site = camera._site_pose()
    true_cam = site @ reality.camera.cam_nominal_T_cam_true
    # the arm is still: the pose at the jittered stamp is the reported pose of the nominal camera
    assert np.allclose(frame.world_T_cam, reality.arm.current @ site, atol=1e-5)
    assert np.allclose(backend.arm.tool_pose("camera"), frame.world_T_cam, atol=1e-5)
    # what perception is told against the truth: the drawn arm error and the drawn hand-eye error
    expected = invert(reality.arm.current @ site) @ true_cam
    assert np.allclose(invert(frame.world_T_cam) @ true_cam, expected, atol=1e-5)
    assert np.linalg.norm(expected[:3, 3]) > 5e-4
    # MuJoCo renders from the true camera
    data = backend.world.data
    rendered = make_pose(data.cam_xmat[camera.camera_id].reshape(3, 3), data.cam_xpos[camera.camera_id])
    assert np.allclose(rendered, true_cam @ MUJOCO_CAM_T_CV_CAM, atol=1e-9)
    assert frame.stamp_s == pytest.approx(backend.world.time + reality.frame_jitter_ms[-1] / 1000.0, abs=1e-12)
    assert abs(frame.stamp_s - backend.world.time) <= c.fps ** -1 / 2 + 1e-9


def test_the_image_and_the_true_mask_follow_the_true_camera(realistic_twin):
    """A mist blob at a known plate point appears where the true calibration projects it, not the nominal one."""
    from wiper_sim.sim.scene import DECAL_GAP_M

    backend = realistic_twin
    camera, errors = backend.camera, backend.reality.camera
    dry = camera.frame()
    x0, y0 = 0.012, -0.008
    backend.mist_layer.deposit(make_pose(np.diag([1.0, -1.0, -1.0]), (x0, y0, 0.012)), 0.25, 1.0, False)
    backend.world.tick()
    wet = camera.frame()
    blob = np.abs(wet.image.astype(int) - dry.image.astype(int)).sum(axis=2) > 30
    ys, xs = np.nonzero(blob)
    seen = np.array([xs.mean(), ys.mean()])
    ys, xs = np.nonzero(backend.truth.mist_mask(wet))
    masked = np.array([xs.mean(), ys.mean()])
    point = backend.world.world_T_plate() @ np.array([x0, y0, DECAL_GAP_M["mist"], 1.0])
    true_cam = camera._site_pose() @ errors.cam_nominal_T_cam_true
    true_uv = errors.distort_point(errors.intrinsics.project((invert(true_cam) @ point)[None, :3]))[0]
    nominal_uv = wet.intrinsics.project((invert(wet.world_T_cam) @ point)[None, :3])[0]
    assert np.linalg.norm(seen - true_uv) < 0.6, (seen, true_uv)
    assert np.linalg.norm(masked - true_uv) < 0.8, (masked, true_uv)
    assert np.linalg.norm(nominal_uv - true_uv) > 4.0, (nominal_uv, true_uv)


def test_the_true_mask_goes_through_the_rolling_shutter_as_the_image(realistic_twin):
    from wiper_sim.sim.webcam import apply_rolling_shutter

    camera = realistic_twin.camera
    mask = np.zeros((360, 640), bool)
    mask[60:90, 300:340] = True
    velocity = np.array([900.0, -400.0])  # px/s, a fast arc
    image = apply_rolling_shutter(np.repeat(mask[..., None].astype(np.uint8) * 255, 3, axis=2), velocity,
                                  realistic_twin.reality.readout_s)
    warped = camera._rolling_mask(mask, velocity)

    def centroid(m):
        ys, xs = np.nonzero(m)
        return np.array([xs.mean(), ys.mean()])

    assert np.linalg.norm(centroid(warped) - centroid(image[..., 0] > 127)) < 0.5
    assert np.linalg.norm(centroid(warped) - centroid(mask)) > 2.0


def test_set_points_are_in_the_arms_frame(realistic_twin):
    arm, error = realistic_twin.arm, realistic_twin.reality.arm
    target = arm.tool_pose("nozzle")
    target[:3, 3] += [0.0, 0.004, 0.002]
    arm.servo(target, 1.0, "nozzle")
    assert np.linalg.norm(arm.tool_pose("nozzle")[:3, 3] - target[:3, 3]) < 3e-4
    true = arm.tool_pose_site(arm.site_ids["nozzle"])
    assert np.linalg.norm(true[:3, 3] - error.to_true(target)[:3, 3]) < 3e-4
    assert np.linalg.norm(true[:3, 3] - target[:3, 3]) > 5e-4  # the arm's error, a mm or so


def test_every_stream_is_a_new_pass_of_the_arm(realistic_twin):
    camera, error = realistic_twin.camera, realistic_twin.reality.arm
    before = len(error.pass_offsets_mm)
    for _ in range(2):
        camera.start_stream()
        camera.stop_stream()
    offsets = error.pass_offsets_mm
    assert len(offsets) == before + 2 and not np.allclose(offsets[-1], offsets[-2])
    assert 0.0 < np.abs(offsets[-1]).max() < 0.2  # tenths of a millimetre at most (1-sigma 0.03 mm)


def test_an_ideal_frame_is_the_pipeline_as_it_was():
    """Ideal: the MJCF camera untouched, the frame's pose the site's, its stamp the world's time, and its image the
    old render -> motion blur -> Gaussian noise, bit for bit (taken while the arm moves, so the blur acts)."""
    from wiper_sim.sim.optics import add_sensor_noise, image_motion_px, motion_blur
    from wiper_sim.sim.scene import build_cell

    backend = _at_spray_pose(["reality.profile=ideal"])
    try:
        camera, arm = backend.camera, backend.arm
        fresh = build_cell(backend.scenario).model
        model = backend.world.model
        for name in ("cam_pos", "cam_quat", "cam_sensorsize", "cam_intrinsic", "cam_fovy"):
            assert np.array_equal(getattr(model, name), getattr(fresh, name)), name
        target = arm.tool_pose("camera")
        target[:3, 3] += [0.0, 0.05, 0.0]
        arm.servo(target, 0.15, "camera")
        rng = copy.deepcopy(camera.rng)
        frame = camera.frame()
        site = camera._site_pose()
        assert np.array_equal(frame.world_T_cam, site) and frame.stamp_s == backend.world.time
        assert frame.intrinsics is camera.intrinsics
        image = camera.renderer.render(camera.camera_id)
        exposure = backend.scenario.camera.exposure_ms / 1000.0
        velocity = camera._site_velocity()
        start = camera._pose_offset(site, velocity, -exposure / 2.0)
        end = camera._pose_offset(site, velocity, exposure / 2.0)
        motion = image_motion_px(start, end, camera.intrinsics, camera._depth_to_plate(site))
        assert np.hypot(*motion) > 1.0  # the blur acts
        expected = add_sensor_noise(motion_blur(image, motion), backend.scenario.camera.noise_std, rng)
        assert np.array_equal(frame.image, expected)
    finally:
        backend.close()


# --------------------------------------------------------------------------------------------- a recorded trial


@pytest.fixture(scope="module")
def recorded_realistic(tmp_path_factory):
    """A realistic twin trial at reduced cost (640x360, one wiping round trip), recorded: (log, outcome). The paper's
    estimator measures on the difference masks: GrabCut's k-means draws from OpenCV's global generator, which the live
    run's sensor noise leaves elsewhere than a replay does, so its masks can differ between the two (on main too)."""
    pytest.importorskip("mcap")
    from wiper_sim.app.twin import run_trial

    path = tmp_path_factory.mktemp("reality") / "trial.mcap"
    scenario = load_scenario(SCENARIOS / "paper_mirror.yaml",
                             [*SMALL, "wipe.round_trips=1", "plate.azimuth_deg=20", "reality.profile=realistic",
                              "scan.paper_segmentation=diff"])
    return path, run_trial(scenario, record_path=path)


def test_the_record_lists_the_drawn_errors_and_the_replay_equals_it(recorded_realistic, tmp_path):
    from wiper_sim.app.replay import replay_log
    from wiper_sim.cli.common import write_json

    path, outcome = recorded_realistic
    live = outcome.record
    assert live["status"] == "ok", live.get("traceback")
    reality = live["reality"]
    assert reality["profile"] == "realistic" and reality["spreads"]["webcam"] == "realistic"
    assert len(reality["path_offsets_mm"]) == 3  # before the first stream, the dry scan, the wet scan
    assert reality["frame_jitter_n"] > 50 and 0.0 < reality["frame_jitter_max_abs_ms"] <= 1000.0 / 30.0 / 2.0
    assert json.loads(write_json(tmp_path / "result.json", live).read_text())["reality"] == reality
    replayed = replay_log(path)
    assert replayed.extras["differences"] == [], replayed.extras["differences"][:5]
    assert replayed.record["reality"] == reality


def test_perception_gets_the_nominal_intrinsics_and_frame_fields_only(recorded_realistic):
    _, outcome = recorded_realistic
    vapor = outcome.vapor
    c = load_scenario(None, SMALL).camera
    nominal = CameraIntrinsics.from_fovy(c.width, c.height, c.fovy_deg)
    frames = [a.frame for a in vapor.analyses] + vapor.references + [vapor.reference]
    assert frames and all(f.intrinsics == nominal and not _truth_in_meta(f.meta) for f in frames)


def test_trial_and_perception_never_read_the_drawn_errors():
    """No module of perception/ or trial/ imports sim/ or names `reality`, but trial/run.py's `_reality_record`,
    which copies the truth's answer into the record after the trial."""
    for folder in ("perception", "trial"):
        for path in sorted((PACKAGE / folder).glob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            allowed: set[int] = set()
            for node in ast.walk(tree):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
                    assert not any(n.startswith("wiper_sim.sim") for n in names), (path, ast.unparse(node))
                if path.name == "run.py" and isinstance(node, ast.FunctionDef) and node.name == "_reality_record":
                    allowed |= {id(n) for n in ast.walk(node)}
                if (path.name == "run.py" and isinstance(node, ast.Assign)
                        and "record[\"reality\"]" in ast.unparse(node).replace("'", '"')):
                    allowed |= {id(n) for n in ast.walk(node)}
            for node in ast.walk(tree):
                text = (node.attr if isinstance(node, ast.Attribute) else node.id if isinstance(node, ast.Name)
                        else node.value if isinstance(node, ast.Constant) and isinstance(node.value, str) else "")
                if "reality" in text and id(node) not in allowed and text != "_reality_record":
                    raise AssertionError(f"{path.relative_to(REPO)}:{node.lineno}: {ast.unparse(node)}")
