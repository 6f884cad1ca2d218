"""PX4's failsafe framework as the shim needs it (pure, no I/O; times are arguments).

PX4 v1.15, commander ``failsafe/failsafe.cpp`` (``Failsafe::checkStateAndMode``,
``checkModeFallback``, ``fromOffboardLossActParam``, ``fromNavDllOrRclActParam``) and
``failsafe/framework.cpp`` (``FailsafeBase::getSelectedAction``, ``modeFromAction``, the
``COM_FAIL_ACT_T`` hold delay):

* **mode fallback** (offboard loss, position loss): each cycle, from the user's intended
  mode: offboard signal lost in a mode that needs it -> the ``COM_OBL_RC_ACT`` action (the
  same with or without RC); Position that cannot run -> Altitude -> Stabilized
  (``COM_POSCTL_NAVL`` = 0) or Land -> Descend (1); a mode that still cannot run ->
  Return. Registered with user takeover ``Always``: *no* ``COM_FAIL_ACT_T`` delay; cleared
  as soon as the condition clears, so PX4 **re-enters Offboard** when setpoints come back.
* **data-link loss** (``NAV_DLL_ACT``, no GCS heartbeat for ``COM_DL_LOSS_T``): Hold
  (clears with the condition), Return or Land (clear on a mode change or disarm),
  Terminate, Disarm. Hold, Return and Land have takeover ``Auto``: with
  ``COM_FAIL_ACT_T`` > 0.1 s they first hold that long (only while Hold can run).
  Ignored in Land (``ignore_link_failsafe``).
* **selection**: the most severe action; an action whose mode cannot run falls through
  Position -> Altitude -> Stabilized -> Hold -> Return -> Land -> Descend -> Terminate
  (``modeCanRun``: manual control is not tested there). Terminate is final. Nothing runs
  while disarmed.

RC loss is not emulated: the shim has no RC, and PX4 ignores RC loss when there was no RC
at arming (``Failsafe::updateArmingState``, ``_manual_control_lost_at_arming``).

Where v1.18 differs (:class:`sim.autopilot.versions.Px4Rules`, FIDELITY.md "v1.15 and
v1.18"; v1.18-era ``failsafe.cpp`` / ``failsafe.h``): ``COM_POSCTL_NAVL`` is gone (Position
-> Altitude -> Stabilized only); a fallback to Position, Altitude or Stabilized while manual
control is lost becomes ``NAV_RCL_ACT``'s action (``manualControlLossFallbackAction``), so
the default offboard-loss action (0, Position) becomes Return on a vehicle without RC;
``NAV_DLL_ACT`` = 1 (Hold) stays until a mode change or disarm; ``COM_DLL_EXCEPT`` names
modes in which link loss is ignored.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from sim.autopilot.mode_requirements import Req, can_run
from sim.autopilot.modes import FlightMode
from sim.autopilot.versions import DEFAULT_VERSION, Px4Rules, rules_for


class Action(enum.IntEnum):
    """``FailsafeBase::Action``, in PX4's order of severity."""

    NONE = 0
    WARN = 1
    FALLBACK_POSCTL = 2
    FALLBACK_ALTCTL = 3
    FALLBACK_STAB = 4
    HOLD = 5
    RTL = 6
    LAND = 7
    DESCEND = 8
    DISARM = 9
    TERMINATE = 10


_MODE_OF_ACTION = {
    Action.FALLBACK_POSCTL: FlightMode.POSCTL,
    Action.FALLBACK_ALTCTL: FlightMode.ALTCTL,
    Action.FALLBACK_STAB: FlightMode.STAB,
    Action.HOLD: FlightMode.HOLD,
    Action.RTL: FlightMode.RTL,
    Action.LAND: FlightMode.LAND,
    Action.DESCEND: FlightMode.DESCEND,
    Action.TERMINATE: FlightMode.TERMINATION,
}


def mode_from_action(action: Action, user_mode: FlightMode) -> FlightMode:
    """``FailsafeBase::modeFromAction``: the navigation state an action flies (None, Warn
    and Disarm leave the user's intended mode)."""
    return _MODE_OF_ACTION.get(action, user_mode)


def offboard_loss_action(com_obl_rc_act: int) -> Action:
    """``fromOffboardLossActParam``: 0 Position, 1 Altitude, 2 Stabilized ("Manual"),
    3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm; other values Position."""
    return {
        0: Action.FALLBACK_POSCTL,
        1: Action.FALLBACK_ALTCTL,
        2: Action.FALLBACK_STAB,
        3: Action.RTL,
        4: Action.LAND,
        5: Action.HOLD,
        6: Action.TERMINATE,
        7: Action.DISARM,
    }.get(com_obl_rc_act, Action.FALLBACK_POSCTL)


class Clear(enum.Enum):
    """``ClearCondition``: when an action whose cause went away is removed."""

    WHEN_CONDITION_CLEARS = "when the condition clears"
    ON_MODE_CHANGE_OR_DISARM = "on a mode change or disarm"
    NEVER = "never (reboot)"


def link_loss_action(nav_dll_act: int, rules: Px4Rules | None = None) -> tuple[Action, Clear, bool]:
    """``fromNavDllOrRclActParam`` for ``NAV_DLL_ACT`` (or ``NAV_RCL_ACT``): (action, clear
    condition, whether the ``COM_FAIL_ACT_T`` hold applies: takeover ``Auto``). Hold clears
    with its condition on v1.15, on a mode change or disarm on v1.18; 7 (v1.18's "Hold mode
    (no failsafe)", NAV_RCL_ACT only) is no action, like 0."""
    r = rules or rules_for(DEFAULT_VERSION)
    hold_clear = (
        Clear.ON_MODE_CHANGE_OR_DISARM
        if r.dll_hold_clears_on_mode_change
        else Clear.WHEN_CONDITION_CLEARS
    )
    return {
        1: (Action.HOLD, hold_clear, True),
        2: (Action.RTL, Clear.ON_MODE_CHANGE_OR_DISARM, True),
        3: (Action.LAND, Clear.ON_MODE_CHANGE_OR_DISARM, True),
        5: (Action.TERMINATE, Clear.NEVER, False),
        6: (Action.DISARM, Clear.ON_MODE_CHANGE_OR_DISARM, False),
    }.get(nav_dll_act, (Action.NONE, Clear.WHEN_CONDITION_CLEARS, False))


def _runs(mode: FlightMode, available: Req) -> bool:
    return can_run(mode, available, manual_control_counts=False)


_MANUAL_FALLBACKS = (Action.FALLBACK_POSCTL, Action.FALLBACK_ALTCTL, Action.FALLBACK_STAB)


def mode_fallback(
    user_mode: FlightMode,
    available: Req,
    *,
    com_obl_rc_act: int,
    com_posctl_navl: int,
    rules: Px4Rules | None = None,
    nav_rcl_act: int = 2,
) -> Action:
    """``Failsafe::checkModeFallback``: the action for the intended mode's unmet needs.
    ``rules`` is the PX4 release (default: the default ``px4_version``); ``com_posctl_navl``
    counts only where that parameter exists (v1.15), ``nav_rcl_act`` only on v1.18, where
    a manual fallback without manual control (``available`` lacks MANUAL_CONTROL) becomes
    its action."""
    r = rules or rules_for(DEFAULT_VERSION)
    action = Action.NONE
    mode = user_mode
    if Req.OFFBOARD_SIGNAL not in available and mode is FlightMode.OFFBOARD:
        action = offboard_loss_action(com_obl_rc_act)
        if action is Action.DISARM:
            return action
        mode = mode_from_action(action, mode)
    if not r.posctl_navl:
        # v1.18-era checkModeFallback: Position -> Altitude -> Stabilized, then the manual
        # control loss replacement; the mode checked last stays the manual one
        if mode is FlightMode.POSCTL and not _runs(mode, available):
            action, mode = Action.FALLBACK_ALTCTL, FlightMode.ALTCTL
        if mode is FlightMode.ALTCTL and not _runs(mode, available):
            action, mode = Action.FALLBACK_STAB, FlightMode.STAB
        if (
            r.manual_fallback_needs_manual_control
            and Req.MANUAL_CONTROL not in available
            and action in _MANUAL_FALLBACKS
        ):
            action = link_loss_action(nav_rcl_act, r)[0]
    elif mode is FlightMode.POSCTL and not _runs(mode, available):
        if com_posctl_navl == 1:
            action = Action.LAND if _runs(FlightMode.LAND, available) else Action.DESCEND
        else:
            action = Action.FALLBACK_ALTCTL
            if not _runs(FlightMode.ALTCTL, available):
                action = Action.FALLBACK_STAB
        mode = mode_from_action(action, mode)
    if not _runs(mode, available):
        action = Action.RTL
    return action


_CHAIN = (
    (Action.FALLBACK_POSCTL, FlightMode.POSCTL),
    (Action.FALLBACK_ALTCTL, FlightMode.ALTCTL),
    (Action.FALLBACK_STAB, FlightMode.STAB),
    (Action.HOLD, FlightMode.HOLD),
    (Action.RTL, FlightMode.RTL),
    (Action.LAND, FlightMode.LAND),
    (Action.DESCEND, FlightMode.DESCEND),
)


def fall_through(action: Action, available: Req) -> Action:
    """``getSelectedAction``'s switch: from ``action`` down the chain to the first mode
    that can run; Terminate when none can. None, Warn and Disarm stay."""
    if action in (Action.NONE, Action.WARN, Action.DISARM, Action.TERMINATE):
        return action
    started = False
    for a, mode in _CHAIN:
        started = started or a is action
        if started and _runs(mode, available):
            return a
    return Action.TERMINATE


#: COM_DLL_EXCEPT's bits (``Failsafe::LinkLossExceptionBits``, ``isFailsafeIgnored``)
_DLL_EXCEPT_BIT = {
    FlightMode.HOLD: 2,  # "Auto modes": Hold, Takeoff, Land, RTL, Descend, ...
    FlightMode.TAKEOFF: 2,
    FlightMode.LAND: 2,
    FlightMode.RTL: 2,
    FlightMode.DESCEND: 2,
    FlightMode.OFFBOARD: 4,
}


def dll_loss_excepted(user_mode: FlightMode, com_dll_except: int) -> bool:
    """v1.18 ``isFailsafeIgnored(user_intended_mode, COM_DLL_EXCEPT)``: bit 0 Mission, 1
    auto modes, 2 Offboard (3 external modes, 4 Altitude Cruise: not in the shim)."""
    return bool(int(com_dll_except) & _DLL_EXCEPT_BIT.get(user_mode, 0))


@dataclass
class FailsafeState:
    """The failsafe's memory between cycles: the link-loss action (with its clear
    condition), the ``COM_FAIL_ACT_T`` hold and Terminate, which only a reboot clears."""

    link_action: Action = Action.NONE
    link_clear: Clear = Clear.WHEN_CONDITION_CLEARS
    hold_until_s: float | None = None
    terminated: bool = False
    selected: Action = Action.NONE
    cause: str = ""
    #: the user changed mode since the link-loss action began (OnModeChangeOrDisarm)
    mode_changed: bool = False
    #: the PX4 release whose rules apply (sim.autopilot.versions)
    rules: Px4Rules = field(default_factory=lambda: rules_for(DEFAULT_VERSION))

    def reboot(self) -> None:
        """A fresh boot: everything, Terminate included, is forgotten."""
        self.link_action, self.link_clear = Action.NONE, Clear.WHEN_CONDITION_CLEARS
        self.hold_until_s, self.terminated, self.mode_changed = None, False, False
        self.selected, self.cause = Action.NONE, ""

    def reset(self) -> None:
        """Arming or disarming: ``removeActions`` drops the actions that clear on disarm
        or on a mode change; Terminate stays."""
        self.link_action, self.link_clear = Action.NONE, Clear.WHEN_CONDITION_CLEARS
        self.hold_until_s, self.mode_changed = None, False
        if not self.terminated:
            self.selected, self.cause = Action.NONE, ""

    def user_mode_changed(self) -> None:
        """The user's intended mode changed (a mode command)."""
        self.mode_changed = True

    def update(
        self,
        now_s: float,
        *,
        armed: bool,
        user_mode: FlightMode,
        available: Req,
        com_obl_rc_act: int,
        com_posctl_navl: int,
        nav_dll_act: int,
        gcs_lost: bool,
        com_fail_act_t_s: float,
        nav_rcl_act: int = 2,
        com_dll_except: int = 0,
    ) -> Action:
        """One commander cycle: the selected action (:attr:`selected`, :attr:`cause`).
        ``nav_rcl_act`` and ``com_dll_except`` count on v1.18 only (:attr:`rules`)."""
        if self.terminated:
            self.selected = Action.TERMINATE
            return self.selected
        if not armed:
            self.link_action, self.hold_until_s = Action.NONE, None
            self.selected, self.cause = Action.NONE, ""
            return self.selected
        fallback = mode_fallback(
            user_mode,
            available,
            com_obl_rc_act=com_obl_rc_act,
            com_posctl_navl=com_posctl_navl,
            rules=self.rules,
            nav_rcl_act=nav_rcl_act,
        )
        # data-link loss (not in Land: ignore_link_failsafe; v1.18: nor in COM_DLL_EXCEPT's)
        dll, clear, delayed = link_loss_action(nav_dll_act, self.rules)
        excepted = self.rules.dll_exceptions and dll_loss_excepted(user_mode, com_dll_except)
        link_condition = (
            gcs_lost and dll is not Action.NONE and user_mode is not FlightMode.LAND
        ) and not excepted
        if link_condition and self.link_action is Action.NONE:
            self.link_action, self.link_clear, self.mode_changed = dll, clear, False
            if delayed and com_fail_act_t_s > 0.1:
                self.hold_until_s = now_s + com_fail_act_t_s
        elif (
            not link_condition
            and self.link_action is not Action.NONE
            and (
                self.link_clear is Clear.WHEN_CONDITION_CLEARS
                or (self.link_clear is Clear.ON_MODE_CHANGE_OR_DISARM and self.mode_changed)
            )
        ):
            self.link_action, self.hold_until_s = Action.NONE, None
        action, cause = Action.NONE, ""
        if fallback is not Action.NONE:
            action = fallback
            cause = (
                "no offboard signal"
                if user_mode is FlightMode.OFFBOARD and Req.OFFBOARD_SIGNAL not in available
                else f"{user_mode.label} cannot run"
            )
        if self.link_action > action:
            action, cause = self.link_action, "no connection to the ground station"
        selected = fall_through(action, available)
        # the COM_FAIL_ACT_T hold: only for the link-loss action, only while Hold can run
        # and nothing worse than Hold comes from elsewhere (clearDelayIfNeeded)
        if self.hold_until_s is not None:
            holding = (
                now_s < self.hold_until_s
                and action is self.link_action
                and selected not in (Action.DISARM, Action.TERMINATE)
                and fallback <= Action.HOLD
                and _runs(FlightMode.HOLD, available)
            )
            if holding:
                selected = Action.HOLD
            else:
                self.hold_until_s = None
        if selected is Action.TERMINATE:
            self.terminated = True
        self.selected, self.cause = selected, cause
        return selected
