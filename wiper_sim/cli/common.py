"""What every command of the CLI shares: the exit codes, the scenario arguments, output folders, result.json,
progress bars, the one-line summary of a trial and the line of where its time went."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from wiper_sim.config import load_scenario

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


def scenario_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="a scenario YAML file (see scenarios/)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scenario key, e.g. --set plate.azimuth_deg=20 (repeatable)")
    parser.add_argument("--seed", type=int, default=None, help="the trial's seed (overrides the scenario's)")


def overrides(args) -> list[str]:
    """The --set overrides, with --seed as `seed=N`."""
    out = list(args.overrides)
    if getattr(args, "seed", None) is not None:
        out.append(f"seed={args.seed}")
    return out


def load(args):
    """The scenario of `args` with its overrides (ScenarioError on bad input: one line, exit 2)."""
    return load_scenario(args.scenario, overrides(args))


def default_out(scenario) -> Path:
    return Path("runs") / f"{scenario.name}-seed{scenario.seed}"


def write_json(path: Path, data: dict) -> Path:
    """Write `data` as JSON atomically (a .partial file renamed), so a killed run leaves no half file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(json.dumps(data, indent=2, default=float) + "\n")
    os.replace(tmp, path)
    return path


def fail(command: str, message: str) -> int:
    print(f"wiper-sim {command}: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _fmt(value, unit: str, digits: int) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}{unit}"


def trial_summary(record: dict) -> str:
    """One line a person can read: the status, the true and estimated angles (0.01°), the normal error, α
    (0.1 %), the force figures and the time."""
    parts = [record.get("status", "?")]
    if record.get("azimuth_true_deg") is not None:
        parts.append(f"plate azimuth {_fmt(record['azimuth_true_deg'], '°', 2)}, elevation "
                     f"{_fmt(record.get('elevation_true_deg'), '°', 2)}")
    parts.append(f"estimated {_fmt(record.get('azimuth_est_deg'), '°', 2)}, "
                 f"{_fmt(record.get('elevation_est_deg'), '°', 2)} ({record.get('estimator') or 'no estimate'})")
    if record.get("normal_error_deg") is not None:
        parts.append(f"normal error {_fmt(record['normal_error_deg'], '°', 2)}")
    if record.get("wipe_normal_choice") == "model_beyond_claim":
        # the trial wiped along a fit the estimator did not vouch for (trial/run._wipe_normal)
        off = record.get("wipe_normal_error_deg")
        parts.append("wiped along the model's fit beyond its claim" + ("" if off is None else f", {off:.2f}° off"))
    if record.get("alpha_pct") is not None or record.get("alpha_true_pct") is not None:
        parts.append(f"wiped α {_fmt(record.get('alpha_pct'), ' %', 1)} (camera), "
                     f"{_fmt(record.get('alpha_true_pct'), ' %', 1)} (true)")
    if record.get("force_in_band_frac") is not None:
        parts.append(f"force in 3-8 N band {_fmt(100.0 * record['force_in_band_frac'], ' %', 1)} of the time")
    if record.get("sim_time_s") is not None and record.get("wall_time_s"):
        parts.append(f"sim {record['sim_time_s']:.1f} s in {record['wall_time_s']:.1f} s")
    return "; ".join(parts)


def time_breakdown(record: dict) -> str | None:
    """Where the trial's wall time went, one line: seconds per phase (`phase_wall_s`), then the camera's median
    render time per frame when its frames carried one. None when the record has no phase times."""
    phases = record.get("phase_wall_s")
    if not phases:
        return None
    line = "time: " + ", ".join(f"{name.replace('_', ' ')} {seconds:.1f} s" for name, seconds in phases.items())
    render = record.get("render_ms_per_frame")
    if render is not None:
        capture = record.get("capture_ms_per_frame")
        line += f"; render {render:.0f} ms/frame"
        if capture is not None:
            line += f", capture {capture:.0f} ms/frame"
        line += f" ({record.get('render_frames', 0)} frames)"
    return line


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
