"""Scenarios as data (``config/scenarios/*.toml``): start, reference, duration, scoring
window, and the conditions (true vehicle, mocap, IMU, turbulence, seed) shared by every
controller that flies them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from companion.config import CONFIG_DIR, ConfigError, Section, VehicleParams
from companion.planning.references import FigureEight, Hover, ReferenceSource
from sim.disturbances import DisturbanceConfig
from sim.mocap_model import MocapConfig
from sim.vehicle import TrueVehicle

SCENARIO_DIR = CONFIG_DIR / "scenarios"


@dataclass(frozen=True, slots=True)
class ImuConditions:
    rate_hz: float
    gyro_noise_rad_s: float
    accel_noise_m_s2: float


@dataclass(frozen=True, slots=True)
class Conditions:
    """What the simulator flies, the same for every controller."""

    name: str
    seed: int
    mass_kg: float
    inertia_scale: float
    cg_offset_flu_m: tuple[float, float, float]
    motor_time_constant_s: float
    rotor_drag_N_s_m: float
    body_drag_N_s_m: tuple[float, float, float]
    mocap: MocapConfig
    imu: ImuConditions
    disturbances: DisturbanceConfig

    def true_vehicle(self, nominal: VehicleParams) -> TrueVehicle:
        return TrueVehicle.from_nominal(
            nominal,
            mass_kg=self.mass_kg,
            inertia_scale=self.inertia_scale,
            cg_offset_flu_m=self.cg_offset_flu_m,
            motor_time_constant_s=self.motor_time_constant_s,
            rotor_drag_N_s_m=self.rotor_drag_N_s_m,
            body_drag_N_s_m=self.body_drag_N_s_m,
        )


def load_conditions(path_or_name: str | Path) -> Conditions:
    p = Path(path_or_name)
    if p.suffix != ".toml":
        p = SCENARIO_DIR / "conditions" / f"{path_or_name}.toml"
    s = Section.from_file(p)
    seed = s.integer("seed", 0, 2**31 - 1)
    v = s.table("vehicle")
    i = s.table("imu")
    cond = Conditions(
        name=p.stem,
        seed=seed,
        mass_kg=v.number("mass_kg", 0.05, 50.0, "kg", lo_open=True),
        inertia_scale=v.number("inertia_scale", 0.2, 5.0, "1"),
        cg_offset_flu_m=tuple(v.vector("cg_offset_flu_m", -0.2, 0.2, "m").tolist()),  # type: ignore[arg-type]
        motor_time_constant_s=v.number("motor_time_constant_s", 0.0, 1.0, "s"),
        rotor_drag_N_s_m=v.number("rotor_drag_N_s_m", 0.0, 10.0, "N s/m"),
        body_drag_N_s_m=tuple(v.vector("body_drag_N_s_m", 0.0, 10.0, "N s/m").tolist()),  # type: ignore[arg-type]
        mocap=MocapConfig.from_section(s.table("mocap")),
        imu=ImuConditions(
            rate_hz=i.number("rate_hz", 10.0, 2000.0, "Hz"),
            gyro_noise_rad_s=i.number("gyro_noise_rad_s", 0.0, 1.0, "rad/s"),
            accel_noise_m_s2=i.number("accel_noise_m_s2", 0.0, 10.0, "m/s^2"),
        ),
        disturbances=DisturbanceConfig.from_section(s.table("disturbances")),
    )
    for sec in (v, i, s):
        sec.done()
    return cond


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    conditions: Conditions
    duration_s: float
    score_from_s: float
    score_until_s: float
    start_p_enu_m: np.ndarray
    start_yaw_enu_rad: float
    reference: ReferenceSource
    reference_kind: str  # "hover" or "figure8"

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
    name = s.string("name")
    conditions = load_conditions(s.string("conditions"))
    duration = s.number("duration_s", 0.1, 3600.0, "s")
    score_from = s.number("score_from_s", 0.0, duration, "s")
    score_until = s.number("score_until_s", score_from, duration, "s", default=duration)
    st = s.table("start")
    start_p = st.vector("p_enu_m", -1e3, 1e3, "m")
    start_yaw = math.radians(st.number("yaw_enu_deg", -360.0, 360.0, "deg", 0.0))
    st.done()
    r = s.table("reference")
    kind = r.string("kind", ("hover", "figure8"))
    yaw = math.radians(r.number("yaw_enu_deg", -360.0, 360.0, "deg", 0.0))
    reference: ReferenceSource
    if kind == "hover":
        reference = Hover(r.vector("p_enu_m", -1e3, 1e3, "m"), yaw_enu_rad=yaw)
    else:
        reference = FigureEight(
            r.number("speed_m_s", 0.0, 10.0, "m/s", lo_open=True),
            r.vector("center_enu_m", -1e3, 1e3, "m"),
            start_time_s=r.number("start_s", 0.0, duration, "s"),
            duration_s=r.number("duration_s", 0.0, 3600.0, "s"),
            yaw_enu_rad=yaw,
        )
    r.done()
    s.done()
    if start_p[2] <= 0.0:
        raise ConfigError(str(p), "start.p_enu_m", "scenarios start in the air (z > 0)")
    return Scenario(
        name=name,
        conditions=conditions,
        duration_s=duration,
        score_from_s=score_from,
        score_until_s=score_until,
        start_p_enu_m=start_p,
        start_yaw_enu_rad=start_yaw,
        reference=reference,
        reference_kind=kind,
    )


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
