"""What the ``companion`` commands share: the exit codes, the parser class, the Zenoh
options and session, ``--ns`` lists, and the check that a command's extra is installed."""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from collections.abc import Iterable
from typing import Any, NoReturn, TypeAlias

EXIT_OK = 0
EXIT_REJECTED = 1
EXIT_NO_REPLY = 2
EXIT_USAGE = 64
EXIT_CONFIG = 78
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
#: what each command group's ``register`` adds its parsers to (``companion.cli.build_parser``)
Subcommands: TypeAlias = "argparse._SubParsersAction[_Parser]"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # argparse's default exit code 2 is taken
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _zenoh_args(p: argparse.ArgumentParser, *, reply_timeout: bool = True) -> None:
    p.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"Zenoh endpoint to connect to (repeatable; default {DEFAULT_CONNECT})",
    )
    p.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file instead")
    p.add_argument(
        "--mode",
        choices=("peer", "client"),
        default=None,
        help="Zenoh mode: peer (default) or client of a router (default with --zenoh-config: "
        "the file's)",
    )
    if reply_timeout:
        p.add_argument("--timeout", type=float, default=5.0, help="reply timeout, s (default 5)")


#: the modules of each extra of ``pyproject.toml`` that a command needs (an onboard install,
#: ``pip install companion``, has none of them)
EXTRA_MODULES: dict[str, tuple[str, ...]] = {
    "sim": ("jsbsim", "pymavlink", "tomli_w"),
    "ground": ("matplotlib", "foxglove"),
    "bench": ("cma", "distributed"),
}


class MissingExtra(Exception):
    """A command needs an extra that is not installed here (exit code 78, the extra and
    the install command named)."""


def require_extra(
    command: str,
    *extras: str,
    modules: Iterable[str] | None = None,
    program: str = "companion",
) -> None:
    """Raise :class:`MissingExtra` unless every module of ``extras`` (:data:`EXTRA_MODULES`;
    ``modules`` instead when given) can be imported here. Looks the modules up without
    importing them, so a command checks before it loads anything heavy. ``program``: whose
    command it is (``python -m sim``'s ``run`` too)."""
    wanted = list(modules) if modules is not None else [m for e in extras for m in EXTRA_MODULES[e]]
    missing = [m for m in wanted if importlib.util.find_spec(m) is None]
    if missing:
        names = ",".join(extras)
        raise MissingExtra(
            f"{program} {command} needs the [{names}] extra, not installed here (no module "
            f"{', '.join(missing)}; an onboard install has only what the vehicle runs): "
            f"pip install 'companion[{names}]'"
        )


class SessionError(Exception):
    """The command's Zenoh session could not be opened (exit code 2, the reason printed)."""


def _open_session(args: argparse.Namespace) -> Any:
    import zenoh

    from companion.io.zenoh_session import config_mode, session_config

    mode = getattr(args, "mode", None)
    connect = args.connect or []
    try:
        if args.zenoh_config:
            named = config_mode(zenoh.Config.from_file(args.zenoh_config))
            conf = session_config(
                mode or named or "peer", connect=connect, config_file=args.zenoh_config
            )
        else:
            conf = session_config(mode or "peer", connect=connect or [DEFAULT_CONNECT])
    except (ValueError, zenoh.ZError) as exc:
        raise SessionError(f"Zenoh configuration: {exc}") from None
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        where = ", ".join(json.loads(conf.get_json("connect/endpoints")) or ["-"])
        raise SessionError(
            f"no Zenoh session through {where}: {str(exc).split(' at ')[0]} (router or "
            "vehicle down, or the credentials refused)"
        ) from None


def _namespaces(values: list[str] | None) -> list[str]:
    """``--ns a,b --ns c`` -> ``["a", "b", "c"]`` (in order, each once)."""
    out: list[str] = []
    for v in values or []:
        for ns in v.split(","):
            ns = ns.strip()
            if ns and ns not in out:
                out.append(ns)
    return out


def _wait_for_peer(session: Any, timeout_s: float) -> None:
    """Give the fresh session a moment to reach its peer before the first query."""
    t_end = time.monotonic() + min(1.0, timeout_s)
    while time.monotonic() < t_end:
        info = session.info
        try:
            if list(info.peers_zid()) or list(info.routers_zid()):
                return
        except Exception:
            return
        time.sleep(0.02)
