"""``companion mocap``: a lab's motion-capture system onto Zenoh, as the service expects it.

Ground side (extra ``companion[mocap]``). It connects to the lab's system with the
``motioncapture`` package (the Crazyswarm project's libmotioncapture bindings: one API over
Vicon DataStream, OptiTrack NatNet, Qualisys RT and VRPN, and a mock backend), and publishes
each forwarded rigid body's pose as the service's ingest (:mod:`companion.io.mocap`) takes
it: ROS 2 ``geometry_msgs/msg/PoseStamped`` in CDR, world ENU / body FLU, on the body's key
(``mocap/<namespace>/pose`` by default) or, with ``--format rmw_zenoh``, as a ROS 2 driver
on rmw_zenoh publishes it (key, attachment, liveliness tokens). The Zenoh session is the
fleet's (peer, or a client of the router, with the router's TLS and credentials from
``--zenoh-config``).

What the vendors' clients do and we do not: the wire protocols, the systems' own units
(libmotioncapture gives metres and unit quaternions for every system). What is ours, the
glue (the README's "Mocap from the lab's own system"):

* **Frames.** Each system's world frame is converted through :mod:`companion.frames`:
  Motive streams y-up unless its streaming pane says z-up (``--frame yup``, the default
  for ``optitrack``); Vicon, Qualisys and VRPN servers are z-up (``enu``: the lab aligns its
  x axis with the room's east, or calls it so). ``--frame ned`` for a system set up that way.
* **Stamps.** ``motioncapture`` 1.1's Python binding exposes neither a frame's capture time
  nor its latency. The bridge stamps each frame with its ``CLOCK_REALTIME`` at receipt less
  ``--latency-ms``, the latency the system itself reports (Motive's status panel, Vicon
  Tracker's and QTM's latency readouts), so the service's ``stamp_mode = "realtime"`` sees the
  whole latency: the system's, the bridge's and the network's. On another host than the
  service, the two clocks must be synchronised (NTP or PTP), as for any ROS driver.
* **A lost body is not published.** libmotioncapture omits bodies its system could not track
  in a frame; the bridge publishes nothing for them (never a stale repeat) and counts the
  frames each body was missing. Non-finite values or a quaternion that is not unit
  (|q| off 1 by more than 1 %) are rejected and counted, never published.
* **A system that stops is reported.** The bridge publishes a status record on
  ``mocap/<namespace>/source`` (:data:`SOURCE_SCHEMA`, JSON) twice a second, per vehicle:
  the system, the bridge's state (``streaming``; ``stalled`` when no frame came for
  ``--stale-after-s``), the body's tracking, frame rate, counts and the bridge's own
  latency. The service shows the last record and its age in its status (``mocap_source``),
  so ``companion status`` names the reason when the poses stop.
* **Newest frames, every pose of them.** The vendor client drains the system's socket to
  its newest frame at each ``waitForNextFrame``, so a bridge that falls behind skips whole
  frames, never latency; its Zenoh publishers use congestion control ``BLOCK``, so every
  pose of a frame it forwards is delivered (with ``DROP``, ``benchmarks.mocap_bridge`` lost
  0.5 % of the poses of the third and fourth body of each frame on loopback).
* **Connecting never hangs.** libmotioncapture's ``connect`` blocks, holding Python's GIL,
  until the system answers (forever, for OptiTrack and Vicon). Before calling it, the
  bridge checks that the system answers on its port (NatNet's ``NAT_CONNECT``, a TCP
  connection for the others), within ``--connect-timeout-s``; when it does not, the bridge
  says so and exits with code 69.

Exit codes: 0 stopped by SIGINT/SIGTERM (or after ``--duration``); 2 the Zenoh session could
not be opened; 64 usage; 69 the system did not answer; 78 configuration error, or the
``motioncapture`` package is not installed (``pip install 'companion[mocap]'``).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from companion.frames import MocapFrame, mocap_pose_to_enu_flu, quat_wxyz_to_xyzw
from companion.io.cdr import PoseStampedMsg, encode_pose_stamped, stamp_from_seconds
from companion.io.mocap import SOURCE_SCHEMA
from companion.io.mocap import mocap_source_key as source_key
from companion.keyexpr import key_expr_error
from companion.mocap_config import MocapIngestConfig

log = logging.getLogger(__name__)

EXIT_OK = 0
EXIT_NO_SESSION = 2
EXIT_USAGE = 64
EXIT_UNAVAILABLE = 69
EXIT_CONFIG = 78

SYSTEMS = ("vicon", "optitrack", "qualisys", "vrpn", "mock")
#: Each system's usual port (what the pre-connect check dials) and world frame.
DEFAULT_PORT = {"vicon": 801, "optitrack": 1510, "qualisys": 22222, "vrpn": 3883, "mock": 0}
DEFAULT_FRAME = {
    "vicon": MocapFrame.ENU,
    "optitrack": MocapFrame.YUP,
    "qualisys": MocapFrame.ENU,
    "vrpn": MocapFrame.ENU,
    "mock": MocapFrame.ENU,
}
QUAT_NORM_TOLERANCE = 0.01  # |q| off 1 by more: rejected; closer: normalised, then sent
#: the service's own bound on a coordinate (its [mocap] max_abs_position_m default)
MAX_ABS_POSITION_M = MocapIngestConfig().max_abs_position_m


class BridgeConfigError(ValueError):
    """A bridge setting that cannot work (exit code 78, the setting named)."""


@dataclass(frozen=True, slots=True)
class BodyRoute:
    """A rigid body of the system (``name``, as the system calls it) and the vehicle it
    belongs to: its ``namespace`` and the Zenoh ``key`` (format bridge) or ROS ``topic``
    (format rmw_zenoh) its pose goes out on."""

    name: str
    namespace: str
    key: str
    topic: str


def parse_body(text: str, key_template: str, topic_template: str) -> BodyRoute:
    """``NAME`` or ``NAME=NAMESPACE`` (``--body``) -> a :class:`BodyRoute`; the templates
    take ``{ns}`` and ``{body}``."""
    name, _, ns = text.partition("=")
    name, ns = name.strip(), (ns.strip() or name.strip())
    if not name:
        raise BridgeConfigError(f"--body {text!r}: the rigid body's name is empty")
    why = key_expr_error(ns) or (
        "no wildcards, no '/' at its ends" if ("*" in ns or ns.strip("/") != ns) else None
    )
    if why:
        raise BridgeConfigError(f"--body {text!r}: {ns!r} is not a vehicle namespace: {why}")
    try:
        key = key_template.format(ns=ns, body=name)
        topic = topic_template.format(ns=ns, body=name)
    except (KeyError, IndexError, ValueError, AttributeError, TypeError) as exc:
        raise BridgeConfigError(f"--key/--topic template: {exc!r} (use {{ns}}, {{body}})") from None
    why = key_expr_error(key)
    if why:
        raise BridgeConfigError(f"--body {text!r}: key {key!r} is not a Zenoh key: {why}")
    return BodyRoute(name, ns, key, topic)


@dataclass(frozen=True)
class BridgeSettings:
    """What ``companion mocap`` was asked to do (its options; checked on construction)."""

    system: str
    bodies: tuple[BodyRoute, ...]
    host: str = "127.0.0.1"
    port: int = 0  # 0: the system's usual port (DEFAULT_PORT)
    interface_ip: str = "0.0.0.0"  # optitrack: the local address the data arrives on
    frame: MocapFrame | None = None  # None: the system's usual frame (DEFAULT_FRAME)
    latency_s: float = 0.0
    format: str = "bridge"
    domain_id: int = 0
    frame_id: str = "world"
    stale_after_s: float = 0.5
    status_period_s: float = 0.5
    connect_timeout_s: float = 10.0
    mock_bodies: str = ""  # mock: "name(x,y,z,qw,qx,qy,qz);..." in the mock's frame
    mock_rate_hz: int = 100

    def __post_init__(self) -> None:
        if self.system not in SYSTEMS:
            raise BridgeConfigError(f"--system {self.system!r} is not one of {SYSTEMS}")
        if not self.bodies:
            raise BridgeConfigError("no rigid body to forward: give --body NAME[=NAMESPACE]")
        names = [b.name for b in self.bodies]
        if len(set(names)) != len(names):
            raise BridgeConfigError(f"--body: a rigid body is named twice ({names})")
        out = [b.key if self.format == "bridge" else b.topic for b in self.bodies]
        if len(set(out)) != len(out):
            raise BridgeConfigError(f"two bodies would publish on the same key ({out})")
        if self.format not in ("bridge", "rmw_zenoh"):
            raise BridgeConfigError(f"--format {self.format!r} is not bridge or rmw_zenoh")
        if self.format == "rmw_zenoh":
            from companion.io.rmw_zenoh import MAX_DOMAIN_ID, ros_name_error

            if not 0 <= self.domain_id <= MAX_DOMAIN_ID:
                raise BridgeConfigError(f"--domain-id {self.domain_id}: 0..{MAX_DOMAIN_ID}")
            for b in self.bodies:
                why = ros_name_error(b.topic)
                if why:
                    raise BridgeConfigError(f"--topic for {b.name!r}: {why}")
        if not 0 <= self.port <= 65535:
            raise BridgeConfigError(f"--port {self.port} is outside 0..65535")
        for name, value, lo, hi in (
            ("--latency-ms", self.latency_s, 0.0, 1.0),
            ("--stale-after-s", self.stale_after_s, 0.01, 60.0),
            ("--status-period-s", self.status_period_s, 0.05, 60.0),
            ("--connect-timeout-s", self.connect_timeout_s, 0.1, 600.0),
        ):
            if not (math.isfinite(value) and lo <= value <= hi):
                raise BridgeConfigError(f"{name} {value} is outside {lo}..{hi}")
        if self.system == "mock" and not 1 <= self.mock_rate_hz <= 1000:
            raise BridgeConfigError(f"--mock-rate {self.mock_rate_hz} is outside 1..1000 Hz")
        if self.system != "mock" and self.mock_bodies:
            raise BridgeConfigError("--mock-bodies is for --system mock only")

    @property
    def system_port(self) -> int:
        return self.port or DEFAULT_PORT[self.system]

    @property
    def system_frame(self) -> MocapFrame:
        return self.frame if self.frame is not None else DEFAULT_FRAME[self.system]

    def client_config(self) -> dict[str, str]:
        """The ``motioncapture.connect`` configuration for the system."""
        if self.system == "mock":
            return {"rigid_bodies": self.mock_bodies, "frequency": str(self.mock_rate_hz)}
        host = self.host if self.port == 0 else f"{self.host}:{self.port}"
        if self.system == "optitrack":
            return {
                "hostname": self.host,
                "interface_ip": self.interface_ip,
                "port_command": str(self.system_port),
            }
        if self.system == "qualisys":
            return {"hostname": self.host, "port": str(self.system_port)}
        return {"hostname": host}  # vicon, vrpn: host[:port]


# --- the pure part: a frame of the system -> payloads --------------------------------------


class Pose(Protocol):
    """A rigid body as ``motioncapture`` gives it: ``position`` (3, m) and ``rotation``
    (``.w .x .y .z``)."""

    @property
    def position(self) -> Any: ...
    @property
    def rotation(self) -> Any: ...


@dataclass
class BodyCounts:
    """Per forwarded body: frames it was published in, missing from, rejected in."""

    published: int = 0
    missing: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    tracked: bool = False
    last_seen_mono_s: float = -math.inf


class Forwarder:
    """One frame of the system (``name -> pose``) -> the CDR payload of each forwarded body
    that is tracked and sane, stamped ``stamp_realtime_s`` (module docstring). Pure."""

    def __init__(self, settings: BridgeSettings) -> None:
        self.settings = settings
        self.frame = settings.system_frame
        self.counts = {b.name: BodyCounts() for b in settings.bodies}

    def forward(
        self, bodies: Mapping[str, Pose], stamp_realtime_s: float, now_mono_s: float
    ) -> list[tuple[BodyRoute, bytes]]:
        out: list[tuple[BodyRoute, bytes]] = []
        sec, nanosec = stamp_from_seconds(stamp_realtime_s)
        for route in self.settings.bodies:
            c = self.counts[route.name]
            pose = bodies.get(route.name)
            if pose is None:
                c.missing += 1
                c.tracked = False
                continue
            p = np.asarray(pose.position, dtype=float).reshape(3)
            r = pose.rotation
            q = np.array([float(r.w), float(r.x), float(r.y), float(r.z)])
            why = _pose_error(p, q)
            if why is not None:
                c.rejected[why] = c.rejected.get(why, 0) + 1
                c.tracked = False
                continue
            p_enu_m, q_enu_flu = mocap_pose_to_enu_flu(self.frame, p, q)
            x, y, z, w = quat_wxyz_to_xyzw(q_enu_flu)
            msg = PoseStampedMsg(
                stamp_sec=sec,
                stamp_nanosec=nanosec,
                frame_id=self.settings.frame_id,
                position_m=(float(p_enu_m[0]), float(p_enu_m[1]), float(p_enu_m[2])),
                orientation_xyzw=(float(x), float(y), float(z), float(w)),
            )
            out.append((route, encode_pose_stamped(msg)))
            c.published += 1
            c.tracked = True
            c.last_seen_mono_s = now_mono_s
        return out


def _pose_error(p: np.ndarray, q: np.ndarray) -> str | None:
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        return "non_finite"
    if float(np.max(np.abs(p))) > MAX_ABS_POSITION_M:
        return "out_of_range"
    if abs(float(np.linalg.norm(q)) - 1.0) > QUAT_NORM_TOLERANCE:
        return "bad_quaternion"
    return None


@dataclass
class _Rates:
    """Frame times and the bridge's own latency (receipt -> put), over the last 2 s."""

    frames: int = 0
    frame_times: deque[float] = field(default_factory=lambda: deque(maxlen=4000))
    put_latency_s: deque[float] = field(default_factory=lambda: deque(maxlen=1000))

    def fps(self, now: float, window_s: float = 2.0) -> float:
        recent = [t for t in self.frame_times if now - t <= window_s]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-9)


def source_records(
    settings: BridgeSettings,
    counts: Mapping[str, BodyCounts],
    *,
    state: str,
    frames: int,
    fps: float,
    last_frame_age_s: float | None,
    bridge_latency_p50_ms: float | None,
    now_mono_s: float,
) -> dict[str, dict[str, Any]]:
    """The status record of each vehicle namespace (``mocap/<ns>/source``, JSON)."""
    out: dict[str, dict[str, Any]] = {}
    for route in settings.bodies:
        c = counts[route.name]
        rec = out.setdefault(
            route.namespace,
            {
                "schema": SOURCE_SCHEMA,
                "system": settings.system,
                "host": settings.host,
                "state": state,
                "frames": frames,
                "fps": round(fps, 2),
                "last_frame_age_s": last_frame_age_s,
                "latency_ms_told": settings.latency_s * 1e3,
                "bridge_latency_p50_ms": bridge_latency_p50_ms,
                "bodies": {},
            },
        )
        seen = c.last_seen_mono_s
        rec["bodies"][route.name] = {
            "key": route.key if settings.format == "bridge" else route.topic,
            "tracked": c.tracked,
            "lost_s": None if c.tracked or seen == -math.inf else round(now_mono_s - seen, 3),
            "published": c.published,
            "missing": c.missing,
            "rejected": dict(c.rejected),
        }
    return out


# --- the shell: the vendor client, Zenoh ------------------------------------------------------


class MissingExtra(RuntimeError):
    """The ``motioncapture`` package is not installed (exit code 78)."""


def import_motioncapture() -> Any:
    try:
        import motioncapture  # type: ignore[import-not-found]
    except ImportError:
        raise MissingExtra(
            "companion mocap needs the motioncapture package, a ground-side extra: "
            "pip install 'companion[mocap]'"
        ) from None
    return motioncapture


def check_answers(settings: BridgeSettings) -> None:
    """Does the system answer on its port, within ``connect_timeout_s``? (``OSError`` with
    what to check when it does not; module docstring: libmotioncapture's own connect
    would block forever.)"""
    if settings.system == "mock":
        return
    host, port, timeout = settings.host, settings.system_port, settings.connect_timeout_s
    where = f"{settings.system} at {host}:{port}"
    if settings.system == "optitrack":
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(timeout)
            try:
                s.sendto(struct.pack("<HH", 0, 0), (host, port))  # NAT_CONNECT
                reply, _ = s.recvfrom(65535)
            except OSError as exc:
                raise OSError(
                    f"no NatNet server answered at {host}:{port} within {timeout:g} s ({exc}): "
                    "is Motive running with Broadcast Frame Data on, and --host its Local "
                    "Interface address?"
                ) from None
            if len(reply) < 4 or struct.unpack_from("<H", reply)[0] != 1:  # NAT_SERVERINFO
                raise OSError(f"{where} answered, but not as a NatNet server")
        return
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        hint = {
            "vicon": "is Vicon Tracker/Nexus running with its DataStream enabled (port 801)?",
            "qualisys": "is QTM running with Real-time output enabled (port 22222)?",
            "vrpn": "is the system's VRPN server enabled (port 3883)?",
        }[settings.system]
        raise OSError(f"{where} does not answer ({exc}): {hint}") from None


class Publishers:
    """The Zenoh side: one publisher per forwarded body (plain, or rmw_zenoh's with its node
    and tokens) and one per vehicle for the source records."""

    def __init__(self, session: Any, settings: BridgeSettings) -> None:
        import zenoh

        from companion.io.rmw_session import RmwNode
        from companion.io.rmw_zenoh import POSE_STAMPED, POSE_STAMPED_TYPE_HASH, SENSOR_QOS

        self._node: RmwNode | None = None
        self._owned: list[Any] = []
        self.poses: dict[str, Any] = {}
        cc = zenoh.CongestionControl.BLOCK  # module docstring: frames are skipped, not poses
        try:
            if settings.format == "rmw_zenoh":
                self._node = RmwNode(session, settings.domain_id, "companion_mocap")
                for b in settings.bodies:
                    self.poses[b.name] = self._node.publisher(
                        b.topic, POSE_STAMPED, POSE_STAMPED_TYPE_HASH, qos=SENSOR_QOS,
                        congestion_control=cc,
                    )  # fmt: skip
            else:
                for b in settings.bodies:
                    pub = session.declare_publisher(b.key, congestion_control=cc, express=True)
                    self._owned.append(pub)
                    self.poses[b.name] = pub
            self.sources: dict[str, Any] = {}
            for ns in dict.fromkeys(b.namespace for b in settings.bodies):
                pub = session.declare_publisher(source_key(ns))
                self._owned.append(pub)
                self.sources[ns] = pub
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for pub in reversed(self._owned):
            try:
                pub.undeclare()
            except Exception as exc:
                log.debug("undeclare: %s", exc)
        self._owned.clear()
        if self._node is not None:
            self._node.close()
            self._node = None


class MocapBridge:
    """The running bridge: a reader thread blocked in the vendor client's
    ``waitForNextFrame`` (which releases the GIL) publishes each frame; a status thread
    publishes the source records and notices a stalled system."""

    def __init__(
        self,
        settings: BridgeSettings,
        session: Any,
        client: Any,
        *,
        clock: Callable[[], float] = time.monotonic,
        realtime: Callable[[], float] = time.time,
    ) -> None:
        self.settings = settings
        self._client = client
        self._mono = clock
        self._realtime = realtime
        self.forwarder = Forwarder(settings)
        self.publishers = Publishers(session, settings)
        self._rates = _Rates()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._t_start = clock()
        self._threads: list[threading.Thread] = []
        self.error: str | None = None

    def start(self) -> MocapBridge:
        for target, name in ((self._read, "mocap-read"), (self._report, "mocap-status")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def stop(self) -> None:
        """Stop publishing. The reader leaves the vendor client at its next frame; with a
        stalled system it stays blocked there, a daemon thread that publishes nothing more."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0 if t.name == "mocap-status" else 1.0)
        self._publish_status()  # the last word: stopped
        self.publishers.close()

    def _last_frame_mono(self) -> float:
        """Receipt time of the newest frame (-inf before any); the caller holds the lock."""
        times = self._rates.frame_times
        return times[-1] if times else -math.inf

    def state(self, now: float) -> str:
        if self._stop.is_set():
            return "stopped"
        with self._lock:
            last = self._last_frame_mono()
        if last == -math.inf:
            return "waiting" if now - self._t_start < self.settings.stale_after_s else "stalled"
        return "streaming" if now - last <= self.settings.stale_after_s else "stalled"

    def _read(self) -> None:
        client = self._client
        try:
            while not self._stop.is_set():
                client.waitForNextFrame()
                t_rx_mono = self._mono()
                stamp = self._realtime() - self.settings.latency_s
                bodies = client.rigidBodies
                if self._stop.is_set():
                    return
                with self._lock:
                    out = self.forwarder.forward(bodies, stamp, t_rx_mono)
                    self._rates.frames += 1
                    self._rates.frame_times.append(t_rx_mono)
                for route, payload in out:
                    self.publishers.poses[route.name].put(payload)
                if out:
                    with self._lock:
                        self._rates.put_latency_s.append(self._mono() - t_rx_mono)
        except Exception as exc:  # the vendor client failed: say so, the status says stalled
            self.error = f"{type(exc).__name__}: {exc}"
            log.error("the %s client failed: %s", self.settings.system, self.error)

    def records(self) -> dict[str, dict[str, Any]]:
        now = self._mono()
        state = self.state(now)
        with self._lock:
            lat = sorted(self._rates.put_latency_s)
            p50 = lat[len(lat) // 2] * 1e3 if lat else None
            last = self._last_frame_mono()
            counts = {k: dataclasses.replace(v, rejected=dict(v.rejected))
                      for k, v in self.forwarder.counts.items()}  # fmt: skip
            frames, fps = self._rates.frames, self._rates.fps(now)
        recs = source_records(
            self.settings,
            counts,
            state=state,
            frames=frames,
            fps=fps,
            last_frame_age_s=None if last == -math.inf else round(now - last, 3),
            bridge_latency_p50_ms=None if p50 is None else round(p50, 3),
            now_mono_s=now,
        )
        if self.error:
            for r in recs.values():
                r["error"] = self.error
        return recs

    def _publish_status(self) -> None:
        for ns, rec in self.records().items():
            pub = self.publishers.sources.get(ns)
            if pub is not None:
                try:
                    pub.put(json.dumps(rec))
                except Exception as exc:
                    log.warning("mocap source record for %s: %s", ns, exc)

    def _report(self) -> None:
        said = ""
        while not self._stop.wait(self.settings.status_period_s):
            self._publish_status()
            state = self.state(self._mono())
            if state != said:
                log.info("mocap bridge: %s", state)
                said = state


def connect_system(settings: BridgeSettings, mc: Any | None = None) -> Any:
    """Check that the system answers, then connect the vendor client (``OSError`` when it
    does not answer; the client's own ``RuntimeError`` when it refuses)."""
    mc = import_motioncapture() if mc is None else mc
    check_answers(settings)
    return mc.connect(settings.system, settings.client_config())


def describe(settings: BridgeSettings) -> str:
    routes = ", ".join(
        f"{b.name} -> {b.key if settings.format == 'bridge' else b.topic}" for b in settings.bodies
    )
    where = "" if settings.system == "mock" else f" at {settings.host}:{settings.system_port}"
    return (
        f"{settings.system}{where} (frame {settings.system_frame.value}, latency told "
        f"{settings.latency_s * 1e3:g} ms): {routes}"
    )


def routes_from_args(
    bodies: Iterable[str], key_template: str, topic_template: str
) -> tuple[BodyRoute, ...]:
    return tuple(parse_body(b, key_template, topic_template) for b in bodies)


def settings_from_args(args: Any) -> BridgeSettings:
    frame = None if args.frame is None else MocapFrame(args.frame)
    return BridgeSettings(
        system=args.system,
        bodies=routes_from_args(args.body or [], args.key, args.topic),
        host=args.host,
        port=args.port,
        interface_ip=args.interface_ip,
        frame=frame,
        latency_s=args.latency_ms / 1e3,
        format=args.format,
        domain_id=args.domain_id,
        stale_after_s=args.stale_after_s,
        status_period_s=args.status_period_s,
        connect_timeout_s=args.connect_timeout_s,
        mock_bodies=args.mock_bodies,
        mock_rate_hz=args.mock_rate,
    )


def run_cli(args: Any, open_session: Callable[[Any], Any]) -> int:
    """``companion mocap``'s body (``companion.cli`` parses the options)."""
    import signal
    import sys

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    try:
        settings = settings_from_args(args)
    except BridgeConfigError as exc:
        print(f"companion mocap: configuration error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        mc = import_motioncapture()
    except MissingExtra as exc:
        print(f"companion mocap: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    print(f"companion mocap: connecting to {describe(settings)}", flush=True)
    try:
        client = connect_system(settings, mc)
    except (OSError, RuntimeError) as exc:
        print(f"companion mocap: {exc}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    try:
        session = open_session(args)
    except Exception as exc:  # companion.cli's SessionError: exit 2, without the C++ teardown
        print(f"companion mocap: {exc}", file=sys.stderr, flush=True)
        os._exit(EXIT_NO_SESSION)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    bridge = MocapBridge(settings, session, client).start()
    print("companion mocap: forwarding; Ctrl-C stops", flush=True)
    t_end = time.monotonic() + args.duration if args.duration > 0 else math.inf
    try:
        while not stop.is_set() and time.monotonic() < t_end:
            stop.wait(min(0.2, max(0.0, t_end - time.monotonic())))
    finally:
        bridge.stop()
        recs = bridge.records()
        session.close()
        print(json.dumps({"stopped": True, "sources": recs}), flush=True)
    # the vendor client's C++ objects are not torn down by the interpreter: a reader thread
    # blocked in waitForNextFrame, or libmotioncapture's own threads, abort the process in
    # their destructors ("terminate called without an active exception")
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(EXIT_OK)


def add_arguments(p: Any, zenoh_args: Callable[[Any], None]) -> None:
    """``companion mocap``'s options (``companion.cli``)."""
    p.add_argument("--system", required=True, choices=SYSTEMS, help="the lab's system")
    p.add_argument("--host", default="127.0.0.1", help="the system's server (default %(default)s)")
    p.add_argument("--port", type=int, default=0, help="its port (default: the system's usual)")
    p.add_argument(
        "--interface-ip",
        default="0.0.0.0",
        help="optitrack: the local address Motive's frames arrive on (default %(default)s)",
    )
    p.add_argument(
        "--body",
        action="append",
        metavar="NAME[=NAMESPACE]",
        help="a rigid body to forward and the vehicle it belongs to (repeatable; "
        "default namespace: the body's name)",
    )
    p.add_argument(
        "--frame",
        choices=[m.value for m in MocapFrame],
        help="the system's world frame (default: yup for optitrack, enu for the others)",
    )
    p.add_argument(
        "--latency-ms",
        type=float,
        default=0.0,
        help="the latency the system reports, subtracted from the receipt time (default 0)",
    )
    p.add_argument("--format", choices=("bridge", "rmw_zenoh"), default="bridge")
    p.add_argument(
        "--key", default="mocap/{ns}/pose", help="format bridge: the key (default %(default)s)"
    )
    p.add_argument(
        "--topic",
        default="/vrpn_mocap/{body}/pose",
        help="format rmw_zenoh: the ROS topic (default %(default)s)",
    )
    p.add_argument("--domain-id", type=int, default=0, help="format rmw_zenoh: ROS_DOMAIN_ID")
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="peer mode: listen here too (the service may connect to the bridge)",
    )
    p.add_argument("--stale-after-s", type=float, default=0.5, help="no frame this long: stalled")
    p.add_argument("--status-period-s", type=float, default=0.5, help="source records, s")
    p.add_argument("--connect-timeout-s", type=float, default=10.0, help="wait for the system")
    p.add_argument("--mock-bodies", default="", help="mock: 'name(x,y,z,qw,qx,qy,qz);...'")
    p.add_argument("--mock-rate", type=int, default=100, help="mock: frames per second")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many s (0: never)")
    zenoh_args(p)
