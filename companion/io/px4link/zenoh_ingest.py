"""PX4's ``/fmu/out/*`` topics as its Zenoh bridge publishes them, decoded and checked where
they enter (fault row 26), as :mod:`companion.io.px4link.mavsdk_ingest` checks MAVSDK's.

Zenoh calls the subscriber callbacks on its own threads; they only decode, check, convert
and hand over (state changes reach the loop with ``call_soon_threadsafe``). What each
topic feeds (fields: px4_msgs ``release/1.18``, :mod:`companion.io.px4_msgs`):

* ``sensor_combined``: the IMU (``gyro_rad``, ``accelerometer_m_s2``, FRD; ``timestamp``
  PX4's boot time of the gyro sample, us) through the same checks and clock mapping as
  HIGHRES_IMU (:meth:`TelemetryIngest.imu_values`); the mapping's offset is PX4's boot
  clock for what the link stamps (:attr:`TelemetryIngest.boot_offset_s`);
* ``vehicle_attitude``: ``q`` (NED / FRD, w x y z; ``timestamp_sample``);
* ``vehicle_odometry``: position and velocity (NED, when ``pose_frame`` / ``velocity_frame``
  say NED) into the local-position slot;
* ``vehicle_local_position``: EKF2's origin (``ref_lat``, ``ref_lon``, ``ref_alt`` once
  ``xy_global`` and ``z_global``), read back as MAVLink's GPS_GLOBAL_ORIGIN was;
* ``vehicle_status``, ``vehicle_land_detected``, ``failsafe_flags``: armed, mode,
  landed state, PX4's failsafe, the local-position health (:mod:`.zenoh_map`);
* ``timesync_status``: kept for status (PX4 fills it from its MAVLink or uXRCE-DDS time
  sync; its ``round_trip_time`` is that link's, not this one's);
* ``vehicle_command_ack``: to the command waiting for it (:mod:`.zenoh_commands`).

A payload that does not decode (:class:`companion.io.cdr.CdrError`: truncated, too
large, another encapsulation) or whose values are not finite where they must be is
dropped and counted by topic and reason (:attr:`ZenohIngest.px4_rejected`).
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from companion.io.cdr import CdrError
from companion.io.px4_msgs import layout
from companion.io.px4link import zenoh_map as zm
from companion.io.px4link.mavsdk_ingest import IngestLimits, TelemetryIngest
from companion.io.px4link.protocol import ChangeValue

log = logging.getLogger(__name__)

Post = Callable[[str, ChangeValue], None]

#: PX4 publishes these at EKF2's 100 Hz; the service needs less (each decoded sample holds
#: the GIL on Zenoh's thread while the control loop waits): at most this often (s), the
#: rest dropped before decoding. ``vehicle_local_position`` only gives EKF2's origin here.
MIN_INTERVAL_S = {"VehicleLocalPosition": 0.5, "VehicleOdometry": 0.02}


def _floats(v: object, n: int) -> tuple[float, ...]:
    seq = tuple(float(x) for x in v)  # type: ignore[attr-defined]
    if len(seq) != n:
        raise ValueError(f"{len(seq)} values, not {n}")
    return seq


class ZenohIngest(TelemetryIngest):
    """The checks of :class:`TelemetryIngest`, fed by PX4's uORB topics (module docstring).

    ``post(name, value)`` hands a state change to the loop (the link's ``_changed``);
    ``on_ack(fields)`` receives each ``vehicle_command_ack`` addressed to the service."""

    def __init__(self, limits: IngestLimits) -> None:
        super().__init__(limits)
        self.post: Post | None = None
        self.on_ack: Callable[[Mapping[str, Any]], None] | None = None
        self._lock = threading.Lock()
        self._dropped: dict[str, dict[str, int]] = {}  # topic -> reason -> count
        self._layouts = {t: layout(t) for _topic, t in zm.SUBSCRIBED}
        #: newest arrival (receiver monotonic, s) of each topic
        self.last_arrival: dict[str, float] = {}
        self.status: Mapping[str, Any] | None = None  # the last vehicle_status
        self.failsafe_flags: Mapping[str, Any] | None = None
        self.timesync: Mapping[str, Any] | None = None
        self.ekf_origin: tuple[float, float, float] | None = None
        self._landed: bool | None = None
        self._nav_state: int | None = None
        self._failsafe: bool | None = None
        self._of_lost: bool | None = None
        self._posted: dict[str, ChangeValue] = {}

    # --- what the loop reads ---------------------------------------------------------------

    @property
    def px4_rejected(self) -> dict[str, dict[str, int]]:
        """The checks' counts (IMU, attitude, local position) and the payloads dropped at
        decoding, by topic and reason."""
        out = super().px4_rejected
        with self._lock:
            for topic, reasons in self._dropped.items():
                merged = out.setdefault(topic, {})
                for reason, n in reasons.items():
                    merged[reason] = merged.get(reason, 0) + n
        return out

    def age_s(self, type_name: str, now_s: float) -> float:
        """How long ago (s) a message of ``type_name`` arrived (``inf``: never)."""
        t = self.last_arrival.get(type_name)
        return math.inf if t is None else now_s - t

    # --- Zenoh's threads ---------------------------------------------------------------------

    def _drop(self, topic: str, reason: str) -> None:
        with self._lock:
            d = self._dropped.setdefault(topic, {})
            d[reason] = d.get(reason, 0) + 1

    def _post(self, name: str, value: ChangeValue) -> None:
        """Hand a change to the loop: state only when it changed (one wake-up per change,
        not per message), every status text."""
        if name != "statustext":
            if self._posted.get(name) == value:
                return
            self._posted[name] = value
        post = self.post
        if post is not None:
            post(name, value)

    def forget(self, name: str) -> None:
        """Post ``name`` again with its next message (the link marked it changed itself,
        e.g. ``connected`` false on silence)."""
        self._posted.pop(name, None)

    def receive(self, type_name: str, payload: bytes) -> None:
        """One payload of PX4's topic carrying ``type_name`` (a Zenoh thread)."""
        t = time.monotonic()
        gap = MIN_INTERVAL_S.get(type_name)
        if gap is not None and t - self.last_arrival.get(type_name, -math.inf) < gap:
            return
        try:
            fields = self._layouts[type_name].decode(payload)
        except CdrError as exc:
            self._drop(type_name, exc.reason)
            return
        self.last_arrival[type_name] = t
        try:
            handler = getattr(self, f"_on_{type_name}")
            handler(t, fields)
        except (TypeError, ValueError) as exc:  # a field of the wrong shape
            self._drop(type_name, "bad_field")
            log.debug("%s: %s", type_name, exc)
        except Exception:
            log.exception("%s callback", type_name)

    def _on_SensorCombined(self, t: float, f: Mapping[str, Any]) -> None:
        gyro = _floats(f["gyro_rad"], 3)
        accel = _floats(f["accelerometer_m_s2"], 3)
        self.imu_values(t, int(f["timestamp"]), gyro, accel)  # type: ignore[arg-type]

    def _on_VehicleAttitude(self, t: float, f: Mapping[str, Any]) -> None:
        q = _floats(f["q"], 4)
        stamp = int(f["timestamp_sample"]) or int(f["timestamp"])
        self.attitude_values(t, q, stamp)  # type: ignore[arg-type]

    def _on_VehicleOdometry(self, t: float, f: Mapping[str, Any]) -> None:
        if f["pose_frame"] != zm.POSE_FRAME_NED or f["velocity_frame"] != zm.VELOCITY_FRAME_NED:
            self._drop("VehicleOdometry", "frame")
            return
        p = _floats(f["position"], 3)
        v = _floats(f["velocity"], 3)
        self.position_values(t, p, v)  # type: ignore[arg-type]

    def _on_VehicleLocalPosition(self, t: float, f: Mapping[str, Any]) -> None:
        if f["xy_global"] and f["z_global"]:
            lat, lon, alt = float(f["ref_lat"]), float(f["ref_lon"]), float(f["ref_alt"])
            if (
                math.isfinite(lat + lon + alt)
                and abs(lat) <= 90.0
                and abs(lon) <= 180.0
                and abs(alt) < 1e5
            ):
                self.ekf_origin = (lat, lon, alt)
            else:
                self._drop("VehicleLocalPosition", "out_of_range")

    def _on_VehicleStatus(self, t: float, f: Mapping[str, Any]) -> None:
        self.status = f
        self._post("connected", True)
        self._post("armed", zm.armed(f))
        nav = int(f["nav_state"])
        self._nav_state = nav
        self._post("flight_mode", zm.flight_mode(nav))
        if self._landed is not None:
            self._post("landed_state", zm.landed_state(self._landed, nav))
        failsafe = bool(f["failsafe"])
        if failsafe != self._failsafe:
            if failsafe or self._failsafe is not None:
                self._post("statustext", f"PX4 failsafe {'on' if failsafe else 'off'}")
            self._failsafe = failsafe

    def _on_VehicleLandDetected(self, t: float, f: Mapping[str, Any]) -> None:
        self._landed = bool(f["landed"])
        self._post("landed_state", zm.landed_state(self._landed, self._nav_state))

    def _on_FailsafeFlags(self, t: float, f: Mapping[str, Any]) -> None:
        self.failsafe_flags = f
        # MAVSDK's health.is_local_position_ok, from PX4's own verdict
        self._post("local_position_ok", not bool(f["local_position_invalid"]))
        lost = bool(f["offboard_control_signal_lost"])
        if lost != self._of_lost:
            if self._of_lost is not None:
                self._post(
                    "statustext",
                    "PX4: offboard signal lost" if lost else "PX4: offboard signal back",
                )
            self._of_lost = lost

    def _on_TimesyncStatus(self, t: float, f: Mapping[str, Any]) -> None:
        self.timesync = f

    def _on_VehicleCommandAck(self, t: float, f: Mapping[str, Any]) -> None:
        if not zm.ack_for_us(f):
            return
        on_ack = self.on_ack
        if on_ack is not None:
            with contextlib.suppress(Exception):
                on_ack(f)
