"""Typed, range-checked parameters loaded from TOML (``config/``).

Three kinds of file are kept apart, as PX4 keeps airframe and tuning apart:

* a **vehicle model** (``config/vehicles/*.toml``): mass, inertia, rotor geometry and
  coefficients, thrust curve;
* **gain sets** (``config/gains/*.toml``): the paper controller's and the Lee baseline's;
* **planner settings** (``config/planner.toml``) and **estimator settings**
  (``config/estimator.toml``).

Every value is checked where it is read. A missing, mistyped, out-of-range or unknown
key raises :class:`ConfigError` whose message names the file, the dotted key, the value
and the allowed range, e.g.::

    config/vehicles/quadro_xl.toml: mass_kg = -1.5 is out of range;
        allowed 0.05 < mass_kg <= 50.0 (kg)
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.frames import Vec3

#: Repository root's ``config/`` folder (the default search location).
CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"

GRAVITY_M_S2 = 9.80665


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type, out of range or unknown."""

    def __init__(self, source: str, key: str, message: str) -> None:
        self.source = source
        self.key = key
        super().__init__(f"{source}: {message}")


class Section:
    """A TOML table being read: each accessor checks type and range and records the key.

    Call :meth:`done` after reading to reject keys nobody asked for (usually typos or a
    wrong unit suffix such as ``mass_g``).
    """

    def __init__(self, data: dict[str, Any], source: str, prefix: str = "") -> None:
        self._data = data
        self._source = source
        self._prefix = prefix
        self._used: set[str] = set()

    @classmethod
    def from_file(cls, path: str | Path) -> Section:
        path = Path(path)
        source = str(path)
        try:
            with path.open("rb") as fh:
                data = tomllib.load(fh)
        except FileNotFoundError:
            raise ConfigError(source, "", "file not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(source, "", f"is not valid TOML: {exc}") from None
        return cls(data, source)

    @property
    def source(self) -> str:
        return self._source

    def key(self, name: str) -> str:
        return f"{self._prefix}{name}"

    def has(self, name: str) -> bool:
        return name in self._data

    def _error(self, name: str, message: str) -> ConfigError:
        return ConfigError(self._source, self.key(name), message)

    def _get(self, name: str, default: Any = None, required: bool = True) -> Any:
        self._used.add(name)
        if name not in self._data:
            if required and default is None:
                raise self._error(name, f"missing key {self.key(name)}")
            return default
        return self._data[name]

    def number(
        self,
        name: str,
        lo: float,
        hi: float,
        unit: str,
        default: float | None = None,
        *,
        lo_open: bool = False,
    ) -> float:
        """A finite float with ``lo <= value <= hi`` (``lo < value`` when ``lo_open``)."""
        raw = self._get(name, default)
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise self._error(
                name, f"{self.key(name)} = {raw!r} is not a number ({unit}); expected {lo}..{hi}"
            )
        value = float(raw)
        below = value <= lo if lo_open else value < lo
        if not math.isfinite(value) or below or value > hi:
            op = "<" if lo_open else "<="
            raise self._error(
                name,
                f"{self.key(name)} = {raw!r} is out of range; "
                f"allowed {lo} {op} {name} <= {hi} ({unit})",
            )
        return value

    def integer(self, name: str, lo: int, hi: int, default: int | None = None) -> int:
        raw = self._get(name, default)
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise self._error(name, f"{self.key(name)} = {raw!r} is not an integer; {lo}..{hi}")
        if raw < lo or raw > hi:
            raise self._error(
                name, f"{self.key(name)} = {raw!r} is out of range; allowed {lo} <= {name} <= {hi}"
            )
        return int(raw)

    def string(
        self, name: str, choices: tuple[str, ...] | None = None, default: str | None = None
    ) -> str:
        raw = self._get(name, default)
        if not isinstance(raw, str):
            raise self._error(name, f"{self.key(name)} = {raw!r} is not a string")
        if choices is not None and raw not in choices:
            raise self._error(
                name, f"{self.key(name)} = {raw!r} is not allowed; choose one of {list(choices)}"
            )
        return raw

    def boolean(self, name: str, default: bool | None = None) -> bool:
        raw = self._get(name, default)
        if not isinstance(raw, bool):
            raise self._error(name, f"{self.key(name)} = {raw!r} is not true/false")
        return raw

    def vector(
        self,
        name: str,
        lo: float,
        hi: float,
        unit: str,
        length: int = 3,
        default: list[float] | None = None,
        *,
        lo_open: bool = False,
    ) -> np.ndarray:
        """A list of ``length`` numbers, each in range; a scalar is broadcast."""
        raw = self._get(name, default)
        if isinstance(raw, int | float) and not isinstance(raw, bool):
            raw = [raw] * length
        if not isinstance(raw, list) or len(raw) != length:
            raise self._error(
                name, f"{self.key(name)} = {raw!r} must be a list of {length} numbers ({unit})"
            )
        out = np.empty(length)
        for i, item in enumerate(raw):
            if isinstance(item, bool) or not isinstance(item, int | float):
                raise self._error(
                    name, f"{self.key(name)}[{i}] = {item!r} is not a number ({unit})"
                )
            v = float(item)
            below = v <= lo if lo_open else v < lo
            if not math.isfinite(v) or below or v > hi:
                op = "<" if lo_open else "<="
                raise self._error(
                    name,
                    f"{self.key(name)}[{i}] = {item!r} is out of range; "
                    f"allowed {lo} {op} {name} <= {hi} ({unit})",
                )
            out[i] = v
        return out

    def table(self, name: str) -> Section:
        raw = self._get(name, None)
        if not isinstance(raw, dict):
            raise self._error(name, f"[{self.key(name)}] must be a table")
        return Section(raw, self._source, f"{self.key(name)}.")

    def optional_table(self, name: str) -> Section | None:
        if name not in self._data:
            self._used.add(name)
            return None
        return self.table(name)

    def tables(self, name: str) -> list[Section]:
        raw = self._get(name, None)
        if not isinstance(raw, list) or not all(isinstance(t, dict) for t in raw):
            raise self._error(name, f"[[{self.key(name)}]] must be an array of tables")
        return [Section(t, self._source, f"{self.key(name)}[{i}].") for i, t in enumerate(raw)]

    def done(self) -> None:
        """Reject keys that were not read (typos, wrong unit suffixes)."""
        for name in self._data:
            if name not in self._used:
                close = difflib.get_close_matches(name, sorted(self._used), n=1)
                hint = f" (did you mean {self.key(close[0])}?)" if close else ""
                raise self._error(name, f"unknown key {self.key(name)}{hint}")


# --- vehicle model ---------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Motor:
    """One rotor: position in body FLU (m) and spin direction seen from above."""

    number: int
    x_flu_m: float
    y_flu_m: float
    spin: str  # "cw" or "ccw" seen from above

    @property
    def yaw_sign(self) -> float:
        """Sign of the reaction torque on the body about FLU z per unit ``c_Q w^2``.

        A rotor spinning clockwise seen from above pushes the body counter-clockwise
        (positive about z up): PAPER.md eq. (3) rotors 1 and 2.
        """
        return 1.0 if self.spin == "cw" else -1.0


@dataclass(frozen=True, slots=True)
class ThrustCurve:
    """PX4's normalised thrust ``t`` in [0, 1] against collective thrust in newtons.

    ``T_N = T_max_N * ((1 - k) t + k t^2)`` with ``k = quadratic_factor`` (PX4's
    ``THR_MDL_FAC``). ``k = 0`` when PX4 linearises the ESC response itself.
    """

    max_thrust_N: float
    quadratic_factor: float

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


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """What the controller is told about the vehicle (PAPER.md section II)."""

    name: str
    mass_kg: float
    inertia_kg_m2: Vec3  # diagonal of J, body FLU
    arm_length_m: float
    c_T_N_s2: float  # thrust per rotor = c_T w^2 (N per (rad/s)^2)
    c_Q_N_m_s2: float  # reaction torque per rotor = c_Q w^2 (N m per (rad/s)^2)
    rotor_speed_min_rad_s: float
    rotor_speed_max_rad_s: float
    motor_time_constant_s: float
    motors: tuple[Motor, ...]
    thrust_curve: ThrustCurve

    @property
    def J_kg_m2(self) -> np.ndarray:
        return np.diag(self.inertia_kg_m2)

    @property
    def max_rotor_thrust_N(self) -> float:
        return self.c_T_N_s2 * self.rotor_speed_max_rad_s**2

    @property
    def weight_N(self) -> float:
        return self.mass_kg * GRAVITY_M_S2

    @classmethod
    def from_section(cls, s: Section) -> VehicleParams:
        name = s.string("name")
        mass = s.number("mass_kg", 0.05, 50.0, "kg", lo_open=True)
        inertia = s.vector("inertia_kg_m2", 0.0, 10.0, "kg m^2", lo_open=True)
        arm = s.number("arm_length_m", 0.02, 3.0, "m")
        c_t = s.number("c_T_N_s2", 0.0, 1e-2, "N/(rad/s)^2", lo_open=True)
        c_q = s.number("c_Q_N_m_s2", 0.0, 1e-3, "N m/(rad/s)^2", lo_open=True)
        w_min = s.number("rotor_speed_min_rad_s", 0.0, 5000.0, "rad/s")
        w_max = s.number("rotor_speed_max_rad_s", 10.0, 10000.0, "rad/s")
        if w_max <= w_min:
            raise ConfigError(
                s.source,
                s.key("rotor_speed_max_rad_s"),
                f"{s.key('rotor_speed_max_rad_s')} = {w_max} must exceed "
                f"{s.key('rotor_speed_min_rad_s')} = {w_min} (rad/s)",
            )
        tau_m = s.number("motor_time_constant_s", 0.0, 1.0, "s")
        motors = []
        for m in s.tables("motors"):
            number = m.integer("number", 1, 16)
            x = m.number("x_flu_m", -3.0, 3.0, "m")
            y = m.number("y_flu_m", -3.0, 3.0, "m")
            spin = m.string("spin", ("cw", "ccw"))
            m.done()
            if abs(math.hypot(x, y) - arm) > 0.01 * arm:
                raise ConfigError(
                    s.source,
                    m.key("x_flu_m"),
                    f"motor {number} sits {math.hypot(x, y):.4f} m from the centre "
                    f"but arm_length_m = {arm}; they must agree within 1 %",
                )
            motors.append(Motor(number, x, y, spin))
        numbers = sorted(mm.number for mm in motors)
        if numbers != list(range(1, len(motors) + 1)) or len(motors) != 4:
            raise ConfigError(
                s.source, s.key("motors"), f"expected motors numbered 1..4, got {numbers}"
            )
        motors.sort(key=lambda mm: mm.number)
        tc = s.table("thrust_curve")
        k = tc.number("quadratic_factor", 0.0, 1.0, "1 (PX4 THR_MDL_FAC)")
        tc.done()
        s.done()
        curve = ThrustCurve(max_thrust_N=4.0 * c_t * w_max**2, quadratic_factor=k)
        if curve.max_thrust_N < 1.2 * mass * GRAVITY_M_S2:
            raise ConfigError(
                s.source,
                s.key("rotor_speed_max_rad_s"),
                f"maximum thrust {curve.max_thrust_N:.2f} N (4 c_T w_max^2) is below 1.2 x the "
                f"weight {mass * GRAVITY_M_S2:.2f} N: the vehicle could not fly",
            )
        return cls(
            name=name,
            mass_kg=mass,
            inertia_kg_m2=inertia,
            arm_length_m=arm,
            c_T_N_s2=c_t,
            c_Q_N_m_s2=c_q,
            rotor_speed_min_rad_s=w_min,
            rotor_speed_max_rad_s=w_max,
            motor_time_constant_s=tau_m,
            motors=tuple(motors),
            thrust_curve=curve,
        )


def load_vehicle(path_or_name: str | Path) -> VehicleParams:
    """Load a vehicle model by file path or by name under ``config/vehicles/``."""
    return VehicleParams.from_section(Section.from_file(_resolve(path_or_name, "vehicles")))


# --- gain sets ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PaperGains:
    """Gains of the paper's controller (PAPER.md eqs. (5)-(31), PAPER-NOTES.md §1-3)."""

    k0: Vec3  # K0 = diag(k0): position cost, 1/s
    k: Vec3  # K = diag(k): velocity-error gain, 1/s
    kb: Vec3  # Kb = diag(kb): disturbance observer gain, 1/s
    k_rot: float  # attitude gain of w_d = w_ref - k_rot e_R, 1/s
    k_omega: float  # body-rate error gain of tau_d, 1/s
    k_yaw: float  # w_ref_3 = k_yaw wrap(psi_ref - psi), 1/s
    b_est_max_N: float  # anti-windup bound on each component of b_est
    max_tilt_rad: float
    min_thrust_N: float
    observer_on_ground: bool  # False: freeze the observer while landed
    # True: freeze the observer while the commanded force is tilt- or thrust-limited
    observer_freeze_when_limited: bool = False
    # actuator path: w_ref' in w_d' = w_ref' - k_rot e_R' as a first-order low-passed
    # numerical derivative of w_ref at this cutoff; 0 = off (the paper's R_ref'' = 0)
    omega_ref_rate_lpf_hz: float = 0.0
    omega_ref_rate_max_rad_s2: float = 0.0  # clamp of that derivative per component; 0 = none


@dataclass(frozen=True, slots=True)
class GeometricGains:
    """Gains of the Lee, Leok and McClamroch (CDC 2010) geometric controller."""

    kx: Vec3  # position gain per unit mass, 1/s^2
    kv: Vec3  # velocity gain per unit mass, 1/s
    kR: Vec3  # attitude gain per unit inertia, 1/s^2
    kOmega: Vec3  # body-rate gain per unit inertia, 1/s
    k_rot: float  # rates path: omega_cmd = omega_d - k_rot e_R, 1/s
    max_tilt_rad: float
    min_thrust_N: float
    # actuator path: Omega_d' in Lee's moment as a first-order low-passed numerical
    # derivative of Omega_d at this cutoff; 0 = off (Omega_d' = 0). Matched to the paper's
    # omega_ref_rate_lpf_hz.
    omega_d_rate_lpf_hz: float = 0.0
    omega_d_rate_max_rad_s2: float = 0.0  # clamp of that derivative per component; 0 = none


@dataclass(frozen=True, slots=True)
class GainSet:
    paper: PaperGains
    geometric: GeometricGains


def _paper_gains(s: Section) -> PaperGains:
    g = PaperGains(
        k0=s.vector("k0", 0.0, 50.0, "1/s", lo_open=True),
        k=s.vector("k", 0.0, 100.0, "1/s", lo_open=True),
        kb=s.vector("kb", 0.0, 50.0, "1/s"),
        k_rot=s.number("k_rot", 0.0, 200.0, "1/s", lo_open=True),
        k_omega=s.number("k_omega", 0.0, 500.0, "1/s", lo_open=True),
        k_yaw=s.number("k_yaw", 0.0, 20.0, "1/s"),
        b_est_max_N=s.number("b_est_max_N", 0.0, 1000.0, "N"),
        max_tilt_rad=math.radians(s.number("max_tilt_deg", 1.0, 89.0, "deg")),
        min_thrust_N=s.number("min_thrust_N", 0.0, 1000.0, "N"),
        observer_on_ground=s.boolean("observer_on_ground", False),
        observer_freeze_when_limited=s.boolean("observer_freeze_when_limited", False),
        omega_ref_rate_lpf_hz=s.number("omega_ref_rate_lpf_hz", 0.0, 200.0, "Hz, 0 = off", 0.0),
        omega_ref_rate_max_rad_s2=s.number(
            "omega_ref_rate_max_rad_s2", 0.0, 1.0e4, "rad/s^2, 0 = no clamp", 0.0
        ),
    )
    s.done()
    return g


def _geometric_gains(s: Section) -> GeometricGains:
    g = GeometricGains(
        kx=s.vector("kx", 0.0, 500.0, "1/s^2", lo_open=True),
        kv=s.vector("kv", 0.0, 100.0, "1/s", lo_open=True),
        kR=s.vector("kR", 0.0, 5000.0, "1/s^2", lo_open=True),
        kOmega=s.vector("kOmega", 0.0, 500.0, "1/s", lo_open=True),
        k_rot=s.number("k_rot", 0.0, 200.0, "1/s", lo_open=True),
        max_tilt_rad=math.radians(s.number("max_tilt_deg", 1.0, 89.0, "deg")),
        min_thrust_N=s.number("min_thrust_N", 0.0, 1000.0, "N"),
        omega_d_rate_lpf_hz=s.number("omega_d_rate_lpf_hz", 0.0, 200.0, "Hz, 0 = off", 0.0),
        omega_d_rate_max_rad_s2=s.number(
            "omega_d_rate_max_rad_s2", 0.0, 1.0e4, "rad/s^2, 0 = no clamp", 0.0
        ),
    )
    s.done()
    return g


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
    :func:`matched_geometric_gains` of the paper gains within 1 %.
    """
    s = Section.from_file(_resolve(path_or_name, "gains"))
    paper = _paper_gains(s.table("paper"))
    g = s.table("geometric")
    matched = g.boolean("matched", True)
    geometric = _geometric_gains(g)
    s.done()
    if matched:
        want = matched_geometric_gains(paper)
        for key, value in want.items():
            have = np.asarray(getattr(geometric, key))
            if not np.allclose(have, value, rtol=0.01):
                raise ConfigError(
                    s.source,
                    f"geometric.{key}",
                    f"geometric.{key} = {have.tolist()} does not match the paper gains, which "
                    f"give {np.round(value, 4).tolist()} (see the derivation in the file); "
                    "set geometric.matched = false to tune the baseline independently",
                )
    return GainSet(paper=paper, geometric=geometric)


# --- planner -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PlannerParams:
    """MPC planner settings (PAPER.md eqs. (37)-(39), PAPER-NOTES.md §5).

    Weights are per state ``(p, v, a)``; bounds are per axis ``(x, y, z)`` and symmetric.
    Jerk bounds are hard; the velocity and acceleration bounds are hard too but widened,
    per stage, just enough to contain a jerk-limited recovery from the start state, so a
    start outside them still has a plan (see :mod:`companion.planning.mpc`).
    """

    dt_s: float
    horizon_steps: int
    input_weight: float  # P on jerk
    path_stage_weights: Vec3  # Ls in path mode (Lt = 0)
    waypoint_terminal_weights: Vec3  # Lt in waypoint mode (Ls = 0)
    v_max_m_s: Vec3
    a_max_m_s2: Vec3
    j_max_m_s3: Vec3
    solver_eps_abs: float = 1e-9  # PIQP eps_abs (scaled problem, see planning.mpc)
    solver_eps_rel: float = 1e-9  # PIQP eps_rel
    solver_max_iter: int = 100  # PIQP max_iter
    unconstrained_check: bool = True  # skip PIQP on an axis whose unconstrained optimum is feasible


def load_planner(path_or_name: str | Path = "planner") -> PlannerParams:
    s = Section.from_file(_resolve(path_or_name, ""))
    p = s.table("planner")
    params = PlannerParams(
        dt_s=p.number("dt_s", 0.001, 1.0, "s"),
        horizon_steps=p.integer("horizon_steps", 2, 500),
        input_weight=p.number("input_weight", 0.0, 1e6, "1/(m/s^3)^2", lo_open=True),
        path_stage_weights=p.vector("path_stage_weights", 0.0, 1e9, "per (m, m/s, m/s^2)^2"),
        waypoint_terminal_weights=p.vector(
            "waypoint_terminal_weights", 0.0, 1e9, "per (m, m/s, m/s^2)^2"
        ),
        v_max_m_s=p.vector("v_max_m_s", 0.0, 50.0, "m/s", lo_open=True),
        a_max_m_s2=p.vector("a_max_m_s2", 0.0, 50.0, "m/s^2", lo_open=True),
        j_max_m_s3=p.vector("j_max_m_s3", 0.0, 1000.0, "m/s^3", lo_open=True),
        solver_eps_abs=p.number("solver_eps_abs", 0.0, 1e-2, "1", 1e-9, lo_open=True),
        solver_eps_rel=p.number("solver_eps_rel", 0.0, 1e-2, "1", 1e-9),
        solver_max_iter=p.integer("solver_max_iter", 5, 1000, 100),
        unconstrained_check=p.boolean("unconstrained_check", True),
    )
    for key in ("path_stage_weights", "waypoint_terminal_weights"):
        if getattr(params, key)[0] <= 0.0:
            raise ConfigError(
                s.source,
                p.key(key),
                f"{p.key(key)}[0] = {float(getattr(params, key)[0])!r} is out of range; the "
                "position weight must be > 0 (per m^2), or the planner would ignore its target",
            )
    p.done()
    s.done()
    return params


def _resolve(path_or_name: str | Path, folder: str) -> Path:
    p = Path(path_or_name)
    if p.suffix == ".toml" or p.exists():
        return p
    return CONFIG_DIR / folder / f"{path_or_name}.toml"


# --- estimator -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class EstimatorParams:
    """State estimator settings (``config/estimator.toml``, model in
    :mod:`companion.estimation.estimator`).

    Noise densities are continuous white-noise densities, per axis and isotropic
    (the filter shares one covariance between the three axes): ``X_rthz`` is in
    ``unit/sqrt(Hz)``, so a sampled white noise of standard deviation ``sigma`` at
    ``rate_hz`` has density ``sigma / sqrt(rate_hz)``.
    """

    # inertial filter (mocap + IMU)
    gyro_noise_rad_s_rthz: float  # gyro white noise (attitude random walk)
    gyro_bias_walk_rad_s2_rthz: float  # gyro bias random walk
    accel_noise_m_s2_rthz: float  # accelerometer white noise (velocity random walk)
    accel_bias_walk_m_s3_rthz: float  # accelerometer bias random walk
    # mocap-only filter (no IMU)
    mocap_only_jerk_m_s3_rthz: float  # white jerk of the constant-acceleration model
    mocap_only_angular_accel_rad_s2_rthz: float  # white angular acceleration
    # mocap measurement
    mocap_position_noise_m: float  # 1-sigma per axis
    mocap_attitude_noise_rad: float  # 1-sigma per axis (config: degrees)
    # initial uncertainty
    initial_velocity_std_m_s: float
    initial_accel_std_m_s2: float
    initial_rate_std_rad_s: float
    initial_accel_bias_std_m_s2: float
    initial_gyro_bias_std_rad_s: float
    accel_bias_max_m_s2: float  # clamp of each bias component
    gyro_bias_max_rad_s: float
    # input checks and gating
    quaternion_norm_tolerance: float  # | |q| - 1 | above this: reject
    gyro_max_rad_s: float  # |component| above this: reject the IMU sample
    accel_max_m_s2: float
    gate_sigma: float  # innovation gate, in standard deviations of the 3-D norm
    position_gate_min_m: float  # the gate is never narrower than this
    attitude_gate_min_rad: float  # (config: degrees)
    reset_after_rejections: int  # N consistent consecutive rejections: reset to mocap
    reset_consistency_m: float  # successive rejected innovations must agree this well
    reset_consistency_rad: float  # (config: degrees)
    # timing
    imu_timeout_s: float  # IMU lost (and gap too long to integrate) after this
    imu_history_samples: int  # ring buffer for delay compensation
    max_extrapolation_s: float  # prediction horizon clamp for estimate(t)
    # outputs
    accel_lpf_hz: float  # first-order low-pass on the kinematic acceleration, 0 = off
    rate_lpf_hz: float  # first-order low-pass on the body rate, 0 = off
    # health
    mocap_timeout_s: float  # mocap stale after this (age of the last accepted stamp)
    max_position_std_m: float  # health not ok above this position 1-sigma


def load_estimator(path_or_name: str | Path = "estimator") -> EstimatorParams:
    """Load ``[estimator]`` from ``config/estimator.toml`` (or a path), range-checked."""
    s = Section.from_file(_resolve(path_or_name, ""))
    e = s.table("estimator")
    lpf_a = e.number("accel_lpf_hz", 0.0, 500.0, "Hz, 0 = off")
    lpf_w = e.number("rate_lpf_hz", 0.0, 500.0, "Hz, 0 = off")
    for key, value in (("accel_lpf_hz", lpf_a), ("rate_lpf_hz", lpf_w)):
        if 0.0 < value < 0.1:
            raise ConfigError(
                s.source, e.key(key), f"{e.key(key)} = {value} must be 0 (off) or >= 0.1 (Hz)"
            )
    params = EstimatorParams(
        gyro_noise_rad_s_rthz=e.number(
            "gyro_noise_rad_s_rthz", 0.0, 1.0, "rad/s/sqrt(Hz)", lo_open=True
        ),
        gyro_bias_walk_rad_s2_rthz=e.number(
            "gyro_bias_walk_rad_s2_rthz", 0.0, 1.0, "rad/s^2/sqrt(Hz)", lo_open=True
        ),
        accel_noise_m_s2_rthz=e.number(
            "accel_noise_m_s2_rthz", 0.0, 10.0, "m/s^2/sqrt(Hz)", lo_open=True
        ),
        accel_bias_walk_m_s3_rthz=e.number(
            "accel_bias_walk_m_s3_rthz", 0.0, 10.0, "m/s^3/sqrt(Hz)", lo_open=True
        ),
        mocap_only_jerk_m_s3_rthz=e.number(
            "mocap_only_jerk_m_s3_rthz", 0.0, 1000.0, "m/s^3/sqrt(Hz)", lo_open=True
        ),
        mocap_only_angular_accel_rad_s2_rthz=e.number(
            "mocap_only_angular_accel_rad_s2_rthz", 0.0, 1000.0, "rad/s^2/sqrt(Hz)", lo_open=True
        ),
        mocap_position_noise_m=e.number("mocap_position_noise_m", 0.0, 0.5, "m", lo_open=True),
        mocap_attitude_noise_rad=math.radians(
            e.number("mocap_attitude_noise_deg", 0.0, 30.0, "deg", lo_open=True)
        ),
        initial_velocity_std_m_s=e.number(
            "initial_velocity_std_m_s", 0.0, 100.0, "m/s", lo_open=True
        ),
        initial_accel_std_m_s2=e.number(
            "initial_accel_std_m_s2", 0.0, 100.0, "m/s^2", lo_open=True
        ),
        initial_rate_std_rad_s=e.number(
            "initial_rate_std_rad_s", 0.0, 100.0, "rad/s", lo_open=True
        ),
        initial_accel_bias_std_m_s2=e.number(
            "initial_accel_bias_std_m_s2", 0.0, 10.0, "m/s^2", lo_open=True
        ),
        initial_gyro_bias_std_rad_s=e.number(
            "initial_gyro_bias_std_rad_s", 0.0, 1.0, "rad/s", lo_open=True
        ),
        accel_bias_max_m_s2=e.number("accel_bias_max_m_s2", 0.0, 20.0, "m/s^2", lo_open=True),
        gyro_bias_max_rad_s=e.number("gyro_bias_max_rad_s", 0.0, 2.0, "rad/s", lo_open=True),
        quaternion_norm_tolerance=e.number(
            "quaternion_norm_tolerance", 0.0, 0.1, "1", lo_open=True
        ),
        gyro_max_rad_s=e.number("gyro_max_rad_s", 1.0, 100.0, "rad/s"),
        accel_max_m_s2=e.number("accel_max_m_s2", 10.0, 2000.0, "m/s^2"),
        gate_sigma=e.number("gate_sigma", 1.0, 100.0, "standard deviations"),
        position_gate_min_m=e.number("position_gate_min_m", 0.0, 10.0, "m"),
        attitude_gate_min_rad=math.radians(e.number("attitude_gate_min_deg", 0.0, 180.0, "deg")),
        reset_after_rejections=e.integer("reset_after_rejections", 2, 10000),
        reset_consistency_m=e.number("reset_consistency_m", 0.0, 10.0, "m", lo_open=True),
        reset_consistency_rad=math.radians(
            e.number("reset_consistency_deg", 0.0, 180.0, "deg", lo_open=True)
        ),
        imu_timeout_s=e.number("imu_timeout_s", 0.001, 1.0, "s"),
        imu_history_samples=e.integer("imu_history_samples", 4, 100000),
        max_extrapolation_s=e.number("max_extrapolation_s", 0.0, 2.0, "s"),
        accel_lpf_hz=lpf_a,
        rate_lpf_hz=lpf_w,
        mocap_timeout_s=e.number("mocap_timeout_s", 0.001, 10.0, "s"),
        max_position_std_m=e.number("max_position_std_m", 0.0, 10.0, "m", lo_open=True),
    )
    e.done()
    s.done()
    return params
