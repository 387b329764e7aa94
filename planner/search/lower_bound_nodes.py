"""The per-node relaxation: each node on its own, with the UAV to itself (`NodeBound`).

Relax two couplings of the twin: the nodes share one UAV trajectory, and one update per slot.
What is left falls apart into one problem per node m: the UAV flies from its cell to L_f over A(s)
(eq. 2, the feasible moves), node m's battery pays e_T at the UAV's cell (eqs. 3-5), its AoI
follows eq. (6) exactly (no cap), and the cost is lambda_m A_m(n) summed over the slots (eq. 7);
arrival ends data collection as in the twin. Each is an exact DP over (slot, cell, A_m, e_m), and
the sum over the nodes of their optima is a lower bound on the cost to go. It is tight where the
batteries bind (few updates, each node's spread over the horizon: scenario 3 at small e_max) and
weak where the UAV is the scarce resource, which the dual relaxation of `LowerBound` covers.
"""

from __future__ import annotations

import numpy as np

from planner.search.bounds import _check, best_next
from twin.model import Model

# Largest one-slot table of one node (cells x A_max x (e_max + 1)) the relaxation is built for:
# about 2 s per node for the paper's tau = 100 at this size, on one core.
NODE_TABLE_ENTRIES = 1_500_000
# Largest total of the tables kept for the search (int32 or float32 entries over all slots and
# nodes): 4 bytes each.
NODE_TABLES_KEPT = 60_000_000
_INF = np.iinfo(np.int64).max // 4


class NodeBound:
    """Per node m, V_n[cell, A_m - 1, e_m]: the least sum_{k=n..tau} lambda_m A_m(k) of node m
    alone (module docstring), in the cost units of `weights` (int64 when they are integers)."""

    def __init__(self, model: Model, weights: np.ndarray):
        self.model = model
        self.weights = np.asarray(weights)
        self.integral = self.weights.dtype.kind == "i"
        self.tables: list[list[np.ndarray]] = []  # per node, per slot from first_slot
        self.first_slot = 1

    @staticmethod
    def fits(model: Model) -> bool:
        """Whether every node's one-slot table is within NODE_TABLE_ENTRIES."""
        sizes = model.num_cells * model.aoi_max * (model.battery_max + 1)
        return bool(np.all(sizes <= NODE_TABLE_ENTRIES))

    def kept_entries(self, first_slot: int) -> int:
        model = self.model
        per_slot = model.num_cells * model.aoi_max * (model.battery_max + 1)
        return int(per_slot.sum()) * (model.tau - first_slot + 1)

    def solve(self, first_slot: int, deadline: float | None = None, keep: bool = True) -> None:
        """Build the tables for slots first_slot..tau (only first_slot's unless `keep`)."""
        self.first_slot = first_slot
        self.tables = [self._node(j, first_slot, deadline, keep) for j in range(self.model.num_nodes)]

    def _node(self, j: int, first_slot: int, deadline: float | None, keep: bool) -> list[np.ndarray]:
        model = self.model
        cells, amax, bmax = model.num_cells, int(model.aoi_max[j]), int(model.battery_max[j])
        w = self.weights[j]
        dtype = np.int64 if self.integral else np.float64
        inf = _INF if self.integral else np.inf
        ages = np.arange(1, amax + 1)
        aged = np.minimum(ages + 1, amax) - 1  # eq. (6) without an update, as an index
        slot_cost = (w * ages).astype(dtype)[None, :, None]
        # after sending from cell c with battery b: battery b - e_T(c), if b >= e_T(c) (eq. 5)
        quanta = model.transmit_quanta[:, j]
        levels = np.arange(bmax + 1)
        after = levels[None, :] - quanta[:, None]
        can_send = after >= 0
        after = np.maximum(after, 0)
        rows = np.arange(cells)[:, None]
        value = np.full((cells + 1, amax, bmax + 1), inf, dtype=dtype)  # row `cells`: out of reach
        value[model.final_index] = 0
        run_total = model.aoi_run_total[j, 1 : amax + 1].astype(dtype) * w  # [A - 1, slots]
        tables = []
        for slot in range(model.tau, first_slot - 1, -1):
            _check(deadline)
            nearest = best_next(model, value, slot)
            best = nearest[:, aged, :]
            sent = np.where(can_send, nearest[:, 0, :][rows, after], inf)
            np.minimum(best, sent[:, None, :], out=best)
            best = np.where(best >= inf, inf, best + slot_cost)
            value[:cells] = best
            if slot >= 2:  # arrival ends data collection: A_m ages to tau (Model.tail_cost)
                value[model.final_index] = run_total[:, model.tau - slot + 1][:, None]
            if keep or slot == first_slot:
                table = value[:cells].copy()  # value is overwritten slot by slot
                if self.integral:  # lowered to fit int32: still a lower bound (unreachable: huge)
                    table = np.minimum(table, np.iinfo(np.int32).max).astype(np.int32)
                tables.append(table)
        return tables[::-1]

    def __call__(self, slot: int, cell: np.ndarray, aoi: np.ndarray, battery: np.ndarray) -> np.ndarray:
        """The sum over the nodes of their alone-optimum, for each state (cost units)."""
        at = slot - self.first_slot
        total = np.zeros(len(cell), dtype=np.int64 if self.integral else np.float64)
        for j, tables in enumerate(self.tables):
            total = total + tables[at][cell, aoi[:, j] - 1, battery[:, j]]
        return total
