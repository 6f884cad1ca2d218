"""The ``companion`` CLI's documented exit codes, where no network is needed."""

from __future__ import annotations

from importlib.metadata import EntryPoint
from pathlib import Path

import pytest

import companion.cli
from companion.cli import EXIT_CONFIG, EXIT_USAGE, build_parser, main
from companion.cli.monitor import _monitored, render_monitor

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


def test_tune_is_the_simulator_s_command_found_through_its_entry_point() -> None:
    """``companion tune`` is registered by ``sim.tune_cli`` (entry-point group
    ``companion.commands``): the companion package itself does not import the simulator."""
    eps = [ep for ep in companion.cli.entry_points(group=companion.cli.COMMAND_GROUP)]
    assert [(ep.name, ep.value) for ep in eps] == [("tune", "sim.tune_cli:register")]
    args = build_parser().parse_args(["tune", "--vehicle", "x500", "--budget", "3"])
    assert args.budget == 3 and args.fn.__module__ == "sim.tune_cli"


def test_a_command_whose_package_is_missing_says_so_and_exits_78(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A command whose entry point's package is gone (a distribution removed): ``companion
    tune ...`` names what is missing (exit 78, as a command without its extra), whatever
    its arguments."""
    missing = EntryPoint("tune", "no_such_sim.tune_cli:register", companion.cli.COMMAND_GROUP)
    monkeypatch.setattr(companion.cli, "entry_points", lambda group: [missing])
    assert main(["tune", "--vehicle", "x500", "--write"]) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert "companion tune: needs the package 'no_such_sim', not installed here" in err
