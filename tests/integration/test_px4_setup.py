"""The service on a stock PX4 v1.15 (the simulator with PX4's default parameters): it sets
the EKF origin, refuses to take off naming the dangerous parameters, and flies after
``companion px4 apply``. ``companion px4 check`` / ``apply`` run as a user runs them,
through MAVSDK on the service's link while the service is stopped."""

from __future__ import annotations

import subprocess

import pytest

from sim.harness import PY, ROOT, FlightStack, fly_up, free_udp_port, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


def _px4(op: str, url: str, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [PY, "-m", "companion", "px4", op, "--url", url, "--timeout", "10", *extra],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_stock_px4_refuses_takeoff_by_name_then_apply_makes_it_fly(stack: FlightStack) -> None:
    f = stack.make(stock_px4=True)
    c = f.client
    # the service came up, set the EKF origin and read PX4's parameters
    assert wait_for(lambda: any("EKF origin set" in e for e in f.events()), 20.0), f.log_tail()
    assert wait_for(lambda: "COM_OBL_RC_ACT" in str((c.status() or {}).get("prearm")), 20.0)
    reply = c.cmd("takeoff 1")
    assert not reply["accepted"], reply
    for name in ("EKF2_EV_CTRL", "EKF2_HGT_REF", "COM_OBL_RC_ACT", "MAV_1_CONFIG"):
        assert name in reply["reason"], reply
    assert "companion px4 apply" in reply["reason"]
    assert f.sim.status()["mode"] == "Hold" and not f.sim.status()["armed"]
    # the user stops the service, checks and applies, as the README says
    f.svc.terminate()
    f.svc.wait(15.0)
    url = f"udpin://0.0.0.0:{f.ports.mav}"
    check = _px4("check", url)
    assert check.returncode == 1, check.stdout + check.stderr
    assert "FAIL COM_OBL_RC_ACT" in check.stdout and "needs 4 (Land)" in check.stdout
    applied = _px4("apply", url, "--yes")
    assert applied.returncode == 0, applied.stdout + applied.stderr
    assert "will set:" in applied.stdout and "COM_OBL_RC_ACT = 4" in applied.stdout
    reboot = next(ln for ln in applied.stdout.splitlines() if ln.startswith("reboot PX4 for"))
    assert "EKF2_HGT_REF" in reboot and "MAV_1_CONFIG" in reboot, reboot
    again = _px4("check", url)
    assert again.returncode == 0, again.stdout
    assert f.sim.call("get_param", name="COM_OBL_RC_ACT") == 4
    # the service again: it flies
    f.svc = stack.service(f)
    fly_up(f)
    assert c.cmd("land")["accepted"]
    assert c.wait_state(("waiting", "ready"), 30.0)


def test_px4_check_without_an_autopilot_exits_3() -> None:
    r = _px4("check", f"udpin://0.0.0.0:{free_udp_port()}", "--timeout", "0.5")
    assert r.returncode == 3 and "no autopilot" in r.stderr, r


def test_the_actuator_path_is_refused_on_px4_1_15_with_exit_78(stack: FlightStack) -> None:
    """PX4 1.14 removed SET_ACTUATOR_CONTROL_TARGET: the service reads AUTOPILOT_VERSION
    and refuses ``command_path = "actuators"`` at start, naming the key (exit 78), and says
    where the path is on current PX4: its Zenoh bridge (``[px4] link = "zenoh"``)."""
    f = stack.make(command_path="actuators", px4_version="1.15")
    assert f.svc.wait(40.0) == 78
    log = (f.dir / "service.log").read_text()
    assert 'control.command_path = "actuators" cannot fly this PX4' in log, log[-2000:]
    assert "this PX4 is 1.15.0" in log
    assert 'use px4.link = "zenoh"' in log


def test_the_actuator_path_is_refused_on_px4_1_13_too_with_exit_78(stack: FlightStack) -> None:
    """PX4 1.13 publishes no offboard_control_mode flag for SET_ACTUATOR_CONTROL_TARGET, so
    its commander never engages Offboard on it: the service says so and exits 78; only the
    simulator's non-PX4 test mode (``debug.nonpx4_actuator_path``) flies that path."""
    f = stack.make(command_path="actuators", px4_version="1.13", nonpx4_actuator_offboard=False)
    assert f.svc.wait(40.0) == 78
    log = (f.dir / "service.log").read_text()
    assert "this PX4 is 1.13.3" in log and "no offboard_control_mode flag" in log, log[-2000:]
