"""Motion-capture ingest: PoseStamped CDR over Zenoh -> :class:`companion.types.MocapSample`.

The mocap system (or a ROS 2 driver behind ``zenoh-bridge-ros2dds``: motion_capture_tracking,
MOCAP4ROS2, natnet_ros2, or :mod:`sim.mocap`) publishes ``geometry_msgs/msg/PoseStamped``
on a key, by default ``mocap/<body>/pose``. This module

1. declares a Zenoh subscriber and hands samples to the asyncio loop **without blocking
   it** (docs/facts.md: Zenoh callbacks run on a binding thread);
2. drops oversized payloads by length *before* copying them out of Zenoh, decodes the rest
   strictly with :mod:`companion.io.cdr`, and rejects, counting by reason, anything
   malformed, non-finite, with a non-unit quaternion, out of range, out of order or stale;
3. converts the pose from the mocap system's frame (:class:`MocapFrame`) to world ENU /
   body FLU through :mod:`companion.frames`;
4. maps the header stamp (the mocap system's clock) to the receiver's monotonic clock and
   exposes the measured latency.

Handoff to the loop, measured (``tests/integration/test_mocap_zenoh.py``, publisher in its
own process, 120 Hz, this 2-core VM shared with other jobs): the default ``callback`` mode
runs the size check, decoding and checks on the Zenoh callback thread, pushes accepted
samples into a bounded deque (``queue_depth``, oldest dropped and counted) and wakes the
loop with ``loop.call_soon_threadsafe``, at most one pending wake-up at a time, so a flood
costs the loop one callback per batch. The ``ring`` mode declares the subscriber on a
``zenoh.handlers.RingChannel`` and polls it from the loop every ``ring_poll_period_s``
(1 ms). Measurement -> loop latency p50 0.5-1.0 ms (callback) against 1.1-1.5 ms (ring);
ingest-process CPU 3.5-7 % against 9-15 % of one core while streaming, and 0.2 % against
10.5 % idle (the ring's 1 kHz wake-ups). Callback mode wins on both and is the default;
``ring`` stays selectable for comparison.

Stamp mapping (``stamp_mode``):

``realtime`` (default)
    The sender stamps with its ``CLOCK_REALTIME`` (ROS time), synchronised with ours
    (same host, or NTP/PTP). The measurement time on our monotonic clock is
    ``t_s = stamp - (realtime_now - monotonic_now)``, the offset read at each arrival, so
    the whole latency (mocap processing + transport + handoff) is observed. Clocks that
    disagree by more than ``max_future_s`` / ``max_latency_s`` show up as counted
    ``stamp_in_future`` / ``stamp_too_old`` rejections, never as silently shifted poses.
``estimate``
    The sender's clock is unrelated to ours. With ``d = t_arrival - stamp`` for each
    sample that passed the content checks, ``min(d)`` over a sliding window of
    ``offset_window_s`` to ``2 offset_window_s`` (two buckets, so clock drift and steps
    are forgotten) estimates
    ``clock_offset + min_latency``; then ``t_s = stamp + min(d) - min_latency_s``, where
    ``min_latency_s`` is the configured, separately known, minimum latency (0 by default:
    the constant part of the latency cannot be observed without a shared clock, only
    the part above the minimum).

Reported latency is ``t_arrival - t_s`` (at the Zenoh callback) and ``t_delivered - t_s``
(at the asyncio loop); :meth:`MocapIngest.stats` gives p50/p99/max over the last samples.

Format ``rmw_zenoh`` (``[mocap] format``, :mod:`companion.mocap_config`): a ROS 2 driver on
``rmw_zenoh_cpp`` publishes the same CDR PoseStamped on rmw_zenoh's data key, with an
attachment per sample (:mod:`companion.io.rmw_zenoh`, after ``ros2/rmw_zenoh``'s
``docs/design.md`` and ``src/detail/attachment_helpers.cpp``). The ingest then subscribes
to that key (the type hash exact or ``*``), and before decoding a payload reads its
attachment: a sample without one is rejected as ``no_attachment``, one that is none of
rmw_zenoh's layouts as ``attachment`` (rmw_zenoh drops both too). The attachments'
sequence numbers count lost and repeated samples per publisher (``seq_lost``,
``seq_repeated`` in :meth:`MocapIngest.stats`; counted, not rejected: the stamp checks
judge order). The ingest also takes part in the ROS 2 graph the way rmw_zenoh does: a node
token and a subscription token (``ros2 topic info`` counts the service), and a liveliness
subscriber on ``@ros2_lv/<domain>/**`` that counts the publishers announcing the topic
(``publishers``; 0 with samples arriving means a non-ROS publisher on the key).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from companion.frames import mocap_pose_to_enu_flu
from companion.io.cdr import CdrError, PoseStampedMsg, decode_pose_stamped
from companion.io.rmw_session import PublisherWatch, RmwNode
from companion.io.rmw_zenoh import (
    ANY_TYPE_HASH,
    MAX_ATTACHMENT_BYTES,
    POSE_STAMPED,
    POSE_STAMPED_TYPE_HASH,
    SENSOR_QOS,
    AttachmentError,
    SequenceTracker,
    dds_type_name,
    decode_attachment,
)

# the settings live in a pure module (the service's settings import them without Zenoh);
# re-exported here, where the ingest's users have always found them
from companion.mocap_config import DEFAULT_BODY as DEFAULT_BODY
from companion.mocap_config import Handoff as Handoff
from companion.mocap_config import MocapFormat as MocapFormat
from companion.mocap_config import MocapIngestConfig as MocapIngestConfig
from companion.mocap_config import StampMode as StampMode
from companion.mocap_config import default_key as default_key
from companion.types import MocapSample

log = logging.getLogger(__name__)

# --- pure pipeline: bytes -> MocapSample -------------------------------------------------


class MocapReject(ValueError):
    """A mocap payload was rejected; ``reason`` is the counter it is filed under."""

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


class StampMapper:
    """Header stamp (sender clock, s) -> measurement time on the receiver's monotonic clock.

    See the module docstring for the two modes. ``offset_s`` is the min-filter estimate of
    ``min(t_arrival - stamp)`` (in realtime mode, after removing the realtime-monotonic
    offset: the minimum observed latency).
    """

    def __init__(self, mode: StampMode, min_latency_s: float, window_s: float) -> None:
        self.mode = mode
        self.min_latency_s = min_latency_s
        self.window_s = window_s
        self.reset()

    def reset(self) -> None:
        self._bucket_start: float | None = None
        self._min_cur = math.inf
        self._min_prev = math.inf

    @property
    def offset_s(self) -> float:
        return min(self._min_cur, self._min_prev)

    def _observe(self, d_s: float, t_arrival: float) -> None:
        if self._bucket_start is None or t_arrival - self._bucket_start >= self.window_s:
            self._min_prev = self._min_cur if self._bucket_start is not None else math.inf
            self._min_cur = math.inf
            self._bucket_start = t_arrival
        self._min_cur = min(self._min_cur, d_s)

    def map(self, stamp_s: float, t_arrival_mono_s: float, realtime_minus_mono_s: float) -> float:
        """Measurement time (s, receiver monotonic) of a sample stamped ``stamp_s``."""
        if self.mode is StampMode.REALTIME:
            t_meas = stamp_s - realtime_minus_mono_s
            self._observe(t_arrival_mono_s - t_meas, t_arrival_mono_s)
            return t_meas
        self._observe(t_arrival_mono_s - stamp_s, t_arrival_mono_s)
        return stamp_s + self.offset_s - self.min_latency_s


#: After this many consecutive out-of-order stamps the sender's clock is assumed reset.
_STAMP_RESET_AFTER = 10


class MocapPipeline:
    """Decode, check and convert one payload; single-threaded, no I/O (unit-testable).

    :meth:`process` returns a :class:`MocapSample` or raises :class:`MocapReject`. Order of
    checks: size, CDR, frame_id, finite, stamp nanosec, quaternion norm, position range,
    stamp order, stamp age; only accepted samples advance the stamp order and filter.
    """

    def __init__(self, config: MocapIngestConfig) -> None:
        self.config = config
        self.mapper = StampMapper(config.stamp_mode, config.min_latency_s, config.offset_window_s)
        self._last_stamp_ns: int | None = None
        self._rt_offset_ns: int | None = None  # realtime - monotonic, steps only
        self._backwards = 0
        self.last_transport_latency_s = math.nan

    def check_size(self, n_bytes: int) -> None:
        if n_bytes > self.config.max_payload_bytes:
            raise MocapReject(
                "too_large", f"{n_bytes} bytes exceed {self.config.max_payload_bytes}"
            )

    def process(
        self, data: bytes, t_arrival_mono_s: float, realtime_minus_mono_s: float
    ) -> MocapSample:
        cfg = self.config
        self.check_size(len(data))
        try:
            msg = decode_pose_stamped(
                data,
                max_payload_bytes=cfg.max_payload_bytes,
                max_frame_id_bytes=cfg.max_frame_id_bytes,
            )
        except CdrError as exc:
            raise MocapReject(exc.reason, str(exc)) from None
        return self.process_msg(msg, t_arrival_mono_s, realtime_minus_mono_s)

    def process_msg(
        self, msg: PoseStampedMsg, t_arrival_mono_s: float, realtime_minus_mono_s: float
    ) -> MocapSample:
        cfg = self.config
        if cfg.expected_frame_id is not None and msg.frame_id != cfg.expected_frame_id:
            raise MocapReject(
                "frame_id", f"frame_id {msg.frame_id!r}, expected {cfg.expected_frame_id!r}"
            )
        values = (*msg.position_m, *msg.orientation_xyzw)
        if not all(math.isfinite(v) for v in values):
            raise MocapReject("non_finite", f"pose {values} holds a non-finite number")
        if msg.stamp_nanosec >= 1_000_000_000:
            raise MocapReject("stamp_nanosec", f"nanosec {msg.stamp_nanosec} >= 1e9")
        qn = math.sqrt(sum(v * v for v in msg.orientation_xyzw))
        if abs(qn - 1.0) > cfg.quat_norm_tolerance:
            raise MocapReject(
                "quat_norm", f"|q| = {qn:.6f} differs from 1 by more than {cfg.quat_norm_tolerance}"
            )
        if max(abs(v) for v in msg.position_m) > cfg.max_abs_position_m:
            raise MocapReject(
                "out_of_range", f"position {msg.position_m} beyond {cfg.max_abs_position_m} m"
            )
        stamp_ns = msg.stamp_sec * 1_000_000_000 + msg.stamp_nanosec
        if self.mapper.mode is StampMode.REALTIME:
            # order on the receiver's monotonic clock: a step of the shared realtime clock
            # (NTP, an operator's `date -s`; fault row 20) moves the stamps and the
            # realtime-monotonic offset together, so it does not look like reordering. The
            # offset's read jitters by a microsecond: it is only taken over when it moved
            # by more than 1 ms (a step), so stamps microseconds apart keep their order
            off_ns = round(realtime_minus_mono_s * 1e9)
            if self._rt_offset_ns is None or abs(off_ns - self._rt_offset_ns) > 1_000_000:
                self._rt_offset_ns = off_ns
            stamp_ns -= self._rt_offset_ns
        if self._last_stamp_ns is not None and stamp_ns <= self._last_stamp_ns:
            self._backwards += 1
            if self._backwards < _STAMP_RESET_AFTER:
                raise MocapReject(
                    "stamp_not_increasing",
                    f"stamp {stamp_ns} ns not after the last accepted {self._last_stamp_ns} ns",
                )
            log.warning("mocap stamps went backwards %d times: sender clock reset", self._backwards)
            self.mapper.reset()
        t_meas = self.mapper.map(msg.stamp_s, t_arrival_mono_s, realtime_minus_mono_s)
        latency = t_arrival_mono_s - t_meas
        if latency > cfg.max_latency_s:
            raise MocapReject("stamp_too_old", f"latency {latency:.4f} s > {cfg.max_latency_s} s")
        if latency < -cfg.max_future_s:
            raise MocapReject("stamp_in_future", f"stamp {-latency:.4f} s ahead of arrival")
        self._last_stamp_ns = stamp_ns
        self._backwards = 0
        self.last_transport_latency_s = latency
        q_wxyz = np.array(
            [msg.orientation_xyzw[3], *msg.orientation_xyzw[:3]], dtype=float
        )  # ROS (x, y, z, w) -> (w, x, y, z)
        p_enu_m, q_enu_flu = mocap_pose_to_enu_flu(
            cfg.frame, np.array(msg.position_m, dtype=float), q_wxyz
        )
        return MocapSample(t_s=t_meas, p_enu_m=p_enu_m, q_enu_flu=q_enu_flu)


def realtime_minus_monotonic_s() -> float:
    """``CLOCK_REALTIME - CLOCK_MONOTONIC`` now, s (changes only when NTP steps or slews).

    The realtime read is bracketed by two monotonic reads and retried (up to 3 times) if
    the thread was preempted between them, so the result is good to a few microseconds.
    """
    best_width, best = math.inf, 0.0
    for _ in range(3):
        m1 = time.monotonic()
        r = time.time()
        m2 = time.monotonic()
        if m2 - m1 < best_width:
            best_width, best = m2 - m1, r - 0.5 * (m1 + m2)
        if best_width < 20e-6:
            break
    return best


# --- the Zenoh ingest ----------------------------------------------------------------------


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    return float(np.percentile(np.asarray(values), q))


#: The largest mocap source record the service keeps (a record is ~0.5 kB per body).
MAX_SOURCE_RECORD_BYTES = 16384
SOURCE_SCHEMA = "companion.mocap_source/1"


def mocap_source_key(namespace: str) -> str:
    """Where ``companion mocap`` (:mod:`companion.mocap_bridge`) reports on the lab's system
    for the vehicle ``namespace``."""
    return f"mocap/{namespace}/source"


class MocapSourceWatch:
    """The last record of the mocap bridge on ``mocap/<ns>/source`` and when it came.

    ``companion mocap`` publishes the system's state there (streaming, stalled, the body's
    tracking, frame rate; :mod:`companion.mocap_bridge`); the service shows it in its status
    so that a system that stopped is named there. A record that is too large, not JSON, or
    not of :data:`SOURCE_SCHEMA` is counted and dropped, on Zenoh's thread."""

    def __init__(self, session: Any, namespace: str) -> None:
        self.key = mocap_source_key(namespace)
        self._lock = threading.Lock()
        self._last: dict[str, Any] | None = None
        self._t_mono = -math.inf
        self.received = 0
        self.rejected = 0
        self._sub = session.declare_subscriber(self.key, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        t = time.monotonic()
        try:
            if len(sample.payload) > MAX_SOURCE_RECORD_BYTES:
                raise ValueError("too large")
            rec = json.loads(sample.payload.to_bytes())
            if not isinstance(rec, dict) or rec.get("schema") != SOURCE_SCHEMA:
                raise ValueError("not a mocap source record")
        except ValueError:
            with self._lock:
                self.rejected += 1
            return
        with self._lock:
            self._last, self._t_mono = rec, t
            self.received += 1

    def snapshot(self, now_mono_s: float) -> dict[str, Any] | None:
        """The last record with its ``age_s`` (``None`` before any): an old one means the
        bridge itself is gone."""
        with self._lock:
            if self._last is None:
                return None
            return {**self._last, "age_s": round(now_mono_s - self._t_mono, 3)}

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._sub.undeclare()


@dataclass(frozen=True, slots=True)
class MocapIngestStats:
    """Snapshot of :class:`MocapIngest` counters and latencies (seconds)."""

    received: int
    accepted: int
    delivered: int
    rejected: dict[str, int]
    queue_dropped: int  # accepted but overwritten before the loop took them
    latency_last_s: float  # measurement -> arrival on the Zenoh thread
    latency_p50_s: float  # measurement -> arrival on the Zenoh thread, last samples
    loop_latency_p50_s: float  # measurement -> delivery on the loop, last samples
    loop_latency_p99_s: float
    loop_latency_max_s: float
    offset_s: float  # min-filter estimate (module docstring)
    #: format rmw_zenoh (module docstring): samples skipped / repeated by sequence number,
    #: publishers announcing the topic now and the type hashes they announce
    seq_lost: int = 0
    seq_repeated: int = 0
    publishers: int | None = None
    type_hashes: tuple[str, ...] = ()
    key: str = ""  # the key subscribed to
    rejected_total: int = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "rejected_total", sum(self.rejected.values()))


class MocapIngest:
    """Zenoh subscriber feeding accepted :class:`MocapSample` values to an asyncio loop.

    Use inside a running loop::

        ingest = MocapIngest(session, MocapIngestConfig(key="mocap/quad/pose"), on_sample=f)
        async with ingest:          # or: tg.create_task(ingest.run())
            sample = await ingest.wait_for_sample(1.0)

    ``on_sample`` runs on the loop for every accepted sample, in arrival order (the
    consumer keeps what it needs: the service's last sample lives in
    :class:`companion.service.inputs.Inputs` alone). The session belongs to the caller.
    """

    LATENCY_WINDOW = 512

    def __init__(
        self,
        session: zenoh.Session,
        config: MocapIngestConfig | None = None,
        *,
        on_sample: Callable[[MocapSample], None] | None = None,
        ros_namespace: str = "/",
    ) -> None:
        """``ros_namespace``: the ROS 2 namespace of the ingest's node (format rmw_zenoh)."""
        self.config = config or MocapIngestConfig()
        self.key = self.config.subscribe_key
        self._rmw = self.config.format is MocapFormat.RMW_ZENOH
        self._ros_namespace = ros_namespace
        self._seq = SequenceTracker()
        self._node: RmwNode | None = None
        self._watch: PublisherWatch | None = None
        self._session = session
        self._on_sample = on_sample
        self._pipeline = MocapPipeline(self.config)
        self._lock = threading.Lock()
        self._pending: deque[MocapSample] = deque()
        self._wake_scheduled = False
        self._received = 0
        self._accepted = 0
        self._delivered = 0
        self._queue_dropped = 0
        self._rejected: Counter[str] = Counter()
        self._loop_latency: deque[float] = deque(maxlen=self.LATENCY_WINDOW)
        self._arrival_latency: deque[float] = deque(maxlen=self.LATENCY_WINDOW)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._subscriber: Any = None
        self._poll_task: asyncio.Task[None] | None = None
        self._waiters: list[asyncio.Future[MocapSample]] = []

    # -- lifecycle --

    def start(self) -> None:
        """Declare the subscriber; call from the loop that should receive samples."""
        if self._subscriber is not None:
            raise RuntimeError("MocapIngest already started")
        self._loop = asyncio.get_running_loop()
        if self.config.handoff is Handoff.CALLBACK:
            self._subscriber = self._session.declare_subscriber(self.key, self._on_zenoh)
        else:
            self._subscriber = self._session.declare_subscriber(
                self.key, zenoh.handlers.RingChannel(self.config.queue_depth)
            )
            self._poll_task = self._loop.create_task(self._poll(), name="mocap-ring-poll")
        if self._rmw:
            self._join_ros_graph()

    def _join_ros_graph(self) -> None:
        """Format rmw_zenoh: the node and subscription tokens, the publishers' watch."""
        cfg = self.config
        self._node = RmwNode(self._session, cfg.domain_id, "companion_mocap", self._ros_namespace)
        # a token names one hash: with '*' it announces the one this build knows
        announced = POSE_STAMPED_TYPE_HASH if cfg.type_hash == ANY_TYPE_HASH else cfg.type_hash
        self._node.subscription_token(cfg.topic, POSE_STAMPED, announced, qos=SENSOR_QOS)
        self._watch = PublisherWatch(
            self._session, cfg.domain_id, cfg.topic, dds_type_name(POSE_STAMPED)
        )

    async def close(self) -> None:
        """Undeclare the subscriber and stop polling (idempotent)."""
        task, self._poll_task = self._poll_task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        sub, self._subscriber = self._subscriber, None
        if sub is not None:
            with contextlib.suppress(Exception):  # the session may be closed already
                sub.undeclare()
        watch, self._watch = self._watch, None
        if watch is not None:
            watch.close()
        node, self._node = self._node, None
        if node is not None:
            node.close()
        for fut in self._waiters:
            if not fut.done():
                fut.cancel()
        self._waiters.clear()

    async def run(self) -> None:
        """Ingest until cancelled (for a TaskGroup); always undeclares on exit."""
        self.start()
        try:
            if self._poll_task is not None:
                await self._poll_task
            else:
                await asyncio.Event().wait()
        finally:
            await self.close()

    async def __aenter__(self) -> MocapIngest:
        self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # -- consumer side (loop) --

    async def wait_for_sample(self, timeout_s: float) -> MocapSample:
        """The next accepted sample; ``TimeoutError`` after ``timeout_s``."""
        fut: asyncio.Future[MocapSample] = asyncio.get_running_loop().create_future()
        self._waiters.append(fut)
        try:
            return await asyncio.wait_for(fut, timeout_s)
        finally:
            if fut in self._waiters:
                self._waiters.remove(fut)

    def stats(self) -> MocapIngestStats:
        with self._lock:
            rejected = dict(self._rejected)
            received, accepted, dropped = self._received, self._accepted, self._queue_dropped
            lost, repeated = self._seq.lost, self._seq.repeated
        watch = self._watch
        lat = list(self._loop_latency)
        arrival = list(self._arrival_latency)
        return MocapIngestStats(
            received=received,
            accepted=accepted,
            delivered=self._delivered,
            rejected=rejected,
            queue_dropped=dropped,
            latency_last_s=self._pipeline.last_transport_latency_s,
            latency_p50_s=_percentile(arrival, 50),
            loop_latency_p50_s=_percentile(lat, 50),
            loop_latency_p99_s=_percentile(lat, 99),
            loop_latency_max_s=max(lat) if lat else math.nan,
            offset_s=self._pipeline.mapper.offset_s,
            seq_lost=lost,
            seq_repeated=repeated,
            publishers=None if watch is None else watch.publishers,
            type_hashes=() if watch is None else tuple(watch.type_hashes()),
            key=self.key,
        )

    # -- producer side --

    def _ingest(self, sample: zenoh.Sample, t_arrival: float) -> MocapSample | None:
        """Size check, decode, checks; runs on the Zenoh thread (callback) or the loop (ring)."""
        with self._lock:
            self._received += 1
        try:
            if sample.kind != zenoh.SampleKind.PUT:
                raise MocapReject("not_put", f"sample kind {sample.kind}")
            if self._rmw:
                self._check_attachment(sample)
            payload = sample.payload
            self._pipeline.check_size(len(payload))  # before copying the bytes out
            out = self._pipeline.process(
                payload.to_bytes(), t_arrival, realtime_minus_monotonic_s()
            )
        except MocapReject as exc:
            with self._lock:
                self._rejected[exc.reason] += 1
            log.debug("mocap sample rejected: %s", exc)
            return None
        with self._lock:
            self._accepted += 1
            self._arrival_latency.append(t_arrival - out.t_s)
        return out

    def _check_attachment(self, sample: zenoh.Sample) -> None:
        """Format rmw_zenoh: the attachment must be rmw_zenoh's; count its sequence."""
        att = sample.attachment
        if att is None:
            raise MocapReject("no_attachment", "rmw_zenoh sends an attachment with each sample")
        if len(att) > MAX_ATTACHMENT_BYTES:  # before copying it out of Zenoh
            raise MocapReject("attachment", f"{len(att)} bytes: no rmw_zenoh attachment")
        try:
            a = decode_attachment(att.to_bytes())
        except AttachmentError as exc:
            raise MocapReject(exc.reason, str(exc)) from None
        with self._lock:
            self._seq.observe(a.source_gid, a.sequence_number)

    def _on_zenoh(self, sample: zenoh.Sample) -> None:
        t_arrival = time.monotonic()
        try:
            out = self._ingest(sample, t_arrival)
        except Exception:  # never let an exception escape into the binding thread
            log.exception("mocap ingest callback failed")
            return
        if out is None:
            return
        with self._lock:
            if len(self._pending) >= self.config.queue_depth:
                self._pending.popleft()
                self._queue_dropped += 1
            self._pending.append(out)
            wake = not self._wake_scheduled
            self._wake_scheduled = True
        loop = self._loop
        if wake and loop is not None:
            with contextlib.suppress(RuntimeError):  # loop closed during shutdown
                loop.call_soon_threadsafe(self._drain)

    def _drain(self) -> None:
        with self._lock:
            batch = list(self._pending)
            self._pending.clear()
            self._wake_scheduled = False
        for s in batch:
            self._deliver(s)

    def _deliver(self, s: MocapSample) -> None:
        self._loop_latency.append(time.monotonic() - s.t_s)
        self._delivered += 1
        if self._on_sample is not None:
            try:
                self._on_sample(s)
            except Exception:
                log.exception("mocap on_sample consumer raised")
        waiters, self._waiters = self._waiters, []
        for fut in waiters:
            if not fut.done():
                fut.set_result(s)

    async def _poll(self) -> None:
        sub = self._subscriber
        period = self.config.ring_poll_period_s
        while True:
            while (sample := sub.try_recv()) is not None:
                out = self._ingest(sample, time.monotonic())
                if out is not None:
                    self._deliver(out)
            await asyncio.sleep(period)
