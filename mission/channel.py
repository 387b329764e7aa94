"""The message channel that the mission protocol and the vehicle commands run over.

A `Channel` sends MAVLink messages and opens inboxes: an inbox collects the messages of the
types it names from the moment it is opened, so a reply that comes before the sender starts
waiting is not lost. `DirectChannel` is one on a bare pymavlink connection, read in the caller's
thread; `mission.control.GroundLink` is one with a reader thread.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from contextlib import AbstractContextManager, contextmanager
from typing import Protocol

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink


class Inbox(Protocol):
    """Messages of the types an inbox was opened for, in order of arrival."""

    def get(self, timeout_s: float) -> mavlink.MAVLink_message | None:
        """The next message, or None once `timeout_s` has passed without one."""


class Channel(Protocol):
    """Where MAVLink messages go out and come in."""

    source_system: int
    source_component: int

    def send(self, message: mavlink.MAVLink_message) -> None:
        """Send one message."""

    def inbox(self, msg_types: Collection[str]) -> AbstractContextManager[Inbox]:
        """An inbox for the messages of `msg_types`, open for the `with` block."""


def use_mavlink2(conn: mavutil.mavfile) -> None:
    """Make a pymavlink connection send MAVLink 2 (ArduPilot dialect) from the first packet.

    pymavlink starts in MAVLink 1, which drops the `mission_type` extension fields, and switches
    only once it hears a MAVLink 2 packet, by changing the process environment; this does the same
    switch for this one connection, up front.
    """
    if conn.WIRE_PROTOCOL_VERSION == mavlink.WIRE_PROTOCOL_VERSION and isinstance(conn.mav, mavlink.MAVLink):
        return
    old = conn.mav
    conn.mav = mavlink.MAVLink(conn, srcSystem=conn.source_system, srcComponent=conn.source_component)
    conn.mav.robust_parsing = old.robust_parsing
    conn.WIRE_PROTOCOL_VERSION = mavlink.WIRE_PROTOCOL_VERSION


class _DirectInbox:
    def __init__(self, conn: mavutil.mavfile, msg_types: Collection[str]):
        self.conn = conn
        self.msg_types = list(msg_types)

    def get(self, timeout_s: float) -> mavlink.MAVLink_message | None:
        return self.conn.recv_match(type=self.msg_types, blocking=True, timeout=max(timeout_s, 0.0))


class DirectChannel:
    """A `Channel` on a pymavlink connection that nothing else reads meanwhile."""

    def __init__(self, conn: mavutil.mavfile):
        use_mavlink2(conn)
        self.conn = conn
        self.source_system = conn.source_system
        self.source_component = conn.source_component

    def send(self, message: mavlink.MAVLink_message) -> None:
        self.conn.mav.send(message)

    @contextmanager
    def inbox(self, msg_types: Collection[str]) -> Iterator[Inbox]:
        yield _DirectInbox(self.conn, msg_types)


def channel_of(conn: mavutil.mavfile | Channel) -> Channel:
    """`conn` as a `Channel`: a bare pymavlink connection gets a `DirectChannel`."""
    if isinstance(conn, mavutil.mavfile):
        return DirectChannel(conn)
    return conn
