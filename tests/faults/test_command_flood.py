"""Fault row 28: a ground station floods the service's queries at 1 kHz (``<ns>/cmd``, then
``<ns>/status``). The control loop must keep its deadlines, every query must be answered
(over the limit: a rejection saying "rate limited", not silence), and a legitimate command
from another client must still get through.

The flooder is a Zenoh session of its own that does not identify itself (a plain
``session.get``: no source info), as a foreign tool would; the test's client identifies
itself (:func:`companion.io.commands.query_json`), so the service counts it apart
(:mod:`companion.io.ratelimit`). Flies through on the session's shared flight (``airborne``).
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections import Counter
from typing import Any

import numpy as np
import pytest
import zenoh

from companion.io.commands import cmd_key, status_key
from companion.io.zenoh_session import peer_config
from companion.service.config import load_service_config
from sim.harness import Flight, wait_for
from tests.faults.fault_tools import Recorder, modes_since

pytestmark = [pytest.mark.timeout(150)]

CFG = load_service_config()
LIMITS = CFG.commands
FLOOD_HZ = 1000.0
#: control ticks two isolated host stalls of ~110 ms skip (11 each at 100 Hz)
HOST_STALL_MISSES = 22


class Flooder:
    """Sends ``payload`` to ``key`` at ``rate_hz`` (absolute schedule) from its own Zenoh
    session, without waiting for replies; a second thread counts the replies by kind.

    (zenoh-python 1.10's ``get`` with a Python callback costs ~0.6 ms a call here, with its
    default FIFO channel ~10 us: the channels are drained by the counting thread.)"""

    def __init__(self, endpoint: str, key: str, payload: str | None, rate_hz: float) -> None:
        self.session = zenoh.open(peer_config(connect=[endpoint]))
        self.key = key
        self.payload = payload
        self.period_s = 1.0 / rate_hz
        self.sent = 0
        self.replies: Counter[str] = Counter()
        self._pending: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._send_th = threading.Thread(target=self._send, daemon=True)
        self._count_th = threading.Thread(target=self._count, daemon=True)
        self.t_start = self.t_stop = 0.0

    @staticmethod
    def _kind(reply: Any) -> str:
        ok = getattr(reply, "ok", None)
        if ok is None:
            return "error"
        data = ok.payload.to_bytes()
        if b'"accepted"' not in data[:20]:  # a status (large: not parsed)
            return "status" if data.startswith(b"{") and b'"state"' in data else "other"
        obj = json.loads(data)
        if obj["accepted"]:
            return "accepted"
        return "rate_limited" if "rate limited" in str(obj.get("reason", "")) else "rejected"

    def _send(self) -> None:
        nxt = self.t_start = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            while nxt <= now:
                self._pending.put(self.session.get(self.key, payload=self.payload, timeout=3.0))
                self.sent += 1
                nxt += self.period_s
            time.sleep(max(0.0, nxt - time.monotonic()))
        self.t_stop = time.monotonic()
        self._pending.put(None)

    def _count(self) -> None:
        while (handler := self._pending.get()) is not None:
            for reply in handler:  # until the query is done (answered, or its timeout)
                self.replies[self._kind(reply)] += 1

    def __enter__(self) -> Flooder:
        self._count_th.start()
        self._send_th.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._send_th.join(2.0)
        self._count_th.join(5.0)  # every query is answered or times out within 3 s
        self.session.close()

    def summary(self) -> dict[str, Any]:
        dur = max(1e-9, self.t_stop - self.t_start)
        replies = dict(self.replies)
        return {
            "sent_hz": self.sent / dur,
            "sent": self.sent,
            "replies": replies,
            "per_s": {k: v / dur for k, v in replies.items()},
            "unanswered": self.sent - sum(replies.values()),
        }


def _status(f: Flight) -> dict[str, Any]:
    st = f.client.status()
    assert st is not None, "no status reply"
    return st


@pytest.mark.fault_row(28, "a ground station floods commands at 1 kHz", unit="ms")
def test_row28_command_flood_is_rate_limited_answered_and_keeps_deadlines(
    airborne: Flight, row
) -> None:
    f = airborne
    ns = f.client.ns
    endpoint = f.ports.service_endpoint()
    time.sleep(1.0)
    s0 = _status(f)  # its timing window: the 10 s of hover before the flood
    q0 = s0["queries"]["cmd"]
    with Recorder(f) as rec:
        # a ground station retrying `takeoff` at 1 kHz: each one the loop sees is refused
        # ("already armed"), so the flood itself changes nothing in the flight
        with Flooder(endpoint, cmd_key(ns), "takeoff 1", FLOOD_HZ) as flood:
            time.sleep(1.0)
            t_cmd = time.monotonic()
            r1 = f.client.cmd("goto 0.3 0 1")  # another client: its own bucket
            cmd_latency_s = time.monotonic() - t_cmd
            moved = wait_for(lambda: abs(rec.truth[-1].p_enu_m[0] - 0.3) < 0.05, 4.0, 0.05)
            r2 = f.client.cmd("goto 0 0 1")
            time.sleep(2.0)
            s1 = _status(f)  # timing with the flood on
        t_end = time.monotonic()
        s1_after = _status(f)  # every query of the flood counted
        # then the status: 1 kHz of status queries, answered from the last one built
        with Flooder(endpoint, status_key(ns), None, FLOOD_HZ) as sflood:
            time.sleep(2.0)
            s2 = _status(f)
        s2_after = _status(f)
    fl, sf = flood.summary(), sflood.summary()
    q1, qs = s1_after["queries"]["cmd"], s2_after["queries"]["status"]
    anon = "anonymous"  # companion.io.ratelimit.ANONYMOUS: the flooder sends no source info
    cmd_anon = q1["limits"]["sources"][anon]
    status_anon = qs["limits"]["sources"][anon]
    ctl0, ctl1, ctl2 = (s["timing"]["control"] for s in (s0, s1, s2))
    loop_cmds = q1["served"] - q0["served"]
    dur = flood.t_stop - flood.t_start
    row.figure(
        {
            "lateness_p99_before_ms": ctl0["lateness_ms_p99"],
            "lateness_p99_cmd_flood_ms": ctl1["lateness_ms_p99"],
            "lateness_p99_status_flood_ms": ctl2["lateness_ms_p99"],
        },
        lateness_max_ms=[ctl1["lateness_ms_max"], ctl2["lateness_ms_max"]],
        missed_before=ctl0["missed"],
        missed_cmd_flood=ctl1["missed"] - ctl0["missed"],
        missed_status_flood=ctl2["missed"] - ctl1["missed"],
        cmd_flood=fl,
        status_flood=sf,
        commands_to_the_loop_per_s=loop_cmds / dur,
        limits=q1["limits"],
        status_limits=qs["limits"],
        legit_command_latency_ms=cmd_latency_s * 1e3,
        legit_replies=[r1, r2],
        max_tracking_error_m=float(rec.tracking_errors(t_end - 1.0, t_end).max()),
    )
    # the flood went out at 1 kHz, and every query was answered
    assert fl["sent_hz"] > 0.8 * FLOOD_HZ and sf["sent_hz"] > 0.8 * FLOOD_HZ, (fl, sf)
    assert fl["unanswered"] == 0 and sf["unanswered"] == 0, (fl, sf)
    # over the limit: "rate limited"; the rest reached the loop at the configured rate and
    # was refused there for what it is
    assert fl["replies"].get("rate_limited", 0) > 0.9 * fl["sent"], fl
    # each flood query went through the limiter, as the flooder's (one bucket)
    assert cmd_anon["allowed"] + cmd_anon["limited"] == fl["sent"], (cmd_anon, fl)
    assert cmd_anon["limited"] == fl["replies"]["rate_limited"], (cmd_anon, fl)
    assert set(fl["replies"]) <= {"rate_limited", "rejected"}, fl
    assert loop_cmds <= LIMITS.burst + LIMITS.rate_hz * dur + 5, (loop_cmds, dur)
    assert fl["replies"].get("rejected", 0) >= 0.5 * LIMITS.rate_hz * dur, fl
    # a status flood is answered with a status (the last one built), never an error
    assert set(sf["replies"]) == {"status"}, sf
    assert status_anon["allowed"] + status_anon["limited"] == sf["sent"], (status_anon, sf)
    assert status_anon["limited"] > 0.9 * sf["sent"], status_anon
    # the legitimate client's commands got through, and were flown
    assert r1["accepted"] and r2["accepted"], (r1, r2)
    assert moved, "the goto from the other client was not flown"
    # the control loop kept its deadlines: 99 % of the ticks well inside the period, and no
    # more ticks missed than two of this VM's isolated ~110 ms host stalls cost (they show
    # in flights without any flood too: 0-3 per flight in the flight logs of the
    # integration tests). Measured with the limits raised to 1000/s: p99 4-70 ms, 15-390
    # ticks missed, the vehicle landed once.
    period = ctl0["period_ms"]
    for ctl, prev in ((ctl1, ctl0), (ctl2, ctl1)):
        assert ctl["missed"] - prev["missed"] <= HOST_STALL_MISSES, (ctl, prev)
        assert ctl["lateness_ms_p99"] <= max(0.25 * period, 2 * ctl0["lateness_ms_p99"] + 1.0)
    # one event (and log line) per flooding source and queryable, not one per query
    log_lines = [
        ln for ln in (f.dir / "service.log").read_text().splitlines() if "rate limited" in ln
    ]
    assert len(log_lines) == 2, log_lines
    assert "commands from anonymous" in log_lines[0], log_lines
    assert "status queries from anonymous" in log_lines[1], log_lines
    assert modes_since(f, flood.t_start) == [] and f.client.state() == "flying"
    assert float(np.max(rec.tracking_errors(t_end - 1.0, t_end))) < 0.05
