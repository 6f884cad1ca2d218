"""``companion run``: the service in the foreground."""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys

from companion.cli.common import EXIT_CONFIG, EXIT_OK, Subcommands


def cmd_run(args: argparse.Namespace) -> int:
    from companion.section import ConfigError
    from companion.service.config import load_service_config

    logging.basicConfig(
        level=getattr(logging, args.log_level.upper()),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if args.log_level.upper() != "DEBUG":
        logging.getLogger("mavsdk").setLevel(logging.WARNING)
    try:
        cfg = load_service_config(args.config)
    except ConfigError as exc:
        print(f"companion run: configuration error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    from companion.service.runtime import Service

    try:
        return asyncio.run(Service(cfg).run())
    except KeyboardInterrupt:
        return EXIT_OK
    except Exception as exc:
        logging.getLogger("companion").exception("service failed")
        print(f"companion run: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


def register(sub: Subcommands) -> None:
    """``run``'s parser."""
    p = sub.add_parser(
        "run",
        help="run the service",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run the companion service in the foreground.\n\nexit codes: 0 "
        "stopped by SIGINT/SIGTERM; 1 failure; 3 no autopilot within "
        "mavlink.connect_timeout_s; 78 configuration error (the key is named)",
    )
    p.add_argument("--config", required=True, help="service config (e.g. config/companion.toml)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.set_defaults(fn=cmd_run)
