"""Random scenarios of the paper's model: the distribution the general planner trains on.

`generate_scenario(seed)` draws one valid `Scenario` from `GeneratorSettings` (grid 5 x 5 to
20 x 20, 1 to 8 nodes, tau from the Manhattan distance L_i -> L_f up to 150, batteries, weights,
A_max, cell size and flight height varied; the paper's radio). The same seed gives the same
scenario; every scenario is built through `scenario_from_dict`, the validator scenario files pass,
and refused if the planner's tables would not fit (`check_size`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from twin.model import check_size, energy_quanta, transmit_energy_j
from twin.scenario import Node, Radio, Scenario, scenario_from_dict

# Scenario names carry the seed, so that a held-out scenario says where it came from.
NAME_PREFIX = "gen"


@dataclass(frozen=True)
class GeneratorSettings:
    """The ranges scenarios are drawn from (uniform unless noted); saved with the general model."""

    grid_min: int = 5
    grid_max: int = 20
    nodes_min: int = 1
    nodes_max: int = 8
    tau_max: int = 150
    cell_size_m: tuple[float, float] = (50.0, 150.0)
    height_m: tuple[float, float] = (50.0, 150.0)
    aoi_max: tuple[int, int] = (10, 100)
    # e_max,m as this many updates from right above the node (log-uniform): 1 to plenty
    updates_per_battery: tuple[float, float] = (1.0, 40.0)
    equal_weights_share: float = 0.5  # lambda = 1/M; otherwise Dirichlet(1) weights
    paper_aoi_max_share: float = 0.3  # A_max = 50 as the paper; otherwise drawn from aoi_max
    # This share of scenarios gets batteries of `plenty_updates_per_battery` updates instead (the
    # paper's scenarios 3-5 hold 32-1024): drawn from a stream of its own, so a scenario it passes
    # over is the very one the settings without it give (0: none, the default generator)
    plenty_battery_share: float = 0.0
    plenty_updates_per_battery: tuple[float, float] = (40.0, 1000.0)

    def to_json(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def _cell(rng: np.random.Generator, grid_size: int) -> list[int]:
    return [int(rng.integers(grid_size)), int(rng.integers(grid_size))]


def generate_scenario(seed: int, settings: GeneratorSettings = GeneratorSettings()) -> Scenario:
    """One random valid scenario, a pure function of `seed` and `settings`."""
    rng = np.random.default_rng([seed, 0x6E4E])  # a stream of its own, apart from training seeds
    s = settings
    g = int(rng.integers(s.grid_min, s.grid_max + 1))
    m = int(rng.integers(s.nodes_min, s.nodes_max + 1))
    cell_size_m = round(float(rng.uniform(*s.cell_size_m)), 1)
    height_m = round(float(rng.uniform(*s.height_m)), 1)
    start, final = _cell(rng, g), _cell(rng, g)
    distance = abs(start[0] - final[0]) + abs(start[1] - final[1])
    tau = int(rng.integers(max(distance, 1), s.tau_max + 1))
    free = [(x, y) for x in range(g) for y in range(g)]
    picks = rng.choice(len(free), size=min(m, len(free)), replace=False)
    cells = [list(free[int(i)]) for i in picks]

    # a battery counts updates sent from right above the node: e_T there is h^2-limited (eq. 4)
    probe = Scenario("probe", g, cell_size_m, height_m, (0, 0), (0, 0), 1, (Node((0, 0), 0),), Radio())
    overhead = energy_quanta(transmit_energy_j(probe, (0, 0), (0, 0)), Radio().quantum_mj)
    lo, hi = (math.log(v) for v in s.updates_per_battery)
    if rng.random() < s.equal_weights_share:
        weights = [1.0 / m] * m
    else:
        weights = [float(w) for w in rng.dirichlet(np.ones(m))]
        weights = [max(w, 1e-3) for w in weights]  # weights must be > 0
    plenty: np.random.Generator | None = None  # the plenty batteries' own stream, where drawn
    if s.plenty_battery_share > 0:
        side = np.random.default_rng([seed, 0xB477])
        if side.random() < s.plenty_battery_share:
            plenty = side
    plenty_lo, plenty_hi = (math.log(v) for v in s.plenty_updates_per_battery)
    nodes = []
    for j, cell in enumerate(cells):
        updates = math.exp(rng.uniform(lo, hi))
        if plenty is not None:
            updates = math.exp(plenty.uniform(plenty_lo, plenty_hi))
        aoi_max = (
            50 if rng.random() < s.paper_aoi_max_share else int(rng.integers(s.aoi_max[0], s.aoi_max[1] + 1))
        )
        nodes.append(
            {
                "cell": cell,
                "battery_quanta": max(1, int(round(updates * overhead))),
                "aoi_max": aoi_max,
                "weight": weights[j],
            }
        )
    scenario = scenario_from_dict(
        {
            "name": f"{NAME_PREFIX}-{seed}",
            "grid_size": g,
            "cell_size_m": cell_size_m,
            "height_m": height_m,
            "start": start,
            "final": final,
            "tau": tau,
            "nodes": nodes,
        },
        source=f"<generated scenario {seed}>",
    )
    check_size(scenario)
    return scenario


def generate_scenarios(seeds, settings: GeneratorSettings = GeneratorSettings()) -> list[Scenario]:
    return [generate_scenario(seed, settings) for seed in seeds]
