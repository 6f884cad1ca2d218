"""PX4's /fmu/out topics checked where they enter the Zenoh link
(companion.io.px4link.zenoh_ingest): what does not decode, is not finite, is out of range
or in another frame is dropped and counted by stream and reason; the state changes go to
the loop once per change."""

from __future__ import annotations

import math

import pytest

from companion.io.px4_msgs import layout
from companion.io.px4link.mavsdk_ingest import IngestLimits
from companion.io.px4link.protocol import FlightMode, LandedState
from companion.io.px4link.zenoh_ingest import ZenohIngest

pytestmark = pytest.mark.unit


def _imu(t_us: int, gyro: tuple[float, float, float] = (0.1, 0.0, 0.0)) -> bytes:
    return layout("SensorCombined").encode(
        {"timestamp": t_us, "gyro_rad": gyro, "accelerometer_m_s2": (0.0, 0.0, -9.8)}
    )


def test_bad_imu_and_undecodable_payloads_are_counted_by_reason() -> None:
    ing = ZenohIngest(IngestLimits())
    ing.receive("SensorCombined", _imu(1_000_000))
    ing.receive("SensorCombined", _imu(1_005_000, (math.nan, 0.0, 0.0)))
    ing.receive("SensorCombined", _imu(1_010_000, (99.0, 0.0, 0.0)))
    ing.receive("SensorCombined", _imu(1_000_000 - 500_000))  # back in time
    ing.receive("SensorCombined", b"\x00\x01\x00\x00\x01")
    assert ing.imu_received == 1 and ing.last_imu is not None
    rejected = ing.px4_rejected
    assert rejected["imu"] == {"non_finite": 1, "out_of_range": 1, "time_backwards": 1}
    assert rejected["SensorCombined"] == {"truncated": 1}
    assert ing.boot_offset_s < math.inf  # PX4's boot clock is known from the first sample


def test_attitude_and_odometry_checks() -> None:
    ing = ZenohIngest(IngestLimits())
    att = layout("VehicleAttitude")
    ing.receive("VehicleAttitude", att.encode({"timestamp_sample": 5, "q": (1.0, 0, 0, 0)}))
    ing.receive("VehicleAttitude", att.encode({"timestamp_sample": 6, "q": (2.0, 0, 0, 0)}))
    assert ing.attitude is not None
    assert ing.px4_rejected["attitude"] == {"quaternion_norm": 1}
    odo = layout("VehicleOdometry")
    good = {"pose_frame": 1, "velocity_frame": 1, "position": (1.0, 2.0, -1.0)}
    ing.receive("VehicleOdometry", odo.encode(good))
    assert ing.local_position is not None
    assert list(ing.local_position.p_ned_m) == [1.0, 2.0, -1.0]
    ing.last_arrival.pop("VehicleOdometry")  # past the 50 Hz decimation
    ing.receive("VehicleOdometry", odo.encode({**good, "pose_frame": 2}))  # FRD: not ours
    ing.last_arrival.pop("VehicleOdometry")
    ing.receive("VehicleOdometry", odo.encode({**good, "position": (math.inf, 0.0, 0.0)}))
    rejected = ing.px4_rejected
    assert rejected["VehicleOdometry"] == {"frame": 1}
    assert rejected["local_position"] == {"non_finite": 1}


def test_state_changes_are_posted_once_each() -> None:
    ing = ZenohIngest(IngestLimits())
    posted: list[tuple[str, object]] = []
    ing.post = lambda n, v: posted.append((n, v))
    status = layout("VehicleStatus")
    for _ in range(3):
        ing.receive("VehicleStatus", status.encode({"arming_state": 2, "nav_state": 14}))
    ing.receive("VehicleLandDetected", layout("VehicleLandDetected").encode({"landed": False}))
    ing.receive(
        "VehicleStatus", status.encode({"arming_state": 2, "nav_state": 18, "failsafe": True})
    )
    assert posted == [
        ("connected", True),
        ("armed", True),
        ("flight_mode", FlightMode.OFFBOARD),
        ("landed_state", LandedState.IN_AIR),
        ("flight_mode", FlightMode.LAND),
        ("landed_state", LandedState.LANDING),
        ("statustext", "PX4 failsafe on"),
    ]


def test_ekf_origin_from_local_position_is_range_checked() -> None:
    ing = ZenohIngest(IngestLimits())
    lp = layout("VehicleLocalPosition")
    ing.receive("VehicleLocalPosition", lp.encode({"xy_global": True, "z_global": False}))
    assert ing.ekf_origin is None  # no global reference yet
    ing.receive(
        "VehicleLocalPosition",
        lp.encode({"xy_global": True, "z_global": True, "ref_lat": 47.4, "ref_lon": 8.5,
                   "ref_alt": 488.0}),
    )  # fmt: skip
    assert ing.ekf_origin is None  # within 0.5 s of the last one: not decoded
    ing.last_arrival.pop("VehicleLocalPosition")
    ing.receive(
        "VehicleLocalPosition",
        lp.encode({"xy_global": True, "z_global": True, "ref_lat": 47.4, "ref_lon": 8.5,
                   "ref_alt": 488.0}),
    )  # fmt: skip
    assert ing.ekf_origin == pytest.approx((47.4, 8.5, 488.0))
    ing.last_arrival.pop("VehicleLocalPosition")
    ing.receive(
        "VehicleLocalPosition",
        lp.encode({"xy_global": True, "z_global": True, "ref_lat": 123.0}),
    )
    assert ing.px4_rejected["VehicleLocalPosition"] == {"out_of_range": 1}
