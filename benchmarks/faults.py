"""The fault matrix of issue 6, flown and summarised.

    .venv/bin/python -m benchmarks.faults [-k EXPR] [--json-out FILE]

Runs the tests in ``tests/faults`` (each row flies the real stack: service + MAVSDK +
Zenoh + ``sim.autopilot`` + JSBSim, injects its fault and asserts the safe behaviour),
shows each row as it finishes on stderr, and prints as its last line::

    {"benchmark": "faults", "rows": [{"id": 1, "fault": "...", "passed": true,
      "figure": ..., "unit": "...", "tests": 1, "details": {...}}, ...]}

A row proven by several tests (row 7: two frames on the ground and one in flight) passes
when all of them pass; its figure is then a dict by test. A row no test ran is reported
with ``passed: false`` and ``"error": "not run"``. Exit code 0 when every row passed.
The same tests run in ``make test`` (marker ``faults``); this is the on-demand summary.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
ROWS = 29


def _short(test: str) -> str:
    name = test.rsplit("::", 1)[-1]
    return name.split("_", 1)[1] if name.startswith("test_row") else name


def summarise(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per row id 1..ROWS from the per-test records (see tests/faults/conftest.py)."""
    by_id: dict[int, list[dict[str, Any]]] = {}
    for r in records:
        by_id.setdefault(int(r["id"]), []).append(r)
    rows: list[dict[str, Any]] = []
    for i in range(1, ROWS + 1):
        recs = sorted(by_id.get(i, []), key=lambda r: r["test"])
        if not recs:
            rows.append(
                {"id": i, "fault": "", "passed": False, "figure": None, "unit": "",
                 "tests": 0, "error": "not run"}
            )  # fmt: skip
            continue
        one = len(recs) == 1
        row: dict[str, Any] = {
            "id": i,
            "fault": recs[0]["fault"],
            "passed": all(r["passed"] for r in recs),
            "figure": recs[0]["figure"] if one else {_short(r["test"]): r["figure"] for r in recs},
            "unit": recs[0]["unit"],
            "tests": len(recs),
            "details": recs[0]["details"]
            if one
            else {_short(r["test"]): r["details"] for r in recs},
        }
        errors = [f"{_short(r['test'])}: {r['error']}" for r in recs if r.get("error")]
        if errors:
            row["error"] = "; ".join(errors)
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-k", dest="select", default="", help="pytest -k expression (subset)")
    ap.add_argument("--json-out", type=Path, help="also write the summary JSON here")
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="faults-") as tmp:
        results = Path(tmp) / "rows.jsonl"
        results.touch()
        log = Path(tmp) / "pytest.log"
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/faults"]
        if args.select:
            cmd += ["-k", args.select]
        env = {**os.environ, "FAULTS_RESULTS": str(results)}
        t0 = time.monotonic()
        print(f"faults: running {' '.join(cmd[2:])} (log {log})", file=sys.stderr, flush=True)
        with open(log, "w") as out:
            proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT)
            seen = 0
            while True:
                done = proc.poll() is not None
                lines = results.read_text().splitlines()
                for line in lines[seen:]:
                    r = json.loads(line)
                    mark = "pass" if r["passed"] else "FAIL"
                    print(
                        f"[{time.monotonic() - t0:6.0f} s] row {r['id']:>2} {mark} "
                        f"{json.dumps(r['figure'])} {r['unit']}  {_short(r['test'])}",
                        file=sys.stderr,
                        flush=True,
                    )
                seen = len(lines)
                if done:
                    break
                time.sleep(0.5)
        records = [json.loads(x) for x in results.read_text().splitlines()]
        if proc.returncode not in (0, 1):
            print(log.read_text()[-3000:], file=sys.stderr)
        elif proc.returncode == 1:
            tail = [x for x in log.read_text().splitlines() if x.startswith(("FAILED", "ERROR"))]
            print("\n".join(tail), file=sys.stderr)
    rows = summarise(records)
    if args.select:  # a subset: report the rows that ran
        rows = [r for r in rows if r["tests"]]
    summary = {"benchmark": "faults", "wall_s": round(time.monotonic() - t0, 1), "rows": rows}
    text = json.dumps(summary)
    if args.json_out:
        args.json_out.write_text(text + "\n")
    passed = sum(r["passed"] for r in rows)
    print(f"faults: {passed}/{len(rows)} rows passed", file=sys.stderr)
    print(text)
    return 0 if rows and passed == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
