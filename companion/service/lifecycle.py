"""The offboard lifecycle: the service's states, their allowed transitions, and which
command each state accepts. Pure (no I/O, no clock: times are arguments).

States and what the service does in each::

    DISCONNECTED  no autopilot link yet
    WAITING       link up; waits for PX4 telemetry (attitude, IMU) and fresh mocap, and
                  for the estimator to be healthy
    READY         disarmed on the ground, inputs fresh: `takeoff` is accepted
    ARMING        `takeoff` accepted, own pre-arm checks passed; ARM sent
    PRESTREAM     armed; idle setpoints (zero rates, zero thrust) streamed for
                  mission.prestream_s (PX4 v1.15 needs one newer than COM_OF_LOSS_T;
                  its guide asks > 1 s above 2 Hz, which this keeps)
    STARTING      offboard start requested
    TAKEOFF       offboard; the planner climbs to the take-off height
    FLYING        offboard; a task runs (hover, goto, path)
    SUSPENDED     offboard; mocap stale: the task is suspended, the vehicle holds its
                  estimated position; resumes (-> FLYING, or TAKEOFF when the climb was
                  suspended) or lands (-> PX4_LAND)
    LANDING       offboard; descending at mission.land_speed_m_s
    TOUCHDOWN     on the ground; thrust spools down, then DISARM
    PX4_HOLD      the service commanded PX4 Hold (abort, watchdog, task failure, safety);
                  after safety.hold_before_land_s it commands PX4 Land
    PX4_LAND      the service commanded PX4 Land; waits for the disarm
    VEHICLE_FAILSAFE  PX4 left offboard on its own (its failsafe, a pilot, a reboot): the
                  service never re-engages offboard; it waits for the disarm
    EXTERNAL      the vehicle was already armed when the service connected (a restarted
                  service): observe only, nothing is sent until a command (`hover` takes
                  over, `land`/`abort`/`kill` hand over to PX4)
    KILLED        kill sent: motors stopped

Every disarm ends in WAITING (then READY once inputs are fresh again). Setpoints are sent
only in :data:`STREAMING` states; the setpoint watchdog is armed in those too.

This module is the picture of the lifecycle; what each state does (its entry and exit
effects, its ticks, its answers to PX4) is that state's object in
:mod:`companion.service.director`, driven by :class:`companion.service.flight.FlightDirector`.

Commands accepted per state (anything else is rejected with the reason):

=============  =========================================================================
takeoff        READY
goto, path     TAKEOFF (once at height, i.e. FLYING), FLYING
hover          TAKEOFF, FLYING, SUSPENDED (stay), EXTERNAL (take over)
land           TAKEOFF, FLYING, SUSPENDED (offboard landing); PX4_HOLD, VEHICLE_FAILSAFE,
               EXTERNAL (PX4 Land)
abort          any armed state except KILLED: PX4 Hold, then PX4 Land
kill           any state with a link (motors stop at once, even in the air)
debug-*        any state, when enabled in [debug]
=============  =========================================================================
"""

from __future__ import annotations

import enum
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass


class State(enum.StrEnum):
    DISCONNECTED = "disconnected"
    WAITING = "waiting"
    READY = "ready"
    ARMING = "arming"
    PRESTREAM = "prestream"
    STARTING = "starting"
    TAKEOFF = "takeoff"
    FLYING = "flying"
    SUSPENDED = "suspended"
    LANDING = "landing"
    TOUCHDOWN = "touchdown"
    PX4_HOLD = "px4_hold"
    PX4_LAND = "px4_land"
    VEHICLE_FAILSAFE = "vehicle_failsafe"
    EXTERNAL = "external"
    KILLED = "killed"


S = State

#: states in which the service streams setpoints (and the setpoint watchdog is armed)
STREAMING = frozenset(
    {S.PRESTREAM, S.STARTING, S.TAKEOFF, S.FLYING, S.SUSPENDED, S.LANDING, S.TOUCHDOWN}
)
#: states in which PX4 must be in OFFBOARD under the service's control
OFFBOARD = frozenset({S.TAKEOFF, S.FLYING, S.SUSPENDED, S.LANDING, S.TOUCHDOWN})
#: states in which the controller flies (not idle setpoints)
CONTROLLING = frozenset({S.TAKEOFF, S.FLYING, S.SUSPENDED, S.LANDING})
#: states with the vehicle (possibly) armed
ARMED = frozenset(STREAMING | {S.ARMING, S.PX4_HOLD, S.PX4_LAND, S.VEHICLE_FAILSAFE, S.EXTERNAL})

_ANY_ARMED_EXIT = {S.PX4_HOLD, S.PX4_LAND, S.VEHICLE_FAILSAFE, S.KILLED, S.WAITING}

TRANSITIONS: dict[State, frozenset[State]] = {
    S.DISCONNECTED: frozenset({S.WAITING, S.EXTERNAL}),
    S.WAITING: frozenset({S.READY, S.DISCONNECTED, S.EXTERNAL, S.KILLED}),
    S.READY: frozenset({S.ARMING, S.WAITING, S.DISCONNECTED, S.EXTERNAL, S.KILLED}),
    S.ARMING: frozenset({S.PRESTREAM, S.READY, S.WAITING, S.KILLED, S.PX4_LAND}),
    S.PRESTREAM: frozenset({S.STARTING} | _ANY_ARMED_EXIT),
    S.STARTING: frozenset({S.TAKEOFF, S.FLYING} | _ANY_ARMED_EXIT),
    S.TAKEOFF: frozenset({S.FLYING, S.SUSPENDED, S.LANDING} | _ANY_ARMED_EXIT),
    S.FLYING: frozenset({S.SUSPENDED, S.LANDING} | _ANY_ARMED_EXIT),
    S.SUSPENDED: frozenset({S.TAKEOFF, S.FLYING, S.LANDING} | _ANY_ARMED_EXIT),
    S.LANDING: frozenset({S.TOUCHDOWN, S.SUSPENDED, S.FLYING} | _ANY_ARMED_EXIT),
    S.TOUCHDOWN: frozenset(_ANY_ARMED_EXIT),
    S.PX4_HOLD: frozenset({S.PX4_LAND, S.VEHICLE_FAILSAFE, S.KILLED, S.WAITING}),
    S.PX4_LAND: frozenset({S.VEHICLE_FAILSAFE, S.KILLED, S.WAITING}),
    S.VEHICLE_FAILSAFE: frozenset({S.PX4_HOLD, S.PX4_LAND, S.KILLED, S.WAITING}),
    S.EXTERNAL: frozenset({S.PRESTREAM, S.PX4_HOLD, S.PX4_LAND, S.KILLED, S.WAITING}),
    S.KILLED: frozenset({S.WAITING, S.DISCONNECTED}),
}

#: command -> states that accept it
ACCEPTS: dict[str, frozenset[State]] = {
    "takeoff": frozenset({S.READY}),
    "goto": frozenset({S.TAKEOFF, S.FLYING}),
    "path": frozenset({S.TAKEOFF, S.FLYING}),
    "hover": frozenset({S.TAKEOFF, S.FLYING, S.SUSPENDED, S.EXTERNAL}),
    "land": frozenset(
        {S.TAKEOFF, S.FLYING, S.SUSPENDED, S.PX4_HOLD, S.VEHICLE_FAILSAFE, S.EXTERNAL}
    ),
    "abort": ARMED,
    "kill": frozenset(set(State) - {S.DISCONNECTED}),
    "debug-stall": frozenset(State),
    "debug-raise": frozenset(State),
    "debug-planner": frozenset(State),
}

_REJECT_HINTS: dict[State, str] = {
    S.DISCONNECTED: "no autopilot link",
    S.WAITING: "waiting for PX4 telemetry and fresh mocap",
    S.READY: "on the ground and disarmed: send takeoff first",
    S.ARMING: "arming in progress",
    S.PRESTREAM: "starting offboard",
    S.STARTING: "starting offboard",
    S.SUSPENDED: "mocap stale: holding on the estimate; only hover, land, abort, kill",
    S.LANDING: "landing",
    S.TOUCHDOWN: "touching down",
    S.PX4_HOLD: "PX4 Hold commanded by the service; land, abort or kill",
    S.PX4_LAND: "PX4 is landing",
    S.VEHICLE_FAILSAFE: "PX4 left offboard on its own; the service will not re-engage: "
    "land, abort or kill",
    S.EXTERNAL: "vehicle was armed before the service connected; hover takes over, or "
    "land, abort, kill",
    S.KILLED: "killed",
}


class IllegalTransition(RuntimeError):
    """A transition that :data:`TRANSITIONS` does not allow (a bug in the caller)."""


def accepts(command: str, state: State) -> tuple[bool, str]:
    """Whether ``state`` accepts ``command`` (the verb), and why not."""
    allowed = ACCEPTS.get(command)
    if allowed is None:
        return False, f"unknown command {command!r}"
    if state in allowed:
        return True, ""
    if command == "takeoff" and state in ARMED:
        return False, f"already armed ({state.value})"
    if command in ("goto", "path") and state is S.TAKEOFF:
        return False, "still taking off"
    hint = _REJECT_HINTS.get(state, state.value)
    return False, f"not accepted in state {state.value}: {hint}"


@dataclass(frozen=True, slots=True)
class Transition:
    t_s: float
    old: State
    new: State
    reason: str


class Lifecycle:
    """The current state and a bounded history; ``go`` checks :data:`TRANSITIONS`.

    ``on_change(transition)`` is called after every change (logging, telemetry, events).
    """

    HISTORY = 200

    def __init__(
        self,
        initial: State = S.DISCONNECTED,
        on_change: Callable[[Transition], None] | None = None,
    ) -> None:
        self._state = initial
        self._since_s = 0.0
        self.on_change = on_change
        self.history: deque[Transition] = deque(maxlen=self.HISTORY)

    @property
    def state(self) -> State:
        return self._state

    @property
    def since_s(self) -> float:
        """Time (s) the current state was entered."""
        return self._since_s

    def can_go(self, new: State) -> bool:
        return new is self._state or new in TRANSITIONS[self._state]

    def go(self, new: State, t_s: float, reason: str = "") -> bool:
        """Enter ``new`` (no-op if already there; returns whether the state changed)."""
        if new is self._state:
            return False
        if new not in TRANSITIONS[self._state]:
            raise IllegalTransition(f"{self._state.value} -> {new.value} ({reason})")
        tr = Transition(t_s, self._state, new, reason)
        self._state = new
        self._since_s = t_s
        self.history.append(tr)
        if self.on_change is not None:
            self.on_change(tr)
        return True

    def time_in_state(self, now_s: float) -> float:
        return now_s - self._since_s

    @property
    def streaming(self) -> bool:
        return self._state in STREAMING

    @property
    def offboard(self) -> bool:
        return self._state in OFFBOARD

    @property
    def armed(self) -> bool:
        return self._state in ARMED
