"""The PX4 boundary: every conversion between the paper's frames and units and PX4's, pure.

The control core works in world ENU / body FLU, SI units (:mod:`companion.frames`); PX4
and MAVLink in world NED / body FRD, with normalised thrust and motor outputs, and
MAVSDK takes angles in degrees. This module is the one place those meet, used by the
PX4 link (:mod:`companion.io.px4link`), the service and the lockstep simulator:

outgoing
    :class:`Px4Boundary` turns one control step's command (:data:`~companion.types.ControlCommand`,
    SI, paper frames) into the :class:`Setpoint` the PX4 link sends: body rates FLU ->
    FRD, an attitude ``R_enu_flu`` -> ``q_ned_frd``, collective thrust N -> PX4's
    normalised thrust through the vehicle's thrust curve (``THR_MDL_FAC``), body torque
    N m FLU -> PX4 1.13's normalised FRD torque (:func:`px4_allocation`: PX4's allocation
    scale for the vehicle's rotor layout); :func:`attitude_rate_deg` and
    :func:`attitude_deg` give the degrees MAVSDK's ``set_attitude_rate`` /
    ``set_attitude`` take.
incoming
    :func:`q_enu_flu_from_px4` (ATTITUDE_QUATERNION), :func:`imu_from_px4` (HIGHRES_IMU,
    FRD -> FLU), and the checks every sample of PX4's streams passes where it enters
    (fault row 26): :func:`check_imu` (finite, within the sensor's full scale),
    :func:`check_attitude` (finite, unit quaternion), :func:`check_local_position`
    (finite, in a physical range), and per stream a :class:`StreamCheck` (timestamps that
    go backwards or jump, frozen values, counts by reason, how long the stream has
    delivered nothing usable).
mocap to PX4
    :func:`vision_pose_ned` (VISION_POSITION_ESTIMATE: NED position, FRD Euler angles)
    and :func:`odometry_pose_ned` (ODOMETRY: NED position, ``q_ned_frd``).

PX4's motor outputs are *thrust*-linear through ``THR_MDL_FAC`` = k: a motor at output
``u`` makes ``f_max ((1 - k) u + k u^2)`` with ``f_max = c_T w_max^2``, so ``u`` is the
inverse of that at ``f = c_T w^2`` (for k = 0, ``u = (w / w_max)^2``).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from companion import frames
from companion.config import VehicleParams
from companion.frames import Quat, Vec3
from companion.types import (
    AttitudeThrustCommand,
    ControlCommand,
    ImuSample,
    MocapSample,
    RatesThrustCommand,
    TorqueThrustCommand,
)

_ZERO3 = np.zeros(3)
_NO_MOTORS = np.zeros(0)
_isfinite = math.isfinite
_Q_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


class SetpointKind(enum.StrEnum):
    """Which offboard setpoint a :class:`Setpoint` is (and which MAVLink message)."""

    RATES = "rates"  # SET_ATTITUDE_TARGET: body rates + thrust (type_mask 128)
    ATTITUDE = "attitude"  # SET_ATTITUDE_TARGET: attitude + thrust, rates ignored
    #: SET_ACTUATOR_CONTROL_TARGET group 0 as PX4 1.13 reads it (actuator_controls_0):
    #: normalised roll, pitch, yaw torque (FRD, -1..1) and thrust (0..1) into its mixer;
    #: on PX4's Zenoh bridge (1.17+) the same values as vehicle_torque_setpoint +
    #: vehicle_thrust_setpoint (offboard ``thrust_and_torque``)
    ACTUATORS = "actuators"
    #: per-motor outputs, PX4's ``actuator_motors`` (offboard ``direct_actuator``, Zenoh
    #: bridge only): each motor's thrust as a fraction of its maximum, 0..1
    MOTORS = "motors"


@dataclass(frozen=True, slots=True)
class Setpoint:
    """What the PX4 link sends, in PX4's frames and units; fields a kind does not use
    are zero (identity for ``q_ned_frd``)."""

    kind: SetpointKind
    thrust_norm: float  # PX4 normalised collective thrust, 0..1 (RATES, ATTITUDE)
    omega_frd_rad_s: Vec3  # body-rate setpoint, FRD (RATES)
    q_ned_frd: Quat  # attitude setpoint (ATTITUDE), (w, x, y, z)
    torque_norm_frd: Vec3  # PX4's normalised torque, FRD, -1..1 (ACTUATORS, MOTORS)
    #: each motor's thrust / its maximum, 0..1, in the vehicle's motor order (MOTORS;
    #: empty for the other kinds): PX4's ``actuator_motors.control``, thrust-linear (PX4's
    #: output module applies ``THR_MDL_FAC``: ``mixer_module/functions/FunctionMotors.hpp``)
    motors_norm: np.ndarray = field(default_factory=lambda: _NO_MOTORS)  # shared, never written

    def is_finite(self) -> bool:
        # a NaN or an infinity anywhere makes the sum non-finite (cheaper than np.isfinite
        # per array; the values here are bounded far below 1e308)
        total = (
            self.thrust_norm
            + float(self.omega_frd_rad_s.sum())
            + float(self.q_ned_frd.sum())
            + float(self.torque_norm_frd.sum())
            + float(self.motors_norm.sum())
        )
        return math.isfinite(total)

    def replace_values(
        self,
        omega_frd_rad_s: Vec3,
        thrust_norm: float,
        torque_norm_frd: Vec3,
        motors_norm: np.ndarray | None = None,
    ) -> Setpoint:
        """The same setpoint with clamped values (:class:`companion.service.safety.OutputGuard`)."""
        return Setpoint(
            self.kind,
            thrust_norm,
            omega_frd_rad_s,
            self.q_ned_frd,
            torque_norm_frd,
            self.motors_norm if motors_norm is None else motors_norm,
        )


def effectiveness_matrix(vehicle: VehicleParams) -> np.ndarray:
    """Physical effectiveness ``B`` (4 x n): rows roll, pitch, yaw torque in body FRD (N m)
    and thrust along FRD z (N, negative up), per unit normalised motor thrust (``f_max``).

    A rotor at FLU ``(x, y, 0)`` with thrust ``f`` along FLU +z gives the FLU torque
    ``(y f, -x f, yaw_sign (c_Q / c_T) f)`` (docs/paper.md eqs. (3)-(4)), converted to FRD.
    """
    f_max = vehicle.c_T_N_s2 * vehicle.rotor_speed_max_rad_s**2
    kappa = vehicle.c_Q_N_m_s2 / vehicle.c_T_N_s2
    B = np.zeros((4, len(vehicle.motors)))
    for i, m in enumerate(vehicle.motors):
        tau_flu = np.array([m.y_flu_m, -m.x_flu_m, m.yaw_sign * kappa])
        B[0:3, i] = frames.flu_to_frd(tau_flu) * f_max
        B[3, i] = -f_max
    return B


@dataclass(frozen=True)
class Px4Allocation:
    """PX4's normalised control allocation for a rotor layout."""

    B: np.ndarray  # physical effectiveness (4 x n), :func:`effectiveness_matrix`
    scale: np.ndarray  # (roll, pitch, yaw, thrust) allocation scale
    mix_norm: np.ndarray  # n x 4: motor outputs = mix_norm @ (roll, pitch, yaw, -thrust)
    torque_per_unit_frd_N_m: np.ndarray  # body torque per unit normalised torque, per axis


def px4_allocation(vehicle: VehicleParams) -> Px4Allocation:
    """PX4's pseudo-inverse allocation, normalised as PX4 normalises it (``control_allocator``
    ``ControlAllocationPseudoInverse::updateControlAllocationMatrixScale`` and
    ``normalizeControlAllocationMatrix``; PX4 1.13's MultirotorMixer geometry files are
    normalised the same way for symmetric layouts): a normalised roll torque of 1 puts the
    most effective motors at full differential output. The torque a normalised command
    means is ``torque_per_unit_frd_N_m`` (linear thrust model)."""
    B = effectiveness_matrix(vehicle)
    mix = np.linalg.pinv(B)  # n x 4, columns roll, pitch, yaw, thrust_z
    nz_roll = int(np.sum(np.abs(mix[:, 0]) > 1e-3))
    nz_pitch = int(np.sum(np.abs(mix[:, 1]) > 1e-3))
    roll_scale = math.sqrt(float(mix[:, 0] @ mix[:, 0]) / (nz_roll / 2.0)) if nz_roll else 1.0
    pitch_scale = math.sqrt(float(mix[:, 1] @ mix[:, 1]) / (nz_pitch / 2.0)) if nz_pitch else 1.0
    rp_scale = max(roll_scale, pitch_scale)
    yaw_scale = float(mix[:, 2].max())
    nz_thrust = int(np.sum(np.abs(mix[:, 3]) > np.finfo(np.float32).eps))
    thrust_scale = float(np.abs(mix[:, 3]).sum()) / nz_thrust
    scale = np.array([rp_scale, rp_scale, yaw_scale, thrust_scale])
    mix_n = mix / scale
    mix_n[np.abs(mix_n) < 1e-3] = 0.0
    per_unit = np.array([float(B[a] @ mix_n[:, a]) for a in range(3)], dtype=float)
    return Px4Allocation(B, scale, mix_n, per_unit)


def motor_outputs(vehicle: VehicleParams, omega_rad_s: np.ndarray) -> np.ndarray:
    """PX4's ``actuator_motors.control`` for rotor speeds (rad/s, the vehicle's motor
    order): each motor's thrust over its maximum, ``c_T w^2 / (c_T w_max^2)``, clipped to
    0..1. PX4's ``control_allocator`` publishes thrust-linear values there too; its output
    module maps them through ``THR_MDL_FAC`` to the ESC command
    (``src/lib/mixer_module/functions/FunctionMotors.hpp`` ``updateValues``, main and
    release/1.18), so the thrust model is PX4's to apply, not ours. The rotor speeds are
    the allocation of the paper's eq. (4) (:class:`companion.control.allocation.Allocator`,
    the inverse of :func:`effectiveness_matrix`, with its saturation priorities)."""
    w_max = vehicle.rotor_speed_max_rad_s
    u: np.ndarray = np.clip((np.asarray(omega_rad_s, dtype=float) / w_max) ** 2, 0.0, 1.0)
    return u


class Px4Boundary:
    """Outgoing conversions for one vehicle (its thrust curve and rotor limits).

    ``motors``: torque + thrust commands become per-motor :data:`SetpointKind.MOTORS`
    setpoints (``[control] command_path = "motors"``), else :data:`SetpointKind.ACTUATORS`."""

    def __init__(self, vehicle: VehicleParams, *, motors: bool = False) -> None:
        self.vehicle = vehicle
        self.motors = motors
        self._curve = vehicle.thrust_curve
        self._w_max = vehicle.rotor_speed_max_rad_s
        self._torque_per_unit_frd: Vec3 = px4_allocation(vehicle).torque_per_unit_frd_N_m

    def thrust_norm(self, thrust_N: float) -> float:
        """PX4's normalised collective thrust (0..1) for ``thrust_N`` newtons."""
        return self._curve.normalised_from_newtons(thrust_N)

    def torque_norm_frd(self, tau_flu_N_m: Vec3) -> Vec3:
        """PX4's normalised torque (FRD) for a body torque (FLU, N m); not clipped (the
        output guard clamps it to -1..1)."""
        return frames.flu_to_frd(np.asarray(tau_flu_N_m, dtype=float)) / self._torque_per_unit_frd

    def setpoint(self, command: ControlCommand) -> Setpoint:
        """The setpoint that flies ``command`` (see the module docstring)."""
        if isinstance(command, RatesThrustCommand):
            return Setpoint(
                SetpointKind.RATES,
                self.thrust_norm(command.thrust_N),
                frames.flu_to_frd(command.omega_flu_rad_s),
                _Q_IDENTITY,
                _ZERO3,
            )
        if isinstance(command, TorqueThrustCommand):
            if self.motors:
                return Setpoint(
                    SetpointKind.MOTORS,
                    self.thrust_norm(command.thrust_N),
                    _ZERO3,
                    _Q_IDENTITY,
                    self.torque_norm_frd(command.tau_flu_N_m),
                    motor_outputs(self.vehicle, command.rotor_speeds_rad_s),
                )
            return Setpoint(
                SetpointKind.ACTUATORS,
                self.thrust_norm(command.thrust_N),
                _ZERO3,
                _Q_IDENTITY,
                self.torque_norm_frd(command.tau_flu_N_m),
            )
        if isinstance(command, AttitudeThrustCommand):
            R_ned_frd = frames.R_ned_frd_from_R_enu_flu(command.R_enu_flu)
            return Setpoint(
                SetpointKind.ATTITUDE,
                self.thrust_norm(command.thrust_N),
                _ZERO3,
                frames.matrix_to_quat(R_ned_frd),
                _ZERO3,
            )
        raise TypeError(f"not a control command: {command!r}")


#: the first PX4 release with the Zenoh module (``src/modules/zenoh``) in its default builds
ZENOH_MIN_PX4 = (1, 17, 0)


def actuator_path_refusal(
    command_path: str,
    px4_version: tuple[int, int, int] | None,
    link: str = "mavlink",
    nonpx4_test_mode: bool = False,
) -> str:
    """Why ``command_path`` cannot fly this PX4 over ``link`` ("" when it can).

    Zenoh: every path needs PX4 1.17 or newer (:data:`ZENOH_MIN_PX4`; an unknown version is
    not refused here): ``actuators`` is PX4's ``thrust_and_torque`` offboard
    (``vehicle_torque_setpoint`` + ``vehicle_thrust_setpoint``), ``motors`` its
    ``direct_actuator`` (``actuator_motors``).

    MAVLink: ``motors`` has no MAVLink message at all, and no PX4 engages ``actuators``:
    PX4 1.14 removed SET_ACTUATOR_CONTROL_TARGET (PX4-Autopilot #20837), and PX4 1.13's
    receiver (``mavlink_receiver.cpp`` ``handle_message_set_actuator_control_target``)
    publishes an ``offboard_control_mode`` with no flag set, which that era's commander
    (``Commander::offboard_control_update``) never counts as the offboard signal, so
    Offboard is refused on it. ``nonpx4_test_mode`` (``debug.nonpx4_actuator_path``): the
    simulator's non-PX4 test mode flies it on its 1.13 (or when the version is unknown)."""
    v = "unknown" if px4_version is None else ".".join(str(x) for x in px4_version)
    if link == "zenoh":
        if px4_version is not None and px4_version < ZENOH_MIN_PX4:
            return (
                f'px4.link = "zenoh" needs PX4 1.17 or newer (this PX4 is {v}): older '
                'releases ship no Zenoh module (src/modules/zenoh); use px4.link = "mavlink"'
            )
        return ""
    if command_path == "motors":
        return (
            'control.command_path = "motors" (per-motor outputs, PX4\'s actuator_motors) '
            "has no MAVLink message: it needs PX4's Zenoh bridge, "
            'px4.link = "zenoh" (PX4 1.17 or newer)'
        )
    if command_path != "actuators":
        return ""
    if px4_version is not None and px4_version >= (1, 14, 0):
        return (
            f'control.command_path = "actuators" cannot fly this PX4 over MAVLink (this PX4 '
            f"is {v}): PX4 1.14 removed SET_ACTUATOR_CONTROL_TARGET; use px4.link = "
            '"zenoh" (torque and thrust through PX4\'s Zenoh bridge, PX4 1.17 or newer) or '
            'command_path = "rates"'
        )
    if nonpx4_test_mode:
        return ""
    return (
        f'control.command_path = "actuators" cannot fly this PX4 over MAVLink (this PX4 is '
        f"{v}): no PX4 engages it (PX4 1.13 publishes no offboard_control_mode flag for "
        "SET_ACTUATOR_CONTROL_TARGET, so its commander never sees an offboard signal; 1.14 "
        'removed the message); use px4.link = "zenoh" on PX4 1.17 or newer, or '
        'command_path = "rates" (debug.nonpx4_actuator_path is the simulator\'s non-PX4 '
        "test mode only)"
    )


# --- what MAVSDK takes -------------------------------------------------------------------


def attitude_rate_deg(sp: Setpoint) -> tuple[float, float, float, float]:
    """``(roll, pitch, yaw)`` body rates in deg/s (FRD) and the thrust of a RATES setpoint,
    in the order of MAVSDK's ``AttitudeRate``."""
    w = sp.omega_frd_rad_s
    return (
        math.degrees(float(w[0])),
        math.degrees(float(w[1])),
        math.degrees(float(w[2])),
        float(sp.thrust_norm),
    )


def attitude_deg(sp: Setpoint) -> tuple[float, float, float, float]:
    """``(roll, pitch, yaw)`` in deg (z-y-x Euler angles of ``q_ned_frd``) and the thrust
    of an ATTITUDE setpoint, in the order of MAVSDK's ``Attitude``."""
    roll, pitch, yaw = frames.euler_zyx_from_quat(sp.q_ned_frd)
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw), float(sp.thrust_norm)


# --- incoming ----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Px4Attitude:
    """PX4's attitude estimate in the paper's frames: ``q_enu_flu`` (w, x, y, z); ``t_s``
    its arrival (receiver monotonic)."""

    t_s: float
    q_enu_flu: Quat


def q_enu_flu_from_px4(q_ned_frd: Quat) -> Quat:
    """PX4's attitude (ATTITUDE_QUATERNION, NED / FRD, (w, x, y, z)) in the paper's frames."""
    return frames.quat_enu_flu_from_quat_ned_frd(q_ned_frd)


class ImuReject(ValueError):
    """A sample of PX4's telemetry that must not be used; ``reason`` is a counter key
    (``non_finite``, ``out_of_range``, ``quaternion_norm``, and :class:`StreamCheck`'s).
    The name is historical: every stream's checks raise it."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


#: the name for what it is
Px4DataReject = ImuReject


def check_imu(
    gyro_frd_rad_s: tuple[float, float, float],
    accel_frd_m_s2: tuple[float, float, float],
    gyro_max_rad_s: float = math.inf,
    accel_max_m_s2: float = math.inf,
) -> None:
    """HIGHRES_IMU's values as MAVSDK hands them over (``Telemetry.Imu``: PX4's FRD gyro
    in rad/s and specific force in m/s^2, no unit conversion in MAVSDK's
    ``process_imu_reading_ned``). :class:`ImuReject` for a non-finite value (PX4 divides
    ``delta_velocity`` by its ``dt``, ``streams/HIGHRES_IMU.hpp``) or a component beyond
    the sensor's full scale (a saturated or corrupt reading, which the estimator would
    integrate)."""
    gx, gy, gz = gyro_frd_rad_s
    ax, ay, az = accel_frd_m_s2
    if not (
        _isfinite(gx)
        and _isfinite(gy)
        and _isfinite(gz)
        and _isfinite(ax)
        and _isfinite(ay)
        and _isfinite(az)
    ):
        raise ImuReject("non_finite", f"IMU gyro {gyro_frd_rad_s} accel {accel_frd_m_s2}")
    if max(abs(gx), abs(gy), abs(gz)) > gyro_max_rad_s:
        raise ImuReject("out_of_range", f"IMU gyro {gyro_frd_rad_s} beyond {gyro_max_rad_s} rad/s")
    if max(abs(ax), abs(ay), abs(az)) > accel_max_m_s2:
        raise ImuReject("out_of_range", f"IMU accel {accel_frd_m_s2} beyond {accel_max_m_s2} m/s^2")


def imu_from_px4(
    t_s: float,
    gyro_frd_rad_s: tuple[float, float, float],
    accel_frd_m_s2: tuple[float, float, float],
    gyro_max_rad_s: float = math.inf,
    accel_max_m_s2: float = math.inf,
) -> ImuSample:
    """A HIGHRES_IMU sample (FRD gyro and specific force) in body FLU, stamped ``t_s``
    (:func:`companion.frames.frd_to_flu`, on the floats MAVSDK gives: 100 times a second),
    after :func:`check_imu`."""
    check_imu(gyro_frd_rad_s, accel_frd_m_s2, gyro_max_rad_s, accel_max_m_s2)
    gx, gy, gz = gyro_frd_rad_s
    ax, ay, az = accel_frd_m_s2
    return ImuSample(t_s, np.array((gx, -gy, -gz)), np.array((ax, -ay, -az)))


def check_attitude(q_ned_frd: tuple[float, float, float, float], norm_tolerance: float) -> None:
    """ATTITUDE_QUATERNION's ``q`` (w, x, y, z; MAVSDK copies q1..q4 unchanged,
    ``process_attitude_quaternion``): :class:`ImuReject` when not finite or when its norm is
    off 1 by more than ``norm_tolerance`` (PX4 publishes EKF2's normalised quaternion as
    float32, ``streams/ATTITUDE_QUATERNION.hpp``: off by ~1e-7; a norm far from 1 is not an
    attitude, and normalising it would hide the fault)."""
    w, x, y, z = q_ned_frd
    n2 = w * w + x * x + y * y + z * z
    if not _isfinite(n2):
        raise ImuReject("non_finite", f"attitude quaternion {q_ned_frd}")
    if abs(math.sqrt(n2) - 1.0) > norm_tolerance:
        raise ImuReject(
            "quaternion_norm",
            f"attitude quaternion {q_ned_frd}: norm {math.sqrt(n2):.4g} is not 1 "
            f"(+- {norm_tolerance:g})",
        )


def check_local_position(
    p_ned_m: tuple[float, float, float],
    v_ned_m_s: tuple[float, float, float],
    position_max_m: float,
    velocity_max_m_s: float,
) -> None:
    """LOCAL_POSITION_NED (MAVSDK's ``PositionVelocityNed``: x y z, vx vy vz unchanged and
    *without* the message's ``time_boot_ms``, ``process_position_velocity_ned``):
    :class:`ImuReject` when not finite or beyond a physical range (``position_max_m`` from
    the EKF origin, ``velocity_max_m_s`` per axis)."""
    vals = (*p_ned_m, *v_ned_m_s)
    if not all(_isfinite(v) for v in vals):
        raise ImuReject("non_finite", f"local position {p_ned_m} velocity {v_ned_m_s}")
    if max(abs(p_ned_m[0]), abs(p_ned_m[1]), abs(p_ned_m[2])) > position_max_m:
        raise ImuReject("out_of_range", f"local position {p_ned_m} beyond {position_max_m:g} m")
    if max(abs(v_ned_m_s[0]), abs(v_ned_m_s[1]), abs(v_ned_m_s[2])) > velocity_max_m_s:
        raise ImuReject(
            "out_of_range", f"local velocity {v_ned_m_s} beyond {velocity_max_m_s:g} m/s"
        )


@dataclass(frozen=True, slots=True)
class Px4LocalPosition:
    """PX4's EKF2 local position (LOCAL_POSITION_NED: world NED, m and m/s); ``t_s`` its
    arrival (receiver monotonic: MAVSDK drops the message's stamp)."""

    t_s: float
    p_ned_m: Vec3
    v_ned_m_s: Vec3


# --- the per-stream ingest checks ----------------------------------------------------------

#: :meth:`StampGate.check` verdicts besides a reject reason
STAMP_OK = ""
STAMP_RESTART = "restart"  # the sender's boot time went back to near zero: it rebooted
STAMP_REANCHOR = "reanchor"  # a new time base, confirmed by consecutive samples: accepted


@dataclass(frozen=True, slots=True)
class StampLimits:
    """What :class:`StampGate` accepts (``[mavlink] px4_stamp_*``)."""

    #: a sample whose stamp advanced this much more than its arrival did: ``time_jump``
    max_jump_s: float = 0.5
    #: this many consecutive rejected samples that agree with each other: a new time base
    confirm_samples: int = 10
    #: boot time back by more than 1 s to at most the silence before it plus this: a reboot
    reboot_margin_s: float = 1.0

    def __post_init__(self) -> None:
        if not (self.max_jump_s > 0.0 and self.confirm_samples >= 1 and self.reboot_margin_s >= 0):
            raise ValueError(f"StampLimits: bad limits {self!r}")


class StampGate:
    """Checks a stream's sender stamps (PX4 boot time, s) against their arrival times (the
    receiver's monotonic clock, s): PX4 stamps HIGHRES_IMU with the sample's boot time
    (``time_usec = imu.timestamp_sample``) and ATTITUDE_QUATERNION / LOCAL_POSITION_NED with
    ``time_boot_ms`` (``streams/*.hpp``), and sends each only when its uORB topic updated:
    the stamps of one stream only go forward, by about the time between arrivals.

    Against the last accepted sample (the reference), a sample is

    * accepted (:data:`STAMP_OK`) when its stamp advanced, by at most ``max_jump_s`` more
      than its arrival did (a link loss advances both alike; jitter and a released backlog
      advance the stamp *less*);
    * ``stamp_repeated`` (no advance), ``time_backwards``, ``time_jump``: rejected;
    * :data:`STAMP_RESTART` when the stamp went back by more than 1 s to at most the
      silence before it plus ``reboot_margin_s`` (a rebooted PX4 counts from zero again);
      a step back in a long flight is not taken for a reboot;
    * :data:`STAMP_REANCHOR` (accepted, the caller re-maps its clock) after
      ``confirm_samples`` consecutive rejected samples that agree with each other: the
      sender's clock stepped for good, and the stream is followed again instead of being
      lost. A single glitched stamp never re-anchors (the next good sample agrees with
      the reference), nor do stamps that never advance.
    """

    def __init__(self, limits: StampLimits | None = None) -> None:
        self.limits = limits or StampLimits()
        self._ref: tuple[float, float] | None = None  # (stamp, arrival) last accepted
        self._cand: tuple[float, float] | None = None  # last rejected
        self._run = 0  # consecutive rejected samples agreeing with each other
        self.restarts = 0
        self.reanchors = 0

    def reset(self) -> None:
        self._ref = self._cand = None
        self._run = 0

    def _consistent(self, a: tuple[float, float], stamp_s: float, arrival_s: float) -> bool:
        ds = stamp_s - a[0]
        return ds > 0.0 and ds - (arrival_s - a[1]) <= self.limits.max_jump_s

    def check(self, stamp_s: float, arrival_s: float) -> str:
        """:data:`STAMP_OK`, :data:`STAMP_RESTART`, :data:`STAMP_REANCHOR` (accepted) or
        the reason the sample is rejected."""
        ref = self._ref
        if ref is None or self._consistent(ref, stamp_s, arrival_s):
            self._ref, self._cand, self._run = (stamp_s, arrival_s), None, 0
            return STAMP_OK
        ds = stamp_s - ref[0]
        if ds < -1.0 and stamp_s <= (arrival_s - ref[1]) + self.limits.reboot_margin_s:
            self._ref, self._cand, self._run = (stamp_s, arrival_s), None, 0
            self.restarts += 1
            return STAMP_RESTART
        cand = self._cand
        self._run = (
            self._run + 1 if cand is not None and self._consistent(cand, stamp_s, arrival_s) else 1
        )
        self._cand = (stamp_s, arrival_s)
        if self._run >= self.limits.confirm_samples:
            self._ref, self._cand, self._run = (stamp_s, arrival_s), None, 0
            self.reanchors += 1
            return STAMP_REANCHOR
        if ds == 0.0:
            return "stamp_repeated"
        return "time_backwards" if ds < 0.0 else "time_jump"


class StreamCheck:
    """One PX4 stream's ingest bookkeeping (pure; the caller serialises the calls): the
    :class:`StampGate` (``None``: a stream without stamps), the frozen check, the counts of
    rejected samples by reason, and how long the stream has delivered only rejected
    samples (:meth:`bad_for_s`).

    *Frozen*: a sample whose values equal the previous sample's to the last bit, while
    ``moving`` (the caller knows the vehicle flies). A real IMU or EKF output in flight
    never repeats all its values exactly (sensor noise, vibration); on the ground a
    noise-free simulator at rest can, so the check runs only while moving, as the mocap's
    frozen check does (:class:`companion.service.safety.FrozenMocapDetector`)."""

    def __init__(self, name: str, stamps: StampLimits | None = None) -> None:
        self.name = name
        self.gate = None if stamps is None else StampGate(stamps)
        self.accepted = 0
        self.rejected: dict[str, int] = {}
        self.last_reason = ""
        self._last_values: tuple[float, ...] | None = None
        self._last_ok_s = -math.inf
        self._last_reject_s = -math.inf

    def reject(self, reason: str, arrival_s: float) -> str:
        """Count a rejected sample (a value check's reason, or :meth:`admit`'s)."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self.last_reason = reason
        self._last_reject_s = arrival_s
        return reason

    def admit(
        self,
        values: tuple[float, ...],
        stamp_s: float | None,
        arrival_s: float,
        *,
        moving: bool,
    ) -> str:
        """After the value checks passed: the stamp and frozen checks. Returns
        :data:`STAMP_OK`, :data:`STAMP_RESTART` or :data:`STAMP_REANCHOR` when the sample is
        accepted (counted), else the reason it was rejected (counted)."""
        previous, self._last_values = self._last_values, values
        verdict = STAMP_OK
        if self.gate is not None and stamp_s is not None:
            verdict = self.gate.check(stamp_s, arrival_s)
            if verdict not in (STAMP_OK, STAMP_RESTART, STAMP_REANCHOR):
                return self.reject(verdict, arrival_s)
        if moving and verdict == STAMP_OK and values == previous:
            return self.reject("frozen", arrival_s)
        self.accepted += 1
        self._last_ok_s = arrival_s
        return verdict

    def bad_for_s(self, now_s: float) -> float:
        """How long (s) the stream has delivered only rejected samples: ``now_s`` minus the
        last accepted sample's arrival when a rejection came after it (``inf`` when nothing
        was ever accepted), else 0."""
        if self._last_reject_s > self._last_ok_s:
            return now_s - self._last_ok_s
        return 0.0

    def counts(self) -> dict[str, int]:
        return dict(self.rejected)


# --- mocap to PX4 --------------------------------------------------------------------------


def vision_pose_ned(sample: MocapSample) -> tuple[Vec3, tuple[float, float, float]]:
    """VISION_POSITION_ESTIMATE's content: position NED (m) and the body's FRD attitude as
    z-y-x Euler angles ``(roll, pitch, yaw)`` (rad)."""
    q_ned_frd = frames.quat_ned_frd_from_quat_enu_flu(sample.q_enu_flu)
    return frames.enu_to_ned(sample.p_enu_m), frames.euler_zyx_from_quat(q_ned_frd)


def odometry_pose_ned(sample: MocapSample) -> tuple[Vec3, Quat]:
    """ODOMETRY's pose (MAV_FRAME_MOCAP_NED): position NED (m) and ``q_ned_frd``."""
    return frames.enu_to_ned(sample.p_enu_m), frames.quat_ned_frd_from_quat_enu_flu(
        sample.q_enu_flu
    )
