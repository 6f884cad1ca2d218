"""Frame conversions: round trips and known answers (companion/frames.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import frames as fr

pytestmark = pytest.mark.unit

angles = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)
vec = st.lists(st.floats(-100, 100, allow_nan=False), min_size=3, max_size=3).map(np.array)


def test_enu_ned_known_answer() -> None:
    # 1 m east, 2 m north, 3 m up == 2 m north, 1 m east, 3 m down
    assert np.allclose(fr.enu_to_ned(np.array([1.0, 2.0, 3.0])), [2.0, 1.0, -3.0])
    assert np.allclose(fr.ned_to_enu(np.array([2.0, 1.0, -3.0])), [1.0, 2.0, 3.0])


def test_flu_frd_known_answer() -> None:
    # a roll to the right is positive about FRD x and about FLU x; pitch up is +FRD y, -FLU y
    assert np.allclose(fr.flu_to_frd(np.array([0.1, 0.2, 0.3])), [0.1, -0.2, -0.3])
    assert np.allclose(fr.frd_to_flu(np.array([0.1, -0.2, -0.3])), [0.1, 0.2, 0.3])


@given(vec)
def test_vector_round_trips(v: np.ndarray) -> None:
    assert np.allclose(fr.ned_to_enu(fr.enu_to_ned(v)), v)
    assert np.allclose(fr.frd_to_flu(fr.flu_to_frd(v)), v)


def test_level_heading_north_known_answer() -> None:
    # Body x pointing north, level: ENU yaw = +90 deg, PX4 (NED) yaw = 0, identity q in NED/FRD.
    R_enu_flu = fr.R_from_euler_zyx(0.0, 0.0, math.pi / 2)
    assert math.isclose(fr.yaw_enu_from_R_enu_flu(R_enu_flu), math.pi / 2, abs_tol=1e-12)
    q_ned_frd = fr.quat_ned_frd_from_quat_enu_flu(fr.matrix_to_quat(R_enu_flu))
    assert np.allclose(q_ned_frd, [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    assert math.isclose(fr.yaw_ned_from_yaw_enu(math.pi / 2), 0.0, abs_tol=1e-12)


def test_level_heading_east_is_ned_yaw_90() -> None:
    # Body x east: ENU yaw 0, NED yaw +90 deg (clockwise from north).
    q_ned_frd = fr.quat_ned_frd_from_quat_enu_flu(np.array([1.0, 0.0, 0.0, 0.0]))
    _, _, yaw_ned = fr.euler_zyx_from_R(fr.quat_to_matrix(q_ned_frd))
    assert math.isclose(yaw_ned, math.pi / 2, abs_tol=1e-12)


def test_nose_up_pitch_known_answer() -> None:
    # Pitch nose up by 10 deg (heading east): FLU rotation about body y is -10 deg
    # (y left: nose up is negative about +y_left), in FRD it is +10 deg about y right.
    R_enu_flu = fr.exp_so3(np.array([0.0, -math.radians(10.0), 0.0]))
    nose = R_enu_flu[:, 0]
    assert nose[2] > 0.17  # the nose points up
    roll, pitch, _ = fr.euler_zyx_from_R(fr.R_ned_frd_from_R_enu_flu(R_enu_flu))
    assert math.isclose(pitch, math.radians(10.0), abs_tol=1e-12)
    assert math.isclose(roll, 0.0, abs_tol=1e-12)


@given(angles, st.floats(-1.5, 1.5), angles)
@settings(max_examples=200)
def test_quaternion_matrix_round_trip(roll: float, pitch: float, yaw: float) -> None:
    R = fr.R_from_euler_zyx(roll, pitch, yaw)
    q = fr.matrix_to_quat(R)
    assert math.isclose(float(np.linalg.norm(q)), 1.0, abs_tol=1e-12)
    assert np.allclose(fr.quat_to_matrix(q), R, atol=1e-12)
    assert (
        np.allclose(fr.euler_zyx_from_R(R), (roll, pitch, yaw), atol=1e-9)
        or abs(abs(pitch) - math.pi / 2) < 1e-3
    )
    # paper frames -> PX4 frames -> paper frames
    q2 = fr.quat_enu_flu_from_quat_ned_frd(fr.quat_ned_frd_from_quat_enu_flu(q))
    assert fr.rotation_angle_between(fr.quat_to_matrix(q2), R) < 1e-9


def test_ned_frd_attitude_maps_vectors_consistently() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        R_enu_flu = fr.exp_so3(rng.normal(size=3))
        v_flu = rng.normal(size=3)
        v_enu = R_enu_flu @ v_flu
        R_ned_frd = fr.R_ned_frd_from_R_enu_flu(R_enu_flu)
        assert np.allclose(R_ned_frd @ fr.flu_to_frd(v_flu), fr.enu_to_ned(v_enu))


def test_quaternion_sign_does_not_matter() -> None:
    q = fr.matrix_to_quat(fr.R_from_euler_zyx(0.3, -0.2, 2.0))
    assert fr.rotation_angle_between(fr.quat_to_matrix(q), fr.quat_to_matrix(-q)) < 1e-12


def test_quat_multiply_composes_rotations() -> None:
    a = fr.matrix_to_quat(fr.R_from_euler_zyx(0.1, 0.2, 0.3))
    b = fr.matrix_to_quat(fr.R_from_euler_zyx(-0.4, 0.5, -0.6))
    assert np.allclose(
        fr.quat_to_matrix(fr.quat_multiply(a, b)), fr.quat_to_matrix(a) @ fr.quat_to_matrix(b)
    )


def test_ros_quaternion_order() -> None:
    q = np.array([0.1, 0.2, 0.3, 0.9])
    assert np.allclose(fr.quat_xyzw_to_wxyz(q), [0.9, 0.1, 0.2, 0.3])
    assert np.allclose(fr.quat_wxyz_to_xyzw(fr.quat_xyzw_to_wxyz(q)), q)


@given(vec, vec)
def test_hat_is_cross_product_and_vee_inverts_it(a: np.ndarray, b: np.ndarray) -> None:
    assert np.allclose(fr.hat(a) @ b, np.cross(a, b))
    assert np.allclose(fr.vee(fr.hat(a)), a)


def test_exp_log_round_trip() -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        phi = rng.normal(size=3)
        phi *= min(1.0, 3.0 / np.linalg.norm(phi))
        assert np.allclose(fr.log_so3(fr.exp_so3(phi)), phi, atol=1e-9)
    # known answer: 90 deg about z maps x to y
    assert np.allclose(fr.exp_so3(np.array([0, 0, math.pi / 2])) @ [1, 0, 0], [0, 1, 0])


@given(st.floats(-100.0, 100.0))
def test_wrap_angle(a: float) -> None:
    w = fr.wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)


def test_yaw_conversion_round_trip_and_known_answer() -> None:
    assert math.isclose(fr.yaw_ned_from_yaw_enu(0.0), math.pi / 2)
    for y in np.linspace(-3.1, 3.1, 25):
        assert math.isclose(fr.yaw_enu_from_yaw_ned(fr.yaw_ned_from_yaw_enu(y)), y, abs_tol=1e-12)


def test_zero_quaternion_is_rejected() -> None:
    with pytest.raises(ValueError):
        fr.quat_to_matrix(np.zeros(4))


def test_tilt_angle() -> None:
    assert math.isclose(fr.tilt_angle(fr.R_from_euler_zyx(0.3, 0.0, 1.0)), 0.3, abs_tol=1e-12)


quats = st.tuples(*(st.floats(-1.0, 1.0) for _ in range(4))).filter(
    lambda q: sum(x * x for x in q) > 0.01
)


@given(quats)
@settings(max_examples=300)
def test_closed_form_ned_frd_quaternion_is_the_matrix_conversion(q4: tuple[float, ...]) -> None:
    q = np.array(q4) / np.linalg.norm(q4)
    fast = fr.quat_ned_frd_from_quat_enu_flu(q)
    R = fr.R_ned_frd_from_R_enu_flu(fr.quat_to_matrix(q))
    assert fast[0] >= 0.0 and abs(np.linalg.norm(fast) - 1.0) < 1e-12
    assert fr.rotation_angle_between(fr.quat_to_matrix(fast), R) < 1e-9
    back = fr.quat_enu_flu_from_quat_ned_frd(fast)
    assert fr.rotation_angle_between(fr.quat_to_matrix(back), fr.quat_to_matrix(q)) < 1e-9


@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_euler_from_quaternion_is_euler_from_matrix(roll: float, pitch: float, yaw: float) -> None:
    R = fr.R_from_euler_zyx(roll, pitch, yaw)
    assert fr.euler_zyx_from_quat(fr.matrix_to_quat(R)) == pytest.approx(
        (roll, pitch, yaw), abs=1e-7
    )


def test_a_world_vector_in_the_body_frame_of_a_yawed_vehicle() -> None:
    # yawed +90 deg (nose to world north = +y): world north is body forward (+x FLU)
    R_enu_flu = fr.R_from_euler_zyx(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(
        fr.body_flu_from_world_enu(R_enu_flu, [0.0, 2.0, 0.0]), [2.0, 0.0, 0.0], atol=1e-12
    )
    np.testing.assert_allclose(
        fr.body_flu_from_world_enu(R_enu_flu, [1.0, 0.0, 0.0]), [0.0, -1.0, 0.0], atol=1e-12
    )
