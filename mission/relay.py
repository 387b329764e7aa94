"""A lossy UDP relay on 127.0.0.1, for trying MAVLink links that drop packets.

The ground side sends to `relay.port`; the relay forwards each datagram (one MAVLink packet) to
the vehicle and the vehicle's replies back to whoever last sent, dropping each with probability
`loss`, drawn from a seeded generator per direction so a run can be repeated. `blackout(s)` drops
everything both ways for `s` wall seconds: a link that goes down and comes back.
"""

from __future__ import annotations

import random
import selectors
import socket
import threading
import time

POLL_S = 0.05
MAX_DATAGRAM = 65535


class LossyRelay:
    """Forward UDP between a ground station and a vehicle at `vehicle_port`, losing `loss` of packets."""

    def __init__(self, vehicle_port: int, loss: float, seed: int, host: str = "127.0.0.1"):
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss must be in [0, 1), got {loss}")
        self.vehicle_addr = (host, vehicle_port)
        self.loss = loss
        self.forwarded = {"up": 0, "down": 0}
        self.dropped = {"up": 0, "down": 0}
        self._rng = {"up": random.Random(seed), "down": random.Random(seed + 1)}
        self._ground_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._ground_side.bind((host, 0))
        self._vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vehicle_side.bind((host, 0))
        self.port = self._ground_side.getsockname()[1]
        self._ground_addr: tuple[str, int] | None = None
        self._blackout_until = 0.0  # time.monotonic() before which nothing passes
        self.blackouts: list[tuple[float, float]] = []  # (start, end) of each, time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"lossy-relay {self.port}", daemon=True)
        self._thread.start()

    def blackout(self, duration_s: float) -> None:
        """Drop every packet, both ways, for the next `duration_s` wall seconds."""
        start = time.monotonic()
        self._blackout_until = start + duration_s
        self.blackouts.append((start, self._blackout_until))

    def _keep(self, direction: str) -> bool:
        if time.monotonic() < self._blackout_until:
            self.dropped[direction] += 1
            return False
        if self._rng[direction].random() < self.loss:
            self.dropped[direction] += 1
            return False
        self.forwarded[direction] += 1
        return True

    def _run(self) -> None:
        with selectors.DefaultSelector() as selector:
            selector.register(self._ground_side, selectors.EVENT_READ, "up")
            selector.register(self._vehicle_side, selectors.EVENT_READ, "down")
            while not self._stop.is_set():
                for key, _ in selector.select(POLL_S):
                    try:
                        sock: socket.socket = key.fileobj  # type: ignore[assignment]  # registered above
                        data, addr = sock.recvfrom(MAX_DATAGRAM)
                    except OSError:
                        continue  # an ICMP port-unreachable from a peer that is gone
                    if key.data == "up":
                        self._ground_addr = addr
                        if self._keep("up"):
                            self._vehicle_side.sendto(data, self.vehicle_addr)
                    elif self._ground_addr is not None and self._keep("down"):
                        self._ground_side.sendto(data, self._ground_addr)

    def close(self) -> None:
        """Stop relaying and close both sockets."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._ground_side.close()
        self._vehicle_side.close()

    def __enter__(self) -> LossyRelay:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
