"""Speed of whole trials, of a sweep and of a video trial, as a user runs them, with where the time goes.

    python benchmarks/trial_speed.py [--json] [--quick] [--scenario scenarios/paper_mirror.yaml]

trial_rtf_1core: simulated seconds per wall second of the default trial (`wiper-sim run SCENARIO`), the process
  pinned to one core (os.sched_setaffinity); the trial's own `sim_time_s / wall_time_s` from its result.json.
trial_rtf_2core: the same trial on two cores.
video_rtf: the same trial with `--video` (default profile) on two cores: `sim_time_s` over the process's wall
  time less its start-up (the film is composed and encoded after the trial, so the trial's own wall time misses it).
sweep_paper_2workers_s: wall seconds of `wiper-sim sweep scenarios/paper_protocol.yaml --workers 2`;
  sweep_speedup_2v1: the same sweep's wall time with 1 worker over that with 2 (not with --quick).
physics_rtf: benchmarks/physics.py's physics_rtf (the cell with the arm's sensing and IK servo, one core);
  raw_step_rtf: bare mj_step of the same model from the same pose in the same run (its ratio is physics_ratio);
  replay_step_rtf: bare mj_step replaying that motion's own actuator commands from its start (replay_matches:
  it ends in the same state, bit for bit): the most physics_rtf could reach with no Python around the step
  (replay_ratio: replay_step_rtf / raw_step_rtf; the moving arm's step costs more than the resting one's).
Every trial entry carries its command, its record's `phase_wall_s`, `render_ms_per_frame` and `capture_ms_per_frame`.
Targets (issue 14): trial_rtf_1core >= 3, trial_rtf_2core >= 4, sweep_paper_2workers_s <= 200 with
sweep_speedup_2v1 >= 1.8, video_rtf >= 1, physics_rtf >= 0.5 raw_step_rtf. It runs real trials: minutes
(--quick: no sweep, about 5 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(REPO))

from physics import physics_and_replay_rtf  # noqa: E402  (benchmarks/physics.py)

TARGETS = {"trial_rtf_1core": ">= 3", "trial_rtf_2core": ">= 4", "sweep_paper_2workers_s": "<= 200",
           "sweep_speedup_2v1": ">= 1.8", "video_rtf": ">= 1", "physics_rtf": ">= 0.5 * raw_step_rtf"}


def commit() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO,
                               capture_output=True, text=True).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except OSError:
        return "unknown"


def machine() -> dict:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu_model": model, "cores": os.cpu_count(), "cores_usable": len(os.sched_getaffinity(0)),
            "host": platform.node(), "platform": platform.platform(), "python": platform.python_version()}


def _cores(n: int) -> set[int]:
    usable = sorted(os.sched_getaffinity(0))
    if n > len(usable):
        raise SystemExit(f"trial_speed: {n} cores asked, this process may use {len(usable)} ({usable})")
    return set(usable[:n])


def _run(args: list[str], cores: int) -> tuple[subprocess.CompletedProcess, float]:
    pinned = _cores(cores)
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "wiper_sim", *args], cwd=REPO, env=env, capture_output=True,
                          text=True, preexec_fn=lambda: os.sched_setaffinity(0, pinned))
    return proc, time.perf_counter() - t0


def startup_s(cores: int) -> float:
    """Wall seconds of a process that imports the CLI and what a trial imports, and exits (median of 3)."""
    code = "import wiper_sim.cli, wiper_sim.app.twin, wiper_sim.report.video, cv2, mujoco, scipy.optimize"
    pinned = _cores(cores)
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True,
                       env=dict(os.environ, PYTHONPATH=str(REPO)), preexec_fn=lambda: os.sched_setaffinity(0, pinned))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def trial(scenario: str, cores: int, out: Path, extra: list[str] = ()) -> dict:
    """One `wiper-sim run` in a subprocess pinned to `cores` cores: its record's speed figures."""
    args = ["run", scenario, "--out", str(out), "--quiet", *extra]
    proc, wall = _run(args, cores)
    entry = {"command": " ".join(["wiper-sim", *args]) + (f"  (pinned to {cores} core{'s' * (cores > 1)})"),
             "cores": cores, "rc": proc.returncode, "process_wall_s": round(wall, 2)}
    result = out / "result.json"
    if not result.exists():
        entry["error"] = (proc.stderr or proc.stdout)[-600:]
        return entry
    record = json.loads(result.read_text())
    sim, trial_wall = record.get("sim_time_s"), record.get("wall_time_s")
    entry.update(status=record.get("status"), sim_time_s=round(sim, 3), wall_time_s=round(trial_wall, 2),
                 rtf=round(sim / trial_wall, 3), phase_wall_s=record.get("phase_wall_s"),
                 render_ms_per_frame=record.get("render_ms_per_frame"),
                 capture_ms_per_frame=record.get("capture_ms_per_frame"),
                 perception_ms_per_frame=record.get("perception_ms_per_frame"),
                 normal_error_deg=record.get("normal_error_deg"), alpha_true_pct=record.get("alpha_true_pct"))
    return entry


def sweep(scenario: str, workers: int, out: Path) -> dict:
    args = ["sweep", scenario, "--workers", str(workers), "--out", str(out), "--quiet"]
    proc, wall = _run(args, len(os.sched_getaffinity(0)))
    rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()] \
        if (out / "results.jsonl").exists() else []
    return {"command": " ".join(["wiper-sim", *args]), "workers": workers, "rc": proc.returncode,
            "wall_s": round(wall, 2), "n_records": len(rows),
            "statuses": sorted({str(r.get("status")).split(":", 1)[0] for r in rows}),
            "mean_trial_wall_s": round(statistics.mean([r.get("wall_time_s") or 0.0 for r in rows]), 2)
            if rows else None}


def raw_step_rtf(sim_seconds: float = 5.0) -> float:
    """Bare mj_step of the cell's model (the same build as physics_rtf's), from the same start pose."""
    import mujoco

    from wiper_sim.config import load_scenario
    from wiper_sim.sim.arm import SimArm
    from wiper_sim.sim.world import SimWorld
    from wiper_sim.trial.poses import spray_start_pose

    world = SimWorld(load_scenario())
    arm = SimArm(world)
    arm.reset_to(arm.solve_ik(spray_start_pose(world.cell.world_T_stage, 0.1), "nozzle"))
    steps = int(round(sim_seconds / world.model.opt.timestep))
    t0 = time.perf_counter()
    mujoco.mj_step(world.model, world.data, nstep=steps)
    return steps * world.model.opt.timestep / (time.perf_counter() - t0)


def physics(rounds: int = 3) -> dict:
    """physics_rtf, replay_step_rtf and raw_step_rtf interleaved in this process, pinned to one core; medians."""
    saved = os.sched_getaffinity(0)
    os.sched_setaffinity(0, _cores(1))
    try:
        full, replay, raw, matches, load = [], [], [], [], []
        for _ in range(rounds):
            run = physics_and_replay_rtf(3.0)
            full.append(run["physics_rtf"])
            replay.append(run["replay_step_rtf"])
            matches.append(run["replay_matches"])
            load.append(run["kernel_load_s"])
            raw.append(raw_step_rtf(3.0))
    finally:
        os.sched_setaffinity(0, saved)
    med = {name: statistics.median(values) for name, values in (("full", full), ("replay", replay), ("raw", raw))}
    return {"physics_rtf": round(med["full"], 2), "raw_step_rtf": round(med["raw"], 2),
            "physics_ratio": round(med["full"] / med["raw"], 3),
            "replay_step_rtf": round(med["replay"], 2), "replay_matches": all(matches),
            "replay_ratio": round(med["replay"] / med["raw"], 3),
            "kernel_load_s": round(load[0], 3),  # the process's first load of the compiled per-step code
            "rounds": {"physics_rtf": [round(x, 2) for x in full], "replay_step_rtf": [round(x, 2) for x in replay],
                       "raw_step_rtf": [round(x, 2) for x in raw]}}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quick", action="store_true", help="no sweep (about 5 minutes on 2 cores)")
    parser.add_argument("--scenario", default="scenarios/paper_mirror.yaml")
    parser.add_argument("--sweep-scenario", default="scenarios/paper_protocol.yaml")
    parser.add_argument("--no-video", action="store_true", help="leave the video trial out")
    args = parser.parse_args()
    if len(os.sched_getaffinity(0)) < 2:
        parser.error("needs two usable cores (trial_rtf_2core, the sweep's 2 workers)")

    result: dict = {"benchmark": "trial_speed", "command": " ".join(["python", *sys.argv]), "commit": commit(),
                    "machine": machine(), "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "quick": args.quick}
    trials = {}
    with tempfile.TemporaryDirectory(prefix="wiper_trial_speed_") as tmp:
        tmp = Path(tmp)
        trials["1core"] = trial(args.scenario, 1, tmp / "t1")
        trials["2core"] = trial(args.scenario, 2, tmp / "t2")
        if not args.no_video:
            start = startup_s(2)
            video = trial(args.scenario, 2, tmp / "tv", ["--video", str(tmp / "tv" / "trial.mp4")])
            video["startup_s"] = round(start, 2)
            mp4 = tmp / "tv" / "trial.mp4"
            video["video_bytes"] = mp4.stat().st_size if mp4.exists() else None
            if "sim_time_s" in video:
                video["video_rtf"] = round(video["sim_time_s"] / max(video["process_wall_s"] - start, 1e-6), 3)
            trials["video"] = video
        sweeps = {}
        if not args.quick:
            sweeps["2workers"] = sweep(args.sweep_scenario, 2, tmp / "s2")
            sweeps["1worker"] = sweep(args.sweep_scenario, 1, tmp / "s1")
    result.update(physics())
    result["trial_rtf_1core"] = trials["1core"].get("rtf")
    result["trial_rtf_2core"] = trials["2core"].get("rtf")
    result["video_rtf"] = trials.get("video", {}).get("video_rtf")
    if sweeps:
        result["sweep_paper_2workers_s"] = sweeps["2workers"]["wall_s"]
        result["sweep_speedup_2v1"] = round(sweeps["1worker"]["wall_s"] / sweeps["2workers"]["wall_s"], 3)
    else:
        result["sweep_paper_2workers_s"] = result["sweep_speedup_2v1"] = None
    result["trials"] = trials
    result["sweeps"] = sweeps
    result["targets"] = TARGETS
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        for key in ("trial_rtf_1core", "trial_rtf_2core", "video_rtf", "sweep_paper_2workers_s", "sweep_speedup_2v1",
                    "physics_rtf", "replay_step_rtf", "raw_step_rtf"):
            print(f"{key}: {result[key]}  (target {TARGETS.get(key, '-')})")
        for name, entry in trials.items():
            print(f"{name}: {entry.get('phase_wall_s')}; render {entry.get('render_ms_per_frame')} ms/frame")
    ok = all(t.get("status") == "ok" for t in trials.values()) and all(s["rc"] == 0 for s in sweeps.values())
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
