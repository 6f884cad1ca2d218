"""What the simulator flies: the *true* vehicle, and the interface every physics model shares.

The controller is told :class:`companion.config.VehicleParams`; the simulator flies a
:class:`TrueVehicle` built from it with the paper's mismatches applied (true mass
1.588 kg, inertia 10 % higher than told, centre of gravity off the geometric centre).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Protocol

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
        )

    @classmethod
    def paper(cls, nominal: VehicleParams) -> TrueVehicle:
        """The paper's experimental conditions (PAPER-NOTES.md §6, issue "Simulator")."""
        return cls.from_nominal(
            nominal,
            mass_kg=1.588,
            inertia_scale=1.0 / 0.9,  # the controller is told 10 % low
            cg_offset_flu_m=(0.01, 0.0, 0.0),
            motor_time_constant_s=0.05,
        )

    def with_changes(self, **changes: object) -> TrueVehicle:
        return replace(self, **changes)  # type: ignore[arg-type]


class PhysicsModel(Protocol):
    """``step(command, dt) -> state``: shared by the ideal model and the JSBSim model."""

    @property
    def state(self) -> VehicleState: ...

    def reset(self, state: VehicleState) -> None: ...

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
