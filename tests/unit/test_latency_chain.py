"""benchmarks.latency's matching of setpoints to the mocap samples they answer."""

from __future__ import annotations

import pytest

from benchmarks.latency import LOST_AFTER_S, chain

pytestmark = pytest.mark.unit


def _tick(t_s: float, w: float) -> dict[str, object]:
    return {"t_s": t_s, "sent": True, "omega_sp_frd_rad_s": [w, 0.0, 0.0], "thrust_norm": 0.5}


def test_each_tick_finds_its_setpoint_by_value_late_ones_count_and_missing_ones_are_lost() -> None:
    publish = [[1.000, 1.001], [1.010, 1.011], [1.020, 1.021]]
    mocap = [
        {"t_s": 1.000, "t_arrival_s": 1.002, "used": True},
        {"t_s": 1.010, "t_arrival_s": 1.012, "used": True},
        {"t_s": 1.020, "t_arrival_s": 1.022, "used": True},
    ]
    commands = [_tick(1.003, 0.1), _tick(1.013, 0.2), _tick(1.023, 0.3)]
    setpoints = [
        [1.004, "SET_ATTITUDE_TARGET", [0.1, 0.0, 0.0, 0.5]],
        # two setpoints in one clock reading (this once crashed the sort), the first one
        # not the tick's: the match is by value
        [1.030, "SET_ATTITUDE_TARGET", [0.9, 0.0, 0.0, 0.5]],
        [1.030, "SET_ATTITUDE_TARGET", [0.2, 0.0, 0.0, 0.5]],  # after the next tick: late
        # the third tick's setpoint arrives after LOST_AFTER_S: lost
        [1.023 + LOST_AFTER_S + 0.01, "SET_ATTITUDE_TARGET", [0.3, 0.0, 0.0, 0.5]],
    ]
    parts, lost = chain(publish, mocap, commands, setpoints)
    assert lost == 1
    assert parts["total"].tolist() == pytest.approx([1.004 - 1.001, 1.030 - 1.011])
    assert parts["zenoh"].tolist() == pytest.approx([0.001, 0.001])
    assert parts["wait"].tolist() == pytest.approx([0.001, 0.001])
    assert parts["tick_to_shim"].tolist() == pytest.approx([0.001, 1.030 - 1.013])


def test_the_zenoh_bridges_rate_setpoints_match_as_set_attitude_target_does() -> None:
    """``--px4-link zenoh``: the simulator logs vehicle_rates_setpoint as (roll, pitch, yaw,
    thrust_body x y z); thrust is -z."""
    publish = [[1.000, 1.001]]
    mocap = [{"t_s": 1.000, "t_arrival_s": 1.002, "used": True}]
    setpoints = [[1.004, "vehicle_rates_setpoint", [0.1, 0.0, 0.0, 0.0, 0.0, -0.5]]]
    parts, lost = chain(publish, mocap, [_tick(1.003, 0.1)], setpoints)
    assert lost == 0 and parts["total"].size == 1
    assert parts["total"][0] == pytest.approx(0.003)
