"""Processes for the service's integration tests: the simulator (``sim_process.py``), the
real service (``companion run``) and a Zenoh client. Every process is stopped (SIGTERM,
then SIGKILL) and every session closed when its context exits, also on failure.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from companion.io.commands import get_status, send_command, takeoff_when_ready
from companion.io.telemetry import TelemetryListener
from companion.io.zenoh_session import free_tcp_port, peer_config, tcp_endpoint
from sim.autopilot.runner import request_realtime

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
SIM_SCRIPT = Path(__file__).with_name("sim_process.py")


#: the simulator's SCHED_FIFO priority, as `python -m sim run` takes it (above the service's 40)
SIM_FIFO_PRIORITY = int(
    tomllib.loads((ROOT / "config" / "sim" / "run.toml").read_text())["fifo_priority"]
)


def fifo_preexec(priority: int | None) -> Callable[[], None] | None:
    """A ``preexec_fn`` putting the child on SCHED_FIFO ``priority`` (as the systemd unit
    does for the service) with :func:`sim.autopilot.runner.request_realtime`; without the
    privilege the child keeps the normal policy."""
    if priority is None:
        return None

    def apply() -> None:
        request_realtime(priority)

    return apply


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(pred: Callable[[], Any], timeout_s: float, interval_s: float = 0.1) -> Any:
    """Poll ``pred`` until it returns something truthy; that value, or ``None`` on timeout."""
    t_end = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() >= t_end:
            return None
        time.sleep(interval_s)


def _stop(proc: subprocess.Popen[Any], grace_s: float = 5.0) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)


@dataclass
class Ports:
    mav: int = field(default_factory=free_udp_port)
    zenoh_sim: int = field(default_factory=free_tcp_port)
    zenoh_service: int = field(default_factory=free_tcp_port)
    #: scheme of the service's Zenoh listener ("tls" with config/zenoh/vehicle-tls.json5)
    zenoh_scheme: str = "tcp"

    def service_endpoint(self) -> str:
        """The service's Zenoh listen locator, e.g. ``tcp/127.0.0.1:<zenoh_service>``."""
        return tcp_endpoint(self.zenoh_service).replace("tcp/", f"{self.zenoh_scheme}/", 1)


class SimProcess:
    """The simulator subprocess; :meth:`call` sends one request (see sim_process.py)."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.proc = proc
        self._lock = threading.Lock()

    def call(self, op: str, *args: Any, **kwargs: Any) -> Any:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        with self._lock:
            self.proc.stdin.write(
                json.dumps({"op": op, "args": list(args), "kwargs": kwargs}) + "\n"
            )
            self.proc.stdin.flush()
            line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"simulator process ended (rc {self.proc.poll()})")
        reply = json.loads(line)
        if not reply.get("ok"):
            raise RuntimeError(reply.get("error"))
        return reply.get("result")

    def status(self) -> dict[str, Any]:
        return dict(self.call("status"))


@contextlib.contextmanager
def sim_process(
    ports: Ports,
    *,
    params: dict[str, float] | None = None,
    frame: str = "enu",
    log_dir: Path | None = None,
    yaw_deg: float = 0.0,
    zenoh_config: Path | None = None,
    fifo_priority: int | None = SIM_FIFO_PRIORITY,
) -> Iterator[SimProcess]:
    """The simulator; with ``zenoh_config`` (a Zenoh JSON5 file, e.g. credentials of the
    ``mocap`` user) its mocap publisher opens that session and connects to the service.
    It runs on SCHED_FIFO ``fifo_priority`` where allowed, as ``python -m sim run`` does
    (config/sim/run.toml): the vehicle's time must not slow down with the test machine."""
    cmd = [
        PY,
        str(SIM_SCRIPT),
        "--mav-port",
        str(ports.mav),
        "--zenoh-listen",
        tcp_endpoint(ports.zenoh_sim),
        "--frame",
        frame,
        "--yaw-deg",
        str(yaw_deg),
    ]
    for k, v in (params or {}).items():
        cmd += ["--param", f"{k}={v}"]
    if zenoh_config is not None:
        cmd += ["--zenoh-config", str(zenoh_config)]
        cmd += ["--zenoh-connect", ports.service_endpoint()]
    err = open(log_dir / "sim.err", "w") if log_dir else subprocess.DEVNULL  # noqa: SIM115
    proc = subprocess.Popen(
        cmd,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=err,
        text=True,
        cwd=ROOT,
        preexec_fn=fifo_preexec(fifo_priority),
    )
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        if not first or not json.loads(first).get("ready"):
            raise RuntimeError(f"simulator did not start: {first!r}")
        yield SimProcess(proc)
    finally:
        with contextlib.suppress(Exception):
            if proc.poll() is None and proc.stdin is not None:
                proc.stdin.write(json.dumps({"op": "stop"}) + "\n")
                proc.stdin.flush()
                proc.wait(5.0)
        _stop(proc)
        if log_dir:
            err.close()  # type: ignore[union-attr]


def write_config(
    directory: Path,
    ports: Ports,
    *,
    namespace: str = "itest",
    controller: str = "paper",
    command_path: str = "rates",
    extra: str = "",
    debug: bool = True,
    safety: dict[str, Any] | None = None,
    mission: dict[str, Any] | None = None,
    mocap_frame: str = "enu",
    control: dict[str, Any] | None = None,
    gains: Path | None = None,
    zenoh_config: Path | None = None,
) -> Path:
    """A service config for the test's ports (everything else: the shipped defaults).
    With ``zenoh_config`` (``[zenoh] config_file``, e.g. config/zenoh/vehicle.json5) the
    service only listens: the simulator's mocap publisher connects to it."""

    def table(d: dict[str, Any] | None) -> str:
        return "".join(f"{k} = {json.dumps(v)}\n" for k, v in (d or {}).items())

    text = f"""
[vehicle]
namespace = "{namespace}"
{f'gains = "{gains}"' if gains else ""}
[control]
controller = "{controller}"
command_path = "{command_path}"
{table(control)}
[mavlink]
url = "udpin://0.0.0.0:{ports.mav}"
connect_timeout_s = 20.0
[mocap]
body = "quad"
frame = "{mocap_frame}"
[zenoh]
listen = ["{ports.service_endpoint()}"]
connect = [{"" if zenoh_config else f'"{tcp_endpoint(ports.zenoh_sim)}"'}]
{f'config_file = "{zenoh_config}"' if zenoh_config else ""}
[mission]
prestream_s = 1.1
{table(mission)}
[safety]
{table(safety)}
[telemetry]
rate_hz = 20.0
[log]
dir = "{directory / "logs"}"
flush_interval_s = 1.0
[debug]
enable_stall_command = {str(debug).lower()}
enable_raise_command = {str(debug).lower()}
enable_planner_fault_command = {str(debug).lower()}
{extra}
"""
    path = directory / "companion.toml"
    path.write_text(text)
    return path


@contextlib.contextmanager
def service_process(
    config: Path,
    log_file: Path,
    env: dict[str, str] | None = None,
    fifo_priority: int | None = None,
) -> Iterator[subprocess.Popen[bytes]]:
    """``companion run --config CONFIG`` (stderr to ``log_file``); stopped on exit."""
    out = open(log_file, "ab")  # noqa: SIM115
    proc = subprocess.Popen(
        [PY, "-m", "companion.cli", "run", "--config", str(config), "--log-level", "info"],
        stdout=out,
        stderr=subprocess.STDOUT,
        cwd=config.parent,
        env={**os.environ, **(env or {})},
        preexec_fn=fifo_preexec(fifo_priority),
    )
    try:
        yield proc
    finally:
        _stop(proc, grace_s=8.0)
        out.close()


class Client:
    """A Zenoh peer connected to the service: commands, status, telemetry."""

    def __init__(self, ports: Ports, namespace: str = "itest", config: Path | None = None) -> None:
        self.ns = namespace
        endpoint = ports.service_endpoint()
        if config is None:
            conf = peer_config(connect=[endpoint])
        else:  # a Zenoh JSON5 file (credentials, TLS); connects to the service's listener
            conf = zenoh.Config.from_file(str(config))
            conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        self.session = zenoh.open(conf)
        self.telemetry: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._last_rx = -1e9
        self._listener = TelemetryListener(self.session, [namespace], self._on_tm)

    def _on_tm(self, ns: str, msg: dict[str, Any]) -> None:
        with self._lock:
            self.telemetry.append(msg)
            self._last_rx = time.monotonic()

    @property
    def last_rx(self) -> float:
        """Monotonic time the last telemetry message arrived."""
        return self._last_rx

    def last(self) -> dict[str, Any] | None:
        with self._lock:
            return self.telemetry[-1] if self.telemetry else None

    def cmd(self, line: str, timeout_s: float = 5.0) -> dict[str, Any]:
        reply = send_command(self.session, self.ns, line, timeout_s)
        assert reply is not None, f"no reply to {line!r}"
        return reply

    def status(self, timeout_s: float = 3.0) -> dict[str, Any] | None:
        return get_status(self.session, self.ns, timeout_s)

    def state(self) -> str | None:
        """The service's state from its telemetry (20 Hz), else from a status query."""
        with self._lock:
            last = self.telemetry[-1] if self.telemetry else None
            rx = self._last_rx
        if last is not None and time.monotonic() - rx < 0.5:
            return str(last.get("state"))
        s = self.status()
        return None if s is None else str(s.get("state"))

    def wait_state(self, states: str | tuple[str, ...], timeout_s: float) -> str | None:
        want = (states,) if isinstance(states, str) else states
        return wait_for(lambda: st if (st := self.state()) in want else None, timeout_s, 0.1)

    def close(self) -> None:
        self._listener.close()
        self.session.close()


@contextlib.contextmanager
def client(ports: Ports, namespace: str = "itest", config: Path | None = None) -> Iterator[Client]:
    c = Client(ports, namespace, config)
    try:
        yield c
    finally:
        c.close()


@dataclass
class Flight:
    """One simulator + one service + one client, all on their own ports."""

    ports: Ports
    sim: SimProcess
    svc: subprocess.Popen[bytes]
    client: Client
    dir: Path
    config: Path

    def log_tail(self, n: int = 40) -> str:
        text = (self.dir / "service.log").read_text(errors="replace").splitlines()
        return "\n".join(text[-n:])

    def events(self) -> list[str]:
        st = self.client.status()
        return [] if st is None else [e["text"] for e in st["events"]]


class FlightStack:
    """Builds :class:`Flight` stacks for a test and closes everything they opened."""

    def __init__(self, directory: Path) -> None:
        self.dir = directory
        self._stack = contextlib.ExitStack()

    def make(
        self,
        controller: str = "paper",
        command_path: str = "rates",
        *,
        sim_params: dict[str, float] | None = None,
        frame: str = "enu",
        yaw_deg: float = 0.0,
        env: dict[str, str] | None = None,
        sim_zenoh_config: Path | None = None,
        client_zenoh_config: Path | None = None,
        zenoh_scheme: str = "tcp",
        service_fifo_priority: int | None = None,
        sim_fifo_priority: int | None = SIM_FIFO_PRIORITY,
        **cfg: Any,
    ) -> Flight:
        ports = Ports(zenoh_scheme=zenoh_scheme)
        config = write_config(
            self.dir, ports, controller=controller, command_path=command_path, **cfg
        )
        params = {"COM_FAIL_ACT_T": 1.0, **(sim_params or {})}
        sim = self._stack.enter_context(
            sim_process(
                ports,
                params=params,
                frame=frame,
                log_dir=self.dir,
                yaw_deg=yaw_deg,
                zenoh_config=sim_zenoh_config,
                fifo_priority=sim_fifo_priority,
            )
        )
        svc = self._stack.enter_context(
            service_process(config, self.dir / "service.log", env, service_fifo_priority)
        )
        cl = self._stack.enter_context(client(ports, config=client_zenoh_config))
        return Flight(ports, sim, svc, cl, self.dir, config)

    def service(self, f: Flight) -> subprocess.Popen[bytes]:
        """Start another service process on ``f``'s config (after the first was killed)."""
        return self._stack.enter_context(service_process(f.config, self.dir / "service2.log"))

    def close(self) -> None:
        self._stack.close()


def fly_up(f: Flight, altitude_m: float = 1.0) -> None:
    """Wait for READY, take off, wait for FLYING (asserting with the service log)."""
    c = f.client
    assert c.wait_state("ready", 30.0) == "ready", f.log_tail()
    r = takeoff_when_ready(c.session, c.ns, altitude_m, 20.0)
    assert r is not None and r["accepted"], (r, f.sim.status(), f.log_tail())
    assert c.wait_state("flying", 20.0) == "flying", f.log_tail()
