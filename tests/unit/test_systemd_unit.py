"""The shipped systemd unit verifies and scores <= 3.0 in `systemd-analyze security`."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "systemd" / "companion.service"


def _analyze() -> str:
    exe = shutil.which("systemd-analyze")
    assert exe, "systemd-analyze is needed to check the unit (Debian: package systemd)"
    return exe


def _installed_copy(tmp_path: Path) -> Path:
    """The unit as installed from this checkout (ExecStart must exist for verify)."""
    text = UNIT.read_text().replace("/opt/companion", str(ROOT))
    p = tmp_path / "companion.service"
    p.write_text(text)
    return p


def test_unit_is_notify_with_watchdog_and_restart_limits() -> None:
    text = UNIT.read_text()
    for line in ("Type=notify", "Restart=on-failure", "User=companion", "NoNewPrivileges=yes"):
        assert re.search(rf"^{re.escape(line)}$", text, re.M), line
    assert re.search(r"^WatchdogSec=\d", text, re.M)
    assert re.search(r"^StartLimitBurst=\d", text, re.M)


def test_unit_verifies(tmp_path: Path) -> None:
    if not (ROOT / ".venv" / "bin" / "companion").exists():
        pytest.fail("run inside the project's .venv (make test installs it)")
    r = subprocess.run(
        [_analyze(), "verify", str(_installed_copy(tmp_path))],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "companion.service" not in r.stderr, r.stderr


def test_unit_security_exposure_at_most_3(tmp_path: Path) -> None:
    r = subprocess.run(
        [_analyze(), "security", "--offline=yes", str(_installed_copy(tmp_path))],
        capture_output=True,
        text=True,
        timeout=60,
    )
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+)", r.stdout + r.stderr)
    assert m, r.stdout + r.stderr
    assert float(m.group(1)) <= 3.0, r.stdout
