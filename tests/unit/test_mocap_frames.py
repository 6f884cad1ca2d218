"""Mocap frames (ENU / NED / y-up -> ENU/FLU) and the ingest's pure pipeline (checks, stamps)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import frames
from companion.frames import MocapFrame, enu_flu_pose_to_mocap, mocap_pose_to_enu_flu
from companion.io.cdr import PoseStampedMsg, encode_pose_stamped, stamp_from_seconds
from companion.io.mocap import (
    MocapIngestConfig,
    MocapPipeline,
    MocapReject,
    StampMapper,
    StampMode,
)
from companion.section import ConfigError, Section

pytestmark = pytest.mark.unit

angles = st.floats(-math.pi, math.pi)
coords = st.floats(-50.0, 50.0)


def random_R(roll: float, pitch: float, yaw: float) -> np.ndarray:
    return frames.R_from_euler_zyx(roll, pitch / 2.0, yaw)


# --- y-up frame functions (frames.py additions) -----------------------------------------


def test_T_enu_yup_is_a_proper_rotation_matching_the_functions() -> None:
    T = frames.T_ENU_YUP
    assert np.allclose(T @ T.T, np.eye(3)) and math.isclose(np.linalg.det(T), 1.0)
    v = np.array([0.3, -1.2, 2.5])
    assert np.allclose(frames.yup_to_enu(v), T @ v)
    assert np.allclose(frames.enu_to_yup(frames.yup_to_enu(v)), v)


def test_yup_axes_known_answers() -> None:
    assert np.allclose(
        frames.yup_to_enu(np.array([0.0, 1.0, 0.0])), [0.0, 0.0, 1.0]
    )  # y up -> z up
    assert np.allclose(frames.yup_to_enu(np.array([1.0, 0.0, 0.0])), [1.0, 0.0, 0.0])  # x stays x
    assert np.allclose(frames.yup_to_enu(np.array([0.0, 0.0, 1.0])), [0.0, -1.0, 0.0])  # z -> -y
    assert np.allclose(frames.yup_to_enu(np.array([1.0, 2.0, 3.0])), [1.0, -3.0, 2.0])


def test_yup_yaw_left_is_enu_yaw_left() -> None:
    # +90 deg about the mocap up axis (+y) turns the nose from +x towards -z = ENU +y (north)
    h = math.sqrt(0.5)
    q_enu = frames.quat_enu_flu_from_quat_yup(np.array([h, 0.0, h, 0.0]))
    assert (
        frames.rotation_angle_between(
            frames.quat_to_matrix(q_enu), frames.R_from_euler_zyx(0.0, 0.0, math.pi / 2)
        )
        < 1e-12
    )
    assert np.allclose(frames.quat_enu_flu_from_quat_yup(np.array([1.0, 0, 0, 0])), [1, 0, 0, 0])


@settings(max_examples=100, deadline=None)
@given(angles, angles, angles)
def test_yup_quaternion_round_trip(roll: float, pitch: float, yaw: float) -> None:
    q = frames.matrix_to_quat(random_R(roll, pitch, yaw))
    back = frames.quat_enu_flu_from_quat_yup(frames.quat_yup_from_quat_enu_flu(q))
    assert (
        frames.rotation_angle_between(frames.quat_to_matrix(back), frames.quat_to_matrix(q)) < 1e-9
    )


# --- mocap_pose_to_enu_flu ---------------------------------------------------------------


def test_ned_known_answer() -> None:
    p, q = mocap_pose_to_enu_flu(
        MocapFrame.NED, np.array([1.0, 2.0, -3.0]), np.array([1.0, 0, 0, 0])
    )
    assert np.allclose(p, [2.0, 1.0, 3.0])
    # level, nose north in NED/FRD == yaw +90 deg in ENU/FLU
    R = frames.quat_to_matrix(q)
    assert frames.rotation_angle_between(R, frames.R_from_euler_zyx(0, 0, math.pi / 2)) < 1e-12


def test_enu_is_identity_and_normalises() -> None:
    p, q = mocap_pose_to_enu_flu(
        MocapFrame.ENU, np.array([1.0, 2.0, 3.0]), np.array([2.0, 0, 0, 0])
    )
    assert np.allclose(p, [1, 2, 3]) and np.allclose(q, [1, 0, 0, 0])


#: The body's nose (forward axis) in each frame's body convention, and its up axis.
NOSE = {MocapFrame.ENU: [1.0, 0, 0], MocapFrame.NED: [1.0, 0, 0], MocapFrame.YUP: [1.0, 0, 0]}
UP = {MocapFrame.ENU: [0, 0, 1.0], MocapFrame.NED: [0, 0, -1.0], MocapFrame.YUP: [0, 1.0, 0]}


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(list(MocapFrame)), coords, coords, coords, angles, angles, angles)
def test_body_points_map_to_the_same_world_points(
    frame: MocapFrame, x: float, y: float, z: float, roll: float, pitch: float, yaw: float
) -> None:
    """Physical invariant: the nose and the top of the body land on the same ENU points."""
    p_m = np.array([x, y, z])
    R_m = random_R(roll, pitch, yaw)  # some attitude in the mocap's own frames
    p_enu, q_enu_flu = mocap_pose_to_enu_flu(frame, p_m, frames.matrix_to_quat(R_m))
    R_enu_flu = frames.quat_to_matrix(q_enu_flu)
    to_enu = {
        MocapFrame.ENU: lambda v: np.asarray(v),
        MocapFrame.NED: frames.ned_to_enu,
        MocapFrame.YUP: frames.yup_to_enu,
    }[frame]
    for body_m, body_flu in ((NOSE[frame], [1.0, 0, 0]), (UP[frame], [0, 0, 1.0])):
        world_m = p_m + R_m @ np.asarray(body_m)
        assert np.allclose(to_enu(world_m), p_enu + R_enu_flu @ np.asarray(body_flu), atol=1e-9)
    # and back
    p2, q2 = enu_flu_pose_to_mocap(frame, p_enu, q_enu_flu)
    assert np.allclose(p2, p_m, atol=1e-9)
    assert frames.rotation_angle_between(frames.quat_to_matrix(q2), R_m) < 1e-9


# --- pure pipeline: checks ---------------------------------------------------------------

RT = 1_000_000.0  # CLOCK_REALTIME - CLOCK_MONOTONIC used in these tests, s


def payload(
    t_meas_mono: float,
    p: tuple[float, float, float] = (1.0, 2.0, 3.0),
    q_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
    frame_id: str = "world",
    nanosec: int | None = None,
) -> bytes:
    sec, ns = stamp_from_seconds(t_meas_mono + RT)
    return encode_pose_stamped(
        PoseStampedMsg(sec, ns if nanosec is None else nanosec, frame_id, p, q_xyzw)
    )


def reject_reason(pipe: MocapPipeline, data: bytes, t_arrival: float) -> str:
    with pytest.raises(MocapReject) as e:
        pipe.process(data, t_arrival, RT)
    return e.value.reason


def test_accepts_a_good_sample_with_exact_realtime_mapping() -> None:
    pipe = MocapPipeline(MocapIngestConfig(frame=MocapFrame.NED))
    s = pipe.process(payload(10.0, p=(1.0, 2.0, -3.0)), 10.004, RT)
    assert abs(s.t_s - 10.0) < 1e-6  # float64 at 1e6 s: ~1e-10 s resolution
    assert np.allclose(s.p_enu_m, [2.0, 1.0, 3.0])
    assert abs(pipe.last_transport_latency_s - 0.004) < 1e-6


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"p": (math.nan, 0.0, 0.0)}, "non_finite"),
        ({"p": (0.0, math.inf, 0.0)}, "non_finite"),
        ({"q_xyzw": (0.0, 0.0, math.nan, 1.0)}, "non_finite"),
        ({"q_xyzw": (0.0, 0.0, 0.0, 1.002)}, "quat_norm"),
        ({"q_xyzw": (0.0, 0.0, 0.0, 0.0)}, "quat_norm"),
        ({"p": (0.0, 0.0, 2000.0)}, "out_of_range"),
        ({"frame_id": "map"}, "frame_id"),
        ({"nanosec": 1_000_000_000}, "stamp_nanosec"),
    ],
)
def test_rejects_bad_content(kwargs: dict[str, object], reason: str) -> None:
    pipe = MocapPipeline(MocapIngestConfig(expected_frame_id="world"))
    assert reject_reason(pipe, payload(5.0, **kwargs), 5.001) == reason  # type: ignore[arg-type]


def test_quaternion_within_tolerance_is_accepted_and_normalised() -> None:
    pipe = MocapPipeline(MocapIngestConfig())
    s = pipe.process(payload(5.0, q_xyzw=(0.0, 0.0, 0.0, 1.0009)), 5.001, RT)
    assert math.isclose(float(np.linalg.norm(s.q_enu_flu)), 1.0, abs_tol=1e-12)


def test_size_and_cdr_rejections() -> None:
    pipe = MocapPipeline(MocapIngestConfig(max_payload_bytes=4096))
    assert reject_reason(pipe, b"\x00" * 5000, 1.0) == "too_large"
    assert reject_reason(pipe, payload(1.0)[:50], 1.0) == "truncated"
    assert reject_reason(pipe, b"\x00\x03" + payload(1.0)[2:], 1.0) == "encapsulation"


def test_stale_future_and_out_of_order_stamps() -> None:
    pipe = MocapPipeline(MocapIngestConfig(max_latency_s=0.5, max_future_s=0.02))
    assert reject_reason(pipe, payload(10.0), 10.6) == "stamp_too_old"
    assert reject_reason(pipe, payload(10.0), 9.9) == "stamp_in_future"
    pipe.process(payload(10.0), 10.01, RT)
    assert reject_reason(pipe, payload(10.0), 10.02) == "stamp_not_increasing"
    assert reject_reason(pipe, payload(9.99), 10.02) == "stamp_not_increasing"
    pipe.process(payload(10.01), 10.02, RT)


@pytest.mark.parametrize("step_s", [10.0, -10.0, -20.0])
def test_a_step_of_the_shared_realtime_clock_is_not_reordering(step_s: float) -> None:
    # fault row 20: sender and receiver share CLOCK_REALTIME, which jumps by step_s between
    # two samples; the stamps and the realtime-monotonic offset move together
    pipe = MocapPipeline(MocapIngestConfig())
    for k in range(5):
        pipe.process(payload(10.0 + k / 120), 10.002 + k / 120, RT)
    for k in range(5, 10):  # after the step: stamps are RT + step_s ahead of monotonic
        t = 10.0 + k / 120
        sec, ns = stamp_from_seconds(t + RT + step_s)
        data = encode_pose_stamped(
            PoseStampedMsg(sec, ns, "world", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))
        )
        s = pipe.process(data, t + 0.002, RT + step_s)
        assert abs(s.t_s - t) < 1e-6


def test_sender_clock_reset_is_accepted_after_ten_backward_stamps() -> None:
    pipe = MocapPipeline(MocapIngestConfig(stamp_mode=StampMode.ESTIMATE))
    pipe.process(payload(1000.0), 1.0, RT)
    for i in range(9):
        assert (
            reject_reason(pipe, payload(5.0 + i * 0.01), 1.01 + i * 0.01) == "stamp_not_increasing"
        )
    s = pipe.process(payload(5.09), 1.10, RT)  # tenth: the sender's clock restarted
    assert abs(s.t_s - 1.10) < 1e-6  # min-filter restarted: latency assumed minimal
    pipe.process(payload(5.10), 1.111, RT)


# --- stamp mapping -------------------------------------------------------------------------


def test_estimate_mode_recovers_the_offset_with_known_min_latency() -> None:
    rng = np.random.default_rng(1)
    m = StampMapper(StampMode.ESTIMATE, min_latency_s=0.002, window_s=2.0)
    offset = -123.456  # receiver monotonic - sender clock
    errs = []
    for k in range(600):
        t_meas = 50.0 + k / 120.0
        latency = 0.002 + rng.exponential(0.003)  # never below the true minimum of 2 ms
        t_hat = m.map(t_meas - offset, t_meas + latency, RT)
        if k > 120:
            errs.append(t_hat - t_meas)
    # the estimate overshoots by at most the smallest excess latency seen in the window
    assert max(abs(e) for e in errs) < 0.001
    assert abs(m.offset_s - (offset + 0.002)) < 0.001


def test_estimate_mode_forgets_an_old_minimum_after_two_windows() -> None:
    m = StampMapper(StampMode.ESTIMATE, min_latency_s=0.0, window_s=1.0)
    for k in range(100):  # d = 5.000 s
        m.map(k * 0.01, 5.0 + k * 0.01, RT)
    for k in range(100, 400):  # sender clock stepped back by 0.3 s: d = 5.3 s
        m.map(k * 0.01 - 0.3, 5.0 + k * 0.01, RT)
    assert abs(m.offset_s - 5.3) < 1e-9


def test_realtime_mode_reports_the_minimum_latency() -> None:
    m = StampMapper(StampMode.REALTIME, min_latency_s=0.0, window_s=2.0)
    for k, lat in enumerate([0.004, 0.003, 0.005]):
        t = 10.0 + k * 0.01
        assert m.map(t + RT, t + lat, RT) == pytest.approx(t, abs=1e-9)
    assert m.offset_s == pytest.approx(0.003, abs=1e-9)


# --- config ------------------------------------------------------------------------------------


def test_config_from_section_defaults_and_body_key() -> None:
    cfg = MocapIngestConfig.from_section(Section({"body": "cf1", "frame": "yup"}, "t.toml"))
    assert cfg.key == "mocap/cf1/pose" and cfg.frame is MocapFrame.YUP
    assert cfg.stamp_mode is StampMode.REALTIME and cfg.expected_frame_id is None
    cfg = MocapIngestConfig.from_section(Section({"key": "lab/x", "frame_id": "world"}, "t.toml"))
    assert cfg.key == "lab/x" and cfg.expected_frame_id == "world"


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"frame": "nwu"}, "frame"),
        ({"max_latency_s": 0.0}, "max_latency_s"),
        ({"max_payload_bytes": 10}, "max_payload_bytes"),
        ({"handoff": "queue"}, "handoff"),
        ({"max_latncy_s": 1.0}, "max_latncy_s"),
        ({"key": "a/**/b?x"}, "key"),
    ],
)
def test_config_errors_name_the_key(data: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as e:
        MocapIngestConfig.from_section(Section(data, "t.toml", "mocap."))
    assert e.value.key == f"mocap.{key}"
