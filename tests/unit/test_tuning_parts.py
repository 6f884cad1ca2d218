"""The pure parts of ``companion tune`` and the campaigns (issue "Honest numbers" items 3,
5 and 6): search spaces, gain files written and read back, the world's variations, the
inner loop between PX4's defaults and the tuned gains, and the conditions a vehicle flies."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from companion.config import PX4_CASCADE_RANGES, load_gains, load_vehicle
from companion.params import to_file_dict
from companion.section import ConfigError
from sim import tune
from sim.autopilot.position_control import MpcParams, mpc_params
from sim.campaign import Variation
from sim.lockstep import inner_loop_params
from sim.scenario import conditions_for, load_conditions

pytestmark = pytest.mark.unit


def _result(controller: str, path: str, gains: dict[str, float], feasible: bool = True) -> dict:
    """A search's result as ``sim.tune.tune`` returns it (the parts ``write_gains`` reads)."""
    return {
        "tune": controller,
        "path": path,
        "budget": 8,
        "optimiser": "CMA-ES",
        "start": {"rmse_cm": 2.0, "failed": []},
        "tuned": {"gains": gains, "rmse_cm": 1.5, "feasible": feasible},
    }


def test_log_scale_positions_round_trip_and_clamp_to_the_range() -> None:
    g = tune.Gain("k", 0.5, 25.0)
    for v in (0.5, 1.0, 5.0, 25.0):
        assert tune.from_unit(g, tune.to_unit(g, v)) == pytest.approx(v)
    assert tune.from_unit(g, -1.0) == 0.5 and tune.from_unit(g, 2.0) == 25.0
    assert tune.to_unit(g, 1000.0) == 1.0


def test_the_actuator_only_gains_are_searched_only_with_that_path() -> None:
    rates = [g.name for g in tune.space("paper", "rates")]
    both = [g.name for g in tune.space("paper", "actuators")]
    assert "k_omega" not in rates and "k_omega" in both
    with pytest.raises(ValueError, match="not in"):
        tune.space("pid", "rates")


def test_px4_cascade_search_stays_inside_px4s_parameter_ranges() -> None:
    for g in tune.SPACES["px4"]:
        lo, hi = PX4_CASCADE_RANGES[g.name]
        assert lo <= g.lo < g.hi <= hi, g
        assert g.lo <= tune.PX4_CASCADE_DEFAULTS[g.name] <= g.hi
    # and the defaults the search starts from are the simulator's PX4's
    base = mpc_params(MpcParams(), tune.PX4_CASCADE_DEFAULTS.items())
    assert base == MpcParams()


def test_the_actuator_path_gets_its_own_table_and_the_rates_path_keeps_the_base() -> None:
    g = tune.with_values(load_gains("default"), "paper", {"k_omega": 6.0, "k0": 2.0}, "actuators")
    assert g.paper.k_omega == 8.0 and np.allclose(g.paper.k0, 2.5)
    assert g.for_path("actuators").paper.k_omega == 6.0
    assert np.allclose(g.for_path("actuators").paper.k0, 2.0)
    assert g.for_path("rates") is g
    assert tune.current_values(g, "paper", ["k_omega"], "actuators") == {"k_omega": 6.0}


def test_an_actuator_table_written_holds_only_what_differs_and_loads(tmp_path: Path) -> None:
    res = _result("paper", "actuators", {"k_omega": 6.0, "k0": 2.5})
    out = tune.write_gains("quadro_xl", [res], "default", tmp_path / "g.toml")
    assert "[paper_actuators]\nk_omega = 6.0\n" in out.read_text()
    g = load_gains(out)
    assert g.paper.k_omega == 8.0 and g.for_path("actuators").paper.k_omega == 6.0


def test_gain_values_are_set_on_every_axis_and_read_back() -> None:
    g = load_gains("default")
    new = tune.with_values(g, "paper", {"k0": 1.5, "k_rot": 3.0})
    assert np.allclose(new.paper.k0, 1.5) and new.paper.k_rot == 3.0
    assert tune.current_values(new, "paper", ["k0", "k_rot", "k"]) == {
        "k0": 1.5,
        "k_rot": 3.0,
        "k": 5.0,
    }
    px4 = tune.with_values(g, "px4", {"MPC_XY_P": 1.2})
    assert tune.current_values(px4, "px4", ["MPC_XY_P", "MPC_Z_P"]) == {
        "MPC_XY_P": 1.2,
        "MPC_Z_P": 1.0,
    }


def test_a_written_gain_file_loads_back_to_the_same_gains(tmp_path: Path) -> None:
    results = [
        _result("geometric", "rates", {"kx": 20.0, "kv": 8.0}),
        _result("px4", "position", {"MPC_XY_P": 1.7}),
        # an infeasible result is not written
        _result("paper", "rates", {"k0": 9.0}, feasible=False),
    ]
    out = tune.write_gains("quadro_xl", results, "default", tmp_path / "g.toml")
    g = load_gains(out)
    d = load_gains("default")
    assert np.allclose(g.geometric.kx, 20.0) and np.allclose(g.geometric.kv, 8.0)
    assert dict(g.px4_cascade) == {"MPC_XY_P": 1.7}
    # an infeasible result is not written: the paper gains stay the base's
    assert np.allclose(g.paper.k0, d.paper.k0)
    assert "paper (rates): no candidate met every constraint" in out.read_text()
    assert to_file_dict(g.paper) == to_file_dict(d.paper)


def test_a_gain_file_rejects_unknown_or_out_of_range_px4_cascade_gains(tmp_path: Path) -> None:
    base = Path("config/gains/default.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(base + "\n[px4_cascade]\nMPC_XY_VEL_P_ACC = 9.0\n")
    with pytest.raises(ConfigError, match="out of range"):
        load_gains(bad)
    bad.write_text(base + "\n[px4_cascade]\nMPC_XY_GAIN = 1.0\n")
    with pytest.raises(ConfigError, match="is not one of"):
        load_gains(bad)


def test_a_variation_changes_only_what_it_names() -> None:
    cond = load_conditions("paper")
    same = Variation().apply(cond)
    assert (same.mass_kg, same.link, same.motor_time_constant_s) == (
        cond.mass_kg,
        cond.link,
        cond.motor_time_constant_s,
    )
    assert np.allclose(same.disturbances.steady_wind_enu_m_s, 0.0) and not same.disturbances.gusts
    v = Variation(
        mass_scale=1.3,
        added_delay_s=0.02,
        motor_lag_scale=1.5,
        wind_enu_m_s=(2.0, 0.0, 0.0),
        gust_peak_m_s=6.0,
    ).apply(cond)
    assert v.mass_kg == pytest.approx(1.3 * cond.mass_kg)
    # the round trip, half each way
    assert v.link.setpoint_delay_s == pytest.approx(cond.link.setpoint_delay_s + 0.01)
    assert v.link.telemetry_delay_s == pytest.approx(cond.link.telemetry_delay_s + 0.01)
    assert v.motor_time_constant_s == pytest.approx(1.5 * cond.motor_time_constant_s)
    assert np.allclose(v.disturbances.steady_wind_enu_m_s, [2.0, 0.0, 0.0])
    [gust] = v.disturbances.gusts
    assert np.allclose(gust.peak_enu_m_s, [0.0, 6.0, 0.0])
    assert dataclasses.replace(v, mass_kg=cond.mass_kg).inertia_scale == cond.inertia_scale
    assert Variation(stall_s=0.35).stall() is not None and Variation().stall() is None


def test_the_inner_loop_blend_runs_from_px4s_defaults_to_the_tuned_gains() -> None:
    told = load_vehicle("quadro_xl")
    stock, tuned = inner_loop_params(told, 0.0), inner_loop_params(told, 1.0)
    assert (stock.rate.roll.p, stock.rate.roll.i, stock.rate.roll.d) == (0.15, 0.2, 0.003)
    assert stock.attitude.roll_p == 6.5  # MC_ROLL_P's default
    assert tuned.rate.roll.p == dict(told.px4_params)["MC_ROLLRATE_P"]
    half = inner_loop_params(told, 0.5)
    assert half.rate.roll.p == pytest.approx(math.sqrt(stock.rate.roll.p * tuned.rate.roll.p))
    with pytest.raises(ValueError):
        inner_loop_params(told, 1.5)


def test_each_vehicle_flies_its_own_conditions_and_a_wrong_pair_is_refused() -> None:
    assert conditions_for("quadro_xl") == "paper"
    assert conditions_for("x500") == "x500"
    assert conditions_for("x500", "paper") == "paper"
    x500 = load_vehicle("x500")
    assert load_conditions("x500").true_vehicle(x500).mass_kg == pytest.approx(2.12)
    with pytest.raises(ValueError, match="needs its own conditions file"):
        load_conditions("paper").true_vehicle(x500)
