"""The lockstep loop: the real ``companion`` estimator, planner and controller objects
flown against a physics model at their configured rates, faster than real time, with no
I/O at all.

Rates (all integer divisions of the physics tick): physics 400 Hz; PX4-like inner loop
400 Hz on a noisy, biased gyro through PX4's filters (:mod:`sim.imu_model`, the
conditions' ``[imu_errors]``; its gains the vehicle file's ``[px4]`` table); the service's
IMU as HIGHRES_IMU carries it (the same sensor, averaged over PX4's integration, less
EKF2's bias estimate) at the rate the service requests (``[imu]``: 100 Hz, 200 Hz on the
actuator path); mocap 120 Hz (through :class:`sim.mocap_model.MocapModel`: noise,
latency, dropouts); control 100 Hz; planner 50 Hz. The conditions' ``[link]`` delays
setpoints on their way to PX4 and IMU samples on their way to the estimator (each takes
effect at the first physics tick after it arrives), ``[battery]`` lowers the thrust per
command over the flight, and ``thrust_coefficient_scale`` sets the true rotors' c_T.

Command paths:

* ``rates``: controller -> ``omega_d`` + thrust -> the PX4 boundary
  (:mod:`companion.io.px4`: FLU -> FRD, N -> PX4's normalised thrust through the vehicle's
  thrust curve) -> the PX4-like rate controller and mixer of
  :mod:`sim.autopilot.rate_control` -> rotor speeds;
* ``actuators``: controller -> ``tau_d`` + thrust -> :class:`companion.control.allocation.Allocator`
  -> rotor speeds (what SET_ACTUATOR_CONTROL_TARGET carries);
* ``position`` (controller ``px4``): the reference position, velocity and acceleration as a
  position setpoint into the PX4-like cascaded position controller (what a user without
  this project would send), then PX4's attitude and rate loops.

Before the scenario's t = 0 the vehicle hovers for :data:`PREROLL_S` at its start point,
so the estimator, the observer and the planner start from a flying state.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.config import (
    GRAVITY_M_S2,
    GainSet,
    VehicleParams,
    load_estimator,
    load_gains,
    load_planner,
    load_vehicle,
)
from companion.frames import (
    R_from_euler_zyx,
    R_ned_frd_from_R_enu_flu,
    enu_to_ned,
    flu_to_frd,
    frd_to_flu,
    matrix_to_quat,
    yaw_ned_from_yaw_enu,
)
from companion.io.px4 import Px4Boundary
from companion.pipeline import ControlPipeline
from companion.report import FlightTrace
from companion.types import (
    ImuSample,
    MocapSample,
    Reference,
    RotorCommand,
    TorqueThrustCommand,
    VehicleState,
)
from sim.autopilot.rate_control import InnerLoopParams
from sim.physics import make_physics
from sim.scenario import Scenario
from sim.vehicle import TrueVehicle

PHYSICS_HZ = 400
INNER_HZ = 400
CONTROL_HZ = 100
PLANNER_HZ = 50
PREROLL_S = 1.0

CONTROLLERS = ("paper", "geometric", "px4")
PATHS = ("rates", "actuators")
COMPARISONS = ("paper", "same-reference")


@dataclass(frozen=True, slots=True)
class ControllerStall:
    """The whole companion stopped for ``duration_s`` from ``t_s`` (vCPU steal, an SMI:
    fault row 15): no control step, PX4 flies the last setpoint (here ``omega_frd_rad_s``,
    the worst case chosen by the caller, with the last thrust), and the estimator's
    samples of the stall arrive together when it resumes, mocap first, IMU second (the
    order the full stack's backlog reaches it)."""

    t_s: float
    duration_s: float
    omega_frd_rad_s: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class FlightSetup:
    controller: str  # "paper", "geometric" or "px4"
    path: str  # "rates" or "actuators" ("position" for px4)
    physics: str = "jsbsim"  # or "ideal"
    vehicle: str = "quadro_xl"
    gains: str = "default"
    #: "paper": the baselines get the figure-eight's analytic reference, as the paper fed
    #: its baseline, and the paper controller its MPC plan; "same-reference": every
    #: controller gets the MPC plan (the controller alone compared)
    comparison: str = "paper"
    #: gains in memory (``companion tune``'s candidates), in place of ``gains``
    gain_set: GainSet | None = None
    #: PX4's rate and attitude gains: 1 the vehicle file's ``[px4]`` (tuned), 0 PX4's
    #: defaults (``config/sim/rate_control.toml``), between: geometric interpolation
    inner_blend: float = 1.0


def inner_loop_params(nominal: VehicleParams, blend: float = 1.0) -> InnerLoopParams:
    """PX4's inner-loop gains ``blend`` of the way (geometrically, gain by gain) from PX4's
    defaults (0) to the vehicle's ``[px4]`` table (1): the envelope's "inner-loop speed"."""
    from dataclasses import replace

    from sim.autopilot.rate_control import load_rate_control_params

    if not 0.0 <= blend <= 1.0:
        raise ValueError(f"inner_blend = {blend} must be within 0..1")
    tuned = load_rate_control_params(vehicle=nominal)
    if blend == 1.0:
        return tuned
    stock = load_rate_control_params()

    def mix(a: float, b: float) -> float:
        return a ** (1.0 - blend) * b**blend if a > 0.0 and b > 0.0 else a + (b - a) * blend

    axes = {}
    for axis in ("roll", "pitch", "yaw"):
        s0, s1 = getattr(stock.rate, axis), getattr(tuned.rate, axis)
        axes[axis] = replace(
            s1, **{g: mix(getattr(s0, g), getattr(s1, g)) for g in ("k", "p", "i", "d", "ff")}
        )
    att_gains: dict[str, Any] = {
        g: mix(getattr(stock.attitude, g), getattr(tuned.attitude, g))
        for g in ("roll_p", "pitch_p", "yaw_p")
    }
    att = replace(tuned.attitude, **att_gains)
    return replace(
        tuned,
        rate=replace(tuned.rate, **axes),
        attitude=att,
        source=f"{blend:g} of the way from PX4's defaults to {tuned.source}",
    )


def hover_rotor_speed_rad_s(true_vehicle: TrueVehicle) -> float:
    nom = true_vehicle.nominal
    c_T = nom.c_T_N_s2 * true_vehicle.thrust_scale
    return math.sqrt(true_vehicle.mass_kg * GRAVITY_M_S2 / (len(nom.motors) * c_T))


class _Px4Position:
    """The user's alternative: PX4's own position cascade fed position setpoints."""

    def __init__(
        self,
        true_vehicle: TrueVehicle,
        inner: InnerLoopParams,
        cascade: tuple[tuple[str, float], ...] = (),
    ) -> None:
        from sim.autopilot.position_control import MpcParams, PositionController, mpc_params
        from sim.autopilot.rate_control import AttitudeController

        nominal = true_vehicle.nominal
        # a careful user sets MPC_THR_HOVER to the vehicle's measured hover thrust
        hover = nominal.thrust_curve.normalised_from_newtons(
            true_vehicle.mass_kg * GRAVITY_M_S2 / true_vehicle.thrust_scale
        )
        self.position = PositionController(mpc_params(MpcParams(thr_hover=hover), cascade))
        self.attitude = AttitudeController(inner)

    def step(self, est: VehicleState, ref: Reference, dt_s: float) -> tuple[np.ndarray, float]:
        """(body-rate setpoint FRD, normalised thrust) from a position/velocity/accel setpoint."""
        from sim.autopilot.position_control import PositionSetpoint

        sp = PositionSetpoint(
            p_ned_m=tuple(enu_to_ned(ref.p_enu_m)),
            v_ned_m_s=tuple(enu_to_ned(ref.v_enu_m_s)),
            a_ned_m_s2=tuple(enu_to_ned(ref.a_enu_m_s2)),
            yaw_rad=yaw_ned_from_yaw_enu(ref.yaw_enu_rad),
        )
        R_ned_frd = R_ned_frd_from_R_enu_flu(est.R_enu_flu)
        out = self.position.update(
            sp,
            enu_to_ned(est.p_enu_m),
            enu_to_ned(est.v_enu_m_s),
            enu_to_ned(est.a_enu_m_s2),
            math.atan2(float(R_ned_frd[1, 0]), float(R_ned_frd[0, 0])),
            dt_s,
        )
        rates = self.attitude.update(out.q_ned_frd, matrix_to_quat(R_ned_frd))
        return np.asarray(rates, dtype=float), float(out.thrust_norm)


def fly(
    scenario: Scenario,
    setup: FlightSetup,
    *,
    progress: Callable[[float], None] | None = None,
    stall: ControllerStall | None = None,
) -> FlightTrace:
    """Fly ``scenario`` with ``setup``; return the trace at the control rate.

    The flown position is the true position of the mocap body point (where the markers
    define the body origin), as the paper measured its errors with mocap.
    ``progress`` is called with the fraction done (0..1) about 20 times per flight.
    ``stall``: one :class:`ControllerStall` in the flight (rates path).
    """
    from sim.autopilot.rate_control import RateController
    from sim.disturbances import Disturbances
    from sim.imu_model import HIGHRES_AVERAGE_S, ImuErrorModel
    from sim.mocap_model import MocapModel

    cond = scenario.conditions
    nominal = load_vehicle(setup.vehicle)
    true_vehicle = cond.true_vehicle(nominal)
    t0 = -PREROLL_S
    p0 = scenario.start_p_enu_m
    yaw0 = scenario.start_yaw_enu_rad
    start = VehicleState(t0, p0.copy(), np.zeros(3), R_from_euler_zyx(0.0, 0.0, yaw0), np.zeros(3))
    model = make_physics(setup.physics, true_vehicle, 1.0 / PHYSICS_HZ, start)
    w_hover = hover_rotor_speed_rad_s(true_vehicle)
    model.reset(start, np.full(len(nominal.motors), w_hover))
    disturbances = Disturbances(cond.disturbances, seed=cond.seed + 1)
    mocap = MocapModel(cond.mocap, seed=cond.seed + 2)
    imu_errors = ImuErrorModel(cond.imu_errors, seed=cond.seed + 3)
    body_point_flu = np.asarray(cond.mocap.body_point_flu_m, dtype=float)

    is_px4 = setup.controller == "px4"
    gains = setup.gain_set if setup.gain_set is not None else load_gains(setup.gains)
    inner = inner_loop_params(nominal, setup.inner_blend)
    pipeline = ControlPipeline(
        nominal,
        gains,
        load_planner(),
        load_estimator(),
        controller="paper" if is_px4 else setup.controller,
        path="rates" if is_px4 else setup.path,
    )
    pipeline.start_planner(start)
    boundary = Px4Boundary(nominal)
    px4 = _Px4Position(true_vehicle, inner, gains.px4_cascade) if is_px4 else None
    rate_ctrl = RateController(inner, nominal)
    # as the paper compared (docs/paper.md section IV-A): the geometric baseline (and the PX4
    # user) get the figure-eight's analytic reference; otherwise everyone flies the plan
    if setup.comparison not in COMPARISONS:
        raise ValueError(f"comparison {setup.comparison!r} not in {COMPARISONS}")
    analytic = (
        setup.comparison == "paper"
        and setup.controller in ("geometric", "px4")
        and scenario.reference_kind == "figure8"
    )

    n_ticks = round((scenario.duration_s - t0) * PHYSICS_HZ)
    dt = 1.0 / PHYSICS_HZ
    div_inner = PHYSICS_HZ // INNER_HZ
    div_ctrl = PHYSICS_HZ // CONTROL_HZ
    div_plan = PHYSICS_HZ // PLANNER_HZ
    div_imu = max(1, round(PHYSICS_HZ / cond.imu.rate_for(setup.path)))
    div_battery = PHYSICS_HZ // 10
    link = cond.link
    rates_path = is_px4 or setup.path == "rates"

    rotor_cmd = np.full(len(nominal.motors), w_hover)
    omega_sp_frd = np.zeros(3)
    thrust_norm = nominal.thrust_curve.normalised_from_newtons(
        true_vehicle.mass_kg * GRAVITY_M_S2 / true_vehicle.thrust_scale
    )
    # [link]: setpoints on their way to PX4 and IMU samples on their way to the service
    sp_in_flight: deque[tuple[float, np.ndarray, float, np.ndarray]] = deque()
    imu_in_flight: deque[tuple[float, ImuSample]] = deque()
    px4_omega_sp_frd, px4_thrust_norm, px4_rotor_cmd = omega_sp_frd, thrust_norm, rotor_cmd
    started = False
    n_rec = n_ticks // div_ctrl + 1
    rec = {
        "t": np.empty(n_rec),
        "p": np.empty((n_rec, 3)),
        "ref": np.empty((n_rec, 3)),
        "cmd_ref": np.empty((n_rec, 3)),
        "est": np.empty((n_rec, 3)),
        "tilt": np.empty(n_rec),
        "thrust": np.empty(n_rec),
    }
    n = 0
    state = model.state
    next_progress = 0.0
    backlog_mocap: list[MocapSample] = []
    backlog_imu: list[ImuSample] = []
    for k in range(n_ticks):
        t = t0 + k * dt
        stalled = stall is not None and stall.t_s <= t < stall.t_s + stall.duration_s
        if not stalled and (backlog_mocap or backlog_imu):
            for m in backlog_mocap:
                pipeline.add_mocap(m)
            for s in backlog_imu:
                pipeline.add_imu(s)
            backlog_mocap, backlog_imu = [], []
        if not started and t >= 0.0:
            started = True
            if scenario.reference_kind == "hover":
                r0 = scenario.reference.sample(0.0)
                pipeline.set_waypoint(r0.p_enu_m, r0.yaw_enu_rad)
            else:
                pipeline.set_path(
                    scenario.reference, analytic=scenario.reference if analytic else None
                )
        if k % div_imu == 0:
            # HIGHRES_IMU: [imu_errors]'s sensor (the one PX4's rate loop reads) averaged
            # over PX4's integration, less EKF2's bias estimate; [link]'s delay on the way
            imu = model.imu()
            imu_sample = ImuSample(
                t,
                frd_to_flu(
                    imu_errors.gyro(
                        t, flu_to_frd(imu.omega_flu_rad_s), average_s=HIGHRES_AVERAGE_S, inner=True
                    )
                ),
                frd_to_flu(
                    imu_errors.accel(
                        t, flu_to_frd(imu.f_flu_m_s2), average_s=HIGHRES_AVERAGE_S, inner=True
                    )
                ),
            )
            imu_in_flight.append((t + link.telemetry_delay_s, imu_sample))
        while imu_in_flight and imu_in_flight[0][0] <= t + 1e-9:
            imu_sample = imu_in_flight.popleft()[1]
            if stalled:
                backlog_imu.append(imu_sample)
            else:
                pipeline.add_imu(imu_sample)
        for sample in mocap.update(t, state):
            if stalled:
                backlog_mocap.append(sample)
            else:
                pipeline.add_mocap(sample)
        if k % div_plan == 0 and not stalled:
            pipeline.plan_step(t)
        if k % div_ctrl == 0:
            if stalled:  # PX4 flies the stall's setpoint (ControllerStall)
                assert stall is not None
                omega_sp_frd = np.asarray(stall.omega_frd_rad_s, dtype=float)
            else:
                # the estimate once the first mocap pose arrived (8 ms into the pre-roll,
                # before any scored sample); the truth only for those first milliseconds
                est = pipeline.estimator.estimate(t) if pipeline.estimator.initialised else state
                if px4 is not None:
                    ref = pipeline.reference(t)
                    omega_sp_frd, thrust_norm = px4.step(est, ref, 1.0 / CONTROL_HZ)
                else:
                    step = pipeline.control_step(t, state=est)
                    ref = step.reference
                    cmd = step.command
                    if isinstance(cmd, TorqueThrustCommand):  # actuators: rotor speeds as told
                        rotor_cmd = cmd.rotor_speeds_rad_s
                        thrust_norm = boundary.thrust_norm(cmd.thrust_N)
                    else:  # rates: through the PX4 boundary into the PX4-like inner loop
                        sp = boundary.setpoint(cmd)
                        omega_sp_frd, thrust_norm = sp.omega_frd_rad_s, sp.thrust_norm
            sp_in_flight.append(
                (t + link.setpoint_delay_s, omega_sp_frd.copy(), thrust_norm, rotor_cmd.copy())
            )
            if t >= 0.0:
                R = state.R_enu_flu
                rec["t"][n] = t
                rec["p"][n] = state.p_enu_m + R @ body_point_flu
                rec["ref"][n] = scenario.reference.position(t)
                rec["cmd_ref"][n] = ref.p_enu_m
                rec["est"][n] = est.p_enu_m
                rec["tilt"][n] = math.degrees(math.acos(max(-1.0, min(1.0, float(R[2, 2])))))
                rec["thrust"][n] = thrust_norm
                n += 1
        while sp_in_flight and sp_in_flight[0][0] <= t + 1e-9:  # what PX4 has received
            _, px4_omega_sp_frd, px4_thrust_norm, px4_rotor_cmd = sp_in_flight.popleft()
        if rates_path and k % div_inner == 0:
            # PX4's gyro: noise, and the bias EKF2 has not removed (sim.imu_model)
            gyro_frd = imu_errors.gyro(t, flu_to_frd(state.omega_flu_rad_s), inner=True)
            px4_rotor_cmd = rate_ctrl.update(
                px4_omega_sp_frd, px4_thrust_norm, gyro_frd, dt * div_inner, landed=False
            ).omega_rad_s
        if k % div_battery == 0:
            model.set_supply_scale(cond.battery.thrust_scale(t - t0))
        disturbances.update(t, model)
        state = model.step(RotorCommand(px4_rotor_cmd), dt)
        if not state.is_finite() or state.p_enu_m[2] < -1.0:
            raise FloatingPointError(
                f"{scenario.name} {setup}: the flight diverged at t = {t:.3f} s"
            )
        if progress is not None and k / n_ticks >= next_progress:
            progress(k / n_ticks)
            next_progress += 0.05
    if progress is not None:
        progress(1.0)
    return FlightTrace(
        scenario=scenario.name,
        controller=setup.controller,
        path="position" if is_px4 else setup.path,
        t_s=rec["t"][:n],
        p_enu_m=rec["p"][:n],
        p_ref_enu_m=rec["ref"][:n],
        score_from_s=scenario.score_from_s,
        score_until_s=scenario.score_until_s,
        extra={
            "p_cmd_ref_enu_m": rec["cmd_ref"][:n],
            "p_est_enu_m": rec["est"][:n],
            "tilt_deg": rec["tilt"][:n],
            "thrust_norm": rec["thrust"][:n],
        },
    )
