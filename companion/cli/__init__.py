"""``companion``: run the service, command it, watch it, report a flight.

    companion run --config config/companion.toml
    companion cmd [--ns quad1] takeoff 1.0
    companion cmd --ns quad1,quad2 land          # one command to several vehicles
    companion status [--ns quad1[,quad2...]]
    companion monitor [--ns quad1,quad2]
    companion mocap --system optitrack --host 10.0.0.5 --body quad1 [--body cf2=quad2]
    companion router [--listen tcp/0.0.0.0:7447] [--config config/zenoh/router-secured.json5]
    companion foxglove --ns quad1,quad2 [--port 8765]
    companion report logs/quad1-20261212-101500.mcap --out reports/flight
    companion tune --vehicle x500 [--controller paper] [--budget 48] --write

Exit codes (also in each ``--help``):

    run      0 stopped by SIGINT/SIGTERM; 1 failure; 3 no autopilot within
             mavlink.connect_timeout_s; 78 configuration error (the key is named)
    cmd      0 accepted; 1 rejected (the reason is printed); 2 no reply; 64 usage
             (several --ns: 0 all accepted; 2 one did not reply; else 1 one rejected)
    status   0 reply printed; 2 no reply; 64 usage (several --ns: 2 one did not reply)
    monitor  0 on Ctrl-C (or after --duration); 2 nothing seen with --once; 64 usage
    foxglove 0 on Ctrl-C/SIGTERM (or after --duration); 1 cannot serve on the port; 64 usage;
             78 the [ground] extra is not installed
    router   0 stopped by SIGINT/SIGTERM; 1 Zenoh could not start; 78 configuration error
    mocap    0 stopped by SIGINT/SIGTERM (or after --duration); 2 no Zenoh session; 64 usage;
             69 the mocap system did not answer; 78 configuration error or extra missing
    report   0 report written; 1 log unreadable or without a flight to score; 64 usage;
             78 the [ground] extra is not installed
    tune     0 tuned (every controller found gains meeting the constraints); 1 some did
             not, or PX4's autotuner refused the inner loop; 78 configuration error, or
             the [sim,bench] extras are not installed

A command that needs an extra an onboard install (``pip install companion``) leaves out
says which one (``pip install 'companion[ground]'``) and exits 78.

Zenoh: the client commands open a peer session that connects to ``--connect`` (default
``tcp/127.0.0.1:7447``, the service's default ``[zenoh] listen``); ``--zenoh-config FILE``
uses a JSON5 Zenoh config instead (authentication, TLS). ``--mode client`` (or a file saying
``mode: "client"``) makes it a client of a fleet's Zenoh router (``companion router``):
``--connect`` then names the router. A session that cannot be opened (no router, or the
router refused the credentials) ends the command with exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import EntryPoint, entry_points

from companion.cli import ground, monitor, px4, query, report, service
from companion.cli.common import (
    EXIT_CONFIG,
    EXIT_NO_REPLY,
    EXIT_OK,
    EXIT_REJECTED,
    EXIT_USAGE,
    MissingExtra,
    SessionError,
    Subcommands,
    _Parser,
)

__all__ = [
    "EXIT_CONFIG",
    "EXIT_NO_REPLY",
    "EXIT_OK",
    "EXIT_REJECTED",
    "EXIT_USAGE",
    "build_parser",
    "main",
]

#: commands other packages add (``[project.entry-points."companion.commands"]``): each a
#: ``register(sub)`` as the groups here have; ``tune`` comes with the simulator (``sim``)
COMMAND_GROUP = "companion.commands"


def _register_optional(sub: Subcommands, ep: EntryPoint) -> None:
    """The command of entry point ``ep``, or, when its module cannot be imported here (its
    package removed, or it imports what is not installed), a command of that name that says
    so and exits 78. ``tune`` (``sim.tune_cli``) is in every install, onboard too: it
    imports nothing heavy, and says which extras it needs when run (:func:`require_extra
    <companion.cli.common.require_extra>`)."""
    try:
        register = ep.load()
    except ImportError as exc:
        package = ep.module.split(".")[0]
        reason = f"companion {ep.name}: needs the package {package!r}, not installed here ({exc})"

        def missing(args: argparse.Namespace) -> int:
            print(reason, file=sys.stderr)
            return EXIT_CONFIG

        # no options of its own ("+" prefixes none of them): whatever follows is taken
        p = sub.add_parser(
            ep.name, help=f"(not installed here: needs {package})", add_help=False, prefix_chars="+"
        )
        p.add_argument("args", nargs="*")
        p.set_defaults(fn=missing)
        return
    register(sub)


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="companion", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for group in (service, query, monitor, ground, report, px4):
        group.register(sub)
    for ep in sorted(entry_points(group=COMMAND_GROUP), key=lambda e: e.name):
        _register_optional(sub, ep)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "cmd" and not args.words:
        print("companion cmd: missing command (try companion cmd --help)", file=sys.stderr)
        return EXIT_USAGE
    try:
        return int(args.fn(args))
    except KeyboardInterrupt:
        return EXIT_OK
    except SessionError as exc:
        print(f"companion {args.command}: {exc}", file=sys.stderr)
        return EXIT_NO_REPLY
    except MissingExtra as exc:
        print(exc, file=sys.stderr)
        return EXIT_CONFIG
