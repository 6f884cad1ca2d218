"""Commands over Zenoh: the text grammar (pure), the service's queryables, and a client.

Keys (``<ns>`` is the vehicle namespace, ``[vehicle] namespace``)::

    <ns>/cmd      queryable: payload = one command line (UTF-8 text), reply = JSON
    <ns>/status   queryable: no payload, reply = JSON status (see companion.service.runtime)

Command lines (world ENU, metres; angles in degrees, ENU: counter-clockwise from east)::

    takeoff [ALT_M]                     arm, start offboard, climb ALT_M
                                        (default mission.takeoff_altitude_m)
    goto X Y Z [YAW_DEG]                fly to (X, Y, Z) and hold there
    hover                               hold the current position (cancels a path); takes over
                                        a vehicle found armed at start-up
    path name=figure8 [speed=M_S] [duration=S] [center=X,Y,Z] [yaw=DEG]
                                        fly to the path's start, then follow it (PAPER.md eq. (40))
    land                                descend in offboard and disarm (PX4 Land outside offboard)
    abort                               PX4 Hold now, PX4 Land after safety.hold_before_land_s
    kill                                stop the motors at once (also in the air)
    debug-stall S                       test hook: block the control loop S seconds ([debug])
    debug-raise                         test hook: raise inside the control task ([debug])
    debug-planner KIND N                test hook: the next N planner solves fail, KIND =
                                        fail | nan | infeasible ([debug])

Reply (JSON object)::

    {"accepted": true|false, "reason": "...", "command": "goto 1 0 1.5", "state": "flying"}

``reason`` is "" or a note when accepted (e.g. "clamped to the fence"), the cause when
rejected. A command is accepted when the state machine (companion.service.lifecycle) and
the safety checks allow it; what follows (arming, reaching a point) is reported in
telemetry and status, not in the reply.

Zenoh callbacks run on a binding thread: :class:`QueryServer` only hands each query to the
asyncio loop (``call_soon_threadsafe``); the loop decides and replies (``query.reply`` does
not block), so a slow or malicious client never blocks the loop or Zenoh's thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

log = logging.getLogger(__name__)

#: commands longer than this (bytes) are rejected before decoding
MAX_COMMAND_BYTES = 1024

VERBS = (
    "takeoff",
    "goto",
    "hover",
    "path",
    "land",
    "abort",
    "kill",
    "debug-stall",
    "debug-raise",
    "debug-planner",
)
PATH_NAMES = ("figure8",)
_PATH_KEYS = {"name", "speed", "duration", "center", "yaw"}


class CommandError(ValueError):
    """A command line that does not parse (the reply's reason is the message)."""


@dataclass(frozen=True, slots=True)
class Command:
    """One parsed command. Positions world ENU (m), yaw ENU (rad), times (s)."""

    verb: str
    text: str
    altitude_m: float | None = None  # takeoff
    p_enu_m: tuple[float, float, float] | None = None  # goto
    yaw_enu_rad: float | None = None  # goto, path
    path_name: str | None = None
    speed_m_s: float | None = None
    duration_s: float | None = None  # path, debug-stall
    center_enu_m: tuple[float, float, float] | None = None
    extra: dict[str, str] = field(default_factory=dict)


def _number(word: str, what: str) -> float:
    try:
        x = float(word)
    except ValueError:
        raise CommandError(f"{what} {word!r} is not a number") from None
    if not math.isfinite(x):
        raise CommandError(f"{what} {word!r} is not finite")
    return x


def _nargs(verb: str, args: list[str], lo: int, hi: int, usage: str) -> None:
    if not lo <= len(args) <= hi:
        raise CommandError(f"{verb} takes {usage} (got {len(args)} arguments)")


def parse_command(text: str) -> Command:
    """Parse one command line (see the module docstring); raises :class:`CommandError`."""
    if not isinstance(text, str):
        raise CommandError("a command is a text line")
    line = text.strip()
    if not line:
        raise CommandError("empty command")
    words = line.split()
    verb, args = words[0].lower(), words[1:]
    if verb not in VERBS:
        raise CommandError(f"unknown command {verb!r}; commands: {', '.join(VERBS)}")
    if verb == "takeoff":
        _nargs(verb, args, 0, 1, "[ALT_M]")
        alt = _number(args[0], "altitude") if args else None
        if alt is not None and alt <= 0.0:
            raise CommandError(f"altitude {alt} m must be > 0")
        return Command(verb, line, altitude_m=alt)
    if verb == "goto":
        _nargs(verb, args, 3, 4, "X Y Z [YAW_DEG]")
        x, y, z = (_number(a, "coordinate") for a in args[:3])
        yaw = math.radians(_number(args[3], "yaw")) if len(args) == 4 else None
        return Command(verb, line, p_enu_m=(x, y, z), yaw_enu_rad=yaw)
    if verb == "path":
        return _parse_path(line, args)
    if verb == "debug-stall":
        _nargs(verb, args, 1, 1, "S")
        s = _number(args[0], "duration")
        if not 0.0 < s <= 30.0:
            raise CommandError(f"stall {s} s must be in (0, 30]")
        return Command(verb, line, duration_s=s)
    if verb == "debug-planner":
        _nargs(verb, args, 2, 2, "KIND N")
        kind = args[0].lower()
        if kind not in ("fail", "nan", "infeasible"):
            raise CommandError(f"planner fault {kind!r} is not fail, nan or infeasible")
        n = _number(args[1], "count")
        if n != int(n) or not 1 <= n <= 1000:
            raise CommandError(f"count {args[1]!r} must be a whole number in 1..1000")
        return Command(verb, line, extra={"kind": kind, "count": str(int(n))})
    _nargs(verb, args, 0, 0, "no arguments")
    return Command(verb, line)


def _parse_path(line: str, args: list[str]) -> Command:
    kv: dict[str, str] = {}
    for i, a in enumerate(args):
        if "=" not in a:
            if i == 0 and "name" not in kv:
                kv["name"] = a  # `path figure8 speed=1.2`
                continue
            raise CommandError(f"path argument {a!r} is not KEY=VALUE")
        k, _, v = a.partition("=")
        k = k.lower()
        if k not in _PATH_KEYS:
            raise CommandError(f"unknown path parameter {k!r}; parameters: {sorted(_PATH_KEYS)}")
        if k in kv:
            raise CommandError(f"path parameter {k!r} given twice")
        kv[k] = v
    name = kv.get("name", "").lower()
    if not name:
        raise CommandError("path needs name=... (e.g. path name=figure8 speed=1.2 duration=24)")
    if name not in PATH_NAMES:
        raise CommandError(f"unknown path {name!r}; paths: {', '.join(PATH_NAMES)}")
    speed = _number(kv["speed"], "speed") if "speed" in kv else None
    if speed is not None and speed <= 0.0:
        raise CommandError(f"speed {speed} m/s must be > 0")
    duration = _number(kv["duration"], "duration") if "duration" in kv else None
    if duration is not None and duration <= 0.0:
        raise CommandError(f"duration {duration} s must be > 0")
    center = None
    if "center" in kv:
        parts = kv["center"].split(",")
        if len(parts) != 3:
            raise CommandError(f"center {kv['center']!r} must be X,Y,Z")
        cx, cy, cz = (_number(p, "center coordinate") for p in parts)
        center = (cx, cy, cz)
    yaw = math.radians(_number(kv["yaw"], "yaw")) if "yaw" in kv else None
    return Command(
        "path",
        line,
        path_name=name,
        speed_m_s=speed,
        duration_s=duration,
        center_enu_m=center,
        yaw_enu_rad=yaw,
    )


@dataclass(frozen=True, slots=True)
class CommandReply:
    accepted: bool
    reason: str = ""
    command: str = ""
    state: str = ""

    def to_json(self) -> str:
        return json.dumps(
            {
                "accepted": self.accepted,
                "reason": self.reason,
                "command": self.command,
                "state": self.state,
            }
        )


# --- the service side ---------------------------------------------------------------------


def cmd_key(namespace: str) -> str:
    return f"{namespace}/cmd"


def status_key(namespace: str) -> str:
    return f"{namespace}/status"


class QueryServer:
    """A queryable whose queries are answered on the asyncio loop.

    ``handler(payload_bytes) -> str`` runs on the loop for each query and returns the JSON
    reply. Payloads above ``max_payload_bytes`` are answered with ``oversize_reply`` without
    copying them. ``served`` and ``dropped`` count queries.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        handler: Callable[[bytes], str],
        *,
        max_payload_bytes: int = MAX_COMMAND_BYTES,
        oversize_reply: Callable[[int], str] | None = None,
    ) -> None:
        self._session = session
        self.key = key
        self._handler = handler
        self._max = max_payload_bytes
        self._oversize = oversize_reply
        self._loop: asyncio.AbstractEventLoop | None = None
        self._queryable: Any = None
        self.served = 0
        self.dropped = 0

    def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._queryable = self._session.declare_queryable(self.key, self._on_query)

    def close(self) -> None:
        q, self._queryable = self._queryable, None
        if q is not None:
            with contextlib.suppress(Exception):
                q.undeclare()

    def _on_query(self, query: zenoh.Query) -> None:  # Zenoh thread: hand over, no work
        loop = self._loop
        if loop is None:
            return
        with contextlib.suppress(RuntimeError):  # loop closed during shutdown
            loop.call_soon_threadsafe(self._serve, query)

    def _serve(self, query: zenoh.Query) -> None:  # the loop
        try:
            payload = query.payload
            n = 0 if payload is None else len(payload)
            if n > self._max:
                self.dropped += 1
                reply = (
                    self._oversize(n)
                    if self._oversize is not None
                    else json.dumps({"error": f"payload of {n} bytes > {self._max}"})
                )
            else:
                data = b"" if payload is None else payload.to_bytes()
                reply = self._handler(data)
            query.reply(query.key_expr, reply)
            self.served += 1
        except Exception:
            self.dropped += 1
            log.exception("query on %s failed", self.key)
        finally:
            with contextlib.suppress(Exception):
                query.drop()  # type: ignore[no-untyped-call]


# --- the client side ----------------------------------------------------------------------


def query_json(
    session: zenoh.Session, key: str, payload: str | None, timeout_s: float
) -> dict[str, Any] | None:
    """The first JSON object replied to ``key`` (``None`` when nobody answers in time)."""
    replies = session.get(key, payload=payload, timeout=timeout_s)
    for reply in replies:
        ok = getattr(reply, "ok", None)
        if ok is None:
            continue
        try:
            obj = json.loads(ok.payload.to_bytes().decode())
        except (ValueError, UnicodeDecodeError):
            continue
        if isinstance(obj, dict):
            return obj
    return None


def send_command(
    session: zenoh.Session, namespace: str, line: str, timeout_s: float = 5.0
) -> dict[str, Any] | None:
    """Send one command line to ``<namespace>/cmd``; the reply object or ``None``."""
    return query_json(session, cmd_key(namespace), line, timeout_s)


def get_status(
    session: zenoh.Session, namespace: str, timeout_s: float = 3.0
) -> dict[str, Any] | None:
    return query_json(session, status_key(namespace), None, timeout_s)


def takeoff_when_ready(
    session: zenoh.Session,
    namespace: str,
    altitude_m: float,
    timeout_s: float = 20.0,
    poll_s: float = 0.2,
) -> dict[str, Any] | None:
    """``takeoff``, asked again while the service refuses it for a pre-arm check, as an
    operator would: a check can fail for a moment (an input late on a loaded machine) while
    the service is READY. Between tries it waits until the status shows no failing pre-arm
    check. Any other refusal, an acceptance or ``timeout_s`` ends it; returns the last
    reply (``None`` if the service never answered), whose reason names the failing checks.
    """
    end = time.monotonic() + timeout_s
    reply: dict[str, Any] | None = None
    while True:
        reply = send_command(session, namespace, f"takeoff {altitude_m:g}")
        if reply is not None and (
            reply.get("accepted") or "pre-arm" not in str(reply.get("reason", ""))
        ):
            return reply
        while time.monotonic() < end:  # until the checks pass again
            st = get_status(session, namespace)
            if st is not None and st.get("state") == "ready" and not st.get("prearm"):
                break
            time.sleep(poll_s)
        if time.monotonic() >= end:
            return reply
