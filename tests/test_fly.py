"""`planner fly --twin` end to end: planner and vehicle in separate processes over real UDP and TCP."""

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time

import pytest
from hypothesis import HealthCheck, given, settings
from test_baselines import small_scenarios

from mission.relay import LossyRelay
from twin.vehicle import EmbeddedVehicle

SPEEDUP = "100"
# paper-2's optimum (docs/model.md): north to y = 8, east along it, south at x = 8, east to L_f.
OPTIMAL_ROUTE = (
    [[0, 5], [0, 6], [0, 7], [0, 8]]
    + [[x, 8] for x in range(1, 9)]
    + [[8, 7], [8, 6], [8, 5], [9, 5], [10, 5]]
)
PLANNER = [sys.executable, "-m", "planner.cli"]


def default_sigint() -> None:
    """Ctrl-C as at a terminal, even where the suite runs with SIGINT ignored (a background job)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_sitl(listen: str, *extra: str, speedup: str = SPEEDUP) -> tuple[subprocess.Popen, str]:
    """`planner sitl` in its own process; returns it and the URL it reports."""
    proc = subprocess.Popen(
        PLANNER + ["sitl", "paper-2", "--listen", listen, "--speedup", speedup, *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=default_sigint,
    )
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        match = re.search(r"(?:listening on|sending to) (\S+)", line)
        if match:
            return proc, match.group(1)
        if proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError(f"planner sitl did not report its endpoint: {line!r}")


def stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()


def fly(*args: str, timeout: float = 180, speedup: str = SPEEDUP) -> subprocess.CompletedProcess:
    return subprocess.run(
        PLANNER + ["fly", "paper-2", "--twin", "--policy", "exact", "--speedup", speedup, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.slow
def test_the_main_job_flies_the_auto_plan_on_the_embedded_vehicle():
    """`planner fly --twin` as the README runs it: no policy named, auto (the optimum, 82)."""
    result = subprocess.run(
        PLANNER + ["fly", "--twin", "--speedup", SPEEDUP, "--json"],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["policy"] == "auto"
    assert summary["sum_aoi"] == summary["predicted_sum_aoi"] == 82
    assert "-- Plan: G = 82" in result.stderr
    assert summary["late_slots"] == []


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def udp_sitl():
    proc, url = start_sitl("udp:127.0.0.1:0")
    yield url
    stop(proc)


@pytest.mark.slow
def test_guided_flight_over_udp_flies_the_optimum_and_g_is_82(udp_sitl):
    port = udp_sitl.rsplit(":", 1)[1]
    result = fly("--connect", f"udpout:127.0.0.1:{port}", "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["sum_aoi"] == 82
    assert summary["predicted_sum_aoi"] == 82
    assert summary["route"] == OPTIMAL_ROUTE
    assert summary["late_slots"] == []
    assert summary["mission_seconds"] > 16 * 10  # 16 legs of 100 m, stop and go at 10 m/s
    assert "slot  16/16" in result.stderr


@pytest.mark.slow
def test_guided_flight_over_tcp_flies_the_optimum():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    proc, url = start_sitl(f"tcp:127.0.0.1:{port}")
    try:
        result = fly("--connect", url, "--json")
    finally:
        stop(proc)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert (summary["sum_aoi"], summary["route"]) == (82, OPTIMAL_ROUTE)


@pytest.mark.slow
def test_mission_mode_uploads_flies_in_auto_and_g_is_82(udp_sitl):
    port = udp_sitl.rsplit(":", 1)[1]
    result = fly("--connect", f"udpout:127.0.0.1:{port}", "--mode", "mission", "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["mode"] == "mission"
    assert (summary["sum_aoi"], summary["route"], summary["late_slots"]) == (82, OPTIMAL_ROUTE, [])
    assert "Uploading the mission: 21 items for 16 slots" in result.stderr


LOSSY_SPEEDUP = "30"  # a lost packet costs wall time, which the vehicle's clock multiplies


@pytest.mark.slow
def test_flight_through_a_relay_losing_20_percent_each_way_completes_with_the_same_g():
    proc, url = start_sitl("udp:127.0.0.1:0", speedup=LOSSY_SPEEDUP)
    try:
        with LossyRelay(int(url.rsplit(":", 1)[1]), loss=0.2, seed=7) as relay:
            result = fly("--connect", f"udpout:127.0.0.1:{relay.port}", "--json", speedup=LOSSY_SPEEDUP)
            dropped = relay.dropped
    finally:
        stop(proc)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["sum_aoi"] == 82
    assert dropped["up"] > 0 and dropped["down"] > 0


@pytest.mark.slow
def test_mission_upload_through_a_lossy_relay_completes():
    proc, url = start_sitl("udp:127.0.0.1:0", speedup=LOSSY_SPEEDUP)
    try:
        with LossyRelay(int(url.rsplit(":", 1)[1]), loss=0.2, seed=11) as relay:
            result = fly(
                "--connect",
                f"udpout:127.0.0.1:{relay.port}",
                "--mode",
                "mission",
                "--json",
                speedup=LOSSY_SPEEDUP,
            )
    finally:
        stop(proc)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["sum_aoi"] == 82


def test_no_vehicle_at_the_endpoint_is_a_clear_error_within_the_timeout():
    port = free_udp_port()
    started = time.monotonic()
    result = fly("--connect", f"udpout:127.0.0.1:{port}", "--timeout", "2", timeout=30)
    elapsed = time.monotonic() - started
    assert result.returncode == 1
    assert result.stderr.strip().splitlines()[-1] == (
        f"planner: flight failed: no vehicle heartbeat at udpout:127.0.0.1:{port} within 2.0 s"
    )
    assert elapsed < 2 + 20  # the 2 s wait plus start-up (10.5 s seen at load 5): not a hang
    assert "Traceback" not in result.stderr


@pytest.mark.slow
def test_a_vehicle_that_refuses_to_arm_shows_its_reason():
    proc, url = start_sitl("udp:127.0.0.1:0", "--prearm-failure", "Battery below minimum")
    try:
        result = fly("--connect", f"udpout:127.0.0.1:{url.rsplit(':', 1)[1]}", timeout=60)
    finally:
        stop(proc)
    assert result.returncode == 1
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("planner: flight failed: arm refused: MAV_RESULT_")
    assert "PreArm: Battery below minimum" in last
    assert "Traceback" not in result.stderr


@pytest.mark.slow
def test_a_vehicle_without_the_schedule_command_still_flies_and_the_twin_schedules():
    proc, url = start_sitl("udp:127.0.0.1:0", "--no-schedule")
    try:
        result = fly("--connect", f"udpout:127.0.0.1:{url.rsplit(':', 1)[1]}", "--json")
    finally:
        stop(proc)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["sum_aoi"] == 82
    assert summary["schedule_supported"] is False
    assert result.stderr.count("UNSUPPORTED") == 1


def test_without_twin_the_planner_says_why_and_exits_2():
    result = subprocess.run(PLANNER + ["fly"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "comes only from the twin for now" in result.stderr


@pytest.mark.slow
def test_ctrl_c_during_a_flight_lands_the_vehicle():
    with EmbeddedVehicle("udp:127.0.0.1:0", speedup=20) as vehicle:
        proc = subprocess.Popen(
            PLANNER
            + [
                "fly",
                "paper-2",
                "--twin",
                "--policy",
                "exact",
                "--connect",
                f"udpout:127.0.0.1:{vehicle.port}",
                "--speedup",
                "20",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            preexec_fn=default_sigint,
        )
        lines = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            if line.startswith("slot   2/16"):
                break
        assert vehicle.snapshot().armed and not vehicle.snapshot().landed
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 130
        assert "-- Stopping: telling the vehicle to land" in out
        assert vehicle.snapshot().mode == "LAND"


@pytest.mark.slow
def test_a_recorded_flight_holds_the_twins_aoi_and_battery_every_schedule_and_ends_at_l_f(udp_sitl, tmp_path):
    from test_recorder import events, rows, scalars, verify

    from planner.search.solver import solve_exact
    from twin.model import Model
    from twin.scenario import load_scenario

    rrd = tmp_path / "flight.rrd"
    port = udp_sitl.rsplit(":", 1)[1]
    result = fly("--connect", f"udpout:127.0.0.1:{port}", "--rrd", str(rrd), "--json")
    assert result.returncode == 0, result.stderr
    verify(rrd)
    model = Model(load_scenario("paper-2"))
    states, _ = model.rollout(solve_exact(model).actions)  # the twin's s(1) .. s(tau + 1)
    assert json.loads(result.stdout)["route"] == [list(s.cell) for s in states]
    for m in (1, 2):
        assert scalars(rrd, f"aoi/node_{m}") == [(s.slot, s.aoi[m - 1]) for s in states]
        assert scalars(rrd, f"battery/node_{m}") == [(s.slot, s.battery[m - 1]) for s in states]
    scheduled = [text for _, text in events(rrd) if "schedule node" in text]
    assert [t.split(":")[0] for t in scheduled] == ["slot 6", "slot 12"]
    trajectory = rows(rrd, "world/trajectory", "LineStrips3D:strips")[-1][1][0]
    assert trajectory[-1][:2] == [1000.0, 500.0]  # L_f = (10, 5) with 100 m cells
    assert len(rows(rrd, "world/vehicle", "Points3D:positions")) == model.tau + 1
    # the map view: the reported track, as lat/lon, ends where the planned route does (L_f)
    from test_recorder import static_value

    from mission.geo import GeoOrigin, geodetic_to_enu

    track = rows(rrd, "geo/track", "GeoLineStrings:line_strings")[-1][1][0]
    assert len(track) == model.tau + 1
    planned = static_value(rrd, "geo/route", "GeoLineStrings:line_strings")[0]
    assert len(planned) == model.tau + 1  # paper-2 arrives at L_f in the last slot
    east_m, north_m = geodetic_to_enu(*track[-1], GeoOrigin(*planned[-1], 584.0))
    assert (east_m**2 + north_m**2) ** 0.5 <= 2.5  # within the arrival radius (2 m) and a step


@pytest.mark.slow
@settings(
    max_examples=8,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(scenario=small_scenarios())
def test_fly_exits_0_on_any_valid_scenario_with_the_default_auto_policy(scenario, tmp_path):
    """The main job on a user's own field: no policy named, a small budget, the embedded vehicle."""
    path = tmp_path / "mine.yaml"
    path.write_text(scenario.to_yaml())
    result = subprocess.run(
        PLANNER + ["fly", str(path), "--twin", "--speedup", SPEEDUP, "--plan-seconds", "0.5", "--json"],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["policy"] == "auto"
    assert summary["sum_aoi"] == pytest.approx(summary["predicted_sum_aoi"])
    # planning came before the vehicle: the plan's line precedes the vehicle's
    assert result.stderr.index("-- Plan: G =") < result.stderr.index("-- Embedded vehicle")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["examples/field-15x15.yaml", "examples/field-30x30.yaml"])
def test_fly_exits_0_on_the_issue_fields(name):
    result = subprocess.run(
        PLANNER + ["fly", name, "--twin", "--speedup", "200", "--plan-seconds", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["policy"] == "auto"
