"""Mission transfer time on loopback: 100 items to and from MAVSDK's mission_raw_server, clean and lossy.

Run: .venv/bin/python benchmarks/bench_mission.py [--trials N] [--items N] [--loss P]
MAVSDK (libcmavsdk) plays the vehicle on 127.0.0.1; the lossy runs go through `mission.relay`,
dropping each packet each way with probability P. The client uses its default timeouts (250 ms
per item, 1.5 s for an acknowledgement, 5 retries). Each trial uploads, then downloads the
mission back; prints one line per transfer and condition.
"""

from __future__ import annotations

import argparse
import socket
import statistics
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe  # noqa: E402
from mavsdk.plugins.mission_raw_server import MissionRawServer, MissionRawServerResult  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from mission.items import MissionItem, build_mission  # noqa: E402
from mission.protocol import MissionError, download_mission, upload_mission  # noqa: E402
from mission.relay import LossyRelay  # noqa: E402

VEHICLE = (1, 1)
ARRIVAL_TIMEOUT_S = 10.0


def mission_of(item_count: int) -> list[MissionItem]:
    """A `build_mission` mission of `item_count` items (even, at least 4): a walk along the rows."""
    slots = (item_count - 2) // 2
    route = [(n % 11, n // 11) for n in range(slots + 1)]
    schedule = [1 + n % 3 for n in range(slots - 1)] + [0]
    return build_mission(route, schedule, 100.0, 100.0)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def as_record(item) -> MissionItem:
    """A MAVSDK mission_raw_server item as a MissionItem."""
    return MissionItem(
        seq=item.seq,
        frame=item.frame,
        command=item.command,
        current=item.current,
        autocontinue=item.autocontinue,
        param1=item.param1,
        param2=item.param2,
        param3=item.param3,
        param4=item.param4,
        x=item.x,
        y=item.y,
        z=item.z,
    )


def trial(items: list[MissionItem], loss: float, seed: int) -> dict[str, tuple[float | None, str]]:
    """{"upload": ..., "download": ...}: seconds for each transfer with a fresh MAVSDK vehicle
    (None when it failed) and what happened."""
    port = free_udp_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    relay = None
    conn = None
    outcome: dict[str, tuple[float | None, str]] = {}
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        server = MissionRawServer(sdk.server_component())
        arrived = threading.Event()
        received: list[list[MissionItem]] = []

        def on_incoming(result, plan, _user_data):
            if result == MissionRawServerResult.SUCCESS:  # a timed-out transfer reports its part too
                received.append([as_record(item) for item in plan.mission_items])
                arrived.set()

        server.subscribe_incoming_mission(on_incoming)
        target_port = port
        if loss > 0:
            relay = LossyRelay(port, loss=loss, seed=seed)
            target_port = relay.port
        conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{target_port}", source_system=255, source_component=190
        )
        start_s = time.perf_counter()
        try:
            upload_mission(conn, items, *VEHICLE)
        except MissionError as error:
            outcome["upload"] = (None, str(error))
            return outcome
        elapsed_s = time.perf_counter() - start_s
        if not arrived.wait(ARRIVAL_TIMEOUT_S):
            outcome["upload"] = (None, "MAVSDK reported no incoming mission")
            return outcome
        outcome["upload"] = (elapsed_s, "ok") if received[-1] == items else (None, "mission arrived altered")
        start_s = time.perf_counter()
        try:
            back = download_mission(conn, *VEHICLE)
        except MissionError as error:
            outcome["download"] = (None, str(error))
            return outcome
        elapsed_s = time.perf_counter() - start_s
        outcome["download"] = (elapsed_s, "ok") if back == items else (None, "mission came back altered")
        return outcome
    finally:
        if conn is not None:
            conn.close()
        if relay is not None:
            relay.close()
        sdk.destroy()


def report(label: str, outcomes: list[tuple[float | None, str]]) -> None:
    times_s = [t for t, _ in outcomes if t is not None]
    failures = [why for t, why in outcomes if t is None]
    figures = (
        f"median {statistics.median(times_s) * 1000:9.1f} ms, min {min(times_s) * 1000:9.1f} ms, "
        f"max {max(times_s) * 1000:9.1f} ms, "
        if times_s
        else ""
    )
    print(f"{label:>32}: {figures}{len(failures)} of {len(outcomes)} failed")
    for why in sorted(set(failures)):
        print(f"{'':>34}failure: {why}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=5, help="trials per condition")
    parser.add_argument("--items", type=int, default=100, help="mission items per transfer")
    parser.add_argument("--loss", type=float, default=0.2, help="packet loss each way for the lossy runs")
    args = parser.parse_args(argv)
    log_subscribe(lambda level, message, file, line: True)  # keep MAVSDK's log lines out of the figures
    items = mission_of(args.items)
    print(f"{len(items)} items, MAVSDK mission_raw_server on 127.0.0.1, {args.trials} trials each")
    for loss in (0.0, args.loss):
        outcomes = [trial(items, loss, seed) for seed in range(args.trials)]
        condition = "clean" if loss == 0 else f"{loss:.0%} loss each way"
        for transfer in ("upload", "download"):
            done = [o[transfer] for o in outcomes if transfer in o]
            if done:
                report(f"{transfer}, {condition}", done)
    return 0


if __name__ == "__main__":
    sys.exit(main())
