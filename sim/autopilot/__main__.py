"""``python -m sim.autopilot``: run the PX4-like MAVLink shim standalone, or send it a fault.

    python -m sim.autopilot [--config FILE] [--remote-port 14540] [--local-port 14580]
                            [--sysid 1] [--model jsbsim|ideal|auto] [--no-ev-required]
                            [--control-port 14599] [--param COM_OF_LOSS_T=0.5 ...]
    python -m sim.autopilot fault --control-port 14599 drop_link duration_s=1.0
    python -m sim.autopilot fault --control-port 14599 status

The shim prints a one-line status each second and stops cleanly on Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from typing import TYPE_CHECKING, Any

from sim.autopilot.control import CONTROL_OPS, send_control_request

if TYPE_CHECKING:
    from sim.autopilot.settings import AutopilotConfig


def _parse_param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=VALUE")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: {value!r} is not a number") from None


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sim.autopilot",
        description="A PX4-like MAVLink 2 vehicle (quadrotor, PX4 v1.14 behaviour) on UDP, "
        "flying the JSBSim or the ideal model in real time, for MAVSDK offboard tests.",
    )
    p.add_argument("--config", help="TOML file with [autopilot] and [params] (default: "
                   "config/sim/autopilot.toml)")  # fmt: skip
    p.add_argument("--sysid", type=int, help="MAVLink system id (default 1)")
    p.add_argument("--remote-host", help="where to send (default 127.0.0.1)")
    p.add_argument("--remote-port", type=int, help="MAVSDK's udpin port (default 14540)")
    p.add_argument("--local-port", type=int, help="port the vehicle binds (default 14580)")
    p.add_argument("--model", choices=("auto", "jsbsim", "ideal"), help="physics model")
    p.add_argument("--rate", type=float, help="physics rate, Hz (default 400)")
    p.add_argument("--no-ev-required", action="store_true",
                   help="allow arming on the true position before vision arrives")  # fmt: skip
    p.add_argument("--control-port", type=int, help="JSON control/fault channel port")
    p.add_argument("--seed", type=int, help="seed of packet loss and jitter")
    p.add_argument("--param", action="append", type=_parse_param, default=[],
                   metavar="NAME=VALUE", help="PX4 parameter override (repeatable)")  # fmt: skip
    p.add_argument("--duration", type=float, default=0.0,
                   help="stop after this many seconds (0: run until Ctrl-C)")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no status line")
    sub = p.add_subparsers(dest="command")
    f = sub.add_parser("fault", help="send one request to a running shim's control channel")
    f.add_argument("--control-port", type=int, required=True, dest="fault_port")
    f.add_argument("op", choices=sorted(CONTROL_OPS))
    f.add_argument("args", nargs="*", metavar="KEY=VALUE",
                   help="arguments, values as JSON (wind_enu_m_s=[1,0,0])")  # fmt: skip
    return p


def _config_from_args(a: argparse.Namespace) -> AutopilotConfig:
    from sim.autopilot.settings import load_autopilot_config

    cfg = load_autopilot_config(a.config) if a.config else load_autopilot_config()
    changes: dict[str, Any] = {}
    for attr, key in (
        ("sysid", "system_id"),
        ("remote_host", "remote_host"),
        ("remote_port", "remote_port"),
        ("local_port", "local_port"),
        ("model", "model"),
        ("rate", "physics_rate_hz"),
        ("control_port", "control_port"),
        ("seed", "seed"),
    ):
        value = getattr(a, attr)
        if value is not None:
            changes[key] = value
    if a.no_ev_required:
        changes["ev_required"] = False
    if a.param:
        changes["params"] = {**cfg.params, **dict(a.param)}
    return cfg.with_changes(**changes)


def _fault(a: argparse.Namespace) -> int:
    req: dict[str, Any] = {"op": a.op}
    for item in a.args:
        key, sep, value = item.partition("=")
        if not sep:
            print(f"argument {item!r}: expected KEY=VALUE", file=sys.stderr)
            return 2
        req[key] = _parse_value(value)
    reply = send_control_request(a.fault_port, req)
    print(json.dumps(reply, indent=2))
    return 0 if reply.get("ok") else 1


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    if a.command == "fault":
        return _fault(a)
    from sim.autopilot.runner import Autopilot

    cfg = _config_from_args(a)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    ap = Autopilot(cfg)
    ap.start()
    try:
        host, port = ap.local_address
        print(
            f"sim.autopilot: system {cfg.system_id} on {host}:{port} -> "
            f"{cfg.remote_host}:{cfg.remote_port}, model {ap.model_name}, "
            f"{cfg.physics_rate_hz:.0f} Hz"
            + (f", control port {cfg.control_port}" if cfg.control_port else ""),
            flush=True,
        )
        elapsed = 0.0
        while not stop.wait(1.0):
            elapsed += 1.0
            if ap.error is not None:
                return 1
            if not a.quiet:
                s = ap.status()
                p = ap.true_state().p_enu_m
                print(
                    f"t={s.time_boot_s:7.1f}s {s.mode.label:8s} "
                    f"{'ARMED' if s.armed else 'disarmed':8s} {s.landed_state.name:9s} "
                    f"pos_enu=({p[0]:+.2f},{p[1]:+.2f},{p[2]:+.2f}) "
                    f"est={s.estimate_source} fs={s.failsafe or '-'} "
                    f"late p99={s.tick_lateness_p99_ms:.1f}ms cpu={s.tick_cpu_p50_ms:.2f}ms "
                    f"rx={s.rx_messages} tx={s.tx_messages}",
                    flush=True,
                )
            if a.duration and elapsed >= a.duration:
                break
    finally:
        ap.stop()
    return 0 if ap.error is None else 1


if __name__ == "__main__":
    sys.exit(main())
