"""Telemetry and presence over Zenoh.

Keys (``<ns>`` = ``[vehicle] namespace``)::

    <ns>/telemetry   JSON, published at [telemetry] rate_hz (CongestionControl.DROP: a slow
                     network drops telemetry, it never blocks the control loop)
    <ns>/alive       liveliness token, declared while the service runs

Telemetry message: :class:`companion.records.Telemetry` as JSON (world ENU / body FLU, SI
units; ``null`` when unknown), schema ``companion.telemetry/1``; the listener hands its
subscriber the decoded JSON object (:meth:`companion.records.Telemetry.parse` reads it
typed).
"""

from __future__ import annotations

import contextlib
import json
import logging
from collections.abc import Callable
from typing import Any

import zenoh

from companion.io.jsonfmt import dumps
from companion.records import Telemetry

log = logging.getLogger(__name__)


def telemetry_key(namespace: str) -> str:
    return f"{namespace}/telemetry"


def alive_key(namespace: str) -> str:
    return f"{namespace}/alive"


class TelemetryPublisher:
    """Publisher of ``<ns>/telemetry`` plus the ``<ns>/alive`` liveliness token."""

    def __init__(self, session: zenoh.Session, namespace: str) -> None:
        self._session = session
        self.namespace = namespace
        self._publisher: Any = None
        self._token: Any = None
        self.published = 0
        self.errors = 0

    def start(self) -> None:
        self._publisher = self._session.declare_publisher(
            telemetry_key(self.namespace),
            congestion_control=zenoh.CongestionControl.DROP,
            express=True,
        )
        self._token = self._session.liveliness().declare_token(alive_key(self.namespace))

    def publish(self, message: Telemetry) -> None:
        pub = self._publisher
        if pub is None:
            return
        try:
            pub.put(dumps(message.as_dict()))
            self.published += 1
        except Exception:
            self.errors += 1
            if self.errors <= 3:
                log.exception("telemetry publish failed")

    def close(self) -> None:
        pub, self._publisher = self._publisher, None
        tok, self._token = self._token, None
        for obj in (pub, tok):
            if obj is not None:
                with contextlib.suppress(Exception):
                    obj.undeclare()


class TelemetryListener:
    """Subscriber for ``<ns>/telemetry`` of one or more namespaces (``*`` for all), for the
    monitor and tests. ``on_message(namespace, message)`` runs on Zenoh's thread."""

    def __init__(
        self,
        session: zenoh.Session,
        namespaces: list[str],
        on_message: Callable[[str, dict[str, Any]], None],
    ) -> None:
        self._subs: list[Any] = []
        self._on = on_message
        for ns in namespaces or ["*"]:
            self._subs.append(session.declare_subscriber(telemetry_key(ns), self._cb))
        self.bad = 0

    def _cb(self, sample: zenoh.Sample) -> None:
        try:
            msg = json.loads(sample.payload.to_bytes().decode())
            if not isinstance(msg, dict):
                raise ValueError("not an object")
            key = str(sample.key_expr)
            ns = key[: -len("/telemetry")] if key.endswith("/telemetry") else key
            self._on(ns, msg)
        except Exception:
            self.bad += 1

    def close(self) -> None:
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()
        self._subs.clear()


def alive_namespaces(session: zenoh.Session, timeout_s: float = 1.0) -> list[str]:
    """Namespaces whose ``<ns>/alive`` token is declared now (liveliness query)."""
    out = []
    for reply in session.liveliness().get("**/alive", timeout=timeout_s):
        ok = getattr(reply, "ok", None)
        if ok is not None:
            key = str(ok.key_expr)
            out.append(key[: -len("/alive")] if key.endswith("/alive") else key)
    return sorted(set(out))
