"""The paper's model made exact: geometry, moves, slack, energy quanta, AoI and cost (docs/model.md).

`Model(scenario)` compiles a scenario into lookup tables that the scalar environment, the batched
environment, the solvers and the flight loop all share, so every one of them applies the same
rules. States are immutable `State` values; `Model.step` applies one slot's action.

Actions are integers `move * (M + 1) + node`, with `move` an index into `MOVES` (N S E W I) and
`node` in 0..M (0: schedule nobody).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from twin.scenario import Scenario, ScenarioError

MOVES = ("N", "S", "E", "W", "I")
# eq. (2): N is +y, S is -y, E is +x, W is -x, I stays.
MOVE_DELTAS = ((0, 1), (0, -1), (1, 0), (-1, 0), (0, 0))
IDLE = MOVES.index("I")

# Relative tolerance before the ceiling of eq. (3): 26.000000000004 quanta is 26, not 27.
QUANTA_RTOL = 1e-9

# The most memory the tables of one scenario may take: half of this machine's, at most 8 GiB.
MEMORY_LIMIT_CAP_BYTES = 8 << 30


class InfeasibleAction(ValueError):
    """An action outside A(s(n)): the message says why."""


def transmit_energy_j(scenario: Scenario, uav_cell: tuple[int, int], node_cell: tuple[int, int]) -> float:
    """eqs. (1) and (4): energy in joules for one update from `node_cell` to the UAV at `uav_cell`."""
    radio = scenario.radio
    dx_m = (uav_cell[0] - node_cell[0]) * scenario.cell_size_m
    dy_m = (uav_cell[1] - node_cell[1]) * scenario.cell_size_m
    gain = radio.beta0 / (scenario.height_m**2 + dx_m**2 + dy_m**2)  # eq. (1)
    noise_w = 10.0 ** ((radio.noise_dbm - 30.0) / 10.0)
    return noise_w / gain * (2.0 ** (radio.packet_bits / radio.bandwidth_hz) - 1.0)  # eq. (4)


def energy_quanta(energy_j: float, quantum_mj: float) -> int:
    """eq. (3): the whole number of quanta that cover `energy_j`, ceiling taken with a tolerance."""
    ratio = energy_j / (quantum_mj * 1e-3)
    nearest = round(ratio)
    if abs(ratio - nearest) <= QUANTA_RTOL * max(1.0, abs(ratio)):
        return int(nearest)
    return int(math.ceil(ratio))


@dataclass(frozen=True)
class State:
    """s(n): the state at the beginning of slot `slot` (1-based; `tau + 1` once the episode is over)."""

    slot: int
    cell: tuple[int, int]  # L_u(n)
    aoi: tuple[int, ...]  # A_m(n), m = 1..M
    battery: tuple[int, ...]  # e_m(n), quanta


def theorem1_bounds(num_nodes: int, tau: int, aoi_max: int) -> tuple[float, float]:
    """Theorem 1 as corrected in docs/model.md: (min G, max G) for identical nodes with lambda = 1/M."""
    m = num_nodes
    lo = sum((n * m - n * (n - 1) / 2) / m for n in range(1, min(tau, m - 1) + 1))
    lo += max(0, tau - m + 1) * (m + 1) / 2
    hi = float(sum(min(n, aoi_max) for n in range(1, tau + 1)))
    return lo, hi


def memory_limit_bytes() -> int:
    """Half of this machine's physical memory, at most `MEMORY_LIMIT_CAP_BYTES`."""
    try:
        physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return MEMORY_LIMIT_CAP_BYTES
    return min(MEMORY_LIMIT_CAP_BYTES, physical // 2)


def table_bytes(scenario: Scenario) -> int:
    """About how much memory planning on `scenario` takes in tables: the model's (moves per slot and
    cell, quanta per cell and node, AoI run totals), and the searches' (Manhattan distances and
    their temporaries per pair of cells, earliest updates per cell and battery level)."""
    cells = scenario.grid_size**2
    m, tau = scenario.num_nodes, scenario.tau
    aoi_max = max(n.aoi_max for n in scenario.nodes)
    battery_max = max(n.battery_quanta for n in scenario.nodes)
    model = (tau + 2) * cells * 5 * 2 + cells * (5 * 16 + m * 48 + 200) + m * (aoi_max + 1) * (tau + 2) * 8
    search = cells * cells * 17 + m * cells * (battery_max + 1) * 8
    return model + search


def _size_text(size: float) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if size < 1024 or unit == "PiB":
            return f"{size:,.0f} {unit}" if unit == "bytes" else f"{size:,.1f} {unit}"
        size /= 1024
    raise AssertionError


def check_size(scenario: Scenario) -> None:
    """Refuse, before any table is allocated, a scenario whose tables would not fit (ScenarioError)."""
    need, limit = table_bytes(scenario), memory_limit_bytes()
    if need > limit:
        g = scenario.grid_size
        raise ScenarioError(
            f"scenario {scenario.name!r}: too large to plan here: a {g} x {g} grid ({g * g:,} cells), "
            f"tau = {scenario.tau}, {scenario.num_nodes} nodes, A_max up to "
            f"{max(n.aoi_max for n in scenario.nodes):,} and e_max up to "
            f"{max(n.battery_quanta for n in scenario.nodes):,} quanta need about {_size_text(need)} "
            f"of tables, more than the {_size_text(limit)} allowed (half this machine's memory, at "
            "most 8 GiB): use a smaller grid_size, tau, aoi_max or battery_quanta"
        )


class Model:
    """A scenario compiled into tables. Cells are flattened as `x * G + y`."""

    def __init__(self, scenario: Scenario):
        check_size(scenario)  # before any table is allocated
        self.scenario = scenario
        s = scenario
        self.grid_size = g = s.grid_size
        self.num_nodes = m = s.num_nodes
        self.num_actions = len(MOVES) * (m + 1)
        self.tau = s.tau
        self.num_cells = g * g
        self.final_index = self.cell_index(s.final)
        self.start_index = self.cell_index(s.start)

        cells = [(x, y) for x in range(g) for y in range(g)]
        self.cell_x = np.array([c[0] for c in cells], dtype=np.int64)
        self.cell_y = np.array([c[1] for c in cells], dtype=np.int64)
        # D(L): Manhattan distance in cells to L_f.
        self.distance_to_final = np.abs(self.cell_x - s.final[0]) + np.abs(self.cell_y - s.final[1])
        # eq. (2) with the boundary rule: a move off the grid leaves the UAV where it is.
        self.next_cell = np.empty((self.num_cells, len(MOVES)), dtype=np.int64)
        for i, (x, y) in enumerate(cells):
            for v, (dx, dy) in enumerate(MOVE_DELTAS):
                nx, ny = x + dx, y + dy
                inside = 0 <= nx < g and 0 <= ny < g
                self.next_cell[i, v] = self.cell_index((nx, ny)) if inside else i
        # move_feasible[n, cell, v]: D(L_u(n+1)) <= tau - n, for n = 1..tau (row 0 and tau+1 unused).
        slots = np.arange(self.tau + 2)[:, None, None]
        remaining = self.tau - slots
        self.move_feasible = self.distance_to_final[self.next_cell][None, :, :] <= remaining
        self.move_feasible[0] = False
        self.move_feasible[self.tau + 1] = False
        # eq. (3)-(4): e_T,m with the UAV in each cell.
        self.transmit_quanta = np.array(
            [
                [energy_quanta(transmit_energy_j(s, c, node.cell), s.radio.quantum_mj) for node in s.nodes]
                for c in cells
            ],
            dtype=np.int64,
        )
        self.weights = np.array([node.weight for node in s.nodes], dtype=np.float64)
        self.aoi_max = np.array([node.aoi_max for node in s.nodes], dtype=np.int64)
        self.battery_max = np.array([node.battery_quanta for node in s.nodes], dtype=np.int64)
        # aoi_run_total[m, a, r]: sum of A over r slots starting from AoI a, ageing by eq. (6), capped.
        amax = int(self.aoi_max.max())
        a = np.arange(amax + 1)[:, None]
        k = np.arange(self.tau + 1)[None, :]
        self.aoi_run_total = np.zeros((m, amax + 1, self.tau + 2), dtype=np.int64)
        for j in range(m):
            ages = np.minimum(self.aoi_max[j], a + k)  # A, A+1, ... capped at A_max,m
            self.aoi_run_total[j, :, 1:] = np.cumsum(ages, axis=1)
        self._weights = tuple(float(w) for w in self.weights)
        self._aoi_max = tuple(int(a) for a in self.aoi_max)
        self._quanta = [tuple(int(q) for q in row) for row in self.transmit_quanta]

    # --- encoding -------------------------------------------------------------------------------
    def cell_index(self, cell: tuple[int, int]) -> int:
        return cell[0] * self.grid_size + cell[1]

    def cell_of(self, index: int) -> tuple[int, int]:
        return (int(index) // self.grid_size, int(index) % self.grid_size)

    def encode_action(self, move: str | int, node: int) -> int:
        move_index = MOVES.index(move) if isinstance(move, str) else int(move)
        return move_index * (self.num_nodes + 1) + int(node)

    def decode_action(self, action: int) -> tuple[int, int]:
        """(move index, node) of an action integer."""
        return divmod(int(action), self.num_nodes + 1)

    def action_label(self, action: int) -> list:
        move, node = self.decode_action(action)
        return [MOVES[move], node]

    # --- states ---------------------------------------------------------------------------------
    def initial_state(self) -> State:
        s = self.scenario
        return State(
            slot=1,
            cell=s.start,
            aoi=tuple(s.initial_aoi for _ in s.nodes),
            battery=tuple(n.battery_quanta for n in s.nodes),
        )

    def slack(self, state: State) -> int:
        """t_u(n) = (tau - n + 1) - D(L_u(n)): slots to spare before heading for L_f."""
        return (self.tau - state.slot + 1) - int(self.distance_to_final[self.cell_index(state.cell)])

    def arrived(self, state: State) -> bool:
        """Terminal case 1: at L_f in a slot n >= 2, data collection is over."""
        return state.slot >= 2 and state.cell == self.scenario.final

    def done(self, state: State) -> bool:
        return state.slot > self.tau

    def slot_cost(self, state: State) -> float:
        """eq. (7) for one slot: c(n) = sum_m lambda_m A_m(n), the AoI before this slot's update."""
        cost = 0.0
        for w, a in zip(self._weights, state.aoi):
            cost += w * a
        return cost

    def tail_cost(self, state: State) -> float:
        """sum of c(k) for k = n..tau when nothing is scheduled any more (after arrival)."""
        remaining = self.tau - state.slot + 1
        cost = 0.0
        for j, (w, a) in enumerate(zip(self._weights, state.aoi)):
            cost += w * int(self.aoi_run_total[j, a, remaining])
        return cost

    def transmit_quanta_at(self, cell: tuple[int, int]) -> tuple[int, ...]:
        return self._quanta[self.cell_index(cell)]

    # --- feasibility ----------------------------------------------------------------------------
    def move_mask(self, state: State) -> np.ndarray:
        """Feasible moves at s(n), shape (5,)."""
        if self.done(state):
            return np.zeros(len(MOVES), dtype=bool)
        if self.arrived(state):
            mask = np.zeros(len(MOVES), dtype=bool)
            mask[IDLE] = True
            return mask
        return self.move_feasible[state.slot, self.cell_index(state.cell)].copy()

    def schedule_mask(self, state: State) -> np.ndarray:
        """Feasible scheduling choices w in 0..M at s(n), shape (M + 1,)."""
        mask = np.zeros(self.num_nodes + 1, dtype=bool)
        if self.done(state):
            return mask
        mask[0] = True
        if not self.arrived(state):
            quanta = self.transmit_quanta_at(state.cell)
            for j, (e, q) in enumerate(zip(state.battery, quanta)):
                mask[j + 1] = e >= q
        return mask

    def action_mask(self, state: State) -> np.ndarray:
        """A(s(n)) as a boolean mask over the `num_actions` actions."""
        return (self.move_mask(state)[:, None] & self.schedule_mask(state)[None, :]).reshape(-1)

    def move_masks(self, slot: np.ndarray, cell: np.ndarray) -> np.ndarray:
        """`move_mask` of K states given as rows (their slots and cell indices), shape (K, 5)."""
        slot = np.broadcast_to(np.asarray(slot), np.shape(cell))
        mask = self.move_feasible[np.minimum(slot, self.tau + 1), cell]  # row tau + 1: none, done
        arrived = (slot >= 2) & (slot <= self.tau) & (cell == self.final_index)
        mask[arrived] = np.arange(len(MOVES)) == IDLE
        return mask

    def action_masks(self, slot: np.ndarray, cell: np.ndarray, battery: np.ndarray) -> np.ndarray:
        """`action_mask` of K states given as rows (slots, cell indices, batteries (K, M)), shape
        (K, num_actions): one pass for a whole beam's slot."""
        slot = np.broadcast_to(np.asarray(slot), np.shape(cell))
        going = slot <= self.tau
        sends = going & ~((slot >= 2) & (cell == self.final_index))
        schedule = np.empty((len(cell), self.num_nodes + 1), dtype=bool)
        schedule[:, 0] = going
        schedule[:, 1:] = sends[:, None] & (battery >= self.transmit_quanta[cell])
        return (self.move_masks(slot, cell)[:, :, None] & schedule[:, None, :]).reshape(len(cell), -1)

    def feasible_actions(self, state: State) -> list[int]:
        return [int(a) for a in np.flatnonzero(self.action_mask(state))]

    def why_infeasible(self, state: State, action: int) -> str | None:
        """None if `action` is in A(s(n)), else the reason in words."""
        if not 0 <= int(action) < self.num_actions:
            return f"action {action} is not in 0..{self.num_actions - 1}"
        if self.done(state):
            return f"the episode is over (tau = {self.tau})"
        move, node = self.decode_action(action)
        if self.arrived(state):
            if move != IDLE or node != 0:
                return (
                    f"the UAV has arrived at the final cell {list(self.scenario.final)}: it "
                    "stays there (I) and schedules nobody (0)"
                )
            return None
        nxt = self.cell_of(self.next_cell[self.cell_index(state.cell), move])
        remaining = self.tau - state.slot
        dist = int(self.distance_to_final[self.cell_index(nxt)])
        if dist > remaining:
            return (
                f"move {MOVES[move]} to {list(nxt)} leaves {dist} cells to the final cell "
                f"{list(self.scenario.final)} with only {remaining} slots left"
            )
        if node:
            need = self.transmit_quanta_at(state.cell)[node - 1]
            have = state.battery[node - 1]
            if have < need:
                return (
                    f"node {node} needs {need} quanta to send from the UAV's cell "
                    f"{list(state.cell)} but has {have}"
                )
        return None

    # --- dynamics -------------------------------------------------------------------------------
    def step(self, state: State, action: int, *, check: bool = True) -> tuple[State, float]:
        """Apply `action` in slot n: returns (s(n+1), c(n)). Raises InfeasibleAction if not in A(s(n))."""
        if check:
            reason = self.why_infeasible(state, action)
            if reason is not None:
                raise InfeasibleAction(f"slot {state.slot}: {reason}")
        move, node = self.decode_action(action)
        cost = self.slot_cost(state)
        quanta = self.transmit_quanta_at(state.cell)  # transmission happens before the move
        aoi = tuple(
            1 if node == j + 1 else min(amax, a + 1)  # eq. (6)
            for j, (a, amax) in enumerate(zip(state.aoi, self._aoi_max))
        )
        battery = tuple(
            e - quanta[j] if node == j + 1 else e  # eq. (5)
            for j, e in enumerate(state.battery)
        )
        cell = self.cell_of(self.next_cell[self.cell_index(state.cell), move])
        return State(slot=state.slot + 1, cell=cell, aoi=aoi, battery=battery), cost

    def rollout(self, actions: list[int], state: State | None = None) -> tuple[list[State], list[float]]:
        """States s(1)..s(k+1) and costs c(1)..c(k) of an action sequence (checked)."""
        state = state or self.initial_state()
        states, costs = [state], []
        for action in actions:
            state, cost = self.step(state, action)
            states.append(state)
            costs.append(cost)
        return states, costs

    def complete(self, actions: list[int]) -> list[int]:
        """Pad an action sequence with (I, 0) once the UAV has arrived, up to tau actions."""
        padded = list(actions)
        idle = self.encode_action("I", 0)
        while len(padded) < self.tau:
            padded.append(idle)
        return padded

    def sum_aoi(self, actions: list[int]) -> float:
        """G (eq. 7) of an action sequence covering all tau slots, summed per node in integers."""
        states, _ = self.rollout(actions)
        if not self.done(states[-1]):
            raise InfeasibleAction(f"the actions cover {len(actions)} of the tau = {self.tau} slots")
        return self.sum_aoi_of_states(states)

    def sum_aoi_of_states(self, states: list[State]) -> float:
        """G from the states s(1)..s(tau): lambda-weighted sums of integer per-node AoI totals."""
        totals = [0] * self.num_nodes
        for state in states[: self.tau]:
            for j, a in enumerate(state.aoi):
                totals[j] += a
        return sum(w * t for w, t in zip(self._weights, totals))
