"""ROS 2 with no bridge: mocap in rmw_zenoh's layout through real Zenoh into the real
ingest, and a full-stack flight with the simulator publishing the way an rmw_zenoh driver
does and the service publishing its odometry the same way.

The first test builds every byte without the project's own encoders: the PoseStamped CDR by
``rosbags``, the attachment by Zenoh's serializer (``zenoh.ext``, the format
``rmw_zenoh_cpp``'s ``AttachmentData`` writes), the key and the liveliness token as
``ros2/rmw_zenoh``'s ``docs/design.md`` spells them.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
import zenoh.ext as ze
from rosbags.typesys import Stores, get_typestore

from companion.io.mocap import MocapIngest, realtime_minus_monotonic_s
from companion.io.zenoh_session import free_tcp_port, open_session, peer_config, tcp_endpoint
from companion.mocap_config import MocapFormat, MocapIngestConfig
from sim.harness import (
    TEST_MOCAP_LATENCY_S,
    TEST_PARAMS,
    UNIT_FIFO_PRIORITY,
    Client,
    Ports,
    client,
    service_process,
    sim_process,
    wait_for,
    write_service_config,
)

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

TS = get_typestore(Stores.LATEST)
T = TS.types
POSE = "geometry_msgs::msg::dds_::PoseStamped_"
POSE_HASH = "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
ODOM = "nav_msgs::msg::dds_::Odometry_"
ODOM_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
TOPIC = "/vrpn_mocap/itest/pose"
GID = bytes(range(100, 116))


def rosbags_pose(p: tuple[float, float, float], t_s: float) -> bytes:
    sec, frac = divmod(t_s, 1.0)
    msg = T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=int(frac * 1e9)),
            frame_id="world",
        ),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    return bytes(TS.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


def attachment(seq: int) -> bytes:
    return bytes(ze.z_serialize((ze.Int64(seq), ze.Int64(time.time_ns()), GID)).to_bytes())


def test_rosbags_cdr_in_rmw_zenohs_layout_feeds_the_real_ingest() -> None:
    port = free_tcp_port()
    data_key = f"0/vrpn_mocap/itest/pose/{POSE}/{POSE_HASH}"
    token_key = (
        "@ros2_lv/0/1234abcd/0/10/MP/%/%vrpn_mocap/client_node/%vrpn_mocap%itest%pose/"
        f"{POSE}/{POSE_HASH}/2::,5:,:,:,,"
    )

    async def scenario(driver: zenoh.Session, service: zenoh.Session) -> dict[str, Any]:
        exact = MocapIngest(
            service,
            MocapIngestConfig(format=MocapFormat.RMW_ZENOH, topic=TOPIC),
            ros_namespace="/itest",
        )
        wild = MocapIngest(
            service, MocapIngestConfig(format=MocapFormat.RMW_ZENOH, topic=TOPIC, type_hash="*")
        )
        async with exact, wild:
            assert exact.key == data_key
            token = driver.liveliness().declare_token(token_key)
            pub = driver.declare_publisher(data_key)
            other = driver.declare_publisher(f"0/vrpn_mocap/itest/pose/{POSE}/RIHS01_{'0' * 64}")
            await asyncio.sleep(0.5)  # the subscribers' and tokens' declarations propagate
            # the ROS graph sees the ingest: its node and subscription tokens
            graph = [str(r.ok.key_expr) for r in driver.liveliness().get("@ros2_lv/0/**") if r.ok]
            got: list[Any] = []
            positions = [(0.1 * i, 0.0, 1.0) for i in range(8)]
            # seq 1..3, then 6 (4 and 5 lost), 6 again (repeated), 7, 8
            for i, seq in enumerate([1, 2, 3, 6, 6, 7, 8]):
                t = time.time()
                pub.put(rosbags_pose(positions[i], t), attachment=attachment(seq))
                got.append(await exact.wait_for_sample(2.0))
            s0 = exact.stats()
            pub.put(rosbags_pose(positions[7], time.time()))  # no attachment
            pub.put(rosbags_pose(positions[7], time.time()), attachment=attachment(9)[:-1])
            other.put(rosbags_pose((5.0, 5.0, 5.0), time.time()), attachment=attachment(1))
            await asyncio.sleep(0.3)
            token.undeclare()
            await asyncio.sleep(0.3)
            out = {
                "graph": graph,
                "got": got,
                "before": s0,
                "exact": exact.stats(),
                "wild": wild.stats(),
            }
            pub.undeclare()
            other.undeclare()
        return out

    with (
        open_session(peer_config(listen=[tcp_endpoint(port)])) as driver,
        open_session(peer_config(connect=[tcp_endpoint(port)])) as service,
    ):
        r = asyncio.run(scenario(driver, service))
    assert any("/MS/%/%itest/companion_mocap/%vrpn_mocap%itest%pose/" in k for k in r["graph"]), r[
        "graph"
    ]
    assert any(k.endswith("/NN/%/%itest/companion_mocap") for k in r["graph"]), r["graph"]
    zs = [s.p_enu_m[0] for s in r["got"]]
    assert np.allclose(zs, [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]), zs
    before, exact, wild = r["before"], r["exact"], r["wild"]
    assert before.publishers == 1 and before.type_hashes == (POSE_HASH,)
    assert (before.seq_lost, before.seq_repeated) == (2, 1)
    assert before.accepted == 7 and before.rejected_total == 0
    # the sample without an attachment and the truncated one are rejected, by reason
    assert exact.rejected == {"no_attachment": 1, "attachment": 1}, exact.rejected
    assert exact.accepted == 7  # the other type hash never reached the exact subscription
    assert exact.publishers == 0  # the driver's token is gone
    # the wildcard subscription also took the other hash's sample (its own publisher GID
    # is the same: sequence 1 after 8 counts as a repeat)
    assert wild.accepted == 8 and wild.seq_repeated == 2, wild
    assert wild.key.endswith(f"/{POSE}/*")


# --- the full stack -------------------------------------------------------------------------


SIM_ARGS = ["--mocap-format", "rmw_zenoh", "--mocap-topic", "/vrpn_mocap/rmwq/pose"]
SIM_ARGS += ["--ros-domain-id", "7"]


@contextlib.contextmanager
def rmw_stack(tmp: Path) -> Iterator[tuple[Ports, Any, Client, Path]]:
    """The simulator publishing mocap as an rmw_zenoh driver, the service ingesting it and
    publishing its odometry the rmw_zenoh way, and a ground client."""
    ports = Ports()
    config = write_service_config(
        tmp / "companion.toml",
        {
            "vehicle": {"namespace": "rmwq"},
            "mavlink": {"url": f"udpin://0.0.0.0:{ports.mav}", "connect_timeout_s": 20.0},
            "mocap": {"format": "rmw_zenoh", "topic": "/vrpn_mocap/rmwq/pose", "domain_id": 7},
            "ros2": {"publish_odometry": True, "domain_id": 7, "rate_hz": 50.0},
            "zenoh": {
                "listen": [ports.service_endpoint()],
                "connect": [tcp_endpoint(ports.zenoh_sim)],
            },
            "mission": {"prestream_s": 1.1},
            "log": {"dir": ""},
        },
    )
    with contextlib.ExitStack() as stack:
        sim = stack.enter_context(
            sim_process(
                ports,
                params=TEST_PARAMS,
                mocap_latency_s=TEST_MOCAP_LATENCY_S,
                log=tmp / "sim.log",
                args=SIM_ARGS,
            )
        )
        stack.enter_context(
            service_process(config, tmp / "service.log", fifo_priority=UNIT_FIFO_PRIORITY)
        )
        c = stack.enter_context(client(ports, "rmwq"))
        yield ports, sim, c, tmp


def test_the_stack_flies_on_rmw_zenoh_mocap_and_ros_sees_its_odometry(tmp_path: Path) -> None:
    odom_key = f"7/rmwq/odom/{ODOM}/{ODOM_HASH}"
    with rmw_stack(tmp_path) as (_ports, sim, c, tmp):

        def log_tail() -> str:
            return "\n".join((tmp / "service.log").read_text().splitlines()[-30:])

        odometry: list[tuple[float, bytes, bytes | None]] = []
        lock = threading.Lock()

        def on_odom(s: zenoh.Sample) -> None:
            att = None if s.attachment is None else s.attachment.to_bytes()
            with lock:
                odometry.append((time.monotonic(), s.payload.to_bytes(), att))

        sub = c.session.declare_subscriber(odom_key, on_odom)
        try:
            assert c.wait_state("ready", 40.0) == "ready", log_tail()
            sim_log = (tmp / "sim.log").read_text()
            assert f"mocap (rmw_zenoh) on Zenoh key 7/vrpn_mocap/rmwq/pose/{POSE}/" in sim_log
            st = c.status()
            assert st is not None
            mi = st["mocap_ingest"]
            assert mi["key"].startswith(f"7/vrpn_mocap/rmwq/pose/{POSE}/"), mi
            assert mi["ros_publishers"] == 1, mi  # the simulator's MP token
            r = c.takeoff(1.0)
            assert r is not None and r["accepted"], (r, log_tail())
            assert c.wait_state("flying", 20.0) == "flying", log_tail()
            time.sleep(2.0)
            truth = np.array(sim.status()["p_enu_m"])
            with lock:
                last = odometry[-1]
                n_air = len(odometry)
            msg: Any = TS.deserialize_cdr(last[1], "nav_msgs/msg/Odometry")
            p = msg.pose.pose.position
            assert np.linalg.norm(np.array([p.x, p.y, p.z]) - truth) < 0.1, (p, truth)
            assert abs(p.z - 1.0) < 0.15, p
            assert (msg.header.frame_id, msg.child_frame_id) == ("world", "base_link")
            # stamped on ROS time (CLOCK_REALTIME): the estimate's time, just before arrival
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            age_s = last[0] + realtime_minus_monotonic_s() - stamp
            assert -0.01 < age_s < 0.5, age_s
            # every odometry sample carries rmw_zenoh's attachment, numbered upwards from 1
            # (congestion control DROP: a stalled VM may skip a number, rarely)
            atts = [a for _, _, a in odometry[:n_air]]
            assert all(a is not None and len(a) == 33 for a in atts)
            seqs = np.array([int.from_bytes(a[:8], "little") for a in atts if a is not None])
            assert seqs[0] >= 1 and np.all(np.diff(seqs) >= 1), seqs
            assert seqs[-1] - seqs[0] + 1 - len(seqs) <= 0.02 * len(seqs), seqs
            # the ROS graph: the service's odometry publisher token on domain 7
            graph = [
                str(x.ok.key_expr) for x in c.session.liveliness().get("@ros2_lv/7/**") if x.ok
            ]
            assert any(
                f"/MP/%/%rmwq/companion/%rmwq%odom/{ODOM}/{ODOM_HASH}/" in k for k in graph
            ), graph
            r = c.cmd("land")
            assert r["accepted"], r
            assert c.wait_state(("waiting", "ready"), 25.0) in ("waiting", "ready"), log_tail()
            st = wait_for(lambda: (x := sim.status())["landed"] and x, 3.0) or sim.status()
            assert not st["armed"] and st["landed"], st
            end = c.status()
            assert end is not None
            mi = end["mocap_ingest"]
            # the simulator publishes reliably (congestion control BLOCK): no gap, no repeat
            assert (mi["seq_lost"], mi["seq_repeated"]) == (0, 0), mi
            assert mi["accepted"] > 1000 and mi["rejected"] == {}, mi
        finally:
            sub.undeclare()
