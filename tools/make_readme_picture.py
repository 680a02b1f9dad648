"""Render docs/images/twin.png: the cell from the overview camera, and the gripper camera's view of a freshly
sprayed cross on the mirror (quality profile). Run: python tools/make_readme_picture.py"""

import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from wiper_sim.config import load_scenario
from wiper_sim.report.pictures import save_png
from wiper_sim.robot.motion import cross_spray_path
from wiper_sim.sim.backend import SimBackend
from wiper_sim.sim.mist import spray_path
from wiper_sim.trial.poses import spray_start_pose


def main(out: str = "docs/images/twin.png") -> int:
    scenario = load_scenario(None, ["render.profile=quality", "plate.azimuth_deg=15", "camera.motion_blur=false"])
    backend = SimBackend(scenario)
    try:
        arm = backend.arm
        start = spray_start_pose(backend.world.cell.world_T_stage, 0.1)
        arm.reset_to(arm.solve_ik(start, "nozzle"))
        path = cross_spray_path(start, 0.05, scenario.spray.one_way_time_s, scenario.spray.reciprocations)
        spray_path(backend.mist, path, backend.world.world_T_plate(), dt_s=0.01)
        backend.mist_layer._wet = True
        backend.world.decals.touch("mist_decal")
        gripper = backend.camera.frame().image
        overview = backend.render_overview(1280, 720)
        save_png(Path(out), np.hstack([overview, gripper])[::2, ::2])
    finally:
        backend.close()
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
