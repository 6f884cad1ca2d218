"""The service's safety behaviour under faults, flown through the real stack: stale mocap,
a stalled controller (setpoint watchdog and the systemd watchdog), an exception in the
control task, mocap in the wrong frame, and a SIGKILL in flight (PX4's offboard-loss
failsafe lands the vehicle; the flight log of the killed run is readable)."""

from __future__ import annotations

import itertools
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from service_harness import Flight, FlightStack, fly_up, wait_for

from companion.flightlog import read_flight_log
from companion.service.config import load_service_config

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

SAFETY = load_service_config().safety


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[FlightStack]:
    st = FlightStack(tmp_path)
    try:
        yield st
    finally:
        st.close()


def timeline(f: Flight, t_from: float, seconds: float) -> list[tuple[float, str, str, bool]]:
    """(t since t_from, service state, PX4 mode, armed) at every change, polled at 50 Hz."""
    out: list[tuple[float, str, str, bool]] = []
    t_end = t_from + seconds
    while time.monotonic() < t_end:
        tm = f.client.last()
        st = f.sim.status()
        row = (str(tm["state"]) if tm else "?", str(st["mode"]), bool(st["armed"]))
        if not out or out[-1][1:] != row:
            out.append((time.monotonic() - t_from, *row))
        service_gone = time.monotonic() - f.client.last_rx > 1.0
        if not st["armed"] and (service_gone or (tm and tm["state"] in ("waiting", "ready"))):
            break
        time.sleep(0.02)
    return out


def first(rows: list[tuple[float, str, str, bool]], *, state: str = "", mode: str = "") -> float:
    for t, s, m, _ in rows:
        if (state and s == state) or (mode and m == mode):
            return t
    raise AssertionError(f"never reached {state or mode}: {rows}")


def test_stale_mocap_holds_on_the_estimate_then_lands(stack: FlightStack) -> None:
    f = stack.make()
    fly_up(f)
    time.sleep(1.0)
    f.sim.call("mocap.inject_gap", 60.0)  # mocap stops for good
    t0 = time.monotonic()
    rows = timeline(f, t0, 30.0)
    t_hold = first(rows, state="suspended")
    t_land = first(rows, state="px4_land")
    # hold on the estimate (offboard, no PX4 mode change), then PX4 Land well before 5 s
    assert SAFETY.mocap_hold_after_s - 0.05 <= t_hold <= SAFETY.mocap_hold_after_s + 0.4, rows
    assert first(rows, mode="Land") >= t_land - 0.1
    assert all(m == "Offboard" for t, s, m, _ in rows if t < t_land - 0.05), rows
    assert SAFETY.mocap_land_after_s - 0.05 <= t_land <= SAFETY.mocap_land_after_s + 0.5, rows
    assert rows[-1][3] is False, f"not disarmed: {rows}"
    assert f.sim.status()["landed"]


def test_controller_stall_watchdog_commands_hold_while_mavsdk_resends(
    stack: FlightStack, tmp_path: Path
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
        f = stack.make(env={"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "200000"})
        fly_up(f)
        time.sleep(1.0)
        assert len(pings) > 5
        rx0 = f.sim.status()["rx_messages"]
        r = f.client.cmd("debug-stall 2.0")
        assert r["accepted"], r
        t0 = time.monotonic()
        rows = timeline(f, t0, 4.0)
        t_hold = first(rows, mode="Hold")
        # within the watchdog bound (plus the command's round trip), and long before the
        # stall ends: MAVSDK's re-sending alone would have kept PX4 in Offboard
        assert t_hold < SAFETY.setpoint_watchdog_s + 0.35, rows
        assert f.sim.status()["failsafe"] == ""  # Hold commanded by the service, not PX4
        st = f.client.status()
        assert st is not None
        wd = st["watchdog"]
        assert wd["trips"] == 1 and wd["last_trip_result"] == "offboard_stop", wd
        assert (
            SAFETY.setpoint_watchdog_s
            <= wd["last_trip_silence_s"]
            < SAFETY.setpoint_watchdog_s + 0.1
        )
        assert f.sim.status()["rx_messages"] > rx0
        # the systemd watchdog would fire: no WATCHDOG=1 during the stall
        gaps = [b - a for a, b in itertools.pairwise(pings) if a > t0 - 0.5]
        assert max(gaps) >= 1.8, gaps
        # then PX4 Land after hold_before_land_s, and disarmed
        assert wait_for(lambda: f.sim.status()["mode"] == "Land", 5.0)
        assert f.client.wait_state(("waiting", "ready"), 20.0), f.log_tail()
    finally:
        stop.set()
        th.join(1.0)
        sock.close()


def test_exception_in_the_control_task_holds_then_lands(stack: FlightStack) -> None:
    f = stack.make()
    fly_up(f)
    assert f.client.cmd("debug-raise")["accepted"]
    t0 = time.monotonic()
    rows = timeline(f, t0, 20.0)
    assert first(rows, mode="Hold") < 0.5, rows
    assert first(rows, mode="Land") == pytest.approx(SAFETY.hold_before_land_s, abs=0.5), rows
    assert rows[-1][3] is False, rows
    st = f.client.status()
    assert st is not None and st["counters"]["task_restarts"] == {"control": 1}
    assert any("task control died" in e["text"] for e in st["events"])


@pytest.mark.parametrize(("frame", "yaw_deg"), [("ned", 0.0), ("yup", 30.0)])
def test_mocap_in_the_wrong_frame_refuses_to_arm(
    stack: FlightStack, frame: str, yaw_deg: float
) -> None:
    # the mocap publishes in `frame`, the service expects ENU (y-up at heading 0 looks
    # right while static: the in-flight checks catch it; 30 deg tilts it by 30 deg)
    f = stack.make(frame=frame, yaw_deg=yaw_deg)
    c = f.client
    assert wait_for(lambda: (c.last() or {}).get("state") == "waiting", 20.0), f.log_tail()
    time.sleep(1.0)
    r = c.cmd("takeoff 1.0")
    assert not r["accepted"] and "frame mix-up" in r["reason"], r
    assert c.state() == "waiting"
    assert not f.sim.status()["armed"]


def test_sigkill_in_flight_offboard_loss_lands_and_the_log_survives(stack: FlightStack) -> None:
    f = stack.make()
    fly_up(f)
    time.sleep(2.5)
    t_kill = time.monotonic()
    f.svc.kill()
    f.svc.wait(5.0)
    assert f.svc.returncode == -9
    rows = timeline(f, t_kill, 25.0)
    t_failsafe = next(t for t, _, m, _ in rows if m != "Offboard")
    # PX4's COM_OF_LOSS_T (1 s) then its failsafe: Hold (COM_FAIL_ACT_T = 1 s), then Land
    assert 0.8 <= t_failsafe <= 1.6, rows
    assert first(rows, mode="Land") > t_failsafe
    assert rows[-1][3] is False and f.sim.status()["landed"], rows
    # the log of the killed run is readable up to the last flush (<= 1 s before the kill)
    logs = sorted((f.dir / "logs").glob("*.mcap"))
    assert len(logs) == 1
    data = read_flight_log(logs[0])
    assert data.truncated or data.error == ""
    t_est = [m["t_s"] for m in data.topic("/estimate")]
    assert t_est and t_kill - t_est[-1] < 1.5, (t_kill, t_est[-1])
    assert {"takeoff", "flying"} <= {m["new"] for m in data.topic("/mode") if m["kind"] == "state"}
