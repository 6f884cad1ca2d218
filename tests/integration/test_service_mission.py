"""Full missions of the real service (``companion run``) through real MAVSDK and Zenoh
against ``sim.autopilot`` with JSBSim: take-off, hover, a short figure-eight at 1.2 m/s,
land, disarm -- on both command paths with both controllers. The flight log of each run is
read back into report traces; ``status`` and ``monitor`` watch one flight.
"""

from __future__ import annotations

import json
import subprocess
import time
from typing import Any

import numpy as np
import pytest

from companion.io.zenoh_session import tcp_endpoint
from companion.log.reader import read_flight_log
from companion.records import Status, Telemetry
from companion.report import traces_from_log
from sim.harness import PY, ROOT, Flight, FlightStack, fly_up, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

EIGHT_S = 6.0
#: the paper's 1.2 m/s on both paths; the actuator path (torques through the allocation
#: into the motors, closed over the real stack's delays) with the controller at 200 Hz
#: (half the zero-order-hold delay) and the gains `companion tune` found for it
#: (config/gains/quadro_xl.toml [paper_actuators] / [geometric_actuators]: they must still
#: fly with +20 ms of delay and 1.5x the motor lag; default.toml's do not)
SPEED_M_S = {"rates": 1.2, "actuators": 1.2}
CONTROL = {"rates": {}, "actuators": {"control_rate_hz": 200.0}}
GAINS = {"rates": None, "actuators": ROOT / "config/gains/quadro_xl.toml"}


def _fly_mission(f: Flight, speed_m_s: float = 1.2) -> dict[str, Any]:
    c = f.client
    fly_up(f)
    assert f.sim.status()["mode"] == "Offboard"
    time.sleep(2.0)
    tm = c.last()
    assert tm is not None and tm["task"]["kind"] == "hover"
    truth = np.array(f.sim.status()["p_enu_m"])
    est = np.array(tm["pose"]["p_enu_m"])
    assert np.linalg.norm(truth - est) < 0.05, (truth, est)
    assert truth[2] == pytest.approx(tm["task"]["p_enu_m"][2], abs=0.1)  # 1 m above the ground
    r = c.cmd(f"path name=figure8 speed={speed_m_s:g} duration={EIGHT_S:g}")
    assert r["accepted"], r
    assert wait_for(lambda: (c.last() or {}).get("task", {}).get("kind") == "path", 15.0), (
        f.log_tail()
    )
    errors = []
    t_end = time.monotonic() + EIGHT_S + 2.0
    while time.monotonic() < t_end:
        last = c.last()
        tm = None if last is None else Telemetry.parse(last)
        if tm is not None and tm.error is not None and tm.task["kind"] == "path":
            errors.append(tm.error.norm_m)
        time.sleep(0.05)
    assert wait_for(lambda: (c.last() or {}).get("task", {}).get("kind") == "hover", 5.0)
    mid_json = c.status()
    assert mid_json is not None
    mid = Status.parse(mid_json)
    r = c.cmd("land")
    assert r["accepted"], r
    assert c.wait_state(("waiting", "ready"), 25.0) in ("waiting", "ready"), f.log_tail()
    # PX4 disarms when landed or maybe landed; disarmed, its land detector reports landed
    # one stage (LNDMC_TRIG_TIME / 3) later
    st = wait_for(lambda: (x := f.sim.status())["landed"] and x, 1.0) or f.sim.status()
    assert not st["armed"] and st["landed"], st
    R = np.array(st["R_enu_flu"])
    assert R[2, 2] > np.cos(np.radians(15.0)), "the vehicle did not land upright"
    end = c.status()
    assert end is not None
    texts = [e["text"] for e in Status.parse(end).events]
    # a nominal flight: landed by the service in offboard, no safety action, no PX4 failsafe
    assert "landing -> touchdown: touchdown" in " | ".join(texts), texts
    assert not any(k in t for t in texts for k in ("abort", "px4_hold", "failsafe")), texts
    return {"errors": errors, "status": mid}


def _log_traces(f: Flight) -> list[Any]:
    f.client.close()
    f.svc.terminate()
    f.svc.wait(10)
    logs = sorted((f.dir / "logs").glob("*.mcap"))
    assert len(logs) == 1
    data = read_flight_log(logs[0])
    assert not data.truncated, data.error
    return traces_from_log(data)


@pytest.mark.parametrize(
    ("controller", "command_path"),
    [
        ("paper", "rates"),
        ("geometric", "rates"),
        ("paper", "actuators"),
        ("geometric", "actuators"),
    ],
)
def test_full_mission(stack: FlightStack, controller: str, command_path: str) -> None:
    f = stack.make(
        controller, command_path, control=CONTROL[command_path], gains=GAINS[command_path]
    )
    speed = SPEED_M_S[command_path]
    out = _fly_mission(f, speed)
    errors = np.asarray(out["errors"])
    assert errors.size > 50
    status: Status = out["status"]
    assert status.telemetry.timing["control"]["ticks"] > 1000
    assert (status.config.controller, status.config.command_path) == (controller, command_path)
    assert status.counters["setpoints_sent"] > 1000
    assert status.counters["vehicle_failsafes"] == 0
    traces = _log_traces(f)
    eight = [t for t in traces if t.scenario == f"eight-{speed:g}"]
    assert len(eight) == 1
    m = eight[0].metrics()
    assert eight[0].controller == controller and eight[0].path == command_path
    # the estimate tracks the paper's eight within centimetres (benchmarks.paper: 3-6 cm)
    assert m["rmse_cm"] < 20.0, m
    assert float(np.sqrt(np.mean(errors**2))) < 0.2


def test_the_x500_tuned_by_companion_tune_flies_the_mission_with_the_service(
    stack: FlightStack,
) -> None:
    """Issue "Honest numbers" item 5: PX4's x500 reference airframe, its vehicle file and
    its gains both from ``companion tune`` (config/gains/x500.toml), flown by ``python -m
    sim run --vehicle x500`` (in its own conditions, config/scenarios/conditions/x500.toml)
    with the service."""
    f = stack.make("paper", "rates", vehicle="x500", gains=ROOT / "config/gains/x500.toml")
    out = _fly_mission(f, 1.2)
    assert out["status"].config.vehicle == "x500"
    traces = _log_traces(f)
    [eight] = [t for t in traces if t.scenario == "eight-1.2"]
    m = eight.metrics()
    assert m["rmse_cm"] < 20.0, m
    assert "conditions x500" in (f.dir / "sim.log").read_text()


def test_status_and_monitor_see_the_flight(stack: FlightStack) -> None:
    f = stack.make("paper", "rates")
    c = f.client
    fly_up(f)
    ep = tcp_endpoint(f.ports.zenoh_service)
    st = subprocess.run(
        [PY, "-m", "companion.cli", "status", "--ns", "itest", "--connect", ep, "--compact"],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=ROOT,
    )
    assert st.returncode == 0, st.stderr
    status = json.loads(st.stdout)
    assert status["state"] == "flying" and status["px4"]["mode"] == "OFFBOARD"
    assert status["px4"]["armed"] is True and status["safety"]["level"] == "ok"
    assert status["pose"]["p_enu_m"][2] > 0.8
    assert {"control", "planner"} <= set(status["timing"])
    mon = subprocess.run(
        [
            PY,
            "-m",
            "companion.cli",
            "monitor",
            "--once",
            "--plain",
            "--ns",
            "itest",
            "--connect",
            ep,
            "--timeout",
            "5",
        ],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=ROOT,
    )
    assert mon.returncode == 0, mon.stderr
    assert "[itest] flying" in mon.stdout and "ARMED" in mon.stdout and "alive" in mon.stdout
    assert "OFFBOARD" in mon.stdout and "loop jitter p99" in mon.stdout
    assert c.cmd("land")["accepted"]
    # back to ready after the landing: the take-off can follow READY within one telemetry
    # period (and before this client's subscription delivers), so the flight's own READY
    # is not a given, but this one is
    assert c.wait_state("ready", 25.0) == "ready", f.log_tail()
    # telemetry carried the whole flight: these states were all published
    states = {m["state"] for m in c.telemetry}
    assert {"ready", "takeoff", "flying", "landing"} <= states, states
