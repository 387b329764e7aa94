"""The general planner's training labels as the best plan known for each scenario.

`planner train --general` labels each generated scenario with one expert (the fixed-budget tours
and local search, or `solve_auto` within `--expert-seconds`). This script writes a run folder's
`labels.jsonl` from several such label files and, optionally, the general beam of a trained model
(expert iteration: the learner's own search, where it beats the experts, is what it learns next):
per seed the plan of least G among them, replayed in the twin (G recomputed, never trusted from the
file), all on the training scenarios (`TRAIN_SETTINGS`). `planner train --general --out DIR` then
trains on it (the labelled seeds are not labelled again).

    python benchmarks/relabel_general.py --out runs/general-v3 \\
        --from runs/auto4/part0.jsonl runs/auto4/part1.jsonl runs/general-v2/labels.jsonl \\
        --beam-model planner/models/general.pt --scenarios 400

It prints which source won how many scenarios and by how much.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner.learning.general import load_general  # noqa: E402
from planner.learning.general_beam import general_beam, polished  # noqa: E402
from planner.learning.general_labels import best_labels, read_label_rows  # noqa: E402
from planner.learning.general_numpy import NumpyGeneralNetwork  # noqa: E402
from planner.learning.general_train import TRAIN_SEED_BASE, TRAIN_SETTINGS, VALIDATION_SEED_BASE  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, metavar="DIR", help="run folder: DIR/labels.jsonl is written")
    parser.add_argument("--from", dest="sources", nargs="+", required=True, metavar="FILE")
    parser.add_argument("--beam-model", default=None, metavar="PATH", help="a general checkpoint")
    parser.add_argument("--beam", type=int, default=16, metavar="WIDTH")
    parser.add_argument(
        "--polish", type=int, default=0, metavar="STATES", help="the beam's plan after this much local search"
    )
    parser.add_argument("--scenarios", type=int, default=200)
    parser.add_argument("--validation", type=int, default=32)
    args = parser.parse_args()
    seeds = [*range(TRAIN_SEED_BASE, TRAIN_SEED_BASE + args.scenarios)]
    seeds += [*range(VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + args.validation)]
    planners = {}
    if args.beam_model:
        forward = NumpyGeneralNetwork(load_general(args.beam_model)[0])
        if args.polish:
            planners[f"general beam {args.beam} + {args.polish} states"] = lambda model: (
                polished(model, general_beam(forward, model, args.beam), args.polish).actions
            )
        else:
            planners[f"general beam {args.beam}"] = lambda model: (
                general_beam(forward, model, args.beam).actions
            )
    sources = [read_label_rows(Path(source)) for source in args.sources]
    started = time.perf_counter()
    try:
        rows = best_labels(sources, seeds, TRAIN_SETTINGS, planners)
    except KeyError as exc:
        print(
            f"{exc.args[0]}: label it first (planner train --general, or --from another file)",
            file=sys.stderr,
        )
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "labels.jsonl", "w") as handle:
        for row in rows:
            handle.write(json.dumps(row) + "\n")
    wins: dict[str, int] = {}
    for row in rows:
        wins[row["expert"]] = wins.get(row["expert"], 0) + 1
    print(
        f"{out / 'labels.jsonl'}: {len(rows)} scenarios ({time.perf_counter() - started:.0f} s); "
        f"best plan from: {wins}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
