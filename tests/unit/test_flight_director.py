"""The flight director and the command decisions, flown without any network.

A :class:`World` stands in for PX4 and the mocap system: the vehicle follows the
controller's reference exactly, mocap reports that pose (with 0.1 mm of noise), PX4's
telemetry is fresh, and
every :class:`Px4Action` the director asks for is recorded and answered by the test. The
director, the command handler, the real pipeline (estimator, MPC, controller), the PX4
boundary and the output guard are the service's own objects.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pytest

from companion.io.px4 import Px4Attitude, Setpoint, SetpointKind
from companion.pipeline import ControlPipeline
from companion.service.commands import CommandHandler
from companion.service.config import ServiceConfig, load_service_config
from companion.service.director.flying import OFFBOARD_RETRY_S
from companion.service.events import EventLog
from companion.service.flight import FlightDirector, Px4Action
from companion.service.inputs import Inputs
from companion.service.lifecycle import CONTROLLING, State, Transition
from companion.types import ImuSample, MocapSample

pytestmark = pytest.mark.unit

G = 9.80665
DT = 0.01  # the control period


@dataclass
class FakeVehicle:
    """The :class:`VehicleView` of a PX4 that does what it is told."""

    connected: bool = True
    armed: bool | None = False
    flight_mode: str | None = "HOLD"
    landed_state: str | None = "ON_GROUND"
    attitude: Px4Attitude | None = None
    last_imu: ImuSample | None = None
    statustexts: deque[str] = field(default_factory=deque)
    px4_refusal: str = ""  # PX4's parameters as `companion px4 apply` leaves them
    of_loss_timeout_s: float = 1.0

    def px4_data_bad(self, now_s: float) -> tuple[float, str]:
        return 0.0, ""  # every PX4 sample accepted at the ingest

    def imu_bad_s(self, now_s: float) -> float:
        return 0.0


class RecordingEffectors:
    """The runtime's :class:`Effectors`, recorded: what each transition switched."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, object]] = []

    def arm_watchdog(self) -> None:
        self.calls.append(("arm_watchdog", None))

    def disarm_watchdog(self) -> None:
        self.calls.append(("disarm_watchdog", None))

    def expect_motion(self, flying: bool) -> None:
        self.calls.append(("expect_motion", flying))

    def state_entered(self, tr: Transition) -> None:
        self.calls.append(("state", tr.new))


class World:
    """Runs the director's ticks at their rates against a vehicle that tracks perfectly."""

    def __init__(
        self,
        cfg: ServiceConfig | None = None,
        path: str = "rates",
        effectors: RecordingEffectors | None = None,
    ) -> None:
        cfg = cfg or load_service_config()
        cfg = replace(cfg, control=replace(cfg.control, command_path=path))
        self.cfg = cfg
        pipeline = ControlPipeline(
            cfg.vehicle, cfg.gains, cfg.planner, cfg.estimator, path=cfg.control.command_path
        )
        self.vehicle = FakeVehicle()
        self.actions: list[Px4Action] = []
        self.sent: list[tuple[float, State, Setpoint]] = []
        self.log: list[tuple[str, float, dict[str, Any]]] = []
        self.gate_open = True
        self.events = EventLog()
        self.d = FlightDirector(
            cfg,
            pipeline,
            Inputs(pipeline.estimator, cfg.safety, self.vehicle),
            events=self.events,
            act=self.actions.append,
            send=self._send,
            log=lambda rec: self.log.append((rec.TOPIC, rec.t_s, rec.as_dict())),
            effectors=effectors,
        )
        self.commands = CommandHandler(self.d)
        self.t = 100.0
        self.p = np.zeros(3)
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.mocap_on = True
        self.offset_enu_m = np.zeros(3)  # a controller's steady tracking offset
        self.k = 0
        self._rng = np.random.default_rng(1)

    def _send(self, sp: Setpoint) -> bool:
        if self.gate_open:
            self.sent.append((self.t, self.d.state, sp))
        return self.gate_open

    def step(self) -> None:
        self.t += DT
        d = self.d
        step = d.stream.last_step
        if step is not None and d.state in CONTROLLING:
            self.p = step.reference.p_enu_m + self.offset_enu_m  # tracks (with an offset)
        if self.mocap_on:  # with 0.1 mm of noise: identical poses in flight are frozen mocap
            p = self.p + self._rng.normal(0.0, 1e-4, 3)
            d.inputs.on_mocap(MocapSample(self.t, p, self.q), airborne=d.airborne())
        self.vehicle.attitude = Px4Attitude(self.t, self.q)
        self.vehicle.last_imu = ImuSample(self.t, np.zeros(3), np.array([0.0, 0.0, G]))
        d.control(self.t)
        if self.k % 2 == 0:
            d.plan(self.t)
            d.safety(self.t)
            d.mission(self.t)
        self.k += 1

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / DT)):
            self.step()

    def run_until(self, state: State, timeout_s: float) -> None:
        for _ in range(round(timeout_s / DT)):
            if self.d.state is state:
                return
            self.step()
        raise AssertionError(f"{state.value} not reached; in {self.d.state.value}")

    def ask(self, line: str | bytes) -> dict[str, Any]:
        data = line if isinstance(line, bytes) else line.encode()
        r = self.commands.handle(data, self.t)
        return {"accepted": r.accepted, "reason": r.reason, "state": r.state}

    def answer(self, action: Px4Action, ok: bool = True, error: str = "DENIED") -> None:
        """PX4's answer to the last request for ``action``."""
        assert action in self.actions, (action, self.actions)
        if ok:
            if action is Px4Action.ARM:
                self.vehicle.armed = True
            if action is Px4Action.OFFBOARD_START:
                self.vehicle.flight_mode = "OFFBOARD"
            self.d.action_done(action, self.t)
        else:
            self.d.action_failed(action, error, self.t)

    def fly_up(self) -> None:
        """Ready -> take-off 1 m -> flying."""
        self.d.connected(False, self.t)
        self.run_until(State.READY, 2.0)
        assert self.ask("takeoff 1.0")["accepted"]
        assert self.d.state is State.ARMING and self.actions[-1] is Px4Action.ARM
        self.answer(Px4Action.ARM)
        assert self.d.state is State.PRESTREAM
        self.run_until(State.STARTING, 2.0)
        self.answer(Px4Action.OFFBOARD_START)
        assert self.d.state is State.TAKEOFF
        self.run_until(State.FLYING, 15.0)


# --- the whole flight ----------------------------------------------------------------------------


@pytest.mark.parametrize("path", ["rates", "actuators"])
def test_takeoff_goto_land_touchdown_and_disarm(path: str) -> None:
    w = World(path=path)
    w.fly_up()
    assert w.d.task.kind == "hover"
    np.testing.assert_allclose(w.p, [0.0, 0.0, 1.0], atol=0.1)
    # prestream: idle setpoints (zero thrust, no rates); in flight: the controller's
    pre = [sp for _, st, sp in w.sent if st is State.PRESTREAM]
    assert pre and all(sp.thrust_norm == 0.0 and not np.any(sp.omega_frd_rad_s) for sp in pre)
    kind = SetpointKind.RATES if path == "rates" else SetpointKind.ACTUATORS
    assert all(sp.kind is kind for _, _, sp in w.sent)
    hover = w.d.stream.boundary.thrust_norm(w.cfg.vehicle.mass_kg * G)
    assert w.sent[-1][2].thrust_norm == pytest.approx(hover, rel=0.05)

    assert w.ask("goto 0.5 0 1.2")["accepted"]
    w.run(4.0)
    np.testing.assert_allclose(w.p, [0.5, 0.0, 1.2], atol=0.02)

    assert w.ask("land")["accepted"] and w.d.state is State.LANDING
    w.run_until(State.TOUCHDOWN, 10.0)
    assert w.p[2] < w.cfg.mission.touchdown_height_m
    w.run(w.cfg.mission.spool_down_s + 0.1)
    assert w.actions[-1] is Px4Action.DISARM
    # the spool-down: collective only, falling to zero
    spool = [sp for _, st, sp in w.sent if st is State.TOUCHDOWN]
    thrust = [sp.thrust_norm for sp in spool]
    assert thrust[0] > 0.3 and thrust[-1] == 0.0 and thrust == sorted(thrust, reverse=True)
    assert all(not np.any(sp.omega_frd_rad_s) for sp in spool)
    if path == "actuators":  # collective only
        assert all(not np.any(sp.torque_norm_frd) for sp in spool)
    w.vehicle.armed = False
    w.d.on_vehicle_change("armed", False, w.t)
    assert w.d.state is State.WAITING and w.d.task.kind == "idle"


def test_states_switch_the_watchdog_and_motion_on_entry_and_exit() -> None:
    """The watchdog watches from the first streaming state (PRESTREAM) to the last
    (TOUCHDOWN), and the link expects motion from TAKEOFF to LANDING: each switched once,
    on entry and on exit, and every transition is announced after its effects."""
    rec = RecordingEffectors()
    w = World(effectors=rec)
    w.fly_up()
    assert w.ask("land")["accepted"]
    w.run_until(State.TOUCHDOWN, 10.0)
    w.vehicle.armed = False
    w.d.on_vehicle_change("armed", False, w.t)
    assert rec.calls == [
        ("state", State.WAITING),
        ("state", State.READY),
        ("state", State.ARMING),
        ("arm_watchdog", None),
        ("state", State.PRESTREAM),
        ("state", State.STARTING),
        ("expect_motion", True),
        ("state", State.TAKEOFF),
        ("state", State.FLYING),
        ("state", State.LANDING),
        ("expect_motion", False),
        ("state", State.TOUCHDOWN),
        ("disarm_watchdog", None),
        ("state", State.WAITING),
    ]


def test_a_take_over_flies_from_prestream_and_goes_to_flying() -> None:
    """``hover`` on a vehicle found armed: PRESTREAM entered from EXTERNAL streams the
    controller's setpoints (not idle ones) and offboard leads to FLYING, not TAKEOFF."""
    w = World()
    w.p = np.array([0.0, 0.0, 1.0])
    w.vehicle.armed, w.vehicle.landed_state = True, "IN_AIR"
    w.d.connected(True, w.t)
    w.run(1.0)
    assert w.d.state is State.EXTERNAL
    assert w.ask("hover")["accepted"] and w.d.state is State.PRESTREAM
    w.run(0.5)
    pre = [sp for _, st, sp in w.sent if st is State.PRESTREAM]
    assert pre and all(sp.thrust_norm > 0.2 for sp in pre[5:])  # the controller's thrust
    w.run_until(State.STARTING, 2.0)
    w.answer(Px4Action.OFFBOARD_START)
    assert w.d.state is State.FLYING and w.d.task.params.get("takeover")


def test_landing_starts_from_the_plan_not_the_offset_estimate() -> None:
    """A controller without integral action hovers a few centimetres off its reference (the
    Lee controller, ~5 cm): the landing holds and descends from the plan's position, so the
    planner does not jump to the estimate at full jerk."""
    w = World()
    w.fly_up()
    w.offset_enu_m = np.array([0.05, 0.05, -0.02])
    w.run(1.0)
    n = len(w.log)
    assert w.ask("land")["accepted"]
    w.run(1.0)
    jerk = [
        float(np.max(np.abs(p["j_enu_m_s3"]))) for topic, _, p in w.log[n:] if topic == "/reference"
    ]
    assert jerk and max(jerk) < 10.0, max(jerk)  # 40 m/s^3 (the bound) from the estimate


def test_prestream_lasts_its_time_then_offboard_is_asked_once() -> None:
    w = World()
    w.d.connected(False, w.t)
    w.run_until(State.READY, 2.0)
    w.ask("takeoff")
    w.answer(Px4Action.ARM)
    t0 = w.t
    w.run_until(State.STARTING, 3.0)
    assert w.t - t0 == pytest.approx(w.cfg.mission.prestream_s, abs=0.03)
    w.run(0.5)
    assert w.actions.count(Px4Action.OFFBOARD_START) == 1


# --- PX4 refuses ---------------------------------------------------------------------------------


def test_arming_refused_goes_back_to_waiting_with_px4s_reason() -> None:
    w = World()
    w.d.connected(False, w.t)
    w.run_until(State.READY, 2.0)
    w.ask("takeoff")
    w.vehicle.statustexts.append("Arming denied: no GCS link")
    w.answer(Px4Action.ARM, ok=False, error="COMMAND_DENIED")
    assert w.d.state is State.WAITING
    assert "Arming denied: no GCS link" in w.events.last_text(frozenset({"command_failed"}))


def test_refused_offboard_is_asked_again_then_the_flight_is_aborted() -> None:
    w = World()
    w.d.connected(False, w.t)
    w.run_until(State.READY, 2.0)
    w.ask("takeoff")
    w.answer(Px4Action.ARM)
    w.run_until(State.STARTING, 3.0)
    for attempt in (1, 2):
        w.answer(Px4Action.OFFBOARD_START, ok=False, error="TEMPORARILY_REJECTED")
        assert w.d.state is State.STARTING
        n = w.actions.count(Px4Action.OFFBOARD_START)
        w.run(OFFBOARD_RETRY_S + 0.05)
        assert w.actions.count(Px4Action.OFFBOARD_START) == n + 1, attempt
    w.answer(Px4Action.OFFBOARD_START, ok=False, error="TEMPORARILY_REJECTED")
    assert w.d.state is State.PX4_HOLD and w.actions[-1] is Px4Action.HOLD
    assert "3 attempts" in w.d.lifecycle.history[-1].reason


def test_hold_refused_lands_at_once() -> None:
    w = World()
    w.fly_up()
    assert w.ask("abort")["state"] == "px4_hold"
    w.answer(Px4Action.HOLD, ok=False, error="no global position")
    assert w.d.state is State.PX4_LAND and w.actions[-1] is Px4Action.LAND


def test_hold_turns_into_land_after_its_time() -> None:
    w = World()
    w.fly_up()
    w.ask("abort")
    w.run(w.cfg.safety.hold_before_land_s - 0.1)
    assert w.d.state is State.PX4_HOLD
    w.run(0.2)
    assert w.d.state is State.PX4_LAND and w.actions[-1] is Px4Action.LAND


# --- what PX4 and the inputs do to a flight -----------------------------------------------------


def test_px4_leaving_offboard_is_never_reengaged() -> None:
    w = World()
    w.fly_up()
    w.d.on_vehicle_change("flight_mode", "LAND", w.t)
    assert w.d.state is State.VEHICLE_FAILSAFE
    n = len(w.sent)
    w.run(1.0)
    assert len(w.sent) == n  # nothing is streamed any more
    assert Px4Action.OFFBOARD_START not in w.actions[2:]
    r = w.ask("goto 0 0 1")
    assert not r["accepted"] and "re-engage" in r["reason"]


def test_mocap_gap_suspends_the_task_and_resumes_it() -> None:
    w = World()
    w.fly_up()
    w.ask("goto 0.3 0 1.0")
    w.run(0.2)
    w.mocap_on = False
    w.run(w.cfg.safety.mocap_hold_after_s + 0.1)
    assert w.d.state is State.SUSPENDED and w.d.task.params.get("suspended")
    w.mocap_on = True
    w.run(w.cfg.safety.mocap_resume_after_s + 0.1)
    assert w.d.state is State.FLYING
    assert w.d.task.kind == "goto"
    np.testing.assert_allclose(w.d.task.p_enu_m, [0.3, 0.0, 1.0])


def test_mocap_gap_during_takeoff_suspends_it_and_the_takeoff_resumes() -> None:
    """A stale mocap in the climb suspends the take-off; fresh mocap resumes it (TAKEOFF,
    not FLYING: the climb is not finished), never an illegal transition."""
    w = World()
    w.d.connected(False, w.t)
    w.run_until(State.READY, 2.0)
    assert w.ask("takeoff 1.0")["accepted"]
    w.answer(Px4Action.ARM)
    w.run_until(State.STARTING, 2.0)
    w.answer(Px4Action.OFFBOARD_START)
    assert w.d.state is State.TAKEOFF
    w.run(0.3)
    w.mocap_on = False
    w.run(w.cfg.safety.mocap_hold_after_s + 0.1)
    assert w.d.state is State.SUSPENDED
    w.mocap_on = True
    w.run(w.cfg.safety.mocap_resume_after_s + 0.1)
    assert w.d.state is State.TAKEOFF and w.d.task.kind == "takeoff"
    w.run_until(State.FLYING, 15.0)


def test_mocap_lost_lands_with_px4() -> None:
    w = World()
    w.fly_up()
    w.mocap_on = False
    w.run(w.cfg.safety.mocap_land_after_s + 0.1)
    assert w.d.state is State.PX4_LAND and w.actions[-1] is Px4Action.LAND


def test_watchdog_trip_holds_from_the_trip_time() -> None:
    w = World()
    w.fly_up()
    t_trip = w.t - 0.5
    w.d.watchdog_tripped(0.25, "offboard_stop", t_trip, w.t)
    assert w.d.state is State.PX4_HOLD
    assert w.d.lifecycle.since_s == t_trip  # the hold time counts from the trip
    w.run(w.cfg.safety.hold_before_land_s - 0.5 + 0.05)
    assert w.d.state is State.PX4_LAND


def test_estimator_jump_in_flight_replans_there_and_a_second_one_aborts() -> None:
    w = World()
    w.fly_up()
    w.p = w.p + np.array([0.6, 0.0, 0.0])
    w.d.on_estimator_reset(0.6, w.t)
    assert w.d.state is State.FLYING and w.d.task.kind == "hover"
    w.d.on_estimator_reset(0.1, w.t)  # small: logged only
    assert w.d.state is State.FLYING
    w.d.on_estimator_reset(0.7, w.t)
    assert w.d.state is State.PX4_HOLD


def test_an_internal_failure_in_flight_aborts_and_on_the_ground_does_nothing() -> None:
    w = World()
    w.d.connected(False, w.t)
    w.d.failsafe("task planner died", w.t)
    assert w.d.state is State.WAITING and not w.actions
    w.fly_up()
    w.d.failsafe("task planner died", w.t)
    assert w.d.state is State.PX4_HOLD and w.actions[-1] is Px4Action.HOLD


def test_stopping_in_flight_asks_for_hold_then_land() -> None:
    w = World()
    w.d.connected(False, w.t)
    assert not w.d.stopping(w.t)
    w.fly_up()
    assert w.d.stopping(w.t) and w.d.state is State.PX4_HOLD


def test_an_armed_vehicle_at_connection_is_only_watched_until_hover_takes_over() -> None:
    w = World()
    w.vehicle.armed = True
    w.vehicle.landed_state = "IN_AIR"
    w.p = np.array([0.0, 0.0, 1.0])
    w.d.connected(True, w.t)
    assert w.d.state is State.EXTERNAL
    w.run(0.5)
    assert not w.sent  # observe only
    r = w.ask("hover")
    assert r["accepted"] and w.d.state is State.PRESTREAM, r
    w.run_until(State.STARTING, 2.0)
    w.answer(Px4Action.OFFBOARD_START)
    assert w.d.state is State.FLYING
    in_flight = [sp for _, st, sp in w.sent if st is State.PRESTREAM]
    assert in_flight and all(sp.thrust_norm > 0.3 for sp in in_flight)  # it flies, no idle


def test_slow_link_switches_to_attitude_setpoints_with_hysteresis() -> None:
    w = World()
    w.fly_up()
    rtt = w.cfg.control.slow_link_rtt_s
    for _ in range(3):  # 0.1 s above the threshold at 20 Hz
        w.d.on_link_delay(2 * rtt, w.t)
        w.run(0.05)
    assert w.d.slow_link.slow
    w.run(0.05)
    assert w.sent[-1][2].kind is SetpointKind.ATTITUDE
    for _ in range(10):
        w.d.on_link_delay(0.1 * rtt, w.t)
        w.run(0.05)
    assert w.d.slow_link.slow  # 0.5 s fast is not enough
    for _ in range(40):
        w.d.on_link_delay(0.1 * rtt, w.t)
        w.run(0.05)
    assert not w.d.slow_link.slow and w.sent[-1][2].kind is SetpointKind.RATES


@pytest.mark.parametrize("path", ["rates", "actuators"])
def test_bad_px4_imu_hands_attitude_to_px4_on_either_path(path: str) -> None:
    """Fault row 26: PX4's IMU rejected at the ingest for the estimator's imu_timeout_s ->
    attitude setpoints (PX4 closes attitude on its own sensors; the actuator path's own
    attitude loop would be blind); good again for px4_data_resume_after_s -> back."""
    w = World(path=path)
    w.fly_up()
    normal = SetpointKind.RATES if path == "rates" else SetpointKind.ACTUATORS
    assert w.sent[-1][2].kind is normal
    bad_since: list[float | None] = [None]
    w.vehicle.imu_bad_s = lambda now: 0.0 if bad_since[0] is None else now - bad_since[0]  # type: ignore[method-assign]
    bad_since[0] = w.t
    w.run(0.5 * w.cfg.estimator.imu_timeout_s)
    assert not w.d.imu_degraded and w.sent[-1][2].kind is normal  # not yet
    w.run(w.cfg.estimator.imu_timeout_s + 0.05)
    assert w.d.imu_degraded and w.sent[-1][2].kind is SetpointKind.ATTITUDE
    assert w.d.state is State.FLYING
    sp = w.sent[-1][2]
    assert sp.q_ned_frd is not None and 0.2 < sp.thrust_norm < 0.9  # a hover attitude
    bad_since[0] = None  # good again
    w.run(0.5 * w.cfg.safety.px4_data_resume_after_s)
    assert w.d.imu_degraded  # not yet
    w.run(0.5 * w.cfg.safety.px4_data_resume_after_s + 0.1)
    assert not w.d.imu_degraded and w.sent[-1][2].kind is normal
    assert w.d.state is State.FLYING


# --- command decisions ---------------------------------------------------------------------------


def test_goto_inside_is_accepted_and_outside_refused_or_clamped() -> None:
    w = World()
    w.fly_up()
    r = w.ask("goto 1 1 1.5")
    assert r["accepted"] and r["state"] == "flying"
    np.testing.assert_allclose(w.d.task.p_enu_m, [1, 1, 1.5])
    r = w.ask("goto 10 0 1")
    assert not r["accepted"] and "outside the fence" in r["reason"]
    np.testing.assert_allclose(w.d.task.p_enu_m, [1, 1, 1.5])  # unchanged
    cfg = load_service_config()
    clamp = World(replace(cfg, safety=replace(cfg.safety, fence_goto="clamp")))
    clamp.fly_up()
    r = clamp.ask("goto 10 0 1")
    assert r["accepted"] and "clamped" in r["reason"]
    np.testing.assert_allclose(clamp.d.task.p_enu_m, [cfg.safety.fence_max_enu_m[0], 0, 1])


def test_path_checks_speed_and_fence_then_flies_to_its_start_and_along_it() -> None:
    w = World()
    w.fly_up()
    r = w.ask("path name=figure8 speed=5")
    assert not r["accepted"] and "path_max_speed_m_s" in r["reason"]
    r = w.ask("path name=figure8 speed=1.2 center=2.9,0,1")
    assert not r["accepted"] and "leaves the fence" in r["reason"]
    r = w.ask("path name=figure8 speed=1.2 duration=3")
    assert r["accepted"] and w.d.task.kind == "path_approach"
    # docs/paper.md eq. (40): the eight starts at Rx(pi/6) Rz(pi/12) (0, 1, 0) + c
    np.testing.assert_allclose(w.d.task.p_enu_m, [-0.258819, 0.836516, 1.5], atol=1e-5)
    for _ in range(1000):
        if w.d.task.kind == "path":
            break
        w.step()
    assert w.d.task.kind == "path"
    w.run(3.0 + 1.0 + 1.0)  # lead, duration, end grace
    assert w.d.task.kind == "hover"


def test_takeoff_is_refused_with_the_failing_checks_named() -> None:
    w = World()
    w.vehicle.connected = False
    w.d.connected(False, w.t)
    r = w.ask("takeoff")  # no autopilot link, no mocap: the pre-arm checks refuse
    assert not r["accepted"] and r["reason"].startswith("pre-arm:")
    assert "no autopilot link" in r["reason"] and "mocap not fresh" in r["reason"]
    w.vehicle.connected = True
    w.run_until(State.READY, 2.0)
    r = w.ask("takeoff 5")
    assert not r["accepted"] and "max_takeoff_altitude_m" in r["reason"]


def test_commands_refused_in_the_wrong_state_with_the_state_named() -> None:
    w = World()
    w.d.connected(False, w.t)
    w.run_until(State.READY, 2.0)
    for line in ("goto 0 0 1", "hover", "land", "abort", "path name=figure8"):
        r = w.ask(line)
        assert not r["accepted"] and r["state"] == "ready", line
    assert w.d.counters["commands_rejected"] == 5


def test_abort_land_and_kill_act_on_the_state_machine() -> None:
    w = World()
    w.fly_up()
    assert w.ask("abort")["state"] == "px4_hold"
    assert w.ask("land")["state"] == "px4_land"  # from PX4 Hold: PX4 Land
    w2 = World()
    w2.fly_up()
    r = w2.ask("land")
    assert r["accepted"] and r["state"] == "landing" and w2.d.task.kind == "landing"
    r = w2.ask("kill")
    assert r["accepted"] and r["state"] == "killed" and w2.actions[-1] is Px4Action.KILL


def test_debug_commands_need_the_config_flag() -> None:
    off = World()
    off.fly_up()
    r = off.ask("debug-stall 1")
    assert not r["accepted"] and "enable_stall_command" in r["reason"]
    assert not off.ask("debug-raise")["accepted"]
    r = off.ask("debug-planner nan 5")
    assert not r["accepted"] and "enable_planner_fault_command" in r["reason"]
    cfg = load_service_config()
    flags = dict(
        enable_stall_command=True, enable_raise_command=True, enable_planner_fault_command=True
    )
    on = World(replace(cfg, debug=replace(cfg.debug, **flags)))
    on.fly_up()
    assert on.ask("debug-stall 1")["accepted"] and on.commands.debug.stall_s == 1.0
    assert on.ask("debug-raise")["accepted"] and on.commands.debug.raise_next
    assert on.ask("debug-planner infeasible 3")["accepted"]
    before = on.d.pipeline.planner.telemetry()
    on.run(0.2)
    after = on.d.pipeline.planner.telemetry()
    assert after != before  # the planner's fallbacks show


def test_garbage_payloads_are_refused_not_raised() -> None:
    w = World()
    w.fly_up()
    assert not w.ask(b"\xff\xfe\x00")["accepted"]
    r = w.ask("goto 1 2 nan")
    assert not r["accepted"] and "not finite" in r["reason"]
    assert w.d.state is State.FLYING


def test_yaw_of_goto_is_kept_from_the_task_unless_given() -> None:
    w = World()
    w.fly_up()
    w.ask("goto 0 0 1 90")
    assert w.d.task.yaw_enu_rad == pytest.approx(math.pi / 2)
    w.ask("goto 0.2 0 1")
    assert w.d.task.yaw_enu_rad == pytest.approx(math.pi / 2)


def _set_mode(w: World, mode: str) -> None:
    w.vehicle.flight_mode = mode
    w.d.on_vehicle_change("flight_mode", mode, w.t)


def test_after_px4s_own_land_the_service_asks_land_until_px4_takes_it() -> None:
    """PX4 v1.15 returns to Offboard by itself when setpoints come back: after its own
    failsafe Land the service asks Land (the user's intention) until PX4 accepts and shows
    it, and again whenever PX4 shows another mode; a pilot's mode is left alone."""
    w = World()
    w.fly_up()
    _set_mode(w, "LAND")  # PX4's offboard-loss failsafe
    assert w.d.state is State.VEHICLE_FAILSAFE and w.actions[-1] is Px4Action.LAND
    n = w.actions.count(Px4Action.LAND)
    w.run(1.1)  # no answer yet (the link is down): asked again about once a second
    assert w.actions.count(Px4Action.LAND) == n + 1
    w.answer(Px4Action.LAND)
    w.run(2.5)
    assert w.actions.count(Px4Action.LAND) == n + 1  # accepted and shown: no more asks
    _set_mode(w, "OFFBOARD")  # PX4 went back on a re-sent setpoint
    assert w.actions.count(Px4Action.LAND) == n + 2 and w.d.state is State.VEHICLE_FAILSAFE
    _set_mode(w, "POSCTL")  # a pilot took over
    w.run(2.5)
    assert w.actions.count(Px4Action.LAND) == n + 2


def test_px4_silent_longer_than_com_of_loss_t_the_service_stands_back() -> None:
    w = World()
    w.fly_up()
    w.vehicle.of_loss_timeout_s = 0.5
    w.vehicle.attitude = None
    t_last = w.t
    silent_imu = ImuSample(t_last, np.zeros(3), np.array([0.0, 0.0, G]))
    for _ in range(round(0.45 / DT)):  # PX4's telemetry stops; the loop runs on
        w.step()
        w.vehicle.attitude = Px4Attitude(t_last, w.q)
        w.vehicle.last_imu = silent_imu
        w.d.safety(w.t)
    assert w.d.state is State.FLYING  # under COM_OF_LOSS_T: nothing yet
    for _ in range(round(0.15 / DT)):
        w.step()
        w.vehicle.attitude = Px4Attitude(t_last, w.q)
        w.vehicle.last_imu = silent_imu
        w.d.safety(w.t)
    assert w.d.state is State.VEHICLE_FAILSAFE
    assert Px4Action.STOP_RESENDING in w.actions and w.actions[-1] is Px4Action.LAND
