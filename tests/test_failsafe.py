"""Failsafes over real MAVLink between processes: `planner sitl` in its own process, the ground
station (a raw pymavlink socket, or the planner's GroundLink) in the test's.

Each failsafe switches the vehicle to the mode its parameter asks for, after ArduCopter's
STATUSTEXT saying why; the planner flies through a link drop shorter than the GCS failsafe's
timeout and finishes the episode with the same G.
"""

from __future__ import annotations

import json
import subprocess
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_fly import PLANNER, start_sitl, stop
from test_vehicle import GUIDED, MODE_NUMBERS, Ground, lat_lon_e7

from mission.control import GroundLink
from mission.fence import grid_fence
from mission.geo import GeoOrigin
from mission.protocol import download_mission, upload_mission
from mission.relay import LossyRelay

RTL, LAND = MODE_NUMBERS["RTL"], MODE_NUMBERS["LAND"]
SPEEDUP = "10"
FENCE = mavlink.MAV_MISSION_TYPE_FENCE


@pytest.fixture
def sitl(request):
    """`planner sitl` with the `--param`s the test is parametrized with; yields its URL."""
    proc, url = start_sitl("udp:127.0.0.1:0", *request.param, speedup=SPEEDUP)
    try:
        yield url
    finally:
        stop(proc)


def heartbeating(ground: Ground, until, timeout_s: float = 20.0) -> None:
    """Keep the ground station's 1 Hz heartbeat going until `until()` (checked as messages come)."""
    deadline, beat = time.monotonic() + timeout_s, 0.0
    while time.monotonic() < deadline:
        if time.monotonic() - beat >= 1.0:
            ground.heartbeat()
            beat = time.monotonic()
        ground.poll()
        if until():
            return
    raise AssertionError("the condition never held")


def take_off(ground: Ground, alt_m: float = 10.0) -> None:
    assert ground.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert ground.arm() == mavlink.MAV_RESULT_ACCEPTED
    assert ground.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == mavlink.MAV_RESULT_ACCEPTED
    heartbeating(
        ground,
        lambda: any(
            m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt > (alt_m - 0.2) * 1000
            for m in ground.seen
        ),
    )


def mode_after_text(ground: Ground, text: str, mode: int, timeout_s: float = 20.0) -> list[str]:
    """Wait for the heartbeat showing `mode`; assert `text` came before it. Returns every text seen."""
    ground.expect("HEARTBEAT", lambda m: m.custom_mode == mode, timeout_s=timeout_s)
    kinds = [(m.get_type(), getattr(m, "text", None), getattr(m, "custom_mode", None)) for m in ground.seen]
    text_at = next(i for i, (kind, t, _) in enumerate(kinds) if kind == "STATUSTEXT" and t == text)
    mode_at = next(i for i, (kind, _, m) in enumerate(kinds) if kind == "HEARTBEAT" and m == mode)
    assert text_at < mode_at, f"{text!r} came after the switch to mode {mode}"
    return [t for kind, t, _ in kinds if kind == "STATUSTEXT"]


@pytest.mark.parametrize(
    ("sitl", "mode"),
    [(("--param", "FS_GCS_ENABLE=1"), RTL), (("--param", "FS_GCS_ENABLE=5"), LAND)],
    indirect=["sitl"],
    ids=["rtl", "land"],
)
def test_gcs_heartbeat_loss_switches_to_the_configured_mode_and_its_return_clears_it(sitl, mode):
    ground = Ground(sitl)
    take_off(ground)
    ground.heartbeat()
    lost_at = time.monotonic()  # from here the ground station stays silent
    texts = mode_after_text(ground, "GCS Failsafe", mode)
    # FS_GCS_TIMEOUT is 5 simulated s, half a wall second at 10x: the 2.5 wall-second floor holds it
    assert time.monotonic() - lost_at >= 2.5
    assert "GCS Failsafe Cleared" not in texts
    heartbeating(ground, lambda: "GCS Failsafe Cleared" in ground.texts(), timeout_s=5.0)


@pytest.mark.parametrize(
    ("sitl", "mode"),
    [
        (("--param", "BATT_LOW_MAH=4950", "--param", "BATT_FS_LOW_ACT=2"), RTL),
        (("--param", "BATT_LOW_MAH=4950", "--param", "BATT_FS_LOW_ACT=1"), LAND),
    ],
    indirect=["sitl"],
    ids=["rtl", "land"],
)
def test_low_battery_switches_to_the_configured_mode_after_the_battery_text(sitl, mode):
    ground = Ground(sitl)
    take_off(ground, alt_m=2.0)
    # 5000 mAh over 1200 s of flight: 50 mAh used, 4950 left, after 12 s in the air
    heartbeating(
        ground, lambda: any(m.get_type() == "HEARTBEAT" and m.custom_mode == mode for m in ground.seen)
    )
    texts = mode_after_text(ground, "Battery Failsafe", mode)
    low = [t for t in texts if t.startswith("Battery 1 is low ")]
    assert len(low) == 1 and low[0].endswith(" mAh")
    assert texts.index(low[0]) < texts.index("Battery Failsafe")


@pytest.mark.parametrize(
    ("sitl", "mode"),
    [
        (("--param", "FENCE_ENABLE=1"), RTL),
        (("--param", "FENCE_ENABLE=1", "--param", "FENCE_ACTION=2"), LAND),
    ],
    indirect=["sitl"],
    ids=["rtl", "land"],
)
def test_leaving_the_uploaded_fence_switches_to_the_configured_mode(sitl, mode):
    host, port = sitl.rsplit(":", 2)[1:]
    with GroundLink.connect(f"udpout:{host}:{port}") as link:
        home = link.telemetry().position or link.wait_for(("GLOBAL_POSITION_INT",), timeout_s=5.0)
        # a 3 x 3 grid of 10 m cells plus 5 m about the home: a square 40 m wide
        origin = GeoOrigin(-35.363261, 149.165230, 584.0)
        fence = grid_fence(3, 10.0, origin, 5.0)
        upload_mission(link, fence, link.target_system, link.target_component, mission_type=FENCE)
        assert download_mission(link, link.target_system, link.target_component, mission_type=FENCE) == fence
        status = link.wait_for(("SYS_STATUS",), timeout_s=5.0)
        assert status.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_GEOFENCE
        assert status.onboard_control_sensors_enabled & mavlink.MAV_SYS_STATUS_GEOFENCE
        assert status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_GEOFENCE  # inside: no breach
        link.set_mode("GUIDED")
        link.arm()
        link.takeoff(5.0)
        assert link.wait_for(("GLOBAL_POSITION_INT",), lambda m: m.relative_alt > 4_800, timeout_s=20.0)
        assert home is not None
        east = lat_lon_e7(60.0, 0.0)
        link.reposition(east[0] * 1e-7, east[1] * 1e-7, 5.0)
        beat = link.wait_for(("HEARTBEAT",), lambda m: m.custom_mode == mode, timeout_s=20.0)
        assert beat is not None, "the vehicle never left GUIDED"
        assert "Polygon fence breached" in link.telemetry().statustext


@pytest.mark.slow
def test_the_planner_flies_through_a_link_drop_shorter_than_the_gcs_failsafe_and_resumes_its_slot():
    # FS_GCS_TIMEOUT 100 simulated s: 5 wall s at 20x; the link is down for 2 wall s (40 simulated s)
    proc, url = start_sitl(
        "udp:127.0.0.1:0", "--param", "FS_GCS_ENABLE=1", "--param", "FS_GCS_TIMEOUT=100", speedup="20"
    )
    try:
        with LossyRelay(int(url.rsplit(":", 1)[1]), loss=0.0, seed=1) as relay:
            flight = subprocess.Popen(
                PLANNER
                + ["fly", "paper-2", "--twin", "--policy", "exact", "--speedup", "20", "--json"]
                + ["--connect", f"udpout:127.0.0.1:{relay.port}"],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            dropped_slot = None
            for line in flight.stderr:
                if line.startswith("slot   5/"):
                    relay.blackout(2.0)
                    dropped_during = dict(relay.dropped)
                    dropped_slot = line
                    break
            out, err = flight.communicate(timeout=120)
            dropped_after = relay.dropped
    finally:
        stop(proc)
    assert dropped_slot is not None, err
    assert flight.returncode == 0, err
    summary = json.loads(out)
    # 40 simulated s without a link overrun the slot the drop hit (slot 6, on the slot clock); no other
    assert summary["sum_aoi"] == 82 and set(summary["late_slots"]) <= {6}
    assert len(summary["route"]) == 17  # every slot flown: L_u(1) .. L_u(tau + 1), tau = 16
    assert dropped_after["up"] > dropped_during["up"] and dropped_after["down"] > dropped_during["down"]
    assert "slot   6/" in err and "slot  16/" in err
