"""companion.io.px4link.clock.BootClockMapper: PX4 boot-time stamps -> our monotonic clock."""

from __future__ import annotations

import random

import pytest

from companion.io.px4link.clock import BootClockMapper

pytestmark = pytest.mark.unit

OFFSET = 1234.5  # receiver monotonic - PX4 boot time, s


def test_fifo_jitter_does_not_bias_the_offset() -> None:
    # 50 ms uniform jitter with the order kept (each message waits for the one before):
    # the delay rarely comes near zero, yet the mapping must keep the true offset
    rng = random.Random(3)
    m = BootClockMapper()
    last_release = -1.0
    errors = []
    for k in range(4000):  # 20 s at 200 Hz
        stamp = k * 0.005
        release = max(stamp + OFFSET + 0.0002 + rng.uniform(0.0, 0.05), last_release)
        last_release = release
        t = m.map(stamp, release)
        if k > 400:
            errors.append(t - (stamp + OFFSET))
    # measured: median 6.2 ms, max 12 ms late (a 2 s windowed minimum: the 30-40 ms queue)
    errors.sort()
    assert 0.0 <= errors[0] and errors[len(errors) // 2] < 0.008 and errors[-1] < 0.015


def test_drift_is_followed_and_a_clock_step_re_anchors() -> None:
    m = BootClockMapper(max_drift=2e-4, resync_s=0.25, resync_window_s=2.0)
    for k in range(2000):  # PX4's clock 100 ppm slow: our offset grows 0.1 ms/s
        stamp = k * 0.005
        t_arr = stamp * (1 + 1e-4) + OFFSET + 0.0005
        t = m.map(stamp, t_arr)
    assert abs(t - (t_arr - 0.0005)) < 0.001
    # PX4's clock steps back by 1 s (e.g. re-synchronised): re-anchored within the window
    for k in range(2000, 2600):
        stamp = k * 0.005 - 1.0
        t_arr = k * 0.005 * (1 + 1e-4) + OFFSET + 0.0005
        t = m.map(stamp, t_arr)
    assert m.resyncs == 1
    assert abs(t - (t_arr - 0.0005)) < 0.001
    m.reset()
    assert m.map(5.0, 100.0) == pytest.approx(100.0)  # a fresh start takes the sample as-is
