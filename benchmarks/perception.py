"""The speed benchmark of the perception package, on synthetic misted-cross views.

The views come from `wiper_sim.perception.synthetic` (SyntheticScene: a misted cross on a tilted plate, projected
through the pinhole camera over a plain wall or a scikit-image photo, independently of MuJoCo), the generator the
perception tests use too.

    python benchmarks/perception.py --json      # one JSON object: median ms per 1280x720 frame per method
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402

from wiper_sim.perception.synthetic import INTRINSICS, WORLD_T_STAGE, SyntheticScene, camera_pose  # noqa: E402


def photo(name: str) -> np.ndarray | None:
    """A background photo from scikit-image's bundled data by name; None for "plain" (a shaded wall)."""
    if name == "plain":
        return None
    import skimage.data

    return getattr(skimage.data, name)()


# ------------------------------------------------------------------------------------------------ benchmark


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1000.0)


def run_benchmark(repeats: int = 5, full_grabcut: bool = True) -> dict:
    """Median ms per 1280x720 frame on one core, and the F-scores on the same synthetic frames."""
    from wiper_sim.perception.cross import measure_cross
    from wiper_sim.perception.metrics import fscore
    from wiper_sim.perception.segment import (SegmentContext, expected_cross_rect, mist_texture, segment,
                                              segment_grabcut)

    cv2.setNumThreads(1)
    cases = {"plain_glass_az20_psi12": ("plain", "glass", 20.0, 12.0),
             "coffee_glass_az20_psi12": ("coffee", "glass", 20.0, 12.0),
             "chelsea_glass_az0_psi12": ("chelsea", "glass", 0.0, 12.0),
             "rocket_mirror_az20_psi12": ("rocket", "mirror", 20.0, 12.0),
             "astronaut_mirror_az20_psi12": ("astronaut", "mirror", 20.0, 12.0)}
    out = {"ms_per_frame": {}, "fscore": {}}
    timing_ctx = None
    for name, (bg, material, az, psi) in cases.items():
        scene = SyntheticScene(azimuth_deg=az, photo=photo(bg), material=material, seed=1)
        t_ref, t_cam = camera_pose(0.0), camera_pose(np.deg2rad(psi))
        ref, _ = scene.render(t_ref, mist=False)
        img, truth = scene.render(t_cam)
        ctx = SegmentContext(reference=ref, rect=expected_cross_rect(INTRINSICS, t_cam, WORLD_T_STAGE, 50.0),
                             intrinsics=INTRINSICS, world_T_cam=t_cam, world_T_ref=t_ref)
        out["fscore"][name] = {m: round(fscore(segment(m, img, ctx), truth), 3) for m in ("grabcut", "diff", "diff_grabcut")}
        if name == "coffee_glass_az20_psi12":
            timing_ctx = (img, ctx, truth)
    img, ctx, truth = timing_ctx
    ms = out["ms_per_frame"]
    for m in ("grabcut", "diff", "diff_grabcut"):
        ms[m] = round(_median_ms(lambda: segment(m, img, ctx), repeats), 1)
    mask = segment("diff", img, ctx)
    ms["measure_cross"] = round(_median_ms(lambda: measure_cross(mask, INTRINSICS, depth_m=0.1), repeats), 1)
    ms["diff+measure_cross"] = round(ms["diff"] + ms["measure_cross"], 1)
    # What the trial does per frame (trial.active_vapor.analyse_frame): segment, measure, and the mist texture the
    # model estimator registers across views.
    ms["mist_texture"] = round(_median_ms(lambda: mist_texture(img, ctx.reference, mask, ctx), repeats), 1)
    ms["diff+measure_cross+mist_texture"] = round(ms["diff+measure_cross"] + ms["mist_texture"], 1)
    if full_grabcut:
        ms["grabcut_full_resolution_paper"] = round(
            _median_ms(lambda: segment_grabcut(img, ctx.rect, 3, 1.0), 1), 1)
        out["fscore"]["coffee_glass_az20_psi12"]["grabcut_full_resolution_paper"] = round(
            fscore(segment_grabcut(img, ctx.rect, 3, 1.0), truth), 3)
    out["notes"] = ("grabcut/diff_grabcut at SegmentContext.grabcut_scale=0.25 unless named full resolution; "
                    "timings on the coffee case; frames rendered by wiper_sim.perception.synthetic.SyntheticScene")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-full-grabcut", action="store_true", help="skip the ~10 s full-resolution GrabCut")
    args = ap.parse_args(argv)
    result = run_benchmark(args.repeats, not args.no_full_grabcut)
    result["machine"] = {"platform": platform.platform(), "python": platform.python_version(),
                         "cpu_count": os.cpu_count(), "cv2": cv2.__version__, "threads": 1}
    result["command"] = " ".join(["python", *sys.argv])
    if args.json:
        print(json.dumps(result))
    else:
        print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
