"""The simulator's motion-capture publisher: true pose -> mocap model -> PoseStamped CDR on Zenoh.

What a lab's mocap bridge does, in real time: it polls the true pose and a mocap model on
absolute deadlines of the monotonic clock (no busy-waiting) and publishes every sample the
model delivers. With the default :class:`PerfectMocap` (no noise, latency or dropouts) it
ticks at ``rate_hz`` (default 120 Hz) and publishes one sample per tick. With a model that
keeps its own sampling grid and latency (:class:`sim.mocap_model.MocapModel`, called as the
lockstep loop calls it; ``rate_hz`` then defaults to the model's) it ticks at ``tick_hz``
(default 4 x ``rate_hz``): the model interpolates the true pose onto its exact grid, so the
stamps are exact and a delivery is late by at most 1/``tick_hz`` beyond the model's latency.
Each sample goes out as a ROS 2 ``geometry_msgs/msg/PoseStamped`` in CDR
(:mod:`companion.io.cdr`, the payload ``zenoh-bridge-ros2dds`` carries) on ``key`` (default
``mocap/<body>/pose``), world ENU / body FLU unless another
:class:`~companion.frames.MocapFrame` is asked for.

With ``rmw_zenoh=RmwMocapTopic(domain_id, topic)`` it publishes as a ROS 2 mocap driver on
``rmw_zenoh_cpp`` does (:mod:`companion.io.rmw_session`, after ``ros2/rmw_zenoh``'s
``docs/design.md``): the same CDR on rmw_zenoh's data key
``<domain>/<topic>/geometry_msgs::msg::dds_::PoseStamped_/<RIHS01 hash>``, each sample with
rmw_zenoh's 33-byte attachment (sequence number from 1, publish time, GID), and the node's
and publisher's liveliness tokens under ``@ros2_lv/<domain>/`` for as long as it runs.

Stamps: ``header.stamp`` is the sample's *measurement* time on ``CLOCK_REALTIME`` (ROS
time), i.e. the publisher's monotonic time of the sample mapped through the current
``time.time() - time.monotonic()``; a receiver on the same host (or NTP/PTP-synced) in
``stamp_mode = "realtime"`` recovers it exactly, so model latency and the ``extra_latency``
fault show up as measured latency.

Fault hooks (off by default, thread-safe, callable from tests while it runs; windows are
on the publisher's monotonic clock, start when called, and apply to the samples *measured*
inside them, so a publisher catching up after a stall does not fault older samples):

* :meth:`MocapPublisher.inject_gap` -- publish nothing for a while;
* :meth:`MocapPublisher.inject_freeze` -- keep publishing the pose of the moment the
  freeze began, with new stamps (a stuck tracker);
* :meth:`MocapPublisher.inject_jump` -- add a position offset (and a yaw rotation) to
  every sample, for a while or until cleared (a re-identified rigid body);
* :meth:`MocapPublisher.inject_non_finite` -- publish NaN positions for a while;
* :meth:`MocapPublisher.inject_infinite` -- publish +Inf / -Inf positions for a while;
* :meth:`MocapPublisher.inject_bad_quaternion` -- publish the orientation scaled by a
  factor (2: norm 2; 0: the zero quaternion) for a while;
* :meth:`MocapPublisher.set_extra_latency` -- hold every sample this long before
  publishing (stamps unchanged);
* :meth:`MocapPublisher.set_wrong_frame` -- publish in another frame (a mis-configured
  mocap system: ``ned`` or ``yup`` while the service expects ``enu``);
* :meth:`MocapPublisher.clear_faults`.

With ``natnet=NatNetServer(...)`` (:mod:`sim.natnet`) it streams as OptiTrack Motive does
instead, with no Zenoh: each sample is a NatNet frame of one rigid body (id
:data:`NATNET_BODY_ID`), sent to every client of the server, in the publisher's ``frame``
(Motive's default is ``yup``); the same model, latency and fault hooks apply.

``start()`` opens the publisher's own Zenoh session and a daemon thread; ``stop()`` ends the
thread and always undeclares the publisher and closes the session, also after errors.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import heapq
import itertools
import logging
import math
import signal
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np
import zenoh

from companion import frames
from companion.frames import MocapFrame, enu_flu_pose_to_mocap
from companion.io.cdr import PoseStampedMsg, encode_pose_stamped, stamp_from_seconds
from companion.io.mocap import default_key, realtime_minus_monotonic_s
from companion.io.rmw_session import RmwNode
from companion.io.rmw_zenoh import (
    POSE_STAMPED,
    POSE_STAMPED_TYPE_HASH,
    SENSOR_QOS,
    dds_type_name,
    topic_key,
)
from companion.types import MocapSample, VehicleState
from sim.mocap_model import MocapConfig, MocapModel
from sim.natnet import NatNetServer, RigidBodyPose

log = logging.getLogger(__name__)

#: The simulated vehicle's id in a NatNet stream (Motive numbers its rigid bodies from 1).
NATNET_BODY_ID = 1


class MocapModelLike(Protocol):
    """What :class:`MocapPublisher` needs from ``sim.mocap_model.MocapModel``.

    ``update(t_s, true_state)`` is called once per publisher tick with the publisher's time
    (s since ``start()``) and the true state; it returns the samples that are *delivered*
    now (zero, one or more), each stamped with its measurement time ``t_s`` (same clock),
    already noisy and delayed as the model decides.
    """

    def update(self, t_s: float, true_state: VehicleState) -> list[MocapSample]: ...


@runtime_checkable
class _HasState(Protocol):
    @property
    def state(self) -> VehicleState: ...


@runtime_checkable
class _HasStampedState(Protocol):
    def stamped_true_state(self) -> tuple[VehicleState, float]: ...


class PerfectMocap:
    """Mocap without noise, latency or dropouts: one exact sample per call."""

    def update(self, t_s: float, true_state: VehicleState) -> list[MocapSample]:
        return [
            MocapSample(
                t_s=t_s,
                p_enu_m=np.asarray(true_state.p_enu_m, dtype=float).copy(),
                q_enu_flu=frames.matrix_to_quat(true_state.R_enu_flu),
            )
        ]


#: A true-pose source: ``source(t_s) -> VehicleState`` (t_s = s since ``start()``), or any
#: object with a ``state`` property (a :class:`sim.vehicle.PhysicsModel` stepped elsewhere
#: in real time; its current state is taken as the pose at the tick, within one physics step).
PoseSource = Callable[[float], VehicleState] | _HasState | _HasStampedState


def hover_source(
    p_enu_m: tuple[float, float, float] = (0.0, 0.0, 1.0), yaw_rad: float = 0.0
) -> Callable[[float], VehicleState]:
    """A source holding one pose (for demos and tests)."""
    p = np.asarray(p_enu_m, dtype=float)
    R = frames.R_from_euler_zyx(0.0, 0.0, yaw_rad)

    def source(t_s: float) -> VehicleState:
        return VehicleState(t_s, p.copy(), np.zeros(3), R.copy(), np.zeros(3))

    return source


def circle_source(
    radius_m: float = 0.5, omega_rad_s: float = 1.0, height_m: float = 1.0
) -> Callable[[float], VehicleState]:
    """A source flying a horizontal circle about the origin, nose along the velocity."""

    def source(t_s: float) -> VehicleState:
        a = omega_rad_s * t_s
        p = np.array([radius_m * math.cos(a), radius_m * math.sin(a), height_m])
        v = radius_m * omega_rad_s * np.array([-math.sin(a), math.cos(a), 0.0])
        R = frames.R_from_euler_zyx(0.0, 0.0, a + math.pi / 2.0)
        return VehicleState(t_s, p, v, R, np.array([0.0, 0.0, omega_rad_s]))

    return source


@dataclasses.dataclass(frozen=True)
class RmwMocapTopic:
    """Publish as an rmw_zenoh ROS 2 node would (module docstring): ``topic`` fully
    qualified; the node ``node_name`` in ``namespace``."""

    domain_id: int = 0
    topic: str = "/vrpn_mocap/quad/pose"
    node_name: str = "sim_mocap"
    namespace: str = "/"
    type_hash: str = POSE_STAMPED_TYPE_HASH


def rmw_topic_key(t: RmwMocapTopic) -> str:
    """The data key rmw_zenoh publishes ``t`` on."""
    return topic_key(t.domain_id, t.topic, dds_type_name(POSE_STAMPED), t.type_hash)


@dataclasses.dataclass
class _Faults:
    gap_until: float = -math.inf
    freeze_until: float = -math.inf
    frozen_pose: tuple[np.ndarray, np.ndarray] | None = None
    jump_until: float = -math.inf
    jump_p_enu_m: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    jump_q: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.0, 0, 0, 0]))
    non_finite_until: float = -math.inf
    infinite_until: float = -math.inf
    bad_quat_until: float = -math.inf
    bad_quat_scale: float = 2.0
    extra_latency_s: float = 0.0
    wrong_frame: MocapFrame | None = None


@dataclasses.dataclass(frozen=True, slots=True)
class MocapPublisherStats:
    ticks: int
    published: int
    dropped_by_gap: int
    frozen: int
    jumped: int
    non_finite: int
    overruns: int  # ticks that started more than one period late
    source_errors: int
    infinite: int = 0  # samples published with +-Inf positions
    bad_quaternion: int = 0  # samples published with a scaled (non-unit) quaternion


class MocapPublisher:
    """Publishes a (simulated) mocap stream on Zenoh; see the module docstring."""

    def __init__(
        self,
        zenoh_config: zenoh.Config | None,
        source: PoseSource,
        *,
        key: str = default_key(),
        rate_hz: float | None = None,
        model: MocapModelLike | None = None,
        tick_hz: float | None = None,
        frame: MocapFrame = MocapFrame.ENU,
        frame_id: str = "world",
        congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK,
        rmw_zenoh: RmwMocapTopic | None = None,
        natnet: NatNetServer | None = None,
    ) -> None:
        if rate_hz is None:  # a MocapModel knows its rate; 120 Hz otherwise
            rate_hz = model.config.rate_hz if isinstance(model, MocapModel) else 120.0
        if not 1.0 <= rate_hz <= 2000.0:
            raise ValueError(f"rate_hz {rate_hz} is outside 1..2000 Hz")
        if tick_hz is None:
            tick_hz = rate_hz if model is None else 4.0 * rate_hz
        if not rate_hz <= tick_hz <= 4000.0:
            raise ValueError(f"tick_hz {tick_hz} is outside rate_hz..4000 Hz")
        self.tick_hz = tick_hz
        self._zconf = zenoh_config
        self._source = source
        self.rmw_zenoh = rmw_zenoh
        self.natnet = natnet  # its key is named when it has its port (start)
        self.key = key if rmw_zenoh is None else rmw_topic_key(rmw_zenoh)
        self.rate_hz = rate_hz
        self.model: MocapModelLike = model if model is not None else PerfectMocap()
        self.frame = MocapFrame(frame)
        self.frame_id = frame_id
        self._cc = congestion_control
        self._lock = threading.Lock()
        self._faults = _Faults()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._session: Any = None
        self._publisher: Any = None
        self._node: RmwNode | None = None
        self._t0 = 0.0
        #: (publish_at, seq, payload, measurement time) heap; the payload is CDR, or the
        #: pose of a NatNet frame (built when it is sent: the frame carries its send time)
        self._held: list[tuple[float, int, bytes | RigidBodyPose, float]] = []
        #: (measurement monotonic s, publish monotonic s) of the last published samples
        self._publish_log: collections.deque[tuple[float, float]] = collections.deque(maxlen=20000)
        self._seq = itertools.count()
        self._last_state_t = -math.inf
        self._counts = dict.fromkeys(
            ("ticks", "published", "dropped_by_gap", "frozen", "jumped", "non_finite",
             "overruns", "source_errors", "infinite", "bad_quaternion"),
            0,
        )  # fmt: skip

    # -- lifecycle --

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Open the session, declare the publisher and start publishing."""
        if self._thread is not None:
            raise RuntimeError("MocapPublisher already started")
        if self.natnet is None and self._zconf is None:
            raise ValueError("MocapPublisher: a Zenoh config is needed unless natnet= is given")
        try:
            if self.natnet is not None:  # Motive's protocol, no Zenoh (sim.natnet)
                self.natnet.start()
                self.key = f"natnet udp/{self.natnet.host}:{self.natnet.command_port}"
            else:
                self._declare()
            self._stop.clear()
            self._t0 = time.monotonic()
            self._thread = threading.Thread(target=self._run, name="sim-mocap", daemon=True)
            self._thread.start()
        except BaseException:
            self._release()
            raise

    @property
    def session(self) -> Any:
        """The publisher's Zenoh session once started (``None`` for NatNet): PX4's Zenoh
        bridge of ``sim run`` shares it, so it is on the same locator."""
        return self._session

    def _declare(self) -> None:
        """The Zenoh session and the publisher (plain, or rmw_zenoh's with its node)."""
        assert self._zconf is not None  # start() refuses to start without one or natnet
        self._session = zenoh.open(self._zconf)
        r = self.rmw_zenoh
        if r is None:
            self._publisher = self._session.declare_publisher(
                self.key, congestion_control=self._cc, express=True
            )
        else:
            self._node = RmwNode(self._session, r.domain_id, r.node_name, r.namespace)
            self._publisher = self._node.publisher(
                r.topic,
                POSE_STAMPED,
                r.type_hash,
                qos=SENSOR_QOS,
                congestion_control=self._cc,
            )

    def stop(self) -> None:
        """Stop the thread, undeclare the publisher, close the session (idempotent)."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=5.0)
            if thread.is_alive():
                log.error("sim mocap thread did not stop within 5 s")
        self._release()

    def _release(self) -> None:
        if self.natnet is not None:
            self.natnet.stop()
        pub, self._publisher = self._publisher, None
        node, self._node = self._node, None
        session, self._session = self._session, None
        try:
            if pub is not None:
                pub.undeclare()
            if node is not None:  # its tokens and publisher
                node.close()
        finally:
            if session is not None:
                session.close()

    def __enter__(self) -> MocapPublisher:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def t0_monotonic_s(self) -> float:
        """Monotonic time of ``start()``: publisher time ``t_s`` is ``monotonic - t0``."""
        return self._t0

    def now_s(self) -> float:
        """The publisher's time: s since ``start()`` on the monotonic clock."""
        return time.monotonic() - self._t0

    def stats(self) -> MocapPublisherStats:
        with self._lock:
            return MocapPublisherStats(**self._counts)

    # -- fault hooks --

    def inject_gap(self, duration_s: float) -> None:
        """Publish nothing for ``duration_s`` from now."""
        with self._lock:
            self._faults.gap_until = time.monotonic() + duration_s

    def inject_freeze(self, duration_s: float) -> None:
        """Repeat the current pose (new stamps) for ``duration_s`` from now."""
        with self._lock:
            self._faults.freeze_until = time.monotonic() + duration_s
            self._faults.frozen_pose = None

    def inject_jump(
        self,
        offset_enu_m: tuple[float, float, float],
        *,
        yaw_rad: float = 0.0,
        duration_s: float | None = None,
    ) -> None:
        """Shift every sample by ``offset_enu_m`` and a yaw turn, for ``duration_s`` or for good."""
        q = frames.matrix_to_quat(frames.R_from_euler_zyx(0.0, 0.0, yaw_rad))
        with self._lock:
            f = self._faults
            f.jump_until = math.inf if duration_s is None else time.monotonic() + duration_s
            f.jump_p_enu_m = np.asarray(offset_enu_m, dtype=float)
            f.jump_q = q

    def inject_non_finite(self, duration_s: float) -> None:
        """Publish NaN positions for ``duration_s`` from now."""
        with self._lock:
            self._faults.non_finite_until = time.monotonic() + duration_s

    def inject_infinite(self, duration_s: float) -> None:
        """Publish positions (+Inf, -Inf, +Inf) for ``duration_s`` from now."""
        with self._lock:
            self._faults.infinite_until = time.monotonic() + duration_s

    def inject_bad_quaternion(self, duration_s: float, scale: float = 2.0) -> None:
        """Publish the orientation quaternion multiplied by ``scale`` (finite; 0 gives the
        zero quaternion, 2 a norm of 2) for ``duration_s`` from now."""
        if not math.isfinite(scale):
            raise ValueError(f"quaternion scale {scale} is not finite")
        with self._lock:
            self._faults.bad_quat_until = time.monotonic() + duration_s
            self._faults.bad_quat_scale = float(scale)

    def set_extra_latency(self, latency_s: float) -> None:
        """Hold each sample ``latency_s`` before publishing it (0 turns it off)."""
        if not 0.0 <= latency_s <= 10.0:
            raise ValueError(f"extra latency {latency_s} s is outside 0..10 s")
        with self._lock:
            self._faults.extra_latency_s = latency_s

    def set_wrong_frame(self, frame: MocapFrame | str | None) -> None:
        """Publish in ``frame`` instead of the configured one (``None`` restores it)."""
        with self._lock:
            self._faults.wrong_frame = None if frame is None else MocapFrame(frame)

    def clear_faults(self) -> None:
        with self._lock:
            self._faults = _Faults()

    # -- the thread --

    def _true_state(self, t_s: float) -> VehicleState:
        if isinstance(self._source, _HasStampedState):
            # the source's own time for its state (an autopilot tick), on this clock;
            # never ahead of now, never behind the last one (the model needs order)
            state, t_mono = self._source.stamped_true_state()
            t_state = min(t_mono - self._t0, t_s)
            t_state = max(t_state, self._last_state_t)
            self._last_state_t = t_state
            return dataclasses.replace(state, t_s=t_state)
        if isinstance(self._source, _HasState):
            return dataclasses.replace(self._source.state, t_s=t_s)
        return self._source(t_s)

    def _run(self) -> None:
        period = 1.0 / self.tick_hz
        deadline = self._t0
        while not self._stop.is_set():
            now = time.monotonic()
            if now < deadline:
                self._stop.wait(deadline - now)
                continue
            try:
                self._tick(now)
            except Exception:
                log.exception("sim mocap tick failed")
                with self._lock:
                    self._counts["source_errors"] += 1
            deadline += period
            if now - deadline > period:  # late by more than a period: resynchronise
                with self._lock:
                    self._counts["overruns"] += 1
                deadline = now + period

    def _tick(self, now: float) -> None:
        t_s = now - self._t0
        samples = self.model.update(t_s, self._true_state(t_s))
        rt_minus_mono = realtime_minus_monotonic_s()
        with self._lock:
            self._counts["ticks"] += 1
            for s in samples:
                t_meas = self._t0 + s.t_s
                # fault windows apply to the samples *measured* in them: after a stall the
                # catch-up samples measured before an injection are not faulted by it
                payload = self._encode_with_faults(s, t_meas, rt_minus_mono)
                if payload is not None:
                    publish_at = now + self._faults.extra_latency_s
                    heapq.heappush(self._held, (publish_at, next(self._seq), payload, t_meas))
            due: list[tuple[bytes | RigidBodyPose, float]] = []
            while self._held and self._held[0][0] <= now:
                item = heapq.heappop(self._held)
                due.append((item[2], item[3]))
            self._counts["published"] += len(due)
        pub, natnet = self._publisher, self.natnet
        for payload, t_meas in due:
            if isinstance(payload, RigidBodyPose):
                assert natnet is not None
                natnet.send_frame([payload], t_meas)
            else:
                pub.put(payload)
            self._publish_log.append((t_meas, time.monotonic()))

    def publish_log(self, since_s: float = 0.0, until_s: float = math.inf) -> list[list[float]]:
        """``[measurement, publish]`` monotonic times (s) of the samples published in
        [``since_s``, ``until_s``) (of the last 20000): the latency benchmark's start."""
        with self._lock:
            return [[a, b] for a, b in self._publish_log if since_s <= b < until_s]

    def _encode_with_faults(
        self, s: MocapSample, t_meas_s: float, rt_minus_mono: float
    ) -> bytes | RigidBodyPose | None:
        """``t_meas_s``: the sample's measurement time (monotonic), what the windows compare."""
        f = self._faults  # the caller holds the lock
        if t_meas_s < f.gap_until:
            self._counts["dropped_by_gap"] += 1
            return None
        p = np.asarray(s.p_enu_m, dtype=float)
        q = np.asarray(s.q_enu_flu, dtype=float)
        if t_meas_s < f.freeze_until:
            if f.frozen_pose is None:
                f.frozen_pose = (p.copy(), q.copy())
            p, q = f.frozen_pose
            self._counts["frozen"] += 1
        if t_meas_s < f.jump_until:
            p = p + f.jump_p_enu_m
            q = frames.quat_multiply(f.jump_q, q)  # yaw about world z
            self._counts["jumped"] += 1
        p_m, q_m = enu_flu_pose_to_mocap(f.wrong_frame or self.frame, p, q)
        if t_meas_s < f.non_finite_until:
            p_m = np.full(3, math.nan)
            self._counts["non_finite"] += 1
        if t_meas_s < f.infinite_until:
            p_m = np.array([math.inf, -math.inf, math.inf])
            self._counts["infinite"] += 1
        if t_meas_s < f.bad_quat_until:
            q_m = np.asarray(q_m, dtype=float) * f.bad_quat_scale  # after the normalising frame map
            self._counts["bad_quaternion"] += 1
        if self.natnet is not None:  # NatNet stamps with the measurement's monotonic time
            return RigidBodyPose(
                NATNET_BODY_ID,
                (float(p_m[0]), float(p_m[1]), float(p_m[2])),
                (float(q_m[0]), float(q_m[1]), float(q_m[2]), float(q_m[3])),
            )
        sec, nanosec = stamp_from_seconds(self._t0 + s.t_s + rt_minus_mono)
        msg = PoseStampedMsg(
            stamp_sec=sec,
            stamp_nanosec=nanosec,
            frame_id=self.frame_id,
            position_m=(float(p_m[0]), float(p_m[1]), float(p_m[2])),
            orientation_xyzw=(float(q_m[1]), float(q_m[2]), float(q_m[3]), float(q_m[0])),
        )
        return encode_pose_stamped(msg)


def main(argv: list[str] | None = None) -> int:
    """``python -m sim.mocap``: publish a hover or circle pose stream (for demos, benchmarks)."""
    from companion.io.zenoh_session import peer_config

    ap = argparse.ArgumentParser(prog="python -m sim.mocap", description=main.__doc__)
    ap.add_argument("--listen", action="append", default=[], help="Zenoh endpoint to listen on")
    ap.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to connect to")
    ap.add_argument("--key", default=default_key(), help="Zenoh key (default %(default)s)")
    ap.add_argument("--rate", type=float, default=120.0, help="Hz (default %(default)s)")
    ap.add_argument("--duration", type=float, default=math.inf, help="s (default: forever)")
    ap.add_argument("--circle", type=float, default=0.0, help="circle radius, m (0: hover)")
    ap.add_argument("--frame", choices=[m.value for m in MocapFrame], default="enu")
    ap.add_argument(
        "--model",
        choices=["perfect", "paper"],
        default="perfect",
        help="perfect: exact poses; paper: sim.mocap_model defaults (1 mm, 0.3 deg, 8 ms)",
    )
    args = ap.parse_args(argv)
    source = circle_source(args.circle) if args.circle > 0 else hover_source()
    model = MocapModel(MocapConfig(rate_hz=args.rate)) if args.model == "paper" else None
    pub = MocapPublisher(
        peer_config(listen=args.listen, connect=args.connect),
        source,
        key=args.key,
        rate_hz=args.rate,
        model=model,
        frame=MocapFrame(args.frame),
    )
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    pub.start()
    try:
        t_end = time.monotonic() + args.duration
        while not stop.is_set() and time.monotonic() < t_end and pub.running:
            stop.wait(min(0.2, max(0.0, t_end - time.monotonic())))
    finally:
        pub.stop()
    print(pub.stats())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
