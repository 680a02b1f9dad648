"""A sweep's plan: the scenario's `sweep:` block expanded into trials, each validated, with its id and name."""

from __future__ import annotations

import hashlib
import itertools
import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from wiper_sim.config import Scenario, ScenarioError, load_scenario, parse_override
from wiper_sim.sweep.records import flatten

MANIFEST_FORMAT = "wiper_sim.sweep/1"
# Scenario keys that name a trial but do not change it: not part of the trial id.
NON_PHYSICAL_KEYS = ("name", "description")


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


def scenario_value(scenario: Scenario, dotted: str) -> Any:
    """The value of a dotted scenario key (`plate.azimuth_deg`)."""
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
        params = {k: scenario_value(scenario, k) for k in values}
        name = trial_name(base.name, params, swept)
        tid = trial_id(scenario)
        if tid in seen:
            raise ScenarioError(source, "sweep", name, f"resolves to the same trial as {seen[tid]}; "
                                "every sweep row must differ")
        seen[tid] = name
        trials.append(Trial(tid, name, params, scenario))
    return SweepPlan(source, overrides, base, trials)
