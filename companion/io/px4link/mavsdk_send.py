"""Setpoints and mocap poses to PX4 through MAVSDK's sync API: fire-and-forget sends
called directly on the loop (26 us; why the sync API: :mod:`companion.io.px4link`).

One command path each (:class:`companion.io.px4.SetpointKind`): rates and attitude through
the Offboard plugin (SET_ATTITUDE_TARGET), actuators through MavlinkDirect and Offboard
(:meth:`SetpointSender.actuators`); mocap as VISION_POSITION_ESTIMATE or ODOMETRY through
the Mocap plugin. Every conversion of frames and units is done before, by
:mod:`companion.io.px4`; a send that raises is counted in one place (:class:`SendCounts`).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Mapping

from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
from mavsdk.plugins.mocap import (
    AngleBody,
    AngularVelocityBody,
    Covariance,
    Mocap,
    Odometry,
    PositionBody,
    Quaternion,
    SpeedBody,
    VisionPositionEstimate,
)
from mavsdk.plugins.offboard import (
    ActuatorControl,
    ActuatorControlGroup,
    Attitude,
    AttitudeRate,
    Offboard,
)

from companion.io import px4
from companion.io.px4 import Setpoint, SetpointKind
from companion.types import MocapSample

log = logging.getLogger(__name__)

#: failed sends logged per counter (then only counted)
LOGGED_ERRORS = 5


def mavlink_message(
    name: str, target_system: int, target_component: int, fields: Mapping[str, object]
) -> MavlinkMessage:
    """A MAVLink message for MavlinkDirect (from this system and component: MAVSDK's)."""
    return MavlinkMessage(name, 0, 0, target_system, target_component, json.dumps(fields))


class SendCounts:
    """Sends of one kind that went and that raised (the first few failures logged)."""

    def __init__(self, failure: str) -> None:
        self.failure = failure  # the log line's start, e.g. "setpoint not sent"
        self.sent = 0
        self.errors = 0

    def attempt(self, send: Callable[[], object], failure: str | None = None) -> bool:
        """Call ``send``; ``False`` (counted, logged) when it raised."""
        try:
            send()
        except Exception as exc:
            self.errors += 1
            if self.errors <= LOGGED_ERRORS:
                log.warning("%s: %s", failure or self.failure, exc)
            return False
        return True

    def send(self, send: Callable[[], object]) -> bool:
        """:meth:`attempt`, counted as sent when it went."""
        ok = self.attempt(send)
        if ok:
            self.sent += 1
        return ok


class SetpointSender:
    """Offboard setpoints of every command path to one autopilot."""

    def __init__(self, offboard: Offboard, direct: MavlinkDirect, target_system: int) -> None:
        self.offboard = offboard
        self.direct = direct
        self.target_system = target_system
        self.counts = SendCounts("setpoint not sent")

    def send(self, sp: Setpoint) -> bool:
        """One setpoint (fire and forget); ``False`` when it could not go."""
        if sp.kind is SetpointKind.RATES:
            return self.rates(sp)
        if sp.kind is SetpointKind.ATTITUDE:
            return self.attitude(sp)
        return self.actuators(sp)

    def rates(self, sp: Setpoint) -> bool:
        """Body rates + normalised thrust: SET_ATTITUDE_TARGET (type_mask 128)."""
        rate = AttitudeRate(*px4.attitude_rate_deg(sp))
        return self.counts.send(lambda: self.offboard.set_attitude_rate(rate))

    def attitude(self, sp: Setpoint) -> bool:
        """Attitude + normalised thrust: SET_ATTITUDE_TARGET with the body rates ignored;
        PX4 closes the attitude and rate loops on board (the service's degraded mode on a
        slow link, see ``[control] slow_link_*``)."""
        att = Attitude(*px4.attitude_deg(sp))
        return self.counts.send(lambda: self.offboard.set_attitude(att))

    def actuators(self, sp: Setpoint) -> bool:
        """SET_ACTUATOR_CONTROL_TARGET, group 0, as PX4 1.13 reads it: normalised roll,
        pitch, yaw torque (FRD) and thrust into its mixer. PX4 <= 1.13 only (the service
        refuses the path at start on a newer PX4: :func:`px4.actuator_path_refusal`).

        MAVSDK 4.1's ``offboard.set_actuator_control`` does not send at once: it only
        (re)starts its 20 Hz re-send timer, so at 100 Hz nothing would ever leave
        (measured in tests/integration/test_autopilot_flight.py). Each setpoint therefore
        goes out at once through the MavlinkDirect plugin, *and* is handed to the offboard
        plugin, so that ``offboard.start`` finds a setpoint and MAVSDK's re-sending (the
        behaviour the setpoint watchdog guards against) carries the latest value.
        """
        values = [float(x) for x in sp.torque_norm_frd] + [float(sp.thrust_norm)]
        n = len(values)
        ac = ActuatorControl(
            [
                ActuatorControlGroup(values + [math.nan] * (8 - n)),
                ActuatorControlGroup([math.nan] * 8),
            ]
        )
        msg = mavlink_message(
            "SET_ACTUATOR_CONTROL_TARGET",
            self.target_system,
            1,
            {
                "time_usec": 0,
                "group_mlx": 0,
                "target_system": self.target_system,
                "target_component": 1,
                "controls": values + [0.0] * (8 - n),
            },
        )
        ok = self.counts.send(lambda: self.offboard.set_actuator_control(ac))
        sent = self.counts.attempt(
            lambda: self.direct.send_message(msg), "actuator setpoint not sent"
        )
        return ok and sent


class MocapForwarder:
    """Mocap poses to PX4 (world NED / body FRD) as ``[mavlink] mocap_forward`` says:
    ``vision_position_estimate``, ``odometry`` or ``off``."""

    def __init__(self, mocap: Mocap, mode: str) -> None:
        self.mocap = mocap
        self.mode = mode
        self.counts = SendCounts("mocap not forwarded")

    def send(self, sample: MocapSample, reset_counter: int) -> bool:
        """Forward one pose; ``False`` when off or when it could not go. ``reset_counter``
        (0-255) changes when the vision frame jumped (the estimator reset to a pose)."""
        if self.mode == "off":
            return False
        if self.mode == "odometry":
            return self.counts.send(
                lambda: self.mocap.set_odometry(self._odometry(sample, reset_counter))
            )
        return self.counts.send(
            lambda: self.mocap.set_vision_position_estimate(self._vision(sample, reset_counter))
        )

    @staticmethod
    def _odometry(sample: MocapSample, reset_counter: int) -> Odometry:
        p_ned, q_ned_frd = px4.odometry_pose_ned(sample)
        nan = math.nan
        return Odometry(
            int(sample.t_s * 1e6),
            Odometry.MavFrame.MOCAP_NED,
            PositionBody(float(p_ned[0]), float(p_ned[1]), float(p_ned[2])),
            Quaternion(*map(float, q_ned_frd)),
            SpeedBody(nan, nan, nan),
            AngularVelocityBody(nan, nan, nan),
            Covariance([nan]),
            Covariance([nan]),
            reset_counter,
            Odometry.MavEstimatorType.MOCAP,
            100,
        )

    @staticmethod
    def _vision(sample: MocapSample, reset_counter: int) -> VisionPositionEstimate:
        p_ned, (roll, pitch, yaw) = px4.vision_pose_ned(sample)
        return VisionPositionEstimate(
            int(sample.t_s * 1e6),
            PositionBody(float(p_ned[0]), float(p_ned[1]), float(p_ned[2])),
            AngleBody(roll, pitch, yaw),
            Covariance([math.nan]),
            reset_counter,
        )
