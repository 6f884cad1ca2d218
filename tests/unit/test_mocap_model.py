"""Mocap model (sim/mocap_model.py): rate, latency, noise statistics, dropouts, seeding."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable

import numpy as np
import pytest

from companion.frames import R_from_euler_zyx, exp_so3, log_so3, quat_to_matrix
from companion.section import Section
from companion.types import MocapSample, VehicleState
from sim.mocap_model import MocapConfig, MocapModel

pytestmark = pytest.mark.unit

DT = 0.0025  # the physics step the model is updated at


def moving_state(t_s: float) -> VehicleState:
    """Constant velocity and constant yaw rate: easy to know at any time."""
    return VehicleState(
        t_s=t_s,
        p_enu_m=np.array([0.3 * t_s, -0.2 * t_s, 1.0 + 0.1 * t_s]),
        v_enu_m_s=np.array([0.3, -0.2, 0.1]),
        R_enu_flu=R_from_euler_zyx(0.1, -0.05, 0.5 * t_s),
        omega_flu_rad_s=np.zeros(3),
    )


def run(
    model: MocapModel,
    seconds: float,
    state: Callable[[float], VehicleState] = moving_state,
    dt: float = DT,
) -> list[tuple[float, MocapSample]]:
    """Update ``model`` every ``dt`` for ``seconds``; (delivery time, sample) pairs."""
    out = []
    for k in range(round(seconds / dt) + 1):
        t = k * dt
        for s in model.update(t, state(t)):
            out.append((t, s))
    return out


def test_rate_and_measurement_stamps() -> None:
    m = MocapModel(MocapConfig(position_noise_m=0.0, attitude_noise_deg=0.0, latency_s=0.0))
    got = run(m, 10.0)
    stamps = np.array([s.t_s for _, s in got])
    assert len(stamps) == 1201  # 0 .. 10 s at 120 Hz, both ends
    assert np.diff(stamps) == pytest.approx(np.full(1200, 1 / 120), abs=1e-9)


def test_interpolates_the_true_state_to_the_measurement_time() -> None:
    m = MocapModel(MocapConfig(position_noise_m=0.0, attitude_noise_deg=0.0, latency_s=0.0))
    for _, s in run(m, 1.0):
        truth = moving_state(s.t_s)
        assert s.p_enu_m == pytest.approx(truth.p_enu_m, abs=1e-12)
        err = log_so3(quat_to_matrix(s.q_enu_flu).T @ truth.R_enu_flu)
        assert np.linalg.norm(err) < 1e-9
        assert s.q_enu_flu[0] >= 0.0


def test_latency_delays_delivery_but_not_the_stamp() -> None:
    latency = 0.008
    m = MocapModel(MocapConfig(position_noise_m=0.0, attitude_noise_deg=0.0, latency_s=latency))
    got = run(m, 2.0)
    delays = np.array([t - s.t_s for t, s in got])
    assert np.all(delays >= latency - 1e-9)
    assert np.all(delays < latency + DT + 1e-9)  # delivered at the first update after
    # the stamp is the measurement time: the position is the truth *then*
    for _, s in got:
        assert s.p_enu_m == pytest.approx(moving_state(s.t_s).p_enu_m, abs=1e-12)


def test_latency_jitter_keeps_order_and_mean() -> None:
    cfg = MocapConfig(
        position_noise_m=0.0, attitude_noise_deg=0.0, latency_s=0.02, latency_jitter_s=0.004
    )
    got = run(MocapModel(cfg, seed=4), 10.0)
    stamps = [s.t_s for _, s in got]
    assert len(stamps) > 1190
    assert stamps == sorted(stamps)
    delays = np.array([t - s.t_s for t, s in got])
    assert np.mean(delays) == pytest.approx(0.02 + DT / 2, abs=0.001)
    assert np.std(delays) > 0.002


def test_noise_statistics_as_configured() -> None:
    cfg = MocapConfig(position_noise_m=0.001, attitude_noise_deg=0.3, latency_s=0.0)
    static = VehicleState(
        0.0, np.array([1.0, 2.0, 3.0]), np.zeros(3), R_from_euler_zyx(0.2, 0.1, -1.0), np.zeros(3)
    )

    def state(t: float) -> VehicleState:
        return VehicleState(
            t, static.p_enu_m, static.v_enu_m_s, static.R_enu_flu, static.omega_flu_rad_s
        )

    got = run(MocapModel(cfg, seed=11), 30.0, state, dt=0.01)
    n = len(got)
    assert n == 3601
    dp = np.array([s.p_enu_m - static.p_enu_m for _, s in got])
    assert np.abs(dp.mean(axis=0)).max() < 4 * 0.001 / math.sqrt(n)
    assert dp.std(axis=0) == pytest.approx(np.full(3, 0.001), rel=0.06)
    dphi = np.array([log_so3(static.R_enu_flu.T @ quat_to_matrix(s.q_enu_flu)) for _, s in got])
    assert np.degrees(dphi.std(axis=0)) == pytest.approx(np.full(3, 0.3), rel=0.06)
    # white: neighbouring samples uncorrelated
    corr = np.corrcoef(dp[:-1, 0], dp[1:, 0])[0, 1]
    assert abs(corr) < 0.06


def test_dropouts_random_and_scheduled() -> None:
    cfg = MocapConfig(
        position_noise_m=0.0,
        attitude_noise_deg=0.0,
        latency_s=0.0,
        dropout_probability=0.1,
        dropout_windows_s=((2.0, 3.0),),
    )
    m = MocapModel(cfg, seed=2)
    got = run(m, 20.0, dt=0.01)
    stamps = np.array([s.t_s for _, s in got])
    assert not np.any((stamps >= 2.0) & (stamps < 3.0))
    assert m.measured == 2401
    random_drops = m.dropped - 120  # the window holds 120 grid samples
    assert random_drops / (2401 - 120) == pytest.approx(0.1, abs=0.02)
    assert len(stamps) == m.measured - m.dropped


def test_same_seed_same_samples_other_seed_differs() -> None:
    cfg = MocapConfig(dropout_probability=0.05)
    a = [s for _, s in run(MocapModel(cfg, seed=7), 2.0)]
    b = [s for _, s in run(MocapModel(cfg, seed=7), 2.0)]
    c = [s for _, s in run(MocapModel(cfg, seed=8), 2.0)]
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.t_s == y.t_s and np.array_equal(x.p_enu_m, y.p_enu_m)
        assert np.array_equal(x.q_enu_flu, y.q_enu_flu)
    assert any(not np.array_equal(x.p_enu_m, y.p_enu_m) for x, y in zip(a, c, strict=False))
    m = MocapModel(cfg, seed=7)
    run(m, 1.0)
    m.reset()
    assert [s.t_s for _, s in run(m, 2.0)] == [s.t_s for s in a]


def test_body_point_offset_is_measured() -> None:
    offset = np.array([-0.01, 0.0, 0.05])  # markers' origin relative to the CG, body FLU
    cfg = MocapConfig(
        position_noise_m=0.0, attitude_noise_deg=0.0, latency_s=0.0, body_point_flu_m=offset
    )
    for _, s in run(MocapModel(cfg), 0.5):
        truth = moving_state(s.t_s)
        assert s.p_enu_m == pytest.approx(truth.p_enu_m + truth.R_enu_flu @ offset, abs=1e-12)


def test_config_from_toml_and_checks() -> None:
    text = """
    [mocap]
    rate_hz = 100.0
    latency_s = 0.01
    [[mocap.dropouts]]
    start_s = 1.0
    end_s = 1.5
    """
    cfg = MocapConfig.from_section(Section(tomllib.loads(text), "test.toml").table("mocap"))
    assert cfg.rate_hz == 100.0 and cfg.latency_s == 0.01
    assert cfg.position_noise_m == 0.001 and cfg.dropout_windows_s == ((1.0, 1.5),)
    with pytest.raises(ValueError):
        MocapConfig(rate_hz=0.0)
    with pytest.raises(ValueError):
        MocapConfig(dropout_windows_s=((2.0, 1.0),))
    m = MocapModel()
    with pytest.raises(ValueError):
        m.update(math.nan, moving_state(0.0))
    m.update(1.0, moving_state(1.0))
    with pytest.raises(ValueError, match="back in time"):
        m.update(1.0, moving_state(0.5))


def test_noise_rotation_is_small_and_unbiased() -> None:
    """The attitude noise is applied on the body side: the mean error rotation is ~0."""
    cfg = MocapConfig(position_noise_m=0.0, attitude_noise_deg=1.0, latency_s=0.0)
    R = exp_so3(np.array([0.3, -0.2, 1.0]))

    def state(t: float) -> VehicleState:
        return VehicleState(t, np.zeros(3), np.zeros(3), R, np.zeros(3))

    got = run(MocapModel(cfg, seed=3), 10.0, state, dt=0.01)
    errs = np.array([log_so3(R.T @ quat_to_matrix(s.q_enu_flu)) for _, s in got])
    assert np.abs(errs.mean(axis=0)).max() < 4 * math.radians(1.0) / math.sqrt(len(errs))
