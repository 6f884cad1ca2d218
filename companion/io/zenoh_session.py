"""Deterministic Zenoh session configs: peer mode, explicit endpoints, no multicast scouting.

FACTS.md (Zenoh): peer mode needs no router; with multicast scouting off, sessions find
each other only through the ``listen``/``connect`` endpoints given here, so tests and
services running side by side on one machine never cross-talk. One side listens on
``tcp/127.0.0.1:<port>``, the others connect to it; gossip scouting (through links that
already exist) stays on so that several peers connected to one listener also meet.

Typical use::

    port = free_tcp_port()
    with open_session(peer_config(listen=[tcp_endpoint(port)])) as a, \\
         open_session(peer_config(connect=[tcp_endpoint(port)])) as b:
        ...
"""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import zenoh

LOOPBACK = "127.0.0.1"


def tcp_endpoint(port: int, host: str = LOOPBACK) -> str:
    """Zenoh locator ``tcp/<host>:<port>``."""
    if not 0 < port < 65536:
        raise ValueError(f"TCP port {port} is outside 1..65535")
    return f"tcp/{host}:{port}"


def free_tcp_port(host: str = LOOPBACK) -> int:
    """A TCP port the OS reports free right now (bind to port 0, read it, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def peer_config(
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    max_message_size_bytes: int | None = None,
) -> zenoh.Config:
    """A peer-mode :class:`zenoh.Config` with explicit endpoints and multicast scouting off.

    ``max_message_size_bytes`` caps what this session accepts from the network
    (``transport/link/rx/max_message_size``): Zenoh drops larger messages before
    reassembling them and keeps the link, which protects a subscriber from huge payloads
    at the transport. ``None`` keeps Zenoh's default (1 GiB).
    """
    for endpoint in (*listen, *connect):
        if not isinstance(endpoint, str) or "/" not in endpoint:
            raise ValueError(f"{endpoint!r} is not a Zenoh locator such as tcp/127.0.0.1:7447")
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if max_message_size_bytes is not None:
        if max_message_size_bytes < 1024:
            raise ValueError(f"max_message_size_bytes {max_message_size_bytes} is below 1024")
        conf.insert_json5("transport/link/rx/max_message_size", str(int(max_message_size_bytes)))
    return conf


@contextmanager
def open_session(config: zenoh.Config) -> Iterator[zenoh.Session]:
    """Open a session and always close it, also when the body raises."""
    session = zenoh.open(config)
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]
