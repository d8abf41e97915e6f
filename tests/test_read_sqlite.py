"""The bulk sqlite3 reader: its page parser against SQLite itself, its source against rosbags.

The truths are SQLite's own answers (``SELECT ... ORDER BY rowid`` on the same file) for the
page parser, and rosbags reading the same bag message by message
(``open_log(container="reference")``) for the source.
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest_readers import T0, log_path, robot_topics

from dsreplay.readers import natural_kind, open_log, sqlitepages
from dsreplay.readers import sqlite as sqlite_mod
from dsreplay.readers.sqlitepages import Pages, bigendian, varint, varint_len
from dsreplay.writers import TopicData, write_log

SCHEMA = ("CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, "
          "timestamp INTEGER NOT NULL, data BLOB NOT NULL)")


def _sqlite_varint(v: int) -> bytes:
    """SQLite's varint encoding, written from the file-format document."""
    v &= (1 << 64) - 1
    if v > (1 << 56) - 1:  # nine bytes: 8 x 7 bits, then 8 bits
        out = [v & 0xFF]
        v >>= 8
        for _ in range(8):
            out.append((v & 0x7F) | 0x80)
            v >>= 7
        return bytes(reversed(out))
    groups = [v & 0x7F]
    v >>= 7
    while v:
        groups.append((v & 0x7F) | 0x80)
        v >>= 7
    return bytes(reversed(groups))


def test_varints_and_integers_decode_like_the_format_says() -> None:
    rng = np.random.default_rng(1)
    values = [0, 1, 127, 128, 16383, 16384, 2**21, 2**28 - 1, 2**28, 2**35, 2**49, 2**56 - 1,
              2**56, 2**63 - 1, -1, -(2**63), *rng.integers(0, 2**62, 40).tolist()]
    enc = [_sqlite_varint(int(v)) for v in values]
    buf = np.frombuffer(b"".join(enc) + bytes(16), dtype=np.uint8)
    pos = np.cumsum([0] + [len(e) for e in enc[:-1]]).astype(np.int64)
    got, ln = varint(buf, pos)
    assert ln.tolist() == [len(e) for e in enc]
    assert got.tolist() == [int(np.int64(np.uint64(int(v) % 2**64))) for v in values]
    assert varint_len(buf, pos).tolist() == [len(e) for e in enc]
    ints = [(1, -5), (2, 300), (3, -(2**23)), (4, 2**31 - 1), (5, -(2**47)), (6, 2**62),
            (8, 0), (9, 1), (1, 127), (6, -(2**63))]
    width = {1: 1, 2: 2, 3: 3, 4: 4, 5: 6, 6: 8, 8: 0, 9: 0}  # the format's table
    raw = b"".join(v.to_bytes(width[st], "big", signed=True) if width[st] else b""
                   for st, v in ints)
    buf = np.frombuffer(raw + bytes(16), dtype=np.uint8)
    at = np.cumsum([0] + [width[st] for st, _ in ints[:-1]])
    serial = np.asarray([st for st, _ in ints], dtype=np.int64)
    assert bigendian(buf, at.astype(np.int64), serial).tolist() == [v for _s, v in ints]


def _rows_by_pages(path: Path) -> list[tuple[int, int, bytes]]:
    db = sqlite3.connect(path)
    ((root,),) = db.execute("SELECT rootpage FROM sqlite_master WHERE name='messages'")
    db.close()
    fd = os.open(path, os.O_RDONLY)
    try:
        pages = Pages(fd, int(root))
        return [(int(b.topic[i]), int(b.t[i]), pages.payload(b, i))
                for b in pages.batches() for i in range(b.t.shape[0])]
    finally:
        os.close(fd)


def messages_table(path: Path, page_size: int, topics: list[int], times: list[int]
                   ) -> list[tuple[int, int, bytes]]:
    """A rosbag2 messages table at ``path`` (pages of ``page_size``): 1500 rows, payloads from
    empty to several pages long (overflow chains), topic ids from ``topics`` and times
    ``times[k] +- i`` in turn (every integer width, as given), every 11th row deleted; the
    rows SQLite itself returns, in rowid order."""
    db = sqlite3.connect(path)
    db.execute(f"PRAGMA page_size={page_size}")
    db.execute(SCHEMA)
    rng = np.random.default_rng(page_size)
    sizes = [0, 1, 84, 200, page_size - 40, page_size, 3 * page_size + 7, 20_000]
    for i in range(1500):
        n = sizes[i % len(sizes)] if i % 7 == 0 else int(rng.integers(0, 300))
        k = i % len(times)
        ts = times[k] - i if k == 1 else times[k] + i  # the second: counting down (negative)
        db.execute("INSERT INTO messages(topic_id, timestamp, data) VALUES (?, ?, ?)",
                   (topics[i % len(topics)], ts, rng.bytes(n)))
    db.execute("DELETE FROM messages WHERE id % 11 = 0")
    db.commit()
    want = [(t, ts, bytes(d)) for t, ts, d in
            db.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY rowid")]
    db.close()
    return want


@pytest.mark.parametrize("page_size", [512, 4096, 65536])
def test_pages_return_what_sqlite_returns(tmp_path: Path, page_size: int,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """Payloads from empty to several pages long (overflow chains), topic ids and times of
    every integer width, rows deleted and re-inserted: the rows SQLite itself returns."""
    monkeypatch.setattr(sqlitepages, "BATCH_PAGES", 3)  # many batches, the worker thread
    path = tmp_path / "t.db3"
    want = messages_table(path, page_size, [0, 1, 2, 200, 40_000, -3],
                          [0, 0, 2**40, 2**62, int(T0 * 1e9), 70_000])
    assert _rows_by_pages(path) == want


@pytest.mark.parametrize("span", [0.0, 1.5, 100.0])
def test_leaves_read_whole_spans_or_run_by_run_alike(tmp_path: Path, span: float,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """A table whose leaves interleave with a timestamp index's pages (as rosbag2 writes
    it), with rows deleted and re-inserted (leaves out of file order): every batch read
    run by run (``span`` 0), in one read of its span where that is at most 1.5 or 100 times
    its pages, gives the rows SQLite returns; the span reads take one call per batch."""
    monkeypatch.setattr(sqlitepages, "BATCH_PAGES", 7)
    monkeypatch.setattr(sqlitepages, "SPAN_PAGES", span)
    path = tmp_path / "t.db3"
    db = sqlite3.connect(path)
    db.execute("PRAGMA page_size=512")
    db.execute(SCHEMA)
    db.execute("CREATE INDEX timestamp_idx ON messages (timestamp ASC)")
    rng = np.random.default_rng(11)
    for i in range(3000):
        db.execute("INSERT INTO messages(topic_id, timestamp, data) VALUES (?, ?, ?)",
                   (i % 3, 1_000 + i, rng.bytes(int(rng.integers(20, 120)))))
    db.execute("DELETE FROM messages WHERE id % 5 = 0 AND id > 1500")
    for i in range(200):  # reuse freed pages: some leaves now lie before earlier ones
        db.execute("INSERT INTO messages(topic_id, timestamp, data) VALUES (?, ?, ?)",
                   (1, 9_000 + i, rng.bytes(60)))
    db.commit()
    want = [(t, ts, bytes(d)) for t, ts, d in
            db.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY rowid")]
    db.close()
    calls = [0]
    preadv = os.preadv

    def counted(fd: int, buffers: Any, offset: int) -> int:
        calls[0] += 1
        return preadv(fd, buffers, offset)

    monkeypatch.setattr(os, "preadv", counted)
    assert _rows_by_pages(path) == want
    fd = os.open(path, os.O_RDONLY)
    try:
        ((root,),) = sqlite3.connect(path).execute(
            "SELECT rootpage FROM sqlite_master WHERE name='messages'")
        leaves = Pages(fd, int(root)).leaves
    finally:
        os.close(fd)
    runs = [leaves[a : a + 7] for a in range(0, leaves.shape[0], 7)]
    breaks = sum(int((np.diff(r) != 1).sum()) + 1 for r in runs)
    spans = sum(1 if bool((np.diff(r) > 0).all()) and int(r[-1] - r[0] + 1)
                <= span * r.shape[0] else int((np.diff(r) != 1).sum()) + 1 for r in runs)
    assert breaks > 1.5 * len(runs)  # the index's pages do interleave
    assert calls[0] == spans  # one read a batch where its span is short enough
    if span == 100.0:
        assert spans < breaks


def _containers_agree(path: Path) -> int:
    """Every topic of ``path`` through the bulk source and through rosbags: same topics,
    counts, time ranges, metadata and series (both decoders)."""
    n = 0
    with open_log(path) as bulk, open_log(path, container="reference") as ref:
        assert type(bulk._source).__name__ == "Sqlite3Source"
        assert [(t.topic, t.msgtype, t.count, t.t_start, t.t_end) for t in bulk.topics] == [
            (t.topic, t.msgtype, t.count, t.t_start, t.t_end) for t in ref.topics]
        assert bulk.metadata == ref.metadata
        for t in bulk.topics:
            kind = natural_kind(t.msgtype)
            if kind is None or t.count == 0:
                continue
            for decoder in ("auto", "reference"):
                a = bulk.read(t.topic, kind, decoder=decoder)  # type: ignore[arg-type]
                b = ref.read(t.topic, kind, decoder=decoder)  # type: ignore[arg-type]
                for name in ("columns", "frame_id", "kind", "msgtype", "text"):
                    assert getattr(a, name) == getattr(b, name), name
                np.testing.assert_array_equal(a.values, b.values)
                np.testing.assert_array_equal(a.t_ns, b.t_ns)
                assert (a.stats.messages, a.stats.samples, a.stats.unsorted_fixed,
                        a.stats.duplicates_removed) == (
                    b.stats.messages, b.stats.samples, b.stats.unsorted_fixed,
                    b.stats.duplicates_removed)
                n += 1
    return n


def _bag(tmp_path: Path, n: int = 3000, **kw: Any) -> Path:
    topics = robot_topics(n, **kw)
    rng = np.random.default_rng(5)
    t = topics[0].t[::500]
    topics.append(TopicData("/robot/note", "std_msgs/msg/String", t,
                            {"data": ["x" * int(k) for k in rng.integers(1, 30_000, len(t))]}))
    return write_log(log_path(tmp_path, "ros2-sqlite3"), topics, format="ros2-sqlite3",
                     metadata={"dsreplay.test": {"k": "v"}})


def test_bulk_source_equals_rosbags_through_pages_and_through_sql(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The page parser (small batches), the SQL slices (small slices, two threads, used
    when the table is laid out otherwise) and the ordered query for a few messages: the
    same as rosbags, long strings included."""
    path = _bag(tmp_path)
    assert _containers_agree(path) >= 6  # 3000 messages a topic: the ordered query
    monkeypatch.setattr(sqlite_mod, "FEW", 0)
    monkeypatch.setattr(sqlitepages, "BATCH_PAGES", 5)
    assert _containers_agree(path) >= 6
    monkeypatch.setattr(sqlite_mod, "table_matches", lambda sql: False)
    monkeypatch.setattr(sqlite_mod, "ROWS_PER_QUERY", 700)
    assert _containers_agree(path) >= 6


@pytest.mark.parametrize("few", [0, 20_000])
def test_unsorted_rows_with_ties_are_read_in_timestamp_order(
        tmp_path: Path, few: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """Rows inserted out of time order (ties among them) on two topics: the bulk source
    reads them again sorted (or in one ordered query), like ``ORDER BY timestamp`` (ties in
    rowid order)."""
    monkeypatch.setattr(sqlite_mod, "FEW", few)
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.LATEST)
    Msg = store.types["std_msgs/msg/Float64"]
    path = tmp_path / "u_bag"
    rng = np.random.default_rng(0)
    times = rng.integers(0, 50, 400)
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns = [w.add_connection(f"/v{k}", "std_msgs/msg/Float64", typestore=store)
                 for k in range(2)]
        for i, t in enumerate(times.tolist()):
            w.write(conns[i % 2], int(T0 * 1e9) + t,
                    store.serialize_cdr(Msg(data=float(i)), Msg.__msgtype__))
    assert _containers_agree(path) == 4
    with open_log(path) as log:
        s = log.read("/v0", "array", time_source="log")
    order = np.argsort(times[::2], kind="stable")
    first = np.concatenate(([True], np.diff(times[::2][order]) != 0))
    np.testing.assert_array_equal(s.values[:, 0], (2.0 * order)[first])


def test_counts_from_the_database_when_metadata_disagrees_or_is_absent(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """metadata.yaml counting other numbers, a lone .db3 (no metadata), a topic too sparse
    for the bounded index walk: counts and time ranges still those of the messages."""
    monkeypatch.setattr(sqlite_mod, "FEW", 0)
    path = _bag(tmp_path, 2000)
    meta = path / "metadata.yaml"
    text = meta.read_text()
    meta.write_text(text.replace("message_count: 2000", "message_count: 1999"))
    assert _containers_agree(path) >= 6
    meta.write_text(text)
    monkeypatch.setattr(sqlite_mod, "WALK_BUDGET", 0)  # every walk interrupted: one scan
    monkeypatch.setattr(sqlite_mod, "WALK_STEP", 1)
    assert _containers_agree(path) >= 6
    lone = next(path.glob("*.db3"))
    with open_log(lone) as a, open_log(path, container="reference") as ref:
        assert type(a._source).__name__ == "Sqlite3Source"
        assert [(t.topic, t.count, t.t_start, t.t_end) for t in a.topics] == [
            (t.topic, t.count, t.t_start, t.t_end) for t in ref.topics]
        np.testing.assert_array_equal(a.read("/robot/ft").values, ref.read("/robot/ft").values)


def test_a_damaged_leaf_keeps_the_messages_before_it(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """A leaf page overwritten mid-file: the page parser stops at its batch, SQL reads on
    from there and stops at the damage; what is read is the undamaged prefix, and said."""
    monkeypatch.setattr(sqlitepages, "BATCH_PAGES", 4)
    monkeypatch.setattr(sqlite_mod, "FEW", 0)
    path = write_log(log_path(tmp_path, "ros2-sqlite3"), robot_topics(20_000, extras=False),
                     format="ros2-sqlite3")
    db3 = next(path.glob("*.db3"))
    with open_log(path) as log:
        whole = log.read("/robot/ee_pose")
    con = sqlite3.connect(db3)
    ((root,),) = con.execute("SELECT rootpage FROM sqlite_master WHERE name='messages'")
    con.close()
    fd = os.open(db3, os.O_RDONLY)
    try:
        leaves = Pages(fd, int(root)).leaves
        ps = Pages(fd, int(root)).page_size
    finally:
        os.close(fd)
    data = bytearray(db3.read_bytes())
    bad = int(leaves[len(leaves) // 2])
    data[(bad - 1) * ps : bad * ps] = b"\xff" * ps
    db3.write_bytes(bytes(data))
    with open_log(path) as log:
        part = log.read("/robot/ee_pose")
        warned = " ".join(log._source.damage.notes)  # type: ignore[union-attr]
    assert 0 < part.n < whole.n
    np.testing.assert_array_equal(part.values, whole.values[: part.n])
    assert "damaged" in warned


def test_pages_refuse_what_they_do_not_expect(tmp_path: Path) -> None:
    """Another column layout is left to SQL (and still read equal to rosbags)."""
    assert sqlitepages.table_matches(SCHEMA)
    assert not sqlitepages.table_matches(SCHEMA.replace("data BLOB", "data BLOB, extra INT"))
    assert not sqlitepages.table_matches(SCHEMA.replace("topic_id INTEGER NOT NULL, ", ""))
    path = tmp_path / "x.db3"
    db = sqlite3.connect(path)
    db.execute(SCHEMA)
    db.commit()
    ((root,),) = db.execute("SELECT rootpage FROM sqlite_master WHERE name='messages'")
    db.close()
    fd = os.open(path, os.O_RDONLY)
    try:
        assert [b.t.shape for b in Pages(fd, int(root)).batches()] == [(0,)]
        with pytest.raises(sqlitepages.PagesUnusableError):
            Pages(fd, 1 << 20)
    finally:
        os.close(fd)
