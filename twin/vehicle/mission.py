"""The mission protocol, the vehicle's side: upload, download, clear and set current, as ArduPilot does.

The MISSION mission type (the FENCE type: `twin.vehicle.fence`; rally: UNSUPPORTED); seq 0 is the
current home.
An upload asks for each item with MISSION_REQUEST_INT (MISSION_REQUEST with
`mission_request_int=False`), asks again after `MISSION_REREQUEST_S` and cancels after
`MISSION_UPLOAD_TIMEOUT_S` without an item, both wall time: they belong to the link. As in
AP_Mission, an upload that fails keeps the items it had received, and the mission is truncated to
the new count as soon as MISSION_COUNT arrives.
"""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twin.vehicle.conventions import MAX_MISSION_ITEMS, MISSION_REREQUEST_S, MISSION_UPLOAD_TIMEOUT_S
from twin.vehicle.executor import ExecutorMixin
from twin.vehicle.items import MissionItem, mission_item_from_float, stored_mission_item
from twin.vehicle.state import _Upload


class MissionMixin(ExecutorMixin):
    """The MISSION_* message handlers; `_set_current` (the executor's) serves MISSION_SET_CURRENT."""

    def _mission_ack(
        self, dest: tuple[int, int], result: int, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION
    ) -> None:
        self._mav.mission_ack_send(dest[0], dest[1], result, mission_type)

    def _request_item(self, upload: _Upload) -> None:
        mav = self._mav
        send = mav.mission_request_int_send if self.mission_request_int else mav.mission_request_send
        send(upload.src[0], upload.src[1], upload.next_seq, mavlink.MAV_MISSION_TYPE_MISSION)
        upload.last_request_s = time.monotonic()

    def _on_mission_count(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        if self._upload is not None and self._upload.src != src:
            self._mission_ack(src, mavlink.MAV_MISSION_DENIED)
            return
        if msg.count > MAX_MISSION_ITEMS:
            self._mission_ack(src, mavlink.MAV_MISSION_NO_SPACE)
            self._text(mavlink.MAV_SEVERITY_WARNING, f"Only {MAX_MISSION_ITEMS} items are supported")
            return
        del self._items[msg.count :]  # AP_Mission::truncate
        self._upload = None
        if msg.count == 0:
            self._upload_complete(src)
            return
        self._upload = _Upload(src, msg.count, time.monotonic())
        self._request_item(self._upload)

    def _on_mission_item(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        if msg.get_type() == "MISSION_ITEM":
            result, item = mission_item_from_float(msg)
            if item is None:
                self._mission_ack(src, result)
                return
        else:
            item = MissionItem(
                msg.seq,
                msg.frame,
                msg.command,
                msg.current,
                msg.autocontinue,
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                msg.x,
                msg.y,
                msg.z,
                msg.mission_type,
            )
        upload = self._upload
        if upload is None:
            self._mission_ack(src, mavlink.MAV_MISSION_ERROR)
            return
        if item.seq != upload.next_seq:
            self._mission_ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        if src != upload.src:
            self._mission_ack(src, mavlink.MAV_MISSION_DENIED)
            return
        result, stored = stored_mission_item(item)
        if stored is None:
            self._mission_ack(src, result)
            self._upload = None
            return
        if item.seq < len(self._items):
            self._items[item.seq] = stored
        else:
            self._items.append(stored)
        upload.last_item_s = time.monotonic()
        upload.next_seq += 1
        if upload.next_seq == upload.count:
            self._upload = None
            self._upload_complete(src)
        else:
            self._request_item(upload)

    def _upload_complete(self, src: tuple[int, int]) -> None:
        self._text(mavlink.MAV_SEVERITY_INFO, "Flight plan received")
        self._mission_ack(src, mavlink.MAV_MISSION_ACCEPTED)
        stale = self._nav_seq is not None and self._nav_seq >= len(self._items)
        if stale and self._mission_state != "running":
            self._nav_seq, self._nav_item = None, None  # resume from the start of the new mission

    def _poll_upload(self, now_wall_s: float) -> None:
        upload = self._upload
        if upload is None:
            return
        if now_wall_s - upload.last_item_s > MISSION_UPLOAD_TIMEOUT_S:
            self._upload = None
            self._text(mavlink.MAV_SEVERITY_WARNING, "Mission upload timeout")
            self._mission_ack(upload.src, mavlink.MAV_MISSION_OPERATION_CANCELLED)
        elif now_wall_s - upload.last_request_s > MISSION_REREQUEST_S:
            self._request_item(upload)

    def _on_mission_request_list(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
        elif self._upload is not None:
            self._mission_ack(src, mavlink.MAV_MISSION_DENIED)
        else:
            self._mav.mission_count_send(src[0], src[1], len(self._items), mavlink.MAV_MISSION_TYPE_MISSION)

    def _on_mission_request(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        if self._upload is not None:
            self._mission_ack(src, mavlink.MAV_MISSION_DENIED)
            return
        if msg.seq != 0 and msg.seq >= len(self._items):  # HOME can always be read
            self._mav.mission_count_send(src[0], src[1], len(self._items), mavlink.MAV_MISSION_TYPE_MISSION)
            self._mission_ack(src, mavlink.MAV_MISSION_ERROR)
            return
        item = self._home_item() if msg.seq == 0 else self._items[msg.seq]
        self._send_item(src, item, as_int=msg.get_type() == "MISSION_REQUEST_INT")

    def _on_mission_clear_all(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        if self._upload is not None or self._mission_state == "running":
            self._mission_ack(src, mavlink.MAV_MISSION_ERROR)
            return
        self._items = []
        self._nav_seq, self._nav_item, self._mission_state = None, None, "stopped"
        self._mission_ack(src, mavlink.MAV_MISSION_ACCEPTED)

    def _on_mission_set_current(self, msg) -> None:
        self._set_current(msg.seq)  # a message, not a command: MISSION_CURRENT is the only answer
