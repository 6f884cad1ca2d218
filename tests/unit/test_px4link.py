"""companion.io.px4link: the PX4 link protocol and its MAVSDK implementation's parts that
need no autopilot (the link itself flies in tests/integration and tests/faults)."""

from __future__ import annotations

import asyncio
import json
import logging
import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from mavsdk.plugins import telemetry as mavsdk_telemetry

from companion.io.jsonfmt import dumps
from companion.io.px4 import Setpoint, SetpointKind, q_enu_flu_from_px4
from companion.io.px4link.mavsdk_ingest import IngestLimits, TelemetryIngest
from companion.io.px4link.mavsdk_link import MavsdkLink
from companion.io.px4link.mavsdk_send import MocapForwarder, SendCounts, SetpointSender
from companion.io.px4link.protocol import (
    CommandFailed,
    FlightMode,
    LandedState,
    LinkCounts,
    Px4Link,
    Px4State,
)
from companion.types import ImuSample, MocapSample

pytestmark = pytest.mark.unit

URL = "udpin://127.0.0.1:0"


# --- the protocol --------------------------------------------------------------------------


def test_the_mavsdk_link_is_a_px4_link() -> None:
    link: Px4Link = MavsdkLink(URL)  # checked by mypy: structurally a Px4Link
    view: Px4State = link  # and its read side what the director sees
    assert isinstance(link, Px4Link) and view is link


@pytest.mark.parametrize(
    ("ours", "theirs"),
    [(FlightMode, mavsdk_telemetry.FlightMode), (LandedState, mavsdk_telemetry.LandedState)],
)
def test_the_enums_are_mavsdks_names(ours: Any, theirs: Any) -> None:
    assert [m.value for m in ours] == [m.name for m in theirs]
    for m in theirs:
        assert ours.from_name(m.name) == m.name
        assert ours.from_name(m.name) is ours[m.name]


def test_an_unknown_name_is_unknown() -> None:
    assert FlightMode.from_name("AUTO_VTOL_TAKEOFF") is FlightMode.UNKNOWN
    assert LandedState.from_name("") is LandedState.UNKNOWN


def test_modes_compare_and_print_as_their_names() -> None:
    """The director, the status and the logs keep working with the names."""
    assert FlightMode.OFFBOARD == "OFFBOARD" and FlightMode.LAND == "LAND"
    assert FlightMode.POSCTL in frozenset({"POSCTL", "ALTCTL"})
    assert LandedState.IN_AIR == "IN_AIR"
    assert str(FlightMode.HOLD) == f"{FlightMode.HOLD}" == "HOLD"
    assert dumps({"mode": FlightMode.OFFBOARD}) == '{"mode":"OFFBOARD"}'
    assert json.dumps(LandedState.ON_GROUND) == '"ON_GROUND"'


# --- the MAVSDK link without an autopilot ------------------------------------------------------


def test_before_connecting_nothing_goes_and_commands_fail() -> None:
    link = MavsdkLink(URL)
    sp = Setpoint(SetpointKind.RATES, 0.5, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
    assert not link.send(sp)
    assert not link.send_mocap(MocapSample(0.0, np.zeros(3), np.array([1.0, 0, 0, 0])))
    assert not link.send_ekf_origin(47.0, 8.0, 400.0)
    link.send_timesync()  # nothing to send it on
    assert link.counts == LinkCounts()
    assert math.isnan(link.rtt_s) and link.px4_data_bad(0.0) == (0.0, "")
    with pytest.raises(CommandFailed, match="arm: no autopilot link"):
        asyncio.run(link.arm())
    with pytest.raises(CommandFailed, match="offboard start: no autopilot link"):
        asyncio.run(link.offboard_start())
    with pytest.raises(CommandFailed, match="no autopilot link"):
        link.hold_blocking()


def test_state_changes_reach_the_service_once() -> None:
    link = MavsdkLink(URL)
    seen: list[tuple[str, object]] = []
    link.on_change = lambda name, value: seen.append((name, value))
    link._changed("flight_mode", FlightMode.HOLD)
    link._changed("flight_mode", FlightMode.HOLD)  # no change: not reported
    link._changed("armed", False)
    link._changed("statustext", "Preflight OK")
    link._changed("statustext", "Preflight OK")  # every line is
    assert link.flight_mode is FlightMode.HOLD and link.armed is False
    assert link.armed_known.is_set()
    assert list(link.statustexts) == ["Preflight OK"] * 2
    assert seen == [
        ("flight_mode", "HOLD"),
        ("armed", False),
        ("statustext", "Preflight OK"),
        ("statustext", "Preflight OK"),
    ]
    link.ekf_origin, link.px4_refusal = (47.0, 8.0, 400.0), ""
    link._changed("restart", 1000)
    assert link.ekf_origin is None and "rebooted" in link.px4_refusal
    assert seen[-1] == ("restart", 1000)


def test_motion_expected_follows_the_frozen_check_setting() -> None:
    on, off = MavsdkLink(URL), MavsdkLink(URL, limits=IngestLimits(frozen_check=False))
    on.motion_expected = off.motion_expected = True
    assert on.motion_expected and not off.motion_expected


# --- sends: one place counts them --------------------------------------------------------------


def _boom(*_args: object) -> None:
    raise RuntimeError("link down")


def test_send_counts_count_and_log_the_first_failures(caplog: pytest.LogCaptureFixture) -> None:
    counts = SendCounts("setpoint not sent")
    assert counts.send(lambda: None)
    with caplog.at_level(logging.WARNING, "companion.io.px4link.mavsdk_send"):
        for _ in range(8):
            assert not counts.send(_boom)
    assert (counts.sent, counts.errors) == (1, 8)
    assert [r.getMessage() for r in caplog.records] == ["setpoint not sent: link down"] * 5


class _Offboard:
    def __init__(self, fail: bool = False) -> None:
        self.calls: list[tuple[str, Any]] = []
        self.fail = fail

    def __getattr__(self, name: str) -> Any:
        def call(arg: Any) -> None:
            if self.fail:
                raise RuntimeError("offboard down")
            self.calls.append((name, arg))

        return call


def test_each_command_path_goes_through_its_mavsdk_call() -> None:
    off, direct = _Offboard(), _Offboard()
    sender = SetpointSender(off, direct, 1)
    w = np.array([math.radians(10.0), 0.0, 0.0])
    q = np.array([1.0, 0.0, 0.0, 0.0])
    assert sender.send(Setpoint(SetpointKind.RATES, 0.4, w, q, np.zeros(3)))
    assert sender.send(Setpoint(SetpointKind.ATTITUDE, 0.4, np.zeros(3), q, np.zeros(3)))
    torque = np.array([0.1, -0.2, 0.3])
    assert sender.send(Setpoint(SetpointKind.ACTUATORS, 0.4, np.zeros(3), q, torque))
    names = [n for n, _ in off.calls]
    assert names == ["set_attitude_rate", "set_attitude", "set_actuator_control"]
    assert off.calls[0][1].roll_deg_s == pytest.approx(10.0)
    ((name, msg),) = direct.calls
    assert name == "send_message" and msg.message_name == "SET_ACTUATOR_CONTROL_TARGET"
    assert json.loads(msg.fields_json)["controls"][:4] == pytest.approx([0.1, -0.2, 0.3, 0.4])
    assert (sender.counts.sent, sender.counts.errors) == (3, 0)


def test_an_actuator_setpoint_that_could_not_go_out_at_once_is_an_error() -> None:
    """MAVSDK took it for re-sending (sent) but the immediate send failed (an error)."""
    sender = SetpointSender(_Offboard(), _Offboard(fail=True), 1)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    assert not sender.send(Setpoint(SetpointKind.ACTUATORS, 0.4, np.zeros(3), q, np.zeros(3)))
    assert (sender.counts.sent, sender.counts.errors) == (1, 1)


@pytest.mark.parametrize(
    ("mode", "call"),
    [("vision_position_estimate", "set_vision_position_estimate"), ("odometry", "set_odometry")],
)
def test_mocap_is_forwarded_as_configured(mode: str, call: str) -> None:
    mocap = _Offboard()
    fwd = MocapForwarder(mocap, mode)
    sample = MocapSample(1.5, np.array([1.0, 2.0, 3.0]), np.array([1.0, 0.0, 0.0, 0.0]))
    assert fwd.send(sample, 7)
    ((name, msg),) = mocap.calls
    assert name == call and msg.time_usec == 1_500_000 and msg.reset_counter == 7
    p = msg.position_body
    assert (p.x_m, p.y_m, p.z_m) == pytest.approx((2.0, 1.0, -3.0))  # ENU -> NED
    assert not MocapForwarder(mocap, "off").send(sample, 0)
    broken = MocapForwarder(_Offboard(fail=True), mode)
    assert not broken.send(sample, 0) and broken.counts.errors == 1


# --- the ingest ------------------------------------------------------------------------------


def _imu(stamp_us: int, gyro_x: float = 0.01) -> SimpleNamespace:
    return SimpleNamespace(
        timestamp_us=stamp_us,
        acceleration_frd=SimpleNamespace(forward_m_s2=0.0, right_m_s2=0.0, down_m_s2=-9.8),
        angular_velocity_frd=SimpleNamespace(forward_rad_s=gyro_x, right_rad_s=0.0, down_rad_s=0.0),
    )


def test_the_ingest_hands_checked_imu_samples_to_the_loop_in_one_batch() -> None:
    ingest = TelemetryIngest(IngestLimits())
    got: list[list[ImuSample]] = []

    async def run() -> None:
        ingest.attach(asyncio.get_running_loop(), got.append, lambda _stamp: None)
        for i in range(3):
            ingest.on_imu(_imu(1_000_000 + 5_000 * i), None)
        ingest.on_imu(_imu(1_020_000, gyro_x=math.nan), None)
        await asyncio.sleep(0)

    asyncio.run(run())
    assert [len(b) for b in got] == [3]
    assert got[0][0].omega_flu_rad_s[0] == pytest.approx(0.01)
    assert ingest.imu_arrived == 4 and ingest.imu_received == 3
    assert ingest.imu_rejected == {"non_finite": 1}
    assert ingest.px4_rejected["imu"] == {"non_finite": 1}


# --- parameters ------------------------------------------------------------------------------


class _Params:
    """MAVSDK's Param plugin as PX4 answers it (:class:`companion.io.px4_setup.ParamApi`)."""

    def __init__(self, values: dict[str, float]) -> None:
        self.values = values
        self.floats = {"COM_OF_LOSS_T"}

    def get_param_float(self, name: str) -> float:
        if name not in self.values:
            raise RuntimeError("PARAM_NOT_FOUND")
        if name not in self.floats:
            raise RuntimeError("Wrong type")
        return self.values[name]

    def get_param_int(self, name: str) -> int:
        if name not in self.values:
            raise RuntimeError("PARAM_NOT_FOUND")
        if name in self.floats:
            raise RuntimeError("WRONG_TYPE")
        return int(self.values[name])

    def set_param_float(self, name: str, value: float) -> None:
        self.values[name] = value

    def set_param_int(self, name: str, value: int) -> None:
        if name == "MAV_1_MODE":
            raise RuntimeError("denied")
        self.values[name] = value


def test_parameters_are_read_by_their_type_and_the_other_when_px4_says_wrong_type() -> None:
    from companion.io.px4_setup import ParamApi, read_params, write_params

    params: ParamApi = _Params({"COM_OF_LOSS_T": 0.5, "EKF2_HGT_REF": 3, "MC_ROLL_P": 6.5})
    got = read_params(params, ["COM_OF_LOSS_T", "EKF2_HGT_REF", "MC_ROLL_P", "NAV_DLL_ACT"])
    # MC_ROLL_P is REAL32 for the check but INT32 in this PX4: read as its other type
    assert got == {"COM_OF_LOSS_T": 0.5, "EKF2_HGT_REF": 3.0, "MC_ROLL_P": 6.0, "NAV_DLL_ACT": None}
    assert write_params(params, {"COM_OF_LOSS_T": 0.4, "MAV_1_MODE": 2}) == {
        "COM_OF_LOSS_T": "",
        "MAV_1_MODE": "denied",
    }


# --- commands ----------------------------------------------------------------------------------


class _Action:
    """MAVSDK's Action and Offboard plugins: ``*_async(callback)`` answer from another
    thread (as MAVSDK's does), or never; the blocking calls fail as told."""

    def __init__(self, answer: object | None, failing: frozenset[str] = frozenset()) -> None:
        self.answer = answer
        self.failing = failing
        self.called: list[str] = []

    def __getattr__(self, name: str) -> Any:
        import threading

        def call(*args: Any) -> None:
            self.called.append(name)
            if name.endswith("_async"):
                if self.answer is not None:
                    threading.Thread(target=args[-1], args=(self.answer, None)).start()
            elif name in self.failing:
                raise RuntimeError(f"{name} failed")

        call.__name__ = name  # as a bound method of MAVSDK's is named
        return call


def _commands(plugin: _Action, timeout_s: float = 1.0) -> Any:
    from companion.io.px4link.mavsdk_commands import MavsdkCommands

    return MavsdkCommands(asyncio.get_running_loop(), plugin, plugin, timeout_s, lambda: True)


def test_a_command_succeeds_or_says_why_not() -> None:
    from mavsdk.plugins.action import ActionResult
    from mavsdk.plugins.offboard import OffboardResult

    async def run() -> None:
        await _commands(_Action(ActionResult.SUCCESS)).arm()
        await _commands(_Action(OffboardResult.SUCCESS)).offboard_start()
        with pytest.raises(CommandFailed, match=r"^land: COMMAND_DENIED$"):
            await _commands(_Action(ActionResult.COMMAND_DENIED)).land()
        with pytest.raises(CommandFailed, match=r"^offboard stop: NO_SETPOINT_SET$"):
            await _commands(_Action(OffboardResult.NO_SETPOINT_SET)).offboard_stop()
        with pytest.raises(CommandFailed, match=r"^kill_async: no answer$"):
            await _commands(_Action(None), timeout_s=0.05).kill()

    asyncio.run(run())


def test_the_watchdogs_hold_falls_back_to_hold_then_land() -> None:
    async def run() -> None:
        ok = _Action(None)
        assert _commands(ok).hold_blocking() == "offboard_stop" and ok.called == ["stop"]
        no_offboard = _Action(None, frozenset({"stop"}))
        assert _commands(no_offboard).hold_blocking() == "hold"
        only_land = _Action(None, frozenset({"stop", "hold"}))
        assert _commands(only_land).hold_blocking() == "land"
        with pytest.raises(CommandFailed, match="offboard stop: stop failed; hold: hold failed"):
            _commands(_Action(None, frozenset({"stop", "hold", "land"}))).hold_blocking()

    asyncio.run(run())


def test_the_ingest_keeps_only_checked_attitudes_and_positions() -> None:
    ingest = TelemetryIngest(IngestLimits(position_max_m=100.0))
    q = SimpleNamespace(w=1.0, x=0.0, y=0.0, z=0.0, timestamp_us=1_000_000)
    ingest.on_attitude(SimpleNamespace(w=2.0, x=0.0, y=0.0, z=0.0, timestamp_us=990_000), None)
    assert ingest.attitude is None
    ingest.on_attitude(q, None)
    assert ingest.attitude is not None
    expected = q_enu_flu_from_px4(np.array([1.0, 0.0, 0.0, 0.0]))  # in the paper's frames
    assert ingest.attitude.q_enu_flu == pytest.approx(expected)

    def pv(north_m: float) -> SimpleNamespace:
        return SimpleNamespace(
            position=SimpleNamespace(north_m=north_m, east_m=0.0, down_m=-1.0),
            velocity=SimpleNamespace(north_m_s=0.0, east_m_s=0.0, down_m_s=0.0),
        )

    ingest.on_position(pv(500.0), None)
    assert ingest.local_position is None
    ingest.on_position(pv(5.0), None)
    assert ingest.local_position is not None and ingest.local_position.p_ned_m[0] == 5.0
    assert ingest.px4_rejected == {
        "imu": {},
        "attitude": {"quaternion_norm": 1},
        "local_position": {"out_of_range": 1},
    }
