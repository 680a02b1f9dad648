"""Per-call costs of the hot kernels that run every control tick or every frame (median ms, one core).

    python benchmarks/kernels.py --json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np


def median_ms(fn, repeats: int = 200) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1000.0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true")
    parser.parse_args()
    from wiper_sim.config import InkConfig
    from wiper_sim.perception.metrics import fscore
    from wiper_sim.sim.ink import InkField

    rng = np.random.default_rng(1)
    ink = InkField(300.0, 1.0, InkConfig(), np.random.default_rng(0))
    points = np.array([0.0, -60.0]) + rng.uniform(-25, 25, (10, 2)) * [1.0, 0.7]
    forces, vel, half = np.full(10, 0.5), np.tile([50.0, 3.0], (10, 1)), np.array([6.0, 5.0])
    a = rng.random((720, 1280)) > 0.5
    b = rng.random((720, 1280)) > 0.5
    result = {
        "command": " ".join(["python", *sys.argv]),
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count()},
        "ink_wipe_step_10_points_ms": median_ms(lambda: ink.wipe(points, forces, vel, half, 0.002)),
        "fscore_720p_ms": median_ms(lambda: fscore(a, b), repeats=30),
        "targets": {"ink_wipe_step_10_points_ms": "< 1", "fscore_720p_ms": "< 3"},
    }
    print(json.dumps(result, indent=2) if parser.parse_args().json else result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
