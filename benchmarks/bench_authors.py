"""The `paper` preset against the authors' learner: one difference at a time, and the preset itself.

For each variant (the `paper` preset with one or more hyperparameters changed) and seed, a run of
`planner.train.train` on the scenario (default `paper-1-y5`) for `--steps` environment steps, its
greedy G evaluated every `--eval-interval` steps (the authors' code evaluates every 500). Printed
as a markdown table per run: the greedy G at the end, the best G, the loss (the last one, and the
largest at any evaluation), the environment steps and training seconds to the optimum (first
evaluation at it; training loop time as `train` measures it, evaluations included), the whole
run's seconds. `--stop-at-optimum` stops a run at the optimum as `planner train` does (then "G at
the end" is the optimum for a run that reached it). Timings move with the machine's load.

    python benchmarks/bench_authors.py [--scenario paper-1-y5] [--seeds 0,1] [--steps 20000]
        [--variants paper,huber,...] [--eval-interval 500] [--stop-at-optimum]
    python benchmarks/bench_authors.py --mode tie [--scenario paper-1-y5]

`--mode tie` enumerates every feasible plan of the scenario in our exact model (small scenarios
only: scenario 1 has 153) and counts them by (shifted cost, G): the shifted cost is the authors'
reward, the AoI after each slot's update, summed over the tau slots; G is eq. (7), the AoI before.

The variants (`VARIANTS`): `paper` (the preset as it is: the plain squared error, TF-Agents'
initialisation), `huber` (the preset before issue 14, which diverges), `huber` with one more
change each, named by it, and `paper+X`: the preset with one change.
The results and the authors' figures are in benchmarks/bench_authors.md.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import tempfile
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.learning.presets import preset_config  # noqa: E402
from planner.learning.train import best_known_bound, same_g, train  # noqa: E402
from twin.model import Model  # noqa: E402
from twin.scenario import load_scenario  # noqa: E402

# The preset's hyperparameters changed by each variant. `huber` is the preset before issue 14
# (Huber loss, torch's initialisation); each `huber+X` adds one other difference to it, to see
# whether that one alone mends the divergence; `paper+huber` is the preset now with Huber.
# `--variants` picks a subset, in order.
HUBER = {"huber": True, "init": "torch"}
VARIANTS: dict[str, dict] = {
    "paper": {},
    "huber": HUBER,
    "huber+normalize_obs": {**HUBER, "normalize_obs": True},
    "huber+normalize_cost": {**HUBER, "normalize_cost": True},
    "huber+soft_target": {**HUBER, "target_tau": 0.03},
    "huber+grad_clip": {**HUBER, "max_grad_norm": 10.0},
    "huber+epsilon_decay": {**HUBER, "epsilon_start": 1.0, "exploration_fraction": 0.1},
    "huber+double_dqn": {**HUBER, "double_dqn": True},
    "huber+warmup_5000": {**HUBER, "learning_starts": 5_000},
    "paper+huber": {"huber": True},
    "paper+torch_init": {"init": "torch"},
}


def run(name: str, overrides: dict, seed: int, steps: int, eval_interval: int, stop: bool, optimum) -> dict:
    scenario = load_scenario(name)
    config = replace(
        preset_config("paper", scenario),
        **overrides,
        total_steps=steps,
        eval_interval=eval_interval,
        stop_at_optimum=stop,
        checkpoint_interval=steps + 1,
    )
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        result = train(
            scenario, preset="paper", seed=seed, out_dir=out, progress=False, config=config, bound=optimum
        )
        with open(Path(out) / "metrics.csv", newline="") as metrics:
            rows = list(csv.DictReader(metrics))
    wall_s = time.perf_counter() - started
    losses = [float(r["loss"]) for r in rows if r["loss"] != "nan"]
    first = next((r for r in rows if same_g(float(r["sum_aoi"]), optimum[0])), None)
    return {
        "final_g": float(rows[-1]["sum_aoi"]),
        "best_g": result.sum_aoi,
        "last_loss": losses[-1] if losses else math.nan,
        "max_loss": max(losses) if losses else math.nan,
        "steps_to_optimum": int(first["env_steps"]) if first else None,
        "s_to_optimum": float(first["wall_s"]) if first else None,
        "train_s": result.train_seconds,
        "wall_s": wall_s,
        "env_steps": result.env_steps,
    }


def plans(model: Model):
    """Every feasible plan's states s(1)..s(tau + 1), depth first over A(s(n))."""
    stack = [[model.initial_state()]]
    while stack:
        states = stack.pop()
        if model.done(states[-1]):
            yield states
            continue
        for action in model.feasible_actions(states[-1]):
            stack.append([*states, model.step(states[-1], action)[0]])


def shifted_cost_ties(name: str) -> None:
    """Feasible plans counted by (shifted cost, G), the lowest shifted costs first."""
    model = Model(load_scenario(name))
    counts: Counter = Counter()
    for states in plans(model):
        shifted = sum(model.slot_cost(state) for state in states[1 : model.tau + 1])
        counts[(shifted, model.sum_aoi_of_states(states))] += 1
    print(f"{name}: {sum(counts.values())} feasible plans in our model\n")
    print("| shifted cost (the authors' -return) | G (eq. 7) | plans |")
    print("|---|---|---|")
    for (shifted, sum_aoi), k in sorted(counts.items())[:6]:
        print(f"| {shifted:g} | {sum_aoi:g} | {k} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-1-y5")
    parser.add_argument("--seeds", default="0,1", help="comma-separated seeds")
    parser.add_argument("--steps", type=int, default=20_000, help="environment steps per run")
    parser.add_argument("--variants", default=",".join(VARIANTS), help=f"of {', '.join(VARIANTS)}")
    parser.add_argument("--eval-interval", type=int, default=500)
    parser.add_argument("--stop-at-optimum", action="store_true")
    parser.add_argument("--mode", choices=("ablation", "tie"), default="ablation")
    args = parser.parse_args(argv)
    if args.mode == "tie":
        shifted_cost_ties(args.scenario)
        return 0
    torch.set_num_threads(1)
    names = [v for v in args.variants.split(",") if v]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        parser.error(f"--variants: unknown {unknown}; known: {', '.join(VARIANTS)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    model = Model(load_scenario(args.scenario))
    optimum = best_known_bound(model)
    print(f"date: {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}")
    print(
        f"command: python benchmarks/bench_authors.py {' '.join(argv if argv is not None else sys.argv[1:])}"
    )
    print(f"load at start: {os.getloadavg()}; torch {torch.__version__}, 1 thread")
    print(f"{args.scenario}: best known G = {optimum[0]:g} ({'optimal' if optimum[1] else 'beam'})")
    print(f"{args.steps} env steps per run, greedy G every {args.eval_interval} steps\n")
    columns = ("variant", "seed", "G at the end", "best G", "last loss", "max loss")
    columns += ("steps to optimum", "s to optimum", "run s")
    print(f"| {' | '.join(columns)} |")
    print("|---|---|---|---|---|---|---|---|---|")
    for variant in names:
        for seed in seeds:
            r = run(
                args.scenario,
                VARIANTS[variant],
                seed,
                args.steps,
                args.eval_interval,
                args.stop_at_optimum,
                optimum,
            )
            to_steps = (
                str(r["steps_to_optimum"])
                if r["steps_to_optimum"] is not None
                else f"not in {r['env_steps']}"
            )
            to_s = f"{r['s_to_optimum']:.1f}" if r["s_to_optimum"] is not None else "-"
            print(
                f"| {variant} | {seed} | {r['final_g']:g} | {r['best_g']:g} | {r['last_loss']:.3g} | "
                f"{r['max_loss']:.3g} | {to_steps} | {to_s} | {r['train_s']:.1f} |",
                flush=True,
            )
    print(f"\nload at end: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
