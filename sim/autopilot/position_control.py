"""PX4's multicopter position controller (``mc_pos_control/PositionControl``), in Python.

P on position, PID on velocity, acceleration to a thrust vector through the hover thrust,
then thrust vector and yaw to an attitude setpoint, as PX4 v1.14 does it
(``PositionControl::_positionControl``, ``_velocityControl``, ``_accelerationControl``,
``ControlMath::limitTilt`` and ``bodyzToAttitude``). World NED, body FRD, SI units;
thrust is PX4's normalised collective thrust (``MPC_THR_HOVER`` holds the weight).

PX4's NaN convention is kept: a setpoint component that is NaN does not act, so a position
setpoint with NaN velocity is a pure position hold, NaN position with a velocity is velocity
control, and so on (SET_POSITION_TARGET_LOCAL_NED's ignore bits become NaNs).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from companion.config import GRAVITY_M_S2
from companion.frames import Quat, Vec3, matrix_to_quat

_NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True, slots=True)
class MpcParams:
    """PX4 ``MPC_*`` parameters (v1.14 defaults)."""

    xy_p: float = 0.95  # MPC_XY_P, 1/s
    z_p: float = 1.0  # MPC_Z_P, 1/s
    xy_vel_p: float = 1.8  # MPC_XY_VEL_P_ACC, 1/s
    xy_vel_i: float = 0.4  # MPC_XY_VEL_I_ACC, 1/s^2
    xy_vel_d: float = 0.2  # MPC_XY_VEL_D_ACC
    z_vel_p: float = 4.0  # MPC_Z_VEL_P_ACC, 1/s
    z_vel_i: float = 2.0  # MPC_Z_VEL_I_ACC, 1/s^2
    z_vel_d: float = 0.0  # MPC_Z_VEL_D_ACC
    xy_vel_max_m_s: float = 12.0  # MPC_XY_VEL_MAX
    z_vel_max_up_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    z_vel_max_dn_m_s: float = 1.5  # MPC_Z_VEL_MAX_DN
    tilt_max_rad: float = math.radians(45.0)  # MPC_TILTMAX_AIR
    thr_min: float = 0.12  # MPC_THR_MIN
    thr_max: float = 1.0  # MPC_THR_MAX
    thr_xy_margin: float = 0.3  # MPC_THR_XY_MARG
    thr_hover: float = 0.5  # MPC_THR_HOVER


#: PX4 parameter name -> :class:`MpcParams` field, for ``[px4_cascade]`` gain tables (the
#: gains of PX4's src/modules/mc_pos_control/multicopter_position_control_gain_params.c,
#: which McPosControl passes to PositionControl::setPositionGains / setVelocityGains)
MPC_PARAM_FIELDS = {
    "MPC_XY_P": "xy_p",
    "MPC_Z_P": "z_p",
    "MPC_XY_VEL_P_ACC": "xy_vel_p",
    "MPC_XY_VEL_I_ACC": "xy_vel_i",
    "MPC_XY_VEL_D_ACC": "xy_vel_d",
    "MPC_Z_VEL_P_ACC": "z_vel_p",
    "MPC_Z_VEL_I_ACC": "z_vel_i",
    "MPC_Z_VEL_D_ACC": "z_vel_d",
}


def mpc_params(base: MpcParams, values: Iterable[tuple[str, float]]) -> MpcParams:
    """``base`` with PX4 ``MPC_*`` parameters set by name (a gain file's ``[px4_cascade]``)."""
    changes = {}
    for name, value in values:
        if name not in MPC_PARAM_FIELDS:
            raise ValueError(f"{name} is not one of {', '.join(MPC_PARAM_FIELDS)}")
        changes[MPC_PARAM_FIELDS[name]] = float(value)
    return replace(base, **changes)


@dataclass(frozen=True, slots=True)
class PositionSetpoint:
    """A local setpoint (NED); NaN components are not controlled (PX4 convention)."""

    p_ned_m: tuple[float, float, float] = _NAN3
    v_ned_m_s: tuple[float, float, float] = _NAN3
    a_ned_m_s2: tuple[float, float, float] = _NAN3
    yaw_rad: float = math.nan  # NED yaw; NaN holds the current heading
    yawspeed_rad_s: float = math.nan


@dataclass(frozen=True, slots=True)
class AttitudeThrust:
    """Controller output: attitude setpoint ``q_ned_frd`` and collective thrust (0..1)."""

    q_ned_frd: Quat
    thrust_norm: float
    yawspeed_ff_rad_s: float
    thrust_ned: Vec3  # PX4's thrust vector setpoint (normalised)


def _constrain_xy(v0: np.ndarray, v1: np.ndarray, vmax: float) -> np.ndarray:
    """``ControlMath::constrainXY``: keep ``v0`` (the position part) and add as much of
    ``v1`` (the feed-forward part) as fits in a circle of radius ``vmax``."""
    s = np.asarray(v0 + v1, dtype=float)
    if float(np.hypot(*s)) <= vmax:
        return s
    n0 = float(np.hypot(*v0))
    if n0 >= vmax:
        return np.asarray(v0 / n0 * vmax, dtype=float)
    if float(np.hypot(*v1)) < 1e-6:
        return v0
    # largest t with |v0 + t v1| = vmax
    a = float(v1 @ v1)
    b = 2.0 * float(v0 @ v1)
    c = float(v0 @ v0) - vmax * vmax
    t = (-b + math.sqrt(max(0.0, b * b - 4.0 * a * c))) / (2.0 * a)
    return np.asarray(v0 + t * v1, dtype=float)


def limit_tilt(body_z: np.ndarray, max_angle_rad: float) -> np.ndarray:
    """``ControlMath::limitTilt``: tilt the unit vector ``body_z`` (the FRD body z axis in
    NED, i.e. opposite to the thrust) at most ``max_angle_rad`` away from NED down."""
    world = np.array([0.0, 0.0, 1.0])
    dot = float(np.clip(body_z @ world, -1.0, 1.0))
    angle = min(math.acos(dot), max_angle_rad)
    rejection = body_z - dot * world
    n = float(np.linalg.norm(rejection))
    if n < 1e-7:
        rejection = np.array([1.0, 0.0, 0.0])
        n = 1.0
    return np.asarray(math.cos(angle) * world + math.sin(angle) * rejection / n, dtype=float)


def bodyz_to_attitude(body_z_ned: np.ndarray, yaw_rad: float) -> Quat:
    """``ControlMath::bodyzToAttitude``: attitude ``q_ned_frd`` whose FRD z axis is
    ``body_z_ned`` (the direction *opposite* to the thrust) with heading ``yaw_rad``."""
    z = np.asarray(body_z_ned, dtype=float)
    n = float(np.linalg.norm(z))
    z = np.array([0.0, 0.0, 1.0]) if n < 1e-6 else z / n
    y_c = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    x = np.cross(y_c, z)
    if z[2] < 0.0:
        x = -x  # keep the nose to the front while upside down
    if abs(z[2]) < 1e-6:
        x = np.array([0.0, 0.0, 1.0])
    x = x / float(np.linalg.norm(x))
    y = np.cross(z, x)
    return matrix_to_quat(np.column_stack([x, y, z]))


@dataclass
class PositionController:
    """PX4's cascade. Call :meth:`update` at the controller rate (PX4: 50-250 Hz)."""

    params: MpcParams = field(default_factory=MpcParams)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.vel_int_ned = np.zeros(3)
        self.vel_sp_ned = np.zeros(3)
        self.acc_sp_ned = np.zeros(3)
        self.thr_sp_ned = np.array([0.0, 0.0, -self.params.thr_hover])

    def set_params(self, params: MpcParams) -> None:
        """New gains; the hover-thrust change is absorbed by the integrator as PX4 does
        (``PositionControl::updateHoverThrust``)."""
        old, new = self.params.thr_hover, params.thr_hover
        if new > 1e-6 and abs(new - old) > 1e-9:
            g = GRAVITY_M_S2
            self.vel_int_ned[2] += (self.acc_sp_ned[2] - g) * old / new + g - self.acc_sp_ned[2]
        self.params = params

    def update(
        self,
        sp: PositionSetpoint,
        p_ned_m: Vec3,
        v_ned_m_s: Vec3,
        a_ned_m_s2: Vec3,
        yaw_rad: float,
        dt_s: float,
    ) -> AttitudeThrust:
        P = self.params
        g = GRAVITY_M_S2
        pos_sp = np.array(sp.p_ned_m, dtype=float)
        vel_ff = np.array(sp.v_ned_m_s, dtype=float)
        acc_ff = np.array(sp.a_ned_m_s2, dtype=float)
        pos = np.asarray(p_ned_m, dtype=float)
        vel = np.asarray(v_ned_m_s, dtype=float)
        vel_dot = np.asarray(a_ned_m_s2, dtype=float)

        # --- position: P, then limits (PositionControl::_positionControl)
        gain_p = np.array([P.xy_p, P.xy_p, P.z_p])
        vel_sp_pos = (pos_sp - pos) * gain_p
        vel_sp = np.where(np.isnan(vel_ff), vel_sp_pos, vel_ff + np.nan_to_num(vel_sp_pos))
        vel_sp_pos0 = np.nan_to_num(vel_sp_pos)
        if not np.isnan(vel_sp[0]):
            ff_xy = np.nan_to_num(vel_sp[:2] - vel_sp_pos0[:2])
            vel_sp[:2] = _constrain_xy(vel_sp_pos0[:2], ff_xy, P.xy_vel_max_m_s)
        vel_sp[2] = min(max(vel_sp[2], -P.z_vel_max_up_m_s), P.z_vel_max_dn_m_s)

        # --- velocity: PID (PositionControl::_velocityControl)
        gain_vp = np.array([P.xy_vel_p, P.xy_vel_p, P.z_vel_p])
        gain_vi = np.array([P.xy_vel_i, P.xy_vel_i, P.z_vel_i])
        gain_vd = np.array([P.xy_vel_d, P.xy_vel_d, P.z_vel_d])
        vel_err = vel_sp - vel
        acc_vel = vel_err * gain_vp + self.vel_int_ned - vel_dot * gain_vd
        acc_sp = np.where(np.isnan(acc_ff), acc_vel, acc_ff + np.nan_to_num(acc_vel))
        acc_sp = np.where(np.isnan(acc_sp), 0.0, acc_sp)

        # --- acceleration to thrust (PositionControl::_accelerationControl)
        body_z = np.array([-acc_sp[0], -acc_sp[1], g])
        body_z /= float(np.linalg.norm(body_z))
        body_z = limit_tilt(body_z, P.tilt_max_rad)
        collective = acc_sp[2] * (P.thr_hover / g) - P.thr_hover
        collective /= float(body_z[2])
        collective = min(collective, -P.thr_min)
        thr_sp = body_z * collective

        # vertical anti-windup
        if (thr_sp[2] >= -P.thr_min and vel_err[2] >= 0.0) or (
            thr_sp[2] <= -P.thr_max and vel_err[2] <= 0.0
        ):
            vel_err[2] = 0.0
        # prioritise vertical thrust, keep a horizontal margin
        thr_xy_norm = float(np.hypot(thr_sp[0], thr_sp[1]))
        thr_max2 = P.thr_max * P.thr_max
        allocated_xy = min(thr_xy_norm, P.thr_xy_margin)
        thr_sp[2] = max(thr_sp[2], -math.sqrt(max(0.0, thr_max2 - allocated_xy**2)))
        thr_max_xy = math.sqrt(max(0.0, thr_max2 - thr_sp[2] ** 2))
        if thr_xy_norm > thr_max_xy:
            thr_sp[:2] = thr_sp[:2] / thr_xy_norm * thr_max_xy
        # horizontal tracking anti-windup (Rundqwist)
        acc_xy_produced = thr_sp[:2] * (g / P.thr_hover)
        arw_gain = 2.0 / P.xy_vel_p
        acc_xy = acc_sp[:2]
        acc_limited = (
            acc_xy_produced if acc_xy @ acc_xy > acc_xy_produced @ acc_xy_produced else acc_xy
        )
        vel_err[:2] = vel_err[:2] - arw_gain * (acc_xy - acc_limited)
        vel_err = np.where(np.isnan(vel_err), 0.0, vel_err)
        self.vel_int_ned = self.vel_int_ned + vel_err * gain_vi * dt_s
        self.vel_int_ned[2] = math.copysign(min(abs(self.vel_int_ned[2]), g), self.vel_int_ned[2])

        self.vel_sp_ned = vel_sp
        self.acc_sp_ned = acc_sp
        self.thr_sp_ned = thr_sp
        yaw_sp = sp.yaw_rad if math.isfinite(sp.yaw_rad) else yaw_rad
        yawspeed = sp.yawspeed_rad_s if math.isfinite(sp.yawspeed_rad_s) else 0.0
        q = bodyz_to_attitude(-thr_sp, yaw_sp)
        return AttitudeThrust(
            q_ned_frd=q,
            thrust_norm=float(np.linalg.norm(thr_sp)),
            yawspeed_ff_rad_s=yawspeed,
            thrust_ned=thr_sp.copy(),
        )

    def limit_thrust_during_landing(
        self, out: AttitudeThrust, ground_contact: bool, maybe_landed: bool, yaw_rad: float
    ) -> AttitudeThrust:
        """PX4 ``MulticopterPositionControl::limit_thrust_during_landing``
        (``src/modules/mc_pos_control/MulticopterPositionControl.cpp``): on ground
        contact no horizontal thrust (and the horizontal integral reset: the controller
        does not know about the overwrite); maybe landed, no thrust at all (all integrals
        reset), "this will help to decide if we are actually landed or not"."""
        thr = out.thrust_ned.copy()
        if ground_contact:
            thr[:2] = 0.0
            self.vel_int_ned[:2] = 0.0
        if maybe_landed:
            thr[:] = 0.0
            self.vel_int_ned[:] = 0.0
        self.thr_sp_ned = thr
        # a zero thrust vector holds the attitude level (ControlMath::bodyzToAttitude)
        q = bodyz_to_attitude(-thr if np.any(thr) else np.array([0.0, 0.0, 1.0]), yaw_rad)
        return AttitudeThrust(q, float(np.linalg.norm(thr)), out.yawspeed_ff_rad_s, thr)
