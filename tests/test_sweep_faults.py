"""Sweeps that survive what goes wrong in a worker: a trial that hangs (stopped at its time limit, `timeout`), a
worker killed by a signal or dying in native code (`crashed`, with the signal), each charged to its own trial only,
the worker replaced and the sweep going on; a re-run retries neither unless asked; summary.json counts by status.

The stand-in trials (module-level, so spawned and Ray workers import them) misbehave by seed; the others are
test_sweep.fake_trial. Infrastructure tests only.
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import time
from pathlib import Path

import pytest

import wiper_sim.trial.run  # noqa: F401  what a failure record needs: loaded in a worker with this module, before
#                                        a trial's clock starts (the twin's own trial loads it anyway)
from test_sweep import fake_trial, records_by_id, write_scenario
from wiper_sim.cli import main
from wiper_sim.sweep import (RESULTS_JSONL, default_timeout_s, estimated_sim_s, parse_timeout, plan_sweep,
                             read_jsonl, run_sweep, status_class, trial_limits)

HANG, SIGKILL, SEGFAULT, RAISE = 1, 2, 3, 4
SEEDS = [0, HANG, SIGKILL, SEGFAULT, RAISE, 5]
ATTEMPTS = "WIPER_TEST_ATTEMPTS_DIR"


def faulty_trial(scenario) -> dict:
    """By seed: 1 hangs, 2 SIGKILLs its own worker, 3 segfaults in native code, 4 raises; else fake_trial. Each
    attempt leaves a file in $WIPER_TEST_ATTEMPTS_DIR (when set) first."""
    folder = os.environ.get(ATTEMPTS)
    if folder:
        Path(folder, f"{scenario.seed}-{os.getpid()}-{time.monotonic_ns()}").touch()
    if scenario.seed == HANG:
        time.sleep(3600)  # as a stuck GL context would, or a solver that never converges
    elif scenario.seed == SIGKILL:
        os.kill(os.getpid(), signal.SIGKILL)  # as the kernel's OOM killer does
    elif scenario.seed == SEGFAULT:
        ctypes.string_at(0)  # a read of address 0 in native code
    elif scenario.seed == RAISE:
        raise RuntimeError("boom")
    return fake_trial(scenario)


def attempts(folder: Path) -> dict[int, int]:
    counts: dict[int, int] = {}
    for p in folder.iterdir():
        seed = int(p.name.split("-", 1)[0])
        counts[seed] = counts.get(seed, 0) + 1
    return counts


def pid_alive(pid: int, wait_s: float = 0.0) -> bool:
    """Whether process `pid` still runs (waiting up to `wait_s` for it to go)."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        if time.monotonic() >= deadline:
            return True
        time.sleep(0.05)


@pytest.fixture(scope="module")
def faulty_sweep(tmp_path_factory):
    """One pool sweep (2 workers, --trial-timeout 2) of the six seeds; its folder, result, wall time, attempts."""
    tmp = tmp_path_factory.mktemp("faulty")
    path = write_scenario(tmp, {"grid": {"seed": SEEDS}})
    tries = tmp / "attempts"
    tries.mkdir()
    old = os.environ.get(ATTEMPTS)
    os.environ[ATTEMPTS] = str(tries)  # inherited by the spawned workers
    try:
        result = run_sweep(plan_sweep(path), tmp / "out", workers=2, trial_fn=faulty_trial, trial_timeout=2,
                           progress=False, plots=False)
    finally:
        if old is None:
            os.environ.pop(ATTEMPTS, None)
        else:
            os.environ[ATTEMPTS] = old
    return {"path": path, "out": tmp / "out", "result": result, "attempts": attempts(tries)}


def by_seed(out: Path) -> dict[int, dict]:
    return {r["seed"]: r for r in records_by_id(out).values()}


def test_a_hung_trial_is_stopped_at_its_limit_recorded_timeout_and_the_others_finish(faulty_sweep):
    records = by_seed(faulty_sweep["out"])
    hung = records[HANG]
    assert hung["status"] == "timeout: trial exceeded 2 s"
    # It ran at least its limit and was stopped long before its hour-long sleep could end (no speed is claimed).
    assert 2.0 <= hung["finished_at"] - hung["started_at"] < 600.0
    assert not pid_alive(int(hung["worker"].rsplit(":", 1)[1]))  # its worker process was killed
    assert records[0]["status"] == records[5]["status"] == "ok"


def test_sigkill_and_segfault_are_recorded_crashed_with_the_signal_and_the_others_finish(faulty_sweep):
    records = by_seed(faulty_sweep["out"])
    assert records[SIGKILL]["status"] == "crashed: worker killed by SIGKILL (signal 9)"
    assert records[SEGFAULT]["status"] == "crashed: worker killed by SIGSEGV (signal 11)"
    assert records[RAISE]["status"] == "error: RuntimeError: boom"
    assert {s for s, r in records.items() if r["status"] == "ok"} == {0, 5}
    assert set(records) == set(SEEDS) and len(read_jsonl(faulty_sweep["out"] / RESULTS_JSONL)) == len(SEEDS)
    for seed in (HANG, SIGKILL, SEGFAULT):  # each charged to its own worker, which a fresh one replaced
        assert records[seed]["worker"] and records[seed]["started_at"] is not None
    workers = {r["worker"] for r in records.values()}
    assert len(workers) >= 4  # two at the start, one for each of the three lost


def test_no_fault_is_run_twice_in_the_sweep(faulty_sweep):
    assert faulty_sweep["attempts"] == {seed: 1 for seed in SEEDS}


def test_summary_counts_trials_by_status(faulty_sweep):
    summary = json.loads((faulty_sweep["out"] / "summary.json").read_text())
    counts = {"ok": 2, "failed": 1, "timeout": 1, "crashed": 2}
    assert summary["counts_by_status"] == summary["overall"]["counts_by_status"] == counts
    overall = summary["overall"]
    assert overall["n_ok"] == 2 and overall["n_failed"] == 4 == len(SEEDS) - overall["n_ok"]  # n_failed: not ok
    assert overall["statuses"] == {"ok": 2, "error": 1, "timeout": 1, "crashed": 2}
    assert summary["by_material"]["mirror"]["counts_by_status"] == counts
    assert [status_class(s) for s in ("ok", "refused: no normal", "error: X", "timeout: trial exceeded 2 s",
                                      "crashed: worker exited with code 7", None)] == [
        "ok", "failed", "failed", "timeout", "crashed", "failed"]


def test_a_rerun_retries_neither_and_retry_failed_retries_them_all(faulty_sweep, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(faulty_sweep["out"], out)
    plan = plan_sweep(faulty_sweep["path"])
    plain = run_sweep(plan, out, workers=2, trial_fn=fake_trial, trial_timeout=2, progress=False, plots=False)
    assert plain.n_ran == 0 and plain.summary["counts_by_status"]["timeout"] == 1
    retried = run_sweep(plan, out, workers=2, trial_fn=fake_trial, trial_timeout=2, progress=False, plots=False,
                        retry_failed=True)
    assert retried.n_ran == 4  # the timeout, the two crashed and the failed one
    assert retried.summary["counts_by_status"] == {"ok": 6, "failed": 0, "timeout": 0, "crashed": 0}
    assert len(read_jsonl(out / RESULTS_JSONL)) == 10  # the history stays; the newest record of a trial wins


def test_cli_trial_timeout(tmp_path, capsys, monkeypatch):
    """--trial-timeout reaches the sweep; the printed line counts by status; a timeout exits 1; bad values exit 2."""
    import wiper_sim.sweep as sweep

    real = sweep.run_sweep
    seen = {}

    def with_faulty_trial(plan, out, **kwargs):
        seen.update(kwargs)
        return real(plan, out, **{**kwargs, "trial_fn": faulty_trial})

    monkeypatch.setattr(sweep, "run_sweep", with_faulty_trial)
    path = write_scenario(tmp_path, {"grid": {"seed": [0, HANG]}})
    argv = ["sweep", str(path), "--out", str(tmp_path / "out"), "--quiet", "--workers", "2"]
    assert main(argv + ["--trial-timeout", "2"]) == 1
    assert seen["trial_timeout"] == 2.0
    assert "1 ok, 0 failed, 1 timeout, 0 crashed" in capsys.readouterr().out
    for value in ("abc", "-1", "inf"):
        with pytest.raises(SystemExit) as exited:  # argparse's usage error
            main(argv + ["--trial-timeout", value])
        assert exited.value.code == 2 and "--trial-timeout" in capsys.readouterr().err
    monkeypatch.setattr(sweep, "run_sweep", lambda plan, out, **kw: seen.update(kw) or real(
        plan, out, **{**kw, "trial_fn": fake_trial}))
    for value, expected in (("none", None), ("0", None), ("auto", "auto")):
        main(argv + ["--trial-timeout", value])
        assert seen["trial_timeout"] == expected
    main(argv)
    assert seen["trial_timeout"] == "auto"


def test_the_default_limit_comes_from_the_trials_simulated_duration(scenarios_dir):
    plan = plan_sweep(scenarios_dir / "paper_protocol.yaml")
    s = plan.trials[0].scenario
    # a paper_protocol trial simulates 74.8 s (measured); the estimate is an upper one, and not wildly so
    assert 74.8 <= estimated_sim_s(s) <= 1.5 * 74.8
    assert default_timeout_s(s) == round(20 * estimated_sim_s(s)) >= 600
    small = plan_sweep(scenarios_dir / "paper_protocol.yaml", ["spray.reciprocations=1", "wipe.round_trips=1",
                                                              "camera.width=320", "camera.height=180"]).trials[0]
    assert 38.4 <= estimated_sim_s(small.scenario) < estimated_sim_s(s)  # measured: 38.4 s simulated
    finer = plan_sweep(scenarios_dir / "paper_protocol.yaml", ["physics.timestep_s=0.001"]).trials[0]
    assert default_timeout_s(finer.scenario) == pytest.approx(2 * default_timeout_s(s), abs=1)
    limits = trial_limits(plan.trials, "auto")
    assert set(limits) == {t.id for t in plan.trials} and all(v >= 600 for v in limits.values())
    assert set(trial_limits(plan.trials, None).values()) == set(trial_limits(plan.trials, 0).values()) == {None}
    assert set(trial_limits(plan.trials, 2.5).values()) == {2.5}
    assert [parse_timeout(x) for x in ("auto", "none", "0", "2.5", "600")] == ["auto", None, None, 2.5, 600.0]


def test_a_trial_that_cannot_reach_its_worker_is_failed_not_crashed(tmp_path, monkeypatch):
    """A trial function the sweep cannot send (a lambda), or a worker cannot load (its module exists only here):
    `error: trial could not run in its worker (...)`, a failure, and the worker lives on for the next trial."""
    import sys
    import types

    plan = plan_sweep(write_scenario(tmp_path, {"grid": {"seed": [0, 5]}}))
    run_sweep(plan, tmp_path / "a", workers=1, trial_fn=lambda s: fake_trial(s), progress=False, plots=False)
    statuses = {r["status"].split(" (", 1)[0] for r in records_by_id(tmp_path / "a").values()}
    assert statuses == {"error: trial could not run in its worker"}
    here_only = types.ModuleType("wiper_test_here_only")
    exec("from test_sweep import fake_trial\ndef trial(scenario):\n    return fake_trial(scenario)\n",
         here_only.__dict__)
    monkeypatch.setitem(sys.modules, "wiper_test_here_only", here_only)
    here_only.trial.__module__ = "wiper_test_here_only"
    result = run_sweep(plan, tmp_path / "b", workers=1, trial_fn=here_only.trial, progress=False, plots=False)
    records = list(records_by_id(tmp_path / "b").values())
    assert all(r["status"].startswith("error: trial could not run in its worker (ModuleNotFoundError: ")
               for r in records), [r["status"] for r in records]
    assert len({r["worker"] for r in records}) == 1  # the same worker took the next trial
    assert result.summary["counts_by_status"] == {"ok": 0, "failed": 2, "timeout": 0, "crashed": 0}
