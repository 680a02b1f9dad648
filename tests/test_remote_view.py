"""A view rendered in a process of its own (sim/remote_view.py): the same pixels as the view rendered here, the
decals as this process draws them, and a clear error when that process is gone."""

import numpy as np
import pytest

from wiper_sim.config import load_scenario
from wiper_sim.geometry import make_pose
from wiper_sim.sim.backend import SimBackend
from wiper_sim.sim.camera import SimRenderer
from wiper_sim.sim.remote_view import RemoteView, RemoteViewError
from wiper_sim.trial.poses import spray_start_pose


@pytest.fixture(scope="module")
def twin():
    scenario = load_scenario(None, ["camera.width=160", "camera.height=90", "reality.profile=realistic",
                                    "reality.webcam=ideal"])
    backend = SimBackend(scenario)
    arm = backend.arm
    arm.reset_to(arm.solve_ik(spray_start_pose(backend.world.cell.world_T_stage, 0.1), "nozzle"))
    yield backend
    backend.close()


@pytest.mark.parametrize("reflection", [True, False])
def test_a_remote_view_gives_the_pixels_of_the_same_view_rendered_here(twin, reflection):
    world = twin.world
    here = SimRenderer(world, 320, 180)
    here.reflection = reflection
    there = RemoteView(world, 320, 180, reflection=reflection)
    try:
        for camera in ("overview_camera", "gripper_camera"):
            assert np.array_equal(there.render(camera), here.render(camera)), camera
            assert there.culled == here.culled, camera  # the same decals left out
        # the arm moves (stepped: the poses drawn are those of the last step's start) and the mist goes on the
        # plate: the poses and a changed, view-shaded decal travel
        twin.arm.servo(spray_start_pose(world.cell.world_T_stage, 0.16), 0.04, "nozzle")
        twin.mist_layer.deposit(make_pose(np.diag([1.0, -1.0, -1.0]), (0.0, 0.0, 0.1)), 0.5, 1.0, False)
        world.tick()
        assert np.abs(world.data.qvel).max() > 1e-3  # caught moving
        assert world.decals.view_matters("mist_decal")
        for camera in ("gripper_camera", "overview_camera"):
            image = there.render(camera)
            assert np.array_equal(image, here.render(camera)), camera
            assert there.culled == here.culled, camera  # the same decals left out
        assert image.shape == (180, 320, 3) and image.mean() > 5.0
    finally:
        there.close()
        here.close()


def test_a_remote_view_leaves_out_the_decals_that_cannot_show_as_a_renderer_here_does():
    backend = SimBackend(load_scenario(None, ["camera.width=160", "camera.height=90"]), with_ink=False)
    here, there = SimRenderer(backend.world, 160, 90), RemoteView(backend.world, 160, 90)
    try:
        image = there.render("gripper_camera")
        assert np.array_equal(image, here.render("gripper_camera"))
        assert there.culled == here.culled == ["mist_decal"]  # a dry film: no texel shows
    finally:
        there.close()
        here.close()
        backend.close()


def test_a_remote_view_whose_process_died_says_so(twin):
    view = RemoteView(twin.world, 64, 36)
    try:
        view._proc.kill()
        view._proc.join(10.0)
        with pytest.raises(RemoteViewError, match="render process ended"):
            view.render("overview_camera")
    finally:
        view.close()
    assert not view._model_path.exists()  # its model file is removed


def test_a_view_closed_with_a_frame_in_flight_takes_it_and_ends_its_process(twin):
    # 640x360: more than a pipe holds, so the process is still sending the image when the view closes
    view = RemoteView(twin.world, 640, 360)
    view.request("gripper_camera")
    view.close()
    assert view._proc.exitcode == 0  # it stopped when asked, rather than being killed


def test_one_frame_at_a_time(twin):
    view = RemoteView(twin.world, 64, 36)
    try:
        with pytest.raises(RemoteViewError, match="no frame was requested"):
            view.result()
        view.request("overview_camera")
        with pytest.raises(RemoteViewError, match="still pending"):
            view.request("overview_camera")
        assert view.result().shape == (36, 64, 3)
    finally:
        view.close()


def test_a_script_without_a_main_guard_is_told_what_to_change(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = tmp_path / "film.py"
    script.write_text("from wiper_sim.config import load_scenario\n"
                      "from wiper_sim.sim.world import SimWorld\n"
                      "from wiper_sim.sim.remote_view import RemoteView\n"
                      "RemoteView(SimWorld(load_scenario(None)), 64, 36).close()\n")
    repo = Path(__file__).resolve().parents[1]
    run = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                         env={**__import__("os").environ, "PYTHONPATH": str(repo)})
    assert run.returncode != 0
    assert 'if __name__ == "__main__":' in run.stderr.splitlines()[-1]
