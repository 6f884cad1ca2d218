"""The shipped secured Zenoh files (config/zenoh/): they parse, the two vehicle variants
grant the same rights, and the user/password variant's access-control matrix holds on
loopback (who may command, query status, read telemetry, publish poses). The flown
version, with the real service and rogue sessions, is row 24 (tests/faults/test_security.py).
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from companion.io.zenoh_session import free_tcp_port, tcp_endpoint
from tests.integration import zenoh_security as zs

# the peer-mode files; the fleet's router and client files: tests/integration/test_fleet.py
FILES = sorted(
    p for p in zs.ZENOH_DIR.glob("*.json5") if not p.name.startswith(("router", "fleet-"))
)


@pytest.mark.unit
@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_shipped_files_parse(path: Path) -> None:
    conf = zenoh.Config.from_file(str(path))
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


@pytest.mark.unit
def test_vehicle_variants_grant_the_same_rights() -> None:
    usr = zenoh.Config.from_file(str(zs.ZENOH_DIR / "vehicle.json5"))
    tls = zenoh.Config.from_file(str(zs.ZENOH_DIR / "vehicle-tls.json5"))
    a, b = (json.loads(c.get_json("access_control")) for c in (usr, tls))
    assert a["enabled"] and a["default_permission"] == "deny"
    assert a["rules"] == b["rules"] and a["policies"] == b["policies"]
    assert {s["id"]: s["usernames"] for s in a["subjects"]} == {
        s["id"]: s["cert_common_names"] for s in b["subjects"]
    }
    assert json.loads(tls.get_json("transport/link/tls/enable_mtls")) is True


@pytest.mark.unit
def test_example_credentials_are_placeholders_for_every_subject() -> None:
    lines = (zs.ZENOH_DIR / "users.txt.example").read_text().split()
    users = dict(line.split(":", 1) for line in lines)
    assert set(users) == set(zs.ROLES)
    assert all(p.startswith("CHANGE-ME") for p in users.values())
    text = (zs.ZENOH_DIR / "vehicle.json5").read_text()
    assert set(re.findall(r'usernames: \["(\w+)"\]', text)) == set(zs.ROLES)


class Vehicle:
    """The shipped vehicle.json5 (namespace quad1) on loopback with the service's keys."""

    def __init__(self, conf: zenoh.Config) -> None:
        self.session = zenoh.open(conf)
        self.commands: list[bytes] = []
        self.poses = 0
        s = self.session
        self._q = [
            s.declare_queryable("quad1/cmd", self._cmd),
            s.declare_queryable("quad1/status", lambda q: q.reply(q.key_expr, b"{}")),
        ]
        self._sub = s.declare_subscriber("mocap/quad/pose", self._pose)
        self._pub = s.declare_publisher("quad1/telemetry")
        self._token = s.liveliness().declare_token("quad1/alive")
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._telemetry, daemon=True)
        self._th.start()

    def _cmd(self, q: zenoh.Query) -> None:
        self.commands.append(q.payload.to_bytes() if q.payload else b"")
        q.reply(q.key_expr, b'{"accepted": false}')

    def _pose(self, _s: zenoh.Sample) -> None:
        self.poses += 1

    def _telemetry(self) -> None:
        while not self._stop.wait(0.02):
            self._pub.put(b"{}")

    def close(self) -> None:
        self._stop.set()
        self._th.join(1.0)
        self.session.close()  # type: ignore[no-untyped-call]


@pytest.fixture
def vehicle(tmp_path: Path) -> Iterator[tuple[Vehicle, str, zs.Credentials]]:
    creds = zs.write_users(tmp_path)
    conf = zenoh.Config.from_file(str(zs.vehicle_config(tmp_path, creds, zs.SHIPPED_NAMESPACE)))
    ep = tcp_endpoint(free_tcp_port())
    conf.insert_json5("listen/endpoints", json.dumps([ep]))
    v = Vehicle(conf)
    try:
        yield v, ep, creds
    finally:
        v.close()


def rights(v: Vehicle, session: zenoh.Session, telemetry_key: str) -> dict[str, bool]:
    got: list[int] = []
    sub = session.declare_subscriber(telemetry_key, lambda _s: got.append(1))
    c0, p0 = len(v.commands), v.poses
    cmd = [r for r in session.get("quad1/cmd", payload=b"kill", timeout=0.5) if r.ok]
    status = [r for r in session.get("quad1/status", timeout=0.5) if r.ok]
    for _ in range(5):
        session.put("mocap/quad/pose", b"pose")
        time.sleep(0.01)
    time.sleep(0.3)
    sub.undeclare()  # type: ignore[no-untyped-call]
    return {
        "command": bool(cmd) or len(v.commands) > c0,
        "status": bool(status),
        "telemetry": bool(got),
        "poses": v.poses > p0,
    }


@pytest.mark.integration
@pytest.mark.parametrize(
    ("user", "telemetry_key", "expected"),
    [
        ("ground", "quad1/telemetry", dict(command=True, status=True, telemetry=True, poses=False)),
        (
            "mocap",
            "quad1/telemetry",
            dict(command=False, status=False, telemetry=False, poses=True),
        ),
        (
            "monitor",
            "quad1/telemetry",
            dict(command=False, status=True, telemetry=True, poses=False),
        ),
        # a subscription wider than the rule's key is not matched by it: denied
        ("monitor", "*/telemetry", dict(command=False, status=True, telemetry=False, poses=False)),
        (
            "rogue",
            "quad1/telemetry",
            dict(command=False, status=False, telemetry=False, poses=False),
        ),
        (None, "quad1/telemetry", dict(command=False, status=False, telemetry=False, poses=False)),
    ],
)
def test_access_matrix(
    vehicle: tuple[Vehicle, str, zs.Credentials],
    user: str | None,
    telemetry_key: str,
    expected: dict[str, bool],
) -> None:
    v, ep, creds = vehicle
    password = creds.passwords.get(user or "", "a-guess")
    with zenoh.open(zs.peer(ep, user=user, password=password if user else None)) as s:
        connected = bool(list(s.info.peers_zid()))
        assert connected == (user in zs.ROLES)  # unknown users are refused at the handshake
        assert rights(v, s, telemetry_key) == expected
