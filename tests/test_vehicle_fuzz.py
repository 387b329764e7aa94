"""A fuzzer against `planner sitl` in its own process: random well-formed MAVLink over UDP on 127.0.0.1.

Every message type the vehicle handles, with random fields (NaN, infinities, float32's extremes,
counts up to 65535, random frames, commands, sequence numbers, modes and masks). Asserted: a
COMMAND_ACK for every command (and SET_MODE), a protocol answer for every mission message that
needs one, a PARAM_VALUE for every read or set of a parameter the vehicle has, no traceback in the
vehicle's log, the vehicle alive, and a normal paper-2 flight afterwards (once a ground station
has taken it back: a forced disarm, STABILIZE, default streams and parameters) with the optimal
G = 82. Bounded: FUZZ_EXAMPLES examples (default 150) of up to 8 messages, each answer awaited
at most 2 s of wall time.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
from collections import Counter

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_vehicle import Ground

from twin.vehicle import FORCE_ARM_DISARM, STABILIZE, STREAM_DEFAULT_HZ
from twin.vehicle.params import PARAM_INDEX, PARAMS

PLANNER = [sys.executable, "-m", "planner.cli"]
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "150"))
ANSWER_WAIT_S = 2.0
GCS = (255, mavlink.MAV_COMP_ID_MISSIONPLANNER)  # the fuzzer's ids, as Ground sends them

# The commands the vehicle knows, and some it does not (random ids as well).
KNOWN_COMMANDS = [
    mavlink.MAV_CMD_DO_SET_MODE,
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mavlink.MAV_CMD_MISSION_START,
    mavlink.MAV_CMD_DO_SET_MISSION_CURRENT,
    mavlink.MAV_CMD_DO_CHANGE_SPEED,
    mavlink.MAV_CMD_USER_1,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    mavlink.MAV_CMD_GET_HOME_POSITION,
    mavlink.MAV_CMD_DO_REPOSITION,
]
MISSION_COMMANDS = [
    mavlink.MAV_CMD_NAV_WAYPOINT,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mavlink.MAV_CMD_DO_CHANGE_SPEED,
    mavlink.MAV_CMD_DO_SEND_SCRIPT_MESSAGE,
]

F32_MAX = 3.4028234663852886e38
f32 = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, F32_MAX, -F32_MAX, 1e30]),  # the hostile ones
    st.floats(width=32),
    st.sampled_from([0.0, 1.0, -1.0, 4.0, 6.0, 31010.0, 21196.0, 1e6, -1e9]),
)
u8, u16, u32 = (st.integers(0, (1 << bits) - 1) for bits in (8, 16, 32))
i32 = st.integers(-(1 << 31), (1 << 31) - 1)
target = st.sampled_from([1, 0])  # the vehicle's system id, or broadcast
component = st.sampled_from([mavlink.MAV_COMP_ID_AUTOPILOT1, 0])
command = st.one_of(st.sampled_from(KNOWN_COMMANDS), st.sampled_from(KNOWN_COMMANDS), u16)
mission_command = st.one_of(st.sampled_from(MISSION_COMMANDS), u16)
mission_type = st.one_of(
    st.just(mavlink.MAV_MISSION_TYPE_MISSION), st.just(mavlink.MAV_MISSION_TYPE_FENCE), u8
)
frame = st.one_of(st.sampled_from([0, 3, 5, 6, 2]), u8)
lat_e7 = st.one_of(st.integers(-90 * 10**7, 90 * 10**7), i32)
lon_e7 = st.one_of(st.integers(-180 * 10**7, 180 * 10**7), i32)
seq = st.one_of(st.integers(0, 30), u16)
param_id = st.one_of(
    st.sampled_from(sorted(PARAM_INDEX)),
    st.text("ABCDEFGHIJKLMNOPQRSTUVWXYZ_0123456789", max_size=16),
).map(lambda name: name.encode("ascii"))

messages = st.one_of(
    st.builds(
        mavlink.MAVLink_command_long_message,
        target,
        component,
        command,
        u8,
        f32,
        f32,
        f32,
        f32,
        f32,
        f32,
        f32,
    ),
    st.builds(
        mavlink.MAVLink_command_int_message,
        target,
        component,
        frame,
        command,
        u8,
        u8,
        f32,
        f32,
        f32,
        f32,
        lat_e7,
        lon_e7,
        f32,
    ),
    st.builds(mavlink.MAVLink_set_mode_message, target, u8, st.one_of(st.integers(0, 30), u32)),
    st.builds(
        mavlink.MAVLink_set_position_target_global_int_message,
        u32,
        target,
        component,
        frame,
        u16,
        lat_e7,
        lon_e7,
        *[f32] * 9,
    ),
    st.builds(mavlink.MAVLink_request_data_stream_message, target, component, u8, u16, u8),
    st.builds(
        mavlink.MAVLink_mission_count_message,
        target,
        component,
        st.one_of(st.integers(0, 10), u16),
        mission_type,
    ),
    st.builds(
        mavlink.MAVLink_mission_item_int_message,
        target,
        component,
        seq,
        frame,
        mission_command,
        u8,
        u8,
        f32,
        f32,
        f32,
        f32,
        lat_e7,
        lon_e7,
        f32,
        mission_type,
    ),
    st.builds(
        mavlink.MAVLink_mission_item_message,
        target,
        component,
        seq,
        frame,
        mission_command,
        u8,
        u8,
        *[f32] * 7,
        mission_type,
    ),
    st.builds(mavlink.MAVLink_mission_request_list_message, target, component, mission_type),
    st.builds(mavlink.MAVLink_mission_request_int_message, target, component, seq, mission_type),
    st.builds(mavlink.MAVLink_mission_request_message, target, component, seq, mission_type),
    st.builds(mavlink.MAVLink_mission_clear_all_message, target, component, mission_type),
    st.builds(mavlink.MAVLink_mission_set_current_message, target, component, seq),
    st.builds(mavlink.MAVLink_param_set_message, target, component, param_id, f32, u8),
    st.builds(
        mavlink.MAVLink_param_request_read_message,
        target,
        component,
        param_id,
        st.one_of(st.just(-1), st.integers(-(1 << 15), (1 << 15) - 1)),
    ),
    st.builds(mavlink.MAVLink_param_request_list_message, target, component),
)

# What answers each message by the protocol; a message not listed needs no answer.
MISSION_ANSWERS = {
    "MISSION_COUNT": ("MISSION_REQUEST_INT", "MISSION_ACK"),
    "MISSION_ITEM_INT": ("MISSION_REQUEST_INT", "MISSION_ACK"),
    "MISSION_ITEM": ("MISSION_REQUEST_INT", "MISSION_ACK"),
    "MISSION_REQUEST_LIST": ("MISSION_COUNT", "MISSION_ACK"),
    "MISSION_REQUEST_INT": ("MISSION_ITEM_INT", "MISSION_ACK"),
    "MISSION_REQUEST": ("MISSION_ITEM", "MISSION_ACK"),
    "MISSION_CLEAR_ALL": ("MISSION_ACK",),
}


def expected_answer(message) -> tuple[str, object]:
    """The message types that answer `message`, and a condition on them (None: no answer due)."""
    kind = message.get_type()
    if kind in ("COMMAND_LONG", "COMMAND_INT"):
        return "COMMAND_ACK", lambda m: m.command == message.command
    if kind == "SET_MODE":
        return "COMMAND_ACK", lambda m: m.command == mavlink.MAVLINK_MSG_ID_SET_MODE
    if kind in MISSION_ANSWERS:
        answers = MISSION_ANSWERS[kind]
        return "MISSION", lambda m: m.get_type() in answers
    raw = getattr(message, "param_id", b"")
    name = (raw.decode("ascii") if isinstance(raw, bytes) else raw).split("\x00", 1)[0]
    if kind == "PARAM_SET" and name in PARAM_INDEX and math.isfinite(message.param_value):
        return "PARAM_VALUE", lambda m: m.param_id == name  # an unknown name or a NaN: no answer
    if kind == "PARAM_REQUEST_READ":
        index = message.param_index
        if 0 <= index < len(PARAMS) or (index < 0 and name in PARAM_INDEX):
            return "PARAM_VALUE", lambda m: m.param_index == index if index >= 0 else m.param_id == name
    if kind == "PARAM_REQUEST_LIST":
        return "PARAM_VALUE", lambda m: m.param_index == len(PARAMS) - 1
    return "", None


def answered(ground: Ground, kind: str, condition) -> object:
    """The answer to the message just sent, or None after ANSWER_WAIT_S."""
    deadline = time.monotonic() + ANSWER_WAIT_S
    while time.monotonic() < deadline:
        for index, message in enumerate(ground.inbox):
            if (kind == "MISSION" or message.get_type() == kind) and condition(message):
                del ground.inbox[index]
                return message
        ground.poll()
    return None


def start_sitl(log_path) -> tuple[subprocess.Popen, str]:
    """`planner sitl paper-2` on UDP in its own process, its output (the vehicle's log) to `log_path`."""
    log = open(log_path, "w")
    proc = subprocess.Popen(
        PLANNER + ["sitl", "paper-2", "--listen", "udp:127.0.0.1:0", "--speedup", "100"],
        stdout=log,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        match = re.search(r"listening on (\S+)", log_path.read_text())
        if match:
            return proc, match.group(1)
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(f"planner sitl did not report its endpoint: {log_path.read_text()!r}")


def read_params(ground: Ground) -> dict[str, float]:
    """Every parameter's value, by PARAM_REQUEST_LIST."""
    ground.clear()
    ground.mav.param_request_list_send(1, 1)
    values = ground.collect("PARAM_VALUE", lambda m: m.param_index == len(PARAMS) - 1)
    return {m.param_id: m.param_value for m in values}


def reset_for_a_flight(ground: Ground, params: dict[str, float]) -> None:
    """What a ground station does to take the vehicle back: force a disarm, STABILIZE, default
    streams, the parameters it had before."""
    ground.mav.mission_count_send(1, 1, 0, mavlink.MAV_MISSION_TYPE_MISSION)  # ends an upload in progress
    assert ground.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_ARM_DISARM) == 0
    assert ground.set_mode(STABILIZE) == mavlink.MAV_RESULT_ACCEPTED
    for message_id in STREAM_DEFAULT_HZ:
        assert ground.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, 0) == 0
    # the fuzz's leftovers (a PARAM_REQUEST_LIST's PARAM_VALUEs, of which `answered` took only the
    # last) all came before the acks above: forgotten, so each set below reads its own reply
    ground.clear()
    for name, value in params.items():
        ground.mav.param_set_send(1, 1, name.encode("ascii"), value, PARAMS[PARAM_INDEX[name]].param_type)
        assert ground.expect("PARAM_VALUE", lambda m, name=name: m.param_id == name).param_value == value
    assert read_params(ground) == params


def test_the_reset_reads_each_sets_own_reply_after_a_parameter_stream(tmp_path):
    """A fuzz batch that ends with PARAM_REQUEST_LIST leaves its PARAM_VALUEs in the inbox (the
    fuzz takes only the last): the reset must not read a stale one as the answer to its set."""
    proc, url = start_sitl(tmp_path / "sitl.log")
    try:
        ground = Ground(url)
        params = read_params(ground)
        name = "BATT_LOW_TIMER"
        changed = ground.mav.param_set_encode(
            1, 1, name.encode("ascii"), params[name] + 1, PARAMS[PARAM_INDEX[name]].param_type
        )
        for message in (changed, ground.mav.param_request_list_encode(1, 1)):
            ground.clear()
            ground.mav.send(message)
            assert answered(ground, *expected_answer(message)) is not None
        reset_for_a_flight(ground, params)  # asserts each set's reply, then every value
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.mark.slow
def test_random_well_formed_messages_are_all_answered_and_a_normal_flight_follows(tmp_path):
    log_path = tmp_path / "sitl.log"
    proc, url = start_sitl(log_path)
    sent, due, acks, results, unanswered = Counter(), Counter(), Counter(), Counter(), []
    try:
        ground = Ground(url)
        params = read_params(ground)

        @settings(
            max_examples=EXAMPLES,
            deadline=None,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        @given(st.lists(messages, min_size=1, max_size=8))
        def fuzz(batch):
            for message in batch:
                ground.clear()
                ground.mav.send(message)
                kind = message.get_type()
                sent[kind] += 1
                answer_kind, condition = expected_answer(message)
                if condition is None:
                    continue
                due[kind] += 1
                answer = answered(ground, answer_kind, condition)
                if answer is not None:
                    acks[kind] += 1
                    if answer.get_type() == "COMMAND_ACK":
                        results[mavlink.enums["MAV_RESULT"][answer.result].name] += 1
                else:
                    unanswered.append(message.to_dict())

        started = time.monotonic()
        fuzz()
        fuzz_s = time.monotonic() - started
        ground.heartbeat()
        assert ground.recv("HEARTBEAT", timeout_s=5.0) is not None, "the vehicle stopped beating"
        reset_for_a_flight(ground, params)
        ground.close()
        assert proc.poll() is None, "the vehicle's process died"
        port = url.rsplit(":", 1)[1]
        flight = subprocess.run(
            PLANNER
            + ["fly", "paper-2", "--twin", "--policy", "exact", "--speedup", "100", "--json"]
            + ["--connect", f"udpout:127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=180,
        )
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    log_text = log_path.read_text()
    tracebacks = log_text.count("Traceback")
    summary = json.loads(flight.stdout) if flight.returncode == 0 else {}
    print(
        f"\nfuzz: {sum(sent.values())} messages sent in {fuzz_s:.1f} s ({dict(sent)}); "
        f"{sum(due.values())} due an answer, {sum(acks.values())} answered (COMMAND_ACK {dict(results)}); "
        f"tracebacks in the vehicle's log: {tracebacks}; flight after: G = {summary.get('sum_aoi')}, "
        f"late slots {summary.get('late_slots')}"
    )
    assert tracebacks == 0, log_text[-4000:]
    assert unanswered == [], unanswered[:5]
    assert acks == due and sum(acks.values()) > 0
    assert flight.returncode == 0, flight.stderr[-2000:]
    assert (summary["sum_aoi"], summary["late_slots"]) == (82, [])
