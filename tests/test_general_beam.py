"""The general beam: width 1 is the greedy rollout, a wider beam never plays worse than it, and
every schedule it returns is feasible and scored by the twin."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.learning.general import GeneralPolicy, StateEncoder, general_episode
from planner.learning.general_beam import general_beam
from planner.learning.general_numpy import NumpyGeneralNetwork
from twin.generator import GeneratorSettings, generate_scenario
from twin.model import Model

SMALL = GeneratorSettings(grid_max=7, nodes_max=4, tau_max=30)
POLICY = GeneralPolicy.from_checkpoint()  # the shipped model: the network the beam is for
FORWARD = NumpyGeneralNetwork(POLICY.network)


def small_model(seed: int) -> Model:
    return Model(generate_scenario(seed, SMALL))


def test_width_one_is_the_greedy_rollout():
    for seed in range(12):
        model = small_model(seed)
        greedy_g, greedy_actions = general_episode(POLICY.network, model)
        plan = general_beam(FORWARD, model, 1, keep_greedy=False)
        assert plan.actions == greedy_actions
        assert plan.sum_aoi == greedy_g


def test_width_one_is_the_greedy_rollout_on_a_large_field_from_a_mid_episode_state():
    model = Model(generate_scenario(2))  # 13 x 13, 7 nodes, tau 77
    _, actions = general_episode(FORWARD, model)
    states, _ = model.rollout(actions[:20])
    greedy_g, greedy_actions = general_episode(FORWARD, model, state=states[-1])
    plan = general_beam(FORWARD, model, 1, state=states[-1], keep_greedy=False)
    assert plan.actions == greedy_actions and plan.sum_aoi == greedy_g
    assert len(plan.actions) == model.tau - 20


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), width=st.sampled_from([2, 4, 8]))
def test_a_wider_beam_is_never_worse_than_the_greedy_rollout(seed, width):
    model = small_model(seed)
    greedy_g, _ = general_episode(FORWARD, model)
    plan = general_beam(FORWARD, model, width)
    assert plan.sum_aoi <= greedy_g
    assert plan.greedy_sum_aoi == greedy_g
    assert plan.sum_aoi == model.sum_aoi(plan.actions)  # its G is the twin's, every action feasible
    assert plan.source == ("beam" if plan.sum_aoi < greedy_g else "greedy")


def test_the_beam_is_deterministic_and_finds_better_plans_than_the_greedy_rollout():
    better = 0
    for seed in range(8):
        model = small_model(seed)
        first = general_beam(FORWARD, model, 8, encoder=StateEncoder(model))
        again = general_beam(POLICY.network, model, 8)  # the torch module: the same forward built
        assert first == again
        better += first.source == "beam"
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
