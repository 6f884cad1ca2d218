"""The vehicle link: PX4 through MAVSDK-Python 4.1, used from one asyncio loop.

*Longer than the project's ~600 lines on purpose:* one class owns every MAVSDK object and
every handoff between MAVSDK's thread and the loop (locks, queues, wake-ups); split, the
thread rules would be spread over several files. Its pure parts live elsewhere: the PX4
conversions and input checks in :mod:`companion.io.px4`.

Which MAVSDK API, by measurement (``.venv/bin/python -m benchmarks.mavsdk_api``, 100 Hz
rate setpoints for 10 s to a pymavlink vehicle in another process, 2-core VM):

=================  ========  ===================  ===================  =================
variant            client    latency deadline ->  setpoint call on     loop lateness
                   CPU       arrival p50 / p99    the loop p50 / max   p99
=================  ========  ===================  ===================  =================
sync, on the loop  1.8 %     0.14 / 0.94 ms       26 us / 3.8 ms       2.2 ms
sync, own thread   2.4 %     0.22 / 1.11 ms       12 us / 0.06 ms      2.3 ms
asyncio API        3.6 %     0.23 / 1.25 ms       254 us / 5.4 ms      2.3 ms
=================  ========  ===================  ===================  =================

(The p99 and max figures are this VM's scheduling floor, docs/facts.md.) The asyncio API
(``mavsdk.asyncio``) sends each setpoint through ``loop.run_in_executor``: twice the CPU
and more latency for nothing, since ``set_attitude_rate`` never waits for the vehicle (it
encodes and sends one datagram; MAVSDK's own thread re-sends it every 50 ms). So the
service uses the **sync API**:

* setpoints (:meth:`VehicleLink.send`) and mocap forwarding (:meth:`send_mocap`) are
  called directly on the loop: fire-and-forget sends, 26 us (actuator setpoints also
  through MavlinkDirect: see :meth:`VehicleLink._send_actuators`);
* everything that waits for an answer (arm, disarm, kill, mode changes, message rates) uses
  MAVSDK's ``*_async(callback)`` variants: nothing blocks, the callback resolves an
  asyncio future through ``loop.call_soon_threadsafe``, bounded by ``command_timeout_s``;
* subscriptions use sync callbacks (MAVSDK's thread) that only check, convert and hand
  over: the IMU in batches (one loop wake-up per batch), the attitude and PX4's local
  position into slots read by the loop, state changes (mode, armed, landed, connection)
  with ``call_soon_threadsafe``. No callback ever calls MAVSDK (a blocking call there
  deadlocks MAVSDK's callback thread, docs/facts.md);
* every sample of HIGHRES_IMU, ATTITUDE_QUATERNION and LOCAL_POSITION_NED is checked where
  it enters (fault row 26, :mod:`companion.io.px4`: finite, in range, a unit quaternion,
  stamps that neither go back nor jump, not frozen in flight); a rejected one is counted
  by stream and reason (:attr:`VehicleLink.px4_rejected`) and never reaches the slots or
  the estimator, and :meth:`VehicleLink.px4_data_bad` says how long the IMU or attitude
  has delivered only rejected samples (the safety supervisor holds, then lands, on it).
  What MAVSDK does to them (its ``telemetry_impl.cpp``): no unit conversion of HIGHRES_IMU
  (``timestamp_us = time_usec``), ATTITUDE_QUATERNION's ``time_boot_ms`` times 1000 as
  ``timestamp_us``, and LOCAL_POSITION_NED without its stamp; ``attitude_quaternion`` is
  fed by ATTITUDE_QUATERNION only (ATTITUDE fills MAVSDK's Euler angles);
* the *blocking* calls exist only for the setpoint watchdog's own thread
  (:meth:`hold_blocking`), which must work while the loop is stalled.

Frames and units: every conversion (attitude and HIGHRES_IMU in, setpoints and mocap
poses out) is done by the PX4 boundary, :mod:`companion.io.px4`; this module only moves
its values through MAVSDK.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from companion.io import px4
from companion.io.px4 import (
    STAMP_OK,
    STAMP_REANCHOR,
    STAMP_RESTART,
    Px4Attitude,
    Px4LocalPosition,
    Setpoint,
    SetpointKind,
    StampLimits,
    StreamCheck,
)
from companion.types import ImuSample, MocapSample

log = logging.getLogger(__name__)
_mavsdk_log = logging.getLogger("mavsdk")


def route_mavsdk_logs() -> None:
    """Send MAVSDK's own log lines to Python logging (``mavsdk`` logger) instead of stderr."""
    from mavsdk import LogLevel, log_subscribe

    levels = {
        LogLevel.DEBUG: logging.DEBUG,
        LogLevel.INFO: logging.INFO,
        LogLevel.WARN: logging.WARNING,
        LogLevel.ERROR: logging.ERROR,
    }

    def handler(level: Any, message: str, file: str | None, line: int) -> bool:
        lvl = levels.get(level, logging.INFO)
        if _mavsdk_log.isEnabledFor(lvl):
            _mavsdk_log.log(lvl, "%s", message)
        return True

    log_subscribe(handler)


def _median(values: deque[float], lock: threading.Lock) -> float:
    """Median of a deque a MAVSDK thread appends to (NaN when empty)."""
    with lock:
        v = list(values)
    return statistics.median(v) if v else math.nan


class BootClockMapper:
    """PX4 boot-time stamps (HIGHRES_IMU ``time_usec``, s) -> receiver monotonic time (s).

    The two clocks differ by an unknown, (almost) constant offset; each sample shows
    ``d = t_arrival - stamp = offset + latency`` with ``latency >= 0``, so the offset is the
    *lowest* ``d`` seen. A windowed minimum (forget after a few seconds) is wrong under
    sustained jitter: MAVLink keeps its order, so with 50 ms of jitter every message waits
    for the one before it and the latency rarely comes near zero; a 2 s window then takes
    the typical 30-40 ms queueing delay for clock offset and stamps the IMU 30-40 ms
    later than it was measured (measured, fault row 12), which misaligns it with mocap.

    So the minimum is kept for good and only *ages*: the stored offset rises by
    ``max_drift`` s/s (crystal drift between the clocks, 200 ppm is generous) so a slow
    drift either way is followed; a lower ``d`` replaces it at once. A step of the PX4
    clock backwards (every sample ``resync_s`` later than the mapping for ``resync_window_s``)
    re-anchors to the lowest ``d`` of that window; a reboot (boot time going back) is
    handled by the caller with :meth:`reset`.
    """

    def __init__(
        self, max_drift: float = 2e-4, resync_s: float = 0.25, resync_window_s: float = 2.0
    ) -> None:
        if not (0.0 <= max_drift < 0.01 and resync_s > 0.0 and resync_window_s > 0.0):
            raise ValueError("BootClockMapper: bad drift or resync parameters")
        self.max_drift = max_drift
        self.resync_s = resync_s
        self.resync_window_s = resync_window_s
        self.resyncs = 0
        self.reset()

    def reset(self) -> None:
        self._offset_s = math.inf  # t_mono - stamp, aged to _t_ref_s
        self._t_ref_s = -math.inf
        self._late_since_s: float | None = None
        self._late_min_s = math.inf

    @property
    def offset_s(self) -> float:
        """Current offset estimate (receiver monotonic - sender stamp, s)."""
        return self._offset_s

    def map(self, stamp_s: float, t_arrival_s: float) -> float:
        """Measurement time (receiver monotonic, s) of a sample stamped ``stamp_s``."""
        d = t_arrival_s - stamp_s
        if math.isinf(self._offset_s):  # first sample (after a reset)
            self._offset_s, self._t_ref_s = d, t_arrival_s
            return stamp_s + d
        aged = self._offset_s + self.max_drift * max(0.0, t_arrival_s - self._t_ref_s)
        if d <= aged:
            aged = d
            self._late_since_s = None
        elif d - aged > self.resync_s:  # far behind the mapping: a clock step?
            if self._late_since_s is None:
                self._late_since_s, self._late_min_s = t_arrival_s, d
            else:
                self._late_min_s = min(self._late_min_s, d)
                if t_arrival_s - self._late_since_s >= self.resync_window_s:
                    aged = self._late_min_s
                    self._late_since_s = None
                    self.resyncs += 1
        else:
            self._late_since_s = None
        self._offset_s, self._t_ref_s = aged, t_arrival_s
        return stamp_s + aged


class CommandFailed(RuntimeError):
    """A MAVSDK command was denied, failed or timed out (message: which and why)."""


class VehicleLink:
    """MAVSDK link to one autopilot (see the module docstring for the threading rules).

    Telemetry attributes are updated on the loop (or atomically, for the slots) and read by
    the loop: ``connected``, ``armed``, ``flight_mode`` (MAVSDK FlightMode name, e.g.
    ``"OFFBOARD"``), ``landed_state`` (``"ON_GROUND"``, ``"IN_AIR"``, ...),
    ``local_position_ok``, ``attitude`` (:class:`Px4Attitude` or ``None``), ``last_imu``,
    ``local_position`` (:class:`Px4LocalPosition` or ``None``): each the last sample that
    passed the ingest checks. ``motion_expected`` (set by the service: the vehicle flies)
    turns the frozen-value check on.

    Hooks (set by the service, called on the loop): ``on_imu(ImuSample)``,
    ``on_change(name, value)`` for ``connected``, ``armed``, ``flight_mode``,
    ``landed_state``, ``statustext``, ``restart``.
    """

    IMU_QUEUE = 256

    def __init__(
        self,
        url: str,
        *,
        imu_rate_hz: float = 200.0,
        attitude_rate_hz: float = 50.0,
        command_timeout_s: float = 3.0,
        mocap_forward: str = "vision_position_estimate",
        imu_gyro_max_rad_s: float = 35.0,
        imu_accel_max_m_s2: float = 160.0,
        stamp_limits: StampLimits | None = None,
        quat_norm_tolerance: float = 0.01,
        position_max_m: float = 1000.0,
        velocity_max_m_s: float = 50.0,
        frozen_check: bool = True,
    ) -> None:
        self.url = url
        self.imu_gyro_max_rad_s = imu_gyro_max_rad_s
        self.imu_accel_max_m_s2 = imu_accel_max_m_s2
        self.quat_norm_tolerance = quat_norm_tolerance
        self.position_max_m = position_max_m
        self.velocity_max_m_s = velocity_max_m_s
        self.frozen_check = frozen_check
        self.imu_rate_hz = imu_rate_hz
        self.attitude_rate_hz = attitude_rate_hz
        self.command_timeout_s = command_timeout_s
        self.mocap_forward = mocap_forward
        self.on_imu: Callable[[ImuSample], None] | None = None
        self.on_change: Callable[[str, Any], None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._sdk: Any = None
        self._system: Any = None
        self._telemetry: Any = None
        self._act: Any = None
        self._offboard: Any = None
        self._mocap: Any = None
        self._direct: Any = None
        self._target_system = 1
        self._classes: dict[str, Any] = {}
        # state (loop side)
        self.connected = False
        self.armed: bool | None = None
        self.armed_known = asyncio.Event()  # set once PX4 reported armed/disarmed
        self.flight_mode: str | None = None
        self.landed_state: str | None = None
        self.local_position_ok: bool | None = None
        self.statustexts: deque[str] = deque(maxlen=50)
        # slots written by MAVSDK's thread (atomic reference assignment)
        self.attitude: Px4Attitude | None = None
        self.last_imu: ImuSample | None = None
        self.local_position: Px4LocalPosition | None = None
        #: the vehicle flies (set by the service): a sample repeating its stream's last
        #: values to the last bit is frozen (px4.StreamCheck), unless frozen_check is off
        self._motion_expected = False
        # IMU handoff
        self._imu_lock = threading.Lock()
        self._imu_pending: deque[ImuSample] = deque(maxlen=self.IMU_QUEUE)
        self._imu_wake = False
        self._imu_mapper = BootClockMapper()
        self._imu_last_t = -math.inf
        self.imu_received = 0  # accepted at the ingest
        self.imu_arrived = 0  # every HIGHRES_IMU MAVSDK delivered, accepted or not
        self.imu_dropped = 0
        # the ingest checks of PX4's streams (fault row 26): the IMU's under _imu_lock, the
        # attitude's and local position's under _data_lock (MAVSDK's thread writes, the
        # loop reads their counts)
        limits = stamp_limits or StampLimits()
        self._imu_check = StreamCheck("imu", limits)
        self._data_lock = threading.Lock()
        self._att_check = StreamCheck("attitude", limits)
        self._pos_check = StreamCheck("local_position", None)  # MAVSDK drops its stamp
        # link delay (fault row 12): TIMESYNC round trips (under _delay_lock) and the
        # IMU's lateness (under _imu_lock, taken once per sample anyway)
        self._delay_lock = threading.Lock()
        self._timesync_sent: deque[int] = deque(maxlen=20)
        self._rtt: deque[float] = deque(maxlen=3)
        self._imu_delays: deque[float] = deque(maxlen=20)
        self.restarts = 0
        # PX4 set-up (companion.io.px4_setup): the EKF origin PX4 reported back
        # (GPS_GLOBAL_ORIGIN: lat deg, lon deg, alt m) and the parameter check's verdict
        self.ekf_origin: tuple[float, float, float] | None = None
        #: PX4's flight software version (AUTOPILOT_VERSION), None when it did not say
        self.autopilot_version: tuple[int, int, int] | None = None
        self.px4_findings: list[Any] | None = None
        self.px4_refusal = "PX4 parameters not read yet"
        self.of_loss_timeout_s = 1.0  # PX4's COM_OF_LOSS_T (its default until read)
        # counters
        self.setpoints_sent = 0
        self.setpoint_errors = 0
        self.mocap_sent = 0
        self.mocap_errors = 0
        self._reset_counter = 0

    @property
    def motion_expected(self) -> bool:
        return self._motion_expected

    @motion_expected.setter
    def motion_expected(self, flying: bool) -> None:
        self._motion_expected = bool(flying) and self.frozen_check

    # --- connection -----------------------------------------------------------------------

    async def connect(self, timeout_s: float) -> bool:
        """Open the MAVSDK connection and wait for an autopilot; subscribe; request rates.

        Returns ``False`` when no autopilot appeared within ``timeout_s``.
        """
        from mavsdk import ComponentType, Configuration, Mavsdk
        from mavsdk.plugins.action import Action, ActionResult
        from mavsdk.plugins.info import Info
        from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
        from mavsdk.plugins.mocap import (
            AngleBody,
            AngularVelocityBody,
            Covariance,
            Mocap,
            Odometry,
            PositionBody,
            Quaternion,
            SpeedBody,
            VisionPositionEstimate,
        )
        from mavsdk.plugins.offboard import (
            ActuatorControl,
            ActuatorControlGroup,
            Attitude,
            AttitudeRate,
            Offboard,
            OffboardResult,
        )
        from mavsdk.plugins.telemetry import Telemetry, TelemetryResult

        self._classes = {
            "AttitudeRate": AttitudeRate,
            "Attitude": Attitude,
            "ActuatorControl": ActuatorControl,
            "ActuatorControlGroup": ActuatorControlGroup,
            "ActionResult": ActionResult,
            "OffboardResult": OffboardResult,
            "TelemetryResult": TelemetryResult,
            "VisionPositionEstimate": VisionPositionEstimate,
            "PositionBody": PositionBody,
            "AngleBody": AngleBody,
            "Covariance": Covariance,
            "Odometry": Odometry,
            "Quaternion": Quaternion,
            "SpeedBody": SpeedBody,
            "AngularVelocityBody": AngularVelocityBody,
            "MavlinkMessage": MavlinkMessage,
        }
        loop = asyncio.get_running_loop()
        self._loop = loop
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._sdk = Mavsdk(cfg)
        self._sdk.add_any_connection(self.url)
        fut: asyncio.Future[Any] = loop.create_future()

        def found(system: Any) -> None:  # MAVSDK thread
            loop.call_soon_threadsafe(_set_if_pending, fut, system)

        handle = self._sdk.first_autopilot_async(timeout_s, found)
        try:
            system = await asyncio.wait_for(fut, timeout_s + 1.0)
        except TimeoutError:
            system = None
        finally:
            with contextlib.suppress(Exception):
                self._sdk.cancel_first_autopilot(handle)
        if system is None:
            return False
        self._system = system
        self._telemetry = Telemetry(system)
        self._act = Action(system)
        self._offboard = Offboard(system)
        self._mocap = Mocap(system)
        self._direct = MavlinkDirect(system)
        self._target_system = int(system.get_system_id())
        self.autopilot_version = await self._read_version(Info(system))
        self._subscribe()
        self.connected = True
        await self.request_rates()
        return True

    async def request_rates(self) -> None:
        """Ask PX4 for the IMU and attitude rates (again after a reboot)."""
        tr = self._classes["TelemetryResult"]
        for name, rate in (
            ("set_rate_imu_async", self.imu_rate_hz),
            ("set_rate_attitude_quaternion_async", self.attitude_rate_hz),
        ):
            try:
                result = await self._call_async(getattr(self._telemetry, name), rate)
                if result != tr.SUCCESS:
                    log.warning("%s(%s) -> %s", name, rate, result)
            except CommandFailed as exc:
                log.warning("%s(%s): %s", name, rate, exc)

    def _subscribe(self) -> None:
        tel, loop = self._telemetry, self._loop
        assert loop is not None

        def post(name: str, value: Any) -> None:  # MAVSDK thread -> loop
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._changed, name, value)

        self._system.subscribe_is_connected(lambda c, _ud: post("connected", bool(c)))
        tel.subscribe_armed(lambda a, _ud: post("armed", bool(a)))
        tel.subscribe_flight_mode(lambda m, _ud: post("flight_mode", _enum_name(m)))
        tel.subscribe_landed_state(lambda s, _ud: post("landed_state", _enum_name(s)))
        tel.subscribe_health(lambda h, _ud: post("local_position_ok", bool(h.is_local_position_ok)))
        tel.subscribe_status_text(lambda st, _ud: post("statustext", str(st.text)))
        tel.subscribe_attitude_quaternion(self._on_attitude)
        tel.subscribe_imu(self._on_imu)
        tel.subscribe_position_velocity_ned(self._on_position)
        if self._direct is not None:
            self._direct.subscribe_message("TIMESYNC", self._on_timesync)
            self._direct.subscribe_message("GPS_GLOBAL_ORIGIN", self._on_origin)

    # --- link delay ------------------------------------------------------------------------

    def send_timesync(self) -> None:
        """One TIMESYNC request (ts1 = our monotonic ns); PX4 answers with ts1 echoed, so
        :attr:`rtt_s` measures the round trip through the link (the loop, 20 Hz)."""
        if self._direct is None:
            return
        ts1 = time.monotonic_ns()
        fields = json.dumps(
            {"tc1": 0, "ts1": ts1, "target_system": self._target_system, "target_component": 1}
        )
        msg = self._classes["MavlinkMessage"]("TIMESYNC", 0, 0, self._target_system, 1, fields)
        with self._delay_lock:
            self._timesync_sent.append(ts1)
        with contextlib.suppress(Exception):
            self._direct.send_message(msg)

    # --- PX4 set-up --------------------------------------------------------------------------

    async def _read_version(self, info: Any, timeout_s: float = 3.0) -> tuple[int, int, int] | None:
        """AUTOPILOT_VERSION's flight software version (MAVSDK asks for it at discovery;
        ``Info.get_version`` blocks, so it runs in an executor)."""
        loop = asyncio.get_running_loop()
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                v = await loop.run_in_executor(None, info.get_version)
                if v.flight_sw_major or v.flight_sw_minor:
                    return (int(v.flight_sw_major), int(v.flight_sw_minor), int(v.flight_sw_patch))
            except Exception as exc:  # not received yet
                log.debug("get_version: %s", exc)
            await asyncio.sleep(0.1)
        log.warning("PX4 did not report its version (AUTOPILOT_VERSION)")
        return None

    def send_ekf_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> bool:
        """SET_GPS_GLOBAL_ORIGIN (PX4 answers GPS_GLOBAL_ORIGIN: :attr:`ekf_origin`)."""
        if self._direct is None:
            return False
        fields = json.dumps(
            {
                "target_system": self._target_system,
                "latitude": round(lat_deg * 1e7),
                "longitude": round(lon_deg * 1e7),
                "altitude": round(alt_m * 1e3),
                "time_usec": 0,
            }
        )
        msg = self._classes["MavlinkMessage"](
            "SET_GPS_GLOBAL_ORIGIN", 0, 0, self._target_system, 0, fields
        )
        try:
            self._direct.send_message(msg)
        except Exception as exc:
            log.warning("SET_GPS_GLOBAL_ORIGIN not sent: %s", exc)
            return False
        return True

    def _on_origin(self, msg: Any, _ud: Any) -> None:  # MAVSDK thread
        try:
            f = json.loads(msg.fields_json)
            self.ekf_origin = (f["latitude"] * 1e-7, f["longitude"] * 1e-7, f["altitude"] * 1e-3)
        except Exception:
            log.exception("GPS_GLOBAL_ORIGIN callback")

    def read_px4_params(self, ctx: Any) -> list[Any]:
        """The parameter check (:func:`companion.io.px4_setup.check_px4`). Blocks until PX4
        answered every read: call it from an executor, never on the loop."""
        from mavsdk.plugins.param import Param

        from companion.io.px4_setup import check_px4

        return check_px4(Param(self._system), ctx)

    def _on_timesync(self, msg: Any, _ud: Any) -> None:  # MAVSDK thread
        try:
            t_ns = time.monotonic_ns()
            fields = json.loads(msg.fields_json)
            if int(fields.get("tc1", 0)) == 0:
                return  # a request (from PX4), not an answer
            ts1 = int(fields.get("ts1", -1))
            with self._delay_lock:
                if ts1 in self._timesync_sent:
                    self._rtt.append((t_ns - ts1) * 1e-9)
        except Exception:
            log.exception("timesync callback")

    @property
    def rtt_s(self) -> float:
        """Median TIMESYNC round trip of the last 3 answers (s); NaN before any."""
        return _median(self._rtt, self._delay_lock)

    @property
    def imu_delay_s(self) -> float:
        """Median delay of the last 20 HIGHRES_IMU samples (0.1 s) beyond the smallest ever
        seen (s): how late PX4's data arrives now (the PX4 -> companion direction)."""
        return _median(self._imu_delays, self._imu_lock)

    def _changed(self, name: str, value: Any) -> None:  # the loop
        if name == "armed":
            self.armed_known.set()
        if name == "restart":  # a rebooted PX4 lost its EKF origin: no takeoff until reset
            self.ekf_origin = None
            self.px4_refusal = "PX4 rebooted: its EKF origin and parameters are set up again"
        if name == "statustext":
            self.statustexts.append(value)
        elif getattr(self, name, None) == value:
            return
        else:
            setattr(self, name, value)
        if self.on_change is not None:
            self.on_change(name, value)

    def _on_attitude(self, q: Any, _ud: Any) -> None:  # MAVSDK thread
        try:
            t = time.monotonic()
            qv = (float(q.w), float(q.x), float(q.y), float(q.z))
            stamp_us = int(q.timestamp_us)
            chk = self._att_check
            with self._data_lock:  # checked here, where it enters
                try:
                    px4.check_attitude(qv, self.quat_norm_tolerance)
                except px4.ImuReject as exc:
                    chk.reject(exc.reason, t)
                    return
                verdict = chk.admit(
                    qv, stamp_us * 1e-6 if stamp_us > 0 else None, t, moving=self.motion_expected
                )
            if verdict not in _ACCEPTED:
                return
            self.attitude = Px4Attitude(t, px4.q_enu_flu_from_px4(np.array(qv)))
        except Exception:  # never raise into MAVSDK
            log.exception("attitude callback")

    def _on_position(self, pv: Any, _ud: Any) -> None:  # MAVSDK thread
        try:
            t = time.monotonic()
            p, v = pv.position, pv.velocity
            p_ned = (float(p.north_m), float(p.east_m), float(p.down_m))
            v_ned = (float(v.north_m_s), float(v.east_m_s), float(v.down_m_s))
            chk = self._pos_check
            with self._data_lock:
                try:
                    px4.check_local_position(
                        p_ned, v_ned, self.position_max_m, self.velocity_max_m_s
                    )
                except px4.ImuReject as exc:
                    chk.reject(exc.reason, t)
                    return
                verdict = chk.admit(p_ned + v_ned, None, t, moving=self.motion_expected)
            if verdict in _ACCEPTED:
                self.local_position = Px4LocalPosition(t, np.array(p_ned), np.array(v_ned))
        except Exception:
            log.exception("local position callback")

    @property
    def imu_rejected(self) -> dict[str, int]:
        """IMU samples dropped where they enter, by reason (:func:`px4.check_imu`,
        :class:`px4.StreamCheck`)."""
        with self._imu_lock:
            return self._imu_check.counts()

    @property
    def px4_rejected(self) -> dict[str, dict[str, int]]:
        """Samples of PX4's streams dropped where they enter, by stream and reason."""
        with self._imu_lock:
            imu = self._imu_check.counts()
        with self._data_lock:
            return {
                "imu": imu,
                "attitude": self._att_check.counts(),
                "local_position": self._pos_check.counts(),
            }

    @property
    def stamp_events(self) -> dict[str, int]:
        """Clock events of the stamped streams: PX4 restarts seen and re-anchored clocks."""
        with self._imu_lock:
            gi = self._imu_check.gate
            out = {"imu_restarts": 0 if gi is None else gi.restarts}
            out["imu_reanchors"] = 0 if gi is None else gi.reanchors
        with self._data_lock:
            ga = self._att_check.gate
            out["attitude_reanchors"] = 0 if ga is None else ga.reanchors
        return out

    def px4_data_bad(self, now_s: float) -> tuple[float, str]:
        """How long (s) PX4's IMU or attitude has delivered only rejected samples (the
        longer of the two; 0 when both are good) and what: e.g. ``"PX4 IMU data rejected
        for 0.62 s (frozen)"``. A silent stream is not *bad*: its age says so."""
        with self._imu_lock:
            imu_s, imu_why = self._imu_check.bad_for_s(now_s), self._imu_check.last_reason
        with self._data_lock:
            att_s, att_why = self._att_check.bad_for_s(now_s), self._att_check.last_reason
        if imu_s <= 0.0 and att_s <= 0.0:
            return 0.0, ""
        if imu_s >= att_s:
            return imu_s, f"PX4 IMU data rejected for {imu_s:.2f} s ({imu_why})"
        return att_s, f"PX4 attitude data rejected for {att_s:.2f} s ({att_why})"

    def imu_bad_s(self, now_s: float) -> float:
        """How long PX4's HIGHRES_IMU has delivered only rejected samples (s)."""
        with self._imu_lock:
            return self._imu_check.bad_for_s(now_s)

    def local_position_bad_s(self, now_s: float) -> float:
        """How long PX4's LOCAL_POSITION_NED has delivered only rejected samples (s)."""
        with self._data_lock:
            return self._pos_check.bad_for_s(now_s)

    def _on_imu(self, imu: Any, _ud: Any) -> None:  # MAVSDK thread
        try:
            t_arrival = time.monotonic()
            stamp_us = int(imu.timestamp_us)
            a, w = imu.acceleration_frd, imu.angular_velocity_frd
            gyro = (float(w.forward_rad_s), float(w.right_rad_s), float(w.down_rad_s))
            accel = (float(a.forward_m_s2), float(a.right_m_s2), float(a.down_m_s2))
            chk = self._imu_check
            with self._imu_lock:
                self.imu_arrived += 1
                try:
                    px4.check_imu(gyro, accel, self.imu_gyro_max_rad_s, self.imu_accel_max_m_s2)
                except px4.ImuReject as exc:
                    chk.reject(exc.reason, t_arrival)
                    return
                verdict = chk.admit(
                    gyro + accel,
                    stamp_us * 1e-6 if stamp_us > 0 else None,
                    t_arrival,
                    moving=self.motion_expected,
                )
            if verdict not in _ACCEPTED:
                return
            restarted = verdict == STAMP_RESTART
            if restarted:  # boot time went back to near zero: the autopilot restarted
                self._imu_mapper.reset()
                self._imu_last_t = -math.inf
            elif verdict == STAMP_REANCHOR:  # PX4's clock stepped for good: map it anew
                self._imu_mapper.reset()
            t = self._imu_mapper.map(stamp_us * 1e-6, t_arrival)
            t = min(max(t, self._imu_last_t + 1e-6), t_arrival)  # monotonic, never future
            self._imu_last_t = t
            sample = px4.imu_from_px4(t, gyro, accel)
            self.last_imu = sample
            with self._imu_lock:
                self._imu_delays.append(t_arrival - t)
                self.imu_received += 1
                if len(self._imu_pending) == self._imu_pending.maxlen:
                    self.imu_dropped += 1
                self._imu_pending.append(sample)
                wake = not self._imu_wake
                self._imu_wake = True
            loop = self._loop
            if loop is not None:
                if restarted:
                    with contextlib.suppress(RuntimeError):
                        loop.call_soon_threadsafe(self._changed, "restart", stamp_us)
                if wake:
                    with contextlib.suppress(RuntimeError):
                        loop.call_soon_threadsafe(self._drain_imu)
        except Exception:
            log.exception("imu callback")

    def _drain_imu(self) -> None:  # the loop
        with self._imu_lock:
            batch = list(self._imu_pending)
            self._imu_pending.clear()
            self._imu_wake = False
        if self.on_imu is not None:
            for s in batch:
                self.on_imu(s)

    def close(self) -> None:
        """Release MAVSDK (stops its threads and the setpoint re-sending)."""
        sdk, self._sdk = self._sdk, None
        self.connected = False
        if sdk is not None:
            with contextlib.suppress(Exception):
                sdk.destroy()

    # --- commands (non-blocking: *_async + future) -----------------------------------------

    async def _call_async(self, fn: Callable[..., None], *args: Any) -> Any:
        loop = self._loop
        if loop is None or self._sdk is None:
            raise CommandFailed("no autopilot link")
        fut: asyncio.Future[Any] = loop.create_future()

        def done(result: Any, _ud: Any) -> None:  # MAVSDK thread
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(_set_if_pending, fut, result)

        fn(*args, done)
        try:
            return await asyncio.wait_for(fut, self.command_timeout_s)
        except TimeoutError:
            raise CommandFailed(f"{getattr(fn, '__name__', fn)}: no answer") from None

    async def _action(self, name: str) -> None:
        if self._act is None:
            raise CommandFailed(f"{name}: no autopilot link")
        result = await self._call_async(getattr(self._act, f"{name}_async"))
        if result != self._classes["ActionResult"].SUCCESS:
            raise CommandFailed(f"{name}: {_enum_name(result)}")

    async def arm(self) -> None:
        await self._action("arm")

    async def disarm(self) -> None:
        await self._action("disarm")

    async def kill(self) -> None:
        await self._action("kill")

    async def hold(self) -> None:
        await self._action("hold")

    async def land(self) -> None:
        await self._action("land")

    async def offboard_start(self) -> None:
        if self._offboard is None:
            raise CommandFailed("offboard start: no autopilot link")
        result = await self._call_async(self._offboard.start_async)
        if result != self._classes["OffboardResult"].SUCCESS:
            raise CommandFailed(f"offboard start: {_enum_name(result)}")

    async def offboard_stop(self) -> None:
        """Stop MAVSDK's setpoint re-sending and ask PX4 for Hold."""
        if self._offboard is None:
            raise CommandFailed("offboard stop: no autopilot link")
        result = await self._call_async(self._offboard.stop_async)
        if result != self._classes["OffboardResult"].SUCCESS:
            raise CommandFailed(f"offboard stop: {_enum_name(result)}")

    # --- setpoints and mocap (direct, non-waiting sends) -------------------------------------

    def send(self, sp: Setpoint) -> bool:
        """Send one offboard setpoint (fire and forget); ``False`` when it could not go."""
        if sp.kind is SetpointKind.RATES:
            return self._send_rates(sp)
        if sp.kind is SetpointKind.ATTITUDE:
            return self._send_attitude(sp)
        return self._send_actuators(sp)

    def _send_rates(self, sp: Setpoint) -> bool:
        """Body rates + normalised thrust: SET_ATTITUDE_TARGET (type_mask 128)."""
        if self._offboard is None:
            return False
        return self._send(
            self._offboard.set_attitude_rate,
            self._classes["AttitudeRate"](*px4.attitude_rate_deg(sp)),
        )

    def _send_attitude(self, sp: Setpoint) -> bool:
        """Attitude + normalised thrust: SET_ATTITUDE_TARGET with the body rates ignored;
        PX4 closes the attitude and rate loops on board (the service's degraded mode on a
        slow link, see ``[control] slow_link_*``)."""
        if self._offboard is None:
            return False
        return self._send(
            self._offboard.set_attitude, self._classes["Attitude"](*px4.attitude_deg(sp))
        )

    def _send_actuators(self, sp: Setpoint) -> bool:
        """SET_ACTUATOR_CONTROL_TARGET, group 0, as PX4 1.13 reads it: normalised roll,
        pitch, yaw torque (FRD) and thrust into its mixer. PX4 <= 1.13 only (the service
        refuses the path at start on a newer PX4: :func:`actuator_path_refusal`).

        MAVSDK 4.1's ``offboard.set_actuator_control`` does not send at once: it only
        (re)starts its 20 Hz re-send timer, so at 100 Hz nothing would ever leave
        (measured in tests/integration/test_autopilot_flight.py). Each setpoint therefore
        goes out at once through the MavlinkDirect plugin, *and* is handed to the offboard
        plugin, so that ``offboard.start`` finds a setpoint and MAVSDK's re-sending (the
        behaviour the setpoint watchdog guards against) carries the latest value.
        """
        if self._offboard is None or self._direct is None:
            return False
        values = [float(x) for x in sp.torque_norm_frd] + [float(sp.thrust_norm)]
        n = len(values)
        grp = self._classes["ActuatorControlGroup"]
        ac = self._classes["ActuatorControl"](
            [grp(values + [math.nan] * (8 - n)), grp([math.nan] * 8)]
        )
        fields = json.dumps(
            {
                "time_usec": 0,
                "group_mlx": 0,
                "target_system": self._target_system,
                "target_component": 1,
                "controls": values + [0.0] * (8 - n),
            }
        )
        msg = self._classes["MavlinkMessage"](
            "SET_ACTUATOR_CONTROL_TARGET", 0, 0, self._target_system, 1, fields
        )
        ok = self._send(self._offboard.set_actuator_control, ac)
        try:
            self._direct.send_message(msg)
        except Exception as exc:
            self.setpoint_errors += 1
            if self.setpoint_errors <= 5:
                log.warning("actuator setpoint not sent: %s", exc)
            return False
        return ok

    def _send(self, fn: Callable[[Any], Any], sp: Any) -> bool:
        try:
            fn(sp)
        except Exception as exc:
            self.setpoint_errors += 1
            if self.setpoint_errors <= 5:
                log.warning("setpoint not sent: %s", exc)
            return False
        self.setpoints_sent += 1
        return True

    def send_mocap(self, sample: MocapSample) -> bool:
        """Forward one pose to PX4 (world NED / body FRD) as configured."""
        if self._mocap is None or self.mocap_forward == "off":
            return False
        c = self._classes
        t_us = int(sample.t_s * 1e6)
        try:
            if self.mocap_forward == "odometry":
                p_ned, q_ned_frd = px4.odometry_pose_ned(sample)
                nan = math.nan
                odo = c["Odometry"](
                    t_us,
                    c["Odometry"].MavFrame.MOCAP_NED,
                    c["PositionBody"](float(p_ned[0]), float(p_ned[1]), float(p_ned[2])),
                    c["Quaternion"](*map(float, q_ned_frd)),
                    c["SpeedBody"](nan, nan, nan),
                    c["AngularVelocityBody"](nan, nan, nan),
                    c["Covariance"]([nan]),
                    c["Covariance"]([nan]),
                    self._reset_counter,
                    c["Odometry"].MavEstimatorType.MOCAP,
                    100,
                )
                self._mocap.set_odometry(odo)
            else:
                p_ned, (roll, pitch, yaw) = px4.vision_pose_ned(sample)
                vpe = c["VisionPositionEstimate"](
                    t_us,
                    c["PositionBody"](float(p_ned[0]), float(p_ned[1]), float(p_ned[2])),
                    c["AngleBody"](roll, pitch, yaw),
                    c["Covariance"]([math.nan]),
                    self._reset_counter,
                )
                self._mocap.set_vision_position_estimate(vpe)
        except Exception as exc:
            self.mocap_errors += 1
            if self.mocap_errors <= 5:
                log.warning("mocap not forwarded: %s", exc)
            return False
        self.mocap_sent += 1
        return True

    def bump_reset_counter(self) -> None:
        """Tell PX4 the vision frame jumped (the estimator reset to the mocap pose)."""
        self._reset_counter = (self._reset_counter + 1) & 0xFF

    # --- blocking calls: only for the setpoint watchdog's thread ---------------------------

    def hold_blocking(self) -> str:
        """Stop offboard (MAVSDK stops re-sending, PX4 gets Hold); else Hold; else Land.

        Blocking: call from a thread of its own, never from the loop or a MAVSDK callback.
        The caller must make sure no new setpoint is sent afterwards (a new setpoint would
        restart MAVSDK's re-sending): :class:`companion.service.watchdog.SetpointWatchdog`
        gates every send.
        Returns what succeeded (``"offboard_stop"``, ``"hold"``, ``"land"``) or raises
        :class:`CommandFailed`.
        """
        errors = []
        if self._offboard is not None:
            try:
                self._offboard.stop()
                return "offboard_stop"
            except Exception as exc:
                errors.append(f"offboard stop: {exc}")
        for name in ("hold", "land"):
            if self._act is None:
                break
            try:
                getattr(self._act, name)()
                return name
            except Exception as exc:
                errors.append(f"{name}: {exc}")
        raise CommandFailed("; ".join(errors) or "no autopilot link")


#: StreamCheck verdicts of an accepted sample
_ACCEPTED = frozenset({STAMP_OK, STAMP_RESTART, STAMP_REANCHOR})


def _set_if_pending(fut: asyncio.Future[Any], value: Any) -> None:
    if not fut.done():
        fut.set_result(value)


def _enum_name(value: Any) -> str:
    return str(getattr(value, "name", value))
