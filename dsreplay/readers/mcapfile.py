"""MCAP container: record framing, chunk and message indexes, recovery from truncation.

The python ``mcap`` package's indexed reader needs a complete summary (it fails on
chunk-indexed files without repeated schemas/channels) and its streamed reader builds one
Python object per message and per index entry. This module walks the file's records itself
(the framing is ``opcode u8, length u64, body``), keeps the Message Index records of each
chunk as numpy arrays, and decompresses only the chunks holding wanted channels, so payloads
of a channel are gathered without a Python loop per message. Chunks without usable message
indexes are walked record by record (like the streamed reader). A file cut short (a crash
mid-chunk) yields every complete message before the cut, including those in the readable
prefix of the cut chunk, and the loss is reported in :class:`~dsreplay.readers.raw.Damage`.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import struct
from collections import deque
from collections.abc import Callable, Collection, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.readers.errors import EmptyLogError, LogFormatError
from dsreplay.readers.layouts import gather_records
from dsreplay.readers.model import normalise_msgtype
from dsreplay.readers.raw import (
    Damage,
    Decoders,
    I64Array,
    RawChannel,
    RawPiece,
    decoded_in_thread,
)

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_ATTACHMENT = 0x09
OP_METADATA = 0x0C
OP_DATA_END = 0x0F

_OPNAMES = {
    0x01: "Header", 0x02: "Footer", 0x03: "Schema", 0x04: "Channel", 0x05: "Message",
    0x06: "Chunk", 0x07: "MessageIndex", 0x08: "ChunkIndex", 0x09: "Attachment",
    0x0A: "AttachmentIndex", 0x0B: "Statistics", 0x0C: "Metadata", 0x0D: "MetadataIndex",
    0x0E: "SummaryOffset", 0x0F: "DataEnd",
}

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed_size, crc

_INDEX_DTYPE = np.dtype([("t", "<u8"), ("o", "<u8")])

try:  # ISA-L's CRC-32: zlib's checksum (tests/test_read_crc.py holds them equal), by vector
    # carry-less multiplies, 10-20x faster; both release the GIL on large buffers
    from isal.isal_zlib import crc32
except ImportError:  # pragma: no cover - isal is a dependency; zlib's is the reference
    from zlib import crc32

_CRC_BLOCK = 1 << 20
"""Bytes of the data section checked at a time (:func:`file_crc`)."""


def file_crc(fd: int, end: int) -> int:
    """CRC-32 of bytes ``0 .. end`` of the open file ``fd`` (an MCAP data section), read
    through one reused buffer: no copy of the data section in fresh memory and no mapped
    pages left in this process's RSS; a file shorter than ``end`` gives the CRC of what
    there is (which then differs)."""
    buf = bytearray(min(max(end, 0), _CRC_BLOCK))
    view = memoryview(buf)
    value, at = 0, 0
    while at < end:
        got = os.preadv(fd, [view[: min(len(buf), end - at)]], at)
        if got <= 0:
            break
        value = crc32(view[:got], value)
        at += got
    return value


class _MalformedError(Exception):
    """A record's content does not parse (internal; becomes a damage note)."""


class _UnsupportedError(Exception):
    """A chunk compression this reader cannot decompress (internal)."""


class _Buf:
    """Bounded little-endian cursor over a bytes-like object."""

    __slots__ = ("data", "end", "pos")

    def __init__(self, data: bytes | mmap.mmap, pos: int, end: int) -> None:
        self.data = data
        self.pos = pos
        self.end = end

    def _need(self, n: int) -> int:
        p = self.pos
        if n < 0 or p + n > self.end:
            raise _MalformedError("field runs past the end of its record")
        self.pos = p + n
        return p

    def u16(self) -> int:
        return int(_U16.unpack_from(self.data, self._need(2))[0])

    def u32(self) -> int:
        return int(_U32.unpack_from(self.data, self._need(4))[0])

    def u64(self) -> int:
        return int(_U64.unpack_from(self.data, self._need(8))[0])

    def raw(self, n: int) -> bytes:
        p = self._need(n)
        return bytes(self.data[p : p + n])

    def string(self) -> str:
        try:
            return self.raw(self.u32()).decode("utf-8")
        except UnicodeDecodeError as err:
            raise _MalformedError("string is not UTF-8") from err

    def bytes32(self) -> bytes:
        return self.raw(self.u32())

    def strmap(self) -> dict[str, str]:
        size = self.u32()
        stop = self._need(size) + size
        sub = _Buf(self.data, stop - size, stop)
        out: dict[str, str] = {}
        while sub.pos < sub.end:
            k = sub.string()
            out[k] = sub.string()
        return out


@dataclass
class McapSchema:
    """A Schema record."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class McapChannel:
    """A Channel record."""

    id: int
    schema_id: int
    topic: str
    encoding: str
    metadata: dict[str, str]


@dataclass
class _Chunk:
    """A Chunk record and what indexes it."""

    pos: int
    rec_start: int
    avail: int
    declared: int
    usize: int
    compression: str
    truncated: bool
    index: dict[int, tuple[NDArray[np.uint64], NDArray[np.integer[Any]]]] = field(
        default_factory=dict)  # per channel: log times, record offsets (int64 or uint64)
    has_index: bool = False
    walked: bool = False
    crc: int = 0  # CRC-32 of the uncompressed records (0: the writer computed none)
    index_damaged: bool = False  # a Message Index record was cut or malformed: walk the chunk


@dataclass
class _Segment:
    """A run of messages outside chunks: per channel (log times, payload offsets, sizes)."""

    msgs: dict[int, tuple[list[int], list[int], list[int]]] = field(default_factory=dict)


def _parse_schema(b: _Buf) -> McapSchema:
    sid = b.u16()
    return McapSchema(sid, b.string(), b.string(), b.bytes32())


def _parse_channel(b: _Buf) -> McapChannel:
    cid = b.u16()
    sid = b.u16()
    return McapChannel(cid, sid, b.string(), b.string(), b.strmap())


MAX_CHUNK_BYTES = 1 << 29
"""Largest uncompressed chunk this reader inflates (512 MiB; writers use 1-64 MiB)."""


class ChunkBoundError(Exception):
    """A chunk declares, or inflates to, more than it may (internal; becomes a note)."""


def decompress(compression: str, data: bytes, usize: int, *, partial: bool = False) -> bytes:
    """Decompress chunk records, never past the declared uncompressed size ``usize`` (nor
    :data:`MAX_CHUNK_BYTES`); with ``partial`` return the decodable prefix of cut data.

    Raises:
        ChunkBoundError: the chunk declares more than MAX_CHUNK_BYTES or inflates past usize.
    """
    if compression == "":
        return data
    if usize > MAX_CHUNK_BYTES:
        raise ChunkBoundError(f"declares {usize} bytes uncompressed, more than the "
                              f"{MAX_CHUNK_BYTES >> 20} MiB a chunk may hold")
    bound = usize
    if compression == "zstd":
        import zstandard

        if not partial and usize > 0:
            try:  # one-shot: allocates at most usize
                return bytes(zstandard.ZstdDecompressor().decompress(data, max_output_size=usize))
            except zstandard.ZstdError:
                pass  # no content size in the frame, or damaged: stream it, bounded
        out = bytearray()
        with zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True) as r:
            while len(out) <= bound:
                try:
                    piece = r.read(min(1 << 20, bound + 1 - len(out)))
                except zstandard.ZstdError:
                    if partial:
                        break
                    raise
                if not piece:
                    break
                out += piece
        if len(out) > bound:
            raise ChunkBoundError(f"inflates past its declared {usize} bytes")
        return bytes(out)
    if compression == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        got = bytes(lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=bound + 1))
        if len(got) > bound:
            raise ChunkBoundError(f"inflates past its declared {usize} bytes")
        return got
    raise _UnsupportedError(compression)


def walk_chunk(data: bytes, on_schema: Callable[[McapSchema], None],
               on_channel: Callable[[McapChannel], None]
               ) -> tuple[dict[int, tuple[list[int], list[int]]], int]:
    """Walk the records of decompressed chunk data.

    Returns per channel (log times, record offsets) and the number of bytes that form
    complete records (less than ``len(data)`` if the data is cut or damaged).
    """
    out: dict[int, tuple[list[int], list[int]]] = {}
    pos = 0
    n = len(data)
    while pos + 9 <= n:
        op = data[pos]
        length = _U64.unpack_from(data, pos + 1)[0]
        body = pos + 9
        end = body + length
        if end > n:
            break
        if op == OP_MESSAGE:
            if length < 22:
                break
            cid, _seq, t, _pub = _MSG_HEAD.unpack_from(data, body)
            ts, offs = out.setdefault(int(cid), ([], []))
            ts.append(int(t))
            offs.append(pos)
        elif op in (OP_SCHEMA, OP_CHANNEL):
            try:
                if op == OP_SCHEMA:
                    on_schema(_parse_schema(_Buf(data, body, end)))
                else:
                    on_channel(_parse_channel(_Buf(data, body, end)))
            except _MalformedError:
                pass
        pos = end
    return out, pos


_MSG_REC = np.dtype({"names": ["op", "len", "chan", "t"],
                     "formats": ["u1", "<u8", "<u2", "<u8"],
                     "offsets": [0, 1, 9, 15], "itemsize": 31})
"""Opcode, record length, channel id and log time of a Message record."""


def gather(b: NDArray[np.uint8], offsets: NDArray[np.integer[Any]], cid: int
           ) -> tuple[I64Array, I64Array, I64Array, int]:
    """Locate messages of channel ``cid`` whose records start at ``offsets`` in ``b``.

    Returns (log_time, payload start, payload size, number of offsets that were invalid).
    """
    n = int(b.shape[0])
    off = offsets.astype(np.int64, copy=False)  # the index's int64 as it is
    k = int(off.shape[0])
    if k and int(off.min()) >= 0 and int(off.max()) + 31 <= n:  # the common case: reductions
        rec = gather_records(b, off, _MSG_REC)
        length = rec["len"]
        l0 = int(length[0])
        if (l0 >= 22 and int(off.max()) + 9 + l0 <= n and bool((length == length[0]).all())
                and bool((rec["op"] == OP_MESSAGE).all()) and bool((rec["chan"] == cid).all())):
            return rec["t"].astype(np.int64), off + 31, np.full(k, l0 - 22, np.int64), 0
    ok = (off >= 0) & (off + 31 <= n)
    if not ok.all():
        off = off[ok]
    bad = int(offsets.shape[0] - off.shape[0])
    if off.shape[0] == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty, empty, bad
    rec = gather_records(b, off, _MSG_REC)
    length = rec["len"]
    good = (rec["op"] == OP_MESSAGE) & (rec["chan"] == cid) & (length >= 22)
    good &= length <= np.uint64(n)
    good &= (off + 9 + length.astype(np.int64)) <= n
    if not good.all():
        bad += int((~good).sum())
        off = off[good]
        rec = rec[good]
    return (rec["t"].astype(np.int64), off + 31, rec["len"].astype(np.int64) - 22, bad)


_Fetched = tuple[bytes | None, str, int, list[tuple[int, RawPiece]] | None]
"""A chunk's records (or ``None``), a damage note and the bytes it lost, its pieces."""


class McapFile:
    """One MCAP file: its records indexed at open, payloads read on demand."""

    def __init__(self, path: Path, damage: Damage, warnings: list[str]) -> None:
        self.path = path
        self.damage = damage
        self.warnings = warnings
        self.schemas: dict[int, McapSchema] = {}
        self.channels: dict[int, McapChannel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.items: list[_Chunk | _Segment] = []
        self.profile = ""
        self.library = ""
        self.attachments = 0
        self.complete = False
        self.lost: dict[int, int] = {}
        try:
            size = path.stat().st_size
        except OSError as err:
            raise LogFormatError(f"{path}: cannot read file ({err.strerror})") from None
        if size == 0:
            raise EmptyLogError(
                f"{path} is a zero-byte file: the recording wrote no data (nothing to recover)"
            )
        try:
            self._fd = os.open(path, os.O_RDONLY)
        except OSError as err:
            raise LogFormatError(f"{path}: cannot read file ({err.strerror})") from None
        try:
            self.mm = mmap.mmap(self._fd, 0, access=mmap.ACCESS_READ)
        except (OSError, ValueError) as err:
            os.close(self._fd)
            raise LogFormatError(f"{path}: cannot map file ({err})") from None
        self.size = size
        if self.mm[: min(8, size)] != MAGIC[: min(8, size)] or size < 8:
            self.close()
            if size < 8:
                raise LogFormatError(f"{path}: only {size} bytes, too short for an MCAP file")
            raise LogFormatError(
                f"{path} is not an MCAP file (bad magic); expected a file written by an MCAP "
                "writer (ros2 bag record -s mcap, foxglove, dsreplay simulate)"
            )
        self._scan()
        self._resolve()

    # -- opening -------------------------------------------------------------------------
    def _add_schema(self, s: McapSchema) -> None:
        self.schemas.setdefault(s.id, s)

    def _add_channel(self, c: McapChannel) -> None:
        self.channels.setdefault(c.id, c)

    def _scan(self) -> None:
        mm = self.mm
        n = self.size
        pos = 8
        seg: _Segment | None = None
        last_chunk: _Chunk | None = None
        while True:
            if pos >= n:
                break
            if pos + 9 > n:
                self.damage.add(f"{self.path.name}: file ends inside a record header at byte "
                                f"{pos}", n - pos)
                break
            op = mm[pos]
            length = int(_U64.unpack_from(mm, pos + 1)[0])
            body = pos + 9
            end = body + length
            name = _OPNAMES.get(op, f"opcode 0x{op:02x}")
            if end > n:
                missing = end - n
                if op == OP_MESSAGE_INDEX and last_chunk is not None:
                    last_chunk.index_damaged = True  # re-walked from the chunk itself
                if op == OP_CHUNK:
                    chunk = self._chunk_head(pos, body, n, truncated=True)
                    if chunk is not None:
                        self.items.append(chunk)
                        self._walk(chunk)
                        got = sum(len(v[0]) for v in chunk.index.values())
                        self.damage.add(
                            f"{self.path.name}: file is cut {n - pos} bytes into a "
                            f"{length + 9}-byte Chunk record at byte {pos} ({missing} bytes "
                            f"missing); recovered {got} complete messages from its readable "
                            "prefix, the rest of that chunk and everything after it are lost",
                            missing)
                        break
                self.damage.add(
                    f"{self.path.name}: file is cut inside a {name} record at byte {pos} "
                    f"({missing} of {length + 9} bytes missing); everything after is lost",
                    missing if missing < (1 << 40) else n - pos)
                break
            try:
                if op == OP_CHUNK:
                    seg = None
                    chunk = self._chunk_head(pos, body, end, truncated=False)
                    if chunk is not None:
                        self.items.append(chunk)
                    last_chunk = chunk
                elif op == OP_MESSAGE_INDEX:
                    self._message_index(last_chunk, body, end)
                elif op == OP_MESSAGE:
                    if length < 22:
                        raise _MalformedError("message record shorter than its header")
                    cid, _seq, t, _pub = _MSG_HEAD.unpack_from(mm, body)
                    if seg is None:
                        seg = _Segment()
                        self.items.append(seg)
                    ts, offs, sizes = seg.msgs.setdefault(int(cid), ([], [], []))
                    ts.append(int(t))
                    offs.append(body + 22)
                    sizes.append(length - 22)
                elif op == OP_SCHEMA:
                    self._add_schema(_parse_schema(_Buf(mm, body, end)))
                elif op == OP_CHANNEL:
                    self._add_channel(_parse_channel(_Buf(mm, body, end)))
                elif op == OP_METADATA:
                    b = _Buf(mm, body, end)
                    mname = b.string()
                    self.metadata.setdefault(mname, {}).update(b.strmap())
                elif op == OP_HEADER:
                    b = _Buf(mm, body, end)
                    self.profile = b.string()
                    self.library = b.string()
                elif op == OP_ATTACHMENT:
                    self.attachments += 1
                elif op == OP_DATA_END:
                    crc = _Buf(mm, body, end).u32()
                    if crc and file_crc(self._fd, pos) != crc:
                        self.damage.add(f"{self.path.name}: the data section (bytes 0..{pos}) "
                                        "fails its CRC check: a record in it is damaged", 0)
                elif op == OP_FOOTER:
                    self.complete = True
                    if mm[end : end + 8] != MAGIC:
                        self.damage.add(f"{self.path.name}: trailing magic after the Footer is "
                                        "missing or wrong", 0)
                    break
            except _MalformedError as err:
                self.damage.add(f"{self.path.name}: skipped a malformed {name} record at byte "
                                f"{pos} ({err})", 0)
                if op == OP_MESSAGE_INDEX and last_chunk is not None:
                    last_chunk.index_damaged = True
            if op not in (OP_MESSAGE_INDEX, OP_CHUNK):
                last_chunk = None
            pos = end
        if not self.complete and not self.damage.notes:
            self.damage.add(f"{self.path.name}: no Footer record: the file was not closed "
                            f"cleanly; read all {n} bytes present", 0)

    def _chunk_head(self, pos: int, body: int, end: int, *, truncated: bool) -> _Chunk | None:
        try:
            b = _Buf(self.mm, body, end)
            b._need(_CHUNK_HEAD.size)
            _s, _e, usize, crc = _CHUNK_HEAD.unpack_from(self.mm, body)
            comp = b.string()
            declared = b.u64()
        except _MalformedError:
            if not truncated:
                self.damage.add(f"{self.path.name}: skipped a malformed Chunk record at byte "
                                f"{pos}", 0)
            return None
        rec_start = b.pos
        avail = min(declared, end - rec_start)
        if not truncated and declared > end - rec_start:
            self.damage.add(f"{self.path.name}: Chunk at byte {pos} declares more data than its "
                            "record holds; read what is there", 0)
            truncated = True
        return _Chunk(pos, rec_start, max(avail, 0), declared, int(usize), comp, truncated,
                      crc=int(crc))

    def _message_index(self, chunk: _Chunk | None, body: int, end: int) -> None:
        if chunk is None:
            return
        b = _Buf(self.mm, body, end)
        cid = b.u16()
        size = b.u32()
        p = b._need(size)
        if size % 16:
            raise _MalformedError("message index length is not a multiple of 16")
        arr = np.frombuffer(self.mm, dtype=_INDEX_DTYPE, count=size // 16, offset=p)
        # copies (the map may close), the offsets as the int64 that gather() takes
        chunk.index[cid] = (arr["t"].copy(), arr["o"].astype(np.int64))
        del arr
        chunk.has_index = True

    def _decompress(self, chunk: _Chunk) -> tuple[bytes | None, str, int]:
        """Chunk records, or ``None`` and a note (pure: safe in worker threads)."""
        # pread, not the mmap: mapped pages would stay in this process's RSS until closed
        raw = os.pread(self._fd, chunk.avail, chunk.rec_start)
        try:
            data = decompress(chunk.compression, raw, chunk.usize, partial=chunk.truncated)
            if chunk.crc and not chunk.truncated and crc32(data) != chunk.crc:
                return None, (f"{self.path.name}: chunk at byte {chunk.pos} fails its CRC check "
                              "(damaged); its messages are dropped"), chunk.avail
            return data, "", 0
        except ChunkBoundError as err:
            return None, (f"{self.path.name}: chunk at byte {chunk.pos} {err}; its messages "
                          "are dropped"), chunk.avail
        except _UnsupportedError:
            return None, (f"{self.path.name}: chunk compression {chunk.compression!r} is not "
                          "supported (zstd, lz4 or none); its messages are skipped"), 0
        except Exception as err:  # zstd/lz4 raise their own error types on damaged data
            return None, (f"{self.path.name}: chunk at byte {chunk.pos} does not decompress "
                          f"({type(err).__name__}); its messages are skipped"), chunk.avail

    def _chunk_data(self, chunk: _Chunk) -> bytes | None:
        data, note, nbytes = self._decompress(chunk)
        if data is None:
            self.damage.add(note, nbytes)
        return data

    def _walk(self, chunk: _Chunk, data: bytes | None = None) -> None:
        if data is None:
            data = self._chunk_data(chunk)
        chunk.walked = True
        if data is None:
            return
        found, used = walk_chunk(data, self._add_schema, self._add_channel)
        if used < len(data) and not chunk.truncated:
            self.damage.add(f"{self.path.name}: chunk at byte {chunk.pos} holds damaged records "
                            f"after byte {used} of {len(data)}; read those before", 0)
        chunk.index = {
            cid: (np.asarray(ts, dtype=np.uint64), np.asarray(offs, dtype=np.uint64))
            for cid, (ts, offs) in found.items()
        }
        chunk.has_index = True

    def _resolve(self) -> None:
        """Walk chunks whose content the top-level records do not describe."""
        chunks = [c for c in self.items if isinstance(c, _Chunk)]
        for c in chunks:
            if not c.walked and (not c.has_index or c.index_damaged
                                 or any(k not in self.channels for k in c.index)):
                self._walk(c)
        if any(k not in self.channels for c in chunks for k in c.index):
            for c in chunks:
                if not c.walked:
                    self._walk(c)
        for c in chunks:
            for cid in [k for k in c.index if k not in self.channels]:
                self.damage.add(f"{self.path.name}: messages on channel id {cid} have no Channel "
                                "record; skipped", 0)
                del c.index[cid]

    # -- queries --------------------------------------------------------------------------
    def channel_stats(self) -> dict[int, tuple[int, int | None, int | None]]:
        """Per channel id: (count, first log time, last log time)."""
        acc: dict[int, list[NDArray[np.uint64]]] = {}
        for item in self.items:
            if isinstance(item, _Chunk):
                for cid, (ts, _o) in item.index.items():
                    acc.setdefault(cid, []).append(ts)
            else:
                for cid, (tl, _o2, _s) in item.msgs.items():
                    acc.setdefault(cid, []).append(np.asarray(tl, dtype=np.uint64))
        out: dict[int, tuple[int, int | None, int | None]] = {}
        for cid in self.channels:
            arrs = [a for a in acc.get(cid, []) if a.shape[0]]
            if not arrs:
                out[cid] = (0, None, None)
                continue
            out[cid] = (sum(int(a.shape[0]) for a in arrs),
                        min(int(a.min()) for a in arrs), max(int(a.max()) for a in arrs))
        return out

    def pieces(self, cids: Collection[int], decoders: Decoders | None = None
               ) -> Iterator[tuple[int, RawPiece]]:
        """Raw messages of channel ids ``cids`` in file order; ``decoders`` (by channel id)
        run in the reading threads on the pieces located there."""
        wanted = set(cids)
        dec = dict(decoders or {})
        todo: list[_Chunk | _Segment] = []
        for item in self.items:
            if isinstance(item, _Chunk):
                if any(item.index.get(c) is not None and item.index[c][0].shape[0]
                       for c in wanted):
                    todo.append(item)
            elif any(c in item.msgs for c in wanted):
                todo.append(item)
        workers = max(1, min(4, (os.cpu_count() or 1)))
        with ThreadPoolExecutor(max_workers=workers) as pool:
            ahead: deque[tuple[_Chunk | _Segment, Future[_Fetched] | None]] = deque()
            it = iter(todo)

            def submit() -> bool:
                nxt = next(it, None)
                if nxt is None:
                    return False
                fut = (pool.submit(self._fetch, nxt, wanted, dec) if isinstance(nxt, _Chunk)
                       else None)
                ahead.append((nxt, fut))
                return True

            for _ in range(workers + 1):
                if not submit():
                    break
            while ahead:
                item, fut = ahead.popleft()
                submit()
                if isinstance(item, _Segment) or fut is None:
                    assert isinstance(item, _Segment)
                    yield from self._segment_pieces(item, wanted)
                    continue
                data, note, nbytes, found = fut.result()
                if data is None:
                    self.damage.add(note, nbytes)
                    for c in wanted:
                        if c in item.index:
                            self.lost[c] = self.lost.get(c, 0) + int(item.index[c][0].shape[0])
                    continue
                if found is not None:
                    yield from found
                    continue
                yield from self._chunk_pieces(item, data, wanted)

    def _fetch(self, chunk: _Chunk, wanted: set[int],
               decoders: Decoders | None = None) -> _Fetched:
        """A chunk decompressed and its wanted messages located (a worker thread: zstd,
        lz4, pread and crc32 release the GIL), each piece decoded by ``decoders`` while the
        chunk is in this core's cache. The pieces are ``None`` where a message index entry
        does not point at a message: the caller then walks the chunk."""
        data, note, nbytes = self._decompress(chunk)
        if data is None:
            return data, note, nbytes, None
        b = np.frombuffer(data, dtype=np.uint8)
        found: list[tuple[int, RawPiece]] = []
        for cid in sorted(wanted):
            entry = chunk.index.get(cid)
            if entry is None or entry[0].shape[0] == 0:
                continue
            t, start, size, bad = gather(b, entry[1], cid)
            if bad:
                return data, note, nbytes, None
            if t.shape[0]:
                found.append((cid, RawPiece(t, b, start, size)))
        if decoders:
            found = [(cid, decoded_in_thread(decoders.get(cid), p)) for cid, p in found]
        return data, note, nbytes, found

    def _chunk_pieces(self, chunk: _Chunk, data: bytes, wanted: set[int]
                      ) -> Iterator[tuple[int, RawPiece]]:
        b = np.frombuffer(data, dtype=np.uint8)
        for cid in sorted(wanted):
            entry = chunk.index.get(cid)
            if entry is None or entry[0].shape[0] == 0:
                continue
            t, start, size, bad = gather(b, entry[1], cid)
            if bad and not chunk.walked:
                self._walk(chunk, data)
                entry = chunk.index.get(cid)
                if entry is None:
                    continue
                t, start, size, bad = gather(b, entry[1], cid)
            if bad:
                self.damage.add(f"{self.path.name}: {bad} damaged message records in the chunk "
                                f"at byte {chunk.pos} skipped", 0)
                self.lost[cid] = self.lost.get(cid, 0) + bad
            if t.shape[0]:
                yield cid, RawPiece(t, b, start, size)

    def _segment_pieces(self, seg: _Segment, wanted: set[int]) -> Iterator[tuple[int, RawPiece]]:
        for cid in sorted(wanted):
            if cid not in seg.msgs:
                continue
            ts, offs, sizes = seg.msgs[cid]
            payloads = [self.mm[o : o + s] for o, s in zip(offs, sizes, strict=True)]
            yield cid, RawPiece.from_payloads(ts, payloads)

    def close(self) -> None:
        """Unmap and close the file."""
        with contextlib.suppress(BufferError, ValueError):
            self.mm.close()
        with contextlib.suppress(OSError):
            os.close(self._fd)
        self._fd = -1


def _msgtype(schema: McapSchema | None, channel: McapChannel) -> str:
    if schema is None:
        return "(schemaless)"
    if schema.encoding in ("ros1msg", "ros2msg", "ros2idl"):
        return normalise_msgtype(schema.name)
    return schema.name


class McapSource:
    """One MCAP file, or the ordered split files of a ROS 2 bag, as a raw source.

    Channels of split files are merged by (topic, type, encoding).
    """

    decodes = True
    """:meth:`pieces` runs the caller's decoders in its reading threads."""

    def __init__(self, paths: Sequence[Path], fmt: str = "mcap") -> None:
        self.format = fmt
        self.damage = Damage()
        self.warnings: list[str] = []
        self.files: list[McapFile] = []
        try:
            for p in paths:
                self.files.append(McapFile(p, self.damage, self.warnings))
        except BaseException:
            self.close()
            raise
        self.metadata: dict[str, dict[str, str]] = {}
        self.channels: list[RawChannel] = []
        self._map: dict[int, list[tuple[int, int]]] = {}
        keys: dict[tuple[str, str, str], RawChannel] = {}
        for fi, f in enumerate(self.files):
            for name, md in f.metadata.items():
                self.metadata.setdefault(name, {}).update(md)
            stats = f.channel_stats()
            for cid in sorted(f.channels):
                ch = f.channels[cid]
                schema = f.schemas.get(ch.schema_id)
                msgtype = _msgtype(schema, ch)
                k = (ch.topic, msgtype, ch.encoding)
                rc = keys.get(k)
                if rc is None:
                    rc = RawChannel(
                        key=len(keys) + 1, topic=ch.topic, msgtype=msgtype, encoding=ch.encoding,
                        schema_encoding=schema.encoding if schema else "",
                        schema=_schema_text(schema),
                    )
                    keys[k] = rc
                    self.channels.append(rc)
                    self._map[rc.key] = []
                self._map[rc.key].append((fi, cid))
                count, t0, t1 = stats[cid]
                if count:
                    rc.count += count
                    rc.t_start_ns = t0 if rc.t_start_ns is None else min(rc.t_start_ns, t0 or 0)
                    rc.t_end_ns = t1 if rc.t_end_ns is None else max(rc.t_end_ns, t1 or 0)
        self.profile = self.files[0].profile if self.files else ""
        self.attachments = sum(f.attachments for f in self.files)

    def pieces(self, keys: Collection[int], decoders: Decoders | None = None
               ) -> Iterator[tuple[int, RawPiece]]:
        """Raw messages of ``keys``: file by file, chunk by chunk (``decoders`` by key: run
        in the reading threads, :attr:`RawPiece.decoded`)."""
        for fi, f in enumerate(self.files):
            local: dict[int, int] = {}
            for k in keys:
                for ffi, cid in self._map.get(k, []):
                    if ffi == fi:
                        local[cid] = k
            if not local:
                continue
            dec = {cid: decoders[k] for cid, k in local.items() if decoders and k in decoders}
            for cid, piece in f.pieces(local, dec):
                yield local[cid], piece
            for cid, k in local.items():
                lost = f.lost.pop(cid, 0)
                if lost:
                    self.damage.messages_lost[k] = self.damage.messages_lost.get(k, 0) + lost

    def close(self) -> None:
        """Close all files."""
        for f in self.files:
            f.close()


def _schema_text(schema: McapSchema | None) -> str:
    if schema is None:
        return ""
    try:
        return schema.data.decode("utf-8")
    except UnicodeDecodeError:
        return ""


__all__ = ["MAGIC", "McapFile", "McapSource", "crc32", "decompress", "file_crc", "gather",
           "walk_chunk"]
