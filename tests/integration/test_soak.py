"""The soak of issue 13 item 4, short: ``benchmarks.soak`` for 3 minutes with 1-minute
windows and a flight-log cap small enough to rotate and delete (``max_file_mb`` 2,
``max_total_mb`` 6 against roughly 4-8 MB of log a minute), asserting its goals in forms a
3-minute flight can fail:

* RSS: the slope after a 1-minute warm-up within a loose bound (a leak of a few hundred
  bytes per control tick is tens of MB per hour; 3 minutes cannot resolve 5 MB/h);
* the cap: rotation happened, the oldest files were deleted, every file left is at most
  2 MiB, all of them at most 6 MiB, each one readable and complete with every channel;
* control loop: no upward trend in lateness p99 or missed deadlines, and few misses;
* estimator: its error against the simulator's truth stays bounded in every window;
* the mission ran: every command accepted, no path stuck, MAVLink and Zenoh flowing.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from benchmarks.soak import soak
from companion.log.schema import CHANNELS

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

MINUTES = 3.0
MAX_FILE_MB = 2.0
MAX_TOTAL_MB = 6.0
#: the RSS slope a 3-minute run may show (a steady leak of 1 KB per control tick at
#: 100 Hz is 350 MB/h; RSS noise over 2 minutes is a megabyte or so, i.e. ~30 MB/h)
RSS_BOUND_MB_PER_H = 60.0
#: the estimate against the truth, per window (hover ~1 cm; the eight at 1 m/s a few cm)
ERR_RMS_BOUND_CM = 6.0


def test_soak_three_minutes_nothing_grows(tmp_path: Path) -> None:
    r = soak(
        MINUTES,
        window_min=1.0,
        warmup_min=1.0,
        out=tmp_path / "soak",
        log_overrides={"max_file_mb": MAX_FILE_MB, "max_total_mb": MAX_TOTAL_MB},
        land=False,
        fly_again=False,  # an interruption fails at once (within the budget)
    )
    s, windows = r["summary"], r["windows"]
    assert s["interruptions"] == [], s["interruptions"]  # it stayed in the air
    assert len(windows) == 3 and all(w["ticks"] > 0 for w in windows), windows
    # the mission: every command answered yes, the eights ended, something flowed
    assert s["commands_rejected"] == [] and s["paths_stuck"] == 0, s
    assert s["commands"] >= 6
    for w in windows:
        rates = w["rates_hz"]
        assert rates["mavlink_setpoints_out"] > 50.0 and rates["mavlink_imu_in"] > 50.0, rates
        assert rates["zenoh_mocap_received"] > 50.0, rates
        assert rates["zenoh_telemetry_received"] > 10.0, rates
    # RSS after warm-up
    rss = s["rss"]
    assert rss["slope_mb_per_h"] is not None and rss["slope_mb_per_h"] <= RSS_BOUND_MB_PER_H, rss
    # the cap: rotated, oldest deleted, every file under it and readable
    lg = s["log"]
    assert lg["mb_per_min"] > 0.5, lg
    assert lg["written_mb"] > MAX_TOTAL_MB, lg  # more was written than the cap keeps ...
    assert lg["on_disk_mb"] <= MAX_TOTAL_MB, lg  # ... and the cap held
    files = lg["files"]
    assert len(files) >= 2, files
    assert re.search(r"-\d{3}\.mcap$", files[0]["file"]), files  # the first one deleted
    for f in files:
        assert f["mb"] <= MAX_FILE_MB, f
        assert f["readable"] and f["complete"], f
        assert f["channels"] == len(CHANNELS), f
    assert lg["ok"] and lg["stops"] == [], lg
    # control loop: no upward trend, few misses
    assert s["lateness_p99_ms"]["ok"], s["lateness_p99_ms"]
    missed = s["missed_per_1000_ticks"]
    assert missed["ok"], missed
    assert missed["total"] <= 0.05 * missed["ticks"], missed  # a broken loop misses most
    # the estimator against the truth
    for w in windows:
        assert w["estimator_err_rms_cm"] is not None, w
        assert w["estimator_err_rms_cm"] < ERR_RMS_BOUND_CM, w
