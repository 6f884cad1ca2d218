"""Scenarios as data (``config/scenarios/*.toml``): start, reference, duration, scoring
window, and the conditions (true vehicle, mocap, IMU, turbulence, seed) shared by every
controller that flies them.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import field, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from companion.config import CONFIG_DIR, VehicleParams
from companion.params import degrees, integer, load, read_field, real, settings, string, vector
from companion.planning.references import FigureEight, Hover, ReferenceSource
from companion.section import RuleError, Section
from sim.disturbances import DisturbanceConfig
from sim.imu_model import ImuErrors
from sim.mocap_model import MocapConfig
from sim.vehicle import TrueVehicle

SCENARIO_DIR = CONFIG_DIR / "scenarios"
T = TypeVar("T")
REFERENCE_KINDS = ("hover", "figure8")


@settings
class ImuConditions:
    """``[imu]``: the IMU samples the service's estimator reads (PX4's HIGHRES_IMU): their
    rate. Their noise and bias are ``[imu_errors]``'s (the sensor PX4's rate loop reads),
    as HIGHRES_IMU carries them: averaged over PX4's integration, less EKF2's bias estimate
    (:data:`sim.imu_model.HIGHRES_AVERAGE_S`, ``inner_bias_fraction``)."""

    rate_hz: float = real(
        10.0, 2000.0, "Hz", doc="what the service requests (companion.toml [mavlink] imu_rate_hz)"
    )
    actuators_rate_hz: float = real(
        10.0, 2000.0, "Hz", doc="... on the actuators path ([mavlink] imu_rate_actuators_hz)"
    )

    def rate_for(self, path: str) -> float:
        return self.actuators_rate_hz if path == "actuators" else self.rate_hz


@settings
class LinkConditions:
    """``[link]``: the MAVLink transport between the service and PX4, one way each
    (lockstep; the full stack has the real one). Default 0: none."""

    setpoint_delay_s: float = real(
        0.0, 0.5, "s", default=0.0, doc="service -> PX4: a setpoint takes effect this late"
    )
    telemetry_delay_s: float = real(
        0.0, 0.5, "s", default=0.0, doc="PX4 -> service: an IMU sample arrives this late"
    )


@settings
class BatteryConditions:
    """``[battery]``: the LiPo's sag. Thrust per unit command falls linearly with the charge
    used, by ``sag_fraction`` over a full pack (``flight_time_s`` of flying); the flight
    starts ``start_used_fraction`` into the pack. Default: no sag."""

    sag_fraction: float = real(0.0, 0.5, "1", default=0.0, doc="thrust lost over a full pack")
    flight_time_s: float = real(1.0, 36000.0, "s", default=600.0, doc="a full pack's flight")
    start_used_fraction: float = real(0.0, 1.0, "1", default=0.0)

    def thrust_scale(self, flown_s: float) -> float:
        """Thrust per command after ``flown_s`` of this flight, relative to a full pack."""
        used = min(1.0, self.start_used_fraction + max(0.0, flown_s) / self.flight_time_s)
        return 1.0 - self.sag_fraction * used


#: the effects a conditions file adds to the told vehicle, by the name that switches each
#: off (:meth:`Conditions.without`, ``--without`` of ``benchmarks.paper`` and ``sim run``)
EFFECTS = (
    "mass_error",
    "inertia_error",
    "cg_offset",
    "motor_lag_error",
    "thrust_error",
    "drag",
    "turbulence",
    "force_noise",
    "mocap_noise",
    "mocap_latency",
    "imu_noise",
    "imu_bias",
    "transport_delay",
    "battery_sag",
)


@settings
class Conditions:
    """What the simulator flies, the same for every controller.

    The declared fields are the ``[vehicle]`` table's (the true vehicle), except ``seed``,
    a top-level key.
    """

    name: str  # the file's stem
    seed: int = integer(0, 2**31 - 1, "1")
    mass_kg: float = real(0.05, 50.0, "kg", lo_open=True)
    inertia_scale: float = real(0.2, 5.0, "1")
    cg_offset_flu_m: tuple[float, float, float] = vector(-0.2, 0.2, "m", as_tuple=True)
    motor_time_constant_s: float = real(0.0, 1.0, "s")
    rotor_drag_N_s_m: float = real(0.0, 10.0, "N s/m")
    body_drag_N_s_m: tuple[float, float, float] = vector(0.0, 10.0, "N s/m", as_tuple=True)
    mocap: MocapConfig  # [mocap]
    imu: ImuConditions  # [imu]
    disturbances: DisturbanceConfig  # [disturbances]
    imu_errors: ImuErrors = field(default_factory=ImuErrors)  # [imu_errors] (optional)
    thrust_coefficient_scale: float = real(
        0.5,
        1.5,
        "1",
        default=1.0,
        doc="true c_T and c_Q over the told (propellers, air density)",
    )
    link: LinkConditions = field(default_factory=LinkConditions)  # [link] (optional)
    battery: BatteryConditions = field(default_factory=BatteryConditions)  # [battery]
    #: the told vehicle (``config/vehicles/<vehicle>.toml``) these conditions describe: its
    #: true mass is absolute, so another vehicle needs its own file ("" = any)
    told_vehicle: str = string(default="")

    def true_vehicle(self, nominal: VehicleParams) -> TrueVehicle:
        if self.told_vehicle and nominal.name != self.told_vehicle:
            raise ValueError(
                f"conditions {self.name!r} describe vehicle {self.told_vehicle!r} (true mass "
                f"{self.mass_kg} kg); vehicle {nominal.name!r} needs its own conditions file "
                f"({SCENARIO_DIR / 'conditions' / (nominal.name + '.toml')}, copied from "
                f"{self.name}.toml with its [vehicle] table changed), passed as --conditions"
            )
        return TrueVehicle.from_nominal(
            nominal,
            mass_kg=self.mass_kg,
            inertia_scale=self.inertia_scale,
            cg_offset_flu_m=self.cg_offset_flu_m,
            motor_time_constant_s=self.motor_time_constant_s,
            rotor_drag_N_s_m=self.rotor_drag_N_s_m,
            body_drag_N_s_m=self.body_drag_N_s_m,
            thrust_scale=self.thrust_coefficient_scale,
        )

    def without(self, effects: Iterable[str], told: VehicleParams) -> Conditions:
        """These conditions with the named :data:`EFFECTS` switched off (the told vehicle's
        value where an effect is a mismatch with it), for error budgets."""
        names = set(effects)
        unknown = names - set(EFFECTS)
        if unknown:
            raise ValueError(f"unknown effect(s) {sorted(unknown)}; known: {', '.join(EFFECTS)}")
        c = self
        if "mass_error" in names:
            c = replace(c, mass_kg=told.mass_kg)
        if "inertia_error" in names:
            c = replace(c, inertia_scale=1.0)
        if "cg_offset" in names:
            c = replace(c, cg_offset_flu_m=(0.0, 0.0, 0.0))
        if "motor_lag_error" in names:
            c = replace(c, motor_time_constant_s=told.motor_time_constant_s)
        if "thrust_error" in names:
            c = replace(c, thrust_coefficient_scale=1.0)
        if "drag" in names:
            c = replace(c, rotor_drag_N_s_m=0.0, body_drag_N_s_m=(0.0, 0.0, 0.0))
        if "turbulence" in names:
            c = replace(c, disturbances=replace(c.disturbances, turbulence=None))
        if "force_noise" in names:
            c = replace(c, disturbances=replace(c.disturbances, force_noise=None))
        if "mocap_noise" in names:
            c = replace(c, mocap=replace(c.mocap, position_noise_m=0.0, attitude_noise_deg=0.0))
        if "mocap_latency" in names:
            c = replace(c, mocap=replace(c.mocap, latency_s=0.0, latency_jitter_s=0.0))
        e = c.imu_errors
        if "imu_noise" in names:
            e = replace(e, gyro_noise_rad_s=0.0, accel_noise_m_s2=0.0)
        if "imu_bias" in names:
            e = replace(
                e,
                gyro_bias_rad_s=0.0,
                gyro_bias_walk_rad_s_rt_s=0.0,
                accel_bias_m_s2=0.0,
                accel_bias_walk_m_s2_rt_s=0.0,
            )
        c = replace(c, imu_errors=e)
        if "transport_delay" in names:
            c = replace(c, link=LinkConditions())
        if "battery_sag" in names:
            c = replace(c, battery=replace(c.battery, sag_fraction=0.0))
        return c

    def with_seed(self, seed: int) -> Conditions:
        return replace(self, seed=int(seed))


def _optional(cls: type[T], s: Section, name: str, default: T) -> T:
    t = s.optional_table(name)
    return default if t is None else load(cls, t)


def _imu_errors(s: Section) -> ImuErrors:
    t = s.optional_table("imu_errors")
    return ImuErrors() if t is None else load(ImuErrors, t)


def load_conditions(path_or_name: str | Path) -> Conditions:
    p = Path(path_or_name)
    if p.suffix != ".toml":
        p = SCENARIO_DIR / "conditions" / f"{path_or_name}.toml"
    s = Section.from_file(p)
    cond = load(
        Conditions,
        s.table("vehicle"),
        name=p.stem,
        seed=read_field(Conditions, s, "seed"),
        told_vehicle=read_field(Conditions, s, "told_vehicle"),
        mocap=MocapConfig.from_section(s.table("mocap")),
        imu=load(ImuConditions, s.table("imu")),
        disturbances=DisturbanceConfig.from_section(s.table("disturbances")),
        imu_errors=_imu_errors(s),
        link=_optional(LinkConditions, s, "link", LinkConditions()),
        battery=_optional(BatteryConditions, s, "battery", BatteryConditions()),
    )
    s.done()
    return cond


def conditions_for(vehicle: str, asked: str | None = None, default: str = "paper") -> str:
    """The conditions a vehicle flies in: ``asked`` if given, else its own file
    (``conditions/<vehicle>.toml``) when there is one, else ``default``."""
    if asked:
        return asked
    return vehicle if (SCENARIO_DIR / "conditions" / f"{vehicle}.toml").exists() else default


def _yaw_enu_deg() -> Any:
    """``yaw_enu_deg`` of ``[start]`` and ``[reference]``: degrees in the file, radians held."""
    return degrees(-360.0, 360.0, key="yaw_enu_deg", default=0.0)


@settings
class _Start:
    """``[start]``: where the vehicle is at t = 0."""

    p_enu_m: np.ndarray = vector(-1e3, 1e3, "m", doc="in the air: z > 0")
    yaw_enu_rad: float = _yaw_enu_deg()


@settings
class _HoverReference:
    """``[reference]`` with ``kind = "hover"``."""

    p_enu_m: np.ndarray = vector(-1e3, 1e3, "m")
    yaw_enu_rad: float = _yaw_enu_deg()


@settings
class _FigureEightReference:
    """``[reference]`` with ``kind = "figure8"``."""

    speed_m_s: float = real(0.0, 10.0, "m/s", lo_open=True)
    center_enu_m: np.ndarray = vector(-1e3, 1e3, "m")
    start_s: float = real(0.0, 3600.0, "s", doc="at most the scenario's duration_s")
    duration_s: float = real(0.0, 3600.0, "s")
    yaw_enu_rad: float = _yaw_enu_deg()


@settings
class Scenario:
    name: str = string()
    conditions: Conditions = string(
        convert=load_conditions, doc="file name: config/scenarios/conditions/<name>.toml"
    )
    duration_s: float = real(0.1, 3600.0, "s")
    score_from_s: float = real(0.0, 3600.0, "s", doc="at most duration_s")
    score_until_s: float = real(
        0.0, 3600.0, "s", doc="from score_from_s to duration_s; default duration_s"
    )
    start_p_enu_m: np.ndarray  # [start]
    start_yaw_enu_rad: float
    reference: ReferenceSource  # [reference]
    reference_kind: str = string(choices=REFERENCE_KINDS, key="kind", doc="[reference] kind")

    def __post_init__(self) -> None:
        if self.start_p_enu_m[2] <= 0.0:
            raise RuleError(self, "start.p_enu_m", lambda k: "scenarios start in the air (z > 0)")

    def with_duration(self, duration_s: float) -> Scenario:
        """A shortened copy (tests): the scoring window is clipped to the new end."""
        return replace(
            self,
            duration_s=duration_s,
            score_until_s=min(self.score_until_s, duration_s),
            score_from_s=min(self.score_from_s, duration_s),
        )


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load ``config/scenarios/NAME.toml`` (or a path)."""
    p = Path(path_or_name)
    if p.suffix != ".toml":
        p = SCENARIO_DIR / f"{path_or_name}.toml"
    s = Section.from_file(p)
    # the scoring window's bounds depend on the duration
    duration = read_field(Scenario, s, "duration_s")
    score_from = read_field(Scenario, s, "score_from_s", hi=duration)
    score_until = read_field(
        Scenario, s, "score_until_s", lo=score_from, hi=duration, default=duration
    )
    start = load(_Start, s.table("start"))
    r = s.table("reference")
    kind = read_field(Scenario, r, "reference_kind")
    reference: ReferenceSource
    if kind == "hover":
        hover = load(_HoverReference, r)
        reference = Hover(hover.p_enu_m, yaw_enu_rad=hover.yaw_enu_rad)
    else:
        start_s = read_field(_FigureEightReference, r, "start_s", hi=duration)
        eight = load(_FigureEightReference, r, start_s=start_s)
        reference = FigureEight(
            eight.speed_m_s,
            eight.center_enu_m,
            start_time_s=eight.start_s,
            duration_s=eight.duration_s,
            yaw_enu_rad=eight.yaw_enu_rad,
        )
    scenario = load(
        Scenario,
        s,
        duration_s=duration,
        score_from_s=score_from,
        score_until_s=score_until,
        start_p_enu_m=start.p_enu_m,
        start_yaw_enu_rad=start.yaw_enu_rad,
        reference=reference,
        reference_kind=kind,
    )
    return scenario


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
