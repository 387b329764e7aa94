"""Flight benchmarks: per-slot decision latency, and the wall time of a whole flight with and without
a recording.

    python benchmarks/bench_fly.py [--scenario paper-4-tau100] [--speedup 100] [--policy distance]

Prints, for the policy: decision plus MAVLink command encoding latency per slot (median, p99),
then the wall time of the flight against the embedded vehicle (guided mode) without and with
`--rrd`. The 100-item mission upload figures are in benchmarks/bench_mission.py.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.control import GroundLink
from mission.geo import cell_to_geodetic, to_e7
from planner.cli.commands import make_cli_policy
from planner.flight.fly import FlightOptions, fly
from planner.flight.plan import grid_origin
from planner.recording.recorder import Recorder
from twin.model import Model
from twin.scenario import load_scenario
from twin.vehicle import EmbeddedVehicle


def decision_latency_us(model: Model, policy, episodes: int = 20) -> list[float]:
    """Per slot: the policy's decision and the encoding of the reposition and schedule commands."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    origin = grid_origin(model.scenario)
    samples = []
    for episode in range(episodes):
        policy.reset(model, episode)
        state = model.initial_state()
        while not model.done(state):
            started = time.perf_counter()
            action = policy.act(state)
            move, node = model.decode_action(action)
            cell = model.cell_of(model.next_cell[model.cell_index(state.cell), move])
            lat, lon = cell_to_geodetic(cell, model.scenario.cell_size_m, origin)
            mavlink.MAVLink_command_int_message(
                1,
                1,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                mavlink.MAV_CMD_DO_REPOSITION,
                0,
                0,
                -1,
                mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE,
                0,
                0,
                to_e7(lat),
                to_e7(lon),
                model.scenario.height_m,
            ).pack(mav)
            if node:
                mavlink.MAVLink_command_long_message(
                    1, 1, mavlink.MAV_CMD_USER_1, 0, node, state.slot, 0, 0, 0, 0, 0
                ).pack(mav)
            samples.append((time.perf_counter() - started) * 1e6)
            state, _ = model.step(state, action)
    return samples


def flight_wall_s(model: Model, policy, speedup: float, rrd: Path | None) -> tuple[float, float]:
    started = time.perf_counter()
    with (
        EmbeddedVehicle("udp:127.0.0.1:0", speedup=speedup) as vehicle,
        GroundLink.connect(f"udpout:127.0.0.1:{vehicle.port}", timeout_s=10) as link,
    ):
        recorder = Recorder(model, path=rrd, kind="flight", policy=policy.name) if rrd else None
        summary = fly(
            model, policy, link, FlightOptions(speedup_hint=speedup), recorder=recorder, log=lambda line: None
        )
        if recorder:
            recorder.close()
    return time.perf_counter() - started, summary.sum_aoi


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-4-tau100")
    parser.add_argument("--speedup", type=float, default=100.0)
    parser.add_argument("--policy", default="distance")
    args = parser.parse_args()
    model = Model(load_scenario(args.scenario))
    policy = make_cli_policy(args.policy, model)

    samples = sorted(decision_latency_us(model, policy))
    p99 = samples[min(len(samples) - 1, int(0.99 * len(samples)))]
    print(
        f"{args.scenario}, policy {policy.name}: decision + command encoding per slot: "
        f"median {statistics.median(samples):.0f} us, p99 {p99:.0f} us over {len(samples)} slots"
    )

    wall, g = flight_wall_s(model, policy, args.speedup, None)
    print(f"flight at speed-up {args.speedup:g}x, no recording: {wall:.1f} s wall, G = {g:.6g}")
    with tempfile.TemporaryDirectory() as tmp:
        rrd = Path(tmp) / "flight.rrd"
        wall_rrd, g_rrd = flight_wall_s(model, policy, args.speedup, rrd)
        size_kib = rrd.stat().st_size / 1024
    print(
        f"flight at speed-up {args.speedup:g}x, with --rrd: {wall_rrd:.1f} s wall, G = {g_rrd:.6g}, "
        f"recording {size_kib:.0f} KiB (+{wall_rrd - wall:.2f} s)"
    )


if __name__ == "__main__":
    main()
