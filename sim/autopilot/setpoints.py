"""The last offboard setpoint the shim received (:class:`OffboardSetpoint`): written by
:mod:`sim.autopilot.handlers`, flown by :mod:`sim.autopilot.cascade`, kept by
:class:`sim.autopilot.vehicle.PX4Vehicle`. A module of its own so that none of those three
imports another for it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.autopilot.position_control import PositionSetpoint


@dataclass
class OffboardSetpoint:
    """The last offboard setpoint (PX4 switches control on the last message type)."""

    kind: str  # "rates", "attitude", "actuators", "motors" or "position"
    t_s: float
    omega_frd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q_ned_frd: np.ndarray | None = None
    thrust_norm: float = 0.0
    #: "actuators" (PX4 1.13 actuator_controls_0): normalised roll, pitch, yaw torque, FRD
    torque_norm_frd: np.ndarray | None = None
    position: PositionSetpoint | None = None
    #: "motors" (PX4 ``actuator_motors`` with ``direct_actuator``): per-motor normalised
    #: output 0..1, config motor numbering (PX4's ``CA_ROTORn`` order)
    motor_norm: np.ndarray | None = None
