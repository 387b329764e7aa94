"""The numpy forward of the general network gives the torch forward's scores, whatever its sizes."""

import numpy as np
import pytest
import torch

from planner.learning.general import (
    SHIPPED_GENERAL,
    GeneralConfig,
    GeneralNetwork,
    GeneralPolicy,
    StateEncoder,
    load_general,
    state_tensors,
)
from planner.learning.general_numpy import NumpyGeneralNetwork
from planner.policies.base import run_episode
from twin.generator import generate_scenario
from twin.model import Model

ATOL = 1e-5
# The numpy forward runs in float64: against torch's float64 forward only rounding differs
ATOL_FLOAT64 = 1e-9


def random_states(model: Model, rng: np.random.Generator, count: int) -> list:
    """States of random feasible walks from s(1), mid-episode ones included."""
    states, state = [], model.initial_state()
    while len(states) < count:
        if model.done(state) or model.arrived(state):
            state = model.initial_state()
        states.append(state)
        state, _ = model.step(state, int(rng.choice(np.flatnonzero(model.action_mask(state)))))
    return states


def float64_copy(network: GeneralNetwork) -> GeneralNetwork:
    copy = GeneralNetwork(network.config)
    copy.load_state_dict(network.state_dict())
    return copy.double().eval()


def assert_same_scores(network: GeneralNetwork, seeds: range) -> None:
    """Within rounding of torch's float64 forward, and within float32's rounding of the float32
    forward (1e-5 of the largest score's magnitude, at least 1e-5)."""
    network.eval()
    fast = NumpyGeneralNetwork(network)
    exact = float64_copy(network)
    rng = np.random.default_rng(0)
    for seed in seeds:
        model = Model(generate_scenario(seed))
        encoder = StateEncoder(model)
        for state in random_states(model, rng, 12):
            inputs = state_tensors(encoder, state)
            with torch.inference_mode():
                expected = network(*inputs)[0].numpy()
                expected64 = exact(*(x if x.dtype == torch.bool else x.double() for x in inputs))[0].numpy()
            got = fast(*encoder.encode(state))
            assert got.shape == expected.shape == (5, model.num_nodes + 1)
            np.testing.assert_allclose(got, expected64, rtol=0, atol=ATOL_FLOAT64)
            scale = max(1.0, float(np.abs(expected).max()))
            np.testing.assert_allclose(got, expected, rtol=0, atol=ATOL * scale)


@pytest.mark.parametrize(
    "config", [GeneralConfig(), GeneralConfig(width=16, heads=2, layers=1), GeneralConfig(width=48, layers=3)]
)
def test_the_numpy_forward_scores_as_the_torch_forward_on_generated_states(config):
    torch.manual_seed(3)
    network = GeneralNetwork(config)
    with torch.no_grad():  # larger weights than the default init: scores far from 0 as well
        for p in network.parameters():
            p.mul_(2.0)
    assert_same_scores(network, range(6))


@pytest.mark.skipif(not SHIPPED_GENERAL.exists(), reason="no shipped general model")
def test_the_numpy_forward_scores_as_the_torch_forward_with_the_shipped_weights():
    network, _ = load_general(SHIPPED_GENERAL)
    assert_same_scores(network, range(20, 26))


def test_the_policy_plays_the_torch_networks_greedy_choices():
    torch.manual_seed(5)
    network = GeneralNetwork().eval()
    model = Model(generate_scenario(7))
    _, actions = run_episode(model, GeneralPolicy(network, {}))
    encoder, state = StateEncoder(model), model.initial_state()
    for action in actions:
        if not model.arrived(state):
            with torch.inference_mode():
                scores = network(*state_tensors(encoder, state)).reshape(-1).numpy()
            assert action == int(np.where(model.action_mask(state), scores, np.inf).argmin())
        state, _ = model.step(state, action)


def test_the_policy_plays_the_new_weights_after_the_network_trains():
    torch.manual_seed(6)
    network = GeneralNetwork()
    policy = GeneralPolicy(network, {})
    model = Model(generate_scenario(8))
    policy.reset(model)
    state = model.initial_state()
    optimizer = torch.optim.SGD(network.parameters(), lr=0.02)
    with torch.no_grad():
        before = network(*state_tensors(StateEncoder(model), state)).reshape(-1)
    target = torch.randn_like(before)  # a step toward other scores: other choices
    ((network(*state_tensors(StateEncoder(model), state)).reshape(-1) - target) ** 2).sum().backward()
    optimizer.step()
    policy.reset(model)
    encoder = StateEncoder(model)
    with torch.inference_mode():
        after = network(*state_tensors(encoder, state))[0].numpy()
    assert not np.allclose(after.reshape(-1), before.numpy(), atol=1e-3)
    np.testing.assert_allclose(policy._forward(*encoder.encode(state)), after, rtol=0, atol=ATOL)


def test_a_module_the_numpy_forward_does_not_know_is_refused():
    network = GeneralNetwork()
    network.uav_in = torch.nn.Sequential(torch.nn.Linear(10, 32), torch.nn.GELU())
    with pytest.raises(TypeError, match="GELU"):
        NumpyGeneralNetwork(network)
