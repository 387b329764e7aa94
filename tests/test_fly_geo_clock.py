"""`planner fly` on the map and on a slot clock: a geo scenario ferries from home to its start cell,
and idle and move slots last the same mission time. The embedded vehicle runs in its own threads;
planner and vehicle talk MAVLink over loopback UDP."""

import json
import math
import subprocess
import sys

import pymap3d
import pymap3d.vincenty
import pytest
import yaml
from rerun.chunk import RrdReader

from twin.vehicle.conventions import CMAC_ORIGIN

PLANNER = [sys.executable, "-m", "planner.cli"]
# a 3 x 3 grid of 50 m cells; random seed 9 flies E, then three idle slots (I, I, S against the edge), then E
TINY = {
    "grid_size": 3,
    "cell_size_m": 50,
    "height_m": 20,
    "start": [0, 0],
    "final": [2, 0],
    "tau": 5,
    "nodes": [{"cell": [1, 1], "battery_quanta": 20}],
}
SLOT_S = 12.0


def fly(scenario_path, *args, timeout=120):
    return subprocess.run(
        PLANNER + ["fly", str(scenario_path), "--twin", "--policy", "random", "--seed", "9", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def write(tmp_path, data, name="tiny.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def geo_tiny(tmp_path, distance_m=300.0, bearing_deg=60.0, heading_deg=30.0):
    """TINY with its origin (the start cell) `distance_m` from the embedded vehicle's home, CMAC."""
    lat, lon, _ = pymap3d.enu2geodetic(
        distance_m * math.sin(math.radians(bearing_deg)),
        distance_m * math.cos(math.radians(bearing_deg)),
        0.0,
        *CMAC_ORIGIN,
    )
    return {**TINY, "geo": {"origin": [float(lat), float(lon)], "heading_deg": heading_deg}}


@pytest.mark.slow
def test_a_geo_flight_ferries_to_its_start_cell_and_reports_the_route_on_the_map(tmp_path):
    data = geo_tiny(tmp_path)
    result = fly(write(tmp_path, data), "--speedup", "100", "--slot-seconds", str(SLOT_S), "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert "-- Ferry:" in result.stderr
    lat0, lon0 = data["geo"]["origin"]
    true_ferry_m, _ = pymap3d.vincenty.vdist(CMAC_ORIGIN[0], CMAC_ORIGIN[1], lat0, lon0)
    assert abs(summary["ferry_m"] - true_ferry_m) < 1.0, (summary["ferry_m"], true_ferry_m)
    assert summary["route"][-1] == [2, 0] and summary["late_slots"] == []
    assert len(summary["route_latlon"]) == len(summary["route"])
    # L_f = (2, 0): 100 m along +x, which points 30 + 90 = 120 degrees clockwise from north
    lat_f, lon_f, _ = pymap3d.enu2geodetic(
        100 * math.sin(math.radians(120)), 100 * math.cos(math.radians(120)), 0.0, lat0, lon0, CMAC_ORIGIN[2]
    )
    end_error_m, _ = pymap3d.vincenty.vdist(*summary["route_latlon"][-1], float(lat_f), float(lon_f))
    assert end_error_m < 1.0, end_error_m
    print(
        f"ferry_m {summary['ferry_m']:.3f} vs true {float(true_ferry_m):.3f}; "
        f"route end error {end_error_m:.4f} m"
    )


def test_a_ferry_longer_than_max_ferry_m_is_refused_before_arming(tmp_path):
    result = fly(write(tmp_path, geo_tiny(tmp_path)), "--speedup", "100", "--max-ferry-m", "250")
    assert result.returncode == 2
    assert (
        result.stderr.strip()
        .splitlines()[-1]
        .startswith(
            "planner: error: --max-ferry-m: the start cell [0, 0] is 300 m from the vehicle's home, "
            "more than 250 m"
        )
    )
    assert "arming" not in result.stdout


def slot_times(path, entity="aoi_s/node_1"):
    """{slot n: (mission time in s at the end of slot n, value)} of a scalar series."""
    out = {}
    for chunk in RrdReader(path).stream().filter(content=f"/{entity}", has_timeline="mission_time"):
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        slots = batch.column("slot").to_pylist()
        times = batch.column("mission_time").to_pylist()
        values = batch.column("Scalars:scalars").to_pylist()
        for slot, t, v in zip(slots, times, values):
            out[slot] = (t.total_seconds(), v[0])
    return out


@pytest.mark.slow
def test_with_slot_seconds_idle_and_move_slots_last_the_same_mission_time(tmp_path):
    rrd = tmp_path / "clock.rrd"
    # speed-up 20: the embedded vehicle's 50 Hz wall cap samples positions every 0.4 s of vehicle time
    result = fly(
        write(tmp_path, TINY), "--speedup", "20", "--slot-seconds", str(SLOT_S), "--rrd", str(rrd), "--json"
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert f"-- Slot clock: {SLOT_S:g} s a slot (--slot-seconds)" in result.stderr
    assert summary["ferry_m"] == 0.0 and "Ferry" not in result.stderr  # no geo: it takes off at L_i
    route = [tuple(c) for c in summary["route"]]
    times = slot_times(rrd)
    # slot n's end is logged with s(n); slot n is idle when L_u(n + 1) == L_u(n)
    durations = {n: times[n][0] - times[n - 1][0] for n in range(2, 6)}
    idle = [d for n, d in durations.items() if route[n] == route[n - 1]]
    moves = [d for n, d in durations.items() if route[n] != route[n - 1]]
    assert idle and moves, route
    for d in idle + moves:
        assert SLOT_S <= d <= SLOT_S + 0.5, durations
    assert max(idle + moves) - min(idle + moves) <= 0.5
    print(f"idle slots {idle} s, move slots {moves} s")
    # the recording's AoI in seconds is A_m(n) * slot length; the summary's is over the flown
    # durations, which the clock holds to the slot length within its 0.5 s: G * slot / tau nearly
    aoi = [(n, v) for n, (_, v) in sorted(times.items()) if n <= 5]
    assert all(v / SLOT_S == int(v / SLOT_S) >= 1 for _, v in aoi)
    assert summary["weighted_mean_aoi_s"] == pytest.approx(summary["sum_aoi"] * SLOT_S / 5, rel=0.5 / SLOT_S)
    assert summary["aoi_seconds"]["1"]["mean"] == pytest.approx(sum(v for _, v in aoi) / 5, rel=0.5 / SLOT_S)
    assert summary["aoi_seconds"]["1"]["peak"] == pytest.approx(max(v for _, v in aoi), rel=0.5 / SLOT_S)


@pytest.mark.parametrize(
    "option, message",
    [
        (["--slot-seconds", "0"], "planner: error: --slot-seconds: expected a number > 0, got 0"),
        (["--max-ferry-m", "-1"], "planner: error: --max-ferry-m: expected a distance >= 0, got -1"),
    ],
)
def test_bad_clock_and_ferry_options_are_one_line_and_exit_2(tmp_path, option, message):
    result = fly(write(tmp_path, TINY), *option, timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [message]
