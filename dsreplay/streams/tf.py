"""The tf tree of a log: every transform of ``/tf`` and ``/tf_static`` (:func:`read_tf`), and
the pose of one frame in another composed through the tree (:meth:`TfTree.lookup`).

A log's tf topics (``tf2_msgs/TFMessage`` in ROS 2, ``tf/tfMessage`` in ROS 1, several
transforms per message) hold one edge parent -> child per child frame. Static edges (from
``/tf_static``, or a moving topic's edge with a single sample) hold for all time; moving edges
are interpolated onto one clock (translation linearly, rotation by slerp with
``scipy.spatial.transform.Slerp``) and composed with ``scipy.spatial.transform.Rotation``:

    T_base_child = T_ancestor_base^-1 * T_ancestor_e1 * T_e1_e2 * ... * T_en_child

Everything after decoding is vectorised over samples (one numpy/scipy call per edge).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from dsreplay.errors import DataError
from dsreplay.readers import POSE_COLUMNS, ReadStats, Series
from dsreplay.readers.model import TF_TYPES

if TYPE_CHECKING:
    from dsreplay.readers import Log, TimeSource

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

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
        translation: (n, 3) [m]; rotation: (n,) scipy ``Rotation`` (parent <- child).
        static: held for all time (``/tf_static``).
        topic: where it came from.
    """

    parent: str
    child: str
    t_ns: IntArray
    translation: FloatArray
    rotation: Rotation
    static: bool
    topic: str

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

    def at(self, t_ns: IntArray) -> tuple[FloatArray, Rotation]:
        """Translation (N, 3) and rotation (N) at ``t_ns``: held edges broadcast their
        latest value; moving ones interpolate (linear / slerp), clamped to their span."""
        m = t_ns.shape[0]
        if self.held:
            return (np.broadcast_to(self.translation[-1], (m, 3)).copy(),
                    Rotation.from_quat(np.broadcast_to(self.rotation[-1].as_quat(), (m, 4))))
        idx = np.searchsorted(self.t_ns, t_ns)
        inside = idx < self.n
        if bool(inside.all()) and np.array_equal(self.t_ns[idx], t_ns):
            return self.translation[idx], self.rotation[idx]  # same clock: no interpolation
        tc = np.clip(t_ns, self.t_ns[0], self.t_ns[-1])
        origin = int(self.t_ns[0])
        x = (tc - origin).astype(np.float64) / 1e9
        xp = (self.t_ns - origin).astype(np.float64) / 1e9
        trans = np.column_stack([np.interp(x, xp, self.translation[:, j]) for j in range(3)])
        return trans, Slerp(xp, self.rotation)(x)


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
               ) -> tuple[IntArray, FloatArray, Rotation]:
        """Pose of ``child`` in ``base`` at ``t_ns`` (default :meth:`clock`): times,
        translation (N, 3) and rotation (N) (base <- child)."""
        down_b, down_c = self.path(child, base)
        t = self.clock(child, base) if t_ns is None else np.asarray(t_ns, dtype=np.int64)
        p_c, r_c = _chain(down_c, t)  # T_common_child
        p_b, r_b = _chain(down_b, t)  # T_common_base
        if not down_b:
            return t, p_c, r_c
        r_bi = r_b.inv()  # T_base_common = T_common_base^-1
        return t, r_bi.apply(p_c - p_b), r_bi * r_c

    def rotation(self, frame: str, base: str, t_ns: IntArray) -> Rotation:
        """Rotation base <- ``frame`` at ``t_ns`` (for re-expressing vectors)."""
        return self.lookup(frame, base, t_ns)[2]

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


def _chain(edges: list[Edge], t: IntArray) -> tuple[FloatArray, Rotation]:
    """Compose edges top-down: T = T_0 * T_1 * ... (identity for none)."""
    m = t.shape[0]
    p = np.zeros((m, 3))
    r = Rotation.identity(m)
    for e in edges:
        pe, re = e.at(t)
        p = p + r.apply(pe)  # p_{a,c} = p_{a,b} + R_{a,b} p_{b,c}
        r = r * re           # R_{a,c} = R_{a,b} R_{b,c}
    return p, r


@dataclass
class TransformRows:
    """Decoded transforms, one row each (before they become edges)."""

    t_ns: list[int] = field(default_factory=list)
    parent: list[str] = field(default_factory=list)
    child: list[str] = field(default_factory=list)
    values: list[tuple[float, ...]] = field(default_factory=list)
    static: list[bool] = field(default_factory=list)
    topic: list[str] = field(default_factory=list)
    messages: int = 0
    decode_errors: int = 0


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
        for i in range(piece.n):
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
                rows.t_ns.append(t)
                rows.parent.append(_norm(str(x.header.frame_id)))
                rows.child.append(_norm(str(x.child_frame_id)))
                rows.values.append((a.x, a.y, a.z, q.x, q.y, q.z, q.w))
                rows.static.append(static)
                rows.topic.append(name)


def build_tree(rows: TransformRows) -> TfTree:
    """Group decoded transforms into edges (sorted, de-duplicated, finite)."""
    tree = TfTree()
    if not rows.t_ns:
        return tree
    if rows.decode_errors:
        tree.notes.append(f"tf: {rows.decode_errors} of {rows.messages} messages could not be "
                          "decoded and were skipped")
    t_all = np.asarray(rows.t_ns, dtype=np.int64)
    v_all = np.asarray(rows.values, dtype=np.float64).reshape(-1, 7)
    static_all = np.asarray(rows.static, dtype=bool)
    child_all = np.asarray(rows.child, dtype=object)
    parent_all = np.asarray(rows.parent, dtype=object)
    for child in sorted(set(rows.child)):
        if not child:
            continue
        sel = np.flatnonzero(child_all == child)
        parents = Counter(parent_all[sel].tolist())
        parent = parents.most_common(1)[0][0]
        if len(parents) > 1:
            tree.notes.append(f"tf: {child!r} is published with several parents "
                              f"({dict(parents)}); used {parent!r}")
            sel = sel[parent_all[sel] == parent]
        if parent == child:
            continue
        is_static = bool(static_all[sel].any())
        if is_static:
            sel = sel[static_all[sel]]
        t, v = t_all[sel], v_all[sel]
        qn = np.linalg.norm(v[:, 3:], axis=1)
        ok = np.isfinite(v).all(axis=1) & (qn > 1e-9)
        t, v = t[ok], v[ok]
        if t.shape[0] == 0:
            tree.notes.append(f"tf: no finite transform for {parent!r} -> {child!r}")
            continue
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        keep = np.concatenate(([True], np.diff(t) != 0))
        if is_static:  # the latest static transform wins
            t, v = t[-1:], v[-1:]
        else:
            t, v = t[keep], v[keep]
        topic = str(np.asarray(rows.topic, dtype=object)[sel[0]])
        tree.edges[child] = Edge(parent, child, t, np.ascontiguousarray(v[:, :3]),
                                 Rotation.from_quat(v[:, 3:]), is_static, topic)
    # a cycle (a -> b -> a) would make ancestors() stop early; drop the later edge
    for child in list(tree.edges):
        up = tree.ancestors(child)
        last = tree.parent(up[-1])
        if last is not None and last in up:
            tree.notes.append(f"tf: the frames {up} form a cycle; ignored {up[-1]!r} -> "
                              f"{last!r}")
            tree.edges.pop(up[-1], None)
    return tree


def pose_series(tree: TfTree, child: str, base: str, topics: list[str], messages: int
                ) -> Series:
    """The pose of ``child`` in ``base`` as a pose :class:`Series` (frame_id = base)."""
    t, p, r = tree.lookup(child, base)
    values = np.column_stack([p, r.as_quat()])
    down_b, down_c = tree.path(child, base)
    common = down_c[0].parent if down_c else _norm(child)
    names = [e.child for e in reversed(down_b)] + [common] + [e.child for e in down_c]
    if not down_b:
        names = [common] + [e.child for e in down_c]
    notes = (*tree.notes, f"pose of {_norm(child)!r} in {_norm(base)!r} composed from tf: "
             f"{' -> '.join(names)}")
    stats = ReadStats(messages=messages, samples=int(t.shape[0]), time_source="header",
                      decoder="per-message", warnings=notes)
    return Series(t=t.astype(np.float64) / 1e9, values=np.ascontiguousarray(values),
                  columns=POSE_COLUMNS, topic="+".join(topics), msgtype="tf2_msgs/msg/TFMessage",
                  frame_id=_norm(base), kind="pose", stats=stats, t_ns=t)


__all__ = ["Edge", "TfTree", "TransformRows", "build_tree", "pose_series", "read_tf",
           "tf_topics"]
