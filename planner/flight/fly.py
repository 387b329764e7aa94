"""The online planner: a policy flies the mission slot by slot over MAVLink, the twin validating each slot.

Guided mode: each slot, the policy's action in the twin's state becomes the schedule command
(MAV_CMD_USER_1, sent from the cell the UAV is in, as eq. 5 charges it) and a reposition to the
next cell; the slot ends when telemetry shows the vehicle at that cell; the twin then advances
with the cell the vehicle reports. Mission mode: the whole episode is planned in the twin,
uploaded, flown in AUTO, and followed through MISSION_ITEM_REACHED.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.control import CommandRefused, GroundLink, LinkError, wpnav_speed_m_s
from mission.fence import grid_fence
from mission.geo import GeoOrigin, cell_to_geodetic, cell_to_grid_m, geodetic_to_grid_m
from mission.items import waypoint_slots
from mission.params import ParamProtocolError, set_param
from mission.protocol import MissionError, upload_mission
from planner.flight.clock import aoi_seconds, default_slot_seconds
from planner.flight.ferry import MAX_FERRY_M, check_ferry, ferry_distance_m
from planner.flight.plan import grid_origin, plan_mission, route_latlon
from planner.flight.watchdog import VehicleFault, Watchdog
from planner.policies.base import Policy, run_episode
from twin.model import MOVE_DELTAS, MOVES, Model, State

TELEMETRY_HZ = 10.0  # GLOBAL_POSITION_INT rate asked for: a 2 m arrival radius at 10 m/s needs it
TAKEOFF_TOLERANCE_M = 1.0
ARM_ATTEMPTS = 5
# A flight outlives a lost ack: 10 retries fail one command in 10^5 at 20% loss each way, 5 in 500.
FLIGHT_COMMAND_RETRIES = 10
FENCE_TYPE_POLYGON = 4.0  # AC_Fence's FENCE_TYPE bit for polygons (and circles from the fence items)
CLIMB_CHECK_S = 3.0  # vehicle seconds to see a climb after an ambiguous take-off refusal
HOLD_MODE = "BRAKE"  # where the vehicle waits when its position cannot be trusted
HOLD_S = 10.0  # vehicle seconds it holds there before the planner lands it
HOLD_MIN_WALL_S = 1.0


class FlightError(Exception):
    """The flight cannot go on: the message says which slot and why."""


@dataclass(frozen=True)
class FlightOptions:
    """How to fly. Times are the vehicle's (simulated) seconds unless named `_wall_`."""

    mode: str = "guided"  # guided: slot by slot; mission: the whole plan uploaded and flown in AUTO
    arrival_radius_m: float = 2.0  # the vehicle is "at" a cell within this of its centre
    slot_s: float | None = None  # a slot's duration (guided); None: one cell at WPNAV_SPEED + margin
    slot_timeout_s: float = 60.0  # a slot whose cell is not reached after this goes on from where it is
    max_ferry_m: float = MAX_FERRY_M  # refuse a ferry leg from home to the start cell longer than this
    origin: GeoOrigin | None = (
        None  # where cell (0, 0) is centred; None: the start cell at the vehicle's home
    )
    speedup_hint: float = 1.0  # the vehicle's time speed-up, to turn vehicle timeouts into wall time
    fence_margin_m: float | None = 20.0  # the fence is the grid plus this; None: no fence uploaded
    wind: tuple[float, float, float] | None = None  # SIM_WIND_SPD, SIM_WIND_DIR, SIM_WIND_TURB to set


@dataclass
class SlotLog:
    """One flown slot: the twin's state at its beginning, what was decided, what the vehicle did."""

    slot: int
    cell: tuple[int, int]
    action: list
    planned_cell: tuple[int, int]
    flown_cell: tuple[int, int]
    cost: float
    late: bool
    mission_time_s: float  # when it ended (the vehicle's clock)
    started_s: float = 0.0  # when it began


@dataclass
class FlightSummary:
    """The result of a flight: flown G against the twin's prediction for the same policy."""

    sum_aoi: float
    predicted_sum_aoi: float
    late_slots: list[int]
    mission_seconds: float
    route: list[list[int]]  # the cells the vehicle was in: L_u(1) .. L_u(tau + 1)
    schedule_supported: bool
    mode: str
    slot_seconds: float = 0.0  # the slot clock's slot length
    ferry_m: float = 0.0  # the ferry leg flown from home to the start cell (0: none), not charged in G
    route_latlon: list[list[float]] = field(default_factory=list)  # the route's cell centres [lat, lon]
    aoi_seconds: dict[str, dict[str, float]] = field(default_factory=dict)  # {node: {mean, peak}}
    weighted_mean_aoi_s: float = 0.0  # over the slots' flown durations; all on time: G * slot_seconds / tau
    slots: list[SlotLog] = field(default_factory=list)

    def to_json(self) -> dict:
        body = asdict(self)
        body.pop("slots")
        return body


class _Clock:
    """Mission time from the vehicle's GLOBAL_POSITION_INT.time_boot_ms (its simulated clock)."""

    def __init__(self):
        self.start_ms: int | None = None
        self.last_ms = 0

    def update(self, time_boot_ms: int) -> None:
        if self.start_ms is None:
            self.start_ms = time_boot_ms
        self.last_ms = max(self.last_ms, time_boot_ms)

    @property
    def seconds(self) -> float:
        return 0.0 if self.start_ms is None else (self.last_ms - self.start_ms) / 1000.0


class Flight:
    """One flight of `policy` on `model`'s scenario over `link`; `run()` flies it."""

    def __init__(
        self,
        model: Model,
        policy: Policy,
        link: GroundLink,
        options: FlightOptions,
        *,
        seed: int = 0,
        recorder=None,
        log: Callable[[str], None] = print,
    ):
        self.model = model
        self.policy = policy
        self.link = link
        self.options = options
        self.seed = seed
        self.recorder = recorder
        self.log = log
        self.clock = _Clock()
        self.scenario = model.scenario
        self.schedule_supported = True
        self._position_msg = None
        self._origin: GeoOrigin | None = None
        self.slot_s = 0.0  # set by _prepare
        self.ferry_m = 0.0
        self.watchdog = Watchdog(link, note=self._note)

    # --- geometry -----------------------------------------------------------------------------
    @property
    def origin(self) -> GeoOrigin:
        if self._origin is None:
            raise FlightError("the grid has no geodetic origin yet: no position from the vehicle")
        return self._origin

    def _anchor_grid(self) -> None:
        """Place the grid: at the scenario's geo origin, or with the start cell L_i centred on the
        vehicle's home (its position now); measure the ferry from home to L_i."""
        self._wait_position(lambda enu, _: True, timeout_s=5.0)
        msg = self._position_msg
        home = GeoOrigin(msg.lat / 1e7, msg.lon / 1e7, (msg.alt - msg.relative_alt) / 1000.0)
        self._home = home
        start = self.scenario.start
        if self.options.origin is not None:
            self._origin = self.options.origin
        else:
            self._origin = grid_origin(self.scenario, home)
            if self.scenario.geo is None:
                self.log(
                    f"-- Grid anchored: start cell {list(start)} at the vehicle's home "
                    f"({home.lat_deg:.7f}, {home.lon_deg:.7f})"
                )
            else:
                origin = self._origin
                self.log(
                    f"-- Grid anchored at the scenario's geo origin ({origin.lat_deg:.7f}, "
                    f"{origin.lon_deg:.7f}), heading {origin.heading_deg:g} deg"
                )
        self.ferry_m = ferry_distance_m(
            home.lat_deg, home.lon_deg, *cell_to_geodetic(start, self.scenario.cell_size_m, self.origin)
        )
        if self.ferry_m > self.options.arrival_radius_m:
            check_ferry(self.ferry_m, self.options.max_ferry_m, start)
            self.log(f"   the start cell {list(start)} is {self.ferry_m:.1f} m from home: a ferry leg first")
        else:  # the vehicle takes off at the start cell: no ferry leg
            self.ferry_m = 0.0

    def _start_clock(self) -> None:
        """The slot length: as given, or one cell at the vehicle's WPNAV_SPEED plus a settling margin."""
        if self.options.slot_s is not None:
            self.slot_s = self.options.slot_s
            self.log(f"-- Slot clock: {self.slot_s:g} s a slot (--slot-seconds)")
        else:
            speed_m_s, source = wpnav_speed_m_s(self.link)
            self.slot_s = default_slot_seconds(self.scenario.cell_size_m, speed_m_s)
            self.log(
                f"-- Slot clock: {self.slot_s:g} s a slot: one {self.scenario.cell_size_m:g} m cell at "
                f"WPNAV_SPEED {speed_m_s:g} m/s ({source}) plus the ramps and settling"
            )
        if self.options.mode == "mission":
            self.log(
                "   note: in mission mode AUTO flies the waypoints back to back: the slot length is nominal"
            )

    def _enu_of(self, msg) -> tuple[float, float, float]:
        if self._origin is None:  # before the grid is anchored positions are only relative
            return 0.0, 0.0, msg.relative_alt / 1000.0
        x_m, y_m = geodetic_to_grid_m(msg.lat / 1e7, msg.lon / 1e7, self._origin)
        return x_m, y_m, msg.relative_alt / 1000.0  # along the grid's axes (east, north at heading 0)

    def _cell_of_enu(self, east_m: float, north_m: float) -> tuple[int, int]:
        c, g = self.scenario.cell_size_m, self.scenario.grid_size
        return (min(max(round(east_m / c), 0), g - 1), min(max(round(north_m / c), 0), g - 1))

    def _distance_to_cell_m(self, enu: tuple[float, float, float], cell: tuple[int, int]) -> float:
        x_m, y_m = cell_to_grid_m(cell, self.scenario.cell_size_m)
        return math.hypot(enu[0] - x_m, enu[1] - y_m)

    def _wall_timeout_s(self, vehicle_s: float) -> float:
        return vehicle_s / self.options.speedup_hint + 5.0

    # --- telemetry ----------------------------------------------------------------------------
    def _wait_position(
        self, until: Callable[[tuple[float, float, float], float], bool], timeout_s: float
    ) -> tuple[tuple[float, float, float] | None, bool]:
        """Follow GLOBAL_POSITION_INT until `until(enu, elapsed_vehicle_s)`; (last enu, reached)."""
        start_ms = None
        wall_deadline = time.monotonic() + self._wall_timeout_s(timeout_s)
        last = None if self._position_msg is None else self._enu_of(self._position_msg)
        with self.link.inbox(("GLOBAL_POSITION_INT",)) as box:
            while time.monotonic() < wall_deadline:
                wall_deadline += self.watchdog.check()  # the time a lost link took is not the slot's
                msg = box.get(0.5)
                if msg is None or msg.get_srcSystem() != self.link.target_system:
                    continue
                self.watchdog.position(msg)  # nothing is computed from a report it refuses
                self._position_msg = msg
                self.clock.update(msg.time_boot_ms)
                start_ms = msg.time_boot_ms if start_ms is None else start_ms
                elapsed_s = (msg.time_boot_ms - start_ms) / 1000.0
                last = self._enu_of(msg)
                if until(last, elapsed_s):
                    return last, True
                if elapsed_s > timeout_s:
                    return last, False
        if last is None:
            raise LinkError(
                f"no position from the vehicle at {self.link.url} for {self._wall_timeout_s(timeout_s):.0f} s"
            )
        return last, False

    def _battery_pct(self) -> float | None:
        battery = self.link.telemetry().battery
        return None if battery is None or battery.remaining_pct is None else float(battery.remaining_pct)

    def _note(self, text: str) -> None:
        """A line for the user and an event in the recording (the watchdog's reports)."""
        self.log(text)
        self._event(text.strip(), level="WARN")

    def _event(self, text: str, level: str = "INFO") -> None:
        if self.recorder is not None:
            self.recorder.log_event(text, level=level, mission_time_s=self.clock.seconds)

    # --- phases -------------------------------------------------------------------------------
    def _prepare(self) -> None:
        self.log(f"-- Connected to system {self.link.target_system} at {self.link.url}")
        try:
            self.link.request_message_interval(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, TELEMETRY_HZ)
        except (LinkError, CommandRefused) as exc:  # the vehicle's default rate still serves
            self.log(f"   note: position rate not set ({exc}); flying on the vehicle's default rate")
        self._anchor_grid()
        self._start_clock()
        if self.options.wind is not None:
            self._set_wind(self.options.wind)
        if self.options.fence_margin_m is not None:
            self._upload_fence(self.options.fence_margin_m)

    def _set_param(self, name: str, value: float, param_type: int = mavlink.MAV_PARAM_TYPE_REAL32) -> float:
        link = self.link
        return set_param(link, link.target_system, link.target_component, name, value, param_type).value

    def _set_wind(self, wind: tuple[float, float, float]) -> None:
        """SITL's wind parameters, set over MAVLink: the embedded vehicle and ArduPilot SITL have them."""
        speed_m_s, from_deg, turbulence_m_s = wind
        try:
            for name, value in (
                ("SIM_WIND_SPD", speed_m_s),
                ("SIM_WIND_DIR", from_deg),
                ("SIM_WIND_TURB", turbulence_m_s),
            ):
                self._set_param(name, value)
        except ParamProtocolError as exc:
            raise FlightError(f"--wind: {exc}; only a simulated vehicle has SIM_WIND_* parameters") from None
        self.log(f"-- Wind: {speed_m_s:g} m/s from {from_deg:g} deg, turbulence {turbulence_m_s:g} m/s")
        self._event(f"wind {speed_m_s:g} m/s from {from_deg:g} deg, turbulence {turbulence_m_s:g} m/s")

    def _upload_fence(self, margin_m: float) -> None:
        """Before arming: the grid plus `margin_m` as an inclusion fence (with a ferry leg: the hull of
        the grid and home), FENCE_TYPE = 4, FENCE_ENABLE = 1.

        FENCE_TYPE 4 is the polygon alone: ArduCopter's default 7 adds a 100 m altitude ceiling and
        a 300 m circle about home, which a flight at h = 100 m over a 1 km grid would breach.
        A vehicle that refuses the fence or has no such parameters flies on without one, said once.
        """
        scenario, link = self.scenario, self.link
        home = (self._home.lat_deg, self._home.lon_deg) if self.ferry_m > 0.0 else None  # the ferry inside
        items = grid_fence(scenario.grid_size, scenario.cell_size_m, self.origin, margin_m, home)
        try:
            upload_mission(
                link,
                items,
                link.target_system,
                link.target_component,
                mission_type=mavlink.MAV_MISSION_TYPE_FENCE,
            )
            self._set_param("FENCE_TYPE", FENCE_TYPE_POLYGON, mavlink.MAV_PARAM_TYPE_INT8)
            self._set_param("FENCE_ENABLE", 1.0, mavlink.MAV_PARAM_TYPE_INT8)
        except (MissionError, ParamProtocolError) as exc:
            self.log(f"   note: no fence ({exc}); flying without one")
            self._event(f"no fence: {exc}", level="WARN")
            return
        self.log(
            f"-- Fence: the grid plus {margin_m:g} m ({len(items)} vertices), "
            "FENCE_TYPE = 4, FENCE_ENABLE = 1"
        )
        self._event(f"fence uploaded: the grid plus {margin_m:g} m, enabled")

    def _arm(self) -> None:
        self.log("-- GUIDED, arming")
        self.watchdog.expect_mode("GUIDED")
        self.link.set_mode("GUIDED")
        self.link.arm()
        self._event("armed in GUIDED")

    def _armed_then(self, start: Callable[[], None], what: str) -> None:
        """Arm and `start` the flight; again if the vehicle disarmed itself in between.

        A copter armed on the ground disarms after DISARM_DELAY (10 s; a tenth of a second at
        100x), which one lost acknowledgement and its 1.5 s retry can outlast.
        """
        for attempt in range(1, ARM_ATTEMPTS + 1):
            self._arm()
            try:
                start()
                return
            except CommandRefused as refusal:
                # telemetry lags a heartbeat behind, so the refusal itself is the evidence
                if attempt == ARM_ATTEMPTS or refusal.result != mavlink.MAV_RESULT_FAILED:
                    raise
            self.log(f"   {what} refused, the vehicle may have disarmed on the ground: arming again")

    def _send_takeoff(self) -> None:
        try:
            self.link.takeoff(self.scenario.height_m)
        except CommandRefused:
            # a retry after a lost acknowledgement is refused by a vehicle already climbing
            _, climbing = self._wait_position(
                lambda enu, _: enu[2] > TAKEOFF_TOLERANCE_M, timeout_s=CLIMB_CHECK_S
            )
            if not climbing:
                raise

    def _take_off(self) -> None:
        height_m = self.scenario.height_m
        self.log(f"-- Taking off to {height_m:g} m")
        self._armed_then(self._send_takeoff, "take-off")
        _, reached = self._wait_position(
            lambda enu, _: abs(enu[2] - height_m) <= TAKEOFF_TOLERANCE_M, timeout_s=height_m * 2
        )
        if not reached:
            raise FlightError(f"take-off: the vehicle did not reach {height_m:g} m")
        self.watchdog.airborne = True
        self._event(f"took off to {height_m:g} m")

    def _land(self) -> None:
        self.log("-- Landing at the final cell")
        self.watchdog.expect_mode("LAND")
        self.link.land()
        self._event("landing")

    def _flown_move(self, state: State, flown_cell: tuple[int, int], slot: int) -> int:
        """The move index that took the UAV from s(n)'s cell to the cell the vehicle reports."""
        delta = (flown_cell[0] - state.cell[0], flown_cell[1] - state.cell[1])
        if delta in MOVE_DELTAS:
            return MOVE_DELTAS.index(delta)
        raise FlightError(
            f"slot {slot}: the vehicle is in cell {list(flown_cell)}, not next to "
            f"{list(state.cell)}: no move of the model gets there in one slot"
        )

    def _twin_step(self, state: State, move: int, node: int, slot: int) -> tuple[State, float]:
        action = self.model.encode_action(MOVES[move], node)
        reason = self.model.why_infeasible(state, action)
        if reason is not None:
            raise FlightError(f"slot {slot}: the flown slot is infeasible in the twin: {reason}")
        return self.model.step(state, action, check=False)

    # --- guided -------------------------------------------------------------------------------
    def _fly_guided(self, predicted: float) -> FlightSummary:
        model = self.model
        state = model.initial_state()
        states, slots, late = [state], [], []
        self.policy.reset(model, self.seed)
        total = 0.0
        while not model.done(state):
            n = state.slot
            if model.arrived(state):  # data collection is over: the remaining slots only age
                state, cost = model.step(state, model.encode_action("I", 0))
                total += cost
                states.append(state)
                continue
            slot_start_ms = self.clock.last_ms  # the previous slot's end: the commands' time counts
            slot_started_s = self.clock.seconds
            action = self.policy.act(state)
            move, node = model.decode_action(action)
            planned = model.cell_of(model.next_cell[model.cell_index(state.cell), move])
            self.watchdog.slot = n
            self.watchdog.check()  # the last look before commanding: is the vehicle still ours?
            if node:
                self._schedule(node, n)
            lat, lon = cell_to_geodetic(planned, self.scenario.cell_size_m, self.origin)
            try:  # never with CHANGE_MODE: a vehicle someone else switched out of GUIDED stays so
                self.link.reposition(lat, lon, self.scenario.height_m, change_mode=False)
            except CommandRefused:
                self.watchdog.check()  # refused because someone else has it: report that instead
                raise
            self.watchdog.sent_to = (round(lat * 1e7), round(lon * 1e7))
            try:
                enu, reached, on_time = self._fly_slot(planned, slot_start_ms)
            finally:
                self.watchdog.sent_to = None
            flown = self._cell_of_enu(enu[0], enu[1]) if enu is not None else state.cell
            if not reached:
                self._late(n, enu, planned, flown)
            elif not on_time:
                self._overran(n, planned)
            if not on_time:
                late.append(n)
            flown_move = self._flown_move(state, flown, n)
            next_state, cost = self._twin_step(state, flown_move, node, n)
            total += cost
            slots.append(
                SlotLog(
                    slot=n,
                    cell=state.cell,
                    action=model.action_label(action),
                    planned_cell=planned,
                    flown_cell=flown,
                    cost=cost,
                    late=not on_time,
                    mission_time_s=self.clock.seconds,
                    started_s=slot_started_s,
                )
            )
            if self.recorder is not None:
                self.recorder.log_slot(
                    state,
                    model.encode_action(MOVES[flown_move], node),
                    cost,
                    total,
                    mission_time_s=self.clock.seconds,
                    vehicle_enu_m=enu,
                    vehicle_battery_pct=self._battery_pct(),
                    slot_s=self.slot_s,
                )
            self._progress(state, action, flown, total)
            state = next_state
            states.append(state)
        return self._summary(states, slots, late, predicted)

    def _fly_slot(self, planned: tuple[int, int], slot_start_ms: int):
        """Wait for the slot's end: the vehicle at `planned` and the slot time, counted from
        `slot_start_ms` on the vehicle's clock, up. (last position, reached the cell, on time:
        reached within the slot time)."""
        opts = self.options
        reached_at: list[float] = []
        overran = False

        def done(enu, _) -> bool:
            nonlocal overran
            elapsed_s = (self._position_msg.time_boot_ms - slot_start_ms) / 1000.0
            if not reached_at and self._distance_to_cell_m(enu, planned) <= opts.arrival_radius_m:
                reached_at.append(elapsed_s)
            # late: seen away from the cell once the slot time is up (positions come as sampled)
            overran = overran or (not reached_at and elapsed_s >= self.slot_s)
            return bool(reached_at) and elapsed_s >= self.slot_s

        enu, ended = self._wait_position(done, timeout_s=max(opts.slot_timeout_s, self.slot_s))
        return enu, ended, ended and not overran

    def _overran(self, slot: int, planned: tuple[int, int]) -> None:
        self.log(f"   slot {slot}: late: cell {list(planned)} reached after the {self.slot_s:g} s slot time")
        self._event(f"slot {slot}: late, cell {list(planned)} reached after the slot time", level="WARN")

    def _ferry(self) -> None:
        """Fly from home to the start cell before slot 1 (not charged in G)."""
        if not self.ferry_m:
            return
        start = self.scenario.start
        self.log(f"-- Ferry: {self.ferry_m:.1f} m to the start cell {list(start)}")
        lat, lon = cell_to_geodetic(start, self.scenario.cell_size_m, self.origin)
        self.link.reposition(lat, lon, self.scenario.height_m, change_mode=False)
        timeout_s = self._ferry_timeout_s()
        _, reached = self._wait_position(
            lambda enu, _: self._distance_to_cell_m(enu, start) <= self.options.arrival_radius_m,
            timeout_s=timeout_s,
        )
        if not reached:
            raise FlightError(
                f"ferry: the vehicle did not reach the start cell {list(start)} in {timeout_s:.0f} s"
            )
        self._event(f"ferried {self.ferry_m:.1f} m to the start cell {list(start)}")

    def _ferry_timeout_s(self) -> float:
        # the slot clock's legs take slot_s per cell: the ferry is allowed as long, and twice
        return (
            2.0 * self.slot_s * max(1.0, self.ferry_m / self.scenario.cell_size_m)
            + self.options.slot_timeout_s
        )

    def _late(self, slot: int, enu, planned: tuple[int, int], flown: tuple[int, int]) -> None:
        telemetry = self.link.telemetry()
        if not telemetry.armed:
            raise FlightError(f"slot {slot}: the vehicle disarmed (mode {telemetry.mode})")
        self.log(
            f"   slot {slot}: late: the vehicle is {self._distance_to_cell_m(enu, planned):.1f} m "
            f"from cell {list(planned)} after {self.options.slot_timeout_s:g} s"
        )
        self._event(f"slot {slot}: late, vehicle in cell {list(flown)}", level="WARN")

    def _schedule(self, node: int, slot: int) -> None:
        if self.schedule_supported:
            result = self.link.send_schedule(node, slot)
            if result == mavlink.MAV_RESULT_UNSUPPORTED:
                self.schedule_supported = False
                self.log(
                    "   note: the vehicle answers MAV_CMD_USER_1 UNSUPPORTED (as stock ArduPilot "
                    "does); the twin applies the schedule on its own from now on"
                )
                self._event("schedule command UNSUPPORTED by the vehicle", level="WARN")
            else:
                self._event(f"slot {slot}: MAV_CMD_USER_1 node {node} ACCEPTED")

    def _progress(self, state: State, action: int, flown: tuple[int, int], total: float) -> None:
        move, node = self.model.decode_action(action)
        what = f"schedule node {node}" if node else "no update"
        self.log(
            f"slot {state.slot:>3}/{self.model.tau}  {str(state.cell):<8} {MOVES[move]} -> "
            f"{str(flown):<8} {what:<15} G so far {total:<8.6g} t = {self.clock.seconds:6.1f} s"
        )

    # --- mission ------------------------------------------------------------------------------
    def _fly_mission(self, predicted: float, plan: list[int]) -> FlightSummary:
        model = self.model
        # upload before arming: a copter armed on the ground disarms itself after DISARM_DELAY
        mission = plan_mission(model, plan, self.origin)
        route, schedule, items, arrival = mission.route, mission.schedule, mission.items, mission.slots
        self.log(f"-- Uploading the mission: {len(items)} items for {arrival} slots")
        upload_mission(self.link, items, self.link.target_system, self.link.target_component)
        self.watchdog.expect_mission(len(items) - 1)  # MISSION_CURRENT.total leaves HOME out
        self._event(f"mission uploaded ({len(items)} items)")
        seq_to_slot = waypoint_slots(items)
        slot_to_seq = {slot: seq for seq, slot in seq_to_slot.items()}
        self.log("-- AUTO")
        self._armed_then(self._start_auto, "AUTO")
        state, states, slots, late, total = model.initial_state(), [model.initial_state()], [], [], 0.0
        with self.link.inbox(("MISSION_ITEM_REACHED", "MISSION_CURRENT", "GLOBAL_POSITION_INT")) as box:
            if self.ferry_m:  # AUTO ferries to slot 1's waypoint, L_i
                self.log(f"-- Ferry: {self.ferry_m:.1f} m to the start cell {list(route[0])}")
                _, ferried = self._follow_reached(box, slot_to_seq[1], route[0], self._ferry_timeout_s())
                if not ferried:
                    raise FlightError(f"ferry: the vehicle did not reach the start cell {list(route[0])}")
            else:  # slot 1 starts at L_i at height, after the take-off, as in guided mode
                self._follow_reached(box, slot_to_seq[1], route[0])
            slot_started_s = self.clock.seconds
            for n in range(1, arrival + 1):
                self.watchdog.slot = n
                target_seq = slot_to_seq.get(n + 1)
                enu, reached = self._follow_reached(box, target_seq, route[n])
                flown = self._cell_of_enu(enu[0], enu[1])
                if not reached:
                    self._late(n, enu, route[n], flown)
                    late.append(n)
                node = schedule[n - 1]
                next_state, cost = self._twin_step(state, self._flown_move(state, flown, n), node, n)
                total += cost
                slots.append(
                    SlotLog(
                        slot=n,
                        cell=state.cell,
                        action=model.action_label(plan[n - 1]),
                        planned_cell=route[n],
                        flown_cell=flown,
                        cost=cost,
                        late=not reached,
                        mission_time_s=self.clock.seconds,
                        started_s=slot_started_s,
                    )
                )
                slot_started_s = self.clock.seconds
                if self.recorder is not None:
                    self.recorder.log_slot(
                        state,
                        plan[n - 1],
                        cost,
                        total,
                        mission_time_s=self.clock.seconds,
                        vehicle_enu_m=enu,
                        vehicle_battery_pct=self._battery_pct(),
                        slot_s=self.slot_s,  # nominal: AUTO flies the waypoints back to back
                    )
                self._progress(state, plan[n - 1], flown, total)
                state = next_state
                states.append(state)
        while not model.done(state):
            state, _ = model.step(state, model.encode_action("I", 0))
            states.append(state)
        return self._summary(states, slots, late, predicted)

    def _start_auto(self) -> None:
        self.watchdog.expect_mode("AUTO")
        self.link.set_mode("AUTO")
        _, moving = self._wait_position(lambda enu, _: enu[2] > TAKEOFF_TOLERANCE_M, timeout_s=30.0)
        if moving:
            self.watchdog.airborne = True
        else:
            telemetry = self.link.telemetry()
            if not telemetry.armed:
                raise CommandRefused(
                    "AUTO: the vehicle disarmed before taking off",
                    command=0,
                    result=mavlink.MAV_RESULT_FAILED,
                    statustext=(),
                )
            raise FlightError("AUTO: the vehicle did not take off within 30 s")

    def _follow_reached(
        self, box, target_seq: int | None, cell: tuple[int, int], timeout_s: float | None = None
    ):
        """Wait until the slot's next waypoint is reached (or, for the last slot, the vehicle is at it).

        Reached means MISSION_ITEM_REACHED for it or a later item, or MISSION_CURRENT past it.
        """
        opts = self.options
        timeout_s = opts.slot_timeout_s if timeout_s is None else timeout_s
        start_ms = None
        wall_deadline = time.monotonic() + self._wall_timeout_s(timeout_s)
        enu = None if self._position_msg is None else self._enu_of(self._position_msg)
        while time.monotonic() < wall_deadline:
            wall_deadline += self.watchdog.check()
            msg = box.get(0.5)
            if msg is None or msg.get_srcSystem() != self.link.target_system:
                continue
            if msg.get_type() == "GLOBAL_POSITION_INT":
                self.watchdog.position(msg)
                self._position_msg = msg
                self.clock.update(msg.time_boot_ms)
                start_ms = msg.time_boot_ms if start_ms is None else start_ms
                enu = self._enu_of(msg)
                at_cell = self._distance_to_cell_m(enu, cell) <= opts.arrival_radius_m
                if target_seq is None and at_cell:
                    return enu, True
                if (msg.time_boot_ms - start_ms) / 1000.0 > timeout_s:
                    return enu, False
            elif target_seq is not None and (
                msg.seq > target_seq or (msg.seq == target_seq and msg.get_type() == "MISSION_ITEM_REACHED")
            ):
                # a lost MISSION_ITEM_REACHED is made up for by MISSION_CURRENT moving past the item
                if self._position_msg is not None:
                    enu = self._enu_of(self._position_msg)
                # the reached report can precede the next position message: the waypoint is the cell
                if enu is None or self._distance_to_cell_m(enu, cell) > self.scenario.cell_size_m / 2:
                    enu = (*cell_to_grid_m(cell, self.scenario.cell_size_m), self.scenario.height_m)
                return enu, True
        if enu is None:
            raise LinkError(f"no position from the vehicle at {self.link.url}")
        return enu, False

    # --- the whole flight ---------------------------------------------------------------------
    def _summary(self, states, slots, late, predicted) -> FlightSummary:
        sum_aoi = self.model.sum_aoi_of_states(states)
        if self.recorder is not None:
            enu = None if self._position_msg is None else self._enu_of(self._position_msg)
            self.recorder.log_final(
                states[-1], sum_aoi, mission_time_s=self.clock.seconds, vehicle_enu_m=enu, slot_s=self.slot_s
            )
        weights = [node.weight for node in self.scenario.nodes]
        durations_s = [slot.mission_time_s - slot.started_s for slot in slots]  # the slots flown
        per_node, weighted_s = aoi_seconds(states, weights, self.model.tau, self.slot_s, durations_s)
        return FlightSummary(
            sum_aoi=sum_aoi,
            predicted_sum_aoi=predicted,
            late_slots=late,
            mission_seconds=self.clock.seconds,
            route=[list(s.cell) for s in states],
            mode=self.options.mode,
            schedule_supported=self.schedule_supported,
            slot_seconds=self.slot_s,
            ferry_m=self.ferry_m,
            route_latlon=route_latlon(self.scenario, [s.cell for s in states], self.origin),
            aoi_seconds={str(m): asdict(a) for m, a in per_node.items()},
            weighted_mean_aoi_s=weighted_s,
            slots=slots,
        )

    def run(self) -> FlightSummary:
        """Fly the whole episode; on any failure or Ctrl-C the vehicle is told to land."""
        predicted, plan = run_episode(self.model, self.policy, seed=self.seed)
        self.log(
            f"-- {self.scenario.name}: policy {self.policy.name} predicts G = {predicted:.6g} "
            f"in the twin; flying in {self.options.mode} mode"
        )
        if self.recorder is not None:
            self._event(f"policy {self.policy.name} predicts G = {predicted:.6g}")
        airborne = False
        try:
            with self.watchdog:
                self._prepare()
                if self.recorder is not None:
                    self.recorder.log_map(self.origin, plan)
                if self.options.mode == "mission":
                    airborne = True
                    summary = self._fly_mission(predicted, plan)
                else:
                    self._take_off()
                    airborne = True
                    self._ferry()
                    summary = self._fly_guided(predicted)
                if self.options.mode == "guided":
                    self._land()
                else:
                    self.log("-- Landing: the mission's last item")
        except VehicleFault as fault:
            self._event(f"flight stopped: {fault}", level="ERROR")
            if fault.hands_off:
                self.log(f"-- Stopped: {fault.kind}; the planner sends the vehicle no more commands")
            elif airborne:
                self._hold_then_land(fault)
            raise
        except BaseException as exc:
            self._event(f"flight stopped: {exc or type(exc).__name__}", level="ERROR")
            foreign = self.watchdog.foreign_mode()
            if foreign is not None:  # a pilot or a failsafe has it: landing it is not the planner's call
                self.log(f"-- Stopped: the vehicle is in {foreign}, not the planner's; no command sent")
            elif airborne or self.link.telemetry().armed:
                self._emergency_land()
            raise
        if self.recorder is not None:
            self.recorder.log_event(f"flown G = {summary.sum_aoi:.6g}, predicted {predicted:.6g}")
        return summary

    def _hold_then_land(self, fault: VehicleFault) -> None:
        """Bad telemetry: hold in HOLD_MODE for HOLD_S, then land where it is; a takeover meanwhile wins."""
        self.log(f"-- {fault}: holding in {HOLD_MODE} for {HOLD_S:g} s, then landing")
        with self.watchdog:
            self.watchdog.expect_mode(HOLD_MODE)
            try:
                self.link.set_mode(HOLD_MODE)
            except (LinkError, CommandRefused) as exc:
                self.log(f"   could not switch the vehicle to {HOLD_MODE}: {exc}")
            deadline = time.monotonic() + max(HOLD_S / self.options.speedup_hint, HOLD_MIN_WALL_S)
            while time.monotonic() < deadline:
                self.watchdog.check()  # a pilot who takes over now keeps the vehicle
                time.sleep(0.05)
            self.watchdog.expect_mode("LAND")
            self._emergency_land()

    def _emergency_land(self) -> None:
        self.log("-- Stopping: telling the vehicle to land")
        try:
            self.link.set_mode("LAND")
        except Exception as exc:  # the flight already failed; say so, and keep the first error
            self.log(f"   could not switch the vehicle to LAND: {exc}")


def fly(
    model: Model,
    policy: Policy,
    link: GroundLink,
    options: FlightOptions = FlightOptions(),
    *,
    seed: int = 0,
    recorder=None,
    log: Callable[[str], None] = print,
) -> FlightSummary:
    """Fly `policy` on `model`'s scenario over `link` (see `Flight`)."""
    return Flight(model, policy, link, options, seed=seed, recorder=recorder, log=log).run()
