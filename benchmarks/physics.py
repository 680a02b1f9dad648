"""Physics and rendering speed of the whole cell.

    python benchmarks/physics.py --json

physics_rtf: simulated seconds per wall second of the full cell (arm, gripper, stage, plate, with the arm's
  sensing hook and IK servo at the control rate), one core, no rendering, the nozzle sweeping 100 mm lines
  at 50 mm/s in front of the plate.
replay_step_rtf: the same motion replayed with bare mj_step (its actuator commands, tick by tick, from the same
  start state; replay_matches: it ends in the same state bit for bit): physics_rtf with no Python around the step.
kernel_load_s: loading the compiled per-step code (sim/step_kernels.py, sim/native_steps.py) in this process, before
  the clock starts (~1 s from numba's cache; its first run on a machine compiles, a few seconds more); every trial's
  process pays it.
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
    return physics_and_replay_rtf(sim_seconds)["physics_rtf"]


def physics_and_replay_rtf(sim_seconds: float = 5.0) -> dict:
    """physics_rtf, and replay_step_rtf: the same motion again with bare mj_step alone, from the same start state
    with the same actuator commands tick by tick (what the physics costs without the Python around it: the
    bound physics_rtf can approach). `replay_matches`: the replay ended in the same state, bit for bit."""
    import mujoco

    from wiper_sim.config import load_scenario
    from wiper_sim.sim.arm import SimArm
    from wiper_sim.sim.world import SimWorld
    from wiper_sim.trial.poses import spray_start_pose
    from wiper_sim.robot.motion import Line, follow
    from wiper_sim.sim import native_steps, step_kernels

    # Once a process (a trial pays it too): reported, not timed below.
    kernel_load_s = step_kernels.warm_up() + native_steps.warm_up()
    scenario = load_scenario()
    world = SimWorld(scenario)
    arm = SimArm(world)
    start = spray_start_pose(world.cell.world_T_stage, 0.1)
    arm.reset_to(arm.solve_ik(start, "nozzle"))
    goal = start.copy()
    goal[:3, 3] += world.cell.world_T_stage[:3, 1] * 0.1
    model, data = world.model, world.data
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    start_state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, start_state, spec)
    commands = []  # the actuator commands each tick's steps ran with (the hooks set them after a tick)
    plain_tick = world.tick

    def recorded_tick():
        if world.step_torque_law is not None:
            raise RuntimeError("physics benchmark: a per-step torque law cannot be replayed tick by tick")
        commands.append(data.ctrl.copy())
        plain_tick()

    world.tick = recorded_tick
    t0 = time.perf_counter()
    sim0 = world.time
    while world.time - sim0 < sim_seconds:
        follow(arm, Line(start, goal, 0.05, "nozzle"), world.scenario.physics.control_rate_hz)
        follow(arm, Line(goal, start, 0.05, "nozzle"), world.scenario.physics.control_rate_hz)
    physics_wall = time.perf_counter() - t0
    sim = world.time - sim0
    end_state = np.empty_like(start_state)
    mujoco.mj_getState(model, data, end_state, spec)
    mujoco.mj_setState(model, data, start_state, spec)
    mujoco.mj_forward(model, data)
    steps = world.steps_per_tick
    t0 = time.perf_counter()
    for ctrl in commands:
        data.ctrl[:] = ctrl
        mujoco.mj_step(model, data, nstep=steps)
    replay_wall = time.perf_counter() - t0
    replayed = np.empty_like(start_state)
    mujoco.mj_getState(model, data, replayed, spec)
    return {"physics_rtf": sim / physics_wall, "replay_step_rtf": sim / replay_wall,
            "replay_matches": bool(np.array_equal(replayed, end_state)), "kernel_load_s": kernel_load_s}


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
        **{key: round(value, 2) if isinstance(value, float) else value
           for key, value in physics_and_replay_rtf(args.sim_seconds).items()},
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
