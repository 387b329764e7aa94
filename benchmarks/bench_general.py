"""The general planner zero-shot: held-out generated scenarios and every paper preset.

Run: .venv/bin/python benchmarks/bench_general.py [--held-out N] [--plan-seconds S] [--no-presets]
     [--model PATH] [--decision-only]

Per instance: the general model's greedy G (checked in the twin: an infeasible action raises), the
best known G (`solve_auto` with a budget of S seconds, the general model's and the distance
baseline's plans among its seeds), its certified lower bound (`certified_lower_bound`, pruned by the
best known, a fixed state budget), the distance baseline's G and the random walk's mean G over 100
episodes. Held-out scenarios come from generator seeds 0..N-1; training used seeds from 1,000,000
and validation from 2,000,000 (planner/learning/general_train.py), so none was seen in training.
Then the acceptance targets, and the decision time per slot (p50, p99) on an 8-node 20 x 20 field:
the policy's (the numpy forward, the fast encoder) and, in the same run, twice, the torch forward's
and the reference encoder's (tests/test_general_encoder.py) they replaced.
Rows go to benchmarks/results/bench_general.csv. Times are wall clock on a shared machine:
`uptime` is printed first.

`--beam W [W ...]`: the general beam of each width too (`planner/learning/general_beam.py`): its G
in column general_beamW, its planning time in beamW_seconds, which beam found it in beamW_from (the
column general stays the greedy rollout's); per width: the mean and median gap, the scenarios it
improves and worsens against the greedy rollout, its worst five, the presets' targets and its
planning time (mean, p99), then its planning time on five 8-node 20 x 20 fields at tau = 150.
`--reference CSV [CSV ...]`: the best known, lower bound, distance and random of earlier runs of this
bench (the least best known and the greatest lower bound over the files), instead of recomputing
them (auto at 10 s: half an hour per 200 scenarios); gaps are then to the least of those and
benchmarks/results/best_plans.json.
`--encode-per-state`: with --beam, the five fields' planning time also with `encode` one state at a
time (`PerStateEncoder`: the beam before `StateEncoder.encode_rows`), interleaved, the same plans
asserted.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the reference encoder, the baseline of the fast one

import numpy as np  # noqa: E402
import torch  # noqa: E402
from test_general_encoder import ReferenceEncoder  # noqa: E402

from planner.learning.general import (  # noqa: E402
    SHIPPED_GENERAL,
    GeneralPolicy,
    StateEncoder,
    greedy_general_action,
)
from planner.learning.general_beam import general_beam, polished  # noqa: E402
from planner.policies.base import run_episode  # noqa: E402
from planner.policies.baselines import DistancePolicy, RandomWalkPolicy  # noqa: E402
from planner.policies.evaluate import evaluate  # noqa: E402
from planner.search.auto import solve_auto  # noqa: E402
from planner.search.lower_bound import certified_lower_bound  # noqa: E402
from twin.generator import GeneratorSettings, generate_scenario  # noqa: E402
from twin.model import Model, State  # noqa: E402
from twin.scenario import PRESETS  # noqa: E402

RANDOM_EPISODES = 100
LOWER_BOUND_STATES = 20_000
FIELDS = (
    "set",
    "scenario",
    "grid",
    "nodes",
    "tau",
    "general",
    "best_known",
    "lower_bound",
    "distance",
    "random",
)


REFERENCE_FIELDS = ("best_known", "lower_bound", "distance", "random")
TIE = 1e-9  # relative: a G within this of another is equal to it
BEST_PLANS = ROOT / "benchmarks" / "results" / "best_plans.json"


def read_references(paths: list[str]) -> dict[str, dict]:
    """Per scenario: the least best known and the greatest lower bound over the CSVs, the first
    file's distance and random."""
    merged: dict[str, dict] = {}
    for path in paths:
        for row in csv.DictReader(open(path)):
            values = {k: float(row[k]) for k in REFERENCE_FIELDS}
            if row["scenario"] in merged:
                known = merged[row["scenario"]]
                known["best_known"] = min(known["best_known"], values["best_known"])
                known["lower_bound"] = max(known["lower_bound"], values["lower_bound"])
            else:
                merged[row["scenario"]] = values
    return merged


def measure_beams(model: Model, policy: GeneralPolicy, widths: list[int], polish: int = 0) -> dict:
    """The beam's G and planning seconds at each width (the encoder's tables built once, as a
    policy holds them); with `polish`, also G and CPU seconds (beam and search) after that many
    states of local search around each beam's plan (`--policy general --general-polish`)."""
    encoder = StateEncoder(model)
    row: dict = {}
    for width in widths:
        started, cpu_started = time.perf_counter(), time.thread_time()
        plan = general_beam(policy._forward, model, width, encoder=encoder)
        row[f"beam{width}_seconds"] = time.perf_counter() - started
        row[f"beam{width}_cpu_seconds"] = time.thread_time() - cpu_started
        row[f"general_beam{width}"] = plan.sum_aoi
        row[f"beam{width}_from"] = plan.source
        if polish:
            row[f"general_polish{width}"] = polished(model, plan, polish).sum_aoi
            row[f"polish{width}_cpu_seconds"] = time.thread_time() - cpu_started
    return row


def measure(model: Model, policy: GeneralPolicy, plan_seconds: float, rank_bound_only: bool = False) -> dict:
    general_g, general_actions = run_episode(model, policy)
    distance_g, distance_actions = run_episode(model, DistancePolicy())
    random_g = evaluate(model, RandomWalkPolicy(), RANDOM_EPISODES).sum_aoi_mean
    seeds = {"general": general_actions, "distance": distance_actions}
    best = solve_auto(model, seconds=plan_seconds, seeds=seeds).sum_aoi
    lower = certified_lower_bound(
        model,
        upper_bound=best,
        state_budget=LOWER_BOUND_STATES,
        wide_relaxation=False,
        relaxations=not rank_bound_only,
    ).value
    s = model.scenario
    return {
        "scenario": s.name,
        "grid": s.grid_size,
        "nodes": s.num_nodes,
        "tau": s.tau,
        "general": general_g,
        "best_known": best,
        "lower_bound": min(lower, best),
        "distance": distance_g,
        "random": random_g,
    }


class TorchForwardPolicy(GeneralPolicy):
    """The general policy deciding through the torch forward (as before the numpy one): the baseline."""

    def act(self, state):
        assert self._encoder is not None, "reset() first"
        if self._encoder.model.arrived(state):
            return self._encoder.model.encode_action("I", 0)
        return greedy_general_action(self.network, self._encoder, state)


class ReferenceEncoderPolicy(GeneralPolicy):
    """The general policy encoding states with the straightforward encoder the tables replaced."""

    def reset(self, model, seed=None):
        super().reset(model, seed)
        self._encoder = ReferenceEncoder(model)


def decision_times_ms(policy: GeneralPolicy, episodes: int = 5) -> tuple[list[float], list[float]]:
    """Per-slot wall time and CPU time (this thread's) of `act` on an 8-node 20 x 20 generated
    field, over whole episodes: where the wall time is far above the CPU time, the process waited
    for a core."""
    settings = GeneratorSettings(grid_min=20, nodes_min=8, tau_max=150)
    times, cpu_times = [], []
    for seed in range(episodes):
        model = Model(generate_scenario(seed, settings))
        policy.reset(model)
        state = model.initial_state()
        while not model.done(state) and not model.arrived(state):
            started, cpu_started = time.perf_counter(), time.thread_time()
            action = policy.act(state)
            times.append((time.perf_counter() - started) * 1e3)
            cpu_times.append((time.thread_time() - cpu_started) * 1e3)
            state, _ = model.step(state, action)
    return times, cpu_times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--held-out", type=int, default=200, metavar="N")
    parser.add_argument("--plan-seconds", type=float, default=10.0, metavar="S")
    parser.add_argument("--no-presets", action="store_true")
    parser.add_argument("--decision-only", action="store_true")
    parser.add_argument("--model", default=str(SHIPPED_GENERAL), metavar="PATH")
    parser.add_argument("--only-presets", action="store_true")
    parser.add_argument("--first-seed", type=int, default=0, metavar="K", help="held-out seeds K..K+N-1")
    parser.add_argument(
        "--rank-bound-only",
        action="store_true",
        help="the lower bound from the rank relaxation alone: instant and weak (the dual tables took "
        "over 8 minutes on a 7-node held-out scenario at load 10)",
    )
    parser.add_argument(
        "--beam", type=int, nargs="+", default=[], metavar="W", help="the general beam at these widths too"
    )
    parser.add_argument(
        "--reference",
        nargs="+",
        default=[],
        metavar="CSV",
        help="best known, lower bound, distance and random from these earlier CSVs of this bench",
    )
    parser.add_argument(
        "--polish",
        type=int,
        default=0,
        metavar="STATES",
        help="with --beam: each beam's plan also after STATES states of local search (--general-polish)",
    )
    parser.add_argument(
        "--encode-per-state",
        action="store_true",
        help="with --beam: the largest fields' planning time also with encode one state at a time",
    )
    parser.add_argument("--csv", default=str(ROOT / "benchmarks" / "results" / "bench_general.csv"))
    args = parser.parse_args()
    if any(w < 1 for w in args.beam):
        parser.error("--beam widths must be at least 1")
    references = read_references(args.reference)
    torch.set_num_threads(1)
    print(f"uptime: {os.popen('uptime').read().strip()}", flush=True)
    policy = GeneralPolicy.from_checkpoint(args.model)
    if not args.decision_only:
        out = Path(args.csv)
        out.parent.mkdir(parents=True, exist_ok=True)
        held_out = 0 if args.only_presets else args.held_out
        instances = [
            ("held-out", generate_scenario(seed))
            for seed in range(args.first_seed, args.first_seed + held_out)
        ]
        if not args.no_presets:
            instances += [("preset", s) for s in PRESETS.values()]
        if references:
            instances = [(k, s) for k, s in instances if s.name in references]
        rows = []
        beam_fields = [
            f
            for w in args.beam
            for f in (f"general_beam{w}", f"beam{w}_seconds", f"beam{w}_cpu_seconds", f"beam{w}_from")
        ]
        if args.polish:
            beam_fields += [f for w in args.beam for f in (f"general_polish{w}", f"polish{w}_cpu_seconds")]
        with open(out, "w", newline="") as f:
            writer = csv.DictWriter(f, FIELDS + tuple(beam_fields))
            writer.writeheader()
            for kind, scenario in instances:
                model = Model(scenario)
                if references:
                    s = model.scenario
                    measured = {
                        "scenario": s.name,
                        "grid": s.grid_size,
                        "nodes": s.num_nodes,
                        "tau": s.tau,
                        "general": run_episode(model, policy)[0],
                        **references[s.name],
                    }
                else:
                    measured = measure(model, policy, args.plan_seconds, args.rank_bound_only)
                row = {"set": kind, **measured, **measure_beams(model, policy, args.beam, args.polish)}
                rows.append(row)
                writer.writerow(row)
                f.flush()
                gap = row["general"] / row["best_known"] - 1
                print(
                    f"{kind:8} {row['scenario']:16} G={row['grid']:2} M={row['nodes']} tau={row['tau']:3}  "
                    f"general {row['general']:9.6g}  best {row['best_known']:9.6g}  "
                    f"lower {row['lower_bound']:9.6g}  distance {row['distance']:9.6g}  "
                    f"random {row['random']:9.6g}  gap {100 * gap:5.1f}%"
                    + "".join(
                        f"  beam{w} {row[f'general_beam{w}']:9.6g} ({row[f'beam{w}_seconds']:.2f} s)"
                        + (f" polished {row[f'general_polish{w}']:9.6g}" if args.polish else "")
                        for w in args.beam
                    ),
                    flush=True,
                )
        report(rows)
        report_beams(rows, args.beam, args.polish)
    if args.beam:
        worst_case_plan_seconds(policy, args.beam, per_state=args.encode_per_state, polish=args.polish)
    baselines = (
        (
            "the general beam's plan followed (on plan; planned in reset, untimed)",
            GeneralPolicy(policy.network, policy.metadata, beam_width=max(args.beam, default=8)),
        ),
        ("torch forward", TorchForwardPolicy(policy.network, policy.metadata)),
        ("numpy forward, reference encoder", ReferenceEncoderPolicy(policy.network, policy.metadata)),
        ("numpy forward, fast encoder (the policy's)", policy),
    )
    for name, timed in baselines + baselines:
        times, cpu_times = decision_times_ms(timed)
        print(
            f"decision time per slot, 8 nodes on 20 x 20 ({len(times)} slots), {name}: "
            f"p50 {statistics.median(times):.3f} ms, p99 {float(np.percentile(times, 99)):.3f} ms "
            f"(target p99 <= 2 ms); CPU time p50 {statistics.median(cpu_times):.3f} ms, "
            f"p99 {float(np.percentile(cpu_times, 99)):.3f} ms"
        )
    print(f"uptime: {os.popen('uptime').read().strip()}")
    return 0


def reference_of(row: dict, plans: dict) -> float:
    """The best known G of a row's scenario: the least of its (least) best known, the stored best
    plan's and every plan the row measured (a plan below the stored reference is the best known
    now: its gap is 0, never negative)."""
    measured = [
        float(v) for k, v in row.items() if k == "general" or k.startswith(("general_beam", "general_polish"))
    ]
    stored = plans.get(row["scenario"], {}).get("sum_aoi", float("inf"))
    return min([float(row["best_known"]), stored, *measured])


def report_beams(rows: list[dict], widths: list[int], polish: int = 0) -> None:
    """Per width: gaps, against the greedy rollout, the presets' targets, planning time."""
    plans = json.loads(BEST_PLANS.read_text())
    for kind in ("held-out", "preset"):
        chosen = [r for r in rows if r["set"] == kind]
        if not chosen:
            continue
        polished_columns = [f"general_polish{w}" for w in widths] if polish else []
        for column in ["general"] + [f"general_beam{w}" for w in widths] + polished_columns:
            gaps = [100 * (float(r[column]) / reference_of(r, plans) - 1) for r in chosen]
            line = (
                f"{kind} ({len(chosen)}) {column:15}: mean gap {np.mean(gaps):6.2f}%, "
                f"median {np.median(gaps):6.2f}%"
            )
            if column.startswith("general_polish"):
                cpu = [float(r[f"polish{column.removeprefix('general_polish')}_cpu_seconds"]) for r in chosen]
                worst = sorted(zip(gaps, (r["scenario"] for r in chosen)), reverse=True)[:5]
                line += (
                    f" (after {polish:,} states of local search); plan CPU s (beam and search) mean "
                    f"{np.mean(cpu):.3f}, p99 {np.percentile(cpu, 99):.3f}, max {max(cpu):.3f}; worst "
                    + ", ".join(f"{name} {gap:.1f}%" for gap, name in worst)
                )
            elif column != "general":
                width = column.removeprefix("general_beam")
                better = sum(r[column] < r["general"] * (1 - TIE) for r in chosen)
                worse = sum(r[column] > r["general"] * (1 + TIE) for r in chosen)
                worst = sorted(zip(gaps, (r["scenario"] for r in chosen)), reverse=True)[:5]
                seconds = [float(r[f"beam{width}_seconds"]) for r in chosen]
                cpu = [float(r[f"beam{width}_cpu_seconds"]) for r in chosen]
                sources = {
                    k: [r[f"beam{width}_from"] for r in chosen].count(k) for k in ("probability", "bound")
                }
                line += (
                    f"; better than greedy on {better} (found by the probability beam on "
                    f"{sources['probability']}, the bound beam on {sources['bound']}), worse on {worse}; "
                    "plan s mean "
                    f"{np.mean(seconds):.3f}, p99 {np.percentile(seconds, 99):.3f}, max {max(seconds):.3f} "
                    f"(CPU mean {np.mean(cpu):.3f}, p99 {np.percentile(cpu, 99):.3f}); "
                    "worst " + ", ".join(f"{name} {gap:.1f}%" for gap, name in worst)
                )
            stored = [
                min(float(r["best_known"]), plans.get(r["scenario"], {}).get("sum_aoi", math.inf))
                for r in chosen
            ]
            below = sum(float(r[column]) < ref * (1 - TIE) for r, ref in zip(chosen, stored))
            print(line + f"; below the stored reference on {below}")
            if kind == "preset":
                one_two = [r for r in chosen if r["scenario"].startswith(("paper-1", "paper-2"))]
                optimal = sum(float(r[column]) <= reference_of(r, plans) * (1 + TIE) for r in one_two)
                three_to_five = [
                    r for r in chosen if r["scenario"].startswith(("paper-3", "paper-4", "paper-5"))
                ]
                beats = [r for r in three_to_five if float(r[column]) < min(r["distance"], r["random"])]
                misses = sorted({r["scenario"] for r in three_to_five} - {r["scenario"] for r in beats})
                print(
                    f"   gap 0 on {optimal} of {len(one_two)} of scenarios 1-2 (target 5 of 7); beats "
                    f"distance and random on {len(beats)} of {len(three_to_five)} of scenarios 3-5 "
                    f"(misses: {misses})"
                )


class PerStateEncoder(StateEncoder):
    """`encode_rows` as the general beam encoded before it: `encode` one state at a time, stacked."""

    def encode_rows(self, slot, cell, aoi, battery):
        model = self.model
        slots = np.broadcast_to(np.asarray(slot), np.shape(cell))
        states = [
            State(int(n), model.cell_of(c), tuple(int(a) for a in ages), tuple(int(e) for e in energy))
            for n, c, ages, energy in zip(slots, cell, aoi, battery)
        ]
        return tuple(np.stack(parts) for parts in zip(*(self.encode(s) for s in states)))


def worst_case_plan_seconds(
    policy: GeneralPolicy, widths: list[int], fields: int = 5, per_state: bool = False, polish: int = 0
) -> None:
    """The beam's planning time on 8-node 20 x 20 generated fields with tau = 150; `per_state`:
    also with `PerStateEncoder`, each field planned both ways in turn."""
    settings = GeneratorSettings(grid_min=20, nodes_min=8, tau_max=150)
    models = [
        Model(dataclasses.replace(generate_scenario(seed, settings), tau=150)) for seed in range(fields)
    ]
    encoders = [("", StateEncoder)] + [(" (encode per state)", PerStateEncoder)] * per_state
    for width in widths:
        seconds: dict[str, list[float]] = {name: [] for name, _ in encoders}
        cpu: dict[str, list[float]] = {name: [] for name, _ in encoders}
        for model in models:
            plans = []
            for name, kind in encoders:
                started, cpu_started = time.perf_counter(), time.thread_time()
                plans.append(general_beam(policy._forward, model, width, encoder=kind(model)))
                seconds[name].append(time.perf_counter() - started)
                cpu[name].append(time.thread_time() - cpu_started)
            assert all(plan == plans[0] for plan in plans), "the encoders' beams plan alike"
        if polish:
            polish_cpu = []
            for model in models:
                cpu_started = time.thread_time()
                polished(model, general_beam(policy._forward, model, width), polish)
                polish_cpu.append(time.thread_time() - cpu_started)
            print(
                f"beam {width} and {polish:,} states of local search: plan CPU seconds on {fields} 8-node "
                f"20 x 20 fields at tau 150: mean {np.mean(polish_cpu):.3f}, max {max(polish_cpu):.3f}"
            )
        for name, _ in encoders:
            print(
                f"beam {width}{name}: plan seconds on {fields} 8-node 20 x 20 fields at tau 150: mean "
                f"{np.mean(seconds[name]):.3f}, max {max(seconds[name]):.3f}; CPU mean "
                f"{np.mean(cpu[name]):.3f}, max {max(cpu[name]):.3f} (uptime: "
                f"{os.popen('uptime').read().strip()})"
            )


def report(rows: list[dict]) -> None:
    held = [r for r in rows if r["set"] == "held-out"]
    if held:
        gaps = [r["general"] / reference_of(r, {}) - 1 for r in held]
        print(
            f"held-out ({len(held)}): mean gap to best known {100 * np.mean(gaps):.2f}% (target <= 5%), "
            f"median {100 * np.median(gaps):.2f}%, max {100 * max(gaps):.2f}%; beats distance on "
            f"{sum(r['general'] < r['distance'] for r in held)}, random on "
            f"{sum(r['general'] < r['random'] for r in held)}"
        )
    presets = [r for r in rows if r["set"] == "preset"]
    three_to_five = [r for r in presets if r["scenario"].startswith(("paper-3", "paper-4", "paper-5"))]
    if three_to_five:
        beats = [r["general"] < min(r["distance"], r["random"]) for r in three_to_five]
        print(f"scenarios 3-5: beats distance and random on {sum(beats)} of {len(beats)} (target: all)")
    one_two = [r for r in presets if r["scenario"].startswith(("paper-1", "paper-2"))]
    if one_two:
        at_best = [abs(r["general"] - r["best_known"]) <= 1e-9 * r["best_known"] for r in one_two]
        print(f"scenarios 1-2: gap 0 on {sum(at_best)} of {len(at_best)} (target: >= 5 of 7)")
    if presets:
        gaps = [r["general"] / r["best_known"] - 1 for r in presets]
        print(f"presets ({len(presets)}): mean gap to best known {100 * np.mean(gaps):.2f}%")
    print("never infeasible: every episode above was played in the checked twin")


if __name__ == "__main__":
    raise SystemExit(main())
