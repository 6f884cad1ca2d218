"""PX4 v1.15's commander rules as ``sim.autopilot`` emulates them: mode requirements, the
failsafe framework, arming checks, disarm rules, the EKF origin and the GCS link. Each test
is a row of the fidelity table (``sim/autopilot/FIDELITY.md``), named there.

The pure rules are tested directly; the vehicle-level ones drive :class:`PX4Vehicle` with a
made-up clock against the ideal model (no socket), through its MAVLink handlers.
"""

from __future__ import annotations

from typing import Any

import pytest

from companion.config import load_vehicle
from sim.autopilot import mode_requirements as mreq
from sim.autopilot.failsafe import (
    Action,
    FailsafeState,
    fall_through,
    link_loss_action,
    mode_fallback,
    offboard_loss_action,
)
from sim.autopilot.mode_requirements import Req
from sim.autopilot.modes import FlightMode as F
from sim.autopilot.settings import AutopilotConfig
from sim.autopilot.vehicle import PX4Vehicle
from sim.autopilot.versions import rules_for
from sim.harness import px4_as_applied
from tests.unit.test_autopilot_rules import _cmd, _Msg

pytestmark = pytest.mark.unit

#: a mocap-only vehicle without an EKF origin: attitude and a local position
LOCAL = (
    Req.ANGULAR_VELOCITY
    | Req.ATTITUDE
    | Req.LOCAL_POSITION
    | Req.LOCAL_POSITION_RELAXED
    | Req.LOCAL_ALT
)
GLOBAL = LOCAL | Req.GLOBAL_POSITION | Req.HOME_POSITION
ATT = Req.ANGULAR_VELOCITY | Req.ATTITUDE
#: the v1.15 rules these tests were written against (v1.18's: tests/unit/test_px4_versions.py)
V115 = rules_for("1.15")


# --- mode requirements (ModeUtil/mode_requirements.cpp, modeCheck.cpp) -----------------------


def test_hold_and_return_need_a_global_position_land_and_takeoff_a_local_one() -> None:
    assert not mreq.can_run(F.HOLD, LOCAL)
    assert mreq.can_run(F.HOLD, GLOBAL)
    assert not mreq.can_run(F.RTL, LOCAL | Req.GLOBAL_POSITION)  # and a home
    assert mreq.can_run(F.LAND, LOCAL) and mreq.can_run(F.TAKEOFF, LOCAL)
    assert not mreq.can_run(F.LAND, ATT) and mreq.can_run(F.DESCEND, ATT)


def test_offboard_needs_only_attitude_and_the_offboard_signal() -> None:
    assert mreq.can_run(F.OFFBOARD, ATT | Req.OFFBOARD_SIGNAL)
    assert not mreq.can_run(F.OFFBOARD, GLOBAL)


def test_manual_modes_need_stick_input_but_the_failsafe_does_not_ask() -> None:
    for mode in (F.POSCTL, F.ALTCTL, F.STAB):
        assert not mreq.can_run(mode, GLOBAL)
        assert mreq.can_run(mode, GLOBAL, manual_control_counts=False)  # modeCanRun
    assert "No manual control input" in mreq.arming_messages(F.POSCTL, GLOBAL)


def test_arming_messages_are_pxs_and_land_is_not_suitable_for_arming() -> None:
    assert mreq.arming_messages(F.HOLD, LOCAL) == ["No valid global position estimate"]
    assert mreq.arming_messages(F.HOLD, ATT) == [
        "No valid local position estimate",
        "No valid global position estimate",
        "No valid altitude estimate",
    ]
    assert mreq.arming_messages(F.LAND, GLOBAL) == ["Mode not suitable for arming"]
    assert mreq.arming_messages(F.OFFBOARD, GLOBAL) == ["No offboard signal"]
    assert mreq.arming_messages(F.HOLD, GLOBAL) == []


# --- the failsafe framework (failsafe.cpp, framework.cpp) ------------------------------------


@pytest.mark.parametrize(
    ("value", "no_origin", "with_origin"),
    [
        (0, Action.FALLBACK_POSCTL, Action.FALLBACK_POSCTL),  # holds position, no RC needed
        (1, Action.FALLBACK_ALTCTL, Action.FALLBACK_ALTCTL),
        (2, Action.FALLBACK_STAB, Action.FALLBACK_STAB),
        (3, Action.LAND, Action.RTL),  # Return needs a global position and a home
        (4, Action.LAND, Action.LAND),
        (5, Action.LAND, Action.HOLD),  # Hold -> Return -> Land without an origin
        (6, Action.TERMINATE, Action.TERMINATE),
        (7, Action.DISARM, Action.DISARM),
    ],
)
def test_offboard_loss_action_for_every_com_obl_rc_act(
    value: int, no_origin: Action, with_origin: Action
) -> None:
    for avail, want in ((LOCAL, no_origin), (GLOBAL, with_origin)):
        a = mode_fallback(F.OFFBOARD, avail, com_obl_rc_act=value, com_posctl_navl=0, rules=V115)
        assert fall_through(a, avail) is want, (value, avail)
    assert offboard_loss_action(99) is Action.FALLBACK_POSCTL  # out of range: Position


def test_position_fallback_follows_com_posctl_navl() -> None:
    # Position without a local position: Altitude (NAVL 0) or Land -> Descend (NAVL 1)
    assert mode_fallback(
        F.POSCTL, ATT | Req.LOCAL_ALT, com_obl_rc_act=4, com_posctl_navl=0, rules=V115
    ) is (Action.FALLBACK_ALTCTL)
    assert mode_fallback(F.POSCTL, ATT, com_obl_rc_act=4, com_posctl_navl=0, rules=V115) is (
        Action.FALLBACK_STAB
    )
    assert (
        mode_fallback(F.POSCTL, ATT, com_obl_rc_act=4, com_posctl_navl=1, rules=V115)
        is Action.DESCEND
    )


def test_position_loss_in_hold_ends_in_descend() -> None:
    a = mode_fallback(F.HOLD, ATT, com_obl_rc_act=4, com_posctl_navl=0, rules=V115)
    assert a is Action.RTL and fall_through(a, ATT) is Action.DESCEND
    assert fall_through(Action.HOLD, Req.NONE) is Action.TERMINATE


def _fs_update(fs: FailsafeState, t: float, **kw: Any) -> Action:
    args: dict[str, Any] = {
        "armed": True,
        "user_mode": F.OFFBOARD,
        "available": GLOBAL | Req.OFFBOARD_SIGNAL,
        "com_obl_rc_act": 4,
        "com_posctl_navl": 0,
        "nav_dll_act": 0,
        "gcs_lost": False,
        "com_fail_act_t_s": 5.0,
    }
    args.update(kw)
    return fs.update(t, **args)


def test_offboard_loss_is_not_delayed_and_clears_when_setpoints_return() -> None:
    fs = FailsafeState(rules=V115)
    assert _fs_update(fs, 0.0) is Action.NONE
    assert _fs_update(fs, 1.0, available=GLOBAL) is Action.LAND  # no COM_FAIL_ACT_T hold
    assert _fs_update(fs, 2.0) is Action.NONE  # the signal is back: Offboard again


def test_link_loss_holds_com_fail_act_t_then_acts_and_only_a_mode_change_clears_it() -> None:
    fs = FailsafeState(rules=V115)
    assert _fs_update(fs, 0.0, nav_dll_act=3, gcs_lost=True) is Action.HOLD
    assert _fs_update(fs, 4.9, nav_dll_act=3, gcs_lost=True) is Action.HOLD
    assert _fs_update(fs, 5.01, nav_dll_act=3, gcs_lost=True) is Action.LAND
    # the link returns: Land stays (OnModeChangeOrDisarm) until the user changes mode
    assert _fs_update(fs, 6.0, nav_dll_act=3) is Action.LAND
    fs.user_mode_changed()
    assert _fs_update(fs, 6.1, nav_dll_act=3) is Action.NONE


def test_link_loss_hold_is_skipped_without_a_global_position_and_ignored_in_land() -> None:
    fs = FailsafeState(rules=V115)
    avail = LOCAL | Req.OFFBOARD_SIGNAL  # Hold cannot run: the action at once
    assert _fs_update(fs, 0.0, nav_dll_act=3, gcs_lost=True, available=avail) is Action.LAND
    fs = FailsafeState(rules=V115)
    assert _fs_update(fs, 0.0, nav_dll_act=3, gcs_lost=True, user_mode=F.LAND) is Action.NONE
    assert link_loss_action(1)[0] is Action.HOLD and link_loss_action(0)[0] is Action.NONE


def test_terminate_is_final_and_nothing_runs_disarmed() -> None:
    fs = FailsafeState(rules=V115)
    assert _fs_update(fs, 0.0, available=GLOBAL, com_obl_rc_act=6) is Action.TERMINATE
    assert _fs_update(fs, 1.0) is Action.TERMINATE
    fs.reboot()
    assert _fs_update(fs, 0.0, armed=False, available=Req.NONE) is Action.NONE


# --- the vehicle: commander, EKF origin, GCS link ---------------------------------------------


class _Link:
    """A link that is never opened: what the vehicle sends is kept, not sent."""

    def __init__(self) -> None:
        from sim.autopilot.link import MavlinkLink

        self.link = MavlinkLink(system_id=1, component_id=1, remote=("127.0.0.1", 9))
        self.sent: list[Any] = []
        self.link.send = self.sent.append  # type: ignore[method-assign]


ARM, SET_MODE, LAND_CMD, TERMINATE_CMD = 400, 176, 21, 185
ORIGIN = {"latitude": 473977420, "longitude": 85455940, "altitude": 488000}


class Bench:
    """A :class:`PX4Vehicle` on the ideal model, PX4 as ``companion px4 apply`` leaves it,
    vision fed every tick, on a made-up clock (``px4_version``: the default, 1.18)."""

    def __init__(self, px4_version: str = "1.18", **params: float) -> None:
        from sim.ideal import IdealModel
        from sim.vehicle import TrueVehicle

        told = load_vehicle("quadro_xl")
        self.link = _Link()
        cfg = AutopilotConfig(
            local_port=0, px4_version=px4_version, params={**px4_as_applied(), **params}
        )
        physics = IdealModel(TrueVehicle.paper(told), physics_dt_s=0.0025)
        self.v = PX4Vehicle(cfg, physics, told, self.link.link)
        self.t = 0.0
        self.vision = True

    @property
    def now(self) -> float:
        return self.v.boot_s + self.t

    def run(self, duration_s: float, every: Any = None) -> None:
        from companion.frames import enu_to_ned

        end = self.t + duration_s
        while self.t < end:
            if self.vision:
                p = enu_to_ned(self.v.truth().p_enu_m)
                self.v.handle(_Msg("VISION_POSITION_ESTIMATE", x=p[0], y=p[1], z=p[2]), self.now)
            if every is not None:
                every(self)
            self.v.tick(self.now, 0.0025)
            self.t += 0.0025

    def command(self, command: int, *p: float) -> int:
        return self.v.handlers.command(_cmd(command, *p), self.now)

    def origin(self) -> None:
        self.v.handle(_Msg("SET_GPS_GLOBAL_ORIGIN", **ORIGIN), self.now)

    def rates_sp(self, thrust: float = 0.0) -> None:
        self.v.handle(
            _Msg(
                "SET_ATTITUDE_TARGET",
                type_mask=128,
                q=[0.0] * 4,
                body_roll_rate=0.0,
                body_pitch_rate=0.0,
                body_yaw_rate=0.0,
                thrust=thrust,
            ),
            self.now,
        )

    def sent(self, mtype: str) -> list[Any]:
        return [m for m in self.link.sent if m.get_type() == mtype]


def test_px4_boots_in_hold_and_accepts_any_mode_while_disarmed() -> None:
    b = Bench()
    b.run(0.1)
    assert b.v.mode is F.HOLD and b.v.user_mode is F.HOLD
    # disarmed: even a mode that cannot run is taken (UserModeIntention: always_allow)
    assert b.command(SET_MODE, 1.0, 3.0, 0.0) == 0
    assert b.v.mode is F.POSCTL
    assert b.command(ARM, 1.0) == 1  # ... and arming in it is refused
    assert "Preflight Fail: No manual control input" in b.v.statustexts


def test_armed_a_mode_that_cannot_run_is_temporarily_rejected() -> None:
    b = Bench()
    b.run(0.1)
    b.origin()
    b.run(0.1)
    assert b.command(ARM, 1.0) == 0
    assert b.command(SET_MODE, 1.0, 3.0, 0.0) == 1  # Position: no stick input
    assert "Switching to Position is currently not available" in b.v.statustexts
    assert b.v.mode is F.HOLD
    assert b.command(SET_MODE, 1.0, 6.0, 0.0) == 1  # Offboard: no setpoint
    b.rates_sp()
    assert b.command(SET_MODE, 1.0, 6.0, 0.0) == 0  # one setpoint is enough
    b.run(1.05)  # ... while it is younger than COM_OF_LOSS_T
    b.command(SET_MODE, 1.0, 4.0, 3.0)
    assert b.command(SET_MODE, 1.0, 6.0, 0.0) == 1  # stale now


def test_the_ekf_origin_makes_hold_armable_and_starts_global_position() -> None:
    b = Bench()
    b.run(0.2)
    assert b.command(ARM, 1.0) == 1
    assert not b.sent("GPS_GLOBAL_ORIGIN") and not b.sent("GLOBAL_POSITION_INT")
    b.origin()
    assert not b.sent("GPS_GLOBAL_ORIGIN")  # answered before EKF2 had it: no origin yet
    b.run(0.02)
    (o,) = b.sent("GPS_GLOBAL_ORIGIN")  # streamed once EKF2 applied it
    assert (o.latitude, o.longitude, o.altitude) == tuple(ORIGIN.values())
    b.run(0.3)
    assert len(b.sent("GLOBAL_POSITION_INT")) >= 2
    assert b.command(ARM, 1.0) == 0
    # another system's origin is not ours
    b2 = Bench()
    b2.v.handle(_Msg("SET_GPS_GLOBAL_ORIGIN", **{**ORIGIN, "target_system": 2}), b2.now)
    assert b2.v.ekf_origin is None


def test_a_gcs_link_is_needed_for_arming_only_with_nav_dll_act() -> None:
    b = Bench(NAV_DLL_ACT=3)
    b.origin()
    b.run(0.1)
    assert b.command(ARM, 1.0) == 1
    assert "Preflight Fail: No connection to the ground control station" in b.v.statustexts
    # a companion's heartbeat is no GCS link; a ground station's (any system) is
    b.v.handle(_Msg("HEARTBEAT", src=(1, 195), type=18), b.now)
    assert b.v.gcs_lost
    b.v.handle(_Msg("HEARTBEAT", src=(255, 190), type=6), b.now)
    assert not b.v.gcs_lost
    assert b.command(ARM, 1.0) == 0
    b.v.disarm(b.now, "test")
    b.run(12.6)  # COM_DL_LOSS_T 10 s after the heartbeat's 2.5 s
    assert b.v.gcs_lost and "Connection to ground station lost" in b.v.statustexts


def test_auto_disarm_before_takeoff_counts_from_arming_and_zero_disables_it() -> None:
    b = Bench(COM_DISARM_PRFLT=2.0)
    b.origin()
    b.run(0.1)
    assert b.command(ARM, 1.0) == 0
    b.run(1.9)
    assert b.v.armed
    b.run(0.2)
    assert not b.v.armed
    b = Bench(COM_DISARM_PRFLT=0.0)
    b.origin()
    b.run(0.1)
    assert b.command(ARM, 1.0) == 0
    b.run(12.0)
    assert b.v.armed


def test_takeoff_then_hold_and_without_an_origin_the_failsafe_lands() -> None:
    b = Bench(MIS_TAKEOFF_ALT=1.0, COM_DISARM_PRFLT=0.0)
    b.origin()
    b.run(0.1)
    assert b.command(22) == 0 and b.v.mode is F.TAKEOFF  # MAV_CMD_NAV_TAKEOFF
    assert b.command(ARM, 1.0) == 0
    b.run(4.0)
    assert b.v.mode is F.HOLD and b.v.truth().p_enu_m[2] > 0.8
    # no origin: Takeoff runs (local position), Hold does not: Return -> Land
    b = Bench(MIS_TAKEOFF_ALT=1.0, COM_DISARM_PRFLT=0.0)
    b.run(0.1)
    assert b.command(22) == 0
    assert b.command(ARM, 1.0) == 0
    b.run(4.0)
    assert b.v.user_mode is F.HOLD and b.v.mode is F.LAND
    assert b.v.failsafe_cause == "Hold cannot run"


def test_disarm_needs_landed_or_maybe_landed_and_termination_is_final() -> None:
    b = Bench(MIS_TAKEOFF_ALT=1.0, COM_DISARM_PRFLT=0.0)
    b.origin()
    b.run(0.1)
    b.command(22)
    b.command(ARM, 1.0)
    b.run(3.0)
    assert b.command(ARM, 0.0) == 1  # in the air: TEMPORARILY_REJECTED
    assert "Disarming denied: not landed" in b.v.statustexts
    assert b.command(TERMINATE_CMD, 1.0) == 0
    assert not b.v.armed and b.v.mode is F.TERMINATION
    assert b.command(SET_MODE, 1.0, 4.0, 3.0) == 1
    b.run(2.0)
    assert b.command(ARM, 1.0) == 1  # "Mode not suitable for arming" until a reboot


def test_land_command_is_refused_armed_without_a_position() -> None:
    b = Bench(COM_DISARM_PRFLT=0.0)
    b.origin()
    b.run(0.1)
    assert b.command(ARM, 1.0) == 0
    b.vision = False
    b.run(5.6)  # EKF2_NOAID_TOUT: the position is gone
    assert b.command(LAND_CMD) == 1


def test_force_arm_over_mavlink_still_runs_the_checks() -> None:
    """Commander::handle_command: every MAVLink command is external, so ARM with param2 =
    21196 is checked like any other (only `commander arm -f` on PX4's shell skips them)."""
    b = Bench()
    b.run(0.1)
    assert b.command(ARM, 1.0, 21196.0) == 1
    assert not b.v.armed


def test_after_disarm_px4_shows_its_last_armable_mode_again() -> None:
    """UserModeIntention::onDisarm: the intention returns to the last mode that does not
    prevent arming (Land and Takeoff are never stored): after a flight in Offboard, PX4
    is in Offboard again on the ground, and arming there needs a fresh setpoint."""
    b = Bench(COM_DISARM_PRFLT=0.0)
    b.origin()
    b.run(0.1)
    b.rates_sp()
    assert b.command(SET_MODE, 1.0, 6.0, 0.0) == 0
    assert b.command(ARM, 1.0) == 0 and b.v.mode is F.OFFBOARD
    assert b.command(LAND_CMD) == 0 and b.v.mode is F.LAND
    b.run(0.1)
    assert b.command(ARM, 0.0) == 0  # landed: disarm accepted
    assert b.v.mode is F.OFFBOARD and b.v.user_mode is F.OFFBOARD
    b.run(1.1)  # the setpoint is older than COM_OF_LOSS_T now
    assert b.command(ARM, 1.0) == 1
    assert "Preflight Fail: No offboard signal" in b.v.statustexts
    assert b.command(SET_MODE, 1.0, 4.0, 3.0) == 0  # Hold first, as the service does
    assert b.command(ARM, 1.0) == 0


def test_position_setpoints_without_a_local_position_are_no_offboard_signal() -> None:
    """offboardCheck.cpp: the signal is lost when the setpoint asks for position control
    and the local position is invalid; rate setpoints need none."""
    b = Bench()
    b.vision = False
    b.run(0.1)
    b.rates_sp()
    assert Req.OFFBOARD_SIGNAL in b.v.available(b.now)
    b.v.handle(
        _Msg(
            "SET_POSITION_TARGET_LOCAL_NED",
            coordinate_frame=1,
            type_mask=0b0000_1111_1111_1000,
            x=0.0,
            y=0.0,
            z=-1.0,
            vx=0.0,
            vy=0.0,
            vz=0.0,
            afx=0.0,
            afy=0.0,
            afz=0.0,
            yaw=0.0,
            yaw_rate=0.0,
        ),
        b.now,
    )
    assert b.v.sp is not None and b.v.sp.kind == "position"
    assert Req.OFFBOARD_SIGNAL not in b.v.available(b.now)
