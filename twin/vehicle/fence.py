"""The geofence: MAV_MISSION_TYPE_FENCE stored as ArduPilot's AC_PolyFence does, and enforced as AC_Fence.

The protocol is the mission protocol with `mission_type` FENCE (upload, download, clear), with
no HOME at seq 0. The items are inclusion and exclusion polygons
(MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION, param1 = the polygon's vertex count),
inclusion and exclusion circles (MAV_CMD_NAV_FENCE_CIRCLE_*, param1 = radius in m) and the
return point; an upload replaces the stored fence only once it is complete and valid (every
polygon with at least 3 vertices, all of them in a row, every circle with a positive radius):
else MISSION_ACK MAV_MISSION_INVALID and the old fence stays.

Enforcement (Copter::fence_check), when FENCE_ENABLE is 1 and FENCE_TYPE has the polygon bit
(4): the vehicle breaches when it is outside any inclusion area (their intersection, AC_Fence's
default) or inside an exclusion area. A new breach, armed and airborne, says "Polygon fence
breached" (NOTICE) and then takes FENCE_ACTION: 0 report only, 1 RTL (LAND if RTL fails), 2 LAND,
3 SmartRTL (here RTL), 4 BRAKE, 5 SmartRTL or LAND (here LAND); armed on the ground it disarms.
Back inside: "Fence breach cleared". Only the polygon type is flown (no altitude or circle-about-
home fences).

SYS_STATUS (GCS_MAVLINK::update_sensor_status_flags with AC_Fence's sys_status_*): GEOFENCE is
present when the polygon type is on and a fence is stored, enabled when it is also enabled and its
action is not report-only, and healthy unless it is present and breached: so a ground station sees
no breach from a vehicle without a fence.
"""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twin.vehicle.conventions import (
    BRAKE,
    LAND,
    LAT_E7_MAX,
    LON_E7_MAX,
    MISSION_REREQUEST_S,
    MISSION_UPLOAD_TIMEOUT_S,
    RTL,
)
from twin.vehicle.failsafe import FailsafeMixin
from twin.vehicle.items import MissionItem, mission_item_from_float
from twin.vehicle.state import _Upload

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
FENCE_TYPE_POLYGON = 4
MAX_FENCE_ITEMS = 84  # AC_PolyFence_loader on a 4 KiB fence storage holds about this many points
POLYGON_INCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
POLYGON_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_INCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
CIRCLE_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
FENCE_COMMANDS = frozenset(
    {
        mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT,
        POLYGON_INCLUSION,
        POLYGON_EXCLUSION,
        CIRCLE_INCLUSION,
        CIRCLE_EXCLUSION,
    }
)


class _Area:
    """One fence area in the vehicle's ENU frame: a polygon's vertices, or a circle's centre and radius."""

    def __init__(self, inclusion: bool, vertices: list[tuple[float, float]], radius_m: float = 0.0):
        self.inclusion = inclusion
        self.vertices = vertices
        self.radius_m = radius_m

    def contains(self, east_m: float, north_m: float) -> bool:
        if self.radius_m > 0.0:
            centre = self.vertices[0]
            return math.hypot(east_m - centre[0], north_m - centre[1]) <= self.radius_m
        return point_in_polygon((east_m, north_m), self.vertices)


def point_in_polygon(point: tuple[float, float], vertices: list[tuple[float, float]]) -> bool:
    """Whether `point` is inside the polygon `vertices` (ray casting, as AP's Polygon_outside)."""
    x, y = point
    inside = False
    for (x1, y1), (x2, y2) in zip(vertices, vertices[1:] + vertices[:1]):
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def fence_areas_valid(items: list[MissionItem]) -> bool:
    """Every polygon has its declared count (at least 3) of vertices in a row; every circle a radius."""
    index = 0
    while index < len(items):
        item = items[index]
        if item.command in (POLYGON_INCLUSION, POLYGON_EXCLUSION):
            count = round(item.param1)
            run = items[index : index + count]
            if (
                count < 3
                or len(run) < count
                or any(v.command != item.command or round(v.param1) != count for v in run)
            ):
                return False
            index += count
            continue
        if item.command in (CIRCLE_INCLUSION, CIRCLE_EXCLUSION) and not item.param1 > 0.0:
            return False
        index += 1
    return True


class FenceMixin(FailsafeMixin):
    """The FENCE mission type's protocol, the breach check every physics step, and the GEOFENCE flags."""

    _fence_items: list[MissionItem]
    _fence_areas: list[_Area]
    _fence_upload: _Upload | None
    _fence_staged: list[MissionItem]
    _fence_breached: bool

    def _init_fence(self) -> None:
        self._fence_items = []
        self._fence_areas = []
        self._fence_upload = None
        self._fence_staged = []
        self._fence_breached = False

    @property
    def fence_items(self) -> list[MissionItem]:
        """The stored fence, as a download returns it."""
        with self._lock:
            return list(self._fence_items)

    # --- the protocol ---------------------------------------------------------------------------
    def _fence_ack(self, dest: tuple[int, int], result: int) -> None:
        self._mav.mission_ack_send(dest[0], dest[1], result, FENCE)

    def _request_fence_item(self, upload: _Upload) -> None:
        self._mav.mission_request_int_send(upload.src[0], upload.src[1], upload.next_seq, FENCE)
        upload.last_request_s = time.monotonic()

    def _on_fence_count(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self._fence_upload is not None and self._fence_upload.src != src:
            self._fence_ack(src, mavlink.MAV_MISSION_DENIED)
            return
        if msg.count > MAX_FENCE_ITEMS:
            self._fence_ack(src, mavlink.MAV_MISSION_NO_SPACE)
            return
        self._fence_upload = None
        self._fence_staged = []
        if msg.count == 0:
            self._store_fence([])
            self._fence_ack(src, mavlink.MAV_MISSION_ACCEPTED)
            return
        self._fence_upload = _Upload(src, msg.count, time.monotonic())
        self._request_fence_item(self._fence_upload)

    def _on_fence_item(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        upload = self._fence_upload
        if upload is None:
            self._fence_ack(src, mavlink.MAV_MISSION_ERROR)
            return
        if msg.seq != upload.next_seq:
            self._fence_ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        if src != upload.src:
            self._fence_ack(src, mavlink.MAV_MISSION_DENIED)
            return
        if msg.get_type() == "MISSION_ITEM":  # degrees as float, converted as the mission's are
            result, converted = mission_item_from_float(msg)
            if converted is None:  # NaN, infinity or out of range: refused, never a crash
                self._fence_upload = None
                self._fence_ack(src, result)
                return
            x, y = converted.x, converted.y
        else:
            x, y = msg.x, msg.y
        if msg.command not in FENCE_COMMANDS or abs(x) > LAT_E7_MAX or abs(y) > LON_E7_MAX:
            self._fence_upload = None
            self._fence_ack(
                src,
                mavlink.MAV_MISSION_UNSUPPORTED
                if msg.command not in FENCE_COMMANDS
                else mavlink.MAV_MISSION_INVALID,
            )
            return
        self._fence_staged.append(
            MissionItem(
                msg.seq,
                msg.frame,
                msg.command,
                0,
                msg.autocontinue,
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                x,
                y,
                msg.z,
                FENCE,
            )
        )
        upload.last_item_s = time.monotonic()
        upload.next_seq += 1
        if upload.next_seq < upload.count:
            self._request_fence_item(upload)
            return
        self._fence_upload = None
        if not fence_areas_valid(self._fence_staged):
            self._fence_ack(src, mavlink.MAV_MISSION_INVALID)
            return
        self._store_fence(self._fence_staged)
        self._fence_ack(src, mavlink.MAV_MISSION_ACCEPTED)

    def _store_fence(self, items: list[MissionItem]) -> None:
        self._fence_items = list(items)
        areas: list[_Area] = []
        index = 0
        while index < len(items):
            item = items[index]
            if item.command in (POLYGON_INCLUSION, POLYGON_EXCLUSION):
                count = round(item.param1)
                run = items[index : index + count]
                areas.append(
                    _Area(item.command == POLYGON_INCLUSION, [self._enu(v.x * 1e-7, v.y * 1e-7) for v in run])
                )
                index += count
                continue
            if item.command in (CIRCLE_INCLUSION, CIRCLE_EXCLUSION):
                centre = self._enu(item.x * 1e-7, item.y * 1e-7)
                areas.append(_Area(item.command == CIRCLE_INCLUSION, [centre], float(item.param1)))
            index += 1
        self._fence_areas = areas

    def _poll_fence_upload(self, now_wall_s: float) -> None:
        upload = self._fence_upload
        if upload is None:
            return
        if now_wall_s - upload.last_item_s > MISSION_UPLOAD_TIMEOUT_S:
            self._fence_upload = None
            self._fence_ack(upload.src, mavlink.MAV_MISSION_OPERATION_CANCELLED)
        elif now_wall_s - upload.last_request_s > MISSION_REREQUEST_S:
            self._request_fence_item(upload)

    def _on_fence_request_list(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        self._mav.mission_count_send(src[0], src[1], len(self._fence_items), FENCE)

    def _on_fence_request(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.seq >= len(self._fence_items):
            self._fence_ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        item = self._fence_items[msg.seq]
        self._send_item(src, item, as_int=msg.get_type() == "MISSION_REQUEST_INT")

    def _on_fence_clear_all(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        self._fence_upload = None
        self._store_fence([])
        self._fence_ack(src, mavlink.MAV_MISSION_ACCEPTED)

    # --- enforcement ----------------------------------------------------------------------------
    def _fence_present(self) -> bool:
        return bool(round(self._params["FENCE_TYPE"]) & FENCE_TYPE_POLYGON) and bool(self._fence_areas)

    def _fence_enabled(self) -> bool:
        return self._fence_present() and round(self._params["FENCE_ENABLE"]) == 1

    def _outside_fence(self) -> bool:
        east_m, north_m = self._body.east_m, self._body.north_m
        for area in self._fence_areas:
            if area.contains(east_m, north_m) != area.inclusion:
                return True
        return False

    def _arm(self, forced: bool) -> int:
        """AC_Fence's pre-arm check: an enabled fence the vehicle is outside refuses the arming."""
        if not self._armed and not forced and self._fence_enabled() and self._outside_fence():
            self._text(mavlink.MAV_SEVERITY_CRITICAL, "PreArm: Fence: vehicle outside fence")
            return mavlink.MAV_RESULT_FAILED
        return super()._arm(forced)

    def _check_fence(self) -> None:
        breached = self._fence_enabled() and self._outside_fence()
        if breached == self._fence_breached:
            return
        self._fence_breached = breached
        if not breached:
            if not self._landed:
                self._text(mavlink.MAV_SEVERITY_NOTICE, "Fence breach cleared")
            return
        if not self._armed:
            return  # breaches are tracked disarmed, and acted on only when armed
        if not self._landed:
            self._text(mavlink.MAV_SEVERITY_NOTICE, "Polygon fence breached")
        action = round(self._params["FENCE_ACTION"])
        if action == 0:
            return
        if self._landed:
            self._disarm()
            self._send_heartbeat()
        elif action in (1, 3):
            if not self._set_mode(RTL):
                self._set_mode(LAND)
        elif action == 4:
            if not self._set_mode(BRAKE):
                self._set_mode(LAND)
        else:
            self._set_mode(LAND)

    def _sensor_flags(self) -> tuple[int, int, int]:
        present, enabled, health = super()._sensor_flags()
        geofence = mavlink.MAV_SYS_STATUS_GEOFENCE
        if self._fence_present():
            present |= geofence
            if self._fence_enabled() and round(self._params["FENCE_ACTION"]) != 0:
                enabled |= geofence
        if not (self._fence_present() and self._fence_breached):
            health |= geofence
        return present, enabled, health
