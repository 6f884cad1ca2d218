"""Typed, immutable values passed between the stages of the control core.

All in the paper's frames (world ENU, body FLU; see :mod:`companion.frames`) and SI
units. Each type has ``is_finite()`` so a shell can reject a bad value where it enters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.frames import Mat3, Quat, Vec3, matrix_to_quat

_ZERO3 = np.zeros(3)


def _finite(*arrays: object) -> bool:
    """Every element finite: a NaN or an infinity makes a sum non-finite (a sum of finite
    values above 1e308 would too, which no state of this project reaches). Called on the hot
    path (each control tick and safety check): the elements are summed as Python floats
    (``tolist``), about 6x cheaper than a numpy reduction per array on these 3- and
    9-element arrays (1.4 against 8.4 us for a state, measured with ``timeit``)."""
    total = 0.0
    for a in arrays:
        arr = a if type(a) is np.ndarray else np.asarray(a, dtype=float)
        total += sum(arr.ravel().tolist())
    return math.isfinite(total)


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Rigid-body state (true or estimated).

    ``R_enu_flu`` is the paper's ``R``; ``a_enu_m_s2`` is the kinematic acceleration
    ``dv/dt`` (not specific force), used by docs/paper.md §2.
    """

    t_s: float
    p_enu_m: Vec3
    v_enu_m_s: Vec3
    R_enu_flu: Mat3
    omega_flu_rad_s: Vec3
    a_enu_m_s2: Vec3 = field(default_factory=lambda: _ZERO3.copy())
    #: the same attitude as a unit quaternion (w, x, y, z), when the source has it (the
    #: estimator does): saves a matrix -> quaternion per log record
    q_enu_flu: Quat | None = None

    def quaternion(self) -> Quat:
        """The attitude ``q_enu_flu`` (w, x, y, z)."""
        return self.q_enu_flu if self.q_enu_flu is not None else matrix_to_quat(self.R_enu_flu)

    def is_finite(self) -> bool:
        return math.isfinite(self.t_s) and _finite(
            self.p_enu_m, self.v_enu_m_s, self.R_enu_flu, self.omega_flu_rad_s, self.a_enu_m_s2
        )


@dataclass(frozen=True, slots=True)
class Reference:
    """Translational reference for the position controller (planner output ``z[1]``, ``u[0]``)."""

    p_enu_m: Vec3
    v_enu_m_s: Vec3 = field(default_factory=lambda: _ZERO3.copy())
    a_enu_m_s2: Vec3 = field(default_factory=lambda: _ZERO3.copy())
    j_enu_m_s3: Vec3 = field(default_factory=lambda: _ZERO3.copy())
    yaw_enu_rad: float = 0.0

    def is_finite(self) -> bool:
        return math.isfinite(self.yaw_enu_rad) and _finite(
            self.p_enu_m, self.v_enu_m_s, self.a_enu_m_s2, self.j_enu_m_s3
        )


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One controller step's result, for both command paths.

    * rates path (PX4 attitude-rate + thrust setpoint): ``thrust_N`` and ``omega_d_flu_rad_s``;
    * actuator path: ``thrust_N`` and ``tau_d_flu_N_m``, then rotor allocation.

    ``R_ref_enu_flu``, ``e_x_enu_m`` and ``b_est_enu_N`` are diagnostics for telemetry and logs.
    """

    thrust_N: float
    omega_d_flu_rad_s: Vec3
    tau_d_flu_N_m: Vec3
    R_ref_enu_flu: Mat3
    e_x_enu_m: Vec3
    b_est_enu_N: Vec3 = field(default_factory=lambda: _ZERO3.copy())

    def is_finite(self) -> bool:
        return math.isfinite(self.thrust_N) and _finite(
            self.omega_d_flu_rad_s,
            self.tau_d_flu_N_m,
            self.R_ref_enu_flu,
            self.e_x_enu_m,
            self.b_est_enu_N,
        )


@dataclass(frozen=True, slots=True)
class RotorCommand:
    """Rotor speed commands, rad/s, in the vehicle's motor numbering (config ``[[motors]]``)."""

    omega_rad_s: Vec3  # shape (n_motors,)

    def is_finite(self) -> bool:
        return _finite(self.omega_rad_s)


@dataclass(frozen=True, slots=True)
class RatesThrustCommand:
    """The ``rates`` path's command: body-rate setpoint (FLU, rad/s) and collective thrust
    (N), before the PX4 boundary (:mod:`companion.io.px4`) turns it into a setpoint."""

    omega_flu_rad_s: Vec3
    thrust_N: float

    def is_finite(self) -> bool:
        return math.isfinite(self.thrust_N) and _finite(self.omega_flu_rad_s)


@dataclass(frozen=True, slots=True)
class AttitudeThrustCommand:
    """An attitude setpoint (``R_enu_flu``) and collective thrust (N): the rates path's
    degraded mode on a slow link, where PX4 closes attitude and rates on board."""

    R_enu_flu: Mat3
    thrust_N: float

    def is_finite(self) -> bool:
        return math.isfinite(self.thrust_N) and _finite(self.R_enu_flu)


@dataclass(frozen=True, slots=True)
class TorqueThrustCommand:
    """The ``actuators`` path's command: body torque (FLU, N m) and collective thrust (N),
    with the rotor speeds (rad/s, motor numbering) the allocation gives for them."""

    tau_flu_N_m: Vec3
    thrust_N: float
    rotor_speeds_rad_s: np.ndarray

    def is_finite(self) -> bool:
        return math.isfinite(self.thrust_N) and _finite(self.tau_flu_N_m, self.rotor_speeds_rad_s)


#: what one control step commands, in the paper's frames and SI units
ControlCommand = RatesThrustCommand | AttitudeThrustCommand | TorqueThrustCommand


@dataclass(frozen=True, slots=True)
class MocapSample:
    """One motion-capture pose, already converted to world ENU / body FLU.

    ``t_s`` is the time the pose was *measured* (sample stamp on the receiver's monotonic
    clock, latency included), not when it arrived.
    """

    t_s: float
    p_enu_m: Vec3
    q_enu_flu: np.ndarray  # (w, x, y, z)

    def is_finite(self) -> bool:
        return math.isfinite(self.t_s) and _finite(self.p_enu_m, self.q_enu_flu)


@dataclass(frozen=True, slots=True)
class ImuSample:
    """Flight-controller IMU sample in body FLU: gyro (rad/s) and specific force (m/s^2).

    Specific force is what an accelerometer measures: ``R^T (a + g e3)`` at rest reads
    ``+g`` on the FLU z axis.
    """

    t_s: float
    omega_flu_rad_s: Vec3
    f_flu_m_s2: Vec3

    def is_finite(self) -> bool:
        return math.isfinite(self.t_s) and _finite(self.omega_flu_rad_s, self.f_flu_m_s2)
