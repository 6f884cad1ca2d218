"""The command grammar (pure): one text line -> :class:`Command`, and the JSON reply.

Command lines (world ENU, metres; angles in degrees, ENU: counter-clockwise from east)::

    takeoff [ALT_M]                     arm, start offboard, climb ALT_M
                                        (default mission.takeoff_altitude_m)
    goto X Y Z [YAW_DEG]                fly to (X, Y, Z) and hold there
    hover                               hold the current position (cancels a path); takes over
                                        a vehicle found armed at start-up
    path name=figure8 [speed=M_S] [duration=S] [center=X,Y,Z] [yaw=DEG]
                                        fly to the path's start, then follow it
                                        (docs/paper.md eq. (40))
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
rejected. Transport: :mod:`companion.io.commands` (Zenoh queries); decisions:
:mod:`companion.service.commands`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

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
