"""The MAVLink the shim receives (:class:`MessageHandlers`, a part of
:class:`sim.autopilot.vehicle.PX4Vehicle`): commands, the PARAM protocol, offboard
setpoints, external vision. It acts on the vehicle through :class:`HandlerVehicle`, the
commander state and calls it needs, not through the vehicle's class.

What it emulates:

* commands: COMMAND_ACK for every COMMAND_LONG / COMMAND_INT addressed to it;
  ``MAV_RESULT_UNSUPPORTED`` for commands it does not know; SET_MESSAGE_INTERVAL,
  GET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES honoured;
* PARAM protocol (REQUEST_LIST / REQUEST_READ / SET -> PARAM_VALUE, INT32 bytewise);
* setpoints: SET_ATTITUDE_TARGET (attitude + thrust when bit 128 is clear, else rates +
  thrust when roll and pitch rates are given: PX4's type-mask rules,
  :meth:`MessageHandlers._on_attitude_target`), SET_ACTUATOR_CONTROL_TARGET (PX4 1.13 only,
  with no offboard signal; see :meth:`MessageHandlers._on_actuators`),
  SET_POSITION_TARGET_LOCAL_NED (frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED,
  BODY_OFFSET_NED) into :class:`sim.autopilot.position_control.PositionController`;
* external vision: VISION_POSITION_ESTIMATE and ODOMETRY (LOCAL_NED / LOCAL_FRD frames, and
  from v1.14 LOCAL_ENU / LOCAL_FLU converted; vision estimator types) into
  :class:`sim.autopilot.ekf.VisionEstimator`, as EKF2 takes
  them (ATT_POS_MOCAP and mocap-typed ODOMETRY are refused as EKF2 ignores them);
* TIMESYNC answered.
"""

from __future__ import annotations

import math
import typing
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from companion.frames import wrap_angle
from sim.autopilot import modes
from sim.autopilot.ekf import PositionEstimate, VisionEstimator
from sim.autopilot.link import MavlinkLink, mavlink
from sim.autopilot.modes import FlightMode
from sim.autopilot.params import ParamStore, decode_value, encode_value
from sim.autopilot.position_control import PositionSetpoint
from sim.autopilot.setpoints import OffboardSetpoint
from sim.autopilot.settings import AutopilotConfig
from sim.autopilot.telemetry import DEFAULT_STREAM_RATES_HZ, TelemetryStreams
from sim.autopilot.timesync import Timesync
from sim.autopilot.versions import Px4Rules

M = mavlink  # MAVLink constants
# MAV_RESULT (typed: pymavlink's constants are untyped)
ACCEPTED: int = 0
TEMPORARILY_REJECTED: int = 1
DENIED: int = 2
UNSUPPORTED: int = 3
KILL_MAGIC = 21196
# ATTITUDE_TARGET_TYPEMASK bits (MAVLink common.xml)
ATT_IGNORE_ROLL_RATE = 1
ATT_IGNORE_PITCH_RATE = 2
ATT_IGNORE_YAW_RATE = 4
ATT_THRUST_BODY_SET = 32
ATT_IGNORE_THROTTLE = 64
ATT_IGNORE_ATTITUDE = 128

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


class HandlerVehicle(Protocol):
    """What :class:`MessageHandlers` reads, writes and calls on its vehicle (PX4's
    commander, estimator and link state); :class:`sim.autopilot.vehicle.PX4Vehicle` is one."""

    config: AutopilotConfig
    link: MavlinkLink
    telemetry: TelemetryStreams
    params: ParamStore
    rules: Px4Rules
    estimator: VisionEstimator
    offboard: modes.OffboardSignal
    timesync: Timesync
    sysid: int
    compid: int
    boot_s: float
    armed: bool
    mode: FlightMode
    home_ned: np.ndarray | None
    sp: OffboardSetpoint | None
    rejected_setpoints: int
    rx_counts: dict[str, int]
    nonfinite_rx: dict[str, int]
    ignored_messages: dict[str, int]
    setpoint_log: deque[tuple[float, str, tuple[float, ...]]]

    @property
    def booting(self) -> bool: ...

    @property
    def estimate(self) -> PositionEstimate: ...

    def send(self, msg: Any) -> None: ...

    def statustext(self, severity: int, text: str) -> None: ...

    def attitude(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def arm(self, now_s: float) -> int: ...

    def disarm(self, now_s: float, reason: str, *, forced: bool = False) -> int: ...

    def request_mode(self, mode: FlightMode, now_s: float) -> int: ...

    def terminate(self, now_s: float, cause: str) -> None: ...

    def reboot(self, now_s: float, downtime_s: float) -> None: ...

    def on_gcs_heartbeat(self, now_s: float) -> None: ...

    def request_ekf_origin(
        self, lat_deg: float, lon_deg: float, alt_m: float, now_s: float
    ) -> None: ...


class MessageHandlers:
    """What the vehicle does with each message it receives (:meth:`handle`), and the
    commands it answers (:meth:`command`). Acts on the vehicle it belongs to."""

    def __init__(self, vehicle: HandlerVehicle) -> None:
        self.vehicle = vehicle
        self._reboot_requested = False
        self._vision_warned: set[str] = set()

    # --- commands -------------------------------------------------------------------------

    def ack(self, msg: Any, result: int, progress: int = 0) -> None:
        v = self.vehicle
        v.send(
            v.link.mav.command_ack_encode(
                msg.command, result, progress, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def command(self, msg: Any, now_s: float) -> int:
        v = self.vehicle
        c = msg.command
        p1, p2, p3 = float(msg.param1), float(msg.param2), float(msg.param3)
        if c in v.rules.removed_commands:
            return UNSUPPORTED  # v1.18: the legacy request commands are gone (versions.py)
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            forced = round(p2) == KILL_MAGIC if math.isfinite(p2) else False
            if p1 == 1.0:
                return v.arm(now_s)  # PX4 runs pre-arm checks for external commands
            if p1 == 0.0:
                return v.disarm(now_s, "kill" if forced else "external command", forced=forced)
            return DENIED
        if c == M.MAV_CMD_DO_SET_MODE:
            mode = modes.mode_from_set_mode_command(p1, p2, p3)
            if mode is None:
                v.statustext(M.MAV_SEVERITY_CRITICAL, "Mode not emulated by the shim")
                return TEMPORARILY_REJECTED
            return v.request_mode(mode, now_s)
        if c == M.MAV_CMD_NAV_LAND:
            result = v.request_mode(FlightMode.LAND, now_s)
            if result == ACCEPTED:
                v.statustext(M.MAV_SEVERITY_INFO, "Landing at current position")
            return result
        if c == M.MAV_CMD_NAV_TAKEOFF:
            return v.request_mode(FlightMode.TAKEOFF, now_s)
        if c == M.MAV_CMD_DO_FLIGHTTERMINATION:
            if p1 > 0.5 and v.armed:
                v.terminate(now_s, "flight termination command")
                return ACCEPTED
            return DENIED
        if c == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(p1), p2, now_s)
        if c == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p1)
            interval = v.telemetry.streams.get(mid)
            us = -1 if interval is None or interval <= 0 else int(interval * 1e6)
            v.send(v.link.mav.message_interval_encode(mid, us))
            return ACCEPTED
        if c == M.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(int(p1), now_s)
        if c == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            v.telemetry.send_autopilot_version()
            return ACCEPTED
        if c == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if p1 == 1.0 and not v.armed:
                self._reboot_requested = True
                return ACCEPTED
            return DENIED
        return UNSUPPORTED

    def _set_interval(self, mid: int, interval_us: float, now_s: float) -> int:
        v = self.vehicle
        if mid not in DEFAULT_STREAM_RATES_HZ:
            return DENIED
        streams = v.telemetry.streams
        if interval_us == 0:
            streams[mid] = 1.0 / DEFAULT_STREAM_RATES_HZ[mid]
        elif interval_us < 0:
            streams[mid] = -1.0
        else:
            streams[mid] = max(interval_us * 1e-6, 0.001)
        v.telemetry.next_due[mid] = now_s
        return ACCEPTED

    def _request_message(self, mid: int, now_s: float) -> int:
        v = self.vehicle
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            v.telemetry.send_autopilot_version()
            return ACCEPTED
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION and v.home_ned is None:
            return DENIED  # PX4 has no home yet either
        if mid in DEFAULT_STREAM_RATES_HZ:
            v.telemetry.send_stream(mid, now_s)
            return ACCEPTED
        return UNSUPPORTED

    # --- incoming messages ----------------------------------------------------------------

    def handle(self, msg: Any, now_s: float) -> None:
        v = self.vehicle
        if v.booting:
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (v.sysid, v.compid):
            return  # our own messages echoed back
        t = msg.get_type()
        v.rx_counts[t] = v.rx_counts.get(t, 0) + 1
        fields = _CHECKED_FIELDS.get(t)
        if fields is not None:
            values = _field_values(msg, fields)
            if not all(math.isfinite(x) for x in values):
                v.nonfinite_rx[t] = v.nonfinite_rx.get(t, 0) + 1
            if t in _SETPOINT_TYPES:
                v.setpoint_log.append((now_s, t, values))
        handler = self._handlers.get(t)
        if handler is not None:
            handler(self, msg, now_s)

    def _for_us(self, msg: Any) -> bool:
        v = self.vehicle
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, v.sysid) and tc in (0, v.compid)

    def _on_command(self, msg: Any, now_s: float) -> None:
        v = self.vehicle
        if not self._for_us(msg):
            return
        self._reboot_requested = False
        result = self.command(msg, now_s)
        self.ack(msg, result)
        if self._reboot_requested:
            v.reboot(now_s, 0.5)

    def _on_param_request_list(self, msg: Any, now_s: float) -> None:
        v = self.vehicle
        if not self._for_us(msg):
            return
        for i, name in enumerate(v.params.names()):
            self._send_param(name, i)

    def _on_param_request_read(self, msg: Any, now_s: float) -> None:
        v = self.vehicle
        if not self._for_us(msg):
            return
        name = _param_name(msg.param_id)
        if msg.param_index >= 0:
            by_index = v.params.by_index(msg.param_index)
            if by_index is None:
                return
            name = by_index
        if name in v.params:
            self._send_param(name)

    def _on_param_set(self, msg: Any, now_s: float) -> None:
        v = self.vehicle
        if not self._for_us(msg):
            return
        name = _param_name(msg.param_id)
        if name not in v.params:
            return  # PX4 stays silent for unknown names (the client times out)
        value = decode_value(msg.param_type, msg.param_value)
        try:
            v.params.set(name, value)
        except ValueError as exc:
            v.statustext(M.MAV_SEVERITY_ERROR, f"param {exc}")
        self._send_param(name)  # the (possibly unchanged) value confirms or refuses

    def _send_param(self, name: str, index: int | None = None) -> None:
        v = self.vehicle
        spec = v.params.spec(name)
        v.send(
            v.link.mav.param_value_encode(
                name.encode("ascii"),
                encode_value(spec, v.params.get(name)),
                spec.mav_type,
                len(v.params),
                v.params.index(name) if index is None else index,
            )
        )

    def _on_attitude_target(self, msg: Any, now_s: float) -> None:
        """SET_ATTITUDE_TARGET as PX4 reads it (``mavlink_receiver.cpp``
        ``handle_message_set_attitude_target``, the same in the v1.13-era and v1.15 files):

        * attitude not ignored (bit 128 clear): the attitude branch wins. The quaternion and
          thrust go to ``vehicle_attitude_setpoint``; the roll and pitch rates are dropped and
          the yaw rate (unless bit 4) becomes ``yaw_sp_move_rate``, a yaw-rate feed-forward
          about world down in ``mc_att_control`` (``AttitudeControl::update``);
        * else, roll *and* pitch rates un-ignored (bits 1, 2 clear): ``vehicle_rates_setpoint``
          with an ignored yaw as NaN (``mc_rate_control`` then holds the current yaw rate);
        * else PX4 publishes nothing, not even ``offboard_control_mode``: no offboard signal.

        Throttle ignored (bit 64): the setpoint's ``thrust_body`` stays zero (zero thrust);
        bit 32 (``THRUST_BODY_SET``, attitude branch) takes ``thrust_body`` instead. A
        non-finite value in a field used is refused (a shim rule: bad input stops here)."""
        v = self.vehicle
        if not self._for_us(msg):
            return
        mask = int(msg.type_mask)
        attitude = not mask & ATT_IGNORE_ATTITUDE
        body_rates = not mask & (ATT_IGNORE_ROLL_RATE | ATT_IGNORE_PITCH_RATE)
        yaw_rate = math.nan if mask & ATT_IGNORE_YAW_RATE else float(msg.body_yaw_rate)
        if not attitude and not body_rates:
            key = "SET_ATTITUDE_TARGET (no attitude, no roll and pitch rates)"
            v.ignored_messages[key] = v.ignored_messages.get(key, 0) + 1
            return
        if attitude and mask & ATT_THRUST_BODY_SET:
            thrust_body = getattr(msg, "thrust_body", None) or [0.0, 0.0, 0.0]
            thrust = -float(thrust_body[2])  # multicopter: the thrust is -z (FRD)
        else:
            thrust = 0.0 if mask & ATT_IGNORE_THROTTLE else float(msg.thrust)
        used = [thrust] if math.isnan(yaw_rate) else [thrust, yaw_rate]
        if not attitude:
            used += [float(msg.body_roll_rate), float(msg.body_pitch_rate)]
        if not all(math.isfinite(x) for x in used):
            v.rejected_setpoints += 1
            return
        thrust = min(1.0, max(0.0, thrust))
        if attitude:
            q = np.array(msg.q, dtype=float)
            n = float(np.linalg.norm(q))
            if not (math.isfinite(n) and n > 0.5):
                v.rejected_setpoints += 1
                return
            v.sp = OffboardSetpoint(
                "attitude", now_s, np.zeros(3), q / n, thrust, yawspeed_ff_rad_s=yaw_rate
            )
        else:
            rates = np.array([msg.body_roll_rate, msg.body_pitch_rate, yaw_rate], float)
            v.sp = OffboardSetpoint("rates", now_s, rates, None, thrust)
        v.offboard.on_setpoint(now_s)

    def _on_actuators(self, msg: Any, now_s: float) -> None:
        """SET_ACTUATOR_CONTROL_TARGET, as PX4 1.13 read it (``mavlink_receiver.cpp``
        ``handle_message_set_actuator_control_target``, the v1.13-era file: the one with
        this handler *and* ``offboard_control_mode`` published by the receiver): it
        publishes an ``offboard_control_mode`` with **no flag set**, and only in Offboard
        group 0 as ``actuator_controls_0`` (``controls[0..2]`` normalised roll, pitch, yaw
        torque, -1..1, FRD; ``controls[3]`` the thrust, 0..1) for the mixer. That era's
        commander (``Commander::offboard_control_update``) counts an offboard_control_mode
        as the signal only with a flag set: this message alone never gives the offboard
        signal, so Offboard cannot be entered on it, and in Offboard the signal is lost
        ``COM_OF_LOSS_T`` after the last flagged setpoint (the failsafe acts); until then
        the torques fly. (PX4 SITL with lockstep ignores the message altogether.)
        ``nonpx4_actuator_offboard`` (a test mode, not PX4) counts it as the signal.
        PX4 >= 1.14 removed the message (PX4-Autopilot #20837): ignored (counted)."""
        v = self.vehicle
        if v.config.px4_version != "1.13":
            v.ignored_messages["SET_ACTUATOR_CONTROL_TARGET"] = (
                v.ignored_messages.get("SET_ACTUATOR_CONTROL_TARGET", 0) + 1
            )
            return
        if not self._for_us(msg) or msg.group_mlx != 0:
            return
        u = np.array(msg.controls[:4], dtype=float)
        if not np.all(np.isfinite(u)):
            v.rejected_setpoints += 1
            return
        torque = np.clip(u[:3], -1.0, 1.0)
        thrust = float(np.clip(u[3], 0.0, 1.0))
        if v.config.nonpx4_actuator_offboard:  # the test mode: not PX4
            v.sp = OffboardSetpoint("actuators", now_s, thrust_norm=thrust, torque_norm_frd=torque)
            v.offboard.on_setpoint(now_s)
            return
        key = "SET_ACTUATOR_CONTROL_TARGET (PX4 1.13: no offboard_control_mode flag)"
        v.ignored_messages[key] = v.ignored_messages.get(key, 0) + 1
        if v.mode is FlightMode.OFFBOARD:  # "Publish actuator controls only once in OFFBOARD"
            v.sp = OffboardSetpoint("actuators", now_s, thrust_norm=thrust, torque_norm_frd=torque)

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
            self.vehicle.rejected_setpoints += 1
            return
        R, _, _ = self.vehicle.attitude()
        heading = math.atan2(float(R[1, 0]), float(R[0, 0]))
        p_est = self.vehicle.estimate.p_ned_m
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
            self.vehicle.rejected_setpoints += 1
            return
        sp = PositionSetpoint(
            p_ned_m=(pos[0], pos[1], pos[2]),
            v_ned_m_s=(vel[0], vel[1], vel[2]),
            a_ned_m_s2=(acc[0], acc[1], acc[2]),
            yaw_rad=yaw,
            yawspeed_rad_s=yawspeed,
        )
        self.vehicle.sp = OffboardSetpoint("position", now_s, position=sp)
        self.vehicle.offboard.on_setpoint(now_s)

    def _on_vision(self, msg: Any, now_s: float) -> None:
        """External vision, as PX4 >= 1.14 maps it (PX4 guide "Using Vision or Motion
        Capture Systems", ``MavlinkReceiver::handle_message_odometry``): EKF2 fuses
        VISION_POSITION_ESTIMATE and ODOMETRY with ``frame_id`` LOCAL_NED or LOCAL_FRD and
        estimator type VISION, VIO or UNKNOWN. ODOMETRY with estimator MOCAP, another frame
        (MAVSDK's ``MavFrame.MOCAP_NED`` is frame 14) and ATT_POS_MOCAP go to PX4's mocap
        topic, which EKF2 does not read: counted as rejected, with one STATUSTEXT warning
        (a shim courtesy; PX4 only logs it on its console)."""
        v = self.vehicle
        t = msg.get_type()
        reason = ""
        if t == "ATT_POS_MOCAP":
            reason = "ATT_POS_MOCAP is not fused by EKF2 (send VISION_POSITION_ESTIMATE)"
        elif t == "ODOMETRY":
            v13 = v.config.px4_version == "1.13"
            frames = _ODOM_FRAMES_1_13 if v13 else _ODOM_FRAMES
            if msg.frame_id not in frames:
                names = " or ".join(_ODOM_FRAME_NAMES[f] for f in frames)
                reason = f"ODOMETRY frame {msg.frame_id} not supported ({names})"
            elif msg.estimator_type not in (_ODOM_ESTIMATORS_1_13 if v13 else _ODOM_ESTIMATORS):
                reason = f"ODOMETRY estimator {msg.estimator_type} is not fused by EKF2"
        if reason:
            v.estimator.rejected += 1
            if reason not in self._vision_warned:
                self._vision_warned.add(reason)
                v.statustext(M.MAV_SEVERITY_WARNING, reason)
            return
        # mavlink_receiver.cpp: timestamp_sample = _mavlink_timesync.sync_stamp(time_usec):
        # the companion's stamp in PX4 time once PX4's TIMESYNC converged, else the arrival
        stamp_us = int(getattr(msg, "time_usec" if t == "ODOMETRY" else "usec", 0))
        now_us = int((now_s - v.boot_s) * 1e6)
        sample_s = v.boot_s + v.timesync.sync_stamp(stamp_us, now_us) * 1e-6
        cov = getattr(msg, "pose_covariance" if t == "ODOMETRY" else "covariance", None)
        var = float(cov[0]) if cov is not None and len(cov) > 0 else math.nan
        p = np.array([msg.x, msg.y, msg.z], dtype=float)
        if t == "ODOMETRY":
            # v1.14+ handle_message_odometry: LOCAL_ENU becomes NED (y, x, -z; variance of
            # y first), LOCAL_FLU becomes FRD (x, -y, -z); the quaternion is copied as it is
            if msg.frame_id == M.MAV_FRAME_LOCAL_ENU:
                p = np.array([msg.y, msg.x, -msg.z], dtype=float)
                var = float(cov[6]) if cov is not None and len(cov) > 6 else math.nan
            elif msg.frame_id == M.MAV_FRAME_LOCAL_FLU:
                p = np.array([msg.x, -msg.y, -msg.z], dtype=float)
        v.estimator.on_vision(
            now_s,
            p,
            sample_time_s=sample_s,
            reset_counter=int(getattr(msg, "reset_counter", 0)),
            variance_m2=var if math.isfinite(var) else math.nan,
        )

    def _on_heartbeat(self, msg: Any, now_s: float) -> None:
        """``MavlinkReceiver::handle_message_heartbeat``: a MAV_TYPE_GCS heartbeat from any
        system is the GCS link; a companion's (MAV_TYPE_ONBOARD_CONTROLLER) is not."""
        if msg.type == M.MAV_TYPE_GCS:
            self.vehicle.on_gcs_heartbeat(now_s)

    def _on_set_gps_global_origin(self, msg: Any, now_s: float) -> None:
        """``handle_message_set_gps_global_origin``: for this system only, it publishes
        VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN for EKF2 and *then at once* answers with
        ``handle_request_message_command(GPS_GLOBAL_ORIGIN)``: the origin EKF2 has *now*
        (the old one, or none), before EKF2 took the new one in its next cycle; the change
        is streamed when EKF2 applied it. No COMMAND_ACK: it is a message, not a command."""
        v = self.vehicle
        if msg.target_system != v.sysid:
            return
        lat, lon, alt = msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3
        if not (
            math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90.0 and abs(lon) <= 180.0
        ):
            return
        v.request_ekf_origin(lat, lon, alt, now_s)
        v.telemetry.origin_changed()  # the stream's answer: the origin before this one

    def _on_timesync(self, msg: Any, now_s: float) -> None:
        """``mavlink_timesync.cpp``: a request (``tc1 = 0``) is answered at once with PX4's
        time; an answer to PX4's own request feeds its clock estimate (:mod:`timesync`)."""
        v = self.vehicle
        now_ns = int((now_s - v.boot_s) * 1e9)
        if msg.tc1 == 0:
            v.send(v.link.mav.timesync_encode(now_ns, msg.ts1))
        elif msg.tc1 > 0:
            v.timesync.update(now_ns // 1000, int(msg.tc1), int(msg.ts1))

    _handlers: typing.ClassVar[dict[str, Callable[[MessageHandlers, Any, float], None]]] = {}


#: ODOMETRY frames and estimator types EKF2 gets as vision (``handle_message_odometry``):
#: v1.14+ converts LOCAL_ENU and LOCAL_FLU and takes NAIVE; the v1.13-era file took only
#: LOCAL_NED and LOCAL_FRD, estimators VISION, VIO and UNKNOWN
_ODOM_FRAMES = (
    M.MAV_FRAME_LOCAL_NED,
    M.MAV_FRAME_LOCAL_ENU,
    M.MAV_FRAME_LOCAL_FRD,
    M.MAV_FRAME_LOCAL_FLU,
)
_ODOM_FRAMES_1_13 = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_FRD)
_ODOM_FRAME_NAMES = {
    M.MAV_FRAME_LOCAL_NED: "LOCAL_NED",
    M.MAV_FRAME_LOCAL_ENU: "LOCAL_ENU",
    M.MAV_FRAME_LOCAL_FRD: "LOCAL_FRD",
    M.MAV_FRAME_LOCAL_FLU: "LOCAL_FLU",
}
_ODOM_ESTIMATORS_1_13 = (
    M.MAV_ESTIMATOR_TYPE_UNKNOWN,
    M.MAV_ESTIMATOR_TYPE_VISION,
    M.MAV_ESTIMATOR_TYPE_VIO,
)
_ODOM_ESTIMATORS = (*_ODOM_ESTIMATORS_1_13, M.MAV_ESTIMATOR_TYPE_NAIVE)


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


MessageHandlers._handlers = {
    "COMMAND_LONG": MessageHandlers._on_command,
    "COMMAND_INT": MessageHandlers._on_command,
    "PARAM_REQUEST_LIST": MessageHandlers._on_param_request_list,
    "PARAM_REQUEST_READ": MessageHandlers._on_param_request_read,
    "PARAM_SET": MessageHandlers._on_param_set,
    "SET_ATTITUDE_TARGET": MessageHandlers._on_attitude_target,
    "SET_ACTUATOR_CONTROL_TARGET": MessageHandlers._on_actuators,
    "SET_POSITION_TARGET_LOCAL_NED": MessageHandlers._on_position_target,
    "VISION_POSITION_ESTIMATE": MessageHandlers._on_vision,
    "ODOMETRY": MessageHandlers._on_vision,
    "ATT_POS_MOCAP": MessageHandlers._on_vision,
    "TIMESYNC": MessageHandlers._on_timesync,
    "HEARTBEAT": MessageHandlers._on_heartbeat,
    "SET_GPS_GLOBAL_ORIGIN": MessageHandlers._on_set_gps_global_origin,
}
