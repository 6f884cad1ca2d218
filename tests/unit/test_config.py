"""Config loading: good files load; bad values fail with file, key, value and range."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from companion.config import (
    CONFIG_DIR,
    load_gains,
    load_planner,
    load_px4_params,
    load_vehicle,
    matched_geometric_gains,
)
from companion.section import ConfigError, Section

pytestmark = pytest.mark.unit

VEHICLE = (CONFIG_DIR / "vehicles" / "quadro_xl.toml").read_text()
GAINS = (CONFIG_DIR / "gains" / "default.toml").read_text()


def _write(tmp_path: Path, text: str, name: str = "v.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_shipped_vehicle_is_the_papers_nominal_model() -> None:
    v = load_vehicle("quadro_xl")
    assert v.mass_kg == 1.5
    assert [m.number for m in v.motors] == [1, 2, 3, 4]
    # docs/paper.md eq. (3): 1 front, 2 back, 3 right, 4 left; 1 and 2 spin CW
    assert (v.motors[0].x_flu_m, v.motors[1].x_flu_m) == (0.30, -0.30)
    assert (v.motors[2].y_flu_m, v.motors[3].y_flu_m) == (-0.30, 0.30)
    assert [m.spin for m in v.motors] == ["cw", "cw", "ccw", "ccw"]


def test_shipped_gains_and_planner_load() -> None:
    g = load_gains()
    assert g.paper.k_yaw == 0.5
    p = load_planner()
    assert p.horizon_steps == 50 and math.isclose(p.dt_s * p.horizon_steps, 1.0)


@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        (
            "mass_kg = 1.5",
            "mass_kg = -1.5",
            r"mass_kg = -1\.5 is out of range; allowed 0\.05 < mass_kg <= 50",
        ),
        ("mass_kg = 1.5", "mass_g = 1500", r"missing key mass_kg"),
        ("mass_kg = 1.5", 'mass_kg = "heavy"', r"mass_kg = 'heavy' is not a number"),
        (
            "arm_length_m = 0.30",
            "arm_length_m = 0.30\narm_lenght_m = 0.3",
            r"unknown key arm_lenght_m \(did you mean arm_length_m\?\)",
        ),
        (
            "inertia_kg_m2 = [0.030, 0.030, 0.055]",
            "inertia_kg_m2 = [0.030, 0.030]",
            r"inertia_kg_m2 = \[0\.03, 0\.03\] must be a list of 3",
        ),
        (
            "rotor_speed_max_rad_s = 950.0",
            "rotor_speed_max_rad_s = 50.0",
            r"rotor_speed_max_rad_s = 50\.0 must exceed",
        ),
        ("rotor_speed_max_rad_s = 950.0", "rotor_speed_max_rad_s = 400.0", r"could not fly"),
        ('spin = "cw"', 'spin = "clockwise"', r"motors\[0\]\.spin = 'clockwise' is not allowed"),
        ("x_flu_m = 0.30", "x_flu_m = 0.25", r"motor 1 sits 0\.2500 m from the centre"),
    ],
)
def test_bad_vehicle_value_names_key_value_and_range(
    tmp_path: Path, old: str, new: str, pattern: str
) -> None:
    assert old in VEHICLE
    path = _write(tmp_path, VEHICLE.replace(old, new, 1))
    with pytest.raises(ConfigError) as exc:
        load_vehicle(path)
    assert str(path) in str(exc.value)
    assert re.search(pattern, str(exc.value)), str(exc.value)


def test_missing_file_and_bad_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        load_vehicle(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_vehicle(_write(tmp_path, "mass_kg = = 1"))


def test_gain_out_of_range(tmp_path: Path) -> None:
    path = _write(tmp_path, GAINS.replace("k_rot = 4.0", "k_rot = -4.0", 1), "g.toml")
    with pytest.raises(
        ConfigError, match=r"paper\.k_rot = -4\.0 is out of range; allowed 0\.0 < k_rot <= 200"
    ):
        load_gains(path)


def test_geometric_gains_must_match_paper_gains(tmp_path: Path) -> None:
    kx_line = re.compile(r"(?m)^kx = \[[^\]]*\]")
    assert kx_line.search(GAINS)
    path = _write(tmp_path, kx_line.sub("kx = [9.0, 8.0, 8.0]", GAINS, count=1), "g.toml")
    with pytest.raises(ConfigError, match=r"geometric\.kx = \[9\.0, 8\.0, 8\.0\] does not match"):
        load_gains(path)
    unmatched = kx_line.sub("matched = false\nkx = [9.0, 8.0, 8.0]", GAINS, count=1)
    assert load_gains(_write(tmp_path, unmatched, "g2.toml")).geometric.kx[0] == 9.0


def test_matched_gains_give_identical_linearised_position_loops() -> None:
    g = load_gains().paper
    m = matched_geometric_gains(g)
    # paper: (s + 2k0)(s + k) + 2k0 == s^2 + kv s + kx
    for i in range(3):
        assert math.isclose(m["kv"][i], 2 * g.k0[i] + g.k[i])
        assert math.isclose(m["kx"][i], 2 * g.k0[i] * g.k[i] + 2 * g.k0[i])


def test_thrust_curve_round_trip() -> None:
    v = load_vehicle("quadro_xl")
    tc = v.thrust_curve
    assert math.isclose(tc.max_thrust_N, 4 * v.c_T_N_s2 * v.rotor_speed_max_rad_s**2)
    for k in (0.0, 0.3, 1.0):
        curve = type(tc)(tc.max_thrust_N, k)
        for t in (0.0, 0.1, 0.37, 0.8, 1.0):
            assert math.isclose(
                curve.normalised_from_newtons(curve.newtons_from_normalised(t)), t, abs_tol=1e-12
            )
    # linear curve: hover of 1.5 kg is weight / max thrust
    assert math.isclose(tc.normalised_from_newtons(v.weight_N), v.weight_N / tc.max_thrust_N)
    assert tc.normalised_from_newtons(1e9) == 1.0 and tc.normalised_from_newtons(-5.0) == 0.0


def test_px4_parameter_tables_share_one_reader() -> None:
    """A vehicle's ``[px4]`` and the simulated autopilot's ``[params]``: PX4 names, numbers."""
    s = Section({"params": {"COM_OF_LOSS_T": 0.5, "MC_ROLLRATE_P": 1}}, "t.toml")
    assert load_px4_params(s, "params") == {"COM_OF_LOSS_T": 0.5, "MC_ROLLRATE_P": 1.0}
    assert load_px4_params(Section({}, "t.toml"), "px4") == {}
    for bad, match in (
        ({"mc_p": 1.0}, r"t\.toml: params\.mc_p is not a PX4 parameter name"),
        ({"A_NAME_LONGER_THAN_16": 1.0}, r"is not a PX4 parameter name"),
        ({"MC_P": "high"}, r"params\.MC_P = 'high' is not a number \(PX4 units\)"),
    ):
        with pytest.raises(ConfigError, match=match):
            load_px4_params(Section({"params": bad}, "t.toml"), "params")
