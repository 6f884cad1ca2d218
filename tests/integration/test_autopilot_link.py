"""``sim.autopilot`` and the MAVLink link, as the real MAVSDK-Python 4.x and a raw pymavlink
peer see it: identity, telemetry rates and the PARAM protocol; the link's fault hooks
(drop, delay, loss, jitter, stopped heartbeats, restart), a setpoint flood, and the
simulator as its own process taking faults from the command line.

Harness: :mod:`tests.integration.autopilot_rig`.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import socket
import time
from typing import Any

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"

from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState
from pymavlink.dialects.v20 import common as mavlink

from companion.frames import R_ned_frd_from_R_enu_flu, enu_to_ned, log_so3, quat_to_matrix
from sim.autopilot import Autopilot
from sim.autopilot.settings import AutopilotConfig
from sim.control import ControlClient, ControlServer, parts
from sim.harness import free_udp_port, px4_as_applied, wait_until_async
from tests.integration.autopilot_rig import MODEL, asyncio_test, figure, rig

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]


# --- a raw MAVLink peer ------------------------------------------------------------------------


class RawPeer:
    """A pymavlink endpoint on the shim's remote port: counts what arrives, sends commands."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=195)
        self.rx = mavlink.MAVLink(None)
        self.addr: tuple[str, int] | None = None

    def close(self) -> None:
        self.sock.close()

    def collect(self, duration_s: float) -> list[tuple[float, Any]]:
        out: list[tuple[float, Any]] = []
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            try:
                data, self.addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            now = time.monotonic()
            for m in self.rx.parse_buffer(data) or []:
                out.append((now, m))
        return out

    def send(self, msg: Any) -> None:
        assert self.addr is not None
        self.sock.sendto(msg.pack(self.mav), self.addr)

    def command(self, cmd: int, *p: float) -> None:
        ps = list(p) + [0.0] * (7 - len(p))
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *ps))


def _of(msgs: list[tuple[float, Any]], mtype: str) -> list[tuple[float, Any]]:
    return [(t, m) for t, m in msgs if m.get_type() == mtype]


# --- the tests ---------------------------------------------------------------------------------


@asyncio_test
async def test_mavsdk_sees_a_px4_quadrotor_and_reads_its_telemetry() -> None:
    from mavsdk.autopilot import Autopilot as MavAutopilot
    from mavsdk.vehicle import Vehicle as MavVehicle

    async with rig() as r:
        assert await r.system.autopilot_type() == MavAutopilot.PX4
        assert await r.system.vehicle_type() == MavVehicle.MULTICOPTER
        await wait_until_async(lambda: r.tel.landed is not None and r.tel.mode is not None, 3.0)
        assert r.tel.armed is False
        assert r.tel.mode == FlightMode.HOLD
        assert r.tel.landed == LandedState.ON_GROUND
        health = await r.telemetry.health()
        await wait_until_async(lambda: r.ap.status().fusing_vision, 3.0, "vision fused")
        # telemetry is the vision-fused estimate (NED) and EKF2's attitude (its own error,
        # within half a degree of the truth at rest)
        s = r.ap.true_state()
        assert r.tel.p_ned_m is not None and r.tel.q_ned_frd is not None
        np.testing.assert_allclose(r.tel.p_ned_m, enu_to_ned(s.p_enu_m), atol=0.02)
        R_true = R_ned_frd_from_R_enu_flu(s.R_enu_flu)
        R_px4 = quat_to_matrix(r.tel.q_ned_frd)
        assert float(np.linalg.norm(log_so3(R_px4.T @ R_true))) < math.radians(0.5)
        health = await r.telemetry.health()
        assert health.is_local_position_ok and health.is_armable and health.is_home_position_ok
        # PX4's onboard link rate for ATTITUDE_QUATERNION is 50 Hz
        n0, t0 = r.tel.attitude_count, time.monotonic()
        await asyncio.sleep(1.0)
        rate = (r.tel.attitude_count - n0) / (time.monotonic() - t0)
        figure("ATTITUDE_QUATERNION rate at MAVSDK", rate, "Hz")
        assert 40.0 <= rate <= 60.0, rate
        # SET_MESSAGE_INTERVAL (MAVSDK set_rate_*) is honoured
        await r.telemetry.set_rate_attitude_quaternion(10.0)
        await asyncio.sleep(0.3)
        n0, t0 = r.tel.attitude_count, time.monotonic()
        await asyncio.sleep(1.0)
        rate = (r.tel.attitude_count - n0) / (time.monotonic() - t0)
        assert 7.0 <= rate <= 13.0, rate
        # PARAM protocol: PX4 names, types and values (PX4's defaults where `companion px4
        # apply`, which the rig stands for, left them)
        assert await r.param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
        assert await r.param.get_param_int("COM_OBL_RC_ACT") == 4  # PX4's default: 0
        assert await r.param.get_param_int("EKF2_EV_CTRL") == 15  # PX4's default: 0
        # the default PX4, v1.18: COM_FLTMODE_BOOT (v1.15 has COM_POSCTL_NAVL instead: the
        # tables of both, u/test_px4_versions.py)
        assert await r.param.get_param_int("COM_FLTMODE_BOOT") == 4
        await r.param.set_param_float("COM_OF_LOSS_T", 0.5)
        assert r.ap.get_param("COM_OF_LOSS_T") == pytest.approx(0.5)
        # inner-loop gains carry PX4's names and the airframe's values (PX4's defaults,
        # config/sim/rate_control.toml, under the vehicle file's [px4] table)
        from companion.config import load_vehicle
        from sim.autopilot.rate_control import load_rate_control_params

        told = load_vehicle(r.ap.config.vehicle)
        gains = load_rate_control_params(r.ap.config.rate_control, vehicle=told)
        assert gains.rate.roll.p == told.px4_param("MC_ROLLRATE_P", math.nan) != 0.15
        roll_p = await r.param.get_param_float("MC_ROLLRATE_P")
        assert roll_p == pytest.approx(gains.rate.roll.p, rel=1e-6)


def test_link_fault_hooks_have_their_effect() -> None:
    port = free_udp_port()
    peer = RawPeer(port)
    ap = Autopilot(
        AutopilotConfig(
            remote_port=port,
            local_port=0,
            ev_required=False,
            seed=3,
            model=MODEL,
            params=px4_as_applied(),
        )
    )
    server = None
    try:
        ap.start()
        # the simulator's control channel (sim.control), served for this autopilot
        server = ControlServer(parts(ap, None, dict), 0).start()
        base = peer.collect(1.0)
        n_att = len(_of(base, "ATTITUDE_QUATERNION"))
        assert 40 <= n_att <= 60  # 50 Hz
        # drop tx for 0.5 s (asked through the control channel): nothing arrives
        with ControlClient(server.port) as ctl:
            reply = ctl.request({"op": "drop_link", "duration_s": 0.5, "direction": "tx"})
            assert reply == {"ok": True, "result": None}
            bad = ctl.request({"op": "mocap_gap", "duration_s": 1.0})
            assert not bad["ok"] and "runs no mocap" in bad["error"]
        peer.collect(0.03)  # what was already on its way
        assert peer.collect(0.4) == []
        assert len(_of(peer.collect(0.5), "ATTITUDE_QUATERNION")) >= 18
        # packet loss 50 % (seeded): about half of the messages arrive
        ap.set_packet_loss(0.5, "tx")
        n = len(_of(peer.collect(2.0), "ATTITUDE_QUATERNION"))
        assert 0.3 * 100 <= n <= 0.7 * 100, n
        ap.set_packet_loss(0.0)
        # delay the replies by 0.3 s: a COMMAND_ACK takes that long
        ap.delay_link(2.0, 0.3, "tx")
        t_send = time.monotonic()
        peer.command(
            mavlink.MAV_CMD_REQUEST_MESSAGE, float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        )
        acks = _of(peer.collect(0.6), "COMMAND_ACK")
        assert acks and acks[0][0] - t_send >= 0.29
        ap.clear_faults()
        # jitter 50 ms: arrival spacing of 50 Hz messages spreads, order is kept
        peer.collect(0.3)
        ap.set_jitter(0.05, "tx")
        att = _of(peer.collect(2.0), "ATTITUDE_QUATERNION")
        ap.set_jitter(0.0)
        gaps = np.diff([t for t, _ in att])
        stamps = [m.time_boot_ms for _, m in att]
        assert stamps == sorted(stamps)
        assert float(np.std(gaps)) > 0.008  # vs < 2 ms without jitter
        # drop rx: a command in the window is never answered
        ap.drop_link(0.5, "rx")
        peer.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148.0)
        assert not _of(peer.collect(0.4), "COMMAND_ACK")
        # stop heartbeats for 1.5 s: no HEARTBEAT, everything else flows
        peer.collect(0.6)
        ap.stop_heartbeats(1.5)
        msgs = peer.collect(1.3)
        assert not _of(msgs, "HEARTBEAT") and len(_of(msgs, "ATTITUDE_QUATERNION")) > 40
        assert _of(peer.collect(1.2), "HEARTBEAT")
        # unknown commands are answered UNSUPPORTED; other components' commands not at all
        peer.command(mavlink.MAV_CMD_DO_SET_SERVO, 1.0, 1500.0)
        peer.send(peer.mav.command_long_encode(1, 100, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        acks = [m for _, m in _of(peer.collect(0.3), "COMMAND_ACK")]
        assert [(a.command, a.result) for a in acks] == [(183, mavlink.MAV_RESULT_UNSUPPORTED)]
        assert acks[0].target_system == 1 and acks[0].target_component == 195
        # arming in Hold (PX4's boot mode) needs a global position: refused until the EKF
        # origin is set; SET_GPS_GLOBAL_ORIGIN is answered with GPS_GLOBAL_ORIGIN, no ACK
        peer.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        msgs = peer.collect(0.2)
        assert _of(msgs, "COMMAND_ACK")[0][1].result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        texts = [m.text for _, m in _of(msgs, "STATUSTEXT")]
        assert "Preflight Fail: No valid global position estimate" in texts, texts
        assert not _of(peer.collect(0.5), "GLOBAL_POSITION_INT")  # no origin: none
        peer.send(peer.mav.set_gps_global_origin_encode(1, 473977420, 85455940, 488000))
        msgs = peer.collect(0.3)
        (_, origin), *_ = _of(msgs, "GPS_GLOBAL_ORIGIN")
        assert (origin.latitude, origin.longitude, origin.altitude) == (473977420, 85455940, 488000)
        assert not _of(msgs, "COMMAND_ACK")
        assert len(_of(peer.collect(0.5), "GLOBAL_POSITION_INT")) >= 3
        # arming: ACCEPTED, and a HEARTBEAT with the armed flag follows at once
        t_arm = time.monotonic()
        peer.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        msgs = peer.collect(0.2)
        ack = _of(msgs, "COMMAND_ACK")[0][1]
        assert ack.command == 400 and ack.result == mavlink.MAV_RESULT_ACCEPTED
        hb_t, hb = _of(msgs, "HEARTBEAT")[0]
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb_t - t_arm < 0.05
        assert hb.custom_mode == (4 << 16) | (3 << 24) and hb.autopilot == 12 and hb.type == 2
        assert ap.status().armed
        # the schedule does not drift: physics time tracks wall time
        st = ap.status()
        drift = st.loop_time_s - st.physics_time_s - st.resync_lost_s
        figure("physics vs wall clock drift", drift * 1e3, "ms")
        assert abs(drift) < 0.05, (drift, st.resyncs)
        # restart: armed vehicle goes silent, comes back disarmed with a new boot time.
        # Judged by the messages' own boot clock, not by arrival (the test may lag).
        t_before = _of(peer.collect(0.2), "ATTITUDE_QUATERNION")[-1][1].time_boot_ms
        ap.restart(downtime_s=0.5)
        t_restart = time.monotonic()
        msgs = peer.collect(1.2)
        att = _of(msgs, "ATTITUDE_QUATERNION")
        old = [m.time_boot_ms for _, m in att if m.time_boot_ms >= t_before]
        new = [(t, m.time_boot_ms) for t, m in att if m.time_boot_ms < t_before]
        assert not old or max(old) - t_before < 300  # the old boot stopped at the restart
        assert new and new[0][0] - t_restart >= 0.45  # silent while rebooting
        assert new[0][1] < 100  # the new boot's clock starts at zero
        hb = _of(msgs, "HEARTBEAT")[-1][1]
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert ap.status().boot_count == 2
        assert ap.error is None
    finally:
        if server is not None:
            server.stop()
        ap.stop()
        peer.close()


def test_setpoint_flood_does_not_starve_heartbeats() -> None:
    """Another process floods the vehicle with setpoints as fast as it can: the bounded
    receive loop keeps the heartbeat and the telemetry going and the ticks on time."""
    import subprocess
    import sys

    port = free_udp_port()
    peer = RawPeer(port)
    ap = Autopilot(AutopilotConfig(remote_port=port, local_port=0, ev_required=False, model=MODEL))
    flooder: subprocess.Popen[bytes] | None = None
    try:
        ap.start()
        host, vport = ap.local_address
        sp = peer.mav.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.0)
        code = (
            "import socket, sys, time\n"
            "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
            f"d = bytes.fromhex('{sp.pack(peer.mav).hex()}')\n"
            "end = time.monotonic() + 3.0\n"
            "n = 0\n"
            "while time.monotonic() < end:\n"
            f"    s.sendto(d, ('{host}', {vport}))\n"
            "    n += 1\n"
            "print(n)\n"
        )
        rx0, t_rx0 = ap.status().rx_messages, time.monotonic()
        flooder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
        time.sleep(0.3)
        msgs = peer.collect(2.2)
        sent = int(flooder.communicate(timeout=10)[0])
        st = ap.status()
        figure("flood datagrams per second", sent / 3.0, "1/s")
        figure("flood: tick lateness p99", st.tick_lateness_p99_ms, "ms")
        assert sent > 20000  # a real flood (> 6600/s, twice what one tick budget allows)
        assert len(_of(msgs, "HEARTBEAT")) >= 2
        assert len(_of(msgs, "ATTITUDE_QUATERNION")) >= 0.7 * 50 * 2.2
        handled = st.rx_messages - rx0
        budget = 16 * 400 * (time.monotonic() - t_rx0 + 0.05)
        figure("flood: messages handled / budget", handled / budget, "")
        assert handled <= budget  # never more than the per-tick budget was read
        assert ap._link is not None and ap._link.counters.rx_deferred > 0
        assert ap.error is None
    finally:
        if flooder is not None and flooder.poll() is None:
            flooder.kill()
            flooder.wait()
        ap.stop()
        peer.close()


@asyncio_test
async def test_heartbeat_stop_makes_mavsdk_report_a_disconnect() -> None:
    async with rig(vision=False, ev_required=False) as r:

        async def connected() -> bool:
            return bool(await r.system.is_connected())

        assert await connected()
        t0 = time.monotonic()
        r.ap.stop_heartbeats(4.0)
        while await connected():
            assert time.monotonic() - t0 < 5.0, "MAVSDK did not notice the missing heartbeats"
            await asyncio.sleep(0.02)
        t_lost = time.monotonic() - t0
        figure("MAVSDK disconnect after heartbeats stop", t_lost, "s")
        assert 2.0 <= t_lost <= 4.0, t_lost  # MAVSDK: 3 s after the last heartbeat
        while not await connected():
            assert time.monotonic() - t0 < 8.0, "MAVSDK did not reconnect"
            await asyncio.sleep(0.02)
        assert time.monotonic() - t0 >= 3.9  # back with the first heartbeat after 4 s


def test_command_line_runs_the_autopilot_alone_and_takes_faults() -> None:
    """``python -m sim run --no-mocap`` in its own process: the autopilot alone, a fault
    over the control channel from ``python -m sim fault``, clean stop on SIGTERM."""
    import signal
    import subprocess
    import sys

    from companion.io.zenoh_session import free_tcp_port

    port, ctl = free_udp_port(), free_tcp_port()
    peer = RawPeer(port)
    args = ["--mav-port", str(port), "--mav-local-port", "0", "--control-port", str(ctl)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim", "run", "--no-mocap", "--no-ev-required", "--model",
         MODEL, "--fifo-priority", "0", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )  # fmt: skip
    try:
        assert _of(peer.collect(5.0), "HEARTBEAT"), "no heartbeat from the simulator process"
        fault = subprocess.run(
            [sys.executable, "-m", "sim", "fault", "--port", str(ctl),
             "drop_link", "duration_s=3.0", "direction=tx"],
            capture_output=True, text=True, timeout=20,
        )  # fmt: skip
        assert fault.returncode == 0, fault.stdout + fault.stderr
        peer.collect(0.05)
        assert peer.collect(1.0) == []  # the drop is in effect (the fault process's
        # start-up and exit take part of the 3 s window)
        msgs = peer.collect(2.5)
        assert _of(msgs, "ATTITUDE_QUATERNION")
        # HIGHRES_IMU at rest: the gyro's white noise, the 400 Hz sample's 0.03 rad/s
        # averaged over PX4's 5 ms integration (0.021 rad/s), around the bias residual
        gyro = np.array([[m.xgyro, m.ygyro, m.zgyro] for _, m in _of(msgs, "HIGHRES_IMU")])
        assert len(gyro) > 20, len(gyro)  # the drop takes part of the window
        # pooled over the three axes (3 x 20+ samples: the estimate's own spread is ~8 %),
        # within 4 standard errors; with the noise off it would be ~1e-5
        pooled = float(np.sqrt(np.mean((gyro - gyro.mean(axis=0)) ** 2)))
        assert 0.014 < pooled < 0.028, (pooled, gyro.std(axis=0))
        status = subprocess.run(
            [sys.executable, "-m", "sim", "fault", "--port", str(ctl), "status"],
            capture_output=True, text=True, timeout=20,
        )  # fmt: skip
        reply = json.loads(status.stdout)
        assert reply["ok"] and reply["result"]["mode"] == "Hold"
        assert reply["result"]["armed"] is False and reply["result"]["mocap"] is None
        refused = subprocess.run(
            [sys.executable, "-m", "sim", "fault", "--port", str(ctl), "mocap_gap",
             "duration_s=1"],
            capture_output=True, text=True, timeout=20,
        )  # fmt: skip
        assert refused.returncode == 1 and "runs no mocap" in refused.stdout
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0, out
        assert f"sending MAVLink to 127.0.0.1:{port}" in out and "no mocap" in out
        assert "sim: stopped" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        peer.close()


@asyncio_test
async def test_a_ground_station_instance_beside_the_onboard_link() -> None:
    """PX4 SITL's second MAVLink instance: a ground station (plain pymavlink here, as
    MAVProxy or QGroundControl would be) on its own port watches at Normal-mode rates, reads
    and sets parameters and commands a mode while MAVSDK is connected on the onboard link;
    its heartbeat is what PX4 counts as the GCS link, and replies come back on its own link."""
    gcs_port = free_udp_port()
    gcs = RawPeer(gcs_port)
    gcs.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    try:
        async with rig(gcs_remote_port=gcs_port) as r:
            loop = asyncio.get_running_loop()
            await loop.run_in_executor(None, gcs.collect, 0.3)  # what queued during the set-up
            msgs = await loop.run_in_executor(None, gcs.collect, 2.0)
            assert 1 <= len(_of(msgs, "HEARTBEAT")) <= 4
            assert 20 <= len(_of(msgs, "ATTITUDE")) <= 40  # about 15 Hz (onboard: 100)
            assert not _of(msgs, "HIGHRES_IMU")  # not in the Normal set
            assert r.ap.call(lambda: r.ap._v().gcs_lost)
            gcs.send(gcs.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 4))
            gcs.send(gcs.mav.param_request_read_encode(1, 1, b"COM_OBL_RC_ACT", -1))
            gcs.send(gcs.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.7, 9))
            msgs = await loop.run_in_executor(None, gcs.collect, 0.5)
            values = {_name(m.param_id): m.param_value for _, m in _of(msgs, "PARAM_VALUE")}
            assert values["COM_OF_LOSS_T"] == pytest.approx(0.7)
            assert "COM_OBL_RC_ACT" in values
            assert not r.ap.call(lambda: r.ap._v().gcs_lost)  # the GCS link is up
            assert await r.param.get_param_float("COM_OF_LOSS_T") == pytest.approx(0.7)
            # the onboard client takes off; the ground station commands Land
            await r.action.arm()
            await r.action.takeoff()
            await wait_until_async(lambda: r.tel.mode == FlightMode.TAKEOFF, 3.0, "takeoff")
            gcs.command(mavlink.MAV_CMD_NAV_LAND)
            msgs = await loop.run_in_executor(None, gcs.collect, 0.3)
            acks = [m for _, m in _of(msgs, "COMMAND_ACK")]
            assert [(a.command, a.result) for a in acks] == [(21, mavlink.MAV_RESULT_ACCEPTED)]
            assert acks[0].target_system == 255 and acks[0].target_component == 190
            await wait_until_async(lambda: r.tel.mode == FlightMode.LAND, 2.0, "Land")
            await wait_until_async(lambda: r.tel.armed is False, 15.0, "landed and disarmed")
    finally:
        gcs.close()


def _name(raw: Any) -> str:
    raw = raw.decode() if isinstance(raw, bytes) else str(raw)
    return raw.split("\x00", 1)[0]
