"""``companion cmd`` and ``companion status``: ask named vehicles, print their replies."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from companion.cli.common import (
    EXIT_NO_REPLY,
    EXIT_OK,
    EXIT_REJECTED,
    EXIT_USAGE,
    Subcommands,
    _namespaces,
    _open_session,
    _wait_for_peer,
    _zenoh_args,
)


def cmd_cmd(args: argparse.Namespace) -> int:
    from companion.io.commands import send_command
    from companion.io.grammar import CommandError, parse_command

    line = " ".join(args.words)
    try:
        parse_command(line)  # usage errors locally, before any network
    except CommandError as exc:
        print(f"companion cmd: {exc}", file=sys.stderr)
        return EXIT_USAGE
    targets = _targets(args, "cmd")
    if targets is None:
        return EXIT_USAGE
    replies = _ask_each(args, targets, lambda s, ns: send_command(s, ns, line, args.timeout))
    for ns, reply in replies.items():
        if reply is None:
            print(
                f"companion cmd: no reply from {ns}/cmd within {args.timeout:g} s", file=sys.stderr
            )
        if len(targets) == 1:
            if reply is not None:
                print(json.dumps(reply))
        else:  # one JSON object per vehicle and line, named by "ns"
            print(json.dumps({"ns": ns, **(reply or {"accepted": None, "reply": None})}))
    if any(r is None for r in replies.values()):
        return EXIT_NO_REPLY
    accepted = all(r is not None and r.get("accepted") is True for r in replies.values())
    return EXIT_OK if accepted else EXIT_REJECTED


def _target_args(p: argparse.ArgumentParser) -> None:
    """``--ns`` of the commands that ask named vehicles (cmd, status)."""
    p.add_argument(
        "--ns",
        action="append",
        default=None,
        help="vehicle namespace (default quad1); a comma list or repeated for several "
        "vehicles; no wildcards",
    )


def _targets(args: argparse.Namespace, verb: str) -> list[str] | None:
    """The vehicles ``--ns`` names (default quad1); ``None`` after printing why one of them
    cannot be asked."""
    targets = _namespaces(args.ns) or ["quad1"]
    for ns in targets:
        why = _command_target_error(ns)
        if why:
            print(f"companion {verb}: --ns {ns!r}: {why}", file=sys.stderr)
            return None
    return targets


def _ask_each(
    args: argparse.Namespace,
    targets: list[str],
    ask: Callable[[Any, str], dict[str, Any] | None],
) -> dict[str, dict[str, Any] | None]:
    """``ask(session, ns)`` of every target on one session, all at once (the vehicles hear
    it together and the wait is one timeout); ``None`` where one did not reply."""
    session = _open_session(args)
    try:
        _wait_for_peer(session, args.timeout)
        if len(targets) == 1:
            return {targets[0]: ask(session, targets[0])}
        with ThreadPoolExecutor(len(targets)) as pool:
            futures = {ns: pool.submit(ask, session, ns) for ns in targets}
            return {ns: fut.result() for ns, fut in futures.items()}
    finally:
        session.close()


def _command_target_error(ns: str) -> str | None:
    """Why ``ns`` cannot be a command's target: a command names its vehicles (a wildcard
    would reach every vehicle that matches, the one not meant included)."""
    from companion.keyexpr import key_expr_error

    if any(c in ns for c in "*$"):
        return "a command names its vehicles: no wildcards (give a list: --ns quad1,quad2)"
    return key_expr_error(ns)


def cmd_status(args: argparse.Namespace) -> int:
    from companion.io.commands import get_status

    targets = _targets(args, "status")
    if targets is None:
        return EXIT_USAGE
    replies = _ask_each(args, targets, lambda s, ns: get_status(s, ns, args.timeout))
    for ns, reply in replies.items():
        if reply is None:
            print(f"companion status: no reply from {ns}/status", file=sys.stderr)
        if len(targets) == 1:
            if reply is not None:
                print(json.dumps(reply, indent=None if args.compact else 2))
        else:  # one JSON object per vehicle and line: {"ns": ..., "status": {...} or null}
            print(json.dumps({"ns": ns, "status": reply}))
    return EXIT_NO_REPLY if any(r is None for r in replies.values()) else EXIT_OK


def register(sub: Subcommands) -> None:
    """``cmd``'s and ``status``'s parsers."""
    p = sub.add_parser(
        "cmd",
        help="send a command, print the reply",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Send one command to <ns>/cmd and print the JSON reply.\n\n"
        "commands: takeoff [ALT_M] | goto X Y Z [YAW_DEG] | hover |\n"
        "  path name=figure8 [speed=M_S] [duration=S] [center=X,Y,Z] [yaw=DEG] |\n"
        "  land | abort | kill | debug-stall S | debug-raise | debug-planner KIND N\n"
        "(world ENU metres; yaw in degrees counter-clockwise from east)\n\n"
        "Several vehicles (--ns quad1,quad2): the command goes to each at once, one JSON "
        'line per vehicle ({"ns": ..., reply}; "accepted": null when it did not reply).\n\n'
        "exit codes: 0 accepted (by all); 1 rejected (by one); 2 no reply (from one); "
        "64 usage",
    )
    _target_args(p)
    _zenoh_args(p)
    p.add_argument("words", nargs=argparse.REMAINDER, help="the command line")
    p.set_defaults(fn=cmd_cmd)

    p = sub.add_parser(
        "status",
        help="print a vehicle's status (JSON)",
        description="Query <ns>/status.\n\n"
        "Several vehicles (--ns quad1,quad2): asked at once, one JSON line per vehicle "
        '({"ns": ..., "status": {...}}; "status": null when it did not reply).\n\n'
        "exit codes: 0 printed (all replied); 2 no reply (from one); 64 usage",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _target_args(p)
    p.add_argument("--compact", action="store_true", help="one line")
    _zenoh_args(p)
    p.set_defaults(fn=cmd_status)
