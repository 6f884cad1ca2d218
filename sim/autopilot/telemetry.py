"""The telemetry the shim sends (:class:`TelemetryStreams`, a part of
:class:`sim.autopilot.vehicle.PX4Vehicle`), and the battery model it reports. It reads the
vehicle through :class:`TelemetryVehicle`, the state it reports, not the vehicle's class.

What it emulates:

* identity: HEARTBEAT at 1 Hz from component 1 (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4,
  ``base_mode`` custom | armed, PX4 ``custom_mode``), and at once after every arm or mode
  change; AUTOPILOT_VERSION (PX4 1.15.0, or 1.13.3 with ``px4_version = "1.13"``);
  HOME_POSITION (set when the position first becomes valid on the ground and on arming);
* telemetry at PX4's "onboard" link rates (``mavlink_main.cpp``, MAVLINK_MODE_ONBOARD):
  ATTITUDE 100 Hz, ATTITUDE_QUATERNION 50, HIGHRES_IMU 50, LOCAL_POSITION_NED 30,
  ODOMETRY 30, ATTITUDE_TARGET 10, EXTENDED_SYS_STATE 5, SYS_STATUS 5, BATTERY_STATUS 0.5,
  HOME_POSITION 0.5, HEARTBEAT 1;
* the EKF global origin: GPS_GLOBAL_ORIGIN once one is set and at each change (mavlink
  ``streams/GPS_GLOBAL_ORIGIN.hpp``: only while valid; at once after a
  SET_GPS_GLOBAL_ORIGIN, ``MavlinkReceiver::handle_message_set_gps_global_origin``), and
  GLOBAL_POSITION_INT while the global position is valid (EKF2 publishes
  ``vehicle_global_position`` only then), at 10 Hz (a shim choice); HOME_POSITION's
  latitude and longitude from that origin when there is one;
* bad data on demand (fault row 26, :class:`sim.autopilot.faults.DataFaults`, the control
  channel's ``bad_telemetry``): HIGHRES_IMU, ATTITUDE / ATTITUDE_QUATERNION and
  LOCAL_POSITION_NED with non-finite, implausible or frozen values or shifted stamps, on
  the companion's link only.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from companion.frames import euler_zyx_from_R, flu_to_frd
from sim.autopilot import modes
from sim.autopilot.cascade import ControlCascade
from sim.autopilot.ekf import PositionEstimate
from sim.autopilot.faults import DataFaults
from sim.autopilot.link import MavlinkLink, mavlink
from sim.autopilot.params import ParamStore
from sim.autopilot.settings import AutopilotConfig
from sim.imu_model import HIGHRES_AVERAGE_S, ImuErrorModel
from sim.vehicle import PhysicsModel

M = mavlink  # MAVLink constants
#: AUTOPILOT_VERSION.flight_sw_version: (major << 24) | (minor << 16) | (patch << 8) | type,
#: type 255 = FIRMWARE_VERSION_TYPE_OFFICIAL (src/lib/version/version.c)
PX4_VERSIONS = {
    "1.18": (1 << 24) | (18 << 16) | (0 << 8) | 255,
    "1.15": (1 << 24) | (15 << 16) | (0 << 8) | 255,
    "1.13": (1 << 24) | (13 << 16) | (3 << 8) | 255,
}
#: Earth's field for HIGHRES_IMU's magnetometer, NED, gauss (Zurich, as PX4 SITL)
_MAG_NED_GAUSS = np.array([0.21, 0.015, 0.43])

#: default telemetry rates (Hz) of PX4's onboard link
DEFAULT_STREAM_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_ODOMETRY: 30.0,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    M.MAVLINK_MSG_ID_TIMESYNC: 10.0,  # PX4's own requests (mavlink_main.cpp, Onboard mode)
}
#: messages REQUEST_MESSAGE / SET_MESSAGE_INTERVAL can ask for
STREAMABLE = frozenset(DEFAULT_STREAM_RATES_HZ) | {
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
}
R_EARTH_M = 6378137.0


#: a ground station's instance (PX4 ``MAV_0_MODE`` Normal, SITL's 14550): a smaller set at
#: lower rates (``mavlink_main.cpp`` ``configure_streams_to_default``, Normal mode; the
#: rates here are the shim's, close to PX4's, not copied from it)
NORMAL_STREAM_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}


class Power:
    """The vehicle's battery draw (what SYS_STATUS and BATTERY_STATUS report)."""

    def __init__(self) -> None:
        self.current_a = 0.5
        self.used_mah = 0.0


class TelemetryVehicle(Protocol):
    """What :class:`TelemetryStreams` reads of its vehicle (the state PX4 reports);
    :class:`sim.autopilot.vehicle.PX4Vehicle` is one."""

    config: AutopilotConfig
    link: MavlinkLink
    control: ControlCascade
    params: ParamStore
    physics: PhysicsModel
    imu_errors: ImuErrorModel
    sysid: int
    boot_s: float
    armed: bool
    mode: modes.FlightMode
    failsafe_cause: str
    cpu_load: float
    home_ned: np.ndarray | None
    ekf_origin: tuple[float, float, float] | None

    @property
    def booting(self) -> bool: ...

    @property
    def estimate(self) -> PositionEstimate: ...

    @property
    def gyro_frd_rad_s(self) -> np.ndarray: ...

    def time_boot_ms(self, now_s: float) -> int: ...

    def landed_state(self) -> modes.LandedState: ...

    def attitude(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def prearm_failures(self, now_s: float) -> list[str]: ...


class TelemetryStreams:
    """The vehicle's outgoing streams: their schedule (``streams``: interval in s per
    message id, <= 0 when off; ``next_due``), what each message carries, and the battery
    it reports. Reads the state of the vehicle it belongs to."""

    def __init__(
        self,
        vehicle: TelemetryVehicle,
        link: MavlinkLink | None = None,
        rates_hz: dict[int, float] | None = None,
        power: Power | None = None,
    ) -> None:
        self.vehicle = vehicle
        #: this MAVLink instance's link (the onboard one unless given)
        self.link = link if link is not None else vehicle.link
        self.rates_hz = rates_hz if rates_hz is not None else DEFAULT_STREAM_RATES_HZ
        #: the battery (one per vehicle, shared by its MAVLink instances)
        self.power = power if power is not None else Power()
        self.streams: dict[int, float] = {}
        self.next_due: dict[int, float] = {}
        #: bad values or stamps injected into the streams (fault row 26; off by default)
        self.data_faults = DataFaults()

    def _send(self, msg: Any) -> None:
        if not self.vehicle.booting:
            self.link.send(msg)

    def reset(self, now_s: float) -> None:
        """At every boot: a full battery, PX4's default rates, every stream due now."""
        self.power.used_mah = 0.0
        self.streams = {mid: 1.0 / hz for mid, hz in self.rates_hz.items()}
        self.next_due = {mid: now_s for mid in self.streams}

    def update_battery(self, dt_s: float) -> None:
        v = self.vehicle
        if v.armed:
            # about 18 A at hover for this class of vehicle, 2 A idle, linear in thrust
            amps = 2.0 + 18.0 * v.control.thrust_cmd / max(v.params.get("MPC_THR_HOVER"), 0.05)
            self.power.used_mah += amps * dt_s / 3.6
        else:
            amps = 0.5
            self.power.used_mah += amps * dt_s / 3.6
        self.power.current_a = amps

    def send_due(self, now_s: float) -> None:
        v = self.vehicle
        for mid, interval in self.streams.items():
            if interval <= 0.0 or now_s < self.next_due[mid]:
                continue
            if mid == M.MAVLINK_MSG_ID_HOME_POSITION and v.home_ned is None:
                continue
            if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT and not (
                v.ekf_origin is not None and v.estimate.valid
            ):
                continue
            # absolute schedule; skip missed slots instead of bursting
            due = self.next_due[mid] + interval
            self.next_due[mid] = due if due > now_s else now_s + interval
            self.send_stream(mid, now_s)

    def send_heartbeat(self, now_s: float) -> None:
        v = self.vehicle
        if self.link.faults.heartbeats_stopped(now_s):
            return
        if not v.armed:
            state = M.MAV_STATE_STANDBY
        elif v.failsafe_cause:
            state = M.MAV_STATE_CRITICAL
        else:
            state = M.MAV_STATE_ACTIVE
        self._send(
            self.link.mav.heartbeat_encode(
                M.MAV_TYPE_QUADROTOR,
                M.MAV_AUTOPILOT_PX4,
                modes.base_mode(v.armed),
                v.mode.custom_mode,
                state,
            )
        )

    def send_autopilot_version(self) -> None:
        v = self.vehicle
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | (1024 if v.config.px4_version == "1.13" else 0)  # SET_ACTUATOR_TARGET (<= 1.13)
            | M.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
            | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        self._send(
            self.link.mav.autopilot_version_encode(
                caps,
                PX4_VERSIONS[v.config.px4_version],
                0,
                0,
                0,
                list(b"simshim\x00"),
                [0] * 8,
                [0] * 8,
                0x26AC,  # PX4's vendor id in SITL
                0x0011,
                0x5349_4D00_0000_0000 + v.sysid,
            )
        )

    def send_stream(self, mid: int, now_s: float) -> None:
        v = self.vehicle
        mav = self.link.mav
        tb = v.time_boot_ms(now_s)
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            self.send_heartbeat(now_s)
            return
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.send_autopilot_version()
            return
        if mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            self._send(
                mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, int(v.landed_state()))
            )
            return
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            self._send_sys_status(now_s)
            return
        if mid == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            self._send_battery()
            return
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            self._send_home()
            return
        if mid == M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            self.origin_changed()
            return
        if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            self._send_global_position(tb)
            return
        if mid == M.MAVLINK_MSG_ID_TIMESYNC:
            # a request: tc1 = 0, ts1 = PX4's time (ns); answers feed v.timesync
            self._send(mav.timesync_encode(0, int((now_s - v.boot_s) * 1e9)))
            return
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            a = v.control.att_sp
            qt = a.q_ned_frd if a.q_ned_frd is not None else np.array([1.0, 0.0, 0.0, 0.0])
            w = a.omega_frd_rad_s
            self._send(
                mav.attitude_target_encode(
                    tb,
                    a.type_mask,
                    list(map(float, qt)),
                    float(w[0]),
                    float(w[1]),
                    float(w[2]),
                    float(a.thrust),
                )
            )
            return
        R, q, omega = v.attitude()
        df = self.data_faults
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch, yaw = euler_zyx_from_R(R)
            t, att = df.apply("attitude", "ATTITUDE", now_s, tb * 1e-3, (roll, pitch, yaw, *omega))
            self._send(mav.attitude_encode(_ms(t), *map(float, att)))
        elif mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            t, qv = df.apply(
                "attitude", "ATTITUDE_QUATERNION", now_s, tb * 1e-3, tuple(map(float, q))
            )
            self._send(mav.attitude_quaternion_encode(_ms(t), *qv, *map(float, omega)))
        elif mid == M.MAVLINK_MSG_ID_HIGHRES_IMU:
            self._send_imu(now_s, R, omega)
        elif mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            p, v_ned = v.estimate.p_ned_m, v.estimate.v_ned_m_s
            t, pv = df.apply("local_position", "LOCAL_POSITION_NED", now_s, tb * 1e-3, (*p, *v_ned))
            self._send(mav.local_position_ned_encode(_ms(t), *map(float, pv)))
        elif mid == M.MAVLINK_MSG_ID_ODOMETRY:
            self._send_odometry(now_s, R, q, omega)

    def _send_sys_status(self, now_s: float) -> None:
        v = self.vehicle
        S = M
        present = (
            S.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | S.MAV_SYS_STATUS_SENSOR_3D_MAG
            | S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
            | S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | S.MAV_SYS_STATUS_AHRS
            | S.MAV_SYS_STATUS_SENSOR_BATTERY
            | S.MAV_SYS_STATUS_PREARM_CHECK
        )
        if not v.config.ev_required:
            present |= S.MAV_SYS_STATUS_SENSOR_GPS
        health = present & ~(
            S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
            | S.MAV_SYS_STATUS_SENSOR_GPS
            | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | S.MAV_SYS_STATUS_PREARM_CHECK
        )
        est = v.estimate
        if est.valid and est.source in ("vision", "dead_reckoning"):
            # MAVSDK derives is_local_position_ok from this bit on a vision-only vehicle:
            # healthy while the vision-aided local position is valid (dead reckoning
            # included, EKF2_NOAID_TOUT); ODOMETRY.quality tells fusing (100) from DR (50)
            health |= S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        if est.source == "truth":
            health |= S.MAV_SYS_STATUS_SENSOR_GPS
        if est.valid:
            health |= S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        if not v.armed and not v.prearm_failures(now_s):
            health |= S.MAV_SYS_STATUS_PREARM_CHECK
        volt, remaining = self._battery_voltage()
        c = self.link.counters
        self._send(
            self.link.mav.sys_status_encode(
                present,
                present,
                health,
                min(1000, int(v.cpu_load * 1000)),
                int(volt * 1000),
                int(self.power.current_a * 100),
                remaining,
                0,
                c.rx_bad,
                0,
                0,
                0,
                0,
            )
        )

    def _battery_voltage(self) -> tuple[float, int]:
        capacity_mah = 5000.0
        frac = max(0.0, 1.0 - self.power.used_mah / capacity_mah)
        volt = 4.0 * (3.5 + 0.7 * frac) - 0.01 * self.power.current_a
        return volt, round(100 * frac)

    def _send_battery(self) -> None:
        volt, remaining = self._battery_voltage()
        cell_mv = int(volt / 4.0 * 1000)
        voltages = [cell_mv] * 4 + [65535] * 6
        self._send(
            self.link.mav.battery_status_encode(
                0,
                M.MAV_BATTERY_FUNCTION_ALL,
                M.MAV_BATTERY_TYPE_LIPO,
                32767,
                voltages,
                int(self.power.current_a * 100),
                int(self.power.used_mah),
                -1,
                remaining,
                0,
                M.MAV_BATTERY_CHARGE_STATE_OK,
            )
        )

    def origin_changed(self) -> None:
        """GPS_GLOBAL_ORIGIN, when there is an origin (at a change or a request)."""
        v = self.vehicle
        if v.ekf_origin is None:
            return
        lat, lon, alt = v.ekf_origin
        self._send(
            self.link.mav.gps_global_origin_encode(int(lat * 1e7), int(lon * 1e7), int(alt * 1e3))
        )

    def _global(self, p_ned: np.ndarray) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m) of a local NED point (flat earth about the origin)."""
        v = self.vehicle
        lat0, lon0, alt0 = v.ekf_origin or (
            v.config.home_lat_deg,
            v.config.home_lon_deg,
            v.config.home_alt_m,
        )
        lat = lat0 + math.degrees(float(p_ned[0]) / R_EARTH_M)
        lon = lon0 + math.degrees(float(p_ned[1]) / (R_EARTH_M * math.cos(math.radians(lat0))))
        return lat, lon, alt0 - float(p_ned[2])

    def _send_global_position(self, time_boot_ms: int) -> None:
        v = self.vehicle
        est = v.estimate
        lat, lon, alt = self._global(est.p_ned_m)
        home_d = float(v.home_ned[2]) if v.home_ned is not None else 0.0
        vel = est.v_ned_m_s
        _, _, yaw = euler_zyx_from_R(v.attitude()[0])
        hdg = round(math.degrees(yaw) % 360.0 * 100) % 36000
        self._send(
            self.link.mav.global_position_int_encode(
                time_boot_ms,
                int(lat * 1e7),
                int(lon * 1e7),
                int(alt * 1000),
                int((home_d - float(est.p_ned_m[2])) * 1000),
                *(int(max(-32767, min(32767, float(x) * 100))) for x in vel),
                hdg,
            )
        )

    def _send_home(self) -> None:
        v = self.vehicle
        if v.home_ned is None:
            return
        h = v.home_ned
        lat, lon, alt = self._global(h)
        self._send(
            self.link.mav.home_position_encode(
                int(lat * 1e7),
                int(lon * 1e7),
                int(alt * 1000),
                float(h[0]),
                float(h[1]),
                float(h[2]),
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
            )
        )

    def _imu_frd(self, now_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(accel, gyro) as HIGHRES_IMU carries them (``streams/HIGHRES_IMU.hpp``): the
        integrated IMU less EKF2's bias estimates, so the bias residual remains; the white
        noise only with ``[imu_errors] highres_noise`` (see :class:`sim.imu_model.ImuErrors`)."""
        v = self.vehicle
        imu = v.physics.imu()
        avg = HIGHRES_AVERAGE_S
        white = v.imu_errors.errors.highres_noise
        f_frd, w_frd = flu_to_frd(imu.f_flu_m_s2), flu_to_frd(imu.omega_flu_rad_s)
        acc = v.imu_errors.accel(now_s, f_frd, average_s=avg, inner=True, noise=white)
        gyro = v.imu_errors.gyro(now_s, w_frd, average_s=avg, inner=True, noise=white)
        return acc, gyro

    def _send_imu(self, now_s: float, R: np.ndarray, omega: np.ndarray) -> None:
        v = self.vehicle
        acc, gyro = self._imu_frd(now_s)
        mag = R.T @ _MAG_NED_GAUSS
        alt_m = v.config.home_alt_m - float(v.estimate.p_ned_m[2])
        pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588
        t, ag = self.data_faults.apply("imu", "HIGHRES_IMU", now_s, now_s - v.boot_s, (*acc, *gyro))
        self._send(
            self.link.mav.highres_imu_encode(
                max(0, int(t * 1e6)),
                *map(float, ag),
                *map(float, mag),
                pressure_hpa,
                0.0,
                alt_m,
                25.0,
                0x1FFF,
            )
        )

    def _send_odometry(self, now_s: float, R: np.ndarray, q: np.ndarray, omega: np.ndarray) -> None:
        """``streams/ODOMETRY.hpp`` (v1.14+): pose and velocity both in LOCAL_NED (EKF2
        publishes its velocity in NED), the rates the IMU's less EKF2's gyro bias (not the
        low-passed ones), only the covariance diagonals, estimator type AUTOPILOT, quality
        0. ``reset_counter``: PX4 sums EKF2's attitude, velocity and position reset counters;
        the shim resets only the position, so it counts those."""
        v = self.vehicle
        est = v.estimate
        var_p = 1e-4 if est.fusing_vision else (0.0 if est.source == "truth" else 1.0)
        pose_cov = [math.nan] * 21
        vel_cov = [math.nan] * 21
        for i in (0, 6, 11):
            pose_cov[i] = var_p
            vel_cov[i] = 1e-3
        for i in (15, 18, 20):
            pose_cov[i] = 1e-4
            vel_cov[i] = 1e-4
        rates = v.gyro_frd_rad_s
        self._send(
            self.link.mav.odometry_encode(
                int((now_s - v.boot_s) * 1e6),
                M.MAV_FRAME_LOCAL_NED,
                M.MAV_FRAME_LOCAL_NED,
                *map(float, est.p_ned_m),
                list(map(float, q)),
                *map(float, est.v_ned_m_s),
                *map(float, rates),
                pose_cov,
                vel_cov,
                est.reset_counter & 0xFF,
                M.MAV_ESTIMATOR_TYPE_AUTOPILOT,
                0,
            )
        )


def _ms(t_s: float) -> int:
    """A ``time_boot_ms`` field from seconds since boot (PX4's ``timestamp / 1000``)."""
    return max(0, round(t_s * 1000.0)) & 0xFFFFFFFF
