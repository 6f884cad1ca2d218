"""The command grammar (companion.io.grammar); the service's decisions on commands are
tested in test_flight_director.py."""

from __future__ import annotations

import math

import pytest

from companion.io.grammar import CommandError, parse_command

pytestmark = pytest.mark.unit


# --- grammar -------------------------------------------------------------------------------------


def test_parse_known_answers() -> None:
    c = parse_command("  goto 1 -2.5 1.5 90 ")
    assert c.verb == "goto" and c.p_enu_m == (1.0, -2.5, 1.5)
    assert c.yaw_enu_rad == pytest.approx(math.pi / 2)
    assert parse_command("takeoff").altitude_m is None
    assert parse_command("TAKEOFF 1.2").altitude_m == 1.2
    p = parse_command("path name=figure8 speed=1.2 duration=24 center=0,0,1 yaw=10")
    assert (p.path_name, p.speed_m_s, p.duration_s) == ("figure8", 1.2, 24.0)
    assert p.center_enu_m == (0.0, 0.0, 1.0) and p.yaw_enu_rad == pytest.approx(math.radians(10))
    assert parse_command("path figure8 speed=1").path_name == "figure8"
    assert parse_command("debug-stall 2.0").duration_s == 2.0
    for verb in ("hover", "land", "abort", "kill", "debug-raise"):
        assert parse_command(verb).verb == verb


@pytest.mark.parametrize(
    ("line", "fragment"),
    [
        ("", "empty"),
        ("fly", "unknown command"),
        ("goto 1 2", "X Y Z"),
        ("goto 1 2 nan", "not finite"),
        ("goto 1 2 inf", "not finite"),
        ("goto 1 2 three", "not a number"),
        ("takeoff -1", "must be > 0"),
        ("takeoff 1 2", "ALT_M"),
        ("hover now", "no arguments"),
        ("path speed=1", "needs name"),
        ("path name=circle", "unknown path"),
        ("path name=figure8 speed=0", "must be > 0"),
        ("path name=figure8 size=2", "unknown path parameter"),
        ("path name=figure8 speed=1 speed=2", "twice"),
        ("path name=figure8 center=1,2", "X,Y,Z"),
        ("debug-stall 100", "(0, 30]"),
        ("debug-planner boom 3", "not fail, nan or infeasible"),
        ("debug-planner nan 2.5", "whole number"),
        ("debug-planner nan", "KIND N"),
    ],
)
def test_parse_errors_say_why(line: str, fragment: str) -> None:
    with pytest.raises(CommandError, match=None) as err:
        parse_command(line)
    assert fragment in str(err.value)
