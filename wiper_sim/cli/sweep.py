"""`wiper-sim sweep`: a scenario's sweep on a process pool or on Ray, resumable.

    wiper-sim sweep SCENARIO [--set KEY=VALUE ...] [--workers N] [--ray [ADDRESS]] --out DIR [--retry-failed]
                    [--trial-timeout SECONDS|auto|none]
"""

from __future__ import annotations

import argparse

from wiper_sim.cli.common import EXIT_FAILED, EXIT_OK, load, overrides, scenario_args


def _positive_workers(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n}: at least 1 worker")
    return n


def _trial_timeout(text: str):
    from wiper_sim.sweep.limits import parse_timeout

    try:
        return parse_timeout(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: seconds (> 0), auto, or 0 / none for no limit") from None


def add_command(sub) -> None:
    """`wiper-sim sweep`: expand the scenario's sweep, validate every trial, run the ones not yet in DIR."""
    p = sub.add_parser("sweep", help="run a scenario's sweep (grid/list) on a process pool or on Ray; resumable",
                       description="Expand the scenario's `sweep:` block into trials, validate all of them, then run "
                                   "those not yet recorded in DIR (results.jsonl/.csv as they finish; "
                                   "results.parquet, summary.json and plots at the end). Re-running resumes.")
    scenario_args(p)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created; a resumed sweep's folder)")
    p.add_argument("--workers", type=_positive_workers, default=1, metavar="N",
                   help="local worker processes (spawned; default 1); with --ray and no ADDRESS, Ray's CPUs")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run on Ray: alone, a local Ray; with ADDRESS (e.g. ray://head:10001 or auto), that cluster")
    p.add_argument("--retry-failed", action="store_true",
                   help="run again the trials recorded as failed, timeout or crashed (a plain re-run skips them)")
    p.add_argument("--trial-timeout", type=_trial_timeout, default="auto", metavar="SECONDS",
                   help="stop a trial still running after this many seconds and record it as timeout (its worker is "
                        "killed and replaced); default auto: per trial, max(600, 20 x its estimated simulated "
                        "seconds, more for a finer physics step or a larger camera); 0 or none: no limit")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)


def cmd_sweep(args) -> int:
    """Plan (validating everything), check DIR, run; exit 0 when every trial is ok, 1 when some is not (failed,
    timeout or crashed) or missing."""
    from wiper_sim.sweep import plan_sweep, run_sweep

    load(args)  # the base scenario with its overrides: the CLI's own checks first
    plan = plan_sweep(args.scenario, overrides(args))
    ray_init = {"num_cpus": args.workers} if args.ray == "local" and args.workers > 1 else {}
    result = run_sweep(plan, args.out, workers=args.workers, use_ray=args.ray is not None,
                       ray_address=None if args.ray in (None, "local") else args.ray, ray_init=ray_init,
                       retry_failed=args.retry_failed, trial_timeout=args.trial_timeout, progress=not args.quiet)
    overall = result.summary["overall"]
    counts = overall["counts_by_status"]
    print(f"{result.n_planned} trials: {result.n_skipped} already done, {result.n_ran} run now; "
          f"{counts['ok']} ok, {counts['failed']} failed, {counts['timeout']} timeout, {counts['crashed']} crashed; "
          f"azimuth RMSE {_deg(overall['rmse_azimuth_deg'])}, normal RMSE {_deg(overall['rmse_normal_deg'])}")
    print(result.out)
    return EXIT_OK if overall["n_failed"] == 0 and not result.summary["missing"] else EXIT_FAILED


def _deg(x) -> str:
    return "n/a" if x is None else f"{x:.2f} deg"
