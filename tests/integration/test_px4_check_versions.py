"""``companion px4 check`` against the simulated PX4 at v1.15 and at v1.18, as a user runs
it (through MAVSDK): it reads the version PX4 reports (AUTOPILOT_VERSION) and asks each
release for the parameters it has; with ``--link zenoh`` PX4's Zenoh bridge parameters
(v1.18: there, off by default; v1.15: not in this PX4 version)."""

from __future__ import annotations

import subprocess

import pytest

from sim.harness import PY, ROOT, Ports, sim_process

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


def _check(port: int, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [PY, "-m", "companion", "px4", "check", "--url", f"udpin://0.0.0.0:{port}", *extra],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )


def _line(out: str, name: str) -> str:
    return next(ln for ln in out.splitlines() if f" {name} " in ln)


def test_px4_check_reads_the_version_and_its_zenoh_parameters_on_1_18() -> None:
    ports = Ports()
    with sim_process(ports, px4_version="1.18"):
        r = _check(ports.mav, "--link", "zenoh")
    assert r.returncode == 1, r.stdout + r.stderr  # PX4's defaults: not as needed
    assert "PX4 1.18.0, zenoh link" in r.stdout, r.stdout
    enable = _line(r.stdout, "ZENOH_ENABLE")
    assert enable.startswith("FAIL") and " 0  needs 1" in enable, enable
    assert _line(r.stdout, "ZENOH_DOMAIN_ID").startswith("ok"), r.stdout
    assert "not in this PX4 version" not in r.stdout and "missing" not in r.stdout, r.stdout


def test_px4_check_on_1_15_reports_the_zenoh_bridge_not_in_this_version() -> None:
    ports = Ports()
    with sim_process(ports, px4_version="1.15"):
        r = _check(ports.mav, "--link", "zenoh")
        plain = _check(ports.mav)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "PX4 1.15.0, zenoh link" in r.stdout, r.stdout
    enable = _line(r.stdout, "ZENOH_ENABLE")
    assert enable.startswith("FAIL") and "not in this PX4 version" in enable, enable
    assert "missing" not in r.stdout, r.stdout
    # the MAVLink link asks for nothing v1.15 lacks
    assert "PX4 1.15.0, mavlink link" in plain.stdout, plain.stdout
    assert "ZENOH" not in plain.stdout and "not in this PX4 version" not in plain.stdout
    assert "missing" not in plain.stdout, plain.stdout
