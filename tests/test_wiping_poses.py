"""The wiping phase's poses over the stage's wide sweep (issue #13, part 5) and the closed loop's plane from contact
(part 6): the scoring view planned on the estimated plane, refusals before anything moves, the probe plane fit.

The fake-arm tests are pure (no MuJoCo); the twin tests use a small camera (640x360) and one round trip.
"""

from __future__ import annotations

import numpy as np
import pytest

from wiper_sim.config import load_scenario
from wiper_sim.geometry import CameraIntrinsics, angle_between_deg, make_pose, rot_z
from wiper_sim.robot.devices import Devices
from wiper_sim.trial.active_vapor import TrialRefused
from wiper_sim.trial.poses import (EstimatedPlane, plane_normal_through, probe_points_mm, scoring_views,
                                   stain_corners_mm, stain_line)
from wiper_sim.trial.wiping import WipingRefused, run_wiping

SMALL = ["camera.width=640", "camera.height=360"]
WORLD_T_STAGE = make_pose(rot_z(np.pi), (0.9, 0.0, 0.4))  # as robot/layout.py: x toward the robot, z up


class FakeArm:
    """Records every motion; `solve_ik` refuses the poses `refuse(pose, tcp)` names and gives A6 = `wrist(pose)`."""

    def __init__(self, refuse=lambda pose, tcp: False, wrist=lambda pose: 0.5):
        self.refuse, self.wrist, self.moves = refuse, wrist, []

    def solve_ik(self, world_T_tcp, tcp="flange", q_init=None):
        if self.refuse(world_T_tcp, tcp):
            raise RuntimeError(f"no IK solution for tcp {tcp!r} at {np.round(world_T_tcp[:3, 3], 3)} m")
        return np.array([0.0, 0.0, 0.0, -1.5, 0.0, self.wrist(world_T_tcp), 0.0])

    def servo(self, world_T_tcp, duration_s, tcp="flange"):
        self.moves.append((tcp, world_T_tcp))

    def tool_pose(self, tcp="flange"):
        return np.eye(4)

    def joint_positions(self):
        return np.array([0.0, 0.0, 0.0, -1.5, 0.0, 0.5, 0.0])

    def set_control_mode(self, *args, **kwargs):
        self.moves.append(("mode", args))


class FakeCamera:
    intrinsics = CameraIntrinsics.from_fovy(640, 360, 43.3)


class FakeClock:
    def now(self):
        return 0.0


def _devices(arm):
    return Devices(arm, None, FakeCamera(), FakeClock())


def _plane(azimuth_deg=0.0, elevation_deg=0.0):
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    normal = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return EstimatedPlane.from_normal(WORLD_T_STAGE, normal), normal


def test_the_scoring_view_is_square_to_the_estimated_plane_and_aimed_at_the_stain_where_the_arm_reaches_it():
    scenario = load_scenario(None, SMALL)
    for az, el in ((0, 0), (40, -20), (-40, 20)):
        plane, _ = _plane(az, el)
        pose, view = next(scoring_views(plane, scenario, FakeArm(), FakeCamera.intrinsics, []))
        assert view == {"up_deg": 0.0, "side_deg": 0.0, "distance_mm": 270.0}
        assert np.allclose(pose[:3, 2], -plane.normal)  # looking into the plane
        stain = plane.point(scenario.ink.centre_x_mm, scenario.ink.centre_y_mm)
        assert np.allclose(pose[:3, 3] + 0.27 * pose[:3, 2], stain)  # on the stain's centre


def test_an_unreachable_square_view_gives_way_to_the_smallest_turn_that_keeps_the_stain_in_the_image():
    scenario = load_scenario(None, SMALL)
    plane, _ = _plane(0, -20)
    square = lambda pose, tcp: tcp == "camera" and np.allclose(pose[:3, 2], -plane.normal, atol=1e-6)
    refused = []
    pose, view = next(scoring_views(plane, scenario, FakeArm(square), FakeCamera.intrinsics, refused))
    # Square from every distance refused (270, 243, 216, 310 mm), then the first 10-degree turn, at 270 mm.
    assert abs(view["up_deg"]) == 10.0 and view["side_deg"] == 0.0 and view["distance_mm"] == 270.0
    assert len(refused) == 3 and all("no IK solution" in r for r in refused)
    # The stain still projects inside the image from the turned view.
    corners = np.array([plane.point(x, y) for x, y in stain_corners_mm(scenario, 0.0)])
    cam = (np.linalg.inv(pose) @ np.column_stack([corners, np.ones(4)]).T).T[:, :3]
    px = FakeCamera.intrinsics.project(cam)
    assert np.all(px >= 0) and np.all(px <= [639, 359])


def test_a_view_at_the_wrist_singularity_gives_way_to_a_closer_square_one():
    scenario = load_scenario(None, SMALL)
    plane, _ = _plane(0, 0)
    stain = plane.point(scenario.ink.centre_x_mm, scenario.ink.centre_y_mm)
    far = lambda pose: 0.05 if np.linalg.norm(pose[:3, 3] - stain) > 0.26 else 0.4  # A6 of 3 deg at 270 mm
    refused = []
    _, view = next(scoring_views(plane, scenario, FakeArm(wrist=far), FakeCamera.intrinsics, refused))
    assert view == {"up_deg": 0.0, "side_deg": 0.0, "distance_mm": 243.0}
    assert "wrist singularity" in refused[0]


def test_a_stroke_out_of_reach_is_refused_before_the_arm_moves_with_the_reason():
    scenario = load_scenario(None, SMALL)
    _, normal = _plane(0, -20)
    arm = FakeArm(lambda pose, tcp: tcp == "wiper")
    with pytest.raises(WipingRefused, match="stroke along the stain is out of reach.*no IK solution") as exc:
        run_wiping(_devices(arm), scenario, WORLD_T_STAGE, normal)
    assert isinstance(exc.value, TrialRefused)  # run.py records it as "refused: ..."
    assert arm.moves == []


def test_a_stroke_the_arm_reaches_only_with_the_pad_half_turned_is_not_refused():
    """The symmetric pad wipes alike turned by π about its axis (trial/wrist.py): the reach check before the phase
    moves accepts a line either roll reaches, and refuses one neither does, with roll 0's reason."""
    from wiper_sim.trial.wiping import _Wiper
    from wiper_sim.trial.wrist import WIPER_ROLLS_RAD

    scenario = load_scenario(None, SMALL)
    plane, normal = _plane(-20, -20)
    line = stain_line(scenario)
    x_plane = plane.world_T_plane[:3, 0]
    roll_0_only_refused = FakeArm(lambda pose, tcp: tcp == "wiper" and float(pose[:3, 0] @ x_plane) > 0)
    wiper = _Wiper(_devices(roll_0_only_refused), scenario, plane, None)
    assert wiper.reach_lines([line])[0] == []  # the phase's roll (0) alone misses it
    assert wiper.reach_lines([line], WIPER_ROLLS_RAD) == ([line], [])
    nowhere = _Wiper(_devices(FakeArm(lambda pose, tcp: tcp == "wiper")), scenario, plane, None)
    ok, refused = nowhere.reach_lines([line], WIPER_ROLLS_RAD)
    assert ok == [] and "no IK solution for tcp 'wiper'" in refused[0]


def test_a_half_turn_in_contact_mode_is_made_in_joint_impedance_and_contact_mode_comes_back():
    """The closed loop turns the pad back for each look while in Cartesian impedance, where nothing holds the
    wrist's null space: the turn itself goes in joint impedance."""
    from wiper_sim.robot.interfaces import ControlMode
    from wiper_sim.trial.wiping import _Wiper
    from wiper_sim.trial.wrist import WristTurn

    arm = FakeArm()
    wiper = _Wiper(_devices(arm), load_scenario(None, SMALL), _plane(-40, 20)[0], None)
    wiper.wrist = WristTurn(np.pi, quarter_rad=np.pi / 2, turned=True)
    wiper.contact_mode(True)
    wiper.turn_wrist(0.0, -60.0, turned=False)
    modes = [m[1][0] for m in arm.moves if m[0] == "mode"]
    assert modes == [ControlMode.CARTESIAN_IMPEDANCE, ControlMode.JOINT_IMPEDANCE, ControlMode.CARTESIAN_IMPEDANCE]
    first_servo = next(i for i, m in enumerate(arm.moves) if m[0] == "wiper")
    assert arm.moves[first_servo - 1] == ("mode", (ControlMode.JOINT_IMPEDANCE,))  # the turn is in joint mode
    assert arm.moves[-1][0] == "mode" and not wiper.wrist.turned
    arm.moves.clear()
    wiper.turn_wrist(0.0, -60.0, turned=False)  # already unturned: no move, no mode change
    assert arm.moves == []


def test_a_joint_move_needs_a_planner_and_joint_set_points_keeps_off_the_wrist_singularity_and_contact_mode():
    from wiper_sim.robot.interfaces import ControlMode
    from wiper_sim.trial.wiping import _Wiper

    scenario = load_scenario(None, SMALL)
    plane = _plane(-40, 0)[0]
    view = plane.facing_pose(0.0, -60.0, 0.27)
    q_start = np.array([0.0, 0.3, 0.0, -1.5, 0.0, -0.5, 0.0])
    lines_only = _Wiper(_devices(FakeArm()), scenario, plane, None)
    assert not lines_only.can_travel() and lines_only.travel_goal(view, "camera", q_start) is None
    assert not lines_only.reach_by_joints(view, {}, q_start)  # FakeArm takes no joint set-points

    class JointFakeArm(FakeArm):
        def servo_joints(self, q_rad, duration_s):
            self.moves.append(("joints", np.array(q_rad)))

    arm = JointFakeArm()
    wiper = _Wiper(_devices(arm), scenario, plane, None)
    q_goal = wiper.travel_goal(view, "camera", q_start)
    np.testing.assert_allclose(q_goal, arm.solve_ik(view, "camera"))  # the wrist may flip (A6 -0.5 to +0.5)
    at_singularity = _Wiper(_devices(JointFakeArm(wrist=lambda pose: 0.05)), scenario, plane, None)
    assert at_singularity.travel_goal(view, "camera", q_start) is None  # |A6| under the view's wrist margin
    wiper.contact_mode(True)
    arm.moves.clear()
    wiper.travel_to_joints(q_goal)
    kinds = [m[0] for m in arm.moves]
    assert kinds[0] == "mode" and arm.moves[0][1][0] == ControlMode.JOINT_IMPEDANCE
    assert kinds[-1] == "mode" and arm.moves[-1][1][0] == ControlMode.CARTESIAN_IMPEDANCE
    np.testing.assert_allclose([m[1] for m in arm.moves if m[0] == "joints"][-1], q_goal)  # ends on the goal
    nowhere = _Wiper(_devices(JointFakeArm(lambda pose, tcp: True)), scenario, plane, None)
    assert nowhere.travel_goal(view, "camera", q_start) is None  # no IK solution


def test_no_reachable_scoring_view_is_refused_before_the_arm_moves():
    scenario = load_scenario(None, SMALL)
    _, normal = _plane(40, 20)
    arm = FakeArm(lambda pose, tcp: tcp == "camera")
    with pytest.raises(WipingRefused, match="no scoring view .* reachable: up 0 deg, side 0 deg, 270 mm"):
        run_wiping(_devices(arm), scenario, WORLD_T_STAGE, normal)
    assert arm.moves == []


def test_the_plane_through_three_contacts_is_the_plane_and_collinear_contacts_are_refused():
    plane, normal = _plane(12.0, -7.0)
    points = np.array([plane.point(x, y, 0.003) for x, y in ((-60, -90), (60, -90), (0, -30))])
    assert angle_between_deg(plane_normal_through(points, WORLD_T_STAGE), normal) < 1e-6
    with pytest.raises(ValueError, match="collinear"):
        plane_normal_through(np.array([plane.point(x, -60) for x in (-60, 0, 60)]), WORLD_T_STAGE)
    scenario = load_scenario(None, SMALL)
    probes = np.array(probe_points_mm(scenario))
    half = scenario.plate.size_mm / 2
    assert np.all(np.abs(probes[:, 0]) <= half - scenario.wipe.pad_length_mm / 2)
    assert np.all(np.abs(probes[:, 1]) <= half - scenario.wipe.pad_width_mm / 2)
    assert np.ptp(probes[:, 1]) == pytest.approx(60.0)


# ---------------------------------------------------------------------------------------------- on the twin


def _wipe_on_twin(mode, error_deg, overrides):
    from wiper_sim.sim.backend import SimBackend
    from wiper_sim.trial.run import turned_normal

    scenario = load_scenario(None, SMALL + ["seed=1", f"wipe.mode={mode}", "wipe.round_trips=1", *overrides])
    backend = SimBackend(scenario)
    try:
        devices = Devices(backend.arm, backend.humidifier, backend.camera, backend.clock)
        true_normal = backend.truth.normal_stage()
        normal = turned_normal(true_normal, error_deg, np.random.default_rng(1 + 7919))
        result = run_wiping(devices, scenario, backend.world.cell.world_T_stage, normal, backend.truth)
    finally:
        backend.close()
    return result.record(), true_normal


@pytest.mark.parametrize("pose", [
    ("glass", 0, -20),
    # With the plane frame's roll the stroke turned A7 onto its axis limit (-174.5 of ±175 deg at t = 11.1 s, seed 1),
    # where an iiwa stops (robot/joint_limits.py); the phase now wipes with the pad half turned (trial/wrist.py).
    ("mirror", -40, 20),
])
def test_the_wide_sweeps_corners_wipe(pose):
    """glass at elevation -20 deg failed before the view was planned (the square view is out of the iiwa's reach:
    the camera stopped 120 mm short and saw the stain on the image's bottom edge)."""
    material, az, el = pose
    rec, _ = _wipe_on_twin("regulated", 0.0, [f"plate.material={material}", f"plate.azimuth_deg={az}",
                                              f"plate.elevation_deg={el}"])
    assert rec["n_initial_px"] > 1000 and rec["alpha_pct"] > 10.0, rec
    assert rec["force_in_band_frac_true"] > 0.85 and not rec["safety_stop"], rec
    assert set(rec["scoring_view"]) == {"up_deg", "side_deg", "distance_mm", "travel"}
    assert rec["scoring_view"]["travel"] == "straight line"
    assert rec["wiper_roll_deg"] == (180.0 if (az, el) == (-40, 20) else 0.0), rec  # the half turn only where needed


def test_the_closed_loop_measures_the_plane_from_contact_to_a_fraction_of_a_degree():
    """Wiping along a normal 10 deg off, the closed loop's touch probes find the plate within 0.5 deg (the truth
    scores it here; the trial sees only its reported tool pose and force estimate)."""
    rec, true_normal = _wipe_on_twin("closed_loop", 10.0, ["plate.material=glass", "wipe.stroke_budget=2"])
    errors = [angle_between_deg(np.asarray(n), true_normal) for n in rec["normal_reestimates_stage"]]
    assert len(errors) == 2 and errors[-1] < 0.5, errors
    assert rec["force_in_band_frac_true"] > 0.95, rec


def test_a_normal_far_off_is_felt_for_by_touch_before_the_strokes():
    """The trial's fallback to the paper's estimate (~15-30 deg off on the twin at wide poses) wipes along the plane
    through three touches (run_wiping's probe_plane, as the closed loop does). Measured (glass, seed 1, 640x360, one
    round trip, regulated): normal 22 deg off, the true force in the band 13 % of the time without the touches
    (max 10.4 N), 100 % with them (max 5.5 N); 30 deg off: 9 % / 100 %."""
    from wiper_sim.sim.backend import SimBackend
    from wiper_sim.trial.run import turned_normal

    scenario = load_scenario(None, SMALL + ["seed=1", "plate.material=glass", "wipe.round_trips=1",
                                            "wipe.normal_error_deg=22"])
    records = {}
    for probe in (False, True):
        backend = SimBackend(scenario)
        try:
            devices = Devices(backend.arm, backend.humidifier, backend.camera, backend.clock)
            normal = turned_normal(backend.truth.normal_stage(), 22.0, np.random.default_rng(1 + 7919))
            records[probe] = run_wiping(devices, scenario, backend.world.cell.world_T_stage, normal, backend.truth,
                                        probe_plane=probe).record()
        finally:
            backend.close()
    assert records[False]["force_in_band_frac_true"] < 0.5 and not records[False]["normal_reestimates_stage"]
    touched = records[True]
    assert touched["force_in_band_frac_true"] > 0.95 and touched["force_max_true_n"] < 8.0, touched
    assert len(touched["normal_reestimates_stage"]) == 2 and touched["alpha_pct"] > 20.0


def test_touch_probes_clear_a_plate_far_off_the_estimate_and_iterate_to_it():
    """33 deg off (the paper's estimate at glass az -40, el +10 on the twin): the probes start far enough out and
    travel far enough past the estimate (wipe.probe_clearance_tilt_deg) and go on touching until a round turns the
    plane by at most 1 deg. With no clearance, a probe point where the plate lies in front of the estimated plane
    drives the pad into it on the way to the bare standoff (force limit), and one where it lies behind is out of
    the approach's travel (no contact)."""
    from wiper_sim.sim.backend import SimBackend
    from wiper_sim.trial.run import turned_normal
    from wiper_sim.trial.wiping import WipingError

    records, true_normal = {}, None
    for tilt in (0.0, 35.0):
        scenario = load_scenario(None, SMALL + ["seed=1", "plate.material=glass", "wipe.round_trips=1",
                                                f"wipe.probe_clearance_tilt_deg={tilt}"])
        backend = SimBackend(scenario)
        try:
            devices = Devices(backend.arm, backend.humidifier, backend.camera, backend.clock)
            true_normal = backend.truth.normal_stage()
            normal = turned_normal(true_normal, 33.0, np.random.default_rng(1 + 7919))
            try:
                records[tilt] = run_wiping(devices, scenario, backend.world.cell.world_T_stage, normal,
                                           backend.truth, probe_plane=True).record()
            except WipingError as exc:
                records[tilt] = {"error": str(exc)}
        finally:
            backend.close()
    bare = records[0.0]
    assert ("no contact" in bare.get("error", "") or
            bare.get("safety_stop") and "during approach" in bare["safety_reason"]), bare
    cleared = records[35.0]
    assert not cleared["safety_stop"] and cleared["force_in_band_frac_true"] > 0.95, cleared
    errors = [angle_between_deg(np.asarray(n), true_normal) for n in cleared["normal_reestimates_stage"]]
    assert 2 <= len(errors) <= 4 and errors[-1] < 1.0, errors  # from 33 deg off (measured: 0.18 deg)
