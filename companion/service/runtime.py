"""The companion service's runtime: wiring and supervision (``companion run``).

Every flight decision is made by the :class:`~companion.service.flight.FlightDirector`
(pure); commands are decided by :mod:`companion.service.commands` and status assembled by
:mod:`companion.service.status`. This module owns the I/O and the clock: it opens the
Zenoh session and the MAVSDK link, hands every input to the director on the asyncio loop
with the time it happened, hands the director's PX4 actions to
:mod:`companion.service.px4_actions`, and supervises the tasks. Architecture (one event loop, a few
threads that never run service logic)::

    Zenoh thread --(call_soon_threadsafe)--> mocap ingest --> inputs -> estimator, PX4 (forward)
    MAVSDK thread --(batched handoff)------> IMU          --> inputs -> estimator
    MAVSDK thread --(slot)-----------------> PX4 attitude --> pre-arm and safety checks
    MAVSDK thread --(call_soon_threadsafe)-> PX4 mode, armed, landed, reboot --> director
    Zenoh thread --(call_soon_threadsafe)--> commands, status (answered on the loop)

    supervised tasks on the loop:
      control   director.control: estimate -> controller -> PX4 boundary -> guard -> MAVSDK
                setpoint; kicks the setpoint watchdog, pings systemd. trigger = "mocap"
                (default): run inside each fused mocap sample's delivery (120 Hz), on the
                100 Hz clock while mocap is late (EventTicker); "clock": 100 Hz deadlines
      planner    50 Hz  director.plan: MPC step (half a control period out of phase)
      safety     50 Hz  director.safety: the supervisor's rules and what they do
      mission    50 Hz  director.mission: the lifecycle's progress, arrival, landing
      telemetry  20 Hz  <ns>/telemetry JSON
      link        5 Hz  PX4 link upkeep (message rates after a reboot)
      link_delay 20 Hz  TIMESYNC round trip -> director (the slow-link switch)
      flightlog   1 Hz  watches the flight-log process
      mocap             the Zenoh subscriber's lifetime
    threads: setpoint watchdog (commands Hold through MAVSDK's blocking API when the
             control loop is silent), MAVSDK's and Zenoh's own; the flight-log writer is
             a process of its own (companion.log.process)

A task that raises is logged, the director puts the vehicle in a safe state (PX4 Hold,
then Land, when it was flying) and the task is restarted after one second. Requests to
PX4 (arm, offboard start, hold, land, disarm, kill) run as short-lived "action" tasks, so
no loop iteration ever waits for the vehicle.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import math
import signal
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import zenoh

from companion.io.commands import QueryServer, cmd_key, status_key
from companion.io.jsonfmt import dumps
from companion.io.mocap import (
    MocapIngest,
    MocapIngestStats,
    MocapSourceWatch,
    realtime_minus_monotonic_s,
)
from companion.io.px4 import Setpoint, StampLimits, actuator_path_refusal
from companion.io.px4link.mavsdk_ingest import IngestLimits
from companion.io.px4link.mavsdk_link import MavsdkLink, route_mavsdk_logs
from companion.io.px4link.protocol import Px4Link
from companion.io.ratelimit import Decimator, Verdict
from companion.io.rmw_session import OdometryPublisher
from companion.io.rmw_zenoh import ros_namespace_for
from companion.io.telemetry import TelemetryPublisher
from companion.io.zenoh_session import session_config
from companion.log.process import FlightLogProcess
from companion.log.writer import LogLimits, log_path
from companion.osthreads import CpuMeter, name_python_threads
from companion.pipeline import ControlPipeline
from companion.records import LogRecord, MocapRecord, ModeRecord, SessionRecord, TimingRecord
from companion.service.commands import CommandHandler, query_limiters
from companion.service.config import ServiceConfig
from companion.service.events import WARNING_KINDS, EventLog
from companion.service.flight import FlightDirector
from companion.service.inputs import Inputs
from companion.service.lifecycle import Transition
from companion.service.px4_actions import Px4Actions
from companion.service.status import LinkFigures, StatusBuilder
from companion.service.timing import EventTicker, LoopTimer, run_periodic
from companion.service.watchdog import SetpointWatchdog, SystemdNotifier
from companion.types import ImuSample, MocapSample

log = logging.getLogger("companion.service")

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_NO_AUTOPILOT = 3
EXIT_CONFIG = 78  # a setting this PX4 cannot fly (the key is named)

SUPERVISOR_RATE_HZ = 50.0
MISSION_RATE_HZ = 50.0
TASK_RESTART_DELAY_S = 1.0
SWITCH_INTERVAL_S = 0.001
#: trigger = "mocap": two ticks at least this fraction of a control period apart
MIN_TICK_SPACING_OF_PERIOD = 0.5
LINK_DELAY_PERIOD_S = 0.05  # TIMESYNC at 20 Hz
IMU_RATE_WINDOW_S = 2.0  # the IMU rate is measured over this; below half: ask again
IMU_RATE_REQUEST_EVERY_S = 5.0


def zenoh_config(cfg: ServiceConfig) -> zenoh.Config:
    """The service's Zenoh session config: ``[zenoh] mode`` (peer, or client of a router),
    the configured endpoints (on top of ``[zenoh] config_file`` when one is given;
    :func:`companion.io.zenoh_session.session_config`)."""
    z = cfg.zenoh
    return session_config(
        z.mode,
        listen=z.listen,
        connect=z.connect,
        config_file=z.config_file,
        connect_timeout_s=z.connect_timeout_s if z.mode == "client" else None,
    )


def ingest_limits(cfg: ServiceConfig) -> IngestLimits:
    """What PX4's samples must be to pass (``[mavlink] imu_*``, ``px4_*``), on either link."""
    m = cfg.mavlink
    return IngestLimits(
        imu_gyro_max_rad_s=m.imu_gyro_max_rad_s,
        imu_accel_max_m_s2=m.imu_accel_max_m_s2,
        stamps=StampLimits(m.px4_stamp_max_jump_s, m.px4_stamp_confirm_samples),
        quat_norm_tolerance=m.px4_quat_norm_tolerance,
        position_max_m=m.px4_position_max_m,
        velocity_max_m_s=m.px4_velocity_max_m_s,
        frozen_check=m.px4_frozen_check,
    )


def make_link(cfg: ServiceConfig) -> Px4Link:
    """The PX4 link ``[px4] link`` names: MAVSDK on ``[mavlink] url``, or PX4's Zenoh bridge
    (:class:`companion.io.px4link.zenoh_link.ZenohLink`; its session is the service's
    unless ``[px4] zenoh_listen`` / ``zenoh_connect`` give it one of its own, and PX4's
    version and parameters are read over ``[mavlink] url`` unless
    ``[px4] params_over_mavlink`` is false)."""
    m, path = cfg.mavlink, cfg.control.command_path
    if cfg.px4.link == "zenoh":
        from companion.io.px4link.mavsdk_params import MavlinkParams
        from companion.io.px4link.zenoh_link import ZenohLink
        from companion.io.zenoh_session import peer_config

        p = cfg.px4
        return ZenohLink(
            domain_id=p.zenoh_domain_id,
            namespace=p.zenoh_namespace,
            own_session=(
                peer_config(listen=p.zenoh_listen, connect=p.zenoh_connect)
                if p.own_session
                else None
            ),
            imu_rate_hz=m.imu_rate_for(path),
            command_timeout_s=m.command_timeout_s,
            mocap_forward=m.mocap_forward != "off",
            limits=ingest_limits(cfg),
            params=MavlinkParams(m.url) if p.params_over_mavlink else None,
        )
    return MavsdkLink(
        m.url,
        imu_rate_hz=m.imu_rate_for(path),
        attitude_rate_hz=m.attitude_rate_hz,
        command_timeout_s=m.command_timeout_s,
        mocap_forward=m.mocap_forward,
        limits=ingest_limits(cfg),
    )


def autopilot_name(cfg: ServiceConfig) -> str:
    """Where the service looks for PX4 (for messages)."""
    if cfg.px4.link == "zenoh":
        ns = f", namespace {cfg.px4.zenoh_namespace}" if cfg.px4.zenoh_namespace else ""
        return f"PX4's Zenoh bridge (domain {cfg.px4.zenoh_domain_id}{ns}: no vehicle_status)"
    return cfg.mavlink.url


class Service:
    """The companion service (see the module docstring). ``await Service(cfg).run()``."""

    def __init__(self, cfg: ServiceConfig) -> None:
        self.cfg = cfg
        c, s = cfg.control, cfg.safety
        pipeline = ControlPipeline(
            cfg.vehicle,
            cfg.gains,
            cfg.planner,
            cfg.estimator,
            controller=c.controller,
            path=c.command_path,
        )
        self.link: Px4Link = make_link(cfg)
        self.inputs = Inputs(pipeline.estimator, s, self.link)
        self.watchdog = SetpointWatchdog(
            s.setpoint_watchdog_s,
            self.link.hold_blocking,
            stall_grace_s=s.setpoint_watchdog_stall_grace_s,
        )
        self.notifier = SystemdNotifier(cfg.systemd_notify)
        self.events = EventLog(sink=self._on_event)
        self.px4 = Px4Actions(cfg, self.link, self.events, self._spawn)
        self.director = FlightDirector(
            cfg,
            pipeline,
            self.inputs,
            events=self.events,
            act=self.px4.act,
            send=self._send,
            log=self._record,
            effectors=self,
        )
        self.px4.listener = self.director
        self.commands = CommandHandler(self.director)
        self.control_timer = LoopTimer(1.0 / c.control_rate_hz)
        #: [control] trigger = "mocap": the controller runs inside each fused sample's
        #: delivery, on the clock while mocap is late (None: on the clock alone)
        self.ticker: EventTicker | None = None
        if c.trigger == "mocap":
            self.ticker = EventTicker(
                1.0 / c.control_rate_hz,
                self._control_tick,
                self.control_timer,
                min_spacing_s=MIN_TICK_SPACING_OF_PERIOD / c.control_rate_hz,
            )
        self.planner_timer = LoopTimer(1.0 / c.planner_rate_hz)
        self.figures = LinkFigures()
        #: poses forwarded to PX4 at most [mavlink] mocap_forward_max_hz (PX4 asks 30-50 Hz)
        self._forward = Decimator(cfg.mavlink.mocap_forward_max_hz)
        self.flightlog: FlightLogProcess | None = None
        self.log_file: Path | None = None
        self.session: Any = None
        self.ingest: MocapIngest | None = None
        self.mocap_source: MocapSourceWatch | None = None  # companion mocap's reports
        self.telemetry: TelemetryPublisher | None = None
        self.odometry: OdometryPublisher | None = None  # [ros2] publish_odometry
        self.status = StatusBuilder(
            self.director,
            link=self.link,
            figures=self.figures,
            control_timer=self.control_timer,
            planner_timer=self.planner_timer,
            watchdog=self.watchdog,
            mocap_stats=self._ingest_stats,
            log_file=lambda: self.log_file,
            flightlog=lambda: None if self.flightlog is None else self.flightlog.status(),
            queries=self._query_stats,
            mocap_source=lambda now: (
                None if self.mocap_source is None else self.mocap_source.snapshot(now)
            ),
            cpu=CpuMeter().summary,
        )
        self._servers: list[QueryServer] = []
        self._stop = asyncio.Event()
        self._tasks: dict[str, asyncio.Task[None]] = {}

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
        # back from a busy thread (MAVSDK's callbacks, Zenoh's) waits up to the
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
            session = _session_record(cfg, time.monotonic())
            self.flightlog = FlightLogProcess(  # the writer in a process of its own
                self.log_file,
                flush_interval_s=cfg.log.flush_interval_s,
                limits=LogLimits.from_mb(
                    max_file_mb=cfg.log.max_file_mb,
                    max_total_mb=cfg.log.max_total_mb,
                    when_full=cfg.log.when_full,
                    min_free_mb=cfg.log.min_free_mb,
                    retry_s=cfg.log.retry_s,
                ),
                metadata=session.metadata(),
            )
            self.flightlog.start()
            self._record(session)
        self.ingest = MocapIngest(
            self.session, cfg.mocap, on_sample=self._on_mocap, ros_namespace=ros_namespace_for(ns)
        )
        self.mocap_source = MocapSourceWatch(self.session, ns)
        self.telemetry = TelemetryPublisher(self.session, ns)
        self.telemetry.start()
        if cfg.ros2.publish_odometry:
            self.odometry = OdometryPublisher(self.session, cfg.ros2, ns)
            log.info("odometry to ROS 2 (rmw_zenoh) on %s", self.odometry.key)
        # rate limits per source, answered on Zenoh's thread (fault row 28)
        cmd_limit, status_limit = query_limiters(cfg.commands, time.monotonic())
        for srv in (
            QueryServer(
                self.session,
                cmd_key(ns),
                self._on_command_query,
                limiter=cmd_limit,
                limited_reply=self.commands.rate_limited_reply,
                on_limited=lambda src, v: self._on_query_limited("commands", src, v),
            ),
            QueryServer(
                self.session,
                status_key(ns),
                self._on_status_query,
                limiter=status_limit,
                reuse_last_reply=True,
                on_limited=lambda src, v: self._on_query_limited("status queries", src, v),
            ),
        ):
            srv.start()
            self._servers.append(srv)
        self.watchdog.start()
        self.link.on_imu = self._on_imu
        self.link.on_change = self._on_vehicle_change
        if cfg.px4.link == "zenoh" and not cfg.px4.own_session:
            from companion.io.px4link.zenoh_link import ZenohLink

            assert isinstance(self.link, ZenohLink)
            self.link.session = self.session  # PX4's bridge on the service's own session
        self.events.add(
            "start",
            f"namespace {ns}, {cfg.control.controller}/{cfg.control.command_path}",
            time.monotonic(),
        )
        # the mocap ingest and telemetry run while we wait for the autopilot
        self._spawn("mocap", self.ingest.run)
        self._spawn("telemetry", self._telemetry_loop)
        if self.odometry is not None:
            self._spawn("odometry", self._odometry_loop)
        self._spawn("flightlog", self._flightlog_loop)
        connect = asyncio.ensure_future(self.link.connect(cfg.mavlink.connect_timeout_s))
        stop_wait = asyncio.ensure_future(self._stop.wait())
        done, _ = await asyncio.wait({connect, stop_wait}, return_when=asyncio.FIRST_COMPLETED)
        if stop_wait in done:
            connect.cancel()
            return EXIT_OK
        stop_wait.cancel()
        if not connect.result():
            self.events.add(
                "error",
                f"no autopilot on {autopilot_name(cfg)} within {cfg.mavlink.connect_timeout_s} s",
                time.monotonic(),
            )
            return EXIT_NO_AUTOPILOT
        why = actuator_path_refusal(
            cfg.control.command_path,
            self.link.autopilot_version,
            cfg.px4.link,
            nonpx4_test_mode=cfg.debug.nonpx4_actuator_path,
        )
        if why:
            log.error("%s", why)
            self.events.add("error", why, time.monotonic())
            return EXIT_CONFIG
        # a restarted service must not take over a flying vehicle: know `armed` first
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.link.armed_known.wait(), 2.0)
        self.director.connected(bool(self.link.armed), time.monotonic())
        self._spawn("px4_setup", self.px4.px4_setup)
        # What exists now (modules, the link, controller, planner matrices) lives as long as
        # the service: frozen out of the collector's sight, a full collection no longer walks
        # it inside a control period (gen-2 pauses of 41-68 ms were measured in a hover)
        gc.collect()
        gc.freeze()
        name_python_threads()  # for top -H and benchmarks.latency (companion.osthreads)
        c = cfg.control
        ticker = self.ticker
        if ticker is not None:
            self._spawn("control", ticker.run)
        else:
            self._spawn(
                "control",
                lambda: run_periodic(
                    1.0 / c.control_rate_hz, self._control_tick, self.control_timer
                ),
            )
        d = self.director
        self._spawn(
            "planner",
            lambda: run_periodic(
                1.0 / c.planner_rate_hz,
                lambda _dl, now, _m: d.plan(now),
                self.planner_timer,
                phase_s=0.5 / c.control_rate_hz,
            ),
        )
        self._spawn(
            "safety",
            lambda: run_periodic(
                1.0 / SUPERVISOR_RATE_HZ,
                lambda _dl, now, _m: d.safety(now),
                LoopTimer(1.0 / SUPERVISOR_RATE_HZ),
                phase_s=0.25 / c.control_rate_hz,
            ),
        )
        self._spawn(
            "mission",
            lambda: run_periodic(
                1.0 / MISSION_RATE_HZ,
                lambda _dl, now, _m: d.mission(now),
                LoopTimer(1.0 / MISSION_RATE_HZ),
                phase_s=0.75 / c.control_rate_hz,
            ),
        )
        self._spawn("link", self._link_loop)
        self._spawn("link_delay", self._link_delay_loop)
        self.notifier.ready(f"connected, {d.state.value}")
        await self._stop.wait()
        return EXIT_OK

    async def _shutdown(self) -> None:
        self.notifier.stopping()
        if self.director.stopping(time.monotonic()):
            # stopped (SIGTERM) while flying: PX4 Hold (stops MAVSDK's re-sending), then Land
            with contextlib.suppress(Exception):
                await self.link.offboard_stop()
            with contextlib.suppress(Exception):
                await self.link.land()
        for t in list(self._tasks.values()) + list(self.px4.running):
            t.cancel()
        for t in list(self._tasks.values()) + list(self.px4.running):
            with contextlib.suppress(BaseException):
                await t
        self.watchdog.stop()
        self.link.close()
        if self.ingest is not None:
            with contextlib.suppress(Exception):
                await self.ingest.close()
        if self.mocap_source is not None:
            self.mocap_source.close()
        for srv in self._servers:
            srv.close()
        if self.telemetry is not None:
            self.telemetry.close()
        if self.odometry is not None:
            self.odometry.close()
        if self.flightlog is not None:
            self._record(ModeRecord.event(time.monotonic(), "", "stopped", "service stopped"))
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
        restarts = self.figures.task_restarts
        while not self._stop.is_set():
            try:
                await fn()
                return
            except asyncio.CancelledError:
                raise
            except Exception as exc:
                log.exception("task %s died", name)
                restarts[name] = restarts.get(name, 0) + 1
                now = time.monotonic()
                self.events.add("task_failed", f"{name}: {type(exc).__name__}: {exc}", now)
                self.director.failsafe(f"task {name} died: {type(exc).__name__}: {exc}", now)
                await asyncio.sleep(TASK_RESTART_DELAY_S)

    # --- what the director asks of the world (its PX4 actions: companion.service.px4_actions)

    def _send(self, sp: Setpoint) -> bool:
        """One setpoint to PX4, through the setpoint watchdog's gate."""
        link = self.link
        return self.watchdog.send(lambda: link.send(sp))

    def _record(self, rec: LogRecord) -> None:
        """One typed record into the flight log (:mod:`companion.records`); without a log,
        nothing more is done with it."""
        # shedding load (companion.service.overload): one in N per-tick records
        if self.flightlog is not None and self.director.overload.keep_record(rec.TOPIC):
            self.flightlog.write(rec.TOPIC, rec.t_s, rec.as_dict())

    def _on_event(self, kind: str, text: str, t_s: float) -> None:
        log.log(logging.WARNING if kind in WARNING_KINDS else logging.INFO, "%s: %s", kind, text)
        self._record(ModeRecord.event(t_s, kind, text))

    # --- what the director's states switch (companion.service.director.context.Effectors)

    def arm_watchdog(self) -> None:
        self.watchdog.arm()

    def disarm_watchdog(self) -> None:
        self.watchdog.disarm()

    def expect_motion(self, flying: bool) -> None:
        # in the air: a PX4 sample repeating its stream's last values exactly is frozen
        self.link.motion_expected = flying

    def state_entered(self, tr: Transition) -> None:
        log.info("state %s -> %s (%s)", tr.old.value, tr.new.value, tr.reason)
        self.notifier.status(tr.new.value)

    # =========================================================================================
    # inputs (on the loop)
    # =========================================================================================

    def _on_mocap(self, sample: MocapSample) -> None:
        if self.director.overload.relaying:  # handed over while starved: PX4's EKF first
            if self._forward.due(sample.t_s) and self.link.send_mocap(sample):
                self.figures.mocap_forwarded += 1
            return
        now = time.monotonic()
        d = self.director
        r = self.inputs.on_mocap(sample, airborne=d.airborne())
        if r.reset:
            self.link.bump_reset_counter()  # tell PX4 the vision frame jumped
            d.on_estimator_reset(r.reset_jump_m, now)
        if r.fused:
            if self.ticker is not None:  # the setpoint first, then the pose to PX4
                self.ticker.fire(now)
            if self._forward.due(sample.t_s) and self.link.send_mocap(sample):
                self.figures.mocap_forwarded += 1
        if self.flightlog is not None:  # a record per sample: built only to be logged
            self._record(
                MocapRecord(
                    t_s=sample.t_s,
                    t_arrival_s=now,
                    p_enu_m=sample.p_enu_m,
                    q_enu_flu=sample.q_enu_flu,
                    used=r.fused,
                )
            )

    def _on_imu(self, sample: ImuSample) -> None:
        self.inputs.on_imu(sample)

    def _on_vehicle_change(self, name: str, value: Any) -> None:
        self.director.on_vehicle_change(name, value, time.monotonic())

    def _on_command_query(self, payload: bytes) -> str:
        return self.commands.handle(payload, time.monotonic()).to_json()

    def _on_query_limited(self, what: str, source: str, v: Verdict) -> None:
        """A source went over its rate limit (once per episode; each query is counted)."""
        c = self.cfg.commands
        rate = c.rate_hz if what == "commands" else c.status_rate_hz
        limit = "from all sources" if v.limit == "total" else f"over {rate:g}/s"
        self.events.add(
            "command",
            f"{what} from {source} rate limited ({limit}): each answered at once, not "
            "executed; counted in status.queries",
            time.monotonic(),
        )

    def _query_stats(self) -> dict[str, Any]:
        """Queries served and rate limited, per queryable (the status' ``queries``)."""
        return {
            s.key.rsplit("/", 1)[-1]: {
                "served": s.served,
                "limited": s.limited,
                "dropped": s.dropped,
                "limits": s.limit_stats(),
            }
            for s in self._servers
        }

    def _on_status_query(self, payload: bytes) -> str:
        return dumps(self.status.status(time.monotonic()).as_dict())

    def _ingest_stats(self) -> MocapIngestStats | None:
        return None if self.ingest is None else self.ingest.stats()

    # =========================================================================================
    # periodic tasks
    # =========================================================================================

    def _control_tick(self, deadline: float, now: float, missed: int) -> None:
        self.watchdog.kick()
        self.notifier.watchdog(now)
        debug = self.commands.debug
        if debug.stall_s > 0.0:  # debug hook: a stalled controller (blocks the loop)
            stall, debug.stall_s = debug.stall_s, 0.0
            self.events.add("debug", f"control loop stalls {stall} s", now)
            time.sleep(stall)
        if debug.raise_next:
            debug.raise_next = False
            raise RuntimeError("debug-raise: injected exception in the control task")
        c0 = time.perf_counter()
        wd = self.watchdog
        if wd.tripped:
            self.director.watchdog_tripped(
                wd.last_trip_silence_s, wd.last_trip_result, wd.last_trip_s, now
            )
        self.director.control(now)
        self.director.control_timing(deadline, now, missed)  # the overload detector
        if self.flightlog is not None:  # a record per tick: built only to be logged
            self._record(
                TimingRecord(
                    t_s=now,
                    lateness_s=now - deadline,
                    missed=missed,
                    compute_s=time.perf_counter() - c0,
                )
            )

    async def _telemetry_loop(self) -> None:
        period = 1.0 / self.cfg.telemetry.rate_hz
        nxt = time.monotonic()
        while True:
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
            now = time.monotonic()
            # shedding load: at [overload] telemetry_rate_hz (companion.service.overload)
            if self.telemetry is not None and self.director.overload.telemetry_due(now):
                self.telemetry.publish(self.status.telemetry(now))

    async def _odometry_loop(self) -> None:
        """``[ros2] publish_odometry``: the latest estimate as nav_msgs/msg/Odometry at
        ``rate_hz`` (companion.io.rmw_session.OdometryPublisher). An output to ROS tools:
        its errors are logged, never raised (a dead supervised task means a failsafe)."""
        odo = self.odometry
        if odo is None:
            return
        period = 1.0 / self.cfg.ros2.rate_hz
        nxt = time.monotonic()
        failed = False
        while True:
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
            try:
                odo.publish(self.director.last_estimate, realtime_minus_monotonic_s())
                failed = False
            except Exception:
                if not failed:
                    log.exception("odometry publish failed")
                failed = True

    async def _link_loop(self) -> None:
        """PX4 forgets requested message rates when it reboots (or a request was lost):
        re-request them when the IMU arrives at less than half the configured rate."""
        # arrivals, accepted or not: a stream the ingest rejects (fault row 26) still comes
        last_n, last_t, last_request = self.link.counts.imu_arrived, time.monotonic(), -math.inf
        while True:
            await asyncio.sleep(IMU_RATE_WINDOW_S)
            now = time.monotonic()
            n = self.link.counts.imu_arrived
            rate = (n - last_n) / (now - last_t)
            last_n, last_t = n, now
            self.figures.imu_rate_hz = rate
            if (
                self.link.connected
                and rate < 0.5 * self.link.imu_rate_hz
                and now - last_request > IMU_RATE_REQUEST_EVERY_S
            ):
                last_request = now
                self.events.add(
                    "link", f"IMU at {rate:.0f} Hz: requesting message rates again", now
                )
                await self.link.request_rates()

    async def _link_delay_loop(self) -> None:
        """TIMESYNC at 20 Hz; the round trip (or twice PX4's IMU lateness) goes to the
        director's slow-link switch (``[control] slow_link_*``, fault row 12)."""
        while True:
            await asyncio.sleep(LINK_DELAY_PERIOD_S)
            if not self.link.connected:
                continue
            self.link.send_timesync()
            rtt, imu = self.link.rtt_s, self.link.imu_delay_s
            delay = max(x for x in (rtt, 2.0 * imu, 0.0) if math.isfinite(x))
            self.figures.delay_s = delay
            self.director.on_link_delay(delay, time.monotonic())

    async def _flightlog_loop(self) -> None:
        """Watches the flight-log writer (1 Hz; companion.log.writer): an event when logging
        stops (disk full, a cap, a write error: the writer retries), resumes, or the writer
        process dies. The vehicle flies on in every case; ``status`` has ``logging``."""
        last = "writing"
        while True:
            await asyncio.sleep(1.0)
            fl = self.flightlog
            if fl is None:
                continue
            st = fl.status()
            state = st.state
            if state != last:
                now = time.monotonic()
                if state == "stopped":
                    self.events.add("error", f"flight log stopped: {st.reason}", now)
                elif state == "failed":
                    self.events.add("error", f"flight log writer died: {st.reason}", now)
                elif state == "writing" and last == "stopped":
                    self.events.add(
                        "log",
                        f"flight log resumed in {Path(str(st.file)).name} "
                        f"({st.dropped_stopped} messages lost while stopped)",
                        now,
                    )
            last = state


def _session_record(cfg: ServiceConfig, t_s: float) -> SessionRecord:
    """The flight log's ``/session`` (also each file's ``session`` metadata)."""
    return SessionRecord(
        t_s=t_s,
        namespace=cfg.namespace,
        controller=cfg.control.controller,
        command_path=cfg.control.command_path,
        vehicle=cfg.vehicle.name,
        config=cfg.source,
        start_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        # the log's Foxglove scene (companion.foxglove_msgs): fence box, body
        fence_min_enu_m=dumps(cfg.safety.fence_min_enu_m),
        fence_max_enu_m=dumps(cfg.safety.fence_max_enu_m),
        arm_length_m=repr(cfg.vehicle.arm_length_m),
    )
