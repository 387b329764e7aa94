"""What a flight watches besides its own progress: who has the vehicle, and whether its reports hold.

`Watchdog` follows the vehicle's HEARTBEAT, STATUSTEXT, GLOBAL_POSITION_INT and MISSION_CURRENT for
the whole flight, and the flight loop asks it at every step (`check`) and for every position it
would use (`position`). It raises `VehicleFault`:

- takeover: the mode changed to one the planner did not ask for (a pilot's switch, a failsafe,
  another ground station). Hands off: the planner sends nothing more, and never the mode back.
- disarmed, rebooted (the boot time went back), link-lost (no heartbeat for `LINK_LOST_WALL_S`,
  and none back within `LINK_BACK_WALL_S`): hands off, there is nothing left to command.
- mission-changed: in a mission-mode flight MISSION_CURRENT's item count is no longer the
  uploaded one (cleared, or replaced by another ground station). Hands off: the mission is theirs.
- bad-position: the reported position is no position (latitude or longitude out of range, as
  INT32_MAX "unknown" is), jumps faster than `JUMP_SPEED_M_S`, or freezes (the same report for
  `FREEZE_S` while it says the vehicle moves, or while it stays more than `FREEZE_AWAY_M` from
  the cell the flight sent the vehicle to: a report frozen in a hover). Not hands off: the flight
  holds and lands (`Flight._hold_then_land`); nothing is computed from the bad report.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from contextlib import ExitStack

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.control import GroundLink

LINK_LOST_WALL_S = 3.0  # no heartbeat this long: the link (or the vehicle) is gone
LINK_BACK_WALL_S = 20.0  # how long the planner waits for it to come back
REBOOT_EVIDENCE_WALL_S = 2.0  # after it is back: a position report to read the boot time from
JUMP_SPEED_M_S = 100.0  # faster than any multirotor: a jump, not a flight
JUMP_MIN_M = 100.0  # and farther than a GNSS glitch the arrival radius could absorb
FREEZE_S = 2.0  # vehicle seconds of an identical report that says the vehicle moves
FREEZE_AWAY_M = 5.0  # or that stays this far from the cell the vehicle was sent to
RECENT_TEXT_WALL_S = 2.0  # NOTICE-or-worse STATUSTEXTs this recent explain a mode change
METRES_PER_DEG = 111_320.0
WATCHED = ("HEARTBEAT", "STATUSTEXT", "GLOBAL_POSITION_INT", "MISSION_CURRENT")


class VehicleFault(Exception):
    """The vehicle, not the planner, ended the flight; `hands_off`: the planner must command nothing more."""

    def __init__(self, message: str, *, kind: str, slot: int, hands_off: bool):
        super().__init__(message)
        self.kind = kind
        self.slot = slot
        self.hands_off = hands_off


def _distance_m(lat1_e7: int, lon1_e7: int, lat2_e7: int, lon2_e7: int) -> float:
    """Ground distance between two nearby points (equirectangular: metres matter, not centimetres)."""
    north_m = (lat2_e7 - lat1_e7) * 1e-7 * METRES_PER_DEG
    east_m = (lon2_e7 - lon1_e7) * 1e-7 * METRES_PER_DEG * math.cos(math.radians(lat1_e7 * 1e-7))
    return math.hypot(north_m, east_m)


class Watchdog:
    """Watches one flight's vehicle over `link`; a context manager (its inbox is open inside)."""

    def __init__(self, link: GroundLink, *, note: Callable[[str], None] = print):
        self.link = link
        self.note = note
        self.slot = 0  # the slot being flown, for the reports
        self.airborne = False  # set by the flight once the vehicle is up: a disarm is then a fault
        self._allowed: set[str] = set()  # the modes the planner asked for (empty: not watching yet)
        self._pending: str | None = None
        self._stack = ExitStack()
        self._box = None
        self._last_heartbeat_wall_s = time.monotonic()
        self._texts: deque[tuple[float, str]] = deque(maxlen=8)
        self._boot_ms: int | None = None
        self._good: tuple[int, int, int] | None = None  # lat e7, lon e7, time_boot_ms
        self._same: tuple | None = None
        self._same_since_ms = 0
        # (lat e7, lon e7) of the cell the flight sent the vehicle to: identical reports away from
        # it are a freeze even at zero velocity (a report frozen while the vehicle hovered)
        self.sent_to: tuple[int, int] | None = None
        self._mission_total: int | None = None
        self._silence: tuple[float, float] | None = None  # (wall s without a heartbeat, when it ended)
        self._last_heartbeat_at: float | None = None  # time.time() a heartbeat last arrived

    def __enter__(self) -> Watchdog:
        self._box = self._stack.enter_context(self.link.inbox(WATCHED))
        self._last_heartbeat_wall_s = time.monotonic()
        return self

    def __exit__(self, *exc_info) -> None:
        self._stack.close()
        self._box = None

    # --- what the planner tells it --------------------------------------------------------------
    def expect_mode(self, name: str) -> None:
        """The planner is about to command mode `name`: the old ones stay allowed until `name` shows.

        What came before is read first (a takeover before this command is one); the modes allowed
        until then stay allowed, since heartbeats still on their way may show them."""
        self.check()
        current = self.link.telemetry().mode
        self._allowed |= {name} | ({current} if current else set())
        self._pending = name

    def expect_mission(self, total: int) -> None:
        """The uploaded mission has `total` items after HOME (MISSION_CURRENT.total).

        Called once the upload is acknowledged: what came before it (the old mission) is read first."""
        self._mission_total = None
        self.check()
        self._mission_total = total

    def foreign_mode(self) -> str | None:
        """The vehicle's mode now (its last heartbeat) if the planner did not ask for it, else None."""
        mode = self.link.telemetry().mode
        return mode if self._allowed and mode is not None and mode not in self._allowed else None

    # --- checks -----------------------------------------------------------------------------------
    def _fault(self, kind: str, text: str, *, hands_off: bool = True) -> VehicleFault:
        return VehicleFault(f"slot {self.slot}: {text}", kind=kind, slot=self.slot, hands_off=hands_off)

    def _drain(self, wait_s: float = 0.0) -> list:
        box = self._box
        if box is None:
            return []
        messages, deadline = [], time.monotonic() + wait_s
        while True:
            message = box.get(max(deadline - time.monotonic(), 0.0))
            if message is None:
                return messages
            if message.get_srcSystem() == self.link.target_system:
                messages.append(message)

    def check(self) -> float:
        """Read what came since the last call; VehicleFault if the vehicle is no longer the planner's.

        Returns the wall seconds it waited for a lost link to come back (0 mostly): a caller's own
        wall-clock deadline moves by as much."""
        messages = self._drain()
        waited_s = 0.0
        self._note_silences(messages)
        if any(m.get_type() == "HEARTBEAT" for m in messages):
            self._last_heartbeat_wall_s = time.monotonic()
        elif time.monotonic() - self._last_heartbeat_wall_s > LINK_LOST_WALL_S:
            started = time.monotonic()
            messages += self._wait_for_the_link()
            waited_s = time.monotonic() - started
        self._read(messages)
        return waited_s

    def _note_silences(self, messages: list) -> None:
        """A gap between two heartbeats' arrival longer than LINK_LOST_WALL_S, even one the planner
        spent elsewhere (retrying a command), is a silence a GCS failsafe may have acted on."""
        for message in messages:
            if message.get_type() != "HEARTBEAT":
                continue
            arrived = getattr(message, "_timestamp", None) or time.time()
            if self._last_heartbeat_at is not None and arrived - self._last_heartbeat_at > LINK_LOST_WALL_S:
                self._silence = (arrived - self._last_heartbeat_at, time.monotonic())
            self._last_heartbeat_at = arrived

    def _wait_for_the_link(self) -> list:
        silent_s = time.monotonic() - self._last_heartbeat_wall_s
        self.note(
            f"   slot {self.slot}: no heartbeat for {silent_s:.1f} s: the planner sends nothing and waits"
        )
        started = time.monotonic()
        deadline = started + LINK_BACK_WALL_S
        messages: list = []
        while time.monotonic() < deadline:
            arrived = self._drain(0.2)
            self._note_silences(arrived)
            messages += arrived
            if any(m.get_type() == "HEARTBEAT" for m in messages):
                self._last_heartbeat_wall_s = time.monotonic()
                back_s = silent_s + time.monotonic() - started
                self.note(f"   slot {self.slot}: the heartbeat is back after {back_s:.1f} s")
                messages += self._drain(REBOOT_EVIDENCE_WALL_S)  # a position: its boot time
                return messages
        lost_s = silent_s + LINK_BACK_WALL_S
        raise self._fault("link-lost", f"no heartbeat from the vehicle for {lost_s:.0f} s: the link is lost")

    def _read(self, messages: list) -> None:
        for message in messages:  # a reboot explains a disarm and a mode change: it comes first
            if message.get_type() == "GLOBAL_POSITION_INT":
                ms = message.time_boot_ms
                if self._boot_ms is not None and ms + 1000 < self._boot_ms:
                    raise self._fault(
                        "rebooted",
                        f"the vehicle rebooted (its boot time went from {self._boot_ms / 1000:.1f} s "
                        f"back to {ms / 1000:.1f} s); it is disarmed: the flight is over",
                    )
                self._boot_ms = ms if self._boot_ms is None else max(self._boot_ms, ms)
        for message in messages:
            kind = message.get_type()
            if kind == "STATUSTEXT" and message.severity <= mavlink.MAV_SEVERITY_NOTICE:
                self._texts.append((time.monotonic(), message.text))
            elif kind == "HEARTBEAT":
                self._heartbeat(message)
            elif kind == "MISSION_CURRENT" and self._mission_total is not None:
                if message.total != self._mission_total:
                    now = "no mission" if message.total in (0, 65535) else f"{message.total} items"
                    raise self._fault(
                        "mission-changed",
                        f"the vehicle's mission changed under the planner: {now}, not the "
                        f"{self._mission_total} uploaded (cleared or replaced by another ground "
                        "station); the planner leaves it to them and sends no more commands",
                    )

    def _heartbeat(self, message) -> None:
        armed = bool(message.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        mode = mavutil.mode_string_v10(message)
        if self.airborne and not armed:
            raise self._fault("disarmed", f"the vehicle disarmed in flight (mode {mode}): the flight is over")
        if not self._allowed:
            return
        if mode == self._pending:
            self._allowed, self._pending = {mode}, None
        if mode not in self._allowed:
            recent = [text for at, text in self._texts if time.monotonic() - at <= RECENT_TEXT_WALL_S]
            said = " after the vehicle said " + "; ".join(f'"{t}"' for t in recent[-3:]) if recent else ""
            if self._silence is not None and time.monotonic() - self._silence[1] <= RECENT_TEXT_WALL_S:
                # the failsafe's own text went out while the link was down: say what it most likely was
                said += (
                    f" after {self._silence[0]:.1f} s without a link (ArduCopter's GCS failsafe, "
                    "FS_GCS_ENABLE, acts on a silence longer than FS_GCS_TIMEOUT)"
                )
            asked = " or ".join(sorted(self._allowed))
            raise self._fault(
                "takeover",
                f"the vehicle switched to {mode}{said}, not by the planner (which flew it in {asked}): "
                "a pilot, a failsafe or another ground station has it; the planner sends no more commands",
            )

    def position(self, message) -> None:
        """Check a GLOBAL_POSITION_INT before the flight uses it; VehicleFault (bad-position) if not."""
        lat, lon, ms = message.lat, message.lon, message.time_boot_ms
        if not (abs(lat) <= 90 * 10**7 and abs(lon) <= 180 * 10**7):
            raise self._fault(
                "bad-position",
                f"the vehicle reports no valid position (lat {lat}, lon {lon} in 1e-7 degrees)",
                hands_off=False,
            )
        if self._good is not None:
            good_lat, good_lon, good_ms = self._good
            moved_m = _distance_m(good_lat, good_lon, lat, lon)
            elapsed_s = (ms - good_ms) / 1000.0
            if moved_m > JUMP_MIN_M and (elapsed_s <= 0 or moved_m / elapsed_s > JUMP_SPEED_M_S):
                raise self._fault(
                    "bad-position",
                    f"the reported position jumped {moved_m / 1000:.1f} km in {max(elapsed_s, 0):.1f} s",
                    hands_off=False,
                )
        report = (lat, lon, message.alt, message.relative_alt, message.vx, message.vy, message.vz)
        away_m = 0.0 if self.sent_to is None else _distance_m(lat, lon, *self.sent_to)
        moving = any(report[4:]) or away_m > FREEZE_AWAY_M
        if report != self._same or not moving:
            self._same, self._same_since_ms = report, ms
        elif (ms - self._same_since_ms) / 1000.0 >= FREEZE_S:
            speed_m_s = math.hypot(message.vx, message.vy) / 100.0
            why = (
                f"while it says the vehicle moves at {speed_m_s:.1f} m/s"
                if any(report[4:])
                else f"{away_m:.0f} m from the cell the vehicle was sent to"
            )
            raise self._fault(
                "bad-position",
                f"the reported position froze: unchanged for {(ms - self._same_since_ms) / 1000:.1f} s {why}",
                hands_off=False,
            )
        self._good = (lat, lon, ms)
