"""The control loop's overload detector (pure: every time is an argument; issue 23).

A service on a core too slow for it (an ARM board 2.5-4x slower than a laptop, a CPU quota,
a noisy neighbour) does not fail at once: its ticks come late, then some do not come at
all, the mocap samples wait in the loop's queue, and the vehicle flies on an estimate that
is older each tick until a limit (tilt, the fence) aborts the flight. This module notices
first, from the control loop's own timing, and declares a :class:`OverloadLevel`:

* each control tick is **late** when it runs more than ``late_tick_s`` after its deadline.
  The deadline is its trigger (``reference_s``: the clock deadline of ``[control] trigger =
  "clock"``, the mocap sample's delivery of ``"mocap"``) and also one control period after
  the previous tick: :class:`~companion.service.timing.EventTicker` never lets more pass,
  so a longer gap means the loop did not get to run. A tick that reports ``missed`` whole
  periods is late. (The mocap sample's age is not a criterion: it also grows when the
  mocap is lost, which has its own rules, hold then land; an overload rule reading it
  would turn a mocap gap into a handover.);
* the loop is **overloaded** while at least ``late_fraction`` of the last ``window_s`` was
  spent late (each tick stands for the time since the previous one: a starved loop ticks
  seldom, and its few late ticks cover most of the window), with at least
  ``min_late_ticks`` late ticks in it or in a row (a single long stall is the setpoint
  watchdog's, not an overload); **clear** again below half of that share (hysteresis);
* ``NORMAL`` -> ``SHED`` once it was overloaded for ``shed_after_s``: the service sheds
  load (:meth:`OverloadDetector.keep_record`, :meth:`telemetry_due`, :meth:`plan_due`);
* ``SHED`` -> ``HANDOVER`` when it is still overloaded ``handover_after_s`` after shedding
  began: the safety supervisor's overload rule hands the vehicle to PX4, Hold then Land
  (:class:`~companion.service.safety.SafetySupervisor`);
* ``SHED`` or ``HANDOVER`` -> ``NORMAL`` once it was clear for ``recover_after_s``;
* once the vehicle is PX4's, the director **latches** the handover (:meth:`latch`) until
  it has disarmed (:meth:`release`): the service then only relays mocap to PX4 (its
  EKF2 fuses the vision stream; without it PX4 dead-reckons and drifts: at 7 % of a core
  the full service forwarded samples up to 0.8 s late, and a PX4 Land on a drifting
  estimate tipped the vehicle over). A latched loop keeps its deadlines, so it must not
  "recover" into the full load and starve the relay again while PX4 lands.

With the defaults a loop whose every tick is late is declared ``SHED`` within about
``0.3 * window_s + shed_after_s`` = 0.33 s (measured under a CPU quota of 7 % and 15 % of
a core: 0.3-0.4 s, ``benchmarks/cpu_quota.py``) and ``HANDOVER`` ``handover_after_s`` =
0.5 s later.

Thresholds: :class:`companion.service.settings.OverloadSettings` (``[overload]``).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from companion.service.settings import OverloadSettings

#: the flight log's channels with a record per mocap sample or control tick: thinned out
#: while shedding (the rest, /mode, /task, /session, is never shed)
PER_TICK_TOPICS = frozenset({"/mocap", "/timing", "/estimate", "/reference", "/command"})


class OverloadLevel(enum.StrEnum):
    """How far behind the control loop is, declared least severe first."""

    NORMAL = "normal"
    SHED = "shed"  # load shed: flight-log detail, telemetry rate, MPC rate
    HANDOVER = "handover"  # still late after shedding: PX4 must fly (Hold, then Land)


@dataclass(frozen=True, slots=True)
class OverloadChange:
    """A change of level at ``t_s`` and what the detector saw."""

    old: OverloadLevel
    new: OverloadLevel
    t_s: float
    late_fraction: float
    reason: str


class OverloadDetector:
    """Per-tick lateness in, :class:`OverloadLevel` out (see the module docstring).

    ``period_s``: the control period (``1 / [control] control_rate_hz``); ``telemetry_hz``:
    the normal telemetry rate (``[telemetry] rate_hz``), thinned while shedding."""

    def __init__(
        self,
        s: OverloadSettings,
        period_s: float,
        *,
        telemetry_hz: float = 20.0,
    ) -> None:
        self.s = s
        self.period_s = period_s
        self.level = OverloadLevel.NORMAL
        self.since_s = -math.inf  # when the level was entered
        self.late_fraction = 0.0  # share of the last window's time spent late
        self.ticks = 0
        self.late_ticks = 0
        self.sheds = 0  # times SHED was entered from NORMAL
        self.handovers = 0
        self.last_lateness_s = 0.0
        self.reason = ""  # why the current level was declared
        #: handed over and PX4 flies: relay mocap to PX4 only, no recovery (:meth:`latch`)
        self.latched = False
        self._window: deque[tuple[float, float, bool]] = deque()  # (t, the tick's span, late)
        self._n_late = 0  # of the entries in _window
        self._late_run = 0  # late ticks in a row (a loop so starved the window holds few)
        self._span = 0.0  # their spans, all and late
        self._late_span = 0.0
        self._prev_tick_s: float | None = None
        self._prev_before: float | None = None
        self._over_since: float | None = None
        self._clear_since: float | None = None
        self._telemetry_period_s = 1.0 / min(s.telemetry_rate_hz, telemetry_hz)
        self._next_telemetry_s = -math.inf
        self._record_n: dict[str, int] = {}
        self._plan_n = 0

    @property
    def shedding(self) -> bool:
        """Load is being shed (``SHED`` or ``HANDOVER``, and ``[overload] enabled``)."""
        return self.s.enabled and self.level is not OverloadLevel.NORMAL

    # --- the measurement ---------------------------------------------------------------

    def lateness(self, now_s: float, reference_s: float) -> float:
        """How late the tick at ``now_s`` is (s): after its trigger, or after one period
        past the previous tick, whichever is later."""
        late = now_s - reference_s
        if self._prev_tick_s is not None:
            late = max(late, now_s - self._prev_tick_s - self.period_s)
        return late

    def tick(self, now_s: float, reference_s: float, missed: int) -> OverloadChange | None:
        """One control tick (``reference_s`` and ``missed`` as the tick got them from
        :mod:`companion.service.timing`); returns the change of level it caused, if any."""
        s = self.s
        lateness = self.lateness(now_s, reference_s)
        self._prev_before, self._prev_tick_s = self._prev_tick_s, now_s
        self.last_lateness_s = lateness
        late = lateness > s.late_tick_s or missed > 0
        self.ticks += 1
        self.late_ticks += late
        self._late_run = self._late_run + 1 if late else 0
        # the time this tick stands for: since the previous one (one period for the first)
        prev = self._prev_before if self._prev_before is not None else now_s - self.period_s
        span = max(0.0, now_s - prev)
        w = self._window
        w.append((now_s, span, late))
        self._n_late += late
        self._span += span
        self._late_span += span if late else 0.0
        oldest = now_s - s.window_s
        while w and w[0][0] < oldest:
            _, sp, lt = w.popleft()
            self._n_late -= lt
            self._span -= sp
            self._late_span -= sp if lt else 0.0
        if not w:
            self._span = self._late_span = 0.0
        self.late_fraction = (
            min(1.0, max(0.0, self._late_span / self._span)) if self._span > 0.0 else 0.0
        )
        return self._update(now_s)

    def _update(self, now: float) -> OverloadChange | None:
        s, frac = self.s, self.late_fraction
        late_n = max(self._n_late, self._late_run)
        over = frac >= s.late_fraction and late_n >= s.min_late_ticks
        clear = frac < 0.5 * s.late_fraction
        self._over_since = _since(self._over_since, over, now)
        self._clear_since = _since(self._clear_since, clear, now)
        over_s = 0.0 if self._over_since is None else now - self._over_since
        clear_s = 0.0 if self._clear_since is None else now - self._clear_since
        lv = self.level
        pct = f"late {100.0 * frac:.0f} % of the last {s.window_s:g} s ({late_n} ticks)"
        if lv is OverloadLevel.NORMAL and over and over_s >= s.shed_after_s:
            self.sheds += 1
            return self._go(OverloadLevel.SHED, now, f"{pct} for {over_s:.2f} s")
        if lv is OverloadLevel.SHED and over and now - self.since_s >= s.handover_after_s:
            self.handovers += 1
            return self._go(
                OverloadLevel.HANDOVER,
                now,
                f"{pct} {now - self.since_s:.2f} s after shedding began",
            )
        if (
            lv is not OverloadLevel.NORMAL
            and clear
            and clear_s >= s.recover_after_s
            and not self.latched
        ):
            return self._go(OverloadLevel.NORMAL, now, f"{pct} for {clear_s:.2f} s")
        return None

    def _go(self, new: OverloadLevel, now: float, reason: str) -> OverloadChange:
        ch = OverloadChange(self.level, new, now, self.late_fraction, reason)
        self.level, self.since_s, self.reason = new, now, reason
        return ch

    def latch(self) -> bool:
        """PX4 flies the vehicle after a handover: keep ``HANDOVER`` (and the relay) until
        :meth:`release`; whether it latched (only at ``HANDOVER``, when enabled)."""
        self.latched = self.s.enabled and self.level is OverloadLevel.HANDOVER
        return self.latched

    def release(self) -> None:
        """The vehicle disarmed: the level may recover again."""
        self.latched = False

    @property
    def relaying(self) -> bool:
        """Only relay mocap to PX4: the handover is latched (see :meth:`latch`)."""
        return self.latched

    # --- what is shed --------------------------------------------------------------------

    def keep_record(self, topic: str) -> bool:
        """Write this flight-log record? While shedding, one in ``log_keep_one_in`` of each
        per-tick channel (:data:`PER_TICK_TOPICS`), none while relaying; every record
        otherwise."""
        if not self.shedding or topic not in PER_TICK_TOPICS:
            return True
        if self.latched:
            return False
        n = self._record_n.get(topic, 0)
        self._record_n[topic] = n + 1
        return n % self.s.log_keep_one_in == 0

    def telemetry_due(self, now_s: float) -> bool:
        """Publish telemetry at this (normal-rate) period? While shedding, at most
        ``telemetry_rate_hz``, 1 Hz while relaying."""
        if not self.shedding:
            return True
        if now_s < self._next_telemetry_s:
            return False
        period = max(1.0, self._telemetry_period_s) if self.latched else self._telemetry_period_s
        self._next_telemetry_s = now_s + 0.999 * period
        return True

    def plan_due(self) -> bool:
        """Run the MPC this planner period? While shedding, one in ``planner_keep_one_in``."""
        if not self.shedding:
            return True
        self._plan_n += 1
        return self._plan_n % self.s.planner_keep_one_in == 0

    def shed_text(self, control_hz: float, telemetry_hz: float, planner_hz: float) -> str:
        """What shedding does, for its event."""
        s = self.s
        tm = min(s.telemetry_rate_hz, telemetry_hz)
        return (
            f"shedding: flight log 1 in {s.log_keep_one_in} per-tick records, telemetry "
            f"{telemetry_hz:g} -> {tm:g} Hz, MPC {planner_hz:g} -> "
            f"{planner_hz / s.planner_keep_one_in:g} Hz (control stays at {control_hz:g} Hz)"
        )

    def summary(self, now_s: float) -> dict[str, Any]:
        """Telemetry's ``timing.overload``."""
        return {
            "level": self.level.value,
            "level_age_s": now_s - self.since_s if math.isfinite(self.since_s) else None,
            "late_fraction": round(self.late_fraction, 3),
            "lateness_ms": round(self.last_lateness_s * 1e3, 3),
            "late_ticks": self.late_ticks,
            "ticks": self.ticks,
            "sheds": self.sheds,
            "handovers": self.handovers,
            "shedding": self.shedding,
            "relaying": self.latched,
        }


def _since(since: float | None, cond: bool, now: float) -> float | None:
    """When ``cond`` became true (kept while it holds), ``None`` while it is false."""
    if not cond:
        return None
    return now if since is None else since
