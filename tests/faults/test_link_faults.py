"""Fault rows 10-13 of issue 6: the MAVLink link to PX4 (short and long loss, packet loss
with jitter) and an autopilot restart, flown through the real stack.

Rows 10 and 12 fly through their fault on the session's shared flight (``airborne``); rows
11 and 13 end or restart the flight and build their own stack. Every time below is on
CLOCK_MONOTONIC, which the test, the simulator and the service share.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from companion.service.config import load_service_config
from sim.harness import Flight, FlightStack, fly_up, wait_for
from tests.faults.fault_tools import (
    COM_OF_LOSS_T_S,
    LINKS,
    STREAMING_STATES,
    Recorder,
    event_after,
    first,
    modes_since,
    timeline,
)

pytestmark = [pytest.mark.timeout(150)]

SAFETY = load_service_config().safety


def _setpoint_rates_hz(f: Flight, t0: float, t1: float, window_s: float = 0.5) -> np.ndarray:
    """Setpoints the shim received per second in consecutive ``window_s`` windows."""
    ts = np.array([float(e[0]) for e in f.sim.call("setpoint_log", since_s=t0) if e[0] <= t1])
    edges = np.arange(t0, t1 - window_s + 1e-9, window_s)
    return np.array([np.count_nonzero((ts >= a) & (ts < a + window_s)) / window_s for a in edges])


# --- row 10 ------------------------------------------------------------------------------------


@pytest.mark.fault_row(10, "PX4 link loss 0.5 s", unit="m")
@pytest.mark.parametrize("airborne", LINKS, indirect=True)
def test_link_loss_half_a_second_flies_through(airborne: Flight, row: Any) -> None:
    f = airborne
    with Recorder(f) as rec:
        time.sleep(0.5)
        t0 = time.monotonic()
        # both directions: no setpoints in, no telemetry out
        f.sim.call("drop_link", duration_s=0.5)
        time.sleep(2.5)
        t1 = time.monotonic()
    err = rec.tracking_errors(t0, t1)
    assert err.size > 30, f"too few telemetry messages in the window: {err.size}"
    before = rec.tracking_errors(rec.t0, t0)
    row.figure(
        float(err.max()),
        hover_error_before_m=float(before.max()) if before.size else None,
        telemetry_messages=int(err.size),
    )
    # no failsafe: PX4 stayed in Offboard, armed, the whole time
    assert modes_since(f, t0 - 0.5) == [], modes_since(f, t0 - 0.5)
    assert all(s.mode == "Offboard" and s.armed and not s.failsafe for s in rec.truth), rec.modes()
    # the service held its state: flying (hovering), no safety action, no vehicle failsafe
    assert {s for _, s in rec.states()} == {"flying"}, rec.states()
    st = f.client.status()
    assert st is not None
    assert st["counters"]["vehicle_failsafes"] == 0
    assert st["watchdog"]["trips"] == 0
    assert err.max() < 0.25, err.max()  # 0.5 s on the last rate setpoint, then recovered
    assert err[-10:].max() < 0.1, err[-10:]


# --- row 12 ------------------------------------------------------------------------------------


@pytest.mark.fault_row(12, "20 % packet loss and 50 ms jitter on the PX4 link", unit="Hz; m")
@pytest.mark.parametrize("airborne", LINKS, indirect=True)
def test_packet_loss_and_jitter_keep_flying(airborne: Flight, row: Any) -> None:
    f = airborne
    fault_s = 6.0
    with Recorder(f) as rec:
        time.sleep(0.3)
        f.sim.call("set_packet_loss", probability=0.2)  # both directions
        f.sim.call("set_jitter", max_s=0.05)
        t0 = time.monotonic()
        time.sleep(fault_s)
        t1 = time.monotonic()
        f.sim.call("clear_faults")
        time.sleep(0.3)
    rates = _setpoint_rates_hz(f, t0, t1)
    err = rec.tracking_errors(t0, t1)
    est_err = rec.estimate_errors(t0, t1)
    rmse = float(np.sqrt(np.mean(err**2)))
    row.figure(
        {"min_setpoint_rate_hz": float(rates.min()), "rmse_m": rmse},
        mean_setpoint_rate_hz=float(rates.mean()),
        max_error_m=float(err.max()),
        estimate_error_max_m=float(est_err.max()),
        estimate_error_rms_m=float(np.sqrt(np.mean(est_err**2))),
    )
    assert rates.size >= 10 and err.size > 80 and est_err.size > 80
    # PX4 stayed in Offboard (its loss timeout is 1 s, its minimum stream rate 2 Hz)
    assert modes_since(f, t0 - 0.3) == []
    assert all(s.mode == "Offboard" and s.armed for s in rec.truth), rec.modes()
    assert {s for _, s in rec.states()} == {"flying"}, rec.states()
    # 100 Hz sent, 20 % lost (MAVSDK's 20 Hz re-sending on top): far above PX4's 2 Hz
    assert rates.min() > 40.0, rates
    # the estimate and the hover hold up although the IMU arrives late and bunched
    assert float(est_err.max()) < 0.05, est_err.max()
    # measured: the service sees the slow link after ~0.3 s, PX4 takes the attitude loop
    # and the observer holds: 2-9 mm peaks. Without the switch the hover oscillates at
    # once (0.2-0.5 m RMSE, 0.5-1.2 m peaks); with the observer integrating, a slow
    # oscillation grew to 0.1-0.4 m within 6 s.
    assert rmse < 0.03 and err.max() < 0.08, (rmse, err.max())
    # the service saw the slow link, flew it on attitude setpoints, and went back to rates
    st = f.client.status()
    assert st is not None and st["counters"]["slow_link_switches"] >= 1, st["counters"]
    assert wait_for(lambda: not (f.client.status() or {}).get("px4", {}).get("slow_link"), 5.0)


# --- row 11 ------------------------------------------------------------------------------------


@pytest.mark.fault_row(11, "PX4 link loss 3 s, then back", unit="re-engagements")
@pytest.mark.parametrize("px4_link", LINKS)
def test_link_loss_three_seconds_failsafe_lands_no_reengagement(
    stack: FlightStack, row: Any, px4_link: str
) -> None:
    f = stack.make(px4_link=px4_link)
    fly_up(f)
    time.sleep(0.5)
    st0 = f.client.status()
    assert st0 is not None
    starts0 = st0["counters"]["offboard_starts"]
    t0 = time.monotonic()
    f.sim.call("drop_link", duration_s=3.0)
    rows = timeline(f, t0, 15.0)  # until disarmed on the ground, at most 15 s
    modes = modes_since(f, t0)
    t_fail = next((t - t0 for t, m, _ in modes if m != "Offboard"), None)
    # re-engagements: PX4 back in Offboard, armed, after its failsafe took it out (PX4
    # v1.15 would go back by itself on the first setpoint that gets through; disarmed it
    # shows its last armable mode, Offboard, again: UserModeIntention::onDisarm)
    i_fail = next((i for i, (_, m, _) in enumerate(modes) if m != "Offboard"), len(modes))
    reengaged = sum(1 for _, m, a in modes[i_fail:] if m == "Offboard" and a)
    # hold on in the end state a moment: the service must not re-arm or restart offboard
    time.sleep(1.0)
    later = modes_since(f, t0)
    reengaged += sum(1 for _, m, a in later[len(modes) :] if a)
    st = f.client.status()
    assert st is not None
    row.figure(
        reengaged,
        time_to_failsafe_s=t_fail,
        modes=[(round(t - t0, 3), m, a) for t, m, a in later],
        timeline=rows,
    )
    assert reengaged == 0, later
    assert st["counters"]["offboard_starts"] == starts0
    # PX4's failsafe: Offboard lost after COM_OF_LOSS_T -> Land at once (v1.15: a mode
    # fallback, no COM_FAIL_ACT_T hold)
    assert t_fail is not None and COM_OF_LOSS_T_S - 0.05 <= t_fail <= COM_OF_LOSS_T_S + 0.5
    assert [m for _, m, _ in modes[i_fail : i_fail + 1]] == ["Land"], modes
    # landed: on the ground (the shim's land detector may take a while to disarm)
    sim = f.sim.status()
    assert sim["p_enu_m"][2] < 0.2 and (not sim["armed"] or sim["mode"] == "Land"), sim
    # the service saw PX4 leave offboard, stood back, and ended disarmed on the ground
    # by the service's own clock: the polled timeline can lag by seconds when this process
    # is descheduled (a CI run saw its first vehicle_failsafe row 2 s after the event)
    t_vf = event_after(f, t0, "-> vehicle_failsafe") or first(rows, state="vehicle_failsafe")
    # PX4 silent longer than COM_OF_LOSS_T: the service stands back before the link is back
    assert COM_OF_LOSS_T_S - 0.05 <= t_vf <= COM_OF_LOSS_T_S + 0.3, rows
    # ... and never streamed again (its own state changes, not the polled telemetry)
    entered = [
        e["text"].split(" -> ", 1)[1].split(":", 1)[0]
        for e in st["events"]
        if e["kind"] == "state" and e["t_s"] > t0 + t_vf and " -> " in e["text"]
    ]
    assert entered and not any(s in STREAMING_STATES for s in entered), (entered, rows)
    assert st["counters"]["vehicle_failsafes"] == 1
    assert f.client.state() in ("vehicle_failsafe", "waiting", "ready")
    # MAVSDK's re-sending stopped and Land asked until PX4 took it as its intention, so the
    # setpoints that arrive when the link is back cannot take PX4 back into Offboard
    texts = [e["text"] for e in st["events"]]
    assert any("PX4 accepted Land" in t for t in texts), texts


# --- row 13 ------------------------------------------------------------------------------------


@pytest.mark.fault_row(13, "autopilot restart", unit="s")
@pytest.mark.parametrize("px4_link", LINKS)
def test_autopilot_restart_detected_and_resynced(
    stack: FlightStack, row: Any, px4_link: str
) -> None:
    f = stack.make(px4_link=px4_link)
    c = f.client
    assert c.wait_state("ready", 30.0) == "ready", f.log_tail()
    time.sleep(0.5)
    boot0 = f.sim.status()["boot_count"]
    n_events0 = len(f.events())
    downtime_s = 2.0
    t0 = time.monotonic()
    f.sim.call("restart", downtime_s=downtime_s)
    # poll the service's state (telemetry) until it is ready again after leaving ready
    states: list[tuple[float, str]] = []
    t_ready = None
    while time.monotonic() - t0 < 20.0:
        s = str((c.last() or {}).get("state"))
        now = time.monotonic() - t0
        if not states or states[-1][1] != s:
            states.append((now, s))
        left = any(x != "ready" for _, x in states)
        if left and s == "ready":
            t_ready = now
            break
        time.sleep(0.02)
    st = c.status()
    assert st is not None
    events = [e for e in st["events"] if e["kind"] == "px4_restart"]
    t_detect = events[-1]["t_s"] - t0 if events else None
    row.figure(
        t_ready,
        detected_after_s=t_detect,
        downtime_s=downtime_s,
        states=states,
    )
    assert f.sim.status()["boot_count"] == boot0 + 1
    # the service noticed the reboot (the IMU's boot time went back), after the downtime
    assert len(f.events()) > n_events0 and events, st["events"]
    assert downtime_s - 0.05 <= t_detect <= downtime_s + 1.0, t_detect
    # it was not ready while PX4 was silent, and ready again only after PX4 was back
    t_left = next(t for t, s in states if s != "ready")
    assert t_left < downtime_s, states
    assert t_ready is not None and downtime_s < t_ready < downtime_s + 5.0, states
    assert st["prearm"] == [], st["prearm"]
    assert st["px4"]["imu_age_s"] < 0.1 and st["px4"]["attitude_age_s"] < 0.2, st["px4"]
    # the re-synced link flies: take-off after the restart
    fly_up(f, 0.6)
    assert wait_for(lambda: f.sim.status()["p_enu_m"][2] > 0.4, 5.0), f.sim.status()
    assert f.sim.status()["mode"] == "Offboard"
