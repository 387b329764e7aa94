"""`planner fly` meets ArduCopter's failsafes (a low battery, the GCS heartbeat lost, a fence
breach), over real UDP between processes: `planner sitl` with the failsafe's parameters in one
process, the planner in another.

The vehicle switches mode by itself (issue 12's failsafes in `twin/vehicle/failsafe.py`); the
planner's watchdog (`planner/flight/watchdog.py`) stops commanding, exits 1 with a last line that
says which failsafe, and the recording keeps every slot flown. The vehicle-side behaviour of each
failsafe (mode and text) is pinned in tests/test_failsafe.py.
"""

from __future__ import annotations

import os
import subprocess

import pytest
from test_fly import PLANNER, start_sitl, stop
from test_fly_faults import heartbeat_of, last_line, progress_slots
from test_recorder import events, scalars

from mission.relay import LossyRelay
from twin.vehicle import MODE_NUMBERS

pytestmark = pytest.mark.slow  # every test here flies between processes
SPEEDUP = "20"


def fly_through(port: int, rrd, stderr_hook=None) -> tuple[int, str, str]:
    """The planner flying paper-2's optimum against the vehicle at `port`, recorded to `rrd`."""
    flight = subprocess.Popen(
        PLANNER
        + ["fly", "paper-2", "--twin", "--policy", "exact", "--speedup", SPEEDUP, "--rrd", str(rrd)]
        + ["--connect", f"udpout:127.0.0.1:{port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    if stderr_hook is not None:
        for line in flight.stdout:
            if stderr_hook(line):
                break
    out, err = flight.communicate(timeout=180)
    return flight.returncode, out, err


def assert_recorded(rrd, flown: list[int], slot: int, mode: str) -> None:
    assert [t for t, _ in scalars(rrd, "aoi/node_1")] == flown  # every slot flown is in the recording
    assert any(f"flight stopped: slot {slot}: the vehicle switched to {mode}" in e for _, e in events(rrd))


def fly_against_sitl(rrd, *sitl_args: str) -> tuple[subprocess.CompletedProcess, object]:
    """The planner against `planner sitl SITL_ARGS`; its result and the vehicle's heartbeat after."""
    proc, url = start_sitl("udp:127.0.0.1:0", *sitl_args, speedup=SPEEDUP)
    try:
        code, out, err = fly_through(int(url.rsplit(":", 1)[1]), rrd)
        after = heartbeat_of(url)
    finally:
        stop(proc)
    return subprocess.CompletedProcess([], code, out, err), after


def assert_stopped_by_the_vehicle(result, after, rrd, mode: str) -> str:
    """Exit 1 naming the slot and `mode`, the vehicle left in it, every slot flown recorded; the
    last line."""
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    line = last_line(result)
    slot = int(line.split("slot ")[1].split(":")[0])
    assert line.startswith(f"planner: flight failed: slot {slot}: the vehicle switched to {mode}")
    assert after.custom_mode == MODE_NUMBERS[mode]  # the planner never took the vehicle back
    flown = progress_slots(result)
    assert flown == list(range(1, slot))
    assert_recorded(rrd, flown, slot, mode)
    return line


@pytest.mark.parametrize("action, mode", [(2, "RTL"), (1, "LAND")])
def test_a_low_battery_failsafe_stops_the_planner_which_says_so(action, mode, tmp_path):
    # 300 mAh of 5000 are used by slot 2 of paper-2 (a 100 m climb, then 100 m legs)
    rrd = tmp_path / "flight.rrd"
    sitl = ("--param", "BATT_LOW_MAH=4700", "--param", f"BATT_FS_LOW_ACT={action}")
    result, after = fly_against_sitl(rrd, *sitl)
    line = assert_stopped_by_the_vehicle(result, after, rrd, mode)
    assert '"Battery Failsafe"' in line and "Battery 1 is low" in line


def test_a_gcs_failsafe_during_a_link_drop_stops_the_planner_which_names_the_silence(tmp_path):
    # FS_GCS_TIMEOUT 5 simulated s (the vehicle waits at least 2.5 wall s); the link is down 5 wall s
    proc, url = start_sitl(
        "udp:127.0.0.1:0", "--param", "FS_GCS_ENABLE=1", "--param", "FS_GCS_TIMEOUT=5", speedup=SPEEDUP
    )
    rrd = tmp_path / "flight.rrd"
    try:
        with LossyRelay(int(url.rsplit(":", 1)[1]), loss=0.0, seed=1) as relay:

            def drop_at_slot_4(line: str) -> bool:
                if line.startswith("slot   4/"):
                    relay.blackout(5.0)
                    return True
                return False

            code, out, err = fly_through(relay.port, rrd, drop_at_slot_4)
        after = heartbeat_of(url)
    finally:
        stop(proc)
    assert code == 1, err
    assert "Traceback" not in err
    line = err.strip().splitlines()[-1]
    slot = int(line.split("slot ")[1].split(":")[0])
    assert line.startswith(f"planner: flight failed: slot {slot}: the vehicle switched to RTL")
    assert "without a link (ArduCopter's GCS failsafe" in line
    assert after.custom_mode == MODE_NUMBERS["RTL"]
    assert slot >= 5
    assert_recorded(rrd, list(range(1, slot)), slot, "RTL")


@pytest.mark.parametrize("action, mode", [(1, "RTL"), (2, "LAND")])
def test_a_fence_breach_stops_the_planner_which_says_so(action, mode, tmp_path):
    # a 25 m/s gust from the east in slot 2, beyond the airframe's 15 m/s, blows the vehicle out of
    # the planner's own fence (the grid plus 20 m): a real breach, not a reported one
    rrd = tmp_path / "flight.rrd"
    result, after = fly_against_sitl(rrd, "--fault", "gust:25,90@60", "--param", f"FENCE_ACTION={action}")
    line = assert_stopped_by_the_vehicle(result, after, rrd, mode)
    assert '"Polygon fence breached"' in line
