"""PX4 v1.15's rules beside v1.18's, as ``sim.autopilot`` emulates them (``px4_version``,
:mod:`sim.autopilot.versions`) and as ``companion px4 check`` knows them
(:mod:`companion.px4_params`). Each test shows both versions and is a row of the table
"v1.15 and v1.18" in ``sim/autopilot/FIDELITY.md``.
"""

from __future__ import annotations

from typing import Any

import pytest

from companion.io.px4_setup import version_of
from companion.px4_params import Px4Context, check, names_to_read, refusal, values_to_apply
from sim.autopilot.failsafe import Action, FailsafeState, fall_through, mode_fallback
from sim.autopilot.mode_requirements import Req
from sim.autopilot.modes import FlightMode as F
from sim.autopilot.params import ParamStore, specs_for
from sim.autopilot.settings import AutopilotConfig
from sim.autopilot.versions import RULES, flight_sw_version, rules_for
from tests.unit.test_px4_commander import ATT, GLOBAL, LOCAL, Bench

pytestmark = pytest.mark.unit

V115, V118 = rules_for("1.15"), rules_for("1.18")
UNSUPPORTED, ACCEPTED = 3, 0


# --- the version itself -------------------------------------------------------------------


def test_the_default_px4_is_1_18_0_and_1_15_0_on_request() -> None:
    assert AutopilotConfig().px4_version == "1.18"
    assert flight_sw_version("1.18") == (1 << 24) | (18 << 16) | (0 << 8) | 255
    assert flight_sw_version("1.15") == (1 << 24) | (15 << 16) | 255
    assert set(RULES) == {"1.13", "1.15", "1.18"}
    with pytest.raises(ValueError, match="not emulated"):
        rules_for("1.16")
    for version, minor in (("1.15", 15), ("1.18", 18)):
        b = Bench(px4_version=version)
        assert b.command(512, 148.0) == ACCEPTED  # REQUEST_MESSAGE AUTOPILOT_VERSION
        (msg,) = b.sent("AUTOPILOT_VERSION")
        assert (msg.flight_sw_version >> 16) & 0xFF == minor


def test_v1_18_answers_the_removed_request_commands_unsupported() -> None:
    """v1.18 (#27251, #27252) dropped REQUEST_AUTOPILOT_CAPABILITIES (520) and the other
    legacy requestors for REQUEST_MESSAGE; v1.15 answers 520 with AUTOPILOT_VERSION."""
    old, new = Bench(px4_version="1.15"), Bench(px4_version="1.18")
    assert old.command(520, 1.0) == ACCEPTED and old.sent("AUTOPILOT_VERSION")
    assert new.command(520, 1.0) == UNSUPPORTED and not new.sent("AUTOPILOT_VERSION")
    for cmd in (410, 519, 525, 528):
        assert new.command(cmd, 1.0) == UNSUPPORTED
    assert new.command(512, 148.0) == ACCEPTED and new.sent("AUTOPILOT_VERSION")


# --- the failsafe (failsafe.cpp, failsafe.h) --------------------------------------------------


def _fallback(rules: Any, mode: F, avail: Req, obl: int, **kw: Any) -> Action:
    a = mode_fallback(mode, avail, com_obl_rc_act=obl, com_posctl_navl=0, rules=rules, **kw)
    return fall_through(a, avail)


def test_offboard_loss_to_position_without_rc_is_nav_rcl_act_on_1_18() -> None:
    """COM_OBL_RC_ACT = 0 (Position, PX4's default): v1.15 flies Position with no pilot;
    v1.17+ (#26391) carries out NAV_RCL_ACT instead when there is no manual control
    (default 2 Return: Land without an EKF origin)."""
    assert _fallback(V115, F.OFFBOARD, LOCAL, 0) is Action.FALLBACK_POSCTL
    assert _fallback(V115, F.OFFBOARD, GLOBAL, 0) is Action.FALLBACK_POSCTL
    assert _fallback(V118, F.OFFBOARD, LOCAL, 0) is Action.LAND  # Return cannot run
    assert _fallback(V118, F.OFFBOARD, GLOBAL, 0) is Action.RTL
    assert _fallback(V118, F.OFFBOARD, GLOBAL, 1, nav_rcl_act=3) is Action.LAND
    assert _fallback(V118, F.OFFBOARD, GLOBAL, 2, nav_rcl_act=1) is Action.HOLD
    # with stick input the manual fallback stays
    stick = GLOBAL | Req.MANUAL_CONTROL
    assert _fallback(V118, F.OFFBOARD, stick, 0) is Action.FALLBACK_POSCTL
    # what is not a manual mode is the same in both
    for obl, want in ((4, Action.LAND), (5, Action.HOLD), (7, Action.DISARM)):
        assert _fallback(V115, F.OFFBOARD, GLOBAL, obl) is want
        assert _fallback(V118, F.OFFBOARD, GLOBAL, obl) is want
    # NAV_RCL_ACT = 7 ("Hold mode (no failsafe)") is no action in fromNavDllOrRclActParam
    assert _fallback(V118, F.OFFBOARD, GLOBAL, 0, nav_rcl_act=7) is Action.NONE


def test_position_loss_has_no_com_posctl_navl_on_1_18() -> None:
    """v1.15: COM_POSCTL_NAVL = 1 lands (then descends) when Position loses its position;
    v1.17+ removed it: Position -> Altitude -> Stabilized, and without stick input
    NAV_RCL_ACT's action."""
    no_pos = ATT | Req.LOCAL_ALT
    navl1 = {"com_posctl_navl": 1, "com_obl_rc_act": 4}
    assert mode_fallback(F.POSCTL, ATT, rules=V115, **navl1) is Action.DESCEND
    assert mode_fallback(F.POSCTL, ATT, rules=V118, **navl1) is Action.RTL  # NAV_RCL_ACT 2
    stick = Req.MANUAL_CONTROL
    assert mode_fallback(F.POSCTL, no_pos | stick, rules=V118, **navl1) is Action.FALLBACK_ALTCTL
    assert mode_fallback(F.POSCTL, ATT | stick, rules=V118, **navl1) is Action.FALLBACK_STAB
    assert "COM_POSCTL_NAVL" in ParamStore(specs_for("1.15"))
    assert "COM_POSCTL_NAVL" not in ParamStore(specs_for("1.18"))
    with pytest.raises(ValueError, match="unknown PX4 parameter 'COM_POSCTL_NAVL'"):
        Bench(px4_version="1.18", COM_POSCTL_NAVL=1)


def _update(fs: FailsafeState, t: float, **kw: Any) -> Action:
    args: dict[str, Any] = {
        "armed": True,
        "user_mode": F.OFFBOARD,
        "available": GLOBAL | Req.OFFBOARD_SIGNAL,
        "com_obl_rc_act": 4,
        "com_posctl_navl": 0,
        "nav_dll_act": 1,
        "gcs_lost": False,
        "com_fail_act_t_s": 0.0,
    }
    args.update(kw)
    return fs.update(t, **args)


def test_link_loss_hold_clears_with_the_link_on_1_15_and_on_a_mode_change_on_1_18() -> None:
    old, new = FailsafeState(rules=V115), FailsafeState(rules=V118)
    for fs in (old, new):
        assert _update(fs, 0.0, gcs_lost=True) is Action.HOLD
    assert _update(old, 1.0) is Action.NONE  # v1.15: WhenConditionClears
    assert _update(new, 1.0) is Action.HOLD  # v1.18: OnModeChangeOrDisarm
    new.user_mode_changed()
    assert _update(new, 1.1) is Action.NONE


def test_com_dll_except_ignores_link_loss_in_offboard_on_1_18_only() -> None:
    for rules, want in ((V115, Action.LAND), (V118, Action.NONE)):
        fs = FailsafeState(rules=rules)
        got = _update(fs, 0.0, gcs_lost=True, nav_dll_act=3, com_dll_except=4)
        assert got is want, rules.version
    fs = FailsafeState(rules=V118)  # bit 2 is Offboard only: Hold still acts
    assert _update(fs, 0.0, gcs_lost=True, nav_dll_act=3, com_dll_except=4, user_mode=F.HOLD) is (
        Action.LAND
    )
    assert "COM_DLL_EXCEPT" in ParamStore(specs_for("1.18"))
    assert "COM_DLL_EXCEPT" not in ParamStore(specs_for("1.15"))


@pytest.mark.sim
def test_the_vehicle_lands_on_offboard_loss_with_com_obl_rc_act_0_on_1_18_only() -> None:
    """The whole commander: armed in Offboard, the setpoints stop; with PX4's default
    COM_OBL_RC_ACT = 0 v1.15 switches to Position, v1.18 lands (NAV_RCL_ACT 2 Return, no
    origin)."""
    for version, want in (("1.15", F.POSCTL), ("1.18", F.LAND)):
        b = Bench(px4_version=version, COM_OBL_RC_ACT=0)
        b.run(0.1)
        b.rates_sp()
        assert b.command(176, 1.0, 6.0, 0.0) == ACCEPTED  # Offboard
        assert b.command(400, 1.0) == ACCEPTED
        b.run(0.5, every=lambda s: s.rates_sp())
        assert b.v.mode is F.OFFBOARD
        b.run(1.2)  # no setpoint for longer than COM_OF_LOSS_T
        assert b.v.mode is want, (version, b.v.mode)


# --- the parameters -----------------------------------------------------------------------


def test_each_version_has_its_own_parameter_table() -> None:
    old, new = ParamStore(specs_for("1.15")), ParamStore(specs_for("1.18"))
    for name in ("COM_RC_OVERRIDE", "COM_RC_STICK_OV", "COM_OBC_LOSS_T", "COM_TAKEOFF_ACT"):
        assert name in old and name not in new
    for name in ("MAN_OVERRIDE_SPD", "COM_FLTMODE_BOOT", "EKF2_SENS_EN", "ZENOH_ENABLE"):
        assert name not in old and name in new
    # the Zenoh bridge's parameters at PX4's defaults (zenoh module.yaml, zenoh_params.yaml)
    zenoh = {n: new.get(n) for n in new.names() if n.startswith("ZENOH_")}
    assert zenoh == {
        "ZENOH_ENABLE": 0,
        "ZENOH_DOMAIN_ID": 0,
        "ZENOH_PUB_CC": 0,
        "ZENOH_PUB_REL": 1,
        "ZENOH_PUB_EXPR": 0,
        "ZENOH_PUB_PRIO": 5,
    }
    assert new.get("COM_FLTMODE_BOOT") == 4  # Hold, where the shim boots
    assert (old.get("MAV_PROTO_VER"), new.get("MAV_PROTO_VER")) == (0, 2)
    # COM_RC_IN_MODE 5-8 (source priorities) and NAV_RCL_ACT 7 exist on v1.18 only
    for name, value in (("COM_RC_IN_MODE", 8), ("NAV_RCL_ACT", 7)):
        new.set(name, value)
        with pytest.raises(ValueError, match="outside"):
            old.set(name, value)
    # EKF2_NOAID_TOUT: at most 10 s in the v1.18-era ekf2 module.yaml
    new.set("EKF2_NOAID_TOUT", 10_000_000)
    with pytest.raises(ValueError, match="outside"):
        new.set("EKF2_NOAID_TOUT", 20_000_000)
    old.set("EKF2_NOAID_TOUT", 20_000_000)
    # the shared ones are the same
    for name in ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "EKF2_EV_CTRL", "EKF2_HGT_REF", "NAV_DLL_ACT"):
        assert old.spec(name) == new.spec(name)


# --- companion px4 check (companion.px4_params) -----------------------------------------------


def _all_zero(ctx: Px4Context) -> dict[str, float | None]:
    return {n: 0.0 for n in names_to_read(ctx)}


def test_the_check_asks_each_px4_version_for_its_own_parameters() -> None:
    old = Px4Context(px4_version=(1, 15, 0), has_rc=True)
    new = Px4Context(px4_version=(1, 18, 0), has_rc=True)
    assert "COM_RC_OVERRIDE" in names_to_read(old) and "MAN_OVERRIDE_SPD" not in names_to_read(old)
    assert "MAN_OVERRIDE_SPD" in names_to_read(new) and "COM_RC_OVERRIDE" not in names_to_read(new)
    f_old = {f.name: f for f in check(_all_zero(old), old)}
    f_new = {f.name: f for f in check(_all_zero(new), new)}
    assert f_old["MAN_OVERRIDE_SPD"].absent and f_old["MAN_OVERRIDE_SPD"].ok
    assert "not in this PX4 version" in f_old["MAN_OVERRIDE_SPD"].line()
    assert "missing" not in f_old["MAN_OVERRIDE_SPD"].line()
    assert f_new["COM_RC_OVERRIDE"].absent and not f_new["MAN_OVERRIDE_SPD"].absent
    assert "MAN_OVERRIDE_SPD" in values_to_apply(new)
    assert "MAN_OVERRIDE_SPD" not in values_to_apply(old)
    # COM_RC_IN_MODE 5 (RC priority) is RC on v1.18, not a value v1.15 has
    v5 = {"COM_RC_IN_MODE": 5.0}
    assert next(f for f in check(v5, new) if f.name == "COM_RC_IN_MODE").ok
    assert not next(f for f in check(v5, old) if f.name == "COM_RC_IN_MODE").ok
    # an unknown version is checked as the newest known
    assert names_to_read(Px4Context(has_rc=True)) == names_to_read(new)


def test_the_zenoh_link_checks_pxs_zenoh_bridge_parameters() -> None:
    mav = Px4Context(px4_version=(1, 18, 0))
    zen = Px4Context(px4_version=(1, 18, 0), link="zenoh", zenoh_domain_id=7)
    assert not any(n.startswith("ZENOH_") for n in names_to_read(mav))
    assert {"ZENOH_ENABLE", "ZENOH_DOMAIN_ID"} <= set(names_to_read(zen))
    stock = {"ZENOH_ENABLE": 0.0, "ZENOH_DOMAIN_ID": 0.0}
    bad = {f.name: f for f in check(stock, zen) if not f.ok and f.name.startswith("ZENOH_")}
    assert set(bad) == {"ZENOH_ENABLE", "ZENOH_DOMAIN_ID"} and bad["ZENOH_ENABLE"].dangerous
    assert (
        values_to_apply(zen)["ZENOH_ENABLE"] == 1 and values_to_apply(zen)["ZENOH_DOMAIN_ID"] == 7
    )
    good = {f.name: f for f in check({"ZENOH_ENABLE": 1.0, "ZENOH_DOMAIN_ID": 7.0}, zen)}
    assert good["ZENOH_ENABLE"].ok and good["ZENOH_DOMAIN_ID"].ok
    # PX4 1.15 has no Zenoh bridge: not asked for, and a refusal that says why
    old = Px4Context(px4_version=(1, 15, 0), link="zenoh")
    assert not any(n.startswith("ZENOH_") for n in names_to_read(old))
    findings = check({}, old)
    f = next(f for f in findings if f.name == "ZENOH_ENABLE")
    assert f.absent and not f.ok and "not in this PX4 version" in f.line()
    assert "ZENOH_ENABLE = not in this PX4 version" in refusal(findings)
    with pytest.raises(ValueError, match="PX4 link 'dds'"):
        Px4Context(link="dds")
    with pytest.raises(ValueError, match="zenoh_domain_id"):
        Px4Context(zenoh_domain_id=300)


def test_version_of_waits_for_autopilot_version() -> None:
    class V:
        flight_sw_major, flight_sw_minor, flight_sw_patch = 1, 18, 0

    calls: list[int] = []

    def get() -> V:
        calls.append(1)
        if len(calls) < 3:
            raise RuntimeError("not received yet")
        return V()

    assert version_of(get, timeout_s=2.0) == (1, 18, 0)

    def never() -> V:
        raise RuntimeError("no")

    assert version_of(never, timeout_s=0.2) is None
