"""PX4-like control allocation and ESC map: normalised thrust and torques -> rotor speeds.

What an attitude-rate + thrust setpoint meets on a real PX4 vehicle after the rate
controller (issue "Simulator" item 3):

1. :class:`Mixer` — PX4's ``ControlAllocationPseudoInverse`` with
   ``ControlAllocationSequentialDesaturation`` in its default mode (``MC_AIRMODE = 0``):
   the effectiveness matrix of the rotor layout (vehicle config ``[[motors]]``, docs/paper.md
   eq. (3)) is pseudo-inverted and normalised the way PX4 normalises it, so a normalised
   collective thrust ``t`` puts every motor at ``t``; when motors saturate, thrust is only
   ever reduced, roll and pitch are desaturated next and yaw last (it gets whatever margin
   is left, plus PX4's 15 % overshoot above full output).
2. :class:`EscMap` — per-motor normalised thrust ``c`` in [0, 1] to a rotor speed command.
   The emulated PX4 output stage (``THR_MDL_FAC``) and ESC leave exactly the residual thrust
   curve the companion is told, ``companion.config.ThrustCurve``:
   ``f = f_max ((1 - k) c + k c^2)`` with ``f_max = c_T w_max^2`` and ``k`` its
   ``quadratic_factor``; hence ``w = w_max sqrt((1 - k) c + k c^2)``, never below the idle
   speed ``rotor_speed_min_rad_s`` while armed. A collective thrust ``t`` on all motors then
   gives ``T = ThrustCurve.newtons_from_normalised(t)`` newtons exactly (as long as each
   motor is above idle thrust, ``c >= (w_min / w_max)^2`` for ``k = 0``).

Frames: torques are PX4's body FRD (x forward, y right, z down), normalised to [-1, 1].
Sources: PX4-Autopilot ``src/modules/control_allocator/ControlAllocation/
ControlAllocationPseudoInverse.cpp`` (``updateControlAllocationMatrixScale``,
``normalizeControlAllocationMatrix``) and ``ControlAllocationSequentialDesaturation.cpp``
(``mixAirmodeDisabled``, ``mixYaw``, ``desaturateActuators``, ``computeDesaturationGain``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.config import VehicleParams
from companion.io.px4 import effectiveness_matrix, px4_allocation

#: PX4 ``mixYaw``: yaw may push the outputs 15 % above full scale before thrust is cut.
MINIMUM_YAW_MARGIN = 0.15
#: PX4 ``computeDesaturationGain``: actuators with a smaller mix entry are not used to
#: desaturate (avoids huge gains).
WEAK_EFFECTIVENESS = 0.2
_FLT_EPSILON = float(np.finfo(np.float32).eps)


@dataclass(frozen=True, slots=True)
class MixResult:
    """One allocation: per-motor normalised thrust (clipped to [0, 1]) and what was lost.

    ``saturation_positive[i]`` is True when the torque achieved about FRD axis ``i`` falls
    short of a positive request (PX4 ``control_allocator_status``: unallocated torque
    > 0); ``saturation_negative`` likewise for a negative request. The rate controller
    freezes its integrator in that direction (anti-windup).
    """

    motor_norm: np.ndarray  # (n_motors,), [0, 1], config motor numbering
    torque_allocated_norm_frd: np.ndarray  # (3,)
    thrust_allocated_norm: float
    saturation_positive: tuple[bool, bool, bool]
    saturation_negative: tuple[bool, bool, bool]


__all__ = ["EscMap", "MixResult", "Mixer", "effectiveness_matrix"]


class Mixer:
    """PX4 pseudo-inverse allocation with sequential desaturation, airmode disabled."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self.vehicle = vehicle
        alloc = px4_allocation(vehicle)  # the same normalisation the service sends in
        B, mix_n = alloc.B, alloc.mix_norm
        n = mix_n.shape[0]
        self.scale = alloc.scale
        #: normalised mix matrix (n x 4): motor_norm = mix_n @ (roll, pitch, yaw, -thrust)
        self.mix_norm = mix_n
        #: normalised effectiveness (4 x n): normalised control achieved by motor outputs
        #: (PX4 getAllocatedControl: (B @ outputs) scaled back by the allocation scale)
        self.effectiveness_norm = B * self.scale[:, None]
        #: body torque (N m, FRD) per unit normalised torque, per axis (linear thrust model)
        self.torque_per_unit_frd_N_m = alloc.torque_per_unit_frd_N_m
        self._n = int(n)
        self._cols = [mix_n[:, a].tolist() for a in range(4)]
        self._eff = self.effectiveness_norm.tolist()

    @property
    def n_motors(self) -> int:
        return self._n

    def mix(self, torque_norm_frd: np.ndarray | list[float], thrust_norm: float) -> MixResult:
        """Allocate normalised FRD torques and collective thrust ``thrust_norm`` in [0, 1]."""
        tq = (
            torque_norm_frd.tolist() if isinstance(torque_norm_frd, np.ndarray) else torque_norm_frd
        )
        roll, pitch, yaw = (float(v) for v in tq)
        t = min(1.0, max(0.0, float(thrust_norm)))
        if not (math.isfinite(roll) and math.isfinite(pitch) and math.isfinite(yaw)):
            raise ValueError(f"non-finite mixer torque {torque_norm_frd!r}")
        if not math.isfinite(float(thrust_norm)):
            raise ValueError(f"non-finite mixer thrust {thrust_norm!r}")
        c_r, c_p, c_y, c_t = self._cols
        n = self._n
        # PX4 mixAirmodeDisabled: mix without yaw (control_sp thrust_z = -t)
        sp = [c_r[i] * roll + c_p[i] * pitch - c_t[i] * t for i in range(n)]
        desaturated = False
        if min(sp) < 0.0 or max(sp) > 1.0:
            desaturated = True
            _desaturate(sp, c_t, 0.0, 1.0, increase_only=True)  # only ever reduce thrust
            _desaturate(sp, c_r, 0.0, 1.0)
            _desaturate(sp, c_p, 0.0, 1.0)
        # mixYaw: add yaw, desaturate with it against a 15 % raised ceiling, then cut thrust
        for i in range(n):
            sp[i] += c_y[i] * yaw
        if min(sp) < 0.0 or max(sp) > 1.0:
            desaturated = True
            _desaturate(sp, c_y, 0.0, 1.0 + MINIMUM_YAW_MARGIN)
            _desaturate(sp, c_t, 0.0, 1.0, increase_only=True)
        out = [0.0 if v < 0.0 else (1.0 if v > 1.0 else v) for v in sp]
        if not desaturated:
            # nothing saturated: the allocation is exact (effectiveness_norm @ mix_norm = I)
            return MixResult(
                motor_norm=np.array(out),
                torque_allocated_norm_frd=np.array([roll, pitch, yaw]),
                thrust_allocated_norm=t,
                saturation_positive=(False, False, False),
                saturation_negative=(False, False, False),
            )
        achieved = [sum([row[i] * out[i] for i in range(n)]) for row in self._eff]
        eps = _FLT_EPSILON
        u = (roll - achieved[0], pitch - achieved[1], yaw - achieved[2])
        return MixResult(
            motor_norm=np.array(out),
            torque_allocated_norm_frd=np.array(achieved[0:3]),
            thrust_allocated_norm=-achieved[3],
            saturation_positive=(u[0] > eps, u[1] > eps, u[2] > eps),
            saturation_negative=(u[0] < -eps, u[1] < -eps, u[2] < -eps),
        )


def _desaturation_gain(sp: list[float], vec: list[float], lo: float, hi: float) -> float:
    """PX4 ``computeDesaturationGain``: the shift along ``vec`` that best unsaturates."""
    k_min = 0.0
    k_max = 0.0
    for s, d in zip(sp, vec, strict=True):
        if abs(d) < WEAK_EFFECTIVENESS:
            continue
        if s < lo:
            k = (lo - s) / d
            k_min = min(k_min, k)
            k_max = max(k_max, k)
        if s > hi:
            k = (hi - s) / d
            k_min = min(k_min, k)
            k_max = max(k_max, k)
    return k_min + k_max


def _desaturate(
    sp: list[float], vec: list[float], lo: float, hi: float, *, increase_only: bool = False
) -> None:
    """PX4 ``desaturateActuators`` (in place): a full step, then half of the residual."""
    gain = _desaturation_gain(sp, vec, lo, hi)
    if increase_only and gain < 0.0:
        return
    for i, d in enumerate(vec):
        sp[i] += gain * d
    gain = 0.5 * _desaturation_gain(sp, vec, lo, hi)
    for i, d in enumerate(vec):
        sp[i] += gain * d


class EscMap:
    """Per-motor normalised thrust -> rotor speed command (rad/s); see the module docstring."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self.vehicle = vehicle
        self.k = float(vehicle.thrust_curve.quadratic_factor)
        self.w_min_rad_s = float(vehicle.rotor_speed_min_rad_s)
        self.w_max_rad_s = float(vehicle.rotor_speed_max_rad_s)
        #: thrust of one motor at full output, N (c_T w_max^2)
        self.f_max_N = float(vehicle.c_T_N_s2 * vehicle.rotor_speed_max_rad_s**2)

    def thrust_fraction(self, c: float) -> float:
        """Fraction of ``f_max`` one motor makes at normalised output ``c`` (clipped to [0, 1])."""
        c = min(1.0, max(0.0, c))
        return (1.0 - self.k) * c + self.k * c * c

    def rotor_speed_rad_s(self, motor_norm: np.ndarray, *, armed: bool = True) -> np.ndarray:
        """Rotor speed commands for per-motor outputs; zero when disarmed, idle at least."""
        if not armed:
            return np.zeros(len(motor_norm))
        w_max, w_min, k = self.w_max_rad_s, self.w_min_rad_s, self.k
        out = []
        for c in motor_norm.tolist() if isinstance(motor_norm, np.ndarray) else motor_norm:
            c = 0.0 if c < 0.0 else (1.0 if c > 1.0 else c)
            w = w_max * math.sqrt((1.0 - k) * c + k * c * c)
            out.append(w_min if w < w_min else w)
        return np.array(out)

    def motor_norm_from_thrust_N(self, thrust_N: float) -> float:
        """Inverse of :meth:`thrust_fraction` times ``f_max``: the output giving ``thrust_N``."""
        y = min(1.0, max(0.0, thrust_N / self.f_max_N))
        if self.k < 1e-9:
            return y
        b = 1.0 - self.k
        return (-b + math.sqrt(b * b + 4.0 * self.k * y)) / (2.0 * self.k)
