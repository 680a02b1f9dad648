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
    summary.json    RMSE of azimuth, elevation and normal angle and mean alpha per material, background and mode
    *.png           plots (see wiper_sim.sweep.plots)

Re-running the same sweep into the same folder resumes: trials whose id is in results.jsonl are not run again.
A trial that fails (an error status, an exception, even a worker process that dies) is recorded and the sweep goes
on. Determinism: a trial depends only on its scenario; the worker re-seeds Python's and NumPy's global generators
from the trial's seed before each trial, so nothing left by an earlier trial in a reused worker leaks in.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import io
import itertools
import json
import math
import multiprocessing
import os
import random
import socket
import sys
import time
import traceback
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from wiper_sim.config import Scenario, ScenarioError, load_scenario, parse_override
from wiper_sim.config import flatten as flatten_keys

MANIFEST_FORMAT = "wiper_sim.sweep/1"
MANIFEST, RESULTS_JSONL, RESULTS_CSV, RESULTS_PARQUET, SUMMARY = (
    "sweep.json", "results.jsonl", "results.csv", "results.parquet", "summary.json")
LOCK = ".sweep.lock"
# Fields that depend on when and where a trial ran, not on its scenario: left out when comparing records.
TIMING_KEYS = ("wall_time_s", "perception_ms_per_frame", "started_at", "finished_at", "worker")
# Scenario keys that name a trial but do not change it: not part of the trial id.
NON_PHYSICAL_KEYS = ("name", "description")
LEAD_COLUMNS = ("trial_id", "trial_name", "status", "scenario", "seed", "material", "background",
                "azimuth_true_deg", "azimuth_est_deg", "elevation_true_deg", "elevation_est_deg", "normal_error_deg",
                "mist_fscore", "alpha_pct", "alpha_true_pct", "force_in_band_frac", "force_max_n", "sim_time_s",
                "wall_time_s")

TrialFn = Callable[[Scenario], dict]


# --------------------------------------------------------------------------------------------- the plan


@dataclass
class Trial:
    """One expanded trial: its stable id, readable name, the swept values of its row and its full scenario."""

    id: str
    name: str
    params: dict
    scenario: Scenario


@dataclass
class SweepPlan:
    """A validated sweep: the base scenario (file + overrides) and every trial, none run yet."""

    source: str
    overrides: list[str]
    base: Scenario
    trials: list[Trial]

    def manifest(self) -> dict:
        """The JSON manifest stored as sweep.json (what makes two sweeps the same sweep)."""
        return {"format": MANIFEST_FORMAT, "scenario_file": self.source, "overrides": list(self.overrides),
                "base": self.base.to_dict(), "fingerprint": self.fingerprint(),
                "trials": [{"id": t.id, "name": t.name, "params": t.params} for t in self.trials]}

    def fingerprint(self) -> str:
        """A hash of the resolved base scenario and the set of trial ids."""
        return _hash({"base": self.base.to_dict(), "trials": sorted(t.id for t in self.trials)}, 16)


def _hash(data: Any, n: int) -> str:
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:n]


def flat_scenario(scenario: Scenario) -> dict:
    """The scenario as {dotted.key: value}."""
    return flatten(scenario.to_dict())


def trial_id(scenario: Scenario) -> str:
    """A stable 12-hex id: the hash of every resolved parameter except the naming ones."""
    params = {k: v for k, v in flat_scenario(scenario).items() if k not in NON_PHYSICAL_KEYS}
    return _hash(params, 12)


def _fmt(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def trial_name(base_name: str, params: dict, all_keys: Iterable[str]) -> str:
    """`base:key=value,...` with each key's last part, or the full key where the last part is ambiguous."""
    lasts = Counter(k.rsplit(".", 1)[-1] for k in set(all_keys))
    parts = [f"{k if lasts[k.rsplit('.', 1)[-1]] > 1 else k.rsplit('.', 1)[-1]}={_fmt(v)}" for k, v in params.items()]
    return f"{base_name}:{','.join(parts)}" if parts else base_name


def expand_rows(sweep: dict | None, source: str) -> list[tuple[dict, dict]]:
    """The sweep's rows as (values {key: value}, origin {key: 'sweep.grid.key' | 'sweep.list[i].key'}).

    grid only: the Cartesian product; list only: the rows; both: every list row with every grid point.
    """
    if not sweep:
        raise ScenarioError(source, "sweep", sweep, "the scenario has no sweep; add `sweep: {grid: {key: [values]}}`"
                            " or `sweep: {list: [{key: value}]}` (or use `wiper-sim run` for one trial)")
    grid = sweep.get("grid") or {}
    rows = sweep.get("list") or [{}]
    grid_keys = list(grid)
    points = [dict(zip(grid_keys, combo)) for combo in itertools.product(*(grid[k] for k in grid_keys))]
    out = []
    for i, row in enumerate(rows):
        for key in row:
            if key in grid:
                raise ScenarioError(source, f"sweep.list[{i}].{key}", row[key],
                                    "also swept by sweep.grid; a key may be in the grid or in the list, not both")
        for point in points:
            origin = {k: f"sweep.list[{i}].{k}" for k in row} | {k: f"sweep.grid.{k}" for k in point}
            out.append(({**row, **point}, origin))
    return out


def _get(scenario: Scenario, dotted: str) -> Any:
    node = scenario
    for part in dotted.split("."):
        node = getattr(node, part)
    return node


def _override_dict(overrides: Iterable[str]) -> dict:
    return dict(parse_override(o) for o in overrides)


def _trial_scenario(path: str, cli: dict, row: dict, origin: dict, label: str) -> Scenario:
    """The base file, then the --set overrides, then the row; errors point at the sweep entry that caused them."""
    try:
        scenario = load_scenario(path, {**cli, **row})
    except ScenarioError as exc:
        if exc.key in origin:  # a row value: out of range, wrong type, or breaking a cross-field rule
            raise ScenarioError(str(Path(path).resolve()), origin[exc.key], exc.value,
                                f"{exc.allowed} (sweep trial {label})") from None
        raise ScenarioError(exc.source, exc.key, exc.value, f"{exc.allowed} (sweep trial {label})") from None
    scenario.sweep = None
    return scenario


def plan_sweep(path: str | Path, overrides: Iterable[str] = ()) -> SweepPlan:
    """Load the scenario, expand its sweep and build and validate EVERY trial's scenario; run nothing.

    Raises ScenarioError (file, key, value, allowed) for the first problem: the base file or an override, a sweep
    key or value, a cross-field rule broken by one trial, a `--set` of a swept key, or two rows that resolve to the
    same trial.
    """
    path = str(path)
    overrides = list(overrides)
    base = load_scenario(path, overrides)
    source = base.source
    cli = _override_dict(overrides)
    rows = expand_rows(base.sweep, source)
    swept = list(dict.fromkeys(k for values, _ in rows for k in values))
    for key in swept:
        if key in cli:
            raise ScenarioError("--set", key, cli[key], f"is swept by the scenario's sweep ({source}); "
                                "drop the --set or the sweep entry")
    trials: list[Trial] = []
    seen: dict[str, str] = {}
    for values, origin in rows:
        label = trial_name(base.name, values, swept)
        scenario = _trial_scenario(path, cli, values, origin, label)
        params = {k: _get(scenario, k) for k in values}
        name = trial_name(base.name, params, swept)
        tid = trial_id(scenario)
        if tid in seen:
            raise ScenarioError(source, "sweep", name, f"resolves to the same trial as {seen[tid]}; "
                                "every sweep row must differ")
        seen[tid] = name
        trials.append(Trial(tid, name, params, scenario))
    return SweepPlan(source, overrides, base, trials)


# --------------------------------------------------------------------------------------------- records


def flatten(data: dict, prefix: str = "") -> dict:
    """Nested dicts to dotted keys; lists and tuples JSON-encoded; scalars as they are (a table's columns)."""
    return flatten_keys(data, prefix, lists_as_json=True)


def json_safe(value: Any) -> Any:
    """A JSON-ready copy: NumPy scalars and arrays to Python, non-finite floats to None, tuples to lists."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):  # numpy arrays and scalars
        return json_safe(value.tolist())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, Path):
        return str(value)
    return repr(value)


def failure_record(scenario: Scenario, status: str, detail: str = "") -> dict:
    """The record of a trial that produced none (its function raised, or its worker died)."""
    try:
        from wiper_sim.trial.run import RESULT_KEYS
    except Exception:  # the trial module itself is broken: still record the failure
        RESULT_KEYS = LEAD_COLUMNS[2:]
    record = {key: None for key in RESULT_KEYS}
    record.update(scenario=scenario.name, seed=scenario.seed, status=status, material=scenario.plate.material,
                  background=scenario.background)
    if detail:
        record["traceback"] = detail
    return record


def real_trial(scenario: Scenario) -> dict:
    """The twin's trial (wiper_sim.trial.run.run_trial); returns its JSON-ready record."""
    from wiper_sim.app.twin import run_trial

    return run_trial(scenario).record


def _seed_globals(seed: int) -> None:
    """Seed the process-global generators so a reused worker carries nothing from its previous trial."""
    random.seed(seed)
    try:
        import numpy as np

        np.random.seed(seed % 2**32)
    except ImportError:  # pragma: no cover - numpy is a dependency
        pass


def execute_trial(trial_fn: TrialFn | None, scenario: Scenario, tid: str, name: str, params: dict) -> dict:
    """Run one trial where this is called (a pool worker, a Ray worker or the caller) and return its record.

    Never raises for a failing trial: an exception becomes an `error: ...` record with its traceback.
    """
    fn = trial_fn or real_trial
    _seed_globals(scenario.seed)
    started = time.time()
    try:
        record = dict(fn(copy.deepcopy(scenario)))
    except Exception as exc:  # a trial that breaks is recorded, never lost
        record = failure_record(scenario, f"error: {type(exc).__name__}: {exc}", traceback.format_exc(limit=8))
    record = json_safe(record)
    record.update(trial_id=tid, trial_name=name, params=json_safe(params), started_at=round(started, 6),
                  finished_at=round(time.time(), 6), worker=f"{socket.gethostname()}:{os.getpid()}")
    return record


def _init_worker(threads: int = 0) -> None:
    """Pool worker initializer: each worker's fair share of the cores for the software renderer and OpenCV (else N
    workers each start a thread per core and fight over them). The GL back end is chosen by wiper_sim.sim."""
    if threads > 0:
        os.environ["LP_NUM_THREADS"] = str(threads)  # Mesa llvmpipe's render threads, read at context creation
        import cv2

        cv2.setNumThreads(threads)


def _threads_per_worker(workers: int) -> int:
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def comparable(record: dict) -> dict:
    """The record without the fields that depend on timing or on the worker (for determinism checks)."""
    return {k: v for k, v in record.items() if k not in TIMING_KEYS}


# --------------------------------------------------------------------------------------------- the output folder


def _write_all(fd: int, data: bytes) -> None:
    """One os.write of the whole line (regular files do not write short); finish it if the kernel did."""
    done = os.write(fd, data)
    while done < len(data):
        done += os.write(fd, data[done:])


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _atomic_write(path: Path, data: bytes) -> None:
    """Write a whole file through a temporary and a rename, fsynced."""
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        _write_all(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def read_jsonl(path: Path, repair: bool = False, warn: Callable[[str], None] | None = None) -> list[dict]:
    """The complete JSON lines of `path`. A final line without its newline (a run killed mid-write) is ignored
    and, with `repair`, cut off the file so appends start on a fresh line; unreadable lines are skipped."""
    if not path.exists():
        return []
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if end < len(data):
        if warn:
            warn(f"{path}: ignoring a partial last line ({len(data) - end} bytes, a run killed mid-write)")
        if repair:
            os.truncate(path, end)
    records = []
    for n, line in enumerate(data[:end].splitlines(), 1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            if warn:
                warn(f"{path}: line {n} is not JSON; ignored")
    return records


def latest_by_id(records: Iterable[dict]) -> dict[str, dict]:
    """The last record of each trial id (a retried trial's newest record wins)."""
    out: dict[str, dict] = {}
    for r in records:
        if "trial_id" in r:
            out[r["trial_id"]] = r
    return out


def csv_columns(rows: Iterable[dict]) -> list[str]:
    """The lead columns that occur, then every other column sorted."""
    keys = set().union(*(r.keys() for r in rows)) if rows else set()
    lead = [c for c in LEAD_COLUMNS if c in keys]
    return lead + sorted(keys - set(lead))


def _csv_line(values: list) -> bytes:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(["" if v is None else v for v in values])
    return buf.getvalue().encode()


def _manifest_difference(old: dict, new: dict) -> str:
    """Why two manifests are not the same sweep, in a few words."""
    a, b = flatten(old.get("base", {})), flatten(new["base"])
    for key in sorted(set(a) | set(b)):
        if a.get(key) != b.get(key):
            return f"base scenario differs at {key}: {a.get(key)!r} there, {b.get(key)!r} here"
    old_ids = {t["id"] for t in old.get("trials", [])}
    new_ids = {t["id"] for t in new["trials"]}
    return f"the trial set differs: {len(new_ids - old_ids)} new, {len(old_ids - new_ids)} missing here"


def check_out_dir(out: Path, plan: SweepPlan) -> None:
    """Refuse (ScenarioError) an output folder that is a file or holds results of a different sweep; write nothing."""
    if out.exists() and not out.is_dir():
        raise ScenarioError("--out", "DIR", str(out), "exists and is not a folder")
    manifest_path = out / MANIFEST
    if manifest_path.exists():
        try:
            old = json.loads(manifest_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise ScenarioError(str(manifest_path), "manifest", "unreadable",
                                "not a sweep manifest; use another --out") from None
        if old.get("fingerprint") != plan.fingerprint():
            raise ScenarioError(str(out), "sweep.json", old.get("scenario_file"),
                                f"this folder holds a different sweep ({_manifest_difference(old, plan.manifest())};"
                                f" it was made with --set {' '.join(old.get('overrides') or []) or '(none)'});"
                                " use another --out")
    elif (out / RESULTS_JSONL).exists():
        raise ScenarioError(str(out), RESULTS_JSONL, "present", "results without a sweep.json manifest: cannot "
                            "tell which sweep they belong to; use another --out")


class ResultStore:
    """The output folder: manifest, locked appends of results.jsonl and results.csv, final tables."""

    def __init__(self, out: Path, plan: SweepPlan, warn: Callable[[str], None]):
        self.out, self.plan, self.warn = Path(out), plan, warn
        self.jsonl, self.csv = self.out / RESULTS_JSONL, self.out / RESULTS_CSV
        self.records: dict[str, dict] = {}
        self.columns: list[str] = []
        self._fds: dict[str, int] = {}
        self._lock_fd: int | None = None

    def open(self, retry_failed: bool = False) -> dict[str, dict]:
        """Create the folder, take its lock, write the manifest, load what earlier runs finished.

        Returns the kept records by trial id (with `retry_failed`, failed trials are dropped so they run again).
        """
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock()
        if not (self.out / MANIFEST).exists():
            _atomic_write(self.out / MANIFEST, (json.dumps(self.plan.manifest(), indent=1) + "\n").encode())
        ids = {t.id for t in self.plan.trials}
        found = latest_by_id(read_jsonl(self.jsonl, repair=True, warn=self.warn))
        self.records = {k: r for k, r in found.items() if k in ids and not (retry_failed and r.get("status") != "ok")}
        self._fds["jsonl"] = os.open(self.jsonl, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        self._rebuild_csv()
        return dict(self.records)

    def _lock(self) -> None:
        import fcntl

        self._lock_fd = os.open(self.out / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._lock_fd)
            self._lock_fd = None
            raise ScenarioError(str(self.out), "DIR", "locked", "another sweep is writing to this folder") from None

    def _rebuild_csv(self) -> None:
        rows = [flatten(r) for r in self.records.values()]
        self.columns = csv_columns(rows)
        data = _csv_line(self.columns) + b"".join(_csv_line([r.get(c) for c in self.columns]) for r in rows)
        if "csv" in self._fds:
            os.close(self._fds.pop("csv"))
        _atomic_write(self.csv, data if self.columns else b"")
        self._fds["csv"] = os.open(self.csv, os.O_WRONLY | os.O_APPEND)

    def append(self, record: dict) -> None:
        """Add one finished trial: its JSON line (the source of truth) first, then its CSV row, each fsynced."""
        line = (json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n").encode()
        _write_all(self._fds["jsonl"], line)
        os.fsync(self._fds["jsonl"])
        self.records[record["trial_id"]] = record
        row = flatten(record)
        if not set(row) <= set(self.columns):
            self._rebuild_csv()
            return
        _write_all(self._fds["csv"], _csv_line([row.get(c) for c in self.columns]))
        os.fsync(self._fds["csv"])

    def ordered_records(self) -> list[dict]:
        """The kept records in the plan's trial order."""
        return [self.records[t.id] for t in self.plan.trials if t.id in self.records]

    def write_parquet(self) -> Path | None:
        """results.parquet from the flattened records (mixed-type columns as strings)."""
        import pandas as pd

        rows = [flatten(r) for r in self.ordered_records()]
        if not rows:
            return None
        frame = pd.DataFrame(rows, columns=csv_columns(rows))
        for col in frame.columns:
            kinds = {type(v) for v in frame[col] if v is not None and not (isinstance(v, float) and math.isnan(v))}
            if len(kinds - {int, float}) and len(kinds) > 1:
                frame[col] = [None if v is None else str(v) for v in frame[col]]
        path = self.out / RESULTS_PARQUET
        tmp = path.with_name(f".{path.name}.tmp")
        frame.to_parquet(tmp, index=False)
        os.replace(tmp, path)
        return path

    def close(self) -> None:
        for fd in self._fds.values():
            os.close(fd)
        self._fds.clear()
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None


# --------------------------------------------------------------------------------------------- summary


def _wrap_deg(x: float) -> float:
    return (x + 180.0) % 360.0 - 180.0


def _rmse(values: list[float]) -> float | None:
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else None


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


def _num(x: Any) -> float | None:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) else None


def group_stats(records: list[dict]) -> dict:
    """Counts and accuracy of a group of records. Angle RMSEs use every record with an estimate and a truth
    (a trial whose wiping failed still measured its normal); alpha means use the records that scored it."""
    def errors(est_key, true_key):
        pairs = [(_num(r.get(est_key)), _num(r.get(true_key))) for r in records]
        return [_wrap_deg(e - t) for e, t in pairs if e is not None and t is not None]

    az, el = errors("azimuth_est_deg", "azimuth_true_deg"), errors("elevation_est_deg", "elevation_true_deg")
    normal = [v for v in (_num(r.get("normal_error_deg")) for r in records) if v is not None]
    alpha = [v for v in (_num(r.get("alpha_pct")) for r in records) if v is not None]
    alpha_true = [v for v in (_num(r.get("alpha_true_pct")) for r in records) if v is not None]
    statuses = Counter(str(r.get("status", "")).split(":", 1)[0] for r in records)
    n_ok = sum(r.get("status") == "ok" for r in records)
    return {"n_trials": len(records), "n_ok": n_ok, "n_failed": len(records) - n_ok, "statuses": dict(statuses),
            "n_estimated": len(az), "rmse_azimuth_deg": _rmse(az), "rmse_elevation_deg": _rmse(el),
            "rmse_normal_deg": _rmse(normal), "mean_alpha_pct": _mean(alpha), "mean_alpha_true_pct": _mean(alpha_true),
            "n_alpha": len(alpha)}


def trial_value(plan: SweepPlan, record: dict, key: str) -> Any:
    """A scenario key's value for the trial behind `record` (from its row, else from the base scenario)."""
    params = record.get("params") or {}
    return params[key] if key in params else _get(plan.base, key)


def summarize(plan: SweepPlan, records: list[dict]) -> dict:
    """summary.json: overall, per material, per background and per wiping mode, plus what is missing."""
    def by(key_fn):
        groups: dict[str, list] = {}
        for r in records:
            groups.setdefault(str(key_fn(r)), []).append(r)
        return {k: group_stats(v) for k, v in sorted(groups.items())}

    done = {r["trial_id"] for r in records}
    return {"scenario_file": plan.source, "overrides": plan.overrides, "n_planned": len(plan.trials),
            "n_recorded": len(records), "missing": [t.name for t in plan.trials if t.id not in done],
            "overall": group_stats(records),
            "by_material": by(lambda r: r.get("material") or trial_value(plan, r, "plate.material")),
            "by_background": by(lambda r: r.get("background") or trial_value(plan, r, "background")),
            "by_wipe_mode": by(lambda r: trial_value(plan, r, "wipe.mode"))}


# --------------------------------------------------------------------------------------------- running


@dataclass
class SweepResult:
    """What a sweep did: the folder, the planned trials, how many ran now, how many were already done."""

    out: Path
    n_planned: int
    n_skipped: int
    n_ran: int
    summary: dict
    plots: list[str] = field(default_factory=list)


def _run_local(trials: list[Trial], trial_fn: TrialFn | None, on_record: Callable[[dict], None]) -> None:
    """In the calling process, one after another (for debugging and tests; a crash takes the caller down)."""
    for t in trials:
        on_record(execute_trial(trial_fn, t.scenario, t.id, t.name, t.params))


def _run_pool(trials: list[Trial], workers: int, trial_fn: TrialFn | None,
              on_record: Callable[[dict], None]) -> None:
    """On a spawn process pool, at most `workers` trials in flight (so a worker that dies is pinned on the trials
    that were running). A trial whose worker died is tried once more, then recorded as an error."""
    context = multiprocessing.get_context("spawn")
    queue = list(trials)
    deaths: Counter = Counter()
    while queue:
        with ProcessPoolExecutor(max_workers=max(1, min(workers, len(queue))), mp_context=context,
                                 initializer=_init_worker, initargs=(_threads_per_worker(workers),)) as pool:
            in_flight: dict = {}
            broken = False
            try:
                while queue or in_flight:
                    while queue and len(in_flight) < workers and not broken:
                        t = queue.pop(0)
                        in_flight[pool.submit(execute_trial, trial_fn, t.scenario, t.id, t.name, t.params)] = t
                    if not in_flight:
                        break
                    finished, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        t = in_flight.pop(fut)
                        try:
                            record = fut.result()
                        except BrokenProcessPool as exc:
                            broken = True
                            deaths[t.id] += 1
                            if deaths[t.id] >= 2:
                                on_record(_died_record(t, exc, "worker process died"))
                            else:
                                queue.insert(0, t)
                            continue
                        except Exception as exc:  # e.g. the trial function could not be sent to the worker
                            record = _died_record(t, exc, "trial could not run in its worker")
                        on_record(record)
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise


def _died_record(t: Trial, exc: BaseException, what: str) -> dict:
    """The record of a trial whose worker never returned one."""
    record = failure_record(t.scenario, f"error: {what} ({type(exc).__name__}: {exc})")
    record = json_safe(record)
    record.update(trial_id=t.id, trial_name=t.name, params=json_safe(t.params), started_at=None,
                  finished_at=round(time.time(), 6), worker=None)
    return record


def ray_available() -> bool:
    """Whether Ray can be imported (it is in the `cluster` extra)."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _run_ray(trials: list[Trial], address: str | None, init_kwargs: dict, trial_fn: TrialFn | None,
             on_record: Callable[[dict], None]) -> None:
    """On Ray: `address` None or "local" starts a local Ray, else connects to that cluster (whose nodes need
    wiper_sim installed). Every trial is a task of one CPU; results are recorded as they come."""
    import ray

    started_here = not ray.is_initialized()
    if started_here:
        kwargs = {"log_to_driver": False, **init_kwargs}
        if address in (None, "", "local"):
            kwargs.setdefault("include_dashboard", False)
        else:
            kwargs["address"] = address
        ray.init(**kwargs)
    try:
        remote = ray.remote(num_cpus=1, max_retries=1)(execute_trial)
        pending = {remote.remote(trial_fn, t.scenario, t.id, t.name, t.params): t for t in trials}
        while pending:
            finished, _ = ray.wait(list(pending), num_returns=1)
            for ref in finished:
                t = pending.pop(ref)
                try:
                    on_record(ray.get(ref))
                except Exception as exc:  # the task's worker died (a trial's own exceptions are records)
                    on_record(_died_record(t, exc, "ray task failed"))
    finally:
        if started_here:
            ray.shutdown()


def run_sweep(plan: SweepPlan, out: str | Path, *, workers: int = 1, ray_address: str | None = None,
              use_ray: bool = False, ray_init: dict | None = None, trial_fn: TrialFn | None = None,
              progress: bool = True, retry_failed: bool = False, plots: bool = True,
              warn: Callable[[str], None] | None = None) -> SweepResult:
    """Run the trials of `plan` not yet recorded in `out`, appending each record as it finishes.

    workers: processes of the local spawn pool; 0 runs in this process. use_ray (or a ray_address) runs on Ray
    instead (ray_init: extra ray.init arguments, e.g. {"num_cpus": 2}). trial_fn(scenario) -> record replaces the
    twin's trial (a module-level function, so workers can import it). Writes results.jsonl/.csv as trials finish,
    then results.parquet, summary.json and the plots.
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
        bar = _progress_bar(len(plan.trials), len(plan.trials) - len(todo), progress)
        failed = [0]

        def on_record(record: dict) -> None:
            store.append(record)
            failed[0] += record.get("status") != "ok"
            if bar is not None:
                bar.set_postfix_str(f"failed {failed[0]}", refresh=False)
                bar.update(1)

        try:
            if use_ray or ray_address:
                _run_ray(todo, ray_address, dict(ray_init or {}), trial_fn, on_record)
            elif workers <= 0:
                _run_local(todo, trial_fn, on_record)
            else:
                _run_pool(todo, workers, trial_fn, on_record)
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
        _atomic_write(out / SUMMARY, (json.dumps(json_safe(summary), indent=1, allow_nan=False) + "\n").encode())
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
