"""Issue 24's list of differences between ``sim.autopilot`` and PX4, each fixed against PX4's
source and tested here (rows 54 on of ``sim/autopilot/FIDELITY.md``): SET_ATTITUDE_TARGET's
type mask, the yaw torque low-pass, the rate integrator at maybe landed, the land detector's
hover-thrust estimate, EKF2's vision rules and PX4 1.13's SET_ACTUATOR_CONTROL_TARGET.

The vehicle-level tests drive :class:`PX4Vehicle` on the ideal model with a made-up clock
(``tests.unit.test_px4_commander.Bench``), through its MAVLink handlers.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from companion.config import load_vehicle
from sim.autopilot.cascade import make_inner_loop
from sim.autopilot.modes import FlightMode as F
from sim.autopilot.rate_control import RateController, load_rate_control_params
from tests.unit.test_autopilot_rules import _Msg
from tests.unit.test_px4_commander import ARM, SET_MODE, Bench

pytestmark = pytest.mark.unit

DT = 0.0025


def _attitude_target(mask: int, **fields: Any) -> _Msg:
    values: dict[str, Any] = {
        "q": [1.0, 0.0, 0.0, 0.0],
        "body_roll_rate": 0.0,
        "body_pitch_rate": 0.0,
        "body_yaw_rate": 0.0,
        "thrust": 0.1,
        "thrust_body": [0.0, 0.0, 0.0],
    }
    values.update(fields)
    return _Msg("SET_ATTITUDE_TARGET", type_mask=mask, **values)


def _armed_in_offboard(b: Bench) -> None:
    b.run(0.1)
    b.rates_sp(0.1)
    assert b.command(SET_MODE, 1.0, 6.0, 0.0) == 0
    assert b.command(ARM, 1.0) == 0
    assert b.v.mode is F.OFFBOARD and b.v.armed


# --- 1. SET_ATTITUDE_TARGET (mavlink_receiver.cpp handle_message_set_attitude_target) -----


def test_attitude_branch_drops_roll_and_pitch_rates_and_feeds_the_yaw_rate_forward() -> None:
    """Bit 128 clear: PX4 flies the quaternion; the roll and pitch rates are dropped and the
    yaw rate is ``yaw_sp_move_rate``, mc_att_control's feed-forward about world down."""
    b = Bench()
    _armed_in_offboard(b)
    q_now = [float(c) for c in b.v.attitude()[1]]  # hold the attitude it has
    rates = {"body_roll_rate": 1.0, "body_pitch_rate": -1.0, "body_yaw_rate": 0.5}
    b.v.handle(_attitude_target(0, q=q_now, **rates), b.now)
    assert b.v.sp is not None and b.v.sp.kind == "attitude"
    b.run(0.01)
    omega_sp = b.v.control.att_sp.omega_frd_rad_s
    # level on the ground, level asked: only the yaw feed-forward is left
    assert abs(omega_sp[0]) < 0.1 and abs(omega_sp[1]) < 0.1, omega_sp
    assert omega_sp[2] == pytest.approx(0.5, abs=0.05)
    # with the yaw rate ignored (bit 4) there is no feed-forward at all
    b.v.handle(_attitude_target(4, q=q_now, body_roll_rate=1.0, body_yaw_rate=0.5), b.now)
    b.run(0.01)
    assert np.all(np.abs(b.v.control.att_sp.omega_frd_rad_s) < 0.1)


def test_rates_need_roll_and_pitch_or_px4_publishes_nothing_not_even_the_signal() -> None:
    b = Bench()
    b.run(0.1)
    for mask in (128 | 1, 128 | 2, 128 | 3 | 4):
        b.v.handle(_attitude_target(mask), b.now)
        assert b.v.sp is None and b.v.offboard.last_setpoint_s() is None, mask
    b.v.handle(_attitude_target(128 | 4, body_yaw_rate=0.7), b.now)  # yaw ignored: fine
    assert b.v.sp is not None and b.v.sp.kind == "rates"
    assert b.v.offboard.last_setpoint_s() == b.now
    # an ignored axis is NaN: the rate controller holds the current rate there
    assert math.isnan(float(b.v.sp.omega_frd_rad_s[2]))


def test_throttle_ignored_is_zero_thrust_and_thrust_body_is_read_in_the_attitude_branch() -> None:
    b = Bench()
    b.run(0.1)
    b.v.handle(_attitude_target(128, thrust=0.6), b.now)
    assert b.v.sp is not None and b.v.sp.thrust_norm == pytest.approx(0.6)
    b.v.handle(_attitude_target(128 | 64, thrust=0.6), b.now)
    assert b.v.sp.thrust_norm == 0.0  # the setpoint's thrust_body stays zero
    b.v.handle(_attitude_target(64, thrust=0.6), b.now)
    assert b.v.sp.kind == "attitude" and b.v.sp.thrust_norm == 0.0
    b.v.handle(_attitude_target(32, thrust=0.6, thrust_body=[0.0, 0.0, -0.45]), b.now)
    assert b.v.sp.thrust_norm == pytest.approx(0.45)


def test_a_nan_rate_setpoint_axis_holds_the_current_rate() -> None:
    """MulticopterRateControl::Run: a non-finite axis of vehicle_rates_setpoint is replaced
    by the current angular velocity, so the rate loop does not brake it (the shim braked it
    to 0)."""
    told = load_vehicle("quadro_xl")
    params = load_rate_control_params()
    held, braked = RateController(params, told), RateController(params, told)
    gyro = np.array([0.0, 0.0, 1.0])
    for _ in range(40):
        held.update(np.array([0.0, 0.0, math.nan]), 0.5, gyro, DT, landed=False)
        braked.update(np.zeros(3), 0.5, gyro, DT, landed=False)
    assert held.status is not None and braked.status is not None
    assert abs(held.status.torque_sp_norm_frd[2]) < 1e-6
    assert braked.status.torque_sp_norm_frd[2] < -0.01


# --- 2. yaw torque low-pass (MulticopterRateControl, MC_YAW_TQ_CUTOFF, PX4 >= 1.16) ------


def test_yaw_torque_is_low_passed_at_mc_yaw_tq_cutoff_from_px4_1_16() -> None:
    told = load_vehicle("quadro_xl")
    params = load_rate_control_params()
    assert params.rate.yaw_torque_cutoff_hz == 2.0  # PX4's default
    rc = RateController(params, told)
    tau_s = 1.0 / (2.0 * math.pi * 2.0)
    p_yaw = params.rate.yaw.k * params.rate.yaw.p
    step = np.array([0.0, 0.0, 1.0])
    rc.update(step, 0.5, np.zeros(3), DT, landed=True)
    assert rc.status is not None
    first = float(rc.status.torque_sp_norm_frd[2])
    assert first == pytest.approx(p_yaw * DT / (DT + tau_s), rel=0.05)
    for _ in range(round(tau_s / DT) - 1):  # one time constant: 63 % of the step
        rc.update(step, 0.5, np.zeros(3), DT, landed=True)
    assert float(rc.status.torque_sp_norm_frd[2]) == pytest.approx(0.632 * p_yaw, rel=0.05)
    # PX4 1.15 (and 1.13) have no such filter and no such parameter
    p15, _, rc15 = make_inner_loop("rate_control", told, "1.15")
    assert p15.rate.yaw_torque_cutoff_hz == 0.0
    rc15.update(step, 0.5, np.zeros(3), DT, landed=True)
    p15_yaw = p15.rate.yaw.k * p15.rate.yaw.p  # the vehicle's [px4] gains
    assert float(rc15.status.torque_sp_norm_frd[2]) == pytest.approx(p15_yaw, rel=0.01)
    p18, _, _ = make_inner_loop("rate_control", told, "1.18")
    assert p18.rate.yaw_torque_cutoff_hz == 2.0
    assert "MC_YAW_TQ_CUTOFF" not in Bench("1.15").v.params
    assert Bench().v.params.get("MC_YAW_TQ_CUTOFF") == 2.0  # the shim's default PX4 is 1.18


# --- 3. the rate integrator at maybe landed (MulticopterRateControl::Run) ----------------


def test_rate_integrator_is_frozen_while_maybe_landed() -> None:
    b = Bench()
    _armed_in_offboard(b)
    b.v.handle(_attitude_target(128, body_roll_rate=1.0, thrust=0.5), b.now)
    ld = b.v.land_detector
    ld._landed.force(False)  # maybe landed, not yet landed (the detector's middle stage)
    ld._maybe.force(True)
    assert ld.maybe_landed and not ld.landed
    R, q, omega = b.v.attitude()
    z = np.zeros(3)
    for _ in range(40):
        b.v.control.rotor_speeds(b.now, DT, R, q, omega, z, z, z)
    assert np.all(b.v.control.rate_ctrl.integrator_frd == 0.0)
    ld._maybe.force(False)  # in the air: it integrates
    b.v.control.rotor_speeds(b.now, DT, R, q, omega, z, z, z)
    assert b.v.control.rate_ctrl.integrator_frd[0] > 0.0


# --- 5. land detector: the hover-thrust estimate (MulticopterLandDetector, LNDMC_*) ------


def test_hover_thrust_estimate_converges_and_the_land_detector_uses_60_percent_of_it() -> None:
    """mc_hover_thrust_estimator learns the hover thrust in the air (here 0.55, where
    MPC_THR_HOVER says 0.45) and is valid 2 s after it converged; the land detector then
    takes ground contact below 60 % of [MPC_THR_MIN, estimate] (30 % without one)."""
    from sim.autopilot.modes import HoverThrustEstimator, LandDetector

    hte = HoverThrustEstimator(0.45)
    t, v0 = 0.0, (0.0, 0.0, 0.0)
    kw: dict[str, Any] = {"armed": True, "landed": False, "v_ned_m_s": v0}
    while t < 1.0:  # on the ground: not in the air yet, nothing learnt
        hte.update(
            t, height_m=0.0, a_up_m_s2=0.0, thrust_up_norm=0.55, hover_thrust_param=0.45, **kw
        )
        t += 0.01
    assert not hte.valid and hte.hover_thrust == pytest.approx(0.45)
    valid_at = None
    while t < 8.0:  # hovering at 2 m with 0.55: no vertical acceleration
        hte.update(
            t, height_m=2.0, a_up_m_s2=0.0, thrust_up_norm=0.55, hover_thrust_param=0.45, **kw
        )
        if hte.valid and valid_at is None:
            valid_at = t
        t += 0.01
    assert hte.valid and hte.hover_thrust == pytest.approx(0.55, abs=0.01)
    assert valid_at is not None and valid_at > 3.0  # converged, then the 2 s hysteresis

    def contact(with_estimate: bool) -> bool:
        ld = LandDetector()
        ld.reset(False)
        for k in range(200):
            ld.update(k * DT, v0, v0, 0.3, 0.45, min_thrust_norm=0.12,
                      hover_estimate=hte if with_estimate else None)  # fmt: skip
        return ld.ground_contact

    # 0.3 is below 0.12 + 0.6 (0.55 - 0.12) = 0.378, above 0.12 + 0.3 (0.45 - 0.12) = 0.219
    assert contact(True) and not contact(False)
    # disarmed, it starts over from MPC_THR_HOVER
    hte.update(t, armed=False, landed=True, height_m=0.0, a_up_m_s2=0.0, thrust_up_norm=0.0,
               v_ned_m_s=v0, hover_thrust_param=0.45)  # fmt: skip
    assert not hte.valid and hte.hover_thrust == pytest.approx(0.45)


# --- 4. EKF2 (src/modules/ekf2) and the vision it gets (mavlink_receiver.cpp) ------------


def test_ekf2_ev_delay_takes_effect_only_after_a_reboot() -> None:
    """ekf2_params.c / module.yaml: EKF2_EV_DELAY is ``reboot_required``."""
    b = Bench(EKF2_EV_DELAY=20.0)
    b.run(0.05)
    assert b.v.estimator.params.ev_delay_s == pytest.approx(0.020)
    b.v.params.set("EKF2_EV_DELAY", 60.0)  # PARAM_SET: stored, not yet used
    assert b.v.params.get("EKF2_EV_DELAY") == 60.0
    assert b.v.estimator.params.ev_delay_s == pytest.approx(0.020)
    b.v.params.set("EKF2_EVP_NOISE", 0.2)  # another EKF2 parameter does not bring it in
    assert b.v.estimator.params.ev_delay_s == pytest.approx(0.020)
    b.v.reboot(b.now, 0.1)
    b.run(0.2)
    assert not b.v.booting
    assert b.v.estimator.params.ev_delay_s == pytest.approx(0.060)


def _heading_error_deg(b: Bench) -> float:
    from companion.frames import quat_to_matrix

    R_true, _ = b.v.true_attitude()
    q_est = b.v.attitude_estimate.q_ned_frd
    assert q_est is not None
    R_est = quat_to_matrix(q_est)
    yaw = [math.atan2(float(R[1, 0]), float(R[0, 0])) for R in (R_true, R_est)]
    return math.degrees(math.remainder(yaw[1] - yaw[0], 2.0 * math.pi))


def test_vision_yaw_is_fused_only_with_ev_ctrl_bit_3_else_the_heading_is_the_magnetometers() -> (
    None
):
    from sim.autopilot.ekf import MAG_HEADING_BIAS_RAD

    with_yaw = Bench(EKF2_EV_CTRL=15)
    with_yaw.run(3.0)
    assert abs(_heading_error_deg(with_yaw)) < 0.5
    without = Bench(EKF2_EV_CTRL=3)  # positions only: EKF2 takes the magnetometer's heading
    without.run(3.0)
    assert _heading_error_deg(without) == pytest.approx(math.degrees(MAG_HEADING_BIAS_RAD), abs=0.7)


def test_vision_fusion_starts_only_on_samples_within_ev_max_interval() -> None:
    """ev_control.cpp: starting (and restarting) needs a sample less than EV_MAX_INTERVAL
    (200 ms, common.h) after the previous one: vision at 4 Hz never starts EKF2's fusion."""
    from sim.autopilot import ekf

    slow = ekf.VisionEstimator(ekf.EstimatorParams())
    assert not any(slow.on_vision(0.25 * k, np.zeros(3)) for k in range(12))
    assert slow.not_started == 12 and not slow.fusing(3.0)
    fast = ekf.VisionEstimator(ekf.EstimatorParams())
    assert not fast.on_vision(0.0, np.zeros(3))  # a lone sample cannot start it
    assert fast.on_vision(0.1, np.zeros(3)) and fast.fusing(0.1)


def _odometry(frame: int, x: float, y: float, z: float, t_us: int, estimator: int = 2) -> _Msg:
    return _Msg(
        "ODOMETRY",
        frame_id=frame,
        child_frame_id=12,
        estimator_type=estimator,
        time_usec=t_us,
        x=x,
        y=y,
        z=z,
        q=[1.0, 0.0, 0.0, 0.0],
        pose_covariance=[math.nan] * 21,
        reset_counter=0,
    )


@pytest.mark.parametrize(
    ("frame", "expected_ned"),
    [(1, (1.0, 2.0, 3.0)), (4, (2.0, 1.0, -3.0)), (21, (1.0, -2.0, -3.0))],
)
def test_odometry_in_local_enu_and_flu_is_converted_as_px4_1_14_does(
    frame: int, expected_ned: tuple[float, float, float]
) -> None:
    """v1.14+ handle_message_odometry: LOCAL_ENU (4) -> NED (y, x, -z), LOCAL_FLU (21) ->
    FRD (x, -y, -z); the v1.13-era receiver refused both."""
    b = Bench()
    b.vision = False
    b.run(0.01)
    for k in range(3):
        b.v.handle(_odometry(frame, 1.0, 2.0, 3.0, 1000 * k), b.now)
        b.run(0.01)
    assert b.v.estimate.fusing_vision
    np.testing.assert_allclose(b.v.estimate.p_ned_m, expected_ned, atol=0.05)
    assert b.v.estimator.rejected == 1  # the first sample only (it cannot start fusion)


def test_px4_1_13_refuses_odometry_in_local_enu() -> None:
    from companion.config import load_vehicle as _lv
    from sim.autopilot.settings import AutopilotConfig
    from sim.autopilot.vehicle import PX4Vehicle
    from sim.harness import px4_as_applied
    from sim.ideal import IdealModel
    from sim.vehicle import TrueVehicle
    from tests.unit.test_px4_commander import _Link

    told = _lv("quadro_xl")
    cfg = AutopilotConfig(local_port=0, px4_version="1.13", params=px4_as_applied())
    link = _Link()
    v = PX4Vehicle(cfg, IdealModel(TrueVehicle.paper(told)), told, link.link)
    for k in range(3):
        v.handle(_odometry(4, 1.0, 2.0, 3.0, 1000 * k), v.boot_s + 0.01 * k)
    assert v.estimator.rejected == 3 and v.estimator.accepted == 0
    assert any("ODOMETRY frame 4 not supported" in t for t in v.statustexts)


def test_set_gps_global_origin_is_answered_before_ekf2_applies_it() -> None:
    """handle_message_set_gps_global_origin publishes the command for EKF2, then answers at
    once with the origin EKF2 has: the old one; the new one follows when EKF2 took it."""
    from tests.unit.test_px4_commander import ORIGIN

    b = Bench()
    b.run(0.1)
    b.origin()
    b.run(0.05)
    assert len(b.sent("GPS_GLOBAL_ORIGIN")) == 1
    new = {**ORIGIN, "latitude": ORIGIN["latitude"] + 1000}
    b.v.handle(_Msg("SET_GPS_GLOBAL_ORIGIN", **new), b.now)
    answer = b.sent("GPS_GLOBAL_ORIGIN")[-1]
    assert answer.latitude == ORIGIN["latitude"]  # the origin before this one
    assert b.v.ekf_origin is not None and b.v.ekf_origin[0] == pytest.approx(
        ORIGIN["latitude"] * 1e-7
    )
    b.run(0.02)
    assert b.sent("GPS_GLOBAL_ORIGIN")[-1].latitude == new["latitude"]
    assert b.v.ekf_origin[0] == pytest.approx(new["latitude"] * 1e-7)


def test_companion_px4_apply_says_ekf2_ev_delay_needs_a_reboot() -> None:
    from companion.io.px4_setup import needs_reboot

    assert needs_reboot("EKF2_EV_DELAY") and needs_reboot("EKF2_HGT_REF")
    assert not needs_reboot("COM_OF_LOSS_T")


# --- 6. PX4 1.13's SET_ACTUATOR_CONTROL_TARGET (v1.13-era mavlink_receiver.cpp, Commander) --


class _Bench13(Bench):
    """:class:`Bench` with the shim as PX4 1.13 (``nonpx4``: the non-PX4 test mode)."""

    def __init__(self, *, nonpx4: bool = False) -> None:
        from sim.autopilot.settings import AutopilotConfig
        from sim.autopilot.vehicle import PX4Vehicle
        from sim.harness import px4_as_applied
        from sim.ideal import IdealModel
        from sim.vehicle import TrueVehicle
        from tests.unit.test_px4_commander import _Link

        told = load_vehicle("quadro_xl")
        self.link = _Link()
        cfg = AutopilotConfig(
            local_port=0,
            px4_version="1.13",
            nonpx4_actuator_offboard=nonpx4,
            params={**px4_as_applied(), "COM_OBL_RC_ACT": 4},
        )
        physics = IdealModel(TrueVehicle.paper(told), physics_dt_s=0.0025)
        self.v = PX4Vehicle(cfg, physics, told, self.link.link)
        self.t = 0.0
        self.vision = True

    def actuators(self, thrust: float = 0.3) -> None:
        self.v.handle(
            _Msg(
                "SET_ACTUATOR_CONTROL_TARGET",
                group_mlx=0,
                controls=[0.0, 0.0, 0.0, thrust] + [0.0] * 4,
            ),
            self.now,
        )


def test_px4_1_13_actuator_control_gives_no_offboard_signal_so_offboard_never_engages() -> None:
    """The v1.13-era receiver publishes offboard_control_mode with no flag for
    SET_ACTUATOR_CONTROL_TARGET and Commander::offboard_control_update needs one: arming in
    Offboard on it is refused, and switching to it in Offboard loses the signal after
    COM_OF_LOSS_T (the failsafe lands)."""
    from sim.autopilot.mode_requirements import Req

    b = _Bench13()
    b.run(0.1)
    for _ in range(5):
        b.actuators()
        b.run(0.02)
    assert b.v.offboard.last_setpoint_s() is None
    assert Req.OFFBOARD_SIGNAL not in b.v.available(b.now)
    assert b.command(SET_MODE, 1.0, 6.0, 0.0) == 0  # disarmed: any mode is the intention
    assert b.command(ARM, 1.0) == 1  # ... and arming in it is refused: no offboard signal
    # entered on rate setpoints, then actuator controls only: they fly, but the signal goes
    b2 = _Bench13()
    _armed_in_offboard(b2)
    b2.actuators(0.2)
    assert b2.v.sp is not None and b2.v.sp.kind == "actuators"  # published in Offboard
    b2.run(0.5, every=lambda bench: bench.actuators(0.2))
    assert b2.v.mode is F.OFFBOARD
    b2.run(0.7, every=lambda bench: bench.actuators(0.2))
    assert b2.v.mode is not F.OFFBOARD  # COM_OF_LOSS_T (1 s) after the last rate setpoint


def test_the_nonpx4_test_mode_counts_actuator_control_as_the_offboard_signal() -> None:
    b = _Bench13(nonpx4=True)
    b.run(0.1)
    b.actuators(0.1)
    assert b.command(SET_MODE, 1.0, 6.0, 0.0) == 0
    assert b.command(ARM, 1.0) == 0
    b.run(1.5, every=lambda bench: bench.actuators(0.1))
    assert b.v.mode is F.OFFBOARD and b.v.armed
