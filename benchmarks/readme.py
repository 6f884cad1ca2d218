"""The README's benchmark tables, generated from the committed results file.

    .venv/bin/python -m benchmarks.readme [--check]

Reads ``benchmarks/results/paper.json`` and ``paper-x500.json`` (written by ``python -m
benchmarks.paper [--vehicle x500] --results benchmarks/results/...``) and rewrites the
part of ``README.md`` between the ``<!-- paper-tables:begin -->`` and
``<!-- paper-tables:end -->`` markers, and the robustness envelope's table
(``envelope.json``, ``python -m benchmarks.envelope --results ...``) between
``<!-- envelope:begin -->`` and ``<!-- envelope:end -->``. ``--check`` changes nothing and
exits 1 when the README differs from what the files give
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
#: every results file the README shows, in order (the Quadro-XL's first)
RESULTS_FILES = (RESULTS, ROOT / "benchmarks" / "results" / "paper-x500.json")
ENVELOPE = ROOT / "benchmarks" / "results" / "envelope.json"
ENV_BEGIN = "<!-- envelope:begin -->"
ENV_END = "<!-- envelope:end -->"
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
    vehicle = data.get("vehicle", "quadro_xl")
    scenarios = list(dict.fromkeys(r["scenario"] for r in results))
    tunings = list(dict.fromkeys(r.get("tuning", "default") for r in results))
    lines = [
        f"**{vehicle}** (conditions `{data.get('conditions', 'paper')}`). Held-out seeds "
        f"{seeds[0]}..{seeds[-1]} ({len(seeds)}). Gains: *default* the shipped "
        f"`config/gains/default.toml` (chosen by hand on seed {data['tuned_on']['seed']}) and "
        "PX4's `MPC_*` defaults; *tuned* `companion tune`'s, every controller with the same "
        "budget on training seeds and the eight-1.2 and hover scenarios (eight-1.5 is held "
        "out too). Each cell: mean RMSE over the seeds [95 % confidence interval of the mean] "
        "/ largest error of any seed, cm.",
        "",
    ]
    for comp in ("paper", "same-reference"):
        rows = [r for r in results if r["comparison"] == comp]
        if not rows:
            continue
        lines += [f"**{TITLES[comp]}**", ""]
        head = " | ".join(f"{c}, {p}" for c, p in COLUMNS)
        lines += [f"| scenario | gains | {head} |", "|---" * (len(COLUMNS) + 2) + "|"]
        for sc in scenarios:
            for tuning in tunings:
                cells = []
                for c, p in COLUMNS:
                    match = [
                        r
                        for r in rows
                        if r["scenario"] == sc
                        and (r["controller"], r["path"]) == (c, p)
                        and r.get("tuning", "default") == tuning
                    ]
                    cells.append(_cell(match[0] if match else None))
                lines.append(f"| {sc} | {tuning} | " + " | ".join(cells) + " |")
        ratios = [q for q in data.get("ratios", []) if q["comparison"] == comp]
        if ratios:
            lines += [
                "",
                "Ours over each baseline, both with the same gains column (ratio of the means "
                "[95 % bootstrap interval]):",
                "",
            ]
            bases = list(dict.fromkeys((q["ours"], q["baseline"]) for q in ratios))
            lines += ["| scenario | gains | " + " | ".join(f"{o} / {b}" for o, b in bases) + " |"]
            lines += ["|---" * (len(bases) + 2) + "|"]
            for sc in scenarios:
                for tuning in tunings:
                    row = []
                    for o, b in bases:
                        q = [
                            x
                            for x in ratios
                            if x["scenario"] == sc
                            and (x["ours"], x["baseline"]) == (o, b)
                            and x.get("tuning", "default") == tuning
                        ]
                        row.append(_ratio(q[0]) if q else "-")
                    lines.append(f"| {sc} | {tuning} | " + " | ".join(row) + " |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def render_all(datasets: list[dict[str, Any]]) -> str:
    return "\n".join(render(d) for d in datasets)


def render_envelope(data: dict[str, Any]) -> str:
    """Per controller and sweep: the range around the nominal world over which every seed
    flew, and the mean RMSE at its ends."""
    from benchmarks.envelope import SWEEPS

    sweeps = [sw for sw in SWEEPS if any(r["sweep"] == sw for r in data["points"])]
    rmse = {(r["config"], r["sweep"], r["value"]): r["rmse_cm"] for r in data["points"]}
    seeds = data["held_out_seeds"]
    lines = [
        f"{data['vehicle']}, {data['scenario']}, {data['tuning']} gains, {len(seeds)} held-out "
        f"seeds per point ({seeds[0]}..{seeds[-1]}). Each cell: the range over which every seed "
        "flew (no divergence, tilt below 60 deg, error below 1 m) (mean RMSE at its two ends, "
        "cm); `none`: not even the nominal world.",
        "",
        "| controller | " + " | ".join(f"{SWEEPS[s][0]} ({SWEEPS[s][1]})" for s in sweeps) + " |",
        "|---" * (len(sweeps) + 1) + "|",
    ]
    for cfg, per in data["limits"].items():
        cells = []
        for sw in sweeps:
            lo_hi = per.get(sw)
            if lo_hi is None:
                cells.append("-")
            elif lo_hi[0] is None:
                cells.append("none")
            else:
                lo, hi = lo_hi
                a, b = rmse[(cfg, sw, lo)], rmse[(cfg, sw, hi)]
                cells.append(f"{lo:g} .. {hi:g} ({a:.1f}, {b:.1f})")
        lines.append(f"| {cfg} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def rewritten(readme: str, block: str, begin: str = BEGIN, end: str = END) -> str:
    try:
        head, rest = readme.split(begin, 1)
        _, tail = rest.split(end, 1)
    except ValueError as exc:
        raise SystemExit(f"README.md has no {begin} ... {end} block") from exc
    return f"{head}{begin}\n{block}{end}{tail}"


def expected_readme(readme: str) -> str:
    """The README with both generated blocks as the committed results files give them."""
    block = render_all([json.loads(p.read_text()) for p in RESULTS_FILES if p.exists()])
    out = rewritten(readme, block)
    if ENVELOPE.exists():
        env = render_envelope(json.loads(ENVELOPE.read_text()))
        out = rewritten(out, env, ENV_BEGIN, ENV_END)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--check", action="store_true", help="exit 1 if the README differs")
    args = ap.parse_args(argv)
    old = README.read_text()
    new = expected_readme(old)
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
