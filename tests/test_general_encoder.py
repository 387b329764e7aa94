"""The state encoder's fast `_reach` and `encode` give, bit for bit, the features of the
straightforward encoder they replaced (kept here as the reference: every cell, node and origin as
one broadcast array, no tables across slots)."""

from dataclasses import replace

import numpy as np
import pytest
from test_general_numpy import random_states

from planner.learning.general import (
    CELLS_SCALE,
    FAR_CELLS,
    MOVE_FEATURES,
    NODE_FEATURES,
    NUM_MOVES,
    PAIR_FEATURES,
    SENDS_CAP,
    SLOTS_SCALE,
    StateEncoder,
)
from twin.generator import GeneratorSettings, generate_scenario
from twin.model import IDLE, Model, State


class ReferenceEncoder(StateEncoder):
    """encode_state as it was before the tables (encoding version 2, commit 17a1dd0)."""

    def _reach(
        self, origins: np.ndarray, slots_left: int, battery: np.ndarray, later: bool
    ) -> tuple[np.ndarray, ...]:
        """Per origin cell (the UAV there with `slots_left` = tau - n + 1 slots from its slot n) and
        node, over the cells it can still send from on a way to L_f (`later`: from slot n + 1 on):
        (cells to the nearest cell the node's battery pays an update from, the detour to it in slots,
        the fewest quanta an update costs in reach). Shapes (len(origins), M); FAR_CELLS or inf when
        there is no such cell."""
        model = self.model
        dist = self.cell_distance[origins]  # (K, cells)
        if later:
            dist = np.maximum(dist, 1)  # at the origin itself: one slot of I first
        via = dist + model.distance_to_final[None, :]  # slots from the origin to L_f through each cell
        reach = (via <= slots_left) & self.sending_cell[None, :]
        payable = reach[:, :, None] & (self.quanta[None, :, :] <= battery[None, None, :])  # (K, cells, M)
        far = FAR_CELLS * CELLS_SCALE
        to_payable = np.where(payable, dist[:, :, None], np.inf).min(axis=1)  # (K, M)
        detour = np.where(payable, via[:, :, None], np.inf).min(axis=1)
        detour = detour - model.distance_to_final[origins][:, None]
        cheapest = np.where(reach[:, :, None], self.quanta[None, :, :], np.inf).min(axis=1)
        return np.minimum(to_payable, far), np.minimum(detour, far), cheapest

    def encode(self, state: State) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(nodes (M, NODE_FEATURES), uav (UAV_FEATURES,), moves (5, MOVE_FEATURES),
        pairs (5, M, PAIR_FEATURES)), float32."""
        model = self.model
        m = model.num_nodes
        cell = model.cell_index(state.cell)
        ux, uy = state.cell
        aoi = np.asarray(state.aoi, dtype=np.float64)
        battery = np.asarray(state.battery, dtype=np.float64)
        slots_left = model.tau - state.slot + 1
        slack = model.slack(state)
        dx, dy = self.node_x - ux, self.node_y - uy
        dist = np.abs(dx) + np.abs(dy)
        next_cells = model.next_cell[cell]  # (5,)
        sends_next = np.minimum(battery[None, :] // self.quanta[next_cells], SENDS_CAP) / SENDS_CAP  # (5, M)
        here = self.quanta[cell]
        # where the battery can still pay: from this cell (later slots) and from each next cell
        to_payable, detour, cheapest_later = self._reach(np.array([cell]), slots_left, battery, later=True)
        next_to_payable, next_detour, next_cheapest = self._reach(
            next_cells, slots_left - 1, battery, later=False
        )
        cheapest_later = cheapest_later[0]
        can_send = battery >= here
        after_send = np.where(can_send, battery - here, 0.0)
        nodes = np.empty((m, NODE_FEATURES), dtype=np.float32)
        nodes[:, 0] = dx / CELLS_SCALE
        nodes[:, 1] = dy / CELLS_SCALE
        nodes[:, 2] = dist / CELLS_SCALE
        nodes[:, 3:8] = sends_next.T
        nodes[:, 8] = can_send
        nodes[:, 9] = np.log1p(here) / 5.0
        nodes[:, 10] = battery / self.battery_max
        nodes[:, 11] = np.log1p(battery) / 5.0
        nodes[:, 12] = aoi / self.aoi_max
        nodes[:, 13] = aoi / SLOTS_SCALE
        nodes[:, 14] = self.aoi_max / SLOTS_SCALE
        nodes[:, 15] = self.weights * m
        nodes[:, 16] = self.weight_share
        nodes[:, 17] = self.weight_share * aoi / self.aoi_max  # this node's share of c(n)
        nodes[:, 18] = self.node_to_final
        nodes[:, 19] = np.minimum(aoi + slots_left, self.aoi_max) / SLOTS_SCALE  # its AoI if never updated
        # the energy an update costs here, in what the battery still pays and against the cheapest
        # update still in reach: sending here spends what would pay for later, cheaper ones
        nodes[:, 20] = np.minimum(here / np.maximum(battery, 1.0), 2.0) / 2.0
        nodes[:, 21] = np.minimum(battery // cheapest_later, SENDS_CAP) / SENDS_CAP  # 0 when none in reach
        nodes[:, 22] = np.minimum(after_send // cheapest_later, SENDS_CAP) / SENDS_CAP
        nodes[:, 23] = np.clip(np.log(here / np.minimum(cheapest_later, 1e6)), -3.0, 3.0) / 3.0
        nodes[:, 24] = to_payable[0] / CELLS_SCALE
        nodes[:, 25] = detour[0] / SLOTS_SCALE
        nodes[:, 26] = to_payable[0] < FAR_CELLS * CELLS_SCALE  # a later update of it fits in the slack
        fx, fy = self.final[0] - ux, self.final[1] - uy
        distance_final = model.distance_to_final[cell]
        uav = np.array(
            [
                slack / SLOTS_SCALE,
                slack / max(slots_left, 1),
                slots_left / SLOTS_SCALE,
                slots_left / model.tau,
                fx / CELLS_SCALE,
                fy / CELLS_SCALE,
                distance_final / CELLS_SCALE,
                float(np.dot(self.weights, aoi)) / self.worst_cost,
                m / 8.0,
                float(model.arrived(state)),
            ],
            dtype=np.float32,
        )
        moves = np.zeros((NUM_MOVES, MOVE_FEATURES), dtype=np.float32)
        moves[:, 0] = model.distance_to_final[next_cells] - distance_final  # -1, 0 or +1
        moves[:, 1] = next_cells == cell  # stays (I, or a move off the grid)
        moves[:, 2] = model.move_mask(state)
        moves[:, 3] = (model.cell_x[next_cells] - ux) * fx / CELLS_SCALE  # along the way to L_f
        moves[:, 4] = (model.cell_y[next_cells] - uy) * fy / CELLS_SCALE
        moves[:, 5] = np.arange(NUM_MOVES) == IDLE
        # reaching L_f ends data collection (docs/model.md): early, every AoI then ages to tau
        arrives = next_cells == model.final_index
        moves[:, 6] = arrives
        moves[:, 7] = arrives * (slots_left - 1) / SLOTS_SCALE
        nx = model.cell_x[next_cells][:, None]
        ny = model.cell_y[next_cells][:, None]
        next_dist = np.abs(self.node_x[None, :] - nx) + np.abs(self.node_y[None, :] - ny)  # (5, M)
        pairs = np.empty((NUM_MOVES, m, PAIR_FEATURES), dtype=np.float32)
        pairs[:, :, 0] = next_dist - dist[None, :]
        pairs[:, :, 1] = next_dist / CELLS_SCALE
        pairs[:, :, 2] = sends_next
        # the node can still be visited on the way to L_f from the next cell
        pairs[:, :, 3] = next_dist + self.node_to_final[None, :] * CELLS_SCALE <= slots_left - 1
        # from the next cell: how near a cell the node can pay from (after this slot's send or not)
        pairs[:, :, 4] = next_to_payable / CELLS_SCALE
        pairs[:, :, 5] = np.clip(next_to_payable - to_payable, -1.0, 1.0)  # closing in on it, or not
        pairs[:, :, 6] = next_detour / SLOTS_SCALE
        pairs[:, :, 7] = next_to_payable < FAR_CELLS * CELLS_SCALE
        pairs[:, :, 8] = np.minimum(battery[None, :] // next_cheapest, SENDS_CAP) / SENDS_CAP
        return nodes, uav, moves, pairs


def assert_bit_identical(model: Model, states: list) -> None:
    fast, reference = StateEncoder(model), ReferenceEncoder(model)
    for state in states:
        for got, expected in zip(fast.encode(state), reference.encode(state), strict=True):
            assert got.dtype == expected.dtype == np.float32 and got.shape == expected.shape
            assert np.array_equal(got.view(np.uint32), expected.view(np.uint32)), state


@pytest.mark.parametrize(
    "settings", [GeneratorSettings(), GeneratorSettings(grid_min=20, nodes_min=8, tau_max=150)]
)
def test_the_fast_encoder_gives_the_reference_features_bit_for_bit(settings):
    rng = np.random.default_rng(11)
    for seed in range(12):
        model = Model(generate_scenario(seed, settings))
        assert_bit_identical(model, random_states(model, rng, 25))


def test_bit_identical_where_batteries_run_dry_and_the_slack_runs_out():
    """Empty payable runs (a flat battery, first, last and middle nodes) and late slots, where no
    cell is in reach of the cheapest-first head and the whole list is searched."""
    rng = np.random.default_rng(12)
    for seed in range(6):
        model = Model(generate_scenario(seed, GeneratorSettings(nodes_min=3)))
        states = []
        for state in random_states(model, rng, 20):
            m = model.num_nodes
            for dry in ([0], [m - 1], [m // 2], list(range(m))):
                battery = list(state.battery)
                for j in dry:
                    battery[j] = 0
                states.append(replace(state, battery=tuple(battery)))
        assert_bit_identical(model, states)
