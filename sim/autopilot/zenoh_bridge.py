"""The simulated PX4's Zenoh bridge: ``src/modules/zenoh`` of PX4 v1.18, on a real Zenoh
session, in front of the shim's commander, EKF2 model and controllers.

What goes on the wire is :mod:`companion.io.px4_zenoh`'s (data keys
``<domain>/fmu/{in,out}/<topic>/px4_msgs::msg::dds_::<Type>_/RIHS01_<hash>``, PX4's node and
topic liveliness tokens, its 33-byte attachment with PX4's microsecond boot clock and the
board GUID) and :mod:`companion.io.px4_msgs`'s CDR layouts (px4_msgs ``release/1.18``).
It subscribes the ``/fmu/in`` topics the project uses and publishes the ``/fmu/out`` ones
(:data:`companion.io.px4_zenoh.USED_IN`, ``USED_OUT``), each with its token (``ros2 topic
list`` on rmw_zenoh sees them).

**Timestamps.** PX4's zenoh subscriber overwrites ``timestamp`` of every message it receives
with its own ``hrt_absolute_time()`` (``subscribers/uorb_subscriber.hpp`` ``fix_timestamp``):
the offboard signal (``COM_OF_LOSS_T``, commander ``offboardCheck.cpp``: ``timestamp`` of
``offboard_control_mode``) is counted from the *arrival* of each ``offboard_control_mode``,
whatever clock the sender stamped it with. ``timestamp_sample`` is kept as sent and EKF2 reads
it as PX4 time (``EKF2::UpdateExtVisionSample``: ``ev_data.time_us =
ev_odom.timestamp_sample``, "clocks are synchronized when using MAVROS"; Zenoh has no timesync):
a sender must stamp ``vehicle_visual_odometry.timestamp_sample`` in microseconds of PX4's boot
clock, which it can read from any ``/fmu/out`` message's ``timestamp`` (or the attachments'
time). A sample more than EKF2's delay horizon old (a sender's own clock, or 0) is dropped, as
EKF2's buffer drops it.

**Offboard** (commander ``ModeUtil/control_mode.cpp`` for ``NAVIGATION_STATE_OFFBOARD``, in
this priority): ``position``, ``velocity`` or ``acceleration`` -> position control from the
last ``trajectory_setpoint`` (NaN fields uncontrolled); ``attitude`` -> the attitude
controller from the last ``vehicle_attitude_setpoint`` (``q_d``, thrust ``-thrust_body[2]``;
``yaw_sp_move_rate``, a yaw rate about world down in ``mc_att_control``, is added as a body
z-rate feed-forward: the same at small tilt);
``body_rate`` -> the rate controller from the last ``vehicle_rates_setpoint`` (a NaN axis
holds the current rate, as ``MulticopterRateControl`` does; thrust ``-thrust_body[2]``);
``thrust_and_torque`` -> the rate controller off, the last ``vehicle_torque_setpoint`` and
``vehicle_thrust_setpoint`` into the control allocator (:meth:`ControlCascade._mixed`, the
1.13 actuator path); ``direct_actuator`` -> the allocator off, ``actuator_motors.control``
straight to the ESCs (NaN: that motor off, PX4's disarmed value). A setpoint topic never
received reads zeros, as a uORB topic nobody published. A message with none of the flags
set does not refresh the signal (``offboardCheck.cpp``: no flag, no offboard). The
position flags need a valid local position, as over MAVLink (:meth:`PX4Vehicle.available`).

**Commands** (``Commander::handle_command``): a ``vehicle_command`` whose ``target_system``
or ``target_component`` is neither 0 nor this vehicle's is ignored (no ack); the others are
answered on ``/fmu/out/vehicle_command_ack`` with the result, ``target_system`` /
``target_component`` = the command's ``source_system`` / ``source_component``. Handled:
``COMPONENT_ARM_DISARM`` (400; 21196 in param2 forces), ``DO_SET_MODE`` (176),
``NAV_LAND`` (21), ``NAV_TAKEOFF`` (22), ``NAV_RETURN_TO_LAUNCH`` (20),
``DO_FLIGHTTERMINATION`` (185) and ``SET_NAV_STATE`` (100001, "Used from ROS": param1 the
nav state), through the same commander code as MAVLink's COMMAND_LONG, and
``SET_GPS_GLOBAL_ORIGIN`` (100000: param5 lat, param6 lon, param7 alt), which EKF2 takes
(``EKF2::Run``) as MAVLink's SET_GPS_GLOBAL_ORIGIN message reaches it; everything else
``UNSUPPORTED``. ``from_external`` is read by PX4 only to skip pre-arm checks of an internal
forced arm, which the shim does not model (arming always runs them).

**Vision** (``vehicle_visual_odometry``): ``pose_frame`` NED or FRD, ``position`` and
``position_variance[0]``, ``reset_counter``, ``timestamp_sample`` into
:class:`sim.autopilot.ekf.VisionEstimator` as MAVLink's ODOMETRY feeds it
(:meth:`sim.autopilot.handlers.MessageHandlers._on_vision`); another frame or a non-finite
position is rejected (counted). ``vehicle_mocap_odometry`` is not subscribed (EKF2 does not
read it).

**Publishing** (PX4 publishes each uORB update; these are the shim's update rates for the
uORB topics, documented in ``sim/autopilot/FIDELITY.md``): vehicle_odometry, vehicle_attitude,
vehicle_local_position 100 Hz (EKF2's filter update, ``EKF2_PREDICT_US`` 10 ms),
sensor_combined 200 Hz (``IMU_INTEG_RATE``), vehicle_status 2 Hz and on every change,
vehicle_land_detected 1 Hz and on change, failsafe_flags 2 Hz and on change, timesync_status
1 Hz, vehicle_command_ack once per command. Publishers use ``dds_topics.yaml``'s options
(block/reliable/express for the ack, drop/express for odometry, attitude, local position) and
otherwise ``ZENOH_PUB_CC`` 0 (drop).

**Faults.** The runner's link faults (:class:`sim.autopilot.faults.LinkFaults`: ``drop_link``,
``delay_link``, ``set_packet_loss``, ``set_jitter``) route every sample in (``rx``) and out
(``tx``) as they route MAVLink datagrams; ``corrupt_telemetry`` changes the content of
sensor_combined (imu), vehicle_attitude (attitude), vehicle_local_position and
vehicle_odometry (local_position) as it changes HIGHRES_IMU, ATTITUDE and LOCAL_POSITION_NED;
``restart`` takes the bridge off the network while PX4 reboots (its tokens and publishers
undeclared, nothing received) and declares everything again at boot. ``stop_heartbeats``
acts on MAVLink only: PX4's Zenoh bridge sends no heartbeat.

**Parameters** (:data:`ZENOH_PARAMS`): ``ZENOH_ENABLE``, ``ZENOH_DOMAIN_ID`` and the
``ZENOH_PUB_*`` defaults exist with PX4's defaults and ranges (``companion px4 check`` reads
them); running the bridge stands for a PX4 with ``ZENOH_ENABLE`` 1 and the configured domain.
They are ``reboot_required``: after ``restart`` the bridge comes back on the new
``ZENOH_DOMAIN_ID``, or not at all with ``ZENOH_ENABLE`` 0.

Threading: Zenoh's callbacks only queue ``(release time, topic, payload)``; the autopilot's
loop thread takes them (:meth:`ZenohBridge.receive`) and publishes (:meth:`publish_due`)
between ticks, so the vehicle is only touched by its own thread.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from companion.frames import euler_zyx_from_R
from companion.io.cdr import CdrError
from companion.io.px4_msgs import layout
from companion.io.px4_zenoh import (
    Direction,
    data_key,
    encode_attachment,
    node_token,
    topic,
    topic_token,
    zid_hex,
)
from sim.autopilot import mode_requirements as mreq
from sim.autopilot.faults import LinkFaults
from sim.autopilot.modes import FlightMode
from sim.autopilot.params import ParamSpec
from sim.autopilot.position_control import PositionSetpoint
from sim.autopilot.setpoints import OffboardSetpoint

#: The zenoh module's parameters (``module.yaml``: ZENOH_ENABLE; ``zenoh_params.yaml``: the
#: others), PX4's defaults and ranges; all ``reboot_required``. ``ZENOH_PUB_REL`` is kept for
#: ``companion px4 check`` but not applied (the Python publisher's reliability is Zenoh's).
ZENOH_PARAMS = (
    ParamSpec("ZENOH_ENABLE", 0, 0, 1, is_int=True, doc="start the zenoh module (reboot)"),
    ParamSpec("ZENOH_DOMAIN_ID", 0, 0, 232, is_int=True, doc="rmw_zenoh domain id (reboot)"),
    ParamSpec("ZENOH_PUB_CC", 0, 0, 1, is_int=True, doc="publisher congestion: 0 drop 1 block"),
    ParamSpec("ZENOH_PUB_REL", 1, 0, 1, is_int=True, doc="publisher: 0 reliable 1 best effort"),
    ParamSpec("ZENOH_PUB_EXPR", 0, 0, 1, is_int=True, doc="publisher express mode"),
    ParamSpec("ZENOH_PUB_PRIO", 5, 1, 7, is_int=True, doc="publisher priority (5: data)"),
)
#: The GUID the bridge announces (``board_get_px4_guid``; SITL has a fixed one per instance).
DEFAULT_GUID = bytes.fromhex("00015349" + "4d00" * 6)
#: VehicleCommand ids (px4_msgs ``VehicleCommand.msg``)
CMD_NAV_RTL, CMD_NAV_LAND, CMD_NAV_TAKEOFF = 20, 21, 22
CMD_DO_SET_MODE, CMD_DO_FLIGHTTERMINATION = 176, 185
CMD_ARM_DISARM, CMD_SET_GPS_GLOBAL_ORIGIN, CMD_SET_NAV_STATE = 400, 100000, 100001
#: VehicleCommandAck results (px4_msgs ``VehicleCommandAck.msg``; the MAV_RESULT values)
RESULT_ACCEPTED, RESULT_TEMPORARILY_REJECTED, RESULT_DENIED, RESULT_UNSUPPORTED = 0, 1, 2, 3
KILL_MAGIC = 21196
#: ``VehicleStatus`` arming states
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2
#: ``VehicleOdometry`` frames
POSE_FRAME_NED, POSE_FRAME_FRD = 1, 2

#: The shim's uORB update rates of the published topics (module docstring), Hz.
PUBLISH_RATES_HZ: dict[str, float] = {
    "vehicle_odometry": 100.0,
    "vehicle_attitude": 100.0,
    "vehicle_local_position": 100.0,
    "sensor_combined": 200.0,
    "vehicle_status": 2.0,
    "vehicle_land_detected": 1.0,
    "failsafe_flags": 2.0,
    "timesync_status": 1.0,
}
#: Published at once when their content changes, too (looked at every 10 ms: commander's
#: ``COMMANDER_MONITORING_INTERVAL``, the land detector's 100 Hz).
ON_CHANGE = ("vehicle_status", "vehicle_land_detected", "failsafe_flags")
CHANGE_CHECK_PERIOD_S = 0.01
SUBSCRIBED = (
    "offboard_control_mode", "vehicle_rates_setpoint", "vehicle_torque_setpoint",
    "vehicle_thrust_setpoint", "actuator_motors", "vehicle_visual_odometry",
    "vehicle_command", "trajectory_setpoint", "vehicle_attitude_setpoint",
)  # fmt: skip
PUBLISHED = (*PUBLISH_RATES_HZ, "vehicle_command_ack")
#: nav states a command cannot ask for (``FlightMode``: no mode number of their own)
_NOT_SETTABLE = frozenset({FlightMode.TERMINATION, FlightMode.DESCEND})
_OFFBOARD_FLAGS = (
    "position", "velocity", "acceleration", "attitude", "body_rate", "thrust_and_torque",
    "direct_actuator",
)  # fmt: skip


@dataclass(frozen=True)
class PX4ZenohConfig:
    """Where and how the bridge runs: on ``session`` (shared, the caller closes it) or on a
    session of its own opened from ``zenoh_config``; ``domain_id`` is ``ZENOH_DOMAIN_ID``,
    ``namespace`` a prefix of every topic (PX4 has none by default: see
    :mod:`companion.io.px4_zenoh`), ``guid`` the board's ``px4_guid``."""

    session: Any = None
    zenoh_config: Any = None
    domain_id: int = 0
    namespace: str = ""
    guid: bytes = DEFAULT_GUID
    rates_hz: dict[str, float] = field(default_factory=lambda: dict(PUBLISH_RATES_HZ))

    def __post_init__(self) -> None:
        if (self.session is None) == (self.zenoh_config is None):
            raise ValueError("PX4ZenohConfig needs exactly one of session, zenoh_config")
        if len(self.guid) != 16:
            raise ValueError(f"guid of {len(self.guid)} bytes, not 16")


@dataclass
class _Command:
    """A ``vehicle_command`` as :meth:`MessageHandlers.command` reads a COMMAND_LONG."""

    command: int
    param1: float
    param2: float
    param3: float
    param4: float = math.nan
    param5: float = math.nan
    param6: float = math.nan
    param7: float = math.nan


@dataclass
class BridgeCounters:
    """What the bridge received and sent (read through :meth:`ZenohBridge.counters`)."""

    rx: dict[str, int] = field(default_factory=dict)
    tx: dict[str, int] = field(default_factory=dict)
    rx_rejected: dict[str, int] = field(default_factory=dict)  # by reason token
    ignored: dict[str, int] = field(default_factory=dict)  # understood, not emulated
    not_for_us: int = 0
    rx_dropped: int = 0  # by link faults (the runner's LinkFaults), either direction
    tx_dropped: int = 0


def _bump(d: dict[str, int], key: str) -> None:
    d[key] = d.get(key, 0) + 1


class ZenohBridge:
    """PX4's zenoh module for one :class:`sim.autopilot.vehicle.PX4Vehicle` (module
    docstring). ``start`` declares everything; the autopilot loop calls :meth:`receive` and
    :meth:`publish_due` each tick; ``close`` undeclares (and closes an own session)."""

    def __init__(self, vehicle: Any, config: PX4ZenohConfig, faults: LinkFaults) -> None:
        self.vehicle = vehicle
        self.config = config
        self.faults = faults
        self.counters = BridgeCounters()
        self._session: Any = config.session
        self._own_session = config.session is None
        self._lock = threading.Lock()
        self._rx: list[tuple[float, int, str, bytes]] = []  # heap by release time
        self._tx: list[tuple[float, int, str, bytes]] = []  # delayed by faults
        self._seq = itertools.count()
        self._declared: list[Any] = []  # publishers, subscribers, tokens
        self._publishers: dict[str, Any] = {}
        self._pub_seq: dict[str, int] = {}
        self._next_due: dict[str, float] = {}
        self._last_content: dict[str, tuple[Any, ...]] = {}
        self._next_change_check_s = -math.inf
        self._boot_count = -1
        self._offboard: dict[str, bool] = {}
        self._last: dict[str, dict[str, object]] = {}
        self.tokens: list[str] = []
        self.zid = ""
        #: ``ZENOH_DOMAIN_ID`` as the module read it at its (re)start
        self.domain_id = config.domain_id
        #: each bridged topic's layout, looked up once (the loop publishes ~600 a second)
        self._in_layouts = {n: layout(topic(n, Direction.IN).type_name) for n in SUBSCRIBED}
        self._out_layouts = {n: layout(topic(n, Direction.OUT).type_name) for n in PUBLISHED}

    # --- lifecycle -------------------------------------------------------------------------

    def start(self) -> ZenohBridge:
        if self._session is None:
            self._session = zenoh.open(self.config.zenoh_config)
        self.zid = zid_hex(str(self._session.info.zid()))
        self._declare()
        return self

    def register_params(self) -> None:
        """(before the loop, or in it) The module's parameters in the vehicle's store
        (:data:`ZENOH_PARAMS`, PX4's defaults), set as a user who runs the bridge has them:
        ``ZENOH_ENABLE`` 1 and ``ZENOH_DOMAIN_ID`` the configured domain. Both are read
        again at each reboot (``reboot_required``): 0 keeps the bridge off the network."""
        params = self.vehicle.params
        for spec in ZENOH_PARAMS:
            if spec.name not in params:
                params.register(spec)
        params.set("ZENOH_ENABLE", 1.0, force=True)
        params.set("ZENOH_DOMAIN_ID", float(self.config.domain_id), force=True)

    def _param(self, name: str) -> float:
        params = self.vehicle.params
        if name in params:
            return float(params.get(name))
        return next(s.default for s in ZENOH_PARAMS if s.name == name)

    def close(self) -> None:
        self._undeclare()
        if self._own_session and self._session is not None:
            with contextlib.suppress(Exception):
                self._session.close()
        self._session = None

    def _key(self, name: str, direction: Direction) -> tuple[str, str]:
        t = topic(name, direction)
        c = self.config
        return t.topic, data_key(
            t.topic, t.type_name, domain_id=self.domain_id, namespace=c.namespace
        )

    def _declare(self) -> None:
        """``ZENOH::setupTopics``: the node token, then each subscriber with its ``MS``
        token, then each publisher with its ``MP`` token."""
        s, c = self._session, self.config
        liveliness = s.liveliness()
        tokens = [node_token(self.zid, c.guid)]
        self._declared.append(liveliness.declare_token(tokens[0]))
        for name in SUBSCRIBED:
            t = topic(name, Direction.IN)
            _, key = self._key(name, Direction.IN)
            self._declared.append(s.declare_subscriber(key, self._callback(name)))
            tok = topic_token(
                self.zid, c.guid, t.topic, t.type_name, Direction.IN,
                domain_id=self.domain_id, namespace=c.namespace,
            )  # fmt: skip
            tokens.append(tok)
            self._declared.append(liveliness.declare_token(tok))
        for name in PUBLISHED:
            t = topic(name, Direction.OUT)
            _, key = self._key(name, Direction.OUT)
            opts = dict(t.options)  # dds_topics.yaml's, else ZENOH_PUB_CC / ZENOH_PUB_EXPR
            block = opts["cc"] == "block" if "cc" in opts else self._param("ZENOH_PUB_CC") == 1
            express = (
                opts["express"] == "true"
                if "express" in opts
                else self._param("ZENOH_PUB_EXPR") == 1
            )
            cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
            pub = s.declare_publisher(key, congestion_control=cc, express=express)
            self._declared.append(pub)
            self._publishers[name] = pub
            self._pub_seq[name] = 0  # zenoh_publisher.cpp: pre-incremented, 1 first
            tok = topic_token(
                self.zid, c.guid, t.topic, t.type_name, Direction.OUT,
                domain_id=self.domain_id, namespace=c.namespace,
            )  # fmt: skip
            tokens.append(tok)
            self._declared.append(liveliness.declare_token(tok))
        self.tokens = tokens
        self._next_due = {}
        self._last_content = {}

    def _undeclare(self) -> None:
        declared, self._declared = self._declared, []
        self._publishers = {}
        for thing in reversed(declared):
            with contextlib.suppress(Exception):
                thing.undeclare()
        self.tokens = []

    @property
    def declared(self) -> bool:
        return bool(self._declared)

    # --- receiving (Zenoh threads queue, the loop thread handles) --------------------------

    def _callback(self, name: str) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            now = time.monotonic()
            release = self.faults.route(now, "rx")
            if release is None:
                with self._lock:
                    self.counters.rx_dropped += 1
                return
            payload = bytes(sample.payload.to_bytes())
            with self._lock:
                heapq.heappush(self._rx, (release, next(self._seq), name, payload))

        return on_sample

    def receive(self, now_s: float) -> int:
        """(loop thread) Handle the samples due by ``now_s``; returns how many."""
        due: list[tuple[str, bytes]] = []
        with self._lock:
            while self._rx and self._rx[0][0] <= now_s:
                _, _, name, payload = heapq.heappop(self._rx)
                due.append((name, payload))
        v = self.vehicle
        for name, payload in due:
            if v.booting or not self._declared:
                continue  # PX4 is rebooting: its session is gone
            self.handle(name, payload, now_s)
        return len(due)

    def hrt_us(self, now_s: float) -> int:
        """PX4's ``hrt_absolute_time()`` at ``now_s``: microseconds since boot."""
        return max(0, int((now_s - self.vehicle.boot_s) * 1e6))

    def handle(self, name: str, payload: bytes, now_s: float) -> None:
        """One received sample of ``/fmu/in/<name>`` (loop thread)."""
        try:
            values = self._in_layouts[name].decode(payload)
        except CdrError as exc:
            _bump(self.counters.rx_rejected, exc.reason)
            return
        values["timestamp"] = self.hrt_us(now_s)  # uorb_subscriber.hpp fix_timestamp
        _bump(self.counters.rx, name)
        v = self.vehicle
        v.rx_counts[name] = v.rx_counts.get(name, 0) + 1
        if name == "vehicle_command":
            self._on_command(values, now_s)
        elif name == "vehicle_visual_odometry":
            self._on_vision(values, now_s)
        elif name == "offboard_control_mode":
            self._offboard = {f: bool(values[f]) for f in _OFFBOARD_FLAGS}
            if any(self._offboard.values()):
                v.offboard.on_setpoint(now_s)  # offboardCheck.cpp: timestamp = arrival
                self._compose(now_s)
        else:  # a setpoint topic: kept, flown if the flags select it
            self._last[name] = values
            self._log_setpoint(name, values, now_s)
            self._compose(now_s)

    def _log_setpoint(self, name: str, values: dict[str, object], now_s: float) -> None:
        v = self.vehicle
        fields = {
            "vehicle_rates_setpoint": ("roll", "pitch", "yaw", "thrust_body"),
            "vehicle_torque_setpoint": ("xyz",),
            "vehicle_thrust_setpoint": ("xyz",),
            "actuator_motors": ("control",),
            "trajectory_setpoint": ("position", "velocity", "yaw"),
            "vehicle_attitude_setpoint": ("q_d", "thrust_body"),
        }[name]
        flat: list[float] = []
        for f in fields:
            x = values[f]
            flat.extend(float(c) for c in x) if isinstance(x, tuple) else flat.append(float(x))  # type: ignore[arg-type]
        if name == "actuator_motors":
            flat = flat[:4]
        elif name == "trajectory_setpoint":
            flat = [c for c in flat if math.isfinite(c)] or flat
        elif not all(math.isfinite(c) for c in flat):
            v.nonfinite_rx[name] = v.nonfinite_rx.get(name, 0) + 1
        v.setpoint_log.append((now_s, name, tuple(flat)))

    def _compose(self, now_s: float) -> None:
        """The setpoint the flags select, from the last message of its topic (zeros if none
        came: an unpublished uORB topic reads zeros)."""
        f = self._offboard
        v = self.vehicle
        if not f:
            return
        if f["position"] or f["velocity"] or f["acceleration"]:
            ts = self._last.get("trajectory_setpoint")
            if ts is None:
                return  # nothing to fly yet: the last setpoint stays
            p, vel, acc = ts["position"], ts["velocity"], ts["acceleration"]
            sp = PositionSetpoint(
                p_ned_m=_vec3(p), v_ned_m_s=_vec3(vel), a_ned_m_s2=_vec3(acc),
                yaw_rad=float(ts["yaw"]),  # type: ignore[arg-type]
                yawspeed_rad_s=float(ts["yawspeed"]),  # type: ignore[arg-type]
            )  # fmt: skip
            v.sp = OffboardSetpoint("position", now_s, position=sp)
        elif f["attitude"]:
            att = self._last.get("vehicle_attitude_setpoint")
            if att is None:
                return  # nothing to fly yet
            q = np.array(att["q_d"], dtype=float)
            n = float(np.linalg.norm(q)) if np.all(np.isfinite(q)) else math.nan
            thrust = -_f(att["thrust_body"][2])  # type: ignore[index]
            if not (math.isfinite(n) and n > 0.5 and math.isfinite(thrust)):
                v.rejected_setpoints += 1
                return
            yaw_ff = _f(att["yaw_sp_move_rate"])
            ff = np.array([0.0, 0.0, yaw_ff if math.isfinite(yaw_ff) else 0.0])
            v.sp = OffboardSetpoint("attitude", now_s, ff, q / n, min(1.0, max(0.0, thrust)))
        elif f["body_rate"]:
            rs = self._last.get("vehicle_rates_setpoint", {})
            _, _, omega = v.attitude()
            rates = np.asarray([_f(rs.get(k, 0.0)) for k in ("roll", "pitch", "yaw")])
            held = ~np.isfinite(rates)
            rates[held] = np.asarray(omega, dtype=float)[held]  # NaN: hold the current rate
            thrust_body = rs.get("thrust_body", (0.0, 0.0, 0.0))
            thrust = -float(thrust_body[2])  # type: ignore[index]
            if not math.isfinite(thrust) or not np.all(np.isfinite(rates)):
                v.rejected_setpoints += 1
                return
            v.sp = OffboardSetpoint("rates", now_s, rates, None, min(1.0, max(0.0, thrust)))
        elif f["thrust_and_torque"]:
            tq = self._last.get("vehicle_torque_setpoint", {}).get("xyz", (0.0, 0.0, 0.0))
            th = self._last.get("vehicle_thrust_setpoint", {}).get("xyz", (0.0, 0.0, 0.0))
            torque = np.array(tq, dtype=float)
            thrust = -float(th[2])  # type: ignore[index]
            if not (np.all(np.isfinite(torque)) and math.isfinite(thrust)):
                v.rejected_setpoints += 1
                return
            v.sp = OffboardSetpoint(
                "actuators", now_s, thrust_norm=min(1.0, max(0.0, thrust)),
                torque_norm_frd=np.clip(torque, -1.0, 1.0),
            )  # fmt: skip
        elif f["direct_actuator"]:
            am = self._last.get("actuator_motors", {}).get("control", (0.0,) * 12)
            n = len(v.physics.rotor_speeds_rad_s)
            motors = np.array(am, dtype=float)[:n]  # type: ignore[call-overload]
            motors = np.where(np.isfinite(motors), np.clip(motors, 0.0, 1.0), math.nan)
            v.sp = OffboardSetpoint("motors", now_s, motor_norm=motors)

    def _on_vision(self, values: dict[str, object], now_s: float) -> None:
        v = self.vehicle
        frame = int(values["pose_frame"])  # type: ignore[call-overload]
        p = np.array(values["position"], dtype=float)
        if frame not in (POSE_FRAME_NED, POSE_FRAME_FRD) or not np.all(np.isfinite(p)):
            v.estimator.rejected += 1
            _bump(
                self.counters.rx_rejected,
                "vision_frame" if np.all(np.isfinite(p)) else "vision_nan",
            )
            return
        sample_us = int(values["timestamp_sample"])  # type: ignore[call-overload]
        var = float(values["position_variance"][0])  # type: ignore[index]
        v.estimator.on_vision(
            now_s,
            p,
            sample_time_s=v.boot_s + sample_us * 1e-6,
            reset_counter=int(values["reset_counter"]),  # type: ignore[call-overload]
            variance_m2=var if math.isfinite(var) and var > 0.0 else math.nan,
        )

    def _on_command(self, values: dict[str, object], now_s: float) -> None:
        v = self.vehicle
        ts, tc = int(values["target_system"]), int(values["target_component"])  # type: ignore[call-overload]
        if ts not in (0, v.sysid) or tc not in (0, v.compid):
            self.counters.not_for_us += 1
            return
        c = int(values["command"])  # type: ignore[call-overload]
        p = [float(values[f"param{i}"]) for i in range(1, 8)]  # type: ignore[arg-type]
        result = RESULT_UNSUPPORTED
        if c in (CMD_ARM_DISARM, CMD_DO_SET_MODE, CMD_NAV_LAND, CMD_NAV_TAKEOFF,
                 CMD_DO_FLIGHTTERMINATION):  # fmt: skip
            result = int(v.handlers.command(_Command(c, *p), now_s))
        elif c == CMD_NAV_RTL:
            result = int(v.request_mode(FlightMode.RTL, now_s))
        elif c == CMD_SET_GPS_GLOBAL_ORIGIN:
            # EKF2::Run: param5 lat, param6 lon (deg), param7 alt (m AMSL); EKF2 answers
            lat, lon, alt = p[4], p[5], p[6]
            if all(map(math.isfinite, (lat, lon, alt))) and abs(lat) <= 90 and abs(lon) <= 180:
                v.set_ekf_origin(lat, lon, alt)
                result = RESULT_ACCEPTED
            else:
                result = RESULT_DENIED
        elif c == CMD_SET_NAV_STATE:
            by_nav = {m.nav_state: m for m in FlightMode}
            mode = by_nav.get(round(p[0])) if math.isfinite(p[0]) else None
            result = (
                RESULT_DENIED
                if mode is None or mode in _NOT_SETTABLE
                else int(v.request_mode(mode, now_s))
            )
        self.publish_ack(c, result, values, now_s)

    # --- publishing ----------------------------------------------------------------------

    def publish_ack(self, command: int, result: int, cmd: dict[str, object], now_s: float) -> None:
        """``Commander::answer_command``: to the command's source."""
        self._put(
            "vehicle_command_ack",
            {
                "timestamp": self.hrt_us(now_s),
                "command": command,
                "result": result,
                "target_system": cmd["source_system"],
                "target_component": cmd["source_component"],
                "from_external": False,
            },
            now_s,
        )

    def _put(self, name: str, values: dict[str, object], now_s: float) -> None:
        payload = self._out_layouts[name].encode(values)
        release = self.faults.route(now_s, "tx")
        if release is None:
            self.counters.tx_dropped += 1
            return
        if release > now_s:
            heapq.heappush(self._tx, (release, next(self._seq), name, payload))
            return
        self._send(name, payload, now_s)

    def _send(self, name: str, payload: bytes, now_s: float) -> None:
        pub = self._publishers.get(name)
        if pub is None:
            return
        self._pub_seq[name] += 1
        att = encode_attachment(self._pub_seq[name], self.hrt_us(now_s), self.config.guid)
        pub.put(payload, attachment=att)
        _bump(self.counters.tx, name)

    def publish_due(self, now_s: float) -> None:
        """(loop thread) Publish what is due at ``now_s``; follow PX4's reboots."""
        v = self.vehicle
        if v.booting:
            if self._declared:
                self._undeclare()  # PX4 rebooting: its session and tokens are gone
                with self._lock:
                    self._rx.clear()
                self._tx.clear()
            return
        if not self._declared:
            if self._param("ZENOH_ENABLE") < 1:
                return  # rcS starts the module only with ZENOH_ENABLE
            self.domain_id = int(self._param("ZENOH_DOMAIN_ID"))
            self._declare()
        if v.boot_count != self._boot_count:
            self._boot_count = v.boot_count
            self._offboard, self._last = {}, {}
        while self._tx and self._tx[0][0] <= now_s:
            _, _, name, payload = heapq.heappop(self._tx)
            self._send(name, payload, now_s)
        check = now_s >= self._next_change_check_s  # commander's 100 Hz loop, not per tick
        if check:
            self._next_change_check_s = now_s + CHANGE_CHECK_PERIOD_S
        for name, rate in self.config.rates_hz.items():
            content = self._content(name, now_s) if check and name in ON_CHANGE else None
            due = self._next_due.get(name, now_s)
            changed = content is not None and content != self._last_content.get(name)
            if now_s < due and not changed:
                continue
            if now_s >= due:  # on schedule; a late tick does not bunch messages up
                nxt = due + 1.0 / rate
                self._next_due[name] = nxt if nxt > now_s else now_s + 1.0 / rate
            if content is not None:
                self._last_content[name] = content
            self._put(name, self._message(name, now_s), now_s)

    def _content(self, name: str, now_s: float) -> tuple[Any, ...]:
        """What a change of triggers a publication of the on-change topics."""
        v = self.vehicle
        if name == "vehicle_status":
            return (v.armed, v.mode, v.user_mode, bool(v.failsafe_cause), v.gcs_lost)
        if name == "vehicle_land_detected":
            ld = v.land_detector
            return (ld.landed, ld.maybe_landed, ld.ground_contact)
        return (int(v.available(now_s).value), v.gcs_lost)

    def _message(self, name: str, now_s: float) -> dict[str, object]:
        v = self.vehicle
        us = self.hrt_us(now_s)
        df = v.telemetry.data_faults
        R, q, _ = v.attitude()
        est = v.estimate
        if name in ("vehicle_odometry", "vehicle_local_position"):
            stamp, pv = df.apply(
                "local_position", name, now_s, us * 1e-6, (*est.p_ned_m, *est.v_ned_m_s)
            )
            p, vel, us_p = pv[:3], pv[3:], max(0, int(stamp * 1e6))
            if name == "vehicle_odometry":
                var_p = 1e-4 if est.fusing_vision else (0.0 if est.source == "truth" else 1.0)
                return {
                    "timestamp": us_p, "timestamp_sample": us_p,
                    "pose_frame": POSE_FRAME_NED, "position": p, "q": tuple(map(float, q)),
                    "velocity_frame": 1, "velocity": vel,
                    "angular_velocity": tuple(map(float, v.gyro_frd_rad_s)),
                    "position_variance": (var_p,) * 3, "orientation_variance": (1e-4,) * 3,
                    "velocity_variance": (1e-3,) * 3, "reset_counter": est.reset_counter & 0xFF,
                    "quality": 0,
                }  # fmt: skip
            _, _, yaw = euler_zyx_from_R(R)
            a = v.physics.state.a_enu_m_s2
            origin = v.ekf_origin
            eph = 0.01 if est.fusing_vision else 1.0
            return {
                "timestamp": us_p, "timestamp_sample": us_p,
                "xy_valid": est.valid, "z_valid": est.valid, "v_xy_valid": est.valid,
                "v_z_valid": est.valid, "x": p[0], "y": p[1], "z": p[2], "vx": vel[0],
                "vy": vel[1], "vz": vel[2], "z_deriv": vel[2],
                "ax": float(a[1]), "ay": float(a[0]), "az": -float(a[2]),
                "heading": float(yaw), "heading_good_for_control": True,
                "xy_reset_counter": est.reset_counter & 0xFF,
                "z_reset_counter": est.reset_counter & 0xFF,
                "xy_global": origin is not None, "z_global": origin is not None,
                "ref_timestamp": 0 if origin is None else us,
                "ref_lat": 0.0 if origin is None else origin[0],
                "ref_lon": 0.0 if origin is None else origin[1],
                "ref_alt": 0.0 if origin is None else origin[2],
                "eph": eph, "epv": eph,
                "evh": 0.03, "evv": 0.03, "dead_reckoning": est.source == "dead_reckoning",
                "vxy_max": math.inf, "vz_max": math.inf, "hagl_min": math.inf,
                "hagl_max_z": math.inf, "hagl_max_xy": math.inf,
            }  # fmt: skip
        if name == "vehicle_attitude":
            stamp, qv = df.apply("attitude", name, now_s, us * 1e-6, tuple(map(float, q)))
            t_us = max(0, int(stamp * 1e6))
            return {"timestamp": t_us, "timestamp_sample": t_us, "q": qv,
                    "delta_q_reset": (0.0,) * 4, "quat_reset_counter": 0}  # fmt: skip
        if name == "sensor_combined":
            acc, gyro = v.telemetry._imu_frd(now_s)
            stamp, ag = df.apply("imu", name, now_s, us * 1e-6, (*acc, *gyro))
            return {
                "timestamp": max(0, int(stamp * 1e6)), "gyro_rad": ag[3:],
                "gyro_integral_dt": 5000, "accelerometer_timestamp_relative": 0,
                "accelerometer_m_s2": ag[:3], "accelerometer_integral_dt": 5000,
                "accel_calibration_count": 1, "gyro_calibration_count": 1,
            }  # fmt: skip
        if name == "vehicle_status":
            return self._status(us, now_s)
        if name == "vehicle_land_detected":
            ld = v.land_detector
            return {
                "timestamp": us, "ground_contact": ld.ground_contact,
                "maybe_landed": ld.maybe_landed, "landed": ld.landed, "at_rest": ld.landed,
                "has_low_throttle": ld.landed, "close_to_ground_or_skipped_check": True,
            }  # fmt: skip
        if name == "failsafe_flags":
            return self._failsafe_flags(us, now_s)
        ts = v.timesync
        return {
            "timestamp": us, "source_protocol": 1, "remote_timestamp": 0,
            "observed_offset": int(ts.offset_us), "estimated_offset": int(ts.offset_us),
            "round_trip_time": 0,
        }  # fmt: skip

    def _status(self, us: int, now_s: float) -> dict[str, object]:
        v = self.vehicle
        armed = bool(v.armed)
        return {
            "timestamp": us,
            "armed_time": self.hrt_us(v.arm_time_s) if armed else 0,
            "takeoff_time": 0,
            "arming_state": ARMING_STATE_ARMED if armed else ARMING_STATE_DISARMED,
            "latest_arming_reason": 4, "latest_disarming_reason": 0,
            "nav_state_timestamp": us, "nav_state_user_intention": v.user_mode.nav_state,
            "nav_state": v.mode.nav_state, "nav_state_display": v.mode.nav_state,
            "accepts_offboard_setpoints": True,
            "valid_nav_states_mask": _mask(FlightMode),
            "can_set_nav_states_mask": _mask(m for m in FlightMode if m not in _NOT_SETTABLE),
            "vehicle_type": 1, "failsafe": bool(v.failsafe_cause),
            "gcs_connection_lost": bool(v.gcs_lost), "system_type": 2,
            "system_id": v.sysid, "component_id": v.compid, "safety_off": True,
            "power_input_valid": True,
            "pre_flight_checks_pass": not armed and not v.prearm_failures(now_s),
        }  # fmt: skip

    def _failsafe_flags(self, us: int, now_s: float) -> dict[str, object]:
        v = self.vehicle
        have = v.available(now_s)
        R = mreq.Req
        out: dict[str, object] = {"timestamp": us}
        for field_name, req in (
            ("angular_velocity", R.ANGULAR_VELOCITY), ("attitude", R.ATTITUDE),
            ("local_alt", R.LOCAL_ALT), ("local_position", R.LOCAL_POSITION),
            ("local_position_relaxed", R.LOCAL_POSITION_RELAXED),
            ("global_position", R.GLOBAL_POSITION), ("offboard_signal", R.OFFBOARD_SIGNAL),
            ("home_position", R.HOME_POSITION), ("manual_control", R.MANUAL_CONTROL),
        ):  # fmt: skip
            out[f"mode_req_{field_name}"] = _mask(
                m for m, need in mreq.REQUIREMENTS.items() if need & req
            )
        out.update(
            angular_velocity_invalid=not (have & R.ANGULAR_VELOCITY),
            attitude_invalid=not (have & R.ATTITUDE),
            local_altitude_invalid=not (have & R.LOCAL_ALT),
            local_position_invalid=not (have & R.LOCAL_POSITION),
            local_position_invalid_relaxed=not (have & R.LOCAL_POSITION_RELAXED),
            local_velocity_invalid=not (have & R.LOCAL_POSITION),
            global_position_invalid=not (have & R.GLOBAL_POSITION),
            global_position_invalid_relaxed=not (have & R.GLOBAL_POSITION),
            offboard_control_signal_lost=not (have & R.OFFBOARD_SIGNAL),
            home_position_invalid=not (have & R.HOME_POSITION),
            manual_control_signal_lost=True,
            gcs_connection_lost=bool(v.gcs_lost),
        )
        return out

    def snapshot(self) -> dict[str, Any]:
        """The counters, copied (the loop thread, or after it stopped:
        :meth:`Autopilot.zenoh_counters` asks the loop)."""
        c = self.counters
        with self._lock:
            return {
                "rx": dict(c.rx), "tx": dict(c.tx), "rx_rejected": dict(c.rx_rejected),
                "ignored": dict(c.ignored), "not_for_us": c.not_for_us,
                "rx_dropped": c.rx_dropped, "tx_dropped": c.tx_dropped,
                "declared": self.declared, "zid": self.zid,
            }  # fmt: skip


def _f(x: object) -> float:
    return float(x)  # type: ignore[arg-type]


def _vec3(x: object) -> tuple[float, float, float]:
    a, b, c = (float(v) for v in x)  # type: ignore[attr-defined]
    return (a, b, c)


def _mask(modes: Any) -> int:
    out = 0
    for m in modes:
        out |= 1 << m.nav_state
    return out
