"""BatchedAoIEnv: bit for bit the scalar AoIEnv, many episodes per array step."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.batched import BatchedAoIEnv
from twin.env import AoIEnv
from twin.model import InfeasibleAction, Model
from twin.scenario import load_scenario, scenario_from_dict


@st.composite
def scenarios(draw, weights=st.integers(1, 16).map(lambda k: k / 8)):
    """Small random scenarios: grids 3..6, 1..3 nodes, any cells, batteries, AoI caps and tau."""
    g = draw(st.integers(3, 6))
    cells = st.lists(st.integers(0, g - 1), min_size=2, max_size=2)
    start, final = draw(cells), draw(cells)
    distance = abs(start[0] - final[0]) + abs(start[1] - final[1])
    num_nodes = draw(st.integers(1, 3))
    aoi_max = draw(st.lists(st.integers(1, 9), min_size=num_nodes, max_size=num_nodes))
    nodes = [
        {
            "cell": draw(cells),
            "battery_quanta": draw(st.integers(0, 20)),
            "aoi_max": cap,
            "weight": draw(weights),
        }
        for cap in aoi_max
    ]
    return scenario_from_dict(
        {
            "grid_size": g,
            "cell_size_m": 100,
            "height_m": 100,
            "start": start,
            "final": final,
            "tau": draw(st.integers(max(distance, 1), distance + 7)),
            "initial_aoi": draw(st.integers(1, min(aoi_max))),
            "nodes": nodes,
        }
    )


def random_feasible(mask, rng) -> int:
    return int(rng.choice(np.flatnonzero(mask)))


def run_side_by_side(scenario, num_envs: int, seed: int):
    """Random feasible episodes in scalar envs and one batched env (autoreset=False), compared
    bit for bit at every step. Returns each env's (actions, rewards, final obs)."""
    rng = np.random.default_rng(seed)
    scalars = [AoIEnv(scenario) for _ in range(num_envs)]
    batched = BatchedAoIEnv(scenario, num_envs, autoreset=False)
    obs, mask = batched.reset()
    masks, final_obs = [], [None] * num_envs
    for i, env in enumerate(scalars):
        scalar_obs, info = env.reset()
        assert obs[i].tobytes() == scalar_obs.tobytes()
        assert mask[i].tolist() == info["action_mask"].astype(bool).tolist()
        masks.append(info["action_mask"])
    actions_of = [[] for _ in scalars]
    rewards_of = [[] for _ in scalars]
    while any(o is None for o in final_obs):
        actions = np.array(
            [random_feasible(masks[i], rng) if final_obs[i] is None else 0 for i in range(num_envs)]
        )
        obs, reward, terminated, mask = batched.step(actions)
        assert obs.dtype == np.float32 and reward.dtype == np.float64
        for i, env in enumerate(scalars):
            if final_obs[i] is not None:
                assert (reward[i], bool(terminated[i]), mask[i].any()) == (0.0, True, False)
                assert obs[i].tobytes() == final_obs[i].tobytes()
                continue
            scalar_obs, scalar_reward, scalar_terminated, _, info = env.step(actions[i])
            assert obs[i].tobytes() == scalar_obs.tobytes()
            assert reward[i] == scalar_reward
            assert bool(terminated[i]) is scalar_terminated
            assert mask[i].tolist() == info["action_mask"].astype(bool).tolist()
            assert batched.state_of(i) == env.state
            masks[i] = info["action_mask"]
            actions_of[i].append(int(actions[i]))
            rewards_of[i].append(scalar_reward)
            if scalar_terminated:
                final_obs[i] = scalar_obs
    return list(zip(actions_of, rewards_of, final_obs))


@settings(max_examples=60, deadline=None)
@given(scenario=scenarios(), seed=st.integers(0, 2**32 - 1))
def test_batched_equals_scalar_and_every_episode_ends_at_the_final_cell_with_return_minus_g(scenario, seed):
    model = Model(scenario)
    for actions, rewards, final_obs in run_side_by_side(scenario, 4, seed):
        assert tuple(final_obs[:2]) == scenario.final
        # Weights are multiples of 1/8, so every partial sum is exact in either order.
        assert sum(rewards) == -model.sum_aoi(model.complete(actions))


@settings(max_examples=30, deadline=None)
@given(scenario=scenarios(weights=st.floats(0.01, 10)), seed=st.integers(0, 2**32 - 1))
def test_batched_equals_scalar_bit_for_bit_with_any_weights(scenario, seed):
    run_side_by_side(scenario, 3, seed)


def test_twenty_nodes_spread_masks_over_three_tables_and_still_match_the_scalar_env():
    nodes = [{"cell": [i % 5, i // 5], "battery_quanta": 2 + i % 7} for i in range(20)]
    scenario = scenario_from_dict(
        {
            "grid_size": 5,
            "cell_size_m": 100,
            "height_m": 100,
            "start": [0, 0],
            "final": [4, 4],
            "tau": 14,
            "nodes": nodes,
        }
    )
    batched = BatchedAoIEnv(scenario, 2)
    assert [t.shape for t in batched._mask_tables] == [(4096, 105), (4096, 105), (2, 105)]
    for seed in range(3):
        run_side_by_side(scenario, 5, seed)


def test_paper_presets_match_the_scalar_env():
    for name in ["paper-2", "paper-5-k3", "paper-1-y10"]:
        run_side_by_side(load_scenario(name), 6, seed=3)


# --- state, reset and autoreset -----------------------------------------------------------------


def test_reset_puts_every_env_in_the_initial_state():
    env = BatchedAoIEnv("paper-2", 3)
    obs, mask = env.reset()
    assert obs.shape == (3, 7) and mask.shape == (3, 15) and mask.dtype == bool
    assert obs.tolist() == [[0, 5, 6, 1, 1, 5, 5]] * 3
    assert env.slot.tolist() == [1, 1, 1]
    assert env.cell.tolist() == [0 * 11 + 5] * 3
    assert env.aoi.tolist() == [[1, 1]] * 3
    assert env.battery.tolist() == [[5, 5]] * 3
    assert env.state_of(2) == env.model.initial_state()


def test_autoreset_starts_a_new_episode_in_the_same_step():
    env = BatchedAoIEnv("paper-2", 2)
    scalar = AoIEnv("paper-2")
    initial_obs, initial_info = scalar.reset()
    env.reset()
    east, idle = env.model.encode_action("E", 0), env.model.encode_action("I", 0)
    env.step([east, idle])
    for _ in range(8):
        env.step([east, east])
    obs, reward, terminated, mask = env.step([east, east])
    assert terminated.tolist() == [True, False]
    assert reward[0] == -sum(range(10, 17))  # c(10) plus the tail c(11..16), A = n
    assert obs[0].tolist() == initial_obs.tolist()
    assert mask[0].tolist() == initial_info["action_mask"].astype(bool).tolist()
    assert env.state_of(0) == env.model.initial_state()
    assert env.slot.tolist() == [1, 11]


def test_without_autoreset_a_finished_env_ignores_its_actions():
    env = BatchedAoIEnv("paper-1-y10", 2, autoreset=False)
    env.reset()
    east = env.model.encode_action("E", 0)
    for _ in range(10):
        obs, reward, terminated, mask = env.step([east, east])
    final_obs = obs.copy()
    obs, reward, terminated, mask = env.step([7, 0])  # infeasible anywhere, but ignored
    assert terminated.tolist() == [True, True]
    assert reward.tolist() == [0.0, 0.0]
    assert not mask.any()
    assert obs.tolist() == final_obs.tolist()
    assert env.slot.tolist() == [11, 11]


def test_returned_arrays_of_one_step_survive_the_next():
    env = BatchedAoIEnv("paper-2", 4)
    obs, _ = env.reset()
    kept = obs.copy()
    next_obs, *_ = env.step(np.zeros(4, dtype=np.int64))
    assert not np.shares_memory(obs, next_obs)
    assert obs.tolist() == kept.tolist()


# --- infeasible actions -------------------------------------------------------------------------


def test_an_infeasible_action_raises_naming_the_env_and_the_reason():
    env = BatchedAoIEnv("paper-2", 3)
    env.reset()
    actions = [0, env.model.encode_action("E", 2), 0]
    with pytest.raises(
        InfeasibleAction,
        match=r"^env 1, slot 1: node 2 needs 90 quanta to send "
        r"from the UAV's cell \[0, 5\] but has 5$",
    ):
        env.step(actions)
    assert env.slot.tolist() == [1, 1, 1]


def test_an_action_out_of_range_raises():
    env = BatchedAoIEnv("paper-2", 2)
    with pytest.raises(InfeasibleAction, match=r"^env 0: action -1 is not in 0\.\.14$"):
        env.step([-1, 0])
    with pytest.raises(InfeasibleAction, match=r"^env 1: action 15 is not in 0\.\.14$"):
        env.step([0, 15])


def test_actions_must_be_one_integer_per_env():
    env = BatchedAoIEnv("paper-2", 2)
    with pytest.raises(ValueError, match=r"^actions must be 2 integers, got shape \(3,\) of int64$"):
        env.step(np.zeros(3, dtype=np.int64))
    with pytest.raises(ValueError, match=r"got shape \(2,\) of float64$"):
        env.step(np.zeros(2))


def test_num_envs_must_be_positive():
    with pytest.raises(ValueError, match=r"^num_envs must be at least 1, got 0$"):
        BatchedAoIEnv("paper-2", 0)
