"""The exits of a flight (pure): PX4 Hold, PX4 Land, and PX4's own failsafe.

* :class:`Px4Hold` (PX4_HOLD) -- the service commanded PX4 Hold (abort, the setpoint
  watchdog, a task failure, safety); after ``safety.hold_before_land_s`` it commands Land;
* :class:`Px4Land` (PX4_LAND) -- the service commanded PX4 Land; it waits for the disarm;
* :class:`VehicleFailsafe` (VEHICLE_FAILSAFE) -- PX4 left offboard on its own, or was
  silent longer than its offboard-loss timeout: never re-engage, ask Land until PX4 flies
  it (after its own failsafe or a silence).
"""

from __future__ import annotations

import math

from companion.service.director.context import Behaviour, Flight, Px4Action
from companion.service.lifecycle import State

#: PX4 modes a pilot selects (RC or a ground station's stick mode): never overridden
PILOT_MODES = frozenset({"POSCTL", "ALTCTL", "STABILIZED", "MANUAL", "ACRO", "RATTITUDE"})
#: PX4 modes its own failsafes choose once ``companion px4 apply`` set the parameters
#: (COM_OBL_RC_ACT = 4 Land; Descend is reported as Land); Return only by a fallback
PX4_FAILSAFE_MODES = frozenset({"LAND", "RETURN_TO_LAUNCH"})
FAILSAFE_LAND_RETRY_S = 1.0  # Land is asked again this often until PX4 flies it


class Px4Land(Behaviour):
    """PX4_LAND: PX4 lands; the disarm ends it (the director's disarm check)."""

    def land(self, reason: str, now: float) -> None:
        """PX4 Land now (from any state that may go there)."""
        lc = self.f.lifecycle
        if lc.state in (State.PX4_LAND, State.KILLED) or not lc.can_go(State.PX4_LAND):
            return
        self.f.go(State.PX4_LAND, now, reason)
        self.f.act(Px4Action.LAND)


class Px4Hold(Behaviour):
    """PX4_HOLD: PX4 holds; Land follows after ``hold_before_land_s`` unless the hold was
    the setpoint watchdog's with ``safety.watchdog_then_land`` off."""

    def __init__(self, f: Flight, land: Px4Land) -> None:
        super().__init__(f)
        self._land = land
        self.land_after_hold = True

    def abort(self, reason: str, now: float) -> None:
        """PX4 Hold now, PX4 Land after ``hold_before_land_s`` (abort, safety, failures)."""
        lc = self.f.lifecycle
        if lc.state in (State.PX4_HOLD, State.PX4_LAND, State.KILLED) or not lc.armed:
            return
        self.hold(now, reason, land_after=True)
        self.f.act(Px4Action.HOLD)

    def hold(self, t_s: float, reason: str, *, land_after: bool | None) -> None:
        """Enter PX4_HOLD at ``t_s`` (Hold commanded then, by the caller or the watchdog);
        ``land_after`` None: as the last hold had it (the service stopping: the runtime
        commands Land itself)."""
        if land_after is not None:
            self.land_after_hold = land_after
        self.f.go(State.PX4_HOLD, t_s, reason)

    def tick(self, now: float) -> None:
        hold_s = self.f.cfg.safety.hold_before_land_s
        if self.land_after_hold and self.f.time_in_state(now) >= hold_s:
            self._land.land("hold time over", now)


class VehicleFailsafe(Behaviour):
    """VEHICLE_FAILSAFE: PX4 left offboard (its failsafe, a pilot, a reboot), or was silent
    longer than its offboard-loss timeout: never re-engage.

    PX4 v1.15 goes *back* to Offboard by itself as soon as setpoints arrive again (the
    offboard-loss fallback clears with its condition, failsafe.cpp), and MAVSDK keeps
    re-sending the last setpoint until it sees PX4 out of Offboard: a link that comes
    back would fly that stale setpoint. So after PX4's own failsafe (Land, Return) or
    a silence, the service stops MAVSDK's re-sending and asks PX4 for Land until PX4
    flies it: Land becomes the user's intention, which setpoints cannot override. A
    pilot's mode (Position, Altitude, ...) is left alone."""

    def __init__(self, f: Flight) -> None:
        super().__init__(f)
        #: Land is asked until PX4 flies it (after PX4's own failsafe or a PX4 silence)
        self.asking_land = False
        self._land_at = math.inf  # when to ask Land (again)
        self._land_ok = False  # PX4 accepted Land (and shows it)

    def enter(
        self, reason: str, now: float, *, px4_mode: str | None = None, px4_silent: bool = False
    ) -> None:
        f = self.f
        if f.lifecycle.state in (State.VEHICLE_FAILSAFE, State.KILLED, State.WAITING, State.READY):
            return
        f.counters["vehicle_failsafes"] += 1
        f.event("vehicle_failsafe", f"{reason}; the service will not re-engage offboard", now)
        f.go(State.VEHICLE_FAILSAFE, now, reason)
        self.asking_land = px4_silent or (px4_mode in PX4_FAILSAFE_MODES)
        self._land_ok = False
        if px4_silent:
            f.act(Px4Action.STOP_RESENDING)
        if self.asking_land:
            self._land_at = now
            self.tick(now)

    def tick(self, now: float) -> None:
        v = self.f.vehicle
        if not self.asking_land or not v.armed:
            return
        if v.flight_mode in PILOT_MODES:
            self.asking_land = False  # a pilot took over: theirs now
            self.f.event("vehicle_failsafe", f"PX4 in {v.flight_mode}: left to the pilot", now)
            return
        if self._land_ok and v.flight_mode == "LAND":
            return
        if now >= self._land_at and v.connected:
            self._land_at = now + FAILSAFE_LAND_RETRY_S
            self.f.act(Px4Action.LAND)

    def on_flight_mode(self, mode: str, now: float) -> None:
        if self.asking_land and mode != "LAND":
            self._land_ok = False
            self._land_at = now  # e.g. back in Offboard: Land again at once
            self.tick(now)

    def on_action_done(self, action: Px4Action, now: float) -> None:
        if action is Px4Action.LAND and self.asking_land:
            self._land_ok = True
            self.f.event("vehicle_failsafe", "PX4 accepted Land: it is the intention now", now)
