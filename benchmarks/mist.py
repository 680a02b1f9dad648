"""Mist model: the paper's observations it reproduces, its calibration, and the speed of its calls.

    python benchmarks/mist.py --json          # one JSON object (also saved with --save to results/mist.json)
    python benchmarks/mist.py --calibrate     # re-fit the calibrated constants (prints them; paste into config.py)

The experiments themselves (a kinematic nozzle over the twin's mist model, no physics; frames and set-up in its
docstring) live in tests/mist_experiments.py, shared with tests/test_mist.py; this file runs them against the
paper, times the mist calls and calibrates the constants.

Definitions of the measured quantities:
- cross lifetime: time from the spray's end until the visible area is below 5 % of its peak;
- heavier misting (the paper's drying test, "Temperature"): the nozzle held still, normal to the plate at
  HEAVY_DISTANCE_MM, for HEAVY_HOLD_S seconds at full output; its drying time is measured like the lifetime;
- short-spray ratio: a single one-way pass (2l at 2l/T) of T = 1.5 s over one of T = 4 s, visible area right after;
- arm length at 60 mm: along the plate's horizontal line through the cross centre, the distance between the two
  ends of the film's arm, each where the film falls to half of that end's plateau (the sweep's end for any spot
  narrower than the arm), over the geometric 2l / cos θ. The target is read on the mean deposit (the seed's
  speckle and unevenness off); per-seed values with the speckle, and the visible-mask extent (which the plume's
  width lengthens), are reported beside it;
- far-half visible fraction at 100 mm: visible length of the horizontal arm's half that lies farther from the
  nozzle, over its geometric length l / cos θ, right after the spray.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the experiments, shared with the tests

from mist_experiments import (  # noqa: E402
    DT_S, HEAVY_DISTANCE_MM, HEAVY_HOLD_S, cross_run, far_side_sign, film_arm_length_mm, heavy_drying_s,
    mean_deposit, new_field, nozzle_start, plate_pose, sampled_path, single_pass_area_mm2, spray, visible_run_mm)
from wiper_sim.config import HumidifierConfig, MistConfig, SprayConfig  # noqa: E402
from wiper_sim.geometry import CameraIntrinsics, invert, look_at_rotation, make_pose  # noqa: E402

SHORT_PASS_S, LONG_PASS_S = 1.5, 4.0
SEEDED_ARM_RUNS = 5  # seeds whose speckled arms are measured beside the mean deposit
PAPER = {"cross_lifetime_s": 6.0, "drying_s": {"20": 92.0, "25": 74.0, "30": 68.0}}
RESULTS = Path(__file__).resolve().parent / "results" / "mist.json"


# --------------------------------------------------------------------------------------------- the targets


def measure(seed: int = 0, azimuths=(-40.0, -20.0, 0.0, 20.0, 40.0)) -> dict:
    spray_cfg = SprayConfig()
    two_l = spray_cfg.arm_length_mm
    out: dict = {}
    base = cross_run(0.0, 100.0, 23.0, 50.0, seed, snapshot_times=(0.0, 3.0))
    field, films = base["field"], base["films"]
    out["cross_lifetime_s"] = round(base["lifetime_s"], 2)
    out["cross_peak_area_mm2"] = round(base["peak_mm2"], 1)
    arms = {}
    for t in (0.0, 3.0):
        h = visible_run_mm(field, films[t], "x")
        v = visible_run_mm(field, films[t], "y")
        arms[f"{t:g}"] = {"horizontal_mm": round(sum(h), 1), "vertical_mm": round(sum(v), 1),
                          "area_mm2": float(np.count_nonzero(films[t] >= field.visible_thickness_um))
                          * field.cell_mm**2}
    out["visible_arms_after_spray"] = arms
    out["drying_s"] = {f"{t:g}": round(heavy_drying_s(t, 65.0, seed=seed), 1) for t in (20.0, 25.0, 30.0)}
    far = cross_run(0.0, 120.0, 23.0, 50.0, seed, snapshot_times=(0.0,))
    out["area_at_120mm_mm2"] = far["peak_mm2"]
    short, long_ = single_pass_area_mm2(SHORT_PASS_S, seed=seed), single_pass_area_mm2(LONG_PASS_S, seed=seed)
    out["short_spray_area_ratio"] = round(short / long_, 4) if long_ > 0 else None
    out["single_pass_area_mm2"] = {f"{SHORT_PASS_S:g}": short, f"{LONG_PASS_S:g}": long_,
                                   "2": single_pass_area_mm2(2.0, seed=seed)}
    ratio, seeded_ratio, visible_ratio, far_frac, near_frac = {}, {}, {}, {}, {}
    for az in azimuths:
        key = f"{az:g}"
        geometric = two_l / math.cos(math.radians(az))
        mean60 = cross_run(az, 60.0, 23.0, 50.0, seed, snapshot_times=(0.0,), mist=mean_deposit())
        ratio[key] = round(film_arm_length_mm(mean60["field"], mean60["films"][0.0], geometric / 2) / geometric, 4)
        seeded = []
        for s in range(seed, seed + SEEDED_ARM_RUNS):
            run60 = cross_run(az, 60.0, 23.0, 50.0, s, snapshot_times=(0.0,))
            film = run60["films"][0.0]
            seeded.append(round(film_arm_length_mm(run60["field"], film, geometric / 2) / geometric, 4))
            if s == seed:
                visible_ratio[key] = round(sum(visible_run_mm(run60["field"], film, "x")) / geometric, 4)
        seeded_ratio[key] = seeded
        run100 = cross_run(az, 100.0, 23.0, 50.0, seed, snapshot_times=(0.0,))
        left, right = visible_run_mm(run100["field"], run100["films"][0.0], "x")
        far_side = far_side_sign(az, 100.0)
        far_mm, near_mm = (right, left) if far_side > 0 else (left, right)
        far_frac[key] = round(far_mm / (geometric / 2), 3)
        near_frac[key] = round(near_mm / (geometric / 2), 3)
    out["arm_length_ratio_60mm"] = ratio
    out["arm_length_ratio_60mm_seeded"] = seeded_ratio
    out["visible_arm_length_ratio_60mm"] = visible_ratio
    out["far_half_visible_frac_100mm"] = far_frac
    out["near_half_visible_frac_100mm"] = near_frac
    return out


# --------------------------------------------------------------------------------------------- timing


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def timings(seed: int = 0) -> dict:
    """Median ms per call on a 300 mm plate at 1 mm (300 x 300), mid-cross at r = 100 mm; true mask at 1280x720."""
    field = new_field(seed)
    poses = sampled_path("cross", 100.0, 0.0, SprayConfig().one_way_time_s, DT_S)
    spray(field, poses[:5000], 23.0, 50.0)
    pose = poses[5000]
    deposit_ms = _median_ms(lambda: field.deposit(pose, DT_S, 1.0), 400)
    oblique = invert(plate_pose(40.0)) @ nozzle_start(60.0)
    deposit_oblique_ms = _median_ms(lambda: field.deposit(oblique, DT_S, 1.0), 200)
    evaporate_ms = _median_ms(lambda: field.evaporate(DT_S, 23.0, 50.0), 400)
    texture_ms = _median_ms(lambda: field.rgba_texture(double_draw_correction=True), 100)
    intr = CameraIntrinsics.from_fovy(1280, 720, 43.3)
    cam = make_pose(look_at_rotation([0.0, 0.0, -1.0], up_hint=[0.0, 1.0, 0.0]), [0.0, 0.0, 0.25])
    mask_ms = _median_ms(lambda: field.true_mask(cam, intr), 15)
    return {"deposit_ms": round(deposit_ms, 4), "deposit_oblique_60mm_40deg_ms": round(deposit_oblique_ms, 4),
            "evaporate_ms": round(evaporate_ms, 4), "rgba_texture_ms": round(texture_ms, 3),
            "true_mask_1280x720_ms": round(mask_ms, 2), "grid": [field.n, field.n], "grid_mm": field.cell_mm}


# --------------------------------------------------------------------------------------------- calibration


def _solve_log(fn, target: float, lo: float, hi: float, iters: int = 14, increasing: bool = True) -> float:
    """Bisection in log space for fn(x) = target on [lo, hi] (fn monotonic)."""
    for _ in range(iters):
        mid = math.sqrt(lo * hi)
        value = fn(mid)
        if (value < target) == increasing:
            lo = mid
        else:
            hi = mid
    return math.sqrt(lo * hi)


def calibrate(seed: int = 0, rounds: int = 1) -> dict:
    """Fit flow_ul_s (a 2 s one-way pass at the edge of failure: its visible area 5 % of a 4 s pass's),
    mass_transfer_m_s (the cross vanishes 6.0 s after the spray at 23 °C, 50 % RH) and HEAVY_HOLD_S (the heavier
    misting dries in 92 s at 20 °C, 65 % RH). Returns the constants; they go by hand into config.py (and
    HEAVY_HOLD_S into tests/mist_experiments.py)."""
    import dataclasses

    hum, mist = HumidifierConfig(), MistConfig()
    for _ in range(rounds):
        def pass_ratio(flow):
            h = dataclasses.replace(hum, flow_ul_s=flow)
            return (single_pass_area_mm2(2.0, seed=seed, mist=mist, humidifier=h)
                    / max(single_pass_area_mm2(4.0, seed=seed, mist=mist, humidifier=h), 1e-9))
        hum = dataclasses.replace(hum, flow_ul_s=round(_solve_log(pass_ratio, 0.05, 5.0, 500.0, 11), 3))

        def lifetime(h_m):
            return cross_run(mist=dataclasses.replace(mist, mass_transfer_m_s=h_m), humidifier=hum,
                             seed=seed, snapshot_times=())["lifetime_s"]
        mist = dataclasses.replace(mist, mass_transfer_m_s=round(
            _solve_log(lifetime, PAPER["cross_lifetime_s"], 0.02, 2.0, 10, increasing=False), 5))
    hold = _solve_log(lambda s: heavy_drying_s(20.0, 65.0, s, seed, mist=mist, humidifier=hum), 92.0, 0.2, 120.0, 12)
    return {"humidifier.flow_ul_s": hum.flow_ul_s, "mist.mass_transfer_m_s": mist.mass_transfer_m_s,
            "HEAVY_HOLD_S": round(hold, 2)}


# --------------------------------------------------------------------------------------------- main


def machine() -> dict:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import os
    return {"platform": platform.platform(), "python": platform.python_version(), "numpy": np.__version__,
            "cpu": cpu, "cores": os.cpu_count()}


def render_overhead_pct(frames: int = 20) -> dict:
    """Fast-profile 1280x720 gripper-camera frames of a misted plate (texture regenerated and uploaded every
    frame, as during the scan) against the same frames of a dry plate; median ms of each and the overhead."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from wiper_sim.config import load_scenario
    from wiper_sim.robot.motion import cross_spray_path
    from wiper_sim.sim.backend import SimBackend
    from wiper_sim.sim.mist import spray_path
    from wiper_sim.trial.poses import spray_start_pose

    scenario = load_scenario(None, ["render.profile=fast"])
    backend = SimBackend(scenario, with_ink=False)
    try:
        arm = backend.arm
        start = spray_start_pose(backend.world.cell.world_T_stage, 0.1)
        arm.reset_to(arm.solve_ik(start, "nozzle"))
        renderer, camera_id = backend.camera.renderer, backend.camera.camera_id

        path = cross_spray_path(start, 0.05, scenario.spray.one_way_time_s, scenario.spray.reciprocations)
        spray_path(backend.mist, path, backend.world.world_T_plate(), dt_s=0.01)
        misted_film = backend.mist.film_um.copy()
        times = {"dry": [], "misted": []}
        # Interleaved blocks, so that a busy machine slows both alike.
        for _ in range(max(1, frames // 5)):
            for kind in ("dry", "misted"):
                backend.mist.film_um[:] = 0.0 if kind == "dry" else misted_film
                backend.world.decals.touch("mist_decal")
                renderer.render(camera_id)  # the switch's upload, not timed
                for _ in range(5):
                    t0 = time.perf_counter()
                    if kind == "misted":  # during a scan the film changes every frame: regenerate and upload
                        backend.world.decals.touch("mist_decal")
                    renderer.render(camera_id)
                    times[kind].append(time.perf_counter() - t0)
        dry = float(np.median(times["dry"]) * 1000.0)
        misted = float(np.median(times["misted"]) * 1000.0)
    finally:
        backend.close()
    return {"render_ms_dry": round(dry, 2), "render_ms_misted": round(misted, 2),
            "render_overhead_pct": round(100.0 * (misted - dry) / dry, 1)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--save", action="store_true", help=f"also write it to {RESULTS}")
    parser.add_argument("--calibrate", action="store_true", help="re-fit the calibrated constants and print them")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.calibrate:
        print(json.dumps(calibrate(args.seed), indent=2))
        return 0
    t0 = time.perf_counter()
    result = {"command": " ".join(["python", "benchmarks/mist.py", *(argv if argv is not None else sys.argv[1:])]),
              "seed": args.seed, **measure(args.seed), "paper": PAPER, "timing": timings(args.seed),
              "constants": {"humidifier": vars(HumidifierConfig()), "mist": vars(MistConfig()),
                            "heavy_misting": {"distance_mm": HEAVY_DISTANCE_MM, "hold_s": HEAVY_HOLD_S}},
              "machine": machine()}
    rendering = render_overhead_pct()
    result["render_overhead_pct"] = rendering.pop("render_overhead_pct")
    result["rendering"] = rendering
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    text = json.dumps(result, indent=2, default=float)
    if args.save:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(text + "\n")
    print(text if args.json else text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
