"""Trial videos (report/video.py): the mp4 has the profile's frame size and one frame per 1/30 s of simulation, in
order, the scan's frames held until their analysis is known; bad video options are refused."""

from types import SimpleNamespace

import numpy as np
import pytest

from wiper_sim.cli import main
from wiper_sim.config import load_scenario
from wiper_sim.report.video import FPS, VIDEO_PROFILES, TrialFilm, video_profile
from wiper_sim.sim.backend import SimBackend


def _read_frames(path):
    import imageio.v2 as imageio

    reader = imageio.get_reader(str(path))
    try:
        return [np.asarray(f) for f in reader]
    finally:
        reader.close()


def _film(tmp_path, profile, phases):
    """Film `phases` ((name, simulated seconds), ...) of a resting arm; returns the film and its frames."""
    backend = SimBackend(load_scenario(None, ["camera.width=160", "camera.height=90"]), with_ink=False)
    try:
        film = TrialFilm(backend, tmp_path / f"{profile}.mp4", profile)
        report = film.wrap_progress(None)
        for phase, seconds in phases:
            report(phase, 0.0)
            backend.world.run_for(seconds)
        path = film.finish(SimpleNamespace(vapor=SimpleNamespace(analyses=[])))
    finally:
        backend.close()
    return film, _read_frames(path)


@pytest.mark.parametrize("profile", ["fast", "quality"])
def test_a_video_is_written_at_the_profiles_frame_size(tmp_path, profile):
    film, frames = _film(tmp_path, profile, [("approach", 0.1), ("scan", 0.1), ("wipe", 0.1)])
    width, height = VIDEO_PROFILES[profile].view_size
    # One frame at the start and one per 1/30 s after (the control tick's rounding may add the last one).
    assert len(frames) == film.frames_written == len(film.ticks)
    assert abs(len(frames) - (1 + 0.3 * FPS)) <= 1
    assert all(f.shape == (height, 2 * width, 3) for f in frames)
    assert [t.t_s for t in film.ticks] == sorted(t.t_s for t in film.ticks)
    assert {t.phase for t in film.ticks} == {"approach", "scan", "wipe"}
    assert frames[0].mean() > 5.0  # something was rendered, not a black frame


def test_unknown_video_profile_is_refused():
    with pytest.raises(ValueError, match="allowed: fast, quality"):
        video_profile("pretty")


def test_video_profile_without_video_exits_2(tmp_path, scenarios_dir, capsys):
    out = tmp_path / "out"
    assert main(["run", str(scenarios_dir / "paper_mirror.yaml"), "--video-profile", "fast", "--out", str(out)]) == 2
    assert "--video" in capsys.readouterr().err
    assert not out.exists()


def _wet_twin(*sets):
    """A twin at the spray's start with forward-scattering mist on the plate (the realistic profile's, g 0.8)."""
    from wiper_sim.geometry import make_pose
    from wiper_sim.trial.poses import spray_start_pose

    scenario = load_scenario(None, ["camera.width=160", "camera.height=90", "reality.profile=realistic",
                                    "reality.webcam=ideal", *sets])
    backend = SimBackend(scenario, with_ink=False)
    arm = backend.arm
    arm.reset_to(arm.solve_ik(spray_start_pose(backend.world.cell.world_T_stage, 0.1), "nozzle"))
    backend.mist_layer.deposit(make_pose(np.diag([1.0, -1.0, -1.0]), (0.0, 0.0, 0.1)), 0.5, 1.0, False)
    backend.world.tick()
    assert backend.world.decals.view_matters("mist_decal")
    return backend


def _count_mist_draws(board):
    views = []
    source = board.sources["mist_decal"]
    board.sources["mist_decal"] = lambda camera_world_m: views.append(np.array(camera_world_m)) or source(
        camera_world_m)
    return views, source


@pytest.mark.parametrize("profile, draws_per_frame", [("fast", 1), ("quality", 2)])
def test_the_fast_profiles_overview_shows_the_mist_as_shaded_for_the_gripper_camera(tmp_path, profile,
                                                                                       draws_per_frame):
    backend = _wet_twin()
    try:
        world = backend.world
        film = TrialFilm(backend, tmp_path / f"{profile}.mp4", profile)
        views, source = _count_mist_draws(world.decals)
        world.run_for(0.1)
        assert len(film.ticks) >= 3
        assert len(views) == draws_per_frame * len(film.ticks)  # the mist changes every tick while it dries
        overview_m = np.array(world.data.cam_xpos[world.model.camera("overview_camera").id])
        at_overview = [np.array_equal(v, overview_m) for v in views]
        # fast: every draw is for the gripper camera and the overview uploads it; quality: each view draws its own
        assert sum(at_overview) == (0 if profile == "fast" else len(film.ticks))
        gripper_m = np.array(world.data.cam_xpos[world.model.camera("gripper_camera").id])
        np.testing.assert_array_equal(views[-1], gripper_m)
        tex = world.cell.decal_textures["mist_decal"]
        in_model = world.model.tex_data[world.model.tex_adr[tex]:][:backend.mist.n ** 2 * 4]
        np.testing.assert_array_equal(in_model, source(gripper_m).reshape(-1))
        film.finish(SimpleNamespace(vapor=SimpleNamespace(analyses=[])))
    finally:
        backend.close()


def test_a_renderer_of_the_same_view_uploads_the_mist_the_other_drew_and_gets_the_same_frame():
    from wiper_sim.sim.camera import SimRenderer

    backend = _wet_twin()
    try:
        world = backend.world
        first, second = SimRenderer(world, 160, 90), SimRenderer(world, 160, 90)
        views, _ = _count_mist_draws(world.decals)
        image = first.render("gripper_camera")
        assert np.array_equal(second.render("gripper_camera"), image) and len(views) == 1
        world.tick()  # the film dries a little: a new texture, drawn once more
        changed = first.render("gripper_camera")
        assert np.array_equal(second.render("gripper_camera"), changed) and len(views) == 2
        # The same renderer drawing it itself gives the same frame as the one that borrowed the other's texture.
        third = SimRenderer(world, 160, 90)
        world.decals._in_model.clear()
        assert np.array_equal(third.render("gripper_camera"), changed) and len(views) == 3
        for r in (first, second, third):
            r.close()
    finally:
        backend.close()


def test_the_fast_profiles_overview_leaves_out_the_mirrors_reflection_and_the_gripper_view_keeps_it(tmp_path):
    backend = SimBackend(load_scenario(None, ["camera.width=160", "camera.height=90"]), with_ink=False)
    try:
        for profile in ("fast", "quality"):
            film = TrialFilm(backend, tmp_path / f"{profile}.mp4", profile)
            assert film.gripper.reflection
            assert film.overview.reflection == (profile == "quality") == VIDEO_PROFILES[profile].overview_reflection
            film.close()
    finally:
        backend.close()
