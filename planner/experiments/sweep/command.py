"""`planner sweep` from parsed arguments."""

from __future__ import annotations

import sys
from pathlib import Path

from planner.experiments.sweep.report import report
from planner.experiments.sweep.runners import default_workers, run_sweep
from planner.experiments.sweep.spec import SWEEPS_DIR, SweepError, SweepInterrupted, load_spec
from planner.experiments.sweep.store import read_results


def cmd_sweep(args) -> int:
    """`planner sweep` from parsed arguments: 0 when every trial is done, 1 naming the failed
    ones, 130 after Ctrl-C."""
    if args.report is not None:
        print(report(args.report), end="")
        return 0
    if args.spec is None:
        raise SweepError("a sweep spec is needed: planner sweep SPEC.yaml (or --report DIR)")
    if args.ray is not None and args.workers is not None:
        raise SweepError("--workers sizes the local pool; with --ray the cluster's CPUs decide")
    spec = load_spec(args.spec)
    out = Path(args.out) if args.out is not None else SWEEPS_DIR / spec.name
    try:
        workers = args.workers if args.workers is not None else default_workers()
        result = run_sweep(
            spec, out, workers=workers, ray_address=args.ray, resume=args.resume, progress=True
        )
    except SweepInterrupted as exc:
        print(f"planner: {exc}", file=sys.stderr)
        return 130
    print(
        f"{result.db}: {result.done} trials done, {result.failed} failed, {result.skipped} "
        f"stored before, in {result.seconds:.1f} s; `planner sweep --report {out}` prints the "
        "table"
    )
    if result.failed:
        for row in read_results(out):
            if row["status"] != "done":
                print(
                    f"planner: trial {row['key']} ({row['scenario']}, seed {row['seed']}) "
                    f"failed: {row['error']}",
                    file=sys.stderr,
                )
        return 1
    return 0
