"""The flight director (pure): every flight decision of the service, time in, actions out.

The service's runtime (:mod:`companion.service.runtime`) owns the I/O: Zenoh, MAVSDK,
threads, the clock. It calls the director on the loop with the time of each event, and
the director decides, through one object per lifecycle state
(:mod:`companion.service.director`):

* the **lifecycle** (:mod:`companion.service.lifecycle`, the one picture of its states and
  transitions): waiting -> ready -> arming -> prestream -> starting -> takeoff -> flying ->
  landing -> touchdown, and the exits (PX4 Hold/Land, vehicle failsafe, kill). Each state
  (:class:`~companion.service.director.context.Behaviour`) has its entry and exit effects
  (the setpoint watchdog, the link's frozen-sample check, through
  :class:`~companion.service.director.context.Effectors`), its mission tick, its control
  tick and its answers to PX4, and owns its sub-state (the take-over, the offboard
  attempts, the suspended task, the hold's Land, the failsafe's Land requests);
* the **task and the planner's target together**
  (:meth:`~companion.service.director.context.Flight.fly`): take-off, hover, goto, the
  path's approach and the path, the landing descent; arrival; the landing sequence
  (settle, descend on a :class:`~companion.service.mission.LandingRamp`, touchdown,
  spool-down, disarm);
* each control tick's **setpoint** (:meth:`FlightDirector.control`): the pipeline's
  command, or the idle/spool-down collective, through the PX4 boundary and the output
  guard, handed to ``send``;
* what the **safety supervisor**'s decisions, PX4's own mode changes, estimator resets,
  the setpoint watchdog and internal failures do to the flight (this module: the events
  that reach any state).

What it wants from PX4 it asks for as a :class:`Px4Action` through ``act``; the runtime
runs the action and reports back with :meth:`FlightDirector.action_done` /
:meth:`FlightDirector.action_failed`. It reads PX4's telemetry through a
:class:`VehicleView` (the PX4 link's attributes). Command decisions (what each command
is accepted for) live in :mod:`companion.service.commands`, status and telemetry in
:mod:`companion.service.status`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from companion.io.px4 import Setpoint
from companion.pipeline import ControlPipeline
from companion.planning.references import FigureEight
from companion.records import EstimateRecord, LogRecord
from companion.service.config import ServiceConfig
from companion.service.director.context import (
    Behaviour,
    Effectors,
    Flight,
    NoEffectors,
    Px4Action,
)
from companion.service.director.exits import Px4Hold, Px4Land, VehicleFailsafe
from companion.service.director.flying import (
    Flying,
    Landing,
    Prestream,
    Starting,
    Suspended,
    Takeoff,
    Touchdown,
)
from companion.service.director.ground import Arming, Disconnected, Ready, Waiting
from companion.service.events import EventLog
from companion.service.inputs import Inputs, VehicleView
from companion.service.lifecycle import CONTROLLING, STREAMING, State, Transition
from companion.service.mission import Task
from companion.service.overload import OverloadLevel
from companion.service.safety import Decision, SafetyAction, SafetySupervisor, SupervisorInputs
from companion.types import VehicleState

__all__ = ["FlightDirector", "Px4Action"]

#: the states in which PX4 flies the vehicle after the service handed it over
HANDED_OVER = frozenset({State.PX4_HOLD, State.PX4_LAND, State.VEHICLE_FAILSAFE})

#: an estimator reset that moves the estimate further than this re-anchors the plan (and
#: counts towards safety.max_estimator_resets_in_flight); small ones are only logged
ESTIMATOR_JUMP_REPLAN_M = 0.25


class FlightDirector:
    """The service's flight logic for one vehicle (see the module docstring)."""

    def __init__(
        self,
        cfg: ServiceConfig,
        pipeline: ControlPipeline,
        inputs: Inputs,
        *,
        events: EventLog,
        act: Callable[[Px4Action], None],
        send: Callable[[Setpoint], bool],
        log: Callable[[LogRecord], None] = lambda _: None,
        effectors: Effectors | None = None,
    ) -> None:
        f = Flight(
            cfg,
            pipeline,
            inputs,
            events=events,
            act=act,
            send=send,
            log=log,
            effectors=NoEffectors() if effectors is None else effectors,
            on_change=self._on_transition,
        )
        self.flight = f
        self.cfg = cfg
        self.pipeline = pipeline
        self.inputs = inputs
        self.vehicle: VehicleView = f.vehicle
        self.events = events
        self.lifecycle = f.lifecycle
        self.fence = f.fence
        self.counters = f.counters
        self.stream = f.stream
        self.slow_link = f.slow_link
        self.overload = f.overload
        self.supervisor = SafetySupervisor(cfg.safety, f.fence)
        self.decision = Decision("ok")
        # the states (each owns its sub-state; the exits are reached from many)
        self._land = Px4Land(f)
        self._hold = Px4Hold(f, self._land)
        self._failsafe = VehicleFailsafe(f)
        self._arming = Arming(f, self._land)
        self._prestream = Prestream(f)
        self._landing = Landing(f, self._land)
        self._suspended = Suspended(f, self._landing)
        self._states: dict[State, Behaviour] = {
            State.DISCONNECTED: Disconnected(f),
            State.WAITING: Waiting(f),
            State.READY: Ready(f),
            State.ARMING: self._arming,
            State.PRESTREAM: self._prestream,
            State.STARTING: Starting(f, self._prestream, self._hold),
            State.TAKEOFF: Takeoff(f),
            State.FLYING: Flying(f),
            State.SUSPENDED: self._suspended,
            State.LANDING: self._landing,
            State.TOUCHDOWN: Touchdown(f, self._land),
            State.PX4_HOLD: self._hold,
            State.PX4_LAND: self._land,
            State.VEHICLE_FAILSAFE: self._failsafe,
            State.EXTERNAL: Behaviour(f),  # observe only: commands take it on
            State.KILLED: Behaviour(f),
        }

    # =========================================================================================
    # what the director knows
    # =========================================================================================

    @property
    def state(self) -> State:
        return self.lifecycle.state

    @property
    def task(self) -> Task:
        return self.flight.task

    @property
    def last_estimate(self) -> VehicleState | None:
        return self.flight.last_estimate

    @property
    def imu_degraded(self) -> bool:
        """PX4's IMU data is bad (fault row 26): attitude setpoints
        (:class:`~companion.service.director.context.ImuSwitch`)."""
        return self.flight.imu.degraded

    def airborne(self) -> bool:
        return self.lifecycle.state in CONTROLLING or self.vehicle.landed_state == "IN_AIR"

    def prearm(self, now: float) -> list[str]:
        """The failing pre-arm checks (``[]``: may take off)."""
        return self.flight.prearm(now)

    def event(self, kind: str, text: str, now: float) -> None:
        self.flight.event(kind, text, now)

    def log_mode(self, kind: str, old: str, new: str, reason: str, now: float) -> None:
        self.flight.log_mode(kind, old, new, reason, now)

    def _behaviour(self) -> Behaviour:
        return self._states[self.lifecycle.state]

    def _on_transition(self, tr: Transition) -> None:
        text = f"{tr.old.value} -> {tr.new.value}: {tr.reason}"
        self.events.add("state", text, tr.t_s, sink=False)
        self.flight.log_mode("state", tr.old.value, tr.new.value, tr.reason, tr.t_s)
        self._states[tr.old].on_exit(tr)
        self._states[tr.new].on_enter(tr)
        self.flight.effectors.state_entered(tr)

    # =========================================================================================
    # the periodic ticks
    # =========================================================================================

    def control(self, now: float) -> None:
        """The control tick (100 Hz): estimate, and in a streaming state compute, guard and
        send this tick's setpoint. Nothing while the overload handover is latched: PX4
        flies, the starved service only relays mocap to it (the runtime's mocap hook)."""
        if self.overload.latched:
            return
        est = self.inputs.estimate(now)
        self.flight.last_estimate = est
        if est is not None:
            self.flight.record(
                EstimateRecord(
                    t_s=now,
                    p_enu_m=est.p_enu_m,
                    v_enu_m_s=est.v_enu_m_s,
                    q_enu_flu=est.quaternion(),
                    omega_flu_rad_s=est.omega_flu_rad_s,
                    a_enu_m_s2=est.a_enu_m_s2,
                )
            )
        self._behaviour().control(now, est)

    def plan(self, now: float) -> None:
        """The planner tick (50 Hz): one MPC step while the controller flies on its plan
        (while the control loop sheds load, one in ``[overload] planner_keep_one_in``)."""
        if self.overload.plan_due():
            self._behaviour().plan(now)

    def control_timing(self, reference_s: float, now: float, missed: int) -> None:
        """After each control tick, its timing (``reference_s`` and ``missed`` as the tick
        got them): the overload detector (:mod:`companion.service.overload`) declares
        shedding, handover (acted on by the safety supervisor's overload rule) and
        recovery, each an event and a ``/mode`` record."""
        ov = self.overload
        if ov.latched and not self.lifecycle.armed:
            ov.release()
            self.event("overload", "disarmed: the service resumes its work (no longer only "
                       "relaying mocap to PX4)", now)  # fmt: skip
        ch = ov.tick(now, reference_s, missed)
        if ch is None:
            return
        self.log_mode("overload", ch.old.value, ch.new.value, ch.reason, now)
        if not ov.s.enabled:
            self.event("overload", f"control loop {ch.new.value} ({ch.reason}; not acted on)", now)
        elif ch.new is OverloadLevel.SHED:
            c = self.cfg
            text = ov.shed_text(
                c.control.control_rate_hz, c.telemetry.rate_hz, c.control.planner_rate_hz
            )
            self.event("overload", f"control loop overloaded ({ch.reason}): {text}", now)
        elif ch.new is OverloadLevel.HANDOVER:
            self.event(
                "overload",
                f"control loop still overloaded ({ch.reason}): handing the vehicle to PX4 "
                "(Hold, then Land)",
                now,
            )
            # the supervisor's overload rule decides, now rather than at its next tick (a
            # starved loop runs that late too)
            self.safety(now)
            if self.lifecycle.state in HANDED_OVER and ov.latch():
                self.event(
                    "overload",
                    "PX4 flies: the service only relays mocap to PX4's EKF until disarmed",
                    now,
                )
        else:
            self.event(
                "overload", f"control loop keeps its deadlines ({ch.reason}): shedding ends", now
            )

    def safety(self, now: float) -> None:
        """The supervisor tick (50 Hz): evaluate the in-flight rules and act on them."""
        mocap_age, att_age, imu_age = self.inputs.ages(now)
        v = self.vehicle
        att = v.attitude
        mocap = self.inputs.last_mocap
        st = self.lifecycle.state
        # PX4's IMU / attitude rejected at the ingest (fault row 26)
        bad_s, bad_why = v.px4_data_bad(now)
        switched = self.flight.imu.update(v.imu_bad_s(now), now)
        if switched:
            self.event("link", switched, now)
        x = SupervisorInputs(
            now_s=now,
            state=st,
            mocap_age_s=mocap_age,
            mocap_frozen=self.inputs.frozen.frozen,
            estimate=self.flight.last_estimate,
            mocap_q_enu_flu=None if mocap is None else mocap.q_enu_flu,
            px4_q_enu_flu=None if att is None else att.q_enu_flu,
            px4_attitude_age_s=att_age,
            imu_age_s=imu_age,
            nonfinite_streak=self.stream.guard.nonfinite_streak,
            # only while PX4 flies our setpoints: in its own Hold/Land (a link loss not yet
            # seen) the controller fights a descent it does not command
            thrust_saturated=self.stream.guard.saturated
            and v.flight_mode == "OFFBOARD"
            and att_age <= self.cfg.safety.px4_telemetry_timeout_s,
            px4_data_bad_s=bad_s,
            px4_data_bad_why=bad_why,
            overload=self.overload.level if self.overload.s.enabled else OverloadLevel.NORMAL,
            overload_why=self.overload.reason,
        )
        silence = min(imu_age, att_age)
        if st in STREAMING and silence > v.of_loss_timeout_s:
            # PX4 has been silent longer than its COM_OF_LOSS_T: if our setpoints did not
            # reach it either, its offboard-loss failsafe has run; stand back and land
            self.vehicle_failsafe(
                f"no data from PX4 for {silence:.2f} s (COM_OF_LOSS_T = "
                f"{v.of_loss_timeout_s:g} s): PX4's failsafe has taken over",
                now,
                px4_silent=True,
            )
            return
        d = self.supervisor.evaluate(x)
        prev, self.decision = self.decision, d
        if d.level != prev.level or d.flags != prev.flags:
            self.log_mode("safety", prev.level, d.level, ",".join(d.flags), now)
        if not d.action:
            return
        self.event("safety", f"{d.action}: {d.reason}", now)
        est = self.flight.last_estimate
        if d.action is SafetyAction.SUSPEND and est is not None:
            self._suspended.suspend(now, d.reason, est)
        elif d.action is SafetyAction.RESUME:
            self._suspended.resume(now)
        elif d.action is SafetyAction.LAND:
            self.px4_land(d.reason, now)
        elif d.action is SafetyAction.ABORT:
            self.abort(d.reason, now)

    def mission(self, now: float) -> None:
        """The mission tick (50 Hz): a disarm ends any armed state; else the state's
        progress (the lifecycle, the task's completion)."""
        st = self.lifecycle.state
        lc = self.lifecycle
        if (
            (lc.armed or st is State.KILLED)
            and st is not State.ARMING
            and self.vehicle.armed is False
            and lc.time_in_state(now) > 1.0
        ):
            self.flight.go(State.WAITING, now, "disarmed")
            return
        self._behaviour().tick(now)

    # =========================================================================================
    # commands (decided in companion.service.commands; executed here)
    # =========================================================================================

    def takeoff(
        self, target_enu_m: np.ndarray, altitude_m: float, est: VehicleState, now: float
    ) -> None:
        """Arm and climb to ``target_enu_m`` (the pre-arm checks passed)."""
        self._arming.takeoff(target_enu_m, altitude_m, est, now)

    def take_over(self, est: VehicleState, now: float) -> None:
        """``hover`` on a vehicle found armed: stream from where it is, then offboard."""
        self._prestream.take_over(est, now)

    def hover(self, est: VehicleState, now: float) -> None:
        self.flight.hover_here(now, est)

    def goto(self, target_enu_m: np.ndarray, yaw_enu_rad: float | None, now: float) -> None:
        yaw = self.flight.task.yaw_enu_rad if yaw_enu_rad is None else yaw_enu_rad
        self.flight.fly(Task("goto", now, target_enu_m, yaw))

    def fly_path(self, eight: FigureEight, params: dict[str, Any], now: float) -> None:
        """Fly to the path's start (then FLYING's tick starts the path there)."""
        self.flight.fly(
            Task("path_approach", now, eight.position(0.0), eight.yaw_enu_rad, eight, params)
        )

    def start_landing(self, now: float, reason: str) -> None:
        """``land`` in offboard: settle where the vehicle is, then descend."""
        self._landing.start(now, reason)

    def kill(self, now: float) -> None:
        self.flight.go(State.KILLED, now, "kill command")
        self.flight.act(Px4Action.KILL)

    # =========================================================================================
    # failsafes
    # =========================================================================================

    def abort(self, reason: str, now: float) -> None:
        """PX4 Hold now, PX4 Land after ``hold_before_land_s`` (abort, safety, failures)."""
        self._hold.abort(reason, now)

    def px4_land(self, reason: str, now: float) -> None:
        self._land.land(reason, now)

    def failsafe(self, reason: str, now: float) -> None:
        """Safe state after an internal failure: abort when armed; nothing on the ground."""
        st = self.lifecycle.state
        self.event("failsafe", reason, now)
        if st is State.ARMING or st in STREAMING or st in (State.EXTERNAL, State.VEHICLE_FAILSAFE):
            self.abort(reason, now)

    def vehicle_failsafe(
        self, reason: str, now: float, *, px4_mode: str | None = None, px4_silent: bool = False
    ) -> None:
        """PX4 left offboard (its failsafe, a pilot, a reboot), or was silent longer than
        its offboard-loss timeout: never re-engage
        (:class:`~companion.service.director.exits.VehicleFailsafe`)."""
        self._failsafe.enter(reason, now, px4_mode=px4_mode, px4_silent=px4_silent)

    def watchdog_tripped(
        self, silence_s: float, result: str, t_trip_s: float | None, now: float
    ) -> None:
        """The setpoint watchdog commanded Hold (the control loop was silent): follow it."""
        if self.lifecycle.state not in STREAMING:
            return
        self.event(
            "watchdog",
            f"setpoint watchdog tripped after {silence_s:.3f} s of silence: {result}",
            now,
        )
        # Hold was commanded when the watchdog tripped: the hold time counts from then
        self._hold.hold(
            t_trip_s if t_trip_s is not None else now,
            "setpoint watchdog",
            land_after=self.cfg.safety.watchdog_then_land,
        )

    def on_estimator_reset(self, jump_m: float, now: float) -> None:
        """The estimator reset itself to a mocap pose ``jump_m`` away. A big jump (a moved
        mocap frame, a re-identified body, a frame mix-up) in flight re-anchors the plan at
        the new estimate (no setpoint step towards the old reference), and aborts when it
        happens more often than ``safety.max_estimator_resets_in_flight``."""
        self.event("estimator_reset", f"estimator reset to the mocap pose ({jump_m:.3f} m)", now)
        if jump_m <= ESTIMATOR_JUMP_REPLAN_M or self.lifecycle.state not in CONTROLLING:
            return
        f = self.flight
        f.resets_in_flight += 1
        if f.resets_in_flight > self.cfg.safety.max_estimator_resets_in_flight:
            self.abort(
                f"{f.resets_in_flight} estimator jumps in flight (last {jump_m:.2f} m): "
                "mocap inconsistent with PX4's IMU (frame mix-up? moved mocap frame?)",
                now,
            )
            return
        est = self.inputs.estimate(now)
        if est is not None:
            self.pipeline.start_planner(est)
            f.hover_here(now, est)

    def on_link_delay(self, delay_s: float, now: float) -> None:
        """The MAVLink round trip (TIMESYNC, or twice PX4's IMU lateness), 20 Hz: the rates
        path's slow-link switch (:class:`companion.service.stream.SlowLinkSwitch`)."""
        if not self.slow_link.update(delay_s, now):
            return
        if self.slow_link.slow:
            self.counters["slow_link_switches"] += 1
            ahead = self.cfg.control.slow_link_predict_s
            self.event(
                "link",
                f"slow link (round trip {delay_s * 1e3:.0f} ms): attitude setpoints, "
                f"controller {ahead * 1e3:.0f} ms ahead",
                now,
            )
        else:
            self.event("link", f"link fast again ({delay_s * 1e3:.0f} ms): rate setpoints", now)

    def on_vehicle_change(self, name: str, value: Any, now: float) -> None:
        """PX4 changed something (:class:`VehicleView` attribute ``name``, or ``restart``)."""
        st = self.lifecycle.state
        self.log_mode(name, "", str(value), "PX4", now)
        if name == "statustext":
            self.events.add("px4", str(value), now, sink=False)
        elif name == "restart":
            self.event("px4_restart", "autopilot rebooted (IMU time went back)", now)
            self.flight.act(Px4Action.REQUEST_RATES)
            if st in STREAMING or st in (State.PX4_HOLD, State.PX4_LAND, State.EXTERNAL):
                self.vehicle_failsafe("autopilot rebooted", now)
        elif name == "flight_mode":
            if self.lifecycle.offboard and value != "OFFBOARD":
                self.vehicle_failsafe(f"PX4 left offboard for {value}", now, px4_mode=value)
            else:
                self._behaviour().on_flight_mode(value, now)
        elif name == "armed":
            if value and st in (State.WAITING, State.READY, State.DISCONNECTED):
                self.flight.go(State.EXTERNAL, now, "armed by someone else")
            elif not value and (
                (self.lifecycle.armed and st is not State.ARMING) or st is State.KILLED
            ):
                self.flight.go(State.WAITING, now, "disarmed")
        elif name == "connected":
            self.event(
                "link", "PX4 link up" if value else "PX4 link lost (no heartbeat for 3 s)", now
            )

    def connected(self, armed: bool, now: float) -> None:
        """The autopilot link is up: a restarted service never takes over an armed vehicle."""
        if armed:
            self.flight.go(State.EXTERNAL, now, "vehicle already armed at connection")
        else:
            self.flight.go(State.WAITING, now, "autopilot connected")

    def stopping(self, now: float) -> bool:
        """The service stops: when it was flying, PX4 Hold (stops MAVSDK's re-sending), then
        Land; returns whether the runtime must command that before it closes the link."""
        st = self.lifecycle.state
        if st not in STREAMING or not self.vehicle.connected:
            return False
        self.event("shutdown", f"stopped in {st.value}: PX4 Hold, then Land", now)
        self._hold.hold(now, "service stopping", land_after=None)
        return True

    # =========================================================================================
    # PX4's answers
    # =========================================================================================

    def action_done(self, action: Px4Action, now: float) -> None:
        if action is Px4Action.OFFBOARD_START:
            self.counters["offboard_starts"] += 1
        self._behaviour().on_action_done(action, now)

    def action_failed(self, action: Px4Action, error: str, now: float) -> None:
        if action is Px4Action.ARM:
            reason = f"arming refused by PX4: {error}"
            if self.vehicle.statustexts:
                reason += f" ({self.vehicle.statustexts[-1]})"
            self.event("command_failed", reason, now)
            self._behaviour().on_action_failed(action, reason, now)
        elif action is Px4Action.OFFBOARD_START:
            self._behaviour().on_action_failed(action, error, now)
        elif action is Px4Action.HOLD:
            self.event("command_failed", f"hold: {error}: landing now", now)
            self.px4_land("Hold refused", now)
        else:
            self.event("command_failed", f"{action.value}: {error}", now)
