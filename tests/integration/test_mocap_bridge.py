"""``companion mocap`` against a vendor protocol it did not write the client for.

The simulator streams as OptiTrack Motive does (:mod:`sim.natnet`, NatNet 4.0); the bridge,
a process of its own, reads that stream with the ``motioncapture`` package's OptiTrack
client (libmotioncapture's C++ NatNet parser) and publishes on Zenoh; the service's own
ingest (:class:`companion.io.mocap.MocapIngest`) and its source watch take it from there,
and a full stack flies on it. Everything on 127.0.0.1, every port the test's own.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion import frames
from companion.frames import MocapFrame
from companion.io.mocap import MocapIngest, MocapSourceWatch
from companion.io.zenoh_session import free_tcp_port, open_session, peer_config, tcp_endpoint
from companion.mocap_config import MocapIngestConfig
from companion.types import MocapSample
from sim.harness import (
    PY,
    ROOT,
    FlightStack,
    fly_up,
    managed_process,
    wait_for,
)
from sim.mocap import NATNET_BODY_ID, MocapPublisher, circle_source
from sim.natnet import NatNetServer, RigidBodyPose, natnet_bridge_options

pytestmark = [pytest.mark.integration]

RADIUS_M, OMEGA_RAD_S, HEIGHT_M = 1.0, 1.0, 1.5  # 1 m/s along the circle
ENU = ("--frame", "enu")


@contextlib.contextmanager
def bridge(
    tmp: Path, natnet_port: int, zenoh_port: int, bodies: list[str], *extra: str
) -> Iterator[subprocess.Popen[bytes]]:
    """``companion mocap --system optitrack`` on the test's NatNet port, listening for
    Zenoh on ``zenoh_port``; its output in ``tmp/mocap.log``."""
    options = natnet_bridge_options(
        natnet_port, bodies, tcp_endpoint(zenoh_port), "--stale-after-s", "0.3",
        "--status-period-s", "0.1", "--connect-timeout-s", "10", *extra,
    )  # fmt: skip
    with managed_process([PY, "-m", "companion", "mocap", *options], tmp / "mocap.log") as proc:
        yield proc


def _log(tmp: Path) -> str:
    return (tmp / "mocap.log").read_text(errors="replace")


def test_motive_stream_through_the_bridge_reaches_the_service_ingest(tmp_path: Path) -> None:
    """Simulator (y-up, as Motive) -> NatNet -> motioncapture -> bridge -> Zenoh -> the
    service's ingest: the poses are the simulator's, in ENU/FLU, stamped close to their
    measurement; NaN poses are stopped at the bridge; a stopped stream is reported."""
    natnet = NatNetServer([(NATNET_BODY_ID, "quad")], command_port=0)
    source = circle_source(RADIUS_M, OMEGA_RAD_S, HEIGHT_M)
    pub = MocapPublisher(None, source, natnet=natnet, rate_hz=120.0, frame=MocapFrame.YUP)
    zport = free_tcp_port()
    got: list[MocapSample] = []
    lock = threading.Lock()

    def on_sample(s: MocapSample) -> None:
        with lock:
            got.append(s)

    async def scenario(session: Any) -> dict[str, Any]:
        cfg = MocapIngestConfig(key="mocap/itest/pose")
        ingest = MocapIngest(session, cfg, on_sample=on_sample)
        watch = MocapSourceWatch(session, "itest")
        try:
            async with ingest:
                await ingest.wait_for_sample(20.0)
                await asyncio.sleep(1.5)
                streaming = watch.snapshot(time.monotonic())
                n_before = ingest.stats().accepted
                pub.inject_non_finite(0.3)
                await asyncio.sleep(0.8)
                after_nan = ingest.stats()
                pub.inject_gap(1.5)
                await asyncio.sleep(0.9)  # > stale_after_s + a status period
                stalled = watch.snapshot(time.monotonic())
                await asyncio.sleep(1.5)
                resumed = watch.snapshot(time.monotonic())
                return {
                    "streaming": streaming,
                    "n_before": n_before,
                    "after_nan": after_nan,
                    "stalled": stalled,
                    "resumed": resumed,
                    "final": ingest.stats(),
                }
        finally:
            watch.close()

    pub.start()
    try:
        with (
            bridge(tmp_path, natnet.command_port, zport, ["quad=itest"]),
            open_session(peer_config(connect=[tcp_endpoint(zport)])) as session,
        ):
            r = asyncio.run(scenario(session))
    finally:
        pub.stop()
    log = _log(tmp_path)
    assert natnet.frames_sent > 400, log
    # the poses: the simulator's circle in ENU/FLU, at the stamp's time
    with lock:
        samples = list(got)
    assert len(samples) > 300, (len(samples), log)
    t0 = pub.t0_monotonic_s
    p_err, yaw_err = [], []
    for s in samples:
        truth = source(s.t_s - t0)
        p_err.append(float(np.linalg.norm(s.p_enu_m - truth.p_enu_m)))
        R = frames.quat_to_matrix(s.q_enu_flu)
        d = frames.euler_zyx_from_R(R.T @ truth.R_enu_flu)
        yaw_err.append(abs(float(d[2])))
    # stamped at receipt: the error is the speed (1 m/s) times the bridge's delay (~0.5 ms)
    assert float(np.median(p_err)) < 0.003, (np.percentile(p_err, [50, 99]), log)
    assert float(np.median(yaw_err)) < math.radians(0.5), np.percentile(yaw_err, [50, 99])
    assert all(abs(s.p_enu_m[2] - HEIGHT_M) < 0.01 for s in samples)  # y-up's y became z
    # the NaN window stopped at the bridge: the ingest rejected nothing, lost ~36 samples
    nan = r["after_nan"]
    assert nan.rejected_total == 0, nan.rejected
    assert r["streaming"]["state"] == "streaming", r["streaming"]
    assert r["streaming"]["system"] == "optitrack" and r["streaming"]["fps"] > 0
    body = r["stalled"]["bodies"]["quad"]
    assert body["rejected"].get("non_finite", 0) >= 20, body
    assert r["stalled"]["state"] == "stalled", r["stalled"]
    assert r["stalled"]["last_frame_age_s"] > 0.3
    assert r["resumed"]["state"] == "streaming", r["resumed"]
    assert r["final"].accepted > r["n_before"]


def test_a_body_the_system_loses_is_not_published_and_is_reported(tmp_path: Path) -> None:
    """Two bodies for two vehicles; while Motive cannot track one (its tracked flag clear),
    nothing is published for it (never a stale repeat) and its vehicle's source record says
    so, while the other body goes on."""
    natnet = NatNetServer([(1, "quad_a"), (2, "quad_b")], command_port=0).start()
    zport = free_tcp_port()
    stop = threading.Event()
    lost = threading.Event()

    def stream() -> None:
        k = 0
        while not stop.is_set():
            k += 1
            a = RigidBodyPose(1, (0.0, 1.0, -float(k) * 1e-4), (1.0, 0.0, 0.0, 0.0))
            b = RigidBodyPose(2, (2.0, 1.0, 0.0), (1.0, 0.0, 0.0, 0.0), tracked=not lost.is_set())
            natnet.send_frame([a, b], time.monotonic())
            time.sleep(1.0 / 120.0)

    arrivals: dict[str, list[float]] = {"a": [], "b": []}
    records: list[dict[str, Any]] = []
    lock = threading.Lock()

    def on(name: str) -> Any:
        def cb(s: Any) -> None:
            with lock:
                arrivals[name].append(time.monotonic())

        return cb

    def on_record(s: Any) -> None:
        with lock:
            records.append(json.loads(s.payload.to_bytes()))

    sender = threading.Thread(target=stream, daemon=True)
    sender.start()
    try:
        with (
            bridge(tmp_path, natnet.command_port, zport, ["quad_a=va", "quad_b=vb"], *ENU),
            open_session(peer_config(connect=[tcp_endpoint(zport)])) as session,
        ):
            subs = [
                session.declare_subscriber("mocap/va/pose", on("a")),
                session.declare_subscriber("mocap/vb/pose", on("b")),
                session.declare_subscriber("mocap/vb/source", on_record),
            ]
            assert wait_for(lambda: len(arrivals["b"]) > 60, 20.0), _log(tmp_path)
            lost.set()
            t_lost = time.monotonic()
            time.sleep(1.0)
            with lock:
                b_during = [t for t in arrivals["b"] if t > t_lost + 0.1]
                a_during = [t for t in arrivals["a"] if t > t_lost + 0.1]
                rec_lost = records[-1]
            lost.clear()
            t_back = time.monotonic()
            assert wait_for(lambda: any(t > t_back for t in arrivals["b"]), 5.0)
            for sub in subs:
                sub.undeclare()
    finally:
        stop.set()
        sender.join(2.0)
        natnet.stop()
    assert b_during == [], f"{len(b_during)} poses of an untracked body were published"
    assert len(a_during) > 60, len(a_during)  # the other body went on at ~120 Hz
    body = rec_lost["bodies"]["quad_b"]
    assert rec_lost["state"] == "streaming", rec_lost  # the system itself is fine
    assert body["tracked"] is False and body["lost_s"] > 0.3, body
    assert body["missing"] > 60, body


@pytest.mark.parametrize("system", ["optitrack", "vicon", "qualisys", "vrpn"])
def test_a_system_that_does_not_answer_is_named_and_exit_69(system: str, tmp_path: Path) -> None:
    """libmotioncapture's own connect would block forever: the bridge checks first."""
    port = free_tcp_port()  # nothing listens there (TCP or UDP)
    t0 = time.monotonic()
    args = [PY, "-m", "companion", "mocap", "--system", system, "--port", str(port)]
    args += ["--body", "quad", "--connect-timeout-s", "1"]
    done = subprocess.run(
        args,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 69, (done.returncode, done.stdout, done.stderr)
    assert f"127.0.0.1:{port}" in done.stderr, done.stderr
    hint = {"optitrack": "Motive", "vicon": "DataStream", "qualisys": "QTM", "vrpn": "VRPN"}
    assert hint[system] in done.stderr, done.stderr
    assert time.monotonic() - t0 < 30.0


def test_mock_system_publishes_its_bodies_in_the_asked_form(tmp_path: Path) -> None:
    """The mock backend (libmotioncapture's own) through the rmw_zenoh form: the pose on
    rmw_zenoh's key with its attachment, its z-up pose unchanged."""
    zport = free_tcp_port()
    got: list[tuple[bytes, bytes | None]] = []
    args = [
        PY, "-m", "companion", "mocap", "--system", "mock",
        "--mock-bodies", "cf1(1,2,3,1,0,0,0);other(0,0,0,1,0,0,0)", "--body", "cf1=quad9",
        "--format", "rmw_zenoh", "--domain-id", "3", "--listen", tcp_endpoint(zport),
    ]  # fmt: skip
    from companion.io.cdr import decode_pose_stamped
    from companion.io.rmw_zenoh import POSE_STAMPED, POSE_STAMPED_TYPE_HASH, dds_type_name

    key = f"3/vrpn_mocap/cf1/pose/{dds_type_name(POSE_STAMPED)}/{POSE_STAMPED_TYPE_HASH}"
    with (
        managed_process(args, tmp_path / "mocap.log"),
        open_session(peer_config(connect=[tcp_endpoint(zport)])) as session,
    ):
        sub = session.declare_subscriber(
            key,
            lambda s: got.append(
                (s.payload.to_bytes(), None if s.attachment is None else s.attachment.to_bytes())
            ),
        )
        assert wait_for(lambda: len(got) > 20, 20.0), _log(tmp_path)
        sub.undeclare()
    msg = decode_pose_stamped(got[-1][0])
    assert msg.position_m == (1.0, 2.0, 3.0)
    assert got[-1][1] is not None and len(got[-1][1]) == 33  # rmw_zenoh's attachment
    assert abs(time.time() - (msg.stamp_sec + msg.stamp_nanosec * 1e-9)) < 5.0


@pytest.mark.timeout(240)
def test_the_stack_flies_on_motive_through_the_bridge(stack: FlightStack) -> None:
    """``python -m sim run --mocap-format natnet`` -> ``companion mocap`` -> Zenoh -> the
    service: ready, take-off, hover on the estimate, land; its status names the source."""
    f = stack.make(natnet_bridge=True, frame="yup", namespace="nnq")
    fly_up(f)
    time.sleep(3.0)
    st = f.client.status()
    assert st is not None, f.log_tail()
    src = st["mocap_source"]
    assert src is not None and src["system"] == "optitrack", src
    assert src["state"] == "streaming" and src["age_s"] < 2.0, src
    assert src["bodies"]["quad"]["tracked"] is True, src
    truth = np.array(f.sim.status()["p_enu_m"])
    est = np.array(st["pose"]["p_enu_m"])
    assert np.linalg.norm(est - truth) < 0.05, (est, truth)
    assert abs(truth[2] - 1.0) < 0.15, truth
    assert st["mocap"]["source"]["state"] == "streaming", st["mocap"]
    assert st["mocap_ingest"]["rejected"] == {}, st["mocap_ingest"]
    r = f.client.cmd("land")
    assert r["accepted"], r
    assert f.client.wait_state(("waiting", "ready"), 25.0) in ("waiting", "ready"), f.log_tail()


def test_the_bridge_through_the_fleets_secured_router(tmp_path: Path) -> None:
    """The bridge as the fleet's ``mocap`` user, a client of the shipped secured router
    (router-secured.json5, its ACL): vehicle quad1 receives its pose and its source record;
    quad2's credentials see neither (the per-vehicle ACL)."""
    from tests.integration.fleet_rig import client_session, fleet_files, router_process

    files = fleet_files(tmp_path / "fleet")
    with router_process(files.router, tmp_path / "router.log") as (router, _):
        args = [
            PY, "-m", "companion", "mocap", "--system", "mock",
            "--mock-bodies", "quad1(0.5,0,1,1,0,0,0)", "--body", "quad1",
            "--mode", "client", "--connect", router,
            "--zenoh-config", str(files.client("mocap")), "--status-period-s", "0.1",
        ]  # fmt: skip
        got: dict[str, list[str]] = {"quad1": [], "quad2": []}
        lock = threading.Lock()

        def on(user: str) -> Any:
            def cb(s: Any) -> None:
                with lock:
                    got[user].append(str(s.key_expr))

            return cb

        with (
            contextlib.closing(client_session(router, "quad1", files.passwords["quad1"])) as q1,
            contextlib.closing(client_session(router, "quad2", files.passwords["quad2"])) as q2,
        ):
            subs = [
                q.declare_subscriber(k, on(u))
                for q, u in ((q1, "quad1"), (q2, "quad2"))
                for k in ("mocap/quad1/pose", "mocap/quad1/source")
            ]
            with managed_process(args, tmp_path / "mocap.log"):
                ok = wait_for(
                    lambda: {"mocap/quad1/pose", "mocap/quad1/source"} <= set(got["quad1"]), 20.0
                )
                time.sleep(0.5)
            for sub in subs:
                sub.undeclare()
    assert ok, (got["quad1"][-3:], _log(tmp_path))
    assert got["quad2"] == [], got["quad2"][:3]
