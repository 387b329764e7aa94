"""Running the jobs: a local spawn process pool or Ray tasks, retries of lost workers, Ctrl-C."""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import os
import socket
import sys
import time
from collections import defaultdict, deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from planner.experiments.sweep.jobs import _init_worker, _one_line, _run_job
from planner.experiments.sweep.spec import (
    RAY_MISSING,
    TRIAL_RESOURCES,
    SweepError,
    SweepInterrupted,
    SweepResult,
    SweepSpec,
    Trial,
    _bound_jobs,
    _BoundJob,
    expand_trials,
    spec_hash,
)
from planner.experiments.sweep.store import _db_path, _Store


@dataclass(frozen=True)
class _Lost:
    """A job whose worker went away; `retry`: the sweep may run it again (the runner did not)."""

    reason: str
    retry: bool


class _PoolRunner:
    """A spawn process pool over this machine's cores, at most `workers` jobs in flight (so that
    every job in flight is running, and a lost worker charges only those)."""

    def __init__(self, workers: int):
        self.capacity = workers
        self.executor = None
        self.futures: dict = {}

    @property
    def in_flight(self) -> int:
        return len(self.futures)

    def submit(self, job, pid_path: str | None) -> None:
        if self.executor is None:
            self.executor = ProcessPoolExecutor(
                self.capacity, initializer=_init_worker, mp_context=multiprocessing.get_context("spawn")
            )
        self.futures[self.executor.submit(_run_job, job, pid_path, socket.gethostname())] = job

    def wait(self) -> list[tuple[Any, dict | _Lost]]:
        finished, _ = wait(self.futures, return_when=FIRST_COMPLETED)
        broken = any(isinstance(f.exception(), BrokenProcessPool) for f in finished)
        if broken:  # a lost worker breaks the whole pool: every future in it ends now
            finished, _ = wait(self.futures)
        outcomes = []
        for future in finished:
            job = self.futures.pop(future)
            try:
                outcomes.append((job, future.result()))
            except BrokenProcessPool:
                outcomes.append((job, _Lost("its worker process was lost", retry=True)))
            except Exception as exc:  # the job or its result could not cross the process line
                outcomes.append((job, {"status": "failed", "error": _one_line(exc)}))
        if broken:
            self.executor.shutdown(wait=True)
            self.executor = None
        return outcomes

    def terminate(self) -> None:
        if self.executor is None:
            return
        # ProcessPoolExecutor gains terminate_workers() in Python 3.14 only.
        for process in list(getattr(self.executor, "_processes", {}).values()):
            process.terminate()
        self.executor.shutdown(wait=True, cancel_futures=True)
        self.executor = None

    def close(self) -> None:
        if self.executor is not None:
            self.executor.shutdown(wait=True)
            self.executor = None


def _import_ray():
    try:
        import ray
    except ImportError:
        raise SweepError(RAY_MISSING) from None
    return ray


class _RayRunner:
    """Each job one Ray task declaring TRIAL_RESOURCES; Ray retries lost workers itself."""

    capacity = math.inf

    def __init__(self, address: str, retries: int):
        self.ray = _import_ray()
        self.started_here = not self.ray.is_initialized()
        if self.started_here:
            try:
                self.ray.init(**({} if address == "local" else {"address": address}))
            except Exception as exc:  # Ray raises many kinds for an unreachable cluster
                raise SweepError(f"--ray {address}: {_one_line(exc)}") from None
        self.task = self.ray.remote(**TRIAL_RESOURCES, max_retries=retries)(_run_job)
        self.refs: dict = {}

    @property
    def in_flight(self) -> int:
        return len(self.refs)

    def submit(self, job, pid_path: str | None) -> None:
        self.refs[self.task.remote(job, pid_path, socket.gethostname())] = job

    def wait(self) -> list[tuple[Any, dict | _Lost]]:
        # a timeout keeps Ctrl-C responsive in the driver
        finished, _ = self.ray.wait(list(self.refs), num_returns=1, timeout=1.0)
        outcomes = []
        for ref in finished:
            job = self.refs.pop(ref)
            try:
                outcomes.append((job, self.ray.get(ref)))
            except self.ray.exceptions.RayError as exc:
                outcomes.append((job, _Lost(f"Ray lost it ({_one_line(exc)[:200]})", retry=False)))
        return outcomes

    def terminate(self) -> None:
        for ref in self.refs:
            self.ray.cancel(ref, force=True)
        self.refs.clear()
        self.close()

    def close(self) -> None:
        if self.started_here:
            self.ray.shutdown()
            self.started_here = False


class _Sweep:
    """Bound jobs first, each scenario's trials as soon as its bound is stored; retries."""

    def __init__(
        self,
        store: _Store,
        trials: list[tuple[int, Trial]],
        jobs: dict[str, _BoundJob],
        runner,
        retries: int,
        bar,
    ):
        self.store, self.runner, self.retries, self.bar = store, runner, retries, bar
        self.positions = {trial.key: position for position, trial in trials}
        self.attempts: dict[str, int] = defaultdict(int)
        self.done = self.failed = 0
        bounds = store.done_bounds()
        needed = {trial.scenario_hash for _, trial in trials} - set(bounds)
        self.ready: deque = deque(job for h, job in jobs.items() if h in needed)
        self.waiting: dict[str, list[Trial]] = defaultdict(list)
        for _, trial in trials:
            if trial.scenario_hash in bounds:
                self.ready.append(_with_bound(trial, bounds[trial.scenario_hash]))
            else:
                self.waiting[trial.scenario_hash].append(trial)

    def run(self) -> None:
        while self.ready or self.runner.in_flight:
            while self.ready and self.runner.in_flight < self.runner.capacity:
                job = self.ready.popleft()
                self.attempts[job.key] += 1
                pid_path = None
                if isinstance(job, Trial):
                    pid_path = str((self.store.trial_dir(job.key) / "worker.pid").resolve())
                self.runner.submit(job, pid_path)
            for job, outcome in self.runner.wait():
                self._finish(job, outcome)

    def _finish(self, job, outcome: dict | _Lost) -> None:
        attempts = self.attempts[job.key]
        if isinstance(outcome, dict) and outcome["status"] == "interrupted":
            outcome = _Lost("its worker was interrupted", retry=True)
        if isinstance(outcome, _Lost):
            if outcome.retry and attempts <= self.retries:
                self.ready.appendleft(job)
                return
            outcome = {"status": "failed", "error": f"{outcome.reason} (attempts: {attempts})"}
        if isinstance(job, _BoundJob):
            self.store.store_bound(job, outcome, attempts)
            trials = self.waiting.pop(job.scenario_hash, [])
            if outcome["status"] == "done":
                self.ready.extend(_with_bound(t, outcome) for t in trials)
                return
            for trial in trials:
                self._store(
                    trial,
                    {
                        "status": "failed",
                        "error": f"the bound job of {job.scenario} failed: {outcome['error']}",
                    },
                    0,
                )
            return
        self._store(job, outcome, attempts)

    def _store(self, trial: Trial, outcome: dict, attempts: int) -> None:
        self.store.store_trial(trial, self.positions[trial.key], outcome, attempts)
        if outcome["status"] == "done":
            self.done += 1
        else:
            self.failed += 1
        self.bar.update(1)
        self.bar.set_postfix_str(f"done={self.done} failed={self.failed}", refresh=False)


def _with_bound(trial: Trial, bound: dict) -> Trial:
    return dataclasses.replace(
        trial,
        bound=(bound["bound"], bool(bound["bound_optimal"]), bound["bound_method"]),
        solver_sum_aoi=bound["solver_sum_aoi"],
    )


def run_sweep(
    spec: SweepSpec,
    out_dir,
    workers: int = 1,
    ray_address: str | None = None,
    resume: bool = False,
    progress: bool = True,
    retries: int = 2,
) -> SweepResult:
    """Run the trials of `spec` not yet stored as done in `out_dir`, storing each as it ends.

    `workers`: processes of the local pool (ignored with Ray). `ray_address`: "auto" (the running
    cluster), "ray://HOST:PORT" (Ray Client) or "local" (start Ray here); a Ray session the caller
    already initialised is used as it is. Raises SweepError before anything runs for an out
    folder holding another sweep (or any sweep, without `resume`), and SweepInterrupted after
    Ctrl-C, the rows stored until then kept.
    """
    if ray_address is None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise SweepError(f"--workers must be an integer >= 1, got {workers!r}")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise SweepError(f"retries must be an integer >= 0, got {retries!r}")
    started = time.perf_counter()
    out = Path(out_dir)
    trials = expand_trials(spec)
    runner = _RayRunner(ray_address, retries) if ray_address else _PoolRunner(workers)
    try:
        store = _Store(out, spec, spec_hash(spec), len(trials), resume)
    except BaseException:
        runner.close()
        raise
    from tqdm import tqdm

    done_keys = store.done_keys()
    todo = [(i, t) for i, t in enumerate(trials) if t.key not in done_keys]
    bar = tqdm(
        total=len(todo),
        desc=f"sweep {spec.name}",
        unit="trial",
        dynamic_ncols=True,
        disable=not progress or None,
        file=sys.stderr,
    )
    sweep = _Sweep(store, todo, _bound_jobs(spec, trials), runner, retries, bar)
    try:
        sweep.run()
    except KeyboardInterrupt:
        runner.terminate()
        raise SweepInterrupted(
            f"sweep interrupted: {store.count_done()} of {len(trials)} trials "
            f"stored in {_db_path(out)}; --resume runs the rest"
        ) from None
    except BaseException:
        runner.terminate()
        raise
    else:
        runner.close()
    finally:
        bar.close()
        store.close()
    return SweepResult(
        done=sweep.done,
        failed=sweep.failed,
        skipped=len(trials) - len(todo),
        seconds=time.perf_counter() - started,
        db=_db_path(out),
    )


def default_workers() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
