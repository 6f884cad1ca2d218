"""The ground station's servers: ``companion foxglove`` (a live 3-D view), ``companion
mocap`` (a lab's mocap system onto Zenoh) and ``companion router`` (a fleet's Zenoh router)."""

from __future__ import annotations

import argparse
from typing import Any

from companion.cli.common import (
    SessionError,
    Subcommands,
    _open_session,
    _zenoh_args,
    require_extra,
)


def cmd_foxglove(args: argparse.Namespace) -> int:
    require_extra("foxglove", "ground", modules=("foxglove",))
    from companion.foxglove_live import run_cli

    return run_cli(args, _open_session)


def cmd_mocap(args: argparse.Namespace) -> int:
    from companion.mocap_bridge import run_cli

    return run_cli(args, _open_bridge_session)


def _open_bridge_session(args: argparse.Namespace) -> Any:
    """The mocap bridge's session: as the other commands', and ``--listen`` in peer mode
    (the service, or the router, may connect to the bridge)."""
    import zenoh

    from companion.io.zenoh_session import config_mode, session_config

    if not args.listen:
        return _open_session(args)
    named = config_mode(zenoh.Config.from_file(args.zenoh_config)) if args.zenoh_config else None
    try:
        conf = session_config(
            args.mode or named or "peer",
            listen=args.listen,
            connect=args.connect or [],
            config_file=args.zenoh_config,
        )
        return zenoh.open(conf)
    except (ValueError, zenoh.ZError) as exc:
        raise SessionError(f"Zenoh session listening on {args.listen}: {exc}") from None


def cmd_router(args: argparse.Namespace) -> int:
    from companion.router import main as router_main

    return router_main(args.listen, args.config)


def register(sub: Subcommands) -> None:
    """``foxglove``'s, ``mocap``'s and ``router``'s parsers."""
    p = sub.add_parser(
        "foxglove",
        help="live 3-D view of the fleet in Foxglove (a WebSocket server)",
        description="Serve the vehicles' <ns>/telemetry to Foxglove (Open connection > "
        "Foxglove WebSocket > ws://HOST:PORT): per vehicle a transform world -> "
        "<ns>/base_link, poses, its path, fence and body in one 3-D scene "
        "(companion.foxglove_live). No authentication: it binds to 127.0.0.1 unless "
        "--host says otherwise.\n\nexit codes: 0 on Ctrl-C/SIGTERM or after --duration; "
        "1 cannot serve on the port; 64 usage; 78 the [ground] extra (foxglove-sdk) is not "
        "installed",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--ns", action="append", help="namespaces, comma-separated or repeated (default: all)"
    )
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765)")
    p.add_argument("--duration", type=float, default=0.0, help="quit after this many s (0: never)")
    _zenoh_args(p)
    p.set_defaults(fn=cmd_foxglove)

    p = sub.add_parser(
        "mocap",
        help="forward a lab's mocap system (Vicon, OptiTrack, Qualisys, VRPN) onto Zenoh",
        description="Connect to the lab's motion-capture system with the motioncapture "
        "package and publish each --body's pose as the service takes it (PoseStamped CDR, "
        "world ENU, on mocap/<namespace>/pose, or as rmw_zenoh does), with a status record "
        "per vehicle on mocap/<namespace>/source (companion.mocap_bridge; README 'Mocap "
        "from the lab's own system'). Ground side: pip install 'companion[mocap]'.\n\n"
        "exit codes: 0 stopped by SIGINT/SIGTERM or after --duration; 2 no Zenoh session; "
        "64 usage; 69 the system did not answer; 78 configuration error or the extra missing",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    from companion.mocap_bridge import add_arguments

    add_arguments(p, lambda q: _zenoh_args(q, reply_timeout=False))
    p.set_defaults(fn=cmd_mocap)

    p = sub.add_parser(
        "router",
        help="run a Zenoh router for a fleet (tests, small labs; zenohd in production)",
        description="A Zenoh router in the foreground (companion.router): vehicles, ground "
        "stations and the mocap bridge connect to it as Zenoh clients ([zenoh] mode = "
        '"client"). --config takes the file zenohd would (config/zenoh/router.json5, '
        "router-secured.json5); --listen replaces its endpoints.\n\n"
        "exit codes: 0 stopped by SIGINT/SIGTERM; 1 Zenoh could not start; 78 configuration "
        "error",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="where to listen (repeatable; default the file's, else tcp/0.0.0.0:7447)",
    )
    p.add_argument("--config", help="Zenoh JSON5 router config (mode router)")
    p.set_defaults(fn=cmd_router)
