"""``python -m sim run`` flown by clients this project did not write: MAVSDK-Python's gRPC
flavour (``mavsdk-grpc``, a separate MAVSDK build, ``mavsdk_server``) flying offboard as
MAVSDK's examples do. The service's own client is the ctypes MAVSDK-Python 4.x."""

from __future__ import annotations

import json

import pytest

from companion.io.zenoh_session import free_tcp_port
from sim.harness import PY, ROOT, TEST_PARAMS, Ports, managed_process, sim_process, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]


@pytest.mark.parametrize("px4_version", ["1.15", "1.18"])
def test_mavsdk_grpc_flies_offboard_as_mavsdks_examples_do(tmp_path, px4_version) -> None:
    pytest.importorskip("mavsdk_grpc")
    ports = Ports()
    out = tmp_path / "client.out"
    with (
        # no mocap forwarder here: the autopilot's position is the truth (a GPS-like source)
        sim_process(
            ports,
            params=TEST_PARAMS,
            log=tmp_path / "sim.log",
            args=["--no-ev-required"],
            px4_version=px4_version,
        ) as sim,
        managed_process(
            [PY, "-m", "tests.integration.clients.grpc_offboard", str(ports.mav),
             str(free_tcp_port())],
            out, ROOT,
        ) as client,
    ):  # fmt: skip
        assert wait_for(lambda: client.poll() is not None, 120.0, 0.5), out.read_text()[-2000:]
        status = sim.status()
    text = out.read_text()
    assert client.returncode == 0, text[-3000:]
    result = json.loads(text.strip().splitlines()[-1])
    assert result["px4_version"] == [1, int(px4_version.split(".")[1])]
    # MAVSDK-Python's FlightMode names: offboard at once, Hold after offboard.stop(), then
    # Land; disarmed, PX4 shows Hold again (its last armable mode)
    assert result["modes"][:2] == ["OFFBOARD", "HOLD"], result
    assert result["altitude_m"] > 0.3, result
    assert result["landed_disarmed"] and not status["armed"]
