"""Fine-tuning from the general model (`planner train --init general`) against training from scratch.

Run: .venv/bin/python benchmarks/bench_init_general.py [--budget N] [--eval-interval N] [--seeds K]

Per field and seed: a from-scratch run of the default preset with at most --budget environment
steps (fewer where the preset's own total is smaller; it stops at a proven optimum), greedy G every
--eval-interval steps; its final G is the target. Then a run from `--init general` (distillation of
the general model's plan, then the default training with that plan as a demonstration, replaced by
any training episode that beats it) of as many steps as the from-scratch run
took to reach the target: if it has not reached it by then, it is not faster. Steps to the target
(env steps; the init run's step-0 evaluation is the distilled network before any environment step)
and seconds: for the scratch run, the training loop's wall clock up to the evaluation that first
reached the target (metrics.csv's wall_s); for the init run, the same plus everything the init run
spends that the scratch run does not (the metadata's init.seconds: importing the general model's
module, loading it, playing its greedy plan on the field, building the demonstration and the
distillation with its greedy checks; and at step 0 the evaluation itself). Neither counts what
both pay before the loop (torch's import, the twin, the networks, the best-known bound).
Fields: paper-2, paper-4-tau100 and the first two held-out generator seeds (0, 1, ...) with tau <= 60
and at least 2 nodes (never seen in training, chosen by that rule, not by result). The best known G
(solver, 5 s) is computed once per field. Rows go to benchmarks/results/bench_init_general.csv; the
figures are wall clock on a shared machine, `uptime` printed first and last.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import statistics
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner.learning.checkpoint import SHIPPED_DIR  # noqa: E402
from planner.learning.presets import preset_config  # noqa: E402
from planner.learning.train import best_known_bound, same_g, train  # noqa: E402
from twin.generator import generate_scenario  # noqa: E402
from twin.model import Model  # noqa: E402
from twin.scenario import PRESETS, Scenario  # noqa: E402

FIELDS = (
    "field",
    "seed",
    "target_sum_aoi",
    "scratch_steps",
    "scratch_seconds",
    "init_steps",
    "init_seconds",
    "init_pretrain_steps",
    "init_general_seconds",
    "init_pretrain_seconds",
    "general_sum_aoi",
    "distilled_sum_aoi",
    "init_final_sum_aoi",
    "best_known",
    "shipped_dqn_sum_aoi",
)
HELD_OUT_MAX_TAU = 60


def held_out_fields(count: int) -> list[Scenario]:
    chosen, seed = [], 0
    while len(chosen) < count:
        scenario = generate_scenario(seed)
        if scenario.tau <= HELD_OUT_MAX_TAU and scenario.num_nodes >= 2:
            chosen.append(scenario)
        seed += 1
    return chosen


def curve(out: Path) -> list[tuple[int, float, float]]:
    """(env steps, loop seconds, best G so far) of each evaluation in a run's metrics.csv."""
    with open(out / "metrics.csv") as f:
        return [
            (int(r["env_steps"]), float(r["wall_s"]), float(r["best_sum_aoi"])) for r in csv.DictReader(f)
        ]


def first_reach(points: list[tuple[int, float, float]], target: float) -> tuple[float, float]:
    """(steps, seconds) of the first evaluation whose best G is the target or better; inf if none."""
    for steps, seconds, g in points:
        if g < target or same_g(g, target):
            return steps, seconds
    return math.inf, math.inf


def shipped_g(name: str) -> float | None:
    path = SHIPPED_DIR / f"{name}.json"
    return json.loads(path.read_text())["sum_aoi"] if path.exists() else None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--budget", type=int, default=50_000, metavar="N", help="from-scratch env steps at most"
    )
    parser.add_argument("--eval-interval", type=int, default=2_000, metavar="N")
    parser.add_argument("--seeds", type=int, default=3, metavar="K")
    parser.add_argument("--fields", nargs="*", default=None, help="a subset, by name")
    parser.add_argument(
        "--margin",
        type=float,
        default=None,
        metavar="L",
        help="the distillation's large margin, in cost units (default: the preset's demo_margin, 1.0)",
    )
    parser.add_argument("--csv", default=str(ROOT / "benchmarks" / "results" / "bench_init_general.csv"))
    args = parser.parse_args()
    print(f"uptime: {os.popen('uptime').read().strip()}", flush=True)
    scenarios = [PRESETS["paper-2"], PRESETS["paper-4-tau100"], *held_out_fields(2)]
    if args.fields:
        scenarios = [s for s in scenarios if s.name in args.fields]
    rows = []
    Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
    with open(args.csv, "w", newline="") as f, tempfile.TemporaryDirectory() as tmp:
        writer = csv.DictWriter(f, FIELDS)
        writer.writeheader()
        for scenario in scenarios:
            model = Model(scenario)
            bound = best_known_bound(model)
            base = preset_config("default", scenario)
            base = replace(
                base, total_steps=min(base.total_steps, args.budget), eval_interval=args.eval_interval
            )
            if args.margin is not None:  # only the init run's distillation reads it
                base = replace(base, demo_margin=args.margin)
            for seed in range(args.seeds):
                common = dict(seed=seed, progress=False, certify=False, bound=bound)
                scratch_out = Path(tmp) / f"{scenario.name}-{seed}-scratch"
                scratch = train(scenario, config=base, out_dir=scratch_out, **common)
                target = scratch.sum_aoi
                scratch_steps, scratch_seconds = first_reach(curve(scratch_out), target)
                init_out = Path(tmp) / f"{scenario.name}-{seed}-init"
                init_config = replace(base, total_steps=max(int(scratch_steps), 1))
                fine = train(scenario, config=init_config, out_dir=init_out, init="general", **common)
                init = json.loads((init_out / "dqn.json").read_text())["init"]
                points = curve(init_out)
                init_steps, init_seconds = first_reach(points, target)
                row = {
                    "field": scenario.name,
                    "seed": seed,
                    "target_sum_aoi": target,
                    "scratch_steps": scratch_steps,
                    "scratch_seconds": round(scratch_seconds, 3),
                    "init_steps": init_steps,
                    "init_seconds": round(init_seconds + init["seconds"], 3),
                    "init_pretrain_steps": init["pretrain_steps"],
                    "init_general_seconds": round(init["general_seconds"], 3),
                    "init_pretrain_seconds": round(init["pretrain_seconds"], 3),
                    "general_sum_aoi": init["general_sum_aoi"],
                    "distilled_sum_aoi": points[0][2],
                    "init_final_sum_aoi": fine.sum_aoi,
                    "best_known": bound[0],
                    "shipped_dqn_sum_aoi": shipped_g(scenario.name),
                }
                rows.append(row)
                writer.writerow(row)
                f.flush()
                print(
                    f"{scenario.name:16} seed {seed}  target G {target:9.6g} (best known {bound[0]:.6g})  "
                    f"scratch {scratch_steps:>7} steps {scratch_seconds:6.1f} s  "
                    f"init {init_steps:>7} steps {row['init_seconds']:6.2f} s "
                    f"(distillation {init['pretrain_steps']} steps {init['pretrain_seconds']:.2f} s, "
                    f"general model {init['general_seconds']:.2f} s)  "
                    f"(general {init['general_sum_aoi']:.6g}, "
                    f"distilled {points[0][2]:.6g}, init's final {fine.sum_aoi:.6g})",
                    flush=True,
                )
            report([r for r in rows if r["field"] == scenario.name])
    print(f"uptime: {os.popen('uptime').read().strip()}")
    return 0


def report(rows: list[dict]) -> None:
    """Medians over the seeds and the speed-up they give (target: 5x)."""
    steps = [statistics.median(r[k] for r in rows) for k in ("scratch_steps", "init_steps")]
    seconds = [statistics.median(r[k] for r in rows) for k in ("scratch_seconds", "init_seconds")]
    speed_steps = steps[0] / steps[1] if steps[1] > 0 else math.inf
    speed_seconds = seconds[0] / seconds[1] if seconds[1] > 0 else math.inf
    print(
        f"{rows[0]['field']}: median steps to the target, scratch {steps[0]} vs init {steps[1]} "
        f"({speed_steps:.2f}x); seconds {seconds[0]:.2f} vs {seconds[1]:.2f} ({speed_seconds:.2f}x); "
        "target 5x",
        flush=True,
    )


if __name__ == "__main__":
    raise SystemExit(main())
