"""A sweep's statistics (summary.json): counts, angle RMSEs, mean alpha and how the wiping went, overall and per
material, background, wiping mode and wipe normal choice (`by_wipe_normal_choice`: the record's wipe_normal_choice,
"unknown" in records older than it).

Trials are counted by status class (counts_by_status, overall, at the top level and in every group):
    ok        the trial ran to its end (its record's status is "ok")
    failed    the trial ran and stopped itself: "refused: ..." (the procedure declined, e.g. no valid normal to wipe
              along) or "error: ..." (an exception, with its traceback; or a trial that could not run in a worker)
    timeout   "timeout: trial exceeded N s": still running at its limit; its worker was killed
    crashed   "crashed: worker killed by SIGSEGV (signal 11)" / "... exited with code N" (pool) or "crashed: ray
              worker died (...)": its worker process died under it (the kernel's OOM killer, a native crash)
n_failed counts every trial that is not ok (failed + timeout + crashed), so n_ok + n_failed = n_trials: the trials
`--retry-failed` runs again, and what makes `wiper-sim sweep` exit 1. `statuses` counts the statuses' first words.

How the wiping went (wiping_stats, in every group):
    n_wiped                      records with a camera alpha_pct (the trials that wiped and were scored)
    min_alpha_pct                the worst of those (%), None when none wiped
    n_safety_stops               records whose safety_stop is true (the force limit or a joint's axis limit stopped
                                 the wiping)
    n_force_scored               records with a force_in_band_frac_true (the true force's share of physics steps in
                                 the wipe.band_min_n..band_max_n band, default 3-8 N)
    n_force_in_band_95           of those, the ones in band for at least FORCE_IN_BAND_GOOD_FRAC (95 %) of the steps
    mean_wipe_normal_error_deg   mean true error (deg) of the normal the trials wiped along, over every record that
                                 carries one (a trial refused at its reach check still chose its normal)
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
# A trial whose true contact force stayed in its band for at least this share of the physics steps held its band.
FORCE_IN_BAND_GOOD_FRAC = 0.95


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


def _values(records: list[dict], key: str) -> list[float]:
    """The finite numbers the records carry under `key` (None, NaN and missing left out)."""
    return [v for v in (_num(r.get(key)) for r in records) if v is not None]


def wiping_stats(records: list[dict]) -> dict:
    """How the wiping went in a group of records (see the module docstring)."""
    alpha = _values(records, "alpha_pct")
    in_band = _values(records, "force_in_band_frac_true")
    return {"n_wiped": len(alpha), "min_alpha_pct": min(alpha) if alpha else None,
            "n_safety_stops": sum(r.get("safety_stop") is True for r in records),
            "n_force_scored": len(in_band),
            "n_force_in_band_95": sum(f >= FORCE_IN_BAND_GOOD_FRAC for f in in_band),
            "mean_wipe_normal_error_deg": _mean(_values(records, "wipe_normal_error_deg"))}


def group_stats(records: list[dict]) -> dict:
    """Counts and accuracy of a group of records. Angle RMSEs use every record with an estimate and a truth
    (a trial whose wiping failed still measured its normal); alpha means use the records that scored it; the wiping
    figures are wiping_stats'."""
    def errors(est_key, true_key):
        pairs = [(_num(r.get(est_key)), _num(r.get(true_key))) for r in records]
        return [_wrap_deg(e - t) for e, t in pairs if e is not None and t is not None]

    az, el = errors("azimuth_est_deg", "azimuth_true_deg"), errors("elevation_est_deg", "elevation_true_deg")
    normal, alpha, alpha_true = (_values(records, k) for k in ("normal_error_deg", "alpha_pct", "alpha_true_pct"))
    statuses = Counter(str(r.get("status", "")).split(":", 1)[0] for r in records)
    n_ok = sum(r.get("status") == "ok" for r in records)
    return {"n_trials": len(records), "n_ok": n_ok, "n_failed": len(records) - n_ok,
            "counts_by_status": count_by_status(records), "statuses": dict(statuses),
            "n_estimated": len(az), "rmse_azimuth_deg": _rmse(az), "rmse_elevation_deg": _rmse(el),
            "rmse_normal_deg": _rmse(normal), "mean_alpha_pct": _mean(alpha), "mean_alpha_true_pct": _mean(alpha_true),
            "n_alpha": len(alpha)} | wiping_stats(records)


def trial_value(plan: SweepPlan, record: dict, key: str) -> Any:
    """A scenario key's value for the trial behind `record` (from its row, else from the base scenario)."""
    params = record.get("params") or {}
    return params[key] if key in params else scenario_value(plan.base, key)


def summarize(plan: SweepPlan, records: list[dict]) -> dict:
    """summary.json: overall, per material, per background, per wiping mode and per wipe normal choice, plus what
    is missing."""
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
            "by_wipe_mode": by(lambda r: trial_value(plan, r, "wipe.mode")),
            "by_wipe_normal_choice": by(lambda r: r.get("wipe_normal_choice") or "unknown")}
