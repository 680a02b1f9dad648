"""Run the Active Vapor phase on the twin and save the scan to an .npz, for offline perception work.

    MUJOCO_GL=egl python tools/dump_scan.py OUT.npz [--set plate.azimuth_deg=20 --set seed=0 ...]

Saved (plain arrays, no pickle; load with `np.load(path)` and `load_dump(path)`):
- frames_image (N, H, W, 3) uint8 RGB, frames_world_T_cam (N, 4, 4) m, frames_stamp_s (N,) s: the arc scan;
- refs_image, refs_world_T_cam, refs_stamp_s: the dry reference scan (same arcs, no mist), possibly empty;
- reference_image, reference_world_T_cam, reference_stamp_s: the start-pose frame before spraying;
- intrinsics (6,) = width, height, fx, fy, cx, cy (px); world_T_stage (4, 4) m;
- overrides: the --set strings; scenario_json: the full scenario as JSON;
- estimate_json: the trial's own estimates (for comparison);
- SCORING TRUTH ONLY (perception must never read these): truth_masks (N, H, W) bool (all False where the twin had
  no mask), truth_mask_present (N,) bool, truth_azimuth_deg, truth_elevation_deg, truth_normal_stage (3,).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np


def _estimate_dict(est) -> dict:
    return {"valid": bool(est.valid), "reason": est.reason, "azimuth_deg": float(est.azimuth_deg),
            "elevation_deg": float(est.elevation_deg), "uncertainty_deg": float(est.uncertainty_deg),
            "n_valid_frames": int(est.n_valid_frames), "flags": list(est.flags)}


def dump(path: str, overrides: list[str]) -> dict:
    """Run one vapor phase with `overrides` and write the .npz at `path`; returns a short summary."""
    import cv2

    cv2.setNumThreads(1)
    from wiper_sim.config import load_scenario
    from wiper_sim.sim.backend import SimBackend
    from wiper_sim.trial.active_vapor import run_active_vapor
    from wiper_sim.robot.devices import Devices

    scenario = load_scenario(None, overrides)
    backend = SimBackend(scenario, with_ink=False)
    try:
        stage = backend.world.cell.world_T_stage
        devices = Devices(backend.arm, backend.humidifier, backend.camera, backend.clock)
        t0 = time.perf_counter()
        result = run_active_vapor(devices, scenario, stage)
        wall = time.perf_counter() - t0
        frames = [a.frame for a in result.analyses]
        refs = result.references
        k = frames[0].intrinsics
        h, w = k.height, k.width
        truths = [backend.truth.mist_mask(f) for f in frames]
        present = np.array([t is not None for t in truths], bool)
        masks = np.zeros((len(frames), h, w), bool)
        for i, t in enumerate(truths):
            if t is not None:
                masks[i] = t
        az, el = backend.truth.angles_deg()

        def stack(fs, attr, shape, dtype):
            return np.stack([getattr(f, attr) for f in fs]).astype(dtype) if fs else np.zeros((0, *shape), dtype)

        np.savez_compressed(
            path,
            frames_image=stack(frames, "image", (h, w, 3), np.uint8),
            frames_world_T_cam=stack(frames, "world_T_cam", (4, 4), np.float64),
            frames_stamp_s=np.array([f.stamp_s for f in frames], float),
            refs_image=stack(refs, "image", (h, w, 3), np.uint8),
            refs_world_T_cam=stack(refs, "world_T_cam", (4, 4), np.float64),
            refs_stamp_s=np.array([f.stamp_s for f in refs], float),
            reference_image=result.reference.image, reference_world_T_cam=result.reference.world_T_cam,
            reference_stamp_s=np.float64(result.reference.stamp_s),
            intrinsics=np.array([k.width, k.height, k.fx, k.fy, k.cx, k.cy], float),
            world_T_stage=np.asarray(stage, float),
            overrides=np.array(overrides, dtype=str),
            scenario_json=np.array(json.dumps(scenario.to_dict(), default=str)),
            estimate_json=np.array(json.dumps({"paper": _estimate_dict(result.estimate_paper),
                                               "model": _estimate_dict(result.estimate_model)})),
            # ---- scoring truth only ----
            truth_masks=masks, truth_mask_present=present, truth_azimuth_deg=np.float64(az),
            truth_elevation_deg=np.float64(el), truth_normal_stage=np.asarray(backend.truth.normal_stage(), float),
        )
        return {"path": path, "frames": len(frames), "refs": len(refs), "wall_s": round(wall, 1),
                "paper": _estimate_dict(result.estimate_paper), "model": _estimate_dict(result.estimate_model)}
    finally:
        backend.close()


def load_dump(path: str):
    """(scenario, frames, references, reference, world_T_stage, truth dict) from a dump; frames as robot Frames."""
    from wiper_sim.config import load_scenario
    from wiper_sim.geometry import CameraIntrinsics
    from wiper_sim.robot.interfaces import Frame

    d = np.load(path, allow_pickle=False)
    w, h, fx, fy, cx, cy = d["intrinsics"]
    k = CameraIntrinsics(int(w), int(h), float(fx), float(fy), float(cx), float(cy))
    overrides = [str(o) for o in d["overrides"]]
    scenario = load_scenario(None, overrides)

    def frames(prefix):
        return [Frame(img, float(t), T, k, meta={"index": i})
                for i, (img, T, t) in enumerate(zip(d[f"{prefix}_image"], d[f"{prefix}_world_T_cam"],
                                                    d[f"{prefix}_stamp_s"]))]

    reference = Frame(d["reference_image"], float(d["reference_stamp_s"]), d["reference_world_T_cam"], k)
    truth = {"masks": d["truth_masks"], "present": d["truth_mask_present"],
             "azimuth_deg": float(d["truth_azimuth_deg"]), "elevation_deg": float(d["truth_elevation_deg"]),
             "normal_stage": d["truth_normal_stage"]}
    return scenario, frames("frames"), frames("refs"), reference, np.asarray(d["world_T_stage"]), truth


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", help="the .npz to write")
    parser.add_argument("--set", dest="overrides", action="append", default=[], help="scenario override key=value")
    args = parser.parse_args()
    print(json.dumps(dump(args.out, args.overrides), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
