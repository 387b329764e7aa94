"""The general planner zero-shot: held-out generated scenarios and every paper preset.

Run: .venv/bin/python benchmarks/bench_general.py [--held-out N] [--plan-seconds S] [--no-presets]
     [--model PATH] [--decision-only]

Per instance: the general model's greedy G (checked in the twin: an infeasible action raises), the
best known G (`solve_auto` with a budget of S seconds, the general model's and the distance
baseline's plans among its seeds), its certified lower bound (`certified_lower_bound`, pruned by the
best known, a fixed state budget), the distance baseline's G and the random walk's mean G over 100
episodes. Held-out scenarios come from generator seeds 0..N-1; training used seeds from 1,000,000
and validation from 2,000,000 (planner/learning/general_train.py), so none was seen in training.
Then the acceptance targets, and the decision time per slot (p50, p99) on an 8-node 20 x 20 field:
the policy's (the numpy forward, the fast encoder) and, in the same run, twice, the torch forward's
and the reference encoder's (tests/test_general_encoder.py) they replaced.
Rows go to benchmarks/results/bench_general.csv. Times are wall clock on a shared machine:
`uptime` is printed first.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the reference encoder, the baseline of the fast one

import numpy as np  # noqa: E402
import torch  # noqa: E402
from test_general_encoder import ReferenceEncoder  # noqa: E402

from planner.learning.general import (  # noqa: E402
    SHIPPED_GENERAL,
    GeneralPolicy,
    greedy_general_action,
)
from planner.policies.base import run_episode  # noqa: E402
from planner.policies.baselines import DistancePolicy, RandomWalkPolicy  # noqa: E402
from planner.policies.evaluate import evaluate  # noqa: E402
from planner.search.auto import solve_auto  # noqa: E402
from planner.search.lower_bound import certified_lower_bound  # noqa: E402
from twin.generator import GeneratorSettings, generate_scenario  # noqa: E402
from twin.model import Model  # noqa: E402
from twin.scenario import PRESETS  # noqa: E402

RANDOM_EPISODES = 100
LOWER_BOUND_STATES = 20_000
FIELDS = (
    "set",
    "scenario",
    "grid",
    "nodes",
    "tau",
    "general",
    "best_known",
    "lower_bound",
    "distance",
    "random",
)


def measure(model: Model, policy: GeneralPolicy, plan_seconds: float, rank_bound_only: bool = False) -> dict:
    general_g, general_actions = run_episode(model, policy)
    distance_g, distance_actions = run_episode(model, DistancePolicy())
    random_g = evaluate(model, RandomWalkPolicy(), RANDOM_EPISODES).sum_aoi_mean
    seeds = {"general": general_actions, "distance": distance_actions}
    best = solve_auto(model, seconds=plan_seconds, seeds=seeds).sum_aoi
    lower = certified_lower_bound(
        model,
        upper_bound=best,
        state_budget=LOWER_BOUND_STATES,
        wide_relaxation=False,
        relaxations=not rank_bound_only,
    ).value
    s = model.scenario
    return {
        "scenario": s.name,
        "grid": s.grid_size,
        "nodes": s.num_nodes,
        "tau": s.tau,
        "general": general_g,
        "best_known": best,
        "lower_bound": min(lower, best),
        "distance": distance_g,
        "random": random_g,
    }


class TorchForwardPolicy(GeneralPolicy):
    """The general policy deciding through the torch forward (as before the numpy one): the baseline."""

    def act(self, state):
        assert self._encoder is not None, "reset() first"
        if self._encoder.model.arrived(state):
            return self._encoder.model.encode_action("I", 0)
        return greedy_general_action(self.network, self._encoder, state)


class ReferenceEncoderPolicy(GeneralPolicy):
    """The general policy encoding states with the straightforward encoder the tables replaced."""

    def reset(self, model, seed=None):
        super().reset(model, seed)
        self._encoder = ReferenceEncoder(model)


def decision_times_ms(policy: GeneralPolicy, episodes: int = 5) -> tuple[list[float], list[float]]:
    """Per-slot wall time and CPU time (this thread's) of `act` on an 8-node 20 x 20 generated
    field, over whole episodes: where the wall time is far above the CPU time, the process waited
    for a core."""
    settings = GeneratorSettings(grid_min=20, nodes_min=8, tau_max=150)
    times, cpu_times = [], []
    for seed in range(episodes):
        model = Model(generate_scenario(seed, settings))
        policy.reset(model)
        state = model.initial_state()
        while not model.done(state) and not model.arrived(state):
            started, cpu_started = time.perf_counter(), time.thread_time()
            action = policy.act(state)
            times.append((time.perf_counter() - started) * 1e3)
            cpu_times.append((time.thread_time() - cpu_started) * 1e3)
            state, _ = model.step(state, action)
    return times, cpu_times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--held-out", type=int, default=200, metavar="N")
    parser.add_argument("--plan-seconds", type=float, default=10.0, metavar="S")
    parser.add_argument("--no-presets", action="store_true")
    parser.add_argument("--decision-only", action="store_true")
    parser.add_argument("--model", default=str(SHIPPED_GENERAL), metavar="PATH")
    parser.add_argument("--only-presets", action="store_true")
    parser.add_argument("--first-seed", type=int, default=0, metavar="K", help="held-out seeds K..K+N-1")
    parser.add_argument(
        "--rank-bound-only",
        action="store_true",
        help="the lower bound from the rank relaxation alone: instant and weak (the dual tables took "
        "over 8 minutes on a 7-node held-out scenario at load 10)",
    )
    parser.add_argument("--csv", default=str(ROOT / "benchmarks" / "results" / "bench_general.csv"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"uptime: {os.popen('uptime').read().strip()}", flush=True)
    policy = GeneralPolicy.from_checkpoint(args.model)
    if not args.decision_only:
        out = Path(args.csv)
        out.parent.mkdir(parents=True, exist_ok=True)
        held_out = 0 if args.only_presets else args.held_out
        instances = [
            ("held-out", generate_scenario(seed))
            for seed in range(args.first_seed, args.first_seed + held_out)
        ]
        if not args.no_presets:
            instances += [("preset", s) for s in PRESETS.values()]
        rows = []
        with open(out, "w", newline="") as f:
            writer = csv.DictWriter(f, FIELDS)
            writer.writeheader()
            for kind, scenario in instances:
                row = {
                    "set": kind,
                    **measure(Model(scenario), policy, args.plan_seconds, args.rank_bound_only),
                }
                rows.append(row)
                writer.writerow(row)
                f.flush()
                gap = row["general"] / row["best_known"] - 1
                print(
                    f"{kind:8} {row['scenario']:16} G={row['grid']:2} M={row['nodes']} tau={row['tau']:3}  "
                    f"general {row['general']:9.6g}  best {row['best_known']:9.6g}  "
                    f"lower {row['lower_bound']:9.6g}  distance {row['distance']:9.6g}  "
                    f"random {row['random']:9.6g}  gap {100 * gap:5.1f}%",
                    flush=True,
                )
        report(rows)
    baselines = (
        ("torch forward", TorchForwardPolicy(policy.network, policy.metadata)),
        ("numpy forward, reference encoder", ReferenceEncoderPolicy(policy.network, policy.metadata)),
        ("numpy forward, fast encoder (the policy's)", policy),
    )
    for name, timed in baselines + baselines:
        times, cpu_times = decision_times_ms(timed)
        print(
            f"decision time per slot, 8 nodes on 20 x 20 ({len(times)} slots), {name}: "
            f"p50 {statistics.median(times):.3f} ms, p99 {float(np.percentile(times, 99)):.3f} ms "
            f"(target p99 <= 2 ms); CPU time p50 {statistics.median(cpu_times):.3f} ms, "
            f"p99 {float(np.percentile(cpu_times, 99)):.3f} ms"
        )
    print(f"uptime: {os.popen('uptime').read().strip()}")
    return 0


def report(rows: list[dict]) -> None:
    held = [r for r in rows if r["set"] == "held-out"]
    if held:
        gaps = [r["general"] / r["best_known"] - 1 for r in held]
        print(
            f"held-out ({len(held)}): mean gap to best known {100 * np.mean(gaps):.2f}% (target <= 5%), "
            f"median {100 * np.median(gaps):.2f}%, max {100 * max(gaps):.2f}%; beats distance on "
            f"{sum(r['general'] < r['distance'] for r in held)}, random on "
            f"{sum(r['general'] < r['random'] for r in held)}"
        )
    presets = [r for r in rows if r["set"] == "preset"]
    three_to_five = [r for r in presets if r["scenario"].startswith(("paper-3", "paper-4", "paper-5"))]
    if three_to_five:
        beats = [r["general"] < min(r["distance"], r["random"]) for r in three_to_five]
        print(f"scenarios 3-5: beats distance and random on {sum(beats)} of {len(beats)} (target: all)")
    one_two = [r for r in presets if r["scenario"].startswith(("paper-1", "paper-2"))]
    if one_two:
        at_best = [abs(r["general"] - r["best_known"]) <= 1e-9 * r["best_known"] for r in one_two]
        print(f"scenarios 1-2: gap 0 on {sum(at_best)} of {len(at_best)} (target: >= 5 of 7)")
    if presets:
        gaps = [r["general"] / r["best_known"] - 1 for r in presets]
        print(f"presets ({len(presets)}): mean gap to best known {100 * np.mean(gaps):.2f}%")
    print("never infeasible: every episode above was played in the checked twin")


if __name__ == "__main__":
    raise SystemExit(main())
