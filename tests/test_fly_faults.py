"""`planner fly` against a misbehaving vehicle: faults injected into the embedded vehicle, over real UDP.

The planner always runs in its own process; the vehicle is `planner sitl --fault` in another one,
or an `EmbeddedVehicle(faults=...)` in the test's process where the test reads the vehicle's true
state (where it was when the fault fired, where it ended). Faults fire at a simulated time after
take-off: with paper-2 (a 100 m climb, then 100 m legs at 10 m/s) 60 s falls in slot 2.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import time
from contextlib import contextmanager

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_fly import OPTIMAL_ROUTE, PLANNER, SPEEDUP, start_sitl, stop
from test_recorder import events, scalars
from test_vehicle import Ground

from planner.flight import watchdog
from twin.vehicle import CMAC_ORIGIN, MODE_NUMBERS, EmbeddedVehicle, parse_fault

FAULT_AT_S = 60.0
CELL_M = 100.0  # paper-2's cell size


def fly(url: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    port = url.rsplit(":", 1)[1]
    return subprocess.run(
        PLANNER
        + ["fly", "paper-2", "--twin", "--policy", "exact", "--speedup", SPEEDUP]
        + ["--connect", f"udpout:127.0.0.1:{port}", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def vehicle_with(spec: str) -> EmbeddedVehicle:
    return EmbeddedVehicle("udp:127.0.0.1:0", speedup=float(SPEEDUP), faults=[parse_fault(spec)])


def last_line(result: subprocess.CompletedProcess) -> str:
    return result.stderr.strip().splitlines()[-1]


def progress_slots(result: subprocess.CompletedProcess) -> list[int]:
    """The slots the planner reported as flown (its "slot  n/16" lines)."""
    return [
        int(line.split()[1].split("/")[0]) for line in result.stdout.splitlines() if line.startswith("slot ")
    ]


def heartbeat_of(url: str):
    """A raw ground station's look at the vehicle after the planner has gone."""
    ground = Ground(url)
    try:
        return ground.expect("HEARTBEAT", timeout_s=5.0)
    finally:
        ground.close()


def ground_distance_m(a, b) -> float:
    a_e, a_n, _ = pymap3d.geodetic2enu(a.lat_deg, a.lon_deg, CMAC_ORIGIN[2], *CMAC_ORIGIN)
    b_e, b_n, _ = pymap3d.geodetic2enu(b.lat_deg, b.lon_deg, CMAC_ORIGIN[2], *CMAC_ORIGIN)
    return math.hypot(a_e - b_e, a_n - b_n)


@pytest.mark.slow
@pytest.mark.parametrize("mode, text", [("LOITER", None), ("STABILIZE", None), ("RTL", "Battery Failsafe")])
def test_a_pilot_takeover_stops_the_planner_which_never_switches_back(mode, text, tmp_path):
    extra = ["--fault", f"mode:{mode}@{FAULT_AT_S:g}"] + (["--fault-text", text] if text else [])
    proc, url = start_sitl("udp:127.0.0.1:0", *extra)
    rrd = tmp_path / "flight.rrd"
    record = mode == "LOITER"  # one recording is enough: it costs seconds
    try:
        result = fly(url, *(["--rrd", str(rrd)] if record else []))
        after = heartbeat_of(url)  # the planner has exited: is the vehicle still where the pilot put it?
    finally:
        stop(proc)
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    line = last_line(result)
    slot = int(line.split("slot ")[1].split(":")[0])
    assert line.startswith(f"planner: flight failed: slot {slot}: the vehicle switched to {mode}")
    assert "not by the planner" in line
    if text:
        assert f'after the vehicle said "{text}"' in line
    assert "telling the vehicle to land" not in result.stdout
    assert after.custom_mode == MODE_NUMBERS[mode]
    flown = progress_slots(result)
    assert flown == list(range(1, slot))
    if not record:
        return
    assert [t for t, _ in scalars(rrd, "aoi/node_1")] == flown  # every slot flown is recorded
    assert any(f"flight stopped: slot {slot}: the vehicle switched to {mode}" in e for _, e in events(rrd))


@pytest.mark.slow
def test_a_takeover_during_a_mission_mode_flight_leaves_the_vehicle_to_the_pilot():
    with vehicle_with(f"mode:LOITER@{FAULT_AT_S:g}") as vehicle:
        result = fly(vehicle.url, "--mode", "mission")
        assert vehicle.snapshot().mode == "LOITER"
    assert result.returncode == 1, result.stderr
    assert "the vehicle switched to LOITER, not by the planner (which flew it in AUTO)" in last_line(result)
    assert "Traceback" not in result.stderr


@pytest.mark.slow
@pytest.mark.parametrize(
    "spec, says",
    [
        ("position-nan", "the vehicle reports no valid position (lat 2147483647, lon 2147483647"),
        ("position-jump:5000", "the reported position jumped 5.0 km"),
        ("position-freeze", "the reported position froze: unchanged for 2."),
    ],
)
def test_bad_telemetry_in_flight_holds_then_lands_without_flying_on_it(spec, says):
    with vehicle_with(f"{spec}@{FAULT_AT_S:g}") as vehicle:
        result = fly(vehicle.url)
        deadline = time.monotonic() + 30
        while not vehicle.snapshot().landed and time.monotonic() < deadline:
            time.sleep(0.05)
        end = vehicle.snapshot()
        (_, _, at_fault), *_ = vehicle.faults_fired
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    line = last_line(result)
    assert says in line, line
    slot = int(line.split("slot ")[1].split(":")[0])
    assert progress_slots(result) == list(range(1, slot))  # the twin never stepped on a bad report
    assert "holding in BRAKE for 10 s, then landing" in result.stdout
    assert "-- Stopping: telling the vehicle to land" in result.stdout
    assert end.mode == "LAND" and end.landed
    # braked and landed within the leg it was on (100 m cells): no reposition after the fault
    assert ground_distance_m(end.position, at_fault) < CELL_M


@pytest.mark.slow
def test_a_reboot_in_flight_is_reported_and_the_planner_commands_nothing_more():
    proc, url = start_sitl("udp:127.0.0.1:0", "--fault", f"reboot@{FAULT_AT_S:g}")
    try:
        result = fly(url)
        after = heartbeat_of(url)
    finally:
        stop(proc)
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert "no heartbeat for 3." in result.stdout and "the heartbeat is back after" in result.stdout
    line = last_line(result)
    assert "the vehicle rebooted (its boot time went from" in line and "it is disarmed" in line
    assert "telling the vehicle to land" not in result.stdout
    assert after.custom_mode == MODE_NUMBERS["STABILIZE"]
    assert not after.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.mark.slow
@pytest.mark.parametrize("spec, now", [("mission-clear", "no mission"), ("mission-replace", "2 items")])
def test_a_mission_changed_by_another_ground_station_stops_the_planner(spec, now):
    with vehicle_with(f"{spec}@{FAULT_AT_S:g}") as vehicle:
        result = fly(vehicle.url, "--mode", "mission")
        end = vehicle.snapshot()
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    line = last_line(result)
    assert f"the vehicle's mission changed under the planner: {now}, not the 20 uploaded" in line, line
    assert "telling the vehicle to land" not in result.stdout
    assert end.mode == "AUTO"  # the other ground station's mission goes on: the planner did not interfere
    assert end.mission_count == (1 if spec == "mission-clear" else 3)


@pytest.mark.slow
def test_a_radio_drop_is_waited_out_and_the_flight_goes_on_to_the_optimum():
    with vehicle_with(f"link-drop:4@{FAULT_AT_S:g}") as vehicle:
        result = fly(vehicle.url, "--json")
        assert len(vehicle.faults_fired) == 1
    assert result.returncode == 0, result.stderr
    assert "no heartbeat for 3." in result.stderr and "the heartbeat is back after" in result.stderr
    summary = json.loads(result.stdout)
    assert (summary["sum_aoi"], summary["route"]) == (82, OPTIMAL_ROUTE)


class SilentLink:
    """A GroundLink whose vehicle has gone: the inbox never yields anything."""

    target_system = 1

    @contextmanager
    def inbox(self, msg_types):
        class Empty:
            def get(self, timeout_s):
                time.sleep(min(timeout_s, 0.01))

        yield Empty()

    def telemetry(self):
        return None


def test_a_link_that_never_comes_back_is_lost_after_the_wait(monkeypatch):
    monkeypatch.setattr(watchdog, "LINK_LOST_WALL_S", 0.05)
    monkeypatch.setattr(watchdog, "LINK_BACK_WALL_S", 0.3)
    notes = []
    with watchdog.Watchdog(SilentLink(), note=notes.append) as dog:
        dog.slot = 7
        time.sleep(0.1)
        with pytest.raises(watchdog.VehicleFault) as fault:
            dog.check()
    assert (fault.value.kind, fault.value.slot, fault.value.hands_off) == ("link-lost", 7, True)
    assert re.fullmatch(
        r"slot 7: no heartbeat from the vehicle for \d+ s: the link is lost", str(fault.value)
    )
    assert len(notes) == 1 and re.search(
        r"slot 7: no heartbeat for [\d.]+ s: the planner sends nothing", notes[0]
    )


def _position(ms: int, lat: int, lon: int, vx: int = 0) -> mavlink.MAVLink_global_position_int_message:
    return mavlink.MAVLink_global_position_int_message(ms, lat, lon, 100_000, 100_000, vx, 0, 0, 0)


def test_a_report_frozen_in_a_hover_is_a_freeze_once_the_vehicle_is_sent_away():
    # the race a loaded machine hit: the fault froze a report at zero velocity (the vehicle
    # hovering), so "it says it moves" never held and the slot ran out in the twin instead
    dog = watchdog.Watchdog(link=None)  # type: ignore[arg-type]  # position() reads no link
    lat, lon = -353_632_610, 1_491_652_300
    for ms in range(0, 5_000, 100):  # hovering at the cell it was sent to: identical reports are fine
        dog.sent_to = (lat, lon)
        dog.position(_position(ms, lat, lon))
    dog.sent_to = (lat + 9_000, lon)  # the next cell, 100 m north
    with pytest.raises(watchdog.VehicleFault, match="froze: unchanged for 2.0 s 100 m from the cell"):
        for ms in range(5_000, 10_000, 100):
            dog.position(_position(ms, lat, lon))
    moving = watchdog.Watchdog(link=None)  # type: ignore[arg-type]
    moving.sent_to = (lat + 9_000, lon)
    for step, ms in enumerate(range(0, 5_000, 100)):  # a vehicle on its way reports new positions
        moving.position(_position(ms, lat + 18 * step, lon, vx=1000))
