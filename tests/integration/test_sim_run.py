"""`python -m sim run`: starts, reports each second, takes faults, stops on SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.io.cdr import decode_pose_stamped
from companion.io.zenoh_session import free_tcp_port, open_session, peer_config
from sim.harness import free_udp_port

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


def _may_use_fifo() -> bool:
    """Whether this process may ask for SCHED_FIFO (root or CAP_SYS_NICE): tried on a child."""
    probe = subprocess.run(
        [
            sys.executable,
            "-c",
            "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))",
        ],
        capture_output=True,
    )
    return probe.returncode == 0


def test_sim_run_streams_mocap_takes_faults_and_stops_cleanly(tmp_path: Path) -> None:
    zport, ctl, mav = free_tcp_port(), free_tcp_port(), free_udp_port()
    # the shipped run config, on this test's own ports (the options override it)
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim", "run", "--mav-port", str(mav), "--mav-local-port", "0",
         "--control-port", str(ctl), "--zenoh-listen", f"tcp/127.0.0.1:{zport}"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        sched = proc.stdout.readline()  # type: ignore[union-attr]
        # run.toml's fifo_priority = 45: the bench keeps its time when the machine is busy
        if _may_use_fifo():
            assert sched.strip() == "sim: SCHED_FIFO 45", sched
            assert os.sched_getscheduler(proc.pid) == os.SCHED_FIFO
        else:
            assert sched.startswith("sim: normal scheduling (SCHED_FIFO 45 refused"), sched
        banner = proc.stdout.readline()  # type: ignore[union-attr]
        assert "mocap on Zenoh key mocap/quad/pose" in banner, banner
        assert f"control on 127.0.0.1:{ctl}" in banner, banner
        received: list[float] = []
        with open_session(peer_config(connect=[f"tcp/127.0.0.1:{zport}"])) as session:
            sub = session.declare_subscriber(
                "mocap/quad/pose",
                lambda s: received.append(decode_pose_stamped(bytes(s.payload.to_bytes())).stamp_s),
            )
            time.sleep(2.0)
            n_before = len(received)
            assert n_before > 150, n_before  # ~120 Hz
            fault = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "sim",
                    "fault",
                    "--port",
                    str(ctl),
                    "mocap_gap",
                    "duration_s=1.0",
                ],
                cwd=ROOT,
                capture_output=True,
                text=True,
                timeout=30,
            )
            assert fault.returncode == 0, fault.stdout + fault.stderr
            t0 = len(received)
            time.sleep(0.8)
            assert len(received) - t0 < 10  # the gap
            status = subprocess.run(
                [sys.executable, "-m", "sim", "fault", "--port", str(ctl), "status"],
                cwd=ROOT,
                capture_output=True,
                text=True,
                timeout=30,
            )
            assert status.returncode == 0
            result = json.loads(status.stdout)["result"]
            assert result["armed"] is False and result["mocap"]["dropped_by_gap"] > 50
            assert abs(result["p_enu_m"][2]) < 0.2  # the true pose: on the ground
            sub.undeclare()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
        assert proc.returncode == 0, out
        assert "disarmed" in out and "sim: stopped" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
