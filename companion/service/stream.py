"""The setpoint stream (pure): one control tick's setpoint, from command to the PX4 link.

The flight director says what to stream (:meth:`SetpointStream.fly`: the controller flies;
:meth:`collective`: idle before take-off, the spool-down after touchdown); this class
computes the command (:class:`companion.pipeline.ControlPipeline`, SI, paper frames),
turns it into PX4's setpoint (:class:`companion.io.px4.Px4Boundary`), checks it
(:class:`companion.service.safety.OutputGuard`) and hands it to ``send`` (the PX4 link
behind the setpoint watchdog's gate), logging ``/reference`` and ``/command``
(:class:`companion.records.ReferenceRecord`, :class:`~companion.records.CommandRecord`).

On a slow link the rates path sends attitude setpoints instead (PX4 closes attitude and
rates on board) and the controller runs ``slow_link_predict_s`` ahead with its
disturbance estimate held (``[control] slow_link_*``, fault row 12).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from companion.io.px4 import Px4Boundary, Setpoint
from companion.pipeline import ControlPipeline, ControlStep
from companion.records import CommandRecord, LogRecord, ReferenceRecord
from companion.service.config import ServiceConfig
from companion.service.safety import OutputGuard, Persist
from companion.types import AttitudeThrustCommand, ControlCommand, VehicleState


class SetpointStream:
    """Computes, checks and sends the setpoints of one vehicle (module docstring)."""

    def __init__(
        self,
        cfg: ServiceConfig,
        pipeline: ControlPipeline,
        send: Callable[[Setpoint], bool],
        record: Callable[[LogRecord], None],
        counters: dict[str, Any],
    ) -> None:
        self.cfg = cfg
        self.pipeline = pipeline
        self.guard = OutputGuard(cfg.safety)
        self.boundary = Px4Boundary(cfg.vehicle, motors=cfg.control.command_path == "motors")
        self._send = send
        self._record = record  # into the flight log
        self._counters = counters
        self.last_step: ControlStep | None = None  # the controller's last step
        self.last_setpoint: Setpoint | None = None  # the last setpoint sent
        #: the controller's last collective thrust (N): the spool-down starts from it
        self.last_thrust_N = 0.0

    def fly(
        self,
        now: float,
        est: VehicleState,
        *,
        on_ground: bool,
        slow_link: bool,
        estimate_at: Callable[[float], VehicleState | None],
        attitude_setpoints: bool = False,
    ) -> None:
        """The controller's setpoint (``on_ground``: near the ground in take-off or landing,
        the disturbance observer holds).

        ``slow_link`` (rates path): attitude setpoints computed ``slow_link_predict_s``
        ahead, the disturbance observer held (PX4's slower loop is not learnt as a
        disturbance). ``attitude_setpoints`` (PX4's IMU bad, either path): attitude
        setpoints for now, PX4 closing attitude on its own sensors. On the rates path the
        observer holds: what it learnt with PX4's rate loop under it stays true (fault row
        26 holds a frozen-IMU hover to 0.6-2.4 cm). On the actuator path it adapts: it had
        learnt the steady attitude offset of our own torque loop, which PX4 does not have,
        and held it drifted a hover 55 cm in 3 s; adapting, 17 cm and back under 10 cm (a
        frozen IMU, measured on the full stack; blind on the frozen IMU instead, 105 cm in
        4 s)."""
        rates = self.cfg.control.command_path == "rates"
        if (slow_link and rates) or attitude_setpoints:
            # on a slow link PX4's loop lags by the link: look ahead by it
            t_c = now + self.cfg.control.slow_link_predict_s if slow_link and rates else now
            step = self.pipeline.control_step(
                t_c, on_ground=on_ground, state=estimate_at(t_c) or est, hold_observer=rates
            )
            command: ControlCommand = AttitudeThrustCommand(
                step.output.R_ref_enu_flu, step.output.thrust_N
            )
        else:
            step = self.pipeline.control_step(now, on_ground=on_ground, state=est)
            command = step.command
        self.last_step = step
        self.last_thrust_N = step.output.thrust_N
        r = step.reference
        rec = ReferenceRecord(
            t_s=now,
            p_enu_m=r.p_enu_m,
            v_enu_m_s=r.v_enu_m_s,
            a_enu_m_s2=r.a_enu_m_s2,
            j_enu_m_s3=r.j_enu_m_s3,
            yaw_enu_rad=r.yaw_enu_rad,
        )
        self._record(rec)
        self._out(now, command, in_flight=True)

    def collective(self, now: float, thrust_N: float, *, in_flight: bool = False) -> None:
        """Collective thrust only, no torque or rate (on the ground; ``in_flight``: no
        estimate to fly on, the output guard's in-flight limits apply)."""
        self._out(now, self.pipeline.collective_command(thrust_N), in_flight=in_flight)

    def _out(self, now: float, command: ControlCommand, *, in_flight: bool) -> None:
        raw = self.boundary.setpoint(command)
        sp = self.guard.guard(raw, in_flight=in_flight)
        sent = False
        if sp is None:
            self._counters["setpoints_nonfinite"] += 1
        elif self._send(sp):
            sent = True
            self.last_setpoint = sp
        else:
            self._counters["setpoints_gated"] += 1
        out = raw if sp is None else sp
        rec = CommandRecord(
            t_s=now,
            path=self.cfg.control.command_path,
            sent=sent,
            omega_sp_frd_rad_s=out.omega_frd_rad_s,
            thrust_norm=out.thrust_norm,
            torque_norm_frd=out.torque_norm_frd,
        )
        self._record(rec)


class SlowLinkSwitch:
    """When the rates path goes to attitude setpoints: the MAVLink round trip (TIMESYNC, or
    twice PX4's IMU lateness) above ``rtt_s`` for :data:`ON_S` (before the delayed attitude
    loop starts to oscillate); back to rates after :data:`OFF_S` below half of it."""

    ON_S = 0.1
    OFF_S = 2.0

    def __init__(self, rtt_s: float) -> None:
        self.rtt_s = rtt_s  # 0 disables the switch
        self.slow = False
        self._above = Persist()
        self._below = Persist()

    def update(self, delay_s: float, now: float) -> bool:
        """One measurement; returns whether :attr:`slow` changed."""
        if self.rtt_s <= 0.0:
            return False
        if not self.slow:
            if self._above.update(delay_s > self.rtt_s, now) < self.ON_S:
                return False
            self.slow, self._below = True, Persist()  # each switch times afresh
            return True
        if self._below.update(delay_s < 0.5 * self.rtt_s, now) < self.OFF_S:
            return False
        self.slow, self._above = False, Persist()
        return True
