"""Value types of the readers: :class:`Series`, :class:`TopicInfo`, :class:`ReadStats`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

Kind = Literal["pose", "twist", "wrench", "array", "joint_state", "string"]
TimeSource = Literal["header", "log"]

KINDS: tuple[Kind, ...] = ("pose", "twist", "wrench", "array", "joint_state", "string")

POSE_COLUMNS = ("x", "y", "z", "qx", "qy", "qz", "qw")
TWIST_COLUMNS = ("vx", "vy", "vz", "wx", "wy", "wz")
WRENCH_COLUMNS = ("fx", "fy", "fz", "tx", "ty", "tz")

# Message types per kind, normalised (``pkg/msg/Type``).
POSE_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/Pose",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/TransformStamped",
    "nav_msgs/msg/Odometry",
    "tf2_msgs/msg/TFMessage",
    "tf/msg/tfMessage",
)
TWIST_TYPES = (
    "geometry_msgs/msg/TwistStamped",
    "geometry_msgs/msg/Twist",
    "nav_msgs/msg/Odometry",
)
WRENCH_TYPES = ("geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/Wrench")
ARRAY_TYPES = (
    "std_msgs/msg/Float64MultiArray",
    "std_msgs/msg/Float32MultiArray",
    "std_msgs/msg/Int32",
    "std_msgs/msg/Int64",
    "std_msgs/msg/Float64",
    "std_msgs/msg/Float32",
)
JOINT_TYPES = ("sensor_msgs/msg/JointState",)
STRING_TYPES = ("std_msgs/msg/String",)
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")

# Pseudo message types of CSV / Parquet tables (see :mod:`dsreplay.readers.tables`).
TABLE_TYPES: dict[str, Kind] = {
    "table/pose": "pose",
    "table/twist": "twist",
    "table/wrench": "wrench",
    "table/array": "array",
    "table/string": "string",
}

_KIND_OF: dict[str, Kind] = {}
for _kind, _types in (
    ("string", STRING_TYPES),
    ("joint_state", JOINT_TYPES),
    ("array", ARRAY_TYPES),
    ("wrench", WRENCH_TYPES),
    ("twist", TWIST_TYPES),
    ("pose", POSE_TYPES),
):
    for _t in _types:
        _KIND_OF[_t] = _kind  # type: ignore[assignment]


def normalise_msgtype(name: str) -> str:
    """``geometry_msgs/PoseStamped`` (ROS 1 style) -> ``geometry_msgs/msg/PoseStamped``."""
    name = name.strip()
    parts = [p for p in name.split("/") if p]
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return "/".join(parts) if parts else name


def natural_kind(msgtype: str) -> Kind | None:
    """The kind a standard message type is read as by default (``None`` for custom types).

    Odometry reads as ``"pose"`` by default; ask for ``"twist"`` to get its twist part.
    """
    if msgtype in TABLE_TYPES:
        return TABLE_TYPES[msgtype]
    return _KIND_OF.get(normalise_msgtype(msgtype))


def kinds_for(msgtype: str) -> tuple[Kind, ...]:
    """Every kind a standard message type can be read as."""
    if msgtype in TABLE_TYPES:
        return (TABLE_TYPES[msgtype],)
    t = normalise_msgtype(msgtype)
    out: list[Kind] = []
    for kind, types in (
        ("pose", POSE_TYPES),
        ("twist", TWIST_TYPES),
        ("wrench", WRENCH_TYPES),
        ("array", ARRAY_TYPES),
        ("joint_state", JOINT_TYPES),
        ("string", STRING_TYPES),
    ):
        if t in types:
            out.append(kind)  # type: ignore[arg-type]
    return tuple(out)


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a log.

    Attributes:
        topic: topic name as stored (ROS 1 bags may omit the leading ``/``).
        msgtype: normalised message type, e.g. ``geometry_msgs/msg/PoseStamped``.
        count: number of messages stored.
        t_start, t_end: first and last log (receive) time [s], ``None`` if no messages.
        rate: mean message rate [Hz] over the topic's own span, ``None`` if undefined.
        encoding: serialization (``cdr``, ``ros1``, ``json``, ``table``, ...).
    """

    topic: str
    msgtype: str
    count: int
    t_start: float | None
    t_end: float | None
    rate: float | None
    encoding: str = ""

    @property
    def kind(self) -> Kind | None:
        """Default kind of the message type (``None`` for custom types)."""
        return natural_kind(self.msgtype)


def rate_of(count: int, t_start: float | None, t_end: float | None) -> float | None:
    """Mean rate from a count and a span, ``None`` when undefined."""
    if count < 2 or t_start is None or t_end is None or t_end <= t_start:
        return None
    return (count - 1) / (t_end - t_start)


@dataclass(frozen=True)
class ReadStats:
    """What happened while reading one series.

    Attributes:
        messages: messages read from the log for this topic.
        samples: samples in the series after cleaning.
        nonfinite_dropped: samples dropped for NaN/inf values or stamps.
        duplicates_removed: samples dropped because their stamp repeated an earlier one.
        unsorted_fixed: samples that were out of time order and got sorted.
        decode_errors: messages that could not be decoded and were skipped.
        bytes_lost: bytes of the file lost to truncation or damage (file-level).
        messages_lost: messages of this topic known lost (``None`` if unknown).
        time_source: ``"header"`` (message stamps) or ``"log"`` (receive time) actually used.
        decoder: ``"bulk"`` (numpy structured view), ``"per-message"`` (rosbags/mcap
            reference decoders), ``"mixed"`` or ``"table"``.
        warnings: human-readable notes about the above.
    """

    messages: int = 0
    samples: int = 0
    nonfinite_dropped: int = 0
    duplicates_removed: int = 0
    unsorted_fixed: int = 0
    decode_errors: int = 0
    bytes_lost: int = 0
    messages_lost: int | None = 0
    time_source: TimeSource = "header"
    decoder: str = "per-message"
    warnings: tuple[str, ...] = ()

    @property
    def dropped(self) -> int:
        """All samples removed while cleaning (non-finite + duplicates + decode errors)."""
        return self.nonfinite_dropped + self.duplicates_removed + self.decode_errors


@dataclass(frozen=True, eq=False)
class Series:
    """One topic read as a time series, sorted by time, de-duplicated, finite.

    Attributes:
        t: (N,) absolute time [s] (epoch or log clock) as float64.
        values: (N, d) float64 samples; ``(N, 0)`` for ``kind == "string"``.
        columns: names of the ``d`` columns, e.g. ``("x", "y", "z", "qx", "qy", "qz", "qw")``,
            ``("vx", ..., "wz")``, ``("fx", ..., "tz")``; a pose without orientation has only
            ``x, y, z`` and a wrench without torque only ``fx, fy, fz``.
        topic, msgtype, frame_id: provenance (frame_id of the first sample).
        kind: ``"pose" | "twist" | "wrench" | "array" | "joint_state" | "string"``.
        stats: :class:`ReadStats`.
        t_ns: (N,) the same times as int64 nanoseconds (exact; use for differences).
        text: for ``kind == "string"``, the N strings.
    """

    t: FloatArray
    values: FloatArray
    columns: tuple[str, ...]
    topic: str
    msgtype: str
    frame_id: str
    kind: Kind
    stats: ReadStats
    t_ns: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    text: tuple[str, ...] = ()

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.shape[0])

    def column(self, name: str) -> FloatArray:
        """The column called ``name``; raises ``KeyError`` listing the columns if absent."""
        try:
            i = self.columns.index(name)
        except ValueError:
            raise KeyError(f"{self.topic} has no column {name!r}; columns: {self.columns}"
                           ) from None
        return np.ascontiguousarray(self.values[:, i])

    def has(self, *names: str) -> bool:
        """True if every name is a column."""
        return all(n in self.columns for n in names)
