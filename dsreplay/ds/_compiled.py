"""The built-in DS formulas of :mod:`dsreplay.ds._kernels` as compiled numpy ufuncs.

``polishing_field`` is Eq. 3 with its norm clip (``_kernels.eq3`` and ``_kernels.speed_scale``,
the same source, compiled without fast-math) as a generalised ufunc over scalars: numpy
broadcasts its arguments and calls one compiled loop, instead of the twenty-odd array passes
(and their temporaries) of the vectorised formula. cos/sin of phi and the inverse semi-axes
come in precomputed by numpy, as the vectorised formula computes them, so the two agree to
the bit (tests/test_ds_kernels.py). With the kernels compiled ahead of time
(:mod:`dsreplay.aot`; a generalised ufunc cannot be exported) it is the same formula as a loop
over the broadcast inputs (:func:`_polishing_loop`), bit-equal (tests/test_aot.py).

Imported only by :meth:`~dsreplay.ds.polishing.PolishingDS.__call__` once numba is in the
process anyway (the fit's stages load it): this module's import loads its loop from numba's
on-disk cache (a few ms then).

``gram_eigvalsh`` is not a DS formula but the analysis' one small eigenvalue problem, many
times over (Eq. 13's windows of the information matrices: :mod:`dsreplay.analysis.pe`); it
sits here because this module is one the compiled extension covers.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dsreplay.aot import Kernels, symbol
from dsreplay.ds._kernels import eq3, register_jitables, speed_scale

__all__ = ["gram_eigvalsh", "ljung_box_sum", "polishing_differences", "polishing_field",
           "polishing_points"]

#: The formulas registered with numba first, or the loop compiled ahead of time (dsreplay.aot).
KERNELS = Kernels(__name__, before=register_jitables)


@KERNELS.jit(cache=True, error_model="numpy", nogil=True)
def _polishing_loop(x0: Any, x1: Any, cx: Any, cy: Any, co: Any, si: Any, ia: Any, ib: Any,
                    a: Any, b: Any, omega: float, rate: float, radius: float, limit: float,
                    v0: Any, v1: Any) -> None:  # pragma: no cover (compiled)
    """:func:`polishing_field`'s loop over (n,) inputs (broadcast by the caller), for the
    extension compiled ahead of time."""
    for i in range(x0.shape[0]):
        o0, o1 = eq3(x0[i] - cx[i], x1[i] - cy[i], co[i], si[i], ia[i], ib[i], a[i], b[i],
                     omega, rate, radius)
        sc = speed_scale(o0 * o0 + o1 * o1, limit)
        v0[i] = o0 * sc
        v1[i] = o1 * sc


@KERNELS.jit(cache=True, error_model="numpy", nogil=True)
def polishing_points(x0: Any, x1: Any, cx: float, cy: float, co: float, si: float, ia: float,
                     ib: float, a: float, b: float, omega: float, rate: float, radius: float,
                     limit: float, v0: Any, v1: Any) -> None:  # pragma: no cover (compiled)
    """``_kernels.polishing`` at the points (x0, x1) (contiguous (n,) columns: the loop is
    vectorised) for one parameter set (``co, si, ia, ib`` = cos phi, sin phi, 1/a, 1/b given,
    as numpy computes them), into (v0, v1): the analysis' calls (one Theta, 2000 points),
    without the broadcasting of the general loop."""
    for i in range(x0.shape[0]):
        o0, o1 = eq3(x0[i] - cx, x1[i] - cy, co, si, ia, ib, a, b, omega, rate, radius)
        sc = speed_scale(o0 * o0 + o1 * o1, limit)
        v0[i] = o0 * sc
        v1[i] = o1 * sc


@KERNELS.jit(cache=True, error_model="numpy", nogil=True)
def polishing_differences(x0: Any, x1: Any, rows: Any, consts: Any, f0: Any, f1: Any,
                          scale: float, dz: Any, d0: Any, d1: Any
                          ) -> None:  # pragma: no cover (compiled)
    """Forward differences of the polishing DS: d0[j, i] = (scale * (f(x_i; Theta_j)_0 -
    f0[i])) / dz[j] and d1 alike, with f as :func:`polishing_points` computes it (``rows[j]``
    = cx, cy, cos phi, sin phi, 1/a, 1/b, a, b of Theta_j; ``consts`` = omega, rate, radius,
    limit): numpy's ``(scale * (f_moved - f0)) / dz`` without the k evaluations' arrays."""
    omega, rate, radius, limit = consts[0], consts[1], consts[2], consts[3]
    for j in range(rows.shape[0]):
        cx, cy, co, si = rows[j, 0], rows[j, 1], rows[j, 2], rows[j, 3]
        ia, ib, a, b = rows[j, 4], rows[j, 5], rows[j, 6], rows[j, 7]
        dj = dz[j]
        for i in range(x0.shape[0]):
            o0, o1 = eq3(x0[i] - cx, x1[i] - cy, co, si, ia, ib, a, b, omega, rate, radius)
            sc = speed_scale(o0 * o0 + o1 * o1, limit)
            d0[j, i] = (scale * (o0 * sc - f0[i])) / dj
            d1[j, i] = (scale * (o1 * sc - f1[i])) / dj


@KERNELS.jit(cache=True, error_model="numpy", nogil=True)
def ljung_box_sum(rc: Any, var: Any, lags: int) -> float:  # pragma: no cover (compiled)
    """sum_k mean_j(rho_kj^2) / (n - k) over the lags k = 1..lags, rho_kj = sum_i rc[i + k, j]
    rc[i, j] / var[j] (rc: (n, c) centred residuals, 2 <= c < 9): the Ljung-Box sum as
    numpy computes it (np.sum over axis 0 of a C-ordered (n, c) array row by row, np.mean's
    sum of a short row: the first term plus the rest's), without numpy's 7 calls per lag."""
    n, c = rc.shape
    q = 0.0
    for k in range(1, lags + 1):
        first = 0.0
        rest = 0.0
        for j in range(c):
            s = 0.0
            for i in range(n - k):
                s += rc[i + k, j] * rc[i, j]
            rho = s / var[j]
            if j == 0:
                first = rho * rho
            else:
                rest += rho * rho
        q += ((first + rest) if c > 1 else first) / c / (n - k)
    return q


def _aot_field(x0: Any, x1: Any, cx: Any, cy: Any, co: Any, si: Any, ia: Any, ib: Any,
               a: Any, b: Any, omega: Any, rate: Any, radius: Any, limit: Any,
               v0: Any, v1: Any) -> None:
    """:func:`polishing_field` by :func:`_polishing_loop` compiled ahead of time: the ten
    point-wise inputs broadcast (numpy's rules, as the ufunc's) and flattened, the two outputs
    written back."""
    arrays = [np.asarray(v, dtype=np.float64) for v in (x0, x1, cx, cy, co, si, ia, ib, a, b)]
    shape = np.broadcast_shapes(*(v.shape for v in arrays), np.shape(v0), np.shape(v1))
    n = 1
    for d in shape:
        n *= d
    flat = [np.broadcast_to(v, shape).reshape(n) for v in arrays]
    out0, out1 = np.empty(n), np.empty(n)
    loop = getattr(KERNELS.aot, symbol(__name__, "_polishing_loop", 0))  # (n,) float64 each
    loop(*flat, float(omega), float(rate), float(radius), float(limit), out0, out1)
    v0[...] = out0.reshape(shape)
    v1[...] = out1.reshape(shape)


if KERNELS.aot is None:
    from numba import guvectorize

    @guvectorize(["void(f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8[:], f8[:])"],
                 "(),(),(),(),(),(),(),(),(),(),(),(),(),()->(),()", cache=True)  # type: ignore[untyped-decorator,no-untyped-call]
    def polishing_field(x0: Any, x1: Any, cx: Any, cy: Any, co: Any, si: Any, ia: Any,
                        ib: Any, a: Any, b: Any, omega: Any, rate: Any, radius: Any,
                        limit: Any, v0: Any, v1: Any) -> None:  # pragma: no cover (compiled)
        """``_kernels.polishing`` with ``co, si, ia, ib`` = cos phi, sin phi, 1/a, 1/b given:
        Eq. 3, then the norm clip; ``v0``, ``v1`` the two velocity components."""
        o0, o1 = eq3(x0 - cx, x1 - cy, co, si, ia, ib, a, b, omega, rate, radius)
        sc = speed_scale(o0 * o0 + o1 * o1, limit)
        v0[0] = o0 * sc
        v1[0] = o1 * sc
else:
    polishing_field = _aot_field


@KERNELS.jit(cache=True, error_model="numpy", nogil=True)
def _hypot(f: float, g: float) -> float:  # pragma: no cover (compiled)
    """sqrt(f^2 + g^2): the plain formula, libm's hypot (five times slower) only where the
    squares overflow or underflow."""
    r = np.sqrt(f * f + g * g)
    if r > 1e150 or (r < 1e-150 and (f != 0.0 or g != 0.0)):
        return float(np.hypot(f, g))
    return float(r)


@KERNELS.jit(cache=True, error_model="numpy", nogil=True)
def gram_eigvalsh(c: Any, lo: Any, hi: Any, div: Any, out: Any) -> None:  # pragma: no cover
    """The eigenvalues (ascending) of the symmetric part of (c[hi[i]] - c[lo[i]]) / div[i]
    (c: (U + 1, q, q) cumulative sums of Gram matrices; Eq. 13's windows) into out[i] (k, q),
    without forming the k matrices: Householder's reduction to tridiagonal form (the
    eigenvalue-only half of EISPACK's tred2, on the lower triangle as LAPACK's dsyevd with
    UPLO="L") and the implicit QL iteration (EISPACK's tql1). The symmetric part is formed as
    numpy's 0.5 * (G + G^T) would be; the eigenvalues agree with numpy.linalg.eigvalsh to
    rounding (tested: within 1e-12 of the largest), at a fifth of its cost on 5 x 5 matrices.
    A row whose iteration does not converge (a NaN in the matrix) is NaN: the caller gives it
    to numpy."""
    q = c.shape[1]
    a = np.empty((q, q))
    d = np.empty(q)
    e = np.empty(q)
    for w in range(lo.shape[0]):
        top, bot = hi[w], lo[w]
        for i in range(q):  # the symmetric part of c[hi] - c[lo] (divided at the end)
            for j in range(i + 1):
                a[i, j] = ((c[top, i, j] - c[bot, i, j]) + (c[top, j, i] - c[bot, j, i])) * 0.5
        # Householder: a (lower triangle) -> tridiagonal (diagonal d, sub-diagonal e[1:])
        for i in range(q - 1, 0, -1):
            ll = i - 1
            h = 0.0
            if ll > 0:
                scale = 0.0
                for k in range(ll + 1):
                    scale += abs(a[i, k])
                if scale == 0.0:
                    e[i] = a[i, ll]
                else:
                    inv = 1.0 / scale
                    for k in range(ll + 1):
                        a[i, k] *= inv
                        h += a[i, k] * a[i, k]
                    f = a[i, ll]
                    g = -np.sqrt(h) if f >= 0.0 else np.sqrt(h)
                    e[i] = scale * g
                    h -= f * g
                    a[i, ll] = f - g
                    f = 0.0
                    ih = 1.0 / h
                    for j in range(ll + 1):
                        g = 0.0
                        for k in range(j + 1):
                            g += a[j, k] * a[i, k]
                        for k in range(j + 1, ll + 1):
                            g += a[k, j] * a[i, k]
                        e[j] = g * ih
                        f += e[j] * a[i, j]
                    hh = f / (h + h)
                    for j in range(ll + 1):
                        f = a[i, j]
                        g = e[j] - hh * f
                        e[j] = g
                        for k in range(j + 1):
                            a[j, k] -= f * e[k] + g * a[i, k]
            else:
                e[i] = a[i, ll]
        for i in range(q):
            d[i] = a[i, i]
        # implicit QL with Wilkinson's shift on (d, e)
        for i in range(1, q):
            e[i - 1] = e[i]
        e[q - 1] = 0.0
        ok = True
        for ll in range(q):
            it = 0
            while ok:
                m = ll
                while m < q - 1:
                    dd = abs(d[m]) + abs(d[m + 1])
                    if abs(e[m]) + dd == dd:
                        break
                    m += 1
                if m == ll:
                    break
                it += 1
                if it > 60:
                    ok = False
                    break
                g = (d[ll + 1] - d[ll]) / (2.0 * e[ll])
                r = _hypot(g, 1.0)
                g = d[m] - d[ll] + e[ll] / (g + (r if g >= 0.0 else -r))
                s = 1.0
                cc = 1.0
                p = 0.0
                i = m - 1
                early = False
                while i >= ll:
                    f = s * e[i]
                    b = cc * e[i]
                    r = _hypot(f, g)
                    e[i + 1] = r
                    if r == 0.0:
                        d[i + 1] -= p
                        e[m] = 0.0
                        early = True
                        break
                    ir = 1.0 / r
                    s = f * ir
                    cc = g * ir
                    g = d[i + 1] - p
                    r = (d[i] - g) * s + 2.0 * cc * b
                    p = s * r
                    d[i + 1] = g + p
                    g = cc * r - b
                    i -= 1
                if early:
                    continue
                d[ll] -= p
                e[ll] = g
                e[m] = 0.0
            if not ok:
                break
        if not ok:
            for i in range(q):
                out[w, i] = np.nan
            continue
        for i in range(1, q):  # ascending (insertion sort: q is small)
            v = d[i]
            j = i - 1
            while j >= 0 and d[j] > v:
                d[j + 1] = d[j]
                j -= 1
            d[j + 1] = v
        dv = div[w]
        for i in range(q):
            out[w, i] = d[i] / dv
