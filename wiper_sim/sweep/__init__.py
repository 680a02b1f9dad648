"""Many trials: a scenario's `sweep:` block expanded into trials, run on a local process pool or on Ray.

    plan = plan_sweep("scenarios/paper_protocol.yaml", ["camera.width=640"])   # validates every trial first
    result = run_sweep(plan, "runs/protocol", workers=2)                        # or ray_address="local"

Expansion: `grid: {key: [values]}` is the Cartesian product (keys in file order, the last varying fastest);
`list: [{key: value}, ...]` is explicit rows; with both, each list row is combined with every grid point. Each
trial is the base scenario, then the `--set` overrides, then its row; its id is a hash of its resolved parameters
(every schema key except `name` and `description`), its name a readable `base:key=value,...`.

Files in the output folder (the JSON, CSV and Parquet formats only):
    sweep.json      the manifest: the resolved base scenario, the overrides, every trial's id, name and row; a
                    folder that holds another sweep's manifest is refused rather than mixed
    results.jsonl   one JSON line per finished trial (the full record plus trial_id, trial_name, params, started_at,
                    finished_at, worker), appended with ONE os.write to an O_APPEND fd and fsynced: a kill can at
                    worst leave a partial last line, which a resumed run drops (and says so)
    results.csv     the same records flattened (nested dicts with dots, lists as JSON), one row per trial; a view
                    rebuilt from results.jsonl on start and whenever a record brings new columns
    results.parquet the flattened table, written at the end
    summary.json    trials counted by status (ok, failed, timeout, crashed); RMSE of azimuth, elevation and normal
                    angle, mean and least alpha, safety stops and trials with the true force in band per material,
                    background, mode and the normal the wipe went along (wipe_normal_choice)
    *.png           plots (see wiper_sim.sweep.plots)

Re-running the same sweep into the same folder resumes: trials whose id is in results.jsonl are not run again.
A trial that does not end ok is recorded and the sweep goes on; its status says how (summary.count_by_status):
`refused: ...` or `error: ...` (failed: the trial stopped itself, or raised), `timeout: trial exceeded N s` (still
running at its limit, `--trial-timeout`, default limits.default_timeout_s: its worker is killed and replaced) and
`crashed: worker killed by SIGSEGV (signal 11)` (its worker process died under it: a new one takes its place).
All of them are finished trials to a re-run; `--retry-failed` runs them again. Determinism: a trial depends only
on its scenario; the worker re-seeds Python's and NumPy's global generators from the trial's seed before each
trial, so nothing left by an earlier trial in a reused worker leaks in.

Modules: plan (expansion, ids, names, validation), store (the output folder), records (JSON-safe and flattened
records), summary (summary.json, status classes), limits (the per-trial time limit), executors (one trial; the
in-process, process-pool and Ray runners), run (run_sweep), plots. They import each other by module, never
through this package.
"""

from __future__ import annotations

from wiper_sim.sweep.executors import (TrialFn, crash_status, execute_trial, failure_record, ray_available, real_trial,
                                       timeout_status)
from wiper_sim.sweep.limits import default_timeout_s, estimated_sim_s, parse_timeout, trial_limits
from wiper_sim.sweep.plan import (MANIFEST_FORMAT, NON_PHYSICAL_KEYS, SweepPlan, Trial, expand_rows, flat_scenario,
                                  plan_sweep, trial_id, trial_name)
from wiper_sim.sweep.records import LEAD_COLUMNS, TIMING_KEYS, comparable, flatten, json_safe
from wiper_sim.sweep.run import SweepResult, run_sweep
from wiper_sim.sweep.store import (LOCK, MANIFEST, RESULTS_CSV, RESULTS_JSONL, RESULTS_PARQUET, SUMMARY, ResultStore,
                                   check_out_dir, csv_columns, latest_by_id, read_jsonl)
from wiper_sim.sweep.summary import STATUS_CLASSES, count_by_status, group_stats, status_class, summarize, trial_value

__all__ = [
    "LEAD_COLUMNS", "LOCK", "MANIFEST", "MANIFEST_FORMAT", "NON_PHYSICAL_KEYS", "RESULTS_CSV", "RESULTS_JSONL",
    "RESULTS_PARQUET", "STATUS_CLASSES", "SUMMARY", "TIMING_KEYS", "ResultStore", "SweepPlan", "SweepResult", "Trial",
    "TrialFn", "check_out_dir", "comparable", "count_by_status", "crash_status", "csv_columns", "default_timeout_s",
    "estimated_sim_s", "execute_trial", "expand_rows", "failure_record", "flat_scenario", "flatten", "group_stats",
    "json_safe", "latest_by_id", "parse_timeout", "plan_sweep", "ray_available", "read_jsonl", "real_trial",
    "run_sweep", "status_class", "summarize", "timeout_status", "trial_id", "trial_limits", "trial_name",
    "trial_value",
]
