"""Recovery reader for ROS 1 bags whose index is missing or damaged.

rosbags needs the index written when a recording is closed. A bag cut short by a crash
(``rosbag record`` killed, disk full) has none, so this module walks the records from the
start instead (``header_len u32, header, data_len u32, data``), decompresses chunks (none,
bz2, lz4; the readable prefix of a cut chunk too) and keeps every complete message.
"""

from __future__ import annotations

import bz2
import mmap
import struct
from collections.abc import Collection, Generator, Iterator
from pathlib import Path

from dsreplay.readers.errors import EmptyLogError, LogFormatError
from dsreplay.readers.model import normalise_msgtype
from dsreplay.readers.raw import Damage, RawChannel, RawPiece

MAGIC = b"#ROSBAG V2.0\n"

OP_MSGDATA = 0x02
OP_BAGHEADER = 0x03
OP_CHUNK = 0x05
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


class Ros1ScanSource:
    """A ROS 1 bag read by walking its records (no index needed)."""

    format = "ros1"

    def __init__(self, path: Path) -> None:
        self.path = path
        self.damage = Damage()
        self.warnings: list[str] = []
        self.metadata: dict[str, dict[str, str]] = {}
        self.channels: list[RawChannel] = []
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

    def _decompress(self, comp: bytes, data: bytes, cut: bool) -> bytes | None:
        try:
            if comp == b"none":
                return data
            if comp == b"bz2":
                return bz2.BZ2Decompressor().decompress(data) if cut else bz2.decompress(data)
            if comp == b"lz4":
                import lz4.frame  # type: ignore[import-untyped]

                if cut:
                    return bytes(lz4.frame.LZ4FrameDecompressor().decompress(data))
                return bytes(lz4.frame.decompress(data))
        except Exception as err:  # bz2/lz4 raise OSError, RuntimeError, ValueError ...
            self.damage.add(f"{self.path.name}: a {comp.decode('latin-1')} chunk does not "
                            f"decompress ({type(err).__name__}); its messages are lost",
                            len(data))
            return None
        self.damage.add(f"{self.path.name}: chunk compression {comp!r} is not supported", 0)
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
                                        cut=False)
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
                                            mm[hend + 4 : size], cut=True)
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


__all__ = ["Ros1ScanSource", "records"]
