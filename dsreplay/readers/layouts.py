"""Fixed-layout messages: bulk decoding (and encoding) with numpy, no Python loop per message.

A ``geometry_msgs/PoseStamped`` whose ``frame_id`` has the same length in every message of a
topic always serializes to the same number of bytes, with every field at a fixed offset:

CDR (ROS 2, little endian)::

    0  encapsulation 00 01 00 00      (CDR_LE; anything else -> reference decoder)
    4  header.stamp.sec      int32
    8  header.stamp.nanosec  uint32
    12 frame_id length       uint32   (bytes + 1 for the NUL)
    16 frame_id bytes, NUL, zero padding up to 4 + align8(12 + length)
    .. float64 fields (pose: 7, twist/wrench: 6); alignment is relative to byte 4

ROS 1::

    0  header.seq uint32, 4 stamp.secs uint32, 8 stamp.nsecs uint32,
    12 frame_id length uint32 (no NUL), 16 frame_id bytes, then the float64 fields packed.

Payloads of a topic are checked to have one length, the expected encapsulation, one
``frame_id`` and the layout's length before being viewed through unaligned strided views;
any mismatch makes the caller fall back to the rosbags reference decoder for that batch.
``std_msgs/Float64MultiArray`` (constant layout prefix), ``Int32`` and ``Float64`` are handled
the same way. The same layouts encode messages in bulk for :mod:`dsreplay.writers`.
"""

from __future__ import annotations

import struct
import sys
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.readers.model import POSE_COLUMNS, TWIST_COLUMNS, WRENCH_COLUMNS, Kind
from dsreplay.readers.raw import RawPiece

FloatArray = NDArray[np.float64]
I64Array = NDArray[np.int64]
U8Array = NDArray[np.uint8]

CDR_LE = b"\x00\x01\x00\x00"


@dataclass(frozen=True)
class FixedType:
    """A message type whose serialization is fixed once its frame_id length is known."""

    msgtype: str
    stamped: bool
    nfloat: int
    kind: Kind
    columns: tuple[str, ...]


FIXED_TYPES: dict[str, FixedType] = {
    t.msgtype: t
    for t in (
        FixedType("geometry_msgs/msg/PoseStamped", True, 7, "pose", POSE_COLUMNS),
        FixedType("geometry_msgs/msg/Pose", False, 7, "pose", POSE_COLUMNS),
        FixedType("geometry_msgs/msg/TwistStamped", True, 6, "twist", TWIST_COLUMNS),
        FixedType("geometry_msgs/msg/Twist", False, 6, "twist", TWIST_COLUMNS),
        FixedType("geometry_msgs/msg/WrenchStamped", True, 6, "wrench", WRENCH_COLUMNS),
        FixedType("geometry_msgs/msg/Wrench", False, 6, "wrench", WRENCH_COLUMNS),
    )
}


@dataclass(frozen=True)
class Layout:
    """Byte offsets of one fixed message layout."""

    size: int
    floats: int
    nfloat: int
    frame_len: int = 0
    stamped: bool = False
    cdr: bool = True

    @property
    def frame(self) -> int:
        """Offset of the frame_id bytes."""
        return 16


def _align8_cdr(pos: int) -> int:
    """Align absolute offset ``pos`` to 8 relative to the CDR data start at byte 4."""
    rel = pos - 4
    return 4 + ((rel + 7) & ~7)


def layout(ft: FixedType, encoding: str, frame_len: int = 0) -> Layout:
    """The layout of ``ft`` for ``encoding`` (``cdr`` or ``ros1``) and a frame_id length."""
    cdr = encoding == "cdr"
    if ft.stamped:
        floats = _align8_cdr(16 + frame_len + 1) if cdr else 16 + frame_len
    else:
        floats = 4 if cdr else 0
    return Layout(floats + 8 * ft.nfloat, floats, ft.nfloat, frame_len, ft.stamped, cdr)


def strided(buf: U8Array, dtype: str | np.dtype[Any]) -> NDArray[Any]:
    """View ``buf`` as ``dtype`` items starting at every byte offset (unaligned, stride 1).

    Indexing the view with payload offsets gathers one whole item (e.g. a full message
    record of a structured dtype) per offset in a single numpy operation.
    """
    dt = np.dtype(dtype)
    n = int(buf.shape[0]) - dt.itemsize + 1
    if n <= 0:
        return np.zeros(0, dtype=dt)
    return np.ndarray(shape=(n,), dtype=dt, buffer=buf, strides=(1,))


@dataclass(frozen=True)
class Bulk:
    """Result of decoding one piece in bulk (``finite``: whether every value is finite, when
    the decoder found out on the way; ``None``: not known)."""

    values: FloatArray
    stamp_ns: I64Array | None
    frame_id: str
    finite: bool | None = None


def _uniform_size(piece: RawPiece) -> int | None:
    if piece.n == 0:
        return None
    size = piece.size
    s0 = int(size[0])
    if not bool((size == s0).all()):
        return None
    return s0


@lru_cache(maxsize=256)
def record_dtype(ft: FixedType, encoding: str, frame_len: int) -> np.dtype[Any]:
    """Structured dtype of one whole message of ``ft`` (the layout above)."""
    lay = layout(ft, encoding, frame_len)
    cdr = encoding == "cdr"
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []

    def add(name: str, fmt: Any, off: int) -> None:
        names.append(name)
        formats.append(fmt)
        offsets.append(off)

    if cdr:
        add("enc", "<u2", 0)
    if ft.stamped:
        add("sec", "<i4" if cdr else "<u4", 4)
        add("nsec", "<u4", 8)
        add("strlen", "<u4", 12)
        width = frame_len + (1 if cdr else 0)
        if width:
            add("frame", ("u1", (width,)), 16)
        # bytes 12 .. 16 + width (strlen, frame_id, NUL) as few whole words: a topic's
        # messages must agree on all of them, compared a word at a time
        at, end = 12, 16 + width
        while at < end:
            w = next(k for k in (8, 4, 2, 1) if k <= end - at)
            add(f"k{at}", f"<u{w}", at)
            at += w
    add("f", ("<f8", (ft.nfloat,)), lay.floats)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                     "itemsize": lay.size})


_CDR_LE_U16 = 0x0100  # bytes 00 01 read as little-endian uint16


def gather_records(buf: U8Array, start: I64Array, dt: np.dtype[Any]) -> NDArray[Any]:
    """Records of structured dtype ``dt`` beginning at byte offsets ``start`` of ``buf``.

    Evenly spaced records (one topic interleaved regularly with others) are returned as a
    zero-copy strided view; otherwise each record is gathered as one opaque ``void`` item
    (a memcpy per record; numpy gathers structured items field by field, 5x slower) and
    the result reinterpreted as ``dt``.
    """
    n = int(start.shape[0])
    size = dt.itemsize
    if n > 1:
        step = np.diff(start)
        s0 = int(step[0])
        if s0 >= size and bool((step == s0).all()):
            return np.ndarray(shape=(n,), dtype=dt, buffer=buf, offset=int(start[0]),
                              strides=(s0,))
    raw = np.ascontiguousarray(strided(buf, np.dtype((np.void, size)))[start])
    return raw.view(dt)


def _records(piece: RawPiece, dt: np.dtype[Any]) -> NDArray[Any]:
    return gather_records(piece.buf, piece.start, dt)


RecordKernel = Callable[..., int]
"""A compiled single pass doing :func:`decode_fixed`'s checks and copies (the signature of
:func:`dsreplay.streams._kernels.fixed_records`)."""

RECORD_KERNEL: list[RecordKernel] = []
"""The kernel :func:`decode_fixed` runs first, if one is set (:func:`use_record_kernel`)."""


def use_record_kernel(kernel: RecordKernel | None) -> None:
    """Let :func:`decode_fixed` decode with ``kernel`` (one compiled pass over the messages,
    in place of numpy's seven; a piece it does not take is decoded by numpy as before), or
    with numpy alone (``None``: the reference). The readers compile nothing themselves: the
    stream layer, whose kernels are compiled, sets it (:mod:`dsreplay.streams.load`)."""
    RECORD_KERNEL[:] = [] if kernel is None else [kernel]


_LITTLE = sys.byteorder == "little"
"""The kernel copies the float fields as bytes: little-endian hosts only."""


def _frame_text(raw: bytes, frame_len: int, cdr: bool) -> str | None:
    """The header's frame_id from its ``frame_len`` bytes (CDR: followed by its NUL, which
    ``raw`` holds), or None where they are no UTF-8 string so terminated."""
    if cdr and raw[-1:] != b"\x00":
        return None
    try:
        return raw[:frame_len].decode("utf-8")
    except UnicodeDecodeError:
        return None


def _decode_compiled(piece: RawPiece, ft: FixedType, cdr: bool, frame_len: int, size: int,
                     values_out: FloatArray | None, stamp_out: I64Array | None
                     ) -> Bulk | None:
    """:func:`decode_fixed` by :data:`RECORD_KERNEL` (``None``: numpy decides)."""
    first = piece.payload(0)
    frame_id = ""
    if ft.stamped and (frame_len or cdr):
        found = _frame_text(bytes(first[16 : 16 + frame_len + (1 if cdr else 0)]),
                            frame_len, cdr)
        if found is None:
            return None
        frame_id = found
    n = piece.n
    values = np.empty((n, ft.nfloat)) if values_out is None else values_out
    stamps = (np.empty(n, dtype=np.int64) if stamp_out is None else stamp_out) if ft.stamped \
        else np.empty(0, dtype=np.int64)
    if not (values.flags.c_contiguous and stamps.flags.c_contiguous
            and values.dtype == np.float64 and stamps.dtype == np.int64):
        return None
    lay = layout(ft, "cdr" if cdr else "ros1", frame_len)
    hi = 16 + frame_len + (1 if cdr else 0) if ft.stamped else 0
    ok = int(RECORD_KERNEL[0](np.ascontiguousarray(piece.buf), piece.start, piece.size, size,
                              12 if ft.stamped else 0, hi, cdr, ft.stamped, lay.floats,
                              values.view(np.uint8), stamps))
    if not ok:
        return None
    return Bulk(values, stamps if ft.stamped else None, frame_id, ok == 1)


def decode_fixed(piece: RawPiece, ft: FixedType, encoding: str, *,
                 values_out: FloatArray | None = None, stamp_out: I64Array | None = None
                 ) -> Bulk | None:
    """Decode a piece of ``ft`` messages in bulk, or ``None`` if its layout is not fixed.

    ``values_out`` ((n, nfloat)) and ``stamp_out`` ((n,)) receive the values and stamps
    (slices of a caller's preallocated arrays: no intermediate copy); where the piece does
    not decode their content is undefined. With a :data:`RECORD_KERNEL` set, that pass
    decodes; numpy (the reference, tests/test_read_kernel.py holds the two equal) where it
    does not take the piece.
    """
    size = _uniform_size(piece) if not RECORD_KERNEL else (int(piece.size[0]) if piece.n
                                                           else None)
    if size is None or encoding not in ("cdr", "ros1"):
        return None
    cdr = encoding == "cdr"
    frame_len = 0
    n0 = 0
    if ft.stamped:
        if size < 16:
            return None
        first = piece.payload(0)
        (n0,) = struct.unpack_from("<I", first, 12)
        frame_len = n0 - 1 if cdr else n0
        if frame_len < 0:
            return None
    if layout(ft, encoding, frame_len).size != size:
        return None
    if RECORD_KERNEL and _LITTLE:
        got = _decode_compiled(piece, ft, cdr, frame_len, size, values_out, stamp_out)
        if got is not None:
            return got
        if _uniform_size(piece) is None:
            return None
    return _decode_numpy(piece, ft, encoding, cdr, frame_len, n0, values_out, stamp_out)


def _decode_numpy(piece: RawPiece, ft: FixedType, encoding: str, cdr: bool, frame_len: int,
                  n0: int, values_out: FloatArray | None, stamp_out: I64Array | None
                  ) -> Bulk | None:
    """:func:`decode_fixed` by numpy's passes (the reference)."""
    rec = _records(piece, record_dtype(ft, encoding, frame_len))
    if cdr and not bool((rec["enc"] == _CDR_LE_U16).all()):
        return None
    stamp: I64Array | None = None
    frame_id = ""
    if ft.stamped:
        for name in rec.dtype.names or ():
            if name[0] == "k":
                col = rec[name]
                if not bool((col == col[0]).all()):
                    return None
        if int(rec["strlen"][0]) != n0:
            return None
        if frame_len or cdr:
            found = _frame_text(rec["frame"][0].tobytes(), frame_len, cdr)
            if found is None:
                return None
            frame_id = found
        if stamp_out is None:
            stamp_out = np.empty(piece.n, dtype=np.int64)
        np.multiply(rec["sec"], np.int64(1_000_000_000), out=stamp_out)
        np.add(stamp_out, rec["nsec"], out=stamp_out)
        stamp = stamp_out
    if values_out is None:
        return Bulk(np.array(rec["f"], dtype=np.float64), stamp, frame_id)
    values_out[...] = rec["f"]
    return Bulk(values_out, stamp, frame_id)


# -- std_msgs scalars and Float64MultiArray -----------------------------------------------

_SCALARS = {
    "std_msgs/msg/Int32": ("<i4", 4),
    "std_msgs/msg/Int64": ("<i8", 8),
    "std_msgs/msg/Float64": ("<f8", 8),
    "std_msgs/msg/Float32": ("<f4", 4),
}


def decode_scalar(piece: RawPiece, msgtype: str, encoding: str) -> Bulk | None:
    """std_msgs Int32 / Int64 / Float64 / Float32 in bulk."""
    spec = _SCALARS.get(msgtype)
    size = _uniform_size(piece)
    if spec is None or size is None or encoding not in ("cdr", "ros1"):
        return None
    fmt, width = spec
    cdr = encoding == "cdr"
    off = 4 if cdr else 0  # 4 is aligned for every width relative to the CDR data start
    if size != off + width:
        return None
    names, formats, offsets = ["v"], [fmt], [off]
    if cdr:
        names, formats, offsets = ["enc", "v"], ["<u2", fmt], [0, off]
    rec = _records(piece, np.dtype({"names": names, "formats": formats, "offsets": offsets,
                                    "itemsize": size}))
    if cdr and not bool((rec["enc"] == _CDR_LE_U16).all()):
        return None
    return Bulk(rec["v"].astype(np.float64)[:, None], None, "")


@dataclass(frozen=True)
class ArrayLayout:
    """Where the data of a Float64MultiArray sits, from its first payload."""

    data_start: int
    count: int
    labels: tuple[str, ...]


def parse_multiarray(payload: bytes, encoding: str) -> ArrayLayout | None:
    """Parse the layout prefix of one Float64MultiArray payload."""
    cdr = encoding == "cdr"
    base = 4 if cdr else 0
    pos = base
    labels: list[str] = []

    def align(p: int, a: int) -> int:
        if not cdr:
            return p
        rel = p - base
        return base + ((rel + a - 1) & ~(a - 1))

    try:
        (ndim,) = struct.unpack_from("<I", payload, pos)
        pos += 4
        if ndim > 64:
            return None
        for _ in range(ndim):
            pos = align(pos, 4)
            (slen,) = struct.unpack_from("<I", payload, pos)
            pos += 4
            raw = payload[pos : pos + slen]
            if len(raw) != slen:
                return None
            labels.append(raw.rstrip(b"\x00").decode("utf-8"))
            pos += slen
            pos = align(pos, 4)
            pos += 8  # size, stride
        pos = align(pos, 4)
        pos += 4  # data_offset
        pos = align(pos, 4)
        (count,) = struct.unpack_from("<I", payload, pos)
        pos += 4
        if count:
            pos = align(pos, 8)
    except (struct.error, UnicodeDecodeError):
        return None
    if pos + 8 * count != len(payload):
        return None
    return ArrayLayout(pos, int(count), tuple(labels))


def decode_multiarray(piece: RawPiece, encoding: str) -> tuple[Bulk, ArrayLayout] | None:
    """Float64MultiArray in bulk when every payload shares one layout prefix."""
    size = _uniform_size(piece)
    if size is None or encoding not in ("cdr", "ros1"):
        return None
    first = piece.payload(0)
    if encoding == "cdr" and first[:2] != CDR_LE[:2]:
        return None
    lay = parse_multiarray(first, encoding)
    if lay is None:
        return None
    names: list[str] = ["pre"] if lay.data_start else []
    formats: list[Any] = [("u1", (lay.data_start,))] if lay.data_start else []
    offsets: list[int] = [0] if lay.data_start else []
    names.append("f")
    formats.append(("<f8", (lay.count,)))
    offsets.append(lay.data_start)
    rec = _records(piece, np.dtype({"names": names, "formats": formats, "offsets": offsets,
                                    "itemsize": size}))
    if lay.data_start:
        pre = rec["pre"]
        if not bool((pre == np.frombuffer(first[: lay.data_start], dtype=np.uint8)).all()):
            return None
    values = np.array(rec["f"], dtype=np.float64).reshape(piece.n, lay.count)
    return Bulk(values, None, ""), lay


# -- encoding (writers) --------------------------------------------------------------------


def split_ns(t_ns: I64Array) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(sec, nanosec) of nanosecond stamps (floor division, nanosec in [0, 1e9))."""
    sec, nsec = np.divmod(np.asarray(t_ns, dtype=np.int64), 1_000_000_000)
    return sec, nsec


def encode_fixed(ft: FixedType, encoding: str, stamp_ns: I64Array, frame_id: str,
                 floats: FloatArray, *, seq: I64Array | None = None) -> tuple[bytes, int]:
    """Serialize N messages of ``ft``; returns the concatenated payloads and their length."""
    frame = frame_id.encode("utf-8")
    lay = layout(ft, encoding, len(frame))
    n = int(floats.shape[0])
    out = np.zeros((n, lay.size), dtype=np.uint8)
    cdr = encoding == "cdr"
    if cdr:
        out[:, 0:4] = np.frombuffer(CDR_LE, dtype=np.uint8)
    if ft.stamped:
        sec, nsec = split_ns(stamp_ns)
        sec_dtype = "<i4" if cdr else "<u4"
        if not cdr:
            s = np.zeros(n, dtype=np.int64) if seq is None else np.asarray(seq, dtype=np.int64)
            out[:, 0:4] = s.astype("<u4").view(np.uint8).reshape(n, 4)
        out[:, 4:8] = sec.astype(sec_dtype).view(np.uint8).reshape(n, 4)
        out[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
        strlen = len(frame) + (1 if cdr else 0)
        out[:, 12:16] = np.frombuffer(struct.pack("<I", strlen), dtype=np.uint8)
        if frame:
            out[:, 16 : 16 + len(frame)] = np.frombuffer(frame, dtype=np.uint8)
    f = np.ascontiguousarray(floats, dtype="<f8").view(np.uint8).reshape(n, 8 * ft.nfloat)
    out[:, lay.floats :] = f
    return out.tobytes(), lay.size


def encode_multiarray(encoding: str, data: FloatArray, label: str = "") -> tuple[bytes, int]:
    """Serialize N Float64MultiArray messages (one dimension labelled ``label`` if given)."""
    n, k = int(data.shape[0]), int(data.shape[1])
    cdr = encoding == "cdr"
    head = bytearray(CDR_LE if cdr else b"")
    base = 4 if cdr else 0

    def pad(a: int) -> None:
        if cdr:
            while (len(head) - base) % a:
                head.append(0)

    if label:
        head += struct.pack("<I", 1)
        raw = label.encode("utf-8")
        head += struct.pack("<I", len(raw) + (1 if cdr else 0)) + raw + (b"\x00" if cdr else b"")
        pad(4)
        head += struct.pack("<II", k, k)
    else:
        head += struct.pack("<I", 0)
    pad(4)
    head += struct.pack("<I", 0)  # data_offset
    head += struct.pack("<I", k)
    if k:
        pad(8)  # an empty sequence is not aligned
    size = len(head) + 8 * k
    out = np.zeros((n, size), dtype=np.uint8)
    out[:, : len(head)] = np.frombuffer(bytes(head), dtype=np.uint8)
    out[:, len(head) :] = np.ascontiguousarray(data, dtype="<f8").view(np.uint8).reshape(n, 8 * k)
    return out.tobytes(), size


def encode_int32(encoding: str, data: NDArray[np.int64]) -> tuple[bytes, int]:
    """Serialize N std_msgs/Int32 messages."""
    n = int(data.shape[0])
    vals = np.asarray(data).astype("<i4").view(np.uint8).reshape(n, 4)
    if encoding != "cdr":
        return vals.tobytes(), 4
    out = np.zeros((n, 8), dtype=np.uint8)
    out[:, :4] = np.frombuffer(CDR_LE, dtype=np.uint8)
    out[:, 4:] = vals
    return out.tobytes(), 8


__all__ = [
    "CDR_LE",
    "FIXED_TYPES",
    "ArrayLayout",
    "Bulk",
    "FixedType",
    "Layout",
    "decode_fixed",
    "decode_multiarray",
    "decode_scalar",
    "encode_fixed",
    "encode_int32",
    "encode_multiarray",
    "gather_records",
    "layout",
    "parse_multiarray",
    "split_ns",
    "strided",
]
