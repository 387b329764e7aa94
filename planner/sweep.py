"""`planner sweep`: scenarios x seeds x hyperparameters as independent trials, stored as each ends.

A sweep spec is a YAML mapping:

```yaml
name: scenario-4            # optional label (default: the spec file's stem); names --out's default
scenarios: [paper-4-*]      # preset names, fnmatch globs over preset names (in preset order), or
                            # scenario YAML paths (relative to the spec file)
seeds: [0, 1, 2]            # a list of distinct ints >= 0, or an int N meaning 0..N-1
policies: [dqn, distance, random]   # any of dqn, distance, random, exact, beam; dqn needs `train`
episodes: {random: 200}     # optional: episodes of each stochastic policy (default 1000 for random)
bound: auto                 # auto (exact within 5 s, else beam; the default) | exact | beam | none
train:                      # required with policy dqn, refused without it
  preset: default           # a training preset or a list of them (each one a trial axis)
  steps: 20000              # env steps per run; OR steps_per_slot: 3000 (times the scenario's tau);
                            # neither: the preset's own
  grid:                     # optional: the cartesian product of DQNConfig fields, each a list
    learning_rate: [1.0e-3, 3.0e-3]
```

Every field is checked before anything runs; a bad one raises `SpecError` naming the field
("SPEC: field 'train.grid.lerning_rate': expected ..."). `expand_trials` makes one `Trial` per
scenario x preset x grid point x seed, in that order. `torch_threads` cannot be swept (a trial runs
on one thread), nor `total_steps` next to `steps` or `steps_per_slot`.

`run_sweep` runs in two kinds of job, on a local process pool (`spawn`) or as Ray tasks:
- a bound job per distinct scenario: the best known G (`bound`) and the G of the solver policies
  (exact within 60 s, beam), stored in the `bounds` table and handed to its trials, so that no
  trial repeats the solver;
- a trial: DQN training (with `policy dqn`) into a temporary folder on one CPU thread, stopping
  early at a proven optimum, then the other policies: distance over one episode, random over its
  `episodes`, episode k of trial seed s seeded s * episodes + k (disjoint between seeds). The
  worker returns the results and the small files (dqn.pt, dqn.json, metrics.csv); the parent
  writes them to DIR/trials/KEY/ and the row to DIR/sweep.db, committed per trial, so a crash
  loses only the trials in flight.
Trials run on the CPU (Ray: num_cpus=1, num_gpus=0; the pool hides CUDA too): many small networks
in parallel, and the same numbers from the pool and from Ray.

A worker that dies (killed, out of memory) breaks the local pool: the pool is rebuilt and every
trial that was in flight in it is run again, each one charged an attempt; past `retries` extra
attempts it is stored as failed. Ray retries lost tasks itself (`max_retries`). A Python exception
in a trial is not retried: the trial is stored as failed with the error's first line.
`--resume` runs what is not stored as done; a failed trial runs again.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import re
import signal
import socket
import sqlite3
import statistics
import sys
import tempfile
import threading
import time
from collections import defaultdict, deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from planner.evaluate import DEFAULT_EPISODES
from twin.scenario import (PRESETS, FieldChecker, Scenario, ScenarioError, load_scenario,
                           scenario_from_dict)

DB_NAME = "sweep.db"
TRIALS_DIR = "trials"
SWEEPS_DIR = Path("sweeps")
POLICY_NAMES = ("dqn", "distance", "random", "exact", "beam")
STOCHASTIC_POLICIES = ("random",)
SOLVER_POLICIES = ("exact", "beam")
BOUND_MODES = ("auto", "exact", "beam", "none")
TRIAL_FILES = ("dqn.pt", "dqn.json", "metrics.csv")
# What each trial asks of Ray: one CPU thread, no GPU.
TRIAL_RESOURCES = {"num_cpus": 1, "num_gpus": 0}
RAY_MISSING = "--ray needs the ray extra: pip install 'uav-aoi-planner[ray]'"
KEY_LENGTH = 12

_TOP_KEYS = ("name", "scenarios", "seeds", "policies", "episodes", "bound", "train")
_REQUIRED = ("scenarios", "seeds", "policies")
_TRAIN_KEYS = ("preset", "steps", "steps_per_slot", "grid")
# Grid values outside these ranges would fail (or learn nothing) inside a trial, after the start.
_UNIT_INTERVAL_FIELDS = {"gamma", "epsilon_start", "epsilon_end", "exploration_fraction",
                         "target_tau"}
_NON_NEGATIVE_FIELDS = {"learning_starts", "max_grad_norm"}
_NAME = re.compile(r"[A-Za-z0-9_.-]+")
_FAMILY = re.compile(r"(?P<family>.+)-(?P<axis>[A-Za-z_]+)(?P<value>\d+)")


class SpecError(ValueError):
    """A sweep spec that cannot be run: the message names the source, the field and what was
    expected."""


class SweepError(ValueError):
    """A sweep that cannot start or be read: its out folder, its options, Ray missing."""


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C: the stored rows are kept; the message says how many and how to go on."""


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec, its scenarios resolved (distinct by content, in spec order)."""

    name: str
    scenarios: tuple[Scenario, ...]
    seeds: tuple[int, ...]
    policies: tuple[str, ...]
    episodes: dict[str, int]  # episodes of each stochastic policy in `policies`
    bound: str  # one of BOUND_MODES
    presets: tuple[str, ...]  # training presets; empty without policy dqn
    steps: int | None  # env steps per run
    steps_per_slot: int | None  # env steps per run, per slot of tau
    grid: tuple[tuple[str, tuple], ...]  # (DQNConfig field, values), in spec order
    source: str = "<spec>"


@dataclass(frozen=True)
class Trial:
    """One training and evaluation run, with everything a worker needs (no files)."""

    key: str  # short hash of the trial's content
    scenario: str
    scenario_yaml: str
    scenario_hash: str
    seed: int
    preset: str | None  # None without policy dqn
    hyperparameters: dict[str, Any]  # the grid point: DQNConfig fields replaced in the preset
    steps: int | None  # env steps of the run; None: the preset's own
    policies: tuple[str, ...]
    episodes: dict[str, int]
    bound_mode: str
    bound: tuple[float | None, bool, str | None] | None = None  # (G, proven, method), phase 1
    solver_sum_aoi: dict[str, float] = field(default_factory=dict)  # exact/beam G, phase 1


@dataclass(frozen=True)
class SweepResult:
    """What one `run_sweep` call did: trials stored as done or failed, or already stored."""

    done: int
    failed: int
    skipped: int  # stored as done before this call (--resume)
    seconds: float
    db: Path


@dataclass(frozen=True)
class _BoundJob:
    """Phase 1: the bound of one scenario and the G of the spec's solver policies there."""

    scenario: str
    scenario_yaml: str
    scenario_hash: str
    mode: str
    solver_policies: tuple[str, ...]

    @property
    def key(self) -> str:
        return "bound-" + self.scenario_hash[:KEY_LENGTH]


class _Checker(FieldChecker):
    error = SpecError

    def keys(self, mapping: Any, allowed: tuple[str, ...], where: str) -> dict:
        if not isinstance(mapping, dict):
            raise self.fail(where or "(top level)", "a mapping", mapping)
        for key in mapping:
            if key not in allowed:
                raise self.fail(f"{where}.{key}" if where else str(key),
                                f"one of the known keys {list(allowed)} (unknown key)")
        return mapping

    def integer(self, value: Any, where: str, minimum: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise self.fail(where, f"an integer >= {minimum}", value)
        return value

    def names(self, value: Any, where: str, known: tuple[str, ...], what: str) -> tuple[str, ...]:
        """A name or a non-empty list of distinct names, each one of `known`."""
        items = [value] if isinstance(value, str) else value
        if not isinstance(items, list) or not items:
            raise self.fail(where, f"a {what} or a non-empty list of them", value)
        for i, item in enumerate(items):
            if item not in known:
                raise self.fail(f"{where}[{i}]", f"a {what} (one of {', '.join(known)})", item)
            if items.index(item) != i:
                raise self.fail(f"{where}[{i}]", f"distinct {what}s ({item!r} is repeated)")
        return tuple(items)


def load_spec(path: str | Path) -> SweepSpec:
    """A sweep spec from a YAML file; scenario paths in it are relative to the file."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise SpecError(f"{path}: no such sweep spec file") from None
    except OSError as exc:
        raise SpecError(f"{path}: cannot be read: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise SpecError(f"{path}: not valid YAML: {' '.join(str(exc).split())}") from None
    return spec_from_dict(data, source=str(path), base_dir=path.parent)


def spec_from_dict(data: dict, source: str = "<spec>", base_dir: Path | None = None) -> SweepSpec:
    """Validate a spec mapping (the YAML format of this module's docstring) and resolve it."""
    check = _Checker(source)
    check.keys(data, _TOP_KEYS, "")
    for key in _REQUIRED:
        if key not in data:
            raise check.fail(key, "a value (required field is missing)")
    default_name = Path(source).stem if source != "<spec>" else "sweep"
    name = data.get("name", default_name)
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise check.fail("name", "a name of letters, digits, '.', '_' and '-'", name)
    scenarios = _scenarios(check, data["scenarios"], Path(base_dir) if base_dir else Path("."))
    seeds = _seeds(check, data["seeds"])
    policies = check.names(data["policies"], "policies", POLICY_NAMES, "policy")
    if "dqn" in policies and "train" not in data:
        raise check.fail("train", "a train section: policy dqn is trained per trial")
    if "train" in data and "dqn" not in policies:
        raise check.fail("train", "policy dqn in 'policies' (only dqn is trained)")
    episodes = _episodes(check, data.get("episodes", {}), policies)
    bound = data.get("bound", "auto")
    if bound not in BOUND_MODES:
        raise check.fail("bound", f"one of {', '.join(BOUND_MODES)}", bound)
    presets, steps, steps_per_slot, grid = (), None, None, ()
    if "train" in data:
        presets, steps, steps_per_slot, grid = _train(check, data["train"])
    return SweepSpec(name=name, scenarios=scenarios, seeds=seeds, policies=policies,
                     episodes=episodes, bound=bound, presets=presets, steps=steps,
                     steps_per_slot=steps_per_slot, grid=grid, source=source)


def _scenarios(check: _Checker, value: Any, base_dir: Path) -> tuple[Scenario, ...]:
    if not isinstance(value, list) or not value:
        raise check.fail("scenarios", "a non-empty list of presets, preset globs or YAML files",
                         value)
    found: dict[str, Scenario] = {}  # by content: a glob and a name may list one twice
    for i, entry in enumerate(value):
        where = f"scenarios[{i}]"
        if not isinstance(entry, str) or not entry:
            raise check.fail(where, "a preset name, a glob over preset names or a YAML path", entry)
        if entry in PRESETS:
            matches = [PRESETS[entry]]
        elif any(c in entry for c in "*?["):
            matches = [s for n, s in PRESETS.items() if fnmatch.fnmatchcase(n, entry)]
            if not matches:
                raise check.fail(where, "a glob matching preset names (`planner scenarios` lists "
                                        "them)", entry)
        else:
            path = Path(entry) if Path(entry).is_absolute() else base_dir / entry
            try:
                matches = [load_scenario(path)]
            except ScenarioError as exc:
                raise check.fail(where, f"a preset name or a valid scenario file ({exc})") from None
        for scenario in matches:
            found.setdefault(scenario.content_hash(), scenario)
    return tuple(found.values())


def _seeds(check: _Checker, value: Any) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        return tuple(range(check.integer(value, "seeds", minimum=1)))
    if not isinstance(value, list) or not value:
        raise check.fail("seeds", "a non-empty list of integers >= 0, or a count N (0..N-1)", value)
    for i, seed in enumerate(value):
        check.integer(seed, f"seeds[{i}]", minimum=0)
        if value.index(seed) != i:
            raise check.fail(f"seeds[{i}]", f"distinct seeds ({seed} is repeated)")
    return tuple(value)


def _episodes(check: _Checker, value: Any, policies: tuple[str, ...]) -> dict[str, int]:
    check.keys(value, STOCHASTIC_POLICIES, "episodes")
    episodes = {}
    for policy in STOCHASTIC_POLICIES:
        if policy in value:
            if policy not in policies:
                raise check.fail(f"episodes.{policy}", f"policy {policy} in 'policies'")
            episodes[policy] = check.integer(value[policy], f"episodes.{policy}", minimum=1)
        elif policy in policies:
            episodes[policy] = DEFAULT_EPISODES.get(policy, 1)
    return episodes


def _train(check: _Checker, value: Any) -> tuple[tuple[str, ...], int | None, int | None, tuple]:
    from planner.presets import TRAINING_PRESETS
    check.keys(value, _TRAIN_KEYS, "train")
    presets = check.names(value.get("preset", "default"), "train.preset",
                          tuple(TRAINING_PRESETS), "training preset")
    steps = value.get("steps")
    steps_per_slot = value.get("steps_per_slot")
    if steps is not None and steps_per_slot is not None:
        raise check.fail("train.steps_per_slot", "either train.steps or train.steps_per_slot, "
                                                 "not both")
    if steps is not None:
        check.integer(steps, "train.steps", minimum=1)
    if steps_per_slot is not None:
        check.integer(steps_per_slot, "train.steps_per_slot", minimum=1)
    grid = _grid(check, value.get("grid", {}), steps is not None or steps_per_slot is not None)
    return presets, steps, steps_per_slot, grid


def _grid(check: _Checker, value: Any, steps_given: bool) -> tuple[tuple[str, tuple], ...]:
    from planner.dqn import DQNConfig
    if not isinstance(value, dict):
        raise check.fail("train.grid", "a mapping of DQNConfig fields to lists of values", value)
    defaults = DQNConfig()
    known = [f.name for f in dataclasses.fields(DQNConfig) if f.name != "torch_threads"]
    grid = []
    for name, values in value.items():
        where = f"train.grid.{name}"
        if name not in known:
            raise check.fail(where, f"a hyperparameter of DQNConfig (one of {', '.join(known)})")
        if name == "total_steps" and steps_given:
            raise check.fail(where, "no total_steps in the grid next to train.steps or "
                                    "train.steps_per_slot")
        if not isinstance(values, list) or not values:
            raise check.fail(where, "a non-empty list of values", values)
        default = getattr(defaults, name)
        points = tuple(_grid_value(check, f"{where}[{i}]", name, v, default)
                       for i, v in enumerate(values))
        for i, point in enumerate(points):
            if points.index(point) != i:
                raise check.fail(f"{where}[{i}]", f"distinct values ({values[i]!r} is repeated)")
        grid.append((name, points))
    return tuple(grid)


def _grid_value(check: _Checker, where: str, name: str, value: Any, default: Any) -> Any:
    """One grid value, of the type of the DQNConfig field's default (JSON-able: lists, not
    tuples)."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise check.fail(where, "true or false", value)
        return value
    if isinstance(default, tuple):
        if (not isinstance(value, list) or not value
                or any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in value)):
            raise check.fail(where, "a non-empty list of layer sizes (integers >= 1)", value)
        return list(value)
    if isinstance(default, int):
        minimum = 0 if name in _NON_NEGATIVE_FIELDS else 1
        return check.integer(value, where, minimum)
    if isinstance(value, str):  # PyYAML reads 1e-3 (no dot) as a string
        try:
            value = float(value)
        except ValueError:
            raise check.fail(where, "a number", value) from None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise check.fail(where, "a finite number", value)
    value = float(value)
    if name in _UNIT_INTERVAL_FIELDS and not 0.0 <= value <= 1.0:
        raise check.fail(where, "a number in [0, 1]", value)
    if name in _NON_NEGATIVE_FIELDS and value < 0.0:
        raise check.fail(where, "a number >= 0", value)
    if name not in _UNIT_INTERVAL_FIELDS | _NON_NEGATIVE_FIELDS and value <= 0.0:
        raise check.fail(where, "a number > 0", value)
    return value


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def _resolved(spec: SweepSpec) -> dict:
    """The spec as plain data: what its trials compute, without labels or file names."""
    return {"scenarios": [s.content_hash() for s in spec.scenarios], "seeds": list(spec.seeds),
            "policies": list(spec.policies), "episodes": spec.episodes, "bound": spec.bound,
            "train": {"presets": list(spec.presets), "steps": spec.steps,
                      "steps_per_slot": spec.steps_per_slot,
                      "grid": [[name, list(values)] for name, values in spec.grid]}}


def spec_hash(spec: SweepSpec) -> str:
    """SHA-256 of the canonical JSON of the resolved spec (scenarios by content hash)."""
    return hashlib.sha256(_canonical(_resolved(spec)).encode()).hexdigest()


def expand_trials(spec: SweepSpec) -> list[Trial]:
    """The trials of `spec`: scenario x preset x grid point x seed, in that order."""
    names = [name for name, _ in spec.grid]
    points = [dict(zip(names, values))
              for values in itertools.product(*(values for _, values in spec.grid))]
    trials = []
    for scenario in spec.scenarios:
        scenario_hash = scenario.content_hash()
        steps = spec.steps
        if spec.steps_per_slot is not None:
            steps = spec.steps_per_slot * scenario.tau
        for preset in spec.presets or (None,):
            for point in points if preset is not None else [{}]:
                for seed in spec.seeds:
                    content = {"scenario_hash": scenario_hash, "seed": seed, "preset": preset,
                               "hyperparameters": point, "steps": steps,
                               "policies": list(spec.policies), "episodes": spec.episodes,
                               "bound": spec.bound}
                    key = hashlib.sha256(_canonical(content).encode()).hexdigest()[:KEY_LENGTH]
                    trials.append(Trial(key=key, scenario=scenario.name,
                                        scenario_yaml=scenario.to_yaml(),
                                        scenario_hash=scenario_hash, seed=seed, preset=preset,
                                        hyperparameters=point, steps=steps,
                                        policies=spec.policies, episodes=spec.episodes,
                                        bound_mode=spec.bound))
    return trials


def _bound_jobs(spec: SweepSpec, trials: list[Trial]) -> dict[str, _BoundJob]:
    solver_policies = tuple(p for p in spec.policies if p in SOLVER_POLICIES)
    jobs = {}
    for trial in trials:
        if trial.scenario_hash not in jobs:
            jobs[trial.scenario_hash] = _BoundJob(trial.scenario, trial.scenario_yaml,
                                                  trial.scenario_hash, spec.bound, solver_policies)
    return jobs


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


def _run_job(job: Trial | _BoundJob, pid_path: str | None = None, host: str | None = None
             ) -> dict:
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
    import planner.baselines  # noqa: F401
    import planner.train  # noqa: F401
    import torch._dynamo  # noqa: F401 (the first optimiser built imports it: seconds)


def _run_bound(job: _BoundJob) -> dict:
    from planner.baselines import DEFAULT_EXACT_TIME_LIMIT_S
    from planner.solver import solve_beam, solve_best_known, solve_exact
    from planner.train import EXACT_BOUND_TIME_LIMIT_S
    from twin.model import Model
    started = time.perf_counter()
    model = Model(_scenario_of(job))
    solved = {}
    if job.mode == "auto":
        solution = solve_best_known(model, EXACT_BOUND_TIME_LIMIT_S)
        solved[solution.method] = solution
    elif job.mode in SOLVER_POLICIES:
        solved[job.mode] = (solve_exact if job.mode == "exact" else solve_beam)(model)
    bound = next(iter(solved.values()), None)
    for policy in job.solver_policies:
        if policy not in solved:
            solved[policy] = (solve_exact(model, time_limit_s=DEFAULT_EXACT_TIME_LIMIT_S)
                              if policy == "exact" else solve_beam(model))
    return {"status": "done", "bound": None if bound is None else bound.sum_aoi,
            "bound_optimal": bool(bound is not None and bound.optimal),
            "bound_method": None if bound is None else bound.method,
            "solver_sum_aoi": {p: solved[p].sum_aoi for p in job.solver_policies},
            "seconds": time.perf_counter() - started}


def _run_trial(trial: Trial) -> dict:
    from planner.baselines import make_policy
    from planner.evaluate import evaluate
    from planner.presets import preset_config
    from planner.train import train
    from twin.model import Model
    started = time.perf_counter()
    scenario = _scenario_of(trial)
    sum_aoi: dict[str, float | None] = {}
    result = {"status": "done", "env_steps": None, "gradient_steps": None, "train_seconds": None,
              "seconds_to_bound": None, "files": {}}
    if "dqn" in trial.policies:
        overrides = {k: tuple(v) if isinstance(v, list) else v
                     for k, v in trial.hyperparameters.items()}
        config = dataclasses.replace(preset_config(trial.preset, scenario), **overrides,
                                     torch_threads=1)
        bound_sum_aoi, bound_optimal, _ = trial.bound
        with tempfile.TemporaryDirectory(prefix=f"sweep-{trial.key}-") as tmp:
            run = train(scenario, preset=trial.preset, steps=trial.steps, seed=trial.seed,
                        out_dir=tmp, progress=False, config=config,
                        bound=(bound_sum_aoi, bound_optimal))
            if run.interrupted:  # Ctrl-C reached the worker: a partial run is no result
                return {"status": "interrupted"}
            result["files"] = {name: (Path(tmp) / name).read_bytes() for name in TRIAL_FILES
                               if (Path(tmp) / name).exists()}
        sum_aoi["dqn"] = None if math.isinf(run.sum_aoi) else run.sum_aoi
        result.update(env_steps=run.env_steps, gradient_steps=run.gradient_steps,
                      train_seconds=run.train_seconds, seconds_to_bound=run.seconds_to_bound)
    evaluated = time.perf_counter()
    model = Model(scenario)
    for policy in trial.policies:
        if policy in SOLVER_POLICIES:
            sum_aoi[policy] = trial.solver_sum_aoi[policy]
        elif policy != "dqn":
            episodes = trial.episodes.get(policy, 1)
            # episodes seed * episodes + k: disjoint between the trial seeds
            sum_aoi[policy] = evaluate(model, make_policy(policy), episodes,
                                       seed=trial.seed * episodes).sum_aoi_mean
    now = time.perf_counter()
    return {**result, "sum_aoi": sum_aoi, "eval_seconds": now - evaluated,
            "seconds": now - started}


_SCHEMA = """
CREATE TABLE IF NOT EXISTS sweep (spec_hash TEXT NOT NULL, name TEXT NOT NULL, spec TEXT NOT NULL,
    trials INTEGER NOT NULL, created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS bounds (scenario_hash TEXT PRIMARY KEY, scenario TEXT NOT NULL,
    bound REAL, bound_optimal INTEGER, bound_method TEXT, solver_sum_aoi TEXT, seconds REAL,
    attempts INTEGER NOT NULL, status TEXT NOT NULL, error TEXT, worker_pid INTEGER,
    started REAL, finished REAL);
CREATE TABLE IF NOT EXISTS trials (key TEXT PRIMARY KEY, position INTEGER NOT NULL,
    spec_hash TEXT NOT NULL, scenario TEXT NOT NULL, scenario_hash TEXT NOT NULL,
    seed INTEGER NOT NULL, preset TEXT, hyperparameters TEXT NOT NULL, steps INTEGER,
    sum_aoi TEXT, bound REAL, bound_optimal INTEGER, bound_method TEXT, env_steps INTEGER,
    gradient_steps INTEGER, train_seconds REAL, seconds_to_bound REAL, eval_seconds REAL,
    seconds REAL, checkpoint TEXT, metrics TEXT, attempts INTEGER NOT NULL, status TEXT NOT NULL,
    error TEXT, worker_pid INTEGER, started REAL, finished REAL);
"""


def _db_path(out_dir: str | Path) -> Path:
    return Path(out_dir) / DB_NAME


def _connect_existing(out_dir: str | Path) -> sqlite3.Connection:
    path = _db_path(out_dir)
    if not path.exists():
        raise SweepError(f"{out_dir}: no {DB_NAME} there (not the folder of a sweep)")
    connection = sqlite3.connect(path, timeout=30)
    connection.row_factory = sqlite3.Row
    return connection


class _Store:
    """DIR/sweep.db and DIR/trials/KEY/: rows committed one by one, as each job ends."""

    def __init__(self, out: Path, spec: SweepSpec, digest: str, total: int, resume: bool):
        self.out = out
        self.digest = digest
        path = _db_path(out)
        if path.exists() and not resume:
            raise SweepError(f"{out} already holds a sweep ({DB_NAME}): use --resume or "
                             "another --out")
        out.mkdir(parents=True, exist_ok=True)
        self.connection = sqlite3.connect(path, timeout=30)
        self.connection.row_factory = sqlite3.Row
        self.connection.executescript(_SCHEMA)
        row = self.connection.execute("SELECT spec_hash FROM sweep").fetchone()
        if row is None:
            self.connection.execute("INSERT INTO sweep VALUES (?, ?, ?, ?, ?)",
                                    (digest, spec.name, _canonical(_resolved(spec)), total,
                                     time.time()))
            self.connection.commit()
        elif row["spec_hash"] != digest:
            self.connection.close()
            raise SweepError(f"{path} holds the sweep of spec {row['spec_hash']}, not of this "
                             f"spec {digest}: resume it with its own spec, or use another --out")

    def close(self) -> None:
        self.connection.close()

    def done_keys(self) -> set[str]:
        rows = self.connection.execute("SELECT key FROM trials WHERE status = 'done'")
        return {row["key"] for row in rows}

    def done_bounds(self) -> dict[str, dict]:
        rows = self.connection.execute("SELECT * FROM bounds WHERE status = 'done'")
        return {row["scenario_hash"]: {**dict(row), "solver_sum_aoi":
                                       json.loads(row["solver_sum_aoi"])} for row in rows}

    def trial_dir(self, key: str) -> Path:
        return self.out / TRIALS_DIR / key

    def store_bound(self, job: _BoundJob, result: dict, attempts: int) -> None:
        solver = result.get("solver_sum_aoi")
        self.connection.execute(
            "INSERT OR REPLACE INTO bounds VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (job.scenario_hash, job.scenario, result.get("bound"), result.get("bound_optimal"),
             result.get("bound_method"), None if solver is None else json.dumps(solver),
             result.get("seconds"), attempts, result["status"], result.get("error"),
             result.get("worker_pid"), result.get("started"), result.get("finished")))
        self.connection.commit()

    def store_trial(self, trial: Trial, position: int, result: dict, attempts: int) -> None:
        folder = self.trial_dir(trial.key)
        files = result.get("files", {})
        if files:
            folder.mkdir(parents=True, exist_ok=True)
        for name, body in files.items():
            (folder / name).write_bytes(body)
        (folder / "worker.pid").unlink(missing_ok=True)  # the worker is gone: a stale pid misleads
        relative = {name: f"{TRIALS_DIR}/{trial.key}/{name}" if name in files else None
                    for name in ("dqn.pt", "metrics.csv")}
        bound_sum_aoi, bound_optimal, bound_method = trial.bound or (None, None, None)
        sum_aoi = result.get("sum_aoi")
        self.connection.execute(
            "INSERT OR REPLACE INTO trials VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, "
            "?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (trial.key, position, self.digest, trial.scenario, trial.scenario_hash, trial.seed,
             trial.preset, json.dumps(trial.hyperparameters), trial.steps,
             None if sum_aoi is None else json.dumps(sum_aoi), bound_sum_aoi, bound_optimal,
             bound_method, result.get("env_steps"), result.get("gradient_steps"),
             result.get("train_seconds"), result.get("seconds_to_bound"),
             result.get("eval_seconds"), result.get("seconds"), relative["dqn.pt"],
             relative["metrics.csv"], attempts, result["status"], result.get("error"),
             result.get("worker_pid"), result.get("started"), result.get("finished")))
        self.connection.commit()

    def count_done(self) -> int:
        return self.connection.execute(
            "SELECT COUNT(*) FROM trials WHERE status = 'done'").fetchone()[0]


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
            self.executor = ProcessPoolExecutor(self.capacity, initializer=_init_worker,
                                                mp_context=multiprocessing.get_context("spawn"))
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

    def __init__(self, store: _Store, trials: list[tuple[int, Trial]], jobs: dict[str, _BoundJob],
                 runner, retries: int, bar):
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
                self._store(trial, {"status": "failed",
                                    "error": f"the bound job of {job.scenario} failed: "
                                             f"{outcome['error']}"}, 0)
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
    return dataclasses.replace(trial, bound=(bound["bound"], bool(bound["bound_optimal"]),
                                             bound["bound_method"]),
                               solver_sum_aoi=bound["solver_sum_aoi"])


def run_sweep(spec: SweepSpec, out_dir, workers: int = 1, ray_address: str | None = None,
              resume: bool = False, progress: bool = True, retries: int = 2) -> SweepResult:
    """Run the trials of `spec` not yet stored as done in `out_dir`, storing each as it ends.

    `workers`: processes of the local pool (ignored with Ray). `ray_address`: "auto" (the running
    cluster), "ray://HOST:PORT" (Ray Client) or "local" (start Ray here); a Ray session the caller
    already initialised is used as it is. Raises SweepError before anything runs for an out
    folder holding another sweep (or any sweep, without `resume`), and SweepInterrupted after
    Ctrl-C, the rows stored until then kept.
    """
    if ray_address is None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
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
    bar = tqdm(total=len(todo), desc=f"sweep {spec.name}", unit="trial", dynamic_ncols=True,
               disable=not progress or None, file=sys.stderr)
    sweep = _Sweep(store, todo, _bound_jobs(spec, trials), runner, retries, bar)
    try:
        sweep.run()
    except KeyboardInterrupt:
        runner.terminate()
        raise SweepInterrupted(f"sweep interrupted: {store.count_done()} of {len(trials)} trials "
                               f"stored in {_db_path(out)}; --resume runs the rest") from None
    except BaseException:
        runner.terminate()
        raise
    else:
        runner.close()
    finally:
        bar.close()
        store.close()
    return SweepResult(done=sweep.done, failed=sweep.failed, skipped=len(trials) - len(todo),
                       seconds=time.perf_counter() - started, db=_db_path(out))


def read_results(out_dir) -> list[dict]:
    """One dict per stored trial (done or failed), in the spec's trial order."""
    out = Path(out_dir).resolve()
    connection = _connect_existing(out)
    try:
        rows = connection.execute("SELECT * FROM trials ORDER BY position").fetchall()
    finally:
        connection.close()
    results = []
    for row in rows:
        record = dict(row)
        record["hyperparameters"] = json.loads(record["hyperparameters"])
        record["sum_aoi"] = json.loads(record["sum_aoi"]) if record["sum_aoi"] else {}
        record["bound_optimal"] = (None if record["bound_optimal"] is None
                                   else bool(record["bound_optimal"]))
        for name in ("checkpoint", "metrics"):
            if record[name] is not None:
                record[name] = str(out / record[name])
        results.append(record)
    return results


def read_bounds(out_dir) -> list[dict]:
    """One dict per stored bound job: scenario, bound, bound_optimal, bound_method,
    solver_sum_aoi, seconds, attempts, status, error, worker_pid, started, finished."""
    connection = _connect_existing(out_dir)
    try:
        rows = connection.execute("SELECT * FROM bounds").fetchall()
    finally:
        connection.close()
    return [{**dict(row), "solver_sum_aoi": json.loads(row["solver_sum_aoi"] or "{}")}
            for row in rows]


def _sweep_row(out_dir) -> dict:
    connection = _connect_existing(out_dir)
    try:
        return dict(connection.execute("SELECT * FROM sweep").fetchone())
    finally:
        connection.close()


def _g(value: float | None) -> str:
    return "-" if value is None else f"{value:.6g}"


def _hyperparameters_text(row: dict) -> str:
    return " ".join(f"{k}={v}" for k, v in row["hyperparameters"].items()) or "-"


def _policies_of(rows: list[dict]) -> list[str]:
    seen = {p for row in rows for p in row["sum_aoi"]}
    return [p for p in POLICY_NAMES if p in seen]


def markdown_table(header: list[str], rows: list[list]) -> list[str]:
    """The lines of a markdown table; each cell is str()-ed, its | escaped."""
    def line(cells: list) -> str:
        return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"
    return [line(header), "|" + "---|" * len(header), *map(line, rows)]


def report(out_dir) -> str:
    """The stored trials as a markdown table; writes out_dir/report-FAMILY.png, G per policy
    against the scenario, one plot per scenario family (paper-4-tau10..: G against tau)."""
    out = Path(out_dir)
    sweep = _sweep_row(out)
    rows = read_results(out)
    policies = _policies_of(rows)
    done = sum(row["status"] == "done" for row in rows)
    lines = [f"# Sweep {sweep['name']}", "",
             f"spec {sweep['spec_hash'][:16]}: {len(rows)} of {sweep['trials']} trials stored, "
             f"{done} done, {len(rows) - done} failed ({_db_path(out)})", ""]
    header = (["trial", "scenario", "seed", "preset", "hyperparameters"]
              + [f"G {p}" for p in policies] + ["bound", "env steps", "seconds", "attempts",
                                                "status"])
    cells = []
    for row in rows:
        bound = "-" if row["bound"] is None else (
            f"{row['bound']:.6g} ({row['bound_method']}"
            f"{', optimal' if row['bound_optimal'] and row['bound_method'] != 'exact' else ''})")
        status = row["status"] if row["error"] is None else f"{row['status']}: {row['error']}"
        cells.append([row["key"], row["scenario"], row["seed"], row["preset"] or "-",
                      _hyperparameters_text(row)]
                     + [_g(row["sum_aoi"].get(p)) for p in policies]
                     + [bound, "-" if row["env_steps"] is None else row["env_steps"],
                        "-" if row["seconds"] is None else f"{row['seconds']:.1f}",
                        row["attempts"], status])
    lines += markdown_table(header, cells)
    plots = _plot(out, [row for row in rows if row["status"] == "done"], policies)
    if plots:
        lines += ["", "Plots: " + ", ".join(str(p) for p in plots)]
    return "\n".join(lines) + "\n"


def _family(name: str) -> tuple[str, str | None, int | None]:
    """(family, axis, value): paper-4-tau10 is (paper-4, tau, 10); a name without a trailing
    number is in the family "scenarios", without an axis."""
    match = _FAMILY.fullmatch(name)
    if match is None:
        return "scenarios", None, None
    return match["family"], match["axis"], int(match["value"])


def _plot(out: Path, rows: list[dict], policies: list[str]) -> list[Path]:
    from matplotlib.figure import Figure
    families: dict[str, list[dict]] = defaultdict(list)
    for row in rows:
        families[_family(row["scenario"])[0]].append(row)
    paths = []
    for family, members in families.items():
        axis = _family(members[0]["scenario"])[1]
        names = list(dict.fromkeys(row["scenario"] for row in members))

        def x_of(row: dict) -> float:
            return _family(row["scenario"])[2] if axis is not None else names.index(row["scenario"])

        series: dict[str, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
        for row in members:
            for policy in policies:
                value = row["sum_aoi"].get(policy)
                if value is None:
                    continue
                label = policy
                if policy == "dqn":
                    label = " ".join(["dqn", row["preset"], _hyperparameters_text(row)]
                                     ).removesuffix(" -")
                series[label][x_of(row)].append(value)
            if row["bound"] is not None:
                series["bound"][x_of(row)] = [row["bound"]]
        figure = Figure(figsize=(7.0, 4.5), layout="constrained")
        ax = figure.add_subplot()
        for label, points in series.items():
            xs = sorted(points)
            means = [statistics.fmean(points[x]) for x in xs]
            style = {"linestyle": "--", "color": "black"} if label == "bound" else {}
            ax.plot(xs, means, marker="o", label=label, **style)
            if any(len(points[x]) > 1 for x in xs):  # the spread over seeds
                ax.fill_between(xs, [min(points[x]) for x in xs], [max(points[x]) for x in xs],
                                alpha=0.2)
        if axis is None:
            ax.set_xticks(range(len(names)), names, rotation=30, ha="right")
        ax.set_xlabel(axis or "scenario")
        ax.set_ylabel("sum-AoI G (mean over seeds)")
        ax.set_title(f"{family}: G per policy" + (f" against {axis}" if axis else ""))
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
        path = out / f"report-{family}.png"
        figure.savefig(path, dpi=110)
        paths.append(path)
    return paths


def default_workers() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def cmd_sweep(args) -> int:
    """`planner sweep` from parsed arguments: 0 when every trial is done, 1 naming the failed
    ones, 130 after Ctrl-C."""
    if args.report is not None:
        print(report(args.report), end="")
        return 0
    if args.spec is None:
        raise SweepError("a sweep spec is needed: planner sweep SPEC.yaml (or --report DIR)")
    if args.ray is not None and args.workers is not None:
        raise SweepError("--workers sizes the local pool; with --ray the cluster's CPUs decide")
    spec = load_spec(args.spec)
    out = Path(args.out) if args.out is not None else SWEEPS_DIR / spec.name
    try:
        workers = args.workers if args.workers is not None else default_workers()
        result = run_sweep(spec, out, workers=workers,
                           ray_address=args.ray, resume=args.resume, progress=True)
    except SweepInterrupted as exc:
        print(f"planner: {exc}", file=sys.stderr)
        return 130
    print(f"{result.db}: {result.done} trials done, {result.failed} failed, {result.skipped} "
          f"stored before, in {result.seconds:.1f} s; `planner sweep --report {out}` prints the "
          "table")
    if result.failed:
        for row in read_results(out):
            if row["status"] != "done":
                print(f"planner: trial {row['key']} ({row['scenario']}, seed {row['seed']}) "
                      f"failed: {row['error']}", file=sys.stderr)
        return 1
    return 0
