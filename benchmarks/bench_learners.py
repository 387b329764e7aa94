"""Our DQN against Stable-Baselines3's DQN on the same twin, and against the baselines and the beam.

`--mode sb3` (the default): for each scenario (default `paper-1-y5` and `paper-2`) and seed, every
learner trains for the same budget of environment steps, one run at a time, with the greedy
policy's G evaluated every `--eval-interval` steps in the scalar twin and once more at the end.
Printed per seed and per learner: the wall seconds to first reach the exact optimum, the final
greedy G after the budget (and the best one seen), and the training throughput (environment
steps and gradient steps per second). Per learner, the median time to the optimum counts a seed
that never reaches it as +inf; if that median is +inf it is printed as "not reached in BUDGET
steps (> X s)", X being the median with each unreached seed's whole training time instead (a
lower bound). Then ours against each SB3 learner: the ratio of the medians and the final G.

Times: wall seconds of training only, for every learner alike. Each greedy evaluation is timed
and subtracted (from the time to the optimum, the evaluations before it; from the throughput,
all of them); model construction, the exact optimum's solve and our final checkpoint are not
timed; our run writes no checkpoint inside the budget (SB3 writes none).

Learners:
- `ours`: `planner.learning.train.train` with the `default` preset on the batched twin (masked everywhere),
  run for the whole budget (no stop at the optimum).
- `sb3-default`: `stable_baselines3.DQN("MlpPolicy", env)` with all its defaults, on one
  `gymnasium.make("twin/AoI-v0")` env, raw observations and rewards.
- `sb3-ours`: SB3's DQN with our preset mapped onto its options: net_arch = hidden_sizes,
  learning_rate, batch_size, buffer_size, learning_starts, gamma, n_steps, epsilon
  start/end/fraction, gradient clipping, `num_envs` envs in a DummyVecEnv with
  `num_envs / env_steps_per_gradient_step` gradient steps per vector step, soft target updates
  once per vector step with the tau that mixes as much as ours does over those gradient steps
  (SB3 updates its target between rollouts only), and our observation and cost normalisation as
  gymnasium wrappers. What cannot be mapped: SB3's DQN is not Double DQN, its n-step sums do
  not stop at exploring actions, and it explores a whole vector step at once (one coin for all
  envs) with actions drawn from the first env's feasible set.

SB3's DQN has no action masking. Both SB3 learners play through `FeasibleActionWrapper`: an
infeasible choice is played as the same move scheduling nobody when that is feasible, else as
the first feasible action; their greedy G is measured through the same wrapper.

Needs the `bench` extra (`pip install stable-baselines3`). The machine's load moves wall times:
run it alone and compare learners within one run.

`--mode baselines`: for each scenario, the greedy G of our DQN (default preset, best over the run,
per seed) against the distance-based policy, the random walk (mean over 1000 episodes) and the
best known bound (exact optimum within 5 s, else beam search): how far below each baseline it is,
and its gap to the bound. Default scenarios: every instance of the paper's scenarios 3, 4 and 5.

    python benchmarks/bench_learners.py [--scenarios paper-1-y5,paper-2] [--seeds 5]
        [--steps paper-1-y5=100000,paper-2=200000] [--learners ours,sb3-default,sb3-ours]
    python benchmarks/bench_learners.py --mode baselines [--scenarios ...] [--seeds 1]
        [--steps NAME=N,...]
    python benchmarks/bench_learners.py --mode grad-step [--scenarios paper-2,paper-4-tau100]
        [--preset default] [--grad-steps 4000] [--rounds 8] [--compile]

`--mode grad-step`: gradient steps per second of the learner alone, the old path (before the step
was made cheaper: `tests/dqn_reference.py`, seven replay gathers, zero_grad and backward,
clip_grad_norm_, Adam's step(), a lerp_ per parameter) against the new one (`Learner.update`), in
the same run on the same machine: two learners of the same seed and preset with the same replay
memory (20k random transitions of the scenario's shape), their steps interleaved in `--rounds`
rounds so that the load moves both alike; printed: the median steps/s of each over the rounds
and their ratio. `--compile` adds the new path with `torch.compile` of its loss: the seconds of
its first step (the compilation) and its steps/s after.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import math
import os
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import gymnasium
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import planner.learning.train  # noqa: E402
import twin  # noqa: E402  registers twin/AoI-v0
from planner.learning.presets import preset_config  # noqa: E402
from planner.learning.train import best_known_bound, same_g, train  # noqa: E402
from twin.env import observation_space  # noqa: E402
from twin.model import Model  # noqa: E402
from twin.scenario import PRESETS, ScenarioError, load_scenario  # noqa: E402

DEFAULT_STEPS = {"paper-1-y5": 100_000, "paper-2": 200_000}
LEARNERS = ("ours", "sb3-default", "sb3-ours")


class FeasibleActionWrapper(gymnasium.Wrapper):
    """Plays an infeasible action as (same move, nobody) if feasible, else the first feasible one."""

    def __init__(self, env):
        super().__init__(env)
        self.num_nodes = env.unwrapped.model.num_nodes
        self.mask = None
        self.played: list[int] = []

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.mask = info["action_mask"]
        self.played = []
        return obs, info

    def feasible(self, action: int) -> int:
        if self.mask[action]:
            return action
        move_alone = (action // (self.num_nodes + 1)) * (self.num_nodes + 1)
        return move_alone if self.mask[move_alone] else int(np.flatnonzero(self.mask)[0])

    def step(self, action):
        action = self.feasible(int(action))
        self.played.append(action)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.mask = info["action_mask"]
        return obs, reward, terminated, truncated, info


def make_env(name: str, normalize: bool, cost_unit: float):
    """twin/AoI-v0 behind the feasibility wrapper; with our normalisations if `normalize`."""
    env = FeasibleActionWrapper(gymnasium.make(twin.ENV_ID, scenario=name))
    if normalize:
        model = env.unwrapped.model
        high = np.maximum(observation_space(model).high, 1.0)
        space = gymnasium.spaces.Box(
            observation_space(model).low / high, np.ones_like(high), dtype=np.float32
        )
        env = gymnasium.wrappers.TransformObservation(env, lambda o: (o / high).astype(np.float32), space)
        env = gymnasium.wrappers.TransformReward(env, lambda r: r / cost_unit)
    return env


def sb3_greedy_g(agent, env, model: Model) -> float:
    """G of SB3's greedy policy, one episode through the feasibility wrapper."""
    obs, _ = env.reset()
    terminated = False
    while not terminated:
        action, _ = agent.predict(obs, deterministic=True)
        obs, _, terminated, _, _ = env.step(int(action))
    inner = env
    while not isinstance(inner, FeasibleActionWrapper):
        inner = inner.env
    return model.sum_aoi(model.complete(inner.played))


@dataclass
class Evaluations:
    """The greedy evaluations of one run, timed apart from its training."""

    optimum: float
    eval_s: float = 0.0
    first_s: float | None = None  # training seconds (evaluations excluded) to the first optimum
    first_steps: int | None = None
    final_g: float = math.inf
    best_g: float = math.inf

    def record(self, sum_aoi: float, seconds: float, env_steps: int, elapsed_s: float) -> None:
        """One evaluation of G: `seconds` long, begun `elapsed_s` into training (evaluations too)."""
        if self.first_s is None and (same_g(sum_aoi, self.optimum) or sum_aoi < self.optimum):
            self.first_s, self.first_steps = elapsed_s - self.eval_s, env_steps
        self.eval_s += seconds
        self.final_g, self.best_g = sum_aoi, min(self.best_g, sum_aoi)


def run_result(evaluations: Evaluations, total_s: float, env_steps: int, gradient_steps: int) -> dict:
    train_s = max(total_s - evaluations.eval_s, 1e-9)
    return {
        "first_s": evaluations.first_s,
        "first_steps": evaluations.first_steps,
        "final_g": evaluations.final_g,
        "best_g": evaluations.best_g,
        "train_s": train_s,
        "eval_s": evaluations.eval_s,
        "env_sps": env_steps / train_s,
        "grad_sps": gradient_steps / train_s,
    }


def run_sb3(name: str, variant: str, steps: int, seed: int, eval_interval: int, optimum: float) -> dict:
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    model = Model(load_scenario(name))
    ours = preset_config("default", model.scenario)
    cost_unit = float(np.dot(model.weights, model.aoi_max))
    normalize = variant == "sb3-ours"
    eval_env = make_env(name, normalize, cost_unit)
    if normalize:
        n = ours.num_envs
        gradient_steps = max(1, n // ours.env_steps_per_gradient_step)
        env = DummyVecEnv([lambda: make_env(name, True, cost_unit) for _ in range(n)])
        agent = DQN(
            "MlpPolicy",
            env,
            seed=seed,
            policy_kwargs={"net_arch": list(ours.hidden_sizes)},
            learning_rate=ours.learning_rate,
            batch_size=ours.batch_size,
            buffer_size=ours.buffer_size,
            learning_starts=ours.learning_starts,
            gamma=ours.gamma,
            n_steps=ours.n_step,
            train_freq=1,
            gradient_steps=gradient_steps,
            target_update_interval=n,
            tau=1.0 - (1.0 - ours.target_tau) ** gradient_steps,
            exploration_initial_eps=ours.epsilon_start,
            exploration_final_eps=ours.epsilon_end,
            exploration_fraction=ours.exploration_fraction,
            max_grad_norm=ours.max_grad_norm or math.inf,
            device="cpu",
        )
    else:
        agent = DQN("MlpPolicy", make_env(name, False, cost_unit), seed=seed, device="cpu")
    evaluations = Evaluations(optimum)

    class Greedy(BaseCallback):
        def _on_training_start(self):
            self.started = time.perf_counter()
            self.next_eval = eval_interval

        def _on_step(self):
            if self.num_timesteps >= self.next_eval:
                self.next_eval += eval_interval
                now = time.perf_counter()
                sum_aoi = sb3_greedy_g(self.model, eval_env, model)
                evaluations.record(sum_aoi, time.perf_counter() - now, self.num_timesteps, now - self.started)
            return True

    callback = Greedy()
    torch.set_num_threads(1)
    agent.learn(total_timesteps=steps, callback=callback)
    now = time.perf_counter()
    # the final evaluation after the budget, as ours makes one at its last step
    evaluations.record(
        sb3_greedy_g(agent, eval_env, model),
        time.perf_counter() - now,
        agent.num_timesteps,
        now - callback.started,
    )
    return run_result(
        evaluations, time.perf_counter() - callback.started, agent.num_timesteps, agent._n_updates
    )


@contextlib.contextmanager
def timed_greedy_episodes():
    """Times the greedy evaluations `planner.learning.train.train` runs: yields their (seconds, G) list."""
    calls: list[tuple[float, float]] = []
    original = planner.learning.train.greedy_episode

    def timed(network, model):
        now = time.perf_counter()
        result = original(network, model)
        calls.append((time.perf_counter() - now, result[0]))
        return result

    planner.learning.train.greedy_episode = timed  # train() times its evaluations with its training
    try:
        yield calls
    finally:
        planner.learning.train.greedy_episode = original


def run_ours(name: str, steps: int, seed: int, eval_interval: int, optimum: float) -> dict:
    scenario = load_scenario(name)
    # no checkpoint inside the budget (SB3 writes none); the one after it is not timed
    config = replace(
        preset_config("default", scenario),
        total_steps=steps,
        eval_interval=eval_interval,
        stop_at_optimum=False,
        checkpoint_interval=steps + 1,
    )
    with tempfile.TemporaryDirectory() as out, timed_greedy_episodes() as calls:
        result = train(scenario, seed=seed, out_dir=out, progress=False, config=config, bound=(optimum, True))
        with open(Path(out) / "metrics.csv", newline="") as metrics:
            rows = list(csv.DictReader(metrics))
    evaluations = Evaluations(optimum)
    for row, (seconds, sum_aoi) in zip(rows, calls, strict=True):
        # wall_s: the training seconds when this evaluation began, earlier evaluations included
        evaluations.record(sum_aoi, seconds, int(row["env_steps"]), float(row["wall_s"]))
    return run_result(evaluations, result.train_seconds, result.env_steps, result.gradient_steps)


def not_reached(steps: int, train_s: float) -> str:
    return f"not reached in {steps} steps (> {train_s:.1f} s)"


def time_to_optimum(runs: list[dict]) -> tuple[float, float]:
    """(median seconds to the optimum with an unreached seed as +inf, a lower bound of it).

    The bound counts an unreached seed as its whole training time, which it would have exceeded.
    """
    median = statistics.median(r["first_s"] if r["first_s"] is not None else math.inf for r in runs)
    bound = statistics.median(r["first_s"] if r["first_s"] is not None else r["train_s"] for r in runs)
    return median, bound


def median_text(runs: list[dict], steps: int) -> str:
    median, bound = time_to_optimum(runs)
    return f"{median:.1f} s" if math.isfinite(median) else not_reached(steps, bound)


def seed_lines(learner: str, runs: list[dict], steps: int) -> list[str]:
    lines = []
    for seed, r in enumerate(runs):
        first = (
            f"{r['first_s']:.1f} s at {r['first_steps']} steps"
            if r["first_s"] is not None
            else not_reached(steps, r["train_s"])
        )
        lines.append(
            f"    {learner:<12} seed {seed}  to optimum {first:<38} "
            f"final G {r['final_g']:<7g} best G {r['best_g']:<7g} "
            f"train {r['train_s']:6.1f} s  eval {r['eval_s']:5.1f} s"
            f"  {r['env_sps']:7,.0f} env steps/s  {r['grad_sps']:6,.0f} gradient steps/s"
        )
    return lines


def summary(learner: str, runs: list[dict], steps: int) -> str:
    reached = sum(r["first_s"] is not None for r in runs)
    finals = [r["final_g"] for r in runs]
    return (
        f"  {learner:<12} to optimum (median) {median_text(runs, steps)}, reached "
        f"{reached}/{len(runs)} seeds; final G median {statistics.median(finals):g}, worst "
        f"{max(finals):g}; median {statistics.median(r['env_sps'] for r in runs):,.0f} env "
        f"steps/s, {statistics.median(r['grad_sps'] for r in runs):,.0f} gradient steps/s"
    )


def comparison(results: dict[str, list[dict]]) -> list[str]:
    """Ours against each SB3 learner: how many times sooner at the optimum, and the final G."""
    if "ours" not in results:
        return []
    ours_median, _ = time_to_optimum(results["ours"])
    ours_worst = max(r["final_g"] for r in results["ours"])
    lines = []
    for learner, runs in results.items():
        if learner == "ours":
            continue
        median, bound = time_to_optimum(runs)
        if not math.isfinite(ours_median):
            speed = "ours does not reach the optimum (median)"
        elif math.isfinite(median):
            speed = f"ours {median / ours_median:.1f}x sooner at the optimum (medians)"
        else:
            speed = f"ours > {bound / ours_median:.1f}x sooner at the optimum (medians)"
        finals = [r["final_g"] for r in runs]
        lines.append(
            f"  ours vs {learner}: {speed}; final G: ours worst {ours_worst:g}, "
            f"{learner} best {min(finals):g}, median {statistics.median(finals):g}"
        )
    return lines


def versus_baselines(names: list[str], seeds: int, budgets: dict[str, int]) -> None:
    """Our DQN's G against the distance-based and random-walk policies and the best known bound."""
    from planner.policies.baselines import make_policy
    from planner.policies.evaluate import evaluate

    print(
        f"{'scenario':<16} {'bound':>9} {'distance':>9} {'random':>9} {'dqn':>9}  "
        f"{'vs distance':>11} {'vs random':>9} {'gap to bound':>12}  steps, seconds"
    )
    for name in names:
        scenario = load_scenario(name)
        model = Model(scenario)
        bound, optimal = best_known_bound(model)
        distance = evaluate(model, make_policy("distance"), 1).sum_aoi_mean
        random_walk = evaluate(model, make_policy("random"), 1000).sum_aoi_mean
        for seed in range(seeds):
            config = preset_config("default", scenario)
            if name in budgets:
                config = replace(config, total_steps=budgets[name])
            with tempfile.TemporaryDirectory() as out:
                result = train(
                    scenario, seed=seed, out_dir=out, progress=False, config=config, bound=(bound, optimal)
                )
            g = result.sum_aoi
            print(
                f"{name:<16} {bound:>9.2f}{'*' if optimal else ' '}{distance:>9.2f} "
                f"{random_walk:>9.2f} {g:>9.2f}  {100 * (1 - g / distance):>10.1f}% "
                f"{100 * (1 - g / random_walk):>8.1f}% {100 * (g / bound - 1):>11.1f}%  "
                f"{result.env_steps}, {result.train_seconds:.0f} s (seed {seed})",
                flush=True,
            )
    print("* proved optimal; otherwise the beam search's G. 'vs': how far below the baseline.")


def grad_step_rates(names: list[str], preset: str, steps: int, rounds: int, compile_loss: bool) -> None:
    """Gradient steps/s of the old and the new update path, interleaved in rounds (module doc)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from dqn_reference import FieldReplay, fill_at_random, reference_update

    from planner.learning.dqn import Learner

    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), CPU; preset {preset}; "
        f"{steps} gradient steps per path in {rounds} interleaved rounds; "
        f"load average at start {os.getloadavg()[0]:.2f}"
    )
    for name in names:
        scenario = load_scenario(name)
        model = Model(scenario)
        config = preset_config(preset, scenario)

        def learner() -> Learner:
            made = Learner(model, config, seed=0, device=torch.device("cpu"))
            fill_at_random(made.memory, min(config.buffer_size, 20_000))
            return made

        old, new = learner(), learner()
        replay = FieldReplay(old.memory)
        paths = {"old": lambda: reference_update(old, replay), "new": new.update}
        compile_text = ""
        if compile_loss:
            compiled = learner()
            compiled.loss = torch.compile(compiled.loss)  # type: ignore[method-assign]
            started = time.perf_counter()
            compiled.update()
            compile_text = (
                f"; new + torch.compile: first step (compiling) {time.perf_counter() - started:.1f} s"
            )
            paths["new + torch.compile"] = compiled.update
        for path in paths.values():  # warm-up: first calls allocate
            for _ in range(50):
                path()
        rates: dict[str, list[float]] = {key: [] for key in paths}
        per_round = max(1, steps // rounds)
        for _ in range(rounds):
            for key, path in paths.items():
                started = time.perf_counter()
                for _ in range(per_round):
                    path()
                rates[key].append(per_round / (time.perf_counter() - started))
        medians = {key: statistics.median(values) for key, values in rates.items()}
        print(
            f"{name}: batch {config.batch_size}, hidden {list(config.hidden_sizes)}, "
            f"{len(new.online.obs_scale)} inputs, {model.num_actions} actions{compile_text}"
        )
        for key, rate in medians.items():
            spread = f"{min(rates[key]):,.0f}..{max(rates[key]):,.0f}"
            print(
                f"  {key:<20} {rate:7,.0f} gradient steps/s ({1e3 / rate:.2f} ms a step; rounds {spread})"
                f"  x{rate / medians['old']:.2f} of old"
            )
    print(f"load average at end {os.getloadavg()[0]:.2f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mode", choices=["sb3", "baselines", "grad-step"], default="sb3")
    parser.add_argument(
        "--scenarios",
        default=None,
        help="comma-separated (default: paper-1-y5,paper-2 for sb3, the paper's "
        "scenarios 3, 4 and 5 for baselines, paper-2,paper-4-tau100 for grad-step)",
    )
    parser.add_argument("--seeds", type=int, default=None, help="default: 5 for sb3, 1 for baselines")
    parser.add_argument(
        "--steps",
        default=None,
        help="per-scenario step budget, NAME=N,... (sb3 default: "
        + ",".join(f"{k}={v}" for k, v in DEFAULT_STEPS.items())
        + ", others 200000; baselines default: the preset's)",
    )
    parser.add_argument("--eval-interval", type=int, default=2_000, metavar="STEPS")
    parser.add_argument("--learners", default=",".join(LEARNERS))
    parser.add_argument("--preset", default="default", help="grad-step: the training preset")
    parser.add_argument("--grad-steps", type=int, default=4_000, help="grad-step: steps per path")
    parser.add_argument("--rounds", type=int, default=8, help="grad-step: interleaved rounds")
    parser.add_argument(
        "--compile", action="store_true", help="grad-step: also time the new path under torch.compile"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # as our preset: small networks run fastest on one thread
    try:
        budgets = {k: int(v) for k, v in (item.split("=") for item in (args.steps or "").split(",") if item)}
    except ValueError:
        parser.error(f"--steps {args.steps!r}: expected NAME=N,... with integer N")
    if args.mode == "grad-step":
        names = (args.scenarios or "paper-2,paper-4-tau100").split(",")
        try:
            for name in names:
                load_scenario(name)
            preset_config(args.preset, load_scenario(names[0]))
        except (ScenarioError, ValueError) as exc:
            parser.error(str(exc))
        grad_step_rates(names, args.preset, args.grad_steps, args.rounds, args.compile)
        return 0
    if args.mode == "baselines":
        names = (
            args.scenarios.split(",")
            if args.scenarios
            else [n for n in PRESETS if n.startswith(("paper-3-", "paper-4-", "paper-5-"))]
        )
        versus_baselines(names, args.seeds or 1, budgets)
        return 0
    budgets = {**DEFAULT_STEPS, **budgets}
    args.scenarios = args.scenarios or "paper-1-y5,paper-2"
    args.seeds = args.seeds or 5
    learners = args.learners.split(",")
    unknown = set(learners) - set(LEARNERS)
    if unknown:
        parser.error(f"unknown learners {sorted(unknown)}; known: {', '.join(LEARNERS)}")
    try:
        for name in args.scenarios.split(","):
            load_scenario(name)
    except ScenarioError as exc:
        parser.error(str(exc))
    if any(learner.startswith("sb3") for learner in learners):
        try:
            import stable_baselines3  # noqa: F401
        except ImportError:
            parser.error("the SB3 learners need the bench extra: pip install stable-baselines3")
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); {args.seeds} seeds; "
        f"greedy G every {args.eval_interval} env steps; times are training wall seconds, "
        "greedy evaluations excluded for every learner"
    )
    for name in args.scenarios.split(","):
        optimum, optimal = best_known_bound(Model(load_scenario(name)))
        steps = budgets.get(name, 200_000)
        print(
            f"\n{name}: optimum G = {optimum:g}{'' if optimal else ' (beam, not proved)'}; "
            f"budget {steps} env steps",
            flush=True,
        )
        results: dict[str, list[dict]] = {}
        for learner in learners:
            runs = results[learner] = []
            for seed in range(args.seeds):
                if learner == "ours":
                    runs.append(run_ours(name, steps, seed, args.eval_interval, optimum))
                else:
                    runs.append(run_sb3(name, learner, steps, seed, args.eval_interval, optimum))
            print("\n".join(seed_lines(learner, runs, steps)), flush=True)
        print(
            "\n".join(
                [summary(learner, runs, steps) for learner, runs in results.items()] + comparison(results)
            ),
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
