"""Exact solver and beam search times on the paper's scenarios, with the baselines' G beside them.

Run: .venv/bin/python benchmarks/bench_solver.py [--time-limit S] [--width W] [--episodes N]
Prints, one line per instance:
- the exact optimum and its time on scenarios 1 and 2, and on scenario 4 by tau, each with a
  limit of S seconds ("solved in X s", or the reason it gave up);
- the beam search's G and time (width W) on every instance of scenarios 3, 4 and 5;
- beside them, the distance-based policy's G and the random walk's mean G over N episodes.
Times are wall clock on whatever else the machine is running.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.policies.base import run_episode  # noqa: E402
from planner.policies.baselines import DistancePolicy, RandomWalkPolicy  # noqa: E402
from planner.search.solver import DEFAULT_BEAM_WIDTH, SolverTimeout, solve_beam, solve_exact  # noqa: E402
from twin.model import Model  # noqa: E402
from twin.scenario import PRESETS  # noqa: E402


def names(prefix: str) -> list[str]:
    return [name for name in PRESETS if name.startswith(prefix)]


def baselines(model: Model, episodes: int) -> str:
    distance_g, _ = run_episode(model, DistancePolicy())
    random_g = statistics.fmean(
        run_episode(model, RandomWalkPolicy(), seed=seed)[0] for seed in range(episodes)
    )
    return f"distance G = {distance_g:8.2f}   random G = {random_g:8.2f} (mean of {episodes})"


def exact_line(name: str, time_limit_s: float) -> tuple[str, bool]:
    """The report line of one exact search, and whether it proved the optimum in time."""
    model = Model(PRESETS[name])
    started = time.perf_counter()
    try:
        solution = solve_exact(model, time_limit_s=time_limit_s)
    except SolverTimeout as exc:
        return f"{name:<16} exact: timeout after {time.perf_counter() - started:6.1f} s ({exc})", False
    return (
        f"{name:<16} exact: G = {solution.sum_aoi:8.2f}  solved in {solution.seconds:7.3f} s "
        f"({solution.states_expanded:,} states expanded)"
    ), True


def beam_line(name: str, width: int, episodes: int) -> str:
    model = Model(PRESETS[name])
    solution = solve_beam(model, width=width)
    proved = " (optimal)" if solution.optimal else ""
    return (
        f"{name:<16} beam:  G = {solution.sum_aoi:8.2f}  in {solution.seconds:6.2f} s{proved}   "
        f"{baselines(model, episodes)}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--time-limit", type=float, default=60.0, help="seconds allowed to each exact search (default 60)"
    )
    parser.add_argument(
        "--width", type=int, default=DEFAULT_BEAM_WIDTH, help=f"beam width (default {DEFAULT_BEAM_WIDTH})"
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=1000,
        help="random-walk episodes per instance (default 1000, as the paper)",
    )
    args = parser.parse_args(argv)

    print(f"-- exact optimum, {args.time_limit:g} s limit each")
    largest = "none"
    for name in names("paper-1-") + ["paper-2"] + names("paper-4-"):
        line, solved = exact_line(name, args.time_limit)
        print(line, flush=True)
        if solved and name.startswith("paper-4-"):
            largest = name
    print(f"largest scenario-4 instance solved exactly within {args.time_limit:g} s: {largest}")
    print(f"-- beam search (width {args.width}) and the baselines")
    for name in names("paper-3-") + names("paper-4-") + names("paper-5-"):
        print(beam_line(name, args.width, args.episodes), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
