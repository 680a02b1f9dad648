"""`wiper-sim run SCENARIO`: one full trial on the twin, or with --dry-run / --hardware CELL.yaml on the cell.

    wiper-sim run SCENARIO [--set KEY=VALUE ...] [--seed N] [--out DIR] [--video PATH [--video-profile fast|quality]] [--record LOG]
    wiper-sim run SCENARIO --dry-run [--hardware CELL.yaml] [--out DIR]
    wiper-sim run SCENARIO --hardware CELL.yaml --i-have-checked-the-cell [--record LOG] [--out DIR]

Writes DIR/result.json (default runs/NAME-seedN) and the trial's pictures, and prints one readable line and
where the trial's wall time went (per phase, and the camera's render time per frame).
"""

from __future__ import annotations

import sys
from pathlib import Path

from wiper_sim.cli.common import (EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, PhaseProgress, default_out, load,
                                  scenario_args, time_breakdown, trial_summary, write_json)
from wiper_sim.config import ScenarioError
from wiper_sim.hardware.backend import ENABLE_FLAG


def add_command(sub) -> None:
    p = sub.add_parser("run", help="one full trial: approach, spray, scan, estimate, align, wipe, score")
    scenario_args(p)
    p.add_argument("--out", default=None, help="output folder for result.json (default runs/NAME-seedN)")
    p.add_argument("--video", default=None, metavar="PATH", help="also write an mp4 of the trial (slower)")
    p.add_argument("--video-profile", default=None, choices=("fast", "quality"),
                   help="how the video is rendered: fast (the default: no multisampling, no shadows) or quality")
    p.add_argument("--record", default=None, metavar="LOG", help="record the run to an MCAP log")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--hardware", default=None, metavar="CELL.yaml",
                   help="run on the real cell described in CELL.yaml (docs/hardware.md)")
    p.add_argument(ENABLE_FLAG, dest="hardware_enabled", action="store_true",
                   help="confirm that the cell is checked and clear: without it the real robot is never commanded")
    p.add_argument("--dry-run", action="store_true",
                   help="plan the motion (approach, spray, scan) against a virtual arm, write plan.json and "
                        "plan.png to --out, move nothing")
    p.set_defaults(func=cmd_run)


def cmd_run(args) -> int:
    scenario = load(args)
    out = Path(args.out) if args.out else default_out(scenario)
    if args.dry_run:
        return _dry_run(args, scenario, out)
    record_path = Path(args.record) if args.record else None
    if record_path is not None and record_path.exists():
        raise ScenarioError("--record", "LOG", str(record_path), "the log exists already; choose a new path")
    if args.video_profile is not None and args.video is None:
        raise ScenarioError("--video-profile", "PROFILE", args.video_profile, "it needs --video PATH")
    if args.hardware is not None:
        return _hardware_run(args, scenario, out, record_path)
    from wiper_sim.app.twin import run_trial

    progress = PhaseProgress(enabled=not args.quiet)
    try:
        outcome = run_trial(scenario, progress=progress, record_path=record_path, video_path=args.video,
                            video_profile=args.video_profile or "fast")
    finally:
        progress.close()
    result_path = write_json(out / "result.json", outcome.record)
    from wiper_sim.report.pictures import trial_pictures

    trial_pictures(outcome, out)
    print(trial_summary(outcome.record))
    _print_breakdown(outcome.record)
    print(result_path)
    return EXIT_OK if outcome.record["status"] == "ok" else EXIT_FAILED


def _print_breakdown(record: dict) -> None:
    line = time_breakdown(record)
    if line is not None:
        print(line)


def _dry_run(args, scenario, out: Path) -> int:
    from wiper_sim.app.dry_run import dry_run_plan
    from wiper_sim.hardware.cell import CellConfigError

    try:
        result = dry_run_plan(scenario, out, args.hardware)
    except (CellConfigError, FileExistsError) as exc:
        print(f"wiper-sim run: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"dry run: {result['status']}; {result['n_setpoints']} set-points over {result['duration_s']:.1f} s")
    print(result["plan_json"])
    if result["plan_png"]:
        print(result["plan_png"])
    return EXIT_OK if result["status"].startswith("ok") else EXIT_FAILED


def _hardware_run(args, scenario, out: Path, record_path: Path | None) -> int:
    from wiper_sim.app.hardware_run import run_hardware_trial
    from wiper_sim.hardware.cell import CellConfigError
    from wiper_sim.hardware.safety import HardwareNotEnabledError

    progress = PhaseProgress(enabled=not args.quiet)
    try:
        outcome = run_hardware_trial(scenario, args.hardware, enable=args.hardware_enabled,
                                     record_path=record_path, progress=progress)
    except (HardwareNotEnabledError, CellConfigError, FileExistsError) as exc:
        print(f"wiper-sim run: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        progress.close()
    result_path = write_json(out / "result.json", outcome.record)
    print(trial_summary(outcome.record) + " (hardware)")
    _print_breakdown(outcome.record)
    print(result_path)
    return EXIT_OK if outcome.record["status"] == "ok" else EXIT_FAILED
