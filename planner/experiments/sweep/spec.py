"""Sweep specs: the YAML fields, their checks, and the trials and bound jobs a spec expands to."""

from __future__ import annotations

import dataclasses
import fnmatch
import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from planner.policies.evaluate import DEFAULT_EPISODES
from twin.scenario import PRESETS, FieldChecker, Scenario, ScenarioError, load_scenario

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
_TRAIN_KEYS = ("preset", "steps", "steps_per_slot", "grid", "relaxations")
# Grid values outside these ranges would fail (or learn nothing) inside a trial, after the start.
_UNIT_INTERVAL_FIELDS = {"gamma", "epsilon_start", "epsilon_end", "exploration_fraction", "target_tau"}
_NON_NEGATIVE_FIELDS = {"learning_starts", "max_grad_norm", "demo_n_step", "demo_pretrain_steps"}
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
    relaxations: bool = True  # False: each trial's certified lower bound from the rank relaxation only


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
    relaxations: bool = True  # False: the run's certified lower bound from the rank relaxation only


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
                raise self.fail(
                    f"{where}.{key}" if where else str(key),
                    f"one of the known keys {list(allowed)} (unknown key)",
                )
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
    presets, steps, steps_per_slot, grid, relaxations = (), None, None, (), True
    if "train" in data:
        presets, steps, steps_per_slot, grid, relaxations = _train(check, data["train"])
    return SweepSpec(
        name=name,
        scenarios=scenarios,
        seeds=seeds,
        policies=policies,
        episodes=episodes,
        bound=bound,
        presets=presets,
        steps=steps,
        steps_per_slot=steps_per_slot,
        grid=grid,
        source=source,
        relaxations=relaxations,
    )


def _scenarios(check: _Checker, value: Any, base_dir: Path) -> tuple[Scenario, ...]:
    if not isinstance(value, list) or not value:
        raise check.fail("scenarios", "a non-empty list of presets, preset globs or YAML files", value)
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
                raise check.fail(
                    where, "a glob matching preset names (`planner scenarios` lists them)", entry
                )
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


def _train(check: _Checker, value: Any) -> tuple[tuple[str, ...], int | None, int | None, tuple, bool]:
    from planner.learning.presets import TRAINING_PRESETS

    check.keys(value, _TRAIN_KEYS, "train")
    presets = check.names(
        value.get("preset", "default"), "train.preset", tuple(TRAINING_PRESETS), "training preset"
    )
    steps = value.get("steps")
    steps_per_slot = value.get("steps_per_slot")
    if steps is not None and steps_per_slot is not None:
        raise check.fail("train.steps_per_slot", "either train.steps or train.steps_per_slot, not both")
    if steps is not None:
        check.integer(steps, "train.steps", minimum=1)
    if steps_per_slot is not None:
        check.integer(steps_per_slot, "train.steps_per_slot", minimum=1)
    grid = _grid(check, value.get("grid", {}), steps is not None or steps_per_slot is not None)
    relaxations = value.get("relaxations", True)
    if not isinstance(relaxations, bool):
        raise check.fail("train.relaxations", "true or false", relaxations)
    return presets, steps, steps_per_slot, grid, relaxations


def _grid(check: _Checker, value: Any, steps_given: bool) -> tuple[tuple[str, tuple], ...]:
    from planner.learning.dqn import DQNConfig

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
            raise check.fail(where, "no total_steps in the grid next to train.steps or train.steps_per_slot")
        if not isinstance(values, list) or not values:
            raise check.fail(where, "a non-empty list of values", values)
        default = getattr(defaults, name)
        points = tuple(_grid_value(check, f"{where}[{i}]", name, v, default) for i, v in enumerate(values))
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
        if (
            not isinstance(value, list)
            or not value
            or any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in value)
        ):
            raise check.fail(where, "a non-empty list of layer sizes (integers >= 1)", value)
        return list(value)
    if name == "demo":  # "auto" or a plan JSON, read by the trial (relative to where the sweep runs)
        if not isinstance(value, str) or not value:
            raise check.fail(where, "'auto' or the path of a plan JSON", value)
        return value
    if isinstance(default, str):  # a named choice, such as init
        from planner.learning.dqn import INIT_CHOICES

        choices = {"init": INIT_CHOICES}[name]
        if value not in choices:
            raise check.fail(where, f"one of {', '.join(choices)}", value)
        return value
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
    return {
        "scenarios": [s.content_hash() for s in spec.scenarios],
        "seeds": list(spec.seeds),
        "policies": list(spec.policies),
        "episodes": spec.episodes,
        "bound": spec.bound,
        "train": {
            "presets": list(spec.presets),
            "steps": spec.steps,
            "steps_per_slot": spec.steps_per_slot,
            "grid": [[name, list(values)] for name, values in spec.grid],
            # only where off: the hashes of the sweeps stored before this field stay valid
            **({} if spec.relaxations else {"relaxations": False}),
        },
    }


def spec_hash(spec: SweepSpec) -> str:
    """SHA-256 of the canonical JSON of the resolved spec (scenarios by content hash)."""
    return hashlib.sha256(_canonical(_resolved(spec)).encode()).hexdigest()


def expand_trials(spec: SweepSpec) -> list[Trial]:
    """The trials of `spec`: scenario x preset x grid point x seed, in that order."""
    names = [name for name, _ in spec.grid]
    points = [dict(zip(names, values)) for values in itertools.product(*(values for _, values in spec.grid))]
    trials = []
    for scenario in spec.scenarios:
        scenario_hash = scenario.content_hash()
        steps = spec.steps
        if spec.steps_per_slot is not None:
            steps = spec.steps_per_slot * scenario.tau
        for preset in spec.presets or (None,):
            for point in points if preset is not None else [{}]:
                for seed in spec.seeds:
                    content = {
                        "scenario_hash": scenario_hash,
                        "seed": seed,
                        "preset": preset,
                        "hyperparameters": point,
                        "steps": steps,
                        "policies": list(spec.policies),
                        "episodes": spec.episodes,
                        "bound": spec.bound,
                        **({} if spec.relaxations else {"relaxations": False}),
                    }
                    key = hashlib.sha256(_canonical(content).encode()).hexdigest()[:KEY_LENGTH]
                    trials.append(
                        Trial(
                            key=key,
                            scenario=scenario.name,
                            scenario_yaml=scenario.to_yaml(),
                            scenario_hash=scenario_hash,
                            seed=seed,
                            preset=preset,
                            hyperparameters=point,
                            steps=steps,
                            policies=spec.policies,
                            episodes=spec.episodes,
                            bound_mode=spec.bound,
                            relaxations=spec.relaxations,
                        )
                    )
    return trials


def _bound_jobs(spec: SweepSpec, trials: list[Trial]) -> dict[str, _BoundJob]:
    solver_policies = tuple(p for p in spec.policies if p in SOLVER_POLICIES)
    jobs = {}
    for trial in trials:
        if trial.scenario_hash not in jobs:
            jobs[trial.scenario_hash] = _BoundJob(
                trial.scenario, trial.scenario_yaml, trial.scenario_hash, spec.bound, solver_policies
            )
    return jobs
