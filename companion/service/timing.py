"""Periodic tasks on absolute deadlines of the monotonic clock, and their timing figures.

:func:`run_periodic` runs ``tick`` at ``t0 + phase + k * period``: the next deadline is the
previous one plus the period (never "now + period"), so the schedule does not drift. A
wake-up later than one period skips the deadlines it missed (counted in ``missed``)
instead of running a burst of late ticks. :class:`LoopTimer` keeps the lateness (wake-up
minus deadline, i.e. the period jitter), the compute time of each tick and the actual
period over a sliding window, for telemetry and the flight log.
"""

from __future__ import annotations

import asyncio
import contextlib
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
            row = row[np.isfinite(row)]
            if row.size:
                p50, p99 = np.percentile(row, (50.0, 99.0)) * 1e3
                mx = float(row.max()) * 1e3
            else:
                p50 = p99 = mx = math.nan
            out[f"{name}_ms_p50"] = float(p50)
            out[f"{name}_ms_p99"] = float(p99)
            if name != "actual_period":
                out[f"{name}_ms_max"] = mx
        self._summary, self._summary_t = out, now
        return out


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


class Trigger:
    """A wake-up for :func:`run_triggered`: :meth:`fire` (on the loop) records when the
    event happened (a mocap sample fused) and wakes the task."""

    def __init__(self) -> None:
        self.event = asyncio.Event()
        self.t_fired_s = math.nan

    def fire(self, t_s: float) -> None:
        self.t_fired_s = t_s
        self.event.set()


async def run_triggered(
    period_s: float,
    tick: Callable[[float, float, int], None],
    timer: LoopTimer,
    trigger: Trigger,
    *,
    min_spacing_s: float,
    clock: Callable[[], float] = time.monotonic,
) -> None:
    """Call ``tick(reference_s, now_s, missed)`` as soon as ``trigger`` fires (at most once
    per ``min_spacing_s``), or on the clock when it has not fired for ``period_s``.

    ``[control] trigger = "mocap"``: the controller runs right after each mocap sample is
    fused instead of waiting for its next 100 Hz deadline (up to one mocap period later),
    and falls back to the absolute-deadline schedule while mocap is late or lost. The
    lateness recorded is the wake-up minus the trigger (or the fallback deadline).
    """
    if not (period_s > 0.0 and 0.0 <= min_spacing_s < period_s):
        raise ValueError(f"need period_s > 0 and 0 <= min_spacing_s < period_s, got "
                         f"{period_s}, {min_spacing_s}")  # fmt: skip
    deadline = clock() + period_s
    last = -math.inf
    while True:
        timeout = deadline - clock()
        if timeout > 0.0 and not trigger.event.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(trigger.event.wait(), timeout)
        else:
            await asyncio.sleep(0)
        now = clock()
        if trigger.event.is_set():
            if now - last < min_spacing_s:  # a burst of samples: keep the spacing
                await asyncio.sleep(min_spacing_s - (now - last))
                now = clock()
            trigger.event.clear()
            reference = trigger.t_fired_s if math.isfinite(trigger.t_fired_s) else now
        else:
            reference = deadline  # mocap late: the clock's deadline
        missed = 0
        lateness = now - reference
        if now - deadline >= period_s:
            missed = int((now - deadline) // period_s)
        c0 = time.perf_counter()
        tick(reference, now, missed)
        timer.record(now, lateness, time.perf_counter() - c0, missed)
        last = now
        deadline = now + period_s
