"""The hot path's cheap stand-ins agree with what they replace (issue 23, CPU): the
finite check of the core's values and the loop timers' percentiles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.service.timing import LoopTimer, _sorted_percentile
from companion.types import MocapSample, VehicleState, _finite

pytestmark = pytest.mark.unit

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@given(st.lists(floats, min_size=1, max_size=12), st.lists(floats, min_size=9, max_size=9))
def test_finite_agrees_with_numpy(xs: list[float], m: list[float]) -> None:
    a, R = np.array(xs), np.array(m).reshape(3, 3)
    expected = bool(np.all(np.isfinite(a)) and np.all(np.isfinite(R)))
    # a sum of finite values above 1e308 overflows: the documented false alarm
    big = any(abs(x) > 1e300 for x in xs + m if math.isfinite(x))
    if not big:
        assert _finite(a, R) is expected
    assert _finite(xs, m) is _finite(a, R)  # lists and tuples as arrays


def test_states_reject_each_bad_element() -> None:
    s = VehicleState(0.0, np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3), np.zeros(3))
    assert s.is_finite()
    for field in ("p_enu_m", "v_enu_m_s", "omega_flu_rad_s", "a_enu_m_s2"):
        for bad in (math.nan, math.inf, -math.inf):
            v = np.zeros(3)
            v[1] = bad
            kw = {
                "t_s": 0.0,
                "p_enu_m": np.zeros(3),
                "v_enu_m_s": np.zeros(3),
                "R_enu_flu": np.eye(3),
                "omega_flu_rad_s": np.zeros(3),
                "a_enu_m_s2": np.zeros(3),
            }
            kw[field] = v
            assert not VehicleState(**kw).is_finite(), (field, bad)
    R = np.eye(3)
    R[2, 0] = math.nan
    assert not VehicleState(0.0, np.zeros(3), np.zeros(3), R, np.zeros(3)).is_finite()
    assert not VehicleState(math.nan, np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3)).is_finite()
    q = np.array([1.0, 0.0, 0.0, math.inf])
    assert not MocapSample(0.0, np.zeros(3), q).is_finite()


@given(
    st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=300),
    st.floats(0.0, 100.0),
)
def test_sorted_percentile_is_numpys(xs: list[float], q: float) -> None:
    row = np.sort(np.array(xs))
    assert _sorted_percentile(row, q) == pytest.approx(
        float(np.percentile(row, q)), rel=1e-12, abs=1e-9
    )


def test_loop_timer_summary_matches_numpy() -> None:
    rng = np.random.default_rng(3)
    t = LoopTimer(0.01, window=200)
    late = rng.exponential(1e-4, 450)
    for i, x in enumerate(late):
        t.record(i * 0.01 + x, float(x), 2e-4 + float(x) / 2, 0)
    s = t.summary(now_s=0.0)
    window = late[-200:] * 1e3
    assert s["lateness_ms_p50"] == pytest.approx(np.percentile(window, 50))
    assert s["lateness_ms_p99"] == pytest.approx(np.percentile(window, 99))
    assert s["lateness_ms_max"] == pytest.approx(window.max())
    assert s["ticks"] == 450


def test_threads_named_for_the_kernel() -> None:
    """``top -H`` and ``benchmarks.latency`` see the names companion.osthreads gives."""
    import threading
    from pathlib import Path

    from companion.osthreads import name_new_threads, name_python_threads, os_name, thread_ids

    if not Path("/proc/self/task").is_dir():
        pytest.skip("no /proc: thread names are Linux's")
    go = threading.Event()
    t = threading.Thread(target=go.wait, name="a-long-thread-name-here", daemon=True)
    before = thread_ids()
    t.start()
    try:
        assert t.native_id in thread_ids() - before
        assert name_python_threads() >= 1
        comm = Path(f"/proc/self/task/{t.native_id}/comm").read_text().strip()
        assert comm == "a-long-thread-n"  # the kernel keeps 15 characters
        # a Python thread is never renamed as another library's
        assert name_new_threads(before, "mavsdk") == 0
    finally:
        go.set()
        t.join()
    assert os_name(threading.Thread(name="Thread-4 (pyo3-closure)")) == "zenoh-callback"


def test_cpu_meter_sees_a_busy_thread() -> None:
    """telemetry ``timing.cpu``: the meter's reading of a busy thread is that thread's own
    CPU clock (read from outside, ``pthread_getcpuclockid``), whatever share of a core a
    loaded host gives it."""
    import hashlib
    import threading
    import time
    from pathlib import Path

    from companion.osthreads import CpuMeter, name_python_threads

    if not Path("/proc/self/task").is_dir():
        pytest.skip("no /proc")
    stop = threading.Event()
    block = bytes(1 << 20)

    def spin() -> None:  # hashing a megabyte releases the GIL: the test's thread runs on
        while not stop.is_set():
            hashlib.sha256(block).digest()

    t = threading.Thread(target=spin, name="cpu-meter-spin", daemon=True)
    t.start()
    assert t.ident is not None
    clock = time.pthread_getcpuclockid(t.ident)
    try:
        name_python_threads()
        meter = CpuMeter(every_s=0.2)
        a = time.clock_gettime(clock)
        w0 = time.monotonic()
        first = meter.summary(w0)
        b = time.clock_gettime(clock)
        assert math.isnan(first["percent"]) and first["threads"] == {}
        time.sleep(0.5)
        c = time.clock_gettime(clock)
        w1 = time.monotonic()
        s = meter.summary(w1)
        d = time.clock_gettime(clock)
    finally:
        stop.set()
        t.join()
    wall = w1 - w0
    seen_s = s["threads"].get("cpu-meter-spin", 0.0) / 100.0 * wall
    tick = 0.02  # /proc counts in clock ticks (10 ms), at each end
    assert c - b - tick <= seen_s <= d - a + tick, (s, a, b, c, d)
    assert s["percent"] >= s["threads"]["cpu-meter-spin"] - 100.0 * tick / wall
    assert meter.summary(w1 + 0.1) is s  # read again only after every_s
