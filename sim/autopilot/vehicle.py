"""``sim.autopilot``: a pymavlink vehicle that behaves towards MAVSDK like PX4 (v1.14).

:class:`PX4Vehicle` is the autopilot's logic (commander, estimator, controllers,
telemetry); :class:`Autopilot` runs it in real time in a background thread, with the
physics model, the UDP link and the fault hooks.

What it emulates (details in each handler; sources in :mod:`sim.autopilot.modes`):

* identity (HEARTBEAT, AUTOPILOT_VERSION, HOME_POSITION) and telemetry at PX4's
  "onboard" link rates: :mod:`sim.autopilot.telemetry`;
* commands: COMMAND_ACK for every COMMAND_LONG / COMMAND_INT addressed to it;
  ``MAV_RESULT_UNSUPPORTED`` for commands it does not know; SET_MESSAGE_INTERVAL,
  GET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES honoured;
* PARAM protocol (REQUEST_LIST / REQUEST_READ / SET -> PARAM_VALUE, INT32 bytewise);
* arming with pre-arm checks (valid position estimate, landed, attitude within 30 deg of
  level, offboard signal when arming in offboard) and STATUSTEXT reasons; disarm (refused
  in the air), forced kill (ARM_DISARM param2 = 21196), flight termination; land detector
  with PX4's auto-disarm (``COM_DISARM_LAND``, ``COM_DISARM_PRFLT``);
* modes Hold, Land, Takeoff, Position (as with centred sticks: there is no RC) and
  Offboard, with PX4's offboard rules and failsafes (``COM_OF_LOSS_T``,
  ``COM_OBL_RC_ACT``, ``COM_FAIL_ACT_T``), position-loss fallback to Land (descend);
* setpoints: SET_ATTITUDE_TARGET (rates + thrust, or attitude + thrust),
  SET_ACTUATOR_CONTROL_TARGET (PX4 <= 1.13 only; see :meth:`PX4Vehicle._on_actuators`),
  SET_POSITION_TARGET_LOCAL_NED (frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED,
  BODY_OFFSET_NED) into :class:`sim.autopilot.position_control.PositionController`;
* external vision: VISION_POSITION_ESTIMATE and ODOMETRY (LOCAL_NED / LOCAL_FRD frames,
  vision estimator types) into :class:`sim.autopilot.ekf.VisionEstimator`, as EKF2 takes
  them (ATT_POS_MOCAP and mocap-typed ODOMETRY are refused as EKF2 ignores them);
* STATUSTEXT on events; TIMESYNC answered.

What it does not emulate (so tests do not rely on it):

* RC and manual modes (MANUAL, ALTCTL, STABILIZED, ACRO), missions, RTL (Return falls back
  to Land), GPS and GLOBAL_POSITION_INT, geofence, battery and datalink-loss failsafes
  (``NAV_DLL_ACT``), PX4's events interface (STATUSTEXT only; texts differ from PX4's),
  MAVLink FTP, component metadata, PARAM_EXT, signing;
* a real EKF: the estimate is the last vision position carried forward by the true
  velocity (no innovation gating, so frozen or jumping mocap is taken as it comes; no
  ``EKF2_EV_DELAY``; vision ``time_usec`` and yaw are not used; FRD frames are taken as
  NED); attitude, rates and IMU are the noise-free truth; height stays aided (barometer)
  after vision loss;
* PX4's hover-thrust estimator (``MPC_THR_HOVER`` is the told model's value) and the
  trajectory smoothing PX4 puts in front of Hold, Land and Takeoff;
* the land detector reads the physics model's ground contact where PX4 infers it.

Frames: the physics model is world ENU / body FLU (the project's frames); the autopilot
works in PX4's NED / FRD, and converts only through :mod:`companion.frames`.
"""

from __future__ import annotations

import math
import os
import time
import typing
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

os.environ["MAVLINK20"] = "1"

from companion.config import GRAVITY_M_S2, VehicleParams
from companion.frames import (
    R_ned_frd_from_R_enu_flu,
    enu_to_ned,
    flu_to_frd,
    matrix_to_quat,
    wrap_angle,
)
from companion.types import RotorCommand, VehicleState
from sim.autopilot import ekf, modes
from sim.autopilot.link import MavlinkLink, mavlink
from sim.autopilot.mixer import EscMap
from sim.autopilot.modes import FailsafeAction, FlightMode, LandedState
from sim.autopilot.params import ParamSpec, ParamStore, decode_value, encode_value
from sim.autopilot.position_control import (
    AttitudeThrust,
    MpcParams,
    PositionController,
    PositionSetpoint,
)
from sim.autopilot.settings import AutopilotConfig
from sim.autopilot.telemetry import DEFAULT_STREAM_RATES_HZ, TelemetryStreams
from sim.vehicle import PhysicsModel

M = mavlink  # MAVLink constants
# MAV_RESULT (typed: pymavlink's constants are untyped)
ACCEPTED: int = 0
TEMPORARILY_REJECTED: int = 1
DENIED: int = 2
UNSUPPORTED: int = 3
ARM_MAX_TILT_RAD = math.radians(30.0)  # shim rule: PX4 refuses arming on a tilted estimate
KILL_MAGIC = 21196
_NAN3 = (math.nan, math.nan, math.nan)

#: fields PX4 uses from each message the service sends (MAVLink puts NaN in *unused*
#: fields, e.g. covariances and ignored attitude quaternions, so only these are checked)
_CHECKED_FIELDS: dict[str, tuple[str, ...]] = {
    "SET_ATTITUDE_TARGET": ("body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust"),
    "SET_ACTUATOR_CONTROL_TARGET": ("controls",),
    "SET_POSITION_TARGET_LOCAL_NED": (),
    "VISION_POSITION_ESTIMATE": ("x", "y", "z", "roll", "pitch", "yaw"),
    "ODOMETRY": ("x", "y", "z", "q"),
}
_SETPOINT_TYPES = frozenset(
    {"SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET", "SET_POSITION_TARGET_LOCAL_NED"}
)


def _field_values(msg: Any, fields: tuple[str, ...]) -> tuple[float, ...]:
    out: list[float] = []
    for name in fields:
        v = getattr(msg, name, None)
        if v is None:  # a message without the field (a test's stand-in)
            continue
        if isinstance(v, list | tuple):
            out.extend(float(x) for x in v[:4])
        else:
            out.append(float(v))
    return tuple(out)


# --- inner loop (PX4 rate / attitude control, by the "Simulator" issue) ----------------------


def _make_inner_loop(name: str, told: VehicleParams) -> tuple[Any, Any, Any]:
    """(params, AttitudeController, RateController) from ``sim.autopilot.rate_control``."""
    from sim.autopilot import rate_control as rc

    params = rc.load_rate_control_params(name)
    return params, rc.AttitudeController(params), rc.RateController(params, told)


# --- small value types -----------------------------------------------------------------------


@dataclass
class OffboardSetpoint:
    """The last offboard setpoint (PX4 switches control on the last message type)."""

    kind: str  # "rates", "attitude", "actuators" or "position"
    t_s: float
    omega_frd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q_ned_frd: np.ndarray | None = None
    thrust_norm: float = 0.0
    rotor_u: np.ndarray | None = None
    position: PositionSetpoint | None = None


@dataclass(frozen=True)
class AutopilotStatus:
    """A snapshot of the autopilot, safe to read from any thread."""

    time_boot_s: float
    armed: bool
    mode: FlightMode
    landed: bool
    landed_state: LandedState
    failsafe: str  # "" when none, else the cause ("offboard loss", ...)
    position_valid: bool
    fusing_vision: bool
    estimate_source: str
    offboard_setpoint: str  # kind of the last offboard setpoint, "" if none
    offboard_available: bool
    booting: bool
    boot_count: int
    ticks: int
    overruns: int
    tick_lateness_p50_ms: float
    tick_lateness_p99_ms: float
    tick_cpu_p50_ms: float
    rx_messages: int
    tx_messages: int
    vision_accepted: int
    vision_rejected: int
    rejected_setpoints: int
    max_touchdown_speed_m_s: float
    statustexts: tuple[str, ...]
    #: physics time advanced since the loop started, and wall time since then: with
    #: absolute deadlines they differ only by the current tick's lateness (plus resyncs)
    physics_time_s: float = 0.0
    loop_time_s: float = 0.0
    resyncs: int = 0
    resync_lost_s: float = 0.0  # wall time skipped by resyncs (not simulated)


# --- the autopilot logic -----------------------------------------------------------------------


class PX4Vehicle:
    """PX4-like commander, estimator, controllers and MAVLink interface.

    Everything runs in the caller's thread (the :class:`Autopilot` loop): :meth:`handle` for
    each incoming message, :meth:`tick` once per physics period. ``physics`` is any
    :class:`sim.vehicle.PhysicsModel`.
    """

    def __init__(
        self,
        config: AutopilotConfig,
        physics: PhysicsModel,
        told: VehicleParams,
        link: MavlinkLink,
        *,
        inner_loop: tuple[Any, Any, Any] | None = None,
    ) -> None:
        self.config = config
        self.physics = physics
        self.told = told
        self.link = link
        self.sysid = config.system_id
        self.compid = config.component_id
        self._inner = inner_loop or _make_inner_loop(config.rate_control, told)
        self.rc_params, self.att_ctrl, self.rate_ctrl = self._inner
        self.params = ParamStore()
        self._register_inner_loop_params()
        hover = told.thrust_curve.normalised_from_newtons(told.weight_N)
        self.params.set_default("MPC_THR_HOVER", round(hover, 3))
        for name, value in config.params.items():
            if name not in self.params:
                raise ValueError(f"unknown PX4 parameter {name!r} in the shim config")
            self.params.set(name, value, force=True)
        self.params.on_change = self._on_param_change
        self.pos_ctrl = PositionController(self._mpc_params())
        self.estimator = ekf.VisionEstimator(self._estimator_params(), not config.ev_required)
        self.land_detector = modes.LandDetector(
            modes.LandDetectorParams(trigger_time_s=self.params.get("LNDMC_TRIG_TIME"))
        )
        self.offboard = modes.OffboardSignal(self.params.get("COM_OF_LOSS_T"))
        self.statustexts: deque[str] = deque(maxlen=50)
        #: fault hook: refuse this many more requests for a mode (as PX4 refuses one)
        self.refuse_mode_requests: dict[FlightMode, int] = {}
        self.boot_count = 0
        self.rejected_setpoints = 0
        self.rx_counts: dict[str, int] = {}  # messages handled, by type
        #: received messages with a non-finite value in a field PX4 would use, by type
        #: (fault row 5: nothing non-finite may leave the service)
        self.nonfinite_rx: dict[str, int] = {}
        #: (arrival monotonic s, type, values) of every offboard setpoint, last ~60 s
        self.setpoint_log: deque[tuple[float, str, tuple[float, ...]]] = deque(maxlen=8000)
        #: (monotonic s, mode label, armed) at every change of mode or arming
        self.mode_log: deque[tuple[float, str, bool]] = deque(maxlen=500)
        self._vision_warned: set[str] = set()
        self.max_touchdown_speed_m_s = 0.0
        self.cpu_load = 0.0  # fraction of the period the loop computes (SYS_STATUS.load)
        self.esc = EscMap(told)
        self.telemetry = TelemetryStreams(self)
        self._reboot_requested = False
        self._down_until_s: float | None = None
        self._mpc_every = max(1, round(config.physics_rate_hz / config.position_control_rate_hz))
        self._boot(time.monotonic())

    # --- boot / reboot ------------------------------------------------------------------

    def _boot(self, now_s: float) -> None:
        self.boot_s = now_s
        self.boot_count += 1
        self.armed = False
        self.mode = FlightMode.HOLD
        self.failsafe_cause = ""
        self.pending_failsafe: modes.PendingFailsafe | None = None
        self.arm_time_s = 0.0
        self.taken_off = False
        self.landed_since_s: float | None = now_s
        self.home_ned: np.ndarray | None = None
        self.hold_sp: PositionSetpoint | None = None
        self.takeoff_target_z_ned = 0.0
        self.sp: OffboardSetpoint | None = None
        self.offboard.reset()
        self.estimator.reset()
        self.land_detector.reset(True)
        self.pos_ctrl.reset()
        self.att_sp = _AttitudeSetpointOut()
        self.thrust_cmd = 0.0
        self._tick_count = 0
        self._last_att: AttitudeThrust | None = None
        self.pos_ctrl_needs_reset = False
        self.telemetry.reset(now_s)
        self.link.reset_codec()
        self._estimate = self.estimator.update(now_s, 0.0, np.zeros(3), np.zeros(3), np.zeros(3))
        self._reset_inner_loop()
        self.statustext(M.MAV_SEVERITY_INFO, "[sim.autopilot] PX4-like shim ready")

    def reboot(self, now_s: float, downtime_s: float) -> None:
        """Autopilot restart: silent and motors off for ``downtime_s``, then a fresh boot
        (new boot time, disarmed, estimator and mode reset; parameters kept)."""
        self.armed = False
        self._down_until_s = now_s + max(0.0, downtime_s)
        self.link.discard_pending()

    @property
    def booting(self) -> bool:
        return self._down_until_s is not None

    def time_boot_ms(self, now_s: float) -> int:
        return int((now_s - self.boot_s) * 1000.0) & 0xFFFFFFFF

    # --- parameters -------------------------------------------------------------------

    def _register_inner_loop_params(self) -> None:
        """PX4's MC_* names for the inner-loop gains (PARAM protocol), current values as
        defaults (rate limits in deg/s, as PX4 has them)."""
        from sim.autopilot import rate_control as rc

        for name, default, lo, hi in rc.px4_param_specs(self.rc_params):
            self.params.register(ParamSpec(name, default, lo, hi, unit="PX4 MC_*"))

    def _mpc_params(self) -> MpcParams:
        p = self.params.get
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

    def _estimator_params(self) -> ekf.EstimatorParams:
        return ekf.EstimatorParams(
            ev_ctrl=int(self.params.get("EKF2_EV_CTRL")),
            no_aid_timeout_s=self.params.get("EKF2_NOAID_TOUT") * 1e-6,
        )

    def _on_param_change(self, name: str, value: float) -> None:
        if name.startswith("MPC_"):
            self.pos_ctrl.set_params(self._mpc_params())
        elif name.startswith("EKF2_"):
            self.estimator.set_params(self._estimator_params())
        elif name == "COM_OF_LOSS_T":
            self.offboard.loss_timeout_s = value
        elif name == "LNDMC_TRIG_TIME":
            self.land_detector.set_trigger_time(value)
        elif name.startswith("MC_"):
            from sim.autopilot import rate_control as rc

            # new gains: new controllers (the integrator restarts, as after a PX4 reboot)
            self.rc_params = rc.apply_px4_param(self.rc_params, name, value)
            self.att_ctrl, self.rate_ctrl = self._rebuild_inner_loop()

    def _rebuild_inner_loop(self) -> tuple[Any, Any]:
        from sim.autopilot import rate_control as rc

        return rc.AttitudeController(self.rc_params), rc.RateController(self.rc_params, self.told)

    def _reset_inner_loop(self) -> None:
        for ctrl in (self.att_ctrl, self.rate_ctrl):
            reset = getattr(ctrl, "reset", None)
            if reset is not None:
                reset()

    # --- output helpers ---------------------------------------------------------------

    def send(self, msg: Any) -> None:
        if self._down_until_s is None:
            self.link.send(msg)

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT (chunked above 50 characters, MAVLink 2 ``id``/``chunk_seq``)."""
        self.statustexts.append(text)
        data = text.encode("ascii", "replace")
        if len(data) <= 50:
            self.send(self.link.mav.statustext_encode(severity, data))
            return
        msg_id = (self.boot_count * 257 + len(self.statustexts)) & 0xFFFF or 1
        chunks = [data[i : i + 50] for i in range(0, len(data), 50)]
        for seq, chunk in enumerate(chunks):
            self.send(self.link.mav.statustext_encode(severity, chunk, msg_id, seq))

    def ack(self, msg: Any, result: int, progress: int = 0) -> None:
        self.send(
            self.link.mav.command_ack_encode(
                msg.command, result, progress, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    # --- state --------------------------------------------------------------------------

    def truth(self) -> VehicleState:
        return self.physics.state

    def landed_state(self) -> LandedState:
        if self.land_detector.landed:
            return LandedState.ON_GROUND
        if self.mode is FlightMode.LAND:
            return LandedState.LANDING
        if self.mode is FlightMode.TAKEOFF:
            return LandedState.TAKEOFF
        return LandedState.IN_AIR

    def attitude(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(R_ned_frd, q_ned_frd, omega_frd) of the true state (PX4's attitude estimate)."""
        s = self.physics.state
        R = R_ned_frd_from_R_enu_flu(s.R_enu_flu)
        return R, matrix_to_quat(R), flu_to_frd(s.omega_flu_rad_s)

    def prearm_failures(self, now_s: float) -> list[str]:
        out = []
        if not self._estimate.valid:
            out.append(
                "no valid position estimate (no vision fused)"
                if self.config.ev_required
                else "no valid position estimate"
            )
        if not self.land_detector.landed:
            out.append("vehicle not landed")
        R, _, _ = self.attitude()
        if not np.all(np.isfinite(R)) or math.acos(min(1.0, max(-1.0, float(R[2, 2])))) > (
            ARM_MAX_TILT_RAD
        ):
            out.append("attitude not level")
        if self.mode is FlightMode.OFFBOARD and not self.offboard.available(now_s):
            out.append("offboard mode without setpoint stream")
        return out

    # --- commands ----------------------------------------------------------------------

    def arm(self, now_s: float) -> int:
        if self.armed:
            return ACCEPTED
        failures = self.prearm_failures(now_s)
        if failures:
            for reason in failures:
                self.statustext(M.MAV_SEVERITY_CRITICAL, f"Arming denied: {reason}")
            return TEMPORARILY_REJECTED
        self.armed = True
        self.arm_time_s = now_s
        self.taken_off = False
        self.failsafe_cause = ""
        self.pending_failsafe = None
        self.pos_ctrl.reset()
        self._reset_inner_loop()
        self._set_home()
        self.statustext(M.MAV_SEVERITY_INFO, "Armed by external command")
        self._log_mode(now_s)
        self.telemetry.send_heartbeat(now_s)
        return ACCEPTED

    def disarm(self, now_s: float, reason: str, *, forced: bool = False) -> int:
        if not self.armed:
            return ACCEPTED
        if not forced and not self.land_detector.landed:
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED
        self.armed = False
        self.failsafe_cause = ""
        self.pending_failsafe = None
        self.statustext(M.MAV_SEVERITY_INFO, f"Disarmed by {reason}")
        self._log_mode(now_s)
        self.telemetry.send_heartbeat(now_s)
        return ACCEPTED

    def can_run(self, mode: FlightMode, now_s: float) -> str:
        """Why ``mode`` cannot run now ("" if it can)."""
        if mode is FlightMode.LAND:
            return ""
        if mode is FlightMode.OFFBOARD:
            if not self.offboard.available(now_s):
                return "Offboard: no setpoint stream (> 2 Hz for 1 s)"
            if self.sp is not None and self.sp.kind == "position" and not self._estimate.valid:
                return "Offboard: position setpoints need a valid position"
            return ""
        if not self._estimate.valid:
            return f"{mode.label}: no valid position estimate"
        return ""

    def set_mode(self, mode: FlightMode, now_s: float, *, failsafe: str = "") -> None:
        changed = mode is not self.mode
        self.mode = mode
        self.failsafe_cause = failsafe
        if not failsafe:
            self.pending_failsafe = None
        self._enter_mode(mode)
        if changed:
            self._log_mode(now_s)
            self.telemetry.send_heartbeat(now_s)

    def _log_mode(self, now_s: float) -> None:
        self.mode_log.append((time.monotonic(), self.mode.label, self.armed))

    def refuse_next_requests(self, mode: FlightMode, count: int) -> None:
        """Fault hook: refuse the next ``count`` requests for ``mode``."""
        self.refuse_mode_requests[mode] = count

    def request_mode(self, mode: FlightMode, now_s: float) -> int:
        why = self.can_run(mode, now_s)
        if not why and self.refuse_mode_requests.get(mode, 0) > 0:
            self.refuse_mode_requests[mode] -= 1
            why = f"{mode.label} refused (fault hook)"
        if why:
            self.statustext(M.MAV_SEVERITY_CRITICAL, why)
            return TEMPORARILY_REJECTED
        self.set_mode(mode, now_s)
        return ACCEPTED

    def _enter_mode(self, mode: FlightMode) -> None:
        p = self._estimate.p_ned_m
        R, _, _ = self.attitude()
        yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
        self.pos_ctrl_needs_reset = True
        if mode in (FlightMode.HOLD, FlightMode.POSCTL):
            self.hold_sp = PositionSetpoint(
                p_ned_m=(float(p[0]), float(p[1]), float(p[2])),
                v_ned_m_s=(0.0, 0.0, 0.0),
                yaw_rad=yaw,
            )
        elif mode is FlightMode.LAND:
            self.hold_sp = PositionSetpoint(
                p_ned_m=(float(p[0]), float(p[1]), math.nan),
                v_ned_m_s=(0.0, 0.0, self.params.get("MPC_LAND_SPEED")),
                yaw_rad=yaw,
            )
        elif mode is FlightMode.TAKEOFF:
            self.takeoff_target_z_ned = float(p[2]) - self.params.get("MIS_TAKEOFF_ALT")
            self.hold_sp = PositionSetpoint(
                p_ned_m=(float(p[0]), float(p[1]), math.nan),
                v_ned_m_s=(0.0, 0.0, -self.params.get("MPC_TKO_SPEED")),
                yaw_rad=yaw,
            )

    def _set_home(self) -> None:
        if self._estimate.valid:
            self.home_ned = self._estimate.p_ned_m.copy()
            self.telemetry.next_due[M.MAVLINK_MSG_ID_HOME_POSITION] = 0.0

    def _command(self, msg: Any, now_s: float) -> int:
        c = msg.command
        p1, p2, p3 = float(msg.param1), float(msg.param2), float(msg.param3)
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            forced = round(p2) == KILL_MAGIC if math.isfinite(p2) else False
            if p1 == 1.0:
                return self.arm(now_s)  # PX4 runs pre-arm checks for external commands
            if p1 == 0.0:
                return self.disarm(now_s, "kill" if forced else "external command", forced=forced)
            return DENIED
        if c == M.MAV_CMD_DO_SET_MODE:
            mode = modes.mode_from_set_mode_command(p1, p2, p3)
            if mode is None:
                self.statustext(M.MAV_SEVERITY_CRITICAL, "Mode not emulated by the shim")
                return TEMPORARILY_REJECTED
            return self.request_mode(mode, now_s)
        if c == M.MAV_CMD_NAV_LAND:
            result = self.request_mode(FlightMode.LAND, now_s)
            if result == ACCEPTED:
                self.statustext(M.MAV_SEVERITY_INFO, "Landing at current position")
            return result
        if c == M.MAV_CMD_NAV_TAKEOFF:
            return self.request_mode(FlightMode.TAKEOFF, now_s)
        if c == M.MAV_CMD_DO_FLIGHTTERMINATION:
            if p1 > 0.5 and self.armed:
                self.disarm(now_s, "flight termination", forced=True)
                return ACCEPTED
            return DENIED
        if c == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(p1), p2, now_s)
        if c == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p1)
            interval = self.telemetry.streams.get(mid)
            us = -1 if interval is None or interval <= 0 else int(interval * 1e6)
            self.send(self.link.mav.message_interval_encode(mid, us))
            return ACCEPTED
        if c == M.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(int(p1), now_s)
        if c == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.telemetry.send_autopilot_version()
            return ACCEPTED
        if c == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if p1 == 1.0 and not self.armed:
                self._reboot_requested = True
                return ACCEPTED
            return DENIED
        return UNSUPPORTED

    def _set_interval(self, mid: int, interval_us: float, now_s: float) -> int:
        if mid not in DEFAULT_STREAM_RATES_HZ:
            return DENIED
        streams = self.telemetry.streams
        if interval_us == 0:
            streams[mid] = 1.0 / DEFAULT_STREAM_RATES_HZ[mid]
        elif interval_us < 0:
            streams[mid] = -1.0
        else:
            streams[mid] = max(interval_us * 1e-6, 0.001)
        self.telemetry.next_due[mid] = now_s
        return ACCEPTED

    def _request_message(self, mid: int, now_s: float) -> int:
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.telemetry.send_autopilot_version()
            return ACCEPTED
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION and self.home_ned is None:
            return DENIED  # PX4 has no home yet either
        if mid in DEFAULT_STREAM_RATES_HZ:
            self.telemetry.send_stream(mid, now_s)
            return ACCEPTED
        return UNSUPPORTED

    # --- incoming messages ----------------------------------------------------------------

    def handle(self, msg: Any, now_s: float) -> None:
        if self._down_until_s is not None:
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (self.sysid, self.compid):
            return  # our own messages echoed back
        t = msg.get_type()
        self.rx_counts[t] = self.rx_counts.get(t, 0) + 1
        fields = _CHECKED_FIELDS.get(t)
        if fields is not None:
            values = _field_values(msg, fields)
            if not all(math.isfinite(x) for x in values):
                self.nonfinite_rx[t] = self.nonfinite_rx.get(t, 0) + 1
            if t in _SETPOINT_TYPES:
                self.setpoint_log.append((now_s, t, values))
        handler = self._handlers.get(t)
        if handler is not None:
            handler(self, msg, now_s)

    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)

    def _on_command(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        self._reboot_requested = False
        result = self._command(msg, now_s)
        self.ack(msg, result)
        if self._reboot_requested:
            self.reboot(now_s, 0.5)

    def _on_param_request_list(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        for i, name in enumerate(self.params.names()):
            self._send_param(name, i)

    def _on_param_request_read(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        name = _param_name(msg.param_id)
        if msg.param_index >= 0:
            by_index = self.params.by_index(msg.param_index)
            if by_index is None:
                return
            name = by_index
        if name in self.params:
            self._send_param(name)

    def _on_param_set(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        name = _param_name(msg.param_id)
        if name not in self.params:
            return  # PX4 stays silent for unknown names (the client times out)
        value = decode_value(msg.param_type, msg.param_value)
        try:
            self.params.set(name, value)
        except ValueError as exc:
            self.statustext(M.MAV_SEVERITY_ERROR, f"param {exc}")
        self._send_param(name)  # the (possibly unchanged) value confirms or refuses

    def _send_param(self, name: str, index: int | None = None) -> None:
        spec = self.params.spec(name)
        self.send(
            self.link.mav.param_value_encode(
                name.encode("ascii"),
                encode_value(spec, self.params.get(name)),
                spec.mav_type,
                len(self.params),
                self.params.index(name) if index is None else index,
            )
        )

    def _on_attitude_target(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        mask = int(msg.type_mask)
        rates = np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate], float)
        for bit in range(3):
            if mask & (1 << bit):
                rates[bit] = 0.0
        thrust = float(msg.thrust)
        if mask & 64:  # throttle ignored: keep the last one
            thrust = self.sp.thrust_norm if self.sp is not None else 0.0
        if not (np.all(np.isfinite(rates)) and math.isfinite(thrust)):
            self.rejected_setpoints += 1
            return
        thrust = min(1.0, max(0.0, thrust))
        if mask & 128:  # attitude ignored: body rates + thrust (MAVSDK set_attitude_rate)
            self.sp = OffboardSetpoint("rates", now_s, rates, None, thrust)
        else:
            q = np.array(msg.q, dtype=float)
            n = float(np.linalg.norm(q))
            if not (math.isfinite(n) and n > 0.5):
                self.rejected_setpoints += 1
                return
            self.sp = OffboardSetpoint("attitude", now_s, rates, q / n, thrust)
        self.offboard.on_setpoint(now_s)

    def _on_actuators(self, msg: Any, now_s: float) -> None:
        """SET_ACTUATOR_CONTROL_TARGET, group 0: ``controls[0..3]`` are the normalised
        commands (0..1, thrust-linear as PX4's output with ``THR_MDL_FAC``) of motors 1..4
        in the vehicle config's numbering.

        PX4 1.13 and older accepted this message in offboard; PX4 >= 1.14 removed it
        (PX4-Autopilot #20837, MAVSDK #2578), so this path only works against the shim and
        old PX4. (PX4 1.13 fed group 0 into its mixer as roll/pitch/yaw/thrust; the project's
        actuator path sends per-motor commands, which the shim applies directly.)
        """
        if not self._for_us(msg) or msg.group_mlx != 0:
            return
        u = np.array(msg.controls[:4], dtype=float)
        if not np.all(np.isfinite(u)):
            self.rejected_setpoints += 1
            return
        self.sp = OffboardSetpoint("actuators", now_s, rotor_u=np.clip(u, 0.0, 1.0))
        self.offboard.on_setpoint(now_s)

    def _on_position_target(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        pos = [
            math.nan if mask & (1 << i) else float(v) for i, v in enumerate((msg.x, msg.y, msg.z))
        ]
        vel = [
            math.nan if mask & (1 << (3 + i)) else float(v)
            for i, v in enumerate((msg.vx, msg.vy, msg.vz))
        ]
        acc = [
            math.nan if mask & (1 << (6 + i)) else float(v)
            for i, v in enumerate((msg.afx, msg.afy, msg.afz))
        ]
        yaw = math.nan if mask & 1024 else float(msg.yaw)
        yawspeed = math.nan if mask & 2048 else float(msg.yaw_rate)
        used = [
            v
            for v, ign in zip(pos + vel + acc, [mask & (1 << i) for i in range(9)], strict=True)
            if not ign
        ]
        if not (mask & 1024):
            used.append(yaw)
        if not (mask & 2048):
            used.append(yawspeed)
        if not all(math.isfinite(v) for v in used):
            self.rejected_setpoints += 1
            return
        R, _, _ = self.attitude()
        heading = math.atan2(float(R[1, 0]), float(R[0, 0]))
        p_est = self._estimate.p_ned_m
        if frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(heading), math.sin(heading)

            def rot(v: list[float]) -> list[float]:
                return [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]

            vel, acc = rot(vel), rot(acc)
            if frame == M.MAV_FRAME_BODY_OFFSET_NED:
                pos = rot(pos)
        if frame in (M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            pos = [pos[i] + float(p_est[i]) for i in range(3)]
            if math.isfinite(yaw):
                yaw = wrap_angle(yaw + heading)
        elif frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
            self.rejected_setpoints += 1
            return
        sp = PositionSetpoint(
            p_ned_m=(pos[0], pos[1], pos[2]),
            v_ned_m_s=(vel[0], vel[1], vel[2]),
            a_ned_m_s2=(acc[0], acc[1], acc[2]),
            yaw_rad=yaw,
            yawspeed_rad_s=yawspeed,
        )
        self.sp = OffboardSetpoint("position", now_s, position=sp)
        self.offboard.on_setpoint(now_s)

    def _on_vision(self, msg: Any, now_s: float) -> None:
        """External vision, as PX4 >= 1.14 maps it (PX4 guide "Using Vision or Motion
        Capture Systems", ``MavlinkReceiver::handle_message_odometry``): EKF2 fuses
        VISION_POSITION_ESTIMATE and ODOMETRY with ``frame_id`` LOCAL_NED or LOCAL_FRD and
        estimator type VISION, VIO or UNKNOWN. ODOMETRY with estimator MOCAP, another frame
        (MAVSDK's ``MavFrame.MOCAP_NED`` is frame 14) and ATT_POS_MOCAP go to PX4's mocap
        topic, which EKF2 does not read: counted as rejected, with one STATUSTEXT warning
        (a shim courtesy; PX4 only logs it on its console)."""
        t = msg.get_type()
        reason = ""
        if t == "ATT_POS_MOCAP":
            reason = "ATT_POS_MOCAP is not fused by EKF2 (send VISION_POSITION_ESTIMATE)"
        elif t == "ODOMETRY":
            if msg.frame_id not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_FRD):
                reason = f"ODOMETRY frame {msg.frame_id} not supported (LOCAL_NED or LOCAL_FRD)"
            elif msg.estimator_type not in (
                M.MAV_ESTIMATOR_TYPE_UNKNOWN,
                M.MAV_ESTIMATOR_TYPE_VISION,
                M.MAV_ESTIMATOR_TYPE_VIO,
            ):
                reason = f"ODOMETRY estimator {msg.estimator_type} is not fused by EKF2"
        if reason:
            self.estimator.rejected += 1
            if reason not in self._vision_warned:
                self._vision_warned.add(reason)
                self.statustext(M.MAV_SEVERITY_WARNING, reason)
            return
        self.estimator.on_vision(now_s, np.array([msg.x, msg.y, msg.z], dtype=float))

    def _on_timesync(self, msg: Any, now_s: float) -> None:
        if msg.tc1 == 0:
            now_ns = int((now_s - self.boot_s) * 1e9)
            self.send(self.link.mav.timesync_encode(now_ns, msg.ts1))

    _handlers: typing.ClassVar[dict[str, Callable[[PX4Vehicle, Any, float], None]]] = {}

    # --- the periodic part -------------------------------------------------------------------

    def tick(self, now_s: float, dt_s: float) -> None:
        """One physics period: commander, control, physics step, telemetry."""
        if self._down_until_s is not None:
            self._step_physics(np.zeros(4), dt_s)
            if now_s >= self._down_until_s:
                self._down_until_s = None
                self._boot(now_s)
            return
        s = self.physics.state
        p_ned = enu_to_ned(s.p_enu_m)
        v_ned = enu_to_ned(s.v_enu_m_s)
        a_ned = enu_to_ned(s.a_enu_m_s2)
        self._estimate = self.estimator.update(now_s, dt_s, p_ned, v_ned, a_ned)
        R, q, omega_frd = self.attitude()
        was_landed = self.land_detector.landed
        v_for_ld = self._estimate.v_ned_m_s if self._estimate.valid else v_ned
        climb_rate, descend = self._climb_rate_control()
        params = self.params
        landed = self.land_detector.update(
            now_s,
            (float(v_for_ld[0]), float(v_for_ld[1]), float(v_for_ld[2])),
            (float(omega_frd[0]), float(omega_frd[1]), float(omega_frd[2])),
            self.thrust_cmd if self.armed else 0.0,
            params.get("MPC_THR_HOVER"),
            min_thrust_norm=params.get("MPC_THR_MIN"),
            manual_min_thrust_norm=params.get("MPC_MANTHR_MIN"),
            climb_rate_control=climb_rate,
            in_descend=descend,
            specific_force_m_s2=math.hypot(
                float(a_ned[0]), float(a_ned[1]), float(a_ned[2]) - GRAVITY_M_S2
            ),
            armed=self.armed,
        )
        if landed != was_landed:
            self._on_landed_change(landed, now_s, float(np.linalg.norm(v_ned)))
        if self.home_ned is None and self._estimate.valid and landed and not self.armed:
            self._set_home()
        self._commander(now_s)
        omega_cmd = self._control(now_s, dt_s, R, q, omega_frd, p_ned, v_ned, a_ned)
        self._step_physics(omega_cmd, dt_s)
        self.telemetry.update_battery(dt_s)
        self.telemetry.send_due(now_s)
        self._tick_count += 1

    def _climb_rate_control(self) -> tuple[bool, bool]:
        """(PX4's ``flag_control_climb_rate_enabled``, a descent commanded): the modes that
        control the climb rate (Hold, Land, Takeoff, Position, and position setpoints in
        offboard), and whether their setpoint descends (the land detector's ground-contact
        condition in those modes)."""
        mode, sp = self.mode, self.sp
        if mode is FlightMode.OFFBOARD:
            if sp is None or sp.kind != "position" or sp.position is None:
                return False, False
            vz = sp.position.v_ned_m_s[2]
        elif mode in (FlightMode.HOLD, FlightMode.LAND, FlightMode.TAKEOFF, FlightMode.POSCTL):
            hsp = self.hold_sp
            vz = math.nan if hsp is None else hsp.v_ned_m_s[2]
        else:
            return False, False
        return True, math.isfinite(vz) and vz > modes.IN_DESCEND_VZ_M_S

    def _step_physics(self, omega_cmd: np.ndarray, dt_s: float) -> None:
        self.physics.step(RotorCommand(np.asarray(omega_cmd, dtype=float)), dt_s)

    def _on_landed_change(self, landed: bool, now_s: float, speed_m_s: float) -> None:
        if landed:
            self.landed_since_s = now_s
            self.statustext(M.MAV_SEVERITY_INFO, "Landing detected")
        else:
            self.landed_since_s = None
            if self.armed:
                self.taken_off = True
                self.statustext(M.MAV_SEVERITY_INFO, "Takeoff detected")
        if landed:
            self.max_touchdown_speed_m_s = max(self.max_touchdown_speed_m_s, speed_m_s)

    def _commander(self, now_s: float) -> None:
        if not self.armed:
            self.pending_failsafe = None
            self.failsafe_cause = ""
            return
        # auto-disarm (PX4 Commander: COM_DISARM_LAND after landing, COM_DISARM_PRFLT before
        # the first takeoff)
        if self.land_detector.landed and self.landed_since_s is not None:
            if self.taken_off:
                t_land = self.params.get("COM_DISARM_LAND")
                if t_land >= 0 and now_s - self.landed_since_s >= t_land:
                    self.disarm(now_s, "auto disarm on land", forced=True)
                    return
            else:
                t_pre = self.params.get("COM_DISARM_PRFLT")
                if t_pre > 0 and now_s - max(self.arm_time_s, self.landed_since_s) >= t_pre:
                    self.disarm(now_s, "auto preflight disarming", forced=True)
                    return
        # offboard loss
        if self.mode is FlightMode.OFFBOARD and self.offboard.lost(now_s):
            action = modes.offboard_loss_action(int(self.params.get("COM_OBL_RC_ACT")))
            self._trigger_failsafe(action, "offboard control lost", now_s)
        # position loss: modes that need a position fall back to Land (descend)
        needs_position = self.mode in (FlightMode.HOLD, FlightMode.POSCTL, FlightMode.TAKEOFF) or (
            self.mode is FlightMode.OFFBOARD and self.sp is not None and self.sp.kind == "position"
        )
        if needs_position and not self._estimate.valid and not self.land_detector.landed:
            self.pending_failsafe = None
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Failsafe activated: no local position")
            self.set_mode(FlightMode.LAND, now_s, failsafe="position loss")
        # delayed failsafe due
        pf = self.pending_failsafe
        if pf is not None and now_s >= pf.due_s:
            self.pending_failsafe = None
            self._apply_failsafe(pf.action, pf.cause, now_s)
        # takeoff done -> Hold
        if (
            self.mode is FlightMode.TAKEOFF
            and self._estimate.p_ned_m[2] <= self.takeoff_target_z_ned + 0.1
        ):
            # PX4 loiters at the takeoff altitude, not where the switch happened
            self.set_mode(FlightMode.HOLD, now_s)
            if self.hold_sp is not None:
                x, y, _ = self.hold_sp.p_ned_m
                self.hold_sp = replace(self.hold_sp, p_ned_m=(x, y, self.takeoff_target_z_ned))

    def _trigger_failsafe(self, action: FailsafeAction, cause: str, now_s: float) -> None:
        delay = self.params.get("COM_FAIL_ACT_T")
        if modes.failsafe_is_delayed(action, delay):
            self.statustext(
                M.MAV_SEVERITY_CRITICAL,
                f"Failsafe activated: {cause}, entering Hold for {round(delay)} seconds",
            )
            self.set_mode(FlightMode.HOLD, now_s, failsafe=cause)
            self.pending_failsafe = modes.PendingFailsafe(action, cause, now_s + delay)
        else:
            self.statustext(M.MAV_SEVERITY_CRITICAL, f"Failsafe activated: {cause}")
            self._apply_failsafe(action, cause, now_s)

    def _apply_failsafe(self, action: FailsafeAction, cause: str, now_s: float) -> None:
        if action is FailsafeAction.LAND:
            self.set_mode(FlightMode.LAND, now_s, failsafe=cause)
        elif action is FailsafeAction.HOLD:
            self.set_mode(FlightMode.HOLD, now_s, failsafe=cause)
        elif action in (FailsafeAction.DISARM, FailsafeAction.TERMINATE):
            self.disarm(now_s, f"failsafe ({cause})", forced=True)

    # --- control ---------------------------------------------------------------------------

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
        if not self.armed:
            self.thrust_cmd = 0.0
            return np.zeros(4)
        landed = self.land_detector.landed
        sp = self.sp
        if self.mode is FlightMode.OFFBOARD and sp is not None:
            if sp.kind == "actuators" and sp.rotor_u is not None:
                return self._actuator_speeds(sp.rotor_u)
            if sp.kind == "rates":
                self.att_sp = _AttitudeSetpointOut(None, sp.omega_frd_rad_s, sp.thrust_norm, 128)
                return self._rates(sp.omega_frd_rad_s, sp.thrust_norm, omega_frd, dt_s, landed)
            if sp.kind == "attitude" and sp.q_ned_frd is not None:
                return self._attitude_ctrl(
                    sp.q_ned_frd, sp.thrust_norm, q, omega_frd, dt_s, landed, sp.omega_frd_rad_s
                )
            if sp.kind == "position" and sp.position is not None:
                return self._position(sp.position, R, q, omega_frd, dt_s, landed)
        # Hold / Position / Land / Takeoff
        if landed and self.mode is not FlightMode.TAKEOFF:
            self.pos_ctrl.reset()
            return self._rates(np.zeros(3), 0.0, omega_frd, dt_s, True)
        hsp = self.hold_sp
        if hsp is None:
            self._enter_mode(self.mode)
            hsp = self.hold_sp
        assert hsp is not None
        if self.mode is FlightMode.TAKEOFF:
            # climb at MPC_TKO_SPEED, then hold the takeoff altitude
            dz = self.takeoff_target_z_ned - float(self._estimate.p_ned_m[2])
            if dz > -0.5:
                hsp = replace(
                    hsp, p_ned_m=(hsp.p_ned_m[0], hsp.p_ned_m[1], self.takeoff_target_z_ned)
                )
        if self.mode is FlightMode.LAND and not self._estimate.valid:
            # PX4 "Descend": no horizontal position, level attitude, vertical speed from the
            # height estimate (EKF2 keeps height aided by the barometer: the true vertical
            # velocity here, where the horizontal estimate has drifted away)
            hsp = PositionSetpoint(
                v_ned_m_s=(math.nan, math.nan, self.params.get("MPC_LAND_SPEED")),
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
        if self.pos_ctrl_needs_reset:
            self.pos_ctrl_needs_reset = False
            self._last_att = None
        if self._last_att is None or self._tick_count % self._mpc_every == 0:
            est = self._estimate
            s = self.physics.state
            yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
            self._last_att = self.pos_ctrl.update(
                sp,
                est.p_ned_m,
                est.v_ned_m_s if v_ned_override is None else v_ned_override,
                enu_to_ned(s.a_enu_m_s2),
                yaw,
                dt_s * self._mpc_every,
            )
        ld = self.land_detector
        # PX4 mc_pos_control lets a landing settle: ground contact, no horizontal thrust;
        # maybe landed, no thrust. Only while descending: PX4's takeoff handling
        # (TakeoffHandling, "smooth takeoff") lifts these limits when a climb is asked for,
        # which the shim does not model otherwise
        if (ld.ground_contact or ld.maybe_landed) and self._climb_rate_control()[1]:
            yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
            self._last_att = self.pos_ctrl.limit_thrust_during_landing(
                self._last_att, ld.ground_contact, ld.maybe_landed, yaw
            )
        out = self._last_att
        yawspeed = out.yawspeed_ff_rad_s if out.yawspeed_ff_rad_s != 0.0 else math.nan
        return self._attitude_ctrl(
            out.q_ned_frd, out.thrust_norm, q, omega_frd, dt_s, landed, None, yawspeed
        )

    def _actuator_speeds(self, u: np.ndarray) -> np.ndarray:
        """Normalised motor commands to rotor speeds: thrust-linear outputs (PX4's
        ``THR_MDL_FAC`` curve), idle speed as the floor while armed."""
        self.thrust_cmd = float(np.mean([self.esc.thrust_fraction(float(c)) for c in u]))
        self.att_sp = _AttitudeSetpointOut(None, np.zeros(3), self.thrust_cmd, 0xFF)
        return self.esc.rotor_speed_rad_s(u, armed=True)

    # --- status ------------------------------------------------------------------------------

    @property
    def estimate(self) -> ekf.PositionEstimate:
        return self._estimate


@dataclass
class _AttitudeSetpointOut:
    """What ATTITUDE_TARGET reports (the inner loop's current setpoint)."""

    q_ned_frd: np.ndarray | None = None
    omega_frd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    thrust: float = 0.0
    type_mask: int = 0


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


PX4Vehicle._handlers = {
    "COMMAND_LONG": PX4Vehicle._on_command,
    "COMMAND_INT": PX4Vehicle._on_command,
    "PARAM_REQUEST_LIST": PX4Vehicle._on_param_request_list,
    "PARAM_REQUEST_READ": PX4Vehicle._on_param_request_read,
    "PARAM_SET": PX4Vehicle._on_param_set,
    "SET_ATTITUDE_TARGET": PX4Vehicle._on_attitude_target,
    "SET_ACTUATOR_CONTROL_TARGET": PX4Vehicle._on_actuators,
    "SET_POSITION_TARGET_LOCAL_NED": PX4Vehicle._on_position_target,
    "VISION_POSITION_ESTIMATE": PX4Vehicle._on_vision,
    "ODOMETRY": PX4Vehicle._on_vision,
    "ATT_POS_MOCAP": PX4Vehicle._on_vision,
    "TIMESYNC": PX4Vehicle._on_timesync,
}
