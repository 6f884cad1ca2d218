"""The flight director (pure): every flight decision of the service, time in, actions out.

*Longer than the project's ~600 lines on purpose:* it is one state machine. Every
transition, the task it sets and the planner target that goes with it are read together
here; the parts that are not decisions (commands, status, the setpoint stream, inputs,
landing ramps) are already their own modules.

The service's runtime (:mod:`companion.service.runtime`) owns the I/O: Zenoh, MAVSDK,
threads, the clock. It calls the director on the loop with the time of each event, and
the director decides:

* the **lifecycle** (:mod:`companion.service.lifecycle`): waiting -> ready -> arming ->
  prestream -> starting -> takeoff -> flying -> landing -> touchdown, and the exits
  (PX4 Hold/Land, vehicle failsafe, kill), with the task flown in each state;
* the **task and the planner's target together** (:meth:`_fly`): take-off, hover, goto,
  the path's approach and the path, the landing descent; arrival; the landing sequence
  (settle, descend on a :class:`~companion.service.mission.LandingRamp`, touchdown,
  spool-down, disarm);
* each control tick's **setpoint** (:meth:`control`): the pipeline's command, or the
  idle/spool-down collective, through the PX4 boundary and the output guard, handed to
  ``send``;
* what the **safety supervisor**'s decisions, PX4's own mode changes, estimator resets,
  the setpoint watchdog and internal failures do to the flight.

What it wants from PX4 it asks for as a :class:`Px4Action` through ``act``; the runtime
runs the action and reports back with :meth:`action_done` / :meth:`action_failed`. It reads
PX4's telemetry through a :class:`VehicleView` (the vehicle link's attributes). Command
decisions (what each command is accepted for) live in :mod:`companion.service.commands`,
status and telemetry in :mod:`companion.service.status`.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from companion import frames
from companion.io.px4 import Setpoint
from companion.pipeline import ControlPipeline
from companion.planning.references import FigureEight
from companion.service.config import ServiceConfig
from companion.service.events import EventLog
from companion.service.inputs import Inputs, VehicleView
from companion.service.lifecycle import CONTROLLING, STREAMING, Lifecycle, State, Transition
from companion.service.mission import Arrival, Landing, Task
from companion.service.safety import (
    Decision,
    Fence,
    SafetySupervisor,
    SupervisorInputs,
    prearm_failures,
)
from companion.service.stream import SetpointStream, SlowLinkSwitch
from companion.types import VehicleState

PATH_LEAD_S = 1.0  # a path starts this long after its start point is reached (MPC horizon)
PATH_END_GRACE_S = 0.5
#: an estimator reset that moves the estimate further than this re-anchors the plan (and
#: counts towards safety.max_estimator_resets_in_flight); small ones are only logged
ESTIMATOR_JUMP_REPLAN_M = 0.25
READY_HYSTERESIS_S = 0.5  # READY -> WAITING only when a pre-arm check fails this long
DISARM_RETRY_S = 0.5  # after touchdown, DISARM is asked again this often
OFFBOARD_START_ATTEMPTS = 3  # PX4 refused Offboard: ask again, at most this many times in all
OFFBOARD_RETRY_S = 0.5  # ... after this much more streaming


class Px4Action(enum.StrEnum):
    """What the director asks PX4 for (the runtime runs it and reports back)."""

    ARM = "arm"
    DISARM = "disarm"
    KILL = "kill"
    OFFBOARD_START = "offboard_start"
    HOLD = "hold"  # stop offboard (MAVSDK's re-sending with it) -> PX4 Hold; else Hold
    LAND = "land"
    REQUEST_RATES = "request_rates"  # PX4's telemetry rates again (after a reboot)
    #: stop MAVSDK re-sending the last setpoint (offboard.stop; its Hold may not get through)
    STOP_RESENDING = "stop_resending"


#: PX4 modes a pilot selects (RC or a ground station's stick mode): never overridden
PILOT_MODES = frozenset({"POSCTL", "ALTCTL", "STABILIZED", "MANUAL", "ACRO", "RATTITUDE"})
#: PX4 modes its own failsafes choose once ``companion px4 apply`` set the parameters
#: (COM_OBL_RC_ACT = 4 Land; Descend is reported as Land); Return only by a fallback
PX4_FAILSAFE_MODES = frozenset({"LAND", "RETURN_TO_LAUNCH"})
FAILSAFE_LAND_RETRY_S = 1.0  # Land is asked again this often until PX4 flies it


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
        log: Callable[[str, float, dict[str, Any]], None] = lambda *_: None,
        on_transition: Callable[[Transition], None] = lambda _: None,
    ) -> None:
        self.cfg = cfg
        self.pipeline = pipeline
        self.inputs = inputs
        self.vehicle: VehicleView = inputs.vehicle
        self.events = events
        self._act = act
        self._log = log
        self._on_transition_hook = on_transition
        s = cfg.safety
        self.fence = Fence(s.fence_min_enu_m.copy(), s.fence_max_enu_m.copy())
        self.supervisor = SafetySupervisor(s, self.fence)
        self.lifecycle = Lifecycle(on_change=self._on_transition)
        self.counters = {
            "commands": 0,
            "commands_rejected": 0,
            "setpoints_gated": 0,
            "setpoints_nonfinite": 0,
            "vehicle_failsafes": 0,
            "offboard_starts": 0,
            "slow_link_switches": 0,
        }
        self.stream = SetpointStream(cfg, pipeline, send, log, self.counters)
        #: PX4's IMU data is bad (every sample rejected, fault row 26): the rates path sends
        #: attitude setpoints, as on a slow link, so that PX4 closes the attitude loop on its
        #: own sensors; the service's attitude from mocap alone lags too much to close it
        #: through the link (measured: a hover on it oscillated to 18 deg within 2 s)
        self.imu_degraded = False
        self._imu_good_since: float | None = None
        self.decision = Decision("ok")
        self.last_estimate: VehicleState | None = None
        #: rates path degraded to attitude setpoints (a slow MAVLink link, fault row 12)
        self.slow_link = SlowLinkSwitch(
            cfg.control.slow_link_rtt_s if cfg.control.command_path == "rates" else 0.0
        )
        # the flight
        self.task = Task("idle", 0.0)
        self.arrival = Arrival(cfg.mission)
        self.landing = Landing(cfg.mission)
        self.ground_z_m: float | None = None  # take-off height; None after a take-over
        self._takeover = False
        self._suspended_task: Task | None = None
        self._suspended_from: State | None = None
        self._land_after_hold = True
        self._ready_failing_since: float | None = None
        self._last_disarm_try = -math.inf
        self._offboard_attempts = 0
        self._offboard_retry_at: float | None = None
        self._resets_in_flight = 0
        #: after PX4's own failsafe (or a PX4 silence) the service asks Land until PX4
        #: flies it, so that PX4 never goes back to Offboard (see vehicle_failsafe)
        self._failsafe_land = False
        self._failsafe_land_at = math.inf
        self._failsafe_land_ok = False  # PX4 accepted Land (and shows it)

    # =========================================================================================
    # what the director knows
    # =========================================================================================

    @property
    def state(self) -> State:
        return self.lifecycle.state

    def airborne(self) -> bool:
        return self.lifecycle.state in CONTROLLING or self.vehicle.landed_state == "IN_AIR"

    def prearm(self, now: float) -> list[str]:
        """The failing pre-arm checks (``[]``: may take off)."""
        mocap_age, att_age, imu_age = self.inputs.ages(now)
        att = self.vehicle.attitude
        fails = prearm_failures(
            self.cfg.safety,
            self.fence,
            mocap=self.inputs.last_mocap,
            mocap_age_s=mocap_age,
            mocap_frozen=self.inputs.frozen.frozen,
            estimator_problems=self.inputs.health(now).problems,
            estimate=self.inputs.estimate(now),
            px4_q_enu_flu=None if att is None else att.q_enu_flu,
            px4_attitude_age_s=att_age,
            imu_age_s=imu_age,
        )
        if not self.vehicle.connected:
            fails.insert(0, "no autopilot link")
        elif self.vehicle.px4_refusal:
            fails.append(self.vehicle.px4_refusal)
        return fails

    # =========================================================================================
    # events, the lifecycle and the task
    # =========================================================================================

    def event(self, kind: str, text: str, now: float) -> None:
        self.events.add(kind, text, now)

    def _go(self, new: State, now: float, reason: str) -> None:
        self.lifecycle.go(new, now, reason)

    def _on_transition(self, tr: Transition) -> None:
        text = f"{tr.old.value} -> {tr.new.value}: {tr.reason}"
        self.events.add("state", text, tr.t_s, sink=False)
        self.log_mode("state", tr.old.value, tr.new.value, tr.reason, tr.t_s)
        if tr.new not in STREAMING and tr.old in STREAMING:
            self._set_task(Task("idle", tr.t_s))
        self._on_transition_hook(tr)

    def _set_task(self, task: Task) -> None:
        self.task = task
        self.arrival.reset()
        self._log("/task", task.t_start_s, task.log_record())

    def _fly(self, task: Task) -> None:
        """Make ``task`` the task and the planner's target at once (a point to hold)."""
        assert task.p_enu_m is not None
        self.pipeline.set_waypoint(task.p_enu_m, task.yaw_enu_rad)
        self._set_task(task)

    def _hover_here(self, now: float, est: VehicleState) -> None:
        yaw = (
            frames.yaw_enu_from_R_enu_flu(est.R_enu_flu)
            if self.task.p_enu_m is None
            else self.task.yaw_enu_rad
        )
        self._fly(Task("hover", now, est.p_enu_m.copy(), yaw))

    # =========================================================================================
    # the periodic ticks
    # =========================================================================================

    def control(self, now: float) -> None:
        """The control tick (100 Hz): estimate, and in a streaming state compute, guard and
        send this tick's setpoint."""
        est = self.inputs.estimate(now)
        self.last_estimate = est
        if est is not None:
            self._log(
                "/estimate",
                now,
                {
                    "p_enu_m": est.p_enu_m,
                    "v_enu_m_s": est.v_enu_m_s,
                    "q_enu_flu": est.quaternion(),
                    "omega_flu_rad_s": est.omega_flu_rad_s,
                    "a_enu_m_s2": est.a_enu_m_s2,
                },
            )
        st = self.lifecycle.state
        if st not in STREAMING:
            return
        flying = st in CONTROLLING or (self._takeover and st in (State.PRESTREAM, State.STARTING))
        if flying and est is not None and self.pipeline.plan is not None:
            near = self.landing.near_ground(est, self.ground_z_m)
            self.stream.fly(
                now,
                est,
                on_ground=near and st in (State.TAKEOFF, State.LANDING),
                slow_link=self.slow_link.slow,
                attitude_setpoints=self.imu_degraded,
                estimate_at=self.inputs.estimate,
            )
        elif st is State.TOUCHDOWN:  # spool down from the last thrust, collective only
            spool = self.cfg.mission.spool_down_s
            k = 0.0 if spool <= 0 else max(0.0, 1.0 - self.lifecycle.time_in_state(now) / spool)
            self.stream.collective(now, self.stream.last_thrust_N * k)
        else:  # idle on the ground (prestream): zero rates, zero thrust, motors at idle
            self.stream.collective(now, 0.0, in_flight=flying)

    def plan(self, now: float) -> None:
        """The planner tick (50 Hz): one MPC step while the controller flies on its plan."""
        st = self.lifecycle.state
        if self.pipeline.plan is not None and st in STREAMING and st is not State.TOUCHDOWN:
            self.pipeline.plan_step(now)

    def safety(self, now: float) -> None:
        """The supervisor tick (50 Hz): evaluate the in-flight rules and act on them."""
        mocap_age, att_age, imu_age = self.inputs.ages(now)
        att = self.vehicle.attitude
        mocap = self.inputs.last_mocap
        st_now = self.lifecycle.state
        # PX4's IMU / attitude rejected at the ingest (fault row 26); a VehicleView without
        # the bookkeeping (a unit test's fake) has none
        data_bad = getattr(self.vehicle, "px4_data_bad", None)
        bad_s, bad_why = data_bad(now) if data_bad is not None else (0.0, "")
        imu_bad = getattr(self.vehicle, "imu_bad_s", None)
        self._imu_bad_step(0.0 if imu_bad is None else imu_bad(now), now)
        x = SupervisorInputs(
            now_s=now,
            state=st_now,
            mocap_age_s=mocap_age,
            mocap_frozen=self.inputs.frozen.frozen,
            estimate=self.last_estimate,
            mocap_q_enu_flu=None if mocap is None else mocap.q_enu_flu,
            px4_q_enu_flu=None if att is None else att.q_enu_flu,
            px4_attitude_age_s=att_age,
            imu_age_s=imu_age,
            nonfinite_streak=self.stream.guard.nonfinite_streak,
            # only while PX4 flies our setpoints: in its own Hold/Land (a link loss not yet
            # seen) the controller fights a descent it does not command
            thrust_saturated=self.stream.guard.saturated
            and self.vehicle.flight_mode == "OFFBOARD"
            and att_age <= self.cfg.safety.px4_telemetry_timeout_s,
            px4_data_bad_s=bad_s,
            px4_data_bad_why=bad_why,
        )
        silence = min(imu_age, att_age)
        if st_now in STREAMING and silence > self.vehicle.of_loss_timeout_s:
            # PX4 has been silent longer than its COM_OF_LOSS_T: if our setpoints did not
            # reach it either, its offboard-loss failsafe has run; stand back and land
            self.vehicle_failsafe(
                f"no data from PX4 for {silence:.2f} s (COM_OF_LOSS_T = "
                f"{self.vehicle.of_loss_timeout_s:g} s): PX4's failsafe has taken over",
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
        est = self.last_estimate
        st = self.lifecycle.state
        if d.action == "suspend" and est is not None:
            self._suspended_task, self._suspended_from = self.task, st
            yaw = frames.yaw_enu_from_R_enu_flu(est.R_enu_flu)
            self._fly(Task("hover", now, est.p_enu_m.copy(), yaw, params={"suspended": True}))
            self._go(State.SUSPENDED, now, d.reason)
        elif d.action == "resume":
            self._resume(now)
        elif d.action == "land":
            self.px4_land(d.reason, now)
        elif d.action == "abort":
            self.abort(d.reason, now)

    def _imu_bad_step(self, imu_bad_s: float, now: float) -> None:
        """Attitude setpoints while PX4's IMU stream is bad (:attr:`imu_degraded`): on once
        it was bad for the estimator's ``imu_timeout_s`` (it runs on mocap alone then), off
        once it was good again for ``safety.px4_data_resume_after_s``. On both paths: the
        rates path's rate setpoints would be flown by PX4 on the IMU it has (fine) but are
        computed from an attitude the estimator no longer propagates; the actuator path's
        own attitude loop runs on the IMU's rates and is blind without them, so PX4, which
        closes attitude on its own sensors, takes the attitude loop over."""
        if imu_bad_s > 0.0:
            self._imu_good_since = None
            if not self.imu_degraded and imu_bad_s >= self.cfg.estimator.imu_timeout_s:
                self.imu_degraded = True
                self.event(
                    "link", "PX4 IMU data rejected: attitude setpoints (PX4 closes attitude)", now
                )
            return
        if not self.imu_degraded:
            return
        if self._imu_good_since is None:
            self._imu_good_since = now
        elif now - self._imu_good_since >= self.cfg.safety.px4_data_resume_after_s:
            self.imu_degraded = False
            self._imu_good_since = None
            kind = "rate" if self.cfg.control.command_path == "rates" else "actuator"
            self.event("link", f"PX4 IMU data good again: {kind} setpoints", now)

    def log_mode(self, kind: str, old: str, new: str, reason: str, now: float) -> None:
        self._log("/mode", now, {"kind": kind, "old": old, "new": new, "reason": reason})

    def _resume(self, now: float) -> None:
        prev, frm = self._suspended_task, self._suspended_from
        self._suspended_task = self._suspended_from = None
        if frm is State.LANDING:
            self.start_landing(now, "mocap back: landing resumed")
            return
        target, yaw = self.task.p_enu_m, self.task.yaw_enu_rad
        if (
            prev is not None
            and prev.kind in ("goto", "hover", "takeoff")
            and prev.p_enu_m is not None
        ):
            target, yaw = prev.p_enu_m, prev.yaw_enu_rad
        if target is not None:
            kind = "hover" if prev is None or prev.kind == "path" else prev.kind
            self._fly(Task(kind, now, np.asarray(target), yaw))
        self._go(State.TAKEOFF if frm is State.TAKEOFF else State.FLYING, now, "mocap fresh again")

    def mission(self, now: float) -> None:
        """The mission tick (50 Hz): the lifecycle's progress and the task's completion."""
        st = self.lifecycle.state
        v = self.vehicle
        m = self.cfg.mission
        lc = self.lifecycle
        if (
            (lc.armed or st is State.KILLED)
            and st is not State.ARMING
            and v.armed is False
            and lc.time_in_state(now) > 1.0
        ):
            self._go(State.WAITING, now, "disarmed")
            return
        if st is State.DISCONNECTED:
            if v.connected:
                self._go(State.EXTERNAL if v.armed else State.WAITING, now, "link up")
        elif st is State.WAITING:
            if not v.connected:
                self._go(State.DISCONNECTED, now, "PX4 link lost")
            elif v.armed:
                self._go(State.EXTERNAL, now, "armed by someone else")
            elif not self.prearm(now):
                self._go(State.READY, now, "inputs fresh, checks pass")
        elif st is State.READY:
            fails = self.prearm(now)
            if not fails:
                self._ready_failing_since = None
            elif self._ready_failing_since is None:
                self._ready_failing_since = now
            elif now - self._ready_failing_since > READY_HYSTERESIS_S:
                self._ready_failing_since = None
                self._go(State.WAITING, now, fails[0])
        elif st is State.PRESTREAM:
            if lc.time_in_state(now) >= m.prestream_s:
                self._go(State.STARTING, now, f"{m.prestream_s} s of setpoints")
                self._offboard_attempts = 0
                self._ask_offboard()
        elif st is State.STARTING:
            if lc.time_in_state(now) > m.offboard_start_timeout_s:
                self.abort("offboard did not start", now)
            elif self._offboard_retry_at is not None and now >= self._offboard_retry_at:
                self._ask_offboard()
        elif st is State.TAKEOFF:
            self._takeoff_step(now)
        elif st is State.FLYING:
            if self.last_estimate is not None:
                self._fly_task(now, self.last_estimate)
        elif st is State.LANDING:
            est = self.last_estimate
            if est is not None:
                self._landing_step(now, est)
        elif st is State.VEHICLE_FAILSAFE:
            self._failsafe_land_step(now)
        elif st is State.TOUCHDOWN:
            t_in = lc.time_in_state(now)
            if t_in >= m.spool_down_s and now - self._last_disarm_try > DISARM_RETRY_S:
                self._last_disarm_try = now
                self._act(Px4Action.DISARM)
            if t_in > m.spool_down_s + m.disarm_timeout_s:
                self.px4_land("not disarmed after touchdown: PX4 Land finishes", now)
        elif (
            st is State.PX4_HOLD
            and self._land_after_hold
            and lc.time_in_state(now) >= self.cfg.safety.hold_before_land_s
        ):
            self.px4_land("hold time over", now)

    def _takeoff_step(self, now: float) -> None:
        est, task = self.last_estimate, self.task
        if est is None or task.p_enu_m is None:
            return
        if self.arrival.check(est, task.p_enu_m, now):
            self._set_task(Task("hover", now, task.p_enu_m.copy(), task.yaw_enu_rad))
            self._go(State.FLYING, now, "take-off height reached")
        elif self.lifecycle.time_in_state(now) > self.cfg.mission.takeoff_timeout_s:
            self.event("takeoff", "take-off height not reached in time: hovering", now)
            self._set_task(Task("hover", now, task.p_enu_m.copy(), task.yaw_enu_rad))
            self._go(State.FLYING, now, "take-off timeout")

    def _fly_task(self, now: float, est: VehicleState) -> None:
        task = self.task
        if task.kind == "path_approach" and task.p_enu_m is not None and task.path is not None:
            if self.arrival.check(est, task.p_enu_m, now):
                old = task.path
                eight = FigureEight(
                    old.speed_m_s,
                    old.center_enu_m,
                    start_time_s=now + PATH_LEAD_S,
                    duration_s=old.duration_s,
                    yaw_enu_rad=old.yaw_enu_rad,
                )
                c = self.cfg.control
                analytic = (
                    eight
                    if c.controller == "geometric" and c.analytic_reference_for_geometric
                    else None
                )
                self.pipeline.set_path(eight, analytic=analytic)
                self._set_task(Task("path", now, None, eight.yaw_enu_rad, eight))
            elif now - task.t_start_s > self.cfg.mission.path_approach_timeout_s:
                self.event("path", "path start not reached in time: hovering", now)
                self._hover_here(now, est)
        elif task.kind == "path" and task.path is not None:
            p = task.path
            assert p.duration_s is not None
            if now > p.start_time_s + p.duration_s + PATH_END_GRACE_S:
                end = p.position(p.start_time_s + p.duration_s)
                self._fly(Task("hover", now, end, p.yaw_enu_rad))
                self.event("path", "path done: hovering at its end", now)

    # --- landing ---------------------------------------------------------------------------

    def start_landing(self, now: float, reason: str) -> None:
        """``land`` in offboard: settle where the vehicle is, then descend
        (:class:`companion.service.mission.Landing`)."""
        est = self.last_estimate
        if est is None:
            self.px4_land("no estimate to land on", now)
            return
        # where the plan has the vehicle now, not the estimate: a controller without
        # integral action flies a steady offset from its reference (the Lee controller's is
        # ~5 cm), and a landing hold at the estimate made the path-mode planner jump there
        # at full jerk (40 m/s^3), which tipped the actuators path over in some landings
        here = self.pipeline.reference(now).p_enu_m if self.pipeline.plan is not None else None
        start = est.p_enu_m if here is None else here
        self.landing.start()
        self._fly(Task("landing", now, np.array(start, dtype=float), self.task.yaw_enu_rad))
        self._go(State.LANDING, now, reason)

    def _landing_step(self, now: float, est: VehicleState) -> None:
        lc = self.lifecycle
        task = self.task
        assert task.p_enu_m is not None  # the landing task holds its start point
        ramp = self.landing.descent(
            est, task.p_enu_m, now, lc.time_in_state(now), self.ground_z_m, task.yaw_enu_rad
        )
        if ramp is not None:
            self.pipeline.set_path(ramp)
            self.log_mode("event", "landing", "descent", "settled: descending", now)
        step = self.stream.last_step
        ref = None if step is None else step.reference.p_enu_m
        if self.landing.touchdown(est, now, self.ground_z_m, self.vehicle.landed_state, ref):
            self._go(State.TOUCHDOWN, now, "touchdown")

    # =========================================================================================
    # commands (decided in companion.service.commands; executed here)
    # =========================================================================================

    def takeoff(
        self, target_enu_m: np.ndarray, altitude_m: float, est: VehicleState, now: float
    ) -> None:
        """Arm and climb to ``target_enu_m`` (the pre-arm checks passed)."""
        yaw = frames.yaw_enu_from_R_enu_flu(est.R_enu_flu)
        self.ground_z_m = float(est.p_enu_m[2])
        self._resets_in_flight = 0
        self._takeover = False
        self.pipeline.stop_planner()  # a new flight: the planner starts once armed
        self._set_task(Task("takeoff", now, target_enu_m, yaw, params={"altitude_m": altitude_m}))
        self._go(State.ARMING, now, "takeoff command")
        self._act(Px4Action.ARM)

    def take_over(self, est: VehicleState, now: float) -> None:
        """``hover`` on a vehicle found armed: stream from where it is, then offboard."""
        yaw = frames.yaw_enu_from_R_enu_flu(est.R_enu_flu)
        self.pipeline.start_planner(est)
        self._takeover = True
        self.ground_z_m = None
        self._set_task(Task("hover", now, est.p_enu_m.copy(), yaw, params={"takeover": True}))
        self._go(State.PRESTREAM, now, "hover command: taking over")

    def hover(self, est: VehicleState, now: float) -> None:
        self._hover_here(now, est)

    def goto(self, target_enu_m: np.ndarray, yaw_enu_rad: float | None, now: float) -> None:
        yaw = self.task.yaw_enu_rad if yaw_enu_rad is None else yaw_enu_rad
        self._fly(Task("goto", now, target_enu_m, yaw))

    def fly_path(self, eight: FigureEight, params: dict[str, Any], now: float) -> None:
        """Fly to the path's start (then :meth:`_fly_task` starts the path there)."""
        self._fly(Task("path_approach", now, eight.position(0.0), eight.yaw_enu_rad, eight, params))

    def kill(self, now: float) -> None:
        self._go(State.KILLED, now, "kill command")
        self._act(Px4Action.KILL)

    # =========================================================================================
    # failsafes
    # =========================================================================================

    def abort(self, reason: str, now: float) -> None:
        """PX4 Hold now, PX4 Land after ``hold_before_land_s`` (abort, safety, failures)."""
        st = self.lifecycle.state
        if st in (State.PX4_HOLD, State.PX4_LAND, State.KILLED) or not self.lifecycle.armed:
            return
        self._land_after_hold = True
        self._go(State.PX4_HOLD, now, reason)
        self._act(Px4Action.HOLD)

    def px4_land(self, reason: str, now: float) -> None:
        st = self.lifecycle.state
        if st in (State.PX4_LAND, State.KILLED) or not self.lifecycle.can_go(State.PX4_LAND):
            return
        self._go(State.PX4_LAND, now, reason)
        self._act(Px4Action.LAND)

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
        its offboard-loss timeout: never re-engage.

        PX4 v1.15 goes *back* to Offboard by itself as soon as setpoints arrive again (the
        offboard-loss fallback clears with its condition, failsafe.cpp), and MAVSDK keeps
        re-sending the last setpoint until it sees PX4 out of Offboard: a link that comes
        back would fly that stale setpoint. So after PX4's own failsafe (Land, Return) or
        a silence, the service stops MAVSDK's re-sending and asks PX4 for Land until PX4
        flies it: Land becomes the user's intention, which setpoints cannot override. A
        pilot's mode (Position, Altitude, ...) is left alone."""
        st = self.lifecycle.state
        if st in (State.VEHICLE_FAILSAFE, State.KILLED, State.WAITING, State.READY):
            return
        self.counters["vehicle_failsafes"] += 1
        self.event("vehicle_failsafe", f"{reason}; the service will not re-engage offboard", now)
        self._go(State.VEHICLE_FAILSAFE, now, reason)
        self._failsafe_land = px4_silent or (px4_mode in PX4_FAILSAFE_MODES)
        self._failsafe_land_ok = False
        if px4_silent:
            self._act(Px4Action.STOP_RESENDING)
        if self._failsafe_land:
            self._failsafe_land_at = now
            self._failsafe_land_step(now)

    def _failsafe_land_step(self, now: float) -> None:
        v = self.vehicle
        if not self._failsafe_land or not v.armed:
            return
        if v.flight_mode in PILOT_MODES:
            self._failsafe_land = False  # a pilot took over: theirs now
            self.event("vehicle_failsafe", f"PX4 in {v.flight_mode}: left to the pilot", now)
            return
        if self._failsafe_land_ok and v.flight_mode == "LAND":
            return
        if now >= self._failsafe_land_at and v.connected:
            self._failsafe_land_at = now + FAILSAFE_LAND_RETRY_S
            self._act(Px4Action.LAND)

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
        self._land_after_hold = self.cfg.safety.watchdog_then_land
        # Hold was commanded when the watchdog tripped: the hold time counts from then
        self._go(State.PX4_HOLD, t_trip_s if t_trip_s is not None else now, "setpoint watchdog")

    def on_estimator_reset(self, jump_m: float, now: float) -> None:
        """The estimator reset itself to a mocap pose ``jump_m`` away. A big jump (a moved
        mocap frame, a re-identified body, a frame mix-up) in flight re-anchors the plan at
        the new estimate (no setpoint step towards the old reference), and aborts when it
        happens more often than ``safety.max_estimator_resets_in_flight``."""
        self.event("estimator_reset", f"estimator reset to the mocap pose ({jump_m:.3f} m)", now)
        if jump_m <= ESTIMATOR_JUMP_REPLAN_M or self.lifecycle.state not in CONTROLLING:
            return
        self._resets_in_flight += 1
        if self._resets_in_flight > self.cfg.safety.max_estimator_resets_in_flight:
            self.abort(
                f"{self._resets_in_flight} estimator jumps in flight (last {jump_m:.2f} m): "
                "mocap inconsistent with PX4's IMU (frame mix-up? moved mocap frame?)",
                now,
            )
            return
        est = self.inputs.estimate(now)
        if est is not None:
            self.pipeline.start_planner(est)
            self._hover_here(now, est)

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
            self._act(Px4Action.REQUEST_RATES)
            if st in STREAMING or st in (State.PX4_HOLD, State.PX4_LAND, State.EXTERNAL):
                self.vehicle_failsafe("autopilot rebooted", now)
        elif name == "flight_mode":
            if self.lifecycle.offboard and value != "OFFBOARD":
                self.vehicle_failsafe(f"PX4 left offboard for {value}", now, px4_mode=value)
            elif st is State.VEHICLE_FAILSAFE and self._failsafe_land and value != "LAND":
                self._failsafe_land_ok = False
                self._failsafe_land_at = now  # e.g. back in Offboard: Land again at once
                self._failsafe_land_step(now)
        elif name == "armed":
            if value and st in (State.WAITING, State.READY, State.DISCONNECTED):
                self._go(State.EXTERNAL, now, "armed by someone else")
            elif not value and (
                (self.lifecycle.armed and st is not State.ARMING) or st is State.KILLED
            ):
                self._go(State.WAITING, now, "disarmed")
        elif name == "connected":
            self.event(
                "link", "PX4 link up" if value else "PX4 link lost (no heartbeat for 3 s)", now
            )

    def connected(self, armed: bool, now: float) -> None:
        """The autopilot link is up: a restarted service never takes over an armed vehicle."""
        if armed:
            self._go(State.EXTERNAL, now, "vehicle already armed at connection")
        else:
            self._go(State.WAITING, now, "autopilot connected")

    def stopping(self, now: float) -> bool:
        """The service stops: when it was flying, PX4 Hold (stops MAVSDK's re-sending), then
        Land; returns whether the runtime must command that before it closes the link."""
        st = self.lifecycle.state
        if st not in STREAMING or not self.vehicle.connected:
            return False
        self.event("shutdown", f"stopped in {st.value}: PX4 Hold, then Land", now)
        self._go(State.PX4_HOLD, now, "service stopping")
        return True

    # =========================================================================================
    # PX4's answers
    # =========================================================================================

    def _ask_offboard(self) -> None:
        self._offboard_retry_at = None
        self._offboard_attempts += 1
        self._act(Px4Action.OFFBOARD_START)

    def action_done(self, action: Px4Action, now: float) -> None:
        st = self.lifecycle.state
        if action is Px4Action.ARM:
            if st is not State.ARMING:
                return  # aborted or killed meanwhile
            est = self.inputs.estimate(now)
            if est is None:
                self.px4_land("no estimate after arming", now)
                return
            self.pipeline.start_planner(est)
            self._go(State.PRESTREAM, now, "armed")
        elif action is Px4Action.LAND and st is State.VEHICLE_FAILSAFE and self._failsafe_land:
            self._failsafe_land_ok = True
            self.event("vehicle_failsafe", "PX4 accepted Land: it is the intention now", now)
        elif action is Px4Action.OFFBOARD_START:
            self.counters["offboard_starts"] += 1
            if st is not State.STARTING:
                return
            if self._takeover:
                self._takeover = False
                self._go(State.FLYING, now, "offboard: took over")
            else:
                task = self.task  # the take-off target becomes the planner's
                assert task.p_enu_m is not None
                self.pipeline.set_waypoint(task.p_enu_m, task.yaw_enu_rad)
                self._go(State.TAKEOFF, now, "offboard")

    def action_failed(self, action: Px4Action, error: str, now: float) -> None:
        st = self.lifecycle.state
        if action is Px4Action.ARM:
            reason = f"arming refused by PX4: {error}"
            if self.vehicle.statustexts:
                reason += f" ({self.vehicle.statustexts[-1]})"
            self.event("command_failed", reason, now)
            if st is State.ARMING:
                self._go(State.WAITING, now, reason)
        elif action is Px4Action.OFFBOARD_START:
            # PX4 refuses while its setpoint stream looks stale (e.g. right after the
            # companion was stalled): ask again after OFFBOARD_RETRY_S of more setpoints,
            # up to OFFBOARD_START_ATTEMPTS times within offboard_start_timeout_s
            if st is not State.STARTING:
                return  # aborted or killed meanwhile
            n = self._offboard_attempts
            waited = self.lifecycle.time_in_state(now) + OFFBOARD_RETRY_S
            if n >= OFFBOARD_START_ATTEMPTS or waited >= self.cfg.mission.offboard_start_timeout_s:
                self.abort(f"offboard start failed: {error} ({n} attempts)", now)
                return
            self.event("offboard", f"offboard start refused ({error}): asking again", now)
            self._offboard_retry_at = now + OFFBOARD_RETRY_S
        elif action is Px4Action.HOLD:
            self.event("command_failed", f"hold: {error}: landing now", now)
            self.px4_land("Hold refused", now)
        else:
            self.event("command_failed", f"{action.value}: {error}", now)
