"""Mocap over real Zenoh on loopback: sim.mocap publisher -> companion.io.mocap ingest.

Each test opens its own sessions on its own port and always closes them.
"""

from __future__ import annotations

import asyncio
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore

from companion import frames
from companion.frames import MocapFrame
from companion.io.cdr import POSE_STAMPED_TYPENAME, decode_pose_stamped
from companion.io.mocap import (
    Handoff,
    MocapIngest,
    MocapIngestConfig,
    realtime_minus_monotonic_s,
)
from companion.io.zenoh_session import free_tcp_port, open_session, peer_config, tcp_endpoint
from companion.types import MocapSample, VehicleState
from sim.mocap import MocapPublisher, circle_source
from sim.mocap_model import MocapConfig, MocapModel

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

KEY = "mocap/itest/pose"
TS = get_typestore(Stores.ROS2_HUMBLE)


@contextmanager
def running_publisher(port: int, **kwargs: Any) -> Iterator[MocapPublisher]:
    kwargs.setdefault("key", KEY)
    source = kwargs.pop("source", circle_source(0.5, 1.0, 1.0))
    pub = MocapPublisher(peer_config(listen=[tcp_endpoint(port)]), source, **kwargs)
    pub.start()
    try:
        yield pub
    finally:
        pub.stop()


def truth_at(pub: MocapPublisher, t_mono_s: float) -> VehicleState:
    """True state at a receiver-side measurement time (same host: shared clocks)."""
    return circle_source(0.5, 1.0, 1.0)(t_mono_s - pub.t0_monotonic_s)


def rosbags_fields(data: bytes) -> tuple[Any, ...]:
    r: Any = TS.deserialize_cdr(data, POSE_STAMPED_TYPENAME)
    p, o = r.pose.position, r.pose.orientation
    h = r.header
    return (h.stamp.sec, h.stamp.nanosec, h.frame_id, p.x, p.y, p.z, o.x, o.y, o.z, o.w)


def test_publisher_streams_120hz_posestamped_matching_truth_and_rosbags() -> None:
    port = free_tcp_port()
    sigma_p, sigma_att = 0.001, math.radians(0.3)
    model = MocapModel(MocapConfig(position_noise_m=sigma_p, attitude_noise_deg=0.3), seed=7)
    received: list[tuple[float, bytes]] = []
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        t = time.monotonic()
        with lock:
            received.append((t, s.payload.to_bytes()))

    with (
        running_publisher(port, model=model) as pub,
        open_session(peer_config(connect=[tcp_endpoint(port)])) as session,
    ):
        sub = session.declare_subscriber(KEY, on_sample)
        time.sleep(0.5)
        with lock:
            received.clear()
        time.sleep(3.0)
        sub.undeclare()  # type: ignore[no-untyped-call]
        with lock:
            got = list(received)
        rt_minus_mono = realtime_minus_monotonic_s()

    rate_hz = (len(got) - 1) / (got[-1][0] - got[0][0])
    print(f"\nmocap rate over {got[-1][0] - got[0][0]:.2f} s: {rate_hz:.2f} Hz, {len(got)} samples")
    assert 108.0 <= rate_hz <= 132.0

    pos_err, ang_err = [], []
    for _, data in got:
        msg = decode_pose_stamped(data)
        ours = (msg.stamp_sec, msg.stamp_nanosec, msg.frame_id, *msg.position_m)
        assert rosbags_fields(data) == (*ours, *msg.orientation_xyzw)  # independent decoder
        assert msg.frame_id == "world"
        truth = truth_at(pub, msg.stamp_s - rt_minus_mono)
        pos_err.append(np.asarray(msg.position_m) - truth.p_enu_m)
        q = frames.quat_xyzw_to_wxyz(np.asarray(msg.orientation_xyzw))
        ang_err.append(frames.rotation_angle_between(frames.quat_to_matrix(q), truth.R_enu_flu))
    e = np.asarray(pos_err)
    rms_axis = np.sqrt(np.mean(e**2, axis=0))
    print(f"position error rms per axis (mm): {np.round(rms_axis * 1e3, 3)}")
    assert np.all(np.abs(e) < 5.0 * sigma_p)
    assert np.all((0.8 * sigma_p < rms_axis) & (rms_axis < 1.2 * sigma_p))
    # angle of a 3-axis Gaussian rotation vector: rms = sqrt(3) sigma
    ang_rms = float(np.sqrt(np.mean(np.square(ang_err))))
    assert 0.8 * math.sqrt(3) * sigma_att < ang_rms < 1.2 * math.sqrt(3) * sigma_att
    assert max(ang_err) < 6.0 * sigma_att
    # the model measures on an exact 120 Hz grid and delivers 8 ms later (+ <= 1 tick)
    stamps = np.array([decode_pose_stamped(d).stamp_s for _, d in got])
    assert np.allclose(np.diff(stamps), 1.0 / 120.0, atol=2e-5)
    latency_ms = np.array(
        [t - (st - rt_minus_mono) for (t, _), st in zip(got, stamps, strict=True)]
    )
    print(f"measurement -> arrival latency p50 {np.median(latency_ms) * 1e3:.2f} ms (model: 8 ms)")
    assert 0.008 < np.median(latency_ms) < 0.008 + 1.0 / pub.tick_hz + 0.003


async def collect(
    ingest_session: zenoh.Session,
    duration_s: float,
    config: MocapIngestConfig,
    during: Callable[[], None] | None = None,
    at_s: float = 0.0,
) -> tuple[list[tuple[float, MocapSample]], MocapIngest]:
    """Run an ingest for ``duration_s``; return (delivery time, sample) pairs."""
    got: list[tuple[float, MocapSample]] = []
    ingest = MocapIngest(
        ingest_session, config, on_sample=lambda s: got.append((time.monotonic(), s))
    )
    async with ingest:
        await ingest.wait_for_sample(3.0)
        got.clear()
        t0 = time.monotonic()
        if during is not None:
            await asyncio.sleep(at_s)
            during()
        await asyncio.sleep(duration_s - (time.monotonic() - t0))
    return got, ingest


@pytest.mark.parametrize("handoff", [Handoff.CALLBACK, Handoff.RING])
def test_ingest_latency_from_a_publisher_process(handoff: Handoff) -> None:
    """``python -m sim.mocap`` in its own process -> this process's ingest and loop.

    Prints publish -> loop latency and this process's CPU (ingest only) for each handoff.
    """
    port = free_tcp_port()
    window_s = 2.0

    async def main(session: zenoh.Session) -> tuple[list[tuple[float, MocapSample]], float]:
        got: list[tuple[float, MocapSample]] = []
        cfg = MocapIngestConfig(key=KEY, handoff=handoff)
        ingest = MocapIngest(session, cfg, on_sample=lambda s: got.append((time.monotonic(), s)))
        async with ingest:
            proc = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "sim.mocap", "--connect", tcp_endpoint(port),
                "--key", KEY, "--circle", "0.5", "--duration", "30",
                stdout=asyncio.subprocess.DEVNULL,
            )  # fmt: skip
            try:
                await ingest.wait_for_sample(15.0)
                await asyncio.sleep(0.3)
                got.clear()
                c0, t0 = time.process_time(), time.monotonic()
                await asyncio.sleep(window_s)
                cpu = (time.process_time() - c0) / (time.monotonic() - t0)
            finally:
                if proc.returncode is None:
                    proc.terminate()  # SIGTERM: the CLI stops cleanly and exits 0
                rc = await asyncio.wait_for(proc.wait(), 10.0)
        assert rc == 0
        return got, cpu

    with open_session(peer_config(listen=[tcp_endpoint(port)])) as session:
        got, cpu = asyncio.run(main(session))
    lat_ms = np.array([t - s.t_s for t, s in got]) * 1e3
    print(
        f"\n{handoff.value}: {len(got)} samples in {window_s} s, publish->loop latency p50 "
        f"{np.percentile(lat_ms, 50):.3f} ms, p99 {np.percentile(lat_ms, 99):.3f} ms, "
        f"max {lat_ms.max():.3f} ms; ingest process CPU {cpu * 100:.1f} % of one core"
    )
    assert len(got) >= 0.9 * window_s * 120
    assert np.all(lat_ms > 0.0)
    assert np.percentile(lat_ms, 50) < 10.0
    assert np.percentile(lat_ms, 99) < 50.0


def test_ingest_run_in_a_task_group_undeclares_when_cancelled() -> None:
    port = free_tcp_port()

    async def main(session: zenoh.Session) -> tuple[int, int]:
        ingest = MocapIngest(session, MocapIngestConfig(key=KEY))
        with pytest.raises(ExceptionGroup):
            async with asyncio.TaskGroup() as tg:
                tg.create_task(ingest.run())
                await asyncio.sleep(0.3)
                raise RuntimeError("stop the group")  # cancels ingest.run()
        n = ingest.stats().received
        await asyncio.sleep(0.3)
        return n, ingest.stats().received

    with (
        running_publisher(port),
        open_session(peer_config(connect=[tcp_endpoint(port)])) as session,
    ):
        n_at_cancel, n_later = asyncio.run(main(session))
    assert n_at_cancel > 10
    assert n_later == n_at_cancel  # no callbacks after run() returned


#: Run in a separate process: connects to the ingest, sends every kind of bad payload, a
#: flood of garbage and of valid samples, then 20 valid samples at 200 Hz, and prints counts.
SENDER = r"""
import math, sys, time
import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore
from companion.io.cdr import PoseStampedMsg, encode_pose_stamped, stamp_from_seconds
from companion.io.mocap import realtime_minus_monotonic_s
from companion.io.zenoh_session import peer_config

endpoint, key = sys.argv[1], sys.argv[2]
ts = get_typestore(Stores.ROS2_HUMBLE)
T = ts.types

def pose(t_mono, p=(0.1, 0.2, 1.0), q=(0.0, 0.0, 0.0, 1.0), offset=None):
    off = realtime_minus_monotonic_s() if offset is None else offset
    sec, ns = stamp_from_seconds(t_mono + off)
    return encode_pose_stamped(PoseStampedMsg(sec, ns, "world", p, q))

string_msg = bytes(ts.serialize_cdr(T["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
twist = T["geometry_msgs/msg/Twist"](
    linear=T["geometry_msgs/msg/Vector3"](x=1.0, y=2.0, z=3.0),
    angular=T["geometry_msgs/msg/Vector3"](x=4.0, y=5.0, z=6.0),
)
twist_msg = bytes(ts.serialize_cdr(twist, "geometry_msgs/msg/Twist"))
huge = b"\x00\x01\x00\x00" + b"\x00" * (10 * 1024 * 1024)
rng = np.random.default_rng(3)
session = zenoh.open(peer_config(connect=[endpoint]))
try:
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    t_end = time.monotonic() + 10.0
    while not pub.matching_status and time.monotonic() < t_end:
        time.sleep(0.01)
    time.sleep(0.2)
    for i in range(20):
        pub.put(pose(time.monotonic())[: 10 + i])
        pub.put(string_msg)
        pub.put(twist_msg)
        pub.put(pose(time.monotonic(), p=(math.nan, 0.0, 0.0)))
        pub.put(pose(time.monotonic(), q=(0.0, 0.0, 0.0, 1.01)))
    for _ in range(3):
        pub.put(huge)
    for _ in range(3000):
        pub.put(rng.bytes(int(rng.integers(0, 200))))
    t_base, offset = time.monotonic(), realtime_minus_monotonic_s()
    for i in range(2000):
        pub.put(pose(t_base + i * 1e-6, offset=offset))
    for _ in range(20):
        time.sleep(0.005)
        pub.put(pose(time.monotonic()))
    time.sleep(0.5)
    pub.undeclare()
finally:
    session.close()
print("sent", flush=True)
"""
N_BAD = {"truncated": 20, "string": 20, "twist": 20, "nan": 20, "quat": 20, "huge": 3}
N_GARBAGE, N_VALID_FLOOD, N_VALID_LAST = 3000, 2000, 20


def test_ingest_rejects_malformed_payloads_while_the_loop_keeps_ticking() -> None:
    port = free_tcp_port()
    total = sum(N_BAD.values()) + N_GARBAGE + N_VALID_FLOOD + N_VALID_LAST

    delivered: list[MocapSample] = []

    async def main(session: zenoh.Session) -> tuple[float, MocapIngest, float]:
        ingest = MocapIngest(session, MocapIngestConfig(key=KEY), on_sample=delivered.append)
        gaps: list[float] = []
        stop = asyncio.Event()

        async def ticker() -> None:  # 100 Hz on absolute deadlines
            period, next_t, last = 0.01, time.monotonic(), time.monotonic()
            while not stop.is_set():
                next_t += period
                await asyncio.sleep(max(0.0, next_t - time.monotonic()))
                now = time.monotonic()
                gaps.append(now - last)
                last = now

        async with ingest:
            tick = asyncio.create_task(ticker())
            sender = await asyncio.create_subprocess_exec(
                sys.executable, "-c", SENDER, tcp_endpoint(port), KEY,
                stdout=asyncio.subprocess.PIPE,
            )  # fmt: skip
            try:
                out, _ = await asyncio.wait_for(sender.communicate(), 60.0)
            finally:
                if sender.returncode is None:
                    sender.kill()
                    await sender.wait()
            assert out.strip() == b"sent"
            for _ in range(100):  # let the Zenoh thread finish what it has received
                if ingest.stats().received >= total:
                    break
                await asyncio.sleep(0.05)
            stop.set()
            await tick
        return max(gaps), ingest, time.monotonic()

    with open_session(peer_config(listen=[tcp_endpoint(port)])) as session:
        max_gap_s, ingest, t_end = asyncio.run(main(session))
    st = ingest.stats()
    print(
        f"\nmax loop tick gap {max_gap_s * 1e3:.1f} ms; rejected {st.rejected}; "
        f"delivered {st.delivered}, dropped in handoff {st.queue_dropped}"
    )
    n_good = N_VALID_FLOOD + N_VALID_LAST
    assert st.received == total
    assert st.accepted == n_good
    assert st.delivered + st.queue_dropped == n_good  # the bounded handoff drops the oldest
    assert st.rejected["too_large"] == N_BAD["huge"]
    assert st.rejected["non_finite"] == N_BAD["nan"]
    assert st.rejected["quat_norm"] == N_BAD["quat"]
    assert st.rejected["truncated"] >= N_BAD["truncated"] + N_BAD["string"]
    assert st.rejected_total == total - n_good
    assert delivered and t_end - delivered[-1].t_s < 2.0  # the last ones
    assert max_gap_s < 0.1


# --- fault hooks ---------------------------------------------------------------------------


def run_with_fault(
    fault: Callable[[MocapPublisher], None],
    *,
    duration_s: float = 1.5,
    at_s: float = 0.5,
    config: MocapIngestConfig | None = None,
) -> tuple[MocapPublisher, list[tuple[float, MocapSample]], MocapIngest]:
    port = free_tcp_port()
    with (
        running_publisher(port) as pub,
        open_session(peer_config(connect=[tcp_endpoint(port)])) as session,
    ):
        got, ingest = asyncio.run(
            collect(
                session,
                duration_s,
                config or MocapIngestConfig(key=KEY),
                during=lambda: fault(pub),
                at_s=at_s,
            )
        )
    return pub, got, ingest


def position_errors(pub: MocapPublisher, got: list[tuple[float, MocapSample]]) -> np.ndarray:
    return np.array([s.p_enu_m - truth_at(pub, s.t_s).p_enu_m for _, s in got])


def test_fault_gap_stops_samples_for_its_duration() -> None:
    pub, got, _ = run_with_fault(lambda p: p.inject_gap(0.3))
    t = np.array([s.t_s for _, s in got])
    gaps = np.diff(t)
    assert 0.28 < gaps.max() < 0.36
    assert np.sum(gaps > 0.05) == 1
    assert 30 <= pub.stats().dropped_by_gap <= 40


def test_fault_freeze_repeats_one_pose_with_new_stamps() -> None:
    pub, got, _ = run_with_fault(lambda p: p.inject_freeze(0.3))
    p = np.array([s.p_enu_m for _, s in got])
    t = np.array([s.t_s for _, s in got])
    same = np.all(np.diff(p, axis=0) == 0.0, axis=1)
    run = longest = 0
    for flag in same:
        run = run + 1 if flag else 0
        longest = max(longest, run)
    assert longest >= 30  # about 0.3 s x 120 Hz repeats
    assert np.all(np.diff(t) > 0)  # stamps keep advancing
    err = np.linalg.norm(position_errors(pub, got), axis=1)
    assert err.max() > 0.1  # the truth moved on (0.5 m/s) while the pose stood still
    assert err[-20:].max() < 1e-4  # and the stream follows the truth again afterwards


def test_fault_jump_offsets_every_later_sample() -> None:
    pub, got, _ = run_with_fault(lambda p: p.inject_jump((1.0, -0.5, 0.2), yaw_rad=0.5))
    e = position_errors(pub, got)
    jumped = np.linalg.norm(e - [1.0, -0.5, 0.2], axis=1) < 1e-4
    clean = np.linalg.norm(e, axis=1) < 1e-4
    assert np.all(jumped | clean)
    first = int(np.argmax(jumped))
    assert first > 30 and np.all(jumped[first:])  # a step, kept until cleared
    _, s = got[-1]
    d_yaw = frames.wrap_angle(
        frames.yaw_enu_from_R_enu_flu(frames.quat_to_matrix(s.q_enu_flu))
        - frames.yaw_enu_from_R_enu_flu(truth_at(pub, s.t_s).R_enu_flu)
    )
    assert abs(d_yaw - 0.5) < 1e-4


def test_fault_non_finite_values_are_published_and_rejected() -> None:
    pub, got, ingest = run_with_fault(lambda p: p.inject_non_finite(0.2))
    n = pub.stats().non_finite
    assert 20 <= n <= 28
    assert ingest.stats().rejected == {"non_finite": n}
    gaps = np.diff([s.t_s for _, s in got])
    assert 0.18 < gaps.max() < 0.26
    assert all(s.is_finite() for _, s in got)


def test_fault_extra_latency_adds_to_the_measured_latency() -> None:
    pub, got, _ = run_with_fault(lambda p: p.set_extra_latency(0.05), duration_s=1.5, at_s=0.5)
    lat = np.array([t - s.t_s for t, s in got])
    before = lat[: len(lat) // 4]
    after = lat[-len(lat) // 3 :]
    assert np.median(before) < 0.01
    assert 0.045 < np.median(after) < 0.065
    # the stamps still say when the pose was measured: the poses match the truth then
    assert np.abs(position_errors(pub, got)).max() < 1e-4


def test_fault_wrong_frame_publishes_ned_that_only_a_ned_ingest_reads_right() -> None:
    port = free_tcp_port()
    enu_got: list[MocapSample] = []
    ned_got: list[MocapSample] = []

    async def main(session: zenoh.Session) -> None:
        a = MocapIngest(session, MocapIngestConfig(key=KEY), on_sample=enu_got.append)
        b = MocapIngest(
            session, MocapIngestConfig(key=KEY, frame=MocapFrame.NED), on_sample=ned_got.append
        )
        async with a, b:
            await asyncio.sleep(0.6)

    with (
        running_publisher(port) as pub,
        open_session(peer_config(connect=[tcp_endpoint(port)])) as session,
    ):
        pub.set_wrong_frame("ned")
        asyncio.run(main(session))
    assert len(enu_got) > 30 and len(ned_got) > 30
    for s in ned_got:  # read as NED: the truth
        truth = truth_at(pub, s.t_s)
        assert np.allclose(s.p_enu_m, truth.p_enu_m, atol=1e-4)
        R = frames.quat_to_matrix(s.q_enu_flu)
        assert frames.rotation_angle_between(R, truth.R_enu_flu) < 1e-4
    for s in enu_got:  # read as ENU: x/y swapped, below the floor, heading mirrored
        truth = truth_at(pub, s.t_s)
        assert np.allclose(s.p_enu_m, frames.enu_to_ned(truth.p_enu_m), atol=1e-4)
        assert s.p_enu_m[2] == pytest.approx(-1.0, abs=1e-9)  # "below the floor"
        # a level NED/FRD attitude read as ENU/FLU still looks level, but with the
        # heading mirrored: psi_read = pi/2 - psi_true (what the pre-arm check compares)
        yaw_read = frames.yaw_enu_from_R_enu_flu(frames.quat_to_matrix(s.q_enu_flu))
        yaw_true = frames.yaw_enu_from_R_enu_flu(truth.R_enu_flu)
        assert abs(frames.wrap_angle(yaw_read - (math.pi / 2 - yaw_true))) < 1e-4
        assert frames.tilt_angle(frames.quat_to_matrix(s.q_enu_flu)) < 1e-6


def test_publisher_stop_releases_its_session_and_port() -> None:
    port = free_tcp_port()
    for _ in range(2):  # the second start only works if the first released the port
        with running_publisher(port) as pub:
            assert pub.running
        assert not pub.running
    with open_session(peer_config(listen=[tcp_endpoint(port)])):
        pass
