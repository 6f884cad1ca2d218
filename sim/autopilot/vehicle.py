"""``sim.autopilot``: a pymavlink vehicle that behaves towards MAVSDK like PX4 (v1.14).

:class:`PX4Vehicle` is the autopilot's logic (commander, estimator, controllers,
telemetry); :class:`Autopilot` runs it in real time in a background thread, with the
physics model, the UDP link and the fault hooks. The vehicle holds its parts, each with a
reference back to it: :class:`~sim.autopilot.handlers.MessageHandlers` (incoming MAVLink),
:class:`~sim.autopilot.telemetry.TelemetryStreams` (outgoing MAVLink) and
:class:`~sim.autopilot.cascade.ControlCascade` (the controllers).

What it emulates (details in each handler; sources in :mod:`sim.autopilot.modes`). The
vehicle's parts each list theirs:

* :mod:`sim.autopilot.handlers`: what it receives: commands, the PARAM protocol,
  setpoints (SET_ATTITUDE_TARGET, SET_ACTUATOR_CONTROL_TARGET,
  SET_POSITION_TARGET_LOCAL_NED), external vision (VISION_POSITION_ESTIMATE, ODOMETRY),
  TIMESYNC;
* :mod:`sim.autopilot.telemetry`: what it sends: identity (HEARTBEAT, AUTOPILOT_VERSION,
  HOME_POSITION) and telemetry at PX4's "onboard" link rates;
* :mod:`sim.autopilot.cascade`: how it flies: PX4's position / attitude / rate cascade,
  per offboard setpoint kind and per mode;

and the commander, here:

* arming with pre-arm checks (valid position estimate, landed, attitude within 30 deg of
  level, offboard signal when arming in offboard) and STATUSTEXT reasons; disarm (refused
  in the air), forced kill (ARM_DISARM param2 = 21196), flight termination; land detector
  with PX4's auto-disarm (``COM_DISARM_LAND``, ``COM_DISARM_PRFLT``);
* modes Hold, Land, Takeoff, Position (as with centred sticks: there is no RC) and
  Offboard, with PX4's offboard rules and failsafes (``COM_OF_LOSS_T``,
  ``COM_OBL_RC_ACT``, ``COM_FAIL_ACT_T``), position-loss fallback to Land (descend);
* STATUSTEXT on events.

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
from collections import deque
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

os.environ["MAVLINK20"] = "1"

from companion.config import GRAVITY_M_S2, VehicleParams
from companion.frames import R_ned_frd_from_R_enu_flu, enu_to_ned, flu_to_frd, matrix_to_quat
from companion.types import RotorCommand, VehicleState
from sim.autopilot import ekf, modes
from sim.autopilot.cascade import ControlCascade, make_inner_loop, register_inner_loop_params
from sim.autopilot.handlers import ACCEPTED, TEMPORARILY_REJECTED, MessageHandlers, OffboardSetpoint
from sim.autopilot.link import MavlinkLink, mavlink
from sim.autopilot.modes import FailsafeAction, FlightMode, LandedState
from sim.autopilot.params import ParamStore
from sim.autopilot.position_control import PositionSetpoint
from sim.autopilot.settings import AutopilotConfig
from sim.autopilot.telemetry import TelemetryStreams
from sim.vehicle import PhysicsModel

M = mavlink  # MAVLink constants
ARM_MAX_TILT_RAD = math.radians(30.0)  # shim rule: PX4 refuses arming on a tilted estimate
_NAN3 = (math.nan, math.nan, math.nan)


# --- small value types -----------------------------------------------------------------------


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
        inner = inner_loop or make_inner_loop(config.rate_control, told)
        self.params = ParamStore()
        register_inner_loop_params(self.params, inner[0])
        hover = told.thrust_curve.normalised_from_newtons(told.weight_N)
        self.params.set_default("MPC_THR_HOVER", round(hover, 3))
        for name, value in config.params.items():
            if name not in self.params:
                raise ValueError(f"unknown PX4 parameter {name!r} in the shim config")
            self.params.set(name, value, force=True)
        self.params.on_change = self._on_param_change
        self.control = ControlCascade(self, inner)
        for name in config.params:  # set before the hook existed: the gains take them now
            if name.startswith("MC_"):
                self.control.set_inner_loop_param(name, self.params.get(name))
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
        self.max_touchdown_speed_m_s = 0.0
        self.cpu_load = 0.0  # fraction of the period the loop computes (SYS_STATUS.load)
        self.telemetry = TelemetryStreams(self)
        self.handlers = MessageHandlers(self)
        self._down_until_s: float | None = None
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
        self.control.reset()
        self.telemetry.reset(now_s)
        self.link.reset_codec()
        self._estimate = self.estimator.update(now_s, 0.0, np.zeros(3), np.zeros(3), np.zeros(3))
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

    def _estimator_params(self) -> ekf.EstimatorParams:
        return ekf.EstimatorParams(
            ev_ctrl=int(self.params.get("EKF2_EV_CTRL")),
            no_aid_timeout_s=self.params.get("EKF2_NOAID_TOUT") * 1e-6,
        )

    def _on_param_change(self, name: str, value: float) -> None:
        if name.startswith("MPC_"):
            self.control.set_mpc_params()
        elif name.startswith("EKF2_"):
            self.estimator.set_params(self._estimator_params())
        elif name == "COM_OF_LOSS_T":
            self.offboard.loss_timeout_s = value
        elif name == "LNDMC_TRIG_TIME":
            self.land_detector.set_trigger_time(value)
        elif name.startswith("MC_"):
            self.control.set_inner_loop_param(name, value)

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
        self.control.pos_ctrl.reset()
        self.control.reset_inner_loop()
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
        self.enter_mode(mode)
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

    def enter_mode(self, mode: FlightMode) -> None:
        p = self._estimate.p_ned_m
        R, _, _ = self.attitude()
        yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
        self.control.pos_ctrl_needs_reset = True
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

    # --- incoming messages ----------------------------------------------------------------

    def handle(self, msg: Any, now_s: float) -> None:
        self.handlers.handle(msg, now_s)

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
        climb_rate, descend = self.climb_rate_control()
        params = self.params
        landed = self.land_detector.update(
            now_s,
            (float(v_for_ld[0]), float(v_for_ld[1]), float(v_for_ld[2])),
            (float(omega_frd[0]), float(omega_frd[1]), float(omega_frd[2])),
            self.control.thrust_cmd if self.armed else 0.0,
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
        omega_cmd = self.control.rotor_speeds(now_s, dt_s, R, q, omega_frd, p_ned, v_ned, a_ned)
        self._step_physics(omega_cmd, dt_s)
        self.telemetry.update_battery(dt_s)
        self.telemetry.send_due(now_s)

    def climb_rate_control(self) -> tuple[bool, bool]:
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

    # --- status ------------------------------------------------------------------------------

    @property
    def estimate(self) -> ekf.PositionEstimate:
        return self._estimate
