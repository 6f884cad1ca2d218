"""Deterministic Zenoh session configs: peer mode, explicit endpoints, no multicast scouting.

docs/facts.md (Zenoh): peer mode needs no router; with multicast scouting off, sessions find
each other only through the ``listen``/``connect`` endpoints given here, so tests and
services running side by side on one machine never cross-talk. One side listens on
``tcp/127.0.0.1:<port>``, the others connect to it; gossip scouting (through links that
already exist) stays on so that several peers connected to one listener also meet.

Typical use::

    port = free_tcp_port()
    with open_session(peer_config(listen=[tcp_endpoint(port)])) as a, \\
         open_session(peer_config(connect=[tcp_endpoint(port)])) as b:
        ...

Fleets (issue 13) add the two other Zenoh modes (Zenoh's ``DEFAULT_CONFIG.json5``, key
``mode``): a **router** (:func:`router_config`; ``companion router``, or ``zenohd`` with the
same JSON5 file) that listens and forwards between its clients, and **clients**
(:func:`client_config`) that only connect to a router, never listen and never talk to each
other directly. What was measured here with eclipse-zenoh 1.10.2 and is relied on:

* a client's ``zenoh.open`` fails at once ("Unable to connect to any of [...]") when no
  router answers or the router refuses its credentials (Zenoh's default for clients is
  ``connect/timeout_ms`` 0 with ``exit_on_failure`` true); with ``connect/timeout_ms`` N it
  retries for N ms first; -1 blocks for good;
* a client whose router link drops reconnects on its own (``connect/retry``: 1 s doubling to
  4 s) and declares its subscribers, queryables and tokens again; a link that only stalls
  (a radio out of range: no TCP reset) is kept until the lease (``transport/link/tx/lease``,
  10 s) expires, and what queued meanwhile is delivered late when it comes back;
* a client in Zenoh 1.x only sends a publication when the router has told it of a matching
  subscriber (write-side filtering), so a router's access control must let those subscriber
  declarations reach a vehicle (config/zenoh/router-secured.json5).

:func:`session_config` builds the session of the service, the ground commands and the
simulator's mocap publisher from the same few settings (mode, endpoints, a JSON5 file).
"""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import zenoh

LOOPBACK = "127.0.0.1"
#: the modes a service, a ground station or a mocap publisher may run in
SESSION_MODES = ("peer", "client")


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


def _check_endpoints(endpoints: Sequence[str]) -> None:
    for endpoint in endpoints:
        if not isinstance(endpoint, str) or "/" not in endpoint:
            raise ValueError(f"{endpoint!r} is not a Zenoh locator such as tcp/127.0.0.1:7447")


def _limit_rx(conf: zenoh.Config, max_message_size_bytes: int | None) -> None:
    if max_message_size_bytes is not None:
        if max_message_size_bytes < 1024:
            raise ValueError(f"max_message_size_bytes {max_message_size_bytes} is below 1024")
        conf.insert_json5("transport/link/rx/max_message_size", str(int(max_message_size_bytes)))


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
    _check_endpoints((*listen, *connect))
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    _limit_rx(conf, max_message_size_bytes)
    return conf


def client_config(
    connect: Sequence[str],
    *,
    connect_timeout_s: float | None = None,
    max_message_size_bytes: int | None = None,
) -> zenoh.Config:
    """A client-mode :class:`zenoh.Config`: it connects to the routers at ``connect`` (at
    least one), listens nowhere, multicast scouting off. ``connect_timeout_s``: how long
    ``zenoh.open`` keeps trying to reach a router before it fails (``None``: Zenoh's
    client default, fail at once). ``max_message_size_bytes`` as in :func:`peer_config`."""
    if not connect:
        raise ValueError("a Zenoh client needs a router to connect to (connect endpoints)")
    _check_endpoints(connect)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    _set_connect_timeout(conf, connect_timeout_s)
    _limit_rx(conf, max_message_size_bytes)
    return conf


def _set_connect_timeout(conf: zenoh.Config, connect_timeout_s: float | None) -> None:
    if connect_timeout_s is None:
        return
    if not 0.0 <= connect_timeout_s <= 3600.0:
        raise ValueError(f"connect_timeout_s {connect_timeout_s} is outside 0..3600 s")
    conf.insert_json5("connect/timeout_ms", str(round(connect_timeout_s * 1000.0)))
    conf.insert_json5("connect/exit_on_failure", "true")


def router_config(
    *, listen: Sequence[str] = (), config_file: str | Path | None = None
) -> zenoh.Config:
    """A router-mode :class:`zenoh.Config`: the JSON5 ``config_file`` when given (it must
    say ``mode: "router"`` or nothing), else a plain router with multicast scouting off;
    ``listen`` (when given) replaces its listen endpoints. ``zenohd -c FILE`` reads the same
    file: the Python binding runs the same Rust router."""
    _check_endpoints(listen)
    if config_file is None:
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
        if not listen:
            raise ValueError("a router needs somewhere to listen (e.g. tcp/0.0.0.0:7447)")
    else:
        conf = zenoh.Config.from_file(str(config_file))
    _apply_mode(conf, "router", config_file)
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


def config_mode(conf: zenoh.Config) -> str | None:
    """The ``mode`` a config names (``None`` when it names none)."""
    mode = json.loads(conf.get_json("mode"))
    return None if mode is None else str(mode)


def _apply_mode(conf: zenoh.Config, mode: str, source: str | Path | None) -> None:
    named = config_mode(conf)
    if named is not None and named != mode:
        raise ValueError(
            f"{source}: the Zenoh file says mode {named!r} but {mode!r} was asked for: "
            "make them agree (e.g. [zenoh] mode and the file's mode)"
        )
    conf.insert_json5("mode", json.dumps(mode))


def session_config(
    mode: str = "peer",
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | Path | None = None,
    connect_timeout_s: float | None = None,
) -> zenoh.Config:
    """The Zenoh config of a service, a ground command or a mocap publisher.

    Without ``config_file``: :func:`peer_config` or :func:`client_config`. With it (a JSON5
    file: credentials, TLS, access control) the file, with ``mode`` set (a file naming
    another mode is refused: ``ValueError``), ``listen`` and ``connect`` replacing its
    endpoints when they are not empty. A client listens nowhere (``listen`` must be empty,
    and the file's listen endpoints are cleared) and needs a router to connect to.
    ``connect_timeout_s``: see :func:`client_config` (clients only).
    """
    if mode not in SESSION_MODES:
        raise ValueError(f"Zenoh mode {mode!r} is not one of {SESSION_MODES}")
    if mode == "client" and listen:
        raise ValueError(
            f"a Zenoh client does not listen (listen = {list(listen)!r}): it connects to a "
            "router; leave listen empty"
        )
    if config_file is None:
        if mode == "client":
            return client_config(connect, connect_timeout_s=connect_timeout_s)
        return peer_config(listen=listen, connect=connect)
    _check_endpoints((*listen, *connect))
    conf = zenoh.Config.from_file(str(config_file))
    _apply_mode(conf, mode, config_file)
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if mode == "client":
        conf.insert_json5("listen/endpoints", "[]")
        if not json.loads(conf.get_json("connect/endpoints")):
            raise ValueError(f"{config_file}: a Zenoh client needs connect endpoints (a router)")
        _set_connect_timeout(conf, connect_timeout_s)
    return conf


@contextmanager
def open_session(config: zenoh.Config) -> Iterator[zenoh.Session]:
    """Open a session and always close it, also when the body raises."""
    session = zenoh.open(config)
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]
