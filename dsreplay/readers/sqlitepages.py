"""The messages table of a rosbag2 sqlite3 file read from its pages with numpy.

SQLite's own aggregates cost about 0.6 us a row (an hour of 500 Hz pose + wrench: 2.4 s of
CPU before any decoding), a Python object per row more. The table is a B-tree
(https://www.sqlite.org/fileformat2.html): interior pages list their children in rowid order,
leaf pages hold cells ``varint payload size, varint rowid, record`` and a record is
``varint header size, varint serial types, values``. rosbag2 declares
``messages(id INTEGER PRIMARY KEY, topic_id INTEGER, timestamp INTEGER, data BLOB)``, so a
record is (NULL: the rowid, a big-endian integer, another, a blob). This module walks the
interior pages, reads the leaves in batches with ``preadv`` into one array and decodes the
varints of every cell of a batch at once, so the payloads of a topic are located without a
loop per message, in rowid order, exactly the rows SQLite itself would return (the main file
only, as with ``immutable=1``: rosbags reads bags the same way).

Anything it does not expect (another table layout, a page of the wrong type, a cell running
past its page, a record with other columns, a file shorter than its pages) raises
:class:`PagesUnusableError`; the caller reads on with SQL from the last row delivered. Payloads
larger than a page (overflow chains) are followed one cell at a time.
"""

from __future__ import annotations

import itertools
import os
import re
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from dsreplay.readers.layouts import strided

I64 = NDArray[np.int64]
U8 = NDArray[np.uint8]
T = TypeVar("T")

BATCH_PAGES = 512
"""Leaf pages per batch (2 MiB of 4 KiB pages): a batch's cells stay in the caches through
the numpy passes over them (an hour's bag: 8 MiB batches took 0.65 s of CPU to parse and
1.04 s to read, 2 MiB ones 0.55 and 0.81 s; 1 MiB ones more again, for the calls)."""

SPAN_PAGES = 1.5
"""A batch's leaves are read in one call with the pages between them (the timestamp index's
leaves interleave with the table's as both trees grow: an hour's bag has a break every 5
leaves, 17 k reads of 44 KiB) when their span is at most this many times their number."""

_TABLE = re.compile(
    r"^\s*CREATE\s+TABLE\s+\"?messages\"?\s*\(\s*id\s+INTEGER\s+PRIMARY\s+KEY\s*,\s*"
    r"topic_id\s+INTEGER(\s+NOT\s+NULL)?\s*,\s*timestamp\s+INTEGER(\s+NOT\s+NULL)?\s*,\s*"
    r"data\s+BLOB(\s+NOT\s+NULL)?\s*\)\s*$", re.IGNORECASE | re.DOTALL)

_INT_WIDTH = np.zeros(1 << 16, dtype=np.int64)
_INT_WIDTH[:10] = [0, 1, 2, 3, 4, 6, 8, 0, 0, 0]
"""Bytes of an integer value by serial type 0..9 (8, 9: the constants 0 and 1)."""

_INT_OK = np.zeros(1 << 16, dtype=bool)
_INT_OK[[1, 2, 3, 4, 5, 6, 8, 9]] = True
"""Serial types of an integer value (indexed by any serial type the header fast path reads)."""


CellKernel = Callable[..., int]
"""A compiled single pass parsing a batch's cells as :meth:`Pages._batch` does with numpy
(the signature of :func:`dsreplay.streams._kernels.leaf_cells`)."""

CELL_KERNEL: list[CellKernel] = []
"""The kernel :meth:`Pages._batch` runs first, if one is set (:func:`use_cell_kernel`)."""


def use_cell_kernel(kernel: CellKernel | None) -> None:
    """Let :meth:`Pages._batch` parse the cells with ``kernel`` (one compiled pass in place
    of numpy's varint passes; a batch it does not take is parsed by numpy, which says why),
    or with numpy alone (``None``: the reference). Set by the stream layer, whose kernels
    are compiled (:mod:`dsreplay.streams.load`)."""
    CELL_KERNEL[:] = [] if kernel is None else [kernel]


class PagesUnusableError(Exception):
    """The file is not laid out as this reader expects (the caller uses SQL)."""


def table_matches(sql: str) -> bool:
    """Whether ``CREATE TABLE`` text is rosbag2's messages table."""
    return bool(_TABLE.match(sql or ""))


@dataclass
class Batch:
    """The cells of a run of leaf pages: rowids, topic ids, timestamps, payload places."""

    buf: U8
    first_rowid: int | None  # of its first cell (None: no cells)
    last_rowid: int  # of its last cell
    topic: I64
    t: I64
    start: I64
    size: I64  # of the local part
    full: I64  # of the whole payload (larger than ``size`` where it overflows)
    overflow: NDArray[np.bool_]  # payloads continued on overflow pages
    first: I64  # (n,) overflow page number of overflowing cells (0 otherwise)


class Pages:
    """The leaves of one table of an open sqlite3 file (``fd``), from its root page."""

    def __init__(self, fd: int, root: int) -> None:
        self.fd = fd
        head = os.pread(fd, 100, 0)
        if len(head) < 100 or not head.startswith(b"SQLite format 3\x00"):
            raise PagesUnusableError("no SQLite header")
        ps = int.from_bytes(head[16:18], "big")
        ps = 65536 if ps == 1 else ps
        if ps < 512 or ps & (ps - 1):
            raise PagesUnusableError(f"page size {ps}")
        self.page_size = ps
        self.usable = ps - head[20]
        if self.usable < 480:
            raise PagesUnusableError("too many reserved bytes")
        self.npages = os.fstat(fd).st_size // ps
        self.leaves = self._walk(root)
        self.last_rowid = -(1 << 63)  # of the last cell read (rowids must grow)

    def _page(self, no: int) -> U8:
        if not 1 <= no <= self.npages:
            raise PagesUnusableError(f"page {no} lies outside the file")
        raw = os.pread(self.fd, self.page_size, (no - 1) * self.page_size)
        if len(raw) != self.page_size:
            raise PagesUnusableError(f"page {no} is cut")
        return np.frombuffer(raw, dtype=np.uint8)

    def _walk(self, root: int) -> I64:
        """Leaf page numbers in rowid order (level by level: a B-tree's leaves share one
        depth)."""
        level = np.asarray([root], dtype=np.int64)
        for _depth in range(64):
            if self._page(int(level[0]))[0] == 0x0D:
                return level  # the leaves (each one's type is checked as it is read)
            kinds: set[int] = set()
            nxt: list[I64] = []
            for no in level.tolist():
                p = self._page(int(no))
                kinds.add(int(p[0]))
                if p[0] == 0x05:
                    nxt.append(self._children(p))
            if kinds != {0x05}:
                raise PagesUnusableError(f"pages of types {sorted(kinds)} on one level")
            level = np.concatenate(nxt)
        raise PagesUnusableError("the tree is deeper than 64 levels")

    def _children(self, p: U8) -> I64:
        n = int(p[3]) << 8 | int(p[4])
        ptr = 12 + 2 * np.arange(n)
        if n and int(ptr[-1]) + 2 > self.usable:
            raise PagesUnusableError("a cell pointer array runs past its page")
        off = (p[ptr].astype(np.int64) << 8) | p[ptr + 1]
        if n and (int(off.min()) < 12 or int(off.max()) + 4 > self.usable):
            raise PagesUnusableError("an interior cell lies outside its page")
        at = off[:, None] + np.arange(4)
        child = (p[at].astype(np.int64) << np.array([24, 16, 8, 0])).sum(axis=1)
        right = int.from_bytes(p[8:12].tobytes(), "big")
        return np.concatenate([child, [right]]).astype(np.int64)

    def batches(self) -> Iterator[Batch]:
        """The leaves in batches, in order, each read and parsed in a worker thread while
        the caller handles the one before (preadv and most numpy loops release the GIL)."""
        for batch, _none in self.prepared(lambda b: None, keep=True):
            yield batch

    def prepared(self, fn: Callable[[Batch], T], *, keep: bool = False
                 ) -> Iterator[tuple[Batch, T]]:
        """(batch, ``fn(batch)``) for the leaves in batches, in order, each read, parsed and
        given to ``fn`` in a worker thread while the caller handles the one before.

        Unless ``keep``, ``fn`` must copy what it keeps of the batch's buffer: the buffer is
        reused for the next batch (no page faults on fresh memory) and the batch handed to
        the caller has none."""
        runs = [self.leaves[a : a + BATCH_PAGES]
                for a in range(0, self.leaves.shape[0], BATCH_PAGES)]
        free: list[U8] = []

        def work(pages: I64) -> tuple[Batch, T]:
            b = self._batch(pages, free.pop() if free else None)
            out = fn(b)
            if keep:
                return b, out
            free.append(b.buf)
            return replace(b, buf=np.zeros(0, dtype=np.uint8)), out

        if len(runs) < 2:
            for pages in runs:
                b, out = work(pages)
                yield self._check(b), out
            return
        with ThreadPoolExecutor(max_workers=1) as pool:
            todo = iter(runs)
            ahead: deque[Future[tuple[Batch, T]]] = deque(
                pool.submit(work, r) for r in itertools.islice(todo, 2))
            try:
                while ahead:
                    b, out = ahead.popleft().result()
                    nxt = next(todo, None)
                    if nxt is not None:
                        ahead.append(pool.submit(work, nxt))
                    yield self._check(b), out
                    del b, out
            finally:
                for f in ahead:
                    f.cancel()

    def _check(self, batch: Batch) -> Batch:
        """Rowids must grow from one batch to the next (within one: see :meth:`_batch`)."""
        if batch.first_rowid is not None:
            if batch.first_rowid <= self.last_rowid:
                raise PagesUnusableError("rowids out of order across the leaves")
            self.last_rowid = batch.last_rowid
        return batch

    def _read(self, pages: I64, reuse: U8 | None = None) -> tuple[U8, I64]:
        """The leaf ``pages`` in a buffer (``reuse`` if it is large enough) and where each
        begins in it: the whole span of the file they cover in one read when they ascend
        and it holds at most :data:`SPAN_PAGES` times as many pages, else run by run."""
        ps = self.page_size
        n = int(pages.shape[0])
        if int(pages.min()) < 1 or int(pages.max()) > self.npages:
            raise PagesUnusableError("a leaf page lies outside the file")
        step = np.diff(pages)
        p0 = int(pages[0])
        span = int(pages[-1]) - p0 + 1
        whole = span <= SPAN_PAGES * n and bool((step > 0).all())
        size = (span if whole else n) * ps
        if reuse is not None and reuse.shape[0] >= size + 128:
            buf = reuse
        else:  # room for any batch of as many pages, read either way: reused by the next
            buf = np.empty(max(size, int(SPAN_PAGES * n) * ps) + 128, dtype=np.uint8)
        buf[size : size + 128] = 0
        if whole:
            got = os.preadv(self.fd, [memoryview(buf[:size])], (p0 - 1) * ps)  # type: ignore[arg-type]
            if got != size:
                raise PagesUnusableError("a leaf page is cut")
            return buf, (pages - p0) * ps
        breaks = np.flatnonzero(step != 1) + 1
        for a, b in zip(np.r_[0, breaks].tolist(), np.r_[breaks, n].tolist(), strict=True):
            view = memoryview(buf[a * ps : b * ps])  # type: ignore[arg-type]
            got = os.preadv(self.fd, [view], (int(pages[a]) - 1) * ps)
            if got != (b - a) * ps:
                raise PagesUnusableError("a leaf page is cut")
        return buf, np.arange(n, dtype=np.int64) * ps

    def _batch(self, pages: I64, reuse: U8 | None = None) -> Batch:
        usable = self.usable
        buf, base = self._read(pages, reuse)
        if not bool((buf[base] == 0x0D).all()):
            raise PagesUnusableError("a page among the leaves is not a table leaf")
        ncell = (buf[base + 3].astype(np.int64) << 8) | buf[base + 4]
        if int(ncell.max(initial=0)) * 2 + 8 > usable:
            raise PagesUnusableError("a cell pointer array runs past its page")
        total = int(ncell.sum())
        if CELL_KERNEL:
            got = self._compiled(buf, base, ncell, total)
            if got is not None:
                return got
        first = np.cumsum(ncell) - ncell
        pbase = np.repeat(base, ncell)  # each cell's page
        ptr = pbase + 8 + 2 * (np.arange(total, dtype=np.int64) - np.repeat(first, ncell))
        off = strided(buf, ">u2")[ptr].astype(np.int64)
        if total and (int(off.min()) < 8 or int(off.max()) >= usable):
            raise PagesUnusableError("a cell lies outside its page")
        pos = pbase + off
        psize, psize_len = varint(buf, pos)
        pos = pos + psize_len
        rec = pos + varint_len(buf, pos)  # the rowids: see the order check below
        st_id, st_topic, st_t, st_data, cur = _header(buf, rec)
        if not (bool((st_id == 0).all()) and bool(_INT_OK[st_topic].all())
                and bool(_INT_OK[st_t].all()) and bool((st_data >= 12).all())
                and not bool((st_data & 1).any())):
            raise PagesUnusableError("a record is not (NULL, integer, integer, blob)")
        topic = bigendian(buf, cur, st_topic)
        at_t = cur + _INT_WIDTH[st_topic]
        t = bigendian(buf, at_t, st_t)
        start = at_t + _INT_WIDTH[st_t]
        size = (st_data - 12) // 2
        if not bool((start + size - rec == psize).all()):
            raise PagesUnusableError("a record's size differs from its cell's")
        # a payload larger than the page keeps a local part and continues elsewhere
        over = psize > usable - 35
        firstpage = np.zeros(total, dtype=np.int64)
        local_end = rec + psize
        if bool(over.any()):
            m = ((usable - 12) * 32 // 255) - 23
            k = m + (psize[over] - m) % (usable - 4)
            keep = np.where(k <= usable - 35, k, m)
            local_end[over] = rec[over] + keep
            at = local_end[over][:, None] + np.arange(4)
            firstpage[over] = (buf[at].astype(np.int64) << np.array([24, 16, 8, 0])).sum(axis=1)
            if bool((start[over] > local_end[over]).any()):
                raise PagesUnusableError("a record header continues on an overflow page")
        ends_at = local_end + np.where(over, 4, 0) if bool(over.any()) else local_end
        if bool((ends_at > pbase + usable).any()):
            raise PagesUnusableError("a cell runs past its page")
        ends = np.flatnonzero(ncell)
        edge = np.concatenate([first[ends], first[ends] + ncell[ends] - 1])
        rowid_edge, _ln = varint(buf, pos[edge])
        nk = ends.shape[0]
        lo, hi = rowid_edge[:nk], rowid_edge[nk:]
        if nk and not (bool((lo <= hi).all()) and bool((lo[1:] > hi[:-1]).all())):
            raise PagesUnusableError("rowids out of order across the leaves")
        return Batch(buf, int(lo[0]) if nk else None, int(hi[-1]) if nk else -(1 << 63),
                     topic, t, start, np.where(over, local_end - start, size), size, over,
                     firstpage)

    def _compiled(self, buf: U8, base: I64, ncell: I64, total: int) -> Batch | None:
        """:meth:`_batch`'s parse by :data:`CELL_KERNEL` (``None``: numpy decides)."""
        topic, t, start, size, full, first = (np.empty(total, dtype=np.int64)
                                              for _ in range(6))
        over = np.empty(total, dtype=np.bool_)
        npg = int(base.shape[0])
        edge = np.zeros(2 * npg, dtype=np.int64)
        if not CELL_KERNEL[0](buf, np.ascontiguousarray(base, dtype=np.int64),
                              np.ascontiguousarray(ncell, dtype=np.int64), int(self.usable),
                              topic, t, start, size, full, over, first, edge):
            return None
        ends = np.flatnonzero(ncell)
        lo, hi = edge[:npg][ends], edge[npg:][ends]
        nk = ends.shape[0]
        if nk and not (bool((lo <= hi).all()) and bool((lo[1:] > hi[:-1]).all())):
            return None
        return Batch(buf, int(lo[0]) if nk else None, int(hi[-1]) if nk else -(1 << 63),
                     topic, t, start, size, full, over, first)

    def payload(self, batch: Batch, i: int) -> bytes:
        """The whole payload of cell ``i`` (following its overflow pages)."""
        s = int(batch.start[i])
        total = int(batch.full[i])
        out = bytearray(batch.buf[s : s + int(batch.size[i])].tobytes())
        no = int(batch.first[i])
        seen = 0
        while len(out) < total:
            p = self._page(no)
            seen += 1
            if seen > self.npages:
                raise PagesUnusableError("an overflow chain loops")
            no = int.from_bytes(p[:4].tobytes(), "big")
            out += p[4 : 4 + min(self.usable - 4, total - len(out))].tobytes()
        return bytes(out)


def _header(buf: U8, rec: I64) -> tuple[I64, I64, I64, I64, I64]:
    """Serial types of the four columns of the records at ``rec`` and where their values
    begin (one 8-byte read when every header is 5 or 6 bytes, as for blobs under 8 KiB)."""
    w = strided(buf, ">u8")[rec].astype(np.int64)  # top bit: the header size (< 0x80)
    b = [(w >> (56 - 8 * i)) & 0xFF for i in range(6)]  # h, id, topic, t, d0, d1
    small = b[4] < 0x80
    if (bool((np.where(small, b[0] == 5, (b[0] == 6) & (b[5] < 0x80))).all())
            and bool(((b[1] | b[2] | b[3]) < 0x80).all())):
        data = np.where(small, b[4], ((b[4] & 0x7F) << 7) | b[5])
        return b[1], b[2], b[3], data, rec + b[0]
    hsize, ln = varint(buf, rec)
    cur = rec + ln
    types = []
    for _col in range(4):
        st, ln = varint(buf, cur)
        types.append(st)
        cur = cur + ln
    if not bool((cur - rec == hsize).all()):
        raise PagesUnusableError("a record does not hold exactly four columns")
    return types[0], types[1], types[2], types[3], cur


def varint(buf: U8, pos: I64) -> tuple[I64, I64]:
    """SQLite varints (1-9 bytes, big-endian 7-bit groups, the 9th byte whole) at byte
    offsets ``pos`` of ``buf``: (values, lengths)."""
    b0 = buf[pos]
    val = b0.astype(np.int64)
    ln = np.ones(pos.shape[0], dtype=np.int64)
    more = np.flatnonzero(b0 & 0x80)
    if more.shape[0] == 0:
        return val, ln
    p = pos[more]
    b1 = buf[p + 1]
    if not bool((b1 & 0x80).any()):  # two bytes (payload sizes, blob serial types)
        val[more] = ((val[more] & 0x7F) << 7) | b1
        ln[more] = 2
        return val, ln
    if p.shape[0] == 0:
        return val, ln
    raw = buf[p[:, None] + np.arange(9)].astype(np.int64)
    cont = raw[:, :8] >= 0x80
    n = np.where(cont.all(axis=1), 9, np.argmin(cont, axis=1) + 1)
    v = np.zeros(p.shape[0], dtype=np.int64)
    for j in range(9):
        on = j < n
        step = (v << 8) | raw[:, j] if j == 8 else (v << 7) | (raw[:, j] & 0x7F)
        v = np.where(on, step, v)
    val[more] = v
    ln[more] = n
    return val, ln


def varint_len(buf: U8, pos: I64) -> I64:
    """Lengths of the varints at ``pos`` (their values unread)."""
    w = strided(buf, ">u4")[pos]  # the continuation bits of the first four bytes
    c = (w >> np.array(31, np.uint32)) & 1
    ln = 1 + c.astype(np.int64)
    for shift in (23, 15):
        c &= (w >> np.array(shift, np.uint32)) & 1
        ln += c
    c &= (w >> np.array(7, np.uint32)) & 1
    long = np.flatnonzero(c)
    if long.shape[0]:  # five bytes or more (rowids past 2^28)
        ln[long] = 4 + _slow_len(buf, pos[long] + 4)
    return ln


def _slow_len(buf: U8, pos: I64) -> I64:
    ln = np.ones(pos.shape[0], dtype=np.int64)
    going = buf[pos] >= 0x80
    for j in range(1, 5):
        if not going.any():
            break
        ln += going
        going &= buf[pos + j] >= 0x80
    return ln


def bigendian(buf: U8, pos: I64, serial: I64) -> I64:
    """Integers of SQLite serial types ``serial`` (1-6: 1-8 bytes two's complement,
    8: 0, 9: 1) at ``pos``."""
    if pos.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    kinds = np.flatnonzero(np.bincount(serial, minlength=10)).tolist()
    if kinds == [6]:  # 8-byte integers (timestamps)
        return strided(buf, ">i8")[pos].astype(np.int64)
    if set(kinds) <= {1, 8, 9}:  # one byte, or the constants 0 and 1 (topic ids)
        return np.where(serial == 1, strided(buf, "i1")[pos], serial - 8).astype(np.int64)
    out = np.zeros(pos.shape[0], dtype=np.int64)
    for st in kinds:
        sel = slice(None) if len(kinds) == 1 else np.flatnonzero(serial == st)
        if st in (8, 9):
            out[sel] = st - 8
            continue
        w = int(_INT_WIDTH[st])
        at = pos[sel]
        if w in (1, 2, 4, 8):
            out[sel] = strided(buf, f">i{w}")[at]
            continue
        raw = buf[at[:, None] + np.arange(w)].astype(np.int64)
        v = np.zeros(raw.shape[0], dtype=np.int64)
        for j in range(w):
            v = (v << 8) | raw[:, j]
        out[sel] = np.where(v >= (1 << (8 * w - 1)), v - (1 << (8 * w)), v)
    return out


__all__ = ["BATCH_PAGES", "Batch", "Pages", "PagesUnusableError", "bigendian", "table_matches",
           "varint", "varint_len"]
