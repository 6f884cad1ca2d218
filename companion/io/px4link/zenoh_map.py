"""What the service's setpoints, mocap poses and commands are as PX4's uORB messages, and
what PX4's messages say in the link protocol's terms: the pure mapping of the Zenoh link
(:mod:`companion.io.px4link.zenoh_link`). Values are px4_msgs field dicts, as
:func:`companion.io.px4_msgs.layout` encodes and decodes them (release/1.18 layouts).

Read in PX4's source (PX4-Autopilot ``main`` as stored, and the px4_msgs
``release/1.18`` ``.msg`` files; each rule cites its file):

* **Which setpoint, which flag** (``src/modules/commander/ModeUtil/control_mode.cpp``,
  ``src/modules/mc_rate_control``, ``src/modules/control_allocator``): commander engages
  Offboard on the freshest ``offboard_control_mode`` and sets the vehicle control mode from
  its first true flag (position > velocity > acceleration > attitude > body_rate >
  thrust_and_torque > direct_actuator). ``body_rate``: the rate controller flies
  ``vehicle_rates_setpoint`` (FRD rad/s, ``thrust_body`` normalised, z up negative).
  ``thrust_and_torque``: the rate controller is off, the control allocator takes
  ``vehicle_torque_setpoint`` (normalised FRD torque, -1..1) and
  ``vehicle_thrust_setpoint`` (normalised FRD thrust, z negative up).
  ``direct_actuator``: the allocator is off too; ``actuator_motors.control[i]`` (0..1
  thrust-linear, NaN = off) goes to the outputs (:func:`companion.io.px4.motor_outputs`).
* **The offboard signal** (commander ``HealthAndArmingChecks/checks/offboardCheck.cpp``):
  the signal is lost when no ``offboard_control_mode`` arrived for ``COM_OF_LOSS_T``. Its
  ``timestamp`` is PX4's arrival time: the Zenoh module overwrites the first 8 bytes of
  every message it receives with ``hrt_absolute_time()``
  (``src/modules/zenoh/subscribers/uorb_subscriber.hpp`` ``fix_timestamp``), so the
  ``timestamp`` we send is never read; only ``timestamp_sample`` fields are.
* **Vision into EKF2** (``src/modules/ekf2/EKF2.cpp`` ``UpdateExtVisionSample``): pose frame
  NED or FRD only; position used when finite; the quaternion when finite, of unit norm;
  variances NaN: EKF2 takes ``EKF2_EVP_NOISE`` / ``EKF2_EVA_NOISE``; velocity NaN: unused;
  the sample's time is ``timestamp_sample`` on PX4's boot clock (``ev_data.time_us =
  ev_odom.timestamp_sample``), minus ``EKF2_EV_DELAY``; ``reset_counter`` and ``quality``
  (``EKF2_EV_QMIN``, 0 by default) as sent.
* **Commands** (commander ``Commander.cpp`` ``handle_command``): ``vehicle_command`` with
  the MAVLink command ids and parameters (the MAVLink receiver forwards COMMAND_LONG this
  way), answered by ``vehicle_command_ack`` to ``source_system`` / ``source_component``.
  Arm and disarm are 400 (param1 1 / 0; param2 21196 forces: the kill), Hold is
  DO_SET_MODE (176) AUTO (4) / LOITER (3), Offboard DO_SET_MODE OFFBOARD (6), Land
  NAV_LAND (21), as MAVSDK's Action and Offboard plugins send them. The EKF origin is
  ``VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN`` (100000: param5 lat, param6 lon deg, param7 alt m),
  which EKF2 itself reads from ``vehicle_command`` (the MAVLink receiver turns
  SET_GPS_GLOBAL_ORIGIN into it).
* **State** (``msg/VehicleStatus.msg``, ``VehicleLandDetected.msg``): ``arming_state`` 2 is
  armed; ``nav_state`` -> :class:`FlightMode` as MAVSDK names the custom mode commander
  reports for it (commander ``px4_custom_mode.h`` ``get_px4_custom_mode``: DESCEND and
  PRECLAND report AUTO/LAND, TERMINATION reports MANUAL); ``landed`` -> ON_GROUND, else
  IN_AIR, TAKING_OFF in AUTO_TAKEOFF and LANDING in AUTO_LAND / DESCEND (MAVLink's
  EXTENDED_SYS_STATE stream says the same from the position-setpoint triplet).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from companion.io import px4
from companion.io.px4 import Setpoint, SetpointKind
from companion.io.px4link.protocol import FlightMode, LandedState
from companion.types import MocapSample

_NAN = math.nan

# --- topics (PX4's dds_topics.yaml names, before the namespace) --------------------------------

OFFBOARD_CONTROL_MODE = ("/fmu/in/offboard_control_mode", "OffboardControlMode")
VEHICLE_RATES_SETPOINT = ("/fmu/in/vehicle_rates_setpoint", "VehicleRatesSetpoint")
VEHICLE_TORQUE_SETPOINT = ("/fmu/in/vehicle_torque_setpoint", "VehicleTorqueSetpoint")
VEHICLE_THRUST_SETPOINT = ("/fmu/in/vehicle_thrust_setpoint", "VehicleThrustSetpoint")
ACTUATOR_MOTORS = ("/fmu/in/actuator_motors", "ActuatorMotors")
VEHICLE_ATTITUDE_SETPOINT = ("/fmu/in/vehicle_attitude_setpoint", "VehicleAttitudeSetpoint")
VEHICLE_VISUAL_ODOMETRY = ("/fmu/in/vehicle_visual_odometry", "VehicleOdometry")
VEHICLE_COMMAND = ("/fmu/in/vehicle_command", "VehicleCommand")

VEHICLE_ODOMETRY = ("/fmu/out/vehicle_odometry", "VehicleOdometry")
SENSOR_COMBINED = ("/fmu/out/sensor_combined", "SensorCombined")
VEHICLE_STATUS = ("/fmu/out/vehicle_status", "VehicleStatus")
VEHICLE_LAND_DETECTED = ("/fmu/out/vehicle_land_detected", "VehicleLandDetected")
FAILSAFE_FLAGS = ("/fmu/out/failsafe_flags", "FailsafeFlags")
VEHICLE_ATTITUDE = ("/fmu/out/vehicle_attitude", "VehicleAttitude")
VEHICLE_LOCAL_POSITION = ("/fmu/out/vehicle_local_position", "VehicleLocalPosition")
TIMESYNC_STATUS = ("/fmu/out/timesync_status", "TimesyncStatus")
VEHICLE_COMMAND_ACK = ("/fmu/out/vehicle_command_ack", "VehicleCommandAck")

#: what the link publishes and subscribes (topic, px4_msgs type)
PUBLISHED = (
    OFFBOARD_CONTROL_MODE,
    VEHICLE_RATES_SETPOINT,
    VEHICLE_TORQUE_SETPOINT,
    VEHICLE_THRUST_SETPOINT,
    ACTUATOR_MOTORS,
    VEHICLE_ATTITUDE_SETPOINT,
    VEHICLE_VISUAL_ODOMETRY,
    VEHICLE_COMMAND,
)
SUBSCRIBED = (
    VEHICLE_ODOMETRY,
    SENSOR_COMBINED,
    VEHICLE_STATUS,
    VEHICLE_LAND_DETECTED,
    FAILSAFE_FLAGS,
    VEHICLE_ATTITUDE,
    VEHICLE_LOCAL_POSITION,
    TIMESYNC_STATUS,
    VEHICLE_COMMAND_ACK,
)


def namespaced(topic: str, namespace: str) -> str:
    """``/fmu/in/x`` under ``[px4] zenoh_namespace`` (``""``: unchanged)."""
    return f"/{namespace}{topic}" if namespace else topic


# --- setpoints -----------------------------------------------------------------------------

#: the offboard_control_mode flag each setpoint kind sets (the others false)
OFFBOARD_FLAG = {
    SetpointKind.RATES: "body_rate",
    SetpointKind.ATTITUDE: "attitude",
    SetpointKind.ACTUATORS: "thrust_and_torque",
    SetpointKind.MOTORS: "direct_actuator",
}
_FLAGS = (
    "position",
    "velocity",
    "acceleration",
    "attitude",
    "body_rate",
    "thrust_and_torque",
    "direct_actuator",
)
#: actuator_motors.control's length (``ActuatorMotors.msg`` NUM_CONTROLS)
NUM_MOTOR_CONTROLS = 12


class UnsupportedSetpoint(ValueError):
    """A setpoint kind this link does not carry."""


def offboard_control_mode(kind: SetpointKind, t_us: int) -> dict[str, object]:
    """The ``offboard_control_mode`` that goes with each setpoint of ``kind``."""
    flag = OFFBOARD_FLAG[kind]
    out: dict[str, object] = {f: f == flag for f in _FLAGS}
    out["timestamp"] = t_us
    return out


def setpoint_messages(sp: Setpoint, t_us: int) -> list[tuple[tuple[str, str], dict[str, object]]]:
    """The messages that carry ``sp`` after its ``offboard_control_mode``: (topic, fields)
    pairs, in PX4's frames and units already (:class:`Setpoint`). ``t_us``: PX4 boot time
    for the ``timestamp_sample`` fields (their ``timestamp`` PX4 overwrites on arrival).
    An attitude setpoint (the slow-link and bad-IMU fallbacks) is ``vehicle_attitude_setpoint``
    (``q_d`` = ``q_ned_frd``, ``thrust_body`` as the rates', no yaw-rate feed-forward),
    flown by PX4's attitude and rate loops (offboard ``attitude``)."""
    kind = sp.kind
    thrust = float(sp.thrust_norm)
    if kind is SetpointKind.RATES:
        w = sp.omega_frd_rad_s
        return [
            (
                VEHICLE_RATES_SETPOINT,
                {
                    "timestamp": t_us,
                    "roll": float(w[0]),
                    "pitch": float(w[1]),
                    "yaw": float(w[2]),
                    "thrust_body": (0.0, 0.0, -thrust),  # FRD: up is -z
                    "reset_integral": False,
                },
            )
        ]
    if kind is SetpointKind.ACTUATORS:
        tq = sp.torque_norm_frd
        return [
            (
                VEHICLE_TORQUE_SETPOINT,
                {
                    "timestamp": t_us,
                    "timestamp_sample": t_us,
                    "xyz": (float(tq[0]), float(tq[1]), float(tq[2])),
                },
            ),
            (
                VEHICLE_THRUST_SETPOINT,
                {"timestamp": t_us, "timestamp_sample": t_us, "xyz": (0.0, 0.0, -thrust)},
            ),
        ]
    if kind is SetpointKind.MOTORS:
        return [(ACTUATOR_MOTORS, actuator_motors(sp.motors_norm.tolist(), t_us))]
    if kind is SetpointKind.ATTITUDE:
        q = sp.q_ned_frd
        return [
            (
                VEHICLE_ATTITUDE_SETPOINT,
                {
                    "timestamp": t_us,
                    "yaw_sp_move_rate": 0.0,
                    "q_d": (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                    "thrust_body": (0.0, 0.0, -thrust),
                },
            )
        ]
    raise UnsupportedSetpoint(f"{kind.value} setpoints have no message on this link")


def actuator_motors(outputs: list[float], t_us: int) -> dict[str, object]:
    """``actuator_motors``: the motors' outputs (0..1, the vehicle's motor order) in
    ``control[0..n-1]``, NaN for the unused channels (PX4: "NaN = disarmed/off"),
    ``reversible_flags`` 0 (no reversible motor)."""
    n = len(outputs)
    if n > NUM_MOTOR_CONTROLS:
        raise UnsupportedSetpoint(f"{n} motors: actuator_motors carries {NUM_MOTOR_CONTROLS}")
    control = [float(u) for u in outputs] + [_NAN] * (NUM_MOTOR_CONTROLS - n)
    return {
        "timestamp": t_us,
        "timestamp_sample": t_us,
        "reversible_flags": 0,
        "control": tuple(control),
    }


# --- mocap ---------------------------------------------------------------------------------

POSE_FRAME_NED = 1
VELOCITY_FRAME_NED = 1
MOCAP_QUALITY = 100  # PX4: 0 invalid .. 100 best; EKF2_EV_QMIN is 0 by default


def visual_odometry(
    sample: MocapSample, t_sample_px4_us: int, reset_counter: int
) -> dict[str, object]:
    """``vehicle_visual_odometry`` for one mocap pose: NED position and ``q_ned_frd``
    (:func:`companion.io.px4.odometry_pose_ned`), velocity and variances NaN (EKF2 then uses
    its ``EKF2_EV*_NOISE`` parameters), ``timestamp_sample`` the pose's measurement time on
    PX4's boot clock (us)."""
    p_ned, q_ned_frd = px4.odometry_pose_ned(sample)
    nan3 = (_NAN, _NAN, _NAN)
    return {
        "timestamp": t_sample_px4_us,
        "timestamp_sample": t_sample_px4_us,
        "pose_frame": POSE_FRAME_NED,
        "position": (float(p_ned[0]), float(p_ned[1]), float(p_ned[2])),
        "q": tuple(float(x) for x in q_ned_frd),
        "velocity_frame": VELOCITY_FRAME_NED,
        "velocity": nan3,
        "angular_velocity": nan3,
        "position_variance": nan3,
        "orientation_variance": nan3,
        "velocity_variance": nan3,
        "reset_counter": reset_counter & 0xFF,
        "quality": MOCAP_QUALITY,
    }


def px4_time_us(t_monotonic_s: float, boot_offset_s: float) -> int:
    """A time on the receiver's monotonic clock (s) on PX4's boot clock (us), through the
    offset the IMU's clock mapping measured (``monotonic - boot``:
    :attr:`companion.io.px4link.mavsdk_ingest.TelemetryIngest.boot_offset_s`); 0 (PX4:
    "no time") while no offset is known or the result would be before PX4 booted."""
    if not math.isfinite(boot_offset_s):
        return 0
    return max(0, round((t_monotonic_s - boot_offset_s) * 1e6))


# --- commands ------------------------------------------------------------------------------

VEHICLE_CMD_NAV_LAND = 21
VEHICLE_CMD_DO_SET_MODE = 176
VEHICLE_CMD_COMPONENT_ARM_DISARM = 400
VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN = 100000
#: ARM_DISARM's param2 that forces a disarm in flight (commander: the kill)
FORCE_DISARM_MAGIC = 21196.0
#: PX4's custom modes (``src/modules/commander/px4_custom_mode.h``)
PX4_CUSTOM_MAIN_MODE_AUTO = 4
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6
PX4_CUSTOM_SUB_MODE_AUTO_LOITER = 3
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1.0
#: who the service is on PX4's command bus: MAVLink's onboard computer id
SOURCE_SYSTEM = 1
SOURCE_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER

VEHICLE_CMD_RESULT_ACCEPTED = 0
VEHICLE_CMD_RESULT_IN_PROGRESS = 5
_RESULTS = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}


@dataclass(frozen=True, slots=True)
class Command:
    """One ``vehicle_command`` the service sends (``name`` for messages)."""

    name: str
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    param5: float = 0.0
    param6: float = 0.0
    param7: float = 0.0


ARM = Command("arm", VEHICLE_CMD_COMPONENT_ARM_DISARM, 1.0)
DISARM = Command("disarm", VEHICLE_CMD_COMPONENT_ARM_DISARM, 0.0)
KILL = Command("kill", VEHICLE_CMD_COMPONENT_ARM_DISARM, 0.0, FORCE_DISARM_MAGIC)
HOLD = Command(
    "hold",
    VEHICLE_CMD_DO_SET_MODE,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    float(PX4_CUSTOM_MAIN_MODE_AUTO),
    float(PX4_CUSTOM_SUB_MODE_AUTO_LOITER),
)
OFFBOARD = Command(
    "offboard start",
    VEHICLE_CMD_DO_SET_MODE,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    float(PX4_CUSTOM_MAIN_MODE_OFFBOARD),
)
LAND = Command("land", VEHICLE_CMD_NAV_LAND, _NAN, _NAN, _NAN, _NAN, _NAN, _NAN, _NAN)


def ekf_origin_command(lat_deg: float, lon_deg: float, alt_m: float) -> Command:
    """EKF2's ``VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN`` (param5 lat, param6 lon deg, param7 alt m)."""
    return Command(
        "ekf origin", VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN, param5=lat_deg, param6=lon_deg,
        param7=alt_m,
    )  # fmt: skip


def vehicle_command(
    cmd: Command, t_us: int, target_system: int, target_component: int
) -> dict[str, object]:
    """The ``vehicle_command`` fields of ``cmd``, addressed to PX4's system and component
    (``vehicle_status.system_id`` / ``component_id``), from the service
    (:data:`SOURCE_SYSTEM`, :data:`SOURCE_COMPONENT`), ``from_external`` set."""
    return {
        "timestamp": t_us,
        "param1": cmd.param1,
        "param2": cmd.param2,
        "param3": cmd.param3,
        "param4": cmd.param4,
        "param5": cmd.param5,
        "param6": cmd.param6,
        "param7": cmd.param7,
        "command": cmd.command,
        "target_system": target_system,
        "target_component": target_component,
        "source_system": SOURCE_SYSTEM,
        "source_component": SOURCE_COMPONENT,
        "confirmation": 0,
        "from_external": True,
    }


def ack_for_us(ack: Mapping[str, object]) -> bool:
    """The ``vehicle_command_ack`` is addressed to the service (commander answers to the
    command's source; 0 = to everyone)."""
    ts = int(ack.get("target_system", 0))  # type: ignore[call-overload]
    tc = int(ack.get("target_component", 0))  # type: ignore[call-overload]
    return ts in (0, SOURCE_SYSTEM) and tc in (0, SOURCE_COMPONENT)


def ack_result_name(result: int) -> str:
    """``VEHICLE_CMD_RESULT_*`` by name (``RESULT_<n>`` for one PX4 did not define)."""
    return _RESULTS.get(result, f"RESULT_{result}")


# --- state ---------------------------------------------------------------------------------

ARMING_STATE_ARMED = 2
NAV_AUTO_TAKEOFF = 17
NAV_AUTO_LAND = 18
NAV_DESCEND = 12
NAV_OFFBOARD = 14

#: ``VehicleStatus.nav_state`` -> the mode MAVSDK names for the custom mode PX4 reports
FLIGHT_MODES: dict[int, FlightMode] = {
    0: FlightMode.MANUAL,
    1: FlightMode.ALTCTL,
    2: FlightMode.POSCTL,
    3: FlightMode.MISSION,
    4: FlightMode.HOLD,
    5: FlightMode.RETURN_TO_LAUNCH,
    10: FlightMode.ACRO,
    12: FlightMode.LAND,  # DESCEND: reported as AUTO / LAND
    13: FlightMode.MANUAL,  # TERMINATION: reported as MANUAL
    14: FlightMode.OFFBOARD,
    15: FlightMode.STABILIZED,
    17: FlightMode.TAKEOFF,
    18: FlightMode.LAND,
    19: FlightMode.FOLLOW_ME,
    20: FlightMode.LAND,  # PRECLAND: reported as AUTO / PRECLAND, MAVSDK has no name for it
}


def flight_mode(nav_state: int) -> FlightMode:
    """PX4's ``nav_state`` as a :class:`FlightMode` (``UNKNOWN`` for one without a name)."""
    return FLIGHT_MODES.get(nav_state, FlightMode.UNKNOWN)


def armed(status: Mapping[str, object]) -> bool:
    """``vehicle_status``: armed (``arming_state`` ARMED)."""
    return status.get("arming_state") == ARMING_STATE_ARMED


def landed_state(landed: bool, nav_state: int | None) -> LandedState:
    """``vehicle_land_detected.landed`` and the current ``nav_state`` as a
    :class:`LandedState` (module docstring)."""
    if landed:
        return LandedState.ON_GROUND
    if nav_state == NAV_AUTO_TAKEOFF:
        return LandedState.TAKING_OFF
    if nav_state in (NAV_AUTO_LAND, NAV_DESCEND):
        return LandedState.LANDING
    return LandedState.IN_AIR
