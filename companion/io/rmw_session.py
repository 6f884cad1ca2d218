"""rmw_zenoh entities on a Zenoh session: a node, its publishers, a watch on publishers.

What a ROS 2 node on ``rmw_zenoh_cpp`` does on the wire (``ros2/rmw_zenoh``:
``rmw_zenoh_cpp/src/detail/rmw_node_data.cpp``, ``rmw_publisher_data.cpp``,
``docs/design.md``), done here with the Python binding so the simulator can stand in for a
ROS 2 mocap driver and the service can appear in a ROS 2 graph:

* :class:`RmwNode` declares the node's liveliness token (``NN``) and owns the entities it
  creates; closing it undeclares them all, tokens first (as ``PublisherData::shutdown``);
* :meth:`RmwNode.publisher` declares a Zenoh publisher on the topic's data key and the
  publisher's token (``MP``); :meth:`RmwPublisher.put` sends CDR bytes with the
  33-byte attachment (sequence number from 1, ``CLOCK_REALTIME`` ns, the GID);
* :meth:`RmwNode.subscription_token` announces a subscription (``MS``), so
  ``ros2 topic info`` counts the service among the mocap topic's subscribers;
* :class:`PublisherWatch` follows the ``MP`` tokens of one topic (a liveliness subscriber
  with history on ``@ros2_lv/<domain>/**``, as rmw_zenoh's graph cache does): how many
  publishers announce it right now, and which type hashes they announce.

The key, token and attachment formats are :mod:`companion.io.rmw_zenoh`'s. rmw_zenoh's
``declare_advanced_publisher`` adds a publication cache only for ``TRANSIENT_LOCAL``; the
volatile publishers here are plain Zenoh publishers, which is what a volatile
rmw_zenoh publisher is on the wire. rmw_zenoh picks congestion control DROP unless the
QoS is reliable keep-all; callers choose it here (the simulator keeps BLOCK, which loses no
sample when this VM stalls: docs/facts.md).
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
import threading
import time
from typing import Any

import zenoh

from companion import frames
from companion.io.cdr import OdometryMsg, encode_odometry, stamp_from_seconds
from companion.io.rmw_zenoh import (
    ODOMETRY,
    ODOMETRY_TYPE_HASH,
    Attachment,
    Entity,
    EntityKind,
    Qos,
    Ros2Settings,
    TopicKey,
    dds_type_name,
    encode_attachment,
    graph_key,
    parse_token,
    ros_namespace_for,
)
from companion.types import VehicleState

log = logging.getLogger(__name__)


class RmwNode:
    """A ROS 2 node as rmw_zenoh announces it, on ``session`` (which the caller owns)."""

    def __init__(
        self,
        session: zenoh.Session,
        domain_id: int,
        name: str,
        namespace: str = "/",
        *,
        node_id: int = 0,
    ) -> None:
        self._session = session
        self.domain_id = domain_id
        self.name = name
        self.namespace = namespace
        self.node_id = node_id
        self.zid = str(session.info.zid())
        self._ids = itertools.count(node_id + 1)
        self._lock = threading.Lock()
        self._owned: list[Any] = []  # tokens and publishers, undeclared in reverse order
        self.entity = Entity(
            domain_id, self.zid, node_id, node_id, EntityKind.NODE, name, namespace
        )
        self._own(session.liveliness().declare_token(self.entity.keyexpr()))

    def _own(self, thing: Any) -> Any:
        with self._lock:
            self._owned.append(thing)
        return thing

    def _entity(self, kind: EntityKind, topic: TopicKey, qos: Qos) -> Entity:
        return Entity(
            self.domain_id, self.zid, self.node_id, next(self._ids), kind, self.name,
            self.namespace, topic=topic, qos=qos,
        )  # fmt: skip

    def publisher(
        self,
        topic: str,
        ros_type: str,
        type_hash: str,
        *,
        qos: Qos | None = None,
        congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.DROP,
        express: bool = True,
    ) -> RmwPublisher:
        """A publisher of ``ros_type`` (``pkg/msg/Name``) on ``topic`` with its token."""
        tk = TopicKey(self.domain_id, topic, dds_type_name(ros_type), type_hash)
        entity = self._entity(EntityKind.PUBLISHER, tk, qos or Qos())
        pub = self._own(
            self._session.declare_publisher(
                tk.key, congestion_control=congestion_control, express=express
            )
        )
        self._own(self._session.liveliness().declare_token(entity.keyexpr()))
        return RmwPublisher(pub, tk.key, entity)

    def subscription_token(
        self, topic: str, ros_type: str, type_hash: str, *, qos: Qos | None = None
    ) -> str:
        """Announce a subscription (the subscriber itself is the caller's); its token key."""
        tk = TopicKey(self.domain_id, topic, dds_type_name(ros_type), type_hash)
        key = self._entity(EntityKind.SUBSCRIPTION, tk, qos or Qos()).keyexpr()
        self._own(self._session.liveliness().declare_token(key))
        return key

    def close(self) -> None:
        """Undeclare every token and publisher (idempotent; the session may be closed)."""
        with self._lock:
            owned, self._owned = self._owned, []
        for thing in reversed(owned):
            with contextlib.suppress(Exception):
                thing.undeclare()


class RmwPublisher:
    """One rmw_zenoh publisher: ``put`` adds the attachment (thread-safe)."""

    def __init__(self, publisher: Any, key: str, entity: Entity) -> None:
        self._pub = publisher
        self.key = key
        self.entity = entity
        self.gid = entity.gid()
        self.token = entity.keyexpr()
        self._seq = 1  # PublisherData: sequence_number_(1)
        self._lock = threading.Lock()

    @property
    def sequence_number(self) -> int:
        """The number the next ``put`` carries."""
        return self._seq

    def put(self, payload: bytes) -> None:
        with self._lock:
            seq, self._seq = self._seq, self._seq + 1
        att = encode_attachment(Attachment(seq, time.time_ns(), self.gid))
        self._pub.put(payload, attachment=att)

    def undeclare(self) -> None:
        """Undeclared by its node; here for callers that hold a Zenoh publisher's API."""


class PublisherWatch:
    """The rmw_zenoh publishers (``MP`` tokens) announcing ``topic`` of ``dds_type``.

    The liveliness subscriber's callback runs on a Zenoh thread; the counts are read
    under a lock. ``history=True`` delivers the tokens that exist already."""

    def __init__(self, session: zenoh.Session, domain_id: int, topic: str, dds_type: str) -> None:
        self.topic = topic
        self.dds_type = dds_type
        self._lock = threading.Lock()
        self._alive: dict[str, str] = {}  # token key -> announced type hash
        self._sub: Any = session.liveliness().declare_subscriber(
            graph_key(domain_id), self._on_token, history=True
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        info = parse_token(key)
        if info is None or info.kind != EntityKind.PUBLISHER:
            return
        if info.topic != self.topic or info.dds_type != self.dds_type:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._alive.pop(key, None)
            else:
                self._alive[key] = info.type_hash or ""

    @property
    def publishers(self) -> int:
        with self._lock:
            return len(self._alive)

    def type_hashes(self) -> list[str]:
        with self._lock:
            return sorted(set(self._alive.values()))

    def close(self) -> None:
        sub, self._sub = self._sub, None
        if sub is not None:
            with contextlib.suppress(Exception):
                sub.undeclare()


class OdometryPublisher:
    """The service's estimate as ``nav_msgs/msg/Odometry`` on rmw_zenoh's key (``[ros2]``,
    :class:`companion.io.rmw_zenoh.Ros2Settings`).

    ROS conventions relied on (REP-103, ``nav_msgs/msg/Odometry``'s comments): the world
    frame is ENU and the body frame FLU, which are the estimate's own frames, so the pose
    goes out unchanged; the twist is "in the coordinate frame given by the
    child_frame_id", so the velocity is rotated into the body (``R^T v``). The stamp is
    the estimate's time on ``CLOCK_REALTIME`` (ROS time). Covariances are not estimated:
    zeros. Publishes with congestion control DROP and ``express``: a slow ROS consumer
    never blocks the service's loop."""

    NODE_NAME = "companion"

    def __init__(self, session: zenoh.Session, settings: Ros2Settings, namespace: str) -> None:
        self.settings = settings
        self.topic = settings.topic_for(namespace)
        self.node = RmwNode(
            session, settings.domain_id, self.NODE_NAME, ros_namespace_for(namespace)
        )
        try:
            self.publisher = self.node.publisher(
                self.topic, ODOMETRY, ODOMETRY_TYPE_HASH, qos=Qos(depth=10)
            )
        except BaseException:
            self.node.close()
            raise
        self.key = self.publisher.key
        self.published = 0
        self._last_t = -math.inf

    def publish(self, est: VehicleState | None, realtime_minus_monotonic_s: float) -> bool:
        """Publish ``est`` (monotonic ``t_s``) unless it is ``None``, not finite or already
        sent; True when it went out."""
        if est is None or est.t_s <= self._last_t or not est.is_finite():
            return False
        self._last_t = est.t_s
        sec, nanosec = stamp_from_seconds(est.t_s + realtime_minus_monotonic_s)
        w, x, y, z = (float(v) for v in est.quaternion())
        v_flu_m_s = frames.body_flu_from_world_enu(est.R_enu_flu, est.v_enu_m_s)  # twist: body
        p, om = est.p_enu_m, est.omega_flu_rad_s
        msg = OdometryMsg(
            stamp_sec=sec,
            stamp_nanosec=nanosec,
            frame_id=self.settings.frame_id,
            child_frame_id=self.settings.child_frame_id,
            position_m=(float(p[0]), float(p[1]), float(p[2])),
            orientation_xyzw=(x, y, z, w),
            linear_m_s=(float(v_flu_m_s[0]), float(v_flu_m_s[1]), float(v_flu_m_s[2])),
            angular_rad_s=(float(om[0]), float(om[1]), float(om[2])),
        )
        self.publisher.put(encode_odometry(msg))
        self.published += 1
        return True

    def close(self) -> None:
        self.node.close()
