"""What a rerun recording costs an episode: a 100-slot paper-4-tau100 episode with and without one.

Run: `.venv/bin/python benchmarks/bench_recorder.py [--repeats N]`. Prints the median wall time and
process CPU time (all threads, rerun's writer included) of the episode alone and of the episode
logged to an `.rrd` file (file closed, footer written), the cost per slot and the file size.
"""

from __future__ import annotations

import argparse
import random
import statistics
import tempfile
import time
from pathlib import Path

from planner.recording.recorder import Recorder
from twin.model import Model
from twin.scenario import load_scenario


def episode(model: Model, seed: int, recorder: Recorder | None) -> float:
    """One random-walk episode over all tau slots, logged slot by slot when `recorder` is given."""
    rng = random.Random(seed)
    state, sum_aoi = model.initial_state(), 0.0
    while not model.done(state):
        action = rng.choice(model.feasible_actions(state))
        nxt, cost = model.step(state, action)
        sum_aoi += cost
        if recorder is not None:
            recorder.log_slot(
                state,
                action,
                cost,
                sum_aoi,
                mission_time_s=20.0 * state.slot,
                vehicle_enu_m=(100.0 * state.cell[0], 100.0 * state.cell[1], 100.0),
                vehicle_battery_pct=100.0 - state.slot / 2,
            )
        state = nxt
    if recorder is not None:
        recorder.log_final(state, sum_aoi)
    return sum_aoi


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20, help="episodes timed per variant")
    args = parser.parse_args(argv)
    model = Model(load_scenario("paper-4-tau100"))
    timings: dict[str, list[tuple[float, float]]] = {"plain": [], "recorded": []}
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "episode.rrd"
        for k in range(args.repeats):
            wall, cpu = time.perf_counter(), time.process_time()
            episode(model, k, None)
            timings["plain"].append((time.perf_counter() - wall, time.process_time() - cpu))
            wall, cpu = time.perf_counter(), time.process_time()
            with Recorder(model, path=path, policy="random") as recorder:
                episode(model, k, recorder)
            timings["recorded"].append((time.perf_counter() - wall, time.process_time() - cpu))
        size = path.stat().st_size
    (plain_wall, plain_cpu), (rec_wall, rec_cpu) = (
        [statistics.median(t[i] for t in timings[key]) for i in (0, 1)] for key in ("plain", "recorded")
    )
    print(f"paper-4-tau100, {model.tau} slots, {args.repeats} episodes each, medians (wall / CPU)")
    print(f"  twin only:          {plain_wall * 1e3:8.2f} ms / {plain_cpu * 1e3:8.2f} ms")
    print(f"  twin + .rrd file:   {rec_wall * 1e3:8.2f} ms / {rec_cpu * 1e3:8.2f} ms")
    print(
        f"  recording per slot: {(rec_wall - plain_wall) / model.tau * 1e6:8.1f} us / "
        f"{(rec_cpu - plain_cpu) / model.tau * 1e6:8.1f} us"
    )
    print(f"  file size:          {size / 1024:8.1f} KiB")


if __name__ == "__main__":
    main()
