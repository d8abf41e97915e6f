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
from dataclasses import dataclass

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


def strided(buf: U8Array, dtype: str) -> NDArray[np.generic]:
    """View ``buf`` as ``dtype`` values starting at every byte offset (unaligned, stride 1)."""
    item = np.dtype(dtype).itemsize
    n = int(buf.shape[0]) - item + 1
    if n <= 0:
        return np.zeros(0, dtype=dtype)
    return np.ndarray(shape=(n,), dtype=dtype, buffer=buf, strides=(1,))


@dataclass(frozen=True)
class Bulk:
    """Result of decoding one piece in bulk."""

    values: FloatArray
    stamp_ns: I64Array | None
    frame_id: str


def _uniform_size(piece: RawPiece) -> int | None:
    if piece.n == 0:
        return None
    size = piece.size
    s0 = int(size[0])
    if not bool((size == s0).all()):
        return None
    return s0


def _rows(piece: RawPiece, offset: int, width: int) -> U8Array:
    idx = piece.start[:, None] + (offset + np.arange(width, dtype=np.int64))[None, :]
    return np.asarray(piece.buf[idx], dtype=np.uint8)


def _uniform_bytes(piece: RawPiece, offset: int, width: int) -> bytes | None:
    if width == 0:
        return b""
    rows = _rows(piece, offset, width)
    if not bool((rows == rows[0]).all()):
        return None
    return bytes(rows[0].tobytes())


def _floats(piece: RawPiece, offset: int, count: int) -> FloatArray:
    view = strided(piece.buf, "<f8")
    idx = piece.start[:, None] + (offset + 8 * np.arange(count, dtype=np.int64))[None, :]
    return np.asarray(view[idx], dtype=np.float64)


def decode_fixed(piece: RawPiece, ft: FixedType, encoding: str) -> Bulk | None:
    """Decode a piece of ``ft`` messages in bulk, or ``None`` if its layout is not fixed."""
    size = _uniform_size(piece)
    if size is None or encoding not in ("cdr", "ros1"):
        return None
    cdr = encoding == "cdr"
    if cdr and size < 4:
        return None
    if cdr and _uniform_bytes(piece, 0, 2) != CDR_LE[:2]:
        return None
    stamp: I64Array | None = None
    frame_id = ""
    if ft.stamped:
        if size < 16:
            return None
        strlen = strided(piece.buf, "<u4")[piece.start + 12]
        n0 = int(strlen[0])
        if not bool((strlen == n0).all()):
            return None
        frame_len = n0 - 1 if cdr else n0
        if frame_len < 0:
            return None
        lay = layout(ft, encoding, frame_len)
        if lay.size != size:
            return None
        raw = _uniform_bytes(piece, 16, frame_len + (1 if cdr else 0))
        if raw is None or (cdr and raw[-1:] != b"\x00"):
            return None
        try:
            frame_id = raw[:frame_len].decode("utf-8")
        except UnicodeDecodeError:
            return None
        sec_dtype = "<i4" if cdr else "<u4"
        sec = strided(piece.buf, sec_dtype)[piece.start + 4].astype(np.int64)
        nsec = strided(piece.buf, "<u4")[piece.start + 8].astype(np.int64)
        stamp = sec * 1_000_000_000 + nsec
    else:
        lay = layout(ft, encoding)
        if lay.size != size:
            return None
    return Bulk(_floats(piece, lay.floats, ft.nfloat), stamp, frame_id)


# -- std_msgs scalars and Float64MultiArray -----------------------------------------------


def decode_scalar(piece: RawPiece, msgtype: str, encoding: str) -> Bulk | None:
    """std_msgs Int32 / Int64 / Float64 / Float32 in bulk."""
    spec = {
        "std_msgs/msg/Int32": ("<i4", 4),
        "std_msgs/msg/Int64": ("<i8", 8),
        "std_msgs/msg/Float64": ("<f8", 8),
        "std_msgs/msg/Float32": ("<f4", 4),
    }.get(msgtype)
    size = _uniform_size(piece)
    if spec is None or size is None or encoding not in ("cdr", "ros1"):
        return None
    dtype, width = spec
    if encoding == "cdr":
        if _uniform_bytes(piece, 0, 2) != CDR_LE[:2]:
            return None
        off = 4  # 4 is aligned for every width relative to the data start
    else:
        off = 0
    if size != off + width:
        return None
    vals = strided(piece.buf, dtype)[piece.start + off].astype(np.float64)
    return Bulk(vals[:, None], None, "")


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
    if encoding == "cdr" and _uniform_bytes(piece, 0, 2) != CDR_LE[:2]:
        return None
    lay = parse_multiarray(piece.payload(0), encoding)
    if lay is None or _uniform_bytes(piece, 0, lay.data_start) is None:
        return None
    return Bulk(_floats(piece, lay.data_start, lay.count), None, ""), lay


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
    "layout",
    "parse_multiarray",
    "split_ns",
    "strided",
]
