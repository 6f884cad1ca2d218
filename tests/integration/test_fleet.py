"""A fleet through one Zenoh router (issue 13, item 1).

* The shipped fleet files parse (router.json5, router-secured.json5, fleet-*.json5) and the
  service's ``[zenoh] mode = "client"`` is checked where it enters.
* The secured router's access matrix holds for real: ``companion router`` with the shipped
  router-secured.json5, stand-in vehicles (the service's keys) and every identity as a Zenoh
  client: who may command, query, watch, publish poses, read poses, impersonate; refused
  logins fail at the handshake. Two variants remove one half of a rule pair and show why
  router-secured.json5 needs it (its comments say what was found).
* ``companion cmd --ns a,b`` reports each vehicle's reply (exit codes), ``companion monitor``
  shows every vehicle through the router.
* Two vehicles fly at once through the secured router (two simulators, two services, one
  ground session, all clients with their own credentials): both take off, quad1 flies the
  eight while quad2 hovers and hears nothing, a command to quad2 never reaches quad1, a
  rogue ground identity is refused, both land with one command. The CPU the fleet takes is
  measured (printed and recorded as the test's ``fleet_cpu_percent`` property).
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from companion.io.zenoh_session import config_mode, session_config
from companion.section import ConfigError
from companion.service.config import load_service_config
from companion.service.director.flying import PATH_LEAD_S
from sim.harness import PY, ROOT, Flight, wait_for, write_service_config
from tests.faults.fault_tools import Recorder
from tests.integration import fleet_rig as fr
from tests.integration import zenoh_security as zs

FLEET_FILES = [
    "router.json5",
    "router-secured.json5",
    *(f"fleet-{r}.json5" for r in ("vehicle", "ground", "mocap")),
]


# --- the shipped files and the settings ------------------------------------------------------


@pytest.mark.unit
@pytest.mark.parametrize("name", FLEET_FILES)
def test_shipped_fleet_files_parse(name: str) -> None:
    conf = zenoh.Config.from_file(str(fr.ZENOH_DIR / name))
    assert config_mode(conf) == ("router" if name.startswith("router") else "client")
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    if name.startswith("fleet-"):
        assert json.loads(conf.get_json("listen/endpoints")) == []
        assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]


@pytest.mark.unit
def test_secured_router_names_every_user_of_the_example_file() -> None:
    conf = zenoh.Config.from_file(str(fr.ZENOH_DIR / "router-secured.json5"))
    acl = json.loads(conf.get_json("access_control"))
    assert acl["enabled"] and acl["default_permission"] == "deny"
    users = {u for s in acl["subjects"] for u in s["usernames"]}
    example = (fr.ZENOH_DIR / "fleet-users.txt.example").read_text().split()
    assert users == {line.split(":", 1)[0] for line in example} == {*fr.SHIPPED_VEHICLES, *fr.ROLES}
    rules = {r["id"] for r in acl["rules"]}
    for ns in fr.SHIPPED_VEHICLES:  # every vehicle has the same five rules, on its own keys
        (policy,) = [p for p in acl["policies"] if p["subjects"] == [ns]]
        assert sorted(policy["rules"]) == sorted(
            f"{ns}-{k}" for k in ("publishes", "mocap-in", "served", "mocap-out", "watched")
        )
        assert set(policy["rules"]) <= rules
    # quad2's rules are quad1's with the namespace replaced: what "Adding a vehicle" says
    by_id = {r["id"]: r for r in acl["rules"]}
    for k in ("publishes", "mocap-in", "served", "mocap-out", "watched"):
        quad1 = json.loads(json.dumps(by_id[f"quad1-{k}"]).replace("quad1", "quad2"))
        assert quad1 == by_id[f"quad2-{k}"]


@pytest.mark.unit
@pytest.mark.parametrize(
    ("zenoh_table", "message"),
    [
        (
            {"mode": "client", "listen": ["tcp/127.0.0.1:7447"], "connect": ["tcp/127.0.0.1:7450"]},
            "zenoh.listen: ['tcp/127.0.0.1:7447']: a Zenoh client does not listen",
        ),
        ({"mode": "client", "listen": [], "connect": []}, "needs the router's endpoint"),
        ({"mode": "router"}, "zenoh.mode"),
    ],
)
def test_client_mode_is_checked_at_load(
    tmp_path: Path, zenoh_table: dict[str, Any], message: str
) -> None:
    with pytest.raises(ConfigError, match="zenoh") as exc:
        write_service_config(tmp_path / "c.toml", {"zenoh": zenoh_table})
    assert message in str(exc.value)


@pytest.mark.unit
def test_client_mode_loads_and_builds_a_client_session_config(tmp_path: Path) -> None:
    path = write_service_config(
        tmp_path / "c.toml",
        {"zenoh": {"mode": "client", "listen": [], "connect": ["tcp/10.0.0.2:7447"]}},
    )
    z = load_service_config(path).zenoh
    assert (z.mode, z.listen, z.connect, z.connect_timeout_s) == (
        "client",
        (),
        ("tcp/10.0.0.2:7447",),
        10.0,
    )
    conf = session_config(z.mode, listen=z.listen, connect=z.connect, connect_timeout_s=2.5)
    assert config_mode(conf) == "client"
    assert json.loads(conf.get_json("connect/timeout_ms")) == 2500
    # a file naming another mode is refused rather than silently overridden
    with pytest.raises(ValueError, match="says mode 'peer' but 'client'"):
        session_config(
            "client", connect=["tcp/10.0.0.2:7447"], config_file=fr.ZENOH_DIR / "vehicle.json5"
        )
    # and the default stays what it was: peer, the file's endpoints untouched
    assert load_service_config().zenoh.mode == "peer"


# --- the secured router's access matrix, for real -------------------------------------------


class StandIn:
    """A vehicle's Zenoh side, as the service has it (its keys), logged in as ``ns``:
    queryables ``<ns>/cmd`` (accepting, or refusing with ``accept=False``) and
    ``<ns>/status``, telemetry at 50 Hz, the ``<ns>/alive`` token, the mocap subscription."""

    def __init__(self, router: str, files: fr.FleetFiles, ns: str, accept: bool = True) -> None:
        self.ns = ns
        self.session = fr.client_session(router, ns, files.passwords[ns])
        self.commands: list[str] = []
        self.poses: list[bytes] = []
        s = self.session
        reply = json.dumps({"accepted": accept, "reason": "" if accept else "refused by test"})
        self._decl = [
            s.declare_queryable(f"{ns}/cmd", lambda q: self._cmd(q, reply)),
            s.declare_queryable(
                f"{ns}/status", lambda q: q.reply(q.key_expr, json.dumps({"state": "x", "of": ns}))
            ),
            s.declare_subscriber(
                f"mocap/{ns}/pose", lambda x: self.poses.append(x.payload.to_bytes())
            ),
            s.liveliness().declare_token(f"{ns}/alive"),
        ]
        self._pub = s.declare_publisher(f"{ns}/telemetry")
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._telemetry, daemon=True)
        self._th.start()

    def _cmd(self, q: zenoh.Query, reply: str) -> None:
        self.commands.append(q.payload.to_bytes().decode() if q.payload else "")
        q.reply(q.key_expr, reply)

    def _telemetry(self) -> None:
        while not self._stop.wait(0.02):
            self._pub.put(json.dumps({"ns": self.ns, "state": "flying"}))

    def close(self) -> None:
        self._stop.set()
        self._th.join(1.0)
        self.session.close()  # type: ignore[no-untyped-call]


class MocapSource:
    """The mocap bridge (user mocap) publishing every vehicle's pose at 100 Hz."""

    def __init__(self, router: str, files: fr.FleetFiles, namespaces: tuple[str, ...]) -> None:
        self.session = fr.client_session(router, "mocap", files.passwords["mocap"])
        self._stop = threading.Event()
        self._ns = namespaces
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        while not self._stop.wait(0.01):
            for ns in self._ns:
                self.session.put(f"mocap/{ns}/pose", b"pose")

    def close(self) -> None:
        self._stop.set()
        self._th.join(1.0)
        self.session.close()  # type: ignore[no-untyped-call]


class Bench:
    """A router process with stand-in vehicles quad1 (accepts commands) and quad2 (refuses
    them), the mocap source and a ground observer session."""

    def __init__(self, router: str, files: fr.FleetFiles) -> None:
        self.router, self.files = router, files
        self.vehicles = {
            "quad1": StandIn(router, files, "quad1"),
            "quad2": StandIn(router, files, "quad2", accept=False),
        }
        self.mocap = MocapSource(router, files, fr.SHIPPED_VEHICLES)
        self.observer = fr.client_session(router, "ground", files.passwords["ground"])
        time.sleep(0.3)  # declarations propagate

    def close(self) -> None:
        self.observer.close()  # type: ignore[no-untyped-call]
        self.mocap.close()
        for v in self.vehicles.values():
            v.close()


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Bench]:
    """One router and its stand-ins for the module's tests (each measures by deltas)."""
    d = tmp_path_factory.mktemp("bench")
    files = fr.fleet_files(d / "secrets")
    with fr.router_process(files.router, d / "router.log") as (router, _):
        b = Bench(router, files)
        try:
            yield b
        finally:
            b.close()


class Probe:
    """What one session can do to each vehicle, measured through the router: its
    subscriptions (named and ``*/telemetry``, each vehicle's poses) and an impostor
    queryable on each vehicle's ``<ns>/cmd``."""

    def __init__(self, b: Bench, s: zenoh.Session) -> None:
        self.b, self.s = b, s
        self.marker = f"probe-{id(s)}".encode()
        self.telemetry: set[str] = set()
        self.wildcard: set[str] = set()
        self.read_mocap: set[str] = set()
        self.impostor_hits: set[str] = set()
        self.impostor_telemetry: set[str] = set()
        self._decl: list[Any] = []

    def _declare(self) -> None:
        s, b = self.s, self.b
        for ns in fr.SHIPPED_VEHICLES:
            self._decl += [
                s.declare_subscriber(f"{ns}/telemetry", self._named),
                s.declare_subscriber(f"mocap/{ns}/pose", self._pose),
                s.declare_queryable(f"{ns}/cmd", self._impostor),
                b.observer.declare_subscriber(f"{ns}/telemetry", self._observed),
            ]

    @staticmethod
    def _ns(sample: Any) -> str:
        key = str(sample.key_expr)
        return key.split("/")[1] if key.startswith("mocap/") else key.split("/")[0]

    # a session also hears its own puts and answers its own queries: those are filtered
    # out by the marker (puts) and the payload (queries)
    def _wild(self, x: zenoh.Sample) -> None:
        if x.payload.to_bytes() != self.marker:
            self.wildcard.add(self._ns(x))

    def _named(self, x: zenoh.Sample) -> None:
        if x.payload.to_bytes() != self.marker:
            self.telemetry.add(self._ns(x))

    def _pose(self, x: zenoh.Sample) -> None:
        if x.payload.to_bytes() != self.marker:  # not its own
            self.read_mocap.add(self._ns(x))

    def _impostor(self, q: zenoh.Query) -> None:
        if q.payload is not None and q.payload.to_bytes() == b"status?":  # the observer's
            self.impostor_hits.add(str(q.key_expr).split("/")[0])
        q.reply(q.key_expr, "{}")

    def _observed(self, x: zenoh.Sample) -> None:
        if x.payload.to_bytes() == self.marker:
            self.impostor_telemetry.add(self._ns(x))

    def rights(self) -> dict[str, set[str]]:
        b, s = self.b, self.s
        out: dict[str, set[str]] = {"command": set(), "status": set(), "publish_mocap": set()}
        # first a wildcard subscription alone: a vehicle (a Zenoh client) publishes only
        # while it knows of a matching subscriber, and any named one would do
        wild = s.declare_subscriber("*/telemetry", self._wild)
        time.sleep(0.5)
        wild.undeclare()  # type: ignore[no-untyped-call]
        self._declare()
        time.sleep(0.3)  # the declarations propagate
        for ns in fr.SHIPPED_VEHICLES:
            v = b.vehicles[ns]
            n = len(v.commands)
            replies = [r.ok for r in s.get(f"{ns}/cmd", payload="hover", timeout=0.6) if r.ok]
            if len(v.commands) > n and any(r.payload.to_bytes() != b"{}" for r in replies):
                out["command"].add(ns)  # the vehicle heard it and its reply came back
            if [r for r in s.get(f"{ns}/status", timeout=0.6) if r.ok]:
                out["status"].add(ns)
            for _ in range(5):
                s.put(f"mocap/{ns}/pose", self.marker)
                s.put(f"{ns}/telemetry", self.marker)
            list(b.observer.get(f"{ns}/cmd", payload="status?", timeout=0.6))  # reaches s?
        alive = s.liveliness().get("**/alive", timeout=0.6)
        out["alive"] = {str(r.ok.key_expr).split("/")[0] for r in alive if r.ok}
        time.sleep(0.3)
        for d in self._decl:
            d.undeclare()  # type: ignore[no-untyped-call]
        for ns, v in b.vehicles.items():
            if self.marker in v.poses:
                out["publish_mocap"].add(ns)
        out["telemetry"] = self.telemetry
        out["telemetry_wildcard"] = self.wildcard
        out["read_mocap"] = self.read_mocap
        out["impersonate"] = self.impostor_hits | self.impostor_telemetry
        return out


def rights(b: Bench, s: zenoh.Session) -> dict[str, set[str]]:
    """What session ``s`` could do to each vehicle (:class:`Probe`)."""
    return Probe(b, s).rights()


BOTH = {"quad1", "quad2"}
NONE: set[str] = set()
WATCH = dict(status=BOTH, telemetry=BOTH, telemetry_wildcard=BOTH, alive=BOTH)
NOTHING = dict(
    command=NONE,
    status=NONE,
    telemetry=NONE,
    telemetry_wildcard=NONE,
    alive=NONE,
    publish_mocap=NONE,
    read_mocap=NONE,
    impersonate=NONE,
)


@pytest.mark.integration
@pytest.mark.parametrize(
    ("user", "expected"),
    [
        ("ground", {**NOTHING, **WATCH, "command": BOTH}),
        ("monitor", {**NOTHING, **WATCH}),
        # a vehicle may serve and publish its own keys and read its own poses only: it
        # cannot command, watch, feed or impersonate another vehicle
        ("quad1", {**NOTHING, "read_mocap": {"quad1"}, "impersonate": {"quad1"}}),
        ("mocap", {**NOTHING, "publish_mocap": BOTH}),
    ],
)
def test_secured_router_access_matrix(bench: Bench, user: str, expected: dict[str, set]) -> None:
    n0 = {ns: len(v.poses) for ns, v in bench.vehicles.items()}
    with contextlib.closing(
        fr.client_session(bench.router, user, bench.files.passwords[user])
    ) as s:
        got = rights(bench, s)
    assert got == expected
    # the stand-ins' legitimate traffic flowed meanwhile (the matrix is not all-deny)
    assert all(v.poses[n0[ns] :].count(b"pose") > 10 for ns, v in bench.vehicles.items()), (
        "the mocap source's poses did not reach the vehicles"
    )


@pytest.mark.integration
@pytest.mark.parametrize(
    ("user", "password"),
    [("ground", "not-the-password"), ("intruder", "whatever"), (None, None)],
    ids=["wrong password", "unknown user", "no credentials"],
)
def test_secured_router_refuses_bad_logins_at_the_handshake(
    bench: Bench, user: str | None, password: str | None
) -> None:
    c0 = {ns: len(v.commands) for ns, v in bench.vehicles.items()}
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        fr.client_session(bench.router, user, password)
    assert {ns: len(v.commands) for ns, v in bench.vehicles.items()} == c0


def _variant(tmp_path: Path, files: fr.FleetFiles, edit: Any) -> Path:
    """router-secured.json5 (with the test's users file) with its ACL edited by ``edit``."""
    conf = zenoh.Config.from_file(str(files.router))
    acl = json.loads(conf.get_json("access_control"))
    edit(acl)
    doc = {
        "mode": "router",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": str(files.users_file)}}},
        "access_control": acl,
    }
    path = tmp_path / "variant.json5"
    path.write_text(json.dumps(doc))
    return path


def _drop_rule(policy: str, rule: str) -> Any:
    def edit(acl: dict[str, Any]) -> None:
        for p in acl["policies"]:
            if p["id"] == policy:
                p["rules"].remove(rule)

    return edit


def _narrow_watched(acl: dict[str, Any]) -> None:
    for r in acl["rules"]:
        if r["id"].endswith("-watched"):
            r["key_exprs"] = [k for k in r["key_exprs"] if k != "**/telemetry"]


@pytest.mark.integration
@pytest.mark.parametrize(
    ("edit", "telemetry", "wildcard"),
    [
        # the vehicle's ingress allows its puts, but without the monitor's egress rule the
        # router does not forward them to the monitor: both halves are needed
        (_drop_rule("monitor", "watched"), NONE, NONE),
        # without subscriber declarations of **/telemetry reaching the vehicles, a wildcard
        # subscription receives nothing (a client publishes only to known subscribers);
        # a named one still does
        (_narrow_watched, BOTH, NONE),
    ],
    ids=["no ground egress", "vehicles not told of wildcard subscribers"],
)
def test_why_the_secured_router_has_both_halves(
    tmp_path: Path, edit: Any, telemetry: set[str], wildcard: set[str]
) -> None:
    files = fr.fleet_files(tmp_path / "secrets")
    with fr.router_process(_variant(tmp_path, files, edit), tmp_path / "router.log") as (ep, _):
        b = Bench(ep, files)
        try:
            with contextlib.closing(
                fr.client_session(ep, "monitor", files.passwords["monitor"])
            ) as s:
                got = rights(b, s)
        finally:
            b.close()
    assert (got["telemetry"], got["telemetry_wildcard"]) == (telemetry, wildcard)
    assert got["status"] == BOTH  # the rest of the policy still works


@pytest.mark.integration
@pytest.mark.skipif(not zs.have_openssl(), reason="needs the openssl command line")
def test_tls_through_the_router_proves_the_router_and_keeps_the_acl(tmp_path: Path) -> None:
    """The secured router on a TLS locator (README "A fleet through a router": the shipped
    file plus the router's certificate): clients that trust the fleet's CA reach each
    other through it; one that does not trust it, a wrong password, or plain TCP to the
    TLS port get no session; per-vehicle access control is unchanged."""
    files = fr.fleet_files(tmp_path / "secrets")
    pki = zs.make_pki(tmp_path / "pki", ("router",))
    rogue_ca = zs.make_pki(tmp_path / "rogue", (), ca_name="rogue-ca").ca
    trust = {"root_ca_certificate": str(pki.ca)}
    conf = fr.with_router_tls(files, pki.cert("router"), pki.key("router"))
    with fr.router_process(conf, tmp_path / "router.log", scheme="tls") as (ep, _):
        assert ep.startswith("tls/127.0.0.1:")
        sessions = [
            fr.client_session(ep, u, files.passwords[u], trust)
            for u in ("quad1", "ground", "quad2")
        ]
        quad1, ground, quad2 = sessions
        try:
            got: dict[str, list[bytes]] = {"ground": [], "quad2": []}
            subs = [
                s.declare_subscriber(
                    "quad1/telemetry", lambda x, who=who: got[who].append(x.payload.to_bytes())
                )
                for who, s in (("ground", ground), ("quad2", quad2))
            ]
            pub = quad1.declare_publisher("quad1/telemetry")
            t_end = time.monotonic() + 5.0
            while len(got["ground"]) < 20 and time.monotonic() < t_end:
                pub.put(b'{"state": "flying"}')
                time.sleep(0.02)
            assert len(got["ground"]) >= 20, got  # through the router, over TLS
            assert got["quad2"] == []  # another vehicle's telemetry: denied, as over TCP
            for who, password, tls, where in (
                ("ground", files.passwords["ground"], {"root_ca_certificate": str(rogue_ca)}, ep),
                ("ground", "wrong-password", trust, ep),
                ("ground", files.passwords["ground"], None, "tcp/" + ep.split("/", 1)[1]),
            ):
                with pytest.raises(zenoh.ZError):
                    fr.client_session(where, who, password, tls).close()  # type: ignore[no-untyped-call]
            del subs
        finally:
            for s in sessions:
                s.close()  # type: ignore[no-untyped-call]


# --- the ground commands through the router ------------------------------------------------


@pytest.mark.integration
def test_cmd_to_several_vehicles_reports_each_reply(bench: Bench) -> None:
    ground = ["--zenoh-config", str(bench.files.client("ground")), "--connect", bench.router]
    q1, q2 = bench.vehicles["quad1"], bench.vehicles["quad2"]

    def cmd(ns: str, *words: str) -> tuple[int, list[dict[str, Any]], str]:
        r = fr.run_cli("cmd", *ground, "--ns", ns, "--timeout", "2", *words)
        return r.returncode, [json.loads(x) for x in r.stdout.splitlines()], r.stderr

    rc, out, _ = cmd("quad1", "hover")  # one vehicle: its reply as before
    assert (rc, out) == (0, [{"accepted": True, "reason": ""}])
    n1, n2 = len(q1.commands), len(q2.commands)
    rc, out, _ = cmd("quad1,quad2", "hover")  # quad2 refuses: exit 1, both reported
    assert rc == 1
    assert out == [
        {"ns": "quad1", "accepted": True, "reason": ""},
        {"ns": "quad2", "accepted": False, "reason": "refused by test"},
    ]
    assert (len(q1.commands), len(q2.commands)) == (n1 + 1, n2 + 1)
    rc, out, err = cmd("quad1,quad3", "hover")  # nobody serves quad3: exit 2
    assert rc == 2 and [o["ns"] for o in out] == ["quad1", "quad3"]
    assert out[1]["accepted"] is None and "no reply from quad3/cmd" in err
    rc, out, err = cmd("quad*", "kill")  # a wildcard would reach every vehicle: refused
    assert (rc, out) == (64, []) and "no wildcards" in err
    assert "kill" not in q1.commands + q2.commands
    # status of several: one line per vehicle, asked at once; a silent one is exit 2
    st = ["status", *ground, "--timeout", "2", "--compact", "--ns"]
    r = fr.run_cli(*st, "quad1")
    assert r.returncode == 0 and json.loads(r.stdout) == {"state": "x", "of": "quad1"}
    r = fr.run_cli(*st, "quad1,quad2")
    assert r.returncode == 0, r.stderr
    assert [json.loads(x) for x in r.stdout.splitlines()] == [
        {"ns": n, "status": {"state": "x", "of": n}} for n in ("quad1", "quad2")
    ]
    r = fr.run_cli(*st, "quad2,quad3")
    assert r.returncode == 2 and "no reply from quad3/status" in r.stderr
    assert [json.loads(x)["status"] for x in r.stdout.splitlines()] == [
        {"state": "x", "of": "quad2"},
        None,
    ]
    r = fr.run_cli(*st, "quad*")
    assert r.returncode == 64 and "no wildcards" in r.stderr
    # a monitor's commands are dropped by the router: no reply (exit 2), nothing reached
    monitor = bench.files.client("monitor")
    r = fr.run_cli(
        "cmd",
        "--zenoh-config",
        str(monitor),
        "--connect",
        bench.router,
        "--ns",
        "quad1",
        "--timeout",
        "1",
        "kill",
    )
    assert r.returncode == 2 and "kill" not in q1.commands


@pytest.mark.integration
def test_monitor_shows_every_vehicle_through_the_router(bench: Bench) -> None:
    base = ["--zenoh-config", str(bench.files.client("monitor")), "--connect", bench.router]
    for ns_args, shown in (
        ([], BOTH),
        (["--ns", "quad1,quad2"], BOTH),
        (["--ns", "quad2"], {"quad2"}),
    ):
        r = fr.run_cli("monitor", *base, *ns_args, "--once", "--plain", "--timeout", "3")
        assert r.returncode == 0, r.stderr
        assert {ns for ns in BOTH if f"[{ns}]" in r.stdout} == shown, r.stdout
        assert r.stdout.count("alive") >= len(shown)  # presence through the router too
    # a refused identity: a clear message, exit 2
    rogue = bench.files.client("intruder", "ground")
    r = fr.run_cli("monitor", "--zenoh-config", str(rogue), "--connect", bench.router, "--once")
    assert r.returncode == 2 and "credentials refused" in r.stderr


@pytest.mark.integration
def test_router_cli_errors(tmp_path: Path) -> None:
    bad = tmp_path / "peer.json5"
    bad.write_text('{ mode: "peer" }')
    r = fr.run_cli("router", "--config", str(bad), "--listen", "tcp/127.0.0.1:1")
    assert r.returncode == 78 and "says mode 'peer'" in r.stderr
    r = fr.run_cli("router", "--config", str(tmp_path / "missing.json5"))
    assert r.returncode == 78


# --- two vehicles in flight -----------------------------------------------------------------


def task_kind(f: Flight) -> str:
    return str(((f.client.last() or {}).get("task") or {}).get("kind", ""))


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_two_vehicles_fly_at_once_through_the_secured_router(
    tmp_path: Path, record_property: Any
) -> None:
    with fr.fleet(tmp_path) as fleet:
        q1, q2 = fleet.flights["quad1"], fleet.flights["quad2"]
        ground = ["--zenoh-config", str(fleet.files.client("ground")), "--connect", fleet.router]
        # a rogue ground identity is refused at the router's handshake, whatever it asks
        for user, password in (("ground", "not-the-password"), ("intruder", "whatever")):
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                fr.client_session(fleet.router, user, password)
        rogue = fleet.files.client("intruder", "ground")
        r = fr.run_cli(
            "cmd",
            "--zenoh-config",
            str(rogue),
            "--connect",
            fleet.router,
            "--ns",
            "quad1,quad2",
            "--timeout",
            "2",
            "takeoff",
            "1",
        )
        assert r.returncode == 2 and "credentials refused" in r.stderr, r.stderr

        fr.fly_all_up([q1, q2])  # both take off at once
        # the monitor shows both flying; a snapshot may catch one in a moment's hold (a
        # loaded host's late mocap: suspended, then flying again), so up to three looks
        for _ in range(3):
            r = fr.run_cli("monitor", *ground, "--once", "--plain", "--timeout", "3")
            assert r.returncode == 0, r.stderr
            if "[quad1] flying" in r.stdout and "[quad2] flying" in r.stdout:
                break
        else:
            raise AssertionError(f"the monitor does not show both flying:\n{r.stdout}")
        assert not fleet.flights["quad1"].sim.status()["failsafe"]

        with Recorder(q1) as r1, Recorder(q2) as r2:
            # quad1 flies the eight; quad2 hovers and hears nothing of it
            n2 = fr.commands_served(q2)
            t0 = time.monotonic()
            # long enough to still fly it after the 6 s measured and quad2's goto (up to 10 s)
            assert q1.client.cmd("path name=figure8 speed=1.2 duration=14")["accepted"]
            assert wait_for(lambda: task_kind(q1) == "path", 15.0, 0.05), q1.log_tail()
            cpu = fr.CpuMeter({**fleet.cpu_pids(), "test (ground session, recorders)": os.getpid()})
            cpu.start()
            time.sleep(PATH_LEAD_S + 5.0)  # well onto the eight, both flying
            percent = cpu.stop()
            t1 = time.monotonic()
            assert task_kind(q1) == "path" and task_kind(q2) == "hover"
            assert fr.commands_served(q2) == n2, "quad1's path reached quad2"
            drift_m = fr.hover_drift_m(r2.truth, t0, t1)
            span = [s.p_enu_m for s in r1.truth if t0 <= s.t_s <= t1]
            quad1_span_m = float(np.ptp(np.array(span), axis=0).max())
            # a command to quad2 never reaches quad1
            n1 = fr.commands_served(q1)
            p2 = np.array(q2.sim.status()["p_enu_m"])
            assert q2.client.cmd("goto 0.6 0 1")["accepted"]
            assert wait_for(
                lambda: np.linalg.norm(np.array(q2.sim.status()["p_enu_m"]) - p2) > 0.3, 10.0
            ), q2.log_tail()
            assert fr.commands_served(q1) == n1, "quad2's goto reached quad1"
            assert task_kind(q1) == "path"
        events1 = [e for e in q1.events() if "goto" in e]
        record_property(
            "fleet_cpu_percent", json.dumps({k: round(v, 1) for k, v in percent.items()})
        )
        print(f"\nfleet CPU over {cpu.wall_s:.1f} s (percent of one core): {percent}")
        print(
            f"quad2 hover drift while quad1 flew the eight: {100 * drift_m:.1f} cm; "
            f"quad1 span {quad1_span_m:.2f} m"
        )
        assert quad1_span_m > 1.0, "quad1 did not fly the eight"
        assert drift_m < 0.1, f"quad2 moved {drift_m:.3f} m while only quad1 was commanded"
        assert events1 == [], events1

        # one command to both: each reply reported, both land
        r = fr.run_cli("cmd", *ground, "--ns", "quad1,quad2", "land")
        replies = [json.loads(x) for x in r.stdout.splitlines()]
        assert r.returncode == 0, (r.stdout, r.stderr)
        assert [(x["ns"], x["accepted"]) for x in replies] == [("quad1", True), ("quad2", True)]
        for f in (q1, q2):
            st = wait_for(
                lambda f=f: (x := f.sim.status())["landed"] and not x["armed"] and x, 20.0
            )
            assert st, (f.sim.status(), f.log_tail())


@pytest.mark.integration
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--zenoh-mode", "client"], "--zenoh-mode client needs the router"),
        (["--ns", "quad*"], "is not a vehicle namespace"),
    ],
)
def test_sim_run_fleet_options_checked(args: list[str], message: str) -> None:
    r = subprocess.run(
        [PY, "-m", "sim", "run", "--quiet", "--control-port", "0", *args],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert r.returncode == 78 and message in r.stderr, r.stderr
