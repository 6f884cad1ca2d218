"""``companion router``: a Zenoh router for a fleet, run from Python (tests, small labs).

A fleet's vehicles, ground stations and mocap bridge are Zenoh *clients* of one router
(``[zenoh] mode = "client"``, :mod:`companion.io.zenoh_session`): each connects to the router
only, the router forwards between them and enforces the access control of its config. The
Python binding (eclipse-zenoh) runs Zenoh's own Rust runtime in router mode (``mode:
"router"``, Zenoh's ``DEFAULT_CONFIG.json5``), so this command and ``zenohd -c FILE`` read the
same JSON5 file and behave alike; production labs run ``zenohd`` (a systemd unit of its own),
this one needs nothing but the project's virtual environment::

    companion router                                     # plain, tcp/0.0.0.0:7447
    companion router --config config/zenoh/router-secured.json5
    companion router --listen tcp/127.0.0.1:7450 --config FILE   # --listen replaces the file's

It prints one line when it listens and runs until SIGINT/SIGTERM. Exit codes: 0 stopped;
1 Zenoh could not start (the port is taken, an access-control rule is invalid: Zenoh's
message is printed); 78 the config file is unreadable or names another mode.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_CONFIG = 78
DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def describe(conf: Any) -> dict[str, Any]:
    """What a router config does, for its start-up line: endpoints, authentication, ACL."""
    acl = json.loads(conf.get_json("access_control"))
    users = json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file"))
    tls = json.loads(conf.get_json("transport/link/tls/enable_mtls"))
    return {
        "listen": json.loads(conf.get_json("listen/endpoints")),
        "auth": "usrpwd" if users else ("mtls" if tls else "none"),
        "access_control": bool(acl.get("enabled")) if isinstance(acl, dict) else False,
    }


def run(
    listen: Sequence[str] = (),
    config_file: str | Path | None = None,
    *,
    stop: threading.Event | None = None,
    say: Callable[[str], None] = lambda line: print(line, flush=True),
) -> int:
    """Open a router session and keep it until ``stop`` is set (the CLI sets it on
    SIGINT/SIGTERM); the exit code."""
    import zenoh

    from companion.io.zenoh_session import router_config

    try:
        conf = router_config(
            listen=list(listen) or ([] if config_file else [DEFAULT_LISTEN]),
            config_file=config_file,
        )
        info = describe(conf)
    except (ValueError, OSError, zenoh.ZError) as exc:
        print(f"companion router: configuration error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    if not info["listen"]:
        print(
            "companion router: configuration error: no listen endpoint (give --listen "
            f"{DEFAULT_LISTEN} or set listen.endpoints in the file)",
            file=sys.stderr,
        )
        return EXIT_CONFIG
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(f"companion router: Zenoh did not start: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    stop = stop or threading.Event()
    try:
        say(
            f"companion router: {session.info.zid()} listening on {', '.join(info['listen'])}"
            f"; authentication {info['auth']}; access control "
            f"{'on' if info['access_control'] else 'off'}; Ctrl-C stops"
        )
        while not stop.wait(0.5):
            pass
    finally:
        session.close()  # type: ignore[no-untyped-call]
        say("companion router: stopped")
    return EXIT_OK


def main(listen: Sequence[str], config_file: str | None) -> int:
    """``companion router``: :func:`run` until SIGINT or SIGTERM."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return run(listen, config_file, stop=stop)
