"""The mist experiments of the paper, run kinematically on the twin's mist model: shared by tests/test_mist.py and
benchmarks/mist.py (which reports them against the paper and calibrates the constants with them).

The nozzle moves kinematically (no physics) along `motion.cross_spray_path`, sampled every 2 ms, in front of a
plate turned by the azimuth θ about its vertical axis. The world frame here is the plate frame at θ = 0; the
nozzle starts on the plate's normal at distance r, pointing at the plate centre (its z = the plate's -z, its x =
the plate's x), as the robot does before it knows the normal. What each quantity means: benchmarks/mist.py's
docstring.
"""

from __future__ import annotations

import dataclasses
import math
from functools import lru_cache

import numpy as np

from wiper_sim.config import HumidifierConfig, MistConfig, SprayConfig
from wiper_sim.geometry import invert, look_at_rotation, make_pose, rot_y
from wiper_sim.robot import motion
from wiper_sim.sim.mist import MistField

DT_S = 0.002  # the physics step the backend calls the mist with
DRY_DT_S = 0.02  # after the spray: drying is linear in time, so a coarser step loses nothing
VANISHED_FRACTION = 0.05  # "disappeared": visible area below 5 % of its peak
HEAVY_DISTANCE_MM = 60.0
HEAVY_HOLD_S = 4.42  # calibrated (benchmarks/mist.py --calibrate): the heavier misting dries in 92 s at 20 °C, 65 % RH
PLATEAU_WINDOW = (0.6, 0.85)  # where an arm end's plateau is read, in expected half lengths from the centre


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
def sampled_path(kind: str, distance_mm: float, azimuth_deg: float, one_way_s: float, dt_s: float) -> np.ndarray:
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
    spray(field, sampled_path("cross", distance_mm, azimuth_deg, one_way_s, DT_S), temperature_c, humidity_pct,
          areas=areas)
    peak = max(areas)
    snaps = {t: None for t in snapshot_times}
    lifetime = dry_until_gone(field, temperature_c, humidity_pct, peak, limit_s=600.0, snapshots=snaps)
    return {"field": field, "lifetime_s": lifetime, "peak_mm2": peak, "films": snaps}


def single_pass_area_mm2(one_way_s: float, distance_mm: float = 100.0, temperature_c: float = 23.0,
                         humidity_pct: float = 50.0, seed: int = 0, **kw) -> float:
    """Visible area (mm²) right after one one-way pass of 2l at 2l / one_way_s."""
    field = new_field(seed, **kw)
    spray(field, sampled_path("pass", distance_mm, 0.0, one_way_s, DT_S), temperature_c, humidity_pct)
    return field.visible_area_mm2()


def heavy_drying_s(temperature_c: float, humidity_pct: float = 65.0, hold_s: float = HEAVY_HOLD_S,
                   seed: int = 0, **kw) -> float:
    """Drying time (s) of the heavier misting at `temperature_c` (°C), `humidity_pct` (%)."""
    field = new_field(seed, **kw)
    areas: list = []
    spray(field, sampled_path("hold", HEAVY_DISTANCE_MM, 0.0, hold_s, 0.01), temperature_c, humidity_pct,
          dt_s=0.01, areas=areas)
    return dry_until_gone(field, temperature_c, humidity_pct, max(areas), dt_s=0.1)


def far_side_sign(azimuth_deg: float, distance_mm: float) -> int:
    """+1 if the arm's +x end is farther from the nozzle than its -x end, else -1."""
    plate_T_nozzle = invert(plate_pose(azimuth_deg)) @ nozzle_start(distance_mm)
    l_plate = SprayConfig().arm_length_mm / 2 / math.cos(math.radians(azimuth_deg))
    ends = [np.linalg.norm(plate_T_nozzle[:3, 3] * 1e3 - np.array([s * l_plate, 0.0, 0.0])) for s in (-1, 1)]
    return 1 if ends[1] > ends[0] else -1
