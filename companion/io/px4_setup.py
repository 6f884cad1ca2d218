"""Reading and writing the PX4 parameters of :mod:`companion.px4_params` through MAVSDK's
Param plugin (sync API: every call blocks until PX4 answers; the service runs them in an
executor, never on its loop), and ``companion px4 check`` / ``apply``.

PX4 stores a parameter by itself when it is set (its parameter autosave), so ``apply`` needs
no separate save. ``EKF2_HGT_REF``, ``EKF2_GPS_CTRL``, ``EKF2_EV_DELAY`` and ``MAV_<i>_*``
take effect only after a reboot: ``apply`` says so.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import TYPE_CHECKING, Protocol

from companion.px4_params import Finding, Px4Context, check, names_to_read, values_to_apply

if TYPE_CHECKING:
    from mavsdk import Mavsdk

log = logging.getLogger(__name__)


class ParamApi(Protocol):
    """What is used of MAVSDK's sync Param plugin (``mavsdk.plugins.param.Param``): each
    call blocks until PX4 answered and raises when it refused or did not answer."""

    def get_param_float(self, name: str) -> float: ...
    def get_param_int(self, name: str) -> int: ...
    def set_param_float(self, name: str, value: float) -> None: ...
    def set_param_int(self, name: str, value: int) -> None: ...


#: REAL32 parameters among the checked ones (the others are INT32): MAVSDK's Param plugin
#: needs the type (get_param_float / get_param_int)
FLOAT_PARAMS = frozenset(
    {
        "EKF2_EV_DELAY",
        "COM_OF_LOSS_T",
        "COM_DISARM_PRFLT",
        "RTL_RETURN_ALT",
        "MPC_THR_HOVER",
        "MC_ROLL_P",
        "MC_PITCH_P",
        "MAN_OVERRIDE_SPD",
    }
)
#: parameters PX4 reads only at boot (and every MAV_<i>_*: the MAVLink instances), each
#: ``reboot_required`` in PX4's module.yaml (EKF2_EV_DELAY: src/modules/ekf2/module.yaml;
#: ZENOH_ENABLE: src/modules/zenoh/module.yaml)
NEED_REBOOT = frozenset({"EKF2_HGT_REF", "EKF2_GPS_CTRL", "EKF2_EV_DELAY", "ZENOH_ENABLE"})


def needs_reboot(name: str) -> bool:
    return name in NEED_REBOOT or name.startswith("MAV_")


def _is_float(name: str) -> bool:
    return name in FLOAT_PARAMS


def read_params(param: ParamApi, names: list[str]) -> dict[str, float | None]:
    """Each parameter's value (``None``: PX4 has no such parameter or did not answer)."""
    out: dict[str, float | None] = {}
    for name in names:
        getters: tuple[Callable[[str], float], ...] = (param.get_param_float, param.get_param_int)
        if not _is_float(name):
            getters = getters[::-1]
        value: float | None = None
        for get in getters:  # the declared type first, the other if PX4 says wrong type
            try:
                value = float(get(name))
                break
            except Exception as exc:
                if "WRONG_TYPE" not in str(exc).upper().replace(" ", "_"):
                    break
        out[name] = value
    return out


def write_params(param: ParamApi, values: Mapping[str, float]) -> dict[str, str]:
    """Set each parameter; the error of each that failed ("" when it was set)."""
    out: dict[str, str] = {}
    for name, value in values.items():
        try:
            if _is_float(name):
                param.set_param_float(name, float(value))
            else:
                param.set_param_int(name, round(value))
            out[name] = ""
        except Exception as exc:
            out[name] = str(exc) or type(exc).__name__
    return out


def check_px4(param: ParamApi, ctx: Px4Context) -> list[Finding]:
    """Read the parameters of every rule that PX4's release has, and judge them."""
    return check(read_params(param, names_to_read(ctx)), ctx)


class _Version(Protocol):
    flight_sw_major: int
    flight_sw_minor: int
    flight_sw_patch: int


def version_of(
    get_version: Callable[[], _Version], timeout_s: float = 3.0
) -> tuple[int, int, int] | None:
    """AUTOPILOT_VERSION's flight software version through MAVSDK's sync ``Info``
    (``get_version`` raises until the message arrived); None when PX4 did not say."""
    end = time.monotonic() + timeout_s
    while True:
        try:
            v = get_version()
            if v.flight_sw_major or v.flight_sw_minor:
                return (int(v.flight_sw_major), int(v.flight_sw_minor), int(v.flight_sw_patch))
        except Exception as exc:  # not received yet
            log.debug("get_version: %s", exc)
        if time.monotonic() >= end:
            return None
        time.sleep(0.1)


def _connect(url: str, timeout_s: float) -> tuple[Mavsdk, ParamApi, tuple[int, int, int] | None]:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.info import Info
    from mavsdk.plugins.param import Param

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    sdk.add_any_connection(url)
    system = sdk.first_autopilot(timeout_s)
    if system is None:
        raise TimeoutError(f"no autopilot on {url} within {timeout_s:g} s")
    return sdk, Param(system), version_of(Info(system).get_version)


def run_cli(
    op: str, url: str, ctx: Px4Context, *, yes: bool = False, timeout_s: float = 10.0
) -> int:
    """``companion px4 check`` (exit 0 only when every parameter is as needed) and
    ``companion px4 apply`` (shows the changes, asks unless ``yes``, sets, checks again).
    The parameters checked are those of the release PX4 reports (AUTOPILOT_VERSION) unless
    ``ctx`` already names one."""
    try:
        sdk, param, version = _connect(url, timeout_s)
    except TimeoutError as exc:
        print(f"companion px4: {exc}", file=sys.stderr)
        return 3
    _keep = sdk  # the connection lives as long as this call
    if ctx.px4_version is None:
        ctx = replace(ctx, px4_version=version)
    if ctx.px4_version is None:
        print("PX4 did not report its version: checked as PX4 {}.{}".format(*ctx.release))
    else:
        print("PX4 {}.{}.{}".format(*ctx.px4_version) + f", {ctx.link} link")
    findings = check_px4(param, ctx)
    for f in findings:
        print(f.line())
    bad = [f for f in findings if not f.ok]
    if op == "check":
        print(f"{len(findings) - len(bad)} of {len(findings)} parameters as needed")
        return 0 if not bad else 1
    todo = {f.name: f.apply_value for f in bad if f.apply_value is not None}
    cannot = [f.name for f in bad if f.apply_value is None]
    if not todo:
        print("nothing to set" + (f"; cannot set {', '.join(cannot)}" if cannot else ""))
        return 0 if not bad else 1
    print("will set: " + ", ".join(f"{k} = {v:g}" for k, v in todo.items()))
    if not yes:
        answer = input("set these on PX4? [y/N] ").strip().lower()
        if answer not in ("y", "yes"):
            print("nothing set")
            return 1
    errors = {k: e for k, e in write_params(param, todo).items() if e}
    for k, e in errors.items():
        print(f"could not set {k}: {e}", file=sys.stderr)
    again = check_px4(param, ctx)
    still = [f.name for f in again if not f.ok]
    reboot = sorted(n for n in todo if needs_reboot(n))
    if reboot:
        print(f"reboot PX4 for {', '.join(reboot)} to take effect")
    print(
        f"{len(again) - len(still)} of {len(again)} parameters as needed"
        + (f"; still wrong: {', '.join(still)}" if still else "")
    )
    return 0 if not still and not errors else 1


__all__ = ["check_px4", "read_params", "run_cli", "values_to_apply", "version_of", "write_params"]
