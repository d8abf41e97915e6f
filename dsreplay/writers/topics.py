"""What to write: :class:`TopicData`, its validation, and its serialization to payloads.

Fixed-layout types (PoseStamped, TwistStamped, WrenchStamped, Float64MultiArray, Int32) are
serialized in bulk with numpy (:mod:`dsreplay.readers.layouts`), byte-identical to the
rosbags serializer (tested); JointState and String go through the rosbags serializer.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.errors import DataError
from dsreplay.readers.layouts import (
    FIXED_TYPES,
    encode_fixed,
    encode_int32,
    encode_multiarray,
)

SUPPORTED_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/TwistStamped",
    "geometry_msgs/msg/WrenchStamped",
    "sensor_msgs/msg/JointState",
    "std_msgs/msg/Float64MultiArray",
    "std_msgs/msg/Int32",
    "std_msgs/msg/String",
)

# (required fields, optional fields with their default fill) per stamped geometry type
_GEOMETRY: dict[str, tuple[tuple[str, int], tuple[str, int, tuple[float, ...]]]] = {
    "geometry_msgs/msg/PoseStamped": (("position", 3), ("orientation", 4, (0.0, 0.0, 0.0, 1.0))),
    "geometry_msgs/msg/TwistStamped": (("linear", 3), ("angular", 3, (0.0, 0.0, 0.0))),
    "geometry_msgs/msg/WrenchStamped": (("force", 3), ("torque", 3, (0.0, 0.0, 0.0))),
}

_MAX_NS = np.iinfo(np.int64).max


@dataclass(frozen=True, eq=False)
class TopicData:
    """Messages of one topic, as arrays.

    Attributes:
        topic: topic name, e.g. ``/ee_pose``.
        msgtype: one of :data:`SUPPORTED_TYPES`.
        t: (N,) message times [s] (header stamp and log time), >= 0.
        fields: per type --
            PoseStamped: ``position`` (N, 3), ``orientation`` (N, 4) xyzw (default identity);
            TwistStamped: ``linear`` (N, 3), ``angular`` (N, 3) (default 0);
            WrenchStamped: ``force`` (N, 3), ``torque`` (N, 3) (default 0);
            JointState: ``name`` list[str], ``position`` / ``velocity`` / ``effort`` (N, n),
            each optional;
            Float64MultiArray: ``data`` (N, k), optional ``label`` str (one layout dim);
            Int32: ``data`` (N,); String: ``data`` list of N str.
        frame_id: header frame_id of stamped types.
    """

    topic: str
    msgtype: str
    t: NDArray[np.float64]
    fields: dict[str, Any] = field(default_factory=dict)
    frame_id: str = ""

    @property
    def n(self) -> int:
        """Number of messages."""
        return int(np.shape(self.t)[0]) if np.ndim(self.t) == 1 else 0


def _arr(td: TopicData, name: str, width: int | None, n: int) -> NDArray[np.float64]:
    try:
        a = np.asarray(td.fields[name], dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{td.topic}: field {name!r} must be numeric") from None
    if width is None:
        if a.ndim != 2 or a.shape[0] != n:
            raise DataError(f"{td.topic}: field {name!r} must have shape ({n}, k), got {a.shape}")
    elif a.shape != (n, width):
        raise DataError(f"{td.topic}: field {name!r} must have shape ({n}, {width}), got "
                        f"{a.shape}")
    return a


def times_ns(td: TopicData, *, ros1: bool = False) -> NDArray[np.int64]:
    """Validated message times in ns."""
    t = np.asarray(td.t, dtype=np.float64)
    if t.ndim != 1:
        raise DataError(f"{td.topic}: t must be 1-D, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise DataError(f"{td.topic}: t holds NaN/inf")
    if t.shape[0] and (t.min() < 0 or t.max() * 1e9 >= _MAX_NS):
        raise DataError(f"{td.topic}: t must lie in [0, 9.2e9) s")
    if ros1 and t.shape[0] and t.max() >= 2**32:
        raise DataError(f"{td.topic}: ROS 1 times must be below 2^32 s")
    return np.round(t * 1e9).astype(np.int64)


def validate(td: TopicData) -> None:
    """Check the fields of ``td`` against its type (raises DataError naming the problem)."""
    if td.msgtype not in SUPPORTED_TYPES:
        raise DataError(f"{td.topic}: cannot write {td.msgtype!r}; supported: "
                        f"{', '.join(SUPPORTED_TYPES)}")
    if not td.topic or not isinstance(td.topic, str):
        raise DataError("topic names must be non-empty strings")
    n = times_ns(td).shape[0]
    known: set[str]
    if td.msgtype in _GEOMETRY:
        (req, w), (opt, w2, _d) = _GEOMETRY[td.msgtype]
        if req not in td.fields:
            raise DataError(f"{td.topic}: {td.msgtype} needs field {req!r} ({n}, {w})")
        _arr(td, req, w, n)
        if opt in td.fields:
            _arr(td, opt, w2, n)
        known = {req, opt}
    elif td.msgtype == "sensor_msgs/msg/JointState":
        names = list(td.fields.get("name", []))
        for key in ("position", "velocity", "effort"):
            if key in td.fields:
                a = _arr(td, key, None, n)
                if names and a.shape[1] != len(names):
                    raise DataError(f"{td.topic}: {key} has {a.shape[1]} columns for "
                                    f"{len(names)} joint names")
        known = {"name", "position", "velocity", "effort"}
    elif td.msgtype == "std_msgs/msg/Float64MultiArray":
        if "data" not in td.fields:
            raise DataError(f"{td.topic}: Float64MultiArray needs field 'data' ({n}, k)")
        _arr(td, "data", None, n)
        known = {"data", "label"}
    elif td.msgtype == "std_msgs/msg/Int32":
        d = np.asarray(td.fields.get("data"))
        if d.shape != (n,) or d.dtype.kind not in "biu":
            raise DataError(f"{td.topic}: Int32 needs integer field 'data' of shape ({n},)")
        if d.size and (d.min() < -(2**31) or d.max() >= 2**31):
            raise DataError(f"{td.topic}: Int32 data out of range")
        known = {"data"}
    else:
        d2 = td.fields.get("data")
        if not isinstance(d2, Sequence) or len(d2) != n or not all(isinstance(x, str)
                                                                   for x in d2):
            raise DataError(f"{td.topic}: String needs field 'data': a list of {n} str")
        known = {"data"}
    extra = sorted(set(td.fields) - known)
    if extra:
        raise DataError(f"{td.topic}: unknown fields {extra} for {td.msgtype}; expected "
                        f"{sorted(known)}")


def geometry_floats(td: TopicData) -> NDArray[np.float64]:
    """(N, 6 or 7) floats of a stamped geometry topic in serialization order."""
    (req, w), (opt, w2, default) = _GEOMETRY[td.msgtype]
    n = td.n
    a = np.asarray(td.fields[req], dtype=np.float64).reshape(n, w)
    if opt in td.fields:
        b = np.asarray(td.fields[opt], dtype=np.float64).reshape(n, w2)
    else:
        b = np.broadcast_to(np.asarray(default, dtype=np.float64), (n, w2))
    return np.ascontiguousarray(np.hstack([a, b]))


def _split(buf: bytes, size: int, n: int) -> list[bytes]:
    return [buf[i * size : (i + 1) * size] for i in range(n)]


def _header(store: Any, ros1: bool, t_ns: int, frame: str, seq: int) -> Any:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    stamp = store.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
    hdr = store.types["std_msgs/msg/Header"]
    return hdr(seq=seq, stamp=stamp, frame_id=frame) if ros1 else hdr(stamp=stamp,
                                                                        frame_id=frame)


def reference_message(td: TopicData, i: int, store: Any, ros1: bool) -> Any:
    """Message ``i`` of ``td`` as a rosbags object (the library reference)."""
    t_ns = int(times_ns(td)[i])
    T = store.types
    if td.msgtype in _GEOMETRY:
        f = geometry_floats(td)[i]
        hdr = _header(store, ros1, t_ns, td.frame_id, i)
        if td.msgtype.endswith("PoseStamped"):
            body = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=f[0], y=f[1], z=f[2]),
                orientation=T["geometry_msgs/msg/Quaternion"](x=f[3], y=f[4], z=f[5], w=f[6]))
            return T[td.msgtype](header=hdr, pose=body)
        v = T["geometry_msgs/msg/Vector3"]
        a, b = v(x=f[0], y=f[1], z=f[2]), v(x=f[3], y=f[4], z=f[5])
        if td.msgtype.endswith("TwistStamped"):
            return T[td.msgtype](header=hdr, twist=T["geometry_msgs/msg/Twist"](linear=a,
                                                                                angular=b))
        return T[td.msgtype](header=hdr, wrench=T["geometry_msgs/msg/Wrench"](force=a,
                                                                               torque=b))
    if td.msgtype == "std_msgs/msg/Float64MultiArray":
        data = np.asarray(td.fields["data"], dtype=np.float64)[i]
        label = str(td.fields.get("label", "") or "")
        dims = ([T["std_msgs/msg/MultiArrayDimension"](label=label, size=len(data),
                                                        stride=len(data))] if label else [])
        return T[td.msgtype](layout=T["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0),
                             data=np.ascontiguousarray(data))
    if td.msgtype == "std_msgs/msg/Int32":
        return T[td.msgtype](data=int(np.asarray(td.fields["data"])[i]))
    if td.msgtype == "std_msgs/msg/String":
        return T[td.msgtype](data=str(td.fields["data"][i]))
    names = [str(x) for x in td.fields.get("name", [])]
    cols = {k: np.asarray(td.fields[k], dtype=np.float64)[i] for k in
            ("position", "velocity", "effort") if k in td.fields}
    empty = np.zeros(0, dtype=np.float64)
    return T[td.msgtype](header=_header(store, ros1, t_ns, td.frame_id, i), name=names,
                         position=cols.get("position", empty),
                         velocity=cols.get("velocity", empty), effort=cols.get("effort", empty))


def payloads(td: TopicData, encoding: str, store: Any) -> list[bytes]:
    """Serialized messages of ``td`` (``encoding`` ``cdr`` or ``ros1``)."""
    ros1 = encoding == "ros1"
    t_ns = times_ns(td, ros1=ros1)
    n = td.n
    if td.msgtype in _GEOMETRY:
        buf, size = encode_fixed(FIXED_TYPES[td.msgtype], encoding, t_ns, td.frame_id,
                                 geometry_floats(td), seq=np.arange(n))
        return _split(buf, size, n)
    if td.msgtype == "std_msgs/msg/Float64MultiArray":
        data = np.asarray(td.fields["data"], dtype=np.float64).reshape(n, -1)
        buf, size = encode_multiarray(encoding, data, str(td.fields.get("label", "") or ""))
        return _split(buf, size, n)
    if td.msgtype == "std_msgs/msg/Int32":
        buf, size = encode_int32(encoding, np.asarray(td.fields["data"]))
        return _split(buf, size, n)
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    return [bytes(ser(reference_message(td, i, store, ros1), td.msgtype)) for i in range(n)]


__all__ = ["SUPPORTED_TYPES", "TopicData", "payloads", "reference_message", "times_ns",
           "validate"]

