"""Parameters declared once (companion.params): every declaration is complete, the file and
the constructor enforce the same ranges, TOML keys may differ from fields (deg -> rad)."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import FrozenInstanceError
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import companion.config
import companion.mocap_config
import companion.service.config
import companion.service.safety_settings
import companion.service.settings
import sim.__main__
import sim.autopilot.rate_control
import sim.autopilot.settings
import sim.disturbances
import sim.mocap_model
import sim.scenario
from companion.config import CONFIG_DIR, load_gains
from companion.frames import MocapFrame
from companion.keyexpr import key_expr_error
from companion.mocap_config import MocapIngestConfig
from companion.params import (
    REQUIRED,
    Param,
    check_fields,
    declared,
    degrees,
    integer,
    load,
    real,
    settings,
    string,
    vector,
)
from companion.section import ConfigError, Section
from companion.service.config import load_service_config
from companion.service.safety_settings import SafetySettings
from companion.service.settings import TelemetrySettings
from sim.autopilot.settings import AutopilotConfig
from sim.mocap_model import MocapConfig

pytestmark = pytest.mark.unit

MODULES = [
    companion.config,
    companion.mocap_config,
    companion.service.config,
    companion.service.safety_settings,
    companion.service.settings,
    sim.__main__,
    sim.autopilot.rate_control,
    sim.autopilot.settings,
    sim.disturbances,
    sim.mocap_model,
    sim.scenario,
]
SETTINGS_CLASSES = sorted(
    {
        obj
        for module in MODULES
        for obj in vars(module).values()
        if isinstance(obj, type) and dataclasses.is_dataclass(obj) and any(declared(obj))
    },
    key=lambda c: f"{c.__module__}.{c.__qualname__}",
)
DECLARATIONS = [(cls, name, param) for cls in SETTINGS_CLASSES for name, param in declared(cls)]


def _id(item: Any) -> str:
    cls, name, _ = item
    return f"{cls.__name__}.{name}"


def test_the_settings_of_every_loader_are_declared() -> None:
    names = {c.__name__ for c in SETTINGS_CLASSES}
    assert {
        "VehicleParams",
        "Motor",
        "ThrustCurve",
        "PaperGains",
        "GeometricGains",
        "PlannerParams",
        "EstimatorParams",
        "ControlSettings",
        "MavlinkSettings",
        "ZenohSettings",
        "MissionSettings",
        "SafetySettings",
        "TelemetrySettings",
        "LogSettings",
        "DebugSettings",
        "MocapIngestConfig",
        "AutopilotConfig",
        "MocapConfig",
        "AxisRateGains",
        "AttitudeControlParams",
        "InnerLoopParams",
        "Conditions",
        "ImuConditions",
        "Scenario",
        "DisturbanceConfig",
        "Gust",
        "RunConfig",
    } <= names
    assert len(DECLARATIONS) > 200


@pytest.mark.parametrize("item", DECLARATIONS, ids=[_id(d) for d in DECLARATIONS])
def test_every_numeric_field_has_a_unit_and_a_range(item: tuple[type, str, Param]) -> None:
    cls, name, p = item
    if p.kind in ("real", "integer", "vector"):
        assert p.unit.strip(), f"{cls.__name__}.{name} has no unit"
        assert math.isfinite(p.lo) and math.isfinite(p.hi) and p.lo < p.hi
        if p.kind == "vector":
            assert p.length >= 2
    else:
        assert p.lo == -math.inf and p.hi == math.inf  # a range would not be checked
    if p.kind == "string" and p.choices is not None and p.default is not REQUIRED:
        assert p.default in p.choices


@pytest.mark.parametrize("item", DECLARATIONS, ids=[_id(d) for d in DECLARATIONS])
def test_every_default_is_in_its_own_range(item: tuple[type, str, Param]) -> None:
    cls, name, p = item
    if p.default is REQUIRED or (p.kind == "string" and p.convert is not None):
        return  # string conversions may load files (Scenario.conditions)
    value = p.to_field(p.default)
    p.check(f"{cls.__name__}.{name}", name, value)
    # and the dataclass default, where there is one, is that value in field units
    field = next(f for f in dataclasses.fields(cls) if f.name == name)
    if field.default is not dataclasses.MISSING:
        assert field.default == value
    elif field.default_factory is not dataclasses.MISSING:
        np.testing.assert_array_equal(field.default_factory(), value)


@pytest.mark.parametrize(
    ("make", "pattern"),
    [
        (
            lambda: MocapIngestConfig(max_latency_s=-1),
            r"MocapIngestConfig\.max_latency_s = -1 is out of range; "
            r"allowed 0\.0 < max_latency_s <= 10\.0 \(s\)",
        ),
        (lambda: MocapIngestConfig(queue_depth=0), r"MocapIngestConfig\.queue_depth = 0"),
        (lambda: MocapIngestConfig(max_frame_id_bytes=0), r"max_frame_id_bytes = 0"),
        (
            lambda: MocapIngestConfig(frame="nwu"),  # type: ignore[arg-type]
            r"MocapIngestConfig\.frame = 'nwu' is not allowed",
        ),
        (lambda: MocapIngestConfig(key="a//b"), r"MocapIngestConfig\.key = 'a//b' is not a"),
        (lambda: MocapIngestConfig(min_latency_s=math.nan), r"min_latency_s = nan"),
        (lambda: MocapConfig(rate_hz=0.0), r"MocapConfig\.rate_hz = 0\.0 is out of range"),
        (lambda: MocapConfig(latency_s=-0.1), r"MocapConfig\.latency_s = -0\.1"),
        (lambda: MocapConfig(body_point_flu_m=np.zeros(2)), r"body_point_flu_m = .* 3 numbers"),
        (lambda: MocapConfig(dropout_windows_s=((2.0, 1.0),)), r"must end after it starts"),
        (lambda: AutopilotConfig(remote_port=0), r"AutopilotConfig\.remote_port = 0"),
        (lambda: AutopilotConfig(model="x"), r"AutopilotConfig\.model = 'x' is not allowed"),
        (
            lambda: AutopilotConfig(initial_position_enu_m=(0.0, math.inf, 0.0)),
            r"AutopilotConfig\.initial_position_enu_m\[1\] = inf",
        ),
        (
            lambda: AutopilotConfig(initial_yaw_enu_rad=7.0),
            r"initial_yaw_enu_rad = 7\.0 is out of range; allowed -6\.28\d* <= "
            r"initial_yaw_enu_rad <= 6\.28\d* \(rad\)",
        ),
        (
            lambda: AutopilotConfig(physics_rate_hz=250.0, position_control_rate_hz=300.0),
            r"position_control_rate_hz must be 10 Hz \.\. physics_rate_hz",
        ),
    ],
)
def test_direct_construction_out_of_range_raises(make: Any, pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        make()


def test_direct_construction_in_range_is_untouched() -> None:
    cfg = MocapIngestConfig(max_latency_s=10.0, frame=MocapFrame.NED, key="lab/$*x/pose")
    assert cfg.max_latency_s == 10.0 and cfg.frame is MocapFrame.NED
    assert AutopilotConfig(initial_yaw_enu_rad=math.radians(360.0)).initial_yaw_enu_rad > 6.28
    with pytest.raises(FrozenInstanceError):
        cfg.queue_depth = 3  # type: ignore[misc]


def test_unknown_key_in_a_table_gives_the_did_you_mean_hint() -> None:
    s = Section({"rate_hz": 5.0, "rate_hzz": 1.0}, "t.toml", "telemetry.")
    with pytest.raises(
        ConfigError, match=r"t\.toml: unknown key telemetry\.rate_hzz \(did you mean telemetry\."
    ):
        load(TelemetrySettings, s)
    assert load(TelemetrySettings, Section({"rate_hz": 5.0}, "t.toml")).rate_hz == 5.0
    with pytest.raises(
        ConfigError, match=r"telemetry\.rate_hz = 500\.0 is out of range; allowed 0\.5 <= "
    ):
        load(TelemetrySettings, Section({"rate_hz": 500.0}, "t.toml", "telemetry."))


@settings
class _Example:
    limits_rad_s: tuple[float, float, float] = vector(
        0.0, 720.0, "deg/s", key="limits_deg_s", convert=math.radians, as_tuple=True
    )
    count: int = integer(1, 9, "1", file_default=3)
    tilt_rad: float = degrees(0.0, 90.0, key="tilt_deg", default=30.0)
    mode: str = string(choices=("a", "b"), default="a")
    gain: float = real(0.0, 2.0, "1", lo_open=True, default=1.0)

    def __post_init__(self) -> None:
        check_fields(self)


def test_degrees_in_the_file_radians_in_the_field() -> None:
    s = Section({"tilt_deg": 45.0, "limits_deg_s": [90, 180.0, 360.0], "count": 4}, "x.toml")
    e = load(_Example, s)
    assert e.tilt_rad == math.radians(45.0)  # bit-identical to the loaders' math.radians
    assert e.limits_rad_s == (math.radians(90.0), math.radians(180.0), math.radians(360.0))
    assert e.count == 4 and e.mode == "a" and e.gain == 1.0
    # the file's default is in degrees, the constructor's in radians
    assert _Example((0.0, 0.0, 0.0), 1).tilt_rad == math.radians(30.0)
    assert load(_Example, Section({"limits_deg_s": 1.0}, "x.toml")).tilt_rad == math.radians(30.0)
    # ranges: degrees in the file, radians in code
    with pytest.raises(ConfigError, match=r"tilt_deg = 100\.0 is out of range; .* \(deg\)"):
        load(_Example, Section({"tilt_deg": 100.0, "limits_deg_s": 1.0}, "x.toml"))
    with pytest.raises(ValueError, match=r"_Example\.tilt_rad = 2\.0 .* \(rad\)"):
        _Example((0.0, 0.0, 0.0), 1, tilt_rad=2.0)
    # the field's name is not the file's key
    with pytest.raises(ConfigError, match=r"unknown key tilt_rad \(did you mean tilt_deg\?\)"):
        load(_Example, Section({"tilt_rad": 0.5, "limits_deg_s": 1.0}, "x.toml"))


def test_file_default_leaves_the_constructor_argument_required() -> None:
    with pytest.raises(TypeError, match="count"):
        _Example(limits_rad_s=(0.0, 0.0, 0.0))  # type: ignore[call-arg]
    assert load(_Example, Section({"limits_deg_s": 1.0}, "x.toml")).count == 3
    with pytest.raises(ConfigError, match="missing key limits_deg_s"):
        load(_Example, Section({}, "x.toml"))
    with pytest.raises(TypeError, match="not both"):
        real(0.0, 1.0, "1", default=0.5, file_default=0.5)


def test_shipped_angles_are_converted_as_before() -> None:
    cfg = load_service_config()
    assert cfg.safety.prearm_tilt_tolerance_rad == math.radians(10.0)
    assert cfg.safety.max_tilt_rad == math.radians(60.0)
    gains = tomllib.loads((CONFIG_DIR / "gains" / "default.toml").read_text())
    assert load_gains().paper.max_tilt_rad == math.radians(gains["paper"]["max_tilt_deg"])
    keys = {p.key for _, p in declared(SafetySettings) if p.key}
    assert "prearm_tilt_tolerance_deg" in keys and "max_tilt_deg" in keys


@pytest.mark.parametrize(
    "key", ["a", "mocap/quad/pose", "a/*/b", "a/**/b", "*/**", "a/$*b", "$*a$*", "ä/ö", "**"]
)
def test_zenoh_key_expressions_accepted(key: str) -> None:
    assert key_expr_error(key) is None


@pytest.mark.parametrize(
    ("key", "why"),
    [
        ("", "empty chunks"),
        ("/a", "empty chunks"),
        ("a/", "empty chunks"),
        ("a//b", "empty chunks"),
        ("a/b*", "`*` may only be preceded by `/` or `$`"),
        ("a/*b", "`*` may only be preceded by `/` or `$`"),
        ("a/$b", "`$` is only allowed in `$*`"),
        ("a/$*$*", "`$` is not allowed after `$*`"),
        ("a/$*", "canon-form"),
        ("a/**/**", "`**/**` must be replaced by `**`"),
        ("a/**/*", "`**/*` must be replaced by `*/**`"),
        ("a#b", "`#` and `?` are forbidden"),
        ("a/**/b?x", "`#` and `?` are forbidden"),
        ("a b", "whitespace"),
        ("a\tb", "whitespace"),
    ],
)
def test_zenoh_key_expressions_refused(key: str, why: str) -> None:
    error = key_expr_error(key)
    assert error is not None and why in error and f"`{key}`" in error


@pytest.mark.parametrize(
    ("namespace", "message"),
    [
        ("quad*", "is not a Zenoh key prefix (no wildcards, spaces, '/' ends)"),
        ("$*quad", "is not a Zenoh key prefix"),
        ("/quad", "is not a Zenoh key prefix"),
        ("a//b", "is not a Zenoh key: Invalid Key Expr `a//b`: empty chunks"),
    ],
)
def test_namespace_is_a_plain_key(tmp_path: Path, namespace: str, message: str) -> None:
    text = (CONFIG_DIR / "companion.toml").read_text()
    bad = tmp_path / "c.toml"
    bad.write_text(text.replace('namespace = "quad1"', f"namespace = {namespace!r}", 1))
    with pytest.raises(ConfigError, match=r"vehicle\.namespace: ") as exc:
        load_service_config(bad)
    assert message in str(exc.value)
