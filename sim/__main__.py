"""``python -m sim``: the hardware-free vehicle, in the foreground; the one simulator launcher.

    python -m sim run [--config config/sim/run.toml] [--vehicle quadro_xl] [options]
    python -m sim fault [--port 14590] OP [KEY=VALUE ...]
    python -m sim autotune [--vehicle quadro_xl] [--conditions paper] [--rise-time S] [--write]

``run`` starts the JSBSim model, the PX4-like autopilot (``sim.autopilot``: MAVLink on UDP,
as PX4 SITL's offboard link) and the mocap publisher (``sim.mocap``: ROS 2 PoseStamped CDR
over Zenoh, through the mocap model's noise and latency), serves the control channel
(:mod:`sim.control`: JSON lines over TCP on 127.0.0.1, ``control_port``), prints a one-line
status each second, and stops cleanly on Ctrl-C or SIGTERM (exit code 0). Settings come from
``config/sim/run.toml``; the options override them for one run (each test runs its own
simulator on its own ports):

    --mav-port P --mav-local-port P   MAVSDK's udpin port; the port the vehicle binds (0: any)
    --control-port P                  the control channel (0: none)
    --zenoh-listen L --zenoh-connect L --zenoh-config FILE   the mocap publisher's session
    --zenoh-mode client               ... as a client of a fleet's Zenoh router (companion
                                      router): --zenoh-connect names the router, no listen
    --ns NS                           the vehicle's namespace: mocap key mocap/NS/pose (a
                                      second simulator beside the first also needs its own
                                      --mav-port, --mav-local-port and --control-port)
    --mocap-key K --mocap-frame F --mocap-latency S          what it publishes
    --mocap-format rmw_zenoh --mocap-topic T --ros-domain-id D  publish as a ROS 2 driver
                                      on rmw_zenoh (key, attachment, liveliness tokens)
    --mocap-format natnet --natnet-port P --natnet-body NAME   stream as OptiTrack Motive
                                      does (sim.natnet: NatNet 4.0 on 127.0.0.1, y-up), for
                                      companion mocap --system optitrack; no Zenoh
    --no-mocap                        the autopilot alone
    --truth-log FILE                  the true mocap body point as CSV (sim.truth), for
                                      companion report --truth
    --px4-version 1.18 --px4-link zenoh|both   PX4 v1.18's Zenoh bridge (sim.autopilot.
                                      zenoh_bridge: /fmu/in, /fmu/out as its zenoh module),
                                      on the mocap publisher's session unless
    --px4-zenoh-listen L --px4-zenoh-connect L --px4-zenoh-mode client  give it its own;
    --px4-zenoh-domain N --px4-zenoh-ns NS   ZENOH_DOMAIN_ID, a topic prefix
    --model M --yaw-deg D --param NAME=VALUE --no-ev-required --fifo-priority N --seed N
    --conditions NAME --without EFFECT,...   the world (default paper: the benchmark's), and
                                      effects switched off by name (sim.scenario.EFFECTS)

``fault`` sends one control request (the autopilot's faults ``drop_link duration_s=0.5``,
``set_packet_loss probability=0.2``, ``restart``, ``fail_motor``, ``gust``, ``push``, ...;
the mocap publisher's ``mocap_gap duration_s=1``, ``mocap_freeze``, ``mocap_jump
offset_enu_m=5,0,0``, ``mocap_latency latency_s=0.2``, ``mocap_wrong_frame frame=ned``,
``mocap_clear``; bad autopilot data ``bad_telemetry stream=imu kind=frozen duration_s=2``
(streams imu | attitude | local_position, kinds non_finite | implausible | frozen |
time_jump | time_back); ``status``; ``ops`` lists them all) and prints the reply.

``autotune`` runs PX4's attitude autotuner on the simulated airframe (:mod:`sim.autotune`:
excitation, ARX identification, GMVC pole placement, PX4's checks), prints the identified
models and the gains as JSON, and with ``--write`` stores them in the vehicle file's ``[px4]``
table, which the simulator's PX4 boots with.

Exit codes: 0 clean stop; 1 failure at run time; 78 configuration error (the key named),
or the ``[sim]`` extra not installed (an onboard install: ``pip install 'companion[sim]'``);
for ``fault``: 0 done, 1 refused, 2 no reply, 64 usage.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import sys
import threading
import time
from dataclasses import field, replace
from pathlib import Path
from typing import Any

from companion.cli.common import MissingExtra, require_extra
from companion.config import CONFIG_DIR, load_vehicle
from companion.params import integer, load, settings, string
from companion.section import ConfigError, Section
from sim.autopilot.settings import AutopilotConfig, load_autopilot_config

EXIT_CONFIG = 78


@settings
class RunZenoh:
    """``[zenoh]`` of the run config: the mocap publisher's Zenoh session."""

    listen: str = string(default="tcp/127.0.0.1:7448", doc="the service connects here")
    mode: str = string(
        choices=("peer", "client"),
        default="peer",
        doc="client: the publisher connects to a fleet's Zenoh router (--zenoh-connect) and "
        "listens nowhere (`listen` is ignored)",
    )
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
    format: str = string(
        choices=("bridge", "rmw_zenoh", "natnet"),
        default="bridge",
        doc="bridge: CDR on `key`; rmw_zenoh: as a ROS 2 driver on rmw_zenoh (sim.mocap); "
        "natnet: as OptiTrack Motive streams (sim.natnet), for companion mocap, no Zenoh",
    )
    domain_id: int = integer(0, 232, "ROS_DOMAIN_ID", default=0, doc="format rmw_zenoh")
    topic: str = string(default="/vrpn_mocap/quad/pose", doc="format rmw_zenoh: ROS topic")
    natnet_port: int = integer(
        1, 65535, "UDP port", default=1510, doc="format natnet: the command port (Motive's 1510)"
    )
    natnet_body: str = string(default="quad", doc="format natnet: the rigid body's name")


@settings
class RunConfig:
    """``config/sim/run.toml``: what ``python -m sim run`` starts besides the autopilot."""

    autopilot: str = string(
        default="autopilot", doc="config/sim/<name>.toml or a .toml path: the autopilot"
    )
    conditions: str = string(
        default="paper",
        doc="config/scenarios/conditions/<name>.toml or a .toml path: the true vehicle, its "
        "disturbances, sensors and battery (the lockstep benchmark's world)",
    )
    control_port: int = integer(
        0, 65535, "TCP port", default=0, doc="the control channel (sim.control); 0: none"
    )
    fifo_priority: int = integer(0, 99, "SCHED_FIFO priority", default=0, doc="0 = normal")
    zenoh: RunZenoh = field(default_factory=RunZenoh)  # [zenoh]
    mocap: RunMocap = field(default_factory=RunMocap)  # [mocap]


def _load_run_config(path: Path) -> tuple[AutopilotConfig, RunConfig]:
    """``config/sim/run.toml``: the autopilot config file, Zenoh and the mocap publisher."""
    s = Section.from_file(path)
    mocap = load(RunMocap, s.table("mocap"))
    run = load(RunConfig, s, zenoh=load(RunZenoh, s.table("zenoh")), mocap=mocap)
    ap_name = run.autopilot
    ap_path = Path(ap_name) if ap_name.endswith(".toml") else CONFIG_DIR / "sim" / f"{ap_name}.toml"
    return load_autopilot_config(ap_path), run


def _with_options(
    ap_cfg: AutopilotConfig, run: RunConfig, args: argparse.Namespace
) -> tuple[AutopilotConfig, RunConfig]:
    """The run's settings with the command line's overrides applied."""
    ap: dict[str, Any] = {}
    for opt, key in (
        ("mav_port", "remote_port"),
        ("mav_local_port", "local_port"),
        ("model", "model"),
        ("vehicle", "vehicle"),
        ("seed", "seed"),
        ("px4_version", "px4_version"),
        ("gcs_port", "gcs_remote_port"),
        ("gcs_local_port", "gcs_local_port"),
    ):
        if getattr(args, opt) is not None:
            ap[key] = getattr(args, opt)
    if args.yaw_deg is not None:
        ap["initial_yaw_enu_rad"] = math.radians(args.yaw_deg)
    if args.no_ev_required:
        ap["ev_required"] = False
    if args.param:
        ap["params"] = {**ap_cfg.params, **dict(args.param)}
    mocap: dict[str, Any] = {}
    if args.mocap_key is not None:
        mocap["key"] = args.mocap_key
    if args.mocap_frame is not None:
        mocap["frame"] = args.mocap_frame
    for opt, key in (
        ("mocap_format", "format"),
        ("mocap_topic", "topic"),
        ("ros_domain_id", "domain_id"),
        ("natnet_port", "natnet_port"),
        ("natnet_body", "natnet_body"),
    ):
        if getattr(args, opt) is not None:
            mocap[key] = getattr(args, opt)
    zen: dict[str, Any] = {}
    if args.zenoh_listen is not None:
        zen["listen"] = args.zenoh_listen
    if args.zenoh_config is not None:
        zen["config_file"] = args.zenoh_config
    if args.zenoh_mode is not None:
        zen["mode"] = args.zenoh_mode
    if args.ns is not None:
        from companion.keyexpr import key_expr_error

        why = key_expr_error(args.ns) or ("no wildcards" if "*" in args.ns else None)
        if why:
            raise ValueError(f"--ns {args.ns!r} is not a vehicle namespace: {why}")
        if args.mocap_key is None:
            mocap["key"] = f"mocap/{args.ns}/pose"
    top: dict[str, Any] = {}
    if args.control_port is not None:
        top["control_port"] = args.control_port
    if args.fifo_priority is not None:
        top["fifo_priority"] = args.fifo_priority
    if args.conditions is not None:
        top["conditions"] = args.conditions
    run = replace(run, mocap=replace(run.mocap, **mocap), zenoh=replace(run.zenoh, **zen), **top)
    if run.zenoh.mode == "client" and not args.zenoh_connect and not run.zenoh.config_file:
        raise ValueError(
            "--zenoh-mode client needs the router: --zenoh-connect tcp/HOST:7447 (or a "
            "--zenoh-config file naming it)"
        )
    if run.mocap.format == "natnet" and args.mocap_frame is None:
        run = replace(run, mocap=replace(run.mocap, frame="yup"))  # Motive's default up axis
    if run.mocap.format == "rmw_zenoh":  # a bad topic or domain id is a configuration error
        from sim.mocap import rmw_topic_key

        rmw_topic_key(_rmw_topic(run.mocap))
    return ap_cfg.with_changes(**ap), run


def _rmw_topic(m: RunMocap) -> Any:
    """The publisher's rmw_zenoh topic (format rmw_zenoh), else ``None``."""
    from sim.mocap import RmwMocapTopic

    return RmwMocapTopic(m.domain_id, m.topic) if m.format == "rmw_zenoh" else None


def _mocap_session(run: RunConfig, connect: list[str]) -> Any:
    """The mocap publisher's Zenoh config: peer mode on ``listen``, or the JSON5 file with
    ``listen`` (and ``--zenoh-connect``) on top of it; in client mode a client of the router
    at ``--zenoh-connect`` (or the file's), listening nowhere."""
    import zenoh

    from companion.io.zenoh_session import peer_config, session_config

    if run.zenoh.mode == "client":
        return session_config("client", connect=connect, config_file=run.zenoh.config_file or None)
    listen = [run.zenoh.listen]
    if not run.zenoh.config_file:
        return peer_config(listen=listen, connect=connect)
    conf = zenoh.Config.from_file(run.zenoh.config_file)
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    return conf


def _where(run: RunConfig, connect: list[str]) -> str:
    """Where the mocap publisher's session is, for the start-up line."""
    if run.zenoh.mode == "client":
        return f"through the Zenoh router at {', '.join(connect) or run.zenoh.config_file}"
    return f"at {run.zenoh.listen}"


def _status(autopilot: Any, publisher: Any) -> dict[str, Any]:
    """The control channel's ``status``: the autopilot's status, the true state and the
    monotonic time it belongs to, the publisher's counters (and PX4's Zenoh bridge's)."""
    from sim.autopilot.runner import status_dict

    out = status_dict(autopilot.status())
    t, t_mono = autopilot.stamped_true_state()
    out["t_mono_s"] = t_mono
    out["p_enu_m"] = t.p_enu_m.tolist()
    out["v_enu_m_s"] = t.v_enu_m_s.tolist()
    out["R_enu_flu"] = t.R_enu_flu.tolist()
    out["mocap"] = None if publisher is None else dataclasses.asdict(publisher.stats())
    if autopilot.zenoh_bridge is not None:  # --px4-link zenoh|both: what the bridge moved
        out["px4_zenoh"] = autopilot.zenoh_counters()
    return out


def _status_line(ap: Any, pub: Any) -> str:
    st = ap.status()
    p = ap.true_state().p_enu_m
    mocap = "" if pub is None else f"mocap_pub={pub.stats().published} "
    return (
        f"t={st.time_boot_s:7.1f}s {'ARMED' if st.armed else 'disarmed':8s} "
        f"mode={st.mode.name:9s} landed={'yes' if st.landed else 'no ':3s} "
        f"p_enu=({p[0]:+6.2f},{p[1]:+6.2f},{p[2]:+6.2f}) m "
        f"vision={'on' if st.fusing_vision else 'off'} {mocap}"
        f"late_p99={st.tick_lateness_p99_ms:.1f}ms"
        + (f" FAILSAFE:{st.failsafe}" if st.failsafe else "")
    )


def _world(run: RunConfig, ap_cfg: AutopilotConfig, args: argparse.Namespace) -> Any:
    """The conditions the vehicle flies in (``sim.scenario.Conditions``): the run's file
    (or, when that file describes another vehicle and no ``--conditions`` was given, the
    vehicle's own ``conditions/<vehicle>.toml``), less ``--without``'s effects, with
    ``--mocap-latency``."""
    from sim.scenario import conditions_for, load_conditions

    world = load_conditions(run.conditions)
    told_name = load_vehicle(ap_cfg.vehicle).name
    if args.conditions is None and world.told_vehicle not in ("", told_name):
        world = load_conditions(conditions_for(told_name, None, default=run.conditions))
    if args.without:
        world = world.without(args.without.split(","), load_vehicle(ap_cfg.vehicle))
    if args.mocap_latency is not None:
        world = replace(world, mocap=replace(world.mocap, latency_s=args.mocap_latency))
    return world


def _run(args: argparse.Namespace) -> int:
    from companion.frames import MocapFrame
    from sim.autopilot import Autopilot
    from sim.autopilot.runner import request_realtime
    from sim.control import ControlServer, parts
    from sim.disturbances import Disturbances, Environment
    from sim.mocap import MocapPublisher
    from sim.mocap_model import MocapModel

    try:
        ap_cfg, run = _with_options(*_load_run_config(Path(args.config)), args)
        world = _world(run, ap_cfg, args)
        _check_px4_link(args, ap_cfg)
    except (ConfigError, ValueError) as exc:
        print(f"python -m sim run: configuration error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    ap_cfg = ap_cfg.with_changes(imu_errors=world.imu_errors)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    # before any thread starts, so the physics, mocap and Zenoh threads all inherit it
    print(f"sim: {request_realtime(run.fifo_priority)}", flush=True)
    told = load_vehicle(ap_cfg.vehicle)
    autopilot = Autopilot(
        ap_cfg,
        true_vehicle=world.true_vehicle(told),
        told=told,
        environment=Environment(
            Disturbances(world.disturbances, seed=world.seed + 1), world.battery
        ),
        px4_link=args.px4_link,
    )
    publisher = None
    control = None
    truth_log = None
    try:
        autopilot.start()
        if args.truth_log:
            from sim.truth import TruthLogger

            truth_log = TruthLogger(
                autopilot, Path(args.truth_log), world.mocap.body_point_flu_m
            ).start()
        if not args.no_mocap:
            natnet = None
            if run.mocap.format == "natnet":
                from sim.mocap import NATNET_BODY_ID
                from sim.natnet import NatNetServer

                natnet = NatNetServer(
                    [(NATNET_BODY_ID, run.mocap.natnet_body)], command_port=run.mocap.natnet_port
                )
            publisher = MocapPublisher(
                None if natnet else _mocap_session(run, args.zenoh_connect),
                autopilot,  # its physics' true state, stamped with the tick it belongs to
                natnet=natnet,
                key=run.mocap.key,
                rmw_zenoh=_rmw_topic(run.mocap),
                rate_hz=world.mocap.rate_hz,
                model=MocapModel(world.mocap, seed=world.seed + 2),
                frame=MocapFrame(run.mocap.frame),
            )
            publisher.start()
        bridge_where = ""
        if args.px4_link != "mavlink":
            bridge_where = _start_px4_zenoh(autopilot, publisher, run, args)
        if run.control_port:
            pub = publisher
            control = ControlServer(
                parts(autopilot, pub, lambda: _status(autopilot, pub)), run.control_port
            ).start()
        if publisher is None:
            mocap = "no mocap"
        elif publisher.natnet is not None:
            nn = publisher.natnet
            mocap = (
                f"mocap as OptiTrack Motive (NatNet 4.0, rigid body {run.mocap.natnet_body!r}, "
                f"frame {run.mocap.frame}) on udp/{nn.host}:{nn.command_port}, frames to "
                f"each client at port {nn.data_port}"
            )
        else:
            mocap = (
                f"mocap{' (rmw_zenoh)' if publisher.rmw_zenoh else ''} on Zenoh key "
                f"{publisher.key} {_where(run, args.zenoh_connect)}"
            )
        print(
            f"sim: vehicle {ap_cfg.vehicle} ({autopilot.model_name}) sending MAVLink to "
            f"{ap_cfg.remote_host}:{ap_cfg.remote_port} in conditions {world.name}"
            + (f" without {', '.join(args.without.split(','))}" if args.without else "")
            + " "
            f"(MAVSDK: udpin://127.0.0.1:{ap_cfg.remote_port}); {mocap}; "
            + (f"control on 127.0.0.1:{control.port}; " if control is not None else "")
            + (f"PX4's Zenoh bridge {bridge_where}; " if bridge_where else "")
            + "Ctrl-C stops",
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
        if truth_log is not None:
            truth_log.stop()
        autopilot.stop()
        print("sim: stopped", flush=True)


def _check_px4_link(args: argparse.Namespace, ap_cfg: AutopilotConfig) -> None:
    """The Zenoh bridge's options make sense together (a configuration error otherwise)."""
    own = args.px4_zenoh_listen or args.px4_zenoh_connect or args.px4_zenoh_mode
    if args.px4_link == "mavlink":
        if own:
            raise ValueError("--px4-zenoh-* options need --px4-link zenoh or both")
        return
    if ap_cfg.px4_version != "1.18":
        raise ValueError(
            f"--px4-link {args.px4_link} needs --px4-version 1.18 (PX4's zenoh module ships "
            f"from v1.17; the autopilot is {ap_cfg.px4_version})"
        )
    if args.px4_zenoh_mode == "client" and (args.px4_zenoh_listen or not args.px4_zenoh_connect):
        raise ValueError("--px4-zenoh-mode client connects to a router: --px4-zenoh-connect "
                         "tcp/HOST:7447, and listens nowhere")  # fmt: skip
    if not 0 <= args.px4_zenoh_domain <= 232:
        raise ValueError(f"--px4-zenoh-domain {args.px4_zenoh_domain} is outside 0..232")
    from companion.io.px4_zenoh import data_key

    data_key("/fmu/out/vehicle_status", "VehicleStatus", namespace=args.px4_zenoh_ns)


def _start_px4_zenoh(autopilot: Any, publisher: Any, run: RunConfig, args: Any) -> str:
    """Start PX4's Zenoh bridge; where it is, for the start-up line."""
    from companion.io.zenoh_session import peer_config, session_config
    from sim.autopilot.zenoh_bridge import PX4ZenohConfig

    common = {"domain_id": args.px4_zenoh_domain, "namespace": args.px4_zenoh_ns}
    if args.px4_zenoh_mode == "client":
        conf = session_config("client", connect=args.px4_zenoh_connect)
        where = f"as a client of {', '.join(args.px4_zenoh_connect)}"
        cfg = PX4ZenohConfig(zenoh_config=conf, **common)
    elif args.px4_zenoh_listen or args.px4_zenoh_connect:
        listen = [args.px4_zenoh_listen] if args.px4_zenoh_listen else []
        conf = peer_config(listen=listen, connect=args.px4_zenoh_connect)
        where = f"at {args.px4_zenoh_listen or ', '.join(args.px4_zenoh_connect)}"
        cfg = PX4ZenohConfig(zenoh_config=conf, **common)
    elif publisher is not None and publisher.session is not None:
        cfg = PX4ZenohConfig(session=publisher.session, **common)
        where = f"on the mocap session {_where(run, args.zenoh_connect)}"
    else:
        cfg = PX4ZenohConfig(zenoh_config=_mocap_session(run, args.zenoh_connect), **common)
        where = _where(run, args.zenoh_connect)
    autopilot.start_zenoh_bridge(cfg)
    return where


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
    from sim.control import ControlClient, ControlError

    req: dict[str, Any] = {"op": args.op}
    for kv in args.kv:
        key, sep, value = kv.partition("=")
        if not sep:
            print(f"python -m sim fault: expected KEY=VALUE, got {kv!r}", file=sys.stderr)
            return 64
        req[key] = _parse_value(value)
    try:
        with ControlClient(args.port, args.timeout) as client:
            reply = client.request(req)
    except ControlError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    print(json.dumps(reply, indent=1))
    return 0 if reply.get("ok") else 1


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=VALUE")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: {value!r} is not a number") from None


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m sim", description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the simulated vehicle in the foreground")
    r.add_argument("--config", default=str(CONFIG_DIR / "sim" / "run.toml"), help="run config")
    r.add_argument("--vehicle", help="config/vehicles/<name>.toml (default: the autopilot's)")
    r.add_argument("--quiet", action="store_true", help="no status line")
    r.add_argument("--mav-port", type=int, help="MAVSDK's udpin port (the vehicle sends there)")
    r.add_argument("--mav-local-port", type=int, help="the port the vehicle binds (0: any)")
    r.add_argument("--control-port", type=int, help="the control channel's TCP port (0: none)")
    r.add_argument("--zenoh-listen", help="the mocap publisher's Zenoh listen locator")
    r.add_argument(
        "--zenoh-connect", action="append", default=[], help="connect to it too (repeatable)"
    )
    r.add_argument("--zenoh-config", help="Zenoh JSON5 file for the mocap session (auth, TLS)")
    r.add_argument(
        "--zenoh-mode",
        choices=("peer", "client"),
        help="client: the mocap session connects to a Zenoh router (--zenoh-connect)",
    )
    r.add_argument("--ns", help="the vehicle's namespace: mocap key mocap/NS/pose")
    r.add_argument("--mocap-key", help="Zenoh key of the published poses")
    r.add_argument("--mocap-frame", choices=("enu", "ned", "yup"), help="published frame")
    r.add_argument("--mocap-latency", type=float, help="the mocap model's latency, s")
    r.add_argument(
        "--mocap-format",
        choices=("bridge", "rmw_zenoh", "natnet"),
        help="bridge (CDR on the key), rmw_zenoh, or natnet (as OptiTrack Motive; frame yup "
        "unless --mocap-frame says otherwise)",
    )
    r.add_argument("--natnet-port", type=int, help="format natnet: the command port (1510)")
    r.add_argument("--natnet-body", help="format natnet: the rigid body's name (quad)")
    r.add_argument("--mocap-topic", help="format rmw_zenoh: the ROS 2 topic")
    r.add_argument("--ros-domain-id", type=int, help="format rmw_zenoh: ROS_DOMAIN_ID")
    r.add_argument("--no-mocap", action="store_true", help="the autopilot alone")
    r.add_argument("--truth-log", help="write the true position as CSV here (sim.truth)")
    r.add_argument("--model", choices=("auto", "jsbsim", "ideal"), help="physics model")
    r.add_argument("--yaw-deg", type=float, help="initial heading, ENU (deg)")
    r.add_argument("--seed", type=int, help="the autopilot's packet-loss and jitter draws")
    r.add_argument(
        "--param", action="append", type=_param, default=[], metavar="NAME=VALUE",
        help="a PX4 parameter (repeatable)",
    )  # fmt: skip
    r.add_argument("--no-ev-required", action="store_true", help="arm before vision arrives")
    r.add_argument(
        "--px4-version", choices=("1.18", "1.15", "1.13"), help="the PX4 the autopilot behaves as"
    )
    r.add_argument(
        "--px4-link",
        choices=("mavlink", "zenoh", "both"),
        default="mavlink",
        help="mavlink (default); both: PX4 v1.18's Zenoh bridge too (sim.autopilot.zenoh_bridge:"
        " /fmu/in, /fmu/out); zenoh: the bridge, and MAVLink without offboard setpoints and "
        "vision (parameters, commands and telemetry stay); needs --px4-version 1.18",
    )
    r.add_argument(
        "--px4-zenoh-listen",
        help="the bridge's own peer session listens here (default: it shares the mocap "
        "publisher's session, so it is on the same locator)",
    )
    r.add_argument(
        "--px4-zenoh-connect", action="append", default=[], help="the bridge connects here "
        "(repeatable; with --px4-zenoh-mode client: the router, as PX4's net.txt)",
    )  # fmt: skip
    r.add_argument(
        "--px4-zenoh-mode", choices=("peer", "client"),
        help="the bridge's own session: peer, or client of a router (PX4's default mode)",
    )  # fmt: skip
    r.add_argument("--px4-zenoh-domain", type=int, default=0, help="ZENOH_DOMAIN_ID (0..232)")
    r.add_argument(
        "--px4-zenoh-ns", default="", help="a namespace before /fmu/... (PX4's default: none)"
    )
    r.add_argument("--gcs-port", type=int, help="ground station instance sends here (0: none)")
    r.add_argument("--gcs-local-port", type=int, help="the ground station instance's own port")
    r.add_argument("--fifo-priority", type=int, help="SCHED_FIFO priority (0: normal)")
    r.add_argument("--conditions", help="config/scenarios/conditions/<name>.toml (default paper)")
    r.add_argument(
        "--without", default="", help="effects off: sim.scenario.EFFECTS, comma-separated"
    )
    t = sub.add_parser("autotune", help="PX4's attitude autotuner on the simulated airframe")
    t.add_argument("--vehicle", default="quadro_xl", help="config/vehicles/<name>.toml")
    t.add_argument("--conditions", default="paper", help="config/scenarios/conditions/<name>")
    t.add_argument("--rise-time", type=float, help="MC_AT_RISE_TIME, s (default: chosen)")
    t.add_argument("--seed", type=int, default=0, help="turbulence and gyro noise draws")
    t.add_argument("--from-defaults", action="store_true", help="identify with PX4's defaults")
    t.add_argument("--write", action="store_true", help="store the gains in the vehicle file")
    f = sub.add_parser("fault", help="send one control request to a running simulator")
    f.add_argument("--port", type=int, default=14590, help="its control port (run.toml)")
    f.add_argument("--timeout", type=float, default=5.0)
    f.add_argument("op", help="operation, e.g. drop_link, mocap_gap, status, ops")
    f.add_argument("kv", nargs="*", metavar="KEY=VALUE")
    return ap


def _autotune(args: argparse.Namespace) -> int:
    from companion.config import load_vehicle
    from companion.section import ConfigError
    from sim import autotune as at
    from sim.autopilot.rate_control import load_rate_control_params
    from sim.scenario import load_conditions

    try:
        vehicle = load_vehicle(args.vehicle)
        conditions = load_conditions(args.conditions)
        inner = load_rate_control_params(vehicle=None if args.from_defaults else vehicle)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 78
    try:
        result = at.autotune(vehicle, conditions, inner, rise_time_s=args.rise_time, seed=args.seed)
    except (ValueError, FloatingPointError) as exc:
        print(f"autotune failed: {exc}", file=sys.stderr)
        return 1
    report = at.report(result, vehicle=vehicle.name, conditions=conditions.name, seed=args.seed)
    print(json.dumps(report, indent=1))
    if not result.accepted():
        print("PX4 would not apply these gains (its checks failed)", file=sys.stderr)
        return 1
    if args.write:
        path = at.write_vehicle_gains(args.vehicle, result, conditions=conditions.name)
        print(f"wrote the [px4] table of {path}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.cmd in ("run", "autotune"):  # `fault` is a light client: it needs no extra
        try:
            require_extra(args.cmd, "sim", program="python -m sim")
        except MissingExtra as exc:
            print(exc, file=sys.stderr)
            return EXIT_CONFIG
    if args.cmd == "autotune":
        return _autotune(args)
    return _run(args) if args.cmd == "run" else _fault(args)


if __name__ == "__main__":
    raise SystemExit(main())
