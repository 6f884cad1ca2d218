"""The service's PX4 link through PX4's Zenoh bridge (companion.io.px4link.zenoh_link), over
real Zenoh sessions on loopback, against a stand-in for PX4's zenoh module written here
from PX4's source (keys with the release/1.18 type hashes, ``vehicle_command`` answered by
``vehicle_command_ack``, Offboard refused without a fresh ``offboard_control_mode``).

Every payload the link publishes is decoded here by rosbags' CDR deserializer from
``companion.io.px4_msgs.MSG_DEFINITIONS`` (not by the project's codec), and checked field by
field against what was sent. Then the real service flies each command path through the
simulated PX4's bridge. The safety behaviours on this link (the setpoint watchdog, PX4's
failsafe after a link loss, a frozen PX4 IMU, a restart, SIGKILL, kill) are the fault rows
that involve the link, run on both links (``tests/faults``, ``fault_tools.LINKS``).
"""

from __future__ import annotations

import asyncio
import importlib.util
import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from companion.io.px4 import Setpoint, SetpointKind
from companion.io.px4_msgs import MSG_DEFINITIONS, layout, ros_type
from companion.io.px4_zenoh import data_key
from companion.io.px4link import zenoh_map as zm
from companion.io.px4link.mavsdk_ingest import IngestLimits
from companion.io.px4link.protocol import CommandFailed, FlightMode, LandedState
from companion.io.px4link.zenoh_link import ZenohLink
from companion.io.zenoh_session import free_tcp_port, open_session, peer_config, tcp_endpoint
from companion.records import Telemetry
from companion.service.config import load_service_config
from companion.types import MocapSample
from sim.harness import ROOT, Flight, FlightStack, fly_up, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

SAFETY = load_service_config().safety


def _typestore() -> Any:
    ts = get_typestore(Stores.EMPTY)
    for name, text in MSG_DEFINITIONS.items():
        ts.register(get_types_from_msg(text, ros_type(name)))
    return ts


TS = _typestore()


def rosbags_decode(type_name: str, payload: bytes) -> Any:
    return TS.deserialize_cdr(payload, ros_type(type_name))


class FakePx4:
    """PX4's zenoh module as far as the link needs it (module docstring). Its boot clock
    starts when it is made; ``received[topic]`` holds every payload that came in."""

    def __init__(self, session: zenoh.Session, *, domain_id: int = 0, namespace: str = "") -> None:
        self.session = session
        self.domain_id, self.namespace = domain_id, namespace
        self.t0 = time.monotonic()
        self.lock = threading.Lock()
        self.received: dict[str, list[bytes]] = {}
        self.arrival: dict[str, list[float]] = {}
        self.arming_state = 1
        self.nav_state = 2  # POSCTL
        self.landed = True
        self.failsafe = False
        self.deny: set[int] = set()  # command ids answered DENIED
        self.silent: set[int] = set()  # command ids never answered
        self.publish_status = True
        self.last_ocm_s = -math.inf
        self._pubs = {t: session.declare_publisher(self.key(t, ty)) for t, ty in zm.SUBSCRIBED}
        self._subs = [
            session.declare_subscriber(self.key(t, ty), self._on(t)) for t, ty in zm.PUBLISHED
        ]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def key(self, topic: str, type_name: str) -> str:
        return data_key(topic, type_name, domain_id=self.domain_id, namespace=self.namespace)

    def boot_us(self, t: float | None = None) -> int:
        return round(((time.monotonic() if t is None else t) - self.t0) * 1e6)

    def put(self, topic: tuple[str, str], fields: dict[str, object]) -> None:
        self._pubs[topic[0]].put(layout(topic[1]).encode(fields))

    def _on(self, topic: str) -> Any:
        def cb(sample: zenoh.Sample) -> None:
            payload = sample.payload.to_bytes()
            with self.lock:
                self.received.setdefault(topic, []).append(payload)
                self.arrival.setdefault(topic, []).append(time.monotonic())
            if topic == zm.OFFBOARD_CONTROL_MODE[0]:
                self.last_ocm_s = time.monotonic()
            elif topic == zm.VEHICLE_COMMAND[0]:
                self._command(layout("VehicleCommand").decode(payload))

        return cb

    def _command(self, c: dict[str, Any]) -> None:
        cmd = int(c["command"])
        if cmd in self.silent or cmd == zm.VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN:
            return
        result = 2 if cmd in self.deny else 0
        if result == 0:
            if cmd == zm.VEHICLE_CMD_COMPONENT_ARM_DISARM:
                self.arming_state = 2 if c["param1"] == 1.0 else 1
            elif cmd == zm.VEHICLE_CMD_DO_SET_MODE:
                if int(c["param2"]) == zm.PX4_CUSTOM_MAIN_MODE_OFFBOARD:
                    # commander: Offboard needs a fresh offboard_control_mode (offboardCheck.cpp)
                    if time.monotonic() - self.last_ocm_s > 1.0:
                        result = 2
                    else:
                        self.nav_state = 14
                elif int(c["param2"]) == zm.PX4_CUSTOM_MAIN_MODE_AUTO:
                    self.nav_state = 4
            elif cmd == zm.VEHICLE_CMD_NAV_LAND:
                self.nav_state = 18
        self.put(
            zm.VEHICLE_COMMAND_ACK,
            {
                "timestamp": self.boot_us(),
                "command": cmd,
                "result": result,
                "target_system": c["source_system"],
                "target_component": c["source_component"],
            },
        )

    def _run(self) -> None:
        n = 0
        while not self._stop.wait(0.005):  # IMU at ~200 Hz, the rest at 20 Hz
            now = self.boot_us()
            self.put(
                zm.SENSOR_COMBINED,
                {
                    "timestamp": now,
                    "gyro_rad": (0.01, -0.02, 0.03 + 1e-6 * n),
                    "accelerometer_m_s2": (0.1, 0.2, -9.8),
                },
            )
            n += 1
            if n % 10:
                continue
            if self.publish_status:
                self.put(
                    zm.VEHICLE_STATUS,
                    {
                        "timestamp": now,
                        "arming_state": self.arming_state,
                        "nav_state": self.nav_state,
                        "failsafe": self.failsafe,
                        "system_id": 1,
                        "component_id": 1,
                    },
                )
            self.put(zm.VEHICLE_LAND_DETECTED, {"timestamp": now, "landed": self.landed})
            self.put(
                zm.VEHICLE_ATTITUDE,
                {"timestamp": now, "timestamp_sample": now, "q": (1.0, 0, 0, 0)},
            )
            self.put(zm.FAILSAFE_FLAGS, {"timestamp": now})
            self.put(
                zm.VEHICLE_LOCAL_POSITION,
                {"timestamp": now, "xy_global": True, "z_global": True, "ref_lat": 47.4,
                 "ref_lon": 8.5, "ref_alt": 488.0},
            )  # fmt: skip

    def payloads(self, topic: tuple[str, str]) -> list[bytes]:
        with self.lock:
            return list(self.received.get(topic[0], []))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for s in self._subs:
            s.undeclare()
        for p in self._pubs.values():
            p.undeclare()


@pytest.fixture
def px4() -> Iterator[tuple[FakePx4, str]]:
    port = free_tcp_port()
    with open_session(peer_config(listen=[tcp_endpoint(port)])) as s:
        fake = FakePx4(s)
        try:
            yield fake, tcp_endpoint(port)
        finally:
            fake.close()


def _link(endpoint: str, **kw: Any) -> ZenohLink:
    return ZenohLink(
        own_session=peer_config(connect=[endpoint]),
        command_timeout_s=kw.pop("command_timeout_s", 1.5),
        limits=IngestLimits(frozen_check=False),
        **kw,
    )


async def _until(cond: Any, timeout_s: float = 5.0) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


Q_ID = np.array([1.0, 0.0, 0.0, 0.0])
Z3 = np.zeros(3)


def test_link_state_commands_and_each_paths_payloads(px4: tuple[FakePx4, str]) -> None:
    fake, endpoint = px4
    marks: dict[str, float] = {}

    async def run() -> None:
        link = _link(endpoint)
        imu: list[Any] = []
        changes: list[tuple[str, object]] = []
        link.on_imu = imu.append
        link.on_change = lambda n, v: changes.append((n, v))
        try:
            assert await link.connect(5.0)
            await _until(lambda: link.armed is not None and link.landed_state is not None)
            assert link.connected and link.armed is False
            assert link.flight_mode is FlightMode.POSCTL
            assert link.landed_state is LandedState.ON_GROUND
            await _until(lambda: len(imu) > 20)
            # IMU in body FLU, stamped on our clock, in order, never in the future
            ts = [s.t_s for s in imu]
            assert ts == sorted(ts) and ts[-1] <= time.monotonic()
            np.testing.assert_allclose(imu[0].omega_flu_rad_s[:2], (0.01, 0.02), atol=1e-6)
            # PX4's boot clock as the link maps it: within a few ms of the fake's
            assert abs(link.px4_time_us(time.monotonic()) - fake.boot_us()) < 20_000
            await _until(lambda: link.ekf_origin is not None)
            assert link.ekf_origin == pytest.approx((47.4, 8.5, 488.0))

            # Offboard is refused before a setpoint went (as MAVSDK's NO_SETPOINT_SET)
            with pytest.raises(CommandFailed, match="no setpoint"):
                await link.offboard_start()
            await link.arm()
            await _until(lambda: link.armed is True)
            sp_rates = Setpoint(SetpointKind.RATES, 0.45, np.array([0.1, -0.2, 0.3]), Q_ID, Z3)
            for _ in range(5):
                assert link.send(sp_rates)
                await asyncio.sleep(0.01)
            await link.offboard_start()
            await _until(lambda: link.flight_mode is FlightMode.OFFBOARD)
            sp_act = Setpoint(SetpointKind.ACTUATORS, 0.5, Z3, Q_ID, np.array([0.1, 0.2, -0.3]))
            assert link.send(sp_act)
            motors = np.array([0.4, 0.5, 0.6, 0.7])
            sp_mot = Setpoint(SetpointKind.MOTORS, 0.55, Z3, Q_ID, Z3, motors)
            assert link.send(sp_mot)
            q_att = np.array([math.cos(0.1), math.sin(0.1), 0.0, 0.0])
            assert link.send(Setpoint(SetpointKind.ATTITUDE, 0.5, Z3, q_att, Z3))
            q = np.array([math.cos(0.3), 0.0, 0.0, math.sin(0.3)])
            t_pose = marks["t_pose"] = time.monotonic() - 0.01
            assert link.send_mocap(MocapSample(t_pose, np.array([1.0, 2.0, 3.0]), q))
            assert link.send_ekf_origin(47.0, 8.0, 400.0)
            await link.hold()
            await _until(lambda: link.flight_mode is FlightMode.HOLD)
            await link.land()
            await _until(lambda: link.flight_mode is FlightMode.LAND)
            await asyncio.sleep(0.2)
            assert link.counts.setpoints_sent == 8 and link.counts.setpoint_errors == 0
            assert link.counts.mocap_sent == 1
        finally:
            link.close()
        return None

    asyncio.run(run())

    # what went out, decoded by rosbags from MSG_DEFINITIONS (not our codec)
    ocm = [
        rosbags_decode("OffboardControlMode", p) for p in fake.payloads(zm.OFFBOARD_CONTROL_MODE)
    ]
    flags = [(m.body_rate, m.thrust_and_torque, m.direct_actuator, m.attitude) for m in ocm]
    assert flags[:5] == [(True, False, False, False)] * 5
    assert flags[5:] == [
        (False, True, False, False),
        (False, False, True, False),
        (False, False, False, True),
    ]
    assert not any(m.position or m.velocity or m.acceleration for m in ocm)
    [att] = [
        rosbags_decode("VehicleAttitudeSetpoint", p)
        for p in fake.payloads(zm.VEHICLE_ATTITUDE_SETPOINT)
    ]
    np.testing.assert_allclose(att.q_d, (math.cos(0.1), math.sin(0.1), 0.0, 0.0), rtol=1e-6)
    np.testing.assert_allclose(att.thrust_body, (0.0, 0.0, -0.5), rtol=1e-6)
    rates = [
        rosbags_decode("VehicleRatesSetpoint", p) for p in fake.payloads(zm.VEHICLE_RATES_SETPOINT)
    ]
    assert len(rates) == 5
    r = rates[0]
    assert (r.roll, r.pitch, r.yaw) == pytest.approx((0.1, -0.2, 0.3))
    np.testing.assert_allclose(r.thrust_body, (0.0, 0.0, -0.45), rtol=1e-6)
    [tq] = [
        rosbags_decode("VehicleTorqueSetpoint", p)
        for p in fake.payloads(zm.VEHICLE_TORQUE_SETPOINT)
    ]
    np.testing.assert_allclose(tq.xyz, (0.1, 0.2, -0.3), rtol=1e-6)
    [th] = [
        rosbags_decode("VehicleThrustSetpoint", p)
        for p in fake.payloads(zm.VEHICLE_THRUST_SETPOINT)
    ]
    np.testing.assert_allclose(th.xyz, (0.0, 0.0, -0.5), rtol=1e-6)
    [am] = [rosbags_decode("ActuatorMotors", p) for p in fake.payloads(zm.ACTUATOR_MOTORS)]
    np.testing.assert_allclose(am.control[:4], (0.4, 0.5, 0.6, 0.7), rtol=1e-6)
    assert np.isnan(am.control[4:]).all() and am.reversible_flags == 0
    [vo] = [rosbags_decode("VehicleOdometry", p) for p in fake.payloads(zm.VEHICLE_VISUAL_ODOMETRY)]
    assert vo.pose_frame == 1
    np.testing.assert_allclose(vo.position, (2.0, 1.0, -3.0), rtol=1e-6)
    assert abs(float(np.linalg.norm(vo.q)) - 1.0) < 1e-6
    assert np.isnan(vo.velocity).all() and np.isnan(vo.position_variance).all()
    # the pose's measurement time on PX4's boot clock (10 ms before it was sent)
    assert abs(int(vo.timestamp_sample) - fake.boot_us(marks["t_pose"])) < 20_000
    cmds = [rosbags_decode("VehicleCommand", p) for p in fake.payloads(zm.VEHICLE_COMMAND)]
    ids = [int(c.command) for c in cmds]
    assert ids.count(400) >= 1 and 21 in ids and 100000 in ids
    origin = next(c for c in cmds if int(c.command) == 100000)
    assert (origin.param5, origin.param6, origin.param7) == pytest.approx((47.0, 8.0, 400.0))
    assert all(c.target_system == 1 and c.target_component == 1 and c.from_external for c in cmds)
    assert all(c.source_component == zm.SOURCE_COMPONENT for c in cmds)


def test_denied_and_unanswered_commands_fail_with_why(px4: tuple[FakePx4, str]) -> None:
    fake, endpoint = px4
    fake.deny.add(zm.VEHICLE_CMD_COMPONENT_ARM_DISARM)
    fake.silent.add(zm.VEHICLE_CMD_NAV_LAND)

    async def run() -> None:
        link = _link(endpoint, command_timeout_s=1.0)
        try:
            assert await link.connect(5.0)
            with pytest.raises(CommandFailed, match="arm: DENIED"):
                await link.arm()
            t0 = time.monotonic()
            with pytest.raises(CommandFailed, match="land: no answer"):
                await link.land()
            assert 0.9 < time.monotonic() - t0 < 1.6  # bounded by the command timeout
        finally:
            link.close()

    asyncio.run(run())
    # the unanswered Land was re-sent (every 0.5 s), as MAVSDK retries a command
    lands = [
        p
        for p in fake.payloads(zm.VEHICLE_COMMAND)
        if layout("VehicleCommand").decode(p)["command"] == 21
    ]
    assert len(lands) >= 2


def test_hold_blocking_works_from_another_thread_while_the_loop_is_stalled(
    px4: tuple[FakePx4, str],
) -> None:
    fake, endpoint = px4
    fake.nav_state = 14

    async def run() -> None:
        link = _link(endpoint)
        try:
            assert await link.connect(5.0)
            result: list[str] = []
            th = threading.Thread(target=lambda: result.append(link.hold_blocking()))
            th.start()
            time.sleep(0.5)  # noqa: ASYNC251 (the loop blocked: the watchdog's thread still gets its ack)
            th.join(3.0)
            assert result == ["hold"]
            assert fake.nav_state == 4
            fake.deny.add(zm.VEHICLE_CMD_DO_SET_MODE)  # Hold refused: Land instead
            assert (
                await asyncio.get_running_loop().run_in_executor(None, link.hold_blocking) == "land"
            )
        finally:
            link.close()

    asyncio.run(run())


def test_silent_px4_is_disconnected_and_a_bad_payload_is_counted(
    px4: tuple[FakePx4, str],
) -> None:
    fake, endpoint = px4

    async def run() -> None:
        link = _link(endpoint)
        try:
            assert await link.connect(5.0)
            await _until(lambda: link.connected)
            fake._pubs[zm.SENSOR_COMBINED[0]].put(b"\x00\x01\x00\x00" + bytes(10))  # truncated
            fake._pubs[zm.VEHICLE_STATUS[0]].put(b"\x00\x00\x00\x00" + bytes(200))  # CDR_BE
            await asyncio.sleep(0.2)
            rejected = link.px4_rejected
            assert rejected["SensorCombined"]["truncated"] == 1
            assert sum(rejected["VehicleStatus"].values()) == 1
            fake.publish_status = False
            t0 = time.monotonic()
            await _until(lambda: not link.connected, 6.0)
            assert 2.5 < time.monotonic() - t0 < 4.5  # 3 s without vehicle_status
            fake.publish_status = True
            await _until(lambda: link.connected, 3.0)  # and back
        finally:
            link.close()

    asyncio.run(run())


def test_px4_setup_without_mavlink_says_why_and_refuses_takeoff(px4: tuple[FakePx4, str]) -> None:
    """No MAVLink for PX4's parameters (``[px4] params_over_mavlink = false``): the set-up
    still sets EKF2's origin through the bridge, then names why no parameter was read and
    refuses takeoff (``px4_param_check = "refuse"``), without its task dying."""
    import dataclasses

    from companion.service.events import EventLog
    from companion.service.px4_actions import Px4Actions
    from companion.service.settings import Px4Settings

    _fake, endpoint = px4
    base = load_service_config()
    cfg = dataclasses.replace(base, px4=Px4Settings(link="zenoh", params_over_mavlink=False))

    async def run() -> None:
        link = _link(endpoint)
        try:
            assert await link.connect(5.0)
            events = EventLog()
            actions = Px4Actions(cfg, link, events, lambda name, fn: None)
            await actions.px4_setup()
            assert link.ekf_origin is not None  # the fake PX4 reports its origin
            assert "no parameters" in link.px4_refusal or "none were read" in link.px4_refusal
            assert any("params_over_mavlink = false" in e["text"] for e in events.last(20))
        finally:
            link.close()

    asyncio.run(run())


# --- the real service through the simulated PX4 1.18's Zenoh bridge ------------------------------

#: the simulator's Zenoh bridge (sim.autopilot.zenoh_bridge, `sim run --px4-link`)
HAS_BRIDGE = importlib.util.find_spec("sim.autopilot.zenoh_bridge") is not None
needs_bridge = pytest.mark.skipif(not HAS_BRIDGE, reason="no simulated PX4 Zenoh bridge here")

#: what the simulated PX4 receives on each path (its setpoint log), and nothing else
PATH_TOPICS = {
    "rates": {"vehicle_rates_setpoint"},
    "actuators": {"vehicle_torque_setpoint", "vehicle_thrust_setpoint"},
    "motors": {"actuator_motors"},
}
#: the torque paths as tests/integration/test_service_mission.py flies the actuator path:
#: the controller at 200 Hz with the gains `companion tune` found for it
CONTROL = {
    "rates": {},
    "actuators": {"control_rate_hz": 200.0},
    "motors": {"control_rate_hz": 200.0},
}
GAINS = {
    "rates": None,
    "actuators": ROOT / "config/gains/quadro_xl.toml",
    "motors": ROOT / "config/gains/quadro_xl.toml",
}


def _zenoh_flight(stack: FlightStack, path: str = "rates", **kw: Any) -> Flight:
    return stack.make(
        command_path=path, control=CONTROL[path], gains=GAINS[path], px4_link="zenoh", **kw
    )


@needs_bridge
@pytest.mark.timeout(150)
@pytest.mark.parametrize("path", ["rates", "actuators", "motors"])
def test_service_flies_each_path_through_px4s_zenoh_bridge(stack: FlightStack, path: str) -> None:
    """Take-off, hover, a short eight at 1.2 m/s, land: PX4 is flown by the path's own
    topics only, in Offboard, with no failsafe and no failed send."""
    f = _zenoh_flight(stack, path)
    c = f.client
    t0 = time.monotonic()
    fly_up(f)
    assert f.sim.status()["mode"] == "Offboard"
    time.sleep(2.0)
    tm = c.last()
    assert tm is not None and tm["task"]["kind"] == "hover"
    truth = np.array(f.sim.status()["p_enu_m"])
    est = np.array(tm["pose"]["p_enu_m"])
    assert np.linalg.norm(truth - est) < 0.08, (truth, est)
    assert np.linalg.norm(truth[:2] - np.array(tm["task"]["p_enu_m"][:2])) < 0.1, (truth, tm)
    r = c.cmd("path name=figure8 speed=1.2 duration=4")
    assert r["accepted"], r
    assert wait_for(lambda: (c.last() or {}).get("task", {}).get("kind") == "path", 15.0)
    errors = []
    t_end = time.monotonic() + 6.0
    while time.monotonic() < t_end:
        last = c.last()
        tm_p = None if last is None else Telemetry.parse(last)
        if tm_p is not None and tm_p.error is not None and tm_p.task["kind"] == "path":
            errors.append(tm_p.error.norm_m)
        time.sleep(0.05)
    assert errors and float(np.sqrt(np.mean(np.square(errors)))) < 0.2, errors
    kinds = {k for _, k, _ in f.sim.call("setpoint_log", since_s=t0)}
    assert kinds == PATH_TOPICS[path], kinds
    assert c.cmd("land")["accepted"]
    assert c.wait_state(("waiting", "ready"), 30.0) in ("waiting", "ready"), f.log_tail()
    st = wait_for(lambda: (x := f.sim.status())["landed"] and x, 2.0) or f.sim.status()
    assert not st["armed"], st
    status = c.status()
    assert status is not None
    assert status["config"]["px4_link"] == "zenoh"
    assert status["config"]["command_path"] == path
    counters = status["counters"]
    assert counters["vehicle_failsafes"] == 0 and counters["setpoint_errors"] == 0, counters
    assert counters["setpoints_sent"] > 500 and counters["mocap_sent"] > 200, counters
    assert all(not v for v in counters["px4_rejected"].values()), counters
    texts = [e["text"] for e in status["events"]]
    assert "landing -> touchdown: touchdown" in " | ".join(texts), texts
