"""What the simulator flies: the *true* vehicle, and the interface every physics model shares.

The controller is told :class:`companion.config.VehicleParams`; the simulator flies a
:class:`TrueVehicle` built from it with the paper's mismatches applied (true mass
1.588 kg, inertia 10 % higher than told, centre of gravity off the geometric centre).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from companion.config import VehicleParams
from companion.types import ImuSample, RotorCommand, VehicleState


@dataclass(frozen=True, slots=True)
class TrueVehicle:
    """Physical truth of the simulated vehicle (SI units, body FLU)."""

    nominal: VehicleParams  # rotor geometry, c_T, c_Q and limits are taken as true
    mass_kg: float
    inertia_kg_m2: np.ndarray  # diagonal, about the centre of gravity
    cg_offset_flu_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    motor_time_constant_s: float = 0.05
    motor_efficiency: np.ndarray = field(default_factory=lambda: np.ones(4))  # thrust scale
    rotor_drag_N_s_m: float = 0.0  # linear rotor (induced) drag per rotor, in the rotor plane
    body_drag_N_s_m: np.ndarray = field(default_factory=lambda: np.zeros(3))  # linear, body FLU
    thrust_scale: float = 1.0  # true c_T and c_Q over the told (all rotors)

    @classmethod
    def from_nominal(
        cls,
        nominal: VehicleParams,
        *,
        mass_kg: float | None = None,
        inertia_scale: float = 1.0,
        cg_offset_flu_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
        motor_time_constant_s: float | None = None,
        rotor_drag_N_s_m: float = 0.0,
        body_drag_N_s_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
        thrust_scale: float = 1.0,
    ) -> TrueVehicle:
        return cls(
            nominal=nominal,
            mass_kg=nominal.mass_kg if mass_kg is None else mass_kg,
            inertia_kg_m2=np.asarray(nominal.inertia_kg_m2) * inertia_scale,
            cg_offset_flu_m=np.asarray(cg_offset_flu_m, dtype=float),
            motor_time_constant_s=(
                nominal.motor_time_constant_s
                if motor_time_constant_s is None
                else motor_time_constant_s
            ),
            rotor_drag_N_s_m=rotor_drag_N_s_m,
            body_drag_N_s_m=np.asarray(body_drag_N_s_m, dtype=float),
            thrust_scale=float(thrust_scale),
        )

    @classmethod
    def paper(cls, nominal: VehicleParams) -> TrueVehicle:
        """The paper's experimental conditions (docs/paper.md §6, issue "Simulator")."""
        return cls.from_nominal(
            nominal,
            mass_kg=1.588,
            inertia_scale=1.0 / 0.9,  # the controller is told 10 % low
            cg_offset_flu_m=(0.01, 0.0, 0.0),
            motor_time_constant_s=0.05,
        )

    def with_changes(self, **changes: Any) -> TrueVehicle:
        return replace(self, **changes)


class PhysicsModel(Protocol):
    """What every physics model offers (:class:`sim.ideal.IdealModel`,
    :class:`sim.fdm.JsbsimModel`): ``step(command, dt) -> state``, the IMU, and the setters
    the fault hooks and disturbances use (wind, an external force, a payload, a weak motor)."""

    @property
    def state(self) -> VehicleState: ...

    def reset(self, state: VehicleState, rotor_speeds_rad_s: np.ndarray | None = None) -> None:
        """Start from ``state`` with the rotors at ``rotor_speeds_rad_s`` (default: stopped)."""
        ...

    def resting_state(
        self, x_m: float = 0.0, y_m: float = 0.0, yaw_enu_rad: float = 0.0, t_s: float = 0.0
    ) -> VehicleState:
        """Level, at rest on the ground at ``(x_m, y_m)``, heading ``yaw_enu_rad``."""
        ...

    def step(self, command: RotorCommand, dt_s: float) -> VehicleState:
        """Advance ``dt_s`` with the rotor speed *commands* held (motor lag applies)."""
        ...

    def imu(self) -> ImuSample:
        """Noise-free gyro and specific force at the current time, body FLU."""
        ...

    @property
    def rotor_speeds_rad_s(self) -> np.ndarray:
        """Actual (lagged) rotor speeds."""
        ...

    @property
    def mass_kg(self) -> float:
        """The flown mass, payload included (kg)."""
        ...

    @property
    def wind_enu_m_s(self) -> np.ndarray:
        """The steady wind (world ENU, m/s) acting through the model's drag."""
        ...

    def set_wind_enu_m_s(self, wind_enu_m_s: np.ndarray) -> None: ...

    @property
    def external_force_enu_N(self) -> np.ndarray:
        """An external force at the centre of gravity (world ENU, N)."""
        ...

    def set_external_force_enu_N(self, force_enu_N: np.ndarray) -> None: ...

    def set_payload(self, mass_kg: float, position_flu_m: np.ndarray, *, slot: int = 0) -> None:
        """A point mass (kg) at a body FLU position (m); 0 removes it."""
        ...

    def set_motor_efficiency(self, motor_number: int, efficiency: float) -> None:
        """Motor ``motor_number`` (1-based) delivers ``efficiency`` of its thrust (0: failed)."""
        ...

    def set_supply_scale(self, scale: float) -> None:
        """Every rotor's thrust and torque per speed command times ``scale`` (a battery's
        sag: :class:`sim.scenario.BatteryConditions`), on top of the motor efficiencies."""
        ...
