"""The shim's MAVLink 2 link: one UDP socket, pymavlink's codec, fault routing.

Like PX4 SITL's offboard link, the vehicle binds a local port and sends to a fixed remote
address (default 127.0.0.1:14540, where MAVSDK listens with ``udpin://127.0.0.1:14540``).
Receiving is bounded: :meth:`MavlinkLink.receive` reads at most ``max_datagrams`` per call,
so a setpoint flood cannot starve the loop (the excess waits in, or overflows, the kernel
buffer, as on a real serial or UDP link).
"""

from __future__ import annotations

import heapq
import itertools
import os
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported anywhere

from pymavlink.dialects.v20 import common as mavlink

from sim.autopilot.faults import LinkFaults

__all__ = ["LinkCounters", "MavlinkLink", "mavlink"]


@dataclass
class LinkCounters:
    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_bad: int = 0
    tx_messages: int = 0
    tx_errors: int = 0
    rx_deferred: int = 0  # datagrams left in the socket because the per-tick budget was used


class MavlinkLink:
    """UDP MAVLink 2 endpoint of the autopilot (system ``system_id``, component 1)."""

    def __init__(
        self,
        *,
        system_id: int,
        component_id: int,
        remote: tuple[str, int],
        local: tuple[str, int] = ("127.0.0.1", 0),
        faults: LinkFaults | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self.remote = remote
        self.local = local
        self.faults = faults or LinkFaults()
        self.clock = clock
        self.counters = LinkCounters()
        self._sock: socket.socket | None = None
        self._tx = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        self._seq = itertools.count()
        self._tx_queue: list[tuple[float, int, bytes]] = []
        self._rx_queue: list[tuple[float, int, bytes]] = []

    # --- lifecycle --------------------------------------------------------------------

    def open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind(self.local)
            sock.setblocking(False)
        except OSError:
            sock.close()
            raise
        self._sock = sock

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self._tx_queue.clear()
        self._rx_queue.clear()

    @property
    def is_open(self) -> bool:
        return self._sock is not None

    @property
    def local_address(self) -> tuple[str, int]:
        if self._sock is None:
            raise RuntimeError("link is not open")
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def mav(self) -> Any:
        """pymavlink encoder (``self.mav.heartbeat_encode(...)``) for this link's ids."""
        return self._tx

    def reset_codec(self) -> None:
        """New sequence numbers and parser state (an autopilot reboot)."""
        self._tx = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True

    # --- sending ----------------------------------------------------------------------

    def send(self, msg: Any) -> None:
        """Encode and send one message (through the tx faults)."""
        data = msg.pack(self._tx)
        now = self.clock()
        release = self.faults.route(now, "tx")
        if release is None:
            return
        if release <= now:
            self._sendto(data)
        else:
            heapq.heappush(self._tx_queue, (release, next(self._seq), data))

    def send_statustext(self, severity: int, text: bytes, msg_id: int) -> None:
        """STATUSTEXT: one message up to 50 characters, else 50-character chunks under
        one MAVLink 2 ``id`` with their ``chunk_seq``."""
        if len(text) <= 50:
            self.send(self.mav.statustext_encode(severity, text))
            return
        for seq, start in enumerate(range(0, len(text), 50)):
            self.send(self.mav.statustext_encode(severity, text[start : start + 50], msg_id, seq))

    def _sendto(self, data: bytes) -> None:
        if self._sock is None:
            return
        try:
            self._sock.sendto(data, self.remote)
            self.counters.tx_messages += 1
        except OSError:
            self.counters.tx_errors += 1

    def flush(self) -> None:
        """Send the delayed datagrams that are due."""
        now = self.clock()
        while self._tx_queue and self._tx_queue[0][0] <= now:
            _, _, data = heapq.heappop(self._tx_queue)
            self._sendto(data)

    def discard_pending(self) -> None:
        """Forget delayed datagrams in both directions (a reboot loses them)."""
        self._tx_queue.clear()
        self._rx_queue.clear()

    # --- receiving --------------------------------------------------------------------

    def wait_readable(self, timeout_s: float) -> bool:
        """Block until a datagram arrives or ``timeout_s`` passes (no busy waiting)."""
        if self._sock is None:
            time.sleep(max(0.0, timeout_s))
            return False
        if timeout_s <= 0.0:
            return False
        r, _, _ = select.select([self._sock], [], [], timeout_s)
        return bool(r)

    def next_release_s(self) -> float | None:
        times = [q[0][0] for q in (self._tx_queue, self._rx_queue) if q]
        return min(times) if times else None

    def receive(self, max_datagrams: int) -> list[Any]:
        """Up to ``max_datagrams`` datagrams from the socket, plus any delayed ones now due,
        decoded into pymavlink messages (bad data counted and dropped)."""
        out: list[Any] = []
        now = self.clock()
        while self._rx_queue and self._rx_queue[0][0] <= now:
            _, _, data = heapq.heappop(self._rx_queue)
            out.extend(self._parse(data))
        if self._sock is None:
            return out
        if max_datagrams <= 0:
            return out
        for _ in range(max_datagrams):
            try:
                data, _addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.counters.rx_bad += 1
                break
            self.counters.rx_datagrams += 1
            release = self.faults.route(now, "rx")
            if release is None:
                continue
            if release > now:
                heapq.heappush(self._rx_queue, (release, next(self._seq), data))
                continue
            out.extend(self._parse(data))
        else:
            if self.wait_readable(1e-6):
                self.counters.rx_deferred += 1
        return out

    def _parse(self, data: bytes) -> list[Any]:
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input even when robust
            self.counters.rx_bad += 1
            return []
        good = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.counters.rx_bad += 1
                continue
            good.append(m)
        self.counters.rx_messages += len(good)
        return good
