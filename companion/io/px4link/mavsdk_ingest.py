"""PX4's telemetry streams as MAVSDK delivers them, checked where they enter (fault row 26).

MAVSDK calls these callbacks on its own thread; they only check, convert and hand over,
and never call MAVSDK (a blocking call there deadlocks MAVSDK's callback thread,
docs/facts.md):

* HIGHRES_IMU (``Telemetry.Imu``) in batches: one loop wake-up per batch, stamped on the
  receiver's monotonic clock through :class:`BootClockMapper`;
* ATTITUDE_QUATERNION and LOCAL_POSITION_NED into slots the loop reads (atomic reference
  assignment);
* TIMESYNC answers: the link's round trip (with the IMU's lateness, the link delay of
  fault row 12).

Every sample is checked (:mod:`companion.io.px4`: finite, in range, a unit quaternion,
stamps that neither go back nor jump, not frozen in flight); a rejected one is counted by
stream and reason (:attr:`TelemetryIngest.px4_rejected`) and never reaches the slots or
the estimator, and :meth:`TelemetryIngest.px4_data_bad` says how long the IMU or attitude
has delivered only rejected samples (the safety supervisor holds, then lands, on it).
What MAVSDK does to them (its ``telemetry_impl.cpp``): no unit conversion of HIGHRES_IMU
(``timestamp_us = time_usec``), ATTITUDE_QUATERNION's ``time_boot_ms`` times 1000 as
``timestamp_us``, and LOCAL_POSITION_NED without its stamp; ``attitude_quaternion`` is fed
by ATTITUDE_QUATERNION only (ATTITUDE fills MAVSDK's Euler angles).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from companion.io import px4
from companion.io.px4 import (
    STAMP_OK,
    STAMP_REANCHOR,
    STAMP_RESTART,
    Px4Attitude,
    Px4LocalPosition,
    StampLimits,
    StreamCheck,
)
from companion.io.px4link.clock import BootClockMapper, median
from companion.io.px4link.protocol import ChangeValue
from companion.types import ImuSample

if TYPE_CHECKING:
    from mavsdk.plugins.mavlink_direct import MavlinkMessage
    from mavsdk.plugins.telemetry import Imu, PositionVelocityNed, Quaternion

log = logging.getLogger(__name__)

#: StreamCheck verdicts of an accepted sample
_ACCEPTED = frozenset({STAMP_OK, STAMP_RESTART, STAMP_REANCHOR})


@dataclass(frozen=True, slots=True)
class IngestLimits:
    """What a sample of PX4's streams must be to pass (``[mavlink] imu_*`` and ``px4_*``)."""

    imu_gyro_max_rad_s: float = 35.0  # the IMU's full scale
    imu_accel_max_m_s2: float = 160.0
    stamps: StampLimits = field(default_factory=StampLimits)  # the IMU's, the attitude's
    quat_norm_tolerance: float = 0.01  # how far the attitude quaternion's norm may be off 1
    position_max_m: float = 1000.0  # the local position, from the EKF origin, per axis
    velocity_max_m_s: float = 50.0
    frozen_check: bool = True  # in flight, a sample repeating the last one is frozen


def _stamp_s(stamp_us: int) -> float | None:
    """A MAVSDK stamp (us) in s; ``None`` when it has none (0)."""
    return stamp_us * 1e-6 if stamp_us > 0 else None


class TelemetryIngest:
    """The checks and hand-over of PX4's IMU, attitude and local position (module
    docstring). ``attitude``, ``last_imu``, ``local_position``: the last sample of each
    that passed; :attr:`motion_expected` (the vehicle flies) turns the frozen check on."""

    IMU_QUEUE = 256

    def __init__(self, limits: IngestLimits) -> None:
        self.limits = limits
        self._moving = False
        # slots written by MAVSDK's thread (atomic reference assignment)
        self.attitude: Px4Attitude | None = None
        self.last_imu: ImuSample | None = None
        self.local_position: Px4LocalPosition | None = None
        # where accepted samples go (the loop): attach()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._deliver: Callable[[list[ImuSample]], None] | None = None
        self._restarted: Callable[[int], None] | None = None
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
        self._imu_check = StreamCheck("imu", limits.stamps)
        self._data_lock = threading.Lock()
        self._att_check = StreamCheck("attitude", limits.stamps)
        self._pos_check = StreamCheck("local_position", None)  # MAVSDK drops its stamp
        # link delay (fault row 12): the IMU's lateness (under _imu_lock, taken once per
        # sample anyway) and TIMESYNC round trips (under _delay_lock)
        self._imu_delays: deque[float] = deque(maxlen=20)
        self._delay_lock = threading.Lock()
        self._timesync_sent: deque[int] = deque(maxlen=20)
        self._rtt: deque[float] = deque(maxlen=3)

    def attach(
        self,
        loop: asyncio.AbstractEventLoop,
        deliver: Callable[[list[ImuSample]], None],
        restarted: Callable[[int], None],
    ) -> None:
        """Hand accepted IMU batches to ``deliver`` and PX4 restarts (the IMU stamp, us) to
        ``restarted``, both on ``loop``."""
        self._loop, self._deliver, self._restarted = loop, deliver, restarted

    @property
    def motion_expected(self) -> bool:
        return self._moving

    @motion_expected.setter
    def motion_expected(self, flying: bool) -> None:
        """The vehicle flies (set by the service): the frozen checks run, unless
        :attr:`IngestLimits.frozen_check` is off."""
        self._moving = bool(flying) and self.limits.frozen_check

    # --- what the loop reads -----------------------------------------------------------------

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

    @property
    def imu_delay_s(self) -> float:
        """Median delay of the last 20 HIGHRES_IMU samples (0.1 s) beyond the smallest ever
        seen (s): how late PX4's data arrives now (the PX4 -> companion direction)."""
        return median(self._imu_delays, self._imu_lock)

    @property
    def rtt_s(self) -> float:
        """Median TIMESYNC round trip of the last 3 answers (s); NaN before any."""
        return median(self._rtt, self._delay_lock)

    def timesync_sent(self, ts1_ns: int) -> None:  # the loop
        """A TIMESYNC request went with ``ts1`` = ``ts1_ns`` (our monotonic ns): PX4 answers
        with it echoed, so :attr:`rtt_s` measures the round trip through the link."""
        with self._delay_lock:
            self._timesync_sent.append(ts1_ns)

    # --- MAVSDK's thread -----------------------------------------------------------------------

    def _verdict(
        self,
        chk: StreamCheck,
        check_values: Callable[[], None],
        values: tuple[float, ...],
        stamp_s: float | None,
        arrival_s: float,
    ) -> str:
        """One sample through its stream's checks (the caller holds the stream's lock):
        the value check (:mod:`companion.io.px4`), then the stamp and frozen checks
        (:meth:`StreamCheck.admit`); the verdict, counted."""
        try:
            check_values()
        except px4.ImuReject as exc:
            return chk.reject(exc.reason, arrival_s)
        return chk.admit(values, stamp_s, arrival_s, moving=self._moving)

    def on_imu(self, imu: Imu, _ud: object) -> None:  # MAVSDK thread
        try:
            t_arrival = time.monotonic()
            stamp_us = int(imu.timestamp_us)
            a, w = imu.acceleration_frd, imu.angular_velocity_frd
            gyro = (float(w.forward_rad_s), float(w.right_rad_s), float(w.down_rad_s))
            accel = (float(a.forward_m_s2), float(a.right_m_s2), float(a.down_m_s2))
            self.imu_values(t_arrival, stamp_us, gyro, accel)
        except Exception:
            log.exception("imu callback")

    @property
    def boot_offset_s(self) -> float:
        """The IMU clock mapping's offset (receiver monotonic - PX4 boot time, s; ``inf``
        before the first sample): ``t_px4 = t_monotonic - boot_offset_s``, the receiver's
        time on PX4's boot clock, one minimum latency early (:class:`BootClockMapper`)."""
        return self._imu_mapper.offset_s

    def imu_values(
        self,
        t_arrival: float,
        stamp_us: int,
        gyro: tuple[float, float, float],
        accel: tuple[float, float, float],
    ) -> None:
        """One IMU sample (PX4 boot stamp, us; FRD gyro rad/s and specific force m/s^2)
        through the checks and to the loop, whichever link carried it (the caller's thread,
        one at a time)."""
        lim = self.limits
        with self._imu_lock:
            self.imu_arrived += 1
            verdict = self._verdict(
                self._imu_check,
                lambda: px4.check_imu(gyro, accel, lim.imu_gyro_max_rad_s, lim.imu_accel_max_m_s2),
                gyro + accel,
                _stamp_s(stamp_us),
                t_arrival,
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
            if restarted and self._restarted is not None:
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(self._restarted, stamp_us)
            if wake:
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(self._drain_imu)

    def on_timesync(self, msg: MavlinkMessage, _ud: object) -> None:  # MAVSDK thread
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

    def _drain_imu(self) -> None:  # the loop
        with self._imu_lock:
            batch = list(self._imu_pending)
            self._imu_pending.clear()
            self._imu_wake = False
        if self._deliver is not None:
            self._deliver(batch)

    def on_attitude(self, q: Quaternion, _ud: object) -> None:  # MAVSDK thread
        try:
            t = time.monotonic()
            qv = (float(q.w), float(q.x), float(q.y), float(q.z))
            self.attitude_values(t, qv, int(q.timestamp_us))
        except Exception:  # never raise into MAVSDK
            log.exception("attitude callback")

    def attitude_values(
        self, t: float, qv: tuple[float, float, float, float], stamp_us: int
    ) -> None:
        """PX4's attitude (``q_ned_frd`` w, x, y, z; boot stamp, us) through the checks."""
        tol = self.limits.quat_norm_tolerance
        with self._data_lock:  # checked here, where it enters
            verdict = self._verdict(
                self._att_check,
                lambda: px4.check_attitude(qv, tol),
                qv,
                _stamp_s(stamp_us),
                t,
            )
        if verdict not in _ACCEPTED:
            return
        self.attitude = Px4Attitude(t, px4.q_enu_flu_from_px4(np.array(qv)))

    def on_position(self, pv: PositionVelocityNed, _ud: object) -> None:  # MAVSDK thread
        try:
            t = time.monotonic()
            p, v = pv.position, pv.velocity
            p_ned = (float(p.north_m), float(p.east_m), float(p.down_m))
            v_ned = (float(v.north_m_s), float(v.east_m_s), float(v.down_m_s))
            self.position_values(t, p_ned, v_ned)
        except Exception:
            log.exception("local position callback")

    def position_values(
        self, t: float, p_ned: tuple[float, float, float], v_ned: tuple[float, float, float]
    ) -> None:
        """PX4's local position and velocity (world NED) through the checks."""
        lim = self.limits
        with self._data_lock:
            verdict = self._verdict(
                self._pos_check,
                lambda: px4.check_local_position(
                    p_ned, v_ned, lim.position_max_m, lim.velocity_max_m_s
                ),
                p_ned + v_ned,
                None,  # MAVSDK drops LOCAL_POSITION_NED's stamp
                t,
            )
        if verdict in _ACCEPTED:
            self.local_position = Px4LocalPosition(t, np.array(p_ned), np.array(v_ned))


#: PX4 state a link keeps as attributes, changed on the loop (``IngestView._changed``)
LINK_STATE = frozenset({"connected", "armed", "flight_mode", "landed_state", "local_position_ok"})


class IngestView:
    """PX4's state as a link's ingest holds it (the read side of
    :class:`~companion.io.px4link.protocol.Px4State` both links share): each link keeps its
    :class:`TelemetryIngest` (or subclass) in ``_ingest`` and inherits these, and the
    hand-over of IMU batches and state changes to the service on the loop."""

    _ingest: TelemetryIngest
    on_imu: Callable[[ImuSample], None] | None
    on_change: Callable[[str, ChangeValue], None] | None
    armed_known: asyncio.Event
    statustexts: deque[str]
    ekf_origin: tuple[float, float, float] | None
    px4_refusal: str

    def _deliver_imu(self, batch: list[ImuSample]) -> None:  # the loop
        if self.on_imu is not None:
            for s in batch:
                self.on_imu(s)

    def _changed(self, name: str, value: ChangeValue) -> None:  # the loop
        if name == "armed":
            self.armed_known.set()
        if name == "statustext":
            self.statustexts.append(str(value))
        elif name == "restart":  # a rebooted PX4 lost its EKF origin: no takeoff until reset
            self.ekf_origin = None
            self.px4_refusal = "PX4 rebooted: its EKF origin and parameters are set up again"
        elif name not in LINK_STATE or getattr(self, name) == value:
            return
        else:
            setattr(self, name, value)
        if self.on_change is not None:
            self.on_change(name, value)

    @property
    def motion_expected(self) -> bool:
        return self._ingest.motion_expected

    @motion_expected.setter
    def motion_expected(self, flying: bool) -> None:
        self._ingest.motion_expected = flying

    @property
    def attitude(self) -> Px4Attitude | None:
        return self._ingest.attitude

    @property
    def last_imu(self) -> ImuSample | None:
        return self._ingest.last_imu

    @property
    def local_position(self) -> Px4LocalPosition | None:
        return self._ingest.local_position

    @property
    def imu_rejected(self) -> dict[str, int]:
        return self._ingest.imu_rejected

    @property
    def px4_rejected(self) -> dict[str, dict[str, int]]:
        return self._ingest.px4_rejected

    @property
    def stamp_events(self) -> dict[str, int]:
        return self._ingest.stamp_events

    def px4_data_bad(self, now_s: float) -> tuple[float, str]:
        return self._ingest.px4_data_bad(now_s)

    def imu_bad_s(self, now_s: float) -> float:
        return self._ingest.imu_bad_s(now_s)

    @property
    def imu_delay_s(self) -> float:
        return self._ingest.imu_delay_s
