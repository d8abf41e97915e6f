"""The readers' fast fixed-layout decode against numpy's reference decode.

Two fast paths, each tested equal to the path it replaces:

- the compiled single pass (:func:`dsreplay.streams._kernels.fixed_records`, set by the stream
  layer through :func:`dsreplay.readers.layouts.use_record_kernel`) against numpy's passes
  (``use_record_kernel(None)``), on payloads the writers' encoder made from known values (the
  truth) and on hostile pieces where one message breaks the layout;
- the decode in the sources' reading threads (:attr:`RawPiece.decoded`, MCAP, ROS 1, sqlite3)
  against the decode on the caller's thread, and both against the per-message reference.
"""

from __future__ import annotations

import os
import sqlite3
import struct
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from conftest_readers import FORMATS, log_path, robot_topics
from test_read_sqlite import SCHEMA, messages_table
from test_read_sqlite import T0 as SQL_T0

from dsreplay.readers import ReadRequest, layouts, open_log, sqlitepages
from dsreplay.readers.layouts import FIXED_TYPES, decode_fixed, encode_fixed
from dsreplay.readers.raw import RawPiece
from dsreplay.streams._kernels import fixed_records, leaf_cells
from dsreplay.writers import write_log


@contextmanager
def kernel(on: bool) -> Iterator[None]:
    """The compiled pass set (or not) for the block, as it was after."""
    saved = list(layouts.RECORD_KERNEL)
    layouts.use_record_kernel(fixed_records if on else None)
    try:
        yield
    finally:
        layouts.RECORD_KERNEL[:] = saved


def _piece(payloads: list[bytes], gaps: list[int] | None = None) -> RawPiece:
    """The payloads in one buffer, ``gaps[i]`` bytes before payload i (irregular offsets)."""
    gaps = gaps or [0] * len(payloads)
    buf, start = bytearray(), []
    for g, p in zip(gaps, payloads, strict=True):
        buf += b"\xaa" * g
        start.append(len(buf))
        buf += p
    return RawPiece(np.arange(len(payloads), dtype=np.int64) + 10, np.frombuffer(
        bytes(buf), dtype=np.uint8), np.asarray(start, dtype=np.int64),
        np.asarray([len(p) for p in payloads], dtype=np.int64))


def _messages(msgtype: str, encoding: str, frame: str, n: int, seed: int
              ) -> tuple[list[bytes], np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    ft = FIXED_TYPES[msgtype]
    floats = rng.normal(size=(n, ft.nfloat)) * 10.0 ** rng.integers(-300, 300, (n, ft.nfloat))
    floats[0, 0] = np.nan
    floats[1, -1] = -np.inf
    floats[2, 1] = -0.0
    sec = rng.integers(0, 2**31 - 1, n) if encoding == "cdr" else rng.integers(0, 2**32 - 1, n)
    stamps = sec * 1_000_000_000 + rng.integers(0, 1_000_000_000, n)
    data, size = encode_fixed(ft, encoding, stamps, frame, floats)
    return [data[i * size:(i + 1) * size] for i in range(n)], floats, stamps


def _decode(piece: RawPiece, msgtype: str, encoding: str, on: bool,
            prealloc: bool) -> tuple[bytes, bytes | None, str] | None:
    ft = FIXED_TYPES[msgtype]
    with kernel(on):
        if prealloc:
            v = np.full((piece.n + 3, ft.nfloat), 7.0)[1:-2]
            s = np.zeros(piece.n + 2, dtype=np.int64)[1:-1] if ft.stamped else None
            b = decode_fixed(piece, ft, encoding, values_out=v, stamp_out=s)
        else:
            b = decode_fixed(piece, ft, encoding)
    if b is None:
        return None
    return (b.values.tobytes(), None if b.stamp_ns is None else b.stamp_ns.tobytes(),
            b.frame_id)


@pytest.mark.parametrize("encoding", ["cdr", "ros1"])
@pytest.mark.parametrize("msgtype", sorted(FIXED_TYPES))
@pytest.mark.parametrize("frame", ["", "a", "map", "lwr_base", "world_frame_x"])
def test_the_compiled_pass_decodes_what_the_encoder_wrote(encoding: str, msgtype: str,
                                                          frame: str) -> None:
    payloads, floats, stamps = _messages(msgtype, encoding, frame, 40, len(frame))
    ft = FIXED_TYPES[msgtype]
    for gaps in (None, [0, 3, 1, 0, 8, 5, 2, 7] * 5):  # regular and irregular offsets
        piece = _piece(payloads, gaps)
        for prealloc in (False, True):
            fast = _decode(piece, msgtype, encoding, True, prealloc)
            ref = _decode(piece, msgtype, encoding, False, prealloc)
            assert fast == ref
            assert fast is not None
            assert fast[0] == np.ascontiguousarray(floats, dtype="<f8").tobytes()
            assert fast[1] == (stamps.astype(np.int64).tobytes() if ft.stamped else None)
            assert fast[2] == (frame if ft.stamped else "")


def _hostile(kind: str, payloads: list[bytes]) -> RawPiece:
    p = [bytearray(x) for x in payloads]
    if kind == "encapsulation":
        p[5][1] = 0  # big-endian CDR
    elif kind == "frame":
        p[7][17] ^= 1  # another frame_id of the same length
    elif kind == "strlen":
        p[3][12] += 1
    elif kind == "size":
        p[9] += b"\x00"
    elif kind == "nul":
        for x in p:
            x[16 + 8] = 65  # the frame_id's NUL is not a NUL
    elif kind == "utf8":
        for x in p:
            x[16] = 0xFF
    piece = _piece([bytes(x) for x in p])
    if kind == "outside":  # the last message runs past the buffer
        piece = RawPiece(piece.log_time, piece.buf[:-3], piece.start, piece.size)
    return piece


@pytest.mark.parametrize("kind", ["encapsulation", "frame", "strlen", "size", "nul", "utf8",
                                  "outside"])
def test_a_message_that_breaks_the_layout_is_decided_by_numpy(kind: str) -> None:
    """The compiled pass declines the piece and numpy's reference says what it is: no
    decode (the caller then falls back message by message), or its error."""
    payloads, _f, _s = _messages("geometry_msgs/msg/PoseStamped", "cdr", "lwr_base", 12, 1)
    piece = _hostile(kind, payloads)
    for prealloc in (False, True):
        try:
            ref = _decode(piece, "geometry_msgs/msg/PoseStamped", "cdr", False, prealloc)
        except (IndexError, ValueError) as err:  # numpy's view of a buffer too short
            with pytest.raises(type(err)):
                _decode(piece, "geometry_msgs/msg/PoseStamped", "cdr", True, prealloc)
            continue
        assert _decode(piece, "geometry_msgs/msg/PoseStamped", "cdr", True, prealloc) == ref
        assert ref is None or kind == "outside"


def test_negative_cdr_seconds_and_large_ros1_seconds() -> None:
    ft = FIXED_TYPES["geometry_msgs/msg/WrenchStamped"]
    floats = np.arange(18.0).reshape(3, 6)
    for encoding, secs in (("cdr", [-5, -(2**31), 2**31 - 1]), ("ros1", [0, 2**31, 2**32 - 1])):
        data, size = encode_fixed(ft, encoding, np.zeros(3, dtype=np.int64), "f", floats)
        payloads = [bytearray(data[i * size:(i + 1) * size]) for i in range(3)]
        for x, sec in zip(payloads, secs, strict=True):
            struct.pack_into("<i" if sec < 0 else "<I", x, 4, sec)
            struct.pack_into("<I", x, 8, 999_999_999)
        piece = _piece([bytes(x) for x in payloads])
        fast = _decode(piece, ft.msgtype, encoding, True, False)
        assert fast == _decode(piece, ft.msgtype, encoding, False, False)
        assert fast is not None and fast[1] == np.asarray(
            [s * 1_000_000_000 + 999_999_999 for s in secs], dtype=np.int64).tobytes()


def _read(path: Path, decoder: str = "auto") -> list[tuple[bytes, bytes, bytes, object, str]]:
    with open_log(path) as log:
        out = log.read_many([ReadRequest(t.topic, decoder=decoder)  # type: ignore[arg-type]
                             for t in log.topics if not t.topic.startswith("/dsreplay/")])
    return [(s.values.tobytes(), s.t_ns.tobytes(), s.t.tobytes(), s.stats.warnings, s.frame_id)
            for s in out]


@pytest.mark.parametrize("fmt", FORMATS)
def test_decoding_in_the_reading_threads_changes_nothing(tmp_path: Path, fmt: str,
                                                         monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    path = log_path(tmp_path, fmt)
    # sqlite3: more pages than one batch (pages are parsed in a thread from the second on)
    write_log(path, robot_topics(12_000, extras=False), format=fmt)  # type: ignore[arg-type]
    with open_log(path) as log:
        assert getattr(log._source, "decodes", False)  # this format decodes in its threads
    seen: list[bool] = []  # per decode: on the caller's thread
    real = layouts.decode_fixed

    def spy(piece: RawPiece, *a: object, **k: object) -> object:
        seen.append(threading.current_thread() is threading.main_thread())
        return real(piece, *a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr("dsreplay.readers.log.decode_fixed", spy)
    with kernel(True):
        threaded = _read(path)
    assert seen and not any(seen)  # every piece decoded in a reading thread, none again here
    with kernel(False):
        threaded_numpy = _read(path)
    monkeypatch.setattr(type(open_log(path)._source), "decodes", False)
    seen.clear()
    with kernel(True):
        caller = _read(path)
    assert seen and all(seen)
    reference = _read(path, "reference")
    assert threaded == threaded_numpy == caller
    for (v, t_ns, t, _w, frame), (rv, rt_ns, rt, _rw, rframe) in zip(threaded, reference,
                                                                     strict=True):
        assert (v, t_ns, t, frame) == (rv, rt_ns, rt, rframe)


@pytest.mark.parametrize("bad", [None, np.nan, np.inf, -np.inf])
def test_the_compiled_pass_says_whether_every_value_is_finite(bad: float | None) -> None:
    _p, floats, _s = _messages("geometry_msgs/msg/PoseStamped", "cdr", "map", 30, 2)
    finite = np.where(np.isfinite(floats), floats, 1.5)
    if bad is not None:
        finite[17, 4] = bad
    ft = FIXED_TYPES["geometry_msgs/msg/PoseStamped"]
    data, size = encode_fixed(ft, "cdr", np.arange(30), "map", finite)
    piece = _piece([data[i * size:(i + 1) * size] for i in range(30)])
    with kernel(True):
        b = decode_fixed(piece, ft, "cdr")
    assert b is not None and b.finite is (bad is None)
    assert b.values.tobytes() == finite.tobytes()


def test_a_non_finite_value_is_dropped_alike(tmp_path: Path) -> None:
    """The read skips its finiteness pass only where the decoders found every value finite:
    a NaN in one message is dropped as numpy's pass drops it."""
    topics = robot_topics(3000, extras=False, twist=False)
    topics[0].fields["position"][1234, 1] = np.nan
    topics[1].fields["torque"][77, 2] = np.inf
    path = tmp_path / "nan.mcap"
    write_log(path, topics, format="mcap")
    with kernel(True):
        fast = _read(path)
    with kernel(False):
        ref = _read(path)
    assert fast == ref
    with open_log(path) as log:
        pose = log.read("/robot/ee_pose")
    assert pose.stats.nonfinite_dropped == 1 and pose.n == 2999


TOOK: list[int] = []
"""What the compiled leaf parse returned, call by call (1: it parsed the batch)."""


def _counted(*args: object) -> int:
    got = int(leaf_cells(*args))
    TOOK.append(got)
    return got


@contextmanager
def cells(on: bool) -> Iterator[None]:
    """The compiled sqlite3 leaf parse set (or not) for the block."""
    saved = list(sqlitepages.CELL_KERNEL)
    sqlitepages.use_cell_kernel(_counted if on else None)
    TOOK.clear()
    try:
        yield
    finally:
        sqlitepages.CELL_KERNEL[:] = saved


def _batches(path: Path) -> list[tuple[object, ...]]:
    db = sqlite3.connect(path)
    ((root,),) = db.execute("SELECT rootpage FROM sqlite_master WHERE name='messages'")
    db.close()
    fd = os.open(path, os.O_RDONLY)
    try:
        pages = sqlitepages.Pages(fd, int(root))
        return [(b.first_rowid, b.last_rowid, *(x.tobytes() for x in (
            b.topic, b.t, b.start, b.size, b.full, b.overflow, b.first)),
            [pages.payload(b, i) for i in range(b.t.shape[0])]) for b in pages.batches()]
    finally:
        os.close(fd)


@pytest.mark.parametrize("page_size", [512, 4096, 65536])
def test_the_compiled_leaf_parse_is_numpys(tmp_path: Path, page_size: int,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """test_read_sqlite's table (payloads from empty to overflow chains, topic ids and
    times of every integer width, deleted rows): the compiled pass gives numpy's batches,
    and the rows SQLite itself returns."""
    monkeypatch.setattr(sqlitepages, "BATCH_PAGES", 3)
    path = tmp_path / "t.db3"
    want = messages_table(path, page_size, [0, 1, 2, 200, 40_000, -3, 2**40, -(2**50)],
                          [0, 0, 2**40, 2**62, int(SQL_T0 * 1e9), 70_000, -(2**62)])
    with cells(True):
        fast = _batches(path)
        assert TOOK and all(x == 1 for x in TOOK)  # every batch parsed by the kernel
    with cells(False):
        ref = _batches(path)
    assert fast == ref
    got = [(t, ts, p) for b in fast for t, ts, p in zip(
        np.frombuffer(b[2], np.int64).tolist(), np.frombuffer(b[3], np.int64).tolist(), b[9],
        strict=True)]
    assert got == want


def test_a_leaf_the_compiled_parse_declines_is_numpys_to_refuse(tmp_path: Path) -> None:
    """A record with another column count: numpy's parse names the damage, as before."""
    path = tmp_path / "x.db3"
    db = sqlite3.connect(path)
    db.execute(SCHEMA.replace("data BLOB", "data"))  # the blob column may hold any type
    for i in range(50):
        db.execute("INSERT INTO messages(topic_id, timestamp, data) VALUES (?, ?, ?)",
                   (1, i, 3.5 if i == 20 else b"abc"))
    db.commit()
    db.close()
    for on in (True, False):
        with cells(on), pytest.raises(sqlitepages.PagesUnusableError, match="blob"):
            _batches(path)
        assert len(TOOK) == int(on) and not any(TOOK)  # declined, then numpy refused


def test_the_compiled_varint_is_sqlitepages_varint() -> None:
    """Every length 1-9 (the ninth byte whole), also at the very end of the buffer, against
    numpy's :func:`dsreplay.readers.sqlitepages.varint` (the format's own reading)."""
    from dsreplay.streams._kernels import _varint as one  # numba's dispatcher here
    rng = np.random.default_rng(5)
    raw = bytearray()
    for n in [*range(1, 10), *rng.integers(1, 10, 200).tolist()]:
        raw += bytes(int(x) | 0x80 for x in rng.integers(0, 256, n - 1))
        raw.append(int(rng.integers(0, 256)) & (0xFF if n == 9 else 0x7F))
    buf = np.frombuffer(bytes(raw), dtype=np.uint8)
    pos = np.arange(buf.shape[0] - 9, dtype=np.int64)
    val, ln = sqlitepages.varint(np.concatenate([buf, np.zeros(16, np.uint8)]), pos)
    for p in range(buf.shape[0]):
        got = one(buf, p)
        if p < pos.shape[0]:
            assert got == (int(val[p]), int(ln[p]))
        elif got[1]:  # near the end: read wholly inside the buffer, or not at all
            assert p + got[1] <= buf.shape[0]
