"""The states on the ground before a flight (pure): DISCONNECTED, WAITING, READY, ARMING.

EXTERNAL (armed by someone else: observe only) and KILLED do nothing of their own: the
director's disarm check ends them; they are plain :class:`Behaviour` objects.
"""

from __future__ import annotations

import numpy as np

from companion import frames
from companion.service.director.context import Behaviour, Flight, Px4Action
from companion.service.director.exits import Px4Land
from companion.service.lifecycle import State
from companion.service.mission import Task
from companion.types import VehicleState

READY_HYSTERESIS_S = 0.5  # READY -> WAITING only when a pre-arm check fails this long


class Disconnected(Behaviour):
    """DISCONNECTED: no autopilot link yet."""

    def tick(self, now: float) -> None:
        v = self.f.vehicle
        if v.connected:
            self.f.go(State.EXTERNAL if v.armed else State.WAITING, now, "link up")


class Waiting(Behaviour):
    """WAITING: the link is up; waits for fresh inputs and the pre-arm checks."""

    def tick(self, now: float) -> None:
        f, v = self.f, self.f.vehicle
        if not v.connected:
            f.go(State.DISCONNECTED, now, "PX4 link lost")
        elif v.armed:
            f.go(State.EXTERNAL, now, "armed by someone else")
        elif not f.prearm(now):
            f.go(State.READY, now, "inputs fresh, checks pass")


class Ready(Behaviour):
    """READY: `takeoff` is accepted; back to WAITING when a pre-arm check fails for
    :data:`READY_HYSTERESIS_S`."""

    def __init__(self, f: Flight) -> None:
        super().__init__(f)
        self._failing_since: float | None = None

    def tick(self, now: float) -> None:
        fails = self.f.prearm(now)
        if not fails:
            self._failing_since = None
        elif self._failing_since is None:
            self._failing_since = now
        elif now - self._failing_since > READY_HYSTERESIS_S:
            self._failing_since = None
            self.f.go(State.WAITING, now, fails[0])


class Arming(Behaviour):
    """ARMING: `takeoff` accepted, ARM sent; armed -> PRESTREAM, refused -> WAITING."""

    def __init__(self, f: Flight, land: Px4Land) -> None:
        super().__init__(f)
        self._land = land

    def takeoff(
        self, target_enu_m: np.ndarray, altitude_m: float, est: VehicleState, now: float
    ) -> None:
        """Arm and climb to ``target_enu_m`` (the pre-arm checks passed)."""
        f = self.f
        yaw = frames.yaw_enu_from_R_enu_flu(est.R_enu_flu)
        f.ground_z_m = float(est.p_enu_m[2])
        f.resets_in_flight = 0
        f.pipeline.stop_planner()  # a new flight: the planner starts once armed
        f.set_task(Task("takeoff", now, target_enu_m, yaw, params={"altitude_m": altitude_m}))
        f.go(State.ARMING, now, "takeoff command")
        f.act(Px4Action.ARM)

    def on_action_done(self, action: Px4Action, now: float) -> None:
        if action is not Px4Action.ARM:
            return
        f = self.f
        est = f.inputs.estimate(now)
        if est is None:
            self._land.land("no estimate after arming", now)
            return
        f.pipeline.start_planner(est)
        f.go(State.PRESTREAM, now, "armed")

    def on_action_failed(self, action: Px4Action, error: str, now: float) -> None:
        if action is Px4Action.ARM:
            self.f.go(State.WAITING, now, error)
