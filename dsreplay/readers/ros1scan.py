"""ROS 1 bags read from their records: the bulk indexed reader and the recovery scan.

:class:`Ros1IndexSource` reads an indexed bag in bulk: the index (connection and chunk info
records, then each chunk's index data records) is parsed with numpy, one array per chunk and
connection instead of one Python object per message, and each chunk is decompressed once
and its messages handed over as one :class:`RawPiece` (offsets into the chunk), so the
fixed-layout decoders decode them without a per-message loop. It raises
:class:`IndexUnusableError` where the bag is not what it expects (no index, another version, out
of order entries); the caller then uses rosbags (``rosbagsrc.Ros1Source``), which is also
the reference it is tested against.

:class:`Ros1ScanSource` recovers bags whose index is missing or damaged.
rosbags needs the index written when a recording is closed. A bag cut short by a crash
(``rosbag record`` killed, disk full) has none, so this module walks the records from the
start instead (``header_len u32, header, data_len u32, data``), decompresses chunks (none,
bz2, lz4; the readable prefix of a cut chunk too) and keeps every complete message.
"""

from __future__ import annotations

import bz2
import contextlib
import itertools
import mmap
import os
import struct
from collections import deque
from collections.abc import Collection, Generator, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dsreplay.readers.errors import EmptyLogError, LogFormatError
from dsreplay.readers.model import normalise_msgtype
from dsreplay.readers.raw import Decoders, RawChannel, RawPiece, SourceState, decoded_in_thread

MAGIC = b"#ROSBAG V2.0\n"

OP_MSGDATA = 0x02
OP_BAGHEADER = 0x03
OP_INDEXDATA = 0x04
OP_CHUNK = 0x05
OP_CHUNKINFO = 0x06
OP_CONNECTION = 0x07

_U32 = struct.Struct("<I")


class _CutError(Exception):
    """A record runs past the end of its buffer."""


def _fields(buf: bytes | mmap.mmap, pos: int, end: int) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    while pos < end:
        if pos + 4 > end:
            raise _CutError
        (n,) = _U32.unpack_from(buf, pos)
        pos += 4
        if pos + n > end:
            raise _CutError
        item = bytes(buf[pos : pos + n])
        pos += n
        key, sep, value = item.partition(b"=")
        if not sep:
            raise _CutError
        out[key.decode("latin-1")] = value
    return out


def records(buf: bytes | mmap.mmap, pos: int, end: int
            ) -> Generator[tuple[dict[str, bytes], int, int, int], None, int]:
    """Yield (header fields, data start, data length, record start) of complete records.

    Stops at the first record that is cut or malformed; the last yielded record ends at
    the position returned by the generator (``StopIteration.value``).
    """
    while pos + 4 <= end:
        start = pos
        (hlen,) = _U32.unpack_from(buf, pos)
        hstart = pos + 4
        hend = hstart + hlen
        if hend + 4 > end:
            return start
        try:
            fields = _fields(buf, hstart, hend)
        except (_CutError, UnicodeDecodeError):
            return start
        (dlen,) = _U32.unpack_from(buf, hend)
        dstart = hend + 4
        if dstart + dlen > end:
            return start
        yield fields, dstart, dlen, start
        pos = dstart + dlen
    return pos


def _u32(fields: dict[str, bytes], key: str) -> int | None:
    v = fields.get(key)
    return int(_U32.unpack_from(v)[0]) if v is not None and len(v) == 4 else None


def _time(fields: dict[str, bytes]) -> int | None:
    v = fields.get("time")
    if v is None or len(v) != 8:
        return None
    sec, nsec = struct.unpack("<II", v)
    return int(sec) * 1_000_000_000 + int(nsec)


#: A chunk may not inflate past this, whatever it declares (a decompression bomb guard).
MAX_CHUNK_BYTES = 512 << 20


class ChunkSizeError(ValueError):
    """A chunk's data does not inflate to the size its header declares."""


def inflate(comp: bytes, data: bytes, declared: int | None, *, cut: bool = False) -> bytes:
    """A ROS 1 chunk's payload (compression ``none``, ``bz2`` or ``lz4``), decompressed to at
    most its declared ``size`` (and :data:`MAX_CHUNK_BYTES`): a chunk that inflates past it,
    or (uncut) to another size, raises :class:`ChunkSizeError`; a cut chunk gives its
    readable prefix.

    Raises:
        ChunkSizeError, ValueError (unknown compression), and bz2/lz4's own errors.
    """
    limit = MAX_CHUNK_BYTES if declared is None else min(declared, MAX_CHUNK_BYTES)
    if comp == b"none":
        out = data
    elif comp == b"bz2":
        out = bz2.BZ2Decompressor().decompress(data, max_length=limit + 1)
    elif comp == b"lz4":
        import lz4.frame  # type: ignore[import-untyped]

        out = bytes(lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=limit + 1))
    else:
        raise ValueError(f"chunk compression {comp!r} is not supported")
    if len(out) > limit:
        raise ChunkSizeError(f"inflates past its declared {limit} bytes")
    if declared is not None and not cut and len(out) != declared:
        raise ChunkSizeError(f"holds {len(out)} bytes where its header declares {declared}")
    return out


class Ros1ScanSource(SourceState):
    """A ROS 1 bag read by walking its records (no index needed)."""

    format = "ros1"

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self._conns: dict[int, RawChannel] = {}
        self._msgs: dict[int, tuple[list[int], list[bytes]]] = {}
        size = path.stat().st_size
        if size == 0:
            raise EmptyLogError(f"{path} is a zero-byte file: nothing was recorded")
        with path.open("rb") as fh:
            mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            if mm[: len(MAGIC)] != MAGIC:
                raise LogFormatError(f"{path} is not a ROS 1 bag (no '#ROSBAG V2.0' magic)")
            self._scan(mm, size)
        finally:
            mm.close()
        for ch in self.channels:
            times = self._msgs.get(ch.key, ([], []))[0]
            ch.count = len(times)
            if times:
                ch.t_start_ns, ch.t_end_ns = min(times), max(times)

    def _conn(self, fields: dict[str, bytes], data: bytes) -> None:
        cid = _u32(fields, "conn")
        if cid is None or cid in self._conns:
            return
        try:
            inner = _fields(data, 0, len(data))
        except _CutError:
            return
        topic = (fields.get("topic") or inner.get("topic") or b"").decode("utf-8", "replace")
        msgtype = normalise_msgtype(inner.get("type", b"").decode("utf-8", "replace"))
        ch = RawChannel(key=cid, topic=topic, msgtype=msgtype, encoding="ros1",
                        schema_encoding="ros1msg",
                        schema=inner.get("message_definition", b"").decode("utf-8", "replace"))
        self._conns[cid] = ch
        self.channels.append(ch)

    def _inner(self, data: bytes, cut: bool) -> int:
        gen = records(data, 0, len(data))
        got = 0
        end = 0
        while True:
            try:
                fields, ds, dl, _st = next(gen)
            except StopIteration as stop:
                end = int(stop.value)
                break
            op = fields.get("op", b"\x00")[:1]
            if op == bytes([OP_CONNECTION]):
                self._conn(fields, data[ds : ds + dl])
            elif op == bytes([OP_MSGDATA]):
                cid, t = _u32(fields, "conn"), _time(fields)
                if cid is not None and t is not None:
                    ts, ps = self._msgs.setdefault(cid, ([], []))
                    ts.append(t)
                    ps.append(data[ds : ds + dl])
                    got += 1
        if end < len(data) and not cut:
            self.damage.add(f"{self.path.name}: a chunk holds damaged records after byte {end}; "
                            "the messages before were read", 0)
        return got

    def _decompress(self, comp: bytes, data: bytes, cut: bool,
                    declared: int | None = None) -> bytes | None:
        try:
            return inflate(comp, data, declared, cut=cut)
        except Exception as err:  # ChunkSizeError, bz2/lz4's OSError, RuntimeError, ...
            why = (str(err) if isinstance(err, ValueError)
                   else f"does not decompress ({type(err).__name__})")
            self.damage.add(f"{self.path.name}: a {comp.decode('latin-1')} chunk {why}; its "
                            "messages are lost", len(data))
            return None

    def _scan(self, mm: mmap.mmap, size: int) -> None:
        pos = len(MAGIC)
        gen = records(mm, pos, size)
        end = pos
        while True:
            try:
                fields, ds, dl, _st = next(gen)
            except StopIteration as stop:
                end = int(stop.value)
                break
            op = fields.get("op", b"\x00")[:1]
            if op == bytes([OP_CHUNK]):
                data = self._decompress(fields.get("compression", b"none"), mm[ds : ds + dl],
                                        cut=False, declared=_u32(fields, "size"))
                if data is not None:
                    self._inner(data, cut=False)
            elif op == bytes([OP_CONNECTION]):
                self._conn(fields, mm[ds : ds + dl])
            elif op == bytes([OP_MSGDATA]):
                cid, t = _u32(fields, "conn"), _time(fields)
                if cid is not None and t is not None:
                    ts, ps = self._msgs.setdefault(cid, ([], []))
                    ts.append(t)
                    ps.append(mm[ds : ds + dl])
        if end < size:
            self._tail(mm, end, size)

    def _tail(self, mm: mmap.mmap, pos: int, size: int) -> None:
        """The file ends inside a record: recover the readable prefix of a cut chunk."""
        missing = 0
        got = 0
        try:
            (hlen,) = _U32.unpack_from(mm, pos)
            hend = pos + 4 + hlen
            fields = _fields(mm, pos + 4, min(hend, size))
            if hend + 4 <= size:
                (dlen,) = _U32.unpack_from(mm, hend)
                missing = max(0, hend + 4 + dlen - size)
                if fields.get("op", b"")[:1] == bytes([OP_CHUNK]):
                    data = self._decompress(fields.get("compression", b"none"),
                                            mm[hend + 4 : size], cut=True,
                                            declared=_u32(fields, "size"))
                    if data is not None:
                        got = self._inner(data, cut=True)
        except (_CutError, struct.error, UnicodeDecodeError):
            pass
        self.damage.add(
            f"{self.path.name}: the bag is cut or damaged at byte {pos} of {size}"
            + (f" ({missing} bytes of the last record missing)" if missing else "")
            + (f"; recovered {got} messages from the readable part of the cut chunk" if got
               else "") + "; anything after is lost",
            missing or size - pos)

    def pieces(self, keys: Collection[int]) -> Iterator[tuple[int, RawPiece]]:
        """Recovered messages of ``keys``."""
        for k in sorted(keys):
            if k in self._msgs and self._msgs[k][0]:
                ts, ps = self._msgs[k]
                yield k, RawPiece.from_payloads(ts, ps)

    def close(self) -> None:
        """Nothing to release (payloads were copied at open)."""


class IndexUnusableError(Exception):
    """The bag's index cannot be used by the bulk reader (use rosbags instead)."""


_ENTRY = np.dtype([("sec", "<u4"), ("nsec", "<u4"), ("off", "<u4")])


@dataclass
class _Chunk:
    pos: int
    data_start: int
    data_len: int
    compression: bytes
    entries: dict[int, np.ndarray]  # connection id -> index entries (sec, nsec, off)
    size: int | None = None  # the uncompressed size the chunk header declares


def _op(fields: dict[str, bytes]) -> int:
    return fields.get("op", b"\x00")[0] if fields.get("op") else 0


def _u64(fields: dict[str, bytes], key: str) -> int | None:
    v = fields.get(key)
    return int(struct.unpack("<Q", v)[0]) if v is not None and len(v) == 8 else None


def _gather_u32(buf: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Little-endian uint32 at byte offsets ``at`` of ``buf`` (a strided view when the
    offsets are evenly spaced: one topic interleaved regularly with others)."""
    n = int(at.shape[0])
    if n > 1:
        step = int(at[1] - at[0])
        if step >= 4 and int(at[-1]) + 4 <= buf.shape[0] and bool((np.diff(at) == step).all()):
            return np.ndarray(shape=(n,), dtype="<u4", buffer=buf, offset=int(at[0]),
                              strides=(step,))
    b = buf[at[:, None] + np.arange(4)].astype(np.uint32)
    return b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16) | (b[:, 3] << 24)


class Ros1IndexSource(SourceState):
    """An indexed ROS 1 bag read in bulk (see the module docstring)."""

    format = "ros1"
    decodes = True
    """:meth:`pieces` runs the caller's decoders in its reading thread."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self._fh = path.open("rb")
        try:
            self._mm = mmap.mmap(self._fh.fileno(), 0, access=mmap.ACCESS_READ)
        except (ValueError, OSError) as err:
            self._fh.close()
            raise IndexUnusableError(str(err)) from None
        try:
            self._open()
        except IndexUnusableError:
            self.close()
            raise
        except (_CutError, struct.error, IndexError, ValueError, UnicodeDecodeError) as err:
            self.close()
            raise IndexUnusableError(f"{type(err).__name__}: {err}") from None

    def _record(self, pos: int) -> tuple[dict[str, bytes], int, int, int]:
        """(fields, data start, data length, end) of the record at ``pos``."""
        mm, size = self._mm, len(self._mm)
        if pos + 4 > size:
            raise IndexUnusableError(f"a record at byte {pos} lies past the end of the file")
        (hlen,) = _U32.unpack_from(mm, pos)
        hend = pos + 4 + hlen
        if hend + 4 > size:
            raise IndexUnusableError(f"the record at byte {pos} is cut")
        fields = _fields(mm, pos + 4, hend)
        (dlen,) = _U32.unpack_from(mm, hend)
        if hend + 4 + dlen > size:
            raise IndexUnusableError(f"the record at byte {pos} is cut")
        return fields, hend + 4, dlen, hend + 4 + dlen

    def _open(self) -> None:
        mm = self._mm
        if mm[: len(MAGIC)] != MAGIC:
            raise IndexUnusableError("no '#ROSBAG V2.0' magic")
        head, _ds, _dl, _end = self._record(len(MAGIC))
        if _op(head) != OP_BAGHEADER or head.get("encryptor"):
            raise IndexUnusableError("no plain bag header record")
        index_pos = _u64(head, "index_pos")
        conn_count = _u32(head, "conn_count")
        chunk_count = _u32(head, "chunk_count")
        if not index_pos or conn_count is None or chunk_count is None:
            raise IndexUnusableError("the bag is not indexed")
        pos = index_pos
        conns: dict[int, RawChannel] = {}
        for _ in range(conn_count):
            fields, ds, dl, pos = self._record(pos)
            if _op(fields) != OP_CONNECTION:
                raise IndexUnusableError("the index holds no connection record where expected")
            cid = _u32(fields, "conn")
            inner = _fields(mm, ds, ds + dl)
            if cid is None or "type" not in inner:
                raise IndexUnusableError("a connection record lacks conn or type")
            topic = (fields.get("topic") or inner.get("topic") or b"").decode("utf-8")
            topic = f"{'/' * (topic[:1] == '/')}{'/'.join(x for x in topic.split('/') if x)}"
            conns[cid] = RawChannel(
                key=cid, topic=topic, msgtype=normalise_msgtype(inner["type"].decode("utf-8")),
                encoding="ros1", schema_encoding="ros1msg",
                schema=inner.get("message_definition", b"").decode("utf-8"))
        infos: list[tuple[int, int]] = []
        for _ in range(chunk_count):
            fields, ds, dl, pos = self._record(pos)
            if _op(fields) != OP_CHUNKINFO or _u32(fields, "ver") != 1:
                raise IndexUnusableError("the index holds no chunk info record where expected")
            cpos, count = _u64(fields, "chunk_pos"), _u32(fields, "count")
            if cpos is None or count is None or dl != 8 * count:
                raise IndexUnusableError("a chunk info record is malformed")
            infos.append((cpos, count))
        self._chunks: list[_Chunk] = []
        per_conn: dict[int, list[np.ndarray]] = {}
        for cpos, count in infos:
            fields, ds, dl, pos = self._record(cpos)
            if _op(fields) != OP_CHUNK:
                raise IndexUnusableError(f"no chunk at byte {cpos}")
            entries: dict[int, np.ndarray] = {}
            for _ in range(count):
                f2, ds2, dl2, pos = self._record(pos)
                cid, n = _u32(f2, "conn"), _u32(f2, "count")
                if (_op(f2) != OP_INDEXDATA or _u32(f2, "ver") != 1 or cid is None
                        or n is None or dl2 != 12 * n or cid not in conns):
                    raise IndexUnusableError("an index data record is malformed")
                e = np.frombuffer(mm, dtype=_ENTRY, count=n, offset=ds2).copy()
                entries[cid] = e
                per_conn.setdefault(cid, []).append(e)
            self._chunks.append(_Chunk(cpos, ds, dl, fields.get("compression", b"none"),
                                       entries, _u32(fields, "size")))
        self._times: dict[int, np.ndarray] = {}
        for cid, ch in conns.items():
            parts = per_conn.get(cid, [])
            if parts:
                t = np.concatenate([p["sec"].astype(np.int64) * 1_000_000_000
                                    + p["nsec"].astype(np.int64) for p in parts])
                if t.shape[0] > 1 and bool((np.diff(t) < 0).any()):
                    raise IndexUnusableError(f"{ch.topic}: index entries out of time order")
                ch.count = int(t.shape[0])
                ch.t_start_ns, ch.t_end_ns = int(t[0]), int(t[-1])
            self.channels.append(ch)

    def _decompress(self, c: _Chunk) -> np.ndarray:
        # pread, not the mmap: mapped pages would stay in this process's RSS until closed
        raw = os.pread(self._fh.fileno(), c.data_len, c.data_start)
        if len(raw) != c.data_len:
            raise IndexUnusableError(f"the chunk at byte {c.pos} is cut")
        return np.frombuffer(inflate(c.compression, raw, c.size), dtype=np.uint8)

    def _fetch(self, c: _Chunk, mine: list[int], decoders: Decoders | None = None
               ) -> list[tuple[int, RawPiece]] | Exception:
        """The chunk decompressed and the messages of ``mine`` located in it (each piece
        decoded by ``decoders`` while the chunk is in this core's cache), or the error (a
        worker thread: bz2/lz4, pread and the numpy gathers release the GIL, so the next
        chunks are read while the caller decodes this one; :meth:`_piece` is pure)."""
        try:
            buf = self._decompress(c)
            dec = decoders or {}
            return [(k, decoded_in_thread(dec.get(k), self._piece(buf, c.entries[k])))
                    for k in mine]
        except Exception as err:  # bz2/lz4 errors, IndexUnusableError: a damaged chunk
            return err

    def pieces(self, keys: Collection[int], decoders: Decoders | None = None
               ) -> Iterator[tuple[int, RawPiece]]:
        """Messages of ``keys``: one piece per chunk and connection, in time order
        (``decoders`` by key: run in the reading thread, :attr:`RawPiece.decoded`)."""
        want = set(keys)
        todo = [(c, [k for k in sorted(c.entries) if k in want]) for c in self._chunks]
        todo = [(c, mine) for c, mine in todo if mine]
        with ThreadPoolExecutor(max_workers=1) as pool:
            ahead: deque[tuple[_Chunk, list[int],
                               Future[list[tuple[int, RawPiece]] | Exception]]] = deque()
            it = iter(todo)
            for c, mine in itertools.islice(it, 2):
                ahead.append((c, mine, pool.submit(self._fetch, c, mine, decoders)))
            try:
                while ahead:
                    c, mine, fut = ahead.popleft()
                    nxt = next(it, None)
                    if nxt is not None:
                        ahead.append((nxt[0], nxt[1],
                                      pool.submit(self._fetch, *nxt, decoders)))
                    yield from self._chunk_pieces(c, mine, fut.result())
            finally:
                for _c, _m, f in ahead:
                    f.cancel()

    def _chunk_pieces(self, c: _Chunk, mine: list[int],
                      got: list[tuple[int, RawPiece]] | Exception
                      ) -> Iterator[tuple[int, RawPiece]]:
        if isinstance(got, Exception):  # bz2/lz4 errors, IndexUnusableError: damaged
            n = 0
            for k in mine:
                n += int(c.entries[k].shape[0])
                self.damage.messages_lost[k] = (self.damage.messages_lost.get(k, 0)
                                                + int(c.entries[k].shape[0]))
            self.damage.add(f"{self.path.name}: the chunk at byte {c.pos} is damaged "
                            f"({type(got).__name__}: {str(got)[:120]}); its {n} messages "
                            "are lost", c.data_len)
            return
        yield from got

    def _piece(self, buf: np.ndarray, e: np.ndarray) -> RawPiece:
        """The messages at the index entries ``e`` of the decompressed chunk ``buf``."""
        t = e["sec"].astype(np.int64) * 1_000_000_000 + e["nsec"].astype(np.int64)
        off = e["off"].astype(np.int64)
        size = buf.shape[0]
        if off.shape[0] and int(off.max()) + 8 <= size:
            hlen = _gather_u32(buf, off).astype(np.int64)
            h0 = int(hlen[0])
            dl_at = off + 4 + hlen
            if bool((hlen == h0).all()) and int(dl_at.max()) + 4 <= size:
                dlen = _gather_u32(buf, dl_at).astype(np.int64)
                start = dl_at + 4
                op_at = bytes(buf[off[0] + 4 : off[0] + 4 + h0]).find(b"op=")
                if (op_at >= 0 and int((start + dlen).max()) <= size
                        and bool((buf[off + 4 + op_at + 3] == OP_MSGDATA).all())):
                    return RawPiece(t, buf, start, dlen)
        return self._walk(buf, t, off)

    def _walk(self, buf: np.ndarray, t: np.ndarray, off: np.ndarray) -> RawPiece:
        """Irregular records (connection records before a message, ...): one at a time."""
        data = buf.tobytes()
        starts: list[int] = []
        sizes: list[int] = []
        for o in off.tolist():
            gen = records(data, int(o), len(data))
            for fields, ds, dl, _st in gen:
                if _op(fields) == OP_CONNECTION:
                    continue
                if _op(fields) != OP_MSGDATA:
                    raise IndexUnusableError("an index entry does not point at a message record")
                starts.append(ds)
                sizes.append(dl)
                break
            else:
                raise IndexUnusableError("an index entry points at a cut record")
        return RawPiece(t, buf, np.asarray(starts, dtype=np.int64),
                        np.asarray(sizes, dtype=np.int64))

    def close(self) -> None:
        """Release the file."""
        mm = getattr(self, "_mm", None)
        if mm is not None:
            with contextlib.suppress(BufferError):  # a piece still references it
                mm.close()
            self._mm = None  # type: ignore[assignment]
        self._fh.close()


__all__ = ["IndexUnusableError", "Ros1IndexSource", "Ros1ScanSource", "records"]
