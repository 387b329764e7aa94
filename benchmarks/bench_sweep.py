"""Wall time of the scenario-4 sweep on 1 and 2 workers of this machine, and where the time goes.

The sweep: paper-4-tau10 .. paper-4-tau100 (10 values of tau) x `--seeds` seeds, policies dqn,
distance and random (`--episodes` random walks per trial), the default training preset for
`--steps-per-slot` environment steps per slot of tau (stopping early at a proven optimum), the
bound `auto` (exact within 5 s, else beam). It runs once per `--workers` count, each time into a
fresh folder, with `planner.sweep.run_sweep`.

Printed per worker count: the wall seconds and the speed-up over the first count; then the
worker-seconds (workers x wall) split into
- bound: the solver jobs (one per scenario),
- train: the DQN training loops, eval: the baselines' episodes, trial setup: the rest of each
  trial in its worker (network, batched twin, checkpoint bytes),
- start-up: from the call until each worker's first job starts (process spawn, torch import),
- dispatch gaps: between a worker's jobs (result transfer, the parent's SQLite commit, the next
  submission),
- tail: from each worker's last job to the end (nothing left to run).
And whether every trial's G and step counts agree between the worker counts (they do unless a
bound's exact search finished within its 5 s on one run and not on the other).

The machine is shared and has 2 cores: figures move with its load; run it alone.

    python benchmarks/bench_sweep.py [--steps-per-slot 1000] [--seeds 3] [--episodes 1000]
        [--workers 1,2]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from planner.experiments.sweep import expand_trials, read_bounds, read_results, run_sweep, spec_from_dict


def sweep_spec(steps_per_slot: int, seeds: int, episodes: int) -> dict:
    return {
        "name": "scenario-4",
        "scenarios": ["paper-4-*"],
        "seeds": seeds,
        "policies": ["dqn", "distance", "random"],
        "episodes": {"random": episodes},
        "bound": "auto",
        "train": {"preset": "default", "steps_per_slot": steps_per_slot},
    }


def breakdown(out: Path, workers: int, began: float, ended: float) -> dict[str, float]:
    """Worker-seconds of one sweep by where they went."""
    trials, bounds = read_results(out), read_bounds(out)
    jobs = trials + bounds
    train_s = sum(t["train_seconds"] or 0.0 for t in trials)
    eval_s = sum(t["eval_seconds"] for t in trials)
    parts = {
        "bound": sum(b["seconds"] for b in bounds),
        "train": train_s,
        "eval": eval_s,
        "trial setup": sum(t["seconds"] for t in trials) - train_s - eval_s,
    }
    windows = defaultdict(list)
    for job in jobs:
        windows[job["worker_pid"]].append((job["started"], job["finished"]))
    in_jobs = sum(finished - started for spans in windows.values() for started, finished in spans)
    parts["start-up"] = sum(min(s for s, _ in spans) - began for spans in windows.values())
    parts["tail"] = sum(ended - max(f for _, f in spans) for spans in windows.values())
    # workers that never got a job idle the whole time
    parts["tail"] += (workers - len(windows)) * (ended - began)
    parts["dispatch gaps"] = workers * (ended - began) - in_jobs - parts["start-up"] - parts["tail"]
    parts["in jobs, outside their timers"] = in_jobs - sum(j["seconds"] for j in jobs)
    return parts


def per_trial(out: Path) -> dict:
    return {
        r["key"]: (r["scenario"], r["seed"], r["sum_aoi"], r["env_steps"], r["bound"], r["bound_method"])
        for r in read_results(out)
    }


def print_differences(results: dict[int, dict], first: int) -> None:
    """The trials whose G, steps or bound differ from the first worker count's."""
    for workers, trials in results.items():
        for key, (scenario, seed, sum_aoi, steps, bound, method) in trials.items():
            _, _, sum_aoi_0, steps_0, bound_0, method_0 = results[first][key]
            if (sum_aoi, steps, bound) != (sum_aoi_0, steps_0, bound_0):
                print(
                    f"  {scenario} seed {seed}: {first} worker(s) G {sum_aoi_0}, {steps_0} "
                    f"steps, bound {bound_0:.6g} ({method_0}); {workers} worker(s) G {sum_aoi}, "
                    f"{steps} steps, bound {bound:.6g} ({method})"
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps-per-slot", type=int, default=1000)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=1000, help="random walks per trial")
    parser.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    args = parser.parse_args()
    counts = [int(v) for v in args.workers.split(",")]
    spec = spec_from_dict(sweep_spec(args.steps_per_slot, args.seeds, args.episodes))
    print(
        f"scenario-4 sweep: {len(spec.scenarios)} scenarios x {args.seeds} seeds = "
        f"{len(expand_trials(spec))} trials, {args.steps_per_slot} steps per slot, "
        f"{args.episodes} random walks; {os.cpu_count()} cores, load average "
        f"{os.getloadavg()[0]:.2f} at the start (a shared machine: figures are noisy)"
    )
    walls, parts, results = {}, {}, {}
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        for workers in counts:
            out = Path(tmp) / f"workers-{workers}"
            began = time.time()
            run = run_sweep(spec, out, workers=workers, progress=False)
            ended = time.time()
            if run.failed:
                raise SystemExit(f"{run.failed} trials failed: see {out}")
            walls[workers] = ended - began
            parts[workers] = breakdown(out, workers, began, ended)
            results[workers] = per_trial(out)
            print(f"{workers} worker(s): {walls[workers]:.1f} s wall", flush=True)
    first = counts[0]
    print(f"\n{'workers':>8} {'wall s':>8} {'speed-up':>9}")
    for workers in counts:
        print(f"{workers:>8} {walls[workers]:>8.1f} {walls[first] / walls[workers]:>8.2f}x")
    print("\nworker-seconds by where they went:")
    print(f"{'':<30}" + "".join(f"{f'{w} worker(s)':>14}" for w in counts))
    for name in parts[first]:
        print(f"{name:<30}" + "".join(f"{parts[w][name]:>14.1f}" for w in counts))
    print(f"{'total (workers x wall)':<30}" + "".join(f"{w * walls[w]:>14.1f}" for w in counts))
    same = all(results[w] == results[first] for w in counts)
    print(f"\nper-trial G, steps and bound identical across worker counts: {'yes' if same else 'no'}")
    print_differences(results, first)


if __name__ == "__main__":
    main()
