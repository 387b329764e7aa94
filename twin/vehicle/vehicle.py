"""`EmbeddedVehicle`, composed from its parts, and `run_vehicle`, which runs one until Ctrl-C.

Here: the life cycle (start, stop, the thread's loop), the inbound side of the link (parsing,
dispatch to the mixins' handlers) and the physics step. Time: simulated time runs `speedup` times
faster than wall time, in fixed physics steps of `PHYSICS_STEP_S` simulated seconds, so a flight
comes out the same at any speed-up; beyond `MAX_STEPS_PER_TICK` steps in one tick the host cannot
keep up and simulated time slows instead.
"""

from __future__ import annotations

import logging
import math
import select
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Self, TextIO

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twin.vehicle import kinematics
from twin.vehicle.commands import CommandsMixin
from twin.vehicle.conventions import (
    AUTO,
    CMAC_HEADING_DEG,
    CMAC_ORIGIN,
    HEADING_MIN_SPEED_M_S,
    MAX_STEPS_PER_TICK,
    PHYSICS_STEP_S,
    STABILIZE,
    STREAM_DEFAULT_HZ,
    TICK_WALL_S,
)
from twin.vehicle.executor import ExecutorMixin
from twin.vehicle.failsafe import FailsafeMixin
from twin.vehicle.faults import Fault, FaultsMixin
from twin.vehicle.fence import FENCE, FenceMixin
from twin.vehicle.flight import FlightMixin
from twin.vehicle.kinematics import Limits, PointMass
from twin.vehicle.link import VehicleError, _Link, _parse_url
from twin.vehicle.mission import MissionMixin
from twin.vehicle.params import ParamError, ParamsMixin, check_params, default_params
from twin.vehicle.state import Battery, ScheduleEvent, VehicleSnapshot, _Stream, _VehicleBase
from twin.vehicle.telemetry import TelemetryMixin
from twin.vehicle.wind import Wind, WindError

log = logging.getLogger(__name__)


class EmbeddedVehicle(
    FaultsMixin,
    FenceMixin,
    FailsafeMixin,
    ParamsMixin,
    CommandsMixin,
    MissionMixin,
    ExecutorMixin,
    TelemetryMixin,
    FlightMixin,
    _VehicleBase,
):
    """A simulated ArduCopter on one MAVLink link (see `twin.vehicle`'s docstring for the conventions).

    `start()` opens the link and starts the vehicle's thread; `stop()` ends it; the vehicle is also
    a context manager. Speeds in m/s, accelerations in m/s^2, times in simulated seconds unless
    named `_wall_`. `prearm_failure` makes arming fail with "PreArm: <text>". With
    `schedule_supported=False` MAV_CMD_USER_1 is answered UNSUPPORTED, as stock ArduPilot does.
    With `mission_request_int=False` uploads are driven with the older MISSION_REQUEST.
    `disarm_delay_s` (DISARM_DELAY, simulated seconds; 0 never) disarms a vehicle left armed on the
    ground, but never sooner than `disarm_min_wall_s` of wall time: a ground station whose lost
    acknowledgement costs a 1.5 s retry can still take off at a high speed-up. `on_schedule` is
    called on the vehicle's thread for every schedule command executed.

    The arguments seed the parameter table (`twin.vehicle.params`: speed_m_s is WPNAV_SPEED,
    acceptance_radius_m WPNAV_RADIUS, ...); `params` then sets any parameter by its ArduPilot
    name and units ({"FS_GCS_ENABLE": 1, "SIM_WIND_SPD": 6.0}), as a PARAM_SET would.
    `wind_seed` seeds the turbulence. `faults` are injected
    on purpose (`twin.vehicle.faults`), to test a ground station.
    """

    def __init__(
        self,
        listen_url: str = "tcp:127.0.0.1:5760",
        *,
        origin: tuple[float, float, float] = CMAC_ORIGIN,
        speedup: float = 1.0,
        speed_m_s: float = 10.0,
        accel_m_s2: float = 2.5,
        climb_m_s: float = 2.5,
        descent_m_s: float = 1.5,
        accel_z_m_s2: float = 1.0,
        acceptance_radius_m: float = 1.0,
        battery: Battery = Battery(),
        prearm_failure: str | None = None,
        schedule_supported: bool = True,
        mission_request_int: bool = True,
        disarm_delay_s: float = 10.0,
        disarm_min_wall_s: float = 2.0,
        max_rate_hz: float = 50.0,
        system_id: int = 1,
        on_schedule: Callable[[ScheduleEvent], None] | None = None,
        params: Mapping[str, float] | None = None,
        wind_seed: int = 0,
        faults: Sequence[Fault] = (),
    ):
        _parse_url(listen_url)
        positive = {
            "speedup": speedup,
            "speed_m_s": speed_m_s,
            "accel_m_s2": accel_m_s2,
            "climb_m_s": climb_m_s,
            "descent_m_s": descent_m_s,
            "accel_z_m_s2": accel_z_m_s2,
            "acceptance_radius_m": acceptance_radius_m,
            "max_rate_hz": max_rate_hz,
            "battery.endurance_s": battery.endurance_s,
        }
        for name, value in positive.items():
            if not value > 0.0:
                raise VehicleError(f"{name} must be positive, got {value}")
        if not 1 <= system_id <= 255:
            raise VehicleError(f"system_id must be 1..255, got {system_id}")
        self._url = listen_url
        self.origin = origin
        self.speedup = float(speedup)
        self.limits = Limits(speed_m_s, accel_m_s2, climb_m_s, descent_m_s, accel_z_m_s2)
        self.acceptance_radius_m = acceptance_radius_m
        self.battery = battery
        self.prearm_failure = prearm_failure
        self.schedule_supported = schedule_supported
        self.mission_request_int = mission_request_int
        self.disarm_delay_s = disarm_delay_s
        self.disarm_min_wall_s = disarm_min_wall_s
        self.max_rate_hz = max_rate_hz
        self.system_id = system_id
        self.on_schedule = on_schedule
        self.wind = Wind(seed=wind_seed)
        self._params = default_params(self.limits, acceptance_radius_m, disarm_delay_s, battery.capacity_mah)
        try:
            self._params.update(check_params(params or {}))
            self._apply_params()
        except (ParamError, WindError) as error:
            raise VehicleError(str(error)) from None
        if params is None or "DISARM_DELAY" not in params:
            self.disarm_delay_s = disarm_delay_s  # fractional seconds for tests; the parameter rounds

        self._lock = threading.RLock()  # re-entrant: on_schedule may call snapshot()
        self._stop = threading.Event()
        self._thread = None
        self._link = None
        self._encoder = None
        self._parser = None
        self._generation = -1
        self.bad_packets = 0

        self._time_s = 0.0
        self._body = PointMass()
        self._heading_deg = CMAC_HEADING_DEG
        self._mode = STABILIZE
        self._armed = False
        self._landed = True
        self._on_ground_since_s = 0.0
        self._on_ground_since_wall_s = 0.0
        self._flight_time_s = 0.0
        self._home = (0.0, 0.0)
        self._legs = []
        self._speed_m_s = speed_m_s
        self._schedule_events = []

        self._items = [self._home_item()]
        self._upload = None
        self._mission_state = "stopped"  # AP_Mission: stopped, running or complete
        self._nav_seq = None
        self._nav_item = None
        self._nav_reached_s = None

        self._streams = {message_id: _Stream(hz) for message_id, hz in STREAM_DEFAULT_HZ.items()}
        self._init_failsafes()
        self._init_fence()
        self._handlers = self._message_handlers()
        self._init_faults(list(faults))

    @property
    def port(self) -> int:
        """The local port the vehicle's socket is bound to (for udpout, where replies come back)."""
        if self._link is None:
            raise RuntimeError("the vehicle has not been started")
        return self._link.port

    @property
    def url(self) -> str:
        """The link's URL with the bound port."""
        return self._link.url if self._link is not None else self._url

    @property
    def schedule_events(self) -> list[ScheduleEvent]:
        """Every schedule command executed so far, in order."""
        with self._lock:
            return list(self._schedule_events)

    def snapshot(self) -> VehicleSnapshot:
        """The vehicle's state now."""
        with self._lock:
            return VehicleSnapshot(
                time_s=self._time_s,
                mode=mavutil.mode_mapping_acm[self._mode],
                armed=self._armed,
                landed=self._landed,
                position=self._position(),
                body=self._body,
                battery_remaining=self._battery_remaining(),
                mission_seq=self._nav_seq or 0,
                mission_count=len(self._items),
            )

    def start(self) -> Self:
        """Open the link and start flying in a background thread."""
        if self._thread is not None:
            raise RuntimeError("the vehicle is already running")
        self._link = _Link(self._url)
        self._encoder = mavlink.MAVLink(
            self._link, srcSystem=self.system_id, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1
        )
        self._thread = threading.Thread(
            target=self._run, name=f"embedded-vehicle-{self._link.port}", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the vehicle's thread and close the link."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._link is not None:
            self._link.close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.stop()

    def _run(self) -> None:
        wall_anchor_s = time.monotonic()
        sim_anchor_s = 0.0
        while not self._stop.is_set():
            link = self._open_link
            try:
                readable, writable, _ = select.select(link.readers(), link.writers(), [], TICK_WALL_S)
            except OSError:
                readable, writable = [], []
            with self._lock:
                if writable:
                    link.flush()
                for sock in readable:
                    self._receive(link.read(sock))
                now_wall_s = time.monotonic()
                target_s = sim_anchor_s + (now_wall_s - wall_anchor_s) * self.speedup
                steps = 0
                while self._time_s + PHYSICS_STEP_S <= target_s and steps < MAX_STEPS_PER_TICK:
                    self._physics_step()
                    steps += 1
                if steps == MAX_STEPS_PER_TICK:
                    wall_anchor_s, sim_anchor_s = now_wall_s, self._time_s
                self._send_streams(now_wall_s)
                self._poll_upload(now_wall_s)
                self._poll_fence_upload(now_wall_s)

    def _receive(self, data: bytes) -> None:
        link = self._open_link
        parser = self._parser
        if link.generation != self._generation or parser is None:  # None only before the first call
            self._generation = link.generation
            parser = self._parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            self._upload = None
        if not data:
            return
        try:
            messages = parser.parse_buffer(data) or []
        except Exception:  # robust parsing should not raise; a bug in it must not stop the vehicle
            log.exception("MAVLink parser failed; resetting it")
            self._generation = -1
            return
        for msg in messages:
            try:
                self._dispatch(msg)
            except Exception:
                log.exception("failed to handle %s", msg.get_type())

    def _dispatch(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.bad_packets += 1
            return
        if self._silent:
            return  # rebooting (an injected fault): nobody is listening
        if getattr(msg, "target_system", 0) not in (0, self.system_id):
            return
        handler = self._handlers.get(kind)
        if handler is not None:
            handler(msg)

    def _message_handlers(self) -> dict[str, Callable]:
        def by_type(mission: Callable, fence: Callable) -> Callable:
            return lambda msg: (fence if msg.mission_type == FENCE else mission)(msg)

        return {
            "HEARTBEAT": self._on_heartbeat,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "SET_MODE": self._on_set_mode,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_position_target,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "MISSION_COUNT": by_type(self._on_mission_count, self._on_fence_count),
            "MISSION_ITEM_INT": by_type(self._on_mission_item, self._on_fence_item),
            "MISSION_ITEM": by_type(self._on_mission_item, self._on_fence_item),
            "MISSION_REQUEST_LIST": by_type(self._on_mission_request_list, self._on_fence_request_list),
            "MISSION_REQUEST_INT": by_type(self._on_mission_request, self._on_fence_request),
            "MISSION_REQUEST": by_type(self._on_mission_request, self._on_fence_request),
            "MISSION_CLEAR_ALL": by_type(self._on_mission_clear_all, self._on_fence_clear_all),
            "MISSION_SET_CURRENT": self._on_mission_set_current,
        }

    def _physics_step(self) -> None:
        self._time_s += PHYSICS_STEP_S
        if self._armed and not self._landed and self._legs:
            leg = self._legs[0]
            slow_landing = leg.landing and self._body.up_m <= self.land_alt_low_m
            self.wind.advance(PHYSICS_STEP_S)
            self._body = kinematics.step(
                self._body,
                leg.target,
                self.limits,
                PHYSICS_STEP_S,
                speed_m_s=self._speed_m_s,
                descent_m_s=self.land_speed_m_s if slow_landing else None,
                wind_m_s=None if self.wind.calm else self.wind.velocity_m_s,
            )
            self._flight_time_s += PHYSICS_STEP_S
            body = self._body
            if body.ground_speed_m_s > HEADING_MIN_SPEED_M_S:
                self._heading_deg = math.degrees(math.atan2(body.v_east_m_s, body.v_north_m_s)) % 360.0
            self._follow_legs()
        if self._mode == AUTO and self._mission_state == "running" and self._armed:
            self._run_mission()
        waited_s = self._time_s - self._on_ground_since_s
        waited_wall_s = time.monotonic() - self._on_ground_since_wall_s
        if (
            self._armed
            and self._landed
            and self.disarm_delay_s > 0.0
            and waited_s >= self.disarm_delay_s
            and waited_wall_s >= self.disarm_min_wall_s
        ):
            self._disarm()  # DISARM_DELAY: armed on the ground without taking off
        self._check_fence()
        self._check_failsafes()
        self._faults_tick()


def run_vehicle(
    listen_url: str = "tcp:127.0.0.1:5760",
    speedup: float = 1.0,
    *,
    stop_event: threading.Event | None = None,
    out: TextIO | None = None,
    **options,
) -> None:
    """Run an `EmbeddedVehicle` until Ctrl-C (or `stop_event`), after one line saying where it listens.

    `options` are `EmbeddedVehicle`'s keyword arguments. Raises `VehicleError` with a one-line
    message for a bad URL or option, or a port that cannot be opened.
    """
    out = sys.stdout if out is None else out
    with EmbeddedVehicle(listen_url, speedup=speedup, **options) as vehicle:
        verb = "sending to" if vehicle.url.startswith("udpout:") else "listening on"
        line = f"embedded vehicle {verb} {vehicle.url} (ArduCopter conventions, speed-up {speedup:g}x)"
        print(line, file=out, flush=True)
        try:
            while not (stop_event is not None and stop_event.is_set()):
                time.sleep(0.1)
        except KeyboardInterrupt:
            pass
