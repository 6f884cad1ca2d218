"""The px4_msgs layouts (companion.io.px4_msgs) checked by what we did not write: every
layout's bytes decode with rosbags' CDR deserialiser built from ``MSG_DEFINITIONS``, and
rosbags' bytes decode with ours; the codec's refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from companion.io.cdr import CdrError
from companion.io.px4_msgs import (
    MSG_DEFINITIONS,
    PX4_CAPACITY_SLACK,
    PX4_MSGS_RELEASE,
    layout,
    ros_type,
    xcdr2_shifted,
)

pytestmark = pytest.mark.unit

NAMES = sorted(MSG_DEFINITIONS)
REQUIRED = {
    "OffboardControlMode", "VehicleRatesSetpoint", "VehicleTorqueSetpoint",
    "VehicleThrustSetpoint", "ActuatorMotors", "VehicleOdometry", "VehicleCommand",
    "VehicleCommandAck", "VehicleStatus", "VehicleAttitude", "SensorCombined",
    "VehicleLandDetected", "FailsafeFlags", "TimesyncStatus", "VehicleLocalPosition",
    "TrajectorySetpoint",
}  # fmt: skip

_NP = {
    "bool": np.bool_, "uint8": np.uint8, "int8": np.int8, "uint16": np.uint16,
    "int16": np.int16, "uint32": np.uint32, "int32": np.int32, "uint64": np.uint64,
    "int64": np.int64, "float32": np.float32, "float64": np.float64,
}  # fmt: skip


def _typestore() -> object:
    ts = get_typestore(Stores.EMPTY)
    for name, text in MSG_DEFINITIONS.items():
        ts.register(get_types_from_msg(text, ros_type(name)))
    return ts


TS = _typestore()


def _value(ros: str, i: int) -> object:
    """A distinct, exactly representable value per field (index ``i``)."""
    if ros == "bool":
        return i % 2 == 1
    if ros.startswith("float"):
        return float(i) + 0.5
    if ros.startswith("int"):
        return -(i % 100) - 1
    return (i * 7) % 200 + 1


def _sample(name: str) -> dict[str, object]:
    values: dict[str, object] = {}
    i = 1
    for f in layout(name).fields:
        if f.count is None:
            values[f.name] = _value(f.ros_type, i)
            i += 1
        else:
            values[f.name] = tuple(_value(f.ros_type, i + k) for k in range(f.count))
            i += f.count
    if "timestamp" in values:
        values["timestamp"] = 1_234_567_890_123  # beyond 32 bits
    return values


def _same(a: object, b: object) -> bool:
    if isinstance(a, tuple | list | np.ndarray):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))  # type: ignore[arg-type]
    if isinstance(a, float | np.floating):
        return float(a) == float(b)  # type: ignore[arg-type]
    return bool(a == b)


def test_the_project_layouts_are_all_here_with_their_release() -> None:
    assert REQUIRED <= set(MSG_DEFINITIONS)
    assert PX4_MSGS_RELEASE == "release/1.18"


@pytest.mark.parametrize("name", NAMES)
def test_our_bytes_decode_with_rosbags(name: str) -> None:
    values = _sample(name)
    payload = layout(name).encode(values)
    assert len(payload) == layout(name).payload_bytes
    msg = TS.deserialize_cdr(payload, ros_type(name))  # type: ignore[attr-defined]
    for key, want in values.items():
        assert _same(want, getattr(msg, key)), (name, key, want, getattr(msg, key))


@pytest.mark.parametrize("name", NAMES)
def test_rosbags_bytes_decode_with_ours(name: str) -> None:
    values = _sample(name)
    cls = TS.types[ros_type(name)]  # type: ignore[attr-defined]
    kwargs: dict[str, object] = {}
    for f in layout(name).fields:
        v = values[f.name]
        kwargs[f.name] = np.array(v, dtype=_NP[f.ros_type]) if f.count else v
    raw = TS.serialize_cdr(cls(**kwargs), ros_type(name))  # type: ignore[attr-defined]
    assert bytes(raw) == layout(name).encode(values)
    got = layout(name).decode(bytes(raw))
    assert set(got) == set(values)
    for key, want in values.items():
        assert _same(want, got[key]), (name, key)


def test_missing_fields_are_zero_and_arrays_tuples() -> None:
    got = layout("VehicleOdometry").decode(layout("VehicleOdometry").encode({}))
    assert got["timestamp"] == 0 and got["q"] == (0.0, 0.0, 0.0, 0.0)
    assert got["pose_frame"] == 0
    got = layout("OffboardControlMode").decode(
        layout("OffboardControlMode").encode({"body_rate": True})
    )
    assert got["body_rate"] is True and got["position"] is False


def test_numbers_stay_raw() -> None:
    lay = layout("VehicleRatesSetpoint")
    got = lay.decode(lay.encode({"roll": math.nan, "thrust_body": (0.0, 0.0, -math.inf)}))
    assert math.isnan(got["roll"])  # type: ignore[arg-type]
    assert got["thrust_body"][2] == -math.inf  # type: ignore[index]


def test_encode_refuses_wrong_arrays_and_unknown_fields() -> None:
    lay = layout("VehicleOdometry")
    with pytest.raises(CdrError) as e:
        lay.encode({"q": (1.0, 0.0, 0.0)})
    assert e.value.reason == "encode" and "3 values, not 4" in str(e.value)
    with pytest.raises(CdrError, match="no field 'quaternion'"):
        lay.encode({"quaternion": (1.0, 0.0, 0.0, 0.0)})
    with pytest.raises(CdrError, match="encode"):
        layout("VehicleCommand").encode({"command": -1})  # uint32


def test_decode_is_strict_with_a_reason() -> None:
    lay = layout("VehicleRatesSetpoint")
    good = lay.encode({"roll": 1.0})
    for bad, reason in (
        (good[:-1], "truncated"),
        (good[:3], "truncated"),
        (b"\x00\x00" + good[2:], "encapsulation"),  # big-endian: PX4 never sends it
        (b"\x00\x03" + good[2:], "encapsulation"),
        (good + bytes(4), "trailing_bytes"),
        (good * 5, "too_large"),
    ):
        with pytest.raises(CdrError) as e:
            lay.decode(bad)
        assert e.value.reason == reason, (len(bad), e.value)
    assert lay.decode(good + bytes(3))["roll"] == 1.0  # XTypes padding, as rosbags accepts
    # a caller may accept what an older PX4 publisher sends (its buffer's capacity)
    assert lay.decode(good + bytes(20), max_trailing_bytes=PX4_CAPACITY_SLACK)["roll"] == 1.0


def test_fast_path_matches_the_mapping_path() -> None:
    lay = layout("VehicleRatesSetpoint")
    flat = (123, 0.1, -0.2, 0.3, 0.0, 0.0, -0.5, False)
    assert lay.pack(*flat) == lay.encode(
        {"timestamp": 123, "roll": 0.1, "pitch": -0.2, "yaw": 0.3,
         "thrust_body": (0.0, 0.0, -0.5)}
    )  # fmt: skip
    assert lay.unpack(lay.pack(*flat))[0] == 123


def test_layouts_known_sizes_and_the_xcdr2_note() -> None:
    # by hand from the .msg files: 8 + 3*4 + 3*4 + 1 = 33 body bytes
    assert layout("VehicleRatesSetpoint").payload_bytes == 4 + 33
    assert layout("ActuatorMotors").payload_bytes == 4 + 8 + 8 + 2 + 2 + 48  # pad to 4
    assert xcdr2_shifted("TimesyncStatus")[0] == "remote_timestamp"
    assert xcdr2_shifted("VehicleRatesSetpoint") == []
