"""The wiping phase (wiper_sim/trial/wiping.py) on the twin: force band, safety stop, contact loss, scoring.

Small camera (640x360) and one round trip where the number of trips does not matter, to keep the file fast; the
paper's three round trips only in the slow test of alpha against the paper.
"""

from __future__ import annotations

import numpy as np
import pytest

from wiper_sim.config import ScenarioError, load_scenario
from wiper_sim.sim.backend import SimBackend
from wiper_sim.robot.devices import Devices
from wiper_sim.trial.run import turned_normal
from wiper_sim.trial.wiping import EstimatedPlane, plan_lines, run_wiping
from wiper_sim.trial.wiping_result import sawtooth_std_n

SMALL = ["camera.width=640", "camera.height=360"]


def wipe(mode: str, error_deg: float = 5.8, seed: int = 1, overrides=()):
    """One wiping phase on 3 mm glass with the true normal turned by error_deg (as run.py's wipe.normal_error_deg)."""
    scenario = load_scenario(None, SMALL + ["plate.material=glass", f"seed={seed}", f"wipe.mode={mode}",
                                            f"wipe.normal_error_deg={error_deg}", *overrides])
    backend = SimBackend(scenario)
    try:
        devices = Devices(backend.arm, backend.humidifier, backend.camera, backend.clock)
        normal = turned_normal(backend.truth.normal_stage(), error_deg, np.random.default_rng(seed + 7919))
        result = run_wiping(devices, scenario, backend.world.cell.world_T_stage, normal, backend.truth)
    finally:
        backend.close()
    return result


@pytest.fixture(scope="module")
def regulated():
    return wipe("regulated", overrides=["wipe.round_trips=1"])


@pytest.fixture(scope="module")
def unregulated():
    return wipe("unregulated", overrides=["wipe.round_trips=1"])


# ---------------------------------------------------------------------------------------------- on the twin


def test_regulated_keeps_the_estimated_force_in_the_band_95_percent_of_the_time(regulated):
    rec = regulated.record()
    assert rec["stroke_ticks"] > 300
    assert rec["force_in_band_frac"] >= 0.95, rec
    assert rec["force_max_n"] < 15.0 and not rec["safety_stop"]
    # The estimate is not fooling itself: the true contact force, raw at every physics step, is in the band too.
    assert rec["true_force_samples"] == "physics_step"
    assert rec["force_in_band_frac_true"] >= 0.95, rec
    assert rec["force_max_true_n"] <= 15.0, rec


def test_the_pad_stays_in_contact_at_every_physics_step_without_a_sawtooth(regulated):
    """The sprung tufts keep the pad on the plate through strokes and reversals (the box pad dropped out for
    single 2 ms steps every ~50 ms, 1.8 % of the steps, with a 1.2 N tooth after each)."""
    rec = regulated.record()
    assert rec["contact_dropout_frac_true"] <= 0.001, rec
    # Issue #13's target is 0.5 N. What is left is the regulator's swing within a stroke (the force drifts across
    # the hold zone, then the regulator steps it back), not a contact sawtooth (no dropouts): with the hold zone at
    # 0.15 of the band's half width (wipe.regulator_hold_fraction; it was 0.3: seed 1 measured 0.54 N) seed 1
    # measures 0.39 N (one round trip and three), seeds 0 / 2 (three round trips) 0.37 / 0.39 N.
    assert rec["force_sawtooth_std_n"] <= 0.5, rec
    trace = regulated.trace
    steps = np.isin(trace.step_phase, ["stroke"])
    assert steps.sum() == pytest.approx(5 * rec["stroke_ticks"], rel=0.01)  # 2 ms steps, 10 ms ticks
    assert np.all(np.diff(np.asarray(trace.step_t_s)) > 0)


def test_halving_the_control_rate_moves_alpha_by_under_a_point(regulated):
    """Removal is integrated at every physics step, so the control tick does not change what is wiped (beyond what
    the slower regulator does to the force)."""
    slow = wipe("regulated", overrides=["wipe.round_trips=1", "physics.control_rate_hz=50"]).record()
    assert slow["alpha_true_pct"] == pytest.approx(regulated.record()["alpha_true_pct"], abs=1.0)


def test_unregulated_loses_contact_over_part_of_the_stroke_and_regulated_does_not(regulated, unregulated):
    lost_unreg = unregulated.record()["contact_lost_frac_true"]
    lost_reg = regulated.record()["contact_lost_frac_true"]
    assert lost_unreg > 0.08, f"unregulated lost contact over {lost_unreg:.1%} of the stroke steps only"
    assert lost_reg < 0.01, f"regulated lost contact over {lost_reg:.1%} of the stroke steps"
    # ... and presses harder at the other end than the band allows.
    assert unregulated.record()["force_max_n"] > 8.0
    assert unregulated.record()["force_in_band_frac"] < 0.6


# The ink field's alpha after the fixtures' wipe (glass, normal turned by 5.8 deg, ONE round trip, seed 1), as
# measured on the twin at 000c155 (box pad); with the tufted pad, press_depth_mm = 3.8 mm and the hold zone at 0.15
# (branch wipe2) seed 1 measures 25.62 % regulated and 26.82 % unregulated, within the bound of the old numbers. The paper's 52.2 % (regulated) / 45.2 % (unregulated) are for three round trips
# (tested below, slow); one round trip removes less. Measured with this file's wipe(), round_trips=1:
#   seed 1: regulated 23.64 %, unregulated 26.40 %;
#   seeds 0-4, 6-9 (seed 5 finds no ink in the scoring ROI): regulated 33.2 +- 5.9 % (23.6-42.2),
#   unregulated 27.3 +- 6.2 % (15.4-35.4), regulated ahead on 8 of the 9 seeds (seed 1 is the exception);
#   the normal error 5.7 or 5.9 deg instead of 5.8 moves seed 1 by at most 0.3 points.
# The bound, 3 points, is half the seed-to-seed standard deviation and ten times the small-perturbation change:
# a change to the physics or the ink model that moves alpha by as much as another ink pattern would fails.
ONE_TRIP_SEED_1_ALPHA_TRUE_PCT = {"regulated": 23.64, "unregulated": 26.40}
ONE_TRIP_ALPHA_TOLERANCE_PCT = 3.0


def test_one_round_trip_wipes_what_the_twin_measured_and_the_camera_agrees(regulated, unregulated):
    for result in (regulated, unregulated):
        rec = result.record()
        expected = ONE_TRIP_SEED_1_ALPHA_TRUE_PCT[rec["wipe_mode"]]
        assert rec["alpha_true_pct"] == pytest.approx(expected, abs=ONE_TRIP_ALPHA_TOLERANCE_PCT), rec
        assert rec["alpha_camera_vs_true_abs_diff_pct"] <= 5.0, rec
        assert rec["a_unwiped_mm2"] == pytest.approx(5000.0 * rec["n_final_px"] / rec["n_initial_px"])


# The paper's condition (three round trips, seeds 0-2), measured on the twin at 000c155 with this file's wipe()
# (the ink field's alpha does not depend on the camera size; benchmarks/results/wiping.json has the same values):
#   regulated 52.54 / 49.26 / 51.87 % (mean 51.2), unregulated 45.54 / 43.99 / 43.68 % (mean 44.4); with the
#   tufted pad, press_depth_mm refitted to 3.8 mm on these seeds (config/schema.py WipeConfig) and the hold zone at
#   0.15: regulated 52.68 / 50.18 / 52.05 %, unregulated 46.04 / 44.03 / 42.43 % (true α; the camera's: 52.2 / 45.4);
#   paper 52.2 % and 45.2 %. The seed-to-seed range is 3.3 points (regulated) and 1.9 (unregulated); the bound,
#   4 points from the paper's number, holds every measured seed (the farthest, seed 1 regulated at 49.26, is 2.9
#   from 52.2) and fails a twin that drifts off the paper by more than its own scatter. Regulated minus
#   unregulated: 7.0 / 5.3 / 8.2 points on seeds 0 / 1 / 2 (paper 7.0).
PAPER_ALPHA_PCT = {"regulated": 52.2, "unregulated": 45.2}
PAPER_ALPHA_TOLERANCE_PCT = 4.0


@pytest.mark.slow
def test_three_round_trips_wipe_what_the_paper_measured():
    recs = {mode: wipe(mode, seed=1).record() for mode in PAPER_ALPHA_PCT}
    for mode, rec in recs.items():
        assert rec["strokes"] == 6
        assert rec["alpha_true_pct"] == pytest.approx(PAPER_ALPHA_PCT[mode], abs=PAPER_ALPHA_TOLERANCE_PCT), rec
        assert rec["alpha_camera_vs_true_abs_diff_pct"] <= 5.0, rec
    assert recs["regulated"]["alpha_true_pct"] > recs["unregulated"]["alpha_true_pct"] + 3.0


def test_record_and_trace_hold_what_plots_need(regulated):
    rec = regulated.record()
    for key in ("alpha_pct", "alpha_true_pct", "n_initial_px", "n_final_px", "force_mean_n", "contact_time_s",
                "strokes", "safety_reason", "wipe_mode", "wipe_sim_time_s"):
        assert key in rec
    assert rec["strokes"] == 2 and rec["wipe_mode"] == "regulated"
    assert rec["wiper_roll_deg"] == 0.0 and rec["wiper_roll_0_margin_deg"] > 15.0  # the paper: roll 0
    t, est, true = regulated.trace.arrays("stroke")
    assert len(t) == len(est) == len(true) == rec["stroke_ticks"] and np.all(np.diff(t) > 0)
    assert regulated.initial.frame.image.shape == (360, 640, 3) and regulated.final is not None
    assert 0.8 * rec["stroke_ticks"] * 0.01 < rec["contact_time_s"] <= rec["wipe_sim_time_s"]


def test_a_press_past_the_force_limit_stops_and_retracts():
    result = wipe("unregulated", overrides=["wipe.round_trips=1", "wipe.press_depth_mm=25"])
    rec = result.record()
    assert rec["safety_stop"] is True
    assert "force_limit_n" in rec["safety_reason"] and "15" in rec["safety_reason"]
    assert rec["strokes"] == 0
    # It retracted: the last force samples read no contact.
    _, est, true = result.trace.arrays()
    assert true[-1] == pytest.approx(0.0, abs=0.05) and est.max() > 15.0


def test_closed_loop_wipes_what_the_camera_still_sees():
    result = wipe("closed_loop", error_deg=1.0, seed=0,
                  overrides=["wipe.round_trips=1", "wipe.stroke_budget=4", "wipe.target_alpha_pct=99"])
    rec = result.record()
    history = rec["camera_alpha_history_pct"]
    assert rec["extra_strokes"] == 4 and rec["strokes"] == 6
    assert len(history) >= 3 and history[-1] > history[0] + 10.0, history
    # After the extra strokes the remaining ink is thin and patchy; the camera counts less of the ink near the
    # twin's visibility threshold than the field does (measured 7.1 points with the plate at 450 mm; the paper
    # modes agree within 1 point, tested above). A known limit of the colour model, reported on the issue.
    assert rec["alpha_camera_vs_true_abs_diff_pct"] <= 8.0


# ---------------------------------------------------------------------------------------------- refusals


@pytest.mark.parametrize("normal", [(-1.0, 0.0, 0.0), (0.05, 1.0, 0.0), (0.0, 0.0, 1.0)])
def test_a_normal_pointing_away_from_the_robot_is_refused(normal):
    scenario = load_scenario(None, SMALL)
    with pytest.raises(ValueError, match=r"normal = .*must point toward the robot"):
        run_wiping(None, scenario, np.eye(4), np.array(normal), None)


def test_a_degenerate_normal_is_refused():
    with pytest.raises(ValueError, match="normal"):
        EstimatedPlane.from_normal(np.eye(4), [0.0, 0.0, 0.0])


@pytest.mark.parametrize("override, key", [
    ("ink.centre_y_mm=-145", "ink.centre_y_mm"),
    ("ink.centre_x_mm=100", "ink.centre_x_mm"),
    ("wipe.band_min_n=8", "wipe.band_min_n"),
    ("wipe.force_limit_n=7", "wipe.force_limit_n"),
])
def test_the_config_loader_refuses_impossible_wiping_set_ups(override, key):
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        load_scenario(None, [override])


# ---------------------------------------------------------------------------------------------- pure parts


def test_estimated_plane_frame_is_right_handed_with_x_horizontal_and_y_up():
    stage = np.eye(4)
    stage[:3, 3] = (0.9, 0.0, 0.65)
    plane = EstimatedPlane.from_normal(stage, [np.cos(0.2), np.sin(0.2), 0.0])
    r = plane.world_T_plane[:3, :3]
    assert np.allclose(r.T @ r, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
    assert r[2, 0] == pytest.approx(0.0, abs=1e-12) and r[2, 1] > 0.99
    pose = plane.wiper_pose(10.0, -60.0, 0.002)
    assert np.allclose(pose[:3, 2], -plane.normal)                    # the wiper's z into the plane
    assert plane.to_plane_mm(pose[:3, 3]) == pytest.approx(np.array([[10.0, -60.0]]))
    assert (pose[:3, 3] - plane.point(10.0, -60.0)) @ plane.normal == pytest.approx(-0.002)


def test_back_projection_inverts_the_projection():
    from wiper_sim.geometry import CameraIntrinsics
    from wiper_sim.robot.interfaces import Frame

    stage = np.eye(4)
    plane = EstimatedPlane.from_normal(stage, [0.98, 0.1, 0.17])
    cam = plane.facing_pose(5.0, -60.0, 0.27)
    frame = Frame(np.zeros((360, 640, 3), np.uint8), 0.0, cam, CameraIntrinsics.from_fovy(640, 360, 43.3))
    pts = np.array([[-70.0, -65.0], [70.0, -50.0], [0.0, -60.0]])
    assert plane.back_project(plane.project_to_image(pts, frame), frame) == pytest.approx(pts, abs=1e-6)


def test_plan_lines_splits_far_apart_blobs_and_covers_each_with_the_pad():
    pts = np.array([[-60.0, -60.0], [-55.0, -62.0], [40.0, -58.0], [50.0, -61.0]])
    lines = plan_lines(pts, pad_length_mm=40.0, pad_width_mm=60.0, plate_half_mm=150.0)
    assert len(lines) == 2
    (a0, b0, y0), (a1, b1, y1) = sorted(lines)
    assert a0 <= -80.0 and b0 >= -35.0 and a1 <= 20.0 and b1 >= 70.0
    assert -62.0 <= y0 <= -60.0 and -61.0 <= y1 <= -58.0
    assert plan_lines(np.zeros((0, 2)), 40.0, 60.0, 150.0) == []


def test_sawtooth_std_ignores_the_drift_and_sees_the_teeth():
    t = np.arange(0.0, 2.0, 0.002)
    steady = np.where((t > 0.1) & (t < 1.9), 1, -1)
    ramp = 2.0 + 3.0 * t  # a plane tilted against the line: a slow drift, no sawtooth
    assert sawtooth_std_n(ramp, t, steady) == pytest.approx(0.0, abs=1e-9)
    teeth = ramp + 1.2 * ((t / 0.05) % 1.0)  # 20 Hz teeth of 1.2 N: std 1.2 / sqrt(12)
    assert sawtooth_std_n(teeth, t, steady) == pytest.approx(1.2 / np.sqrt(12), rel=0.05)
    assert sawtooth_std_n(ramp, t, np.full(t.size, -1)) is None
