"""Two general models' bench_general CSVs (same scenarios) against one reference for both.

Run: .venv/bin/python benchmarks/compare_general.py NEW.csv OLD.csv

`bench_general.py`'s best known takes the model's own plan as a seed of `solve_auto`, so two
models' printed mean gaps are measured against different best knowns. Here each scenario's
reference is the least of the two best knowns, the two models' G and, for presets,
benchmarks/results/best_plans.json. Prints, per set, both models' mean and median gap to it,
distance's and random's, the scenarios where the new one is better, equal and worse, and for the
presets the issue's targets (gap 0 on scenarios 1-2, beating distance and random on 3-5).
"""

from __future__ import annotations

import csv
import json
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TIE = 1e-9  # relative: G within this of the reference is the reference


def main() -> int:
    if len(sys.argv) != 3:
        print("usage: compare_general.py NEW.csv OLD.csv (two bench_general.py CSVs)")
        return 2
    new, old = ({r["scenario"]: r for r in csv.DictReader(open(p))} for p in sys.argv[1:])
    plans = json.loads((ROOT / "benchmarks" / "results" / "best_plans.json").read_text())
    rows = []
    for name in (n for n in new if n in old):
        a, b = new[name], old[name]
        reference = min(
            float(a["best_known"]),
            float(b["best_known"]),
            float(a["general"]),
            float(b["general"]),
            plans.get(name, {}).get("sum_aoi", float("inf")),
        )
        g = {"new": float(a["general"]), "old": float(b["general"])}
        g |= {"distance": float(a["distance"]), "random": float(a["random"])}
        rows.append((a["set"], name, reference, g))
    for kind in ("held-out", "preset"):
        chosen = [r for r in rows if r[0] == kind]
        if not chosen:
            continue
        for who in ("new", "old", "distance", "random"):
            gaps = [100 * (g[who] / reference - 1) for _, _, reference, g in chosen]
            print(
                f"{kind} ({len(chosen)}): {who:8} mean gap {statistics.mean(gaps):6.2f}%, "
                f"median {statistics.median(gaps):6.2f}%, max {max(gaps):7.1f}%"
            )
        better = sum(g["new"] < g["old"] * (1 - TIE) for *_, g in chosen)
        worse = sum(g["new"] > g["old"] * (1 + TIE) for *_, g in chosen)
        print(f"{kind}: new better on {better}, equal {len(chosen) - better - worse}, worse {worse}")
        if kind != "preset":
            continue
        for who in ("new", "old"):
            optimal = sum(
                g[who] <= reference * (1 + TIE)
                for _, name, reference, g in chosen
                if name.startswith(("paper-1", "paper-2"))
            )
            beats = [
                g[who] < min(g["distance"], g["random"])
                for _, name, _, g in chosen
                if name.startswith(("paper-3", "paper-4", "paper-5"))
            ]
            print(
                f"{who}: gap 0 on {optimal} of scenarios 1-2 (target 5 of 7); beats distance and "
                f"random on {sum(beats)} of {len(beats)} of scenarios 3-5"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
