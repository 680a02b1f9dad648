"""benchmarks/reality.py's pure helpers: RMSE, the 2-sigma coverage, overconfidence, the random poses, the
sensitivity's sources and levels, the group and trial parsing. No simulation."""

import importlib.util
import math
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("reality_benchmark", REPO / "benchmarks" / "reality.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _rec(err, sigma, valid=True, **extra):
    return {"model": {"valid": valid, "normal_error_deg": err if valid else None,
                      "uncertainty_deg": sigma if valid else None, "azimuth_error_deg": err if valid else None,
                      "elevation_error_deg": 0.0 if valid else None}, **extra}


def test_rmse_skips_none(bench):
    assert bench.rmse([3.0, None, -4.0]) == pytest.approx(math.sqrt(12.5))
    assert bench.rmse([None]) is None
    assert bench.rmse([]) is None


def test_coverage_and_overconfidence(bench):
    records = [_rec(0.5, 1.0), _rec(2.0, 1.0), _rec(2.5, 1.0), _rec(3.5, 1.0), _rec(None, None, valid=False),
               {"error": "boom"}]
    fraction, n_in, n_valid = bench.coverage(records, 2.0)
    assert (n_in, n_valid) == (2, 4)  # 0.5 and 2.0 (the bound counts as within)
    assert fraction == pytest.approx(0.5)
    assert bench.count_overconfident(records, 3.0) == 1  # 3.5 > 3
    assert bench.coverage([{"error": "x"}]) == (None, 0, 0)


def test_summarize_counts(bench):
    records = [_rec(1.0, 1.0), _rec(None, None, valid=False), {"error": "boom"}, {"refused": "no"}]
    s = bench.summarize(records, "model")
    assert (s["n"], s["n_valid"], s["n_failed"], s["n_invalid"]) == (4, 1, 2, 1)
    assert s["rmse_normal_deg"] == pytest.approx(1.0)


def test_random_poses_deterministic_and_bounded(bench):
    a, b = bench.draw_random_poses(24), bench.draw_random_poses(24)
    assert a == b and len(a) == 24
    assert all(abs(az) <= 40.0 and abs(el) <= 20.0 for az, el in a)
    assert bench.draw_random_poses(6) == a[:6]  # --quick runs a prefix
    assert len(set(a)) == 24
    trials = bench.random_trials(24)
    assert [t["material"] for t in trials[:4]] == ["mirror", "glass", "mirror", "glass"]
    assert sum(t["scan"] == "elevation" for t in trials) == 12
    assert {t["scan"] for t in trials if t["material"] == "glass"} == {"azimuth_only", "elevation"}
    assert all(t["background"] == "none" for t in trials if t["material"] == "mirror")
    assert all(t["background"] != "none" for t in trials if t["material"] == "glass")
    assert len({t["seed"] for t in trials}) == 24


def test_sensitivity_levels_from_keys(bench):
    keys = ("hand_eye_translation_mm", "hand_eye_rotation_deg", "focal_error_pct", "rolling_shutter_ms", "webcam",
            "mist_grain", "mist_grain_amplitude", "new_key")
    realistic = {"hand_eye_translation_mm": 0.6, "hand_eye_rotation_deg": 0.2, "focal_error_pct": 0.5,
                 "rolling_shutter_ms": 25.0, "webcam": "realistic", "mist_grain": "realistic",
                 "mist_grain_amplitude": 0.3, "new_key": 1.0}
    groups = bench.source_groups(keys)
    assert groups["hand_eye"] == ("hand_eye_translation_mm", "hand_eye_rotation_deg")
    assert groups["intrinsics"] == ("focal_error_pct",)  # principal point absent here
    assert groups["mist_grain"] == ("mist_grain", "mist_grain_amplitude")
    assert groups["new_key"] == ("new_key",) and groups["webcam"] == ("webcam",)
    levels = bench.sensitivity_levels(keys, realistic, caps={"rolling_shutter_ms": 33.3})
    by = {(lv["source"], lv["level"]): lv for lv in levels}
    assert by[("hand_eye", "x2")]["settings"] == {"hand_eye_translation_mm": 1.2, "hand_eye_rotation_deg": 0.4}
    assert ("webcam", "x1") in by and ("webcam", "x2") not in by  # a choice is only switched on
    assert by[("mist_grain", "x2")]["settings"] == {"mist_grain": "realistic", "mist_grain_amplitude": 0.6}
    shutter = by[("rolling_shutter_ms", "x2")]
    assert shutter["capped"] == ["rolling_shutter_ms"] and shutter["settings"]["rolling_shutter_ms"] == 33.3
    assert shutter["factor"] == pytest.approx(33.3 / 25.0)
    assert bench.level_overrides({"webcam": "realistic", "focal_error_pct": 1.0}) == [
        "reality.profile=ideal", "reality.webcam=realistic", "reality.focal_error_pct=1.0"]


def test_sensitivity_levels_from_the_schema(bench):
    """The schema's own keys and values, read at run time: every key in exactly one source, x2 valid."""
    from wiper_sim.config import load_scenario

    keys, realistic, caps = bench.reality_setup()
    levels = bench.sensitivity_levels(keys, realistic, caps)
    covered = {k for lv in levels for k in lv["settings"]}
    assert covered == set(keys)
    for lv in levels:
        load_scenario(None, bench.level_overrides(lv["settings"]))  # no ScenarioError (caps applied)


def test_parse_groups_and_trials(bench):
    assert bench.parse_groups(None) == bench.GROUPS
    assert bench.parse_groups("random,paper_ideal") == ("paper_ideal", "random")
    with pytest.raises(ValueError, match="allowed: paper_ideal"):
        bench.parse_groups("paper,random")
    assert bench.parse_trials("mirror:-20:1,glass:20") == (("mirror", -20.0, 1), ("glass", 20.0, 0))
    with pytest.raises(ValueError):
        bench.parse_trials("wood:10")
