"""Sweep throughput: the paper's protocol (18 trials) with 1 and with 2 local workers, into temporary folders.

    python benchmarks/sweep.py [--scenario scenarios/paper_protocol.yaml] [--set KEY=VALUE ...] [--workers 1 2]

Prints one JSON object: the wall time of each run, the speed-up of the largest worker count over 1 worker, whether
the records agree across worker counts (timing fields left out), the trial statuses, the machine and the commands.
Target (DESIGN): `wiper-sim sweep scenarios/paper_protocol.yaml --workers 2` within 5 minutes on the project's
2-core machines, 2 workers at least 1.7x faster than 1. It runs real trials, so it takes minutes; run it on purpose.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def run_once(scenario: str, overrides: list[str], workers: int, out: Path) -> dict:
    """One `wiper-sim sweep` in a subprocess (as a user runs it); its wall time and the records it wrote."""
    cmd = [sys.executable, "-m", "wiper_sim.cli", "sweep", scenario, "--workers", str(workers), "--out", str(out),
           "--quiet"] + [a for o in overrides for a in ("--set", o)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    wall = time.perf_counter() - t0
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()] \
        if (out / "results.jsonl").exists() else []
    return {"workers": workers, "wall_s": round(wall, 2), "rc": proc.returncode, "n_records": len(records),
            "statuses": sorted({str(r.get("status")).split(":", 1)[0] for r in records}),
            "mean_trial_wall_s": round(sum(r.get("wall_time_s") or 0 for r in records) / max(1, len(records)), 2),
            "command": " ".join(["wiper-sim"] + cmd[3:]), "stderr_tail": proc.stderr[-400:] if proc.returncode > 1
            else "", "records": records}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="scenarios/paper_protocol.yaml")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    from wiper_sim.sweep import comparable

    runs = []
    with tempfile.TemporaryDirectory(prefix="wiper_sweep_bench_") as tmp:
        for n in args.workers:
            runs.append(run_once(args.scenario, args.overrides, n, Path(tmp) / f"w{n}"))
    by_id = [{r["trial_id"]: comparable(r) for r in run.pop("records")} for run in runs]
    base = next(r for r in runs if r["workers"] == min(args.workers))
    best = next(r for r in runs if r["workers"] == max(args.workers))
    print(json.dumps({
        "benchmark": "sweep", "scenario": args.scenario, "overrides": args.overrides, "runs": runs,
        "speedup": round(base["wall_s"] / best["wall_s"], 3) if best["wall_s"] else None,
        "records_identical_across_workers": all(d == by_id[0] for d in by_id[1:]),
        "target": {"max_wall_s_at_2_workers": 300, "min_speedup": 1.7},
        "machine": {"host": platform.node(), "cpus": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform()},
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
