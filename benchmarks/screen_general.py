"""Screen general checkpoints in seconds against the committed bench CSVs, before a 20-minute bench.

Run: .venv/bin/python benchmarks/screen_general.py MODEL.pt [MODEL.pt ...]

The general model's greedy G is a pure function of the checkpoint and the scenario, and the
bench's references (lower bound, distance, random, best known) are in
benchmarks/results/bench_general_*.csv, so the preset targets need no search: per checkpoint, the
instances of scenarios 1-2 it plays at the lower bound (target 5 of 7) and those of scenarios 3-5
where it beats distance and random (target all 26), with its misses. Then its mean gap on held-out
seeds 0-199 against one reference for every checkpoint given and the shipped one: the least of the
shipped bench's best known, the 10 s bench's (bench_general_held_out_ref10s.csv) and every G. Not
the bench: its best known takes the model's own plan as a seed of `solve_auto`; run
`bench_general.py` on a checkpoint that passes.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from planner.learning.general import GeneralPolicy  # noqa: E402
from planner.policies.base import run_episode  # noqa: E402
from twin.generator import generate_scenario  # noqa: E402
from twin.model import Model  # noqa: E402
from twin.scenario import PRESETS  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
TIE = 1e-9


def _rows(name: str) -> dict[str, dict]:
    return {row["scenario"]: row for row in csv.DictReader(open(RESULTS / name))}


def main() -> int:
    if len(sys.argv) < 2:
        print("usage: screen_general.py MODEL.pt [MODEL.pt ...] (general checkpoints)")
        return 2
    torch.set_num_threads(1)
    policies = {path: GeneralPolicy.from_checkpoint(path) for path in sys.argv[1:]}
    presets = _rows("bench_general_presets.csv")
    for path, policy in policies.items():
        optimal, beats, misses = 0, 0, []
        for name, scenario in PRESETS.items():
            row, g = presets[name], run_episode(Model(scenario), policy)[0]
            if name.startswith(("paper-1", "paper-2")):
                ok = g <= float(row["lower_bound"]) * (1 + TIE)
                optimal += ok
                misses += [] if ok else [f"{name} {g:.6g} vs {float(row['lower_bound']):.6g}"]
            else:
                distance, random = float(row["distance"]), float(row["random"])
                ok = g < min(distance, random) * (1 - TIE)
                beats += ok
                misses += [] if ok else [f"{name} {g:.6g} vs distance {distance:.6g}, random {random:.6g}"]
        print(
            f"{path}: scenarios 1-2 optimal on {optimal} of 7, 3-5 beats distance and random on {beats} of 26"
        )
        print(f"  misses: {', '.join(misses) or 'none'}")
    shipped, longer = _rows("bench_general_held_out.csv"), _rows("bench_general_held_out_ref10s.csv")
    names = [n for n in shipped if shipped[n]["set"] == "held-out"]
    models = [Model(generate_scenario(int(n.split("-")[1]))) for n in names]
    g = {"shipped": np.array([float(shipped[n]["general"]) for n in names])}
    g |= {path: np.array([run_episode(m, p)[0] for m in models]) for path, p in policies.items()}
    known = [min(float(shipped[n]["best_known"]), float(longer[n]["best_known"])) for n in names]
    reference = np.minimum(np.array(known), np.min(np.stack(list(g.values())), axis=0))
    for who, values in g.items():
        gaps = 100 * (values / reference - 1)
        print(
            f"held-out {len(names)}: {who} mean gap {gaps.mean():.2f}%, median {np.median(gaps):.2f}%, "
            f"max {gaps.max():.0f}%"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
