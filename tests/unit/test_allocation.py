"""Rotor allocation: docs/paper.md eq. (4), its inverse and the saturation priorities."""

from __future__ import annotations

import numpy as np
import pytest

from companion.config import VehicleParams
from companion.control.allocation import Allocator, allocation_matrix

pytestmark = pytest.mark.unit


def test_matrix_is_equation_4(vehicle: VehicleParams) -> None:
    cT, cQ, d = vehicle.c_T_N_s2, vehicle.c_Q_N_m_s2, vehicle.arm_length_m
    eq4 = np.array(
        [
            [cT, cT, cT, cT],
            [0, 0, -d * cT, d * cT],
            [-d * cT, d * cT, 0, 0],
            [cQ, cQ, -cQ, -cQ],
        ]
    )
    assert np.allclose(allocation_matrix(vehicle), eq4, rtol=1e-12, atol=1e-15)


def test_round_trip_inside_limits(vehicle: VehicleParams) -> None:
    alloc = Allocator(vehicle)
    rng = np.random.default_rng(0)
    for _ in range(200):
        T = rng.uniform(8.0, 30.0)
        tau = rng.uniform(-0.3, 0.3, size=3) * np.array([1.0, 1.0, 0.05])
        a = alloc.allocate(T, tau)
        assert not a.saturated
        T2, tau2 = alloc.wrench(a.omega_rad_s)
        assert np.isclose(T2, T) and np.allclose(tau2, tau, atol=1e-12)
        assert np.isclose(a.thrust_N, T) and np.allclose(a.tau_flu_N_m, tau, atol=1e-12)


def test_yaw_gives_way_first(vehicle: VehicleParams) -> None:
    alloc = Allocator(vehicle)
    T = vehicle.weight_N * 1.06
    tau = np.array([0.8, -0.6, 0.4])  # far more yaw than the rotors can give on top
    a = alloc.allocate(T, tau)
    assert a.saturated
    assert np.isclose(a.thrust_N, T, rtol=1e-9)
    assert np.allclose(a.tau_flu_N_m[:2], tau[:2], rtol=1e-9)
    assert 0.0 <= a.tau_flu_N_m[2] < tau[2]
    w = a.omega_rad_s
    assert w.min() >= vehicle.rotor_speed_min_rad_s - 1e-9
    assert w.max() <= vehicle.rotor_speed_max_rad_s + 1e-9


def test_roll_pitch_kept_over_thrust_near_full_throttle(vehicle: VehicleParams) -> None:
    alloc = Allocator(vehicle)
    T = 0.98 * vehicle.thrust_curve.max_thrust_N
    tau = np.array([1.0, 0.0, 0.0])
    a = alloc.allocate(T, tau)
    assert a.saturated
    assert np.isclose(a.tau_flu_N_m[0], 1.0, rtol=1e-9)  # roll kept whole
    assert a.thrust_N < T  # the collective gave way


def test_impossible_roll_is_scaled_not_flipped(vehicle: VehicleParams) -> None:
    alloc = Allocator(vehicle)
    a = alloc.allocate(vehicle.weight_N, np.array([50.0, 25.0, 0.0]))
    assert a.saturated
    # direction of the roll/pitch torque is preserved
    got = a.tau_flu_N_m[:2]
    assert np.allclose(got / np.linalg.norm(got), np.array([2.0, 1.0]) / np.sqrt(5.0), atol=1e-9)
