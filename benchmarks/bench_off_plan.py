"""Off the plan: what the DQN does where its demonstration never went (issue 17).

A network trained on the best known plan (the `demo` preset) follows that plan from s(1). In a
flight the vehicle may leave it. For each instance of scenarios 3-5 and each deviation slot k
(a quarter and half of tau): the plan up to slot k-1, then at slot k the first feasible action that
is not the plan's, then from there to the end either the shipped DQN's greedy policy, the
distance-based policy, or `solve_auto` from that state (`--plan-seconds`, wall time): the G of the
whole episode for each, and the plan's own G for reference.

    python benchmarks/bench_off_plan.py [--models DIR] [--plans benchmarks/results/best_plans.json]
        [--scenarios paper-3-e1,...] [--plan-seconds 2]

`--models DIR`: checkpoints SCENARIO.pt to read instead of the shipped ones. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.learning.dqn import DQNPolicy, load_shipped  # noqa: E402
from planner.policies.auto import play_from  # noqa: E402
from planner.policies.baselines import make_policy  # noqa: E402
from planner.search.auto import solve_auto  # noqa: E402
from planner.search.solver import _sum_aoi_from  # noqa: E402
from twin.model import Model  # noqa: E402
from twin.scenario import PRESETS, load_scenario  # noqa: E402

DEFAULT_PLANS = Path(__file__).resolve().parent / "results" / "best_plans.json"


def rollout(model: Model, state, policy) -> float:
    """G of the rest of the episode from `state` with `policy` (reset there)."""
    return _sum_aoi_from(model, state, play_from(model, policy, state))


def off_plan_row(name: str, plan: list[int], policy: DQNPolicy, plan_seconds: float) -> list[list]:
    model = Model(load_scenario(name))
    plan = model.complete(plan)
    rows = []
    for k in (model.tau // 4, model.tau // 2):
        state, g = model.initial_state(), 0.0
        for action in plan[: k - 1]:
            state, cost = model.step(state, action)
            g += cost
        deviation = next((a for a in model.feasible_actions(state) if a != plan[k - 1]), None)
        if deviation is None:
            continue
        state, cost = model.step(state, deviation)
        g += cost
        distance = make_policy("distance")
        replanned = solve_auto(model, state, seconds=plan_seconds)  # its G: the slots from `state` on
        rows.append(
            [
                name,
                k,
                model.sum_aoi(plan),
                g + rollout(model, state, policy),
                g + rollout(model, state, distance),
                g + replanned.sum_aoi,
            ]
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--models", default=None, help="read SCENARIO.pt from here instead of planner/models/"
    )
    parser.add_argument("--plans", default=str(DEFAULT_PLANS), help="the best known plans (JSON by scenario)")
    parser.add_argument("--scenarios", default=None, help="comma-separated presets (default: scenarios 3-5)")
    parser.add_argument(
        "--plan-seconds", type=float, default=2.0, help="auto's budget from the deviated state"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    plans = json.loads(Path(args.plans).read_text(encoding="utf-8"))
    names = (
        args.scenarios.split(",")
        if args.scenarios
        else [n for n in PRESETS if n[:8] in ("paper-3-", "paper-4-", "paper-5-")]
    )
    print(
        f"load {os.getloadavg()[0]:.2f}; auto from the deviated state: {args.plan_seconds} s wall", flush=True
    )
    print(
        "| scenario | deviation slot | plan G | DQN after the deviation | distance after | auto after "
        "| DQN above auto |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name in names:
        scenario = load_scenario(name)
        policy = (
            DQNPolicy.from_checkpoint(Path(args.models) / f"{name}.pt", scenario)
            if args.models
            else load_shipped(scenario)
        )
        for row in off_plan_row(name, plans[name]["actions"], policy, args.plan_seconds):
            name_, k, plan_g, dqn_g, dist_g, auto_g = row
            print(
                f"| {name_} | {k} | {plan_g:.2f} | {dqn_g:.2f} | {dist_g:.2f} | {auto_g:.2f} | "
                f"{100 * (dqn_g - auto_g) / auto_g:+.1f}% |",
                flush=True,
            )
    print(f"load {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
