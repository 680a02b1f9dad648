"""The regulator's contact force under each force profile (config/force_profiles.py, issue #15).

    python benchmarks/force_profiles.py --json > benchmarks/results/force_profiles.json

The wiping phase only, as benchmarks/wiping.py's paper condition (3 mm glass, the wiping normal = the true normal
turned by 5.8°, three regulated round trips, run_wiping on a fresh SimBackend), once per `force.profile` and seed.
force_in_band_frac_true is the share of the physics steps of the strokes whose true pad-plate force lies in the
3-8 N band; force_mean_true_n their mean; force_in_band_frac / force_mean_n the same from the joint-torque estimate
per control tick (what the regulator saw). `worst` is over the seeds.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from wiping import KEYS, _commit, _machine, wipe_direct  # noqa: E402  (benchmarks/wiping.py; sets MUJOCO_GL)

from wiper_sim.config import FORCE_PROFILES  # noqa: E402

EXTRA_KEYS = ("force_mean_true_n", "force_min_n")


def wipe_profile(profile: str, seed: int, error_deg: float = 5.8) -> dict:
    """Regulated wiping (benchmarks/wiping.py wipe_direct) under `profile`; the record's force keys and the fit of
    trial/force_calibration.py, F_est = gain F_n + offset, read from its log line."""
    fits = []
    handler = logging.Handler()
    handler.emit = lambda rec: fits.append(rec.args[:2]) if "force calibration" in rec.msg else None
    logger = logging.getLogger("wiper_sim.trial.force_calibration")
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        out = wipe_direct("regulated", seed, error_deg, [f"force.profile={profile}"], EXTRA_KEYS)
    finally:
        logger.removeHandler(handler)
    keys = [k for k in KEYS if k.startswith(("force", "contact", "safety"))] + list(EXTRA_KEYS)
    return {k: out[k] for k in keys} | {"seed": seed, "wall_time_s": out["wall_time_s"],
                                        "calibration_gain_offset_n": list(fits[0]) if fits else None}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--seeds", default="0,1", help="comma-separated seeds (default 0,1)")
    parser.add_argument("--profiles", default=",".join(FORCE_PROFILES), help="comma-separated force profiles")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    t0 = time.perf_counter()
    profiles = {}
    for profile in args.profiles.split(","):
        runs = [wipe_profile(profile, s) for s in seeds]
        profiles[profile] = {
            "force_in_band_frac_true_worst": min(r["force_in_band_frac_true"] for r in runs),
            "force_mean_true_n_range": [min(r["force_mean_true_n"] for r in runs),
                                        max(r["force_mean_true_n"] for r in runs)],
            "force_max_true_n_worst": max(r["force_max_true_n"] for r in runs),
            "force_in_band_frac_worst": min(r["force_in_band_frac"] for r in runs),
            "runs": runs}
    result = {"command": "python benchmarks/force_profiles.py --json"
                         + (f" --seeds {args.seeds}" if args.seeds != "0,1" else "")
                         + (f" --profiles {args.profiles}" if args.profiles != ",".join(FORCE_PROFILES) else ""),
              "commit": _commit(), "machine": _machine(),
              "condition": "paper glass, wiping normal turned by 5.8 deg, regulated, 3 round trips, seeds "
                           + args.seeds,
              "band_n": [3.0, 8.0], "profiles": profiles, "wall_time_s": time.perf_counter() - t0}
    if args.json:
        print(json.dumps(result, indent=1, default=float))
    else:
        for name, p in profiles.items():
            print(f"{name}: in band (true) {p['force_in_band_frac_true_worst']:.3f}, mean true "
                  f"{p['force_mean_true_n_range']} N, max true {p['force_max_true_n_worst']:.2f} N")


if __name__ == "__main__":
    main()
