"""`LowerBound` with its rank relaxation computed only for the cells asked about.

`LowerBound._earliest_update` builds, each slot, a table over every pair of cells and every node:
on a 30 x 30 grid with 8 nodes that is most of a search's time, though a corridor search asks
about a dozen cells a slot. `RowBound` gives the same bound (the same arithmetic, row by row) from
the rows of the cells in the query, kept per slot for the searches that follow.
"""

from __future__ import annotations

import numpy as np

from planner.search.bounds import _NEVER, LowerBound

# Rows kept: (slot, cell) -> the per-node earliest-update rows; cleared beyond this many.
ROW_CACHE_ROWS = 200_000


class RowBound(LowerBound):
    def __init__(self, model, weights):
        super().__init__(model, weights)
        self._rows: dict[tuple[int, int], list[np.ndarray]] = {}
        self._order = [np.argsort(self.quanta[:, j], kind="stable") for j in range(self.m)]
        levels = [np.arange(int(e) + 1) for e in model.battery_max]
        self._levels = [
            np.searchsorted(self.quanta[self._order[j], j], levels[j], side="right") - 1
            for j in range(self.m)
        ]

    def _reach_rows(self, slot: int, cells: np.ndarray) -> list[np.ndarray]:
        """Per node, [row of `cells`, battery] -> least offset of a slot an update could be sent in."""
        model = self.model
        missing = [int(c) for c in cells if (slot, int(c)) not in self._rows]
        if missing:
            if len(self._rows) > ROW_CACHE_ROWS:
                self._rows.clear()
            rows = np.array(missing)
            remaining = self.tau - slot + 1
            dist = self.cell_distance[rows]
            usable = (dist + model.distance_to_final[None, :] <= remaining) & (dist <= remaining - 2)
            usable[:, model.final_index] = False  # arrival ends data collection
            per_node = []
            for j in range(self.m):
                order, idx = self._order[j], self._levels[j]
                d = np.where(usable[:, order], dist[:, order], _NEVER)
                best = np.minimum.accumulate(d, axis=1)
                table = np.where(idx[None, :] >= 0, best[:, np.maximum(idx, 0)], _NEVER)
                per_node.append(np.minimum(table, remaining - 1))
            for k, c in enumerate(missing):
                self._rows[(slot, c)] = [t[k] for t in per_node]
        return [np.stack([self._rows[(slot, int(c))][j] for c in cells]) for j in range(self.m)]

    def rank(self, slot: int, cell: np.ndarray, aoi: np.ndarray, battery: np.ndarray) -> np.ndarray:
        if len(cell) == 0:
            return np.zeros(0, dtype=self.weights.dtype)
        unique, inverse = np.unique(cell, return_inverse=True)
        reach = self._reach_rows(slot, unique)
        inverse = inverse.reshape(-1)
        remaining = self.tau - slot + 1
        delay = np.stack([reach[j][inverse, battery[:, j]] for j in range(self.m)], axis=1)
        return self._rank_of_delays(remaining, aoi, delay)
