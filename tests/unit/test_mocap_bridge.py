"""``companion mocap``'s pure parts (routes, settings, the Forwarder, the source records), its
pre-connect check on loopback, its CLI exit codes, and sim.natnet's NatNet 4.0 encoders."""

from __future__ import annotations

import json
import math
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.cli import build_parser, main
from companion.frames import MocapFrame, enu_flu_pose_to_mocap
from companion.io.cdr import decode_pose_stamped
from companion.io.mocap import SOURCE_SCHEMA, mocap_source_key
from companion.mocap_bridge import (
    EXIT_CONFIG,
    EXIT_USAGE,
    BodyRoute,
    BridgeConfigError,
    BridgeSettings,
    Forwarder,
    MissingExtra,
    check_answers,
    import_motioncapture,
    parse_body,
    settings_from_args,
    source_records,
)
from sim.natnet import (
    NAT_FRAMEOFDATA,
    NAT_MODELDEF,
    NAT_SERVERINFO,
    NatNetServer,
    RigidBodyPose,
    frame_of_data,
    model_definitions,
    server_info,
)

pytestmark = pytest.mark.unit

KEY = "mocap/{ns}/pose"  # the CLI's defaults
TOPIC = "/vrpn_mocap/{body}/pose"


@dataclass
class FakeQuat:
    w: float
    x: float
    y: float
    z: float


@dataclass
class FakePose:
    """What ``motioncapture`` gives for a rigid body: ``position`` and ``rotation``."""

    position: Any
    rotation: FakeQuat


def pose(p: Any, q_wxyz: Any) -> FakePose:
    return FakePose(np.asarray(p, dtype=float), FakeQuat(*(float(v) for v in q_wxyz)))


IDENTITY = (1.0, 0.0, 0.0, 0.0)


def make(
    system: str = "vicon", bodies: tuple[str, ...] = ("quad",), key: str = KEY, **kw: Any
) -> BridgeSettings:
    return BridgeSettings(
        system=system, bodies=tuple(parse_body(b, key, TOPIC) for b in bodies), **kw
    )


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def same_rotation(a: Any, b: Any, tol: float = 1e-9) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return bool(min(np.max(np.abs(a - b)), np.max(np.abs(a + b))) <= tol)


# --- parse_body ---------------------------------------------------------------------------


def test_a_name_alone_is_its_own_namespace() -> None:
    assert parse_body("quad", KEY, TOPIC) == BodyRoute(
        "quad", "quad", "mocap/quad/pose", "/vrpn_mocap/quad/pose"
    )


def test_name_equals_namespace() -> None:
    r = parse_body("cf2=quad2", KEY, TOPIC)
    assert (r.name, r.namespace, r.key, r.topic) == (
        "cf2",
        "quad2",
        "mocap/quad2/pose",
        "/vrpn_mocap/cf2/pose",
    )


def test_whitespace_around_the_parts_is_dropped_and_an_empty_namespace_is_the_name() -> None:
    assert parse_body(" cf2 = quad2 ", KEY, TOPIC).namespace == "quad2"
    assert parse_body("cf2=", KEY, TOPIC).namespace == "cf2"


def test_templates_take_ns_and_body() -> None:
    r = parse_body("cf2=quad2", "lab/{ns}/bodies/{body}", "/{ns}/{body}/pose")
    assert r.key == "lab/quad2/bodies/cf2"
    assert r.topic == "/quad2/cf2/pose"


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("a/", ["'a/' is not a vehicle namespace"]),
        ("cf=q/", ["'q/' is not a vehicle namespace", "trailing slashes"]),
        ("*", ["'*' is not a vehicle namespace", "wildcards"]),
        ("cf=**", ["'**' is not a vehicle namespace", "wildcards"]),
        ("cf=a$*b", ["'a$*b' is not a vehicle namespace", "wildcards"]),
        ("cf=a b", ["is not a vehicle namespace", "whitespace"]),
        ("cf=q#", ["is not a vehicle namespace", "forbidden"]),
        ("", ["the rigid body's name is empty"]),
        ("=quad", ["the rigid body's name is empty"]),
        ("  =quad", ["the rigid body's name is empty"]),
    ],
)
def test_bad_bodies_are_refused_with_the_reason(text: str, words: list[str]) -> None:
    with pytest.raises(BridgeConfigError) as info:
        parse_body(text, KEY, TOPIC)
    msg = str(info.value)
    assert msg.startswith(f"--body {text!r}")
    for w in words:
        assert w in msg


@pytest.mark.parametrize(
    ("key", "topic"),
    [
        ("mocap/{foo}/pose", TOPIC),
        ("mocap/{0}/pose", TOPIC),
        ("mocap/{ns/pose", TOPIC),
        ("mocap/{ns:d}/pose", TOPIC),
        (KEY, "/vrpn/{name}/pose"),
    ],
)
def test_a_bad_template_is_refused(key: str, topic: str) -> None:
    with pytest.raises(BridgeConfigError, match=r"--key/--topic template.*\{ns\}, \{body\}"):
        parse_body("quad", key, topic)


@pytest.mark.parametrize("key", ["mocap/{ns.real}/pose", "mocap/{ns[x]}/pose"])
def test_an_attribute_or_index_template_is_a_config_error(key: str) -> None:
    with pytest.raises(BridgeConfigError):
        parse_body("quad", key, TOPIC)


def test_a_template_giving_a_bad_key_is_refused() -> None:
    with pytest.raises(BridgeConfigError, match=r"key 'mocap//quad' is not a Zenoh key"):
        parse_body("quad", "mocap//{ns}", TOPIC)
    with pytest.raises(BridgeConfigError, match="is not a Zenoh key"):
        parse_body("quad", "mocap/{ns}/pose/", TOPIC)


# --- BridgeSettings -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("system", "port", "frame"),
    [
        ("optitrack", 1510, MocapFrame.YUP),
        ("vicon", 801, MocapFrame.ENU),
        ("qualisys", 22222, MocapFrame.ENU),
        ("vrpn", 3883, MocapFrame.ENU),
        ("mock", 0, MocapFrame.ENU),
    ],
)
def test_each_system_has_its_usual_port_and_frame(
    system: str, port: int, frame: MocapFrame
) -> None:
    s = make(system)
    assert s.system_port == port
    assert s.system_frame is frame
    given_ = make(system, port=4000, frame=MocapFrame.NED)
    assert given_.system_port == 4000
    assert given_.system_frame is MocapFrame.NED


def test_client_config_per_system() -> None:
    assert make("optitrack", host="10.0.0.5", interface_ip="10.0.0.2").client_config() == {
        "hostname": "10.0.0.5",
        "interface_ip": "10.0.0.2",
        "port_command": "1510",
    }
    assert make("optitrack", port=1600).client_config()["port_command"] == "1600"
    assert make("qualisys", host="qtm").client_config() == {"hostname": "qtm", "port": "22222"}
    assert make("qualisys", host="qtm", port=22223).client_config() == {
        "hostname": "qtm",
        "port": "22223",
    }
    assert make("vicon", host="tracker").client_config() == {"hostname": "tracker"}
    assert make("vicon", host="tracker", port=802).client_config() == {"hostname": "tracker:802"}
    assert make("vrpn", host="vrpn").client_config() == {"hostname": "vrpn"}
    assert make("vrpn", host="vrpn", port=3884).client_config() == {"hostname": "vrpn:3884"}
    assert make("mock", mock_bodies="quad(0,0,1,1,0,0,0)", mock_rate_hz=50).client_config() == {
        "rigid_bodies": "quad(0,0,1,1,0,0,0)",
        "frequency": "50",
    }


def test_the_defaults_are_valid() -> None:
    s = make("optitrack", bodies=("cf1=quad1", "cf2=quad2"))
    assert [b.key for b in s.bodies] == ["mocap/quad1/pose", "mocap/quad2/pose"]
    assert s.format == "bridge" and s.frame_id == "world" and s.latency_s == 0.0


def test_an_unknown_system_is_refused() -> None:
    with pytest.raises(BridgeConfigError, match="--system 'nope' is not one of"):
        make("nope")


def test_no_body_is_refused() -> None:
    with pytest.raises(BridgeConfigError, match="no rigid body to forward"):
        make(bodies=())


def test_a_body_named_twice_is_refused() -> None:
    with pytest.raises(BridgeConfigError, match="a rigid body is named twice"):
        make(bodies=("cf=q1", "cf=q2"))


def test_two_bodies_on_one_key_are_refused() -> None:
    with pytest.raises(BridgeConfigError, match="two bodies would publish on the same key"):
        make(bodies=("a=quad", "b=quad"))
    # distinct with {body} in the key, and in rmw_zenoh format the topic is what counts
    make(bodies=("a=quad", "b=quad"), key="mocap/{ns}/{body}/pose")
    make(bodies=("a=quad", "b=quad"), format="rmw_zenoh")
    with pytest.raises(BridgeConfigError, match="same key"):
        BridgeSettings(
            system="vicon",
            bodies=tuple(parse_body(b, KEY, "/q/pose") for b in ("a=q1", "b=q2")),
            format="rmw_zenoh",
        )


def test_a_bad_format_is_refused() -> None:
    with pytest.raises(BridgeConfigError, match="--format 'ros' is not bridge or rmw_zenoh"):
        make(format="ros")


@pytest.mark.parametrize(
    ("kw", "name"),
    [
        ({"port": -1}, "--port -1"),
        ({"port": 65536}, "--port 65536"),
        ({"latency_s": -0.001}, "--latency-ms"),
        ({"latency_s": 1.5}, "--latency-ms"),
        ({"latency_s": math.nan}, "--latency-ms"),
        ({"stale_after_s": 0.0}, "--stale-after-s"),
        ({"stale_after_s": 61.0}, "--stale-after-s"),
        ({"stale_after_s": math.inf}, "--stale-after-s"),
        ({"status_period_s": 0.01}, "--status-period-s"),
        ({"status_period_s": 100.0}, "--status-period-s"),
        ({"connect_timeout_s": 0.05}, "--connect-timeout-s"),
        ({"connect_timeout_s": 601.0}, "--connect-timeout-s"),
        ({"connect_timeout_s": math.nan}, "--connect-timeout-s"),
    ],
)
def test_out_of_range_settings_are_refused(kw: dict[str, Any], name: str) -> None:
    with pytest.raises(BridgeConfigError, match="outside") as info:
        make(**kw)
    assert name in str(info.value)


def test_range_limits_are_inclusive() -> None:
    make(port=65535, latency_s=1.0, stale_after_s=0.01, connect_timeout_s=600.0)
    make(port=0, latency_s=0.0, stale_after_s=60.0, status_period_s=0.05, connect_timeout_s=0.1)


def test_the_mock_rate_is_checked_for_the_mock_only() -> None:
    with pytest.raises(BridgeConfigError, match="--mock-rate 0"):
        make("mock", mock_rate_hz=0)
    with pytest.raises(BridgeConfigError, match="--mock-rate 1001"):
        make("mock", mock_rate_hz=1001)
    make("vicon", mock_rate_hz=0)


def test_mock_bodies_for_a_real_system_are_refused() -> None:
    with pytest.raises(BridgeConfigError, match="--mock-bodies is for --system mock only"):
        make("vicon", mock_bodies="quad(0,0,1,1,0,0,0)")
    make("mock", mock_bodies="quad(0,0,1,1,0,0,0)")


@pytest.mark.parametrize(
    ("body", "topic", "words"),
    [
        ("cf-2", TOPIC, ["--topic for 'cf-2'", "token 'cf-2'"]),
        ("quad", "vrpn/{body}/pose", ["--topic for 'quad'", "fully qualified"]),
        ("quad", "/vrpn/{body}/", ["--topic for 'quad'"]),
        ("quad", "/vrpn__{body}", ["--topic for 'quad'", "'__'"]),
        ("2quad", TOPIC, ["token '2quad'"]),
    ],
)
def test_rmw_zenoh_refuses_a_bad_topic(body: str, topic: str, words: list[str]) -> None:
    route = parse_body(body, KEY, topic)
    with pytest.raises(BridgeConfigError) as info:
        BridgeSettings(system="vicon", bodies=(route,), format="rmw_zenoh")
    for w in words:
        assert w in str(info.value)
    BridgeSettings(system="vicon", bodies=(route,))  # format bridge ignores the topic


def test_rmw_zenoh_checks_the_domain_id() -> None:
    make(format="rmw_zenoh", domain_id=232)
    for bad in (-1, 233):
        with pytest.raises(BridgeConfigError, match=f"--domain-id {bad}"):
            make(format="rmw_zenoh", domain_id=bad)


def test_settings_from_the_cli_parser() -> None:
    argv = ["mocap", "--system", "optitrack", "--body", "cf2=quad2", "--body", "cf3"]
    argv += ["--latency-ms", "12", "--frame", "ned", "--port", "1511", "--host", "10.1.1.1"]
    s = settings_from_args(build_parser().parse_args(argv))
    assert s.system == "optitrack" and s.host == "10.1.1.1" and s.system_port == 1511
    assert s.system_frame is MocapFrame.NED
    assert math.isclose(s.latency_s, 0.012)
    assert [(b.name, b.namespace, b.key) for b in s.bodies] == [
        ("cf2", "quad2", "mocap/quad2/pose"),
        ("cf3", "cf3", "mocap/cf3/pose"),
    ]
    d = settings_from_args(build_parser().parse_args(["mocap", "--system", "vicon", "--body", "q"]))
    assert d.system_port == 801 and d.system_frame is MocapFrame.ENU and d.format == "bridge"
    assert d.stale_after_s == 0.5 and d.connect_timeout_s == 10.0
    with pytest.raises(BridgeConfigError, match="no rigid body"):
        settings_from_args(build_parser().parse_args(["mocap", "--system", "vicon"]))


# --- the Forwarder ------------------------------------------------------------------------

coords = st.floats(-50.0, 50.0)
quats = (
    st.tuples(*[st.floats(-1.0, 1.0)] * 4)
    .map(np.array)
    .filter(lambda q: float(np.linalg.norm(q)) > 0.1)
    .map(lambda q: q / np.linalg.norm(q))
)


def check_forwarded(frame: MocapFrame, p_enu: Any, q_enu: Any, stamp: float) -> None:
    s = make("optitrack", bodies=("cf=quad",), frame=frame)
    p_m, q_m = enu_flu_pose_to_mocap(frame, np.asarray(p_enu, float), np.asarray(q_enu, float))
    out = Forwarder(s).forward({"cf": pose(p_m, q_m)}, stamp, 1.0)
    assert len(out) == 1
    route, payload = out[0]
    assert route == s.bodies[0] and route.key == "mocap/quad/pose"
    msg = decode_pose_stamped(payload)
    assert msg.frame_id == "world"
    assert np.max(np.abs(np.asarray(msg.position_m) - p_enu)) <= 1e-9
    x, y, z, w = msg.orientation_xyzw
    assert same_rotation((w, x, y, z), q_enu)
    assert math.isclose(math.hypot(w, x, y, z), 1.0, abs_tol=1e-12)


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from([MocapFrame.YUP, MocapFrame.NED, MocapFrame.ENU]),
    st.tuples(coords, coords, coords),
    quats,
)
def test_a_body_is_forwarded_in_enu_flu(
    frame: MocapFrame, p: tuple[float, float, float], q: np.ndarray
) -> None:
    check_forwarded(frame, np.array(p), q, 1_700_000_000.5)


@pytest.mark.parametrize("frame", [MocapFrame.YUP, MocapFrame.NED])
@pytest.mark.parametrize(
    ("p", "q"),
    [
        ((0.0, 0.0, 0.0), IDENTITY),
        ((1.0, 2.0, 3.0), IDENTITY),
        ((-1.5, 0.25, 1.2), (math.cos(0.4), 0.0, 0.0, math.sin(0.4))),  # yaw 0.8 rad
        ((3.0, -4.0, 0.5), (math.cos(0.2), math.sin(0.2), 0.0, 0.0)),  # roll 0.4 rad
        ((0.1, 0.2, 0.3), (0.5, 0.5, -0.5, 0.5)),
    ],
)
def test_fixed_poses_are_forwarded_in_enu_flu(
    frame: MocapFrame, p: tuple[float, ...], q: tuple[float, ...]
) -> None:
    check_forwarded(frame, np.array(p), np.array(q), 12.0)


def test_yup_axes_by_hand() -> None:
    # Motive y-up: ENU = (x, -z, y); a body 1 m up is at y = 1, 2 m north at z = -2
    s = make("optitrack")
    ((_, payload),) = Forwarder(s).forward({"quad": pose((3.0, 1.0, -2.0), IDENTITY)}, 0.0, 0.0)
    assert decode_pose_stamped(payload).position_m == pytest.approx((3.0, 2.0, 1.0), abs=1e-12)


def test_the_stamp_is_the_given_realtime() -> None:
    f = Forwarder(make())
    for t, sec, nsec in [(12.000000001, 12, 1), (0.25, 0, 250_000_000), (0.0, 0, 0)]:
        ((_, payload),) = f.forward({"quad": pose((0, 0, 1), IDENTITY)}, t, 0.0)
        msg = decode_pose_stamped(payload)
        assert (msg.stamp_sec, msg.stamp_nanosec) == (sec, nsec)
    # an epoch time: stamp_from_seconds multiplies by 1e9 in float64, whose spacing near
    # 1.7e18 ns is 256 ns, so the nanoseconds are exact to that (time.time() itself
    # resolves 238 ns there)
    for t in (1_700_000_000.25, 1_780_000_123.456789):
        ((_, payload),) = f.forward({"quad": pose((0, 0, 1), IDENTITY)}, t, 0.0)
        msg = decode_pose_stamped(payload)
        assert msg.stamp_sec == int(t)
        assert abs(msg.stamp_nanosec - (t - int(t)) * 1e9) <= 256


def test_a_near_unit_quaternion_is_normalised() -> None:
    f = Forwarder(make())
    ((_, payload),) = f.forward({"quad": pose((0, 0, 1), (1.005, 0.0, 0.0, 0.0))}, 0.0, 0.0)
    assert decode_pose_stamped(payload).orientation_xyzw == pytest.approx((0, 0, 0, 1), abs=1e-12)


def test_a_missing_body_is_not_published_and_is_counted() -> None:
    f = Forwarder(make(bodies=("a", "b")))
    out = f.forward({"a": pose((0, 0, 1), IDENTITY)}, 5.0, 1.0)
    assert [r.name for r, _ in out] == ["a"]
    assert f.counts["b"].missing == 1 and not f.counts["b"].tracked
    assert f.counts["b"].published == 0 and f.counts["b"].last_seen_mono_s == -math.inf
    assert f.counts["a"].tracked and f.counts["a"].published == 1 and f.counts["a"].missing == 0
    assert f.forward({}, 5.01, 1.01) == []
    assert f.counts["a"].missing == 1 and f.counts["b"].missing == 2
    assert not f.counts["a"].tracked and f.counts["a"].last_seen_mono_s == 1.0


@pytest.mark.parametrize(
    ("p", "q", "why"),
    [
        ((math.nan, 0.0, 1.0), IDENTITY, "non_finite"),
        ((0.0, math.inf, 1.0), IDENTITY, "non_finite"),
        ((0.0, 0.0, -math.inf), IDENTITY, "non_finite"),
        ((0.0, 0.0, 1.0), (math.nan, 0.0, 0.0, 0.0), "non_finite"),
        ((0.0, 0.0, 1.0), (1.0, 0.0, math.inf, 0.0), "non_finite"),
        ((0.0, 0.0, 1.0), (2.0, 0.0, 0.0, 0.0), "bad_quaternion"),
        ((0.0, 0.0, 1.0), (1.0, 1.0, 1.0, 1.0), "bad_quaternion"),
        ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0), "bad_quaternion"),
        ((0.0, 0.0, 1.0), (0.98, 0.0, 0.0, 0.0), "bad_quaternion"),
        ((1e4, 0.0, 1.0), IDENTITY, "out_of_range"),
        ((0.0, -1e4, 1.0), IDENTITY, "out_of_range"),
        ((0.0, 0.0, 1000.001), IDENTITY, "out_of_range"),
    ],
)
def test_insane_poses_are_rejected_and_counted(
    p: tuple[float, ...], q: tuple[float, ...], why: str
) -> None:
    for frame in (MocapFrame.ENU, MocapFrame.YUP, MocapFrame.NED):
        f = Forwarder(make(frame=frame))
        f.forward({"quad": pose((0, 0, 1), IDENTITY)}, 0.0, 3.0)
        assert f.forward({"quad": pose(p, q)}, 0.01, 3.01) == []
        c = f.counts["quad"]
        assert c.rejected == {why: 1}
        assert not c.tracked and c.published == 1 and c.missing == 0
        assert c.last_seen_mono_s == 3.0
        f.forward({"quad": pose(p, q)}, 0.02, 3.02)
        assert c.rejected == {why: 2}


def test_a_position_of_1000_m_is_still_forwarded() -> None:
    f = Forwarder(make())
    assert len(f.forward({"quad": pose((1000.0, -1000.0, 0.0), IDENTITY)}, 0.0, 0.0)) == 1
    assert f.counts["quad"].rejected == {}


def test_a_lost_body_that_returns_is_published_again() -> None:
    f = Forwarder(make())
    body = {"quad": pose((1, 2, 3), IDENTITY)}
    assert len(f.forward(body, 10.0, 1.0)) == 1
    assert f.forward({}, 10.01, 1.01) == []
    assert f.forward({}, 10.02, 1.02) == []
    assert not f.counts["quad"].tracked
    out = f.forward(body, 10.03, 1.03)
    assert len(out) == 1
    msg = decode_pose_stamped(out[0][1])
    assert msg.position_m == pytest.approx((1, 2, 3)) and msg.stamp_nanosec == 30_000_000
    c = f.counts["quad"]
    assert c.tracked and c.published == 2 and c.missing == 2 and c.last_seen_mono_s == 1.03


def test_a_rejected_body_that_turns_sane_is_published_again() -> None:
    f = Forwarder(make())
    assert f.forward({"quad": pose((math.nan, 0, 0), IDENTITY)}, 0.0, 0.0) == []
    assert len(f.forward({"quad": pose((0, 0, 1), IDENTITY)}, 0.01, 0.01)) == 1
    assert f.counts["quad"].tracked


def test_bodies_not_listed_are_ignored() -> None:
    f = Forwarder(make(bodies=("cf1=quad1",)))
    frame = {
        "cf1": pose((0, 0, 1), IDENTITY),
        "wand": pose((1, 1, 1), IDENTITY),
        "quad1": pose((2, 2, 2), IDENTITY),  # the namespace is not the body's name
        "bad": pose((math.nan, 0, 0), IDENTITY),
    }
    out = f.forward(frame, 0.0, 0.0)
    assert [r.name for r, _ in out] == ["cf1"]
    assert decode_pose_stamped(out[0][1]).position_m == pytest.approx((0, 0, 1))
    assert set(f.counts) == {"cf1"} and f.counts["cf1"].rejected == {}
    assert f.forward({"wand": pose((1, 1, 1), IDENTITY)}, 0.01, 0.01) == []
    assert f.counts["cf1"].missing == 1


def test_several_bodies_go_out_in_the_settings_order_on_their_keys() -> None:
    f = Forwarder(make(bodies=("b=q2", "a=q1")))
    out = f.forward({"a": pose((1, 0, 0), IDENTITY), "b": pose((2, 0, 0), IDENTITY)}, 0.0, 0.0)
    assert [(r.name, r.key) for r, _ in out] == [("b", "mocap/q2/pose"), ("a", "mocap/q1/pose")]
    assert [decode_pose_stamped(p).position_m[0] for _, p in out] == [2.0, 1.0]


# --- source_records -----------------------------------------------------------------------


def records(s: BridgeSettings, f: Forwarder, now: float) -> dict[str, dict[str, Any]]:
    return source_records(
        s,
        f.counts,
        state="streaming",
        frames=7,
        fps=99.996,
        last_frame_age_s=0.004,
        bridge_latency_p50_ms=0.12,
        now_mono_s=now,
    )


def test_one_record_per_namespace() -> None:
    s = make(
        "qualisys",
        bodies=("a=q1", "b=q1", "c=q2"),
        key="mocap/{ns}/{body}/pose",
        host="qtm",
        latency_s=0.004,
    )
    f = Forwarder(s)
    f.forward({"a": pose((0, 0, 1), IDENTITY), "b": pose((0, 0, 1), IDENTITY)}, 0.0, 10.0)
    f.forward({"a": pose((0, 0, 1), IDENTITY), "c": pose((0, 0, 1), (2, 0, 0, 0))}, 0.0, 11.0)
    recs = records(s, f, 12.5)
    assert set(recs) == {"q1", "q2"}
    json.dumps(recs, allow_nan=False)  # JSON as published
    q1 = recs["q1"]
    assert q1["schema"] == SOURCE_SCHEMA == "companion.mocap_source/1"
    assert q1["system"] == "qualisys" and q1["host"] == "qtm" and q1["state"] == "streaming"
    assert q1["frames"] == 7 and q1["fps"] == 100.0 and q1["last_frame_age_s"] == 0.004
    assert q1["latency_ms_told"] == pytest.approx(4.0) and q1["bridge_latency_p50_ms"] == 0.12
    assert set(q1["bodies"]) == {"a", "b"} and set(recs["q2"]["bodies"]) == {"c"}
    a, b, c = q1["bodies"]["a"], q1["bodies"]["b"], recs["q2"]["bodies"]["c"]
    assert a == {
        "key": "mocap/q1/a/pose",
        "tracked": True,
        "lost_s": None,
        "published": 2,
        "missing": 0,
        "rejected": {},
    }
    assert b["tracked"] is False and b["lost_s"] == 2.5 and b["missing"] == 1
    assert b["published"] == 1 and b["key"] == "mocap/q1/b/pose"
    assert c["tracked"] is False and c["lost_s"] is None  # never seen
    assert c["missing"] == 1 and c["rejected"] == {"bad_quaternion": 1}


def test_the_source_key_of_a_namespace() -> None:
    assert mocap_source_key("quad1") == "mocap/quad1/source"


def test_lost_s_grows_from_last_seen() -> None:
    s = make()
    f = Forwarder(s)
    f.forward({"quad": pose((0, 0, 1), IDENTITY)}, 0.0, 100.0)
    assert records(s, f, 100.2)["quad"]["bodies"]["quad"]["lost_s"] is None
    f.forward({}, 0.0, 100.3)
    assert records(s, f, 100.3)["quad"]["bodies"]["quad"]["lost_s"] == 0.3
    assert records(s, f, 101.25)["quad"]["bodies"]["quad"]["lost_s"] == 1.25


def test_records_are_a_copy_and_name_the_topic_in_rmw_zenoh() -> None:
    s = make(bodies=("cf=quad",), format="rmw_zenoh")
    f = Forwarder(s)
    f.forward({"cf": pose((0, 0, 1), (3, 0, 0, 0))}, 0.0, 0.0)
    rec = records(s, f, 1.0)["quad"]["bodies"]["cf"]
    assert rec["key"] == "/vrpn_mocap/cf/pose"
    rec["rejected"]["bad_quaternion"] = 99
    assert f.counts["cf"].rejected == {"bad_quaternion": 1}


# --- import_motioncapture -----------------------------------------------------------------


def test_a_missing_motioncapture_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "motioncapture", None)
    with pytest.raises(MissingExtra, match=r"companion\[mocap\]"):
        import_motioncapture()


# --- check_answers ------------------------------------------------------------------------

HINTS = {"vicon": "DataStream", "qualisys": "QTM", "vrpn": "VRPN"}


@pytest.mark.parametrize("system", sorted(HINTS))
def test_a_tcp_system_that_does_not_answer(system: str) -> None:
    port = free_port()
    s = make(system, port=port, connect_timeout_s=2.0)
    t0 = time.monotonic()
    with pytest.raises(OSError) as info:
        check_answers(s)
    assert time.monotonic() - t0 < 2.0 + 1.0
    msg = str(info.value)
    assert f"{system} at 127.0.0.1:{port} does not answer" in msg
    assert HINTS[system] in msg


def test_a_tcp_system_that_listens_answers() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        check_answers(make("vicon", port=srv.getsockname()[1], connect_timeout_s=2.0))


def test_the_mock_needs_no_check() -> None:
    check_answers(make("mock"))


def test_optitrack_without_a_server_on_the_port() -> None:
    port = free_port(socket.SOCK_DGRAM)
    s = make("optitrack", port=port, connect_timeout_s=0.3)
    t0 = time.monotonic()
    with pytest.raises(OSError, match="Motive") as info:
        check_answers(s)
    assert time.monotonic() - t0 < 0.3 + 1.0
    assert f"no NatNet server answered at 127.0.0.1:{port}" in str(info.value)


def test_optitrack_with_a_silent_socket_times_out() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        s = make("optitrack", port=silent.getsockname()[1], connect_timeout_s=0.3)
        t0 = time.monotonic()
        with pytest.raises(OSError, match=r"within 0\.3 s.*Motive"):
            check_answers(s)
        elapsed = time.monotonic() - t0
    assert 0.25 <= elapsed < 0.3 + 1.0


def test_optitrack_answered_by_something_else() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
        other.bind(("127.0.0.1", 0))
        other.settimeout(2.0)

        def answer() -> None:
            try:
                _, addr = other.recvfrom(64)
                other.sendto(struct.pack("<HH", 100, 0), addr)  # NAT_UNRECOGNIZED_REQUEST
            except OSError:
                pass

        t = threading.Thread(target=answer, daemon=True)
        t.start()
        s = make("optitrack", port=other.getsockname()[1], connect_timeout_s=2.0)
        with pytest.raises(OSError, match="answered, but not as a NatNet server"):
            check_answers(s)
        t.join(timeout=2.0)


def test_optitrack_against_the_sim_natnet_server() -> None:
    server = NatNetServer([(1, "quad")], host="127.0.0.1", command_port=0).start()
    try:
        assert server.command_port != 0
        check_answers(make("optitrack", port=server.command_port, connect_timeout_s=2.0))
        assert server.clients == ["127.0.0.1"]
    finally:
        server.stop()


# --- the CLI ------------------------------------------------------------------------------


def test_an_unknown_system_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["mocap", "--system", "nope", "--body", "quad", "--duration", "0.1"])
    assert info.value.code == EXIT_USAGE == 64
    assert "--system" in capsys.readouterr().err


def test_a_namespace_with_a_prefix_is_a_vehicle_of_the_lab() -> None:
    r = parse_body("cf3=lab/quad3", KEY, TOPIC)
    assert (r.namespace, r.key) == ("lab/quad3", "mocap/lab/quad3/pose")


def test_a_bad_body_is_a_configuration_error(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["mocap", "--system", "mock", "--body", "a/", "--duration", "0.1"])
    assert code == EXIT_CONFIG == 78
    err = capsys.readouterr().err
    assert "companion mocap: configuration error" in err
    assert "'a/' is not a vehicle namespace" in err


# --- sim.natnet's encoders ----------------------------------------------------------------


def header(packet: bytes) -> tuple[int, int]:
    message_id, n = struct.unpack_from("<HH", packet, 0)
    return message_id, n


def test_server_info_packet() -> None:
    pkt = server_info(54321)
    message_id, n = header(pkt)
    assert message_id == NAT_SERVERINFO == 1 and n == len(pkt) - 4
    assert n == 256 + 4 + 4 + 8 + 2 + 1 + 4
    name = pkt[4:260].split(b"\0", 1)[0]
    assert name.startswith(b"companion sim")
    assert tuple(pkt[264:268]) == (4, 0, 0, 0)  # NatNet version
    clock_hz, data_port, multicast = struct.unpack_from("<QHB", pkt, 268)
    assert (clock_hz, data_port, multicast) == (10_000_000, 54321, 1)
    assert tuple(pkt[279:283]) == (239, 255, 42, 99)


def test_model_definitions_packet() -> None:
    pkt = model_definitions([(1, "quad"), (7, "cf2")])
    message_id, n = header(pkt)
    assert message_id == NAT_MODELDEF == 5 and n == len(pkt) - 4
    payload = pkt[4:]
    (count,) = struct.unpack_from("<i", payload, 0)
    assert count == 2
    off = 4
    for body_id, name in [(1, b"quad"), (7, b"cf2")]:
        (kind,) = struct.unpack_from("<i", payload, off)
        assert kind == 1  # rigid body
        off += 4
        end = payload.index(b"\0", off)
        assert payload[off:end] == name
        off = end + 1
        assert struct.unpack_from("<ii3fi", payload, off) == (body_id, -1, 0.0, 0.0, 0.0, 0)
        off += 24
    assert off == len(payload)


@pytest.mark.parametrize("name", ["", "a\0b", "x" * 256])
def test_model_definitions_refuse_a_bad_name(name: str) -> None:
    with pytest.raises(ValueError, match="rigid body name"):
        model_definitions([(1, name)])
    with pytest.raises(ValueError, match="rigid body name"):
        NatNetServer([(1, "quad"), (2, name)], command_port=0)


def test_frame_of_data_layout() -> None:
    bodies = [
        RigidBodyPose(3, (0.5, -1.25, 2.0), (0.125, 0.25, -0.375, 0.75), tracked=True),
        RigidBodyPose(9, (-4.0, 0.0625, 8.5), (1.0, 0.0, 0.0, -0.5), tracked=False),
    ]
    pkt = frame_of_data(
        42,
        bodies,
        timestamp_s=1.5,
        mid_exposure_ticks=111,
        received_ticks=222,
        transmit_ticks=333,
    )
    message_id, n = header(pkt)
    assert message_id == NAT_FRAMEOFDATA == 7 and n == len(pkt) - 4
    payload = pkt[4:]
    frame_number, marker_sets, legacy_markers, n_bodies = struct.unpack_from("<iiii", payload, 0)
    assert (frame_number, marker_sets, legacy_markers, n_bodies) == (42, 0, 0, 2)
    off = 16
    for b in bodies:
        (body_id,) = struct.unpack_from("<i", payload, off)
        position = struct.unpack_from("<3f", payload, off + 4)
        qx, qy, qz, qw = struct.unpack_from("<4f", payload, off + 16)
        (error,) = struct.unpack_from("<f", payload, off + 32)
        (params,) = struct.unpack_from("<h", payload, off + 36)
        off += 38
        assert body_id == b.body_id
        assert position == b.p_m  # exact in float32
        assert (qw, qx, qy, qz) == b.q_wxyz
        assert error == 0.0
        assert params & 1 == (1 if b.tracked else 0)
    # skeletons, labeled markers, force plates, devices; then the frame suffix
    assert struct.unpack_from("<iiii", payload, off) == (0, 0, 0, 0)
    off += 16
    assert struct.unpack_from("<IIdQQQh", payload, off) == (0, 0, 1.5, 111, 222, 333, 0)
    off += 4 + 4 + 8 + 3 * 8 + 2
    assert struct.unpack_from("<i", payload, off) == (0,)  # end of data
    assert off + 4 == len(payload)


def test_frame_of_data_without_bodies() -> None:
    pkt = frame_of_data(
        1, [], timestamp_s=0.0, mid_exposure_ticks=0, received_ticks=0, transmit_ticks=0
    )
    assert header(pkt) == (7, len(pkt) - 4)
    assert struct.unpack_from("<iiii", pkt, 4) == (1, 0, 0, 0)


def test_a_frame_too_large_for_one_packet_is_refused() -> None:
    body = RigidBodyPose(1, (0.0, 0.0, 0.0), IDENTITY)
    with pytest.raises(ValueError, match="does not fit one packet"):
        frame_of_data(
            1, [body] * 2000, timestamp_s=0.0, mid_exposure_ticks=0, received_ticks=0,
            transmit_ticks=0,
        )  # fmt: skip
