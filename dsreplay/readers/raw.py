"""Container-level access: channels and raw (still serialized) message payloads.

Every container backend (MCAP, rosbags ROS 1 / ROS 2, ROS 1 recovery scan) exposes the same
:class:`RawSource` interface, so decoding is written once. Payloads come in
:class:`RawPiece` batches that reference one backing buffer, which lets fixed-layout messages
be decoded in bulk with numpy instead of one Python object per message.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

U8Array = NDArray[np.uint8]
I64Array = NDArray[np.int64]


@dataclass
class RawChannel:
    """One channel (connection) of a container.

    Attributes:
        key: id unique within the source.
        topic: topic name.
        msgtype: normalised message type (``pkg/msg/Type``).
        encoding: message serialization (``cdr``, ``ros1``, ``json``, ...).
        schema_encoding: ``ros2msg``, ``ros2idl``, ``ros1msg``, ``jsonschema`` or ``""``.
        schema: message definition text (``""`` if the log embeds none).
        count: messages stored.
        t_start_ns, t_end_ns: first/last log time, ``None`` when ``count == 0``.
    """

    key: int
    topic: str
    msgtype: str
    encoding: str
    schema_encoding: str = ""
    schema: str = ""
    count: int = 0
    t_start_ns: int | None = None
    t_end_ns: int | None = None


@dataclass(frozen=True)
class RawPiece:
    """A batch of raw messages of one channel sharing one backing buffer.

    Attributes:
        log_time: (n,) log (receive) times [ns].
        buf: backing bytes as uint8.
        start: (n,) payload offsets into ``buf``.
        size: (n,) payload lengths.
        decoded: what a :data:`Decoders` function made of the piece in the reading thread
            that located it (``None``: not decoded, or it did not decode there).
    """

    log_time: I64Array
    buf: U8Array
    start: I64Array
    size: I64Array
    decoded: Any = field(default=None, compare=False)

    @property
    def n(self) -> int:
        """Number of messages."""
        return int(self.log_time.shape[0])

    def payload(self, i: int) -> bytes:
        """Payload ``i`` as bytes."""
        s = int(self.start[i])
        return self.buf[s : s + int(self.size[i])].tobytes()

    @staticmethod
    def from_payloads(times: Sequence[int], payloads: Sequence[bytes]) -> RawPiece:
        """Pack separate payloads into one piece."""
        sizes = np.fromiter((len(p) for p in payloads), dtype=np.int64, count=len(payloads))
        start = np.zeros(len(payloads), dtype=np.int64)
        if len(payloads) > 1:
            np.cumsum(sizes[:-1], out=start[1:])
        buf = np.frombuffer(b"".join(payloads), dtype=np.uint8)
        return RawPiece(np.asarray(times, dtype=np.int64), buf, start, sizes)


@dataclass
class Damage:
    """File-level damage found while reading: truncation, corrupt records."""

    bytes_lost: int = 0
    messages_lost: dict[int, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def add(self, note: str, nbytes: int = 0) -> None:
        """Record a problem (deduplicated)."""
        self.bytes_lost += max(0, nbytes)
        if note not in self.notes:
            self.notes.append(note)


class SourceState:
    """What every container backend starts with: its path, no damage, warnings, metadata
    or channels yet (the attributes :class:`RawSource` names)."""

    format = ""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.damage = Damage()
        self.warnings: list[str] = []
        self.metadata: dict[str, dict[str, str]] = {}
        self.channels: list[RawChannel] = []


class RawSource(Protocol):
    """What a container backend provides."""

    format: str
    channels: list[RawChannel]
    metadata: dict[str, dict[str, str]]
    warnings: list[str]
    damage: Damage

    def pieces(self, keys: Collection[int]) -> Iterator[tuple[int, RawPiece]]:
        """Raw messages of the channels ``keys``, in storage order, as (key, piece)."""
        ...

    def close(self) -> None:
        """Release files."""
        ...


Decoders = Mapping[int, Callable[["RawPiece"], Any]]
"""Per channel key, a decoder a source with reading threads may run on each piece there
(:attr:`RawPiece.decoded`), while its buffer is still in that core's cache: pure, and safe
to run in any thread."""


def decoded_in_thread(decode: Callable[[RawPiece], Any] | None, piece: RawPiece) -> RawPiece:
    """``piece`` with what ``decode`` made of it (``piece`` itself without a decoder, or
    where the decoder raises: the caller's own pass then decodes it, and reports the
    error)."""
    if decode is None:
        return piece
    try:
        got = decode(piece)
    except Exception:  # the caller decodes it again and reports what it finds
        return piece
    return RawPiece(piece.log_time, piece.buf, piece.start, piece.size, got)


PIECE_SIZE = 65536
"""Messages per piece for backends that deliver one message at a time."""


class PieceCollector:
    """Accumulates per-channel (time, payload) pairs and emits full pieces."""

    def __init__(self, limit: int = PIECE_SIZE) -> None:
        self.limit = limit
        self.times: dict[int, list[int]] = {}
        self.data: dict[int, list[bytes]] = {}

    def add(self, key: int, t: int, payload: bytes) -> RawPiece | None:
        """Add one message; returns a full piece when ``limit`` is reached."""
        ts = self.times.setdefault(key, [])
        ds = self.data.setdefault(key, [])
        ts.append(t)
        ds.append(payload)
        if len(ts) >= self.limit:
            piece = RawPiece.from_payloads(ts, ds)
            self.times[key] = []
            self.data[key] = []
            return piece
        return None

    def flush(self) -> Iterator[tuple[int, RawPiece]]:
        """Emit what is left, in key order."""
        for key in sorted(self.times):
            if self.times[key]:
                yield key, RawPiece.from_payloads(self.times[key], self.data[key])
        self.times.clear()
        self.data.clear()
