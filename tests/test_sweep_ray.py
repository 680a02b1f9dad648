"""Sweeps on a local Ray (num_cpus=2) give the same records as the local process pool. Skipped without Ray
(`pip install 'ray[default]'`, the `cluster` extra)."""

from __future__ import annotations

import os
import socket
import time

import pytest

ray = pytest.importorskip("ray")

from test_sweep import SMALL, TESTS, fake_trial, records_by_id, write_scenario  # noqa: E402

from wiper_sim.cli import main  # noqa: E402
from wiper_sim.sweep import RESULTS_JSONL, comparable, plan_sweep, read_jsonl, run_sweep  # noqa: E402


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for the module; its workers can import the test helpers."""
    path = os.pathsep.join([str(TESTS), str(TESTS.parent)] + [os.environ.get("PYTHONPATH", "")])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": path, "MUJOCO_GL": "egl"}})
    yield ray
    ray.shutdown()


def test_on_ray_a_hung_trial_times_out_a_killed_worker_is_crashed_and_the_others_finish(tmp_path, local_ray):
    from test_sweep_faults import HANG, SIGKILL, faulty_trial, pid_alive

    path = write_scenario(tmp_path, {"grid": {"seed": [0, HANG, SIGKILL, 5]}})
    plan, out = plan_sweep(path), tmp_path / "ray"
    t0 = time.monotonic()
    # 15 s: long enough for a loaded machine to start a Ray worker and let the SIGKILL trial die on its own (at 2 s
    # it was once recorded as a timeout), short against the hour the hung trial would sleep.
    result = run_sweep(plan, out, use_ray=True, trial_fn=faulty_trial, trial_timeout=15, progress=False, plots=False)
    assert time.monotonic() - t0 < 900  # not the hour the hung trial would have slept (loose: shared machines)
    records = {r["seed"]: r for r in records_by_id(out).values()}
    hung = records[HANG]
    assert hung["status"] == "timeout: trial exceeded 15 s"
    assert 15.0 <= hung["finished_at"] - hung["started_at"] < 60.0
    assert not pid_alive(int(hung["worker"].rsplit(":", 1)[1]), wait_s=10)  # ray.cancel(force=True) killed it
    assert records[SIGKILL]["status"].startswith("crashed: ray worker died (")
    assert records[0]["status"] == records[5]["status"] == "ok"
    assert result.summary["counts_by_status"] == {"ok": 2, "failed": 0, "timeout": 1, "crashed": 1}
    plain = run_sweep(plan, out, use_ray=True, trial_fn=faulty_trial, trial_timeout=15, progress=False, plots=False)
    assert plain.n_ran == 0  # a re-run retries neither
    retried = run_sweep(plan, out, use_ray=True, trial_fn=fake_trial, trial_timeout=15, progress=False, plots=False,
                        retry_failed=True)
    assert retried.n_ran == 2 and retried.summary["counts_by_status"]["ok"] == 4


def test_ray_records_equal_the_pool_records(tmp_path, local_ray):
    path = write_scenario(tmp_path, {"grid": {"plate.azimuth_deg": [-20, 0, 20], "seed": [0, 1]}})
    plan = plan_sweep(path)
    on_ray = run_sweep(plan, tmp_path / "ray", use_ray=True, trial_fn=fake_trial, progress=False, plots=False)
    run_sweep(plan, tmp_path / "pool", workers=2, trial_fn=fake_trial, progress=False, plots=False)
    a, b = records_by_id(tmp_path / "ray"), records_by_id(tmp_path / "pool")
    assert on_ray.n_ran == 6 and a.keys() == b.keys()
    assert {k: comparable(v) for k, v in a.items()} == {k: comparable(v) for k, v in b.items()}
    # each trial recorded exactly once, and run in Ray's worker processes, not in this (the driver's) process
    assert len(read_jsonl(tmp_path / "ray" / RESULTS_JSONL)) == len(plan.trials) == 6
    here = f"{socket.gethostname()}:{os.getpid()}"
    assert all(r["worker"].startswith(f"{socket.gethostname()}:") and r["worker"] != here for r in a.values())
    again = run_sweep(plan, tmp_path / "ray", use_ray=True, trial_fn=fake_trial, progress=False, plots=False)
    assert again.n_ran == 0 and len(read_jsonl(tmp_path / "ray" / RESULTS_JSONL)) == 6  # resume works the same on Ray


@pytest.mark.slow
def test_real_trials_on_ray_equal_the_pool(tmp_path, local_ray):
    path = write_scenario(tmp_path, {"list": [{"plate.material": "mirror", "plate.azimuth_deg": -20},
                                              {"plate.material": "glass", "seed": 2}]}, name="real")
    argv = ["sweep", str(path), "--ray", "--out", str(tmp_path / "ray"), "--quiet"]
    assert main(argv + [a for s in SMALL for a in ("--set", s)]) in (0, 1)
    run_sweep(plan_sweep(path, SMALL), tmp_path / "pool", workers=2, progress=False, plots=False)
    a, b = records_by_id(tmp_path / "ray"), records_by_id(tmp_path / "pool")
    assert len(a) == 2 and {k: comparable(v) for k, v in a.items()} == {k: comparable(v) for k, v in b.items()}
