"""Setpoint watchdog (fake clock, no thread), systemd notifier (a real unix socket),
deadline scheduling, and the service config's key-naming errors."""

from __future__ import annotations

import asyncio
import socket
from pathlib import Path

import numpy as np
import pytest

from companion.section import ConfigError
from companion.service.config import load_service_config
from companion.service.mission import LandingRamp
from companion.service.timing import EventTicker, LoopTimer, run_periodic
from companion.service.watchdog import SetpointWatchdog, SystemdNotifier

pytestmark = pytest.mark.unit


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_watchdog_trips_once_after_the_bound_and_gates_sends() -> None:
    clock = Clock()
    trips: list[float] = []
    wd = SetpointWatchdog(0.2, lambda: trips.append(clock.t) or "hold", clock=clock)
    sent: list[int] = []
    assert not wd.check()  # not armed: never trips
    clock.t += 10.0
    assert not wd.check()
    wd.arm()
    for _ in range(50):  # a healthy 100 Hz loop
        clock.t += 0.01
        wd.kick()
        assert not wd.check()
        assert wd.send(lambda: sent.append(1))
    clock.t += 0.19
    assert not wd.check()
    clock.t += 0.02
    assert wd.check() and wd.tripped and wd.trips == 1
    assert trips == [clock.t] and wd.last_trip_result == "hold"
    assert wd.last_trip_silence_s == pytest.approx(0.21)
    assert not wd.send(lambda: sent.append(2))  # gated: no late setpoint after the trip
    assert sent == [1] * 50
    clock.t += 1.0
    assert not wd.check() and wd.trips == 1  # trips once
    wd.arm()  # a new flight re-opens the gate
    assert wd.send(lambda: sent.append(3)) and sent[-1] == 3


def test_watchdog_survives_a_failing_hold() -> None:
    clock = Clock()

    def fail() -> str:
        raise RuntimeError("no link")

    wd = SetpointWatchdog(0.1, fail, clock=clock)
    wd.arm()
    clock.t += 0.5
    assert wd.check()
    assert wd.last_trip_result.startswith("failed") and wd.tripped


def test_watchdog_gives_a_stalled_process_one_grace_then_trips() -> None:
    """The thread woke ``late`` (the whole process stalled): the loop gets
    stall_grace_s + late to catch up; a kick in that time means no trip. Without a kick it
    trips at the end of the grace, and a silence gets only one grace."""
    clock = Clock()
    trips: list[float] = []
    wd = SetpointWatchdog(0.2, lambda: trips.append(clock.t), clock=clock, stall_grace_s=0.03)
    wd.arm()
    t0 = clock.t
    # a 0.25 s stall of the machine: the thread wakes 49 ms after its 0.201 s deadline
    clock.t = t0 + 0.25
    assert not wd.check(wake_late_s=0.049) and wd.host_stalls == 1 and not wd.tripped
    assert wd.last_host_stall_s == pytest.approx(0.049)
    assert wd._next_wake_s() - clock.t == pytest.approx(0.079)  # sleeps until the grace ends
    clock.t += 0.06
    wd.kick()  # the loop ticked once it had caught up
    clock.t += 0.019
    assert not wd.check() and not wd.tripped and trips == []
    # next silence, the thread late again, the loop never ticks: trips after the grace
    wd.kick()
    t1 = clock.t
    clock.t = t1 + 0.23
    assert not wd.check(wake_late_s=0.029) and wd.host_stalls == 2
    clock.t += 0.05
    assert not wd.check()  # still inside the grace (0.03 + 0.029 s)
    clock.t += 0.01
    assert wd.check(wake_late_s=0.5) and wd.tripped and trips == [clock.t]
    assert wd.last_trip_silence_s == pytest.approx(0.29) and wd.host_stalls == 2


def test_watchdog_on_time_or_without_grace_trips_at_the_bound() -> None:
    """A thread that woke on time saw a loop that had the CPU and did not tick: no grace.
    stall_grace_s = 0 switches the grace off."""
    for late, grace in ((0.001, 0.03), (0.3, 0.0)):
        clock = Clock()
        wd = SetpointWatchdog(0.2, lambda: "hold", clock=clock, stall_grace_s=grace)
        wd.arm()
        clock.t += 0.21
        assert wd.check(wake_late_s=late) and wd.host_stalls == 0
    with pytest.raises(ValueError):
        SetpointWatchdog(0.2, lambda: None, stall_grace_s=-0.1)


def test_watchdog_thread_trips_a_loop_blocked_by_itself_at_the_bound() -> None:
    """The real thread on the real clock: a loop that stops kicking while the process runs
    trips, and not before the bound."""
    import threading
    import time

    tripped = threading.Event()
    wd = SetpointWatchdog(0.1, tripped.set, stall_grace_s=0.03)
    wd.start()
    try:
        wd.arm()
        for _ in range(20):  # a healthy loop for 0.2 s
            time.sleep(0.01)
            wd.kick()
        last = time.monotonic()
        assert not wd.tripped
        assert tripped.wait(2.0)
        assert wd.last_trip_silence_s >= 0.1 and wd.last_trip_s is not None
        assert wd.last_trip_s - last >= 0.1
    finally:
        wd.stop()


def test_systemd_notifier_sends_the_protocol(tmp_path: Path) -> None:
    addr = str(tmp_path / "notify.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(addr)
    srv.settimeout(1.0)
    try:
        n = SystemdNotifier(env={"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "400000"})
        assert n.enabled and n.watchdog_period_s == pytest.approx(0.2)
        n.ready("connected")
        assert srv.recv(1024) == b"READY=1\nSTATUS=connected"
        n.watchdog(10.0)
        n.watchdog(10.1)  # too soon: no second ping
        n.watchdog(10.25)
        assert srv.recv(1024) == b"WATCHDOG=1" and srv.recv(1024) == b"WATCHDOG=1"
        srv.settimeout(0.05)
        with pytest.raises(TimeoutError):
            srv.recv(1024)
        n.close()
    finally:
        srv.close()
    off = SystemdNotifier(env={})
    assert not off.enabled and not off.notify("READY=1")


def test_run_periodic_keeps_absolute_deadlines_and_skips_missed_ones() -> None:
    seen: list[tuple[float, int]] = []
    timer = LoopTimer(0.01)

    def tick(deadline: float, now: float, missed: int) -> None:
        seen.append((deadline, missed))
        if len(seen) == 5:
            import time

            time.sleep(0.035)  # a stall of 3.5 periods

    async def go() -> None:
        task = asyncio.ensure_future(run_periodic(0.01, tick, timer))
        await asyncio.sleep(0.2)
        task.cancel()

    asyncio.run(go())
    deadlines = np.array([d for d, _ in seen])
    steps = np.round(np.diff(deadlines) / 0.01).astype(int)
    # the stall at the fifth tick skips 2-3 deadlines; every step is a whole number of
    # periods (on the grid: no drift). Other skips can come from the machine (a descheduled
    # vCPU), so they are allowed, but never a step of less than one period
    assert steps[4] >= 3 and steps.min() >= 1, steps
    assert sum(m for _, m in seen) == timer.missed >= 2
    assert np.allclose(
        (deadlines - deadlines[0]) / 0.01, np.round((deadlines - deadlines[0]) / 0.01)
    )
    s = timer.summary()
    assert s["ticks"] == len(seen) and s["compute_ms_max"] >= 30.0


def test_event_ticker_ticks_inside_each_event_and_falls_back_to_the_clock() -> None:
    import time

    ticks: list[tuple[float, float]] = []  # (reference, now)
    timer = LoopTimer(0.05)

    def tick(reference: float, now: float, missed: int) -> None:
        ticks.append((reference, now))

    # a 20 Hz clock fallback under ~100 Hz events (a slow VM oversleeps by milliseconds)
    ticker = EventTicker(0.05, tick, timer, min_spacing_s=0.004)

    async def go() -> list[float]:
        task = asyncio.ensure_future(ticker.run())
        await asyncio.sleep(0)
        fired: list[float] = []
        for _ in range(20):
            await asyncio.sleep(0.01)
            t = time.monotonic()
            n = len(ticks)
            ticker.fire(t)
            assert len(ticks) == n + 1  # ran inside fire()
            fired.append(t)
        ticker.fire(time.monotonic())  # a burst: too close, deferred to min_spacing_s
        await asyncio.sleep(0.3)  # events lost: ticks on the 20 Hz clock
        task.cancel()
        return fired

    fired = asyncio.run(go())
    refs = [r for r, _ in ticks]
    assert all(f in refs for f in fired)  # every event ran the controller
    deferred = [now for ref, now in ticks if ref not in fired and now < fired[-1] + 0.02]
    assert len(deferred) == 1  # the burst's tick, min_spacing_s after the last one
    tail = [now for _, now in ticks if now > fired[-1] + 0.02]
    assert 4 <= len(tail) <= 7  # ~20 Hz on the clock while nothing fires
    gaps = np.diff([now for _, now in ticks])
    assert gaps.min() >= 0.004 - 1e-4  # never closer than min_spacing_s
    assert ticker.events == 20 and timer.ticks == len(ticks)
    with pytest.raises(ValueError):
        EventTicker(0.01, tick, timer, min_spacing_s=0.02)


def test_event_ticker_raises_what_a_tick_raised_and_then_stays_quiet() -> None:
    calls: list[float] = []

    def tick(reference: float, now: float, missed: int) -> None:
        calls.append(now)
        raise RuntimeError("boom")

    ticker = EventTicker(0.01, tick, LoopTimer(0.01), min_spacing_s=0.004)

    async def go() -> None:
        task = asyncio.ensure_future(ticker.run())
        await asyncio.sleep(0)
        ticker.fire(0.0)
        with pytest.raises(RuntimeError, match="boom"):
            await task
        ticker.fire(0.0)  # the supervisor restarts run(); until then nothing ticks

    asyncio.run(go())
    assert len(calls) == 1


def test_config_errors_name_the_key(tmp_path: Path) -> None:
    base = Path(load_service_config().source).read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(base.replace("mocap_hold_after_s = 0.5", "mocap_hold_after_s = 0.1"))
    with pytest.raises(ConfigError, match=r"safety\.mocap_hold_after_s"):
        load_service_config(bad)
    bad.write_text(base.replace('controller = "paper"', 'controller = "pid"'))
    with pytest.raises(ConfigError, match=r"control\.controller"):
        load_service_config(bad)
    bad.write_text(base.replace("setpoint_watchdog_s = 0.2", "setpoint_watchdog_ms = 200"))
    with pytest.raises(ConfigError, match=r"unknown key safety\.setpoint_watchdog_ms"):
        load_service_config(bad)
    bad.write_text(base.replace('url = "udpin://127.0.0.1:14540"', 'url = "udpin://:14540"'))
    with pytest.raises(ConfigError, match=r"mavlink\.url"):
        load_service_config(bad)


def test_landing_ramp_starts_smoothly_then_descends_at_the_speed_to_the_floor() -> None:
    r = LandingRamp([1.0, 2.0, 1.5], t0_s=10.0, speed_m_s=0.5, floor_z_m=-0.3, accel_s=1.0)
    t = np.array([9.0, 10.0, 10.5, 11.0, 12.0, 20.0])
    p = r.positions(t)
    # ramp: V T (s^3 - s^4/2): 0.5 (1/8 - 1/32) at s = 1/2, V T / 2 at s = 1, then V tau
    np.testing.assert_allclose(
        p[:, 2], [1.5, 1.5, 1.5 - 0.5 * (0.125 - 0.03125), 1.25, 0.75, -0.3], atol=1e-12
    )
    np.testing.assert_allclose(p[:, :2], np.tile([1.0, 2.0], (6, 1)))
    # velocity (finite differences) is continuous: 0 at the start, V after the ramp
    dt = 1e-4
    v = np.diff(r.positions([10.0, 10.0 + dt, 11.0 - dt, 11.0, 11.0 + dt])[:, 2]) / dt
    assert abs(v[0]) < 1e-3 and v[2] == pytest.approx(-0.5, abs=1e-3)
    assert v[3] == pytest.approx(-0.5, abs=1e-3)


def test_a_stall_right_after_the_thread_planned_its_wake_up_counts_as_lateness() -> None:
    """The wake-up time and the lateness come from one clock reading: the whole process
    stopped just after the thread planned its next check (before it slept; e.g. while it
    waited for the GIL) still reads as a late wake-up and gets the grace. (The thread read
    the clock twice, and a stall between the two readings looked like an on-time wake-up:
    fault row 15's whole-process stall tripped the watchdog once in a full run.)"""
    clock = Clock()
    trips: list[float] = []
    wd = SetpointWatchdog(0.2, lambda: trips.append(clock.t), clock=clock, stall_grace_s=0.1)
    wd.arm()
    wd.kick()
    wake = wd._next_wake_s()
    assert wake - clock.t == pytest.approx(0.201)
    clock.t += 0.35  # the stall, then the thread sleeps no more: its wake-up is past
    assert not wd.check(wake_late_s=clock.t - wake) and wd.host_stalls == 1 and trips == []
