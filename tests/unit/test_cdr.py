"""CDR PoseStamped codec: byte identity with rosbags, round trips, strict and total decoding."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

from companion.io.cdr import (
    POSE_STAMPED_TYPENAME,
    CdrError,
    PoseStampedMsg,
    decode_pose_stamped,
    encode_pose_stamped,
    stamp_from_seconds,
)

pytestmark = pytest.mark.unit

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def to_rosbags(m: PoseStampedMsg) -> object:
    return T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=m.stamp_sec, nanosec=m.stamp_nanosec),
            frame_id=m.frame_id,
        ),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](
                x=m.position_m[0], y=m.position_m[1], z=m.position_m[2]
            ),
            orientation=T["geometry_msgs/msg/Quaternion"](
                x=m.orientation_xyzw[0],
                y=m.orientation_xyzw[1],
                z=m.orientation_xyzw[2],
                w=m.orientation_xyzw[3],
            ),
        ),
    )


def from_rosbags(r: object) -> PoseStampedMsg:
    h, p = r.header, r.pose  # type: ignore[attr-defined]
    return PoseStampedMsg(
        stamp_sec=h.stamp.sec,
        stamp_nanosec=h.stamp.nanosec,
        frame_id=h.frame_id,
        position_m=(p.position.x, p.position.y, p.position.z),
        orientation_xyzw=(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w),
    )


def same(a: PoseStampedMsg, b: PoseStampedMsg) -> bool:
    """Equality that treats NaN bit patterns as equal to themselves."""
    fa = struct.pack("<7d", *a.position_m, *a.orientation_xyzw)
    fb = struct.pack("<7d", *b.position_m, *b.orientation_xyzw)
    return (a.stamp_sec, a.stamp_nanosec, a.frame_id) == (
        b.stamp_sec,
        b.stamp_nanosec,
        b.frame_id,
    ) and fa == fb


any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
frame_ids = st.text(
    alphabet=st.characters(codec="utf-8", exclude_characters="\x00"),
    max_size=60,
).filter(lambda s: len(s.encode("utf-8")) < 255)
messages = st.builds(
    PoseStampedMsg,
    stamp_sec=st.integers(-(2**31), 2**31 - 1),
    stamp_nanosec=st.integers(0, 2**32 - 1),
    frame_id=frame_ids,
    position_m=st.tuples(any_float, any_float, any_float),
    orientation_xyzw=st.tuples(any_float, any_float, any_float, any_float),
)

WORLD = PoseStampedMsg(1, 2, "world", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))


def test_known_message_has_the_documented_layout() -> None:
    b = encode_pose_stamped(WORLD)
    assert len(b) == 84
    assert b[:4] == b"\x00\x01\x00\x00"
    assert struct.unpack_from("<iII", b, 4) == (1, 2, 6)
    assert b[16:22] == b"world\x00"
    # frame_id ends at body offset 18 -> position aligned to body offset 24 (buffer 28)
    assert b[22:28] == b"\x00" * 6
    assert struct.unpack_from("<7d", b, 28) == (1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0)
    assert b == bytes(TS.serialize_cdr(to_rosbags(WORLD), POSE_STAMPED_TYPENAME))


@pytest.mark.parametrize("n_chars", range(0, 18))
def test_pose_is_aligned_to_8_relative_to_the_body(n_chars: int) -> None:
    m = PoseStampedMsg(0, 0, "f" * n_chars, (1.5, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    b = encode_pose_stamped(m)
    body_offset = -(-(12 + n_chars + 1) // 8) * 8
    assert struct.unpack_from("<d", b, 4 + body_offset)[0] == 1.5
    assert len(b) == 4 + body_offset + 56
    assert b == bytes(TS.serialize_cdr(to_rosbags(m), POSE_STAMPED_TYPENAME))


@SETTINGS
@given(messages, st.booleans())
def test_bytes_identical_to_rosbags_both_directions(m: PoseStampedMsg, le: bool) -> None:
    ours = encode_pose_stamped(m, little_endian=le)
    theirs = bytes(TS.serialize_cdr(to_rosbags(m), POSE_STAMPED_TYPENAME, little_endian=le))
    assert ours == theirs
    assert same(from_rosbags(TS.deserialize_cdr(ours, POSE_STAMPED_TYPENAME)), m)
    assert same(decode_pose_stamped(theirs), m)


@SETTINGS
@given(messages)
def test_round_trip(m: PoseStampedMsg) -> None:
    assert same(decode_pose_stamped(encode_pose_stamped(m)), m)


def test_decoder_keeps_raw_numbers() -> None:
    m = PoseStampedMsg(5, 2_500_000_000, "w", (math.nan, math.inf, -0.0), (3.0, 0.0, 0.0, 0.0))
    out = decode_pose_stamped(encode_pose_stamped(m))
    assert out.stamp_nanosec == 2_500_000_000
    assert math.isnan(out.position_m[0]) and out.position_m[1] == math.inf
    assert out.orientation_xyzw == (3.0, 0.0, 0.0, 0.0)


def test_stamp_from_seconds_known_values() -> None:
    assert stamp_from_seconds(1.5) == (1, 500_000_000)
    assert stamp_from_seconds(0.0) == (0, 0)
    assert stamp_from_seconds(-0.25) == (-1, 750_000_000)
    sec, ns = stamp_from_seconds(1_700_000_000.123456789)
    assert sec == 1_700_000_000 and abs(ns - 123_456_789) < 300  # float64 resolution
    m = PoseStampedMsg(*stamp_from_seconds(12.75), "", (0, 0, 0), (0, 0, 0, 1))
    assert m.stamp_s == 12.75


@pytest.mark.parametrize(
    "msg",
    [
        PoseStampedMsg(2**31, 0, "", (0, 0, 0), (0, 0, 0, 1)),
        PoseStampedMsg(0, -1, "", (0, 0, 0), (0, 0, 0, 1)),
        PoseStampedMsg(0, 2**32, "", (0, 0, 0), (0, 0, 0, 1)),
        PoseStampedMsg(0, 0, "a\x00b", (0, 0, 0), (0, 0, 0, 1)),
    ],
)
def test_encoder_refuses_unrepresentable_values(msg: PoseStampedMsg) -> None:
    with pytest.raises(CdrError) as e:
        encode_pose_stamped(msg)
    assert e.value.reason == "encode"


# --- strict decoding -----------------------------------------------------------------


def reason_of(data: bytes, **kw: int) -> str:
    with pytest.raises(CdrError) as e:
        decode_pose_stamped(data, **kw)
    return e.value.reason


def test_every_truncation_is_rejected() -> None:
    full = encode_pose_stamped(WORLD)
    for n in range(len(full)):
        assert reason_of(full[:n]) == "truncated", n


@pytest.mark.parametrize("ident", [b"\x00\x02", b"\x00\x03", b"\x00\x06", b"\x00\x07", b"\xff\xff"])
def test_other_encapsulations_are_rejected(ident: bytes) -> None:
    full = encode_pose_stamped(WORLD)
    assert reason_of(ident + full[2:]) == "encapsulation"


def test_big_endian_is_accepted() -> None:
    be = encode_pose_stamped(WORLD, little_endian=False)
    assert be[:2] == b"\x00\x00"
    assert decode_pose_stamped(be) == WORLD


def with_strlen(value: int) -> bytes:
    b = bytearray(encode_pose_stamped(WORLD))
    struct.pack_into("<I", b, 12, value)
    return bytes(b)


def test_absurd_and_zero_string_lengths_are_rejected() -> None:
    assert reason_of(with_strlen(0xFFFFFFF0)) == "string_length"
    assert reason_of(with_strlen(0)) == "string_length"
    assert reason_of(with_strlen(300)) == "string_length"  # above max_frame_id_bytes
    long_id = PoseStampedMsg(0, 0, "x" * 299, (0, 0, 0), (0, 0, 0, 1))
    assert reason_of(encode_pose_stamped(long_id)) == "string_length"
    assert decode_pose_stamped(encode_pose_stamped(long_id), max_frame_id_bytes=300) == long_id


def test_wrong_string_length_is_caught_by_the_terminator() -> None:
    # "world" is 6 bytes with its NUL; 7 takes a padding byte too, 5 drops the NUL
    assert reason_of(with_strlen(7)) == "string_terminator"  # "world\0\0": embedded NUL
    assert reason_of(with_strlen(5)) == "string_terminator"  # "world": no terminator


def test_non_utf8_frame_id_is_rejected() -> None:
    b = bytearray(encode_pose_stamped(WORLD))
    b[16:18] = b"\xff\xfe"
    assert reason_of(bytes(b)) == "frame_id_utf8"


def test_trailing_padding_up_to_3_bytes_is_accepted_like_rosbags() -> None:
    full = encode_pose_stamped(WORLD)
    for extra in (1, 2, 3):
        assert decode_pose_stamped(full + b"\x00" * extra) == WORLD
        TS.deserialize_cdr(full + b"\x00" * extra, POSE_STAMPED_TYPENAME)
    assert reason_of(full + b"\x00" * 4) == "trailing_bytes"
    with pytest.raises(SerdeError):
        TS.deserialize_cdr(full + b"\x00" * 4, POSE_STAMPED_TYPENAME)
    assert reason_of(full + b"garbage!") == "trailing_bytes"


def test_xtypes_padding_count_must_match_the_trailing_bytes() -> None:
    full = bytearray(encode_pose_stamped(WORLD))
    full[3] = 0x02  # announces 2 padding bytes
    assert decode_pose_stamped(bytes(full) + b"\x00\x00") == WORLD
    assert reason_of(bytes(full)) == "trailing_bytes"
    assert reason_of(bytes(full) + b"\x00") == "trailing_bytes"


def test_payload_above_the_maximum_is_rejected_before_parsing() -> None:
    assert reason_of(b"\x00\x01\x00\x00" + b"\x00" * 5000) == "too_large"
    assert reason_of(b"\xff" * (10 * 1024 * 1024)) == "too_large"
    full = encode_pose_stamped(WORLD)
    assert reason_of(full, max_payload_bytes=80) == "too_large"
    assert decode_pose_stamped(full, max_payload_bytes=84) == WORLD


def test_another_message_type_is_rejected() -> None:
    s = bytes(TS.serialize_cdr(T["std_msgs/msg/String"](data="hello"), "std_msgs/msg/String"))
    assert reason_of(s) == "truncated"
    tw = T["geometry_msgs/msg/Twist"](
        linear=T["geometry_msgs/msg/Vector3"](x=1.0, y=2.0, z=3.0),
        angular=T["geometry_msgs/msg/Vector3"](x=4.0, y=5.0, z=6.0),
    )
    tb = bytes(TS.serialize_cdr(tw, "geometry_msgs/msg/Twist"))
    with pytest.raises(CdrError):
        decode_pose_stamped(tb)


# --- fuzzing: the decoder is total (only CdrError) and never more lenient than rosbags --


def decode_or_reason(data: bytes) -> PoseStampedMsg | str:
    try:
        return decode_pose_stamped(data)
    except CdrError as exc:
        assert exc.reason in {
            "too_large",
            "truncated",
            "encapsulation",
            "string_length",
            "string_terminator",
            "frame_id_utf8",
            "trailing_bytes",
        }
        return exc.reason


def check_against_rosbags(data: bytes) -> None:
    out = decode_or_reason(data)
    if isinstance(out, PoseStampedMsg):  # anything we accept, rosbags reads the same
        assert same(from_rosbags(TS.deserialize_cdr(data, POSE_STAMPED_TYPENAME)), out)


@SETTINGS
@given(st.binary(max_size=300))
def test_random_bytes_raise_only_cdr_error(data: bytes) -> None:
    check_against_rosbags(data)


@SETTINGS
@given(st.binary(max_size=120).map(lambda b: b"\x00\x01\x00\x00" + b))
def test_random_bodies_raise_only_cdr_error(data: bytes) -> None:
    check_against_rosbags(data)


@SETTINGS
@given(messages, st.data())
def test_mutated_messages_raise_only_cdr_error(m: PoseStampedMsg, data: st.DataObject) -> None:
    b = bytearray(encode_pose_stamped(m))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(b) - 1))
        b[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(b) + 8))
    tail = data.draw(st.binary(max_size=8))
    check_against_rosbags(bytes(b[:cut]) + (tail if cut >= len(b) else b""))
