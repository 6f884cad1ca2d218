"""PX4's zenoh module's wire conventions (companion.io.px4_zenoh) against strings built by
hand from its source, ``PX4/PX4-Autopilot`` ``src/modules/zenoh/`` (commits in the module
docstring), and the type hashes against rosbags' REP-2016 implementation."""

from __future__ import annotations

import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from companion.io.px4_msgs import MSG_DEFINITIONS, ros_type
from companion.io.px4_zenoh import (
    ATTACHMENT_BYTES,
    TOPICS,
    TYPE_HASHES,
    USED_IN,
    USED_OUT,
    Direction,
    data_key,
    encode_attachment,
    liveliness_tokens,
    node_token,
    parse_attachment,
    subscriber_key,
    topic,
    topic_token,
    type_hash,
    zid_hex,
)
from companion.io.rmw_zenoh import AttachmentError, RmwError, parse_token

pytestmark = pytest.mark.unit

ODOM_HASH = "RIHS01_4295b96ad312084aa35c84bdcec65ba2f57eb4f6a293d57d52d95acbe99ff817"
ZID = "0123456789abcdef0123456789abcdef"
GUID = bytes(range(0x10, 0x20))


def test_type_hashes_are_rep2016_of_the_layouts() -> None:
    ts = get_typestore(Stores.EMPTY)
    for name, text in MSG_DEFINITIONS.items():
        ts.register(get_types_from_msg(text, ros_type(name)))
    assert set(TYPE_HASHES) == set(MSG_DEFINITIONS)
    for name in MSG_DEFINITIONS:
        assert TYPE_HASHES[name] == ts.hash_rihs01(ros_type(name)), name


def test_data_key_as_zenoh_cpp_builds_it() -> None:
    # zenoh.cpp (022a18b) generate_rmw_zenoh_topic_keyexpr:
    #   "%" PRId32 "%s/" KEYEXPR_MSG_NAME "%s_/RIHS01_%02x..." with ZENOH_DOMAIN_ID, the
    #   topic of dds_topics.yaml ("/fmu/out/vehicle_odometry") and toCamelCase(uORB name)
    assert data_key("/fmu/out/vehicle_odometry", "VehicleOdometry") == (
        "0/fmu/out/vehicle_odometry/px4_msgs::msg::dds_::VehicleOdometry_/" + ODOM_HASH
    )
    assert data_key("/fmu/in/vehicle_rates_setpoint", "VehicleRatesSetpoint", domain_id=7) == (
        "7/fmu/in/vehicle_rates_setpoint/px4_msgs::msg::dds_::VehicleRatesSetpoint_/"
        "RIHS01_dd5600094f522966ef850e22847b52fa6addb66795b4631c69a2ce0a8efe4063"
    )
    # a namespace: the topic as edited into pub.csv/sub.csv (zenoh_config.cpp AddPubSub)
    assert data_key("/fmu/in/vehicle_command", "VehicleCommand", namespace="uav2").startswith(
        "0/uav2/fmu/in/vehicle_command/px4_msgs::msg::dds_::VehicleCommand_/RIHS01_"
    )
    # without CONFIG_ZENOH_KEY_TYPE_HASH: the literal "TypeHashNotSupported"
    assert data_key("/fmu/out/vehicle_status", "VehicleStatus", hash_="TypeHashNotSupported") == (
        "0/fmu/out/vehicle_status/px4_msgs::msg::dds_::VehicleStatus_/TypeHashNotSupported"
    )
    assert subscriber_key("/fmu/out/vehicle_odometry", "VehicleOdometry") == (
        "0/fmu/out/vehicle_odometry/px4_msgs::msg::dds_::VehicleOdometry_/*"
    )


def test_bad_names_are_refused_with_a_reason() -> None:
    for call, reason in (
        (lambda: data_key("fmu/out/x", "VehicleOdometry"), "topic"),
        (lambda: data_key("/fmu/out/x", "VehicleOdometry", domain_id=233), "domain_id"),
        (lambda: data_key("/fmu/out/x", "VehicleOdometry", namespace="a b"), "namespace"),
        (lambda: data_key("/fmu/out/x", "NoSuchType"), "type_name"),
        (lambda: topic("no_such_topic"), "topic"),
    ):
        with pytest.raises(RmwError) as e:
            call()
        assert e.value.reason == reason


def test_tokens_as_zenoh_cpp_builds_them() -> None:
    # generate_rmw_zenoh_node_liveliness_keyexpr: "@ros2_lv/0/<zid 16 x %02x>/0/0/NN/%%/%%/"
    #   "px4_<guid 16 x %02x>" (domain 0 is a literal there)
    assert node_token(ZID, GUID) == (
        "@ros2_lv/0/0123456789abcdef0123456789abcdef/0/0/NN/%/%/"
        "px4_101112131415161718191a1b1c1d1e1f"
    )
    # generate_rmw_zenoh_topic_liveliness_keyexpr: "@ros2_lv/%d/<zid>/0/11/%s/%%/%%/px4_<guid>/"
    #   "<topic, '/' -> '%'>/" KEYEXPR_MSG_NAME "%s_/RIHS01_<hash>" "/::,7:,:,:,,"
    assert topic_token(
        ZID, GUID, "/fmu/out/vehicle_odometry", "VehicleOdometry", Direction.OUT, domain_id=3
    ) == (
        "@ros2_lv/3/0123456789abcdef0123456789abcdef/0/11/MP/%/%/"
        "px4_101112131415161718191a1b1c1d1e1f/%fmu%out%vehicle_odometry/"
        "px4_msgs::msg::dds_::VehicleOdometry_/" + ODOM_HASH + "/::,7:,:,:,,"
    )
    tok = topic_token(ZID, GUID, "/fmu/in/vehicle_command", "VehicleCommand", Direction.IN)
    assert "/0/11/MS/%/%/" in tok
    info = parse_token(tok)  # rmw_zenoh's graph reads it (ros2 topic list)
    assert info is not None and info.kind == "MS" and info.topic == "/fmu/in/vehicle_command"
    assert info.dds_type == "px4_msgs::msg::dds_::VehicleCommand_"
    toks = liveliness_tokens(ZID, GUID, [topic("vehicle_odometry"), topic("vehicle_command")])
    assert toks[0] == node_token(ZID, GUID) and "/MS/" in toks[1] and "/MP/" in toks[2]


def test_zid_in_px4_form() -> None:
    # zenoh-pico prints id[0]..id[15]; Python prints the bytes reversed, leading zeros dropped
    # uhlc-rs src/id.rs (7a69d2b): the id of bytes 1a 2b 3c displays as "3c2b1a"
    assert zid_hex("3c2b1a") == "1a2b3c" + "00" * 13
    assert zid_hex("f00d") == "0df0" + "00" * 14
    assert zid_hex("1f" + "00" * 15) == "00" * 15 + "1f"
    with pytest.raises(RmwError):
        zid_hex("xyz")


def test_attachment_is_rmw_attachment_h() -> None:
    # rmw_attachment.h: packed {int64 sequence_number; int64 time; uint8 rmw_gid_size;
    # uint8 rmw_gid[16]} = 33 bytes; time = hrt_absolute_time() (us)
    raw = encode_attachment(1, 5_000_000, GUID)
    assert len(raw) == ATTACHMENT_BYTES == 33
    assert raw == (1).to_bytes(8, "little") + (5_000_000).to_bytes(8, "little") + b"\x10" + GUID
    a = parse_attachment(raw)
    assert (a.sequence_number, a.source_timestamp_ns, a.source_gid) == (1, 5_000_000, GUID)
    with pytest.raises(AttachmentError):
        encode_attachment(1, 0, b"short")
    with pytest.raises(AttachmentError):
        parse_attachment(raw[:-1])


def test_topics_of_dds_topics_yaml() -> None:
    outs = [t for t in TOPICS if t.direction is Direction.OUT]
    ins = [t for t in TOPICS if t.direction is Direction.IN]
    assert (len(outs), len(ins)) == (31, 40)  # dds_topics.yaml 07c95a5
    for name in USED_OUT:
        t = topic(name, Direction.OUT)
        assert t.topic == f"/fmu/out/{name}" and t.type_name in TYPE_HASHES
    for name in USED_IN:
        t = topic(name, Direction.IN)
        assert t.topic == f"/fmu/in/{name}" and t.type_name in TYPE_HASHES
    assert topic("vehicle_visual_odometry").type_name == "VehicleOdometry"
    assert dict(topic("vehicle_odometry").options)["cc"] == "drop"
    assert dict(topic("vehicle_command_ack").options)["rel"] == "reliable"
    assert topic("vehicle_status").options == ()
    assert type_hash("VehicleOdometry") == ODOM_HASH
