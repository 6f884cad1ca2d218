"""The JSBSim Quadro-XL model (sim/fdm.py): ground contact, hover, forces, motor lag,
rotor signs of docs/paper.md eq. (3), the closed inner loop, and agreement with the ideal model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import GRAVITY_M_S2, VehicleParams, load_vehicle
from companion.frames import (
    R_from_euler_zyx,
    flu_to_frd,
    frd_to_flu,
    log_so3,
    rotation_angle_between,
)
from companion.types import RotorCommand, VehicleState
from sim.autopilot.rate_control import RateController, load_rate_control_params
from sim.fdm import JsbsimModel, _dcm_from_euler_zyx
from sim.ideal import IdealModel
from sim.vehicle import TrueVehicle

pytestmark = pytest.mark.sim

DT = 0.0025


@pytest.fixture(scope="module")
def nominal() -> VehicleParams:
    return load_vehicle("quadro_xl")


@pytest.fixture(scope="module")
def paper_vehicle(nominal: VehicleParams) -> TrueVehicle:
    return TrueVehicle.paper(nominal)


@pytest.fixture(scope="module")
def centred(nominal: VehicleParams) -> TrueVehicle:
    """The paper's vehicle with its CG on the rotor centre (open-loop flights stay level)."""
    return TrueVehicle.paper(nominal).with_changes(cg_offset_flu_m=np.zeros(3))


def hover_speed(v: TrueVehicle, extra_mass_kg: float = 0.0) -> float:
    """sqrt(m g / (4 c_T)) for the true mass."""
    return math.sqrt((v.mass_kg + extra_mass_kg) * GRAVITY_M_S2 / (4.0 * v.nominal.c_T_N_s2))


def airborne(z_m: float = 3.0, t_s: float = 0.0) -> VehicleState:
    return VehicleState(t_s, np.array([0.0, 0.0, z_m]), np.zeros(3), np.eye(3), np.zeros(3))


def fly(model: JsbsimModel | IdealModel, omega: np.ndarray, seconds: float) -> VehicleState:
    cmd = RotorCommand(np.asarray(omega, dtype=float))
    s = model.state
    for _ in range(round(seconds / DT)):
        s = model.step(cmd, DT)
    return s


def test_rests_on_its_skids(paper_vehicle: TrueVehicle) -> None:
    m = JsbsimModel(paper_vehicle)
    s = fly(m, np.zeros(4), 1.0)
    assert m.on_ground and all(c.in_contact for c in m.contacts)
    assert np.linalg.norm(s.v_enu_m_s) < 1e-4
    assert abs(s.p_enu_m[2] - m.rest_height_m()) < 1e-3
    assert np.linalg.norm(s.p_enu_m[:2]) < 1e-3
    assert np.linalg.norm(s.a_enu_m_s2) < 1e-3
    imu = m.imu()
    # an accelerometer at rest reads +g up (the CG offset tilts it by a few mrad on the springs)
    assert imu.f_flu_m_s2[2] == pytest.approx(GRAVITY_M_S2, abs=2e-3)
    assert np.linalg.norm(imu.f_flu_m_s2[:2]) < 0.05
    # each contact carries a quarter of the weight within the CG offset's imbalance
    sink = [c.compression_m for c in m.contacts]
    assert np.mean(sink) == pytest.approx(
        m.mass_kg * GRAVITY_M_S2 / (4 * m.skids.spring_N_m), rel=0.02
    )


def test_skids_hold_by_friction_and_slide_beyond_it(centred: TrueVehicle) -> None:
    """Coulomb friction of the skids: static 0.8 holds a 6 N push (limit 12.5 N); a 20 N
    push slides the vehicle with dynamic friction 0.5."""
    for force, slides in ((6.0, False), (20.0, True)):
        m = JsbsimModel(centred)
        m.set_external_force_enu_N(np.array([force, 0.0, 0.0]))
        s = fly(m, np.zeros(4), 0.5)
        assert m.on_ground
        if slides:
            a = (force - m.skids.dynamic_friction * m.mass_kg * GRAVITY_M_S2) / m.mass_kg
            assert s.v_enu_m_s[0] == pytest.approx(a * 0.5, rel=0.02)
        else:
            assert abs(s.p_enu_m[0]) < 2e-3 and abs(s.v_enu_m_s[0]) < 1e-5


def test_takes_off_above_hover_speed_and_lands_back(centred: TrueVehicle) -> None:
    m = JsbsimModel(centred)
    z0 = m.state.p_enu_m[2]
    w_h = hover_speed(centred)
    s = fly(m, np.full(4, 0.95 * w_h), 0.5)
    # below hover speed it stays on the skids, which unload: (1 - 0.95^2) of the weight left
    sink0 = m.mass_kg * GRAVITY_M_S2 / (4 * m.skids.spring_N_m)
    assert m.on_ground
    assert s.p_enu_m[2] - z0 == pytest.approx(0.95**2 * sink0, rel=0.01)
    s = fly(m, np.full(4, 1.1 * w_h), 0.6)
    assert not m.on_ground and s.p_enu_m[2] > z0 + 0.25 and s.v_enu_m_s[2] > 1.0
    # descend: 0.95 w_h decelerates at 0.1 g, then lands at about 1 m/s
    for _ in range(round(6.0 / DT)):
        s = m.step(RotorCommand(np.full(4, 0.95 * w_h)), DT)
        if m.on_ground:
            break
    assert m.on_ground and s.v_enu_m_s[2] < -0.5
    s = fly(m, np.zeros(4), 1.0)  # motors off: it stays on its skids, no bounce
    assert m.on_ground and all(c.in_contact for c in m.contacts)
    assert np.linalg.norm(s.v_enu_m_s) < 1e-3
    assert abs(s.p_enu_m[2] - z0) < 2e-3
    assert rotation_angle_between(s.R_enu_flu, np.eye(3)) < 1e-3


def test_hover_rotor_speed_holds_the_true_mass(centred: TrueVehicle) -> None:
    m = JsbsimModel(centred, airborne())
    w_h = hover_speed(centred)
    m.reset(airborne(), np.full(4, w_h))
    s = fly(m, np.full(4, w_h), 1.0)
    assert abs(s.a_enu_m_s2[2]) < 1e-4
    assert abs(s.p_enu_m[2] - 3.0) < 1e-4 and abs(s.v_enu_m_s[2]) < 1e-4
    assert m.imu().f_flu_m_s2[2] == pytest.approx(GRAVITY_M_S2, rel=1e-5)
    # 1 % more speed is 2 % more thrust: a = 0.0201 g upward
    s = fly(m, np.full(4, 1.01 * w_h), 0.5)
    assert s.a_enu_m_s2[2] == pytest.approx((1.01**2 - 1.0) * GRAVITY_M_S2, rel=0.01)


def test_free_fall_reads_zero_specific_force(paper_vehicle: TrueVehicle) -> None:
    m = JsbsimModel(paper_vehicle, airborne(10.0))
    s = fly(m, np.zeros(4), 0.5)
    assert s.a_enu_m_s2 == pytest.approx([0.0, 0.0, -GRAVITY_M_S2], abs=1e-4)
    assert s.v_enu_m_s[2] == pytest.approx(-GRAVITY_M_S2 * 0.5, rel=1e-4)
    assert np.linalg.norm(m.imu().f_flu_m_s2) < 1e-4


def test_known_push_gives_expected_acceleration(centred: TrueVehicle) -> None:
    m = JsbsimModel(centred, airborne())
    w_h = hover_speed(centred)
    m.reset(airborne(), np.full(4, w_h))
    force = np.array([1.0, -0.5, 0.3])
    m.set_external_force_enu_N(force)
    s = fly(m, np.full(4, w_h), 0.5)
    assert s.a_enu_m_s2 == pytest.approx(force / centred.mass_kg, rel=1e-3, abs=1e-5)
    # at the CG: no torque, the attitude stays level
    assert np.linalg.norm(s.omega_flu_rad_s) < 1e-6
    assert m.imu().f_flu_m_s2[:2] == pytest.approx(force[:2] / centred.mass_kg, rel=1e-3)


def test_heavier_vehicle_needs_the_predicted_extra_thrust(centred: TrueVehicle) -> None:
    extra = 0.3
    m = JsbsimModel(centred, airborne())
    m.set_payload(extra, np.zeros(3))  # at the geometric centre = CG: no torque
    assert m.mass_kg == pytest.approx(centred.mass_kg + extra)
    w_light, w_heavy = hover_speed(centred), hover_speed(centred, extra)
    m.reset(airborne(), np.full(4, w_light))
    s = fly(m, np.full(4, w_light), 0.2)
    # the old hover speed now falls short by exactly the payload's weight
    assert s.a_enu_m_s2[2] == pytest.approx(-extra * GRAVITY_M_S2 / m.mass_kg, rel=1e-3)
    m.reset(airborne(), np.full(4, w_heavy))
    s = fly(m, np.full(4, w_heavy), 0.5)
    assert abs(s.a_enu_m_s2[2]) < 1e-4
    # the same through the vehicle definition itself
    heavy = JsbsimModel(centred.with_changes(mass_kg=centred.mass_kg + extra), airborne())
    heavy.reset(airborne(), np.full(4, w_heavy))
    assert abs(fly(heavy, np.full(4, w_heavy), 0.5).a_enu_m_s2[2]) < 1e-4


@pytest.mark.parametrize("tau_s", [0.05, 0.02])
def test_motor_lag_has_the_configured_time_constant(centred: TrueVehicle, tau_s: float) -> None:
    v = centred.with_changes(motor_time_constant_s=tau_s)
    m = JsbsimModel(v, airborne())
    w0, w1 = 500.0, 700.0
    m.reset(airborne(), np.full(4, w0))
    times, speeds = [0.0], [w0]
    cmd = RotorCommand(np.full(4, w1))
    for k in range(round(3 * tau_s / DT)):
        m.step(cmd, DT)
        times.append((k + 1) * DT)
        speeds.append(float(m.rotor_speeds_rad_s[0]))
    frac = (np.array(speeds) - w0) / (w1 - w0)
    t63 = float(np.interp(1.0 - math.exp(-1.0), frac, times))
    assert t63 == pytest.approx(tau_s, abs=1e-6)
    assert frac[-1] == pytest.approx(1.0 - math.exp(-3.0), abs=1e-9)


def test_differential_rotor_commands_turn_the_body_as_eq_3(centred: TrueVehicle) -> None:
    """Motor 4 faster -> +roll about FLU x; motor 2 faster -> +pitch about FLU y; motors 1, 2
    faster -> +yaw about z up (docs/paper.md eq. (3))."""
    nom = centred.nominal
    w_h = hover_speed(centred)
    J = np.asarray(centred.inertia_kg_m2)
    d, cT, cQ = nom.arm_length_m, nom.c_T_N_s2, nom.c_Q_N_m_s2
    m = JsbsimModel(centred, airborne())
    cases = [
        (np.array([w_h, w_h, w_h, 1.05 * w_h]), 0),
        (np.array([w_h, 1.05 * w_h, w_h, w_h]), 1),
        (np.array([1.05 * w_h, 1.05 * w_h, 0.95 * w_h, 0.95 * w_h]), 2),
    ]
    for omega, axis in cases:
        m.reset(airborne(), omega)  # rotors already at the differential speeds
        s = fly(m, omega, 0.1)
        f = cT * omega**2
        tau = np.array(
            [d * (f[3] - f[2]), d * (f[1] - f[0]), cQ * (omega @ (omega * [1, 1, -1, -1]))]
        )
        expected = tau / J * 0.1  # constant torque for 0.1 s (gyroscopic terms are tiny)
        assert s.omega_flu_rad_s[axis] > 0.0
        assert s.omega_flu_rad_s == pytest.approx(expected, rel=0.01, abs=1e-3 * expected[axis])


def test_reset_state_round_trips(paper_vehicle: TrueVehicle) -> None:
    state = VehicleState(
        t_s=12.5,
        p_enu_m=np.array([3.2, -1.7, 2.4]),
        v_enu_m_s=np.array([0.4, -0.3, 0.2]),
        R_enu_flu=R_from_euler_zyx(0.3, -0.2, 2.5),
        omega_flu_rad_s=np.array([0.1, -0.2, 0.3]),
    )
    m = JsbsimModel(paper_vehicle, state)
    s = m.state
    assert s.t_s == 12.5
    assert s.p_enu_m == pytest.approx(state.p_enu_m, abs=1e-6)
    assert s.v_enu_m_s == pytest.approx(state.v_enu_m_s, abs=1e-6)
    assert rotation_angle_between(s.R_enu_flu, state.R_enu_flu) < 1e-9
    assert s.omega_flu_rad_s == pytest.approx(state.omega_flu_rad_s, abs=1e-9)
    s = m.step(RotorCommand(np.zeros(4)), 4 * DT)
    assert s.t_s == pytest.approx(12.51)


def test_attitude_reader_matches_frames() -> None:
    for roll, pitch, yaw in [(0.1, -0.4, 2.9), (-2.5, 1.2, -0.3), (0.0, 0.0, 0.0)]:
        assert _dcm_from_euler_zyx(roll, pitch, yaw) == pytest.approx(
            R_from_euler_zyx(roll, pitch, yaw), abs=1e-15
        )


def test_bad_steps_are_rejected(paper_vehicle: TrueVehicle) -> None:
    m = JsbsimModel(paper_vehicle)
    with pytest.raises(ValueError, match="physics steps"):
        m.step(RotorCommand(np.zeros(4)), 0.004)
    with pytest.raises(ValueError, match="finite"):
        m.step(RotorCommand(np.array([0.0, math.nan, 0.0, 0.0])), DT)
    with pytest.raises(ValueError):
        m.step(RotorCommand(np.zeros(3)), DT)
    with pytest.raises(ValueError, match="400 Hz"):
        JsbsimModel(paper_vehicle, physics_dt_s=0.005)
    with pytest.raises(ValueError):
        m.set_motor_efficiency(5, 0.5)
    # commands beyond the rotor limit are clipped to it
    m.reset(airborne(), np.full(4, 1000.0))
    assert m.rotor_speeds_rad_s == pytest.approx(
        np.full(4, paper_vehicle.nominal.rotor_speed_max_rad_s)
    )


def test_rate_controller_holds_and_tracks_a_rate_step(
    nominal: VehicleParams, paper_vehicle: TrueVehicle
) -> None:
    """The PX4-like inner loop on the JSBSim vehicle (CG 1 cm off, inertia +11 %): hovering
    at zero rate it holds (the integrator takes up the CG offset's pitch torque within a
    second); a 1 rad/s roll step rises to 90 % within 0.1 s, overshoots < 30 % (23 %
    measured: PX4's P acts on the error, and the autotuner's GMVC design puts the closed
    loop's poles for the identified model, not for this step) and is within 8 % after
    0.25 s, 5 % after 0.4 s (the airframe's gains: the vehicle file's [px4] table)."""
    rc = RateController(load_rate_control_params(vehicle=nominal), nominal)
    m = JsbsimModel(paper_vehicle, airborne())
    m.reset(airborne(), np.full(4, hover_speed(paper_vehicle)))
    t_hover = nominal.thrust_curve.normalised_from_newtons(paper_vehicle.mass_kg * GRAVITY_M_S2)
    rates = []
    t_step = 1.2
    for k in range(round((t_step + 0.4) / DT)):
        sp = np.array([1.0, 0.0, 0.0]) if k * DT >= t_step else np.zeros(3)
        cmd = rc.update(sp, t_hover, flu_to_frd(m.state.omega_flu_rad_s), DT, landed=False)
        m.step(cmd, DT)
        rates.append(flu_to_frd(m.state.omega_flu_rad_s))
    r = np.array(rates)
    before, after = r[: round(t_step / DT)], r[round(t_step / DT) :]
    assert np.max(np.abs(before)) < 0.15  # the CG offset's torque, before the integrator
    assert np.max(np.abs(before[round(1.0 / DT) :])) < 0.03
    t = np.arange(len(after)) * DT + DT
    assert np.max(after[:, 0]) < 1.30
    assert t[int(np.argmax(after[:, 0] >= 0.9))] < 0.1  # 90 % rise time
    # the PI tail: the integrator wound up during the rise decays over ~0.6 s (K P / K I)
    assert np.all(np.abs(after[t >= 0.25, 0] - 1.0) < 0.08)
    assert abs(after[-1, 0] - 1.0) < 0.05
    assert np.max(np.abs(after[:, 1:])) < 0.1  # little cross-coupling into pitch and yaw


def test_jsbsim_and_ideal_agree_on_hover_and_a_thrust_step(paper_vehicle: TrueVehicle) -> None:
    """Stated tolerances: hover 2 s within 0.1 mm; a thrust step (+10 % speed, with a 2 %
    roll differential) for 0.8 s within 2 mm, 1 mrad and 1e-3 rad/s (the JSBSim integrators,
    Adams-Bashforth 2/3, against RK4 at the same 400 Hz)."""
    v = paper_vehicle  # CG offset included: both models see the same pitch torque
    w_h = hover_speed(v)
    # the CG (dx forward) needs a rotor trim to hover level: moments about the CG
    # d (f1 - f2) = dx W with f1 + f2 = W / 2 (motors 3, 4 at hover speed)
    nom = v.nominal
    dx = float(v.cg_offset_flu_m[0])
    W = v.mass_kg * GRAVITY_M_S2
    f_front = W / 4 + dx * W / (2 * nom.arm_length_m)
    f_back = W / 4 - dx * W / (2 * nom.arm_length_m)
    trim = np.array([math.sqrt(f_front / nom.c_T_N_s2), math.sqrt(f_back / nom.c_T_N_s2), w_h, w_h])
    # yaw balance: motors 1, 2 (cw) against 3, 4 (ccw): equal sums of w^2 already
    assert trim[0] ** 2 + trim[1] ** 2 == pytest.approx(2 * w_h**2)
    jsb = JsbsimModel(v, airborne())
    ideal = IdealModel(v, airborne(), physics_dt_s=DT)
    for model in (jsb, ideal):
        model.reset(airborne(), trim)
    s_j, s_i = fly(jsb, trim, 2.0), fly(ideal, trim, 2.0)
    for s in (s_j, s_i):
        assert np.linalg.norm(s.p_enu_m - [0.0, 0.0, 3.0]) < 1e-4
        assert np.linalg.norm(s.omega_flu_rad_s) < 1e-5
    step = 1.1 * trim * np.array([1.0, 1.0, 0.99, 1.01])
    s_j, s_i = fly(jsb, step, 0.8), fly(ideal, step, 0.8)
    assert np.linalg.norm(s_j.p_enu_m - s_i.p_enu_m) < 2e-3
    assert np.linalg.norm(s_j.v_enu_m_s - s_i.v_enu_m_s) < 5e-3
    assert rotation_angle_between(s_j.R_enu_flu, s_i.R_enu_flu) < 1e-3
    assert np.linalg.norm(s_j.omega_flu_rad_s - s_i.omega_flu_rad_s) < 1e-3
    assert np.linalg.norm(log_so3(s_j.R_enu_flu)) > 0.05  # the step did roll the vehicle
    assert jsb.rotor_speeds_rad_s == pytest.approx(ideal.rotor_speeds_rad_s, rel=1e-9)
    assert frd_to_flu(flu_to_frd(s_j.omega_flu_rad_s)) == pytest.approx(s_j.omega_flu_rad_s)
