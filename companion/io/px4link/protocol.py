"""What the service asks of PX4, whatever carries it: the typed link protocol.

:class:`Px4Link` is everything the service does with the autopilot: connect, read its
parameters, keep its message rates up, command modes and arming, send the setpoints of
each command path (:class:`companion.io.px4.Setpoint`, already in PX4's frames and units),
forward mocap poses, and report PX4's state (:class:`Px4State`, the read side the flight
director and the safety layer see). Its first implementation is MAVSDK's
(:class:`companion.io.px4link.mavsdk_link.MavsdkLink`); a second one (PX4's own Zenoh
bridge, uORB topics) implements the same protocol and nothing that uses it changes.

PX4's modes and landed states are enums (:class:`FlightMode`, :class:`LandedState`), named
as MAVSDK names them; they are :class:`enum.StrEnum` so that a comparison with the name
(``mode == "OFFBOARD"``) holds, and status and logs show the name.

Threading: every member is used from the service's asyncio loop, except
:meth:`Px4Link.hold_blocking` (the setpoint watchdog's own thread, while the loop may be
stalled) and :meth:`Px4Link.read_px4_params` (an executor: it blocks until PX4 answered).
"""

from __future__ import annotations

import enum
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol, Self, runtime_checkable

from companion.io.px4 import Px4Attitude, Px4LocalPosition, Setpoint
from companion.px4_params import Finding, Px4Context
from companion.types import ImuSample, MocapSample


class _MavsdkNamed(enum.StrEnum):
    """An enum of MAVSDK's with the member names as values, and ``UNKNOWN``."""

    @classmethod
    def from_name(cls, name: str) -> Self:
        """The member named ``name`` (``UNKNOWN`` for a name this enum does not have)."""
        return cls.__members__.get(name, cls["UNKNOWN"])


class FlightMode(_MavsdkNamed):
    """PX4's flight mode as MAVSDK reports it (``Telemetry.FlightMode``, same names)."""

    UNKNOWN = "UNKNOWN"
    READY = "READY"
    TAKEOFF = "TAKEOFF"
    HOLD = "HOLD"
    MISSION = "MISSION"
    RETURN_TO_LAUNCH = "RETURN_TO_LAUNCH"
    LAND = "LAND"
    OFFBOARD = "OFFBOARD"
    FOLLOW_ME = "FOLLOW_ME"
    MANUAL = "MANUAL"
    ALTCTL = "ALTCTL"
    POSCTL = "POSCTL"
    ACRO = "ACRO"
    STABILIZED = "STABILIZED"
    RATTITUDE = "RATTITUDE"


class LandedState(_MavsdkNamed):
    """PX4's landed state as MAVSDK reports it (``Telemetry.LandedState``, same names)."""

    UNKNOWN = "UNKNOWN"
    ON_GROUND = "ON_GROUND"
    IN_AIR = "IN_AIR"
    TAKING_OFF = "TAKING_OFF"
    LANDING = "LANDING"


class CommandFailed(RuntimeError):
    """A command to PX4 was denied, failed or timed out (message: which and why)."""


#: the value :attr:`Px4Link.on_change` reports for ``name``: ``connected``, ``armed``,
#: ``local_position_ok`` (bool), ``flight_mode`` (:class:`FlightMode`), ``landed_state``
#: (:class:`LandedState`), ``statustext`` (str), ``restart`` (int: the IMU stamp, us)
ChangeValue = bool | int | str


@dataclass(frozen=True, slots=True)
class LinkCounts:
    """What the link counted since it was made (a snapshot: :attr:`Px4Link.counts`)."""

    setpoints_sent: int = 0
    setpoint_errors: int = 0  # a setpoint that could not go (its send raised)
    mocap_sent: int = 0
    mocap_errors: int = 0
    imu_arrived: int = 0  # every IMU sample PX4 delivered, accepted or not
    imu_received: int = 0  # accepted at the ingest
    imu_dropped: int = 0  # accepted, but the hand-over queue to the loop was full


class Signal(Protocol):
    """A flag the loop can wait for (an :class:`asyncio.Event`; this module stays pure)."""

    def is_set(self) -> bool: ...
    async def wait(self) -> object: ...


class Px4State(Protocol):
    """What the flight director and the safety layer read of PX4 (the link's read side).

    PX4 reports the properties (read-only here); the service's PX4 set-up writes the two
    attributes (:meth:`companion.service.px4_actions.Px4Actions.px4_setup`)."""

    @property
    def connected(self) -> bool: ...
    @property
    def armed(self) -> bool | None: ...  # None until PX4 said
    @property
    def flight_mode(self) -> FlightMode | None: ...
    @property
    def landed_state(self) -> LandedState | None: ...
    @property
    def attitude(self) -> Px4Attitude | None: ...  # the last sample the ingest accepted
    @property
    def last_imu(self) -> ImuSample | None: ...  # the last sample the ingest accepted
    @property
    def statustexts(self) -> deque[str]: ...  # PX4's STATUSTEXT lines, newest last

    px4_refusal: str  # a dangerous PX4 parameter is wrong ("" when all are as needed)
    of_loss_timeout_s: float  # PX4's COM_OF_LOSS_T (as read; 1.0 s until then)

    def px4_data_bad(self, now_s: float) -> tuple[float, str]:
        """How long (s) PX4's IMU or attitude has delivered only rejected samples (the
        longer; 0 when both are good) and what (fault row 26)."""
        ...

    def imu_bad_s(self, now_s: float) -> float:
        """How long (s) PX4's IMU has delivered only rejected samples."""
        ...


@runtime_checkable
class Px4Link(Px4State, Protocol):
    """Everything the service asks of PX4 (see the module docstring)."""

    #: the IMU samples, in order, on the loop (set by the service before :meth:`connect`)
    on_imu: Callable[[ImuSample], None] | None
    #: PX4 changed ``name`` to the value (:data:`ChangeValue`), on the loop
    on_change: Callable[[str, ChangeValue], None] | None
    imu_rate_hz: float  # the IMU rate the link asks PX4 for
    #: PX4's flight software version, None when it did not say
    autopilot_version: tuple[int, int, int] | None
    #: the EKF origin PX4 reported back (lat deg, lon deg, alt m); None until it did
    ekf_origin: tuple[float, float, float] | None
    px4_findings: list[Finding] | None  # the last parameter check

    @property
    def armed_known(self) -> Signal: ...  # set once PX4 reported armed or disarmed
    @property
    def motion_expected(self) -> bool: ...  # the vehicle flies: the frozen checks run
    @motion_expected.setter
    def motion_expected(self, flying: bool) -> None: ...
    @property
    def local_position(self) -> Px4LocalPosition | None: ...
    @property
    def counts(self) -> LinkCounts: ...
    @property
    def imu_rejected(self) -> Mapping[str, int]: ...  # by reason
    @property
    def px4_rejected(self) -> Mapping[str, Mapping[str, int]]: ...  # by stream and reason
    @property
    def stamp_events(self) -> Mapping[str, int]: ...  # PX4 restarts, re-anchored clocks
    @property
    def rtt_s(self) -> float: ...  # link round trip (s), NaN before any
    @property
    def imu_delay_s(self) -> float: ...  # how late PX4's IMU arrives now (s)

    # connection and parameters
    async def connect(self, timeout_s: float) -> bool: ...
    def close(self) -> None: ...
    async def request_rates(self) -> None: ...
    def read_px4_params(self, ctx: Px4Context) -> list[Finding]: ...  # blocks
    def send_ekf_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> bool: ...
    def send_timesync(self) -> None: ...

    # mode and arming commands (CommandFailed when denied, failed or unanswered)
    async def arm(self) -> None: ...
    async def disarm(self) -> None: ...
    async def kill(self) -> None: ...
    async def hold(self) -> None: ...
    async def land(self) -> None: ...
    async def offboard_start(self) -> None: ...
    async def offboard_stop(self) -> None: ...
    def hold_blocking(self) -> str: ...  # the watchdog's thread: what succeeded

    # setpoints (each command path: Setpoint.kind) and mocap, fire and forget
    def send(self, sp: Setpoint) -> bool: ...
    def send_mocap(self, sample: MocapSample) -> bool: ...
    def bump_reset_counter(self) -> None: ...
