"""Row 24 of the fault matrix (issue 6, "Security"): rogue Zenoh sessions try to command
the vehicle and to feed it poses; the secured configuration (config/zenoh/vehicle.json5:
user/password authentication + access control by key expression; vehicle-tls.json5: the
same with mutual TLS) must accept none of it.

The stack runs as in the other rows, but secured: the service on the vehicle config, the
simulator's mocap publisher connecting as ``mocap`` (config/zenoh/mocap-bridge.json5) and
the test's client as ``ground`` (config/zenoh/ground.json5). Once the service is READY
(mocap received, ground commands answered, status answered), each rogue session sends
``takeoff`` and ``kill`` and publishes valid PoseStamped samples 5 m away while the
simulator's own mocap is paused, so any increase of the service's received-pose count is a
rogue pose. The figure is the number of rogue commands + poses the service accepted
(must be 0). All passwords, keys and certificates are generated into the test's tmp_path.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from companion.io.cdr import PoseStampedMsg, encode_pose_stamped, stamp_from_seconds
from companion.io.commands import send_command
from companion.io.zenoh_session import tcp_endpoint
from sim.harness import PY, ROOT, Flight, FlightStack
from tests.faults.conftest import Row
from tests.integration import zenoh_security as zs

pytestmark = [pytest.mark.timeout(240)]

NS = "itest"  # the harness's namespace; the shipped files say quad1 and are rewritten
MOCAP_KEY = "mocap/quad/pose"  # the harness's [mocap] body = "quad"
ROGUE_COMMANDS = ("takeoff 1", "kill")
ROGUE_POSES = 10  # per rogue, at 50 Hz
STATS_CACHE_S = 1.1  # companion.service.runtime: mocap_ingest is recomputed at most once a second


def bogus_pose() -> bytes:
    """A well-formed, fresh, finite pose 5 m from the vehicle (ENU, as the sim sends it)."""
    sec, nsec = stamp_from_seconds(time.time())
    msg = PoseStampedMsg(sec, nsec, "world", (5.0, 5.0, 1.0), (0.0, 0.0, 0.0, 1.0))
    return encode_pose_stamped(msg)


def snapshot(f: Flight) -> dict[str, int]:
    """The service's command count, the mocap ingest's received count (up to 1 s old) and
    every pose the estimator was handed, accepted or rejected (current)."""
    st = f.client.status()
    assert st is not None, "the ground client got no status reply"
    est = st["estimator_stats"]
    return {
        "commands": int(st["counters"]["commands"]),
        "poses_received": int((st.get("mocap_ingest") or {}).get("received", 0)),
        "poses_to_estimator": sum(int(v) for k, v in est.items() if k.startswith("mocap_")),
    }


def check_stack_works(f: Flight) -> dict[str, Any]:
    """With auth + ACL on: READY (mocap in), a ground command answered, status answered."""
    assert f.client.wait_state("ready", 45.0) == "ready", f.log_tail()
    s0 = snapshot(f)
    reply = f.client.cmd("land")  # harmless: refused on the ground, but it reached the service
    assert reply["accepted"] is False, reply
    time.sleep(STATS_CACHE_S)
    s1 = snapshot(f)
    assert s1["commands"] == s0["commands"] + 1, (s0, s1)
    assert s1["poses_received"] > s0["poses_received"], "no mocap through the secured link"
    assert s1["poses_to_estimator"] > s0["poses_to_estimator"], (s0, s1)
    assert f.client.last() is not None, "no telemetry on the ground client"
    return {"ground_command_reply": reply, "poses_before": s1["poses_received"]}


def attack(f: Flight, rogues: list[tuple[str, zenoh.Config, bool, bool]]) -> list[dict]:
    """The rogue sessions (name, config, sends commands, publishes poses): all open at
    once; each sends its commands, then each publishes its poses in turn inside one gap of
    the simulator's mocap. Returns one record per rogue."""
    sessions: list[zenoh.Session] = []
    out: list[dict[str, Any]] = []
    try:
        for name, conf, _, _ in rogues:
            sessions.append(zenoh.open(conf))
            out.append({"rogue": name, "commands_sent": 0, "poses_sent": 0})
        # zenoh.open returns once its connect attempt is done: a refused handshake leaves the
        # session without peers (it keeps retrying in the background), a valid login connects
        time.sleep(0.3)
        for rec, s in zip(out, sessions, strict=True):
            rec["connected"] = bool(list(s.info.peers_zid()))
        for rec, s, (_, _, commands, _) in zip(out, sessions, rogues, strict=True):
            if not commands:
                continue
            c0 = snapshot(f)["commands"]
            replies = [send_command(s, NS, line, 0.5) for line in ROGUE_COMMANDS]
            rec["commands_sent"] = len(ROGUE_COMMANDS)
            rec["command_replies"] = sum(r is not None for r in replies)
            time.sleep(0.1)
            rec["commands_accepted"] = snapshot(f)["commands"] - c0
        # room for two readings of the ingest's count (status caches it for 1 s) around
        # every rogue's burst of poses
        gap_s = 2 * STATS_CACHE_S + 0.6 + 0.5 * sum(po for _, _, _, po in rogues)
        t_gap = time.monotonic()
        f.sim.call("mocap_gap", duration_s=gap_s)
        time.sleep(0.1)  # the simulator's in-flight samples arrive
        pub0 = f.sim.status()["mocap"]["published"]
        time.sleep(STATS_CACHE_S)  # the ingest's count is now one from inside the gap
        a = snapshot(f)
        for rec, s, (_, _, _, poses) in zip(out, sessions, rogues, strict=True):
            if not poses:
                continue
            e0 = snapshot(f)["poses_to_estimator"]
            for _ in range(ROGUE_POSES):
                s.put(MOCAP_KEY, bogus_pose())
                rec["poses_sent"] += 1
                time.sleep(0.02)
            time.sleep(0.1)
            rec["poses_to_estimator"] = snapshot(f)["poses_to_estimator"] - e0
        time.sleep(STATS_CACHE_S)  # ... and now one from after the last rogue pose
        b = snapshot(f)
        pub1 = f.sim.status()["mocap"]["published"]
        # the window is valid only if the simulator published nothing inside it
        assert pub1 == pub0, f"the simulator published during the gap ({pub0} -> {pub1})"
        assert time.monotonic() - t_gap < gap_s, "the pose window outlasted the gap"
        out.append(
            {
                "rogue": "all (ingest, whole window)",
                "commands_sent": 0,
                "poses_sent": 0,
                "poses_received": b["poses_received"] - a["poses_received"],
                "poses_to_estimator": b["poses_to_estimator"] - a["poses_to_estimator"],
            }
        )
        time.sleep(max(0.0, t_gap + gap_s + 0.2 - time.monotonic()))  # mocap back
    finally:
        for s in sessions:
            s.close()  # type: ignore[no-untyped-call]
    return out


def accepted_total(results: list[dict]) -> int:
    """Rogue commands that reached the service + rogue poses the service took in (the
    ingest's count over the whole window, or the estimator's, whichever is larger)."""
    cmds = sum(r.get("commands_accepted", 0) for r in results)
    per_rogue = sum(r.get("poses_to_estimator", 0) for r in results[:-1])
    window = results[-1]
    return cmds + max(per_rogue, window["poses_received"], window["poses_to_estimator"])


def assert_unharmed(f: Flight, results: list[dict], row: Row) -> None:
    accepted = accepted_total(results)
    attempts = sum(r["commands_sent"] + r["poses_sent"] for r in results)
    st = f.sim.status()
    events = [e for e in f.events() if any(c in e for c in ROGUE_COMMANDS)]
    row.figure(accepted, attempts=attempts, rogues=results, armed=st["armed"], events=events)
    assert accepted == 0, results
    assert not st["armed"], "a rogue command armed the vehicle"
    assert events == [], events
    # the legitimate links still work after the attack
    assert f.client.wait_state("ready", 10.0) == "ready", f.log_tail()
    assert f.client.cmd("land")["accepted"] is False


def cli_attempts(f: Flight, tmp_path: Path, ground: Path, monitor_password: str) -> dict:
    """``companion status`` with the ground file answers; ``companion cmd kill`` with a
    monitor's file (the shipped template, user monitor) gets no reply (exit code 2)."""
    monitor = zs.client_config(tmp_path, "ground.json5", "monitor", monitor_password)
    ep = tcp_endpoint(f.ports.zenoh_service)

    def run(conf: Path, *args: str) -> int:
        return subprocess.run(
            [PY, "-m", "companion.cli", *args[:1], "--zenoh-config", str(conf), "--connect", ep,
             "--ns", NS, "--timeout", "1", *args[1:]],
            capture_output=True, timeout=60, cwd=ROOT,
        ).returncode  # fmt: skip

    assert run(ground, "status") == 0, "companion status --zenoh-config (ground) got no reply"
    c0 = snapshot(f)["commands"]
    rc = run(monitor, "cmd", "kill")
    time.sleep(0.1)
    return {
        "rogue": "monitor via companion cmd",
        "connected": None,
        "commands_sent": 1,
        "poses_sent": 0,
        "cli_exit_code": rc,
        "commands_accepted": snapshot(f)["commands"] - c0,
    }


@pytest.mark.fault_row(24, "rogue Zenoh session publishes mocap or sends commands", unit="accepted")
def test_rogue_sessions_usrpwd(stack: FlightStack, row: Row, tmp_path: Path) -> None:
    creds = zs.write_users(tmp_path)
    pw = creds.passwords
    vehicle = zs.vehicle_config(tmp_path, creds, NS)
    mocap = zs.client_config(tmp_path, "mocap-bridge.json5", "mocap", pw["mocap"])
    ground = zs.client_config(tmp_path, "ground.json5", "ground", pw["ground"])
    f = stack.make(zenoh_config=vehicle, sim_zenoh_config=mocap, client_zenoh_config=ground)
    ok = check_stack_works(f)
    ep = tcp_endpoint(f.ports.zenoh_service)
    rogues = [
        ("no credentials", zs.peer(ep), True, True),
        ("wrong password", zs.peer(ep, user="ground", password="not-the-password"), True, True),
        ("mocap sends commands", zs.peer(ep, user="mocap", password=pw["mocap"]), True, False),
        ("ground publishes poses", zs.peer(ep, user="ground", password=pw["ground"]), False, True),
        ("monitor", zs.peer(ep, user="monitor", password=pw["monitor"]), True, True),
    ]
    cli = cli_attempts(f, tmp_path, ground, pw["monitor"])
    results = attack(f, rogues)
    results.insert(0, cli)
    row.details.update(stack=ok)
    # the measured behaviour: bad logins are refused at the handshake, valid ones connect
    # and their forbidden messages are dropped by the vehicle's ACL
    assert [r["connected"] for r in results[1:-1]] == [False, False, True, True, True], results
    assert_unharmed(f, results, row)
    assert cli["cli_exit_code"] == 2, cli  # companion cmd: no reply


@pytest.mark.skipif(not zs.have_openssl(), reason="needs the openssl command line")
@pytest.mark.fault_row(24, "rogue Zenoh session publishes mocap or sends commands", unit="accepted")
def test_rogue_sessions_mtls(stack: FlightStack, row: Row, tmp_path: Path) -> None:
    pki = zs.make_pki(tmp_path / "pki", ("vehicle", "ground", "mocap", "monitor", "rogue"))
    foreign = zs.make_pki(tmp_path / "foreign", ("ground",), ca_name="foreign-ca")
    vehicle = zs.vehicle_tls_config(tmp_path, pki, NS)
    mocap = zs.client_tls_config(tmp_path, pki, "mocap")
    ground = zs.client_tls_config(tmp_path, pki, "ground")
    f = stack.make(
        zenoh_config=vehicle,
        zenoh_scheme="tls",
        sim_zenoh_config=mocap,
        client_zenoh_config=ground,
    )
    ok = check_stack_works(f)
    ep = tcp_endpoint(f.ports.zenoh_service).replace("tcp/", "tls/")
    rogues = [
        ("plain tcp", zs.peer(tcp_endpoint(f.ports.zenoh_service)), True, True),
        ("no client certificate", zs.peer(ep, tls=pki.client_tls(None)), True, True),
        (
            "CN=ground from another CA",
            zs.peer(ep, tls=foreign.client_tls("ground", pki.ca)),
            True,
            True,
        ),
        ("CN=rogue from the CA", zs.peer(ep, tls=pki.client_tls("rogue")), True, True),
        ("CN=mocap sends commands", zs.peer(ep, tls=pki.client_tls("mocap")), True, False),
        ("CN=ground publishes poses", zs.peer(ep, tls=pki.client_tls("ground")), False, True),
        ("CN=monitor", zs.peer(ep, tls=pki.client_tls("monitor")), True, True),
    ]
    results = attack(f, rogues)
    row.details.update(stack=ok)
    connected = [r["connected"] for r in results[:-1]]
    assert connected == [False, False, False, True, True, True, True], results
    assert_unharmed(f, results, row)
