"""Fault row 28's parts: the token buckets (:mod:`companion.io.ratelimit`, pure) and the
query server's rate-limited answers over real Zenoh sessions on loopback
(:class:`companion.io.commands.QueryServer`, :func:`companion.io.commands.query_json`)."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest
import zenoh

from companion.io.commands import QueryServer, query_json
from companion.io.grammar import CommandReply
from companion.io.ratelimit import ANONYMOUS, Decimator, SourceLimiter, TokenBucket, Verdict
from companion.io.zenoh_session import free_tcp_port, peer_config, tcp_endpoint

unit = pytest.mark.unit


@unit
def test_bucket_allows_its_burst_then_its_rate() -> None:
    b = TokenBucket(rate_hz=20.0, burst=40, now_s=0.0)
    assert sum(b.take(0.0) for _ in range(100)) == 40
    # one second later: 20 more, not 40 (the rate), and never more than the burst
    assert sum(b.take(1.0) for _ in range(100)) == 20
    assert sum(b.take(100.0) for _ in range(100)) == 40
    assert not b.take(100.0)
    assert b.take(100.06)  # 1 token per 50 ms


@unit
def test_bucket_at_1_khz_passes_the_configured_rate() -> None:
    b = TokenBucket(rate_hz=20.0, burst=40, now_s=0.0)
    passed = sum(b.take(k * 1e-3) for k in range(10_000))  # 10 s at 1 kHz
    assert passed == pytest.approx(40 + 20 * 10, abs=1)


@unit
@pytest.mark.parametrize(("rate", "burst"), [(0.0, 10), (-1.0, 10), (float("nan"), 10), (5, 0.5)])
def test_bucket_refuses_nonsense_limits(rate: float, burst: float) -> None:
    with pytest.raises(ValueError, match="token bucket"):
        TokenBucket(rate, burst, 0.0)


@unit
def test_a_flooding_source_does_not_take_another_sources_tokens() -> None:
    lim = SourceLimiter(20.0, 40, total_rate_hz=100.0, total_burst=200)
    flood = [lim.allow(ANONYMOUS, k * 1e-3) for k in range(3000)]  # 3 s at 1 kHz
    assert sum(v.ok for v in flood) == pytest.approx(40 + 20 * 3, abs=1)
    # the first rejection starts an episode; the rest of the flood belongs to it
    assert sum(v.first for v in flood) == 1 and flood[40].first
    assert {v.limit for v in flood if not v.ok} == {"source"}
    assert all(lim.allow("legit", 3.0 + 0.1 * k).ok for k in range(10))
    st = lim.stats()
    assert st["sources"][ANONYMOUS]["limited"] == 3000 - sum(v.ok for v in flood)  # type: ignore[index]
    assert st["sources"]["legit"] == {"allowed": 10, "limited": 0}  # type: ignore[index]


@unit
def test_the_total_bucket_bounds_forged_sources_and_the_table_stays_bounded() -> None:
    lim = SourceLimiter(20.0, 40, total_rate_hz=100.0, total_burst=200, max_sources=64)
    # a fresh (forged) source id per query: each has a full bucket, the total does not
    out = [lim.allow(f"forged-{k}", k * 1e-3) for k in range(2000)]  # 2 s at 1 kHz
    assert sum(v.ok for v in out) == pytest.approx(200 + 100 * 2, abs=2)
    assert {v.limit for v in out if not v.ok} == {"total"}
    st = lim.stats()
    assert st["sources_tracked"] == 64 and st["sources_forgotten"] == 2000 - 64
    assert st["limited_by_total"] == st["limited"]


@unit
def test_a_new_episode_starts_after_a_quiet_second() -> None:
    lim = SourceLimiter(1.0, 1, total_rate_hz=100.0, total_burst=100)
    assert lim.allow("a", 0.0).ok
    assert lim.allow("a", 0.1).first
    assert not lim.allow("a", 0.5).first  # still limited, same episode
    assert lim.allow("a", 1.6).ok  # a token again (1/s)
    v = lim.allow("a", 1.7)
    assert not v.ok and v.first  # limited again after > 1 s without a rejection


# --- over Zenoh (real sessions on loopback) ------------------------------------------------


def _cmd_reply(text: str, v: Verdict) -> str:
    return CommandReply(False, f"rate limited ({v.limit})", text, "flying").to_json()


@pytest.mark.integration
def test_limited_queries_are_answered_on_zenohs_thread_and_clients_are_told_apart() -> None:
    """A burst from an anonymous session is answered "rate limited" beyond the bucket, by
    the Zenoh thread (the loop never sees those queries); a client using ``query_json``
    names its session, so it has its own bucket and gets through during the flood."""
    port = free_tcp_port()
    service = zenoh.open(peer_config(listen=[tcp_endpoint(port)]))
    flood = zenoh.open(peer_config(connect=[tcp_endpoint(port)]))
    legit = zenoh.open(peer_config(connect=[tcp_endpoint(port)]))
    handled: list[bytes] = []
    limited_events: list[tuple[str, str]] = []

    def handler(payload: bytes) -> str:  # the loop
        handled.append(payload)
        return json.dumps({"accepted": True, "reason": "", "command": payload.decode()})

    async def run() -> tuple[list[dict], dict | None]:
        srv = QueryServer(
            service,
            "t/cmd",
            handler,
            limiter=SourceLimiter(5.0, 5, total_rate_hz=100.0, total_burst=100),
            limited_reply=_cmd_reply,
            on_limited=lambda src, v: limited_events.append((src, v.limit)),
        )
        srv.start()
        try:
            await asyncio.sleep(0.3)  # the sessions see each other
            loop = asyncio.get_running_loop()
            handlers = [flood.get("t/cmd", payload=f"hover {k}", timeout=3.0) for k in range(50)]

            def collect() -> list[dict]:
                return [json.loads(r.ok.payload.to_bytes()) for h in handlers for r in h]

            got = await loop.run_in_executor(None, collect)
            mine = await loop.run_in_executor(None, query_json, legit, "t/cmd", "land", 3.0)
            await asyncio.sleep(0.1)
            return got, mine
        finally:
            srv.close()

    try:
        replies, mine = asyncio.run(run())
    finally:
        for s in (legit, flood, service):
            s.close()
    assert len(replies) == 50  # every query answered
    ok = [r for r in replies if r["accepted"]]
    limited = [r for r in replies if not r["accepted"]]
    assert len(ok) in (5, 6)  # the bucket's burst (a token may refill meanwhile)
    assert all(r["reason"] == "rate limited (source)" for r in limited)
    assert {r["command"] for r in limited} <= {f"hover {k}" for k in range(50)}
    assert len(handled) == len(ok) + 1  # the loop saw only what passed, and the client's
    assert mine is not None and mine["accepted"] and mine["command"] == "land"
    assert limited_events == [(ANONYMOUS, "source")]  # one episode, told to the loop


# --- Decimator: the poses forwarded to PX4 ([mavlink] mocap_forward_max_hz) -----------------


@pytest.mark.parametrize(("rate_hz", "expected_hz"), [(120, 50), (100, 50), (50, 50), (30, 30)])
def test_decimator_keeps_the_average_under_its_rate(rate_hz: int, expected_hz: float) -> None:
    rng = np.random.default_rng(rate_hz)
    d = Decimator(50.0)
    stamps = np.arange(rate_hz * 10) / rate_hz + rng.uniform(-5e-4, 5e-4, rate_hz * 10)
    passed = [t for t in stamps if d.due(float(t))]
    assert len(passed) / 10.0 == pytest.approx(expected_hz, abs=1.0)
    assert d.passed == len(passed) and d.thinned == len(stamps) - len(passed)
    # never two forwarded closer than one input period: the thinning is even, no bursts
    assert np.min(np.diff(passed)) > 0.9 / rate_hz


def test_decimator_after_a_gap_and_when_stamps_go_back() -> None:
    d = Decimator(50.0)
    assert d.due(0.0)
    assert not d.due(1 / 120)
    # a 1 s gap: the next sample goes on, then the schedule starts from it (no catch-up)
    assert d.due(1.0)
    assert [d.due(1.0 + k / 120) for k in (1, 2, 3, 4, 5)] == [False, True, False, True, False]
    # a restarted mocap clock: stamps back by far more than a period go on at once
    assert d.due(0.5)
    assert not d.due(0.5 + 1 / 120)


def test_decimator_off_passes_every_sample() -> None:
    d = Decimator(0.0)
    assert all(d.due(k / 120) for k in range(100))
    assert d.passed == 100
