"""PX4-like inner loop (sim/autopilot): mixer, ESC map, rate PID, attitude P controller."""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.config import GRAVITY_M_S2, ThrustCurve, VehicleParams
from companion.frames import (
    R_from_euler_zyx,
    R_ned_frd_from_R_enu_flu,
    exp_so3,
    flu_to_frd,
    matrix_to_quat,
    quat_multiply,
)
from companion.section import ConfigError
from companion.types import VehicleState
from sim.autopilot.mixer import EscMap, Mixer, effectiveness_matrix
from sim.autopilot.rate_control import (
    AttitudeController,
    InnerLoopParams,
    LowPassFilter2p,
    RateController,
    apply_px4_param,
    load_rate_control_params,
    px4_param_specs,
    quat_from_two_vectors,
)
from sim.ideal import IdealModel
from sim.vehicle import TrueVehicle

pytestmark = pytest.mark.unit

DT = 0.0025


@pytest.fixture(scope="module")
def params() -> InnerLoopParams:
    return load_rate_control_params()


def total_thrust_N(vehicle: VehicleParams, omega: np.ndarray) -> float:
    return float(vehicle.c_T_N_s2 * np.sum(np.asarray(omega) ** 2))


# --- mixer and ESC map ---------------------------------------------------------------------


def test_normalised_thrust_maps_to_newtons_as_the_thrust_curve(vehicle: VehicleParams) -> None:
    for k in (0.0, 0.3, 0.7):
        v = replace(
            vehicle, thrust_curve=ThrustCurve(vehicle.thrust_curve.max_thrust_N, quadratic_factor=k)
        )
        mixer, esc = Mixer(v), EscMap(v)
        for t in np.linspace(0.05, 1.0, 20):
            r = mixer.mix(np.zeros(3), t)
            assert r.motor_norm == pytest.approx(np.full(4, t))
            thrust = total_thrust_N(v, esc.rotor_speed_rad_s(r.motor_norm))
            assert thrust == pytest.approx(v.thrust_curve.newtons_from_normalised(t), rel=1e-12)
        assert esc.motor_norm_from_thrust_N(esc.f_max_N * esc.thrust_fraction(0.37)) == (
            pytest.approx(0.37)
        )


def test_esc_idles_when_armed_and_stops_when_disarmed(vehicle: VehicleParams) -> None:
    esc = EscMap(vehicle)
    assert esc.rotor_speed_rad_s(np.zeros(4)) == pytest.approx(
        np.full(4, vehicle.rotor_speed_min_rad_s)
    )
    assert esc.rotor_speed_rad_s(np.ones(4)) == pytest.approx(
        np.full(4, vehicle.rotor_speed_max_rad_s)
    )
    assert np.all(esc.rotor_speed_rad_s(np.full(4, 0.5), armed=False) == 0.0)


def test_mixer_torque_signs_follow_eq_3(vehicle: VehicleParams) -> None:
    """FRD roll + (right side down) speeds up motor 4 (left); pitch + (nose up) motor 1
    (front); yaw + (clockwise seen from above) the counter-clockwise motors 3, 4."""
    mixer = Mixer(vehicle)
    base = 0.5
    roll = mixer.mix(np.array([0.2, 0.0, 0.0]), base).motor_norm - base
    pitch = mixer.mix(np.array([0.0, 0.2, 0.0]), base).motor_norm - base
    yaw = mixer.mix(np.array([0.0, 0.0, 0.2]), base).motor_norm - base
    assert roll[3] > 0 > roll[2] and roll[:2] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert pitch[0] > 0 > pitch[1] and pitch[2:] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert yaw[2] > 0 and yaw[3] > 0 and yaw[0] < 0 and yaw[1] < 0
    # physical torque per unit (PX4 normalisation): roll 2 d f_max / sqrt(2), yaw 4 c_Q/c_T f_max
    f_max = vehicle.c_T_N_s2 * vehicle.rotor_speed_max_rad_s**2
    kappa = vehicle.c_Q_N_m_s2 / vehicle.c_T_N_s2
    assert mixer.torque_per_unit_frd_N_m == pytest.approx(
        [2 * vehicle.arm_length_m * f_max / math.sqrt(2)] * 2 + [4 * kappa * f_max]
    )
    # the effectiveness of the mix is the identity (an exact allocation inside the limits)
    assert mixer.effectiveness_norm @ mixer.mix_norm == pytest.approx(np.eye(4), abs=1e-12)
    B = effectiveness_matrix(vehicle)
    assert B[3] == pytest.approx(np.full(4, -f_max))


def test_mixer_torque_gives_the_body_torque_in_newton_metres(vehicle: VehicleParams) -> None:
    """Through the ESC map, normalised roll u makes tau_x = u * torque_per_unit (FLU = FRD x)."""
    mixer, esc = Mixer(vehicle), EscMap(vehicle)
    r = mixer.mix(np.array([0.1, -0.05, 0.02]), 0.5)
    w2 = esc.rotor_speed_rad_s(r.motor_norm) ** 2
    f = vehicle.c_T_N_s2 * w2
    d = vehicle.arm_length_m
    tau_flu = np.array(
        [d * (f[3] - f[2]), d * (f[1] - f[0]), vehicle.c_Q_N_m_s2 * (w2 @ [1, 1, -1, -1])]
    )
    assert flu_to_frd(tau_flu) == pytest.approx(
        np.array([0.1, -0.05, 0.02]) * mixer.torque_per_unit_frd_N_m, rel=1e-9
    )


def test_saturation_keeps_thrust_and_roll_pitch_before_yaw(vehicle: VehicleParams) -> None:
    mixer = Mixer(vehicle)
    # moderate roll and pitch, more yaw than the motors can give: yaw is cut to what is
    # left, roll, pitch and thrust are kept
    r = mixer.mix(np.array([0.3, -0.2, 0.4]), 0.4)
    assert r.torque_allocated_norm_frd[:2] == pytest.approx([0.3, -0.2], abs=1e-12)
    assert r.thrust_allocated_norm == pytest.approx(0.4, abs=1e-12)
    assert 0.0 < r.torque_allocated_norm_frd[2] < 0.4 and r.saturation_positive[2]
    # far too much yaw: PX4 clips the outputs at the end, roll and pitch lose a little,
    # yaw loses most
    r = mixer.mix(np.array([0.3, -0.2, 1.0]), 0.5)
    lost = 1.0 - r.torque_allocated_norm_frd / np.array([0.3, -0.2, 1.0])
    assert np.all(lost[:2] < 0.15) and lost[2] > 0.5
    assert r.saturation_positive[2]
    assert np.all((r.motor_norm >= 0.0) & (r.motor_norm <= 1.0))
    # near full thrust, roll is kept by lowering thrust (never raising it), yaw gives way
    r = mixer.mix(np.array([0.5, 0.0, -0.5]), 0.95)
    assert r.torque_allocated_norm_frd[0] == pytest.approx(0.5, abs=1e-9)
    assert r.thrust_allocated_norm < 0.95
    assert abs(r.torque_allocated_norm_frd[2]) < 0.5 and r.saturation_negative[2]
    # at low thrust the mixer does not add thrust to make room (airmode off)
    r = mixer.mix(np.array([0.5, 0.0, 0.0]), 0.1)
    assert r.thrust_allocated_norm <= 0.1 + 1e-12
    assert r.saturation_positive[0]
    # inside the limits nothing is flagged
    r = mixer.mix(np.array([0.05, 0.05, 0.05]), 0.5)
    assert r.saturation_positive == r.saturation_negative == (False, False, False)


def test_mixer_rejects_non_finite_input(vehicle: VehicleParams) -> None:
    with pytest.raises(ValueError, match="non-finite"):
        Mixer(vehicle).mix(np.array([0.0, math.nan, 0.0]), 0.5)
    with pytest.raises(ValueError, match="non-finite"):
        Mixer(vehicle).mix(np.zeros(3), math.inf)


# --- rate controller ------------------------------------------------------------------------


def test_rate_pid_is_p_plus_ff_with_d_on_measurement(
    params: InnerLoopParams, vehicle: VehicleParams
) -> None:
    p = apply_px4_param(params, "MC_ROLLRATE_FF", 0.05)
    rc = RateController(p, vehicle)
    g = p.rate.roll
    rc.update(np.zeros(3), 0.5, np.zeros(3), DT, landed=True)
    # a setpoint step: no derivative kick (D acts on the measured rate only)
    rc.update(np.array([1.0, 0.0, 0.0]), 0.5, np.zeros(3), DT, landed=True)
    st = rc.status
    assert st is not None
    assert st.torque_sp_norm_frd[0] == pytest.approx(g.k * g.p * 1.0 + g.ff * 1.0)
    # a measured rate jump: P acts on the filtered rate, the D term opposes the filtered
    # angular acceleration
    rc.update(np.zeros(3), 0.5, np.array([0.0, 0.2, 0.0]), DT, landed=True)
    st = rc.status
    assert st is not None
    gp = p.rate.pitch
    w_f = float(rc.omega_filtered_frd_rad_s[1])
    assert 0.0 < w_f < 0.2  # IMU_GYRO_CUTOFF's low-pass delays the jump
    assert st.angular_accel_frd_rad_s2[1] > 0.0
    assert st.torque_sp_norm_frd[1] == pytest.approx(
        -gp.k * gp.p * w_f - gp.k * gp.d * st.angular_accel_frd_rad_s2[1]
    )


def test_gyro_pipeline_is_px4s_low_pass_then_first_order_d_filter(
    params: InnerLoopParams,
) -> None:
    """PX4 VehicleAngularVelocity: LowPassFilter2p at IMU_GYRO_CUTOFF on the rate, the
    backward difference of the *filtered* rate through AlphaFilter at IMU_DGYRO_CUTOFF."""
    from sim.autopilot.rate_control import AlphaFilter, AngularVelocityFilter

    assert params.rate.gyro_cutoff_hz == 40.0 and params.rate.dgyro_cutoff_hz == 20.0
    f = AngularVelocityFilter(params.rate, 400.0)
    lpf = LowPassFilter2p(400.0, 40.0)
    d = AlphaFilter(400.0, 20.0)
    rng = np.random.default_rng(3)
    f.update([0.0, 0.0, 0.0], DT)
    lpf.reset(0.0)
    prev = 0.0
    for _ in range(200):
        x = float(rng.normal())
        w, alpha = f.update([x, 0.0, 0.0], DT)
        y = lpf.apply(x)
        assert w[0] == pytest.approx(y, abs=1e-12)
        assert alpha[0] == pytest.approx(d.apply((y - prev) / DT), abs=1e-9)
        prev = y
    # alpha of a first-order filter: dt / (dt + 1 / (2 pi fc))
    assert d.alpha == pytest.approx(DT / (DT + 1.0 / (2.0 * math.pi * 20.0)))
    # white noise through the 40 Hz low-pass at 400 Hz keeps about sqrt(2 * 40 / 400 * 1.1)
    xs = rng.normal(size=40000)
    lpf2 = LowPassFilter2p(400.0, 40.0)
    ys = np.array([lpf2.apply(float(x)) for x in xs])
    assert 0.4 < float(np.std(ys[100:])) < 0.55


def test_integrator_frozen_when_landed_and_clamped(
    params: InnerLoopParams, vehicle: VehicleParams
) -> None:
    rc = RateController(params, vehicle)
    for _ in range(100):
        rc.update(np.array([0.2, 0.0, 0.0]), 0.5, np.zeros(3), DT, landed=True)
    assert np.all(rc.integrator_frd == 0.0)
    rc.update(np.array([0.2, 0.0, 0.0]), 0.5, np.zeros(3), DT, landed=False)
    g = params.rate.roll
    i_factor = 1.0 - (0.2 / math.radians(400.0)) ** 2  # PX4's large-error I reduction
    assert rc.integrator_frd[0] == pytest.approx(g.k * g.i * i_factor * 0.2 * DT)
    for _ in range(20000):
        rc.update(np.array([0.2, 0.0, 0.0]), 0.5, np.zeros(3), DT, landed=False)
    assert rc.integrator_frd[0] == pytest.approx(g.int_lim)
    rc.reset()
    assert np.all(rc.integrator_frd == 0.0)


def test_integrator_does_not_wind_up_into_saturation(
    params: InnerLoopParams, vehicle: VehicleParams
) -> None:
    rc = RateController(params, vehicle)
    # yaw demand the mixer cannot meet: the yaw integrator stops growing once flagged
    for _ in range(400):
        rc.update(np.array([0.0, 0.0, 3.0]), 0.9, np.zeros(3), DT, landed=False)
    st = rc.status
    assert st is not None and st.mix.saturation_positive[2]
    i_sat = rc.integrator_frd[2]
    assert 0.0 < i_sat < params.rate.yaw.int_lim
    for _ in range(400):
        rc.update(np.array([0.0, 0.0, 3.0]), 0.9, np.zeros(3), DT, landed=False)
    assert rc.integrator_frd[2] == pytest.approx(i_sat)
    # it may still unwind (error of the other sign)
    rc.update(np.array([0.0, 0.0, -3.0]), 0.9, np.zeros(3), DT, landed=False)
    assert rc.integrator_frd[2] < i_sat


def test_rate_controller_rejects_bad_input(params: InnerLoopParams, vehicle: VehicleParams) -> None:
    rc = RateController(params, vehicle)
    # a NaN setpoint axis is PX4's "hold the current rate"; an infinite one is bad input
    with pytest.raises(ValueError):
        rc.update(np.array([math.inf, 0.0, 0.0]), 0.5, np.zeros(3), DT, landed=False)
    with pytest.raises(ValueError):
        rc.update(np.zeros(3), 0.5, np.array([0.0, math.nan, 0.0]), DT, landed=False)
    with pytest.raises(ValueError):
        rc.update(np.zeros(3), 0.5, np.zeros(3), 0.0, landed=False)
    with pytest.raises(ValueError):
        rc.update(np.zeros(2), 0.5, np.zeros(3), DT, landed=False)
    assert np.all(rc.stopped_command().omega_rad_s == 0.0)


def test_hover_thrust_command_holds_the_vehicle(
    params: InnerLoopParams, vehicle: VehicleParams
) -> None:
    """The normalised hover thrust from the companion's thrust model holds the told mass."""
    rc = RateController(params, vehicle)
    t = vehicle.thrust_curve.normalised_from_newtons(vehicle.weight_N)
    cmd = rc.update(np.zeros(3), t, np.zeros(3), DT, landed=False)
    assert total_thrust_N(vehicle, cmd.omega_rad_s) == pytest.approx(vehicle.weight_N, rel=1e-12)


def test_closed_loop_holds_a_rate_and_tracks_a_step(
    params: InnerLoopParams, vehicle: VehicleParams
) -> None:
    """On the ideal rigid body with 50 ms motors, with the airframe's autotuned gains
    (the vehicle file's [px4] table): 0.5 rad/s pitch held to 1.5 % once the PI tail has
    decayed, then a step to -0.5 rad/s tracked (90 % of the change within 0.12 s); roll and
    yaw stay near zero."""
    params = load_rate_control_params(vehicle=vehicle)
    assert params.rate.pitch.p == vehicle.px4_param("MC_PITCHRATE_P", math.nan)
    true = TrueVehicle.paper(vehicle).with_changes(cg_offset_flu_m=np.zeros(3))
    start = VehicleState(0.0, np.array([0.0, 0.0, 50.0]), np.zeros(3), np.eye(3), np.zeros(3))
    model = IdealModel(true, start, physics_dt_s=DT)
    w_h = math.sqrt(true.mass_kg * GRAVITY_M_S2 / (4 * vehicle.c_T_N_s2))
    model.reset(start, np.full(4, w_h))
    rc = RateController(params, vehicle)
    t_h = vehicle.thrust_curve.normalised_from_newtons(true.mass_kg * GRAVITY_M_S2)
    log = []
    t_step = 1.0
    for k in range(round((t_step + 0.4) / DT)):
        sp = np.array([0.0, 0.5 if k * DT < t_step else -0.5, 0.0])
        omega = flu_to_frd(model.state.omega_flu_rad_s)
        model.step(rc.update(sp, t_h, omega, DT, landed=False), DT)
        log.append(flu_to_frd(model.state.omega_flu_rad_s))
    r = np.array(log)
    t = (np.arange(len(r)) + 1) * DT
    hold = (t > t_step - 0.2) & (t < t_step)
    assert np.all(np.abs(r[hold, 1] - 0.5) < 0.015)
    after = t >= t_step
    t90 = t[after][np.argmax(r[after, 1] <= 0.5 - 0.9 * 1.0)] - t_step
    assert t90 < 0.12
    assert np.all(np.abs(r[:, [0, 2]]) < 0.02)


# --- attitude controller --------------------------------------------------------------------


def _q_ned_frd(roll: float, pitch: float, yaw: float) -> np.ndarray:
    return matrix_to_quat(R_from_euler_zyx(roll, pitch, yaw))


def test_attitude_controller_is_proportional_and_limited(params: InnerLoopParams) -> None:
    ac = AttitudeController(params)
    q = _q_ned_frd(0.0, 0.0, 0.3)
    assert ac.update(q, q) == pytest.approx(np.zeros(3), abs=1e-12)
    assert ac.update(-q, q) == pytest.approx(np.zeros(3), abs=1e-12)  # q and -q alike
    # a small roll error: rate = MC_ROLL_P * 2 sin(err / 2) about body x
    err = 0.05
    w = ac.update(_q_ned_frd(err, 0.0, 0.3), q)
    assert w[0] == pytest.approx(params.attitude.roll_p * 2 * math.sin(err / 2), rel=1e-9)
    assert abs(w[1]) < 1e-12 and abs(w[2]) < 1e-12
    # pitch the other way
    w = ac.update(_q_ned_frd(0.0, -err, 0.3), q)
    assert w[1] == pytest.approx(-params.attitude.pitch_p * 2 * math.sin(err / 2), rel=1e-9)
    # a pure yaw error: yaw weight and gain compensation give MC_YAW_P * 2 sin(w e / 2) / w
    yw = params.attitude.yaw_weight
    w = ac.update(_q_ned_frd(0.0, 0.0, 0.3 + err), q)
    assert w[2] == pytest.approx(params.attitude.yaw_p / yw * 2 * math.sin(yw * err / 2), rel=1e-9)
    # large errors saturate at MC_*RATE_MAX
    w = ac.update(_q_ned_frd(1.5, 0.0, 0.3), q)
    assert w[0] == pytest.approx(params.attitude.rate_max_frd_rad_s[0])


def test_attitude_controller_prioritises_tilt_over_yaw(params: InnerLoopParams) -> None:
    ac = AttitudeController(params)
    q = _q_ned_frd(0.0, 0.0, 0.0)
    R_tilt = R_from_euler_zyx(0.1, 0.0, 0.0)
    w_tilt = ac.update(matrix_to_quat(R_tilt), q)
    # the same thrust axis, yawed 0.8 rad about it
    R_both = exp_so3(R_tilt[:, 2] * 0.8) @ R_tilt
    w_both = ac.update(matrix_to_quat(R_both), q)
    # the tilt correction is (nearly) unchanged by the yaw error; yaw gets a weighted share
    assert w_both[0] == pytest.approx(w_tilt[0], rel=0.03)
    assert 0.0 < w_both[2] < params.attitude.yaw_p * 0.8


def test_attitude_from_the_companion_frames(params: InnerLoopParams) -> None:
    """A setpoint built in ENU/FLU and converted at the boundary rolls the right way."""
    ac = AttitudeController(params)
    R_enu_flu = R_from_euler_zyx(0.0, 0.0, 0.0)
    R_sp = R_from_euler_zyx(0.1, 0.0, 0.0)  # roll right-wing-up in FLU = about +x
    q = matrix_to_quat(R_ned_frd_from_R_enu_flu(R_enu_flu))
    q_sp = matrix_to_quat(R_ned_frd_from_R_enu_flu(R_sp))
    w = ac.update(q_sp, q)
    assert w[0] > 0.0  # +x in FLU is +x in FRD


def test_quaternion_between_vectors() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        a, b = rng.normal(size=3), rng.normal(size=3)
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        q = quat_from_two_vectors(a, b)
        rotated = quat_multiply(quat_multiply(q, np.array([0.0, *a])), q * [1, -1, -1, -1])[1:]
        assert rotated == pytest.approx(b, abs=1e-9)
    q = quat_from_two_vectors(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]))
    assert abs(q[0]) < 1e-12 and np.linalg.norm(q) == pytest.approx(1.0)


def test_attitude_rejects_zero_quaternion(params: InnerLoopParams) -> None:
    with pytest.raises(ValueError):
        AttitudeController(params).update(np.zeros(4), np.array([1.0, 0, 0, 0]))


# --- parameters and filters -----------------------------------------------------------------


def test_params_load_and_px4_names_round_trip(params: InnerLoopParams, tmp_path: Path) -> None:
    assert params.loop_rate_hz >= 250.0
    specs = {name: value for name, value, lo, hi in px4_param_specs(params)}
    assert specs["MC_ROLLRATE_P"] == params.rate.roll.p
    assert specs["MC_YAWRATE_MAX"] == pytest.approx(200.0)
    p2 = apply_px4_param(params, "MC_PITCHRATE_D", 0.01)
    assert p2.rate.pitch.d == 0.01 and p2.rate.roll == params.rate.roll
    p3 = apply_px4_param(params, "MC_ROLLRATE_MAX", 100.0)
    assert p3.attitude.rate_max_frd_rad_s[0] == pytest.approx(math.radians(100.0))
    assert apply_px4_param(params, "NOT_A_PARAM", 1.0) == params
    for name, value, lo, hi in px4_param_specs(params):
        assert lo <= value <= hi, name
    text = Path(params.source).read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(re.sub(r"(?m)^p = \S+", "p = -1.0", text, count=1))
    with pytest.raises(ConfigError, match="out of range"):
        load_rate_control_params(bad)
    bad.write_text(text.replace("int_lim = 0.3", "int_lim = 0.3\nint_limit = 0.3", 1))
    with pytest.raises(ConfigError, match="unknown key"):
        load_rate_control_params(bad)


def test_low_pass_filter_2p() -> None:
    f = LowPassFilter2p(400.0, 30.0)
    f.reset(0.0)
    out = [f.apply(1.0) for _ in range(400)]
    assert out[-1] == pytest.approx(1.0, abs=1e-9)  # unit DC gain
    # -3 dB at the cutoff (Butterworth)
    t = np.arange(4000) / 400.0
    y = np.array([f.apply(v) for v in np.sin(2 * math.pi * 30.0 * t)])
    assert np.max(np.abs(y[2000:])) == pytest.approx(1 / math.sqrt(2), rel=0.03)
    assert not LowPassFilter2p(400.0, 0.0).enabled
