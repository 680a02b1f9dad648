"""Loading a scenario: layers of `extends`, overrides (`--set`), coercion and range checks against the schema,
validation and the sweep block."""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from wiper_sim.config.bounds import MAX_EXTENDS, MAX_NAME_CHARS, MAX_SWEEP_TRIALS
from wiper_sim.config.errors import ScenarioError, _unsafe_char
from wiper_sim.config.calibration import resolve_calibration
from wiper_sim.config.force_profiles import resolve_force
from wiper_sim.config.reality import resolve_reality
from wiper_sim.config.schema import Scenario, _cross_field_errors
from wiper_sim.config.yaml_input import _load_yaml, _read_yaml, _yaml_problem


# --------------------------------------------------------------------------------------------- loading


def _allowed_text(f: dataclasses.Field) -> str:
    meta = f.metadata
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    if meta.get("choices"):
        return "allowed: " + ", ".join(map(str, meta["choices"]))
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and hi is not None:
        left = "(" if meta.get("lo_open") else "["
        return f"allowed: {left}{lo:g}, {hi:g}]{unit}"
    return f"allowed: any {f.type}"


def _base_type(annotation) -> tuple[type, bool]:
    """The scalar type of a field's annotation and whether None is allowed."""
    hint = eval(annotation, vars(typing)) if isinstance(annotation, str) else annotation
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        return non_none[0], True
    return hint, False


def _coerce(source: str, key: str, f: dataclasses.Field, value: Any):
    kind, optional = _base_type(f.type)
    if value is None:
        if optional:
            return None
        raise ScenarioError(source, key, value, f"a value is required; {_allowed_text(f)}")
    if kind is bool:
        if not isinstance(value, bool):
            raise ScenarioError(source, key, value, "must be true or false")
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(source, key, value, f"must be an integer; {_allowed_text(f)}")
    elif kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(source, key, value, f"must be a number; {_allowed_text(f)}")
        try:
            value = float(value)
        except OverflowError:  # an integer beyond 1.8e308
            raise ScenarioError(source, key, value, f"too large for a number; {_allowed_text(f)}") from None
        if not math.isfinite(value):
            raise ScenarioError(source, key, value, f"must be finite; {_allowed_text(f)}")
    elif kind is str:
        if not isinstance(value, str):
            raise ScenarioError(source, key, value, f"must be a string; {_allowed_text(f)}")
        # Free text may span lines (a YAML `>` block); a name that becomes a file name must be one plain line.
        text_ok = "" if f.metadata.get("file_name") else "\n\t"
        if any(_unsafe_char(c) and c not in text_ok for c in value):
            raise ScenarioError(source, key, value, "must be one line of text: no newlines, tabs or other control "
                                "characters" if not text_ok else "must be text: no NUL or other control characters "
                                "(newlines and tabs are fine)")
        if f.metadata.get("file_name") and (not value or len(value) > MAX_NAME_CHARS or "/" in value
                                            or "\\" in value or value in (".", "..")):
            raise ScenarioError(source, key, value, f"must be usable as a file name: 1 to {MAX_NAME_CHARS} "
                                "characters, no / or \\, not . or ..")
    meta = f.metadata
    if meta.get("choices") and value not in meta["choices"]:
        raise ScenarioError(source, key, value, _allowed_text(f))
    if kind in (int, float):
        lo, hi = meta.get("lo"), meta.get("hi")
        below = lo is not None and (value <= lo if meta.get("lo_open") else value < lo)
        if below or (hi is not None and value > hi):
            raise ScenarioError(source, key, value, _allowed_text(f))
    return value


def _fields(cls) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cls) if not f.metadata.get("internal")}


def _is_section(f: dataclasses.Field) -> bool:
    return isinstance(f.default_factory, type) and dataclasses.is_dataclass(f.default_factory)


def _apply(target, data: dict, source: str, prefix: str = "") -> None:
    """Write `data` (nested dicts) into the dataclass `target`, validating every leaf."""
    if not isinstance(data, dict):
        raise ScenarioError(source, prefix.rstrip(".") or "<top level>", data, "must be a mapping of keys to values")
    known = _fields(type(target))
    for name, value in data.items():
        key = f"{prefix}{name}"
        if name not in known:
            raise ScenarioError(source, key, value, "unknown key; allowed: " + ", ".join(sorted(known)))
        f = known[name]
        if _is_section(f):
            _apply(getattr(target, name), value, source, key + ".")
        else:
            setattr(target, name, _coerce(source, key, f, value))


def schema_keys() -> dict[str, dataclasses.Field]:
    """Every settable dotted key with its field (for --set, sweeps and documentation)."""
    out: dict[str, dataclasses.Field] = {}

    def walk(cls, prefix):
        for name, f in _fields(cls).items():
            if _is_section(f):
                walk(f.default_factory, f"{prefix}{name}.")
            else:
                out[prefix + name] = f

    walk(Scenario, "")
    return out



def parse_override(text: str, source: str = "--set") -> tuple[str, Any]:
    """`key=value` with the value read as YAML (so 20 is a number, true a bool, null unset)."""
    if "=" not in text:
        raise ScenarioError(source, text, text, "expected KEY=VALUE, e.g. plate.azimuth_deg=20")
    key, raw = text.split("=", 1)
    key = key.strip()
    if key not in schema_keys():
        raise ScenarioError(source, key, raw, "unknown key; see `wiper-sim keys` for the list")
    try:
        value = _load_yaml(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        where, refused, problem = _yaml_problem(exc, raw)
        raise ScenarioError(source, key, raw, f"{'refused' if refused else 'not a YAML value'} ({where}): "
                            f"{problem}") from None
    return key, value


def flatten(data: dict, prefix: str = "", *, lists_as_json: bool = False) -> dict:
    """Nested dicts to dotted keys ({'plate': {'azimuth_deg': 20}} -> {'plate.azimuth_deg': 20}); the inverse of
    `nest`. With `lists_as_json` (for flat tables), lists and tuples become JSON text and an empty dict "{}"."""
    out: dict = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and (value or not lists_as_json):
            out.update(flatten(value, name + ".", lists_as_json=lists_as_json))
        elif isinstance(value, dict):
            out[name] = "{}"
        elif lists_as_json and isinstance(value, (list, tuple)):
            out[name] = json.dumps(value, allow_nan=False)
        else:
            out[name] = value
    return out


def nest(dotted: dict[str, Any]) -> dict:
    """{'plate.azimuth_deg': 20} -> {'plate': {'azimuth_deg': 20}}."""
    out: dict = {}
    for key, value in dotted.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out



def _resolve(path: Path, source: str, key: str, shown: Any) -> Path:
    try:
        return path.resolve()
    except ValueError:  # an embedded NUL byte
        raise ScenarioError(source, key, shown, "not a usable path (it holds a NUL byte)") from None
    except OSError as exc:
        raise ScenarioError(source, key, shown, f"not a usable path: {exc.strerror}") from None


def _load_layers(path: Path, seen: tuple[Path, ...] = ()) -> list[tuple[str, dict]]:
    """The file and the files it extends, base first, as (source, data) pairs."""
    path = _resolve(path, str(seen[-1]) if seen else "scenario", "extends" if seen else "file", str(path))
    if path in seen:
        chain = " -> ".join(str(p) for p in (*seen, path))
        raise ScenarioError(str(path), "extends", chain, "scenarios must not extend each other in a loop")
    data = _read_yaml(path, str(seen[-1]) if seen else "scenario")
    layers: list[tuple[str, dict]] = []
    parent = data.pop("extends", None)
    if parent is not None:
        if not isinstance(parent, str) or not parent.strip():
            raise ScenarioError(str(path), "extends", parent, "must be the path of another scenario file")
        if len(seen) + 1 >= MAX_EXTENDS:
            raise ScenarioError(str(path), "extends", parent,
                                f"at most {MAX_EXTENDS} scenario files in one extends chain")
        layers = _load_layers((path.parent / parent), (*seen, path))
    layers.append((str(path), data))
    return layers


def load_scenario(path: str | Path | None = None, overrides: list[str] | dict | None = None) -> Scenario:
    """The scenario in `path` (defaults if None), its `extends` chain applied first, then `overrides`."""
    scenario = Scenario()
    sweep: dict | None = None
    if path is not None:
        for source, data in _load_layers(Path(path)):
            data = dict(data)
            if "sweep" in data:
                sweep = data.pop("sweep")
                _check_sweep(source, sweep)
            _apply(scenario, data, source)
            scenario.source = source
    if overrides:
        items = overrides.items() if isinstance(overrides, dict) else (parse_override(o) for o in overrides)
        for key, value in items:
            if key not in schema_keys():
                raise ScenarioError("--set", key, value, "unknown key; see `wiper-sim keys` for the list")
            _apply(scenario, nest({key: value}), "--set")
    scenario.sweep = sweep
    # The reality profile fills the sources no layer set (an explicit key wins, from any layer); the scenario then
    # holds every value, so its dict (a log's /run/scenario) replays with the same values.
    scenario.reality = resolve_reality(scenario.reality, scenario.camera)
    scenario.force = resolve_force(scenario.force)  # the force profile, the same way (config/force_profiles.py)
    scenario.calibration = resolve_calibration(scenario.calibration, scenario.reality.profile, scenario.camera)
    validate(scenario)
    return scenario


def validate(scenario: Scenario) -> Scenario:
    """Raise ScenarioError for the first cross-field rule the scenario breaks."""
    for key, value, allowed in _cross_field_errors(scenario):
        raise ScenarioError(scenario.source, key, value, allowed)
    return scenario


def _check_sweep(source: str, sweep: Any) -> None:
    """A sweep is `grid: {key: [values]}` and/or `list: [{key: value}, ...]`; each key must exist."""
    if not isinstance(sweep, dict) or not sweep:
        raise ScenarioError(source, "sweep", sweep, "must be a mapping with `grid` and/or `list`")
    keys = schema_keys()
    grid, rows = sweep.get("grid") or {}, sweep.get("list") or []
    n = 0  # the trials it expands to (a malformed grid or list is refused below)
    if isinstance(grid, dict) and isinstance(rows, list):
        n = math.prod(len(v) if isinstance(v, list) else 1 for v in grid.values()) * max(1, len(rows))
    if n > MAX_SWEEP_TRIALS:
        raise ScenarioError(source, "sweep", f"{n} trials", f"a sweep expands to at most {MAX_SWEEP_TRIALS} trials")
    for part, body in sweep.items():
        if part == "grid":
            if not isinstance(body, dict) or not body:
                raise ScenarioError(source, "sweep.grid", body, "must map keys to non-empty lists of values")
            for key, values in body.items():
                if key not in keys:
                    raise ScenarioError(source, f"sweep.grid.{key}", values, "unknown key")
                if not isinstance(values, list) or not values:
                    raise ScenarioError(source, f"sweep.grid.{key}", values, "must be a non-empty list")
        elif part == "list":
            if not isinstance(body, list) or not body:
                raise ScenarioError(source, "sweep.list", body, "must be a non-empty list of {key: value} mappings")
            for i, item in enumerate(body):
                if not isinstance(item, dict):
                    raise ScenarioError(source, f"sweep.list[{i}]", item, "must be a mapping of keys to values")
                for key in item:
                    if key not in keys:
                        raise ScenarioError(source, f"sweep.list[{i}].{key}", item[key], "unknown key")
        else:
            raise ScenarioError(source, f"sweep.{part}", body, "unknown sweep part; allowed: grid, list")
