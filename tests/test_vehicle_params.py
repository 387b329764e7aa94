"""The embedded vehicle's parameters and identity over real MAVLink: the parameter protocol,
what a PARAM_SET changes, SYS_STATUS's sensor flags, AUTOPILOT_VERSION's capabilities, the wind."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_vehicle import GUIDED, Ground, lat_lon_e7

from mission.params import ParamProtocolError, fetch_params, read_param, set_param
from twin.vehicle import EmbeddedVehicle, VehicleError
from twin.vehicle.params import PARAMS
from twin.vehicle.wind import AIRSPEED_MAX_M_S, WindError, parse_wind

AUTOPILOT = mavlink.MAV_COMP_ID_AUTOPILOT1


class GroundChannel:
    """The test's raw Ground as a `mission.channel.Channel`, for the ground-side parameter client."""

    source_system = 255
    source_component = mavlink.MAV_COMP_ID_MISSIONPLANNER

    def __init__(self, ground: Ground):
        self.ground = ground

    def send(self, message) -> None:
        self.ground.mav.send(message)

    def inbox(self, msg_types):
        ground = self.ground

        class Box:
            def get(self, timeout_s: float):
                return ground.recv(msg_types[0], timeout_s=max(timeout_s, 0.0))

        from contextlib import nullcontext

        return nullcontext(Box())


@pytest.fixture
def vehicle():
    with EmbeddedVehicle("udp:127.0.0.1:0", speedup=20.0) as embedded:
        yield embedded


def test_request_list_sends_every_parameter_once_with_its_index_count_and_type(vehicle):
    ground = Ground(vehicle.url)
    params = fetch_params(GroundChannel(ground), 1, AUTOPILOT)
    assert list(params) == [spec.name for spec in PARAMS]
    for index, spec in enumerate(PARAMS):
        got = params[spec.name]
        assert (got.param_index, got.param_count, got.param_type) == (index, len(PARAMS), spec.param_type)
    assert params["WPNAV_SPEED"].value == 1000.0  # cm/s, ArduPilot's units
    assert params["RTL_ALT"].value == 1500.0
    assert params["SIM_WIND_DIR"].value == 180.0


def test_read_by_name_and_by_index(vehicle):
    ground = Ground(vehicle.url)
    channel = GroundChannel(ground)
    assert read_param(channel, 1, AUTOPILOT, "FS_GCS_TIMEOUT").value == 5.0
    index = [spec.name for spec in PARAMS].index("DISARM_DELAY")
    ground.mav.param_request_read_send(1, AUTOPILOT, b"", index)
    answer = ground.expect("PARAM_VALUE")
    assert (answer.param_id, answer.param_value, answer.param_type) == (
        "DISARM_DELAY",
        10.0,
        mavlink.MAV_PARAM_TYPE_INT8,
    )


def test_set_echoes_the_stored_value_rounds_integers_and_ignores_unknown_names(vehicle):
    channel = GroundChannel(Ground(vehicle.url))
    assert set_param(channel, 1, AUTOPILOT, "FENCE_ACTION", 2.4).value == 2.0  # INT8: rounded
    assert set_param(channel, 1, AUTOPILOT, "DISARM_DELAY", 1000.0).value == 127.0  # clamped to INT8
    assert vehicle.param("FENCE_ACTION") == 2.0
    with pytest.raises(ParamProtocolError, match="NO_SUCH"):
        set_param(channel, 1, AUTOPILOT, "NO_SUCH", 1.0, retries=1, timeout_s=0.3)
    set_param(channel, 1, AUTOPILOT, "SIM_WIND_SPD", 6.0)
    assert (
        set_param(channel, 1, AUTOPILOT, "SIM_WIND_SPD", -2.0).value == 6.0
    )  # refused: the old value echoed
    assert vehicle.wind.speed_m_s == 6.0
    assert "Param write denied (SIM_WIND_SPD)" in channel.ground.texts()


def leg_time_s(vehicle: EmbeddedVehicle, ground: Ground, east_m: float) -> float:
    """Simulated seconds for a GUIDED reposition `east_m` east at 10 m height, from a hover."""
    start = vehicle.snapshot()
    target = lat_lon_e7(start.body.east_m + east_m, start.body.north_m)
    assert ground.reposition(target, 10.0) == mavlink.MAV_RESULT_ACCEPTED
    sent_s = vehicle.snapshot().time_s
    ground.collect(
        "GLOBAL_POSITION_INT",
        lambda m: (
            abs(vehicle.snapshot().body.east_m - (start.body.east_m + east_m)) < 0.05
            and vehicle.snapshot().body.ground_speed_m_s < 0.05
        ),
        timeout_s=30.0,
    )
    return vehicle.snapshot().time_s - sent_s


def take_off(vehicle: EmbeddedVehicle, ground: Ground) -> None:
    assert ground.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert ground.arm() == mavlink.MAV_RESULT_ACCEPTED
    assert ground.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0) == mavlink.MAV_RESULT_ACCEPTED
    ground.collect("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 9_990, timeout_s=20.0)


def test_wpnav_speed_set_over_mavlink_changes_the_leg_time(vehicle):
    ground = Ground(vehicle.url)
    take_off(vehicle, ground)
    fast_s = leg_time_s(vehicle, ground, 100.0)
    assert set_param(GroundChannel(ground), 1, AUTOPILOT, "WPNAV_SPEED", 500.0).value == 500.0
    slow_s = leg_time_s(vehicle, ground, 100.0)
    # 100 m at 10 m/s and 2.5 m/s^2: 4 s up, 6 s cruise, 4 s down = 14 s; at 5 m/s: 2 + 18 + 2 = 22 s
    assert fast_s == pytest.approx(14.0, abs=0.5)
    assert slow_s == pytest.approx(22.0, abs=0.5)


def test_a_leg_into_the_wind_takes_longer_and_one_with_it_does_not(vehicle):
    ground = Ground(vehicle.url)
    take_off(vehicle, ground)
    calm_s = leg_time_s(vehicle, ground, 100.0)
    set_param(GroundChannel(ground), 1, AUTOPILOT, "SIM_WIND_SPD", 12.0)
    set_param(GroundChannel(ground), 1, AUTOPILOT, "SIM_WIND_DIR", 90.0)  # from the east
    upwind_s = leg_time_s(vehicle, ground, 100.0)
    downwind_s = leg_time_s(vehicle, ground, -100.0)
    # into 12 m/s the airframe's 15 m/s top airspeed leaves 3 m/s over the ground
    assert upwind_s > 100.0 / (AIRSPEED_MAX_M_S - 12.0) - 1.0
    assert downwind_s == pytest.approx(calm_s, abs=0.5)  # the controller holds WPNAV_SPEED over ground


def test_sys_status_flags_are_healthy_and_the_geofence_is_not_breached(vehicle):
    ground = Ground(vehicle.url)
    status = ground.expect("SYS_STATUS")
    gyro, gps, fence = (
        mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO,
        mavlink.MAV_SYS_STATUS_SENSOR_GPS,
        mavlink.MAV_SYS_STATUS_GEOFENCE,
    )
    for flag in (gyro, gps, mavlink.MAV_SYS_STATUS_PREARM_CHECK):
        assert status.onboard_control_sensors_present & flag
        assert status.onboard_control_sensors_health & flag
    # no fence stored: not present, not enabled, and healthy (what ground stations read as "no breach")
    assert not status.onboard_control_sensors_present & fence
    assert not status.onboard_control_sensors_enabled & fence
    assert status.onboard_control_sensors_health & fence
    assert not status.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER


def test_autopilot_version_declares_fence_and_c_cast_parameters_but_not_rally_or_ftp(vehicle):
    ground = Ground(vehicle.url)
    assert ground.command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == mavlink.MAV_RESULT_ACCEPTED
    capabilities = ground.expect("AUTOPILOT_VERSION").capabilities
    assert capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    assert capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert not capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    assert not capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FTP


def test_a_mavlink_ftp_request_goes_unanswered_and_the_parameter_protocol_still_serves(vehicle):
    # MAVProxy asks for @PARAM/param.pck over FTP first and falls back to PARAM_REQUEST_LIST on silence
    ground = Ground(vehicle.url)
    path = b"@PARAM/param.pck"
    open_file_ro = bytes([0, 0, 0, 4, len(path), 0, 0, 0]) + bytes(4) + path  # seq, session, OpenFileRO
    ground.mav.file_transfer_protocol_send(0, 1, AUTOPILOT, list(open_file_ro.ljust(251, b"\0")))
    assert ground.recv("FILE_TRANSFER_PROTOCOL", timeout_s=0.5) is None
    assert list(fetch_params(GroundChannel(ground), 1, AUTOPILOT)) == [spec.name for spec in PARAMS]


def test_params_argument_sets_parameters_and_refuses_unknown_names_and_negative_wind():
    with EmbeddedVehicle("udp:127.0.0.1:0", params={"SIM_WIND_SPD": 6.0, "FS_GCS_ENABLE": 1}) as vehicle:
        assert vehicle.wind.speed_m_s == 6.0
        assert vehicle.param("FS_GCS_ENABLE") == 1.0
    with pytest.raises(VehicleError, match="NO_SUCH"):
        EmbeddedVehicle("udp:127.0.0.1:0", params={"NO_SUCH": 1.0})
    with pytest.raises(VehicleError, match="wind speed"):
        EmbeddedVehicle("udp:127.0.0.1:0", params={"SIM_WIND_SPD": -1.0})


@pytest.mark.parametrize(
    ("text", "expected"),
    [("6,90", (6.0, 90.0, 0.0)), ("12, 270, 1.5", (12.0, 270.0, 1.5))],
)
def test_parse_wind(text, expected):
    assert parse_wind(text) == expected


@pytest.mark.parametrize(
    ("text", "field"),
    [("-1,90", "speed"), ("6,north", "direction"), ("6", "SPEED,FROM_DEG"), ("6,90,-2", "turbulence")],
)
def test_parse_wind_names_the_bad_field(text, field):
    with pytest.raises(WindError, match=field):
        parse_wind(text)


def test_a_negative_wind_speed_or_an_unknown_parameter_is_one_line_naming_it_and_exit_2():
    import subprocess
    import sys

    for args, says in (
        (["fly", "--twin", "--wind=-3,90"], "--wind speed"),
        (["sitl", "--listen", "udp:127.0.0.1:0", "--param", "NO_SUCH=1"], "NO_SUCH"),
    ):
        result = subprocess.run(
            [sys.executable, "-m", "planner.cli", *args], capture_output=True, text=True, timeout=60
        )
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2 and len(lines) == 1 and says in lines[0], result.stderr


def test_turbulence_has_the_asked_spread_and_repeats_with_its_seed():
    import statistics

    from twin.vehicle.wind import Wind

    def gusts(seed: int) -> list[float]:
        wind = Wind(5.0, 0.0, 2.0, seed=seed)  # from the north: the steady part blows south, -5 m/s north
        samples = []
        for _ in range(50_000):  # 1000 s at the physics step
            wind.advance(0.02)
            samples.append(wind.velocity_m_s[1] + 5.0)
        return samples

    first = gusts(3)
    assert statistics.pstdev(first) == pytest.approx(2.0, rel=0.15)
    assert abs(statistics.fmean(first)) < 0.3
    assert gusts(3) == first and gusts(4) != first


@given(
    st.tuples(st.floats(-20, 20), st.floats(-20, 20)),
    st.tuples(st.floats(-14, 14), st.floats(-14, 14)),
)
@settings(max_examples=200, deadline=None)
def test_limit_airspeed_caps_the_airspeed_and_leaves_a_flyable_velocity_alone(velocity, wind):
    import math

    from twin.vehicle.wind import limit_airspeed

    flown = limit_airspeed(velocity, wind)
    airspeed = math.hypot(flown[0] - wind[0], flown[1] - wind[1])
    assert airspeed <= AIRSPEED_MAX_M_S + 1e-9
    if math.hypot(velocity[0] - wind[0], velocity[1] - wind[1]) <= AIRSPEED_MAX_M_S:
        assert flown == velocity
