"""The general planner: one network that scores the actions of any scenario (any grid, M, tau).

Its input is not a fixed-size vector but a set: one feature row per node, plus the UAV's own
features, plus features of each of the 5 moves and of each (move, node) pair (`encode_state`,
version `ENCODING_VERSION`). Offsets are in cells, energies in updates a battery still pays, times
in slots: the same numbers mean the same thing on every field. The network (`GeneralNetwork`)
embeds every node with the UAV's features, mixes the nodes by self-attention (no positional
encoding: permuting the nodes permutes the node part of its output), pools them into a context,
and scores every (move, node) action with a small head; the "nobody" choice (node 0) has a head of
its own. Lower scores are better, as the DQN's Q, and the greedy policy takes the feasible action of
least score; but they are the negated logits of the imitation's softmax (`general_train`), with no
unit, not a cost-to-go in G (`general_beam`'s docstring).

`GeneralPolicy` ("general") plays a trained network greedily, masked by A(s(n)), or with
`beam_width` > 1 plans with the network as a heuristic (`general_beam`) and follows that plan,
greedy wherever the vehicle is off it; checkpoints are a tensor file read with
`torch.load(..., weights_only=True)` plus a JSON side file (metadata: the generator settings, the
encoding version, the training steps), as the DQN's.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from planner.learning.checkpoint import (
    SHIPPED_DIR,
    CheckpointError,
    _replace_atomically,
    load_tensors,
    metadata_path,
    read_metadata,
)
from planner.learning.general_numpy import NumpyGeneralNetwork
from twin.model import IDLE, MOVES, Model, State

# Bump on any change of `encode_state`'s features: a checkpoint of another version is refused.
ENCODING_VERSION = 2
FORMAT = "uav-aoi-planner/general-checkpoint"
SHIPPED_GENERAL = SHIPPED_DIR / "general.pt"
NUM_MOVES = len(MOVES)
# Scales that make the features O(1) on every field of the generator's ranges.
CELLS_SCALE = 10.0  # offsets and distances, cells
SLOTS_SCALE = 50.0  # slots and AoI
SENDS_CAP = 10  # updates a battery can still pay, counted up to this
NODE_FEATURES = 27
UAV_FEATURES = 10
MOVE_FEATURES = 8
PAIR_FEATURES = 9
FAR_CELLS = 4.0  # "no such cell in reach", in CELLS_SCALE units
NONE = np.int32(2**30)  # `_reach`'s "no cell" before the cap at FAR_CELLS
CHEAP_HEAD = 12  # the cheapest cells per node looked at first for the cheapest update in reach


@dataclass(frozen=True)
class GeneralConfig:
    """The network's sizes."""

    width: int = 32
    """units of every embedding"""
    heads: int = 4
    """attention heads"""
    layers: int = 2
    """self-attention layers over the nodes"""

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> GeneralConfig:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise CheckpointError(f"unknown network settings {unknown}")
        return cls(**data)


def _sends(battery: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """Updates a battery pays at `cost` quanta each (inf: none), up to SENDS_CAP, scaled to 0..1.
    floor(a / b) is a // b for these whole counts (far below 2**53) at a fraction of its cost."""
    return np.minimum(np.floor(battery / cost), SENDS_CAP) / SENDS_CAP


class StateEncoder:
    """`encode_state` for one scenario, its tables read once (`Model`'s, as numpy arrays)."""

    def __init__(self, model: Model):
        self.model = model
        s = model.scenario
        self.node_x = np.array([n.cell[0] for n in s.nodes], dtype=np.float64)
        self.node_y = np.array([n.cell[1] for n in s.nodes], dtype=np.float64)
        self.final = np.array(s.final, dtype=np.float64)
        self.quanta = np.maximum(model.transmit_quanta, 1).astype(np.float64)  # (cells, M)
        self.weights = model.weights
        self.aoi_max = model.aoi_max.astype(np.float64)
        self.battery_max = np.maximum(model.battery_max, 1).astype(np.float64)
        self.worst_cost = float(np.dot(self.weights, self.aoi_max))  # sum lambda A_max: c(n)'s cap
        self.weight_share = self.weights * self.aoi_max / self.worst_cost
        self.node_to_final = (
            np.abs(self.node_x - self.final[0]) + np.abs(self.node_y - self.final[1])
        ) / CELLS_SCALE
        cx, cy = model.cell_x, model.cell_y
        # int32 tables: half the bytes of int64 for every gather and compare of `_reach`
        cell_distance = np.abs(cx[:, None] - cx[None, :]) + np.abs(cy[:, None] - cy[None, :])
        self.cell_distance = cell_distance.astype(np.int32)
        # slots from an origin (row) to L_f through each cell (column)
        self.via_final = (cell_distance + model.distance_to_final[None, :]).astype(np.int32)
        # a send needs the UAV in the cell before it arrives at L_f: L_f itself never sends
        self.sending_cell = np.arange(model.num_cells) != model.final_index
        sending = np.flatnonzero(self.sending_cell)
        # per node, the sending cells by the quanta an update costs there, cheapest first: the
        # cheapest update in reach is the first of them in reach
        by_quanta = np.argsort(self.quanta[sending].T, axis=1, kind="stable")  # (M, sending cells)
        self.cheap_cells = sending[by_quanta]
        self.cheap_quanta = np.take_along_axis(self.quanta[sending].T, by_quanta, axis=1)
        self.cheap_head = np.ascontiguousarray(self.cheap_cells[:, :CHEAP_HEAD])
        self._later = np.arange(1 + NUM_MOVES) == 0  # _reach's rows: this cell, then the next cells
        # `_reach_rows`' tables: uint8 where every slot count through a cell (at most 3 (G - 1) + 1)
        # fits with room for "none" (255) less D(L) above FAR_CELLS, a quarter of int32's bytes
        self.use_reach_type(np.uint8 if int(self.via_final.max()) + 1 < 200 else np.int32)
        # (cells, M): what an update costs from each cell, inf from L_f (it never sends)
        self._payable_quanta_cells = np.where(self.sending_cell[:, None], self.quanta, np.inf)
        self._payable_for: bytes | None = None  # the battery `_payable` was made for
        self._payable: tuple[np.ndarray, ...] = ()

    def use_reach_type(self, kind: type) -> None:
        """`_reach_rows`' integer type: np.uint8 (255 is "none") or np.int32 (NONE)."""
        self._reach_type = kind
        self._reach_none = np.iinfo(np.uint8).max if kind is np.uint8 else NONE
        self._distance_small = self.cell_distance.astype(kind)
        self._via_small = self.via_final.astype(kind)

    def _payable_cells(self, battery: np.ndarray) -> tuple[np.ndarray, ...]:
        """The sending cells each node's battery pays an update from, all nodes' in one flat array:
        (cells, the index where each node's run starts, whether it has any). Kept while the battery
        does not change (it changes on a send only)."""
        key = battery.tobytes()
        if key != self._payable_for:
            payable = self.sending_cell[:, None] & (self.quanta <= battery[None, :])  # (cells, M)
            node, cell = np.nonzero(payable.T)  # by node, then cell
            counts = np.bincount(node, minlength=payable.shape[1])
            starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
            # reduceat reads one element at a run's start even when the run is empty: a last
            # column that is never in reach, and the empty runs set to inf after
            self._payable = (np.append(cell, 0), starts, counts > 0)
            self._payable_for = key
        return self._payable

    def _reach(
        self, origins: np.ndarray, slots_left: np.ndarray, battery: np.ndarray, later: np.ndarray
    ) -> tuple[np.ndarray, ...]:
        """Per origin cell (the UAV there with `slots_left` = tau - n + 1 slots from its slot n) and
        node, over the cells it can still send from on a way to L_f (`later`: from slot n + 1 on):
        (cells to the nearest cell the node's battery pays an update from, the detour to it in slots,
        the fewest quanta an update costs in reach). `slots_left` and `later` are per origin; shapes
        (len(origins), M); FAR_CELLS or inf when there is no such cell."""
        model = self.model
        m = self.quanta.shape[1]
        dist = self.cell_distance[origins]  # (K, cells)
        via = self.via_final[origins]  # slots from the origin to L_f through each cell
        rows = np.flatnonzero(later)
        dist[rows, origins[rows]] = 1  # at the origin itself: one slot of I first
        via[rows, origins[rows]] += 1
        limit = slots_left.astype(np.int32)[:, None]
        far = int(FAR_CELLS * CELLS_SCALE)
        cells, starts, has_any = self._payable_cells(battery)
        via_payable = np.take(via, cells, axis=1)
        out_of_reach = via_payable > limit
        out_of_reach[:, -1] = True  # the last column is no cell
        # min over the payable cells in reach, NONE elsewhere: then capped at `far` as FAR_CELLS
        to_payable = np.minimum.reduceat(
            np.where(out_of_reach, NONE, np.take(dist, cells, axis=1)), starts, axis=1
        )
        detour = np.minimum.reduceat(np.where(out_of_reach, NONE, via_payable), starts, axis=1)
        to_payable[:, ~has_any] = NONE
        detour[:, ~has_any] = NONE
        detour -= model.distance_to_final[origins].astype(np.int32)[:, None]
        # the cheapest update in reach: the first cell in reach of the node's cheapest-first list,
        # looked for among its first few cells, then in the whole list where none of them is
        in_reach = via[:, self.cheap_head] <= limit[:, :, None]  # (K, M, CHEAP_HEAD)
        first = in_reach.argmax(axis=2)
        found = in_reach.any(axis=2)
        if not found.all():
            ks, js = np.nonzero(~found)
            whole = via[ks[:, None], self.cheap_cells[js]] <= limit[ks]  # (pairs, sending cells)
            first[ks, js] = whole.argmax(axis=1)
            found[ks, js] = whole[np.arange(len(ks)), first[ks, js]]
        cheapest = np.where(found, self.cheap_quanta[np.arange(m)[None, :], first], np.inf)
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
        sends_next = _sends(battery[None, :], self.quanta[next_cells])  # (5, M)
        here = self.quanta[cell]
        # where the battery can still pay: from this cell (later slots) and from each next cell
        # one _reach for this cell (later slots) and the next cells (from the next slot)
        reach = self._reach(
            np.concatenate([[cell], next_cells]),
            np.array([slots_left] + [slots_left - 1] * NUM_MOVES),
            battery,
            self._later,
        )
        to_payable, detour, cheapest = (r[:1] for r in reach)
        next_to_payable, next_detour, next_cheapest = (r[1:] for r in reach)
        cheapest_later = cheapest[0]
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
        nodes[:, 21] = _sends(battery, cheapest_later)  # 0 when none in reach
        nodes[:, 22] = _sends(after_send, cheapest_later)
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
        pairs[:, :, 8] = _sends(battery[None, :], next_cheapest)
        return nodes, uav, moves, pairs

    def _reach_rows(
        self, origins: np.ndarray, slots_left: np.ndarray, battery: np.ndarray
    ) -> tuple[np.ndarray, ...]:
        """`_reach` for K states at once, each with its own battery: origins (K, 1 + 5), this cell
        (later slots) then the next cells (from the next slot), `slots_left` (K, 1 + 5) and
        `battery` (K, M); shapes (K, 1 + 5, M). Dense over (state, origin, node, cell) instead of
        `_payable_cells`' runs of one battery: the same minima of the same whole numbers."""
        model = self.model
        k, r = origins.shape
        flat = origins.reshape(-1)
        dist = self._distance_small[flat]  # (K * 6, cells)
        via = self._via_small[flat]
        rows = np.flatnonzero(np.tile(self._later, k))
        dist[rows, flat[rows]] = 1  # at the origin itself: one slot of I first
        via[rows, flat[rows]] += 1
        limit = slots_left.reshape(-1, 1).astype(np.int32)  # (K * 6, 1); may be below 0
        far = int(FAR_CELLS * CELLS_SCALE)
        none = self._reach_type(self._reach_none)
        in_reach = via <= limit  # (K * 6, cells)
        pays = self._payable_quanta_cells[:, None, :] <= battery[None, :, :]  # (cells, K, M)
        # only the cells some origin reaches and some battery pays from can be a minimum
        useful = np.flatnonzero(in_reach.any(axis=0) & pays.any(axis=(1, 2)))
        # "none" where the battery cannot pay from the cell; cells first: the minima over cells are
        # then elementwise minima of contiguous slabs, several times faster in numpy than a
        # reduction along the last axis
        blocked = (~pays[useful]).view(np.uint8) * none  # (useful cells, K, M)
        to_payable, detour = (
            np.maximum(
                np.where(in_reach[:, useful], table[:, useful], none).T.reshape(-1, k, r, 1),
                blocked[:, :, None, :],
            )
            .min(axis=0, initial=none)
            .astype(np.int32)
            for table in (dist, via)
        )  # (K, 6, M)
        # "none" less the distance to L_f stays above `far`: capped at it as `_reach`'s NONE is
        detour -= model.distance_to_final[origins].astype(np.int32)[:, :, None]
        # the cheapest update in reach (whatever the battery): as `_reach`, over all K * 6 rows
        m = self.quanta.shape[1]
        reach = via[:, self.cheap_head] <= limit[:, :, None]  # (K * 6, M, CHEAP_HEAD)
        first = reach.argmax(axis=2)
        found = reach.any(axis=2)
        if not found.all():
            ks, js = np.nonzero(~found)
            whole = via[ks[:, None], self.cheap_cells[js]] <= limit[ks]
            first[ks, js] = whole.argmax(axis=1)
            found[ks, js] = whole[np.arange(len(ks)), first[ks, js]]
        cheapest = np.where(found, self.cheap_quanta[np.arange(m)[None, :], first], np.inf)
        return np.minimum(to_payable, far), np.minimum(detour, far), cheapest.reshape(k, r, m)

    def encode_batch(self, states: list[State]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """`encode` of each state, stacked on a first axis (`encode_rows`)."""
        model = self.model
        return self.encode_rows(
            np.array([s.slot for s in states], dtype=np.int64),
            np.array([model.cell_index(s.cell) for s in states], dtype=np.int64),
            np.array([s.aoi for s in states], dtype=np.int64).reshape(len(states), model.num_nodes),
            np.array([s.battery for s in states], dtype=np.int64).reshape(len(states), model.num_nodes),
        )

    def encode_rows(
        self, slot: np.ndarray | int, cell: np.ndarray, aoi: np.ndarray, battery: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """`encode` of K states given as rows: their slots (or one for all), cell indices (K,),
        AoIs and batteries (K, M); `encode`'s arrays with a first axis of K, bit for bit
        (tests/test_general_batch_encoder.py). One pass of numpy for a whole beam's slot."""
        model = self.model
        m = model.num_nodes
        cell = np.asarray(cell, dtype=np.int64)
        k = len(cell)
        slot = np.broadcast_to(np.asarray(slot, dtype=np.int64), (k,))
        ux, uy = model.cell_x[cell].astype(np.float64), model.cell_y[cell].astype(np.float64)
        aoi = np.asarray(aoi, dtype=np.float64).reshape(k, m)
        battery = np.asarray(battery, dtype=np.float64).reshape(k, m)
        slots_left = model.tau - slot + 1
        distance_final = model.distance_to_final[cell]
        slack = slots_left - distance_final
        dx, dy = self.node_x[None, :] - ux[:, None], self.node_y[None, :] - uy[:, None]
        dist = np.abs(dx) + np.abs(dy)  # (K, M)
        next_cells = model.next_cell[cell]  # (K, 5)
        sends_next = _sends(battery[:, None, :], self.quanta[next_cells])  # (K, 5, M)
        here = self.quanta[cell]  # (K, M)
        origins = np.concatenate([cell[:, None], next_cells], axis=1)
        lefts = np.concatenate(
            [slots_left[:, None], np.repeat(slots_left[:, None] - 1, NUM_MOVES, axis=1)], axis=1
        )
        reach = self._reach_rows(origins, lefts, battery)
        to_payable, detour, cheapest = (r[:, 0] for r in reach)  # (K, M)
        next_to_payable, next_detour, next_cheapest = (r[:, 1:] for r in reach)  # (K, 5, M)
        cheapest_later = cheapest
        can_send = battery >= here
        after_send = np.where(can_send, battery - here, 0.0)
        nodes = np.empty((k, m, NODE_FEATURES), dtype=np.float32)
        nodes[:, :, 0] = dx / CELLS_SCALE
        nodes[:, :, 1] = dy / CELLS_SCALE
        nodes[:, :, 2] = dist / CELLS_SCALE
        nodes[:, :, 3:8] = sends_next.transpose(0, 2, 1)
        nodes[:, :, 8] = can_send
        nodes[:, :, 9] = np.log1p(here) / 5.0
        nodes[:, :, 10] = battery / self.battery_max
        nodes[:, :, 11] = np.log1p(battery) / 5.0
        nodes[:, :, 12] = aoi / self.aoi_max
        nodes[:, :, 13] = aoi / SLOTS_SCALE
        nodes[:, :, 14] = self.aoi_max / SLOTS_SCALE
        nodes[:, :, 15] = self.weights * m
        nodes[:, :, 16] = self.weight_share
        nodes[:, :, 17] = self.weight_share * aoi / self.aoi_max
        nodes[:, :, 18] = self.node_to_final
        nodes[:, :, 19] = np.minimum(aoi + slots_left[:, None], self.aoi_max) / SLOTS_SCALE
        nodes[:, :, 20] = np.minimum(here / np.maximum(battery, 1.0), 2.0) / 2.0
        nodes[:, :, 21] = _sends(battery, cheapest_later)
        nodes[:, :, 22] = _sends(after_send, cheapest_later)
        nodes[:, :, 23] = np.clip(np.log(here / np.minimum(cheapest_later, 1e6)), -3.0, 3.0) / 3.0
        nodes[:, :, 24] = to_payable / CELLS_SCALE
        nodes[:, :, 25] = detour / SLOTS_SCALE
        nodes[:, :, 26] = to_payable < FAR_CELLS * CELLS_SCALE
        fx, fy = self.final[0] - ux, self.final[1] - uy
        arrived = (slot >= 2) & (cell == model.final_index)
        uav = np.empty((k, UAV_FEATURES), dtype=np.float32)
        uav[:, 0] = slack / SLOTS_SCALE
        uav[:, 1] = slack / np.maximum(slots_left, 1)
        uav[:, 2] = slots_left / SLOTS_SCALE
        uav[:, 3] = slots_left / model.tau
        uav[:, 4] = fx / CELLS_SCALE
        uav[:, 5] = fy / CELLS_SCALE
        uav[:, 6] = distance_final / CELLS_SCALE
        # one dot per row, as `encode`'s: a matrix product may round its sum otherwise
        uav[:, 7] = [float(np.dot(self.weights, a)) / self.worst_cost for a in aoi]
        uav[:, 8] = m / 8.0
        uav[:, 9] = arrived
        moves = np.zeros((k, NUM_MOVES, MOVE_FEATURES), dtype=np.float32)
        moves[:, :, 0] = model.distance_to_final[next_cells] - distance_final[:, None]
        moves[:, :, 1] = next_cells == cell[:, None]
        moves[:, :, 2] = model.move_masks(slot, cell)
        moves[:, :, 3] = (model.cell_x[next_cells] - ux[:, None]) * fx[:, None] / CELLS_SCALE
        moves[:, :, 4] = (model.cell_y[next_cells] - uy[:, None]) * fy[:, None] / CELLS_SCALE
        moves[:, :, 5] = np.arange(NUM_MOVES) == IDLE
        arrives = next_cells == model.final_index
        moves[:, :, 6] = arrives
        moves[:, :, 7] = arrives * (slots_left[:, None] - 1) / SLOTS_SCALE
        nx = model.cell_x[next_cells][:, :, None]
        ny = model.cell_y[next_cells][:, :, None]
        next_dist = np.abs(self.node_x - nx) + np.abs(self.node_y - ny)  # (K, 5, M)
        pairs = np.empty((k, NUM_MOVES, m, PAIR_FEATURES), dtype=np.float32)
        pairs[..., 0] = next_dist - dist[:, None, :]
        pairs[..., 1] = next_dist / CELLS_SCALE
        pairs[..., 2] = sends_next
        pairs[..., 3] = next_dist + self.node_to_final * CELLS_SCALE <= slots_left[:, None, None] - 1
        pairs[..., 4] = next_to_payable / CELLS_SCALE
        pairs[..., 5] = np.clip(next_to_payable - to_payable[:, None, :], -1.0, 1.0)
        pairs[..., 6] = next_detour / SLOTS_SCALE
        pairs[..., 7] = next_to_payable < FAR_CELLS * CELLS_SCALE
        pairs[..., 8] = _sends(battery[:, None, :], next_cheapest)
        return nodes, uav, moves, pairs


class _AttentionLayer(nn.Module):
    """Self-attention over the nodes with a residual and a feed-forward block (pre-norm)."""

    def __init__(self, width: int, heads: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(width)
        self.attention = nn.MultiheadAttention(width, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(width)
        self.feed = nn.Sequential(nn.Linear(width, 2 * width), nn.ReLU(), nn.Linear(2 * width, width))

    def forward(self, h: torch.Tensor, padding: torch.Tensor | None) -> torch.Tensor:
        x = self.norm1(h)
        h = h + self.attention(x, x, x, key_padding_mask=padding, need_weights=False)[0]
        return h + self.feed(self.norm2(h))


class GeneralNetwork(nn.Module):
    """Scores of the 5 (M + 1) actions, as `Model.encode_action` numbers them: costs, lower is better.

    Batched inputs: nodes (B, M, NODE_FEATURES), uav (B, UAV_FEATURES), moves (B, 5,
    MOVE_FEATURES), pairs (B, 5, M, PAIR_FEATURES) and `valid` (B, M) (False: a padding node of a
    scenario with fewer nodes than the batch's largest). Returns (B, 5, M + 1).
    """

    def __init__(self, config: GeneralConfig = GeneralConfig()):
        super().__init__()
        w = config.width
        self.config = config
        self.node_in = nn.Sequential(nn.Linear(NODE_FEATURES + UAV_FEATURES, w), nn.ReLU(), nn.Linear(w, w))
        self.layers = nn.ModuleList(_AttentionLayer(w, config.heads) for _ in range(config.layers))
        self.uav_in = nn.Sequential(nn.Linear(UAV_FEATURES, w), nn.ReLU())
        self.move_in = nn.Sequential(nn.Linear(MOVE_FEATURES, w), nn.ReLU())
        self.context = nn.Sequential(nn.Linear(3 * w, w), nn.ReLU())
        # (move, node j): one hidden layer over the node's embedding, the context, the move's and
        # the pair's features, its first layer split by input so each part is projected once
        self.pair_node = nn.Linear(w, w)
        self.pair_context = nn.Linear(w, w, bias=False)
        self.pair_move = nn.Linear(w, w, bias=False)
        self.pair_features = nn.Linear(PAIR_FEATURES, w, bias=False)
        self.pair_out = nn.Sequential(nn.ReLU(), nn.Linear(w, 1))
        # (move, nobody): the context, the move, and its (move, node) hidden units pooled over the
        # nodes (mean, max): without them "nobody" cannot tell a move toward the nodes from one away
        self.none_head = nn.Sequential(nn.Linear(4 * w, w), nn.ReLU(), nn.Linear(w, 1))

    def forward(self, nodes, uav, moves, pairs, valid) -> torch.Tensor:
        b, m, _ = nodes.shape
        h = self.node_in(torch.cat([nodes, uav[:, None, :].expand(b, m, uav.shape[-1])], dim=-1))
        padding = None if bool(valid.all()) else ~valid
        for layer in self.layers:
            h = layer(h, padding)
        weight = valid.to(h.dtype)[..., None]
        mean = (h * weight).sum(1) / weight.sum(1).clamp(min=1.0)
        peak = h.masked_fill(~valid[..., None], -1e4).max(dim=1).values
        ctx = self.context(torch.cat([mean, peak, self.uav_in(uav)], dim=-1))  # (B, w)
        move = self.move_in(moves)  # (B, 5, w)
        w = h.shape[-1]
        hidden = (
            self.pair_node(h)[:, None, :, :]
            + (self.pair_context(ctx)[:, None, :] + self.pair_move(move))[:, :, None, :]
            + self.pair_features(pairs)
        )  # (B, 5, M, w)
        node_scores = self.pair_out(hidden).squeeze(-1)  # (B, 5, M)
        active = torch.relu(hidden)
        node_valid = valid[:, None, :, None]  # (B, 1, M, 1)
        pair_mean = (active * node_valid).sum(2) / node_valid.sum(2).clamp(min=1)  # (B, 5, w)
        pair_peak = active.masked_fill(~node_valid, 0.0).max(dim=2).values  # ReLU units: 0 is their floor
        none_scores = self.none_head(
            torch.cat([ctx[:, None, :].expand(b, NUM_MOVES, w), move, pair_mean, pair_peak], dim=-1)
        )
        return torch.cat([none_scores, node_scores], dim=-1)  # (B, 5, M + 1)


def state_tensors(encoder: StateEncoder, state: State) -> tuple[torch.Tensor, ...]:
    """One state as a batch of one: the network's inputs."""
    nodes, uav, moves, pairs = encoder.encode(state)
    valid = torch.ones((1, nodes.shape[0]), dtype=torch.bool)
    return (
        torch.from_numpy(nodes)[None],
        torch.from_numpy(uav)[None],
        torch.from_numpy(moves)[None],
        torch.from_numpy(pairs)[None],
        valid,
    )


def greedy_general_action(network: GeneralNetwork, encoder: StateEncoder, state: State) -> int:
    """The feasible action of least score at `state`."""
    model = encoder.model
    with torch.inference_mode():
        scores = network(*state_tensors(encoder, state)).reshape(-1).numpy()
    return int(np.where(model.action_mask(state), scores, np.inf).argmin())


def fast_general_action(forward: NumpyGeneralNetwork, encoder: StateEncoder, state: State) -> int:
    """`greedy_general_action` through the numpy forward of the network (the same scores)."""
    scores = forward(*encoder.encode(state)).reshape(-1)
    return int(np.where(encoder.model.action_mask(state), scores, np.inf).argmin())


def general_episode(
    network: GeneralNetwork | NumpyGeneralNetwork,
    model: Model,
    *,
    state: State | None = None,
    encoder: StateEncoder | None = None,
) -> tuple[float, list[int]]:
    """One greedy episode in the twin from `state` (default s(1)): (G over its slots, its actions)."""
    encoder = encoder if encoder is not None and encoder.model is model else StateEncoder(model)
    # the weights as they are now
    forward = network if isinstance(network, NumpyGeneralNetwork) else NumpyGeneralNetwork(network)
    state = state or model.initial_state()
    states, actions = [state], []
    while not model.done(state):
        action = (
            fast_general_action(forward, encoder, state)
            if not model.arrived(state)
            else model.encode_action("I", 0)
        )
        state, _ = model.step(state, action)
        states.append(state)
        actions.append(action)
    return model.sum_aoi_of_states(states[:-1]), actions


class GeneralPolicy:
    """The general network's policy (name "general"), on any scenario. With `beam_width` 1 and no
    `polish_states` it plays the network greedily; else `reset` plans with `general_beam` from s(1)
    (width 1: the greedy rollout), then `polish_states` states of local search around that plan
    (`planner.search.local.improve`, deterministic), and `act` follows the plan while the state is
    the one it predicted, and decides by the network's greedy action wherever the vehicle is off it
    (a decision per slot, no replanning)."""

    name = "general"

    def __init__(self, network: GeneralNetwork, metadata: dict, beam_width: int = 1, polish_states: int = 0):
        if beam_width < 1:
            raise ValueError(f"the general beam's width must be at least 1, got {beam_width}")
        if polish_states < 0:
            raise ValueError(f"the general plan's local search states must be 0 or more, got {polish_states}")
        self.network = network.eval()
        self.metadata = metadata
        self.beam_width = beam_width
        self.polish_states = polish_states
        self._forward = NumpyGeneralNetwork(self.network)  # a decision in a fraction of torch's time
        self._encoder: StateEncoder | None = None
        self.plan = None  # the latest `BeamPlan` (beam_width > 1)
        self._plan_states: list[State] = []  # the states it predicts, s(1)..s(tau + 1)

    @classmethod
    def from_checkpoint(
        cls, path: str | Path = SHIPPED_GENERAL, beam_width: int = 1, polish_states: int = 0
    ) -> GeneralPolicy:
        network, metadata = load_general(path)
        return cls(network, metadata, beam_width, polish_states)

    def reset(self, model: Model, seed: int | None = None) -> None:
        stale = self._encoder is None or self._encoder.model is not model
        if stale:
            self._encoder = StateEncoder(model)
        if not self._forward.is_current(self.network):  # trained since: the new weights
            self._forward = NumpyGeneralNetwork(self.network)
            stale = True
        planned = self.beam_width > 1 or self.polish_states > 0
        if planned and (stale or self.plan is None):  # deterministic: one plan per model
            from planner.learning.general_beam import general_beam, polished  # they build on this module

            assert self._encoder is not None
            self.plan = general_beam(self._forward, model, self.beam_width, encoder=self._encoder)
            if self.polish_states > 0:
                self.plan = polished(model, self.plan, self.polish_states)
            self._plan_states = model.rollout(self.plan.actions)[0]

    def act(self, state: State) -> int:
        assert self._encoder is not None, "reset() first"
        model = self._encoder.model
        if model.arrived(state):
            return model.encode_action("I", 0)
        if self.plan is not None:
            k = state.slot - 1
            if k < len(self.plan.actions) and self._plan_states[k] == state:
                return self.plan.actions[k]
        return fast_general_action(self._forward, self._encoder, state)


def save_general(path: str | Path, network: GeneralNetwork, metadata: dict) -> Path:
    """`path` (.pt: the weights alone) and its .json metadata, each written atomically."""
    path = Path(path).with_suffix(".pt")
    path.parent.mkdir(parents=True, exist_ok=True)
    body = {
        "format": FORMAT,
        "encoding_version": ENCODING_VERSION,
        "network": network.config.to_json(),
        **metadata,
    }
    state = {k: v.detach().cpu().clone() for k, v in network.state_dict().items()}
    _replace_atomically(path, lambda p: torch.save(state, p))
    _replace_atomically(metadata_path(path), lambda p: p.write_text(json.dumps(body, indent=2) + "\n"))
    return path


def load_general(path: str | Path) -> tuple[GeneralNetwork, dict]:
    """(network, metadata) of a general checkpoint; a one-line CheckpointError when unusable."""
    path = Path(path).with_suffix(".pt")
    meta_path = metadata_path(path)
    metadata = read_metadata(meta_path, FORMAT, "general-model", "general-model checkpoint")
    if metadata.get("encoding_version") != ENCODING_VERSION:
        raise CheckpointError(
            f"{meta_path}: trained on state encoding version {metadata.get('encoding_version')}, this "
            f"planner uses {ENCODING_VERSION}; retrain it with `planner train --general`"
        )
    network = GeneralNetwork(GeneralConfig.from_json(metadata["network"]))
    state = load_tensors(path)  # weights_only=True
    try:
        network.load_state_dict(state)
    except RuntimeError as exc:
        reason = str(exc).strip().splitlines()[0]
        raise CheckpointError(
            f"{path}: the weights do not fit the network its metadata describes ({reason})"
        ) from None
    metadata["path"] = str(path)
    return network.eval(), metadata


def make_general_policy(spec: str, beam_width: int = 1, polish_states: int = 0) -> GeneralPolicy:
    """`general` (the shipped model) or `general:PATH` (a checkpoint of `planner train --general`),
    planning with a beam of `beam_width` states per slot (1: the greedy rollout), then
    `polish_states` states of local search around its plan (0: none)."""
    if spec == "general":
        if not SHIPPED_GENERAL.exists():
            raise CheckpointError(
                f"no shipped general model ({SHIPPED_GENERAL}); train one with `planner train --general`"
            )
        return GeneralPolicy.from_checkpoint(SHIPPED_GENERAL, beam_width, polish_states)
    prefix = "general:"
    if not spec.startswith(prefix) or not spec[len(prefix) :]:
        raise CheckpointError(f"policy {spec!r}: expected 'general' or 'general:PATH' to a checkpoint")
    return GeneralPolicy.from_checkpoint(spec[len(prefix) :], beam_width, polish_states)
