"""The ``companion`` CLI's documented exit codes, where no network is needed."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.cli import EXIT_CONFIG, EXIT_USAGE, _monitored, main, render_monitor

pytestmark = pytest.mark.unit


def test_a_bad_config_exits_78_and_names_the_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = (Path(__file__).resolve().parents[2] / "config" / "companion.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("setpoint_watchdog_s = 0.2", "setpoint_watchdog_s = -1"))
    assert main(["run", "--config", str(bad)]) == EXIT_CONFIG
    assert "safety.setpoint_watchdog_s" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [["cmd"], ["cmd", "goto", "1"], ["cmd", "fly", "away"], ["status", "--timeout", "x"], ["x"]],
)
def test_usage_errors_exit_64(argv: list[str]) -> None:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = int(exc.code or 0)
    assert code == EXIT_USAGE


def test_report_of_a_missing_or_empty_log_exits_1(tmp_path: Path) -> None:
    assert main(["report", str(tmp_path / "none.mcap")]) == 1
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    assert main(["report", str(empty)]) == 1


def test_monitor_screen_shows_each_vehicle() -> None:
    msg = {
        "state": "flying",
        "task": {"kind": "path"},
        "px4": {"mode": "OFFBOARD", "armed": True, "landed": "IN_AIR"},
        "pose": {"p_enu_m": [0.1, -0.2, 1.5], "v_enu_m_s": [0, 0, 0], "rpy_deg": [1, 2, 3]},
        "error": {"norm_m": 0.034},
        "command": {"thrust_norm": 0.41},
        "timing": {"control": {"lateness_ms_p99": 1.5, "compute_ms_p99": 0.9, "missed": 0}},
        "safety": {"level": "ok", "flags": [], "watchdog_trips": 0},
        "mocap": {"age_s": 0.004},
    }
    screen = render_monitor(
        {"quad1": {"rx": 10.0, "msg": msg}, "quad2": {"rx": 5.0, "msg": msg}}, {"quad1"}, 10.5
    )
    assert "[quad1] flying" in screen and "[quad2] flying" in screen
    assert "error 3.4 cm" in screen and "+1.50" in screen
    assert "[STALE 5.5 s]" in screen and "no token" in screen


def test_monitor_names_the_mocap_source_and_a_silent_bridge() -> None:
    base = {"state": "ready", "safety": {"level": "ok"}}
    src = {"system": "optitrack", "state": "stalled", "fps": 0.0, "age_s": 0.3}
    screen = render_monitor(
        {
            "a": {"rx": 10.0, "msg": {**base, "mocap": {"age_s": 0.9, "source": src}}},
            "b": {"rx": 10.0, "msg": {**base, "mocap": {"source": {**src, "age_s": 7.0}}}},
            "c": {"rx": 10.0, "msg": {**base, "mocap": {"age_s": 0.004, "source": None}}},
        },
        {"a", "b", "c"},
        10.1,
    )
    assert "mocap age 0.900 s (optitrack stalled)" in screen
    assert "(optitrack silent 7 s)" in screen  # the bridge itself stopped reporting
    assert "mocap age 0.004 s   watchdog" in screen  # no bridge: nothing added


def test_monitor_once_waits_for_every_vehicle_it_is_asked_about() -> None:
    """``monitor --once`` prints when every vehicle it watches has reported, not the first:
    through a router the second vehicle's telemetry may come 50 ms after the first's."""
    alive = {"quad1", "quad2", "lab/quad3"}
    assert _monitored(["*"], alive) == {"quad1", "quad2"}
    assert _monitored(["**"], alive) == alive
    assert _monitored(["quad1", "quad9"], alive) == {"quad1", "quad9"}  # named: all of them
    assert _monitored(["quad$*"], alive) == {"quad1", "quad2"}
    assert _monitored(["lab/*", "quad2"], alive) == {"lab/quad3", "quad2"}
