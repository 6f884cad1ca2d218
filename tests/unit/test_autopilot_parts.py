"""The simulated PX4's parts and the vehicle between them: each part (incoming MAVLink,
telemetry, the control cascade) takes the vehicle through its own protocol, and the pieces
the vehicle hands to its parts (the modes' entry setpoints, STATUSTEXT chunking, EKF2's
parameters) do what the vehicle did with them."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from sim.autopilot.cascade import CascadeVehicle, mode_entry
from sim.autopilot.ekf import EstimatorParams
from sim.autopilot.handlers import HandlerVehicle
from sim.autopilot.link import MavlinkLink
from sim.autopilot.modes import FlightMode
from sim.autopilot.params import ParamStore
from sim.autopilot.telemetry import TelemetryVehicle
from tests.unit.test_px4_commander import Bench

pytestmark = pytest.mark.unit


def _members(protocol: type) -> set[str]:
    own = {n for n in vars(protocol) if not n.startswith("_")}
    return own | set(protocol.__annotations__)


@pytest.mark.parametrize("protocol", [HandlerVehicle, TelemetryVehicle, CascadeVehicle])
def test_the_vehicle_has_everything_each_part_s_protocol_names(protocol: type) -> None:
    """mypy checks PX4Vehicle against each protocol where the part is built; this checks a
    live vehicle carries every member (attributes set at boot included)."""
    v = Bench().v
    assert not [name for name in sorted(_members(protocol)) if not hasattr(v, name)]


def test_mode_entry_setpoints() -> None:
    params = ParamStore()
    p = np.array([1.0, 2.0, -3.0])
    home = np.array([0.5, 0.5, 0.0])
    assert mode_entry(FlightMode.OFFBOARD, p, 0.3, params, home) is None
    hold = mode_entry(FlightMode.HOLD, p, 0.3, params, home)
    assert hold is not None and hold.hold_sp.p_ned_m == (1.0, 2.0, -3.0)
    assert hold.hold_sp.yaw_rad == 0.3 and hold.rtl_target_ned is None
    land = mode_entry(FlightMode.LAND, p, 0.0, params, home)
    assert land is not None and math.isnan(land.hold_sp.p_ned_m[2])
    assert land.hold_sp.v_ned_m_s[2] == params.get("MPC_LAND_SPEED")
    rtl = mode_entry(FlightMode.RTL, p, 0.0, params, home)
    z_ret = min(-3.0, 0.0 - params.get("RTL_RETURN_ALT"))
    assert rtl is not None and rtl.rtl_target_ned == (0.5, 0.5, z_ret)
    assert rtl.hold_sp.p_ned_m == (1.0, 2.0, z_ret)
    takeoff = mode_entry(FlightMode.TAKEOFF, p, 0.0, params, None)
    assert takeoff is not None
    assert takeoff.takeoff_target_z_ned == -3.0 - params.get("MIS_TAKEOFF_ALT")
    assert takeoff.hold_sp.v_ned_m_s[2] == -params.get("MPC_TKO_SPEED")


def test_statustext_is_one_message_or_50_character_chunks_under_one_id() -> None:
    link = MavlinkLink(system_id=1, component_id=1, remote=("127.0.0.1", 9))
    sent: list[Any] = []
    link.send = sent.append  # type: ignore[method-assign]  # keep, not send
    link.send_statustext(6, b"short", 7)
    assert [m.text for m in sent] == ["short"] and sent[0].chunk_seq == 0
    sent.clear()
    link.send_statustext(6, b"x" * 50, 7)  # exactly one message's room: one, no id
    assert [len(m.text) for m in sent] == [50] and sent[0].id == 0
    sent.clear()
    link.send_statustext(6, b"x" * 51, 7)  # one more: two chunks under the id
    assert [len(m.text) for m in sent] == [50, 1] and {m.id for m in sent} == {7}
    sent.clear()
    link.send_statustext(4, b"x" * 120, 7)
    assert [len(m.text) for m in sent] == [50, 50, 20]
    assert [m.chunk_seq for m in sent] == [0, 1, 2] and {m.id for m in sent} == {7}


def test_estimator_params_from_px4_units() -> None:
    values = {
        "EKF2_EV_CTRL": 11.0,
        "EKF2_NOAID_TOUT": 2_000_000.0,
        "EKF2_EV_DELAY": 20.0,
        "EKF2_EVP_NOISE": 0.05,
        "EKF2_EVP_GATE": 3.0,
        "EKF2_DELAY_MAX": 150.0,
    }
    p = EstimatorParams.from_px4(values.__getitem__)
    assert (p.ev_ctrl, p.evp_noise_m, p.evp_gate_sd) == (11, 0.05, 3.0)
    assert p.no_aid_timeout_s == pytest.approx(2.0)
    assert p.ev_delay_s == pytest.approx(0.02) and p.delay_max_s == pytest.approx(0.15)
