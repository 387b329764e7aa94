"""Many episodes of the twin stepped as arrays: the scalar `AoIEnv`, natively batched with numpy.

`BatchedAoIEnv(scenario, num_envs)` runs `num_envs` independent missions of one scenario. One
`step(actions)` advances all of them by one slot, with the observation encoding, rewards,
termination (arrival tail cost included) and action masks of `twin.env.AoIEnv`, bit for bit.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from twin.env import observation_space
from twin.model import MOVES, InfeasibleAction, Model, State
from twin.scenario import Scenario, load_scenario

# Nodes whose affordability bits share mask table 0 with the 5 move bits, and nodes per further
# table: tables of at most 2^12 rows keep the mask a few gathers for any number of nodes.
FIRST_TABLE_NODES = 7
TABLE_NODES = 12


class BatchedAoIEnv:
    """`num_envs` missions of one scenario, stepped together.

    `reset() -> (obs [B, 3 + 2M] float32, mask [B, A] bool)` and
    `step(actions [B] int) -> (obs, reward [B] float64, terminated [B] bool, mask)`, each row as
    `AoIEnv` would give it for the same actions (`mask` is `info["action_mask"]` as bool).
    Infeasible actions raise `InfeasibleAction`, naming the first env that took one.

    With `autoreset=True` an env that terminates is reset in the same step: its row of the returned
    obs and mask belongs to the new episode (no final observation is kept, as a terminal
    transition needs none), its reward and `terminated` to the episode that ended. With
    `autoreset=False` a finished env stays finished: its `terminated` stays True, its mask all
    False, its reward 0, its obs the terminal one, and its actions are ignored.

    The returned arrays are buffers of the env that alternate between two sets, so the arrays of
    one step stay valid through the next step (`obs`, `next_obs` pairs are safe); copy what you
    keep longer. The raw state, int64: `slot` [B], `cell` [B] (index `x * G + y`), and the views
    `aoi` [B, M] and `battery` [B, M]; `state_of(i)` gives env i's state as a `State`.
    """

    def __init__(self, scenario: str | Scenario, num_envs: int, autoreset: bool = True):
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.model = model = Model(load_scenario(scenario))
        self.num_envs = b = int(num_envs)
        self.autoreset = autoreset
        self.num_nodes = m = model.num_nodes
        self.num_actions = a = model.num_actions
        self.single_observation_space = observation_space(model)
        self.single_action_space = spaces.Discrete(a)
        self.obs_size = d = 3 + 2 * m
        c = model.num_cells

        # Tables, flattened so that each lookup is one `np.take` of precomputed indices.
        actions = np.arange(a)
        moves, self._action_node = np.divmod(actions, m + 1)
        self._next_cell = model.next_cell[:, moves].reshape(-1)  # [cell * A + action], eq. (2)
        self._quanta = np.ascontiguousarray(model.transmit_quanta.T)  # [node, cell], eq. (3)
        # Per cell: x, y and tau + 1 - D(cell), from which slack = that - n.
        self._cell_rows = np.stack([model.cell_x, model.cell_y, model.tau + 1 - model.distance_to_final])
        self._weights = [float(w) for w in model.weights]
        self._weight_column = model.weights[:, None]
        self._aoi_max_column = model.aoi_max[:, None]
        self._node_column = np.arange(1, m + 1)[:, None]
        self._run_total = model.aoi_run_total.reshape(m, -1)  # [node, A * (tau + 2) + slots]
        self._run_stride = model.aoi_run_total.shape[2]
        move_bits = 1 << np.arange(len(MOVES))
        self._move_code = (model.move_feasible * move_bits).sum(axis=2).reshape(-1)  # [n * C + cell]
        self._num_cells = c
        # Mask codes: table 0 takes the 5 move bits and the first nodes' affordability bits, each
        # further table the bits of its own nodes; a mask is the AND of the tables' rows.
        starts = [0, *range(FIRST_TABLE_NODES, m, TABLE_NODES)]
        self._table_nodes = [slice(s, min(m, e)) for s, e in zip(starts, [*starts[1:], m])]
        shifts = [
            j + len(MOVES) if j < FIRST_TABLE_NODES else (j - FIRST_TABLE_NODES) % TABLE_NODES
            for j in range(m)
        ]
        self._bit_column = np.array(shifts)[:, None]
        self._mask_tables = [
            self._mask_table(nodes, first=t == 0) for t, nodes in enumerate(self._table_nodes)
        ]

        # State: rows x, y, slack, A_1..A_M, e_1..e_M of `_state` are the observation, transposed.
        self.slot = np.empty(b, dtype=np.int64)
        self.cell = np.empty(b, dtype=np.int64)
        self._state = np.empty((d, b), dtype=np.int64)
        self._quanta_here = np.empty((m, b), dtype=np.int64)  # e_T,m at each env's cell
        self._mask = np.empty((b, a), dtype=bool)
        self._finished = np.zeros(b, dtype=bool)
        initial = model.initial_state()
        self._initial_nodes = np.array([*initial.aoi, *initial.battery], dtype=np.int64)

        # Work buffers, sized for the whole batch; a partial batch uses their leading part.
        self._cost = np.empty(b)
        self._products = np.empty((m, b))
        self._node = np.empty(b, dtype=np.int64)
        self._index = np.empty(b, dtype=np.int64)
        self._bits = np.empty((m, b), dtype=np.int64)
        self._updated = np.empty((m, b), dtype=bool)
        self._arrived = np.empty(b, dtype=bool)
        self._codes = np.empty((len(self._mask_tables), b), dtype=np.int64)
        self._part = np.empty((b, a), dtype=bool)
        self._row_base = np.arange(b, dtype=np.int64) * a
        self._outputs = [
            (
                np.empty((b, d), dtype=np.float32),
                np.empty(b),
                np.empty(b, dtype=bool),
                np.empty((b, a), dtype=bool),
            )
            for _ in range(2)
        ]
        self._turn = 0

        self.reset()

    @property
    def aoi(self) -> np.ndarray:
        """A_m(n) of every env, [B, M] (a view)."""
        return self._state[3 : 3 + self.num_nodes].T

    @property
    def battery(self) -> np.ndarray:
        """e_m(n) of every env in quanta, [B, M] (a view)."""
        return self._state[3 + self.num_nodes :].T

    def state_of(self, env: int) -> State:
        """s(n) of one env as the model's `State`."""
        model = self.model
        return State(
            slot=int(self.slot[env]),
            cell=model.cell_of(self.cell[env]),
            aoi=tuple(int(x) for x in self.aoi[env]),
            battery=tuple(int(x) for x in self.battery[env]),
        )

    def reset(self) -> tuple[np.ndarray, np.ndarray]:
        """Start a new episode in every env: returns (obs [B, D], mask [B, A])."""
        self._restart(slice(None))
        self._finished[:] = False
        self._observe()
        obs, _, _, mask = self._next_outputs()
        np.copyto(obs, self._state.T)
        np.copyto(mask, self._mask)
        return obs, mask

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Advance every env one slot: returns (obs, reward, terminated, mask)."""
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or actions.dtype.kind not in "iu":
            raise ValueError(
                f"actions must be {self.num_envs} integers, got shape {actions.shape} of {actions.dtype}"
            )
        actions = actions.astype(np.int64, copy=False)
        finished = self._finished
        if finished.any():
            live = np.flatnonzero(~finished)
            actions = np.where(finished, 0, actions)
        else:
            live = None
        self._check(actions)
        obs, reward, terminated, mask = self._next_outputs()

        if live is None:
            cost, arrived = self._advance(actions, self.slot, self.cell, self._state, self._quanta_here)
            np.negative(cost, out=reward)
            np.copyto(terminated, arrived)
        else:
            slot, cell, state = self.slot[live], self.cell[live], self._state[:, live]
            cost, arrived = self._advance(actions[live], slot, cell, state, self._quanta_here[:, live])
            self.slot[live], self.cell[live], self._state[:, live] = slot, cell, state
            reward[:] = 0.0
            reward[live] = -cost
            np.copyto(terminated, finished)
            terminated[live] = arrived

        if self.autoreset:
            ended = np.flatnonzero(terminated)
            if ended.size:
                self._restart(ended)
        else:
            np.copyto(finished, terminated)
        self._observe()
        np.copyto(obs, self._state.T)
        np.copyto(mask, self._mask)
        return obs, reward, terminated, mask

    def _check(self, actions: np.ndarray) -> None:
        """Raise InfeasibleAction unless every live env's action is in its A(s(n))."""
        if actions.min() < 0 or actions.max() >= self.num_actions:
            env = int(np.flatnonzero((actions < 0) | (actions >= self.num_actions))[0])
            raise InfeasibleAction(f"env {env}: action {actions[env]} is not in 0..{self.num_actions - 1}")
        np.add(self._row_base, actions, out=self._index)
        feasible = self._mask.reshape(-1).take(self._index)
        if not self.autoreset:
            feasible |= self._finished
        if not feasible.all():
            env = int(np.flatnonzero(~feasible)[0])
            state = self.state_of(env)
            reason = self.model.why_infeasible(state, int(actions[env]))
            raise InfeasibleAction(f"env {env}, slot {state.slot}: {reason}")

    def _advance(self, actions, slot, cell, state, quanta_here) -> tuple[np.ndarray, np.ndarray]:
        """One slot of k envs, in place on their arrays: returns (cost with tail [k], arrived [k])."""
        k = actions.shape[0]
        m = self.num_nodes
        aoi, battery = state[3 : 3 + m], state[3 + m :]
        cost, products = self._cost[:k], self._products[:, :k]
        node, index, updated = self._node[:k], self._index[:k], self._updated[:, :k]

        # eq. (7): c(n) = sum_m lambda_m A_m(n), summed node by node in Model.slot_cost's order.
        np.multiply(aoi, self._weight_column, out=products)
        np.copyto(cost, products[0])
        for j in range(1, m):
            np.add(cost, products[j], out=cost)

        np.take(self._action_node, actions, out=node)
        np.equal(node, self._node_column, out=updated)  # updated[j]: node j + 1 is scheduled
        np.subtract(battery, quanta_here, out=battery, where=updated)  # eq. (5), before the move
        np.add(aoi, 1, out=aoi)
        np.minimum(aoi, self._aoi_max_column, out=aoi)
        np.copyto(aoi, 1, where=updated)  # eq. (6): AoI resets to 1 on update

        np.multiply(cell, self.num_actions, out=index)
        np.add(index, actions, out=index)
        np.take(self._next_cell, index, out=cell)  # eq. (2)
        np.add(slot, 1, out=slot)

        # Masked moves put every slot n > tau at L_f, so arrival is the only way an episode ends.
        arrived = np.equal(cell, self.model.final_index, out=self._arrived[:k])
        ended = np.flatnonzero(arrived)
        if ended.size:
            remaining = self.model.tau + 1 - slot[ended]
            tail = np.zeros(ended.size)
            for j in range(m):  # Model.tail_cost's order
                runs = self._run_total[j].take(aoi[j][ended] * self._run_stride + remaining)
                tail += self._weights[j] * runs
            cost[ended] += tail
        return cost, arrived

    def _restart(self, envs) -> None:
        """Put `envs` (a slice or indices) in s(1)."""
        self.slot[envs] = 1
        self.cell[envs] = self.model.start_index
        self._state[3:, envs] = self._initial_nodes[:, None]

    def _observe(self) -> None:
        """Observation rows, e_T at each env's cell and the action masks, from slot, cell, battery."""
        state, cell, slot = self._state, self.cell, self.slot
        np.take(self._cell_rows, cell, axis=1, out=state[:3])
        np.subtract(state[2], slot, out=state[2])  # slack t_u(n) = (tau - n + 1) - D(L_u(n))

        bits, codes = self._bits, self._codes
        np.take(self._quanta, cell, axis=1, out=self._quanta_here)
        np.greater_equal(state[3 + self.num_nodes :], self._quanta_here, out=bits)  # e_m >= e_T,m
        np.left_shift(bits, self._bit_column, out=bits)
        for code, nodes in zip(codes, self._table_nodes):
            np.bitwise_or.reduce(bits[nodes], axis=0, out=code)
        np.multiply(slot, self._num_cells, out=self._index)
        np.add(self._index, cell, out=self._index)
        np.bitwise_or(codes[0], self._move_code.take(self._index), out=codes[0])
        np.take(self._mask_tables[0], codes[0], axis=0, out=self._mask)
        for table, code in zip(self._mask_tables[1:], codes[1:]):
            np.take(table, code, axis=0, out=self._part)
            np.logical_and(self._mask, self._part, out=self._mask)
        if not self.autoreset:
            self._mask[self._finished] = False

    def _mask_table(self, nodes: slice, first: bool) -> np.ndarray:
        """Mask rows by code: the first table ANDs moves (bits 0..4) with its nodes' bits; nodes
        outside a table's range are unconstrained by it."""
        k = self.num_nodes + 1
        shift = len(MOVES) if first else 0
        width = nodes.stop - nodes.start
        codes = np.arange(1 << (shift + width))
        moves = (
            (codes[:, None] >> np.arange(len(MOVES))) & 1
            if first
            else np.ones((codes.size, len(MOVES)), dtype=np.int64)
        )
        allowed = np.ones((codes.size, k), dtype=np.int64)
        for i in range(width):
            allowed[:, nodes.start + i + 1] = (codes >> (shift + i)) & 1
        return (moves[:, :, None] & allowed[:, None, :]).reshape(codes.size, -1).astype(bool)

    def _next_outputs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        self._turn ^= 1
        return self._outputs[self._turn]
