"""Load a log into :class:`~dsreplay.streams.series.Streams` (:func:`load_streams`) and
describe a log (:func:`inspect_log`).

``load_streams`` = open (:mod:`dsreplay.readers`) -> choose topics (:mod:`.select`) -> read
them in one pass -> align on the pose clock (:mod:`.align`), and reports what it did in a
:class:`LoadReport` (format, sha256 of the input, per-stream topic/type/count/rate/
dropped/lost, warnings, metadata). Deterministic: the same input gives identical output.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dsreplay.errors import DsreplayError
from dsreplay.readers import Log, ReadRequest, Series, open_log
from dsreplay.readers.extract import numeric_fields
from dsreplay.readers.layouts import use_record_kernel
from dsreplay.readers.model import TF_TYPES
from dsreplay.readers.sqlitepages import use_cell_kernel
from dsreplay.streams.align import AlignInput, align
from dsreplay.streams.select import (
    AmbiguousStreamsError,
    Selection,
    StreamChoice,
    StreamConfig,
    is_custom,
    select,
)
from dsreplay.streams.series import Streams
from dsreplay.streams.validate import Limits, validate_streams
from dsreplay.streams.wrench import bias_warning, prepare_wrench

if TYPE_CHECKING:  # the tf module defines numba kernels: imported where a tf tree is read
    from dsreplay.streams.tf import TfTree

def _fixed_records(*args: Any) -> int:
    """:func:`dsreplay.streams._kernels.fixed_records`, imported at its first call (where
    numba is used, its import is left to the background start-up, as elsewhere here)."""
    from dsreplay.streams._kernels import fixed_records

    return int(fixed_records(*args))


def _leaf_cells(*args: Any) -> int:
    """:func:`dsreplay.streams._kernels.leaf_cells`, imported at its first call."""
    from dsreplay.streams._kernels import leaf_cells

    return int(leaf_cells(*args))


use_record_kernel(_fixed_records)  # the readers decode fixed layouts in one compiled pass
use_cell_kernel(_leaf_cells)  # and parse sqlite3 leaf pages in another

_HASH_BLOCK = 1 << 20
"""Bytes hashed at a time, read into one reused buffer (no fresh allocation, and its page
faults, per block: 0.04 s of the hour log's 0.2 s)."""


def sha256_of(path: str | Path) -> str:
    """sha256 of a file, or of a folder: every file in relative-path order, each hashed as
    ``relative path, NUL, size, NUL, content``."""
    p = Path(path)
    h = hashlib.sha256()
    files = sorted(x for x in p.rglob("*") if x.is_file()) if p.is_dir() else [p]
    buf = bytearray(_HASH_BLOCK)
    view = memoryview(buf)
    for f in files:
        if p.is_dir():
            h.update(f.relative_to(p).as_posix().encode() + b"\0")
            h.update(str(f.stat().st_size).encode() + b"\0")
        with f.open("rb", buffering=0) as fh:
            while n := fh.readinto(buf):
                h.update(view[:n])
    return h.hexdigest()


@dataclass(frozen=True)
class StreamReport:
    """One stream of a load: where it came from and what was lost on the way."""

    stream: str
    topic: str
    msgtype: str
    count: int
    samples: int
    rate: float | None
    dropped: int
    lost: int | None
    time_source: str
    decoder: str
    frame_id: str
    detected: bool
    field_path: str | None = None


@dataclass(frozen=True)
class LoadReport:
    """What :func:`load_streams` read (JSON-ready with :meth:`to_dict`)."""

    path: str
    format: str
    sha256: str
    streams: dict[str, StreamReport]
    warnings: list[str]
    metadata: dict[str, dict[str, str]]
    log_duration: float
    duration: float
    samples: int
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-serializable)."""
        return asdict(self)

    as_dict = to_dict


def _report(name: str, c: StreamChoice, s: Series) -> StreamReport:
    span = float(s.t_ns[-1] - s.t_ns[0]) / 1e9 if s.n > 1 else 0.0
    rate = float((s.n - 1) / span) if span > 0 else None
    return StreamReport(
        stream=name, topic=c.topic, msgtype=c.msgtype, count=c.count, samples=s.n, rate=rate,
        dropped=s.stats.dropped, lost=s.stats.messages_lost, time_source=s.stats.time_source,
        decoder=s.stats.decoder, frame_id=s.frame_id, detected=c.detected,
        field_path=c.field_path)


def _requests(sel: Selection, config: StreamConfig) -> list[tuple[str, StreamChoice]]:
    out: list[tuple[str, StreamChoice]] = [("wrench", sel.wrench)]
    if not _pose_from_tf(sel, config):
        out.insert(0, ("pose", sel.pose))
    if sel.twist is not None:
        out.append(("twist", sel.twist))
    out.extend((f"extra:{k}", v) for k, v in sorted(sel.extras.items()))
    return out


def _pose_from_tf(sel: Selection, config: StreamConfig) -> bool:
    return bool(config.pose_frame) and sel.pose.msgtype in TF_TYPES and config.pose is None


def _tree_and_pose(log: Log, sel: Selection, config: StreamConfig,
                   by_name: dict[str, Series]) -> tuple[TfTree | None, str | None, list[str]]:
    """Read the tf tree when the pose or the wrench needs it; put the pose in ``by_name``.
    Returns the tree, the base frame and notes."""
    notes: list[str] = []
    wrench_frame = by_name["wrench"].frame_id.strip("/")
    from_tf = _pose_from_tf(sel, config)
    base = config.base_frame.strip("/") if config.base_frame else None
    if not from_tf:
        base = base or by_name["pose"].frame_id.strip("/") or None
    wants_tree = from_tf or (config.wrench_frame == "auto" and bool(wrench_frame)
                             and wrench_frame != base)
    if not wants_tree:
        return None, base, notes
    from dsreplay.streams.tf import chain_names, pose_series, read_tf, tf_topics

    topics = tf_topics(log)
    if not topics:
        return None, base, notes
    tree = read_tf(log, topics, config.time_source)
    if from_tf:
        assert config.pose_frame is not None
        if base is None:
            if config.pose_frame.strip("/") not in tree:
                tree.path(config.pose_frame, config.pose_frame)  # raises, naming the frames
            base = tree.root(config.pose_frame)
            notes.append(f"pose: no --base-frame given: used {base!r}, the root of "
                         f"{config.pose_frame.strip('/')!r}'s tf tree")
        by_name["pose"] = pose_series(tree, config.pose_frame, base, topics,
                                      sel.pose.count)
        notes.append(f"pose: {config.pose_frame.strip('/')!r} in {base!r} composed from tf: "
                     + " -> ".join(chain_names(tree, config.pose_frame, base)))
    return tree, base, notes


def _dedupe(items: list[str]) -> list[str]:
    seen: set[str] = set()
    out = []
    for x in items:
        if x not in seen:
            seen.add(x)
            out.append(x)
    return out


@dataclass
class ReadStage:
    """What :func:`read_streams` handed over: the selection, the requests and their series."""

    selection: Selection
    todo: list[tuple[str, StreamChoice]]
    series: list[Series]


def read_streams(log: Log, config: StreamConfig) -> ReadStage:
    """Choose the topics and decode them (the readers' part of :func:`load_log`)."""
    sel = select(log, config)
    todo = _requests(sel, config)
    reqs = []
    for name, c in todo:
        child = config.child_frame if name == "pose" else None
        reqs.append(ReadRequest(c.topic, c.kind, config.time_source, child, c.field_path))
    return ReadStage(sel, todo, log.read_many(reqs))


def prepare_streams(log: Log, config: StreamConfig, read: ReadStage, *, sha256: str = "",
                    limits: Limits | Mapping[str, Any] | None = None
                    ) -> tuple[Streams, LoadReport]:
    """The stream stage of :func:`load_log` after the readers: tf, wrench bias and frame,
    alignment on the pose clock, validation and the report. ``read`` is left unchanged."""
    sel = replace(read.selection, notes=list(read.selection.notes))
    todo = list(read.todo)
    by_name = dict(zip([n for n, _c in todo], read.series, strict=True))
    tree, base, tf_notes = _tree_and_pose(log, sel, config, by_name)
    opts = config.wrench_options
    check: Future[list[str] | None] | None = None
    if opts.bias == "none" and not opts.tool_mass:  # a warning only: beside the alignment
        pool = ThreadPoolExecutor(1)  # (compiled passes and numpy's partition release the GIL)
        check = pool.submit(bias_warning, by_name["wrench"], opts)
        pool.shutdown(wait=False)
    wrench, w_notes, w_warn, w_info = prepare_wrench(by_name["wrench"], tree, base, opts,
                                                     check_bias=check is None)
    by_name["wrench"] = wrench
    sel.notes.extend(tf_notes + w_notes)
    if _pose_from_tf(sel, config):
        todo.insert(0, ("pose", sel.pose))
    extras = {n.split(":", 1)[1]: s for n, s in by_name.items() if n.startswith("extra:")}
    streams, align_warn = align(AlignInput(
        pose=by_name["pose"], wrench=by_name["wrench"], twist=by_name.get("twist"),
        extras=extras, axes=tuple(config.axes), log_span=log.duration or None))
    streams, valid_warn = validate_streams(streams, limits)  # H6: values checked on entry
    align_warn = [*align_warn, *valid_warn]
    if check is not None:
        w_warn = [*w_warn, *(check.result() or [])]
    reports = {n: _report(n, c, by_name[n]) for n, c in todo}
    warnings = list(log.warnings)
    for n, s in by_name.items():
        warnings.extend(f"{n} {s.topic}: {w}" for w in s.stats.warnings
                        if w not in log.warnings)
    warnings.extend(align_warn)
    warnings.extend(w_warn)
    warnings = _dedupe(warnings)
    info = dict(streams.info)
    info.update({
        "format": log.format,
        "path": str(log.path),
        "streams": {n: asdict(r) for n, r in reports.items()},
        "warnings": warnings,
        "notes": list(sel.notes),
        "wrench": w_info,
        "base_frame": base,
    })
    streams = Streams(t=streams.t, position=streams.position, wrench=streams.wrench,
                      velocity=streams.velocity, axes=streams.axes, t0=streams.t0,
                      orientation=streams.orientation, extras=streams.extras, info=info)
    report = LoadReport(
        path=str(log.path), format=log.format, sha256=sha256, streams=reports,
        warnings=warnings, metadata={k: dict(v) for k, v in log.metadata.items()},
        log_duration=log.duration, duration=streams.duration, samples=streams.n,
        notes=list(sel.notes))
    return streams, report




def load_log(log: Log, config: StreamConfig | None = None, *, sha256: str = "",
             limits: Limits | Mapping[str, Any] | None = None) -> tuple[Streams, LoadReport]:
    """:func:`load_streams` on an already opened log."""
    config = config or StreamConfig()
    return prepare_streams(log, config, read_streams(log, config), sha256=sha256,
                           limits=limits)


def _config(config: StreamConfig | Mapping[str, Any] | None) -> StreamConfig:
    if config is None:
        return StreamConfig()
    if isinstance(config, StreamConfig):
        return config
    return StreamConfig.from_mapping(config)


def peek_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The metadata of a log (MCAP records / ``/dsreplay/metadata``) without reading streams."""
    with open_log(path, allow_empty=True) as log:
        return {k: dict(v) for k, v in log.metadata.items()}


def load_streams(path: str | Path, config: StreamConfig | Mapping[str, Any] | None = None,
                 *, limits: Limits | Mapping[str, Any] | None = None
                 ) -> tuple[Streams, LoadReport]:
    """Open ``path``, choose and read the streams, align them on the pose clock.

    Raises:
        AmbiguousStreamsError: a stream has several candidates or a named topic is missing
            (one message listing each stream in doubt and the flag that chooses).
        LogError / DataError subclasses: unreadable log, empty or non-overlapping streams.
    """
    cfg = _config(config)
    digest = sha256_of(path) if Path(path).exists() else ""
    with open_log(path) as log:
        return load_log(log, cfg, sha256=digest, limits=limits)


def _describe_extras(log: Log, out: dict[str, Any]) -> None:
    """``out["tf"]``: the tf tree (frame, parent, rate, static); ``out["fields"]``: the
    numeric fields of custom types with their shapes (what ``--pose-field`` etc. take)."""
    from dsreplay.streams.tf import read_tf, tf_topics

    topics = tf_topics(log)
    if topics:
        try:
            tree = read_tf(log, topics)
            out["tf"] = tree.describe()
            out["warnings"].extend(tree.notes)
        except DsreplayError as err:
            out["warnings"].append(f"tf: {err}")
    for t in log.topics:
        if t.count == 0 or not is_custom(t.msgtype):
            continue
        try:
            out["fields"][t.topic] = numeric_fields(log.first_message(t.topic))
        except DsreplayError as err:
            out["warnings"].append(f"{t.topic}: {err}")


def inspect_log(path: str | Path, config: StreamConfig | Mapping[str, Any] | None = None
                ) -> dict[str, Any]:
    """Describe a log for ``dsreplay inspect``: topics, types, counts, rates, duration,
    metadata, warnings, and the streams ``fit`` would use -- or why it cannot choose.

    ``streams`` maps pose/wrench/twist to the chosen topic (``None`` if none); when the
    choice is ambiguous it is empty and ``selection_error``, ``problems`` and ``candidates``
    say why (the message is also the last warning)."""
    cfg = _config(config)
    with open_log(path, allow_empty=True) as log:
        out: dict[str, Any] = {
            "path": str(log.path),
            "format": log.format,
            "messages": log.message_count,
            "duration": log.duration,
            "t_start": log.t_start,
            "t_end": log.t_end,
            "topics": [
                {"topic": t.topic, "type": t.msgtype, "msgtype": t.msgtype, "count": t.count,
                 "rate": t.rate,
                 "t_start": t.t_start, "t_end": t.t_end, "encoding": t.encoding}
                for t in log.topics
            ],
            "metadata": {k: dict(v) for k, v in log.metadata.items()},
            "warnings": list(log.warnings),
            "streams": {},
            "selection_error": None,
            "candidates": {},
            "tf": [],
            "fields": {},
        }
        _describe_extras(log, out)
        try:
            sel = select(log, cfg)
        except AmbiguousStreamsError as err:
            out["selection_error"] = str(err)
            out["warnings"].append(str(err))
            out["problems"] = dict(err.problems)
            out["candidates"] = {k: [{"topic": t, "type": m} for t, m in v]
                                 for k, v in err.candidates.items()}
            return out
        except DsreplayError as err:
            out["selection_error"] = str(err)
            out["warnings"].append(str(err))
            return out
        out["streams"] = {
            "pose": sel.pose.as_dict(),
            "wrench": sel.wrench.as_dict(),
            "twist": sel.twist.as_dict() if sel.twist else None,
            "extras": {k: v.as_dict() for k, v in sorted(sel.extras.items())},
        }
        out["notes"] = list(sel.notes)
        return out


__all__ = ["LoadReport", "ReadStage", "StreamConfig", "StreamReport", "inspect_log", "load_log",
           "load_streams", "peek_metadata", "prepare_streams", "read_streams",
           "sha256_of"]
