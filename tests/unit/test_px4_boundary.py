"""The PX4 boundary (companion.io.px4): known answers and round trips of every conversion
between the paper's frames and units and PX4's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import frames
from companion.config import load_estimator, load_gains, load_planner, load_vehicle
from companion.io import px4
from companion.io.px4 import Px4Boundary, SetpointKind
from companion.pipeline import ControlPipeline
from companion.types import (
    AttitudeThrustCommand,
    MocapSample,
    RatesThrustCommand,
    TorqueThrustCommand,
)

pytestmark = pytest.mark.unit

VEHICLE = load_vehicle("quadro_xl")


def test_rates_go_to_frd_and_thrust_to_the_normalised_curve() -> None:
    b = Px4Boundary(VEHICLE)
    weight = VEHICLE.mass_kg * 9.80665
    sp = b.setpoint(RatesThrustCommand(np.array([0.1, 0.2, 0.3]), weight))
    assert sp.kind is SetpointKind.RATES
    np.testing.assert_allclose(sp.omega_frd_rad_s, [0.1, -0.2, -0.3])  # FLU -> FRD
    # THR_MDL_FAC = 0: thrust is linear, T / T_max
    assert sp.thrust_norm == pytest.approx(weight / VEHICLE.thrust_curve.max_thrust_N)
    roll, pitch, yaw, thrust = px4.attitude_rate_deg(sp)
    assert (roll, pitch, yaw) == pytest.approx((5.729578, -11.459156, -17.188734), abs=1e-6)
    assert thrust == sp.thrust_norm


def test_actuator_setpoints_are_px4_1_13_normalised_torque_and_thrust() -> None:
    """actuator_controls_0 as PX4 1.13 read it: FRD torque normalised by PX4's allocation
    scale (a normalised roll of 1 is the most effective motors at full differential), so
    the shim's PX4 mixer gives back the torque the controller asked for."""
    from sim.autopilot.mixer import Mixer

    b = Px4Boundary(VEHICLE)
    tau_flu = np.array([0.3, -0.2, 0.05])
    sp = b.setpoint(TorqueThrustCommand(tau_flu, 30.0, np.zeros(4)))
    assert sp.kind is SetpointKind.ACTUATORS
    per_unit = px4.px4_allocation(VEHICLE).torque_per_unit_frd_N_m
    np.testing.assert_allclose(sp.torque_norm_frd * per_unit, frames.flu_to_frd(tau_flu))
    assert sp.thrust_norm == pytest.approx(b.thrust_norm(30.0))
    mix = Mixer(VEHICLE).mix(sp.torque_norm_frd, sp.thrust_norm)
    np.testing.assert_allclose(mix.torque_allocated_norm_frd, sp.torque_norm_frd, atol=1e-9)


def test_the_actuator_path_is_refused_on_every_px4_over_mavlink() -> None:
    """PX4 1.14 removed SET_ACTUATOR_CONTROL_TARGET; PX4 1.13 publishes no
    offboard_control_mode flag for it, so its commander never engages Offboard on it. Only
    the simulator's non-PX4 test mode (debug.nonpx4_actuator_path) flies it."""
    assert px4.actuator_path_refusal("rates", (1, 15, 0)) == ""
    why = px4.actuator_path_refusal("actuators", (1, 15, 0))
    assert "control.command_path" in why and "1.15.0" in why and "rates" in why
    why13 = px4.actuator_path_refusal("actuators", (1, 13, 3))
    assert "1.13.3" in why13 and "no offboard_control_mode flag" in why13 and "rates" in why13
    assert px4.actuator_path_refusal("actuators", None) != ""
    assert px4.actuator_path_refusal("actuators", (1, 13, 3), nonpx4_test_mode=True) == ""
    assert px4.actuator_path_refusal("actuators", None, nonpx4_test_mode=True) == ""
    assert "removed" in px4.actuator_path_refusal("actuators", (1, 15, 0), nonpx4_test_mode=True)


def test_attitude_setpoint_is_the_ned_frd_attitude() -> None:
    b = Px4Boundary(VEHICLE)
    # nose north-east-ish (ENU yaw 30 deg), 10 deg roll: PX4 sees yaw 60 deg, roll 10 deg
    R = frames.R_from_euler_zyx(math.radians(10), 0.0, math.radians(30))
    sp = b.setpoint(AttitudeThrustCommand(R, 5.0))
    assert sp.kind is SetpointKind.ATTITUDE
    roll, pitch, yaw, _ = px4.attitude_deg(sp)
    assert (roll, pitch, yaw) == pytest.approx((10.0, 0.0, 60.0), abs=1e-9)
    assert px4.q_enu_flu_from_px4(sp.q_ned_frd) == pytest.approx(frames.matrix_to_quat(R))


def test_mocap_goes_to_px4_in_ned_with_frd_angles() -> None:
    q = frames.matrix_to_quat(frames.R_from_euler_zyx(0.0, 0.0, math.radians(90)))  # nose north
    s = MocapSample(0.0, np.array([1.0, 2.0, 3.0]), q)
    p_ned, (roll, pitch, yaw) = px4.vision_pose_ned(s)
    np.testing.assert_allclose(p_ned, [2.0, 1.0, -3.0])
    assert (roll, pitch, yaw) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)  # north = PX4 yaw 0
    p2, q_ned_frd = px4.odometry_pose_ned(s)
    np.testing.assert_allclose(p2, p_ned)
    assert frames.rotation_angle_between(frames.quat_to_matrix(q_ned_frd), np.eye(3)) < 1e-12


def test_imu_comes_in_flu() -> None:
    imu = px4.imu_from_px4(1.0, (0.1, 0.2, 0.3), (0.0, 0.0, -9.8))
    np.testing.assert_allclose(imu.omega_flu_rad_s, [0.1, -0.2, -0.3])
    np.testing.assert_allclose(imu.f_flu_m_s2, [0.0, 0.0, 9.8])  # at rest: +g up in FLU


@pytest.mark.parametrize(
    ("gyro", "accel", "reason"),
    [
        ((math.nan, 0.0, 0.0), (0.0, 0.0, -9.8), "non_finite"),
        ((0.0, 0.0, 0.0), (0.0, math.inf, -9.8), "non_finite"),
        ((0.0, -36.0, 0.0), (0.0, 0.0, -9.8), "out_of_range"),  # beyond 2000 deg/s
        ((0.0, 0.0, 0.0), (0.0, 0.0, -170.0), "out_of_range"),  # beyond 16 g
    ],
)
def test_imu_is_checked_where_it_enters(
    gyro: tuple[float, float, float], accel: tuple[float, float, float], reason: str
) -> None:
    with pytest.raises(px4.ImuReject) as exc:
        px4.imu_from_px4(1.0, gyro, accel, gyro_max_rad_s=35.0, accel_max_m_s2=160.0)
    assert exc.value.reason == reason
    # at the full scale itself the sample passes
    imu = px4.imu_from_px4(1.0, (35.0, 0.0, 0.0), (0.0, 0.0, -160.0), 35.0, 160.0)
    assert imu.omega_flu_rad_s[0] == 35.0


@pytest.mark.parametrize("path", ["rates", "actuators"])
def test_collective_command_is_thrust_only_with_equal_rotors(path: str) -> None:
    pipe = ControlPipeline(VEHICLE, load_gains(), load_planner(), load_estimator(), path=path)
    b = Px4Boundary(VEHICLE)
    weight = VEHICLE.mass_kg * 9.80665
    sp = b.setpoint(pipe.collective_command(weight))
    np.testing.assert_allclose(sp.omega_frd_rad_s, 0.0)
    np.testing.assert_allclose(sp.torque_norm_frd, 0.0)  # collective only: no torque
    assert sp.thrust_norm == pytest.approx(b.thrust_norm(weight))
    idle = b.setpoint(pipe.collective_command(0.0))
    assert idle.thrust_norm == 0.0 and not np.any(idle.torque_norm_frd)
