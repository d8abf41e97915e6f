"""Choose the pose, twist and wrench topics of a log (:class:`StreamConfig`, :func:`select`).

Detection is by message type and only when unambiguous:

- pose: geometry_msgs PoseStamped, PoseWithCovarianceStamped, TransformStamped, Pose,
  nav_msgs Odometry; tf topics (TFMessage) only when a child frame is configured; with
  ``pose_frame`` (``--pose-frame``) the pose is composed from the whole tf tree (:mod:`.tf`).
- twist (optional): TwistStamped, Odometry. Unstamped ``geometry_msgs/Twist`` topics are
  usually commands (``cmd_vel``), so they are used only when named with ``--twist-topic``.
  Several candidates are not an error: the one in the pose topic's namespace is used, else
  none (the velocity is estimated from the pose); a note says which and how to choose.
- wrench (required): WrenchStamped, Wrench.
- custom types (e.g. ``franka_msgs/FrankaState``) with a field path: topics whose first
  message has that field.

Topics configured as extras (``/dsreplay/theta``, ``/dsreplay/mode``, ``/dsreplay/xdot_d`` by
default) and ``/dsreplay/metadata`` are never candidates. When a stream has several
candidates, or a named topic is missing or cannot carry the stream, one
:class:`AmbiguousStreamsError` lists every stream in doubt with its candidates and the flag
that chooses.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from functools import lru_cache
from typing import Any

from dsreplay.errors import ConfigError, DsreplayError, StreamSelectionError
from dsreplay.readers import Kind, Log, TimeSource, natural_kind
from dsreplay.readers.extract import resolve
from dsreplay.readers.log import METADATA_TOPIC
from dsreplay.readers.model import (
    POSE_TYPES,
    TABLE_TYPES,
    TF_TYPES,
    TWIST_TYPES,
    WRENCH_TYPES,
    TopicInfo,
)
from dsreplay.streams.wrench import WrenchOptions, check_options

DEFAULT_EXTRAS: dict[str, str] = {
    "theta": "/dsreplay/theta",
    "mode": "/dsreplay/mode",
    "xdot_d": "/dsreplay/xdot_d",
}
"""Extra topics carried when present (name in ``Streams.extras`` -> topic)."""

FLAGS = {"pose": "--pose-topic", "twist": "--twist-topic", "wrench": "--wrench-topic"}
FIELD_FLAGS = {"pose": "--pose-field", "twist": "--twist-field", "wrench": "--wrench-field"}

_AUTO: dict[str, tuple[str, ...]] = {
    "pose": (*(t for t in POSE_TYPES if t not in TF_TYPES), "table/pose"),
    "twist": ("geometry_msgs/msg/TwistStamped", "nav_msgs/msg/Odometry", "table/twist"),
    "wrench": (*WRENCH_TYPES, "table/wrench"),
}
_ALLOWED: dict[str, tuple[str, ...]] = {
    "pose": (*POSE_TYPES, "table/pose"),
    "twist": (*TWIST_TYPES, "table/twist"),
    "wrench": (*WRENCH_TYPES, "table/wrench"),
}


@dataclass(frozen=True)
class StreamConfig:
    """How to find the streams in a log.

    Attributes:
        pose, twist, wrench: topic names; ``None`` = detect by type.
        axes: position axes the DS lives on.
        time_source: ``"header"`` stamps (default) or ``"log"`` receive time.
        child_frame: child frame of a tf pose topic read as logged (one transform, no
            composition; ``pose_frame`` composes the tree).
        pose_frame, base_frame: the pose is ``pose_frame``'s in ``base_frame``, composed
            through /tf and /tf_static (:mod:`.tf`); ``base_frame`` defaults to the root of
            ``pose_frame``'s tree. ``base_frame`` is also the frame the wrench is rotated into.
        wrench_frame, wrench_bias, tool_mass, tool_com: see :mod:`.wrench`.
        force_threshold: the adaptation gate [N] (for ``wrench_bias = "auto"`` and its warning).
        pose_field, twist_field, wrench_field: field paths into custom types
            (e.g. ``"O_T_EE"``, ``"O_F_ext_hat_K"``).
        extras: name -> topic of extra series to carry; ``None`` = :data:`DEFAULT_EXTRAS`
            when present. Explicit extras must exist.
        use_twist: ``False`` ignores measured velocity (it is estimated later).
    """

    pose: str | None = None
    twist: str | None = None
    wrench: str | None = None
    axes: tuple[str, ...] = ("x", "y")
    time_source: TimeSource = "header"
    child_frame: str | None = None
    pose_field: str | None = None
    twist_field: str | None = None
    wrench_field: str | None = None
    extras: Mapping[str, str] | None = None
    use_twist: bool = True
    pose_frame: str | None = None
    base_frame: str | None = None
    wrench_frame: str = "auto"
    wrench_bias: str | tuple[float, ...] = "none"
    tool_mass: float | None = None
    tool_com: tuple[float, float, float] | None = None
    force_threshold: float = 10.0

    def __post_init__(self) -> None:
        check_options(self.wrench_frame, self.wrench_bias, self.tool_mass, self.tool_com)
        if self.twist is not None and self.twist.strip().lower() == "none":
            object.__setattr__(self, "twist", None)
            object.__setattr__(self, "use_twist", False)
        if self.child_frame and self.base_frame and not self.pose_frame:
            object.__setattr__(self, "pose_frame", self.child_frame)
            object.__setattr__(self, "child_frame", None)

    @property
    def wrench_options(self) -> WrenchOptions:
        """The wrench keys, validated."""
        frame, bias, mass, com = check_options(self.wrench_frame, self.wrench_bias,
                                               self.tool_mass, self.tool_com)
        return WrenchOptions(frame, bias, mass, com, self.force_threshold)

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> StreamConfig:
        """From a config ``[streams]`` table: keys ``pose``, ``twist``, ``wrench``, ``axes``,
        ``time_source``, ``child_frame``, ``*_field``, ``extras`` (name -> topic), and the
        extra topics ``theta``, ``mode``, ``xdot_d``; ``None``/empty values are ignored."""
        known = {f.name for f in fields(cls)}
        kw: dict[str, Any] = {}
        extras: dict[str, str] = dict(d.get("extras") or {})
        for key, val in d.items():
            if val is None or val == "" or key in ("extras", "limits"):  # limits: validate.py
                continue
            if key in DEFAULT_EXTRAS:
                extras[key] = str(val)
            elif key in known:
                kw[key] = (tuple(val) if key in ("axes", "tool_com", "wrench_bias")
                           and isinstance(val, list | tuple) else val)
            else:
                raise ConfigError(f"streams.{key}", f"unknown key; expected one of "
                                  f"{sorted(known | set(DEFAULT_EXTRAS))}")
        if extras:
            kw["extras"] = extras
        ts = kw.get("time_source", "header")
        if ts not in ("header", "log"):
            raise ConfigError("streams.time_source", f"must be 'header' or 'log', not {ts!r}")
        return cls(**kw)


@dataclass(frozen=True)
class StreamChoice:
    """The topic chosen for one stream."""

    stream: str
    topic: str
    msgtype: str
    kind: Kind
    count: int
    rate: float | None
    field_path: str | None = None
    detected: bool = True

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {"topic": self.topic, "type": self.msgtype, "kind": self.kind,
                "count": self.count, "rate": self.rate, "field_path": self.field_path,
                "detected": self.detected}


@dataclass
class Selection:
    """Streams chosen for a log."""

    pose: StreamChoice
    wrench: StreamChoice
    twist: StreamChoice | None
    extras: dict[str, StreamChoice] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


class AmbiguousStreamsError(StreamSelectionError):
    """Streams cannot be chosen without a guess.

    Attributes:
        problems: stream -> one-line description.
        candidates: stream -> [(topic, msgtype), ...] that could carry it.
    """

    def __init__(self, problems: dict[str, str],
                 candidates: dict[str, list[tuple[str, str]]]) -> None:
        self.problems = problems
        self.candidates = candidates
        lines = "; ".join(f"{k}: {v}" for k, v in problems.items())
        super().__init__(f"cannot choose the streams without guessing -- {lines}")


@lru_cache(maxsize=1)
def _standard_types() -> frozenset[str]:
    from rosbags.typesys import Stores, get_typestore

    names: set[str] = set()
    for store in (Stores.LATEST, Stores.ROS1_NOETIC):
        names.update(get_typestore(store).types)
    return frozenset(names)


def is_custom(msgtype: str) -> bool:
    """True for message types that are not part of a standard ROS distribution."""
    return (natural_kind(msgtype) is None and msgtype not in TABLE_TYPES
            and msgtype not in _standard_types())


def _describe(infos: list[TopicInfo]) -> str:
    parts = []
    for t in infos:
        rate = f", {t.rate:.1f} Hz" if t.rate else ""
        parts.append(f"{t.topic} ({t.msgtype}, {t.count} msgs{rate})")
    return ", ".join(parts)


def _has_field(log: Log, topic: str, path: str) -> bool:
    try:
        resolve(log.first_message(topic), path)
    except DsreplayError:
        return False
    return True


def _namespace(topic: str) -> str:
    return topic.strip("/").rsplit("/", 1)[0] if "/" in topic.strip("/") else ""


def _same_namespace(cands: list[TopicInfo], pose: StreamChoice | None) -> TopicInfo | None:
    """The one candidate in the pose topic's namespace (``/robot/ee_pose`` ->
    ``/robot/...``), else ``None``."""
    if pose is None or "+" in pose.topic:
        return None
    ns = _namespace(pose.topic)
    same = [t for t in cands if ns and _namespace(t.topic) == ns]
    return same[0] if len(same) == 1 else None


def _choice(stream: str, info: TopicInfo, kind: Kind, fld: str | None, detected: bool
            ) -> StreamChoice:
    return StreamChoice(stream, info.topic, info.msgtype, kind, info.count, info.rate, fld,
                        detected)


def select(log: Log, config: StreamConfig | None = None) -> Selection:
    """Choose pose, twist, wrench and extra topics (raises :class:`AmbiguousStreamsError`)."""
    config = config or StreamConfig()
    extras_cfg = dict(DEFAULT_EXTRAS if config.extras is None else config.extras)
    reserved = {METADATA_TOPIC.strip("/")} | {t.strip("/") for t in extras_cfg.values()}
    infos = [t for t in log.topics if t.count > 0 and t.topic.strip("/") not in reserved]
    problems: dict[str, str] = {}
    candidates: dict[str, list[tuple[str, str]]] = {}
    chosen: dict[str, StreamChoice | None] = {}
    notes: list[str] = []
    settings = {
        "pose": (config.pose, config.pose_field),
        "twist": (config.twist, config.twist_field),
        "wrench": (config.wrench, config.wrench_field),
    }
    for stream in ("pose", "wrench", "twist"):
        topic, fld = settings[stream]
        kind: Kind = stream  # type: ignore[assignment]
        if stream == "twist" and not config.use_twist:
            chosen[stream] = None
            continue
        if stream == "pose" and config.pose_frame and topic is None:
            tf = [t for t in infos if t.msgtype in TF_TYPES]
            if not tf:
                problems[stream] = (f"--pose-frame {config.pose_frame} needs tf topics "
                                    "(/tf, /tf_static); the log has none")
                continue
            moving = [t for t in tf if t.topic.strip("/").rsplit("/", 1)[-1] != "tf_static"]
            rate = max((t.rate or 0.0 for t in moving), default=0.0) or None
            chosen[stream] = StreamChoice(
                "pose", "+".join(t.topic for t in tf), "tf2_msgs/msg/TFMessage", "pose",
                sum(t.count for t in tf), rate, None, detected=False)
            candidates[stream] = [(t.topic, t.msgtype) for t in tf]
            continue
        auto = list(_AUTO[stream])
        if stream == "pose" and config.child_frame:
            auto += list(TF_TYPES)
        if fld:
            cands = [t for t in infos if is_custom(t.msgtype) and _has_field(log, t.topic, fld)]
        else:
            cands = [t for t in infos if t.msgtype in auto]
        candidates[stream] = [(t.topic, t.msgtype) for t in cands]
        flag = FLAGS[stream]
        if topic is not None:
            match = [t for t in log.topics if t.topic == topic] or [
                t for t in log.topics if t.topic.strip("/") == topic.strip("/")]
            if not match:
                hint = f"candidates: {_describe(cands)}" if cands else "no candidates in the log"
                problems[stream] = f"{flag} {topic}: no such topic ({hint})"
                continue
            info = match[0]
            if fld is None and info.msgtype not in _ALLOWED[stream]:
                if natural_kind(info.msgtype) is None:
                    why = f"a custom type: add {FIELD_FLAGS[stream]} (a field path)"
                else:
                    why = f"it cannot carry a {stream}"
                problems[stream] = (f"{flag} {topic} is a {info.msgtype}; {why}"
                                    + (f" (candidates: {_describe(cands)})" if cands else ""))
                continue
            if info.count == 0:
                problems[stream] = f"{flag} {topic} has no messages"
                continue
            chosen[stream] = _choice(stream, info, kind, fld, detected=False)
            continue
        if len(cands) == 1:
            chosen[stream] = _choice(stream, cands[0], kind, fld, detected=True)
            continue
        if len(cands) > 1 and stream == "twist":  # optional: never a reason to stop
            pick = _same_namespace(cands, chosen.get("pose"))
            chosen[stream] = _choice(stream, pick, kind, fld, True) if pick else None
            how = (f"used {pick.topic}, the one in the pose topic's namespace" if pick
                   else "none shares the pose topic's namespace, so the velocity will be "
                   "estimated from the pose")
            notes.append(f"{len(cands)} twist candidates ({_describe(cands)}): {how}; pick "
                         f"one with --twist-topic, or set streams.twist = \"none\" to "
                         "estimate the velocity from the pose")
            continue
        if len(cands) > 1:
            problems[stream] = (f"{len(cands)} candidates: {_describe(cands)}; choose one "
                                f"with {flag}")
            continue
        if stream == "twist":
            chosen[stream] = None
            unstamped = [t for t in infos if t.msgtype == "geometry_msgs/msg/Twist"]
            notes.append("no measured twist topic: velocity will be estimated from the pose"
                         + (f" (unstamped Twist topics {_describe(unstamped)} look like "
                            "commands; use --twist-topic to use one)" if unstamped else ""))
            continue
        tf = [t for t in infos if t.msgtype in TF_TYPES]
        custom = [t for t in infos if is_custom(t.msgtype)]
        hints = []
        if stream == "pose" and tf:
            hints.append(f"tf topics {_describe(tf)}: give --pose-frame CHILD (and "
                         "--base-frame PARENT; dsreplay inspect lists the tf tree)")
        if custom:
            hints.append(f"custom types {_describe(custom[:5])} need {flag} and "
                         f"{FIELD_FLAGS[stream]}")
        types = ", ".join(t.rsplit("/", 1)[-1] for t in _AUTO[stream] if "/msg/" in t)
        problems[stream] = (f"no {stream} topic ({types}) in the log"
                            + (f"; {'; '.join(hints)}" if hints else f"; name one with {flag}"))
    extras: dict[str, StreamChoice] = {}
    for name, topic in sorted(extras_cfg.items()):
        match = [t for t in log.topics if t.topic.strip("/") == topic.strip("/")]
        if not match or match[0].count == 0:
            if config.extras is not None:
                problems[f"extra {name}"] = f"no topic {topic} with messages"
            continue
        info = match[0]
        k = natural_kind(info.msgtype)
        if k is None:
            notes.append(f"extra {name}: {topic} is a custom type ({info.msgtype}); skipped")
            continue
        extras[name] = _choice(f"extra:{name}", info, k, None, detected=config.extras is None)
    if problems:
        raise AmbiguousStreamsError(problems, candidates)
    pose, wrench = chosen["pose"], chosen["wrench"]
    assert pose is not None and wrench is not None
    return Selection(pose=pose, wrench=wrench, twist=chosen.get("twist"), extras=extras,
                     notes=notes)


__all__ = ["DEFAULT_EXTRAS", "FLAGS", "AmbiguousStreamsError", "Selection", "StreamChoice",
           "StreamConfig", "select"]
