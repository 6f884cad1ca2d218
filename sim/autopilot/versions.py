"""The rules of ``sim.autopilot`` that differ between the PX4 releases it can be (pure, no
I/O): one :class:`Px4Rules` per ``px4_version``, read by the failsafe, the vehicle, the
MAVLink handlers, the telemetry and the parameter table. ``FIDELITY.md``'s section "v1.15
and v1.18" lists each rule with the PX4 file and the release it was read in.

How the versions were chosen: the stored PX4 files carry commits, not tags. A file is called
"v1.18-era" when it has features the v1.18.0 release notes (``docs/en/releases/1.18.md``)
list as new (``COM_FLTMODE_BOOT``, ``NAV_RCL_ACT`` = 7, ``COM_GNSSLOSS_ACT``,
``EKF2_SENS_EN``) and lacks the parameters they list as removed (``COM_RC_OVERRIDE``,
``COM_TAKEOFF_ACT``, ``COM_OBC_LOSS_T``); "v1.15-era" when it still has what v1.16 and v1.17
removed (``COM_POSCTL_NAVL``, ``COM_LKDOWN_TKO``, ``COM_IMB_PROP_ACT``). A change is dated
to the release whose notes name it.
"""

from __future__ import annotations

from dataclasses import dataclass

#: MAVLink commands v1.18 no longer answers (PX4-Autopilot #27251, #27252: "use
#: MAV_CMD_REQUEST_MESSAGE instead"): REQUEST_PROTOCOL_VERSION 519, REQUEST_AUTOPILOT_
#: CAPABILITIES 520, GET_HOME_POSITION 410, REQUEST_FLIGHT_INFORMATION 528,
#: REQUEST_STORAGE_INFORMATION 525
REQUEST_COMMANDS_REMOVED_IN_1_18 = frozenset({410, 519, 520, 525, 528})


@dataclass(frozen=True)
class Px4Rules:
    """What one PX4 release does where the releases differ."""

    version: str
    #: AUTOPILOT_VERSION.flight_sw_version's (major, minor, patch)
    autopilot_version: tuple[int, int, int]
    #: ``COM_POSCTL_NAVL`` picks Position's fallback (Altitude or Land); removed in v1.17
    #: (``failsafe.cpp`` ``checkModeFallback``: Position -> Altitude -> Stabilized only)
    posctl_navl: bool
    #: v1.17+ (#26391, "Offboard to Position (hold) mode change is no longer entered
    #: without RC"): a fallback to Position, Altitude or Stabilized while manual control is
    #: lost becomes ``NAV_RCL_ACT``'s action (``manualControlLossFallbackAction``)
    manual_fallback_needs_manual_control: bool
    #: ``NAV_DLL_ACT`` = 1 (Hold) clears on a mode change or disarm (v1.18-era
    #: ``fromNavDllOrRclActParam``), not when the link returns (v1.15-era)
    dll_hold_clears_on_mode_change: bool
    #: ``COM_DLL_EXCEPT``: modes in which GCS link loss is ignored (not in the v1.15-era
    #: ``failsafe.cpp``; present in the v1.17- and v1.18-era ``commander_params.yaml``)
    dll_exceptions: bool
    #: commands answered UNSUPPORTED (removed from the MAVLink receiver / commander)
    removed_commands: frozenset[int]
    #: ``MC_YAW_TQ_CUTOFF``: the yaw torque low-pass of ``mc_rate_control`` (v1.16,
    #: #24173); ``cascade.make_inner_loop`` leaves the filter out where it is False
    yaw_torque_cutoff: bool


_V1_15 = Px4Rules(
    version="1.15",
    autopilot_version=(1, 15, 0),
    posctl_navl=True,
    manual_fallback_needs_manual_control=False,
    dll_hold_clears_on_mode_change=False,
    dll_exceptions=False,
    removed_commands=frozenset(),
    yaw_torque_cutoff=False,
)

RULES: dict[str, Px4Rules] = {
    "1.13": Px4Rules(
        version="1.13",
        autopilot_version=(1, 13, 3),
        posctl_navl=True,
        manual_fallback_needs_manual_control=False,
        dll_hold_clears_on_mode_change=False,
        dll_exceptions=False,
        removed_commands=frozenset(),
        yaw_torque_cutoff=False,
    ),
    "1.15": _V1_15,
    "1.18": Px4Rules(
        version="1.18",
        # v1.18.0: the release notes of v1.18.0 are the newest seen; no later patch
        # release (no v1.18 tag in PX4/px4_msgs, whose release/1.18 tracks it)
        autopilot_version=(1, 18, 0),
        posctl_navl=False,
        manual_fallback_needs_manual_control=True,
        dll_hold_clears_on_mode_change=True,
        dll_exceptions=True,
        removed_commands=REQUEST_COMMANDS_REMOVED_IN_1_18,
        yaw_torque_cutoff=True,
    ),
}

#: the versions ``px4_version`` accepts, newest first (the first is the default)
VERSIONS: tuple[str, ...] = ("1.18", "1.15", "1.13")
DEFAULT_VERSION = VERSIONS[0]


def rules_for(version: str) -> Px4Rules:
    """The rules of ``version`` ("1.18", "1.15" or "1.13"); a clear error otherwise."""
    try:
        return RULES[version]
    except KeyError:
        raise ValueError(
            f"px4_version {version!r} is not emulated (one of {', '.join(VERSIONS)})"
        ) from None


def flight_sw_version(version: str) -> int:
    """AUTOPILOT_VERSION.flight_sw_version: (major << 24) | (minor << 16) | (patch << 8) |
    type, type 255 = FIRMWARE_VERSION_TYPE_OFFICIAL (``src/lib/version/version.c``)."""
    major, minor, patch = rules_for(version).autopilot_version
    return (major << 24) | (minor << 16) | (patch << 8) | 255
