"""Typed, range-checked parameters loaded from TOML (``config/``).

Three kinds of file are kept apart, as PX4 keeps airframe and tuning apart:

* a **vehicle model** (``config/vehicles/*.toml``): mass, inertia, rotor geometry and
  coefficients, thrust curve;
* **gain sets** (``config/gains/*.toml``): the paper controller's and the Lee baseline's;
* **planner settings** (``config/planner.toml``) and **estimator settings**
  (``config/estimator.toml``).

Each key is declared once, on the field that holds it (type, range, unit, default, doc:
:mod:`companion.params`), and every value is checked where it is read. A missing,
mistyped, out-of-range or unknown key raises :class:`ConfigError` whose message names the
file, the dotted key, the value and the allowed range, e.g.::

    config/vehicles/quadro_xl.toml: mass_kg = -1.5 is out of range;
        allowed 0.05 < mass_kg <= 50.0 (kg)

Rules between keys (``rotor_speed_max_rad_s > rotor_speed_min_rad_s``) are checked by the
class that holds the keys, on construction (:class:`companion.section.RuleError`), so they
hold for ``dataclasses.replace`` as for a file.

Files are read with :class:`companion.section.Section`; any file may start from another
one: ``extends = "companion.toml"`` (see :meth:`companion.section.Section.from_file`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.frames import Vec3
from companion.params import (
    boolean,
    build,
    degrees,
    integer,
    load,
    read_fields,
    real,
    settings,
    string,
    vector,
)
from companion.section import RuleError, Section

#: Repository root's ``config/`` folder (the default search location).
CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"

GRAVITY_M_S2 = 9.80665


# --- vehicle model ---------------------------------------------------------------------


@settings
class Motor:
    """One rotor (a ``[[motors]]`` table): position in body FLU and spin direction."""

    number: int = integer(1, 16, "1", doc="docs/paper.md eq. (3): 1 front, 2 back, 3 right, 4 left")
    x_flu_m: float = real(-3.0, 3.0, "m")
    y_flu_m: float = real(-3.0, 3.0, "m")
    spin: str = string(choices=("cw", "ccw"), doc="seen from above")

    @property
    def yaw_sign(self) -> float:
        """Sign of the reaction torque on the body about FLU z per unit ``c_Q w^2``.

        A rotor spinning clockwise seen from above pushes the body counter-clockwise
        (positive about z up): docs/paper.md eq. (3) rotors 1 and 2.
        """
        return 1.0 if self.spin == "cw" else -1.0


@settings
class ThrustCurve:
    """PX4's normalised thrust ``t`` in [0, 1] against collective thrust in newtons.

    ``T_N = T_max_N * ((1 - k) t + k t^2)`` with ``k = quadratic_factor`` (PX4's
    ``THR_MDL_FAC``). ``k = 0`` when PX4 linearises the ESC response itself.
    """

    max_thrust_N: float  # not in the file: 4 c_T w_max^2 of the vehicle
    quadratic_factor: float = real(0.0, 1.0, "1 (PX4 THR_MDL_FAC)")

    def newtons_from_normalised(self, t: float) -> float:
        t = min(1.0, max(0.0, t))
        k = self.quadratic_factor
        return self.max_thrust_N * ((1.0 - k) * t + k * t * t)

    def normalised_from_newtons(self, thrust_N: float) -> float:
        """Inverse of :meth:`newtons_from_normalised`, clipped to [0, 1]."""
        y = min(1.0, max(0.0, thrust_N / self.max_thrust_N))
        k = self.quadratic_factor
        if k < 1e-9:
            return y
        # k t^2 + (1 - k) t - y = 0, positive root
        b = 1.0 - k
        return float((-b + math.sqrt(b * b + 4.0 * k * y)) / (2.0 * k))


@settings
class VehicleParams:
    """What the controller is told about the vehicle (docs/paper.md section II)."""

    name: str = string()
    mass_kg: float = real(0.05, 50.0, "kg", lo_open=True)
    inertia_kg_m2: Vec3 = vector(0.0, 10.0, "kg m^2", lo_open=True, doc="diagonal of J, body FLU")
    arm_length_m: float = real(0.02, 3.0, "m")
    c_T_N_s2: float = real(0.0, 1e-2, "N/(rad/s)^2", lo_open=True, doc="thrust per rotor = c_T w^2")
    c_Q_N_m_s2: float = real(
        0.0, 1e-3, "N m/(rad/s)^2", lo_open=True, doc="reaction torque per rotor = c_Q w^2"
    )
    rotor_speed_min_rad_s: float = real(0.0, 5000.0, "rad/s")
    rotor_speed_max_rad_s: float = real(10.0, 10000.0, "rad/s")
    motor_time_constant_s: float = real(0.0, 1.0, "s")
    motors: tuple[Motor, ...]  # [[motors]], numbered 1..4
    thrust_curve: ThrustCurve  # [thrust_curve]
    #: ``[px4]``: the airframe's PX4 parameters (name, value), as PX4's airframe file sets
    #: them on top of PX4's defaults: the inner-loop gains ``python -m sim autotune`` wrote
    #: (the simulator boots with them; on a real vehicle PX4's own autotuner sets them)
    px4_params: tuple[tuple[str, float], ...] = ()

    def px4_param(self, name: str, default: float) -> float:
        """The airframe's value of PX4 parameter ``name`` (``default`` if not set)."""
        return dict(self.px4_params).get(name, default)

    @property
    def J_kg_m2(self) -> np.ndarray:
        return np.diag(self.inertia_kg_m2)

    @property
    def max_rotor_thrust_N(self) -> float:
        return self.c_T_N_s2 * self.rotor_speed_max_rad_s**2

    @property
    def weight_N(self) -> float:
        return self.mass_kg * GRAVITY_M_S2

    def __post_init__(self) -> None:
        w_min, w_max = self.rotor_speed_min_rad_s, self.rotor_speed_max_rad_s
        if w_max <= w_min:
            raise RuleError(
                self,
                "rotor_speed_max_rad_s",
                lambda k: (
                    f"{k('rotor_speed_max_rad_s')} = {w_max} must exceed "
                    f"{k('rotor_speed_min_rad_s')} = {w_min} (rad/s)"
                ),
            )
        arm = self.arm_length_m
        off_arm = [
            m for m in self.motors if abs(math.hypot(m.x_flu_m, m.y_flu_m) - arm) > 0.01 * arm
        ]
        if off_arm:
            motor = off_arm[0]
            distance = math.hypot(motor.x_flu_m, motor.y_flu_m)
            raise RuleError(
                self,
                "motors",
                lambda k: (
                    f"motor {motor.number} sits {distance:.4f} m from the centre "
                    f"but arm_length_m = {arm}; they must agree within 1 %"
                ),
            )
        numbers = sorted(m.number for m in self.motors)
        if numbers != list(range(1, len(self.motors) + 1)) or len(self.motors) != 4:
            raise RuleError(
                self, "motors", lambda k: f"expected motors numbered 1..4, got {numbers}"
            )
        # from the fields, not the thrust curve built from them (replace() leaves it stale)
        thrust_N = 4.0 * self.max_rotor_thrust_N
        weight_N = self.weight_N
        if thrust_N < 1.2 * weight_N:
            raise RuleError(
                self,
                "rotor_speed_max_rad_s",
                lambda k: (
                    f"maximum thrust {thrust_N:.2f} N (4 c_T w_max^2) is below 1.2 x the "
                    f"weight {weight_N:.2f} N: the vehicle could not fly"
                ),
            )

    @classmethod
    def from_section(cls, s: Section) -> VehicleParams:
        v = read_fields(cls, s)
        motors = sorted((load(Motor, m) for m in s.tables("motors")), key=lambda m: m.number)
        max_thrust_N = 4.0 * v["c_T_N_s2"] * v["rotor_speed_max_rad_s"] ** 2
        curve = load(ThrustCurve, s.table("thrust_curve"), max_thrust_N=max_thrust_N)
        px4_params = tuple(load_px4_params(s, "px4").items())
        s.done()
        return build(cls, s, **v, motors=tuple(motors), thrust_curve=curve, px4_params=px4_params)


def load_px4_params(s: Section, name: str) -> dict[str, float]:
    """The optional table ``[name]`` of PX4 parameters (a vehicle's ``[px4]``, the simulated
    autopilot's ``[params]``): names as PX4 spells them (upper case, at most 16
    characters), each a number; checked against PX4's parameter table where they are set."""
    t = s.optional_table(name)
    if t is None:
        return {}
    out: dict[str, float] = {}
    for key in t.names():
        if not re.fullmatch(r"[A-Z][A-Z0-9_]{0,15}", key):
            raise t.error(key, f"{t.key(key)} is not a PX4 parameter name")
        out[key] = t.number(key, -1e9, 1e9, "PX4 units")
    t.done()
    return out


def load_vehicle(path_or_name: str | Path) -> VehicleParams:
    """Load a vehicle model by file path or by name under ``config/vehicles/``."""
    return VehicleParams.from_section(Section.from_file(_resolve(path_or_name, "vehicles")))


# --- gain sets ---------------------------------------------------------------------------


@settings
class PaperGains:
    """Gains of the paper's controller (docs/paper.md §1-3, eqs. (5)-(31))."""

    k0: Vec3 = vector(0.0, 50.0, "1/s", lo_open=True, doc="K0 = diag(k0): position cost")
    k: Vec3 = vector(0.0, 100.0, "1/s", lo_open=True, doc="K = diag(k): velocity-error gain")
    kb: Vec3 = vector(0.0, 50.0, "1/s", doc="Kb = diag(kb): disturbance observer gain")
    k_rot: float = real(
        0.0, 200.0, "1/s", lo_open=True, doc="attitude gain of w_d = w_ref - k_rot e_R"
    )
    k_omega: float = real(0.0, 500.0, "1/s", lo_open=True, doc="body-rate error gain of tau_d")
    k_yaw: float = real(0.0, 20.0, "1/s", doc="w_ref_3 = k_yaw wrap(psi_ref - psi)")
    b_est_max_N: float = real(0.0, 1000.0, "N", doc="anti-windup bound on each component of b_est")
    max_tilt_rad: float = degrees(1.0, 89.0, key="max_tilt_deg")
    min_thrust_N: float = real(0.0, 1000.0, "N")
    observer_on_ground: bool = boolean(
        file_default=False, doc="False: freeze the observer while landed"
    )
    observer_freeze_when_limited: bool = boolean(
        default=False,
        doc="True: freeze the observer while the commanded force is tilt- or thrust-limited",
    )
    omega_ref_rate_lpf_hz: float = real(
        0.0,
        200.0,
        "Hz, 0 = off",
        default=0.0,
        doc="actuator path: w_ref' in w_d' = w_ref' - k_rot e_R' as a first-order low-passed "
        "numerical derivative of w_ref at this cutoff; 0 = off (the paper's R_ref'' = 0)",
    )
    omega_ref_rate_max_rad_s2: float = real(
        0.0,
        1.0e4,
        "rad/s^2, 0 = no clamp",
        default=0.0,
        doc="clamp of that derivative per component; 0 = none",
    )


@settings
class GeometricGains:
    """Gains of the Lee, Leok and McClamroch (CDC 2010) geometric controller."""

    kx: Vec3 = vector(0.0, 500.0, "1/s^2", lo_open=True, doc="position gain per unit mass")
    kv: Vec3 = vector(0.0, 100.0, "1/s", lo_open=True, doc="velocity gain per unit mass")
    kR: Vec3 = vector(0.0, 5000.0, "1/s^2", lo_open=True, doc="attitude gain per unit inertia")
    kOmega: Vec3 = vector(0.0, 500.0, "1/s", lo_open=True, doc="body-rate gain per unit inertia")
    k_rot: float = real(
        0.0, 200.0, "1/s", lo_open=True, doc="rates path: omega_cmd = omega_d - k_rot e_R"
    )
    max_tilt_rad: float = degrees(1.0, 89.0, key="max_tilt_deg")
    min_thrust_N: float = real(0.0, 1000.0, "N")
    omega_d_rate_lpf_hz: float = real(
        0.0,
        200.0,
        "Hz, 0 = off",
        default=0.0,
        doc="actuator path: Omega_d' in Lee's moment as a first-order low-passed numerical "
        "derivative of Omega_d at this cutoff; 0 = off (Omega_d' = 0). Matched to the "
        "paper's omega_ref_rate_lpf_hz.",
    )
    omega_d_rate_max_rad_s2: float = real(
        0.0,
        1.0e4,
        "rad/s^2, 0 = no clamp",
        default=0.0,
        doc="clamp of that derivative per component; 0 = none",
    )


#: PX4's position-cascade gains a gain file may carry (``[px4_cascade]``, what a user who
#: flies PX4's own position controller sets), with PX4's parameter ranges
#: (``src/modules/mc_pos_control/multicopter_position_control_gain_params.c``, v1.15)
PX4_CASCADE_RANGES: dict[str, tuple[float, float]] = {
    "MPC_XY_P": (0.0, 2.0),
    "MPC_Z_P": (0.1, 1.5),
    "MPC_XY_VEL_P_ACC": (1.2, 5.0),
    "MPC_XY_VEL_I_ACC": (0.0, 60.0),
    "MPC_XY_VEL_D_ACC": (0.1, 2.0),
    "MPC_Z_VEL_P_ACC": (2.0, 15.0),
    "MPC_Z_VEL_I_ACC": (0.2, 3.0),
    "MPC_Z_VEL_D_ACC": (0.0, 2.0),
}


@dataclass(frozen=True, slots=True)
class GainSet:
    paper: PaperGains
    geometric: GeometricGains
    #: PX4 MPC_* values for PX4's own position cascade (``[px4_cascade]``; empty: PX4's
    #: defaults), inside :data:`PX4_CASCADE_RANGES`
    px4_cascade: tuple[tuple[str, float], ...] = ()
    #: the actuator path's own gains (``[paper_actuators]`` / ``[geometric_actuators]``:
    #: keys over the base table's), when they differ from the rates path's
    paper_actuators: PaperGains | None = None
    geometric_actuators: GeometricGains | None = None

    def for_path(self, path: str) -> GainSet:
        """The gains a command path flies: the base tables, or on the actuator path its own
        tables where the file has them."""
        if path not in ("actuators", "motors"):  # motors: the same torque command
            return self
        return replace(
            self,
            paper=self.paper_actuators or self.paper,
            geometric=self.geometric_actuators or self.geometric,
        )


def matched_geometric_gains(paper: PaperGains) -> dict[str, np.ndarray]:
    """Lee gains with the same linearised loops as the paper's (``config/gains/default.toml``).

    Position: ``kx = 2 k0 (k + 1)``, ``kv = 2 k0 + k``; attitude:
    ``kR = k_rot k_omega + 2``, ``kOmega = k_rot + k_omega``; the rates-path ``k_rot`` and
    the cutoff of the numerical ``Omega_d'`` (the paper's ``w_ref'``) are the same.
    """
    return {
        "kx": 2.0 * paper.k0 * (paper.k + 1.0),
        "kv": 2.0 * paper.k0 + paper.k,
        "kR": np.full(3, paper.k_rot * paper.k_omega + 2.0),
        "kOmega": np.full(3, paper.k_rot + paper.k_omega),
        "k_rot": np.asarray(paper.k_rot),
        "omega_d_rate_lpf_hz": np.asarray(paper.omega_ref_rate_lpf_hz),
        "omega_d_rate_max_rad_s2": np.asarray(paper.omega_ref_rate_max_rad_s2),
    }


def load_gains(path_or_name: str | Path = "default") -> GainSet:
    """Load a gain set by path or by name under ``config/gains/``.

    Unless ``[geometric] matched = false``, the Lee gains must equal
    :func:`matched_geometric_gains` of the paper gains within 1 %. Optional tables:
    ``[px4_cascade]`` (PX4's MPC_* gains for its own position controller) and
    ``[paper_actuators]`` / ``[geometric_actuators]`` (the actuator path's gains, keys over
    the base table's; ``companion tune`` writes them).
    """
    s = Section.from_file(_resolve(path_or_name, "gains"))
    p = s.table("paper")
    p_raw = p.raw()
    paper = load(PaperGains, p)
    g = s.table("geometric")
    matched = g.boolean("matched", True)  # a switch of this check, not a gain
    g_raw = {k: v for k, v in g.raw().items() if k != "matched"}
    geometric = load(GeometricGains, g)
    by_path: dict[str, Any] = {}
    for name, cls, base in (
        ("paper_actuators", PaperGains, p_raw),
        ("geometric_actuators", GeometricGains, g_raw),
    ):
        t = s.optional_table(name)
        if t is not None:
            merged = Section({**base, **t.raw()}, t.source, prefix=f"{name}.")
            by_path[name] = load(cls, merged)
    cascade: list[tuple[str, float]] = []
    c = s.optional_table("px4_cascade")
    if c is not None:
        for name in c.names():
            if name not in PX4_CASCADE_RANGES:
                raise c.error(
                    name, f"px4_cascade.{name} is not one of {', '.join(PX4_CASCADE_RANGES)}"
                )
            lo, hi = PX4_CASCADE_RANGES[name]
            cascade.append((name, c.number(name, lo, hi, "PX4 units")))
        c.done()
    s.done()
    if matched:
        want = matched_geometric_gains(paper)
        for key, value in want.items():
            have = np.asarray(getattr(geometric, key))
            if not np.allclose(have, value, rtol=0.01):
                raise g.error(
                    key,
                    f"geometric.{key} = {have.tolist()} does not match the paper gains, which "
                    f"give {np.round(value, 4).tolist()} (see the derivation in the file); "
                    "set geometric.matched = false to tune the baseline independently",
                )
    return GainSet(paper=paper, geometric=geometric, px4_cascade=tuple(cascade), **by_path)


# --- planner -------------------------------------------------------------------------------


@settings
class PlannerParams:
    """MPC planner settings (docs/paper.md §5, eqs. (37)-(39)).

    Weights are per state ``(p, v, a)``; bounds are per axis ``(x, y, z)`` and symmetric.
    Jerk bounds are hard; the velocity and acceleration bounds are hard too but widened,
    per stage, just enough to contain a jerk-limited recovery from the start state, so a
    start outside them still has a plan (see :mod:`companion.planning.mpc`).
    """

    dt_s: float = real(0.001, 1.0, "s")
    horizon_steps: int = integer(2, 500, "steps")
    input_weight: float = real(0.0, 1e6, "1/(m/s^3)^2", lo_open=True, doc="P on jerk")
    path_stage_weights: Vec3 = vector(
        0.0, 1e9, "per (m, m/s, m/s^2)^2", doc="Ls in path mode (Lt = 0)"
    )
    waypoint_terminal_weights: Vec3 = vector(
        0.0, 1e9, "per (m, m/s, m/s^2)^2", doc="Lt in waypoint mode (Ls = 0)"
    )
    v_max_m_s: Vec3 = vector(0.0, 50.0, "m/s", lo_open=True)
    a_max_m_s2: Vec3 = vector(0.0, 50.0, "m/s^2", lo_open=True)
    j_max_m_s3: Vec3 = vector(0.0, 1000.0, "m/s^3", lo_open=True)
    solver_eps_abs: float = real(
        0.0,
        1e-2,
        "1",
        default=1e-9,
        lo_open=True,
        doc="PIQP eps_abs (scaled problem, see planning.mpc)",
    )
    solver_eps_rel: float = real(0.0, 1e-2, "1", default=1e-9, doc="PIQP eps_rel")
    solver_max_iter: int = integer(5, 1000, "iterations", default=100, doc="PIQP max_iter")
    unconstrained_check: bool = boolean(
        default=True, doc="skip PIQP on an axis whose unconstrained optimum is feasible"
    )

    def __post_init__(self) -> None:
        unweighted = [
            name
            for name in ("path_stage_weights", "waypoint_terminal_weights")
            if getattr(self, name)[0] <= 0.0
        ]
        if unweighted:
            name = unweighted[0]
            weight = float(getattr(self, name)[0])
            raise RuleError(
                self,
                name,
                lambda k: (
                    f"{k(name)}[0] = {weight!r} is out of range; the position weight "
                    "must be > 0 (per m^2), or the planner would ignore its target"
                ),
            )


def load_planner(path_or_name: str | Path = "planner") -> PlannerParams:
    s = Section.from_file(_resolve(path_or_name, ""))
    params = load(PlannerParams, s.table("planner"))
    s.done()
    return params


def _resolve(path_or_name: str | Path, folder: str) -> Path:
    p = Path(path_or_name)
    if p.suffix == ".toml" or p.exists():
        return p
    return CONFIG_DIR / folder / f"{path_or_name}.toml"


# --- estimator -----------------------------------------------------------------------------


@settings
class EstimatorParams:
    """State estimator settings (``config/estimator.toml``, model in
    :mod:`companion.estimation.estimator`).

    Noise densities are continuous white-noise densities, per axis and isotropic
    (the filter shares one covariance between the three axes): ``X_rthz`` is in
    ``unit/sqrt(Hz)``, so a sampled white noise of standard deviation ``sigma`` at
    ``rate_hz`` has density ``sigma / sqrt(rate_hz)``.
    """

    # inertial filter (mocap + IMU)
    gyro_noise_rad_s_rthz: float = real(
        0.0, 1.0, "rad/s/sqrt(Hz)", lo_open=True, doc="gyro white noise (attitude random walk)"
    )
    gyro_bias_walk_rad_s2_rthz: float = real(
        0.0, 1.0, "rad/s^2/sqrt(Hz)", lo_open=True, doc="gyro bias random walk"
    )
    accel_noise_m_s2_rthz: float = real(
        0.0,
        10.0,
        "m/s^2/sqrt(Hz)",
        lo_open=True,
        doc="accelerometer white noise (velocity random walk)",
    )
    accel_bias_walk_m_s3_rthz: float = real(
        0.0, 10.0, "m/s^3/sqrt(Hz)", lo_open=True, doc="accelerometer bias random walk"
    )
    # mocap-only filter (no IMU)
    mocap_only_jerk_m_s3_rthz: float = real(
        0.0,
        1000.0,
        "m/s^3/sqrt(Hz)",
        lo_open=True,
        doc="white jerk of the constant-acceleration model",
    )
    mocap_only_angular_accel_rad_s2_rthz: float = real(
        0.0, 1000.0, "rad/s^2/sqrt(Hz)", lo_open=True, doc="white angular acceleration"
    )
    # mocap measurement
    mocap_position_noise_m: float = real(0.0, 0.5, "m", lo_open=True, doc="1-sigma per axis")
    mocap_attitude_noise_rad: float = degrees(
        0.0, 30.0, key="mocap_attitude_noise_deg", lo_open=True, doc="1-sigma per axis"
    )
    # initial uncertainty
    initial_velocity_std_m_s: float = real(0.0, 100.0, "m/s", lo_open=True)
    initial_accel_std_m_s2: float = real(0.0, 100.0, "m/s^2", lo_open=True)
    initial_rate_std_rad_s: float = real(0.0, 100.0, "rad/s", lo_open=True)
    initial_accel_bias_std_m_s2: float = real(0.0, 10.0, "m/s^2", lo_open=True)
    initial_gyro_bias_std_rad_s: float = real(0.0, 1.0, "rad/s", lo_open=True)
    accel_bias_max_m_s2: float = real(
        0.0, 20.0, "m/s^2", lo_open=True, doc="clamp of each bias component"
    )
    gyro_bias_max_rad_s: float = real(0.0, 2.0, "rad/s", lo_open=True)
    # gating (the inputs are checked where they enter: companion.io.mocap, companion.io.px4)
    gate_sigma: float = real(
        1.0,
        100.0,
        "standard deviations",
        doc="innovation gate, in standard deviations of the 3-D norm",
    )
    position_gate_min_m: float = real(0.0, 10.0, "m", doc="the gate is never narrower than this")
    attitude_gate_min_rad: float = degrees(0.0, 180.0, key="attitude_gate_min_deg")
    reset_after_rejections: int = integer(
        2,
        10000,
        "samples",
        doc="N consistent consecutive rejections: reset to mocap",
    )
    reset_consistency_m: float = real(
        0.0,
        10.0,
        "m",
        lo_open=True,
        doc="successive rejected innovations must agree this well",
    )
    reset_consistency_rad: float = degrees(0.0, 180.0, key="reset_consistency_deg", lo_open=True)
    # timing
    imu_timeout_s: float = real(
        0.001,
        1.0,
        "s",
        doc="IMU lost (and gap too long to integrate) after this",
    )
    imu_history_samples: int = integer(
        4, 100000, "samples", doc="ring buffer for delay compensation"
    )
    max_extrapolation_s: float = real(0.0, 2.0, "s", doc="prediction horizon clamp for estimate(t)")
    # outputs (0 or >= 0.1 Hz, see __post_init__)
    accel_lpf_hz: float = real(
        0.0,
        500.0,
        "Hz, 0 = off",
        doc="first-order low-pass on the kinematic acceleration, 0 = off",
    )
    rate_lpf_hz: float = real(
        0.0, 500.0, "Hz, 0 = off", doc="first-order low-pass on the body rate, 0 = off"
    )
    # health
    mocap_timeout_s: float = real(
        0.001,
        10.0,
        "s",
        doc="mocap stale after this (age of the last accepted stamp)",
    )
    max_position_std_m: float = real(
        0.0, 10.0, "m", lo_open=True, doc="health not ok above this position 1-sigma"
    )

    def __post_init__(self) -> None:
        too_low = [k for k in ("accel_lpf_hz", "rate_lpf_hz") if 0.0 < getattr(self, k) < 0.1]
        if too_low:
            name = too_low[0]
            value = getattr(self, name)
            raise RuleError(
                self, name, lambda k: f"{k(name)} = {value} must be 0 (off) or >= 0.1 (Hz)"
            )


# keys the estimator no longer reads: each input is checked once, where it enters
_ESTIMATOR_KEYS_MOVED = {
    "quaternion_norm_tolerance": "mocap poses are checked at the ingest, [mocap] "
    "quat_norm_tolerance in the service config",
    "gyro_max_rad_s": "IMU samples are checked where they enter, [mavlink] "
    "imu_gyro_max_rad_s in the service config",
    "accel_max_m_s2": "IMU samples are checked where they enter, [mavlink] "
    "imu_accel_max_m_s2 in the service config",
}


def load_estimator(path_or_name: str | Path = "estimator") -> EstimatorParams:
    """Load ``[estimator]`` from ``config/estimator.toml`` (or a path), range-checked."""
    s = Section.from_file(_resolve(path_or_name, ""))
    e = s.table("estimator")
    for key, where in _ESTIMATOR_KEYS_MOVED.items():
        if e.has(key):
            raise e.error(key, f"{e.key(key)} has moved: {where}")
    params = load(EstimatorParams, e)
    s.done()
    return params
