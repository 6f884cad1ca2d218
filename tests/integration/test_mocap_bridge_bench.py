"""``python -m benchmarks.mocap_bridge``, short: the benchmark runs end to end (its NatNet
server here, ``companion mocap`` as its subprocess, Zenoh on loopback) and its record is
consistent. Behaviour only: no wall-clock thresholds (the machine is shared)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration]

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(120)
def test_benchmark_reports_consistent_latency_counts_and_cpu() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks.mocap_bridge", "--seconds", "4", "--bodies", "3"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=100,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    assert len(lines) > 1, proc.stdout  # a human summary, then the record
    rec = json.loads(lines[-1])

    assert rec["benchmark"] == "mocap_bridge"
    assert (rec["seconds"], rec["rate_hz"], rec["n_bodies"]) == (4.0, 120.0, 3)
    assert rec["cpu_count"] is None or rec["cpu_count"] >= 1
    assert "shared machine" in rec["note"]
    assert rec["bridge_exit_code"] == 0

    sent = rec["sent_frames"]
    assert sent > 0
    assert set(rec["bodies"]) == {"v1", "v2", "v3"}
    for ns, body in rec["bodies"].items():
        assert body["sent"] == sent, ns
        assert 0 < body["received"] <= sent, (ns, body)
        assert body["skipped"] == sent - body["received"], (ns, body)
        # congestion control BLOCK: what the bridge put reaches the subscriber
        assert body["lost_after_bridge"] == 0, (ns, body)
    assert 0 <= rec["frames_reaching_no_body"] <= sent
    assert rec["undecodable"] == 0

    received = sum(b["received"] for b in rec["bodies"].values())
    for name in ("latency_ms", "natnet_send_to_bridge_receipt_ms"):
        lat = rec[name]
        assert lat["n"] == received, name
        vals = [lat["p50"], lat["p90"], lat["p99"], lat["max"]]
        assert all(math.isfinite(v) for v in vals), (name, lat)
        assert lat["p50"] <= lat["p90"] <= lat["p99"] <= lat["max"], (name, lat)
    assert rec["latency_ms"]["p50"] > 0.0
    assert math.isfinite(rec["cross_check_realtime_p50_ms"])

    assert math.isfinite(rec["cpu_percent"]) and rec["cpu_percent"] >= 0.0
    assert math.isfinite(rec["rss_mb"]) and rec["rss_mb"] > 0.0
    # the bridge's own figure, as its status record gives it
    assert math.isfinite(rec["bridge_latency_p50_ms"]) and rec["bridge_latency_p50_ms"] >= 0.0
    # its own counts over its whole run: every body forwarded, none rejected
    final = rec["bridge_final"]
    assert set(final) == {"b1", "b2", "b3"}
    for name, c in final.items():
        assert c["published"] > 0 and c["rejected"] == {}, (name, c)
