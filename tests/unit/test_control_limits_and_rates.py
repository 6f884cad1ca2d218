"""The control-law details added with the tuning of issue "Simulator": the filtered
``w_ref'`` / ``Omega_d'`` (docs/paper.md §3), the reference rate of a tilt-limited force
(§2), observer anti-windup while the force is limited (§1), and the matched Lee settings."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from companion.config import CONFIG_DIR, GainSet, VehicleParams, load_gains
from companion.control._derivative import FilteredDerivative
from companion.control.geometric import GeometricController
from companion.control.paper import (
    PaperController,
    _limit_tilt,
    _limit_tilt_rate,
    attitude_error,
    so3_attitude_control,
)
from companion.frames import R_from_euler_zyx
from companion.section import ConfigError
from companion.types import Reference, VehicleState

pytestmark = pytest.mark.unit


# --- FilteredDerivative -----------------------------------------------------------------


def test_derivative_of_a_ramp_converges_to_its_slope() -> None:
    d = FilteredDerivative(40.0, math.inf)
    assert d.update((1.0, 2.0, 3.0), 0.0) == (0.0, 0.0, 0.0)  # first sample: no rate yet
    for k in range(1, 60):
        t = 0.01 * k
        out = d.update((1.0 + 2.0 * t, 2.0 - 0.5 * t, 3.0), t)
    assert out == pytest.approx((2.0, -0.5, 0.0), abs=1e-9)


def test_derivative_is_clamped_kept_when_time_stalls_and_reset() -> None:
    d = FilteredDerivative(1000.0, 5.0)  # ~no filtering: the clamp shows directly
    d.update((0.0, 0.0, 0.0), 0.0)
    out = d.update((1.0, -1.0, 0.001), 0.01)  # a jump: 100 rad/s^2 raw
    assert max(abs(out[0]), abs(out[1])) <= 5.0 + 1e-12
    assert out[0] > 4.9 and out[1] < -4.9 and out[2] == pytest.approx(0.1, rel=1e-6)
    assert d.update((7.0, 7.0, 7.0), 0.01) == out  # same time: unchanged
    assert d.update((7.0, 7.0, 7.0), 0.005) == out  # time went back: unchanged
    d.reset()
    assert d.value == (0.0, 0.0, 0.0)
    assert d.update((9.0, 9.0, 9.0), 1.0) == (0.0, 0.0, 0.0)


def test_derivative_disabled_is_always_zero_and_bad_settings_are_rejected() -> None:
    d = FilteredDerivative(0.0, math.inf)
    for k in range(5):
        assert d.update((float(k), 0.0, 0.0), 0.01 * k) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="cutoff_hz"):
        FilteredDerivative(-1.0, 1.0)
    with pytest.raises(ValueError, match="max_abs"):
        FilteredDerivative(10.0, 0.0)


def test_reference_rate_derivative_adds_J_times_it_to_the_torque() -> None:
    R_ref = tuple(map(tuple, R_from_euler_zyx(0.2, -0.1, 0.3).tolist()))
    R = tuple(map(tuple, R_from_euler_zyx(0.25, -0.05, 0.2).tolist()))
    w, w_ref, J = (0.3, -0.2, 0.1), (0.1, 0.4, -0.2), [0.03, 0.03, 0.055]
    w_d0, tau0 = so3_attitude_control(R_ref, w_ref, R, w, 8.0, 4.0, J)  # type: ignore[arg-type]
    w_d1, tau1 = so3_attitude_control(R_ref, w_ref, R, w, 8.0, 4.0, J, (2.0, -1.0, 0.5))  # type: ignore[arg-type]
    assert w_d1 == w_d0  # the rates path is unaffected
    assert np.subtract(tau1, tau0) == pytest.approx(np.multiply(J, (2.0, -1.0, 0.5)))


# --- the rate of the tilt-limited force ----------------------------------------------------


def test_limit_tilt_rate_is_the_derivative_of_limit_tilt() -> None:
    rng = np.random.default_rng(11)
    max_tilt, min_thrust, h = math.radians(50.0), 5.0, 1e-6
    regimes = set()
    for _ in range(500):
        F = tuple(rng.normal(0.0, 15.0, 3))
        F_dot = tuple(rng.normal(0.0, 30.0, 3))
        hi = _limit_tilt(tuple(np.add(F, np.multiply(F_dot, h))), max_tilt, min_thrust)
        lo = _limit_tilt(tuple(np.subtract(F, np.multiply(F_dot, h))), max_tilt, min_thrust)
        fd = (np.array(hi) - np.array(lo)) / (2.0 * h)
        got = np.array(_limit_tilt_rate(F, F_dot, max_tilt, min_thrust))  # type: ignore[arg-type]
        assert got == pytest.approx(fd, rel=1e-5, abs=1e-5)
        lim = _limit_tilt(F, max_tilt, min_thrust)  # type: ignore[arg-type]
        regimes.add((F[2] <= min_thrust, lim[:2] != F[:2]))
        if lim == F:
            assert tuple(got) == F_dot  # no limit active: the plain F''
    assert len(regimes) == 4  # free, tilt-clamped, thrust-held, both


def _clamped_state(t: float) -> tuple[VehicleState, Reference]:
    """Far (3 m) from the reference, so the commanded force sits on the tilt limit."""
    p = np.array([3.0 + 0.3 * math.sin(1.3 * t), 0.2 * math.cos(0.7 * t), 1.0])
    v = np.array([0.39 * math.cos(1.3 * t), -0.14 * math.sin(0.7 * t), 0.0])
    a = np.array([-0.507 * math.sin(1.3 * t), -0.098 * math.cos(0.7 * t), 0.0])
    R = R_from_euler_zyx(0.05, -0.03, 0.4)
    return VehicleState(t, p, v, R, np.zeros(3), a), Reference(np.array([0.0, 0.0, 1.0]))


@pytest.mark.parametrize("name", ["paper", "geometric"])
def test_reference_rate_is_the_rate_of_R_ref_on_the_tilt_limit(
    vehicle: VehicleParams, gains: GainSet, name: str
) -> None:
    """docs/paper.md §2: w_ref is the rotation rate of R_ref, also while the tilt limit
    shapes R_ref (the unlimited F'' there gives a wrong, much larger rate)."""
    g = dataclasses.replace(gains.paper, kb=np.zeros(3))

    def make() -> PaperController | GeometricController:
        if name == "paper":
            return PaperController(vehicle, g)
        return GeometricController(vehicle, gains.geometric)

    h = 1e-5
    for t in (0.3, 1.1, 2.5):
        s, ref = _clamped_state(t)
        c = make()
        out = c.step(s, ref, t)
        tilt = math.acos(out.R_ref_enu_flu[2, 2])
        assert tilt == pytest.approx(gains.paper.max_tilt_rad, abs=1e-9)  # on the limit
        R1 = make().step(*_clamped_state(t + h), t + h).R_ref_enu_flu
        R0 = make().step(*_clamped_state(t - h), t - h).R_ref_enu_flu
        W = out.R_ref_enu_flu.T @ (R1 - R0) / (2 * h)  # Q(w_ref)
        if name == "paper":
            e_R = attitude_error(s.R_enu_flu, out.R_ref_enu_flu)
            w_ref = out.omega_d_flu_rad_s[:2] + g.k_rot * e_R[:2]
            assert np.allclose(w_ref, [W[2, 1], W[0, 2]], atol=1e-5), (w_ref, W)
        else:  # Lee: omega_cmd = R^T R_d Omega_d - k_rot e_R, Omega_d = vee(R_d^T R_d')
            e_R = attitude_error(s.R_enu_flu, out.R_ref_enu_flu)
            Od = out.omega_d_flu_rad_s + gains.geometric.k_rot * e_R
            Omega_d = out.R_ref_enu_flu.T @ s.R_enu_flu @ Od
            assert np.allclose(Omega_d[:2], [W[2, 1], W[0, 2]], atol=1e-5), (Omega_d, W)


# --- observer anti-windup -------------------------------------------------------------------


def test_observer_is_frozen_while_the_force_is_limited(
    vehicle: VehicleParams, gains: GainSet
) -> None:
    g = dataclasses.replace(gains.paper, observer_freeze_when_limited=True)
    far, _ = _clamped_state(0.0)
    ref = Reference(np.array([0.0, 0.0, 1.0]))
    c = PaperController(vehicle, g)
    for k in range(100):
        c.step(far, ref, 0.01 * k)
    assert np.all(c.b_est_enu_N == 0.0)  # 3 m off: tilt-limited the whole second
    near = dataclasses.replace(far, p_enu_m=np.array([0.05, 0.0, 1.0]))
    for k in range(100, 110):
        c.step(near, ref, 0.01 * k)
    assert c.b_est_enu_N[0] > 0.0  # integrates again once the force is not limited
    # the paper's plain observer (the option off) integrates in both cases
    c = PaperController(vehicle, dataclasses.replace(g, observer_freeze_when_limited=False))
    for k in range(10):
        c.step(far, ref, 0.01 * k)
    assert c.b_est_enu_N[0] > 0.0


# --- matched Lee settings --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "value"), [("omega_d_rate_lpf_hz", "10.0"), ("omega_d_rate_max_rad_s2", "7.0")]
)
def test_lee_derivative_settings_must_match_the_paper_ones(
    tmp_path: Path, key: str, value: str
) -> None:
    text = (CONFIG_DIR / "gains" / "default.toml").read_text()
    line = re.compile(rf"(?m)^{key} = \S+")
    assert line.search(text)
    bad = tmp_path / "g.toml"
    bad.write_text(line.sub(f"{key} = {value}", text, count=1))
    with pytest.raises(ConfigError, match=rf"geometric\.{key} = {value} does not match"):
        load_gains(bad)
