"""The streaming states of a flight (pure): PRESTREAM, STARTING, TAKEOFF, FLYING,
SUSPENDED, LANDING, TOUCHDOWN.

Each owns what only it needs: the start's take-over and offboard attempts, the suspended
task to resume, the disarm retries after touchdown. The task and the planner's target are
set together through :meth:`Flight.fly <companion.service.director.context.Flight.fly>`.
"""

from __future__ import annotations

import math

import numpy as np

from companion import frames
from companion.planning.references import FigureEight
from companion.records import ModeRecord
from companion.service.director.context import Controlling, Flight, Px4Action, Streaming
from companion.service.director.exits import Px4Hold, Px4Land
from companion.service.lifecycle import State, Transition
from companion.service.mission import Task
from companion.types import VehicleState

PATH_LEAD_S = 1.0  # a path starts this long after its start point is reached (MPC horizon)
PATH_END_GRACE_S = 0.5
DISARM_RETRY_S = 0.5  # after touchdown, DISARM is asked again this often
OFFBOARD_START_ATTEMPTS = 3  # PX4 refused Offboard: ask again, at most this many times in all
OFFBOARD_RETRY_S = 0.5  # ... after this much more streaming


class Prestream(Streaming):
    """PRESTREAM: armed; idle setpoints for ``mission.prestream_s`` -- or, taking over a
    vehicle found armed (entered from EXTERNAL), the controller flies from where it is."""

    def __init__(self, f: Flight) -> None:
        super().__init__(f)
        self.takeover = False

    def take_over(self, est: VehicleState, now: float) -> None:
        """``hover`` on a vehicle found armed: stream from where it is, then offboard."""
        f = self.f
        yaw = frames.yaw_enu_from_R_enu_flu(est.R_enu_flu)
        f.pipeline.start_planner(est)
        f.ground_z_m = None
        f.set_task(Task("hover", now, est.p_enu_m.copy(), yaw, params={"takeover": True}))
        f.go(State.PRESTREAM, now, "hover command: taking over")

    def on_enter(self, tr: Transition) -> None:
        super().on_enter(tr)
        self.takeover = tr.old is State.EXTERNAL

    def flies(self) -> bool:
        return self.takeover

    def tick(self, now: float) -> None:
        m = self.f.cfg.mission
        if self.f.time_in_state(now) >= m.prestream_s:
            self.f.go(State.STARTING, now, f"{m.prestream_s} s of setpoints")


class Starting(Streaming):
    """STARTING: offboard start requested (again after a refusal, :data:`OFFBOARD_RETRY_S`
    later, up to :data:`OFFBOARD_START_ATTEMPTS` times); accepted -> TAKEOFF, or FLYING
    for a take-over."""

    def __init__(self, f: Flight, prestream: Prestream, hold: Px4Hold) -> None:
        super().__init__(f)
        self._prestream = prestream
        self._hold = hold
        self._attempts = 0
        self._retry_at: float | None = None

    def flies(self) -> bool:
        return self._prestream.takeover

    def on_enter(self, tr: Transition) -> None:
        super().on_enter(tr)
        self._attempts = 0
        self._ask()

    def _ask(self) -> None:
        self._retry_at = None
        self._attempts += 1
        self.f.act(Px4Action.OFFBOARD_START)

    def tick(self, now: float) -> None:
        if self.f.time_in_state(now) > self.f.cfg.mission.offboard_start_timeout_s:
            self._hold.abort("offboard did not start", now)
        elif self._retry_at is not None and now >= self._retry_at:
            self._ask()

    def on_action_done(self, action: Px4Action, now: float) -> None:
        if action is not Px4Action.OFFBOARD_START:
            return
        f = self.f
        if self._prestream.takeover:
            f.go(State.FLYING, now, "offboard: took over")
        else:
            task = f.task  # the take-off target becomes the planner's
            assert task.p_enu_m is not None
            f.pipeline.set_waypoint(task.p_enu_m, task.yaw_enu_rad)
            f.go(State.TAKEOFF, now, "offboard")

    def on_action_failed(self, action: Px4Action, error: str, now: float) -> None:
        # PX4 refuses while its setpoint stream looks stale (e.g. right after the
        # companion was stalled): ask again after OFFBOARD_RETRY_S of more setpoints,
        # up to OFFBOARD_START_ATTEMPTS times within offboard_start_timeout_s
        if action is not Px4Action.OFFBOARD_START:
            return
        n = self._attempts
        waited = self.f.time_in_state(now) + OFFBOARD_RETRY_S
        if n >= OFFBOARD_START_ATTEMPTS or waited >= self.f.cfg.mission.offboard_start_timeout_s:
            self._hold.abort(f"offboard start failed: {error} ({n} attempts)", now)
            return
        self.f.event("offboard", f"offboard start refused ({error}): asking again", now)
        self._retry_at = now + OFFBOARD_RETRY_S


class Takeoff(Controlling):
    """TAKEOFF: offboard; the planner climbs to the take-off height, then FLYING (a hover
    there, also when the height is not reached within ``mission.takeoff_timeout_s``)."""

    MAY_BE_ON_GROUND = True

    def tick(self, now: float) -> None:
        f = self.f
        est, task = f.last_estimate, f.task
        if est is None or task.p_enu_m is None:
            return
        if f.arrival.check(est, task.p_enu_m, now):
            f.set_task(Task("hover", now, task.p_enu_m.copy(), task.yaw_enu_rad))
            f.go(State.FLYING, now, "take-off height reached")
        elif f.time_in_state(now) > f.cfg.mission.takeoff_timeout_s:
            f.event("takeoff", "take-off height not reached in time: hovering", now)
            f.set_task(Task("hover", now, task.p_enu_m.copy(), task.yaw_enu_rad))
            f.go(State.FLYING, now, "take-off timeout")


class Flying(Controlling):
    """FLYING: a task runs (hover, goto, the path's approach, the path)."""

    def tick(self, now: float) -> None:
        f = self.f
        est, task = f.last_estimate, f.task
        if est is None:
            return
        if task.kind == "path_approach" and task.p_enu_m is not None and task.path is not None:
            if f.arrival.check(est, task.p_enu_m, now):
                old = task.path
                eight = FigureEight(
                    old.speed_m_s,
                    old.center_enu_m,
                    start_time_s=now + PATH_LEAD_S,
                    duration_s=old.duration_s,
                    yaw_enu_rad=old.yaw_enu_rad,
                )
                c = f.cfg.control
                analytic = (
                    eight
                    if c.controller == "geometric" and c.analytic_reference_for_geometric
                    else None
                )
                f.pipeline.set_path(eight, analytic=analytic)
                f.set_task(Task("path", now, None, eight.yaw_enu_rad, eight))
            elif now - task.t_start_s > f.cfg.mission.path_approach_timeout_s:
                f.event("path", "path start not reached in time: hovering", now)
                f.hover_here(now, est)
        elif task.kind == "path" and task.path is not None:
            p = task.path
            assert p.duration_s is not None
            if now > p.start_time_s + p.duration_s + PATH_END_GRACE_S:
                end = p.position(p.start_time_s + p.duration_s)
                f.fly(Task("hover", now, end, p.yaw_enu_rad))
                f.event("path", "path done: hovering at its end", now)


class Landing(Controlling):
    """LANDING: offboard; settle where the vehicle is, then descend
    (:class:`companion.service.mission.Landing`) to TOUCHDOWN."""

    MAY_BE_ON_GROUND = True

    def __init__(self, f: Flight, land: Px4Land) -> None:
        super().__init__(f)
        self._land = land

    def start(self, now: float, reason: str) -> None:
        """``land`` in offboard (PX4 Land when there is no estimate to land on)."""
        f = self.f
        est = f.last_estimate
        if est is None:
            self._land.land("no estimate to land on", now)
            return
        # where the plan has the vehicle now, not the estimate: a controller without
        # integral action flies a steady offset from its reference (the Lee controller's is
        # ~5 cm), and a landing hold at the estimate made the path-mode planner jump there
        # at full jerk (40 m/s^3), which tipped the actuators path over in some landings
        here = f.pipeline.reference(now).p_enu_m if f.pipeline.plan is not None else None
        start = est.p_enu_m if here is None else here
        f.landing.start()
        f.fly(Task("landing", now, np.array(start, dtype=float), f.task.yaw_enu_rad))
        f.go(State.LANDING, now, reason)

    def tick(self, now: float) -> None:
        f = self.f
        est, task = f.last_estimate, f.task
        if est is None:
            return
        assert task.p_enu_m is not None  # the landing task holds its start point
        ramp = f.landing.descent(
            est, task.p_enu_m, now, f.time_in_state(now), f.ground_z_m, task.yaw_enu_rad
        )
        if ramp is not None:
            f.pipeline.set_path(ramp)
            f.record(ModeRecord.event(now, "landing", "descent", "settled: descending"))
        step = f.stream.last_step
        ref = None if step is None else step.reference.p_enu_m
        if f.landing.touchdown(est, now, f.ground_z_m, f.vehicle.landed_state, ref):
            f.go(State.TOUCHDOWN, now, "touchdown")


class Suspended(Controlling):
    """SUSPENDED: mocap (or PX4's data) bad: the task is suspended and the vehicle holds
    its estimated position; resumes where it was (FLYING, TAKEOFF, or the landing)."""

    def __init__(self, f: Flight, landing: Landing) -> None:
        super().__init__(f)
        self._landing = landing
        self._task: Task | None = None  # the suspended task
        self._from: State | None = None  # the state it was flown in

    def suspend(self, now: float, reason: str, est: VehicleState) -> None:
        f = self.f
        self._task, self._from = f.task, f.lifecycle.state
        yaw = frames.yaw_enu_from_R_enu_flu(est.R_enu_flu)
        f.fly(Task("hover", now, est.p_enu_m.copy(), yaw, params={"suspended": True}))
        f.go(State.SUSPENDED, now, reason)

    def resume(self, now: float) -> None:
        f = self.f
        prev, frm = self._task, self._from
        self._task = self._from = None
        if frm is State.LANDING:
            self._landing.start(now, "mocap back: landing resumed")
            return
        target, yaw = f.task.p_enu_m, f.task.yaw_enu_rad
        if (
            prev is not None
            and prev.kind in ("goto", "hover", "takeoff")
            and prev.p_enu_m is not None
        ):
            target, yaw = prev.p_enu_m, prev.yaw_enu_rad
        if target is not None:
            kind = "hover" if prev is None or prev.kind == "path" else prev.kind
            f.fly(Task(kind, now, np.asarray(target), yaw))
        f.go(State.TAKEOFF if frm is State.TAKEOFF else State.FLYING, now, "mocap fresh again")


class Touchdown(Streaming):
    """TOUCHDOWN: on the ground; the thrust spools down from the last one (collective
    only), then DISARM (asked every :data:`DISARM_RETRY_S`); PX4 Land finishes when the
    disarm does not come within ``mission.disarm_timeout_s``."""

    def __init__(self, f: Flight, land: Px4Land) -> None:
        super().__init__(f)
        self._land = land
        self._last_disarm_try = -math.inf

    def on_enter(self, tr: Transition) -> None:
        super().on_enter(tr)
        self._last_disarm_try = -math.inf

    def control(self, now: float, est: VehicleState | None) -> None:
        f = self.f
        spool = f.cfg.mission.spool_down_s
        k = 0.0 if spool <= 0 else max(0.0, 1.0 - f.time_in_state(now) / spool)
        f.stream.collective(now, f.stream.last_thrust_N * k)

    def plan(self, now: float) -> None:
        """(No MPC step: the spool-down is collective only.)"""

    def tick(self, now: float) -> None:
        f, m = self.f, self.f.cfg.mission
        t_in = f.time_in_state(now)
        if t_in >= m.spool_down_s and now - self._last_disarm_try > DISARM_RETRY_S:
            self._last_disarm_try = now
            f.act(Px4Action.DISARM)
        if t_in > m.spool_down_s + m.disarm_timeout_s:
            self._land.land("not disarmed after touchdown: PX4 Land finishes", now)
