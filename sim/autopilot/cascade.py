"""The shim's controllers (:class:`ControlCascade`, a part of
:class:`sim.autopilot.vehicle.PX4Vehicle`) and which of them each mode and offboard
setpoint runs.

What it emulates:

* PX4's multicopter cascade: position control (``MPC_*``,
  :class:`sim.autopilot.position_control.PositionController`, as ``mc_pos_control``) ->
  attitude control (``mc_att_control``) -> rate control (``MC_*``, by the "Simulator"
  issue, :mod:`sim.autopilot.rate_control`) -> rotor speeds;
* offboard setpoints flown by kind: body rates + thrust into the rate loop, attitude +
  thrust into the attitude loop, position / velocity / acceleration into position
  control, per-motor actuator commands straight to the ESCs (``THR_MDL_FAC`` curve);
* the modes' setpoints (:func:`mode_entry`, at
  :meth:`~sim.autopilot.vehicle.PX4Vehicle.enter_mode`) into position control: Hold and
  Position hold where they began, Takeoff climbs at
  ``MPC_TKO_SPEED`` and holds ``MIS_TAKEOFF_ALT`` above its start, Land descends at
  ``MPC_LAND_SPEED`` (PX4's "Descend" without a valid position); landed, outside Takeoff,
  the rate loop runs at zero thrust.

The cascade reads its vehicle through :class:`CascadeVehicle` (mode, setpoints, estimate,
land detector), not through the vehicle's class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from companion.config import VehicleParams
from companion.frames import enu_to_ned
from sim.autopilot.ekf import PositionEstimate
from sim.autopilot.modes import FlightMode, LandDetector
from sim.autopilot.params import ParamSpec, ParamStore
from sim.autopilot.position_control import (
    AttitudeThrust,
    MpcParams,
    PositionController,
    PositionSetpoint,
)
from sim.autopilot.setpoints import OffboardSetpoint
from sim.autopilot.settings import AutopilotConfig
from sim.vehicle import PhysicsModel


class CascadeVehicle(Protocol):
    """What :class:`ControlCascade` reads of its vehicle (and the mode setpoint it moves
    on, ``hold_sp``); :class:`sim.autopilot.vehicle.PX4Vehicle` is one."""

    config: AutopilotConfig
    told: VehicleParams
    params: ParamStore
    physics: PhysicsModel
    land_detector: LandDetector
    armed: bool
    mode: FlightMode
    sp: OffboardSetpoint | None
    hold_sp: PositionSetpoint | None
    rtl_target_ned: tuple[float, float, float] | None
    takeoff_target_z_ned: float

    @property
    def estimate(self) -> PositionEstimate: ...

    def enter_mode(self, mode: FlightMode) -> None: ...

    def climb_rate_control(self) -> tuple[bool, bool]: ...


# --- inner loop (PX4 rate / attitude control, by the "Simulator" issue) ----------------------


def make_inner_loop(name: str, told: VehicleParams) -> tuple[Any, Any, Any]:
    """(params, AttitudeController, RateController) from ``sim.autopilot.rate_control``."""
    from sim.autopilot import rate_control as rc

    params = rc.load_rate_control_params(name, vehicle=told)
    return params, rc.AttitudeController(params), rc.RateController(params, told)


def register_inner_loop_params(params: ParamStore, rc_params: Any) -> None:
    """PX4's MC_* names for the inner-loop gains (PARAM protocol), current values as
    defaults (rate limits in deg/s, as PX4 has them)."""
    from sim.autopilot import rate_control as rc

    for name, default, lo, hi in rc.px4_param_specs(rc_params):
        params.register(ParamSpec(name, default, lo, hi, unit="PX4 MC_*"))


def mpc_params(params: ParamStore) -> MpcParams:
    p = params.get
    return MpcParams(
        xy_p=p("MPC_XY_P"),
        z_p=p("MPC_Z_P"),
        xy_vel_p=p("MPC_XY_VEL_P_ACC"),
        xy_vel_i=p("MPC_XY_VEL_I_ACC"),
        xy_vel_d=p("MPC_XY_VEL_D_ACC"),
        z_vel_p=p("MPC_Z_VEL_P_ACC"),
        z_vel_i=p("MPC_Z_VEL_I_ACC"),
        z_vel_d=p("MPC_Z_VEL_D_ACC"),
        xy_vel_max_m_s=p("MPC_XY_VEL_MAX"),
        z_vel_max_up_m_s=p("MPC_Z_VEL_MAX_UP"),
        z_vel_max_dn_m_s=p("MPC_Z_VEL_MAX_DN"),
        tilt_max_rad=math.radians(p("MPC_TILTMAX_AIR")),
        thr_min=p("MPC_THR_MIN"),
        thr_max=p("MPC_THR_MAX"),
        thr_xy_margin=p("MPC_THR_XY_MARG"),
        thr_hover=p("MPC_THR_HOVER"),
    )


class ControlCascade:
    """The position, attitude and rate controllers and the ESC map of the
    vehicle it belongs to, and what they last commanded (``thrust_cmd``, which
    the land detector and the battery read; ``att_sp``, which ATTITUDE_TARGET reports).
    Reads the vehicle's mode, setpoints, estimate and land detector."""

    def __init__(self, vehicle: CascadeVehicle, inner_loop: tuple[Any, Any, Any]) -> None:
        self.vehicle = vehicle
        self.rc_params, self.att_ctrl, self.rate_ctrl = inner_loop
        self.pos_ctrl = PositionController(mpc_params(vehicle.params))
        config = vehicle.config
        self._mpc_every = max(1, round(config.physics_rate_hz / config.position_control_rate_hz))

    def reset(self) -> None:
        """At every boot: controllers and their last outputs start over."""
        self.pos_ctrl.reset()
        self.att_sp = _AttitudeSetpointOut()
        self.thrust_cmd = 0.0
        self._ticks = 0  # physics ticks since boot: position control runs every _mpc_every
        self._last_att: AttitudeThrust | None = None
        self.pos_ctrl_needs_reset = False
        self.reset_inner_loop()

    # --- parameters -------------------------------------------------------------------

    def set_mpc_params(self) -> None:
        """An MPC_* parameter changed."""
        self.pos_ctrl.set_params(mpc_params(self.vehicle.params))

    def set_inner_loop_param(self, name: str, value: float) -> None:
        """An MC_* parameter changed."""
        from sim.autopilot import rate_control as rc

        # new gains: new controllers (the integrator restarts, as after a PX4 reboot)
        self.rc_params = rc.apply_px4_param(self.rc_params, name, value)
        self.att_ctrl, self.rate_ctrl = self._rebuild_inner_loop()

    def _rebuild_inner_loop(self) -> tuple[Any, Any]:
        from sim.autopilot import rate_control as rc

        told = self.vehicle.told
        return rc.AttitudeController(self.rc_params), rc.RateController(self.rc_params, told)

    def reset_inner_loop(self) -> None:
        for ctrl in (self.att_ctrl, self.rate_ctrl):
            reset = getattr(ctrl, "reset", None)
            if reset is not None:
                reset()

    # --- control ---------------------------------------------------------------------------

    def rotor_speeds(
        self,
        now_s: float,
        dt_s: float,
        R: np.ndarray,
        q: np.ndarray,
        omega_frd: np.ndarray,
        p_ned: np.ndarray,
        v_ned: np.ndarray,
        a_ned: np.ndarray,
    ) -> np.ndarray:
        """Rotor speed commands (rad/s) for this period (one call per physics tick)."""
        omega_cmd = self._control(now_s, dt_s, R, q, omega_frd, p_ned, v_ned, a_ned)
        self._ticks += 1
        return omega_cmd

    def _control(
        self,
        now_s: float,
        dt_s: float,
        R: np.ndarray,
        q: np.ndarray,
        omega_frd: np.ndarray,
        p_ned: np.ndarray,
        v_ned: np.ndarray,
        a_ned: np.ndarray,
    ) -> np.ndarray:
        """Rotor speed commands (rad/s) for this period."""
        v = self.vehicle
        if not v.armed:
            self.thrust_cmd = 0.0
            return np.zeros(4)
        landed = v.land_detector.landed
        sp = v.sp
        if v.mode is FlightMode.OFFBOARD and sp is not None:
            if sp.kind == "actuators" and sp.torque_norm_frd is not None:
                return self._mixed(sp.torque_norm_frd, sp.thrust_norm)
            if sp.kind == "motors" and sp.motor_norm is not None:
                return self.direct_motors(sp.motor_norm)
            if sp.kind == "rates":
                self.att_sp = _AttitudeSetpointOut(None, sp.omega_frd_rad_s, sp.thrust_norm, 128)
                return self._rates(sp.omega_frd_rad_s, sp.thrust_norm, omega_frd, dt_s, landed)
            if sp.kind == "attitude" and sp.q_ned_frd is not None:
                return self._attitude_ctrl(
                    sp.q_ned_frd, sp.thrust_norm, q, omega_frd, dt_s, landed, sp.omega_frd_rad_s
                )
            if sp.kind == "position" and sp.position is not None:
                return self._position(sp.position, R, q, omega_frd, dt_s, landed)
        # the modes: Hold, Position, Altitude, Stabilized, Return, Land, Descend, Takeoff
        if landed and v.mode is not FlightMode.TAKEOFF:
            self.pos_ctrl.reset()
            return self._rates(np.zeros(3), 0.0, omega_frd, dt_s, True)
        if v.mode is FlightMode.STAB:
            # Stabilized with centred sticks: level at the current heading, the throttle
            # stick's centre (MPC_THR_HOVER); nothing holds position or altitude
            yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
            q_level = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
            hover = v.params.get("MPC_THR_HOVER")
            return self._attitude_ctrl(q_level, hover, q, omega_frd, dt_s, landed)
        if v.mode is FlightMode.RTL and v.rtl_target_ned is not None and v.hold_sp is not None:
            v.hold_sp = _rtl_setpoint(v.hold_sp, v.rtl_target_ned, v.estimate.p_ned_m, v)
        hsp = v.hold_sp
        if hsp is None:
            v.enter_mode(v.mode)
            hsp = v.hold_sp
        assert hsp is not None
        if v.mode is FlightMode.TAKEOFF:
            # climb at MPC_TKO_SPEED, then hold the takeoff altitude
            dz = v.takeoff_target_z_ned - float(v.estimate.p_ned_m[2])
            if dz > -0.5:
                hsp = replace(hsp, p_ned_m=(hsp.p_ned_m[0], hsp.p_ned_m[1], v.takeoff_target_z_ned))
        if v.mode is FlightMode.DESCEND or (v.mode is FlightMode.LAND and not v.estimate.valid):
            # PX4 "Descend": no horizontal position, level attitude, vertical speed from the
            # height estimate (EKF2 keeps height aided by the barometer: the true vertical
            # velocity here, where the horizontal estimate has drifted away)
            hsp = PositionSetpoint(
                v_ned_m_s=(math.nan, math.nan, v.params.get("MPC_LAND_SPEED")),
                a_ned_m_s2=(0.0, 0.0, math.nan),
                yaw_rad=hsp.yaw_rad,
            )
            v_descend = np.array([0.0, 0.0, float(v_ned[2])])
            return self._position(hsp, R, q, omega_frd, dt_s, landed, v_descend)
        return self._position(hsp, R, q, omega_frd, dt_s, landed)

    def _rates(
        self, omega_sp: np.ndarray, thrust: float, omega_frd: np.ndarray, dt_s: float, landed: bool
    ) -> np.ndarray:
        self.thrust_cmd = thrust
        cmd = self.rate_ctrl.update(omega_sp, thrust, omega_frd, dt_s, landed=landed)
        return np.asarray(cmd.omega_rad_s, dtype=float)

    def _attitude_ctrl(
        self,
        q_sp: np.ndarray,
        thrust: float,
        q: np.ndarray,
        omega_frd: np.ndarray,
        dt_s: float,
        landed: bool,
        body_rate_ff_frd: np.ndarray | None = None,
        yawspeed_ff_rad_s: float = math.nan,
    ) -> np.ndarray:
        """AttitudeController (PX4 mc_att_control) then the rate loop. ``body_rate_ff_frd``:
        the non-ignored body rates of SET_ATTITUDE_TARGET; ``yawspeed_ff_rad_s``: a yaw rate
        about world down (position control's yaw-rate setpoint)."""
        omega_sp = np.asarray(
            self.att_ctrl.update(q_sp, q, yawspeed_sp_rad_s=yawspeed_ff_rad_s), dtype=float
        )
        if body_rate_ff_frd is not None:
            omega_sp = omega_sp + body_rate_ff_frd
        self.att_sp = _AttitudeSetpointOut(q_sp, omega_sp, thrust, 0)
        return self._rates(omega_sp, thrust, omega_frd, dt_s, landed)

    def _position(
        self,
        sp: PositionSetpoint,
        R: np.ndarray,
        q: np.ndarray,
        omega_frd: np.ndarray,
        dt_s: float,
        landed: bool,
        v_ned_override: np.ndarray | None = None,
    ) -> np.ndarray:
        v = self.vehicle
        if self.pos_ctrl_needs_reset:
            self.pos_ctrl_needs_reset = False
            self._last_att = None
        if self._last_att is None or self._ticks % self._mpc_every == 0:
            est = v.estimate
            s = v.physics.state
            yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
            self._last_att = self.pos_ctrl.update(
                sp,
                est.p_ned_m,
                est.v_ned_m_s if v_ned_override is None else v_ned_override,
                enu_to_ned(s.a_enu_m_s2),
                yaw,
                dt_s * self._mpc_every,
            )
        ld = v.land_detector
        # PX4 mc_pos_control lets a landing settle: ground contact, no horizontal thrust;
        # maybe landed, no thrust. Only while descending: PX4's takeoff handling
        # (TakeoffHandling, "smooth takeoff") lifts these limits when a climb is asked for,
        # which the shim does not model otherwise
        if (ld.ground_contact or ld.maybe_landed) and v.climb_rate_control()[1]:
            yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
            self._last_att = self.pos_ctrl.limit_thrust_during_landing(
                self._last_att, ld.ground_contact, ld.maybe_landed, yaw
            )
        out = self._last_att
        yawspeed = out.yawspeed_ff_rad_s if out.yawspeed_ff_rad_s != 0.0 else math.nan
        return self._attitude_ctrl(
            out.q_ned_frd, out.thrust_norm, q, omega_frd, dt_s, landed, None, yawspeed
        )

    def _mixed(self, torque_norm_frd: np.ndarray, thrust_norm: float) -> np.ndarray:
        """PX4 1.13's actuator_controls_0 (normalised torque and thrust) through the mixer
        and the ESCs, as the rate controller's own output goes (the shim's mixer is PX4's
        pseudo-inverse allocation; 1.13's MultirotorMixer normalises a symmetric X quad the
        same way and differs only in how it desaturates)."""
        mixer, esc = self.rate_ctrl.mixer, self.rate_ctrl.esc
        result = mixer.mix(torque_norm_frd, thrust_norm)
        self.thrust_cmd = float(thrust_norm)
        self.att_sp = _AttitudeSetpointOut(None, np.zeros(3), self.thrust_cmd, 0xFF)
        return np.asarray(esc.rotor_speed_rad_s(result.motor_norm), dtype=float)

    def direct_motors(self, motor_norm: np.ndarray) -> np.ndarray:
        """PX4 ``direct_actuator`` offboard (v1.14+): ``actuator_motors`` straight to the
        outputs, no rate controller and no allocator (commander ``control_mode.cpp``:
        ``flag_control_allocation_enabled`` false); the output stage's ``THR_MDL_FAC`` and
        the ESCs as for any motor command (``FunctionMotors``); a NaN output is the motor's
        disarmed value (stopped). ``thrust_cmd`` (land detector, battery) is the mean."""
        esc = self.rate_ctrl.esc
        raw = np.asarray(motor_norm, dtype=float)
        off = ~np.isfinite(raw)
        norm = np.clip(np.where(off, 0.0, raw), 0.0, 1.0)
        self.thrust_cmd = float(np.mean(norm)) if norm.size else 0.0
        self.att_sp = _AttitudeSetpointOut(None, np.zeros(3), self.thrust_cmd, 0xFF)
        speeds = np.asarray(esc.rotor_speed_rad_s(norm), dtype=float)
        return np.where(off, 0.0, speeds)


@dataclass(frozen=True)
class ModeEntry:
    """Where a mode starts (:func:`mode_entry`): its position-control setpoint, and for
    Return and Takeoff their targets (``None``: the mode has none, the vehicle's stays)."""

    hold_sp: PositionSetpoint
    rtl_target_ned: tuple[float, float, float] | None = None
    takeoff_target_z_ned: float | None = None


def mode_entry(
    mode: FlightMode,
    p_ned: np.ndarray,
    yaw_rad: float,
    params: ParamStore,
    home_ned: np.ndarray | None,
) -> ModeEntry | None:
    """The setpoint a mode starts from at the estimated position ``p_ned`` and heading
    ``yaw_rad``; ``None`` for a mode without one (Offboard, Stabilized, Termination)."""
    p = p_ned
    if mode in (FlightMode.HOLD, FlightMode.POSCTL):
        return ModeEntry(
            PositionSetpoint(
                p_ned_m=(float(p[0]), float(p[1]), float(p[2])),
                v_ned_m_s=(0.0, 0.0, 0.0),
                yaw_rad=yaw_rad,
            )
        )
    if mode in (FlightMode.LAND, FlightMode.DESCEND):
        return ModeEntry(
            PositionSetpoint(
                p_ned_m=(float(p[0]), float(p[1]), math.nan),
                v_ned_m_s=(0.0, 0.0, params.get("MPC_LAND_SPEED")),
                yaw_rad=yaw_rad,
            )
        )
    if mode is FlightMode.ALTCTL:
        # Altitude with centred sticks (no RC: PX4's Sticks are zero): level, no
        # horizontal control (it drifts), the altitude held
        return ModeEntry(
            PositionSetpoint(
                p_ned_m=(math.nan, math.nan, float(p[2])),
                a_ned_m_s2=(0.0, 0.0, math.nan),
                yaw_rad=yaw_rad,
            )
        )
    if mode is FlightMode.RTL:
        # Return (navigator RTL, simplified): climb to RTL_RETURN_ALT above home, fly
        # home at that altitude, then land there
        home = home_ned if home_ned is not None else p
        z_ret = min(float(p[2]), float(home[2]) - params.get("RTL_RETURN_ALT"))
        return ModeEntry(
            PositionSetpoint(p_ned_m=(float(p[0]), float(p[1]), z_ret), yaw_rad=yaw_rad),
            rtl_target_ned=(float(home[0]), float(home[1]), z_ret),
        )
    if mode is FlightMode.TAKEOFF:
        return ModeEntry(
            PositionSetpoint(
                p_ned_m=(float(p[0]), float(p[1]), math.nan),
                v_ned_m_s=(0.0, 0.0, -params.get("MPC_TKO_SPEED")),
                yaw_rad=yaw_rad,
            ),
            takeoff_target_z_ned=float(p[2]) - params.get("MIS_TAKEOFF_ALT"),
        )
    return None


def _rtl_setpoint(
    sp: PositionSetpoint,
    target_ned: tuple[float, float, float],
    p_ned: np.ndarray,
    vehicle: CascadeVehicle,
) -> PositionSetpoint:
    """Return's phases: climb where it is to the return altitude, then fly to home at that
    altitude, then descend at ``MPC_LAND_SPEED`` (the land detector ends it)."""
    x, y, z_ret = target_ned
    if math.isnan(sp.p_ned_m[2]):  # descending already
        return sp
    if float(p_ned[2]) > z_ret + 0.5:  # still below the return altitude (NED: larger z)
        return sp
    if math.hypot(float(p_ned[0]) - x, float(p_ned[1]) - y) > 0.3:
        return replace(sp, p_ned_m=(x, y, z_ret))
    return PositionSetpoint(
        p_ned_m=(x, y, math.nan),
        v_ned_m_s=(0.0, 0.0, vehicle.params.get("MPC_LAND_SPEED")),
        yaw_rad=sp.yaw_rad,
    )


@dataclass
class _AttitudeSetpointOut:
    """What ATTITUDE_TARGET reports (the inner loop's current setpoint)."""

    q_ned_frd: np.ndarray | None = None
    omega_frd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    thrust: float = 0.0
    type_mask: int = 0
