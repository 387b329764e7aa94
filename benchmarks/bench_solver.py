"""Exact solver and beam search timings, with the baselines for comparison.

    python benchmarks/bench_solver.py [--limit 60] [--random-episodes 1000] [--skip-beam]

Prints the exact solver's time on every scenario-1 instance and on paper-2, on scenario 4 by tau
until the first instance it cannot prove within --limit seconds (a larger tau is only harder),
then beam search G and time on scenarios 3, 4 and 5 next to the distance-based policy and the
random walk (mean over --random-episodes).
"""

from __future__ import annotations

import argparse
import statistics
import time

from planner.baselines import make_policy
from planner.policies import run_episode
from planner.solver import SolverTimeout, solve_beam, solve_exact
from twin.model import Model
from twin.scenario import PRESETS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--limit", type=float, default=60.0, help="seconds per exact solve")
    parser.add_argument("--random-episodes", type=int, default=1000)
    parser.add_argument("--skip-beam", action="store_true")
    args = parser.parse_args()

    print("exact solver (proved optimal)")
    names = [f"paper-1-y{y}" for y in range(5, 11)] + ["paper-2"]
    names += [f"paper-4-tau{t}" for t in range(10, 101, 10)]
    largest = None
    for name in names:
        model = Model(PRESETS[name])
        started = time.perf_counter()
        try:
            solution = solve_exact(model, time_limit_s=args.limit)
        except SolverTimeout:
            print(f"  {name:<16} timeout after {args.limit:g} s: larger tau not tried")
            break
        seconds = time.perf_counter() - started
        largest = name if name.startswith("paper-4") else largest
        print(f"  {name:<16} G = {solution.sum_aoi:<10.6g} {seconds:8.3f} s  "
              f"{solution.states_expanded:>10,} states")
    print(f"largest scenario-4 instance proved within {args.limit:g} s: {largest}")
    if args.skip_beam:
        return

    print("beam search against the baselines (G)")
    print(f"  {'scenario':<16} {'beam':>10} {'s':>7} {'distance':>10} {'random':>10}")
    for name in [n for n in PRESETS if n.startswith(("paper-3", "paper-4", "paper-5"))]:
        model = Model(PRESETS[name])
        started = time.perf_counter()
        beam = solve_beam(model)
        seconds = time.perf_counter() - started
        distance, _ = run_episode(model, make_policy("distance"))
        random_g = statistics.fmean(run_episode(model, make_policy("random"), seed=k)[0]
                                    for k in range(args.random_episodes))
        print(f"  {name:<16} {beam.sum_aoi:>10.6g} {seconds:>7.2f} {distance:>10.6g} "
              f"{random_g:>10.6g}")


if __name__ == "__main__":
    main()
