"""``make demo``: the default mission, flown by the real service in the simulator.

    .venv/bin/python -m sim.demo [--out reports/demo] [--controller paper] [--path rates]
        [--vehicle quadro_xl] [--gains NAME] [--mocap-format bridge|rmw_zenoh|natnet]
        [--px4-link mavlink|zenoh]

Starts ``python -m sim run`` (JSBSim + PX4-like autopilot + Zenoh mocap) and
``companion run --config config/companion-sim.toml`` (the service, over MAVSDK and Zenoh,
exactly as on a vehicle; the README's manual path, on the shipped ports), then
commands over Zenoh: take-off -> hover -> figure-eight at 1.2 m/s for 24 s -> land ->
disarm. Afterwards it renders the flight log with ``companion report`` (pictures, RMSE
table, the log itself copied beside them), prints the RMSE scored against the service's
estimate and against the simulator's truth (``python -m sim run --truth-log``), and ends
every process it started. Exit code 0 only when the whole mission succeeded.

``--mocap-format natnet`` (``make demo MOCAP_FORMAT=natnet``): the simulator streams its mocap
as OptiTrack Motive does (``python -m sim run --mocap-format natnet``: NatNet 4.0, y-up, on
127.0.0.1:1510) and ``companion mocap --system optitrack`` reads it with the ``motioncapture``
package's client and puts it on Zenoh for the service: simulator -> NatNet -> bridge ->
Zenoh -> service.

``--px4-link zenoh`` (``make demo PX4_LINK=zenoh COMMAND_PATH=actuators|rates|motors``, issue
24): the service flies through the simulated PX4 1.18's Zenoh bridge (``[px4] link =
"zenoh"``: setpoints as ``vehicle_rates_setpoint``, ``vehicle_torque_setpoint`` +
``vehicle_thrust_setpoint`` or ``actuator_motors``, mocap as ``vehicle_visual_odometry``,
state from ``/fmu/out/*``, commands as ``vehicle_command``); the simulator runs its Zenoh bridge
with MAVLink kept for parameters (``--px4-link zenoh``: ``companion px4 apply`` works, MAVLink
setpoints and vision are ignored, so the flight is the Zenoh link's).

``--mocap-format rmw_zenoh`` (``make demo MOCAP_FORMAT=rmw_zenoh``): the simulator publishes
its mocap as a ROS 2 driver on rmw_zenoh does (``python -m sim run --mocap-format
rmw_zenoh``: rmw_zenoh's key, attachment and liveliness tokens, on run.toml's ``[mocap]
topic``), the service ingests it with ``[mocap] format = "rmw_zenoh"`` and publishes its
odometry the same way (``[ros2] publish_odometry = true``); the demo counts the odometry
messages a plain Zenoh subscriber receives on rmw_zenoh's key and decodes the last one.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sim.harness import (
    COMPANION_SIM,
    PY,
    ROOT,
    RUN_TOML,
    shipped_stack,
    write_service_config,
)
from sim.natnet import natnet_bridge_options

NS = "quad1"


def _say(msg: str) -> None:
    print(f"demo: {msg}", flush=True)


def wait_until(pred: Callable[[], Any], timeout_s: float, what: str) -> Any:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(0.2)
    raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def _odometry_key(cfg: Path) -> str:
    """rmw_zenoh's data key of the service's odometry ([ros2] of ``cfg``)."""
    from companion.io.rmw_zenoh import ODOMETRY, ODOMETRY_TYPE_HASH, dds_type_name, topic_key
    from companion.service.config import load_service_config

    c = load_service_config(cfg)
    topic = c.ros2.topic_for(c.namespace)
    return topic_key(c.ros2.domain_id, topic, dds_type_name(ODOMETRY), ODOMETRY_TYPE_HASH)


def _report_rmw(session: Any, ns: str, odometry: list[bytes]) -> bool:
    """The rmw_zenoh part's figures: mocap ingest counters, the odometry received."""
    from companion.io.commands import get_status

    st = get_status(session, ns, 3.0) or {}
    mi = st.get("mocap_ingest") or {}
    _say(
        f"rmw_zenoh mocap: key {mi.get('key')}, accepted {mi.get('accepted')}, rejected "
        f"{mi.get('rejected')}, sequence lost {mi.get('seq_lost')} / repeated "
        f"{mi.get('seq_repeated')}, ROS publishers announced {mi.get('ros_publishers')}"
    )
    if not odometry:
        _say("FAILED: no odometry arrived on rmw_zenoh's key")
        return False
    from rosbags.typesys import Stores, get_typestore

    msg: Any = get_typestore(Stores.LATEST).deserialize_cdr(odometry[-1], "nav_msgs/msg/Odometry")
    p = msg.pose.pose.position
    _say(
        f"odometry: {len(odometry)} nav_msgs/msg/Odometry messages received; the last "
        f"(decoded by rosbags) at ({p.x:.3f}, {p.y:.3f}, {p.z:.3f}) m in "
        f"{msg.header.frame_id!r}, child {msg.child_frame_id!r}"
    )
    return True


def natnet_bridge_args(service_config: Path) -> list[str]:
    """``companion mocap`` between the simulator's NatNet stream (run.toml's ``[mocap]``
    natnet_port and natnet_body, Motive's y-up frame) and the service: it listens where the
    service's ``[zenoh] connect`` looks for mocap (run.toml's ``[zenoh] listen``) and
    publishes on the service's ``[mocap] key``, told the mocap model's latency as a lab tells
    it Motive's reported latency."""
    from companion.service.config import load_service_config
    from sim.scenario import load_conditions

    run = tomllib.loads(RUN_TOML.read_text())
    svc = load_service_config(service_config)
    latency_ms = load_conditions(run.get("conditions", "paper")).mocap.latency_s * 1e3
    return natnet_bridge_options(
        int(run["mocap"].get("natnet_port", 1510)),
        [f"{run['mocap'].get('natnet_body', 'quad')}={svc.namespace}"],
        run["zenoh"]["listen"],
        "--key", svc.mocap.key, "--latency-ms", f"{latency_ms:g}",
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", default="reports/demo", help="report folder")
    ap.add_argument("--controller", default="paper", choices=("paper", "geometric"))
    ap.add_argument("--path", default="rates", choices=("rates", "actuators", "motors"))
    ap.add_argument(
        "--px4-link",
        default="mavlink",
        choices=("mavlink", "zenoh"),
        help="mavlink: MAVSDK (the simulator is PX4 1.15, 1.13 for --path actuators); zenoh: "
        'PX4\'s own Zenoh bridge ([px4] link = "zenoh"; the simulator is PX4 1.18 with its '
        "bridge, MAVLink only for the parameters)",
    )
    ap.add_argument("--speed", type=float, default=1.2, help="figure-eight speed, m/s")
    ap.add_argument("--duration", type=float, default=24.0, help="figure-eight duration, s")
    ap.add_argument(
        "--vehicle",
        default="quadro_xl",
        help="config/vehicles/<name>.toml; flown with its companion-tune gains "
        "(config/gains/<name>.toml) when they exist, in its own conditions when it has them",
    )
    ap.add_argument("--gains", help="config/gains/<name>.toml (default: the shipped config's)")
    ap.add_argument(
        "--mocap-format",
        default="bridge",
        choices=("bridge", "rmw_zenoh", "natnet"),
        help="bridge: CDR on mocap/quad/pose (as zenoh-bridge-ros2dds); rmw_zenoh: as a ROS 2 "
        "driver on rmw_zenoh, and the service's odometry out to ROS 2 the same way; natnet: "
        "the simulator streams as OptiTrack Motive and companion mocap forwards it",
    )
    args = ap.parse_args(argv)

    from companion.io.commands import send_command, takeoff_when_ready

    out = Path(args.out).resolve()
    work = Path(tempfile.mkdtemp(prefix="companion-demo-"))
    cfg = COMPANION_SIM  # the shipped simulator config, as the README's manual path uses it
    changes: dict[str, Any] = {}
    if (args.controller, args.path) != ("paper", "rates"):
        changes["control"] = {"controller": args.controller, "command_path": args.path}
    if args.path == "actuators":  # no PX4 flies it over MAVLink: the simulator's test mode
        changes["debug"] = {"nonpx4_actuator_path": True}
    vehicle: dict[str, Any] = {}
    own_gains = (ROOT / "config" / "gains" / f"{args.vehicle}.toml").exists()
    if args.vehicle != "quadro_xl":
        vehicle = {"model": args.vehicle, "gains": args.vehicle if own_gains else "default"}
    if args.path in ("actuators", "motors"):
        # the torque paths as tests/integration/test_service_mission.py flies them: the
        # controller at 200 Hz (half the zero-order hold's delay) with the gains `companion
        # tune` found for the vehicle's torque path (config/gains/<vehicle>.toml)
        changes["control"]["control_rate_hz"] = 200.0
        if own_gains:
            vehicle["gains"] = args.vehicle
    if args.gains:
        vehicle["gains"] = args.gains
    if vehicle:
        changes["vehicle"] = vehicle
    rmw = args.mocap_format == "rmw_zenoh"
    if rmw:
        run_mocap = tomllib.loads(RUN_TOML.read_text())["mocap"]
        changes["mocap"] = {
            "format": "rmw_zenoh",
            "topic": run_mocap["topic"],
            "domain_id": run_mocap["domain_id"],
        }
        changes["ros2"] = {"publish_odometry": True}
    zenoh_link = args.px4_link == "zenoh"
    if zenoh_link:
        changes["px4"] = {"link": "zenoh"}
    elif args.path == "motors":
        ap.error("--path motors needs --px4-link zenoh (PX4 has no MAVLink message for it)")
    if changes:
        cfg = write_service_config(work / "companion.toml", changes)
    ok = False
    if zenoh_link:  # PX4 1.17+ ships the Zenoh module: the simulator is 1.18
        sim_args = ["--px4-version", "1.18", "--px4-link", "zenoh"]
    elif args.path == "actuators":
        # over MAVLink: PX4 1.13's message, in the simulator's non-PX4 test mode (a real 1.13
        # sets no offboard flag for it; on current PX4 the path is PX4's Zenoh bridge's)
        sim_args = ["--px4-version", "1.13", "--nonpx4-actuator-offboard"]
    else:
        sim_args = []
    if args.vehicle != "quadro_xl":
        sim_args += ["--vehicle", args.vehicle]
    truth = work / "truth.csv"  # the simulator's truth, to score the flight against it too
    sim_args += ["--truth-log", str(truth)]
    if rmw:
        sim_args += ["--mocap-format", "rmw_zenoh"]
    bridge_args = None
    if args.mocap_format == "natnet":
        sim_args += ["--mocap-format", "natnet"]
        bridge_args = natnet_bridge_args(cfg)
    odometry: list[bytes] = []
    with shipped_stack(work, cfg, _say, sim_args=sim_args, bridge_args=bridge_args) as stack:
        session, state = stack.session, stack.state
        if rmw:
            odom_key = _odometry_key(cfg)
            _say(f"counting the service's odometry on {odom_key}")
            stack_sub = session.declare_subscriber(
                odom_key, lambda s: odometry.append(s.payload.to_bytes())
            )

        def command(line: str) -> None:
            reply = send_command(session, NS, line, 5.0)
            if not reply or not reply.get("accepted"):
                raise RuntimeError(f"command {line!r} was not accepted: {reply}")
            _say(f"{line!r} accepted")

        try:
            wait_until(lambda: state() == "ready", 90.0, "the service to be ready")
            _say("service ready (mocap fresh, PX4 telemetry flowing)")
            reply = takeoff_when_ready(session, NS, 1.0, 20.0)
            if not reply or not reply.get("accepted"):
                raise RuntimeError(f"takeoff was not accepted: {reply}")
            _say("'takeoff 1.0' accepted")
            wait_until(lambda: state() == "flying", 30.0, "take-off")
            _say("hovering")
            time.sleep(3.0)
            command(f"path name=figure8 speed={args.speed:g} duration={args.duration:g}")
            t_path = time.monotonic()
            wait_until(
                lambda: time.monotonic() - t_path > args.duration + 4.0 and state() == "flying",
                args.duration + 30.0,
                "the figure-eight",
            )
            command("land")
            wait_until(lambda: state() in ("ready", "waiting"), 40.0, "landing and disarm")
            _say("landed and disarmed")
            ok = True
            if rmw:
                ok = _report_rmw(session, NS, odometry)
                stack_sub.undeclare()
        except (TimeoutError, RuntimeError) as exc:
            _say(f"FAILED: {exc}")
            for name in ("service.log", "sim.log", "mocap.log"):
                if not (work / name).exists():
                    continue
                tail = (work / name).read_text(errors="replace").splitlines()[-15:]
                print(f"--- last lines of {name} ---\n" + "\n".join(tail), file=sys.stderr)
    # every process has ended here (the ExitStack stopped them)
    logs = sorted((work / "logs").glob("*.mcap"))
    if not logs:
        _say("no flight log was written")
        return 1
    out.mkdir(parents=True, exist_ok=True)
    log = out / logs[-1].name
    shutil.copy2(logs[-1], log)
    for name in ("service.log", "sim.log", "mocap.log", "truth.csv"):
        if (work / name).exists():
            shutil.copy2(work / name, out / name)
    truth_args = ["--truth", str(out / "truth.csv")] if (out / "truth.csv").exists() else []
    rep = subprocess.run(
        [PY, "-m", "companion", "report", str(log), "--out", str(out), *truth_args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    print(rep.stderr, file=sys.stderr, end="")
    if rep.returncode != 0:
        _say(f"companion report failed (exit {rep.returncode})")
        return 1
    summary = json.loads(rep.stdout.strip().splitlines()[-1])
    for row in summary.get("results", []):
        truth_part = (
            f"; against the simulator's truth RMSE {row['truth_rmse_cm']:.2f} cm, "
            f"max {row['truth_max_cm']:.2f} cm"
            if "truth_rmse_cm" in row
            else "; no truth log"
        )
        _say(
            f"{row.get('scenario', 'flight')}: RMSE {row['rmse_cm']:.2f} cm, "
            f"max {row['max_cm']:.2f} cm (3-D position error against the reference, the "
            f"service's estimate as flown){truth_part}"
        )
    _say(f"report written to {out}/ (pictures, table.md, flight log)")
    shutil.rmtree(work, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
