"""ROS 2 interop through rmw_zenoh's wire format, without Zenoh (pure: no sockets, no clocks).

``offboard.bus.zenoh_bus`` (with ``bus.ros2.enabled``) publishes the vehicle state as a
``nav_msgs/msg/Odometry`` on the key an ``rmw_zenoh_cpp`` subscription listens to, with the
attachment rmw_zenoh sends, and declares the liveliness tokens its graph cache reads, so a
ROS 2 node running ``RMW_IMPLEMENTATION=rmw_zenoh_cpp`` on the same Zenoh router can see the
vehicle without a bridge. This module builds those strings and bytes.

Formats (rmw_zenoh ``docs/design.md`` and ``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp``,
``attachment_helpers.cpp``, ``rmw_publisher_data.cpp``, ``qos.cpp`` of its rolling branch):

- data key: ``<domain_id>/<fully qualified topic, leading and trailing '/' stripped>/
  <DDS type name>/<type hash>``, e.g.
  ``0/v1/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_3cc9...c6e0``;
- publisher token: ``@ros2_lv/<domain_id>/<zid>/<node_id>/<entity_id>/MP/<enclave>/<namespace>/
  <node>/<topic>/<type>/<hash>/<qos>``, node token ``@ros2_lv/<domain_id>/<zid>/<node_id>/
  <node_id>/NN/<enclave>/<namespace>/<node>``, every name "mangled" ('/' -> '%'; the
  default enclave "/" and the root namespace "/" become "%");
- qos: ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
  <liveliness>,<lease s>,<ns>``, each number left empty where it equals rmw_zenoh's default
  (RELIABLE, VOLATILE, KEEP_LAST, depth 42, infinite durations, AUTOMATIC);
- attachment (zenoh-ext serialisation): sequence number int64 LE (from 1), source timestamp
  int64 LE (ns since the UNIX epoch), the GID length as one byte (16), the 16 GID bytes;
- payload: CDR, the 4-byte encapsulation header ``00 01 00 00`` (little-endian plain CDR)
  then the message, primitives aligned to their size counted from after the header.

Frames (REP-103, REP-105): internally NED world and FRD body; ROS wants ENU and FLU. The
message's ``header.frame_id`` (default "map") is the world frame in ENU, ``child_frame_id``
(default "base_link") the body in FLU. ``pose`` is the body's pose in the world frame;
``twist`` is in the child frame as nav_msgs/Odometry specifies (body velocity and body
rates, FLU). The covariances are all zero: the controller has no estimate of them.
``header.stamp`` is the vehicle's clock (``VehicleState.t_s``, e.g. seconds since the
autopilot booted), not the UNIX epoch; the attachment's source timestamp is the wall clock
at publishing, as rmw_zenoh does.

The publisher GID: rmw_zenoh hashes the token's key expression with XXH3-128; this module
takes the first 16 bytes of its SHA-256 instead (a stable, unique-per-token id; a receiver
only compares GIDs with each other, not with one it recomputes).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import struct
from typing import Any, Optional, Sequence

import numpy as np

# --- the type ----------------------------------------------------------------------------

ODOMETRY = "nav_msgs/msg/Odometry"
#: REP-2011 hash of nav_msgs/msg/Odometry (Iron, Jazzy, Kilted, Rolling: the message has not
#: changed). Computed by :func:`type_hash` below; equal to rosbags' ``hash_rihs01`` and to the
#: ``nav_msgs__msg__Odometry__EXPECTED_HASH`` that rosidl_generator_c writes (tests/edges/test_ros2.py).
ODOMETRY_TYPE_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
#: what rmw_zenoh on Humble (no type hashes in that distribution) puts in place of a hash
HUMBLE_TYPE_HASH = "TypeHashNotSupported"

# type_description_interfaces/msg/FieldType ids used below
_NESTED, _INT32, _UINT32, _DOUBLE, _STRING, _DOUBLE_ARRAY = 1, 6, 7, 11, 17, 59

# (field, type id, capacity, nested type) in .msg order
_V3 = [("x", _DOUBLE, 0, ""), ("y", _DOUBLE, 0, ""), ("z", _DOUBLE, 0, "")]
TYPES: dict[str, list[tuple[str, int, int, str]]] = {
    "builtin_interfaces/msg/Time": [("sec", _INT32, 0, ""), ("nanosec", _UINT32, 0, "")],
    "std_msgs/msg/Header": [("stamp", _NESTED, 0, "builtin_interfaces/msg/Time"), ("frame_id", _STRING, 0, "")],
    "geometry_msgs/msg/Point": _V3,
    "geometry_msgs/msg/Vector3": _V3,
    "geometry_msgs/msg/Quaternion": _V3 + [("w", _DOUBLE, 0, "")],
    "geometry_msgs/msg/Pose": [("position", _NESTED, 0, "geometry_msgs/msg/Point"),
                               ("orientation", _NESTED, 0, "geometry_msgs/msg/Quaternion")],
    "geometry_msgs/msg/PoseWithCovariance": [("pose", _NESTED, 0, "geometry_msgs/msg/Pose"),
                                             ("covariance", _DOUBLE_ARRAY, 36, "")],
    "geometry_msgs/msg/Twist": [("linear", _NESTED, 0, "geometry_msgs/msg/Vector3"),
                                ("angular", _NESTED, 0, "geometry_msgs/msg/Vector3")],
    "geometry_msgs/msg/TwistWithCovariance": [("twist", _NESTED, 0, "geometry_msgs/msg/Twist"),
                                              ("covariance", _DOUBLE_ARRAY, 36, "")],
    ODOMETRY: [("header", _NESTED, 0, "std_msgs/msg/Header"), ("child_frame_id", _STRING, 0, ""),
               ("pose", _NESTED, 0, "geometry_msgs/msg/PoseWithCovariance"),
               ("twist", _NESTED, 0, "geometry_msgs/msg/TwistWithCovariance")],
}


def _individual(name: str) -> dict:
    return {"type_name": name,
            "fields": [{"name": f, "type": {"type_id": t, "capacity": c, "string_capacity": 0, "nested_type_name": n}}
                       for f, t, c, n in TYPES[name]]}


def type_description(name: str) -> dict:
    """The TypeDescription of REP-2011 (without default values): the type and every type it
    references, transitively, sorted by name."""
    refs: set[str] = set()
    todo = [n for *_, n in TYPES[name] if n]
    while todo:
        t = todo.pop()
        if t not in refs:
            refs.add(t)
            todo += [n for *_, n in TYPES[t] if n]
    return {"type_description": _individual(name), "referenced_type_descriptions": [_individual(t) for t in sorted(refs)]}


def type_hash(name: str = ODOMETRY) -> str:
    """RIHS01: SHA-256 of the type description as JSON with Python's separators (', ', ': '),
    keys in declaration order, ASCII (rosidl_generator_type_description.calculate_type_hash)."""
    text = json.dumps(type_description(name), ensure_ascii=True, allow_nan=False, indent=None,
                      separators=(", ", ": "), sort_keys=False)
    return "RIHS01_" + hashlib.sha256(text.encode("utf-8")).hexdigest()


def dds_type_name(name: str) -> str:
    """``pkg/msg/Type`` -> ``pkg::msg::dds_::Type_`` (the name rmw_zenoh puts in keys)."""
    pkg, kind, typ = name.split("/")
    return f"{pkg}::{kind}::dds_::{typ}_"


# --- names and keys ------------------------------------------------------------------------

_TOKEN = r"[A-Za-z_][A-Za-z0-9_]*"
_NAMESPACE = re.compile(rf"/|(/{_TOKEN})+")
_NODE = re.compile(_TOKEN)
_TOPIC = re.compile(rf"/?{_TOKEN}(/{_TOKEN})*")
_HASH = re.compile(r"RIHS01_[0-9a-f]{64}")


def namespace_error(ns: Any) -> Optional[str]:
    """Why ``ns`` is not an absolute ROS namespace (``/`` or ``/a/b``), or None."""
    if not isinstance(ns, str) or not _NAMESPACE.fullmatch(ns):
        return (f"must be an absolute ROS namespace like /v1 (tokens of letters, digits and _, "
                f"not starting with a digit, no trailing /), got {ns!r}")
    return None


def node_name_error(name: Any) -> Optional[str]:
    if not isinstance(name, str) or not _NODE.fullmatch(name):
        return f"must be a ROS node name (letters, digits and _, not starting with a digit), got {name!r}"
    return None


def topic_error(topic: Any) -> Optional[str]:
    if not isinstance(topic, str) or not _TOPIC.fullmatch(topic):
        return (f"must be a ROS topic name like odom (relative to the namespace) or /v1/odom "
                f"(tokens of letters, digits and _, not starting with a digit), got {topic!r}")
    return None


def type_hash_error(h: Any) -> Optional[str]:
    if not isinstance(h, str) or not (_HASH.fullmatch(h) or h == HUMBLE_TYPE_HASH):
        return f"must be RIHS01_ and 64 hex digits, or {HUMBLE_TYPE_HASH} (Humble), got {h!r}"
    return None


def frame_error(frame: Any) -> Optional[str]:
    if not isinstance(frame, str) or not frame or not frame.isprintable():
        return f"must be a non-empty printable frame name, got {frame!r}"
    return None


def fully_qualified(namespace: str, topic: str) -> str:
    """``/ns`` + ``odom`` -> ``/ns/odom``; an absolute topic stays as it is."""
    if topic.startswith("/"):
        return topic
    return f"/{topic}" if namespace == "/" else f"{namespace}/{topic}"


def mangle(name: str) -> str:
    """rmw_zenoh's ``mangle_name``: every '/' becomes '%'."""
    return name.replace("/", "%")


def topic_keyexpr(domain_id: int, fq_topic: str, type_name: str = ODOMETRY,
                  hash_: str = ODOMETRY_TYPE_HASH) -> str:
    """The key a publisher puts to (``TopicInfo::topic_keyexpr_``)."""
    return f"{int(domain_id)}/{fq_topic.strip('/')}/{dds_type_name(type_name)}/{hash_}"


# rmw enum values (rmw/types.h)
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
_DEFAULTS = {"reliability": RELIABLE, "durability": VOLATILE, "history": KEEP_LAST, "depth": 42}


def qos_keyexpr(reliability: int = RELIABLE, durability: int = VOLATILE, history: int = KEEP_LAST,
                depth: int = 10) -> str:
    """rmw_zenoh's ``qos_to_keyexpr`` for a profile with infinite deadline, lifespan and lease
    and AUTOMATIC liveliness (the ones this module publishes with); values equal to rmw_zenoh's
    defaults are left empty. The default here, RELIABLE / VOLATILE / KEEP_LAST 10 (rclcpp's
    default profile), gives ``::,10:,:,:,,``."""
    def v(name, value):
        return "" if value == _DEFAULTS[name] else str(int(value))
    return (f"{v('reliability', reliability)}:{v('durability', durability)}:{v('history', history)},"
            f"{v('depth', depth)}:,:,:,,")


def node_token(domain_id: int, zid: str, node_id: int, namespace: str, node: str, enclave: str = "/") -> str:
    """The liveliness token of a node (entity kind NN; its entity id is its node id)."""
    return (f"@ros2_lv/{int(domain_id)}/{zid}/{int(node_id)}/{int(node_id)}/NN/{mangle(enclave)}/"
            f"{mangle(namespace)}/{mangle(node)}")


def publisher_token(domain_id: int, zid: str, node_id: int, entity_id: int, namespace: str, node: str,
                    fq_topic: str, type_name: str = ODOMETRY, hash_: str = ODOMETRY_TYPE_HASH,
                    qos: Optional[str] = None, enclave: str = "/") -> str:
    """The liveliness token of a publisher (entity kind MP)."""
    qos = qos_keyexpr() if qos is None else qos
    return (f"@ros2_lv/{int(domain_id)}/{zid}/{int(node_id)}/{int(entity_id)}/MP/{mangle(enclave)}/"
            f"{mangle(namespace)}/{mangle(node)}/{mangle(fq_topic)}/{mangle(dds_type_name(type_name))}/"
            f"{mangle(hash_)}/{qos}")


def gid(token: str) -> bytes:
    """16 bytes naming the publisher (SHA-256 of its token; rmw_zenoh uses XXH3-128)."""
    return hashlib.sha256(token.encode("utf-8")).digest()[:16]


def attachment(sequence_number: int, source_timestamp_ns: int, gid_: bytes) -> bytes:
    """What rmw_zenoh attaches to every sample (33 bytes)."""
    if len(gid_) != 16:
        raise ValueError(f"gid: must be 16 bytes, got {len(gid_)}")
    return struct.pack("<qqB16s", int(sequence_number), int(source_timestamp_ns), 16, bytes(gid_))


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp [ns], gid) of an rmw_zenoh attachment."""
    seq, ts, n = struct.unpack_from("<qqB", data)
    if n != 16 or len(data) != 33:
        raise ValueError(f"not an rmw_zenoh attachment ({len(data)} bytes, gid length {n})")
    return seq, ts, bytes(data[17:33])


# --- frames --------------------------------------------------------------------------------

_S = math.sqrt(0.5)
Q_ENU_NED = np.array([0.0, _S, _S, 0.0])  # [w, x, y, z]: NED axes expressed in ENU (pi about (1,1,0)/sqrt2)
Q_FRD_FLU = np.array([0.0, 1.0, 0.0, 0.0])  # FLU axes expressed in FRD (pi about x)


def quat_mul(a: Sequence[float], b: Sequence[float]) -> np.ndarray:
    """Hamilton product of [w, x, y, z] quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw])


def ned_to_enu(v: Sequence[float]) -> np.ndarray:
    return np.array([v[1], v[0], -v[2]], dtype=float)


def frd_to_flu(v: Sequence[float]) -> np.ndarray:
    return np.array([v[0], -v[1], -v[2]], dtype=float)


def q_enu_flu(q_ned_frd_wxyz: Sequence[float]) -> np.ndarray:
    """The body (FLU) attitude in ENU, [w, x, y, z] with w >= 0, from the FRD attitude in NED."""
    q = _unit(quat_mul(quat_mul(Q_ENU_NED, q_ned_frd_wxyz), Q_FRD_FLU))
    return -q if q[0] < 0 else q


def _unit(q: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(q))
    return q / n if n > 0 and math.isfinite(n) else q  # a broken estimate goes out as it is


def rotate(q_wxyz: Sequence[float], v: Sequence[float]) -> np.ndarray:
    """``R(q) v``: a body vector in the world frame (q rotates body to world)."""
    w, x, y, z = q_wxyz
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    return R @ np.asarray(v, dtype=float)


def stamp(t_s: float) -> tuple[int, int]:
    """builtin_interfaces/Time (sec, nanosec) of a time in seconds (nanosec in [0, 1e9))."""
    ns = round(float(t_s) * 1e9)
    sec, nanosec = divmod(ns, 1_000_000_000)
    return int(sec), int(nanosec)


def odometry(state, frame_id: str = "map", child_frame_id: str = "base_link") -> dict:
    """The nav_msgs/Odometry of a VehicleState as plain numbers (ROS frames, see the module)."""
    q = _unit(np.asarray(state.q_wxyz, dtype=float))
    v_body_frd = rotate(q * [1.0, -1.0, -1.0, -1.0], state.vel_ned_m_s)  # R(q)^T v: the conjugate
    qe = q_enu_flu(q)
    return {"stamp": stamp(state.t_s), "frame_id": frame_id, "child_frame_id": child_frame_id,
            "position": ned_to_enu(state.pos_ned_m), "orientation_xyzw": np.array([qe[1], qe[2], qe[3], qe[0]]),
            "linear": frd_to_flu(v_body_frd), "angular": frd_to_flu(state.rate_frd_rad_s),
            "pose_covariance": np.zeros(36), "twist_covariance": np.zeros(36)}


# --- CDR -----------------------------------------------------------------------------------

CDR_LE_HEADER = b"\x00\x01\x00\x00"


class _Cdr:
    """Little-endian plain CDR (XCDR1), alignment counted from after the encapsulation header."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def _align(self, n: int) -> None:
        self.buf += b"\x00" * (-len(self.buf) % n)

    def i32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<i", v)

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<I", v)

    def string(self, s: str) -> None:
        data = s.encode("utf-8") + b"\x00"
        self.u32(len(data))
        self.buf += data

    def doubles(self, vs) -> None:
        self._align(8)
        vs = [float(v) for v in vs]
        self.buf += struct.pack(f"<{len(vs)}d", *vs)


def encode_odometry(m: dict) -> bytes:
    """CDR bytes (with the encapsulation header) of :func:`odometry`'s message, by hand."""
    c = _Cdr()
    c.i32(m["stamp"][0])
    c.u32(m["stamp"][1])
    c.string(m["frame_id"])
    c.string(m["child_frame_id"])
    c.doubles(list(m["position"]) + list(m["orientation_xyzw"]))
    pc, tc = m["pose_covariance"], m["twist_covariance"]
    if len(pc) != 36 or len(tc) != 36:
        raise ValueError("covariance: must be 36 numbers")
    c.doubles(pc)
    c.doubles(list(m["linear"]) + list(m["angular"]))
    c.doubles(tc)
    return CDR_LE_HEADER + bytes(c.buf)


def rosbags_message(m: dict, typestore=None):
    """The same message as a rosbags object (rosbags must be installed: the ``ros2`` extra)."""
    if typestore is None:
        typestore = rosbags_typestore()
    T = typestore.types
    Vector3, Point, Quaternion = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    x, y, z, w = (float(v) for v in m["orientation_xyzw"])
    return T[ODOMETRY](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=m["stamp"][0], nanosec=m["stamp"][1]),
                                        frame_id=m["frame_id"]),
        child_frame_id=m["child_frame_id"],
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=Point(*(float(v) for v in m["position"])),
                                             orientation=Quaternion(x=x, y=y, z=z, w=w)),
            covariance=np.asarray(m["pose_covariance"], dtype=np.float64)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=Vector3(*(float(v) for v in m["linear"])),
                                               angular=Vector3(*(float(v) for v in m["angular"]))),
            covariance=np.asarray(m["twist_covariance"], dtype=np.float64)))


def rosbags_typestore():
    from rosbags.typesys import Stores, get_typestore  # the optional extra

    return get_typestore(Stores.ROS2_JAZZY)


class OdometryEncoder:
    """VehicleState -> CDR bytes: rosbags' serializer when it is installed (the ``ros2``
    extra), else :func:`encode_odometry` (the two give the same bytes: tests/edges/test_ros2.py)."""

    def __init__(self, frame_id: str = "map", child_frame_id: str = "base_link", use_rosbags: Optional[bool] = None):
        self.frame_id, self.child_frame_id = frame_id, child_frame_id
        self._store = None
        if use_rosbags is not False:
            try:
                self._store = rosbags_typestore()
            except ImportError:
                if use_rosbags:
                    raise
        self.backend = "rosbags" if self._store is not None else "builtin"

    def __call__(self, state) -> bytes:
        m = odometry(state, self.frame_id, self.child_frame_id)
        if self._store is None:
            return encode_odometry(m)
        return bytes(self._store.serialize_cdr(rosbags_message(m, self._store), ODOMETRY))
