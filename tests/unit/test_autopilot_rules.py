"""The pure rules of ``sim.autopilot``: PX4 mode encoding, offboard proof of life, failsafe
mapping, land detector, EKF2 vision timing, PARAM encoding, PX4's position controller,
link faults and the shim's settings. The last group (marked ``sim``) drives the whole
:class:`PX4Vehicle` with a made-up clock against the ideal model, without any socket."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from companion.config import load_vehicle
from companion.frames import quat_to_matrix, rotation_angle_between
from companion.section import ConfigError
from sim.autopilot import ekf, modes
from sim.autopilot.faults import LinkFaults
from sim.autopilot.modes import FlightMode, LandDetector, OffboardSignal
from sim.autopilot.params import ParamStore, decode_value, encode_value
from sim.autopilot.position_control import (
    MpcParams,
    PositionController,
    PositionSetpoint,
    bodyz_to_attitude,
    limit_tilt,
)
from sim.autopilot.settings import AutopilotConfig, load_autopilot_config
from sim.autopilot.vehicle import PX4Vehicle

G = 9.80665

# --- mode encoding -------------------------------------------------------------------------


@pytest.mark.unit
def test_px4_custom_mode_known_values() -> None:
    # px4_custom_mode.h: main mode in byte 2, sub mode in byte 3
    assert FlightMode.OFFBOARD.custom_mode == 6 << 16 == 393216
    assert FlightMode.POSCTL.custom_mode == 3 << 16
    assert FlightMode.HOLD.custom_mode == (4 << 16) | (3 << 24) == 50593792
    assert FlightMode.LAND.custom_mode == (4 << 16) | (6 << 24) == 100925440
    assert FlightMode.TAKEOFF.custom_mode == (4 << 16) | (2 << 24)


@pytest.mark.unit
def test_custom_mode_round_trip_for_every_mode() -> None:
    for mode in modes.REQUESTABLE:
        main, sub = modes.decode_custom_mode(mode.custom_mode)
        assert (main, sub) == (mode.main, mode.sub)
        assert modes.mode_from_custom(main, sub) is mode
    with pytest.raises(ValueError):
        modes.encode_custom_mode(256, 0)


@pytest.mark.unit
def test_set_mode_command_parameters() -> None:
    f = modes.mode_from_set_mode_command
    assert f(1, 6, 0) is FlightMode.OFFBOARD
    assert f(129, 4, 3) is FlightMode.HOLD  # the armed bit in param1 only mirrors base_mode
    assert f(1, 4, 6) is FlightMode.LAND
    assert f(1, 3, 1) is FlightMode.POSCTL  # POSCTL sub-modes are ignored, as in PX4
    assert f(0, 6, 0) is None  # no custom-mode flag
    assert f(1, 4, 4) is None  # AUTO.MISSION is not emulated
    assert f(1, 2, 0) is FlightMode.ALTCTL
    assert f(1, 1, 0) is None  # MANUAL is not emulated
    # Descend reports AUTO.LAND, Termination MANUAL (mavlink get_px4_custom_mode)
    assert FlightMode.DESCEND.custom_mode == FlightMode.LAND.custom_mode
    assert FlightMode.TERMINATION.custom_mode == 1 << 16
    assert f(1, math.nan, 0) is None
    assert modes.base_mode(False) == 1 and modes.base_mode(True) == 129


# --- offboard rules -------------------------------------------------------------------------


def _stream(sig: OffboardSignal, t0: float, t1: float, rate_hz: float) -> float:
    t = t0
    while t <= t1 + 1e-9:
        sig.on_setpoint(t)
        t += 1.0 / rate_hz
    return t - 1.0 / rate_hz


@pytest.mark.unit
def test_offboard_signal_is_one_setpoint_newer_than_com_of_loss_t() -> None:
    """offboardCheck.cpp: available while the newest setpoint is at most COM_OF_LOSS_T old;
    one setpoint suffices (PX4's guide's "> 2 Hz for 1 s" is not in its code)."""
    sig = OffboardSignal(loss_timeout_s=1.0)
    assert not sig.available(0.0) and sig.lost(0.0)
    sig.on_setpoint(0.0)
    assert sig.available(0.0) and sig.available(0.99)
    assert sig.lost(1.01)
    for k in range(10):  # a 1 Hz stream keeps it
        sig.on_setpoint(1.0 + k)
        assert sig.available(1.0 + k + 0.9)
    sig.loss_timeout_s = 0.3
    assert sig.lost(10.0 + 0.31)


# --- land detector ------------------------------------------------------------------------------


@pytest.mark.unit
def test_land_detector_goes_through_its_three_stages_and_clears_at_once() -> None:
    """PX4 MulticopterLandDetector: ground contact, maybe landed, landed, a third of
    LNDMC_TRIG_TIME each; the thrust taking off clears every stage at once."""
    ld = LandDetector()
    ld.reset(landed=False)
    still, zero = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    stages = []
    for k in range(121):  # 1.2 s at 100 Hz, thrust at idle (no climb-rate control)
        ld.update(k * 0.01, still, zero, 0.05, 0.4)
        stages.append((ld.ground_contact, ld.maybe_landed, ld.landed))
    first = [next(k for k, st in enumerate(stages) if st[i]) * 0.01 for i in range(3)]
    assert first == pytest.approx([1 / 3, 2 / 3, 1.0], abs=0.03)  # 10 ms steps, 3 stages
    # lift-off: thrust above the low-thrust band -> in the air immediately
    assert not ld.update(1.21, (0.0, 0.0, -0.3), zero, 0.5, 0.4)
    assert not ld.ground_contact and not ld.maybe_landed


@pytest.mark.unit
def test_land_detector_never_lands_a_falling_or_rotating_vehicle() -> None:
    for v, w in (((0.0, 0.0, 2.0), (0.0, 0.0, 0.0)), ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))):
        ld = LandDetector()
        ld.reset(landed=False)
        for k in range(300):
            assert not ld.update(k * 0.01, v, w, 0.0, 0.4)


@pytest.mark.unit
def test_land_detector_needs_a_commanded_descent_in_climb_rate_modes() -> None:
    """In Hold (no descent commanded) low thrust on its own is no ground contact; in Land
    (MPC_LAND_SPEED down) it is."""
    hold, land = LandDetector(), LandDetector()
    for ld in (hold, land):
        ld.reset(landed=False)
    for k in range(200):
        t = k * 0.01
        hold.update(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.1, 0.4, climb_rate_control=True)
        land.update(
            t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.1, 0.4, climb_rate_control=True, in_descend=True
        )
    assert not hold.ground_contact and not hold.landed
    assert land.landed


# --- EKF2 vision timing -------------------------------------------------------------------------


def _upd(
    est: ekf.VisionEstimator, t: float, v: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> ekf.PositionEstimate:
    return est.update(t, 0.01, np.zeros(3), np.asarray(v, float), np.zeros(3))


@pytest.mark.unit
def test_ev_fusion_stops_after_0p4_s_and_position_invalid_after_5_s() -> None:
    est = ekf.VisionEstimator(ekf.EstimatorParams(), truth_fallback=False)
    assert not _upd(est, 0.0).valid  # no vision yet
    # EKF2 starts vision fusion on a sample < EV_MAX_INTERVAL (0.2 s) after the one before
    assert not est.on_vision(-0.05, np.array([1.0, 2.0, -3.0]))
    assert est.on_vision(0.0, np.array([1.0, 2.0, -3.0]))
    e = _upd(est, 0.39)
    assert e.valid and e.fusing_vision and e.source == "vision"
    e = _upd(est, 0.41)
    assert e.valid and not e.fusing_vision and e.dead_reckoning
    t = 0.41
    while t < 4.99:
        t += 0.01
        assert _upd(est, t).valid
    assert not _upd(est, 5.01).valid


def _fly_line(
    est: ekf.VisionEstimator,
    *,
    speed_m_s: float,
    latency_s: float,
    stamp: str,
    until_s: float = 3.0,
    offset_m: float = 0.0,
    offset_from_s: float = math.inf,
    reset_counter: int | None = None,
) -> list[tuple[float, ekf.PositionEstimate]]:
    """Truth moves along north at ``speed_m_s``; vision measures it (offset by ``offset_m``
    from ``offset_from_s``) every 10 ms and arrives ``latency_s`` later, stamped with its
    measurement time (``stamp="measured"``) or not at all (``"arrival"``)."""
    out = []
    pending: list[tuple[float, float, np.ndarray]] = []
    for k in range(round(until_s / 0.0025)):
        t = k * 0.0025
        p = np.array([speed_m_s * t, 0.0, -1.0])
        if k % 4 == 0:
            meas = p + (np.array([offset_m, 0.0, 0.0]) if t >= offset_from_s else 0.0)
            pending.append((t + latency_s, t, meas))
        while pending and pending[0][0] <= t + 1e-12:
            arrive, t_meas, meas = pending.pop(0)
            est.on_vision(
                arrive,
                meas,
                sample_time_s=t_meas if stamp == "measured" else None,
                reset_counter=reset_counter,
            )
        out.append((t, est.update(t, 0.0025, p, np.array([speed_m_s, 0.0, 0.0]), np.zeros(3))))
    return out


@pytest.mark.unit
def test_ev_delay_and_stamps_set_the_estimates_lag_as_ekf2s_sample_time() -> None:
    """EKF2 fuses a vision sample at its sample time (timesync-mapped stamp, or the arrival
    time before TIMESYNC converged) less EKF2_EV_DELAY: a delay it does not know of shows
    as a lag of speed x delay error."""
    lat = 0.030
    for stamp, delay_s, lag_m in (
        ("measured", 0.0, 0.0),  # synced stamps: no lag
        ("arrival", 0.0, 2.0 * lat),  # arrival time, no EV_DELAY: 30 ms of lag at 2 m/s
        ("arrival", lat, 0.0),  # EKF2_EV_DELAY covers the latency
    ):
        est = ekf.VisionEstimator(ekf.EstimatorParams(ev_delay_s=delay_s))
        trace = _fly_line(est, speed_m_s=2.0, latency_s=lat, stamp=stamp)
        t, e = trace[-1]
        assert e.fusing_vision
        assert 2.0 * t - float(e.p_ned_m[0]) == pytest.approx(lag_m, abs=0.004), (stamp, delay_s)


@pytest.mark.unit
def test_ev_fusion_smooths_a_step_and_the_gate_rejects_then_resets_after_1_s() -> None:
    # a 5 cm step is inside the gate (5 SD of the innovation): followed over samples
    est = ekf.VisionEstimator(ekf.EstimatorParams())
    trace = _fly_line(est, speed_m_s=0.0, latency_s=0.0, stamp="measured", offset_m=0.05,
                      offset_from_s=1.0)  # fmt: skip
    e_after = {round(t, 4): e for t, e in trace}
    first = float(e_after[1.0025].p_ned_m[0])
    assert 0.0 < first < 0.025  # not at once
    assert float(trace[-1][1].p_ned_m[0]) == pytest.approx(0.05, abs=0.002)
    assert est.gated == 0
    # a 5 m jump fails the gate for 1 s (no_aid_timeout_max), then resets to vision
    est = ekf.VisionEstimator(ekf.EstimatorParams())
    trace = _fly_line(est, speed_m_s=0.0, latency_s=0.0, stamp="measured", offset_m=5.0,
                      offset_from_s=1.0, until_s=3.0)  # fmt: skip
    at = {round(t, 4): e for t, e in trace}
    # gated: the estimate is not pulled (it coasts on the IMU, drifting by its bias)
    assert abs(float(at[1.9].p_ned_m[0])) < 0.05 and at[1.9].dead_reckoning
    assert est.gated > 50
    assert float(at[2.1].p_ned_m[0]) == pytest.approx(5.0, abs=1e-6)
    assert at[2.1].reset_counter == at[1.9].reset_counter + 1


@pytest.mark.unit
def test_a_changed_vision_reset_counter_resets_the_position_ungated() -> None:
    est = ekf.VisionEstimator(ekf.EstimatorParams())
    _fly_line(est, speed_m_s=0.0, latency_s=0.0, stamp="measured", until_s=1.0, reset_counter=3)
    before = est.reset_counter
    est.on_vision(1.0, np.array([7.0, 0.0, -1.0]), sample_time_s=1.0, reset_counter=4)
    e = est.update(1.0, 0.0025, np.array([0.0, 0.0, -1.0]), np.zeros(3), np.zeros(3))
    assert float(e.p_ned_m[0]) == pytest.approx(7.0) and est.reset_counter == before + 1
    assert est.gated == 0


@pytest.mark.unit
def test_dead_reckoning_drifts_with_the_accelerometer_bias() -> None:
    bias = (0.1, 0.0, 0.0)
    est = ekf.VisionEstimator(ekf.EstimatorParams(dead_reckoning_bias_ned_m_s2=bias))
    est.on_vision(-0.05, np.zeros(3))  # fusion starts on the second sample (EV_MAX_INTERVAL)
    est.on_vision(0.0, np.zeros(3))
    _upd(est, 0.0)
    for k in range(1, 201):  # 2 s at 100 Hz, at rest
        e = _upd(est, 0.4 + 0.01 * k)
    # after 2 s of dead reckoning: x = b t^2 / 2 = 0.2 m
    assert e.p_ned_m[0] == pytest.approx(0.5 * 0.1 * 2.0**2, rel=0.02)


@pytest.mark.unit
def test_vision_rejected_when_not_finite_or_disabled_and_truth_fallback() -> None:
    est = ekf.VisionEstimator(ekf.EstimatorParams(ev_ctrl=0), truth_fallback=False)
    assert not est.on_vision(0.0, np.zeros(3))
    est.set_params(ekf.EstimatorParams())
    assert not est.on_vision(0.0, np.array([math.nan, 0.0, 0.0]))
    assert est.rejected == 2 and est.accepted == 0
    gps_like = ekf.VisionEstimator(ekf.EstimatorParams(), truth_fallback=True)
    e = gps_like.update(0.0, 0.01, np.array([4.0, 5.0, -6.0]), np.zeros(3), np.zeros(3))
    assert e.valid and e.source == "truth"
    np.testing.assert_allclose(e.p_ned_m, [4.0, 5.0, -6.0])
    # fusion starts only on a sample < EV_MAX_INTERVAL (0.2 s) after the previous one
    assert not gps_like.on_vision(0.9, np.zeros(3))
    assert gps_like.on_vision(1.0, np.zeros(3))
    assert gps_like.reset_counter == 1
    # after a 1 s gap the first sample cannot restart it, the next one does (a reset)
    assert not gps_like.on_vision(2.0, np.zeros(3))
    assert gps_like.on_vision(2.1, np.zeros(3))
    assert gps_like.reset_counter == 2


# --- PARAM protocol -----------------------------------------------------------------------------


@pytest.mark.unit
def test_int32_params_are_bytewise_encoded() -> None:
    store = ParamStore()
    spec = store.spec("COM_OBL_RC_ACT")
    for value in (0, 4, 7):
        raw = encode_value(spec, value)
        assert struct.pack("<f", raw) == struct.pack("<i", value)
        assert decode_value(6, raw) == value
    assert decode_value(6, encode_value(store.spec("EKF2_NOAID_TOUT"), 5_000_000)) == 5_000_000
    assert decode_value(9, 0.25) == 0.25
    assert decode_value(2, struct.unpack("<f", struct.pack("<i", -3))[0]) == -3  # INT8


@pytest.mark.unit
def test_param_store_checks_ranges_and_reports_changes() -> None:
    store = ParamStore()
    seen: list[tuple[str, float]] = []
    store.on_change = lambda n, v: seen.append((n, v))
    assert store.get("COM_OF_LOSS_T") == 1.0 and store.get("COM_FAIL_ACT_T") == 5.0
    store.set("COM_OF_LOSS_T", 0.5)
    assert seen == [("COM_OF_LOSS_T", 0.5)]
    with pytest.raises(ValueError, match="outside"):
        store.set("COM_OBL_RC_ACT", 9)
    with pytest.raises(ValueError, match="integer"):
        store.set("COM_OBL_RC_ACT", 1.5)
    with pytest.raises(ValueError, match="read-only"):
        store.set("MAV_SYS_ID", 2)
    with pytest.raises(KeyError):
        store.set("NOT_A_PARAM", 1.0)
    assert store.by_index(store.index("MPC_XY_P")) == "MPC_XY_P"


# --- position controller ------------------------------------------------------------------------


def _tilt(q: np.ndarray) -> float:
    return math.acos(float(quat_to_matrix(q)[2, 2]))


@pytest.mark.unit
def test_position_control_at_the_setpoint_gives_hover_thrust_level() -> None:
    pc = PositionController(MpcParams(thr_hover=0.36))
    sp = PositionSetpoint(p_ned_m=(1.0, 2.0, -1.5), v_ned_m_s=(0.0, 0.0, 0.0), yaw_rad=0.7)
    out = pc.update(sp, np.array([1.0, 2.0, -1.5]), np.zeros(3), np.zeros(3), 0.0, 0.01)
    assert out.thrust_norm == pytest.approx(0.36)
    assert _tilt(out.q_ned_frd) == pytest.approx(0.0, abs=1e-9)
    want = np.array([math.cos(0.35), 0.0, 0.0, math.sin(0.35)])  # yaw 0.7 about NED down
    assert rotation_angle_between(quat_to_matrix(out.q_ned_frd), quat_to_matrix(want)) < 1e-9


@pytest.mark.unit
def test_position_error_north_tilts_nose_down_and_tilt_is_limited() -> None:
    pc = PositionController(MpcParams(thr_hover=0.5))
    sp = PositionSetpoint(p_ned_m=(1.0, 0.0, 0.0), yaw_rad=0.0)
    out = pc.update(sp, np.zeros(3), np.zeros(3), np.zeros(3), 0.0, 0.01)
    # P on position (0.95/s) then P on velocity (1.8/s): a_north = 1.71 m/s^2
    assert out.thrust_ned[0] / -out.thrust_ned[2] == pytest.approx(0.95 * 1.8 / G, rel=1e-6)
    R = quat_to_matrix(out.q_ned_frd)
    assert R[0, 2] < 0.0  # body z (down) leans back: the thrust points north
    far = PositionSetpoint(p_ned_m=(1000.0, 0.0, 0.0), yaw_rad=0.0)
    out = pc.update(far, np.zeros(3), np.zeros(3), np.zeros(3), 0.0, 0.01)
    assert math.degrees(_tilt(out.q_ned_frd)) == pytest.approx(45.0, abs=1e-6)


@pytest.mark.unit
def test_nan_axes_are_not_controlled() -> None:
    pc = PositionController(MpcParams(thr_hover=0.5))
    # velocity-only setpoint: 1 m/s down from rest, position far away ignored
    sp = PositionSetpoint(v_ned_m_s=(0.0, 0.0, 1.0))
    out = pc.update(sp, np.array([50.0, 50.0, -10.0]), np.zeros(3), np.zeros(3), 0.0, 0.01)
    assert out.thrust_norm == pytest.approx(0.5 * (1.0 - 4.0 / G), rel=1e-6)
    assert _tilt(out.q_ned_frd) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.unit
def test_tilt_and_body_z_helpers() -> None:
    z = limit_tilt(np.array([1.0, 0.0, 0.0]), math.radians(30.0))
    np.testing.assert_allclose(z, [0.5, 0.0, math.cos(math.radians(30.0))], atol=1e-12)
    q = bodyz_to_attitude(np.array([0.0, 0.0, 1.0]), -1.2)
    np.testing.assert_allclose(q, [math.cos(-0.6), 0.0, 0.0, math.sin(-0.6)], atol=1e-12)


# --- link faults ----------------------------------------------------------------------------------


@pytest.mark.unit
def test_packet_loss_is_seeded_and_has_the_set_rate() -> None:
    def run(seed: int) -> list[bool]:
        f = LinkFaults(seed)
        f.set_loss(0.2, "tx")
        return [f.route(float(k), "tx") is None for k in range(5000)]

    a, b = run(7), run(7)
    assert a == b
    assert sum(a) / len(a) == pytest.approx(0.2, abs=0.02)
    f = LinkFaults(7)
    f.set_loss(0.2, "tx")
    assert all(f.route(0.0, "rx") is not None for _ in range(100))  # rx untouched


@pytest.mark.unit
def test_drop_and_delay_windows_and_fifo_jitter() -> None:
    f = LinkFaults(1)
    f.drop(10.0, 1.0, "rx")
    assert f.route(10.5, "rx") is None
    assert f.route(11.0, "rx") == 11.0  # window over
    f.delay(20.0, 2.0, 0.3, "tx")
    assert f.route(20.1, "tx") == pytest.approx(20.4)
    assert f.route(23.0, "tx") == 23.0
    f.set_jitter(0.05, "tx")
    releases = [f.route(30.0 + 0.001 * k, "tx") for k in range(200)]
    assert all(r is not None for r in releases)
    assert releases == sorted(releases)  # FIFO kept
    assert max(r - (30.0 + 0.001 * k) for k, r in enumerate(releases)) <= 0.05 + 0.2
    f.stop_heartbeats(40.0, 2.0)
    assert f.heartbeats_stopped(41.0) and not f.heartbeats_stopped(42.5)
    with pytest.raises(ValueError):
        f.set_loss(1.5)
    with pytest.raises(ValueError):
        f.drop(0.0, 1.0, "sideways")


# --- settings ----------------------------------------------------------------------------


@pytest.mark.unit
def test_settings_file_and_errors(tmp_path: Path) -> None:
    cfg = load_autopilot_config()
    assert cfg == AutopilotConfig()  # the shipped file spells out the defaults
    bad = tmp_path / "ap.toml"
    bad.write_text("[autopilot]\nremote_port = 70000\n")
    with pytest.raises(ConfigError, match="remote_port"):
        load_autopilot_config(bad)
    bad.write_text("[autopilot]\nremote_prot = 14540\n")
    with pytest.raises(ConfigError, match=r"did you mean autopilot\.remote_port"):
        load_autopilot_config(bad)
    ok = tmp_path / "ok.toml"
    ok.write_text("[autopilot]\nsystem_id = 3\n[params]\nCOM_OF_LOSS_T = 0.5\n")
    cfg = load_autopilot_config(ok)
    assert cfg.system_id == 3 and cfg.params == {"COM_OF_LOSS_T": 0.5}


# --- the commander, driven by a made-up clock (no sockets) ------------------------------------


class _Recorder:
    """A link that is never opened: the vehicle's sends go nowhere."""

    def __init__(self) -> None:
        from sim.autopilot.link import MavlinkLink

        # never opened: send() is a no-op without a socket
        self.link = MavlinkLink(system_id=1, component_id=1, remote=("127.0.0.1", 9))


def _vehicle(**params: float) -> PX4Vehicle:
    from sim.ideal import IdealModel
    from sim.vehicle import TrueVehicle

    told = load_vehicle("quadro_xl")
    cfg = AutopilotConfig(local_port=0, ev_required=False, params=dict(params))
    physics = IdealModel(TrueVehicle.paper(told), physics_dt_s=0.0025)
    return PX4Vehicle(cfg, physics, told, _Recorder().link)


class _Msg:
    """Just enough of a pymavlink message for PX4Vehicle handlers."""

    def __init__(self, mtype: str, src: tuple[int, int] = (1, 195), **fields: object) -> None:
        self._type = mtype
        self._src = src
        self.target_system = 1
        self.target_component = 1
        self.__dict__.update(fields)

    def get_type(self) -> str:
        return self._type

    def get_srcSystem(self) -> int:
        return self._src[0]

    def get_srcComponent(self) -> int:
        return self._src[1]


def _rates_sp(thrust: float) -> _Msg:
    return _Msg(
        "SET_ATTITUDE_TARGET",
        type_mask=128,
        q=[0.0, 0.0, 0.0, 0.0],
        body_roll_rate=0.0,
        body_pitch_rate=0.0,
        body_yaw_rate=0.0,
        thrust=thrust,
    )


def _cmd(command: int, *p: float) -> _Msg:
    ps = list(p) + [0.0] * (7 - len(p))
    return _Msg("COMMAND_LONG", command=command, **{f"param{i + 1}": v for i, v in enumerate(ps)})


@pytest.mark.sim
def test_commander_offboard_loss_lands_at_once_and_setpoints_bring_offboard_back() -> None:
    """PX4 v1.15 (failsafe.cpp checkModeFallback): offboard loss is a mode fallback with
    user takeover Always, so COM_FAIL_ACT_T does not delay it: COM_OBL_RC_ACT = 4 lands
    COM_OF_LOSS_T after the last setpoint. The fallback clears with its condition and the
    intention is still Offboard: the next setpoint takes the vehicle back to Offboard."""
    v = _vehicle(COM_FAIL_ACT_T=5.0, COM_OBL_RC_ACT=4)
    t0 = v.boot_s
    dt = 0.0025
    t = 0.0
    v.handle(_rates_sp(0.0), t0 + t)
    # disarmed, Offboard is accepted even without setpoints; arming then needs the signal
    assert v.handlers.command(_cmd(176, 1.0, 6.0, 0.0), t0 + t) == 0
    last_sp = t
    while t < 3.0:
        if t - last_sp >= 0.05:
            v.handle(_rates_sp(0.42 if t > 0.3 else 0.0), t0 + t)
            last_sp = t
        if t == pytest.approx(0.2, abs=dt / 2):
            assert v.handlers.command(_cmd(400, 1.0), t0 + t) == 0  # armed in Offboard
        v.tick(t0 + t, dt)
        t += dt
    assert v.mode is FlightMode.OFFBOARD and v.armed and not v.land_detector.landed
    t_stop = last_sp
    modes_seen: list[tuple[float, FlightMode]] = []
    while t < t_stop + 1.6:
        v.tick(t0 + t, dt)
        if not modes_seen or modes_seen[-1][1] is not v.mode:
            modes_seen.append((t - t_stop, v.mode))
        t += dt
    (t_land, m_land) = modes_seen[1]
    assert m_land is FlightMode.LAND  # no Hold first
    assert t_land == pytest.approx(1.0, abs=2 * dt)  # COM_OF_LOSS_T
    assert v.failsafe_cause == "no offboard signal" and v.user_mode is FlightMode.OFFBOARD
    v.handle(_rates_sp(0.42), t0 + t)  # the link is back
    v.tick(t0 + t, dt)
    assert v.mode is FlightMode.OFFBOARD and v.failsafe_cause == ""


@pytest.mark.sim
def test_commander_refuses_to_arm_without_position_and_says_why() -> None:
    from sim.ideal import IdealModel
    from sim.vehicle import TrueVehicle

    told = load_vehicle("quadro_xl")
    cfg = AutopilotConfig(local_port=0, ev_required=True, params={"EKF2_EV_CTRL": 15})
    v = PX4Vehicle(cfg, IdealModel(TrueVehicle.paper(told)), told, _Recorder().link)
    t0 = v.boot_s
    v.tick(t0 + 0.01, 0.0025)
    assert v.mode is FlightMode.HOLD  # PX4 boots in Hold
    assert v.handlers.command(_cmd(400, 1.0), t0 + 0.02) == 1  # TEMPORARILY_REJECTED
    assert "Preflight Fail: No valid local position estimate" in v.statustexts
    assert "Preflight Fail: No valid global position estimate" in v.statustexts
    v.handle(_Msg("VISION_POSITION_ESTIMATE", x=0.0, y=0.0, z=0.0), t0 + 0.025)
    v.handle(_Msg("VISION_POSITION_ESTIMATE", x=0.0, y=0.0, z=0.0), t0 + 0.03)
    v.tick(t0 + 0.04, 0.0025)
    v.statustexts.clear()
    # a local position, but Hold needs a global one: an EKF origin
    assert v.handlers.command(_cmd(400, 1.0), t0 + 0.05) == 1
    assert list(v.statustexts)[1:] == ["Preflight Fail: No valid global position estimate"]
    v.handle(
        _Msg("SET_GPS_GLOBAL_ORIGIN", latitude=473977420, longitude=85455940, altitude=488000),
        t0 + 0.06,
    )
    v.handle(_Msg("VISION_POSITION_ESTIMATE", x=0.0, y=0.0, z=0.0), t0 + 0.07)
    v.tick(t0 + 0.08, 0.0025)
    assert v.handlers.command(_cmd(400, 1.0), t0 + 0.09) == 0
    # a kill (force disarm) is always accepted
    assert v.handlers.command(_cmd(400, 0.0, 21196.0), t0 + 0.1) == 0 and not v.armed


def test_an_inner_loop_gain_in_the_shim_config_reaches_the_controller() -> None:
    """``[params]`` MC_* overrides were stored (and read back over PARAM) but the rate
    controller kept its file gains: they were applied before the change hook existed."""
    default = _vehicle()
    v = _vehicle(MC_ROLLRATE_P=0.31)
    assert v.params.get("MC_ROLLRATE_P") == pytest.approx(0.31)
    assert v.control.rc_params.rate.roll.p == pytest.approx(0.31)
    assert default.control.rc_params.rate.roll.p != pytest.approx(0.31)
