"""The control loop's overload detector (companion.service.overload) and the safety
supervisor's overload rule: pure, every time an argument."""

from __future__ import annotations

import dataclasses
import math

import pytest

from companion.section import RuleError
from companion.service.config import load_service_config
from companion.service.director.context import Px4Action
from companion.service.lifecycle import State
from companion.service.overload import PER_TICK_TOPICS, OverloadDetector, OverloadLevel
from companion.service.safety import Fence, SafetyAction, SafetySupervisor
from companion.service.settings import OverloadSettings
from tests.unit.test_flight_director import World
from tests.unit.test_service_safety import _inputs, q_of, state_at

pytestmark = pytest.mark.unit

CFG = load_service_config()
S = CFG.overload
PERIOD = 1.0 / CFG.control.control_rate_hz
MOCAP_DT = 1.0 / 120.0  # the default trigger: a tick per fused sample


def fly(det: OverloadDetector, t0: float, t1: float, dt: float, late_s: float = 0.0) -> list:
    """Ticks every ``dt`` from ``t0`` to ``t1``, each ``late_s`` after its trigger; the
    changes of level, with their times."""
    out = []
    t = t0
    while t < t1 - 1e-9:
        ch = det.tick(t, t - late_s, max(0, int(dt // PERIOD) - 1))
        if ch is not None:
            out.append(ch)
        t += dt
    return out


def test_a_loop_on_time_stays_normal_and_sheds_nothing() -> None:
    det = OverloadDetector(S, PERIOD)
    assert fly(det, 0.0, 10.0, MOCAP_DT) == []
    assert det.level is OverloadLevel.NORMAL and det.late_ticks == 0
    assert all(det.keep_record(t) for t in PER_TICK_TOPICS)
    assert det.telemetry_due(1.0) and det.telemetry_due(1.001) and det.plan_due()


@pytest.mark.parametrize("dt", [0.02, 0.05, 0.1])  # a starved loop ticking every 20-100 ms
def test_sustained_overload_sheds_within_half_a_second_then_hands_over(dt: float) -> None:
    det = OverloadDetector(S, PERIOD)
    fly(det, 0.0, 5.0, MOCAP_DT)  # a normal flight first: the window is full of good ticks
    changes = fly(det, 5.0, 8.0, dt, late_s=0.002)
    assert [c.new for c in changes] == [OverloadLevel.SHED, OverloadLevel.HANDOVER]
    shed, hand = changes
    assert shed.t_s - 5.0 <= 0.5, shed
    # handover once still overloaded handover_after_s after the shedding began (a tick late)
    assert S.handover_after_s <= hand.t_s - shed.t_s <= S.handover_after_s + dt + 1e-9
    assert det.shedding and det.sheds == 1 and det.handovers == 1
    assert "late" in hand.reason


def test_a_loop_so_starved_the_window_holds_one_tick_is_still_noticed() -> None:
    det = OverloadDetector(S, PERIOD)
    fly(det, 0.0, 2.0, MOCAP_DT)
    changes = fly(det, 2.0, 4.0, 0.2)  # a tick every 200 ms: one or two in the window
    assert changes and changes[0].new is OverloadLevel.SHED
    assert changes[0].t_s - 2.0 <= S.min_late_ticks * 0.2 + S.shed_after_s + 0.2


def test_late_ticks_at_the_normal_rate_are_an_overload_too() -> None:
    det = OverloadDetector(S, PERIOD)
    changes = fly(det, 0.0, 1.0, MOCAP_DT, late_s=2.0 * S.late_tick_s)
    assert changes and changes[0].new is OverloadLevel.SHED and changes[0].t_s <= 0.5


def test_one_long_stall_is_not_an_overload() -> None:
    """A single stall (the setpoint watchdog's fault) is one late tick: not sustained."""
    det = OverloadDetector(S, PERIOD)
    fly(det, 0.0, 2.0, MOCAP_DT)
    assert det.tick(3.0, 3.0, int(1.0 // PERIOD) - 1) is None  # a 1 s gap, then on time
    assert fly(det, 3.0 + MOCAP_DT, 6.0, MOCAP_DT) == []
    assert det.level is OverloadLevel.NORMAL


def test_hysteresis_recovery_only_after_clear_for_recover_after_s() -> None:
    det = OverloadDetector(S, PERIOD)
    changes = fly(det, 0.0, 0.6, 0.03, late_s=0.01)
    assert [c.new for c in changes] == [OverloadLevel.SHED]
    # half the time late: below the overload share? no: at 0.5 it is still overloaded, and
    # above half of late_fraction it is not clear either: the level holds
    t = 0.6
    for _ in range(200):
        late = (round(t / 0.01) % 2) == 0
        det.tick(t, t - (0.01 if late else 0.0), 0)
        t += 0.01
    assert det.level in (OverloadLevel.SHED, OverloadLevel.HANDOVER)
    # on time again: shedding continues for recover_after_s, then ends
    t_clear = t
    rec = fly(det, t, t + S.recover_after_s + 1.0, MOCAP_DT)
    assert [c.new for c in rec] == [OverloadLevel.NORMAL]
    assert rec[0].t_s - t_clear >= S.recover_after_s
    assert rec[0].t_s - t_clear <= S.recover_after_s + S.window_s + 0.05
    assert not det.shedding and det.keep_record("/mocap") and det.plan_due()


def test_shedding_thins_the_log_telemetry_and_the_planner() -> None:
    det = OverloadDetector(S, PERIOD, telemetry_hz=20.0)
    fly(det, 0.0, 0.6, 0.03, late_s=0.01)
    assert det.level is OverloadLevel.SHED
    kept = [det.keep_record("/mocap") for _ in range(100)]
    assert sum(kept) == 100 // S.log_keep_one_in
    assert all(det.keep_record("/mode") for _ in range(10))  # events and changes: all
    assert all(det.keep_record("/task") for _ in range(10))
    sent = [det.telemetry_due(1.0 + k * 0.05) for k in range(40)]  # 2 s at 20 Hz
    assert sum(sent) == pytest.approx(2.0 * S.telemetry_rate_hz, abs=1)
    plans = [det.plan_due() for _ in range(50)]
    assert sum(plans) == 50 // S.planner_keep_one_in
    assert "telemetry 20 -> 5 Hz" in det.shed_text(100.0, 20.0, 50.0)


def test_the_first_tick_and_the_summary() -> None:
    det = OverloadDetector(S, PERIOD)
    assert det.summary(0.0)["level"] == "normal" and det.summary(0.0)["level_age_s"] is None
    det.tick(1.0, 1.0, 0)
    assert det.lateness(1.0 + PERIOD + 0.003, 1.0 + PERIOD + 0.003) == pytest.approx(0.003)
    assert det.summary(1.0)["ticks"] == 1 and det.late_fraction == 0.0


def test_the_settings_are_validated() -> None:
    assert S.enabled and S.window_s < S.handover_after_s
    with pytest.raises(RuleError, match="handover_after_s"):
        dataclasses.replace(S, handover_after_s=S.window_s)
    with pytest.raises(ValueError):
        OverloadSettings(late_tick_s=0.0)
    with pytest.raises(ValueError):
        OverloadSettings(late_fraction=1.5)


# --- the safety supervisor's overload rule ------------------------------------------------------

SS = CFG.safety
FENCE = Fence(SS.fence_min_enu_m, SS.fence_max_enu_m)


def test_shedding_is_a_flag_and_handover_aborts_to_px4() -> None:
    sup = SafetySupervisor(SS, FENCE)
    d = sup.evaluate(_inputs(0.0, overload=OverloadLevel.SHED))
    assert d.action is SafetyAction.NONE and "overloaded" in d.flags and d.level == "degraded"
    d = sup.evaluate(_inputs(0.1, overload=OverloadLevel.HANDOVER, overload_why="late"))
    assert d.action is SafetyAction.ABORT and d.level == "failsafe"
    assert d.reason == "control loop overloaded: late"


def test_handover_outranks_the_mocap_rules_a_starved_loop_trips() -> None:
    """The starved loop reads mocap late: its suspend (hold on an estimate older each tick)
    and its land must not win over the handover."""
    sup = SafetySupervisor(SS, FENCE)
    over = {"overload": OverloadLevel.HANDOVER, "overload_why": "late"}
    stale = sup.evaluate(_inputs(0.0, mocap_age_s=SS.mocap_hold_after_s + 0.01, **over))
    assert stale.action is SafetyAction.ABORT and "overloaded" in stale.reason
    held = _inputs(1.0, state=State.SUSPENDED, mocap_age_s=SS.mocap_land_after_s + 0.1, **over)
    lost = sup.evaluate(held)
    assert lost.action is SafetyAction.ABORT and "overloaded" in lost.reason
    # without the overload the same inputs suspend and land
    sup2 = SafetySupervisor(SS, FENCE)
    assert sup2.evaluate(_inputs(0.0, mocap_age_s=SS.mocap_hold_after_s + 0.01)).action == "suspend"
    lost2 = _inputs(1.0, state=State.SUSPENDED, mocap_age_s=SS.mocap_land_after_s + 0.1)
    assert sup2.evaluate(lost2).action is SafetyAction.LAND


def test_a_limit_abort_at_the_same_time_is_named_first() -> None:
    """Equal severity: the rules' order names the reason (the tilt, listed before)."""
    sup = SafetySupervisor(SS, FENCE)
    tilted = state_at((0.0, 0.0, 1.0), q_of(math.radians(70), 0, 0))
    kw = {"estimate": tilted, "overload": OverloadLevel.HANDOVER}
    sup.evaluate(_inputs(0.0, **kw))
    d = sup.evaluate(_inputs(SS.limit_persist_s + 0.05, **kw))
    assert d.action is SafetyAction.ABORT and "tilt" in d.reason


def test_nothing_is_acted_on_outside_flight() -> None:
    sup = SafetySupervisor(SS, FENCE)
    d = sup.evaluate(_inputs(0.0, state=State.READY, overload=OverloadLevel.HANDOVER))
    assert d.action is SafetyAction.NONE and "overloaded" in d.flags


# --- the director: events, handover to PX4, pre-arm --------------------------------------------


def _starved_step(w: World) -> None:
    """One world step whose control tick ran 20 ms late (a tick missed before it)."""
    w.step()
    w.d.control_timing(w.t - 0.02, w.t, 1)


def test_the_director_sheds_then_hands_over_hold_then_land() -> None:
    w = World()
    w.fly_up()
    t0 = w.t
    for _ in range(200):
        _starved_step(w)
        if w.d.state is State.PX4_HOLD:
            break
    assert w.d.state is State.PX4_HOLD and w.actions[-1] is Px4Action.HOLD
    texts = [e["text"] for e in w.events if e["kind"] in ("overload", "safety")]
    assert texts[0].startswith("control loop overloaded (") and "shedding:" in texts[0]
    assert "handing the vehicle to PX4" in texts[1]
    assert texts[2].startswith("abort: control loop overloaded")
    assert "only relays mocap" in texts[3]
    shed_t = next(e["t_s"] for e in w.events if e["kind"] == "overload")
    assert shed_t - t0 <= 0.5
    modes = [r for topic, _, r in w.log if topic == "/mode" and r["kind"] == "overload"]
    assert [(m["old"], m["new"]) for m in modes] == [("normal", "shed"), ("shed", "handover")]
    # PX4 flies: the service only relays mocap (the runtime's hook), computes nothing more
    ov = w.d.overload
    assert ov.relaying and ov.summary(w.t)["relaying"]
    assert not ov.keep_record("/estimate") and ov.keep_record("/mode")
    n_est = sum(topic == "/estimate" for topic, _, _ in w.log)
    w.run(w.cfg.safety.hold_before_land_s + 0.1)
    assert w.d.state is State.PX4_LAND and w.actions[-1] is Px4Action.LAND
    assert sum(topic == "/estimate" for topic, _, _ in w.log) == n_est
    # on time again while PX4 lands: the handover stays latched (no recovery into the load)
    for _ in range(round((S.recover_after_s + 1.0) / 0.01)):
        w.step()
        w.d.control_timing(w.t, w.t, 0)
    assert ov.level is OverloadLevel.HANDOVER and ov.relaying
    # disarmed: released, and the level recovers after recover_after_s
    w.vehicle.armed = False
    w.d.on_vehicle_change("armed", False, w.t)
    for _ in range(round((S.recover_after_s + 0.5) / 0.01)):
        w.step()
        w.d.control_timing(w.t, w.t, 0)
    assert not ov.relaying and ov.level is OverloadLevel.NORMAL
    assert any("resumes its work" in e["text"] for e in w.events)


def test_disabled_the_detector_only_reports() -> None:
    cfg = load_service_config()
    w = World(dataclasses.replace(cfg, overload=dataclasses.replace(cfg.overload, enabled=False)))
    w.fly_up()
    for _ in range(200):
        _starved_step(w)
    assert w.d.state is State.FLYING
    assert any("not acted on" in e["text"] for e in w.events if e["kind"] == "overload")
    assert w.d.overload.keep_record("/mocap") and w.d.overload.plan_due()


def test_an_overloaded_computer_does_not_take_off() -> None:
    w = World()
    w.d.connected(False, w.t)
    w.run_until(State.READY, 2.0)
    for _ in range(60):
        _starved_step(w)
    assert w.d.overload.level is not OverloadLevel.NORMAL
    r = w.ask("takeoff 1.0")
    assert not r["accepted"] and "control loop overloaded" in r["reason"], r
