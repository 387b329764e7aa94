"""`planner train`: a DQN run on the batched twin, with greedy evaluation, checkpoints and metrics.

`train(...)` does the work and returns a `TrainResult`; `add_train_arguments` and `cmd_train` are
the command-line face the CLI wires in. A run writes into its folder (`runs/` by default):

- `dqn.pt` + `dqn.json`: the greedy policy with the best G seen so far (what `--policy dqn:PATH`
  and the shipped models use);
- `resume.pt` + `resume.json`: everything needed to go on (networks, optimiser, replay memory,
  random generator, counters), written every `checkpoint_interval` steps, at the end, and on Ctrl-C;
- `metrics.csv`: one row per greedy evaluation.

`--resume` continues from `resume.pt`: the step count, the networks and the replay memory go on
where they stopped; the episodes that were in flight restart from s(1).
"""

from __future__ import annotations

import contextlib
import csv
import math
import signal
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from planner.learning.checkpoint import (
    SHIPPED_DIR,
    CheckpointError,
    check_scenario,
    copy_checkpoint,
    load_checkpoint,
    load_metadata,
    save_checkpoint,
)
from planner.learning.dqn import DQNConfig, Learner, demonstration, greedy_episode
from planner.learning.presets import preset_config
from planner.learning.train_args import add_train_arguments  # noqa: F401 (cmd_train's parser, for tests)
from twin.batched import BatchedAoIEnv
from twin.model import Model
from twin.scenario import Scenario, load_scenario

RUNS_DIR = Path("runs")
METRICS_FIELDS = (
    "env_steps",
    "gradient_steps",
    "wall_s",
    "epsilon",
    "loss",
    "sum_aoi",
    "best_sum_aoi",
    "bound",
    "env_steps_per_s",
    "gradient_steps_per_s",
    "lower_bound",
)
# Two G values closer than this (relative) are the same sum of lambda-weighted integers.
SAME_G_RTOL = 1e-9
EXACT_BOUND_TIME_LIMIT_S = 5.0
# States the lower-bound search expands when the best known plan is not proven optimal: seconds.
LOWER_BOUND_STATES = 20_000
# `--init general`: gradient steps of distillation at most (as the demo preset's pre-training),
# stopping once the per-field network plays the general model's plan.
INIT_PRETRAIN_STEPS = 16_000
# The distillation's Adam step size: its losses are over a fixed set of at most tau states, all of
# them in every step, so a larger step than the TD learner's 3e-3 is stable and needs 3-5x fewer
# steps to play the plan (paper-4-tau100: 420-560 against 2100-3430, seeds 0-2).
INIT_PRETRAIN_LEARNING_RATE = 3e-2
# Greedy episodes (milliseconds: a small MLP over tau slots) between checks that it plays the plan
# or better; one is also played at any step where every demonstrated action is the greedy one.
INIT_PRETRAIN_CHECK_STEPS = 50
# Distillation steps at most when a training episode's better plan replaces the demonstration
# (self-imitation): the network already plays a plan a few actions away from it.
INIT_IMITATE_STEPS = 2_000


@dataclass(frozen=True)
class TrainResult:
    """What a training run achieved: its best greedy G and where its files are."""

    out_dir: Path
    checkpoint: Path  # dqn.pt: the best greedy policy
    sum_aoi: float  # its G
    bound: float | None  # best known G (exact optimum or beam search)
    bound_optimal: bool
    lower_bound: float | None  # certified: no plan has a smaller G
    env_steps: int
    gradient_steps: int
    train_seconds: float  # wall time in the training loop, over all resumed parts
    seconds_to_bound: float | None  # wall time when the greedy G first reached the bound
    env_steps_per_s: float
    gradient_steps_per_s: float
    interrupted: bool


def best_known_bound(
    model: Model, time_limit_s: float = EXACT_BOUND_TIME_LIMIT_S
) -> tuple[float | None, bool]:
    """(G, proven optimal): the exact optimum if found in time, else the beam search's G."""
    from planner.search.solver import solve_best_known

    solution = solve_best_known(model, time_limit_s)
    return solution.sum_aoi, solution.optimal


def certified_bound(model: Model, bound: tuple[float | None, bool], relaxations: bool = True) -> float | None:
    """A certified lower bound on G: the best known G itself where proven optimal, else
    `certified_lower_bound` pruned by it, with a budget of LOWER_BOUND_STATES states; `relaxations`
    False: the rank relaxation only (instant, weak; the dual tables cost minutes at tau = 100)."""
    g, optimal = bound
    if g is None or optimal:
        return g
    from planner.search.lower_bound import certified_lower_bound

    found = certified_lower_bound(
        model,
        upper_bound=g,
        state_budget=LOWER_BOUND_STATES,
        wide_relaxation=False,
        relaxations=relaxations,
    )
    return found.value


def demo_plan(model: Model, source: str) -> tuple[list[int], float]:
    """The demonstration's actions and G: "auto" (solve_auto's plan in its deterministic budget) or
    a plan JSON: a list of [move, node] pairs or of action integers, an object with "actions", or
    objects by scenario name (benchmarks/results/best_plans.json), each holding such a list."""
    if source == "auto":
        from planner.search.auto import solve_auto_fixed

        solution = solve_auto_fixed(model)
        return list(solution.actions), solution.sum_aoi
    from planner.policies.simulate import ActionsFileError, parse_actions, read_json_file

    path = Path(source)
    data = read_json_file(path, f"--demo {path}")
    name = model.scenario.name
    if isinstance(data, dict) and name in data:
        data = data[name]
    if isinstance(data, dict) and "actions" in data:
        data = data["actions"]
    if isinstance(data, dict):
        raise ActionsFileError(f"--demo {path}: no plan for {name} (expected 'actions' or a key {name!r})")
    where = f"--demo {path}"
    if isinstance(data, list) and all(isinstance(a, int) and not isinstance(a, bool) for a in data):
        bad = [a for a in data if not 0 <= a < model.num_actions]
        if bad:
            raise ActionsFileError(f"{where}: action {bad[0]} is not in 0..{model.num_actions - 1}")
        actions = list(data)  # action integers (best_plans.json's "actions")
    else:
        actions = parse_actions(model, data, where)
    actions = model.complete(actions)
    return actions, model.sum_aoi(actions)


@dataclass(frozen=True)
class InitPlan:
    """What `--init general` distils into the per-field network: the general planner's plan, as
    `--policy general` flies it (its beam of `DEFAULT_GENERAL_BEAM` states per slot, then
    `DEFAULT_GENERAL_POLISH` states of local search)."""

    spec: str  # "general" or "general:PATH"
    model_path: str
    actions: list[int]
    sum_aoi: float
    seconds: float  # loading the model and playing it


def general_init_plan(model: Model, spec: str) -> InitPlan:
    """The general planner's (`spec`: "general" or "general:PATH") plan on `model`'s field, as
    `--policy general` flies it (never worse than the network's greedy rollout); a one-line
    CheckpointError where the model is missing or of another encoding version."""
    started = time.perf_counter()  # the import too: a run from scratch never pays it
    from planner import learning
    from planner.learning.general import make_general_policy
    from planner.policies.base import run_episode

    policy = make_general_policy(spec, learning.DEFAULT_GENERAL_BEAM, learning.DEFAULT_GENERAL_POLISH)
    sum_aoi, actions = run_episode(model, policy)
    return InitPlan(spec, policy.metadata["path"], list(actions), sum_aoi, time.perf_counter() - started)


def same_g(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=SAME_G_RTOL, abs_tol=SAME_G_RTOL)


def epsilon_at(config: DQNConfig, env_steps: int, random_start: bool = True) -> float:
    """Exploration probability: 1 before learning starts (without `random_start`: the network is
    not random, `--init general`'s distilled one, so epsilon_start), then a linear decay to
    epsilon_end."""
    if env_steps < config.learning_starts:
        return 1.0 if random_start else config.epsilon_start
    duration = config.exploration_fraction * config.total_steps
    if duration <= 0:
        return config.epsilon_end
    progress = min(1.0, (env_steps - config.learning_starts) / duration)
    return (1.0 - progress) * config.epsilon_start + progress * config.epsilon_end


def default_out_dir(scenario: Scenario, preset: str, seed: int, resume: bool) -> Path:
    """runs/SCENARIO__dqn-PRESET__SEED__TIME; with resume, the newest such folder."""
    stem = f"{scenario.name}__dqn-{preset}__{seed}"
    if resume:
        runs = sorted(RUNS_DIR.glob(f"{stem}__*"))
        if not runs:
            raise CheckpointError(f"nothing to resume: no run folder {RUNS_DIR / stem}__*; pass --out DIR")
        return runs[-1]
    return RUNS_DIR / f"{stem}__{time.strftime('%Y%m%d-%H%M%S')}"


class _Run:
    """The mutable state of one training run, with its files."""

    def __init__(
        self,
        model: Model,
        config: DQNConfig,
        preset: str,
        seed: int,
        out_dir: Path,
        bound: tuple[float | None, bool],
        relaxations: bool = True,
        certify: bool = True,
    ):
        self.model, self.config, self.preset, self.seed = model, config, preset, seed
        self.out_dir = out_dir
        self.bound, self.bound_optimal = bound
        self.lower_bound = certified_bound(model, bound, relaxations) if certify else None
        self.learner = Learner(model, config, seed)
        self.demo_sum_aoi: float | None = None
        self.checked_sum_aoi = math.nan  # the greedy G of plays()' last check
        # --init general: set by distil(), read back by restore()
        self.init: dict | None = None
        if config.demo:
            actions, self.demo_sum_aoi = demo_plan(model, config.demo)
            self.learner.demo = demonstration(model, actions, config, self.learner.device)
        self.env_steps = 0
        self.train_seconds = 0.0
        self.seconds_to_bound: float | None = None
        self.best_sum_aoi = math.inf
        self.best_weights = None
        self.best_steps = 0
        self.last_loss = math.nan

    def metadata(self, steps: int, sum_aoi: float) -> dict:
        s = self.model.scenario
        return {
            "scenario": s.name,
            "scenario_hash": s.content_hash(),
            "scenario_yaml": s.to_yaml(),
            "preset": self.preset,
            "seed": self.seed,
            "config": self.config.to_json(),
            "num_actions": self.model.num_actions,
            "env_steps": steps,
            "gradient_steps": self.learner.gradient_steps,
            "sum_aoi": sum_aoi,
            "bound": self.bound,
            "bound_optimal": self.bound_optimal,
            "lower_bound": self.lower_bound,
            "demo_sum_aoi": self.demo_sum_aoi,
            "init": self.init,
            "train_seconds": self.train_seconds,
            "seconds_to_bound": self.seconds_to_bound,
        }

    def save(self) -> None:
        if self.best_weights is not None:
            save_checkpoint(
                self.out_dir / "dqn.pt", self.best_weights, self.metadata(self.best_steps, self.best_sum_aoi)
            )
        state = {
            "learner": self.learner.state_dict(),
            "env_steps": self.env_steps,
            "best_steps": self.best_steps,
        }
        if self.best_weights is not None:
            state["best_weights"] = self.best_weights
        save_checkpoint(
            self.out_dir / "resume.pt",
            state,
            {**self.metadata(self.env_steps, self.best_sum_aoi), "best_sum_aoi": self.best_sum_aoi},
        )

    def restore(self) -> None:
        path = self.out_dir / "resume.pt"
        state, metadata = load_checkpoint(path)
        check_scenario(metadata, self.model.scenario, path)
        try:
            self.learner.load_state_dict(state["learner"])
        except (KeyError, RuntimeError, ValueError) as exc:
            reason = str(exc).strip().splitlines()[0]
            raise CheckpointError(f"{path}: does not fit this run's hyperparameters ({reason})") from None
        self.env_steps = int(state["env_steps"])
        self.best_steps = int(state["best_steps"])
        self.best_weights = state.get("best_weights")
        self.best_sum_aoi = float(metadata["best_sum_aoi"])
        self.train_seconds = float(metadata["train_seconds"])
        self.seconds_to_bound = metadata["seconds_to_bound"]
        self.init = metadata.get("init")
        if self.init is not None and "demo_actions" in self.init:
            self.learner.demo = demonstration(
                self.model, self.init["demo_actions"], self.config, self.learner.device
            )

    def evaluate(self) -> float:
        """The greedy G now; keeps the best weights."""
        sum_aoi, _ = greedy_episode(self.learner.online, self.model)
        if sum_aoi < self.best_sum_aoi and not same_g(sum_aoi, self.best_sum_aoi):
            self.best_sum_aoi = sum_aoi
            self.best_weights = {
                k: v.detach().cpu().clone() for k, v in self.learner.online.state_dict().items()
            }
            self.best_steps = self.env_steps
        if (
            self.seconds_to_bound is None
            and self.bound is not None
            and (same_g(sum_aoi, self.bound) or sum_aoi < self.bound)
        ):
            self.seconds_to_bound = self.train_seconds
        return sum_aoi

    def plays(self, plan_sum_aoi: float | None) -> bool:
        """The greedy policy's G is the plan's (or better): pre-training on it may stop."""
        if plan_sum_aoi is None:
            return False
        sum_aoi, _ = greedy_episode(self.learner.online, self.model)
        self.checked_sum_aoi = sum_aoi
        return sum_aoi <= plan_sum_aoi or same_g(sum_aoi, plan_sum_aoi)

    def distil(self, plan: InitPlan) -> None:
        """`--init general`: pre-train the network on the general model's plan as a demonstration
        (its exact cost-to-go and the margin toward its actions) until the greedy network plays it.
        The demonstration stays in every gradient step (DQfD), and a training episode that beats it
        replaces it (`imitate`): dropped, the TD updates on the first off-plan transitions leave
        the plan within 25-125 gradient steps (generated seed 5: G 307 -> 910-945) and the run
        starts over as from scratch."""
        started = time.perf_counter()
        steps = self._pretrain_on(plan.actions, plan.sum_aoi, INIT_PRETRAIN_STEPS)
        seconds = time.perf_counter() - started
        self.init = {
            "init": plan.spec,
            "model": plan.model_path,
            "general_sum_aoi": plan.sum_aoi,
            "pretrain_steps": steps,
            "pretrain_learning_rate": INIT_PRETRAIN_LEARNING_RATE,
            "distilled_sum_aoi": self.checked_sum_aoi if steps < INIT_PRETRAIN_STEPS else None,
            "general_seconds": plan.seconds,  # loading the general model and playing its plan
            "pretrain_seconds": seconds,
            "seconds": plan.seconds + seconds,
            # the demonstration now, and each one it has been: [env steps, its G, distillation steps]
            "demo_actions": list(plan.actions),
            "demonstrations": [[0, plan.sum_aoi, steps]],
        }

    def _pretrain_on(self, actions: list[int], sum_aoi: float, steps: int) -> int:
        """Make `actions` the demonstration and distil it until the greedy network plays it."""
        learner = self.learner
        learner.demo = demonstration(self.model, actions, self.config, learner.device)
        return learner.pretrain(
            lambda: self.plays(sum_aoi),
            steps,
            check_steps=INIT_PRETRAIN_CHECK_STEPS,
            learning_rate=INIT_PRETRAIN_LEARNING_RATE,
            check_on_agreement=True,
        )

    def imitate(self, actions: list[int]) -> bool:
        """Self-imitation (Oh et al. 2018) on `--init general`'s demonstration: a training
        episode's plan that beats the demonstration (G in the scalar twin) replaces it and is
        distilled; False where it does not beat it."""
        assert self.init is not None
        actions = self.model.complete(actions)
        sum_aoi = self.model.sum_aoi(actions)
        current = self.init["demonstrations"][-1][1]
        if sum_aoi >= current or same_g(sum_aoi, current):
            return False
        steps = self._pretrain_on(actions, sum_aoi, INIT_IMITATE_STEPS)
        self.init["demo_actions"] = list(actions)
        self.init["demonstrations"].append([self.env_steps, sum_aoi, steps])
        return True

    def at_optimum(self) -> bool:
        return self.config.stop_at_optimum and self.bound_optimal and same_g(self.best_sum_aoi, self.bound)


def resolve_config(
    preset: str, scenario: Scenario, steps: int | None, config: DQNConfig | None = None
) -> DQNConfig:
    """The preset's hyperparameters for `scenario` (or `config`), with `steps` if given."""
    if config is None:
        config = preset_config(preset, scenario)
    if steps is not None:
        config = replace(config, total_steps=steps)
    return config


def resumed_config(out: Path, preset: str, steps: int | None) -> tuple[DQNConfig, tuple]:
    """The hyperparameters and bound a run in `out` was started with (`steps` replacing its total)."""
    path = out / "resume.pt"
    if not path.exists():
        raise CheckpointError(f"nothing to resume in {out}: no resume.pt")
    metadata = load_metadata(path)
    if metadata.get("preset") != preset:
        raise CheckpointError(
            f"{path}: the run was started with --preset {metadata.get('preset')}, "
            f"not {preset}; resume it with --preset {metadata.get('preset')}"
        )
    config = DQNConfig.from_json(metadata["config"])
    if steps is not None:
        config = replace(config, total_steps=steps)
    return config, (metadata.get("bound"), bool(metadata.get("bound_optimal")))


def train(
    scenario: str | Scenario,
    preset: str = "default",
    steps: int | None = None,
    seed: int = 0,
    out_dir: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
    *,
    config: DQNConfig | None = None,
    bound: tuple[float | None, bool] | None = None,
    rrd: str | Path | None = None,
    spawn: bool = False,
    relaxations: bool = True,
    demo: str | None = None,
    certify: bool = True,
    init: str | None = None,
) -> TrainResult:
    """Train a DQN on `scenario` for `steps` environment steps in all (default: the preset's).

    `config` replaces the preset's hyperparameters; `bound` is the best known (G, proven optimal),
    computed with the solver when None. With `resume`, the run in `out_dir` goes on from its last
    resumable checkpoint, with the hyperparameters it was started with. `rrd` (or `spawn`) records
    the loss, the greedy G and epsilon of every evaluation on a rerun `step` timeline. `demo`
    ("auto" or a plan JSON) replaces the hyperparameters' demonstration (DQNConfig.demo). Without
    `certify` the run records no certified lower bound (a sweep's trials: it can cost more than a
    short run's training, paper-3-e8 46 s, and the figures certify each instance once).
    `relaxations` False: the certified lower bound of the run from the rank relaxation only.
    `init` ("general" or "general:PATH") first distils the general model's plan on this field into
    the network (`_Run.distil`); a resumed run has done so already and ignores it.
    """
    scenario = load_scenario(scenario)
    model = Model(scenario)
    out = Path(out_dir) if out_dir is not None else default_out_dir(scenario, preset, seed, resume)
    if resume:
        saved_config, saved_bound = resumed_config(out, preset, steps)
        config = resolve_config(preset, scenario, steps, config) if config else saved_config
        bound = bound or saved_bound
    else:
        config = resolve_config(preset, scenario, steps, config)
    if demo is not None:
        config = replace(config, demo=demo)
    torch.set_num_threads(config.torch_threads)
    init_plan = None
    if init is not None and not resume:
        if config.demo:
            raise CheckpointError(
                "--init general and a demonstration (--demo, --preset demo) both pre-train the network; "
                "pick one"
            )
        init_plan = general_init_plan(model, init)  # before the bound: a missing model fails at once
    run = _Run(model, config, preset, seed, out, bound or best_known_bound(model), relaxations, certify)
    if resume:
        run.restore()
    elif run.learner.demo is not None:
        run.learner.pretrain(lambda: run.plays(run.demo_sum_aoi))
    elif init_plan is not None:
        if progress:
            print(
                f"--init {init}: distilling the general model's plan (G = {init_plan.sum_aoi:.6g}) into "
                f"the per-field network",
                flush=True,
            )
        run.distil(init_plan)
    out.mkdir(parents=True, exist_ok=True)
    recorder = None
    if rrd is not None or spawn:
        from planner.recording.recorder import Recorder

        recorder = Recorder(
            model,
            path=rrd,
            spawn=spawn,
            kind="training",
            policy=f"dqn ({preset})",
            checkpoint=str(out / "dqn.pt"),
        )
    try:
        with _interrupt_flag() as interrupt:
            _loop(run, progress, interrupt, recorder)
            run.save()
    finally:
        if recorder is not None:
            recorder.close()
    seconds = max(run.train_seconds, 1e-9)
    return TrainResult(
        out_dir=out,
        checkpoint=out / "dqn.pt",
        sum_aoi=run.best_sum_aoi,
        bound=run.bound,
        bound_optimal=run.bound_optimal,
        lower_bound=run.lower_bound,
        env_steps=run.env_steps,
        gradient_steps=run.learner.gradient_steps,
        train_seconds=run.train_seconds,
        seconds_to_bound=run.seconds_to_bound,
        env_steps_per_s=run.env_steps / seconds,
        gradient_steps_per_s=run.learner.gradient_steps / seconds,
        interrupted=interrupt.is_set(),
    )


@contextlib.contextmanager
def _interrupt_flag():
    """A first Ctrl-C sets the flag (the loop stops after its iteration); a second one raises."""
    flag = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum, frame):
        if flag.is_set():
            raise KeyboardInterrupt
        flag.set()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


def _loop(run: _Run, progress: bool, interrupt: threading.Event, recorder=None) -> None:
    """Collect from the batched twin, learn, evaluate: to total_steps, a proven optimum or Ctrl-C."""
    config, learner, model = run.config, run.learner, run.model
    env = BatchedAoIEnv(model.scenario, config.num_envs)
    device = learner.device
    obs_np, mask_np = env.reset()
    obs = torch.from_numpy(obs_np).to(device, copy=True)
    mask = torch.from_numpy(mask_np).to(device, copy=True)
    metrics_path = run.out_dir / "metrics.csv"
    new_metrics = not metrics_path.exists()
    next_eval = run.env_steps + config.eval_interval
    next_checkpoint = run.env_steps + config.checkpoint_interval

    from tqdm import tqdm

    bar = tqdm(
        total=config.total_steps,
        initial=run.env_steps,
        unit="step",
        dynamic_ncols=True,
        desc=f"train {model.scenario.name}",
        disable=not progress or None,
        leave=False,
    )
    with open(metrics_path, "a", newline="") as metrics_file:
        metrics = csv.writer(metrics_file)
        if new_metrics:
            metrics.writerow(METRICS_FIELDS)
        started = time.perf_counter() - run.train_seconds
        if run.env_steps == 0 and run.init is not None:
            # the distilled policy is a candidate, and the start of the steps-to-G curve (its
            # wall_s: this evaluation's; the distillation's own seconds are in the metadata's init)
            sum_aoi = run.evaluate()
            run.train_seconds = time.perf_counter() - started
            _write_metrics(metrics, run, epsilon_at(config, 0, random_start=False), sum_aoi)
            metrics_file.flush()
        elif run.env_steps == 0 and learner.demo is not None:
            # the pre-trained policy is a candidate: the first TD updates on its own episodes can
            # leave the plan before the first evaluation (paper-4-tau40: 149.67, then 431.67)
            run.evaluate()
        episodes = _Episodes(config.num_envs) if run.init is not None and learner.demo is not None else None
        while run.env_steps < config.total_steps and not run.at_optimum() and not interrupt.is_set():
            epsilon = epsilon_at(config, run.env_steps, random_start=run.init is None)
            actions, explored = learner.act(obs, mask, epsilon)
            actions_np = actions.cpu().numpy()
            next_obs_np, reward_np, terminated_np, next_mask_np = env.step(actions_np)
            if episodes is not None:
                better = episodes.step(
                    actions_np, reward_np, terminated_np, run.init["demonstrations"][-1][1]
                )
                if better is not None and run.imitate(better):
                    run.train_seconds = time.perf_counter() - started
                    _write_metrics(metrics, run, epsilon, run.evaluate())
                    metrics_file.flush()
            # copies: the env reuses its buffers, the n-step window keeps steps
            next_obs = torch.from_numpy(next_obs_np).to(device, copy=True)
            next_mask = torch.from_numpy(next_mask_np).to(device, copy=True)
            costs = torch.from_numpy(-reward_np / learner.cost_unit).to(device, torch.float32)
            dones = torch.from_numpy(terminated_np).to(device, torch.float32)
            learner.observe(obs, actions, explored, costs, next_obs, next_mask, dones)
            obs, mask = next_obs, next_mask
            run.env_steps += config.num_envs
            bar.update(config.num_envs)

            if run.env_steps >= config.learning_starts:
                due = (run.env_steps - config.learning_starts) // config.env_steps_per_gradient_step
                while learner.gradient_steps < due:
                    run.last_loss = learner.update()

            if run.env_steps >= next_eval or run.env_steps >= config.total_steps:
                next_eval = run.env_steps + config.eval_interval
                run.train_seconds = time.perf_counter() - started
                sum_aoi = run.evaluate()
                _write_metrics(metrics, run, epsilon, sum_aoi)
                metrics_file.flush()
                if recorder is not None:
                    loss = float(run.last_loss)
                    recorder.log_train(
                        run.env_steps,
                        loss=None if math.isnan(loss) else loss,
                        greedy_sum_aoi=sum_aoi,
                        epsilon=epsilon,
                        best_known_sum_aoi=run.bound,
                        lower_bound_sum_aoi=run.lower_bound,
                    )
                bar.set_postfix_str(
                    f"G={sum_aoi:.6g} best={run.best_sum_aoi:.6g} best known={_bound_text(run)} "
                    f"lower bound={_lower_text(run)} eps={epsilon:.2f}",
                    refresh=False,
                )
            if run.env_steps >= next_checkpoint:
                next_checkpoint = run.env_steps + config.checkpoint_interval
                run.train_seconds = time.perf_counter() - started
                run.save()
        run.train_seconds = time.perf_counter() - started
    bar.close()


class _Episodes:
    """The actions and G (the sum of slot costs, tail included) of each batched env's episode."""

    def __init__(self, num_envs: int):
        self.actions: list[list[int]] = [[] for _ in range(num_envs)]
        self.costs = np.zeros(num_envs)

    def step(
        self, actions: np.ndarray, reward: np.ndarray, terminated: np.ndarray, below: float
    ) -> list | None:
        """Record one batched step; the actions of the cheapest episode that ended in it with a G
        below `below` (1e-9 relative), if any."""
        self.costs -= reward
        best = None
        for env, action in enumerate(actions.tolist()):
            self.actions[env].append(action)
        for env in np.flatnonzero(terminated).tolist():
            cost = float(self.costs[env])
            if cost < below * (1 - SAME_G_RTOL) and (best is None or cost < best[0]):
                best = (cost, self.actions[env])
            self.actions[env], self.costs[env] = [], 0.0
        return None if best is None else best[1]


def _write_metrics(metrics, run: _Run, epsilon: float, sum_aoi: float) -> None:
    """One row of metrics.csv: the greedy evaluation just made."""
    seconds = max(run.train_seconds, 1e-9)
    metrics.writerow(
        [
            run.env_steps,
            run.learner.gradient_steps,
            f"{run.train_seconds:.3f}",
            f"{epsilon:.4f}",
            f"{float(run.last_loss):.6g}",
            sum_aoi,
            run.best_sum_aoi,
            run.bound,
            f"{run.env_steps / seconds:.1f}",
            f"{run.learner.gradient_steps / seconds:.1f}",
            run.lower_bound,
        ]
    )


def _lower_text(run: _Run) -> str:
    return "?" if run.lower_bound is None else f"{run.lower_bound:.6g}"


def _bound_text(run: _Run) -> str:
    if run.bound is None:
        return "?"
    return f"{run.bound:.6g}{'' if run.bound_optimal else ' (beam)'}"


def cmd_train(args) -> int:
    """Run `train` from parsed arguments and print where the policy is; 130 after Ctrl-C."""
    if args.steps is not None and args.steps < 1:
        raise CheckpointError("--steps must be at least 1")
    if getattr(args, "general", False):
        if getattr(args, "init", None) is not None:
            raise CheckpointError(
                "--init general starts a per-field run (planner train SCENARIO --init general); "
                "drop --general"
            )
        from planner.learning.general_train import cmd_train_general

        return cmd_train_general(args)
    if args.scenario is None:
        raise CheckpointError("planner train: a SCENARIO to train on is required (or --general)")
    result = train(
        args.scenario,
        preset=args.preset,
        steps=args.steps,
        seed=args.seed,
        out_dir=args.out,
        resume=args.resume,
        progress=True,
        rrd=getattr(args, "rrd", None),
        spawn=getattr(args, "spawn", False),
        demo=getattr(args, "demo", None),
        init=getattr(args, "init", None),
    )
    bound = (
        "unknown"
        if result.bound is None
        else (f"{result.bound:.6g} ({'optimal' if result.bound_optimal else 'beam search'})")
    )
    greedy = (
        "no greedy evaluation yet"
        if math.isinf(result.sum_aoi)
        else f"greedy sum-AoI G = {result.sum_aoi:.6g}"
    )
    print(
        f"{result.out_dir}: {greedy} (best known {bound}) after {result.env_steps} steps, "
        f"{result.gradient_steps} gradient steps, {result.train_seconds:.1f} s"
    )
    if result.interrupted:
        print(
            f"interrupted: resume with `planner train {args.scenario} --preset {args.preset} "
            f"--seed {args.seed} --out {result.out_dir} --resume`"
        )
        return 130
    print(f"policy: {result.checkpoint} (`planner eval {args.scenario} --policy dqn:{result.checkpoint}`)")
    if args.ship:
        name = load_scenario(args.scenario).name
        print(f"shipped: {copy_checkpoint(result.checkpoint, SHIPPED_DIR / name)}")
    return 0
