"""The tf tree of a log: every transform of ``/tf`` and ``/tf_static`` (:func:`read_tf`), and
the pose of one frame in another composed through the tree (:meth:`TfTree.lookup`).

A log's tf topics (``tf2_msgs/TFMessage`` in ROS 2, ``tf/tfMessage`` in ROS 1, several
transforms per message) hold one edge parent -> child per child frame. Static edges (from
``/tf_static``, or a moving topic's edge with a single sample) hold for all time; moving edges
are interpolated onto one clock (translation linearly, rotation by slerp) and composed:

    T_base_child = T_ancestor_base^-1 * T_ancestor_e1 * T_e1_e2 * ... * T_en_child

with p_ac = p_ab + R_ab p_bc and q_ac = q_ab * q_bc (Hamilton product, xyzw). Messages of one
publisher share a layout (same frame names, same size) and are decoded with numpy views
(:func:`_bulk_tf`); the others by the reader's per-message decoders. The hot loops
are small compiled kernels (numba) over samples; scipy's ``Rotation`` and ``Slerp`` are their
reference (tests/test_tf.py checks them against it to 1e-12) -- scipy's per-call cost for a
1 h, 500 Hz chain is several seconds per edge, the kernels' a few milliseconds
(benchmarks/bench_tf.py).
"""

from __future__ import annotations

from array import array
from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.errors import DataError
from dsreplay.readers import POSE_COLUMNS, ReadStats, Series
from dsreplay.readers.model import TF_TYPES
from dsreplay.streams._tfkernels import _compose, _interp, _relative

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

    from dsreplay.readers import Log, TimeSource

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

BULK = True
"""Decode TFMessages sharing a layout with numpy (``False``: per message, the reference)."""

STATIC_TOPICS = ("tf_static",)
"""Topic names (without the leading ``/``) whose transforms hold for all time."""


def _norm(frame: str) -> str:
    return frame.strip().strip("/")


@dataclass
class Edge:
    """One edge of the tree: the pose of ``child`` in ``parent`` over time.

    Attributes:
        parent, child: frame names (without a leading ``/``).
        t_ns: (n,) int64 stamps, strictly increasing.
        translation: (n, 3) [m].
        rotation: (n, 4) xyzw quaternions or a scipy ``Rotation`` (parent <- child); kept
            as normalised quaternions in :attr:`quat`.
        static: held for all time (``/tf_static``).
        topic: where it came from.
    """

    parent: str
    child: str
    t_ns: IntArray
    translation: FloatArray
    rotation: Any
    static: bool
    topic: str
    quat: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        q = (self.rotation.as_quat() if hasattr(self.rotation, "as_quat")  # a Rotation
             else np.asarray(self.rotation, dtype=np.float64))
        q = np.ascontiguousarray(q.reshape(-1, 4))
        nn = np.einsum("ij,ij->i", q, q)
        if q.shape[0] and float(np.abs(nn - 1.0).max()) > 1e-12:
            q = q / np.sqrt(nn)[:, None]
        self.quat = q
        self.translation = np.ascontiguousarray(self.translation, dtype=np.float64)
        self.rotation = None  # the quaternions are the one copy

    @property
    def n(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def rate(self) -> float | None:
        """Mean rate [Hz] (``None`` for static edges and single samples)."""
        if self.static or self.n < 2 or self.t_ns[-1] <= self.t_ns[0]:
            return None
        return (self.n - 1) / (float(self.t_ns[-1] - self.t_ns[0]) / 1e9)

    @property
    def held(self) -> bool:
        """Held constant: static, or a single sample."""
        return self.static or self.n == 1

    def at(self, t_ns: IntArray) -> tuple[FloatArray, FloatArray]:
        """Translation (N, 3) and quaternion (N, 4) at ``t_ns``: held edges broadcast their
        latest value; moving ones interpolate (linear / slerp), clamped to their span."""
        m = t_ns.shape[0]
        if self.held:
            return (np.broadcast_to(self.translation[-1], (m, 3)),
                    np.broadcast_to(self.quat[-1], (m, 4)))
        if m and t_ns[0] >= self.t_ns[0]:  # t_ns a run of this edge's own stamps: a view
            a = int(np.searchsorted(self.t_ns, t_ns[0]))
            if a + m <= self.n and np.array_equal(self.t_ns[a:a + m], t_ns):
                return self.translation[a:a + m], self.quat[a:a + m]
        order = None
        if m > 1 and not bool((np.diff(t_ns) >= 0).all()):
            order = np.argsort(t_ns, kind="stable")
            t_ns = t_ns[order]
        p = np.empty((m, 3))
        q = np.empty((m, 4))
        _interp(self.t_ns, self.translation, self.quat, np.ascontiguousarray(t_ns), p, q)
        if order is not None:
            inv = np.empty_like(order)
            inv[order] = np.arange(m)
            p, q = p[inv], q[inv]
        return p, q


@dataclass
class TfTree:
    """The frames of a log and their edges (one parent per child, as in tf2).

    Attributes:
        edges: child frame -> :class:`Edge`.
        notes: what was decided while building (conflicting parents, ...).
    """

    edges: dict[str, Edge] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def frames(self) -> list[str]:
        """Every frame named in the tree, sorted."""
        names = set(self.edges) | {e.parent for e in self.edges.values()}
        return sorted(names)

    def __contains__(self, frame: object) -> bool:
        return isinstance(frame, str) and _norm(frame) in self.frames

    def parent(self, frame: str) -> str | None:
        e = self.edges.get(_norm(frame))
        return e.parent if e is not None else None

    def ancestors(self, frame: str) -> list[str]:
        """``frame``, its parent, ..., up to its root."""
        out = [_norm(frame)]
        while (p := self.parent(out[-1])) is not None and p not in out:
            out.append(p)
        return out

    def root(self, frame: str) -> str:
        """The root of ``frame``'s tree."""
        return self.ancestors(frame)[-1]

    def roots(self) -> list[str]:
        return sorted({self.root(f) for f in self.frames})

    def _trees(self) -> str:
        groups: dict[str, list[str]] = {}
        for f in self.frames:
            groups.setdefault(self.root(f), []).append(f)
        return "; ".join(f"{r}: {', '.join(fs)}" for r, fs in sorted(groups.items()))

    def path(self, child: str, base: str) -> tuple[list[Edge], list[Edge]]:
        """Edges from the common ancestor down to ``base`` and down to ``child``.

        Raises:
            DataError: a frame is not in the tree, or the two are in different trees (the
                message names the frames of each tree).
        """
        c, b = _norm(child), _norm(base)
        frames = self.frames
        for name, flag in ((c, "--pose-frame"), (b, "--base-frame")):
            if name not in frames:
                raise DataError(f"tf: no frame {name!r} ({flag}); frames by tree: "
                                f"{self._trees() or 'none'}")
        up_c, up_b = self.ancestors(c), self.ancestors(b)
        common = next((f for f in up_c if f in up_b), None)
        if common is None:
            raise DataError(f"tf: no chain of transforms links {c!r} (--pose-frame) to {b!r} "
                            f"(--base-frame): they are in different trees; frames by tree: "
                            f"{self._trees()}")
        down_c = [self.edges[f] for f in reversed(up_c[: up_c.index(common)])]
        down_b = [self.edges[f] for f in reversed(up_b[: up_b.index(common)])]
        return down_b, down_c

    def clock(self, child: str, base: str) -> IntArray:
        """The lookup clock of ``child`` in ``base``: the stamps of the chain's fastest
        moving edge within the overlap of all its moving edges' spans."""
        down_b, down_c = self.path(child, base)
        moving = [e for e in (*down_b, *down_c) if not e.held]
        if not moving:
            raise DataError(f"tf: every transform between {_norm(base)!r} and {_norm(child)!r} "
                            "is static: the pose never changes (is --pose-frame right?)")
        lo = max(int(e.t_ns[0]) for e in moving)
        hi = min(int(e.t_ns[-1]) for e in moving)
        if hi < lo:
            raise DataError(f"tf: the moving transforms between {_norm(base)!r} and "
                            f"{_norm(child)!r} do not overlap in time")
        fastest = max(moving, key=lambda e: e.n)
        t = fastest.t_ns
        return t[(t >= lo) & (t <= hi)]

    def lookup(self, child: str, base: str, t_ns: IntArray | None = None
               ) -> tuple[IntArray, FloatArray, FloatArray]:
        """Pose of ``child`` in ``base`` at ``t_ns`` (default :meth:`clock`): times,
        translation (N, 3) and quaternion (N, 4) xyzw (base <- child)."""
        down_b, down_c = self.path(child, base)
        t = self.clock(child, base) if t_ns is None else np.asarray(t_ns, dtype=np.int64)
        p_c, q_c = _chain(down_c, t)  # T_common_child
        if not down_b:
            return t, p_c, q_c
        p_b, q_b = _chain(down_b, t)  # T_common_base
        p, q = np.empty_like(p_c), np.empty_like(q_c)
        _relative(p_b, q_b, p_c, q_c, p, q)
        return t, p, q

    def rotation(self, frame: str, base: str, t_ns: IntArray) -> Rotation:
        """Rotation base <- ``frame`` at ``t_ns`` (for re-expressing vectors)."""
        from scipy.spatial.transform import Rotation  # where used: 0.2 s of start-up

        return Rotation.from_quat(self.lookup(frame, base, t_ns)[2])

    def describe(self) -> list[dict[str, Any]]:
        """One row per frame: parent, rate, static/moving, samples, topic (for inspect)."""
        rows = []
        for f in self.frames:
            e = self.edges.get(f)
            rows.append({"frame": f, "parent": e.parent if e else None,
                         "static": e.held if e else None,
                         "rate": e.rate if e else None, "samples": e.n if e else 0,
                         "topic": e.topic if e else None, "root": self.root(f)})
        return rows


def _chain(edges: list[Edge], t: IntArray) -> tuple[FloatArray, FloatArray]:
    """Compose edges top-down: T = T_0 * T_1 * ... (identity for none)."""
    m = t.shape[0]
    p = np.zeros((m, 3))
    q = np.zeros((m, 4))
    q[:, 3] = 1.0
    for e in edges:
        if e.held:
            _compose(p, q, e.translation[-1:], e.quat[-1:])
        else:
            pe, qe = e.at(t)
            _compose(p, q, pe, qe)
    return p, q


@dataclass
class TransformRows:
    """Decoded transforms, one row each, before they become edges: stamps, edge codes and
    the 7 numbers (x, y, z, qx, qy, qz, qw) in flat typed buffers (cheap to append, viewed
    as numpy arrays without a copy)."""

    t_ns: array[int] = field(default_factory=lambda: array("q"))
    edge: array[int] = field(default_factory=lambda: array("l"))
    values: array[float] = field(default_factory=lambda: array("d"))
    edges: dict[tuple[str, str, bool, str], int] = field(default_factory=dict)
    messages: int = 0
    decode_errors: int = 0

    def code(self, parent: str, child: str, static: bool, topic: str) -> int:
        """The code of an edge (one per parent, child, static, topic)."""
        key = (parent, child, static, topic)
        c = self.edges.get(key)
        if c is None:
            c = self.edges[key] = len(self.edges)
        return c

    def add(self, t: int, code: int, values: tuple[float, ...]) -> None:
        self.t_ns.append(t)
        self.edge.append(code)
        self.values.extend(values)


def tf_topics(log: Log) -> list[str]:
    """The log's tf topics (TFMessage types) that have messages."""
    return [t.topic for t in log.topics if t.msgtype in TF_TYPES and t.count > 0]


def read_tf(log: Log, topics: list[str] | None = None, time_source: TimeSource = "header"
            ) -> TfTree:
    """Decode every transform of the tf topics (default: all TFMessage topics) into a tree.

    Static: topics named ``tf_static``. A child published with several parents keeps the
    parent of most samples (noted). Header stamps are used unless ``time_source="log"`` or a
    stamp is zero (then the receive time)."""
    rows = TransformRows()
    names = tf_topics(log) if topics is None else topics
    for topic in names:
        _decode_topic(log, topic, rows, time_source)
    return build_tree(rows)


def _decode_topic(log: Log, topic: str, rows: TransformRows, time_source: TimeSource) -> None:
    # The reader's per-message decoders (the same ones Log.read uses). Log has no public
    # "iterate decoded messages" call; one pass over the raw pieces of this topic.
    name = log.resolve_topic(topic)
    source = log._source
    if source is None:
        return
    chans = {c.key: c for c in log._by_topic.get(name, [])}
    static = name.strip("/").rsplit("/", 1)[-1] in STATIC_TOPICS
    for key, piece in source.pieces(sorted(chans)):
        decode, _backend = log._cache.get(chans[key])
        todo = np.arange(piece.n)
        if BULK and chans[key].encoding in ("cdr", "ros1"):
            todo = _bulk_tf(piece, chans[key].encoding == "cdr", rows, static, name,
                            time_source)
        for i in todo.tolist():
            rows.messages += 1
            try:
                msg = decode(piece.payload(i))
                transforms = list(msg.transforms)
            except Exception:  # damaged payload: counted, skipped
                rows.decode_errors += 1
                continue
            t_log = int(piece.log_time[i])
            for x in transforms:
                st = x.header.stamp
                sec = getattr(st, "sec", getattr(st, "secs", 0))
                nsec = getattr(st, "nanosec", getattr(st, "nsec", getattr(st, "nsecs", 0)))
                t = int(sec) * 1_000_000_000 + int(nsec)
                if time_source == "log" or t <= 0:
                    t = t_log
                a, q = x.transform.translation, x.transform.rotation
                code = rows.code(_norm(str(x.header.frame_id)), _norm(str(x.child_frame_id)),
                                 static, name)
                rows.add(t, code, (a.x, a.y, a.z, q.x, q.y, q.z, q.w))


def _tf_layout(data: bytes, cdr: bool
               ) -> tuple[list[tuple[str, str, int, int]], NDArray[np.bool_]] | None:
    """Where a serialized TFMessage keeps its numbers: per transform (parent, child, stamp
    offset, offset of the 7 float64), and a mask of the bytes that must be equal for another
    message to share the layout (counts, string lengths, names, the encapsulation header).
    ``None`` if it is not a little-endian TFMessage this parser knows."""
    o = 4 if cdr else 0  # CDR: 4-byte encapsulation header, alignment from there
    if cdr and data[:2] != b"\x00\x01":
        return None
    fixed = np.zeros(len(data), dtype=bool)
    fixed[:o] = True

    def align(pos: int, k: int) -> int:
        return pos if not cdr else o + -(-(pos - o) // k) * k

    def u32(pos: int) -> int:
        if pos + 4 > len(data):
            raise ValueError
        return int.from_bytes(data[pos:pos + 4], "little")

    try:
        pos = o
        count = u32(pos)
        fixed[pos:pos + 4] = True
        pos += 4
        out = []
        for _ in range(count):
            if not cdr:  # ROS 1 header: seq (varies: not a number we keep, not fixed)
                pos += 4
            pos = align(pos, 4)
            stamp = pos
            pos += 8
            names = []
            for _s in range(2):
                pos = align(pos, 4)
                n = u32(pos)
                fixed[pos:pos + 4 + n] = True
                raw = data[pos + 4:pos + 4 + n]
                names.append((raw[:-1] if cdr else raw).decode("utf-8"))
                pos += 4 + n
            pos = align(pos, 8)
            out.append((_norm(names[0]), _norm(names[1]), stamp, pos))
            pos += 56
        if pos != len(data):
            return None
    except (ValueError, UnicodeDecodeError):
        return None
    return out, fixed


def _bulk_tf(piece: Any, cdr: bool, rows: TransformRows, static: bool, topic: str,
             time_source: TimeSource) -> IntArray:
    """Decode the TFMessages of ``piece`` that share a layout (same size, same frame names:
    one publisher's messages) with numpy; returns the indexes left for the per-message
    decoder."""
    sizes = np.asarray(piece.size, dtype=np.int64)
    rest: list[IntArray] = []
    for size in np.unique(sizes).tolist():
        sel = np.flatnonzero(sizes == size)
        lay = _tf_layout(piece.payload(int(sel[0])), cdr)
        if lay is None or size == 0:
            rest.append(sel)
            continue
        slots, fixed = lay
        mat = piece.buf[np.asarray(piece.start)[sel, None] + np.arange(size)]
        same = (mat[:, fixed] == mat[0, fixed]).all(axis=1)
        if not bool(same.all()):
            rest.append(sel[~same])
            sel, mat = sel[same], mat[same]
        t_log = np.asarray(piece.log_time, dtype=np.int64)[sel]
        rows.messages += int(sel.shape[0])
        for parent, child, st, vo in slots:
            sec = mat[:, st:st + 4].copy().view("<i4" if cdr else "<u4")[:, 0]
            nsec = mat[:, st + 4:st + 8].copy().view("<u4")[:, 0]
            t = sec.astype(np.int64) * 1_000_000_000 + nsec.astype(np.int64)
            t = t_log if time_source == "log" else np.where(t > 0, t, t_log)
            vals = mat[:, vo:vo + 56].copy().view("<f8")
            code = rows.code(parent, child, static, topic)
            rows.t_ns.frombytes(np.ascontiguousarray(t, dtype=np.int64).tobytes())
            rows.edge.frombytes(np.full(t.shape[0], code, dtype=np.dtype(
                f"i{rows.edge.itemsize}")).tobytes())
            rows.values.frombytes(np.ascontiguousarray(vals, dtype=np.float64).tobytes())
    return np.sort(np.concatenate(rest)) if rest else np.zeros(0, dtype=np.int64)


def build_tree(rows: TransformRows) -> TfTree:
    """Group decoded transforms into edges (sorted, de-duplicated, finite)."""
    tree = TfTree()
    if not rows.t_ns:
        return tree
    if rows.decode_errors:
        tree.notes.append(f"tf: {rows.decode_errors} of {rows.messages} messages could not be "
                          "decoded and were skipped")
    t_all = np.frombuffer(rows.t_ns, dtype=np.int64)
    code_all = np.frombuffer(rows.edge, dtype=np.dtype(f"i{rows.edge.itemsize}"))
    v_all = np.frombuffer(rows.values, dtype=np.float64).reshape(-1, 7)
    counts = np.bincount(code_all, minlength=len(rows.edges))
    by_child: dict[str, list[tuple[tuple[str, str, bool, str], int]]] = {}
    for key, c in rows.edges.items():
        by_child.setdefault(key[1], []).append((key, c))
    order = np.argsort(code_all, kind="stable")  # rows of each edge, in arrival order
    starts = np.concatenate(([0], np.cumsum(counts)))
    for child in sorted(by_child):
        if not child:
            continue
        group = by_child[child]
        per_parent: Counter[str] = Counter()
        for (parent, _c, _s, _t), code in group:
            per_parent[parent] += int(counts[code])
        parent = per_parent.most_common(1)[0][0]
        if len(per_parent) > 1:
            tree.notes.append(f"tf: {child!r} is published with several parents "
                              f"({dict(per_parent)}); used {parent!r}")
        if parent == child:
            continue
        mine = [(k, c) for k, c in group if k[0] == parent]
        is_static = any(k[2] for k, _c in mine)
        mine = [(k, c) for k, c in mine if k[2] == is_static]
        sel = np.concatenate([order[starts[c]:starts[c + 1]] for _k, c in mine])
        t, v = t_all[sel], v_all[sel]
        qn = np.einsum("ij,ij->i", v[:, 3:], v[:, 3:])
        ok = np.isfinite(v.sum(axis=1)) & (qn > 1e-18)  # a NaN/inf anywhere: a NaN sum
        if not bool(ok.all()):
            t, v = t[ok], v[ok]
        if t.shape[0] == 0:
            tree.notes.append(f"tf: no finite transform for {parent!r} -> {child!r}")
            continue
        if t.shape[0] > 1 and not bool((np.diff(t) > 0).all()):
            o = np.argsort(t, kind="stable")
            t, v = t[o], v[o]
            keep = np.concatenate(([True], np.diff(t) != 0))
            t, v = t[keep], v[keep]
        if is_static:  # the latest static transform wins
            t, v = t[-1:], v[-1:]
        tree.edges[child] = Edge(parent, child, np.ascontiguousarray(t), v[:, :3],
                                 v[:, 3:], is_static, mine[0][0][3])
    # a cycle (a -> b -> a) would make ancestors() stop early; drop the closing edge
    for child in list(tree.edges):
        up = tree.ancestors(child)
        last = tree.parent(up[-1])
        if last is not None and last in up:
            tree.notes.append(f"tf: the frames {up} form a cycle; ignored {up[-1]!r} -> "
                              f"{last!r}")
            tree.edges.pop(up[-1], None)
    return tree


def chain_names(tree: TfTree, child: str, base: str) -> list[str]:
    """The frames from ``base`` to ``child`` through their common ancestor."""
    down_b, down_c = tree.path(child, base)
    common = (down_c[0].parent if down_c else down_b[0].parent if down_b else _norm(child))
    return [*(e.child for e in reversed(down_b)), common, *(e.child for e in down_c)]


def pose_series(tree: TfTree, child: str, base: str, topics: list[str], messages: int
                ) -> Series:
    """The pose of ``child`` in ``base`` as a pose :class:`Series` (frame_id = base); the
    tree's notes (conflicts, damage) become the series' warnings."""
    t, p, q = tree.lookup(child, base)
    values = np.column_stack([p, q])
    stats = ReadStats(messages=messages, samples=int(t.shape[0]), time_source="header",
                      decoder="per-message", warnings=tuple(tree.notes))
    return Series(t=t.astype(np.float64) / 1e9, values=np.ascontiguousarray(values),
                  columns=POSE_COLUMNS, topic="+".join(topics), msgtype="tf2_msgs/msg/TFMessage",
                  frame_id=_norm(base), kind="pose", stats=stats, t_ns=t)


__all__ = ["Edge", "TfTree", "TransformRows", "build_tree", "chain_names", "pose_series",
           "read_tf", "tf_topics"]
