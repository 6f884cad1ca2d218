"""The simulated PX4 v1.18's Zenoh bridge (sim.autopilot.zenoh_bridge) flown by a client
written with plain ``zenoh`` and rosbags' CDR, not the project's codec: keys spelled as PX4's
``src/modules/zenoh/zenoh.cpp`` builds them, payloads serialised and deserialised by rosbags
from the px4_msgs definitions of ``release/1.18``, attachments packed by hand after
``rmw_attachment.h``.

Each test starts its own :class:`sim.autopilot.Autopilot` (its bridge listening on its own
TCP port on 127.0.0.1) and its own client session, and stops both.
"""

from __future__ import annotations

import contextlib
import math
import os
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from companion.config import load_vehicle
from companion.io.px4 import px4_allocation
from companion.io.px4_msgs import MSG_DEFINITIONS
from companion.io.zenoh_session import free_tcp_port, peer_config, tcp_endpoint
from sim.autopilot import Autopilot
from sim.autopilot.settings import AutopilotConfig
from sim.autopilot.zenoh_bridge import PX4ZenohConfig
from sim.harness import TEST_PARAMS, free_udp_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

#: the ideal rigid body (fast); SIM_AUTOPILOT_TEST_MODEL=auto flies JSBSim
MODEL = os.environ.get("SIM_AUTOPILOT_TEST_MODEL", "ideal")
TS = get_typestore(Stores.EMPTY)
for _name, _text in MSG_DEFINITIONS.items():
    TS.register(get_types_from_msg(_text, f"px4_msgs/msg/{_name}"))

IN_TYPES = {
    "offboard_control_mode": "OffboardControlMode",
    "vehicle_rates_setpoint": "VehicleRatesSetpoint",
    "vehicle_torque_setpoint": "VehicleTorqueSetpoint",
    "vehicle_thrust_setpoint": "VehicleThrustSetpoint",
    "actuator_motors": "ActuatorMotors",
    "vehicle_visual_odometry": "VehicleOdometry",
    "vehicle_command": "VehicleCommand",
    "trajectory_setpoint": "TrajectorySetpoint",
    "vehicle_attitude_setpoint": "VehicleAttitudeSetpoint",
}
OUT_TYPES = {
    "vehicle_odometry": "VehicleOdometry",
    "vehicle_status": "VehicleStatus",
    "vehicle_attitude": "VehicleAttitude",
    "sensor_combined": "SensorCombined",
    "vehicle_land_detected": "VehicleLandDetected",
    "failsafe_flags": "FailsafeFlags",
    "vehicle_command_ack": "VehicleCommandAck",
    "timesync_status": "TimesyncStatus",
    "vehicle_local_position": "VehicleLocalPosition",
}
NAV_OFFBOARD, NAV_AUTO_LAND, NAV_AUTO_LOITER = 14, 18, 4
GUID = bytes(range(0x40, 0x50))


def hash_of(type_name: str) -> str:
    return str(TS.hash_rihs01(f"px4_msgs/msg/{type_name}"))


def key(direction: str, topic: str, type_name: str) -> str:
    # zenoh.cpp generate_rmw_zenoh_topic_keyexpr: "%d%s/px4_msgs::msg::dds_::%s_/RIHS01_..."
    return f"0/fmu/{direction}/{topic}/px4_msgs::msg::dds_::{type_name}_/{hash_of(type_name)}"


def make(type_name: str, **values: Any) -> Any:
    """A rosbags message with every field not given zero."""
    full = f"px4_msgs/msg/{type_name}"
    kwargs: dict[str, Any] = {}
    for fname, (kind, spec) in TS.fielddefs[full][1]:
        if fname in values:
            v = values[fname]
        elif kind.name == "ARRAY":
            v = [0] * spec[1]
        else:
            v = False if spec[0] == "bool" else 0
        if kind.name == "ARRAY":
            np_type = {"float32": np.float32, "uint8": np.uint8, "float64": np.float64}[
                spec[0][1][0]
            ]
            v = np.asarray(v, dtype=np_type)
        kwargs[fname] = v
    return TS.types[full](**kwargs)


@dataclass
class Client:
    """The companion side: a plain Zenoh session, rosbags CDR."""

    session: Any
    latest: dict[str, Any] = field(default_factory=dict)
    latest_t: dict[str, float] = field(default_factory=dict)
    acks: list[Any] = field(default_factory=list)
    attachments: dict[str, bytes] = field(default_factory=dict)
    keys: set[str] = field(default_factory=set)
    lock: threading.Lock = field(default_factory=threading.Lock)
    seq: int = 0
    subs: list[Any] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)

    def start(self) -> Client:
        for topic, type_name in OUT_TYPES.items():
            self.subs.append(
                self.session.declare_subscriber(
                    key("out", topic, type_name), self._on(topic, type_name)
                )
            )
        return self

    def _on(self, topic: str, type_name: str) -> Callable[[Any], None]:
        def cb(sample: Any) -> None:
            msg = TS.deserialize_cdr(bytes(sample.payload.to_bytes()), f"px4_msgs/msg/{type_name}")
            with self.lock:
                self.latest[topic] = msg
                self.latest_t[topic] = time.monotonic()
                self.counts[topic] = self.counts.get(topic, 0) + 1
                self.keys.add(str(sample.key_expr))
                if sample.attachment is not None:
                    self.attachments[topic] = bytes(sample.attachment.to_bytes())
                if topic == "vehicle_command_ack":
                    self.acks.append(msg)

        return cb

    def get(self, topic: str) -> Any:
        with self.lock:
            return self.latest.get(topic)

    def send(self, topic: str, **values: Any) -> None:
        type_name = IN_TYPES[topic]
        payload = TS.serialize_cdr(make(type_name, **values), f"px4_msgs/msg/{type_name}")
        self.seq += 1
        # rmw_attachment.h: int64 sequence_number, int64 time, uint8 16, uint8[16] gid
        att = struct.pack("<qqB", self.seq, time.time_ns(), 16) + GUID
        self.session.put(key("in", topic, type_name), bytes(payload), attachment=att)

    def px4_time_us(self) -> int:
        """PX4's boot clock now, from the newest /fmu/out timestamp (PX4 has no timesync
        on Zenoh: a sender learns its clock from what it publishes)."""
        with self.lock:
            msg, t = self.latest.get("sensor_combined"), self.latest_t.get("sensor_combined")
        assert msg is not None and t is not None, "no sensor_combined from PX4 yet"
        return int(msg.timestamp) + int((time.monotonic() - t) * 1e6)

    def command(self, command: int, *params: float, target: int = 1, timeout_s: float = 2.0) -> Any:
        p = [*params, *([0.0] * (7 - len(params)))]
        with self.lock:
            n = len(self.acks)
        self.send(
            "vehicle_command", command=command, param1=p[0], param2=p[1], param3=p[2],
            param4=p[3], param5=p[4], param6=p[5], param7=p[6], target_system=target,
            target_component=1, source_system=245, source_component=190, from_external=True,
            timestamp=self.px4_time_us(),
        )  # fmt: skip
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self.lock:
                new = [a for a in self.acks[n:] if a.command == command]
            if new:
                return new[0]
            time.sleep(0.01)
        return None


def wait_for(what: Callable[[], Any], timeout_s: float, message: str) -> Any:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = what()
        if got:
            return got
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s: {message}")


@contextlib.contextmanager
def rig(**params: float) -> Iterator[tuple[Autopilot, Client]]:
    endpoint = tcp_endpoint(free_tcp_port())
    cfg = AutopilotConfig(
        px4_version="1.18",
        model=MODEL,
        remote_port=free_udp_port(),
        local_port=0,
        gcs_remote_port=0,
        # PX4 as `companion px4 apply` leaves it (EKF2_EV_CTRL 15, COM_OBL_RC_ACT 4: Land)
        params={**TEST_PARAMS, "COM_OF_LOSS_T": 0.5, **params},
    )
    ap = Autopilot(cfg, px4_zenoh=PX4ZenohConfig(zenoh_config=peer_config(listen=[endpoint])))
    session = None
    try:
        ap.start()
        session = zenoh.open(peer_config(connect=[endpoint]))
        client = Client(session).start()
        wait_for(lambda: all(client.get(t) for t in OUT_TYPES if t != "vehicle_command_ack"),
                 10.0, "every /fmu/out topic")  # fmt: skip
        yield ap, client
    finally:
        if session is not None:
            session.close()
        ap.stop()


class Vision:
    """Streams the true position as ``vehicle_visual_odometry`` (NED, PX4-stamped) at 50 Hz."""

    def __init__(self, ap: Autopilot, client: Client, *, stamp_zero: bool = False) -> None:
        self.ap, self.client, self.stamp_zero = ap, client, stamp_zero
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Vision:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            p = self.ap.true_state().p_enu_m
            t_us = 0 if self.stamp_zero else self.client.px4_time_us()
            self.client.send(
                "vehicle_visual_odometry", timestamp=t_us, timestamp_sample=t_us,
                pose_frame=1, position=[float(p[1]), float(p[0]), -float(p[2])],
                q=[math.nan] * 4, velocity=[math.nan] * 3, angular_velocity=[math.nan] * 3,
                position_variance=[1e-4] * 3, orientation_variance=[math.nan] * 3,
                velocity_variance=[math.nan] * 3,
            )  # fmt: skip


def zid_px4_form(python_zid: str) -> str:
    # zenoh-pico prints z_id_t.id[0..15] with %02x; Python prints the bytes reversed
    z = python_zid if len(python_zid) % 2 == 0 else "0" + python_zid
    return bytes.fromhex(z)[::-1].ljust(16, b"\x00").hex()


def test_tokens_vision_commands_and_acks() -> None:
    with rig() as (ap, client):
        # liveliness: PX4's node token and one per topic (zenoh.cpp setupTopics)
        replies = list(client.session.liveliness().get("@ros2_lv/**", timeout=3.0))
        tokens = {str(r.ok.key_expr) for r in replies if r.ok is not None}
        peers = [str(z) for z in client.session.info.peers_zid()]
        assert len(peers) == 1
        zid = zid_px4_form(peers[0])
        guid = "00015349" + "4d00" * 6
        assert f"@ros2_lv/0/{zid}/0/0/NN/%/%/px4_{guid}" in tokens
        for topic, type_name in OUT_TYPES.items():
            assert (
                f"@ros2_lv/0/{zid}/0/11/MP/%/%/px4_{guid}/%fmu%out%{topic}/"
                f"px4_msgs::msg::dds_::{type_name}_/{hash_of(type_name)}/::,7:,:,:,,"
            ) in tokens, topic
        for topic, type_name in IN_TYPES.items():
            assert (
                f"@ros2_lv/0/{zid}/0/11/MS/%/%/px4_{guid}/%fmu%in%{topic}/"
                f"px4_msgs::msg::dds_::{type_name}_/{hash_of(type_name)}/::,7:,:,:,,"
            ) in tokens, topic
        # every out topic arrives, with PX4's 33-byte attachment (seq, hrt us, GUID)
        wait_for(lambda: all(client.get(t) for t in OUT_TYPES if t != "vehicle_command_ack"),
                 5.0, "every /fmu/out topic")  # fmt: skip
        att = client.attachments["vehicle_odometry"]
        seq, t_us, n = struct.unpack_from("<qqB", att)
        assert len(att) == 33 and n == 16 and att[17:] == bytes.fromhex(guid) and seq >= 1
        assert abs(t_us - client.px4_time_us()) < 200_000  # PX4's boot clock, microseconds
        assert client.get("vehicle_status").arming_state == 1
        assert not client.get("vehicle_local_position").xy_valid
        # the shim's uORB rates (FIDELITY.md): 100 Hz odometry, 200 Hz sensor_combined, 2 Hz
        # status (loose bounds: this VM is shared)
        before = dict(client.counts)
        time.sleep(1.0)
        n = {t: client.counts.get(t, 0) - before.get(t, 0) for t in OUT_TYPES}
        assert 60 <= n["vehicle_odometry"] <= 110 and 120 <= n["sensor_combined"] <= 210, n
        assert 1 <= n["vehicle_status"] <= 4, n

        # vision stamped 0 (the sender's clock, not PX4's): EKF2 drops it
        with Vision(ap, client, stamp_zero=True):
            time.sleep(1.0)
        assert not client.get("vehicle_local_position").xy_valid
        with Vision(ap, client):
            wait_for(lambda: client.get("vehicle_local_position").xy_valid, 5.0,
                     "EKF2 fusing vehicle_visual_odometry")  # fmt: skip
            odo = client.get("vehicle_odometry")
            p_true = ap.true_state().p_enu_m
            assert abs(float(odo.position[0]) - float(p_true[1])) < 0.05
            assert client.get("failsafe_flags").local_position_invalid is False

            # not for us: no ack (Commander::handle_command)
            assert client.command(400, 1.0, target=7, timeout_s=0.8) is None
            assert client.get("vehicle_status").arming_state == 1
            ack = client.command(512, 1.0)  # REQUEST_MESSAGE: not commander's
            assert ack is not None and ack.result == 3
            ack = client.command(400, 1.0)  # arm in Hold: no global position yet
            assert ack is not None and ack.result == 1, ack
            ack = client.command(100000, 0, 0, 0, 0, 47.397742, 8.545594, 488.0)  # EKF2 origin
            assert ack.result == 0
            wait_for(lambda: client.get("vehicle_local_position").xy_global, 2.0, "origin")
            ack = client.command(400, 1.0)  # arm
            assert ack is not None and ack.result == 0, ack
            assert (ack.target_system, ack.target_component) == (245, 190)
            wait_for(lambda: client.get("vehicle_status").arming_state == 2, 2.0, "armed")
            ack = client.command(176, 1.0, 4.0, 3.0)  # DO_SET_MODE AUTO.LOITER: Hold
            assert ack.result == 0
            ack = client.command(400, 0.0)  # disarm
            assert ack.result == 0
            wait_for(lambda: client.get("vehicle_status").arming_state == 1, 2.0, "disarmed")
            # Offboard asked for without a signal: taken disarmed (UserModeIntention), and
            # arming in it is then refused (no offboard signal)
            assert client.command(176, 1.0, 6.0).result == 0
            assert client.command(400, 1.0).result == 1
            # SET_NAV_STATE ("Used from ROS"): Hold; NAV_LAND: Land
            assert client.command(100001, float(NAV_AUTO_LOITER)).result == 0
            wait_for(lambda: client.get("vehicle_status").nav_state == NAV_AUTO_LOITER, 2.0,
                     "Hold by SET_NAV_STATE")  # fmt: skip
            assert client.command(21).result == 0
            wait_for(lambda: client.get("vehicle_status").nav_state == NAV_AUTO_LAND, 2.0,
                     "Land by NAV_LAND")  # fmt: skip
        counters = ap.zenoh_counters()
        assert counters["not_for_us"] == 1 and counters["rx"]["vehicle_command"] >= 7


# --- flying the three command paths ---------------------------------------------------------


def _attitude(q: Any) -> tuple[float, float, float]:
    w, x, y, z = (float(c) for c in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


class Hover:
    """A deliberately simple hover controller from ``vehicle_odometry`` (NED/FRD): altitude
    PD to thrust, horizontal PD to a tilt, attitude P to body rates; for ``thrust_and_torque``
    a rate P to normalised torque, for ``direct_actuator`` PX4's allocation on top."""

    def __init__(self, path: str, hover_thrust: float, z_ref: float) -> None:
        self.path, self.hover, self.z_ref = path, hover_thrust, z_ref
        self.mix = px4_allocation(load_vehicle(AutopilotConfig().vehicle)).mix_norm
        self.iz = 0.0  # altitude integral: what a slow test loop loses in thrust

    def outputs(self, odo: Any) -> dict[str, dict[str, Any]]:
        x, y, z = (float(c) for c in odo.position)
        vx, vy, vz = (float(c) for c in odo.velocity)
        roll, pitch, yaw = _attitude(odo.q)
        if z < -0.3:  # airborne
            self.iz = max(-0.2, min(0.2, self.iz + 0.01 * 0.3 * (z - self.z_ref)))
        thrust = self.hover + 0.25 * (z - self.z_ref) + 0.15 * vz + self.iz
        thrust = min(0.9, max(0.05, thrust))
        pitch_sp = max(-0.3, min(0.3, 0.25 * x + 0.35 * vx))
        roll_sp = max(-0.3, min(0.3, -0.25 * y - 0.35 * vy))
        rates = (6.0 * (roll_sp - roll), 6.0 * (pitch_sp - pitch), -2.0 * yaw)
        if self.path == "attitude":  # q_d of (roll_sp, pitch_sp, yaw 0), ZYX
            cr, sr = math.cos(roll_sp / 2), math.sin(roll_sp / 2)
            cp, sp = math.cos(pitch_sp / 2), math.sin(pitch_sp / 2)
            q_d = [cr * cp, sr * cp, cr * sp, -sr * sp]
            att = {"q_d": q_d, "yaw_sp_move_rate": 0.0, "thrust_body": [0.0, 0.0, -thrust]}
            return {"vehicle_attitude_setpoint": att}
        if self.path == "body_rate":
            return {"vehicle_rates_setpoint": {
                "roll": rates[0], "pitch": rates[1], "yaw": rates[2],
                "thrust_body": [0.0, 0.0, -thrust]}}  # fmt: skip
        w = [float(c) for c in odo.angular_velocity]
        torque = [0.15 * (rates[0] - w[0]), 0.15 * (rates[1] - w[1]), 0.2 * (rates[2] - w[2])]
        if self.path == "thrust_and_torque":
            return {
                "vehicle_torque_setpoint": {"xyz": torque},
                "vehicle_thrust_setpoint": {"xyz": [0.0, 0.0, -thrust]},
            }
        motors = self.mix @ np.array([*torque, -thrust])
        control = [min(1.0, max(0.0, float(m))) for m in motors]
        return {"actuator_motors": {"control": control + [math.nan] * (12 - len(control))}}


@pytest.mark.parametrize("path", ["attitude", "body_rate", "thrust_and_torque", "direct_actuator"])
def test_offboard_hover_and_signal_loss(path: str) -> None:
    with rig() as (ap, client), Vision(ap, client):
        wait_for(lambda: client.get("vehicle_local_position").xy_valid, 5.0, "vision fused")
        hover = Hover(path, ap.get_param("MPC_THR_HOVER"), z_ref=-1.0)
        flags = {f: f == path for f in (
            "position", "velocity", "acceleration", "attitude", "body_rate",
            "thrust_and_torque", "direct_actuator")}  # fmt: skip
        streaming = threading.Event()
        streaming.set()
        stop = threading.Event()

        def stream() -> None:
            while not stop.wait(0.01):
                odo = client.get("vehicle_odometry")
                if odo is None:
                    continue
                t_us = client.px4_time_us()
                if streaming.is_set():
                    # stamped 1 us after PX4's boot, on purpose: PX4 replaces it with the
                    # arrival time (uorb_subscriber.hpp fix_timestamp), or this were stale
                    client.send("offboard_control_mode", timestamp=1, **flags)
                for topic, values in hover.outputs(odo).items():
                    client.send(topic, timestamp=t_us, timestamp_sample=t_us, **values)

        th = threading.Thread(target=stream, daemon=True)
        th.start()
        try:
            time.sleep(0.3)
            assert client.command(176, 1.0, 6.0).result == 0  # DO_SET_MODE Offboard
            assert client.command(400, 1.0).result == 0  # arm
            wait_for(lambda: client.get("vehicle_status").nav_state == NAV_OFFBOARD, 2.0,
                     "in Offboard")  # fmt: skip
            wait_for(lambda: float(client.get("vehicle_odometry").position[2]) < -0.8, 10.0,
                     "climbed to 1 m")  # fmt: skip
            time.sleep(2.0)  # hover, then look at the last second's mean
            zs, xys = [], []
            for _ in range(20):
                p = [float(c) for c in client.get("vehicle_odometry").position]
                zs.append(p[2])
                xys.append(math.hypot(p[0], p[1]))
                time.sleep(0.05)
            # a test-side controller at 100 Hz over Zenoh on a shared VM: loose bounds
            assert abs(sum(zs) / len(zs) + 1.0) < 0.35, zs
            assert max(xys) < 0.8, xys
            st = client.get("vehicle_status")
            assert st.nav_state == NAV_OFFBOARD and st.arming_state == 2
            kinds = {k for _, k, _ in ap.setpoint_log(time.monotonic() - 1.0)}
            assert kinds <= {"vehicle_rates_setpoint", "vehicle_torque_setpoint",
                             "vehicle_thrust_setpoint", "actuator_motors",
                             "vehicle_attitude_setpoint"} and kinds  # fmt: skip
            assert ap.status().offboard_setpoint == {
                "attitude": "attitude", "body_rate": "rates", "thrust_and_torque": "actuators",
                "direct_actuator": "motors"}[path]  # fmt: skip
            # the signal: offboard_control_mode stops (the setpoints keep coming)
            t_lost = time.monotonic()
            streaming.clear()
            wait_for(lambda: client.get("vehicle_status").nav_state == NAV_AUTO_LAND, 3.0,
                     "COM_OBL_RC_ACT 4: Land")  # fmt: skip
            dt = time.monotonic() - t_lost
            assert 0.5 - 0.05 <= dt <= 0.5 + 1.0, dt  # COM_OF_LOSS_T 0.5 s, from arrival
            wait_for(lambda: client.get("failsafe_flags").offboard_control_signal_lost, 1.0,
                     "failsafe_flags: offboard signal lost")  # fmt: skip
            assert client.get("vehicle_status").failsafe is True
        finally:
            stop.set()
            th.join(2.0)


def test_restart_and_link_faults_act_on_the_bridge() -> None:
    with rig() as (ap, client):
        # corrupt_telemetry: vehicle_attitude carries what ATTITUDE_QUATERNION would
        ap.corrupt_telemetry("attitude", "non_finite", 0.5)
        wait_for(lambda: math.isnan(float(client.get("vehicle_attitude").q[0])), 1.0,
                 "a NaN attitude on /fmu/out/vehicle_attitude")  # fmt: skip
        wait_for(lambda: math.isfinite(float(client.get("vehicle_attitude").q[0])), 2.0,
                 "the attitude back")  # fmt: skip
        # restart: PX4's tokens disappear while it reboots, and come back
        ap.restart(downtime_s=1.0)
        time.sleep(0.4)
        live = list(client.session.liveliness().get("@ros2_lv/0/**", timeout=1.0))
        assert not [r for r in live if r.ok is not None]
        wait_for(lambda: list(client.session.liveliness().get("@ros2_lv/0/**", timeout=1.0)),
                 5.0, "tokens back after the reboot")  # fmt: skip
        # link faults act on Zenoh too: a 1 s drop silences /fmu/out
        wait_for(lambda: time.monotonic() - client.latest_t["sensor_combined"] < 0.1, 5.0,
                 "telemetry back")  # fmt: skip
        ap.drop_link(1.0)
        time.sleep(0.6)
        assert time.monotonic() - client.latest_t["sensor_combined"] > 0.4
        time.sleep(0.8)
        assert time.monotonic() - client.latest_t["sensor_combined"] < 0.2
        assert ap.zenoh_counters()["tx_dropped"] > 0
        # ... and towards PX4: a command sent in an rx drop is lost (no ack), one after is not
        ap.drop_link(0.6, "rx")
        assert client.command(512, 1.0, timeout_s=0.3) is None
        time.sleep(0.4)
        assert client.command(512, 1.0).result == 3
        assert ap.zenoh_counters()["rx_dropped"] >= 1


def test_sim_run_px4_link_zenoh_on_the_mocap_session() -> None:
    """``python -m sim run --px4-version 1.18 --px4-link zenoh``: the bridge shares the mocap
    publisher's session, so a client of the simulator's one locator sees both."""
    from sim.harness import Ports, sim_process

    ports = Ports()
    with sim_process(ports, px4_link="zenoh") as sim:
        session = zenoh.open(peer_config(connect=[tcp_endpoint(ports.zenoh_sim)]))
        try:
            client = Client(session).start()
            wait_for(lambda: client.get("vehicle_status"), 10.0, "vehicle_status from sim run")
            assert client.get("vehicle_status").arming_state == 1
            replies = list(session.liveliness().get("@ros2_lv/0/**", timeout=2.0))
            tokens = [str(r.ok.key_expr) for r in replies if r.ok is not None]
            assert any("/NN/%/%/px4_" in t for t in tokens)
            assert any("/MS/%/%/px4_" in t and "%fmu%in%vehicle_command/" in t for t in tokens)
            status = sim.status()
            assert status["px4_zenoh"]["tx"]["vehicle_status"] >= 1, status.get("px4_zenoh")
        finally:
            session.close()


def test_zenoh_parameters_take_effect_at_the_next_boot() -> None:
    """``ZENOH_DOMAIN_ID`` and ``ZENOH_ENABLE`` are ``reboot_required`` (zenoh_params.yaml,
    module.yaml): a new domain shows after a restart, ``ZENOH_ENABLE`` 0 keeps PX4 off."""
    with rig() as (ap, client):
        assert ap.get_param("ZENOH_ENABLE") == 1 and ap.get_param("ZENOH_DOMAIN_ID") == 0

        def tokens(domain: int) -> list[str]:
            live = client.session.liveliness().get(f"@ros2_lv/{domain}/**", timeout=1.0)
            return [str(r.ok.key_expr) for r in live if r.ok is not None]

        ap.set_param("ZENOH_DOMAIN_ID", 5)
        time.sleep(0.3)
        assert not tokens(5) and tokens(0)  # not before a reboot
        ap.restart(downtime_s=0.5)
        wait_for(lambda: any("/MP/" in t and "%fmu%out%vehicle_status/" in t for t in tokens(5)),
                 5.0, "PX4's tokens in domain 5 after the reboot")  # fmt: skip
        got = threading.Event()
        sub = client.session.declare_subscriber(
            "5/fmu/out/vehicle_status/px4_msgs::msg::dds_::VehicleStatus_/*", lambda s: got.set()
        )
        try:
            assert got.wait(3.0), "vehicle_status on domain 5's key"
        finally:
            sub.undeclare()
        ap.set_param("ZENOH_ENABLE", 0)
        ap.restart(downtime_s=0.5)
        time.sleep(1.5)
        assert not tokens(5) and not [t for t in tokens(0) if "px4_" in t]
