"""PX4's multicopter attitude autotuner, run on the simulated airframe: the inner loop's
gains for a vehicle, chosen by PX4's own method (``python -m sim autotune``).

A user with a real vehicle runs PX4's autotuner (``mc_autotune_attitude_control``); this
module does what it does, on the simulated airframe with its true mass and inertia, the
conditions' turbulence and a noisy gyro, so the simulator's PX4 flies gains a user would get:

1. **Excitation** (``mc_autotune_attitude_control.cpp``): while PX4's position, attitude
   and rate loops hold a hover with the current gains, a square wave of amplitude
   ``MC_AT_SYSID_AMP`` (0.7 rad/s) is added to one axis's rate setpoint, washed out by a
   0.2 s first-order filter; half-periods of 0.5 s, then 1.0, 0.9, ... 0.1 s, then 0.5 s.
   Roll, then pitch, then yaw. Gyro noise fed back through the rate loop into the torque
   biases a closed-loop fit (at the default 0.7 rad/s this vehicle's identified gain is
   2.3x the true one and the gains then overshoot a rate step by 60 %); the remedy a user
   has is a larger ``MC_AT_SYSID_AMP`` (PX4 allows up to 6 rad/s), so the amplitude is
   doubled from 0.7 until the identified gain changes by less than 5 %
   (:func:`identify_axis`).
2. **Identification** (``src/lib/system_identification``): the torque setpoint ``u`` of
   that axis and the filtered rate ``y`` (``vehicle_angular_velocity``), both through a
   2-pole low-pass at ``IMU_GYRO_CUTOFF`` and a 0.5 Hz first-order high-pass, sampled at
   ``T = clamp(max(1 / (2 IMU_GYRO_CUTOFF), dt), 2 ms, 10 ms)``, fitted to the ARX model
   ``y(k) = -a1 y(k-1) - a2 y(k-2) + b0 u(k-1) + b1 u(k-2) + b2 u(k-3)``. PX4 runs a
   recursive least squares with forgetting ``1 - T / 60 s``; over a 13 s run that is the
   batch least squares used here.
3. **Design** (``src/lib/pid_design``, ``computePidGmvc``): General Minimum Variance
   Control pole placement (Yamamoto, Fujii, Kaneda 1998) with the rise time
   ``MC_AT_RISE_TIME`` for roll and pitch (0.2 s for yaw), ``delta = 0`` (a double real
   closed-loop pole at ``exp(-2 T / sigma)``) and ``lambda = 0.7``; PX4 divides the integral
   gain by 5. Saved in PX4's parallel form with ``MC_*RATE_K = 1``: ``P = Kc``,
   ``I = Kc Ki``, ``D = Kc Kd``; the attitude gain ``MC_*_P = clamp(1 / (60 deg x Kc), 2,
   6.5)``.
4. **PX4's acceptance checks**: ``0 < Kc < 0.5``, ``0 < Ki < 10``, ``0 <= Kd < 0.1``,
   ``0 < MC_*_P < 12`` on every axis, else nothing is written.

How the rise time is chosen (``choose_rise_time``): the shortest ``MC_AT_RISE_TIME`` on a
grid from PX4's default 0.14 s down to its minimum 0.01 s (steps of 0.01 s) whose gains
pass PX4's checks *and* lie inside PX4's parameter ranges (``MC_ROLLRATE_P`` <= 0.5,
``MC_ROLLRATE_D`` <= 0.01, and the pitch and yaw ones): as fast as PX4 lets a user make it,
never outside what PX4 accepts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from companion.config import GRAVITY_M_S2, VehicleParams
from companion.frames import (
    R_from_euler_zyx,
    R_ned_frd_from_R_enu_flu,
    enu_to_ned,
    flu_to_frd,
    matrix_to_quat,
)
from companion.types import RotorCommand, VehicleState
from sim.autopilot.rate_control import (
    AttitudeController,
    InnerLoopParams,
    LowPassFilter2p,
    RateController,
    apply_px4_param,
)
from sim.scenario import Conditions

#: PX4 MC_AT_SYSID_AMP default (rad/s), and the amplitudes :func:`autotune` tries
SYSID_AMP_RAD_S = 0.7
SYSID_AMPS_RAD_S = (0.7, 1.4, 2.8, 5.6)
#: the identified model has converged in amplitude when its gain (b0 + b1 + b2) changes by
#: less than this from one amplitude to the next
SYSID_AMP_TOLERANCE = 0.05
#: the excitation's half-periods (PX4: 5, then 10, 9, ..., 1, then 5 ticks of 100 ms)
HALF_PERIODS_S = (0.5, *(0.1 * k for k in range(10, 0, -1)), 0.5)
#: PX4 MC_AT_RISE_TIME default, and the yaw axis's fixed rise time (s)
RISE_TIME_DEFAULT_S = 0.14
YAW_RISE_TIME_S = 0.2
#: the rise times tried by :func:`choose_rise_time`, slowest first: PX4's default down to
#: MC_AT_RISE_TIME's minimum
RISE_TIME_GRID_S = tuple(round(0.14 - 0.01 * k, 2) for k in range(14))
#: PX4's parameter maxima (mc_rate_control_params.c): (P, D) per axis
PX4_P_MAX = (0.5, 0.6, 0.6)
PX4_D_MAX = (0.01, math.inf, math.inf)
AXES = ("roll", "pitch", "yaw")
_PREFIX = ("MC_ROLLRATE", "MC_PITCHRATE", "MC_YAWRATE")
_ATT_P = ("MC_ROLL_P", "MC_PITCH_P", "MC_YAW_P")
_ATT_P_MAX = (12.0, 12.0, 5.0)


@dataclass(frozen=True, slots=True)
class ArxModel:
    """``y(k) = -a1 y(k-1) - a2 y(k-2) + b0 u(k-1) + b1 u(k-2) + b2 u(k-3)`` at ``T``."""

    a1: float
    a2: float
    b0: float
    b1: float
    b2: float
    T_s: float
    fit: float  # one-step prediction: 1 - var(residual) / var(y)

    @property
    def dc_gain_per_step(self) -> float:
        """Rate change per sample per unit torque at low frequency (b-sum over (1 + a1 +
        a2) is infinite for an integrator; b-sum alone is what the design uses)."""
        return self.b0 + self.b1 + self.b2


@dataclass(frozen=True, slots=True)
class AxisGains:
    """PX4's saved values for one axis (``MC_*RATE_K = 1``)."""

    p: float
    i: float
    d: float
    att_p: float
    kc: float
    ki: float
    kd: float

    def accepted(self) -> bool:
        """PX4's checks before it applies anything."""
        return (
            0.0 < self.kc < 0.5
            and 0.0 < self.ki < 10.0
            and 0.0 <= self.kd < 0.1
            and (0.0 < self.att_p < 12.0)
        )


def gmvc_gains(model: ArxModel, rise_time_s: float) -> AxisGains:
    """PX4 ``pid_design::computePidGmvc`` (delta 0, lambda 0.7), in PX4's saved form."""
    T = model.T_s
    sigma = min(1.0, max(0.01, rise_time_s))
    rho = T / sigma
    mu = 0.25  # delta = 0
    p1 = -2.0 * math.exp(-rho / (2.0 * mu)) * math.cos(math.sqrt(4.0 * mu - 1.0) * rho / (2 * mu))
    p2 = math.exp(-rho / mu)
    a1, a2 = model.a1, model.a2
    e1 = 1.0 - a1 + p1
    f0 = e1 + a1 - a2 - a1 * e1 + p2
    f1 = a2 + e1 * (a1 - a2)
    f2 = a2 * e1
    nu = 0.7 + (1.0 + e1) * (model.b0 + model.b1 + model.b2)
    kc = -(f1 + 2.0 * f2) / nu
    ki = -(f0 + f1 + f2) / (T * (f1 + 2.0 * f2)) / 5.0
    kd = -T * f2 / (f1 + 2.0 * f2)
    if -0.001 < kd < 0.0:
        kd = 0.0
    att_p = min(6.5, max(2.0, 1.0 / (math.radians(60.0) * kc))) if kc > 0.0 else math.nan
    return AxisGains(p=kc, i=kc * ki, d=kc * kd, att_p=att_p, kc=kc, ki=ki, kd=kd)


def fit_arx(u: np.ndarray, y: np.ndarray, T_s: float) -> ArxModel:
    """Least-squares ARX(2, 2, 1) fit of ``y`` to ``u`` (both already prefiltered and sampled
    at ``T_s``)."""
    n = len(y)
    if n < 50 or len(u) != n:
        raise ValueError(f"need at least 50 equal-length samples, got {len(u)} and {n}")
    k = np.arange(3, n)
    X = np.column_stack([-y[k - 1], -y[k - 2], u[k - 1], u[k - 2], u[k - 3]])
    theta, *_ = np.linalg.lstsq(X, y[k], rcond=None)
    resid = y[k] - X @ theta
    fit = 1.0 - float(np.var(resid)) / max(float(np.var(y[k])), 1e-12)
    a1, a2, b0, b1, b2 = (float(c) for c in theta)
    return ArxModel(a1, a2, b0, b1, b2, T_s, fit)


def excitation(t_s: float, amp_rad_s: float = SYSID_AMP_RAD_S) -> float:
    """The square wave 0 -> +amp over :data:`HALF_PERIODS_S` (repeated), before washout."""
    period = 2.0 * sum(HALF_PERIODS_S)  # each half-period once high, once low
    t = t_s % period
    for h in HALF_PERIODS_S:
        if t < h:
            return amp_rad_s
        t -= h
        if t < h:
            return 0.0
        t -= h
    return 0.0


@dataclass(frozen=True, slots=True)
class SysIdRecord:
    axis: int
    u: np.ndarray  # torque setpoint, normalised, at the inner loop's rate
    y: np.ndarray  # filtered body rate, rad/s (FRD)
    dt_s: float


def record_axis(
    vehicle: VehicleParams,
    conditions: Conditions,
    inner: InnerLoopParams,
    axis: int,
    *,
    duration_s: float = 13.0,
    physics: str = "jsbsim",
    seed: int = 0,
    amp_rad_s: float = SYSID_AMP_RAD_S,
) -> SysIdRecord:
    """Hover under PX4's position, attitude and rate loops (gains ``inner``) with the
    excitation on ``axis``'s rate setpoint; record ``u`` and ``y``."""
    from sim.autopilot.position_control import MpcParams, PositionController, PositionSetpoint
    from sim.disturbances import Disturbances
    from sim.imu_model import ImuErrorModel
    from sim.physics import make_physics

    hz = inner.loop_rate_hz
    dt = 1.0 / hz
    true_vehicle = conditions.true_vehicle(vehicle)
    start = VehicleState(
        0.0, np.array([0.0, 0.0, 2.0]), np.zeros(3), R_from_euler_zyx(0.0, 0.0, 0.0), np.zeros(3)
    )
    model = make_physics(physics, true_vehicle, dt, start)
    w_hover = math.sqrt(
        true_vehicle.mass_kg * GRAVITY_M_S2 / (len(vehicle.motors) * vehicle.c_T_N_s2)
    )
    model.reset(start, np.full(len(vehicle.motors), w_hover))
    hover = vehicle.thrust_curve.normalised_from_newtons(true_vehicle.mass_kg * GRAVITY_M_S2)
    pos = PositionController(MpcParams(thr_hover=hover))
    att = AttitudeController(inner)
    rate = RateController(inner, vehicle, loop_rate_hz=hz)
    imu = ImuErrorModel(conditions.imu_errors, seed=seed + 11)
    dist = Disturbances(conditions.disturbances, seed=seed + 12)
    sp = PositionSetpoint(p_ned_m=(0.0, 0.0, -2.0), yaw_rad=0.0)
    n = round(duration_s * hz)
    u = np.empty(n)
    y = np.empty(n)
    washout = 0.0
    alpha_w = dt / (dt + 0.2)
    omega_sp = np.zeros(3)
    thrust = hover
    div_pos = max(1, round(hz / 100.0))
    state = model.state
    for k in range(n):
        t = k * dt
        R = R_ned_frd_from_R_enu_flu(state.R_enu_flu)
        q = matrix_to_quat(R)
        if k % div_pos == 0:
            out = pos.update(
                sp,
                enu_to_ned(state.p_enu_m),
                enu_to_ned(state.v_enu_m_s),
                enu_to_ned(state.a_enu_m_s2),
                math.atan2(float(R[1, 0]), float(R[0, 0])),
                dt * div_pos,
            )
            thrust = float(out.thrust_norm)
            q_sp = out.q_ned_frd
        omega_sp = np.asarray(att.update(q_sp, q), dtype=float)
        s = excitation(t, amp_rad_s)
        washout += alpha_w * (s - washout)
        omega_sp[axis] += s - washout
        gyro = imu.gyro(t, flu_to_frd(state.omega_flu_rad_s), inner=True)
        cmd = rate.update(omega_sp, thrust, gyro, dt, landed=False)
        st = rate.status
        assert st is not None
        u[k] = float(st.torque_sp_norm_frd[axis])
        y[k] = float(rate.omega_filtered_frd_rad_s[axis])
        dist.update(t, model)
        state = model.step(RotorCommand(cmd.omega_rad_s), dt)
        if not state.is_finite() or abs(state.p_enu_m[2] - 2.0) > 1.5:
            raise FloatingPointError(
                f"autotune: the hover diverged on axis {AXES[axis]} at {t:.2f} s"
            )
    return SysIdRecord(axis, u, y, dt)


def identify(record: SysIdRecord, gyro_cutoff_hz: float) -> ArxModel:
    """PX4's prefilters (low-pass at ``IMU_GYRO_CUTOFF``, 0.5 Hz high-pass), resampled at
    PX4's model sample time, then :func:`fit_arx`."""
    fs = 1.0 / record.dt_s
    T = min(0.01, max(0.002, max(1.0 / (2.0 * gyro_cutoff_hz), record.dt_s)))
    step = max(1, round(T / record.dt_s))
    T = step * record.dt_s

    def prefilter(x: np.ndarray) -> np.ndarray:
        lpf = LowPassFilter2p(fs, gyro_cutoff_hz)
        lpf.reset(float(x[0]))
        out = np.empty_like(x)
        hp_state = float(x[0])
        a_hp = record.dt_s / (record.dt_s + 1.0 / (2.0 * math.pi * 0.5))
        for i, v in enumerate(x):
            f = lpf.apply(float(v))
            hp_state += a_hp * (f - hp_state)
            out[i] = f - hp_state
        return out

    skip = round(1.0 / record.dt_s)  # the first second: filters settle
    u = prefilter(record.u)[skip::step]
    y = prefilter(record.y)[skip::step]
    return fit_arx(u, y, T)


@dataclass(frozen=True, slots=True)
class AutotuneResult:
    rise_time_s: float
    models: tuple[ArxModel, ArxModel, ArxModel]
    gains: tuple[AxisGains, AxisGains, AxisGains]
    sysid_amp_rad_s: tuple[float, float, float] = (SYSID_AMP_RAD_S,) * 3

    def in_px4_ranges(self) -> bool:
        return all(
            g.p <= PX4_P_MAX[a] and g.d <= PX4_D_MAX[a] and g.att_p <= _ATT_P_MAX[a]
            for a, g in enumerate(self.gains)
        )

    def accepted(self) -> bool:
        return all(g.accepted() for g in self.gains)

    def px4_params(self) -> dict[str, float]:
        """What PX4's autotuner saves (K = 1), rounded as QGroundControl shows them."""
        out: dict[str, float] = {}
        for a, g in enumerate(self.gains):
            pre = _PREFIX[a]
            out[f"{pre}_K"] = 1.0
            out[f"{pre}_P"] = round(g.p, 4)
            out[f"{pre}_I"] = round(g.i, 4)
            out[f"{pre}_D"] = round(g.d, 5)
            out[_ATT_P[a]] = round(g.att_p, 3)
        return out


def design(
    models: tuple[ArxModel, ArxModel, ArxModel],
    rise_time_s: float,
    amps: tuple[float, float, float] = (SYSID_AMP_RAD_S,) * 3,
) -> AutotuneResult:
    roll, pitch, yaw = models
    gains = (
        gmvc_gains(roll, rise_time_s),
        gmvc_gains(pitch, rise_time_s),
        gmvc_gains(yaw, YAW_RISE_TIME_S),
    )
    return AutotuneResult(rise_time_s, models, gains, amps)


def choose_rise_time(
    models: tuple[ArxModel, ArxModel, ArxModel],
    amps: tuple[float, float, float] = (SYSID_AMP_RAD_S,) * 3,
) -> AutotuneResult:
    """The shortest rise time of :data:`RISE_TIME_GRID_S` whose gains PX4 accepts and whose
    values lie in PX4's parameter ranges (see the module docstring)."""
    best: AutotuneResult | None = None
    for rt in RISE_TIME_GRID_S:
        r = design(models, rt, amps)
        if r.accepted() and r.in_px4_ranges():
            best = r
        else:
            break
    if best is None:
        raise ValueError(
            "PX4's default rise time already gives gains outside PX4's ranges: "
            + ", ".join(
                f"{AXES[a]} P {g.p:.3f} D {g.d:.4f}"
                for a, g in enumerate(design(models, RISE_TIME_DEFAULT_S).gains)
            )
        )
    return best


def identify_axis(
    vehicle: VehicleParams,
    conditions: Conditions,
    inner: InnerLoopParams,
    axis: int,
    *,
    physics: str = "jsbsim",
    seed: int = 0,
    amps_rad_s: tuple[float, ...] = SYSID_AMPS_RAD_S,
) -> tuple[ArxModel, float]:
    """(model, excitation amplitude) of one axis. The fit is biased by gyro noise that the
    rate loop feeds back into the torque (closed-loop identification): a user then raises
    ``MC_AT_SYSID_AMP``. So the amplitudes ``amps_rad_s`` are tried in turn and the first
    whose model gain is within :data:`SYSID_AMP_TOLERANCE` of the next one's is kept (the
    last that flew when none agree)."""
    fitted: list[tuple[ArxModel, float]] = []
    for amp in amps_rad_s:
        try:
            rec = record_axis(
                vehicle, conditions, inner, axis, physics=physics, seed=seed, amp_rad_s=amp
            )
        except FloatingPointError:
            break
        fitted.append((identify(rec, inner.rate.gyro_cutoff_hz), amp))
        if len(fitted) >= 2:
            (m0, a0), (m1, _) = fitted[-2], fitted[-1]
            g0, g1 = m0.dc_gain_per_step, m1.dc_gain_per_step
            if abs(g0 - g1) <= SYSID_AMP_TOLERANCE * abs(g1):
                return m0, a0
    if not fitted:
        raise FloatingPointError(f"autotune: the hover diverged on axis {AXES[axis]}")
    return fitted[-1]


def autotune(
    vehicle: VehicleParams,
    conditions: Conditions,
    inner: InnerLoopParams,
    *,
    rise_time_s: float | None = None,
    physics: str = "jsbsim",
    seed: int = 0,
    amps_rad_s: tuple[float, ...] = SYSID_AMPS_RAD_S,
) -> AutotuneResult:
    """Identify each axis with the gains ``inner`` flying (:func:`identify_axis`), then
    design (``rise_time_s``, or :func:`choose_rise_time` when None)."""
    found = [
        identify_axis(
            vehicle, conditions, inner, a, physics=physics, seed=seed + a, amps_rad_s=amps_rad_s
        )
        for a in range(3)
    ]
    m3 = (found[0][0], found[1][0], found[2][0])
    amps = (found[0][1], found[1][1], found[2][1])
    if rise_time_s is None:
        return choose_rise_time(m3, amps)
    return design(m3, rise_time_s, amps)


def with_gains(inner: InnerLoopParams, params: dict[str, float]) -> InnerLoopParams:
    """``inner`` with PX4 parameters ``params`` applied."""
    out = inner
    for name, value in params.items():
        out = apply_px4_param(out, name, value)
    return replace(out)


def report(result: AutotuneResult, **about: object) -> dict[str, object]:
    """The JSON the CLI prints: the models, their fits, the gains and PX4's verdicts."""
    return {
        **about,
        "rise_time_s": result.rise_time_s,
        "sysid_amp_rad_s": dict(zip(AXES, result.sysid_amp_rad_s, strict=True)),
        "yaw_rise_time_s": YAW_RISE_TIME_S,
        "accepted_by_px4": result.accepted(),
        "in_px4_ranges": result.in_px4_ranges(),
        "models": {
            AXES[a]: {
                "a1": m.a1, "a2": m.a2, "b0": m.b0, "b1": m.b1, "b2": m.b2,
                "T_s": m.T_s, "fit": round(m.fit, 5),
            }
            for a, m in enumerate(result.models)
        },
        "px4_params": result.px4_params(),
    }  # fmt: skip


def write_vehicle_gains(vehicle: str, result: AutotuneResult, *, conditions: str) -> Path:
    """Replace the ``[px4]`` table of ``config/vehicles/<vehicle>.toml`` (or a path) with
    the autotuner's values, keeping the rest of the file as it is."""
    from companion.config import CONFIG_DIR

    p = Path(vehicle)
    path = p if p.suffix == ".toml" else CONFIG_DIR / "vehicles" / f"{vehicle}.toml"
    lines = path.read_text().splitlines()
    out: list[str] = []
    skipping = False
    for line in lines:
        stripped = line.strip()
        if stripped.startswith("# [px4] written by"):
            skipping = True  # our own header: replaced with the table below it
            continue
        if stripped == "[px4]":
            skipping = True
            continue
        if skipping and stripped.startswith("["):
            skipping = False
        if not skipping:
            out.append(line)
    while out and not out[-1].strip():
        out.pop()
    fits = ", ".join(f"{AXES[a]} {m.fit:.4f}" for a, m in enumerate(result.models))
    amps = ", ".join(f"{AXES[a]} {amp}" for a, amp in enumerate(result.sysid_amp_rad_s))
    out += [
        "",
        "# [px4] written by `python -m sim autotune --write` or `companion tune`: PX4's attitude",
        f"# autotuner (sim/autotune.py) on this airframe in the '{conditions}' conditions.",
        f"# MC_AT_RISE_TIME {result.rise_time_s} s (yaw {YAW_RISE_TIME_S} s): the shortest whose "
        "gains PX4",
        f"# accepts and that lie in PX4's parameter ranges. MC_AT_SYSID_AMP (rad/s): {amps}.",
        f"# ARX one-step fits: {fits}. The simulator's PX4 boots with these.",
        "[px4]",
    ]
    out += [f"{name} = {value}" for name, value in result.px4_params().items()]
    path.write_text("\n".join(out) + "\n")
    return path
