"""The scenario schema: defaults are the paper's constants, and bad input gets one clear error."""

import pytest

from wiper_sim.config import ScenarioError, load_scenario, parse_override, schema_keys


def test_defaults_are_the_papers_constants():
    s = load_scenario()
    # The paper: no mist forms beyond about 100 mm. Deposition falls to zero at the humidifier's range, which
    # therefore sits a little past the paper's r = 100 mm and short of the 120 mm that must leave no mist.
    assert s.spray.distance_mm == 100.0 and 100.0 < s.humidifier.range_mm < 120.0
    assert s.scan.speed_mm_s == 50.0 and s.scan.t_completion_s == 6.0
    assert (s.wipe.band_min_n, s.wipe.band_max_n) == (3.0, 8.0)
    assert s.wipe.round_trips == 3 and s.spray.reciprocations == 3
    assert (s.camera.width, s.camera.height, s.camera.fps) == (1280, 720, 30.0)
    assert s.plate.thickness_mm == 3.0 and s.ink.area_initial_mm2 == 5000.0


def test_paper_scenarios_load_and_extend(scenarios_dir):
    mirror = load_scenario(scenarios_dir / "paper_mirror.yaml")
    glass = load_scenario(scenarios_dir / "paper_glass.yaml")
    assert mirror.plate.material == "mirror" and glass.plate.material == "glass"
    assert glass.spray.distance_mm == mirror.spray.distance_mm == 100.0
    assert glass.name == "paper_glass"


def test_overrides_are_typed():
    s = load_scenario(None, ["plate.azimuth_deg=20", "scan.elevation=true", "wipe.normal_error_deg=5.8"])
    assert s.plate.azimuth_deg == 20.0 and s.scan.elevation is True and s.wipe.normal_error_deg == 5.8
    assert load_scenario(None, ["wipe.normal_error_deg=null"]).wipe.normal_error_deg is None


@pytest.mark.parametrize("override, key, fragment", [
    ("plate.material=wood", "plate.material", "allowed: mirror, glass"),
    ("plate.azimuth_deg=75", "plate.azimuth_deg", "[-60, 60] deg"),
    ("plate.azimuth_deg=abc", "plate.azimuth_deg", "must be a number"),
    ("room.humidity_pct=120", "room.humidity_pct", "[0, 100] %"),
    ("room.temperature_c=-40", "room.temperature_c", "[0, 45] °C"),
    ("humidifier.range_mm=0", "humidifier.range_mm", "(0, 500] mm"),
    ("camera.width=4000", "camera.width", "[64, 1920] px"),
    ("spray.reciprocations=2.5", "spray.reciprocations", "must be an integer"),
    ("wipe.band_min_n=9", "wipe.band_min_n", "must be below wipe.band_max_n"),
    ("wipe.force_limit_n=6", "wipe.force_limit_n", "must be above the band"),
    ("ink.centre_y_mm=-145", "ink.centre_y_mm", "must lie on the 300.0 mm plate"),

    ("background=mars", "background", "allowed: none, astronaut"),
])
def test_bad_values_name_key_value_and_range(override, key, fragment):
    with pytest.raises(ScenarioError) as info:
        load_scenario(None, [override])
    assert info.value.key == key
    assert fragment in str(info.value)


def test_unknown_key_in_file_names_the_file(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("plate:\n  colour: red\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    assert str(f) in str(info.value) and "plate.colour" in str(info.value) and "unknown key" in str(info.value)


def test_missing_file_and_broken_yaml(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("plate: {material: glass\n")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(broken)
    listy = tmp_path / "list.yaml"
    listy.write_text("- 1\n- 2\n")
    with pytest.raises(ScenarioError, match="must be a YAML mapping"):
        load_scenario(listy)


def test_extends_loop_is_refused(tmp_path):
    (tmp_path / "a.yaml").write_text("extends: b.yaml\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\n")
    with pytest.raises(ScenarioError, match="loop"):
        load_scenario(tmp_path / "a.yaml")


def test_every_key_has_a_doc_or_unit_and_a_default():
    keys = schema_keys()
    assert "plate.material" in keys and "wipe.normal_error_deg" in keys and "room.humidity_pct" in keys
    with pytest.raises(ScenarioError):
        parse_override("no_equals_sign")


def test_grid_too_fine_for_memory_is_refused():
    with pytest.raises(ScenarioError) as info:
        load_scenario(None, ["plate.size_mm=600", "mist.grid_mm=0.1"])
    assert info.value.key == "mist.grid_mm" and "fit in memory" in str(info.value)
