"""Periodic tasks on absolute deadlines of the monotonic clock, event-driven ticks with a
clock fallback (:class:`EventTicker`), and their timing figures.

:func:`run_periodic` runs ``tick`` at ``t0 + phase + k * period``: the next deadline is the
previous one plus the period (never "now + period"), so the schedule does not drift. A
wake-up later than one period skips the deadlines it missed (counted in ``missed``)
instead of running a burst of late ticks. :class:`LoopTimer` keeps the lateness (wake-up
minus deadline, i.e. the period jitter), the compute time of each tick and the actual
period over a sliding window, for telemetry and the flight log.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np


class LoopTimer:
    """Sliding-window timing statistics of one periodic task (seconds).

    Samples go into fixed numpy ring buffers; :meth:`summary` computes the percentiles
    at most every ``summary_every_s`` (telemetry asks 20 times a second; percentiles of
    three 1000-sample windows cost about a millisecond).
    """

    def __init__(self, period_s: float, window: int = 1000, summary_every_s: float = 0.5) -> None:
        self.period_s = period_s
        self._buf = np.full((3, window), np.nan)  # lateness, compute, actual period
        self._n = 0
        self._window = window
        self.ticks = 0
        self.missed = 0
        self._last_wake: float | None = None
        self._summary: dict[str, Any] | None = None
        self._summary_t = -math.inf
        self._summary_every_s = summary_every_s

    def record(self, wake_s: float, lateness_s: float, compute_s: float, missed: int) -> None:
        i = self._n % self._window
        self._buf[0, i] = lateness_s
        self._buf[1, i] = compute_s
        self._buf[2, i] = math.nan if self._last_wake is None else wake_s - self._last_wake
        self._last_wake = wake_s
        self._n += 1
        self.ticks += 1
        self.missed += missed

    def summary(self, now_s: float | None = None) -> dict[str, Any]:
        """Milliseconds: lateness (jitter) and compute p50/p99/max, actual period p50/p99."""
        now = time.monotonic() if now_s is None else now_s
        if self._summary is not None and now - self._summary_t < self._summary_every_s:
            return self._summary
        n = min(self._n, self._window)
        out: dict[str, Any] = {
            "period_ms": self.period_s * 1e3,
            "ticks": self.ticks,
            "missed": self.missed,
        }
        names = ("lateness", "compute", "actual_period")
        for k, name in enumerate(names):
            row = self._buf[k, :n]
            row = np.sort(row[np.isfinite(row)])
            if row.size:
                p50, p99 = _sorted_percentile(row, 50.0) * 1e3, _sorted_percentile(row, 99.0) * 1e3
                mx = float(row[-1]) * 1e3
            else:
                p50 = p99 = mx = math.nan
            out[f"{name}_ms_p50"] = float(p50)
            out[f"{name}_ms_p99"] = float(p99)
            if name != "actual_period":
                out[f"{name}_ms_max"] = mx
        self._summary, self._summary_t = out, now
        return out


def _sorted_percentile(row: np.ndarray, q: float) -> float:
    """``np.percentile(row, q)`` (linear interpolation) of an ascending, non-empty row: one
    sort serves both percentiles and the maximum (a fifth of ``np.percentile``'s time)."""
    x = (row.size - 1) * q / 100.0
    lo = int(x)
    hi = min(lo + 1, row.size - 1)
    a, b = float(row[lo]), float(row[hi])
    return a + (b - a) * (x - lo)


async def run_periodic(
    period_s: float,
    tick: Callable[[float, float, int], None],
    timer: LoopTimer,
    *,
    phase_s: float = 0.0,
    clock: Callable[[], float] = time.monotonic,
) -> None:
    """Call ``tick(deadline_s, now_s, missed)`` on absolute deadlines until cancelled.

    ``deadline_s`` is the deadline being served (after skipping missed ones), ``now_s`` the
    wake-up time. Exceptions from ``tick`` propagate (the caller's supervisor handles them).
    """
    if not period_s > 0.0:
        raise ValueError(f"period_s = {period_s} must be > 0")
    deadline = clock() + phase_s
    while True:
        delay = deadline - clock()
        if delay > 0.0:
            await asyncio.sleep(delay)
        else:
            await asyncio.sleep(0)  # let the loop breathe even when late
        now = clock()
        lateness = now - deadline
        missed = 0
        if lateness >= period_s:
            missed = int(lateness // period_s)
            deadline += missed * period_s
        c0 = time.perf_counter()
        tick(deadline, now, missed)
        timer.record(now, lateness, time.perf_counter() - c0, missed)
        deadline += period_s


class EventTicker:
    """Runs ``tick`` right after each event, on the clock when no event comes.

    ``[control] trigger = "mocap"`` (the default): the service calls :meth:`fire` right
    after it fused a mocap sample, and the controller runs *inside that call*, on the
    newest estimate, before anything else the loop has queued (no event, no task switch:
    the setpoint leaves within about a millisecond of the sample's arrival,
    ``benchmarks.latency``). Events closer together than ``min_spacing_s`` (a burst after a
    stall) tick once, then once more ``min_spacing_s`` after the last tick. When no event
    came for ``period_s`` (mocap late or lost) it ticks on absolute deadlines of the
    clock, ``period_s`` apart, until events come again: the controller never runs less
    often than ``1 / period_s``.

    ``tick(reference_s, now_s, missed)``: ``reference_s`` is the event's time (or the clock
    deadline); ``missed`` counts whole periods without a tick. :meth:`run` is the task the
    service supervises: it keeps the clock fallback armed and raises what a tick raised,
    after which :meth:`fire` does nothing until :meth:`run` is started again.
    """

    def __init__(
        self,
        period_s: float,
        tick: Callable[[float, float, int], None],
        timer: LoopTimer,
        *,
        min_spacing_s: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (period_s > 0.0 and 0.0 <= min_spacing_s < period_s):
            raise ValueError(f"need period_s > 0 and 0 <= min_spacing_s < period_s, got "
                             f"{period_s}, {min_spacing_s}")  # fmt: skip
        self.period_s = period_s
        self.min_spacing_s = min_spacing_s
        self._tick = tick
        self.timer = timer
        self._clock = clock
        self._loop: asyncio.AbstractEventLoop | None = None
        self._failed: asyncio.Future[None] | None = None
        self._handle: asyncio.TimerHandle | None = None
        self._handle_at = math.inf
        self._last = -math.inf
        self.events = 0  # ticks run by an event
        self.clock_ticks = 0  # ticks run by the clock fallback

    async def run(self) -> None:
        """Keep the clock fallback armed until cancelled; raises what a tick raised."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        self._failed = loop.create_future()
        self._last = self._clock()
        self._arm(self._last + self.period_s)
        try:
            await self._failed
        finally:
            self._failed = None
            self._disarm()

    def fire(self, t_event_s: float) -> None:
        """An event happened at ``t_event_s`` (on the loop): tick now, unless the last tick
        is younger than ``min_spacing_s`` (then tick when it is that old)."""
        if self._failed is None or self._failed.done():
            return
        now = self._clock()
        if now - self._last < self.min_spacing_s:
            self._arm(min(self._handle_at, self._last + self.min_spacing_s))
            return
        self.events += 1
        self._run(t_event_s, now, now + self.period_s)

    def _on_clock(self) -> None:
        self._handle, deadline = None, self._handle_at
        self._handle_at = math.inf
        now = self._clock()
        if now - self._last < self.min_spacing_s:  # an event ticked meanwhile
            self._arm(self._last + self.min_spacing_s)
            return
        self.clock_ticks += 1
        late = now - deadline
        nxt = deadline + self.period_s
        if late >= self.period_s:  # skip the deadlines we slept through
            nxt += (late // self.period_s) * self.period_s
        self._run(deadline, now, nxt)

    def _run(self, reference: float, now: float, next_deadline: float) -> None:
        missed = max(0, int((now - self._last) // self.period_s) - 1)
        self._last = now
        self._disarm()
        c0 = time.perf_counter()
        try:
            self._tick(reference, now, missed)
        except Exception as exc:
            if self._failed is not None and not self._failed.done():
                self._failed.set_exception(exc)
            return
        self.timer.record(now, now - reference, time.perf_counter() - c0, missed)
        self._arm(next_deadline)

    def _arm(self, at: float) -> None:
        if self._loop is None:
            return
        if self._handle is not None:
            if at >= self._handle_at:
                return
            self._handle.cancel()
        # loop.call_at runs on the loop's clock: time.monotonic, as self._clock by default
        self._handle = self._loop.call_at(at, self._on_clock)
        self._handle_at = at

    def _disarm(self) -> None:
        if self._handle is not None:
            self._handle.cancel()
        self._handle = None
        self._handle_at = math.inf
