"""The test bench's harness: the simulator, the service and a ground client as processes.

Used by the integration tests and the fault matrix (``tests/conftest.py``'s ``stack``
fixture), ``make demo`` (:mod:`sim.demo`) and the full-stack benchmarks. One place for

* **processes**: :func:`managed_process` starts a child in its own process group and ends
  it (SIGTERM, then SIGKILL, the whole group) when the context exits, also on failure;
* **ports**: :func:`free_udp_port`, :func:`free_tcp_port`, :class:`Ports` (unique per
  stack, so stacks can run side by side; :meth:`Ports.shipped` are the README's);
* **waiting**: :func:`wait_for`;
* **the simulator**: :func:`sim_process` runs ``python -m sim run`` (the one launcher) with
  the stack's ports and drives it through its control channel (:mod:`sim.control`);
* **the service's config**: :func:`write_service_config` writes a file that extends the
  shipped simulator config (``config/companion-sim.toml``) with typed overrides per
  table, and loads it with the service's own loader before returning, so a wrong key or
  value fails here, naming it;
* **the service and a client**: :func:`service_process` (``companion run``), :class:`Client`
  (a Zenoh peer: commands, status, telemetry), :class:`FlightStack` (all three on their own
  ports) and :func:`fly_up`.
"""

from __future__ import annotations

import asyncio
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
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w
import zenoh

from companion.io.commands import get_status, send_command, takeoff_when_ready
from companion.io.telemetry import TelemetryListener
from companion.io.zenoh_session import free_tcp_port, peer_config, session_config, tcp_endpoint
from companion.px4_params import Px4Context, check
from companion.service.config import load_service_config
from sim.autopilot.runner import request_realtime
from sim.control import ControlClient, ControlError
from sim.natnet import natnet_bridge_options

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
#: how the harness launches ``companion`` commands by default: this interpreter's package
COMPANION = (PY, "-m", "companion.cli")
COMPANION_SIM = ROOT / "config" / "companion-sim.toml"
RUN_TOML = ROOT / "config" / "sim" / "run.toml"

#: the systemd unit's real-time priority for the service (``CPUSchedulingPriority``):
#: flights built by :class:`FlightStack` run the service as the unit does
UNIT_FIFO_PRIORITY = int(
    next(
        ln.split("=", 1)[1]
        for ln in (ROOT / "systemd" / "companion.service").read_text().splitlines()
        if ln.startswith("CPUSchedulingPriority=")
    )
)

#: a TOML value of a service config override
TomlValue = str | int | float | bool | list[Any]

__all__ = [
    "COMPANION",
    "PY",
    "ROOT",
    "UNIT_FIFO_PRIORITY",
    "Client",
    "Flight",
    "FlightStack",
    "Ports",
    "SimProcess",
    "fly_up",
    "free_tcp_port",
    "free_udp_port",
    "managed_process",
    "service_process",
    "shipped_stack",
    "sim_process",
    "wait_for",
    "wait_until_async",
    "write_service_config",
]


# --- processes, ports, waiting -----------------------------------------------------------


def free_udp_port() -> int:
    """A UDP port the OS reports free right now (bind to 0, read it, release it)."""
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


async def wait_until_async(pred: Callable[[], Any], timeout_s: float, what: str = "") -> float:
    """:func:`wait_for` in a coroutine (polls every 10 ms, yielding to the loop): the time it
    took; ``AssertionError`` naming ``what`` after ``timeout_s``."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what or pred}")
        await asyncio.sleep(0.01)
    return time.monotonic() - t0


def fifo_preexec(priority: int | None) -> Callable[[], None] | None:
    """A ``preexec_fn`` putting the child on SCHED_FIFO ``priority`` (as the systemd unit
    does for the service) with :func:`sim.autopilot.runner.request_realtime`; without the
    privilege the child keeps the normal policy."""
    if priority is None:
        return None

    def apply() -> None:
        request_realtime(priority)

    return apply


@contextlib.contextmanager
def managed_process(
    args: list[str],
    log: Path | None,
    cwd: Path = ROOT,
    *,
    env: Mapping[str, str] | None = None,
    fifo_priority: int | None = None,
    grace_s: float = 8.0,
) -> Iterator[subprocess.Popen[bytes]]:
    """``args`` as a child in its own process group (stdout and stderr appended to ``log``);
    when the context exits it gets SIGTERM, and after ``grace_s`` SIGKILL, with everything
    it started."""
    out = log.open("ab") if log is not None else None
    proc = subprocess.Popen(
        args,
        cwd=cwd,
        stdout=out if out is not None else subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
        start_new_session=True,
        preexec_fn=fifo_preexec(fifo_priority),
    )
    try:
        yield proc
    finally:
        _end(proc, grace_s)
        if out is not None:
            out.close()


def _end(proc: subprocess.Popen[Any], grace_s: float) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(grace_s)
    with contextlib.suppress(ProcessLookupError):  # and whatever is left of its group
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(5.0)


@dataclass
class Ports:
    """One stack's ports: MAVLink (MAVSDK's udpin), the simulator's control channel, the
    simulator's and the service's Zenoh listeners."""

    mav: int = field(default_factory=free_udp_port)
    control: int = field(default_factory=free_tcp_port)
    zenoh_sim: int = field(default_factory=free_tcp_port)
    zenoh_service: int = field(default_factory=free_tcp_port)
    #: scheme of the service's Zenoh listener ("tls" with config/zenoh/vehicle-tls.json5)
    zenoh_scheme: str = "tcp"

    @classmethod
    def shipped(cls) -> Ports:
        """The shipped configs' ports (config/sim/run.toml, config/companion-sim.toml): what
        ``python -m sim run`` and ``companion run --config config/companion-sim.toml`` use
        without options."""
        run = tomllib.loads(RUN_TOML.read_text())
        svc = load_service_config(COMPANION_SIM)
        return cls(
            mav=14540,
            control=int(run["control_port"]),
            zenoh_sim=int(run["zenoh"]["listen"].rsplit(":", 1)[1]),
            zenoh_service=int(svc.zenoh.listen[0].rsplit(":", 1)[1]),
        )

    def service_endpoint(self) -> str:
        """The service's Zenoh listen locator, e.g. ``tcp/127.0.0.1:<zenoh_service>``."""
        return tcp_endpoint(self.zenoh_service).replace("tcp/", f"{self.zenoh_scheme}/", 1)


# --- the simulator -----------------------------------------------------------------------


class SimProcess:
    """A running ``python -m sim run``, driven through its control channel."""

    def __init__(self, proc: subprocess.Popen[bytes], control: ControlClient) -> None:
        self.proc = proc
        self.control = control

    def call(self, op: str, **kwargs: Any) -> Any:
        """One control operation (:data:`sim.control.OPS`), e.g. ``call("drop_link",
        duration_s=0.5)`` or ``call("mocap_gap", duration_s=1.0)``."""
        if self.proc.poll() is not None:
            raise RuntimeError(f"the simulator process ended (rc {self.proc.returncode})")
        return self.control.call(op, **kwargs)

    def status(self) -> dict[str, Any]:
        """The autopilot's status, the true state (and its monotonic time) and the mocap
        publisher's counters."""
        return dict(self.call("status"))


@contextlib.contextmanager
def sim_process(
    ports: Ports,
    *,
    params: Mapping[str, float] | None = None,
    frame: str = "enu",
    yaw_deg: float = 0.0,
    mocap_latency_s: float | None = None,
    zenoh_config: Path | None = None,
    fifo_priority: int | None = None,
    log: Path | None = None,
    args: list[str] | None = None,
    px4_version: str | None = None,
    gcs_port: int = 0,
    router: str | None = None,
    namespace: str | None = None,
    px4_link: str | None = None,
) -> Iterator[SimProcess]:
    """``python -m sim run`` on ``ports`` (all other settings: config/sim/run.toml), ready
    when its control channel answers. With ``zenoh_config`` (a Zenoh JSON5 file, e.g. the
    ``mocap`` user's credentials) its mocap publisher opens that session and connects to
    the service. ``fifo_priority`` overrides run.toml's (the bench keeps its time when the
    machine is busy). ``px4_link`` ``zenoh`` or ``both``: PX4 v1.18's Zenoh bridge on the
    mocap publisher's session (``px4_version`` 1.18 unless given)."""
    if px4_link is not None and px4_link != "mavlink" and px4_version is None:
        px4_version = "1.18"
    cmd = [
        PY, "-m", "sim", "run", "--quiet",
        "--mav-port", str(ports.mav), "--mav-local-port", "0",
        "--control-port", str(ports.control),
        "--zenoh-listen", tcp_endpoint(ports.zenoh_sim),
        "--mocap-frame", frame, "--yaw-deg", str(yaw_deg), "--model", "jsbsim",
    ]  # fmt: skip
    for k, v in (params or {}).items():
        cmd += ["--param", f"{k}={v}"]
    if px4_version is not None:
        cmd += ["--px4-version", px4_version]
    if px4_link is not None:
        cmd += ["--px4-link", px4_link]
    # the ground station instance only when asked (its fixed port would clash between tests)
    cmd += ["--gcs-port", str(gcs_port), "--gcs-local-port", "0"]
    if mocap_latency_s is not None:
        cmd += ["--mocap-latency", str(mocap_latency_s)]
    if router is not None:  # a fleet: the mocap publisher is a client of the router
        cmd += ["--zenoh-mode", "client", "--zenoh-connect", router]
        cmd += ["--zenoh-config", str(zenoh_config)] if zenoh_config is not None else []
    elif zenoh_config is not None:
        cmd += ["--zenoh-config", str(zenoh_config), "--zenoh-connect", ports.service_endpoint()]
    if namespace is not None:  # its mocap key: mocap/<namespace>/pose
        cmd += ["--ns", namespace]
    if fifo_priority is not None:
        cmd += ["--fifo-priority", str(fifo_priority)]
    cmd += args or []
    with managed_process(cmd, log) as proc, ControlClient(ports.control) as control:
        sim = SimProcess(proc, control)
        if not wait_for(lambda: proc.poll() is not None or _answers(sim), 30.0, 0.1):
            raise RuntimeError("the simulator's control channel did not answer in 30 s")
        if proc.poll() is not None:
            raise RuntimeError(f"the simulator exited with code {proc.returncode} at start")
        yield sim


def _answers(sim: SimProcess) -> bool:
    try:
        sim.call("ops")
    except (ControlError, OSError):
        return False
    return True


# --- the service -------------------------------------------------------------------------


def write_service_config(
    path: Path,
    tables: Mapping[str, Mapping[str, TomlValue]],
    *,
    base: Path = COMPANION_SIM,
) -> Path:
    """Write a service config that extends ``base`` (default: the shipped simulator config)
    with ``tables`` (``{"safety": {"mocap_stale_s": 0.2}, ...}``) to ``path``, check it with
    the service's loader (:class:`companion.section.ConfigError` names a wrong key or
    value) and return ``path``."""
    doc: dict[str, Any] = {"extends": str(base.resolve())}
    doc.update({name: dict(keys) for name, keys in tables.items() if keys})
    path.write_text(tomli_w.dumps(doc))
    load_service_config(path)
    return path


@contextlib.contextmanager
def service_process(
    config: Path,
    log: Path,
    *,
    env: Mapping[str, str] | None = None,
    fifo_priority: int | None = None,
    companion: Sequence[str] = COMPANION,
) -> Iterator[subprocess.Popen[bytes]]:
    """``companion run --config CONFIG`` (working directory: the config's folder), launched
    as ``companion`` says (default :data:`COMPANION`, this interpreter's; another install's
    ``bin/companion``: tests/integration/test_onboard_install.py)."""
    cmd = [*companion, "run", "--config", str(config), "--log-level", "info"]
    with managed_process(cmd, log, config.parent, env=env, fifo_priority=fifo_priority) as proc:
        yield proc


class Client:
    """A Zenoh peer connected to the service: commands, status, telemetry. With ``router``
    (a fleet) a Zenoh client of that router instead; ``session``: share an open session
    (one ground station for several vehicles; :meth:`close` leaves it open)."""

    def __init__(
        self,
        ports: Ports,
        namespace: str = "itest",
        config: Path | None = None,
        *,
        router: str | None = None,
        session: Any = None,
    ) -> None:
        self.ns = namespace
        endpoint = ports.service_endpoint()
        self._own_session = session is None
        if session is not None:
            self.session = session
        else:
            if router is not None:
                conf = session_config("client", connect=[router], config_file=config)
            elif config is None:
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

    def drain(self) -> list[dict[str, Any]]:
        """The telemetry received since the last drain, forgotten here (a long flight's
        client keeps no growing list: benchmarks.soak)."""
        with self._lock:
            out, self.telemetry = self.telemetry, []
        return out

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
        found: str | None = wait_for(
            lambda: st if (st := self.state()) in want else None, timeout_s, 0.1
        )
        return found

    def takeoff(self, altitude_m: float = 1.0, timeout_s: float = 20.0) -> dict[str, Any] | None:
        """``takeoff``, asked again while a pre-arm check fails for a moment
        (:func:`companion.io.commands.takeoff_when_ready`)."""
        return takeoff_when_ready(self.session, self.ns, altitude_m, timeout_s)

    def close(self) -> None:
        self._listener.close()
        if self._own_session:
            self.session.close()


@contextlib.contextmanager
def client(
    ports: Ports,
    namespace: str = "itest",
    config: Path | None = None,
    *,
    router: str | None = None,
    session: Any = None,
) -> Iterator[Client]:
    c = Client(ports, namespace, config, router=router, session=session)
    try:
        yield c
    finally:
        c.close()


# --- a whole stack -------------------------------------------------------------------------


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


#: the integration tests' mocap latency (the shipped simulator's is 8 ms: config/sim/run.toml)
TEST_MOCAP_LATENCY_S = 0.005


def px4_as_applied(ctx: Px4Context | None = None) -> dict[str, float]:
    """What ``companion px4 apply`` changes on a stock PX4 (the shim's defaults are PX4's,
    the same for these parameters in v1.15 and v1.18): the simulator of the tests starts as
    PX4 is left after ``apply``."""
    from sim.autopilot.params import PX4_PARAMS

    defaults: dict[str, float | None] = {p.name: float(p.default) for p in PX4_PARAMS}
    return {
        f.name: f.apply_value
        for f in check(defaults, ctx or Px4Context())
        if not f.ok and f.apply_value is not None
    }


#: the tests' PX4: as `companion px4 apply` leaves it, with a 1 s failsafe delay (PX4's
#: default COM_FAIL_ACT_T is 5 s)
TEST_PARAMS = {**px4_as_applied(), "COM_FAIL_ACT_T": 1.0}


def _sim_px4_version(command_path: str, px4_link: str) -> str | None:
    """The PX4 the simulator is for a path and link: 1.18 behind the Zenoh bridge (PX4 1.17+
    ships it), 1.13 for the MAVLink actuator path (the one PX4 it exists on), else the
    simulator's default."""
    if px4_link == "zenoh":
        return "1.18"
    return "1.13" if command_path == "actuators" else None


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
        sim_params: Mapping[str, float] | None = None,
        frame: str = "enu",
        yaw_deg: float = 0.0,
        env: Mapping[str, str] | None = None,
        sim_zenoh_config: Path | None = None,
        client_zenoh_config: Path | None = None,
        zenoh_scheme: str = "tcp",
        service_fifo_priority: int | None = UNIT_FIFO_PRIORITY,
        sim_fifo_priority: int | None = None,
        namespace: str = "itest",
        debug: bool = True,
        gains: Path | None = None,
        mocap_frame: str = "enu",
        zenoh_config: Path | None = None,
        control: Mapping[str, TomlValue] | None = None,
        mission: Mapping[str, TomlValue] | None = None,
        safety: Mapping[str, TomlValue] | None = None,
        stock_px4: bool = False,
        px4_version: str | None = None,
        vehicle: str | None = None,
        log: Mapping[str, TomlValue] | None = None,
        sim_args: list[str] | None = None,
        router: str | None = None,
        service_connect: str | None = None,
        client_session: Any = None,
        natnet_bridge: bool = False,
        companion: Sequence[str] = COMPANION,
        nonpx4_actuator_offboard: bool | None = None,
        px4_link: str = "mavlink",
    ) -> Flight:
        """A stack: the simulator (``frame``: what its mocap publishes in, ``yaw_deg``: the
        initial heading), the service (``controller``, ``command_path``, the ``control``,
        ``mission`` and ``safety`` overrides; ``mocap_frame``: what it expects; with
        ``zenoh_config`` it only listens and the simulator connects to it) and a client.
        ``stock_px4``: the simulator keeps its PX4 version's defaults (no ``companion px4 apply``;
        ``sim_params`` still apply); else PX4 is as ``apply`` leaves it (:data:`TEST_PARAMS`).
        ``px4_version``: the PX4 the simulator is (default 1.18; 1.13 for the actuator path,
        the one PX4 it exists on). ``vehicle``: another vehicle file for both (the
        simulator flies it in its own conditions). ``log``: ``[log]`` overrides (the size
        cap, another directory); ``sim_args``: more ``sim run`` options (``--truth-log F``).
        The service runs on the systemd unit's SCHED_FIFO priority, as on a vehicle
        (``service_fifo_priority=None``: normal scheduling); the simulator on run.toml's.
        ``router`` (a fleet, issue 13): the service, the simulator's mocap publisher and the
        client are Zenoh clients of the router at that endpoint (``[zenoh] mode =
        "client"``; ``zenoh_config``, ``sim_zenoh_config`` and ``client_zenoh_config`` are
        their client files, e.g. credentials), the mocap key is ``mocap/<namespace>/pose``;
        ``service_connect`` connects the service elsewhere (a proxy in front of the router);
        ``client_session`` shares one open ground session between the stacks of a fleet.
        ``natnet_bridge`` (issue 26): the simulator streams its mocap as OptiTrack Motive does
        (``--mocap-format natnet``, in ``frame``) and ``companion mocap --system optitrack``
        (log ``mocap.log``) forwards it onto Zenoh where the simulator's publisher would be.
        ``companion``: how the service is launched (:func:`service_process`), e.g. another
        install's ``bin/companion``. ``nonpx4_actuator_offboard`` (default: with the
        actuator path): the simulator's non-PX4 test mode in which PX4 1.13's
        SET_ACTUATOR_CONTROL_TARGET counts as the offboard signal, and the service's
        ``debug.nonpx4_actuator_path`` that flies it; no real PX4 engages that path over
        MAVLink (1.13 sets no offboard_control_mode flag for it, 1.14 removed it).
        ``px4_link = "zenoh"`` (issue 24): the service flies
        through the simulated PX4's Zenoh bridge (``[px4] link = "zenoh"``, on the service's
        session to the simulator), the simulator is PX4 1.18 with its bridge
        (``--px4-link zenoh``: parameters stay on MAVLink, which ignores setpoints)."""
        ports = Ports(zenoh_scheme=zenoh_scheme)
        nonpx4_act = (
            command_path == "actuators" and px4_link != "zenoh"
            if nonpx4_actuator_offboard is None
            else nonpx4_actuator_offboard
        )
        if nonpx4_act:
            sim_args = [*(sim_args or []), "--nonpx4-actuator-offboard"]
        zen: dict[str, TomlValue] = {"listen": [ports.service_endpoint()]}
        if router is not None:
            zen = {"mode": "client", "listen": [], "connect": [service_connect or router]}
            if zenoh_config is not None:
                zen["config_file"] = str(zenoh_config)
        elif zenoh_config is None:
            zen["connect"] = [tcp_endpoint(ports.zenoh_sim)]
        else:
            zen.update(connect=[], config_file=str(zenoh_config))
        mocap_table: dict[str, TomlValue] = {"frame": mocap_frame}
        if router is not None:
            mocap_table["key"] = f"mocap/{namespace}/pose"
        vehicle_table: dict[str, TomlValue] = {"namespace": namespace}
        if gains is not None:
            vehicle_table["gains"] = str(gains)
        if vehicle is not None:
            vehicle_table["model"] = vehicle
        px4_table: dict[str, TomlValue] = {"link": px4_link} if px4_link != "mavlink" else {}
        config = write_service_config(
            self.dir / "companion.toml",
            {
                "vehicle": vehicle_table,
                "control": {
                    "controller": controller, "command_path": command_path, **(control or {})
                },
                "mavlink": {"url": f"udpin://127.0.0.1:{ports.mav}", "connect_timeout_s": 20.0},
                "mocap": mocap_table,
                "zenoh": zen,
                "mission": {"prestream_s": 1.1, **(mission or {})},
                "safety": dict(safety or {}),
                "log": {"dir": str(self.dir / "logs"), **(log or {})},
                "debug": {
                    "nonpx4_actuator_path": nonpx4_act,
                    "enable_stall_command": debug,
                    "enable_raise_command": debug,
                    "enable_planner_fault_command": debug,
                },
                "px4": px4_table,
            },
        )  # fmt: skip
        natnet_port = free_udp_port() if natnet_bridge else 0
        if natnet_bridge:
            sim_args = [*(sim_args or []), "--mocap-format", "natnet"]
            sim_args += ["--natnet-port", str(natnet_port), "--natnet-body", "quad"]
        sim = self._stack.enter_context(
            sim_process(
                ports,
                params={**({} if stock_px4 else TEST_PARAMS), **(sim_params or {})},
                # the actuator path over MAVLink: PX4 1.13's message, in the simulator's
                # non-PX4 test mode (no real PX4 engages it there; the service refuses it)
                px4_version=px4_version or _sim_px4_version(command_path, px4_link),
                px4_link="zenoh" if px4_link == "zenoh" else None,
                frame=frame,
                yaw_deg=yaw_deg,
                mocap_latency_s=TEST_MOCAP_LATENCY_S,
                zenoh_config=sim_zenoh_config,
                fifo_priority=sim_fifo_priority,
                log=self.dir / "sim.log",
                args=(["--vehicle", vehicle] if vehicle is not None else []) + (sim_args or []),
                router=router,
                namespace=namespace if router is not None else None,
            )
        )
        if natnet_bridge:
            key = load_service_config(config).mocap.key
            options = natnet_bridge_options(
                natnet_port, [f"quad={namespace}"], tcp_endpoint(ports.zenoh_sim),
                "--frame", frame, "--key", key,
                "--latency-ms", f"{TEST_MOCAP_LATENCY_S * 1e3:g}",
            )  # fmt: skip
            bridge = [PY, "-m", "companion", "mocap", *options]
            self._stack.enter_context(managed_process(bridge, self.dir / "mocap.log"))
        svc = self._stack.enter_context(
            service_process(
                config,
                self.dir / "service.log",
                env=env,
                fifo_priority=service_fifo_priority,
                companion=companion,
            )
        )
        cl = self._stack.enter_context(
            client(ports, namespace, client_zenoh_config, router=router, session=client_session)
        )
        return Flight(ports, sim, svc, cl, self.dir, config)

    def service(self, f: Flight) -> subprocess.Popen[bytes]:
        """Start another service process on ``f``'s config (after the first was killed)."""
        return self._stack.enter_context(
            service_process(f.config, self.dir / "service2.log", fifo_priority=UNIT_FIFO_PRIORITY)
        )

    def close(self) -> None:
        self._stack.close()


@dataclass
class ShippedStack:
    """``python -m sim run`` and ``companion run`` on the shipped ports (:func:`shipped_stack`)."""

    sim: subprocess.Popen[bytes]
    service: subprocess.Popen[bytes]
    session: Any  # a Zenoh session connected to the service
    control: ControlClient  # the simulator's control channel
    namespace: str

    def state(self) -> str:
        """The service's state from a status query ("" without a reply); raises when
        either process has exited."""
        for proc, name in ((self.sim, "simulator"), (self.service, "service")):
            if proc.poll() is not None:
                raise RuntimeError(f"the {name} exited with code {proc.returncode}")
        st = get_status(self.session, self.namespace, 1.0)
        return str(st.get("state", "")) if st else ""


@contextlib.contextmanager
def shipped_stack(
    work: Path,
    config: Path = COMPANION_SIM,
    say: Callable[[str], None] = lambda _: None,
    *,
    service_fifo_priority: int | None = None,
    apply_px4: bool = True,
    sim_args: list[str] | None = None,
    bridge_args: list[str] | None = None,
) -> Iterator[ShippedStack]:
    """The README's manual path: ``python -m sim run`` (no options: config/sim/run.toml) and
    ``companion run --config CONFIG`` (working directory ``work``: its flight logs go to
    ``work/logs``), and a Zenoh session to the service; everything ends with the context.
    Uses the shipped (fixed) ports: one such stack at a time. ``service_fifo_priority``:
    the service on SCHED_FIFO, as the systemd unit runs it. ``apply_px4``: run
    ``companion px4 apply --yes`` between the two, as the README's path does (the simulator
    starts with PX4's defaults, which the service refuses to take off with). ``bridge_args``:
    also ``companion mocap BRIDGE_ARGS`` (log ``work/mocap.log``), started before the service:
    the simulator then streams its mocap in a vendor's protocol (``--mocap-format natnet``)
    and the bridge puts it on Zenoh."""
    ports = Ports.shipped()
    with contextlib.ExitStack() as stack:
        px4 = "PX4 v1.18"
        if "--px4-version" in (sim_args or []):
            px4 = "PX4 v" + (sim_args or [])[(sim_args or []).index("--px4-version") + 1]
        if "--px4-link" in (sim_args or []):
            px4 += " with its Zenoh bridge"
        say(f"starting the simulator (python -m sim run: {px4}, PX4's default parameters) ...")
        sim = stack.enter_context(
            managed_process(
                [PY, "-m", "sim", "run", "--quiet", *(sim_args or [])], work / "sim.log"
            )
        )
        if apply_px4:
            say(f"setting PX4's parameters (companion px4 apply --config {config} --yes) ...")
            done = subprocess.run(
                [PY, "-m", "companion", "px4", "apply", "--config", str(config.resolve()), "--yes"],
                cwd=ROOT,
                capture_output=True,
                text=True,
                timeout=60,
            )
            (work / "px4-apply.log").write_text(done.stdout + done.stderr)
            if done.returncode != 0:
                raise RuntimeError(f"companion px4 apply failed:\n{done.stdout}{done.stderr}")
        if bridge_args is not None:
            say(f"starting the mocap bridge (companion mocap {' '.join(bridge_args)}) ...")
            stack.enter_context(
                managed_process([PY, "-m", "companion", "mocap", *bridge_args], work / "mocap.log")
            )
        say(f"starting the service (companion run --config {config}) ...")
        svc = stack.enter_context(
            managed_process(
                [PY, "-m", "companion", "run", "--config", str(config.resolve())],
                work / "service.log",
                work,
                fifo_priority=service_fifo_priority,
            )
        )
        session = stack.enter_context(
            contextlib.closing(zenoh.open(peer_config(connect=[ports.service_endpoint()])))
        )
        control = stack.enter_context(ControlClient(ports.control))
        ns = load_service_config(config).namespace
        yield ShippedStack(sim, svc, session, control, ns)


def fly_up(f: Flight, altitude_m: float = 1.0) -> None:
    """Wait for READY, take off, wait for FLYING (asserting with the service log)."""
    c = f.client
    assert c.wait_state("ready", 30.0) == "ready", f.log_tail()
    r = c.takeoff(altitude_m)
    assert r is not None and r["accepted"], (r, f.sim.status(), f.log_tail())
    assert c.wait_state("flying", 20.0) == "flying", f.log_tail()
