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
    foxglove 0 on Ctrl-C/SIGTERM (or after --duration); 1 cannot serve on the port; 64 usage
    router   0 stopped by SIGINT/SIGTERM; 1 Zenoh could not start; 78 configuration error
    mocap    0 stopped by SIGINT/SIGTERM (or after --duration); 2 no Zenoh session; 64 usage;
             69 the mocap system did not answer; 78 configuration error or extra missing
    report   0 report written; 1 log unreadable or without a flight to score; 64 usage
    tune     0 tuned (every controller found gains meeting the constraints); 1 some did
             not, or PX4's autotuner refused the inner loop; 78 configuration error

Zenoh: the client commands open a peer session that connects to ``--connect`` (default
``tcp/127.0.0.1:7447``, the service's default ``[zenoh] listen``); ``--zenoh-config FILE``
uses a JSON5 Zenoh config instead (authentication, TLS). ``--mode client`` (or a file saying
``mode: "client"``) makes it a client of a fleet's Zenoh router (``companion router``):
``--connect`` then names the router. A session that cannot be opened (no router, or the
router refused the credentials) ends the command with exit code 2.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, NoReturn

EXIT_OK = 0
EXIT_REJECTED = 1
EXIT_NO_REPLY = 2
EXIT_USAGE = 64
EXIT_CONFIG = 78
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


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


# --- run ---------------------------------------------------------------------------------------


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


# --- cmd / status --------------------------------------------------------------------------------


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


# --- monitor --------------------------------------------------------------------------------------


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


# --- foxglove -----------------------------------------------------------------------------------


def cmd_foxglove(args: argparse.Namespace) -> int:
    from companion.foxglove_live import run_cli

    return run_cli(args, _open_session)


# --- mocap --------------------------------------------------------------------------------------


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


# --- router -------------------------------------------------------------------------------------


def cmd_router(args: argparse.Namespace) -> int:
    from companion.router import main as router_main

    return router_main(args.listen, args.config)


# --- report -------------------------------------------------------------------------------------


def cmd_report(args: argparse.Namespace) -> int:
    from companion.log.reader import flight_files, read_flight_logs
    from companion.report import read_truth_csv, traces_from_log, with_truth, write_report

    path = Path(args.log)
    if not path.is_file():
        print(f"companion report: {path}: no such file", file=sys.stderr)
        return 1
    logs = flight_files(path)  # a rotated flight: <name>.mcap, <name>-002.mcap, ...
    if len(logs) > 1:
        names = ", ".join(p.name for p in logs)
        print(f"companion report: {len(logs)} files of this flight: {names}", file=sys.stderr)
    try:
        data = read_flight_logs(logs)
    except Exception as exc:
        print(f"companion report: {path}: unreadable: {exc}", file=sys.stderr)
        return 1
    traces = traces_from_log(data)
    if data.truncated:
        print(
            f"companion report: {path}: log ends abruptly (killed run?): read up to "
            f"t = {data.last_t_s:.2f} s",
            file=sys.stderr,
        )
    if not traces:
        print(
            f"companion report: {path}: no path or hover of at least 4 s to score", file=sys.stderr
        )
        return 1
    truth_traces: list[Any] = []
    if args.truth:
        try:
            truth = read_truth_csv(args.truth)
        except (OSError, ValueError) as exc:
            print(f"companion report: --truth: {exc}", file=sys.stderr)
            return 1
        truth_traces = [with_truth(t, float(t.extra["t0_s"]), truth) for t in traces]
    out = Path(args.out) if args.out else Path("reports") / path.stem
    files = write_report(traces + truth_traces, out, f"companion report {path.name}")
    results = []
    for i, t in enumerate(traces):
        row: dict[str, Any] = {
            "scenario": t.scenario,
            "controller": t.controller,
            "path": t.path,
            "scored_against": "estimate",
            **t.metrics(),
        }
        if truth_traces:
            m = truth_traces[i].metrics()
            row["truth_rmse_cm"] = m["rmse_cm"]
            row["truth_max_cm"] = m["max_cm"]
            row["truth_rmse_axis_cm"] = m["rmse_axis_cm"]
        results.append(row)
    print(json.dumps({"report": str(out), "files": [str(f) for f in files], "results": results}))
    return EXIT_OK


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
    ctx = Px4Context(
        mavlink_instance=m.px4_instance,
        hover_thrust_norm=hover,
        ev_delay_ms=m.px4_ev_delay_ms,
        has_rc=m.px4_has_rc,
    )
    return run_cli(args.op, args.url or m.url, ctx, yes=args.yes, timeout_s=args.timeout)


def cmd_tune(args: argparse.Namespace) -> int:
    """``companion tune``: the gains of a vehicle, searched in the lockstep simulator
    (:mod:`sim.tune`); the PX4 inner loop first when asked or missing."""
    from companion.config import load_vehicle
    from companion.section import ConfigError
    from sim import tune

    try:
        told = load_vehicle(args.vehicle)
        controllers = [c for c in args.controller.split(",") if c]
        paths = [p for p in args.paths.split(",") if p]
        if not set(paths) <= {"rates", "actuators"} or not paths:
            raise ValueError(f"--paths {args.paths!r}: rates and/or actuators")
        for c in controllers:
            tune.space(c, paths[0])
    except ConfigError as exc:
        print(f"companion tune: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except (ValueError, FileNotFoundError) as exc:
        print(f"companion tune: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out: dict[str, Any] = {"vehicle": told.name}
    if args.inner or not told.px4_params:
        from sim import autotune as at
        from sim.autopilot.rate_control import load_rate_control_params
        from sim.scenario import conditions_for, load_conditions

        cond = load_conditions(conditions_for(told.name, args.conditions))
        result = at.autotune(told, cond, load_rate_control_params(), seed=0)
        out["inner_loop"] = at.report(result, conditions=cond.name)
        if not result.accepted():
            print("companion tune: PX4 would not accept the inner loop's gains", file=sys.stderr)
            print(json.dumps(out))
            return EXIT_REJECTED
        path = at.write_vehicle_gains(args.vehicle, result, conditions=cond.name)
        print(f"companion tune: wrote the PX4 inner loop's gains to {path} [px4]", file=sys.stderr)
    base = args.gains or (
        tune.gains_path(told.name) if tune.gains_path(told.name).exists() else "default"
    )
    results = []
    searches = [(c, p) for c in controllers for p in (["position"] if c == "px4" else paths)]
    for ctrl, path in searches:
        results.append(
            tune.tune(
                ctrl,
                vehicle=args.vehicle,
                path=path,
                budget=args.budget,
                gains=base,
                conditions=args.conditions,
                training_seeds=args.training_seeds,
                workers=args.jobs,
                scheduler=args.scheduler,
            )
        )
    out["results"] = [{k: v for k, v in r.items() if k != "history"} for r in results]
    if args.history:
        Path(args.history).write_text(json.dumps(results, indent=1) + "\n")
    if args.write:
        written = tune.write_gains(told.name, results, base, Path(args.out) if args.out else None)
        out["written"] = str(written)
        print(f"companion tune: wrote {written}", file=sys.stderr)
    print(json.dumps(out))
    return EXIT_OK if all(r["tuned"]["feasible"] for r in results) else EXIT_REJECTED


# --- main -----------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="companion", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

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

    p = sub.add_parser(
        "foxglove",
        help="live 3-D view of the fleet in Foxglove (a WebSocket server)",
        description="Serve the vehicles' <ns>/telemetry to Foxglove (Open connection > "
        "Foxglove WebSocket > ws://HOST:PORT): per vehicle a transform world -> "
        "<ns>/base_link, poses, its path, fence and body in one 3-D scene "
        "(companion.foxglove_live). No authentication: it binds to 127.0.0.1 unless "
        "--host says otherwise.\n\nexit codes: 0 on Ctrl-C/SIGTERM or after --duration; "
        "1 cannot serve on the port; 64 usage",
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

    p = sub.add_parser(
        "report",
        help="pictures and RMSE table of a flight log",
        description="Render a flight log (MCAP) like benchmarks.paper: 3-D path, "
        "errors against time, RMSE table; the flown position is the estimate, and with "
        "--truth also the ground truth (truth_rmse_cm in the JSON).\n\n"
        "exit codes: 0 written; 1 log unreadable or nothing to score; 64 usage",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "log", help="flight log (.mcap); any file of a rotated flight reads all its files"
    )
    p.add_argument("--out", help="output folder (default reports/<log name>)")
    p.add_argument(
        "--truth",
        help="a ground-truth track (CSV t_mono_s,x_enu_m,y_enu_m,z_enu_m on the service's "
        "monotonic clock: python -m sim run --truth-log) to score the flight against as well",
    )
    p.set_defaults(fn=cmd_report)

    p = sub.add_parser(
        "px4",
        help="check or set the PX4 parameters the service relies on",
        description="check: read PX4's parameters through MAVSDK and print, per parameter, "
        "the value found, the value needed and why.\napply: show what would change, ask "
        "(--yes for scripts), set, check again (PX4 stores set parameters itself).\n\n"
        "Stop the service first: both use its MAVLink link (mavlink.url).\n\n"
        "exit codes: 0 all as needed; 1 some not; 3 no autopilot; 78 configuration error",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("op", choices=("check", "apply"))
    p.add_argument("--config", default="config/companion.toml", help="service config")
    p.add_argument("--url", help="MAVSDK connection URL (default: the config's mavlink.url)")
    p.add_argument("--vehicle", help="config/vehicles/<name>.toml: check MPC_THR_HOVER too")
    p.add_argument("--yes", action="store_true", help="apply without asking")
    p.add_argument("--timeout", type=float, default=10.0, help="wait this long for PX4 (s)")
    p.set_defaults(fn=cmd_px4)

    p = sub.add_parser(
        "tune",
        help="tune a vehicle's gains in the simulator",
        description="Search a controller's gains in the lockstep simulator on training "
        "seeds and scenarios (CMA-ES; objective: tracking RMSE; constraints: the gains "
        "still fly with +-30 %% mass, +20 ms delay, 1.5x motor lag, PX4's default rate "
        "gains and a 0.35 s companion stall), every controller with the same budget. "
        "Runs PX4's autotuner method for the vehicle's inner loop first when its file has "
        "no [px4] table (or with --inner). Prints the result as JSON on its last line.\n\n"
        "exit codes: 0 tuned; 1 a controller found no gains meeting every constraint, or "
        "PX4's checks refused the inner loop; 64 usage; 78 configuration error",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--vehicle", required=True, help="config/vehicles/<name>.toml or a path")
    p.add_argument("--controller", default="paper", help="paper, geometric, px4 (comma list)")
    p.add_argument("--budget", type=int, default=48, help="candidate gain sets per search")
    p.add_argument("--paths", default="rates,actuators", help="command paths, each its own search")
    p.add_argument("--conditions", help="the world (default: conditions/<vehicle>.toml or paper)")
    p.add_argument("--gains", help="start from this gain file (default: the vehicle's, or default)")
    p.add_argument("--training-seeds", type=int, default=1, help="seeds per training flight")
    p.add_argument("--inner", action="store_true", help="autotune PX4's inner loop first")
    p.add_argument("--jobs", type=int, default=2, help="local processes")
    p.add_argument("--scheduler", help="a Dask scheduler (tcp://HOST:8786, or 'local')")
    p.add_argument("--history", help="write every candidate's result to this JSON file")
    p.add_argument("--write", action="store_true", help="write config/gains/<vehicle>.toml")
    p.add_argument("--out", help="with --write: this file instead")
    p.set_defaults(fn=cmd_tune)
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


if __name__ == "__main__":
    raise SystemExit(main())
