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

Rate limits (fault row 28, :mod:`companion.io.ratelimit`): before the hand-over, each query
takes a token from its source's bucket (the querier's Zenoh session id from
``query.source_info``, or one shared bucket for queries without it) and from a total one.
A query over the limit is answered right there on Zenoh's thread, never reaching the
loop: a command with ``{"accepted": false, "reason": "rate limited: ..."}``, a status with
the last status the loop built. The clients here (:func:`query_json`) send their session's
id as source info (``get(..., source_info=...)``; Zenoh does not fill it by itself), so
each gets its own bucket.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from companion.io.grammar import MAX_COMMAND_BYTES
from companion.io.ratelimit import ANONYMOUS, SourceLimiter, Verdict

log = logging.getLogger(__name__)

# --- the service side ---------------------------------------------------------------------


def cmd_key(namespace: str) -> str:
    return f"{namespace}/cmd"


def status_key(namespace: str) -> str:
    return f"{namespace}/status"


def query_source(query: zenoh.Query) -> str:
    """The querier's Zenoh session id (``query.source_info.source_id.zid``), or
    :data:`~companion.io.ratelimit.ANONYMOUS` when the query carries no source info."""
    try:
        si = query.source_info
    except Exception:  # an unstable API: absent or failing means anonymous
        return ANONYMOUS
    return ANONYMOUS if si is None else str(si.source_id.zid)


class QueryServer:
    """A queryable whose queries are answered on the asyncio loop.

    ``handler(payload_bytes) -> str`` runs on the loop for each query and returns the JSON
    reply. Payloads above ``max_payload_bytes`` are answered with ``oversize_reply`` without
    copying them. ``served`` and ``dropped`` count queries.

    With a ``limiter`` (module docstring) a query over its limit is answered on Zenoh's
    thread with ``limited_reply(text, verdict)`` (``text``: the payload's first 200 bytes
    as text), or, with ``reuse_last_reply``, with the last reply the handler gave (a
    status); ``on_limited(source, verdict)`` runs on the loop once per episode of a source
    being limited. ``limited`` counts those queries.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        handler: Callable[[bytes], str],
        *,
        max_payload_bytes: int = MAX_COMMAND_BYTES,
        oversize_reply: Callable[[int], str] | None = None,
        limiter: SourceLimiter | None = None,
        limited_reply: Callable[[str, Verdict], str] | None = None,
        reuse_last_reply: bool = False,
        on_limited: Callable[[str, Verdict], None] | None = None,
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
        self.limiter = limiter
        self._limit_lock = threading.Lock()  # Zenoh may call back on several threads
        self._limited_reply = limited_reply
        self._reuse = reuse_last_reply
        self._last_reply: zenoh.ZBytes | None = None  # encoded once, sent many times
        self._on_limited = on_limited
        self.limited = 0

    def limit_stats(self) -> dict[str, Any] | None:
        """The limiter's counts (:meth:`SourceLimiter.stats`), ``None`` without one."""
        if self.limiter is None:
            return None
        with self._limit_lock:
            return self.limiter.stats()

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
        lim = self.limiter
        if lim is not None:
            source = query_source(query)
            with self._limit_lock:
                verdict = lim.allow(source, time.monotonic())
            if not verdict.ok:
                self._answer_limited(query, source, verdict, loop)
                return
        with contextlib.suppress(RuntimeError):  # loop closed during shutdown
            loop.call_soon_threadsafe(self._serve, query)

    def _answer_limited(
        self,
        query: zenoh.Query,
        source: str,
        verdict: Verdict,
        loop: asyncio.AbstractEventLoop,
    ) -> None:  # Zenoh thread: a short reply, nothing for the loop
        try:
            reply: zenoh.ZBytes | str | None = self._last_reply if self._reuse else None
            if reply is None:
                text = ""
                payload = query.payload
                if payload is not None and len(payload) <= self._max:
                    text = payload.to_bytes()[:200].decode("utf-8", "replace").strip()
                reply = (
                    self._limited_reply(text, verdict)
                    if self._limited_reply is not None
                    else json.dumps({"error": "rate limited", "limit": verdict.limit})
                )
            query.reply(query.key_expr, reply)
            self.limited += 1
        except Exception:
            self.dropped += 1
            log.exception("rate-limited reply on %s failed", self.key)
        finally:
            with contextlib.suppress(Exception):
                query.drop()  # type: ignore[no-untyped-call]
        if verdict.first and self._on_limited is not None:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._on_limited, source, verdict)

    def _serve(self, query: zenoh.Query) -> None:  # the loop
        try:
            payload = query.payload
            n = 0 if payload is None else len(payload)
            reply: str | zenoh.ZBytes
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
                if self._reuse:  # kept encoded for the rate-limited answers
                    reply = self._last_reply = zenoh.ZBytes(reply.encode())
            query.reply(query.key_expr, reply)
            self.served += 1
        except Exception:
            self.dropped += 1
            log.exception("query on %s failed", self.key)
        finally:
            with contextlib.suppress(Exception):
                query.drop()  # type: ignore[no-untyped-call]


# --- the client side ----------------------------------------------------------------------


_SOURCE_IDS: dict[int, tuple[str, Any]] = {}  # id(session) -> (its zid, an EntityGlobalId)
_SOURCE_SN = itertools.count(1)


def source_info(session: zenoh.Session, key: str) -> Any:
    """A ``zenoh.SourceInfo`` naming ``session`` (its id, through an entity of it: Zenoh
    builds ``EntityGlobalId`` only for entities), so the service's rate limits count this
    client's queries as its own (:mod:`companion.io.ratelimit`); ``None`` if it cannot be
    made (the query then goes anonymous)."""
    try:
        zid = str(session.zid())
        cached = _SOURCE_IDS.get(id(session))
        if cached is None or cached[0] != zid:  # new session (or a reused id())
            querier = session.declare_querier(key)
            gid = querier.id
            querier.undeclare()  # type: ignore[no-untyped-call]
            if len(_SOURCE_IDS) > 256:
                _SOURCE_IDS.clear()
            cached = _SOURCE_IDS[id(session)] = (zid, gid)
        return zenoh.SourceInfo(cached[1], next(_SOURCE_SN))
    except Exception:
        log.debug("no source info for the query on %s", key, exc_info=True)
        return None


def query_json(
    session: zenoh.Session, key: str, payload: str | None, timeout_s: float
) -> dict[str, Any] | None:
    """The first JSON object replied to ``key`` (``None`` when nobody answers in time); the
    query names this session as its source (:func:`source_info`)."""
    replies = session.get(
        key, payload=payload, timeout=timeout_s, source_info=source_info(session, key)
    )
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
