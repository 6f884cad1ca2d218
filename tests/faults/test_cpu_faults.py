"""Fault row 29 of the matrix (issue 23): the service starved of CPU in flight.

The service (SCHED_FIFO 40, as its systemd unit runs it) hovers, then its process is
confined to 7 % of one core over a 20 ms period (:class:`benchmarks.cpu_quota.CpuQuota`:
a cgroup's CFS quota and RT runtime, its threads pinned to one core), a core 5x too small
for it. Its control loop can no longer keep its deadlines: it must notice (shed load), and
when shedding does not help hand the vehicle to PX4, Hold then Land, before a tilt or the
fence aborts the flight: landed and disarmed. The figure is the detection time (quota on
-> the overload declared). Needs root and a cgroup CPU controller (skipped otherwise).
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import pytest

from benchmarks.cpu_quota import CpuQuota, TruthWatch, quota_unavailable
from companion.service.config import load_service_config
from sim.harness import UNIT_FIFO_PRIORITY, FlightStack, fly_up, wait_for
from tests.faults.fault_tools import modes_since

pytestmark = [pytest.mark.timeout(180)]

QUOTA_PERCENT = 7.0
PERIOD_S = 0.02


def _overload_events(status: dict[str, Any] | None, t0: float) -> dict[str, Any]:
    """The first event time (after ``t0``) of each stage: shed, handover, abort (and its
    text), any other safety action."""
    out: dict[str, Any] = {}
    for e in (status or {}).get("events", []):
        t, kind, text = float(e["t_s"]) - t0, e["kind"], e["text"]
        if t < 0:
            continue
        if kind == "overload" and "handing the vehicle to PX4" in text:
            out.setdefault("handover", t)
        elif kind == "overload" and "shedding:" in text:
            out.setdefault("shed", t)
        elif kind == "safety" and text.startswith("abort:"):
            out.setdefault("abort", t)
            out.setdefault("abort_text", text)
        elif kind == "safety":
            out.setdefault("other_safety", t)
    return out


@pytest.mark.fault_row(29, "CPU starved (7 % of a core)", unit="s")
def test_row29_cpu_starved_sheds_then_hands_over_to_px4(stack: FlightStack, row: Any) -> None:
    why = quota_unavailable()
    if why:
        pytest.skip(f"the CPU quota {why}")
    f = stack.make(service_fifo_priority=UNIT_FIFO_PRIORITY, debug=False)
    if os.sched_getscheduler(f.svc.pid) != os.SCHED_FIFO:
        pytest.skip("SCHED_FIFO needs CAP_SYS_NICE (root), as the systemd unit grants it")
    fly_up(f)
    time.sleep(1.0)
    safety = load_service_config(f.config).safety
    watch = TruthWatch(f.ports.control, safety.fence_min_enu_m, safety.fence_max_enu_m).start()
    try:
        with CpuQuota(QUOTA_PERCENT, PERIOD_S, (os.cpu_count() or 1) - 1) as quota:
            t0 = time.monotonic()
            quota.add(f.svc.pid)
            watch.since_s = t0
            disarmed = wait_for(lambda: not f.sim.status()["armed"], 40.0, 0.2)
            landed = wait_for(lambda: f.sim.status()["landed"], 5.0, 0.2)
            st = wait_for(lambda: f.client.status(5.0), 20.0, 0.5)
            moved_late = quota.moved_late
    finally:
        watch.stop()
    ev = _overload_events(st, t0)
    modes = [(round(t - t0, 2), m) for t, m, _ in modes_since(f, t0)]
    row.figure(
        ev.get("shed"),
        handover_after_s=ev.get("handover"),
        abort=ev.get("abort_text"),
        px4_modes=modes,
        max_tilt_deg=watch.max_tilt_deg,
        fence_clearance_m=watch.clearance_m,
        max_horizontal_travel_m=watch.drift_m,
        threads_moved_late=moved_late,
    )
    # landed and disarmed, by PX4: Hold, then Land
    assert disarmed and landed, (f.sim.status(), modes, f.log_tail())
    labels = [m for _, m in modes]
    assert "Hold" in labels and "Land" in labels[labels.index("Hold") :], modes
    # the service noticed (shed), then handed over: its abort is the overload rule's
    assert "shed" in ev and "handover" in ev and ev["shed"] < ev["handover"], (ev, st)
    assert "control loop overloaded" in str(ev.get("abort_text")), ev
    # nothing else decided first: no tilt, no fence, no mocap rule before the shedding
    assert ev.get("other_safety", float("inf")) > ev["shed"], (ev, st)
    texts = " ".join(e["text"] for e in (st or {}).get("events", []))
    assert "tilt limit" not in texts and "outside the fence" not in texts, texts
    assert not watch.outside_fence, watch
    assert watch.max_tilt_deg < math.degrees(safety.max_tilt_rad), watch
