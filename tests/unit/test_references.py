"""Reference generators: hover, the figure-eight of docs/paper.md eqs. (40)-(41), sampled paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp  # type: ignore[import-untyped]

from companion.config import GRAVITY_M_S2
from companion.planning.references import (
    FigureEight,
    Hover,
    PositionPath,
    ReferenceSource,
    SampledPath,
)

pytestmark = pytest.mark.unit


def _lemniscate_from_sigma(sigma: np.ndarray, center: np.ndarray) -> np.ndarray:
    """docs/paper.md eq. (40) written out independently of the module under test."""
    c30, s30 = math.cos(math.pi / 6), math.sin(math.pi / 6)
    c15, s15 = math.cos(math.pi / 12), math.sin(math.pi / 12)
    Rx = np.array([[1, 0, 0], [0, c30, -s30], [0, s30, c30]])
    Rz = np.array([[c15, -s15, 0], [s15, c15, 0], [0, 0, 1]])
    s, c = np.sin(sigma), np.cos(sigma)
    plane = np.stack([s * c / (s * s + 1), c / (s * s + 1), np.zeros_like(s)], axis=1)
    return np.asarray(plane @ (Rx @ Rz).T + center)


@pytest.mark.parametrize("speed", [0.5, 1.2, 1.5])
def test_figure_eight_moves_at_exactly_v(speed: float) -> None:
    ref = FigureEight(speed)
    t = np.linspace(0.0, 2.0 * ref.period_s, 4001)
    _, v, _, _ = ref.derivatives(t)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), speed, rtol=0, atol=1e-12)
    # and the positions themselves: path length over a period / period = V
    p = ref.positions(np.linspace(0.0, ref.period_s, 200001))
    length = np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))
    assert length / ref.period_s == pytest.approx(speed, rel=1e-8)


@pytest.mark.parametrize("speed", [1.2, 1.5])
def test_figure_eight_matches_numerical_integration_of_eq_41(speed: float) -> None:
    # docs/paper.md §6: sigma' = V sqrt(sin^2 sigma + 1), integrated numerically.
    center = np.array([0.3, -0.2, 1.2])
    sol = solve_ivp(
        lambda _t, s: speed * np.sqrt(np.sin(s) ** 2 + 1.0),
        (0.0, 24.0),
        [0.0],
        rtol=1e-12,
        atol=1e-12,
        dense_output=True,
    )
    t = np.linspace(0.0, 24.0, 997)
    want = _lemniscate_from_sigma(sol.sol(t)[0], center)
    got = FigureEight(speed, center).positions(t)
    np.testing.assert_allclose(got, want, atol=1e-8)


def test_figure_eight_derivatives_match_finite_differences() -> None:
    ref = FigureEight(1.2, (0.0, 0.0, 1.2))
    t = np.linspace(0.05, 9.0, 1001)
    h = 1e-5
    p, v, a, j = ref.derivatives(t)
    lo, hi = ref.derivatives(t - h), ref.derivatives(t + h)
    for k, analytic in enumerate((v, a, j)):
        numeric = (hi[k] - lo[k]) / (2.0 * h)
        np.testing.assert_allclose(analytic, numeric, atol=1e-7 * (1 + 10 * k))
    np.testing.assert_allclose(p, ref.positions(t), atol=1e-15)


@pytest.mark.parametrize(
    ("speed", "a_peak", "j_peak", "tilt_peak_deg"),
    [(1.2, 4.3, 16.0, 26.0), (1.5, 6.8, 30.0, 42.0)],
)
def test_figure_eight_peaks_match_paper_notes(
    speed: float, a_peak: float, j_peak: float, tilt_peak_deg: float
) -> None:
    # docs/paper.md §6; tilt = angle of (a + g e3) from vertical.
    ref = FigureEight(speed)
    t = np.linspace(0.0, ref.period_s, 40001)
    _, _, a, j = ref.derivatives(t)
    f = a + np.array([0.0, 0.0, GRAVITY_M_S2])
    tilt = np.degrees(np.arccos(f[:, 2] / np.linalg.norm(f, axis=1)))
    assert np.max(np.linalg.norm(a, axis=1)) == pytest.approx(a_peak, abs=0.06)
    assert np.max(np.linalg.norm(j, axis=1)) == pytest.approx(j_peak, abs=0.5)
    assert np.max(tilt) == pytest.approx(tilt_peak_deg, abs=0.5)
    # The lemniscate's curvature peaks at 3 (1/m): a_peak = 3 V^2 exactly.
    assert np.max(np.linalg.norm(a, axis=1)) == pytest.approx(3.0 * speed**2, rel=1e-6)


def test_figure_eight_geometry_start_point_and_period() -> None:
    center = np.array([1.0, 2.0, 1.2])
    ref = FigureEight(1.2, center, start_time_s=3.0)
    # sigma = 0 at the start: Rx(pi/6) Rz(pi/12) (0, 1, 0) + c
    want = _lemniscate_from_sigma(np.array([0.0]), center)[0]
    np.testing.assert_allclose(ref.position(3.0), want, atol=1e-15)
    np.testing.assert_allclose(ref.position(3.0 + ref.period_s), want, atol=1e-12)
    assert ref.length_m == pytest.approx(5.2441151, abs=1e-6)  # 4 K(-1) = 2 sqrt2 K(1/2)
    # every point lies in the plane through c with normal Rx Rz e3
    n = ref.ROTATION @ np.array([0.0, 0.0, 1.0])
    p = ref.positions(np.linspace(3.0, 3.0 + ref.period_s, 500))
    np.testing.assert_allclose((p - center) @ n, 0.0, atol=1e-14)
    # the velocity at the start points along the path (+x of the lemniscate's plane)
    v0 = ref.sample(3.0).v_enu_m_s
    np.testing.assert_allclose(v0, 1.2 * (ref.ROTATION @ np.array([1.0, 0.0, 0.0])), atol=1e-12)


def test_figure_eight_holds_before_start_and_after_end() -> None:
    ref = FigureEight(1.2, start_time_s=2.0, duration_s=5.0)
    before = ref.sample(0.0)
    np.testing.assert_allclose(before.p_enu_m, ref.position(2.0))
    for x in (before.v_enu_m_s, before.a_enu_m_s2, before.j_enu_m_s3):
        np.testing.assert_array_equal(x, 0.0)
    after = ref.sample(100.0)
    np.testing.assert_allclose(after.p_enu_m, ref.position(7.0))
    np.testing.assert_array_equal(after.v_enu_m_s, 0.0)
    assert np.linalg.norm(ref.sample(4.0).v_enu_m_s) == pytest.approx(1.2)


def test_position_sample_and_positions_agree() -> None:
    t = np.array([0.0, 0.37, 1.9, 5.55])
    for ref in (
        FigureEight(1.5, (0.5, 0.0, 1.0)),
        SampledPath(
            [0.0, 1.0, 2.0, 4.0], np.array([[0, 0, 1], [1, 0, 1], [1, 1, 1.5], [0, 2, 1.0]])
        ),
        Hover([0.5, 0.5, 1.3]),
    ):
        assert isinstance(ref, ReferenceSource)
        assert isinstance(ref, PositionPath)
        many = ref.positions(t)
        for i, ti in enumerate(t):
            np.testing.assert_allclose(ref.position(float(ti)), many[i], atol=1e-15)
            np.testing.assert_allclose(ref.sample(float(ti)).p_enu_m, many[i], atol=1e-15)


def test_hover_is_constant_with_zero_derivatives() -> None:
    ref = Hover([0.0, 0.0, 1.0], yaw_enu_rad=0.3)
    s = ref.sample(12.5)
    np.testing.assert_array_equal(s.p_enu_m, [0.0, 0.0, 1.0])
    for x in (s.v_enu_m_s, s.a_enu_m_s2, s.j_enu_m_s3):
        np.testing.assert_array_equal(x, 0.0)
    assert s.yaw_enu_rad == 0.3
    np.testing.assert_array_equal(ref.positions([0.0, 1.0]), [[0, 0, 1], [0, 0, 1]])


def test_sampled_path_reproduces_a_cubic_and_its_derivatives() -> None:
    # A not-a-knot cubic spline is exact for cubic polynomials.
    t = np.linspace(0.0, 3.0, 13)
    coeffs = np.array([[0.5, -1.0, 0.25, 0.1], [1.0, 0.0, -0.5, 0.2], [1.2, 0.3, 0.0, -0.05]])

    def poly(tt: np.ndarray, nu: int) -> np.ndarray:
        out = np.zeros((tt.size, 3))
        for axis in range(3):
            p = np.polynomial.Polynomial(coeffs[axis])
            out[:, axis] = p.deriv(nu)(tt) if nu else p(tt)
        return out

    path = SampledPath(t, poly(t, 0))
    tq = np.array([0.1, 0.77, 1.5, 2.99])
    got = path.derivatives(tq)
    for nu in range(4):
        np.testing.assert_allclose(got[nu], poly(tq, nu), atol=1e-11)


def test_sampled_path_holds_its_ends() -> None:
    path = SampledPath([1.0, 2.0, 3.0], [[0, 0, 1], [1, 0, 1], [2, 0, 1]])
    s = path.sample(0.0)
    np.testing.assert_allclose(s.p_enu_m, [0, 0, 1])
    np.testing.assert_array_equal(s.v_enu_m_s, 0.0)
    np.testing.assert_allclose(path.sample(10.0).p_enu_m, [2, 0, 1])
    assert path.sample(1.5).v_enu_m_s[0] == pytest.approx(1.0)


def test_bad_inputs_raise() -> None:
    with pytest.raises(ValueError):
        Hover([0.0, math.nan, 1.0])
    with pytest.raises(ValueError):
        FigureEight(0.0)
    with pytest.raises(ValueError):
        FigureEight(1.2, (0.0, 0.0, math.inf))
    with pytest.raises(ValueError):
        FigureEight(1.2).sample(math.nan)
    with pytest.raises(ValueError):
        FigureEight(1.2).positions([0.0, math.nan])
    with pytest.raises(ValueError):
        SampledPath([0.0, 1.0, 1.0], np.zeros((3, 3)))  # not strictly increasing
    with pytest.raises(ValueError):
        SampledPath([0.0, 1.0], np.array([[0, 0, 0], [0, math.nan, 0]]))
    with pytest.raises(ValueError):
        SampledPath([0.0, 1.0], np.zeros((3, 3)))  # shape mismatch
