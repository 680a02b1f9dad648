"""What the gripper camera sees: the cell reflected in the mirror, the wall's picture through the glass."""

import numpy as np
import pytest

from wiper_sim.cli import main
from wiper_sim.config import ScenarioError, load_scenario
from wiper_sim.sim.scene import build_cell
from wiper_sim.sim.backend import SimBackend
from wiper_sim.trial.poses import spray_start_pose


def gripper_view(overrides):
    scenario = load_scenario(None, ["camera.noise_std=0", "camera.width=640", "camera.height=360", *overrides])
    backend = SimBackend(scenario)
    try:
        arm = backend.arm
        arm.reset_to(arm.solve_ik(spray_start_pose(backend.world.cell.world_T_stage, 0.1), "nozzle"))
        return backend.camera.frame().image.astype(float)
    finally:
        backend.close()


def test_mirror_reflects_the_cell():
    mirror = gripper_view(["plate.material=mirror", "plate.mirror_reflectance=0.9"])
    dull = gripper_view(["plate.material=mirror", "plate.mirror_reflectance=0.0"])
    # The reflection of the gripper and the arm changes a large part of the view.
    changed = np.abs(mirror - dull).max(axis=2) > 20
    assert changed.mean() > 0.1


def test_glass_shows_the_walls_picture():
    photo = gripper_view(["plate.material=glass", "background=coffee"])
    plain = gripper_view(["plate.material=glass", "background=none"])
    assert plain.std() < 10.0  # a plain wall through clear glass: nearly uniform
    assert photo.std() > 30.0  # the café photo's texture comes through
    assert np.abs(photo - plain).mean() > 20.0


def test_resolution_beyond_framebuffer_is_refused():
    scenario = load_scenario()
    scenario.camera.width = 2560  # bypasses the loader's range check on purpose
    with pytest.raises(ScenarioError, match="framebuffer"):
        build_cell(scenario)


def test_render_command_writes_both_views(tmp_path, scenarios_dir):
    out = tmp_path / "views"
    assert main(["render", str(scenarios_dir / "paper_glass.yaml"), "--set", "camera.width=320",
                 "--set", "camera.height=180", "--out", str(out)]) == 0
    assert (out / "gripper_camera.png").is_file() and (out / "overview.png").is_file()


def test_render_command_on_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, scenarios_dir):
    out = tmp_path / "views"
    assert main(["render", str(tmp_path / "missing.yaml"), "--out", str(out)]) == 2
    assert "no such scenario file" in capsys.readouterr().err
    assert not out.exists()
    assert main(["render", str(scenarios_dir / "paper_mirror.yaml"), "--set", "plate.azimuth_deg=80", "--out", str(out)]) == 2
    assert not out.exists()
