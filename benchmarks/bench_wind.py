"""Flights in wind: guided (the policy acts on the reported state each slot) against mission
(the whole plan uploaded and flown open loop in AUTO), on the embedded vehicle.

    python benchmarks/bench_wind.py [--scenarios paper-2 paper-4-tau100] [--winds 0 6 12]
                                    [--from-deg 90] [--speedup 100]

Each flight is `planner fly SCENARIO --twin --policy dqn --mode MODE --wind SPEED,FROM_DEG --json`
(the shipped DQN), in its own process, on the default slot clock. Prints one markdown table row per
flight: flown G, the twin's prediction, late slots, the weighted mean AoI in seconds (G x the slot
length over tau), and the mission time in the vehicle's seconds.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time


def flight(scenario: str, mode: str, wind_m_s: float, from_deg: float, speedup: float) -> dict:
    command = [
        sys.executable,
        "-m",
        "planner.cli",
        "fly",
        scenario,
        "--twin",
        "--policy",
        "dqn",
        "--mode",
        mode,
    ]
    command += ["--wind", f"{wind_m_s:g},{from_deg:g}", "--speedup", f"{speedup:g}", "--json"]
    started = time.monotonic()
    result = subprocess.run(command, capture_output=True, text=True, timeout=900)
    wall_s = time.monotonic() - started
    if result.returncode != 0:
        last = result.stderr.strip().splitlines()[-1:] or ["?"]
        return {"error": f"exit {result.returncode}: {last[0]}", "wall_s": wall_s}
    return {**json.loads(result.stdout), "wall_s": wall_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["paper-2", "paper-4-tau100"])
    parser.add_argument("--winds", nargs="+", type=float, default=[0.0, 6.0, 12.0], metavar="M_S")
    parser.add_argument(
        "--from-deg", type=float, default=90.0, help="where the wind blows from (default 90: east)"
    )
    parser.add_argument("--speedup", type=float, default=100.0)
    args = parser.parse_args()
    print(f"wind from {args.from_deg:g} deg, no turbulence; the embedded vehicle at {args.speedup:g}x")
    print()
    print(
        "| scenario | wind (m/s) | mode | flown G | predicted G | late slots | weighted mean AoI (s) "
        "| mission time (s) | wall (s) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for scenario in args.scenarios:
        for wind_m_s in args.winds:
            for mode in ("guided", "mission"):
                row = flight(scenario, mode, wind_m_s, args.from_deg, args.speedup)
                if "error" in row:
                    cells = [row["error"], "", "", "", ""]
                else:
                    late = row["late_slots"]
                    cells = [
                        f"{row['sum_aoi']:g}",
                        f"{row['predicted_sum_aoi']:g}",
                        f"{len(late)}"
                        + (
                            f" ({', '.join(map(str, late[:6]))}{' ...' if len(late) > 6 else ''})"
                            if late
                            else ""
                        ),
                        f"{row['weighted_mean_aoi_s']:.1f}",
                        f"{row['mission_seconds']:.1f}",
                    ]
                print(
                    f"| {scenario} | {wind_m_s:g} | {mode} | "
                    + " | ".join(cells)
                    + f" | {row['wall_s']:.1f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
