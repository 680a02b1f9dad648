"""A sweep's statistics (summary.json): counts, angle RMSEs and mean alpha overall and per material, background
and wiping mode.

Trials are counted by status class (counts_by_status, overall, at the top level and in every group):
    ok        the trial ran to its end (its record's status is "ok")
    failed    the trial ran and stopped itself: "refused: ..." (the procedure declined, e.g. no valid normal to wipe
              along) or "error: ..." (an exception, with its traceback; or a trial that could not run in a worker)
    timeout   "timeout: trial exceeded N s": still running at its limit; its worker was killed
    crashed   "crashed: worker killed by SIGSEGV (signal 11)" / "... exited with code N" (pool) or "crashed: ray
              worker died (...)": its worker process died under it (the kernel's OOM killer, a native crash)
n_failed counts every trial that is not ok (failed + timeout + crashed), so n_ok + n_failed = n_trials: the trials
`--retry-failed` runs again, and what makes `wiper-sim sweep` exit 1. `statuses` counts the statuses' first words.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

from wiper_sim.sweep.plan import SweepPlan, scenario_value


def _wrap_deg(x: float) -> float:
    return (x + 180.0) % 360.0 - 180.0


def _rmse(values: list[float]) -> float | None:
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else None


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


def _num(x: Any) -> float | None:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) else None


STATUS_CLASSES = ("ok", "failed", "timeout", "crashed")


def status_class(status) -> str:
    """"ok", "timeout", "crashed", or "failed" (refused, error, anything else) for a record's status."""
    if status == "ok":
        return "ok"
    word = str(status or "").split(":", 1)[0].strip()
    return word if word in ("timeout", "crashed") else "failed"


def count_by_status(records: list[dict]) -> dict:
    """{"ok": n, "failed": n, "timeout": n, "crashed": n}, every class present."""
    counts = Counter(status_class(r.get("status")) for r in records)
    return {k: counts.get(k, 0) for k in STATUS_CLASSES}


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
    return {"n_trials": len(records), "n_ok": n_ok, "n_failed": len(records) - n_ok,
            "counts_by_status": count_by_status(records), "statuses": dict(statuses),
            "n_estimated": len(az), "rmse_azimuth_deg": _rmse(az), "rmse_elevation_deg": _rmse(el),
            "rmse_normal_deg": _rmse(normal), "mean_alpha_pct": _mean(alpha), "mean_alpha_true_pct": _mean(alpha_true),
            "n_alpha": len(alpha)}


def trial_value(plan: SweepPlan, record: dict, key: str) -> Any:
    """A scenario key's value for the trial behind `record` (from its row, else from the base scenario)."""
    params = record.get("params") or {}
    return params[key] if key in params else scenario_value(plan.base, key)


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
            "counts_by_status": count_by_status(records),
            "overall": group_stats(records),
            "by_material": by(lambda r: r.get("material") or trial_value(plan, r, "plate.material")),
            "by_background": by(lambda r: r.get("background") or trial_value(plan, r, "background")),
            "by_wipe_mode": by(lambda r: trial_value(plan, r, "wipe.mode"))}
