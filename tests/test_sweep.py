"""Sweeps: expansion, ids, validation before running, resume after a kill, failures, pool vs in-process.

The machinery tests inject `fake_trial` (a module-level function, so spawned workers can import it): a deterministic
record computed from the scenario, which on purpose also draws from NumPy's GLOBAL generator, so a runner that does
not re-seed it per trial gives different numbers in a reused pool worker than in-process. It tests the sweep
infrastructure only; no number from it is reported anywhere. The tests marked slow run the twin's real trial.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from wiper_sim.cli import main
from wiper_sim.config import ScenarioError
from wiper_sim.sweep import (RESULTS_CSV, RESULTS_JSONL, comparable, plan_sweep, read_jsonl, run_sweep,
                             trial_id)

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
SMALL = ["camera.width=320", "camera.height=180", "spray.reciprocations=1", "wipe.round_trips=1",
         "camera.motion_blur=false"]


# --------------------------------------------------------------------------------------------- injected trials


def fake_trial(scenario) -> dict:
    """A deterministic stand-in record (infrastructure tests only); sleeps WIPER_TEST_TRIAL_SLEEP_S first."""
    delay = float(os.environ.get("WIPER_TEST_TRIAL_SLEEP_S", "0"))
    if delay:
        time.sleep(delay)
    noise = float(np.random.normal())  # the global generator on purpose: the runner must seed it per trial
    az, el = scenario.plate.azimuth_deg, scenario.plate.elevation_deg
    return {"scenario": scenario.name, "seed": scenario.seed, "status": "ok", "material": scenario.plate.material,
            "background": scenario.background, "azimuth_true_deg": az, "elevation_true_deg": el,
            "azimuth_est_deg": az + noise, "elevation_est_deg": el - noise / 2, "normal_error_deg": abs(noise),
            "alpha_pct": 50.0 + noise, "alpha_true_pct": 55.0, "estimates": {"model": {"azimuth_deg": az + noise,
                                                                                       "flags": ["x"]}},
            "frame_fscores": [0.5, 0.6], "wall_time_s": delay, "nan_value": float("nan"),
            "array": np.arange(3)}


def flaky_trial(scenario) -> dict:
    """Raises for positive azimuths."""
    if scenario.plate.azimuth_deg > 0:
        raise RuntimeError("boom at positive azimuth")
    return fake_trial(scenario)


def dying_trial(scenario) -> dict:
    """Kills its own worker process for seed 1."""
    if scenario.seed == 1:
        os._exit(7)
    return fake_trial(scenario)


def affinity_trial(scenario) -> dict:
    """fake_trial's record with the cores its process may run on and its render threads."""
    return {**fake_trial(scenario), "cores": sorted(os.sched_getaffinity(0)),
            "render_threads": os.environ.get("LP_NUM_THREADS")}


# --------------------------------------------------------------------------------------------- helpers


def write_scenario(tmp_path: Path, sweep: dict | None, name: str = "t", **extra) -> Path:
    data = {"name": name, **extra}
    if sweep is not None:
        data["sweep"] = sweep
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


GRID = {"grid": {"plate.material": ["mirror", "glass"], "plate.azimuth_deg": [-20, 0, 20]}}


def records_by_id(out: Path) -> dict[str, dict]:
    return {r["trial_id"]: r for r in read_jsonl(out / RESULTS_JSONL)}


# --------------------------------------------------------------------------------------------- expansion and ids


def test_grid_is_the_cartesian_product_in_file_order(tmp_path):
    plan = plan_sweep(write_scenario(tmp_path, GRID))
    got = [(t.scenario.plate.material, t.scenario.plate.azimuth_deg) for t in plan.trials]
    assert got == [(m, a) for m in ("mirror", "glass") for a in (-20.0, 0.0, 20.0)]
    assert plan.trials[0].name == "t:material=mirror,azimuth_deg=-20"
    assert plan.trials[0].params == {"plate.material": "mirror", "plate.azimuth_deg": -20.0}
    assert all(t.scenario.sweep is None for t in plan.trials)


def test_list_rows_and_list_times_grid(tmp_path):
    rows = [{"plate.material": "mirror"}, {"plate.material": "glass", "background": "coffee"}]
    only_list = plan_sweep(write_scenario(tmp_path, {"list": rows}, name="l"))
    assert [(t.scenario.plate.material, t.scenario.background) for t in only_list.trials] == [
        ("mirror", "none"), ("glass", "coffee")]
    both = plan_sweep(write_scenario(tmp_path, {"list": rows, "grid": {"seed": [0, 1, 2]}}, name="b"))
    assert [(t.scenario.plate.material, t.scenario.background, t.scenario.seed) for t in both.trials] == [
        (m, b, s) for m, b in (("mirror", "none"), ("glass", "coffee")) for s in (0, 1, 2)]


def test_seeds_can_be_swept_and_overrides_reach_every_trial(tmp_path):
    plan = plan_sweep(write_scenario(tmp_path, {"grid": {"seed": [0, 1, 2]}}), ["camera.width=320"])
    assert [t.scenario.seed for t in plan.trials] == [0, 1, 2]
    assert {t.scenario.camera.width for t in plan.trials} == {320}


def test_ids_are_stable_distinct_and_depend_on_parameters_only(tmp_path):
    path = write_scenario(tmp_path, GRID)
    ids = [t.id for t in plan_sweep(path).trials]
    assert ids == [t.id for t in plan_sweep(path).trials]
    assert len(set(ids)) == len(ids) == 6
    # 12 lowercase hex digits (int(i, 16) would also take '0x12', '-1', 'AB_CD', ' 12 ')
    assert all(len(i) == 12 and set(i) <= set("0123456789abcdef") for i in ids), ids
    # an override changes every id; a name or description does not; 20 and 20.0 are the same value
    assert not set(ids) & {t.id for t in plan_sweep(path, ["camera.width=320"]).trials}
    renamed = write_scenario(tmp_path, GRID, name="other", description="same trials")
    assert [t.id for t in plan_sweep(renamed).trials] == ids
    floats = write_scenario(tmp_path, {"grid": {"plate.material": ["mirror", "glass"],
                                                "plate.azimuth_deg": [-20.0, 0.0, 20.0]}}, name="f")
    assert [t.id for t in plan_sweep(floats).trials] == ids
    assert trial_id(plan_sweep(path).trials[0].scenario) == ids[0]


def test_paper_protocol_expands_to_the_papers_18_trials(scenarios_dir):
    plan = plan_sweep(scenarios_dir / "paper_protocol.yaml")
    assert len(plan.trials) == 18
    combos = {(t.scenario.plate.material, t.scenario.plate.azimuth_deg, t.scenario.seed) for t in plan.trials}
    assert combos == {(m, a, s) for m in ("mirror", "glass") for a in (-20.0, 0.0, 20.0) for s in (0, 1, 2)}
    s = plan.trials[0].scenario
    assert (s.spray.distance_mm, s.scan.speed_mm_s, s.scan.t_completion_s) == (100.0, 50.0, 6.0)
    assert (scenarios_dir / "paper_protocol.yaml").read_text().startswith("# ")


def test_shipped_sweeps_expand_and_validate(scenarios_dir):
    from wiper_sim.config import INDOOR_PHOTOS, OUTDOOR_PHOTOS

    wide = plan_sweep(scenarios_dir / "wide_sweep.yaml")
    assert all(t.scenario.scan.elevation for t in wide.trials)
    assert {t.scenario.plate.elevation_deg for t in wide.trials} >= {-20.0, 20.0}
    assert {t.scenario.plate.azimuth_deg for t in wide.trials} >= {-40.0, 40.0}
    assert {t.scenario.plate.material for t in wide.trials} == {"mirror", "glass"}
    backgrounds = plan_sweep(scenarios_dir / "backgrounds.yaml")
    assert {t.scenario.background for t in backgrounds.trials} == {"none", *INDOOR_PHOTOS, *OUTDOOR_PHOTOS}
    assert {t.scenario.plate.material for t in backgrounds.trials} == {"glass"}
    assert len(backgrounds.trials) == 7 * 3


# --------------------------------------------------------------------------------------------- bad input


BAD = {
    "grid value out of range": ({"grid": {"plate.azimuth_deg": [0, 99]}}, [],
                                "sweep.grid.plate.azimuth_deg = 99.0: allowed: [-60, 60] deg"),
    "grid value of a wrong type": ({"grid": {"plate.material": ["mirror", 3]}}, [], "sweep.grid.plate.material = 3"),
    "list value out of range": ({"list": [{"seed": 0}, {"seed": -1}]}, [], "sweep.list[1].seed = -1"),
    "unknown grid key": ({"grid": {"plate.colour": ["red"]}}, [], "sweep.grid.plate.colour"),
    "unknown list key": ({"list": [{"nope": 1}]}, [], "sweep.list[0].nope"),
    "empty grid values": ({"grid": {"seed": []}}, [], "sweep.grid.seed = []"),
    "empty sweep": ({}, [], "sweep = {}"),
    "no sweep": (None, [], "sweep = None: the scenario has no sweep"),
    "a cross-field rule broken by one trial": ({"grid": {"wipe.band_min_n": [3.0, 9.0]}}, [],
                                               "sweep.grid.wipe.band_min_n = 9.0: must be below wipe.band_max_n"),
    "two rows giving the same trial": ({"grid": {"seed": [1, 1]}}, [], "resolves to the same trial"),
    "key in grid and list": ({"grid": {"seed": [1]}, "list": [{"seed": 2}]}, [], "sweep.list[0].seed"),
    "--set of a swept key": (GRID, ["plate.azimuth_deg=5"], "--set: plate.azimuth_deg = 5: is swept"),
    "--set out of range": (GRID, ["camera.width=5"], "--set: camera.width = 5"),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_bad_sweeps_exit_2_with_one_line_and_no_folder(tmp_path, capsys, case):
    sweep, sets, expected = BAD[case]
    path = write_scenario(tmp_path, sweep)
    out = tmp_path / "out"
    argv = ["sweep", str(path), "--out", str(out), "--quiet"] + [a for s in sets for a in ("--set", s)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("wiper-sim: ")
    assert expected in err[0], err[0]
    assert not out.exists()


def test_missing_file_and_broken_yaml_exit_2(tmp_path, capsys):
    broken = tmp_path / "broken.yaml"
    broken.write_text("plate: [unclosed\n")
    for path, expected in ((tmp_path / "nope.yaml", "no such scenario file"), (broken, "not valid YAML")):
        assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expected in err[0]
        assert not (tmp_path / "out").exists()


def test_the_error_names_the_sweep_entry_of_the_bad_trial(tmp_path):
    path = write_scenario(tmp_path, {"list": [{"seed": 0}, {"seed": 1, "plate.azimuth_deg": 75}]})
    with pytest.raises(ScenarioError) as info:
        plan_sweep(path)
    assert (info.value.source, info.value.key, info.value.value) == (str(path.resolve()),
                                                                     "sweep.list[1].plate.azimuth_deg", 75)
    assert "t:seed=1,azimuth_deg=75" in info.value.allowed


def test_a_folder_of_another_sweep_is_refused_and_left_untouched(tmp_path):
    path = write_scenario(tmp_path, {"grid": {"seed": [0, 1]}})
    out = tmp_path / "out"
    run_sweep(plan_sweep(path), out, workers=0, trial_fn=fake_trial, progress=False, plots=False)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    for overrides in (["camera.width=320"], []):
        other = plan_sweep(path, overrides) if overrides else plan_sweep(
            write_scenario(tmp_path, {"grid": {"seed": [0, 1, 2]}}, name="t2"))
        with pytest.raises(ScenarioError, match="holds a different sweep"):
            run_sweep(other, out, workers=0, trial_fn=fake_trial, progress=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    stray = tmp_path / "stray"
    stray.mkdir()
    (stray / RESULTS_JSONL).write_text("{}\n")
    with pytest.raises(ScenarioError, match="without a sweep.json"):
        run_sweep(plan_sweep(path), stray, workers=0, trial_fn=fake_trial, progress=False)


# --------------------------------------------------------------------------------------------- files and resume


def test_files_summary_and_plots(tmp_path):
    path = write_scenario(tmp_path, {"list": [{"plate.material": "mirror"},
                                              {"plate.material": "glass", "background": "coffee"}],
                                     "grid": {"plate.azimuth_deg": [-20, 0, 20]}})
    out = tmp_path / "out"
    result = run_sweep(plan_sweep(path), out, workers=0, trial_fn=fake_trial, progress=False)
    assert (result.n_planned, result.n_ran, result.n_skipped) == (6, 6, 0)
    lines = (out / RESULTS_JSONL).read_text().splitlines()
    assert len(lines) == 6 and all(json.loads(x)["trial_id"] for x in lines)
    record = json.loads(lines[0])
    assert record["nan_value"] is None and record["array"] == [0, 1, 2]
    import csv

    rows = list(csv.DictReader((out / RESULTS_CSV).open()))
    assert len(rows) == 6 and rows[0]["estimates.model.flags"] == '["x"]' and "params.plate.azimuth_deg" in rows[0]
    import pandas as pd

    frame = pd.read_parquet(out / "results.parquet")
    assert len(frame) == 6 and "estimates.model.azimuth_deg" in frame.columns
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["by_material"]) == {"mirror", "glass"}
    assert set(summary["by_background"]) == {"none", "coffee"}
    mirror = [json.loads(x) for x in lines if json.loads(x)["material"] == "mirror"]
    expected = float(np.sqrt(np.mean([(r["azimuth_est_deg"] - r["azimuth_true_deg"]) ** 2 for r in mirror])))
    assert summary["by_material"]["mirror"]["rmse_azimuth_deg"] == pytest.approx(expected)
    assert summary["overall"]["n_ok"] == 6 and summary["overall"]["n_failed"] == 0 and not summary["missing"]
    manifest = json.loads((out / "sweep.json").read_text())
    assert [t["id"] for t in manifest["trials"]] == [t.id for t in plan_sweep(path).trials]
    for png in ("azimuth_error.png", "alpha.png", "cross_lengths.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_resume_skips_finished_trials_and_drops_a_partial_last_line(tmp_path):
    path = write_scenario(tmp_path, GRID)
    out = tmp_path / "out"
    run_sweep(plan_sweep(path), out, workers=0, trial_fn=fake_trial, progress=False, plots=False)
    lines = (out / RESULTS_JSONL).read_bytes().splitlines(keepends=True)
    # as if killed after 3 trials, in the middle of writing the 4th line
    (out / RESULTS_JSONL).write_bytes(b"".join(lines[:3]) + lines[3][:40])
    warnings = []
    result = run_sweep(plan_sweep(path), out, workers=0, trial_fn=fake_trial, progress=False, plots=False,
                       warn=warnings.append)
    assert result.n_skipped == 3 and result.n_ran == 3
    assert any("partial last line" in w for w in warnings)
    final = (out / RESULTS_JSONL).read_bytes().splitlines(keepends=True)
    assert final[:3] == lines[:3] and len(final) == 6
    assert sorted(r["trial_id"] for r in read_jsonl(out / RESULTS_JSONL)) == sorted(t.id for t in
                                                                                     plan_sweep(path).trials)
    assert len((out / RESULTS_CSV).read_text().splitlines()) == 7
    again = run_sweep(plan_sweep(path), out, workers=0, trial_fn=fake_trial, progress=False, plots=False)
    assert again.n_ran == 0 and len((out / RESULTS_JSONL).read_bytes().splitlines()) == 6


DRIVER = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    import test_sweep
    from wiper_sim.sweep import plan_sweep, run_sweep
    result = run_sweep(plan_sweep({path!r}), {out!r}, workers=2, trial_fn=test_sweep.fake_trial, progress=False)
    print("ran", result.n_ran, "skipped", result.n_skipped)
""")


def _driver(path: Path, out: Path) -> list[str]:
    return [sys.executable, "-c", DRIVER.format(tests=str(TESTS), path=str(path), out=str(out))]


def test_a_sweep_killed_part_way_resumes_without_losing_or_repeating_a_trial(tmp_path):
    path = write_scenario(tmp_path, {"grid": {"plate.azimuth_deg": [-20, 0, 20], "seed": [0, 1, 2]}})
    out = tmp_path / "out"
    env = {**os.environ, "WIPER_TEST_TRIAL_SLEEP_S": "0.5"}
    proc = subprocess.Popen(_driver(path, out), env=env, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    jsonl = out / RESULTS_JSONL
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (jsonl.exists() and jsonl.read_bytes().count(b"\n") >= 1):
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its pool workers, mid-sweep
    proc.wait()
    survivors = records_by_id(out)
    assert 1 <= len(survivors) < 9
    finished = subprocess.run(_driver(path, out), env=env, capture_output=True, text=True, timeout=120)
    assert finished.returncode == 0, finished.stderr
    assert f"ran {9 - len(survivors)} skipped {len(survivors)}" in finished.stdout
    final = read_jsonl(out / RESULTS_JSONL)
    ids = [r["trial_id"] for r in final]
    assert sorted(ids) == sorted(t.id for t in plan_sweep(path).trials)  # each trial exactly once
    for tid, record in survivors.items():  # the finished ones were kept, not run again
        assert records_by_id(out)[tid]["finished_at"] == record["finished_at"]


# --------------------------------------------------------------------------------------------- failures, determinism


def test_a_failing_trial_is_recorded_and_the_sweep_goes_on(tmp_path):
    path = write_scenario(tmp_path, GRID)
    out = tmp_path / "out"
    result = run_sweep(plan_sweep(path), out, workers=2, trial_fn=flaky_trial, progress=False, plots=False)
    records = list(records_by_id(out).values())
    assert len(records) == 6 and result.n_ran == 6
    failed = [r for r in records if r["status"] != "ok"]
    assert {r["azimuth_true_deg"] for r in records if r["status"] == "ok"} == {-20.0, 0.0}
    assert len(failed) == 2 and all(r["status"] == "error: RuntimeError: boom at positive azimuth" for r in failed)
    assert all("Traceback" in r["traceback"] and r["material"] in ("mirror", "glass") for r in failed)
    assert result.summary["overall"]["n_failed"] == 2 and result.summary["overall"]["n_ok"] == 4


def test_retry_failed_runs_only_the_failed_trials_again(tmp_path):
    path = write_scenario(tmp_path, GRID)
    out = tmp_path / "out"
    run_sweep(plan_sweep(path), out, workers=0, trial_fn=flaky_trial, progress=False, plots=False)
    plain = run_sweep(plan_sweep(path), out, workers=0, trial_fn=fake_trial, progress=False, plots=False)
    assert plain.n_ran == 0  # a recorded failure is a finished trial
    retried = run_sweep(plan_sweep(path), out, workers=0, trial_fn=fake_trial, progress=False, plots=False,
                        retry_failed=True)
    assert retried.n_ran == 2 and retried.summary["overall"]["n_ok"] == 6
    assert len(read_jsonl(out / RESULTS_JSONL)) == 8  # the history stays; the newest record of a trial wins
    assert len((out / RESULTS_CSV).read_text().splitlines()) == 7


def test_a_dying_worker_is_recorded_and_the_others_finish(tmp_path):
    path = write_scenario(tmp_path, {"grid": {"seed": [0, 1, 2, 3]}})
    out = tmp_path / "out"
    result = run_sweep(plan_sweep(path), out, workers=2, trial_fn=dying_trial, progress=False, plots=False)
    by_seed = {r["seed"]: r["status"] for r in records_by_id(out).values()}
    assert set(by_seed) == {0, 1, 2, 3}
    assert by_seed[1] == "crashed: worker exited with code 7"
    assert all(by_seed[s] == "ok" for s in (0, 2, 3))
    # the trial beside the dying one was neither charged nor run again: one record per trial
    assert len(read_jsonl(out / RESULTS_JSONL)) == 4
    assert result.summary["counts_by_status"] == {"ok": 3, "failed": 0, "timeout": 0, "crashed": 1}


def test_pool_and_in_process_give_identical_records(tmp_path):
    path = write_scenario(tmp_path, {"grid": {"plate.azimuth_deg": [-20, 0, 20], "seed": [0, 1]}})
    run_sweep(plan_sweep(path), tmp_path / "a", workers=0, trial_fn=fake_trial, progress=False, plots=False)
    run_sweep(plan_sweep(path), tmp_path / "b", workers=2, trial_fn=fake_trial, progress=False, plots=False)
    a, b = records_by_id(tmp_path / "a"), records_by_id(tmp_path / "b")
    assert a.keys() == b.keys() and len(a) == 6
    assert {k: comparable(v) for k, v in a.items()} == {k: comparable(v) for k, v in b.items()}
    assert len({r["azimuth_est_deg"] - r["azimuth_true_deg"] for r in a.values()}) > 1  # not trivially equal


# --------------------------------------------------------------------------------------------- the real trial


def test_cli_runs_a_real_trial_end_to_end(tmp_path, capsys):
    path = write_scenario(tmp_path, {"grid": {"seed": [0]}}, name="real")
    out = tmp_path / "out"
    argv = ["sweep", str(path), "--out", str(out), "--quiet"] + [a for s in SMALL for a in ("--set", s)]
    rc = main(argv)
    records = read_jsonl(out / RESULTS_JSONL)
    assert len(records) == 1 and records[0]["trial_name"] == "real:seed=0"
    assert rc == (0 if records[0]["status"] == "ok" else 1)
    assert "1 trials: 0 already done, 1 run now" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["overall"]["n_trials"] == 1
    assert main(argv) in (0, 1) and len(read_jsonl(out / RESULTS_JSONL)) == 1  # resumed: nothing repeated


@pytest.mark.slow
def test_real_trials_identical_in_pool_and_in_process(tmp_path):
    path = write_scenario(tmp_path, {"list": [{"plate.material": "mirror", "plate.azimuth_deg": 20},
                                              {"plate.material": "glass", "seed": 1}]}, name="real")
    plan = plan_sweep(path, SMALL)
    run_sweep(plan, tmp_path / "a", workers=0, progress=False, plots=False)
    run_sweep(plan, tmp_path / "b", workers=2, progress=False, plots=False)
    a, b = records_by_id(tmp_path / "a"), records_by_id(tmp_path / "b")
    assert len(a) == 2 and {k: comparable(v) for k, v in a.items()} == {k: comparable(v) for k, v in b.items()}


@pytest.mark.slow
def test_real_cli_sweep_killed_and_resumed(tmp_path):
    path = write_scenario(tmp_path, {"grid": {"seed": [0, 1, 2]}}, name="real")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "wiper_sim.cli", "sweep", str(path), "--out", str(out), "--workers", "1",
           "--quiet"] + [a for s in SMALL for a in ("--set", s)]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    jsonl = out / RESULTS_JSONL
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not (jsonl.exists() and jsonl.read_bytes().count(b"\n") >= 1):
        assert proc.poll() is None
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    survivors = records_by_id(out)
    assert 1 <= len(survivors) < 3
    assert subprocess.run(cmd, capture_output=True, timeout=600).returncode in (0, 1)
    final = read_jsonl(jsonl)
    assert len(final) == 3 and len({r["trial_id"] for r in final}) == 3
    for tid, record in survivors.items():
        assert records_by_id(out)[tid]["finished_at"] == record["finished_at"]


def test_worker_cores_gives_each_slot_its_own_share_and_pins_none_when_workers_outnumber_cores():
    from wiper_sim.sweep.executors import worker_cores

    assert [worker_cores(k, 2, [0, 1, 2, 3]) for k in range(2)] == [[0, 1], [2, 3]]
    assert [worker_cores(k, 3, [4, 5, 6, 7]) for k in range(3)] == [[4], [5], [6]]  # the 4th core is spare
    assert worker_cores(0, 3, [0, 1]) is None and worker_cores(2, 2, [0, 1]) is None


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs two cores this process may run on")
def test_each_pool_worker_runs_on_its_own_share_of_the_cores(tmp_path):
    usable = sorted(os.sched_getaffinity(0))
    path = write_scenario(tmp_path, {"grid": {"seed": [0, 1, 2, 3]}})
    out = tmp_path / "out"
    run_sweep(plan_sweep(path), out, workers=2, trial_fn=affinity_trial, progress=False, plots=False)
    records = list(records_by_id(out).values())
    share = len(usable) // 2
    halves = [usable[:share], usable[share:2 * share]]
    assert len(records) == 4 and all(r["cores"] in halves for r in records)
    by_worker = {r["worker"]: r["cores"] for r in records}
    assert sorted(by_worker.values()) == sorted(halves)  # two workers, one share each
    assert all(r["render_threads"] == str(share) for r in records)
