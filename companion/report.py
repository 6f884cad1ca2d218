"""Tracking metrics and the report pictures, shared by ``benchmarks.paper`` and
``companion report`` so a simulated benchmark and a logged flight are judged alike.

Metric (docs/paper.md §6): the paper's "norm of the MSE" is reported as the
root-mean-square of the 3-D position error, ``sqrt(mean(|x - x_ref|^2))``, in cm, over the
scored window, with the per-axis RMS and the maximum 3-D error beside it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(slots=True)
class FlightTrace:
    """Flown and reference positions of one flight (world ENU, m) against time (s)."""

    scenario: str
    controller: str
    path: str
    t_s: np.ndarray
    p_enu_m: np.ndarray  # (n, 3) flown (truth in the simulator, estimate in a real log)
    p_ref_enu_m: np.ndarray  # (n, 3) the scenario's reference
    score_from_s: float = 0.0
    score_until_s: float = math.inf
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return f"{self.controller} / {self.path}"

    def scored(self) -> np.ndarray:
        return (self.t_s >= self.score_from_s) & (self.t_s <= self.score_until_s)

    def metrics(self) -> dict[str, float | list[float]]:
        """``rmse_cm``, ``max_cm`` and ``rmse_axis_cm`` over the scored window."""
        mask = self.scored()
        if not np.any(mask):
            raise ValueError(f"{self.scenario} {self.label}: no samples in the scored window")
        e = self.p_enu_m[mask] - self.p_ref_enu_m[mask]
        if not np.all(np.isfinite(e)):
            return {"rmse_cm": math.inf, "max_cm": math.inf, "rmse_axis_cm": [math.inf] * 3}
        n = np.linalg.norm(e, axis=1)
        return {
            "rmse_cm": round(100.0 * float(np.sqrt(np.mean(n**2))), 3),
            "max_cm": round(100.0 * float(np.max(n)), 3),
            "rmse_axis_cm": [round(100.0 * float(x), 3) for x in np.sqrt(np.mean(e**2, axis=0))],
        }


def markdown_table(traces: Sequence[FlightTrace]) -> str:
    lines = [
        "| scenario | controller | path | RMSE 3-D (cm) | max (cm) | RMSE x / y / z (cm) |",
        "|---|---|---|---:|---:|---|",
    ]
    for tr in traces:
        m = tr.metrics()
        axes = " / ".join(f"{v:.2f}" for v in m["rmse_axis_cm"])  # type: ignore[union-attr]
        lines.append(
            f"| {tr.scenario} | {tr.controller} | {tr.path} | {m['rmse_cm']:.2f} | "
            f"{m['max_cm']:.2f} | {axes} |"
        )
    lines.append("")
    lines.append(
        "RMSE is the root-mean-square of the 3-D position error over the scored window "
        "(docs/paper.md §6); the paper reports 1.51 vs 4.14 cm (hover) and 3.37 vs 6.14 cm "
        "(figure-eight at 1.2 m/s) for its controller vs the geometric one."
    )
    return "\n".join(lines) + "\n"


def write_report(traces: Sequence[FlightTrace], out_dir: str | Path, title: str) -> list[Path]:
    """Write, per scenario, a 3-D path picture (the paper's Fig. 2), per-axis errors against
    time (Figs. 3 and 5), and ``table.md``. Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    colours = {"paper": "tab:blue", "geometric": "tab:red", "px4": "tab:green"}
    styles = {"rates": "-", "actuators": "--", "position": ":"}
    for scenario in dict.fromkeys(tr.scenario for tr in traces):
        group = [tr for tr in traces if tr.scenario == scenario]
        fig = plt.figure(figsize=(7, 6))
        ax = fig.add_subplot(projection="3d")
        ref = group[0]
        ax.plot(*ref.p_ref_enu_m.T, "k:", lw=1.5, label="reference")
        for tr in group:
            mask = tr.t_s >= tr.score_from_s
            ax.plot(
                *tr.p_enu_m[mask].T,
                styles.get(tr.path, "-"),
                color=colours.get(tr.controller),
                lw=1.0,
                label=tr.label,
            )
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        ax.set_zlabel("z up (m)")
        ax.set_title(f"{title}: {scenario}, flown path")
        ax.legend(fontsize=7)
        p = out / f"{scenario}-path3d.png"
        fig.savefig(p, dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(p)

        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for tr in group:
            e = 100.0 * (tr.p_enu_m - tr.p_ref_enu_m)
            for i, axis in enumerate(axes):
                axis.plot(
                    tr.t_s,
                    e[:, i],
                    styles.get(tr.path, "-"),
                    color=colours.get(tr.controller),
                    lw=0.9,
                    label=tr.label if i == 0 else None,
                )
        for i, axis in enumerate(axes):
            axis.set_ylabel(f"e_{'xyz'[i]} (cm)")
            axis.axvspan(
                group[0].score_from_s, min(group[0].score_until_s, group[0].t_s[-1]), color="0.93"
            )
            axis.grid(True, lw=0.3)
        axes[-1].set_xlabel("t (s)   (shaded: scored window)")
        axes[0].legend(fontsize=7, ncol=2)
        axes[0].set_title(f"{title}: {scenario}, position error against time")
        p = out / f"{scenario}-errors.png"
        fig.savefig(p, dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(p)
    p = out / "table.md"
    p.write_text(f"# {title}\n\n" + markdown_table(traces))
    written.append(p)
    return written
