"""Command grammar (companion.io.commands) and the service's accept/refuse decisions,
driven through ``Service._on_command_query`` without any network."""

from __future__ import annotations

import asyncio
import json
import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from companion import frames
from companion.io.commands import CommandError, parse_command
from companion.service.config import load_service_config
from companion.service.lifecycle import Lifecycle, State
from companion.service.runtime import Service
from companion.types import VehicleState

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


# --- the service's decisions ---------------------------------------------------------------------


def _service(**debug: bool) -> Service:
    cfg = load_service_config()
    cfg = replace(cfg, debug=replace(cfg.debug, **debug))
    svc = Service(cfg)
    svc.flightlog = None
    return svc


def _hovering(svc: Service, state: State, p: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> None:
    svc.lifecycle = Lifecycle(state, on_change=svc._on_transition)
    svc.last_estimate = VehicleState(
        0.0, np.array(p), np.zeros(3), frames.R_from_euler_zyx(0, 0, 0), np.zeros(3)
    )


def _ask(svc: Service, line: str | bytes) -> dict[str, Any]:
    async def go() -> dict[str, Any]:
        data = line if isinstance(line, bytes) else line.encode()
        reply = json.loads(svc._on_command_query(data))
        # actions to PX4 end at once: there is no autopilot link (logged as events)
        await asyncio.gather(*svc._actions, return_exceptions=True)
        return reply

    return asyncio.run(go())


def test_goto_inside_is_accepted_and_outside_refused_or_clamped() -> None:
    svc = _service()
    _hovering(svc, State.FLYING)
    r = _ask(svc, "goto 1 1 1.5")
    assert r["accepted"] and r["state"] == "flying"
    np.testing.assert_allclose(svc.task.p_enu_m, [1, 1, 1.5])
    r = _ask(svc, "goto 10 0 1")
    assert not r["accepted"] and "outside the fence" in r["reason"]
    np.testing.assert_allclose(svc.task.p_enu_m, [1, 1, 1.5])  # unchanged
    clamp = _service()
    clamp.cfg = replace(clamp.cfg, safety=replace(clamp.cfg.safety, fence_goto="clamp"))
    _hovering(clamp, State.FLYING)
    r = _ask(clamp, "goto 10 0 1")
    assert r["accepted"] and "clamped" in r["reason"]
    np.testing.assert_allclose(clamp.task.p_enu_m, [clamp.cfg.safety.fence_max_enu_m[0], 0, 1])


def test_path_checks_speed_and_fence_then_flies_to_its_start() -> None:
    svc = _service()
    _hovering(svc, State.FLYING)
    r = _ask(svc, "path name=figure8 speed=5")
    assert not r["accepted"] and "path_max_speed_m_s" in r["reason"]
    r = _ask(svc, "path name=figure8 speed=1.2 center=2.9,0,1")
    assert not r["accepted"] and "leaves the fence" in r["reason"]
    r = _ask(svc, "path name=figure8 speed=1.2 duration=24")
    assert r["accepted"] and svc.task.kind == "path_approach"
    # PAPER.md eq. (40): the eight starts at Rx(pi/6) Rz(pi/12) (0, 1, 0) + c
    np.testing.assert_allclose(svc.task.p_enu_m, [-0.258819, 0.836516, 1.5], atol=1e-5)


def test_commands_refused_in_the_wrong_state_with_the_state_named() -> None:
    svc = _service()
    _hovering(svc, State.READY, (0.0, 0.0, 0.0))
    for line in ("goto 0 0 1", "hover", "land", "abort", "path name=figure8"):
        r = _ask(svc, line)
        assert not r["accepted"] and r["state"] == "ready", line
    r = _ask(svc, "takeoff")  # no autopilot, no mocap: the pre-arm checks refuse
    assert not r["accepted"] and r["reason"].startswith("pre-arm:")
    assert "no autopilot link" in r["reason"] and "mocap not fresh" in r["reason"]
    _hovering(svc, State.VEHICLE_FAILSAFE)
    r = _ask(svc, "goto 0 0 1")
    assert not r["accepted"] and "re-engage" in r["reason"]
    assert svc.counters["commands_rejected"] == 7


def test_abort_land_and_kill_act_on_the_state_machine() -> None:
    svc = _service()
    _hovering(svc, State.FLYING)
    assert _ask(svc, "abort")["state"] == "px4_hold"
    assert _ask(svc, "land")["state"] == "px4_land"  # from PX4 Hold: PX4 Land
    _hovering(svc, State.FLYING)
    r = _ask(svc, "land")
    assert r["accepted"] and r["state"] == "landing" and svc.task.kind == "landing"
    r = _ask(svc, "kill")
    assert r["accepted"] and r["state"] == "killed"


def test_debug_commands_need_the_config_flag() -> None:
    off = _service()
    _hovering(off, State.FLYING)
    r = _ask(off, "debug-stall 1")
    assert not r["accepted"] and "enable_stall_command" in r["reason"]
    assert not _ask(off, "debug-raise")["accepted"]
    r = _ask(off, "debug-planner nan 5")
    assert not r["accepted"] and "enable_planner_fault_command" in r["reason"]
    on = _service(
        enable_stall_command=True, enable_raise_command=True, enable_planner_fault_command=True
    )
    _hovering(on, State.FLYING)
    assert _ask(on, "debug-stall 1")["accepted"] and on._stall_s == 1.0
    assert _ask(on, "debug-raise")["accepted"] and on._raise_next
    assert _ask(on, "debug-planner infeasible 3")["accepted"]
    assert on.pipeline.planner._fail_pending == 3
    assert on.pipeline.planner._fail_kind == "infeasible"


def test_garbage_payloads_are_refused_not_raised() -> None:
    svc = _service()
    _hovering(svc, State.FLYING)
    assert not _ask(svc, b"\xff\xfe\x00")["accepted"]
    r = _ask(svc, "goto 1 2 nan")
    assert not r["accepted"] and "not finite" in r["reason"]
