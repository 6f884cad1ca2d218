"""Settings of the motion-capture ingest (:class:`companion.io.mocap.MocapIngest`), TOML
table ``[mocap]`` of the service config. Pure: the service's settings import these without
Zenoh (the key is checked by :mod:`companion.keyexpr`, not by ``zenoh.KeyExpr``).

Two wire formats (``format``):

``bridge`` (default)
    CDR ``geometry_msgs/msg/PoseStamped`` on ``key`` (default ``mocap/<body>/pose``), as
    ``zenoh-bridge-ros2dds`` publishes a DDS topic, and as :mod:`sim.mocap` does.
``rmw_zenoh``
    The same CDR from a ROS 2 driver running on ``rmw_zenoh_cpp``, with no bridge: the key
    is rmw_zenoh's ``<domain_id>/<topic>/geometry_msgs::msg::dds_::PoseStamped_/<type_hash>``
    (:mod:`companion.io.rmw_zenoh`), built from ``domain_id``, ``topic`` and ``type_hash``
    (``*``: any hash, for a distribution whose PoseStamped hash differs), and each sample
    must carry rmw_zenoh's attachment. ``key`` and ``body`` are not used then (the shipped
    configs set them for the bridge format, and a file extending them inherits them);
    ``domain_id``, ``topic`` or ``type_hash`` given with ``format = "bridge"`` are an error.
"""

from __future__ import annotations

import enum

from companion.frames import MocapFrame
from companion.io.cdr import DEFAULT_MAX_FRAME_ID_BYTES, DEFAULT_MAX_PAYLOAD_BYTES
from companion.io.rmw_zenoh import (
    MAX_DOMAIN_ID,
    POSE_STAMPED,
    POSE_STAMPED_TYPE_HASH,
    dds_type_name,
    ros_name_error,
    topic_key,
    type_hash_error,
)
from companion.keyexpr import key_expr_error
from companion.params import (
    Param,
    check_fields,
    integer,
    load,
    read_field,
    real,
    settings,
    string,
)
from companion.section import RuleError, Section

DEFAULT_BODY = "quad"


def default_key(body: str = DEFAULT_BODY) -> str:
    """Default Zenoh key of a rigid body's pose: ``mocap/<body>/pose``."""
    return f"mocap/{body}/pose"


#: The default ROS 2 topic of format ``rmw_zenoh`` (vrpn_mocap's ``/vrpn_mocap/<body>/pose``).
DEFAULT_TOPIC = f"/vrpn_mocap/{DEFAULT_BODY}/pose"
#: ``[mocap] body``: no field of its own, it only names the default key
#: (:meth:`MocapIngestConfig.from_section`).
BODY_KEY = Param("string", default=DEFAULT_BODY, doc="key mocap/<body>/pose unless `key` is given")
#: The keys of ``[mocap]`` that only format ``rmw_zenoh`` reads.
RMW_ZENOH_KEYS = ("domain_id", "topic", "type_hash")


class MocapFormat(enum.StrEnum):
    """The mocap stream's wire format (module docstring)."""

    BRIDGE = "bridge"
    RMW_ZENOH = "rmw_zenoh"


class StampMode(enum.StrEnum):
    """How header stamps are mapped to the receiver's monotonic clock
    (:mod:`companion.io.mocap`)."""

    REALTIME = "realtime"
    ESTIMATE = "estimate"


class Handoff(enum.StrEnum):
    """How samples cross from the Zenoh thread to the asyncio loop
    (:mod:`companion.io.mocap`)."""

    CALLBACK = "callback"
    RING = "ring"


def _none_if_empty(frame_id: str) -> str | None:
    return frame_id or None


@settings
class MocapIngestConfig:
    """Settings of :class:`MocapIngest` (TOML table ``[mocap]``, see :meth:`from_section`)."""

    key: str = string(default=default_key(), doc="Zenoh key; default mocap/<body>/pose")
    format: MocapFormat = string(
        choices=[m.value for m in MocapFormat],
        default="bridge",
        convert=MocapFormat,
        doc="bridge: CDR PoseStamped on `key` (zenoh-bridge-ros2dds's form); rmw_zenoh: from "
        "a ROS 2 driver on rmw_zenoh_cpp, no bridge (key "
        "<domain_id>/<topic>/geometry_msgs::msg::dds_::PoseStamped_/<hash>; `body` and "
        "`key` unused), with domain_id, topic and type_hash",
    )
    domain_id: int = integer(
        0, MAX_DOMAIN_ID, "ROS_DOMAIN_ID", default=0, doc="rmw_zenoh: ROS_DOMAIN_ID of the driver"
    )
    topic: str = string(
        default=DEFAULT_TOPIC, doc="rmw_zenoh: its PoseStamped topic, fully qualified"
    )
    type_hash: str = string(
        default=POSE_STAMPED_TYPE_HASH,
        doc="rmw_zenoh: RIHS01_... to match (default: PoseStamped's), or * for any",
    )
    frame: MocapFrame = string(
        choices=[m.value for m in MocapFrame],
        default="enu",
        convert=MocapFrame,
        doc="frame the mocap system reports in: enu | ned | yup",
    )
    expected_frame_id: str | None = string(
        default="",
        key="frame_id",
        convert=_none_if_empty,
        doc="header.frame_id to require; '' (None): accept any",
    )
    stamp_mode: StampMode = string(
        choices=[m.value for m in StampMode],
        default="realtime",
        convert=StampMode,
        doc="realtime: header stamps on CLOCK_REALTIME (same host / NTP / PTP); estimate: the"
        " sender's clock is unrelated, its offset is estimated from the arrivals "
        "(min-filter)",
    )
    min_latency_s: float = real(0.0, 1.0, "s", default=0.0, doc="estimate mode: known minimum")
    offset_window_s: float = real(
        0.05, 600.0, "s", default=2.0, doc="estimate mode: min-filter bucket length"
    )
    max_latency_s: float = real(
        0.0, 10.0, "s", default=0.5, lo_open=True, doc="older samples are rejected (stamp_too_old)"
    )
    max_future_s: float = real(
        0.0, 10.0, "s", default=0.02, doc="samples stamped further ahead are rejected"
    )
    max_payload_bytes: int = integer(100, 1 << 20, "bytes", default=DEFAULT_MAX_PAYLOAD_BYTES)
    max_frame_id_bytes: int = integer(
        1, 4096, "bytes", default=DEFAULT_MAX_FRAME_ID_BYTES, in_file=False
    )
    quat_norm_tolerance: float = real(
        0.0, 0.5, "1", default=1e-3, lo_open=True, doc="reject | |q| - 1 | above this"
    )
    max_abs_position_m: float = real(
        0.0, 1e6, "m", default=1000.0, lo_open=True, doc="reject any |coordinate| above this"
    )
    handoff: Handoff = string(
        choices=[m.value for m in Handoff], default="callback", convert=Handoff
    )
    ring_poll_period_s: float = real(1e-4, 0.1, "s", default=0.001)
    queue_depth: int = integer(
        1, 10_000, "samples", default=32, doc="buffered between the Zenoh thread and the loop"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        key = self.key
        why = key_expr_error(key)
        if why is not None:
            raise RuleError(
                self, "key", lambda k: f"{k('key')} = {key!r} is not a Zenoh key: {why}"
            )
        not_ros = [
            (name, why)
            for name, why in (
                ("topic", ros_name_error(self.topic)),
                ("type_hash", type_hash_error(self.type_hash, allow_any=True)),
            )
            if why is not None
        ]
        if not_ros:
            name, reason = not_ros[0]
            raise RuleError(self, name, lambda k: f"{k(name)}: {reason}")

    @property
    def subscribe_key(self) -> str:
        """The Zenoh key the ingest subscribes to: ``key``, or rmw_zenoh's data key."""
        if self.format is MocapFormat.BRIDGE:
            return self.key
        return topic_key(self.domain_id, self.topic, dds_type_name(POSE_STAMPED), self.type_hash)

    @classmethod
    def from_section(cls, s: Section) -> MocapIngestConfig:
        """Read a ``[mocap]`` table; unknown keys are rejected (:meth:`Section.done`).

        Keys: ``body`` (default ``quad``), ``key`` (default ``mocap/<body>/pose``) and the
        declared fields above (``frame_id`` for ``expected_frame_id``). With ``format =
        "rmw_zenoh"``, ``body``/``key`` are read but not used (module docstring); the
        rmw_zenoh keys given with ``format = "bridge"`` are refused.
        """
        fmt = read_field(cls, s, "format")
        given = [k for k in RMW_ZENOH_KEYS if s.has(k)]
        if fmt is MocapFormat.BRIDGE and given:
            raise s.error(
                given[0],
                f"{s.key(given[0])} is read with format = 'rmw_zenoh' only; "
                f"{s.key('format')} is 'bridge' (set format = 'rmw_zenoh')",
            )
        body = BODY_KEY.read(s, "body")
        return load(cls, s, key=read_field(cls, s, "key", default=default_key(body)))
