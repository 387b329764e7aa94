"""The general beam: width 1 is the greedy rollout, a wider beam never plays worse than it, and
every schedule it returns is feasible and scored by the twin."""

import json
import subprocess
import sys

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_cli import run
from test_general_numpy import random_states

from planner.learning.general import GeneralPolicy, StateEncoder, general_episode
from planner.learning.general_beam import general_beam, ranked_beam
from planner.learning.general_numpy import NumpyGeneralNetwork
from planner.policies.base import run_episode
from twin.generator import GeneratorSettings, generate_scenario
from twin.model import Model

SMALL = GeneratorSettings(grid_max=7, nodes_max=4, tau_max=30)
POLICY = GeneralPolicy.from_checkpoint()  # the shipped model: the network the beam is for
FORWARD = NumpyGeneralNetwork(POLICY.network)


def small_model(seed: int) -> Model:
    return Model(generate_scenario(seed, SMALL))


def test_the_probability_beam_of_width_one_is_the_greedy_rollout():
    for seed in range(12):
        model = small_model(seed)
        greedy_g, greedy_actions = general_episode(POLICY.network, model)
        actions = ranked_beam(FORWARD, StateEncoder(model), model.initial_state(), 1, "probability")
        assert actions == greedy_actions
        assert model.sum_aoi(actions) == greedy_g
        assert general_beam(FORWARD, model, 1) == general_beam(FORWARD, model, 1, rankings=())


def test_width_one_is_the_greedy_rollout_on_a_large_field_from_a_mid_episode_state():
    model = Model(generate_scenario(2))  # 13 x 13, 7 nodes, tau 77
    _, actions = general_episode(FORWARD, model)
    states, _ = model.rollout(actions[:20])
    greedy_g, greedy_actions = general_episode(FORWARD, model, state=states[-1])
    actions = ranked_beam(FORWARD, StateEncoder(model), states[-1], 1, "probability")
    assert actions == greedy_actions and len(actions) == model.tau - 20


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), width=st.sampled_from([2, 4, 8]))
def test_a_wider_beam_is_never_worse_than_the_greedy_rollout(seed, width):
    model = small_model(seed)
    greedy_g, _ = general_episode(FORWARD, model)
    plan = general_beam(FORWARD, model, width)
    assert plan.sum_aoi <= greedy_g
    assert plan.candidates["greedy"] == greedy_g
    assert plan.sum_aoi == model.sum_aoi(plan.actions)  # its G is the twin's, every action feasible
    assert plan.sum_aoi == min(plan.candidates.values()) == plan.candidates[plan.source]
    for rank_by in ("probability", "bound"):  # each beam's own schedule is feasible to the end
        actions = ranked_beam(FORWARD, StateEncoder(model), model.initial_state(), width, rank_by)
        assert model.sum_aoi(actions) == plan.candidates[rank_by]


def test_the_beam_is_deterministic_and_finds_better_plans_than_the_greedy_rollout():
    better = 0
    for seed in range(8):
        model = small_model(seed)
        first = general_beam(FORWARD, model, 8, encoder=StateEncoder(model))
        again = general_beam(POLICY.network, model, 8)  # the torch module: the same forward built
        assert first == again
        better += first.source != "greedy"
    assert better >= 2  # 8 widths of look-ahead do find what the greedy rollout misses


def test_the_batched_forward_scores_each_state_as_the_single_one():
    model = Model(generate_scenario(9))
    encoder = StateEncoder(model)
    _, actions = general_episode(FORWARD, model)
    states, _ = model.rollout(actions[:6])
    encoded = [encoder.encode(s) for s in states]
    batch = FORWARD.batch(*(np.stack(parts) for parts in zip(*encoded)))
    for got, parts in zip(batch, encoded):
        np.testing.assert_allclose(got, FORWARD(*parts), rtol=0, atol=1e-12)


def test_a_width_below_one_is_refused():
    model = small_model(0)
    try:
        general_beam(FORWARD, model, 0)
    except ValueError as exc:
        assert "at least 1" in str(exc)
    else:
        raise AssertionError("width 0 was accepted")


def test_the_policy_follows_its_beam_plan_and_the_greedy_network_off_it():
    model = small_model(3)
    beam = GeneralPolicy(POLICY.network, {}, beam_width=8)
    greedy = GeneralPolicy(POLICY.network, {})
    g, actions = run_episode(model, beam)
    assert (g, actions) == (beam.plan.sum_aoi, beam.plan.actions)
    assert g == general_beam(FORWARD, model, 8).sum_aoi
    # off the plan (a first action to another state): each decision there is the network's greedy one
    greedy.reset(model)
    beam.reset(model)
    start = model.initial_state()
    state = next(
        child
        for child in (model.step(start, a)[0] for a in model.feasible_actions(start))
        if child != beam._plan_states[1]
    )
    off_plan = 0
    while not model.done(state):
        on_plan = beam._plan_states[state.slot - 1] == state
        off_plan += not on_plan
        assert beam.act(state) == (beam.plan.actions[state.slot - 1] if on_plan else greedy.act(state))
        state, _ = model.step(state, beam.act(state))
    assert off_plan > 0


def test_the_cli_plans_with_the_general_beam_and_refuses_a_bad_width(capsys):
    code, out, _ = run(capsys, "eval", "paper-1-y5", "--policy", "general", "--json")
    assert code == 0 and json.loads(out)["sum_aoi_mean"] == 14  # the plan's (optimal); greedy: 16
    greedy = ["--general-beam", "1", "--general-polish", "0", "--json"]
    code, out, _ = run(capsys, "eval", "paper-1-y5", "--policy", "general", *greedy)
    assert code == 0 and json.loads(out)["sum_aoi_mean"] == 16
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "planner.cli",
            "eval",
            "paper-2",
            "--policy",
            "general",
            "--general-beam",
            "0",
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "--general-beam" in result.stderr


def test_the_rank_bound_of_a_few_rows_is_the_rank_bound():
    from planner.search.bounds import LowerBound, cost_units

    for seed in (2, 9, 17):
        model = Model(generate_scenario(seed))
        bound = LowerBound(model, cost_units(model)[0])
        rng = np.random.default_rng(seed)
        states = [s for s in random_states(model, rng, 60) if s.slot >= 2]
        for slot in sorted({s.slot for s in states}):
            rows = [s for s in states if s.slot == slot]
            cell = np.array([model.cell_index(s.cell) for s in rows])
            aoi = np.array([s.aoi for s in rows])
            battery = np.array([s.battery for s in rows])
            np.testing.assert_array_equal(
                bound.rank_of_rows(slot, cell, aoi, battery), bound.rank(slot, cell, aoi, battery)
            )


def test_the_polished_plan_is_flown_and_never_worse_than_the_beams():
    import torch

    from planner.learning.general import GeneralNetwork

    torch.manual_seed(0)
    untrained = GeneralNetwork()  # a poor plan: room for the local search
    forward = NumpyGeneralNetwork(untrained)
    better = 0
    for seed in range(6):
        model = small_model(seed)
        beam = general_beam(forward, model, 4)
        policy = GeneralPolicy(untrained, {}, beam_width=4, polish_states=3000)
        g, actions = run_episode(model, policy)  # flown in the checked twin
        assert (g, actions) == (policy.plan.sum_aoi, policy.plan.actions)
        assert g <= beam.sum_aoi and policy.plan.candidates["local search"] == g
        better += g < beam.sum_aoi
    assert better > 0  # the search does find better plans than the beam's


def test_a_negative_or_absurd_polish_is_refused_in_one_line(capsys):
    for value in ("-1", "100000000000"):
        code, _, err = run(capsys, "eval", "paper-2", "--policy", "general", "--general-polish", value)
        assert code == 2 and "--general-polish" in err and err.strip().count("\n") == 0
