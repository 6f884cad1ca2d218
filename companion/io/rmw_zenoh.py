"""rmw_zenoh's wire conventions, pure: key expressions, liveliness tokens, attachments.

``rmw_zenoh_cpp`` (ROS 2's Zenoh middleware, repository ``ros2/rmw_zenoh``) maps a ROS 2
publisher onto a Zenoh publisher plus a liveliness token, and sends each message as one
Zenoh ``put`` of the CDR bytes with an *attachment*. This module builds and parses the
three, so the service can take mocap from a ROS 2 driver running on rmw_zenoh (and publish
its odometry to ROS 2 tools) without ``zenoh-bridge-ros2dds``. No I/O and no ``zenoh``
import (the settings import it); :mod:`companion.io.rmw_session` declares the entities.

What is relied on, and where it is written down in ``ros2/rmw_zenoh``:

**Data key** (``docs/design.md`` "Topic and Service name mapping to Zenoh key
expressions"; ``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp`` ``TopicInfo::TopicInfo``)::

    <domain_id>/<fully qualified topic, leading and trailing '/' stripped>/<type>/<hash>
    0/vrpn_mocap/quad/pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_10f3...4cd8

The topic keeps its inner slashes in the data key (``strip_slashes``, not mangled: the
design document's example is ``0/robot1/chatter/...``); only the liveliness token mangles
``/`` to ``%``. ``<type>`` is the DDS-style name ``<pkg>::msg::dds_::<Name>_``
(``src/detail/type_support_common.cpp`` ``_create_type_name``); ``<hash>`` is the
REP-2016 type hash ``RIHS01_<sha256 hex>`` of the type description
(``rosidl_stringify_type_hash`` in ``src/detail/rmw_publisher_data.cpp``). A subscriber
here may put ``*`` for the hash: one chunk, so it matches any hash of that type and
topic, never another type.

**Liveliness token** of a publisher (``docs/design.md`` "Graph Cache";
``liveliness_utils.cpp`` ``Entity::Entity``, ``mangle_name``, ``qos_to_keyexpr``)::

    @ros2_lv/<domain>/<zid>/<node id>/<entity id>/MP/<enclave>/<namespace>/<node name>/
        <topic>/<type>/<hash>/<qos>

with ``<enclave>``, ``<namespace>``, ``<node name>``, ``<topic>`` mangled (each ``/``
becomes ``%``: the root namespace is ``%``, topic ``/a/b`` is ``%a%b``), ``NN`` for a
node's own token (``<entity id>`` = ``<node id>``, no topic part), ``MS`` for a
subscription, and ``<qos>`` in the compact form
``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
<liveliness>,<lease s>,<ns>`` where every value equal to rmw_zenoh's default
(``src/detail/qos.cpp``: reliable, volatile, keep-last, depth 42, infinite durations,
automatic liveliness) is left empty: a reliable, keep-last-10 publisher is
``::,10:,:,:,,`` (the design document's examples). ``@ros2_lv`` is a hermetic chunk:
``*`` and ``**`` never match it, so rmw_zenoh's graph subscribes to ``@ros2_lv/<d>/**``.

**Attachment** of each sample (``docs/design.md`` "Publishers";
``src/detail/attachment_helpers.cpp`` ``AttachmentData::serialize_to_zbytes``): Zenoh's
serialization format (``zenoh::ext::Serializer``) of ``(int64 sequence number, int64
source timestamp, std::array<uint8_t, 16> GID)``::

    bytes 0..7    sequence number, int64 little-endian, 1 for a publisher's first message
                  (``PublisherData``: ``sequence_number_(1)``, ``sequence_number_++``)
    bytes 8..15   source timestamp, int64 little-endian, ns since the UNIX epoch
                  (``get_system_time_in_ns``: ``std::chrono::system_clock``, at publish)
    byte  16      the GID's length as a LEB128 sequence length: 16 (0x10)
    bytes 17..32  the publisher's GID (rmw_zenoh: XXH3-128 of its liveliness key)

33 bytes. Two older layouts are decoded too: a 24-byte GID (41 bytes: ``rmw`` on ROS 2
Humble has ``RMW_GID_STORAGE_SIZE`` 24, Jazzy and later 16) and the *labelled* form of
rmw_zenoh on Jazzy up to 0.2.3, each value preceded by its name as a serialized string
(``"sequence_number"``, ``"source_timestamp"``, ``"source_gid"``; 77 bytes; replaced by
the unlabelled form in rmw_zenoh commit be147e93, see esol-community/rmw_zenoh_pico#3).
Anything else raises :class:`AttachmentError`; rmw_zenoh itself drops a sample whose
attachment it cannot read ("Unable to obtain attachment", ros2/rmw_zenoh#479).

**Type hashes**: the constants below are what ``rosbags``' ``Typestore.hash_rihs01``
computes (REP-2016's algorithm: SHA-256 of the JSON type description), which reproduces
rmw_zenoh's own example hash for ``std_msgs/msg/String`` in ``docs/design.md``
(``RIHS01_df668c74...1a18``); ``tests/unit/test_rmw_zenoh.py`` recomputes all three. A
message definition that changes between ROS distributions changes its hash: configure
``type_hash = "*"`` to accept whatever hash a driver's distribution sends.
"""

from __future__ import annotations

import enum
import re
import struct
from dataclasses import dataclass, field
from typing import Final

import xxhash

from companion.keyexpr import key_expr_error
from companion.params import (
    boolean,
    check_fields,
    integer,
    load,
    real,
    settings,
    string,
)
from companion.section import RuleError, Section

#: The liveliness tokens' admin space (``liveliness_utils.cpp`` ``ADMIN_SPACE``).
ADMIN_SPACE: Final = "@ros2_lv"
#: What rmw_zenoh puts for ``/`` in a mangled name (``SLASH_REPLACEMENT``).
SLASH_REPLACEMENT: Final = "%"
#: Any type hash (one chunk of the data key).
ANY_TYPE_HASH: Final = "*"
#: ROS 2's domain ids: 0..232 (ROS 2 docs, "The ROS_DOMAIN_ID"; rmw_zenoh takes any).
MAX_DOMAIN_ID: Final = 232

POSE_STAMPED: Final = "geometry_msgs/msg/PoseStamped"
POSE_STAMPED_TYPE_HASH: Final = (
    "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
)
ODOMETRY: Final = "nav_msgs/msg/Odometry"
ODOMETRY_TYPE_HASH: Final = (
    "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
)
#: rmw_zenoh's design document's example (std_msgs/msg/String), to check the algorithm.
STRING_TYPE_HASH: Final = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"

_HASH_RE = re.compile(r"RIHS01_[0-9a-f]{64}")
_TOKEN_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


class RmwError(ValueError):
    """A name, key or attachment does not follow rmw_zenoh's conventions; ``reason`` is a
    short token (for counting rejections)."""

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


class AttachmentError(RmwError):
    """An attachment that is none of rmw_zenoh's layouts (module docstring)."""


# --- names -------------------------------------------------------------------------------


def ros_name_error(name: str, what: str = "topic") -> str | None:
    """Why ``name`` is not a fully qualified ROS 2 name (``/`` alone allowed for a
    namespace), or ``None``. Rules of design.ros2.org "Topic and Service name mapping":
    starts with ``/``, tokens of ``[A-Za-z0-9_]`` not starting with a digit, no empty
    token, no trailing ``/``, no ``__``."""
    if what == "namespace" and name == "/":
        return None
    if not name.startswith("/"):
        return f"{what} {name!r} must be fully qualified (start with '/')"
    tokens = name[1:].split("/")
    for tok in tokens:
        if not _TOKEN_RE.fullmatch(tok):
            return (
                f"{what} {name!r}: token {tok!r} must be letters, digits and '_', "
                "not empty and not starting with a digit"
            )
    if "__" in name:
        return f"{what} {name!r} must not contain '__'"
    return None


def ros_namespace_for(namespace: str) -> str:
    """A ROS 2 namespace for a service namespace (``quad1`` -> ``/quad1``): characters a
    ROS name cannot hold become ``_``; ``/`` if nothing valid is left."""
    tokens = []
    for tok in namespace.strip("/").split("/"):
        t = re.sub(r"[^A-Za-z0-9_]", "_", tok)
        t = re.sub(r"_+", "_", t)
        if t and t[0].isdigit():
            t = "n" + t
        if t and t != "_":
            tokens.append(t)
    return "/" + "/".join(tokens) if tokens else "/"


def dds_type_name(ros_type: str) -> str:
    """``pkg/msg/Name`` -> rmw_zenoh's key type ``pkg::msg::dds_::Name_``."""
    parts = ros_type.split("/")
    if len(parts) != 3 or not all(_TOKEN_RE.fullmatch(p) for p in parts):
        raise RmwError("type_name", f"{ros_type!r} is not a ROS 2 type name pkg/msg/Name")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type_name(dds_type: str) -> str:
    """The inverse of :func:`dds_type_name`."""
    m = re.fullmatch(r"([A-Za-z_]\w*)::([A-Za-z_]\w*)::dds_::([A-Za-z_]\w*)_", dds_type)
    if m is None:
        raise RmwError("type_name", f"{dds_type!r} is not of the form pkg::msg::dds_::Name_")
    return f"{m[1]}/{m[2]}/{m[3]}"


def type_hash_error(type_hash: str, *, allow_any: bool = False) -> str | None:
    """Why ``type_hash`` is not ``RIHS01_<64 hex>`` (or ``*`` with ``allow_any``)."""
    if allow_any and type_hash == ANY_TYPE_HASH:
        return None
    if _HASH_RE.fullmatch(type_hash):
        return None
    extra = " or '*' (any)" if allow_any else ""
    return f"type hash {type_hash!r} is not RIHS01_ and 64 lower-case hex digits{extra}"


def mangle(name: str) -> str:
    """rmw_zenoh's ``mangle_name``: every ``/`` becomes ``%``."""
    return name.replace("/", SLASH_REPLACEMENT)


def demangle(name: str) -> str:
    """rmw_zenoh's ``demangle_name``: every ``%`` becomes ``/``."""
    return name.replace(SLASH_REPLACEMENT, "/")


def _check_domain(domain_id: int) -> None:
    if not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise RmwError("domain_id", f"domain id {domain_id} is outside 0..{MAX_DOMAIN_ID}")


# --- the data key --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TopicKey:
    """The parts of a data key (module docstring): ``topic`` fully qualified (``/a/b``)."""

    domain_id: int
    topic: str
    dds_type: str
    type_hash: str

    @property
    def key(self) -> str:
        return topic_key(self.domain_id, self.topic, self.dds_type, self.type_hash)


def topic_key(domain_id: int, topic: str, dds_type: str, type_hash: str) -> str:
    """The Zenoh key rmw_zenoh publishes ``topic`` on (``type_hash`` may be ``*``)."""
    _check_domain(domain_id)
    why = ros_name_error(topic)
    if why is not None:
        raise RmwError("topic", why)
    ros_type_name(dds_type)  # raises on a malformed type
    why = type_hash_error(type_hash, allow_any=True)
    if why is not None:
        raise RmwError("type_hash", why)
    key = f"{domain_id}/{topic.strip('/')}/{dds_type}/{type_hash}"
    why = key_expr_error(key)
    if why is not None:  # pragma: no cover - the checks above exclude it
        raise RmwError("key", why)
    return key


def parse_topic_key(key: str) -> TopicKey:
    """The parts of a data key; :class:`RmwError` (reason ``key``) when it is none."""
    chunks = key.split("/")
    if len(chunks) < 4:
        raise RmwError("key", f"{key!r} has fewer than 4 chunks (domain/topic/type/hash)")
    domain, *topic, dds_type, type_hash = chunks
    if not domain.isdigit():
        raise RmwError("key", f"{key!r}: domain {domain!r} is not a number")
    try:
        ros_type_name(dds_type)
    except RmwError as exc:
        raise RmwError("key", f"{key!r}: {exc}") from None
    return TopicKey(int(domain), "/" + "/".join(topic), dds_type, type_hash)


# --- QoS and liveliness tokens -------------------------------------------------------------


class Reliability(enum.IntEnum):
    """``rmw_qos_reliability_policy_e`` (rmw/types.h)."""

    RELIABLE = 1
    BEST_EFFORT = 2


class Durability(enum.IntEnum):
    """``rmw_qos_durability_policy_e``."""

    TRANSIENT_LOCAL = 1
    VOLATILE = 2


class History(enum.IntEnum):
    """``rmw_qos_history_policy_e``."""

    KEEP_LAST = 1
    KEEP_ALL = 2


#: rmw_zenoh's defaults (``src/detail/qos.cpp``): left empty in the token's QoS part.
_DEFAULT_QOS = (Reliability.RELIABLE, Durability.VOLATILE, History.KEEP_LAST, 42)


@dataclass(frozen=True, slots=True)
class Qos:
    """The QoS a token announces (deadline, lifespan, liveliness: rmw_zenoh's defaults)."""

    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE
    history: History = History.KEEP_LAST
    depth: int = 10

    def keyexpr(self) -> str:
        """rmw_zenoh's ``qos_to_keyexpr``: default values left empty."""
        rel, dur, hist, depth = _DEFAULT_QOS

        def part(value: int, default: int) -> str:
            return "" if value == default else str(int(value))

        return (
            f"{part(self.reliability, rel)}:{part(self.durability, dur)}:"
            f"{part(self.history, hist)},{part(self.depth, depth)}:,:,:,,"
        )


#: ``rmw_qos_profile_sensor_data`` (best effort, keep last 5): what mocap drivers use.
SENSOR_QOS: Final = Qos(Reliability.BEST_EFFORT, depth=5)


class EntityKind(enum.StrEnum):
    """The entity kinds of a token (``liveliness_utils.cpp`` ``entity_to_str``)."""

    NODE = "NN"
    PUBLISHER = "MP"
    SUBSCRIPTION = "MS"


@dataclass(frozen=True, slots=True)
class Entity:
    """One liveliness token's contents. Names unmangled (``namespace`` ``/`` or ``/a``,
    ``topic`` fully qualified); ``topic`` is ``None`` for a node."""

    domain_id: int
    zid: str
    node_id: int
    entity_id: int
    kind: EntityKind
    node_name: str
    namespace: str = "/"
    enclave: str = "/"
    topic: TopicKey | None = None
    qos: Qos | None = None

    def keyexpr(self) -> str:
        """The token's key (module docstring)."""
        _check_domain(self.domain_id)
        why = ros_name_error(self.namespace, "namespace")
        if why is not None:
            raise RmwError("namespace", why)
        if not _TOKEN_RE.fullmatch(self.node_name):
            raise RmwError("node_name", f"node name {self.node_name!r} is not a ROS name token")
        parts = [
            ADMIN_SPACE,
            str(self.domain_id),
            self.zid,
            str(self.node_id),
            str(self.entity_id),
            str(self.kind),
            mangle(self.enclave),
            mangle(self.namespace),
            mangle(self.node_name),
        ]
        if self.kind is not EntityKind.NODE:
            if self.topic is None:
                raise RmwError("topic", f"a {self.kind} token needs a topic")
            t = self.topic
            qos = self.qos or Qos()
            parts += [mangle(t.topic), mangle(t.dds_type), mangle(t.type_hash), qos.keyexpr()]
        key = "/".join(parts)
        why = key_expr_error(key)
        if why is not None:
            raise RmwError("key", why)
        return key

    def gid(self) -> bytes:
        """The entity's 16-byte GID as rmw_zenoh makes it (ros2/rmw_zenoh
        ``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp``, ``Entity``'s constructor): XXH3-128
        (seed 0; ``simplified_xxhash3.cpp`` is stock XXH3) of the liveliness token's key,
        stored as ``memcpy(gid, &low64, 8)`` then ``&high64`` (little-endian on the hosts
        ROS 2 runs on), so ROS 2 tools match our attachments' GID to our graph entity."""
        return gid_of(self.keyexpr().encode())


def gid_of(key: bytes) -> bytes:
    """rmw_zenoh's GID of a liveliness key (:meth:`Entity.gid`): XXH3-128's low 64 bits,
    then its high 64 bits, each little-endian."""
    h = xxhash.xxh3_128_intdigest(key)
    return (h & _U64).to_bytes(8, "little") + (h >> 64).to_bytes(8, "little")


def graph_key(domain_id: int) -> str:
    """What rmw_zenoh's graph cache subscribes to: every token of a domain."""
    _check_domain(domain_id)
    return f"{ADMIN_SPACE}/{domain_id}/**"


@dataclass(frozen=True, slots=True)
class TokenInfo:
    """What :func:`parse_token` reads from a token key (names demangled)."""

    domain_id: int
    zid: str
    kind: str
    namespace: str
    node_name: str
    topic: str | None = None
    dds_type: str | None = None
    type_hash: str | None = None


def parse_token(key: str) -> TokenInfo | None:
    """A token's parts, or ``None`` for a key that is not one of rmw_zenoh's tokens
    (``Entity::make(keyexpr)``: at least 9 chunks, 13 for a topic entity)."""
    chunks = key.split("/")
    if len(chunks) < 9 or chunks[0] != ADMIN_SPACE or not chunks[1].isdigit():
        return None
    kind = chunks[5]
    topic = dds_type = type_hash = None
    if kind != EntityKind.NODE:
        if len(chunks) < 13:
            return None
        topic, dds_type, type_hash = demangle(chunks[9]), demangle(chunks[10]), chunks[11]
    return TokenInfo(
        int(chunks[1]), chunks[2], kind, demangle(chunks[7]), demangle(chunks[8]),
        topic, dds_type, type_hash,
    )  # fmt: skip


# --- attachments ---------------------------------------------------------------------------

#: The GID size of ``rmw`` from Jazzy on (``RMW_GID_STORAGE_SIZE``); Humble's is 24.
GID_BYTES: Final = 16
_U64: Final = (1 << 64) - 1
_GID_SIZES: Final = (16, 24)
#: The attachment rmw_zenoh sends today: int64, int64, LEB128(16), 16 bytes.
ATTACHMENT_BYTES: Final = 8 + 8 + 1 + GID_BYTES
#: Longest attachment looked at (the labelled form with a 24-byte GID is 85 bytes).
MAX_ATTACHMENT_BYTES: Final = 128
_SEQ_TS = struct.Struct("<qq")
_LABELS: Final = ("sequence_number", "source_timestamp", "source_gid")


@dataclass(frozen=True, slots=True)
class Attachment:
    """rmw_zenoh's per-sample metadata (module docstring)."""

    sequence_number: int
    source_timestamp_ns: int
    source_gid: bytes = field(default=bytes(GID_BYTES))


def encode_attachment(a: Attachment) -> bytes:
    """The 33-byte attachment rmw_zenoh sends (16-byte GID)."""
    if len(a.source_gid) != GID_BYTES:
        raise AttachmentError("attachment", f"GID of {len(a.source_gid)} bytes, not {GID_BYTES}")
    try:
        head = _SEQ_TS.pack(a.sequence_number, a.source_timestamp_ns)
    except struct.error as exc:
        raise AttachmentError("attachment", f"does not fit int64: {exc}") from None
    return head + bytes([GID_BYTES]) + a.source_gid


def _read_label(data: bytes, at: int, label: str) -> int:
    raw = label.encode()
    if data[at : at + 1 + len(raw)] != bytes([len(raw)]) + raw:
        raise AttachmentError("attachment", f"labelled attachment lacks {label!r} at byte {at}")
    return at + 1 + len(raw)


def _decode_labelled(data: bytes) -> Attachment:
    at = _read_label(data, 0, _LABELS[0])
    if len(data) < at + 8:
        raise AttachmentError("attachment", "labelled attachment ends in its sequence number")
    (seq,) = struct.unpack_from("<q", data, at)
    at = _read_label(data, at + 8, _LABELS[1])
    if len(data) < at + 8:
        raise AttachmentError("attachment", "labelled attachment ends in its timestamp")
    (ts,) = struct.unpack_from("<q", data, at)
    at = _read_label(data, at + 8, _LABELS[2])
    n = data[at] if at < len(data) else -1
    if n not in _GID_SIZES or len(data) != at + 1 + n:
        raise AttachmentError(
            "attachment", f"labelled attachment of {len(data)} bytes: bad GID length {n}"
        )
    return Attachment(seq, ts, bytes(data[at + 1 :]))


def decode_attachment(data: bytes | bytearray | memoryview) -> Attachment:
    """Read an attachment in any of rmw_zenoh's layouts; :class:`AttachmentError`
    (reason ``attachment``) for anything else, with the length it had."""
    b = bytes(data)
    n = len(b)
    if n > MAX_ATTACHMENT_BYTES:
        raise AttachmentError("attachment", f"{n} bytes: longer than any rmw_zenoh attachment")
    if n > 0 and b[0] == len(_LABELS[0]) and b[1 : 1 + len(_LABELS[0])] == _LABELS[0].encode():
        return _decode_labelled(b)
    if n < 17:
        raise AttachmentError(
            "attachment", f"{n} bytes: rmw_zenoh's is {ATTACHMENT_BYTES} (seq, stamp, GID)"
        )
    gid_len = b[16]
    if gid_len not in _GID_SIZES or n != 17 + gid_len:
        raise AttachmentError(
            "attachment",
            f"{n} bytes with GID length byte {gid_len}: rmw_zenoh's is {ATTACHMENT_BYTES} "
            f"bytes with GID length {GID_BYTES}",
        )
    seq, ts = _SEQ_TS.unpack_from(b, 0)
    return Attachment(seq, ts, b[17:])


class SequenceTracker:
    """Counts lost and repeated samples from the attachments' sequence numbers, per
    publisher GID (a restarted driver has a new GID and starts at 1 again).

    ``lost`` adds up the numbers skipped (``seq - last - 1`` when ``seq > last + 1``);
    ``repeated`` counts samples whose number is not above the last one (duplicates or
    reordering). At most ``max_sources`` GIDs are remembered (the oldest is forgotten).
    """

    def __init__(self, max_sources: int = 16) -> None:
        self.max_sources = max_sources
        self._last: dict[bytes, int] = {}
        self.lost = 0
        self.repeated = 0

    @property
    def sources(self) -> int:
        return len(self._last)

    def observe(self, gid: bytes, seq: int) -> None:
        last = self._last.pop(gid, None)  # re-inserted: the dict keeps recency order
        if last is None:
            if len(self._last) >= self.max_sources:
                del self._last[next(iter(self._last))]
            self._last[gid] = seq
            return
        if seq <= last:
            self.repeated += 1
            self._last[gid] = last
            return
        self.lost += seq - last - 1
        self._last[gid] = seq


# --- the optional ROS 2 output: settings -------------------------------------------------


@settings
class Ros2Settings:
    """``[ros2]`` of the service config: the estimate published as ``nav_msgs/msg/Odometry``
    the way an rmw_zenoh publisher does (:class:`companion.io.rmw_session.OdometryPublisher`),
    so rviz and ``ros2 topic echo`` (on ``RMW_IMPLEMENTATION=rmw_zenoh_cpp``) see it."""

    publish_odometry: bool = boolean(
        default=False,
        doc="publish the estimate as nav_msgs/msg/Odometry (rviz, `ros2 topic echo` on rmw_zenoh)",
    )
    domain_id: int = integer(0, MAX_DOMAIN_ID, "ROS_DOMAIN_ID", default=0, doc="ROS_DOMAIN_ID")
    topic: str = string(default="", doc='fully qualified topic; "" = /<namespace>/odom')
    frame_id: str = string(
        default="world", doc="header.frame_id: the world frame (ENU, as REP-103)"
    )
    child_frame_id: str = string(
        default="base_link", doc="the body frame (FLU); the twist is given in it"
    )
    rate_hz: float = real(1.0, 200.0, "Hz", default=50.0, doc="odometry messages per second")

    def __post_init__(self) -> None:
        check_fields(self)
        why = None if not self.topic else ros_name_error(self.topic)
        if why is not None:
            raise RuleError(self, "topic", lambda k: f"{k('topic')}: {why}")
        with_nul = [n for n in ("frame_id", "child_frame_id") if "\x00" in getattr(self, n)]
        if with_nul:
            name = with_nul[0]
            raise RuleError(self, name, lambda k: f"{k(name)} holds a NUL character")

    @classmethod
    def from_section(cls, s: Section) -> Ros2Settings:
        """Read ``[ros2]``; a topic that is not a fully qualified ROS name is refused
        naming the key, as are unknown keys (:meth:`Section.done`)."""
        return load(cls, s)

    def topic_for(self, namespace: str) -> str:
        """The odometry topic: ``topic``, or ``/<namespace>/odom``."""
        if self.topic:
            return self.topic
        ns = ros_namespace_for(namespace)
        return ("" if ns == "/" else ns) + "/odom"
