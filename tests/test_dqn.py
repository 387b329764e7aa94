"""The DQN learner's core (target, masking, exploration, replay memory) and its checkpoints."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from dqn_reference import FieldReplay, fill_at_random, reference_update
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from planner.learning.checkpoint import SHIPPED_DIR, CheckpointError, load_tensors, save_checkpoint
from planner.learning.dqn import (
    DQNConfig,
    DQNPolicy,
    Learner,
    NStepWindow,
    QNetwork,
    ReplayMemory,
    build_network,
    greedy_episode,
    make_dqn_policy,
    masked_argmin,
    td_target,
)
from planner.policies.base import run_episode
from twin.env import OBS_VERSION
from twin.model import Model
from twin.scenario import PRESETS


def table_network(q_rows: list[list[float]]) -> QNetwork:
    """A network whose Q(s) is row s of `q_rows` for the one-hot observation of state s."""
    q = torch.tensor(q_rows, dtype=torch.float32)
    net = QNetwork(np.ones(q.shape[0], dtype=np.float32), q.shape[1], hidden_sizes=())
    with torch.no_grad():
        net.layers[0].weight.copy_(q.T)
        net.layers[0].bias.zero_()
    return net


def one_hot(states: list[int], size: int) -> torch.Tensor:
    return torch.eye(size)[states]


# Next states 0, 1, 2 (one-hot) and the Q of their four actions under each network.
ONLINE = table_network([[0.5, 3.0, 1.0, 2.0], [4.0, 1.5, 0.25, 9.0], [1.0, 1.0, 1.0, 1.0]])
TARGET = table_network([[8.0, 0.75, 6.0, 2.5], [0.5, 2.0, 7.0, 3.0], [5.0, 5.0, 5.0, 5.0]])
NEXT_MASK = torch.tensor(
    [
        [False, True, True, True],  # the online argmin 0 is masked
        [True, True, False, True],  # the online argmin 2 is masked
        [False, False, False, False],
    ]
)  # terminal: no feasible action
COSTS = torch.tensor([1.0, 2.0, 3.0])
DONES = torch.tensor([0.0, 0.0, 1.0])


def test_double_dqn_target_values_the_online_feasible_argmin_with_the_target_network():
    target = td_target(ONLINE, TARGET, COSTS, one_hot([0, 1, 2], 3), NEXT_MASK, DONES, gamma=1.0)
    # row 0: online feasible argmin is action 2 (1.0), target Q 6.0; row 1: action 1 (1.5) -> 2.0
    assert target.tolist() == [1.0 + 6.0, 2.0 + 2.0, 3.0]


def test_plain_dqn_target_is_the_target_networks_feasible_min():
    target = td_target(
        ONLINE, TARGET, COSTS, one_hot([0, 1, 2], 3), NEXT_MASK, DONES, gamma=1.0, double_dqn=False
    )
    # row 0: min of 0.75, 6.0, 2.5 (8.0 masked); row 1: min of 0.5, 2.0, 3.0 (7.0 masked)
    assert target.tolist() == [1.0 + 0.75, 2.0 + 0.5, 3.0]


def test_target_discounts_the_next_term_by_gamma():
    target = td_target(ONLINE, TARGET, COSTS, one_hot([0, 1, 2], 3), NEXT_MASK, DONES, gamma=0.5)
    assert target.tolist() == [1.0 + 3.0, 2.0 + 1.0, 3.0]


def test_terminal_row_is_its_cost_whatever_the_next_state():
    dones = torch.ones(3)
    target = td_target(ONLINE, TARGET, COSTS, one_hot([0, 1, 2], 3), NEXT_MASK, dones, gamma=1.0)
    assert target.tolist() == [1.0, 2.0, 3.0]


@settings(max_examples=200, deadline=None)
@given(
    st.integers(1, 12).flatmap(
        lambda n: st.tuples(
            st.lists(st.floats(-100, 100, width=32), min_size=n, max_size=n),
            st.lists(st.booleans(), min_size=n, max_size=n).filter(any),
        )
    )
)
def test_masked_argmin_is_the_least_feasible_q(row):
    q_values, feasible = row
    q = torch.tensor([q_values])
    action = int(masked_argmin(q, torch.tensor([feasible]))[0])
    assert feasible[action]
    assert q_values[action] == min(v for v, f in zip(q_values, feasible) if f)


def learner_for(name: str, **overrides) -> tuple[Model, Learner]:
    model = Model(PRESETS[name])
    config = replace(DQNConfig(), buffer_size=16, batch_size=4, **overrides)
    return model, Learner(model, config, seed=0, device=torch.device("cpu"))


def test_exploring_actions_are_uniform_over_the_feasible_ones_only():
    model, learner = learner_for("paper-2")
    mask = torch.zeros((4000, model.num_actions), dtype=torch.bool)
    feasible = [0, 4, 9, 14]
    mask[:, feasible] = True
    actions, explored = learner.act(torch.zeros((4000, 7)), mask, epsilon=1.0)
    counts = torch.bincount(actions, minlength=model.num_actions)
    assert torch.nonzero(counts).flatten().tolist() == feasible
    assert counts[feasible].min() > 900  # 1000 expected each
    greedy, _ = learner.act(torch.zeros((4000, 7)), mask, epsilon=0.0)
    assert torch.equal(explored, actions != greedy)


def test_greedy_actions_are_the_masked_argmin():
    model, learner = learner_for("paper-2")
    obs = torch.rand((50, 7)) * 5
    mask = torch.rand((50, model.num_actions)) < 0.5
    mask[:, 0] = True
    with torch.no_grad():
        q = learner.online(obs)
    expected = q.masked_fill(~mask, torch.inf).argmin(dim=1)
    actions, explored = learner.act(obs, mask, epsilon=0.0)
    assert torch.equal(actions, expected)
    assert not explored.any()


def transitions(start: int, k: int, obs_size: int = 2, num_actions: int = 3):
    values = torch.arange(start, start + k, dtype=torch.float32)
    return (
        values[:, None].repeat(1, obs_size),
        values.long(),
        values,
        values[:, None] + 0.5,
        torch.ones((k, num_actions), dtype=torch.bool),
        torch.zeros(k),
        torch.ones(k),
    )


def test_replay_memory_overwrites_the_oldest_transitions_when_full():
    memory = ReplayMemory(capacity=5, obs_size=2, num_actions=3, device=torch.device("cpu"))
    for start in (0, 3, 6):
        memory.add(*transitions(start, 3))
    assert memory.size == 5
    assert memory.position == 4
    assert memory.actions.tolist() == [5, 6, 7, 8, 4]
    assert memory.next_obs[:, 0].tolist() == [5.5, 6.5, 7.5, 8.5, 4.5]


def test_replay_memory_state_round_trips():
    memory = ReplayMemory(capacity=5, obs_size=2, num_actions=3, device=torch.device("cpu"))
    memory.add(*transitions(10, 3))
    copy = ReplayMemory(capacity=5, obs_size=2, num_actions=3, device=torch.device("cpu"))
    copy.load_state_dict(memory.state_dict())
    assert (copy.size, copy.position) == (3, 3)
    assert copy.costs[:3].tolist() == [10.0, 11.0, 12.0]


def test_replay_memory_state_is_one_tensor_per_field_of_the_old_dtypes_and_loads_weights_only(tmp_path):
    memory = ReplayMemory(capacity=8, obs_size=3, num_actions=5, device=torch.device("cpu"))
    fill_at_random(memory, 6)
    state = memory.state_dict()
    torch.save(state, tmp_path / "memory.pt")
    loaded = torch.load(tmp_path / "memory.pt", weights_only=True)
    dtypes = {name: loaded[name].dtype for name in ReplayMemory._FIELDS}
    assert dtypes == {
        "obs": torch.float32,
        "actions": torch.int64,
        "costs": torch.float32,
        "next_obs": torch.float32,
        "next_mask": torch.bool,
        "dones": torch.float32,
        "discounts": torch.float32,
    }
    assert loaded["obs"].shape == (6, 3) and loaded["next_mask"].shape == (6, 5)
    copy = ReplayMemory(capacity=8, obs_size=3, num_actions=5, device=torch.device("cpu"))
    copy.load_state_dict(loaded)
    generator = torch.Generator()
    batch = copy.sample(4, generator.manual_seed(1))
    expected = memory.sample(4, generator.manual_seed(1))
    assert all(torch.equal(a, b) for a, b in zip(batch, expected))
    index = torch.randint(0, 6, (4,), generator=generator.manual_seed(1))
    assert all(torch.equal(field, state[name][index]) for name, field in zip(ReplayMemory._FIELDS, batch))


@pytest.mark.parametrize(
    "overrides",
    [
        {},  # Double DQN, Huber, clipping at 10, soft target updates every step
        {"max_grad_norm": 1e-3},  # the clipping scales every step
        {
            "double_dqn": False,
            "huber": False,
            "max_grad_norm": 0.0,
            "target_tau": 1.0,
            "target_update_interval": 2,
        },
    ],
)
def test_update_equals_the_reference_gradient_step_on_the_same_batches(overrides):
    model = Model(PRESETS["paper-2"])
    config = replace(DQNConfig(), buffer_size=256, batch_size=32, **overrides)
    new, old = (Learner(model, config, seed=0, device=torch.device("cpu")) for _ in range(2))
    for learner in (new, old):
        fill_at_random(learner.memory, 300)  # past the capacity: the ring wraps
    replay = FieldReplay(old.memory)
    for _ in range(20):
        assert torch.allclose(new.update(), reference_update(old, replay), rtol=1e-5, atol=1e-7)
    new_state, old_state = new.state_dict(), old.state_dict()
    for part in ("online", "target"):
        for name, value in new_state[part].items():
            assert torch.allclose(value, old_state[part][name], rtol=1e-5, atol=1e-6), (part, name)
    for key, state in new_state["optimizer"]["state"].items():
        for name, value in state.items():
            assert torch.allclose(value, old_state["optimizer"]["state"][key][name], rtol=1e-4, atol=1e-9)
    assert new.gradient_steps == old.gradient_steps == 20


def test_update_moves_q_towards_the_target():
    model, learner = learner_for("paper-1-y5", learning_rate=1e-2)
    obs, actions, costs, next_obs, mask, _, discounts = transitions(0, 4, obs_size=5, num_actions=10)
    learner.memory.add(obs, actions, costs, next_obs, mask, torch.ones(4), discounts)  # terminal

    def error() -> torch.Tensor:
        return nn.functional.mse_loss(learner.online(obs).gather(1, actions[:, None])[:, 0], costs)

    before = error()
    for _ in range(100):
        learner.update()
    after = error()
    assert learner.gradient_steps == 100
    assert after < before / 100


def save_policy(tmp_path, name: str = "paper-2", seed: int = 0):
    model = Model(PRESETS[name])
    config = DQNConfig()
    torch.manual_seed(seed)
    network = build_network(model, config)
    sum_aoi, _ = greedy_episode(network, model)
    scenario = model.scenario
    path = save_checkpoint(
        tmp_path / "dqn.pt",
        network.state_dict(),
        {
            "scenario": scenario.name,
            "scenario_hash": scenario.content_hash(),
            "config": config.to_json(),
            "num_actions": model.num_actions,
            "env_steps": 0,
            "sum_aoi": sum_aoi,
        },
    )
    return model, network, path, sum_aoi


def test_checkpoint_round_trip_gives_the_same_greedy_policy(tmp_path):
    model, network, path, sum_aoi = save_policy(tmp_path)
    policy = DQNPolicy.from_checkpoint(path, model.scenario)
    obs = torch.rand((20, 7)) * 10
    assert torch.equal(policy.network(obs), network(obs))
    g, actions = run_episode(model, policy)
    assert (g, actions) == greedy_episode(network, model)
    assert g == sum_aoi


def test_checkpoint_weights_load_with_weights_only_and_metadata_is_json(tmp_path):
    model, network, path, _ = save_policy(tmp_path)
    state = torch.load(path, weights_only=True)
    assert sorted(state) == sorted(network.state_dict())
    metadata = json.loads(path.with_suffix(".json").read_text())
    assert metadata["scenario"] == "paper-2"
    assert metadata["scenario_hash"] == model.scenario.content_hash()
    assert metadata["obs_version"] == OBS_VERSION
    assert metadata["config"]["hidden_sizes"] == [200]


def test_checkpoint_for_another_scenario_is_refused(tmp_path):
    _, _, path, _ = save_policy(tmp_path)
    with pytest.raises(CheckpointError, match="trained for scenario 'paper-2', not 'paper-4-tau100'"):
        DQNPolicy.from_checkpoint(path, PRESETS["paper-4-tau100"])


def test_policy_refuses_to_play_another_scenario(tmp_path):
    _, _, path, _ = save_policy(tmp_path)
    policy = DQNPolicy.from_checkpoint(path)
    with pytest.raises(CheckpointError, match="not 'paper-1-y5'"):
        policy.reset(Model(PRESETS["paper-1-y5"]))


def test_checkpoint_of_another_observation_version_is_refused(tmp_path):
    _, _, path, _ = save_policy(tmp_path)
    meta_file = path.with_suffix(".json")
    metadata = json.loads(meta_file.read_text())
    meta_file.write_text(json.dumps({**metadata, "obs_version": OBS_VERSION + 1}))
    with pytest.raises(CheckpointError, match=f"observation encoding version {OBS_VERSION + 1}"):
        DQNPolicy.from_checkpoint(path)


def test_corrupt_checkpoint_is_refused_in_one_line(tmp_path):
    _, _, path, _ = save_policy(tmp_path)
    path.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match="not a readable checkpoint") as info:
        load_tensors(path)
    assert "\n" not in str(info.value)


def test_missing_checkpoint_is_refused(tmp_path):
    with pytest.raises(CheckpointError, match="no such checkpoint metadata file"):
        make_dqn_policy(f"dqn:{tmp_path / 'nothing.pt'}", PRESETS["paper-2"])


def test_policy_spec_without_a_path_is_refused():
    with pytest.raises(CheckpointError, match="expected 'dqn' or 'dqn:PATH'"):
        make_dqn_policy("dqn:", PRESETS["paper-2"])


@pytest.mark.parametrize(
    "name, optimum",
    [
        ("paper-1-y5", 14.0),
        ("paper-1-y6", 15.0),
        ("paper-1-y7", 18.0),
        ("paper-1-y8", 22.0),
        ("paper-1-y9", 30.0),
        ("paper-1-y10", 31.0),
        ("paper-2", 82.0),
    ],
)
def test_shipped_model_plays_the_exact_optimum(name, optimum):
    policy = make_dqn_policy("dqn", PRESETS[name])
    assert run_episode(Model(PRESETS[name]), policy)[0] == optimum


def test_shipped_models_are_small_files():
    sizes = {p.name: p.stat().st_size for p in SHIPPED_DIR.glob("*.pt")}
    assert {"paper-2.pt", "paper-4-tau100.pt"} <= set(sizes)
    # the per-instance networks; the general planner's set network is larger but stays small
    assert max(size for name, size in sizes.items() if name != "general.pt") < 64 * 1024
    assert sizes["general.pt"] < 256 * 1024


def test_scenario_without_a_shipped_model_is_refused_naming_the_shipped_ones():
    with pytest.raises(
        CheckpointError,
        match="no shipped DQN model for scenario 'mine' "
        r"\(shipped: paper-1-y10, paper-1-y5, .*paper-2",
    ):
        make_dqn_policy("dqn", replace(PRESETS["paper-5-k0"], name="mine"))


def test_each_shipped_model_of_scenarios_3_to_5_plays_the_g_it_was_shipped_with():
    shipped = sorted(p for p in SHIPPED_DIR.glob("paper-[345]-*.pt"))
    assert shipped
    for path in shipped:
        scenario = PRESETS[path.stem]
        metadata = json.loads(path.with_suffix(".json").read_text())
        g = run_episode(Model(scenario), make_dqn_policy("dqn", scenario))[0]
        assert g == pytest.approx(metadata["sum_aoi"]), path.name


def push_steps(window: NStepWindow, steps) -> tuple | None:
    """Push (costs, dones, explored) rows of two envs; obs k is [k], next obs [k + 1]."""
    mask = torch.ones((2, 2), dtype=torch.bool)
    emitted = None
    for k, (costs, dones, explored) in enumerate(steps):
        assert emitted is None
        obs = torch.full((2, 1), float(k))
        emitted = window.push(
            obs,
            torch.tensor([k, k]),
            torch.tensor(explored),
            torch.tensor(costs),
            obs + 1,
            mask,
            torch.tensor(dones),
        )
    return emitted


def test_n_step_window_sums_costs_until_the_episode_ends_and_bootstraps_after_n():
    emitted = push_steps(
        NStepWindow(3, gamma=1.0, greedy_only=True),
        [
            ([1.0, 10.0], [0.0, 0.0], [False, False]),
            ([2.0, 20.0], [0.0, 1.0], [False, False]),  # env 1's episode ends here
            ([4.0, 40.0], [0.0, 0.0], [False, False]),
        ],
    )
    obs, actions, costs, next_obs, _, dones, discounts = emitted
    assert obs[:, 0].tolist() == [0.0, 0.0]
    assert actions.tolist() == [0, 0]
    assert costs.tolist() == [1.0 + 2.0 + 4.0, 10.0 + 20.0]
    assert next_obs[:, 0].tolist() == [3.0, 2.0]  # s(k+3), and the terminal step's next obs
    assert dones.tolist() == [0.0, 1.0]
    assert discounts.tolist() == [1.0, 1.0]


def test_n_step_window_stops_before_a_later_exploring_action():
    emitted = push_steps(
        NStepWindow(3, gamma=0.5, greedy_only=True),
        [
            ([4.0, 4.0], [0.0, 0.0], [True, False]),  # the first action may explore: it is Q's a
            ([8.0, 8.0], [0.0, 0.0], [False, True]),  # env 1 explores: its sum stops before
            ([16.0, 16.0], [0.0, 0.0], [False, False]),
        ],
    )
    _, _, costs, next_obs, _, dones, discounts = emitted
    assert costs.tolist() == [4.0 + 0.5 * 8.0 + 0.25 * 16.0, 4.0]
    assert next_obs[:, 0].tolist() == [3.0, 1.0]
    assert discounts.tolist() == [0.125, 0.5]
    assert dones.tolist() == [0.0, 0.0]


def test_n_step_window_sums_exploring_actions_unless_greedy_only():
    emitted = push_steps(
        NStepWindow(2, gamma=1.0, greedy_only=False),
        [
            ([4.0, 4.0], [0.0, 0.0], [False, False]),
            ([8.0, 8.0], [0.0, 0.0], [True, True]),
        ],
    )
    assert emitted[2].tolist() == [12.0, 12.0]
