"""AoIEnv, the Gymnasium environment: its spaces, masks, rewards and episode end, pinned exactly."""

import functools
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import twin
from twin.env import OBS_VERSION, AoIEnv, encode_observation
from twin.model import InfeasibleAction, Model, State
from twin.scenario import PRESETS, load_scenario

KNOWN_OPTIMA = {
    "paper-1-y5": 14,
    "paper-1-y6": 15,
    "paper-1-y7": 18,
    "paper-1-y8": 22,
    "paper-1-y9": 30,
    "paper-1-y10": 31,
    "paper-2": 82,
}


def optimal_actions(model: Model) -> list[int]:
    """An optimal action sequence up to arrival, by exhaustive dynamic programming over Model.step."""

    @functools.cache
    def best(state: State) -> tuple[float, tuple[int, ...]]:
        if model.arrived(state):
            return model.tail_cost(state), ()
        choices = []
        for action in model.feasible_actions(state):
            following, cost = model.step(state, action)
            cost_to_go, rest = best(following)
            choices.append((cost + cost_to_go, (action,) + rest))
        return min(choices)

    return list(best(model.initial_state())[1])


def play(env, actions):
    """Step `actions` from a reset: returns (rewards, terminations, last obs)."""
    obs, _ = env.reset(seed=0)
    rewards, terminations = [], []
    for action in actions:
        obs, reward, terminated, truncated, _ = env.step(action)
        assert truncated is False
        rewards.append(reward)
        terminations.append(terminated)
    return rewards, terminations, obs


def mask_of(model: Model, feasible: dict[str, list[int]]) -> np.ndarray:
    """The int8 mask with exactly the given {move: [nodes]} feasible."""
    mask = np.zeros(model.num_actions, dtype=np.int8)
    for move, nodes in feasible.items():
        for node in nodes:
            mask[model.encode_action(move, node)] = 1
    return mask


def reset_to(env: AoIEnv, slot, cell, aoi, battery):
    return env.reset(options={"state": State(slot=slot, cell=cell, aoi=aoi, battery=battery)})


# --- Gymnasium API ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["paper-2", "paper-1-y5", "paper-5-k4"])
def test_check_env_passes_without_a_warning(name):
    env = gymnasium.make("twin/AoI-v0", scenario=name)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_made_env_runs_an_episode_under_the_passive_checker_without_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gymnasium.make("twin/AoI-v0", scenario="paper-2")
        obs, info = env.reset(seed=1)
        terminated = False
        while not terminated:
            obs, _, terminated, _, info = env.step(env.action_space.sample())
    assert obs[:2].tolist() == [10.0, 5.0]


def test_import_twin_registers_the_environment():
    env = gymnasium.make(twin.ENV_ID, scenario="paper-1-y7")
    assert twin.ENV_ID == "twin/AoI-v0"
    assert env.spec.entry_point == "twin.env:AoIEnv"
    assert env.unwrapped.model.scenario.name == "paper-1-y7"


def test_default_scenario_is_paper_2():
    assert gymnasium.make("twin/AoI-v0").unwrapped.model.scenario is PRESETS["paper-2"]


def test_scenario_may_be_a_yaml_path_or_a_scenario(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text(PRESETS["paper-2"].to_yaml())
    from_path = AoIEnv(str(path))
    from_object = AoIEnv(PRESETS["paper-2"])
    assert from_path.model.scenario.content_hash() == PRESETS["paper-2"].content_hash()
    assert from_object.model.scenario is PRESETS["paper-2"]


def test_unknown_render_mode_is_refused_in_one_line():
    with pytest.raises(ValueError, match=r"^render_mode 'human' is not one of \['ansi'\]$"):
        AoIEnv(render_mode="human")


# --- spaces and encoding --------------------------------------------------------------------------


def test_action_space_has_five_moves_times_nobody_or_a_node():
    assert AoIEnv("paper-2").action_space.n == 15
    assert AoIEnv("paper-5-k0").action_space.n == 20


def test_observation_bounds_are_exact():
    space = AoIEnv("paper-3-e64").observation_space
    assert space.dtype == np.float32
    assert space.low.tolist() == [0, 0, 0, 1, 1, 1, 0, 0, 0]
    assert space.high.tolist() == [10, 10, 100, 50, 50, 50, 64, 64, 64]


def test_observation_version_is_1():
    assert OBS_VERSION == 1


def test_reset_observes_start_slack_aoi_and_full_batteries():
    obs, info = AoIEnv("paper-2").reset(seed=3)
    assert obs.dtype == np.float32
    assert obs.tolist() == [0, 5, 6, 1, 1, 5, 5]  # (0,5), slack 16 - 10, A = 1, e = 5
    assert sorted(info) == ["action_mask", "slot"]
    assert info["slot"] == 1


def test_encode_observation_matches_the_env():
    env = AoIEnv("paper-2")
    reset_to(env, 6, (2, 8), (6, 6), (5, 4))
    state = env.state
    assert encode_observation(env.model, state).tolist() == [2, 8, 0, 6, 6, 5, 4]
    assert env._observation().tolist() == [2, 8, 0, 6, 6, 5, 4]


def test_render_ansi_draws_the_grid_and_the_state():
    env = AoIEnv("paper-1-y7", render_mode="ansi")
    env.reset()
    text = env.render()
    lines = text.splitlines()
    assert lines[11 - 1 - 7] == ".....1....."
    assert lines[11 - 1 - 5] == "U.........F"
    assert lines[-1] == "slot 1/10  slack 0  aoi [1]  battery [26]"


# --- masks on hand-picked states ------------------------------------------------------------------


def test_mask_at_start_of_paper_2_has_every_move_and_no_affordable_node():
    _, info = AoIEnv("paper-2").reset()
    model = Model(load_scenario("paper-2"))
    # e_T from (0,5) is 1 + 2^2 + 5^2 = 30 > 5 for node 1 and more for node 2.
    expected = mask_of(model, {m: [0] for m in "NSEWI"})
    assert info["action_mask"].dtype == np.int8
    assert info["action_mask"].tolist() == expected.tolist()


def test_mask_in_a_corner_keeps_off_grid_moves_that_stay_within_reach():
    env = AoIEnv("paper-2")
    _, info = reset_to(env, 11, (10, 10), (11, 11), (5, 5))
    # 5 slots left after this one; W to (9,10) is 6 away; N and E stay at (10,10), 5 away.
    # Node 2 at (8,10) costs 1 + 2^2 = 5 quanta, node 1 at (2,10) costs 65.
    expected = mask_of(env.model, {m: [0, 2] for m in "NSEI"})
    assert info["action_mask"].tolist() == expected.tolist()


def test_mask_at_zero_slack_allows_only_moves_toward_the_final_cell():
    env = AoIEnv("paper-2")
    obs, info = reset_to(env, 6, (2, 8), (6, 6), (5, 5))
    assert obs[2] == 0
    # Node 1 at (2,10) costs 1 + 2^2 = 5 quanta: affordable with a full battery.
    expected = mask_of(env.model, {"S": [0, 1], "E": [0, 1]})
    assert info["action_mask"].tolist() == expected.tolist()


def test_mask_excludes_a_node_whose_battery_is_below_its_transmit_quanta():
    env = AoIEnv("paper-2")
    _, info = reset_to(env, 6, (2, 8), (6, 6), (4, 5))
    expected = mask_of(env.model, {"S": [0], "E": [0]})
    assert info["action_mask"].tolist() == expected.tolist()


def test_mask_after_arrival_is_only_stay_and_schedule_nobody():
    env = AoIEnv("paper-2")
    _, info = reset_to(env, 12, (10, 5), (3, 7), (1, 0))
    expected = mask_of(env.model, {"I": [0]})
    assert info["action_mask"].tolist() == expected.tolist()


def test_stepping_from_an_arrived_state_pays_the_whole_tail_and_ends():
    env = AoIEnv("paper-2")
    reset_to(env, 12, (10, 5), (3, 7), (1, 0))
    obs, reward, terminated, truncated, info = env.step(env.model.encode_action("I", 0))
    # slots 12..16: node 1 ages 3..7, node 2 ages 7..11, each weighted 1/2.
    assert reward == -(0.5 * (3 + 4 + 5 + 6 + 7) + 0.5 * (7 + 8 + 9 + 10 + 11))
    assert terminated is True and truncated is False
    assert obs.tolist() == [10, 5, 4, 4, 8, 1, 0]
    assert info["action_mask"].tolist() == [0] * 15


def test_mask_equals_the_models_action_mask_along_an_episode():
    env = AoIEnv("paper-5-k2")
    _, info = env.reset()
    rng = np.random.default_rng(5)
    terminated = False
    while not terminated:
        assert info["action_mask"].astype(bool).tolist() == env.model.action_mask(env.state).tolist()
        action = int(rng.choice(np.flatnonzero(info["action_mask"])))
        _, _, terminated, _, info = env.step(action)


def test_returned_masks_are_fresh_writable_arrays():
    env = AoIEnv("paper-2")
    _, first = env.reset()
    _, _, _, _, second = env.step(0)
    first["action_mask"][:] = 0
    assert second["action_mask"].tolist() == env._mask.tolist()
    assert not np.shares_memory(first["action_mask"], second["action_mask"])


# --- infeasible actions ---------------------------------------------------------------------------


def test_scheduling_an_unaffordable_node_raises_and_says_why():
    env = AoIEnv("paper-2")
    env.reset()
    with pytest.raises(
        InfeasibleAction,
        match=r"^slot 1: node 1 needs 30 quanta to send from the "
        r"UAV's cell \[0, 5\] but has 5$",
    ):
        env.step(env.model.encode_action("E", 1))


def test_a_move_that_misses_the_deadline_raises():
    env = AoIEnv("paper-2")
    reset_to(env, 6, (2, 8), (6, 6), (5, 5))
    with pytest.raises(InfeasibleAction, match=r"^slot 6: move N to \[2, 9\] leaves 12 cells"):
        env.step(env.model.encode_action("N", 0))


def test_an_action_out_of_range_raises():
    env = AoIEnv("paper-2")
    env.reset()
    with pytest.raises(InfeasibleAction, match=r"^slot 1: action 15 is not in 0\.\.14$"):
        env.step(15)
    with pytest.raises(InfeasibleAction, match=r"^slot 1: action -1 is not in 0\.\.14$"):
        env.step(-1)


def test_a_step_after_the_episode_ended_raises():
    env = AoIEnv("paper-2")
    reset_to(env, 12, (10, 5), (3, 7), (1, 0))
    env.step(env.model.encode_action("I", 0))
    with pytest.raises(InfeasibleAction, match=r"^slot 13: the episode is over"):
        env.step(env.model.encode_action("I", 0))


def test_a_failed_step_leaves_the_state_unchanged():
    env = AoIEnv("paper-2")
    env.reset()
    before = env.state
    with pytest.raises(InfeasibleAction):
        env.step(env.model.encode_action("I", 2))
    assert env.state == before


def test_action_space_sample_only_draws_feasible_actions():
    env = AoIEnv("paper-2")
    env.action_space.seed(7)
    _, info = env.reset()
    terminated = False
    draws = 0
    while not terminated:
        for _ in range(20):
            assert info["action_mask"][env.action_space.sample()] == 1
        _, _, terminated, _, info = env.step(env.action_space.sample())
        draws += 1
    assert draws <= 16


def test_reset_refuses_an_invalid_state_in_one_line():
    env = AoIEnv("paper-2")
    state = State(slot=10, cell=(0, 0), aoi=(1, 1), battery=(5, 5))
    with pytest.raises(
        ValueError,
        match=r"^reset state .*: the final cell is out of reach in the "
        r"slots left \(negative slack\)$",
    ):
        env.reset(options={"state": state})
    with pytest.raises(ValueError, match=r"each battery must be in 0\.\.e_max = \[5, 5\]$"):
        env.reset(options={"state": State(slot=1, cell=(0, 5), aoi=(1, 1), battery=(6, 5))})
    with pytest.raises(ValueError, match=r"^unknown reset options \['start'\]"):
        env.reset(options={"start": state})


# --- rewards and episode end ----------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(KNOWN_OPTIMA))
def test_return_of_an_optimal_episode_is_minus_the_known_optimum(name):
    env = AoIEnv(name)
    model = env.model
    actions = optimal_actions(model)
    rewards, terminations, obs = play(env, actions)
    assert sum(rewards) == -KNOWN_OPTIMA[name]
    assert sum(rewards) == -model.sum_aoi(model.complete(actions))
    assert terminations == [False] * (len(actions) - 1) + [True]
    assert tuple(obs[:2]) == model.scenario.final


def test_paper_2_optimum_arrives_at_the_deadline_with_the_figure_4_route():
    model = Model(load_scenario("paper-2"))
    actions = optimal_actions(model)
    states, _ = model.rollout(actions)
    assert len(actions) == 16
    updates = [(s.cell, model.decode_action(a)[1]) for s, a in zip(states, actions) if a % 3]
    assert updates == [((2, 8), 1), ((8, 8), 2)]


def test_each_reward_is_minus_the_slot_cost_until_arrival_adds_the_tail():
    env = AoIEnv("paper-4-tau20")
    model = env.model
    _, info = env.reset()
    rng = np.random.default_rng(11)
    terminated = False
    while not terminated:
        state = env.state
        action = int(rng.choice(np.flatnonzero(info["action_mask"])))
        _, reward, terminated, _, info = env.step(action)
        following, cost = model.step(state, action)
        tail = model.tail_cost(following) if terminated else 0.0
        assert reward == -(cost + tail)
        assert info["slot"] == following.slot


def test_episode_ends_at_the_final_cell_even_when_arrival_is_early():
    env = AoIEnv("paper-2")
    model = env.model
    east = model.encode_action("E", 0)
    rewards, terminations, obs = play(env, [east] * 10)
    assert terminations == [False] * 9 + [True]
    assert obs.tolist() == [10, 5, 6, 11, 11, 5, 5]
    assert sum(rewards) == -model.sum_aoi(model.complete([east] * 10))
    assert sum(rewards) == -sum(range(1, 17))  # nobody is ever updated: A = n in slot n
