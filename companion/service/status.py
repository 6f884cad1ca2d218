"""The service's telemetry and status messages (pure): what the parts know, as the typed
records of :mod:`companion.records` (:class:`~companion.records.Telemetry`,
:class:`~companion.records.Status`; ``as_dict()`` is the JSON sent).

``<ns>/telemetry`` (20 Hz, :meth:`StatusBuilder.telemetry`, schema
``companion.telemetry/1``): ``state``, ``state_age_s``, ``task``, ``px4`` (connected,
armed, mode, landed, attitude/IMU ages, IMU rate, link delay, slow link; samples
``rejected`` at the ingest by stream and reason, ``data_bad_s``, ``imu_degraded``), ``pose`` (the
estimate), ``reference``, ``error``, ``command`` (the last setpoint sent), ``timing``
(control, planner: :class:`companion.service.timing.LoopTimer`; ``cpu``: the process'
percent of one core over the last second, whole and per thread,
:class:`companion.osthreads.CpuMeter`; ``overload``: the overload detector's level, late
share, sheds and handovers, :mod:`companion.service.overload`), ``safety`` (level, flags,
last safety event, watchdog trips), ``mocap`` (age, frozen, ingest counts, latency),
``estimator`` (mode, health, position 1-sigma), ``planner``, ``log`` (the flight log's
``state``: writing / stopped / failed, the stop ``reason``, messages ``dropped``).

``<ns>/status`` (a query, :meth:`StatusBuilder.status`) adds ``estimator_stats``,
``mocap_ingest``, ``mocap_source`` (the last record of ``companion mocap`` on
``mocap/<ns>/source`` with its ``age_s``, or ``null``: the lab's system streaming or
stalled, the body tracked or lost; telemetry's ``mocap.source`` is its brief),
``counters`` (with ``px4_rejected``, ``px4_clock``), ``queries``
(commands and status queries served and rate limited, per source), ``watchdog``,
``logging`` (the flight log in full:
:meth:`companion.log.process.FlightLogProcess.status`), ``prearm`` (the failing pre-arm checks on
the ground, ``[]`` when ready), ``events`` (the last 20, newest last: ``{"t_s", "kind",
"text"}``) and ``config`` (controller, command path, rates, log file, fence box, arm length).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from companion import frames
from companion.io.px4link.protocol import Px4Link
from companion.records import (
    CommandTelemetry,
    ConfigStatus,
    ErrorTelemetry,
    EstimatorTelemetry,
    LogStatus,
    MocapIngestStatus,
    MocapTelemetry,
    PoseTelemetry,
    Px4Telemetry,
    ReferenceTelemetry,
    SafetyTelemetry,
    Status,
    Telemetry,
    WatchdogStatus,
)
from companion.service.events import SAFETY_KINDS
from companion.service.flight import FlightDirector
from companion.service.lifecycle import STREAMING

STATUS_EVENTS = 20
MOCAP_STATS_EVERY_S = 1.0  # the ingest's percentiles are recomputed at most this often


class TimerSummary(Protocol):
    """A periodic task's timing (:class:`companion.service.timing.LoopTimer`)."""

    def summary(self, now_s: float | None = None) -> dict[str, Any]: ...


class WatchdogFigures(Protocol):
    """The setpoint watchdog's figures (:class:`companion.service.watchdog.SetpointWatchdog`)."""

    trips: int
    bound_s: float
    last_trip_silence_s: float
    last_trip_result: str
    host_stalls: int
    last_host_stall_s: float


class MocapStats(Protocol):
    """The mocap ingest's statistics (:class:`companion.io.mocap.MocapIngestStats`)."""

    @property
    def received(self) -> int: ...
    @property
    def accepted(self) -> int: ...
    @property
    def rejected(self) -> dict[str, int]: ...
    @property
    def rejected_total(self) -> int: ...
    @property
    def queue_dropped(self) -> int: ...
    @property
    def loop_latency_p50_s(self) -> float: ...
    @property
    def loop_latency_p99_s(self) -> float: ...


@dataclass
class LinkFigures:
    """What the runtime's link tasks measured (IMU rate, round trip) and counted."""

    imu_rate_hz: float = math.nan  # PX4 IMU samples received per second (last 2 s)
    delay_s: float = math.nan  # TIMESYNC round trip (or 2 x IMU lateness)
    mocap_forwarded: int = 0
    task_restarts: dict[str, int] = field(default_factory=dict)


class StatusBuilder:
    """Assembles telemetry and status from the service's parts (module docstring)."""

    def __init__(
        self,
        director: FlightDirector,
        *,
        link: Px4Link,
        figures: LinkFigures,
        control_timer: TimerSummary,
        planner_timer: TimerSummary,
        watchdog: WatchdogFigures,
        mocap_stats: Callable[[], MocapStats | None],
        log_file: Callable[[], Path | None],
        flightlog: Callable[[], LogStatus | None] = lambda: None,
        queries: Callable[[], dict[str, Any]] = dict,
        mocap_source: Callable[[float], dict[str, Any] | None] = lambda _now: None,
        cpu: Callable[[float], dict[str, Any]] = lambda _now: {},
    ) -> None:
        self.d = director
        self.link = link
        self.figures = figures
        self.control_timer = control_timer
        self.planner_timer = planner_timer
        self.watchdog = watchdog
        self._mocap_stats = mocap_stats
        self._log_file = log_file
        self._flightlog = flightlog  # companion.log.process.FlightLogProcess.status()
        self._queries = queries  # served / rate-limited queries per queryable (row 28)
        self._mocap_cache: tuple[float, MocapStats | None] | None = None
        self._mocap_source = mocap_source  # companion mocap's last record, with its age
        #: the process' CPU, whole and per thread (telemetry timing.cpu; issue 23): read by
        #: the shell (companion.osthreads.CpuMeter), this module stays pure
        self._cpu = cpu

    def mocap_stats(self, now: float) -> MocapStats | None:
        """The ingest's statistics, recomputed at most once a second (percentiles)."""
        if self._mocap_cache is None or now - self._mocap_cache[0] > MOCAP_STATS_EVERY_S:
            self._mocap_cache = (now, self._mocap_stats())
        return self._mocap_cache[1]

    def _px4(self, now: float) -> Px4Telemetry:
        d = self.d
        v = d.vehicle
        _, att_age, imu_age = d.inputs.ages(now)
        return Px4Telemetry(
            connected=v.connected,
            armed=v.armed,
            mode=v.flight_mode,
            landed=v.landed_state,
            attitude_age_s=att_age,
            imu_age_s=imu_age,
            imu_rate_hz=self.figures.imu_rate_hz,
            link_delay_s=self.figures.delay_s,  # TIMESYNC round trip (or 2 x IMU lateness)
            slow_link=d.slow_link.slow,  # rates path on attitude setpoints
            # samples dropped at the ingest, by stream and reason (fault row 26), and how
            # long the IMU or attitude has delivered only dropped ones
            rejected=self.link.px4_rejected,
            data_bad_s=self.link.px4_data_bad(now)[0],
            imu_degraded=d.imu_degraded,  # IMU bad: attitude setpoints, PX4 closes attitude
        )

    def telemetry(self, now: float) -> Telemetry:
        d = self.d
        est = d.last_estimate
        step = d.stream.last_step
        sp = d.stream.last_setpoint
        pose = ref = err = None
        if est is not None:
            pose = PoseTelemetry(
                t_s=est.t_s,  # the estimate's own time (monotonic s): scoring against truth
                p_enu_m=est.p_enu_m,
                v_enu_m_s=est.v_enu_m_s,
                q_enu_flu=est.quaternion(),
                rpy_deg=np.degrees(frames.euler_zyx_from_R(est.R_enu_flu)),
            )
        if step is not None and d.state in STREAMING:
            r = step.reference
            ref = ReferenceTelemetry(
                p_enu_m=r.p_enu_m, v_enu_m_s=r.v_enu_m_s, yaw_enu_rad=r.yaw_enu_rad
            )
            if est is not None:
                e = est.p_enu_m - r.p_enu_m
                err = ErrorTelemetry(p_enu_m=e, norm_m=float(np.linalg.norm(e)))
        health = d.inputs.health(now)
        ms = self.mocap_stats(now)
        log_status = self._flightlog()
        return Telemetry(
            ns=d.cfg.namespace,
            t_s=now,
            state=d.state.value,
            state_age_s=d.lifecycle.time_in_state(now),
            task=d.task.telemetry(now),
            px4=self._px4(now),
            pose=pose,
            reference=ref,
            error=err,
            command=None
            if sp is None
            else CommandTelemetry(
                path=d.cfg.control.command_path,
                omega_sp_frd_rad_s=sp.omega_frd_rad_s,
                thrust_norm=sp.thrust_norm,
                torque_norm_frd=sp.torque_norm_frd,
            ),
            timing={
                "control": self.control_timer.summary(),
                "planner": self.planner_timer.summary(),
                # percent of one core over the last second: the process, and per thread
                # (main = the loop, mavsdk-N = MAVSDK's core, zenoh-* and rx-N = Zenoh)
                "cpu": self._cpu(now),
                # the overload detector: level, late share, sheds, handovers
                "overload": d.overload.summary(now),
            },
            safety=SafetyTelemetry(
                level=d.decision.level,
                flags=list(d.decision.flags),
                last_event=d.events.last_text(SAFETY_KINDS),
                watchdog_trips=self.watchdog.trips,
            ),
            mocap=MocapTelemetry(
                age_s=d.pipeline.estimator.age_of_last_mocap_s(now),
                frozen=d.inputs.frozen.frozen,
                # the sample stamp (monotonic s) at which the frozen detector fired
                frozen_since_s=d.inputs.frozen.frozen_since_s,
                accepted=None if ms is None else ms.accepted,
                rejected=None if ms is None else ms.rejected_total,
                latency_p50_ms=None if ms is None else ms.loop_latency_p50_s * 1e3,
                # companion mocap's word on the lab's system (None: no bridge reports)
                source=_source_brief(self._mocap_source(now)),
            ),
            estimator=EstimatorTelemetry(
                mode=health.mode, healthy=health.ok, position_std_m=health.position_std_m
            ),
            planner=d.pipeline.planner.telemetry(),
            log=None if log_status is None else log_status.brief(),
        )

    def status(self, now: float) -> Status:
        d = self.d
        st = d.pipeline.estimator.stats
        ms = self.mocap_stats(now)
        wd = self.watchdog
        log_file = self._log_file()
        link_counts = self.link.counts
        return Status(
            telemetry=self.telemetry(now),
            estimator_stats={k: getattr(st, k) for k in st.__dataclass_fields__},
            mocap_source=self._mocap_source(now),
            mocap_ingest=None
            if ms is None
            else MocapIngestStatus(
                received=ms.received,
                accepted=ms.accepted,
                rejected=ms.rejected,
                queue_dropped=ms.queue_dropped,
                loop_latency_p99_ms=ms.loop_latency_p99_s * 1e3,
                # the key subscribed to; format rmw_zenoh: sequence gaps, ROS publishers
                key=getattr(ms, "key", ""),
                seq_lost=getattr(ms, "seq_lost", 0),
                seq_repeated=getattr(ms, "seq_repeated", 0),
                ros_publishers=getattr(ms, "publishers", None),
            ),
            counters={
                **d.counters,
                "mocap_frozen_dropped": d.inputs.frozen_dropped,
                "mocap_forwarded": self.figures.mocap_forwarded,
                "setpoints_sent": link_counts.setpoints_sent,
                "setpoint_errors": link_counts.setpoint_errors,
                "mocap_sent": link_counts.mocap_sent,
                "imu_received": link_counts.imu_received,
                "imu_rejected": dict(self.link.imu_rejected),
                "px4_rejected": self.link.px4_rejected,
                "px4_clock": dict(self.link.stamp_events),
                "outputs_clamped": d.stream.guard.clamped_total,
                "frozen_detections": d.inputs.frozen.detections,
                "task_restarts": dict(self.figures.task_restarts),
            },
            watchdog=WatchdogStatus(
                trips=wd.trips,
                bound_s=wd.bound_s,
                last_trip_silence_s=wd.last_trip_silence_s,
                last_trip_result=wd.last_trip_result,
                host_stalls=wd.host_stalls,
                last_host_stall_s=wd.last_host_stall_s,
            ),
            prearm=d.prearm(now) if not d.lifecycle.armed else [],
            events=d.events.last(STATUS_EVENTS),
            logging=self._flightlog(),
            queries=self._queries(),
            config=ConfigStatus(
                source=d.cfg.source,
                vehicle=d.cfg.vehicle.name,
                controller=d.cfg.control.controller,
                command_path=d.cfg.control.command_path,
                control_rate_hz=d.cfg.control.control_rate_hz,
                planner_rate_hz=d.cfg.control.planner_rate_hz,
                log_file=str(log_file) if log_file else None,
                # the ground's 3-D view (companion foxglove): fence box, body size
                fence_min_enu_m=d.cfg.safety.fence_min_enu_m,
                fence_max_enu_m=d.cfg.safety.fence_max_enu_m,
                arm_length_m=d.cfg.vehicle.arm_length_m,
                px4_link=d.cfg.px4.link,
            ),
        )


def _source_brief(rec: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """Telemetry's view of the mocap bridge's last record: the system, its state, the age."""
    if rec is None:
        return None
    return {k: rec.get(k) for k in ("system", "state", "fps", "age_s", "error") if k in rec}
