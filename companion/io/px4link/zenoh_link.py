"""The PX4 link through PX4's own Zenoh bridge (:class:`ZenohLink`, a
:class:`~companion.io.px4link.protocol.Px4Link`): PX4 1.17+'s ``src/modules/zenoh``, which
bridges uORB topics to the Zenoh data space in rmw_zenoh's form.

Split as the MAVSDK link is: this module holds the session, PX4's state, set-up and
supervision; the commands are :mod:`.zenoh_commands`, the topics in and their checks
:mod:`.zenoh_ingest`, setpoints and mocap out :mod:`.zenoh_send`, the message mapping
:mod:`.zenoh_map` (pure), PX4's version and parameters over MAVLink :mod:`.mavsdk_params`.

**Session.** The service's own Zenoh session (``[zenoh]``) by default, or one of the
link's (``[px4] zenoh_listen`` / ``zenoh_connect``, peer mode). PX4's module is a
zenoh-pico *client* connecting to ``tcp/127.0.0.1:7447`` by default (``Kconfig``
``ZENOH_DEFAULT_LOCATOR`` on POSIX, ``tcp/10.41.10.1:7447`` on boards; ``zenoh config net``
changes it): the service (or a router beside it) listens there.

**Keys.** PX4's: ``<ZENOH_DOMAIN_ID>/fmu/in/<topic>/px4_msgs::msg::dds_::<Type>_/RIHS01_<hash>``
(:mod:`companion.io.px4_zenoh`); the link subscribes with ``*`` for the hash (a PX4 built
from other message definitions is still heard; a layout mismatch then shows as decode
rejections) and publishes with the release/1.18 hash PX4 subscribes with.

**Time.** PX4 stamps every message it receives itself (the module overwrites
``timestamp`` on arrival), so only ``timestamp_sample`` fields need PX4's clock: the
visual odometry's is the mocap pose's measurement time mapped onto PX4's boot clock
through the IMU's clock mapping (``sensor_combined.timestamp`` against arrival, the
lowest difference: :class:`~companion.io.px4link.clock.BootClockMapper`). That puts the
pose up to one minimum one-way latency (sub-millisecond on a wired link) late on PX4's
clock. With the pose's own measurement time in ``timestamp_sample``, ``EKF2_EV_DELAY``
should be near 0 on this link (it is *added* to the stamp's delay). ``timesync_status``
(PX4's MAVLink or uXRCE-DDS time sync) is kept for status only.

**Connection.** Connected while ``vehicle_status`` keeps arriving (PX4 publishes it at
least at 1 Hz, commander's loop; :data:`STATUS_TIMEOUT_S` of silence = disconnected, as
MAVSDK's 3 s heartbeat rule); the link's round trip is not measured (no TIMESYNC on the
bridge: :attr:`rtt_s` is NaN and the slow-link switch uses the IMU's lateness).

**Safety.** Nothing re-sends a setpoint on this link (MAVSDK's offboard plugin did, at
20 Hz): a stalled service stops PX4's offboard signal at once, PX4 leaves Offboard after
``COM_OF_LOSS_T`` on its own, and the setpoint watchdog commands Hold before that
(:meth:`hold_blocking`). ``offboard_stop`` is Hold (there is nothing to stop).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from companion.io.px4 import Setpoint
from companion.io.px4_zenoh import subscriber_key
from companion.io.px4link import zenoh_map as zm
from companion.io.px4link.mavsdk_ingest import IngestLimits, IngestView
from companion.io.px4link.mavsdk_params import MavlinkParams
from companion.io.px4link.protocol import (
    ChangeValue,
    CommandFailed,
    FlightMode,
    LandedState,
    LinkCounts,
)
from companion.io.px4link.zenoh_commands import ZenohCommands
from companion.io.px4link.zenoh_ingest import ZenohIngest
from companion.io.px4link.zenoh_send import ZenohSender
from companion.io.rmw_session import RmwNode
from companion.px4_params import Finding, Px4Context
from companion.types import ImuSample, MocapSample

log = logging.getLogger(__name__)

#: the state PX4 reports through :meth:`ZenohLink._changed` (attribute names)
#: no vehicle_status for this long: PX4 is gone (MAVSDK: 3 s without HEARTBEAT)
STATUS_TIMEOUT_S = 3.0
#: how often the link looks at the silence (s)
WATCH_PERIOD_S = 0.2
#: the ROS 2 node the link's publishers belong to
NODE_NAME = "companion_px4"
#: how long connect waits for the MAVLink autopilot (PX4's version) after the bridge
#: answered; the parameter check looks for it again later (:meth:`MavlinkParams.read`)
PARAMS_CONNECT_S = 5.0


class ZenohLink(IngestView):
    """PX4 through its Zenoh bridge (module docstring). State as :class:`MavsdkLink`'s:
    updated on the loop (``connected``, ``armed``, ``flight_mode``, ``landed_state``,
    ``local_position_ok``) or atomically by Zenoh's threads (the telemetry slots)."""

    def __init__(
        self,
        *,
        domain_id: int = 0,
        namespace: str = "",
        session: zenoh.Session | None = None,
        own_session: zenoh.Config | None = None,
        imu_rate_hz: float = 200.0,
        command_timeout_s: float = 3.0,
        mocap_forward: bool = True,
        limits: IngestLimits | None = None,
        params: MavlinkParams | None = None,
    ) -> None:
        self.domain_id = domain_id
        self.namespace = namespace
        self.session = session  # the service's (set before connect when own_session is None)
        self._own_config = own_session
        self._own: zenoh.Session | None = None
        self.imu_rate_hz = imu_rate_hz
        self.command_timeout_s = command_timeout_s
        self.mocap_forward = mocap_forward
        self.params = params
        self.on_imu: Callable[[ImuSample], None] | None = None
        self.on_change: Callable[[str, ChangeValue], None] | None = None
        self._ingest: ZenohIngest = ZenohIngest(limits or IngestLimits())
        self._node: RmwNode | None = None
        self._sender: ZenohSender | None = None
        self._commands: ZenohCommands | None = None
        self._subs: list[Any] = []
        self._watch: asyncio.TimerHandle | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._open = False
        # state (loop side)
        self.connected = False
        self.armed: bool | None = None
        self.armed_known = asyncio.Event()
        self.flight_mode: FlightMode | None = None
        self.landed_state: LandedState | None = None
        self.local_position_ok: bool | None = None
        self.statustexts: deque[str] = deque(maxlen=50)
        self.autopilot_version: tuple[int, int, int] | None = None
        self.px4_findings: list[Finding] | None = None
        self.px4_refusal = "PX4 parameters not read yet"
        self.of_loss_timeout_s = 1.0
        self._reset_counter = 0

    # --- PX4's telemetry ---------------------------------------------------------------------

    @property
    def ekf_origin(self) -> tuple[float, float, float] | None:
        """EKF2's origin as ``vehicle_local_position`` reports it (``ref_lat``, ``ref_lon``,
        ``ref_alt``); the set-up clears it before it sets the origin again."""
        return self._ingest.ekf_origin

    @ekf_origin.setter
    def ekf_origin(self, value: tuple[float, float, float] | None) -> None:
        self._ingest.ekf_origin = value

    @property
    def rtt_s(self) -> float:
        """Not measured on this link (module docstring): NaN."""
        return math.nan

    @property
    def timesync_status(self) -> Mapping[str, Any] | None:
        """PX4's last ``timesync_status`` (its own time sync, for status)."""
        return self._ingest.timesync

    @property
    def counts(self) -> LinkCounts:
        ing, s = self._ingest, self._sender
        imu = {
            "imu_arrived": ing.imu_arrived,
            "imu_received": ing.imu_received,
            "imu_dropped": ing.imu_dropped,
        }
        if s is None:
            return LinkCounts(**imu)
        return LinkCounts(s.setpoints.sent, s.setpoints.errors, s.mocap.sent, s.mocap.errors, **imu)

    def px4_time_us(self, t_monotonic_s: float) -> int:
        """A monotonic time (s) on PX4's boot clock (us): 0 before the IMU's first sample."""
        return zm.px4_time_us(t_monotonic_s, self._ingest.boot_offset_s)

    # --- connection --------------------------------------------------------------------------

    async def connect(self, timeout_s: float) -> bool:
        """Declare the publishers and subscribers on the session, wait for PX4's
        ``vehicle_status`` (``False`` when none came within ``timeout_s``), then read PX4's
        version over MAVLink when :attr:`params` is set."""
        loop = self._loop = asyncio.get_running_loop()
        session = self.session
        if self._own_config is not None:
            session = self._own = await loop.run_in_executor(None, zenoh.open, self._own_config)
        if session is None:
            raise CommandFailed("PX4 Zenoh link: no Zenoh session")
        self._open = True
        ingest = self._ingest
        ingest.attach(loop, self._deliver_imu, lambda stamp_us: self._changed("restart", stamp_us))

        def post(name: str, value: ChangeValue) -> None:  # Zenoh thread -> loop
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._changed, name, value)

        ingest.post = post
        self._node = node = RmwNode(session, self.domain_id, NODE_NAME)
        self._sender = sender = ZenohSender(node, self.namespace)
        self._commands = commands = ZenohCommands(
            sender.send_command,
            self.command_timeout_s,
            self._target,
            lambda: self.px4_time_us(time.monotonic()),
            lambda: self._open,
        )
        ingest.on_ack = commands.on_ack
        for topic, type_name in zm.SUBSCRIBED:
            key = subscriber_key(
                topic, type_name, domain_id=self.domain_id, namespace=self.namespace
            )
            self._subs.append(session.declare_subscriber(key, self._receiver(type_name)))
        self._schedule_watch()
        end = time.monotonic() + timeout_s
        while ingest.status is None:
            if time.monotonic() >= end:
                return False
            await asyncio.sleep(0.02)
        if self.params is not None:
            left = min(PARAMS_CONNECT_S, max(1.0, end - time.monotonic()))
            if await self.params.connect(left):
                self.autopilot_version = self.params.version
            else:
                log.warning(
                    "PX4's version and parameters: no autopilot answered on %s", self.params.url
                )
        return True

    def _receiver(self, type_name: str) -> Callable[[zenoh.Sample], None]:
        receive = self._ingest.receive

        def on_sample(sample: zenoh.Sample) -> None:  # Zenoh thread
            receive(type_name, sample.payload.to_bytes())

        return on_sample

    def _target(self) -> tuple[int, int]:
        """PX4's (system id, component id) from its ``vehicle_status`` (1, 1 until then)."""
        st = self._ingest.status
        if st is None:
            return 1, 1
        return int(st.get("system_id") or 1), int(st.get("component_id") or 1)

    def _schedule_watch(self) -> None:
        loop = self._loop
        if loop is not None and self._open:
            self._watch = loop.call_later(WATCH_PERIOD_S, self._watch_silence)

    def _watch_silence(self) -> None:  # the loop
        if self.connected and (
            self._ingest.age_s("VehicleStatus", time.monotonic()) > STATUS_TIMEOUT_S
        ):
            self._ingest.forget("connected")  # the next vehicle_status reconnects
            self._changed("connected", False)
        self._schedule_watch()

    async def request_rates(self) -> None:
        """Nothing to ask: PX4's bridge publishes every uORB update of its topics (the
        rates are PX4's own, ``zenoh.cpp`` ``run``)."""

    def close(self) -> None:
        """Undeclare everything (idempotent); close the link's own session."""
        self._open = False
        self.connected = False
        if self._watch is not None:
            self._watch.cancel()
            self._watch = None
        subs, self._subs = self._subs, []
        for sub in subs:
            with contextlib.suppress(Exception):
                sub.undeclare()
        node, self._node = self._node, None
        if node is not None:
            node.close()
        if self.params is not None:
            self.params.close()
        own, self._own = self._own, None
        if own is not None:
            with contextlib.suppress(Exception):
                own.close()  # type: ignore[no-untyped-call]

    def send_timesync(self) -> None:
        """No TIMESYNC on PX4's bridge (module docstring)."""

    # --- PX4 set-up ----------------------------------------------------------------------------

    def send_ekf_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> bool:
        """``VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN`` to EKF2 (``EKF2.cpp`` reads it from
        ``vehicle_command``; ``vehicle_local_position`` shows it taken: :attr:`ekf_origin`),
        and SET_GPS_GLOBAL_ORIGIN over MAVLink when the parameter side is connected (the
        same command to EKF2 through PX4's MAVLink receiver)."""
        c = self._commands
        sent = c is not None and c.send_only(zm.ekf_origin_command(lat_deg, lon_deg, alt_m))
        if self.params is not None and self.params.send_ekf_origin(lat_deg, lon_deg, alt_m):
            sent = True
        return sent

    def read_px4_params(self, ctx: Px4Context) -> list[Finding]:
        """The parameter check over MAVLink (:mod:`.mavsdk_params`; blocks: an executor).
        PX4's Zenoh bridge carries no parameters: without a MAVLink connection the check
        fails, saying so."""
        if self.params is None:
            raise CommandFailed(
                "PX4 parameters: px4.params_over_mavlink = false and PX4's Zenoh bridge "
                "carries no parameters: none were read"
            )
        try:
            return self.params.read(ctx)
        except CommandFailed:
            raise CommandFailed(
                f"PX4 parameters: no MAVLink connection on {self.params.url} answered "
                "(PX4's Zenoh bridge carries no parameters: they are read over MAVLink)"
            ) from None

    # --- mode and arming commands --------------------------------------------------------------

    def _cmds(self, name: str) -> ZenohCommands:
        if self._commands is None or not self._open:
            raise CommandFailed(f"{name}: no autopilot link")
        return self._commands

    async def arm(self) -> None:
        await self._cmds("arm").run(zm.ARM)

    async def disarm(self) -> None:
        await self._cmds("disarm").run(zm.DISARM)

    async def kill(self) -> None:
        await self._cmds("kill").run(zm.KILL)

    async def hold(self) -> None:
        await self._cmds("hold").run(zm.HOLD)

    async def land(self) -> None:
        await self._cmds("land").run(zm.LAND)

    async def offboard_start(self) -> None:
        """Offboard (DO_SET_MODE OFFBOARD). PX4 switches only with a fresh
        ``offboard_control_mode`` (``offboardCheck.cpp``): refused here, as MAVSDK refuses
        ``offboard.start`` (NO_SETPOINT_SET), before any setpoint went."""
        cmds = self._cmds("offboard start")
        if self._sender is None or self._sender.last_kind is None:
            raise CommandFailed("offboard start: no setpoint sent yet")
        await cmds.run(zm.OFFBOARD)

    async def offboard_stop(self) -> None:
        """Hold (nothing re-sends setpoints on this link: nothing to stop)."""
        await self._cmds("offboard stop").run(zm.HOLD)

    def hold_blocking(self) -> str:
        """Hold, else Land, from the setpoint watchdog's thread (blocks; never the loop)."""
        if self._commands is None or not self._open:
            raise CommandFailed("no autopilot link")
        return self._commands.hold_blocking()

    # --- setpoints and mocap -------------------------------------------------------------------

    def send(self, sp: Setpoint) -> bool:
        """One setpoint and its ``offboard_control_mode`` (fire and forget)."""
        s = self._sender
        if s is None or not self._open:
            return False
        return s.send(sp, self.px4_time_us(time.monotonic()))

    def send_mocap(self, sample: MocapSample) -> bool:
        """One pose as ``vehicle_visual_odometry``, stamped with its measurement time on
        PX4's boot clock; not sent before that clock is known (the IMU's first sample)."""
        s = self._sender
        if s is None or not self._open or not self.mocap_forward:
            return False
        t_us = self.px4_time_us(sample.t_s)
        if t_us <= 0:
            return False
        return s.send_mocap(sample, t_us, self._reset_counter)

    def bump_reset_counter(self) -> None:
        """Tell PX4 the vision frame jumped (``reset_counter``)."""
        self._reset_counter = (self._reset_counter + 1) & 0xFF
