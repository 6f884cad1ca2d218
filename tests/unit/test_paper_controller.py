"""The paper controller (docs/paper.md §1-3) and the Lee baseline on the ideal model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import GRAVITY_M_S2, GainSet, PaperGains, VehicleParams
from companion.control.allocation import Allocator
from companion.control.geometric import GeometricController
from companion.control.paper import (
    PaperController,
    attitude_error,
    attitude_error_rate,
    gram_schmidt_reference,
    lyapunov_attitude,
    lyapunov_position,
    so3_attitude_control,
)
from companion.frames import R_from_euler_zyx, exp_so3, rotation_angle_between
from companion.types import Reference, RotorCommand, VehicleState
from sim.ideal import IdealModel
from sim.vehicle import TrueVehicle

pytestmark = pytest.mark.unit


def _state(p: np.ndarray, R: np.ndarray | None = None, t: float = 0.0) -> VehicleState:
    return VehicleState(
        t, np.asarray(p, float), np.zeros(3), np.eye(3) if R is None else R, np.zeros(3)
    )


def _fly(
    controller: PaperController | GeometricController,
    model: IdealModel,
    vehicle: VehicleParams,
    ref: Reference,
    seconds: float,
    dt: float = 0.005,
    hook=None,
) -> VehicleState:
    alloc = Allocator(vehicle)
    t = model.state.t_s
    for _ in range(round(seconds / dt)):
        s = model.state
        out = controller.step(s, ref, t)
        if hook is not None:
            hook(s, out)
        a = alloc.allocate(out.thrust_N, out.tau_d_flu_N_m)
        model.step(RotorCommand(a.omega_rad_s), dt)
        t += dt
    return model.state


def test_hover_at_reference_gives_weight_and_level_attitude(
    vehicle: VehicleParams, gains: GainSet
) -> None:
    for c in (PaperController(vehicle, gains.paper), GeometricController(vehicle, gains.geometric)):
        out = c.step(_state([1.0, 2.0, 1.5]), Reference(np.array([1.0, 2.0, 1.5])), 0.0)
        assert math.isclose(out.thrust_N, vehicle.mass_kg * GRAVITY_M_S2, rel_tol=1e-12)
        assert rotation_angle_between(out.R_ref_enu_flu, np.eye(3)) < 1e-12
        assert np.allclose(out.omega_d_flu_rad_s, 0.0, atol=1e-12)
        assert np.allclose(out.tau_d_flu_N_m, 0.0, atol=1e-12)


def test_attitude_error_is_zero_at_reference_and_odd() -> None:
    R = R_from_euler_zyx(0.3, -0.2, 1.0)
    assert np.allclose(attitude_error(R, R), 0.0)
    d = np.array([0.02, -0.01, 0.03])
    # small error: e_R is the rotation vector from R_ref to R
    assert np.allclose(attitude_error(R @ exp_so3(d), R), d, atol=1e-5)


def test_gram_schmidt_keeps_heading_and_is_a_rotation() -> None:
    R = R_from_euler_zyx(0.0, 0.0, 0.7)
    r3 = np.array([0.2, -0.1, 1.0])
    r3 /= np.linalg.norm(r3)
    R_ref = gram_schmidt_reference(r3, R)
    assert np.allclose(R_ref.T @ R_ref, np.eye(3), atol=1e-12)
    assert math.isclose(np.linalg.det(R_ref), 1.0, abs_tol=1e-12)
    assert np.allclose(R_ref[:, 2], r3)
    # r2_ref lies in the plane of r2 and r3_ref (eq. (13a))
    assert abs(np.linalg.det(np.column_stack((R_ref[:, 1], R[:, 1], r3)))) < 1e-12


def test_reference_rate_is_the_derivative_of_R_ref(vehicle: VehicleParams, gains: GainSet) -> None:
    """docs/paper.md §2: w_ref_1,2 from F'' equal the actual rotation rate of R_ref."""
    g = PaperGains(
        **{**{f: getattr(gains.paper, f) for f in gains.paper.__slots__}, "kb": np.zeros(3)}
    )
    c = PaperController(vehicle, g)
    R = R_from_euler_zyx(0.05, -0.03, 0.4)  # held fixed: R_ref then moves only through F'

    def at(t: float):
        p = np.array([0.3 * math.sin(1.3 * t), 0.2 * math.cos(0.7 * t), 1.0 + 0.1 * math.sin(t)])
        v = np.array([0.39 * math.cos(1.3 * t), -0.14 * math.sin(0.7 * t), 0.1 * math.cos(t)])
        a = np.array([-0.507 * math.sin(1.3 * t), -0.098 * math.cos(0.7 * t), -0.1 * math.sin(t)])
        ref = Reference(
            np.array([0.5 * math.sin(t), 0.0, 1.0]),
            np.array([0.5 * math.cos(t), 0.0, 0.0]),
            np.array([-0.5 * math.sin(t), 0.0, 0.0]),
            np.array([-0.5 * math.cos(t), 0.0, 0.0]),
        )
        return VehicleState(t, p, v, R, np.zeros(3), a), ref

    h = 1e-5
    for t in (0.3, 1.1, 2.5):
        s, ref = at(t)
        out = c.step(s, ref, t)
        s1, ref1 = at(t + h)
        R1 = c.step(s1, ref1, t + h).R_ref_enu_flu
        s0, ref0 = at(t - h)
        R0 = c.step(s0, ref0, t - h).R_ref_enu_flu
        W = out.R_ref_enu_flu.T @ (R1 - R0) / (2 * h)  # Q(w_ref)
        w_fd = np.array([W[2, 1], W[0, 2]])
        e_R = attitude_error(R, out.R_ref_enu_flu)
        w_ref = out.omega_d_flu_rad_s[:2] + g.k_rot * e_R[:2]
        assert np.allclose(w_ref, w_fd, atol=1e-5), (w_ref, w_fd)


def test_attitude_error_rate_matches_finite_difference() -> None:
    rng = np.random.default_rng(5)
    for _ in range(10):
        R = exp_so3(rng.normal(size=3))
        R_ref = exp_so3(rng.normal(size=3))
        w, w_ref = rng.normal(size=3), rng.normal(size=3)
        h = 1e-6
        e1 = attitude_error(R @ exp_so3(w * h), R_ref @ exp_so3(w_ref * h))
        e0 = attitude_error(R @ exp_so3(-w * h), R_ref @ exp_so3(-w_ref * h))
        A = tuple(map(tuple, (R_ref.T @ R).tolist()))
        assert np.allclose(
            attitude_error_rate(A, tuple(w), tuple(w_ref)), (e1 - e0) / (2 * h), atol=1e-6
        )


def test_attitude_lyapunov_decreases_from_170_degrees(
    vehicle: VehicleParams, gains: GainSet
) -> None:
    """V_att of eq. (27) decreases monotonically under tau_d of eq. (28).

    The proof's setting: a fixed attitude reference, true inertia, eq. (1d) integrated
    with small steps, from 170 deg of attitude error and a random spin.
    """
    g = gains.paper
    J = vehicle.J_kg_m2
    J_diag = vehicle.inertia_kg_m2.tolist()
    rng = np.random.default_rng(3)
    for trial in range(4):
        R_ref = exp_so3(rng.normal(size=3))
        axis = rng.normal(size=3)
        R = R_ref @ exp_so3(math.radians(170.0) * axis / np.linalg.norm(axis))
        w = rng.normal(scale=1.0, size=3)
        R_ref_t = tuple(map(tuple, R_ref.tolist()))
        V_prev = math.inf
        dt = 5e-4
        for k in range(6000):
            w_d, tau = so3_attitude_control(
                R_ref_t,
                (0.0, 0.0, 0.0),
                tuple(map(tuple, R.tolist())),
                tuple(w),
                g.k_rot,
                g.k_omega,
                J_diag,
            )
            V = lyapunov_attitude(R, R_ref, w, np.array(w_d))
            assert V <= V_prev + 1e-7, (trial, k, V, V_prev)
            V_prev = V
            w = w + dt * np.linalg.solve(J, np.array(tau) - np.cross(w, J @ w))
            R = R @ exp_so3(w * dt)
        assert rotation_angle_between(R, R_ref) < math.radians(0.5)


def test_position_lyapunov_decreases_with_perfect_attitude(
    vehicle: VehicleParams, gains: GainSet
) -> None:
    """V_pos2 of eq. (10) decreases when R F = F' exactly (point mass, unknown force b)."""
    c = PaperController(vehicle, gains.paper)
    m = vehicle.mass_kg
    b = np.array([0.4, -0.3, 0.8])
    p, v = np.array([0.8, -0.5, 1.6]), np.array([0.5, 0.2, -0.3])
    ref = Reference(np.array([0.0, 0.0, 1.0]))
    dt = 1e-3
    V_prev = math.inf
    for k in range(int(15 / dt)):
        s_now = VehicleState(k * dt, p, v, np.eye(3), np.zeros(3))
        out = c.step(s_now, ref, k * dt)
        F = out.thrust_N * out.R_ref_enu_flu[:, 2]
        e_b = (c.b_est_enu_N - b) / m
        V = lyapunov_position(p - ref.p_enu_m, c.velocity_error(s_now, ref), e_b, gains.paper)
        assert V <= V_prev + 1e-9, (k, V, V_prev)
        V_prev = V
        a = (F + b) / m - GRAVITY_M_S2 * np.array([0, 0, 1.0])
        p, v = p + dt * v, v + dt * a
    assert np.linalg.norm(p - ref.p_enu_m) < 2e-3
    assert np.allclose(c.b_est_enu_N, b, atol=0.02)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_converges_from_random_states_with_large_attitude_errors(
    vehicle: VehicleParams, gains: GainSet, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    angle = rng.uniform(math.radians(120), math.radians(170))
    R0 = exp_so3(angle * axis / np.linalg.norm(axis))
    s0 = VehicleState(
        0.0,
        np.array([0.0, 0.0, 20.0]) + rng.uniform(-1, 1, 3),
        rng.normal(0, 1, 3),
        R0,
        rng.normal(0, 2, 3),
    )
    model = IdealModel(
        TrueVehicle.from_nominal(vehicle, motor_time_constant_s=0.0), s0, physics_dt_s=0.001
    )
    c = PaperController(vehicle, gains.paper)
    ref = Reference(np.array([0.0, 0.0, 20.0]))
    V_att: list[float] = []
    V_pos: list[float] = []
    limited: list[bool] = []
    cos_max_tilt = math.cos(gains.paper.max_tilt_rad)

    def record(s_now: VehicleState, out) -> None:
        s = s_now
        # the commanded force at its tilt or thrust limit: the loop is open there
        limited.append(
            out.R_ref_enu_flu[2, 2] <= cos_max_tilt + 1e-9
            or out.thrust_N <= gains.paper.min_thrust_N + 1e-9
        )
        V_att.append(
            lyapunov_attitude(
                s.R_enu_flu, out.R_ref_enu_flu, s.omega_flu_rad_s, out.omega_d_flu_rad_s
            )
        )
        V_pos.append(
            lyapunov_position(
                s.p_enu_m - ref.p_enu_m,
                c.velocity_error(s_now, ref),
                c.b_est_enu_N / vehicle.mass_kg,
                gains.paper,
            )
        )

    final = _fly(c, model, vehicle, ref, 25.0, dt=0.002, hook=record)
    assert np.linalg.norm(final.p_enu_m - ref.p_enu_m) < 0.01
    assert rotation_angle_between(final.R_enu_flu, np.eye(3)) < math.radians(1.0)
    # sampled along the trajectory: both Lyapunov functions fall by orders of magnitude,
    # and V_pos never grows by more than integration noise once the flip is done and the
    # command has left its limits for good (the proof holds only off the limits: seed 1
    # climbs at minimum thrust and the 50 deg tilt limit for seconds after its flip)
    assert V_att[-1] < 1e-3 * max(V_att[:50])
    assert V_pos[-1] < 1e-3 * max(V_pos)
    last_limited = max((i for i, lim in enumerate(limited) if lim), default=-1)
    settled = next(i for i, v in enumerate(V_att) if v < 1e-3 and i > last_limited)
    assert all(
        b <= a + 1e-6
        for a, b in zip(V_pos[settled + 500 :: 50], V_pos[settled + 550 :: 50], strict=False)
    )


def test_observer_removes_mass_error_and_unknown_force_lee_keeps_offset(
    vehicle: VehicleParams, gains: GainSet
) -> None:
    """1.588 kg flown, 1.5 kg told, 0.36 N side force (docs/paper.md §1)."""
    force = np.array([0.36, 0.0, 0.0])
    true = TrueVehicle.from_nominal(vehicle, mass_kg=1.588, motor_time_constant_s=0.0)
    ref = Reference(np.array([0.0, 0.0, 1.0]))
    results = {}
    for c in (PaperController(vehicle, gains.paper), GeometricController(vehicle, gains.geometric)):
        model = IdealModel(true, _state([0.5, 0.5, 1.3], R_from_euler_zyx(2.9, 0.3, 1.0)))
        model.external_force_enu_N = force
        final = _fly(c, model, vehicle, ref, 30.0, dt=0.01)
        results[c.name] = (np.linalg.norm(final.p_enu_m - ref.p_enu_m), c)
    err_paper, paper = results["paper"]
    err_lee, _ = results["geometric"]
    assert err_paper < 1e-3
    # the estimate converges to the disturbance the nominal model sees: b - (m - m_nom) g e3
    expected_b = force - (1.588 - 1.5) * GRAVITY_M_S2 * np.array([0, 0, 1.0])
    assert np.allclose(paper.b_est_enu_N, expected_b, atol=0.02)
    # Lee et al. keep a steady offset (the paper's observation): the disturbance the nominal
    # model sees over the position stiffness, |b - (m - m_nom) g e3| / (m_nom kx)
    lee_offset = np.linalg.norm(expected_b) / (vehicle.mass_kg * gains.geometric.kx[0])
    assert err_lee == pytest.approx(lee_offset, rel=0.05)
    assert err_lee > 0.005


def test_observer_is_frozen_on_the_ground_and_bounded(
    vehicle: VehicleParams, gains: GainSet
) -> None:
    c = PaperController(vehicle, gains.paper)
    s = _state([0.0, 0.0, 0.0])
    ref = Reference(np.array([0.0, 0.0, 1.0]))
    for k in range(500):
        c.step(s, ref, k * 0.01, on_ground=True)
    assert np.allclose(c.b_est_enu_N, 0.0)
    for k in range(500, 5000):
        c.step(s, ref, k * 0.01)
    assert np.all(np.abs(c.b_est_enu_N) <= gains.paper.b_est_max_N + 1e-12)
    assert abs(c.b_est_enu_N[2]) == pytest.approx(gains.paper.b_est_max_N)


def test_tilt_is_limited(vehicle: VehicleParams, gains: GainSet) -> None:
    for c in (PaperController(vehicle, gains.paper), GeometricController(vehicle, gains.geometric)):
        out = c.step(_state([30.0, 0.0, 1.0]), Reference(np.array([0.0, 0.0, 1.0])), 0.0)
        tilt = math.acos(out.R_ref_enu_flu[2, 2])
        assert tilt == pytest.approx(gains.paper.max_tilt_rad, abs=1e-9)
        assert out.R_ref_enu_flu[0, 2] < 0  # leaning back towards the reference (west)
