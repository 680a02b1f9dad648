"""Normal-estimation accuracy on rendered frames: the paper's protocol, a wider sweep, segmentation F-scores,
perception speed, and how the estimate degrades as the scan gets faster.

    python benchmarks/estimation.py --json [--workers 2] [--quick] [--groups paper.mirror,wide] [--set KEY=VALUE]

Each run is the Active Vapor phase of a trial on the twin (approach, dry reference scan, spray, arc scan,
segmentation, cross lengths, both estimators); errors are scored against the stage's true angles.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

PAPER_AZIMUTHS = (-20.0, 0.0, 20.0)
PAPER_SEEDS = (0, 1, 2)
WIDE_AZIMUTHS = (-40.0, -20.0, 0.0, 20.0, 40.0)
WIDE_ELEVATIONS = (-20.0, 0.0, 20.0)
WIDE_PHOTOS = ("coffee", "rocket", "chelsea")
SCAN_TIMES_S = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)
SWEEP_POSE_LATENCY_MS = 33.0  # one frame at 30 fps
SCAN_SWEEP_ACCEL_M_S2 = 4.0  # the default 0.5 m/s² makes 1.5 s the fastest scan; the iiwa does far more
GRABCUT_FRAMES_PER_RUN = 6


def run_vapor(overrides: list[str], full_grabcut: bool = False, segmentation_scores: bool = True) -> dict:
    """One Active Vapor phase on the twin; returns the estimates, their errors and per-frame scores.

    GrabCut (the paper's segmentation) is scored on GRABCUT_FRAMES_PER_RUN frames at 0.25 scale, and with
    `full_grabcut` also on the middle frame at full resolution. Without `segmentation_scores` no frame is scored
    (no F-scores, no GrabCut): only the estimates (benchmarks/reality.py)."""
    import cv2

    cv2.setNumThreads(1)
    from wiper_sim.config import load_scenario
    from wiper_sim.geometry import angle_between_deg
    from wiper_sim.perception.metrics import fscore
    from wiper_sim.perception.normal import ViewObservation, estimate_endpoints
    from wiper_sim.perception.segment import SegmentContext, expected_cross_rect, segment
    from wiper_sim.sim.backend import SimBackend
    from wiper_sim.trial.active_vapor import TrialRefused, run_active_vapor
    from wiper_sim.robot.devices import Devices

    scenario = load_scenario(None, overrides)
    backend = SimBackend(scenario, with_ink=False)
    out = {"overrides": overrides, "azimuth_true_deg": scenario.plate.azimuth_deg,
           "elevation_true_deg": scenario.plate.elevation_deg}
    try:
        stage = backend.world.cell.world_T_stage
        devices = Devices(backend.arm, backend.humidifier, backend.camera, backend.clock)
        t0 = time.perf_counter()
        try:
            result = run_active_vapor(devices, scenario, stage)
        except TrialRefused as exc:
            out["refused"] = str(exc)
            return out
        out["wall_s"] = time.perf_counter() - t0
        out["scan_s"] = result.scan.path.duration_s
        true_normal = backend.truth.normal_stage()
        # The length-based model beside them: the projective fit of the arms' measured ends (L(viewpoint) with
        # |a_h| = 1/cos θ, i.e. θ = acos(2l/L)), from the same masks, without the grain.
        observations = [ViewObservation(a.measurement, a.frame.world_T_cam) for a in result.analyses]
        estimates = {"paper": result.estimate_paper, "model": result.estimate_model,
                     "length": estimate_endpoints(observations, stage, result.reference.intrinsics,
                                                  scenario.spray.arm_length_mm, scenario.spray.distance_mm)}
        for name, est in estimates.items():
            out[name] = {"valid": bool(est.valid), "reason": est.reason,
                         "azimuth_deg": float(np.rad2deg(est.azimuth_rad)) if est.valid else None,
                         "elevation_deg": float(np.rad2deg(est.elevation_rad)) if est.valid else None,
                         "normal_error_deg": angle_between_deg(est.normal, true_normal) if est.valid else None,
                         "uncertainty_deg": float(est.uncertainty_deg) if est.valid else None,
                         "azimuth_std_deg": float(est.azimuth_std_deg) if est.valid else None,
                         "elevation_std_deg": float(est.elevation_std_deg) if est.valid else None,
                         "flags": list(est.flags)}
            if not est.valid and np.all(np.isfinite(est.normal)):
                # What the gate turned down, scored against the truth: does it reject good estimates or bad ones?
                out[name]["rejected"] = {"normal_error_deg": angle_between_deg(est.normal, true_normal),
                                         "uncertainty_deg": float(est.uncertainty_deg)}
        scored = [(a, backend.truth.mist_mask(a.frame)) for a in result.analyses] if segmentation_scores else []
        scored = [(a, t) for a, t in scored if t is not None and t.any()]
        out["fscores"] = [fscore(a.mask, t) for a, t in scored]
        out["perception_ms"] = [a.perception_ms for a in result.analyses]
        # The paper's GrabCut on a few frames spread over the scan.
        picks = np.linspace(0, len(scored) - 1, min(GRABCUT_FRAMES_PER_RUN, len(scored))).astype(int)
        grab = []
        for k in picks if scored else []:
            a, truth_mask = scored[k]
            rect = expected_cross_rect(a.frame.intrinsics, a.frame.world_T_cam, stage, scenario.spray.arm_length_mm)
            mask = segment("grabcut", a.frame.image, SegmentContext(rect=rect))
            grab.append(fscore(mask, truth_mask))
        out["fscores_grabcut"] = grab
        # And once per run at full resolution, as the paper ran it (~8 s a frame on one core): the middle frame.
        if scored and full_grabcut:
            a, truth_mask = scored[len(scored) // 2]
            rect = expected_cross_rect(a.frame.intrinsics, a.frame.world_T_cam, stage, scenario.spray.arm_length_mm)
            mask = segment("grabcut", a.frame.image, SegmentContext(rect=rect, grabcut_scale=1.0))
            out["fscores_grabcut_full"] = [fscore(mask, truth_mask)]
        est = result.estimate_model
        out["model_details"] = {k: v for k, v in est.details.items() if isinstance(v, (int, float, str, dict, list))}
        return out
    finally:
        backend.close()


def speed_for_scan_time(target_s: float, accel_m_s2: float = SCAN_SWEEP_ACCEL_M_S2) -> float:
    """The scan speed (mm/s) whose planned arcs (trial/active_vapor.plan_scan, from the real start pose, at
    `accel_m_s2`) take `target_s` seconds, found by bisection on the plan's duration (the end hold not counted)."""
    from wiper_sim.config import load_scenario
    from wiper_sim.sim.arm import SimArm
    from wiper_sim.sim.world import SimWorld
    from wiper_sim.trial.active_vapor import plan_scan
    from wiper_sim.trial.poses import spray_start_pose

    base = load_scenario(None, ["plate.material=mirror", "plate.azimuth_deg=20"])
    world = SimWorld(base)
    arm = SimArm(world)
    stage = world.cell.world_T_stage
    arm.reset_to(arm.solve_ik(spray_start_pose(stage, base.spray.distance_mm / 1000.0), "nozzle"))
    start = arm.tool_pose("camera")

    def duration(speed: float) -> float:
        scenario = load_scenario(None, [f"scan.speed_mm_s={speed}", "scan.t_completion_s=60",
                                        f"scan.accel_m_s2={accel_m_s2}"])
        return plan_scan(scenario, start, stage).path.duration_s

    lo, hi = 1.0, 500.0  # mm/s: the schema's range
    for _ in range(40):
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if duration(mid) > target_s else (lo, mid)
    return float(np.sqrt(lo * hi))


def _scan_time_sweep(runs: list[dict]) -> list[dict]:
    """Per scan: its duration (s), both estimators' absolute azimuth errors (deg; None if invalid), the reason."""
    sweep = []
    for run in runs:
        model, paper = (_err(run, name, "azimuth_deg", "azimuth_true_deg") for name in ("model", "paper"))
        sweep.append({"scan_s": run.get("scan_s"), "model_error_deg": None if model is None else abs(model),
                      "paper_error_deg": None if paper is None else abs(paper),
                      "reason": (run.get("model") or {}).get("reason") or run.get("refused"),
                      "pose_latency_fitted_ms": (run.get("model_details") or {}).get("pose_latency_ms")})
    return sorted(sweep, key=lambda s: s["scan_s"] or float("inf"))


def scan_time_limits(sweep: list[dict], max_error_deg: float = 3.0) -> tuple[float | None, float | None]:
    """(shortest good scan time, shortest too-slow scan time) in s, from sweep points sorted by scan time.

    Good: a valid model estimate within `max_error_deg`. The first is the shortest scan from which every longer
    one is good up to the longest good one (a scan so slow that the mist is gone fails the other way: the
    second, or None)."""
    good = [s["scan_s"] is not None and s["model_error_deg"] is not None and s["model_error_deg"] < max_error_deg
            for s in sweep]
    if not any(good):
        return None, None
    last = max(k for k, g in enumerate(good) if g)
    first = last
    while first > 0 and good[first - 1]:
        first -= 1
    too_slow = next((s["scan_s"] for s in sweep[last + 1:] if s["scan_s"] is not None), None)
    return sweep[first]["scan_s"], too_slow


def _rmse(errors) -> float | None:
    errors = [e for e in errors if e is not None]
    return float(np.sqrt(np.mean(np.square(errors)))) if errors else None


def _err(run: dict, estimator: str, key: str, truth_key: str) -> float | None:
    est = run.get(estimator)
    if not est or not est["valid"]:
        return None
    return est[key] - run[truth_key]


def _summary(runs: list[dict], estimator: str) -> dict:
    az = [_err(r, estimator, "azimuth_deg", "azimuth_true_deg") for r in runs]
    el = [_err(r, estimator, "elevation_deg", "elevation_true_deg") for r in runs]
    normal = [r[estimator]["normal_error_deg"] for r in runs if r.get(estimator) and r[estimator]["valid"]]
    return {"rmse_azimuth_deg": _rmse(az), "rmse_elevation_deg": _rmse(el), "rmse_normal_angle_deg": _rmse(normal),
            "valid": int(sum(e is not None for e in az)), "runs": len(runs)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="one seed, fewer wide and scan-time points")
    parser.add_argument("--save", default=None, help="also write the JSON (and every run) to this file")
    parser.add_argument("--set", dest="extra", action="append", default=[], metavar="KEY=VALUE",
                        help="a scenario override added to every run (repeatable), e.g. scan.fit_pose_latency=true")
    parser.add_argument("--groups", default=None,
                        help="comma-separated subset of paper.mirror,paper.glass,wide,scan_time,scan_time_latency,"
                             "scan_time_latency_fit (default: all)")
    args = parser.parse_args()

    seeds = PAPER_SEEDS[:1] if args.quick else PAPER_SEEDS
    jobs: dict[str, list[list[str]]] = {"paper.mirror": [], "paper.glass": [], "wide": [], "scan_time": [],
                                        "scan_time_latency": [], "scan_time_latency_fit": []}
    for material in ("mirror", "glass"):
        for az in PAPER_AZIMUTHS:
            for seed in seeds:
                jobs[f"paper.{material}"].append([f"plate.material={material}", f"plate.azimuth_deg={az}",
                                                  f"seed={seed}"])
    wide_az = WIDE_AZIMUTHS[::2] if args.quick else WIDE_AZIMUTHS
    wide_el = WIDE_ELEVATIONS[::2] if args.quick else WIDE_ELEVATIONS
    for i, (az, el) in enumerate((a, e) for a in wide_az for e in wide_el):
        jobs["wide"].append(["plate.material=glass", f"background={WIDE_PHOTOS[i % len(WIDE_PHOTOS)]}",
                             f"plate.azimuth_deg={az}", f"plate.elevation_deg={el}", "scan.elevation=true",
                             f"seed={i}"])

    for scan_time in (SCAN_TIMES_S[::2] if args.quick else SCAN_TIMES_S):
        speed = speed_for_scan_time(scan_time)
        sweep_run = ["plate.material=mirror", "plate.azimuth_deg=20", f"scan.speed_mm_s={speed:.2f}",
                     f"scan.accel_m_s2={SCAN_SWEEP_ACCEL_M_S2}", "scan.t_completion_s=60", "seed=0"]
        jobs["scan_time"].append(sweep_run)
        # The same scans with the pose paired one frame late (an unsynchronised webcam): the error then grows
        # with the camera's speed, as the paper's fast scans failed on the robot.
        jobs["scan_time_latency"].append([*sweep_run, f"camera.pose_latency_ms={SWEEP_POSE_LATENCY_MS}"])
        # ... and with the estimator fitting the latency (scan.fit_pose_latency).
        jobs["scan_time_latency_fit"].append([*sweep_run, f"camera.pose_latency_ms={SWEEP_POSE_LATENCY_MS}",
                                              "scan.fit_pose_latency=true"])

    if args.groups:
        wanted = set(args.groups.split(","))
        jobs = {g: (items if g in wanted else []) for g, items in jobs.items()}
    flat = [(group, [*overrides, *args.extra]) for group, items in jobs.items() for overrides in items]
    t0 = time.perf_counter()
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=context) as pool:
        runs = list(pool.map(run_vapor, [o for _, o in flat],
                             [g in ("paper.glass", "wide") for g, _ in flat]))
    by_group: dict[str, list[dict]] = {g: [] for g in jobs}
    for (group, _), run in zip(flat, runs):
        by_group[group].append(run)

    result: dict = {"command": " ".join(["python", *sys.argv]),
                    "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(),
                                "python": sys.version.split()[0]},
                    "workers": args.workers, "wall_s": round(time.perf_counter() - t0, 1), "paper": {}}
    for material in ("mirror", "glass"):
        group = by_group[f"paper.{material}"]
        model, paper = _summary(group, "model"), _summary(group, "paper")
        result["paper"][material] = {
            "rmse_paper_deg": paper["rmse_azimuth_deg"], "valid_paper": paper["valid"],
            "rmse_model_deg": model["rmse_azimuth_deg"], "valid_model": model["valid"],
            "rmse_model_elevation_deg": model["rmse_elevation_deg"],
            "rmse_model_normal_angle_deg": model["rmse_normal_angle_deg"],
            "paper_invalid_reasons": sorted({(r.get("paper") or {}).get("reason", "") for r in group
                                             if r.get("paper") and not r["paper"]["valid"]}),
            "runs": len(group)}
    wide = _summary(by_group["wide"], "model")
    result["wide"] = wide
    result["wide_paper_estimator"] = _summary(by_group["wide"], "paper")
    result["length_model"] = {group: _summary(by_group[group], "length")
                              for group in ("paper.mirror", "paper.glass", "wide")}
    textureless = [f for r in by_group["paper.glass"] for f in r.get("fscores", [])]
    photo = [f for r in by_group["wide"] for f in r.get("fscores", [])]
    result["fscore"] = {"textureless": float(np.mean(textureless)) if textureless else None,
                        "photo": float(np.mean(photo)) if photo else None,
                        "mirror": float(np.mean([f for r in by_group["paper.mirror"] for f in r.get("fscores", [])]
                                                or [np.nan]))}
    grab_plain = [f for r in by_group["paper.glass"] for f in r.get("fscores_grabcut", [])]
    grab_photo = [f for r in by_group["wide"] for f in r.get("fscores_grabcut", [])]
    result["fscore_grabcut"] = {"textureless": float(np.mean(grab_plain)) if grab_plain else None,
                                "photo": float(np.mean(grab_photo)) if grab_photo else None, "scale": 0.25}
    full_plain = [f for r in by_group["paper.glass"] for f in r.get("fscores_grabcut_full", [])]
    full_photo = [f for r in by_group["wide"] for f in r.get("fscores_grabcut_full", [])]
    result["fscore_grabcut_full_res"] = {"textureless": float(np.mean(full_plain)) if full_plain else None,
                                         "photo": float(np.mean(full_photo)) if full_photo else None,
                                         "frames": len(full_plain) + len(full_photo)}
    ms = [m for r in runs for m in r.get("perception_ms", [])]
    result["perception_ms_per_frame"] = float(np.median(ms)) if ms else None
    result["scan_time_sweep_accel_m_s2"] = SCAN_SWEEP_ACCEL_M_S2
    latency = f"_pose_latency_{SWEEP_POSE_LATENCY_MS:g}ms"
    for group, suffix in (("scan_time", ""), ("scan_time_latency", latency),
                          ("scan_time_latency_fit", f"{latency}_fitted")):
        sweep = _scan_time_sweep(by_group[group])
        result[f"scan_time_sweep{suffix}"] = sweep
        result[f"scan_time_failure{suffix}_s"], result[f"scan_time_too_slow{suffix}_s"] = scan_time_limits(sweep)
    result["targets"] = {"paper.*.rmse_model_deg": "<= 1.0", "wide.rmse_azimuth_deg": "<= 2",
                         "wide.rmse_elevation_deg": "<= 2", "fscore.textureless": ">= 0.9",
                         "fscore.photo": ">= 0.85", "perception_ms_per_frame": "<= 100"}
    if args.save:
        with open(args.save, "w") as f:
            json.dump({"summary": result, "runs": by_group}, f, indent=2, default=float)
    print(json.dumps(result, indent=2, default=float) if args.json else result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
