"""Clocks of PX4's link: its boot-time stamps mapped to the receiver's monotonic clock
(:class:`BootClockMapper`), and the medians of the link-delay windows (pure; the MAVSDK
link, :mod:`companion.io.px4link.mavsdk_ingest`, serialises the calls)."""

from __future__ import annotations

import math
import statistics
import threading
from collections import deque


def median(values: deque[float], lock: threading.Lock) -> float:
    """Median of a deque a MAVSDK thread appends to (NaN when empty)."""
    with lock:
        v = list(values)
    return statistics.median(v) if v else math.nan


class BootClockMapper:
    """PX4 boot-time stamps (HIGHRES_IMU ``time_usec``, s) -> receiver monotonic time (s).

    The two clocks differ by an unknown, (almost) constant offset; each sample shows
    ``d = t_arrival - stamp = offset + latency`` with ``latency >= 0``, so the offset is the
    *lowest* ``d`` seen. A windowed minimum (forget after a few seconds) is wrong under
    sustained jitter: MAVLink keeps its order, so with 50 ms of jitter every message waits
    for the one before it and the latency rarely comes near zero; a 2 s window then takes
    the typical 30-40 ms queueing delay for clock offset and stamps the IMU 30-40 ms
    later than it was measured (measured, fault row 12), which misaligns it with mocap.

    So the minimum is kept for good and only *ages*: the stored offset rises by
    ``max_drift`` s/s (crystal drift between the clocks, 200 ppm is generous) so a slow
    drift either way is followed; a lower ``d`` replaces it at once. A step of the PX4
    clock backwards (every sample ``resync_s`` later than the mapping for ``resync_window_s``)
    re-anchors to the lowest ``d`` of that window; a reboot (boot time going back) is
    handled by the caller with :meth:`reset`.
    """

    def __init__(
        self, max_drift: float = 2e-4, resync_s: float = 0.25, resync_window_s: float = 2.0
    ) -> None:
        if not (0.0 <= max_drift < 0.01 and resync_s > 0.0 and resync_window_s > 0.0):
            raise ValueError("BootClockMapper: bad drift or resync parameters")
        self.max_drift = max_drift
        self.resync_s = resync_s
        self.resync_window_s = resync_window_s
        self.resyncs = 0
        self.reset()

    def reset(self) -> None:
        self._offset_s = math.inf  # t_mono - stamp, aged to _t_ref_s
        self._t_ref_s = -math.inf
        self._late_since_s: float | None = None
        self._late_min_s = math.inf

    @property
    def offset_s(self) -> float:
        """Current offset estimate (receiver monotonic - sender stamp, s)."""
        return self._offset_s

    def map(self, stamp_s: float, t_arrival_s: float) -> float:
        """Measurement time (receiver monotonic, s) of a sample stamped ``stamp_s``."""
        d = t_arrival_s - stamp_s
        if math.isinf(self._offset_s):  # first sample (after a reset)
            self._offset_s, self._t_ref_s = d, t_arrival_s
            return stamp_s + d
        aged = self._offset_s + self.max_drift * max(0.0, t_arrival_s - self._t_ref_s)
        if d <= aged:
            aged = d
            self._late_since_s = None
        elif d - aged > self.resync_s:  # far behind the mapping: a clock step?
            if self._late_since_s is None:
                self._late_since_s, self._late_min_s = t_arrival_s, d
            else:
                self._late_min_s = min(self._late_min_s, d)
                if t_arrival_s - self._late_since_s >= self.resync_window_s:
                    aged = self._late_min_s
                    self._late_since_s = None
                    self.resyncs += 1
        else:
            self._late_since_s = None
        self._offset_s, self._t_ref_s = aged, t_arrival_s
        return stamp_s + aged
