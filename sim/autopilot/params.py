"""The PX4 parameters the shim emulates, and their MAVLink PARAM protocol encoding.

Names, types, defaults and ranges follow PX4's parameter metadata (v1.14; the commander,
EKF2 and MAVLink ones added for the "Stock PX4" issue are v1.15's). :func:`specs_for` gives
each ``px4_version`` its own table: :data:`PX4_PARAMS` (what v1.15 and v1.18 share, as
v1.15 has them) with :data:`VERSION_PARAMS`' changes on top (FIDELITY.md, "v1.15 and
v1.18"). ``REAL32``
parameters travel as floats; ``INT32`` ones are *bytewise* encoded in PARAM_VALUE's float
field (the bits of the int32 reinterpreted as a float), as PX4 does and as MAVSDK expects
from an autopilot that announces ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``.

The inner-loop gains (``MC_*``) are registered by
:func:`sim.autopilot.cascade.register_inner_loop_params` from the rate controller's
defaults; the position-controller gains (``MPC_*``) are PX4's defaults, except
``MPC_THR_HOVER``, which the vehicle sets from the model it is *told* (PX4's hover thrust
estimator would converge to the true value; the velocity integrator absorbs the rest).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True, slots=True)
class ParamSpec:
    name: str
    default: float
    lo: float
    hi: float
    is_int: bool = False
    unit: str = ""
    doc: str = ""

    @property
    def mav_type(self) -> int:
        return MAV_PARAM_TYPE_INT32 if self.is_int else MAV_PARAM_TYPE_REAL32


#: PX4 parameters owned by the shim itself (commander, estimator, position control).
PX4_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("COM_OF_LOSS_T", 1.0, 0.0, 60.0, unit="s", doc="offboard loss timeout"),
    ParamSpec("COM_OBL_RC_ACT", 0, 0, 7, is_int=True, doc="offboard loss action"),
    ParamSpec("COM_FAIL_ACT_T", 5.0, 0.0, 25.0, unit="s", doc="failsafe hold before action"),
    ParamSpec("COM_DISARM_LAND", 2.0, -1.0, 20.0, unit="s", doc="auto disarm after landing"),
    ParamSpec("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, unit="s", doc="auto disarm before takeoff"),
    ParamSpec("COM_RC_IN_MODE", 3, 0, 4, is_int=True, doc="stick input: 3 RC or joystick, 4 none"),
    ParamSpec("NAV_RCL_ACT", 2, 1, 6, is_int=True, doc="manual control loss: 1 hold 2 rtl 3 land"),
    ParamSpec(
        "COM_RCL_EXCEPT", 0, 0, 7, is_int=True, doc="RC loss ignored: 1 mission 2 hold 4 offb"
    ),
    ParamSpec("COM_POSCTL_NAVL", 0, 0, 1, is_int=True, doc="Position loss: 0 Altitude, 1 Land"),
    ParamSpec("COM_DL_LOSS_T", 10.0, 5.0, 300.0, unit="s", doc="GCS link loss timeout"),
    ParamSpec("NAV_DLL_ACT", 0, 0, 6, is_int=True, doc="GCS link loss: 0 off 1 hold 2 rtl 3 land"),
    ParamSpec("RTL_RETURN_ALT", 60.0, 0.0, 1000.0, unit="m", doc="Return climbs to this"),
    ParamSpec("EKF2_EV_CTRL", 0, 0, 15, is_int=True, doc="vision: 1 hpos 2 vpos 4 vel 8 yaw"),
    ParamSpec("EKF2_HGT_REF", 1, 0, 3, is_int=True, doc="height reference: 0 baro 1 GNSS 3 vision"),
    ParamSpec("EKF2_EV_DELAY", 0.0, 0.0, 300.0, unit="ms", doc="vision measurement delay"),
    ParamSpec("EKF2_GPS_CTRL", 7, 0, 15, is_int=True, doc="GNSS aiding bits"),
    ParamSpec("EKF2_NOAID_TOUT", 5_000_000, 500_000, 50_000_000, is_int=True, unit="us"),
    ParamSpec("EKF2_EVP_NOISE", 0.1, 0.01, 10.0, unit="m", doc="vision position noise (min)"),
    ParamSpec("EKF2_EVP_GATE", 5.0, 1.0, 100.0, unit="SD", doc="vision position gate"),
    ParamSpec("EKF2_DELAY_MAX", 200.0, 0.0, 1000.0, unit="ms", doc="the fusion horizon"),
    # the MAVLink instances of a flight controller (src/modules/mavlink/module.yaml):
    # instance 0 TELEM1 Normal 1200 B/s, instance 1 disabled (Onboard, rate 0 = baud / 20)
    ParamSpec("MAV_0_CONFIG", 101, 0, 1000, is_int=True, doc="serial port of instance 0"),
    ParamSpec("MAV_0_MODE", 0, 0, 12, is_int=True, doc="0 Normal 2 Onboard"),
    ParamSpec("MAV_0_RATE", 1200, 0, 10_000_000, is_int=True, unit="B/s"),
    ParamSpec("MAV_1_CONFIG", 0, 0, 1000, is_int=True, doc="instance 1 port (102 TELEM2)"),
    ParamSpec("MAV_1_MODE", 2, 0, 12, is_int=True, doc="0 Normal 2 Onboard"),
    ParamSpec("MAV_1_RATE", 0, 0, 10_000_000, is_int=True, unit="B/s", doc="0: baud / 20"),
    ParamSpec("MPC_THR_HOVER", 0.5, 0.1, 0.8, unit="norm", doc="hover thrust"),
    ParamSpec("MPC_THR_MIN", 0.12, 0.05, 1.0, unit="norm"),
    ParamSpec("MPC_MANTHR_MIN", 0.08, 0.0, 1.0, unit="norm", doc="land detector, manual"),
    ParamSpec("MPC_THR_MAX", 1.0, 0.0, 1.0, unit="norm"),
    ParamSpec("MPC_THR_XY_MARG", 0.3, 0.0, 0.5, unit="norm"),
    ParamSpec("MPC_XY_P", 0.95, 0.0, 2.0, unit="1/s"),
    ParamSpec("MPC_Z_P", 1.0, 0.0, 1.5, unit="1/s"),
    ParamSpec("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0, unit="1/s"),
    ParamSpec("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, unit="1/s^2"),
    ParamSpec("MPC_XY_VEL_D_ACC", 0.2, 0.0, 2.0, unit="1"),
    ParamSpec("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, unit="1/s"),
    ParamSpec("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, unit="1/s^2"),
    ParamSpec("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, unit="1"),
    ParamSpec("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, unit="m/s"),
    ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, unit="m/s"),
    ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, unit="m/s"),
    ParamSpec("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, unit="deg"),
    ParamSpec("MPC_LAND_SPEED", 0.7, 0.6, 4.0, unit="m/s"),
    ParamSpec("MPC_TKO_SPEED", 1.5, 1.0, 5.0, unit="m/s"),
    ParamSpec("MIS_TAKEOFF_ALT", 2.5, 0.0, 100.0, unit="m"),
    ParamSpec("LNDMC_TRIG_TIME", 1.0, 0.1, 10.0, unit="s"),
    ParamSpec("MAV_SYS_ID", 1, 1, 250, is_int=True, doc="read only in the shim"),
)

READ_ONLY = frozenset({"MAV_SYS_ID"})

#: v1.15 only (removed by v1.18): the names and the parameters that v1.18 changed
_ONLY_1_15: tuple[ParamSpec, ...] = (
    # commander_params.yaml (v1.17-era: still there); removed by #27041 (MAN_OVERRIDE_SPD)
    ParamSpec("COM_RC_OVERRIDE", 1, 0, 3, is_int=True, doc="stick override: 1 auto 2 offboard"),
    ParamSpec("COM_RC_STICK_OV", 30.0, 5.0, 80.0, unit="%", doc="stick override threshold"),
    # removed by #27261 (always 5 s) and #26808 (always Hold after takeoff)
    ParamSpec("COM_OBC_LOSS_T", 5.0, 0.0, 60.0, unit="s", doc="onboard computer loss"),
    ParamSpec("COM_TAKEOFF_ACT", 0, 0, 1, is_int=True, doc="after takeoff: 0 Hold 1 Mission"),
    # mavlink module.yaml: 0 = v1 until the peer speaks v2 (v1.17 notes: "now defaults to 2")
    ParamSpec("MAV_PROTO_VER", 0, 0, 2, is_int=True, doc="0 v1 then v2, 1 v1, 2 v2"),
)

#: v1.18 (read in its v1.18-era module files); a name also in PX4_PARAMS replaces it
_ONLY_1_18: tuple[ParamSpec, ...] = (
    # commander_params.yaml: 5-8 the manual control source priorities (v1.17)
    ParamSpec("COM_RC_IN_MODE", 3, 0, 8, is_int=True, doc="stick input: 3 RC or joystick, 4 none"),
    # 7 "Hold mode (no failsafe)" (#27792)
    ParamSpec("NAV_RCL_ACT", 2, 1, 7, is_int=True, doc="manual control loss: 1 hold 2 rtl 3 land"),
    ParamSpec("COM_DLL_EXCEPT", 0, 0, 31, is_int=True, doc="GCS loss ignored: 1 mission 4 offb"),
    ParamSpec("COM_FLTMODE_BOOT", 4, 0, 30, is_int=True, doc="mode at boot: 4 Hold"),
    # manual_control: stick speed (1/s) that takes over, negative off (#27041); PX4's range
    # was not read (only the default and "negative to disable")
    ParamSpec("MAN_OVERRIDE_SPD", 1.0, -1.0, 10.0, unit="1/s", doc="stick override speed"),
    # ekf2 module.yaml (v1.18-era): the dead-reckoning limit's maximum is 10 s there
    ParamSpec("EKF2_NOAID_TOUT", 5_000_000, 500_000, 10_000_000, is_int=True, unit="us"),
    # ekf2 module.yaml: which fusion sources are enabled (#26739, replaces EKF2_EN_BOOT)
    ParamSpec("EKF2_SENS_EN", 8191, 0, 8191, is_int=True, doc="fusion sources enabled"),
    ParamSpec("MAV_PROTO_VER", 2, 0, 2, is_int=True, doc="0 v1 then v2, 1 v1, 2 v2"),
    # src/modules/zenoh/module.yaml and zenoh_params.yaml (PX4's defaults; the bridge is a
    # build variant, px4_sitl_zenoh, started when ZENOH_ENABLE = 1 after a reboot)
    ParamSpec("ZENOH_ENABLE", 0, 0, 1, is_int=True, doc="the Zenoh bridge (reboot)"),
    ParamSpec("ZENOH_DOMAIN_ID", 0, 0, 232, is_int=True, doc="rmw_zenoh domain id"),
    ParamSpec("ZENOH_PUB_CC", 0, 0, 1, is_int=True, doc="congestion control: 0 drop 1 block"),
    ParamSpec("ZENOH_PUB_REL", 1, 0, 1, is_int=True, doc="0 reliable 1 best effort"),
    ParamSpec("ZENOH_PUB_EXPR", 0, 0, 1, is_int=True, doc="express mode"),
    ParamSpec("ZENOH_PUB_PRIO", 5, 1, 7, is_int=True, doc="priority: 1 real time .. 7 background"),
)

#: per ``px4_version``: (parameters added or replaced, names removed) against PX4_PARAMS
VERSION_PARAMS: dict[str, tuple[tuple[ParamSpec, ...], frozenset[str]]] = {
    "1.13": (_ONLY_1_15, frozenset()),
    "1.15": (_ONLY_1_15, frozenset()),
    # COM_POSCTL_NAVL: gone from the v1.18-era commander_params.yaml and failsafe.cpp (v1.17)
    "1.18": (_ONLY_1_18, frozenset({"COM_POSCTL_NAVL"})),
}


def specs_for(version: str) -> tuple[ParamSpec, ...]:
    """The parameter table of one ``px4_version``, in PX4_PARAMS' order, new ones last."""
    if version not in VERSION_PARAMS:
        raise ValueError(f"no parameter table for PX4 {version!r}")
    changed, removed = VERSION_PARAMS[version]
    by_name = {s.name: s for s in changed}
    out = [by_name.pop(s.name, s) for s in PX4_PARAMS if s.name not in removed]
    return (*out, *by_name.values())


def encode_value(spec: ParamSpec, value: float) -> float:
    """The float that goes into PARAM_VALUE.param_value (bytewise for INT32)."""
    if spec.is_int:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_value(param_type: int, raw: float) -> float:
    """Inverse of :func:`encode_value` for an incoming PARAM_SET.

    MAV_PARAM_TYPE 1 UINT8, 2 INT8, 3 UINT16, 4 INT16, 5 UINT32, 6 INT32 are bytewise: the
    integer sits in the low bytes (little endian) of the 4-byte float field.
    """
    sizes = {1: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4}
    if param_type in sizes:
        b = struct.pack("<f", raw)[: sizes[param_type]]
        return float(int.from_bytes(b, "little", signed=param_type % 2 == 0))
    return float(raw)


class ParamStore:
    """Ordered parameter table with range checks; not thread-safe (the loop thread owns it).

    ``on_change`` is called with ``(name, value)`` after every accepted change.
    """

    def __init__(self, specs: tuple[ParamSpec, ...] = PX4_PARAMS) -> None:
        self._specs: dict[str, ParamSpec] = {}
        self._values: dict[str, float] = {}
        self.on_change: Callable[[str, float], None] | None = None
        for s in specs:
            self.register(s)

    def register(self, spec: ParamSpec, value: float | None = None) -> None:
        if len(spec.name) > 16:
            raise ValueError(f"parameter name {spec.name!r} is longer than 16 characters")
        self._specs[spec.name] = spec
        self._values[spec.name] = float(spec.default if value is None else value)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def __len__(self) -> int:
        return len(self._specs)

    def names(self) -> list[str]:
        return list(self._specs)

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def index(self, name: str) -> int:
        return self.names().index(name)

    def by_index(self, i: int) -> str | None:
        names = self.names()
        return names[i] if 0 <= i < len(names) else None

    def get(self, name: str, absent: float | None = None) -> float:
        """The value; ``absent`` for a parameter this PX4 release lacks (KeyError without)."""
        if absent is not None and name not in self._values:
            return absent
        return self._values[name]

    def items(self) -> Iterator[tuple[str, float]]:
        yield from self._values.items()

    def set_default(self, name: str, value: float) -> None:
        """Change a default and the value (used when the vehicle model fixes a default)."""
        spec = self._specs[name]
        self._specs[name] = ParamSpec(
            spec.name, value, spec.lo, spec.hi, spec.is_int, spec.unit, spec.doc
        )
        self._values[name] = float(value)

    def set(self, name: str, value: float, *, force: bool = False) -> None:
        """Range-checked set; raises ``KeyError`` (unknown) or ``ValueError`` (bad value).

        ``force`` (configuration at start-up) skips the read-only guard, not the range.
        """
        spec = self._specs[name]
        if name in READ_ONLY and not force:
            raise ValueError(f"{name} is read-only in the shim")
        if not math.isfinite(value):
            raise ValueError(f"{name} = {value!r} is not finite")
        if spec.is_int and value != int(value):
            raise ValueError(f"{name} = {value!r} is not an integer")
        if not (spec.lo <= value <= spec.hi):
            raise ValueError(f"{name} = {value!r} is outside {spec.lo}..{spec.hi} {spec.unit}")
        self._values[name] = float(value)
        if self.on_change is not None:
            self.on_change(name, float(value))
