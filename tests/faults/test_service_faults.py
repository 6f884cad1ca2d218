"""Fault rows 3, 7 (arming), 15 and 16: mocap lost for good, mocap in the wrong frame
on the ground, the event loop blocked (setpoint watchdog, systemd watchdog; and its
counterpart, the whole process stopped, which must not trip it) and an exception in the
control task. Each test builds its own stack (most end their flight)."""

from __future__ import annotations

import itertools
import socket
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from companion.service.config import load_service_config
from sim.harness import FlightStack, fly_up, wait_for
from tests.faults.fault_tools import LINKS, Recorder, first, modes_since, timeline

pytestmark = [pytest.mark.timeout(150)]

SAFETY = load_service_config().safety


@pytest.mark.fault_row(3, "mocap stops for good", unit="s")
def test_row03_mocap_lost_lands_well_before_px4_reacts(stack: FlightStack, row) -> None:
    f = stack.make()
    fly_up(f)
    time.sleep(1.0)
    with Recorder(f) as rec:
        t0 = time.monotonic()
        f.sim.call("mocap_gap", duration_s=60.0)  # mocap stops for good
        rows = timeline(f, t0, 30.0)
    # detection: the first telemetry message that flags the mocap stale
    stale = [
        float(m["t_s"]) - t0
        for m in rec.telemetry()
        if float(m["t_s"]) >= t0 and "mocap_stale" in m["safety"]["flags"]
    ]
    p_fault = rec.truth_at(t0)
    p_end = rec.truth[-1].p_enu_m
    drift_m = float(np.linalg.norm((p_end - p_fault)[:2]))
    t_land = first(rows, state="px4_land")
    row.figure(
        {"detection_s": stale[0] if stale else None, "touchdown_drift_m": drift_m},
        hold_s=first(rows, state="suspended"),
        px4_land_s=t_land,
        timeline=rows,
    )
    assert stale and stale[0] <= 0.3, stale[:3]
    # hold on the estimate (offboard, no PX4 mode change), then PX4 Land well before 5 s
    t_hold = first(rows, state="suspended")
    assert SAFETY.mocap_hold_after_s - 0.05 <= t_hold <= SAFETY.mocap_hold_after_s + 0.4, rows
    # the service's state comes by its 20 Hz telemetry, PX4's mode from the simulator at
    # once: PX4 may show the Land the service asked for up to a telemetry period and a poll
    # (50 + 20 ms) before the telemetry says px4_land (a loaded make test saw 65 ms)
    assert first(rows, mode="Land") >= t_land - 0.1
    assert all(m == "Offboard" for t, s, m, _ in rows if t < t_land - 0.1), rows
    assert SAFETY.mocap_land_after_s - 0.05 <= t_land <= SAFETY.mocap_land_after_s + 0.5, rows
    assert rows[-1][3] is False, f"not disarmed: {rows}"
    assert f.sim.status()["landed"]
    assert drift_m < 0.5, drift_m


@pytest.mark.fault_row(7, "mocap in the wrong frame (ENU/NED or FLU/FRD mixed)", unit="refused")
@pytest.mark.parametrize(("frame", "yaw_deg"), [("ned", 0.0), ("yup", 30.0)])
def test_row07_mocap_in_the_wrong_frame_refuses_to_arm(
    stack: FlightStack, row, frame: str, yaw_deg: float
) -> None:
    # the mocap publishes in `frame`, the service expects ENU (y-up at heading 0 looks
    # right while static: the in-flight checks catch it; 30 deg tilts it by 30 deg)
    f = stack.make(frame=frame, yaw_deg=yaw_deg)
    c = f.client
    assert wait_for(lambda: (c.last() or {}).get("state") == "waiting", 20.0), f.log_tail()
    time.sleep(1.0)
    r = c.cmd("takeoff 1.0")
    row.figure(0 if r["accepted"] else 1, reason=r["reason"])
    assert not r["accepted"] and "frame mix-up" in r["reason"], r
    assert c.state() == "waiting"
    assert not f.sim.status()["armed"]


@pytest.mark.fault_row(15, "event loop blocked 2 s", unit="s")
@pytest.mark.parametrize("px4_link", LINKS)
def test_row15_blocked_loop_watchdog_commands_hold_while_mavsdk_resends(
    stack: FlightStack, tmp_path: Path, row, px4_link: str
) -> None:
    # a fake systemd: the service pings WATCHDOG=1 from its control loop every 0.1 s
    addr = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(addr)
    sock.settimeout(0.2)
    pings: list[float] = []
    stop = threading.Event()

    def listen() -> None:
        while not stop.is_set():
            try:
                if sock.recv(256) == b"WATCHDOG=1":
                    pings.append(time.monotonic())
            except (TimeoutError, OSError):
                continue

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    try:
        f = stack.make(env={"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "200000"}, px4_link=px4_link)
        fly_up(f)
        time.sleep(1.0)
        assert len(pings) > 5
        rx0 = f.sim.status()["rx_messages"]
        r = f.client.cmd("debug-stall 2.0")
        assert r["accepted"], r
        t0 = time.monotonic()
        rows = timeline(f, t0, 4.0)
        st = f.client.status()
        assert st is not None
        wd = st["watchdog"]
        gaps = [b - a for a, b in itertools.pairwise(pings) if a > t0 - 0.5]
        row.figure(
            wd["last_trip_silence_s"],
            hold_after_s=first(rows, mode="Hold"),
            systemd_ping_gap_s=max(gaps),
            bound_s=SAFETY.setpoint_watchdog_s,
        )
        # within the watchdog bound (plus the command's round trip), and long before the
        # stall ends: MAVSDK's re-sending alone would have kept PX4 in Offboard
        assert first(rows, mode="Hold") < SAFETY.setpoint_watchdog_s + 0.35, rows
        assert f.sim.status()["failsafe"] == ""  # Hold commanded by the service, not PX4
        # MAVLink: MAVSDK's offboard stop (PX4 Hold); Zenoh: PX4's Hold through vehicle_command
        held = "offboard_stop" if px4_link == "mavlink" else "hold"
        assert wd["trips"] == 1 and wd["last_trip_result"] == held, wd
        assert (
            SAFETY.setpoint_watchdog_s
            <= wd["last_trip_silence_s"]
            < SAFETY.setpoint_watchdog_s + 0.1
        )
        if px4_link == "mavlink":  # MAVSDK kept re-sending meanwhile (Zenoh: no re-sender)
            assert f.sim.status()["rx_messages"] > rx0
        # the systemd watchdog would fire: no WATCHDOG=1 during the stall
        assert max(gaps) >= 1.8, gaps
        # then PX4 Land after hold_before_land_s, and disarmed
        assert wait_for(lambda: f.sim.status()["mode"] == "Land", 5.0)
        assert f.client.wait_state(("waiting", "ready"), 20.0), f.log_tail()
    finally:
        stop.set()
        th.join(1.0)
        sock.close()


@pytest.mark.fault_row(16, "exception in the control task", unit="s")
def test_row16_exception_in_the_control_task_holds_then_lands(stack: FlightStack, row) -> None:
    f = stack.make()
    fly_up(f)
    assert f.client.cmd("debug-raise")["accepted"]
    t0 = time.monotonic()
    rows = timeline(f, t0, 20.0)
    row.figure(first(rows, mode="Hold"), land_after_s=first(rows, mode="Land"))
    assert first(rows, mode="Hold") < 0.5, rows
    assert first(rows, mode="Land") == pytest.approx(SAFETY.hold_before_land_s, abs=0.5), rows
    assert rows[-1][3] is False, rows
    st = f.client.status()
    assert st is not None and st["counters"]["task_restarts"] == {"control": 1}
    assert any("task control died" in e["text"] for e in st["events"])


def _stop_process_tree(pid: int, seconds: float) -> None:
    """SIGSTOP ``pid`` and its children (mavsdk_server) for ``seconds``, as a host that
    deschedules the whole companion computer would; the simulator (PX4, mocap) runs on."""
    top = psutil.Process(pid)
    procs = [top, *top.children(recursive=True)]
    for p in procs:
        p.suspend()
    try:
        time.sleep(seconds)
    finally:
        for p in procs:
            p.resume()


@pytest.mark.fault_row(15, "event loop blocked 2 s", unit="Hold commands")
def test_row15_whole_process_stall_is_not_a_loop_stall(stack: FlightStack, row) -> None:
    """The other side of row 15: the whole companion stopped for longer than the watchdog
    bound (vCPU steal, an SMI), five times in a hover. The loop and the watchdog thread
    resume together; when the watchdog sees that it woke late it lets the loop tick first,
    so the vehicle flies on in Offboard instead of being put into Hold. Measured here with
    the grace off (``setpoint_watchdog_stall_grace_s = 0``): held in 3 of 3 flights. The
    backlog after each stall also reaches the estimator mocap first, IMU second; before
    the estimator handled that order, 1 flight in 3 jumped 0.6 m and aborted. PX4 flies the
    last rate setpoint through the stall, so the vehicle resumes tilted by up to a few
    degrees; with k_rot = 8 on PX4's autotuned loop the recovery saturated the motors and
    aborted on tilt in 4 flights of 8 (k_rot = 4: 8 of 8 flew; the lockstep version is
    tests/sim/test_lockstep.py)."""
    f = stack.make()
    fly_up(f)
    time.sleep(1.0)
    stall_s = SAFETY.setpoint_watchdog_s + 0.15
    stalls = 5
    with Recorder(f) as rec:
        t0 = time.monotonic()
        for _ in range(stalls):
            _stop_process_tree(f.svc.pid, stall_s)
            time.sleep(1.0)
        rows = timeline(f, time.monotonic(), 1.0)
    p_hover = rec.truth_at(t0)
    st = f.client.status()
    assert st is not None
    wd = st["watchdog"]
    err = max(float(np.linalg.norm(s.p_enu_m - p_hover)) for s in rec.truth if s.t_s > t0)
    modes = modes_since(f, t0)
    row.figure(
        wd["trips"],
        stall_s=stall_s,
        stalls=stalls,
        host_stalls=wd["host_stalls"],
        last_host_stall_s=wd["last_host_stall_s"],
        max_error_m=err,
        modes=modes,
    )
    assert wd["trips"] == 0, (wd, f.log_tail())
    assert [m for _, m, _ in modes] in ([], ["Offboard"]), (modes, f.log_tail())
    assert rows and all(s == "flying" and m == "Offboard" for _, s, m, _ in rows), rows
    assert f.sim.status()["failsafe"] == ""
    assert err < 0.15, err
