"""Commands over Zenoh: the service's queryables and a client.

Keys (``<ns>`` is the vehicle namespace, ``[vehicle] namespace``)::

    <ns>/cmd      queryable: payload = one command line (UTF-8 text), reply = JSON
    <ns>/status   queryable: no payload, reply = JSON status (see companion.service.status)

The command lines and the reply are in :mod:`companion.io.grammar`. A command is accepted
when the state machine (companion.service.lifecycle) and the safety checks allow it
(companion.service.commands); what follows (arming, reaching a point) is reported in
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
import time
from collections.abc import Callable
from typing import Any

import zenoh

from companion.io.grammar import MAX_COMMAND_BYTES

log = logging.getLogger(__name__)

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
