"""``sim.autopilot``: a pymavlink vehicle that behaves towards MAVSDK like PX4 (v1.15).

:class:`PX4Vehicle` is the autopilot's logic (commander, estimator, controllers,
telemetry); :class:`Autopilot` runs it in real time in a background thread, with the
physics model, the UDP link and the fault hooks. The vehicle holds its parts, each with a
reference back to it, typed by the protocol of what that part uses (so no part imports
this module): :class:`~sim.autopilot.handlers.MessageHandlers` (incoming MAVLink,
``HandlerVehicle``), :class:`~sim.autopilot.telemetry.TelemetryStreams` (outgoing MAVLink,
``TelemetryVehicle``) and :class:`~sim.autopilot.cascade.ControlCascade` (the
controllers, ``CascadeVehicle``).

The commander, here, as PX4's (rules and sources: ``sim/autopilot/FIDELITY.md``):

* the user's intended mode and the navigation state: boot in Hold; disarmed, every mode
  request is taken; armed, one that cannot run (:mod:`sim.autopilot.mode_requirements`)
  is refused; after a disarm the last armable mode returns;
* the failsafe (:mod:`sim.autopilot.failsafe`) picks the navigation state each tick:
  offboard loss (``COM_OBL_RC_ACT``), position loss (fallback chain, ``COM_POSCTL_NAVL``),
  GCS link loss (``NAV_DLL_ACT``, with the ``COM_FAIL_ACT_T`` hold), Terminate;
* arming checks for the current mode with PX4's texts ("Preflight Fail: ..."), the GCS
  link when ``NAV_DLL_ACT`` > 0, and two shim rules (landed, level); disarm only landed
  or maybe landed (21196 forces); auto-disarm ``COM_DISARM_LAND`` / ``COM_DISARM_PRFLT``
  (0 disables); flight termination;
* the EKF global origin (SET_GPS_GLOBAL_ORIGIN): without it there is no global position,
  so Hold and Return cannot run;
* land detector and STATUSTEXT on events.

What it does not emulate (so tests do not rely on it): RC input (the manual modes run only
as failsafe fallbacks with centred sticks), missions, geofence, battery failsafes, PX4's
events interface, MAVLink FTP, component metadata, signing, a real EKF (the estimate is the
last vision position carried forward; attitude, rates and IMU are the truth), PX4's
hover-thrust estimator and the trajectory smoothing in front of Hold, Land and Takeoff.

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

from companion.config import VehicleParams
from companion.frames import (
    R_ned_frd_from_R_enu_flu,
    enu_to_ned,
    flu_to_frd,
    matrix_to_quat,
    quat_to_matrix,
)
from companion.types import RotorCommand, VehicleState
from sim.autopilot import ekf, modes
from sim.autopilot import mode_requirements as mreq
from sim.autopilot.cascade import (
    ControlCascade,
    make_inner_loop,
    mode_entry,
    register_inner_loop_params,
)
from sim.autopilot.failsafe import Action, FailsafeState, mode_from_action
from sim.autopilot.handlers import ACCEPTED, TEMPORARILY_REJECTED, MessageHandlers
from sim.autopilot.link import MavlinkLink, mavlink
from sim.autopilot.mode_requirements import Req
from sim.autopilot.modes import FlightMode, LandedState
from sim.autopilot.params import ParamStore, specs_for
from sim.autopilot.position_control import PositionSetpoint
from sim.autopilot.setpoints import OffboardSetpoint
from sim.autopilot.settings import AutopilotConfig
from sim.autopilot.telemetry import NORMAL_STREAM_RATES_HZ, TelemetryStreams
from sim.autopilot.timesync import Timesync
from sim.autopilot.versions import rules_for
from sim.disturbances import Environment
from sim.imu_model import ImuErrorModel
from sim.vehicle import PhysicsModel

M = mavlink  # MAVLink constants
#: ``telemetry_status.heartbeat_type_gcs`` stays true this long after a GCS heartbeat
#: (mavlink ``MavlinkReceiver::CheckHeartbeats``, ``TIMEOUT`` 2.5 s)
GCS_HEARTBEAT_TIMEOUT_S = 2.5
_CLIMB_RATE_MODES = frozenset(
    {
        FlightMode.HOLD,
        FlightMode.LAND,
        FlightMode.TAKEOFF,
        FlightMode.POSCTL,
        FlightMode.ALTCTL,
        FlightMode.RTL,
        FlightMode.DESCEND,
    }
)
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


#: SET_GPS_GLOBAL_ORIGIN -> EKF2: the vehicle_command reaches EKF2's next cycle
#: (``EKF2_PREDICT_US`` 10 ms), after the receiver answered GPS_GLOBAL_ORIGIN
EKF2_ORIGIN_LAG_S = 0.01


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
        gcs_link: MavlinkLink | None = None,
        environment: Environment | None = None,
    ) -> None:
        self.config = config
        self.physics = physics
        #: the conditions' disturbances and battery, and the fault hooks' wind and force
        self.environment = environment or Environment()
        self.told = told
        self.link = link
        self.sysid = config.system_id
        self.compid = config.component_id
        inner = inner_loop or make_inner_loop(config.rate_control, told, config.px4_version)
        self.rules = rules_for(config.px4_version)  # what differs between PX4 releases
        self.params = ParamStore(specs_for(config.px4_version))
        register_inner_loop_params(self.params, inner[0], config.px4_version)
        hover = told.thrust_curve.normalised_from_newtons(told.weight_N)
        self.params.set_default("MPC_THR_HOVER", round(hover, 3))
        for name, value in config.params.items():
            if name not in self.params:
                raise ValueError(f"unknown PX4 parameter {name!r} in the shim config")
            self.params.set(name, value, force=True)
        self.params.on_change = self._on_param_change
        self.control = ControlCascade(self, inner)
        for name in config.params:  # set before the hook existed: the gains take them now
            if name.startswith(("MC_", "IMU_")):
                self.control.set_inner_loop_param(name, self.params.get(name))
        self._new_gyro_filter()
        self.estimator = ekf.VisionEstimator(
            ekf.EstimatorParams.from_px4(self.params.get), not config.ev_required
        )
        #: SET_GPS_GLOBAL_ORIGIN on its way to EKF2 (origin, when EKF2 applies it)
        self._origin_pending: tuple[tuple[float, float, float], float] | None = None
        #: the flight controller's IMU (noise, bias) and EKF2's attitude from it
        self.imu_errors = ImuErrorModel(config.imu_errors, seed=config.seed + 3)
        self.attitude_estimate = ekf.AttitudeEstimator(seed=config.seed + 4)
        self._gyro_frd_rad_s = np.zeros(3)
        self._omega_filtered_frd_rad_s = np.zeros(3)
        self._att_cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.land_detector = modes.LandDetector(
            modes.LandDetectorParams(trigger_time_s=self.params.get("LNDMC_TRIG_TIME"))
        )
        self.offboard = modes.OffboardSignal(self.params.get("COM_OF_LOSS_T"))
        #: PX4's mc_hover_thrust_estimator, which the land detector reads (MPC_USE_HTE = 1)
        self.hover_thrust = modes.HoverThrustEstimator(self.params.get("MPC_THR_HOVER"))
        self.ground_z_ned = 0.0  # the estimate's height where it last was landed
        self.statustexts: deque[str] = deque(maxlen=50)
        #: fault hook: refuse this many more requests for a mode (as PX4 refuses one)
        self.refuse_mode_requests: dict[FlightMode, int] = {}
        self.boot_count = 0
        self.rejected_setpoints = 0
        #: messages PX4 of this version has no handler for, by type (counted, ignored)
        self.ignored_messages: dict[str, int] = {}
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
        #: the ground station's MAVLink instance (PX4 SITL's 14550, Normal mode), if any
        self.gcs_link = gcs_link
        self.gcs_telemetry = (
            None
            if gcs_link is None
            else TelemetryStreams(self, gcs_link, NORMAL_STREAM_RATES_HZ, self.telemetry.power)
        )
        self._links = [link] if gcs_link is None else [link, gcs_link]
        self.handlers = MessageHandlers(self)
        self._down_until_s: float | None = None
        self._boot(time.monotonic())

    # --- boot / reboot ------------------------------------------------------------------

    def _boot(self, now_s: float) -> None:
        self.boot_s = now_s
        self.boot_count += 1
        self.armed = False
        # Commander(): the user's intended mode and the navigation state start in Hold
        # (AUTO_LOITER); PX4 switches to Position at boot only when stick input exists
        self.user_mode = FlightMode.HOLD
        self.mode = FlightMode.HOLD
        self.failsafe = FailsafeState(rules=self.rules)
        self.failsafe_cause = ""
        self.timesync = Timesync()  # PX4's estimate of the companion's clock
        self.attitude_estimate.reset()
        self._att_cache = None
        #: EKF global origin (lat deg, lon deg, alt m) once SET_GPS_GLOBAL_ORIGIN set it
        self.ekf_origin: tuple[float, float, float] | None = None
        self.gcs_heartbeat_s: float | None = None  # last MAV_TYPE_GCS heartbeat
        self.gcs_lost = True  # Commander(): gcs_connection_lost = true until one arrives
        self._mode_after_disarm = FlightMode.HOLD  # UserModeIntention::_nav_state_after_disarming
        self.home_global = False  # home set with a global position (HomePosition valid_hpos)
        self.arm_time_s = 0.0
        self.taken_off = False
        self.landed_since_s: float | None = now_s
        self.home_ned: np.ndarray | None = None
        self.hold_sp: PositionSetpoint | None = None
        self.takeoff_target_z_ned = 0.0
        self.rtl_target_ned: tuple[float, float, float] | None = None
        self.sp: OffboardSetpoint | None = None
        self.offboard.reset()
        self.failsafe.reboot()
        self._origin_pending = None
        #: EKF2_EV_DELAY as EKF2 read it at boot (``reboot_required``: a change waits for one)
        self._ev_delay_ms_at_boot = self.params.get("EKF2_EV_DELAY")
        self.estimator.set_params(ekf.EstimatorParams.from_px4(self._ekf2_param))
        self.estimator.reset()
        self.land_detector.reset(True)
        self.hover_thrust.reset(self.params.get("MPC_THR_HOVER"))
        self.control.reset()
        self.telemetry.reset(now_s)
        self.link.reset_codec()
        if self.gcs_telemetry is not None and self.gcs_link is not None:
            self.gcs_telemetry.reset(now_s)
            self.gcs_link.reset_codec()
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

    def available(self, now_s: float) -> Req:
        """What PX4's estimator checks and signals provide now (PX4 ``FailsafeFlags``), as
        the requirements of :mod:`sim.autopilot.mode_requirements`. Attitude and angular
        velocity come from the (true) attitude; manual control is never available."""
        out = Req.ANGULAR_VELOCITY | Req.ATTITUDE
        est = self._estimate
        if est.valid:
            out |= Req.LOCAL_POSITION | Req.LOCAL_POSITION_RELAXED | Req.LOCAL_ALT
            if self.ekf_origin is not None:  # EKF global_position_is_valid()
                out |= Req.GLOBAL_POSITION
        if self.home_ned is not None and self.home_global:
            out |= Req.HOME_POSITION
        if self.offboard.available(now_s) and not (
            self.sp is not None and self.sp.kind == "position" and not est.valid
        ):  # offboardCheck.cpp: position setpoints need a valid local position
            out |= Req.OFFBOARD_SIGNAL
        return out

    def _on_param_change(self, name: str, value: float) -> None:
        if name.startswith("MPC_"):
            self.control.set_mpc_params()
        elif name.startswith("EKF2_"):
            self.estimator.set_params(ekf.EstimatorParams.from_px4(self._ekf2_param))
        elif name == "COM_OF_LOSS_T":
            self.offboard.loss_timeout_s = value
        elif name == "LNDMC_TRIG_TIME":
            self.land_detector.set_trigger_time(value)
        elif name.startswith(("MC_", "IMU_")):
            self.control.set_inner_loop_param(name, value)
            if name.startswith("IMU_"):
                self._new_gyro_filter()

    def _ekf2_param(self, name: str) -> float:
        """As EKF2 uses it: ``EKF2_EV_DELAY`` (``@reboot_required``) as it was at boot."""
        return self._ev_delay_ms_at_boot if name == "EKF2_EV_DELAY" else self.params.get(name)

    # --- output helpers ---------------------------------------------------------------

    def send(self, msg: Any) -> None:
        if self._down_until_s is None:
            self.link.send(msg)

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT on every MAVLink instance (:meth:`MavlinkLink.send_statustext`)."""
        self.statustexts.append(text)
        if self._down_until_s is not None:
            return
        msg_id = (self.boot_count * 257 + len(self.statustexts)) & 0xFFFF or 1
        for link in self._links:
            link.send_statustext(severity, text.encode("ascii", "replace"), msg_id)

    def _announce(self, now_s: float) -> None:
        """A HEARTBEAT at once on every instance (after an arm, a disarm, a mode change)."""
        self.telemetry.send_heartbeat(now_s)
        if self.gcs_telemetry is not None:
            self.gcs_telemetry.send_heartbeat(now_s)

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
        """(R_ned_frd, q_ned_frd, omega_frd) as PX4 has them: EKF2's attitude
        (``vehicle_attitude``, :class:`ekf.AttitudeEstimator` on the noisy gyro) and the
        filtered, bias-corrected rate (``vehicle_angular_velocity``)."""
        if self._att_cache is not None:
            R, q, w = self._att_cache
            return R.copy(), q.copy(), w.copy()
        q_est = self.attitude_estimate.q_ned_frd
        if q_est is None:
            s = self.physics.state
            R = R_ned_frd_from_R_enu_flu(s.R_enu_flu)
            return R, matrix_to_quat(R), flu_to_frd(s.omega_flu_rad_s)
        return quat_to_matrix(q_est), q_est.copy(), self._omega_filtered_frd_rad_s.copy()

    def _new_gyro_filter(self) -> None:
        from sim.autopilot.rate_control import AngularVelocityFilter

        self.gyro_filter = AngularVelocityFilter(
            self.control.rc_params.rate, self.config.physics_rate_hz
        )

    def true_attitude(self) -> tuple[np.ndarray, np.ndarray]:
        """(R_ned_frd, omega_frd) of the true state."""
        s = self.physics.state
        return R_ned_frd_from_R_enu_flu(s.R_enu_flu), flu_to_frd(s.omega_flu_rad_s)

    @property
    def gyro_frd_rad_s(self) -> np.ndarray:
        """The last raw gyro sample PX4's inner loop read (FRD, rad/s)."""
        return self._gyro_frd_rad_s

    def prearm_failures(self, now_s: float) -> list[str]:
        """Why arming is refused now, PX4's texts first (``modeCheck.cpp`` for the current
        navigation state, ``rcAndDataLinkCheck.cpp`` for the GCS link), then the shim's own
        two rules (marked): landed, and an estimate within 30 deg of level."""
        out = mreq.arming_messages(self.mode, self.available(now_s))
        if self.gcs_lost and self.params.get("NAV_DLL_ACT") > 0:
            # v1.15: a GCS link is required only when NAV_DLL_ACT > 0 (the "no RC and no
            # GCS" rule is commented out there: "TODO: disabled for now due to MAVROS tests")
            out.append("No connection to the ground control station")
        if not self.land_detector.landed:
            out.append("vehicle not landed (shim rule)")
        R, _, _ = self.attitude()
        if not np.all(np.isfinite(R)) or math.acos(min(1.0, max(-1.0, float(R[2, 2])))) > (
            ARM_MAX_TILT_RAD
        ):
            out.append("attitude not level (shim rule)")
        return out

    # --- commands ----------------------------------------------------------------------

    def arm(self, now_s: float) -> int:
        if self.armed:
            return ACCEPTED
        failures = self.prearm_failures(now_s)
        if failures:
            # PX4 reports each failed check ("Preflight Fail: ...") and then refuses
            self.statustext(
                M.MAV_SEVERITY_CRITICAL, "Arming denied: Resolve system health failures first"
            )
            for reason in failures:
                self.statustext(M.MAV_SEVERITY_CRITICAL, f"Preflight Fail: {reason}")
            return TEMPORARILY_REJECTED
        self.armed = True
        self.arm_time_s = now_s
        self.taken_off = False
        self.failsafe_cause = ""
        self.failsafe.reset()
        self.control.pos_ctrl.reset()
        self.control.reset_inner_loop()
        self._set_home()
        self.statustext(M.MAV_SEVERITY_INFO, "Armed by external command")
        self._log_mode(now_s)
        self._announce(now_s)
        return ACCEPTED

    def disarm(self, now_s: float, reason: str, *, forced: bool = False) -> int:
        if not self.armed:
            return ACCEPTED
        ld = self.land_detector
        if not forced and not (ld.landed or ld.maybe_landed):  # Commander::disarm
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED
        self.armed = False
        self.failsafe_cause = ""
        self.failsafe.reset()
        # UserModeIntention::onDisarm: back to the last mode one may arm in (after a flight
        # in Offboard that is Offboard, which needs a fresh setpoint to arm again)
        self.user_mode = self._mode_after_disarm
        if self.mode is not FlightMode.TERMINATION:
            self.mode = self.user_mode
        self.statustext(M.MAV_SEVERITY_INFO, f"Disarmed by {reason}")
        self._log_mode(now_s)
        self._announce(now_s)
        return ACCEPTED

    def set_mode(self, mode: FlightMode, now_s: float, *, failsafe: str = "") -> None:
        """Fly ``mode`` now (the navigation state; the user's intention is not changed)."""
        changed = mode is not self.mode
        self.mode = mode
        self.failsafe_cause = failsafe
        self.enter_mode(mode)
        if changed:
            self._log_mode(now_s)
            self._announce(now_s)

    def change_user_mode(self, mode: FlightMode, now_s: float) -> None:
        """``UserModeIntention::change`` accepted: the intention, then the navigation state
        the failsafe leaves it (at once, as PX4's commander does in the same cycle)."""
        if mode is not self.user_mode:
            self.failsafe.user_mode_changed()
        self.user_mode = mode
        if (
            mode not in mreq.PREVENT_ARMING and mode is not FlightMode.TAKEOFF
        ) or mode is FlightMode.TERMINATION:
            self._mode_after_disarm = mode
        self._update_navigation_state(now_s)
        if self.mode is mode:
            self.enter_mode(mode)  # a repeated request restarts the mode (PX4 re-activates)

    def _log_mode(self, now_s: float) -> None:
        self.mode_log.append((time.monotonic(), self.mode.label, self.armed))

    def refuse_next_requests(self, mode: FlightMode, count: int) -> None:
        """Fault hook: refuse the next ``count`` requests for ``mode``."""
        self.refuse_mode_requests[mode] = count

    def request_mode(self, mode: FlightMode, now_s: float) -> int:
        """A mode command (DO_SET_MODE, NAV_LAND, NAV_TAKEOFF): ``Commander::handle_command``
        then ``UserModeIntention::change``. Disarmed, every mode is accepted, even one that
        cannot run (arming in it is then refused); armed, a mode that cannot run (manual
        control counted) is ``TEMPORARILY_REJECTED`` and nothing changes."""
        why = ""
        if self.armed:
            missing = mreq.unmet(mode, self.available(now_s))
            if missing:
                why = f"Switching to {mode.label} is currently not available"
        if not why and self.refuse_mode_requests.get(mode, 0) > 0:
            self.refuse_mode_requests[mode] -= 1
            why = f"{mode.label} refused (fault hook)"
        if self.mode is FlightMode.TERMINATION:
            why = "Flight terminated: reboot first"
        if why:
            self.statustext(M.MAV_SEVERITY_CRITICAL, why)
            return TEMPORARILY_REJECTED
        self.change_user_mode(mode, now_s)
        return ACCEPTED

    def enter_mode(self, mode: FlightMode) -> None:
        R, _, _ = self.attitude()
        yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
        self.control.pos_ctrl_needs_reset = True
        entry = mode_entry(mode, self._estimate.p_ned_m, yaw, self.params, self.home_ned)
        if entry is None:
            return
        self.hold_sp = entry.hold_sp
        if entry.rtl_target_ned is not None:
            self.rtl_target_ned = entry.rtl_target_ned
        if entry.takeoff_target_z_ned is not None:
            self.takeoff_target_z_ned = entry.takeoff_target_z_ned

    def _set_home(self) -> None:
        if self._estimate.valid:
            self.home_ned = self._estimate.p_ned_m.copy()
            self.home_global = self.ekf_origin is not None
            self.telemetry.next_due[M.MAVLINK_MSG_ID_HOME_POSITION] = 0.0

    # --- incoming messages ----------------------------------------------------------------

    def handle(self, msg: Any, now_s: float, *, from_gcs: bool = False) -> None:
        """One received message; ``from_gcs``: it came on the ground station's instance,
        which then carries the replies (ACK, PARAM_VALUE) and takes its stream requests."""
        if not from_gcs or self.gcs_link is None or self.gcs_telemetry is None:
            self.handlers.handle(msg, now_s)
            return
        link, telemetry = self.link, self.telemetry
        self.link, self.telemetry = self.gcs_link, self.gcs_telemetry
        try:
            self.handlers.handle(msg, now_s)
        finally:
            self.link, self.telemetry = link, telemetry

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
        # the IMU PX4 reads this period, and EKF2's attitude from it
        R_true, omega_true = self.true_attitude()
        gyro = self.imu_errors.gyro(now_s, omega_true, inner=True)
        self._gyro_frd_rad_s = gyro
        # PX4's sensors module filters the gyro whatever flies (vehicle_angular_velocity)
        w_f, _ = self.gyro_filter.update([float(c) for c in gyro], dt_s)
        self._omega_filtered_frd_rad_s = np.array(w_f)
        ev_yaw = self.estimator.fusing_yaw(now_s)  # EKF2_EV_CTRL bit 3
        self.attitude_estimate.update(
            now_s, dt_s, matrix_to_quat(R_true), gyro, heading_from_vision=ev_yaw
        )
        self._att_cache = None
        R, q, omega_frd = self.attitude()
        self._att_cache = (R, q, omega_frd)  # this tick's (readers get copies)
        was_landed = self.land_detector.landed
        v_for_ld = self._estimate.v_ned_m_s if self._estimate.valid else v_ned
        if self.land_detector.landed:
            self.ground_z_ned = float(self._estimate.p_ned_m[2])
        landed = modes.detect_landing(
            self.land_detector, self.hover_thrust, now_s, self.params.get,
            self.climb_rate_control(), armed=self.armed, thrust_norm=self.control.thrust_cmd,
            v_ned_m_s=v_for_ld, omega_frd_rad_s=omega_frd, a_ned_m_s2=a_ned, R_ned_frd=R,
            height_m=self.ground_z_ned - float(self._estimate.p_ned_m[2]),
        )  # fmt: skip
        if landed != was_landed:
            self._on_landed_change(landed, now_s, float(np.linalg.norm(v_ned)))
        if self.home_ned is None and self._estimate.valid and landed and not self.armed:
            self._set_home()
        pending = self._origin_pending
        if pending is not None and now_s >= pending[1]:
            self._origin_pending = None
            self.set_ekf_origin(*pending[0])
        self._commander(now_s)
        omega_cmd = self.control.rotor_speeds(now_s, dt_s, R, q, gyro, p_ned, v_ned, a_ned)
        self._step_physics(omega_cmd, dt_s)
        self.telemetry.update_battery(dt_s)
        self.telemetry.send_due(now_s)
        if self.gcs_telemetry is not None:
            self.gcs_telemetry.send_due(now_s)

    def climb_rate_control(self) -> tuple[bool, bool]:
        """(PX4's ``flag_control_climb_rate_enabled``, a descent commanded): :func:`climb_rate`."""
        return climb_rate(self.mode, self.sp, self.hold_sp)

    def _step_physics(self, omega_cmd: np.ndarray, dt_s: float) -> None:
        self.environment.apply(self.physics.state.t_s, self.physics)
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
        self._update_gcs_link(now_s)
        if not self.armed:
            self.failsafe.update(now_s, **self._failsafe_inputs(now_s, armed=False))
            self.failsafe_cause = ""
            self._update_navigation_state(now_s)
            return
        # auto-disarm (Commander::handleAutoDisarm): COM_DISARM_LAND seconds landed after a
        # takeoff, COM_DISARM_PRFLT seconds after arming without one; 0 or less disables
        if self.taken_off:
            t_land = self.params.get("COM_DISARM_LAND")
            if (
                t_land > 0
                and self.land_detector.landed
                and self.landed_since_s is not None
                and now_s - self.landed_since_s >= t_land
            ):
                self.disarm(now_s, "auto disarm on land", forced=True)
                return
        else:
            t_pre = self.params.get("COM_DISARM_PRFLT")
            if t_pre > 0 and now_s - self.arm_time_s >= t_pre:
                self.disarm(now_s, "auto preflight disarming", forced=True)
                return
        # takeoff done -> Hold (Commander: AUTO_TAKEOFF finished -> the intention is Hold;
        # without a global position Hold cannot run and the failsafe takes it to Land)
        if (
            self.mode is FlightMode.TAKEOFF
            and self._estimate.p_ned_m[2] <= self.takeoff_target_z_ned + 0.1
        ):
            self.change_user_mode(FlightMode.HOLD, now_s)
            flying: FlightMode = self.mode
            if flying is FlightMode.HOLD and self.hold_sp is not None:
                # PX4 loiters at the takeoff altitude, not where the switch happened
                x, y, _ = self.hold_sp.p_ned_m
                self.hold_sp = replace(self.hold_sp, p_ned_m=(x, y, self.takeoff_target_z_ned))
        self._update_navigation_state(now_s)

    def _failsafe_inputs(self, now_s: float, *, armed: bool) -> dict[str, Any]:
        p = self.params.get
        return {
            "armed": armed,
            "user_mode": self.user_mode,
            "available": self.available(now_s),
            "com_obl_rc_act": int(p("COM_OBL_RC_ACT")),
            # v1.18 has no COM_POSCTL_NAVL, v1.15 no COM_DLL_EXCEPT (sim.autopilot.versions)
            "com_posctl_navl": int(self.params.get("COM_POSCTL_NAVL", absent=0.0)),
            "nav_dll_act": int(p("NAV_DLL_ACT")),
            "nav_rcl_act": int(p("NAV_RCL_ACT")),
            "com_dll_except": int(self.params.get("COM_DLL_EXCEPT", absent=0.0)),
            "gcs_lost": self.gcs_lost,
            "com_fail_act_t_s": p("COM_FAIL_ACT_T"),
        }

    def _update_navigation_state(self, now_s: float) -> None:
        """``Commander::handleModeIntentionAndFailsafe``: nav_state = the failsafe's
        selected action's mode, or the user's intention (disarmed: always the intention)."""
        fs = self.failsafe
        before = fs.selected
        action = fs.update(now_s, **self._failsafe_inputs(now_s, armed=self.armed))
        if action is not before and action is not Action.NONE:
            nav = mode_from_action(action, self.user_mode)
            self.statustext(M.MAV_SEVERITY_CRITICAL, f"Failsafe activated: {fs.cause}: {nav.label}")
        elif action is Action.NONE and before is not Action.NONE and self.armed:
            self.statustext(M.MAV_SEVERITY_INFO, "Failsafe cleared")
        if action is Action.DISARM:
            self.disarm(now_s, f"failsafe ({fs.cause})", forced=True)
            return
        if action is Action.TERMINATE:
            if self.armed:
                self.disarm(now_s, f"flight termination ({fs.cause})", forced=True)
            self.set_mode(FlightMode.TERMINATION, now_s, failsafe=fs.cause)
            return
        nav = mode_from_action(action, self.user_mode)
        if nav is not self.mode:
            self.set_mode(nav, now_s, failsafe=fs.cause if action is not Action.NONE else "")
        else:
            self.failsafe_cause = fs.cause if action is not Action.NONE else ""

    def terminate(self, now_s: float, cause: str) -> None:
        """MAV_CMD_DO_FLIGHTTERMINATION: motors off at once; final until a reboot."""
        self.failsafe.terminated = True
        self.failsafe.cause = cause
        self._update_navigation_state(now_s)

    def on_gcs_heartbeat(self, now_s: float) -> None:
        """A MAV_TYPE_GCS HEARTBEAT (from any system: ``MavlinkReceiver``)."""
        if self.gcs_lost and self.gcs_heartbeat_s is not None:
            self.statustext(M.MAV_SEVERITY_INFO, "GCS connection regained")
        self.gcs_heartbeat_s = now_s
        self.gcs_lost = False

    def _update_gcs_link(self, now_s: float) -> None:
        """``Commander::dataLinkCheck``: lost ``COM_DL_LOSS_T`` after the last time the
        link's ``heartbeat_type_gcs`` was true (it stays true 2.5 s after a heartbeat)."""
        last = self.gcs_heartbeat_s
        if last is None or self.gcs_lost:
            return
        if now_s - last > GCS_HEARTBEAT_TIMEOUT_S + self.params.get("COM_DL_LOSS_T"):
            self.gcs_lost = True
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Connection to ground station lost")

    def request_ekf_origin(
        self, lat_deg: float, lon_deg: float, alt_m: float, now_s: float
    ) -> None:
        """SET_GPS_GLOBAL_ORIGIN: EKF2 takes it in its next cycle (:data:`EKF2_ORIGIN_LAG_S`)."""
        self._origin_pending = ((lat_deg, lon_deg, alt_m), now_s + EKF2_ORIGIN_LAG_S)

    def set_ekf_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """SET_GPS_GLOBAL_ORIGIN reached EKF2 (``EKF2::Run``, VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN)."""
        self.ekf_origin = (lat_deg, lon_deg, alt_m)
        self.telemetry.origin_changed()

    # --- status ------------------------------------------------------------------------------

    @property
    def estimate(self) -> ekf.PositionEstimate:
        return self._estimate


def climb_rate(
    mode: FlightMode, sp: OffboardSetpoint | None, hold_sp: PositionSetpoint | None
) -> tuple[bool, bool]:
    """(PX4's ``flag_control_climb_rate_enabled``, a descent commanded): the modes that
    control the climb rate (Hold, Land, Takeoff, Position, and position setpoints in
    offboard), and whether their setpoint descends (the land detector's ground-contact
    condition in those modes)."""
    if mode is FlightMode.OFFBOARD:
        if sp is None or sp.kind != "position" or sp.position is None:
            return False, False
        vz = sp.position.v_ned_m_s[2]
    elif mode in _CLIMB_RATE_MODES:
        vz = math.nan if hold_sp is None else hold_sp.v_ned_m_s[2]
    else:
        return False, False
    return True, math.isfinite(vz) and vz > modes.IN_DESCEND_VZ_M_S
