"""Expert plans for the general planner's imitation: one deterministic plan per generated scenario.

The expert is `solve_auto`'s cheap half, with a fixed state budget so that labels never depend on
the machine: the always-feasible fallback, the best cyclic tour of the nodes (DP-scheduled), then
the corridor local search (`planner.search.local.improve`) for `EXPERT_LOCAL_STATES` states.
(`solve_auto(seconds=None)` itself takes 20-80 s a scenario here, too much for hundreds of them.)
Or, with `expert_seconds` > 0, `solve_auto` itself within that much wall time a scenario
(`auto_expert_plan`): stronger on average (at 4 s, on the 232 scenarios of the model before it:
5.2% below the fixed expert's G, median 2.6%, though above it on 47), at the price of labels that
depend on the machine's speed; they are data, kept in the run's folder, and `best_labels` keeps
the better of several experts' plans per scenario.
`label_scenarios` appends one JSON line per scenario to a file and skips the seeds it already
holds, so an interrupted labelling resumes where it stopped.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from planner.search.auto import fallback_plan, solve_auto
from planner.search.bounds import cost_units
from planner.search.local import improve
from planner.search.rows import RowBound
from planner.search.solver import _sum_aoi_from
from planner.search.tours import tour_seeds
from twin.generator import GeneratorSettings, generate_scenario
from twin.model import Model, State

EXPERT_LOCAL_STATES = 100_000
# DAgger asks the expert from many states: a smaller budget each (the learner's rest is a seed)
DAGGER_LOCAL_STATES = 30_000


def expert_plan(
    model: Model,
    local_states: int = EXPERT_LOCAL_STATES,
    state: State | None = None,
    seeds: Iterable[list[int]] = (),
) -> tuple[list[int], float]:
    """(actions from `state` (default s(1)), G from there): the best of the fallback, the best tour
    and `seeds` (plans from `state`: the learner's own, for DAgger), locally improved."""
    state = state or model.initial_state()
    weights, _, _ = cost_units(model)
    bound = RowBound(model, weights)
    best = fallback_plan(model, state)
    best_g = _sum_aoi_from(model, state, best)
    candidates = [(seed.actions, seed.sum_aoi) for seed in tour_seeds(model, state, bound=bound)[:1]]
    candidates += [(list(plan), _sum_aoi_from(model, state, list(plan))) for plan in seeds]
    for actions, sum_aoi in candidates:
        if sum_aoi < best_g:
            best, best_g = actions, sum_aoi
    local = improve(model, state, best, state_budget=local_states, bound=bound)
    return local.actions, local.sum_aoi


def auto_expert_plan(
    model: Model, seconds: float, state: State | None = None, seeds: Iterable[list[int]] = ()
) -> tuple[list[int], float]:
    """(actions from `state` (default s(1)), G from there): `solve_auto`'s best within `seconds` of
    wall time, the plans `seeds` (from `state`: the learner's own, for DAgger) among its candidates."""
    named = {f"seed-{index}": list(plan) for index, plan in enumerate(seeds)}
    result = solve_auto(model, state, seconds=seconds, seeds=named or None)
    return result.solution.actions, result.sum_aoi


def labelled_plan(
    model: Model,
    expert_seconds: float,
    local_states: int = EXPERT_LOCAL_STATES,
    state: State | None = None,
    seeds: Iterable[list[int]] = (),
) -> tuple[list[int], float, str]:
    """(actions, G, the expert's name for the label row): `solve_auto` within `expert_seconds` where
    that is > 0, else the fixed-budget expert with `local_states` of local search."""
    if expert_seconds > 0:
        return (*auto_expert_plan(model, expert_seconds, state, seeds), f"auto {expert_seconds:g} s")
    return (*expert_plan(model, local_states, state, seeds), "fixed")


def read_label_rows(path: Path) -> list[dict]:
    """The JSON lines of `path` (a half-written last line, from an interruption, is skipped)."""
    rows: list[dict] = []
    if not path.exists():
        return rows
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def read_labels(path: Path) -> dict[int, dict]:
    """The labels in `path` by seed."""
    return {int(row["seed"]): row for row in read_label_rows(path)}


def label_scenarios(
    path: Path,
    seeds: Iterable[int],
    settings: GeneratorSettings,
    *,
    stop: Callable[[], bool] = lambda: False,
    progress: Callable[[dict], None] | None = None,
    expert_seconds: float = 0.0,
) -> dict[int, dict]:
    """Expert plans of the generated scenarios of `seeds`, appended to `path` (resumable); the
    fixed-budget expert, or `solve_auto` within `expert_seconds` a scenario where that is > 0."""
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
            actions, sum_aoi, expert = labelled_plan(model, expert_seconds)
            row = {
                "seed": seed,
                "sum_aoi": sum_aoi,
                "actions": actions,
                "seconds": time.perf_counter() - started,
                "expert": expert,
            }
            out.write(json.dumps(row) + "\n")
            out.flush()
            labels[seed] = row
            if progress is not None:
                progress(row)
    return labels


def learner_states(model: Model, actions: list[int], count: int) -> list[int]:
    """Up to `count` slots (indices into `actions`) spread evenly over a learner's episode, where
    the choice is not forced and it has not yet arrived: where DAgger asks the expert."""
    state, open_slots = model.initial_state(), []
    for index, action in enumerate(actions):
        if model.done(state) or model.arrived(state):
            break
        if index > 0 and model.action_mask(state).sum() > 1:
            open_slots.append(index)
        state, _ = model.step(state, action)
    if len(open_slots) <= count:
        return open_slots
    picks = np.linspace(0, len(open_slots) - 1, count + 2)[1:-1]  # inner points: not the very ends
    return sorted({open_slots[int(round(p))] for p in picks})


def dagger_labels(
    path: Path,
    play: Callable[[Model], list[int]],
    seeds: Iterable[int],
    settings: GeneratorSettings,
    *,
    states_per_scenario: int = 2,
    local_states: int = DAGGER_LOCAL_STATES,
    stop: Callable[[], bool] = lambda: False,
    progress: Callable[[dict], None] | None = None,
    expert_seconds: float = 0.0,
) -> dict[int, list[dict]]:
    """DAgger's labels: `play` (the learner, greedy) plays each generated scenario; from a few
    states it visits the expert plans the rest (the learner's own rest among its seeds). One JSON
    line per (scenario, state) appended to `path`: the learner's prefix (not labelled) and the
    expert's continuation (labelled). Resumable: scenarios already in `path` are skipped. The
    expert: the fixed budget of `local_states`, or `solve_auto` within `expert_seconds` if > 0."""
    done: dict[int, list[dict]] = {}
    for row in read_label_rows(path):
        done.setdefault(int(row["seed"]), []).append(row)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as out:
        for seed in seeds:
            if stop():
                break
            if seed in done:
                continue
            model = Model(generate_scenario(seed, settings))
            actions = play(model)
            states, _ = model.rollout(actions)
            learner_g = model.sum_aoi_of_states(states)
            rows = []
            for index in learner_states(model, actions, states_per_scenario):
                started = time.perf_counter()
                rest, sum_aoi, expert = labelled_plan(
                    model, expert_seconds, local_states, states[index], [actions[index:]]
                )
                row = {
                    "seed": seed,
                    "prefix": actions[:index],
                    "actions": rest,
                    "sum_aoi": model.sum_aoi(actions[:index] + rest),
                    "learner_sum_aoi": learner_g,
                    "seconds": time.perf_counter() - started,
                    "expert": expert,
                }
                out.write(json.dumps(row) + "\n")
                rows.append(row)
            out.flush()
            done[seed] = rows
            if progress is not None:
                for row in rows:
                    progress(row)
    return done


def best_labels(
    sources: Iterable[Iterable[dict]],
    seeds: Iterable[int],
    settings: GeneratorSettings,
    planners: dict[str, Callable[[Model], list[int]]] | None = None,
) -> list[dict]:
    """One label per seed: the plan of least G among the label rows of `sources` (s(1) plans only,
    not DAgger's) and the plans of `planners` (name: plan from s(1), e.g. a trained model's general
    beam: expert iteration), each replayed in the twin (G recomputed, never read from a row). A row's
    "expert" names where its plan came from; its "seconds" is what every candidate cost. A seed
    with no candidate at all is a KeyError naming it."""
    offered: dict[int, list[tuple[str, list[int], float]]] = {}
    for rows in sources:
        for row in rows:
            if not row.get("prefix"):
                offered.setdefault(int(row["seed"]), []).append(
                    (row.get("expert", "fixed"), list(row["actions"]), float(row["seconds"]))
                )
    best = []
    for seed in seeds:
        model = Model(generate_scenario(seed, settings))
        candidates = list(offered.get(seed, []))
        for name, plan in (planners or {}).items():
            started = time.perf_counter()
            actions = plan(model)
            candidates.append((name, actions, time.perf_counter() - started))
        if not candidates:
            raise KeyError(f"no label and no planner for seed {seed}")
        scored = [
            (model.sum_aoi(model.complete(actions)), order, name)
            for order, (name, actions, _) in enumerate(candidates)
        ]
        g, order, name = min(scored)  # ties: the first offered
        best.append(
            {
                "seed": seed,
                "sum_aoi": g,
                "actions": model.complete(candidates[order][1]),
                "seconds": sum(c[2] for c in candidates),
                "expert": name,
            }
        )
    return best
