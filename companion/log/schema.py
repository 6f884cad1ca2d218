"""The flight log's channels: each topic's schema name and JSON Schema, the service's own
(derived from :mod:`companion.records`) then Foxglove's well-known ones
(:mod:`companion.foxglove_msgs`); all "json" messages with "jsonschema" schemas.

Topics (world ENU / body FLU unless a name says FRD; SI units; every payload also carries
``t_s``, the service's monotonic seconds):

==============  ==========================================================================
``/session``    once: namespace, controller, command path, vehicle, config file, start time
                (:class:`companion.records.SessionRecord`)
``/estimate``   each control tick: ``p_enu_m``, ``v_enu_m_s``, ``q_enu_flu`` (w, x, y, z),
                ``omega_flu_rad_s``, ``a_enu_m_s2`` (:class:`~companion.records.EstimateRecord`)
``/reference``  each control tick: ``p_enu_m``, ``v_enu_m_s``, ``a_enu_m_s2``,
                ``j_enu_m_s3``, ``yaw_enu_rad`` (:class:`~companion.records.ReferenceRecord`)
``/command``    each control tick: ``path``, ``omega_sp_frd_rad_s``, ``thrust_norm``,
                ``torque_norm_frd``, ``sent`` (false: gated by the watchdog or non-finite)
``/mocap``      each mocap sample: ``p_enu_m``, ``q_enu_flu``, ``t_arrival_s``, ``used``
``/timing``     each control tick: ``lateness_s`` (wake-up - deadline), ``compute_s``,
                ``missed`` (deadlines skipped before this tick)
``/mode``       every change: ``kind`` (state, px4_mode, armed, landed, safety, command,
                event), ``old``, ``new``, ``reason``
``/task``       each task start: ``kind`` (takeoff, hover, goto, path_approach, path,
                landing, idle) and its parameters (path: ``name``, ``speed_m_s``,
                ``duration_s``, ``center_enu_m``, ``yaw_enu_rad``, ``start_t_s``)
==============  ==========================================================================

Foxglove's 3-D panel (:mod:`companion.foxglove_msgs`, well-known schemas as JSON): the writer
thread derives from the records above, at :data:`companion.foxglove_msgs.POSE_RATE_HZ`,
``/tf`` (``foxglove.FrameTransform`` world -> base_link, the estimate), ``/pose/estimate``,
``/pose/mocap``, ``/pose/reference`` (``foxglove.PoseInFrame``) and, on change,
``/scene/path`` (the task's path), ``/scene/fence`` (the ``[safety]`` fence box, from
``/session``) and ``/scene/vehicle`` (``foxglove.SceneUpdate``): a log dropped into Foxglove
shows the vehicle, its path and its fence with no setup. ``python -m
companion.foxglove_render LOG`` draws the same scene with matplotlib.
"""

from __future__ import annotations

import json

from companion.foxglove_msgs import LOG_TOPICS, schema_bytes
from companion.records import LOG_RECORDS, json_schema

#: every channel of a log file: topic -> (schema name, JSON Schema bytes)
CHANNELS: dict[str, tuple[str, bytes]] = {
    **{t: (r.SCHEMA_NAME, json.dumps(json_schema(r)).encode()) for t, r in LOG_RECORDS.items()},
    **{topic: (name, schema_bytes(name)) for topic, name in LOG_TOPICS.items()},
}

#: topics whose last message opens every later file of the flight again, so a rotated or
#: resumed file is readable on its own (who flew what, and the task in progress);
#: :func:`companion.log.reader.read_flight_logs` drops the repeats
LATCHED_TOPICS: frozenset[str] = frozenset({"/session", "/task"})
