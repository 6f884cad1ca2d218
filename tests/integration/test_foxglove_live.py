"""``companion foxglove`` live, and the Foxglove channels of a real service's flight log.

A real stack (simulator, service, ground client) flies; a second vehicle ``quad2`` is a real
Zenoh publisher replaying this flight's own telemetry, 1.5 m east. ``companion foxglove
--ns itest,quad2`` serves both; a plain WebSocket client (the ``websockets`` package) speaks
the Foxglove WebSocket protocol (foxglove/ws-protocol ``docs/spec.md``: ``serverInfo``,
``advertise``, ``subscribe``, binary message data with opcode 1, under the SDK's
subprotocol ``foxglove.sdk.v1``), sees every vehicle's channels and decodes their messages
during the flight. Then the service's flight log is read with an MCAP reader: the
well-known schemas are there and its transforms show the flight."""

from __future__ import annotations

import contextlib
import json
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader
from websockets.sync.client import connect
from websockets.typing import Subprotocol

from companion.foxglove_live import LIVE_TOPICS
from companion.io.jsonfmt import dumps
from companion.io.zenoh_session import free_tcp_port, peer_config, tcp_endpoint
from sim.harness import PY, FlightStack, fly_up, managed_process, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

#: what the Foxglove app offers; the SDK's server accepts the first
SUBPROTOCOLS = [Subprotocol("foxglove.sdk.v1"), Subprotocol("foxglove.websocket.v1")]
OFFSET_M = np.array([1.5, 0.0, 0.0])  # quad2 beside itest


class FoxgloveClient(threading.Thread):
    """A Foxglove WebSocket client in a thread: subscribes to every advertised channel and
    keeps what arrives, decoded (binary opcode 1: uint32 subscription id, uint64 time)."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.subprotocol: str | None = None
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[int, dict[str, Any]] = {}
        self.messages: dict[str, list[tuple[int, dict[str, Any]]]] = {}
        self.error: BaseException | None = None
        self._subs: dict[int, str] = {}
        self._lock = threading.Lock()
        self._halt = threading.Event()

    def run(self) -> None:
        try:
            with connect(self.url, subprotocols=SUBPROTOCOLS, open_timeout=5) as ws:
                self.subprotocol = ws.subprotocol
                while not self._halt.is_set():
                    try:
                        frame = ws.recv(timeout=0.1)
                    except TimeoutError:
                        continue
                    if isinstance(frame, str):
                        self._on_text(ws, json.loads(frame))
                    elif frame[0] == 1:
                        sub_id, t_ns = struct.unpack_from("<IQ", frame, 1)
                        with self._lock:
                            topic = self._subs[sub_id]
                            self.messages.setdefault(topic, []).append(
                                (t_ns, json.loads(frame[13:]))
                            )
        except BaseException as exc:
            self.error = exc

    def _on_text(self, ws: Any, msg: dict[str, Any]) -> None:
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "advertise":
            subs = []
            with self._lock:
                for ch in msg["channels"]:
                    self.channels[ch["id"]] = ch
                    sub_id = len(self._subs)
                    self._subs[sub_id] = ch["topic"]
                    subs.append({"id": sub_id, "channelId": ch["id"]})
            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def topic(self, name: str) -> list[tuple[int, dict[str, Any]]]:
        with self._lock:
            return list(self.messages.get(name, []))

    def stop(self) -> None:
        self._halt.set()
        self.join(5.0)


@contextlib.contextmanager
def replayer(source: Any, port: int) -> Iterator[dict[str, int]]:
    """A second vehicle: a Zenoh peer listening on ``port`` that publishes, at 20 Hz, the
    latest telemetry ``source`` (the flight's own ground client) received, as
    ``quad2/telemetry``, moved by :data:`OFFSET_M`."""
    session = zenoh.open(peer_config(listen=[tcp_endpoint(port)]))
    pub = session.declare_publisher("quad2/telemetry")
    stop = threading.Event()
    sent = {"n": 0}

    def run() -> None:
        while not stop.wait(0.05):
            msg = source.last()
            if msg is None:
                continue
            msg = json.loads(dumps(msg))
            msg["ns"] = "quad2"
            if msg.get("pose"):
                msg["pose"]["p_enu_m"] = (np.asarray(msg["pose"]["p_enu_m"]) + OFFSET_M).tolist()
            pub.put(dumps(msg))
            sent["n"] += 1

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        yield sent
    finally:
        stop.set()
        th.join(2.0)
        pub.undeclare()
        session.close()


def _xyz(v: dict[str, float]) -> np.ndarray:
    return np.array([v["x"], v["y"], v["z"]])


def test_a_foxglove_client_sees_the_flying_fleet_live_and_the_log_has_the_scene(
    stack: FlightStack, tmp_path: Path
) -> None:
    f = stack.make("paper", "rates")
    ws_port, replay_port = free_tcp_port(), free_tcp_port()
    fox_log = tmp_path / "foxglove.log"
    cmd = [
        PY, "-m", "companion.cli", "foxglove", "--ns", "itest,quad2", "--port", str(ws_port),
        "--connect", f.ports.service_endpoint(), "--connect", tcp_endpoint(replay_port),
    ]  # fmt: skip
    with (
        replayer(f.client, replay_port) as replayed,
        managed_process(cmd, fox_log) as fox,
    ):
        assert wait_for(lambda: "ws://" in fox_log.read_text(), 20.0), fox_log.read_text()
        client = FoxgloveClient(f"ws://127.0.0.1:{ws_port}")
        client.start()
        try:
            assert wait_for(lambda: len(client.channels) >= 14, 10.0), (client.error, fox_log)
            assert client.subprotocol == "foxglove.sdk.v1"
            assert client.server_info is not None and client.server_info["op"] == "serverInfo"
            by_topic = {ch["topic"]: ch for ch in client.channels.values()}
            for ns in ("itest", "quad2"):
                for suffix, name in LIVE_TOPICS.items():
                    ch = by_topic[f"/{ns}/{suffix}"]
                    if not name.startswith("foxglove."):
                        continue
                    assert (ch["schemaName"], ch["encoding"], ch["schemaEncoding"]) == (
                        name, "json", "jsonschema",
                    )  # fmt: skip
                    assert json.loads(ch["schema"])["title"] == name
            fly_up(f)
            c = f.client
            assert c.cmd("goto 0.5 0.3 1.2")["accepted"]
            assert wait_for(lambda: (c.last() or {}).get("task", {}).get("kind") == "goto", 5.0)
            time.sleep(1.5)  # the goto is flown, the scene republished

            # every vehicle in one scene: a transform world -> <ns>/base_link each
            tf = client.topic("/itest/tf")
            assert len(tf) > 40, {t: len(v) for t, v in client.messages.items()}
            last_t, last = tf[-1]
            assert last["parent_frame_id"] == "world"
            assert last["child_frame_id"] == "itest/base_link"
            assert last["timestamp"]["sec"] * 10**9 + last["timestamp"]["nsec"] == last_t
            z = np.array([m["translation"]["z"] for _, m in tf])
            assert z.max() > 0.8, z.max()  # it flew
            q2 = client.topic("/quad2/tf")
            assert replayed["n"] > 20 and len(q2) > 20
            assert q2[-1][1]["child_frame_id"] == "quad2/base_link"
            # quad2 is this flight's telemetry 1.5 m east (the same message, other vehicle)
            assert _xyz(q2[-1][1]["translation"])[0] > 1.0
            # the reference, the goto's path and target, the fence from <ns>/status
            assert client.topic("/itest/pose/reference")
            paths = [m for _, m in client.topic("/itest/scene/path") if m["entities"]]
            goto = [e for m in paths for e in m["entities"] if e["spheres"]]
            target = _xyz(goto[-1]["spheres"][0]["pose"]["position"])
            assert np.allclose(target, [0.5, 0.3, 1.2]), target
            assert goto[-1]["lines"] and goto[-1]["id"] == "itest/path"
            cfg = c.status()["config"]  # type: ignore[index]
            [(_, fence), *_] = client.topic("/itest/scene/fence")[-1:]
            cube = fence["entities"][0]["cubes"][0]
            lo, hi = np.array(cfg["fence_min_enu_m"]), np.array(cfg["fence_max_enu_m"])
            assert np.allclose(_xyz(cube["size"]), hi - lo)
            body = client.topic("/itest/scene/vehicle")[-1][1]["entities"][0]
            assert body["frame_id"] == "itest/base_link" and body["texts"][0]["text"] == "itest"
            telem = client.topic("/quad2/telemetry")
            assert telem and telem[-1][1]["ns"] == "quad2"
        finally:
            client.stop()
        assert client.error is None, client.error
        fox.terminate()
        assert fox.wait(10) == 0, fox_log.read_text()
        assert "itest: " in fox_log.read_text() and "quad2: " in fox_log.read_text()

    # the service's own flight log: Foxglove's schemas, and transforms that show the flight
    f.client.close()
    f.svc.terminate()
    f.svc.wait(15)
    [log] = sorted((f.dir / "logs").glob("*.mcap"))
    with open(log, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        assert {"foxglove.FrameTransform", "foxglove.PoseInFrame", "foxglove.SceneUpdate"} <= (
            schemas
        )
        tfs = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/tf"])]
        fences = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/scene/fence"])]
    assert len(tfs) > 100 and max(m["translation"]["z"] for m in tfs) > 0.8
    assert {m["child_frame_id"] for m in tfs} == {"base_link"}
    assert np.allclose(_xyz(fences[0]["entities"][0]["cubes"][0]["size"]), hi - lo)


def test_companion_foxglove_exits_1_when_its_port_is_taken(tmp_path: Path) -> None:
    import socket
    import subprocess

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = subprocess.run(
            [PY, "-m", "companion.cli", "foxglove", "--ns", "quad1", "--port", str(port),
             "--connect", tcp_endpoint(free_tcp_port())],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert done.returncode == 1, done
    assert f"cannot serve on 127.0.0.1:{port}" in done.stderr
