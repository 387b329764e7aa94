"""Expert plans for the general planner's imitation: one deterministic plan per generated scenario.

The expert is `solve_auto`'s cheap half, with a fixed state budget so that labels never depend on
the machine: the always-feasible fallback, the best cyclic tour of the nodes (DP-scheduled), then
the corridor local search (`planner.search.local.improve`) for `EXPERT_LOCAL_STATES` states.
(`solve_auto(seconds=None)` itself takes 20-80 s a scenario here, too much for hundreds of them.)
`label_scenarios` appends one JSON line per scenario to a file and skips the seeds it already
holds, so an interrupted labelling resumes where it stopped.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from planner.search.auto import fallback_plan
from planner.search.bounds import cost_units
from planner.search.local import improve
from planner.search.rows import RowBound
from planner.search.solver import _sum_aoi_from
from planner.search.tours import tour_seeds
from twin.generator import GeneratorSettings, generate_scenario
from twin.model import Model

EXPERT_LOCAL_STATES = 100_000


def expert_plan(model: Model, local_states: int = EXPERT_LOCAL_STATES) -> tuple[list[int], float]:
    """(actions from s(1), G): the better of the fallback and the best tour, locally improved."""
    state = model.initial_state()
    weights, _, _ = cost_units(model)
    bound = RowBound(model, weights)
    best = fallback_plan(model, state)
    best_g = _sum_aoi_from(model, state, best)
    for seed in tour_seeds(model, state, bound=bound)[:1]:
        if seed.sum_aoi < best_g:
            best, best_g = seed.actions, seed.sum_aoi
    local = improve(model, state, best, state_budget=local_states, bound=bound)
    return local.actions, local.sum_aoi


def read_labels(path: Path) -> dict[int, dict]:
    """The labels in `path` by seed (a half-written last line, from an interruption, is skipped)."""
    labels: dict[int, dict] = {}
    if not path.exists():
        return labels
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        labels[int(row["seed"])] = row
    return labels


def label_scenarios(
    path: Path,
    seeds: Iterable[int],
    settings: GeneratorSettings,
    *,
    stop: Callable[[], bool] = lambda: False,
    progress: Callable[[dict], None] | None = None,
) -> dict[int, dict]:
    """Expert plans of the generated scenarios of `seeds`, appended to `path` (resumable)."""
    labels = read_labels(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as out:
        for seed in seeds:
            if stop():
                break
            if seed in labels:
                continue
            started = time.perf_counter()
            model = Model(generate_scenario(seed, settings))
            actions, sum_aoi = expert_plan(model)
            row = {
                "seed": seed,
                "sum_aoi": sum_aoi,
                "actions": actions,
                "seconds": time.perf_counter() - started,
            }
            out.write(json.dumps(row) + "\n")
            out.flush()
            labels[seed] = row
            if progress is not None:
                progress(row)
    return labels
