"""The simulator's control channel: JSON lines over TCP on 127.0.0.1 (``python -m sim run``).

One request per line, one reply per line, on a connection kept as long as the client
likes (``python -m sim fault`` sends one; the test harness keeps one open)::

    -> {"op": "drop_link", "duration_s": 0.5}
    <- {"ok": true, "result": null}
    -> {"op": "mocap_gap", "duration_s": 1.0}
    -> {"op": "status"}
    <- {"ok": true, "result": {"armed": false, "mode": "Hold", ..., "truth": {...}, "mocap": {...}}}

The operations (:data:`OPS`) are the fault hooks and queries of the simulated autopilot
(:class:`sim.autopilot.runner.Autopilot`: link faults, reboot, motors, wind, pushes,
payload, mode refusals, PX4 parameters, the setpoint and mode logs) and of the mocap
publisher (:class:`sim.mocap.MocapPublisher`: gaps, freezes, jumps, bad values, extra
latency, a wrong frame, its publish log), ``status`` (the autopilot's status, the true
state and the time it belongs to, the publisher's counters) and ``ops`` (this table).
TCP, not UDP: a setpoint log of a long flight does not fit a datagram.

Light on purpose (no numpy, no pymavlink): ``python -m sim fault`` starts fast.
"""

from __future__ import annotations

import contextlib
import json
import socket
import threading
from collections.abc import Callable
from typing import Any

#: op -> (which part, its method, the argument names it takes)
OPS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    # the autopilot (sim.autopilot.runner.Autopilot)
    "drop_link": ("autopilot", "drop_link", ("duration_s", "direction")),
    "delay_link": ("autopilot", "delay_link", ("duration_s", "delay_s", "direction")),
    "set_packet_loss": ("autopilot", "set_packet_loss", ("probability", "direction")),
    "set_jitter": ("autopilot", "set_jitter", ("max_s", "direction")),
    "stop_heartbeats": ("autopilot", "stop_heartbeats", ("duration_s",)),
    "resume_heartbeats": ("autopilot", "resume_heartbeats", ()),
    "clear_faults": ("autopilot", "clear_faults", ()),
    "restart": ("autopilot", "restart", ("downtime_s",)),
    "fail_motor": ("autopilot", "fail_motor", ("motor_number", "efficiency")),
    "restore_motors": ("autopilot", "restore_motors", ()),
    "set_wind": ("autopilot", "set_wind", ("wind_enu_m_s",)),
    "gust": ("autopilot", "gust", ("wind_enu_m_s", "duration_s")),
    "push": ("autopilot", "push", ("force_enu_N", "duration_s")),
    "set_payload": ("autopilot", "set_payload", ("mass_kg", "position_flu_m")),
    "refuse_mode": ("autopilot", "refuse_mode", ("mode", "count")),
    "setpoint_log": ("autopilot", "setpoint_log", ("since_s", "until_s")),
    "mode_log": ("autopilot", "mode_log", ("since_s",)),
    "nonfinite_rx": ("autopilot", "nonfinite_rx", ()),
    "set_param": ("autopilot", "set_param", ("name", "value")),
    # bad data in the telemetry (fault row 26): stream, kind, duration_s[, offset_s]
    "bad_telemetry": (
        "autopilot",
        "corrupt_telemetry",
        ("stream", "kind", "duration_s", "offset_s"),
    ),
    "telemetry_corrupted": ("autopilot", "telemetry_corrupted", ()),
    "get_param": ("autopilot", "get_param", ("name",)),
    # the mocap publisher (sim.mocap.MocapPublisher)
    "mocap_gap": ("mocap", "inject_gap", ("duration_s",)),
    "mocap_freeze": ("mocap", "inject_freeze", ("duration_s",)),
    "mocap_jump": ("mocap", "inject_jump", ("offset_enu_m", "duration_s")),
    "mocap_non_finite": ("mocap", "inject_non_finite", ("duration_s",)),
    "mocap_infinite": ("mocap", "inject_infinite", ("duration_s",)),
    "mocap_bad_quaternion": ("mocap", "inject_bad_quaternion", ("duration_s", "scale")),
    "mocap_latency": ("mocap", "set_extra_latency", ("latency_s",)),
    "mocap_wrong_frame": ("mocap", "set_wrong_frame", ("frame",)),
    "mocap_clear": ("mocap", "clear_faults", ()),
    "mocap_publish_log": ("mocap", "publish_log", ("since_s", "until_s")),
    # the simulator
    "status": ("sim", "status", ()),
    "ops": ("sim", "ops", ()),
}

#: arguments that are vectors (JSON lists) but taken as tuples of floats
_VECTORS = {"wind_enu_m_s", "force_enu_N", "position_flu_m", "offset_enu_m"}


class ControlError(RuntimeError):
    """The simulator refused a request (its reply's ``error``), or did not answer."""


def dispatch(parts: dict[str, Any], request: dict[str, Any]) -> dict[str, Any]:
    """Answer one request with the methods of ``parts`` (``"autopilot"``, ``"mocap"``,
    ``"sim"``: objects with the methods :data:`OPS` names); never raises."""
    try:
        if not isinstance(request, dict):
            raise ValueError("a request is a JSON object")
        req = dict(request)
        op = req.pop("op", None)
        if op not in OPS:
            raise ValueError(f"unknown op {op!r}; ops: {sorted(OPS)}")
        target, method, names = OPS[op]
        unknown = set(req) - set(names)
        if unknown:
            raise ValueError(f"{op}: unknown arguments {sorted(unknown)}; it takes {list(names)}")
        part = parts.get(target)
        if part is None:
            raise ValueError(f"{op}: this simulator runs no {target}")
        for key in _VECTORS & set(req):
            req[key] = tuple(float(x) for x in req[key])
        return {"ok": True, "result": getattr(part, method)(**req)}
    except Exception as exc:
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}"}


class ControlServer:
    """Serves :func:`dispatch` on ``127.0.0.1:port`` (one thread per connection)."""

    def __init__(self, parts: dict[str, Any], port: int) -> None:
        self._parts = parts
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._sock.bind(("127.0.0.1", port))
            self._sock.listen(8)
            self._sock.settimeout(0.2)
        except OSError:
            self._sock.close()
            raise
        self.port = int(self._sock.getsockname()[1])
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._accept, name="sim.control", daemon=True)
        self._conns: set[socket.socket] = set()
        self._lock = threading.Lock()

    def start(self) -> ControlServer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self._sock.close()
        with self._lock:
            for c in self._conns:
                with contextlib.suppress(OSError):
                    c.shutdown(socket.SHUT_RDWR)
                c.close()
            self._conns.clear()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with self._lock:
                self._conns.add(conn)
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        try:
            with conn, conn.makefile("rwb") as f:
                for line in f:
                    if self._stop.is_set():
                        return
                    try:
                        request = json.loads(line)
                    except json.JSONDecodeError as exc:
                        reply: dict[str, Any] = {"ok": False, "error": f"not JSON: {exc}"}
                    else:
                        reply = dispatch(self._parts, request)
                    f.write(json.dumps(reply, default=str).encode() + b"\n")
                    f.flush()
        except OSError:
            pass
        finally:
            with self._lock:
                self._conns.discard(conn)


class ControlClient:
    """A connection to a simulator's control channel; :meth:`call` is thread-safe and
    reconnects after a failure."""

    def __init__(self, port: int, timeout_s: float = 10.0) -> None:
        self.port = port
        self.timeout_s = timeout_s
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._file: Any = None

    def request(self, request: dict[str, Any]) -> dict[str, Any]:
        """One request, its whole reply (``{"ok": ..., "result" | "error": ...}``)."""
        data = json.dumps(request).encode() + b"\n"
        with self._lock:
            try:
                if self._file is None:
                    self._connect()
                self._file.write(data)
                self._file.flush()
                line = self._file.readline()
            except OSError as exc:
                self._close()
                raise ControlError(f"no answer on 127.0.0.1:{self.port}: {exc}") from None
            if not line:
                self._close()
                raise ControlError(f"the simulator on 127.0.0.1:{self.port} closed the channel")
        reply = json.loads(line)
        if not isinstance(reply, dict):
            raise ControlError(f"bad reply: {reply!r}")
        return reply

    def call(self, op: str, **kwargs: Any) -> Any:
        """``op`` with keyword arguments; its result, or :class:`ControlError`."""
        reply = self.request({"op": op, **kwargs})
        if not reply.get("ok"):
            raise ControlError(f"{op}: {reply.get('error')}")
        return reply.get("result")

    def _connect(self) -> None:
        sock = socket.create_connection(("127.0.0.1", self.port), timeout=self.timeout_s)
        self._sock, self._file = sock, sock.makefile("rwb")

    def _close(self) -> None:
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()
        if self._sock is not None:
            self._sock.close()
        self._sock = self._file = None

    def close(self) -> None:
        with self._lock:
            self._close()

    def __enter__(self) -> ControlClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def parts(autopilot: Any, publisher: Any, status: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """The ``parts`` of :func:`dispatch` for a running simulator."""
    sim = _Sim(status)
    return {"autopilot": autopilot, "mocap": publisher, "sim": sim}


class _Sim:
    def __init__(self, status: Callable[[], dict[str, Any]]) -> None:
        self.status = status

    @staticmethod
    def ops() -> dict[str, list[str]]:
        return {op: list(names) for op, (_, _, names) in OPS.items()}
