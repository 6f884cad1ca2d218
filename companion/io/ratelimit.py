"""Rate limits (pure): for the service's queries, token buckets per source and one over all;
for a stream thinned to a rate, :class:`Decimator` (the mocap poses forwarded to PX4).

Fault row 28: a ground station floods ``<ns>/cmd`` at 1 kHz. Each query costs the event loop
a parse, a decision, an event and a flight-log record (a status query: building and
encoding the whole status); unlimited, a flood takes the control loop's time. So every
query passes a :class:`SourceLimiter` on Zenoh's thread *before* it reaches the loop
(:class:`companion.io.commands.QueryServer`), and one over the limit is answered there at
once, without touching the loop.

Sources: the Zenoh session id of the querier, from the query's source info
(``zenoh.Query.source_info``, unstable in zenoh-python 1.10). Zenoh fills it only when the
querier passes ``source_info=`` to ``get`` (measured here: a plain ``session.get`` arrives
with ``source_info`` ``None``), so the project's clients
(:func:`companion.io.commands.query_json`) identify themselves, and every query without
it shares one bucket, :data:`ANONYMOUS`. A flood from one session (or from anonymous tools)
then leaves another client's commands alone. Source info is the querier's word, not an
authenticated identity: a client that forges a new id per query gets a fresh bucket each
time, which only the total bucket bounds (the loop is protected, fairness is lost).
Authentication and access control (Zenoh's ``access_control``, the security section) decide
*who* may query at all.

Times are arguments (the monotonic clock, s); the caller serialises the calls (Zenoh may
run callbacks on several threads: :class:`~companion.io.commands.QueryServer` holds a lock).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

#: the source of queries that carry no Zenoh source info
ANONYMOUS = "anonymous"
#: a source limited again after this long without a rejection starts a new episode
#: (:attr:`Verdict.first`: the caller logs one event per episode, not one per query)
EPISODE_QUIET_S = 1.0


class TokenBucket:
    """``burst`` tokens, refilled at ``rate_hz``; each allowed query takes one."""

    def __init__(self, rate_hz: float, burst: float, now_s: float) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0 and burst >= 1.0):
            raise ValueError(f"token bucket: rate {rate_hz!r}/s and burst {burst!r} (>= 1)")
        self.rate_hz = float(rate_hz)
        self.burst = float(burst)
        self.tokens = float(burst)
        self._t_s = now_s

    def _refill(self, now_s: float) -> None:
        dt = now_s - self._t_s
        if dt > 0.0:  # a clock that went back (it cannot: monotonic) refills nothing
            self.tokens = min(self.burst, self.tokens + dt * self.rate_hz)
            self._t_s = now_s

    def take(self, now_s: float) -> bool:
        """Take a token if there is one."""
        self._refill(now_s)
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False

    def give_back(self) -> None:
        """Return the token just taken (the query was refused further on)."""
        self.tokens = min(self.burst, self.tokens + 1.0)


@dataclass(frozen=True, slots=True)
class Verdict:
    """What :meth:`SourceLimiter.allow` decided: ``ok``; else ``limit`` (``"source"`` or
    ``"total"``) and whether this rejection starts an episode for the source (``first``)."""

    ok: bool
    limit: str = ""
    first: bool = False


@dataclass
class _Source:
    bucket: TokenBucket
    allowed: int = 0
    limited: int = 0
    last_limited_s: float = -math.inf


class SourceLimiter:
    """Per-source buckets (``rate_hz``, ``burst``) and a total one (``total_rate_hz``,
    ``total_burst``) that every allowed query also draws from. At most ``max_sources``
    sources are tracked; the least recently seen is forgotten (its counts go to
    ``forgotten``), so forged ids cannot grow memory."""

    def __init__(
        self,
        rate_hz: float,
        burst: int,
        total_rate_hz: float,
        total_burst: int,
        max_sources: int = 64,
        now_s: float = 0.0,
    ) -> None:
        if max_sources < 1:
            raise ValueError(f"max_sources {max_sources} must be >= 1")
        TokenBucket(rate_hz, burst, now_s)  # check the per-source limits once
        self.rate_hz = rate_hz
        self.burst = burst
        self.max_sources = max_sources
        self.total = TokenBucket(total_rate_hz, total_burst, now_s)
        self._sources: OrderedDict[str, _Source] = OrderedDict()
        self.allowed = 0
        self.limited = 0
        self.limited_by_total = 0
        self.forgotten = 0  # sources dropped from the table

    def allow(self, source: str, now_s: float) -> Verdict:
        """Whether a query from ``source`` at ``now_s`` may go on to the loop."""
        src = self._sources.get(source)
        if src is None:
            src = _Source(TokenBucket(self.rate_hz, self.burst, now_s))
            self._sources[source] = src
            if len(self._sources) > self.max_sources:
                self._sources.popitem(last=False)
                self.forgotten += 1
        else:
            self._sources.move_to_end(source)
        if src.bucket.take(now_s):
            if self.total.take(now_s):
                src.allowed += 1
                self.allowed += 1
                return Verdict(True)
            src.bucket.give_back()  # refused by the total: the source keeps its token
            limit = "total"
            self.limited_by_total += 1
        else:
            limit = "source"
        first = now_s - src.last_limited_s > EPISODE_QUIET_S
        src.last_limited_s = now_s
        src.limited += 1
        self.limited += 1
        return Verdict(False, limit, first)

    def stats(self, top: int = 8) -> dict[str, object]:
        """Counts for the status: totals and the ``top`` sources by rejections."""
        busiest = sorted(self._sources.items(), key=lambda kv: -kv[1].limited)[:top]
        return {
            "allowed": self.allowed,
            "limited": self.limited,
            "limited_by_total": self.limited_by_total,
            "sources_tracked": len(self._sources),
            "sources_forgotten": self.forgotten,
            "sources": {k: {"allowed": v.allowed, "limited": v.limited} for k, v in busiest},
        }


class Decimator:
    """A stream thinned to at most ``max_hz`` on average, by the samples' own stamps:
    :meth:`due` says whether the sample at ``t_s`` goes on. Credit-based, so 120 Hz thinned
    to 50 Hz passes 2 or 3 of every 5 samples (50 Hz on average), not every third (40 Hz)
    as a minimum spacing would; a gap longer than a period restarts the schedule (no burst
    after a pause); stamps going back restart it too. ``max_hz <= 0``: every sample.

    The mocap poses forwarded to PX4 (``[mavlink] mocap_forward_max_hz``): PX4's guide asks
    for external vision between 30 and 50 Hz (docs.px4.io, "Using Vision or Motion Capture
    Systems for Position Estimation"), and EKF2 drops samples that come closer than its
    buffer's minimum observation interval (``EstimatorInterface::setExtVisionData``,
    ``_min_obs_interval_us``, src/modules/ekf2/EKF/estimator_interface.cpp, v1.15): the
    rest of a 120 Hz stream only costs the companion's CPU and the link.
    """

    def __init__(self, max_hz: float) -> None:
        self.period_s = 1.0 / max_hz if max_hz > 0.0 else 0.0
        self._next_s = -math.inf
        self.passed = 0
        self.thinned = 0

    def due(self, t_s: float) -> bool:
        p = self.period_s
        if p == 0.0:
            self.passed += 1
            return True
        # within a small tolerance of the schedule (stamps jitter around the mocap period)
        if t_s < self._next_s - 0.1 * p:
            if t_s < self._next_s - 2.0 * p:  # the stamps went back: start again
                self._next_s = t_s + p
                self.passed += 1
                return True
            self.thinned += 1
            return False
        # the schedule goes on by whole periods; late by more than a quarter period (a gap,
        # a slow stream), it goes on from this sample instead (no burst to catch up)
        self._next_s = max(self._next_s, t_s - 0.25 * p) + p
        self.passed += 1
        return True
