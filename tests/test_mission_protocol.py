"""mission.protocol: the mission protocol client against fake vehicles and MAVSDK, over UDP on 127.0.0.1."""

import socket
import threading
import time

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.mission_raw_server import MissionRawServer, MissionRawServerResult
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.channel import use_mavlink2
from mission.items import MissionItem, build_mission, from_message, to_message
from mission.protocol import MissionError, clear_mission, download_mission, upload_mission
from mission.relay import LossyRelay

VEHICLE = (1, 1)  # system, component
FAST = dict(item_timeout_s=0.05, retries=5)
LOSSY_TIMEOUT_S = 0.02


def eventually(condition, timeout_s=2.0):
    """Whether `condition()` holds within `timeout_s`: for what the vehicle thread does after a reply."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def mission_of(slots):
    """A `build_mission` mission of 2 * slots + 2 items: along the rows, every slot but the last scheduled."""
    route = [(n % 11, n // 11) for n in range(slots + 1)]
    schedule = [1 + n % 3 for n in range(slots - 1)] + [0]
    return build_mission(route, schedule, 100.0, 100.0)


class FakeVehicle:
    """The mission side of a vehicle, ArduPilot-like, on its own thread with pymavlink on 127.0.0.1.

    request_type: which request it sends for items (ArduPilot: MISSION_REQUEST).
    rerequest_after_s: how long it waits for an item before asking again (ArduPilot: 1 s).
    ask_twice: an item seq it asks for a second time after receiving it.
    refuse_seq: an item seq it cannot store: the upload ends with MISSION_ACK UNSUPPORTED.
    give_up_after: an item seq after which it drops its first transfer silently, as MAVSDK does
    once its retries are spent.
    cancel_after: an item seq after which its first `cancels` transfers end with MISSION_ACK
    OPERATION_CANCELLED, as ArduPilot's upload timeout (8 s without an item) does.
    deaf: it asks for items but never takes one in.
    lost_acks: how many transfers it completes, keeping the mission, without sending MISSION_ACK.
    Out-of-order items get MISSION_ACK INVALID_SEQUENCE and the transfer goes on, as on ArduPilot.
    """

    def __init__(
        self,
        *,
        request_type="MISSION_REQUEST_INT",
        rerequest_after_s=0.05,
        ask_twice=None,
        refuse_seq=None,
        give_up_after=None,
        cancel_after=None,
        cancels=1,
        deaf=False,
        lost_acks=0,
        mission=(),
    ):
        self.conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=VEHICLE[0], source_component=VEHICLE[1]
        )
        use_mavlink2(self.conn)
        self.port = self.conn.port.getsockname()[1]
        self.request_type = request_type
        self.rerequest_after_s = rerequest_after_s
        self.ask_twice = ask_twice
        self.refuse_seq = refuse_seq
        self.give_up_after = give_up_after
        self.cancel_after, self.cancels = cancel_after, cancels
        self.lost_acks = lost_acks
        self.deaf = deaf
        self.mission = list(mission)
        self.received = []  # the type of every message from the ground, in order
        self.requests = []  # the seq of every request sent
        self.acks_from_ground = []
        self.uploads = 0
        self._receiving = None  # the items of an upload in progress
        self._expected = 0
        self._asked_twice = False
        self._last_request_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()

    def _send(self, message):
        self.conn.mav.send(message)

    def _request(self, seq):
        gcs = self._ground
        if self.request_type == "MISSION_REQUEST":
            self._send(mavlink.MAVLink_mission_request_message(*gcs, seq, 0))
        else:
            self._send(mavlink.MAVLink_mission_request_int_message(*gcs, seq, 0))
        self.requests.append(seq)
        self._last_request_s = time.monotonic()

    def _ack(self, result):
        self._send(mavlink.MAVLink_mission_ack_message(*self._ground, result, 0))

    def _run(self):
        while not self._stop.is_set():
            message = self.conn.recv_match(blocking=True, timeout=0.01)
            waited_s = time.monotonic() - self._last_request_s
            if self._receiving is not None and waited_s > self.rerequest_after_s:
                self._request(self._expected)
            if message is None or message.get_type() == "BAD_DATA":
                continue
            self._ground = (message.get_srcSystem(), message.get_srcComponent())
            self.received.append(message.get_type())
            getattr(self, "_on_" + message.get_type().lower(), lambda m: None)(message)

    def _on_mission_count(self, message):
        self._receiving, self._expected, self._asked_twice = [None] * message.count, 0, False
        if message.count == 0:
            self._complete()
        else:
            self._request(0)

    def _complete(self):
        self.mission, self._receiving = self._receiving, None
        self.uploads += 1
        if self.lost_acks > 0:
            self.lost_acks -= 1
        else:
            self._ack(mavlink.MAV_MISSION_ACCEPTED)

    def _on_mission_item_int(self, message):
        if self._receiving is None or self.deaf:
            return  # a late duplicate after the transfer: ArduPilot ignores it too
        if message.seq != self._expected:
            self._ack(mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        if message.seq == self.refuse_seq:
            self._receiving = None
            self._ack(mavlink.MAV_MISSION_UNSUPPORTED)
            return
        self._receiving[message.seq] = from_message(message)
        if message.seq == self.give_up_after and self.uploads == 0:
            self._receiving, self.give_up_after = None, None
            return
        if message.seq == self.cancel_after and self.cancels > 0:
            self._receiving, self.cancels = None, self.cancels - 1
            self._ack(mavlink.MAV_MISSION_OPERATION_CANCELLED)
            return
        if message.seq == self.ask_twice and not self._asked_twice:
            self._asked_twice = True
        else:
            self._expected += 1
        if self._expected == len(self._receiving):
            self._complete()
        else:
            self._request(self._expected)

    def _on_mission_request_list(self, message):
        self._send(mavlink.MAVLink_mission_count_message(*self._ground, len(self.mission), 0))

    def _on_mission_request_int(self, message):
        if message.seq < len(self.mission):
            self._send(to_message(self.mission[message.seq], *self._ground))

    def _on_mission_ack(self, message):
        self.acks_from_ground.append(message.type)

    def _on_mission_clear_all(self, message):
        self.mission = []
        self._ack(mavlink.MAV_MISSION_ACCEPTED)


@pytest.fixture
def ground():
    conn = mavutil.mavlink_connection("udpout:127.0.0.1:9", source_system=255, source_component=190)
    yield conn
    conn.close()


def connect(port):
    return mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)


@pytest.fixture
def vehicle_factory():
    made = []

    def make(**kwargs):
        vehicle = FakeVehicle(**kwargs)
        made.append(vehicle)
        return vehicle

    yield make
    for vehicle in made:
        vehicle.close()


@pytest.fixture
def link_to():
    conns = []

    def make(port):
        conn = connect(port)
        conns.append(conn)
        return conn

    yield make
    for conn in conns:
        conn.close()


@pytest.mark.parametrize("request_type", ["MISSION_REQUEST_INT", "MISSION_REQUEST"])
def test_upload_answers_either_request_with_mission_item_int(vehicle_factory, link_to, request_type):
    vehicle = vehicle_factory(request_type=request_type)
    items = mission_of(10)
    upload_mission(link_to(vehicle.port), items, *VEHICLE, **FAST)
    assert vehicle.mission == items
    assert vehicle.requests == list(range(len(items)))
    assert vehicle.received == ["MISSION_COUNT"] + ["MISSION_ITEM_INT"] * len(items)


def test_upload_answers_an_item_asked_for_twice(vehicle_factory, link_to):
    vehicle = vehicle_factory(ask_twice=3)
    items = mission_of(5)
    upload_mission(link_to(vehicle.port), items, *VEHICLE, **FAST)
    assert vehicle.mission == items
    assert vehicle.requests == [0, 1, 2, 3, 3, *range(4, len(items))]


def test_upload_of_an_empty_mission_is_a_count_of_zero(vehicle_factory, link_to):
    vehicle = vehicle_factory(mission=mission_of(2))
    upload_mission(link_to(vehicle.port), [], *VEHICLE, **FAST)
    assert vehicle.mission == []
    assert vehicle.received == ["MISSION_COUNT"]


def test_an_unsupported_item_is_a_mission_error_with_the_result_name(vehicle_factory, link_to):
    vehicle = vehicle_factory(refuse_seq=4)
    with pytest.raises(MissionError, match="^vehicle refused the mission: MAV_MISSION_UNSUPPORTED$"):
        upload_mission(link_to(vehicle.port), mission_of(5), *VEHICLE, **FAST)
    assert vehicle.requests == [0, 1, 2, 3, 4]


def test_upload_resends_the_count_when_no_request_comes(vehicle_factory, link_to):
    vehicle = vehicle_factory()
    conn = link_to(vehicle.port)
    expected = "^mission upload failed: no request for item 0 from the vehicle after 3 retries$"
    with pytest.raises(MissionError, match=expected):
        upload_mission(conn, mission_of(2), 7, 1, item_timeout_s=0.05, retries=3)  # nobody is system 7
    assert vehicle.received == ["MISSION_COUNT"] * 4


def test_upload_restarts_when_the_acknowledgement_is_lost(vehicle_factory, link_to):
    vehicle = vehicle_factory(lost_acks=1)
    items = mission_of(3)
    upload_mission(link_to(vehicle.port), items, *VEHICLE, ack_timeout_s=0.1, **FAST)
    assert (vehicle.uploads, vehicle.mission) == (2, items)
    assert vehicle.received.count("MISSION_COUNT") == 2


@pytest.mark.parametrize(
    "script, items_before_restart",
    [
        ({"give_up_after": 2}, 3),  # it falls silent: the ground waits, then restarts
        # ArduPilot cancels an upload after 8 s without an item (a lossy link): the ground restarts it
        ({"cancel_after": 1}, 2),
    ],
    ids=["falls-silent", "cancels"],
)
def test_upload_restarts_when_the_vehicle_gives_up_mid_transfer(
    vehicle_factory, link_to, script, items_before_restart
):
    vehicle = vehicle_factory(**script)
    items = mission_of(3)
    upload_mission(link_to(vehicle.port), items, *VEHICLE, ack_timeout_s=0.05, item_timeout_s=0.05, retries=3)
    assert (vehicle.uploads, vehicle.mission) == (1, items)
    first_try = ["MISSION_COUNT"] + ["MISSION_ITEM_INT"] * items_before_restart
    assert vehicle.received == first_try + ["MISSION_COUNT"] + ["MISSION_ITEM_INT"] * len(items)


def test_upload_cancelled_on_every_restart_gives_up_saying_so(vehicle_factory, link_to):
    vehicle = vehicle_factory(cancel_after=0, cancels=100)
    expected = (
        r"^mission upload failed: the vehicle cancelled it \(MAV_MISSION_OPERATION_CANCELLED\) "
        r"after 2 restarts$"
    )
    with pytest.raises(MissionError, match=expected):
        upload_mission(
            link_to(vehicle.port), mission_of(2), *VEHICLE, ack_timeout_s=0.05, item_timeout_s=0.05, retries=2
        )
    assert vehicle.received.count("MISSION_COUNT") == 3


def test_upload_gives_up_after_as_many_restarts_as_retries(vehicle_factory, link_to):
    vehicle = vehicle_factory(lost_acks=100)
    expected = "^mission upload failed: no MISSION_ACK from the vehicle after 2 restarts$"
    with pytest.raises(MissionError, match=expected):
        upload_mission(
            link_to(vehicle.port), mission_of(2), *VEHICLE, ack_timeout_s=0.05, item_timeout_s=0.05, retries=2
        )
    assert vehicle.received.count("MISSION_COUNT") == 3


def test_upload_to_a_vehicle_that_asks_forever_ends_within_its_budget(vehicle_factory, link_to):
    vehicle = vehicle_factory(deaf=True, rerequest_after_s=0.01)
    start_s = time.monotonic()
    with pytest.raises(MissionError, match=r"^mission upload failed: not complete after 0\.3 s$"):
        upload_mission(link_to(vehicle.port), mission_of(1)[:2], *VEHICLE, ack_timeout_s=0.05, retries=1)
    assert time.monotonic() - start_s < 1.0


def test_upload_items_must_be_numbered_from_zero(link_to):
    items = mission_of(2)[1:]
    with pytest.raises(ValueError, match="mission item 0 has seq 1: items must be numbered 0, 1, 2, ..."):
        upload_mission(link_to(9), items, *VEHICLE)


def test_download_reads_every_item_and_acknowledges(vehicle_factory, link_to):
    items = mission_of(10)
    vehicle = vehicle_factory(mission=items)
    assert download_mission(link_to(vehicle.port), *VEHICLE, **FAST) == items
    assert eventually(lambda: vehicle.acks_from_ground)
    requests = ["MISSION_REQUEST_INT"] * len(items)
    assert vehicle.received == ["MISSION_REQUEST_LIST", *requests, "MISSION_ACK"]
    assert vehicle.acks_from_ground == [mavlink.MAV_MISSION_ACCEPTED]


def test_download_of_an_empty_mission_is_empty(vehicle_factory, link_to):
    vehicle = vehicle_factory()
    assert download_mission(link_to(vehicle.port), *VEHICLE, **FAST) == []


def test_download_without_a_vehicle_says_what_did_not_come(link_to):
    with pytest.raises(MissionError, match="^no MISSION_COUNT from the vehicle after 2 retries$"):
        download_mission(link_to(9), *VEHICLE, item_timeout_s=0.02, retries=2)


def test_clear_empties_the_mission(vehicle_factory, link_to):
    vehicle = vehicle_factory(mission=mission_of(3))
    clear_mission(link_to(vehicle.port), *VEHICLE, ack_timeout_s=0.5)
    assert vehicle.mission == []


def test_100_items_go_up_and_down_intact_when_20_percent_of_packets_are_lost_each_way(
    vehicle_factory, link_to
):
    items = mission_of(49)
    assert len(items) == 100
    vehicle = vehicle_factory(rerequest_after_s=LOSSY_TIMEOUT_S)
    with LossyRelay(vehicle.port, loss=0.2, seed=3) as relay:
        conn = link_to(relay.port)
        # 10 retries, not the spec's 5: a download exchange fails 36% of the time, 6 in a row for
        # 1 item in 460, so 5 retries fail about one 100-item download in five.
        upload_mission(conn, items, *VEHICLE, item_timeout_s=LOSSY_TIMEOUT_S, ack_timeout_s=0.1, retries=10)
        assert vehicle.mission == items
        assert download_mission(conn, *VEHICLE, item_timeout_s=LOSSY_TIMEOUT_S, retries=10) == items
    assert relay.dropped["up"] > 0.1 * relay.forwarded["up"]
    assert relay.dropped["down"] > 0.1 * relay.forwarded["down"]


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class MavsdkVehicle:
    """MAVSDK (libcmavsdk) playing the autopilot with its mission_raw_server, listening on 127.0.0.1."""

    def __init__(self):
        self.port = free_udp_port()
        self.sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
        self.sdk.add_any_connection(f"udpin://127.0.0.1:{self.port}")
        self.server = MissionRawServer(self.sdk.server_component())
        self.incoming = []
        self.arrived = threading.Event()
        self.server.subscribe_incoming_mission(self._on_incoming)

    def _on_incoming(self, result, plan, _user_data):
        items = [
            MissionItem(
                seq=i.seq,
                frame=i.frame,
                command=i.command,
                current=i.current,
                autocontinue=i.autocontinue,
                param1=i.param1,
                param2=i.param2,
                param3=i.param3,
                param4=i.param4,
                x=i.x,
                y=i.y,
                z=i.z,
            )
            for i in plan.mission_items
        ]
        self.incoming.append((result, items))
        self.arrived.set()

    def close(self):
        self.sdk.destroy()


@pytest.fixture
def mavsdk_vehicle():
    vehicle = MavsdkVehicle()
    yield vehicle
    vehicle.close()


def test_mavsdk_mission_raw_server_receives_the_uploaded_mission_intact(mavsdk_vehicle, link_to):
    items = mission_of(10)
    conn = link_to(mavsdk_vehicle.port)
    upload_mission(conn, items, *VEHICLE)
    assert mavsdk_vehicle.arrived.wait(5.0)
    assert mavsdk_vehicle.incoming == [(MissionRawServerResult.SUCCESS, items)]


def test_mavsdk_mission_raw_server_gives_the_mission_back(mavsdk_vehicle, link_to):
    items = mission_of(10)
    conn = link_to(mavsdk_vehicle.port)
    upload_mission(conn, items, *VEHICLE)
    assert download_mission(conn, *VEHICLE) == items
