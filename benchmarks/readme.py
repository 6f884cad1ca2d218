"""The README's benchmark tables, generated from the committed results file.

    .venv/bin/python -m benchmarks.readme [--check]

Reads ``benchmarks/results/paper.json`` (written by ``python -m benchmarks.paper --results
benchmarks/results/paper.json``) and rewrites the part of ``README.md`` between the
``<!-- paper-tables:begin -->`` and ``<!-- paper-tables:end -->`` markers. ``--check``
changes nothing and exits 1 when the README differs from what the file gives
(``tests/unit/test_readme_tables.py`` runs it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "paper.json"
README = ROOT / "README.md"
BEGIN = "<!-- paper-tables:begin -->"
END = "<!-- paper-tables:end -->"

COLUMNS = (
    ("paper", "rates"),
    ("paper", "actuators"),
    ("geometric", "rates"),
    ("geometric", "actuators"),
    ("px4", "position"),
)
TITLES = {
    "paper": "As the paper compared: the baselines get the figure-eight's analytic reference, "
    "the paper controller its MPC plan",
    "same-reference": "The controller alone: every controller flies the same MPC plan",
}


def _cell(r: dict[str, Any] | None) -> str:
    if r is None:
        return "-"
    if r["rmse_cm"] is None:
        return f"diverged ({r['failures']} of {r['seeds']})"
    lo, hi = r["rmse_cm_ci95"]
    return f"{r['rmse_cm']:.2f} [{lo:.2f}, {hi:.2f}] / {r['max_cm']:.1f}"


def _ratio(r: dict[str, Any]) -> str:
    if r["ratio"] is None:
        return "-"
    lo, hi = r["ci95"]
    return f"{r['ratio']:.2f} [{lo:.2f}, {hi:.2f}]"


def render(data: dict[str, Any]) -> str:
    results = data["results"]
    seeds = data["held_out_seeds"]
    scenarios = list(dict.fromkeys(r["scenario"] for r in results))
    lines = [
        f"Held-out seeds {seeds[0]}..{seeds[-1]} ({len(seeds)}; the gains were chosen on seed "
        f"{data['tuned_on']['seed']}). Each cell: mean RMSE over the seeds [95 % confidence "
        "interval of the mean] / largest error of any seed, cm.",
        "",
    ]
    for comp in ("paper", "same-reference"):
        rows = [r for r in results if r["comparison"] == comp]
        if not rows:
            continue
        lines += [f"**{TITLES[comp]}**", ""]
        head = " | ".join(f"{c}, {p}" for c, p in COLUMNS)
        lines += [f"| scenario | {head} |", "|---" * (len(COLUMNS) + 1) + "|"]
        for sc in scenarios:
            cells = []
            for c, p in COLUMNS:
                match = [
                    r
                    for r in rows
                    if r["scenario"] == sc and (r["controller"], r["path"]) == (c, p)
                ]
                cells.append(_cell(match[0] if match else None))
            lines.append(f"| {sc} | " + " | ".join(cells) + " |")
        ratios = [q for q in data.get("ratios", []) if q["comparison"] == comp]
        if ratios:
            lines += [
                "",
                "Ours over each baseline (ratio of the means [95 % bootstrap interval]):",
                "",
            ]
            bases = list(dict.fromkeys((q["ours"], q["baseline"]) for q in ratios))
            lines += ["| scenario | " + " | ".join(f"{o} / {b}" for o, b in bases) + " |"]
            lines += ["|---" * (len(bases) + 1) + "|"]
            for sc in scenarios:
                row = []
                for o, b in bases:
                    q = [
                        x
                        for x in ratios
                        if x["scenario"] == sc and (x["ours"], x["baseline"]) == (o, b)
                    ]
                    row.append(_ratio(q[0]) if q else "-")
                lines.append(f"| {sc} | " + " | ".join(row) + " |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def rewritten(readme: str, block: str) -> str:
    try:
        head, rest = readme.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
    except ValueError as exc:
        raise SystemExit(f"README.md has no {BEGIN} ... {END} block") from exc
    return f"{head}{BEGIN}\n{block}{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--check", action="store_true", help="exit 1 if the README differs")
    ap.add_argument("--results", default=str(RESULTS))
    args = ap.parse_args(argv)
    block = render(json.loads(Path(args.results).read_text()))
    old = README.read_text()
    new = rewritten(old, block)
    if args.check:
        if new != old:
            sys.stderr.write("README.md's benchmark tables differ from the results file: "
                             "python -m benchmarks.readme\n")  # fmt: skip
            return 1
        return 0
    README.write_text(new)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
