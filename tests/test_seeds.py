"""Seeds from a neighbouring horizon: every retimed route is a feasible plan for the new tau."""

import json

import pytest
from test_baselines import paper

from planner.search.local import route_cells
from planner.search.seeds import retimed_routes
from twin.model import IDLE

PLAN = "benchmarks/results/best_plans.json"


@pytest.mark.parametrize("target", ["paper-4-tau20", "paper-4-tau40"])
def test_retimed_routes_of_the_tau30_plan_are_feasible_and_change_only_their_segment(target):
    source, model = paper("paper-4-tau30"), paper(target)
    with open(PLAN) as f:
        actions = json.load(f)["paper-4-tau30"]["actions"]
    route = list(route_cells(source, source.initial_state(), actions))
    seeds = list(retimed_routes(model, source, actions))
    assert {seed.kind for seed in seeds} == ({"cut"} if model.tau < source.tau else {"twice", "hover"})
    for seed in seeds:
        plan, i, d = seed.actions, seed.index, seed.length
        assert len(plan) == model.tau
        model.sum_aoi(plan)  # a checked replay: every move and update is feasible
        cells = list(route_cells(model, model.initial_state(), plan))
        if seed.kind == "cut":
            assert route[i] == route[i + d] and cells == route[:i] + route[i + d :]
        elif seed.kind == "twice":
            assert route[i] == route[i + d] and cells[: len(route) + d] == route[: i + d] + route[i:]
        else:
            assert cells[: len(route) + d] == route[:i] + [route[i]] * d + route[i:]
            assert all(model.decode_action(a)[0] == IDLE for a in plan[i : i + d])
