"""ROS 2 sqlite3 bags read in bulk: the stdlib :mod:`sqlite3` for the schema, the pages for
the messages.

rosbags opens an sqlite3 bag with a ``count`` / ``min`` / ``max`` aggregate over the whole
messages table (a full scan, seconds for an hour) and reads it one row, one Python object,
at a time in ``ORDER BY timestamp``. This module instead

- takes each topic's count from ``metadata.yaml`` when the database agrees with it (its
  ``count(*)``, answered from the timestamp index, equals the count metadata.yaml declares,
  for a bag of one file), else from one ``GROUP BY topic_id`` scan; the first and last
  time of a topic from the timestamp index (a bounded walk, a scan when it runs long);
- reads the messages table from its pages (:mod:`.sqlitepages`: numpy over batches of leaf
  pages, parsed in a worker thread), in rowid (insertion) order, each wanted topic's
  payloads copied end to end for the fixed-layout decoders;
- where the pages are not laid out as expected, or from the first damaged batch on, reads
  slices of rowids with one SQL query each, whose aggregates concatenate payloads, lengths
  and timestamps in C (``group_concat``; two worker threads, one connection each), and row
  by row up to a damaged record;
- checks that the timestamps come in order, as ``ORDER BY timestamp`` would give them (ties
  in rowid order, like the timestamp index); a topic whose rows do not is read again and
  sorted with numpy (:meth:`Sqlite3Source.sorted_pieces`).

Where the bag is not what this expects (no messages/topics table, an unknown definition
encoding, files missing, compression), :class:`Sqlite3UnusableError` sends the caller to
rosbags (``rosbagsrc.Ros2Source``), also the reference it is tested against. A database that
fails mid-read keeps the messages before the damaged record, as the rosbags path does.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import sqlite3
import threading
from collections import deque
from collections.abc import Collection, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
from numpy.typing import NDArray

from dsreplay.readers.layouts import strided
from dsreplay.readers.model import normalise_msgtype
from dsreplay.readers.raw import Decoders, RawChannel, RawPiece, SourceState, decoded_in_thread
from dsreplay.readers.sqlitepages import Batch, Pages, PagesUnusableError, table_matches

ROWS_PER_QUERY = 1 << 17
"""Rowids per slice query (a topic holding half the rows: 65k messages, ~6 MB a slice)."""

FEW = 20_000
"""Messages up to which the wanted channels of a file are read with one query ordered by
the timestamp index over their time range instead of a pass over every page."""

FEW_RANGE = 200_000
"""Rows of the bag that time range may span at most (an index walk with a table lookup a
row: beyond this, one pass over the pages is cheaper)."""

WALK_BUDGET = 300
"""Progress-handler calls (:data:`WALK_STEP` VM steps each) an index walk for a topic's first
or last time may take before a scan of the table answers instead."""

WALK_STEP = 1000

_DEFS = {"ros2msg": "ros2msg", "ros2idl": "ros2idl"}


class Sqlite3UnusableError(Exception):
    """The database is not one this reader handles: use rosbags instead."""


def connect(path: Path) -> sqlite3.Connection:
    """A read-only connection to ``path`` (immutable: no locks, no journal, like rosbags)."""
    uri = f"file:{quote(str(path.resolve()))}?mode=ro&immutable=1"
    return sqlite3.connect(uri, uri=True, check_same_thread=False)


class _Store:
    """One database file: its topics (local id -> channel key) and its connection."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.db = connect(path)
        self.ids: dict[int, int] = {}
        self.root = 0  # the messages table's root page, if its pages can be read directly
        self.fd = -1

    def query(self, sql: str, args: Sequence[Any] = ()) -> list[Any]:
        return self.db.execute(sql, args).fetchall()


class Sqlite3Source(SourceState):
    """The sqlite3 files of a ROS 2 bag folder (or one lone ``.db3``) as a raw source.

    Args:
        path: the bag folder or ``.db3`` file (for messages).
        files: the database files, in order.
        info: ``rosbag2_bagfile_information`` of metadata.yaml (``None`` for a lone file).
        fmt: the format name.

    Raises:
        Sqlite3UnusableError: the caller should read the bag through rosbags.
    """

    decodes = True
    """:meth:`pieces` runs the caller's decoders in its page-reading thread."""

    def __init__(self, path: Path, files: Sequence[Path], info: dict[str, Any] | None,
                 fmt: str = "ros2-sqlite3") -> None:
        super().__init__(path)
        self.format = fmt
        self.stores: list[_Store] = []
        self.unordered: set[int] = set()
        mode = str((info or {}).get("compression_mode", "") or "").lower()
        if mode not in ("", "none") or not files:
            raise Sqlite3UnusableError(f"compression mode {mode!r}")
        if info is not None and (int(info.get("version", 0)) > 9 or any(
                str(t["topic_metadata"].get("serialization_format", "cdr")) != "cdr"
                for t in info.get("topics_with_message_count", []) or [])):
            raise Sqlite3UnusableError("a version or serialization rosbags refuses with a reason")
        # like rosbags: "none" (or no metadata) may hide zstd frames, "" does not
        self._sniff_zstd = info is None or mode == "none"
        try:
            for f in files:
                if not f.is_file():
                    raise Sqlite3UnusableError(f"{f} is missing")
                self.stores.append(_Store(f))
            self._open(info)
        except Sqlite3UnusableError:
            self.close()
            raise
        except (sqlite3.Error, ValueError, KeyError, TypeError, OverflowError) as err:
            self.close()
            raise Sqlite3UnusableError(f"{type(err).__name__}: {err}") from None
        custom = (info or {}).get("custom_data") or {}
        if custom and isinstance(custom, dict):
            self.metadata["rosbag2.custom_data"] = {str(k): str(v) for k, v in custom.items()}

    # -- opening -------------------------------------------------------------------------
    def _open(self, info: dict[str, Any] | None) -> None:
        keys: dict[tuple[str, str], RawChannel] = {}
        for st in self.stores:
            tables = {r[0] for r in st.query("SELECT name FROM sqlite_master WHERE type='table'")}
            if not {"messages", "topics"} <= tables:
                raise Sqlite3UnusableError("no messages or topics table")
            for root, sql in st.query("SELECT rootpage, sql FROM sqlite_master WHERE "
                                      "type='table' AND name='messages'"):
                if table_matches(str(sql)) and int(root or 0) > 1:
                    st.root = int(root)
                    st.fd = os.open(st.path, os.O_RDONLY)
            defs: dict[str, tuple[str, str]] = {}
            if "message_definitions" in tables and self._schema_version(st, tables) >= 4:
                for name, enc, text in st.query(
                        "SELECT topic_type, encoding, encoded_message_definition FROM "
                        "message_definitions ORDER BY id"):
                    if enc not in _DEFS:
                        raise Sqlite3UnusableError(f"definition encoding {enc!r}")
                    defs.setdefault(str(name), (_DEFS[enc], str(text)))
            for tid, name, msgtype, ser in st.query(
                    "SELECT id, name, type, serialization_format FROM topics ORDER BY id"):
                k = (str(name), normalise_msgtype(str(msgtype)))
                rc = keys.get(k)
                enc, text = defs.get(str(msgtype), ("", ""))
                if rc is None:
                    rc = RawChannel(key=len(keys) + 1, topic=k[0], msgtype=k[1],
                                    encoding=str(ser), schema_encoding=enc, schema=text)
                    keys[k] = rc
                    self.channels.append(rc)
                elif not rc.schema:
                    rc.schema_encoding, rc.schema = enc, text
                st.ids[int(tid)] = rc.key
        self._stats(info)

    @staticmethod
    def _schema_version(st: _Store, tables: set[str]) -> int:
        if "schema" in tables:
            rows = st.query("SELECT schema_version FROM schema")
            return int(rows[0][0]) if rows else -1
        return 2

    def _declared(self, info: dict[str, Any] | None) -> dict[tuple[str, str], int] | None:
        """Per (topic, type) counts of metadata.yaml, when a one-file database agrees."""
        if info is None or len(self.stores) != 1:
            return None
        total = int(info.get("message_count", -1))
        counts: dict[tuple[str, str], int] = {}
        for t in info.get("topics_with_message_count", []) or []:
            md = t["topic_metadata"]
            k = (str(md["name"]), normalise_msgtype(str(md["type"])))
            if k in counts:
                return None
            counts[k] = int(t["message_count"])
        ((n,),) = self.stores[0].query("SELECT count(*) FROM messages")
        if n != total or sum(counts.values()) != total:
            return None
        if len(self.stores[0].ids) != len(set(self.stores[0].ids.values())):
            return None  # two topic ids of one (topic, type): metadata cannot split them
        return counts

    def _stats(self, info: dict[str, Any] | None) -> None:
        """Counts and log-time ranges of the channels (see the module docstring)."""
        acc: dict[int, list[int]] = {}
        declared = self._declared(info)
        by_key = {c.key: c for c in self.channels}
        for st in self.stores:
            per_id: dict[int, list[int]] = {}
            if declared is not None:
                for tid, key in st.ids.items():
                    ch = by_key[key]
                    per_id[tid] = [declared.get((ch.topic, ch.msgtype), 0), 0, 0]
            else:
                for tid, n, t0, t1 in st.query(
                        "SELECT topic_id, count(*), min(timestamp), max(timestamp) "
                        "FROM messages GROUP BY topic_id"):
                    per_id[int(tid)] = [int(n), int(t0), int(t1)]
            if declared is not None:
                self._ranges(st, per_id)
            for tid, (count, first, last) in per_id.items():
                ck = st.ids.get(tid)
                if ck is None or count == 0:
                    continue
                a = acc.setdefault(ck, [0, first, last])
                a[0] += count
                a[1], a[2] = min(a[1], first), max(a[2], last)
        for ch in self.channels:
            if ch.key in acc:
                ch.count, ch.t_start_ns, ch.t_end_ns = acc[ch.key]

    @staticmethod
    def _ranges(st: _Store, per_id: dict[int, list[int]]) -> None:
        """First and last timestamp of each topic with messages: walk the timestamp index
        from either end until the topic appears; a topic the walk does not find within
        :data:`WALK_BUDGET` gets them from one scan (shared by all such topics)."""
        calls = [0]

        def budget() -> int:
            calls[0] += 1
            return int(calls[0] > WALK_BUDGET)

        slow: list[int] = []
        q = "SELECT timestamp FROM messages WHERE topic_id = ? ORDER BY timestamp "
        st.db.set_progress_handler(budget, WALK_STEP)
        try:
            for tid, row in per_id.items():
                if row[0] == 0:
                    continue
                try:
                    calls[0] = 0
                    first = st.query(q + "LIMIT 1", (tid,))
                    calls[0] = 0
                    last = first if row[0] == 1 else st.query(q + "DESC LIMIT 1", (tid,))
                except sqlite3.OperationalError:  # interrupted: a sparse topic
                    slow.append(tid)
                    continue
                if not first or not last:
                    raise Sqlite3UnusableError("metadata.yaml counts messages the database lacks")
                row[1], row[2] = int(first[0][0]), int(last[0][0])
        finally:
            st.db.set_progress_handler(None, 0)
        if slow:
            marks = ",".join("?" * len(slow))
            for tid, n, t0, t1 in st.query(
                    "SELECT topic_id, count(*), min(timestamp), max(timestamp) FROM messages "
                    f"WHERE topic_id IN ({marks}) GROUP BY topic_id", slow):
                if int(n) != per_id[int(tid)][0]:
                    raise Sqlite3UnusableError("metadata.yaml and the database disagree")
                per_id[int(tid)][1:] = [int(t0), int(t1)]

    # -- reading -------------------------------------------------------------------------
    def pieces(self, keys: Collection[int], decoders: Decoders | None = None
               ) -> Iterator[tuple[int, RawPiece]]:
        """Raw messages of ``keys``, storage by storage, slice by slice, in rowid order
        (``decoders`` by key: run in the thread that parses the pages, on their pieces).

        A key whose messages turn out not to be in time order is added to
        :attr:`unordered`; :meth:`sorted_pieces` then reads it again, sorted."""
        want = set(keys)
        dec = dict(decoders or {})
        last: dict[int, int] = {}
        self.unordered = set()

        def check(key: int, piece: RawPiece) -> tuple[int, RawPiece]:
            t = piece.log_time
            if (key in last and int(t[0]) < last[key]) or bool((np.diff(t) < 0).any()):
                self.unordered.add(key)
            last[key] = int(t[-1])
            return key, piece

        for st in self.stores:
            ids = {tid: key for tid, key in st.ids.items() if key in want}
            if not ids:
                continue
            if self._wanted(ids) <= FEW and self._in_range(ids) <= FEW_RANGE:
                yield from self._few(st, ids)
                continue
            after: int | None = None
            if st.root:
                try:
                    pages = Pages(st.fd, st.root)

                    def split(b: Batch, p: Pages = pages, i: dict[int, int] = ids
                              ) -> list[tuple[int, RawPiece]]:
                        return [(k, decoded_in_thread(dec.get(k), x))  # in the worker thread
                                for k, x in self._batch_pieces(p, b, i)]

                    for _batch, out in pages.prepared(split):
                        for key, piece in out:
                            yield check(key, piece)
                        after = pages.last_rowid
                    continue
                except (PagesUnusableError, IndexError, ValueError, OSError):
                    pass  # the rest through SQL, which names the damage if there is any
            for got in self._slices(st, ids, after):
                for key, piece in _split(got, ids):
                    yield check(key, piece)
                if got.why:
                    self.damage.add(f"{self.path.name}: reading stopped at a damaged record "
                                    f"({got.why}); kept the messages before it")

    def _wanted(self, ids: dict[int, int]) -> int:
        """Messages the channels of topic ids ``ids`` hold (all files)."""
        keys = set(ids.values())
        return sum(c.count for c in self.channels if c.key in keys)

    def _in_range(self, ids: dict[int, int]) -> float:
        """Rows of the whole bag expected between the first and last time of the channels
        of ``ids`` (what an index range over their times walks), from the counts."""
        keys = set(ids.values())
        timed = [c for c in self.channels if c.count and c.t_start_ns is not None
                 and c.t_end_ns is not None]
        mine = [c for c in timed if c.key in keys]
        total = sum(c.count for c in self.channels)
        if not mine or len(mine) < len([c for c in self.channels if c.key in keys]):
            return float(total)
        a0, a1 = min(int(c.t_start_ns or 0) for c in timed), max(int(c.t_end_ns or 0)
                                                                 for c in timed)
        w0, w1 = min(int(c.t_start_ns or 0) for c in mine), max(int(c.t_end_ns or 0)
                                                                for c in mine)
        return total * (w1 - w0 + 1) / (a1 - a0 + 1)

    def _few(self, st: _Store, ids: dict[int, int]) -> Iterator[tuple[int, RawPiece]]:
        """A few messages (a metadata topic, a sparse stream): one query ordered by the
        timestamp index over the channels' time range, not a pass over every page."""
        chans = [c for c in self.channels if c.key in set(ids.values())]
        tids = sorted(ids)
        sql = ("SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN "
               f"({','.join('?' * len(tids))})")
        args: list[int] = list(tids)
        if all(c.count and c.t_start_ns is not None and c.t_end_ns is not None for c in chans):
            sql += " AND timestamp BETWEEN ? AND ?"
            args += [min(int(c.t_start_ns or 0) for c in chans),
                     max(int(c.t_end_ns or 0) for c in chans)]
        rows: dict[int, tuple[list[int], list[bytes]]] = {}
        try:
            for tid, t, data in st.db.execute(sql + " ORDER BY timestamp", args):
                ts, ps = rows.setdefault(ids[int(tid)], ([], []))
                ts.append(int(t))
                ps.append(bytes(data))
        except (sqlite3.Error, TypeError, ValueError) as err:
            self.damage.add(f"{self.path.name}: reading stopped at a damaged record "
                            f"({type(err).__name__}: {str(err)[:120]}); kept the messages "
                            "before it")
        for key in sorted(rows):
            piece = RawPiece.from_payloads(*rows[key])
            yield key, _unzstd(piece) if self._sniff_zstd else piece

    def sorted_pieces(self, keys: Collection[int]) -> Iterator[tuple[int, RawPiece]]:
        """Raw messages of ``keys`` in timestamp order (rowid order among equal times, as
        ``ORDER BY timestamp`` over the timestamp index gives them), one piece per key and
        storage: held in memory to be sorted, so only for the keys in :attr:`unordered`."""
        want = set(keys)
        for st in self.stores:
            ids = {tid: key for tid, key in st.ids.items() if key in want}
            parts: dict[int, list[RawPiece]] = {}
            for got in self._slices(st, ids):
                for key, piece in _split(got, ids):
                    parts.setdefault(key, []).append(piece)
            for key in sorted(parts):
                yield key, _sort(parts.pop(key))

    def _batch_pieces(self, pages: Pages, batch: Batch, ids: dict[int, int]
                      ) -> Iterator[tuple[int, RawPiece]]:
        """A batch of leaf cells as one piece per wanted channel key."""
        keys: dict[int, list[int]] = {}
        for tid, key in ids.items():
            keys.setdefault(key, []).append(tid)
        for key in sorted(keys):
            tids = keys[key]
            sel = batch.topic == tids[0] if len(tids) == 1 else np.isin(batch.topic, tids)
            idx = np.flatnonzero(sel)
            if not idx.shape[0]:
                continue
            if bool(batch.overflow[idx].any()):
                piece = RawPiece.from_payloads(batch.t[idx].tolist(),
                                               [pages.payload(batch, i) for i in idx.tolist()])
            else:
                piece = _compact(batch.buf, batch.t[idx], batch.start[idx], batch.size[idx])
            yield key, _unzstd(piece) if self._sniff_zstd else piece

    def _slices(self, st: _Store, ids: dict[int, int], after: int | None = None
                ) -> Iterator[_Got]:
        """The messages of topic ids ``ids`` of one file (rowids past ``after``), a rowid
        slice at a time, queried in two worker threads (one connection each) and delivered
        in order; the last one says why when the database fails part way."""
        if not ids:
            return
        try:
            ((lo, hi),) = st.query("SELECT min(rowid), max(rowid) FROM messages")
        except sqlite3.Error as err:
            yield _Got(None, None, f"{type(err).__name__}: {str(err)[:120]}")
            return
        if lo is None:
            return
        if after is not None:
            lo = max(int(lo), after + 1)
        slices = [(a, min(a + ROWS_PER_QUERY - 1, int(hi)))
                  for a in range(int(lo), int(hi) + 1, ROWS_PER_QUERY)]
        tids = sorted(ids)
        sniff = self._sniff_zstd
        local = threading.local()
        opened: list[sqlite3.Connection] = []

        def run(a: int, b: int) -> _Got:
            db = getattr(local, "db", None)
            if db is None:
                db = local.db = connect(st.path)
                opened.append(db)
            try:
                return _slice(db, a, b, tids, sniff)
            except (sqlite3.Error, ValueError) as err:  # damage: row by row up to it
                return _rows(db, a, b, tids, sniff, f"{type(err).__name__}: {str(err)[:120]}")
            except Exception as err:  # zstd errors on damaged frames, MemoryError, ...
                return _Got(None, None, f"{type(err).__name__}: {str(err)[:120]}")

        workers = min(2, len(slices))
        try:
            with ThreadPoolExecutor(max_workers=workers) as pool:
                todo = iter(slices)
                ahead: deque[Future[_Got]] = deque(
                    pool.submit(run, a, b) for a, b in itertools.islice(todo, workers + 1))
                try:
                    while ahead:
                        got = ahead.popleft().result()
                        nxt = next(todo, None)
                        if nxt is not None and not got.why:
                            ahead.append(pool.submit(run, *nxt))
                        yield got
                        if got.why:
                            return
                finally:
                    for f in ahead:
                        f.cancel()
        finally:
            for db in opened:
                db.close()

    def close(self) -> None:
        """Close the databases."""
        for st in self.stores:
            with contextlib.suppress(sqlite3.Error):
                st.db.close()
            if st.fd >= 0:
                os.close(st.fd)
                st.fd = -1
        self.stores = []


@dataclass
class _Got:
    """One rowid slice: its messages (``None``: none), their topic ids (``None``: all of
    the one id asked for), and why reading stopped in it (``""``: it did not)."""

    piece: RawPiece | None
    tids: NDArray[np.int64] | None
    why: str = ""


def _slice(db: sqlite3.Connection, a: int, b: int, ids: list[int], sniff: bool) -> _Got:
    """The messages of topic ids ``ids`` with rowids in [a, b]: one query, whose aggregates
    concatenate payloads, lengths, timestamps (and topic ids) in rowid order."""
    many = len(ids) > 1
    sql = ("SELECT count(*), CAST(group_concat(data, x'') AS BLOB), group_concat(length(data)),"
           " group_concat(timestamp)" + (", group_concat(topic_id)" if many else "")
           + " FROM (SELECT data, timestamp, topic_id FROM messages WHERE rowid BETWEEN ? AND ?"
           f" AND topic_id IN ({','.join('?' * len(ids))}) ORDER BY rowid)")
    row = db.execute(sql, [a, b, *ids]).fetchone()
    n = int(row[0])
    if not n:
        return _Got(None, None)
    blob, sizes, times = row[1], row[2], row[3]
    if not isinstance(blob, bytes) or not isinstance(sizes, str) or not isinstance(times, str):
        raise ValueError("payloads are not blobs")
    size = np.fromstring(sizes, dtype=np.int64, sep=",")
    t = np.fromstring(times, dtype=np.int64, sep=",")
    tids = np.fromstring(row[4], dtype=np.int64, sep=",") if many else None
    if (size.shape[0] != n or t.shape[0] != n or int(size.sum()) != len(blob)
            or (tids is not None and tids.shape[0] != n)):
        raise ValueError("payload lengths do not add up (text payloads?)")
    start = np.zeros(n, dtype=np.int64)
    np.cumsum(size[:-1], out=start[1:])
    piece = RawPiece(t, np.frombuffer(blob, dtype=np.uint8), start, size)
    return _Got(_unzstd(piece) if sniff else piece, tids)


def _rows(db: sqlite3.Connection, a: int, b: int, ids: list[int], sniff: bool, why: str
          ) -> _Got:
    """The slice [a, b] row by row up to the damaged record (``why`` it stopped)."""
    times: list[int] = []
    payloads: list[bytes] = []
    tids: list[int] = []
    try:
        for tid, t, data in db.execute(
                "SELECT topic_id, timestamp, data FROM messages WHERE rowid BETWEEN ? AND ? "
                f"AND topic_id IN ({','.join('?' * len(ids))}) ORDER BY rowid", [a, b, *ids]):
            times.append(int(t))
            payloads.append(bytes(data))
            tids.append(int(tid))
    except (sqlite3.Error, TypeError, ValueError) as err:
        why = f"{type(err).__name__}: {str(err)[:120]}"
    if not times:
        return _Got(None, None, why)
    piece = RawPiece.from_payloads(times, payloads)
    return _Got(_unzstd(piece) if sniff else piece, np.asarray(tids, dtype=np.int64), why)


def _compact(buf: NDArray[np.uint8], t: NDArray[np.int64], start: NDArray[np.int64],
             size: NDArray[np.int64]) -> RawPiece:
    """The payloads at ``start`` of ``buf`` copied into a buffer of their own, end to end
    (one memcpy a payload when they share a length: evenly spaced for the decoders)."""
    n = int(start.shape[0])
    s0 = int(size[0])
    if bool((size == s0).all()):
        out = np.ascontiguousarray(strided(buf, np.dtype((np.void, s0)))[start]) if s0 else (
            np.zeros(0, np.uint8))
        return RawPiece(t, out.view(np.uint8).reshape(-1), np.arange(n, dtype=np.int64) * s0,
                        size)
    at = np.zeros(n, dtype=np.int64)
    np.cumsum(size[:-1], out=at[1:])
    total = int(size.sum())
    src = np.repeat(start - at, size) + np.arange(total, dtype=np.int64)
    return RawPiece(t, buf[src], at, size)


def _split(got: _Got, ids: dict[int, int]) -> Iterator[tuple[int, RawPiece]]:
    """A slice's piece as one piece per channel key (views of its buffer)."""
    p = got.piece
    if p is None:
        return
    if got.tids is None:
        yield ids[next(iter(ids))], p
        return
    keys: dict[int, list[int]] = {}
    for tid, key in ids.items():
        keys.setdefault(key, []).append(tid)
    for key in sorted(keys):
        sel = got.tids == keys[key][0] if len(keys[key]) == 1 else np.isin(got.tids, keys[key])
        if bool(sel.all()):
            yield key, p
            continue
        idx = np.flatnonzero(sel)
        if idx.shape[0]:
            yield key, RawPiece(p.log_time[idx], p.buf, p.start[idx], p.size[idx])


def _sort(pieces: list[RawPiece]) -> RawPiece:
    """Pieces as one, stably sorted by log time."""
    t = np.concatenate([p.log_time for p in pieces])
    order = np.argsort(t, kind="stable").tolist()
    bufs = [p.buf[s : s + z] for p in pieces
            for s, z in zip(p.start.tolist(), p.size.tolist(), strict=True)]
    return RawPiece.from_payloads(t[order].tolist(), [bufs[i].tobytes() for i in order])


def _unzstd(piece: RawPiece) -> RawPiece:
    """Payloads that are zstd frames, unpacked (as rosbags' path does without metadata)."""
    from dsreplay.readers.rosbagsrc import Ros2Source

    return Ros2Source._unzstd(piece)


__all__ = ["ROWS_PER_QUERY", "Sqlite3Source", "Sqlite3UnusableError", "connect"]
