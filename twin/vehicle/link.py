"""The vehicle's MAVLink transport: the listen URL and the socket behind it.

    tcp:HOST:PORT     a TCP server, as SITL's SERIAL0 on 5760: one client at a time, the next
                      one is accepted when it goes.
    udp:HOST:PORT     a UDP listener (`udpin:` too), answering whoever sent the last datagram,
                      as pymavlink's `udpin:` does.
    udpout:HOST:PORT  a UDP sender to a ground station listening there (MAVSDK `udpin://`).
Port 0 binds a free port; `_Link.port` and `_Link.url` give the bound one.
"""

from __future__ import annotations

import socket

from twin.vehicle.conventions import TCP_BUFFER_BYTES


class VehicleError(ValueError):
    """A vehicle that cannot start: bad URL, port in use, bad option. One line, for the user."""


def _parse_url(url: str) -> tuple[str, str, int]:
    kind, _, rest = url.partition(":")
    host, _, port_text = rest.rpartition(":")
    kind = {"udpin": "udp"}.get(kind, kind)
    if kind not in ("tcp", "udp", "udpout") or not host or not port_text.isdigit() or int(port_text) > 65535:
        raise VehicleError(
            f"vehicle URL must be tcp:HOST:PORT, udp:HOST:PORT or udpout:HOST:PORT, got {url!r}"
        )
    if kind == "udpout" and int(port_text) == 0:
        raise VehicleError(f"udpout needs the ground station's port, got {url!r}")
    return kind, host, int(port_text)


class _Link:
    """One MAVLink transport: a TCP server with one client at a time, a UDP listener or a UDP sender.

    `write` is what pymavlink's encoder calls; `generation` changes whenever the peer does, so the
    parser can start afresh.
    """

    def __init__(self, url: str):
        self.kind, host, port = _parse_url(url)
        self.generation = 0
        self._client: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self._out = bytearray()
        try:
            if self.kind == "tcp":
                self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._sock.bind((host, port))
                self._sock.listen(4)
            else:
                self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                if self.kind == "udp":
                    self._sock.bind((host, port))
                else:
                    self._sock.bind(("0.0.0.0", 0))
                    self._peer = (socket.gethostbyname(host), port)
        except OSError as error:
            raise VehicleError(f"cannot open {url}: {error.strerror or error}") from None
        self._sock.setblocking(False)
        self.host = host
        self.port = self._sock.getsockname()[1]
        self._url_port = port if self.kind == "udpout" else self.port

    @property
    def url(self) -> str:
        return f"{self.kind}:{self.host}:{self._url_port}"

    @property
    def connected(self) -> bool:
        return self._client is not None if self.kind == "tcp" else self._peer is not None

    def readers(self) -> list[socket.socket]:
        if self.kind == "tcp":
            return [self._client] if self._client is not None else [self._sock]
        return [self._sock]

    def writers(self) -> list[socket.socket]:
        return [self._client] if self._client is not None and self._out else []

    def read(self, sock: socket.socket) -> bytes:
        """Bytes that arrived on `sock` (possibly none); accepts and drops TCP clients as they come and go."""
        if self.kind == "tcp":
            if sock is self._sock:
                self._accept()
                return b""
            try:
                data = sock.recv(65536)
            except BlockingIOError:
                return b""
            except OSError:
                data = b""
            if not data:
                self._drop_client()
            return data
        try:
            data, address = sock.recvfrom(65536)
        except (BlockingIOError, ConnectionRefusedError):
            return b""  # ICMP port unreachable from a peer that left: keep going
        except OSError:
            return b""
        if self.kind == "udp" and address != self._peer:
            self._peer = address
            self.generation += 1
        return data

    def write(self, buf: bytes) -> None:
        if self.kind == "tcp":
            if self._client is None or len(self._out) + len(buf) > TCP_BUFFER_BYTES:
                return
            self._out += buf
            self.flush()
        elif self._peer is not None:
            try:
                self._sock.sendto(buf, self._peer)
            except OSError:
                pass  # the peer went away; UDP keeps going

    def flush(self) -> None:
        if self._client is None or not self._out:
            return
        try:
            sent = self._client.send(self._out)
        except BlockingIOError:
            return
        except OSError:
            self._drop_client()
            return
        del self._out[:sent]

    def close(self) -> None:
        self._drop_client()
        self._sock.close()

    def _accept(self) -> None:
        try:
            client, _ = self._sock.accept()
        except OSError:
            return
        client.setblocking(False)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = client
        self.generation += 1

    def _drop_client(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
            self._out.clear()
            self.generation += 1
