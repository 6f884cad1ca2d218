"""Rules between keys hold on construction: ``dataclasses.replace`` cannot build a settings
object its file could not (companion.section.RuleError), and the loader reports the same
rule naming the file and the dotted key."""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.config import (
    CONFIG_DIR,
    Motor,
    load_estimator,
    load_planner,
    load_vehicle,
)
from companion.io.rmw_zenoh import Ros2Settings
from companion.mocap_config import MocapIngestConfig
from companion.section import ConfigError, RuleError, Section
from companion.service.config import ServiceConfig, load_service_config
from companion.service.settings import VehicleFiles
from sim.autopilot.settings import AutopilotConfig
from sim.scenario import load_scenario

pytestmark = pytest.mark.unit

CFG = load_service_config()

#: (what is built, the field the rule is reported on, the message, Class.field spelled)
CASES: list[tuple[str, Callable[[], Any], str, str]] = [
    (
        "planner rate above control rate",
        lambda: dataclasses.replace(CFG.control, planner_rate_hz=200.0),
        "planner_rate_hz",
        r"ControlSettings\.planner_rate_hz: must not exceed ControlSettings\.control_rate_hz",
    ),
    (
        "udpin without a host",
        lambda: dataclasses.replace(CFG.mavlink, url="udpin://:14540"),
        "url",
        r"MavlinkSettings\.url: 'udpin://:14540': use udpin://127\.0\.0\.1:PORT",
    ),
    (
        "listen on a non-locator",
        lambda: dataclasses.replace(CFG.zenoh, listen=("localhost",)),
        "listen",
        r"ZenohSettings\.listen: \['localhost'\] must be a list of Zenoh locators",
    ),
    (
        "a listening client",
        lambda: dataclasses.replace(CFG.zenoh, mode="client"),
        "listen",
        r"ZenohSettings\.listen: .*a Zenoh client does not listen",
    ),
    (
        "a client without a router",
        lambda: dataclasses.replace(CFG.zenoh, mode="client", listen=(), connect=()),
        "connect",
        r'ZenohSettings\.connect: mode = "client" needs the router',
    ),
    (
        "take-off above its maximum",
        lambda: dataclasses.replace(CFG.mission, takeoff_altitude_m=4.0),
        "takeoff_altitude_m",
        r"MissionSettings\.takeoff_altitude_m: must not exceed "
        r"MissionSettings\.max_takeoff_altitude_m",
    ),
    (
        "pre-arm height range upside down",
        lambda: dataclasses.replace(CFG.safety, prearm_height_range_m=(0.5, -0.1)),
        "prearm_height_range_m",
        r"\[0\.5, -0\.1\] must be \[low, high\]",
    ),
    (
        "hold before stale",
        lambda: dataclasses.replace(CFG.safety, mocap_hold_after_s=0.1),
        "mocap_hold_after_s",
        r"SafetySettings\.mocap_hold_after_s: 0\.1 must be > SafetySettings\.mocap_stale_s = "
        r"0\.15 \(s\): the service would hold before noticing",
    ),
    (
        "land before hold",
        lambda: dataclasses.replace(CFG.safety, mocap_land_after_s=0.4),
        "mocap_land_after_s",
        r"it would land before holding",
    ),
    (
        "PX4 data: land before hold",
        lambda: dataclasses.replace(CFG.safety, px4_data_land_after_s=0.4),
        "px4_data_land_after_s",
        r"px4_data_land_after_s: 0\.4 must be > SafetySettings\.px4_data_hold_after_s",
    ),
    (
        "fence inside out",
        lambda: dataclasses.replace(CFG.safety, fence_max_enu_m=np.array([3.0, -4.0, 3.0])),
        "fence_max_enu_m",
        r"must exceed SafetySettings\.fence_min_enu_m on every axis",
    ),
    (
        "thrust range empty",
        lambda: dataclasses.replace(CFG.safety, thrust_max=0.05),
        "thrust_max",
        r"SafetySettings\.thrust_max: must exceed SafetySettings\.thrust_min",
    ),
    (
        "abort rate below the clamp",
        lambda: dataclasses.replace(CFG.safety, abort_body_rate_rad_s=5.0),
        "abort_body_rate_rad_s",
        r"must be >= SafetySettings\.max_body_rate_rad_s",
    ),
    (
        "log cap below two files",
        lambda: dataclasses.replace(CFG.log, max_total_mb=150.0),
        "max_total_mb",
        r"LogSettings\.max_total_mb: 150 MiB must be at least twice LogSettings\.max_file_mb",
    ),
    (
        "namespace with a wildcard",
        lambda: VehicleFiles(namespace="quad*"),
        "namespace",
        r"VehicleFiles\.namespace: 'quad\*' is not a Zenoh key prefix",
    ),
    (
        "service namespace with a wildcard",
        lambda: dataclasses.replace(CFG, namespace="quad/"),
        "namespace",
        r"ServiceConfig\.namespace: 'quad/' is not a Zenoh key prefix",
    ),
    (
        "rotor speeds crossed",
        lambda: dataclasses.replace(CFG.vehicle, rotor_speed_min_rad_s=5000.0),
        "rotor_speed_max_rad_s",
        r"VehicleParams\.rotor_speed_max_rad_s = \S+ must exceed "
        r"VehicleParams\.rotor_speed_min_rad_s = 5000\.0 \(rad/s\)",
    ),
    (
        "a motor off the arm",
        lambda: dataclasses.replace(CFG.vehicle, arm_length_m=CFG.vehicle.arm_length_m * 1.1),
        "motors",
        r"motor 1 sits .* m from the centre but arm_length_m = ",
    ),
    (
        "three motors",
        lambda: dataclasses.replace(CFG.vehicle, motors=CFG.vehicle.motors[:3]),
        "motors",
        r"expected motors numbered 1\.\.4, got \[1, 2, 3\]",
    ),
    (
        "too heavy to fly",
        lambda: dataclasses.replace(CFG.vehicle, mass_kg=40.0),
        "rotor_speed_max_rad_s",
        r"is below 1\.2 x the weight .* N: the vehicle could not fly",
    ),
    (
        # the rotors' top speed is what limits thrust, not the thrust curve built before
        "rotors too slow to fly",
        lambda: dataclasses.replace(CFG.vehicle, rotor_speed_max_rad_s=101.0),
        "rotor_speed_max_rad_s",
        r"maximum thrust 0\.\d+ N .* the vehicle could not fly",
    ),
    (
        "planner ignoring its target",
        lambda: dataclasses.replace(
            load_planner(), waypoint_terminal_weights=np.array([0.0, 1.0, 1.0])
        ),
        "waypoint_terminal_weights",
        r"PlannerParams\.waypoint_terminal_weights\[0\] = 0\.0 is out of range",
    ),
    (
        "a low-pass too slow to mean anything",
        lambda: dataclasses.replace(load_estimator(), rate_lpf_hz=0.05),
        "rate_lpf_hz",
        r"EstimatorParams\.rate_lpf_hz = 0\.05 must be 0 \(off\) or >= 0\.1 \(Hz\)",
    ),
    (
        "mocap key with an empty chunk",
        lambda: dataclasses.replace(CFG.mocap, key="a//b"),
        "key",
        r"MocapIngestConfig\.key = 'a//b' is not a Zenoh key",
    ),
    (
        "mocap topic not fully qualified",
        lambda: dataclasses.replace(CFG.mocap, topic="pose"),
        "topic",
        r"MocapIngestConfig\.topic: ",
    ),
    (
        "mocap type hash malformed",
        lambda: dataclasses.replace(CFG.mocap, type_hash="RIHS01_xyz"),
        "type_hash",
        r"MocapIngestConfig\.type_hash: ",
    ),
    (
        "ROS 2 topic not fully qualified",
        lambda: dataclasses.replace(CFG.ros2, topic="odom"),
        "topic",
        r"Ros2Settings\.topic: ",
    ),
    (
        "ROS 2 frame with a NUL",
        lambda: dataclasses.replace(CFG.ros2, child_frame_id="base\x00link"),
        "child_frame_id",
        r"Ros2Settings\.child_frame_id holds a NUL character",
    ),
    (
        "autopilot position control faster than its physics",
        lambda: AutopilotConfig(physics_rate_hz=250.0, position_control_rate_hz=400.0),
        "position_control_rate_hz",
        r"AutopilotConfig\.position_control_rate_hz must be 10 Hz \.\. physics_rate_hz",
    ),
    (
        "scenario starting on the ground",
        lambda: dataclasses.replace(load_scenario("hover"), start_p_enu_m=np.zeros(3)),
        "start.p_enu_m",
        r"scenarios start in the air \(z > 0\)",
    ),
]


@pytest.mark.parametrize(
    ("built", "name", "message"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_replace_cannot_break_a_rule_between_keys(
    built: Callable[[], Any], name: str, message: str
) -> None:
    with pytest.raises(RuleError, match=message) as raised:
        built()
    assert raised.value.name == name
    assert isinstance(raised.value, ConfigError) and isinstance(raised.value, ValueError)


def test_the_shipped_settings_keep_every_rule() -> None:
    """Rebuilding checks every rule again."""
    assert isinstance(dataclasses.replace(CFG), ServiceConfig)
    for part in (CFG.control, CFG.mavlink, CFG.zenoh, CFG.mission, CFG.safety, CFG.log):
        assert dataclasses.replace(part) == part


def test_a_rule_is_reported_on_the_file_with_its_dotted_key(tmp_path: Path) -> None:
    """The same rule through the loader: the file (of the key, with extends) and the table's
    dotted keys, as every other config error."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        f'extends = "{CONFIG_DIR / "companion.toml"}"\n[safety]\nmocap_hold_after_s = 0.1\n'
    )
    with pytest.raises(ConfigError) as raised:
        load_service_config(cfg)
    assert not isinstance(raised.value, RuleError)
    assert raised.value.source == str(cfg)
    assert raised.value.key == "safety.mocap_hold_after_s"
    assert str(raised.value) == (
        f"{cfg}: safety.mocap_hold_after_s: 0.1 must be > safety.mocap_stale_s = 0.15 (s): "
        "the service would hold before noticing"
    )


def test_a_rule_spells_keys_with_the_prefix_of_the_table_it_is_read_from() -> None:
    with pytest.raises(ConfigError, match=re.escape("t.toml: ros2.topic: ")):
        Ros2Settings.from_section(Section({"topic": "odom"}, "t.toml", "ros2."))
    with pytest.raises(ConfigError, match=re.escape("t.toml: key = 'a//b' is not a Zenoh key")):
        MocapIngestConfig.from_section(Section({"key": "a//b"}, "t.toml"))


def test_the_motors_rule_holds_in_any_order() -> None:
    shuffled = tuple(reversed(CFG.vehicle.motors))
    assert dataclasses.replace(CFG.vehicle, motors=shuffled).motors == shuffled
    extra = Motor(number=5, x_flu_m=0.0, y_flu_m=CFG.vehicle.arm_length_m, spin="cw")
    with pytest.raises(RuleError, match=r"got \[1, 2, 3, 4, 5\]"):
        dataclasses.replace(CFG.vehicle, motors=(*CFG.vehicle.motors, extra))


def test_every_shipped_vehicle_satisfies_its_rules() -> None:
    for path in sorted((CONFIG_DIR / "vehicles").glob("*.toml")):
        v = load_vehicle(path)
        assert dataclasses.replace(v).name == v.name
