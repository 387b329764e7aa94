"""mission.control: GroundLink against a fake ArduCopter and MAVSDK, over UDP and TCP on 127.0.0.1."""

import math
import socket
import threading
import time

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.mission_raw_server import MissionRawServer
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.channel import use_mavlink2
from mission.control import (
    ACM_MODES,
    HEARTBEAT_MAVLINK_VERSION,
    POSITION_ONLY_TYPE_MASK,
    Battery,
    CommandRefused,
    GroundLink,
    LinkError,
    Position,
    Telemetry,
    wpnav_speed_m_s,
)
from mission.items import build_mission
from mission.protocol import upload_mission

FAST = dict(timeout_s=3.0, command_timeout_s=0.2, command_retries=3)
PREARM = "PreArm: Need Position Estimate"


def free_port(kind=socket.SOCK_DGRAM):
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def eventually(condition, timeout_s=2.0):
    """Whether `condition()` holds within `timeout_s`: for what the other thread does after a reply."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def copter_heartbeat(base_mode, custom_mode):
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode,
        custom_mode,
        mavlink.MAV_STATE_STANDBY,
        HEARTBEAT_MAVLINK_VERSION,
    )


class FakeCopter:
    """A vehicle that answers like ArduCopter, on its own thread with pymavlink on 127.0.0.1.

    results: MAV_RESULT per command id (default ACCEPTED); a refused arm sends "PreArm: ..." after
    its COMMAND_ACK, as ArduPilot's queued STATUSTEXT does. drop_commands: how many commands to
    ignore before answering. Heartbeats at 20 Hz so that mode changes show quickly.
    """

    def __init__(self, *, results=None, drop_commands=0, system=1, component=1, params=None):
        self.conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=system, source_component=component
        )
        use_mavlink2(self.conn)
        self.port = self.conn.port.getsockname()[1]
        self.results = dict(results or {})
        self.drop_commands = drop_commands
        self.params = dict(params or {})  # answered to PARAM_REQUEST_READ by name
        self.custom_mode = ACM_MODES["STABILIZE"]
        self.armed = False
        self.received = []
        self.ground = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()

    def of_type(self, kind):
        return [m for m in list(self.received) if m.get_type() == kind]

    def send(self, message):
        self.conn.mav.send(message)

    def _heartbeat(self):
        armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        self.send(copter_heartbeat(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | armed, self.custom_mode))

    def _run(self):
        next_beat_s = 0.0
        while not self._stop.is_set():
            if self.ground is not None and time.monotonic() >= next_beat_s:
                self._heartbeat()
                next_beat_s = time.monotonic() + 0.05
            message = self.conn.recv_match(blocking=True, timeout=0.01)
            if message is None or message.get_type() == "BAD_DATA":
                continue
            self.ground = (message.get_srcSystem(), message.get_srcComponent())
            self.received.append(message)
            if message.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
                self._on_command(message)
            elif message.get_type() == "SET_MODE":
                self.custom_mode = message.custom_mode
            elif message.get_type() == "PARAM_REQUEST_READ" and message.param_id in self.params:
                names = sorted(self.params)
                self.send(
                    mavlink.MAVLink_param_value_message(
                        message.param_id.encode(),
                        self.params[message.param_id],
                        mavlink.MAV_PARAM_TYPE_REAL32,
                        len(names),
                        names.index(message.param_id),
                    )
                )

    def _on_command(self, message):
        if self.drop_commands > 0:
            self.drop_commands -= 1
            return
        result = self.results.get(message.command, mavlink.MAV_RESULT_ACCEPTED)
        if result == mavlink.MAV_RESULT_ACCEPTED:
            if message.command == mavlink.MAV_CMD_DO_SET_MODE:
                self.custom_mode = int(message.param2)
            elif message.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = message.param1 == 1.0
        self.send(mavlink.MAVLink_command_ack_message(message.command, result, 0, 0, *self.ground))
        if message.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and result == mavlink.MAV_RESULT_FAILED:
            self.send(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_CRITICAL, PREARM.encode()))


@pytest.fixture
def copter_factory():
    made = []

    def make(**kwargs):
        copter = FakeCopter(**kwargs)
        made.append(copter)
        return copter

    yield make
    for copter in made:
        copter.close()


@pytest.fixture
def connected(copter_factory):
    """(copter, link) for a FakeCopter made with the given keywords."""
    links = []

    def make(**kwargs):
        copter = copter_factory(**kwargs)
        link = GroundLink.connect(f"udpout:127.0.0.1:{copter.port}", **FAST)
        links.append(link)
        return copter, link

    yield make
    for link in links:
        link.close()


def test_no_vehicle_is_a_link_error_within_the_timeout():
    url = f"udpout:127.0.0.1:{free_port()}"
    start_s = time.monotonic()
    with pytest.raises(LinkError) as error:
        GroundLink.connect(url, timeout_s=0.5)
    elapsed_s = time.monotonic() - start_s
    assert str(error.value) == f"no vehicle heartbeat at {url} within 0.5 s"
    assert 0.5 <= elapsed_s < 1.5


def test_a_refused_tcp_connection_is_a_link_error_within_the_timeout():
    url = f"tcp:127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    start_s = time.monotonic()
    with pytest.raises(LinkError, match=f"^cannot connect to {url}: Connection refused$"):
        GroundLink.connect(url, timeout_s=0.5)
    assert time.monotonic() - start_s < 1.5


def test_a_malformed_url_is_a_link_error():
    expected = "^cannot open tcp:localhost: TCP ports must be specified as host:port$"
    with pytest.raises(LinkError, match=expected):
        GroundLink.connect("tcp:localhost", timeout_s=0.5)


def test_connect_finds_the_vehicle_and_heartbeats_as_a_gcs(connected):
    copter, link = connected(system=7, component=1)
    assert (link.target_system, link.target_component) == (7, 1)
    beats = copter.of_type("HEARTBEAT")
    assert beats, "the ground station sends its heartbeat"
    first = beats[0]
    assert (first.get_srcSystem(), first.get_srcComponent()) == (255, mavlink.MAV_COMP_ID_MISSIONPLANNER)
    assert (first.type, first.autopilot) == (mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID)


def test_the_gcs_heartbeat_is_1_hz(connected):
    copter, link = connected()
    start = len(copter.of_type("HEARTBEAT"))
    time.sleep(2.2)
    assert len(copter.of_type("HEARTBEAT")) - start in (2, 3)


def test_connect_over_tcp(copter_factory):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        url = f"tcp:127.0.0.1:{server.getsockname()[1]}"
        result = {}
        thread = threading.Thread(target=lambda: result.update(link=GroundLink.connect(url, timeout_s=3.0)))
        thread.start()
        peer, _ = server.accept()
        with peer:
            vehicle = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
            beat = copter_heartbeat(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ACM_MODES["GUIDED"])
            peer.sendall(beat.pack(vehicle))
            thread.join(timeout=5.0)
        link = result["link"]
        try:
            assert (link.target_system, link.target_component) == (3, 1)
            assert link.telemetry().mode == "GUIDED"
        finally:
            link.close()


def test_arm_refusal_surfaces_the_vehicle_statustext(connected):
    copter, link = connected(results={mavlink.MAV_CMD_COMPONENT_ARM_DISARM: mavlink.MAV_RESULT_FAILED})
    with pytest.raises(CommandRefused) as error:
        link.arm()
    assert str(error.value) == f"arm refused: MAV_RESULT_FAILED: {PREARM}"
    assert (error.value.command, error.value.result, error.value.statustext) == (
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        mavlink.MAV_RESULT_FAILED,
        (PREARM,),
    )
    assert PREARM in link.telemetry().statustext


def test_arm_is_never_forced_and_shows_in_the_heartbeat(connected):
    copter, link = connected()
    link.arm()
    (arm,) = copter.of_type("COMMAND_LONG")
    assert (arm.command, arm.param1, arm.param2, arm.confirmation) == (
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        1.0,
        0.0,
        0,
    )
    assert eventually(lambda: link.telemetry().armed)


def test_set_mode_uses_do_set_mode_and_waits_for_the_heartbeat(connected):
    copter, link = connected()
    link.set_mode("GUIDED")
    assert link.telemetry().mode == "GUIDED"
    (command,) = copter.of_type("COMMAND_LONG")
    assert (command.command, command.param1, command.param2) == (
        mavlink.MAV_CMD_DO_SET_MODE,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        ACM_MODES["GUIDED"],
    )


def test_set_mode_falls_back_to_set_mode_when_do_set_mode_is_unsupported(connected):
    copter, link = connected(results={mavlink.MAV_CMD_DO_SET_MODE: mavlink.MAV_RESULT_UNSUPPORTED})
    link.set_mode("AUTO")
    assert link.telemetry().mode == "AUTO"
    (set_mode,) = copter.of_type("SET_MODE")
    assert (set_mode.target_system, set_mode.base_mode, set_mode.custom_mode) == (
        1,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        ACM_MODES["AUTO"],
    )


def test_an_unknown_mode_is_a_value_error_naming_the_known_ones(connected):
    _, link = connected()
    with pytest.raises(ValueError, match="unknown ArduCopter mode 'HOVER'; known: ACRO, ALT_HOLD, AUTO"):
        link.set_mode("HOVER")


def test_a_lost_command_is_resent_with_confirmation_counting_up(connected):
    copter, link = connected(drop_commands=2)
    link.takeoff(25.0)
    sent = copter.of_type("COMMAND_LONG")
    assert [m.confirmation for m in sent] == [0, 1, 2]
    assert {(m.command, m.param7) for m in sent} == {(mavlink.MAV_CMD_NAV_TAKEOFF, 25.0)}


def test_a_command_never_acknowledged_is_a_link_error(connected):
    copter, link = connected(drop_commands=100)
    expected = r"^no COMMAND_ACK for takeoff \(MAV_CMD_NAV_TAKEOFF\) from the vehicle after 3 retries$"
    with pytest.raises(LinkError, match=expected):
        link.takeoff(25.0)
    assert len(copter.of_type("COMMAND_LONG")) == 4


def test_reposition_is_do_reposition_in_the_relative_frame(connected):
    copter, link = connected()
    link.reposition(-35.3587548, 149.1663302, 100.0, speed_m_s=5.0)
    (command,) = copter.of_type("COMMAND_INT")
    assert (command.command, command.frame) == (
        mavlink.MAV_CMD_DO_REPOSITION,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    )
    assert (command.x, command.y, command.z) == (-353587548, 1491663302, 100.0)
    assert (command.param1, command.param2) == (5.0, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)
    assert math.isnan(command.param4)  # keep the yaw
    assert not link.reposition_by_target


@pytest.mark.parametrize("refusal", [mavlink.MAV_RESULT_UNSUPPORTED, mavlink.MAV_RESULT_DENIED])
def test_reposition_falls_back_to_a_position_target_and_remembers(connected, refusal):
    copter, link = connected(results={mavlink.MAV_CMD_DO_REPOSITION: refusal})
    link.reposition(-35.3587548, 149.1663302, 100.0)
    link.reposition(-35.3578535, 149.1663301, 100.0)
    assert len(copter.of_type("COMMAND_INT")) == 1
    assert eventually(lambda: len(copter.of_type("SET_POSITION_TARGET_GLOBAL_INT")) == 2)
    targets = copter.of_type("SET_POSITION_TARGET_GLOBAL_INT")
    assert [(t.lat_int, t.lon_int, t.alt) for t in targets] == [
        (-353587548, 1491663302, 100.0),
        (-353578535, 1491663301, 100.0),
    ]
    assert {(t.coordinate_frame, t.type_mask) for t in targets} == {
        (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0x0DF8)
    }
    assert POSITION_ONLY_TYPE_MASK == 3576
    assert link.reposition_by_target


def test_reposition_failing_otherwise_is_refused(connected):
    _, link = connected(results={mavlink.MAV_CMD_DO_REPOSITION: mavlink.MAV_RESULT_FAILED})
    with pytest.raises(CommandRefused, match="^reposition refused: MAV_RESULT_FAILED$"):
        link.reposition(-35.3587548, 149.1663302, 100.0)


def test_send_schedule_returns_unsupported_from_stock_ardupilot(connected):
    copter, link = connected(results={mavlink.MAV_CMD_USER_1: mavlink.MAV_RESULT_UNSUPPORTED})
    assert link.send_schedule(2, 7) == mavlink.MAV_RESULT_UNSUPPORTED
    (command,) = copter.of_type("COMMAND_LONG")
    assert (command.command, command.param1, command.param2) == (mavlink.MAV_CMD_USER_1, 2.0, 7.0)


def test_send_schedule_returns_accepted_from_a_vehicle_that_knows_it(connected):
    _, link = connected()
    assert link.send_schedule(1, 3) == mavlink.MAV_RESULT_ACCEPTED


def test_send_schedule_denied_is_refused(connected):
    _, link = connected(results={mavlink.MAV_CMD_USER_1: mavlink.MAV_RESULT_DENIED})
    with pytest.raises(CommandRefused, match="^schedule update refused: MAV_RESULT_DENIED$"):
        link.send_schedule(1, 3)


def test_request_message_interval_is_in_microseconds(connected):
    copter, link = connected()
    link.request_message_interval(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 4.0)
    link.request_message_interval(mavlink.MAVLINK_MSG_ID_SYS_STATUS, 0.0)
    first, second = copter.of_type("COMMAND_LONG")
    assert (first.command, first.param1, first.param2) == (
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        33.0,
        250000.0,
    )
    assert (second.param1, second.param2) == (1.0, -1.0)


def test_land_is_nav_land(connected):
    copter, link = connected()
    link.land()
    (command,) = copter.of_type("COMMAND_LONG")
    assert command.command == mavlink.MAV_CMD_NAV_LAND


def test_land_falls_back_to_mode_land(connected):
    copter, link = connected(results={mavlink.MAV_CMD_NAV_LAND: mavlink.MAV_RESULT_UNSUPPORTED})
    link.land()
    assert link.telemetry().mode == "LAND"


def test_telemetry_keeps_the_latest_of_each_report(connected):
    copter, link = connected()
    copter.send(
        mavlink.MAVLink_global_position_int_message(
            time_boot_ms=1000,
            lat=-353587548,
            lon=1491663302,
            alt=684000,
            relative_alt=100000,
            vx=0,
            vy=0,
            vz=0,
            hdg=35300,
        )
    )
    copter.send(mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 12600, -1, 87, 0, 0, 0, 0, 0, 0))
    copter.send(mavlink.MAVLink_mission_current_message(4))
    copter.send(mavlink.MAVLink_mission_item_reached_message(2))
    copter.send(mavlink.MAVLink_mission_item_reached_message(4))
    copter.send(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"Reached command #4"))
    assert eventually(lambda: link.telemetry().statustext == ("Reached command #4",))
    assert link.telemetry() == Telemetry(
        position=Position(
            lat_deg=-35.3587548,
            lon_deg=149.1663302,
            alt_amsl_m=684.0,
            relative_alt_m=100.0,
            heading_deg=353.0,
        ),
        mode="STABILIZE",
        armed=False,
        battery=Battery(voltage_v=12.6, remaining_pct=87),
        mission_current=4,
        reached=(2, 4),
        statustext=("Reached command #4",),
    )


def test_battery_status_unknowns_are_none(connected):
    copter, link = connected()
    copter.send(mavlink.MAVLink_battery_status_message(0, 0, 0, 0, [65535] * 10, -1, -1, -1, -1, 0, 0))
    assert eventually(lambda: link.telemetry().battery == Battery(voltage_v=None, remaining_pct=None))


def test_messages_from_another_system_are_not_telemetry(connected):
    copter, link = connected()
    other = mavlink.MAVLink(None, srcSystem=9, srcComponent=1)
    copter.conn.write(mavlink.MAVLink_mission_current_message(8).pack(other))
    copter.send(mavlink.MAVLink_mission_current_message(5))
    assert eventually(lambda: link.telemetry().mission_current == 5)


def test_wait_for_returns_the_next_matching_message(connected):
    copter, link = connected()

    def reach():
        for seq in (2, 3):
            copter.send(mavlink.MAVLink_mission_item_reached_message(seq))

    threading.Timer(0.1, reach).start()
    reached = link.wait_for(("MISSION_ITEM_REACHED",), lambda m: m.seq == 3, timeout_s=2.0)
    assert reached.seq == 3
    assert link.wait_for(("MISSION_ITEM_REACHED",), timeout_s=0.1) is None


def test_sends_from_many_threads_arrive_whole(connected):
    copter, link = connected()

    def burst(thread_id):
        for n in range(25):  # 100 datagrams in all: within a default UDP receive buffer
            link.send(mavlink.MAVLink_named_value_int_message(n, f"t{thread_id}".encode(), n))

    threads = [threading.Thread(target=burst, args=(k,)) for k in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert eventually(lambda: len(copter.of_type("NAMED_VALUE_INT")) == 100)
    got = {(m.name, m.value) for m in copter.of_type("NAMED_VALUE_INT")}
    assert got == {(f"t{k}", n) for k in range(4) for n in range(25)}


def test_close_stops_the_threads_and_is_idempotent(connected):
    _, link = connected()
    link.close()
    link.close()
    assert not link._reader.is_alive() and not link._heartbeat.is_alive()


def test_mission_upload_runs_over_the_ground_link_to_mavsdk():
    port = free_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        server = MissionRawServer(sdk.server_component())
        incoming = []
        arrived = threading.Event()
        server.subscribe_incoming_mission(lambda result, plan, _: (incoming.append(plan), arrived.set()))
        items = build_mission([(0, 5), (1, 5), (2, 5)], [1, 2], 100.0, 100.0)
        with GroundLink.connect(f"udpout:127.0.0.1:{port}", timeout_s=3.0) as link:
            upload_mission(link, items, link.target_system, link.target_component)
        assert arrived.wait(5.0)
        assert [(i.seq, i.command, i.x, i.y, i.param1, i.param2) for i in incoming[0].mission_items] == [
            (i.seq, i.command, i.x, i.y, i.param1, i.param2) for i in items
        ]
    finally:
        sdk.destroy()


def test_wpnav_speed_is_read_from_a_vehicle_that_answers_param_request_read(connected):
    copter, link = connected(params={"WPNAV_SPEED": 1500.0})
    assert wpnav_speed_m_s(link) == (15.0, "read from the vehicle")
    (request,) = copter.of_type("PARAM_REQUEST_READ")
    assert (request.param_id, request.param_index) == ("WPNAV_SPEED", -1)


def test_wpnav_speed_falls_back_to_arducopters_default_when_the_vehicle_does_not_answer(connected):
    copter, link = connected()
    started = time.monotonic()
    speed_m_s, source = wpnav_speed_m_s(link, timeout_s=0.3)
    assert (speed_m_s, source) == (10.0, "ArduCopter's default, the vehicle did not answer")
    assert 0.3 <= time.monotonic() - started < 1.0
    assert len(copter.of_type("PARAM_REQUEST_READ")) == 1
