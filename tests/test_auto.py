"""`auto`: never fails, never worse than its candidates, never below the optimum; the local search,
the tours, replanning off the plan, the deterministic budget, and the size and input guards."""

import math
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from test_baselines import small_scenarios

from planner.policies.auto import AutoPolicy
from planner.search import local
from planner.search.auto import fallback_plan, solve_auto
from planner.search.bounds import cost_units
from planner.search.local import corridor_model, improve, route_cells
from planner.search.solver import solve_exact
from planner.search.tours import tour_seeds
from twin.model import Model, table_bytes
from twin.scenario import ScenarioError, load_scenario, scenario_from_dict

PLANNER = [sys.executable, "-m", "planner.cli"]


def g_of(model: Model, actions: list[int]) -> float:
    return model.sum_aoi(actions)  # checked replay: raises on any infeasible action


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios())
def test_auto_is_feasible_never_below_the_optimum_and_never_above_its_fallback(scenario):
    model = Model(scenario)
    auto = solve_auto(model, seconds=0.5)
    optimum = solve_exact(model).sum_aoi
    assert g_of(model, auto.actions) == pytest.approx(auto.sum_aoi)
    assert auto.sum_aoi >= optimum - 1e-9
    assert auto.sum_aoi <= g_of(model, fallback_plan(model, model.initial_state())) + 1e-9
    if auto.solution.optimal:
        assert auto.sum_aoi == pytest.approx(optimum)


def test_auto_proves_the_paper_2_optimum_and_says_why():
    auto = solve_auto(Model(load_scenario("paper-2")), seconds=5)
    assert auto.sum_aoi == 82 and auto.solution.optimal
    assert "exact" in auto.reason
    assert auto.candidates["fallback"] > 82


def test_a_seed_better_than_every_search_wins_and_is_named():
    model = Model(load_scenario("paper-4-tau20"))
    optimum = solve_exact(model)
    auto = solve_auto(model, seconds=0.2, seeds={"given": optimum.actions})
    assert auto.sum_aoi == pytest.approx(optimum.sum_aoi)
    assert auto.candidates["given"] == pytest.approx(optimum.sum_aoi)


def test_todays_beam_search_is_a_candidate_where_it_fits_so_auto_is_never_worse(monkeypatch):
    import planner.search.auto as auto_module
    from planner.search.solver import solve_beam

    # auto's own beam kept to width 2 (never exhaustive here) and today's beam predicted to fit
    monkeypatch.setattr(auto_module, "BEAM_WIDTH_START", 2)
    monkeypatch.setattr(auto_module, "BEAM_WIDTH_MAX", 2)
    monkeypatch.setattr(auto_module, "FULL_BEAM_SHARE_OF_LEFT", math.inf)
    model = Model(load_scenario("paper-4-tau10"))
    beam = solve_beam(model)
    auto = solve_auto(model, seconds=30)
    assert auto.candidates["beam 3000"] == pytest.approx(beam.sum_aoi)
    assert auto.sum_aoi <= beam.sum_aoi + 1e-9


def test_a_budget_too_small_for_todays_beam_leaves_it_out():
    model = Model(load_scenario("paper-4-tau20"))  # today's beam: seconds here
    auto = solve_auto(model, seconds=0.5)
    assert "beam 3000" not in auto.candidates


def test_the_deterministic_budget_gives_the_same_plan_twice():
    model = Model(load_scenario("paper-4-tau20"))
    first, second = solve_auto(model, seconds=None), solve_auto(model, seconds=None)
    assert first.actions == second.actions and first.sum_aoi == second.sum_aoi


def test_local_search_strictly_improves_a_poor_plan_and_keeps_it_feasible():
    model = Model(load_scenario("paper-4-tau20"))
    start = model.initial_state()
    seed = fallback_plan(model, start)
    result = improve(model, start, seed, state_budget=100_000)
    assert result.improvements > 0
    assert g_of(model, result.actions) == pytest.approx(result.sum_aoi)
    assert result.sum_aoi < g_of(model, seed)


def test_restarts_alone_reach_the_optimum_and_each_improvement_is_strict():
    # without corridor windows the local search is the schedule alone and the restarts (the beam over
    # the whole twin from the plan's state in a slot, pruned by the best G less the prefix's cost)
    model = Model(load_scenario("paper-4-tau10"))
    start = model.initial_state()
    seed = fallback_plan(model, start)
    assert [w[2] for w in local._windows(start.slot, model.tau, radii=())] == [0] + [None] * 8
    seen = []
    result = improve(model, start, seed, state_budget=200_000, progress=seen.append, radii=())
    assert result.improvements == len(seen) > 0
    assert all(later < earlier for earlier, later in zip([g_of(model, seed)] + seen, seen))
    assert g_of(model, result.actions) == pytest.approx(solve_exact(model).sum_aoi)  # 20.67


def test_the_exploration_options_change_the_windows():
    # best_plans.py --polish-*: other restart slots, radii and window lengths than auto's
    default = local._windows(1, 40)
    varied = local._windows(1, 40, scale=2, starts=20, radii=(2, 5), fractions=(0.125,))
    assert sum(w[2] is None for w in default) == 8 and sum(w[2] is None for w in varied) == 20
    assert {w[2] for w in varied} == {0, None, 2, 5} and {w[3] for w in varied} == {None, 800}
    assert max(w[1] - w[0] + 1 for w in varied if w[2]) == 5  # windows of an eighth of 40 slots


def test_a_window_after_the_first_slot_must_beat_the_best_less_its_prefix():
    model = Model(load_scenario("paper-4-tau20"))
    weights, unit, _ = cost_units(model)
    plan = fallback_plan(model, model.initial_state())
    states, _ = model.rollout(plan, model.initial_state())
    prefix_units = local._cost_units_of(states[:7], weights)
    rest_units = local._cost_units_of(states[7:-1], weights)
    # the plan's own rest costs exactly the target: only a strictly better rest is returned
    assert local._target(model.sum_aoi(plan), unit, True, prefix_units) == rest_units


def test_a_plan_lies_in_its_own_corridor():
    model = Model(load_scenario("paper-4-tau20"))
    start = model.initial_state()
    plan = fallback_plan(model, start)
    route = route_cells(model, start, plan)
    for radius in (0, 2):
        restricted = corridor_model(model, 1, route, 5, 12, radius)
        state = start
        for action in plan:
            if model.arrived(state) or model.done(state):
                break
            move, _ = model.decode_action(action)
            assert restricted.move_feasible[state.slot, model.cell_index(state.cell), move]
            state, _ = model.step(state, action)
    # radius 0 outside the window: only the plan's own cell is allowed there
    restricted = corridor_model(model, 1, route, 5, 12, 2)
    assert restricted.move_feasible[1, route[0]].sum() == 1


def test_tour_plans_are_feasible_and_end_at_the_final_cell():
    model = Model(load_scenario("paper-4-tau60"))
    seeds = tour_seeds(model, model.initial_state())
    assert seeds and [s.sum_aoi for s in seeds] == sorted(s.sum_aoi for s in seeds)
    for seed in seeds:
        states, _ = model.rollout(seed.actions)
        assert states[-1].cell == model.scenario.final
        assert g_of(model, seed.actions) == pytest.approx(seed.sum_aoi)


def test_the_auto_policy_replans_from_a_state_off_its_plan():
    model = Model(load_scenario("paper-4-tau20"))
    policy = AutoPolicy(0.5, replan_seconds=0.2)
    policy.reset(model)
    assert policy.plans == 1
    first = policy.solution.actions[0]
    state, _ = model.step(model.initial_state(), first)
    # a state the plan did not predict: the vehicle flew another way
    other = next(
        a
        for a in model.feasible_actions(model.initial_state())
        if model.decode_action(a)[0] != model.decode_action(first)[0]
    )
    off, _ = model.step(model.initial_state(), other)
    action = policy.act(off)
    assert policy.plans == 2
    assert model.why_infeasible(off, action) is None


def test_the_time_spent_loading_candidates_comes_out_of_the_first_plans_budget(monkeypatch):
    import planner.policies.auto as policy_module

    budgets = []
    real = policy_module.solve_auto
    monkeypatch.setattr(
        policy_module, "solve_auto", lambda *a, **k: budgets.append(k["seconds"]) or real(*a, **k)
    )
    model = Model(load_scenario("paper-4-tau10"))
    # the budget began 0.5 s ago (a DQN loading), or 1.5 s ago (the searches keep half), or now
    for spent_s in (0.5, 1.5, None):
        started = None if spent_s is None else time.perf_counter() - spent_s
        AutoPolicy(2.0, budget_started=started).reset(model)
    assert 1.4 < budgets[0] <= 1.5
    assert budgets[1] == pytest.approx(1.0)
    assert 1.9 < budgets[2] <= 2.0


# --- size and input guards -------------------------------------------------------------------------


def field(grid_size: int, tau: int, nodes: int, **node) -> dict:
    return {
        "name": "big",
        "grid_size": grid_size,
        "cell_size_m": 50,
        "height_m": 100,
        "start": [0, 0],
        "final": [grid_size - 1, 0],
        "tau": tau,
        "nodes": [
            {"cell": [k % grid_size, (3 * k) % grid_size], "battery_quanta": 100, **node}
            for k in range(nodes)
        ],
    }


@pytest.mark.parametrize(
    "data, named",
    [
        (field(100_000, 200_000, 3), "100000 x 100000 grid"),
        (field(3000, 3000, 4), "3000 x 3000 grid"),
        (field(15, 60, 2, aoi_max=10**9), "A_max up to 1,000,000,000"),
        (field(15, 60, 2, battery_quanta=10**12), "e_max up to 1,000,000,000,000"),
    ],
)
def test_a_scenario_too_large_is_refused_before_any_table_naming_size_and_memory(data, named):
    scenario = scenario_from_dict(data)
    started = time.perf_counter()
    with pytest.raises(ScenarioError, match="too large to plan here") as info:
        Model(scenario)
    assert time.perf_counter() - started < 1.0
    assert named in str(info.value) and "iB of tables" in str(info.value)


def test_realistic_sizes_work_50_by_50_with_20_nodes_and_tau_300():
    scenario = scenario_from_dict(field(50, 300, 20))
    assert table_bytes(scenario) < 1 << 30
    model = Model(scenario)
    auto = solve_auto(model, seconds=2)
    assert g_of(model, auto.actions) == pytest.approx(auto.sum_aoi)


@pytest.mark.parametrize(
    "content, message",
    [
        (bytes(range(256)) * 4, "not a text file (it holds NUL bytes)"),
        ("name: caf\u00e9\n".encode("latin-1"), "not a text file: byte 0xe9 at offset 9 is not UTF-8"),
    ],
)
def test_a_file_that_is_not_text_is_one_line_and_exit_2(tmp_path, content, message):
    path = tmp_path / "scenario.yaml"
    path.write_bytes(content)
    with pytest.raises(ScenarioError, match="not a text file"):
        load_scenario(str(path))
    started = time.perf_counter()
    result = subprocess.run(PLANNER + ["solve", str(path)], capture_output=True, text=True, timeout=60)
    assert time.perf_counter() - started < 5.0
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and message in result.stderr


def test_a_huge_scenario_file_is_not_read(tmp_path):
    path = tmp_path / "big.yaml"
    with open(path, "wb") as f:
        f.truncate(2 << 20)
    with pytest.raises(ScenarioError, match="at most 1,048,576 bytes"):
        load_scenario(str(path))


def test_the_cli_refuses_a_too_large_grid_in_one_line_within_5_s(tmp_path):
    path = tmp_path / "huge.yaml"
    path.write_text(yaml.safe_dump(field(100_000, 200_000, 3)))
    started = time.perf_counter()
    result = subprocess.run(
        PLANNER + ["fly", str(path), "--twin"], capture_output=True, text=True, timeout=60
    )
    assert time.perf_counter() - started < 5.0
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert "too large to plan here" in result.stderr


def test_the_issue_fields_load_and_fit():
    for name in ("examples/field-15x15.yaml", "examples/field-30x30.yaml"):
        scenario = load_scenario(name)
        assert table_bytes(scenario) < 1 << 30
        np.testing.assert_equal(Model(scenario).num_nodes, len(scenario.nodes))


def test_the_exact_search_gives_up_past_its_state_budget():
    from planner.search.solver import SolverTimeout

    model = Model(load_scenario("paper-4-tau30"))
    with pytest.raises(SolverTimeout, match="more than 1,000 states"):
        solve_exact(model, upper_bound=200.0, state_budget=1_000)
