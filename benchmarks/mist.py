"""Mist model: the paper's observations it reproduces, its calibration, and the speed of its calls.

    python benchmarks/mist.py --json          # one JSON object (also saved with --save to results/mist.json)
    python benchmarks/mist.py --calibrate     # re-fit the calibrated constants (prints them; paste into config.py)

The nozzle moves kinematically (no physics) along `motion.cross_spray_path`, sampled every 2 ms, in front of a
plate turned by the azimuth θ about its vertical axis. The world frame here is the plate frame at θ = 0; the
nozzle starts on the plate's normal at distance r, pointing at the plate centre (its z = the plate's -z, its x =
the plate's x), as the robot does before it knows the normal.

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
import dataclasses
import json
import math
import platform
import sys
import time
from functools import lru_cache
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wiper_sim.config import HumidifierConfig, MistConfig, SprayConfig  # noqa: E402
from wiper_sim.geometry import CameraIntrinsics, invert, look_at_rotation, make_pose, rot_y  # noqa: E402
from wiper_sim.robot import motion  # noqa: E402
from wiper_sim.sim.mist import MistField  # noqa: E402

DT_S = 0.002  # the physics step the backend calls the mist with
DRY_DT_S = 0.02  # after the spray: drying is linear in time, so a coarser step loses nothing
VANISHED_FRACTION = 0.05  # "disappeared": visible area below 5 % of its peak
HEAVY_DISTANCE_MM = 60.0
HEAVY_HOLD_S = 4.42  # calibrated: the heavier misting dries in 92 s at 20 °C, 65 % RH
SHORT_PASS_S, LONG_PASS_S = 1.5, 4.0
SEEDED_ARM_RUNS = 5  # seeds whose speckled arms are measured beside the mean deposit
PLATEAU_WINDOW = (0.6, 0.85)  # where an arm end's plateau is read, in expected half lengths from the centre
PAPER = {"cross_lifetime_s": 6.0, "drying_s": {"20": 92.0, "25": 74.0, "30": 68.0}}
RESULTS = Path(__file__).resolve().parent / "results" / "mist.json"


# --------------------------------------------------------------------------------------------- set-up


def plate_pose(azimuth_deg: float) -> np.ndarray:
    """world_T_plate: the plate turned by the azimuth about its vertical axis (plate y), centre at the origin."""
    return make_pose(rot_y(math.radians(azimuth_deg)))


def nozzle_start(distance_mm: float) -> np.ndarray:
    """world_T_nozzle: on the θ = 0 plate's normal at `distance_mm`, spraying along -z, x right, y down."""
    return make_pose(look_at_rotation([0.0, 0.0, -1.0], up_hint=[0.0, 1.0, 0.0]), [0.0, 0.0, distance_mm * 1e-3])


def new_field(seed: int = 0, plate_size_mm: float = 300.0, mist: MistConfig | None = None,
              humidifier: HumidifierConfig | None = None) -> MistField:
    return MistField(plate_size_mm, np.random.default_rng(seed), mist, humidifier)


@lru_cache(maxsize=32)
def _sampled_path(kind: str, distance_mm: float, azimuth_deg: float, one_way_s: float, dt_s: float) -> np.ndarray:
    """plate_T_nozzle poses (N, 4, 4) every dt_s along a spray path (cached: the calibration reuses them)."""
    spray = SprayConfig()
    start = nozzle_start(distance_mm)
    arm_m = spray.arm_length_mm * 1e-3
    if kind == "cross":
        path = motion.cross_spray_path(start, arm_m, one_way_s, spray.reciprocations)
    elif kind == "pass":
        speed = arm_m / one_way_s
        accel = max(motion.DEFAULT_ACCEL_M_S2, 4.0 * speed**2 / arm_m)
        a = motion.translated(start, start[:3, 0] * (-arm_m / 2))
        b = motion.translated(start, start[:3, 0] * (arm_m / 2))
        path = motion.Line(a, b, speed, "nozzle", accel_m_s2=accel)
    elif kind == "hold":
        path = motion.Hold(start, one_way_s, "nozzle")
    else:
        raise ValueError(kind)
    plate_T_world = invert(plate_pose(azimuth_deg))
    steps = max(1, int(round(path.duration_s / dt_s)))
    return np.stack([plate_T_world @ path.pose_at(min(k * dt_s, path.duration_s)) for k in range(1, steps + 1)])


def spray(field: MistField, poses: np.ndarray, temperature_c: float, humidity_pct: float,
          dt_s: float = DT_S, areas: list | None = None) -> None:
    """Deposit along the sampled poses and dry every tick; append the visible area (mm²) per tick to `areas`."""
    for pose in poses:
        field.deposit(pose, dt_s, 1.0)
        field.evaporate(dt_s, temperature_c, humidity_pct)
        if areas is not None:
            areas.append(field.visible_area_mm2())


def dry_until_gone(field: MistField, temperature_c: float, humidity_pct: float, peak_mm2: float,
                   limit_s: float = 400.0, dt_s: float = DRY_DT_S, snapshots: dict | None = None) -> float:
    """Seconds until the visible area drops below 5 % of `peak_mm2`; copies of the film at the times named in
    `snapshots` ({t_s: None}) are filled in on the way."""
    t = 0.0
    pending = sorted(snapshots) if snapshots else []
    while t < limit_s:
        while pending and pending[0] <= t + 1e-9:
            snapshots[pending.pop(0)] = field.film_um.copy()
        if field.visible_area_mm2() < VANISHED_FRACTION * peak_mm2:
            return t
        field.evaporate(dt_s, temperature_c, humidity_pct)
        t += dt_s
    return math.inf


# --------------------------------------------------------------------------------------------- measurements


def _line_profile(field: MistField, image: np.ndarray, axis: str, band_mm: float = 1.0) -> np.ndarray:
    """Mean of `image` over a band of ±band_mm about the plate's horizontal (axis='x') or vertical centre line."""
    half = max(0, int(round(band_mm / field.cell_mm)))
    c = field.n // 2
    if axis == "x":
        return image[c - half - 1:c + half + 1].mean(axis=0)
    return image[:, c - half - 1:c + half + 1].mean(axis=1)


def visible_run_mm(field: MistField, film: np.ndarray, axis: str = "x") -> tuple[float, float]:
    """Visible extent (mm) on each side of the centre along the centre line: (to -x or top, to +x or bottom),
    a cell counting as visible when most of the band across it is; gaps up to 2 mm (grain) are bridged."""
    visible = _line_profile(field, (film >= field.visible_thickness_um).astype(float), axis) >= 0.5
    c = field.n // 2
    gap = max(1, int(round(2.0 / field.cell_mm)))
    sides = []
    for direction in (-1, 1):
        k, last, misses = c, None, 0
        while 0 <= k < field.n:
            if visible[k]:
                last, misses = k, 0
            else:
                misses += 1
                if misses > gap:
                    break
            k += direction
        sides.append(0.0 if last is None else (abs(last - c) + 0.5) * field.cell_mm)
    return sides[0], sides[1]


def film_arm_length_mm(field: MistField, film: np.ndarray, half_length_mm: float, band_mm: float = 2.0) -> float:
    """Length (mm) of the film's horizontal arm at half thickness: each end is where the band-averaged thickness
    profile first falls below half of that end's own plateau (the mean over 0.6-0.85 of the expected half length
    from the centre, clear of the vertical arm and of the end's ramp), interpolated between cells.

    For a sweep of length L by a spot narrower than L the half-thickness points are the sweep's ends, whatever the
    spot's width; the plateau is taken per end because a tilted plate's far end is thinner (out of range sooner).
    """
    profile = _line_profile(field, film, "x", band_mm=band_mm)
    ends = []
    for side in (-1.0, 1.0):
        outward = side * field.x_mm  # distance from the centre towards this end, mm
        order = np.argsort(outward)
        r, p = outward[order], profile[order]
        plateau_cells = (r > PLATEAU_WINDOW[0] * half_length_mm) & (r < PLATEAU_WINDOW[1] * half_length_mm)
        half = 0.5 * float(p[plateau_cells].mean())
        beyond = r > PLATEAU_WINDOW[0] * half_length_mm
        r, p = r[beyond], p[beyond]
        below = np.flatnonzero(p < half)
        if half <= 0.0 or below.size == 0 or below[0] == 0:
            raise ValueError(f"no arm end on the {'+x' if side > 0 else '-x'} side (plateau {2 * half:.3g} µm)")
        k = int(below[0])
        ends.append(r[k - 1] + (p[k - 1] - half) / (p[k - 1] - p[k]) * (r[k] - r[k - 1]))
    return float(ends[0] + ends[1])


def mean_deposit(mist: MistConfig | None = None) -> MistConfig:
    """The mist section with the seed's speckle and unevenness off: the expected film, for geometric measures."""
    return dataclasses.replace(mist if mist is not None else MistConfig(), grain_std=0.0, unevenness_std=0.0)


def cross_run(azimuth_deg: float = 0.0, distance_mm: float = 100.0, temperature_c: float = 23.0,
              humidity_pct: float = 50.0, seed: int = 0, one_way_s: float | None = None,
              snapshot_times=(0.0, 3.0), mist: MistConfig | None = None,
              humidifier: HumidifierConfig | None = None, plate_size_mm: float = 300.0) -> dict:
    """Spray the paper's cross, then let it dry: lifetime (s), peak area (mm²), films at `snapshot_times`."""
    one_way_s = SprayConfig().one_way_time_s if one_way_s is None else one_way_s
    field = new_field(seed, plate_size_mm, mist, humidifier)
    areas: list = []
    spray(field, _sampled_path("cross", distance_mm, azimuth_deg, one_way_s, DT_S), temperature_c, humidity_pct,
          areas=areas)
    peak = max(areas)
    snaps = {t: None for t in snapshot_times}
    lifetime = dry_until_gone(field, temperature_c, humidity_pct, peak, limit_s=600.0, snapshots=snaps)
    return {"field": field, "lifetime_s": lifetime, "peak_mm2": peak, "films": snaps}


def single_pass_area_mm2(one_way_s: float, distance_mm: float = 100.0, temperature_c: float = 23.0,
                         humidity_pct: float = 50.0, seed: int = 0, **kw) -> float:
    """Visible area (mm²) right after one one-way pass of 2l at 2l / one_way_s."""
    field = new_field(seed, **kw)
    spray(field, _sampled_path("pass", distance_mm, 0.0, one_way_s, DT_S), temperature_c, humidity_pct)
    return field.visible_area_mm2()


def heavy_drying_s(temperature_c: float, humidity_pct: float = 65.0, hold_s: float = HEAVY_HOLD_S,
                   seed: int = 0, **kw) -> float:
    """Drying time (s) of the heavier misting at `temperature_c` (°C), `humidity_pct` (%)."""
    field = new_field(seed, **kw)
    areas: list = []
    spray(field, _sampled_path("hold", HEAVY_DISTANCE_MM, 0.0, hold_s, 0.01), temperature_c, humidity_pct,
          dt_s=0.01, areas=areas)
    return dry_until_gone(field, temperature_c, humidity_pct, max(areas), dt_s=0.1)


def far_side_sign(azimuth_deg: float, distance_mm: float) -> int:
    """+1 if the arm's +x end is farther from the nozzle than its -x end, else -1."""
    plate_T_nozzle = invert(plate_pose(azimuth_deg)) @ nozzle_start(distance_mm)
    l_plate = SprayConfig().arm_length_mm / 2 / math.cos(math.radians(azimuth_deg))
    ends = [np.linalg.norm(plate_T_nozzle[:3, 3] * 1e3 - np.array([s * l_plate, 0.0, 0.0])) for s in (-1, 1)]
    return 1 if ends[1] > ends[0] else -1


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
    poses = _sampled_path("cross", 100.0, 0.0, SprayConfig().one_way_time_s, DT_S)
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
    misting dries in 92 s at 20 °C, 65 % RH). Returns the constants; they go into config.py by hand."""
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
