"""``python -m sim``: the hardware-free vehicle, in the foreground.

    python -m sim run [--vehicle quadro_xl] [--config config/sim/run.toml]
    python -m sim fault --port PORT OP [KEY=VALUE ...]

``run`` starts the JSBSim model, the PX4-like autopilot (``sim.autopilot``: MAVLink on UDP,
as PX4 SITL's offboard link) and the mocap publisher (``sim.mocap``: ROS 2 PoseStamped CDR
over Zenoh, through the mocap model's noise and latency), prints a one-line status each
second, and stops cleanly on Ctrl-C or SIGTERM (exit code 0).

Fault hooks from the command line: the autopilot's faults go to its control port
(``[autopilot] control_port``; ops ``drop_link``, ``delay_link``, ``set_packet_loss``,
``set_jitter``, ``stop_heartbeats``, ``restart``, ``fail_motor``, ``gust``, ``push``, ...);
the mocap publisher's to ``[mocap] control_port`` (ops ``mocap_gap duration_s=``,
``mocap_freeze duration_s=``, ``mocap_jump offset_enu_m=x,y,z``,
``mocap_non_finite duration_s=``, ``mocap_latency latency_s=``, ``mocap_wrong_frame frame=``,
``mocap_clear``). ``python -m sim fault --port P status`` prints the vehicle's status.

Exit codes: 0 clean stop; 1 failure at run time; 78 configuration error (the key named);
for ``fault``: 0 done, 1 refused, 2 no reply.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import field
from pathlib import Path
from typing import Any

from companion.config import CONFIG_DIR, ConfigError, Section
from companion.params import integer, load, settings, string
from sim.autopilot.settings import AutopilotConfig, load_autopilot_config
from sim.mocap_model import MocapConfig

EXIT_CONFIG = 78

MOCAP_OPS = {
    "mocap_gap": ("inject_gap", ("duration_s",)),
    "mocap_freeze": ("inject_freeze", ("duration_s",)),
    "mocap_non_finite": ("inject_non_finite", ("duration_s",)),
    "mocap_latency": ("set_extra_latency", ("latency_s",)),
    "mocap_wrong_frame": ("set_wrong_frame", ("frame",)),
    "mocap_clear": ("clear_faults", ()),
    "mocap_publish_log": ("publish_log", ("since_s", "until_s")),
}


@settings
class RunZenoh:
    """``[zenoh]`` of the run config: the mocap publisher's Zenoh session."""

    listen: str = string(default="tcp/127.0.0.1:7448", doc="the service connects here")
    config_file: str = string(
        default="",
        doc="optional Zenoh JSON5 file for the mocap publisher's session (authentication, "
        "TLS, connect endpoints: config/zenoh/mocap-bridge.json5); `listen` is applied on "
        "top of it; relative to the working directory",
    )


@settings
class RunMocap:
    """``[mocap]`` of the run config: the mocap publisher."""

    key: str = string(default="mocap/quad1/pose", doc="Zenoh key of the published poses")
    frame: str = string(choices=("enu", "ned", "yup"), default="enu", doc="published frame")
    control_port: int = integer(0, 65535, "UDP port", default=0, doc="fault hooks, 0 = off")
    seed: int = integer(0, 2**31 - 1, "1", default=1)
    model: MocapConfig = field(default_factory=MocapConfig)  # [mocap.model]


@settings
class RunConfig:
    """``config/sim/run.toml``: what ``python -m sim run`` starts besides the autopilot."""

    autopilot: str = string(
        default="autopilot", doc="config/sim/<name>.toml or a .toml path: the autopilot"
    )
    autopilot_control_port: int = integer(
        0, 65535, "UDP port", default=0, doc="the autopilot's fault hooks; 0: its own setting"
    )
    fifo_priority: int = integer(0, 99, "SCHED_FIFO priority", default=0, doc="0 = normal")
    zenoh: RunZenoh = field(default_factory=RunZenoh)  # [zenoh]
    mocap: RunMocap = field(default_factory=RunMocap)  # [mocap]


def _load_run_config(path: Path, vehicle: str | None) -> tuple[AutopilotConfig, RunConfig]:
    """``config/sim/run.toml``: the autopilot config file, Zenoh and the mocap publisher."""
    s = Section.from_file(path)
    m = s.table("mocap")
    mocap = load(RunMocap, m, model=MocapConfig.from_section(m.table("model")))
    run = load(RunConfig, s, zenoh=load(RunZenoh, s.table("zenoh")), mocap=mocap)
    if run.zenoh.config_file and not Path(run.zenoh.config_file).is_file():
        raise ValueError(f"{path}: [zenoh] config_file {run.zenoh.config_file!r} is not a file")
    ap_name = run.autopilot
    ap_path = Path(ap_name) if ap_name.endswith(".toml") else CONFIG_DIR / "sim" / f"{ap_name}.toml"
    ap_cfg = load_autopilot_config(ap_path)
    if run.autopilot_control_port:
        ap_cfg = ap_cfg.with_changes(control_port=run.autopilot_control_port)
    if vehicle is not None:
        ap_cfg = ap_cfg.with_changes(vehicle=vehicle)
    return ap_cfg, run


def _mocap_control_handler(publisher: Any) -> Callable[[bytes], dict[str, Any]]:
    """Answer ``{"op": "mocap_gap", "duration_s": 1.0}`` with the publisher's fault hooks."""

    def handle(data: bytes) -> dict[str, Any]:
        try:
            req = json.loads(data.decode())
            op = req.pop("op")
            if op == "mocap_jump":
                off = req.get("offset_enu_m", [0.0, 0.0, 0.0])
                publisher.inject_jump(
                    tuple(float(v) for v in off), duration_s=req.get("duration_s")
                )
                return {"ok": True, "result": None}
            if op not in MOCAP_OPS:
                return {"ok": False, "error": f"unknown op {op!r}; known: {sorted(MOCAP_OPS)}"}
            method, names = MOCAP_OPS[op]
            return {"ok": True, "result": getattr(publisher, method)(*[req[n] for n in names])}
        except Exception as exc:
            return {"ok": False, "error": f"{type(exc).__name__}: {exc}"}

    return handle


def _status_line(ap: Any, pub: Any) -> str:
    st = ap.status()
    t = ap.true_state()
    p = t.p_enu_m
    ms = pub.stats()
    return (
        f"t={st.time_boot_s:7.1f}s {'ARMED' if st.armed else 'disarmed':8s} "
        f"mode={st.mode.name:9s} landed={'yes' if st.landed else 'no ':3s} "
        f"p_enu=({p[0]:+6.2f},{p[1]:+6.2f},{p[2]:+6.2f}) m "
        f"vision={'on' if st.fusing_vision else 'off'} mocap_pub={ms.published} "
        f"late_p99={st.tick_lateness_p99_ms:.1f}ms"
        + (f" FAILSAFE:{st.failsafe}" if st.failsafe else "")
    )


def _run(args: argparse.Namespace) -> int:
    import zenoh

    from companion.frames import MocapFrame
    from companion.io.zenoh_session import peer_config
    from sim.autopilot import Autopilot
    from sim.autopilot.runner import ControlChannel, request_realtime
    from sim.mocap import MocapPublisher
    from sim.mocap_model import MocapModel

    try:
        ap_cfg, run = _load_run_config(Path(args.config), args.vehicle)
    except (ConfigError, ValueError) as exc:
        print(f"python -m sim run: configuration error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    # before any thread starts, so the physics, mocap and Zenoh threads all inherit it
    print(f"sim: {request_realtime(run.fifo_priority)}", flush=True)
    autopilot = Autopilot(ap_cfg)
    publisher = None
    control = None
    try:
        autopilot.start()
        listen = [run.zenoh.listen]
        if not run.zenoh.config_file:
            zconf = peer_config(listen=listen)
        else:
            zconf = zenoh.Config.from_file(run.zenoh.config_file)
            zconf.insert_json5("listen/endpoints", json.dumps(listen))
        publisher = MocapPublisher(
            zconf,
            autopilot,  # its physics' true state, stamped with the tick it belongs to
            key=run.mocap.key,
            rate_hz=run.mocap.model.rate_hz,
            model=MocapModel(run.mocap.model, seed=run.mocap.seed),
            frame=MocapFrame(run.mocap.frame),
        )
        publisher.start()
        if run.mocap.control_port:
            control = ControlChannel(
                _mocap_control_handler(publisher), run.mocap.control_port, "sim.mocap.ctl"
            )
            control.start()
        print(
            f"sim: vehicle {ap_cfg.vehicle} ({autopilot.model_name}) sending MAVLink to "
            f"{ap_cfg.remote_host}:{ap_cfg.remote_port} "
            f"(MAVSDK: udpin://0.0.0.0:{ap_cfg.remote_port}); "
            f"mocap on Zenoh key {run.mocap.key} at {run.zenoh.listen}; Ctrl-C stops",
            flush=True,
        )
        next_status = time.monotonic()
        while not stop.is_set():
            if not autopilot.running:
                print(f"sim: the autopilot stopped: {autopilot.error}", file=sys.stderr)
                return 1
            if not args.quiet and time.monotonic() >= next_status:
                print(_status_line(autopilot, publisher), flush=True)
                next_status += 1.0
            stop.wait(0.1)
        return 0
    finally:
        if control is not None:
            control.stop()
        if publisher is not None:
            publisher.stop()
        autopilot.stop()
        print("sim: stopped", flush=True)


def _parse_value(text: str) -> Any:
    if "," in text:
        return [float(v) for v in text.split(",")]
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def _fault(args: argparse.Namespace) -> int:
    req: dict[str, Any] = {"op": args.op}
    for kv in args.kv:
        key, sep, value = kv.partition("=")
        if not sep:
            print(f"python -m sim fault: expected KEY=VALUE, got {kv!r}", file=sys.stderr)
            return 64
        req[key] = _parse_value(value)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.settimeout(args.timeout)
            sock.sendto(json.dumps(req).encode(), ("127.0.0.1", args.port))
            data, _ = sock.recvfrom(65535)
    except TimeoutError:
        print(f"no reply on 127.0.0.1:{args.port}", file=sys.stderr)
        return 2
    reply = json.loads(data.decode())
    print(json.dumps(reply, indent=1))
    return 0 if reply.get("ok") else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m sim", description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the simulated vehicle in the foreground")
    r.add_argument(
        "--vehicle", help="config/vehicles/<name>.toml (default: the autopilot config's)"
    )
    r.add_argument("--config", default=str(CONFIG_DIR / "sim" / "run.toml"), help="run config")
    r.add_argument("--quiet", action="store_true", help="no status line")
    f = sub.add_parser("fault", help="send a fault/control request to a running sim")
    f.add_argument("--port", type=int, required=True, help="autopilot or mocap control port")
    f.add_argument("--timeout", type=float, default=3.0)
    f.add_argument("op", help="operation, e.g. drop_link, mocap_gap, status")
    f.add_argument("kv", nargs="*", metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    return _run(args) if args.cmd == "run" else _fault(args)


if __name__ == "__main__":
    raise SystemExit(main())
