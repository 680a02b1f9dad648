"""A sweep's output folder: the manifest and its check, the lock, fsynced appends of results.jsonl and
results.csv, atomic whole-file writes, the final Parquet table (file formats: see wiper_sim.sweep)."""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path
from typing import Callable, Iterable

from wiper_sim.config import ScenarioError
from wiper_sim.sweep.plan import SweepPlan
from wiper_sim.sweep.records import LEAD_COLUMNS, flatten

MANIFEST, RESULTS_JSONL, RESULTS_CSV, RESULTS_PARQUET, SUMMARY = (
    "sweep.json", "results.jsonl", "results.csv", "results.parquet", "summary.json")
LOCK = ".sweep.lock"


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


def atomic_write(path: Path, data: bytes) -> None:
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

        Returns the kept records by trial id (with `retry_failed`, every trial not recorded ok, whether failed,
        timeout or crashed, is dropped so it runs again).
        """
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock()
        if not (self.out / MANIFEST).exists():
            atomic_write(self.out / MANIFEST, (json.dumps(self.plan.manifest(), indent=1) + "\n").encode())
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
        atomic_write(self.csv, data if self.columns else b"")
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
