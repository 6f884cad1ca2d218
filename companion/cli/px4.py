"""``companion px4 check|apply``: PX4's parameters against what the service needs."""

from __future__ import annotations

import argparse
import sys

from companion.cli.common import EXIT_CONFIG, Subcommands
from companion.px4_params import LINKS


def cmd_px4(args: argparse.Namespace) -> int:
    """``companion px4 check|apply``: PX4's parameters against what the service needs."""
    from companion.config import load_vehicle
    from companion.io.px4_setup import run_cli
    from companion.px4_params import Px4Context
    from companion.section import ConfigError
    from companion.service.config import load_service_config

    try:
        cfg = load_service_config(args.config)
    except ConfigError as exc:
        print(f"companion px4: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    hover = None
    if args.vehicle:
        told = load_vehicle(args.vehicle)
        hover = told.thrust_curve.normalised_from_newtons(told.weight_N)
    m = cfg.mavlink
    # px4_version: the one PX4 reports when the check connects (AUTOPILOT_VERSION)
    ctx = Px4Context(
        mavlink_instance=m.px4_instance,
        hover_thrust_norm=hover,
        ev_delay_ms=m.px4_ev_delay_ms,
        has_rc=m.px4_has_rc,
        link=args.link or cfg.px4.link,
        zenoh_domain_id=cfg.px4.zenoh_domain_id,
    )
    return run_cli(args.op, args.url or m.url, ctx, yes=args.yes, timeout_s=args.timeout)


def register(sub: Subcommands) -> None:
    """``px4``'s parser."""
    p = sub.add_parser(
        "px4",
        help="check or set the PX4 parameters the service relies on",
        description="check: read PX4's parameters through MAVSDK and print, per parameter, "
        "the value found, the value needed and why, for the PX4 release it reports (a "
        'parameter that release lacks: "not in this PX4 version").\n'
        "apply: show what would change, ask (--yes for scripts), set, check again (PX4 "
        "stores set parameters itself).\n\n"
        "Stop the service first: both use its MAVLink link (mavlink.url).\n\n"
        "exit codes: 0 all as needed; 1 some not; 3 no autopilot; 78 configuration error",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("op", choices=("check", "apply"))
    p.add_argument("--config", default="config/companion.toml", help="service config")
    p.add_argument("--url", help="MAVSDK connection URL (default: the config's mavlink.url)")
    p.add_argument("--vehicle", help="config/vehicles/<name>.toml: check MPC_THR_HOVER too")
    p.add_argument(
        "--link", choices=LINKS,
        help="the service's PX4 link (default: the config's px4.link): zenoh checks PX4's "
        "Zenoh bridge parameters too",
    )  # fmt: skip
    p.add_argument("--yes", action="store_true", help="apply without asking")
    p.add_argument("--timeout", type=float, default=10.0, help="wait this long for PX4 (s)")
    p.set_defaults(fn=cmd_px4)
