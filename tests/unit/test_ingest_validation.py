"""Fault row 26's pure parts: the checks PX4's telemetry passes where it enters the service
(:mod:`companion.io.px4`), the supervisor's rule on bad PX4 data
(:class:`companion.service.safety.SafetySupervisor`) and the simulator's injection of bad
data (:class:`sim.autopilot.faults.DataFaults`)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from companion.io import px4
from companion.io.px4 import (
    STAMP_OK,
    STAMP_REANCHOR,
    STAMP_RESTART,
    StampGate,
    StampLimits,
    StreamCheck,
)
from companion.service.config import load_service_config
from companion.service.lifecycle import State
from companion.service.safety import Fence, SafetySupervisor, SupervisorInputs
from companion.types import VehicleState
from sim.autopilot.faults import DataFaults

pytestmark = pytest.mark.unit

S = load_service_config().safety
FENCE = Fence(S.fence_min_enu_m, S.fence_max_enu_m)
NAN, INF = math.nan, math.inf


# --- value checks ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("gyro", "accel", "reason"),
    [
        ((NAN, 0.0, 0.0), (0.0, 0.0, -9.8), "non_finite"),
        ((0.0, 0.0, 0.0), (0.0, INF, -9.8), "non_finite"),
        ((0.0, -35.1, 0.0), (0.0, 0.0, -9.8), "out_of_range"),
        ((0.0, 0.0, 0.0), (0.0, 0.0, -160.1), "out_of_range"),  # 16.3 g
    ],
)
def test_imu_values_beyond_the_sensor_are_rejected_with_their_reason(gyro, accel, reason) -> None:
    with pytest.raises(px4.ImuReject) as exc:
        px4.check_imu(gyro, accel, 35.0, 160.0)
    assert exc.value.reason == reason
    px4.check_imu((0.0, 35.0, -35.0), (160.0, 0.0, -160.0), 35.0, 160.0)  # full scale: fine


@pytest.mark.parametrize(
    ("q", "reason"),
    [
        ((NAN, 0.0, 0.0, 0.0), "non_finite"),
        ((1.0, INF, 0.0, 0.0), "non_finite"),
        ((1.5, 0.0, 0.0, 0.0), "quaternion_norm"),
        ((0.0, 0.0, 0.0, 0.0), "quaternion_norm"),
        ((0.5, 0.5, 0.5, 0.4), "quaternion_norm"),  # norm 0.95
    ],
)
def test_attitude_that_is_not_a_unit_quaternion_is_rejected(q, reason) -> None:
    with pytest.raises(px4.ImuReject) as exc:
        px4.check_attitude(q, 0.01)
    assert exc.value.reason == reason


def test_attitude_within_float32_rounding_of_unit_norm_passes() -> None:
    h = math.sqrt(0.5)
    px4.check_attitude((h, 0.0, 0.0, h * (1 + 1e-6)), 0.01)
    px4.check_attitude((1.005, 0.0, 0.0, 0.0), 0.01)


@pytest.mark.parametrize(
    ("p", "v", "reason"),
    [
        ((NAN, 0.0, -1.0), (0.0, 0.0, 0.0), "non_finite"),
        ((0.0, 0.0, -1.0), (0.0, 0.0, INF), "non_finite"),
        ((1.0e5, 0.0, -1.0), (0.0, 0.0, 0.0), "out_of_range"),
        ((0.0, 0.0, -1.0), (0.0, 0.0, 500.0), "out_of_range"),
    ],
)
def test_local_position_out_of_physical_range_is_rejected(p, v, reason) -> None:
    with pytest.raises(px4.ImuReject) as exc:
        px4.check_local_position(p, v, 1000.0, 50.0)
    assert exc.value.reason == reason
    px4.check_local_position((999.0, -999.0, -2.0), (49.0, 0.0, -49.0), 1000.0, 50.0)


# --- stamps ---------------------------------------------------------------------------------

OFFSET = 5000.0  # receiver monotonic - PX4 boot time (s)


def _stream(gate: StampGate, stamps: list[float], arrivals: list[float]) -> list[str]:
    return [gate.check(s, a) for s, a in zip(stamps, arrivals, strict=True)]


def test_a_stream_with_fifo_jitter_a_link_loss_and_a_backlog_is_all_accepted() -> None:
    rng = random.Random(1)
    gate = StampGate()
    stamps = [30.0 + 0.01 * k for k in range(2000)]
    arrivals, last = [], 0.0
    for k, s in enumerate(stamps):
        a = s + OFFSET + 0.001 + rng.uniform(0.0, 0.05)  # 50 ms jitter, order kept
        if 500 <= k < 800:  # a 3 s link loss: these arrive never; the rest late
            continue
        if 1200 <= k < 1235:  # the receiver stalled 0.35 s: the backlog arrives at once
            a = stamps[1235] + OFFSET
        last = max(last, a)
        arrivals.append(last)
    kept = [s for k, s in enumerate(stamps) if not 500 <= k < 800]
    assert set(_stream(gate, kept, arrivals)) == {STAMP_OK}
    assert gate.reanchors == gate.restarts == 0


def test_repeated_backward_and_single_glitched_stamps_are_rejected_without_reanchoring() -> None:
    gate = StampGate()
    out = _stream(
        gate,
        [10.00, 10.01, 10.01, 10.005, 15.02, 10.03, 10.04],
        [t + OFFSET for t in (10.00, 10.01, 10.015, 10.02, 10.02, 10.03, 10.04)],
    )
    assert (
        out
        == [STAMP_OK, STAMP_OK, "stamp_repeated", "time_backwards", "time_jump"] + [STAMP_OK] * 2
    )
    assert gate.reanchors == 0


@pytest.mark.parametrize(("step_s", "reason"), [(5.0, "time_jump"), (-0.3, "time_backwards")])
def test_a_clock_step_is_followed_after_confirm_samples(step_s: float, reason: str) -> None:
    limits = StampLimits(max_jump_s=0.5, confirm_samples=10)
    gate = StampGate(limits)
    t = [20.0 + 0.01 * k for k in range(60)]
    stamps = [s + (step_s if k >= 20 else 0.0) for k, s in enumerate(t)]
    out = _stream(gate, stamps, [s + OFFSET for s in t])
    assert out[:20] == [STAMP_OK] * 20
    assert out[20:29] == [reason] * 9  # confirm_samples - 1 rejected ...
    assert out[29] == STAMP_REANCHOR  # ... the 10th agreeing one becomes the new clock
    assert out[30:] == [STAMP_OK] * 30
    assert gate.restarts == 0


def test_a_reboot_is_boot_time_back_to_near_zero_after_a_silence() -> None:
    gate = StampGate()
    assert gate.check(300.0, OFFSET + 300.0) == STAMP_OK
    # PX4 silent 2 s, then a fresh boot counts from 0
    assert gate.check(0.05, OFFSET + 302.0) == STAMP_RESTART
    assert gate.check(0.06, OFFSET + 302.01) == STAMP_OK
    # a step back of 5 s in a long flight, without a silence, is not a reboot
    gate = StampGate()
    assert gate.check(300.0, OFFSET + 300.0) == STAMP_OK
    assert gate.check(295.01, OFFSET + 300.01) == "time_backwards"
    assert gate.restarts == 0


def test_stamps_that_never_advance_never_reanchor() -> None:
    gate = StampGate(StampLimits(confirm_samples=3))
    assert gate.check(40.0, OFFSET + 40.0) == STAMP_OK
    out = [gate.check(40.0, OFFSET + 40.0 + 0.01 * k) for k in range(1, 50)]
    assert set(out) == {"stamp_repeated"} and gate.reanchors == 0


# --- the stream bookkeeping -----------------------------------------------------------------


def test_identical_values_are_frozen_only_while_moving() -> None:
    chk = StreamCheck("imu", StampLimits())
    v = (0.0, 0.0, -9.81, 0.01, 0.0, 0.0)
    assert chk.admit(v, 1.00, OFFSET + 1.00, moving=False) == STAMP_OK
    assert chk.admit(v, 1.01, OFFSET + 1.01, moving=False) == STAMP_OK  # a still simulator
    assert chk.admit(v, 1.02, OFFSET + 1.02, moving=True) == "frozen"
    assert chk.admit(v, 1.03, OFFSET + 1.03, moving=True) == "frozen"
    assert chk.admit((*v[:5], 0.001), 1.04, OFFSET + 1.04, moving=True) == STAMP_OK
    assert chk.counts() == {"frozen": 2} and chk.accepted == 3


def test_bad_for_counts_from_the_last_accepted_sample_while_only_rejects_come() -> None:
    chk = StreamCheck("attitude", StampLimits())
    q = (1.0, 0.0, 0.0, 0.0)
    assert chk.bad_for_s(0.0) == 0.0
    assert chk.admit(q, 1.0, 10.0, moving=True) == STAMP_OK
    assert chk.bad_for_s(10.5) == 0.0  # silent, not bad
    chk.reject("non_finite", 10.02)
    assert chk.bad_for_s(10.5) == pytest.approx(0.5)
    assert chk.admit((0.0, 1.0, 0.0, 0.0), 1.6, 10.6, moving=True) == STAMP_OK
    assert chk.bad_for_s(10.7) == 0.0
    assert chk.last_reason == "non_finite" and chk.counts() == {"non_finite": 1}
    never = StreamCheck("local_position")
    never.reject("out_of_range", 1.0)
    assert never.bad_for_s(2.0) == math.inf


# --- the supervisor's rule ------------------------------------------------------------------


def _inputs(t: float, **kw: object) -> SupervisorInputs:
    q = np.array([1.0, 0.0, 0.0, 0.0])
    est = VehicleState(
        t_s=t,
        p_enu_m=np.array([0.0, 0.0, 1.0]),
        v_enu_m_s=np.zeros(3),
        R_enu_flu=np.eye(3),
        omega_flu_rad_s=np.zeros(3),
        a_enu_m_s2=np.zeros(3),
    )
    base: dict[str, object] = {
        "now_s": t,
        "state": State.FLYING,
        "mocap_age_s": 0.01,
        "mocap_frozen": False,
        "estimate": est,
        "mocap_q_enu_flu": q,
        "px4_q_enu_flu": q,
        "px4_attitude_age_s": 0.01,
        "imu_age_s": 0.005,
        "nonfinite_streak": 0,
    }
    base.update(kw)
    return SupervisorInputs(**base)  # type: ignore[arg-type]


def test_bad_px4_data_is_flagged_then_held_on_mocap_then_landed() -> None:
    sup = SafetySupervisor(S, FENCE)
    why = "PX4 IMU data rejected for 0.30 s (frozen)"
    d = sup.evaluate(_inputs(1.0, px4_data_bad_s=0.3, px4_data_bad_why=why))
    assert d.action == "" and "px4_data_rejected" in d.flags
    d = sup.evaluate(_inputs(1.3, px4_data_bad_s=S.px4_data_hold_after_s, px4_data_bad_why=why))
    assert d.action == "suspend" and d.reason == why
    d = sup.evaluate(_inputs(2.0, state=State.SUSPENDED, px4_data_bad_s=1.2))
    assert d.action == "" and d.level == "holding"
    d = sup.evaluate(_inputs(9.0, state=State.SUSPENDED, px4_data_bad_s=S.px4_data_land_after_s))
    assert d.action == "land"


def test_bad_px4_data_with_stale_mocap_lands_at_once() -> None:
    sup = SafetySupervisor(S, FENCE)
    d = sup.evaluate(
        _inputs(
            1.0,
            state=State.SUSPENDED,
            px4_data_bad_s=S.px4_data_hold_after_s + 0.1,
            mocap_age_s=S.mocap_stale_s + 0.01,  # far below mocap_land_after_s
        )
    )
    assert d.action == "land" and "mocap stale" in d.reason


def test_resume_needs_px4_data_good_for_the_resume_time_as_well_as_fresh_mocap() -> None:
    sup = SafetySupervisor(S, FENCE)
    sup.evaluate(_inputs(1.0, state=State.SUSPENDED, px4_data_bad_s=1.0))
    t = 1.02  # good from here on, mocap fresh all along
    d = sup.evaluate(_inputs(t + S.px4_data_resume_after_s - 0.1, state=State.SUSPENDED))
    assert d.action == ""
    d = sup.evaluate(_inputs(t + S.px4_data_resume_after_s + 0.05, state=State.SUSPENDED))
    assert d.action == "resume"


# --- the simulator's injection --------------------------------------------------------------


def test_data_faults_corrupt_only_inside_their_window() -> None:
    df = DataFaults()
    imu = (0.1, 0.2, -9.8, 0.01, 0.02, 0.03)
    df.set(10.0, "imu", "non_finite", 0.5)
    assert df.apply("imu", "HIGHRES_IMU", 9.99, 1.0, imu) == (1.0, imu)
    t, v = df.apply("imu", "HIGHRES_IMU", 10.1, 1.1, imu)
    assert t == 1.1 and all(math.isnan(x) for x in v)
    assert df.apply("imu", "HIGHRES_IMU", 10.5, 1.5, imu) == (1.5, imu)  # over
    assert df.counters() == {"HIGHRES_IMU": 1}


def test_data_faults_implausible_frozen_and_shifted_stamps() -> None:
    df = DataFaults()
    df.set(0.0, "imu", "implausible", 1.0)
    _, v = df.apply("imu", "HIGHRES_IMU", 0.1, 1.0, (0.0, 0.0, -9.8, 0.0, 0.0, 0.0))
    with pytest.raises(px4.ImuReject):
        px4.check_imu(v[3:], v[:3], 35.0, 160.0)
    df.set(0.0, "attitude", "implausible", 1.0)
    _, q = df.apply("attitude", "ATTITUDE_QUATERNION", 0.1, 1.0, (1.0, 0.0, 0.0, 0.0))
    with pytest.raises(px4.ImuReject):
        px4.check_attitude(q, 0.01)  # type: ignore[arg-type]
    df.set(0.0, "local_position", "frozen", 1.0)
    first = df.apply("local_position", "LOCAL_POSITION_NED", 0.1, 1.0, (1, 2, 3, 4, 5, 6))
    later = df.apply("local_position", "LOCAL_POSITION_NED", 0.2, 1.1, (9, 9, 9, 9, 9, 9))
    assert later == (1.1, first[1])  # the window's first values, new stamps
    df.set(0.0, "attitude", "time_jump", 1.0)
    assert df.apply("attitude", "ATTITUDE", 0.1, 1.0, (0.0,) * 6)[0] == pytest.approx(6.0)
    df.set(0.0, "attitude", "time_back", 1.0, offset_s=-0.25)
    assert df.apply("attitude", "ATTITUDE", 0.1, 1.0, (0.0,) * 6)[0] == pytest.approx(0.75)
    with pytest.raises(ValueError, match="stream"):
        df.set(0.0, "gps", "frozen", 1.0)
    with pytest.raises(ValueError, match="kind"):
        df.set(0.0, "imu", "melted", 1.0)
