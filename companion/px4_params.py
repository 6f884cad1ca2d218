"""The PX4 parameters the service relies on: what each must be, why, and what ``companion
px4 apply`` sets (pure: values in, findings out; the MAVSDK reads are in
:mod:`companion.io.px4_setup`).

Each rule names the PX4 source that makes it matter. Defaults quoted are PX4 v1.15's
(``module.yaml`` / ``*_params.c`` of each module). A *dangerous* rule is one the service's
pre-arm check refuses to take off with: a value that would not bring the vehicle down on a
failure, fly it somewhere else, or keep it from flying mocap-only at all.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class Px4Context:
    """What the checks need to know about this vehicle and its link."""

    #: the MAVLink instance the companion is wired to (``MAV_<i>_*``): TELEM2 is instance 1
    mavlink_instance: int = 1
    #: the vehicle model's hover thrust (0..1) that ``MPC_THR_HOVER`` must match
    hover_thrust_norm: float | None = None
    #: the mocap-to-PX4 delay the service measured or was told (ms, ``EKF2_EV_DELAY``)
    ev_delay_ms: float = 10.0
    #: the vehicle has an RC transmitter (else stick input is disabled)
    has_rc: bool = False
    #: ``[px4] link = "zenoh"``: the ``ZENOH_DOMAIN_ID`` the service looks in (None: the
    #: MAVLink link, the Zenoh module's parameters are not checked)
    zenoh_domain_id: int | None = None


@dataclass(frozen=True)
class ParamRule:
    name: str
    needed: str  # the value needed, in words
    why: str
    ok: Callable[[float], bool]
    apply_value: float | None  # what ``apply`` sets (None: apply cannot fix it)
    dangerous: bool = True


@dataclass(frozen=True)
class Finding:
    name: str
    value: float | None  # None: PX4 does not have the parameter (or did not answer)
    needed: str
    why: str
    ok: bool
    dangerous: bool
    apply_value: float | None

    def line(self) -> str:
        found = "missing" if self.value is None else _fmt(self.value)
        mark = "ok  " if self.ok else ("FAIL" if self.dangerous else "warn")
        return f"{mark} {self.name:<16} {found:>10}  needs {self.needed}: {self.why}"


def _fmt(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else f"{x:.4g}"


def _bits(mask: int) -> Callable[[float], bool]:
    return lambda v: (int(v) & mask) == mask


def rules(ctx: Px4Context) -> list[ParamRule]:
    """Every parameter the service relies on, for this vehicle and link."""
    i = ctx.mavlink_instance
    out = [
        ParamRule(
            "EKF2_EV_CTRL", "bits 1|2|8 (horizontal, vertical position, yaw) set",
            "EKF2 fuses the mocap poses only where these bits say (default 0: none)",
            _bits(1 | 2 | 8), 15.0,
        ),
        ParamRule(
            "EKF2_HGT_REF", "3 (vision)",
            "a barometer drifts by decimetres indoors; height must come from the mocap",
            lambda v: int(v) == 3, 3.0,
        ),
        ParamRule(
            "EKF2_EV_DELAY", f"{ctx.ev_delay_ms:.0f} ms +- 20 ms (the measured mocap delay)",
            "EKF2 fuses a pose at its sample time minus this delay",
            lambda v: abs(v - ctx.ev_delay_ms) <= 20.0, round(ctx.ev_delay_ms), dangerous=False,
        ),
        ParamRule(
            "EKF2_GPS_CTRL", "0 (no GNSS)",
            "a mocap-only vehicle must not fuse a GNSS it may pick up near a window",
            lambda v: int(v) == 0, 0.0, dangerous=False,
        ),
        ParamRule(
            "COM_RC_IN_MODE", "0-3 (RC)" if ctx.has_rc else "4 (stick input disabled)",
            "without RC, a joystick or RC found later would take over Position mode",
            (lambda v: int(v) in (0, 1, 2, 3)) if ctx.has_rc else (lambda v: int(v) == 4),
            3.0 if ctx.has_rc else 4.0, dangerous=False,
        ),
        ParamRule(
            "COM_RCL_EXCEPT", "bit 4 (Offboard) set",
            "an RC loss in Offboard must not start Return (NAV_RCL_ACT default 2)",
            _bits(4), 4.0, dangerous=ctx.has_rc,
        ),
        ParamRule(
            "COM_OF_LOSS_T", "0.2-1.0 s",
            "how soon PX4 acts when the setpoints stop (MAVSDK re-sends every 50 ms)",
            lambda v: 0.2 <= v <= 1.0, 0.5,
        ),
        ParamRule(
            "COM_OBL_RC_ACT", "4 (Land)",
            "offboard loss must land: 0-2 hover or drift with no pilot, 3 Return and 5 "
            "Hold climb or fly off once the EKF origin is set, 6-7 drop the vehicle",
            lambda v: int(v) == 4, 4.0,
        ),
        ParamRule(
            "NAV_DLL_ACT", "0 (off) or 3 (Land)",
            "with no ground station every value > 0 refuses arming; 1 Hold, 2 Return",
            lambda v: int(v) in (0, 3), 0.0,
        ),
        ParamRule(
            "COM_DISARM_PRFLT", "<= 0 (off) or >= 5 s",
            "PX4 disarms this long after arming without a takeoff (the service's "
            "pre-stream and offboard start take about 1.5 s)",
            lambda v: v <= 0.0 or v >= 5.0, 10.0,
        ),
        ParamRule(
            "RTL_RETURN_ALT", "<= 3 m",
            "Return climbs to this height above home (default 60 m: a lab's ceiling)",
            lambda v: v <= 3.0, 1.5, dangerous=False,
        ),
        ParamRule(
            f"MAV_{i}_CONFIG", "not 0 (enabled)",
            f"the companion's link is MAVLink instance {i}",
            lambda v: int(v) != 0, 102.0 if i == 1 else None,
        ),
        ParamRule(
            f"MAV_{i}_MODE", "2 (Onboard)",
            "Onboard streams attitude at 100 Hz and HIGHRES_IMU at 50 Hz (Normal much less)",
            lambda v: int(v) == 2, 2.0,
        ),
        ParamRule(
            f"MAV_{i}_RATE", "0 (baud / 20) or >= 20000 B/s",
            "setpoints, mocap and telemetry need about 15 kB/s",
            lambda v: int(v) == 0 or v >= 20000.0, 0.0, dangerous=False,
        ),
        *(
            ParamRule(
                name, ">= 4 1/s (PX4's default 6.5)",
                "on a slow link the service sends attitude setpoints, which PX4's attitude "
                "loop (mc_att_control) flies; PX4's autotuner sets 1 / (60 deg x rate P), "
                "about 2 on a vehicle with high rate gains: a 0.5 s lag",
                lambda v: v >= 4.0, 6.5, dangerous=False,
            )
            for name in ("MC_ROLL_P", "MC_PITCH_P")
        ),
    ]  # fmt: skip
    if ctx.hover_thrust_norm is not None:
        h = ctx.hover_thrust_norm
        out.append(
            ParamRule(
                "MPC_THR_HOVER", f"{h:.2f} +- 0.05 (the vehicle model's hover thrust)",
                "PX4's Hold, Land and Takeoff start from it; far off, they sag or jump",
                lambda v: abs(v - h) <= 0.05, round(h, 3), dangerous=False,
            )
        )  # fmt: skip
    if ctx.zenoh_domain_id is not None:
        out += _zenoh_rules(ctx.zenoh_domain_id)
    return out


def _zenoh_rules(domain_id: int) -> list[ParamRule]:
    """PX4's Zenoh module (``src/modules/zenoh``: ``module.yaml``, ``zenoh_params.yaml``;
    PX4 1.17+, in builds with ``CONFIG_MODULES_ZENOH``, e.g. ``px4_sitl_zenoh``): a PX4
    without it has neither parameter ("missing"). Not dangerous: without them the service
    finds no PX4 on the bridge and never gets this far."""
    return [
        ParamRule(
            "ZENOH_ENABLE", "1", "the Zenoh bridge runs only when enabled (default 0; "
            "takes effect after a reboot)", lambda v: int(v) == 1, 1.0, dangerous=False,
        ),
        ParamRule(
            "ZENOH_DOMAIN_ID", f"{domain_id} (px4.zenoh_domain_id)",
            "the first chunk of every key the bridge uses (default 0)",
            lambda v: int(v) == domain_id, float(domain_id), dangerous=False,
        ),
    ]  # fmt: skip


def check(values: Mapping[str, float | None], ctx: Px4Context) -> list[Finding]:
    """One finding per rule for the parameter values read from PX4."""
    out = []
    for r in rules(ctx):
        v = values.get(r.name)
        ok = v is not None and math.isfinite(v) and r.ok(v)
        out.append(Finding(r.name, v, r.needed, r.why, ok, r.dangerous, r.apply_value))
    return out


def values_to_apply(ctx: Px4Context) -> dict[str, float]:
    """The value ``apply`` sets for each rule it can fix (PX4 as ``apply`` leaves it)."""
    return {r.name: r.apply_value for r in rules(ctx) if r.apply_value is not None}


def refusal(findings: list[Finding]) -> str:
    """The pre-arm refusal for the dangerous parameters that are wrong ("" if none)."""
    bad = [f for f in findings if f.dangerous and not f.ok]
    if not bad:
        return ""
    names = ", ".join(
        f"{f.name} = {'missing' if f.value is None else _fmt(f.value)} (needs {f.needed})"
        for f in bad
    )
    return f"PX4 parameters: {names}; run `companion px4 apply`"
