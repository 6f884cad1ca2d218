"""The PX4 link through MAVSDK-Python 4.1 (:class:`MavsdkLink`, a
:class:`~companion.io.px4link.protocol.Px4Link`), used from one asyncio loop.

Split by concern: this module holds the connection, PX4's state (mode, armed, landed,
connection), the TIMESYNC requests and PX4's set-up (version, EKF origin, parameters); the
mode and arming commands are in :mod:`companion.io.px4link.mavsdk_commands`, the telemetry
streams and their checks in :mod:`companion.io.px4link.mavsdk_ingest`, setpoints and mocap
forwarding in :mod:`companion.io.px4link.mavsdk_send`, the clock mapping in
:mod:`companion.io.px4link.clock`.

The threading rules (which MAVSDK API, by measurement, and why: the sync API, with
``*_async(callback)`` for whatever waits for an answer) are the package's:
:mod:`companion.io.px4link`.

Frames and units: every conversion (attitude and HIGHRES_IMU in, setpoints and mocap
poses out) is done by the PX4 boundary, :mod:`companion.io.px4`; this package only moves
its values through MAVSDK. MAVSDK is imported when the link connects (it loads its C
library), not when the service's modules are.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

from companion.io.px4 import Setpoint
from companion.io.px4link.mavsdk_commands import MavsdkCommands, enum_name, set_if_pending
from companion.io.px4link.mavsdk_ingest import IngestLimits, IngestView, TelemetryIngest
from companion.io.px4link.protocol import (
    ChangeValue,
    CommandFailed,
    FlightMode,
    LandedState,
    LinkCounts,
)
from companion.osthreads import name_new_threads, thread_ids
from companion.px4_params import Finding, Px4Context
from companion.types import ImuSample, MocapSample

if TYPE_CHECKING:
    from mavsdk import Mavsdk, System
    from mavsdk.plugins.info import Info
    from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
    from mavsdk.plugins.telemetry import Health, StatusText, Telemetry

    from companion.io.px4link.mavsdk_send import MocapForwarder, SetpointSender

log = logging.getLogger(__name__)
_mavsdk_log = logging.getLogger("mavsdk")

#: the state PX4 reports through :meth:`MavsdkLink._changed` (attribute names)


def route_mavsdk_logs() -> None:
    """Send MAVSDK's own log lines to Python logging (``mavsdk`` logger) instead of stderr."""
    from mavsdk import LogLevel, log_subscribe

    levels = {
        LogLevel.DEBUG: logging.DEBUG,
        LogLevel.INFO: logging.INFO,
        LogLevel.WARN: logging.WARNING,
        LogLevel.ERROR: logging.ERROR,
    }

    def handler(level: LogLevel, message: str, file: str | None, line: int) -> bool:
        lvl = levels.get(level, logging.INFO)
        if _mavsdk_log.isEnabledFor(lvl):
            _mavsdk_log.log(lvl, "%s", message)
        return True

    log_subscribe(handler)


@dataclass(frozen=True, slots=True)
class _Plugins:
    """MAVSDK's objects for one connected autopilot."""

    system: System
    telemetry: Telemetry
    direct: MavlinkDirect
    commands: MavsdkCommands
    setpoints: SetpointSender
    mocap: MocapForwarder
    target_system: int


class MavsdkLink(IngestView):
    """MAVSDK link to one autopilot (its threading rules: :mod:`companion.io.px4link`).

    PX4's state (:class:`~companion.io.px4link.protocol.Px4State`) is updated on the loop
    (or atomically, for the telemetry slots) and read by the loop: ``connected``,
    ``armed``, ``flight_mode``, ``landed_state``, ``local_position_ok``, ``attitude``,
    ``last_imu``, ``local_position``: each the last sample that passed the ingest checks.
    ``motion_expected`` (set by the service: the vehicle flies) turns the frozen-value
    check on, unless ``limits.frozen_check`` is off (:class:`IngestLimits`: what PX4's
    samples must be to pass).

    Hooks (set by the service, called on the loop): ``on_imu(ImuSample)``,
    ``on_change(name, value)`` for ``connected``, ``armed``, ``flight_mode``,
    ``landed_state``, ``local_position_ok``, ``statustext``, ``restart``.
    """

    def __init__(
        self,
        url: str,
        *,
        imu_rate_hz: float = 200.0,
        attitude_rate_hz: float = 50.0,
        command_timeout_s: float = 3.0,
        mocap_forward: str = "vision_position_estimate",
        limits: IngestLimits | None = None,
    ) -> None:
        self.url = url
        self.imu_rate_hz = imu_rate_hz
        self.attitude_rate_hz = attitude_rate_hz
        self.command_timeout_s = command_timeout_s
        self.mocap_forward = mocap_forward
        self.on_imu: Callable[[ImuSample], None] | None = None
        self.on_change: Callable[[str, ChangeValue], None] | None = None
        self._sdk: Mavsdk | None = None
        self._p: _Plugins | None = None
        self._ingest = TelemetryIngest(limits or IngestLimits())
        # state (loop side)
        self.connected = False
        self.armed: bool | None = None
        self.armed_known = asyncio.Event()  # set once PX4 reported armed/disarmed
        self.flight_mode: FlightMode | None = None
        self.landed_state: LandedState | None = None
        self.local_position_ok: bool | None = None
        self.statustexts: deque[str] = deque(maxlen=50)
        # PX4 set-up (companion.service.px4_actions): the EKF origin PX4 reported back
        # (GPS_GLOBAL_ORIGIN: lat deg, lon deg, alt m) and the parameter check's verdict
        self.ekf_origin: tuple[float, float, float] | None = None
        #: PX4's flight software version (AUTOPILOT_VERSION), None when it did not say
        self.autopilot_version: tuple[int, int, int] | None = None
        self.px4_findings: list[Finding] | None = None
        self.px4_refusal = "PX4 parameters not read yet"
        self.of_loss_timeout_s = 1.0  # PX4's COM_OF_LOSS_T (its default until read)
        self._reset_counter = 0  # the vision frame's (mocap forwarding)

    # --- PX4's telemetry (the ingest's slots and checks) -----------------------------------

    @property
    def counts(self) -> LinkCounts:
        ing, p = self._ingest, self._p
        imu = {
            "imu_arrived": ing.imu_arrived,
            "imu_received": ing.imu_received,
            "imu_dropped": ing.imu_dropped,
        }
        if p is None:  # nothing sent yet
            return LinkCounts(**imu)
        sp, mc = p.setpoints.counts, p.mocap.counts
        return LinkCounts(sp.sent, sp.errors, mc.sent, mc.errors, **imu)

    # --- connection -----------------------------------------------------------------------

    async def connect(self, timeout_s: float) -> bool:
        """Open the MAVSDK connection and wait for an autopilot; subscribe; request rates.

        Returns ``False`` when no autopilot appeared within ``timeout_s``.
        """
        from mavsdk import ComponentType, Configuration, Mavsdk
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.info import Info
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.mocap import Mocap
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.telemetry import Telemetry

        from companion.io.px4link.mavsdk_send import MocapForwarder, SetpointSender

        loop = asyncio.get_running_loop()
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        before = thread_ids()
        sdk = self._sdk = Mavsdk(cfg)
        sdk.add_any_connection(self.url)
        name_new_threads(before, "mavsdk")  # MAVSDK's C++ threads, for top -H and benchmarks
        fut: asyncio.Future[System | None] = loop.create_future()

        def found(system: System | None) -> None:  # MAVSDK thread
            loop.call_soon_threadsafe(set_if_pending, fut, system)

        handle = sdk.first_autopilot_async(timeout_s, found)
        try:
            system = await asyncio.wait_for(fut, timeout_s + 1.0)
        except TimeoutError:
            system = None
        finally:
            with contextlib.suppress(Exception):
                sdk.cancel_first_autopilot(handle)
        if system is None:
            return False
        offboard, direct = Offboard(system), MavlinkDirect(system)
        target = int(system.get_system_id())
        self._p = p = _Plugins(
            system=system,
            telemetry=Telemetry(system),
            direct=direct,
            commands=MavsdkCommands(
                loop,
                Action(system),
                offboard,
                self.command_timeout_s,
                lambda: self._sdk is not None,
            ),
            setpoints=SetpointSender(offboard, direct, target),
            mocap=MocapForwarder(Mocap(system), self.mocap_forward),
            target_system=target,
        )
        self.autopilot_version = await self._read_version(Info(system))
        self._subscribe(p, loop)
        self.connected = True
        await self.request_rates()
        return True

    async def request_rates(self) -> None:
        """Ask PX4 for the IMU and attitude rates (again after a reboot)."""
        from mavsdk.plugins.telemetry import TelemetryResult

        p = self._p
        if p is None:
            return
        for set_rate, rate in (
            (p.telemetry.set_rate_imu_async, self.imu_rate_hz),
            (p.telemetry.set_rate_attitude_quaternion_async, self.attitude_rate_hz),
        ):
            name = set_rate.__name__
            try:
                result = await p.commands.call(set_rate, rate)
                if result != TelemetryResult.SUCCESS:
                    log.warning("%s(%s) -> %s", name, rate, result)
            except CommandFailed as exc:
                log.warning("%s(%s): %s", name, rate, exc)

    def _subscribe(self, p: _Plugins, loop: asyncio.AbstractEventLoop) -> None:
        def post(name: str, value: ChangeValue) -> None:  # MAVSDK thread -> loop
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._changed, name, value)

        def health(h: Health, _ud: object) -> None:
            post("local_position_ok", bool(h.is_local_position_ok))

        def status_text(st: StatusText, _ud: object) -> None:
            post("statustext", str(st.text))

        tel, ingest = p.telemetry, self._ingest
        ingest.attach(loop, self._deliver_imu, lambda stamp_us: self._changed("restart", stamp_us))
        p.system.subscribe_is_connected(lambda c, _ud: post("connected", bool(c)))
        tel.subscribe_armed(lambda a, _ud: post("armed", bool(a)))
        tel.subscribe_flight_mode(
            lambda m, _ud: post("flight_mode", FlightMode.from_name(enum_name(m)))
        )
        tel.subscribe_landed_state(
            lambda s, _ud: post("landed_state", LandedState.from_name(enum_name(s)))
        )
        tel.subscribe_health(health)
        tel.subscribe_status_text(status_text)
        tel.subscribe_attitude_quaternion(ingest.on_attitude)
        tel.subscribe_imu(ingest.on_imu)
        tel.subscribe_position_velocity_ned(ingest.on_position)
        p.direct.subscribe_message("TIMESYNC", ingest.on_timesync)
        p.direct.subscribe_message("GPS_GLOBAL_ORIGIN", self._on_origin)

    def close(self) -> None:
        """Release MAVSDK (stops its threads and the setpoint re-sending)."""
        sdk, self._sdk = self._sdk, None
        self.connected = False
        if sdk is not None:
            with contextlib.suppress(Exception):
                sdk.destroy()

    # --- link delay ------------------------------------------------------------------------

    def send_timesync(self) -> None:
        """One TIMESYNC request (ts1 = our monotonic ns); PX4 answers with ts1 echoed, so
        :attr:`rtt_s` measures the round trip through the link (the loop, 20 Hz)."""
        p = self._p
        if p is None:
            return
        ts1 = time.monotonic_ns()
        fields = {"tc1": 0, "ts1": ts1, "target_system": p.target_system, "target_component": 1}
        msg = self._message(p, "TIMESYNC", 1, fields)
        self._ingest.timesync_sent(ts1)
        with contextlib.suppress(Exception):
            p.direct.send_message(msg)

    @property
    def rtt_s(self) -> float:
        return self._ingest.rtt_s

    # --- PX4 set-up --------------------------------------------------------------------------

    async def _read_version(
        self, info: Info, timeout_s: float = 3.0
    ) -> tuple[int, int, int] | None:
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
        p = self._p
        if p is None:
            return False
        msg = self._message(
            p,
            "SET_GPS_GLOBAL_ORIGIN",
            0,
            {
                "target_system": p.target_system,
                "latitude": round(lat_deg * 1e7),
                "longitude": round(lon_deg * 1e7),
                "altitude": round(alt_m * 1e3),
                "time_usec": 0,
            },
        )
        try:
            p.direct.send_message(msg)
        except Exception as exc:
            log.warning("SET_GPS_GLOBAL_ORIGIN not sent: %s", exc)
            return False
        return True

    def _on_origin(self, msg: MavlinkMessage, _ud: object) -> None:  # MAVSDK thread
        try:
            f = json.loads(msg.fields_json)
            self.ekf_origin = (f["latitude"] * 1e-7, f["longitude"] * 1e-7, f["altitude"] * 1e-3)
        except Exception:
            log.exception("GPS_GLOBAL_ORIGIN callback")

    def read_px4_params(self, ctx: Px4Context) -> list[Finding]:
        """The parameter check (:func:`companion.io.px4_setup.check_px4`). Blocks until PX4
        answered every read: call it from an executor, never on the loop."""
        from mavsdk.plugins.param import Param

        from companion.io.px4_setup import check_px4

        p = self._p
        if p is None:
            raise CommandFailed("PX4 parameters: no autopilot link")
        return check_px4(Param(p.system), ctx)

    @staticmethod
    def _message(
        p: _Plugins, name: str, target_component: int, fields: Mapping[str, object]
    ) -> MavlinkMessage:
        from companion.io.px4link.mavsdk_send import mavlink_message

        return mavlink_message(name, p.target_system, target_component, fields)

    # --- mode and arming commands (mavsdk_commands) -----------------------------------------

    def _commands(self, name: str) -> MavsdkCommands:
        if self._p is None:
            raise CommandFailed(f"{name}: no autopilot link")
        return self._p.commands

    async def arm(self) -> None:
        await self._commands("arm").arm()

    async def disarm(self) -> None:
        await self._commands("disarm").disarm()

    async def kill(self) -> None:
        await self._commands("kill").kill()

    async def hold(self) -> None:
        await self._commands("hold").hold()

    async def land(self) -> None:
        await self._commands("land").land()

    async def offboard_start(self) -> None:
        await self._commands("offboard start").offboard_start()

    async def offboard_stop(self) -> None:
        """Stop MAVSDK's setpoint re-sending and ask PX4 for Hold."""
        await self._commands("offboard stop").offboard_stop()

    # --- setpoints and mocap (direct, non-waiting sends: mavsdk_send) -------------------------

    def send(self, sp: Setpoint) -> bool:
        """Send one offboard setpoint (fire and forget); ``False`` when it could not go."""
        p = self._p
        return False if p is None else p.setpoints.send(sp)

    def send_mocap(self, sample: MocapSample) -> bool:
        """Forward one pose to PX4 (world NED / body FRD) as configured."""
        p = self._p
        return False if p is None else p.mocap.send(sample, self._reset_counter)

    def bump_reset_counter(self) -> None:
        """Tell PX4 the vision frame jumped (the estimator reset to the mocap pose)."""
        self._reset_counter = (self._reset_counter + 1) & 0xFF

    # --- blocking calls: only for the setpoint watchdog's thread ---------------------------

    def hold_blocking(self) -> str:
        """Stop offboard (MAVSDK stops re-sending, PX4 gets Hold); else Hold; else Land
        (:meth:`MavsdkCommands.hold_blocking`).

        Blocking: call from a thread of its own, never from the loop or a MAVSDK callback.
        The caller must make sure no new setpoint is sent afterwards (a new setpoint would
        restart MAVSDK's re-sending): :class:`companion.service.watchdog.SetpointWatchdog`
        gates every send.
        """
        if self._p is None:
            raise CommandFailed("no autopilot link")
        return self._p.commands.hold_blocking()
