"""Setpoints, mocap poses and commands to PX4's Zenoh bridge: one rmw_zenoh publisher per
``/fmu/in/*`` topic (:class:`companion.io.rmw_session.RmwNode`: the data key PX4's module
subscribes, :func:`companion.io.px4_zenoh.data_key`'s form, with the type hash of the
px4_msgs release/1.18 layout, a liveliness token and rmw_zenoh's attachment, which PX4
does not read), payloads CDR-encoded by :mod:`companion.io.px4_msgs`.

Each setpoint goes out as its ``offboard_control_mode`` (the flag of its command path: PX4
engages and keeps Offboard on it, ``COM_OF_LOSS_T``) followed by its messages
(:func:`companion.io.px4link.zenoh_map.setpoint_messages`), fire and forget: a ``put`` on
the loop, nothing waits for PX4. Nothing re-sends a setpoint here (MAVSDK's offboard
plugin re-sends its last one at 20 Hz; PX4's bridge has no such thing): when the service
stops sending, PX4 sees the offboard signal stop. Setpoints and mocap use congestion
control DROP (a stale setpoint is worth less than none, and a slow link never blocks the
loop), commands BLOCK (a command must not be lost to a full queue).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping

import zenoh

from companion.io.px4 import Setpoint
from companion.io.px4_msgs import layout, ros_type
from companion.io.px4_zenoh import type_hash
from companion.io.px4link import zenoh_map as zm
from companion.io.px4link.zenoh_map import UnsupportedSetpoint
from companion.io.rmw_session import RmwNode, RmwPublisher
from companion.io.rmw_zenoh import Qos
from companion.types import MocapSample

log = logging.getLogger(__name__)

#: failed sends logged per counter (then only counted)
LOGGED_ERRORS = 5


class Counts:
    """Sends of one kind that went and that raised (the first few failures logged)."""

    def __init__(self, failure: str) -> None:
        self.failure = failure
        self.sent = 0
        self.errors = 0

    def failed(self, exc: Exception) -> bool:
        self.errors += 1
        if self.errors <= LOGGED_ERRORS:
            log.warning("%s: %s", self.failure, exc)
        return False


class ZenohSender:
    """The publishers of the ``/fmu/in/*`` topics the link uses, on ``node``."""

    def __init__(self, node: RmwNode, namespace: str) -> None:
        self._pubs: dict[str, RmwPublisher] = {}
        self._encode: dict[str, Callable[[Mapping[str, object]], bytes]] = {}
        for topic, type_name in zm.PUBLISHED:
            command = topic == zm.VEHICLE_COMMAND[0]
            cc = zenoh.CongestionControl.BLOCK if command else zenoh.CongestionControl.DROP
            self._pubs[topic] = node.publisher(
                zm.namespaced(topic, namespace),
                ros_type(type_name),
                type_hash(type_name),
                qos=Qos(depth=10),
                congestion_control=cc,
            )
            self._encode[topic] = layout(type_name).encode
        self.setpoints = Counts("setpoint not sent")
        self.mocap = Counts("mocap not forwarded")
        self.unsupported = 0  # setpoints of a kind this link does not carry
        #: the last setpoint's kind that went (offboard start needs one)
        self.last_kind: str | None = None

    def put(self, topic: str, fields: Mapping[str, object]) -> None:
        """Encode and publish one message (raises what the codec or Zenoh raise)."""
        self._pubs[topic].put(self._encode[topic](fields))

    def send(self, sp: Setpoint, t_us: int) -> bool:
        """One setpoint with its ``offboard_control_mode``; ``False`` when it could not go."""
        try:
            messages = zm.setpoint_messages(sp, t_us)
        except UnsupportedSetpoint as exc:
            self.unsupported += 1
            return self.setpoints.failed(exc)
        try:
            self.put(zm.OFFBOARD_CONTROL_MODE[0], zm.offboard_control_mode(sp.kind, t_us))
            for (topic, _type), fields in messages:
                self.put(topic, fields)
        except Exception as exc:
            return self.setpoints.failed(exc)
        self.setpoints.sent += 1
        self.last_kind = sp.kind.value
        return True

    def send_mocap(self, sample: MocapSample, t_sample_px4_us: int, reset_counter: int) -> bool:
        """One pose as ``vehicle_visual_odometry``; ``False`` when it could not go."""
        try:
            self.put(
                zm.VEHICLE_VISUAL_ODOMETRY[0],
                zm.visual_odometry(sample, t_sample_px4_us, reset_counter),
            )
        except Exception as exc:
            return self.mocap.failed(exc)
        self.mocap.sent += 1
        return True

    def send_command(self, fields: Mapping[str, object]) -> None:
        """One ``vehicle_command`` (raises when it could not go)."""
        self.put(zm.VEHICLE_COMMAND[0], fields)
