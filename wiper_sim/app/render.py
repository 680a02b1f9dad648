"""Pictures of a scenario's cell before any trial: the gripper camera at the spray pose, and the overview."""

from __future__ import annotations

from pathlib import Path

from wiper_sim.config import Scenario
from wiper_sim.report.pictures import save_png
from wiper_sim.sim.backend import SimBackend
from wiper_sim.trial.poses import spray_start_pose


def render_views(scenario: Scenario, out: Path) -> list[Path]:
    """The gripper camera's view from the spray pose, and the overview camera's view of the cell."""
    backend = SimBackend(scenario)
    try:
        arm = backend.arm
        target = spray_start_pose(backend.world.cell.world_T_stage, scenario.spray.distance_mm / 1000.0)
        arm.reset_to(arm.solve_ik(target, "nozzle"))
        backend.clock.wait(0.1)
        gripper = backend.camera.frame().image
        overview = backend.render_overview(scenario.camera.width, scenario.camera.height)
        return [save_png(Path(out) / "gripper_camera.png", gripper), save_png(Path(out) / "overview.png", overview)]
    finally:
        backend.close()
