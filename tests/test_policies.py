"""Every policy only takes feasible actions and ends at L_f; the exact solver is exact; Theorem 1
brackets them all."""

import functools

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.policies.base import run_episode
from planner.policies.baselines import make_policy
from planner.search.solver import solve_beam, solve_exact
from twin.model import Model, theorem1_bounds
from twin.scenario import load_scenario, scenario_from_dict


def brute_force(model: Model) -> float:
    """min G by plain exhaustive recursion over A(s(n)): no pruning, no bounds."""

    @functools.cache
    def best(state):
        if model.done(state):
            return 0.0
        return min(
            cost + best(nxt)
            for nxt, cost in (model.step(state, a, check=False) for a in model.feasible_actions(state))
        )

    return best(model.initial_state())


@st.composite
def small_scenarios(draw, identical: bool = False):
    g = draw(st.integers(3, 5))
    m = draw(st.integers(1, 3))
    cell = st.tuples(st.integers(0, g - 1), st.integers(0, g - 1)).map(list)
    start, final = draw(cell), draw(cell)
    distance = abs(start[0] - final[0]) + abs(start[1] - final[1])
    battery = draw(st.integers(0, 12))
    nodes = [
        {
            "cell": draw(cell),
            "battery_quanta": battery if identical else draw(st.integers(0, 12)),
            "aoi_max": 6 if identical else draw(st.integers(1, 6)),
        }
        for _ in range(m)
    ]
    if not identical:
        for node in nodes:
            node["weight"] = draw(st.sampled_from([0.25, 0.5, 1.0, 2.0]))
    return scenario_from_dict(
        {
            "grid_size": g,
            "cell_size_m": 100,
            "height_m": 100,
            "start": start,
            "final": final,
            "tau": draw(st.integers(max(distance, 1), max(distance, 1) + 4)),
            "nodes": nodes,
            "initial_aoi": 1,
        }
    )


@pytest.mark.parametrize(
    "name, optimum",
    [
        ("paper-1-y5", 14),
        ("paper-1-y6", 15),
        ("paper-1-y7", 18),
        ("paper-1-y8", 22),
        ("paper-1-y9", 30),
        ("paper-1-y10", 31),
        ("paper-2", 82),
    ],
)
def test_exact_optima_of_scenarios_1_and_2(name, optimum):
    solution = solve_exact(Model(load_scenario(name)))
    assert solution.optimal and solution.sum_aoi == optimum
    assert Model(load_scenario(name)).sum_aoi(solution.actions) == optimum


def test_the_paper_2_optimum_updates_node_1_from_2_8_and_node_2_from_8_8():
    model = Model(load_scenario("paper-2"))
    states, _ = model.rollout(solve_exact(model).actions)
    updates = [
        (model.decode_action(a)[1], s.cell)
        for s, a in zip(states, solve_exact(model).actions)
        if model.decode_action(a)[1]
    ]
    assert updates == [(1, (2, 8)), (2, (8, 8))]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario=small_scenarios())
def test_the_exact_solver_agrees_with_brute_force_and_beam_never_beats_it(scenario):
    model = Model(scenario)
    exact = solve_exact(model)
    assert exact.sum_aoi == pytest.approx(brute_force(model), abs=1e-9)
    assert model.sum_aoi(exact.actions) == pytest.approx(exact.sum_aoi, abs=1e-9)
    assert solve_beam(model, width=8).sum_aoi >= exact.sum_aoi - 1e-9


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario=small_scenarios(identical=True), seed=st.integers(0, 2**16))
def test_every_policy_is_feasible_ends_at_l_f_and_lies_within_theorem_1(scenario, seed):
    model = Model(scenario)
    lo, hi = theorem1_bounds(scenario.num_nodes, scenario.tau, 6)
    for name in ("distance", "random", "exact", "beam"):
        policy = make_policy(name)
        sum_aoi, actions = run_episode(model, policy, seed=seed)  # checked steps: raises if not
        states, _ = model.rollout(actions)
        assert states[-1].cell == scenario.final, name
        assert len(actions) == scenario.tau
        assert lo - 1e-9 <= sum_aoi <= hi + 1e-9, name


def test_exact_reaches_the_theorem_1_minimum_when_nothing_binds():
    scenario = scenario_from_dict(
        {
            "grid_size": 3,
            "cell_size_m": 100,
            "height_m": 100,
            "start": [0, 0],
            "final": [2, 0],
            "tau": 9,
            "nodes": [{"cell": [0, 0], "battery_quanta": 1000, "aoi_max": 50}] * 3,
        }
    )
    assert solve_exact(Model(scenario)).sum_aoi == pytest.approx(theorem1_bounds(3, 9, 50)[0])


@pytest.mark.parametrize("name", ["paper-2", "paper-4-tau30"])
def test_baselines_never_beat_the_exact_optimum(name):
    model = Model(load_scenario(name))
    optimum = solve_exact(model, time_limit_s=60).sum_aoi
    assert run_episode(model, make_policy("distance"))[0] >= optimum
    assert min(run_episode(model, make_policy("random"), seed=k)[0] for k in range(20)) >= optimum


def test_unknown_policy_names_the_known_ones():
    with pytest.raises(ValueError, match="distance"):
        make_policy("greedy")
