"""ROS 2 ``geometry_msgs/msg/PoseStamped`` in CDR, as ``zenoh-bridge-ros2dds`` and
``rmw_zenoh`` carry it, and ``nav_msgs/msg/Odometry`` (encoding only) for the service's
optional ROS 2 output.

Pure (no I/O, no zenoh): bytes in, a :class:`PoseStampedMsg` out, and back;
:func:`encode_odometry` for an :class:`OdometryMsg`.

Wire format (OMG CDR / XCDR1 "plain CDR", DDSI-RTPS 2.5 section 10 encapsulation):

* a 4-byte **encapsulation header**: representation identifier ``00 01`` (CDR_LE) or
  ``00 00`` (CDR_BE), then 2 option bytes. XTypes 1.3 section 7.6.3.1.2 puts in the two
  low bits of the last option byte the number of padding bytes (0..3) that follow the
  payload to reach a 4-byte boundary; RTPS leaves the options otherwise unspecified.
* the **body**, every primitive aligned to its own size *relative to the end of the
  encapsulation header* (byte 4 of the buffer), as Fast-CDR, Cyclone DDS and rosbags do::

      body offset  field                                   type
      0            header.stamp.sec                         int32
      4            header.stamp.nanosec                     uint32
      8            len(header.frame_id) + 1 (NUL included)  uint32
      12           frame_id bytes (UTF-8), then NUL         char[len]
      align 8      pose.position.x, .y, .z                  float64 x 3
      +24          pose.orientation.x, .y, .z, .w           float64 x 4

  With ``frame_id = "world"`` the message is 84 bytes (80-byte body); it ends on an
  8-byte boundary, so the XTypes padding is zero for every PoseStamped.

Decoding is strict: any payload that is not exactly one PoseStamped raises
:class:`CdrError`, whose ``reason`` is a short stable token (for counting rejections):

``too_large``        the payload exceeds ``max_payload_bytes`` (checked before anything else)
``truncated``        the buffer ends before the message does
``encapsulation``    not plain CDR (PL_CDR, XCDR2, garbage, ...)
``string_length``    frame_id length 0 (no NUL) or above ``max_frame_id_bytes``
``string_terminator`` frame_id is not NUL-terminated, or holds an embedded NUL
``frame_id_utf8``    frame_id is not valid UTF-8
``trailing_bytes``   more than 3 bytes follow the message, or fewer/more than the
                     header's XTypes padding count says

``nav_msgs/msg/Odometry`` follows the same rules (strings as ``uint32`` length with the
NUL, then the bytes; ``float64`` aligned to 8 from the body's start)::

      0            header.stamp.sec, .nanosec, len(frame_id)+1, frame_id, NUL
      align 4      len(child_frame_id)+1, child_frame_id, NUL
      align 8      pose.pose.position (3), .orientation x, y, z, w (4)   float64
      +56          pose.covariance                                       float64 x 36
      +288         twist.twist.linear (3), .angular (3)                  float64
      +48          twist.covariance                                      float64 x 36

Its body ends on an 8-byte boundary too (no XTypes padding); ``tests/unit/test_rmw_zenoh.py``
checks the bytes against ``rosbags``' serialiser.

Numbers are returned raw (NaN, inf, non-unit quaternions, ``nanosec >= 1e9`` pass
through): judging them is the ingest's job (:mod:`companion.io.mocap`). Trailing padding of
up to 3 bytes is accepted, as rosbags accepts it. Quaternions keep ROS's (x, y, z, w)
order here; :func:`companion.frames.quat_xyzw_to_wxyz` reorders them where they are used.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Final

#: ROS 2 type name of the message this module encodes.
POSE_STAMPED_TYPENAME: Final = "geometry_msgs/msg/PoseStamped"

#: ROS 2 type name of the odometry message :func:`encode_odometry` writes.
ODOMETRY_TYPENAME: Final = "nav_msgs/msg/Odometry"

#: Encapsulation identifiers (DDSI-RTPS 2.5 table 10.3).
CDR_BE: Final = b"\x00\x00"
CDR_LE: Final = b"\x00\x01"

#: Default upper bound on an accepted payload, bytes (a PoseStamped is about 100 bytes).
DEFAULT_MAX_PAYLOAD_BYTES: Final = 4096
#: Default upper bound on the frame_id length field, bytes including the NUL.
DEFAULT_MAX_FRAME_ID_BYTES: Final = 256

_HEADER_BYTES: Final = 4
_STAMP_LEN = {"<": struct.Struct("<iII"), ">": struct.Struct(">iII")}
_POSE = {"<": struct.Struct("<7d"), ">": struct.Struct(">7d")}
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1
_UINT32_MAX = 2**32 - 1


class CdrError(ValueError):
    """A payload is not a well-formed PoseStamped; ``reason`` is a short token for counting."""

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


@dataclass(frozen=True, slots=True)
class PoseStampedMsg:
    """A decoded ``geometry_msgs/msg/PoseStamped``, in the sender's frames and clock.

    ``position_m`` is ``pose.position`` (m) and ``orientation_xyzw`` is
    ``pose.orientation`` in ROS order (x, y, z, w), both in whatever frame the sender
    uses (``frame_id``); ``stamp_sec``/``stamp_nanosec`` are ``header.stamp`` on the
    sender's clock.
    """

    stamp_sec: int
    stamp_nanosec: int
    frame_id: str
    position_m: tuple[float, float, float]
    orientation_xyzw: tuple[float, float, float, float]

    @property
    def stamp_s(self) -> float:
        """``header.stamp`` as float seconds on the sender's clock (ns resolution lost)."""
        return self.stamp_sec + self.stamp_nanosec * 1e-9


def stamp_from_seconds(t_s: float) -> tuple[int, int]:
    """Split a time in seconds into ROS ``builtin_interfaces/Time`` (sec, nanosec).

    ``nanosec`` is in ``[0, 1e9)`` also for negative times (ROS's convention).
    """
    total_ns = round(t_s * 1e9)
    sec, nanosec = divmod(total_ns, 1_000_000_000)
    return int(sec), int(nanosec)


def _align(offset: int, size: int) -> int:
    return (offset + size - 1) & ~(size - 1)


def encode_pose_stamped(msg: PoseStampedMsg, *, little_endian: bool = True) -> bytes:
    """Serialise ``msg`` as CDR with its 4-byte encapsulation header.

    Non-finite numbers are encoded as given (the simulator's fault hooks need them);
    a ``stamp_sec`` outside int32, ``stamp_nanosec`` outside uint32, or a ``frame_id``
    with a NUL raise :class:`CdrError` (reason ``encode``).
    """
    if not _INT32_MIN <= msg.stamp_sec <= _INT32_MAX:
        raise CdrError("encode", f"stamp_sec {msg.stamp_sec} does not fit int32")
    if not 0 <= msg.stamp_nanosec <= _UINT32_MAX:
        raise CdrError("encode", f"stamp_nanosec {msg.stamp_nanosec} does not fit uint32")
    frame = msg.frame_id.encode("utf-8")
    if b"\x00" in frame:
        raise CdrError("encode", "frame_id holds a NUL character")
    order = "<" if little_endian else ">"
    strlen = len(frame) + 1
    pose_offset = _align(12 + strlen, 8)
    buf = bytearray(_HEADER_BYTES + pose_offset + 56)
    buf[0:2] = CDR_LE if little_endian else CDR_BE
    _STAMP_LEN[order].pack_into(buf, 4, msg.stamp_sec, msg.stamp_nanosec, strlen)
    buf[16 : 16 + len(frame)] = frame  # NUL and alignment padding stay zero
    _POSE[order].pack_into(buf, 4 + pose_offset, *msg.position_m, *msg.orientation_xyzw)
    return bytes(buf)


def decode_pose_stamped(
    data: bytes | bytearray | memoryview,
    *,
    max_payload_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES,
    max_frame_id_bytes: int = DEFAULT_MAX_FRAME_ID_BYTES,
) -> PoseStampedMsg:
    """Parse one CDR PoseStamped (either byte order); raise :class:`CdrError` otherwise."""
    n = len(data)
    if n > max_payload_bytes:
        raise CdrError("too_large", f"{n} bytes exceed the maximum of {max_payload_bytes}")
    if n < _HEADER_BYTES:
        raise CdrError("truncated", f"{n} bytes cannot hold the 4-byte encapsulation header")
    ident = bytes(data[0:2])
    if ident == CDR_LE:
        order = "<"
    elif ident == CDR_BE:
        order = ">"
    else:
        raise CdrError("encapsulation", f"representation {ident.hex()} is not CDR_LE/CDR_BE")
    padding = data[3] & 0x03
    body = memoryview(data)[_HEADER_BYTES:]
    nb = len(body)
    if nb < 12:
        raise CdrError("truncated", f"body of {nb} bytes cannot hold stamp and string length")
    sec, nanosec, strlen = _STAMP_LEN[order].unpack_from(body, 0)
    if strlen == 0 or strlen > max_frame_id_bytes:
        raise CdrError(
            "string_length",
            f"frame_id length {strlen} is outside 1..{max_frame_id_bytes} (NUL included)",
        )
    if 12 + strlen > nb:
        raise CdrError("truncated", f"frame_id of {strlen} bytes runs past the {nb}-byte body")
    raw = bytes(body[12 : 12 + strlen])
    if raw[-1] != 0:
        raise CdrError("string_terminator", "frame_id is not NUL-terminated")
    raw = raw[:-1]
    if b"\x00" in raw:
        raise CdrError("string_terminator", "frame_id holds an embedded NUL")
    try:
        frame_id = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CdrError("frame_id_utf8", f"frame_id is not UTF-8 ({exc.reason})") from None
    pose_offset = _align(12 + strlen, 8)
    end = pose_offset + 56
    if end > nb:
        raise CdrError("truncated", f"pose needs {end} body bytes, {nb} present")
    trailing = nb - end
    if trailing > 3 or (padding and trailing != padding):
        raise CdrError(
            "trailing_bytes",
            f"{trailing} bytes follow the message (header announces {padding} padding bytes)",
        )
    px, py, pz, qx, qy, qz, qw = _POSE[order].unpack_from(body, pose_offset)
    return PoseStampedMsg(
        stamp_sec=sec,
        stamp_nanosec=nanosec,
        frame_id=frame_id,
        position_m=(px, py, pz),
        orientation_xyzw=(qx, qy, qz, qw),
    )


@dataclass(frozen=True, slots=True)
class OdometryMsg:
    """A ``nav_msgs/msg/Odometry``: the pose in ``frame_id`` (position m, orientation in
    ROS order x, y, z, w), the twist in ``child_frame_id`` (linear m/s, angular rad/s, as
    the message's definition asks), row-major 6 x 6 covariances (x, y, z, rotation about
    x, y, z); all zeros when not estimated."""

    stamp_sec: int
    stamp_nanosec: int
    frame_id: str
    child_frame_id: str
    position_m: tuple[float, float, float]
    orientation_xyzw: tuple[float, float, float, float]
    linear_m_s: tuple[float, float, float]
    angular_rad_s: tuple[float, float, float]
    pose_covariance: tuple[float, ...] = (0.0,) * 36
    twist_covariance: tuple[float, ...] = (0.0,) * 36


_COV = struct.Struct("<36d")
_POSE_LE = struct.Struct("<7d")
_TWIST_LE = struct.Struct("<6d")


def _cdr_string(frame: str, what: str) -> bytes:
    raw = frame.encode("utf-8")
    if b"\x00" in raw:
        raise CdrError("encode", f"{what} holds a NUL character")
    return struct.pack("<I", len(raw) + 1) + raw + b"\x00"


def encode_odometry(msg: OdometryMsg) -> bytes:
    """Serialise ``msg`` as little-endian CDR with its encapsulation header (the layout in
    the module docstring). Raises :class:`CdrError` (reason ``encode``) for a stamp out of
    range, a NUL in a frame name or a covariance that is not 36 numbers."""
    if not _INT32_MIN <= msg.stamp_sec <= _INT32_MAX:
        raise CdrError("encode", f"stamp_sec {msg.stamp_sec} does not fit int32")
    if not 0 <= msg.stamp_nanosec <= _UINT32_MAX:
        raise CdrError("encode", f"stamp_nanosec {msg.stamp_nanosec} does not fit uint32")
    for name in ("pose_covariance", "twist_covariance"):
        if len(getattr(msg, name)) != 36:
            raise CdrError("encode", f"{name} has {len(getattr(msg, name))} values, not 36")
    body = bytearray(struct.pack("<iI", msg.stamp_sec, msg.stamp_nanosec))
    body += _cdr_string(msg.frame_id, "frame_id")
    body += bytes(_align(len(body), 4) - len(body))
    body += _cdr_string(msg.child_frame_id, "child_frame_id")
    body += bytes(_align(len(body), 8) - len(body))
    body += _POSE_LE.pack(*msg.position_m, *msg.orientation_xyzw)
    body += _COV.pack(*msg.pose_covariance)
    body += _TWIST_LE.pack(*msg.linear_m_s, *msg.angular_rad_s)
    body += _COV.pack(*msg.twist_covariance)
    return CDR_LE + b"\x00\x00" + bytes(body)
