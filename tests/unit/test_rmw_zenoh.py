"""rmw_zenoh's wire conventions (companion.io.rmw_zenoh) against ``ros2/rmw_zenoh``'s own
examples (docs/design.md), Zenoh's serializer (``zenoh.ext``) and ``rosbags``; the
Odometry CDR against rosbags' serialiser; the ``[mocap]``/``[ros2]`` settings."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import zenoh.ext as ze
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore

from companion.io.cdr import ODOMETRY_TYPENAME, CdrError, OdometryMsg, encode_odometry
from companion.io.rmw_zenoh import (
    ATTACHMENT_BYTES,
    ODOMETRY,
    ODOMETRY_TYPE_HASH,
    POSE_STAMPED,
    POSE_STAMPED_TYPE_HASH,
    STRING_TYPE_HASH,
    Attachment,
    AttachmentError,
    Durability,
    Entity,
    EntityKind,
    History,
    Qos,
    Reliability,
    RmwError,
    Ros2Settings,
    SequenceTracker,
    TopicKey,
    dds_type_name,
    decode_attachment,
    demangle,
    encode_attachment,
    gid_of,
    graph_key,
    mangle,
    parse_token,
    parse_topic_key,
    ros_name_error,
    ros_namespace_for,
    ros_type_name,
    topic_key,
)
from companion.mocap_config import MocapFormat, MocapIngestConfig
from companion.section import ConfigError, Section

pytestmark = pytest.mark.unit

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
STRING = "std_msgs::msg::dds_::String_"
ADD_TWO_INTS_HASH = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"


# --- keys: rmw_zenoh's docs/design.md examples ------------------------------------------


def test_data_keys_are_the_design_documents_examples() -> None:
    assert (
        topic_key(0, "/chatter", STRING, STRING_TYPE_HASH)
        == f"0/chatter/{STRING}/{STRING_TYPE_HASH}"
    )
    # a namespace keeps its slash in the data key (strip_slashes, not mangle_name)
    assert (
        topic_key(0, "/robot1/chatter", STRING, STRING_TYPE_HASH)
        == f"0/robot1/chatter/{STRING}/{STRING_TYPE_HASH}"
    )
    srv = dds_type_name("example_interfaces/srv/AddTwoInts")
    assert srv == "example_interfaces::srv::dds_::AddTwoInts_"
    assert topic_key(2, "/add_two_ints", srv, ADD_TWO_INTS_HASH) == (
        f"2/add_two_ints/{srv}/{ADD_TWO_INTS_HASH}"
    )


def test_the_mocap_key_and_its_wildcard() -> None:
    pose = dds_type_name(POSE_STAMPED)
    assert pose == "geometry_msgs::msg::dds_::PoseStamped_"
    assert ros_type_name(pose) == POSE_STAMPED
    key = topic_key(0, "/vrpn_mocap/quad/pose", pose, POSE_STAMPED_TYPE_HASH)
    assert key == f"0/vrpn_mocap/quad/pose/{pose}/{POSE_STAMPED_TYPE_HASH}"
    assert parse_topic_key(key) == TopicKey(
        0, "/vrpn_mocap/quad/pose", pose, POSE_STAMPED_TYPE_HASH
    )
    assert topic_key(7, "/a", pose, "*") == f"7/a/{pose}/*"


@pytest.mark.parametrize(
    ("topic", "why"),
    [
        ("vrpn/pose", "fully qualified"),
        ("/vrpn/pose/", "token ''"),
        ("/vrpn//pose", "token ''"),
        ("/1quad/pose", "token '1quad'"),
        ("/quad-1/pose", "token 'quad-1'"),
        ("/quad__1/pose", "'__'"),
        ("/", "token ''"),
    ],
)
def test_topics_that_are_not_fully_qualified_ros_names_are_refused(topic: str, why: str) -> None:
    err = ros_name_error(topic)
    assert err is not None and why in err
    with pytest.raises(RmwError, match="topic"):
        topic_key(0, topic, STRING, STRING_TYPE_HASH)


def test_bad_domains_hashes_and_types_are_refused() -> None:
    with pytest.raises(RmwError, match="domain id 233"):
        topic_key(233, "/a", STRING, STRING_TYPE_HASH)
    with pytest.raises(RmwError, match="type hash"):
        topic_key(0, "/a", STRING, "RIHS01_abc")
    with pytest.raises(RmwError, match="type hash"):
        topic_key(0, "/a", STRING, STRING_TYPE_HASH.upper())
    with pytest.raises(RmwError, match="pkg::msg::dds_::Name_"):
        topic_key(0, "/a", "std_msgs/msg/String", STRING_TYPE_HASH)
    with pytest.raises(RmwError, match="key"):
        parse_topic_key("mocap/quad/pose")
    with pytest.raises(RmwError, match="key"):
        parse_topic_key("x/a/std_msgs::msg::dds_::String_/h")


# --- liveliness tokens ------------------------------------------------------------------


def test_tokens_are_the_design_documents_examples() -> None:
    chatter = TopicKey(2, "/chatter", STRING, STRING_TYPE_HASH)
    node = Entity(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 0, EntityKind.NODE, "listener")
    assert node.keyexpr() == "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    sub = Entity(
        2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 10, EntityKind.SUBSCRIPTION, "listener",
        topic=chatter, qos=Qos(depth=10),
    )  # fmt: skip
    assert sub.keyexpr() == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
        f"{STRING}/{STRING_TYPE_HASH}/::,10:,:,:,,"
    )
    pub = Entity(
        2, "8b20917502ee955ac4476e0266340d5c", 0, 10, EntityKind.PUBLISHER, "talker",
        topic=chatter, qos=Qos(depth=7),
    )  # fmt: skip
    assert pub.keyexpr() == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
        f"{STRING}/{STRING_TYPE_HASH}/::,7:,:,:,,"
    )
    info = parse_token(pub.keyexpr())
    assert info is not None
    assert (info.domain_id, info.kind, info.namespace, info.node_name) == (2, "MP", "/", "talker")
    assert (info.topic, info.dds_type, info.type_hash) == ("/chatter", STRING, STRING_TYPE_HASH)
    assert graph_key(2) == "@ros2_lv/2/**"


def test_namespaces_and_topics_are_mangled_in_tokens_only() -> None:
    t = TopicKey(0, "/vrpn_mocap/quad/pose", dds_type_name(POSE_STAMPED), POSE_STAMPED_TYPE_HASH)
    e = Entity(0, "ab", 3, 4, EntityKind.PUBLISHER, "client", namespace="/vrpn_mocap", topic=t)
    chunks = e.keyexpr().split("/")
    assert chunks[5:10] == ["MP", "%", "%vrpn_mocap", "client", "%vrpn_mocap%quad%pose"]
    info = parse_token(e.keyexpr())
    assert info is not None and info.namespace == "/vrpn_mocap"
    assert info.topic == "/vrpn_mocap/quad/pose"
    assert demangle(mangle("/a/b")) == "/a/b" and mangle("/a/b") == "%a%b"
    assert len(e.gid()) == 16 and e.gid() == gid_of(e.keyexpr().encode())
    other = Entity(0, "ab", 3, 5, EntityKind.PUBLISHER, "client", namespace="/vrpn_mocap", topic=t)
    assert other.gid() != e.gid()


def test_gid_is_xxh3_128_low_half_first_as_rmw_zenoh_stores_it() -> None:
    """XXH3-128 of the empty input is 99aa06d3014798d8 6001c324468d497f (xxHash's published
    test vector: high64, low64); rmw_zenoh memcpy's low64 then high64 on a little-endian
    host (liveliness_utils.cpp)."""
    assert gid_of(b"").hex() == "7f498d4624c30160" + "d8984701d306aa99"


def test_qos_is_written_compactly_with_rmw_zenohs_defaults_left_empty() -> None:
    assert Qos(depth=42).keyexpr() == "::,:,:,:,,"
    assert Qos(Reliability.BEST_EFFORT, depth=5).keyexpr() == "2::,5:,:,:,,"
    # the older design example's QoS (best effort, transient local, keep all, depth 10)
    q = Qos(Reliability.BEST_EFFORT, Durability.TRANSIENT_LOCAL, History.KEEP_ALL, 10)
    assert q.keyexpr() == "2:1:2,10:,:,:,,"


def test_parse_token_ignores_keys_that_are_not_tokens() -> None:
    assert parse_token("@ros2_lv/0/abc") is None
    assert parse_token("@other/0/z/0/0/NN/%/%/n") is None
    assert parse_token("@ros2_lv/0/z/0/1/MP/%/%/n/%t") is None  # a publisher without topic


# --- attachments ------------------------------------------------------------------------

GID = bytes(range(16))


def _zenoh_serialized(seq: int, ts: int, gid: bytes) -> bytes:
    """What zenoh-cpp's ``ext::Serializer`` makes of (int64, int64, std::array<uint8_t,N>):
    the Python binding implements the same format."""
    return bytes(ze.z_serialize((ze.Int64(seq), ze.Int64(ts), gid)).to_bytes())


@SETTINGS
@given(
    seq=st.integers(-(2**63), 2**63 - 1),
    ts=st.integers(-(2**63), 2**63 - 1),
    gid=st.binary(min_size=16, max_size=16),
)
def test_attachment_is_zenohs_serialization_of_seq_stamp_gid(seq: int, ts: int, gid: bytes) -> None:
    data = encode_attachment(Attachment(seq, ts, gid))
    assert len(data) == ATTACHMENT_BYTES == 33
    assert data == _zenoh_serialized(seq, ts, gid)
    assert decode_attachment(data) == Attachment(seq, ts, gid)


def test_older_attachment_layouts_decode_too() -> None:
    humble = _zenoh_serialized(5, 123, bytes(24))  # rmw's RMW_GID_STORAGE_SIZE on Humble
    assert len(humble) == 41
    assert decode_attachment(humble) == Attachment(5, 123, bytes(24))
    labelled = bytes(
        ze.z_serialize(
            ("sequence_number", ze.Int64(9), "source_timestamp", ze.Int64(77), "source_gid", GID)
        ).to_bytes()
    )
    assert len(labelled) == 77
    assert decode_attachment(labelled) == Attachment(9, 77, GID)


@pytest.mark.parametrize(
    "data",
    [
        b"",
        bytes(16),
        _zenoh_serialized(1, 2, GID)[:-1],
        _zenoh_serialized(1, 2, GID) + b"\x00",
        _zenoh_serialized(1, 2, bytes(15)),
        _zenoh_serialized(1, 2, bytes(32)),
        bytes(200),
        bytes(ze.z_serialize(("sequence_number", ze.Int64(9))).to_bytes()),
    ],
)
def test_anything_else_is_refused_with_its_length(data: bytes) -> None:
    with pytest.raises(AttachmentError, match="attachment") as exc:
        decode_attachment(data)
    assert exc.value.reason == "attachment"


def test_encoding_refuses_a_wrong_gid_or_a_number_beyond_int64() -> None:
    with pytest.raises(AttachmentError, match="GID of 24 bytes"):
        encode_attachment(Attachment(1, 2, bytes(24)))
    with pytest.raises(AttachmentError, match="int64"):
        encode_attachment(Attachment(2**63, 2, GID))


def test_sequence_tracker_counts_gaps_and_repeats_per_publisher() -> None:
    t = SequenceTracker(max_sources=2)
    for seq in (1, 2, 5, 6, 6, 4, 7):  # lost 3 and 4; 6 again and 4 late
        t.observe(b"a", seq)
    assert (t.lost, t.repeated) == (2, 2)
    t.observe(b"b", 100)  # a second publisher starts anywhere
    t.observe(b"b", 101)
    assert (t.lost, t.repeated, t.sources) == (2, 2, 2)
    t.observe(b"c", 1)  # a third: the least recent (a) is forgotten
    assert t.sources == 2
    t.observe(b"a", 1)  # known afresh: no repeat counted
    assert (t.lost, t.repeated) == (2, 2)


# --- type hashes and the Odometry CDR against rosbags -------------------------------------

TS = get_typestore(Stores.LATEST)
T = TS.types


@pytest.mark.parametrize(
    ("ros_type", "expected"),
    [
        ("std_msgs/msg/String", STRING_TYPE_HASH),  # rmw_zenoh's docs/design.md example
        (POSE_STAMPED, POSE_STAMPED_TYPE_HASH),
        (ODOMETRY, ODOMETRY_TYPE_HASH),
    ],
)
def test_type_hashes_are_rep2016s_as_rosbags_computes_them(ros_type: str, expected: str) -> None:
    assert TS.hash_rihs01(ros_type) == expected
    assert get_typestore(Stores.ROS2_JAZZY).hash_rihs01(ros_type) == expected


def _rosbags_odometry(m: OdometryMsg) -> object:
    def vec(v: tuple[float, ...]) -> object:
        return T["geometry_msgs/msg/Vector3"](x=v[0], y=v[1], z=v[2])

    return T[ODOMETRY](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=m.stamp_sec, nanosec=m.stamp_nanosec),
            frame_id=m.frame_id,
        ),
        child_frame_id=m.child_frame_id,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](
                    x=m.position_m[0], y=m.position_m[1], z=m.position_m[2]
                ),
                orientation=T["geometry_msgs/msg/Quaternion"](
                    x=m.orientation_xyzw[0],
                    y=m.orientation_xyzw[1],
                    z=m.orientation_xyzw[2],
                    w=m.orientation_xyzw[3],
                ),
            ),
            covariance=np.array(m.pose_covariance, dtype=np.float64),
        ),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                linear=vec(m.linear_m_s), angular=vec(m.angular_rad_s)
            ),
            covariance=np.array(m.twist_covariance, dtype=np.float64),
        ),
    )


floats = st.floats(allow_nan=False, width=64)
vec3 = st.tuples(floats, floats, floats)
names = st.text(
    st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), max_size=12
)


@SETTINGS
@given(
    sec=st.integers(-(2**31), 2**31 - 1),
    nanosec=st.integers(0, 2**32 - 1),
    frame=names,
    child=names,
    p=vec3,
    q=st.tuples(floats, floats, floats, floats),
    v=vec3,
    w=vec3,
    cov=st.lists(floats, min_size=36, max_size=36),
)
def test_odometry_cdr_is_byte_identical_to_rosbags(
    sec: int, nanosec: int, frame: str, child: str, p: tuple[float, float, float],
    q: tuple[float, float, float, float], v: tuple[float, float, float],
    w: tuple[float, float, float], cov: list[float],
) -> None:  # fmt: skip
    m = OdometryMsg(sec, nanosec, frame, child, p, q, v, w, tuple(cov), tuple(reversed(cov)))
    ours = encode_odometry(m)
    assert ours == bytes(TS.serialize_cdr(_rosbags_odometry(m), ODOMETRY_TYPENAME))
    back = TS.deserialize_cdr(ours, ODOMETRY_TYPENAME)
    assert back.child_frame_id == child and back.pose.pose.position.x == p[0]


def test_odometry_encoding_refuses_what_cdr_cannot_carry() -> None:
    ok = OdometryMsg(0, 0, "world", "base_link", (0, 0, 0), (0, 0, 0, 1), (0, 0, 0), (0, 0, 0))
    assert len(encode_odometry(ok)) == 724
    for bad, why in (
        (OdometryMsg(2**31, 0, "w", "b", (0, 0, 0), (0, 0, 0, 1), (0, 0, 0), (0, 0, 0)), "int32"),
        (OdometryMsg(0, 0, "w\x00", "b", (0, 0, 0), (0, 0, 0, 1), (0, 0, 0), (0, 0, 0)), "NUL"),
        (
            OdometryMsg(0, 0, "w", "b", (0, 0, 0), (0, 0, 0, 1), (0, 0, 0), (0, 0, 0), (0.0,) * 9),
            "36",
        ),
    ):
        with pytest.raises(CdrError, match=why):
            encode_odometry(bad)


# --- settings -----------------------------------------------------------------------------


def _section(table: dict[str, object]) -> Section:
    return Section(dict(table), "test.toml", "mocap.")


def test_mocap_format_rmw_zenoh_builds_the_key_from_domain_topic_and_hash() -> None:
    cfg = MocapIngestConfig.from_section(
        _section({"format": "rmw_zenoh", "domain_id": 3, "topic": "/vrpn_mocap/cf1/pose"})
    )
    assert cfg.format is MocapFormat.RMW_ZENOH
    assert cfg.subscribe_key == (
        f"3/vrpn_mocap/cf1/pose/geometry_msgs::msg::dds_::PoseStamped_/{POSE_STAMPED_TYPE_HASH}"
    )
    wild = MocapIngestConfig.from_section(
        _section({"format": "rmw_zenoh", "type_hash": "*", "key": "mocap/x/pose", "body": "x"})
    )
    assert wild.subscribe_key.endswith("/pose/geometry_msgs::msg::dds_::PoseStamped_/*")
    assert wild.subscribe_key.startswith("0/vrpn_mocap/quad/pose/")
    bridge = MocapIngestConfig.from_section(_section({"body": "x"}))
    assert bridge.format is MocapFormat.BRIDGE and bridge.subscribe_key == "mocap/x/pose"


@pytest.mark.parametrize(
    ("table", "key", "why"),
    [
        ({"topic": "/a/b"}, "mocap.topic", "format = 'rmw_zenoh' only"),
        ({"format": "rmw_zenoh", "topic": "a/b"}, "mocap.topic", "fully qualified"),
        ({"format": "rmw_zenoh", "type_hash": "RIHS01_x"}, "mocap.type_hash", "64 lower-case"),
        ({"format": "rmw_zenoh", "domain_id": 300}, "mocap.domain_id", "300"),
        ({"format": "ros2dds"}, "mocap.format", "ros2dds"),
    ],
)
def test_bad_mocap_settings_name_their_key(table: dict[str, object], key: str, why: str) -> None:
    with pytest.raises(ConfigError) as exc:
        MocapIngestConfig.from_section(_section(table))
    assert key in str(exc.value) and why in str(exc.value)


def test_ros2_settings_default_topic_follows_the_namespace() -> None:
    assert Ros2Settings().topic_for("quad1") == "/quad1/odom"
    assert Ros2Settings(topic="/lab/odom").topic_for("quad1") == "/lab/odom"
    assert ros_namespace_for("quad-1") == "/quad_1"
    assert ros_namespace_for("lab/2nd") == "/lab/n2nd"
    assert ros_namespace_for("--") == "/"
    with pytest.raises(ValueError, match="fully qualified"):
        Ros2Settings(topic="odom")
    with pytest.raises(ConfigError, match=r"ros2\.topic"):
        Ros2Settings.from_section(Section({"topic": "odom"}, "t.toml", "ros2."))


def test_the_shipped_configs_load_with_the_new_keys() -> None:
    from companion.service.config import load_service_config

    root = Path(__file__).resolve().parents[2]
    c = load_service_config(root / "config" / "companion-sim.toml")
    assert c.mocap.format is MocapFormat.BRIDGE and not c.ros2.publish_odometry
    assert math.isclose(c.ros2.rate_hz, 50.0)
