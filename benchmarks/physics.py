"""Physics and rendering speed of the whole cell.

    python benchmarks/physics.py --json

physics_rtf: simulated seconds per wall second of the full cell (arm, gripper, stage, plate, with the arm's
  sensing hook and IK servo at the control rate), one core, no rendering, the nozzle sweeping 100 mm lines
  at 50 mm/s in front of the plate.
render_ms_fast_720p / render_ms_quality_720p: median ms per 1280x720 gripper-camera frame, decals uploaded.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np


def _machine() -> dict:
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "python": sys.version.split()[0]}


def physics_rtf(sim_seconds: float = 5.0) -> float:
    from wiper_sim.config import load_scenario
    from wiper_sim.sim.arm import SimArm
    from wiper_sim.sim.world import SimWorld
    from wiper_sim.trial.poses import spray_start_pose
    from wiper_sim.robot.motion import Line, follow

    scenario = load_scenario()
    world = SimWorld(scenario)
    arm = SimArm(world)
    start = spray_start_pose(world.cell.world_T_stage, 0.1)
    arm.reset_to(arm.solve_ik(start, "nozzle"))
    goal = start.copy()
    goal[:3, 3] += world.cell.world_T_stage[:3, 1] * 0.1
    t0 = time.perf_counter()
    sim0 = world.time
    while world.time - sim0 < sim_seconds:
        follow(arm, Line(start, goal, 0.05, "nozzle"), world.scenario.physics.control_rate_hz)
        follow(arm, Line(goal, start, 0.05, "nozzle"), world.scenario.physics.control_rate_hz)
    return (world.time - sim0) / (time.perf_counter() - t0)


def render_ms(profile: str, frames: int = 15) -> float:
    from wiper_sim.config import load_scenario
    from wiper_sim.sim.backend import SimBackend
    from wiper_sim.trial.poses import spray_start_pose

    scenario = load_scenario(None, [f"render.profile={profile}", "camera.noise_std=0", "camera.motion_blur=false"])
    backend = SimBackend(scenario)
    arm = backend.arm
    arm.reset_to(arm.solve_ik(spray_start_pose(backend.world.cell.world_T_stage, 0.1), "nozzle"))
    renderer = backend.camera.renderer
    times = []
    for i in range(frames + 2):
        backend.world.decals.touch("mist_decal")
        t0 = time.perf_counter()
        renderer.render(backend.camera.camera_id)
        times.append(time.perf_counter() - t0)
    backend.close()
    return float(np.median(times[2:]) * 1000.0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--sim-seconds", type=float, default=5.0)
    args = parser.parse_args()
    result = {
        "command": " ".join(["python", *sys.argv]),
        "machine": _machine(),
        "physics_rtf": round(physics_rtf(args.sim_seconds), 2),
        "render_ms_fast_720p": round(render_ms("fast"), 1),
        "render_ms_quality_720p": round(render_ms("quality", frames=5), 1),
        "targets": {"physics_rtf": ">= 10", "render_ms_fast_720p": "<= 80"},
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
