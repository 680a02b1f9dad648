"""Pictures, tables and videos of trials and sweeps."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wiper_sim.config import Scenario


def save_png(path: Path, image: np.ndarray) -> Path:
    import imageio.v3 as iio

    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, image)
    return path


def render_views(scenario: Scenario, out: Path) -> list[Path]:
    """The gripper camera's view from the spray pose, and the overview camera's view of the cell."""
    from wiper_sim.sim.backend import SimBackend
    from wiper_sim.trial.poses import spray_start_pose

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
