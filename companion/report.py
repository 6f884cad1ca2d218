"""Tracking metrics and the report pictures, shared by ``benchmarks.paper`` and
``companion report`` so a simulated benchmark and a logged flight are judged alike; and the
flight log's analysis: ``companion report LOG`` turns a log (:mod:`companion.log.reader`)
into :class:`FlightTrace` values (:func:`traces_from_log`), scored against the estimate or,
``--truth``, a ground-truth track (:func:`read_truth_csv`, :func:`with_truth`).

Metric (docs/paper.md §6): the paper's "norm of the MSE" is reported as the
root-mean-square of the 3-D position error, ``sqrt(mean(|x - x_ref|^2))``, in cm, over the
scored window, with the per-axis RMS and the maximum 3-D error beside it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from companion.log.reader import FlightLogData
from companion.planning.references import FigureEight
from companion.records import TaskRecord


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


# --- the flight log's analysis ------------------------------------------------------------

#: hover/goto holds shorter than this are not turned into report traces
MIN_HOLD_S = 4.0
#: a hold's first part (settling) is not scored: min(HOLD_SETTLE_S, half the hold)
HOLD_SETTLE_S = 5.0


def _segments(data: FlightLogData) -> list[tuple[TaskRecord, float]]:
    """Each task record with the time it ended (next task, or the log's end)."""
    tasks = sorted(data.records(TaskRecord), key=lambda m: m.t_s)
    t_end = data.last_t_s
    out = []
    for i, task in enumerate(tasks):
        end = tasks[i + 1].t_s if i + 1 < len(tasks) else t_end
        out.append((task, float(end)))
    return out


def read_truth_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A ground-truth track: a CSV ``t_mono_s,x_enu_m,y_enu_m,z_enu_m`` on the service's
    monotonic clock (the simulator's ``--truth-log``, or a second tracking system mapped to
    it); returns (t (n,), p_enu_m (n, 3)) sorted by time. Raises ``ValueError`` when the
    file has another header or fewer than two finite rows."""
    text = Path(path).read_text().splitlines()
    if not text or text[0].strip() != "t_mono_s,x_enu_m,y_enu_m,z_enu_m":
        raise ValueError(f"{path}: not a truth log (header t_mono_s,x_enu_m,y_enu_m,z_enu_m)")
    rows = []
    for line in text[1:]:
        parts = line.split(",")
        if len(parts) != 4:
            continue  # a line cut short by a killed writer
        try:
            v = [float(x) for x in parts]
        except ValueError:
            continue
        if all(math.isfinite(x) for x in v):
            rows.append(v)
    if len(rows) < 2:
        raise ValueError(f"{path}: fewer than two rows of truth")
    a = np.asarray(rows, dtype=float)
    a = a[np.argsort(a[:, 0], kind="stable")]
    return a[:, 0], a[:, 1:4]


def with_truth(
    trace: FlightTrace, t0_s: float, truth: tuple[np.ndarray, np.ndarray]
) -> FlightTrace:
    """``trace`` (times relative to ``t0_s``) scored against the truth instead of the
    estimate: the truth interpolated at the trace's times; NaN where the truth does not
    cover them (the metrics then say so with an infinite RMSE)."""
    t_truth, p_truth = truth
    t = trace.t_s + t0_s
    inside = (t >= t_truth[0]) & (t <= t_truth[-1])
    p = np.full((t.size, 3), np.nan)
    for k in range(3):
        p[inside, k] = np.interp(t[inside], t_truth, p_truth[:, k])
    return replace(trace, p_enu_m=p, path=f"{trace.path}, truth")


def traces_from_log(data: FlightLogData) -> list[FlightTrace]:
    """Report traces of a log: one per flown path (reference: the path's analytic position,
    e.g. the figure-eight of docs/paper.md eq. (40)) and one per hover/goto hold of at least
    :data:`MIN_HOLD_S`; the "flown" position is the estimate, against the task's reference. Each
    trace's ``extra["t0_s"]`` holds its time origin on the log's monotonic clock."""
    t_est, p_est = data.array("/estimate", "p_enu_m")
    if t_est.size == 0:
        return []
    controller = data.metadata.get("controller", "?")
    cmd_path = data.metadata.get("command_path", "?")
    traces: list[FlightTrace] = []
    for task, t_end in _segments(data):
        kind = task.kind
        if (
            kind == "path"
            and task.name == "figure8"
            and task.duration_s is not None
            and task.speed_m_s is not None
            and task.center_enu_m is not None
        ):
            t0 = task.start_t_s if task.start_t_s is not None else task.t_s
            duration = task.duration_s
            end = min(t_end, t0 + duration)
            mask = (t_est >= t0) & (t_est <= end)
            if np.count_nonzero(mask) < 10:
                continue
            eight = FigureEight(
                task.speed_m_s,
                np.asarray(task.center_enu_m, dtype=float),
                start_time_s=t0,
                duration_s=duration,
                yaw_enu_rad=task.yaw_enu_rad if math.isfinite(task.yaw_enu_rad) else 0.0,
            )
            t = t_est[mask]
            traces.append(
                FlightTrace(
                    scenario=f"eight-{task.speed_m_s:g}",
                    controller=controller,
                    path=cmd_path,
                    t_s=t - t0,
                    p_enu_m=p_est[mask],
                    p_ref_enu_m=eight.positions(t),
                    score_from_s=0.0,
                    score_until_s=end - t0,
                    extra={"t0_s": np.asarray(t0)},
                )
            )
        elif kind in ("hover", "goto") and task.p_enu_m is not None:
            t0 = task.t_s
            if t_end - t0 < MIN_HOLD_S:
                continue
            mask = (t_est >= t0) & (t_est < t_end)  # the next task starts at t_end
            if np.count_nonzero(mask) < 10:
                continue
            target = np.asarray(task.p_enu_m, dtype=float)
            t = t_est[mask]
            traces.append(
                FlightTrace(
                    scenario="hover",
                    controller=controller,
                    path=cmd_path,
                    t_s=t - t0,
                    p_enu_m=p_est[mask],
                    p_ref_enu_m=np.tile(target, (t.size, 1)),
                    score_from_s=min(HOLD_SETTLE_S, 0.5 * (t_end - t0)),
                    extra={"t0_s": np.asarray(t0)},
                )
            )
    return traces
