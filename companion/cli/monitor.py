"""``companion monitor``: a live terminal view of one or more vehicles' telemetry."""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from typing import Any

from companion.cli.common import (
    EXIT_NO_REPLY,
    EXIT_OK,
    Subcommands,
    _namespaces,
    _open_session,
    _zenoh_args,
)


def _fmt_vec(v: Any, nd: int = 2) -> str:
    if not isinstance(v, list):
        return "-"
    return "(" + ", ".join("-" if x is None else f"{x:+.{nd}f}" for x in v) + ")"


def _num(x: Any, fmt: str = ".2f") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def _source_text(src: Any) -> str:
    """The mocap bridge's word in the monitor: `` (optitrack stalled)``; nothing without one."""
    if not isinstance(src, dict):
        return ""
    state = src.get("state", "?")
    age = src.get("age_s")
    if isinstance(age, (int, float)) and age > 2.0:
        state = f"silent {age:.0f} s"  # the bridge itself stopped reporting
    return f" ({src.get('system', '?')} {state})"


def render_monitor(vehicles: dict[str, dict[str, Any]], alive: set[str], now: float) -> str:
    """The monitor's screen (plain text; the caller adds the ANSI cursor codes)."""
    lines = [
        f"companion monitor  {time.strftime('%H:%M:%S')}  {len(vehicles)} vehicle(s)  "
        "(Ctrl-C to quit)",
        "",
    ]
    if not vehicles:
        lines.append("  waiting for telemetry ...")
    for ns in sorted(vehicles):
        t_rx, m = vehicles[ns]["rx"], vehicles[ns]["msg"]
        age = now - t_rx
        px4 = m.get("px4") or {}
        pose = m.get("pose") or {}
        err = m.get("error") or {}
        timing = (m.get("timing") or {}).get("control") or {}
        cpu = (m.get("timing") or {}).get("cpu") or {}
        safety = m.get("safety") or {}
        mocap = m.get("mocap") or {}
        task = m.get("task") or {}
        live = "alive" if ns in alive else "no token"
        stale = f"  [STALE {age:.1f} s]" if age > 1.0 else ""
        lines.append(
            f"[{ns}] {m.get('state', '?'):<16} task {task.get('kind', '-'):<14}"
            f" PX4 {px4.get('mode') or '-':<9} {'ARMED' if px4.get('armed') else 'disarmed':<8}"
            f" {px4.get('landed') or '-':<9} {live}{stale}"
        )
        lines.append(
            f"   pos {_fmt_vec(pose.get('p_enu_m'))} m   vel {_fmt_vec(pose.get('v_enu_m_s'))} m/s"
            f"   rpy {_fmt_vec(pose.get('rpy_deg'), 1)} deg"
        )
        lines.append(
            f"   error {_num(err.get('norm_m', None) and err['norm_m'] * 100, '.1f')} cm"
            f"   thrust {_num((m.get('command') or {}).get('thrust_norm'), '.3f')}"
            f"   loop jitter p99 {_num(timing.get('lateness_ms_p99'))} ms"
            f"   compute p99 {_num(timing.get('compute_ms_p99'))} ms"
            f"   missed {timing.get('missed', '-')}"
            f"   CPU {_num(cpu.get('percent'), '.0f')} %"
        )
        lines.append(
            f"   safety {safety.get('level', '-')} {','.join(safety.get('flags') or []) or ''}"
            f"   mocap age {_num(mocap.get('age_s'), '.3f')} s{_source_text(mocap.get('source'))}"
            f"   watchdog trips {safety.get('watchdog_trips', '-')}"
        )
        if safety.get("last_event"):
            lines.append(f"   last event: {safety['last_event']}")
        lines.append("")
    return "\n".join(lines)


def _monitored(patterns: list[str], alive: set[str]) -> set[str]:
    """The vehicles ``monitor --once`` waits for: the patterns without wildcards, and the
    live vehicles (``<ns>/alive`` tokens) that a wildcard pattern matches."""
    import zenoh

    out = {p for p in patterns if not any(c in p for c in "*$")}
    for p in patterns:
        if any(c in p for c in "*$"):
            try:
                k = zenoh.KeyExpr(f"{p}/telemetry")
                out |= {ns for ns in alive if k.intersects(zenoh.KeyExpr(f"{ns}/telemetry"))}
            except zenoh.ZError:
                continue  # not a key expression: the subscription says so
    return out


def cmd_monitor(args: argparse.Namespace) -> int:
    from companion.io.telemetry import TelemetryListener, alive_namespaces

    vehicles: dict[str, dict[str, Any]] = {}
    lock = threading.Lock()

    def on_msg(ns: str, msg: dict[str, Any]) -> None:
        with lock:
            vehicles[ns] = {"rx": time.monotonic(), "msg": msg}

    session = _open_session(args)
    patterns = _namespaces(args.ns) or ["*"]
    listener = TelemetryListener(session, patterns, on_msg)
    out = sys.stdout
    tty = out.isatty() and not args.plain
    t_end = time.monotonic() + args.duration if args.duration else math.inf
    alive: set[str] = set()
    last_alive = -math.inf
    try:
        if args.once:
            t_stop = time.monotonic() + args.timeout
            alive = set(alive_namespaces(session, min(1.0, args.timeout)))
            # one screen of every vehicle: the named ones, or every live one the patterns
            # match (the first to report is not all of them)
            want = _monitored(patterns, alive)
            while time.monotonic() < t_stop:
                with lock:
                    seen = set(vehicles)
                if seen and want <= seen:
                    break
                time.sleep(0.05)
            with lock:
                screen = render_monitor(dict(vehicles), alive, time.monotonic())
            out.write(screen + "\n")
            return EXIT_OK if vehicles else EXIT_NO_REPLY
        if tty:
            out.write("\x1b[?25l\x1b[2J")  # hide the cursor, clear the screen
        while time.monotonic() < t_end:
            now = time.monotonic()
            if now - last_alive > 2.0:
                alive = set(alive_namespaces(session, 0.5))
                last_alive = now
            with lock:
                screen = render_monitor(dict(vehicles), alive, now)
            if tty:
                out.write("\x1b[H" + screen.replace("\n", "\x1b[K\n") + "\x1b[J")
            else:
                out.write(screen + "\n")
            out.flush()
            time.sleep(1.0 / args.rate)
    except KeyboardInterrupt:
        pass
    finally:
        if tty:
            out.write("\x1b[?25h\n")
        listener.close()
        session.close()
    return EXIT_OK


def register(sub: Subcommands) -> None:
    """``monitor``'s parser."""
    p = sub.add_parser(
        "monitor",
        help="live view of one or more vehicles",
        description="Live terminal view of <ns>/telemetry, refreshing in place.\n\n"
        "exit codes: 0 on Ctrl-C or after --duration; 2 nothing seen with --once; "
        "64 usage",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--ns",
        action="append",
        help="namespaces to show (a comma list, or repeated; default all: '*'). Through a "
        "secured vehicle (config/zenoh/vehicle.json5) name them: its access control refuses "
        "a wildcard subscription; the fleet's router-secured.json5 admits it",
    )
    p.add_argument("--rate", type=float, default=5.0, help="screen refreshes per second")
    p.add_argument("--duration", type=float, default=0.0, help="quit after this many s (0: never)")
    p.add_argument("--once", action="store_true", help="print one screen and exit")
    p.add_argument("--plain", action="store_true", help="no ANSI codes (one screen per refresh)")
    _zenoh_args(p)
    p.set_defaults(fn=cmd_monitor)
