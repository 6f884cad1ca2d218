"""The px4_msgs message layouts the project uses, in one place, and their CDR codec. Pure.

**Source.** ``PX4/px4_msgs`` branch ``release/1.18`` (commit ``598c7aa``, "Update to PX4
993f542f4d979669a5116e0800d201347638993e", 2026-07-20), ``msg/<Name>.msg``. The field lists
below are those files with comments dropped and only the constants the project uses kept;
every field, its type and array size is as there, in the same order (CDR order is the
``.msg`` order, not the uORB struct's). Compared once with the fetched px4_msgs (README,
"PX4's Zenoh bridge"): field lists identical for all seventeen types. Where ``release/1.15``
differs (same comparison, fields only) it is noted in :data:`DIFFERS_IN_1_15` (four
types); the other thirteen have the same fields in 1.15. Constants do not enter the REP-2016 type
hash (rosbags' ``hash_rihs01`` gives the same hash with or without them), so the trimmed
definitions hash as px4_msgs' own do; ``tests/unit/test_px4_msgs.py`` checks it.

**Wire format.** Plain CDR (XCDR1) little-endian behind the 4-byte encapsulation header
``00 01 00 00`` (:mod:`companion.io.cdr` explains the header), every primitive aligned to its
own size relative to the body (byte 4), no padding after the last field (what rosbags and
Fast-CDR write; up to 3 trailing padding bytes are accepted on decode, as
:func:`companion.io.cdr.decode_pose_stamped` accepts them). All seventeen messages are flat:
fixed-size primitives and fixed arrays only, so each layout is one precompiled
``struct.Struct`` and the payload size is fixed (:attr:`MsgLayout.payload_bytes`).

PX4's zenoh module deserialises with Cyclone's ``dds_stream_read`` at XCDR1
(``src/modules/zenoh/subscribers/uorb_subscriber.hpp``, commit ``0148665``), which is this
layout. The only stored copy of ``publishers/uorb_publisher.hpp`` (``0290a61``) is of the
module's older, pre-attachment era (it constructs ``Zenoh_Publisher(true)``, which the
attachment-era ``zenoh_publisher.cpp`` no longer has); it serialises with
``DDSI_RTPS_CDR_ENC_VERSION_2`` under the same XCDR1 header and publishes ``os.m_size``
bytes, the buffer's capacity. XCDR2 aligns 8-byte primitives to 4, which moves the fields
after an 8-byte member that XCDR1 would pad (of the types here: TimesyncStatus and
VehicleStatus; see :func:`xcdr2_shifted`), and the capacity leaves up to
:data:`PX4_CAPACITY_SLACK` bytes after the message. Whether the v1.18 publisher still does
either could not be read: this codec follows XCDR1 with at most 3 trailing bytes, what ROS 2
tools and rosbags read, and the simulator sends that; ``decode(max_trailing_bytes=)`` lets a
caller accept a capacity-sized payload.

**Codec.** :func:`layout` (cached) gives a :class:`MsgLayout` with ``fields``,
``encode(values)`` (missing fields zero, fixed arrays as sequences of exactly their length,
unknown names refused, numbers raw: NaN and inf pass; judging them is the ingest's job) and
``decode(payload)`` (strict: :class:`companion.io.cdr.CdrError` with a reason token:
``too_large``, ``truncated``, ``encapsulation``, ``trailing_bytes``). Arrays decode as
tuples, bools as ``bool``.

**Cost** (``timeit``, one-off runs of 100 000 calls on this 2-core x86 VM shared with
other jobs, CPython 3.11; a small ARM board is some 3-5 times slower): VehicleRatesSetpoint
``encode`` 3.0 us, ``decode`` 1.5 us, the flat fast path ``pack``/``unpack`` (positional
values in field order, one precompiled ``struct.Struct``) 0.6 us / 0.6 us; VehicleOdometry
``encode`` 6.2 us, ``decode`` 1.6 us, ``pack``/``unpack`` 0.5 us; ActuatorMotors ``encode``
1.6 us, ``decode`` 0.7 us, ``pack``/``unpack`` 0.4 us. At 250 Hz even the mapping path is
under 0.2 % of a core here.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Final

from companion.io.cdr import CDR_LE, CdrError

#: Where the layouts were read.
PX4_MSGS_REPO: Final = "PX4/px4_msgs"
PX4_MSGS_RELEASE: Final = "release/1.18"
PX4_MSGS_COMMIT: Final = "598c7aa"
#: The PX4-Autopilot commit px4_msgs' release/1.18 was generated from.
PX4_COMMIT: Final = "993f542f4d979669a5116e0800d201347638993e"
#: ROS 2 package of the types.
PACKAGE: Final = "px4_msgs"

_HEADER: Final = CDR_LE + b"\x00\x00"
_HEADER_BYTES: Final = 4
#: Longest payload :meth:`MsgLayout.decode` looks at beyond the message (padding).
MAX_TRAILING_BYTES: Final = 3
#: What an older PX4 publisher sends beyond the message at most (module docstring: its
#: buffer's capacity, ``4 + sizeof(uORB struct) + CDR_SAFETY_MARGIN 12``; a uORB struct
#: is at most some 8 bytes of padding larger than its CDR body here), for callers that
#: choose to accept it.
PX4_CAPACITY_SLACK: Final = 12 + 16

MSG_DEFINITIONS: Final[dict[str, str]] = {
    "OffboardControlMode": """
uint64 timestamp
bool position
bool velocity
bool acceleration
bool attitude
bool body_rate
bool thrust_and_torque
bool direct_actuator
""",
    "VehicleRatesSetpoint": """
uint32 MESSAGE_VERSION = 0
uint64 timestamp
float32 roll
float32 pitch
float32 yaw
float32[3] thrust_body
bool reset_integral
""",
    "VehicleTorqueSetpoint": """
uint64 timestamp
uint64 timestamp_sample
float32[3] xyz
""",
    "VehicleThrustSetpoint": """
uint64 timestamp
uint64 timestamp_sample
float32[3] xyz
""",
    "ActuatorMotors": """
uint32 MESSAGE_VERSION = 0
uint64 timestamp
uint64 timestamp_sample
uint16 reversible_flags
uint8 ACTUATOR_FUNCTION_MOTOR1 = 101
uint8 NUM_CONTROLS = 12
float32[12] control
""",
    "VehicleOdometry": """
uint32 MESSAGE_VERSION = 0
uint64 timestamp
uint64 timestamp_sample
uint8 pose_frame
uint8 POSE_FRAME_UNKNOWN = 0
uint8 POSE_FRAME_NED = 1
uint8 POSE_FRAME_FRD = 2
float32[3] position
float32[4] q
uint8 velocity_frame
uint8 VELOCITY_FRAME_UNKNOWN = 0
uint8 VELOCITY_FRAME_NED = 1
uint8 VELOCITY_FRAME_FRD = 2
uint8 VELOCITY_FRAME_BODY_FRD = 3
float32[3] velocity
float32[3] angular_velocity
float32[3] position_variance
float32[3] orientation_variance
float32[3] velocity_variance
uint8 reset_counter
int8 quality
""",
    "VehicleCommand": """
uint32 MESSAGE_VERSION = 0
uint64 timestamp
uint16 VEHICLE_CMD_NAV_RETURN_TO_LAUNCH = 20
uint16 VEHICLE_CMD_NAV_LAND = 21
uint16 VEHICLE_CMD_NAV_TAKEOFF = 22
uint16 VEHICLE_CMD_DO_SET_MODE = 176
uint16 VEHICLE_CMD_DO_FLIGHTTERMINATION = 185
uint16 VEHICLE_CMD_DO_REPOSITION = 192
uint16 VEHICLE_CMD_COMPONENT_ARM_DISARM = 400
int8 ARMING_ACTION_DISARM = 0
int8 ARMING_ACTION_ARM = 1
uint8 ORB_QUEUE_LENGTH = 8
float32 param1
float32 param2
float32 param3
float32 param4
float64 param5
float64 param6
float32 param7
uint32 command
uint8 target_system
uint8 target_component
uint8 source_system
uint16 source_component
uint8 confirmation
bool from_external
""",
    "VehicleCommandAck": """
uint32 MESSAGE_VERSION = 1
uint64 timestamp
uint8 ORB_QUEUE_LENGTH = 8
uint32 command
uint8 result
uint8 VEHICLE_CMD_RESULT_ACCEPTED = 0
uint8 VEHICLE_CMD_RESULT_TEMPORARILY_REJECTED = 1
uint8 VEHICLE_CMD_RESULT_DENIED = 2
uint8 VEHICLE_CMD_RESULT_UNSUPPORTED = 3
uint8 VEHICLE_CMD_RESULT_FAILED = 4
uint8 VEHICLE_CMD_RESULT_IN_PROGRESS = 5
uint8 VEHICLE_CMD_RESULT_CANCELLED = 6
uint8 result_param1
int32 result_param2
uint8 target_system
uint16 target_component
bool from_external
""",
    "VehicleStatus": """
uint32 MESSAGE_VERSION = 4
uint64 timestamp
uint64 armed_time
uint64 takeoff_time
uint8 arming_state
uint8 ARMING_STATE_DISARMED = 1
uint8 ARMING_STATE_ARMED = 2
uint8 latest_arming_reason
uint8 latest_disarming_reason
uint64 nav_state_timestamp
uint8 nav_state_user_intention
uint8 nav_state
uint8 NAVIGATION_STATE_MANUAL = 0
uint8 NAVIGATION_STATE_ALTCTL = 1
uint8 NAVIGATION_STATE_POSCTL = 2
uint8 NAVIGATION_STATE_AUTO_MISSION = 3
uint8 NAVIGATION_STATE_AUTO_LOITER = 4
uint8 NAVIGATION_STATE_AUTO_RTL = 5
uint8 NAVIGATION_STATE_ACRO = 10
uint8 NAVIGATION_STATE_DESCEND = 12
uint8 NAVIGATION_STATE_TERMINATION = 13
uint8 NAVIGATION_STATE_OFFBOARD = 14
uint8 NAVIGATION_STATE_STAB = 15
uint8 NAVIGATION_STATE_AUTO_TAKEOFF = 17
uint8 NAVIGATION_STATE_AUTO_LAND = 18
uint8 executor_in_charge
uint8 nav_state_display
bool accepts_offboard_setpoints
uint32 valid_nav_states_mask
uint32 can_set_nav_states_mask
uint8 hil_state
uint8 vehicle_type
uint8 VEHICLE_TYPE_ROTARY_WING = 1
bool failsafe
bool failsafe_and_user_took_over
uint8 failsafe_defer_state
bool gcs_connection_lost
uint8 gcs_connection_lost_counter
bool high_latency_data_link_lost
bool is_vtol
bool is_vtol_tailsitter
bool in_transition_mode
bool in_transition_to_fw
uint8 system_type
uint8 system_id
uint8 component_id
bool safety_button_available
bool safety_off
bool power_input_valid
bool usb_connected
bool open_drone_id_system_present
bool open_drone_id_system_healthy
bool parachute_system_present
bool parachute_system_healthy
bool traffic_avoidance_system_present
bool rc_calibration_in_progress
bool calibration_enabled
bool pre_flight_checks_pass
""",
    "VehicleAttitude": """
uint32 MESSAGE_VERSION = 0
uint64 timestamp
uint64 timestamp_sample
float32[4] q
float32[4] delta_q_reset
uint8 quat_reset_counter
""",
    "SensorCombined": """
uint64 timestamp
int32 RELATIVE_TIMESTAMP_INVALID = 2147483647
float32[3] gyro_rad
uint32 gyro_integral_dt
int32 accelerometer_timestamp_relative
float32[3] accelerometer_m_s2
uint32 accelerometer_integral_dt
uint8 accelerometer_clipping
uint8 gyro_clipping
uint8 accel_calibration_count
uint8 gyro_calibration_count
""",
    "VehicleLandDetected": """
uint32 MESSAGE_VERSION = 0
uint64 timestamp
bool freefall
bool ground_contact
bool maybe_landed
bool landed
bool in_ground_effect
bool in_descend
bool has_low_throttle
bool vertical_movement
bool horizontal_movement
bool rotational_movement
bool close_to_ground_or_skipped_check
bool at_rest
""",
    "FailsafeFlags": """
uint64 timestamp
uint32 mode_req_angular_velocity
uint32 mode_req_attitude
uint32 mode_req_local_alt
uint32 mode_req_local_position
uint32 mode_req_local_position_relaxed
uint32 mode_req_global_position
uint32 mode_req_global_position_relaxed
uint32 mode_req_mission
uint32 mode_req_offboard_signal
uint32 mode_req_home_position
uint32 mode_req_wind_and_flight_time_compliance
uint32 mode_req_prevent_arming
uint32 mode_req_manual_control
uint32 mode_req_other
bool angular_velocity_invalid
bool attitude_invalid
bool local_altitude_invalid
bool local_position_invalid
bool local_position_invalid_relaxed
bool local_velocity_invalid
bool global_position_invalid
bool global_position_invalid_relaxed
bool auto_mission_missing
bool offboard_control_signal_lost
bool home_position_invalid
bool manual_control_signal_lost
bool gcs_connection_lost
uint8 battery_warning
bool battery_low_remaining_time
bool battery_unhealthy
bool fd_critical_failure
bool fd_esc_arming_failure
bool fd_imbalanced_prop
bool fd_motor_failure
bool fd_alt_loss
bool geofence_breached
bool mission_failure
bool vtol_fixed_wing_system_failure
bool wind_limit_exceeded
bool flight_time_limit_exceeded
bool position_accuracy_low
bool navigator_failure
bool parachute_unhealthy
bool remote_id_unhealthy
bool gnss_lost
""",
    "TimesyncStatus": """
uint64 timestamp
uint8 SOURCE_PROTOCOL_UNKNOWN = 0
uint8 SOURCE_PROTOCOL_MAVLINK = 1
uint8 SOURCE_PROTOCOL_DDS = 2
uint8 source_protocol
uint64 remote_timestamp
int64 observed_offset
int64 estimated_offset
uint32 round_trip_time
""",
    "VehicleLocalPosition": """
uint32 MESSAGE_VERSION = 1
uint64 timestamp
uint64 timestamp_sample
bool xy_valid
bool z_valid
bool v_xy_valid
bool v_z_valid
float32 x
float32 y
float32 z
float32[2] delta_xy
uint8 xy_reset_counter
float32 delta_z
uint8 z_reset_counter
float32 vx
float32 vy
float32 vz
float32 z_deriv
float32[2] delta_vxy
uint8 vxy_reset_counter
float32 delta_vz
uint8 vz_reset_counter
float32 ax
float32 ay
float32 az
float32 heading
float32 heading_var
float32 unaided_heading
float32 delta_heading
uint8 heading_reset_counter
bool heading_good_for_control
float32 tilt_var
bool xy_global
bool z_global
uint64 ref_timestamp
float64 ref_lat
float64 ref_lon
float32 ref_alt
bool dist_bottom_valid
float32 dist_bottom
float32 dist_bottom_var
float32 delta_dist_bottom
uint8 dist_bottom_reset_counter
uint8 dist_bottom_sensor_bitfield
float32 eph
float32 epv
float32 evh
float32 evv
bool dead_reckoning
float32 vxy_max
float32 vz_max
float32 hagl_min
float32 hagl_max_z
float32 hagl_max_xy
""",
    "VehicleAttitudeSetpoint": """
uint32 MESSAGE_VERSION = 1
uint64 timestamp
float32 yaw_sp_move_rate
float32[4] q_d
float32[3] thrust_body
""",
    "TrajectorySetpoint": """
uint32 MESSAGE_VERSION = 0
uint64 timestamp
float32[3] position
float32[3] velocity
float32[3] acceleration
float32[3] jerk
float32 yaw
float32 yawspeed
""",
}

#: Field differences of ``release/1.15`` from ``release/1.18`` (the types not named have
#: the same fields in both; compared with ``git show release/1.15:msg/X.msg``).
DIFFERS_IN_1_15: Final[dict[str, str]] = {
    "VehicleStatus": (
        "1.15 lacks nav_state_display and accepts_offboard_setpoints, has uint16 "
        "failure_detector_status after can_set_nav_states_mask, and bool "
        "avoidance_system_required, avoidance_system_valid where 1.18 has "
        "traffic_avoidance_system_present"
    ),
    "FailsafeFlags": (
        "1.15 lacks mode_req_global_position_relaxed, global_position_invalid_relaxed, "
        "fd_alt_loss, navigator_failure, parachute_unhealthy, remote_id_unhealthy, "
        "gnss_lost; has local_position_accuracy_low (1.18: position_accuracy_low); the fd_* "
        "flags sit after the geofence/mission flags"
    ),
    "VehicleAttitudeSetpoint": (
        "1.15 has float32 roll_body, pitch_body, yaw_body before yaw_sp_move_rate and bool "
        "reset_integral, fw_control_yaw_wheel after thrust_body (MESSAGE_VERSION 1 in 1.18)"
    ),
    "VehicleLocalPosition": (
        "1.15 has dist_bottom before dist_bottom_valid, no dist_bottom_var, "
        "delta_dist_bottom, dist_bottom_reset_counter, and one hagl_max (1.18: hagl_max_z, "
        "hagl_max_xy)"
    ),
}

# --- parsing -------------------------------------------------------------------------------

#: ROS 2 primitive -> (struct code, size in bytes); ``bool`` is one byte 0/1.
_PRIMITIVES: Final[dict[str, tuple[str, int]]] = {
    "bool": ("?", 1),
    "byte": ("B", 1),
    "char": ("B", 1),
    "uint8": ("B", 1),
    "int8": ("b", 1),
    "uint16": ("H", 2),
    "int16": ("h", 2),
    "uint32": ("I", 4),
    "int32": ("i", 4),
    "uint64": ("Q", 8),
    "int64": ("q", 8),
    "float32": ("f", 4),
    "float64": ("d", 8),
}
_FIELD_RE = re.compile(r"([a-z0-9]+)(?:\[(\d+)\])?\s+([A-Za-z_][A-Za-z0-9_]*)")
_CONST_RE = re.compile(r"([a-z0-9]+)\s+([A-Z_][A-Z0-9_]*)\s*=\s*(\S+)")
_INT_LIMITS: Final = {
    "B": (0, 0xFF), "b": (-0x80, 0x7F), "H": (0, 0xFFFF), "h": (-0x8000, 0x7FFF),
    "I": (0, 0xFFFFFFFF), "i": (-(2**31), 2**31 - 1), "Q": (0, 2**64 - 1),
    "q": (-(2**63), 2**63 - 1),
}  # fmt: skip


@dataclass(frozen=True, slots=True)
class Field:
    """One field: ``ros_type`` a primitive, ``count`` the fixed array length (``None`` for a
    scalar), ``offset`` its byte offset in the CDR body (after the 4-byte header)."""

    name: str
    ros_type: str
    count: int | None
    offset: int

    @property
    def size(self) -> int:
        return _PRIMITIVES[self.ros_type][1] * (self.count or 1)


def _align(offset: int, size: int) -> int:
    return (offset + size - 1) // size * size


def _parse(name: str, text: str) -> tuple[tuple[Field, ...], dict[str, int | float], int]:
    fields: list[Field] = []
    constants: dict[str, int | float] = {}
    offset = 0
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        m = _CONST_RE.fullmatch(line)
        if m is not None:
            value = m[3]
            constants[m[2]] = float(value) if m[1].startswith("float") else int(value, 0)
            continue
        m = _FIELD_RE.fullmatch(line)
        if m is None or m[1] not in _PRIMITIVES:
            raise ValueError(f"{name}: cannot read {line!r} (flat primitives only)")
        size = _PRIMITIVES[m[1]][1]
        offset = _align(offset, size)
        count = int(m[2]) if m[2] is not None else None
        f = Field(m[3], m[1], count, offset)
        fields.append(f)
        offset += f.size
    return tuple(fields), constants, offset


def xcdr2_shifted(name: str) -> list[str]:
    """The fields of ``name`` whose offset would differ if 8-byte primitives were aligned
    to 4 (XCDR2) instead of 8 (module docstring); empty when the two layouts coincide."""
    moved = []
    off = 0
    for f in layout(name).fields:
        size = _PRIMITIVES[f.ros_type][1]
        off = _align(off, min(size, 4))
        if off != f.offset:
            moved.append(f.name)
        off += f.size
    return moved


# --- the codec -----------------------------------------------------------------------------


class MsgLayout:
    """One px4_msgs type's CDR layout (module docstring). Thread-safe (immutable)."""

    def __init__(self, name: str, text: str) -> None:
        self.name = name
        self.ros_type = f"{PACKAGE}/msg/{name}"
        self.fields, self.constants, self.body_bytes = _parse(name, text)
        self.payload_bytes = _HEADER_BYTES + self.body_bytes
        fmt = ["<"]
        at = 0
        for f in self.fields:
            if f.offset > at:
                fmt.append(f"{f.offset - at}x")
            code = _PRIMITIVES[f.ros_type][0]
            fmt.append(f"{f.count}{code}" if f.count is not None else code)
            at = f.offset + f.size
        #: the body as one precompiled struct, values flat in field order
        self.struct = struct.Struct("".join(fmt))
        self._by_name = {f.name: f for f in self.fields}
        self._defaults: list[object] = []
        self._slices: list[tuple[str, int, int | None]] = []  # name, start, count
        for f in self.fields:
            zero: object = False if f.ros_type == "bool" else 0
            if f.ros_type.startswith("float"):
                zero = 0.0
            self._slices.append((f.name, len(self._defaults), f.count))
            self._defaults.extend([zero] * (f.count or 1))
        self.field_names = tuple(f.name for f in self.fields)

    def __repr__(self) -> str:
        return f"MsgLayout({self.name!r}, {len(self.fields)} fields, {self.payload_bytes} B)"

    # flat fast path
    def pack(self, *values: object) -> bytes:
        """The payload for the flat values in field order (arrays spread out); no checks
        beyond ``struct``'s (:class:`CdrError` reason ``encode``)."""
        try:
            return _HEADER + self.struct.pack(*values)
        except struct.error as exc:
            raise CdrError("encode", f"{self.name}: {exc}") from None

    def unpack(
        self,
        payload: bytes | bytearray | memoryview,
        *,
        max_trailing_bytes: int = MAX_TRAILING_BYTES,
    ) -> tuple[object, ...]:
        """The flat values of a payload (checked as :meth:`decode` checks it)."""
        self._check(payload, max_trailing_bytes)
        return self.struct.unpack_from(payload, _HEADER_BYTES)

    def flat(self, values: Mapping[str, object]) -> list[object]:
        """``values`` spread into :meth:`pack`'s order; missing fields zero."""
        flat = list(self._defaults)
        unknown = [k for k in values if k not in self._by_name]
        if unknown:
            raise CdrError("encode", f"{self.name} has no field {unknown[0]!r}")
        for name, start, count in self._slices:
            if name not in values:
                continue
            v = values[name]
            if count is None:
                flat[start] = v
                continue
            if not isinstance(v, Sequence) and not hasattr(v, "__len__"):
                raise CdrError("encode", f"{self.name}.{name} must be {count} values")
            seq = list(v)  # type: ignore[call-overload]
            if len(seq) != count:
                raise CdrError("encode", f"{self.name}.{name} has {len(seq)} values, not {count}")
            flat[start : start + count] = seq
        return flat

    def encode(self, values: Mapping[str, object]) -> bytes:
        """The CDR payload of ``values`` (module docstring: missing fields zero, arrays of
        exactly their length, unknown names refused, numbers raw)."""
        return self.pack(*self.flat(values))

    def _check(self, payload: bytes | bytearray | memoryview, max_trailing: int) -> None:
        n = len(payload)
        if n > self.payload_bytes + max_trailing:
            raise CdrError(
                "too_large" if n > 4 * self.payload_bytes else "trailing_bytes",
                f"{n} bytes for a {self.name} of {self.payload_bytes} bytes",
            )
        if n < _HEADER_BYTES:
            raise CdrError("truncated", f"{n} bytes cannot hold the encapsulation header")
        if bytes(payload[0:2]) != CDR_LE:
            raise CdrError(
                "encapsulation",
                f"representation {bytes(payload[0:2]).hex()} is not CDR_LE (PX4 sends 0001)",
            )
        if n < self.payload_bytes:
            raise CdrError("truncated", f"{n} bytes, a {self.name} is {self.payload_bytes}")

    def decode(
        self,
        payload: bytes | bytearray | memoryview,
        *,
        max_trailing_bytes: int = MAX_TRAILING_BYTES,
    ) -> dict[str, object]:
        """The fields of one payload (strict; module docstring). ``max_trailing_bytes``:
        how many bytes may follow the message (3, XTypes padding, by default; a caller that
        meets a PX4 sending its buffer's capacity may allow :data:`PX4_CAPACITY_SLACK`
        more)."""
        raw = self.unpack(payload, max_trailing_bytes=max_trailing_bytes)
        out: dict[str, object] = {}
        for name, start, count in self._slices:
            out[name] = raw[start] if count is None else tuple(raw[start : start + count])
        return out


@cache
def layout(name: str) -> MsgLayout:
    """The layout of px4_msgs type ``name`` (``"VehicleOdometry"``), compiled once."""
    try:
        text = MSG_DEFINITIONS[name]
    except KeyError:
        raise KeyError(f"{name!r} is not among the px4_msgs layouts here") from None
    return MsgLayout(name, text)


def ros_type(name: str) -> str:
    """``VehicleOdometry`` -> ``px4_msgs/msg/VehicleOdometry``."""
    return f"{PACKAGE}/msg/{name}"


def finite(values: Mapping[str, object], names: Sequence[str]) -> str | None:
    """The first of ``names`` in ``values`` holding a non-finite float (or ``None``): for
    callers that judge numbers (the codec does not)."""
    for n in names:
        v = values.get(n)
        items = v if isinstance(v, tuple | list) else (v,)
        for x in items:
            if isinstance(x, float) and not math.isfinite(x):
                return n
    return None
