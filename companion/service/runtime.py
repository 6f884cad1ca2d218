"""The companion service: one asyncio process beside PX4 (``companion run``).

Architecture (one event loop, a few threads that never run service logic)::

    Zenoh thread --(call_soon_threadsafe)--> mocap ingest --> estimator, PX4 (mocap forward)
    MAVSDK thread --(batched handoff)------> IMU          --> estimator
    MAVSDK thread --(slot)-----------------> PX4 attitude --> safety, pre-arm checks
    Zenoh thread --(call_soon_threadsafe)--> commands, status (answered on the loop)

    supervised tasks on the loop:
      control   100 Hz  estimate -> controller -> guard -> MAVSDK setpoint, kicks the
                        setpoint watchdog, pings systemd (WATCHDOG=1)
      planner    50 Hz  MPC step (half a control period out of phase with control)
      safety     50 Hz  SafetySupervisor: suspend / resume / land / abort
      mission    50 Hz  the lifecycle: waiting -> ready -> arming -> ... -> disarmed
      telemetry  20 Hz  <ns>/telemetry JSON
      link        5 Hz  PX4 link upkeep (message rates after a reboot)
      flightlog   1 Hz  watches the MCAP writer thread
      mocap             the Zenoh subscriber's lifetime
    threads: setpoint watchdog (commands Hold through MAVSDK's blocking API when the
             control loop is silent), flight-log writer, MAVSDK's and Zenoh's own

A task that raises is logged, the vehicle is put in a safe state (PX4 Hold, then Land,
when it was flying; disarm on the ground) and the task is restarted after one second.
Commands that wait for PX4 (arm, offboard start, hold, land, disarm, kill) run as
short-lived "action" tasks, so no loop iteration ever waits for the vehicle.

Status (``<ns>/status`` reply, JSON): ``state``, ``state_age_s``, ``task``, ``px4``
(connected, armed, mode, landed, attitude/IMU ages), ``safety`` (level, flags, last
decision, watchdog trips), ``estimator`` (mode, health, stats), ``mocap`` (ingest stats),
``timing`` (control, planner: see :class:`companion.service.timing.LoopTimer`),
``counters`` (setpoints sent, mocap forwarded, commands), ``prearm`` (the failing pre-arm
checks while on the ground, ``[]`` when ready), ``events`` (the last 20, newest
last: ``{"t_s", "kind", "text"}``), ``config`` (controller, command path, rates, log file).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
import sys
import time
from collections import deque
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from companion import frames
from companion.estimation.estimator import EstimatorHealth
from companion.flightlog import FlightLogWriter, log_path
from companion.io.commands import (
    Command,
    CommandError,
    CommandReply,
    QueryServer,
    cmd_key,
    parse_command,
    status_key,
)
from companion.io.jsonfmt import dumps
from companion.io.mocap import MocapIngest
from companion.io.px4 import Px4Boundary, Setpoint
from companion.io.telemetry import TelemetryPublisher
from companion.io.vehicle import CommandFailed, VehicleLink, route_mavsdk_logs
from companion.io.zenoh_session import peer_config
from companion.pipeline import ControlPipeline, ControlStep
from companion.planning.references import FigureEight
from companion.service.config import ServiceConfig
from companion.service.lifecycle import (
    CONTROLLING,
    STREAMING,
    Lifecycle,
    State,
    Transition,
    accepts,
)
from companion.service.mission import LandingRamp, Task, arrived
from companion.service.safety import (
    Decision,
    Fence,
    FrozenMocapDetector,
    OutputGuard,
    Persist,
    SafetySupervisor,
    SupervisorInputs,
    prearm_failures,
)
from companion.service.timing import LoopTimer, Trigger, run_periodic, run_triggered
from companion.service.watchdog import SetpointWatchdog, SystemdNotifier
from companion.types import (
    AttitudeThrustCommand,
    ControlCommand,
    ImuSample,
    MocapSample,
    VehicleState,
)

log = logging.getLogger("companion.service")

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_NO_AUTOPILOT = 3

SUPERVISOR_RATE_HZ = 50.0
MISSION_RATE_HZ = 50.0
PATH_LEAD_S = 1.0  # a path starts this long after its start point is reached (MPC horizon)
PATH_END_GRACE_S = 0.5
TASK_RESTART_DELAY_S = 1.0
SWITCH_INTERVAL_S = 0.001
#: an estimator reset that moves the estimate further than this re-anchors the plan (and
#: counts towards safety.max_estimator_resets_in_flight); small ones are only logged
ESTIMATOR_JUMP_REPLAN_M = 0.25
READY_HYSTERESIS_S = 0.5  # READY -> WAITING only when a pre-arm check fails this long
LANDING_SETTLE_MAX_S = 3.0  # `land`: hover at most this long for the vehicle to slow down
TOUCHDOWN_DEBOUNCE_S = 0.2  # near the ground and slow this long: touchdown
OFFBOARD_START_ATTEMPTS = 3  # PX4 refused Offboard: ask again, at most this many times in all
OFFBOARD_RETRY_S = 0.5  # ... after this much more streaming


def zenoh_config(cfg: ServiceConfig) -> zenoh.Config:
    """The service's Zenoh session config: peer mode, the configured endpoints (on top of
    ``[zenoh] config_file`` when one is given)."""
    z = cfg.zenoh
    if z.config_file is None:
        return peer_config(listen=z.listen, connect=z.connect)
    conf = zenoh.Config.from_file(str(z.config_file))
    import json

    if z.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(z.listen)))
    if z.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(z.connect)))
    return conf


class Service:
    """The companion service (see the module docstring). ``await Service(cfg).run()``."""

    def __init__(self, cfg: ServiceConfig) -> None:
        self.cfg = cfg
        c, s = cfg.control, cfg.safety
        self.pipeline = ControlPipeline(
            cfg.vehicle,
            cfg.gains,
            cfg.planner,
            cfg.estimator,
            controller=c.controller,
            path=c.command_path,
        )
        self.fence = Fence(s.fence_min_enu_m.copy(), s.fence_max_enu_m.copy())
        self.supervisor = SafetySupervisor(s, self.fence)
        self.guard = OutputGuard(s)
        self.boundary = Px4Boundary(cfg.vehicle)
        self.frozen = FrozenMocapDetector(s)
        self.lifecycle = Lifecycle(on_change=self._on_transition)
        self.link = VehicleLink(
            cfg.mavlink.url,
            imu_rate_hz=cfg.mavlink.imu_rate_hz,
            attitude_rate_hz=cfg.mavlink.attitude_rate_hz,
            command_timeout_s=cfg.mavlink.command_timeout_s,
            mocap_forward=cfg.mavlink.mocap_forward,
        )
        self.watchdog = SetpointWatchdog(
            s.setpoint_watchdog_s,
            self.link.hold_blocking,
            stall_grace_s=s.setpoint_watchdog_stall_grace_s,
        )
        self.notifier = SystemdNotifier(cfg.systemd_notify)
        self.control_timer = LoopTimer(1.0 / c.control_rate_hz)
        self.control_trigger = Trigger()  # [control] trigger = "mocap": fired per sample
        self.slow_link = False  # rates path degraded to attitude setpoints (slow MAVLink)
        self.link_delay_s = math.nan
        self.planner_timer = LoopTimer(1.0 / c.planner_rate_hz)
        self.flightlog: FlightLogWriter | None = None
        self.log_file: Path | None = None
        self.session: Any = None
        self.ingest: MocapIngest | None = None
        self.telemetry: TelemetryPublisher | None = None
        self._servers: list[QueryServer] = []
        self._stop = asyncio.Event()
        self._tasks: dict[str, asyncio.Task[None]] = {}
        self._actions: set[asyncio.Task[None]] = set()
        self.task_restarts: dict[str, int] = {}
        # flight state
        self.task = Task("idle", 0.0)
        self._suspended_task: Task | None = None
        self._suspended_from: State | None = None
        self.ground_z_m: float | None = None
        self._takeover = False
        self._land_after_hold = True
        self._planner_started = False
        self._touchdown_thrust_N = 0.0  # the controller's last thrust: spool-down from it
        self._offboard_requested = False
        self._last_disarm_try = -math.inf
        self._descent_stalled_since: float | None = None
        self._ready_failing_since: float | None = None
        self._mocap_stats_cache: tuple[float, Any] | None = None
        self.imu_rate_hz = math.nan  # PX4 IMU samples received per second (last 2 s)
        self.last_mocap: MocapSample | None = None
        self.last_command: ControlStep | None = None
        self.last_setpoint: Setpoint | None = None
        self.last_estimate: VehicleState | None = None
        self.decision = Decision("ok")
        self._last_level = "ok"
        self.events: deque[dict[str, Any]] = deque(maxlen=200)
        self.counters = {
            "commands": 0,
            "commands_rejected": 0,
            "setpoints_gated": 0,
            "setpoints_nonfinite": 0,
            "mocap_frozen_dropped": 0,
            "mocap_forwarded": 0,
            "vehicle_failsafes": 0,
            "offboard_starts": 0,
            "slow_link_switches": 0,
        }
        self._estimator_resets = 0
        self._resets_in_flight = 0
        self._landing_ramp: LandingRamp | None = None
        self._settled_since: float | None = None
        self._touchdown_since: float | None = None
        # debug hooks
        self._stall_s = 0.0
        self._raise_next = False

    # =========================================================================================
    # running
    # =========================================================================================

    def request_stop(self) -> None:
        self._stop.set()

    async def run(self) -> int:
        """Run until SIGINT/SIGTERM (or :meth:`request_stop`); returns the exit code."""
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self.request_stop)
        route_mavsdk_logs()
        # GIL hand-over latency: every MAVSDK and Zenoh call releases the GIL, and getting it
        # back from a busy thread (MAVSDK's callbacks, the flight-log writer) waits up to the
        # switch interval (5 ms by default); 1 ms bounds that wait on the control path.
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self.session = zenoh.open(zenoh_config(self.cfg))
        try:
            return await self._run()
        finally:
            await self._shutdown()

    async def _run(self) -> int:
        cfg = self.cfg
        ns = cfg.namespace
        if cfg.log.dir is not None:
            self.log_file = log_path(cfg.log.dir, ns)
            self.flightlog = FlightLogWriter(
                self.log_file,
                flush_interval_s=cfg.log.flush_interval_s,
                metadata={
                    "namespace": ns,
                    "controller": cfg.control.controller,
                    "command_path": cfg.control.command_path,
                    "vehicle": cfg.vehicle.name,
                    "config": cfg.source,
                    "start_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                },
            )
            self.flightlog.start()
            self._log("/session", time.monotonic(), dict(self.flightlog.metadata))
        self.ingest = MocapIngest(self.session, cfg.mocap, on_sample=self._on_mocap)
        self.telemetry = TelemetryPublisher(self.session, ns)
        self.telemetry.start()
        for key, handler in (
            (cmd_key(ns), self._on_command_query),
            (status_key(ns), self._on_status_query),
        ):
            srv = QueryServer(self.session, key, handler)
            srv.start()
            self._servers.append(srv)
        self.watchdog.start()
        self.link.on_imu = self._on_imu
        self.link.on_change = self._on_link_change
        self._event("start", f"namespace {ns}, {cfg.control.controller}/{cfg.control.command_path}")
        # the mocap ingest and telemetry run while we wait for the autopilot
        self._spawn("mocap", self.ingest.run)
        self._spawn("telemetry", self._telemetry_loop)
        self._spawn("flightlog", self._flightlog_loop)
        connect = asyncio.ensure_future(self.link.connect(cfg.mavlink.connect_timeout_s))
        stop_wait = asyncio.ensure_future(self._stop.wait())
        done, _ = await asyncio.wait({connect, stop_wait}, return_when=asyncio.FIRST_COMPLETED)
        if stop_wait in done:
            connect.cancel()
            return EXIT_OK
        stop_wait.cancel()
        if not connect.result():
            self._event(
                "error",
                f"no autopilot on {cfg.mavlink.url} within {cfg.mavlink.connect_timeout_s} s",
            )
            return EXIT_NO_AUTOPILOT
        # a restarted service must not take over a flying vehicle: know `armed` first
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.link.armed_known.wait(), 2.0)
        now = time.monotonic()
        if self.link.armed:
            self.lifecycle.go(State.EXTERNAL, now, "vehicle already armed at connection")
        else:
            self.lifecycle.go(State.WAITING, now, "autopilot connected")
        c = cfg.control
        if c.trigger == "mocap":
            self._spawn(
                "control",
                lambda: run_triggered(
                    1.0 / c.control_rate_hz,
                    self._control_tick,
                    self.control_timer,
                    self.control_trigger,
                    min_spacing_s=0.5 / c.control_rate_hz,
                ),
            )
        else:
            self._spawn(
                "control",
                lambda: run_periodic(
                    1.0 / c.control_rate_hz, self._control_tick, self.control_timer
                ),
            )
        self._spawn(
            "planner",
            lambda: run_periodic(
                1.0 / c.planner_rate_hz,
                self._planner_tick,
                self.planner_timer,
                phase_s=0.5 / c.control_rate_hz,
            ),
        )
        self._spawn(
            "safety",
            lambda: run_periodic(
                1.0 / SUPERVISOR_RATE_HZ,
                self._safety_tick,
                LoopTimer(1.0 / SUPERVISOR_RATE_HZ),
                phase_s=0.25 / c.control_rate_hz,
            ),
        )
        self._spawn(
            "mission",
            lambda: run_periodic(
                1.0 / MISSION_RATE_HZ,
                self._mission_tick,
                LoopTimer(1.0 / MISSION_RATE_HZ),
                phase_s=0.75 / c.control_rate_hz,
            ),
        )
        self._spawn("link", self._link_loop)
        self._spawn("link_delay", self._link_delay_loop)
        self.notifier.ready(f"connected, {self.lifecycle.state.value}")
        await self._stop.wait()
        return EXIT_OK

    async def _shutdown(self) -> None:
        self.notifier.stopping()
        now = time.monotonic()
        st = self.lifecycle.state
        if st in STREAMING and self.link.connected:
            # stopped (SIGTERM) while flying: PX4 Hold (stops MAVSDK's re-sending), then Land
            self._event("shutdown", f"stopped in {st.value}: PX4 Hold, then Land")
            with contextlib.suppress(Exception):
                self.lifecycle.go(State.PX4_HOLD, now, "service stopping")
            with contextlib.suppress(Exception):
                await self.link.offboard_stop()
            with contextlib.suppress(Exception):
                await self.link.land()
        for t in list(self._tasks.values()) + list(self._actions):
            t.cancel()
        for t in list(self._tasks.values()) + list(self._actions):
            with contextlib.suppress(BaseException):
                await t
        self.watchdog.stop()
        self.link.close()
        if self.ingest is not None:
            with contextlib.suppress(Exception):
                await self.ingest.close()
        for srv in self._servers:
            srv.close()
        if self.telemetry is not None:
            self.telemetry.close()
        if self.flightlog is not None:
            self._log_mode("event", "", "stopped", "service stopped")
            with contextlib.suppress(Exception):
                self.flightlog.close()
        self.notifier.close()
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
            self.session = None

    # --- supervision -------------------------------------------------------------------------

    def _spawn(self, name: str, fn: Callable[[], Awaitable[None]]) -> None:
        self._tasks[name] = asyncio.ensure_future(self._supervised(name, fn))

    async def _supervised(self, name: str, fn: Callable[[], Awaitable[None]]) -> None:
        while not self._stop.is_set():
            try:
                await fn()
                return
            except asyncio.CancelledError:
                raise
            except Exception as exc:
                log.exception("task %s died", name)
                self.task_restarts[name] = self.task_restarts.get(name, 0) + 1
                self._event("task_failed", f"{name}: {type(exc).__name__}: {exc}")
                self._failsafe(f"task {name} died: {type(exc).__name__}: {exc}")
                await asyncio.sleep(TASK_RESTART_DELAY_S)

    def _do_action(self, name: str, coro: Awaitable[None]) -> None:
        """Run a command to PX4 as its own short task; failures are logged as events."""

        async def wrapped() -> None:
            try:
                await coro
            except CommandFailed as exc:
                self._event("command_failed", f"{name}: {exc}")
            except asyncio.CancelledError:
                raise
            except Exception as exc:
                log.exception("action %s", name)
                self._event("command_failed", f"{name}: {type(exc).__name__}: {exc}")

        t = asyncio.ensure_future(wrapped())
        self._actions.add(t)
        t.add_done_callback(self._actions.discard)

    # --- events and the flight log -------------------------------------------------------------

    def _log(self, topic: str, t_s: float, payload: dict[str, Any]) -> None:
        if self.flightlog is not None:
            self.flightlog.write(topic, t_s, payload)

    def _log_mode(self, kind: str, old: str, new: str, reason: str) -> None:
        self._log(
            "/mode", time.monotonic(), {"kind": kind, "old": old, "new": new, "reason": reason}
        )

    def _event(self, kind: str, text: str) -> None:
        now = time.monotonic()
        self.events.append({"t_s": now, "kind": kind, "text": text})
        level = (
            logging.WARNING
            if kind in ("task_failed", "command_failed", "failsafe", "vehicle_failsafe", "error")
            else logging.INFO
        )
        log.log(level, "%s: %s", kind, text)
        self._log_mode("event", kind, text, "")

    def _set_task(self, task: Task) -> None:
        self.task = task
        self._settled_since = None
        self._log("/task", task.t_start_s, task.log_record())

    def _on_transition(self, tr: Transition) -> None:
        log.info("state %s -> %s (%s)", tr.old.value, tr.new.value, tr.reason)
        self.events.append(
            {
                "t_s": tr.t_s,
                "kind": "state",
                "text": f"{tr.old.value} -> {tr.new.value}: {tr.reason}",
            }
        )
        self._log(
            "/mode",
            tr.t_s,
            {"kind": "state", "old": tr.old.value, "new": tr.new.value, "reason": tr.reason},
        )
        if tr.new in STREAMING and tr.old not in STREAMING:
            self.watchdog.arm()
        elif tr.new not in STREAMING:
            self.watchdog.disarm()
        if tr.new not in STREAMING and tr.old in STREAMING:
            self._set_task(Task("idle", tr.t_s))
        self.notifier.status(tr.new.value)

    # =========================================================================================
    # inputs (run on the loop)
    # =========================================================================================

    def _airborne(self) -> bool:
        return self.lifecycle.state in CONTROLLING or self.link.landed_state == "IN_AIR"

    def _on_mocap(self, sample: MocapSample) -> None:
        used = self.frozen.on_sample(sample, self._airborne())
        self.last_mocap = sample
        accepted = False
        if used:
            est = self.pipeline.estimator
            t_now = time.monotonic()
            before = self._estimate(t_now) if est.initialised else None
            accepted = self.pipeline.add_mocap(sample)
            resets = est.stats.mocap_resets
            if resets != self._estimator_resets:
                self._estimator_resets = resets
                self.link.bump_reset_counter()
                accepted = True
                after = self._estimate(t_now)
                jump = (
                    math.inf
                    if before is None or after is None
                    else float(np.linalg.norm(after.p_enu_m - before.p_enu_m))
                )
                self._event("estimator_reset", f"estimator reset to the mocap pose ({jump:.3f} m)")
                if jump > ESTIMATOR_JUMP_REPLAN_M:
                    self._on_estimator_reset(jump)
            if accepted and self.link.send_mocap(sample):
                self.counters["mocap_forwarded"] += 1
            if accepted:
                self.control_trigger.fire(time.monotonic())
        else:
            self.counters["mocap_frozen_dropped"] += 1
        self._log(
            "/mocap",
            sample.t_s,
            {
                "t_arrival_s": time.monotonic(),
                "p_enu_m": sample.p_enu_m,
                "q_enu_flu": sample.q_enu_flu,
                "used": bool(used and accepted),
            },
        )

    def _on_estimator_reset(self, jump_m: float) -> None:
        """The estimator jumped more than :data:`ESTIMATOR_JUMP_REPLAN_M` to the mocap pose
        (a moved mocap frame, a re-identified body, a frame mix-up). In flight: re-anchor the
        plan at the new estimate (no setpoint step towards the old reference), and abort
        when it happens more often than ``safety.max_estimator_resets_in_flight``."""
        st = self.lifecycle.state
        if st not in CONTROLLING:
            return
        self._resets_in_flight += 1
        if self._resets_in_flight > self.cfg.safety.max_estimator_resets_in_flight:
            self._abort(
                f"{self._resets_in_flight} estimator jumps in flight (last {jump_m:.2f} m): "
                "mocap inconsistent with PX4's IMU (frame mix-up? moved mocap frame?)"
            )
            return
        now = time.monotonic()
        est = self._estimate(now)
        if est is not None:
            self.pipeline.start_planner(est)
            self._hover_here(now, est)

    def _on_imu(self, sample: ImuSample) -> None:
        self.pipeline.add_imu(sample)
        self.frozen.on_imu(sample)

    def _on_link_change(self, name: str, value: Any) -> None:
        now = time.monotonic()
        st = self.lifecycle.state
        self._log_mode(name, "", str(value), "PX4")
        if name == "statustext":
            self.events.append({"t_s": now, "kind": "px4", "text": str(value)})
            return
        if name == "restart":
            self._event("px4_restart", "autopilot rebooted (IMU time went back)")
            self._do_action("request_rates", self.link.request_rates())
            if st in STREAMING or st in (State.PX4_HOLD, State.PX4_LAND, State.EXTERNAL):
                self._vehicle_failsafe("autopilot rebooted")
            return
        if name == "flight_mode":
            if self.lifecycle.offboard and value != "OFFBOARD":
                self._vehicle_failsafe(f"PX4 left offboard for {value}")
            return
        if name == "armed":
            if value and st in (State.WAITING, State.READY, State.DISCONNECTED):
                self.lifecycle.go(State.EXTERNAL, now, "armed by someone else")
            elif not value and (
                (self.lifecycle.armed and st is not State.ARMING) or st is State.KILLED
            ):
                self.lifecycle.go(State.WAITING, now, "disarmed")
            return
        if name == "connected":
            self._event("link", "PX4 link up" if value else "PX4 link lost (no heartbeat for 3 s)")

    def _vehicle_failsafe(self, reason: str) -> None:
        st = self.lifecycle.state
        if st in (State.VEHICLE_FAILSAFE, State.KILLED, State.WAITING, State.READY):
            return
        self.counters["vehicle_failsafes"] += 1
        self._event("vehicle_failsafe", f"{reason}; the service will not re-engage offboard")
        self.lifecycle.go(State.VEHICLE_FAILSAFE, time.monotonic(), reason)

    # --- input health --------------------------------------------------------------------------

    def _ages(self, now: float) -> tuple[float, float, float]:
        """(mocap age, PX4 attitude age, PX4 IMU age), s."""
        att = self.link.attitude
        imu = self.link.last_imu
        return (
            self.pipeline.estimator.age_of_last_mocap_s(now),
            (now - att.t_s) if att is not None else math.inf,
            (now - imu.t_s) if imu is not None else math.inf,
        )

    def _health(self, now: float) -> EstimatorHealth:
        return self.pipeline.estimator.health(now)

    def _estimate(self, now: float) -> VehicleState | None:
        est = self.pipeline.estimator
        if not est.initialised:
            return None
        s = est.estimate(now)
        return s if s.is_finite() else None

    def _prearm(self, now: float) -> list[str]:
        mocap_age, att_age, imu_age = self._ages(now)
        att = self.link.attitude
        fails = prearm_failures(
            self.cfg.safety,
            self.fence,
            mocap=self.last_mocap,
            mocap_age_s=mocap_age,
            mocap_frozen=self.frozen.frozen,
            estimator_problems=self._health(now).problems,
            estimate=self._estimate(now),
            px4_q_enu_flu=None if att is None else att.q_enu_flu,
            px4_attitude_age_s=att_age,
            imu_age_s=imu_age,
        )
        if not self.link.connected:
            fails.insert(0, "no autopilot link")
        return fails

    # =========================================================================================
    # periodic tasks
    # =========================================================================================

    def _control_tick(self, deadline: float, now: float, missed: int) -> None:
        self.watchdog.kick()
        self.notifier.watchdog(now)
        if self._stall_s > 0.0:  # debug hook: a stalled controller (blocks the loop)
            stall, self._stall_s = self._stall_s, 0.0
            self._event("debug", f"control loop stalls {stall} s")
            time.sleep(stall)
        if self._raise_next:
            self._raise_next = False
            raise RuntimeError("debug-raise: injected exception in the control task")
        c0 = time.perf_counter()
        st = self.lifecycle.state
        if self.watchdog.tripped and st in STREAMING:
            self._after_watchdog_trip(now)
            st = self.lifecycle.state
        est = self._estimate(now)
        self.last_estimate = est
        if est is not None:
            self._log(
                "/estimate",
                now,
                {
                    "p_enu_m": est.p_enu_m,
                    "v_enu_m_s": est.v_enu_m_s,
                    "q_enu_flu": frames.matrix_to_quat(est.R_enu_flu),
                    "omega_flu_rad_s": est.omega_flu_rad_s,
                    "a_enu_m_s2": est.a_enu_m_s2,
                },
            )
        if st in STREAMING:
            self._stream(st, now, est)
        self._log(
            "/timing",
            now,
            {"lateness_s": now - deadline, "missed": missed, "compute_s": time.perf_counter() - c0},
        )

    def _stream(self, st: State, now: float, est: VehicleState | None) -> None:
        """Compute and send this tick's setpoint."""
        path = self.cfg.control.command_path
        flying = st in CONTROLLING or (self._takeover and st in (State.PRESTREAM, State.STARTING))
        command: ControlCommand
        if flying and est is not None and self._planner_started:
            on_ground = self._near_ground(est) and st in (State.TAKEOFF, State.LANDING)
            if self.slow_link and path == "rates":  # PX4's attitude loop lags: look ahead
                t_c = now + self.cfg.control.slow_link_predict_s
                step = self.pipeline.control_step(
                    t_c,
                    on_ground=on_ground,
                    state=self._estimate(t_c) or est,
                    hold_observer=True,
                )
                # PX4 closes attitude and rates on board
                command = AttitudeThrustCommand(step.output.R_ref_enu_flu, step.output.thrust_N)
            else:
                step = self.pipeline.control_step(now, on_ground=on_ground, state=est)
                command = step.command
            self.last_command = step
            self._touchdown_thrust_N = step.output.thrust_N
            self._log(
                "/reference",
                now,
                {
                    "p_enu_m": step.reference.p_enu_m,
                    "v_enu_m_s": step.reference.v_enu_m_s,
                    "a_enu_m_s2": step.reference.a_enu_m_s2,
                    "j_enu_m_s3": step.reference.j_enu_m_s3,
                    "yaw_enu_rad": step.reference.yaw_enu_rad,
                },
            )
        elif st is State.TOUCHDOWN:
            spool = self.cfg.mission.spool_down_s
            k = 0.0 if spool <= 0 else max(0.0, 1.0 - self.lifecycle.time_in_state(now) / spool)
            # collective only, ramped down: no torque while on the skids
            command = self.pipeline.collective_command(self._touchdown_thrust_N * k)
            flying = False
        else:  # idle on the ground (prestream): zero rates, zero thrust, motors at idle
            command = self.pipeline.collective_command(0.0)
        raw = self.boundary.setpoint(command)
        sp = self.guard.guard(raw, in_flight=flying)
        sent = False
        if sp is None:
            self.counters["setpoints_nonfinite"] += 1
        else:
            link = self.link
            sent = self.watchdog.send(lambda: link.send(sp))
            if sent:
                self.last_setpoint = sp
            else:
                self.counters["setpoints_gated"] += 1
        out = raw if sp is None else sp
        self._log(
            "/command",
            now,
            {
                "path": path,
                "sent": sent,
                "omega_sp_frd_rad_s": out.omega_frd_rad_s,
                "thrust_norm": out.thrust_norm,
                "motor_norm": out.motor_norm,
            },
        )

    def _near_ground(self, est: VehicleState) -> bool:
        g = self.ground_z_m
        return g is not None and float(est.p_enu_m[2]) - g < self.cfg.mission.touchdown_height_m

    def _planner_tick(self, deadline: float, now: float, missed: int) -> None:
        st = self.lifecycle.state
        if self._planner_started and st in STREAMING and st is not State.TOUCHDOWN:
            self.pipeline.plan_step(now)

    def _landing_step(self, now: float, est: VehicleState | None) -> None:
        """LANDING: settle first (hold where the command found the vehicle until it is
        slower than ``arrival_speed_m_s``, at most ``LANDING_SETTLE_MAX_S``), then descend
        on a :class:`LandingRamp` in the planner's path mode. (Starting a descent while the
        vehicle still moves asks the path-mode planner for full jerk, whose feed-forward
        saturates the body rates.)"""
        if self._landing_ramp is not None or est is None:
            return
        m = self.cfg.mission
        slow = float(np.linalg.norm(est.v_enu_m_s)) < m.arrival_speed_m_s
        if not slow and self.lifecycle.time_in_state(now) < LANDING_SETTLE_MAX_S:
            return
        floor = self.ground_z_m if self.ground_z_m is not None else float(est.p_enu_m[2]) - 5.0
        yaw = self.task.yaw_enu_rad
        # the ramp ends just below the ground: contact, without pressing the vehicle into it
        # (a controller pushing against the ground with little thrust left tips it over)
        self._landing_ramp = LandingRamp(est.p_enu_m, now, m.land_speed_m_s, floor - 0.05, yaw)
        self.pipeline.set_path(self._landing_ramp)
        self._log_mode("event", "landing", "descent", "settled: descending")

    def _safety_tick(self, deadline: float, now: float, missed: int) -> None:
        mocap_age, att_age, imu_age = self._ages(now)
        att = self.link.attitude
        x = SupervisorInputs(
            now_s=now,
            state=self.lifecycle.state,
            mocap_age_s=mocap_age,
            mocap_frozen=self.frozen.frozen,
            estimate=self.last_estimate,
            mocap_q_enu_flu=None if self.last_mocap is None else self.last_mocap.q_enu_flu,
            px4_q_enu_flu=None if att is None else att.q_enu_flu,
            px4_attitude_age_s=att_age,
            imu_age_s=imu_age,
            nonfinite_streak=self.guard.nonfinite_streak,
            # only while PX4 flies our setpoints: in its own Hold/Land (a link loss not yet
            # seen) the controller fights a descent it does not command
            thrust_saturated=self.guard.saturated
            and self.link.flight_mode == "OFFBOARD"
            and att_age <= self.cfg.safety.px4_telemetry_timeout_s,
        )
        d = self.supervisor.evaluate(x)
        prev = self.decision
        self.decision = d
        if d.level != self._last_level or (d.flags != prev.flags):
            self._log_mode("safety", self._last_level, d.level, ",".join(d.flags))
            self._last_level = d.level
        if not d.action:
            return
        self._event("safety", f"{d.action}: {d.reason}")
        est = self.last_estimate
        st = self.lifecycle.state
        if d.action == "suspend" and est is not None:
            self._suspended_task, self._suspended_from = self.task, st
            yaw = frames.yaw_enu_from_R_enu_flu(est.R_enu_flu)
            self.pipeline.set_waypoint(est.p_enu_m, yaw)
            self._set_task(Task("hover", now, est.p_enu_m.copy(), yaw, params={"suspended": True}))
            self.lifecycle.go(State.SUSPENDED, now, d.reason)
        elif d.action == "resume":
            self._resume(now)
        elif d.action == "land":
            self._px4_land(d.reason)
        elif d.action == "abort":
            self._abort(d.reason)

    def _resume(self, now: float) -> None:
        prev, frm = self._suspended_task, self._suspended_from
        self._suspended_task = self._suspended_from = None
        if frm is State.LANDING:
            self._start_landing(now, "mocap back: landing resumed")
            return
        target = self.task.p_enu_m
        yaw = self.task.yaw_enu_rad
        if (
            prev is not None
            and prev.kind in ("goto", "hover", "takeoff")
            and prev.p_enu_m is not None
        ):
            target, yaw = prev.p_enu_m, prev.yaw_enu_rad
        if target is not None:
            self.pipeline.set_waypoint(target, yaw)
            self._set_task(
                Task(
                    "hover" if prev is None or prev.kind == "path" else prev.kind,
                    now,
                    np.asarray(target),
                    yaw,
                )
            )
        new = State.TAKEOFF if frm is State.TAKEOFF else State.FLYING
        self.lifecycle.go(new, now, "mocap fresh again")

    def _mission_tick(self, deadline: float, now: float, missed: int) -> None:
        st = self.lifecycle.state
        link = self.link
        m = self.cfg.mission
        if (
            (self.lifecycle.armed or st is State.KILLED)
            and st is not State.ARMING
            and link.armed is False
            and self.lifecycle.time_in_state(now) > 1.0
        ):
            self.lifecycle.go(State.WAITING, now, "disarmed")
            return
        if st is State.DISCONNECTED:
            if link.connected:
                self.lifecycle.go(State.EXTERNAL if link.armed else State.WAITING, now, "link up")
            return
        if st is State.WAITING:
            if not link.connected:
                self.lifecycle.go(State.DISCONNECTED, now, "PX4 link lost")
            elif link.armed:
                self.lifecycle.go(State.EXTERNAL, now, "armed by someone else")
            elif not self._prearm(now):
                self.lifecycle.go(State.READY, now, "inputs fresh, checks pass")
            return
        if st is State.READY:
            fails = self._prearm(now)
            if not fails:
                self._ready_failing_since = None
            elif self._ready_failing_since is None:
                self._ready_failing_since = now
            elif now - self._ready_failing_since > READY_HYSTERESIS_S:
                self._ready_failing_since = None
                self.lifecycle.go(State.WAITING, now, fails[0])
            return
        est = self.last_estimate
        if st is State.PRESTREAM:
            if self.lifecycle.time_in_state(now) >= m.prestream_s and not self._offboard_requested:
                self._offboard_requested = True
                self.lifecycle.go(State.STARTING, now, f"{m.prestream_s} s of setpoints")
                self._do_action("offboard_start", self._offboard_start())
            return
        if st is State.STARTING:
            if self.lifecycle.time_in_state(now) > m.offboard_start_timeout_s:
                self._abort("offboard did not start")
            return
        if st is State.TAKEOFF and est is not None and self.task.p_enu_m is not None:
            if self._arrived(now, est, self.task.p_enu_m):
                self._set_task(Task("hover", now, self.task.p_enu_m.copy(), self.task.yaw_enu_rad))
                self.lifecycle.go(State.FLYING, now, "take-off height reached")
            elif self.lifecycle.time_in_state(now) > m.takeoff_timeout_s:
                self._event("takeoff", "take-off height not reached in time: hovering")
                self._set_task(Task("hover", now, self.task.p_enu_m.copy(), self.task.yaw_enu_rad))
                self.lifecycle.go(State.FLYING, now, "take-off timeout")
            return
        if st is State.FLYING and est is not None:
            self._fly_task(now, est)
            return
        if st is State.LANDING and est is not None:
            self._landing_step(now, est)
            if self._touchdown(now, est):
                self.lifecycle.go(State.TOUCHDOWN, now, "touchdown")
            return
        if st is State.TOUCHDOWN:
            t_in = self.lifecycle.time_in_state(now)
            if t_in >= m.spool_down_s and now - self._last_disarm_try > 0.5:
                self._last_disarm_try = now
                self._do_action("disarm", self.link.disarm())
            if t_in > m.spool_down_s + m.disarm_timeout_s:
                self._px4_land("not disarmed after touchdown: PX4 Land finishes")
            return
        if st is State.PX4_HOLD:
            if self._land_after_hold and self.lifecycle.time_in_state(now) >= (
                self.cfg.safety.hold_before_land_s
            ):
                self._px4_land("hold time over")
            return

    def _fly_task(self, now: float, est: VehicleState) -> None:
        m = self.cfg.mission
        task = self.task
        if task.kind == "path_approach" and task.p_enu_m is not None and task.path is not None:
            if self._arrived(now, est, task.p_enu_m):
                old = task.path
                eight = FigureEight(
                    old.speed_m_s,
                    old.center_enu_m,
                    start_time_s=now + PATH_LEAD_S,
                    duration_s=old.duration_s,
                    yaw_enu_rad=old.yaw_enu_rad,
                )
                analytic = (
                    eight
                    if self.cfg.control.controller == "geometric"
                    and self.cfg.control.analytic_reference_for_geometric
                    else None
                )
                self.pipeline.set_path(eight, analytic=analytic)
                self._set_task(Task("path", now, None, eight.yaw_enu_rad, eight))
            elif now - task.t_start_s > m.path_approach_timeout_s:
                self._event("path", "path start not reached in time: hovering")
                self._hover_here(now, est)
        elif task.kind == "path" and task.path is not None:
            p = task.path
            assert p.duration_s is not None
            if now > p.start_time_s + p.duration_s + PATH_END_GRACE_S:
                end = p.position(p.start_time_s + p.duration_s)
                self.pipeline.set_waypoint(end, p.yaw_enu_rad)
                self._set_task(Task("hover", now, end, p.yaw_enu_rad))
                self._event("path", "path done: hovering at its end")

    def _arrived(self, now: float, est: VehicleState, target: np.ndarray) -> bool:
        """At the target (``arrival_tolerance_m``, ``arrival_speed_m_s``), or settled near it:
        slower than the arrival speed for ``arrival_settle_s`` within
        ``arrival_settled_tolerance_m`` (a controller without integral action keeps a
        steady offset: the Lee controller's is about 7 cm in z for a 6 % mass error)."""
        m = self.cfg.mission
        if arrived(est, target, m.arrival_tolerance_m, m.arrival_speed_m_s):
            return True
        if arrived(est, target, m.arrival_settled_tolerance_m, m.arrival_speed_m_s):
            if self._settled_since is None:
                self._settled_since = now
            return now - self._settled_since >= m.arrival_settle_s
        self._settled_since = None
        return False

    def _hover_here(self, now: float, est: VehicleState) -> None:
        yaw = (
            frames.yaw_enu_from_R_enu_flu(est.R_enu_flu)
            if self.task.p_enu_m is None
            else (self.task.yaw_enu_rad)
        )
        p = est.p_enu_m.copy()
        self.pipeline.set_waypoint(p, yaw)
        self._set_task(Task("hover", now, p, yaw))

    def _touchdown(self, now: float, est: VehicleState) -> bool:
        if self._landing_ramp is None:
            return False  # still settling
        if self._near_ground(est) and abs(float(est.v_enu_m_s[2])) < 0.3:
            # debounced: a bounce off the ground is not a touchdown
            if self._touchdown_since is None:
                self._touchdown_since = now
            return now - self._touchdown_since >= TOUCHDOWN_DEBOUNCE_S
        self._touchdown_since = None
        if self.ground_z_m is not None:
            return False  # PX4's land detector alone is not trusted when the ground is known
        if self.link.landed_state == "ON_GROUND" and abs(float(est.v_enu_m_s[2])) < 0.1:
            return True
        # no ground height known (a take-over): the descent stopped against the ground
        ref = self.last_command.reference.p_enu_m if self.last_command is not None else None
        stalled = (
            ref is not None
            and float(ref[2]) < float(est.p_enu_m[2]) - 0.15
            and abs(float(est.v_enu_m_s[2])) < 0.05
        )
        if not stalled:
            self._descent_stalled_since = None
            return False
        if self._descent_stalled_since is None:
            self._descent_stalled_since = now
        return now - self._descent_stalled_since > 1.0

    async def _telemetry_loop(self) -> None:
        period = 1.0 / self.cfg.telemetry.rate_hz
        nxt = time.monotonic()
        while True:
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
            if self.telemetry is not None:
                self.telemetry.publish(self.telemetry_message(time.monotonic()))

    async def _link_loop(self) -> None:
        """PX4 forgets requested message rates when it reboots (or a request was lost):
        re-request them when the IMU arrives at less than half the configured rate."""
        window_s = 2.0
        last_n, last_t, last_request = self.link.imu_received, time.monotonic(), -math.inf
        while True:
            await asyncio.sleep(window_s)
            now = time.monotonic()
            n = self.link.imu_received
            rate = (n - last_n) / (now - last_t)
            last_n, last_t = n, now
            self.imu_rate_hz = rate
            if (
                self.link.connected
                and rate < 0.5 * self.cfg.mavlink.imu_rate_hz
                and now - last_request > 5.0
            ):
                last_request = now
                self._event("link", f"IMU at {rate:.0f} Hz: requesting message rates again")
                await self.link.request_rates()

    async def _link_delay_loop(self) -> None:
        """TIMESYNC at 20 Hz; the slow-link switch of the rates path (``[control]
        slow_link_*``, fault row 12) with hysteresis: on after 0.1 s above the threshold
        (before the delayed attitude loop starts to oscillate), off after 2 s below half."""
        c = self.cfg.control
        above = Persist()
        below = Persist()
        while True:
            await asyncio.sleep(0.05)
            if not self.link.connected:
                continue
            self.link.send_timesync()
            now = time.monotonic()
            rtt, imu = self.link.rtt_s, self.link.imu_delay_s
            delay = max(x for x in (rtt, 2.0 * imu, 0.0) if math.isfinite(x))
            self.link_delay_s = delay
            if c.slow_link_rtt_s <= 0.0 or c.command_path != "rates":
                continue
            if not self.slow_link and above.update(delay > c.slow_link_rtt_s, now) >= 0.1:
                self.slow_link = True
                self.counters["slow_link_switches"] += 1
                self._event(
                    "link",
                    f"slow link (round trip {delay * 1e3:.0f} ms): attitude setpoints, "
                    f"controller {c.slow_link_predict_s * 1e3:.0f} ms ahead",
                )
            elif self.slow_link and below.update(delay < 0.5 * c.slow_link_rtt_s, now) >= 2.0:
                self.slow_link = False
                self._event("link", f"link fast again ({delay * 1e3:.0f} ms): rate setpoints")

    async def _flightlog_loop(self) -> None:
        warned = False
        while True:
            await asyncio.sleep(1.0)
            fl = self.flightlog
            if fl is not None and not fl.alive and not warned:
                warned = True
                self._event("error", f"flight log writer stopped: {fl.error!r}")

    # =========================================================================================
    # actions (commands to PX4)
    # =========================================================================================

    async def _arm_sequence(self) -> None:
        try:
            await self.link.arm()
        except Exception as exc:
            now = time.monotonic()
            reason = f"arming refused by PX4: {exc}"
            if self.link.statustexts:
                reason += f" ({self.link.statustexts[-1]})"
            self._event("command_failed", reason)
            if self.lifecycle.state is State.ARMING:
                self.lifecycle.go(State.WAITING, now, reason)
            return
        now = time.monotonic()
        if self.lifecycle.state is not State.ARMING:
            return  # aborted or killed meanwhile
        est = self._estimate(now)
        if est is None:
            self._px4_land("no estimate after arming")
            return
        self.pipeline.start_planner(est)
        self._planner_started = True
        self._offboard_requested = False
        self.lifecycle.go(State.PRESTREAM, now, "armed")

    async def _offboard_start(self) -> None:
        """Ask PX4 for Offboard; a refusal is asked again after OFFBOARD_RETRY_S of more
        setpoints (PX4 refuses while its setpoint stream looks stale, e.g. right after the
        companion was stalled), up to OFFBOARD_START_ATTEMPTS times within the mission's
        ``offboard_start_timeout_s``; then abort."""
        try:
            for attempt in range(1, OFFBOARD_START_ATTEMPTS + 1):
                try:
                    await self.link.offboard_start()
                    break
                except CommandFailed as exc:
                    if self.lifecycle.state is not State.STARTING:
                        return  # aborted or killed meanwhile
                    waited = self.lifecycle.time_in_state(time.monotonic()) + OFFBOARD_RETRY_S
                    last = attempt == OFFBOARD_START_ATTEMPTS
                    if last or waited >= self.cfg.mission.offboard_start_timeout_s:
                        self._abort(f"offboard start failed: {exc} ({attempt} attempts)")
                        return
                    self._event("offboard", f"offboard start refused ({exc}): asking again")
                    await asyncio.sleep(OFFBOARD_RETRY_S)
                if self.lifecycle.state is not State.STARTING:
                    return  # aborted or killed while waiting to ask again
        finally:
            self._offboard_requested = False
        self.counters["offboard_starts"] += 1
        now = time.monotonic()
        if self.lifecycle.state is not State.STARTING:
            return
        if self._takeover:
            self._takeover = False
            self.lifecycle.go(State.FLYING, now, "offboard: took over")
        else:
            assert self.task.p_enu_m is not None
            self.pipeline.set_waypoint(self.task.p_enu_m, self.task.yaw_enu_rad)
            self.lifecycle.go(State.TAKEOFF, now, "offboard")

    def _failsafe(self, reason: str) -> None:
        """Safe state after an internal failure: abort when armed; nothing on the ground."""
        st = self.lifecycle.state
        self._event("failsafe", reason)
        if st is State.ARMING or st in STREAMING or st in (State.EXTERNAL, State.VEHICLE_FAILSAFE):
            self._abort(reason)

    def _abort(self, reason: str) -> None:
        """PX4 Hold now, PX4 Land after ``hold_before_land_s`` (abort, safety, failures)."""
        st = self.lifecycle.state
        now = time.monotonic()
        if st in (State.PX4_HOLD, State.PX4_LAND, State.KILLED) or not self.lifecycle.armed:
            return
        self._land_after_hold = True
        self.lifecycle.go(State.PX4_HOLD, now, reason)

        async def hold() -> None:
            try:
                await self.link.offboard_stop()  # stops MAVSDK's re-sending, PX4 -> Hold
            except CommandFailed:
                try:
                    await self.link.hold()
                except CommandFailed as exc:
                    self._event("command_failed", f"hold: {exc}: landing now")
                    self._px4_land("Hold refused")

        self._do_action("hold", hold())

    def _after_watchdog_trip(self, now: float) -> None:
        wd = self.watchdog
        self._event(
            "watchdog",
            f"setpoint watchdog tripped after {wd.last_trip_silence_s:.3f} s "
            f"of silence: {wd.last_trip_result}",
        )
        self._land_after_hold = self.cfg.safety.watchdog_then_land
        # Hold was commanded when the watchdog tripped: the hold time counts from then
        t_hold = wd.last_trip_s if wd.last_trip_s is not None else now
        self.lifecycle.go(State.PX4_HOLD, t_hold, "setpoint watchdog")

    def _px4_land(self, reason: str) -> None:
        st = self.lifecycle.state
        if st in (State.PX4_LAND, State.KILLED) or not self.lifecycle.can_go(State.PX4_LAND):
            return
        self.lifecycle.go(State.PX4_LAND, time.monotonic(), reason)
        self._do_action("land", self.link.land())

    def _start_landing(self, now: float, reason: str) -> None:
        est = self.last_estimate
        if est is None:
            self._px4_land("no estimate to land on")
            return
        yaw = self.task.yaw_enu_rad
        self._landing_ramp = None  # settle first: _landing_step starts the descent
        self.pipeline.set_waypoint(est.p_enu_m, yaw)
        self._descent_stalled_since = None
        self._touchdown_since = None
        self._set_task(Task("landing", now, est.p_enu_m.copy(), yaw))
        self.lifecycle.go(State.LANDING, now, reason)

    # =========================================================================================
    # commands (Zenoh queries, answered on the loop)
    # =========================================================================================

    def _on_command_query(self, payload: bytes) -> str:
        self.counters["commands"] += 1
        st = self.lifecycle.state
        try:
            text = payload.decode("utf-8")
        except UnicodeDecodeError:
            return self._reject("", "command is not UTF-8 text")
        try:
            cmd = parse_command(text)
        except CommandError as exc:
            return self._reject(text.strip()[:200], str(exc))
        ok, why = accepts(cmd.verb, st)
        if cmd.verb == "debug-stall" and not self.cfg.debug.enable_stall_command:
            ok, why = False, "debug commands are disabled (debug.enable_stall_command = false)"
        if cmd.verb == "debug-raise" and not self.cfg.debug.enable_raise_command:
            ok, why = False, "debug commands are disabled (debug.enable_raise_command = false)"
        if cmd.verb == "debug-planner" and not self.cfg.debug.enable_planner_fault_command:
            ok = False
            why = "debug commands are disabled (debug.enable_planner_fault_command = false)"
        if not ok and cmd.verb == "takeoff" and st in (State.WAITING, State.READY):
            fails = self._prearm(time.monotonic())
            if fails:  # say what the service is waiting for
                why = "pre-arm: " + "; ".join(fails)
        if not ok:
            return self._reject(cmd.text, why)
        try:
            accepted, reason = self._execute(cmd, time.monotonic())
        except Exception as exc:  # a bug must not kill the query path
            log.exception("command %s", cmd.text)
            accepted, reason = False, f"internal error: {type(exc).__name__}: {exc}"
        if not accepted:
            return self._reject(cmd.text, reason)
        self._log_mode("command", st.value, cmd.text, reason or "accepted")
        self._event("command", f"{cmd.text}: accepted{(' (' + reason + ')') if reason else ''}")
        return CommandReply(True, reason, cmd.text, self.lifecycle.state.value).to_json()

    def _reject(self, text: str, reason: str) -> str:
        self.counters["commands_rejected"] += 1
        self._log_mode("command", self.lifecycle.state.value, text, f"rejected: {reason}")
        self._event("command", f"{text!r} rejected: {reason}")
        return CommandReply(False, reason, text, self.lifecycle.state.value).to_json()

    def _execute(self, cmd: Command, now: float) -> tuple[bool, str]:
        v = cmd.verb
        st = self.lifecycle.state
        est = self.last_estimate
        if v == "kill":
            self.lifecycle.go(State.KILLED, now, "kill command")
            self._do_action("kill", self.link.kill())
            return True, "motors stopping"
        if v == "abort":
            if st is State.PX4_LAND:
                return True, "already landing"
            if st is State.ARMING:
                self._px4_land("abort while arming")
                return True, "landing (disarms on the ground)"
            self._abort("abort command")
            return True, f"PX4 Hold, Land in {self.cfg.safety.hold_before_land_s:g} s"
        if v == "land":
            if st in (State.PX4_HOLD, State.VEHICLE_FAILSAFE, State.EXTERNAL):
                self._px4_land("land command")
                return True, "PX4 Land"
            self._start_landing(now, "land command")
            return True, ""
        if v == "debug-stall":
            assert cmd.duration_s is not None
            self._stall_s = cmd.duration_s
            return True, f"control loop will stall {cmd.duration_s:g} s"
        if v == "debug-raise":
            self._raise_next = True
            return True, "control task will raise"
        if v == "debug-planner":
            n, kind = int(cmd.extra["count"]), cmd.extra["kind"]
            self.pipeline.planner.fail_next_solves(n, kind)
            self._event("debug", f"next {n} planner solves fail ({kind})")
            return True, f"next {n} planner solves fail ({kind})"
        if v == "takeoff":
            return self._cmd_takeoff(cmd, now)
        if est is None:
            return False, "no state estimate"
        if v == "hover":
            if st is State.EXTERNAL:
                return self._cmd_takeover(now, est)
            if st is State.SUSPENDED:
                return True, "holding already (mocap stale)"
            self._hover_here(now, est)
            return True, ""
        if v == "goto":
            assert cmd.p_enu_m is not None
            target = np.array(cmd.p_enu_m, dtype=float)
            note = ""
            if not self.fence.contains(target):
                if self.cfg.safety.fence_goto == "refuse":
                    return False, (
                        f"({', '.join(f'{x:g}' for x in target)}) is outside the fence "
                        f"{self.fence.min_enu_m.tolist()} .. {self.fence.max_enu_m.tolist()}"
                    )
                target = self.fence.clamp(target)
                note = f"clamped to the fence: {np.round(target, 3).tolist()}"
            yaw = cmd.yaw_enu_rad if cmd.yaw_enu_rad is not None else self.task.yaw_enu_rad
            self.pipeline.set_waypoint(target, yaw)
            self._set_task(Task("goto", now, target, yaw))
            return True, note
        if v == "path":
            return self._cmd_path(cmd, now)
        return False, f"unhandled command {v}"

    def _cmd_takeoff(self, cmd: Command, now: float) -> tuple[bool, str]:
        m = self.cfg.mission
        fails = self._prearm(now)
        if fails:
            return False, "pre-arm: " + "; ".join(fails)
        est = self._estimate(now)
        assert est is not None
        alt = cmd.altitude_m if cmd.altitude_m is not None else m.takeoff_altitude_m
        if alt > m.max_takeoff_altitude_m:
            return (
                False,
                f"altitude {alt:g} m above mission.max_takeoff_altitude_m = "
                f"{m.max_takeoff_altitude_m:g} m",
            )
        target = est.p_enu_m + np.array([0.0, 0.0, alt])
        if not self.fence.contains(target):
            return False, f"take-off point {np.round(target, 2).tolist()} is outside the fence"
        yaw = frames.yaw_enu_from_R_enu_flu(est.R_enu_flu)
        self.ground_z_m = float(est.p_enu_m[2])
        self._resets_in_flight = 0
        self._takeover = False
        self._planner_started = False
        self._set_task(Task("takeoff", now, target, yaw, params={"altitude_m": alt}))
        self.lifecycle.go(State.ARMING, now, "takeoff command")
        self._do_action("arm", self._arm_sequence())
        return True, ""

    def _cmd_takeover(self, now: float, est: VehicleState) -> tuple[bool, str]:
        if self._health(now).ok is False or self.link.attitude is None:
            return False, "cannot take over: estimator or PX4 telemetry not healthy"
        yaw = frames.yaw_enu_from_R_enu_flu(est.R_enu_flu)
        self.pipeline.start_planner(est)
        self._planner_started = True
        self._takeover = True
        self._offboard_requested = False
        self.ground_z_m = None
        self._set_task(Task("hover", now, est.p_enu_m.copy(), yaw, params={"takeover": True}))
        self.lifecycle.go(State.PRESTREAM, now, "hover command: taking over")
        return True, "taking over: streaming, then offboard"

    def _cmd_path(self, cmd: Command, now: float) -> tuple[bool, str]:
        m = self.cfg.mission
        speed = cmd.speed_m_s if cmd.speed_m_s is not None else 1.0
        duration = cmd.duration_s if cmd.duration_s is not None else 24.0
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
        if not self.fence.all_inside(eight.positions(ts)):
            return False, "the path leaves the fence"
        start = eight.position(0.0)
        self.pipeline.set_waypoint(start, yaw)
        self._set_task(
            Task(
                "path_approach",
                now,
                start,
                yaw,
                eight,
                params={"speed_m_s": speed, "duration_s": duration},
            )
        )
        return True, f"flying to the path start {np.round(start, 3).tolist()}"

    # =========================================================================================
    # telemetry and status
    # =========================================================================================

    def _px4_dict(self, now: float) -> dict[str, Any]:
        _, att_age, imu_age = self._ages(now)
        return {
            "connected": self.link.connected,
            "armed": self.link.armed,
            "mode": self.link.flight_mode,
            "landed": self.link.landed_state,
            "attitude_age_s": att_age,
            "imu_age_s": imu_age,
            "imu_rate_hz": self.imu_rate_hz,
            "link_delay_s": self.link_delay_s,  # TIMESYNC round trip (or 2 x IMU lateness)
            "slow_link": self.slow_link,  # rates path on attitude setpoints
        }

    def telemetry_message(self, now: float) -> dict[str, Any]:
        est = self.last_estimate
        cmd = self.last_command
        sp = self.last_setpoint
        pose = ref = err = None
        if est is not None:
            pose = {
                "p_enu_m": est.p_enu_m,
                "v_enu_m_s": est.v_enu_m_s,
                "q_enu_flu": frames.matrix_to_quat(est.R_enu_flu),
                "rpy_deg": np.degrees(frames.euler_zyx_from_R(est.R_enu_flu)),
            }
        if cmd is not None and self.lifecycle.state in STREAMING:
            r = cmd.reference
            ref = {"p_enu_m": r.p_enu_m, "v_enu_m_s": r.v_enu_m_s, "yaw_enu_rad": r.yaw_enu_rad}
            if est is not None:
                e = est.p_enu_m - r.p_enu_m
                err = {"p_enu_m": e, "norm_m": float(np.linalg.norm(e))}
        health = self._health(now)
        ms = self._mocap_stats(now)
        mocap_age = self.pipeline.estimator.age_of_last_mocap_s(now)
        return {
            "schema": "companion.telemetry/1",
            "ns": self.cfg.namespace,
            "t_s": now,
            "state": self.lifecycle.state.value,
            "state_age_s": self.lifecycle.time_in_state(now),
            "task": self.task.telemetry(now),
            "px4": self._px4_dict(now),
            "pose": pose,
            "reference": ref,
            "error": err,
            "command": None
            if sp is None
            else {
                "path": self.cfg.control.command_path,
                "omega_sp_frd_rad_s": sp.omega_frd_rad_s,
                "thrust_norm": sp.thrust_norm,
                "motor_norm": sp.motor_norm,
            },
            "timing": {
                "control": self.control_timer.summary(),
                "planner": self.planner_timer.summary(),
            },
            "safety": {
                "level": self.decision.level,
                "flags": list(self.decision.flags),
                "last_event": next(
                    (
                        e["text"]
                        for e in reversed(self.events)
                        if e["kind"] in ("safety", "failsafe", "watchdog", "vehicle_failsafe")
                    ),
                    "",
                ),
                "watchdog_trips": self.watchdog.trips,
            },
            "mocap": {
                "age_s": mocap_age,
                "frozen": self.frozen.frozen,
                "accepted": None if ms is None else ms.accepted,
                "rejected": None if ms is None else ms.rejected_total,
                "latency_p50_ms": None if ms is None else ms.loop_latency_p50_s * 1e3,
            },
            "estimator": {
                "mode": health.mode,
                "healthy": health.ok,
                "position_std_m": health.position_std_m,
            },
            "planner": self.pipeline.planner.telemetry(),
        }

    def _mocap_stats(self, now: float) -> Any:
        """The ingest's statistics, recomputed at most once a second (percentiles)."""
        if self.ingest is None:
            return None
        if self._mocap_stats_cache is None or now - self._mocap_stats_cache[0] > 1.0:
            self._mocap_stats_cache = (now, self.ingest.stats())
        return self._mocap_stats_cache[1]

    def status(self, now: float) -> dict[str, Any]:
        msg = self.telemetry_message(now)
        est = self.pipeline.estimator
        st = est.stats
        ms = self._mocap_stats(now)
        msg.update(
            estimator_stats={k: getattr(st, k) for k in st.__dataclass_fields__},
            mocap_ingest=None
            if ms is None
            else {
                "received": ms.received,
                "accepted": ms.accepted,
                "rejected": ms.rejected,
                "queue_dropped": ms.queue_dropped,
                "loop_latency_p99_ms": ms.loop_latency_p99_s * 1e3,
            },
            counters={
                **self.counters,
                "setpoints_sent": self.link.setpoints_sent,
                "setpoint_errors": self.link.setpoint_errors,
                "mocap_sent": self.link.mocap_sent,
                "imu_received": self.link.imu_received,
                "outputs_clamped": self.guard.clamped_total,
                "frozen_detections": self.frozen.detections,
                "task_restarts": dict(self.task_restarts),
            },
            watchdog={
                "trips": self.watchdog.trips,
                "bound_s": self.watchdog.bound_s,
                "last_trip_silence_s": self.watchdog.last_trip_silence_s,
                "last_trip_result": self.watchdog.last_trip_result,
                "host_stalls": self.watchdog.host_stalls,
                "last_host_stall_s": self.watchdog.last_host_stall_s,
            },
            prearm=self._prearm(now) if not self.lifecycle.armed else [],
            events=list(self.events)[-20:],
            config={
                "source": self.cfg.source,
                "controller": self.cfg.control.controller,
                "command_path": self.cfg.control.command_path,
                "control_rate_hz": self.cfg.control.control_rate_hz,
                "planner_rate_hz": self.cfg.control.planner_rate_hz,
                "log_file": str(self.log_file) if self.log_file else None,
            },
        )
        return msg

    def _on_status_query(self, payload: bytes) -> str:
        return dumps(self.status(time.monotonic()))
