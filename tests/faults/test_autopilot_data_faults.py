"""Fault row 26: bad data from the autopilot. The simulated PX4 keeps sending HIGHRES_IMU,
ATTITUDE(_QUATERNION) and LOCAL_POSITION_NED at their rates, but with non-finite or
implausible values, frozen values or stamps that jump (``bad_telemetry`` on the
simulator's control channel, :class:`sim.autopilot.faults.DataFaults`). The service must
drop each such sample where it enters (:mod:`companion.io.px4`), count it by stream and
reason, fly on through a short burst, and hold on mocap when the IMU stays bad (then
resume once it is good again).

The tests share the session's flight (``airborne``): two fly through their fault, the last
ends the flight (IMU bad and mocap lost: PX4 Land). Times are CLOCK_MONOTONIC, shared by
the test, the simulator and the service.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from companion.service.config import load_service_config
from sim.harness import Flight, wait_for
from tests.faults.fault_tools import LINKS, Recorder, event_after, first, modes_since, timeline

pytestmark = [pytest.mark.timeout(150)]

CFG = load_service_config()
SAFETY = CFG.safety

#: each burst is shorter than safety.px4_data_hold_after_s: dropped and counted, flown through
BURST_S = 0.25
#: (stream, injected kind, the service's reason, the message the service reads)
BURSTS = [
    ("imu", "non_finite", "non_finite", "HIGHRES_IMU"),
    ("imu", "implausible", "out_of_range", "HIGHRES_IMU"),
    ("imu", "time_jump", "time_jump", "HIGHRES_IMU"),
    ("attitude", "non_finite", "non_finite", "ATTITUDE_QUATERNION"),
    ("attitude", "implausible", "quaternion_norm", "ATTITUDE_QUATERNION"),
    ("attitude", "time_back", "time_backwards", "ATTITUDE_QUATERNION"),
    ("local_position", "non_finite", "non_finite", "LOCAL_POSITION_NED"),
    ("local_position", "implausible", "out_of_range", "LOCAL_POSITION_NED"),
]
#: the topic PX4's Zenoh bridge carries each of those in (the simulator counts it so); the
#: Zenoh link reads the local position from vehicle_odometry at most every 20 ms
#: (``zenoh_ingest.MIN_INTERVAL_S``: half of PX4's 100 Hz), so only those samples can be
#: dropped for their content
ZENOH_TOPIC = {
    "HIGHRES_IMU": "sensor_combined",
    "ATTITUDE_QUATERNION": "vehicle_attitude",
    "LOCAL_POSITION_NED": "vehicle_odometry",
}


def _status(f: Flight) -> dict[str, Any]:
    st = f.client.status()
    assert st is not None, "no status reply"
    return st


def _rejected(st: dict[str, Any]) -> dict[tuple[str, str], int]:
    return {
        (stream, reason): n
        for stream, reasons in st["counters"]["px4_rejected"].items()
        for reason, n in reasons.items()
    }


def _delta(a: dict[Any, int], b: dict[Any, int]) -> dict[Any, int]:
    return {k: b.get(k, 0) - a.get(k, 0) for k in set(a) | set(b) if b.get(k, 0) != a.get(k, 0)}


@pytest.mark.fault_row(26, "bad data from the autopilot (NaN, implausible, stamps)", unit="m")
@pytest.mark.parametrize("airborne", LINKS, indirect=True)
def test_row26_bad_samples_are_dropped_counted_and_flown_through(
    airborne: Flight, row, request: pytest.FixtureRequest
) -> None:
    f = airborne
    zenoh = request.node.callspec.params["airborne"] == "zenoh"
    confirm = CFG.mavlink.px4_stamp_confirm_samples
    s_first = s_prev = _status(f)
    sent_prev = f.sim.call("telemetry_corrupted")
    bursts: list[dict[str, Any]] = []
    with Recorder(f) as rec:
        time.sleep(0.3)
        t0 = time.monotonic()
        for stream, kind, reason, mav_msg in BURSTS:
            msg = ZENOH_TOPIC[mav_msg] if zenoh else mav_msg
            f.sim.call("bad_telemetry", stream=stream, kind=kind, duration_s=BURST_S)
            time.sleep(BURST_S + 0.3)
            st, sent = _status(f), f.sim.call("telemetry_corrupted")
            rej = _delta(_rejected(s_prev), _rejected(st))
            bursts.append(
                {
                    "stream": stream,
                    "kind": kind,
                    "reason": reason,
                    "sent": sent.get(msg, 0) - sent_prev.get(msg, 0),
                    "rejected": {f"{s}/{r}": n for (s, r), n in sorted(rej.items())},
                    "n": rej.get((stream, reason), 0),
                }
            )
            s_prev, sent_prev = st, sent
        time.sleep(1.0)
        t1 = time.monotonic()
    s1 = _status(f)
    err = rec.tracking_errors(t0, t1)
    tm_rejected = rec.telemetry()[-1]["px4"]["rejected"]
    clock = _delta(s_first["counters"]["px4_clock"], s1["counters"]["px4_clock"])
    row.figure(
        float(err.max()),
        bursts=[(b["stream"], b["kind"], b["sent"], b["rejected"]) for b in bursts],
        clock=clock,
        max_px4_data_bad_s=max(m["px4"]["data_bad_s"] for m in rec.telemetry()),
    )
    for b in bursts:
        assert b["sent"] > 0, b
        if b["kind"] in ("non_finite", "implausible"):
            # every corrupted sample of the stream the service reads was dropped, for its
            # reason, and nothing else was
            if zenoh and b["stream"] == "local_position":  # decimated before decoding
                assert b["sent"] * 0.3 <= b["n"] <= b["sent"] * 0.6 + 1, b
            else:
                assert b["n"] == b["sent"], b
            assert sum(b["rejected"].values()) == b["n"], b
        else:
            # a stamp step: dropped until confirm_samples agree (the last of them is taken
            # as the new clock, and the stream followed), and again when it steps back
            assert confirm - 1 <= b["n"] <= 2 * confirm, b
    # the steps re-anchored the clocks: the stream was followed again, not lost; a step
    # back in flight is not taken for a reboot
    assert clock.get("imu_reanchors", 0) >= 2 and clock.get("attitude_reanchors", 0) >= 1, clock
    assert clock.get("imu_restarts", 0) == 0, clock
    # the counts are in the telemetry too
    assert tm_rejected["imu"].get("non_finite", 0) >= bursts[0]["n"], tm_rejected
    # flown through: no hold, no failsafe, no PX4 mode change, the hover kept
    assert {s for _, s in rec.states()} == {"flying"}, rec.states()
    assert modes_since(f, t0 - 0.3) == [], modes_since(f, t0 - 0.3)
    assert s1["counters"]["vehicle_failsafes"] == s_first["counters"]["vehicle_failsafes"]
    assert err.size > 50 and float(err.max()) < 0.05, err.max()


@pytest.mark.fault_row(26, "bad data from the autopilot (IMU frozen 2 s)", unit="s")
@pytest.mark.parametrize("airborne", LINKS, indirect=True)
def test_row26_frozen_imu_holds_on_mocap_then_resumes(
    airborne: Flight, row, request: pytest.FixtureRequest
) -> None:
    f = airborne
    frozen_s = 2.0
    s0 = _status(f)
    with Recorder(f) as rec:
        time.sleep(0.3)
        t0 = time.monotonic()
        p_hover = rec.truth_at(t0)
        f.sim.call("bad_telemetry", stream="imu", kind="frozen", duration_s=frozen_s)
        resumed = wait_for(
            lambda: event_after(f, t0, "resume:") is not None,
            frozen_s + SAFETY.px4_data_resume_after_s + 3.0,
            0.1,
        )
        time.sleep(0.5)
    s1 = _status(f)
    t_hold = event_after(f, t0, "suspend: PX4 IMU data rejected")
    t_resume = event_after(f, t0, "resume:")
    t_att = event_after(f, t0, "attitude setpoints (PX4 closes attitude)")
    t_rates = event_after(f, t0, "PX4 IMU data good again: rate setpoints")
    tm = [m for m in rec.telemetry() if t0 <= float(m["t_s"]) <= t0 + frozen_s]
    modes_est = {m["estimator"]["mode"] for m in tm if float(m["t_s"]) > t0 + 0.3}
    dev = max(float(np.linalg.norm(s.p_enu_m - p_hover)) for s in rec.truth if s.t_s >= t0)
    frozen = _delta(_rejected(s0), _rejected(s1)).get(("imu", "frozen"), 0)
    row.figure(
        t_hold,
        attitude_setpoints_after_s=t_att,
        rate_setpoints_after_fault_s=None if t_rates is None else t_rates - frozen_s,
        resume_after_fault_s=None if t_resume is None else t_resume - frozen_s,
        max_deviation_m=dev,
        frozen_samples_dropped=frozen,
        estimator_modes=sorted(modes_est),
        states=[(round(t - t0, 3), s) for t, s in rec.states()],
    )
    assert resumed, (f.events(), f.log_tail())
    assert t_hold is not None, f.events()
    # held on the estimate once the IMU was bad for px4_data_hold_after_s (a 100 Hz stream:
    # the first frozen sample is accepted, every later one dropped)
    assert SAFETY.px4_data_hold_after_s <= t_hold <= SAFETY.px4_data_hold_after_s + 0.3, t_hold
    assert frozen >= 0.8 * 100 * frozen_s, frozen
    # without the IMU the estimator ran on mocap alone, PX4 closed the attitude loop on
    # board (attitude setpoints, once the estimator had lost the IMU), and the vehicle held
    # its place (on rate setpoints closed through a mocap-only attitude it oscillated to
    # 18 deg and 10-16 cm within 2 s)
    assert "mocap_only" in modes_est, modes_est
    est_timeout = CFG.estimator.imu_timeout_s
    assert t_att is not None and est_timeout <= t_att < SAFETY.px4_data_hold_after_s, t_att
    assert dev < 0.05, dev
    # never left offboard, no failsafe; resumed once the IMU was good for the resume time
    assert modes_since(f, t0 - 0.3) == [], modes_since(f, t0 - 0.3)
    assert all(s.mode == "Offboard" and s.armed for s in rec.truth), rec.modes()
    assert t_resume is not None and t_resume >= frozen_s + SAFETY.px4_data_resume_after_s - 0.05
    assert t_rates is not None and t_rates >= frozen_s + SAFETY.px4_data_resume_after_s - 0.05
    assert f.client.wait_state("flying", 2.0) == "flying"
    # the stream kept its rate: the service did not take the drops for lost message rates
    assert event_after(f, t0, "requesting message rates") is None, f.events()
    if request.node.callspec.params["airborne"] == "zenoh":  # PX4's uORB topics, both kinds
        kinds = {k for _, k, _ in f.sim.call("setpoint_log", since_s=t0)}
        assert {"vehicle_attitude_setpoint", "vehicle_rates_setpoint"} <= kinds, kinds


@pytest.mark.fault_row(26, "bad data from the autopilot (IMU frozen, then mocap lost)", unit="s")
@pytest.mark.parametrize("airborne", LINKS, indirect=True)
def test_row26_imu_bad_and_mocap_lost_lands_at_once(airborne: Flight, row) -> None:
    """Nothing left to hold on: PX4 Land as soon as mocap is stale too (the mocap rules
    alone would hold, then land after safety.mocap_land_after_s). Runs last of the module:
    it ends the shared flight (the next fly-through row builds a new one)."""
    f = airborne
    f.sim.call("bad_telemetry", stream="imu", kind="frozen", duration_s=30.0)
    assert f.client.wait_state("suspended", 2.0) == "suspended", f.events()
    time.sleep(0.5)
    t0 = time.monotonic()
    f.sim.call("mocap_gap", duration_s=30.0)
    assert f.client.wait_state("px4_land", 5.0) == "px4_land", f.events()
    # read at once: the landing's own events soon push it out of the status' last 20
    t_land = event_after(f, t0, "land: PX4 IMU data rejected")
    rows = timeline(f, t0, 20.0)
    row.figure(t_land, px4_land_s=first(rows, mode="Land"), timeline=rows)
    assert t_land is not None, f.events()
    # well before the mocap rules alone would act (hold at mocap_hold_after_s, land at
    # mocap_land_after_s): the IMU's hold had nothing left to hold on
    assert t_land < SAFETY.mocap_hold_after_s, t_land
    assert first(rows, mode="Land") < SAFETY.mocap_land_after_s, rows
    assert rows[-1][3] is False, f"not disarmed: {rows}"
    assert f.sim.status()["landed"]
