"""`auto` (planner solve --method auto) on scenarios 3-5 and the issue's two fields, against today's
beam search and the DQN of docs/figures.

Run: .venv/bin/python benchmarks/bench_auto.py [--plan-seconds S] [--only NAME ...]
Prints, one line per instance: auto's G, which candidate won, its seconds (the shipped DQN's load
included), the shipped DQN's own G where there is one; the figures' DQN and
bound (the beam search's G, or the exact optimum where the bound method is exact; the figures of
commit ISSUE_FIGURES, read with git) beside it, the
better of the two, and whether auto is at least as good (>=) or strictly better (>), and the best
G known (benchmarks/results/best_plans.json, each plan replayed in the twin). Times are
wall clock on whatever else the machine is running: `uptime` is printed first.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner.cli.commands import auto_policy  # noqa: E402
from twin.model import Model  # noqa: E402
from twin.scenario import load_scenario  # noqa: E402

FIELDS = {"examples/field-15x15.yaml": None, "examples/field-30x30.yaml": None}


# The commit whose docs/figures the issue was measured on (their beam search and DQN): read from git,
# the worktree's own figures (regenerated since, with other columns) are not the reference.
ISSUE_FIGURES = "3e77f14"


def figures(revision: str = ISSUE_FIGURES) -> dict[str, dict]:
    """Per preset: the DQN's G, the bound's G and method in docs/figures/fig5*.csv of `revision`."""
    rows = {}
    for name in ("fig5a", "fig5b", "fig5c"):
        path = f"{revision}:docs/figures/{name}.csv"
        text = subprocess.run(["git", "show", path], cwd=ROOT, capture_output=True, text=True, check=True)
        for row in csv.DictReader(io.StringIO(text.stdout)):
            rows[row["scenario"]] = {
                "dqn": float(row["DQN"]),
                "bound": float(row["bound"]),
                "method": row["bound method"],
            }
    return rows


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--plan-seconds", type=float, default=10.0)
    parser.add_argument("--only", nargs="*", default=None)
    args = parser.parse_args()
    print("load:", os.getloadavg())
    known = figures()
    stored = ROOT / "benchmarks" / "results" / "best_plans.json"
    plans = json.loads(stored.read_text()) if stored.exists() else {}
    names = args.only or [*known, *FIELDS]
    for name in names:
        model = Model(load_scenario(str(ROOT / name) if name in FIELDS else name))
        started = time.perf_counter()
        policy = auto_policy(model, args.plan_seconds)
        policy.reset(model)
        auto = policy.last
        seconds = time.perf_counter() - started
        # seconds: the whole policy, the shipped DQN's load included; its own G where there is one
        shipped = auto.candidates.get("dqn")
        line = (
            f"{name:<28} auto G = {auto.sum_aoi:8.2f} in {seconds:5.1f} s by {auto.solution.method:<30}"
            f" shipped DQN {'-' if shipped is None else f'{shipped:.2f}':>8}"
        )
        if name in known:
            k = known[name]
            best = min(k["dqn"], k["bound"])
            mark = ">" if auto.sum_aoi < best - 0.005 else (">=" if auto.sum_aoi <= best + 0.005 else "WORSE")
            line += f" DQN {k['dqn']:8.2f}  {k['method']} {k['bound']:8.2f}  better {best:8.2f}  {mark}"
        if name in plans:
            line += f"  best known {model.sum_aoi(plans[name]['actions']):8.2f}"
        print(line, flush=True)


if __name__ == "__main__":
    main()
