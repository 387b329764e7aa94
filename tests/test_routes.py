"""The route search (planner/search/routes.py): the per-node schedule DP is exact, a route's schedule
replays in the twin to the G it claims, and the annealing only returns feasible, no-worse plans."""

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from planner.search.routes import (
    RouteScorer,
    anneal_route,
    anneal_waypoints,
    node_schedule,
    plan_waypoints,
    route_moves,
    schedule_on_route,
    tour_search,
    waypoint_moves,
)
from planner.search.solver import solve_exact
from planner.search.tours import tour_seeds
from twin.model import Model
from twin.scenario import load_scenario

BEST_PLANS = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "best_plans.json"


def _brute_force(quanta, battery, first_run, run):
    t_len, best = len(quanta), int(first_run[len(quanta)])
    for k in range(1, t_len + 1):
        for slots in itertools.combinations(range(1, t_len + 1), k):
            if sum(quanta[v - 1] for v in slots) > battery:
                continue
            cost = first_run[slots[0]] + sum(run[b - a] for a, b in zip(slots, slots[1:]))
            best = min(best, int(cost + run[t_len - slots[-1]]))
    return best


@pytest.mark.parametrize("seed", range(6))
def test_the_node_dp_is_the_brute_force_optimum(seed):
    rng = np.random.default_rng(seed)
    t_len, battery, cap, a0 = 9, int(rng.integers(3, 15)), int(rng.integers(3, 6)), int(rng.integers(1, 4))
    quanta = rng.integers(1, 8, size=t_len)
    run = np.concatenate([[0], np.cumsum(np.minimum(np.arange(1, t_len + 1), cap))])
    first_run = np.concatenate([[0], np.cumsum(np.minimum(np.arange(a0, a0 + t_len), cap))])
    value, slots = node_schedule(quanta, battery, first_run, run)
    assert value == _brute_force(list(quanta), battery, first_run, run)
    assert sum(quanta[v - 1] for v in slots) <= battery  # the slots it returns pay for themselves


def test_the_optimal_plans_route_gets_the_optimum_back():
    model = Model(load_scenario("paper-2"))
    optimum = solve_exact(model)
    actions, value = schedule_on_route(model, model.initial_state(), route_moves(model, optimum.actions))
    assert model.sum_aoi(actions) == pytest.approx(value)  # the twin replays (and checks) it
    assert value == pytest.approx(optimum.sum_aoi)


def test_a_stored_plans_route_schedules_no_worse_and_replays():
    model = Model(load_scenario("paper-5-k4"))
    stored = json.loads(BEST_PLANS.read_text())["paper-5-k4"]
    actions, value = schedule_on_route(model, model.initial_state(), route_moves(model, stored["actions"]))
    assert model.sum_aoi(actions) == pytest.approx(value)
    assert value <= stored["sum_aoi"] + 1e-6
    assert route_moves(model, actions) == route_moves(model, stored["actions"])  # the same route


def test_a_route_that_misses_the_final_cell_is_refused():
    model = Model(load_scenario("paper-2"))
    scorer = RouteScorer(model, model.initial_state())
    assert scorer.score([4] * model.tau) is None  # staying at L_i never reaches L_f


def test_annealing_returns_a_feasible_plan_no_worse_than_its_start():
    model = Model(load_scenario("paper-5-k4"))
    start = json.loads(BEST_PLANS.read_text())["paper-5-k4"]["actions"]
    found = anneal_route(model, model.initial_state(), start, seconds=60, evaluations=40, seed=1)
    assert found.evaluations == 40
    assert model.sum_aoi(found.actions) == pytest.approx(found.sum_aoi)  # replayed, each action checked
    assert found.sum_aoi <= model.sum_aoi(start) + 1e-6


def test_waypoint_tours_replay_to_their_g_best_first():
    model = Model(load_scenario("paper-2"))
    tours = tour_search(model, model.initial_state(), keep=2)
    assert tours
    values = [value for value, *_ in tours]
    assert values == sorted(values)
    optimum = solve_exact(model).sum_aoi
    for value, actions, label, _ in tours:
        assert model.sum_aoi(actions) == pytest.approx(value), label  # replayed, each action checked
        assert value >= optimum - 1e-9


def test_tour_seeds_scheduled_node_by_node_are_no_worse_and_replay():
    model = Model(load_scenario("paper-5-k4"))
    beam = tour_seeds(model, model.initial_state())
    both = tour_seeds(model, model.initial_state(), node_schedules=True)
    # where the batteries bind the beam on a fixed route spends them early (measured: 1237 vs 901.67)
    assert both[0].sum_aoi < beam[0].sum_aoi - 1.0
    assert model.sum_aoi(both[0].actions) == pytest.approx(both[0].sum_aoi)


@pytest.mark.parametrize("name", ["paper-4-tau90", "paper-5-k4", "paper-3-e64"])
def test_a_plans_waypoints_fly_its_route(name):
    model = Model(load_scenario(name))
    stored = json.loads(BEST_PLANS.read_text())[name]["actions"]
    scorer = RouteScorer(model, model.initial_state())
    points = plan_waypoints(model, model.initial_state(), stored)
    moves = waypoint_moves(points)
    moves += [4] * (scorer.t_len - len(moves))  # stays after the arrival
    assert np.array_equal(scorer.cells(moves), scorer.cells(route_moves(model, stored)[: scorer.t_len]))
    assert len(points) < model.tau // 2  # corners and stays, not every cell


def test_waypoint_annealing_from_another_horizon_gives_a_feasible_plan():
    model, source = Model(load_scenario("paper-4-tau90")), Model(load_scenario("paper-4-tau80"))
    stored = json.loads(BEST_PLANS.read_text())["paper-4-tau80"]["actions"]
    points = plan_waypoints(source, source.initial_state(), stored)
    found = anneal_waypoints(model, model.initial_state(), points, seconds=60, evaluations=15, seed=2)
    assert found.evaluations == 15
    assert len(found.actions) == model.tau
    assert model.sum_aoi(found.actions) == pytest.approx(found.sum_aoi)  # replayed, each action checked
