"""Normal estimation under the reality profile: both estimators on the ideal and the realistic twin, each error
source's share, the mist grain's, random plate poses, and whether the model's stated 1-sigma holds.

    python benchmarks/reality.py --json [--workers N] [--quick] [--groups a,b] [--save FILE] [--set KEY=VALUE]

Groups (--groups, default all):

- paper_ideal, paper_realistic: the paper's protocol (scenarios/paper_protocol.yaml: mirror and glass, background
  none, r = 100 mm, 50 mm/s, azimuth -20/0/+20 x seeds 0, 1, 2), under `reality.profile=ideal` / `realistic`.
  The paper's method is scored on its azimuth (it does not scan elevation), the model on azimuth and normal.
- wide: azimuth -40..40 x elevation -20..20 (step 20) with `scan.elevation=true`, each pose on the mirror (over
  none) and on the glass over one of scenarios/wide_sweep.yaml's photos (coffee, rocket, chelsea, taken in turn
  along the poses), realistic profile.
- sensitivity: each error source ALONE (`reality.profile=ideal` plus that source's keys) at its realistic value
  (x1) and at twice it (x2), on a small fixed trial set (--sensitivity-trials). The sources are read at run time
  from wiper_sim/config/reality.py (SOURCE_KEYS; values from profile_values('realistic', camera)), grouped as
  SOURCE_GROUPS says (hand_eye = translation + rotation, intrinsics = focal + principal point, arm = accuracy mm +
  deg, mist_grain = the grain's choice + amplitude); every other key, including keys added later, is its own
  source. A key whose value is a choice (a string or a bool, e.g. `webcam: realistic`) is only switched on: it
  takes its realistic value at both levels, and a source with no numeric key has x1 only. A doubled value is
  capped at the key's schema maximum (and rolling_shutter_ms at one frame period, the schema's cross-field rule);
  the level then says so (`capped`, `factor`).
- grain: the model with the mist grain's amplitude at 0, 1/2 and 1 x its realistic value (realistic profile), on
  the sensitivity trial set. The key is `reality.mist_grain_amplitude` when the schema has it, else
  `mist.grain_std` (the JSON's grain.key says which).
- random: RANDOM_POSES plate poses drawn uniformly from azimuth +-40 and elevation +-20 deg with
  numpy.random.default_rng(RANDOM_SEED), mirror (background none) and glass (over the photos in turn) alternating,
  the scan alternating by pairs between the paper's azimuth-only arc and `scan.elevation=true`, realistic
  profile, trial seed RANDOM_TRIAL_SEED0 + index.

The JSON: commit, machine, command, wall_s, group_wall_s (per group: the sum of its trials' wall times, when its
last trial finished, its count); ideal / realistic .paper_method.{mirror,glass} (rmse_deg: azimuth, n_valid, n)
and .model.{mirror,glass} (rmse_deg: azimuth, rmse_normal_deg, rmse_elevation_deg, within_2sigma,
n_overconfident); realistic.wide (rmse_normal_deg, ..., by_surface); sensitivity.<source>.{keys, x1, x2}
(model_rmse_normal_deg, paper_method_rmse_deg, the settings) with sensitivity_reference (the trial set, the
ideal and realistic baselines on it); grain (key, levels "0" / "0.5" / "1"); random (rmse_normal_deg, n_failed,
n_invalid, n_overconfident: normal error > 3 x the stated 1-sigma, by_scan); coverage_2sigma (+ _counts); trials
(every trial's overrides, groups, truth, both estimates with their errors, stated sigma, flags and reason, or
its error). A group left out by --groups leaves its keys empty. --dry-run lists the trials and runs nothing.
Full run: 132 distinct trials (paper 18 + 18, wide 30, sensitivity 42, grain 6, random 24, of which 6 shared);
--quick: 37.

Trials whose resolved scenario is the same (e.g. a sensitivity baseline and a paper-protocol trial) run once and
count in every group that asks for them. A trial that does not finish (an exception, a refusal, a worker that
died) is kept with its error. `coverage_2sigma` pools the valid model estimates of paper_realistic and random.
Progress (a line per finished trial, done/total, ETA) goes to stderr; the JSON to stdout (and --save FILE, which
is rewritten after every trial with what has finished and a "partial" key until the run ends). The trials start in
RUN_ORDER of their groups (paper_realistic, random, wide, paper_ideal, grain, sensitivity).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import multiprocessing
import os
import platform
import subprocess
import sys
import tempfile
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
for _p in (str(REPO), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import numpy as np  # noqa: E402

import estimation  # noqa: E402  benchmarks/estimation.py: run_vapor and the protocol's constants

GROUPS = ("paper_ideal", "paper_realistic", "wide", "sensitivity", "grain", "random")
MATERIALS = ("mirror", "glass")
PAPER_BASE = ("background=none", "spray.distance_mm=100", "scan.speed_mm_s=50")  # scenarios/paper_protocol.yaml
WIDE_SURFACES = (("mirror", "none"), ("glass", "coffee"), ("glass", "rocket"), ("glass", "chelsea"))
WIDE_QUICK = ((("mirror", "none"), -40.0, -20.0), (("glass", "coffee"), 40.0, 20.0))
SENSITIVITY_TRIALS = (("mirror", 20.0, 0), ("glass", -20.0, 0))
SENSITIVITY_TRIALS_QUICK = (("mirror", 20.0, 0),)
SENSITIVITY_FACTOR = 2.0
# Related keys measured together; a key of reality.SOURCE_KEYS in none of these is a source of its own.
SOURCE_GROUPS = {
    "hand_eye": ("hand_eye_translation_mm", "hand_eye_rotation_deg"),
    "intrinsics": ("focal_error_pct", "principal_point_error_px"),
    "arm": ("arm_accuracy_mm", "arm_accuracy_deg"),
    "mist_grain": ("mist_grain", "mist_grain_amplitude"),
}
GRAIN_KEY = "mist_grain_amplitude"  # under reality.
GRAIN_FALLBACK_KEY = "mist.grain_std"
GRAIN_FACTORS = (0.0, 0.5, 1.0)
RANDOM_SEED = 2026
RANDOM_POSES = 24
RANDOM_POSES_QUICK = 6
RANDOM_AZIMUTH_DEG = 40.0
RANDOM_ELEVATION_DEG = 20.0
RANDOM_TRIAL_SEED0 = 100
PHOTOS = estimation.WIDE_PHOTOS


# ----------------------------------------------------------------------------------------------- pure helpers


def rmse(errors) -> float | None:
    """Root mean square of the errors that are not None (None if there are none)."""
    return estimation._rmse(errors)


def within(record: dict, k: float, estimator: str = "model") -> bool | None:
    """Whether a trial's valid estimate has its normal error within k times its stated 1-sigma (None: no valid
    estimate with a stated sigma)."""
    est = record.get(estimator)
    if not est or not est.get("valid") or est.get("normal_error_deg") is None or est.get("uncertainty_deg") is None:
        return None
    return bool(est["normal_error_deg"] <= k * est["uncertainty_deg"])


def coverage(records: list[dict], k: float = 2.0, estimator: str = "model") -> tuple[float | None, int, int]:
    """(fraction, n within, n valid) of the valid estimates whose normal error lies within k x the stated 1-sigma."""
    flags = [w for w in (within(r, k, estimator) for r in records) if w is not None]
    return (sum(flags) / len(flags) if flags else None), int(sum(flags)), len(flags)


def count_overconfident(records: list[dict], k: float = 3.0, estimator: str = "model") -> int:
    """The valid estimates whose normal error exceeds k x their stated 1-sigma."""
    return sum(w is False for w in (within(r, k, estimator) for r in records))


def draw_random_poses(n: int, seed: int = RANDOM_SEED, azimuth_deg: float = RANDOM_AZIMUTH_DEG,
                      elevation_deg: float = RANDOM_ELEVATION_DEG) -> list[tuple[float, float]]:
    """n (azimuth, elevation) poses in deg, uniform in +-azimuth_deg x +-elevation_deg, rounded to 0.01 deg; the
    first m of n poses are the m poses of a draw of m (so --quick runs a prefix of the full run)."""
    draws = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(n, 2))
    return [(round(float(a) * azimuth_deg, 2), round(float(e) * elevation_deg, 2)) for a, e in draws]


def random_trials(n: int, seed: int = RANDOM_SEED) -> list[dict]:
    """The random group's trials: pose k, mirror (even k, background none) or glass (odd k, over the photos in
    turn), azimuth-only scan for k // 2 even and elevation scan for k // 2 odd, trial seed RANDOM_TRIAL_SEED0 + k."""
    trials = []
    for k, (az, el) in enumerate(draw_random_poses(n, seed)):
        material = MATERIALS[k % 2]
        background = "none" if material == "mirror" else PHOTOS[(k // 2) % len(PHOTOS)]
        scan = "elevation" if (k // 2) % 2 else "azimuth_only"
        trials.append({"index": k, "material": material, "background": background, "scan": scan,
                       "azimuth_deg": az, "elevation_deg": el, "seed": RANDOM_TRIAL_SEED0 + k,
                       "overrides": [f"plate.material={material}", f"background={background}",
                                     f"plate.azimuth_deg={az}", f"plate.elevation_deg={el}",
                                     f"scan.elevation={'true' if scan == 'elevation' else 'false'}",
                                     f"seed={RANDOM_TRIAL_SEED0 + k}", "reality.profile=realistic"]})
    return trials


def source_groups(keys, groups: dict = SOURCE_GROUPS) -> dict[str, tuple[str, ...]]:
    """The sensitivity's sources: each group of `groups` with its keys present in `keys`, then each other key
    alone, in the order of `keys`."""
    keys = tuple(keys)
    out: dict[str, tuple[str, ...]] = {}
    grouped = {k for members in groups.values() for k in members}
    for k in keys:
        if k in grouped:
            name = next(g for g, members in groups.items() if k in members)
            if name not in out:
                out[name] = tuple(m for m in groups[name] if m in keys)
        else:
            out[k] = (k,)
    return out


def is_numeric(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def fmt(value) -> str:
    """A value as a --set override writes it (floats exactly)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(float(value)) if isinstance(value, float) else str(value)


def sensitivity_levels(keys, realistic: dict, caps: dict | None = None, factor: float = SENSITIVITY_FACTOR,
                       groups: dict = SOURCE_GROUPS) -> list[dict]:
    """Per source and level: {"source", "level" (x1 / x2), "factor", "settings" {key: value}, "capped" [keys]}.

    x1 sets each key of the source to its realistic value; x2 multiplies the numeric ones by `factor`, capped at
    caps[key], and keeps the choices (strings, bools) at their realistic value; a source without numeric keys has
    x1 only. `factor` on the x2 level is the one actually applied when every numeric key was capped alike
    (else the requested one, with `capped` naming the keys). Keys without a realistic value are left out."""
    caps = caps or {}
    levels = []
    for source, members in source_groups(keys, groups).items():
        members = tuple(k for k in members if k in realistic)
        if not members:
            continue
        levels.append({"source": source, "level": "x1", "factor": 1.0,
                       "settings": {k: realistic[k] for k in members}, "capped": []})
        numeric = [k for k in members if is_numeric(realistic[k])]
        if not numeric:
            continue
        settings, capped, applied = {}, [], []
        for k in members:
            v = realistic[k]
            if is_numeric(v):
                want = float(v) * factor
                cap = caps.get(k)
                if cap is not None and want > cap:
                    want = float(cap)
                    capped.append(k)
                settings[k] = want
                if float(v) != 0.0:
                    applied.append(want / float(v))
            else:
                settings[k] = v
        actual = applied[0] if applied and np.allclose(applied, applied[0]) else factor
        levels.append({"source": source, "level": "x2", "factor": float(actual), "settings": settings,
                       "capped": capped})
    return levels


def level_overrides(settings: dict, profile: str = "ideal") -> list[str]:
    return [f"reality.profile={profile}", *(f"reality.{k}={fmt(v)}" for k, v in settings.items())]


def parse_trials(text: str) -> tuple[tuple[str, float, int], ...]:
    """'mirror:-20:0,glass:20' -> (("mirror", -20.0, 0), ("glass", 20.0, 0)) (material:azimuth[:seed])."""
    out = []
    for item in filter(None, (t.strip() for t in text.split(","))):
        parts = item.split(":")
        if len(parts) not in (2, 3) or parts[0] not in MATERIALS:
            raise ValueError(f"{item!r}: expected material:azimuth[:seed] with material one of {', '.join(MATERIALS)}")
        out.append((parts[0], float(parts[1]), int(parts[2]) if len(parts) == 3 else 0))
    if not out:
        raise ValueError("no trials given")
    return tuple(out)


def parse_groups(text: str | None) -> tuple[str, ...]:
    if not text:
        return GROUPS
    wanted = [g.strip() for g in text.split(",") if g.strip()]
    bad = [g for g in wanted if g not in GROUPS]
    if bad or not wanted:
        raise ValueError(f"unknown group(s) {', '.join(bad) or repr(text)}; allowed: {', '.join(GROUPS)}")
    return tuple(g for g in GROUPS if g in wanted)


def summarize(records: list[dict], estimator: str) -> dict:
    """RMSE (azimuth, elevation, normal; deg) over the valid estimates, with the counts."""
    ests = [r.get(estimator) for r in records]
    valid = [e for e in ests if e and e.get("valid")]
    return {"rmse_azimuth_deg": rmse([e["azimuth_error_deg"] for e in valid]),
            "rmse_elevation_deg": rmse([e["elevation_error_deg"] for e in valid]),
            "rmse_normal_deg": rmse([e["normal_error_deg"] for e in valid]),
            "n_valid": len(valid), "n": len(records),
            "n_failed": sum(not finished(r) for r in records),
            "n_invalid": sum(finished(r) and not (r.get(estimator) or {}).get("valid") for r in records)}


def finished(record: dict) -> bool:
    return not record.get("error") and not record.get("refused")


def compact(run: dict) -> dict:
    """A run_vapor result cut to what the benchmark's numbers are derived from."""
    rec = {k: run.get(k) for k in ("azimuth_true_deg", "elevation_true_deg", "scan_s", "refused") if k in run}
    for name in ("model", "paper"):
        est = run.get(name)
        if not est:
            continue
        az = est["azimuth_deg"] - run["azimuth_true_deg"] if est["valid"] else None
        el = est["elevation_deg"] - run["elevation_true_deg"] if est["valid"] else None
        rec[name] = {"valid": est["valid"], "reason": est["reason"], "azimuth_deg": est["azimuth_deg"],
                     "elevation_deg": est["elevation_deg"], "azimuth_error_deg": az, "elevation_error_deg": el,
                     "normal_error_deg": est["normal_error_deg"], "uncertainty_deg": est["uncertainty_deg"],
                     "azimuth_std_deg": est.get("azimuth_std_deg"), "elevation_std_deg": est.get("elevation_std_deg"),
                     "flags": est.get("flags", [])}
        if est.get("rejected"):
            rec[name]["rejected"] = est["rejected"]  # what the validity gate turned down, scored (truth only)
    budget = (run.get("model_details") or {}).get("uncertainty_budget_deg")
    if budget is not None and "model" in rec:
        rec["model"]["uncertainty_budget_deg"] = budget
    return rec


# ----------------------------------------------------------------------------------------------- the jobs


def run_job(overrides: list[str], started: str | None = None) -> dict:
    """In a worker: one Active Vapor phase (no segmentation scoring), its wall time included. An exception comes
    back as text in "error" (some, e.g. ScenarioError, do not unpickle, which would break the whole pool).
    `started`: a file created while the trial runs (removed when it returns), so that the parent knows which
    trials were running when a worker died."""
    if started:
        Path(started).touch()
    t0 = time.perf_counter()
    try:
        out = estimation.run_vapor(overrides, segmentation_scores=False)
    except Exception as exc:  # noqa: BLE001  recorded, never lost
        out = {"error": "".join(traceback.format_exception(exc)).strip()[-4000:]}
    out["job_s"] = time.perf_counter() - t0
    if started:
        Path(started).unlink(missing_ok=True)
    return out


class Plan:
    """The benchmark's trials, deduplicated by their resolved scenario; each group lists (label, trial id)."""

    def __init__(self, extra: list[str]):
        from wiper_sim.config import ScenarioError, load_scenario

        self._load, self._error = load_scenario, ScenarioError
        self.extra = list(extra)
        self.trials: list[dict] = []
        self._by_key: dict[str, int] = {}
        self.groups: dict[str, list[tuple[dict, int]]] = {}

    def add(self, group: str, label: dict, overrides: list[str]) -> int:
        overrides = [*overrides, *self.extra]
        try:
            key = json.dumps(self._load(None, overrides).to_dict(), sort_keys=True, default=str)
            error = None
        except self._error as exc:
            key, error = json.dumps(overrides), f"ScenarioError: {exc}"
        if key not in self._by_key:
            self._by_key[key] = len(self.trials)
            self.trials.append({"id": len(self.trials), "overrides": overrides, "groups": [],
                                **({"error": error} if error else {})})
        tid = self._by_key[key]
        if group not in self.trials[tid]["groups"]:
            self.trials[tid]["groups"].append(group)
        self.groups.setdefault(group, []).append((label, tid))
        return tid

    def records(self, group: str) -> list[dict]:
        return [self.trials[tid] for _, tid in self.groups.get(group, [])]


def paper_overrides(material: str, azimuth: float, seed: int, profile: str) -> list[str]:
    return [*PAPER_BASE, f"plate.material={material}", f"plate.azimuth_deg={azimuth}", f"seed={seed}",
            f"reality.profile={profile}"]


def reality_setup():
    """(SOURCE_KEYS, realistic values, caps for the doubled values, the camera) read from the schema at run time."""
    from wiper_sim.config import load_scenario
    from wiper_sim.config import reality as R

    camera = load_scenario(None, []).camera
    realistic = R.profile_values("realistic", camera)
    caps = {}
    for f in dataclasses.fields(R.RealityConfig):
        if f.name in R.SOURCE_KEYS and f.metadata.get("hi") is not None:
            caps[f.name] = float(f.metadata["hi"])
    if "rolling_shutter_ms" in caps:  # the readout must fit in one frame period (reality_errors)
        caps["rolling_shutter_ms"] = min(caps["rolling_shutter_ms"], 1000.0 / float(camera.fps))
    return tuple(R.SOURCE_KEYS), realistic, caps


def wide_cases(poses: list[tuple[float, float]]) -> list[tuple]:
    """The wide group's trials: every pose on the mirror (background none) and on the glass over a photo, the photos
    taken in turn along the poses; ((material, background), azimuth, elevation, seed), seed = the trial's index."""
    mirror, *glass = WIDE_SURFACES
    surfaces = [s for k in range(len(poses)) for s in (mirror, glass[k % len(glass)])]
    return [(surface, *poses[k // 2], k) for k, surface in enumerate(surfaces)]


def build_plan(groups: tuple[str, ...], quick: bool, sensitivity_trials, extra: list[str]) -> tuple[Plan, dict]:
    plan = Plan(extra)
    meta: dict = {}
    seeds = estimation.PAPER_SEEDS[:1] if quick else estimation.PAPER_SEEDS
    for profile in ("ideal", "realistic"):
        group = f"paper_{profile}"
        if group in groups:
            for material in MATERIALS:
                for az in estimation.PAPER_AZIMUTHS:
                    for seed in seeds:
                        plan.add(group, {"material": material, "azimuth_deg": az, "seed": seed},
                                 paper_overrides(material, az, seed, profile))
    if "wide" in groups:
        if quick:
            cases = [(surface, az, el, k) for k, (surface, az, el) in enumerate(WIDE_QUICK)]
        else:
            cases = wide_cases([(az, el) for az in estimation.WIDE_AZIMUTHS for el in estimation.WIDE_ELEVATIONS])
        for (material, background), az, el, k in cases:
            plan.add("wide", {"material": material, "background": background, "azimuth_deg": az,
                              "elevation_deg": el, "seed": k},
                     [f"plate.material={material}", f"background={background}", f"plate.azimuth_deg={az}",
                      f"plate.elevation_deg={el}", "scan.elevation=true", f"seed={k}",
                      "reality.profile=realistic"])
    keys, realistic, caps = reality_setup()
    if "sensitivity" in groups:
        levels = sensitivity_levels(keys, realistic, caps)
        meta["sensitivity_levels"] = levels
        meta["sensitivity_trials"] = sensitivity_trials
        for material, az, seed in sensitivity_trials:
            trial = {"material": material, "azimuth_deg": az, "seed": seed}
            for profile in ("ideal", "realistic"):
                plan.add("sensitivity", {**trial, "source": f"({profile})", "level": profile},
                         paper_overrides(material, az, seed, profile))
            for lv in levels:
                plan.add("sensitivity", {**trial, "source": lv["source"], "level": lv["level"]},
                         [*paper_overrides(material, az, seed, "ideal")[:-1], *level_overrides(lv["settings"])])
    if "grain" in groups:
        if GRAIN_KEY in keys:
            value = realistic.get(GRAIN_KEY)
            key, note = f"reality.{GRAIN_KEY}", None
        else:
            from wiper_sim.config import load_scenario

            value = load_scenario(None, ["reality.profile=realistic"]).mist.grain_std
            key = GRAIN_FALLBACK_KEY
            note = (f"reality.{GRAIN_KEY} does not exist in this schema: the static grain's {GRAIN_FALLBACK_KEY} "
                    "is scaled instead")
        meta["grain"] = {"key": key, "realistic_value": value, "note": note, "trials": sensitivity_trials}
        for factor in GRAIN_FACTORS:
            for material, az, seed in sensitivity_trials:
                plan.add("grain", {"material": material, "azimuth_deg": az, "seed": seed, "factor": factor},
                         [*paper_overrides(material, az, seed, "realistic"), f"{key}={fmt(float(value) * factor)}"])
    if "random" in groups:
        trials = random_trials(RANDOM_POSES_QUICK if quick else RANDOM_POSES)
        for t in trials:
            plan.add("random", {k: v for k, v in t.items() if k != "overrides"},
                     [*PAPER_BASE[1:], *t["overrides"]])
    return plan, meta


# ----------------------------------------------------------------------------------------------- running


def _describe(trial: dict) -> str:
    rec = trial
    parts = [" ".join(o.split("=", 1)[1] if o.startswith(("plate.", "seed", "background")) else o
                      for o in trial["overrides"] if not o.startswith(PAPER_BASE))]
    if rec.get("error"):
        parts.append(f"FAILED: {rec['error'].splitlines()[0][:120]}")
    elif rec.get("refused"):
        parts.append(f"refused: {rec['refused'][:120]}")
    else:
        for name in ("model", "paper"):
            est = rec.get(name) or {}
            if est.get("valid"):
                extra = f" (1-sigma {est['uncertainty_deg']:.2f})" if name == "model" else ""
                parts.append(f"{name} normal err {est['normal_error_deg']:.2f}{extra} az err "
                             f"{est['azimuth_error_deg']:+.2f} deg")
            else:
                parts.append(f"{name} invalid: {est.get('reason', '?')[:60]}")
    return "; ".join(parts)


# The order the groups' trials are started in: the estimators' targets first, so that a run cut short (its
# partial JSON is saved after every trial with --save) has the numbers that matter most.
RUN_ORDER = ("paper_realistic", "random", "wide", "paper_ideal", "grain", "sensitivity")


def run_all(plan: Plan, workers: int, log=sys.stderr, on_record=None) -> float:
    """Runs every trial of the plan without an error yet, in RUN_ORDER of their groups; fills each trial's record
    in place and calls `on_record(elapsed_s)` after each. Returns wall s.

    A worker that dies (a crash, the OOM killer) breaks the pool and every trial in it: those that were running
    are run again, each alone in a fresh one-worker pool, so that only the one that kills its worker is lost
    (recorded with the error); those that had not started go back to a fresh pool."""
    todo = sorted((t for t in plan.trials if not t.get("error")),
                  key=lambda t: min(RUN_ORDER.index(g) if g in RUN_ORDER else len(RUN_ORDER) for g in t["groups"]))
    total, t0 = len(todo), time.perf_counter()
    state = {"done": 0}
    context = multiprocessing.get_context("spawn")
    print(f"[reality] {total} trials on {workers} worker(s)", file=log, flush=True)

    def record(trial: dict, run: dict | None, error: str | None) -> None:
        if run is not None:
            trial.update(compact(run))
            if run.get("error"):
                trial["error"] = run["error"]
            trial["wall_s"] = round(run.get("job_s", float("nan")), 2)
        if error:
            trial["error"] = error
        trial["finished_at_s"] = round(time.perf_counter() - t0, 1)
        state["done"] += 1
        done, elapsed = state["done"], time.perf_counter() - t0
        eta = elapsed / done * (total - done)
        print(f"[{done}/{total}] {elapsed / 60:.1f} min, ETA {eta / 60:.1f} min | "
              f"{','.join(trial['groups'])}: {_describe(trial)}", file=log, flush=True)
        if on_record is not None:
            on_record(elapsed)

    def run_pool(trials: list[dict], n_workers: int, final: bool, marks: Path) -> list[dict]:
        broken = []
        with ProcessPoolExecutor(max_workers=n_workers, mp_context=context) as pool:
            futures = {pool.submit(run_job, t["overrides"], str(marks / f"{t['id']}")): t for t in trials}
            pending = set(futures)
            while pending:
                finished_now, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished_now:
                    trial = futures[fut]
                    try:
                        record(trial, fut.result(), None)
                    except BrokenProcessPool as exc:
                        if final:
                            record(trial, None, f"worker process died: {exc!r}")
                        else:
                            broken.append(trial)
                    except Exception as exc:  # noqa: BLE001  recorded, never lost
                        record(trial, None, "".join(traceback.format_exception(exc)).strip()[-4000:])
        return broken

    with tempfile.TemporaryDirectory(prefix="reality_bench_") as tmp:
        marks = Path(tmp)
        while todo:
            broken = run_pool(todo, workers, False, marks)
            running = [t for t in broken if (marks / f"{t['id']}").exists()] or broken
            todo = [t for t in broken if t not in running]
            if broken:
                print(f"[reality] a worker died: {len(running)} trial(s) that were running again, each alone; "
                      f"{len(todo)} not started yet to a fresh pool", file=log, flush=True)
            for trial in running:
                (marks / f"{trial['id']}").unlink(missing_ok=True)
                run_pool([trial], 1, True, marks)
    return time.perf_counter() - t0


# ----------------------------------------------------------------------------------------------- the report


def _by(plan: Plan, group: str, **match) -> list[dict]:
    return [plan.trials[tid] for label, tid in plan.groups.get(group, [])
            if all(label.get(k) == v for k, v in match.items())]


def paper_report(plan: Plan, group: str) -> dict:
    out: dict = {"paper_method": {}, "model": {}}
    for material in MATERIALS:
        records = _by(plan, group, material=material)
        p, m = summarize(records, "paper"), summarize(records, "model")
        out["paper_method"][material] = {"rmse_deg": p["rmse_azimuth_deg"], "n_valid": p["n_valid"], "n": p["n"],
                                         "n_failed": p["n_failed"],
                                         "invalid_reasons": sorted({r["paper"]["reason"] for r in records
                                                                    if r.get("paper") and not r["paper"]["valid"]})}
        cov, n_in, n_v = coverage(records, 2.0)
        out["model"][material] = {"rmse_deg": m["rmse_azimuth_deg"], "rmse_normal_deg": m["rmse_normal_deg"],
                                  "rmse_elevation_deg": m["rmse_elevation_deg"], "n_valid": m["n_valid"],
                                  "n": m["n"], "n_failed": m["n_failed"], "within_2sigma": n_in,
                                  "coverage_2sigma": cov, "n_overconfident": count_overconfident(records, 3.0)}
    return out


def _model_paper(records: list[dict]) -> dict:
    m, p = summarize(records, "model"), summarize(records, "paper")
    return {"model_rmse_normal_deg": m["rmse_normal_deg"], "model_rmse_azimuth_deg": m["rmse_azimuth_deg"],
            "paper_method_rmse_deg": p["rmse_azimuth_deg"], "model_n_valid": m["n_valid"],
            "paper_method_n_valid": p["n_valid"], "n": m["n"], "n_failed": m["n_failed"]}


def sensitivity_report(plan: Plan, meta: dict) -> tuple[dict, dict]:
    out: dict = {}
    for lv in meta.get("sensitivity_levels", []):
        records = _by(plan, "sensitivity", source=lv["source"], level=lv["level"])
        entry = out.setdefault(lv["source"], {"keys": [f"reality.{k}" for k in lv["settings"]]})
        entry[lv["level"]] = {**_model_paper(records), "factor": lv["factor"], "settings": lv["settings"],
                              **({"capped": lv["capped"]} if lv["capped"] else {})}
    reference = {"trials": [{"material": m, "azimuth_deg": a, "seed": s} for m, a, s in
                            meta.get("sensitivity_trials", ())],
                 "grouping": {k: v["keys"] for k, v in out.items()},
                 "ideal": _model_paper(_by(plan, "sensitivity", level="ideal")),
                 "realistic": _model_paper(_by(plan, "sensitivity", level="realistic"))}
    return out, reference


def grain_report(plan: Plan, meta: dict) -> dict:
    g = meta.get("grain")
    if not g:
        return {}
    out = {"key": g["key"], "realistic_value": g["realistic_value"], "levels": {}}
    if g["note"]:
        out["note"] = g["note"]
    for factor in GRAIN_FACTORS:
        records = _by(plan, "grain", factor=factor)
        m = summarize(records, "model")
        cov, _, _ = coverage(records, 2.0)
        out["levels"][f"{factor:g}"] = {"value": float(g["realistic_value"]) * factor,
                                        "rmse_normal_deg": m["rmse_normal_deg"],
                                        "rmse_azimuth_deg": m["rmse_azimuth_deg"], "n_valid": m["n_valid"],
                                        "n": m["n"], "n_failed": m["n_failed"], "coverage_2sigma": cov}
    return out


def random_report(plan: Plan) -> dict:
    records = plan.records("random")
    if not records:
        return {}
    m, p = summarize(records, "model"), summarize(records, "paper")
    cov, n_in, n_v = coverage(records, 2.0)
    out = {"seed": RANDOM_SEED, "bounds_deg": {"azimuth": RANDOM_AZIMUTH_DEG, "elevation": RANDOM_ELEVATION_DEG},
           "n": m["n"], "rmse_normal_deg": m["rmse_normal_deg"], "rmse_azimuth_deg": m["rmse_azimuth_deg"],
           "rmse_elevation_deg": m["rmse_elevation_deg"], "n_valid": m["n_valid"], "n_failed": m["n_failed"],
           "n_invalid": m["n_invalid"], "n_overconfident": count_overconfident(records, 3.0),
           "coverage_2sigma": cov, "paper_method_rmse_deg": p["rmse_azimuth_deg"],
           "paper_method_n_valid": p["n_valid"], "by_scan": {}}
    for scan in ("azimuth_only", "elevation"):
        sub = _by(plan, "random", scan=scan)
        s = summarize(sub, "model")
        out["by_scan"][scan] = {"rmse_normal_deg": s["rmse_normal_deg"], "rmse_azimuth_deg": s["rmse_azimuth_deg"],
                                "rmse_elevation_deg": s["rmse_elevation_deg"], "n_valid": s["n_valid"], "n": s["n"],
                                "n_overconfident": count_overconfident(sub, 3.0)}
    return out


def wide_report(plan: Plan) -> dict:
    records = plan.records("wide")
    if not records:
        return {}
    m = summarize(records, "model")
    out = {**m, "n_overconfident": count_overconfident(records, 3.0), "coverage_2sigma": coverage(records)[0],
           "paper_method": summarize(records, "paper"), "by_surface": {}}
    for material, background in WIDE_SURFACES:
        sub = _by(plan, "wide", material=material, background=background)
        if sub:
            out["by_surface"][f"{material}/{background}"] = summarize(sub, "model")
    return out


def machine() -> dict:
    gpu = "no GPU"
    try:
        names = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True,
                               text=True, timeout=10).stdout.strip()
        if names:
            gpu = names.replace("\n", ", ")
    except (OSError, subprocess.SubprocessError):
        pass
    return {"cores": os.cpu_count(), "platform": platform.platform(), "python": sys.version.split()[0],
            "gpu": gpu, "mujoco_gl": os.environ.get("MUJOCO_GL")}


def commit() -> str | None:
    try:
        sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return (sha + ("-dirty" if dirty else "")) or None
    except (OSError, subprocess.SubprocessError):
        return None


def finished_part(plan: Plan) -> Plan:
    """A view of the plan with only the trials that have finished (the partial report of a run in progress)."""
    view = copy.copy(plan)
    view.groups = {g: [(label, tid) for label, tid in members if "finished_at_s" in plan.trials[tid]]
                   for g, members in plan.groups.items()}
    return view  # view.trials stays the whole list (the groups index it); unfinished trials carry no results


def report(plan: Plan, meta: dict, groups: tuple[str, ...], args, wall_s: float) -> dict:
    out: dict = {"benchmark": "reality", "commit": commit(), "machine": machine(),
                 "command": " ".join(["python", *sys.argv]), "workers": args.workers, "quick": args.quick,
                 "groups": list(groups), "wall_s": round(wall_s, 1), "group_wall_s": {}}
    for g in groups:
        recs = plan.records(g)
        out["group_wall_s"][g] = {
            "trial_s_sum": round(sum(r.get("wall_s") or 0.0 for r in recs), 1),
            "finished_at_s": max((r.get("finished_at_s") or 0.0 for r in recs), default=None), "n": len(recs)}
    out["ideal"] = paper_report(plan, "paper_ideal") if "paper_ideal" in groups else {}
    out["realistic"] = paper_report(plan, "paper_realistic") if "paper_realistic" in groups else {}
    out["realistic"]["wide"] = wide_report(plan)
    out["sensitivity"], out["sensitivity_reference"] = sensitivity_report(plan, meta)
    out["grain"] = grain_report(plan, meta)
    out["random"] = random_report(plan)
    pooled = plan.records("paper_realistic") + plan.records("random")
    seen, unique = set(), []
    for r in pooled:
        if r["id"] not in seen:
            seen.add(r["id"])
            unique.append(r)
    cov, n_in, n_v = coverage(unique, 2.0)
    out["coverage_2sigma"] = cov
    out["coverage_2sigma_counts"] = {"within": n_in, "valid": n_v, "groups": ["paper_realistic", "random"]}
    out["n_trials"] = len(plan.trials)
    out["n_failed"] = sum(not finished(t) for t in plan.trials)
    out["trials"] = plan.trials
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print the result as indented JSON")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quick", action="store_true",
                        help="a small subset of every group: one seed, 2 wide poses, one sensitivity trial, "
                             f"{RANDOM_POSES_QUICK} random poses")
    parser.add_argument("--groups", default=None, help=f"comma-separated subset of {','.join(GROUPS)} (default: all)")
    parser.add_argument("--save", default=None, help="also write the JSON to this file")
    parser.add_argument("--sensitivity-trials", default=None, metavar="MATERIAL:AZ[:SEED],...",
                        help="the sensitivity and grain trial set (default: mirror and glass at -20 and +20, seed 0; "
                             "--quick: mirror at +20)")
    parser.add_argument("--set", dest="extra", action="append", default=[], metavar="KEY=VALUE",
                        help="a scenario override added to every trial (repeatable)")
    parser.add_argument("--dry-run", action="store_true", help="list the trials per group and run nothing")
    args = parser.parse_args()
    try:
        groups = parse_groups(args.groups)
        trials = (parse_trials(args.sensitivity_trials) if args.sensitivity_trials
                  else SENSITIVITY_TRIALS_QUICK if args.quick else SENSITIVITY_TRIALS)
    except ValueError as exc:
        parser.error(str(exc))
    if args.workers < 1:
        parser.error("--workers must be at least 1")

    plan, meta = build_plan(groups, args.quick, trials, args.extra)
    if args.dry_run:
        print(json.dumps({"n_trials": len(plan.trials),
                          "groups": {g: {"n": len(v), "distinct": len({t for _, t in v})} for g, v in
                                     plan.groups.items()},
                          "invalid": [t for t in plan.trials if t.get("error")],
                          "trials": [{"id": t["id"], "groups": t["groups"], "overrides": t["overrides"]}
                                     for t in plan.trials]}, indent=2))
        return 0
    def save_partial(elapsed_s: float) -> None:
        if args.save:
            partial = report(finished_part(plan), meta, groups, args, elapsed_s)
            partial["partial"] = {"finished": sum("finished_at_s" in t for t in plan.trials), "of": len(plan.trials)}
            Path(args.save).write_text(json.dumps(partial, indent=2, default=float) + "\n")

    wall = run_all(plan, args.workers, on_record=save_partial)
    result = report(plan, meta, groups, args, wall)
    text = json.dumps(result, indent=2 if args.json else None, default=float)
    if args.save:
        Path(args.save).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
