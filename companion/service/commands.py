"""The service's command decisions (pure): one command line in, a reply out.

A command from Zenoh (``<ns>/cmd``, grammar in :mod:`companion.io.commands`) is accepted
when the lifecycle's state accepts its verb (:func:`companion.service.lifecycle.accepts`)
and its own checks pass:

* ``takeoff``: the pre-arm checks (named in the refusal), ``max_takeoff_altitude_m``, the
  take-off point inside the fence;
* ``goto``: the target inside the fence (``safety.fence_goto``: refuse, or clamp to it);
* ``path``: ``path_max_speed_m_s``, ``path_max_duration_s``, the whole path inside the
  fence;
* ``hover`` on a vehicle found armed (EXTERNAL): a healthy estimate and PX4 telemetry;
* ``debug-*``: only when enabled in ``[debug]``.

Accepted commands are executed by the :class:`companion.service.flight.FlightDirector`;
the reply says why a command was refused, or notes what was changed (a clamped target).

Before any of that, a command over its source's rate (``[commands]``, fault row 28) is
refused on Zenoh's thread without reaching the loop (:func:`query_limiters`,
:meth:`CommandHandler.rate_limited_reply`): ``{"accepted": false, "reason": "rate limited:
..."}``, the command's text and the state, as every refusal.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from companion.io.grammar import Command, CommandError, CommandReply, parse_command
from companion.io.ratelimit import SourceLimiter, Verdict
from companion.planning.references import FigureEight
from companion.service.flight import FlightDirector
from companion.service.lifecycle import State, accepts
from companion.service.settings import CommandSettings
from companion.types import VehicleState

log = logging.getLogger("companion.service")

#: ``path`` without a speed or duration flies this (m/s, s)
DEFAULT_PATH_SPEED_M_S = 1.0
DEFAULT_PATH_DURATION_S = 24.0


def query_limiters(c: CommandSettings, now_s: float) -> tuple[SourceLimiter, SourceLimiter]:
    """The rate limiters of ``<ns>/cmd`` and ``<ns>/status`` (``[commands]``)."""
    return (
        SourceLimiter(c.rate_hz, c.burst, c.total_rate_hz, c.total_burst, c.max_sources, now_s),
        SourceLimiter(
            c.status_rate_hz,
            c.status_burst,
            c.status_total_rate_hz,
            c.status_total_burst,
            c.max_sources,
            now_s,
        ),
    )


@dataclass
class DebugRequests:
    """Test hooks set by ``debug-stall`` / ``debug-raise`` for the runtime's control task."""

    stall_s: float = 0.0  # block the control loop this long on its next tick
    raise_next: bool = False  # raise inside the next control tick


class CommandHandler:
    """Decides on and executes the commands of one service (module docstring)."""

    def __init__(self, director: FlightDirector) -> None:
        self.director = director
        self.cfg = director.cfg
        self.debug = DebugRequests()

    def handle(self, payload: bytes, now: float) -> CommandReply:
        """Answer one ``<ns>/cmd`` query payload (never raises)."""
        d = self.director
        d.counters["commands"] += 1
        st = d.state
        try:
            text = payload.decode("utf-8")
        except UnicodeDecodeError:
            return self._reject("", "command is not UTF-8 text", now)
        try:
            cmd = parse_command(text)
        except CommandError as exc:
            return self._reject(text.strip()[:200], str(exc), now)
        ok, why = self._allowed(cmd, st, now)
        if not ok:
            return self._reject(cmd.text, why, now)
        try:
            accepted, reason = self._execute(cmd, now)
        except Exception as exc:  # a bug must not kill the query path
            log.exception("command %s", cmd.text)
            accepted, reason = False, f"internal error: {type(exc).__name__}: {exc}"
        if not accepted:
            return self._reject(cmd.text, reason, now)
        d.log_mode("command", st.value, cmd.text, reason or "accepted", now)
        d.event("command", f"{cmd.text}: accepted{(' (' + reason + ')') if reason else ''}", now)
        return CommandReply(True, reason, cmd.text, d.state.value)

    def rate_limited_reply(self, text: str, verdict: Verdict) -> str:
        """The reply to a command over its rate limit. Runs on Zenoh's thread: it reads the
        state (one attribute) and touches nothing else of the service."""
        c = self.cfg.commands
        if verdict.limit == "total":
            why = f"rate limited: more than {c.total_rate_hz:g} commands/s from all sources"
        else:
            why = (
                f"rate limited: more than {c.rate_hz:g} commands/s (burst {c.burst}) "
                "from this source"
            )
        why += " (try again later)"
        return CommandReply(False, why, text, self.director.state.value).to_json()

    def _allowed(self, cmd: Command, st: State, now: float) -> tuple[bool, str]:
        ok, why = accepts(cmd.verb, st)
        dbg = self.cfg.debug
        for verb, enabled, key in (
            ("debug-stall", dbg.enable_stall_command, "enable_stall_command"),
            ("debug-raise", dbg.enable_raise_command, "enable_raise_command"),
            ("debug-planner", dbg.enable_planner_fault_command, "enable_planner_fault_command"),
        ):
            if cmd.verb == verb and not enabled:
                return False, f"debug commands are disabled (debug.{key} = false)"
        if not ok and cmd.verb == "takeoff" and st in (State.WAITING, State.READY):
            fails = self.director.prearm(now)
            if fails:  # say what the service is waiting for
                why = "pre-arm: " + "; ".join(fails)
        return ok, why

    def _reject(self, text: str, reason: str, now: float) -> CommandReply:
        d = self.director
        d.counters["commands_rejected"] += 1
        d.log_mode("command", d.state.value, text, f"rejected: {reason}", now)
        d.event("command", f"{text!r} rejected: {reason}", now)
        return CommandReply(False, reason, text, d.state.value)

    def _execute(self, cmd: Command, now: float) -> tuple[bool, str]:
        d = self.director
        v = cmd.verb
        st = d.state
        if v == "kill":
            d.kill(now)
            return True, "motors stopping"
        if v == "abort":
            if st is State.PX4_LAND:
                return True, "already landing"
            if st is State.ARMING:
                d.px4_land("abort while arming", now)
                return True, "landing (disarms on the ground)"
            d.abort("abort command", now)
            return True, f"PX4 Hold, Land in {self.cfg.safety.hold_before_land_s:g} s"
        if v == "land":
            if st in (State.PX4_HOLD, State.VEHICLE_FAILSAFE, State.EXTERNAL):
                d.px4_land("land command", now)
                return True, "PX4 Land"
            d.start_landing(now, "land command")
            return True, ""
        if v == "debug-stall":
            assert cmd.duration_s is not None
            self.debug.stall_s = cmd.duration_s
            return True, f"control loop will stall {cmd.duration_s:g} s"
        if v == "debug-raise":
            self.debug.raise_next = True
            return True, "control task will raise"
        if v == "debug-planner":
            n, kind = int(cmd.extra["count"]), cmd.extra["kind"]
            d.pipeline.planner.fail_next_solves(n, kind)
            d.event("debug", f"next {n} planner solves fail ({kind})", now)
            return True, f"next {n} planner solves fail ({kind})"
        if v == "takeoff":
            return self._takeoff(cmd, now)
        est = d.last_estimate
        if est is None:
            return False, "no state estimate"
        if v == "hover":
            if st is State.EXTERNAL:
                return self._take_over(now, est)
            if st is State.SUSPENDED:
                return True, "holding already (mocap stale)"
            d.hover(est, now)
            return True, ""
        if v == "goto":
            return self._goto(cmd, now)
        if v == "path":
            return self._path(cmd, now)
        return False, f"unhandled command {v}"

    def _takeoff(self, cmd: Command, now: float) -> tuple[bool, str]:
        d = self.director
        m = self.cfg.mission
        fails = d.prearm(now)
        if fails:
            return False, "pre-arm: " + "; ".join(fails)
        est = d.inputs.estimate(now)
        assert est is not None  # the pre-arm checks need one
        alt = cmd.altitude_m if cmd.altitude_m is not None else m.takeoff_altitude_m
        if alt > m.max_takeoff_altitude_m:
            return (
                False,
                f"altitude {alt:g} m above mission.max_takeoff_altitude_m = "
                f"{m.max_takeoff_altitude_m:g} m",
            )
        target = est.p_enu_m + np.array([0.0, 0.0, alt])
        if not d.fence.contains(target):
            return False, f"take-off point {np.round(target, 2).tolist()} is outside the fence"
        d.takeoff(target, alt, est, now)
        return True, ""

    def _take_over(self, now: float, est: VehicleState) -> tuple[bool, str]:
        d = self.director
        if d.inputs.health(now).ok is False or d.vehicle.attitude is None:
            return False, "cannot take over: estimator or PX4 telemetry not healthy"
        d.take_over(est, now)
        return True, "taking over: streaming, then offboard"

    def _goto(self, cmd: Command, now: float) -> tuple[bool, str]:
        d = self.director
        assert cmd.p_enu_m is not None
        target = np.array(cmd.p_enu_m, dtype=float)
        note = ""
        if not d.fence.contains(target):
            if self.cfg.safety.fence_goto == "refuse":
                return False, (
                    f"({', '.join(f'{x:g}' for x in target)}) is outside the fence "
                    f"{d.fence.min_enu_m.tolist()} .. {d.fence.max_enu_m.tolist()}"
                )
            target = d.fence.clamp(target)
            note = f"clamped to the fence: {np.round(target, 3).tolist()}"
        d.goto(target, cmd.yaw_enu_rad, now)
        return True, note

    def _path(self, cmd: Command, now: float) -> tuple[bool, str]:
        d = self.director
        m = self.cfg.mission
        speed = cmd.speed_m_s if cmd.speed_m_s is not None else DEFAULT_PATH_SPEED_M_S
        duration = cmd.duration_s if cmd.duration_s is not None else DEFAULT_PATH_DURATION_S
        if speed > m.path_max_speed_m_s:
            return (
                False,
                f"speed {speed:g} m/s above mission.path_max_speed_m_s = {m.path_max_speed_m_s:g}",
            )
        if duration > m.path_max_duration_s:
            return False, f"duration {duration:g} s above mission.path_max_duration_s"
        center = (
            np.array(cmd.center_enu_m) if cmd.center_enu_m is not None else m.figure8_center_enu_m
        )
        yaw = cmd.yaw_enu_rad if cmd.yaw_enu_rad is not None else m.figure8_yaw_enu_rad
        eight = FigureEight(speed, center, start_time_s=0.0, duration_s=duration, yaw_enu_rad=yaw)
        ts = np.arange(0.0, min(duration, eight.period_s) + 0.05, 0.05)
        if not d.fence.all_inside(eight.positions(ts)):
            return False, "the path leaves the fence"
        d.fly_path(eight, {"speed_m_s": speed, "duration_s": duration}, now)
        return True, f"flying to the path start {np.round(eight.position(0.0), 3).tolist()}"
