"""What a worker runs: a bound job (the solvers on one scenario) or a trial (train, then evaluate)."""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml

from planner.experiments.sweep.spec import SOLVER_POLICIES, TRIAL_FILES, Trial, _BoundJob
from twin.scenario import Scenario, scenario_from_dict


def _init_worker() -> None:
    """Pool workers leave Ctrl-C to the parent, which stops them, and hold no semaphore that
    stopping them would leak (tqdm's default lock is one, made even for a disabled bar)."""
    from tqdm import tqdm

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    tqdm.set_lock(threading.RLock())


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _scenario_of(job: Trial | _BoundJob) -> Scenario:
    return scenario_from_dict(yaml.safe_load(job.scenario_yaml), source=f"trial {job.key}")


def _run_job(job: Trial | _BoundJob, pid_path: str | None = None, host: str | None = None) -> dict:
    """Run one job in a worker: a plain dict of results (and file bytes), status done or failed."""
    if "torch" not in sys.modules:
        os.environ["CUDA_VISIBLE_DEVICES"] = ""  # CPU only, as Ray's num_gpus=0 tasks
    _warm_up()
    if pid_path is not None and host == socket.gethostname():
        Path(pid_path).parent.mkdir(parents=True, exist_ok=True)
        Path(pid_path).write_text(f"{os.getpid()}\n")
    run = _run_bound if isinstance(job, _BoundJob) else _run_trial
    started = time.time()
    try:
        result = run(job)
    except Exception as exc:  # a trial's bug or a solver's limit: stored, not retried
        result = {"status": "failed", "error": _one_line(exc)}
    return {**result, "started": started, "finished": time.time(), "worker_pid": os.getpid()}


def _warm_up() -> None:
    """Import what every job needs once per worker, so that a job's seconds are its own work."""
    import torch._dynamo  # noqa: F401 (the first optimiser built imports it: seconds)

    import planner.learning.train  # noqa: F401
    import planner.policies.baselines  # noqa: F401


def _run_bound(job: _BoundJob) -> dict:
    from planner.policies.baselines import DEFAULT_EXACT_TIME_LIMIT_S
    from planner.search.auto import solve_auto_fixed
    from planner.search.solver import solve_beam, solve_exact
    from twin.model import Model

    started = time.perf_counter()
    model = Model(_scenario_of(job))
    solved = {}
    if job.mode == "auto":  # a fixed state budget, not wall time: the same bound on every machine
        solution = solve_auto_fixed(model).solution
        method = "exact" if solution.optimal else "auto"
        solved[method] = dataclasses.replace(solution, method=method)
    elif job.mode in SOLVER_POLICIES:
        solved[job.mode] = (solve_exact if job.mode == "exact" else solve_beam)(model)
    bound = next(iter(solved.values()), None)
    for policy in job.solver_policies:
        if policy not in solved:
            solved[policy] = (
                solve_exact(model, time_limit_s=DEFAULT_EXACT_TIME_LIMIT_S)
                if policy == "exact"
                else solve_beam(model)
            )
    return {
        "status": "done",
        "bound": None if bound is None else bound.sum_aoi,
        "bound_optimal": bool(bound is not None and bound.optimal),
        "bound_method": None if bound is None else bound.method,
        "solver_sum_aoi": {p: solved[p].sum_aoi for p in job.solver_policies},
        "seconds": time.perf_counter() - started,
    }


def _run_trial(trial: Trial) -> dict:
    from planner.learning.presets import preset_config
    from planner.learning.train import train
    from planner.policies.baselines import make_policy
    from planner.policies.evaluate import evaluate
    from twin.model import Model

    started = time.perf_counter()
    scenario = _scenario_of(trial)
    sum_aoi: dict[str, float | None] = {}
    result = {
        "status": "done",
        "env_steps": None,
        "gradient_steps": None,
        "train_seconds": None,
        "seconds_to_bound": None,
        "files": {},
    }
    if "dqn" in trial.policies:
        overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in trial.hyperparameters.items()}
        config = dataclasses.replace(preset_config(trial.preset, scenario), **overrides, torch_threads=1)
        bound_sum_aoi, bound_optimal, _ = trial.bound
        with tempfile.TemporaryDirectory(prefix=f"sweep-{trial.key}-") as tmp:
            run = train(
                scenario,
                preset=trial.preset,
                steps=trial.steps,
                seed=trial.seed,
                out_dir=tmp,
                progress=False,
                config=config,
                bound=(bound_sum_aoi, bound_optimal),
                relaxations=trial.relaxations,
                certify=False,  # the figures certify each instance once, not each trial
            )
            if run.interrupted:  # Ctrl-C reached the worker: a partial run is no result
                return {"status": "interrupted"}
            result["files"] = {
                name: (Path(tmp) / name).read_bytes() for name in TRIAL_FILES if (Path(tmp) / name).exists()
            }
        sum_aoi["dqn"] = None if math.isinf(run.sum_aoi) else run.sum_aoi
        result.update(
            env_steps=run.env_steps,
            gradient_steps=run.gradient_steps,
            train_seconds=run.train_seconds,
            seconds_to_bound=run.seconds_to_bound,
        )
    evaluated = time.perf_counter()
    model = Model(scenario)
    for policy in trial.policies:
        if policy in SOLVER_POLICIES:
            sum_aoi[policy] = trial.solver_sum_aoi[policy]
        elif policy != "dqn":
            episodes = trial.episodes.get(policy, 1)
            # episodes seed * episodes + k: disjoint between the trial seeds
            sum_aoi[policy] = evaluate(
                model, make_policy(policy), episodes, seed=trial.seed * episodes
            ).sum_aoi_mean
    now = time.perf_counter()
    return {**result, "sum_aoi": sum_aoi, "eval_seconds": now - evaluated, "seconds": now - started}
