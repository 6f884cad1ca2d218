"""What the flight director asks of PX4, run against the PX4 link: its actions and PX4's set-up.

The director decides (:class:`companion.service.director.context.Px4Action`); this module
carries each action out as its own short asyncio task through the link's protocol
(:class:`companion.io.px4link.protocol.Px4Link`) and tells the director how it went
(``action_done`` / ``action_failed``). The PX4 set-up (EKF origin, parameter check) runs
after each connection and after PX4 restarts (the director's ``REQUEST_RATES``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Protocol

from companion.io.px4link.protocol import CommandFailed, FlightMode, Px4Link
from companion.px4_params import Px4Context, refusal
from companion.service.config import ServiceConfig
from companion.service.director.context import Px4Action
from companion.service.events import EventLog

log = logging.getLogger("companion.service")


class ActionListener(Protocol):
    """Who hears how an action went (the flight director)."""

    def action_done(self, action: Px4Action, now: float) -> None: ...
    def action_failed(self, action: Px4Action, error: str, now: float) -> None: ...


class Px4Actions:
    """Runs the director's PX4 actions and PX4's set-up (see the module docstring)."""

    def __init__(
        self,
        cfg: ServiceConfig,
        link: Px4Link,
        events: EventLog,
        spawn: Callable[[str, Callable[[], Awaitable[None]]], None],
    ) -> None:
        self.cfg = cfg
        self.link = link
        self.events = events
        self.spawn = spawn  # a supervised task of the service's
        self.listener: ActionListener | None = None  # set once the director exists
        self.running: set[asyncio.Task[None]] = set()

    def act(self, action: Px4Action) -> None:
        """Run ``action`` against PX4 as its own short task; the listener hears the result."""
        t = asyncio.ensure_future(self.run(action))
        self.running.add(t)
        t.add_done_callback(self.running.discard)

    async def run(self, action: Px4Action) -> None:
        link = self.link
        try:
            if action is Px4Action.ARM:
                if link.flight_mode not in (FlightMode.HOLD, None):
                    # PX4 arms in its current mode and checks that mode's needs (modeCheck.cpp):
                    # after a flight it is back in the last one (UserModeIntention::onDisarm),
                    # e.g. Offboard, which needs a fresh setpoint. Hold first (accepted when
                    # disarmed); if it is refused, arming says why
                    with contextlib.suppress(CommandFailed):
                        await link.hold()
                await link.arm()
            elif action is Px4Action.DISARM:
                await link.disarm()
            elif action is Px4Action.KILL:
                await link.kill()
            elif action is Px4Action.OFFBOARD_START:
                await link.offboard_start()
            elif action is Px4Action.HOLD:
                try:
                    await link.offboard_stop()  # stops MAVSDK's re-sending, PX4 -> Hold
                except CommandFailed:
                    await link.hold()
            elif action is Px4Action.LAND:
                await link.land()
            elif action is Px4Action.STOP_RESENDING:
                # MAVSDK stops re-sending at once; its Hold request fails while the link is
                # down (the director asks Land until PX4 flies it)
                with contextlib.suppress(CommandFailed):
                    await link.offboard_stop()
            elif action is Px4Action.REQUEST_RATES:
                await link.request_rates()
                # a rebooted PX4 lost its EKF origin and may have new parameters
                self.spawn("px4_setup", self.px4_setup)
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            if not isinstance(exc, CommandFailed):
                log.exception("action %s", action.value)
            why = str(exc) if isinstance(exc, CommandFailed) else f"{type(exc).__name__}: {exc}"
            if self.listener is not None:
                self.listener.action_failed(action, why, time.monotonic())
        else:
            if self.listener is not None:
                self.listener.action_done(action, time.monotonic())

    async def px4_setup(self) -> None:
        """Set PX4's EKF global origin (so that Hold can run: it needs a global position)
        and check PX4's parameters (:mod:`companion.px4_params`); a dangerous one that is
        wrong refuses takeoff (``mavlink.px4_param_check = "refuse"``), naming it."""
        m, link, told = self.cfg.mavlink, self.link, self.cfg.vehicle
        want = (m.ekf_origin_lat_deg, m.ekf_origin_lon_deg, m.ekf_origin_alt_m)
        link.ekf_origin = None
        if not link.px4_refusal:
            link.px4_refusal = "PX4 set-up running (EKF origin, parameters)"
        origin_problem = ""
        for _ in range(5):
            link.send_ekf_origin(*want)
            await asyncio.sleep(0.3)  # PX4 answers at once (mavlink_receiver)
            if _same_origin(link.ekf_origin, want):
                self.events.add(
                    "px4", f"EKF origin set ({want[0]:.6f}, {want[1]:.6f}, {want[2]:g} m): "
                    "Hold is available", time.monotonic(),
                )  # fmt: skip
                break
        else:
            origin_problem = (
                "PX4 did not confirm the EKF origin (no GPS_GLOBAL_ORIGIN): it arms in Hold, "
                "which needs a global position"
            )
            self.events.add("px4", origin_problem, time.monotonic())
        ctx = Px4Context(
            mavlink_instance=m.px4_instance,
            hover_thrust_norm=told.thrust_curve.normalised_from_newtons(told.weight_N),
            ev_delay_ms=m.px4_ev_delay_ms,
            has_rc=m.px4_has_rc,
            px4_version=link.autopilot_version,  # the release's parameters (AUTOPILOT_VERSION)
            link=self.cfg.px4.link,
            zenoh_domain_id=self.cfg.px4.zenoh_domain_id,
        )
        loop = asyncio.get_running_loop()
        try:
            findings = await loop.run_in_executor(None, link.read_px4_params, ctx)
        except CommandFailed as exc:  # no parameter link (PX4's Zenoh bridge without MAVLink)
            self.events.add("px4", str(exc), time.monotonic())
            why = str(exc) if m.px4_param_check == "refuse" else ""
            link.px4_refusal = "; ".join(x for x in (origin_problem, why) if x)
            return
        link.px4_findings = findings
        for f in findings:
            if f.name == "COM_OF_LOSS_T" and f.value is not None and f.value > 0:
                link.of_loss_timeout_s = f.value
        bad = [f for f in findings if not f.ok]
        for f in bad:
            self.events.add("px4", "parameter " + f.line(), time.monotonic())
        why = refusal(findings) if m.px4_param_check == "refuse" else ""
        link.px4_refusal = "; ".join(x for x in (origin_problem, why) if x)
        if not bad:
            self.events.add("px4", f"{len(findings)} PX4 parameters as needed", time.monotonic())


def _same_origin(got: tuple[float, float, float] | None, want: tuple[float, float, float]) -> bool:
    if got is None:
        return False
    return abs(got[0] - want[0]) < 1e-6 and abs(got[1] - want[1]) < 1e-6
