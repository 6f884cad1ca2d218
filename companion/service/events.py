"""The service's event list (pure): what happened, newest last, for ``status`` and the log.

Every part of the service reports through one :class:`EventLog`: state changes, command
decisions, failsafes, PX4's status texts. It keeps the last :data:`EventLog.KEEP` entries
(``status`` shows the last 20) and hands each one to ``sink(kind, text, t_s)`` (the
service's Python logger and flight log); no I/O of its own.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from typing import Any

#: kinds logged as warnings, and the kinds telemetry's ``safety.last_event`` shows
WARNING_KINDS = frozenset(
    {"task_failed", "command_failed", "failsafe", "vehicle_failsafe", "error", "overload"}
)
SAFETY_KINDS = frozenset({"safety", "failsafe", "watchdog", "vehicle_failsafe", "overload"})


class EventLog:
    """A bounded list of ``{"t_s", "kind", "text"}`` records."""

    KEEP = 200

    def __init__(self, sink: Callable[[str, str, float], None] | None = None) -> None:
        self._events: deque[dict[str, Any]] = deque(maxlen=self.KEEP)
        self.sink = sink

    def add(self, kind: str, text: str, t_s: float, *, sink: bool = True) -> None:
        """Record one event; ``sink=False`` records it without handing it on (the caller
        logs it in its own form, e.g. a state change)."""
        self._events.append({"t_s": t_s, "kind": kind, "text": text})
        if sink and self.sink is not None:
            self.sink(kind, text, t_s)

    def last(self, n: int) -> list[dict[str, Any]]:
        return list(self._events)[-n:]

    def last_text(self, kinds: frozenset[str]) -> str:
        """The newest event of one of ``kinds`` ("" when there is none)."""
        return next((e["text"] for e in reversed(self._events) if e["kind"] in kinds), "")

    def texts(self) -> list[str]:
        return [e["text"] for e in self._events]

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return iter(self._events)

    def __len__(self) -> int:
        return len(self._events)
