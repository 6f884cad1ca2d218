"""Foxglove's well-known messages, as JSON, from the service's poses, tasks and fence (pure).

Used by the flight log (:class:`companion.log.writer.FlightLogWriter`, through
:class:`LogDeriver`, in the writer thread) and by the live server
(:mod:`companion.foxglove_live`), so a log and a live view carry the same messages.

What Foxglove relies on (documentation, checked December 2026):

* A message is recognised as a well-known type by its **schema name** in any supported
  encoding: "You must use the schema names specified above for Foxglove to recognize the
  schema" -- for JSON the names are ``foxglove.FrameTransform``, ``foxglove.PoseInFrame``,
  ``foxglove.SceneUpdate`` (docs.foxglove.dev/docs/sdk/schemas/frame-transform and the
  pages beside it).
* JSON: schema encoding ``jsonschema``, message encoding ``json``, the schema a JSON Schema
  with ``"type": "object"`` (docs.foxglove.dev/docs/getting-started/custom/
  custom-schema-encodings; the same for MCAP files and Foxglove WebSocket).
* Field names and shapes are the SDK's (foxglove/foxglove-sdk ``schemas/jsonschema/
  FrameTransform.json``, ``PoseInFrame.json``, ``SceneUpdate.json``, ``LinePrimitive.json``):
  times are ``{"sec", "nsec"}`` objects, quaternions ``{"x", "y", "z", "w"}``, colours
  ``{"r", "g", "b", "a"}`` in 0..1, ``LinePrimitive.type`` 0 strip / 1 loop / 2 list, an
  entity replaces the earlier one of the same ``id`` on its topic, a zero ``lifetime``
  keeps it until replaced or deleted, ``frame_locked`` entities move with their frame.
  ``tests/unit/test_foxglove_log.py`` parses every message built here against the SDK's
  own protobuf descriptors (``foxglove.messages.*.get_schema()``), field by field.

Why JSON and not the SDK's protobuf encoding: one set of builders serves the log and the
live stream; the onboard service writes its log with the pure-Python ``mcap`` writer and
needs neither ``foxglove-sdk`` (a compiled extension with its own runtime) nor compiled
descriptors on the vehicle; ``read_flight_log``, ``mcap cat --json`` and ``jq`` read every
channel. The price is size: a JSON FrameTransform is about 3x its protobuf encoding before
compression (figures in the README section and :data:`POSE_RATE_HZ`).

Frames: ``world`` is the service's ENU world, ``base_link`` its FLU body (REP-103's
conventions; Foxglove's 3-D panel draws z up), so ``p_enu_m`` and ``q_enu_flu`` are the
transform ``world -> base_link`` as they are; only the quaternion's component order changes
(:func:`companion.frames.quat_wxyz_to_xyzw`).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion import frames
from companion.planning.references import FigureEight

log = logging.getLogger(__name__)

FRAME_WORLD = "world"
FRAME_BODY = "base_link"

#: the 3-D channels (transform, poses) are decimated to this rate: the control loop's
#: 100-200 Hz adds nothing a 3-D view shows, and 30 Hz is the panel's smooth rate
POSE_RATE_HZ = 30.0
#: points of a figure-eight's polyline (one period at most)
PATH_POINTS = 240
DEFAULT_ARM_LENGTH_M = 0.25

Json = dict[str, Any]
Color = tuple[float, float, float, float]

PATH_COLOR: Color = (0.1, 0.6, 1.0, 1.0)
FENCE_COLOR: Color = (1.0, 0.25, 0.2, 1.0)
VEHICLE_COLOR: Color = (0.15, 0.15, 0.15, 1.0)
#: one colour per vehicle of a fleet (the live scene), in this order
FLEET_COLORS: tuple[Color, ...] = (
    (0.1, 0.6, 1.0, 1.0),
    (1.0, 0.55, 0.0, 1.0),
    (0.2, 0.75, 0.3, 1.0),
    (0.8, 0.3, 0.8, 1.0),
    (0.9, 0.8, 0.1, 1.0),
)

# --- JSON Schemas (the SDK's field names; tests check them against its descriptors) ---------


def _obj(title: str, props: dict[str, Any]) -> Json:
    return {"title": title, "type": "object", "properties": props, "required": list(props)}


_NUM = {"type": "number"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}
_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}
_DURATION = {
    "type": "object",
    "title": "duration",
    "properties": {
        "sec": {"type": "integer"},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}
_XYZ = {"x": _NUM, "y": _NUM, "z": _NUM}
_VECTOR3 = _obj("foxglove.Vector3", _XYZ)
_POINT3 = _obj("foxglove.Point3", _XYZ)
_QUATERNION = _obj("foxglove.Quaternion", {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM})
_POSE = _obj("foxglove.Pose", {"position": _VECTOR3, "orientation": _QUATERNION})
_COLOR = _obj("foxglove.Color", {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM})


def _array(items: Json) -> Json:
    return {"type": "array", "items": items}


def _enum(title: str, values: Sequence[tuple[str, int]]) -> Json:
    return {"title": title, "oneOf": [{"title": n, "const": v} for n, v in values]}


_LINE = _obj(
    "foxglove.LinePrimitive",
    {
        "type": _enum("foxglove.LineType", (("LINE_STRIP", 0), ("LINE_LOOP", 1), ("LINE_LIST", 2))),
        "pose": _POSE,
        "thickness": _NUM,
        "scale_invariant": _BOOL,
        "points": _array(_POINT3),
        "color": _COLOR,
        "colors": _array(_COLOR),
        "indices": _array({"type": "integer", "minimum": 0}),
    },
)
_CUBE = _obj("foxglove.CubePrimitive", {"pose": _POSE, "size": _VECTOR3, "color": _COLOR})
_SPHERE = _obj("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VECTOR3, "color": _COLOR})
_CYLINDER = _obj(
    "foxglove.CylinderPrimitive",
    {"pose": _POSE, "size": _VECTOR3, "bottom_scale": _NUM, "top_scale": _NUM, "color": _COLOR},
)
_ARROW = _obj(
    "foxglove.ArrowPrimitive",
    {
        "pose": _POSE,
        "shaft_length": _NUM,
        "shaft_diameter": _NUM,
        "head_length": _NUM,
        "head_diameter": _NUM,
        "color": _COLOR,
    },
)
_TEXT = _obj(
    "foxglove.TextPrimitive",
    {
        "pose": _POSE,
        "billboard": _BOOL,
        "font_size": _NUM,
        "scale_invariant": _BOOL,
        "color": _COLOR,
        "text": _STR,
    },
)
_ENTITY = _obj(
    "foxglove.SceneEntity",
    {
        "timestamp": _TIME,
        "frame_id": _STR,
        "id": _STR,
        "lifetime": _DURATION,
        "frame_locked": _BOOL,
        "metadata": _array(_obj("foxglove.KeyValuePair", {"key": _STR, "value": _STR})),
        "arrows": _array(_ARROW),
        "cubes": _array(_CUBE),
        "spheres": _array(_SPHERE),
        "cylinders": _array(_CYLINDER),
        "lines": _array(_LINE),
        # never sent non-empty here: their items are described loosely
        "triangles": _array({"title": "foxglove.TriangleListPrimitive", "type": "object"}),
        "texts": _array(_TEXT),
        "models": _array({"title": "foxglove.ModelPrimitive", "type": "object"}),
    },
)
_DELETION = _obj(
    "foxglove.SceneEntityDeletion",
    {
        "timestamp": _TIME,
        "type": _enum("foxglove.SceneEntityDeletionType", (("MATCHING_ID", 0), ("ALL", 1))),
        "id": _STR,
    },
)

#: well-known schema name -> its JSON Schema
SCHEMAS: dict[str, Json] = {
    "foxglove.FrameTransform": _obj(
        "foxglove.FrameTransform",
        {
            "timestamp": _TIME,
            "parent_frame_id": _STR,
            "child_frame_id": _STR,
            "translation": _VECTOR3,
            "rotation": _QUATERNION,
        },
    ),
    "foxglove.PoseInFrame": _obj(
        "foxglove.PoseInFrame", {"timestamp": _TIME, "frame_id": _STR, "pose": _POSE}
    ),
    "foxglove.SceneUpdate": _obj(
        "foxglove.SceneUpdate", {"deletions": _array(_DELETION), "entities": _array(_ENTITY)}
    ),
}


def schema_bytes(name: str) -> bytes:
    """The JSON Schema of well-known schema ``name`` as a channel's schema data."""
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()


#: the flight log's Foxglove topics -> schema name (:class:`LogDeriver` writes them)
LOG_TOPICS: dict[str, str] = {
    "/tf": "foxglove.FrameTransform",  # world -> base_link, from /estimate
    "/pose/estimate": "foxglove.PoseInFrame",
    "/pose/mocap": "foxglove.PoseInFrame",
    "/pose/reference": "foxglove.PoseInFrame",
    "/scene/path": "foxglove.SceneUpdate",  # the current task's path (and its target)
    "/scene/fence": "foxglove.SceneUpdate",  # [safety] fence_min_enu_m .. fence_max_enu_m
    "/scene/vehicle": "foxglove.SceneUpdate",  # a body sketch locked to base_link
}

# --- message builders ----------------------------------------------------------------------


def stamp(unix_ns: int) -> Json:
    """A Foxglove time (``{"sec", "nsec"}``) of UNIX nanoseconds."""
    sec, nsec = divmod(int(unix_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


_ZERO_DURATION = {"sec": 0, "nsec": 0}  # an entity's lifetime: until replaced or deleted


def _vec(v: ArrayLike) -> Json:
    a = np.asarray(v, dtype=float)
    return {"x": float(a[0]), "y": float(a[1]), "z": float(a[2])}


def _quat(q_wxyz: ArrayLike) -> Json:
    x, y, z, w = frames.quat_wxyz_to_xyzw(np.asarray(q_wxyz, dtype=float))
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


def _color(c: Color) -> Json:
    return {"r": c[0], "g": c[1], "b": c[2], "a": c[3]}


_IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])


def _pose(p: ArrayLike, q_wxyz: ArrayLike = _IDENTITY_Q) -> Json:
    return {"position": _vec(p), "orientation": _quat(q_wxyz)}


def finite_pose(p: Any, q: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """``(p (3,), q (4,) w, x, y, z unit)`` when both are finite and ``q`` has a direction,
    else ``None`` (a ``null`` from JSON, an estimator without a fix)."""
    try:
        pa = np.asarray(p, dtype=float)
        qa = np.asarray(q, dtype=float)
    except (TypeError, ValueError):
        return None
    if (
        pa.shape != (3,)
        or qa.shape != (4,)
        or not (np.all(np.isfinite(pa)) and np.all(np.isfinite(qa)))
    ):
        return None
    n = float(np.linalg.norm(qa))
    if n < 1e-9:
        return None
    return pa, qa / n


def frame_transform(
    unix_ns: int, p_enu_m: ArrayLike, q_enu_flu: ArrayLike, child: str = FRAME_BODY
) -> Json:
    """``foxglove.FrameTransform`` world -> ``child`` (the body at ``p_enu_m``, ``q_enu_flu``)."""
    return {
        "timestamp": stamp(unix_ns),
        "parent_frame_id": FRAME_WORLD,
        "child_frame_id": child,
        "translation": _vec(p_enu_m),
        "rotation": _quat(q_enu_flu),
    }


def pose_in_frame(unix_ns: int, p_enu_m: ArrayLike, q_enu_flu: ArrayLike) -> Json:
    """``foxglove.PoseInFrame`` in the world frame."""
    return {"timestamp": stamp(unix_ns), "frame_id": FRAME_WORLD, "pose": _pose(p_enu_m, q_enu_flu)}


def q_of_yaw(yaw_enu_rad: float) -> NDArray[np.float64]:
    """The level attitude of a reference's yaw (w, x, y, z)."""
    return frames.matrix_to_quat(frames.R_from_euler_zyx(0.0, 0.0, float(yaw_enu_rad)))


def _line(kind: int, points: NDArray[np.float64], color: Color, thickness_m: float) -> Json:
    return {
        "type": kind,
        "pose": _pose(np.zeros(3)),
        "thickness": thickness_m,
        "scale_invariant": False,
        "points": [_vec(p) for p in points],
        "color": _color(color),
        "colors": [],
        "indices": [],
    }


def entity(
    unix_ns: int,
    entity_id: str,
    *,
    frame_id: str = FRAME_WORLD,
    frame_locked: bool = False,
    **primitives: list[Json],
) -> Json:
    """A ``foxglove.SceneEntity``; ``primitives``: ``lines=[...]``, ``cubes=[...]``, ..."""
    out: Json = {
        "timestamp": stamp(unix_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": dict(_ZERO_DURATION),
        "frame_locked": frame_locked,
        "metadata": [],
    }
    for kind in (
        "arrows",
        "cubes",
        "spheres",
        "cylinders",
        "lines",
        "triangles",
        "texts",
        "models",
    ):
        out[kind] = primitives.pop(kind, [])
    if primitives:
        raise ValueError(f"unknown primitive kinds {sorted(primitives)}")
    return out


def scene_update(
    entities: Sequence[Json] = (), deletions: Sequence[str] = (), unix_ns: int = 0
) -> Json:
    """A ``foxglove.SceneUpdate``: ``entities`` added or replaced, the ids in ``deletions``
    removed (MATCHING_ID, entities older than ``unix_ns``)."""
    return {
        "deletions": [{"timestamp": stamp(unix_ns), "type": 0, "id": i} for i in deletions],
        "entities": list(entities),
    }


#: the fence box's 12 edges, as corner index pairs (corner bit k: max along axis k)
_BOX_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]


def fence_entity(
    unix_ns: int, lo_enu_m: ArrayLike, hi_enu_m: ArrayLike, entity_id: str = "fence",
    color: Color = FENCE_COLOR,
) -> Json:  # fmt: skip
    """The geofence box: a faint cube and its 12 edges (world frame)."""
    lo, hi = np.asarray(lo_enu_m, dtype=float), np.asarray(hi_enu_m, dtype=float)
    corners = np.array([[(hi if (i >> k) & 1 else lo)[k] for k in range(3)] for i in range(8)])
    edges = np.array([corners[i] for pair in _BOX_EDGES for i in pair])
    cube = {
        "pose": _pose(0.5 * (lo + hi)),
        "size": _vec(hi - lo),
        "color": _color((*color[:3], 0.06)),
    }
    return entity(unix_ns, entity_id, cubes=[cube], lines=[_line(2, edges, color, 0.015)])


def vehicle_entity(
    unix_ns: int,
    arm_length_m: float = DEFAULT_ARM_LENGTH_M,
    *,
    frame_id: str = FRAME_BODY,
    entity_id: str = "vehicle",
    label: str = "",
    color: Color = VEHICLE_COLOR,
) -> Json:
    """A quadrotor sketch in its body frame (``frame_locked``: it moves with the transform):
    four arms in an X, a disc per rotor, a red arrow forward (+x, FLU), and ``label``."""
    a = (
        float(arm_length_m)
        if math.isfinite(arm_length_m) and arm_length_m > 0
        else DEFAULT_ARM_LENGTH_M
    )
    tips = [a * np.array([math.cos(t), math.sin(t), 0.0]) for t in np.radians([45, 135, 225, 315])]
    arms = np.array([p for tip in tips for p in (np.zeros(3), tip)])
    d = 0.9 * a  # rotor disc diameter
    rotors = [
        {"pose": _pose(tip), "size": _vec([d, d, 0.01]), "bottom_scale": 1.0, "top_scale": 1.0,
         "color": _color((*color[:3], 0.35))}
        for tip in tips
    ]  # fmt: skip
    arrow = {
        "pose": _pose(np.zeros(3)),
        "shaft_length": 0.8 * a,
        "shaft_diameter": 0.02,
        "head_length": 0.25 * a,
        "head_diameter": 0.06,
        "color": _color((0.9, 0.1, 0.1, 1.0)),
    }
    texts = []
    if label:
        texts.append(
            {"pose": _pose([0.0, 0.0, 0.25]), "billboard": True, "font_size": 14.0,
             "scale_invariant": True, "color": _color((1.0, 1.0, 1.0, 1.0)), "text": label}
        )  # fmt: skip
    return entity(
        unix_ns, entity_id, frame_id=frame_id, frame_locked=True,
        lines=[_line(2, arms, color, 0.025)], cylinders=rotors, arrows=[arrow], texts=texts,
    )  # fmt: skip


def task_geometry(
    task: Mapping[str, Any], p_from_enu_m: ArrayLike | None = None
) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
    """The polyline and target of a task record (a ``/task`` log record or telemetry's
    ``task``): a figure-eight path (docs/paper.md eq. (40), one period at most of its duration),
    or the straight line from ``p_from_enu_m`` to a goto/take-off/approach target; the
    target point of every task that has one. ``(None, None)`` for idle or a record that
    does not parse."""
    try:
        kind = task.get("kind")
        if kind == "path" and task.get("name") == "figure8":
            duration = task.get("duration_s")
            eight = FigureEight(
                float(task["speed_m_s"]),
                np.asarray(task["center_enu_m"], dtype=float),
                start_time_s=float(task["start_t_s"]),
                duration_s=None if duration is None else float(duration),
                yaw_enu_rad=float(task.get("yaw_enu_rad") or 0.0),
            )
            span = eight.period_s if duration is None else min(float(duration), eight.period_s)
            t = eight.start_time_s + np.linspace(0.0, span, PATH_POINTS)
            pts = eight.positions(t)
            return pts, pts[-1].copy()
        target = task.get("p_enu_m")
        if target is None or kind == "idle":
            return None, None
        p = np.asarray(target, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            return None, None
        line = None
        if kind in ("takeoff", "goto", "path_approach") and p_from_enu_m is not None:
            p0 = np.asarray(p_from_enu_m, dtype=float)
            if p0.shape == (3,) and np.all(np.isfinite(p0)):
                line = np.array([p0, p])
        return line, p
    except (KeyError, TypeError, ValueError):
        return None, None


def path_entity(
    unix_ns: int,
    points: NDArray[np.float64] | None,
    target: NDArray[np.float64] | None,
    entity_id: str = "path",
    color: Color = PATH_COLOR,
) -> Json:
    """The task's path as a line strip (world frame) and its target as a small sphere."""
    lines = [] if points is None else [_line(0, points, color, 0.02)]
    spheres = []
    if target is not None:
        spheres.append({"pose": _pose(target), "size": _vec([0.08] * 3), "color": _color(color)})
    return entity(unix_ns, entity_id, lines=lines, spheres=spheres)


def task_key(task: Mapping[str, Any]) -> str:
    """What identifies a task record (its fields but the running ``age_s``)."""
    return json.dumps({k: v for k, v in task.items() if k != "age_s"}, sort_keys=True, default=str)


def vec3_of(value: Any) -> NDArray[np.float64] | None:
    """Three finite numbers from a list or its JSON text (the log's ``/session`` strings)."""
    try:
        v = json.loads(value) if isinstance(value, str) else value
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return None
    return a if a.shape == (3,) and bool(np.all(np.isfinite(a))) else None


def float_of(value: Any, default: float) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        return default
    return x if math.isfinite(x) else default


# --- the flight log's derivation -------------------------------------------------------------


class LogDeriver:
    """Derives the log's Foxglove messages (:data:`LOG_TOPICS`) from the records the
    service logs, in the flight-log writer thread (the control loop does nothing more):

    * ``/estimate`` -> ``/tf`` (world -> base_link) and ``/pose/estimate``; ``/mocap`` ->
      ``/pose/mocap``; ``/reference`` -> ``/pose/reference`` (level, at the reference yaw):
      each decimated to ``rate_hz`` on a fixed time grid (the first record of each
      ``1 / rate_hz`` slot; a slot whose first pose is not finite stays empty), and only
      the records kept are converted (the writer thread's cost stays small);
    * ``/session`` (its ``fence_min_enu_m`` / ``fence_max_enu_m`` / ``arm_length_m``) ->
      ``/scene/fence`` and ``/scene/vehicle``; ``/task`` -> ``/scene/path`` (the entity
      ``path`` replaced at each task; deleted when the vehicle is idle).

    A rotated file gets its scene from the ``/session`` and ``/task`` records the writer
    repeats at the start of every file (``companion.log.schema.LATCHED_TOPICS``).
    :meth:`derive` never raises: a record it cannot use is counted in :attr:`errors` (and
    logged once); the record itself is logged as it is.
    """

    def __init__(self, rate_hz: float = POSE_RATE_HZ) -> None:
        if not rate_hz > 0.0:
            raise ValueError(f"rate_hz = {rate_hz!r} must be > 0")
        self.rate_hz = float(rate_hz)
        self.errors = 0
        self.derived = 0
        self._slot: dict[str, int] = {}
        self._p_last_raw: Any = None  # the last estimate's p_enu_m, as logged

    def rearm(self) -> None:
        """A new file was started: its first poses are written whatever the grid."""
        self._slot.clear()

    def _due(self, topic: str, t_s: float) -> bool:
        slot = math.floor(t_s * self.rate_hz)
        if self._slot.get(topic) == slot:
            return False
        self._slot[topic] = slot
        return True

    def derive(
        self, topic: str, t_s: float, payload: Mapping[str, Any], unix_ns: int
    ) -> list[tuple[str, Json]]:
        """The Foxglove messages (topic, JSON body) that the record ``topic`` at ``t_s``
        (monotonic s; ``unix_ns`` its UNIX time) adds to the log."""
        try:
            out = self._derive(topic, t_s, payload, unix_ns)
        except Exception:  # a bug or a record of an unexpected shape: never the log's end
            self.errors += 1
            if self.errors == 1:
                log.exception("Foxglove derivation failed on a %s record (logged as it is)", topic)
            return []
        self.derived += len(out)
        return out

    def _derive(
        self, topic: str, t_s: float, payload: Mapping[str, Any], unix_ns: int
    ) -> list[tuple[str, Json]]:
        out: list[tuple[str, Json]] = []
        if not math.isfinite(t_s):
            return out
        if topic == "/estimate":
            self._p_last_raw = payload.get("p_enu_m")  # a goto's line starts here
            if self._due(topic, t_s):
                pq = finite_pose(self._p_last_raw, payload.get("q_enu_flu"))
                if pq is not None:
                    out.append(("/tf", frame_transform(unix_ns, *pq)))
                    out.append(("/pose/estimate", pose_in_frame(unix_ns, *pq)))
        elif topic == "/mocap":
            if self._due(topic, t_s):
                pq = finite_pose(payload.get("p_enu_m"), payload.get("q_enu_flu"))
                if pq is not None:
                    out.append(("/pose/mocap", pose_in_frame(unix_ns, *pq)))
        elif topic == "/reference":
            if self._due(topic, t_s):
                yaw = float_of(payload.get("yaw_enu_rad"), math.nan)
                q = q_of_yaw(yaw) if math.isfinite(yaw) else None
                pq = finite_pose(payload.get("p_enu_m"), q)
                if pq is not None:
                    out.append(("/pose/reference", pose_in_frame(unix_ns, *pq)))
        elif topic == "/task":
            pts, target = task_geometry(payload, vec3_of(self._p_last_raw))
            if pts is None and target is None:
                out.append(("/scene/path", scene_update(deletions=["path"], unix_ns=unix_ns)))
            else:
                out.append(("/scene/path", scene_update([path_entity(unix_ns, pts, target)])))
        elif topic == "/session":
            lo = vec3_of(payload.get("fence_min_enu_m"))
            hi = vec3_of(payload.get("fence_max_enu_m"))
            if lo is not None and hi is not None and bool(np.all(hi > lo)):
                out.append(("/scene/fence", scene_update([fence_entity(unix_ns, lo, hi)])))
            arm = float_of(payload.get("arm_length_m"), DEFAULT_ARM_LENGTH_M)
            out.append(("/scene/vehicle", scene_update([vehicle_entity(unix_ns, arm)])))
        return out
