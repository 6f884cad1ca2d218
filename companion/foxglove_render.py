"""The 3-D scene a flight log shows in Foxglove, drawn with matplotlib (no Foxglove app here).

    python -m companion.foxglove_render LOG.mcap [--out scene.png] [--bodies 6]

It draws only what the log's Foxglove channels carry (:data:`companion.foxglove_msgs.LOG_TOPICS`),
as Foxglove's 3-D panel would, in the ``world`` frame: the fence box (``/scene/fence``: its
LINE_LIST edges), every task's path and target (``/scene/path``), the track of ``base_link``
(``/tf``) and the vehicle's body sketch (``/scene/vehicle``, frame-locked to ``base_link``)
placed by the transform at a few instants. A log without those channels (written before
them) is refused with exit code 1.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion import frames

EXIT_OK = 0
EXIT_NO_SCENE = 1


def _xyz(p: dict[str, Any]) -> list[float]:
    return [float(p["x"]), float(p["y"]), float(p["z"])]


def _rgba(c: dict[str, Any], alpha: float | None = None) -> tuple[float, float, float, float]:
    return (float(c["r"]), float(c["g"]), float(c["b"]), float(c["a"] if alpha is None else alpha))


def _segments(line: dict[str, Any]) -> list[NDArray[np.float64]]:
    """A LinePrimitive's polylines (its pose is the identity in what we log)."""
    pts = np.array([_xyz(p) for p in line["points"]], dtype=float).reshape(-1, 3)
    if line["type"] == 2:  # LINE_LIST: pairs
        return [pts[i : i + 2] for i in range(0, len(pts) - 1, 2)]
    if line["type"] == 1 and len(pts):  # LINE_LOOP
        return [np.vstack([pts, pts[:1]])]
    return [pts]


def transforms(data: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(p (n, 3), q (n, 4) w, x, y, z) of the log's ``/tf`` world -> base_link."""
    tf = [m for m in data.topic("/tf") if m.get("child_frame_id") == "base_link"]
    p = np.array([_xyz(m["translation"]) for m in tf], dtype=float).reshape(-1, 3)
    q = np.array(
        [[m["rotation"][k] for k in ("w", "x", "y", "z")] for m in tf], dtype=float
    ).reshape(-1, 4)
    return p, q


def _draw(
    ax: Any, data: Any, bodies: int, drawn: dict[str, int], fence: bool = True
) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
    """Draw the scene into one 3-D axes; returns the points drawn (fence, flight)."""
    p_tf, q_tf = transforms(data)
    drawn.update(transforms=len(p_tf), fence_edges=0, paths=0, bodies=0)
    fence_pts: list[NDArray[np.float64]] = []
    for msg in data.topic("/scene/fence")[-1:] if fence else []:
        for ent in msg["entities"]:
            for line in ent["lines"]:
                for seg in _segments(line):
                    ax.plot(*seg.T, color=_rgba(line["color"]), lw=1.0)
                    drawn["fence_edges"] += 1
                    fence_pts.append(seg)
    flight_pts = [p_tf]
    paths = data.topic("/scene/path")
    seen: set[str] = set()
    labelled = False
    for msg in paths:
        for ent in msg["entities"]:
            key = repr([ln["points"] for ln in ent["lines"]]) + repr(ent["spheres"])
            if key in seen:
                continue
            seen.add(key)
            for line in ent["lines"]:
                for seg in _segments(line):
                    curve = len(seg) > 2  # the eight; a goto is a 2-point line
                    label = None
                    if curve and not labelled:
                        label, labelled = "task path (/scene/path)", True
                    ax.plot(
                        *seg.T, "-" if curve else ":", color=_rgba(line["color"]),
                        lw=2.2 if curve else 1.2, label=label,
                    )  # fmt: skip
                    drawn["paths"] += 1
                    flight_pts.append(seg)
            for sph in ent["spheres"]:
                c = _xyz(sph["pose"]["position"])
                ax.scatter(*c, color=_rgba(sph["color"]), s=18, depthshade=False)
    ax.plot(*p_tf.T, color=(0.95, 0.45, 0.0, 0.9), lw=1.0, label="base_link track (/tf)")
    body = data.topic("/scene/vehicle")[-1:]
    if body and body[0]["entities"] and bodies > 0:
        ent = body[0]["entities"][0]
        idx = np.linspace(0, len(p_tf) - 1, min(bodies, len(p_tf))).astype(int)
        body_label: str | None = "body (/scene/vehicle, placed by /tf)"
        for k in idx:
            R = frames.quat_to_matrix(q_tf[k])
            for line in ent["lines"]:
                for seg in _segments(line):
                    w = seg @ R.T + p_tf[k]
                    ax.plot(*w.T, color=_rgba(line["color"]), lw=1.6, label=body_label)
                    body_label = None
            for arrow in ent["arrows"]:
                nose = p_tf[k] + R @ np.array([arrow["shaft_length"], 0.0, 0.0])
                ax.plot(*np.array([p_tf[k], nose]).T, color=_rgba(arrow["color"]), lw=1.6)
            drawn["bodies"] += 1
    return fence_pts, flight_pts


def _limits(ax: Any, pts: list[NDArray[np.float64]], margin_m: float = 0.0) -> None:
    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0) - margin_m, allp.max(axis=0) + margin_m
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(np.maximum(hi - lo, 1e-3))
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.view_init(elev=28, azim=-25)


def render(log: Path, out: Path, bodies: int = 6) -> dict[str, int]:
    """Draw ``log``'s Foxglove scene into ``out`` (PNG): the whole scene with the fence,
    and the flight close up. Returns what was drawn; raises ``ValueError`` when the log has
    no Foxglove transforms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from companion.log.reader import read_flight_log

    data = read_flight_log(log)
    if len(transforms(data)[0]) == 0:
        raise ValueError(
            f"{log}: no /tf (foxglove.FrameTransform) messages: not a log with Foxglove channels"
        )
    fig = plt.figure(figsize=(13, 6), dpi=100)
    drawn: dict[str, int] = {}
    whole: Any = fig.add_subplot(1, 2, 1, projection="3d")
    fence, flight = _draw(whole, data, bodies, drawn)
    _limits(whole, fence + flight)
    whole.set_title("world frame with the fence (/scene/fence)", fontsize=10)
    near: Any = fig.add_subplot(1, 2, 2, projection="3d")
    fence_edges = drawn["fence_edges"]
    _draw(near, data, bodies, drawn, fence=False)
    _limits(near, flight, margin_m=0.3)
    near.set_title("the flight close up", fontsize=10)
    near.legend(loc="upper left", fontsize=8)
    drawn["fence_edges"] = fence_edges
    ns = data.metadata.get("namespace", "?")
    fig.suptitle(f"{log.name}: what Foxglove's 3-D panel gets from the log of {ns}", fontsize=11)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return drawn


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m companion.foxglove_render", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("log", help="flight log (.mcap)")
    ap.add_argument("--out", help="PNG to write (default: LOG with .scene.png)")
    ap.add_argument("--bodies", type=int, default=6, help="vehicle bodies drawn along the track")
    args = ap.parse_args(argv)
    log = Path(args.log)
    out = Path(args.out) if args.out else log.with_suffix(".scene.png")
    if not log.is_file():
        print(f"foxglove_render: {log}: no such file", file=sys.stderr)
        return EXIT_NO_SCENE
    try:
        drawn = render(log, out, args.bodies)
    except ValueError as exc:
        print(f"foxglove_render: {exc}", file=sys.stderr)
        return EXIT_NO_SCENE
    print(f"{out}: {drawn}")
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
