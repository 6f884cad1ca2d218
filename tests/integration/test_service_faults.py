"""A SIGKILL in flight: PX4's offboard-loss failsafe lands the vehicle and the flight log
of the killed run is readable. (The other fault tests are the fault matrix, tests/faults.)"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from service_harness import Flight, FlightStack, fly_up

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
