"""What PX4's zenoh module puts on the wire, pure: key expressions, tokens, attachments, topics.

Read in ``PX4/PX4-Autopilot`` ``src/modules/zenoh/`` (the stored copies, one per file, of
the v1.17/v1.18 development line; the commit of each is named; no v1.18-tagged tree was at
hand, so where two copies disagree the newer one is followed and the difference noted):

* ``zenoh.cpp`` (commit ``022a18b``), ``generate_rmw_zenoh_topic_keyexpr``: the **data key**
  is ``"%d%s/" KEYEXPR_MSG_NAME "%s_/RIHS01_<64 hex>"`` of ``ZENOH_DOMAIN_ID``, the topic as
  configured (``/fmu/out/vehicle_odometry``: its leading ``/`` is the domain's separator) and
  the uORB type name turned to CamelCase (``toCamelCase``: ``vehicle_odometry`` ->
  ``VehicleOdometry``). ``KEYEXPR_MSG_NAME`` is rmw_zenoh's ``px4_msgs::msg::dds_::`` (its
  definition was not in the copies read; rmw_zenoh's form, :mod:`companion.io.rmw_zenoh`,
  and the ROS 2 type of the messages imply it)::

      0/fmu/out/vehicle_odometry/px4_msgs::msg::dds_::VehicleOdometry_/RIHS01_4295b9...f817

  With ``CONFIG_ZENOH_KEY_TYPE_HASH`` off (for Humble) the hash chunk is the literal
  ``TypeHashNotSupported``. The hash is generated at build time
  (``uorb_pubsub_factory.hpp`` template, ``getRIHS01_Hash``: one ``uint8_t[32]`` per type
  from the message's type description): REP-2016's RIHS01 of ``px4_msgs/msg/<Name>``, which
  :data:`TYPE_HASHES` holds as rosbags' ``hash_rihs01`` computes it from
  :data:`companion.io.px4_msgs.MSG_DEFINITIONS` (constants do not enter it;
  ``tests/unit/test_px4_zenoh.py`` recomputes every one).
* **Namespace**: the module has no namespace parameter at these commits: the topic names
  come from ``dds_topics.yaml`` through ``default_topics.c.em`` into the SD card's
  ``pub.csv``/``sub.csv`` (``zenoh_config.cpp``), and a second vehicle is told apart by
  editing those (``zenoh config add publisher /uav2/fmu/out/... vehicle_odometry``) or by
  ``ZENOH_DOMAIN_ID``. ``namespace`` below prefixes the topic that way (``"uav2"`` ->
  ``0/uav2/fmu/out/...``); ``""`` (PX4's default) leaves it as PX4 builds it.
* **Liveliness** (``CONFIG_ZENOH_RMW_LIVELINESS``, default y, ``Kconfig`` commit
  ``0148665``): one node token, always in domain 0 (``"@ros2_lv/0/..."`` is a literal in
  ``generate_rmw_zenoh_node_liveliness_keyexpr``)::

      @ros2_lv/0/<zid>/0/0/NN/%/%/px4_<guid>

  and one token per topic (``generate_rmw_zenoh_topic_liveliness_keyexpr``, "NOT REALLY
  COMPLIANT WITH RMW_ZENOH_CPP" says its comment), node id 0 and entity id 11 for every
  one, ``MP`` for a publisher and ``MS`` for a subscriber, enclave and namespace ``%``::

      @ros2_lv/<domain>/<zid>/0/11/MP/%/%/px4_<guid>/%fmu%out%vehicle_odometry/
          px4_msgs::msg::dds_::VehicleOdometry_/RIHS01_<hash>/::,7:,:,:,,

  ``<zid>`` is the session's 16 id bytes printed ``%02x`` in order (zenoh-pico's
  ``z_id_t``), ``<guid>`` the board's 16-byte ``px4_guid`` (``board_get_px4_guid``), the QoS
  reliable / volatile / keep-last 7 in rmw_zenoh's compact form. Python's ``ZenohId`` prints
  its bytes reversed with leading zero bytes dropped (uhlc's ``ID`` ``Display``: ``{:x}`` of
  ``u128::from_le_bytes``, ``atolab/uhlc-rs`` ``src/id.rs`` 7a69d2b, whose example prints
  the bytes ``1a 2b 3c`` as ``3c2b1a``): :func:`zid_hex` turns that into PX4's form.
* **Attachment** (``rmw_attachment.h`` commit ``ce360f2``; ``publishers/zenoh_publisher.cpp``
  ``publish``): the packed ``RmwAttachment`` of 33 bytes, ``int64 sequence_number`` (pre-
  incremented: 1 for the first sample), ``int64 time`` = ``hrt_absolute_time()`` (PX4's
  boot clock in **microseconds**, not rmw_zenoh's nanoseconds since the epoch), ``uint8
  16`` and the 16-byte GID = ``px4_guid`` (the same for every publisher of the board). The
  layout is rmw_zenoh's (:func:`companion.io.rmw_zenoh.decode_attachment` reads it). PX4's
  subscriber does not read attachments ("TODO process rmw_zenoh attachment",
  ``subscribers/uorb_subscriber.hpp`` commit ``0148665``): a sender's attachment may be
  anything, rmw_zenoh's included.
* **Timestamps in**: that subscriber overwrites the first 8 bytes of every received uORB
  message, ``timestamp``, with ``hrt_absolute_time()`` at receipt (``fix_timestamp``: "As
  long as we don't have timesynchronization between Zenoh nodes we've to manually set the
  timestamp"). So PX4 times ``offboard_control_mode`` (``COM_OF_LOSS_T``) and every setpoint
  from their arrival, whatever the sender put in ``timestamp``; ``timestamp_sample`` (of
  ``vehicle_visual_odometry``, ``vehicle_torque_setpoint``, ...) is kept as sent and is
  read on PX4's boot clock (EKF2 delays the sample by ``now - timestamp_sample``).
  Payloads longer than the uORB struct + 16 bytes or shorter than 4 are dropped
  (``rx invalid size``).
* **Publishing**: each publisher is polled on its uORB topic and sends every update
  (``zenoh.cpp`` ``run``: ``px4_poll`` on all, ``update()`` on each ready one): the rate is the
  uORB topic's own, no rate limit. Congestion control, express, priority and reliability
  come from ``ZENOH_PUB_CC`` (0 drop), ``ZENOH_PUB_EXPR`` (0), ``ZENOH_PUB_PRIO`` (5 data),
  ``ZENOH_PUB_REL`` (1 best effort) (``zenoh_params.yaml``) unless ``dds_topics.yaml``
  overrides them per topic (``options``, with ``CONFIG_ZENOH_PUB_OPTION_OVERRIDE``):
  :data:`TOPICS` keeps those options.
* **Session**: ``net.txt`` holds ``<mode>;<locator>``, by default ``client`` and
  ``CONFIG_ZENOH_DEFAULT_LOCATOR`` ``tcp/127.0.0.1:7447`` on POSIX (SITL),
  ``tcp/10.41.10.1:7447#iface=eth0`` on hardware (``Kconfig``); a peer with no locator uses
  zenoh-pico's multicast scouting locator.

Topics (:data:`TOPICS`) are ``dds_topics.yaml`` of commit ``07c95a5``.
"""

from __future__ import annotations

import enum
import re
import struct
from dataclasses import dataclass
from typing import Final

from companion.io.px4_msgs import PACKAGE
from companion.io.rmw_zenoh import (
    ADMIN_SPACE,
    MAX_DOMAIN_ID,
    Attachment,
    AttachmentError,
    RmwError,
    decode_attachment,
    mangle,
)

#: ``KEYEXPR_MSG_NAME``: the type's prefix in keys.
KEYEXPR_MSG_NAME: Final = f"{PACKAGE}::msg::dds_::"
#: The hash chunk without ``CONFIG_ZENOH_KEY_TYPE_HASH``.
NO_TYPE_HASH: Final = "TypeHashNotSupported"
#: The QoS part of every topic token (``::,7:,:,:,,``: reliable, volatile, keep last 7).
TOKEN_QOS: Final = "::,7:,:,:,,"
#: Node and entity ids of the topic tokens (``"0/11/"`` literal in ``zenoh.cpp``).
TOKEN_NODE_ID: Final = 0
TOKEN_ENTITY_ID: Final = 11
#: PX4's default locator on POSIX (``Kconfig`` ``ZENOH_DEFAULT_LOCATOR``) and mode.
DEFAULT_LOCATOR: Final = "tcp/127.0.0.1:7447"
DEFAULT_MODE: Final = "client"
#: ``RMW_GID_STORAGE_SIZE`` and ``RMW_ATTACHEMENT_SIZE`` (``rmw_attachment.h``).
GID_BYTES: Final = 16
ATTACHMENT_BYTES: Final = 8 + 8 + 1 + GID_BYTES

#: RIHS01 of each px4_msgs type (release/1.18; module docstring).
_HASH_HEX: Final[dict[str, str]] = {
    "OffboardControlMode": "e87463f252f320d2f197d1feadd643b8645e5ef53a2b158dccfdf11372e00f9f",
    "VehicleRatesSetpoint": "dd5600094f522966ef850e22847b52fa6addb66795b4631c69a2ce0a8efe4063",
    "VehicleTorqueSetpoint": "d7b656099f58e33581992e4935818baf4ae9d7b0b2d28e03e9a67a21c8e1cb0e",
    "VehicleThrustSetpoint": "5b8b4a61e95ed82423c5fc0f84ecf29f9826a133865b9ffffa1be73977bff738",
    "ActuatorMotors": "78573ab1d26b08f3f494a16476cc896af5f8dceb64f6f723b4a2533ff2fbd321",
    "VehicleOdometry": "4295b96ad312084aa35c84bdcec65ba2f57eb4f6a293d57d52d95acbe99ff817",
    "VehicleCommand": "1f0ab537807e2e20e04826633ea2c52e5431bea8eb0187152ff23bd07f1dd30b",
    "VehicleCommandAck": "36038d69f9db90980fb8fe154f27f22dffed0c35e530b32413cf0456aa8a29e2",
    "VehicleStatus": "573d6f1a6c3fafbced3ec730dc37f16e96ff0596b64cc651515b31b4b3507c6f",
    "VehicleAttitude": "9af74ac6c01335f3a8612e3579d4eaa89a9d81550d933ed057f5d6252dc7e50c",
    "SensorCombined": "e8bb561edb3106315085519255a844e4420677c58bb5dece8f7e3005f9e91d4c",
    "VehicleLandDetected": "ced22fc1699e2a3746a1fa86aa4b5463b42f5b9c97e7913063365a04d8324901",
    "FailsafeFlags": "533ff98b5a3b0bb7bf8f134ad9e8751bd9b0bceec7d15c9e39bb702f1ae51537",
    "TimesyncStatus": "e41cb05a033818ad8025bcc7b2a06ab536cb2f93f9d1f31362c2f9bcc641f161",
    "VehicleLocalPosition": "690ad535169297241c696494adbd98bbdc45566645026fe7963513a29a1bf144",
    "TrajectorySetpoint": "9a7deb0cb7db5e52b441169a284b90188c4efdf06b302d55cb1db33ca0358c1a",
    "VehicleAttitudeSetpoint": "1bf34f1b39335df0e67678885ffd21bfb08bb26f97eaf36a94e8fc5083d5c163",
}  # fmt: skip
TYPE_HASHES: Final[dict[str, str]] = {k: f"RIHS01_{v}" for k, v in _HASH_HEX.items()}


class Direction(enum.StrEnum):
    """Seen from PX4: ``out`` it publishes (``publications``), ``in`` it subscribes."""

    OUT = "out"
    IN = "in"


@dataclass(frozen=True, slots=True)
class Topic:
    """One entry of ``dds_topics.yaml``: ``options`` its per-publisher overrides
    (``cc``/``rel``/``express``/``prio``), empty when it inherits the ``ZENOH_PUB_*``
    parameters."""

    topic: str
    type_name: str
    direction: Direction
    options: tuple[tuple[str, str], ...] = ()

    @property
    def uorb_name(self) -> str:
        """The uORB topic (the last part of the name: ``vehicle_visual_odometry``)."""
        return self.topic.rsplit("/", 1)[1]


_BLOCK = (("cc", "block"), ("rel", "reliable"), ("express", "true"))
_DROP = (("cc", "drop"), ("rel", "best_effort"), ("express", "true"))
_OUT: Final = (
    ("register_ext_component_reply", "RegisterExtComponentReply", _BLOCK),
    ("arming_check_request", "ArmingCheckRequest", _BLOCK),
    ("setpoint_config_reply", "SetpointConfigReply", _BLOCK),
    ("mode_completed", "ModeCompleted", _BLOCK),
    ("battery_status", "BatteryStatus", ()),
    ("collision_constraints", "CollisionConstraints", ()),
    ("estimator_status_flags", "EstimatorStatusFlags", ()),
    ("failsafe_flags", "FailsafeFlags", ()),
    ("manual_control_setpoint", "ManualControlSetpoint", ()),
    ("message_format_response", "MessageFormatResponse", ()),
    ("position_setpoint_triplet", "PositionSetpointTriplet", ()),
    ("sensor_combined", "SensorCombined", ()),
    ("timesync_status", "TimesyncStatus", ()),
    ("transponder_report", "TransponderReport", ()),
    ("vehicle_land_detected", "VehicleLandDetected", ()),
    ("vehicle_attitude", "VehicleAttitude", _DROP),
    ("vehicle_control_mode", "VehicleControlMode", ()),
    ("vehicle_command_ack", "VehicleCommandAck", _BLOCK),
    ("vehicle_global_position", "VehicleGlobalPosition", _DROP),
    ("vehicle_gnss", "VehicleGnss", _DROP),
    ("vehicle_local_position", "VehicleLocalPosition", _DROP),
    ("vehicle_odometry", "VehicleOdometry", _DROP),
    ("vehicle_status", "VehicleStatus", ()),
    ("airspeed_validated", "AirspeedValidated", ()),
    ("vtol_vehicle_status", "VtolVehicleStatus", ()),
    ("home_position", "HomePosition", ()),
    ("wind", "Wind", ()),
    ("gimbal_device_attitude_status", "GimbalDeviceAttitudeStatus", ()),
    ("config_overrides_confirm", "ConfigOverrides", _BLOCK),
    ("vtx", "Vtx", ()),
    ("input_rc", "InputRc", ()),
)
_IN: Final = (
    ("register_ext_component_request", "RegisterExtComponentRequest"),
    ("unregister_ext_component", "UnregisterExtComponent"),
    ("setpoint_config", "SetpointConfig"),
    ("config_overrides_request", "ConfigOverrides"),
    ("arming_check_reply", "ArmingCheckReply"),
    ("message_format_request", "MessageFormatRequest"),
    ("mode_completed", "ModeCompleted"),
    ("distance_sensor", "DistanceSensor"),
    ("manual_control_input", "ManualControlSetpoint"),
    ("offboard_control_mode", "OffboardControlMode"),
    ("onboard_computer_status", "OnboardComputerStatus"),
    ("obstacle_distance", "ObstacleDistance"),
    ("sensor_optical_flow", "SensorOpticalFlow"),
    ("goto_setpoint", "GotoSetpoint"),
    ("telemetry_status", "TelemetryStatus"),
    ("trajectory_setpoint", "TrajectorySetpoint"),
    ("vehicle_attitude_setpoint", "VehicleAttitudeSetpoint"),
    ("vehicle_mocap_odometry", "VehicleOdometry"),
    ("vehicle_rates_setpoint", "VehicleRatesSetpoint"),
    ("vehicle_visual_odometry", "VehicleOdometry"),
    ("vehicle_command", "VehicleCommand"),
    ("vehicle_command_mode_executor", "VehicleCommand"),
    ("vehicle_thrust_setpoint", "VehicleThrustSetpoint"),
    ("vehicle_torque_setpoint", "VehicleTorqueSetpoint"),
    ("actuator_motors", "ActuatorMotors"),
    ("actuator_servos", "ActuatorServos"),
    ("sensor_gnss", "SensorGnss"),
    ("fixed_wing_longitudinal_setpoint", "FixedWingLongitudinalSetpoint"),
    ("fixed_wing_lateral_setpoint", "FixedWingLateralSetpoint"),
    ("longitudinal_control_configuration", "LongitudinalControlConfiguration"),
    ("lateral_control_configuration", "LateralControlConfiguration"),
    ("surface_vehicle_position_setpoint", "SurfaceVehiclePositionSetpoint"),
    ("surface_vehicle_course_setpoint", "SurfaceVehicleCourseSetpoint"),
    ("surface_vehicle_speed_setpoint", "SurfaceVehicleSpeedSetpoint"),
    ("surface_vehicle_attitude_setpoint", "SurfaceVehicleAttitudeSetpoint"),
    ("surface_vehicle_rate_setpoint", "SurfaceVehicleRateSetpoint"),
    ("surface_vehicle_thrust_setpoint", "SurfaceVehicleThrustSetpoint"),
    ("surface_vehicle_steering_setpoint", "SurfaceVehicleSteeringSetpoint"),
    ("landing_gear", "LandingGear"),
    ("aux_global_position", "AuxGlobalPosition"),
)

#: Every topic of ``dds_topics.yaml`` (commit ``07c95a5``), publications then subscriptions.
TOPICS: Final[tuple[Topic, ...]] = tuple(
    [Topic(f"/fmu/out/{n}", t, Direction.OUT, o) for n, t, o in _OUT]
    + [Topic(f"/fmu/in/{n}", t, Direction.IN) for n, t in _IN]
)

#: The topics the project uses (PX4's direction), those with a layout here.
USED_OUT: Final = (
    "vehicle_odometry", "vehicle_status", "vehicle_attitude", "sensor_combined",
    "vehicle_land_detected", "failsafe_flags", "vehicle_command_ack", "timesync_status",
    "vehicle_local_position",
)  # fmt: skip
USED_IN: Final = (
    "offboard_control_mode", "vehicle_rates_setpoint", "vehicle_torque_setpoint",
    "vehicle_thrust_setpoint", "actuator_motors", "vehicle_visual_odometry",
    "vehicle_command", "trajectory_setpoint", "vehicle_attitude_setpoint",
)  # fmt: skip


def topic(name: str, direction: Direction | None = None) -> Topic:
    """The entry of ``/fmu/out/<name>`` or ``/fmu/in/<name>`` (``name`` may be either the
    short uORB name or the full topic); :class:`RmwError` (reason ``topic``) if none."""
    for t in TOPICS:
        if (t.topic == name or t.uorb_name == name) and direction in (None, t.direction):
            return t
    raise RmwError("topic", f"{name!r} is not a topic of PX4's dds_topics.yaml")


_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _check(domain_id: int, topic_name: str, namespace: str) -> str:
    if not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise RmwError("domain_id", f"domain id {domain_id} is outside 0..{MAX_DOMAIN_ID}")
    if not topic_name.startswith("/") or not all(
        _TOKEN.fullmatch(p) for p in topic_name[1:].split("/")
    ):
        raise RmwError("topic", f"{topic_name!r} is not a fully qualified topic (/fmu/...)")
    ns = namespace.strip("/")
    if ns and not all(_TOKEN.fullmatch(p) for p in ns.split("/")):
        raise RmwError("namespace", f"namespace {namespace!r} is not ROS name tokens")
    return ("/" + ns if ns else "") + topic_name


def type_hash(type_name: str) -> str:
    """The RIHS01 hash PX4 puts in keys for ``type_name`` (``VehicleOdometry``)."""
    try:
        return TYPE_HASHES[type_name]
    except KeyError:
        raise RmwError("type_name", f"no layout (hence no hash) for {type_name!r}") from None


def dds_type(type_name: str) -> str:
    """``VehicleOdometry`` -> ``px4_msgs::msg::dds_::VehicleOdometry_``."""
    if not _TOKEN.fullmatch(type_name):
        raise RmwError("type_name", f"{type_name!r} is not a message name")
    return f"{KEYEXPR_MSG_NAME}{type_name}_"


def data_key(
    topic: str,
    type_name: str,
    *,
    domain_id: int = 0,
    namespace: str = "",
    hash_: str | None = None,
) -> str:
    """The key PX4 publishes or subscribes ``topic`` (``/fmu/in/vehicle_command``) on.
    ``hash_`` overrides the type hash (``*`` for :func:`subscriber_key`,
    :data:`NO_TYPE_HASH` for a Humble build)."""
    full = _check(domain_id, topic, namespace)
    h = type_hash(type_name) if hash_ is None else hash_
    return f"{domain_id}{full}/{dds_type(type_name)}/{h}"


def subscriber_key(topic: str, type_name: str, *, domain_id: int = 0, namespace: str = "") -> str:
    """A key expression matching ``topic`` of ``type_name`` with any type hash (one chunk:
    never another type), for a subscriber that tolerates a PX4 built from other
    message definitions or without hashes."""
    return data_key(topic, type_name, domain_id=domain_id, namespace=namespace, hash_="*")


def zid_hex(zid: str) -> str:
    """PX4's ``%02x`` x 16 form of a session id from Python's ``str(ZenohId)`` (module
    docstring: Python prints the bytes reversed, leading zero bytes dropped)."""
    z = zid.strip().lower()
    if not re.fullmatch(r"[0-9a-f]{1,32}", z):
        raise RmwError("zid", f"{zid!r} is not a Zenoh id in hex")
    if len(z) % 2:
        z = "0" + z
    return bytes.fromhex(z)[::-1].ljust(16, b"\x00").hex()


def _guid_hex(guid: bytes) -> str:
    if len(guid) != GID_BYTES:
        raise RmwError("guid", f"px4_guid of {len(guid)} bytes, not {GID_BYTES}")
    return guid.hex()


def node_token(zid: str, guid: bytes) -> str:
    """PX4's node token (always domain 0): ``zid`` in PX4's 32-hex form (:func:`zid_hex`)."""
    return f"{ADMIN_SPACE}/0/{zid}/0/0/NN/%/%/px4_{_guid_hex(guid)}"


def topic_token(
    zid: str,
    guid: bytes,
    topic: str,
    type_name: str,
    direction: Direction,
    *,
    domain_id: int = 0,
    namespace: str = "",
) -> str:
    """The token PX4 declares for one topic: ``MP`` for what it publishes (``out``), ``MS``
    for what it subscribes (``in``)."""
    full = _check(domain_id, topic, namespace)
    kind = "MP" if direction is Direction.OUT else "MS"
    return (
        f"{ADMIN_SPACE}/{domain_id}/{zid}/{TOKEN_NODE_ID}/{TOKEN_ENTITY_ID}/{kind}/%/%/"
        f"px4_{_guid_hex(guid)}/{mangle(full)}/{dds_type(type_name)}/"
        f"{type_hash(type_name)}/{TOKEN_QOS}"
    )


def liveliness_tokens(
    zid: str,
    guid: bytes,
    topics: tuple[Topic, ...] | list[Topic],
    *,
    domain_id: int = 0,
    namespace: str = "",
) -> list[str]:
    """The node token and one token per topic, in the order PX4 declares them (node,
    subscriptions, publications)."""
    subs = [t for t in topics if t.direction is Direction.IN]
    pubs = [t for t in topics if t.direction is Direction.OUT]
    return [node_token(zid, guid)] + [
        topic_token(zid, guid, t.topic, t.type_name, t.direction,
                    domain_id=domain_id, namespace=namespace)
        for t in subs + pubs
    ]  # fmt: skip


_ATT = struct.Struct("<qqB16s")


def encode_attachment(sequence_number: int, time_us: int, gid: bytes) -> bytes:
    """PX4's 33-byte attachment: ``time_us`` PX4's boot clock in microseconds."""
    if len(gid) != GID_BYTES:
        raise AttachmentError("attachment", f"GID of {len(gid)} bytes, not {GID_BYTES}")
    try:
        return _ATT.pack(sequence_number, time_us, GID_BYTES, gid)
    except struct.error as exc:
        raise AttachmentError("attachment", f"does not fit int64: {exc}") from None


def parse_attachment(data: bytes | bytearray | memoryview) -> Attachment:
    """Read PX4's attachment (or rmw_zenoh's: the same layout); ``source_timestamp_ns``
    then holds PX4's microseconds as sent. :class:`AttachmentError` for anything else."""
    return decode_attachment(data)
