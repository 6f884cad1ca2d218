"""A fleet on loopback for the tests (issue 13): a Zenoh router (``companion router`` with
the shipped config/zenoh/router-secured.json5), per vehicle a simulator and a service, all
Zenoh clients of the router with their own credentials, and one ground session.

Everything secret is generated into the test's directory (random passwords in a
``user:password`` file, mode 600); the shipped JSON5 files are used as they are, with only
the users file path and the passwords filled in, so the tests exercise the files a lab
installs. :class:`LinkProxy` stands between one vehicle's service and the router so a test
can cut that vehicle's link (and only that one) the way a radio out of range does.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import selectors
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import psutil
import zenoh

from companion.io.zenoh_session import free_tcp_port, session_config, tcp_endpoint
from sim.harness import (
    PY,
    ROOT,
    Flight,
    FlightStack,
    fifo_preexec,
    fly_up,
    managed_process,
    wait_for,
)
from tests.integration.zenoh_security import _private

ZENOH_DIR = ROOT / "config" / "zenoh"
SHIPPED_USERS_FILE = "/etc/zenoh/fleet-users.txt"
SHIPPED_VEHICLES = ("quad1", "quad2")  # the namespaces router-secured.json5 names
#: the router's SCHED_FIFO priority in the tests: it stands for the lab's router machine,
#: which the vehicles' load does not slow (as the simulator stands for PX4's processor, at
#: run.toml's 45). At normal priority on this 2-core host, the SCHED_FIFO simulators and
#: services of parallel tests starved it for over 0.5 s: every vehicle's mocap, which goes
#: through the router, went stale at once (measured, twice)
ROUTER_FIFO_PRIORITY = 45
ROLES = ("ground", "monitor", "mocap")


@dataclass(frozen=True)
class FleetFiles:
    """The router's config and every client's session file, with fresh passwords."""

    dir: Path
    passwords: dict[str, str]
    users_file: Path
    router: Path

    def client(self, user: str, template: str | None = None) -> Path:
        """The shipped client file for ``user`` (fleet-vehicle.json5 for a vehicle,
        fleet-ground.json5 for ground/monitor, fleet-mocap.json5 for mocap) with its
        password (mode 600)."""
        if template is None:
            template = {"ground": "ground", "monitor": "ground", "mocap": "mocap"}.get(
                user, "vehicle"
            )
        text = (ZENOH_DIR / f"fleet-{template}.json5").read_text()
        shipped = {"vehicle": "quad1", "ground": "ground", "mocap": "mocap"}[template]
        placeholder = f'"CHANGE-ME-{shipped}-password"'
        assert placeholder in text and f'user: "{shipped}"' in text, template
        text = text.replace(f'user: "{shipped}"', f"user: {json.dumps(user)}")
        text = text.replace(placeholder, json.dumps(self.passwords.get(user, "not-a-password")))
        return _private(self.dir / f"{user}-{template}.json5", text)


def fleet_files(directory: Path, users: Sequence[str] = (*SHIPPED_VEHICLES, *ROLES)) -> FleetFiles:
    """A users file with a random password per user and router-secured.json5 reading it."""
    directory.mkdir(parents=True, exist_ok=True)
    pw = {u: secrets.token_urlsafe(18) for u in users}
    users_file = _private(
        directory / "fleet-users.txt", "".join(f"{u}:{p}\n" for u, p in pw.items())
    )
    text = (ZENOH_DIR / "router-secured.json5").read_text()
    assert f'"{SHIPPED_USERS_FILE}"' in text
    router = directory / "router-secured.json5"
    router.write_text(text.replace(f'"{SHIPPED_USERS_FILE}"', json.dumps(str(users_file))))
    return FleetFiles(directory, pw, users_file, router)


def client_session(
    router: str,
    user: str | None = None,
    password: str | None = None,
    tls: dict[str, Any] | None = None,
) -> zenoh.Session:
    """A client session of ``router`` with these credentials and ``transport/link/tls``
    keys (raises ``zenoh.ZError`` when the router refuses them: Zenoh's client open fails
    at once)."""
    conf = session_config("client", connect=[router])
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
    if password is not None:
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    for k, v in (tls or {}).items():
        conf.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    return zenoh.open(conf)


def with_router_tls(files: FleetFiles, cert: Path, key: Path) -> Path:
    """router-secured.json5 as README "A fleet through a router" secures it with TLS: the
    shipped file plus a ``transport/link/tls`` block with the router's certificate and key
    (the clients verify it against the CA; user/password and the ACL stay as they are)."""
    text = files.router.read_text()
    anchor = "  transport: {\n    auth: {"
    assert anchor in text
    tls = json.dumps({"listen_certificate": str(cert), "listen_private_key": str(key)})
    path = files.dir / "router-secured-tls.json5"
    path.write_text(
        text.replace(anchor, f"  transport: {{\n    link: {{ tls: {tls} }},\n    auth: {{")
    )
    return path


@contextlib.contextmanager
def router_process(
    config: Path | None,
    log: Path,
    port: int | None = None,
    fifo_priority: int | None = ROUTER_FIFO_PRIORITY,
    scheme: str = "tcp",
) -> Iterator[tuple[str, subprocess.Popen[bytes]]]:
    """``companion router [--config CONFIG] --listen tcp/127.0.0.1:PORT`` (``scheme``
    ``tls``: a TLS locator; on SCHED_FIFO ``fifo_priority`` where permitted); yields the
    endpoint and the process once the router prints that it listens (ends with the
    context)."""
    endpoint = tcp_endpoint(port or free_tcp_port())
    if scheme != "tcp":
        endpoint = f"{scheme}/" + endpoint.split("/", 1)[1]
    cmd = [PY, "-m", "companion.cli", "router", "--listen", endpoint]
    cmd += ["--config", str(config)] if config is not None else []
    with managed_process(cmd, log, fifo_priority=fifo_priority) as proc:
        ok = wait_for(
            lambda: proc.poll() is not None or "listening on" in log.read_text(errors="replace"),
            20.0,
            0.05,
        )
        if not ok or proc.poll() is not None:
            raise RuntimeError(f"companion router did not start:\n{log.read_text()}")
        yield endpoint, proc


class Relay:
    """A TCP relay (one thread of its own, or :meth:`run` in the foreground): accepts on
    an ephemeral port of ``host`` and relays each connection to ``target``. While
    :attr:`cut` is set it relays nothing in either direction and keeps the sockets open,
    as a radio link out of range (no TCP reset: Zenoh notices only when its lease, 10 s,
    runs out); when it is cleared, what queued meanwhile is relayed, late."""

    def __init__(self, target: tuple[str, int]) -> None:
        self._target = target
        self._listener = socket.create_server((target[0], 0))
        self._listener.setblocking(False)
        self.port = int(self._listener.getsockname()[1])
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._listener, selectors.EVENT_READ)
        self._peer: dict[socket.socket, socket.socket] = {}
        self.cut = threading.Event()
        self.stop = threading.Event()
        self.relayed_bytes = 0

    def run(self) -> None:
        try:
            while not self.stop.is_set():
                if self.cut.is_set():
                    self.stop.wait(0.002)
                    continue
                for key, _ in self._sel.select(0.02):
                    sock = key.fileobj
                    assert isinstance(sock, socket.socket)
                    if sock is self._listener:
                        self._accept()
                    elif sock in self._peer:
                        self._relay(sock)
        finally:
            for s in list(self._peer):
                self._drop(s)
            self._listener.close()
            self._sel.close()

    def _accept(self) -> None:
        with contextlib.suppress(BlockingIOError):
            down, _ = self._listener.accept()
            try:
                up = socket.create_connection(self._target, timeout=2.0)
            except OSError:
                down.close()
                return
            for s in (down, up):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                s.setblocking(False)
                self._sel.register(s, selectors.EVENT_READ)
            self._peer[down], self._peer[up] = up, down

    def _relay(self, sock: socket.socket) -> None:
        try:
            data = sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        other = self._peer[sock]
        if data:
            try:
                other.setblocking(True)
                other.sendall(data)
                other.setblocking(False)
                self.relayed_bytes += len(data)
                return
            except OSError:
                pass
        self._drop(sock)

    def _drop(self, sock: socket.socket) -> None:
        for s in (sock, self._peer.get(sock)):
            if s is None:
                continue
            self._peer.pop(s, None)
            with contextlib.suppress(Exception):
                self._sel.unregister(s)
            s.close()


def _relay_main(target: str) -> int:
    """``python -m tests.integration.fleet_rig relay HOST:PORT``: a :class:`Relay` in the
    foreground; prints ``port P`` once listening, SIGUSR1 cuts and SIGUSR2 restores the
    link (each printed as ``cut T`` / ``restored T``, T on CLOCK_MONOTONIC), SIGTERM
    stops it (``relayed N`` bytes)."""
    import sys

    host, port = target.rsplit(":", 1)
    relay = Relay((host, int(port)))

    def on(sig: int, _frame: Any) -> None:
        if sig == signal.SIGUSR1:
            relay.cut.set()
            print(f"cut {time.monotonic():.6f}", flush=True)
        elif sig == signal.SIGUSR2:
            relay.cut.clear()
            print(f"restored {time.monotonic():.6f}", flush=True)
        else:
            relay.stop.set()

    for sig in (signal.SIGUSR1, signal.SIGUSR2, signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on)
    print(f"port {relay.port}", flush=True)
    relay.run()
    print(f"relayed {relay.relayed_bytes}", flush=True)
    sys.stdout.flush()
    return 0


class LinkProxy:
    """The link of one client to the router, through a :func:`_relay_main` process on
    SCHED_FIFO (:data:`ROUTER_FIFO_PRIORITY`: like the router it stands for the network,
    which the test's own load must not stall; a relay thread in the test process was
    starved for up to a second here and cut the link by itself). :meth:`cut` and
    :meth:`restore` return the monotonic time the relay acted; :meth:`close` ends it."""

    def __init__(self, target: str, log: Path) -> None:
        host_port = target.split("/", 1)[1]
        self._log = log
        self._out = log.open("w")
        self._proc = subprocess.Popen(
            [PY, "-m", "tests.integration.fleet_rig", "relay", host_port],
            cwd=ROOT,
            stdout=self._out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=fifo_preexec(ROUTER_FIFO_PRIORITY),
        )
        line = wait_for(lambda: self._line("port "), 20.0, 0.02)
        if not line:
            self.close()
            raise RuntimeError(f"the relay did not start: {log.read_text()}")
        self.endpoint = tcp_endpoint(int(line.split()[1]), host_port.rsplit(":", 1)[0])
        self.cuts: list[tuple[float, float]] = []

    def _line(self, prefix: str, after: int = 0) -> str | None:
        lines = [ln for ln in self._log.read_text().splitlines() if ln.startswith(prefix)]
        return lines[after] if len(lines) > after else None

    def _signal(self, sig: int, word: str) -> float:
        n = len([ln for ln in self._log.read_text().splitlines() if ln.startswith(word)])
        os.kill(self._proc.pid, sig)
        line = wait_for(lambda: self._line(word, n), 5.0, 0.002)
        if not line:
            raise RuntimeError(f"the relay did not {word}: {self._log.read_text()}")
        return float(line.split()[1])

    def cut(self) -> float:
        t = self._signal(signal.SIGUSR1, "cut ")
        self.cuts.append((t, float("nan")))
        return t

    def restore(self) -> float:
        t = self._signal(signal.SIGUSR2, "restored ")
        self.cuts[-1] = (self.cuts[-1][0], t)
        return t

    @property
    def relayed_bytes(self) -> int | None:
        line = self._line("relayed ")
        return None if line is None else int(line.split()[1])

    def close(self) -> None:
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(5.0)
        self._out.close()


@dataclass
class Fleet:
    """The running fleet: the router's endpoint, one :class:`Flight` per namespace (each
    with its own simulator, service and a :class:`~sim.harness.Client` on the shared ground
    session), the files, and the proxies of the vehicles built behind one."""

    router: str
    router_proc_pid: int
    flights: dict[str, Flight]
    files: FleetFiles
    ground: zenoh.Session
    proxies: dict[str, LinkProxy] = field(default_factory=dict)

    def cpu_pids(self) -> dict[str, int]:
        """The fleet's processes by role (router, sim/<ns>, service/<ns>)."""
        out = {"router": self.router_proc_pid}
        for ns, f in self.flights.items():
            out[f"sim/{ns}"] = f.sim.proc.pid
            out[f"service/{ns}"] = f.svc.pid
        return out


@contextlib.contextmanager
def fleet(
    directory: Path,
    namespaces: Sequence[str] = SHIPPED_VEHICLES,
    *,
    behind_proxy: Sequence[str] = (),
) -> Iterator[Fleet]:
    """Start the secured router, then per namespace a simulator and a service (in
    parallel), each a Zenoh client with its own user; the services of ``behind_proxy``
    connect through a :class:`LinkProxy`. Everything ends with the context."""
    files = fleet_files(directory / "secrets")
    with contextlib.ExitStack() as stack:
        endpoint, router = stack.enter_context(
            router_process(files.router, directory / "router.log")
        )
        ground = stack.enter_context(
            contextlib.closing(client_session(endpoint, "ground", files.passwords["ground"]))
        )
        proxies = {ns: LinkProxy(endpoint, directory / f"relay-{ns}.log") for ns in behind_proxy}
        for p in proxies.values():
            stack.callback(p.close)

        stacks: dict[str, FlightStack] = {}
        for ns in namespaces:
            (directory / ns).mkdir(parents=True, exist_ok=True)
            stacks[ns] = FlightStack(directory / ns)
            stack.callback(stacks[ns].close)

        def make(ns: str) -> Flight:
            return stacks[ns].make(
                namespace=ns,
                router=endpoint,
                service_connect=proxies[ns].endpoint if ns in proxies else None,
                zenoh_config=files.client(ns),
                sim_zenoh_config=files.client("mocap"),
                client_session=ground,
            )

        with ThreadPoolExecutor(len(namespaces)) as pool:
            flights = dict(zip(namespaces, pool.map(make, namespaces), strict=True))
        yield Fleet(endpoint, router.pid, flights, files, ground, proxies)


def fly_all_up(flights: Sequence[Flight], altitude_m: float = 1.0) -> None:
    """:func:`sim.harness.fly_up` for every flight at once."""
    with ThreadPoolExecutor(len(flights)) as pool:
        for fut in [pool.submit(fly_up, f, altitude_m) for f in flights]:
            fut.result()


class CpuMeter:
    """CPU time of processes (user + system, all threads) between :meth:`start` and
    :meth:`stop`, as a percentage of one core per process and in total."""

    def __init__(self, pids: dict[str, int]) -> None:
        self.procs = {name: psutil.Process(pid) for name, pid in pids.items()}
        self._t0 = 0.0
        self._c0: dict[str, float] = {}
        self.percent: dict[str, float] = {}
        self.wall_s = 0.0

    @staticmethod
    def _cpu(p: psutil.Process) -> float:
        t = p.cpu_times()  # the process's own threads (the fleet's processes start none)
        return float(t.user + t.system)

    def start(self) -> None:
        self._t0 = time.monotonic()
        self._c0 = {n: self._cpu(p) for n, p in self.procs.items()}

    def stop(self) -> dict[str, float]:
        self.wall_s = time.monotonic() - self._t0
        self.percent = {
            n: 100.0 * (self._cpu(p) - self._c0[n]) / self.wall_s for n, p in self.procs.items()
        }
        self.percent["total"] = sum(self.percent.values())
        return self.percent


def run_cli(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    """``python -m companion.cli ARGS`` from the repository root, output captured."""
    return subprocess.run(
        [PY, "-m", "companion.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=ROOT,
    )


def commands_served(f: Flight) -> int:
    """The service's command counter (every command it answered, accepted or not)."""
    st = f.client.status()
    assert st is not None, f"no status from {f.client.ns}"
    return int(st["counters"]["commands"])


def hover_drift_m(samples: list[Any], t_from: float, t_to: float) -> float:
    """The largest distance of the true position from where it was at ``t_from`` within
    [t_from, t_to] (``Recorder.truth`` samples)."""
    inside = [s for s in samples if t_from <= s.t_s <= t_to]
    if not inside:
        raise AssertionError(f"no truth samples in [{t_from}, {t_to}]")
    p0 = inside[0].p_enu_m
    return max(float(sum((s.p_enu_m - p0) ** 2) ** 0.5) for s in inside)


if __name__ == "__main__":
    import sys

    if sys.argv[1:2] == ["relay"] and len(sys.argv) == 3:
        raise SystemExit(_relay_main(sys.argv[2]))
    raise SystemExit("usage: python -m tests.integration.fleet_rig relay HOST:PORT")
