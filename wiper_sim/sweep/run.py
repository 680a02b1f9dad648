"""Running a sweep: plan's trials not yet in the output folder, on the chosen runner, each record stored as it
comes, then summary.json, the plots and results.parquet."""

from __future__ import annotations

import json
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from wiper_sim.config import ScenarioError
from wiper_sim.sweep.executors import TrialFn, ray_available, run_local, run_pool, run_ray
from wiper_sim.sweep.limits import trial_limits
from wiper_sim.sweep.plan import SweepPlan
from wiper_sim.sweep.records import json_safe
from wiper_sim.sweep.store import SUMMARY, ResultStore, atomic_write, check_out_dir
from wiper_sim.sweep.summary import status_class, summarize


@dataclass
class SweepResult:
    """What a sweep did: the folder, the planned trials, how many ran now, how many were already done."""

    out: Path
    n_planned: int
    n_skipped: int
    n_ran: int
    summary: dict
    plots: list[str] = field(default_factory=list)


def run_sweep(plan: SweepPlan, out: str | Path, *, workers: int = 1, ray_address: str | None = None,
              use_ray: bool = False, ray_init: dict | None = None, trial_fn: TrialFn | None = None,
              progress: bool = True, retry_failed: bool = False, plots: bool = True,
              trial_timeout: float | str | None = "auto", warn: Callable[[str], None] | None = None) -> SweepResult:
    """Run the trials of `plan` not yet recorded in `out`, appending each record as it finishes.

    workers: processes of the local spawn pool; 0 runs in this process. use_ray (or a ray_address) runs on Ray
    instead (ray_init: extra ray.init arguments, e.g. {"num_cpus": 2}). trial_fn(scenario) -> record replaces the
    twin's trial (a module-level function, so workers can import it). Writes results.jsonl/.csv as trials finish,
    then results.parquet, summary.json and the plots.

    trial_timeout: each trial's wall-clock limit on the pool and on Ray: "auto" (each trial's default,
    wiper_sim.sweep.limits.default_timeout_s), None or 0 (none), or seconds. A trial past it is killed and recorded
    `timeout: ...`; one whose worker dies, `crashed: ...`. Both, like failures, are finished trials: a re-run skips
    them, `retry_failed` runs every trial not recorded ok again. workers=0 has no limit (a trial cannot be stopped
    from inside the process that runs it).
    """
    out = Path(out)
    if (use_ray or ray_address) and not ray_available():
        raise ScenarioError("--ray", "ray", ray_address or "local",
                            "Ray is not installed: pip install 'ray[default]' (the `cluster` extra)")
    warn = warn or (lambda text: print(f"wiper-sim: {text}", file=sys.stderr))
    check_out_dir(out, plan)
    store = ResultStore(out, plan, warn)
    try:
        done = store.open(retry_failed=retry_failed)
        todo = [t for t in plan.trials if t.id not in done]
        limits = trial_limits(todo, trial_timeout)
        bar = _progress_bar(len(plan.trials), len(plan.trials) - len(todo), progress)
        not_ok: Counter = Counter()

        def on_record(record: dict) -> None:
            store.append(record)
            kind = status_class(record.get("status"))
            if kind != "ok":
                not_ok[kind] += 1
            if bar is not None:
                bar.set_postfix_str(" ".join(f"{k} {n}" for k, n in sorted(not_ok.items())), refresh=False)
                bar.update(1)

        try:
            if use_ray or ray_address:
                run_ray(todo, ray_address, dict(ray_init or {}), trial_fn, on_record, limits)
            elif workers <= 0:
                run_local(todo, trial_fn, on_record)
            else:
                run_pool(todo, workers, trial_fn, on_record, limits)
        finally:
            if bar is not None:
                bar.close()
        records = store.ordered_records()
        summary = summarize(plan, records)
        made: list[str] = []
        if plots and records:
            from wiper_sim.sweep.plots import write_plots

            made, notes = write_plots(plan, records, out)
            summary.update(plots=[Path(p).name for p in made], plot_notes=notes)
        atomic_write(out / SUMMARY, (json.dumps(json_safe(summary), indent=1, allow_nan=False) + "\n").encode())
        store.write_parquet()
        return SweepResult(out, len(plan.trials), len(plan.trials) - len(todo), len(todo), summary, made)
    finally:
        store.close()


def _progress_bar(total: int, initial: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc="sweep", unit="trial", file=sys.stderr, dynamic_ncols=True,
                smoothing=0.1)
