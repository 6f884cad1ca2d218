"""``companion foxglove``: a fleet's Zenoh telemetry as a live Foxglove 3-D scene (ground side).

A Foxglove WebSocket server (the ``foxglove-sdk`` package's: the messages of foxglove/
ws-protocol ``docs/spec.md`` -- ``serverInfo``, ``advertise``, ``subscribe``, binary message
data with opcode 1 -- under the WebSocket subprotocol ``foxglove.sdk.v1``, the only one the
SDK's server accepts (foxglove-sdk ``rust/foxglove/src/websocket/handshake.rs``; the Foxglove
app offers it, a client offering only the older ``foxglove.websocket.v1`` gets HTTP 400))
fed from each vehicle's ``<ns>/telemetry`` (:class:`companion.io.telemetry.TelemetryListener`;
20 Hz JSON the service publishes anyway): the onboard service does no extra work. Per vehicle
``<ns>`` the server advertises (well-known schemas as JSON, built by
:mod:`companion.foxglove_msgs`, the same builders as the flight log's)::

    /<ns>/tf              foxglove.FrameTransform  world -> <ns>/base_link (telemetry pose)
    /<ns>/pose/estimate   foxglove.PoseInFrame     the estimate
    /<ns>/pose/reference  foxglove.PoseInFrame     the reference (while streaming)
    /<ns>/scene/path      foxglove.SceneUpdate     the task's path (figure-eight, goto line)
    /<ns>/scene/fence     foxglove.SceneUpdate     the [safety] fence box (from <ns>/status)
    /<ns>/scene/vehicle   foxglove.SceneUpdate     a body sketch on <ns>/base_link, labelled
    /<ns>/telemetry       companion.Telemetry      the telemetry message itself (plots)

so every vehicle of the fleet is in one scene (Foxglove's 3-D panel follows any frame; the
fixed frame is ``world``). The fence and the arm length are static: they come once from a
``<ns>/status`` query (``config.fence_min_enu_m``...), not from the 20 Hz telemetry; the
scene entities are published again every :data:`SCENE_REPUBLISH_S` so a client that
connects later sees them (an entity replaces the one with the same id: Foxglove's
``SceneEntity.id``). A vehicle whose telemetry stops for :data:`STALE_S` gets a warning in
Foxglove's problems list (the server's ``status`` message, ws-protocol "Status").

Times: messages are stamped with the ground's UNIX clock at reception (the vehicles'
monotonic clocks are not comparable); the server sends no ``time`` messages.

The server has no authentication: it binds to 127.0.0.1 unless ``--host`` says otherwise.
"""

from __future__ import annotations

import argparse
import logging
import math
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import foxglove
import numpy as np
from foxglove.websocket import ServerListener

from companion import foxglove_msgs as fm
from companion.io.jsonfmt import dumps

log = logging.getLogger(__name__)

#: scene entities (fence, path, vehicle) are published again this often (s)
SCENE_REPUBLISH_S = 1.0
#: a vehicle silent this long (s) is reported stale in Foxglove
STALE_S = 2.0
#: a vehicle's <ns>/status is asked again this often (s) until it answers (more than the
#: query's timeout: one query per vehicle at a time)
STATUS_RETRY_S = 5.0

#: topic suffix -> schema name of each vehicle's channels
LIVE_TOPICS: dict[str, str] = {
    "tf": "foxglove.FrameTransform",
    "pose/estimate": "foxglove.PoseInFrame",
    "pose/reference": "foxglove.PoseInFrame",
    "scene/path": "foxglove.SceneUpdate",
    "scene/fence": "foxglove.SceneUpdate",
    "scene/vehicle": "foxglove.SceneUpdate",
    "telemetry": "companion.Telemetry",
}
_TELEMETRY_SCHEMA = b'{"title":"companion.Telemetry","type":"object"}'

_NS_RE = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


def parse_namespaces(text: str | Sequence[str] | None) -> list[str]:
    """``"quad1,quad2"`` (or a list of such) -> ``["quad1", "quad2"]``; ``"*"`` (or
    nothing) for every vehicle heard. Raises ``ValueError`` naming a bad namespace."""
    parts: list[str] = []
    for item in [text] if isinstance(text, str) else list(text or []):
        parts += [p.strip() for p in str(item).split(",")]
    parts = [p for p in parts if p]
    if not parts or parts == ["*"]:
        return ["*"]
    for p in parts:
        if not _NS_RE.match(p):
            raise ValueError(
                f"--ns: {p!r} is not a vehicle namespace (letters, digits, _ and -, "
                "chunks separated by /; or '*' alone for all)"
            )
    return list(dict.fromkeys(parts))


@dataclass
class Vehicle:
    """What the bridge knows of one vehicle."""

    ns: str
    color: fm.Color
    channels: dict[str, Any]
    received: int = 0
    last_rx_s: float = -math.inf
    p_last: Any = None
    task_key: str = ""
    path_msg: fm.Json | None = None
    fence: tuple[Any, Any] | None = None
    arm_length_m: float = fm.DEFAULT_ARM_LENGTH_M
    config_known: bool = False
    status_asked_s: float = -math.inf
    stale: bool = False
    published: dict[str, int] = field(default_factory=dict)

    @property
    def frame(self) -> str:
        return f"{self.ns}/{fm.FRAME_BODY}"


class FoxgloveBridge:
    """The live server (module docstring). ``start()``, then telemetry flows until
    ``close()``; :meth:`stats` counts what was received and published per vehicle."""

    def __init__(
        self,
        session: Any,
        namespaces: Sequence[str],
        *,
        host: str = "127.0.0.1",
        port: int = 8765,
        status_timeout_s: float = 2.0,
        name: str = "companion foxglove",
    ) -> None:
        self.session = session
        self.namespaces = parse_namespaces(list(namespaces))
        self.host = host
        self.requested_port = int(port)
        self.status_timeout_s = min(float(status_timeout_s), STATUS_RETRY_S - 1.0)
        self.name = name
        self.vehicles: dict[str, Vehicle] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._republish = threading.Event()
        self._ctx: Any = None
        self._server: Any = None
        self._listener: Any = None
        self._thread: threading.Thread | None = None

    # --- life ----------------------------------------------------------------------------

    def start(self) -> None:
        """Start the WebSocket server (raises when it cannot bind), advertise the named
        vehicles' channels, subscribe to their telemetry."""
        from companion.io.telemetry import TelemetryListener

        self._ctx = foxglove.Context()
        self._server = foxglove.start_server(
            name=self.name,
            host=self.host,
            port=self.requested_port,
            context=self._ctx,
            server_listener=_Listener(self._republish),
        )
        for ns in self.namespaces:
            if ns != "*":
                self._vehicle(ns)
        self._listener = TelemetryListener(self.session, self.namespaces, self._on_telemetry)
        self._thread = threading.Thread(target=self._scene_loop, name="foxglove-scene", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self._server.port) if self._server is not None else self.requested_port

    def close(self) -> None:
        self._stop.set()
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        th, self._thread = self._thread, None
        if th is not None:
            th.join(5.0)
        if self._server is not None:
            self._server.stop()
            self._server = None

    def stats(self) -> dict[str, dict[str, Any]]:
        with self._lock:
            return {
                ns: {"received": v.received, "published": dict(v.published), "stale": v.stale}
                for ns, v in self.vehicles.items()
            }

    # --- vehicles and channels -------------------------------------------------------------

    def _vehicle(self, ns: str) -> Vehicle:
        with self._lock:
            v = self.vehicles.get(ns)
            if v is not None:
                return v
            channels = {}
            for suffix, schema_name in LIVE_TOPICS.items():
                data = (
                    _TELEMETRY_SCHEMA
                    if schema_name == "companion.Telemetry"
                    else fm.schema_bytes(schema_name)
                )
                channels[suffix] = foxglove.Channel(
                    f"/{ns}/{suffix}",
                    schema=foxglove.Schema(name=schema_name, encoding="jsonschema", data=data),
                    message_encoding="json",
                    context=self._ctx,
                )
            color = fm.FLEET_COLORS[len(self.vehicles) % len(fm.FLEET_COLORS)]
            v = Vehicle(ns, color, channels)
            self.vehicles[ns] = v
        self._republish.set()
        return v

    def _log(self, v: Vehicle, suffix: str, msg: fm.Json | bytes, t_ns: int) -> None:
        data = msg if isinstance(msg, bytes) else dumps(msg).encode()
        v.channels[suffix].log(data, log_time=t_ns)
        v.published[suffix] = v.published.get(suffix, 0) + 1

    # --- telemetry (Zenoh's thread) --------------------------------------------------------

    def _on_telemetry(self, ns: str, msg: dict[str, Any]) -> None:
        t_ns = time.time_ns()
        v = self._vehicle(ns)
        v.received += 1
        v.last_rx_s = time.monotonic()
        pose = msg.get("pose") or {}
        pq = fm.finite_pose(pose.get("p_enu_m"), pose.get("q_enu_flu"))
        if pq is not None:
            v.p_last = pq[0]
            self._log(v, "tf", fm.frame_transform(t_ns, *pq, child=v.frame), t_ns)
            self._log(v, "pose/estimate", fm.pose_in_frame(t_ns, *pq), t_ns)
        ref = msg.get("reference")
        if isinstance(ref, dict):
            yaw = fm.float_of(ref.get("yaw_enu_rad"), math.nan)
            if math.isfinite(yaw):
                rq = fm.finite_pose(ref.get("p_enu_m"), fm.q_of_yaw(yaw))
                if rq is not None:
                    self._log(v, "pose/reference", fm.pose_in_frame(t_ns, *rq), t_ns)
        task = msg.get("task")
        if isinstance(task, dict):
            key = fm.task_key(task)
            if key != v.task_key:
                v.task_key = key
                pts, target = fm.task_geometry(task, v.p_last)
                eid = f"{ns}/path"
                if pts is None and target is None:
                    v.path_msg = fm.scene_update(deletions=[eid], unix_ns=t_ns)
                else:
                    ent = fm.path_entity(t_ns, pts, target, entity_id=eid, color=v.color)
                    v.path_msg = fm.scene_update([ent])
                self._log(v, "scene/path", v.path_msg, t_ns)
        self._log(v, "telemetry", msg if isinstance(msg, dict) else {}, t_ns)

    # --- the static scene (own thread) ---------------------------------------------------

    def _scene_loop(self) -> None:
        next_pub = 0.0
        while not self._stop.is_set():
            self._republish.wait(0.2)
            now = time.monotonic()
            with self._lock:
                vehicles = list(self.vehicles.values())
            for v in vehicles:
                self._ask_config(v, now)
                self._watch_stale(v, now)
            if self._republish.is_set() or now >= next_pub:
                self._republish.clear()
                next_pub = now + SCENE_REPUBLISH_S
                for v in vehicles:
                    self._publish_scene(v)

    def _ask_config(self, v: Vehicle, now: float) -> None:
        """Ask ``<ns>/status`` for the fence box and arm length (a query thread of its own:
        a vehicle that does not answer never holds up the scene), until it answers."""
        if v.config_known or now - v.status_asked_s < STATUS_RETRY_S or v.received == 0:
            return
        v.status_asked_s = now
        threading.Thread(target=self._query_config, args=(v,), daemon=True).start()

    def _query_config(self, v: Vehicle) -> None:
        from companion.io.commands import get_status

        try:
            st = get_status(self.session, v.ns, self.status_timeout_s)
        except Exception:
            log.exception("status query of %s", v.ns)
            return
        cfg = (st or {}).get("config") or {}
        if not cfg:
            return
        lo = fm.vec3_of(cfg.get("fence_min_enu_m"))
        hi = fm.vec3_of(cfg.get("fence_max_enu_m"))
        if lo is not None and hi is not None and bool(np.all(hi > lo)):
            v.fence = (lo, hi)
        v.arm_length_m = fm.float_of(cfg.get("arm_length_m"), fm.DEFAULT_ARM_LENGTH_M)
        v.config_known = True
        self._republish.set()

    def _watch_stale(self, v: Vehicle, now: float) -> None:
        stale = v.received > 0 and now - v.last_rx_s > STALE_S
        if stale == v.stale or self._server is None:
            return
        v.stale = stale
        sid = f"{v.ns}/stale"
        if stale:
            self._server.publish_status(
                f"{v.ns}: no telemetry for {now - v.last_rx_s:.1f} s",
                foxglove.StatusLevel.Warning,
                id=sid,
            )
        else:
            self._server.remove_status([sid])

    def _publish_scene(self, v: Vehicle) -> None:
        t_ns = time.time_ns()
        body = fm.vehicle_entity(
            t_ns, v.arm_length_m, frame_id=v.frame, entity_id=f"{v.ns}/vehicle", label=v.ns
        )
        self._log(v, "scene/vehicle", fm.scene_update([body]), t_ns)
        if v.fence is not None:
            fence = fm.fence_entity(t_ns, *v.fence, entity_id=f"{v.ns}/fence", color=v.color)
            self._log(v, "scene/fence", fm.scene_update([fence]), t_ns)
        if v.path_msg is not None:
            self._log(v, "scene/path", v.path_msg, t_ns)


class _Listener(ServerListener):
    """The server's callbacks: a new subscription gets the static scene at once."""

    def __init__(self, republish: threading.Event) -> None:
        self._republish = republish

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self._republish.set()


# --- the command ---------------------------------------------------------------------------

EXIT_OK = 0
EXIT_NO_SERVER = 1
EXIT_USAGE = 64


def run_cli(args: argparse.Namespace, open_session: Callable[[argparse.Namespace], Any]) -> int:
    """``companion foxglove`` (see :func:`companion.cli.build_parser`)."""
    try:
        namespaces = parse_namespaces(args.ns)
    except ValueError as exc:
        print(f"companion foxglove: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if not 0 <= args.port <= 65535:
        print(f"companion foxglove: --port {args.port} is not a TCP port", file=sys.stderr)
        return EXIT_USAGE
    session = open_session(args)
    bridge = FoxgloveBridge(
        session, namespaces, host=args.host, port=args.port, status_timeout_s=args.timeout
    )
    try:
        bridge.start()
    except Exception as exc:
        print(
            f"companion foxglove: cannot serve on {args.host}:{args.port}: {exc}", file=sys.stderr
        )
        bridge.close()
        session.close()
        return EXIT_NO_SERVER
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(
        f"companion foxglove: ws://{args.host}:{bridge.port} serving "
        f"{', '.join(namespaces)} (Foxglove: Open connection > Foxglove WebSocket)",
        flush=True,
    )
    t_end = time.monotonic() + args.duration if args.duration > 0 else math.inf
    try:
        while not stop.is_set() and time.monotonic() < t_end:
            stop.wait(min(0.5, max(0.0, t_end - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        stats = bridge.stats()
        bridge.close()
        session.close()
    for ns, s in sorted(stats.items()):
        print(f"companion foxglove: {ns}: {s['received']} telemetry messages", flush=True)
    return EXIT_OK
