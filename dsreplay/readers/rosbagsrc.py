"""Raw sources backed by rosbags: ROS 1 bags and ROS 2 sqlite3 (or compressed) bags.

rosbags reads the container (index, chunks, sqlite tables, split files, zstd message or
file compression); decoding stays with :mod:`dsreplay.readers.decode`. Counts and time
ranges come from the messages (ROS 1 index entries, an SQL aggregate per sqlite file), not
from ``metadata.yaml``, which for some split bags describes only the last split. If rosbags
cannot use a ROS 1 bag's index (a bag cut short has none), :mod:`.ros1scan` recovers it.
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from dsreplay.readers.errors import EmptyLogError, LogFormatError, UnsupportedEncodingError
from dsreplay.readers.model import normalise_msgtype
from dsreplay.readers.raw import PIECE_SIZE, PieceCollector, RawChannel, RawPiece, SourceState
from dsreplay.readers.ros1scan import Ros1ScanSource

ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"


def _schema(conn: Any) -> tuple[str, str]:
    from rosbags.interfaces import MessageDefinitionFormat

    fmt = conn.msgdef.format
    if fmt == MessageDefinitionFormat.MSG:
        return "ros2msg", str(conn.msgdef.data)
    if fmt == MessageDefinitionFormat.IDL:
        return "ros2idl", str(conn.msgdef.data)
    return "", ""


class Ros1Source(SourceState):
    """A ROS 1 bag through ``rosbags.rosbag1.Reader`` (recovery scan as fallback)."""

    format = "ros1"

    def __init__(self, path: Path) -> None:
        from rosbags.rosbag1 import Reader

        super().__init__(path)
        self.scan: Ros1ScanSource | None = None
        if path.stat().st_size == 0:
            raise EmptyLogError(f"{path} is a zero-byte file: nothing was recorded; check that "
                                "the recorder ran and was stopped cleanly")
        self.reader: Any = Reader(path)
        try:
            self.reader.open()
        except Exception as err:  # rosbags: ReaderError, AssertionError, struct.error ...
            self.reader = None
            self._recover(f"{type(err).__name__}: {err}")
            return
        conns = list(self.reader.connections)
        self._conns = {c.id: c for c in conns}
        indexes = getattr(self.reader, "indexes", {})
        for c in conns:
            idx = indexes.get(c.id, [])
            self.channels.append(RawChannel(
                key=c.id, topic=c.topic, msgtype=normalise_msgtype(c.msgtype), encoding="ros1",
                schema_encoding="ros1msg", schema=str(c.msgdef.data), count=len(idx),
                t_start_ns=int(idx[0].time) if idx else None,
                t_end_ns=int(idx[-1].time) if idx else None,
            ))

    def _recover(self, why: str) -> None:
        try:
            self.scan = Ros1ScanSource(self.path)
        except (LogFormatError, EmptyLogError):
            raise
        except Exception as err:  # pragma: no cover - scan failures are wrapped already
            raise LogFormatError(f"{self.path}: not readable as a ROS 1 bag ({why}; "
                                 f"scan: {err})") from None
        self.channels = self.scan.channels
        self.damage = self.scan.damage
        if not any(c.count for c in self.channels) and not self.damage.notes:
            raise LogFormatError(f"{self.path}: rosbags cannot read this bag ({why}) and "
                                 "scanning it found no messages")
        self.damage.add(f"{self.path.name}: bag index missing or damaged (rosbags: {why}); "
                        "read by scanning its records instead (rosbag reindex would rebuild it)")

    def pieces(self, keys: Collection[int]) -> Iterator[tuple[int, RawPiece]]:
        """Raw messages of ``keys`` in time order."""
        if self.scan is not None:
            yield from self.scan.pieces(keys)
            return
        conns = [self._conns[k] for k in sorted(keys) if k in self._conns]
        if not conns:
            return
        out: list[tuple[int, RawPiece]] = []
        col = PieceCollector()
        try:
            for conn, t, data in self.reader.messages(connections=conns):
                full = col.add(conn.id, int(t), bytes(data))
                if full is not None:
                    out.append((conn.id, full))
        except Exception as err:  # damaged chunk: rescan the file, which skips damage
            self.damage.add(f"{self.path.name}: rosbags stopped inside a damaged chunk "
                            f"({type(err).__name__}); re-read by scanning the records")
            scan = Ros1ScanSource(self.path)
            for note in scan.damage.notes:
                self.damage.add(note, 0)
            self.damage.bytes_lost = max(self.damage.bytes_lost, scan.damage.bytes_lost)
            ids = {(c.topic, c.msgtype): c.key for c in scan.channels}
            want = {ids[(c.topic, normalise_msgtype(c.msgtype))]: c.id for c in conns
                    if (c.topic, normalise_msgtype(c.msgtype)) in ids}
            for k, piece in scan.pieces(list(want)):
                yield want[k], piece
            return
        yield from out
        yield from col.flush()

    def close(self) -> None:
        """Close the bag."""
        if self.reader is not None:
            with contextlib.suppress(Exception):
                self.reader.close()
            self.reader = None


def _pack(times: tuple[int, ...], payloads: tuple[bytes, ...]) -> RawPiece:
    """:meth:`RawPiece.from_payloads`, with C-level loops."""
    n = len(payloads)
    sizes = np.fromiter(map(len, payloads), dtype=np.int64, count=n)
    start = np.zeros(n, dtype=np.int64)
    if n > 1:
        np.cumsum(sizes[:-1], out=start[1:])
    buf = np.frombuffer(b"".join(payloads), dtype=np.uint8)
    return RawPiece(np.fromiter(times, dtype=np.int64, count=n), buf, start, sizes)


class Ros2Source(SourceState):
    """A ROS 2 bag folder (sqlite3 storage, or any compressed bag) or a lone ``.db3``.

    rosbags opens the bag (metadata.yaml, split files, file-compressed storages); messages
    are read from each storage directly and matched by topic and type, because the folder
    reader also matches QoS profiles and silently yields nothing when metadata.yaml and the
    database disagree on them (as in some rosbag2 test bags).
    """

    def __init__(self, path: Path, fmt: str, *, bulk: bool = False) -> None:
        from rosbags.rosbag2 import Reader

        self.bulk = bulk
        self.format = fmt
        super().__init__(path)
        if path.is_file() and path.stat().st_size == 0:
            raise EmptyLogError(f"{path} is a zero-byte file: nothing was recorded")
        try:
            self.reader: Any = Reader(path)
            self.reader.open()
        except Exception as err:  # rosbags ReaderError, apsw errors, YAML errors ...
            text = str(err)
            if "Serialization format" in text:
                raise UnsupportedEncodingError(
                    f"{path}: {text} dsreplay reads ROS 2 bags serialized as cdr; this bag "
                    "was recorded with another rmw serialization and cannot be decoded"
                ) from None
            raise LogFormatError(f"{path}: cannot open as a ROS 2 bag ({type(err).__name__}: "
                                 f"{text})") from None
        mode = getattr(self.reader, "compression_mode", None)
        self._message_zstd = mode == "message"
        self._sniff_zstd = mode is None
        self._map: list[dict[int, int]] = []  # per storage: local connection id -> key
        self._local: list[dict[int, Any]] = []
        keys: dict[tuple[str, str], RawChannel] = {}
        for st in self._storages():
            lmap: dict[int, int] = {}
            local: dict[int, Any] = {}
            for c in st.connections:
                k = (c.topic, normalise_msgtype(c.msgtype))
                rc = keys.get(k)
                if rc is None:
                    enc, text = _schema(c)
                    rc = RawChannel(
                        key=len(keys) + 1, topic=c.topic, msgtype=k[1],
                        encoding=str(getattr(c.ext, "serialization_format", "cdr")),
                        schema_encoding=enc, schema=text,
                    )
                    keys[k] = rc
                    self.channels.append(rc)
                elif not rc.schema:
                    rc.schema_encoding, rc.schema = _schema(c)
                lmap[c.id] = rc.key
                local[c.id] = c
            self._map.append(lmap)
            self._local.append(local)
        self._stats()
        custom = getattr(self.reader, "custom_data", None) or {}
        if custom:
            self.metadata["rosbag2.custom_data"] = {str(k): str(v) for k, v in custom.items()}

    def _storages(self) -> list[Any]:
        storage = getattr(self.reader, "storage", None)
        subs = getattr(storage, "storages", None)
        return list(subs) if subs is not None else [storage]

    def _stats(self) -> None:
        """Counts and log-time ranges from the messages (an SQL aggregate per file)."""
        acc: dict[int, list[Any]] = {}

        def add(key: int, n: int, t0: int, t1: int) -> None:
            a = acc.setdefault(key, [0, None, None])
            a[0] += n
            a[1] = t0 if a[1] is None else min(a[1], t0)
            a[2] = t1 if a[2] is None else max(a[2], t1)

        for si, st in enumerate(self._storages()):
            db = getattr(st, "dbconn", None)
            if self.bulk and db is not None:
                try:
                    for tid, n, t0, t1 in self._ranges(db, st):
                        key = self._map[si].get(tid)
                        if key is not None:
                            add(key, n, t0, t1)
                    continue
                except Exception:  # damaged database: the aggregate below, or iterating
                    pass
            try:
                if db is None:
                    raise LookupError("not an sqlite storage")
                rows = list(db.execute("SELECT topic_id, COUNT(*), MIN(timestamp), "
                                       "MAX(timestamp) FROM messages GROUP BY topic_id"))
                for tid, n, t0, t1 in rows:
                    key = self._map[si].get(int(tid))
                    if key is not None:
                        add(key, int(n), int(t0), int(t1))
            except Exception:  # damaged database or other storage: count by iterating
                try:
                    for conn, t, _data in st.messages(list(st.connections)):
                        key = self._map[si].get(conn.id)
                        if key is not None:
                            add(key, 1, int(t), int(t))
                except Exception as err:
                    self.damage.add(f"{self.path.name}: stopped counting messages at a damaged "
                                    f"record ({type(err).__name__}: {str(err)[:120]})")
        for ch in self.channels:
            if ch.key in acc:
                ch.count, ch.t_start_ns, ch.t_end_ns = acc[ch.key]

    def pieces(self, keys: Collection[int]) -> Iterator[tuple[int, RawPiece]]:
        """Raw messages of ``keys``, storage by storage (zstd-per-message payloads unpacked)."""
        want = set(keys)
        col = PieceCollector()
        zstd: Any = None
        for si, st in enumerate(self._storages()):
            conns = [self._local[si][cid] for cid, k in sorted(self._map[si].items())
                     if k in want]
            if not conns:
                continue
            db = getattr(st, "dbconn", None)
            if self.bulk and db is not None and not self._message_zstd:
                try:
                    yield from self._bulk_pieces(si, db, conns)
                except Exception as err:  # apsw.CorruptError, zstd errors, ...
                    self.damage.add(f"{self.path.name}: reading stopped at a damaged record "
                                    f"({type(err).__name__}: {str(err)[:120]}); kept the "
                                    "messages before it")
                continue
            try:
                for conn, t, data in st.messages(conns):
                    raw = bytes(data)
                    if self._message_zstd or (self._sniff_zstd and raw[:4] == ZSTD_MAGIC):
                        if zstd is None:
                            import zstandard

                            zstd = zstandard.ZstdDecompressor()
                        raw = bytes(zstd.decompressobj().decompress(raw))
                    full = col.add(self._map[si][conn.id], int(t), raw)
                    if full is not None:
                        yield self._map[si][conn.id], full
            except Exception as err:  # apsw.CorruptError, zstd errors, ...
                self.damage.add(f"{self.path.name}: reading stopped at a damaged record "
                                f"({type(err).__name__}: {str(err)[:120]}); kept the messages "
                                "before it")
        yield from col.flush()

    @staticmethod
    def _ranges(db: Any, st: Any) -> Iterator[tuple[int, int, int, int]]:
        """(topic id, count, first, last log time) per topic of one sqlite file, without a
        scan of the messages table: counts from rosbags' open (its own aggregate), first and
        last times by walking the timestamp index until the topic appears."""
        for c in st.connections:
            n = int(getattr(c, "msgcount", 0) or 0)
            if n == 0:
                continue
            q = "SELECT timestamp FROM messages WHERE topic_id = ? ORDER BY timestamp "
            ((t0,),) = db.execute(q + "LIMIT 1", (c.id,)).fetchall()
            ((t1,),) = (((t0,),) if n == 1 else
                        db.execute(q + "DESC LIMIT 1", (c.id,)).fetchall())
            yield int(c.id), n, int(t0), int(t1)

    def _bulk_pieces(self, si: int, db: Any, conns: list[Any]
                     ) -> Iterator[tuple[int, RawPiece]]:
        """One SQL query per channel, fetched PIECE_SIZE rows at a time (the order of
        rosbags' query, ``ORDER BY timestamp``, restricted to the channel)."""
        by_key: dict[int, list[int]] = {}
        for c in conns:
            by_key.setdefault(self._map[si][c.id], []).append(int(c.id))
        for key in sorted(by_key):
            ids = by_key[key]
            cur = db.execute("SELECT timestamp, data FROM messages WHERE topic_id IN "
                             f"({','.join('?' * len(ids))}) ORDER BY timestamp", ids)
            while rows := list(itertools.islice(cur, PIECE_SIZE)):
                times, payloads = zip(*rows, strict=True)
                piece = _pack(times, payloads)
                del rows, times, payloads
                if self._sniff_zstd:
                    piece = self._unzstd(piece)
                yield key, piece

    @staticmethod
    def _unzstd(piece: RawPiece) -> RawPiece:
        """Unpack zstd-compressed payloads of a bag without compression metadata."""
        ok = piece.size >= 4
        at = piece.start[ok]
        if not at.shape[0]:
            return piece
        head = piece.buf[at[:, None] + np.arange(4)]
        if not bool((head == np.frombuffer(ZSTD_MAGIC, dtype=np.uint8)).all(axis=1).any()):
            return piece
        import zstandard

        zd = zstandard.ZstdDecompressor()
        out = []
        for i in range(piece.n):
            raw = piece.payload(i)
            out.append(bytes(zd.decompressobj().decompress(raw)) if raw[:4] == ZSTD_MAGIC
                       else raw)
        return RawPiece.from_payloads(piece.log_time.tolist(), out)

    def close(self) -> None:
        """Close the bag."""
        with contextlib.suppress(Exception):
            self.reader.close()


__all__ = ["Ros1Source", "Ros2Source"]
