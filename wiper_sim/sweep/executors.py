"""Running a sweep's trials: one trial where it is called (execute_trial, what every worker runs), and the
runners that call it in this process, on a spawn process pool or on Ray, each handing records to `on_record`.

The functions a worker runs (execute_trial, _init_worker, and the trial function) are top-level functions, so a
spawned or Ray worker can import them.
"""

from __future__ import annotations

import copy
import importlib
import multiprocessing
import os
import random
import socket
import time
import traceback
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Callable

from wiper_sim.config import Scenario
from wiper_sim.sweep.plan import Trial
from wiper_sim.sweep.records import LEAD_COLUMNS, json_safe

TrialFn = Callable[[Scenario], dict]


def failure_record(scenario: Scenario, status: str, detail: str = "") -> dict:
    """The record of a trial that produced none (its function raised, or its worker died)."""
    try:
        from wiper_sim.trial.run import RESULT_KEYS
    except Exception:  # the trial module itself is broken: still record the failure
        RESULT_KEYS = LEAD_COLUMNS[2:]
    record = {key: None for key in RESULT_KEYS}
    record.update(scenario=scenario.name, seed=scenario.seed, status=status, material=scenario.plate.material,
                  background=scenario.background)
    if detail:
        record["traceback"] = detail
    return record


def real_trial(scenario: Scenario) -> dict:
    """The twin's trial (wiper_sim.app.twin.run_trial); returns its JSON-ready record."""
    from wiper_sim.app.twin import run_trial

    return run_trial(scenario).record


def _seed_globals(seed: int) -> None:
    """Seed the process-global generators so a reused worker carries nothing from its previous trial."""
    random.seed(seed)
    try:
        import numpy as np

        np.random.seed(seed % 2**32)
    except ImportError:  # pragma: no cover - numpy is a dependency
        pass


def execute_trial(trial_fn: TrialFn | None, scenario: Scenario, tid: str, name: str, params: dict) -> dict:
    """Run one trial where this is called (a pool worker, a Ray worker or the caller) and return its record.

    Never raises for a failing trial: an exception becomes an `error: ...` record with its traceback.
    """
    fn = trial_fn or real_trial
    _seed_globals(scenario.seed)
    started = time.time()
    try:
        record = dict(fn(copy.deepcopy(scenario)))
    except Exception as exc:  # a trial that breaks is recorded, never lost
        record = failure_record(scenario, f"error: {type(exc).__name__}: {exc}", traceback.format_exc(limit=8))
    record = json_safe(record)
    record.update(trial_id=tid, trial_name=name, params=json_safe(params), started_at=round(started, 6),
                  finished_at=round(time.time(), 6), worker=f"{socket.gethostname()}:{os.getpid()}")
    return record


def _init_worker(threads: int = 0) -> None:
    """Pool worker initializer: each worker's fair share of the cores for the software renderer and OpenCV (else N
    workers each start a thread per core and fight over them). The GL back end is chosen by wiper_sim.sim."""
    if threads > 0:
        os.environ["LP_NUM_THREADS"] = str(threads)  # Mesa llvmpipe's render threads, read at context creation
        import cv2

        cv2.setNumThreads(threads)


def _threads_per_worker(workers: int) -> int:
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def run_local(trials: list[Trial], trial_fn: TrialFn | None, on_record: Callable[[dict], None]) -> None:
    """In the calling process, one after another (for debugging and tests; a crash takes the caller down)."""
    for t in trials:
        on_record(execute_trial(trial_fn, t.scenario, t.id, t.name, t.params))


def run_pool(trials: list[Trial], workers: int, trial_fn: TrialFn | None,
             on_record: Callable[[dict], None]) -> None:
    """On a spawn process pool, at most `workers` trials in flight. A trial whose worker dies while it runs alone
    is tried once more (alone), then recorded as an error.

    A worker that dies breaks the whole pool: every trial in flight then fails alike, so which one killed it is
    unknown. Charging all of them would record a healthy trial that ran beside a dying one (and was paired with it
    again on the retry) as died. So the trials in flight at a break are re-run alone, in a pool of one, where a
    death can only be the trial's own and is the only kind counted; then the sweep goes back to full parallelism.
    """
    threads = _threads_per_worker(workers)  # the same in every pool, so a re-run trial renders as it would have
    queue = list(trials)
    alone: list[Trial] = []  # in flight when a pool broke: to run one at a time
    deaths: Counter = Counter()
    while queue or alone:
        todo, size = (alone, 1) if alone else (queue, max(1, min(workers, len(queue))))
        retry = []
        for t, exc in _run_until_a_worker_dies(todo, size, threads, trial_fn, on_record):
            if size == 1:  # it ran alone: the death is its own
                deaths[t.id] += 1
                if deaths[t.id] >= 2:
                    on_record(died_record(t, exc, "worker process died"))
                    continue
            retry.append(t)
        alone[:0] = retry


def _run_until_a_worker_dies(todo: list[Trial], size: int, threads: int, trial_fn: TrialFn | None,
                             on_record: Callable[[dict], None]) -> list[tuple[Trial, BrokenProcessPool]]:
    """Run trials taken from the front of `todo` on a fresh pool of `size` workers, at most `size` in flight,
    recording each, until `todo` is empty or a worker dies. Returns the trials in flight when it died, each with
    its BrokenProcessPool. A trial whose submit found the pool already broken never ran: it goes back to `todo`."""
    stranded: list[tuple[Trial, BrokenProcessPool]] = []
    broken = False
    with ProcessPoolExecutor(max_workers=size, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_init_worker, initargs=(threads,)) as pool:
        in_flight: dict = {}
        try:
            while (todo and not broken) or in_flight:
                while todo and len(in_flight) < size and not broken:
                    t = todo.pop(0)
                    try:
                        in_flight[pool.submit(execute_trial, trial_fn, t.scenario, t.id, t.name, t.params)] = t
                    except BrokenProcessPool:  # a worker died since the last submit
                        todo.insert(0, t)
                        broken = True
                if not in_flight:
                    break
                finished, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                for fut in [f for f in in_flight if f in finished]:  # in submit order: re-runs keep the queue's order
                    t = in_flight.pop(fut)
                    try:
                        record = fut.result()
                    except BrokenProcessPool as exc:
                        broken = True
                        stranded.append((t, exc))
                        continue
                    except Exception as exc:  # e.g. the trial function could not be sent to the worker
                        record = died_record(t, exc, "trial could not run in its worker")
                    on_record(record)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    return stranded


def died_record(t: Trial, exc: BaseException, what: str) -> dict:
    """The record of a trial whose worker never returned one."""
    record = failure_record(t.scenario, f"error: {what} ({type(exc).__name__}: {exc})")
    record = json_safe(record)
    record.update(trial_id=t.id, trial_name=t.name, params=json_safe(t.params), started_at=None,
                  finished_at=round(time.time(), 6), worker=None)
    return record


def ray_available() -> bool:
    """Whether Ray can be imported (it is in the `cluster` extra)."""
    try:
        importlib.import_module("ray")
    except ImportError:
        return False
    return True


def run_ray(trials: list[Trial], address: str | None, init_kwargs: dict, trial_fn: TrialFn | None,
            on_record: Callable[[dict], None]) -> None:
    """On Ray: `address` None or "local" starts a local Ray, else connects to that cluster (whose nodes need
    wiper_sim installed). Every trial is a task of one CPU; results are recorded as they come."""
    import ray

    started_here = not ray.is_initialized()
    if started_here:
        kwargs = {"log_to_driver": False, **init_kwargs}
        if address in (None, "", "local"):
            kwargs.setdefault("include_dashboard", False)
        else:
            kwargs["address"] = address
        ray.init(**kwargs)
    try:
        remote = ray.remote(num_cpus=1, max_retries=1)(execute_trial)
        pending = {remote.remote(trial_fn, t.scenario, t.id, t.name, t.params): t for t in trials}
        while pending:
            finished, _ = ray.wait(list(pending), num_returns=1)
            for ref in finished:
                t = pending.pop(ref)
                try:
                    on_record(ray.get(ref))
                except Exception as exc:  # the task's worker died (a trial's own exceptions are records)
                    on_record(died_record(t, exc, "ray task failed"))
    finally:
        if started_here:
            ray.shutdown()
