"""Compiled passes over the streams (numba), one pass where numpy made several; they release
the GIL, so that the quiet-period check of the wrench runs beside the alignment.

Each kernel does the floating-point operations of the numpy expression it replaces, in the
same order (sums of squares accumulate column after column, as ``np.sum(..., axis=1)``
does; medians are exact order statistics, the mean of the two middle ones for an even
count), so the results are bit-identical to it: tests/test_validate_fast.py compares each
with that numpy expression, kept there as the reference.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.aot import Kernels

KERNELS = Kernels(__name__)
njit = KERNELS.jit  # numba.njit, or the kernels compiled ahead of time (dsreplay.aot)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_BIG = float(np.finfo(np.float64).max)
"""What ``np.nan_to_num`` puts for +inf (and its negative for -inf)."""


@njit(cache=True, error_model="numpy", nogil=True)  # type: ignore[misc]
def pose_flags(pos: FloatArray, limit: float) -> tuple[BoolArray, BoolArray]:
    """Rows with a non-finite value, and finite rows farther than ``limit`` from the origin
    (``||nan_to_num(pos)|| > limit``)."""
    n, c = pos.shape
    nonfinite = np.zeros(n, dtype=np.bool_)
    far = np.zeros(n, dtype=np.bool_)
    if c == 3:  # x, y, z: unrolled, the finite test on the sum first
        for i in range(n):
            x, y, z = pos[i, 0], pos[i, 1], pos[i, 2]
            if not np.isfinite(x + y + z) and not (
                    np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
                nonfinite[i] = True
            elif np.sqrt(x * x + y * y + z * z) > limit:
                far[i] = True
        return nonfinite, far
    for i in range(n):
        s = 0.0
        bad = False
        for j in range(c):
            v = pos[i, j]
            if not np.isfinite(v):
                bad = True
                v = 0.0
            s += v * v
        if bad:
            nonfinite[i] = True
        elif np.sqrt(s) > limit:
            far[i] = True
    return nonfinite, far


@njit(cache=True, error_model="numpy", nogil=True, inline="always")  # type: ignore[misc]
def _to_num(v: float) -> float:
    """``np.nan_to_num`` of one value."""
    if np.isfinite(v):
        return v
    if np.isnan(v):
        return 0.0
    return _BIG if v > 0 else -_BIG


@njit(cache=True, error_model="numpy", nogil=True)  # type: ignore[misc]
def wrench_flags(a: FloatArray, limit_f: float, limit_t: float
                 ) -> tuple[BoolArray, BoolArray, BoolArray]:
    """:func:`magnitude_flags` of an (N, 6) wrench with forces 0..2 and torques 3..5,
    unrolled, the finite test on the sum first."""
    n = a.shape[0]
    nonfinite = np.zeros(n, dtype=np.bool_)
    over_f = np.zeros(n, dtype=np.bool_)
    over_t = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        f0, f1, f2, t0, t1, t2 = a[i, 0], a[i, 1], a[i, 2], a[i, 3], a[i, 4], a[i, 5]
        if not np.isfinite(f0 + f1 + f2 + t0 + t1 + t2) and not (
                np.isfinite(f0) and np.isfinite(f1) and np.isfinite(f2)
                and np.isfinite(t0) and np.isfinite(t1) and np.isfinite(t2)):
            nonfinite[i] = True
            f0, f1, f2 = _to_num(f0), _to_num(f1), _to_num(f2)
            t0, t1, t2 = _to_num(t0), _to_num(t1), _to_num(t2)
        if np.sqrt(f0 * f0 + f1 * f1 + f2 * f2) > limit_f:
            over_f[i] = True
        if np.sqrt(t0 * t0 + t1 * t1 + t2 * t2) > limit_t:
            over_t[i] = True
    return nonfinite, over_f, over_t


@njit(cache=True, error_model="numpy", nogil=True)  # type: ignore[misc]
def _norm_over(a: FloatArray, i: int, cols: Any) -> tuple[float, bool]:
    """||nan_to_num(a[i, cols])|| and whether a value was non-finite."""
    s = 0.0
    bad = False
    for j in cols:
        v = a[i, j]
        if not np.isfinite(v):
            bad = True
            if np.isnan(v):
                v = 0.0
            elif v > 0:
                v = _BIG
            else:
                v = -_BIG
        s += v * v
    return np.sqrt(s), bad


@njit(cache=True, error_model="numpy", nogil=True)  # type: ignore[misc]
def magnitude_flags(a: FloatArray, cols_a: Any, limit_a: float, cols_b: Any, limit_b: float
                    ) -> tuple[BoolArray, BoolArray, BoolArray]:
    """Rows with a non-finite value in ``cols_a`` or ``cols_b``, and rows whose
    ``||nan_to_num(a[:, cols])||`` exceeds the limit, for each group of columns."""
    n = a.shape[0]
    nonfinite = np.zeros(n, dtype=np.bool_)
    over_a = np.zeros(n, dtype=np.bool_)
    over_b = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        na, bad_a = _norm_over(a, i, cols_a)
        nb, bad_b = _norm_over(a, i, cols_b)
        nonfinite[i] = bad_a or bad_b
        over_a[i] = na > limit_a
        over_b[i] = nb > limit_b
    return nonfinite, over_a, over_b


@njit(cache=True, error_model="numpy", nogil=True, inline="always")  # type: ignore[misc]
def _median5(a: float, b: float, c: float, d: float, e: float) -> float:
    """The third smallest of five finite values, branch-free: the middle two of a..d are
    max(p, r) and min(q, s) (p, q and r, s the sorted pairs), and the median of five is e
    clamped between them."""
    p, q = min(a, b), max(a, b)
    r, s = min(c, d), max(c, d)
    u, v = max(p, r), min(q, s)
    return min(max(e, min(u, v)), max(u, v))


@njit(cache=True, error_model="numpy", nogil=True)  # type: ignore[misc]
def spikes(t: FloatArray, x: FloatArray, jump: float, speed: float) -> BoolArray:
    """``||x - median_filter(x, (5, 1), mode="nearest")|| > max(jump, speed * span)`` with
    span the time across the 5 samples (clipped at the ends); ``x`` finite, n >= 5."""
    n, c = x.shape
    s = np.zeros(n)
    col = np.empty(n)
    for j in range(c):  # column after column, as np.linalg.norm(..., axis=1) sums
        for i in range(n):
            col[i] = x[i, j]
        for i in range(2, n - 2):
            d = col[i] - _median5(col[i - 2], col[i - 1], col[i], col[i + 1], col[i + 2])
            s[i] += d * d
        for i in (0, 1, n - 2, n - 1):
            i0, i1 = max(i - 2, 0), max(i - 1, 0)
            i3, i4 = min(i + 1, n - 1), min(i + 2, n - 1)
            d = col[i] - _median5(col[i0], col[i1], col[i], col[i3], col[i4])
            s[i] += d * d
    out = np.empty(n, dtype=np.bool_)
    for i in range(n):
        thr = max(speed * (t[min(i + 2, n - 1)] - t[max(i - 2, 0)]), jump)
        out[i] = np.sqrt(s[i]) > thr
    return out


@njit(cache=True, error_model="numpy", nogil=True)  # type: ignore[misc]
def split_pose(a: FloatArray, p_cols: Any, c0: int) -> tuple[FloatArray, FloatArray]:
    """``a[:, p_cols]`` and ``q / np.linalg.norm(q, axis=1, keepdims=True)`` with
    ``q = a[:, c0:c0 + 4]`` (no orientation, an empty (0, 4), when ``c0 < 0``), one pass."""
    n = a.shape[0]
    pos = np.empty((n, len(p_cols)))
    quat = np.empty((n if c0 >= 0 else 0, 4))
    for i in range(n):
        for j in range(len(p_cols)):
            pos[i, j] = a[i, p_cols[j]]
        if c0 < 0:
            continue
        q0, q1, q2, q3 = a[i, c0], a[i, c0 + 1], a[i, c0 + 2], a[i, c0 + 3]
        r = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        quat[i, 0] = q0 / r
        quat[i, 1] = q1 / r
        quat[i, 2] = q2 / r
        quat[i, 3] = q3 / r
    return pos, quat


def middle(part: FloatArray, h: int, even: bool) -> FloatArray:
    """The median along the last axis of ``part``, partitioned at ``h`` (= n // 2): as
    ``np.median``, the mean of the two middle values when ``even``."""
    if not even:
        return np.asarray(part[..., h], dtype=np.float64)
    return np.asarray((part[..., :h].max(axis=-1) + part[..., h]) / 2.0, dtype=np.float64)


@njit(cache=True, error_model="numpy", nogil=True)  # type: ignore[misc]
def block_spread(f: FloatArray, k: int, w: int) -> tuple[FloatArray, bool]:
    """``sqrt(sum(var(f[:k*w].reshape(k, w, c), axis=1), axis=1))``, the spread of each
    block of ``w`` rows, and whether those rows are all finite (if not, the spread is not
    numpy's nan-aware one: use that instead)."""
    c = f.shape[1]
    out = np.empty(k)
    for b in range(k):
        tot = 0.0
        for j in range(c):
            s = 0.0
            for i in range(b * w, (b + 1) * w):
                if not np.isfinite(f[i, j]):
                    return out, False
                s += f[i, j]
            mean = s / w
            s2 = 0.0
            for i in range(b * w, (b + 1) * w):
                d = f[i, j] - mean
                s2 += d * d
            tot += s2 / w
        out[b] = np.sqrt(tot)
    return out, True


def block_medians(f: FloatArray, blocks: NDArray[np.intp], w: int) -> FloatArray:
    """``np.median(f[b*w:(b+1)*w], axis=0)`` for each block index in ``blocks`` (finite)."""
    k = f.shape[0] // w
    part = np.ascontiguousarray(f[: k * w].reshape(k, w, -1)[blocks].transpose(0, 2, 1))
    part.partition(w // 2, axis=-1)
    return middle(part, w // 2, w % 2 == 0)


@njit(cache=True, error_model="numpy", nogil=True)  # type: ignore[misc]
def near_rows(f: FloatArray, centre: FloatArray, radius: float, cols: FloatArray
              ) -> tuple[BoolArray, int]:
    """``np.linalg.norm(f - centre, axis=1) < radius``, how many rows that is, and those
    rows of ``f`` copied column by column into ``cols`` (its first count columns)."""
    n, c = f.shape
    out = np.zeros(n, dtype=np.bool_)
    k = 0
    for i in range(n):
        s = 0.0
        for j in range(c):
            d = f[i, j] - centre[j]
            s += d * d
        if np.sqrt(s) < radius:
            out[i] = True
            for j in range(c):
                cols[j, k] = f[i, j]
            k += 1
    return out, k


@njit(cache=True, error_model="numpy", nogil=True)  # type: ignore[misc]
def same_near_rows(f: FloatArray, centre: FloatArray, radius: float, rows: BoolArray
                   ) -> bool:
    """Whether :func:`near_rows` of ``centre`` would give ``rows`` again (stops at the first
    row that differs)."""
    n, c = f.shape
    for i in range(n):
        s = 0.0
        for j in range(c):
            d = f[i, j] - centre[j]
            s += d * d
        if (np.sqrt(s) < radius) != rows[i]:
            return False
    return True


def medians_of(cols: FloatArray) -> FloatArray:
    """``np.median(cols, axis=1)`` of finite rows (``cols`` is reordered)."""
    m = cols.shape[1]
    out = np.empty(cols.shape[0])
    for j in range(cols.shape[0]):
        cols[j].partition(m // 2)  # one kth: numpy's introselect, then the max below it
        out[j] = middle(cols[j], m // 2, m % 2 == 0)
    return out


@njit(cache=True, error_model="numpy", nogil=True)  # type: ignore[misc]
def _gather(a: FloatArray, rows: BoolArray, col0: int, col1: int
            ) -> tuple[FloatArray, BoolArray, bool]:
    """``a[rows, col0:col1].T`` (contiguous), which columns hold a NaN, whether all is
    finite."""
    m = 0
    for i in range(rows.shape[0]):
        if rows[i]:
            m += 1
    out = np.empty((col1 - col0, m))
    nan = np.zeros(col1 - col0, dtype=np.bool_)
    finite = True
    k = 0
    for i in range(rows.shape[0]):
        if rows[i]:
            for j in range(col0, col1):
                v = a[i, j]
                if not np.isfinite(v):
                    finite = False
                    if np.isnan(v):
                        nan[j - col0] = True
                out[j - col0, k] = v
            k += 1
    return out, nan, finite


def masked_medians(a: FloatArray, rows: BoolArray, col0: int, col1: int
                   ) -> tuple[FloatArray, bool]:
    """``np.median(a[rows, col0:col1], axis=0)`` (NaN for a column holding a NaN) and
    whether every value there is finite."""
    cols, nan, finite = _gather(a, rows, col0, col1)
    m = cols.shape[1]
    out = np.full(col1 - col0, np.nan)
    if m == 0:
        return out, finite
    for j in range(col1 - col0):
        if not nan[j]:
            cols[j].partition(m // 2)  # one kth: numpy's introselect, then the max below it
            out[j] = middle(cols[j], m // 2, m % 2 == 0)
    return out, finite


@njit(cache=True, error_model="numpy", nogil=True)  # type: ignore[misc]
def out_of_range_rows(a: FloatArray, limit: float) -> BoolArray:
    """Rows with a non-finite value or one above ``limit`` in magnitude
    (``~isfinite(a).all(1) | (abs(nan_to_num(a)) > limit).any(1)``)."""
    n, c = a.shape
    out = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        for j in range(c):
            v = a[i, j]
            if not np.isfinite(v) or abs(v) > limit:
                out[i] = True
                break
    return out


@njit(cache=True, error_model="numpy", nogil=True)  # type: ignore[misc]
def interp_rows(src_ns: Any, values: FloatArray, dst_ns: Any, origin: int) -> FloatArray:
    """``np.interp(x, xp, values[:, j], left=nan, right=nan)`` for every column j at once,
    with x, xp the stamps as float nanoseconds from ``origin``; ``src_ns``
    strictly increasing, ``dst_ns`` non-decreasing (one walk instead of a search per
    point), every offset below 2**53. numpy's own arithmetic: the slope of the interval,
    ``slope * (x - xp[j]) + fp[j]`` (from the right end if that is NaN), fp[j] where
    x == xp[j] and at the last stamp."""
    n, m, c = dst_ns.shape[0], src_ns.shape[0], values.shape[1]
    out = np.empty((n, c))
    first, last = float(src_ns[0] - origin), float(src_ns[m - 1] - origin)
    j = 0
    for i in range(n):
        x = float(dst_ns[i] - origin)
        if x < first or x > last:
            for k in range(c):
                out[i, k] = np.nan
            continue
        while j + 1 < m and float(src_ns[j + 1] - origin) <= x:
            j += 1
        xj = float(src_ns[j] - origin)
        if j == m - 1 or xj == x:
            for k in range(c):
                out[i, k] = values[j, k]
            continue
        xj1 = float(src_ns[j + 1] - origin)
        for k in range(c):
            fj, fj1 = values[j, k], values[j + 1, k]
            slope = (fj1 - fj) / (xj1 - xj)
            r = slope * (x - xj) + fj
            if np.isnan(r):
                r = slope * (x - xj1) + fj1
                if np.isnan(r) and fj == fj1:
                    r = fj
            out[i, k] = r
    return out

@njit(cache=True, error_model="numpy", nogil=True)  # type: ignore[misc]
def fixed_records(buf: Any, start: Any, size: Any, expect: int, lo: int, hi: int, cdr: bool,
                  stamped: bool, floats: int, values: Any, stamps: Any) -> int:
    """The readers' fixed-layout decode (:func:`dsreplay.readers.layouts.decode_fixed`) of
    the messages at byte offsets ``start`` of ``buf`` in one pass: every size ``expect``,
    inside ``buf``, the CDR encapsulation ``00 01`` (``cdr``), bytes ``lo .. hi`` (length
    and frame_id) as the first message's; then (``stamped``) ``stamps`` = sec * 1e9 + nsec
    (int32 sec for CDR, uint32 for ROS 1) and the float64 fields from byte ``floats`` copied
    as bytes into ``values`` (a uint8 view of the float rows). Returns 1 where every value
    copied is finite (no exponent of all ones), 2 where some is not, and 0 (what was written
    is then undefined) where a message does not fit: the caller decodes with numpy instead.
    Offsets are unsigned once checked (no negative-index wrap-around in the loops)."""
    n = start.shape[0]
    m = buf.shape[0]
    nb = values.shape[1]
    if n == 0 or values.shape[0] != n or (stamped and stamps.shape[0] != n) or nb % 8:
        return 0
    s0 = start[0]
    if s0 < 0 or s0 + expect > m or lo < 0 or hi > expect or floats + nb > expect:
        return 0
    w = max(hi - lo, 0)
    ref = np.empty(max(w, 1), dtype=np.uint8)
    for k in range(w):
        ref[k] = buf[np.uint64(s0 + lo + k)]
    one, ulo, ufl = np.uint64(1), np.uint64(lo), np.uint64(floats)
    finite = True
    for i in range(n):
        p = start[i]
        if size[i] != expect or p < 0 or p + expect > m:
            return 0
        u = np.uint64(p)
        if cdr and (buf[u] != 0 or buf[u + one] != 1):
            return 0
        same = True
        for k in range(w):
            same &= buf[u + ulo + np.uint64(k)] == ref[k]
        if not same:
            return 0
        if stamped:
            sec = (np.int64(buf[u + np.uint64(4)]) | (np.int64(buf[u + np.uint64(5)]) << 8)
                   | (np.int64(buf[u + np.uint64(6)]) << 16)
                   | (np.int64(buf[u + np.uint64(7)]) << 24))
            if cdr and sec >= 2147483648:
                sec -= 4294967296
            nsec = (np.int64(buf[u + np.uint64(8)]) | (np.int64(buf[u + np.uint64(9)]) << 8)
                    | (np.int64(buf[u + np.uint64(10)]) << 16)
                    | (np.int64(buf[u + np.uint64(11)]) << 24))
            stamps[i] = sec * 1000000000 + nsec
        q = u + ufl
        for k in range(nb):
            values[i, k] = buf[q + np.uint64(k)]
        for k in range(7, nb, 8):  # the sign-and-exponent byte, then the exponent's low bits
            if values[i, k] & 0x7F == 0x7F and values[i, k - 1] & 0xF0 == 0xF0:
                finite = False
    return 1 if finite else 2


@njit(cache=True, error_model="numpy", nogil=True, inline="always")  # type: ignore[misc]
def _varint(buf: Any, p: int) -> tuple[int, int]:
    """The SQLite varint at ``p`` of ``buf``: (value, length); length 0 past the end."""
    m = buf.shape[0]
    if p + 9 <= m:  # the usual case: no bound to check byte by byte
        b = int(buf[p])
        if b < 0x80:
            return b, 1
        v = b & 0x7F
        for j in range(1, 8):
            b = int(buf[p + j])
            v = (v << 7) | (b & 0x7F)
            if b < 0x80:
                return v, j + 1
        return (v << 8) | int(buf[p + 8]), 9
    v = 0
    for j in range(9):
        if p + j >= m:
            return 0, 0
        b = int(buf[p + j])
        if j == 8:
            return (v << 8) | b, 9
        v = (v << 7) | (b & 0x7F)
        if b < 0x80:
            return v, j + 1
    return v, 9


@njit(cache=True, error_model="numpy", nogil=True, inline="always")  # type: ignore[misc]
def _int_width(serial: int) -> int:
    """Bytes of an integer of SQLite serial type 1-6 (0 for 8, 9: the constants)."""
    if serial <= 4:
        return serial
    if serial == 5:
        return 6
    return 8 if serial == 6 else 0


@njit(cache=True, error_model="numpy", nogil=True, inline="always")  # type: ignore[misc]
def _sqlite_int(buf: Any, p: int, serial: int) -> int:
    """The integer of SQLite serial type 1-6 (big-endian two's complement), 8 (0), 9 (1)."""
    if serial >= 8:  # 8, 9 (the caller checked the type)
        return serial - 8
    w = _int_width(serial)
    v = 0
    for j in range(w):
        v = (v << 8) | int(buf[p + j])
    if w < 8 and v >= (1 << (8 * w - 1)):
        v -= 1 << (8 * w)
    return v


@njit(cache=True, error_model="numpy", nogil=True)  # type: ignore[misc]
def leaf_cells(buf: Any, base: Any, ncell: Any, usable: int, topic: Any, t: Any, start: Any,
               size: Any, full: Any, over: Any, first: Any, edges: Any) -> int:
    """The cells of the sqlite3 table leaves at offsets ``base`` of ``buf`` (``ncell``
    each, checked by the caller), as :meth:`dsreplay.readers.sqlitepages.Pages._batch`
    parses them with numpy, in one pass: every cell's topic id, timestamp, payload start,
    local and full size, overflow flag and first overflow page, and each page's first and
    last rowid (``edges``: the firsts, then the lasts). 1 where every cell is a record
    (NULL, integer, integer, blob) laid out as the numpy parse requires, else 0 (the caller
    then parses with numpy, which says why)."""
    m = buf.shape[0]
    npg = base.shape[0]
    lim = usable - 35
    mm = ((usable - 12) * 32 // 255) - 23
    k = 0
    for g in range(npg):
        pb = base[g]
        nc = ncell[g]
        for j in range(nc):
            q = pb + 8 + 2 * j
            if q + 1 >= m:
                return 0
            off = (np.int64(buf[q]) << 8) | np.int64(buf[q + 1])
            if off < 8 or off >= usable:
                return 0
            pos = pb + off
            psize, ln = _varint(buf, pos)
            if ln == 0:
                return 0
            pos += ln
            rowid, ln = _varint(buf, pos)
            if ln == 0:
                return 0
            if j == 0:
                edges[g] = rowid
            if j == nc - 1:
                edges[npg + g] = rowid
            rec = pos + ln
            if rec + 6 > m:
                return 0
            h, b1, b2, b3 = int(buf[rec]), int(buf[rec + 1]), int(buf[rec + 2]), int(buf[rec + 3])
            b4, b5 = int(buf[rec + 4]), int(buf[rec + 5])
            if h == 5 and (b1 | b2 | b3 | b4) < 0x80:  # one-byte types, a blob under 58 B
                st_id, st_topic, st_t, st_data, cur = b1, b2, b3, b4, rec + 5
            elif h == 6 and (b1 | b2 | b3 | b5) < 0x80 and b4 >= 0x80:  # a blob under 8 KiB
                st_id, st_topic, st_t, cur = b1, b2, b3, rec + 6
                st_data = ((b4 & 0x7F) << 7) | b5
            else:
                hsize, ln = _varint(buf, rec)
                if ln == 0:
                    return 0
                cur = rec + ln
                st_id, ln0 = _varint(buf, cur)
                cur += ln0
                st_topic, ln1 = _varint(buf, cur)
                cur += ln1
                st_t, ln2 = _varint(buf, cur)
                cur += ln2
                st_data, ln3 = _varint(buf, cur)
                cur += ln3
                if ln0 == 0 or ln1 == 0 or ln2 == 0 or ln3 == 0 or cur - rec != hsize:
                    return 0
            if st_id != 0 or st_data < 12 or st_data & 1:
                return 0
            if not (1 <= st_topic <= 6 or 8 <= st_topic <= 9):
                return 0
            if not (1 <= st_t <= 6 or 8 <= st_t <= 9):
                return 0
            wt = _int_width(st_topic)
            ww = _int_width(st_t)
            if cur + wt + ww > m:
                return 0
            topic[k] = _sqlite_int(buf, cur, st_topic)
            at_t = cur + wt
            t[k] = _sqlite_int(buf, at_t, st_t)
            st = at_t + ww
            sz = (st_data - 12) // 2
            if st + sz - rec != psize:
                return 0
            start[k] = st
            full[k] = sz
            if psize > lim:
                kk = mm + (psize - mm) % (usable - 4)
                keep = kk if kk <= lim else mm
                end = rec + keep
                if end + 4 > m or st > end:
                    return 0
                first[k] = ((np.int64(buf[end]) << 24) | (np.int64(buf[end + 1]) << 16)
                            | (np.int64(buf[end + 2]) << 8) | np.int64(buf[end + 3]))
                over[k] = True
                size[k] = end - st
                if end + 4 > pb + usable:
                    return 0
            else:
                first[k] = 0
                over[k] = False
                size[k] = sz
                if rec + psize > pb + usable:
                    return 0
            k += 1
    return 1


def warm() -> None:
    """Load (or, on a cold numba cache, compile) every kernel above with the argument types
    the stream stage passes, on a few rows: a fit can do this in a background thread while
    the log is read, so that none of it falls on the stage itself. Compiled ahead of time
    (:mod:`dsreplay.aot`) they need no loading: nothing to do."""
    if KERNELS.compiled:
        return
    n = 8
    rows = np.linspace(0.0, 1.0, 7 * n).reshape(n, 7)  # a pose as the readers hand it over
    w = np.ascontiguousarray(rows[:, :6])
    t = np.arange(n, dtype=np.float64)
    keep = np.ones(n, dtype=np.bool_)
    three = np.arange(3, dtype=np.int64)
    pose_flags(np.ascontiguousarray(rows[:, :3]), 5.0)
    spikes(t, np.ascontiguousarray(rows[:, :3]), 0.05, 10.0)
    wrench_flags(w, 5000.0, 1000.0)
    magnitude_flags(w, three, 5000.0, three + 3, 1000.0)
    split_pose(rows[1:], three, 3)
    out_of_range_rows(w, 1e6)
    f = w[:, :3]  # the force columns: a strided view
    block_spread(f, 2, 4)
    centre = np.zeros(3)
    cols = np.empty((3, n))
    near_rows(f, centre, 1.0, cols)
    same_near_rows(f, centre, 1.0, keep)
    _gather(w, keep, 3, 6)
    stamps = np.arange(n, dtype=np.int64)
    interp_rows(stamps, w, stamps[1:] - 1, int(stamps[0]))
    buf = np.frombuffer(bytes(8 * 84), dtype=np.uint8)  # 8 CDR PoseStamped, as a chunk's
    fixed_records(buf, stamps * 84, np.full(n, 84), 84, 12, 25, True, True, 28,
                  np.empty((n, 56), dtype=np.uint8), np.empty(n, dtype=np.int64))
    pages = np.zeros(2, dtype=np.int64)  # two sqlite3 leaves without cells
    cells = np.zeros(0, dtype=np.int64)
    leaf_cells(np.zeros(8192, dtype=np.uint8), pages * 4096, pages, 4096, cells, cells, cells,
               cells, cells, np.zeros(0, dtype=np.bool_), cells, np.zeros(4, dtype=np.int64))
