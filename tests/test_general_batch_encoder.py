"""`StateEncoder.encode_rows` (the general beam's encoder of a whole slot) gives bit for bit the
arrays `encode` gives one state at a time, and `Model.action_masks` the masks `action_mask` gives."""

import dataclasses

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.learning.general import StateEncoder
from twin.generator import GeneratorSettings, generate_scenario
from twin.model import Model

SMALL = GeneratorSettings(grid_max=9, nodes_max=5, tau_max=40)


def walks(model: Model, rng: np.random.Generator, count: int) -> list:
    """States of random feasible walks from s(1) to tau: mid-episode, arrived and done ones."""
    states, state = [], model.initial_state()
    while len(states) < count:
        states.append(state)
        if model.done(state):
            state = model.initial_state()
            continue
        state, _ = model.step(state, int(rng.choice(np.flatnonzero(model.action_mask(state)))))
    return states


def assert_rows_are_encode(model: Model, states: list, encoder: StateEncoder | None = None) -> None:
    encoder = encoder or StateEncoder(model)
    live = [s for s in states if not model.done(s)]  # a done state is never encoded
    batch = encoder.encode_batch(live)
    for i, state in enumerate(live):
        for one, rows in zip(encoder.encode(state), batch, strict=True):
            assert rows.dtype == one.dtype and rows.shape[1:] == one.shape
            np.testing.assert_array_equal(rows[i], one)
    slot = np.array([s.slot for s in states])
    cell = np.array([model.cell_index(s.cell) for s in states])
    battery = np.array([s.battery for s in states]).reshape(len(states), model.num_nodes)
    masks = model.action_masks(slot, cell, battery)
    np.testing.assert_array_equal(masks, np.stack([model.action_mask(s) for s in states]))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), walk=st.integers(0, 2**32 - 1))
def test_rows_are_encode_on_small_generated_fields(seed, walk):
    model = Model(generate_scenario(seed, SMALL))
    states = walks(model, np.random.default_rng(walk), 60)
    assert any(model.arrived(s) for s in states) and any(model.done(s) for s in states)
    assert_rows_are_encode(model, states)
    # empty batteries: no cell any battery pays from, the minima over no cell at all
    flat = [dataclasses.replace(s, battery=(0,) * model.num_nodes) for s in states]
    assert_rows_are_encode(model, flat)


def test_rows_are_encode_on_the_largest_generated_fields():
    rng = np.random.default_rng(0)
    for seed in range(3):
        model = Model(generate_scenario(seed, GeneratorSettings(grid_min=20, nodes_min=8)))
        assert_rows_are_encode(model, walks(model, rng, 150))


def test_rows_are_encode_with_the_int32_tables_of_grids_over_50_x_50():
    rng = np.random.default_rng(1)
    for seed in range(4):
        model = Model(generate_scenario(seed))
        encoder = StateEncoder(model)
        assert encoder._reach_type == np.uint8  # the generator's grids: the small tables
        encoder.use_reach_type(np.int32)
        assert_rows_are_encode(model, walks(model, rng, 60), encoder)
