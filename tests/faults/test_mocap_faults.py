"""Fault matrix (issue 6), mocap rows 1, 2, 4, 5, 6, 7 (in flight), 8 and 9: the real
stack (service + MAVSDK + Zenoh + ``sim.autopilot`` + JSBSim) under mocap that pauses,
freezes, lies, jumps, arrives in the wrong frame, is malformed, reordered or late.

Fly-through rows (1, 2, 5, 6, 8, 9) share one flight (``airborne``) and leave it hovering
at the origin; rows that end the flight (4, 7) build their own ``stack``.

Behaviour decided here (row 6, a 5 m pose jump): a jump shorter than the estimator's
reset window (``reset_after_rejections`` consistent gated samples, 12 at 120 Hz = 0.1 s)
is an outlier: every sample is gated by the innovation gate, nothing moves (estimate,
setpoints, vehicle) and nothing is forwarded to PX4. A jump that persists beyond the window
is taken as a moved mocap frame: the estimator resets once, the plan is re-anchored at the
new estimate (no setpoint step), and a second such jump in one flight
(``max_estimator_resets_in_flight``) aborts. Row 6 flies the short glitch.

Row 9 (200 ms late samples): ``[mocap] max_latency_s`` is 0.5 s, so 200 ms old samples are
*not* rejected by the age gate: the estimator fuses them with delay compensation (it
replays the IMU history from the sample's stamp, ``imu_history_samples`` = 1 s at 250 Hz);
duplicates and reordered (older) samples are rejected by the ingest's order gate
(``stamp_not_increasing``).
"""

from __future__ import annotations

import contextlib
import itertools
import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.io.cdr import PoseStampedMsg, encode_pose_stamped, stamp_from_seconds
from companion.io.mocap import default_key
from companion.io.zenoh_session import peer_config, tcp_endpoint
from companion.service.config import load_service_config
from companion.service.director.flying import PATH_LEAD_S
from sim.harness import Flight, FlightStack, fly_up, wait_for
from tests.faults.fault_tools import Recorder, event_after, first

SAFETY = load_service_config().safety
MOCAP_KEY = default_key("quad")

pytestmark = pytest.mark.timeout(150)


# --- helpers -------------------------------------------------------------------------------


def watch(
    f: Flight, t_from: float, seconds: float, on_poll: Any = None
) -> list[tuple[float, str, str, bool, bool]]:
    """(t since t_from, service state, PX4 mode, armed, mocap frozen) at every change,
    polled at 50 Hz, until ``seconds`` passed or the vehicle is disarmed with the service
    idle; ``on_poll()`` runs at each poll."""
    out: list[tuple[float, str, str, bool, bool]] = []
    t_end = t_from + seconds
    while time.monotonic() < t_end:
        if on_poll is not None:
            on_poll()
        tm = f.client.last()
        s = f.sim.status()
        r = (
            str(tm["state"]) if tm else "?",
            str(s["mode"]),
            bool(s["armed"]),
            bool(tm["mocap"]["frozen"]) if tm else False,
        )
        if not out or out[-1][1:] != r:
            out.append((time.monotonic() - t_from, *r))
        if not s["armed"] and tm and tm["state"] in ("waiting", "ready"):
            break
        time.sleep(0.02)
    return out


def states4(rows: list[tuple[float, str, str, bool, bool]]) -> list[tuple[float, str, str, bool]]:
    return [(t, s, m, a) for t, s, m, a, _ in rows]


def call_at(f: Flight, op: str, **kwargs: Any) -> float:
    """Call a simulator hook; the monotonic time it took effect (mid-point of the call)."""
    t0 = time.monotonic()
    f.sim.call(op, **kwargs)
    return 0.5 * (t0 + time.monotonic())


def status(f: Flight) -> dict[str, Any]:
    s = f.client.status()
    assert s is not None, "no status reply"
    return s


def fresh_status(f: Flight) -> dict[str, Any]:
    """A status whose ingest counters are newer than now (the service caches them 1 s)."""
    time.sleep(1.1)
    return status(f)


def rejected(s: dict[str, Any]) -> dict[str, int]:
    return dict(s["mocap_ingest"]["rejected"])


def delta(a: dict[str, int], b: dict[str, int]) -> dict[str, int]:
    return {k: b.get(k, 0) - a.get(k, 0) for k in set(a) | set(b) if b.get(k, 0) != a.get(k, 0)}


def missed_now(f: Flight) -> int:
    """The control loop's missed deadlines so far (telemetry, summary <= 0.5 s old)."""
    return int((f.client.last() or {})["timing"]["control"]["missed"])


def task_kind(f: Flight) -> str:
    return str(((f.client.last() or {}).get("task") or {}).get("kind", ""))


def recentre(f: Flight) -> None:
    """Back to hovering at (0, 0, 1) in offboard for the next shared-flight row."""
    p = np.array(f.sim.status()["p_enu_m"])
    if np.linalg.norm(p - np.array([0.0, 0.0, 1.0])) > 0.15:
        r = f.client.cmd("goto 0 0 1")
        assert r["accepted"], (r, f.events())

        def near() -> bool:
            s = f.sim.status()
            return bool(
                np.linalg.norm(np.array(s["p_enu_m"]) - [0.0, 0.0, 1.0]) < 0.1
                and np.linalg.norm(s["v_enu_m_s"]) < 0.15
            )

        wait_for(near, 10.0, 0.05)
    r = f.client.cmd("hover")
    assert r["accepted"], (r, f.events())


def assert_flew_through(rows: list[tuple[float, str, str, bool, bool]]) -> None:
    assert all(s == "flying" and m == "Offboard" and a for _, s, m, a, _ in rows), rows


@contextlib.contextmanager
def zenoh_peer(*endpoints: str) -> Iterator[zenoh.Session]:
    """A test session connected to the given endpoints; always closed."""
    session = zenoh.open(peer_config(connect=list(endpoints)))
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]


def valid_pose_bytes(p_enu_m: tuple[float, float, float], stamp_offset_s: float = 0.0) -> bytes:
    sec, nsec = stamp_from_seconds(time.time() + stamp_offset_s)
    msg = PoseStampedMsg(sec, nsec, "world", p_enu_m, (0.0, 0.0, 0.0, 1.0))
    return encode_pose_stamped(msg)


# --- row 1 ---------------------------------------------------------------------------------


@pytest.mark.fault_row(1, "mocap gap 0.3 s on the eight", unit="m")
def test_row01_gap_0_3s_on_the_eight_flies_through(airborne: Flight, row: Any) -> None:
    f = airborne
    r = f.client.cmd("path name=figure8 speed=1.2 duration=8")
    assert r["accepted"], r
    with Recorder(f) as rec:
        assert wait_for(lambda: task_kind(f) == "path", 15.0, 0.05), f.log_tail()
        time.sleep(PATH_LEAD_S + 2.0)  # well onto the eight
        t_gap = call_at(f, "mocap_gap", duration_s=0.3)
        rows = watch(f, t_gap, 1.5)
        time.sleep(0.3)
    track = rec.tracking_errors(t_gap, t_gap + 1.0)
    base = rec.tracking_errors(t_gap - 2.0, t_gap)
    est = rec.estimate_errors(t_gap, t_gap + 1.0)
    ages = [float(m["mocap"]["age_s"]) for m in rec.telemetry() if t_gap <= m["t_s"] <= t_gap + 1.0]
    row.figure(
        float(track.max()),
        baseline_max_tracking_error_m=float(base.max()),
        max_estimate_error_m=float(est.max()),
        max_mocap_age_s=max(ages),
        estimator_modes=sorted(
            {
                str(m["estimator"]["mode"])
                for m in rec.telemetry()
                if t_gap <= m["t_s"] <= t_gap + 1.0
            }
        ),
        timeline=rows,
    )
    assert wait_for(lambda: task_kind(f) == "hover", 10.0, 0.1), f.log_tail()
    row.details["events"] = f.events()[-6:]
    recentre(f)
    assert_flew_through(rows)  # no suspend, no PX4 mode change
    assert max(ages) < SAFETY.mocap_hold_after_s
    assert max(ages) > 0.25  # the gap happened
    assert float(est.max()) < 0.05
    assert float(track.max()) < float(base.max()) + 0.1, (track.max(), base.max())


# --- row 2 ---------------------------------------------------------------------------------


@pytest.mark.fault_row(2, "mocap gap 1 s", unit="m; s")
def test_row02_gap_1s_holds_on_the_estimate_then_resumes(airborne: Flight, row: Any) -> None:
    f = airborne
    with Recorder(f) as rec:
        time.sleep(0.3)
        t0 = call_at(f, "mocap_gap", duration_s=1.0)
        rows = watch(f, t0, 2.2)
    t_back = 1.0  # mocap publishes again (s after t0)
    t_hold = first(states4(rows), state="suspended")
    t_fly = next(t for t, s, *_ in rows if t > t_hold and s == "flying")
    resume_s = t_fly - t_back
    track = rec.tracking_errors(t0, t0 + 2.0)
    est = rec.estimate_errors(t0, t0 + 2.0)
    row.figure(
        {"error_m": float(track.max()), "resume_s": resume_s},
        hold_after_s=t_hold,
        max_estimate_error_m=float(est.max()),
        timeline=rows,
    )
    assert SAFETY.mocap_hold_after_s - 0.05 <= t_hold <= SAFETY.mocap_hold_after_s + 0.3, rows
    assert SAFETY.mocap_resume_after_s - 0.05 <= resume_s <= SAFETY.mocap_resume_after_s + 0.3
    assert all(m == "Offboard" and a for _, _, m, a, _ in rows), rows  # held by the service
    assert [s for _, s, *_ in rows] == ["flying", "suspended", "flying"], rows
    assert float(track.max()) < 0.15
    assert wait_for(lambda: task_kind(f) == "hover", 2.0, 0.05)
    recentre(f)


# --- row 4 ---------------------------------------------------------------------------------


@pytest.mark.fault_row(4, "mocap frozen (same pose, new stamps)", unit="s")
def test_row04_frozen_mocap_detected_hold_then_land(stack: FlightStack, row: Any) -> None:
    f = stack.make()
    fly_up(f)
    time.sleep(0.5)
    assert f.client.cmd("goto 1 0 1")["accepted"]
    assert wait_for(lambda: np.linalg.norm(f.sim.status()["v_enu_m_s"]) > 0.3, 3.0, 0.02)
    speed = float(np.linalg.norm(f.sim.status()["v_enu_m_s"]))
    t0 = call_at(f, "mocap_freeze", duration_s=60.0)  # a stuck tracker, for good
    frozen_at: list[float] = []  # the service's own detection stamp (monotonic), once seen

    def detected() -> None:
        st = f.client.status()
        since = ((st or {}).get("mocap") or {}).get("frozen_since_s")
        if since is not None and not frozen_at:
            frozen_at.append(float(since))

    rows = watch(f, t0, 25.0, on_poll=detected)
    # times by the service's own clock (events, the detector's stamp): the telemetry the
    # timeline polls showed them up to 0.4 s late on a busy host
    t_det = frozen_at[0] - t0 if frozen_at else next(t for t, *_, frozen in rows if frozen)
    s4 = states4(rows)
    t_hold = event_after(f, t0, "-> suspended") or first(s4, state="suspended")
    t_land = event_after(f, t0, "-> px4_land") or first(s4, state="px4_land")
    row.figure(t_det, speed_m_s=speed, hold_s=t_hold, land_s=t_land, timeline=rows)
    assert t_det <= SAFETY.mocap_frozen_after_s + 0.15, rows
    assert t_det < t_hold < t_land, rows
    assert t_hold <= t_det + SAFETY.mocap_hold_after_s + 0.2, rows
    assert t_land <= t_det + SAFETY.mocap_land_after_s + 0.3, rows
    # PX4 leaves Offboard only when the service commands Land: timed by the service's own
    # event (CLOCK_MONOTONIC, as here), not by the 20 Hz telemetry, which showed the state
    # up to 170 ms after the mode it commanded on a busy host
    st = status(f)
    t_cmd = next(e["t_s"] for e in st["events"] if "-> px4_land" in e["text"]) - t0
    assert first(s4, mode="Land") >= t_cmd - 0.02, (t_cmd, rows)
    assert all(m == "Offboard" for t, _, m, _, _ in rows if t < t_cmd), (t_cmd, rows)
    assert rows[-1][3] is False, f"not disarmed: {rows}"
    assert f.sim.status()["landed"]
    assert st["counters"]["frozen_detections"] >= 1


# --- row 5 ---------------------------------------------------------------------------------


@pytest.mark.fault_row(5, "NaN / Inf fields, non-unit quaternion", unit="messages")
def test_row05_non_finite_and_bad_quaternion_rejected_nothing_forwarded(
    airborne: Flight, row: Any
) -> None:
    f = airborne
    burst_s = 0.2  # flown through; longer bursts take the stale-mocap path (row 2/3)
    s0 = fresh_status(f)
    nf0 = dict(f.sim.call("nonfinite_rx"))
    m0 = dict(f.sim.status()["mocap"])
    t0 = time.monotonic()
    rows: list[tuple[float, str, str, bool, bool]] = []
    for op, kwargs in (
        ("mocap_non_finite", {}),
        ("mocap_infinite", {}),
        ("mocap_bad_quaternion", {"scale": 2.0}),
        ("mocap_bad_quaternion", {"scale": 0.0}),
    ):
        t = call_at(f, op, duration_s=burst_s, **kwargs)
        rows += [(t - t0 + dt, *rest) for dt, *rest in watch(f, t, burst_s + 0.5)]
    s1 = fresh_status(f)
    nf1 = dict(f.sim.call("nonfinite_rx"))
    m1 = dict(f.sim.status()["mocap"])
    rej = delta(rejected(s0), rejected(s1))
    leaked = sum(nf1.values()) - sum(nf0.values())
    published = {k: m1[k] - m0[k] for k in ("non_finite", "infinite", "bad_quaternion")}
    # checked once, at the ingest: nothing of the bursts reached the estimator's gate
    est_d = {
        k: s1["estimator_stats"][k] - s0["estimator_stats"][k]
        for k in ("mocap_rejected_gated", "mocap_resets")
    }
    row.figure(
        leaked,
        published_bad=published,
        ingest_rejected=rej,
        estimator_rejected=est_d,
        forwarded=s1["counters"]["mocap_forwarded"] - s0["counters"]["mocap_forwarded"],
    )
    assert leaked == 0, (nf0, nf1)
    assert published["non_finite"] >= 15 and published["infinite"] >= 15, published
    assert published["bad_quaternion"] >= 30, published
    # every bad sample was rejected at the ingest, by reason
    assert rej.get("non_finite", 0) >= published["non_finite"] + published["infinite"] - 2, rej
    assert rej.get("quat_norm", 0) >= published["bad_quaternion"] - 2, rej
    assert all(v == 0 for v in est_d.values()), est_d
    assert all(s == "flying" and m == "Offboard" and a for _, s, m, a, _ in rows), rows


# --- row 6 ---------------------------------------------------------------------------------


def _setpoint_steps(log: list[list[Any]], t_from: float, t_to: float) -> tuple[float, float, float]:
    """Largest step between consecutive SET_ATTITUDE_TARGET setpoints in [t_from, t_to]:
    (body rate, rad/s (norm of the difference), thrust, normalised, time of the largest
    rate step)."""
    sp = [(t, np.array(v, dtype=float)) for t, k, v in log if k == "SET_ATTITUDE_TARGET"]
    w_max = thr_max = 0.0
    t_w = math.nan
    for (ta, a), (tb, b) in itertools.pairwise(sp):
        if t_from <= ta and tb <= t_to:
            w = float(np.linalg.norm(b[:3] - a[:3]))
            if w > w_max:
                w_max, t_w = w, tb
            thr_max = max(thr_max, abs(float(b[3] - a[3])))
    return w_max, thr_max, t_w


@pytest.mark.fault_row(6, "pose jumps 5 m", unit="rad/s")
def test_row06_short_5m_jump_is_gated_no_setpoint_step(airborne: Flight, row: Any) -> None:
    f = airborne
    s0 = status(f)
    p0 = np.array(f.sim.status()["p_enu_m"])
    t_start = time.monotonic()
    time.sleep(1.5)  # baseline
    t_j = call_at(f, "mocap_jump", offset_enu_m=(5.0, 0.0, 0.0), duration_s=0.08)
    rows = watch(f, t_j, 1.5)
    p1 = np.array(f.sim.status()["p_enu_m"])
    log = f.sim.call("setpoint_log", since_s=t_start - 0.1)
    s1 = status(f)
    base_w, base_thr, _ = _setpoint_steps(log, t_start, t_j - 0.05)
    jump_w, jump_thr, t_w = _setpoint_steps(log, t_j - 0.05, t_j + 1.5)
    es0, es1 = s0["estimator_stats"], s1["estimator_stats"]
    gated = es1["mocap_rejected_gated"] - es0["mocap_rejected_gated"]
    resets = es1["mocap_resets"] - es0["mocap_resets"]
    jumped = int(f.sim.status()["mocap"]["jumped"])
    row.figure(
        jump_w,
        baseline_rate_step_rad_s=base_w,
        largest_step_at_s=t_w - t_j,
        thrust_step=jump_thr,
        baseline_thrust_step=base_thr,
        gated=gated,
        resets=resets,
        jumped_samples=jumped,
        drift_m=float(np.linalg.norm(p1 - p0)),
    )
    assert jumped >= 1, "the publisher sent no jumped sample (stalled?)"
    assert resets == 0 and gated >= jumped - 1, (gated, resets, jumped)
    assert jump_w <= 1.5 * base_w + 0.05, (jump_w, base_w)
    assert jump_thr <= 1.5 * base_thr + 0.02, (jump_thr, base_thr)
    assert float(np.linalg.norm(p1 - p0)) < 0.1
    assert_flew_through(rows)


# --- row 7 ---------------------------------------------------------------------------------


@pytest.mark.fault_row(7, "mocap in the wrong frame (in flight)", unit="s")
def test_row07_wrong_frame_in_flight_divergence_detected_lands(
    stack: FlightStack, row: Any
) -> None:
    f = stack.make()
    fly_up(f)
    time.sleep(0.5)
    p0 = np.array(f.sim.status()["p_enu_m"])
    t0 = call_at(f, "mocap_wrong_frame", frame="ned")
    rows = watch(f, t0, 25.0)
    s4 = states4(rows)
    t_polled = next(t for t, s, *_ in rows if s != "flying")
    t_land = first(s4, mode="Land")
    st = status(f)
    events = [e["text"] for e in st["events"]]
    # by the service's own clock (its first state change after the fault): the polled
    # timeline lags by as much as this process is descheduled (a clean-clone run on a
    # noisy host saw 0.97 s polled)
    t_det = next(
        (
            float(e["t_s"]) - t0
            for e in st["events"]
            if e["kind"] == "state" and e["t_s"] >= t0 and e["text"].startswith("flying -> ")
        ),
        t_polled,
    )
    row.figure(
        t_det,
        first_state=next((s for _, s, *_ in rows if s != "flying"), ""),
        polled_s=t_polled,
        abort_events=[e for e in events if "diverge" in e or "estimator jumps" in e],
        land_s=t_land,
        timeline=rows,
    )
    assert t_det <= SAFETY.divergence_s + 0.35, rows
    assert any("diverge" in e or "estimator jumps" in e for e in events), events
    assert next(m for t, _, m, _ in s4 if t >= t_det + 0.1) in ("Hold", "Land"), rows
    assert rows[-1][3] is False, f"not disarmed: {rows}"
    s = f.sim.status()
    assert s["landed"]
    assert np.linalg.norm(np.array(s["p_enu_m"][:2]) - p0[:2]) < 1.0  # came down in place


# --- row 8 ---------------------------------------------------------------------------------


@pytest.mark.fault_row(8, "malformed Zenoh payloads, fuzzed with hypothesis", unit="ms")
def test_row08_malformed_payloads_dropped_loop_keeps_deadlines(airborne: Flight, row: Any) -> None:
    f = airborne
    s0 = fresh_status(f)
    t0 = time.monotonic()
    sent = {"fuzz": 0, "truncated": 0, "other_type": 0, "huge": 0}
    with zenoh_peer(tcp_endpoint(f.ports.zenoh_service)) as z, Recorder(f) as rec:
        # blocking, not dropping, when Zenoh's queue is full: what is measured is the
        # service's handling of every payload, not the sender's congestion policy
        pub = z.declare_publisher(MOCAP_KEY, congestion_control=zenoh.CongestionControl.BLOCK)
        wait_for(lambda: False, 0.3)  # let the declaration reach the service

        @settings(
            max_examples=300,
            deadline=None,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        @given(st.binary(min_size=0, max_size=512))
        def fuzz(payload: bytes) -> None:
            pub.put(payload)
            sent["fuzz"] += 1

        phase_missed: dict[str, int] = {}
        phase_s: dict[str, float] = {}

        def phase(name: str, t_begin: float) -> None:
            phase_s[name] = time.monotonic() - t_begin
            phase_t0[name] = t_begin - t0
            time.sleep(0.6)  # the loop timer's summary refreshes every 0.5 s
            phase_missed[name] = missed_now(f)

        phase_missed["before"] = missed_now(f)
        phase_t0: dict[str, float] = {}
        tp = time.monotonic()
        fuzz()
        phase("fuzz", tp)
        tp = time.monotonic()
        good = valid_pose_bytes((0.0, 0.0, 1.0))
        for n in range(len(good)):  # every truncation of a valid PoseStamped
            pub.put(good[:n])
            sent["truncated"] += 1
            time.sleep(0.001)
        # a different message type on the key: geometry_msgs/Point (3 doubles) and a
        # std_msgs/String, both valid CDR
        point = b"\x00\x01\x00\x00" + np.array([0.0, 0.0, 1.0]).tobytes()
        text = b"\x00\x01\x00\x00" + (6).to_bytes(4, "little") + b"hello\x00\x00\x00"
        for _ in range(20):
            pub.put(point)
            pub.put(text)
            sent["other_type"] += 2
            time.sleep(0.005)
        phase("truncated_and_other_type", tp)
        tp = time.monotonic()
        huge = bytes(10 * 1024 * 1024)
        for _ in range(3):
            pub.put(huge)
            sent["huge"] += 1
            time.sleep(0.2)
        phase("huge", tp)
        # a 10 MB sample takes a while through Zenoh on a busy host: the session stays open
        # until the service has counted them (closing it drops one still in flight)
        wait_for(
            lambda: delta(rejected(s0), rejected(status(f))).get("too_large", 0) >= sent["huge"],
            6.0,
            0.5,
        )
        pub.undeclare()
    t1 = time.monotonic()
    s1 = fresh_status(f)
    rej = delta(rejected(s0), rejected(s1))
    ctl0, ctl1 = s0["timing"]["control"], s1["timing"]["control"]
    missed = int(ctl1["missed"]) - int(ctl0["missed"])
    recv = s1["mocap_ingest"]["received"] - s0["mocap_ingest"]["received"]
    acc = s1["mocap_ingest"]["accepted"] - s0["mocap_ingest"]["accepted"]
    track = rec.tracking_errors(t0, t1)
    modes = {s.mode for s in rec.truth}
    states = {s for _, s in rec.states()}
    row.figure(
        float(ctl1["lateness_ms_p99"]),
        compute_ms_p99=float(ctl1["compute_ms_p99"]),
        lateness_ms_max=float(ctl1["lateness_ms_max"]),
        baseline_lateness_ms_p99=float(ctl0["lateness_ms_p99"]),
        missed_deadlines=missed,
        missed_by_phase=phase_missed,
        phase_s=phase_s,
        phase_start_s=phase_t0,
        states=[(t - t0, s) for t, s in rec.states()],
        baseline_missed=int(ctl0["missed"]),
        baseline_ticks=int(ctl0["ticks"]),
        attack_s=t1 - t0,
        sent=sent,
        rejected=rej,
        max_tracking_error_m=float(track.max()),
    )
    n_bad = sum(sent.values())
    # everything arrived and was dropped by reason (nothing hostile was accepted: the
    # accepted count is the sim's 120 Hz stream alone)
    assert recv >= n_bad + acc - 5, (recv, n_bad, acc)
    assert sum(rej.values()) >= n_bad - 5, (rej, sent)
    assert rej.get("too_large", 0) == sent["huge"], rej
    assert acc <= 125.0 * (time.monotonic() - t0 + 1.2), acc
    # deadlines: no more misses than the machine's own load causes (this 2-core VM is
    # shared by several real-time stacks; on an idle machine both are ~0)
    n_dl = int(ctl1["ticks"]) - int(ctl0["ticks"]) + missed
    rate0 = int(ctl0["missed"]) / max(1, int(ctl0["ticks"]) + int(ctl0["missed"]))
    assert missed <= 5 + 3.0 * rate0 * n_dl, (missed, n_dl, rate0, phase_missed)
    p99_0 = float(ctl0["lateness_ms_p99"])
    assert float(ctl1["lateness_ms_p99"]) <= max(0.5 * float(ctl1["period_ms"]), 2 * p99_0 + 5.0)
    assert modes == {"Offboard"} and states == {"flying"}, (modes, states)
    assert float(track.max()) < 0.1


# --- row 9 ---------------------------------------------------------------------------------


@pytest.mark.fault_row(9, "reordered, duplicate and 200 ms late samples", unit="samples; m")
def test_row09_reordered_duplicate_late_samples(airborne: Flight, row: Any) -> None:
    f = airborne
    s0 = fresh_status(f)
    stop = threading.Event()
    n_rep = {"duplicate": 0, "older": 0}
    with (
        zenoh_peer(tcp_endpoint(f.ports.zenoh_sim), tcp_endpoint(f.ports.zenoh_service)) as z,
        Recorder(f) as rec,
    ):
        pub = z.declare_publisher(MOCAP_KEY, allowed_destination=zenoh.Locality.REMOTE)
        prev: list[bytes] = []
        lock = threading.Lock()

        def on_sample(sample: zenoh.Sample) -> None:
            if stop.is_set():
                return
            data = sample.payload.to_bytes()
            with lock:
                pub.put(data)  # duplicate (same stamp)
                n_rep["duplicate"] += 1
                if prev:
                    pub.put(prev[-1])  # reordered: the previous sample after this one
                    n_rep["older"] += 1
                prev[:] = [data]

        sub = z.declare_subscriber(MOCAP_KEY, on_sample, allowed_origin=zenoh.Locality.REMOTE)
        t0 = time.monotonic()
        time.sleep(2.0)
        stop.set()
        t_late = call_at(f, "mocap_latency", latency_s=0.2)
        time.sleep(2.0)
        call_at(f, "mocap_latency", latency_s=0.0)
        time.sleep(0.5)
        t1 = time.monotonic()
        sub.undeclare()
        pub.undeclare()
    s1 = fresh_status(f)
    rej = delta(rejected(s0), rejected(s1))
    track = rec.tracking_errors(t0, t1)
    rmse = float(np.sqrt(np.mean(track**2)))
    est_late = rec.estimate_errors(t_late + 0.4, t_late + 2.0)
    lat = [
        float(m["mocap"]["age_s"])
        for m in rec.telemetry()
        if t_late + 0.4 <= m["t_s"] <= t_late + 2
    ]
    states = [(round(t - t0, 3), s) for t, s in rec.states()]
    modes = {s.mode for s in rec.truth}
    row.figure(
        {"rejected": sum(rej.values()), "rmse_m": rmse},
        rejected_by_reason=rej,
        republished=n_rep,
        max_tracking_error_m=float(track.max()),
        late_window_max_estimate_error_m=float(est_late.max()),
        late_window_mocap_age_s=float(np.median(lat)),
        states=states,
    )
    n_bad = n_rep["duplicate"] + n_rep["older"]
    assert n_rep["duplicate"] > 150, n_rep
    # (a few copies overtake their original, whose rejection then counts; Zenoh and the
    # ingest queue may drop some under load: most, not all, show up as rejections)
    assert rej.get("stamp_not_increasing", 0) >= 0.8 * n_bad, (rej, n_rep)
    assert rej.get("stamp_too_old", 0) == 0, rej  # 200 ms is inside max_latency_s: fused
    assert 0.19 <= float(np.median(lat)) <= 0.3, lat  # it was late
    assert float(est_late.max()) < 0.03  # delay-compensated fusion keeps the estimate right
    assert modes == {"Offboard"} and [s for _, s in states] == ["flying"], (modes, states)
    assert rmse < 0.05 and float(track.max()) < 0.1
    assert not math.isnan(rmse)
