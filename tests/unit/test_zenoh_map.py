"""The Zenoh link's pure mapping (companion.io.px4link.zenoh_map): setpoints of each command
path as PX4's uORB messages, mocap as vehicle_visual_odometry, commands, PX4's state in the
link protocol's terms; the motors path's outputs; which link refuses which path; the
``[px4]`` settings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import frames
from companion.config import VehicleParams
from companion.control.allocation import Allocator
from companion.io import px4
from companion.io.px4 import (
    Px4Boundary,
    Setpoint,
    SetpointKind,
    actuator_path_refusal,
    effectiveness_matrix,
    motor_outputs,
)
from companion.io.px4_msgs import layout
from companion.io.px4link import zenoh_map as zm
from companion.io.px4link.protocol import FlightMode, LandedState
from companion.params import load
from companion.section import ConfigError, Section
from companion.service.settings import Px4Settings
from companion.types import MocapSample, TorqueThrustCommand

pytestmark = pytest.mark.unit

Q_ID = np.array([1.0, 0.0, 0.0, 0.0])
Z3 = np.zeros(3)


def _flags(kind: SetpointKind) -> set[str]:
    m = zm.offboard_control_mode(kind, 5)
    return {k for k, v in m.items() if v is True}


def test_each_path_sets_exactly_its_offboard_flag() -> None:
    assert _flags(SetpointKind.RATES) == {"body_rate"}
    assert _flags(SetpointKind.ACTUATORS) == {"thrust_and_torque"}
    assert _flags(SetpointKind.MOTORS) == {"direct_actuator"}
    assert _flags(SetpointKind.ATTITUDE) == {"attitude"}
    layout("OffboardControlMode").encode(zm.offboard_control_mode(SetpointKind.MOTORS, 5))


def test_rates_setpoint_is_frd_rates_and_thrust_up_negative_z() -> None:
    sp = Setpoint(SetpointKind.RATES, 0.4, np.array([0.1, -0.2, 0.3]), Q_ID, Z3)
    [(topic, f)] = zm.setpoint_messages(sp, 77)
    assert topic == zm.VEHICLE_RATES_SETPOINT
    assert (f["roll"], f["pitch"], f["yaw"]) == (0.1, -0.2, 0.3)
    assert f["thrust_body"] == (0.0, 0.0, -0.4)
    assert f["reset_integral"] is False
    back = layout("VehicleRatesSetpoint").decode(layout("VehicleRatesSetpoint").encode(f))
    assert back["thrust_body"][2] == pytest.approx(-0.4)


def test_actuators_path_is_torque_and_thrust_setpoints() -> None:
    sp = Setpoint(SetpointKind.ACTUATORS, 0.5, Z3, Q_ID, np.array([0.1, 0.2, -0.3]))
    msgs = dict(zm.setpoint_messages(sp, 1234))
    assert msgs[zm.VEHICLE_TORQUE_SETPOINT]["xyz"] == (0.1, 0.2, -0.3)
    assert msgs[zm.VEHICLE_THRUST_SETPOINT]["xyz"] == (0.0, 0.0, -0.5)
    assert msgs[zm.VEHICLE_TORQUE_SETPOINT]["timestamp_sample"] == 1234


def test_motors_path_pads_unused_channels_with_nan() -> None:
    sp = Setpoint(SetpointKind.MOTORS, 0.5, Z3, Q_ID, Z3, np.array([0.1, 0.2, 0.3, 0.4]))
    [(topic, f)] = zm.setpoint_messages(sp, 9)
    assert topic == zm.ACTUATOR_MOTORS
    control = f["control"]
    assert control[:4] == (0.1, 0.2, 0.3, 0.4)
    assert len(control) == zm.NUM_MOTOR_CONTROLS and all(math.isnan(c) for c in control[4:])
    assert f["reversible_flags"] == 0


def test_attitude_setpoints_are_vehicle_attitude_setpoint() -> None:
    q = np.array([math.cos(0.2), 0.0, math.sin(0.2), 0.0])
    sp = Setpoint(SetpointKind.ATTITUDE, 0.5, Z3, q, Z3)
    [(topic, f)] = zm.setpoint_messages(sp, 0)
    assert topic == zm.VEHICLE_ATTITUDE_SETPOINT
    assert f["q_d"] == tuple(q) and f["thrust_body"] == (0.0, 0.0, -0.5)
    assert f["yaw_sp_move_rate"] == 0.0
    layout("VehicleAttitudeSetpoint").encode(f)


def test_motor_outputs_are_the_effectiveness_inverse_of_torque_and_thrust(
    vehicle: VehicleParams,
) -> None:
    """Unsaturated, each motor's output is the thrust fraction the effectiveness matrix
    (PX4's control_allocator: pseudo-inverse of B) gives for the same torque and thrust."""
    alloc = Allocator(vehicle)
    tau_flu = np.array([0.05, -0.08, 0.02])
    thrust = vehicle.weight_N
    a = alloc.allocate(thrust, tau_flu)
    u = motor_outputs(vehicle, a.omega_rad_s)
    B = effectiveness_matrix(vehicle)
    wrench = np.concatenate([frames.flu_to_frd(tau_flu), [-thrust]])
    expected = np.linalg.pinv(B) @ wrench
    np.testing.assert_allclose(u, expected, atol=1e-9)
    # and B @ u gives the torque and thrust back
    np.testing.assert_allclose(B @ u, wrench, atol=1e-9)


def test_boundary_sends_motors_only_when_told(vehicle: VehicleParams) -> None:
    w = np.full(4, 0.5 * vehicle.rotor_speed_max_rad_s)
    cmd = TorqueThrustCommand(np.zeros(3), 10.0, w)
    sp = Px4Boundary(vehicle, motors=True).setpoint(cmd)
    assert sp.kind is SetpointKind.MOTORS
    np.testing.assert_allclose(sp.motors_norm, 0.25)
    assert Px4Boundary(vehicle).setpoint(cmd).kind is SetpointKind.ACTUATORS
    assert sp.is_finite()
    bad = sp.replace_values(sp.omega_frd_rad_s, sp.thrust_norm, sp.torque_norm_frd,
                            np.array([0.1, math.nan, 0.1, 0.1]))  # fmt: skip
    assert not bad.is_finite()


def test_visual_odometry_is_ned_frd_with_its_sample_time() -> None:
    # ENU (1, 2, 3), body FLU yawed 90 deg left of east = facing north
    q_enu_flu = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    s = MocapSample(10.0, np.array([1.0, 2.0, 3.0]), q_enu_flu)
    f = zm.visual_odometry(s, 5_000_000, 258)
    assert f["position"] == (2.0, 1.0, -3.0)
    assert f["pose_frame"] == zm.POSE_FRAME_NED
    w = f["q"][0]  # facing north in NED: yaw 0
    assert abs(w) == pytest.approx(1.0, abs=1e-9)
    assert f["timestamp_sample"] == 5_000_000
    assert f["reset_counter"] == 2  # 258 & 0xFF
    assert all(math.isnan(v) for v in f["velocity"] + f["position_variance"])
    layout("VehicleOdometry").encode(f)


def test_px4_time_maps_through_the_boot_offset() -> None:
    assert zm.px4_time_us(105.0, 100.0) == 5_000_000
    assert zm.px4_time_us(105.0, math.inf) == 0  # no IMU yet: no PX4 time
    assert zm.px4_time_us(99.0, 100.0) == 0  # before PX4 booted


def test_commands_are_mavlinks_ids_and_params() -> None:
    assert (zm.ARM.command, zm.ARM.param1) == (400, 1.0)
    assert (zm.KILL.param1, zm.KILL.param2) == (0.0, 21196.0)
    assert (zm.HOLD.command, zm.HOLD.param2, zm.HOLD.param3) == (176, 4.0, 3.0)
    assert (zm.OFFBOARD.command, zm.OFFBOARD.param2) == (176, 6.0)
    assert zm.LAND.command == 21
    f = zm.vehicle_command(zm.ekf_origin_command(47.1, 8.5, 488.0), 3, 1, 1)
    assert (f["command"], f["param5"], f["param6"], f["param7"]) == (100000, 47.1, 8.5, 488.0)
    assert f["from_external"] is True and f["source_component"] == zm.SOURCE_COMPONENT
    layout("VehicleCommand").encode(f)


def test_acks_for_others_are_not_ours() -> None:
    assert zm.ack_for_us({"target_system": 1, "target_component": zm.SOURCE_COMPONENT})
    assert zm.ack_for_us({"target_system": 0, "target_component": 0})
    assert not zm.ack_for_us({"target_system": 255, "target_component": 190})
    assert zm.ack_result_name(2) == "DENIED" and zm.ack_result_name(42) == "RESULT_42"


def test_vehicle_status_to_flight_mode_and_landed_state() -> None:
    assert zm.flight_mode(14) is FlightMode.OFFBOARD
    assert zm.flight_mode(4) is FlightMode.HOLD
    assert zm.flight_mode(18) is FlightMode.LAND
    assert zm.flight_mode(12) is FlightMode.LAND  # DESCEND
    assert zm.flight_mode(2) is FlightMode.POSCTL
    assert zm.flight_mode(99) is FlightMode.UNKNOWN
    assert zm.armed({"arming_state": 2}) and not zm.armed({"arming_state": 1})
    assert zm.landed_state(True, 14) is LandedState.ON_GROUND
    assert zm.landed_state(False, 14) is LandedState.IN_AIR
    assert zm.landed_state(False, 18) is LandedState.LANDING
    assert zm.landed_state(False, 17) is LandedState.TAKING_OFF


def test_which_link_refuses_which_path() -> None:
    # MAVLink: the 1.13 actuator path only, and it now points to the Zenoh link
    why = actuator_path_refusal("actuators", (1, 15, 0), "mavlink")
    assert 'px4.link = "zenoh"' in why
    assert "motors" in actuator_path_refusal("motors", None, "mavlink")
    # PX4 1.13 never engaged it (no offboard flag): only the simulator's non-PX4 test mode
    assert "no offboard_control_mode flag" in actuator_path_refusal("actuators", (1, 13, 3))
    assert actuator_path_refusal("actuators", (1, 13, 3), nonpx4_test_mode=True) == ""
    # Zenoh: every path from 1.17 on; older PX4 has no Zenoh module
    for path in ("rates", "actuators", "motors"):
        assert actuator_path_refusal(path, (1, 18, 0), "zenoh") == ""
        assert "1.17" in actuator_path_refusal(path, (1, 15, 2), "zenoh")
    assert px4.ZENOH_MIN_PX4 == (1, 17, 0)


def _load_px4(values: dict[str, object]) -> Px4Settings:
    return load(Px4Settings, Section(values, "test.toml", "px4."))


def test_px4_settings_defaults_and_checks() -> None:
    p = _load_px4({})
    assert (p.link, p.zenoh_domain_id, p.zenoh_namespace, p.own_session) == (
        "mavlink", 0, "", False,
    )  # fmt: skip
    assert _load_px4({"link": "zenoh", "zenoh_connect": ["tcp/127.0.0.1:7447"]}).own_session
    for bad, key in (
        ({"link": "dds"}, "px4.link"),
        ({"zenoh_domain_id": 300}, "px4.zenoh_domain_id"),
        ({"zenoh_domain_id": "0"}, "px4.zenoh_domain_id"),
        ({"zenoh_namespace": "/uav1"}, "px4.zenoh_namespace"),
        ({"zenoh_namespace": "1uav"}, "px4.zenoh_namespace"),
        ({"zenoh_listen": ["127.0.0.1:7447"]}, "px4.zenoh_listen"),
        ({"zenoh_typo": 1}, "zenoh_typo"),
    ):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            _load_px4(bad)
    assert _load_px4({"zenoh_namespace": "uav1/px4"}).zenoh_namespace == "uav1/px4"


def test_px4_check_covers_the_zenoh_modules_parameters_on_the_zenoh_link() -> None:
    from companion.px4_params import Px4Context, check, values_to_apply

    names = {f.name for f in check({}, Px4Context())}
    assert "ZENOH_ENABLE" not in names and "ZENOH_DOMAIN_ID" not in names  # MAVLink link
    ctx = Px4Context(link="zenoh", zenoh_domain_id=7)
    found = {f.name: f for f in check({"ZENOH_ENABLE": 0.0, "ZENOH_DOMAIN_ID": 7.0}, ctx)}
    assert not found["ZENOH_ENABLE"].ok and found["ZENOH_DOMAIN_ID"].ok
    assert found["ZENOH_ENABLE"].dangerous  # a bridge that is off refuses take-off, saying why
    missing = {f.name: f for f in check({}, ctx)}  # a PX4 without the module: "missing"
    assert missing["ZENOH_ENABLE"].value is None and not missing["ZENOH_ENABLE"].ok
    applied = values_to_apply(ctx)
    assert applied["ZENOH_ENABLE"] == 1.0 and applied["ZENOH_DOMAIN_ID"] == 7.0


def test_the_attitude_fallbacks_work_on_both_links() -> None:
    """The bad-IMU attitude mode (and the slow-link switch) on the Zenoh link as on MAVLink:
    its attitude setpoints are vehicle_attitude_setpoint."""
    import dataclasses

    from companion.service.config import DEFAULT_CONFIG, load_service_config
    from companion.service.director.context import ImuSwitch

    cfg = load_service_config(DEFAULT_CONFIG)
    zen = dataclasses.replace(cfg, px4=Px4Settings(link="zenoh"))
    assert ImuSwitch(cfg).update(10.0, 1.0) != ""  # MAVLink: attitude setpoints
    sw = ImuSwitch(zen)
    assert sw.update(10.0, 1.0) != "" and sw.degraded


def test_output_guard_clamps_each_motor_and_drops_non_finite_ones() -> None:
    from companion.service.config import DEFAULT_CONFIG, load_service_config
    from companion.service.safety import OutputGuard

    guard = OutputGuard(load_service_config(DEFAULT_CONFIG).safety)
    sp = Setpoint(SetpointKind.MOTORS, 0.5, Z3, Q_ID, Z3, np.array([0.2, 1.3, -0.1, 0.5]))
    out = guard.guard(sp, in_flight=True)
    assert out is not None and list(out.motors_norm) == [0.2, 1.0, 0.0, 0.5]
    assert guard.saturated and guard.clamped_total == 1
    ok = Setpoint(SetpointKind.MOTORS, 0.5, Z3, Q_ID, Z3, np.array([0.2, 0.3, 0.4, 0.5]))
    assert guard.guard(ok, in_flight=True) is ok
    bad = Setpoint(SetpointKind.MOTORS, 0.5, Z3, Q_ID, Z3, np.array([0.2, math.nan, 0.4, 0.5]))
    assert guard.guard(bad, in_flight=True) is None
