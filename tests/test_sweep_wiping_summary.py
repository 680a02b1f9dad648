"""How a sweep's wiping went: the wiping figures of summary.json and alpha_grid.png, from hand-made records."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from matplotlib import image

from wiper_sim.sweep import plan_sweep
from wiper_sim.sweep.plots import grid_cells, record_surface, record_true_pose, write_plots
from wiper_sim.sweep.summary import group_stats, summarize


def _plan(tmp_path: Path, grid: dict):
    path = tmp_path / "t.yaml"
    path.write_text(yaml.safe_dump({"name": "t", "sweep": {"grid": grid}}, sort_keys=False))
    return plan_sweep(path)


def _record(trial, status: str = "ok", **fields) -> dict:
    """A record of `trial` that wiped well unless `fields` say otherwise."""
    s = trial.scenario
    return {"trial_id": trial.id, "trial_name": trial.name, "params": trial.params, "status": status,
            "material": s.plate.material, "background": s.background, "azimuth_true_deg": s.plate.azimuth_deg,
            "elevation_true_deg": s.plate.elevation_deg, "alpha_pct": 60.0, "alpha_true_pct": 62.0,
            "force_in_band_frac_true": 1.0, "force_max_true_n": 6.0, "safety_stop": False, "safety_reason": None,
            "wipe_normal_choice": "model", "wipe_normal_error_deg": 2.0} | fields


REFUSED = dict(alpha_pct=None, alpha_true_pct=None, force_in_band_frac_true=None, force_max_true_n=None,
               wipe_normal_error_deg=8.0)
STOPPED = dict(alpha_pct=5.0, force_in_band_frac_true=None, safety_stop=True, wipe_normal_error_deg=6.0,
               safety_reason="F_n = 30 N (joint-torque estimate) exceeded wipe.force_limit_n = 15 N")


@pytest.fixture
def grid_plan(tmp_path):
    """2 azimuths x 2 elevations x 2 seeds: 8 trials."""
    return _plan(tmp_path, {"plate.azimuth_deg": [0, 20], "plate.elevation_deg": [0, 10], "seed": [0, 1]})


def _four_kinds(plan) -> list[dict]:
    """Wiped well; force out of band along the model's fit beyond its claim; a safety stop; refused, older
    record (no wipe_normal_choice)."""
    t = plan.trials
    refused = _record(t[3], "refused: the stroke along the stain is out of reach", **REFUSED)
    del refused["wipe_normal_choice"]
    return [_record(t[0]),
            _record(t[1], alpha_pct=20.0, force_in_band_frac_true=0.5, wipe_normal_choice="model_beyond_claim",
                    wipe_normal_error_deg=4.0),
            _record(t[2], **STOPPED), refused]


def test_group_stats_counts_how_the_wiping_went(grid_plan):
    stats = group_stats(_four_kinds(grid_plan))
    assert (stats["n_trials"], stats["n_ok"], stats["n_failed"]) == (4, 3, 1)
    assert stats["n_wiped"] == 3 and stats["min_alpha_pct"] == 5.0
    assert stats["mean_alpha_pct"] == pytest.approx(85.0 / 3)
    assert stats["n_safety_stops"] == 1
    assert (stats["n_force_scored"], stats["n_force_in_band_95"]) == (2, 1)
    assert stats["mean_wipe_normal_error_deg"] == pytest.approx(5.0)  # the refused trial's chosen normal counts


def test_in_band_95_includes_its_boundary_and_an_empty_group_has_no_figures(grid_plan):
    t = grid_plan.trials
    stats = group_stats([_record(t[0], force_in_band_frac_true=0.95), _record(t[1], force_in_band_frac_true=0.9499)])
    assert (stats["n_force_scored"], stats["n_force_in_band_95"]) == (2, 1)
    empty = group_stats([])
    assert (empty["n_wiped"], empty["n_safety_stops"], empty["n_force_scored"], empty["n_force_in_band_95"]) == (
        0, 0, 0, 0)
    assert empty["min_alpha_pct"] is None and empty["mean_wipe_normal_error_deg"] is None


def test_summarize_groups_by_wipe_normal_choice(grid_plan):
    summary = summarize(grid_plan, _four_kinds(grid_plan))
    by_choice = summary["by_wipe_normal_choice"]
    assert set(by_choice) == {"model", "model_beyond_claim", "unknown"}
    assert {k: g["n_trials"] for k, g in by_choice.items()} == {"model": 2, "model_beyond_claim": 1, "unknown": 1}
    assert by_choice["model"]["n_safety_stops"] == 1 and by_choice["model"]["min_alpha_pct"] == 5.0
    assert by_choice["model_beyond_claim"]["n_force_in_band_95"] == 0
    assert by_choice["unknown"]["n_wiped"] == 0 and by_choice["unknown"]["n_failed"] == 1
    assert summary["overall"]["n_wiped"] == 3 and set(summary["by_material"]) == {"mirror"}
    assert len(summary["missing"]) == 4


def test_alpha_grid_cells_say_mean_count_marks_and_outcome(grid_plan):
    t = grid_plan.trials  # t[2k] and t[2k+1] share a pose (seeds 0 and 1)
    records = [_record(t[0], alpha_pct=40.0), _record(t[1], alpha_pct=60.0, force_in_band_frac_true=0.5),
               _record(t[2], **STOPPED), _record(t[4], "refused: out of reach", **REFUSED),
               _record(t[5], "error: boom", **REFUSED),
               {"trial_id": t[6].id, "params": t[6].params, "status": "crashed: worker killed by SIGSEGV"}]
    cells = grid_cells(records, [record_surface(grid_plan, r) for r in records],
                       [record_true_pose(grid_plan, r) for r in records])
    assert set(cells) == {"mirror"}
    mirror = cells["mirror"]
    assert mirror[(0.0, 0.0)].mean_alpha_pct == 50.0 and mirror[(0.0, 0.0)].text() == "50.0 *\nn=2"
    assert mirror[(0.0, 10.0)].text() == "5.0 S"
    assert mirror[(20.0, 0.0)].text() == "refused, failed\nn=2"
    assert mirror[(20.0, 10.0)].text() == "crashed"  # a record without truth sits at its scenario's pose


def test_alpha_grid_png_is_written_for_a_2x2_grid(grid_plan, tmp_path):
    records = _four_kinds(grid_plan) + [_record(grid_plan.trials[4], alpha_pct=35.0),
                                        _record(grid_plan.trials[6], background="coffee")]
    made, notes = write_plots(grid_plan, records, tmp_path)
    assert str(tmp_path / "alpha_grid.png") in made and "alpha_grid.png" not in notes
    pixels = image.imread(tmp_path / "alpha_grid.png")
    height, width = pixels.shape[:2]
    assert height > 300 and width > 500  # two panels (mirror, mirror/coffee) and a colour bar
    assert pixels[..., :3].std() > 0.05  # not a blank canvas


def test_alpha_grid_is_skipped_with_a_reason_for_a_single_pose(tmp_path):
    plan = _plan(tmp_path, {"seed": [0, 1]})
    made, notes = write_plots(plan, [_record(t) for t in plan.trials], tmp_path)
    assert not (tmp_path / "alpha_grid.png").exists() and "alpha_grid.png" not in [Path(m).name for m in made]
    assert notes["alpha_grid.png"].startswith("the records span 1 true azimuth(s) and 1 true elevation(s)")
