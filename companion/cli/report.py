"""``companion report``: the pictures and RMSE table of a flight log."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from companion.cli.common import EXIT_OK, Subcommands, require_extra


def cmd_report(args: argparse.Namespace) -> int:
    require_extra("report", "ground", modules=("matplotlib",))
    from companion.log.reader import flight_files, read_flight_logs
    from companion.report import read_truth_csv, traces_from_log, with_truth, write_report

    path = Path(args.log)
    if not path.is_file():
        print(f"companion report: {path}: no such file", file=sys.stderr)
        return 1
    logs = flight_files(path)  # a rotated flight: <name>.mcap, <name>-002.mcap, ...
    if len(logs) > 1:
        names = ", ".join(p.name for p in logs)
        print(f"companion report: {len(logs)} files of this flight: {names}", file=sys.stderr)
    try:
        data = read_flight_logs(logs)
    except Exception as exc:
        print(f"companion report: {path}: unreadable: {exc}", file=sys.stderr)
        return 1
    traces = traces_from_log(data)
    if data.truncated:
        print(
            f"companion report: {path}: log ends abruptly (killed run?): read up to "
            f"t = {data.last_t_s:.2f} s",
            file=sys.stderr,
        )
    if not traces:
        print(
            f"companion report: {path}: no path or hover of at least 4 s to score", file=sys.stderr
        )
        return 1
    truth_traces: list[Any] = []
    if args.truth:
        try:
            truth = read_truth_csv(args.truth)
        except (OSError, ValueError) as exc:
            print(f"companion report: --truth: {exc}", file=sys.stderr)
            return 1
        truth_traces = [with_truth(t, float(t.extra["t0_s"]), truth) for t in traces]
    out = Path(args.out) if args.out else Path("reports") / path.stem
    files = write_report(traces + truth_traces, out, f"companion report {path.name}")
    results = []
    for i, t in enumerate(traces):
        row: dict[str, Any] = {
            "scenario": t.scenario,
            "controller": t.controller,
            "path": t.path,
            "scored_against": "estimate",
            **t.metrics(),
        }
        if truth_traces:
            m = truth_traces[i].metrics()
            row["truth_rmse_cm"] = m["rmse_cm"]
            row["truth_max_cm"] = m["max_cm"]
            row["truth_rmse_axis_cm"] = m["rmse_axis_cm"]
        results.append(row)
    print(json.dumps({"report": str(out), "files": [str(f) for f in files], "results": results}))
    return EXIT_OK


def register(sub: Subcommands) -> None:
    """``report``'s parser."""
    p = sub.add_parser(
        "report",
        help="pictures and RMSE table of a flight log",
        description="Render a flight log (MCAP) like benchmarks.paper: 3-D path, "
        "errors against time, RMSE table; the flown position is the estimate, and with "
        "--truth also the ground truth (truth_rmse_cm in the JSON).\n\n"
        "exit codes: 0 written; 1 log unreadable or nothing to score; 64 usage; 78 the "
        "[ground] extra (matplotlib) is not installed",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "log", help="flight log (.mcap); any file of a rotated flight reads all its files"
    )
    p.add_argument("--out", help="output folder (default reports/<log name>)")
    p.add_argument(
        "--truth",
        help="a ground-truth track (CSV t_mono_s,x_enu_m,y_enu_m,z_enu_m on the service's "
        "monotonic clock: python -m sim run --truth-log) to score the flight against as well",
    )
    p.set_defaults(fn=cmd_report)
