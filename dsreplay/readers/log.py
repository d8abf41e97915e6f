"""The facade: :func:`open_log` detects the format, :class:`Log` lists topics and reads series.

Formats (``Log.format``):

- ``"ros1"``: a ROS 1 ``.bag`` (rosbags; bags without a usable index are recovered by scanning)
- ``"ros2-mcap"`` / ``"ros2-sqlite3"``: a ROS 2 bag folder with ``metadata.yaml`` (split bags
  included; counts and time ranges come from the messages, not ``metadata.yaml``)
- ``"mcap"``: a plain ``.mcap`` file (ros2msg/CDR, ros1msg, JSON encodings)
- ``"ros2-sqlite3"`` also for a lone ``.db3`` file
- ``"csv"`` / ``"parquet"``: tables, see :mod:`dsreplay.readers.tables`
"""

from __future__ import annotations

import functools
import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path, PurePath
from types import TracebackType
from typing import Any, Literal

import numpy as np

from dsreplay.errors import DsreplayError
from dsreplay.readers.decode import SUPPORTED_ENCODINGS, DecoderCache
from dsreplay.readers.errors import (
    ChildFrameError,
    DecodeError,
    EmptyLogError,
    EmptyStreamError,
    FieldPathError,
    LogFormatError,
    TopicNotFoundError,
    UnsupportedEncodingError,
)
from dsreplay.readers.extract import Plan, array_columns, make_plan
from dsreplay.readers.layouts import (
    FIXED_TYPES,
    Bulk,
    FixedType,
    decode_fixed,
    decode_multiarray,
    decode_scalar,
)
from dsreplay.readers.model import (
    KINDS,
    FloatArray,
    IntArray,
    Kind,
    ReadStats,
    Series,
    TimeSource,
    TopicInfo,
    kinds_for,
    natural_kind,
    rate_of,
)
from dsreplay.readers.raw import RawChannel, RawPiece, RawSource
from dsreplay.readers.tables import TableTopic, read_table

METADATA_TOPIC = "/dsreplay/metadata"
"""std_msgs/String topic holding the log metadata as JSON (bags have no metadata records)."""

Decoder = Literal["auto", "reference"]
Container = Literal["bulk", "reference"]

_NO_STAMP = np.iinfo(np.int64).min
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_BAG_MAGIC = b"#ROSBAG V"
_SQLITE_MAGIC = b"SQLite format 3\x00"
_PARQUET_MAGIC = b"PAR1"


@dataclass(frozen=True)
class ReadRequest:
    """One series to read (see :meth:`Log.read` for the fields)."""

    topic: str
    kind: Kind | None = None
    time_source: TimeSource = "header"
    child_frame: str | None = None
    field_path: str | None = None
    decoder: Decoder = "auto"


@dataclass
class _Part:
    stamp: IntArray | None
    log: IntArray
    values: FloatArray
    frames: list[str]
    child: list[str] | None = None
    text: list[str] | None = None
    at: int = -1  # first row in the request's preallocated arrays (-1: arrays of its own)
    finite: bool | None = None  # every value finite (None: not known)


@dataclass
class _Prealloc:
    """Arrays for the bulk-decoded rows of one request, sized from the index's message
    counts, so pieces are decoded into slices instead of being joined at the end."""

    values: FloatArray
    stamp: IntArray | None
    log: IntArray
    used: int = 0


@dataclass
class _Acc:
    """Accumulates the decoded parts of one request."""

    req: ReadRequest
    kind: Kind
    msgtype: str
    channels: list[RawChannel]
    cache: DecoderCache
    parts: list[_Part] = field(default_factory=list)
    messages: int = 0
    decode_errors: int = 0
    mismatched: int = 0
    plan: Plan | None = None
    columns: tuple[str, ...] | None = None
    finish_fn: Any = None
    used: set[str] = field(default_factory=set)
    tf: bool = False
    first_error: str = ""
    pre: _Prealloc | None = None

    def _slots(self, ft: FixedType, n: int) -> tuple[FloatArray, IntArray | None] | None:
        """Slices of the preallocated arrays for ``n`` more rows of ``ft`` (``None`` when
        they do not fit: counts that undercount, or a topic mixing layouts)."""
        if self.pre is None:
            cap = sum(c.count for c in self.channels)
            if cap < n:
                return None
            self.pre = _Prealloc(np.empty((cap, ft.nfloat)),
                                 np.empty(cap, np.int64) if ft.stamped else None,
                                 np.empty(cap, np.int64))
        pre = self.pre
        a = pre.used
        if (a + n > pre.values.shape[0] or pre.values.shape[1] != ft.nfloat
                or (pre.stamp is not None) != ft.stamped):
            return None
        return pre.values[a : a + n], (pre.stamp[a : a + n] if pre.stamp is not None else None)

    def _put(self, piece: RawPiece, frame: str, finite: bool | None) -> None:
        """Record ``piece``'s rows just decoded into the preallocated arrays."""
        pre = self.pre
        assert pre is not None
        a, n = pre.used, piece.n
        b = a + n
        pre.log[a:b] = piece.log_time
        pre.used = b
        last = self.parts[-1] if self.parts else None
        if last is not None and last.at >= 0 and last.at + last.log.shape[0] == a and (
                last.frames[0] == frame):  # extend the run of rows
            a = last.at
            finite = finite and last.finite
            self.parts.pop()
        stamp = pre.stamp[a:b] if pre.stamp is not None else None
        self.parts.append(_Part(stamp, pre.log[a:b], pre.values[a:b], [frame], at=a,
                                finite=finite))

    def add(self, channel: RawChannel, piece: RawPiece) -> None:
        self.messages += piece.n
        if self.req.decoder == "auto" and self._bulk(channel, piece):
            self.used.add("bulk")
            return
        self.used.add("per-message")
        self._per_message(channel, piece)

    def _set_columns(self, cols: tuple[str, ...]) -> bool:
        if self.columns is None:
            self.columns = cols
        return self.columns == cols

    def _bulk(self, channel: RawChannel, piece: RawPiece) -> bool:
        if self.req.field_path is not None or self.req.child_frame is not None:
            return False
        enc = channel.encoding
        ft = FIXED_TYPES.get(self.msgtype)
        if ft is not None and ft.kind == self.kind:
            if self.columns is not None and self.columns != ft.columns:
                return False
            done = piece.decoded if isinstance(piece.decoded, Bulk) else None  # in a thread
            slots = self._slots(ft, piece.n)
            if slots is None:
                b = done or decode_fixed(piece, ft, enc)
                if b is None or not self._set_columns(ft.columns):
                    return False
                self.parts.append(_Part(b.stamp_ns, piece.log_time, b.values, [b.frame_id],
                                        finite=b.finite))
                return True
            if done is not None and (done.stamp_ns is None) == (slots[1] is None):
                b = done
                slots[0][...] = done.values
                if slots[1] is not None and done.stamp_ns is not None:
                    slots[1][...] = done.stamp_ns
            else:
                b = decode_fixed(piece, ft, enc, values_out=slots[0], stamp_out=slots[1])
            if b is None or not self._set_columns(ft.columns):
                return False
            self._put(piece, b.frame_id, b.finite)
            return True
        if self.kind != "array":
            return False
        if self.msgtype == "std_msgs/msg/Float64MultiArray":
            r = decode_multiarray(piece, enc)
            if r is None:
                return False
            bulk, lay = r
            label = lay.labels[0] if lay.labels else ""
            cols = array_columns(label, lay.count)
            if not self._set_columns(cols):
                return False
            self.parts.append(_Part(None, piece.log_time, bulk.values, [""]))
            return True
        b2 = decode_scalar(piece, self.msgtype, enc)
        if b2 is None or not self._set_columns(("data",)):
            return False
        self.parts.append(_Part(None, piece.log_time, b2.values, [""]))
        return True

    def _per_message(self, channel: RawChannel, piece: RawPiece) -> None:
        decode, _backend = self.cache.get(channel)
        stamps: list[int] = []
        logs: list[int] = []
        rows: list[Any] = []
        frames: list[str] = []
        extra: list[str] = []
        has_stamp = False
        for i in range(piece.n):
            try:
                msg = decode(piece.payload(i))
            except Exception as err:  # rosbags/mcap raise many types on damaged payloads
                self.decode_errors += 1
                if not self.first_error:
                    self.first_error = f"{type(err).__name__}: {str(err)[:160]}"
                continue
            if self.plan is None:
                self.plan = make_plan(self.kind, self.msgtype, msg, self.req.field_path)
                self.tf = self.plan.tf
                self.finish_fn = self.plan.finish
                if self.plan.columns is not None and not self._set_columns(self.plan.columns):
                    raise DecodeError(f"{self.req.topic}: messages decode to columns "
                                      f"{self.plan.columns}, earlier ones to {self.columns}")
            try:
                out = self.plan.rows(msg)
            except Exception as err:  # a message missing fields the first one had
                self.decode_errors += 1
                if not self.first_error:
                    self.first_error = f"{type(err).__name__}: {str(err)[:160]}"
                continue
            t_log = int(piece.log_time[i])
            width = self._raw_width()
            for st, vals, fr, ex in out:
                if len(vals) != width:
                    self.mismatched += 1
                    continue
                if st is not None:
                    has_stamp = True
                stamps.append(_NO_STAMP if st is None else st)
                logs.append(t_log)
                rows.append(vals)
                frames.append(fr)
                extra.append(ex)
        if not logs:
            return
        width = self._raw_width()
        values = (np.asarray(rows, dtype=np.float64).reshape(len(rows), width) if width
                  else np.zeros((len(rows), 0)))
        assert self.plan is not None
        self.parts.append(_Part(
            np.asarray(stamps, dtype=np.int64) if has_stamp else None,
            np.asarray(logs, dtype=np.int64), values, frames,
            child=extra if self.plan.tf else None,
            text=extra if self.plan.text else None,
        ))

    def _raw_width(self) -> int:
        """Numbers per row before ``finish_fn`` (16 for a 4x4 matrix read as a pose)."""
        if self.plan is not None and self.plan.width is not None:
            return self.plan.width
        return len(self.columns or ())

    # -- finishing ------------------------------------------------------------------------
    def finish(self, damage_notes: list[str], bytes_lost: int, lost: int | None) -> Series:
        topic = self.req.topic
        notes: list[str] = []
        if not self.parts:
            if self.messages == 0:
                raise EmptyStreamError(f"{topic}: the topic has no messages" + (
                    " (the log is damaged: " + "; ".join(damage_notes[:2]) + ")"
                    if damage_notes else ""))
            why = f" (first error: {self.first_error})" if self.first_error else ""
            raise DecodeError(f"{topic}: none of its {self.messages} messages could be "
                              f"decoded as {self.kind}{why}")
        cols = self.columns or ()
        width = len(cols)
        values = _join([p.values for p in self.parts])
        log = _join([p.log for p in self.parts])
        has_stamp = all(p.stamp is not None for p in self.parts)
        bounds = np.cumsum([0] + [p.log.shape[0] for p in self.parts])
        child = ([c for p in self.parts for c in (p.child or [])] if self.tf else None)
        text = [c for p in self.parts for c in (p.text or [])] if self.kind == "string" else None
        if self.finish_fn is not None:
            values = self.finish_fn(values)
        n_all = int(log.shape[0])
        keep: Any = None  # None: every sample (no mask is built in the common case)
        if self.tf and child is not None:
            keep = self._select_child(child)
        time_source: TimeSource = self.req.time_source
        if time_source == "header":
            if not has_stamp:
                time_source = "log"
                if self.kind in ("pose", "twist", "wrench"):  # arrays/strings rarely have one
                    notes.append(f"{self.msgtype} has no header stamp: used log (receive) "
                                 "time")
                t_ns = log
            else:
                t_ns = _join([p.stamp for p in self.parts if p.stamp is not None])
                if keep is not None or int(t_ns.min()) <= 0:  # else: every stamp is set
                    keep = np.ones(n_all, dtype=bool) if keep is None else keep
                    stamped = keep & (t_ns != _NO_STAMP)
                    zero = stamped & (t_ns <= 0)
                    if stamped.any() and zero[stamped].all():
                        time_source = "log"
                        t_ns = log
                        notes.append("header stamps are all zero: used log (receive) time")
                    elif zero.any():
                        notes.append(f"dropped {int(zero.sum())} samples with a zero header "
                                     "stamp")
                        keep &= ~zero
                    keep &= t_ns != _NO_STAMP
        else:
            t_ns = log
        n_sel = n_all if keep is None else int(keep.sum())
        nonfinite = 0
        # every part's decoder found its values finite: no pass; else a finite sum: every
        # value finite (one pass, no (n, width) mask); an infinite or NaN one (or finite
        # values overflowing it) is checked value by value
        known = self.finish_fn is None and all(p.finite for p in self.parts)
        with np.errstate(over="ignore", invalid="ignore"):
            total = values.sum() if width and not known else 0.0
        if width and not (np.isfinite(total) or bool(np.isfinite(values).all())):
            finite = np.isfinite(values).all(axis=1)
            keep = np.ones(n_all, dtype=bool) if keep is None else keep
            nonfinite = int((keep & ~finite).sum())
            keep &= finite
        whole = n_sel == n_all and nonfinite == 0
        idx = None if whole else np.flatnonzero(keep)  # None: every row, in order
        t_sel = t_ns if idx is None else t_ns[idx]
        unsorted = 0
        smin = 1  # strictly increasing (the common case: one comparison, no (n,) diff)
        if t_sel.shape[0] > 1 and not bool(np.all(t_sel[1:] > t_sel[:-1])):
            steps = np.diff(t_sel)
            smin = int(steps.min())
        if smin < 0:
            unsorted = int((steps < 0).sum())
            order = np.argsort(t_sel, kind="stable")
            idx = order if idx is None else idx[order]
            t_sel = t_sel[order]
            notes.append(f"{unsorted} samples were out of time order: sorted")
            whole = False
        dup = 0
        if t_sel.shape[0] > 1 and (unsorted or smin == 0):
            first = np.concatenate(([True], np.diff(t_sel) != 0))
            dup = int((~first).sum())
            if dup:
                idx = np.flatnonzero(first) if idx is None else idx[first]
                t_sel = t_sel[first]
                notes.append(f"{dup} samples repeated an earlier stamp: kept the first")
                whole = False
        if nonfinite:
            notes.append(f"dropped {nonfinite} samples with NaN/inf values")
        if self.decode_errors:
            notes.append(f"{self.decode_errors} messages could not be decoded and were skipped"
                         f" (first: {self.first_error})")
        if self.mismatched:
            notes.append(f"{self.mismatched} samples had a different number of values than "
                         "the first and were skipped")
        if t_sel.shape[0] == 0:
            raise EmptyStreamError(
                f"{topic}: no usable samples: {self.messages} messages, {n_sel} selected, "
                f"{nonfinite} non-finite" + (f"; {'; '.join(notes)}" if notes else ""))
        frame_id = self._frame_at(0 if idx is None else int(idx[0]), bounds)
        distinct = sorted({f for p in self.parts for f in set(p.frames)})
        self.parts = []  # the decoded pieces are joined: free them before the next topic
        if self.pre is not None and whole and 10 * self.pre.used < 9 * self.pre.log.shape[0]:
            values, t_sel = values.copy(), t_sel.copy()  # far fewer rows than counted
        self.pre = None
        if len(distinct) > 1:
            notes.append(f"samples carry several frame_ids: {distinct[:5]}")
        decoder = ("mixed" if len(self.used) > 1 else next(iter(self.used), "per-message"))
        stats = ReadStats(
            messages=self.messages, samples=int(t_sel.shape[0]), nonfinite_dropped=nonfinite,
            duplicates_removed=dup, unsorted_fixed=unsorted,
            decode_errors=self.decode_errors + self.mismatched, bytes_lost=bytes_lost,
            messages_lost=lost, time_source=time_source, decoder=decoder,
            warnings=tuple(notes + damage_notes),
        )
        return Series(
            t=np.divide(t_sel, 1e9, dtype=np.float64),
            values=np.ascontiguousarray(values if idx is None else values[idx]),
            columns=cols, topic=topic, msgtype=self.msgtype, frame_id=frame_id,
            kind=self.kind, stats=stats, t_ns=np.asarray(t_sel, dtype=np.int64),
            text=(() if text is None else tuple(text) if idx is None
                  else tuple(text[i] for i in idx)),
        )

    def _frame_at(self, i: int, bounds: Any) -> str:
        """frame_id of concatenated sample ``i``."""
        k = int(np.searchsorted(bounds, i, side="right")) - 1
        p = self.parts[k]
        return p.frames[0] if len(p.frames) == 1 else p.frames[i - int(bounds[k])]

    def _select_child(self, child: list[str]) -> Any:
        names = np.asarray([c.strip("/") for c in child], dtype=object)
        available = sorted(set(names.tolist()))
        want = self.req.child_frame
        if want is None:
            if len(available) == 1:
                return np.ones(len(child), dtype=bool)
            raise ChildFrameError(
                f"{self.req.topic} carries transforms to {len(available)} child frames: "
                f"{', '.join(available[:30])}; choose one with child_frame=... "
                "(--child-frame)")
        w = want.strip("/")
        if w not in available:
            raise ChildFrameError(
                f"{self.req.topic} has no transforms to child frame {want!r}; available: "
                f"{', '.join(available[:30])} (--child-frame)")
        return np.asarray(names == w, dtype=bool)


def _thread_decoder(accs: list[_Acc], channel: RawChannel) -> Any:
    """The fixed-layout decoder of ``channel``'s pieces a source may run in its reading
    threads (:data:`~dsreplay.readers.raw.Decoders`), where a request reads it in bulk."""
    if channel.encoding not in ("cdr", "ros1"):
        return None
    for acc in accs:
        ft = FIXED_TYPES.get(acc.msgtype)
        if (ft is not None and ft.kind == acc.kind and acc.req.decoder == "auto"
                and acc.req.field_path is None and acc.req.child_frame is None):
            return functools.partial(decode_fixed, ft=ft, encoding=channel.encoding)
    return None


def _join(arrays: list[Any]) -> Any:
    """``np.concatenate`` without the copy of a single array."""
    return arrays[0] if len(arrays) == 1 else np.concatenate(arrays, axis=0)


class Log:
    """An opened log: topics, metadata, and :meth:`read`.

    Attributes:
        path: the file or folder.
        format: ``"ros1"``, ``"ros2-sqlite3"``, ``"ros2-mcap"``, ``"mcap"``, ``"csv"``,
            ``"parquet"``.
        topics: :class:`TopicInfo` per topic, sorted by name.
        metadata: MCAP metadata records; for bags, the JSON of a ``/dsreplay/metadata``
            std_msgs/String topic (written by :func:`dsreplay.writers.write_log`).
        warnings: problems found while opening (truncation, damaged records, ...).
    """

    def __init__(self, path: Path, fmt: str, source: RawSource | None = None,
                 table: tuple[IntArray, list[TableTopic]] | None = None,
                 warnings: Sequence[str] = ()) -> None:
        self.path = path
        self.format = fmt
        self._source = source
        self._table = table
        self._cache = DecoderCache()
        self.warnings: list[str] = list(warnings)
        self.metadata: dict[str, dict[str, str]] = {}
        self._by_topic: dict[str, list[RawChannel]] = {}
        self.topics: list[TopicInfo] = []
        if source is not None:
            self.warnings.extend(source.warnings)
            self.warnings.extend(source.damage.notes)
            for ch in source.channels:
                self._by_topic.setdefault(ch.topic, []).append(ch)
            for topic in sorted(self._by_topic):
                chans = self._by_topic[topic]
                count = sum(c.count for c in chans)
                starts = [c.t_start_ns for c in chans if c.t_start_ns is not None]
                ends = [c.t_end_ns for c in chans if c.t_end_ns is not None]
                t0 = min(starts) / 1e9 if starts else None
                t1 = max(ends) / 1e9 if ends else None
                types = sorted({c.msgtype for c in chans})
                encs = sorted({c.encoding for c in chans})
                self.topics.append(TopicInfo(topic, " | ".join(types), count, t0, t1,
                                             rate_of(count, t0, t1), ",".join(encs)))
            self.metadata = {k: dict(v) for k, v in source.metadata.items()}
        elif table is not None:
            t_ns, ttopics = table
            ok = t_ns != _NO_STAMP
            t0 = float(t_ns[ok].min()) / 1e9 if ok.any() else None
            t1 = float(t_ns[ok].max()) / 1e9 if ok.any() else None
            for tt in sorted(ttopics, key=lambda x: x.topic):
                n = int(ok.sum())
                self.topics.append(TopicInfo(tt.topic, f"table/{tt.kind}", n, t0, t1,
                                             rate_of(n, t0, t1), fmt))

    # -- context manager ------------------------------------------------------------------
    def __enter__(self) -> Log:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Release the files."""
        if self._source is not None:
            self._source.close()

    # -- queries --------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        """Messages stored, all topics."""
        return sum(t.count for t in self.topics)

    @property
    def t_start(self) -> float | None:
        """First log time [s]."""
        v = [t.t_start for t in self.topics if t.t_start is not None]
        return min(v) if v else None

    @property
    def t_end(self) -> float | None:
        """Last log time [s]."""
        v = [t.t_end for t in self.topics if t.t_end is not None]
        return max(v) if v else None

    @property
    def duration(self) -> float:
        """Seconds from the first to the last message (log time)."""
        a, b = self.t_start, self.t_end
        return 0.0 if a is None or b is None else b - a

    def resolve_topic(self, topic: str) -> str:
        """The stored name of ``topic`` (tolerating a missing or extra leading ``/``)."""
        names = [t.topic for t in self.topics]
        if topic in names:
            return topic
        alt = [n for n in names if n.strip("/") == topic.strip("/")]
        if len(alt) == 1:
            return alt[0]
        close = [n for n in names if topic.strip("/").split("/")[-1] in n][:8]
        hint = f"; similar: {', '.join(close)}" if close else ""
        listing = ", ".join(f"{t.topic} ({t.msgtype})" for t in self.topics[:40])
        raise TopicNotFoundError(f"{self.path}: no topic {topic!r}{hint}. Topics: {listing}")

    def topic(self, topic: str) -> TopicInfo:
        """:class:`TopicInfo` of ``topic``."""
        name = self.resolve_topic(topic)
        return next(t for t in self.topics if t.topic == name)

    def first_message(self, topic: str) -> Any:
        """The first message of ``topic`` decoded (for listing custom fields)."""
        if self._source is None:
            raise DecodeError(f"{self.path}: tables have no messages to decode")
        name = self.resolve_topic(topic)
        chans = self._by_topic[name]
        keys = {c.key: c for c in chans}
        for key, piece in self._source.pieces(list(keys)):
            decode, _b = self._cache.get(keys[key])
            for i in range(piece.n):
                try:
                    return decode(piece.payload(i))
                except Exception:  # damaged payload: try the next one
                    continue
        raise EmptyStreamError(f"{name}: no decodable message")

    def read(self, topic: str, kind: Kind | None = None, *, time_source: TimeSource = "header",
             child_frame: str | None = None, field_path: str | None = None,
             decoder: Decoder = "auto") -> Series:
        """Read one topic as a :class:`Series`.

        Args:
            topic: topic name (a missing/extra leading ``/`` is tolerated).
            kind: ``"pose"``, ``"twist"``, ``"wrench"``, ``"array"``, ``"joint_state"``,
                ``"string"``; ``None`` = the natural kind of the message type (Odometry ->
                pose). Custom types need a kind and a ``field_path``.
            time_source: ``"header"`` (message stamps, the default; types without a header
                fall back to log time) or ``"log"`` (receive time). ``stats.time_source``
                says which was used.
            child_frame: the child frame to follow on a tf topic (TFMessage).
            field_path: dotted path into a custom message, e.g. ``"O_F_ext_hat_K"``; for
                JointState one of ``position`` (default), ``velocity``, ``effort``.
            decoder: ``"auto"`` (bulk numpy decoding of fixed layouts, falling back per
                batch) or ``"reference"`` (rosbags/mcap per-message decoding only).
        """
        return self.read_many([ReadRequest(topic, kind, time_source, child_frame, field_path,
                                           decoder)])[0]

    def _prepare(self, req: ReadRequest) -> tuple[ReadRequest, Kind, str, list[RawChannel]]:
        name = self.resolve_topic(req.topic)
        info = self.topic(name)
        msgtype = info.msgtype
        if " | " in msgtype:
            raise DecodeError(f"{name} carries several message types ({msgtype}); dsreplay "
                              "reads one type per topic")
        kind = req.kind
        if kind is not None and kind not in KINDS:
            raise FieldPathError(f"kind must be one of {KINDS}, not {kind!r}")
        if kind is None:
            kind = natural_kind(msgtype)
            if kind is None:
                raise FieldPathError(
                    f"{name} is a {msgtype} (not a standard type): give kind= and field_path= "
                    "(e.g. kind='wrench', field_path='O_F_ext_hat_K')")
        allowed = kinds_for(msgtype)
        if allowed and kind not in allowed and req.field_path is None:
            raise FieldPathError(f"{name} is a {msgtype}, which reads as "
                                 f"{' or '.join(allowed)}, not {kind}")
        if self._source is not None:
            for ch in self._by_topic[name]:
                if ch.encoding not in SUPPORTED_ENCODINGS:
                    raise UnsupportedEncodingError(
                        f"{name}: serialization format {ch.encoding!r} is not supported; "
                        "dsreplay reads cdr (ROS 2), ros1 and json messages")
        return replace(req, topic=name), kind, msgtype, self._by_topic.get(name, [])

    def read_many(self, requests: Sequence[ReadRequest]) -> list[Series]:
        """Read several series in one pass over the log (each chunk decompressed once)."""
        prepared = [self._prepare(r) for r in requests]
        if self._table is not None:
            return [self._read_table(req, kind) for req, kind, _m, _c in prepared]
        assert self._source is not None
        accs = [_Acc(req, kind, msgtype, chans, self._cache)
                for req, kind, msgtype, chans in prepared]
        by_key: dict[int, list[_Acc]] = {}
        chan_of: dict[int, RawChannel] = {}
        for acc in accs:
            for ch in acc.channels:
                by_key.setdefault(ch.key, []).append(acc)
                chan_of[ch.key] = ch
        decoders = {k: d for k in by_key
                    if (d := _thread_decoder(by_key[k], chan_of[k])) is not None}
        try:
            pieces = (self._source.pieces(sorted(by_key), decoders)  # type: ignore[call-arg]
                      if decoders and getattr(self._source, "decodes", False)
                      else self._source.pieces(sorted(by_key)))
            for key, piece in pieces:
                for acc in by_key.get(key, []):
                    acc.add(chan_of[key], piece)
            redo = set(getattr(self._source, "unordered", ()))
            if redo:  # sqlite3 rows out of time order: read those topics again, sorted
                again = [i for i, a in enumerate(accs) if redo & {c.key for c in a.channels}]
                for i in again:
                    a = accs[i]
                    accs[i] = _Acc(a.req, a.kind, a.msgtype, a.channels, self._cache)
                    a.parts, a.pre = [], None
                keys = sorted({c.key for i in again for c in accs[i].channels})
                for key, piece in self._source.sorted_pieces(keys):  # type: ignore[attr-defined]
                    for i in again:
                        if any(c.key == key for c in accs[i].channels):
                            accs[i].add(chan_of[key], piece)
        except DsreplayError:
            raise
        except Exception as err:  # safety net: never let a library exception escape
            raise LogFormatError(f"{self.path}: unexpected {type(err).__name__} while reading "
                                 f"({str(err)[:200]}); the file may be damaged") from err
        dmg = self._source.damage
        out = []
        for acc in accs:
            lost_known = sum(dmg.messages_lost.get(c.key, 0) for c in acc.channels)
            lost: int | None = lost_known
            if dmg.bytes_lost and not lost_known:
                lost = None
            try:
                out.append(acc.finish(list(dmg.notes), dmg.bytes_lost, lost))
            finally:
                acc.parts = []
                acc.pre = None
        return out

    def _read_table(self, req: ReadRequest, kind: Kind) -> Series:
        assert self._table is not None
        t_ns_all, ttopics = self._table
        tt = next(x for x in ttopics if x.topic == req.topic)
        ok = t_ns_all != _NO_STAMP
        vals = tt.values
        finite = np.isfinite(vals).all(axis=1) if vals.shape[1] else np.ones(len(ok), bool)
        bad = int((ok & ~finite).sum())
        keep = ok & finite
        idx = np.flatnonzero(keep)
        t = t_ns_all[idx]
        notes: list[str] = []
        unsorted = 0
        if t.shape[0] > 1 and bool((np.diff(t) < 0).any()):
            unsorted = int((np.diff(t) < 0).sum())
            order = np.argsort(t, kind="stable")
            idx, t = idx[order], t[order]
            notes.append(f"{unsorted} rows were out of time order: sorted")
        dup = 0
        if t.shape[0] > 1:
            first = np.concatenate(([True], np.diff(t) != 0))
            dup = int((~first).sum())
            if dup:
                idx, t = idx[first], t[first]
                notes.append(f"{dup} rows repeated an earlier time: kept the first")
        if bad:
            notes.append(f"dropped {bad} rows with empty or non-finite values")
        if t.shape[0] == 0:
            raise EmptyStreamError(f"{self.path}: column group {req.topic} has no usable rows")
        stats = ReadStats(messages=int(ok.sum()), samples=int(t.shape[0]), nonfinite_dropped=bad,
                          duplicates_removed=dup, unsorted_fixed=unsorted, time_source="log",
                          decoder="table", warnings=tuple(notes))
        text = tuple(tt.text[i] for i in idx) if tt.text is not None else ()
        return Series(t=t.astype(np.float64) / 1e9, values=np.ascontiguousarray(vals[idx]),
                      columns=tt.columns, topic=tt.topic, msgtype=f"table/{tt.kind}",
                      frame_id="", kind=kind, stats=stats, t_ns=t, text=text)

    def __iter__(self) -> Iterator[TopicInfo]:
        return iter(self.topics)

    def __repr__(self) -> str:
        return (f"Log({str(self.path)!r}, format={self.format!r}, topics={len(self.topics)}, "
                f"messages={self.message_count}, duration={self.duration:.3f}s)")


# -- opening -------------------------------------------------------------------------------


def _sniff(path: Path) -> bytes:
    try:
        with path.open("rb") as fh:
            return fh.read(16)
    except OSError as err:
        raise LogFormatError(f"{path}: cannot read ({err.strerror})") from None


def _bag_folder(path: Path, container: Container = "bulk") -> tuple[str, RawSource]:
    from ruamel.yaml import YAML

    meta = path / "metadata.yaml"
    try:
        doc = YAML(typ="safe").load(meta.read_text())
        info = doc["rosbag2_bagfile_information"]
        storage = str(info.get("storage_identifier", ""))
        files = [path / PurePath(str(x)).name for x in info.get("relative_file_paths", [])]
        mode = str(info.get("compression_mode", "") or "").lower()
        declared = {
            str(t["topic_metadata"]["name"]): str(t["topic_metadata"].get("serialization_format",
                                                                          "cdr"))
            for t in info.get("topics_with_message_count", []) or []
        }
    except Exception as err:  # YAML errors, KeyError, TypeError on malformed metadata
        raise LogFormatError(f"{meta}: not a valid rosbag2 metadata.yaml ({type(err).__name__}: "
                             f"{str(err)[:160]})") from None
    fmt = f"ros2-{storage}" if storage in ("mcap", "sqlite3") else f"ros2-{storage or 'unknown'}"
    bad = sorted({f for f in declared.values() if f != "cdr"})
    if declared and bad and all(f != "cdr" for f in declared.values()):
        raise UnsupportedEncodingError(
            f"{path}: every topic is serialized as {', '.join(map(repr, bad))}; dsreplay reads "
            "ROS 2 bags serialized as cdr (the rmw default). This bag cannot be decoded")
    if storage == "mcap" and mode in ("", "none"):
        missing = [str(f) for f in files if not f.exists()]
        if missing:
            raise LogFormatError(f"{path}: metadata.yaml lists files that are missing: {missing}")
        if not files:
            raise EmptyLogError(f"{path}: metadata.yaml lists no storage files")
        from dsreplay.readers.mcapfile import McapSource

        return fmt, McapSource(files, fmt)
    if storage == "sqlite3" and container == "bulk":
        from dsreplay.readers.sqlite import Sqlite3Source, Sqlite3UnusableError

        try:
            return fmt, Sqlite3Source(path, files, info, fmt)
        except Sqlite3UnusableError:  # compressed, unusual or damaged: rosbags says why
            pass
    from dsreplay.readers.rosbagsrc import Ros2Source

    return fmt, Ros2Source(path, fmt, bulk=container == "bulk")


def _open_source(path: Path, container: Container = "bulk"
                 ) -> tuple[str, RawSource | None, tuple[IntArray, list[TableTopic]] | None,
                            list[str]]:
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            fmt, src = _bag_folder(path, container)
            return fmt, src, None, []
        inside = sorted(p.name for p in path.iterdir()
                        if p.suffix in (".mcap", ".db3", ".bag", ".csv", ".parquet"))
        hint = (f"; it holds {', '.join(inside[:10])}: open one of those files directly"
                if inside else "")
        raise LogFormatError(f"{path} is a folder without metadata.yaml, so not a ROS 2 bag"
                             f"{hint}")
    if path.name == "metadata.yaml":
        return _open_source(path.parent, container)
    if path.stat().st_size == 0:
        raise EmptyLogError(f"{path} is a zero-byte file: nothing was recorded (was the "
                            "recorder killed before writing?)")
    head = _sniff(path)
    suffix = path.suffix.lower()
    if head.startswith(_MCAP_MAGIC[: min(len(head), 8)]) and (head[:1] == b"\x89"):
        from dsreplay.readers.mcapfile import McapSource

        return "mcap", McapSource([path], "mcap"), None, []
    if head.startswith(_BAG_MAGIC):
        from dsreplay.readers.rosbagsrc import Ros1Source

        if container == "bulk":
            from dsreplay.readers.ros1scan import IndexUnusableError, Ros1IndexSource

            try:
                return "ros1", Ros1IndexSource(path), None, []
            except IndexUnusableError:  # no index, damaged, unusual: rosbags and its recovery
                pass
        return "ros1", Ros1Source(path), None, []
    if head.startswith(_SQLITE_MAGIC):
        from dsreplay.readers.rosbagsrc import Ros2Source

        if container == "bulk":
            from dsreplay.readers.sqlite import Sqlite3Source, Sqlite3UnusableError

            try:
                return "ros2-sqlite3", Sqlite3Source(path, [path], None), None, []
            except Sqlite3UnusableError:
                pass

        return ("ros2-sqlite3", Ros2Source(path, "ros2-sqlite3", bulk=container == "bulk"),
                None, [])
    if suffix in (".csv", ".parquet", ".pq") or head.startswith(_PARQUET_MAGIC):
        fmt = "csv" if suffix == ".csv" else "parquet"
        t_ns, topics, warns = read_table(path)
        return fmt, None, (t_ns, topics), warns
    kinds = {".bag": "a ROS 1 bag", ".mcap": "an MCAP file", ".db3": "a sqlite3 bag"}
    what = kinds.get(suffix)
    if what:
        raise LogFormatError(f"{path} is named like {what} but its content is not (first "
                             f"bytes {head[:8]!r}); the file is damaged or mislabelled")
    raise LogFormatError(
        f"{path}: unknown log format; dsreplay reads ROS 1 .bag, ROS 2 bag folders "
        "(metadata.yaml + .db3/.mcap), .mcap, .db3, .csv and .parquet files")


_STRING = "std_msgs/msg/String"
_STRING_SCHEMAS = ("", "string data")
"""The embedded definitions of a plain std_msgs/String (comments and blank lines dropped)."""


def _plain_string(channel: RawChannel) -> bool:
    """Whether ``channel`` holds std_msgs/String as ROS defines it, in CDR or ROS 1."""
    if channel.msgtype != _STRING or channel.encoding not in ("cdr", "ros1"):
        return False
    if channel.schema_encoding not in ("", "ros2msg", "ros1msg"):
        return False
    lines = [ln.split("#", 1)[0].strip() for ln in channel.schema.splitlines()]
    return " ".join(" ".join(ln.split()) for ln in lines if ln) in _STRING_SCHEMAS


def _string_text(payload: bytes, encoding: str) -> str | None:
    """The ``data`` of one std_msgs/String payload, or None where it is not exactly one
    little-endian CDR (header, length with its NUL, the bytes, the NUL) or ROS 1 (length,
    the bytes) string of UTF-8."""
    if encoding == "cdr":
        if len(payload) < 9 or payload[:4] != b"\x00\x01\x00\x00":
            return None
        n = int.from_bytes(payload[4:8], "little")
        if n < 1 or len(payload) != 8 + n or payload[-1] != 0:
            return None
        raw = payload[8:-1]
    else:
        if len(payload) < 4 or len(payload) != 4 + int.from_bytes(payload[:4], "little"):
            return None
        raw = payload[4:]
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return None


def _last_string(log: Log, name: str) -> str | None:
    """The text of the last message (by log time; of equal times the first in file order,
    as the reader keeps) of the std_msgs/String topic ``name``, from its payload without a
    typestore (the metadata topic of every log dsreplay writes, read at each open); None
    where that does not apply (another definition or encoding, no message, a payload of
    another shape): then :meth:`Log.read` decodes it, the reference."""
    chans = log._by_topic.get(name, [])
    if log._source is None or not chans or not all(_plain_string(c) for c in chans):
        return None
    encoding = {c.key: c.encoding for c in chans}
    last: tuple[int, bytes, str] | None = None
    for key, piece in log._source.pieces(sorted(encoding)):
        if piece.n == 0:
            continue
        t = piece.log_time
        i = int(np.argmax(t))  # the first of this piece's latest
        if last is None or int(t[i]) > last[0]:
            last = (int(t[i]), piece.payload(i), encoding[key])
    return None if last is None else _string_text(last[1], last[2])


def _metadata_topic(log: Log) -> None:
    """Merge the JSON of the ``/dsreplay/metadata`` topic into ``log.metadata``."""
    names = [t.topic for t in log.topics]
    name = next((n for n in names if n.strip("/") == METADATA_TOPIC.strip("/")), None)
    if name is None:
        return
    try:
        text = _last_string(log, name)
        if text is None:  # the reference: decoded by rosbags / mcap
            s = log.read(name, "string", time_source="log")
            text = s.text[-1] if s.text else None
        doc = json.loads(text) if text else {}
        if not isinstance(doc, dict):
            raise ValueError("not a JSON object")
        for key, val in doc.items():
            if isinstance(val, dict) and str(key) not in log.metadata:
                log.metadata[str(key)] = {str(k): str(v) for k, v in val.items()}
    except (DsreplayError, ValueError) as err:
        log.warnings.append(f"{name}: metadata is not readable JSON ({err})")


def open_log(path: str | Path, *, allow_empty: bool = False,
             container: Container = "bulk") -> Log:
    """Open a log file or bag folder, detecting its format from its content.

    ``container="reference"`` reads ROS 1 and sqlite3 bags through rosbags message by
    message (the reference the bulk readers are tested against); ``"bulk"`` (the default)
    reads their indexes and tables in bulk.

    Raises:
        EmptyLogError: zero-byte file, or no messages (unless ``allow_empty``).
        LogFormatError: not a log dsreplay can read.
        UnsupportedEncodingError: a ROS 2 bag whose topics are not cdr-serialized.
    """
    p = Path(path)
    if not p.exists():
        raise LogFormatError(f"{p}: no such file or folder")
    try:
        fmt, src, table, warns = _open_source(p, container)
    except DsreplayError:
        raise
    except Exception as err:  # safety net: never let a library exception escape
        raise LogFormatError(f"{p}: unexpected {type(err).__name__} while opening "
                             f"({str(err)[:200]}); the file may be damaged") from err
    log = Log(p, fmt, src, table, warns)
    if log.message_count == 0 and not allow_empty:
        log.close()
        extra = f" ({'; '.join(log.warnings[:2])})" if log.warnings else ""
        raise EmptyLogError(
            f"{p}: the log holds no messages ({len(log.topics)} topics declared){extra}; "
            "was the recording stopped before any data arrived?")
    if src is not None:
        _metadata_topic(log)
    return log


__all__ = ["METADATA_TOPIC", "Log", "ReadRequest", "open_log"]

