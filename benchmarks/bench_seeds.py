"""Seed certification: does our DQN's greedy policy reach the exact optimum on scenarios 1 and 2?

For each scenario (default `paper-1-y5..y10` and `paper-2`) and seed 0..N-1, `planner.train.train`
runs the preset (default `default`) as `planner train` does, stopping at the proven optimum.
Prints a markdown table: the exact optimum, the best greedy G of each seed, how many seeds reach
gap 0, and the median and max wall seconds and environment steps to the optimum (training loop
time as `train` measures it, its greedy evaluations included; a seed that never gets there counts
as +inf and is shown as "> its whole run"). Exit status 1 if a scenario has fewer than 80% of its
seeds at gap 0 (4 of 5). Timings move with the machine's load.

    python benchmarks/bench_seeds.py [--scenarios paper-1-y5,...] [--seeds 5] [--preset default]
        [--out DIR]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.learning.presets import TRAINING_PRESETS  # noqa: E402
from planner.learning.train import best_known_bound, same_g, train  # noqa: E402
from twin.model import Model  # noqa: E402
from twin.scenario import ScenarioError, load_scenario  # noqa: E402

DEFAULT_SCENARIOS = (
    "paper-1-y5",
    "paper-1-y6",
    "paper-1-y7",
    "paper-1-y8",
    "paper-1-y9",
    "paper-1-y10",
    "paper-2",
)
REQUIRED_FRACTION = 0.8  # the bar: 4 of 5 seeds at gap 0


def train_seed(name: str, preset: str, seed: int, optimum: float, out: Path) -> dict:
    """One run to the optimum (or the preset's budget): its G, and seconds and steps to gap 0."""
    result = train(name, preset=preset, seed=seed, out_dir=out, progress=False, bound=(optimum, True))
    reached = result.seconds_to_bound is not None
    return {
        "sum_aoi": result.sum_aoi,
        "reached": reached,
        "seconds": result.seconds_to_bound if reached else result.train_seconds,
        "env_steps": result.env_steps,
    }


def median_max(values: list[float], reached: list[bool], digits: int) -> str:
    """ "median / max", an unreached seed as +inf: then "> X", X its whole run (a lower bound)."""
    median = statistics.median(v if r else math.inf for v, r in zip(values, reached))
    median_text = (
        f"{median:.{digits}f}" if math.isfinite(median) else f"> {statistics.median(values):.{digits}f}"
    )
    max_text = f"{max(values):.{digits}f}" if all(reached) else f"> {max(values):.{digits}f}"
    return f"{median_text} / {max_text}"


def certify(names: list[str], preset: str, seeds: int, out_root: Path | None) -> bool:
    """Train every seed on every scenario, print the table; True if every scenario passes."""
    required = math.ceil(REQUIRED_FRACTION * seeds)
    print(
        f"preset {preset}, seeds 0..{seeds - 1}, bar: {required}/{seeds} seeds at gap 0; "
        f"torch {torch.__version__}\n"
    )
    print(
        "| scenario | exact optimum | G per seed | seeds at gap 0 | s to optimum (median / max) "
        "| env steps to optimum (median / max) |"
    )
    print("|---|---|---|---|---|---|")
    passed = True
    for name in names:
        optimum, optimal = best_known_bound(Model(load_scenario(name)))
        if not optimal:
            print(f"| {name} | not proved (beam {optimum:g}) | | | | |", flush=True)
            passed = False
            continue
        runs = []
        for seed in range(seeds):
            if out_root is None:
                with tempfile.TemporaryDirectory() as out:
                    runs.append(train_seed(name, preset, seed, optimum, Path(out)))
            else:
                runs.append(train_seed(name, preset, seed, optimum, out_root / f"{name}__{preset}__{seed}"))
        at_gap_0 = sum(same_g(r["sum_aoi"], optimum) for r in runs)
        passed &= at_gap_0 >= required
        reached = [r["reached"] for r in runs]
        seconds = median_max([r["seconds"] for r in runs], reached, 1)
        steps = median_max([r["env_steps"] for r in runs], reached, 0)
        g_per_seed = " ".join(f"{r['sum_aoi']:g}" for r in runs)
        print(
            f"| {name} | {optimum:g} | {g_per_seed} "
            f"| {at_gap_0}/{seeds}{'' if at_gap_0 >= required else ' FAIL'} | {seconds} "
            f"| {steps} |",
            flush=True,
        )
    return passed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS), help="comma-separated")
    parser.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (default 5)")
    parser.add_argument("--preset", default="default", choices=sorted(TRAINING_PRESETS))
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="keep each run's folder (metrics.csv, dqn.pt) under DIR (default: a temporary folder)",
    )
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error("--seeds must be at least 1")
    if args.out is not None and args.out.exists() and any(args.out.iterdir()):
        parser.error(f"--out {args.out}: not empty; give a new or empty folder")
    names = args.scenarios.split(",")
    try:
        for name in names:
            load_scenario(name)
    except ScenarioError as exc:
        parser.error(str(exc))
    return 0 if certify(names, args.preset, args.seeds, args.out) else 1


if __name__ == "__main__":
    sys.exit(main())
