"""A simulator process for the service's integration tests (until ``python -m sim run``
exists): ``sim.autopilot.Autopilot`` (JSBSim physics, PX4-like MAVLink on UDP) plus
``sim.mocap.MocapPublisher`` publishing the same physics' true pose (through
``sim.mocap_model.MocapModel``: 120 Hz, 1 mm / 0.3 deg noise, 5 ms latency) on Zenoh.

    python tests/integration/sim_process.py --mav-port 14601 --zenoh-listen tcp/127.0.0.1:7501
        [--key mocap/quad/pose] [--param COM_OF_LOSS_T=1.0 ...] [--model jsbsim]
        [--zenoh-config FILE] [--zenoh-connect tcp/127.0.0.1:7447 ...]

``--zenoh-config`` opens the mocap publisher's session from a Zenoh JSON5 file
(authentication, TLS: config/zenoh/mocap-bridge.json5); the listen endpoint still comes
from ``--zenoh-listen``, and ``--zenoh-connect`` (repeatable) replaces the file's connect
endpoints (a secured vehicle only listens: the bridge connects to it).

Control over stdin/stdout, one JSON object per line::

    -> {"op": "status"}                     <- {"ok": true, "result": {...}}
    -> {"op": "mocap.inject_gap", "args": [1.0]}
    -> {"op": "ap.drop_link", "kwargs": {"duration_s": 0.5}}
    -> {"op": "stop"}

``status`` returns the autopilot status (armed, mode, landed, failsafe, ...), the true
pose and the mocap publisher counters. The first line printed is ``{"ready": true, ...}``.
The process stops on ``stop``, on EOF of stdin (the test died) and on SIGTERM.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import sys
import threading
from typing import Any

import zenoh

from companion.frames import MocapFrame
from companion.io.zenoh_session import peer_config
from sim.autopilot import Autopilot
from sim.autopilot.runner import _status_dict
from sim.autopilot.settings import AutopilotConfig
from sim.mocap import MocapPublisher
from sim.mocap_model import MocapConfig, MocapModel


def _param(text: str) -> tuple[str, float]:
    name, _, value = text.partition("=")
    return name, float(value)


def _zenoh_config(args: argparse.Namespace) -> zenoh.Config:
    """The mocap publisher's session: peer defaults, or ``--zenoh-config`` with the endpoints."""
    if args.zenoh_config is None:
        return peer_config(listen=[args.zenoh_listen], connect=args.zenoh_connect)
    conf = zenoh.Config.from_file(args.zenoh_config)
    conf.insert_json5("listen/endpoints", json.dumps([args.zenoh_listen]))
    if args.zenoh_connect:
        conf.insert_json5("connect/endpoints", json.dumps(args.zenoh_connect))
    return conf


def main() -> int:
    ap_ = argparse.ArgumentParser()
    ap_.add_argument("--mav-port", type=int, required=True, help="MAVSDK's udpin port")
    ap_.add_argument("--zenoh-listen", required=True)
    ap_.add_argument("--key", default="mocap/quad/pose")
    ap_.add_argument("--model", default="jsbsim")
    ap_.add_argument("--param", action="append", type=_param, default=[])
    ap_.add_argument("--mocap-latency", type=float, default=0.005)
    ap_.add_argument("--frame", default="enu")
    ap_.add_argument("--yaw-deg", type=float, default=0.0, help="initial heading, ENU")
    ap_.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 file for the mocap session")
    ap_.add_argument("--zenoh-connect", action="append", default=[], help="endpoint to connect to")
    args = ap_.parse_args()

    cfg = AutopilotConfig(
        remote_port=args.mav_port,
        local_port=0,
        model=args.model,
        params=dict(args.param),
        initial_yaw_enu_rad=math.radians(args.yaw_deg),
    )
    autopilot = Autopilot(cfg)
    autopilot.start()
    model = MocapModel(MocapConfig(rate_hz=120.0, latency_s=args.mocap_latency), seed=1)
    pub = MocapPublisher(
        _zenoh_config(args),
        autopilot,  # its physics' true state, stamped with the tick it belongs to
        key=args.key,
        rate_hz=120.0,
        model=model,
        frame=MocapFrame(args.frame),
    )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        pub.start()
        print(json.dumps({"ready": True, "physics": autopilot.model_name}), flush=True)

        def serve() -> None:
            for line in sys.stdin:
                if stop.is_set():
                    break
                try:
                    req = json.loads(line)
                    reply = {"ok": True, "result": handle(req)}
                except Exception as exc:
                    reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
                print(json.dumps(reply, default=str), flush=True)
                if req.get("op") == "stop":
                    break
            stop.set()

        def handle(req: dict[str, Any]) -> Any:
            op = req["op"]
            if op == "stop":
                return None
            if op == "status":
                s = _status_dict(autopilot.status())
                t, t_mono = autopilot.stamped_true_state()
                s["t_mono_s"] = t_mono  # the monotonic time the true state belongs to
                s["p_enu_m"] = t.p_enu_m.tolist()
                s["v_enu_m_s"] = t.v_enu_m_s.tolist()
                s["R_enu_flu"] = t.R_enu_flu.tolist()
                s["mocap"] = dataclasses.asdict(pub.stats())
                return s
            target, _, method = op.partition(".")
            obj = {"ap": autopilot, "mocap": pub}[target]
            result = getattr(obj, method)(*req.get("args", []), **req.get("kwargs", {}))
            return result

        th = threading.Thread(target=serve, daemon=True)
        th.start()
        while not stop.is_set() and autopilot.running:
            stop.wait(0.2)
    finally:
        pub.stop()
        autopilot.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
