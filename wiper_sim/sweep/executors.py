"""Running a sweep's trials: one trial where it is called (execute_trial, what every worker runs), and the
runners that call it in this process, on a pool of spawned worker processes or on Ray, each handing records to
`on_record`.

The pool is the sweep's own (not concurrent.futures): each worker holds one trial at a time and the sweep knows
which, so a worker that dies is charged to its trial alone, with the signal or exit code its process ended with
(`crashed: ...`), while the others run on; and a trial past its time limit can be stopped by killing just its
worker (`timeout: ...`). A dead or killed worker is replaced by a fresh one. On Ray the same two statuses come from
ray.cancel(force=True) and Ray's worker-died exceptions.

The functions a worker runs (_worker_main, _ray_trial, execute_trial and the trial function) are top-level
functions, so a spawned or Ray worker can import them.
"""

from __future__ import annotations

import copy
import importlib
import multiprocessing
import os
import random
import signal
import socket
import time
import traceback
from collections import deque
from multiprocessing import connection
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


def _usable_cores() -> list[int] | None:
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # no affinity on this platform
        return None


def worker_cores(slot: int, workers: int, usable: list[int] | None = None) -> list[int] | None:
    """The cores pool worker `slot` (0 .. workers-1) is pinned to: its own contiguous share of the cores this
    process may use, as `taskset` would give it; None (not pinned) where there are fewer cores than workers or no
    affinity. A pinned worker's render threads and OpenCV's pool stay on its cores instead of crowding the others'."""
    usable = _usable_cores() if usable is None else usable
    if not usable or workers < 1 or len(usable) < workers or not 0 <= slot < workers:
        return None
    share = len(usable) // workers
    return usable[slot * share:(slot + 1) * share]


def run_local(trials: list[Trial], trial_fn: TrialFn | None, on_record: Callable[[dict], None]) -> None:
    """In the calling process, one after another (for debugging and tests; a crash takes the caller down)."""
    for t in trials:
        on_record(execute_trial(trial_fn, t.scenario, t.id, t.name, t.params))


# A trial's clock starts when its worker starts it (the worker says so), so a fresh worker's spawn and imports and
# the loading of the trial function's module do not count; a worker that has not started its trial this long after
# it was handed it is stopped as though the trial ran past its limit.
STARTUP_GRACE_S = 120.0
# How long to wait for a killed or finished worker to be gone before going on without it.
REAP_WAIT_S = 10.0


def crash_status(exitcode: int | None) -> str:
    """The status of a trial whose worker died: the signal that killed it, or the code it exited with."""
    if exitcode is None:
        return "crashed: worker lost (its exit status is unknown)"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = "an unknown signal"
        return f"crashed: worker killed by {name} (signal {-exitcode})"
    return f"crashed: worker exited with code {exitcode}"


def timeout_status(limit_s: float) -> str:
    return f"timeout: trial exceeded {limit_s:g} s"


def _worker_main(conn, threads: int, cores: list[int] | None = None) -> None:
    """A pool worker: receive a trial, say it started, run it, send its record; until the pipe closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C stops the sweep, which stops its workers
    if cores:
        os.sched_setaffinity(0, cores)  # before any renderer or thread pool starts
        threads = len(cores)
    _init_worker(threads)
    while True:
        try:
            trial_fn, scenario, tid, name, params = conn.recv()  # imports the trial function's module
        except (EOFError, OSError):  # the sweep is done, or gone
            return
        except Exception as exc:  # e.g. that module cannot be imported here
            reply = ("unreadable", f"{type(exc).__name__}: {exc}")
        else:
            try:
                conn.send(("started", time.time()))  # the trial's clock starts now
            except OSError:
                return
            reply = ("record", execute_trial(trial_fn, scenario, tid, name, params))
        try:
            conn.send(reply)
        except OSError:
            return


class _Worker:
    """One spawned worker process, the pipe to it, and the trial it holds (None while idle)."""

    def __init__(self, ctx, threads: int, slot: int = 0, cores: list[int] | None = None):
        self.conn, child = ctx.Pipe(duplex=True)
        self.slot = slot  # which share of the cores it runs on (worker_cores), kept by the worker that replaces it
        self.proc = ctx.Process(target=_worker_main, args=(child, threads, cores), name="wiper-sim-sweep-worker")
        self.proc.start()
        child.close()
        self.trial: Trial | None = None
        self.limit: float | None = None
        self.given = 0.0  # time.monotonic() when handed the trial
        self.started: float | None = None  # time.monotonic() when it said it started the trial
        self.started_at: float | None = None  # the worker's time.time() then
        self.n_given = 0
        self.gone = False

    @property
    def worker(self) -> str:
        return f"{socket.gethostname()}:{self.proc.pid}"

    def give(self, t: Trial, message: tuple, limit: float | None) -> bool:
        """Hand it a trial; False when it died while idle (the trial was not sent). A message that cannot be sent
        to another process (a trial function defined inside a function) raises before anything is sent."""
        try:
            self.conn.send(message)
        except OSError:
            self.stop()
            return False
        self.trial, self.limit, self.given, self.started, self.started_at = t, limit, time.monotonic(), None, None
        self.n_given += 1
        return True

    def deadline(self) -> float | None:
        if self.limit is None:
            return None
        return (self.started if self.started is not None else self.given + STARTUP_GRACE_S) + self.limit

    def collect(self, on_record: Callable[[dict], None]) -> None:
        """Read what it sent; record its trial when the trial finished, its worker died or it ran past its limit."""
        exited = self.proc.exitcode is not None  # before reading: whatever it sent before it exited is read below
        lost = False
        while self.trial is not None:
            try:
                if not self.conn.poll():
                    break
                kind, value = self.conn.recv()
            except Exception:  # EOFError: the pipe closed (it died, perhaps mid-message); or a message unreadable
                lost = True
                break
            if kind == "started":
                self.started, self.started_at = time.monotonic(), value
            elif kind == "record":
                self._done(on_record, value)
            else:  # "unreadable": the trial never ran
                self._done(on_record, died_record(self.trial, f"error: trial could not run in its worker ({value})",
                                                  started_at=self.started_at, worker=self.worker))
        if self.trial is None:
            return
        if exited or lost:
            self.proc.join(REAP_WAIT_S)
            status = crash_status(self.proc.exitcode) if self.proc.exitcode is not None else \
                "crashed: worker lost its pipe to the sweep (and was killed)"
        elif self.deadline() is not None and time.monotonic() >= self.deadline():
            status = timeout_status(self.limit)  # a hung GL context or native loop cannot be stopped from inside
        else:
            return
        self.stop()
        self._done(on_record, died_record(self.trial, status, started_at=self.started_at, worker=self.worker))

    def _done(self, on_record: Callable[[dict], None], record: dict) -> None:
        self.trial = None
        on_record(record)

    def stop(self) -> None:
        """Kill it (if it still runs) and reap it; wait at most REAP_WAIT_S."""
        self.gone = True
        if self.proc.exitcode is None:
            self.proc.kill()
            self.proc.join(REAP_WAIT_S)
        self.conn.close()

    def close(self) -> None:
        """Let an idle worker exit (its pipe closes), a busy one is killed."""
        if self.trial is None and self.proc.exitcode is None:
            self.conn.close()
            self.proc.join(REAP_WAIT_S)
        self.stop()


def run_pool(trials: list[Trial], workers: int, trial_fn: TrialFn | None, on_record: Callable[[dict], None],
             limits: dict[str, float | None] | None = None) -> None:
    """On `workers` spawned worker processes, each running one trial at a time; limits: each trial's wall-clock
    limit in seconds by id (None or absent: no limit).

    The sweep knows which trial each worker holds, so a worker that dies is charged to its own trial alone
    (`crashed: worker killed by SIGSEGV (signal 11)`, or `exited with code N`), the other workers run on
    undisturbed, and a new worker takes its place. A trial past its limit (its clock starts when its worker starts
    it, so a fresh worker's imports do not count) has its worker killed and is recorded `timeout: trial exceeded
    N s`. Neither is tried again in this sweep (`--retry-failed` runs them again). Each worker runs on its own
    share of the cores where there are as many as workers (worker_cores).
    """
    limits = limits or {}
    threads = _threads_per_worker(workers)
    ctx = multiprocessing.get_context("spawn")
    queue = deque(trials)
    pool: list[_Worker] = []
    stillborn = 0  # fresh workers in a row that died before they could be handed a trial (else: no end of spawns)
    try:
        while queue or any(w.trial is not None for w in pool):
            for w in pool:
                if w.trial is None and not w.gone and w.proc.exitcode is not None:  # it died while idle
                    w.stop()
            pool = [w for w in pool if not w.gone]
            while queue:
                idle = next((w for w in pool if w.trial is None), None)
                if idle is None:
                    if len(pool) >= workers:
                        break
                    slot = min(set(range(workers)) - {w.slot for w in pool})
                    idle = _Worker(ctx, threads, slot, worker_cores(slot, workers))
                    pool.append(idle)
                t = queue.popleft()
                try:
                    sent = idle.give(t, (trial_fn, t.scenario, t.id, t.name, t.params), limits.get(t.id) or None)
                except Exception as exc:  # e.g. a trial function defined inside a function
                    on_record(died_record(t, "error: trial could not run in its worker", exc))
                    continue
                if sent:
                    stillborn = 0
                    continue
                queue.appendleft(t)  # it died while idle: another worker runs the trial
                pool.remove(idle)
                stillborn += idle.n_given == 0
                if stillborn >= 3:
                    raise RuntimeError(f"sweep workers die as they start ({crash_status(idle.proc.exitcode)}); "
                                       "see their error output")
            busy = [w for w in pool if w.trial is not None]
            if not busy:
                continue
            deadlines = [d for d in (w.deadline() for w in busy) if d is not None]
            timeout = max(0.0, min(deadlines) - time.monotonic()) if deadlines else None
            connection.wait([w.conn for w in busy] + [w.proc.sentinel for w in busy], timeout)
            for w in busy:
                w.collect(on_record)
    finally:
        for w in pool:
            w.close()


def died_record(t: Trial, status: str, exc: BaseException | None = None, started_at: float | None = None,
                worker: str | None = None) -> dict:
    """The record of a trial whose worker returned none: `status`, with the exception's type and text if given."""
    if exc is not None:
        status = f"{status} ({type(exc).__name__}: {_first_line(exc)})"
    record = json_safe(failure_record(t.scenario, status))
    record.update(trial_id=t.id, trial_name=t.name, params=json_safe(t.params),
                  started_at=None if started_at is None else round(started_at, 6), finished_at=round(time.time(), 6),
                  worker=worker)
    return record


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else ""


def ray_available() -> bool:
    """Whether Ray can be imported (it is in the `cluster` extra)."""
    try:
        importlib.import_module("ray")
    except ImportError:
        return False
    return True


class _StartClock:
    """A Ray actor the trials' tasks tell when they start, so a trial's clock starts then, not when submitted
    (a task may wait for a free CPU, or for the autoscaler to add a node, for longer than its limit)."""

    def __init__(self):
        self._started: list[tuple] = []

    def started(self, tid: str, worker: str, at: float) -> None:
        self._started.append((tid, worker, at))

    def take(self) -> list[tuple]:
        """(trial id, worker, its time.time()) of the trials that started since the last take (a task Ray runs
        again after its worker died comes again)."""
        out, self._started = self._started, []
        return out


def _ray_trial(clock, trial_fn: TrialFn | None, scenario: Scenario, tid: str, name: str, params: dict) -> dict:
    """A Ray task: tell the clock (if any) that the trial starts, then run it."""
    if clock is not None:
        clock.started.remote(tid, f"{socket.gethostname()}:{os.getpid()}", time.time())
    return execute_trial(trial_fn, scenario, tid, name, params)


# Ray's exceptions for a task whose worker process or node died (the trial's own exceptions are records).
_RAY_CRASHES = ("WorkerCrashedError", "NodeDiedError", "LocalRayletDiedError", "OutOfMemoryError")


def ray_failure_status(exc: BaseException) -> str:
    """`crashed: ray worker died (...)` for a lost worker or node, else `error: ray task failed (...)`."""
    import ray.exceptions

    crashes = tuple(getattr(ray.exceptions, n) for n in _RAY_CRASHES if hasattr(ray.exceptions, n))
    what = "crashed: ray worker died" if isinstance(exc, crashes) else "error: ray task failed"
    return f"{what} ({type(exc).__name__}: {_first_line(exc)})"


def run_ray(trials: list[Trial], address: str | None, init_kwargs: dict, trial_fn: TrialFn | None,
            on_record: Callable[[dict], None], limits: dict[str, float | None] | None = None) -> None:
    """On Ray: `address` None or "local" starts a local Ray, else connects to that cluster (whose nodes need
    wiper_sim installed). Every trial is a task of one CPU; results are recorded as they come. limits: each
    trial's wall-clock limit in seconds by id (None or absent: no limit), counted from when its task starts.

    A task past its limit is cancelled with force (Ray kills its worker process) and recorded `timeout: trial
    exceeded N s`. A task whose worker dies is run once more by Ray (max_retries=1: on a cluster a node may be
    lost), then recorded `crashed: ray worker died (...)`; Ray does not say by which signal.
    """
    import ray

    limits = {k: v for k, v in (limits or {}).items() if v}
    started_here = not ray.is_initialized()
    if started_here:
        kwargs = {"log_to_driver": False, **init_kwargs}
        if address in (None, "", "local"):
            kwargs.setdefault("include_dashboard", False)
        else:
            kwargs["address"] = address
        ray.init(**kwargs)
    try:
        timed = any(t.id in limits for t in trials)
        clock = ray.remote(num_cpus=0)(_StartClock).remote() if timed else None
        poll_s = min(1.0, min(limits.values()) / 4.0) if timed else None
        remote = ray.remote(num_cpus=1, max_retries=1)(_ray_trial)
        pending = {remote.remote(clock, trial_fn, t.scenario, t.id, t.name, t.params): t for t in trials}
        started: dict[str, tuple] = {}  # trial id: (time.monotonic() when its task last said it started, worker, at)
        cancelled: list = []
        while pending:
            finished, _ = ray.wait(list(pending), num_returns=1, timeout=poll_s)
            for ref in finished:
                t = pending.pop(ref)
                try:
                    record = ray.get(ref)
                except Exception as exc:  # the task's worker died, or it could not run there
                    _, worker, at = started.get(t.id, (None, None, None))
                    record = died_record(t, ray_failure_status(exc), started_at=at, worker=worker)
                    record["traceback"] = str(exc)
                on_record(record)
            if clock is None:
                continue
            now = time.monotonic()
            for tid, worker, at in ray.get(clock.take.remote()):
                started[tid] = (now, worker, at)
            for ref, t in list(pending.items()):
                limit = limits.get(t.id)
                if limit and t.id in started and now - started[t.id][0] >= limit:
                    if ray.wait([ref], timeout=0)[0]:  # it finished just now: record it next time round
                        continue
                    ray.cancel(ref, force=True)  # Ray kills the task's worker process (asynchronously)
                    cancelled.append(ref)
                    del pending[ref]
                    _, worker, at = started[t.id]
                    on_record(died_record(t, timeout_status(limit), started_at=at, worker=worker))
        if cancelled:  # let the kills land before the sweep ends
            ray.wait(cancelled, num_returns=len(cancelled), timeout=REAP_WAIT_S)
    finally:
        if started_here:
            ray.shutdown()
