"""Every rule of docs/model.md, pinned with exact values."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.model import (
    IDLE,
    MOVES,
    InfeasibleAction,
    Model,
    State,
    energy_quanta,
    theorem1_bounds,
    transmit_energy_j,
)
from twin.scenario import PRESETS, Scenario, load_scenario, scenario_from_dict


def paper_model(name="paper-2") -> Model:
    return Model(load_scenario(name))


def small_scenario(**overrides) -> Scenario:
    data = {
        "grid_size": 3,
        "cell_size_m": 100,
        "height_m": 100,
        "start": [0, 1],
        "final": [2, 1],
        "tau": 4,
        "nodes": [{"cell": [1, 2], "battery_quanta": 3}],
    }
    data.update(overrides)
    return scenario_from_dict(data)


# --- energy, eqs. (1), (3), (4) ------------------------------------------------------------------


def test_calibration_26_quanta_from_node_5_10_to_uav_at_5_5():
    model = paper_model("paper-3-e1")  # node 1 at (5, 10)
    assert model.transmit_quanta_at((5, 5))[0] == 26


def test_calibration_5_quanta_two_cells_away():
    model = paper_model("paper-3-e1")
    assert model.transmit_quanta_at((3, 10))[0] == 5
    assert model.transmit_quanta_at((5, 8))[0] == 5


def test_paper_constants_give_one_plus_squared_cell_offsets_everywhere():
    model = paper_model("paper-5-k4")
    for cell in [(x, y) for x in range(11) for y in range(11)]:
        for node, quanta in zip(model.scenario.nodes, model.transmit_quanta_at(cell)):
            dx, dy = cell[0] - node.cell[0], cell[1] - node.cell[1]
            assert quanta == 1 + dx * dx + dy * dy


def test_transmit_energy_is_one_millijoule_directly_above_the_node():
    energy_j = transmit_energy_j(PRESETS["paper-2"], (2, 10), (2, 10))
    assert energy_j == pytest.approx(1e-3, rel=1e-12)


def test_quantisation_absorbs_floating_point_noise_before_the_ceiling():
    assert energy_quanta(26.000000000004e-3, 1.0) == 26
    assert energy_quanta(25.999999999996e-3, 1.0) == 26


def test_quantisation_rounds_a_real_fraction_up():
    assert energy_quanta(26.001e-3, 1.0) == 27
    assert energy_quanta(0.5e-3, 1.0) == 1


def test_quantum_size_scales_the_quanta():
    scenario = small_scenario(radio={"quantum_mj": 2.0})
    # e_T = (1 + 1) mJ from the cell next to the node: one 2 mJ quantum.
    assert Model(scenario).transmit_quanta_at((1, 1)) == (1,)


# --- geometry, eq. (2) and the boundary rule -------------------------------------------------------


def test_moves_follow_eq_2():
    model = paper_model()
    c = model.cell_index((3, 4))
    assert [model.cell_of(model.next_cell[c, v]) for v in range(5)] == [
        (3, 5),
        (3, 3),
        (4, 4),
        (2, 4),
        (3, 4),
    ]


def test_a_move_off_the_grid_leaves_the_uav_where_it_is():
    model = paper_model()
    corner = model.cell_index((0, 10))
    assert model.cell_of(model.next_cell[corner, MOVES.index("N")]) == (0, 10)
    assert model.cell_of(model.next_cell[corner, MOVES.index("W")]) == (0, 10)
    assert model.cell_of(model.next_cell[corner, MOVES.index("E")]) == (1, 10)


# --- time: slack and feasible moves ------------------------------------------------------------------


def test_slack_at_start_of_paper_2_is_six_spare_slots():
    model = paper_model("paper-2")
    assert model.slack(model.initial_state()) == 6


def test_scenario_1_has_no_slack_and_only_east_is_feasible():
    model = paper_model("paper-1-y5")
    state = model.initial_state()
    assert model.slack(state) == 0
    assert np.flatnonzero(model.move_mask(state)).tolist() == [MOVES.index("E")]


def test_moves_that_would_miss_the_deadline_are_masked():
    model = Model(small_scenario())  # 3 x 3, start (0,1), final (2,1), tau 4: slack 2
    early = State(slot=2, cell=(1, 1), aoi=(2,), battery=(3,))  # after the move: 2 slots left
    assert [MOVES[v] for v in np.flatnonzero(model.move_mask(early))] == ["N", "S", "E", "W", "I"]
    state = State(slot=3, cell=(1, 1), aoi=(3,), battery=(3,))  # after the move: 1 slot left
    assert [MOVES[v] for v in np.flatnonzero(model.move_mask(state))] == ["E", "I"]
    last = State(slot=4, cell=(1, 1), aoi=(4,), battery=(3,))
    assert [MOVES[v] for v in np.flatnonzero(model.move_mask(last))] == ["E"]


def test_a_boundary_move_counts_as_staying_for_feasibility():
    model = Model(small_scenario())
    state = State(slot=4, cell=(2, 2), aoi=(4,), battery=(3,))  # 1 slot left, 1 cell from (2,1)
    assert [MOVES[v] for v in np.flatnonzero(model.move_mask(state))] == ["S"]


def test_infeasible_move_is_rejected_with_the_reason():
    model = paper_model("paper-1-y5")
    with pytest.raises(InfeasibleAction, match=r"slot 1: move I .*10 cells .* only 9 slots left"):
        model.step(model.initial_state(), model.encode_action("I", 0))


# --- scheduling feasibility and eq. (5) -------------------------------------------------------------


def test_scheduling_needs_the_battery_to_cover_the_quanta_at_the_uavs_cell():
    model = paper_model("paper-2")  # e_max = 5; node 1 at (2, 10)
    state = model.initial_state()  # UAV at (0, 5): e_T = 1 + 4 + 25 = 30 > 5
    assert model.schedule_mask(state).tolist() == [True, False, False]
    near = State(slot=4, cell=(2, 8), aoi=(4, 4), battery=(5, 5))  # e_T = 1 + 0 + 4 = 5
    assert model.schedule_mask(near).tolist() == [True, True, False]
    with pytest.raises(InfeasibleAction, match="node 1 needs 30 quanta .* has 5"):
        model.step(state, model.encode_action("E", 1))


def test_battery_drains_by_the_quanta_of_the_cell_the_update_was_sent_from():
    model = paper_model("paper-2")
    state = State(slot=4, cell=(2, 9), aoi=(4, 4), battery=(5, 5))  # e_T,1 = 2 here
    after, _ = model.step(state, model.encode_action("E", 1))  # sent before moving to (3, 9)
    assert after.battery == (3, 5)
    assert after.cell == (3, 9)


def test_batteries_are_never_recharged():
    model = paper_model("paper-2")
    state = model.initial_state()
    for _ in range(3):
        state, _ = model.step(state, model.encode_action("N", 0))
    assert state.battery == (5, 5)


# --- AoI and cost, eqs. (6), (7) --------------------------------------------------------------------


def test_aoi_resets_to_one_on_update_and_ages_otherwise():
    model = paper_model("paper-2")
    state = State(slot=4, cell=(2, 8), aoi=(4, 7), battery=(5, 5))
    after, _ = model.step(state, model.encode_action("E", 1))
    assert after.aoi == (1, 8)


def test_aoi_is_capped_at_aoi_max():
    model = paper_model("paper-2")
    state = State(slot=4, cell=(2, 8), aoi=(50, 49), battery=(5, 5))
    after, _ = model.step(state, model.encode_action("E", 0))
    assert after.aoi == (50, 50)


def test_slot_cost_is_the_weighted_aoi_before_the_update():
    model = paper_model("paper-2")
    state = State(slot=4, cell=(2, 8), aoi=(4, 7), battery=(5, 5))
    _, cost = model.step(state, model.encode_action("E", 1))
    assert cost == 0.5 * 4 + 0.5 * 7


def test_initial_aoi_is_configurable():
    scenario = small_scenario(initial_aoi=3, nodes=[{"cell": [1, 2], "battery_quanta": 3, "aoi_max": 5}])
    assert Model(scenario).initial_state().aoi == (3,)


# --- arrival ends data collection -------------------------------------------------------------------


def test_arrival_allows_only_staying_and_scheduling_nobody():
    model = paper_model("paper-2")
    arrived = State(slot=12, cell=(10, 5), aoi=(5, 3), battery=(0, 0))
    assert model.arrived(arrived)
    assert model.feasible_actions(arrived) == [model.encode_action("I", 0)]


def test_arrival_with_battery_left_still_schedules_nobody():
    model = paper_model("paper-2")
    arrived = State(slot=12, cell=(10, 5), aoi=(5, 3), battery=(5, 5))
    with pytest.raises(InfeasibleAction, match="has arrived"):
        model.step(arrived, model.encode_action("I", 1))


def test_starting_on_the_final_cell_is_not_an_arrival():
    scenario = small_scenario(start=[2, 1])
    model = Model(scenario)
    assert not model.arrived(model.initial_state())
    assert len(model.feasible_actions(model.initial_state())) > 1


def test_after_arrival_aoi_keeps_ageing_and_every_slot_is_charged():
    model = Model(small_scenario(tau=4, start=[1, 1]))  # one step east arrives at slot 2
    actions = [model.encode_action("E", 0)] + [model.encode_action("I", 0)] * 3
    assert model.sum_aoi(actions) == 1 + 2 + 3 + 4


def test_tail_cost_equals_the_remaining_slots_charged_one_by_one():
    model = paper_model("paper-4-tau30")
    state = State(slot=20, cell=(10, 5), aoi=(48, 3, 1), battery=(0, 0, 0))
    expected, s = 0.0, state
    while not model.done(s):
        s, c = model.step(s, model.encode_action("I", 0))
        expected += c
    assert model.tail_cost(state) == pytest.approx(expected, rel=1e-15)
    w = 1 / 3
    ages = [(min(50, 48 + k), 3 + k, 1 + k) for k in range(11)]
    assert model.tail_cost(state) == pytest.approx(sum(w * sum(a) for a in ages), rel=1e-15)


# --- Theorem 1, corrected ---------------------------------------------------------------------------


def test_theorem_1_min_for_one_node_is_updating_every_slot():
    assert theorem1_bounds(1, 10, 50) == (10.0, 55.0)


def test_theorem_1_min_sums_the_proofs_per_slot_values():
    lo, hi = theorem1_bounds(3, 5, 50)
    # the proof's per-slot values (nM - n(n-1)/2)/M for n = 1, 2 are 1 and 5/3; then (M+1)/2 = 2.
    assert lo == pytest.approx(1 + 5 / 3 + 3 * 2)
    assert hi == 15.0


def test_theorem_1_max_caps_at_aoi_max():
    assert theorem1_bounds(2, 60, 50)[1] == 50 * 51 / 2 + 10 * 50


def test_theorem_1_min_is_reached_when_nothing_binds():
    # Plenty of battery, and the UAV waits at the start until the last two slots take it to L_f.
    scenario = scenario_from_dict(
        {
            "grid_size": 3,
            "cell_size_m": 100,
            "height_m": 100,
            "start": [0, 0],
            "final": [2, 0],
            "tau": 7,
            "nodes": [{"cell": [0, 0], "battery_quanta": 100}] * 3,
        }
    )
    model = Model(scenario)
    moves = ["I"] * 5 + ["E", "E"]
    state, states = model.initial_state(), [model.initial_state()]
    for move in moves:  # the proof's schedule: the node with the largest AoI, every slot
        oldest = int(np.argmax(state.aoi)) + 1
        state, _ = model.step(state, model.encode_action(move, oldest))
        states.append(state)
    assert model.sum_aoi_of_states(states) == pytest.approx(theorem1_bounds(3, 7, 50)[0])
    assert states[-1].cell == (2, 0)


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_any_feasible_action_sequence_lies_between_the_theorem_1_bounds(data):
    m = data.draw(st.integers(1, 3))
    tau = data.draw(st.integers(2, 12))
    battery = data.draw(st.integers(0, 30))
    scenario = scenario_from_dict(
        {
            "grid_size": 5,
            "cell_size_m": 100,
            "height_m": 100,
            "start": [0, 2],
            "final": [4, 2],
            "tau": max(tau, 4),
            "nodes": [
                {
                    "cell": [data.draw(st.integers(0, 4)), data.draw(st.integers(0, 4))],
                    "battery_quanta": battery,
                    "aoi_max": 50,
                }
                for _ in range(m)
            ],
        }
    )
    model = Model(scenario)
    state, states = model.initial_state(), [model.initial_state()]
    while not model.done(state):
        state, _ = model.step(state, data.draw(st.sampled_from(model.feasible_actions(state))))
        states.append(state)
    lo, hi = theorem1_bounds(m, model.tau, 50)
    assert lo - 1e-9 <= model.sum_aoi_of_states(states) <= hi + 1e-9
    assert states[-1].cell == scenario.final


# --- action encoding --------------------------------------------------------------------------------


def test_action_encoding_round_trips():
    model = paper_model("paper-4-tau10")
    for action in range(model.num_actions):
        move, node = model.decode_action(action)
        assert model.encode_action(MOVES[move], node) == action
    assert model.num_actions == 5 * 4
    assert model.encode_action("I", 0) == IDLE * 4


def test_sum_aoi_refuses_a_sequence_shorter_than_tau():
    model = paper_model("paper-1-y5")
    with pytest.raises(InfeasibleAction, match="cover 3 of the tau = 10"):
        model.sum_aoi([model.encode_action("E", 0)] * 3)


def test_sum_aoi_of_the_scenario_1_optimum_is_14():
    model = paper_model("paper-1-y5")
    east = [model.encode_action("E", 1 if 3 <= n <= 8 else 0) for n in range(1, 11)]
    assert model.sum_aoi(east) == 14
    assert math.isclose(sum(model.rollout(east)[1]), 14)
