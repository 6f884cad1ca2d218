"""What the flight director's states share (pure): the service's objects, the task, and the
base behaviours of a state.

* :class:`Px4Action` -- what the director asks PX4 for (the runtime runs it and reports
  back); :class:`Effectors` -- what a state switches on entry and exit in the runtime (the
  setpoint watchdog, the PX4 link's frozen-sample check, the service's status line);
* :class:`Flight` -- the context every state reads and writes: the pipeline, the inputs,
  the setpoint stream, the lifecycle, the task and the planner target set together
  (:meth:`Flight.fly`), the pre-arm checks;
* :class:`Behaviour` -- one lifecycle state (:mod:`companion.service.lifecycle`): its
  ``on_enter`` / ``on_exit`` effects, its mission ``tick``, its ``control`` tick and its
  answers to PX4's replies; :class:`Streaming` and :class:`Controlling` add the effects
  of the states in :data:`~companion.service.lifecycle.STREAMING` and
  :data:`~companion.service.lifecycle.CONTROLLING`.

The states themselves: :mod:`companion.service.director.ground`,
:mod:`companion.service.director.flying`, :mod:`companion.service.director.exits`; the
facade the runtime calls: :class:`companion.service.flight.FlightDirector`.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from typing import Protocol

from companion import frames
from companion.io.px4 import Setpoint
from companion.pipeline import ControlPipeline
from companion.records import LogRecord, ModeRecord
from companion.service.config import ServiceConfig
from companion.service.events import EventLog
from companion.service.inputs import Inputs, VehicleView
from companion.service.lifecycle import CONTROLLING, STREAMING, Lifecycle, State, Transition
from companion.service.mission import Arrival, Landing, Task
from companion.service.overload import OverloadDetector, OverloadLevel
from companion.service.safety import Fence, prearm_failures
from companion.service.stream import SetpointStream, SlowLinkSwitch
from companion.types import VehicleState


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


class Effectors(Protocol):
    """What the states switch in the runtime on entry and exit."""

    def arm_watchdog(self) -> None:
        """Setpoints start streaming: the setpoint watchdog watches (and re-opens its gate)."""

    def disarm_watchdog(self) -> None:
        """Streaming ended normally: the setpoint watchdog stops watching."""

    def expect_motion(self, flying: bool) -> None:
        """The vehicle flies: a PX4 sample repeating its stream's last values is frozen."""

    def state_entered(self, tr: Transition) -> None:
        """Every transition, after the states' effects (the log line, systemd's status)."""


class NoEffectors:
    """:class:`Effectors` of a director without a runtime (a unit test's)."""

    def arm_watchdog(self) -> None:
        pass

    def disarm_watchdog(self) -> None:
        pass

    def expect_motion(self, flying: bool) -> None:
        pass

    def state_entered(self, tr: Transition) -> None:
        pass


class ImuSwitch:
    """Attitude setpoints while PX4's IMU stream is bad (fault row 26): on once it was bad
    for the estimator's ``imu_timeout_s`` (it runs on mocap alone then), off once it was
    good again for ``safety.px4_data_resume_after_s``. On both paths: the rates path's rate
    setpoints would be flown by PX4 on the IMU it has (fine) but are computed from an
    attitude the estimator no longer propagates; the actuator path's own attitude loop runs
    on the IMU's rates and is blind without them, so PX4, which closes attitude on its own
    sensors, takes the attitude loop over. (The service's attitude from mocap alone lags too
    much to close it through the link: a hover on it oscillated to 18 deg within 2 s.)
    On PX4's Zenoh bridge the attitude setpoints are ``vehicle_attitude_setpoint``."""

    def __init__(self, cfg: ServiceConfig) -> None:
        self.cfg = cfg
        self.degraded = False
        self._good_since: float | None = None

    def update(self, imu_bad_s: float, now: float) -> str:
        """One supervisor tick; returns the event text when the switch flips ("" else)."""
        if imu_bad_s > 0.0:
            self._good_since = None
            if not self.degraded and imu_bad_s >= self.cfg.estimator.imu_timeout_s:
                self.degraded = True
                return "PX4 IMU data rejected: attitude setpoints (PX4 closes attitude)"
            return ""
        if not self.degraded:
            return ""
        if self._good_since is None:
            self._good_since = now
        elif now - self._good_since >= self.cfg.safety.px4_data_resume_after_s:
            self.degraded = False
            self._good_since = None
            kind = "rate" if self.cfg.control.command_path == "rates" else "actuator"
            return f"PX4 IMU data good again: {kind} setpoints"
        return ""


class Flight:
    """What the states share (see the module docstring)."""

    def __init__(
        self,
        cfg: ServiceConfig,
        pipeline: ControlPipeline,
        inputs: Inputs,
        *,
        events: EventLog,
        act: Callable[[Px4Action], None],
        send: Callable[[Setpoint], bool],
        log: Callable[[LogRecord], None],
        effectors: Effectors,
        on_change: Callable[[Transition], None],
    ) -> None:
        self.cfg = cfg
        self.pipeline = pipeline
        self.inputs = inputs
        self.vehicle: VehicleView = inputs.vehicle
        self.events = events
        self.act = act
        self.log = log
        self.effectors = effectors
        s = cfg.safety
        self.fence = Fence(s.fence_min_enu_m.copy(), s.fence_max_enu_m.copy())
        self.lifecycle = Lifecycle(on_change=on_change)
        self.counters = {
            "commands": 0,
            "commands_rejected": 0,
            "setpoints_gated": 0,
            "setpoints_nonfinite": 0,
            "vehicle_failsafes": 0,
            "offboard_starts": 0,
            "slow_link_switches": 0,
        }
        self.stream = SetpointStream(cfg, pipeline, send, self.record, self.counters)
        #: rates path degraded to attitude setpoints (a slow link, fault row 12)
        self.slow_link = SlowLinkSwitch(
            cfg.control.slow_link_rtt_s if cfg.control.command_path == "rates" else 0.0
        )
        self.imu = ImuSwitch(cfg)
        #: the control loop's timing -> shed load, then hand over (companion.service.overload)
        self.overload = OverloadDetector(
            cfg.overload, 1.0 / cfg.control.control_rate_hz, telemetry_hz=cfg.telemetry.rate_hz
        )
        self.last_estimate: VehicleState | None = None
        # the flight
        self.task = Task("idle", 0.0)
        self.arrival = Arrival(cfg.mission)
        self.landing = Landing(cfg.mission)
        self.ground_z_m: float | None = None  # take-off height; None after a take-over
        #: big estimator jumps this flight (counts towards max_estimator_resets_in_flight)
        self.resets_in_flight = 0

    def event(self, kind: str, text: str, now: float) -> None:
        self.events.add(kind, text, now)

    def record(self, rec: LogRecord) -> None:
        """One typed record into the flight log (:mod:`companion.records`)."""
        self.log(rec)

    def log_mode(self, kind: str, old: str, new: str, reason: str, now: float) -> None:
        self.record(ModeRecord(t_s=now, kind=kind, old=old, new=new, reason=reason))

    def go(self, new: State, now: float, reason: str) -> None:
        self.lifecycle.go(new, now, reason)

    def time_in_state(self, now: float) -> float:
        return self.lifecycle.time_in_state(now)

    def set_task(self, task: Task) -> None:
        self.task = task
        self.arrival.reset()
        self.record(task.log_record())

    def fly(self, task: Task) -> None:
        """Make ``task`` the task and the planner's target at once (a point to hold)."""
        assert task.p_enu_m is not None
        self.pipeline.set_waypoint(task.p_enu_m, task.yaw_enu_rad)
        self.set_task(task)

    def hover_here(self, now: float, est: VehicleState) -> None:
        yaw = (
            frames.yaw_enu_from_R_enu_flu(est.R_enu_flu)
            if self.task.p_enu_m is None
            else self.task.yaw_enu_rad
        )
        self.fly(Task("hover", now, est.p_enu_m.copy(), yaw))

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
        ov = self.overload
        if ov.s.enabled and ov.level is not OverloadLevel.NORMAL:
            fails.append(
                f"control loop overloaded (late {100.0 * ov.late_fraction:.0f} % of the time, "
                f"{ov.level.value}): this computer cannot fly the vehicle now"
            )
        if not self.vehicle.connected:
            fails.insert(0, "no autopilot link")
        elif self.vehicle.px4_refusal:
            fails.append(self.vehicle.px4_refusal)
        return fails


class Behaviour:
    """One lifecycle state; the defaults do nothing (a state overrides what it does)."""

    def __init__(self, f: Flight) -> None:
        self.f = f

    def on_enter(self, tr: Transition) -> None:
        """Entered (the lifecycle changed to this state)."""

    def on_exit(self, tr: Transition) -> None:
        """Left (before the next state's ``on_enter``)."""

    def tick(self, now: float) -> None:
        """The mission tick (50 Hz): this state's progress."""

    def control(self, now: float, est: VehicleState | None) -> None:
        """The control tick (100 Hz) in this state: nothing is sent outside streaming."""

    def plan(self, now: float) -> None:
        """The planner tick (50 Hz) in this state: no MPC step outside streaming."""

    def on_action_done(self, action: Px4Action, now: float) -> None:
        """PX4 did ``action`` while in this state."""

    def on_action_failed(self, action: Px4Action, error: str, now: float) -> None:
        """PX4 refused ``action`` (or it failed) while in this state; ``error`` is PX4's
        answer (for ARM: the director's refusal text, with PX4's last status text)."""

    def on_flight_mode(self, mode: str, now: float) -> None:
        """PX4 reported a new flight mode while in this state."""


class Streaming(Behaviour):
    """A state in :data:`STREAMING`: setpoints go out each control tick, the setpoint
    watchdog watches them, and leaving streaming ends the task."""

    #: the controller may be on the ground here (the climb's start, the landing's end): the
    #: stream then keeps the thrust off its in-flight minimum near the ground
    MAY_BE_ON_GROUND = False

    def flies(self) -> bool:
        """The controller flies (not idle setpoints)."""
        return False

    def on_enter(self, tr: Transition) -> None:
        if tr.old not in STREAMING:
            self.f.effectors.arm_watchdog()

    def on_exit(self, tr: Transition) -> None:
        if tr.new not in STREAMING:
            self.f.set_task(Task("idle", tr.t_s))
            self.f.effectors.disarm_watchdog()

    def control(self, now: float, est: VehicleState | None) -> None:
        """The pipeline's command while the controller flies on its plan; else idle (zero
        rates, zero thrust, motors at idle)."""
        f = self.f
        flying = self.flies()
        if flying and est is not None and f.pipeline.plan is not None:
            f.stream.fly(
                now,
                est,
                # only take-off and landing may be on the ground: ask only there
                on_ground=self.MAY_BE_ON_GROUND and f.landing.near_ground(est, f.ground_z_m),
                slow_link=f.slow_link.slow,
                attitude_setpoints=f.imu.degraded,
                estimate_at=f.inputs.estimate,
            )
        else:
            f.stream.collective(now, 0.0, in_flight=flying)

    def plan(self, now: float) -> None:
        """One MPC step while the controller flies on its plan."""
        if self.f.pipeline.plan is not None:
            self.f.pipeline.plan_step(now)


class Controlling(Streaming):
    """A state in :data:`CONTROLLING`: the controller flies, the vehicle moves."""

    def flies(self) -> bool:
        return True

    def on_enter(self, tr: Transition) -> None:
        super().on_enter(tr)
        if tr.old not in CONTROLLING:
            self.f.effectors.expect_motion(True)

    def on_exit(self, tr: Transition) -> None:
        super().on_exit(tr)
        if tr.new not in CONTROLLING:
            self.f.effectors.expect_motion(False)
