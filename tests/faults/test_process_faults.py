"""Fault rows 14 and 22 of issue 6: the service process killed in flight (SIGKILL) and the
`kill` command, flown through the real stack.

Row 14 also starts a second service on the same config while the vehicle is still in the
air (in PX4's offboard-loss failsafe): it must not take over without a command, and the
killed service must leave no process behind. Every time is on CLOCK_MONOTONIC, which the
test, the simulator and the service share.
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import psutil
import pytest

from sim.harness import Client, FlightStack, fly_up, wait_for
from tests.faults.fault_tools import COM_OF_LOSS_T_S, LINKS, STREAMING_STATES, modes_since

pytestmark = [pytest.mark.timeout(150)]

#: a restarted service must neither stream nor arm
NOT_TAKING_OVER = STREAMING_STATES | {"arming"}


def _alive(procs: list[psutil.Process]) -> list[str]:
    out = []
    for p in procs:
        try:
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                out.append(f"{p.pid} {' '.join(p.cmdline())[:120]}")
        except psutil.NoSuchProcess:
            continue
    return out


def _related(pid: int, config: str) -> list[psutil.Process]:
    """Processes that are children of ``pid`` or mention ``config`` on their command line
    (MAVSDK 4.1 is a ctypes library inside the service: no ``mavsdk_server`` expected)."""
    out = []
    for p in psutil.process_iter(["pid", "ppid", "cmdline", "name"]):
        try:
            cmd = " ".join(p.info["cmdline"] or [])
            if p.info["ppid"] == pid or config in cmd or "mavsdk_server" in cmd:
                out.append(p)
        except psutil.NoSuchProcess:
            continue
    return out


# --- row 14 ------------------------------------------------------------------------------------


@pytest.mark.fault_row(14, "service killed (SIGKILL) in flight", unit="s")
@pytest.mark.parametrize("px4_link", LINKS)
def test_sigkill_in_flight_lands_restart_does_not_take_over(
    stack: FlightStack, row: Any, px4_link: str
) -> None:
    f = stack.make(px4_link=px4_link)
    fly_up(f)
    time.sleep(1.0)
    pid = f.svc.pid
    children = psutil.Process(pid).children(recursive=True)
    related_before = {p.pid for p in _related(pid, str(f.config))} - {pid}
    t_kill = time.monotonic()
    f.svc.kill()
    f.svc.wait(5.0)
    assert f.svc.returncode == -9
    # a second service on the same config, at once: it connects while PX4 is still flying
    svc2 = stack.service(f)
    t_start2 = time.monotonic()
    c2 = Client(f.ports)
    try:
        states2: list[tuple[float, str]] = []
        t_end = t_kill + 25.0
        disarmed_at = None
        while time.monotonic() < t_end:
            s = str((c2.last() or {}).get("state")) if c2.last() else "?"
            now = time.monotonic() - t_kill
            if not states2 or states2[-1][1] != s:
                states2.append((now, s))
            st = f.sim.status()
            if not st["armed"] and disarmed_at is None:
                disarmed_at = now
            if disarmed_at is not None and now - disarmed_at > 1.5:
                break  # a moment on the ground: it must not arm again by itself
            time.sleep(0.05)
        modes = modes_since(f, t_kill)
        setpoints2 = f.sim.call("setpoint_log", since_s=t_start2)
        t_fail = next((t - t_kill for t, m, _ in modes if m != "Offboard"), None)
        first_seen = next((t for t, s in states2 if s not in ("?", "None")), None)
        row.figure(
            t_fail,
            second_service_states=states2,
            modes=[(round(t - t_kill, 3), m, a) for t, m, a in modes],
            setpoints_from_second_service=len(setpoints2),
            disarmed_after_s=disarmed_at,
        )
        # PX4 v1.15's offboard loss after COM_OF_LOSS_T: COM_OBL_RC_ACT = 4, Land at once (a
        # mode fallback: no COM_FAIL_ACT_T hold, failsafe.cpp), then disarmed. Disarmed,
        # PX4 shows its last armable mode again, Offboard (UserModeIntention::onDisarm)
        assert t_fail is not None and COM_OF_LOSS_T_S - 0.05 <= t_fail <= COM_OF_LOSS_T_S + 0.6
        labels = [m for _, m, a in modes if a]
        assert labels[:1] == ["Land"], modes
        sim = f.sim.status()
        assert sim["p_enu_m"][2] < 0.2 and not sim["armed"], sim
        # the second service saw the vehicle in the air and stood back: it came up while
        # PX4 was still armed, never streamed, never asked for Offboard, never armed
        assert first_seen is not None and disarmed_at is not None, states2
        assert first_seen < disarmed_at, (states2, disarmed_at)
        assert any(s == "external" for _, s in states2), states2
        assert not any(s in NOT_TAKING_OVER for _, s in states2), states2
        assert setpoints2 == [], setpoints2[:5]
        assert "Offboard" not in labels, modes  # never again while armed
        rearmed = [e for e, nxt in itertools.pairwise(modes) if not e[2] and nxt[2]]
        assert rearmed == [], modes  # disarmed once, never armed again
        st2 = c2.status()
        assert st2 is not None and st2["counters"]["offboard_starts"] == 0
        assert st2["counters"]["setpoints_sent"] == 0
        assert svc2.poll() is None, "second service died"
    finally:
        c2.close()
    # no orphans: nothing the killed service started survives it
    assert _alive(children) == [], _alive(children)
    leftover = [p for p in _related(pid, str(f.config)) if p.pid in related_before]
    assert _alive(leftover) == [], _alive(leftover)


# --- row 22 ------------------------------------------------------------------------------------


@pytest.mark.fault_row(22, "kill command", unit="ms")
@pytest.mark.parametrize("px4_link", LINKS)
def test_kill_command_stops_the_motors_at_once(stack: FlightStack, row: Any, px4_link: str) -> None:
    f = stack.make(px4_link=px4_link)
    fly_up(f, 0.5)
    assert wait_for(lambda: f.sim.status()["p_enu_m"][2] > 0.35, 5.0), f.sim.status()
    time.sleep(0.5)
    z0 = float(f.sim.status()["p_enu_m"][2])
    t_send = time.monotonic()
    r = f.client.cmd("kill")
    t_reply = time.monotonic()
    assert r["accepted"], r
    assert wait_for(lambda: not f.sim.status()["armed"], 2.0)
    modes = modes_since(f, t_send)
    t_disarm = next((t for t, _, a in modes if not a), None)
    latency_ms = None if t_disarm is None else (t_disarm - t_send) * 1e3
    # the vehicle falls: on the ground within a free fall from z0 (plus margin)
    landed = wait_for(lambda: f.sim.status()["landed"], 3.0)
    st = f.sim.status()
    row.figure(
        latency_ms,
        reply_ms=(t_reply - t_send) * 1e3,
        height_before_m=z0,
        height_after_m=float(st["p_enu_m"][2]),
    )
    assert latency_ms is not None and 0.0 < latency_ms < 50.0, modes
    assert not st["armed"] and landed, st
    assert float(st["p_enu_m"][2]) < 0.15, st["p_enu_m"]
    assert f.client.wait_state(("killed", "waiting", "ready"), 3.0), f.log_tail()
    # nothing re-arms it
    time.sleep(0.5)
    assert not any(a for t, _, a in modes_since(f, t_disarm or t_send) if t > (t_disarm or 0))
