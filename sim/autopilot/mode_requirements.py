"""What each PX4 mode needs to run, and what arming in it needs (pure, no I/O).

PX4 v1.15, commander ``ModeUtil/mode_requirements.cpp`` (``getModeRequirements``, the
multicopter branch; the v1.18-era file has the same requirements for every mode here:
FIDELITY.md, "v1.15 and v1.18") and ``HealthAndArmingChecks/checks/modeCheck.cpp`` (the arming and
can-run bits each unmet requirement clears, with its message). The shim's vehicle fills
:class:`Available` from its estimate, its offboard signal, its home and the (absent) RC.

* ``local_position`` is PX4's ``xy_valid`` with ``eph < COM_POS_FS_EPH``; the shim's vision
  estimate is either valid or not, so ``local_position_relaxed`` (no accuracy limit, what
  Land and Position need) has the same value.
* ``global_position`` needs an EKF global origin: EKF2 publishes ``vehicle_global_position``
  only when ``_NED_origin_initialised`` and the local position is valid (EKF
  ``global_position_is_valid``). A mocap-only vehicle has an origin only after MAVLink
  SET_GPS_GLOBAL_ORIGIN; without it Hold, Return and Mission cannot run or arm.
* ``manual_control`` (RC or a MAVLink joystick) is never available in the shim. PX4's
  failsafe fallback (``FailsafeBase::modeCanRun``) does not test it; user mode changes and
  arming do (``modeCheck.cpp``: "No manual control input").
"""

from __future__ import annotations

import enum

from sim.autopilot.modes import FlightMode


class Req(enum.Flag):
    """PX4's ``mode_req_*`` bits (``FailsafeFlags.msg``), one per requirement."""

    NONE = 0
    ANGULAR_VELOCITY = enum.auto()
    ATTITUDE = enum.auto()
    LOCAL_POSITION = enum.auto()
    LOCAL_POSITION_RELAXED = enum.auto()
    GLOBAL_POSITION = enum.auto()
    LOCAL_ALT = enum.auto()
    OFFBOARD_SIGNAL = enum.auto()
    HOME_POSITION = enum.auto()
    MANUAL_CONTROL = enum.auto()


_AV, _ATT, _ALT = Req.ANGULAR_VELOCITY, Req.ATTITUDE, Req.LOCAL_ALT
_LPOS, _LPOS_R, _GPOS = Req.LOCAL_POSITION, Req.LOCAL_POSITION_RELAXED, Req.GLOBAL_POSITION

#: ``getModeRequirements`` (multicopter), per navigation state
REQUIREMENTS: dict[FlightMode, Req] = {
    FlightMode.ALTCTL: _AV | _ATT | _ALT | Req.MANUAL_CONTROL,
    FlightMode.POSCTL: _AV | _ATT | _ALT | _LPOS_R | Req.MANUAL_CONTROL,
    FlightMode.STAB: _AV | _ATT | Req.MANUAL_CONTROL,
    FlightMode.HOLD: _AV | _ATT | _LPOS | _GPOS | _ALT,
    FlightMode.RTL: _AV | _ATT | _LPOS | _GPOS | _ALT | Req.HOME_POSITION,
    FlightMode.TAKEOFF: _AV | _ATT | _LPOS | _ALT,
    FlightMode.LAND: _AV | _ATT | _ALT | _LPOS_R,
    FlightMode.DESCEND: _AV | _ATT,
    FlightMode.OFFBOARD: _AV | _ATT | Req.OFFBOARD_SIGNAL,
    FlightMode.TERMINATION: Req.NONE,
}

#: ``mode_req_prevent_arming``: the modes PX4 never arms in ("Mode not suitable for arming")
PREVENT_ARMING = frozenset(
    {FlightMode.RTL, FlightMode.LAND, FlightMode.DESCEND, FlightMode.TERMINATION}
)

#: ``modeCheck.cpp``: the arming-check message of each unmet requirement, in PX4's order
MESSAGES: dict[Req, str] = {
    Req.ANGULAR_VELOCITY: "Angular velocity not valid",
    Req.ATTITUDE: "No valid attitude estimate",
    Req.LOCAL_POSITION: "No valid local position estimate",
    Req.LOCAL_POSITION_RELAXED: "No valid local position estimate",
    Req.GLOBAL_POSITION: "No valid global position estimate",
    Req.LOCAL_ALT: "No valid altitude estimate",
    Req.OFFBOARD_SIGNAL: "No offboard signal",
    Req.HOME_POSITION: "Home position not set",
    Req.MANUAL_CONTROL: "No manual control input",
}
NOT_SUITABLE_FOR_ARMING = "Mode not suitable for arming"


def unmet(mode: FlightMode, available: Req, *, manual_control_counts: bool = True) -> Req:
    """The requirements of ``mode`` that ``available`` lacks (``manual_control_counts``:
    False for the failsafe's ``modeCanRun``, which does not test manual control)."""
    need = REQUIREMENTS[mode]
    if not manual_control_counts:
        need &= ~Req.MANUAL_CONTROL
    return need & ~available


def can_run(mode: FlightMode, available: Req, *, manual_control_counts: bool = True) -> bool:
    """May ``mode`` run: ``modeCanRun`` (failsafe fallback, ``manual_control_counts=False``)
    or the can-run bits a user mode change is checked against (True)."""
    return not unmet(mode, available, manual_control_counts=manual_control_counts)


def arming_messages(mode: FlightMode, available: Req) -> list[str]:
    """Why arming in ``mode`` is refused (``modeCheck.cpp``), in PX4's order; [] if it may."""
    missing = unmet(mode, available)
    out: list[str] = []
    for req, text in MESSAGES.items():
        if req in missing and text not in out:
            out.append(text)
    if mode in PREVENT_ARMING:
        out.append(NOT_SUITABLE_FOR_ARMING)
    return out
