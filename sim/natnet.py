"""The simulator's mocap as OptiTrack Motive streams it: a NatNet 4.0 server on loopback.

A lab with OptiTrack runs Motive, which streams rigid-body poses over NatNet (UDP). So that
the path from a vendor protocol to the service (``companion mocap``, which reads it with
the ``motioncapture`` package's OptiTrack client, not with code of ours) is flown end to end
without Motive, this module serves the simulator's mocap samples the way Motive does, after
the packet layout NaturalPoint documents in the NatNet SDK ("NatNet: Data Packet Format",
the SDK's ``PacketClient.cpp``), version 4.0 (Motive 3.0's):

Command socket (``NAT_*`` message ids, little-endian ``uint16 id, uint16 payload bytes``):

* ``NAT_CONNECT`` (0) -> ``NAT_SERVERINFO`` (1): application name (256 bytes), its version
  and NatNet's (4 bytes each: 4.0.0.0), the high-resolution clock's frequency (uint64
  ticks/s), the data port (uint16), a multicast flag (uint8) and group (4 bytes). The
  sender is remembered as a client of the data stream.
* ``NAT_REQUEST_MODELDEF`` (4) -> ``NAT_MODELDEF`` (5): one rigid-body description per body
  (type 1; name, id, parent -1, offset 0, no markers).
* ``NAT_KEEPALIVE`` (10): the client is kept; ``NAT_DISCONNECT`` (9): it is forgotten;
  ``NAT_REQUEST`` (2, a string command): ``NAT_RESPONSE`` (3) with status 0; anything else
  ``NAT_UNRECOGNIZED_REQUEST`` (100).

Data (``NAT_FRAMEOFDATA``, 7), one packet per mocap sample: frame number; no marker sets,
no legacy markers; the rigid bodies (id, position m, quaternion x y z w, mean marker error,
params bit 0 "tracked"); no skeletons, labeled markers, force plates or devices; timecode 0;
the frame's timestamp (s since the server started, float64); the three high-resolution
timestamps (camera mid-exposure = the sample's measurement time, camera data received,
transmit = now, in clock ticks); frame params 0; end-of-data tag 0.

Delivery. Motive multicasts to 239.255.42.99 or sends unicast to each connected client.
This server only ever sends **unicast to the address of a client that connected** (on
loopback: 127.0.0.1), at the data port it announced; multicast groups are not routed on
Linux's loopback interface, and no test sends to an address off this machine. It still
announces multicast (group :data:`MULTICAST_GROUP`, Motive's default), because
``motioncapture``'s client refuses a server that does not: that client binds the data port
on the interface it is given (``interface_ip``, 127.0.0.1 here) and joins the group there,
so the unicast frames reach it.

Poses are in the frame the simulator's publisher is asked for; Motive's default is y-up
(:class:`companion.frames.MocapFrame` ``yup``), what ``python -m sim run --mocap-format natnet``
uses. A body the mocap model drops is simply absent from the frame, as a body Motive cannot
track is sent with its tracked flag clear (:meth:`NatNetServer.send_frame` ``tracked``).
"""

from __future__ import annotations

import logging
import socket
import struct
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_FRAMEOFDATA = 7
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

NATNET_VERSION = (4, 0, 0, 0)
APP_VERSION = (3, 0, 0, 0)
APP_NAME = b"companion sim (NatNet)"
#: Motive's default multicast group: announced, never sent to (module docstring).
MULTICAST_GROUP = (239, 255, 42, 99)
#: Ticks per second of the high-resolution timestamps (Windows' QueryPerformanceCounter rate).
CLOCK_HZ = 10_000_000
MAX_PACKET_BYTES = 65503

_HEADER = struct.Struct("<HH")
_SERVER_INFO = struct.Struct("<256s4B4BQHB4B")
_RIGID_BODY = struct.Struct("<i3f4ffh")
_FRAME_TAIL = struct.Struct("<IIdQQQh")


@dataclass(frozen=True, slots=True)
class RigidBodyPose:
    """One body in one frame: its NatNet id, position (m) and quaternion (w, x, y, z) in the
    server's frame, and whether it was tracked."""

    body_id: int
    p_m: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]
    tracked: bool = True


def _packet(message_id: int, payload: bytes) -> bytes:
    if len(payload) > MAX_PACKET_BYTES - _HEADER.size:
        raise ValueError(f"NatNet payload of {len(payload)} bytes does not fit one packet")
    return _HEADER.pack(message_id, len(payload)) + payload


def server_info(data_port: int) -> bytes:
    """The ``NAT_SERVERINFO`` reply to a connect (module docstring)."""
    payload = _SERVER_INFO.pack(
        APP_NAME, *APP_VERSION, *NATNET_VERSION, CLOCK_HZ, data_port, 1, *MULTICAST_GROUP
    )
    return _packet(NAT_SERVERINFO, payload)


def model_definitions(bodies: Sequence[tuple[int, str]]) -> bytes:
    """``NAT_MODELDEF``: a rigid-body description (type 1) per ``(id, name)``."""
    parts = [struct.pack("<i", len(bodies))]
    for body_id, name in bodies:
        raw = name.encode()
        if b"\0" in raw or not raw or len(raw) > 255:
            raise ValueError(f"rigid body name {name!r}: 1-255 bytes, no NUL")
        parts.append(struct.pack("<i", 1) + raw + b"\0")
        # id, parent id (-1: none), offset from the parent (0), marker count (0)
        parts.append(struct.pack("<ii3fi", body_id, -1, 0.0, 0.0, 0.0, 0))
    return _packet(NAT_MODELDEF, b"".join(parts))


def frame_of_data(
    frame_number: int,
    bodies: Sequence[RigidBodyPose],
    *,
    timestamp_s: float,
    mid_exposure_ticks: int,
    received_ticks: int,
    transmit_ticks: int,
) -> bytes:
    """``NAT_FRAMEOFDATA`` in NatNet 4.0's layout (module docstring)."""
    parts = [struct.pack("<iii", frame_number, 0, 0)]  # frame, marker sets, legacy markers
    parts.append(struct.pack("<i", len(bodies)))
    for b in bodies:
        w, x, y, z = b.q_wxyz
        parts.append(_RIGID_BODY.pack(b.body_id, *b.p_m, x, y, z, w, 0.0, 1 if b.tracked else 0))
    parts.append(struct.pack("<iiii", 0, 0, 0, 0))  # skeletons, labeled markers, plates, devices
    parts.append(
        _FRAME_TAIL.pack(0, 0, timestamp_s, mid_exposure_ticks, received_ticks, transmit_ticks, 0)
    )
    parts.append(struct.pack("<i", 0))  # end of data
    return _packet(NAT_FRAMEOFDATA, b"".join(parts))


def ticks(monotonic_s: float) -> int:
    """A monotonic time on the server's high-resolution clock."""
    return round(monotonic_s * CLOCK_HZ)


class NatNetServer:
    """Serves NatNet on ``host``: commands on ``command_port``, frames to every client that
    connected, at ``data_port`` (0: a free port of this host, chosen at :meth:`start`).

    ``bodies``: the rigid bodies' ``(id, name)``, as Motive's asset list. Thread-safe:
    :meth:`send_frame` may be called from any thread while the command thread runs.
    """

    def __init__(
        self,
        bodies: Sequence[tuple[int, str]],
        *,
        host: str = LOOPBACK,
        command_port: int = 1510,
        data_port: int = 0,
    ) -> None:
        self._model = model_definitions(bodies)  # checks the names
        self.bodies = tuple(bodies)
        self.host = host
        self.command_port = command_port
        self.data_port = data_port
        self._t0 = time.monotonic()
        self._lock = threading.Lock()
        self._clients: set[str] = set()
        self._frame = 0
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.frames_sent = 0
        self.send_errors = 0

    def start(self) -> NatNetServer:
        if self._thread is not None:
            raise RuntimeError("NatNetServer already started")
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            cmd.bind((self.host, self.command_port))
            self.command_port = cmd.getsockname()[1]
            if self.data_port == 0:  # a port nobody on this host uses now
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                    probe.bind((self.host, 0))
                    self.data_port = probe.getsockname()[1]
            cmd.settimeout(0.1)
            self._data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        except BaseException:
            cmd.close()
            raise
        self._cmd = cmd
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name="sim-natnet", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """End the command thread and close both sockets (idempotent)."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=2.0)
        for s in (self._cmd, self._data):
            if s is not None:
                s.close()
        self._cmd = self._data = None

    def __enter__(self) -> NatNetServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def clients(self) -> list[str]:
        with self._lock:
            return sorted(self._clients)

    def send_frame(self, bodies: Sequence[RigidBodyPose], measured_mono_s: float) -> int:
        """Send one frame, measured at ``measured_mono_s`` (monotonic), to every client;
        returns the number of clients it went to."""
        now = time.monotonic()
        with self._lock:
            self._frame += 1
            packet = frame_of_data(
                self._frame,
                bodies,
                timestamp_s=measured_mono_s - self._t0,
                mid_exposure_ticks=ticks(measured_mono_s),
                received_ticks=ticks(measured_mono_s),
                transmit_ticks=ticks(now),
            )
            clients = list(self._clients)
        data = self._data
        if data is None:
            return 0
        for host in clients:
            try:
                data.sendto(packet, (host, self.data_port))
            except OSError as exc:  # a full socket buffer: the frame is lost, as on a LAN
                self.send_errors += 1
                log.debug("NatNet frame to %s lost: %s", host, exc)
        self.frames_sent += 1
        return len(clients)

    def _serve(self) -> None:
        cmd = self._cmd
        assert cmd is not None
        while not self._stop.is_set():
            try:
                packet, addr = cmd.recvfrom(MAX_PACKET_BYTES)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                raise
            if len(packet) < _HEADER.size:
                continue
            message_id, _ = _HEADER.unpack_from(packet)
            reply = self._answer(message_id, addr[0])
            if reply is not None:
                try:
                    cmd.sendto(reply, addr)
                except OSError as exc:
                    log.warning("NatNet reply to %s failed: %s", addr, exc)

    def _answer(self, message_id: int, host: str) -> bytes | None:
        if message_id == NAT_CONNECT:
            with self._lock:
                self._clients.add(host)
            return server_info(self.data_port)
        if message_id == NAT_REQUEST_MODELDEF:
            return self._model
        if message_id == NAT_KEEPALIVE:
            with self._lock:
                self._clients.add(host)
            return None
        if message_id == NAT_DISCONNECT:
            with self._lock:
                self._clients.discard(host)
            return None
        if message_id == NAT_REQUEST:
            return _packet(NAT_RESPONSE, struct.pack("<i", 0))
        return _packet(NAT_UNRECOGNIZED_REQUEST, b"")


def natnet_bridge_options(
    natnet_port: int, bodies: Sequence[str], listen: str, *extra: str
) -> list[str]:
    """``companion mocap``'s options for the simulator's NatNet stream on this host: the
    OptiTrack client on 127.0.0.1 (``--interface-ip`` too: the data never leaves loopback),
    each ``--body NAME=NS``, Zenoh listening on ``listen``, then ``extra``. The one place the
    demo, the flight stack, the tests and the benchmark spell it."""
    args = ["--system", "optitrack", "--host", LOOPBACK, "--interface-ip", LOOPBACK]
    args += ["--port", str(natnet_port), "--listen", listen]
    for b in bodies:
        args += ["--body", b]
    return [*args, *extra]
