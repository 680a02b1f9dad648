"""The dry run: a trial's motions (approach, reference scan, spray, scan) planned against stand-in devices that
move nothing, written as plan.json and plan.png (docs/hardware.md)."""

from __future__ import annotations

import json
from pathlib import Path

from wiper_sim.hardware.cell import CellConfig
from wiper_sim.hardware.dry_run import dry_run_devices
from wiper_sim.hardware.safety import SafetyLimits
from wiper_sim.robot.layout import world_T_stage_for
from wiper_sim.trial.active_vapor import run_active_vapor


class _PlanComplete(Exception):
    """Raised from the progress callback when the trial reaches perception."""


def dry_run_plan(scenario, out_dir, config_path=None, *, overwrite: bool = False) -> dict:
    """Plan the trial's motions (approach, reference scan, spray, scan) on DryRunArm, stop before perception, and
    write out_dir/plan.json (set-points, phases, humidifier and camera events, status) and out_dir/plan.png.

    Nothing moves and no device is opened. A set-point the safety limits refuse ends the plan there, with the
    reason in "status". Refuses to replace existing files unless `overwrite` (FileExistsError)."""
    out = Path(out_dir)
    json_path, png_path = out / "plan.json", out / "plan.png"
    for path in (json_path, png_path):
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} exists; choose another folder or overwrite")
    config = CellConfig.load(config_path) if config_path is not None else None
    devices, arm = dry_run_devices(config, scenario)
    phases: list[dict] = []

    def progress(phase: str, fraction: float) -> None:
        if not phases or phases[-1]["phase"] != phase:
            phases.append({"phase": phase, "t_s": devices.clock.now(), "setpoint_index": len(arm.setpoints)})
        if phase == "estimate":
            raise _PlanComplete()

    devices.progress = progress
    world_T_stage = (config.stage_for(scenario) if config is not None else world_T_stage_for(scenario))
    status = "incomplete"
    try:
        run_active_vapor(devices, scenario, world_T_stage)
    except _PlanComplete:
        status = ("ok: planned approach, reference scan, spray and scan; stopped before perception "
                  "(a dry run has no images to estimate the normal from, so the wiping phase is not planned)")
    except Exception as exc:  # a refused set-point or an impossible plan: say so, keep what was planned
        status = f"refused: {type(exc).__name__}: {exc}"
    plan = {"scenario": scenario.name, "seed": scenario.seed, "status": status, "world_T_stage": world_T_stage.tolist(),
            "limits": {"workspace_min_m": list(config.limits.workspace_min_m if config else SafetyLimits().workspace_min_m),
                       "workspace_max_m": list(config.limits.workspace_max_m if config else SafetyLimits().workspace_max_m)},
            "phases": phases, "n_setpoints": len(arm.setpoints), "duration_s": devices.clock.now(),
            "humidifier": devices.humidifier.events, "camera": devices.camera.events, **arm.to_dict()}
    out.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(plan, indent=1))
    if arm.setpoints:
        arm.plot_png(png_path, title=f"dry run of {scenario.name}: planned TCP set-points ({status.split(':')[0]})")
    return {"status": status, "plan_json": str(json_path), "plan_png": str(png_path) if arm.setpoints else None,
            "n_setpoints": len(arm.setpoints), "duration_s": plan["duration_s"], "phases": phases}

