"""The outputs' passes over long series, compiled with numba: min/max envelopes, the plane's
bounds, the float32 precision check's scan, the desired velocity f(x_r; Theta(t)) with Theta
held from update to update, the page's numbers as printf's ``%g`` writes them.

Both views reduce a series to, per bucket, its extremes in their order of time: the rerun
recording over fixed buckets of ``k`` samples, several columns at once
(:func:`dsreplay.outputs.rerun_rec.envelope`), and the HTML page over at most a few thousand
buckets of one series (:func:`dsreplay.outputs.html_report.envelope`). Where several samples
are equal extremes the first one counts, as with ``argmin``. ``tests/test_outputs_fast.py``
checks them against numpy's ``argmin``/``argmax`` over the buckets.

The envelopes, the extremes and the desired velocity also take float32 series (the views'
lean streams: the position, velocity and force as stored): each value is widened to float64,
exactly, before it is compared, kept or computed with (a float32 value meets float64 in every
operation), so they give what the series widened to float64 gives.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dsreplay.aot import Kernels
from dsreplay.ds._kernels import POLISHING, attractor, eq3, register_jitables, speed_scale

#: numba.njit (the DS formulas, called by held_velocity below, registered first), or the
#: kernels compiled ahead of time (dsreplay.aot)
KERNELS = Kernels(__name__, before=register_jitables)
njit = KERNELS.jit


@njit(cache=True, nogil=True)  # type: ignore[misc]
def fixed_bucket_envelope(v: Any, k: int) -> tuple[Any, bool]:
    """Per bucket of ``k`` rows of ``v`` (n, c) and per column, its minimum and its maximum
    in their order of time (NaN ignored; an all-NaN bucket gives its first row): rows 2b and
    2b + 1 of the (2 (n // k), c) result. The last, partial bucket is left out. Also returned:
    whether every value of the buckets is finite (the pass that reads them tells)."""
    n, c = v.shape
    nb = n // k
    out = np.empty((2 * nb, c))
    acc = 0.0  # sums x - x: 0 unless some x is NaN or infinite
    for b in range(nb):
        base = b * k
        for j in range(c):
            lo = np.inf
            hi = -np.inf
            a_lo = 0
            a_hi = 0
            for r in range(k):
                x = v[base + r, j]
                acc += x - x
                if x < lo:  # False for NaN: ignored
                    lo = x
                    a_lo = r
                if x > hi:
                    hi = x
                    a_hi = r
            out[2 * b, j] = v[base + min(a_lo, a_hi), j]
            out[2 * b + 1, j] = v[base + max(a_lo, a_hi), j]
    return out, acc == 0.0


@njit(cache=True, nogil=True)  # type: ignore[misc]
def edge_bucket_envelope(y: Any, edges: Any) -> Any:
    """Per bucket ``edges[b]:edges[b + 1]`` of ``y`` (n,), the indices of its minimum and of
    its maximum over the finite values (none: the bucket's first index twice), in their order:
    elements 2b and 2b + 1 of the result."""
    nb = edges.shape[0] - 1
    order = np.empty(2 * nb, dtype=np.int64)
    for b in range(nb):
        a = edges[b]
        lo = np.inf
        hi = -np.inf
        a_lo = a
        a_hi = a
        for i in range(a, edges[b + 1]):
            x = y[i]
            if np.isfinite(x):
                if x < lo:
                    lo = x
                    a_lo = i
                if x > hi:
                    hi = x
                    a_hi = i
        order[2 * b] = min(a_lo, a_hi)
        order[2 * b + 1] = max(a_lo, a_hi)
    return order


@njit(cache=True, nogil=True)  # type: ignore[misc]
def edge_bucket_envelope_block(v: Any, edges: Any) -> Any:
    """:func:`edge_bucket_envelope` of each column of ``v`` (n, c) in one pass over it (a
    strided column alone reads the whole array): row j of the (c, 2 nb) result is column
    j's."""
    nb = edges.shape[0] - 1
    c = v.shape[1]
    order = np.empty((c, 2 * nb), dtype=np.int64)
    lo = np.empty(c)
    hi = np.empty(c)
    a_lo = np.empty(c, dtype=np.int64)
    a_hi = np.empty(c, dtype=np.int64)
    for b in range(nb):
        a = edges[b]
        for j in range(c):
            lo[j] = np.inf
            hi[j] = -np.inf
            a_lo[j] = a
            a_hi[j] = a
        for i in range(a, edges[b + 1]):
            for j in range(c):
                x = v[i, j]
                if np.isfinite(x):
                    if x < lo[j]:
                        lo[j] = x
                        a_lo[j] = i
                    if x > hi[j]:
                        hi[j] = x
                        a_hi[j] = i
        for j in range(c):
            order[j, 2 * b] = min(a_lo[j], a_hi[j])
            order[j, 2 * b + 1] = max(a_lo[j], a_hi[j])
    return order


@njit(cache=True, nogil=True)  # type: ignore[misc]
def nan_extremes(v: Any) -> tuple[Any, Any]:
    """Per column of ``v`` (n, c): its minimum and maximum ignoring NaN (``np.nanmin`` and
    ``np.nanmax`` over axis 0, in one pass; a column of NaN only: NaN)."""
    n, c = v.shape
    lo = np.full(c, np.inf)
    hi = np.full(c, -np.inf)
    seen = np.zeros(c, dtype=np.bool_)
    for i in range(n):
        for j in range(c):
            x = v[i, j]
            if not np.isnan(x):
                seen[j] = True
                lo[j] = min(lo[j], x)
                hi[j] = max(hi[j], x)
    for j in range(c):
        if not seen[j]:
            lo[j] = np.nan
            hi[j] = np.nan
    return lo, hi


@njit(cache=True, nogil=True)  # type: ignore[misc]
def float32_scan(v: Any, step: int) -> tuple[Any, Any, Any, Any, Any]:
    """One pass over ``v`` (n, c), row by row, for :func:`dsreplay.outputs.results.
    float32_precise` of each column: the columns as float32 (c, n), the min and max of each
    (over its finite values), whether each is all finite, and the |second differences| of
    each at every ``step``-th sample (numpy's ``np.abs(np.diff(v[:, j], 2))[::step]``, term
    by term), (c, count)."""
    n, c = v.shape
    f32 = np.empty((c, n), dtype=np.float32)
    lo = np.full(c, np.inf)
    hi = np.full(c, -np.inf)
    finite = np.ones(c, dtype=np.bool_)
    tile = 2048  # rows: a tile of the block stays in cache while each column is written
    for a in range(0, n, tile):
        b = min(n, a + tile)
        for j in range(c):
            low = lo[j]
            high = hi[j]
            ok = True
            for i in range(a, b):
                y = np.float32(v[i, j])
                f32[j, i] = y
                if np.isfinite(y):
                    low = min(low, np.float64(y))
                    high = max(high, np.float64(y))
                else:
                    ok = False
            lo[j] = low
            hi[j] = high
            if not ok:
                finite[j] = False
    m = n - 2
    count = (m + step - 1) // step if m > 0 else 0
    d2 = np.empty((c, count))
    for k in range(count):
        s = k * step
        for j in range(c):
            d2[j, k] = abs((v[s + 2, j] - v[s + 1, j]) - (v[s + 1, j] - v[s, j]))
    return f32, lo, hi, finite, d2


@njit(cache=True, nogil=True, error_model="numpy")  # type: ignore[misc]
def held_velocity(kind: int, consts: Any, x: Any, full: Any, ts: Any, tu: Any, modes: Any,
                  mode_index: Any, a: int, b: int, out: Any) -> None:
    """xdot_d = f(x; Theta) at the samples ``a:b`` of ``x`` (n, m) into ``out``, Theta held
    from update to update (zero-order hold): sample s, at time ``ts[s]`` (non-decreasing),
    takes the parameter set ``full[u]`` and the mode ``modes[u]`` (whose parameters are
    ``mode_index[mode]``), u the number of updates at or before it (``tu`` sorted:
    ``np.searchsorted(tu, ts[s], side="right")``, found by walking both clocks); what
    depends on Theta alone (cos, sin of phi, 1/a, 1/b) is computed once per update, not per
    sample. The DS is the built-in ``kind``
    (:mod:`dsreplay.ds._kernels`' formulas, constants as ``adaptation._fast.
    kernel_constants`` orders them): Eq. 3 norm-clipped (polishing) or -kp (x - xbar)
    norm-clipped (attractor)."""
    m = x.shape[1]
    q = mode_index.shape[1]
    th = np.empty(q)
    last = -1
    co = 1.0
    si = 0.0
    ia = 1.0
    ib = 1.0
    nu = tu.shape[0]
    u = np.searchsorted(tu, ts[a], side="right") if b > a else 0
    for s in range(a, b):
        while u < nu and tu[u] <= ts[s]:
            u += 1
        if u != last:
            last = u
            md = modes[u]
            for j in range(q):
                th[j] = full[u, mode_index[md, j]]
            if kind == POLISHING:
                co = np.cos(th[4])
                si = np.sin(th[4])
                ia = 1.0 / th[2]
                ib = 1.0 / th[3]
        if kind == POLISHING:
            v0, v1 = eq3(x[s, 0] - th[0], x[s, 1] - th[1], co, si, ia, ib, th[2], th[3],
                         consts[0], consts[1], consts[2])
            sc = speed_scale(v0 * v0 + v1 * v1, consts[3])
            out[s, 0] = v0 * sc
            out[s, 1] = v1 * sc
        else:
            s2 = 0.0
            for i in range(m):
                v = attractor(x[s, i], th[i], consts[0])
                out[s, i] = v
                s2 += v * v
            sc = speed_scale(s2, consts[1])
            for i in range(m):
                out[s, i] *= sc


#: 10^k for k = 0..22: exact in float64 (5^22 < 2^53), the scales :func:`format_g` uses.
_POW10 = np.array([10.0 ** k for k in range(23)])
#: Veltkamp's splitting constant 2^27 + 1 (float64: a 53-bit significand in two halves).
_SPLIT = 134217729.0
#: log10(2), for a decimal exponent from a binary one.
_LOG10_2 = 0.30102999566398120


@njit(cache=True, nogil=True)  # type: ignore[misc]
def format_g(v: Any, p: int) -> tuple[Any, bool]:
    """``",".join("%.{p}g" % x for x in v)`` as ASCII bytes, NaN and inf as ``null`` (the
    page's number arrays, :func:`dsreplay.outputs.html_report.num_array`): the bytes, and
    False where some value is beyond this pass (then no bytes: the caller formats the
    array in Python).

    Each value is rounded as printf's ``%g`` (Python's float formatting: correctly rounded,
    ties to even) from its exact scaled value: |x| 10^k (k = p - 1 - e, e its decimal
    exponent) as Dekker's exact product of two floats with 10^k exact (k in 0..22), so
    the digits are exact; a value that needs another k (|x| >= 10^p or below 10^(p - 23)), or
    a ``p`` outside 1..15, is left to Python (False)."""
    if p < 1 or p > 15:
        return np.empty(0, dtype=np.uint8), False
    n = v.shape[0]
    out = np.empty(max(1, n * (p + 8)), dtype=np.uint8)  # p + 7 at most, and the comma
    digits = np.empty(16, dtype=np.int64)
    top = _POW10[p]  # 10^p and 10^(p - 1): exact
    low = _POW10[p - 1]
    ten = np.uint64(10)
    one = np.uint64(1)
    w = 0
    for i in range(n):
        if i:
            out[w] = 44  # ,
            w += 1
        x = v[i]
        if not np.isfinite(x):
            out[w] = 110  # null
            out[w + 1] = 117
            out[w + 2] = 108
            out[w + 3] = 108
            w += 4
            continue
        if x < 0.0 or (x == 0.0 and np.signbit(x)):
            out[w] = 45  # -
            w += 1
            x = -x
        if x == 0.0:
            out[w] = 48
            w += 1
            continue
        # the decimal exponent from the binary one (x = f 2^b, 1/2 <= f < 1): it or one
        # less (checked below), within the scales there are
        b = math.frexp(x)[1]
        e = min(max(math.floor((b - 1) * _LOG10_2), p - 23), p - 1)
        hi = 0.0
        lo = 0.0
        ok = False
        for _ in range(3):
            k = p - 1 - e
            if k < 0 or k > 22:
                break
            # Dekker's exact product x 10^k = hi + lo (Veltkamp's halves; no fma)
            q = _POW10[k]
            hi = x * q
            c = _SPLIT * x
            xh = c - (c - x)
            xl = x - xh
            c = _SPLIT * q
            qh = c - (c - q)
            ql = q - qh
            lo = ((xh * qh - hi) + xh * ql + xl * qh) + xl * ql
            if hi < low or (hi == low and lo < 0.0):
                e -= 1  # below 10^(p - 1): one more digit before the point
            elif hi > top or (hi == top and lo >= 0.0):
                e += 1
            else:
                ok = True
                break
        if not ok:
            return out[:0], False
        f = np.floor(hi)
        d = hi - f  # exact: hi < 2^53
        m = np.uint64(f)
        # nearest: the fraction d + lo against 1/2 (|lo| <= ulp(hi) / 2, so lo decides only
        # where d is 1/2 exactly; lo == 0 there is a tie: to even)
        if d > 0.5 or (d == 0.5 and (lo > 0.0 or (lo == 0.0 and (m & one) == one))):
            m += one
        if m == np.uint64(top):  # 999999.5 -> 1000000: one digit more
            m = np.uint64(low)
            e += 1
        for j in range(p - 1, -1, -1):
            q = m // ten
            digits[j] = np.int64(m - q * ten)
            m = q
        length = p
        while length > 1 and digits[length - 1] == 0:
            length -= 1
        if -4 <= e < p:  # fixed point
            if e >= 0:
                for j in range(e + 1):
                    out[w] = 48 + (digits[j] if j < length else 0)
                    w += 1
                if length > e + 1:
                    out[w] = 46  # .
                    w += 1
                    for j in range(e + 1, length):
                        out[w] = 48 + digits[j]
                        w += 1
            else:
                out[w] = 48
                out[w + 1] = 46
                w += 2
                for _ in range(-e - 1):
                    out[w] = 48
                    w += 1
                for j in range(length):
                    out[w] = 48 + digits[j]
                    w += 1
        else:  # d.ddde+XX
            out[w] = 48 + digits[0]
            w += 1
            if length > 1:
                out[w] = 46
                w += 1
                for j in range(1, length):
                    out[w] = 48 + digits[j]
                    w += 1
            out[w] = 101  # e
            out[w + 1] = 45 if e < 0 else 43
            w += 2
            ae = -e if e < 0 else e
            if ae >= 100:
                out[w] = 48 + ae // 100
                w += 1
            out[w] = 48 + (ae // 10) % 10
            out[w + 1] = 48 + ae % 10
            w += 2
    return out[:w], True


def warm() -> None:
    """Load every kernel above from numba's cache with the arrays the outputs pass them
    (contiguous or strided, writable or read-only: each a signature of its own), and make
    pyarrow's first fixed-size-list array (rerun's ranges and points): called by the fit's
    background warm-up (:mod:`dsreplay.fitting.warmup`) while the log is read. Compiled ahead
    of time (:mod:`dsreplay.aot`) the kernels need no loading: only pyarrow's array is made."""
    import pyarrow as pa

    if not KERNELS.compiled:
        _warm_kernels()
    pa.FixedSizeListArray.from_arrays(pa.array(np.zeros(2)), 2)
    import dsreplay.outputs.folder
    import dsreplay.outputs.html_report  # noqa: F401


def _warm_kernels() -> None:
    """Every kernel above, on a few rows, with each signature the outputs pass (numba's JIT
    path: loaded from its cache)."""

    def variants(a: Any) -> list[Any]:
        frozen = a.view()
        frozen.flags.writeable = False
        return [a, frozen]

    block = np.zeros((64, 3))
    edges = np.array([0, 32, 64], dtype=np.int64)
    for base in (np.zeros((64, 2)), block[:, :2]):  # (n, c): C and A
        for v2 in variants(base):
            fixed_bucket_envelope(v2, 10)
            edge_bucket_envelope_block(v2, edges)
            nan_extremes(v2)
            float32_scan(v2, 1)
    # a lean view's float32 columns as stored (the rows of a (c, n) array, transposed;
    # read-only): folder._lean_drawn
    lean = np.zeros((3, 64), dtype=np.float32).T[:, :2]
    lean.flags.writeable = False
    fixed_bucket_envelope(lean, 10)
    edge_bucket_envelope_block(lean, edges)
    nan_extremes(lean)
    for base in (np.zeros(64), block[:, 1]):  # (n,): C and A
        for v in variants(base):
            edge_bucket_envelope(v, edges)
    for v in variants(np.zeros(8)):  # the page's numbers (num_array: a raveled array)
        format_g(v, 6)
    ts = np.arange(64.0)
    ts.flags.writeable = False  # as sample_times gives it
    full = np.ones((2, 5))
    two = np.zeros(2, dtype=np.int64)
    for x in [*variants(np.zeros((64, 2))), lean]:  # Streams.x (read-only) or not; lean
        held_velocity(POLISHING, np.ones(4), x, full, ts, np.array([10.0]), two,
                      np.arange(5, dtype=np.int64)[None, :], 0, 64, np.empty((64, 2)))
