"""Wiping accuracy of the twin against the paper (section IV-B), and the closed loop.

    python benchmarks/wiping.py --json > benchmarks/results/wiping.json

paper: 3 mm glass, the wiping normal = the true normal turned by 5.8° (run.py's `turned_normal`, the paper's
  azimuth RMSE on glass), three round trips, seeds 0-2, camera 1280x720. The estimation phase is skipped:
  `run_wiping` is called directly on a fresh SimBackend. alpha_*_pct are the camera's α (the paper's score from
  the pixel counts), alpha_*_true_pct the ink field's own α. Paper: 52.2 % regulated, 45.2 % unregulated.
  force_in_band_frac / force_max_n: regulated, over the stroke ticks (the pad is meant to be on the plate), from
  the joint-torque estimate; *_true, contact_dropout_frac_true and force_sawtooth_std_n from the pad-plate contacts
  at every physics step, raw (the worst regulated seed).
  Calibration: wipe.press_depth_mm (3.8 mm) is the one constant fitted, on seeds 0-2 only, to the unregulated
  45.2 % (config/schema.py WipeConfig); "paper" reports those seeds as before.
validation: the same protocol on seeds 10-19, which no fit touched (targets 52.2 +- 5 and 45.2 +- 5 %, regulated
  above unregulated).
alpha_vs_error: α (camera) for wiping-normal errors of 0, 2, 4, 6, 8, 10° (seed 0), lists in that order for
  unregulated, regulated (three round trips each) and closed_loop, with the pad tilted against the plate across
  its stroke (the top-level lists) and along it (`by_tilt`, each with the true force's share in the band; a random
  turn axis hides the difference: tilted along the stroke, regulated α holds but the force leaves the band,
  tilted across, α falls); closed_loop first re-estimates the plane from contact (rounds of three touch probes,
  two to four, until a round turns the plane by at most 1°: the plane through the arm's measured wiper
  positions; trial/wiping.py _measure_plane; no truth) and then wipes until the camera's α reaches
  wipe.target_alpha_pct = 95 % or the stroke budget is spent. closed_loop_reestimate_error_deg: that plane's
  error against the truth (scored here, never seen by the trial).
closed_loop: wipe.mode = closed_loop (regulated round trips, then look, plan strokes over what the camera still
  sees, repeat until α >= wipe.target_alpha_pct or wipe.stroke_budget extra strokes):
  - "turned_1deg": run_wiping with the true normal turned by 1° (seed 0);
  - "estimated_normal": the full trial (wiper_sim.app.twin.run_trial, seed 0) wiping along the twin's own
    estimated normal from the Active Vapor phase (its error is reported; that phase is still being tuned).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

SCENARIO = "scenarios/paper_glass.yaml"
KEYS = ("alpha_pct", "alpha_true_pct", "alpha_camera_vs_true_abs_diff_pct", "force_in_band_frac",
        "force_in_band_frac_true", "force_max_n", "force_mean_n", "contact_lost_frac_true", "force_max_true_n",
        "contact_dropout_frac_true", "force_sawtooth_std_n", "strokes",
        "extra_strokes", "safety_stop", "safety_reason", "wipe_sim_time_s")


def _machine() -> dict:
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "python": sys.version.split()[0]}


def _commit() -> str:
    """The checkout's HEAD commit, "unknown" outside a git checkout."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=os.path.dirname(os.path.abspath(__file__))).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _scenario_path() -> str:
    return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), SCENARIO)


TILTS = ("across_stroke", "along_stroke")  # alpha_vs_error's turn axes: how the pad is tilted against the plate


def turned_about_stroke(normal_stage: np.ndarray, error_deg: float, tilt: str) -> np.ndarray:
    """The true normal turned by `error_deg` so that a pad laid on the turned plane is tilted against the plate
    across its stroke (`tilt` = "across_stroke": turned about the stroke's direction, the plate's horizontal) or
    along it ("along_stroke": about the in-plane axis across the stroke)."""
    from wiper_sim.geometry import axis_angle

    stroke = np.cross([0.0, 0.0, 1.0], normal_stage)
    stroke /= np.linalg.norm(stroke)
    axis = stroke if tilt == "across_stroke" else np.cross(normal_stage, stroke)
    return axis_angle(axis, np.deg2rad(error_deg)) @ normal_stage


def wipe_direct(mode: str, seed: int, error_deg: float, overrides=(), extra_keys=(), tilt: str | None = None) -> dict:
    """run_wiping on a fresh backend with the true normal turned by error_deg (about a random axis from the seed,
    or as `tilt` says: turned_about_stroke); the record's main keys (KEYS, then `extra_keys`)."""
    from wiper_sim.config import load_scenario
    from wiper_sim.geometry import angle_between_deg
    from wiper_sim.sim.backend import SimBackend
    from wiper_sim.robot.devices import Devices
    from wiper_sim.trial.run import turned_normal
    from wiper_sim.trial.wiping import run_wiping

    scenario = load_scenario(_scenario_path(), [f"seed={seed}", f"wipe.mode={mode}",
                                                f"wipe.normal_error_deg={error_deg}", *overrides])
    backend = SimBackend(scenario)
    t0 = time.perf_counter()
    try:
        devices = Devices(backend.arm, backend.humidifier, backend.camera, backend.clock)
        normal = (turned_normal(backend.truth.normal_stage(), error_deg, np.random.default_rng(seed + 7919))
                  if tilt is None else turned_about_stroke(backend.truth.normal_stage(), error_deg, tilt))
        record = run_wiping(devices, scenario, backend.world.cell.world_T_stage, normal, backend.truth).record()
        true_normal = backend.truth.normal_stage()
    finally:
        backend.close()
    out = {k: record.get(k) for k in (*KEYS, *extra_keys)}
    out |= {"seed": seed, "wall_time_s": time.perf_counter() - t0, "scoring_view": record.get("scoring_view"),
            "camera_alpha_history_pct": record.get("camera_alpha_history_pct"),
            # The closed loop's plane from contact (trial/wiping.py _measure_plane), scored against the truth here.
            "reestimate_error_deg": [angle_between_deg(np.asarray(n), true_normal)
                                     for n in record.get("normal_reestimates_stage") or []]}
    return out


CALIBRATION_SEEDS = (0, 1, 2)       # wipe.press_depth_mm was fitted on these (config/schema.py WipeConfig)
VALIDATION_SEEDS = tuple(range(10, 20))  # never used in a fit
ERRORS_DEG = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0)
CURVE_MODES = ("unregulated", "regulated", "closed_loop")


def validation(seeds=VALIDATION_SEEDS) -> dict:
    """The paper's protocol (as `paper`) on seeds no constant was fitted on."""
    runs = {mode: [wipe_direct(mode, s, 5.8) for s in seeds] for mode in ("regulated", "unregulated")}
    alphas = {m: [r["alpha_pct"] for r in runs[m]] for m in runs}
    return {"condition": "as paper, seeds " + ",".join(map(str, seeds)),
            "alpha_regulated_pct": float(np.mean(alphas["regulated"])),
            "alpha_unregulated_pct": float(np.mean(alphas["unregulated"])),
            "alpha_regulated_std_pct": float(np.std(alphas["regulated"])),
            "alpha_unregulated_std_pct": float(np.std(alphas["unregulated"])),
            "alpha_regulated_true_pct": float(np.mean([r["alpha_true_pct"] for r in runs["regulated"]])),
            "alpha_unregulated_true_pct": float(np.mean([r["alpha_true_pct"] for r in runs["unregulated"]])),
            "regulated_above_unregulated_seeds": int(sum(a > b for a, b in zip(alphas["regulated"],
                                                                                alphas["unregulated"]))),
            "targets": "52.2 +- 5 regulated, 45.2 +- 5 unregulated, regulated above unregulated",
            "per_seed_alpha_pct": alphas, "runs": runs}


def alpha_vs_error(seed: int = 0, errors=ERRORS_DEG) -> dict:
    """α (camera, %) against the wiping normal's error for each mode, one seed, for both ways the pad can be tilted
    against the plate (TILTS): unregulated and regulated three round trips along the turned plane; closed_loop
    re-estimates the plane from contact first (trial/wiping.py _measure_plane), then wipes to
    wipe.target_alpha_pct within the stroke budget. The top-level lists are the pad tilted across its stroke (part
    of the pad lifts off the stain's width: the α the error costs); `by_tilt` has both, with the true force's
    share in the band (tilted along the stroke, the plate runs away from the estimated line over a stroke, and the
    regulator has to follow a depth ramp)."""
    out = {"errors_deg": list(errors), "seed": seed, "top_level_tilt": TILTS[0], "by_tilt": {}}
    for tilt in TILTS:
        runs = {m: [wipe_direct(m, seed, e, tilt=tilt) for e in errors] for m in CURVE_MODES}
        part = {m: [r["alpha_pct"] for r in runs[m]] for m in CURVE_MODES}
        part |= {f"{m}_true": [r["alpha_true_pct"] for r in runs[m]] for m in CURVE_MODES}
        part |= {f"{m}_force_in_band_frac_true": [r["force_in_band_frac_true"] for r in runs[m]] for m in CURVE_MODES}
        part["closed_loop_strokes"] = [r["strokes"] for r in runs["closed_loop"]]
        part["closed_loop_reestimate_error_deg"] = [r["reestimate_error_deg"][-1] if r["reestimate_error_deg"]
                                                    else None for r in runs["closed_loop"]]
        part["safety_stops"] = {m: [r["safety_stop"] for r in runs[m]] for m in CURVE_MODES}
        part["runs"] = runs
        out["by_tilt"][tilt] = part
    top = out["by_tilt"][TILTS[0]]
    out |= {k: top[k] for k in top if k not in ("runs", "safety_stops")}
    return out


def paper(seeds=CALIBRATION_SEEDS) -> dict:
    runs = {mode: [wipe_direct(mode, s, 5.8) for s in seeds] for mode in ("regulated", "unregulated")}
    mean = lambda mode, key: float(np.mean([r[key] for r in runs[mode]]))
    reg = runs["regulated"]
    return {
        "condition": "glass, true normal turned by 5.8 deg, 3 round trips, camera 1280x720, seeds "
                     + ",".join(map(str, seeds)),
        "alpha_regulated_pct": mean("regulated", "alpha_pct"),
        "alpha_unregulated_pct": mean("unregulated", "alpha_pct"),
        "alpha_regulated_true_pct": mean("regulated", "alpha_true_pct"),
        "alpha_unregulated_true_pct": mean("unregulated", "alpha_true_pct"),
        "paper_alpha_regulated_pct": 52.2, "paper_alpha_unregulated_pct": 45.2, "paper_alpha_human_pct": 65.1,
        "force_in_band_frac": float(min(r["force_in_band_frac"] for r in reg)),
        "force_in_band_frac_true": float(min(r["force_in_band_frac_true"] for r in reg)),
        "force_max_n": float(max(r["force_max_n"] for r in reg)),
        # The truth raw at every physics step (trial/wiping.py force_stats), worst over the regulated seeds.
        "force_max_true_n": float(max(r["force_max_true_n"] for r in reg)),
        "contact_dropout_frac_true": float(max(r["contact_dropout_frac_true"] for r in reg)),
        "force_sawtooth_std_n": float(max(r["force_sawtooth_std_n"] for r in reg)),
        "alpha_camera_vs_true_abs_diff_pct": float(max(r["alpha_camera_vs_true_abs_diff_pct"]
                                                       for m in runs for r in runs[m])),
        "runs": runs,
    }


def closed_loop_full_trial(seed: int = 0) -> dict:
    from wiper_sim.config import load_scenario
    from wiper_sim.app.twin import run_trial

    scenario = load_scenario(_scenario_path(), [f"seed={seed}", "wipe.mode=closed_loop"])
    t0 = time.perf_counter()
    outcome = run_trial(scenario)
    rec = outcome.record
    backend = outcome.extras.get("backend")
    if backend is not None:
        backend.close()
    out = {k: rec.get(k) for k in KEYS} | {
        "normal_source": rec.get("wipe_normal_source"), "status": rec.get("status"),
        "normal_error_deg": rec.get("normal_error_deg"), "azimuth_est_deg": rec.get("azimuth_est_deg"),
        "camera_alpha_history_pct": rec.get("camera_alpha_history_pct"), "trial_sim_time_s": rec.get("sim_time_s"),
        "wall_time_s": time.perf_counter() - t0, "seed": seed}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    from wiper_sim.config import WipeConfig

    t0 = time.perf_counter()
    paper_part = paper()
    valid = validation()
    curve = alpha_vs_error()
    turned = wipe_direct("closed_loop", 0, 1.0)
    full = closed_loop_full_trial(0)
    w = WipeConfig()
    result = {
        "command": "python benchmarks/wiping.py --json",
        "commit": _commit(), "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": _machine(),
        "control": f"Cartesian impedance {w.cartesian_stiffness_n_per_m:g} N/m, "
                   f"{w.rotational_stiffness_nm_per_rad:g} N·m/rad (pad 2000 N/m flat in series: 12 sprung tufts)",
        "paper": paper_part,
        "validation": valid,
        "alpha_vs_error": curve,
        "force_in_band_frac": paper_part["force_in_band_frac"],
        "force_max_n": paper_part["force_max_n"],
        "force_in_band_frac_true": paper_part["force_in_band_frac_true"],
        "force_max_true_n": paper_part["force_max_true_n"],
        "contact_dropout_frac_true": paper_part["contact_dropout_frac_true"],
        "force_sawtooth_std_n": paper_part["force_sawtooth_std_n"],
        "alpha_camera_vs_true_abs_diff_pct": max(paper_part["alpha_camera_vs_true_abs_diff_pct"],
                                                 turned["alpha_camera_vs_true_abs_diff_pct"]),
        "closed_loop": {
            "what": "turned_1deg: true normal turned by 1 deg (run_wiping direct); estimated_normal: full trial "
                    "(run_trial) along the twin's own estimate",
            "target_alpha_pct": w.target_alpha_pct, "stroke_budget_extra": w.stroke_budget,
            # The headline numbers are the full trial's, along the twin's own estimated normal (the ask).
            "alpha_pct": full.get("alpha_pct"), "strokes": full.get("strokes"),
            "sim_time_s": full.get("wipe_sim_time_s"),
            "turned_1deg": turned, "estimated_normal": full},
        "wall_time_s": time.perf_counter() - t0,
    }
    if args.json:
        print(json.dumps(result, indent=1, default=float))
    else:
        p = result["paper"]
        print(f"paper (5.8 deg, glass): regulated {p['alpha_regulated_pct']:.1f} % (paper 52.2), unregulated "
              f"{p['alpha_unregulated_pct']:.1f} % (paper 45.2); band {p['force_in_band_frac']:.3f}, "
              f"max {p['force_max_n']:.2f} N")
        v = result["validation"]
        print(f"validation (seeds 10-19): regulated {v['alpha_regulated_pct']:.1f} %, unregulated "
              f"{v['alpha_unregulated_pct']:.1f} %")
        for mode in CURVE_MODES:
            print(f"alpha_vs_error {mode}: " + ", ".join(f"{a:.1f}" for a in result["alpha_vs_error"][mode]))
        for name in ("turned_1deg", "estimated_normal"):
            c = result["closed_loop"][name]
            print(f"closed loop {name}: alpha {c['alpha_pct']}, strokes {c['strokes']}, {c['wipe_sim_time_s']} s")


if __name__ == "__main__":
    main()
