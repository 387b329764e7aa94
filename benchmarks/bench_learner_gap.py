"""Why the shipped DQN misses the best known plan (issue 17): where its greedy policy leaves the plan.

For each instance: the shipped model's greedy G against the best known plan's, the first slot where
their actions differ, the network's Q there (in G units) of its greedy action and of the plan's
action next to the true cost-to-go of each (the greedy policy's own rest, the plan's rest), and
along the whole plan the cost-to-go the network predicts for the plan's action against the plan's
true one (at slot 1, relative: the network's estimate of the plan's G; the mean absolute error over
the plan's slots, in percent of the plan's G; the share of slots where it is overestimated).

    python benchmarks/bench_learner_gap.py [--plans benchmarks/results/best_plans.json]
        [--scenarios paper-3-e1,...] [--models DIR]

`--plans`: the best known plans ({scenario: {"actions": [...]}}); a scenario missing there gets
`solve_auto`'s plan in its deterministic budget. `--models`: checkpoints SCENARIO.pt to read
instead of the shipped ones (planner/models/). Prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.learning.dqn import DQNPolicy, cost_unit, greedy_episode  # noqa: E402
from planner.learning.train import demo_plan  # noqa: E402
from twin.env import encode_observation  # noqa: E402
from twin.model import Model  # noqa: E402
from twin.scenario import load_scenario  # noqa: E402

DEFAULT_SCENARIOS = (
    "paper-3-e1,paper-3-e2,paper-3-e4,paper-3-e8,paper-3-e16,paper-5-k0,paper-5-k1,paper-5-k2,"
    "paper-5-k3,paper-4-tau20,paper-4-tau30,paper-4-tau40,paper-4-tau50"
)
DEFAULT_PLANS = Path(__file__).resolve().parent / "results" / "best_plans.json"


def costs_to_go(model: Model, actions: list[int]) -> tuple[list, list[float]]:
    """States s(1).. up to arrival and the true cost-to-go (in G) from each, as the batched twin
    ends an episode: at arrival, whose slot pays the tail."""
    state = model.initial_state()
    states, costs = [state], []
    for action in actions:
        state, cost = model.step(state, action)
        arrived = model.arrived(state)
        costs.append(cost + (model.tail_cost(state) if arrived else 0.0))
        states.append(state)
        if arrived:
            break
    rest = [sum(costs[k:]) for k in range(len(costs))]
    return states[: len(costs)], rest


def q_values(policy: DQNPolicy, model: Model, state, unit: float) -> torch.Tensor:
    with torch.no_grad():
        obs = torch.from_numpy(encode_observation(model, state))[None]
        return policy.network(obs)[0] * unit


def analyse(name: str, plans: dict, models: Path | None) -> dict:
    model = Model(load_scenario(name))
    path = (models / f"{name}.pt") if models else None
    policy = DQNPolicy.from_checkpoint(path, model.scenario) if path else _shipped(name)
    from planner.learning.dqn import DQNConfig

    unit = cost_unit(model, DQNConfig.from_json(policy.metadata["config"]))
    greedy_g, greedy_actions = greedy_episode(policy.network, model)
    if name in plans:
        plan_actions, plan_g = demo_plan(model, str(plans[name]["_file"]))
    else:
        plan_actions, plan_g = demo_plan(model, "auto")
    plan_states, plan_rest = costs_to_go(model, plan_actions)
    greedy_states, greedy_rest = costs_to_go(model, greedy_actions)
    first = next(
        (k for k in range(min(len(plan_states), len(greedy_states))) if plan_actions[k] != greedy_actions[k]),
        None,
    )
    row = {"scenario": name, "dqn": greedy_g, "plan": plan_g, "first": None}
    if first is not None:
        q = q_values(policy, model, plan_states[first], unit)
        row.update(
            first=first + 1,
            q_greedy=float(q[greedy_actions[first]]),
            q_plan=float(q[plan_actions[first]]),
            true_greedy=greedy_rest[first],
            true_plan=plan_rest[first],
        )
    errors = []  # predicted minus true cost-to-go of the plan's action, in G
    for k, state in enumerate(plan_states):
        errors.append(float(q_values(policy, model, state, unit)[plan_actions[k]]) - plan_rest[k])
    row["q1_plan"] = errors[0] / plan_rest[0]
    row["mean_err"] = sum(abs(e) / plan_rest[0] for e in errors) / len(errors)
    row["over"] = sum(e > 0 for e in errors) / len(errors)
    return row


def _shipped(name: str) -> DQNPolicy:
    from planner.learning.dqn import load_shipped

    return load_shipped(name)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plans", type=Path, default=DEFAULT_PLANS)
    parser.add_argument("--scenarios", default=DEFAULT_SCENARIOS)
    parser.add_argument("--models", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    plans = {}
    if args.plans.exists():
        plans = {k: {**v, "_file": args.plans} for k, v in json.loads(args.plans.read_text()).items()}
    print(
        "| scenario | DQN G | best known G | DQN above | first slot that differs | Q(greedy) | Q(plan's) "
        "| true rest greedy | true rest plan | Q error at slot 1 | mean abs Q error on the plan (of G) | "
        "slots overestimated |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.scenarios.split(","):
        r = analyse(name, plans, args.models)
        above = 100.0 * (r["dqn"] - r["plan"]) / r["plan"]
        cells = [name, f"{r['dqn']:.6g}", f"{r['plan']:.6g}", f"{above:+.1f}%"]
        if r["first"] is None:
            cells += ["-"] * 5
        else:
            cells += [str(r["first"])] + [
                f"{r[k]:.1f}" for k in ("q_greedy", "q_plan", "true_greedy", "true_plan")
            ]
        cells += [f"{100 * r['q1_plan']:+.1f}%", f"{100 * r['mean_err']:.1f}%", f"{100 * r['over']:.0f}%"]
        print("| " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
