"""wiper-sim: the command line.

    wiper-sim run SCENARIO [--set KEY=VALUE ...] [--seed N] [--out DIR] [--video PATH] [--record LOG]
    wiper-sim sweep SCENARIO [--set ...] [--workers N] [--ray [ADDRESS]] --out DIR
    wiper-sim render SCENARIO [--set ...] --out DIR
    wiper-sim replay LOG [--out DIR] [--twin]
    wiper-sim keys

Bad input (a missing or malformed scenario, an unknown key, a value out of range) prints one line naming the
file, the key, the value and what is allowed, and exits with status 2 without writing anything.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from wiper_sim.cli_replay import add_replay_command
from wiper_sim.cli_sweep import add_sweep_command
from wiper_sim.config import ScenarioError, load_scenario, schema_keys
from wiper_sim.hardware.backend import add_hardware_options

EXIT_BAD_INPUT = 2


def _scenario_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="a scenario YAML file (see scenarios/)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scenario key, e.g. --set plate.azimuth_deg=20 (repeatable)")
    parser.add_argument("--seed", type=int, default=None, help="the trial's seed (overrides the scenario's)")


def _load(args) -> object:
    overrides = list(args.overrides)
    if getattr(args, "seed", None) is not None:
        overrides.append(f"seed={args.seed}")
    return load_scenario(args.scenario, overrides)


def cmd_keys(args) -> int:
    for key, f in schema_keys().items():
        meta = f.metadata
        allowed = ", ".join(map(str, meta["choices"])) if meta.get("choices") else (
            f"[{meta['lo']:g}, {meta['hi']:g}]" if meta.get("lo") is not None and meta.get("hi") is not None else "")
        default = f.default if f.default is not None else "unset"
        print(f"{key:32s} {str(default):>10s} {meta.get('unit', ''):8s} {allowed:28s} {meta.get('doc', '')}")
    return 0


def cmd_render(args) -> int:
    scenario = _load(args)
    from wiper_sim.report import render_views

    out = Path(args.out)
    paths = render_views(scenario, out)
    for p in paths:
        print(p)
    return 0


class PhaseProgress:
    """One progress bar per trial phase on stderr (approach, spray, scan, estimate, wipe, ...)."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self.phase = None
        self.bar = None

    def __call__(self, phase: str, fraction: float) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm

        if phase != self.phase:
            self.close()
            self.phase = phase
            self.bar = tqdm(total=100, desc=f"{phase:>14s}", unit="%", leave=True, file=sys.stderr,
                            bar_format="{desc} |{bar}| {n:3.0f}% [{elapsed}]")
        target = int(round(100 * min(max(fraction, 0.0), 1.0)))
        if target > self.bar.n:
            self.bar.update(target - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _default_out(scenario) -> Path:
    return Path("runs") / f"{scenario.name}-seed{scenario.seed}"


def cmd_run(args) -> int:
    import json

    scenario = _load(args)
    out = Path(args.out) if args.out else _default_out(scenario)
    record_path = Path(args.record) if args.record else None
    if record_path is not None and record_path.exists():
        raise ScenarioError("--record", "LOG", str(record_path), "the log exists already; choose a new path")
    from wiper_sim.trial.run import run_trial

    progress = PhaseProgress(enabled=not args.quiet)
    try:
        outcome = run_trial(scenario, progress=progress, record_path=record_path, video_path=args.video)
    finally:
        progress.close()
    out.mkdir(parents=True, exist_ok=True)
    result_path = out / "result.json"
    result_path.write_text(json.dumps(outcome.record, indent=2, default=float) + "\n")
    from wiper_sim.report import trial_pictures

    trial_pictures(outcome, out)
    r = outcome.record
    summary = (f"{r['status']}: azimuth {r['azimuth_true_deg']} deg true, {r['azimuth_est_deg']} estimated; "
               f"normal error {r['normal_error_deg']} deg; alpha {r['alpha_pct']} % (camera), "
               f"{r['alpha_true_pct']} % (true); sim {r['sim_time_s']:.1f} s in {r['wall_time_s']:.1f} s")
    print(summary)
    print(result_path)
    return 0 if r["status"] == "ok" else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wiper-sim", description="MuJoCo digital twin of the Active Vapor wiper")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="one full trial: approach, spray, scan, estimate, align, wipe, score")
    _scenario_args(p)
    p.add_argument("--out", default=None, help="output folder for result.json (default runs/NAME-seedN)")
    p.add_argument("--video", default=None, metavar="PATH", help="also write an mp4 of the trial (slower)")
    p.add_argument("--record", default=None, metavar="LOG", help="record the run to an MCAP log")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_run)
    add_hardware_options(p, _load)  # --hardware CELL.yaml, --i-have-checked-the-cell, --dry-run

    p = sub.add_parser("render", help="write the gripper camera's and the overview camera's PNGs")
    _scenario_args(p)
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("keys", help="list every scenario key with its default, unit and range")
    p.set_defaults(func=cmd_keys)

    add_sweep_command(sub, _scenario_args, _load)
    add_replay_command(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ScenarioError as exc:
        print(f"wiper-sim: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("wiper-sim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
